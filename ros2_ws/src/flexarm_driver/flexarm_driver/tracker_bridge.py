"""Laser-tracker bridge: tracker line stream (TCP or serial) -> /tip_position, /tip_deflection.

Run: ``ros2 run flexarm_driver tracker_bridge`` or ``python -m flexarm_driver.tracker_bridge``.

A thin shell over :class:`flexarm_driver.tracker_core.TrackerBridgeCore`, which holds every
line rule (parsing, plausibility, tracker frame -> base_link, theta at the line's stamp, the
deflection, silence, the level; its module doc says what each is). This node reads the
stream on a thread of its own, turns /joint_states into plain samples and the core's output
into messages, runs the timers and publishes /diagnostics from ``core.status()``.
Parameters: :class:`~flexarm_driver.tracker_core.TrackerBridgeConfig`.
"""

from __future__ import annotations

import os
import select
import socket
import termios
import threading
import time

from geometry_msgs.msg import PointStamped
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import ParameterException
from sensor_msgs.msg import JointState

from flexarm_node import topics
from flexarm_node.config_params import BoundConfig
from flexarm_node.diagnostics import Diagnostics
from flexarm_node.managed import ManagedNode
from flexarm_node.node_support import SourceWatch, subscribe_with_info
from flexarm_node.run import run_node, safe_publish

from .tracker_core import (
    JointSample,
    Lifecycle,
    LinkDown,
    LinkUp,
    NothingReceived,
    Now,
    Received,
    Tick,
    TrackerBridgeConfig,
    TrackerBridgeCore,
    TrackerOutputs,
)
from .tracker_stream import open_stream

#: the config dataclasses this node's parameters come from (flexarm_bringup.param_types reads them)
PARAMETER_CONFIGS = (TrackerBridgeConfig,)


class _CoreDiagnostics(Diagnostics):
    """/diagnostics from the core's status(), plus the node's graph check."""

    def publish(self) -> None:
        st = self.node.status()
        self.level, self.message, self.counters = st["level"], st["message"], st["counters"]
        self.values = {**st["values"], "foreign_publishers": "; ".join(self.node.watch.foreign) or "none"}
        super().publish()


def _stamp(header, ns: int) -> None:
    header.stamp.sec, header.stamp.nanosec = divmod(ns, 1_000_000_000)


class TrackerBridgeNode(ManagedNode):
    """Lifecycle (flexarm_node.managed): configure opens the stream, activate publishes."""

    def __init__(self, **kwargs):
        super().__init__("tracker_bridge", **kwargs)
        # An invalid start-up value raises ConfigError / ValueError: run_node refuses (exit 2).
        self._bound = BoundConfig(self, TrackerBridgeConfig(), on_change=self._on_config)
        cfg = self.cfg
        self.executor_kind = cfg.executor  # read-only: run_node spins this executor
        self.lock = threading.Lock()  # the core, from the reader thread and the executor's callbacks
        self.core = TrackerBridgeCore(cfg)
        where = f"tcp://{cfg.tcp.host}:{cfg.tcp.port}" if cfg.transport == "tcp" else f"serial:{cfg.serial.device}"
        self.watch = SourceWatch(
            self, {"/joint_states": cfg.sources_joint_states}, {"/joint_states": "sensor_msgs/msg/JointState"}
        )
        self.diag = _CoreDiagnostics(self, "flexarm_driver: tracker_bridge", where, cfg.diagnostics_period)
        self.pub_pos = self.create_publisher(PointStamped, topics.TIP_POSITION.name, 100)
        self.pub_def = self.create_publisher(JointState, topics.TIP_DEFLECTION.name, 100)
        qos = topics.reader_qos(topics.JOINT_STATES, 500)
        subscribe_with_info(self, JointState, topics.JOINT_STATES.name, self._on_joint_states, qos)
        self._js_ignored_t = None
        self._running = False
        self._closing = threading.Event()  # wakes the retry waits at close
        self._sock_lock = threading.Lock()
        self._sock = None
        self._thread: threading.Thread | None = None
        # Housekeeping on the wall clock: on sim time (lock-step, many times slower than wall)
        # these would fall silent for seconds.
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(0.2, self._refresh_sources, clock=steady)
        self.create_timer(0.01, self._check, clock=steady)
        self.get_logger().info(f"tracker_bridge for {where}")
        self.diag.publish()  # unconfigured, said at once
        self.autostart()

    @property
    def cfg(self) -> TrackerBridgeConfig:
        return self._bound.config

    @property
    def connected(self) -> bool:
        return self.status()["connected"]

    def status(self) -> dict:
        with self.lock:
            return self.core.status()

    def _on_config(self, cfg: TrackerBridgeConfig) -> None:
        with self.lock:
            self.core.configure(cfg)

    def _update(self, event) -> TrackerOutputs:
        """One event into the core; its samples published in order (under the lock)."""
        # The event's own time, taken before the lock: a read that found no byte is judged on
        # when it found none, not on when the lock came free (a stalled reader is not silence).
        now = Now(self.get_clock().now().nanoseconds, time.monotonic())
        with self.lock:
            out = self.core.update(now, event)
            for p in out.positions:
                msg = PointStamped()
                _stamp(msg.header, p.stamp_ns)
                msg.header.frame_id = self.cfg.frame_id
                msg.point.x, msg.point.y, msg.point.z = p.x, p.y, p.z
                safe_publish(self, self.pub_pos, msg)
            for d in out.deflections:
                msg = JointState(name=["tip_deflection"], position=[d.omega])
                _stamp(msg.header, d.stamp_ns)
                msg.header.frame_id = self.cfg.frame_id
                if d.rate is not None:
                    msg.velocity = [d.rate]
                safe_publish(self, self.pub_def, msg)
        if out.status_changed:
            self.diag.publish()
        return out

    # --- lifecycle ---------------------------------------------------------------------------
    def open_hardware(self) -> None:
        self._running = True
        self._closing.clear()
        self._update(Lifecycle(opened=True, active=self.active))
        self._thread = threading.Thread(target=self._run, name="tracker-rx", daemon=True)
        self._thread.start()

    def close_hardware(self) -> None:
        self._running = False
        self._closing.set()
        with self._sock_lock:
            if self._sock is not None:
                try:
                    self._sock.shutdown(socket.SHUT_RDWR)
                except OSError:
                    pass
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self._thread = None
        self._update(Lifecycle(opened=False, active=self.active))

    def on_active_changed(self, active: bool) -> None:
        self._update(Lifecycle(opened=self._thread is not None, active=active))

    def close(self) -> None:
        self.close_hardware()

    # --- inputs ------------------------------------------------------------------------------
    def _refresh_sources(self) -> None:
        if self.watch.refresh():
            self.diag.publish()

    def _on_joint_states(self, msg: JointState, info) -> None:
        seq = info.get("publication_sequence_number") if isinstance(info, dict) else None
        theta, theta_dot = None, 0.0
        if "theta" in msg.name:
            i = msg.name.index("theta")
            if len(msg.position) > i:
                theta = msg.position[i]
                theta_dot = msg.velocity[i] if len(msg.velocity) > i else 0.0
        stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        seq = None if seq is None else float(seq)
        out = self._update(JointSample(stamp, theta, theta_dot, seq, self.watch.may_lock("/joint_states")))
        if out.ignored_joint_states:  # another writer's: said once per burst
            now = time.monotonic()
            if self._js_ignored_t is None or now - self._js_ignored_t > 1.0:
                self.watch.refresh()
                allowed = self.cfg.sources_joint_states
                self.get_logger().error(f"ignoring /joint_states not from {allowed}: {out.ignored_joint_states}")
                self.diag.publish()
            self._js_ignored_t = now

    def _open(self):
        return open_stream(self.cfg)

    def _read(self, sock, fd) -> bytes | None:
        """Bytes that arrived within one poll period; None if none did, b"" if the TCP peer closed."""
        poll = min(0.005, self.cfg.silence_timeout / 4.0)  # short next to the silence timeout
        if sock is not None:
            sock.settimeout(poll)
            try:
                return sock.recv(4096)
            except socket.timeout:
                return None
        ready, _, _ = select.select([fd], [], [], poll)
        return (os.read(fd, 4096) or None) if ready else None

    def _run(self) -> None:
        while self._running:
            try:
                sock, fd = self._open()
            except (OSError, termios.error) as exc:
                self._update(LinkDown(f"tracker stream unavailable: {exc}"))
                self._closing.wait(self.cfg.reconnect_period)
                continue
            with self._sock_lock:
                self._sock = sock
            self._update(LinkUp())
            reason, retry_at_once = "tracker stream closed by peer", False
            try:
                while self._running:
                    chunk = self._read(sock, fd)
                    if chunk == b"":
                        break  # TCP peer closed
                    out = self._update(NothingReceived() if chunk is None else Received(chunk))
                    if out.reconnect:
                        reason, retry_at_once = out.reconnect, out.retry_at_once
                        break
            except OSError as exc:
                reason = f"tracker stream lost: {exc}"
            finally:
                with self._sock_lock:
                    self._sock = None
                if sock is not None:
                    sock.close()
                if fd is not None:
                    os.close(fd)
            self._update(LinkDown(reason))
            if not retry_at_once:
                self._closing.wait(self.cfg.reconnect_period)

    def _check(self) -> None:
        try:
            self._update(Tick())
        except Exception:
            if self.context.ok():
                raise
            # A stop shut the context down under the timer (its publishers are gone): not a fault.


def main(args=None):
    return run_node(
        TrackerBridgeNode,
        args,
        refused=(ValueError, ParameterException),
    )


if __name__ == "__main__":
    raise SystemExit(main())
