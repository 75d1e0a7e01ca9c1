"""Benchmark: the whole simulated rig in real time on this machine, beside a bare SCHED_FIFO loop.

Starts a graph (default ``sim_full``: plant in real time, three drivers, the 1 kHz controller, the
planner, the recorder) with the project's launcher, sends a fixed sequence of moves on
``/target_angle``, and measures over ``--duration`` seconds:

* the CPU of every node's process group (from /proc) and of the whole graph, in % of one core;
* the controller's own timing report (period error, periods > 1.5 ms, sensor -> command latency
  in the node, missed cycles) and its /diagnostics (armed or safe, per 1 s window);
* the plant's overruns (a tick > 1 ms late) and resyncs;
* in the same window, a bare 1 kHz ``time.perf_counter`` deadline loop under SCHED_FIFO 50 (the
  issue's reference: what this OS gives a loop that does nothing);
* safe-state entries and the console's safe-state lines, moves sent and settled.

With ``--standin`` a graph without a plant (``rig_process``: the rig deployment) reads
``benchmarks/rig_standin.py``: the rig's bus and tracker, the arm at rest, no physics; no moves
(nothing moves the arm), its CPU reported beside the graph's.

``--joiners N`` starts N short-lived DDS participants spread over the window, each a node that
reads /joint_states and /diagnostics for 3 s, as an operator's ``flexarm topic echo`` on the
running rig does, and counts the console's stall lines (late encoder frames, transient safe
states, valve trips) from the first joiner on.

The probe listens to /diagnostics only (1 Hz per node, and at once on a change of state): it
adds no reader to a 1 kHz topic. ``--rt`` runs the plant's tick loop, the controller's loop and
the drivers' CAN receive threads and the valve driver's command thread under SCHED_FIFO
(realtime.*, can.rx_realtime_priority).

Run:  .venv/bin/python benchmarks/bench_realtime.py --duration 120 --planner zvd
      .venv/bin/python benchmarks/bench_realtime.py --duration 120 --planner sac --rt
      .venv/bin/python benchmarks/bench_realtime.py --graph rig_process --standin --rt   # the rig, no plant
      .venv/bin/python benchmarks/bench_realtime.py --graph sim_process --rt --joiners 4  # tools joining mid-run
Writes benchmarks/results/realtime.json (one entry per --label, default <graph>-<planner>[-rt]).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import threading
import time
from datetime import datetime, timezone
from pathlib import Path

import yaml
from graph_sets import bench_sets, controller_of
from probe_node import ProbeNode, diag_level
from procstat import ProcSampler

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results" / "realtime.json"
PLANT = "flexarm_sim: plant"
PLANNER = "sac_planner: planner"
TARGETS_DEG = (60.0, 10.0, 45.0, 20.0, 70.0, 5.0, 35.0)

BARE_LOOP = r"""
import json, os, sys, time
dur = float(sys.argv[1])
out = {"scheduler": "SCHED_OTHER"}
try:
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(50))
    out["scheduler"] = "SCHED_FIFO 50"
except (PermissionError, AttributeError, OSError) as exc:
    out["refused"] = str(exc)
dt = 1e-3
t0 = time.perf_counter()
nxt, last, errs, over = t0 + dt, None, [], 0
while True:
    now = time.perf_counter()
    if now >= nxt:
        if last is not None:
            p = now - last
            errs.append(abs(p - dt))
            over += p > 1.5 * dt
        last = now
        nxt += dt
        if nxt < now:
            nxt = now + dt
        if now - t0 > dur:
            break
    else:
        time.sleep(max(nxt - now - 5e-5, 0.0))
errs.sort()
out.update(periods=len(errs), periods_over_1p5ms=over,
           period_error_ms={"p50": errs[len(errs) // 2] * 1e3, "p99": errs[int(len(errs) * 0.99)] * 1e3,
                            "max": errs[-1] * 1e3})
print(json.dumps(out))
"""


class DiagProbe(ProbeNode):
    """/diagnostics only, and the /target_angle publisher."""

    def __init__(self, domain: int, controller: str):
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.experimental import EventsExecutor

        super().__init__("bench_realtime", domain, EventsExecutor)
        self.controller = f"flexarm_control: {controller}"
        self.latest: dict[str, dict] = {}
        self.window_on = False
        self.levels: dict[str, list[str]] = {}
        self.error_entries: dict[str, int] = {}
        self.ctrl_windows: list[dict] = []
        self._prev: dict[str, str] = {}
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, 100)

    def _on_diag(self, msg) -> None:
        for s in msg.status:
            level = diag_level(s)
            values = {kv.key: kv.value for kv in s.values}
            self.latest[s.name] = {"level": level, "message": s.message, "t": time.monotonic(), **values}
            prev, self._prev[s.name] = self._prev.get(s.name), level
            if not self.window_on:
                continue
            self.levels.setdefault(s.name, []).append(level)
            if level == "ERROR" and prev != "ERROR":
                self.error_entries[s.name] = self.error_entries.get(s.name, 0) + 1
            if s.name == self.controller:
                self.ctrl_windows.append(values)

    def value(self, name: str, key: str, default=math.nan) -> float:
        try:
            return float(self.latest.get(name, {}).get(key, default))
        except ValueError:
            return default

    def spin(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=min(0.05, max(end - time.monotonic(), 0.0)))


def _moves(probe: DiagProbe, t_end: float, settle_timeout: float) -> list[dict]:
    """Send TARGETS_DEG in turn: the next once the planner holds the target and the controller's
    tracking error is under 0.5 deg in two reports running, or after settle_timeout."""
    out = []
    k = 0
    while time.monotonic() < t_end - 5.0:
        target = TARGETS_DEG[k % len(TARGETS_DEG)]
        k += 1
        probe.publish_target(math.radians(target))
        t0, good, settled = time.monotonic(), 0, False
        while time.monotonic() - t0 < settle_timeout and time.monotonic() < t_end:
            probe.spin(0.5)
            theta_t = probe.value(PLANNER, "theta_T_deg")
            theta_d = probe.value(PLANNER, "theta_d_deg")
            e = probe.value(probe.controller, "e_deg")
            ok = abs(theta_t - target) < 0.01 and abs(theta_d - target) < 0.01 and abs(e) < 0.5
            good = good + 1 if ok else 0
            if good >= 2:
                settled = True
                break
        out.append({"target_deg": target, "settled": settled, "seconds": round(time.monotonic() - t0, 1)})
    return out


JOINER = r"""
import sys, time
import rclpy
from rclpy.executors import SingleThreadedExecutor
from diagnostic_msgs.msg import DiagnosticArray
from sensor_msgs.msg import JointState
from flexarm_node.loopback import loopback_context
got = [0, 0]
with loopback_context() as ctx:
    node = rclpy.create_node(sys.argv[1], context=ctx)
    node.create_subscription(JointState, "/joint_states", lambda m: got.__setitem__(0, got[0] + 1), 10)
    node.create_subscription(DiagnosticArray, "/diagnostics", lambda m: got.__setitem__(1, got[1] + 1), 10)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    end = time.monotonic() + 3.0
    while time.monotonic() < end:
        ex.spin_once(timeout_sec=0.1)
print(got[0], got[1])
"""


def _joiners(n: int, t_start: float, span: float, env: dict, out: list) -> None:
    """N joiners at t_start + (k + 1) span / (N + 1) (monotonic): (wall start, messages read)."""
    for k in range(n):
        time.sleep(max(t_start + (k + 1) * span / (n + 1) - time.monotonic(), 0.0))
        wall = time.time()
        res = subprocess.run(
            [sys.executable, "-c", JOINER, f"bench_joiner_{k}"], env=env, capture_output=True, text=True, timeout=60
        )
        counts = [int(x) for x in res.stdout.split()[:2]] if res.returncode == 0 else None
        out.append({"wall_start": round(wall, 3), "joint_states_and_diagnostics_read": counts})


def _stall_lines_since(text: str, wall: float) -> dict:
    """The console's stall lines stamped after ``wall`` (ROS time of the lines: wall clock here)."""
    import re

    keys = {"encoder frames read": 0, "safe state until": 0, "valve safe state: watchdog": 0}
    for line in text.splitlines():
        m = re.search(r"\] \[(\d+\.\d+)\] \[", line)
        if m and float(m.group(1)) >= wall:
            for key in keys:
                keys[key] += key in line
    return keys


def run(args) -> dict:
    from flexarm_bringup import graph as g
    from flexarm_bringup.launcher import GraphLauncher, graph_environment, pick_domain_id

    tmp = Path(tempfile.mkdtemp(prefix="bench_realtime_"))
    run_dir = args.run_dir or tmp
    domain = pick_domain_id(None, {})
    env = graph_environment(domain)
    os.environ.update(
        {k: env[k] for k in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "FASTRTPS_DEFAULT_PROFILES_FILE") if k in env}
    )
    graph = g.load_graph(args.graph)
    names = {spec.name for spec in graph.nodes}
    controller = controller_of(names)
    report = run_dir / "controller_timing.json"
    sets = bench_sets(names, args.rt)
    sets[controller]["timing_report"] = str(report)
    sets["sac_planner"] = {"planner": args.planner}
    sets["recorder"] = {"output": str(run_dir / "bag")}
    for spec in args.set:  # --set NODE.PARAM=VALUE (YAML value), as `flexarm launch`
        node, rest = spec.split(".", 1)
        key, value = rest.split("=", 1)
        sets.setdefault(node, {})[key] = yaml.safe_load(value)
    commands = g.resolve_graph(graph, env, {k: v for k, v in sets.items() if k in names})

    standin = None
    if args.standin:
        if "plant" in names:
            raise SystemExit(f"--standin is for a graph without a plant; {args.graph} has one")
        # The rig's devices on the controller's link ports, up before the graph connects.
        standin = subprocess.Popen(
            [sys.executable, str(ROOT / "benchmarks" / "rig_standin.py"),
             "--can-port", str(sets[controller]["can.port"]),
             "--tracker-port", str(sets[controller]["tracker.tcp.port"]),
             "--rt-priority", str(60 if args.rt else 0)],  # as the plant's tick loop
            stdout=subprocess.PIPE, text=True,
        )  # fmt: skip
        ready = standin.stdout.readline()
        if not ready.startswith("READY"):
            standin.kill()
            raise SystemExit(f"rig_standin did not start: {ready!r}")

    probe = DiagProbe(domain, controller)
    log = open(run_dir / "launch.log", "w", encoding="utf-8")
    launcher = GraphLauncher(graph, commands, env, out=log, log_dir=run_dir / "logs")
    rc: dict = {}
    th = threading.Thread(target=lambda: rc.__setitem__("rc", launcher.run(duration=None)), daemon=True)
    th.start()
    result: dict = {
        "graph": args.graph,
        "planner": args.planner,
        "realtime_scheduling": bool(args.rt),
        "sets": args.set,
        "duration_s": args.duration,
        "graph_nodes": sorted(names),
        "rig_standin": bool(args.standin),
        "started_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "cpu_count": os.cpu_count(),
        "loadavg_before": [round(x, 2) for x in os.getloadavg()],
    }
    try:
        t_up = time.monotonic()
        while time.monotonic() - t_up < args.start_timeout and not launcher.stop_event.is_set():
            probe.spin(0.2)
            planner_up = "sac_planner" not in names or "theta_T_deg" in probe.latest.get(PLANNER, {})
            if planner_up and probe.controller in probe.latest:
                break
        probe.spin(args.warmup)
        ctrl = probe.latest.get(probe.controller, {})
        result["controller_at_window_start"] = {"level": ctrl.get("level"), "message": ctrl.get("message")}
        groups = {r.command.spec.name: r.popen.pid for r in launcher.running if r.popen is not None}
        others = {"rig_standin": standin.pid} if standin else {}
        sampler = ProcSampler()
        bare = subprocess.Popen(
            [sys.executable, "-c", BARE_LOOP, str(args.duration)], stdout=subprocess.PIPE, text=True
        )
        s0, w0 = sampler.sample(groups, others), time.monotonic()
        plant0 = {k: probe.value(PLANT, k) for k in ("overruns", "resyncs", "ticks")}
        probe.window_on = True
        joined: list = []
        joiners = threading.Thread(target=_joiners, args=(args.joiners, w0, args.duration, env, joined), daemon=True)
        if args.joiners:
            joiners.start()
        # No plant, no motion: the stand-in's arm rests where it is, the controller holds it.
        movable = "sac_planner" in names and "plant" in names
        result["moves"] = _moves(probe, w0 + args.duration, args.settle_timeout) if movable else []
        probe.spin(max(w0 + args.duration - time.monotonic(), 0.0))
        s1, w1 = sampler.sample(groups, others), time.monotonic()
        probe.window_on = False
        plant1 = {k: probe.value(PLANT, k) for k in ("overruns", "resyncs", "ticks")}
        bare_out, _ = bare.communicate(timeout=60)
        if args.joiners:
            joiners.join(timeout=120)
            result["joiners"] = joined
        result["bare_loop"] = json.loads(bare_out)
        span = w1 - w0
        cpu = {n: round(100.0 * (s1[n][1] - s0[n][1]) / span, 1) for n in groups if n in s0 and n in s1}
        result["cpu_percent_of_a_core"] = dict(sorted(cpu.items(), key=lambda kv: -kv[1]))
        result["graph_cpu_cores"] = round(sum(cpu.values()) / 100.0, 3)
        for name in others:  # the hardware's work on the rig: beside the graph, not in it
            if name in s0 and name in s1:
                result[f"{name}_cpu_percent_of_a_core"] = round(100.0 * (s1[name][1] - s0[name][1]) / span, 1)
        if "plant" in names:
            result["plant"] = {k: plant1[k] - plant0[k] for k in plant0}
            result["plant"]["tick_rate_hz"] = round(result["plant"]["ticks"] / span, 1)
        result["safe_state_entries"] = probe.error_entries
        levels = probe.levels.get(probe.controller, [])
        result["controller_reports"] = {lv: levels.count(lv) for lv in sorted(set(levels))}
    finally:
        launcher.request_stop("benchmark window over")
        th.join(timeout=90)
        probe.close()
        log.close()
        if standin is not None:
            standin.terminate()
            out, _ = standin.communicate(timeout=30)
            result["rig_standin"] = out.strip().splitlines()[-1:] if out else []
    text = (run_dir / "launch.log").read_text(errors="replace")
    result["console"] = {
        "safe_state_latched": text.count("SAFE STATE"),
        "safe_state_transient": text.count("safe state until"),
        "valve_trips": text.count("valve safe state: watchdog"),
        "late_encoder_frames_lines": text.count("encoder frames read"),
        "launcher_summary": [line for line in text.splitlines() if "[launch" in line][-1:],
    }
    if result.get("joiners"):
        result["stall_lines_from_the_first_joiner"] = _stall_lines_since(text, result["joiners"][0]["wall_start"])
    if report.exists():
        result["controller_timing"] = json.loads(report.read_text())
    result["run_dir"] = str(run_dir)
    result["targets"] = _verdicts(result)
    return result


def _verdicts(r: dict) -> dict:
    t = r.get("controller_timing", {})
    bare = r.get("bare_loop", {})
    out = {}
    if t and bare:
        # Per second: the controller's report spans its whole run, the bare loop the window.
        c_rate = t.get("period_over_1p5dt", math.nan) / max(t.get("duration_s", math.nan), 1e-9)
        b_rate = bare.get("periods_over_1p5ms", math.nan) / max(r["duration_s"], 1e-9)
        out["controller: no more periods > 1.5 ms than the bare loop"] = {
            "controller_per_s": round(c_rate, 2),
            "bare_per_s": round(b_rate, 2),
            "met": bool(c_rate <= b_rate),
        }
        p99 = t["period_error_ms"]["p99"]
        target = 0.3 if "plant" in r.get("graph_nodes", ["plant"]) else 0.2  # the rig deployment's is tighter
        out["controller period error p99 [ms]"] = {"value": round(p99, 3), "target": target, "met": bool(p99 < target)}
        lat = t["latency_ms"]["p99"]
        out["controller sensor -> command latency p99 [ms]"] = {
            "value": round(lat, 3),
            "target": 1.0,
            "met": bool(lat < 1.0),
        }
    if "graph_cpu_cores" in r:
        out["whole graph CPU [cores]"] = {
            "value": r["graph_cpu_cores"],
            "target": 1.2,
            "met": bool(r["graph_cpu_cores"] < 1.2),
        }
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--graph", default="sim_full")
    ap.add_argument("--planner", default="zvd", choices=("zvd", "zv", "cpt", "sac"))
    ap.add_argument("--duration", type=float, default=120.0, help="measurement window [s]")
    ap.add_argument("--warmup", type=float, default=10.0, help="after the graph is up, before the window [s]")
    ap.add_argument("--settle-timeout", type=float, default=30.0, help="per move [s]")
    ap.add_argument("--start-timeout", type=float, default=90.0)
    ap.add_argument(
        "--standin",
        action="store_true",
        help="a graph without a plant (rig_process, rig): serve its CAN bus and tracker from benchmarks/rig_standin.py",
    )
    ap.add_argument("--rt", action="store_true", help="SCHED_FIFO for the plant, the controller loop, CAN rx")
    ap.add_argument("--joiners", type=int, default=0, help="DDS participants joining during the window")
    ap.add_argument("--set", action="append", default=[], metavar="NODE.PARAM=VALUE", help="a node's parameter")
    ap.add_argument("--label", default=None, help="key in the results file (default <graph>-<planner>[-rt])")
    ap.add_argument("--run-dir", type=Path, default=None)
    ap.add_argument("--out", type=Path, default=RESULTS)
    args = ap.parse_args()
    if args.run_dir:
        args.run_dir.mkdir(parents=True, exist_ok=True)
    label = args.label or f"{args.graph}-{args.planner}" + ("-rt" if args.rt else "")
    r = run(args)
    data = json.loads(args.out.read_text()) if args.out.exists() else {}
    data[label] = r
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(data, indent=1))
    print(f"\n{label}: graph {r['graph_cpu_cores'] if 'graph_cpu_cores' in r else '?'} cores")
    for name, pct in r.get("cpu_percent_of_a_core", {}).items():
        print(f"  {name:16s} {pct:6.1f} %")
    print(f"  plant: {r.get('plant')}")
    if "rig_standin_cpu_percent_of_a_core" in r:
        print(f"  rig_standin (beside the graph): {r['rig_standin_cpu_percent_of_a_core']} % {r.get('rig_standin')}")
    print(f"  bare loop: {r.get('bare_loop')}")
    t = r.get("controller_timing", {})
    if t:
        print(
            f"  controller: cycles {t['cycles']} missed {t['missed_cycles']} > 1.5 ms {t['period_over_1p5dt']} "
            f"period error p99 {t['period_error_ms']['p99']:.3f} ms, latency p99 {t['latency_ms']['p99']:.3f} ms"
        )
    print(f"  controller reports {r.get('controller_reports')}, safe-state entries {r.get('safe_state_entries')}")
    print(f"  console {r.get('console')}")
    if r.get("joiners"):
        print(f"  joiners {r['joiners']}; stall lines from the first on {r.get('stall_lines_from_the_first_joiner')}")
    print(f"  moves {sum(m['settled'] for m in r.get('moves', []))}/{len(r.get('moves', []))} settled")
    for name, v in r.get("targets", {}).items():
        print(f"  target {name}: {v}")
    print(f"wrote {args.out} [{label}]")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
