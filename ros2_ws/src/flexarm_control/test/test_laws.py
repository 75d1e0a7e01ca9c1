"""Lemmas 1-2, Theorem 1 and the gain checks of flexarm_control.laws."""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from flexarm_control import laws
from flexarm_control.laws import PDEGains, PIDLaw, lyapunov_V, lyapunov_V_dot, pde_torque
from flexarm_model.arm import ArmModel
from flexarm_model.params import ArmParams

#: the paper's printed gains (these tests check its law and lemmas; the shipped K_d is 3000)
PAPER = PDEGains(laws.PAPER_K_P, laws.PAPER_K_D)

P = ArmParams()


def test_lemma1_V_positive_under_conditions():
    rng = np.random.default_rng(1)
    for _ in range(200):
        I_m = rng.uniform(1, 200)
        K_p = rng.uniform(1.01, 50) * I_m
        alpha = rng.uniform(0.01, 0.99) * min(1.0, K_p / I_m)
        g = PDEGains(K_p, 1e6, alpha)
        e, ed = rng.normal(size=(2, 1000)) * rng.uniform(1e-3, 10)
        assert np.all(lyapunov_V(e, ed, g, I_m) > 0)


def test_lemma1_counterexample_when_violated():
    # alpha I_m > K_p (and alpha^2 I_m > K_p): V is indefinite.
    I_m, K_p, alpha = 100.0, 50.0, 0.9
    g = PDEGains(K_p, 1e6, alpha)
    with pytest.raises(ValueError, match=r"alpha\*I_m < K_p"):
        g.validate(I_m, dt=None)
    # direction e = 1, e_dot = -t: V = K_p/2 + I_m t^2/2 - alpha I_m t, minimal at t = alpha
    t = alpha
    assert lyapunov_V(1.0, -t, g, I_m) < 0


def test_V_dot_formula_matches_closed_loop_derivative():
    # exact closed loop I_m e_ddot = -K_p e - K_d e_dot; V_dot from eq. 24 vs finite difference
    g, I_m = PAPER, 30.0
    sol = solve_ivp(
        lambda t, x: [x[1], -(g.K_p * x[0] + g.K_d * x[1]) / I_m],
        (0, 0.5),
        [0.02, 0.1],
        dense_output=True,
        rtol=1e-11,
        atol=1e-14,
        method="Radau",
    )
    ts = np.linspace(0.01, 0.49, 50)
    h = 1e-6
    x, xp, xm = sol.sol(ts), sol.sol(ts + h), sol.sol(ts - h)
    fd = (lyapunov_V(xp[0], xp[1], g, I_m) - lyapunov_V(xm[0], xm[1], g, I_m)) / (2 * h)
    assert np.allclose(lyapunov_V_dot(x[0], x[1], g, I_m), fd, rtol=1e-4, atol=1e-9)


def test_lemma2_proof_gap_detected():
    # The paper's three conditions hold, yet V_dot is not negative definite:
    # Lemma 2's bound -lambda3 alpha I_m e e_dot <= ... fails for e e_dot < 0.
    g, I_m = PDEGains(K_p=1.0, K_d=1000.0, alpha=0.5), 1.0
    c = g.conditions(I_m)
    assert c["alpha < 1 (Lemma 1)"] and c["alpha*I_m < K_p (Lemma 1)"] and c["alpha*I_m < K_d (Lemma 2)"]
    e, ed = 1.0, -0.01  # V_dot = -0.5 - 999.5e-4 + 5 > 0
    assert lyapunov_V_dot(e, ed, g, I_m) > 0
    with pytest.raises(ValueError, match="V_dot < 0 definite"):
        g.validate(I_m, dt=None)


@pytest.mark.parametrize(
    "bad,msg",
    [
        (dict(alpha=1.2), r"alpha < 1"),
        (dict(K_d=10.0), r"alpha\*I_m < K_d"),
        (dict(K_p=-1.0), r"K_p > 0"),
        (dict(K_p=float("nan")), r"not a finite number"),
    ],
)
def test_refusal_names_the_condition(bad, msg):
    with pytest.raises(ValueError, match=msg):
        PDEGains(**bad).validate(30.0)


def _fast_roots_delay0(K_p, K_d, I_m, dt):
    # Independent reference: characteristic polynomial of the ZOH double integrator
    # under PD, z^2 - (2 - a - b/2) z + (1 - a + b/2), a = K_d dt/I_m, b = K_p dt^2/I_m.
    a, b = K_d * dt / I_m, K_p * dt * dt / I_m
    return np.roots([1.0, -(2 - a - b / 2), 1 - a + b / 2])


def test_sampled_check_against_characteristic_polynomial():
    for I_m in (8.0, 10.0, 20.0, 60.0):
        z = np.sort_complex(np.linalg.eigvals(laws.sampled_closed_loop(12000, 15000, I_m, 1e-3, 0)))
        assert np.allclose(z, np.sort_complex(_fast_roots_delay0(12000, 15000, I_m, 1e-3)), atol=1e-9)
    # delay 0: fast root 1 - a -> radius 0.9 at a = 1.9: I_m = 15/1.9 = 7.89
    assert laws.min_hub_inertia(12000, 15000, 1e-3, 0, 0.9) == pytest.approx(7.895, abs=0.01)
    i1 = laws.min_hub_inertia(12000, 15000, 1e-3, 1, 0.9)
    assert 15.0 < i1 < 25.0
    # just below the bound: refused with the bound in the message; above: accepted
    with pytest.raises(ValueError, match=r"I_m >= 18\.5"):
        PAPER.validate(0.98 * i1, dt=1e-3, delay_steps=1)
    PAPER.validate(1.02 * i1, dt=1e-3, delay_steps=1)
    PAPER.validate(3000.0, dt=1e-3)  # a slow continuous fast pole is no sampling artefact


def test_pde_torque_hand_computation_and_batch():
    th, thd = np.array([0.1, 0.5]), np.array([0.0, 0.2])
    rm, w = np.array([-1300.0, -900.0]), np.array([-0.11, -0.08])
    g = PAPER
    tau = pde_torque(0.2, 0.1, 0.3, th, thd, rm, w, g, P, root_moment_content="paper")
    H = rm - 0.5 * P.m * P.g * P.L * np.cos(th) + P.M * P.g * w * np.sin(th) - P.I_m * 0.3
    assert tau.shape == (2,)
    assert np.allclose(tau, g.K_p * (0.2 - th) + g.K_d * (0.1 - thd) - H)
    tau_hr = pde_torque(0.2, 0.1, 0.3, th, thd, rm, w, g, P)
    assert np.allclose(tau_hr, g.K_p * (0.2 - th) + g.K_d * (0.1 - thd) - rm + P.I_m * 0.3)
    # the bool shorthand
    assert np.allclose(pde_torque(0.2, 0.1, 0.3, th, thd, rm, w, g, P, beam_weight_in_root_moment=False), tau)


def _closed_loop(content, T=3.0, e0_deg=1.0, theta=0.6):
    m = ArmModel(P, 4, 1e-3)
    x = m.equilibrium(theta - math.radians(e0_deg))
    tau = m.holding_torque(theta - math.radians(e0_deg))
    g = PAPER
    es, eds = [], []
    for _ in range(int(T / 1e-3)):
        o = m.outputs(x, tau)
        rm = (
            o.root_moment
            if content == "hub_reaction"
            else o.root_moment_modal + (0.5 * P.m * P.g * P.L * math.cos(o.theta) if content == "paper" else 0.0)
        )
        es.append(theta - o.theta)
        eds.append(-o.theta_dot)
        tau = float(
            pde_torque(theta, 0, 0, o.theta, o.theta_dot, rm, o.tip_deflection, g, P, root_moment_content=content)
        )
        x = m.step(x, tau)
    return np.array(es), np.array(eds), g


def test_theorem1_V_decreases_and_e_decays_exponentially_exact_model():
    e, ed, g = _closed_loop("hub_reaction")
    V = lyapunov_V(e, ed, g, P.I_m)
    assert np.all(V > 0)
    # V decreasing along the trajectory (tolerance: the one-sample torque lag of the
    # force-summation root moment, ~1e-6 of V(0))
    assert np.all(np.diff(V) <= 1e-6 * V[0])
    lam = laws.certified_decay_rate(g, P.I_m)
    t = np.arange(V.size) * 1e-3
    assert np.all(V <= V[0] * np.exp(-lam * t) * 1.01 + 1e-9)
    # e itself: the slow closed-loop pole -K_p/K_d = -0.8 1/s
    rate = -np.polyfit(t[500:], np.log(np.abs(e[500:])), 1)[0]
    assert rate == pytest.approx(g.K_p / g.K_d, rel=0.05)


def test_wrong_gravity_bookkeeping_leaves_steady_error():
    # Feeding the plant's hub reaction (beam weight included) as if it were the paper's
    # EI w''(0) subtracts 1/2 m g L cos(theta) twice: a steady offset of ~ that / K_p.
    m = ArmModel(P, 4, 1e-3)
    theta = 0.3
    x = m.equilibrium(theta)
    tau = m.holding_torque(theta)
    for _ in range(8000):
        o = m.outputs(x, tau)
        tau = float(
            pde_torque(
                theta,
                0,
                0,
                o.theta,
                o.theta_dot,
                o.root_moment,
                o.tip_deflection,
                PAPER,
                P,
                root_moment_content="paper",
            )
        )
        x = m.step(x, tau)
    e_ss = theta - x[0]
    expected = -(0.5 * P.m * P.g * P.L * math.cos(theta) + P.M * P.g * o.tip_deflection * math.sin(theta)) / 12000
    assert abs(math.degrees(e_ss)) > 1.0  # degrees of error: the tracking tests would show it
    assert e_ss == pytest.approx(expected, rel=0.1)


def test_pid_anti_windup_and_bumpless_reset():
    pid = PIDLaw(tau_limit=2000.0, batch=3)
    pid.reset(1400.0, batch=3)
    assert np.allclose(pid.step(np.zeros(3), np.zeros(3), 1e-3), 1400.0)
    for _ in range(5000):  # a large persistent error saturates the output
        tau = pid.step(np.full(3, 0.5), np.zeros(3), 1e-3)
    assert np.allclose(tau, 2000.0)
    assert np.all(pid.K_i * pid.integral <= 2000.0 + 1e-9)
    # after the error reverses, the output leaves saturation at once (no wound-up integral)
    tau = pid.step(np.full(3, -0.01), np.zeros(3), 1e-3)
    assert np.all(tau < 2000.0)
    with pytest.raises(ValueError, match="K_i"):
        PIDLaw(K_i=-1.0)


def test_flexible_loop_with_full_cancellation_has_the_hub_poles_of_the_paper_law():
    # With the whole root moment cancelled exactly and no delay, the hub obeys
    # I_m e'' + K_d e' + K_p e = 0 whatever the link does: its sampled poles (the hub-only
    # model of sampled_closed_loop) are among the flexible loop's.
    from flexarm_model import load_params

    rig = load_params()
    z = np.linalg.eigvals(laws.flexible_closed_loop(rig, rig, 12000.0, 3000.0, 0.0, 1.0, 1e-3, 0, math.radians(30)))
    for hub in np.linalg.eigvals(laws.sampled_closed_loop(12000.0, 3000.0, rig.I_m, 1e-3, 0)):
        assert np.min(np.abs(z - hub)) < 3e-3


def test_flexible_loop_certificate_passes_the_damped_profile_and_refuses_with_the_reason():
    from flexarm_model import load_params

    rig = load_params()
    assert laws.check_flexible_loop(rig, 12000.0, 3000.0, 6000.0, 0.5, 1e-3, 3) < 1.0
    # Nearly full cancellation: a root-moment estimate 20 % high over-cancels and feeds the mode.
    with pytest.raises(ValueError, match=r"estimate x1\.2"):
        laws.check_flexible_loop(rig, 12000.0, 3000.0, 6000.0, 0.95, 1e-3, 3)
    with pytest.raises(ValueError, match="unstable"):  # an integral far too strong
        laws.check_flexible_loop(rig, 12000.0, 3000.0, 5e5, 0.5, 1e-3, 3)
    # The paper's law itself (cancel_fraction 1) does not pass it: why it is not the damped law.
    with pytest.raises(ValueError):
        laws.check_flexible_loop(rig, 12000.0, 3000.0, 0.0, 1.0, 1e-3, 3)


def test_partially_cancelled_moment_by_hand():
    from flexarm_control.laws import partially_cancelled_moment

    rm, rm_s, J, acc = 1500.0, 1200.0, 400.0, 0.2
    assert partially_cancelled_moment(rm, rm_s, 1.0, J, acc) == pytest.approx(rm)  # the paper's law
    assert partially_cancelled_moment(rm, rm_s, 0.0, J, acc) == pytest.approx(rm_s - J * acc)
    assert partially_cancelled_moment(rm, rm_s, 0.5, J, acc) == pytest.approx(1200 + 150 - 40)
    out = partially_cancelled_moment(np.array([rm, rm]), np.array([rm_s, 0.0]), 0.5, J, np.array([acc, 0.0]))
    np.testing.assert_allclose(out, [1310.0, 750.0])
