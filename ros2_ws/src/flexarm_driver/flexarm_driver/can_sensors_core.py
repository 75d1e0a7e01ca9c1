"""The CAN sensors' frame logic, ROS-free: encoder + load-cell frames in, joint samples out.

:class:`CanSensorsCore` takes the frames the bus delivered (``update``), the link's state
(``link_changed``, ``set_lifecycle``) and the clock (``check``), and gives the samples to
publish (theta, theta_dot, effort r(theta) F) and ``status()`` for /diagnostics. The node
(flexarm_driver.can_sensors) converts frames in and JointState out.

Effort is the measured hub torque r(theta) * F from the latest load-cell frame, with the
linkage of the hardware description, or None when the load cell is stale, invalid or
frozen: never a stale number.

Stale data: no valid encoder frame within ``stale_timeout`` -> ERROR at once (the node
publishes nothing: a consumer's own timeout sees the silence). A producer that repeats its
rolling counter for ``frozen_frames`` frames is frozen: its frames are dropped until the
counter moves again.

Plausibility (issue 12; a valid CRC says a frame is well-formed, not that it is true), each
dropped, counted and raised on /diagnostics (WARN while frames are being dropped, ERROR once
the encoder is stale because of it):

* counter: a frame must advance the rolling counter by 1..``counter_window`` (replays and
  long jumps refused until the counter runs on from the new value);
* stamps: a frame whose timestamp is not after the last accepted one;
* encoder continuity (flexarm_driver.plausibility.ContinuityGate): a step the arm cannot
  make in one sample (hub acceleration bounded from the model) or a velocity field that does
  not explain the position difference. A stream that jumped is taken again only after
  ``plausibility.relock_time`` of continuity;
* frames read late (``max_frame_age``, plausibility.ReadLateness): withheld;
* a malformed socketcand token is counted (``malformed_tokens``, can_io) and skipped.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from flexarm_model import load_params
from flexarm_model.linkage import moment_arm
from flexarm_node.config_params import param

from .hardware import HardwareDescription
from .plausibility import ContinuityGate, CounterWindow, ReadLateness, joint_bounds
from .wire import WireFormatError, decode_encoder, decode_load_cell

_V_MAX, _A_MAX = joint_bounds(load_params(), tau_limit=5000.0)

SAME_CLOCK_S = 60.0  # frame stamps this close to the node's clock are taken to be on it


@dataclass(frozen=True)
class CanSensorsConfig:
    """The frame checks' settings (every one may change at run time)."""

    stale_timeout: float = param(0.010, "no valid encoder frame for this long -> stale", "s", range=(1e-3, 10.0))
    load_cell_stale_timeout: float = param(
        0.010, "no valid load-cell frame for this long -> effort unknown", "s", range=(1e-3, 10.0)
    )
    frozen_frames: int = param(5, "repeated rolling counters before a producer counts as frozen", range=(2, 1000))
    stamp_source: str = param(
        "frame", "header.stamp from the CAN frame timestamp or the receive time", choices=("frame", "receive")
    )
    max_frame_age: float = param(
        0.010,
        "an encoder frame read later than this (its stamp-to-read delay above "
        "the stream's floor, plausibility.ReadLateness) is counted late and not "
        "published: a reader that fell behind catches up on fresh samples "
        "instead of feeding the loop old ones; 0 disables",
        "s",
        range=(0.0, 10.0),
    )
    counter_window: int = param(
        4, "a frame may advance the rolling counter by at most this (lost frames)", range=(1, 14)
    )
    max_accel: float = param(
        round(_A_MAX, 1),
        "hub acceleration bound (default: full torque plus twice the static root moment on the hub inertia, rig model)",
        "rad/s^2",
        name="plausibility.max_accel",
        range=(1.0, 1e5),
    )
    theta_margin: float = param(
        2e-4,
        "position tolerance on top of the model bound (quantisation, noise)",
        "rad",
        name="plausibility.theta_margin",
        range=(0.0, 0.1),
    )
    relock_time: float = param(
        0.5,
        "a stream that jumped is taken again after this long of self-consistent frames",
        "s",
        name="plausibility.relock_time",
        range=(0.0, 60.0),
    )


@dataclass(frozen=True)
class JointSample:
    """One /joint_states sample: stamp [ns], theta [rad], theta_dot [rad/s], effort r(theta) F [N m]
    (None: the load cell is stale, invalid or frozen)."""

    stamp_ns: int
    theta: float
    theta_dot: float
    effort: float | None


class _Track:
    """Freshness and counter bookkeeping of one producer."""

    def __init__(self):
        self.last_ok = None  # node-clock time [ns] of the last accepted frame
        self.last_counter = None
        self.repeats = 0
        self.frozen = False

    def counter(self, c: int, frozen_frames: int) -> tuple[bool, int]:
        """Update with a frame's counter; return (accept, frames lost since the last one)."""
        lost = 0
        if self.last_counter is not None:
            step = (c - self.last_counter) % 16
            if step == 0:
                self.repeats += 1
                if self.repeats + 1 >= frozen_frames:
                    self.frozen = True
                return (not self.frozen and self.repeats < 1), 0
            lost = step - 1
        self.repeats = 0
        self.frozen = False
        self.last_counter = c
        return True, lost

    def new_stream(self) -> None:
        self.last_counter, self.repeats, self.frozen = None, 0, False


def _stamp_ns(ts: float) -> int:
    sec = int(ts)
    return sec * 1_000_000_000 + min(int(round((ts - sec) * 1e9)), 999_999_999)


class CanSensorsCore:
    """Encoder and load-cell frames -> joint samples, refusals counted; not thread-safe (the
    node serialises the calls). Times are the node's clock in ns, frame stamps in s (0: none)."""

    def __init__(self, hardware: HardwareDescription, cfg: CanSensorsConfig = CanSensorsConfig()):
        self.wire, self.linkage = hardware.wire, hardware.linkage
        self.cfg = cfg
        self._counters = dict.fromkeys(
            (
                "encoder_implausible",
                "counter_out_of_window",
                "stamp_backwards",
                "malformed_tokens",
                "late_frames",
                "stamp_clock_steps",
                "encoder_superseded",
            ),
            0,
        )
        self._values: dict[str, object] = {}
        self._log: list[tuple[str, str, str]] = []
        self.enc, self.lc = _Track(), _Track()
        self.enc_window, self.lc_window = CounterWindow(cfg.counter_window), CounterWindow(cfg.counter_window)
        self.gate = ContinuityGate(_V_MAX, cfg.max_accel)
        self.enc_lateness = ReadLateness()
        self.configure(cfg)
        self.last_ts = {"enc": None, "lc": None}  # stamps [s] of the last accepted frames
        self.last_refusal_ns = None  # node-clock time of the last plausibility refusal
        self.last_refusal = ""
        self.last_late_ns = None  # node-clock time of the last frame withheld as late
        self.force = None  # rod force [N] of the latest valid load-cell frame
        self.enc_stale = True
        self.bus_open = self.connected = self.active = False
        self.level, self.message = "ERROR", "unconfigured (lifecycle): bus closed"

    def configure(self, cfg: CanSensorsConfig) -> None:
        self.cfg = cfg
        self.enc_window.window = self.lc_window.window = cfg.counter_window
        g = self.gate
        g.max_accel, g.theta_margin, g.relock_time, g.max_gap = (
            cfg.max_accel,
            cfg.theta_margin,
            cfg.relock_time,
            cfg.stale_timeout,
        )

    # --- link and lifecycle ----------------------------------------------------------------
    def set_lifecycle(self, bus_open: bool, active: bool) -> None:
        """bus_open: the node opened the bus (configured); active: samples are published."""
        self.bus_open, self.active = bus_open, active
        if not bus_open:
            self.connected = False

    def link_changed(self, up: bool, reason: str) -> str:
        """The link's news; returns 'lost' (it was up), 'up' (a new connection) or ''."""
        was, self.connected = self.connected, up
        if not up:
            self._count("bus_errors")
            self.level, self.message = "ERROR", f"CAN {reason}"
            return "lost" if was else ""
        if was:
            return ""
        # A new connection is a new stream: the rolling counters run on from wherever the
        # producers got to while the link was down (not a replay; resynchronising would withhold
        # a few frames, in lock-step a few plant ticks of wall time). Stamps must still follow
        # the last accepted ones: an old frame replayed after a reconnect is refused.
        self.enc_window = CounterWindow(self.cfg.counter_window)
        self.lc_window = CounterWindow(self.cfg.counter_window)
        self.enc.new_stream()
        self.lc.new_stream()
        self.enc_lateness.reset()
        return "up"

    # --- frames ----------------------------------------------------------------------------
    def update(self, now_ns: int, frames: list[tuple[int, bytes, float]]) -> list[JointSample]:
        """A batch of frames (can_id, data, stamp [s]) read at ``now_ns``: every frame checked,
        only the newest encoder sample published (the older ones are already superseded: a loop
        fed them would act on the past). Returns the samples to publish (none while inactive)."""
        enc = self.wire.encoder_id
        newest = max((i for i, f in enumerate(frames) if f[0] == enc), default=-1)
        out = []
        for i, (can_id, data, ts) in enumerate(frames):
            s = self._frame(can_id, data, ts, now_ns, publish=i == newest)
            if s is not None:
                out.append(s)
        return out

    def _frame(self, can_id: int, data: bytes, ts: float, now: int, publish: bool) -> JointSample | None:
        w = self.wire
        try:
            if can_id == w.encoder_id:
                return self._encoder(decode_encoder(can_id, data, w), ts, now, publish)
            if can_id == w.load_cell_id:
                self._load_cell(decode_load_cell(can_id, data, w), ts, now)
            elif can_id not in (w.valve_id, w.torque_id):  # those: the valve node's commands
                self._count("foreign_frames")
        except WireFormatError as exc:
            self._count("bad_frames")
            self._values["last_bad_frame"] = str(exc)
        return None

    def _count(self, key: str, n: int = 1) -> None:
        self._counters[key] = self._counters.get(key, 0) + n

    def _refuse(self, key: str, why: str, now: int) -> None:
        self._count(key)
        # The level's message names the kind (no changing figures: no diagnostics storm);
        # the latest detail is a value.
        self.last_refusal_ns, self.last_refusal = now, key
        self._values["last_refused_frame"] = why

    def _order_ok(self, which: str, win: CounterWindow, counter: int, ts: float, now: int) -> bool:
        """Counter inside its window and stamp after the last accepted one (replays, gaps)."""
        last = self.last_ts[which]
        if ts > 0 and last is not None and ts <= last and (win.last is None or counter != win.last):
            self._refuse("stamp_backwards", f"{which}: frame stamp {ts:.6f} s not after {last:.6f} s", now)
            return False
        verdict, _ = win.check(counter)
        if verdict == "out_of_window":
            self._refuse(
                "counter_out_of_window",
                f"{which}: counter {counter} after {win.last} (window {win.window}): replayed or out of order",
                now,
            )
            return False
        return True

    def _load_cell(self, s, ts: float, now: int) -> None:
        if not self._order_ok("lc", self.lc_window, s.counter, ts, now):
            return
        ok, lost = self.lc.counter(s.counter, self.cfg.frozen_frames)
        if lost:
            self._count("load_cell_lost_frames", lost)
        if self.lc.frozen:
            self._count("load_cell_frozen_frames")
            self.force = None
            return
        if not ok:
            return
        if not s.valid or s.saturated:
            self._count("load_cell_invalid")
            self.force = None
            return
        if ts > 0:
            self.last_ts["lc"] = ts
        self.force = s.force
        self.lc.last_ok = now

    def _encoder(self, s, ts: float, now: int, publish: bool) -> JointSample | None:
        cfg = self.cfg
        if not self._order_ok("enc", self.enc_window, s.counter, ts, now):
            return None
        ok, lost = self.enc.counter(s.counter, cfg.frozen_frames)
        if lost:
            self._count("encoder_lost_frames", lost)
        if self.enc.frozen:
            self._count("encoder_frozen_frames")
            return None
        if not ok:
            return None
        if not s.valid or s.saturated or not (math.isfinite(s.theta) and math.isfinite(s.theta_dot)):
            self._count("encoder_invalid")
            return None
        # Continuity on the sensor's own time base (frame stamps; receive time without them).
        v = self.gate.check(ts if ts > 0 else now * 1e-9, s.theta, s.theta_dot)
        if not v.ok:
            self._refuse("encoder_implausible", f"encoder: {v.reason}", now)
            return None
        if v.relocked:
            self._count("encoder_relocks")
            self._values["last_relock"] = v.reason
        if ts > 0:
            self.last_ts["enc"] = ts
        # Judged only when the stamps run on a clock near this node's (within a minute):
        # sim-time stamps read on a wall clock (lock-step) have no lateness to judge.
        judged = ts > 0 and abs(now * 1e-9 - ts) < SAME_CLOCK_S
        steps = self.enc_lateness.steps
        late = self.enc_lateness.update(ts, now * 1e-9) if judged else 0.0
        if self.enc_lateness.steps != steps:
            self._count("stamp_clock_steps")
            self._log.append(
                ("warn", "encoder stamps stepped against this clock: lateness judged from the new offset", "clock_step")
            )
        if cfg.max_frame_age > 0 and late > cfg.max_frame_age:
            # Read late (this reader fell behind: a backlog in the socket): the stream's
            # bookkeeping follows it, but a sample this old would only destabilise the loop.
            # Withheld frames leave the stream stale until fresh ones arrive again.
            self._count("late_frames")
            self._values["last_late_frame_ms"] = round(late * 1e3, 1)
            self.last_late_ns = now
            text = (
                f"encoder frames read {late * 1e3:.0f} ms late (> {cfg.max_frame_age * 1e3:g} ms; "
                "this reader fell behind): withheld"
            )
            self._log.append(("warn", text, "late"))
            return None
        self.enc.last_ok = now
        if not publish:
            self._count("encoder_superseded")
            return None
        lc_last = self.lc.last_ok
        lc_fresh = self.force is not None and lc_last is not None and now - lc_last <= cfg.load_cell_stale_timeout * 1e9
        if not self.active:
            return None  # inactive (lifecycle): the stream is followed, nothing published
        self._count("published")
        stamp = _stamp_ns(ts) if cfg.stamp_source == "frame" and ts > 0 else now
        effort = float(moment_arm(s.theta, self.linkage)) * self.force if lc_fresh else None
        return JointSample(stamp, s.theta, s.theta_dot, effort)

    # --- the periodic check ------------------------------------------------------------------
    def check(self, now_ns: int, malformed_tokens: int = 0) -> None:
        """Staleness and the level; ``malformed_tokens``: can_io's count of this process."""
        cfg = self.cfg
        self._counters["malformed_tokens"] = malformed_tokens
        last = self.enc.last_ok
        stale = last is None or now_ns - last > cfg.stale_timeout * 1e9
        # Refusals within the last second: the level says so, not only a counter.
        refusing = self.last_refusal_ns is not None and now_ns - self.last_refusal_ns < 1e9
        why = f" ({self.last_refusal})" if refusing else ""
        lc_last = self.lc.last_ok
        lc_stale = lc_last is None or self.force is None or now_ns - lc_last > cfg.load_cell_stale_timeout * 1e9
        if stale and not self.enc_stale:
            self._count("encoder_stale_events")
        self.enc_stale = stale
        if not self.bus_open:
            self.level, self.message = "ERROR", "unconfigured (lifecycle): bus closed"
        elif not self.connected:
            pass  # link_changed already said why
        elif not self.active:
            self.level, self.message = "ERROR", "inactive (lifecycle): /joint_states withheld"
        elif self.enc.frozen:
            self.level, self.message = "ERROR", "encoder frozen (rolling counter stuck): /joint_states withheld"
        elif stale:
            late = self.last_late_ns is not None and now_ns - self.last_late_ns < 1e9
            why = " (frames read late)" if late and not why else why
            self.level, self.message = "ERROR", f"encoder stale: /joint_states withheld{why}"
        elif refusing:
            self.level, self.message = "WARN", f"implausible frames dropped{why}"
        elif self.lc.frozen:
            self.level, self.message = "WARN", "load cell frozen: effort withheld"
        elif lc_stale:
            self.level, self.message = "WARN", "load cell stale: effort withheld"
        else:
            self.level, self.message = "OK", "encoder and load cell live"

    def status(self) -> dict:
        """level 'OK' | 'WARN' | 'ERROR', message, counters and values for /diagnostics."""
        return {
            "level": self.level,
            "message": self.message,
            "counters": dict(self._counters),
            "values": dict(self._values),
        }

    def take_log(self) -> list[tuple[str, str, str]]:
        """The console lines (level, text, throttle key) since the last call: the node says a
        key's line at most every few seconds (a backlog is hundreds of late frames)."""
        out, self._log = self._log, []
        return out
