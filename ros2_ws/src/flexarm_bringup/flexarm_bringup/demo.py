"""``flexarm demo``: the one-command demonstration run by ``scripts/quickstart.sh``.

Stages, each run only if what it needs exists (and said so when skipped):

1. model   ``python -m flexarm_model info`` and a short open-loop
           ``python -m flexarm_model simulate`` (holding torque plus a torque
           pulse from the gravity-deflected rest), summarised.
2. graph   ``flexarm launch sim_full`` (sim rig + drivers + PDE controller +
           SAC planner + recorder) for a bounded time while this process sends
           targets on /target_angle (raise, then lower) and follows
           /joint_states; needs every executable of the graph.
3. analyze ``flexarm analyze <bag>`` on the recorded bag, if that subcommand exists.

Exit code: non-zero if a stage that ran failed; stages skipped for a missing
part do not fail the demo (they are listed at the end). ``--require-full``
turns a skipped stage into a failure (for CI once everything exists).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from datetime import datetime, timezone
from pathlib import Path
from typing import Sequence


def _say(text: str) -> None:
    print(f"[demo] {text}", flush=True)


def _module_exists(name: str) -> bool:
    try:
        return importlib.util.find_spec(name) is not None
    except (ImportError, ValueError):
        return False


def stage_model(out_dir: Path, theta0_deg: float, python: str = sys.executable) -> tuple[str, str]:
    """Model info + a short open-loop simulation; returns (status, detail)."""
    if not _module_exists("flexarm_model.__main__"):
        return "skipped", "flexarm_model CLI not available"
    info = subprocess.run([python, "-m", "flexarm_model", "info"], text=True, capture_output=True, timeout=120)
    sys.stdout.write(info.stdout)
    if info.returncode != 0:
        sys.stdout.write(info.stderr)
        return "failed", f"flexarm_model info exited {info.returncode}"
    from flexarm_model import ArmModel, load_params

    model = ArmModel(load_params(), n_modes=4, dt=1e-3)
    tau0 = float(model.holding_torque(math.radians(theta0_deg)))
    # Hold, then a 0.2 s torque pulse (+10 %): lifts the arm a little and rings the beam.
    torque_csv = out_dir / "open_loop_torque.csv"
    rows = [(0.0, tau0), (0.5, 1.1 * tau0), (0.7, tau0), (3.0, tau0)]
    torque_csv.write_text("t,tau\n" + "".join(f"{t:.3f},{tau:.6f}\n" for t, tau in rows))
    result_csv = out_dir / "open_loop.csv"
    sim = subprocess.run([python, "-m", "flexarm_model", "simulate", "--torque", str(torque_csv),
                          "--out", str(result_csv), "--theta0-deg", str(theta0_deg), "--duration", "3.0",
                          "--every", "10"], text=True, capture_output=True, timeout=300)
    sys.stdout.write(sim.stdout)
    if sim.returncode != 0:
        sys.stdout.write(sim.stderr)
        return "failed", f"flexarm_model simulate exited {sim.returncode}"
    summary = _summarise_csv(result_csv)
    for line in summary:
        _say("  " + line)
    return "ok", f"open-loop run in {result_csv}"


def _summarise_csv(path: Path) -> list[str]:
    import csv

    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return ["(empty result)"]
    cols = rows[0].keys()
    lines = [f"{len(rows)} samples, columns: {', '.join(cols)}"]
    for col in cols:
        if col in ("t",):
            continue
        try:
            values = [float(r[col]) for r in rows]
        except (TypeError, ValueError):
            continue
        lines.append(f"{col:<24} first {values[0]: .6g}  min {min(values): .6g}  max {max(values): .6g}")
    return lines


def graph_ready(graph_name: str) -> tuple[bool, str]:
    from flexarm_bringup import graph as g
    from flexarm_bringup.launcher import graph_environment

    try:
        graph = g.load_graph(graph_name)
        g.resolve_graph(graph, graph_environment(150))
    except g.GraphError as exc:
        return False, str(exc)
    return True, ""


class _TargetSender:
    """An rclpy node that sends /target_angle targets and follows /joint_states (theta)."""

    def __init__(self, domain_id: int):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64
        from trajectory_msgs.msg import JointTrajectory

        self._rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node("flexarm_demo", context=self.context)
        self.pub = self.node.create_publisher(Float64, "/target_angle", 10)
        self.theta: float | None = None
        self.node.create_subscription(JointState, "/joint_states", self._on_joint_states, 10)
        # The planner publishes /desired_trajectory only once it has fresh inputs:
        # its first message says it is ready for a target.
        self.theta_d: float | None = None
        self.node.create_subscription(JointTrajectory, "/desired_trajectory", self._on_trajectory, 10)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._Float64 = Float64

    def _on_joint_states(self, msg) -> None:
        if "theta" in msg.name and len(msg.position) > msg.name.index("theta"):
            value = msg.position[msg.name.index("theta")]
            if math.isfinite(value):
                self.theta = value

    def _on_trajectory(self, msg) -> None:
        if msg.points and msg.points[-1].positions and math.isfinite(msg.points[-1].positions[0]):
            self.theta_d = msg.points[-1].positions[0]

    def spin(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.02)

    def move(self, target_rad: float, timeout: float, tolerance_rad: float, stop: threading.Event) -> bool:
        end = time.monotonic() + timeout
        # One command per move, as a user would send it (a planner restarts its move on
        # every new target): wait until the planner is ready, then send once; send again
        # only if the plan has not started toward the target (the planner refused it).
        while ((self.pub.get_subscription_count() == 0 or self.theta_d is None)
               and time.monotonic() < end and not stop.is_set()):
            self.spin(0.2)
        sends = 0
        settled_since = None
        next_check = 0.0
        while time.monotonic() < end and not stop.is_set():
            if time.monotonic() >= next_check:
                started = (self.theta_d is not None and self.theta is not None and sends > 0
                           and abs(self.theta_d - target_rad) < abs(self.theta - target_rad) - 1e-4)
                near = self.theta is not None and abs(self.theta - target_rad) < tolerance_rad
                if not started and not near and sends < 3:
                    self.pub.publish(self._Float64(data=target_rad))
                    sends += 1
                    _say(f"  sent target (attempt {sends})")
                next_check = time.monotonic() + 10.0
            self.spin(0.2)
            if self.theta is not None and abs(self.theta - target_rad) < tolerance_rad:
                settled_since = settled_since or time.monotonic()
                if time.monotonic() - settled_since > 2.0:
                    return True
            else:
                settled_since = None
        return False

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        self.context.try_shutdown()


SHIPPED_POLICY = "flexarm_planner/policies/sac_policy.json"


def choose_planner(requested: str) -> tuple[str, str]:
    """``auto``: the SAC policy if one is shipped, else the paper's CPT baseline (said so)."""
    if requested != "auto":
        return requested, f"planner {requested} (requested)"
    from flexarm_bringup import graph as g

    try:
        g.resolve_package_file(SHIPPED_POLICY)
    except g.GraphError:
        return "cpt", f"no trained SAC policy shipped ({SHIPPED_POLICY}): using the CPT baseline"
    return "sac", "SAC policy"


def stage_graph(out_dir: Path, targets_deg: Sequence[float], move_timeout: float, planner: str = "auto",
                python: str = sys.executable, graph: str = "sim_full_lockstep",
                settle_s: float = 5.0) -> tuple[str, str, Path | None]:
    ok, why = graph_ready(graph)
    if not ok:
        return "skipped", f"{graph} graph not complete yet:\n" + why, None
    from flexarm_bringup.launcher import pick_domain_id

    planner, planner_note = choose_planner(planner)
    _say(planner_note)

    domain = pick_domain_id(None, {})
    bag = out_dir / "bag"
    duration = 10.0 + move_timeout * len(targets_deg)
    cmd = [python, "-m", "flexarm_bringup.cli", "launch", graph, "--domain", str(domain),
           "--duration", f"{duration:g}", "--log-dir", str(out_dir / "logs"),
           "--set", f"recorder.output={bag}", "--set", f"sac_planner.planner={planner}"]
    _say("starting: " + " ".join(cmd))
    launch = subprocess.Popen(cmd, start_new_session=True)
    stop = threading.Event()
    results = []
    sender = None
    try:
        sender = _TargetSender(domain)
        wait_end = time.monotonic() + 20.0
        while sender.theta is None and time.monotonic() < wait_end and launch.poll() is None:
            sender.spin(0.2)
        if sender.theta is None:
            return "failed", "no /joint_states from the simulated rig within 20 s", None
        _say(f"arm at theta = {math.degrees(sender.theta):.2f} deg")
        for target in targets_deg:
            _say(f"target {target:.1f} deg")
            reached = sender.move(math.radians(target), move_timeout, math.radians(0.5), stop)
            theta = math.degrees(sender.theta) if sender.theta is not None else float("nan")
            results.append({"target_deg": target, "reached": reached, "theta_deg": theta})
            _say(f"  {'reached' if reached else 'NOT reached'}: theta = {theta:.2f} deg")
            sender.spin(settle_s)  # record the residual vibration after the move
            if launch.poll() is not None:
                break
    finally:
        if sender is not None:
            sender.close()
        if launch.poll() is None:
            os.killpg(launch.pid, signal.SIGINT)  # the launcher stops the graph cleanly
        try:
            rc = launch.wait(60)
        except subprocess.TimeoutExpired:
            os.killpg(launch.pid, signal.SIGKILL)
            rc = launch.wait(10)
    (out_dir / "moves.json").write_text(json.dumps(results, indent=2))
    if rc != 0:
        return "failed", f"flexarm launch {graph} exited {rc} (logs in {out_dir / 'logs'})", bag
    if not results or not all(r["reached"] for r in results):
        return "failed", f"targets not all reached: {results}", bag
    moves = ", ".join(f"{r['target_deg']:g} deg -> {r['theta_deg']:.2f}" for r in results)
    return "ok", f"raised and lowered with {planner}: {moves}", bag


def stage_analyze(bag: Path | None) -> tuple[str, str]:
    if bag is None or not bag.exists():
        return "skipped", "no bag recorded"
    if not _module_exists("flexarm_bringup.analyze"):
        return "skipped", "flexarm analyze not available yet"
    from flexarm_bringup.cli import main as flexarm_main

    rc = flexarm_main(["analyze", str(bag)])
    return ("ok", f"analysis of {bag}") if rc == 0 else ("failed", f"flexarm analyze exited {rc}")


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="flexarm demo", description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", help="output directory (default runs/demo-<UTC time>)")
    ap.add_argument("--targets-deg", type=float, nargs="+", default=[60.0, 10.0],
                    help="targets sent in turn (default: raise to 60, lower to 10)")
    ap.add_argument("--move-timeout", type=float, default=120.0,
                    help="wall-clock seconds allowed per move (lock-step runs slower than real time)")
    ap.add_argument("--graph", default="sim_full_lockstep",
                    help="graph of the graph stage (sim_full_lockstep: deterministic on any machine; "
                         "sim_full: the plant in real time)")
    ap.add_argument("--theta0-deg", type=float, default=10.0, help="start angle of the open-loop run")
    ap.add_argument("--planner", choices=["auto", "sac", "cpt", "zv", "zvd"], default="zvd",
                    help="planner of the graph stage (default zvd: the best one in docs/results/evaluation.md; the shipped SAC policy is under-trained; auto: SAC if a policy is shipped, else CPT)")
    ap.add_argument("--skip-model", action="store_true", help="skip the model stage")
    ap.add_argument("--require-full", action="store_true", help="fail if a stage had to be skipped")
    args = ap.parse_args(argv)
    for t in args.targets_deg:
        if not (0.0 <= t <= 90.0):
            ap.error(f"target {t} deg outside the arm's range [0, 90]")
    if not (0.0 <= args.theta0_deg <= 90.0):
        ap.error("--theta0-deg outside [0, 90]")
    stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    root = Path(os.environ.get("FLEXARM_ROOT", "."))
    out_dir = Path(args.out) if args.out else root / "runs" / f"demo-{stamp}"
    out_dir.mkdir(parents=True, exist_ok=True)
    _say(f"output in {out_dir}")

    stages: list[tuple[str, str, str]] = []
    if not args.skip_model:
        _say("stage 1/3: beam model")
        stages.append(("model", *stage_model(out_dir, args.theta0_deg)))
    _say("stage 2/3: simulated rig, raise and lower")
    status, detail, bag = stage_graph(out_dir, args.targets_deg, args.move_timeout, args.planner, graph=args.graph)
    stages.append(("graph", status, detail))
    _say("stage 3/3: analysis")
    stages.append(("analyze", *stage_analyze(bag)))

    _say("---- summary ----")
    failed = False
    for name, status, detail in stages:
        first, *rest = detail.splitlines() or [""]
        _say(f"{name:<8} {status:<8} {first}")
        for line in rest:
            _say(f"{'':<17} {line}")
        failed |= status == "failed" or (args.require_full and status == "skipped")
    (out_dir / "demo.json").write_text(json.dumps(
        [{"stage": n, "status": s, "detail": d} for n, s, d in stages], indent=2))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
