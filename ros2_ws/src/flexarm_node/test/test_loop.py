"""ControlLoop on a real rclpy node: one cycle per sample in sensor mode, watchdog cycles when the
samples stop, overruns counted as missed periods, a failing cycle logged and the loop going on."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from conftest import Counts
from conftest import wait_until as _wait
from flexarm_node.loop import ControlLoop, SamplePhase


def test_sensor_mode_runs_a_cycle_per_sample_and_watchdog_cycles_without_samples(node):
    timing, cycles = Counts(), []
    done = threading.Event()

    def cycle(scheduled):
        cycles.append(scheduled)
        done.set()

    loop = ControlLoop(node, cycle, 1e-3, "sensor", timing, lambda: 3600.0)  # no watchdog in this part
    loop.start()
    try:
        for k in range(5):
            done.clear()
            loop.wake()
            assert done.wait(5.0), f"no cycle for sample {k}"
        assert len(cycles) == 5 and all(s is None for s in cycles)
        assert timing.counts.get("watchdog_cycles", 0) == 0
    finally:
        loop.stop()
    cycles.clear()
    fast = ControlLoop(node, cycle, 1e-3, "sensor", timing, lambda: 0.01)
    fast.start()
    try:
        assert _wait(lambda: timing.counts.get("watchdog_cycles", 0) >= 3)
    finally:
        fast.stop()
    assert len(cycles) >= 3


def test_deadline_mode_counts_overruns_as_missed_periods_and_survives_a_failing_cycle(node):
    timing, n = Counts(), [0]

    def cycle(scheduled):
        n[0] += 1
        assert scheduled is not None
        if n[0] == 3:
            time.sleep(0.02)  # 20 periods overrun
        if n[0] == 5:
            raise RuntimeError("a bug in the cycle")

    loop = ControlLoop(node, cycle, 1e-3, "thread", timing, lambda: 0.25)
    loop.start()
    try:
        assert _wait(lambda: n[0] >= 20)
    finally:
        loop.stop()
    assert timing.missed >= 10  # whole periods skipped, not caught up in a burst
    assert timing.counts.get("late_cycles", 0) >= 1
    stopped = n[0]
    time.sleep(0.05)
    assert n[0] == stopped  # stop() ended the thread


def test_unknown_mode_is_refused(node):
    with pytest.raises(ValueError, match="loop_mode"):
        ControlLoop(node, lambda s: None, 1e-3, "fast", Counts(), lambda: 0.25)


def test_thread_mode_takes_its_inputs_in_the_loop_thread_with_no_executor(node):
    """An input of a thread-mode loop is read at the start of each cycle, in the loop's thread:
    nothing spins this node, and every message still arrives, in order."""
    from std_msgs.msg import Float64

    timing, got = Counts(), []
    loop = ControlLoop(node, lambda scheduled: None, 1e-3, "thread", timing, lambda: 3600.0)
    loop.subscribe(Float64, "/loop_input", lambda m: got.append((m.data, threading.current_thread().name)), 10)
    pub = node.create_publisher(Float64, "/loop_input", 10)
    assert _wait(lambda: pub.get_subscription_count() > 0)
    loop.start()
    try:
        for k in range(5):
            pub.publish(Float64(data=float(k)))
            time.sleep(0.005)
        assert _wait(lambda: len(got) == 5)
    finally:
        loop.stop()
    assert [d for d, _ in got] == [0.0, 1.0, 2.0, 3.0, 4.0]
    assert {name for _, name in got} == {"control_1khz"}


def _run_against_a_stream(phase, start, cycles=3000, dt=1e-3, delay=3e-4, jitter=5e-5, seed=1):
    """A deadline loop's cycle starts against a 1 kHz sample stream (sample k stamped k dt,
    arriving ``delay`` + U(0, jitter) later): per cycle that read a new sample, the wait after
    its arrival; the periods; how many cycles found none."""
    rng = np.random.default_rng(seed)
    arrivals = np.arange(cycles + 10) * dt + delay + rng.uniform(0, jitter, cycles + 10)
    next_t, taken, waits, periods, last, without = start, -1, [], [], None, []
    for _ in range(cycles):
        k = int(np.searchsorted(arrivals, next_t)) - 1  # the newest sample arrived by now
        new = k > taken
        if phase is not None:
            phase.note(new)
        without.append(not new)
        if new:
            waits.append(next_t - arrivals[k])
            taken = k
        if last is not None:
            periods.append(next_t - last)
        last = next_t
        next_t += dt if phase is None else dt - phase.correction()
    return np.array(waits), np.array(periods), np.array(without)


@pytest.mark.parametrize("start", [0.1e-3, 0.35e-3, 0.9e-3])
def test_the_sample_phase_locks_the_deadlines_on_to_the_stream_just_after_each_arrival(start):
    free, _, _ = _run_against_a_stream(None, start)
    waits, periods, without = _run_against_a_stream(SamplePhase(step=1e-4, creep=1e-6), start)
    settled = waits[-1000:]  # from any phase within 1 ms / creep = 1000 cycles
    assert np.percentile(settled, 99) < 1e-4 + 5e-5 + 2e-5  # the step, the arrivals' jitter, a slew
    assert without[-1500:].mean() < 0.02  # about creep / step of the cycles reuse the last sample
    assert np.all(np.abs(periods - 1e-3) <= 2e-5 + 1e-12)  # the lock bends a period by 2 % at most
    if start < 0.3e-3 or start > 0.4e-3:  # free-running away from the arrivals, the wait stays
        assert np.median(free) > 2.5e-4 > np.median(settled)


def test_a_stream_that_stops_leaves_the_phase_alone():
    p = SamplePhase(step=1e-4, slew=2e-5, max_misses=3)
    p.note(False)  # one miss: the next deadlines come later, a slew at a time
    assert p.correction() == -2e-5
    for _ in range(4):
        p.note(False)
    assert p.correction() == 0.0
    p.note(False)
    assert p.correction() == 0.0  # still no stream: nothing owed
