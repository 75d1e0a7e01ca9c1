"""The laser-tracker bridge's logic, ROS-free: tracker lines in, tip samples (or refusals) out.

:class:`TrackerBridgeCore` takes the events of the bridge (bytes read, a read that found
none, the link up or down, a /joint_states sample, the periodic tick, the lifecycle) as plain
values, with the time (:class:`Now`), and gives back what to publish
(:class:`TrackerOutputs`); :meth:`TrackerBridgeCore.status` is /diagnostics' content.

Each valid tracker line (wire format in flexarm_driver.wire) gives the tip position in
the tracker's own frame; it is converted at once to base_link with the tracker's pose
there (``tracker_to_base.translation`` t, ``tracker_to_base.rpy``: p_base = R p + t,
flexarm_driver.extrinsics), and /tip_position is that point (X, Y, Z) in base_link
(REP-103: x forward along the link at theta = 0, y left, z up; the arm moves in x-z).
With theta at the line's sample time (from /joint_states, interpolated, or
extrapolated with theta_dot over at most ``theta_max_age``; flexarm_driver.tip_matching)
the tip deflection is the component of the tip position perpendicular to the undeformed link:

    omega(L) = -X sin(theta) + Z cos(theta)

which is the paper's omega(L, t) = y(L, t) - L theta(t) with y measured across the
link (exact for the model's kinematics, tip = L e_link + omega e_normal).  The
along-link component X cos(theta) + Z sin(theta) must be within ``along_tolerance``
of ``link_length``, else the target is not the tip (reflector moved, wrong frame or
a wrong ``tracker_to_base``): counted as ``implausible_target`` and nothing is published.

A beam interrupt (status BI) or any malformed line is counted and never published.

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
  ``reconnect_period``) is half-open: the core asks for a reconnect (at once if it had
  delivered data). Silence is judged only after a read that found no byte (a thread
  descheduled with bytes waiting reads them first), on two clocks, both of which must
  exceed the timeout (:class:`LinkSilence`);
* the level reflects the share of lines dropped over the last ``drop_window``
  (WARN beyond ``drop_warn_share``, ERROR beyond ``drop_error_share``);
* /joint_states (theta) is taken only from one DDS writer (publication sequence numbers,
  flexarm_driver.plausibility.StreamGate; the node's graph check says whether it may lock).

omega_dot(L) is given only when ``rate_filter_hz`` > 0 (first-order filtered difference);
otherwise the rate is None (unknown).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

from flexarm_node.config_params import check_node_names, executor_param, param, sources_param

from .extrinsics import TrackerPose
from .plausibility import RateGate, StreamGate
from .tip_matching import ThetaHistory, TipMatcher, tip_deflection
from .wire import TrackerLineSplitter, WireFormatError, decode_tracker_line

__all__ = [
    "BAUDS",
    "TrackerTcpConfig",
    "TrackerSerialConfig",
    "TrackerBridgeConfig",
    "Now",
    "Lifecycle",
    "LinkUp",
    "LinkDown",
    "Received",
    "NothingReceived",
    "JointSample",
    "Tick",
    "TipPosition",
    "TipDeflection",
    "TrackerOutputs",
    "LinkSilence",
    "TrackerBridgeCore",
]

#: serial baud rates the bridge can set (termios B<rate>)
BAUDS = (9600, 19200, 38400, 57600, 115200, 230400, 460800, 921600)


@dataclass(frozen=True)
class TrackerTcpConfig:
    host: str = param("127.0.0.1", "tracker bridge TCP host", read_only=True)
    port: int = param(29537, "tracker bridge TCP port", range=(1, 65535), read_only=True)


@dataclass(frozen=True)
class TrackerSerialConfig:
    device: str = param("/tmp/flexarm_tracker", "serial device (tty path)", read_only=True)
    baud: int = param(921600, "serial baud rate", read_only=True)

    def __post_init__(self) -> None:
        if self.baud not in BAUDS:
            raise ValueError(f"serial.baud must be one of {list(BAUDS)}")


@dataclass(frozen=True)
class TrackerBridgeConfig:
    """The bridge's parameters (flexarm_node.config_params: each field is one, nested ones prefixed)."""

    executor: str = executor_param()
    transport: str = param("tcp", "tracker stream transport", choices=("tcp", "serial"), read_only=True)
    tcp: TrackerTcpConfig = field(default_factory=TrackerTcpConfig)
    serial: TrackerSerialConfig = field(default_factory=TrackerSerialConfig)
    frame_id: str = param("base_link", "frame of /tip_position", read_only=True)
    # the tracker's pose in base_link: each line is converted with it
    tracker_to_base: TrackerPose = field(default_factory=TrackerPose)
    link_length: float = param(4.5, "link length L (plausibility check of the target)", "m", range=(0.1, 100.0))
    along_tolerance: float = param(0.10, "allowed |along-link distance - L| of the target", "m", range=(1e-4, 10.0))
    theta_max_age: float = param(0.0015, "max extrapolation of theta to the tracker sample time", "s", range=(0.0, 1.0))
    theta_max_gap: float = param(
        0.0015, "max spacing of the encoder samples theta is interpolated between", "s", range=(1e-4, 1.0)
    )
    theta_wait: float = param(
        0.100,
        "how long a tracker sample waits for theta at its time: on the samples' stamps while "
        "lines come in (theta merely late is not lost), on wall time once theta stops",
        "s",
        range=(0.0, 1.0),
    )
    stale_timeout: float = param(0.05, "no valid tracker sample for this long -> stale", "s", range=(1e-3, 10.0))
    rate_filter_hz: float = param(
        0.0, "cut-off of the omega_dot(L) filter; 0 = do not publish a rate", "Hz", range=(0.0, 500.0)
    )
    stamp_source: str = param(
        "line", "header.stamp from the tracker's sample time or the receive time", choices=("line", "receive")
    )
    reconnect_period: float = param(0.5, "retry period after a lost stream", "s", range=(0.01, 60.0))
    diagnostics_period: float = param(1.0, "period of /diagnostics", "s", range=(0.05, 60.0), read_only=True)
    # --- plausibility and single source (issue 12) ---
    max_dynamic_deflection: float = param(
        0.06, "allowed |omega(L) - static sag at theta| (vibration allowance)", "m", range=(1e-4, 10.0)
    )
    max_deflection_rate: float = param(
        1.0,
        "allowed |d omega(L)/dt| between lines (first mode 1.55 Hz at the allowance: 0.6 m/s)",
        "m/s",
        range=(1e-3, 100.0),
    )
    relock_time: float = param(
        1.0,
        "a deflection stream that jumped is taken again after this long of self-consistent lines",
        "s",
        range=(0.0, 60.0),
        name="plausibility.relock_time",
    )
    max_sample_age: float = param(
        0.05, "a line this far behind the newest encoder stamp is stale", "s", range=(1e-3, 10.0)
    )
    max_sample_lead: float = param(
        1.0,
        "a line this far ahead of the newest encoder stamp is refused (clock sanity; a smaller "
        "lead waits for theta, theta_wait)",
        "s",
        range=(1e-3, 100.0),
    )
    silence_timeout: float = param(
        0.03,
        "no byte for this long on an open connection, on the node's clock and on wall time -> "
        "reconnect (half-open); several line periods of the stream (1 kHz: 30 ms)",
        "s",
        range=(0.005, 60.0),
    )
    drop_window: float = param(0.5, "window of the dropped-line share", "s", range=(0.05, 60.0))
    drop_warn_share: float = param(0.05, "share of dropped lines -> WARN", "", range=(0.0, 1.0))
    drop_error_share: float = param(0.5, "share of dropped lines -> ERROR", "", range=(0.0, 1.0))
    sources_joint_states: list = sources_param("joint_states", "can_sensors")

    def __post_init__(self) -> None:
        check_node_names("sources.joint_states", self.sources_joint_states)


# --------------------------------------------------------------------------- events


@dataclass(frozen=True)
class Now:
    """The time of an event: the node's ROS clock (sim time in lock-step) and the wall clock."""

    ros_ns: int
    wall: float  # monotonic [s]

    @property
    def ros(self) -> float:
        return self.ros_ns * 1e-9


@dataclass(frozen=True)
class Lifecycle:
    """The node's lifecycle: the stream open (configured) and the output on (active)."""

    opened: bool
    active: bool


@dataclass(frozen=True)
class LinkUp:
    """A new connection: a new sequence, a new silence clock."""


@dataclass(frozen=True)
class LinkDown:
    reason: str


@dataclass(frozen=True)
class Received:
    chunk: bytes


@dataclass(frozen=True)
class NothingReceived:
    """A read found no byte within its poll period (only then is silence judged)."""


@dataclass(frozen=True)
class JointSample:
    """One /joint_states message: its stamp [s], theta [rad] (None: no theta in it),
    theta_dot [rad/s], the DDS publication sequence number (None: unknown) and whether the
    graph shows exactly the allowed writer (the gate may lock onto a stream)."""

    stamp: float
    theta: float | None
    theta_dot: float = 0.0
    seq: float | None = None
    may_lock: bool = True


@dataclass(frozen=True)
class Tick:
    """The periodic check: waiting samples resolved, the drop window, the level."""


@dataclass(frozen=True)
class TipPosition:
    stamp_ns: int
    x: float
    y: float
    z: float


@dataclass(frozen=True)
class TipDeflection:
    stamp_ns: int
    omega: float  # [m]
    rate: float | None  # [m/s]; None: not estimated (rate_filter_hz 0)


@dataclass
class TrackerOutputs:
    positions: list[TipPosition] = field(default_factory=list)  # for /tip_position
    deflections: list[TipDeflection] = field(default_factory=list)  # for /tip_deflection
    reconnect: str = ""  # close the link now, why (half-open)
    retry_at_once: bool = False  # ... and open a new one without the retry period
    ignored_joint_states: str = ""  # why a /joint_states sample was dropped (another writer)
    status_changed: bool = False  # level or message changed: say it at once


# --------------------------------------------------------------------------- silence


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


# --------------------------------------------------------------------------- core

#: counters on /diagnostics from the start (0 until seen)
_COUNTERS = (
    "implausible_lines",
    "implausible_target",
    "replayed_lines",
    "stale_lines",
    "future_lines",
    "silence_reconnects",
    "ignored_joint_states",
)
_UNCONFIGURED = "unconfigured (lifecycle): tracker stream closed"


def _static_sag() -> Callable[[float], float]:
    from flexarm_model import load_params
    from flexarm_model.arm import ArmModel

    model = ArmModel(load_params(), n_modes=1)
    return lambda theta: float(model.static_tip_deflection(theta))


def _stamp_ns(t: float) -> int:
    sec = int(t)
    return sec * 1_000_000_000 + int(round((t - sec) * 1e9))


class TrackerBridgeCore:
    """Tracker lines + theta -> tip position and deflection, with the plausibility checks.

    Not thread-safe: the node calls it under one lock (so the output stays in order).
    ``static_sag(theta)``: the model's omega(L) at rest [m] (default: the rig's arm model).
    """

    def __init__(self, config: TrackerBridgeConfig, static_sag: Callable[[float], float] | None = None):
        self._static = static_sag if static_sag is not None else _static_sag()
        self.cfg = config
        self._rate_gate = RateGate(config.max_deflection_rate, 1e-4, config.relock_time, config.stale_timeout)
        self._js_gate = StreamGate(1000, relock_after=0.2)
        self._theta = ThetaHistory(size=2048)  # 2 s at 1 kHz: beyond any lag a line waits out (theta_wait)
        self._tips = TipMatcher(self._theta)  # samples waiting for theta at their stamp
        self._counters: dict[str, int] = dict.fromkeys(_COUNTERS, 0)
        self._values: dict[str, str] = {}
        self._level, self._message = "ERROR", _UNCONFIGURED
        self._changed = False
        self._opened = self._active = self._connected = False
        self._splitter = TrackerLineSplitter()
        self._silence = LinkSilence(config.silence_timeout)
        self._got_data = False
        self._last_seq: int | None = None
        self._last_stamp: float | None = None
        self._last_ok: int | None = None  # ROS-clock ns of the last valid sample
        self._beam_interrupted = False
        self._prev: tuple[float, float] | None = None  # (t, omega) for the rate filter
        self._rate = 0.0
        self._win = {"t0": None, "lines": 0, "dropped": 0, "why": ""}
        self._share = (0.0, "")  # dropped share of the last window, main reason
        self._last_drop = (-math.inf, "")  # wall time and reason of the last dropped line

    # ------------------------------------------------------------------ interface
    def configure(self, config: TrackerBridgeConfig) -> None:
        """A new configuration (a parameter set): applies from the next event, state kept."""
        self.cfg = config
        g = self._rate_gate
        g.max_rate, g.relock_time, g.max_gap = config.max_deflection_rate, config.relock_time, config.stale_timeout

    def update(self, now: Now, event) -> TrackerOutputs:
        out = TrackerOutputs()
        if self._win["t0"] is None:
            self._win["t0"] = now.wall
        if isinstance(event, Received):
            self._received(now, event.chunk, out)
        elif isinstance(event, NothingReceived):
            self._nothing_received(now, out)
        elif isinstance(event, JointSample):
            self._joint(now, event, out)
        elif isinstance(event, Tick):
            self._tick(now, out)
        elif isinstance(event, LinkUp):
            self._connected, self._got_data, self._last_seq = True, False, None  # a new sequence
            self._splitter = TrackerLineSplitter()
            self._silence = LinkSilence(self.cfg.silence_timeout)
            self._silence.heard(now.ros, now.wall)
        elif isinstance(event, LinkDown):
            self._connected = False
            self._set("ERROR", event.reason)
        elif isinstance(event, Lifecycle):
            self._opened, self._active = event.opened, event.active
            if not event.opened:
                self._connected = False
        else:
            raise TypeError(f"not a tracker bridge event: {event!r}")
        out.status_changed, self._changed = self._changed, False
        return out

    def status(self) -> dict:
        return {
            "level": self._level,
            "message": self._message,
            "connected": self._connected,
            "counters": dict(self._counters),
            "values": dict(self._values),
        }

    # ------------------------------------------------------------------ bookkeeping
    def _set(self, level: str, message: str) -> None:
        if (level, message) != (self._level, self._message):
            self._level, self._message, self._changed = level, message, True

    def _count(self, key: str, n: int = 1) -> None:
        self._counters[key] = self._counters.get(key, 0) + n

    def _tally(self, now: Now, dropped: int, why: str = "", lines: int = 0) -> None:
        """Count lines (and dropped ones) for the dropped-share window."""
        w = self._win
        w["lines"] += lines + dropped
        w["dropped"] += dropped
        if dropped:
            w["why"] = why
            self._last_drop = (now.wall, why)

    def _drop(self, now: Now, key: str, why: str) -> None:
        self._count(key)
        self._values["last_dropped_line"] = why
        self._tally(now, 1, key)

    # ------------------------------------------------------------------ the link
    def _received(self, now: Now, chunk: bytes, out: TrackerOutputs) -> None:
        self._silence.heard(now.ros, now.wall, self._theta.newest())
        self._got_data = True
        before = self._splitter.overflows
        for line in self._splitter.feed(chunk):
            self._line(now, line, out)
        if self._splitter.overflows != before:
            self._count("bad_lines", self._splitter.overflows - before)
            self._tally(now, self._splitter.overflows - before, "bad_lines")

    def _nothing_received(self, now: Now, out: TrackerOutputs) -> None:
        cfg = self.cfg
        # A new connection has reconnect_period to deliver its first byte (a stream
        # starting), after that silence_timeout.
        s = self._silence
        s.timeout = cfg.silence_timeout if self._got_data else max(cfg.silence_timeout, cfg.reconnect_period)
        enc, line_s = self._theta.newest(), (self._last_stamp if self._got_data else None)
        if not s.quiet(now.ros, now.wall, enc, line_s):
            return
        quiet_ros, quiet_wall = s.silent_for(now.ros, now.wall, enc, line_s)
        self._count("silence_reconnects")
        out.reconnect = (
            f"tracker silent for {quiet_ros:.3f} s ({quiet_wall:.3f} s wall) on an open connection: "
            "half-open, reconnecting"
        )
        self._values["last_silence"] = out.reconnect
        self._values["last_silence_ros_s"] = f"{quiet_ros:.6f}"
        self._values["last_silence_wall_s"] = f"{quiet_wall:.6f}"
        # A link that was delivering: a new connection at once (a stalled peer costs one
        # reconnect); one that never did: the retry period.
        out.retry_at_once = self._got_data

    # ------------------------------------------------------------------ one line
    def _line(self, now: Now, line: bytes, out: TrackerOutputs) -> None:
        cfg = self.cfg
        self._count("lines_received")
        try:
            s = decode_tracker_line(line)
        except WireFormatError as exc:
            self._count("bad_lines")
            self._values["last_bad_line"] = str(exc)
            self._tally(now, 1, "bad_lines")
            return
        # Order: a line must be newer than the last in sequence and in time (replays).
        if self._last_seq is not None and s.seq <= self._last_seq:
            return self._drop(now, "replayed_lines", f"seq {s.seq} not after {self._last_seq}")
        if self._last_stamp is not None and s.stamp <= self._last_stamp:
            return self._drop(now, "replayed_lines", f"stamp {s.stamp:.6f} s not after {self._last_stamp:.6f} s")
        newest = self._theta.newest()
        if newest is not None and cfg.stamp_source == "line":
            if newest - s.stamp > cfg.max_sample_age:
                return self._drop(
                    now, "stale_lines", f"line {newest - s.stamp:.3f} s behind the encoder (delayed stream)"
                )
            if s.stamp - newest > cfg.max_sample_lead:
                return self._drop(now, "future_lines", f"line {s.stamp - newest:.3f} s ahead of the encoder (clock)")
        self._last_seq, self._last_stamp = s.seq, s.stamp
        self._tally(now, 0, lines=1)
        if not s.beam_ok:
            self._count("beam_interrupts")
            if not self._beam_interrupted:
                self._beam_interrupted = True
                self._set("WARN", "beam interrupted: no tip data")
            return
        self._beam_interrupted = False
        x, y, z = cfg.tracker_to_base.to_base((s.x, s.y, s.z))  # the line is in the tracker's frame
        if cfg.stamp_source == "line":
            stamp_ns, t = _stamp_ns(s.stamp), s.stamp
        else:
            stamp_ns, t = now.ros_ns, now.ros
        if self._active:  # inactive (lifecycle): followed, not published
            out.positions.append(TipPosition(stamp_ns, x, y, z))
        self._last_ok = now.ros_ns
        # theta at this instant may still be on its way (CAN -> can_sensors -> DDS): hold the
        # sample and give it, in order, once theta at its time is known.
        self._tips.add((stamp_ns, x, z), t, now.wall)
        self._resolve(now, out)

    # ------------------------------------------------------------------ theta
    def _joint(self, now: Now, j: JointSample, out: TrackerOutputs) -> None:
        if j.seq is not None:
            ok, why = self._js_gate.check(j.seq, now.wall, j.may_lock)
            if not ok:
                self._count("ignored_joint_states")
                self._values["last_ignored_joint_states"] = why
                out.ignored_joint_states = why
                return
        if j.theta is None:
            return
        if not (math.isfinite(j.theta) and math.isfinite(j.theta_dot)):
            self._count("bad_joint_states")
            return
        self._tips.add_theta(j.stamp, j.theta, j.theta_dot, now.wall)
        self._resolve(now, out)

    def _resolve(self, now: Now, out: TrackerOutputs) -> None:
        """Give the held samples whose theta is now known; expire the ones that waited too long."""
        cfg = self.cfg
        for (stamp_ns, x, z), t, theta, why in self._tips.resolve(
            now.wall, cfg.theta_wait, cfg.theta_max_age, cfg.theta_max_gap
        ):
            if theta is None:
                self._count(f"no_theta_{why}")
                self._count("no_theta")
                continue
            self._deflection(now, stamp_ns, t, x, z, theta, out)

    def _deflection(self, now: Now, stamp_ns: int, t: float, x: float, z: float, theta: float, out) -> None:
        cfg = self.cfg
        omega, along = tip_deflection(x, z, theta)
        if abs(along - cfg.link_length) > cfg.along_tolerance:
            self._values["last_along"] = f"{along:.4f}"
            return self._drop(
                now,
                "implausible_target",
                f"target {along:.3f} m along the link, not L = {cfg.link_length:g} +- {cfg.along_tolerance:g} m: "
                "not the tip (reflector moved, or tracker_to_base wrong)",
            )
        dyn = omega - self._static(theta)
        if abs(dyn) > cfg.max_dynamic_deflection:
            return self._drop(
                now,
                "implausible_lines",
                f"deflection {dyn * 1e3:+.1f} mm off the static sag beyond {cfg.max_dynamic_deflection * 1e3:.0f} mm",
            )
        v = self._rate_gate.check(t, omega)
        if not v.ok:
            return self._drop(now, "implausible_lines", f"deflection {v.reason}")
        if v.relocked:
            self._count("deflection_relocks")
            self._values["last_relock"] = v.reason
        rate = None
        if cfg.rate_filter_hz > 0.0 and self._prev is not None and t > self._prev[0]:
            dt = t - self._prev[0]
            a = 1.0 - math.exp(-2 * math.pi * cfg.rate_filter_hz * dt)
            self._rate += a * ((omega - self._prev[1]) / dt - self._rate)
            rate = self._rate
        self._prev = (t, omega)
        if self._active:
            out.deflections.append(TipDeflection(stamp_ns, omega, rate))
            self._count("published")

    # ------------------------------------------------------------------ the periodic check
    def _tick(self, now: Now, out: TrackerOutputs) -> None:
        cfg = self.cfg
        self._resolve(now, out)
        w = self._win
        if now.wall - w["t0"] >= cfg.drop_window:
            self._share = (w["dropped"] / w["lines"] if w["lines"] else 0.0, w["why"])
            self._values["dropped_share"] = f"{self._share[0]:.3f}"
            self._win = {"t0": now.wall, "lines": 0, "dropped": 0, "why": ""}
        if not self._opened:
            return self._set("ERROR", _UNCONFIGURED)
        if not self._connected:
            return  # the link's own reason stands
        if not self._active:
            return self._set("ERROR", "inactive (lifecycle): /tip_position and /tip_deflection withheld")
        share, why = self._share
        if share > cfg.drop_error_share:
            self._set("ERROR", f"dropping most tracker lines ({why})")
        elif self._beam_interrupted:
            self._set("WARN", "beam interrupted: no tip data")
        elif share > cfg.drop_warn_share or now.wall - self._last_drop[0] < cfg.drop_window:
            # At once on a drop (the share only comes with the window's end).
            self._set("WARN", f"dropping tracker lines ({why or self._last_drop[1]})")
        elif self._last_ok is None or now.ros_ns - self._last_ok > cfg.stale_timeout * 1e9:
            self._set("ERROR", "tracker stale: no valid sample")
        else:
            self._set("OK", "tracker live")
