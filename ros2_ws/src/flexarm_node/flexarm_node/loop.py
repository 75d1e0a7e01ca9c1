"""A fixed-rate control loop for a node: the thread, timer or sensor-clocked schedule of one cycle.

Modes (a node's read-only ``loop_mode``):

* ``thread``: a dedicated thread on ``time.perf_counter`` deadlines (rclpy timers jitter with
  the executor's load; benchmarks/bench_control_timing.py), optionally locked on to the
  sensor's stream (:class:`SamplePhase`);
* ``timer``: an rclpy wall timer in the executor (kept for comparison);
* ``sensor``: one cycle per :meth:`ControlLoop.wake` (the node calls it on each new sample,
  so the sensor stream clocks the loop, as in lock-step simulation), with a watchdog cycle
  when no sample came for half the stale timeout, so a dead sensor still ends in the safe
  state.

Inputs (:meth:`ControlLoop.subscribe`): in ``sensor`` mode a subscription whose samples clock
the loop; otherwise taken at the start of each cycle, in the loop's own thread, as a
ros2_control controller manager reads its hardware before the update: the executor never
wakes for a 1 kHz input (a wake costs a tenth of a core per topic) and its thread never holds
the GIL the loop waits for.

Outputs other than the command (:meth:`ControlLoop.publish`, :meth:`ControlLoop.defer`) go
through a :class:`~flexarm_node.publish_queue.PublishQueue` while a loop thread runs: a DDS
publish that blocks holds that thread, not the loop.

The loop threads take the real-time scheduling asked for (:mod:`flexarm_node.realtime`) and
say on the console what took effect. Late and missed periods are counted in the node's
timing statistics (``count(key)`` and ``missed``), never caught up in a burst.
"""

from __future__ import annotations

import threading
import time
from typing import Callable

import rclpy

from .node_support import PolledSubscription
from .publish_queue import PublishQueue
from .realtime import RealtimeConfig, StallDump
from .safe_state_log import log_lines

MODES = ("thread", "timer", "sensor")


class SamplePhase:
    """Locks a deadline loop on to a sensor's sample stream, as a fieldbus device locks on to the
    master's SYNC (EtherCAT distributed clocks): free-running, a cycle reads a sample anywhere up
    to a period after it came, and that wait adds to the sample -> command latency.

    Fed once a cycle (:meth:`note`) with whether the cycle found a new sample. A cycle cannot
    tell how long ago its sample came, only that it came, so the deadlines creep ``creep``
    earlier each cycle that found one, and a cycle that found none (it started before the
    arrival) moves them ``step`` later, at most ``slew`` a cycle (the period error the lock may
    add). The cycles settle just after the arrivals: a cycle in about ``step / creep`` finds no
    sample and reuses the last one; the wait after an arrival is about ``step`` at the most, plus
    the arrivals' jitter. A stream that stops (``max_misses`` cycles running without a sample)
    leaves the phase where it is. ROS-free."""

    def __init__(self, step: float = 1e-4, creep: float = 1e-6, slew: float = 2e-5, max_misses: int = 3):
        self.step, self.creep, self.slew, self.max_misses = step, creep, slew, max_misses
        self._owed = 0.0  # how much later the deadlines still move [s] (negative: earlier)
        self._misses = 0

    def note(self, new_sample: bool) -> None:
        """Whether this cycle found a new sample (the node counts those without one:
        ``cycles_without_new_joint_sample``)."""
        if new_sample:
            self._misses = 0
            self._owed -= self.creep
            return
        self._misses += 1
        if self._misses == 1:
            self._owed += self.step
        elif self._misses > self.max_misses:
            self._owed = 0.0  # no stream to lock on to

    def correction(self) -> float:
        """How much earlier the next deadline comes [s] (negative: later); takes it from what is owed."""
        later = max(-self.slew, min(self.slew, self._owed))
        self._owed -= later
        return -later


class ControlLoop:
    def __init__(
        self,
        node,
        cycle: Callable[[float | None], None],
        dt: float,
        mode: str,
        timing,
        watchdog_period: Callable[[], float],
        realtime: RealtimeConfig = RealtimeConfig(),
        wait_for_sample: Callable[[float], bool] | None = None,
        phase: SamplePhase | None = None,
    ):
        """``cycle(scheduled)``: one control cycle (``scheduled``: its deadline on perf_counter,
        None when unscheduled); ``timing``: counts ``late_cycles``, ``watchdog_cycles`` and
        ``missed``; ``watchdog_period()``: the sensor mode's longest wait [s], read each time
        (it may change at run time); ``realtime``: the loop thread's scheduling;
        ``wait_for_sample(timeout) -> bool``: in sensor mode, how the loop thread waits for a
        sample itself (a node that reads its hardware in the cycle) instead of :meth:`wake`;
        ``phase``: in thread mode, the sample stream the deadlines lock on to (the cycle feeds it)."""
        if mode not in MODES:
            raise ValueError(f"loop_mode {mode!r} not one of {MODES}")
        self._node, self._cycle, self.dt, self.mode = node, cycle, float(dt), mode
        self._timing, self._watchdog_period, self._realtime = timing, watchdog_period, realtime
        self._wait, self._phase = wait_for_sample, phase
        self._event = threading.Event()
        self._inputs: list[tuple[PolledSubscription, Callable]] = []
        self._running = False
        self._thread = None
        self._timer = None
        self._out = PublishQueue(node, name="control_publish")
        timing.count("publish_queue_dropped", 0)

    def start(self) -> None:
        self._running = True
        if self.mode == "timer":
            self._timer = self._node.create_timer(self.dt, lambda: self._run_cycle(None))
            return
        target = self._deadline_loop if self.mode == "thread" else self._sensor_loop
        name = "control_1khz" if self.mode == "thread" else "control_sensor"
        self._out.start()
        self._thread = threading.Thread(target=target, name=name, daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._running = False
        self._event.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=1.0)
        self._thread = None
        self._out.stop()
        if self._timer is not None:
            try:
                self._node.destroy_timer(self._timer)
            except Exception:  # noqa: BLE001 - the context already down at the process's end
                pass
            self._timer = None

    def publish(self, publisher, msg) -> None:
        """An output that is not the command: queued for the publish thread while a loop thread
        runs (a full queue drops it, counted as ``publish_queue_dropped``), else published now."""
        if not self._out.publish(publisher, msg):
            self._timing.count("publish_queue_dropped")

    def defer(self, fn: Callable[[], None]) -> None:
        """``fn()`` on the publish thread while a loop thread runs (coalesced), else now."""
        self._out.call(fn)

    def subscribe(self, msg_type, topic: str, callback: Callable, qos):
        """An input of the loop, ``callback(msg)`` per message (module docstring)."""
        if self.mode == "sensor":
            return self._node.create_subscription(msg_type, topic, callback, qos)
        polled = PolledSubscription(self._node, msg_type, topic, qos)
        self._inputs.append((polled, callback))
        return polled

    def take_inputs(self) -> None:
        """The polled inputs' new messages, oldest first, handed to their callbacks."""
        for polled, callback in self._inputs:
            for msg in polled.take_all():
                callback(msg)

    def wake(self) -> None:
        """A new sample: the sensor-clocked mode runs a cycle on it."""
        if self.mode == "sensor":
            self._event.set()

    def _alive(self) -> bool:
        return self._running and rclpy.ok(context=self._node.context)

    def _run_cycle(self, scheduled: float | None) -> bool:
        """One cycle; False if the loop should end (shutdown raced the cycle)."""
        try:
            self.take_inputs()
            self._cycle(scheduled)
        except Exception as exc:  # noqa: BLE001 - shutdown races (context gone) end the loop
            if not self._alive():
                return False
            self._node.get_logger().error(f"control cycle failed: {exc!r}", throttle_duration_sec=1.0)
        return True

    def _make_realtime(self) -> None:
        log_lines(self._node.get_logger(), self._realtime.apply().lines("loop thread"))

    def _deadline_loop(self) -> None:
        self._make_realtime()
        dt = self.dt
        next_t = time.perf_counter() + dt
        stall = StallDump(self._realtime.stall_dump_ms * 1e-3)
        while self._alive():
            stall.kick()
            now = time.perf_counter()
            if now < next_t:
                time.sleep(next_t - now)
            late = time.perf_counter() - next_t
            if late > 0.5 * dt:
                # Started over half a period late (the sample it acts on is that much older).
                self._timing.count("late_cycles")
            if late > dt:
                missed = int(late // dt)  # whole periods overrun: counted, not caught up
                self._timing.missed += missed
                next_t += missed * dt
            if not self._run_cycle(next_t):
                break
            next_t += dt if self._phase is None else dt - self._phase.correction()
        stall.cancel()

    def _sensor_loop(self) -> None:
        self._make_realtime()
        stall = StallDump(self._realtime.stall_dump_ms * 1e-3)
        while self._alive():
            stall.kick()
            # Half the stale timeout: a single lost sample gets a cycle on the last one while it
            # is still fresh (the command stream, and in lock-step the plant, go on); samples
            # that stay away are stale at the next watchdog cycle, and the cycle goes safe.
            if self._wait is not None:
                got = self._wait(self._watchdog_period())
            else:
                got = self._event.wait(self._watchdog_period())
                self._event.clear()
            if not self._run_cycle(None):
                break
            if not got:
                self._timing.count("watchdog_cycles")
        stall.cancel()
