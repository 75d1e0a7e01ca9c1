"""The planner-to-controller trajectory contract under bad transport (docs/CONTRACTS.md).

PlannerCore publishes a plan every 0.1 s on the plan's own time base with
look-ahead; ControllerCore joins it. The transport here delays each message
by up to 300 ms, drops, duplicates and (through the random delays) reorders
them. The reference the controller builds is compared, at every 1 ms, with
the ideal plan: the planner's own closed-form θ_d(t) (CPT, ZVD), or, for SAC,
the reference built from the same decisions delivered on time.
"""

import math

import numpy as np
import pytest

from flexarm_control.core import ControllerConfig, ControllerCore
from flexarm_model import load_params
from flexarm_planner.planner_core import PlannerCore
from flexarm_planner.planners import THETA_DOT_MAX_RAD_S

P = load_params()
DT = 1e-3
THETA0, THETA_T = math.radians(10.0), math.radians(40.0)


def _messages(core: PlannerCore, t_end: float, theta_of_t=None, targets=None, theta0=THETA0):
    """Tick the planner at 10 Hz until t_end: [(publish time, stamp, t, p, v, a)]."""
    targets = {1: THETA_T} if targets is None else targets
    out = []
    for k in range(int(round(t_end / 0.1))):
        now = 0.1 * k
        th = theta0 if theta_of_t is None else theta_of_t(now)
        core.on_joint_state(th, 0.0, 800.0, now)
        core.on_tip_deflection(-0.08, 0.0, now)
        core.on_torque(800.0, now)
        if k in targets:
            assert core.request_target(targets[k], now)[0]
        r = core.tick(now)
        s = r.segment
        out.append((now, r.stamp_s, s.t.copy(), s.theta_d.copy(), s.theta_d_dot.copy(), s.theta_d_ddot.copy()))
    return out


def _deliver(msgs, rng, delay_max=0.3, drop=0.2, dup=0.2):
    """Arrival events (time, message) after random delay, loss and duplication."""
    events = []
    for i, m in enumerate(msgs):
        if i > 0 and rng.random() < drop:
            continue
        events.append((m[0] + rng.uniform(0.0, delay_max), m))
        if rng.random() < dup:
            events.append((m[0] + rng.uniform(0.0, delay_max), m))
    events.sort(key=lambda e: e[0])
    return events


def _reference(events, t_end, theta0=THETA0):
    """The controller's θ_d, θ̇_d, θ̈_d at 1 ms with messages applied at their arrival."""
    ctrl = ControllerCore(P, ControllerConfig())
    out = ctrl.step(0.0, (theta0, 0.0, None, 0.0), None)  # arms, holding the measured angle
    assert out.armed
    n = int(round(t_end / DT))
    ref = np.empty((n, 3))
    j = 0
    for k in range(n):
        t = k * DT
        while j < len(events) and events[j][0] <= t:
            _, (_, stamp, tt, p, v, a) = events[j]
            err = ctrl.set_trajectory(stamp, tt, p, v, a, now=t)
            assert err == "" or err.startswith("older plan"), err  # a late message of the idle hold
            j += 1
        ref[k] = ctrl.reference(t)
    return ref, ctrl


# 40 -> 47 deg: the plan's end time, rounded to the ns, falls inside the last cubic (where θ̈_d
# is not zero); the reference must still stop at θ_T, not dip past it on the way to rest.
@pytest.mark.parametrize("kind", ["cpt", "zvd"])
@pytest.mark.parametrize(("seed", "move_deg"), [(0, (10.0, 40.0)), (1, (10.0, 40.0)), (2, (40.0, 47.0))])
def test_open_loop_plan_is_followed_exactly_despite_delay_loss_duplication_reordering(kind, seed, move_deg):
    # The messages' contract alone: no arm follows the plan here, so none can leave it.
    theta0, theta_T = (math.radians(x) for x in move_deg)
    core = PlannerCore(kind, params=P, stale_timeout_s=0.5, off_plan_rad=math.inf)
    t_end = 1.5 * abs(theta_T - theta0) / THETA_DOT_MAX_RAD_S + 3.0
    msgs = _messages(core, t_end, targets={1: theta_T}, theta0=theta0)
    events = _deliver(msgs, np.random.default_rng(seed))
    assert any(e2[1][0] < e1[1][0] for e1, e2 in zip(events, events[1:])), "no reordering drawn"
    ref, ctrl = _reference(events, t_end, theta0)
    on_time, _ = _reference([(m[0], m) for m in msgs], t_end, theta0)
    # What the transport did changes nothing: the same reference as with every message on time.
    assert np.abs(ref - on_time).max() < 1e-9
    assert ctrl.trajectories_ignored > 0  # duplicates and reordered messages were seen, and ignored
    # And that reference is the plan: the planner's closed form on the plan's time base.
    stamp = msgs[1][1]
    assert stamp == pytest.approx(0.1 + core.plan_lead_s)
    t = np.arange(ref.shape[0]) * DT
    plan = np.stack(core.planner.sample(np.maximum(t - stamp, 0.0)), axis=1)
    plan[t < stamp, 1:] = 0.0
    # Stated bounds (docs/CONTRACTS.md): 1e-8 rad, 1e-5 rad/s; θ̈_d steps where the plan's
    # does (within the 2 ms knot pair at each breakpoint), never beyond the plan's peak.
    err = np.abs(ref[:, 0] - plan[:, 0])
    assert err.max() < 1e-8, f"reference leaves the plan by {math.degrees(err.max()):.2e} deg"
    assert np.abs(ref[:, 1] - plan[:, 1]).max() < 1e-5
    peak = np.abs(plan[:, 2]).max()
    assert np.abs(ref[:, 2]).max() <= 1.01 * peak
    assert ref[-1, 0] == pytest.approx(theta_T, abs=1e-9) and ref[-1, 1] == 0.0


def test_sac_decisions_late_lost_duplicated_stay_close_and_smooth():
    # An open-loop action sequence, so that the on-time and the disturbed runs decide alike.
    k_of = {}

    def policy(_s):
        k = len(k_of)
        k_of[k] = True
        return np.full((1, 1), THETA_DOT_MAX_RAD_S * math.sin(2 * math.pi * k / 40.0), np.float32)

    def run(events_of):
        k_of.clear()
        core = PlannerCore("sac", params=P, policy=policy, stale_timeout_s=0.5)
        core.planner.reach = core.planner.reach.__class__(e_T_deg=-1.0)  # never "reached": decide all along
        msgs = _messages(core, 8.0)
        return _reference(events_of(msgs), 8.0)[0]

    ideal = run(lambda msgs: [(m[0], m) for m in msgs])
    rng = np.random.default_rng(3)
    worst = 0.0
    for _ in range(3):
        ref = run(lambda msgs: _deliver(msgs, rng))
        dev = np.abs(ref[:, 0] - ideal[:, 0]).max()
        worst = max(worst, dev)
        # Never a stop-and-restart of the reference: a late decision is joined within the
        # controller's blend_max_accel (1 rad/s^2), or the decisions' own θ̈_d if larger.
        assert np.abs(ref[:, 2]).max() <= 1.05 * max(1.0, np.abs(ideal[:, 2]).max())
        print(
            f"SAC: max deviation {math.degrees(dev):.3f} deg, peak acc {np.abs(ref[:, 2]).max():.2f} "
            f"(on time {np.abs(ideal[:, 2]).max():.2f}) rad/s^2"
        )
    # Stated bound (docs/CONTRACTS.md): a decision that is late follows the continuation of
    # the last one; with delays up to 300 ms and 20 % loss, and commands sweeping +-5 deg/s
    # every 4 s (far harder than a trained policy), the reference stays within 1.5 deg.
    assert math.degrees(worst) < 1.5


def test_a_target_during_an_open_loop_move_follows_on_at_rest_without_a_blend():
    from flexarm_planner.planners import make_planner

    theta_2 = math.radians(25.0)
    core = PlannerCore("zvd", params=P, stale_timeout_s=0.5, off_plan_rad=math.inf)  # no arm here
    msgs = _messages(core, 20.0, targets={1: THETA_T, 30: theta_2})
    assert len({m[1] for m in msgs[1:]}) == 1  # one plan: the second move is chained onto it
    ref, _ = _reference(_deliver(msgs, np.random.default_rng(5)), 20.0)
    first, second = (make_planner("zvd", params=P) for _ in range(2))
    first.reset(THETA0, THETA_T)
    second.reset(THETA_T, theta_2)
    stamp, T1 = msgs[1][1], first.total_duration_s
    t = np.arange(ref.shape[0]) * DT
    plan = np.where(
        t - stamp < T1, first.sample(np.maximum(t - stamp, 0.0))[0], second.sample(np.maximum(t - stamp - T1, 0.0))[0]
    )
    assert np.abs(ref[:, 0] - plan).max() < 1e-8
    assert np.abs(ref[:, 2]).max() <= 1.05 * max(np.abs(first.sample(t)[2]).max(), np.abs(second.sample(t)[2]).max())
    assert ref[-1, 0] == pytest.approx(theta_2, abs=1e-9)
