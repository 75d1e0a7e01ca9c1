"""The 1 kHz trajectory interpolator: smooth theta_d_ddot, replanning blends, hold, refusals."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flexarm_control.interpolator import TrajectoryError, TrajectoryInterpolator, _eval, quintic_coeffs


def test_quintic_matches_boundary_conditions():
    c = quintic_coeffs(0.1, 0.2, -0.3, 0.5, -0.1, 0.4, 0.7)
    assert np.allclose(_eval(c, 0.0), (0.1, 0.2, -0.3))
    assert np.allclose(_eval(c, 0.7), (0.5, -0.1, 0.4))


def test_holds_when_no_trajectory():
    it = TrajectoryInterpolator()
    with pytest.raises(TrajectoryError):
        it.sample(0.0)
    it.hold(0.4)
    assert it.sample(12.3) == (0.4, 0.0, 0.0)


def _run_planner(it, t_end, f, jitter=0.0, seed=0):
    """Replan every 0.1 s with 11 knots of f over the next 0.1 s; sample at 1 kHz."""
    rng = np.random.default_rng(seed)
    out = []
    knots = np.linspace(0, 0.1, 11)
    for k in range(int(t_end * 1000)):
        t = k * 1e-3
        if k % 100 == 0:
            t0 = t + jitter * rng.uniform(-1, 1)
            p, v, a = f(t0 + knots)
            it.set_trajectory(t0, knots, p, v, a, now=t)
        out.append(it.sample(t))
    return np.array(out)


def test_exact_on_polynomial_and_smooth_on_replans():
    it = TrajectoryInterpolator()
    it.hold(0.2)

    def f(t):  # a cubic: quintics reproduce it
        return (0.2 + 0.05 * t**3, 0.15 * t**2, 0.3 * t)

    out = _run_planner(it, 2.0, f, jitter=0.003)
    t = np.arange(out.shape[0]) * 1e-3
    p, v, a = f(t)
    late = t > 0.2
    assert np.allclose(out[late, 0], p[late], atol=2e-6)
    # theta_d_ddot continuous: no sample-to-sample jump bigger than jerk * dt allows
    assert np.max(np.abs(np.diff(out[:, 2]))) < 0.05


def test_no_acceleration_step_when_trajectory_starts_or_stops():
    it = TrajectoryInterpolator(blend_time=0.05, stop_time=0.5)
    it.hold(0.3)
    # a ramp at 5 deg/s that starts abruptly (velocity step in the plan) and then stops coming
    v = math.radians(5)
    out = []
    for k in range(3000):
        t = k * 1e-3
        if k % 100 == 0 and t < 1.0:
            kn = np.linspace(0, 0.1, 11)
            it.set_trajectory(t, kn, 0.3 + v * (t + kn), np.full(11, v), np.zeros(11), now=t)
        out.append(it.sample(t))
    out = np.array(out)
    assert np.all(np.isfinite(out))
    # The plan's velocity step is spread over the 50 ms blend: bounded jerk
    # (quintic peak 60 dv / T^2 ~ 2100 rad/s^3), so theta_d_ddot moves < 2.5 rad/s^2 per ms ...
    assert np.max(np.abs(np.diff(out[:, 2]))) < 2.5
    # ... and it is continuous: 100x finer sampling, ~100x smaller increments.
    it2 = TrajectoryInterpolator(blend_time=0.05)
    it2.hold(0.3)
    kn = np.linspace(0, 0.1, 11)
    it2.set_trajectory(0.0, kn, 0.3 + v * kn, np.full(11, v), np.zeros(11), now=0.0)
    fine = np.array([it2.sample(t) for t in np.arange(0.0, 0.2, 1e-5)])
    assert np.max(np.abs(np.diff(fine[:, 2]))) < 2.5e-2
    assert out[-1, 1] == 0.0 and out[-1, 2] == 0.0  # came to rest after the plan stopped
    assert np.all(np.diff(out[:, 0]) >= -1e-12)  # no overshoot back


@pytest.mark.parametrize(
    "times,pos,msg",
    [
        ([0.0, 0.1], [0.1, float("nan")], "non-finite"),
        ([0.1, 0.05], [0.1, 0.2], "strictly increasing"),
        ([0.0, 0.1], [0.1, 2.0], "joint range"),
        ([0.0], [0.1, 0.2], "one time per position"),
    ],
)
def test_refuses_malformed_and_keeps_previous(times, pos, msg):
    it = TrajectoryInterpolator(theta_min=0.0, theta_max=math.pi / 2)
    it.hold(0.5)
    with pytest.raises(TrajectoryError, match=msg):
        it.set_trajectory(0.0, times, pos, now=0.0)
    assert it.sample(1.0) == (0.5, 0.0, 0.0)


@settings(max_examples=100, deadline=None)
@given(
    st.lists(
        st.tuples(st.floats(0.005, 0.2), st.floats(0.0, 1.5), st.floats(-0.2, 0.2), st.floats(-1.0, 1.0)),
        min_size=1,
        max_size=8,
    ),
    st.floats(0.0, 0.15),
)
def test_property_reference_is_C2_and_finite(knots, now):
    it = TrajectoryInterpolator(blend_time=0.02, theta_min=0.0, theta_max=1.6)
    it.hold(0.7)
    p0 = it.sample(now)
    times = np.cumsum([k[0] for k in knots])
    it.set_trajectory(0.0, times, [k[1] for k in knots], [k[2] for k in knots], [k[3] for k in knots], now=now)
    # starts where the old reference was (p, v, a), no jump
    assert np.allclose(it.sample(now), p0, atol=1e-9)
    # continuous p, v, a across every segment boundary, including the rest segment's end
    bounds = list(it._starts) + [it._segments[-1].t1]
    eps = 1e-12
    # |jerk| bound of the quintics, for the 2 eps window
    jerk = max(
        6 * abs(g.c[3]) + 24 * abs(g.c[4]) * (g.t1 - g.t0) + 60 * abs(g.c[5]) * (g.t1 - g.t0) ** 2 for g in it._segments
    )
    for tb in bounds[1:]:
        a, b = np.array(it.sample(tb - eps)), np.array(it.sample(tb + eps))
        scale = 1.0 + np.abs(a)
        assert np.all(np.abs(a - b) <= 1e-5 * scale + 4 * jerk * eps), (tb, a, b)
    ts = np.linspace(now, bounds[-1] + 0.1, 400)
    s = np.array([it.sample(t) for t in ts])
    assert np.all(np.isfinite(s))
    assert s[-1, 1] == 0.0 and s[-1, 2] == 0.0
