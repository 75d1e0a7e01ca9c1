"""The beam model against independent references (textbook roots, closed-form
statics, an independent finite-element beam, a tight-tolerance integrator)."""

import math
import os
import sys

import numpy as np
import pytest
from scipy.integrate import solve_ivp

sys.path.insert(0, os.path.dirname(__file__))
import fe_beam  # noqa: E402

from flexarm_model import ArmModel, ArmParams, BatchArmModel, ParameterError, clamped_tip_mass_modes, load_params
from flexarm_model.modes import frequency_roots, gauss_points, paper_frequency_determinant
from flexarm_model.paper_formulas import nu_residuals

RIG = load_params()


def test_clamped_free_roots_match_textbook():
    # Clamped–free beam without payload: βL = 1.8751, 4.6941, 7.8548 (e.g. Rao, Vibrations).
    np.testing.assert_allclose(frequency_roots(0.0, 3), [1.8751, 4.6941, 7.8548], atol=5e-5)


def test_tip_mass_frequencies_match_finite_elements():
    modes = clamped_tip_mass_modes(RIG, 5)
    fe = fe_beam.clamped_frequencies_hz(RIG.L, RIG.EI, RIG.rhoA, RIG.M, ne=60)
    np.testing.assert_allclose(modes.frequencies_hz, fe, rtol=2e-5)


def test_first_frequency_matches_rayleigh_estimate():
    # Rayleigh with the static cantilever shape: ω² ≈ 3EI / ((M + 33/140 m) L³).
    f1 = math.sqrt(3 * RIG.EI / ((RIG.M + 33 / 140 * RIG.m) * RIG.L**3)) / (2 * math.pi)
    assert clamped_tip_mass_modes(RIG, 1).frequencies_hz[0] == pytest.approx(f1, rel=2e-3)


def test_modes_orthonormal_with_tip_mass_and_stiffness_diagonal():
    modes = clamped_tip_mass_modes(RIG, 6)
    x, w = gauss_points(RIG.L, 400)
    phi = modes.shape(x)
    mass = RIG.rhoA * (phi * w) @ phi.T + RIG.M * np.outer(modes.tip, modes.tip)
    np.testing.assert_allclose(mass, np.eye(6), atol=1e-10)
    curv = modes.shape(x, 2)
    stiff = RIG.EI * (curv * w) @ curv.T
    np.testing.assert_allclose(stiff, np.diag(modes.omega**2), rtol=1e-8, atol=1e-6 * modes.omega[0] ** 2)


def test_mode_shapes_meet_boundary_conditions():
    modes = clamped_tip_mass_modes(RIG, 5)
    np.testing.assert_allclose(modes.shape(0.0)[:, 0], 0, atol=1e-12)
    np.testing.assert_allclose(modes.shape(0.0, 1)[:, 0], 0, atol=1e-10)
    np.testing.assert_allclose(modes.shape(RIG.L, 2)[:, 0], 0, atol=1e-8 * np.abs(modes.root_curvature).max())
    # EI φ'''(L) = −M ω² φ(L)
    np.testing.assert_allclose(RIG.EI * modes.shape(RIG.L, 3)[:, 0], -RIG.M * modes.omega**2 * modes.tip, rtol=1e-7)


def test_paper_determinant_vanishes_at_our_roots():
    p = RIG.rhoA / RIG.M
    modes = clamped_tip_mass_modes(RIG, 4)
    for beta in modes.beta:
        scale = math.cosh(beta * RIG.L) ** 2 * beta**2 * (beta + p)
        assert abs(paper_frequency_determinant(beta, RIG.L, p)) / scale < 1e-12


def test_paper_nu_transformation_slips_are_what_the_docs_say():
    p, L = RIG.rhoA / RIG.M, RIG.L
    f = RIG.rhoA * RIG.g / RIG.EI
    printed = nu_residuals(p, L, f, corrected=False)
    fixed = nu_residuals(p, L, f, corrected=True)
    assert all(abs(v) < 1e-12 for v in fixed.values()), fixed
    # as printed: ν''(L) = f (L − 1)/p and ν'''' + pν''' = +f instead of −f
    assert printed["nu''(L)"] == pytest.approx(f * (L - 1) / p, rel=1e-9)
    assert printed["nu''''(L)+p nu'''(L)+f"] == pytest.approx(2 * f, rel=1e-9)


def test_static_deflection_matches_closed_form_and_fe():
    model = ArmModel(RIG, n_modes=6)
    P, w = RIG.M * RIG.g, RIG.rhoA * RIG.g
    exact = -(P * RIG.L**3 / (3 * RIG.EI) + w * RIG.L**4 / (8 * RIG.EI))
    assert model.static_tip_deflection(0.0) == pytest.approx(exact, rel=1e-4)
    fe_tip, fe_root = fe_beam.clamped_static(RIG.L, RIG.EI, RIG.rhoA, RIG.M, RIG.g)
    assert fe_tip == pytest.approx(exact, rel=1e-6)
    for theta in (0.0, 0.4, 1.2):
        assert model.static_tip_deflection(theta) == pytest.approx(exact * math.cos(theta), rel=1e-4)
    # root moment and holding torque: the whole weight's moment about the joint
    root_exact = -(P * RIG.L + 0.5 * w * RIG.L**2)
    assert fe_root == pytest.approx(root_exact, rel=1e-6)
    x = model.equilibrium(0.0)
    assert model.outputs(x, model.holding_torque(0.0)).root_moment == pytest.approx(root_exact, rel=1e-9)
    assert model.holding_torque(0.0) == pytest.approx(-root_exact, rel=1e-9)


def test_equilibrium_is_at_rest_under_holding_torque():
    model = ArmModel(RIG)
    for theta in (0.0, 0.7, math.pi / 2):
        x = model.equilibrium(theta)
        xdot = model.derivative(x, model.holding_torque(theta))
        assert np.abs(xdot).max() < 1e-9
        x1 = model.simulate(x, np.full(500, model.holding_torque(theta)))[-1]
        assert np.abs(x1 - x).max() < 1e-9


def test_hub_free_frequencies_match_finite_elements():
    model = ArmModel(RIG, n_modes=8)
    m = model.matrices
    lam = np.linalg.eigvals(np.linalg.solve(m.mass, m.stiffness)).real
    ours = np.sort(np.sqrt(np.clip(lam, 0, None)))[1:4] / (2 * math.pi)
    fe = fe_beam.hub_free_frequencies_hz(RIG.L, RIG.EI, RIG.rhoA, RIG.M, RIG.I_m, ne=60, count=3)
    np.testing.assert_allclose(ours, fe, rtol=2e-3)


def test_energy_conserved_without_damping():
    p = RIG.replace(zeta=0.0)
    model = ArmModel(p, n_modes=4)
    x = model.equilibrium(0.6)
    x[model.N] = 0.05  # a kick: hub rate
    e0 = model.energy(x)
    xs = model.simulate(x, np.zeros(30000))  # 30 s, swinging down under gravity
    energies = np.array([model.energy(v) for v in xs[::50]])
    swing = np.ptp([model.energy(v) - 0.5 * v[model.N :] @ model.matrices.mass @ v[model.N :] for v in xs[::50]])
    assert np.abs(energies - e0).max() < 1e-6 * swing


def test_damping_dissipates_energy():
    model = ArmModel(RIG)
    x = model.equilibrium(0.6)
    x[1] += 0.05
    xs = model.simulate(x, np.zeros(5000))  # no torque: no work in, damping only out
    e = np.array([model.energy(v) for v in xs[::100]])
    # monotone up to the integrator's energy error (see the undamped test: ~1e-6 of the swing)
    assert np.all(np.diff(e) < 1e-4) and e[-1] < e[0] - 1.0


def test_integrator_matches_tight_reference():
    model = ArmModel(RIG, n_modes=4)
    x0 = model.equilibrium(0.3)
    n = 2000
    t = np.arange(n) * model.dt
    tau = model.holding_torque(0.3) + 400 * np.sin(2 * np.pi * 0.7 * t) + 300 * (np.sin(2 * np.pi * 3.1 * t) > 0)
    X = model.simulate(x0, tau)
    z = x0.copy()
    for k in range(n):  # the reference holds each torque sample for dt too
        z = solve_ivp(
            lambda _t, y: model.derivative(y, tau[k]), (0, model.dt), z, method="DOP853", rtol=1e-11, atol=1e-13
        ).y[:, -1]
    assert abs(z[0] - X[-1, 0]) < 1e-6
    assert abs(model.outputs(z).tip_deflection - model.outputs(X[-1]).tip_deflection) < 1e-6


def test_convergence_as_modes_are_added():
    # A torque step response: tip deflection and root moment converge with n.
    def run(n):
        model = ArmModel(RIG, n_modes=n)
        x = model.equilibrium(0.2)
        tau = np.full(1500, model.holding_torque(0.2) + 800.0)
        xs = model.simulate(x, tau)
        outs = [model.outputs(v, tau[0]) for v in xs[::10]]
        return (
            np.array([o.tip_deflection for o in outs]),
            np.array([o.root_moment for o in outs]),
            np.array([o.root_moment_modal for o in outs]),
        )

    ref_tip, ref_root, _ = run(10)
    errs = []
    for n in (1, 2, 4, 6):
        tip, root, root_modal = run(n)
        errs.append((np.abs(tip - ref_tip).max(), np.abs(root - ref_root).max(), np.abs(root_modal - ref_root).max()))
    tip_err = [e[0] for e in errs]
    root_err = [e[1] for e in errs]
    assert tip_err == sorted(tip_err, reverse=True) and tip_err[2] < 1e-4
    assert root_err[-1] < root_err[0] and root_err[2] < 0.01 * 1416
    # the force-summation root moment converges faster than the modal sum
    assert errs[2][1] < errs[2][2]


def test_batch_matches_single_arms():
    params = [RIG, RIG.scaled(L=1.1, M=0.9), RIG.scaled(E=0.9, I_m=1.1, rho=1.05)]
    batch = BatchArmModel(params, n_modes=3)
    thetas = np.array([0.1, 0.8, 1.4])
    X = batch.equilibrium(thetas)
    taus = batch.holding_torque(thetas) + np.array([100.0, -50.0, 300.0])
    singles = [ArmModel(p, n_modes=3) for p in params]
    xs = [s.equilibrium(th) for s, th in zip(singles, thetas)]
    for _ in range(200):
        X = batch.step(X, taus)
        xs = [s.step(x, t) for s, x, t in zip(singles, xs, taus)]
    np.testing.assert_allclose(X, np.array(xs), rtol=1e-12, atol=1e-14)
    batch.set_params(1, RIG)
    np.testing.assert_allclose(batch.holding_torque(0.0)[1], ArmModel(RIG, 3).holding_torque(0.0))


@pytest.mark.parametrize(
    "field,value,match",
    [
        ("E", -1.0, "'E'"),
        ("L", 0.0, "'L'"),
        ("M", float("nan"), "'M'"),
        ("I_m", "heavy", "'I_m'"),
        ("zeta", 1.5, "'zeta'"),
        ("theta_max", -1.0, "theta_min"),
    ],
)
def test_bad_parameters_are_refused_with_the_field_named(field, value, match):
    with pytest.raises(ParameterError, match=match):
        RIG.replace(**{field: value})


def test_parameter_file_errors(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("L: 4.5\nrho: 7850\n")
    with pytest.raises(ParameterError, match="missing"):
        load_params(bad)
    bad.write_text(open(RIG_PATH := str(__import__("flexarm_model").RIG_PARAMS_PATH)).read() + "colour: red\n")
    with pytest.raises(ParameterError, match="unknown.*colour"):
        load_params(bad)
    bad.write_text("L: [1, 2\n")
    with pytest.raises(ParameterError, match="YAML"):
        load_params(bad)
    with pytest.raises(ParameterError, match="cannot read"):
        load_params(tmp_path / "nope.yaml")
    assert load_params(RIG_PATH) == ArmParams()


def test_step_refuses_non_finite_torque():
    model = ArmModel(RIG)
    with pytest.raises(ValueError, match="finite"):
        model.step(model.equilibrium(0.0), float("nan"))


def test_tip_force_static_deflection_matches_cantilever_formula():
    # Hub held, a force F normal to the link at the tip: w(L) = F L^3 / (3 EI) (Euler-Bernoulli
    # cantilever; the tip mass does not enter the statics). The modal sum converges from below.
    model = ArmModel(RIG, n_modes=4)
    F = 100.0
    gen = model._batch.tip_force_generalized(np.array([F]))[0]
    assert gen[0] == pytest.approx(F * RIG.L)  # the moment about the hub
    modes = model.modes
    w_tip = float(np.sum(modes.tip * gen[1:] / modes.omega**2))
    assert w_tip == pytest.approx(F * RIG.L**3 / (3 * RIG.EI), rel=3e-3)


def test_tip_force_pushes_the_tip_and_zero_force_is_the_plain_step():
    model = ArmModel(RIG, n_modes=4)
    x0 = model.equilibrium(0.5)
    tau = model.holding_torque(0.5)
    np.testing.assert_array_equal(model.step(x0, tau, 0.0), model.step(x0, tau))
    x = x0.copy()
    for _ in range(50):  # 50 ms of a lifting 200 N
        x = model.step(x, tau, 200.0)
    assert model.outputs(x, tau).tip_deflection > model.outputs(x0, tau).tip_deflection
    with pytest.raises(ValueError):
        model.step(x0, tau, float("nan"))


def test_transfer_state_keeps_the_shape_and_is_the_identity_on_the_same_model():
    from flexarm_model.arm import transfer_state

    a = ArmModel(RIG, n_modes=4)
    x = a.equilibrium(0.4)
    x[a.N + 1 :] = [0.01, -0.002, 0.001, 0.0]  # some modal velocity
    np.testing.assert_allclose(transfer_state(x, a, a), x, atol=1e-9)  # the modes are mass-orthonormal
    b = ArmModel(RIG.replace(M=RIG.M + 10.0), n_modes=4)
    y = transfer_state(x, a, b)
    assert y[0] == x[0] and y[b.N] == x[a.N]
    # The tip deflection (the shape) carries over; the modal truncation costs a little.
    assert b.outputs(y, 0.0).tip_deflection == pytest.approx(a.outputs(x, 0.0).tip_deflection, rel=2e-3)
    with pytest.raises(ValueError, match="lengths"):
        transfer_state(x, a, ArmModel(RIG.replace(L=RIG.L * 1.1), n_modes=4))
