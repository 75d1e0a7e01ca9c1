"""Laser-tracker bridge: tracker line stream (TCP or serial) -> /tip_position, /tip_deflection.

Run: ``ros2 run flexarm_driver tracker_bridge`` or ``python -m flexarm_driver.tracker_bridge``.

Each valid tracker line (wire format in flexarm_driver.wire) gives the tip position in
the tracker's own frame; it is converted at once to base_link with the tracker's pose
there (``tracker_to_base.translation`` t, ``tracker_to_base.rpy``: p_base = R p + t,
flexarm_driver.extrinsics), and /tip_position is that point (X, Y, Z) in base_link
(REP-103: x forward along the link at theta = 0, y left, z up; the arm moves in x-z).
With theta at the line's sample time (from /joint_states, interpolated, or
extrapolated with theta_dot over at most ``theta_max_age``) the tip deflection is the
component of the tip position perpendicular to the undeformed link:

    omega(L) = -X sin(theta) + Z cos(theta)

which is the paper's omega(L, t) = y(L, t) - L theta(t) with y measured across the
link (exact for the model's kinematics, tip = L e_link + omega e_normal).  The
along-link component X cos(theta) + Z sin(theta) must be within ``along_tolerance``
of ``link_length``, else the target is not the tip (reflector moved, wrong frame or
a wrong ``tracker_to_base``): counted as ``implausible_target`` and nothing is published.

A beam interrupt (status BI) or any malformed line is counted on /diagnostics and
never published.

Plausibility (issue 12), each refusal counted and named on /diagnostics:

* across the link: |omega(L) - omega_static(theta)| <= ``max_dynamic_deflection``
  (the model's static sag plus a vibration allowance), and omega may change by
  at most ``max_deflection_rate`` * dt between lines (a step the beam cannot make;
  a stream that jumped is taken again after ``plausibility.relock_time``);
* sequence numbers must increase within a connection (replays refused), line
  stamps must increase, and a line older than ``max_sample_age`` behind the
  newest encoder stamp is stale (freshness by stamps, not arrival), one ahead of
  it by more than ``max_sample_lead`` is refused (clock sanity);
* a connection that delivers no byte for ``silence_timeout`` (a new one: for
  ``reconnect_period``) is half-open: it is closed and reconnected (at once if it had
  delivered data). Silence is judged only after a read that found no
  byte (a thread descheduled with bytes waiting reads them first), and on two clocks,
  both of which must exceed the timeout: the plant's timeline (how far the encoder
  stamps have moved past the last line's; the node's ROS clock when the encoder stream
  stands still too: in lock-step a plant paused for the controller is not silent, and a
  /clock that reaches a busy node in a burst is not silence either) and the wall clock;
* the level reflects the share of lines dropped over the last ``drop_window``
  (WARN beyond ``drop_warn_share``, ERROR beyond ``drop_error_share``).
* /joint_states (theta) is taken only from ``sources.joint_states``; another
  writer's samples are dropped (DDS publication sequence numbers, see
  flexarm_driver.plausibility.StreamGate).  omega_dot(L) is published only when ``rate_filter_hz`` > 0
(first-order filtered difference); otherwise the velocity array is empty (unknown).
"""

from __future__ import annotations

import math
import os
import select
import socket
import termios
import threading
import time

from geometry_msgs.msg import PointStamped
from rclpy.clock import Clock, ClockType
from rclpy.time import Time
from sensor_msgs.msg import JointState

from flexarm_model import load_params
from flexarm_model.arm import ArmModel
from flexarm_node import topics
from flexarm_node.diagnostics import Diagnostics
from flexarm_node.managed import ManagedNode
from flexarm_node.node_support import SourceWatch, subscribe_with_info
from flexarm_node.params import Param, declare_params
from flexarm_node.run import EXECUTOR_PARAM, executor_from_param, run_node, safe_publish

from .common import TRACKER_POSE_PARAMS, tracker_pose
from .plausibility import RateGate, StreamGate
from .tip_matching import STAMP_TOLERANCE, ThetaHistory, TipMatcher, tip_deflection  # noqa: F401 (re-exported)
from .wire import TrackerLineSplitter, TrackerSample, WireFormatError, decode_tracker_line

_BAUDS = {
    9600: termios.B9600,
    19200: termios.B19200,
    38400: termios.B38400,
    57600: termios.B57600,
    115200: termios.B115200,
    230400: termios.B230400,
    460800: termios.B460800,
    921600: termios.B921600,
}

NODE_PARAMS = [
    EXECUTOR_PARAM,
    Param("transport", "tcp", "tracker stream transport", choices=("tcp", "serial"), read_only=True),
    Param("tcp.host", "127.0.0.1", "tracker bridge TCP host", read_only=True),
    Param("tcp.port", 29537, "tracker bridge TCP port", lo=1, hi=65535, read_only=True),
    Param("serial.device", "/tmp/flexarm_tracker", "serial device (tty path)", read_only=True),
    Param(
        "serial.baud",
        921600,
        "serial baud rate",
        read_only=True,
        check=lambda v: None if v in _BAUDS else f"serial.baud must be one of {sorted(_BAUDS)}",
    ),
    Param("frame_id", "base_link", "frame of /tip_position", read_only=True),
    *TRACKER_POSE_PARAMS,  # the tracker's pose in base_link: each line is converted with it
    Param("link_length", 4.5, "link length L [m] (plausibility check of the target)", lo=0.1, hi=100.0),
    Param("along_tolerance", 0.10, "allowed |along-link distance - L| of the target [m]", lo=1e-4, hi=10.0),
    Param("theta_max_age", 0.0015, "max extrapolation of theta to the tracker sample time [s]", lo=0.0, hi=1.0),
    Param(
        "theta_max_gap", 0.0015, "max spacing of the encoder samples theta is interpolated between [s]", lo=1e-4, hi=1.0
    ),
    Param(
        "theta_wait",
        0.100,
        "how long a tracker sample waits for theta at its time [s]: on the samples' "
        "stamps while lines come in (theta merely late is not lost), on wall time once theta stops",
        lo=0.0,
        hi=1.0,
    ),
    Param("stale_timeout", 0.05, "no valid tracker sample for this long [s] -> stale", lo=1e-3, hi=10.0),
    Param(
        "rate_filter_hz", 0.0, "cut-off of the omega_dot(L) filter [Hz]; 0 = do not publish a rate", lo=0.0, hi=500.0
    ),
    Param(
        "stamp_source",
        "line",
        "header.stamp from the tracker's sample time or the receive time",
        choices=("line", "receive"),
    ),
    Param("reconnect_period", 0.5, "retry period after a lost stream [s]", lo=0.01, hi=60.0),
    Param("diagnostics_period", 1.0, "period of /diagnostics [s]", lo=0.05, hi=60.0, read_only=True),
    # --- plausibility and single source (issue 12) ---
    Param(
        "max_dynamic_deflection",
        0.06,
        "allowed |omega(L) - static sag at theta| [m] (vibration allowance)",
        lo=1e-4,
        hi=10.0,
    ),
    Param(
        "max_deflection_rate",
        1.0,
        "allowed |d omega(L)/dt| between lines [m/s] (first mode 1.55 Hz at the allowance: 0.6 m/s)",
        lo=1e-3,
        hi=100.0,
    ),
    Param(
        "plausibility.relock_time",
        1.0,
        "a deflection stream that jumped is taken again after this long of self-consistent lines [s]",
        lo=0.0,
        hi=60.0,
    ),
    Param("max_sample_age", 0.05, "a line this far [s] behind the newest encoder stamp is stale", lo=1e-3, hi=10.0),
    Param(
        "max_sample_lead",
        1.0,
        "a line this far [s] ahead of the newest encoder stamp is refused (clock "
        "sanity; a smaller lead waits for theta, theta_wait)",
        lo=1e-3,
        hi=100.0,
    ),
    Param(
        "silence_timeout",
        0.03,
        "no byte for this long [s] on an open connection, on the node's clock and on "
        "wall time -> reconnect (half-open); several line periods of the stream (1 kHz: 30)",
        lo=0.005,
        hi=60.0,
    ),
    Param("drop_window", 0.5, "window of the dropped-line share [s]", lo=0.05, hi=60.0),
    Param("drop_warn_share", 0.05, "share of dropped lines -> WARN", lo=0.0, hi=1.0),
    Param("drop_error_share", 0.5, "share of dropped lines -> ERROR", lo=0.0, hi=1.0),
    Param(
        "sources.joint_states",
        ["can_sensors"],
        "node names allowed to publish /joint_states",
        read_only=True,
        check=lambda v: (
            None
            if isinstance(v, (list, tuple)) and v and all(isinstance(x, str) and x for x in v)
            else "must be a non-empty list of node names"
        ),
    ),
]


class LinkSilence:
    """How long a link has been silent, on the plant's timeline and on the wall clock [s].

    ``quiet`` is True only when both exceed the timeout. The plant's timeline is the
    encoder's: how far the newest encoder stamp has moved past the last line's stamp (the
    tracker and the encoder sample the same instants, and a line reaches the bridge over
    TCP before the encoder sample over CAN and DDS). It is immune to a late ROS clock: in
    lock-step /clock reaches a busy node in bursts, and a clock that catches up is not a
    silent link. Without an advancing encoder stream it falls back on the node's ROS clock
    (sim time in lock-step, where a plant paused for the controller is not silent).
    """

    def __init__(self, timeout: float):
        self.timeout = timeout
        self._ros = self._wall = self._enc = None

    def heard(self, ros_s: float, wall_s: float, encoder_s: float | None = None) -> None:
        self._ros, self._wall, self._enc = ros_s, wall_s, encoder_s

    def silent_for(
        self, ros_s: float, wall_s: float, encoder_s: float | None = None, line_s: float | None = None
    ) -> tuple[float, float]:
        """(silence on the plant's timeline, on the wall clock) [s]."""
        if self._ros is None:
            self.heard(ros_s, wall_s, encoder_s)
        if encoder_s is not None and line_s is not None and encoder_s != self._enc:
            return encoder_s - line_s, wall_s - self._wall
        return ros_s - self._ros, wall_s - self._wall

    def quiet(self, ros_s: float, wall_s: float, encoder_s: float | None = None, line_s: float | None = None) -> bool:
        r, w = self.silent_for(ros_s, wall_s, encoder_s, line_s)
        return r > self.timeout and w > self.timeout


class TrackerBridgeNode(ManagedNode):
    """Lifecycle (flexarm_node.managed): configure opens the stream, activate publishes."""

    def __init__(self, **kwargs):
        super().__init__("tracker_bridge", **kwargs)
        self.p = declare_params(self, NODE_PARAMS)
        self.pose = tracker_pose(self.p)  # tracker frame -> base_link (read-only parameters)
        where = (
            f"tcp://{self.p['tcp.host']}:{self.p['tcp.port']}"
            if self.p["transport"] == "tcp"
            else f"serial:{self.p['serial.device']}"
        )
        self.diag = Diagnostics(self, "flexarm_driver: tracker_bridge", where, self.p["diagnostics_period"])
        self.pub_pos = self.create_publisher(PointStamped, topics.TIP_POSITION.name, 100)
        self.pub_def = self.create_publisher(JointState, topics.TIP_DEFLECTION.name, 100)
        subscribe_with_info(
            self,
            JointState,
            topics.JOINT_STATES.name,
            self._on_joint_states,
            topics.reader_qos(topics.JOINT_STATES, 500),
        )
        self.watch = SourceWatch(
            self, {"/joint_states": self.p["sources.joint_states"]}, {"/joint_states": "sensor_msgs/msg/JointState"}
        )
        self.js_gate = StreamGate(1000, relock_after=0.2)
        self._js_ignored_t = None
        # Housekeeping on the wall clock: on sim time (lock-step, many times slower than wall)
        # these would fall silent for seconds.
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(0.2, self._refresh_sources, clock=self._steady)
        model = ArmModel(load_params(), n_modes=1)
        self._static = model.static_tip_deflection
        self.rate_gate = RateGate(
            self.p["max_deflection_rate"], 1e-4, self.p["plausibility.relock_time"], self.p["stale_timeout"]
        )
        self.last_seq = None
        self.last_stamp = None
        self._win = {"t0": time.monotonic(), "lines": 0, "dropped": 0, "why": ""}
        self._share = (0.0, "")  # dropped share of the last window, main reason
        self._last_drop = (-1e9, "")  # monotonic time and reason of the last dropped line
        self.diag.values["foreign_publishers"] = "none"
        for key in (
            "implausible_lines",
            "implausible_target",
            "replayed_lines",
            "stale_lines",
            "future_lines",
            "silence_reconnects",
            "ignored_joint_states",
        ):
            self.diag.count(key, 0)
        self.theta = ThetaHistory(size=2048)  # 2 s at 1 kHz: beyond any lag a line waits out (theta_wait)
        self.last_ok = None  # node-clock ns of the last valid sample
        self.beam_interrupted = False
        self.connected = False
        self._prev = None  # (stamp, omega) for the rate filter
        self._tips = TipMatcher(self.theta)  # samples waiting for theta at their stamp
        self._pending_lock = threading.Lock()
        self._rate = 0.0
        self._running = True
        self._closing = threading.Event()  # wakes the retry waits at close
        self._fd_lock = threading.Lock()
        self._sock = None
        self._fd = None
        self._thread: threading.Thread | None = None
        self.create_timer(0.01, self._check, clock=self._steady)
        self.diag.set("ERROR", "unconfigured (lifecycle): tracker stream closed")
        self.get_logger().info(f"tracker_bridge for {where}")
        self.autostart()

    def open_hardware(self) -> None:
        self._running = True
        self._closing.clear()
        self._thread = threading.Thread(target=self._run, name="tracker-rx", daemon=True)
        self._thread.start()

    def close_hardware(self) -> None:
        self._running = False
        self._closing.set()
        with self._fd_lock:
            if self._sock is not None:
                try:
                    self._sock.shutdown(socket.SHUT_RDWR)
                except OSError:
                    pass
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self._thread, self.connected = None, False

    def close(self) -> None:
        self.close_hardware()

    # --- inputs ------------------------------------------------------------------------------
    def _refresh_sources(self) -> None:
        if self.watch.refresh():
            self.diag.values["foreign_publishers"] = "; ".join(self.watch.foreign) or "none"
            self.diag.publish()

    def _on_joint_states(self, msg: JointState, info) -> None:
        seq = info.get("publication_sequence_number") if isinstance(info, dict) else None
        if seq is not None:
            ok, why = self.js_gate.check(float(seq), time.monotonic(), self.watch.may_lock("/joint_states"))
            if not ok:
                self.diag.count("ignored_joint_states")
                self.diag.values["last_ignored_joint_states"] = why
                now = time.monotonic()
                if self._js_ignored_t is None or now - self._js_ignored_t > 1.0:
                    self.watch.refresh()
                    self.diag.values["foreign_publishers"] = "; ".join(self.watch.foreign) or "none"
                    self.get_logger().error(f"ignoring /joint_states not from {self.p['sources.joint_states']}: {why}")
                    self.diag.publish()
                self._js_ignored_t = now
                return
        try:
            i = msg.name.index("theta")
        except ValueError:
            return
        if len(msg.position) <= i:
            return
        th = msg.position[i]
        thd = msg.velocity[i] if len(msg.velocity) > i else 0.0
        if not (math.isfinite(th) and math.isfinite(thd)):
            self.diag.count("bad_joint_states")
            return
        with self._pending_lock:
            self._tips.add_theta(msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9, th, thd, time.monotonic())
        self._resolve_pending()

    def _open(self):
        if self.p["transport"] == "tcp":
            s = socket.create_connection((self.p["tcp.host"], int(self.p["tcp.port"])), timeout=1.0)
            s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            return s, None
        fd = os.open(self.p["serial.device"], os.O_RDONLY | os.O_NOCTTY)
        try:
            attrs = termios.tcgetattr(fd)
            # raw 8N1, non-blocking reads (VMIN 0, VTIME 0): waiting is select()'s, to the poll period
            attrs[0] = 0
            attrs[1] = 0
            attrs[2] = termios.CS8 | termios.CREAD | termios.CLOCAL
            attrs[3] = 0
            attrs[4] = attrs[5] = _BAUDS[int(self.p["serial.baud"])]
            attrs[6][termios.VMIN] = 0
            attrs[6][termios.VTIME] = 0
            termios.tcsetattr(fd, termios.TCSANOW, attrs)
        except termios.error:
            os.close(fd)
            raise
        return None, fd

    def _poll_period(self) -> float:
        """How long one read waits for a byte [s]: short next to the silence timeout."""
        return min(0.005, self.p["silence_timeout"] / 4.0)

    def _ros_now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _read(self, sock, fd) -> bytes | None:
        """Bytes that arrived within one poll period; None if none did, b"" if the TCP peer closed."""
        poll = self._poll_period()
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
                self._link(False, f"tracker stream unavailable: {exc}")
                self._closing.wait(self.p["reconnect_period"])
                continue
            with self._fd_lock:
                self._sock, self._fd = sock, fd
            self._link(True, "connected")
            splitter = TrackerLineSplitter()
            self.last_seq = None  # a new connection is a new sequence
            silence = LinkSilence(self.p["silence_timeout"])
            silence.heard(self._ros_now(), time.monotonic())
            reason, retry_at_once, got_data = "tracker stream closed by peer", False, False
            try:
                while self._running:
                    chunk = self._read(sock, fd)
                    if chunk == b"":
                        break  # TCP peer closed
                    if chunk is None:
                        # Judged only after a read found no byte: a thread that was merely
                        # descheduled reads what waits for it first.
                        # A new connection has reconnect_period to deliver its first byte (a
                        # stream starting), after that silence_timeout.
                        silence.timeout = (
                            self.p["silence_timeout"]
                            if got_data
                            else max(self.p["silence_timeout"], self.p["reconnect_period"])
                        )
                        now_ros, now_wall, enc = self._ros_now(), time.monotonic(), self.theta.newest()
                        line_s = self.last_stamp if got_data else None
                        if silence.quiet(now_ros, now_wall, enc, line_s):
                            quiet_ros, quiet_wall = silence.silent_for(now_ros, now_wall, enc, line_s)
                            self.diag.count("silence_reconnects")
                            reason = (
                                f"tracker silent for {quiet_ros:.3f} s ({quiet_wall:.3f} s wall) on an open "
                                f"connection: half-open, reconnecting"
                            )
                            self.diag.values["last_silence"] = reason
                            self.diag.values["last_silence_ros_s"] = f"{quiet_ros:.6f}"
                            self.diag.values["last_silence_wall_s"] = f"{quiet_wall:.6f}"
                            # A link that was delivering: a new connection at once (a stalled
                            # peer costs one reconnect); one that never did: the retry period.
                            retry_at_once = got_data
                            break
                        continue
                    silence.heard(self._ros_now(), time.monotonic(), self.theta.newest())
                    got_data = True
                    before = splitter.overflows
                    for line in splitter.feed(chunk):
                        self._line(line)
                    if splitter.overflows != before:
                        self.diag.count("bad_lines", splitter.overflows - before)
                        self._tally(splitter.overflows - before, "bad_lines")
            except OSError as exc:
                reason = f"tracker stream lost: {exc}"
            finally:
                with self._fd_lock:
                    self._sock = self._fd = None
                if sock is not None:
                    sock.close()
                if fd is not None:
                    os.close(fd)
            self._link(False, reason)
            if not retry_at_once:
                self._closing.wait(self.p["reconnect_period"])

    def _link(self, up: bool, reason: str) -> None:
        self.connected = up
        if not up:
            self.diag.set("ERROR", reason)

    # --- one line --------------------------------------------------------------------------------
    def _tally(self, dropped: int, why: str = "", lines: int = 0) -> None:
        """Count lines (and dropped ones) for the dropped-share window."""
        w = self._win
        w["lines"] += lines + dropped
        w["dropped"] += dropped
        if dropped:
            w["why"] = why
            self._last_drop = (time.monotonic(), why)

    def _drop(self, key: str, why: str) -> None:
        self.diag.count(key)
        self.diag.values["last_dropped_line"] = why
        self._tally(1, key)

    def _line(self, line: bytes) -> None:
        self.diag.count("lines_received")
        try:
            s = decode_tracker_line(line)
        except WireFormatError as exc:
            self.diag.count("bad_lines")
            self.diag.values["last_bad_line"] = str(exc)
            self._tally(1, "bad_lines")
            return
        # Order: a line must be newer than the last in sequence and in time (replays).
        if self.last_seq is not None and s.seq <= self.last_seq:
            self._drop("replayed_lines", f"seq {s.seq} not after {self.last_seq}")
            return
        if self.last_stamp is not None and s.stamp <= self.last_stamp:
            self._drop("replayed_lines", f"stamp {s.stamp:.6f} s not after {self.last_stamp:.6f} s")
            return
        newest = self.theta.newest()
        if newest is not None and self.p["stamp_source"] == "line":
            if newest - s.stamp > self.p["max_sample_age"]:
                self._drop("stale_lines", f"line {newest - s.stamp:.3f} s behind the encoder (delayed stream)")
                return
            if s.stamp - newest > self.p["max_sample_lead"]:
                self._drop("future_lines", f"line {s.stamp - newest:.3f} s ahead of the encoder (clock)")
                return
        self.last_seq, self.last_stamp = s.seq, s.stamp
        self._tally(0, lines=1)
        if not s.beam_ok:
            self.diag.count("beam_interrupts")
            if not self.beam_interrupted:
                self.beam_interrupted = True
                self.diag.set("WARN", "beam interrupted: no tip data")
            return
        self.beam_interrupted = False
        p = self.pose.to_base((s.x, s.y, s.z))  # the line is in the tracker's frame
        self._publish(TrackerSample(seq=s.seq, stamp=s.stamp, beam_ok=True, x=p[0], y=p[1], z=p[2]))

    def _publish(self, s: TrackerSample) -> None:
        now = self.get_clock().now()
        if self.p["stamp_source"] == "line":
            sec = int(s.stamp)
            stamp = Time(seconds=sec, nanoseconds=int(round((s.stamp - sec) * 1e9))).to_msg()
            t = s.stamp
        else:
            stamp = now.to_msg()
            t = now.nanoseconds * 1e-9
        pos = PointStamped()
        pos.header.stamp = stamp
        pos.header.frame_id = self.p["frame_id"]
        pos.point.x, pos.point.y, pos.point.z = s.x, s.y, s.z
        if self.active:  # inactive (lifecycle): followed, not published
            safe_publish(self, self.pub_pos, pos)
        self.last_ok = now.nanoseconds
        # theta at this instant may still be on its way (CAN -> can_sensors -> DDS): queue
        # the sample and publish it, in order, once theta at its time is known.
        with self._pending_lock:
            self._tips.add((s, stamp), t, time.monotonic())
        self._resolve_pending()

    def _resolve_pending(self, force: bool = False) -> None:
        """Publish held samples whose theta is now known; expire the ones that waited too long."""
        # One lock over resolve + publish: both threads resolve, the output stays in order.
        with self._pending_lock:
            for (s, stamp), t, theta, why in self._tips.resolve(
                time.monotonic(), self.p["theta_wait"], self.p["theta_max_age"], self.p["theta_max_gap"], force
            ):
                if theta is None:
                    self.diag.count(f"no_theta_{why}")
                self._deflection(s, stamp, t, theta)

    def _deflection(self, s: TrackerSample, stamp, t: float, theta: float | None) -> None:
        if theta is None:
            self.diag.count("no_theta")
            return
        omega, along = tip_deflection(s.x, s.z, theta)
        if abs(along - self.p["link_length"]) > self.p["along_tolerance"]:
            self.diag.values["last_along"] = f"{along:.4f}"
            self._drop(
                "implausible_target",
                f"target {along:.3f} m along the link, not L = "
                f"{self.p['link_length']:g} +- {self.p['along_tolerance']:g} m: not the tip (reflector "
                "moved, or tracker_to_base wrong)",
            )
            return
        dyn = omega - float(self._static(theta))
        if abs(dyn) > self.p["max_dynamic_deflection"]:
            self._drop(
                "implausible_lines",
                f"deflection {dyn * 1e3:+.1f} mm off the static sag beyond "
                f"{self.p['max_dynamic_deflection'] * 1e3:.0f} mm",
            )
            return
        v = self.rate_gate.check(t, omega)
        if not v.ok:
            self._drop("implausible_lines", f"deflection {v.reason}")
            return
        if v.relocked:
            self.diag.count("deflection_relocks")
            self.diag.values["last_relock"] = v.reason
        self._publish_deflection(stamp, t, omega)

    def _publish_deflection(self, stamp, t: float, omega: float) -> None:
        msg = JointState()
        msg.header.stamp = stamp
        msg.header.frame_id = self.p["frame_id"]
        msg.name = ["tip_deflection"]
        msg.position = [omega]
        fc = self.p["rate_filter_hz"]
        if fc > 0.0 and self._prev is not None and t > self._prev[0]:
            dt = t - self._prev[0]
            raw = (omega - self._prev[1]) / dt
            a = 1.0 - math.exp(-2 * math.pi * fc * dt)
            self._rate += a * (raw - self._rate)
            msg.velocity = [self._rate]
        self._prev = (t, omega)
        if self.active:
            safe_publish(self, self.pub_def, msg)
            self.diag.count("published")

    def _check(self) -> None:
        try:
            self._check_stream()
        except Exception:
            if self.context.ok():
                raise
            # A stop shut the context down under the timer (its publishers are gone): not a fault.

    def _check_stream(self) -> None:
        self._resolve_pending()
        w = self._win
        if time.monotonic() - w["t0"] >= self.p["drop_window"]:
            self._share = (w["dropped"] / w["lines"] if w["lines"] else 0.0, w["why"])
            self.diag.values["dropped_share"] = f"{self._share[0]:.3f}"
            self._win = {"t0": time.monotonic(), "lines": 0, "dropped": 0, "why": ""}
        if self._thread is None:
            self.diag.set("ERROR", "unconfigured (lifecycle): tracker stream closed")
            return
        if not self.connected:
            return
        if not self.active:
            self.diag.set("ERROR", "inactive (lifecycle): /tip_position and /tip_deflection withheld")
            return
        now = self.get_clock().now().nanoseconds
        share, why = self._share
        if share > self.p["drop_error_share"]:
            self.diag.set("ERROR", f"dropping most tracker lines ({why})")
        elif self.beam_interrupted:
            self.diag.set("WARN", "beam interrupted: no tip data")
        elif share > self.p["drop_warn_share"] or time.monotonic() - self._last_drop[0] < self.p["drop_window"]:
            # At once on a drop (the share only comes with the window's end).
            self.diag.set("WARN", f"dropping tracker lines ({why or self._last_drop[1]})")
        elif self.last_ok is None or now - self.last_ok > self.p["stale_timeout"] * 1e9:
            self.diag.set("ERROR", "tracker stale: no valid sample")
        else:
            self.diag.set("OK", "tracker live")


def main(args=None):
    return run_node(TrackerBridgeNode, args, executor=executor_from_param)


if __name__ == "__main__":
    raise SystemExit(main())
