"""One DiagnosticStatus per node on /diagnostics (rclpy and diagnostic_msgs only)."""

from __future__ import annotations

import threading

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.clock import Clock, ClockType
from rclpy.node import Node

from . import topics

LEVELS = {
    "OK": DiagnosticStatus.OK,
    "WARN": DiagnosticStatus.WARN,
    "ERROR": DiagnosticStatus.ERROR,
    "STALE": DiagnosticStatus.STALE,
}


class Diagnostics:
    """One DiagnosticStatus per node on /diagnostics: periodic, and at once on a change."""

    def __init__(self, node: Node, name: str, hardware_id: str, period: float = 1.0):
        self.node = node
        self.name = name
        self.hardware_id = hardware_id
        self.pub = node.create_publisher(DiagnosticArray, topics.DIAGNOSTICS.name, 10)
        self.level = "OK"
        self.message = "starting"
        self.counters: dict[str, int] = {}
        self.values: dict[str, str] = {}
        self._lock = threading.Lock()
        # The period on the wall clock even for a node on sim time: a lock-step graph runs sim
        # time many times slower than wall, and /diagnostics would fall silent for seconds.
        self.timer = node.create_timer(period, self.publish, clock=Clock(clock_type=ClockType.STEADY_TIME))

    def count(self, key: str, n: int = 1) -> None:
        with self._lock:
            self.counters[key] = self.counters.get(key, 0) + n

    def set(self, level: str, message: str) -> None:
        """Change the level/message; publishes at once when it changes."""
        changed = (level, message) != (self.level, self.message)
        self.level, self.message = level, message
        if changed:
            self.publish()

    def publish(self) -> None:
        with self._lock:
            kv = [KeyValue(key=k, value=str(v)) for k, v in sorted(self.counters.items())]
            kv += [KeyValue(key=k, value=str(v)) for k, v in sorted(self.values.items())]
        st = DiagnosticStatus(
            level=LEVELS[self.level], name=self.name, message=self.message, hardware_id=self.hardware_id, values=kv
        )
        arr = DiagnosticArray(status=[st])
        arr.header.stamp = self.node.get_clock().now().to_msg()
        try:
            self.pub.publish(arr)
        except Exception:  # context shutting down
            pass
