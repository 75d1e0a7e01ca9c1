"""The planner node's core: refusal of bad targets, staleness, holding."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flexarm_model import load_params
from flexarm_planner.planner_core import ERROR, OK, PlannerCore
from flexarm_planner.planners import THETA_DOT_MAX_RAD_S

P = load_params()


def _core(kind="cpt", policy=None):
    c = PlannerCore(kind, params=P, policy=policy, stale_timeout_s=0.5)
    return c


def _feed(c, t, theta=0.5):
    c.on_joint_state(theta, 0.0, 800.0, t)
    c.on_tip_deflection(-0.08, 0.0, t)
    c.on_torque(800.0, t)


def _on_plan(c, t):
    """θ of an arm that follows the current open-loop plan exactly, at sample time t."""
    if not math.isfinite(c.plan_stamp_s):
        return c.theta_hold
    t_local = min(max(t - c.plan_stamp_s - c._offset_s, 0.0), c.planner.total_duration_s)
    return float(c.planner.sample(np.array([t_local]))[0][0])


def _move_on_plan(kind, ticks, target=1.0):
    """A core moving from 0.5 rad to ``target``, ``ticks`` ticks (0.1 s each) in with the arm on
    the plan: (core, the next tick's time, the last tick's result)."""
    c = _core(kind)
    _feed(c, 0.0, theta=0.5)
    assert c.request_target(target, 0.0)[0]
    t, r = 0.0, None
    for _ in range(ticks):
        _feed(c, t, theta=_on_plan(c, t))
        r = c.tick(t)
        assert r.state == "moving"
        t = round(t + 0.1, 10)
    return c, t, r


def test_waits_for_joint_states_and_refuses_targets_before():
    c = _core()
    assert c.tick(0.0).segment is None
    ok, msg = c.request_target(0.3, 0.0)
    assert not ok and "joint_states" in msg


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf"), -0.001, math.radians(90.01), 10.0])
@pytest.mark.parametrize("kind", ["cpt", "zvd", "sac"])
def test_bad_target_refused_nothing_moves(bad, kind):
    policy = (lambda s: np.full((1, 1), THETA_DOT_MAX_RAD_S, np.float32)) if kind == "sac" else None
    c = _core(kind, policy)
    _feed(c, 0.0, theta=0.5)
    before = c.tick(0.0)
    ok, msg = c.request_target(bad, 0.05)
    assert not ok and "refused" in msg and "nothing moves" in msg
    assert c.last_refusal == msg
    for k in range(5):
        _feed(c, 0.1 * (k + 1), theta=0.5)
        r = c.tick(0.1 * (k + 1))
        assert r.state == "idle"
        np.testing.assert_array_equal(r.segment.theta_d, before.segment.theta_d)
        assert np.all(r.segment.theta_d_dot == 0.0)


def test_refused_target_does_not_disturb_a_running_move():
    c = _core("cpt")
    _feed(c, 0.0)
    assert c.request_target(0.8, 0.0)[0]
    c.tick(0.0)
    plan_t = c.planner.t_s
    assert not c.request_target(float("nan"), 0.1)[0]
    assert c.theta_T == 0.8 and c.moving and c.planner.t_s == plan_t
    _feed(c, 0.1)
    r = c.tick(0.1)
    assert r.state == "moving" and r.segment.theta_d[-1] > 0.5


def test_good_move_reaches_target_then_idles():
    c = _core("cpt")
    _feed(c, 0.0, theta=0.5)
    assert c.request_target(0.6, 0.0)[0]
    t, last = 0.0, None
    for _ in range(200):
        _feed(c, t, theta=_on_plan(c, t))
        last = c.tick(t)
        t += 0.1
        if last.state == "settled":
            break
    assert last.state == "settled" and last.segment.theta_d[-1] == pytest.approx(0.6)
    r = c.tick(t)
    assert r.state == "idle" and np.all(r.segment.theta_d == pytest.approx(0.6))


def test_stale_inputs_hold_theta_d_and_report_error():
    policy = lambda s: np.full((1, 1), THETA_DOT_MAX_RAD_S, np.float32)  # noqa: E731
    c = _core("sac", policy)
    _feed(c, 0.0)
    assert c.request_target(1.0, 0.0)[0]
    r1 = c.tick(0.0)
    i1 = r1.interval
    assert r1.level == OK and i1.theta_d[-1] > i1.theta_d[0]
    c.on_joint_state(0.51, 0.0, 800.0, 0.1)  # tip and torque not refreshed
    r2 = c.tick(0.9)
    assert r2.level == ERROR and "tip_deflection" in r2.message and r2.state == "holding"
    assert np.all(r2.segment.theta_d == pytest.approx(i1.theta_d[-1]))
    assert np.all(r2.segment.theta_d_dot == 0.0)
    assert r2.stamp_s == 0.9 and r2.segment.t[0] == 0.0  # a new plan: stop here, from now
    _feed(c, 1.0)
    r3 = c.tick(1.0)  # fresh again: a new plan from where it held
    assert r3.level == OK and r3.segment.theta_d[0] == pytest.approx(i1.theta_d[-1])
    assert r3.stamp_s == 1.0


def test_nonfinite_measurements_are_dropped_not_used():
    c = _core("sac", lambda s: np.zeros((1, 1), np.float32))
    _feed(c, 0.0)
    assert not c.on_joint_state(float("nan"), 0.0, 0.0, 0.1)
    assert not c.on_tip_deflection(float("inf"), 0.0, 0.1)
    assert not c.on_torque(float("nan"), 0.1)
    assert c.joint.value[0] == 0.5 and c.dropped["joint_states"] == 1


def test_tip_rate_from_positions_when_message_has_none():
    c = _core("sac", lambda s: np.zeros((1, 1), np.float32))
    c.on_tip_deflection(-0.080, None, 1.0)
    c.on_tip_deflection(-0.079, None, 1.001)
    assert c.tip_rate() == pytest.approx(1.0)


def test_fitted_tip_rate_survives_repeated_reordered_and_sparse_samples():
    c = _core("sac", lambda s: np.zeros((1, 1), np.float32))
    for k in range(10):
        c.on_tip_deflection(0.001 * k, None, 1.0 + 1e-3 * k)
    c.on_tip_deflection(0.009, None, 1.009)  # the same instant again (a burst on receipt)
    c.on_tip_deflection(0.5, None, 1.002)  # reordered: older than the newest, not fitted
    assert c.tip_rate() == pytest.approx(1.0)
    s = _core("sac", lambda s: np.zeros((1, 1), np.float32))
    s.on_tip_deflection(0.0, None, 1.0)
    assert math.isnan(s.tip_rate())
    s.on_tip_deflection(0.01, None, 1.05)  # 50 ms apart: outside the window, still a rate
    assert s.tip_rate() == pytest.approx(0.2)


def test_fitted_tip_rate_rejects_tracker_noise():
    # A 1.55 Hz ring of 5 mm seen through the tracker's 15 um noise at 1 kHz: the fitted rate
    # follows the analytic derivative (10 ms late: the window's centre) within 0.1 cm/s, where a
    # 1 ms difference of the same samples is off by about 2 cm/s.
    c = _core("sac", lambda s: np.zeros((1, 1), np.float32))
    rng = np.random.default_rng(3)
    w_n, amp = 2 * np.pi * 1.55, 5e-3
    t = 2.0 + 1e-3 * np.arange(200)
    w = amp * np.sin(w_n * t) + 1.5e-5 * rng.standard_normal(t.size)
    errors, diffs = [], []
    for k in range(t.size):
        c.on_tip_deflection(w[k], None, t[k])
        if k >= 20:
            truth = amp * w_n * np.cos(w_n * (t[k] - 0.0095))
            errors.append(c.tip_rate() - truth)
            diffs.append((w[k] - w[k - 1]) / 1e-3 - truth)
    assert np.sqrt(np.mean(np.square(errors))) < 1e-3
    assert np.sqrt(np.mean(np.square(diffs))) > 1e-2


@settings(max_examples=200, deadline=None)
@given(st.floats(allow_nan=True, allow_infinity=True))
def test_any_float_target_is_either_a_valid_move_or_refused(x):
    c = _core("cpt")
    _feed(c, 0.0)
    ok, _ = c.request_target(x, 0.0)
    assert ok == (math.isfinite(x) and 0.0 <= x <= math.pi / 2)
    r = c.tick(0.0)
    assert np.all(np.isfinite(r.segment.theta_d)) and np.all(
        (r.segment.theta_d >= 0) & (r.segment.theta_d <= math.pi / 2)
    )


def test_the_same_target_again_mid_move_does_not_restart_the_move():
    c = _core("cpt", None)
    _feed(c, 0.0, math.radians(10.0))
    ok, _ = c.request_target(math.radians(60.0), 0.0)
    assert ok
    res = []
    for k in range(1, 40):
        _feed(c, 0.1 * k, _on_plan(c, 0.1 * k))
        res.append(c.tick(0.1 * k))
    ok, msg = c.request_target(math.radians(60.0), 4.0)  # a client retrying
    assert ok and "already moving" in msg
    _feed(c, 4.0, _on_plan(c, 4.0))
    nxt = c.tick(4.0)
    # the plan goes on: same time base, and its knots are the old plan's (no re-plan from rest)
    assert nxt.stamp_s == res[-1].stamp_s == res[0].stamp_s
    old = res[-1].segment
    common = np.isin(np.round(old.t, 9), np.round(nxt.segment.t, 9))
    assert common.sum() > 10
    assert np.allclose(
        old.theta_d[common], nxt.segment.theta_d[np.isin(np.round(nxt.segment.t, 9), np.round(old.t, 9))]
    )


def test_sample_time_is_the_stamp_unless_missing_or_ahead():
    from flexarm_planner.planner_core import sample_time

    assert sample_time(10.001, 10.2) == 10.001  # late in arriving: still its own time
    assert sample_time(0.0, 10.2) == 10.2  # unstamped: on receipt
    assert sample_time(11.0, 10.2) == 10.2  # from the future: on receipt
    assert sample_time(10.22, 10.2) == 10.22  # within the clock tolerance


def test_tip_rate_from_stamps_survives_a_burst():
    # Ten tracker samples 1 ms apart drained at one receive instant: differenced on their stamps
    # the rate is right; on the receive time every difference would be 0/0.
    from flexarm_planner.planner_core import PlannerCore, sample_time

    core = PlannerCore("cpt")
    for k in range(10):
        core.on_tip_deflection(-0.1 + 0.2e-3 * k, None, sample_time(5.0 + 1e-3 * k, 5.02))
    assert core.tip_rate() == pytest.approx(0.2, rel=1e-6)  # m/s


def test_a_new_core_takes_over_the_measurements_and_the_held_angle_at_rest_only():
    old = _core("cpt")
    old.on_joint_state(0.4, 0.0, 100.0, 0.0)
    old.tick(0.0)
    new = _core("zvd")
    new.take_over(old)
    assert new.tick(0.1).state == old.tick(0.1).state
    assert new.status()["theta_d"] == pytest.approx(old.status()["theta_d"])
    ok, _ = old.request_target(0.6, 0.2)
    old.tick(0.2)
    assert ok and old.status()["moving"]
    with pytest.raises(ValueError, match="while a move"):
        _core("zvd").take_over(old)
    with pytest.raises(ValueError, match="stale_timeout_s"):
        new.configure(stale_timeout_s=float("nan"))
    new.count_dropped("joint_states")
    assert new.status()["dropped"] == {"joint_states": 1}


@pytest.mark.parametrize("kind", ["cpt", "zvd"])
def test_a_long_stale_spell_mid_move_holds_where_the_reference_stopped(kind):
    # The held angle is the plan's value when the inputs went stale, on every stale tick
    # (not the plan re-sampled on the hold's time base: it read the plan's start, 0.3 rad
    # back, and the controller refused the recovered plan as unreachable).
    c, t, r = _move_on_plan(kind, 40)  # 4 s into the move, the arm on the plan
    t_stale = t + 0.6  # the first tick with the inputs stale: the reference ran on until then
    expected = float(c.planner.sample(np.array([t_stale - r.stamp_s]))[0][0])
    assert 0.6 < expected < 0.95  # well away from the start (0.5) and the target
    held = []
    for k in range(10):  # no input for 1.6 s: stale from the first tick past 0.5 s
        r = c.tick(t_stale + 0.1 * k)
        assert r.state == "holding" and r.level == ERROR
        held.append(r.segment.theta_d[0])
    assert held == pytest.approx([expected] * 10, abs=1e-9)
    _feed(c, t + 1.7)
    r = c.tick(t + 1.7)  # fresh again: a new plan from the held angle
    assert r.state == "moving" and r.segment.theta_d[0] == pytest.approx(expected, abs=1e-9)


@pytest.mark.parametrize("kind", ["cpt", "zvd"])
def test_a_move_the_arm_stopped_following_ends_and_holds_where_the_arm_is(kind):
    # The controller held after a safe state mid-move (it re-arms where the arm is): the rest of
    # the plan cannot be joined, and the move must not resume by itself once it re-arms.
    c, t, _ = _move_on_plan(kind, 20)  # 2 s on the plan
    stuck = _on_plan(c, t)
    assert 0.5 < stuck < 1.0
    results, off_at = [], {}
    for _ in range(40):  # the arm stays while the plan runs on
        if c.moving:
            off_at[t] = abs(_on_plan(c, t) - stuck)  # how far off the plan it is at t
        _feed(c, t, theta=stuck)
        results.append((t, c.tick(t)))
        t = round(t + 0.1, 10)
    ended = [(tt, r) for tt, r in results if r.level == ERROR]
    assert len(ended) == 1, [r.message for _, r in results]
    t_end, r = ended[0]
    assert r.state == "holding" and "ended at" in r.message and "send the target again" in r.message
    assert r.segment.theta_d == pytest.approx([stuck]) and r.segment.theta_d_dot == pytest.approx([0.0])
    assert r.stamp_s == pytest.approx(t_end)  # a new plan from now: the hold
    # It waited for the arm to stay 5 deg off for 1 s of sample time.
    first_off = min(tt for tt, off in off_at.items() if off > math.radians(5.0))
    assert t_end - first_off >= 1.0 - 1e-9
    after = [rr for tt, rr in results if tt > t_end]
    assert after and all(rr.state == "idle" and rr.segment.theta_d == pytest.approx([stuck]) for rr in after)
    assert not c.moving and c.status()["moves_ended_off_plan"] == 1 and "ended at" in c.status()["last_refusal"]
    # The next target starts from where the arm is.
    ok, text = c.request_target(0.3, t)
    assert ok and f"{math.degrees(stuck):.2f} deg -> " in text


@pytest.mark.parametrize("kind", ["cpt", "zvd"])
def test_samples_that_waited_in_a_queue_are_no_arm_off_the_plan(kind):
    # Under load the planner reads /joint_states 0.4 s late: compared with θ_d now, an arm on
    # the plan would look 10 deg behind at 25 deg/s. Compared at each sample's stamp it is on it.
    c = _core(kind)
    _feed(c, 0.0, theta=0.5)
    assert c.request_target(1.2, 0.0)[0]
    t, lag, last = 0.0, 0.4, None
    for _ in range(400):
        ts = max(t - lag, 0.0)
        _feed(c, ts, theta=_on_plan(c, ts))
        last = c.tick(t)
        assert last.level != ERROR, last.message
        t = round(t + 0.1, 10)
        if last.state == "settled":
            break
    assert last.state == "settled" and c.status()["moves_ended_off_plan"] == 0


SECOND = "/joint_states: sensor_msgs/msg/JointState from /rogue (allowed: can_sensors)"


@pytest.mark.parametrize("kind", ["cpt", "zvd", "sac"])
def test_no_target_is_taken_while_a_second_source_is_on_an_input(kind):
    policy = (lambda s: np.zeros((1, 1), np.float32)) if kind == "sac" else None
    c = _core(kind, policy)
    _feed(c, 0.0, theta=0.5)
    c.configure(second_sources=SECOND)
    ok, msg = c.request_target(0.8, 0.0)
    assert not ok and "second source" in msg and "/rogue" in msg and "nothing moves" in msg
    r = c.tick(0.1)
    assert r.state == "idle" and r.segment.theta_d == pytest.approx([0.5])
    assert c.status()["second_sources"] == SECOND
    c.configure(second_sources="")  # gone from the graph: targets are taken again
    assert c.request_target(0.8, 0.2)[0]


@pytest.mark.parametrize("kind", ["cpt", "zvd"])
def test_an_open_loop_move_goes_on_along_its_plan_while_a_second_source_is_there(kind):
    # A rogue stream 10 deg away from the arm for 3 s: without the check the move would end
    # "off the plan" and hold at the rogue's angle. The plan needs no measurement: it goes on.
    c, t, _ = _move_on_plan(kind, 20)
    c.configure(second_sources=SECOND)
    for _ in range(30):
        _feed(c, t, theta=_on_plan(c, t) + math.radians(10.0))
        r = c.tick(t)
        assert r.level != ERROR and r.state in ("moving", "settled"), r.message
        t = round(t + 0.1, 10)
    assert c.moving or r.state == "settled"
    assert c.status()["moves_ended_off_plan"] == 0


def test_a_sac_move_holds_while_a_second_source_is_there():
    c = _core("sac", lambda s: np.full((1, 1), 0.5, np.float32))
    _feed(c, 0.0, theta=0.5)
    assert c.request_target(1.0, 0.0)[0]
    for k in range(5):
        _feed(c, 0.1 * k, theta=0.5)
        assert c.tick(0.1 * k).state == "moving"
    c.configure(second_sources=SECOND)
    _feed(c, 0.5, theta=0.5)
    r = c.tick(0.5)
    assert r.state == "holding" and r.level == ERROR and "second source" in r.message
    assert r.segment.theta_d_dot == pytest.approx([0.0])


def test_fitted_tip_rate_uses_the_policys_window():
    # A ramp of 0.2 m/s for 60 ms, then flat for 40 ms: a 20 ms fit sees only the flat part; the
    # window of a policy trained with 80 ms (its metadata) fits the last 80 samples, as np.polyfit does.
    class _Policy:
        def __init__(self, window):
            self.metadata = {"config": {"env": {"task": "velocity", "tip_rate_window_s": window}}}

        def __call__(self, s):
            return np.zeros((1, 1), np.float32)

    t = 1.0 + 1e-3 * np.arange(100)
    w = 0.2 * np.minimum(t - t[0], 0.06)
    for window, n in ((0.02, 20), (0.08, 80)):
        c = _core("sac", _Policy(window))
        for k in range(t.size):
            c.on_tip_deflection(w[k], None, t[k])
        assert c.tip_rate() == pytest.approx(np.polyfit(t[-n:], w[-n:], 1)[0], abs=1e-9)
    assert _core("sac", lambda s: np.zeros((1, 1), np.float32)).planner.tip_rate_window_s == 0.02  # older policies
