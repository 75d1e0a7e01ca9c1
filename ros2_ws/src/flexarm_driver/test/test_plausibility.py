"""Plausibility gates (issue 12): what a valid CRC does not catch, and no false alarm on a real move."""

import math

import numpy as np
import pytest

from flexarm_driver.plausibility import ContinuityGate, CounterWindow, RateGate, ReadLateness, StreamGate, joint_bounds
from flexarm_model import load_params

P = load_params()
VMAX, AMAX = joint_bounds(P, 5000.0)
LSB = 2 * math.pi / 2**18


def _move_samples():
    """A real closed-loop move (the controller core on the model, 10 -> 80 deg and back) as the
    encoder reports it: quantised angle, noisy velocity, 1 ms stamps."""
    from flexarm_control.core import ControllerConfig
    from flexarm_control.laws import PDEGains
    from flexarm_experiments.sim_loop import cpt_up_down, run_move

    sched, T = cpt_up_down(t_move=5.0, t_rest=0.5, t0=0.3)
    r = run_move(P, P, ControllerConfig(gains=PDEGains(K_d=3000.0)), sched, T, math.radians(10))
    rng = np.random.default_rng(0)
    th = np.round(r.theta / LSB) * LSB
    thd = np.gradient(r.theta, r.t) + rng.normal(0.0, 2e-4, r.t.size)
    return r.t, th, thd


def test_no_false_refusal_on_a_real_move():
    t, th, thd = _move_samples()
    g = ContinuityGate(VMAX, AMAX)
    refused = [k for k in range(t.size) if not g.check(t[k], th[k], thd[k]).ok]
    assert not refused, (len(refused), refused[:5])


def test_steps_with_a_quiet_velocity_field_are_refused_and_a_burst_never_relocks():
    for step_deg in (30.0, 3.0, 0.1):
        g = ContinuityGate(VMAX, AMAX, relock_time=0.5)
        th0 = math.radians(20.0)
        for k in range(100):
            assert g.check(k * 1e-3, th0, 0.0).ok
        # 20 frames offset (valid CRC and counters on the wire), then the truth again
        bad = [g.check((100 + k) * 1e-3, th0 + math.radians(step_deg), 0.0) for k in range(20)]
        assert not any(v.ok for v in bad), step_deg
        assert "not explained by the velocity" in bad[0].reason
        assert g.check(0.120, th0, 0.0).ok


def test_a_velocity_that_does_not_match_the_positions_is_refused():
    g = ContinuityGate(VMAX, AMAX)
    for k in range(10):
        assert g.check(k * 1e-3, 0.3, 0.0).ok
    assert not g.check(0.010, 0.3, 2.0).ok  # 2 rad/s while the position stands still
    assert not g.check(0.011, 0.3 + 3e-3, 0.0).ok  # moved 0.17 deg in 2 ms with a zero velocity field


def test_a_persistent_offset_is_taken_after_relock_time_and_stamps_must_advance():
    g = ContinuityGate(VMAX, AMAX, relock_time=0.5)
    for k in range(10):
        g.check(k * 1e-3, 0.3, 0.0)
    assert not g.check(0.009, 0.3, 0.0).ok  # same stamp: duplicate / replay
    off = 0.3 + math.radians(5.0)
    verdicts = [g.check(0.010 + k * 1e-3, off, 0.0) for k in range(600)]
    first_ok = next(i for i, v in enumerate(verdicts) if v.ok)
    assert verdicts[first_ok].relocked and 495 <= first_ok <= 505


def test_counter_window_refuses_replays_and_resyncs_after_a_real_gap():
    w = CounterWindow(window=4, resync=3)
    for c in range(16):
        assert w.check(c)[0] == "ok"
    assert w.check(15)[0] == "repeat"
    assert w.check(10)[0] == "out_of_window"  # replayed old frame
    assert w.check(2) == ("ok", 2)  # two lost frames
    assert [w.check(c)[0] for c in (9, 10, 11)] == ["out_of_window", "out_of_window", "ok"]


def test_stream_gate_follows_one_writer_and_flags_interleaving():
    g = StreamGate(window=200, relock_after=0.5)
    assert not g.check(1, 0.0, may_lock=False)[0]  # a second publisher present at start: no lock
    assert g.check(1000, 0.0, may_lock=True)[0]
    for k in range(1, 50):
        assert g.check(1000 + k, k * 1e-3, may_lock=False)[0]
    ok, why = g.check(3, 0.05, may_lock=False)  # a rogue writer starting at 1
    assert not ok and not g.ambiguous(0.05)
    ok, why = g.check(500, 0.051, may_lock=False)  # far behind the locked stream: dropped, no confusion
    assert not ok and not g.ambiguous(0.051)
    # A rogue key that lands just ahead is taken (a gap); the true stream then arrives behind it.
    assert g.check(1060, 0.052, may_lock=False)[0]
    ok, why = g.check(1050, 0.053, may_lock=False)
    assert not ok and g.ambiguous(0.053) and "cannot be told apart" in why


def test_stream_gate_flags_a_second_writer_before_it_crosses():
    g = StreamGate(window=200, relock_after=0.5)
    assert g.check(300, 0.0, may_lock=True)[0]
    assert g.check(301, 0.001, may_lock=True)[0]
    # A rogue writer counting up from 1, faster than the locked one: dropped while far behind...
    for k, key in enumerate(range(1, 100)):
        ok, _ = g.check(key, 0.002 + k * 1e-4, may_lock=False)
        assert not ok and not g.ambiguous(0.002 + k * 1e-4)
    # ...and said before it reaches the locked stream, where its keys would be taken as ours.
    ok, why = g.check(150, 0.02, may_lock=False)
    assert not ok and g.ambiguous(0.02) and "cannot be told apart" in why
    assert not g.ambiguous(0.02 + g.ambiguous_hold + 1e-3)
    # A repeated key is two writers at once.
    g2 = StreamGate(window=200, relock_after=0.5)
    assert g2.check(10, 0.0, may_lock=True)[0]
    ok, _ = g2.check(10, 0.001, may_lock=False)
    assert not ok and g2.ambiguous(0.001)
    # With one allowed publisher on the graph, an old key is a late duplicate: dropped quietly.
    g3 = StreamGate(window=200, relock_after=0.5)
    assert g3.check(400, 0.0, may_lock=True)[0]
    ok, _ = g3.check(350, 0.001, may_lock=True)
    assert not ok and not g3.ambiguous(0.001)


def test_rate_gate_refuses_a_tip_step():
    g = RateGate(1.0, 1e-4, relock_time=1.0, max_gap=0.05)
    for k in range(10):
        assert g.check(k * 1e-3, -0.1).ok
    assert not g.check(0.010, -0.07).ok  # a 3 cm step in 1 ms
    assert g.check(0.011, -0.1).ok


def test_read_lateness_is_the_delay_above_the_streams_floor_whatever_the_clock_offset():
    # A sender 1000 s behind this clock, 0.3 ms of transport: frames read as sent are on time.
    r = ReadLateness(drift=1e-3)
    for k in range(100):
        assert r.update(stamp=k * 1e-3 - 1000.0, now=k * 1e-3 + 0.0003) == pytest.approx(0.0, abs=1e-12)
    # The reader stalls: frames 100..139 (stamped 0.100..0.139 s) are all read at 0.1393 s,
    # frame j 39 - j ms later than one read as sent.
    now = 0.1393
    lates = [r.update(stamp=(100 + j) * 1e-3 - 1000.0, now=now) for j in range(40)]
    # The floor rose by at most drift * 40 ms = 40 us meanwhile.
    for j, late in enumerate(lates):
        assert late == pytest.approx(0.039 - 1e-3 * j, abs=5e-5)
    # Caught up: on time again at once.
    assert r.update(stamp=0.140 - 1000.0, now=0.140 + 0.0003) == pytest.approx(0.0, abs=5e-5)


def test_read_lateness_follows_a_slow_clock_drift_and_a_reset_takes_a_new_offset():
    r = ReadLateness(drift=1e-3)
    # The sender's clock runs 100 ppm slow: the offset grows 0.1 ms per second, under the
    # allowed 1 ms/s, so nothing counts late over 100 s of samples.
    worst = max(r.update(stamp=t * (1 - 1e-4), now=t) for t in [i * 0.01 for i in range(10000)])
    assert worst < 1e-6
    # A new connection to a sender with another clock: after reset, no lateness from the jump.
    r.reset()
    assert r.update(stamp=5.0, now=100.0 + 12.0) == 0.0
    assert r.update(stamp=5.001, now=112.0011) == pytest.approx(0.0001, abs=2e-6)  # less the drift allowance


def _stream(r, t0, n, offset, period=1e-3):
    """n frames, one per period from t0, each read ``offset`` after its stamp: their lateness."""
    return [r.update(stamp=t0 + k * period, now=t0 + k * period + offset) for k in range(n)]


def test_read_lateness_ignores_one_stray_stamp_ahead():
    r = ReadLateness()
    assert max(_stream(r, 0.0, 100, 0.0012)) == pytest.approx(0.0, abs=1e-9)
    assert r.update(stamp=0.100 + 0.030, now=0.1002) == 0.0  # stamped 30 ms ahead of its stream
    # The stream as before: on time (the stray stamp lowered the floor by 30 ms in the old
    # rule, and the next 30 s of frames read as late by what was left of it).
    assert max(_stream(r, 0.101, 500, 0.0012)) < 1e-6
    assert r.steps == 0


def test_read_lateness_follows_a_step_of_the_offset_within_its_rebase_time():
    r = ReadLateness(rebase=0.25)
    _stream(r, 0.0, 100, 0.0012)
    # The sender's clock set 30 ms back (or this host's forward): every frame now reads 30 ms
    # "late", though the reader keeps up. Late for the rebase time, then on time again.
    lates = _stream(r, 0.1, 1000, 0.0312)
    late_for = sum(x > 0.010 for x in lates) * 1e-3
    assert 0.2 <= late_for <= 0.26 and r.steps == 1
    assert max(lates[300:]) < 1e-6
    # A backlog after the step is still seen at its size.
    assert r.update(stamp=1.2, now=1.2 + 0.0312 + 0.020) == pytest.approx(0.020, abs=2e-4)  # less 0.1 s of drift


def test_read_lateness_takes_a_step_ahead_once_it_holds_and_then_judges_against_it():
    r = ReadLateness(settle=0.05)
    _stream(r, 0.0, 100, 0.0312)
    # Stamps 30 ms ahead from now on (the sender's clock set forward): on time at once.
    assert max(_stream(r, 0.1, 200, 0.0012)) == 0.0 and r.steps == 1
    # A 20 ms backlog is 20 ms late against the new floor (not hidden by the old 30 ms).
    assert r.update(stamp=0.3, now=0.3 + 0.0012 + 0.020) == pytest.approx(0.020, abs=1e-4)
