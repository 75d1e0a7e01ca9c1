"""ControlLoop on a real rclpy node: one cycle per sample in sensor mode, watchdog cycles when the
samples stop, overruns counted as missed periods, a failing cycle logged and the loop going on."""

from __future__ import annotations

import os
import threading
import time
from pathlib import Path

import pytest
import rclpy

from flexarm_node.loop import ControlLoop

REPO_ROOT = Path(__file__).resolve().parents[4]


class Counts:
    def __init__(self):
        self.counts, self.missed = {}, 0

    def count(self, key, n=1):
        self.counts[key] = self.counts.get(key, 0) + n


@pytest.fixture
def node():
    # Loopback only, whoever runs the file (as the driver package's InProcessGraph does).
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ.setdefault("FASTRTPS_DEFAULT_PROFILES_FILE", str(REPO_ROOT / "config" / "fastdds_localhost.xml"))
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=int(os.environ.get("ROS_DOMAIN_ID", "0")))
    n = rclpy.create_node("loop_test", context=ctx, start_parameter_services=False)
    yield n
    n.destroy_node()
    rclpy.shutdown(context=ctx)


def _wait(predicate, timeout=10.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end and not predicate():
        time.sleep(0.005)
    return predicate()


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
