"""CAN sensors node: encoder + load cell -> /joint_states (theta, theta_dot, r(theta) F).

Run: ``ros2 run flexarm_driver can_sensors`` or ``python -m flexarm_driver.can_sensors``
(``--ros-args --params-file config/driver.yaml``). A managed node (flexarm_node.managed):
configure opens the bus, activate starts /joint_states; ``autostart:=true`` does both at start.

One JointState per encoder frame (1 kHz on the rig), stamped with the frame's
timestamp (SocketCAN receive time on the rig; the plant's sample time in the
simulator) unless ``stamp_source`` is ``receive``.  Effort is the measured hub torque
r(theta) * F from the latest load-cell frame, or empty when the load cell is stale,
invalid or frozen: never a stale number.

Stale data: no valid encoder frame within ``stale_timeout`` -> nothing is published
(a consumer's own timeout sees the silence) and /diagnostics says ERROR at once.
A producer that repeats its rolling counter for ``frozen_frames`` frames is frozen:
its frames are dropped until the counter moves again.

Plausibility (issue 12; a valid CRC says a frame is well-formed, not that it is
true), each dropped, counted and raised on /diagnostics (WARN while frames are
being dropped, ERROR once the encoder is stale because of it):

* counter: a frame must advance the rolling counter by 1..``counter_window``
  (replays and long jumps refused until the counter runs on from the new value);
* stamps: a frame whose timestamp is not after the last accepted one;
* encoder continuity (flexarm_driver.plausibility.ContinuityGate): a step the
  arm cannot make in one sample (hub acceleration bounded from the model) or a
  velocity field that does not explain the position difference.  A stream that
  jumped is taken again only after ``plausibility.relock_time`` of continuity.
* a malformed socketcand token is counted (``malformed_tokens``) and skipped.
"""

from __future__ import annotations

import math
import threading

from rclpy.time import Time
from sensor_msgs.msg import JointState

from flexarm_model import load_params
from flexarm_model.linkage import moment_arm
from flexarm_node import topics
from flexarm_node.diagnostics import Diagnostics
from flexarm_node.managed import ManagedNode
from flexarm_node.node_support import LogThrottle, PeriodicThread
from flexarm_node.params import Param, declare_params
from flexarm_node.run import EXECUTOR_PARAM, executor_from_param, run_node, safe_publish
from flexarm_node.safe_state_log import log_lines

from . import can_io
from .can_io import CanLink
from .common import CAN_PARAMS, LINKAGE_PARAMS, WIRE_PARAMS, linkage_geometry, wire_config
from .plausibility import ContinuityGate, CounterWindow, ReadLateness, joint_bounds
from .wire import WireFormatError, decode_encoder, decode_load_cell

_V_MAX, _A_MAX = joint_bounds(load_params(), tau_limit=5000.0)

NODE_PARAMS = [
    EXECUTOR_PARAM,
    Param("joint_name", "theta", "joint name in /joint_states", read_only=True),
    Param("stale_timeout", 0.010, "no valid encoder frame for this long [s] -> stale", lo=1e-3, hi=10.0),
    Param(
        "load_cell_stale_timeout",
        0.010,
        "no valid load-cell frame for this long [s] -> effort unknown",
        lo=1e-3,
        hi=10.0,
    ),
    Param("frozen_frames", 5, "repeated rolling counters before a producer counts as frozen", lo=2, hi=1000),
    Param(
        "stamp_source",
        "frame",
        "header.stamp from the CAN frame timestamp or the receive time",
        choices=("frame", "receive"),
    ),
    Param(
        "max_frame_age",
        0.010,
        "an encoder frame read later than this [s] (its stamp-to-read delay above the stream's "
        "floor, plausibility.ReadLateness) is counted late and not published: a reader that fell "
        "behind catches up on fresh samples instead of feeding the loop old ones; 0 disables",
        lo=0.0,
        hi=10.0,
    ),
    Param("diagnostics_period", 1.0, "period of /diagnostics [s]", lo=0.05, hi=60.0, read_only=True),
    Param("check_period", 0.005, "period of the stale-data check [s]", lo=1e-3, hi=1.0, read_only=True),
    # --- plausibility (issue 12) ---
    Param("counter_window", 4, "a frame may advance the rolling counter by at most this (lost frames)", lo=1, hi=14),
    Param(
        "plausibility.max_accel",
        round(_A_MAX, 1),
        "hub acceleration bound [rad/s^2] (default: full torque "
        "plus twice the static root moment on the hub inertia, rig model)",
        lo=1.0,
        hi=1e5,
    ),
    Param(
        "plausibility.theta_margin",
        2e-4,
        "position tolerance on top of the model bound [rad] (quantisation, noise)",
        lo=0.0,
        hi=0.1,
    ),
    Param(
        "plausibility.relock_time",
        0.5,
        "a stream that jumped is taken again after this long of self-consistent frames [s]",
        lo=0.0,
        hi=60.0,
    ),
]


SAME_CLOCK_S = 60.0  # frame stamps this close to the node's clock are taken to be on it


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


class CanSensorsNode(ManagedNode):
    """Lifecycle (flexarm_node.managed): configure opens the bus, activate publishes."""

    def __init__(self, **kwargs):
        super().__init__("can_sensors", **kwargs)
        self.p = declare_params(self, CAN_PARAMS + WIRE_PARAMS + LINKAGE_PARAMS + NODE_PARAMS)
        self.wire = wire_config(self.p)
        self.geometry = linkage_geometry(self.p)
        # Deep history: a slow reliable reader (a loaded bridge) must not lose samples.
        self.pub = self.create_publisher(JointState, topics.JOINT_STATES.name, 100)
        self.diag = Diagnostics(
            self,
            "flexarm_driver: can_sensors",
            f"{self.p['can.interface']}:{self.p['can.channel']}",
            self.p["diagnostics_period"],
        )
        self._lock = threading.Lock()
        self.enc = _Track()
        self.lc = _Track()
        self.enc_window = CounterWindow(self.p["counter_window"])
        self.lc_window = CounterWindow(self.p["counter_window"])
        self.gate = ContinuityGate(
            _V_MAX,
            self.p["plausibility.max_accel"],
            theta_margin=self.p["plausibility.theta_margin"],
            relock_time=self.p["plausibility.relock_time"],
            max_gap=self.p["stale_timeout"],
        )
        self.last_ts = {"enc": None, "lc": None}
        self.last_refusal_ns = None  # node-clock time of the last plausibility refusal
        self.last_refusal = ""
        self.last_late_ns = None  # node-clock time of the last frame withheld as late
        self.enc_lateness = ReadLateness()
        self._say = LogThrottle(5.0)  # per-frame console lines (node_support.LogThrottle)
        for key in (
            "encoder_implausible",
            "counter_out_of_window",
            "stamp_backwards",
            "malformed_tokens",
            "late_frames",
            "encoder_superseded",
        ):
            self.diag.count(key, 0)
        self.force = None
        self.enc_stale = True
        self.connected = False
        self.link: CanLink | None = None
        # A thread, not an executor timer: 200 checks a second would be 200 executor wakes.
        self._checker = PeriodicThread(self, self.p["check_period"], self._check, "can-sensors-check")
        self.diag.set("ERROR", "unconfigured (lifecycle): bus closed")
        self.get_logger().info(
            f"can_sensors on {self.p['can.interface']}:{self.p['can.channel']} "
            f"(encoder 0x{self.wire.encoder_id:x}, load cell 0x{self.wire.load_cell_id:x})"
        )
        self._checker.start()
        self.autostart()

    def open_hardware(self) -> None:
        self.link = CanLink(
            self.p,
            self._on_frame,
            self._on_link,
            on_realtime=lambda res: log_lines(self.get_logger(), res.lines("CAN receive thread")),
            on_frames=self._on_frames,
        )

    def close_hardware(self) -> None:
        if self.link is not None:
            self.link.close()
        self.link, self.connected = None, False

    def destroy_node(self):
        self._checker.stop()
        return super().destroy_node()

    def close(self) -> None:
        self._checker.stop()
        self.close_hardware()

    # --- bus thread -----------------------------------------------------------------------
    def _on_link(self, up: bool, reason: str) -> None:
        was, self.connected = self.connected, up
        if not up:
            self.diag.count("bus_errors")
            self.diag.set("ERROR", f"CAN {reason}")
            if was:  # the console says it once per loss, not at every retry
                self.get_logger().error(f"CAN link lost: {reason}; /joint_states withheld, reconnecting")
        elif not was:
            # A new connection is a new stream: the rolling counters run on from wherever the
            # producers got to while the link was down (not a replay; resynchronising would
            # withhold a few frames, in lock-step a few plant ticks of wall time). Stamps must
            # still follow the last accepted ones: an old frame replayed after a reconnect is refused.
            with self._lock:
                self.enc_window = CounterWindow(self.p["counter_window"])
                self.lc_window = CounterWindow(self.p["counter_window"])
                for track in (self.enc, self.lc):
                    track.last_counter, track.repeats, track.frozen = None, 0, False
                self.enc_lateness.reset()
            self.get_logger().info("CAN link up")

    def _now_ns(self) -> int:
        return self.get_clock().now().nanoseconds

    def _on_frames(self, frames: list[tuple[int, bytes, float]]) -> None:
        """A batch the bus had waiting: every frame checked, only the newest encoder sample
        published (the older ones are already superseded: a loop fed them would act on the
        past, and publishing each costs what made the reader fall behind)."""
        enc = self.wire.encoder_id
        newest = max((i for i, f in enumerate(frames) if f[0] == enc), default=-1)
        for i, (can_id, data, ts) in enumerate(frames):
            self._on_frame(can_id, data, ts, publish=i == newest or can_id != enc)

    def _on_frame(self, can_id: int, data: bytes, ts: float, publish: bool = True) -> None:
        now = self._now_ns()
        w = self.wire
        try:
            if can_id == w.encoder_id:
                s = decode_encoder(can_id, data, w)
                self._encoder(s, ts, now, publish)
            elif can_id == w.load_cell_id:
                s = decode_load_cell(can_id, data, w)
                self._load_cell(s, now, ts)
            elif can_id in (w.valve_id, w.torque_id):
                pass  # command traffic of the valve node on the same bus
            else:
                self.diag.count("foreign_frames")
        except WireFormatError as exc:
            self.diag.count("bad_frames")
            self.diag.values["last_bad_frame"] = str(exc)

    def _refuse(self, key: str, why: str, now: int) -> None:
        self.diag.count(key)
        # The level's message names the kind (no changing figures: no diagnostics storm);
        # the latest detail is a value.
        self.last_refusal_ns, self.last_refusal = now, key
        self.diag.values["last_refused_frame"] = why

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

    def _load_cell(self, s, now: int, ts: float = 0.0) -> None:
        fr = self.p["frozen_frames"]
        with self._lock:
            if not self._order_ok("lc", self.lc_window, s.counter, ts, now):
                return
            ok, lost = self.lc.counter(s.counter, fr)
            if lost:
                self.diag.count("load_cell_lost_frames", lost)
            if self.lc.frozen:
                self.diag.count("load_cell_frozen_frames")
                self.force = None
                return
            if not ok:
                return
            if not s.valid or s.saturated:
                self.diag.count("load_cell_invalid")
                self.force = None
                return
            if ts > 0:
                self.last_ts["lc"] = ts
            self.force = s.force
            self.lc.last_ok = now

    def _encoder(self, s, ts: float, now: int, publish: bool = True) -> None:
        fr = self.p["frozen_frames"]
        with self._lock:
            if not self._order_ok("enc", self.enc_window, s.counter, ts, now):
                return
            ok, lost = self.enc.counter(s.counter, fr)
            if lost:
                self.diag.count("encoder_lost_frames", lost)
            if self.enc.frozen:
                self.diag.count("encoder_frozen_frames")
                return
            if not ok:
                return
            if not s.valid or s.saturated or not (math.isfinite(s.theta) and math.isfinite(s.theta_dot)):
                self.diag.count("encoder_invalid")
                return
            # Continuity on the sensor's own time base (frame stamps; receive time without them).
            v = self.gate.check(ts if ts > 0 else now * 1e-9, s.theta, s.theta_dot)
            if not v.ok:
                self._refuse("encoder_implausible", f"encoder: {v.reason}", now)
                return
            if v.relocked:
                self.diag.count("encoder_relocks")
                self.diag.values["last_relock"] = v.reason
            if ts > 0:
                self.last_ts["enc"] = ts
            max_age = self.p["max_frame_age"]
            # Judged only when the stamps run on a clock near this node's (within a minute):
            # sim-time stamps read on a wall clock (lock-step) have no lateness to judge.
            judged = ts > 0 and abs(now * 1e-9 - ts) < SAME_CLOCK_S
            late = self.enc_lateness.update(ts, now * 1e-9) if judged else 0.0
            if max_age > 0 and late > max_age:
                # Read late (this reader fell behind: a backlog in the socket): the stream's
                # bookkeeping follows it, but a sample this old would only destabilise the
                # loop. Withheld frames leave the stream stale until fresh ones arrive again.
                age_ms = late * 1e3
                self.diag.count("late_frames")
                self.diag.values["last_late_frame_ms"] = round(age_ms, 1)
                self.last_late_ns = now
                if self._say("late"):
                    self.get_logger().warning(
                        f"encoder frames read {age_ms:.0f} ms late (> {max_age * 1e3:g} ms; "
                        "this reader fell behind): withheld"
                    )
                return
            self.enc.last_ok = now
            if not publish:
                self.diag.count("encoder_superseded")
                return
            lc_fresh = (
                self.force is not None
                and self.lc.last_ok is not None
                and now - self.lc.last_ok <= self.p["load_cell_stale_timeout"] * 1e9
            )
            force = self.force if lc_fresh else None
        msg = JointState()
        if self.p["stamp_source"] == "frame" and ts > 0:
            sec = int(ts)
            msg.header.stamp.sec = sec
            msg.header.stamp.nanosec = min(int(round((ts - sec) * 1e9)), 999_999_999)
        else:
            msg.header.stamp = Time(nanoseconds=now).to_msg()
        msg.name = [self.p["joint_name"]]
        msg.position = [s.theta]
        msg.velocity = [s.theta_dot]
        msg.effort = [float(moment_arm(s.theta, self.geometry)) * force] if force is not None else []
        if not self.active:
            return  # inactive (lifecycle): the stream is followed, nothing published
        safe_publish(self, self.pub, msg)
        self.diag.count("published")

    # --- check thread -------------------------------------------------------------------------
    def _check(self) -> None:
        now = self._now_ns()
        with self._lock:
            last = self.enc.last_ok
            frozen = self.enc.frozen
            lc_last, lc_frozen, force = self.lc.last_ok, self.lc.frozen, self.force
        stale = last is None or now - last > self.p["stale_timeout"] * 1e9
        malformed = can_io.MALFORMED_TOKENS[0]
        if malformed != self.diag.counters.get("malformed_tokens", 0):
            self.diag.counters["malformed_tokens"] = malformed
        # Refusals within the last second: the level says so, not only a counter.
        refusing = self.last_refusal_ns is not None and now - self.last_refusal_ns < 1e9
        why = f" ({self.last_refusal})" if refusing else ""
        lc_stale = lc_last is None or force is None or now - lc_last > self.p["load_cell_stale_timeout"] * 1e9
        if stale and not self.enc_stale:
            self.diag.count("encoder_stale_events")
        self.enc_stale = stale
        if self.link is None:
            self.diag.set("ERROR", "unconfigured (lifecycle): bus closed")
            return
        if not self.connected:
            return  # the link callback already said why
        if not self.active:
            self.diag.set("ERROR", "inactive (lifecycle): /joint_states withheld")
            return
        if frozen:
            self.diag.set("ERROR", "encoder frozen (rolling counter stuck): /joint_states withheld")
        elif stale:
            late = self.last_late_ns is not None and now - self.last_late_ns < 1e9
            why = " (frames read late)" if late and not why else why
            self.diag.set("ERROR", f"encoder stale: /joint_states withheld{why}")
        elif refusing:
            self.diag.set("WARN", f"implausible frames dropped{why}")
        elif lc_frozen:
            self.diag.set("WARN", "load cell frozen: effort withheld")
        elif lc_stale:
            self.diag.set("WARN", "load cell stale: effort withheld")
        else:
            self.diag.set("OK", "encoder and load cell live")


def main(args=None):
    return run_node(CanSensorsNode, args, executor=executor_from_param)


if __name__ == "__main__":
    raise SystemExit(main())
