"""rig_loop's real-time sample timing, and the real-time graphs' controller on it.

The timing model is checked by hand (which sample the controller gets, how often none), then
the closed loop: the real-time graph dived within a second of arming at 0 deg with the shipped
disturbance state; the graphs' profiles (damped + realtime) must hold there, also on plants
20 % off (benchmarks/bench_loop_timing.py has the full table).
"""

import collections
import dataclasses
import math

import numpy as np
import pytest

from flexarm_control.config import controller_config
from flexarm_experiments.rig_loop import LoopDelays, RigLoop, SchedulePlanner, make_rig_loop
from flexarm_experiments.sim_loop import cpt
from flexarm_model.params import load_params, perturbed

P = load_params()


def _probe(delays: LoopDelays, n: int = 4000):
    loop = RigLoop.__new__(RigLoop)  # only the timing model: no plant, no core
    loop.delays = delays.validate()
    loop._joints, loop._joint_latest = collections.deque(), None
    loop._miss = np.random.default_rng(delays.seed)
    got = []
    for k in range(n):
        t = k * 1e-3
        j, new = loop._joint_for_controller((float(k), 0.0, 1.0), 1.0, t)
        got.append((t, j, new))
    return got


def test_joint_samples_arrive_joint_ticks_late_and_are_held_in_missed_cycles():
    got = _probe(LoopDelays(joint_ticks=2))
    assert got[0][1] is None and got[1][1] is None  # nothing yet: the first sample is 2 ticks away
    for t, j, new in got[2:]:
        assert new and j[0] == round(t * 1e3) - 2 and j[3] == t  # theta carries the tick it was sampled at
        assert j[4] == pytest.approx(t - 2e-3)  # its stamp: the sample's time

    got = _probe(LoopDelays(joint_ticks=2, missed_sample_fraction=0.25, seed=3))
    new = np.array([g[2] for g in got[10:]])
    assert 0.2 < 1.0 - new.mean() < 0.3
    for (_, j0, _), (t1, j1, n1) in zip(got[10:], got[11:]):
        if n1:
            assert j1[0] == round(t1 * 1e3) - 2  # after a miss: the newest, the ones between superseded
        else:
            assert j1 == j0  # held, with its receipt time (a long run of misses goes stale)


def test_loop_delays_refuse_nonsense():
    with pytest.raises(ValueError, match="missed_sample_fraction"):
        LoopDelays(missed_sample_fraction=1.0).validate()
    with pytest.raises(ValueError, match="joint_ticks"):
        LoopDelays(joint_ticks=-1).validate()


def _move(profiles, overrides, plant_fraction, delays, T=4.0):
    a, b = 0.0, math.radians(30.0)
    cfg = controller_config(profiles, overrides)
    plant = perturbed(P, plant_fraction) if plant_fraction else P
    sched = lambda t: cpt(np.clip(t, 1.0, 3.0), 1.0, 3.0, a, b)  # noqa: E731
    loop = make_rig_loop(plant, P, cfg, SchedulePlanner(sched, T), theta0=a, delays=delays)
    return loop.run(T)


REALTIME_LATE = dataclasses.replace(LoopDelays.realtime_graph(), late_cycle_fraction=0.3)


@pytest.mark.parametrize("plant_fraction", [0.0, -0.2, 0.2])
def test_the_real_time_graphs_controller_holds_on_the_real_time_timing(plant_fraction):
    r = _move(["damped", "realtime"], {}, plant_fraction, REALTIME_LATE)
    armed_at = int(np.argmax(r.armed))
    assert r.armed[armed_at:].all(), "left the armed state"
    assert np.degrees(r.theta.min()) > -0.1  # starting at the range limit, no dive
    assert abs(np.degrees(r.theta[-1]) - 30.0) < 1.0


def test_the_disturbance_state_dives_on_the_real_time_timing():
    # What the graph did (the reason for profile realtime): it is not a test artefact of the timing
    # model, since the same controller holds in lock-step.
    r = _move([], {"estimator.sigma_bias": 3e4}, 0.0, LoopDelays.realtime_graph())
    assert not r.armed[int(np.argmax(r.armed)) :].all()
    ok = _move([], {"estimator.sigma_bias": 3e4}, 0.0, LoopDelays())
    assert ok.armed.all() and abs(np.degrees(ok.theta[-1]) - 30.0) < 0.1
