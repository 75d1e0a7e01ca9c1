#!/usr/bin/env python3
"""Soak benchmark: the whole simulated graph under seeded random moves, for 30 minutes.

    .venv/bin/python benchmarks/bench_soak.py [--graph sim_full|sim_full_lockstep|sim_process|...] [--rt]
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
import json
import os
import sys
from datetime import datetime, timezone
from pathlib import Path

from graph_sets import bench_sets
from soak.bag_check import bag_result
from soak.driver import run_session
from soak.report import add_results, machine_info, print_summary

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results" / "soak.json"
GRAPHS = ("sim_full", "sim_full_lockstep", "sim_process", "sim_process_lockstep")


def parse_args(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--graph",
        choices=GRAPHS,
        default="sim_full",
        help="sim_full: plant in real time at 1 kHz (default); *_lockstep: lock-step on /clock; "
        "sim_process*: the drivers and the controller in one process (rig_controller)",
    )
    ap.add_argument(
        "--rt",
        action="store_true",
        help="SCHED_FIFO for the plant's tick loop, the controller's loop and the drivers' threads "
        "(as bench_realtime.py --rt)",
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
    args = ap.parse_args(argv)
    if not args.duration > 0:
        ap.error("--duration must be > 0")
    if not (0 < args.settle_tol_deg < 10 and args.settle_hold >= 0 and 0 <= args.min_step_deg < 45):
        ap.error("--settle-tol-deg in (0, 10), --settle-hold >= 0, --min-step-deg in [0, 45)")
    if args.sample_period < 1 or args.progress_period < 1:
        ap.error("--sample-period and --progress-period must be >= 1 s")
    lockstep = args.graph.endswith("_lockstep")
    if args.move_timeout is None:
        args.move_timeout = 240.0 if lockstep else 60.0
    if args.mem_warmup is None:
        args.mem_warmup = min(300.0, args.duration / 4)
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    from flexarm_bringup import graph as g
    from flexarm_bringup.launcher import graph_environment, pick_domain_id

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
    try:
        graph = g.load_graph(args.graph)
        sets = bench_sets(graph.node_names(), args.rt)
        sets["plant"]["seed"] = args.seed
        sets["sac_planner"] = {"planner": args.planner}
        sets["recorder"] = {"output": str(bag)}
        commands = g.resolve_graph(graph, env, sets)
    except (g.GraphError, ValueError) as exc:
        print(f"bench_soak: {exc}", file=sys.stderr)
        return 2
    machine = machine_info()
    result: dict = {
        "benchmark": "soak",
        "complete": False,
        "graph": args.graph,
        "realtime_scheduling": bool(args.rt),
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

    session, stopped, why = run_session(args, graph, commands, env, domain, run_dir, bag, result, machine)
    add_results(result, session, args, machine, stopped, why)
    result["bag"] = bag_result(bag, session.node, run_dir, session.diag_end, result.get("recorder_stop", {}))
    result["launcher_exit"] = session.launch_rc.get("rc")
    result["ended_utc"] = datetime.now(timezone.utc).isoformat(timespec="seconds")

    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    print_summary(result)
    print(f"wrote {args.out}" + ("" if result["complete"] else "  (complete: false)"))
    return 0 if result["complete"] else 1


if __name__ == "__main__":
    sys.exit(main())
