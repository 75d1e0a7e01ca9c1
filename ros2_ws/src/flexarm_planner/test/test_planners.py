"""CPT and ZV/ZVD shapers against independent references."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from flexarm_model import load_params
from flexarm_planner.planners import (
    THETA_DOT_MAX_RAD_S,
    CubicPlanner,
    InputShaper,
    PlannerError,
    SACPlanner,
    ShapedCubicPlanner,
    cubic_duration_s,
    first_mode,
    make_planner,
    validate_angle,
)


def _run(planner, theta0, theta_T, extra_s=5.0):
    planner.reset(theta0, theta_T)
    segs = []
    while planner.t_s < planner.total_duration_s + extra_s:
        segs.append(planner.step())
    t = np.concatenate([s.t[:-1] for s in segs])
    return (
        t,
        *(np.concatenate([getattr(s, k)[:-1] for s in segs]) for k in ("theta_d", "theta_d_dot", "theta_d_ddot")),
    )


def test_cpt_endpoints_speed_and_duration():
    p = CubicPlanner(n_samples=100)
    a, b = math.radians(10), math.radians(80)
    t, th, v, acc = _run(p, a, b)
    T = 1.5 * (b - a) / THETA_DOT_MAX_RAD_S  # 21 s for 70 deg at 5 deg/s
    assert p.duration_s == pytest.approx(T) and T == pytest.approx(21.0)
    assert th[0] == pytest.approx(a) and th[-1] == pytest.approx(b)
    assert np.max(np.abs(v)) == pytest.approx(THETA_DOT_MAX_RAD_S, rel=1e-4)
    # velocity and acceleration are the derivatives of the position (finite differences)
    dt = t[1] - t[0]
    assert np.allclose(np.gradient(th, dt)[5:-5], v[5:-5], atol=1e-5)
    inside = (t > 0.05) & (t < T - 0.05)
    assert np.allclose(np.gradient(v, dt)[inside], acc[inside], atol=1e-5)
    # zero velocity at both ends, monotone
    assert v[0] == 0.0 and abs(v[-1]) == 0.0 and np.all(np.diff(th) >= -1e-15)


def test_segments_are_contiguous():
    p = CubicPlanner(n_samples=10)
    p.reset(0.5, 0.2)
    s1, s2 = p.step(), p.step()
    assert s1.t[-1] == pytest.approx(s2.t[0])
    assert s1.theta_d[-1] == pytest.approx(s2.theta_d[0])
    assert s1.t.size == 11 and s1.t[-1] - s1.t[0] == pytest.approx(0.1)


def test_min_duration_for_tiny_moves():
    assert cubic_duration_s(math.radians(0.1)) == 1.0
    assert cubic_duration_s(math.radians(90)) == pytest.approx(27.0)


def test_shaper_amplitudes_and_times():
    w, z = 9.74, 0.01
    K = math.exp(-z * math.pi / math.sqrt(1 - z * z))
    zv = InputShaper.design("zv", w, z)
    zvd = InputShaper.design("zvd", w, z)
    assert zv.amplitudes.sum() == pytest.approx(1.0) and zvd.amplitudes.sum() == pytest.approx(1.0)
    assert zv.amplitudes[1] / zv.amplitudes[0] == pytest.approx(K)
    assert zv.times_s[1] == pytest.approx(math.pi / (w * math.sqrt(1 - z * z)))
    assert zvd.times_s[2] == pytest.approx(2 * zv.times_s[1])
    assert zv.residual_vibration(w) < 1e-12 and zvd.residual_vibration(w) < 1e-12
    # ZVD is robust: at +-10 % frequency error its residual is far below ZV's
    assert zvd.residual_vibration(1.1 * w) < 0.3 * zv.residual_vibration(1.1 * w)


def _sdof_residual(acc_fn, T_end, w, z):
    """Independent reference: damped oscillator x'' + 2zw x' + w^2 x = -a(t) (a base-acceleration),
    integrated by scipy; returns the residual amplitude after T_end."""
    sol = solve_ivp(
        lambda t, y: [y[1], -2 * z * w * y[1] - w * w * y[0] - acc_fn(t)],
        (0, T_end + 6.0),
        [0.0, 0.0],
        max_step=2e-3,
        rtol=1e-9,
        atol=1e-12,
        dense_output=True,
    )
    tt = np.linspace(T_end + 1.0, T_end + 6.0, 4000)
    x, xd = sol.sol(tt)
    return float(np.max(np.sqrt(x**2 + (xd / w) ** 2) * np.exp(z * w * (tt - tt[0]))))


@pytest.mark.parametrize("kind", ["zv", "zvd"])
def test_shaped_cpt_cancels_residual_vibration_of_the_tuned_mode(kind):
    w, z = 9.74, 0.01
    a, b = 0.2, 1.2
    cpt = CubicPlanner()
    cpt.reset(a, b)
    sh = make_planner(kind, shaper_omega_rad_s=w, shaper_zeta=z)
    sh.reset(a, b)
    r_cpt = _sdof_residual(lambda t: float(cpt.sample(np.array([t]))[2][0]), cpt.total_duration_s, w, z)
    r_sh = _sdof_residual(lambda t: float(sh.sample(np.array([t]))[2][0]), sh.total_duration_s, w, z)
    assert r_cpt > 1e-5  # the plain cubic leaves vibration (its acceleration jumps)
    assert r_sh < 0.02 * r_cpt  # the shaper removes it


def test_shaped_respects_speed_limit_and_range():
    p = load_params()
    sh = make_planner("zvd", params=p, n_samples=100)
    assert isinstance(sh, ShapedCubicPlanner)
    t, th, v, _ = _run(sh, math.radians(80), math.radians(10))
    assert np.max(np.abs(v)) <= THETA_DOT_MAX_RAD_S * (1 + 1e-9)
    assert th.min() >= math.radians(10) - 1e-12 and th.max() <= math.radians(80) + 1e-12
    assert th[-1] == pytest.approx(math.radians(10))


def test_first_mode_is_the_clamped_tip_mass_mode():
    p = load_params()
    w, z = first_mode(p, "clamped")
    # textbook: cantilever with tip mass, Rayleigh estimate k = 3EI/L^3, m_eff = M + 0.2357 m
    w_rayleigh = math.sqrt(3 * p.EI / p.L**3 / (p.M + 0.2357 * p.m))
    assert w == pytest.approx(w_rayleigh, rel=0.02)
    assert z == p.zeta
    wp, _ = first_mode(p, "pinned")
    assert wp > w  # a free hub stiffens the first mode


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf"), -0.01, math.pi / 2 + 1e-6, "abc", None])
def test_validate_angle_refuses(bad):
    with pytest.raises(PlannerError):
        validate_angle("target", bad)


@settings(max_examples=300, deadline=None)
@given(st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=5), st.none(), st.integers(-10, 10)))
def test_validate_angle_never_crashes_and_only_accepts_the_range(x):
    try:
        v = validate_angle("target", x)
    except PlannerError:
        return
    assert 0.0 <= v <= math.pi / 2 and math.isfinite(v)


def test_sac_planner_integrates_velocity_and_clips_range():
    const = lambda s: np.array([[THETA_DOT_MAX_RAD_S]], dtype=np.float32)  # noqa: E731  always full speed up
    from flexarm_planner.planners import Observation

    p = SACPlanner(const, n_samples=10)
    p.reset(math.radians(89.8), math.radians(90))
    obs = Observation(math.radians(89.8), 0.0, 100.0, -0.01, 0.0)
    s = p.step(obs)
    assert s.theta_d.max() <= math.pi / 2
    assert s.theta_d[0] == pytest.approx(math.radians(89.8))
    assert np.all(s.theta_d_ddot == 0.0)
    with pytest.raises(PlannerError):
        p.step(Observation(float("nan"), 0.0, 0.0, 0.0, 0.0))
    bad = SACPlanner(lambda s: np.array([[np.nan]]), n_samples=10)
    bad.reset(0.5, 0.6)
    with pytest.raises(PlannerError):
        bad.step(obs)


def test_residual_off_plans_the_zvd_reference_and_refuses_the_paper_task():
    # The ablation's control (flexarm evaluate --residual-off): the shipped residual policy with its
    # output zeroed must plan the ZVD-shaped CPT written out here, sum_k A_k theta_cpt(t - t_k).
    from flexarm_planner.planners import Observation
    from flexarm_planner.policy import PolicyLoadError, ResidualOff, default_policy_stem, load_policy

    params = load_params()
    policy = ResidualOff(load_policy(default_policy_stem()))
    p = make_planner("sac", params=params, policy=policy)
    theta0, theta_T = math.radians(40.0), math.radians(47.0)
    p.reset(theta0, theta_T)
    w, z = first_mode(params, "clamped")
    K = math.exp(-z * math.pi / math.sqrt(1 - z * z))
    half = math.pi / (w * math.sqrt(1 - z * z))
    T = 1.5 * (theta_T - theta0) / THETA_DOT_MAX_RAD_S

    def zvd(t):
        out = 0.0
        for a, tk in zip(np.array([1.0, 2 * K, K * K]) / (1 + K) ** 2, (0.0, half, 2 * half)):
            s = np.clip((t - tk) / T, 0.0, 1.0)
            out = out + a * (theta0 + (theta_T - theta0) * (3 * s**2 - 2 * s**3))
        return out

    far = Observation(theta0, 0.0, 800.0, -0.08, 0.0)  # never inside the reach band: the planner keeps planning
    for _ in range(int(np.ceil((T + 2 * half) / 0.1))):
        seg = p.step(far)
        np.testing.assert_allclose(seg.theta_d, zvd(seg.t), atol=1e-12)
    velocity_task = type("P", (), {"metadata": {"task": "velocity"}, "backend": "x"})()
    with pytest.raises(PolicyLoadError, match="residual_zvd"):
        ResidualOff(velocity_task)
