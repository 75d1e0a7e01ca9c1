"""Driving the simulated graph for the soak: the measuring subscribers, the random-target mover,
and the session (start the graph, wait for it, the measurement window, stop the recorder first)."""

from __future__ import annotations

import collections
import math
import os
import random
import re
import signal
import subprocess
import sys
import threading
import time
from array import array
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from graph_sets import controller_diag_name
from probe_node import ProbeNode, diag_level, events_or_single_threaded
from procstat import ProcSampler

from flexarm_bag.bag_reader import header_stamp_ns

STAMPED = ("/joint_states", "/tip_position", "/tip_deflection")  # compared by header stamp
BY_RECEIVE = (
    "/torque_command",
    "/valve_command",
    "/target_angle",
    "/desired_trajectory",
    "/e_stop",
    "/diagnostics",
)  # no per-sample stamp: compared by receive time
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
THIS_PROCESS = "bench_soak (this process)"


class SoakNode(ProbeNode):
    """Subscribers that measure, the random-target driver, and the bookkeeping of both."""

    def __init__(self, domain: int, lockstep: bool, args, controller: str):
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PointStamped
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
        from rclpy.serialization import deserialize_message
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Bool, Float64
        from trajectory_msgs.msg import JointTrajectory

        self.args = args
        self.lockstep = lockstep
        self.controller = controller  # its /diagnostics name
        self._deserialize = deserialize_message
        self._JointState = JointState
        # The events executor costs a fraction of the default one per message (docs/control.md):
        # this process must not be what limits the figures.
        super().__init__("bench_soak", domain, events_or_single_threaded())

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

    def _count(self, topic: str) -> None:
        self.counts_total[topic] += 1
        if self.window_on:
            self.counts_window[topic] += 1

    # --- callbacks ----------------------------------------------------------------------
    def _on_clock(self, data: bytes) -> None:
        now = time.time()
        st = header_stamp_ns(data)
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
        st = header_stamp_ns(data)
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
            st = header_stamp_ns(data)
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
            level = diag_level(s)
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
            if s.name == self.controller:
                for k in CONTROLLER_WINDOW_KEYS:
                    try:
                        v = float(values[k])
                    except (KeyError, ValueError):
                        continue
                    if math.isfinite(v):
                        self.ctrl_windows[k].append(v)

    # --- driving (publish_target, close: ProbeNode) -----------------------------------
    def spin_once(self, timeout: float = 0.01) -> None:
        self.executor.spin_once(timeout_sec=timeout)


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


@dataclass
class Session:
    """What a soak run leaves for the results (raw: the report derives the figures)."""

    node: SoakNode
    mover: Mover
    launch_rc: dict
    complete: bool = False
    window_s: float = 0.0
    w0_wall: float = 0.0
    w1_wall: float = 0.0
    diag_start: dict = field(default_factory=dict)
    diag_end: dict = field(default_factory=dict)
    series_t: list = field(default_factory=list)  # s into the window
    series: dict = field(default_factory=lambda: collections.defaultdict(list))  # name -> [(rss MB, cpu s)]
    pids: dict = field(default_factory=dict)  # node name -> pid
    exits: dict = field(default_factory=dict)  # node name -> exit code


def _take_sample(sampler: ProcSampler, groups: dict, s: Session, t: float) -> None:
    sample = sampler.sample(groups, {THIS_PROCESS: os.getpid()})
    s.series_t.append(round(t, 2))
    for name in list(groups) + [THIS_PROCESS]:
        s.series[name].append(sample.get(name, (math.nan, math.nan, 0))[:2])


def _progress(s: Session, args, elapsed: float, dt: float, last: collections.Counter) -> None:
    node = s.node
    rate = lambda t: (node.counts_window[t] - last[t]) / dt if dt > 0 else 0.0  # noqa: E731
    pl, ct = node.diag_latest.get(PLANT, {}), node.diag_latest.get(node.controller, {})
    ms = s.mover.summary()
    rss = sum(v[-1][0] for k, v in s.series.items() if v and not k.startswith("bench") and math.isfinite(v[-1][0]))
    print(
        f"soak: {elapsed:7.0f}/{args.duration:g} s  moves {ms['completed']} done, "
        f"{ms['timed_out']} timed out  /joint_states {rate('/joint_states'):6.0f} Hz  "
        f"/torque_command {rate('/torque_command'):6.0f} Hz  plant overruns {pl.get('overruns', '?')} "
        f"resyncs {pl.get('resyncs', 0)}  controller missed {ct.get('missed_cycles', '?')} "
        f"({ct.get('message', '?')[:24]})  RSS {rss:.0f} MB  load {os.getloadavg()[0]:.2f}",
        flush=True,
    )


def run_session(args, graph, commands, env, domain: int, run_dir: Path, bag: Path, result: dict, machine: dict):
    """Start the graph, wait until it is up and the controller armed, run the window, stop the
    recorder (alone, first), stop the graph. Fills ``result`` (recorder_stop,
    controller_at_window_start, error) and ``machine`` (load after); returns (Session, stopped
    early by a signal, why it ended)."""
    from flexarm_bringup.launcher import GraphLauncher

    lockstep = args.graph.endswith("_lockstep")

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
    node = SoakNode(domain, lockstep, args, controller_diag_name(graph.node_names()))
    s = Session(node=node, mover=Mover(node, args.seed, args), launch_rc={})
    launch_log = open(run_dir / "launch.log", "w", encoding="utf-8")
    launcher = GraphLauncher(graph, commands, env, out=launch_log, log_dir=run_dir / "logs")
    # PR_SET_PDEATHSIG follows the thread that forked: this thread lives until the graph is down.
    th = threading.Thread(
        target=lambda: s.launch_rc.__setitem__("rc", launcher.run(duration=None)), name="launcher", daemon=True
    )
    th.start()
    sampler = ProcSampler()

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
        _wait_until_up(node, launcher, args, stop, why, run_dir, result)
        # --- the window -----------------------------------------------------------------------
        groups = {r.command.spec.name: r.popen.pid for r in launcher.running if r.popen is not None}
        if len(groups) != len(commands):
            raise RuntimeError(f"only {sorted(groups)} of {len(commands)} nodes started")
        load_series = []
        s.diag_start = {k: dict(v) for k, v in node.diag_latest.items()}
        s.w0_wall, w0 = time.time(), time.monotonic()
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
                s.mover.tick(now)
                next_move = now + 0.1
            if now >= next_sample:
                _take_sample(sampler, groups, s, now - w0)
                load_series.append(round(os.getloadavg()[0], 2))
                next_sample += args.sample_period
            if now >= next_progress and now > w0:
                _progress(s, args, now - w0, now - last_prog[0], last_prog[1])
                last_prog = (now, collections.Counter(node.counts_window))
                next_progress = now + args.progress_period
            if now - w0 >= args.duration:
                s.complete = True
                break
        node.window_on = False
        s.w1_wall, w1 = time.time(), time.monotonic()
        s.window_s = w1 - w0
        s.diag_end = {k: dict(v) for k, v in node.diag_latest.items()}
        _take_sample(sampler, groups, s, w1 - w0)
        machine["loadavg_after_1_5_15"] = [round(x, 2) for x in os.getloadavg()]
        machine["loadavg_1min_series_per_sample"] = load_series
        machine["training_running_at_end"] = training_running()

        stop_recorder()
    except RuntimeError as exc:
        print(f"soak: {exc}", file=sys.stderr, flush=True)
        result["error"] = str(exc)
        s.window_s = 0.0
        s.diag_end = {k: dict(v) for k, v in node.diag_latest.items()}  # the state it ended in
        s.w0_wall = s.w1_wall = time.time()
        if "loadavg_after_1_5_15" not in machine:
            machine["loadavg_after_1_5_15"] = [round(x, 2) for x in os.getloadavg()]
        stop_recorder()
    finally:
        launcher.request_stop("soak finished" if s.complete else (why["reason"] or "soak ended"))
        th.join(timeout=120.0)
        node.close()
        launch_log.close()
    node.window_on = False
    s.exits = {r.command.spec.name: r.exit_code for r in launcher.running}
    s.pids = {r.command.spec.name: (r.popen.pid if r.popen else None) for r in launcher.running}
    return s, stop.is_set(), why["reason"]


def _wait_until_up(node: SoakNode, launcher, args, stop: threading.Event, why: dict, run_dir: Path, result: dict):
    """Data flowing, the planner ready, then the warm-up and an armed controller (RuntimeError if not)."""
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
            and node.diag_latest.get(node.controller, {}).get("level") in ("OK", "WARN")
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
        ctrl = node.diag_latest.get(node.controller, {})
        if ctrl.get("level") in ("OK", "WARN") or "latched" in str(ctrl.get("message")):
            break
        node.spin_once(0.02)
    ctrl = node.diag_latest.get(node.controller, {})
    result["controller_at_window_start"] = {"level": ctrl.get("level"), "message": ctrl.get("message")}
    if ctrl.get("level") not in ("OK", "WARN"):
        # A soak of an arm lying in the safe state measures nothing: say so at once.
        why["reason"] = f"controller not armed before the window: {ctrl.get('message')}"
        raise RuntimeError(why["reason"])


def training_running() -> list[str]:
    """Command lines of a planner training running on this machine (it would load the figures)."""
    try:
        out = subprocess.run(
            ["pgrep", "-af", "flexarm_planner.train|flexarm train"], capture_output=True, text=True, timeout=5
        ).stdout
    except (OSError, subprocess.SubprocessError):
        return []
    return [line for line in out.splitlines() if "bench_soak" not in line and "pgrep" not in line]
