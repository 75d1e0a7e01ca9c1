#!/usr/bin/env python3
"""Soak benchmark: the whole simulated graph under seeded random moves, for 30 minutes.

    .venv/bin/python benchmarks/bench_soak.py [--graph sim_full|sim_full_lockstep]
        [--duration 1800] [--seed 0] [--planner zvd|zv|cpt|sac] [--out benchmarks/results/soak.json]

Starts the graph (plant, can_sensors, tracker_bridge, valve_output, pde_controller,
planner, recorder) with the project's launcher (flexarm_bringup.launcher, in this
process, loopback DDS in a domain of its own, free CAN/tracker ports).  A driver node
here sends random targets in [0, 90] deg on /target_angle (seeded, at least
--min-step-deg from the previous one), each once the previous move settled
(|theta_T - theta| <= --settle-tol-deg for --settle-hold s) or timed out, and counts
the moves.  Over the window (after the planner is ready + --warmup) it measures:

* missed cycles: the plant's overruns / resyncs / lock-step timeouts and the
  controller's missed / late cycles and skipped samples (their /diagnostics counters,
  window deltas), with the controller's per-window period error and in-node latency;
* latency p50/p99/p99.9/max of sample -> /joint_states arrival (real time: arrival -
  header stamp, the plant's world time of the tick; lock-step: arrival - arrival of
  the /clock of that tick) and of /joint_states -> /torque_command (the first command
  after each sample, both arrivals in this process; the command's stamp is the
  controller's cycle time, not an arrival, so the arrivals are compared as before);
* message rates; VmRSS of every process every --sample-period s (start, end, max,
  slope in MB/h from a linear fit after --mem-warmup, and over the last half) and CPU;
* diagnostics: reports per level per node, entries into ERROR (safe states), messages;
* the bag: the recorder is stopped first (SIGINT, clean close), the bag opened with
  rosbags, messages per topic compared with what this process received over the same
  window (stamped topics by header stamp, the others by receive time), header stamps
  and receive times monotonic, no NaN, the recorder's own dropped / lost counters.

Progress every --progress-period s.  SIGINT ends early; the results are still
written, marked "complete": false.  The machine's load (shared 2-core box) is
recorded with the figures.
"""

from __future__ import annotations

import argparse
import collections
import json
import math
import os
import platform
import random
import re
import signal
import struct
import subprocess
import sys
import threading
import time
from array import array
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
from procstat import ProcSampler

from flexarm_bringup.ports import free_port

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results" / "soak.json"
GRAPHS = ("sim_full", "sim_full_lockstep")
STAMPED = ("/joint_states", "/tip_position", "/tip_deflection")  # compared by header stamp
BY_RECEIVE = (
    "/torque_command",
    "/valve_command",
    "/target_angle",
    "/desired_trajectory",
    "/e_stop",
    "/diagnostics",
)  # no per-sample stamp: compared by receive time
COUNT_TOLERANCE = 2  # messages, for the receive-time count comparison of header-less topics
# Integer diagnostics values that are not counters (no window delta).
GAUGES = {"missed_in_window", "bus_clients", "tracker_clients"}
LEVELS = {0: "OK", 1: "WARN", 2: "ERROR", 3: "STALE"}
CONTROLLER = "flexarm_control: pde_controller"
PLANT = "flexarm_sim: plant"
PLANNER = "sac_planner: planner"
RECORDER = "flexarm recorder"
# Per-window controller figures worth aggregating over the soak (keys of its /diagnostics).
CONTROLLER_WINDOW_KEYS = (
    "period_error_p99_ms",
    "period_error_max_ms",
    "latency_p50_ms",
    "latency_p99_ms",
    "compute_p99_ms",
    "cpu_percent",
)


# ----------------------------------------------------------------------------- helpers


def _stats_ms(x) -> dict:
    a = np.frombuffer(x, dtype=np.float64) if isinstance(x, array) else np.asarray(x, dtype=np.float64)
    if a.size == 0:
        return {"n": 0}
    a = a * 1e3
    p = np.percentile(a, [50, 99, 99.9])
    return {
        "n": int(a.size),
        "p50_ms": round(float(p[0]), 4),
        "p99_ms": round(float(p[1]), 4),
        "p99.9_ms": round(float(p[2]), 4),
        "max_ms": round(float(a.max()), 4),
        "mean_ms": round(float(a.mean()), 4),
    }


def _git(*args: str) -> str:
    try:
        return subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return ""


def _training_running() -> list[str]:
    try:
        out = subprocess.run(
            ["pgrep", "-af", "flexarm_planner.train|flexarm train"], capture_output=True, text=True, timeout=5
        ).stdout
    except (OSError, subprocess.SubprocessError):
        return []
    return [line for line in out.splitlines() if "bench_soak" not in line and "pgrep" not in line]


def _slope_mb_per_h(t: np.ndarray, y: np.ndarray) -> float | None:
    if t.size < 3 or t[-1] - t[0] < 30.0:
        return None
    return round(float(np.polyfit(t / 3600.0, y, 1)[0]), 3)


# ----------------------------------------------------------------------------- the ROS side


class SoakNode:
    """Subscribers that measure, the random-target driver, and the bookkeeping of both."""

    def __init__(self, domain: int, lockstep: bool, args):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PointStamped
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
        from rclpy.serialization import deserialize_message
        from rclpy.signals import SignalHandlerOptions
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Bool, Float64
        from trajectory_msgs.msg import JointTrajectory

        self.args = args
        self.lockstep = lockstep
        self._deserialize = deserialize_message
        self._JointState = JointState
        self._Float64 = Float64
        self.context = rclpy.Context()
        # Our own SIGINT handling (main): end the soak early but still write results.
        rclpy.init(context=self.context, domain_id=domain, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node("bench_soak", context=self.context)
        # The events executor costs a fraction of the default one per message (docs/control.md):
        # this process must not be what limits the figures.
        try:
            from rclpy.experimental import EventsExecutor

            self.executor = EventsExecutor(context=self.context)
        except ImportError:
            from rclpy.executors import SingleThreadedExecutor

            self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

        # Reliable like every publisher of the graph (and the recorder's auto choice);
        # deep history so a stall of this process does not lose samples.
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10000, reliability=ReliabilityPolicy.RELIABLE)
        self.window_on = False
        self.t_window = (None, None)  # wall (time.time) start, end
        self.sim_now_ns = 0  # lock-step: latest /clock [ns] (the recorder's clock there)
        self._clock_arrival: collections.OrderedDict[int, float] = collections.OrderedDict()
        self.counts_window = collections.Counter()
        self.counts_total = collections.Counter()
        self.stamps = {t: array("q") for t in STAMPED}  # header stamps [ns], whole run
        self.recv = {t: array("q") for t in BY_RECEIVE}  # receive times on the recorder's clock [ns]
        self.lat = {
            k: array("d")
            for k in (
                "sample_to_joint_states",
                "sample_to_tip_deflection",
                "joint_states_to_torque_command",
                "sample_to_torque_command",
            )
        }
        self._last_js: tuple[float, float | None] | None = None  # (arrival, sample time), until a command pairs it
        self.theta: float | None = None
        self.theta_d: float | None = None
        self.planner_ready = False
        self.diag_latest: dict[str, dict] = {}
        self.diag_levels: dict[str, collections.Counter] = collections.defaultdict(collections.Counter)
        self.diag_error_entries = collections.Counter()
        self.diag_messages: dict[str, collections.Counter] = collections.defaultdict(collections.Counter)
        self.diag_examples: dict[str, dict[str, str]] = collections.defaultdict(dict)  # first raw text per kind
        self.diag_received: dict[str, float] = {}  # monotonic arrival of each node's latest status
        self._diag_prev_level: dict[str, str] = {}
        self.ctrl_windows: dict[str, list[float]] = {k: [] for k in CONTROLLER_WINDOW_KEYS}
        self.pub_target = self.node.create_publisher(
            Float64,
            "/target_angle",
            QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST),
        )

        n = self.node
        n.create_subscription(JointState, "/joint_states", self._on_joint_states, qos, raw=True)
        n.create_subscription(JointState, "/tip_deflection", self._stamped_cb("/tip_deflection", True), qos, raw=True)
        n.create_subscription(PointStamped, "/tip_position", self._stamped_cb("/tip_position", False), qos, raw=True)
        n.create_subscription(JointState, "/torque_command", self._on_torque, qos, raw=True)
        for topic, cls in (("/valve_command", Float64), ("/target_angle", Float64), ("/e_stop", Bool)):
            n.create_subscription(cls, topic, self._receive_cb(topic), qos, raw=True)
        n.create_subscription(JointTrajectory, "/desired_trajectory", self._on_trajectory, qos)
        n.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, qos)
        if lockstep:
            n.create_subscription(Clock, "/clock", self._on_clock, qos, raw=True)

    # --- clocks -----------------------------------------------------------------------
    def recorder_clock_ns(self, wall: float) -> int:
        """Now on the recorder's clock: sim time (/clock) in lock-step, else wall time."""
        return self.sim_now_ns if self.lockstep else int(wall * 1e9)

    @staticmethod
    def _stamp_ns(data: bytes) -> int:
        # CDR: 4-byte encapsulation header (byte 1 odd = little endian), then the
        # header's builtin_interfaces/Time {int32 sec, uint32 nanosec}.
        sec, nsec = struct.unpack_from("<iI" if data[1] & 1 else ">iI", data, 4)
        return sec * 1_000_000_000 + nsec

    def _count(self, topic: str) -> None:
        self.counts_total[topic] += 1
        if self.window_on:
            self.counts_window[topic] += 1

    # --- callbacks ----------------------------------------------------------------------
    def _on_clock(self, data: bytes) -> None:
        now = time.time()
        st = self._stamp_ns(data)
        self.sim_now_ns = st
        self._clock_arrival[st] = now
        while len(self._clock_arrival) > 5000:  # ticks whose sample never came (dropouts)
            self._clock_arrival.popitem(last=False)

    def _sample_time(self, st: int, pop: bool) -> float | None:
        """Wall time the sample was taken: its stamp (real time) or its /clock's arrival (lock-step)."""
        if not self.lockstep:
            return st * 1e-9
        return self._clock_arrival.pop(st, None) if pop else self._clock_arrival.get(st)

    def _on_joint_states(self, data: bytes) -> None:
        now = time.time()
        st = self._stamp_ns(data)
        self.stamps["/joint_states"].append(st)
        self._count("/joint_states")
        # get, not pop: /tip_deflection of the same tick looks the same /clock up.
        t_sample = self._sample_time(st, pop=False)
        if self.window_on and t_sample is not None:
            self.lat["sample_to_joint_states"].append(now - t_sample)
        self._last_js = (now, t_sample)
        if self.counts_total["/joint_states"] % 20 == 1:  # theta at ~50 Hz is plenty for the move logic
            msg = self._deserialize(data, self._JointState)
            if "theta" in msg.name and len(msg.position) > msg.name.index("theta"):
                value = msg.position[msg.name.index("theta")]
                if math.isfinite(value):
                    self.theta = value

    def _stamped_cb(self, topic: str, latency: bool):
        def cb(data: bytes) -> None:
            now = time.time()
            st = self._stamp_ns(data)
            self.stamps[topic].append(st)
            self._count(topic)
            if latency and self.window_on:
                t_sample = self._sample_time(st, pop=False)
                if t_sample is not None:
                    self.lat["sample_to_tip_deflection"].append(now - t_sample)

        return cb

    def _receive_cb(self, topic: str):
        def cb(_data: bytes) -> None:
            self.recv[topic].append(self.recorder_clock_ns(time.time()))
            self._count(topic)

        return cb

    def _on_torque(self, data: bytes) -> None:
        now = time.time()
        self.recv["/torque_command"].append(self.recorder_clock_ns(now))
        self._count("/torque_command")
        js, self._last_js = self._last_js, None  # the first command after each sample
        if js is not None and self.window_on:
            self.lat["joint_states_to_torque_command"].append(now - js[0])
            if js[1] is not None:
                self.lat["sample_to_torque_command"].append(now - js[1])

    def _on_trajectory(self, msg) -> None:
        self.recv["/desired_trajectory"].append(self.recorder_clock_ns(time.time()))
        self._count("/desired_trajectory")
        # The planner publishes only once it has fresh inputs: its first message = ready.
        self.planner_ready = True
        if msg.points and msg.points[-1].positions and math.isfinite(msg.points[-1].positions[0]):
            self.theta_d = msg.points[-1].positions[0]

    def _on_diagnostics(self, msg) -> None:
        self.recv["/diagnostics"].append(self.recorder_clock_ns(time.time()))
        self._count("/diagnostics")
        for s in msg.status:
            level = LEVELS.get(s.level[0] if isinstance(s.level, (bytes, bytearray)) else int(s.level), "?")
            values = {kv.key: kv.value for kv in s.values}
            self.diag_latest[s.name] = {"level": level, "message": s.message, **values}
            self.diag_received[s.name] = time.monotonic()
            prev = self._diag_prev_level.get(s.name)
            self._diag_prev_level[s.name] = level
            if not self.window_on:
                continue
            self.diag_levels[s.name][level] += 1
            if level == "ERROR" and prev != "ERROR":
                self.diag_error_entries[s.name] += 1
            if level in ("WARN", "ERROR"):
                # Figures in parentheses vary per report; the kind of fault does not.
                kind = re.sub(r"\(.*?\)|[-+]?\d+(\.\d+)?", "#", s.message)[:120]
                self.diag_messages[s.name][kind] += 1
                self.diag_examples[s.name].setdefault(kind, s.message[:300])
            if s.name == CONTROLLER:
                for k in CONTROLLER_WINDOW_KEYS:
                    try:
                        v = float(values[k])
                    except (KeyError, ValueError):
                        continue
                    if math.isfinite(v):
                        self.ctrl_windows[k].append(v)

    # --- driving ----------------------------------------------------------------------
    def publish_target(self, theta_T: float) -> None:
        self.pub_target.publish(self._Float64(data=float(theta_T)))

    def spin_once(self, timeout: float = 0.01) -> None:
        self.executor.spin_once(timeout_sec=timeout)

    def close(self) -> None:
        try:
            self.executor.shutdown(timeout_sec=1.0)
        except Exception:  # noqa: BLE001 - shutting down anyway
            pass
        self.node.destroy_node()
        self.context.try_shutdown()


class Mover:
    """Seeded random targets in [0, 90] deg, the next once the previous settled or timed out."""

    def __init__(self, node: SoakNode, seed: int, args):
        self.node = node
        self.rng = random.Random(seed)
        self.args = args
        self.tol = math.radians(args.settle_tol_deg)
        self.moves: list[dict] = []
        self.current: dict | None = None
        self._prev_target_deg: float | None = None

    def _draw(self) -> float:
        while True:
            t = self.rng.uniform(0.0, 90.0)
            ref = (
                self._prev_target_deg
                if self._prev_target_deg is not None
                else (math.degrees(self.node.theta) if self.node.theta is not None else None)
            )
            if ref is None or abs(t - ref) >= self.args.min_step_deg:
                return t

    def _send(self, now: float) -> None:
        cur = self.current
        self.node.publish_target(math.radians(cur["target_deg"]))
        cur["sends"] += 1
        cur["t_last_send"] = now

    def tick(self, now: float) -> None:
        n = self.node
        if n.theta is None:
            return
        cur = self.current
        if cur is None:
            target = self._draw()
            self._prev_target_deg = target
            self.current = {
                "target_deg": round(target, 4),
                "start_deg": round(math.degrees(n.theta), 4),
                "t_sent": now,
                "sends": 0,
                "settled_since": None,
            }
            self._send(now)
            return
        target = math.radians(cur["target_deg"])
        err = abs(n.theta - target)
        if err <= self.tol:
            cur["settled_since"] = cur["settled_since"] or now
            if now - cur["settled_since"] >= self.args.settle_hold:
                self._finish("completed", now)
                return
        else:
            cur["settled_since"] = None
        if now - cur["t_sent"] > self.args.move_timeout:
            self._finish("timed_out", now)
            return
        # Send again only if the planner, in a status newer than our last send, still
        # reports another target (refused or lost): it restarts its move on every new one.
        pl = n.diag_latest.get(PLANNER, {})
        try:
            planner_target = float(pl.get("theta_T_deg", "nan"))
        except ValueError:
            planner_target = math.nan
        fresh = n.diag_received.get(PLANNER, -math.inf) > cur["t_last_send"] + 0.5
        if (
            fresh
            and not abs(planner_target - cur["target_deg"]) < 0.01
            and now - cur["t_last_send"] > 5.0
            and cur["sends"] < 3
        ):
            self._send(now)

    def _finish(self, outcome: str, now: float) -> None:
        cur = self.current
        self.moves.append(
            {
                "target_deg": cur["target_deg"],
                "start_deg": cur["start_deg"],
                "outcome": outcome,
                "duration_s": round(now - cur["t_sent"], 3),
                "sends": cur["sends"],
                "end_deg": round(math.degrees(self.node.theta), 4),
            }
        )
        self.current = None

    def summary(self) -> dict:
        done = [m for m in self.moves if m["outcome"] == "completed"]
        dur = np.asarray([m["duration_s"] for m in done])
        return {
            "sent": len(self.moves) + (self.current is not None),
            "completed": len(done),
            "timed_out": sum(m["outcome"] == "timed_out" for m in self.moves),
            "unfinished_at_end": int(self.current is not None),
            "resends": sum(max(m["sends"] - 1, 0) for m in self.moves),
            "completed_duration_s": (
                {"p50": round(float(np.median(dur)), 2), "max": round(float(dur.max()), 2)} if dur.size else None
            ),
            "mean_step_deg": round(float(np.mean([abs(m["target_deg"] - m["start_deg"]) for m in self.moves])), 2)
            if self.moves
            else None,
        }


# ----------------------------------------------------------------------------- the bag


class _Cdr:
    """Minimal CDR reader for the 1 kHz types (rosbags' generic deserializer costs ~36 us a
    message here: minutes for a 30-minute bag). Cross-checked against rosbags on a sample."""

    __slots__ = ("b", "o", "e")

    def __init__(self, raw: bytes):
        self.b, self.o, self.e = raw, 4, "<" if raw[1] & 1 else ">"

    def _align(self, n: int) -> None:
        r = (self.o - 4) % n  # alignment is relative to the payload, after the 4-byte header
        if r:
            self.o += n - r

    def u32(self) -> int:
        self._align(4)
        (v,) = struct.unpack_from(self.e + "I", self.b, self.o)
        self.o += 4
        return v

    def stamp_ns(self) -> int:
        sec, nsec = struct.unpack_from(self.e + "iI", self.b, self.o)
        self.o += 8
        return sec * 1_000_000_000 + nsec

    def string(self) -> None:
        n = self.u32()  # not `self.o += self.u32()`: that adds to the offset read before the call
        self.o += n

    def doubles(self, n: int | None = None) -> tuple:
        n = self.u32() if n is None else n
        if n:
            self._align(8)
        v = struct.unpack_from(f"{self.e}{n}d", self.b, self.o)
        self.o += 8 * n
        return v


def _parse_joint_state(raw: bytes) -> tuple[int, tuple]:
    """(header stamp ns, position + velocity + effort) of a sensor_msgs/JointState CDR."""
    c = _Cdr(raw)
    st = c.stamp_ns()
    c.string()  # frame_id
    for _ in range(c.u32()):  # name[]
        c.string()
    return st, c.doubles() + c.doubles() + c.doubles()


def _parse_point_stamped(raw: bytes) -> tuple[int, tuple]:
    c = _Cdr(raw)
    st = c.stamp_ns()
    c.string()
    return st, c.doubles(3)


def _nan_in(obj) -> bool:
    for v in obj:
        if isinstance(v, np.ndarray):
            if v.size and not np.all(np.isfinite(v)):
                return True
        elif isinstance(v, float) and not math.isfinite(v):
            return True
    return False


def check_bag(bag: Path, node: SoakNode, margin_ns: int) -> dict:
    """Open the bag with rosbags; counts vs this process, monotonic stamps, NaN."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    out: dict = {"path": str(bag)}
    try:
        size = sum(f.stat().st_size for f in bag.iterdir() if f.is_file())
        out["size_mb"] = round(size / 2**20, 1)
        reader = Reader(bag)
        reader.open()
    except Exception as exc:  # noqa: BLE001 - an unreadable bag is a result, not a crash
        out["open_error"] = repr(exc)
        return out
    t0 = time.monotonic()
    topics: dict[str, dict] = {}
    try:
        meta = collections.Counter()
        for c in reader.connections:
            meta[c.topic] += c.msgcount
        per = {}
        for c in reader.connections:
            per.setdefault(
                c.topic,
                {"msgtype": c.msgtype, "n": 0, "log": array("q"), "stamp": array("q"), "nan": 0, "decode_errors": 0},
            )
        fast = {
            "sensor_msgs/msg/JointState": _parse_joint_state,
            "geometry_msgs/msg/PointStamped": _parse_point_stamped,
        }
        checked = mismatched = 0
        for conn, log_ns, raw in reader.messages():
            p = per[conn.topic]
            p["n"] += 1
            p["log"].append(log_ns)
            try:
                if conn.msgtype == "std_msgs/msg/Float64":
                    (v,) = struct.unpack_from("<d" if raw[1] & 1 else ">d", raw, 4)
                    bad = not math.isfinite(v)
                elif conn.msgtype in fast:
                    st, values = fast[conn.msgtype](raw)
                    bad = not all(map(math.isfinite, values))
                    if conn.topic in STAMPED:
                        p["stamp"].append(st)
                    if p["n"] % 997 == 1:  # the fast parser against rosbags' own, on a sample
                        checked += 1
                        msg = ts.deserialize_cdr(raw, conn.msgtype)
                        ref = (
                            [*msg.position, *msg.velocity, *msg.effort]
                            if conn.msgtype.endswith("JointState")
                            else [msg.point.x, msg.point.y, msg.point.z]
                        )
                        ref_st = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
                        if ref_st != st or not np.array_equal(np.asarray(ref), np.asarray(values), equal_nan=True):
                            mismatched += 1
                else:
                    msg = ts.deserialize_cdr(raw, conn.msgtype)
                    bad = False
                    if conn.msgtype == "sensor_msgs/msg/JointState":
                        bad = _nan_in((msg.position, msg.velocity, msg.effort))
                    elif conn.msgtype == "geometry_msgs/msg/PointStamped":
                        bad = _nan_in((msg.point.x, msg.point.y, msg.point.z))
                    elif conn.msgtype == "trajectory_msgs/msg/JointTrajectory":
                        bad = any(_nan_in((pt.positions, pt.velocities, pt.accelerations)) for pt in msg.points)
                    if conn.topic in STAMPED:
                        p["stamp"].append(msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)
            except Exception:  # noqa: BLE001 - counted: a message that does not decode
                p["decode_errors"] += 1
                continue
            p["nan"] += bad
    finally:
        reader.close()
    out["read_s"] = round(time.monotonic() - t0, 1)
    out["fast_parser_check"] = {"checked_against_rosbags": checked, "mismatched": mismatched}

    for topic, p in sorted(per.items()):
        log = np.frombuffer(p["log"], dtype=np.int64)
        r = {
            "msgtype": p["msgtype"],
            "bag": p["n"],
            "metadata": int(meta[topic]),
            "receive_time_decreases": int(np.sum(np.diff(log) < 0)) if log.size > 1 else 0,
            "nan_messages": p["nan"],
            "decode_errors": p["decode_errors"],
        }
        if topic in STAMPED:
            bag_st = np.frombuffer(p["stamp"], dtype=np.int64)
            ours = np.frombuffer(node.stamps[topic], dtype=np.int64)
            r["stamp_not_increasing"] = int(np.sum(np.diff(bag_st) <= 0)) if bag_st.size > 1 else 0
            r["compared_by"] = "header stamp"
            if bag_st.size and ours.size:
                lo = max(bag_st.min(), ours.min()) + margin_ns
                hi = min(bag_st.max(), ours.max()) - margin_ns
                b = np.unique(bag_st[(bag_st >= lo) & (bag_st <= hi)])
                o = np.unique(ours[(ours >= lo) & (ours <= hi)])
                r.update(
                    window_s=round((hi - lo) * 1e-9, 1),
                    bag_in_window=int(b.size),
                    bench_in_window=int(o.size),
                    missing_in_bag=int(np.setdiff1d(o, b, assume_unique=True).size),
                    missing_in_bench=int(np.setdiff1d(b, o, assume_unique=True).size),
                )
        elif topic in node.recv:
            ours = np.frombuffer(node.recv[topic], dtype=np.int64)
            r["compared_by"] = "receive time (count)"
            if log.size and ours.size:
                lo = max(log.min(), ours.min()) + margin_ns
                hi = min(log.max(), ours.max()) - margin_ns
                nb = int(np.sum((log >= lo) & (log <= hi)))
                no = int(np.sum((ours >= lo) & (ours <= hi)))
                r.update(
                    window_s=round((hi - lo) * 1e-9, 1), bag_in_window=nb, bench_in_window=no, count_difference=nb - no
                )
        topics[topic] = r
    out["topics"] = topics
    return out


def _recorder_exit_line(log: Path) -> dict:
    """The recorder's own final counts: 'recorder: closed <bag>: N written, D dropped, L lost (B ...)'."""
    try:
        text = log.read_text(errors="replace")
    except OSError:
        return {}
    m = None
    for m in re.finditer(  # noqa: B007 - the last match is read after the loop
        r"recorder: closed .*?: (\d+) written, (\d+) dropped, (\d+) lost \((\d+) published", text
    ):
        pass
    if m is None:
        return {}
    return {"written": int(m[1]), "dropped": int(m[2]), "lost": int(m[3]), "published_before_subscription": int(m[4])}


# ----------------------------------------------------------------------------- main


def _int(v) -> int | None:
    try:
        return int(v)
    except (TypeError, ValueError):
        return None


def _counter_deltas(start: dict, end: dict) -> dict:
    """Window delta of every integer-valued diagnostics key present at both ends."""
    out = {}
    for k, v in end.items():
        if k in GAUGES:
            continue
        # A counter that first appeared during the window (diag.count keys) started at 0.
        a, b = _int(start.get(k, 0 if start else None)), _int(v)
        if a is not None and b is not None:
            out[k] = b - a
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--graph",
        choices=GRAPHS,
        default="sim_full",
        help="sim_full: plant in real time at 1 kHz (default); sim_full_lockstep: lock-step on /clock",
    )
    ap.add_argument("--duration", type=float, default=1800.0, help="measurement window [s] (default 1800)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the targets and of the plant's noise")
    ap.add_argument(
        "--planner",
        choices=("zvd", "zv", "cpt", "sac"),
        default="zvd",
        help="planner of the graph (default zvd, the best in docs/results/evaluation.md)",
    )
    ap.add_argument("--out", type=Path, default=RESULTS)
    ap.add_argument("--run-dir", type=Path, default=None, help="bag and logs (default runs/soak-<UTC time>)")
    ap.add_argument("--warmup", type=float, default=10.0, help="after the planner is ready, before the window [s]")
    ap.add_argument(
        "--move-timeout",
        type=float,
        default=None,
        help="wall seconds per move (default 60; 240 in lock-step, slower than real time)",
    )
    ap.add_argument("--settle-tol-deg", type=float, default=0.5, help="|theta_T - theta| of a settled move [deg]")
    ap.add_argument("--settle-hold", type=float, default=2.0, help="seconds within tolerance to call it settled")
    ap.add_argument("--min-step-deg", type=float, default=5.0, help="smallest |target - previous target| [deg]")
    ap.add_argument("--sample-period", type=float, default=10.0, help="VmRSS / CPU sampling period [s]")
    ap.add_argument(
        "--mem-warmup",
        type=float,
        default=None,
        help="samples before this (s into the window) are left out of the RSS slope (default min(300, window/4))",
    )
    ap.add_argument("--progress-period", type=float, default=30.0)
    ap.add_argument("--start-timeout", type=float, default=120.0, help="wall s for data + planner to come up")
    args = ap.parse_args()
    if not args.duration > 0:
        ap.error("--duration must be > 0")
    if not (0 < args.settle_tol_deg < 10 and args.settle_hold >= 0 and 0 <= args.min_step_deg < 45):
        ap.error("--settle-tol-deg in (0, 10), --settle-hold >= 0, --min-step-deg in [0, 45)")
    if args.sample_period < 1 or args.progress_period < 1:
        ap.error("--sample-period and --progress-period must be >= 1 s")
    lockstep = args.graph == "sim_full_lockstep"
    if args.move_timeout is None:
        args.move_timeout = 240.0 if lockstep else 60.0
    if args.mem_warmup is None:
        args.mem_warmup = min(300.0, args.duration / 4)

    from flexarm_bringup import graph as g
    from flexarm_bringup.launcher import GraphLauncher, graph_environment, pick_domain_id

    stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    run_dir = args.run_dir or ROOT / "runs" / f"soak-{stamp}"
    run_dir.mkdir(parents=True, exist_ok=True)
    bag = run_dir / "bag"
    domain = pick_domain_id(None, {})  # random: never the caller's domain
    env = graph_environment(domain)  # the launcher's loopback-only ROS environment
    os.environ.update(
        {
            k: env[k]
            for k in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "FASTRTPS_DEFAULT_PROFILES_FILE", "ROS_DOMAIN_ID")
            if k in env
        }
    )
    can_port, trk_port = free_port(), free_port()
    sets = {
        "plant": {"can.port": can_port, "tracker.port": trk_port, "seed": args.seed},
        "can_sensors": {"can.port": can_port},
        "valve_output": {"can.port": can_port},
        "tracker_bridge": {"tcp.port": trk_port},
        "sac_planner": {"planner": args.planner},
        "recorder": {"output": str(bag)},
    }
    try:
        graph = g.load_graph(args.graph)
        commands = g.resolve_graph(graph, env, sets)
    except (g.GraphError, ValueError) as exc:
        print(f"bench_soak: {exc}", file=sys.stderr)
        return 2

    machine = {
        "cpu_count": os.cpu_count(),
        "python": platform.python_version(),
        "host": platform.node(),
        "loadavg_before_1_5_15": [round(x, 2) for x in os.getloadavg()],
        "training_running_at_start": _training_running(),
        "git_commit": _git("rev-parse", "HEAD"),
        "git_dirty_files": len(_git("status", "--porcelain").splitlines()),
    }
    result: dict = {
        "benchmark": "soak",
        "complete": False,
        "graph": args.graph,
        "planner": args.planner,
        "seed": args.seed,
        "duration_requested_s": args.duration,
        "ros_domain_id": domain,
        "run_dir": str(run_dir),
        "started_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "settings": {
            k: getattr(args, k)
            for k in (
                "warmup",
                "move_timeout",
                "settle_tol_deg",
                "settle_hold",
                "min_step_deg",
                "sample_period",
                "mem_warmup",
            )
        },
    }
    print(
        f"soak: graph {args.graph}, planner {args.planner}, seed {args.seed}, {args.duration:g} s, "
        f"domain {domain}, load {machine['loadavg_before_1_5_15']}, run dir {run_dir}",
        flush=True,
    )

    stop = threading.Event()
    why = {"reason": ""}

    def on_signal(signum, _frame):
        if not stop.is_set():
            why["reason"] = f"{signal.Signals(signum).name} received"
            print(f"\nsoak: {why['reason']}: ending early, results will be marked incomplete", flush=True)
        stop.set()

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, on_signal)

    # Subscribed before the graph starts, so this process sees the same stream as the recorder.
    node = SoakNode(domain, lockstep, args)
    launch_log = open(run_dir / "launch.log", "w", encoding="utf-8")
    launcher = GraphLauncher(graph, commands, env, out=launch_log, log_dir=run_dir / "logs")
    launch_rc: dict = {}
    # PR_SET_PDEATHSIG follows the thread that forked: this thread lives until the graph is down.
    th = threading.Thread(
        target=lambda: launch_rc.__setitem__("rc", launcher.run(duration=None)), name="launcher", daemon=True
    )
    th.start()
    sampler = ProcSampler()
    series_t: list[float] = []
    series: dict[str, list[tuple[float, float]]] = collections.defaultdict(list)  # name -> [(rss MB, cpu s)]
    mover = Mover(node, args.seed, args)
    diag_start: dict = {}
    complete = False

    def stop_recorder() -> None:
        """The recorder first, alone (SIGINT: clean close), while everything else still runs."""
        rec = next((r for r in launcher.running if r.command.spec.name == "recorder"), None)
        rec_rc = None
        if rec is not None and rec.popen is not None:
            if rec.popen.poll() is None:
                os.killpg(rec.popen.pid, signal.SIGINT)
                t_stop = time.monotonic()
                while rec.popen.poll() is None and time.monotonic() - t_stop < 60.0:
                    node.spin_once(0.05)
            rec_rc = rec.popen.poll()
        # Exit 0: closed, nothing lost; 3: closed, but it counted dropped/lost messages.
        result["recorder_stop"] = {
            "exit_code": rec_rc,
            "closed_cleanly": rec_rc in (0, 3) and (bag / "metadata.yaml").is_file(),
        }

    try:
        # --- up: data flowing and the planner ready ---------------------------------------------
        t_up = time.monotonic()
        while not stop.is_set() and time.monotonic() - t_up < args.start_timeout:
            node.spin_once(0.02)
            if launcher.stop_event.is_set():
                break
            if (
                node.planner_ready
                and node.theta is not None
                and node.counts_total["/torque_command"] > 100
                and node.pub_target.get_subscription_count() > 0
                and node.diag_latest.get(CONTROLLER, {}).get("level") in ("OK", "WARN")
            ):
                break
        if not node.planner_ready or node.theta is None:
            why["reason"] = why["reason"] or (
                launcher.stop_reason or f"graph not up within {args.start_timeout:g} s (logs in {run_dir})"
            )
            raise RuntimeError(why["reason"])
        print(f"soak: graph up after {time.monotonic() - t_up:.1f} s; warm-up {args.warmup:g} s", flush=True)
        t_end = time.monotonic() + args.warmup
        while time.monotonic() < t_end and not stop.is_set():
            node.spin_once(0.02)
        # A transient safe state (the loop's timing on a loaded machine) may clear: wait for the
        # controller to be armed, up to --start-timeout; a latched one will not clear.
        t_arm = time.monotonic()
        while not stop.is_set() and time.monotonic() - t_arm < args.start_timeout:
            ctrl = node.diag_latest.get(CONTROLLER, {})
            if ctrl.get("level") in ("OK", "WARN") or "latched" in str(ctrl.get("message")):
                break
            node.spin_once(0.02)
        ctrl = node.diag_latest.get(CONTROLLER, {})
        result["controller_at_window_start"] = {"level": ctrl.get("level"), "message": ctrl.get("message")}
        if ctrl.get("level") not in ("OK", "WARN"):
            # A soak of an arm lying in the safe state measures nothing: say so at once.
            why["reason"] = f"controller not armed before the window: {ctrl.get('message')}"
            raise RuntimeError(why["reason"])

        # --- the window -----------------------------------------------------------------------
        groups = {r.command.spec.name: r.popen.pid for r in launcher.running if r.popen is not None}
        if len(groups) != len(commands):
            raise RuntimeError(f"only {sorted(groups)} of {len(commands)} nodes started")
        load_series = []
        diag_start = {k: dict(v) for k, v in node.diag_latest.items()}
        w0_wall, w0 = time.time(), time.monotonic()
        node.window_on = True
        next_sample = next_move = w0
        next_progress = w0 + args.progress_period
        last_prog = (w0, collections.Counter())
        while not stop.is_set():
            node.spin_once(0.01)
            now = time.monotonic()
            if launcher.stop_event.is_set():
                why["reason"] = why["reason"] or f"graph stopped: {launcher.stop_reason}"
                break
            if now >= next_move:
                mover.tick(now)
                next_move = now + 0.1
            if now >= next_sample:
                s = sampler.sample(groups, {"bench_soak (this process)": os.getpid()})
                series_t.append(round(now - w0, 2))
                for name in list(groups) + ["bench_soak (this process)"]:
                    series[name].append(s.get(name, (math.nan, math.nan, 0))[:2])
                load_series.append(round(os.getloadavg()[0], 2))
                next_sample += args.sample_period
            if now >= next_progress and now > w0:
                dt = now - last_prog[0]
                rate = lambda t: (node.counts_window[t] - last_prog[1][t]) / dt if dt > 0 else 0.0  # noqa: E731
                pl, ct = node.diag_latest.get(PLANT, {}), node.diag_latest.get(CONTROLLER, {})
                ms = mover.summary()
                rss = sum(
                    v[-1][0] for k, v in series.items() if v and not k.startswith("bench") and math.isfinite(v[-1][0])
                )
                print(
                    f"soak: {now - w0:7.0f}/{args.duration:g} s  moves {ms['completed']} done, "
                    f"{ms['timed_out']} timed out  /joint_states {rate('/joint_states'):6.0f} Hz  "
                    f"/torque_command {rate('/torque_command'):6.0f} Hz  plant overruns {pl.get('overruns', '?')} "
                    f"resyncs {pl.get('resyncs', 0)}  controller missed {ct.get('missed_cycles', '?')} "
                    f"({ct.get('message', '?')[:24]})  RSS {rss:.0f} MB  load {os.getloadavg()[0]:.2f}",
                    flush=True,
                )
                last_prog = (now, collections.Counter(node.counts_window))
                next_progress = now + args.progress_period
            if now - w0 >= args.duration:
                complete = True
                break
        node.window_on = False
        w1_wall, w1 = time.time(), time.monotonic()
        window_s = w1 - w0
        diag_end = {k: dict(v) for k, v in node.diag_latest.items()}
        s = sampler.sample(groups, {"bench_soak (this process)": os.getpid()})
        series_t.append(round(w1 - w0, 2))
        for name in list(groups) + ["bench_soak (this process)"]:
            series[name].append(s.get(name, (math.nan, math.nan, 0))[:2])
        machine["loadavg_after_1_5_15"] = [round(x, 2) for x in os.getloadavg()]
        machine["loadavg_1min_series_per_sample"] = load_series
        machine["training_running_at_end"] = _training_running()

        stop_recorder()
    except RuntimeError as exc:
        print(f"soak: {exc}", file=sys.stderr, flush=True)
        result["error"] = str(exc)
        window_s = 0.0
        diag_end = {k: dict(v) for k, v in node.diag_latest.items()}  # the state it ended in
        w0_wall = w1_wall = time.time()
        if "loadavg_after_1_5_15" not in machine:
            machine["loadavg_after_1_5_15"] = [round(x, 2) for x in os.getloadavg()]
        stop_recorder()
    finally:
        launcher.request_stop("soak finished" if complete else (why["reason"] or "soak ended"))
        th.join(timeout=120.0)
        node.close()
        launch_log.close()
    node.window_on = False
    exits = {r.command.spec.name: r.exit_code for r in launcher.running}

    # ------------------------------------------------------------------------- results
    result["complete"] = bool(complete and not stop.is_set())
    result["stop_reason"] = "duration elapsed" if result["complete"] else (why["reason"] or "ended early")
    result["window_s"] = round(window_s, 2)
    result["window_utc"] = [
        datetime.fromtimestamp(w0_wall, timezone.utc).isoformat(timespec="seconds"),
        datetime.fromtimestamp(w1_wall, timezone.utc).isoformat(timespec="seconds"),
    ]
    result["machine"] = machine
    result["moves"] = mover.summary()
    result["moves"]["list"] = mover.moves
    result["rates_hz"] = {
        t: round(node.counts_window[t] / window_s, 2) if window_s > 0 else None for t in STAMPED + BY_RECEIVE
    }
    result["latency"] = {k: _stats_ms(v) for k, v in node.lat.items()}
    result["latency"]["definition"] = (
        "sample_to_*: arrival here - the sample's time (real time: its header stamp, the plant's world time of the "
        "tick; lock-step: the arrival here of that tick's /clock); joint_states_to_torque_command: arrival of the "
        "first /torque_command after each /joint_states - that sample's arrival (both arrivals here)"
    )
    pl0, pl1 = diag_start.get(PLANT, {}), diag_end.get(PLANT, {})
    plant_d = _counter_deltas(pl0, pl1)
    result["plant"] = {
        "ticks": plant_d.get("ticks"),
        "tick_rate_hz": (
            round(plant_d["ticks"] / window_s, 1) if plant_d.get("ticks") is not None and window_s else None
        ),
        # Simulated seconds per wall second (1 kHz ticks): < 1 = the plant fell behind / lock-step pacing.
        "real_time_factor": (
            round(plant_d["ticks"] / 1000.0 / window_s, 3) if plant_d.get("ticks") and window_s else None
        ),
        "overruns (tick > 1 ms late)": plant_d.get("overruns"),
        "resyncs (> 100 ms behind, world paused)": plant_d.get("resyncs", 0 if pl1 else None),
        "lockstep_timeouts": plant_d.get("lockstep_timeouts"),
        "device_timeouts": plant_d.get("device_timeouts"),
        "max_lag_ms (whole run)": pl1.get("max_lag_ms"),
        "counters_delta": plant_d,
    }
    c0, c1 = diag_start.get(CONTROLLER, {}), diag_end.get(CONTROLLER, {})
    ctrl_d = _counter_deltas(c0, c1)
    result["controller"] = {
        "cycles": ctrl_d.get("cycles"),
        "cycle_rate_hz": (
            round(ctrl_d["cycles"] / window_s, 1) if ctrl_d.get("cycles") is not None and window_s else None
        ),
        "missed_cycles": ctrl_d.get("missed_cycles"),
        "late_cycles (> 0.5 ms late)": ctrl_d.get("late_cycles"),
        "samples_skipped": ctrl_d.get("samples_skipped"),
        "watchdog_cycles": ctrl_d.get("watchdog_cycles", 0 if c1 else None),
        "per_window (1 s /diagnostics windows): median / max": {
            k: [round(float(np.median(v)), 3), round(float(np.max(v)), 3)] if v else None
            for k, v in node.ctrl_windows.items()
        },
        "counters_delta": ctrl_d,
    }
    result["diagnostics"] = {
        name: {
            "reports": dict(node.diag_levels[name]),
            "error_entries": node.diag_error_entries[name],
            "warn_error_messages": {node.diag_examples[name][k]: c for k, c in node.diag_messages[name].most_common(6)},
            "counters_delta": _counter_deltas(diag_start.get(name, {}), diag_end.get(name, {})),
        }
        for name in sorted(set(node.diag_levels) | set(diag_end))
    }
    valve = next((v for k, v in result["diagnostics"].items() if "valve_output" in k), {})
    result["safe_state"] = {
        "controller_entries_into_safe_state": node.diag_error_entries[CONTROLLER],
        "valve_output_trips": valve.get("counters_delta", {}).get("trips"),
        "error_entries_all_nodes": sum(node.diag_error_entries.values()),
    }

    # Memory and CPU of every process.
    t = np.asarray(series_t)
    procs = {}
    groups_pids = {r.command.spec.name: (r.popen.pid if r.popen else None) for r in launcher.running}
    for name, vals in series.items():
        a = np.asarray(vals, dtype=float)
        if a.size == 0:
            continue
        rss, cpu = a[:, 0], a[:, 1]
        ok = np.isfinite(rss)
        warm = ok & (t >= args.mem_warmup)
        late = ok & (t >= t[-1] / 2)
        procs[name] = {
            "pid": groups_pids.get(name, os.getpid()),
            "rss_mb": {
                "start": round(float(rss[ok][0]), 1) if ok.any() else None,
                "end": round(float(rss[ok][-1]), 1) if ok.any() else None,
                "max": round(float(rss[ok].max()), 1) if ok.any() else None,
            },
            "rss_slope_mb_per_h_after_warmup": _slope_mb_per_h(t[warm], rss[warm]),
            "rss_slope_mb_per_h_last_half": _slope_mb_per_h(t[late], rss[late]),
            "cpu_percent_of_one_core": (
                round(float(100 * (cpu[ok][-1] - cpu[ok][0]) / (t[ok][-1] - t[ok][0])), 1)
                if ok.sum() > 1 and t[ok][-1] > t[ok][0]
                else None
            ),
            "exit_code": exits.get(name),
        }
    result["processes"] = procs
    result["memory_series"] = {
        "t_s": series_t,
        "rss_mb": {k: [round(v[0], 1) for v in vals] for k, vals in series.items()},
    }

    # The bag.
    if bag.exists():
        print(f"soak: checking the bag {bag} ...", flush=True)
        result["bag"] = check_bag(bag, node, margin_ns=2_000_000_000)
    else:
        result["bag"] = {"path": str(bag), "open_error": "no bag written"}
    result["bag"]["recorder_exit"] = _recorder_exit_line(run_dir / "logs" / "recorder.log")
    rdiag = diag_end.get(RECORDER, {})
    result["bag"]["recorder_diagnostics_at_window_end"] = {k: rdiag.get(k) for k in ("written", "dropped", "lost")}
    topics = result["bag"].get("topics", {})
    # Two verdicts: a sound bag (closed, readable, consistent, in order, finite) and a
    # complete one (nothing the recorder counted as lost, nothing we got that it lacks).
    result["bag"]["integrity_ok"] = bool(
        topics
        and result.get("recorder_stop", {}).get("closed_cleanly")
        and all(
            r["bag"] == r["metadata"]
            and not r["nan_messages"]
            and not r["decode_errors"]
            and not r["receive_time_decreases"]
            and not r.get("stamp_not_increasing")
            for r in topics.values()
        )
        and not result["bag"].get("fast_parser_check", {}).get("mismatched")
    )
    rx = result["bag"]["recorder_exit"]
    result["bag"]["no_loss"] = bool(
        topics
        and rx
        and not rx.get("dropped")
        and not rx.get("lost")
        # Counts by receive time: two clocks' views of the window edges may differ by a message or two.
        and all(
            not r.get("missing_in_bag") and r.get("count_difference", 0) >= -COUNT_TOLERANCE for r in topics.values()
        )
    )
    result["bag"]["count_tolerance"] = COUNT_TOLERANCE
    result["launcher_exit"] = launch_rc.get("rc")
    result["ended_utc"] = datetime.now(timezone.utc).isoformat(timespec="seconds")

    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    _print_summary(result)
    print(f"wrote {args.out}" + ("" if result["complete"] else "  (complete: false)"))
    return 0 if result["complete"] else 1


def _print_summary(r: dict) -> None:
    m = r["machine"]
    print(
        f"\n== soak {r['graph']} / {r['planner']}, window {r['window_s']:.0f} s, complete {r['complete']} "
        f"({r['stop_reason']}); {m['cpu_count']} cores, load {m.get('loadavg_before_1_5_15')} -> "
        f"{m.get('loadavg_after_1_5_15')}, commit {m['git_commit'][:10]}"
    )
    mv = r["moves"]
    print(
        f"moves: {mv['sent']} sent, {mv['completed']} completed, {mv['timed_out']} timed out, "
        f"{mv['unfinished_at_end']} unfinished at the end; completed in {mv['completed_duration_s']} s"
    )
    print("| figure | value |\n|---|---|")
    pl, ct = r["plant"], r["controller"]
    rows = [
        (
            "plant ticks / rate / real-time factor",
            f"{pl['ticks']} / {pl['tick_rate_hz']} Hz / {pl['real_time_factor']}",
        ),
        (
            "plant overruns / resyncs / lock-step timeouts",
            f"{pl['overruns (tick > 1 ms late)']} / {pl['resyncs (> 100 ms behind, world paused)']} / "
            f"{pl['lockstep_timeouts']}",
        ),
        ("controller cycles / rate", f"{ct['cycles']} / {ct['cycle_rate_hz']} Hz"),
        (
            "controller missed / late / samples skipped",
            f"{ct['missed_cycles']} / {ct['late_cycles (> 0.5 ms late)']} / {ct['samples_skipped']}",
        ),
        (
            "safe-state entries (controller) / valve trips / ERROR entries (all)",
            f"{r['safe_state']['controller_entries_into_safe_state']} / {r['safe_state']['valve_output_trips']} / "
            f"{r['safe_state']['error_entries_all_nodes']}",
        ),
    ]
    for k, v in r["latency"].items():
        if isinstance(v, dict) and v.get("n"):
            rows.append(
                (
                    f"latency {k} p50 / p99 / p99.9 / max [ms]",
                    f"{v['p50_ms']:.2f} / {v['p99_ms']:.2f} / {v['p99.9_ms']:.2f} / {v['max_ms']:.1f}",
                )
            )
    rows.append(("rates [Hz]", ", ".join(f"{k} {v}" for k, v in r["rates_hz"].items() if v)))
    for k, v in rows:
        print(f"| {k} | {v} |")
    print("\n| process | RSS start / end / max [MB] | slope after warm-up / last half [MB/h] | CPU [% core] | exit |")
    print("|---|---|---|---|---|")
    for name, p in r["processes"].items():
        rs = p["rss_mb"]
        print(
            f"| {name} | {rs['start']} / {rs['end']} / {rs['max']} | {p['rss_slope_mb_per_h_after_warmup']} / "
            f"{p['rss_slope_mb_per_h_last_half']} | {p['cpu_percent_of_one_core']} | {p['exit_code']} |"
        )
    b = r["bag"]
    print(
        f"\nbag {b.get('path')}: {b.get('size_mb')} MB, integrity_ok {b.get('integrity_ok')}, "
        f"no_loss {b.get('no_loss')}, recorder exit "
        f"{r.get('recorder_stop', {}).get('exit_code')} {b.get('recorder_exit')}"
        + (f", open error {b['open_error']}" if "open_error" in b else "")
    )
    if b.get("topics"):
        print(
            "| topic | bag | metadata | bag / here in window | missing in bag (stamped) or count diff "
            "| not increasing | NaN |"
        )
        print("|---|---|---|---|---|---|---|")
        for t, v in b["topics"].items():
            print(
                f"| {t} | {v['bag']} | {v['metadata']} | {v.get('bag_in_window')} / {v.get('bench_in_window')} | "
                f"{v.get('missing_in_bag', v.get('count_difference'))} | "
                f"{v.get('stamp_not_increasing', v['receive_time_decreases'])} | {v['nan_messages']} |"
            )


if __name__ == "__main__":
    sys.exit(main())
