#!/usr/bin/env python3
"""Parity: the lock-step graph over DDS against the in-process loop, move by move.

    python benchmarks/bench_parity.py [--quick] [--combos pde+zvd,...] [--out FILE]

For each combination (PID+CPT, PDE+CPT, PDE+ZVD, PDE+SAC) and move (the
evaluation's raise 10°→80° and lower 80°→10°, nominal plant):

* graph: ``flexarm launch sim_full_lockstep`` (``sim_pid_lockstep`` for PID) with
  the plant starting at θ0, the planner set, the ground truth recorded; one
  target on /target_angle; run until the evaluation's window has passed in
  sim time; metrics from the bag's /sim/ground_truth (the true tip);
* in-process: ``flexarm_experiments.evaluate.run_case`` (flexarm_experiments.rig_loop)
  with the same configuration, plant seed and window.

Both through ``flexarm_experiments.evaluate.run_metrics`` (one definition).
Parity holds when the max dynamic tip deflection agrees within 10 % or
0.5 mm (whichever is larger) and the settling time within 0.5 s. Writes
``benchmarks/results/parity.json``; ``--quick`` runs PDE+ZVD on 10°→30° only.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results" / "parity.json"
COMBOS = (("pid", "cpt"), ("pde", "cpt"), ("pde", "zvd"), ("pde", "sac"))
MOVES = ((10.0, 80.0), (80.0, 10.0))
#: controller -> the lock-step graph that runs it (evaluate.CONTROLLERS' names)
GRAPHS = {"pid": "sim_pid_lockstep", "pde": "sim_full_lockstep", "pde_damped": "sim_damped_lockstep"}
SETTLE_S = 8.0


def tolerance_ok(graph: dict, inproc: dict) -> dict:
    a, b = graph["max_dyn_deflection_during_mm"], inproc["max_dyn_deflection_during_mm"]
    a2, b2 = graph["max_dyn_deflection_after_mm"], inproc["max_dyn_deflection_after_mm"]
    tol = lambda x, y: max(0.1 * max(abs(x), abs(y)), 0.5)  # noqa: E731
    ts_g, ts_i = graph["settling_time_s"], inproc["settling_time_s"]
    settle_ok = (math.isfinite(ts_g) and math.isfinite(ts_i) and abs(ts_g - ts_i) <= 0.5) or (
        not math.isfinite(ts_g) and not math.isfinite(ts_i)
    )
    return {
        "during_ok": abs(a - b) <= tol(a, b),
        "after_ok": (not (math.isfinite(a2) and math.isfinite(b2))) or abs(a2 - b2) <= tol(a2, b2),
        "settling_ok": settle_ok,
    }


def _read_bag(bag: Path):
    """(t, θ, ω(L), θ_d-free) of the ground truth and θ_T, on sim time."""
    from rosbags.highlevel import AnyReader

    js, tip, tgt, plans = [], [], [], []
    with AnyReader([bag]) as r:
        conns = [
            c
            for c in r.connections
            if c.topic
            in (
                "/sim/ground_truth/joint_states",
                "/sim/ground_truth/tip_deflection",
                "/target_angle",
                "/desired_trajectory",
            )
        ]
        for c, ts, raw in r.messages(connections=conns):
            m = r.deserialize(raw, c.msgtype)
            if c.topic == "/target_angle":
                tgt.append((ts * 1e-9, float(m.data)))
                continue
            if c.topic == "/desired_trajectory":
                st = m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec
                plans.append(
                    np.array(
                        [
                            (st + p.time_from_start.sec + 1e-9 * p.time_from_start.nanosec, p.positions[0])
                            for p in m.points
                        ]
                    )
                )
                continue
            st = m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec
            if c.topic.endswith("joint_states"):
                js.append(
                    (
                        st,
                        m.position[0],
                        m.velocity[0] if m.velocity else math.nan,
                        m.effort[0] if m.effort else math.nan,
                    )
                )
            else:
                tip.append((st, m.position[0], m.velocity[0] if m.velocity else math.nan))
    return np.array(js), np.array(tip), tgt, plans


def plan_reference(plans, t):
    """θ_d(t) as published: each message's knots (linear between them) until the next
    message's first knot (what the controller's reference follows, to the interpolation)."""
    knots = []
    for k, m in enumerate(plans):
        nxt = plans[k + 1][0, 0] if k + 1 < len(plans) else np.inf
        knots.append(m[m[:, 0] < nxt] if np.any(m[:, 0] < nxt) else m[:1])
    kn = np.concatenate(knots)
    kn = kn[np.argsort(kn[:, 0], kind="stable")]
    return np.interp(t, kn[:, 0], kn[:, 1])


def graph_run(
    controller: str,
    planner: str,
    theta0: float,
    theta_T: float,
    horizon_s: float,
    work: Path,
    policy_path: Path | None = None,
) -> dict:
    """One move on the lock-step graph; the run dict of evaluate.run_case, from the bag."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import Float64
    from trajectory_msgs.msg import JointTrajectory

    from flexarm_bringup.launcher import pick_domain_id
    from flexarm_experiments import evaluate as ev
    from flexarm_model import load_params
    from flexarm_tools.demo import launch_argv

    graph = GRAPHS[controller]
    domain = pick_domain_id(None, {})
    bag = work / f"{controller}_{planner}_{theta0:.0f}_{theta_T:.0f}"
    topics = (
        "[/joint_states,/tip_deflection,/target_angle,/desired_trajectory,/torque_command,"
        "/sim/ground_truth/joint_states,/sim/ground_truth/tip_deflection]"
    )
    cmd = launch_argv(
        graph,
        domain,
        str(bag) + "_logs",
        f"plant.theta0={math.radians(theta0)!r}",
        f"sac_planner.planner={planner}",
        f"recorder.output={bag}",
        f"recorder.topics={topics}",
        duration=3600,
    )
    if policy_path is not None:
        cmd += ["--set", f"sac_planner.policy_path={policy_path}"]
    # Ports of this run's own: other graphs (tests, a demo) may run on the machine. Only the
    # graph's nodes: launch refuses a --set for a node it does not have.
    from flexarm_bringup.graph import load_graph
    from flexarm_bringup.ports import wire_port_sets

    for spec in wire_port_sets(nodes=load_graph(graph).node_names()):
        cmd += ["--set", spec]
    launch = subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain)
    node = rclpy.create_node("parity_client", context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    sim = {"t": None}
    node.create_subscription(Clock, "/clock", lambda m: sim.update(t=m.clock.sec + 1e-9 * m.clock.nanosec), 10)
    pub = node.create_publisher(Float64, "/target_angle", 10)
    planned = {"n": 0}
    # The planner publishes (a hold) once it has /joint_states: only then does it take a target.
    node.create_subscription(JointTrajectory, "/desired_trajectory", lambda m: planned.update(n=planned["n"] + 1), 10)
    t_target = None
    try:
        deadline = time.monotonic() + 60.0
        # The planner subscribes and the recorder records /target_angle before the target goes out.
        while time.monotonic() < deadline and launch.poll() is None:
            ex.spin_once(timeout_sec=0.05)
            if (
                sim["t"] is not None
                and pub.get_subscription_count() >= 2
                and planned["n"] >= 3
                and sim["t"] >= ev.TARGET_AT_S
            ):
                break
        if sim["t"] is None or launch.poll() is not None:
            raise RuntimeError(f"{graph} did not come up (logs in {bag}_logs)")
        pub.publish(Float64(data=math.radians(theta_T)))
        t_target = sim["t"]
        end = t_target + horizon_s - ev.TARGET_AT_S + 0.5
        while sim["t"] < end and launch.poll() is None:
            ex.spin_once(timeout_sec=0.05)
    finally:
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
        if launch.poll() is None:
            os.killpg(launch.pid, signal.SIGINT)
        try:
            launch.wait(60)
        except subprocess.TimeoutExpired:
            os.killpg(launch.pid, signal.SIGKILL)
            launch.wait(10)
    js, tip, tgt, plans = _read_bag(bag)
    # One time base: the ground truth's 1 ms ticks from the target on, the window of run_case.
    t0 = tgt[0][0] if tgt else t_target
    t = js[:, 0]
    w = np.interp(t, tip[:, 0], tip[:, 1])
    wd = np.interp(t, tip[:, 0], tip[:, 2])
    theta_T = np.where(t >= t0, math.radians(theta_T), np.nan)
    sel = t <= t0 + horizon_s - ev.TARGET_AT_S
    P = load_params()
    case = ev.Case(
        "parity",
        "raise" if theta_T[-1] > math.radians(theta0) else "lower",
        math.radians(theta0),
        math.radians(theta_T[-1] if False else float(np.nanmax(theta_T))),
        False,
        P,
        {},
    )
    return {
        "controller": controller,
        "planner": planner,
        "case": case,
        "static_gain": ev.static_tip_gain(P, 4),
        "t": t[sel] - t[sel][0],
        "theta": js[sel, 1],
        "theta_dot": js[sel, 2],
        "theta_d": plan_reference(plans, t[sel]),
        "theta_T": theta_T[sel],
        "tip_deflection": w[sel],
        "tip_deflection_rate": wd[sel],
        "torque": js[sel, 3],
        "armed_all": True,
    }


MD = ROOT / "docs" / "results" / "parity.md"


def write_markdown(res: dict, path: Path) -> None:
    """The parity table (docs/results/parity.md) from the benchmark's JSON."""
    f = lambda v, spec: "n/a" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, spec)  # noqa: E731
    L = [
        "# Parity: lock-step graph over DDS against the in-process loop",
        "",
        f"Produced by: `{res['command'].strip()}`; the JSON is `benchmarks/results/parity.json`.",
        "",
        "Graph: `flexarm launch sim_full_lockstep` (`sim_pid_lockstep` for PID, `sim_damped_lockstep` for "
        "PDE_DAMPED), seven processes over DDS, "
        "CAN through socketcand, the tracker over TCP; metrics from the recorded /sim/ground_truth. "
        "In-process: `flexarm_experiments.evaluate.run_case` (flexarm_experiments.rig_loop) with the same "
        f"configuration and window (target at 0.5 s, plan lead, CPT duration + {res['settle_s']:g} s). "
        f"Parity: {res['tolerance']}. Nominal plant, ground truth on both sides.",
        "",
        "| combination | move | max ω_dyn during [mm] graph / in-process | after [mm] | settling [s] "
        "| RMSE ω̇ dyn [mm/s] | parity |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in res["rows"]:
        g, i = r["graph"], r["in_process"]
        marks = "".join("✓" if r[k] else "✗" for k in ("during_ok", "after_ok", "settling_ok"))
        L.append(
            f"| {r['combo']} | {r['move']} | {f(g['max_dyn_deflection_during_mm'], '.2f')} / "
            f"{f(i['max_dyn_deflection_during_mm'], '.2f')} | {f(g['max_dyn_deflection_after_mm'], '.2f')} / "
            f"{f(i['max_dyn_deflection_after_mm'], '.2f')} | {f(g['settling_time_s'], '.2f')} / "
            f"{f(i['settling_time_s'], '.2f')} | {f(1e3 * g['rmse_tip_rate_dynamic_m_s'], '.2f')} / "
            f"{f(1e3 * i['rmse_tip_rate_dynamic_m_s'], '.2f')} | {'yes' if r['parity'] else 'no'} "
            f"({marks}: during, after, "
            f"settling) |"
        )
    L += ["", f"All within tolerance: **{'yes' if res['all_parity'] else 'no'}**.", ""]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(L) + "\n")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="PDE+ZVD, 10 -> 30 deg only")
    ap.add_argument("--combos", default="", help="comma list, e.g. pde+zvd,pid+cpt")
    ap.add_argument("--pairs", default="", help="moves instead of the default, e.g. 10:80,30:40 (deg)")
    ap.add_argument("--policy", type=Path, default=None, help="SAC policy stem (default: the shipped one)")
    ap.add_argument("--out", type=Path, default=RESULTS)
    ap.add_argument("--md", type=Path, default=MD, help="markdown table (docs/results/parity.md)")
    ap.add_argument(
        "--from-json",
        type=Path,
        action="append",
        default=[],
        help="only write the table from earlier runs' JSON (repeatable: the runs' rows together)",
    )
    args = ap.parse_args(argv)
    if args.from_json:
        runs = [json.loads(p.read_text()) for p in args.from_json]
        merged = dict(runs[0])
        merged["command"] = "; ".join(r["command"].strip() for r in runs)
        merged["rows"] = [row for r in runs for row in r["rows"]]
        merged["all_parity"] = all(r["all_parity"] for r in runs)
        write_markdown(merged, args.md)
        print(f"wrote {args.md}")
        return 0
    # This process's own rclpy client stays on loopback too (the launcher confines the graph).
    from flexarm_node.loopback import confine_this_process

    confine_this_process()
    from flexarm_experiments import evaluate as ev
    from flexarm_model import load_params

    combos = [("pde", "zvd")] if args.quick else list(COMBOS)
    if args.combos:
        combos = [tuple(c.strip().lower().split("+")) for c in args.combos.split(",")]
    moves = [(10.0, 30.0)] if args.quick else list(MOVES)
    if args.pairs:
        moves = [tuple(float(x) for x in item.split(":")) for item in args.pairs.split(",")]
    P = load_params()
    policy = None
    rows = []
    work = Path(tempfile.mkdtemp(prefix="flexarm_parity_"))
    for ctrl, pk in combos:
        if pk == "sac" and policy is None:
            from flexarm_planner.policy import default_policy_stem, load_policy

            policy = load_policy(args.policy or default_policy_stem(), "auto")
        for a, b in moves:
            case = ev.Case(
                f"{a:g}->{b:g}", "raise" if b > a else "lower", math.radians(a), math.radians(b), False, P, {}
            )
            t0 = time.monotonic()
            inproc_run = ev.run_case(ctrl, pk, case, P, SETTLE_S, policy=policy if pk == "sac" else None)
            horizon = inproc_run["t"][-1] + 1e-3
            inproc = ev.run_metrics(inproc_run)
            t1 = time.monotonic()
            g = ev.run_metrics(graph_run(ctrl, pk, a, b, horizon, work, args.policy if pk == "sac" else None))
            t2 = time.monotonic()
            keys = (
                "max_dyn_deflection_during_mm",
                "max_dyn_deflection_after_mm",
                "settling_time_s",
                "rmse_tip_rate_dynamic_m_s",
                "peak_torque_N_m",
                "final_error_deg",
            )
            row = {
                "combo": f"{ctrl.upper()}+{pk.upper()}",
                "move": case.name,
                "graph": {k: g[k] for k in keys},
                "in_process": {k: inproc[k] for k in keys},
                "wall_s": {"in_process": round(t1 - t0, 1), "graph": round(t2 - t1, 1)},
            }
            row.update(tolerance_ok(g, inproc))
            row["parity"] = row["during_ok"] and row["after_ok"] and row["settling_ok"]
            rows.append(row)
            print(
                f"{row['combo']:8s} {case.name:7s} max dyn during graph {g['max_dyn_deflection_during_mm']:.2f} "
                f"in-process {inproc['max_dyn_deflection_during_mm']:.2f} mm; after "
                f"{g['max_dyn_deflection_after_mm']:.2f} / {inproc['max_dyn_deflection_after_mm']:.2f} mm; "
                f"settling {g['settling_time_s']:.2f} / {inproc['settling_time_s']:.2f} s  "
                f"{'PARITY' if row['parity'] else 'NO PARITY'}",
                flush=True,
            )
    out = {
        "command": "python benchmarks/bench_parity.py " + " ".join(argv if argv is not None else sys.argv[1:]),
        "settle_s": SETTLE_S,
        "tolerance": "max dyn deflection within max(10 %, 0.5 mm); settling within 0.5 s",
        "rows": rows,
        "all_parity": all(r["parity"] for r in rows),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(
        json.dumps(out, indent=2, default=lambda v: None if isinstance(v, float) and not math.isfinite(v) else v)
    )
    if not args.quick and args.out == RESULTS:
        write_markdown(out, args.md)
    print(f"wrote {args.out}; parity on {sum(r['parity'] for r in rows)}/{len(rows)}")
    return 0 if out["all_parity"] else 1


if __name__ == "__main__":
    sys.exit(main())
