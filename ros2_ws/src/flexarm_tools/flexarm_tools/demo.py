"""``flexarm demo``: the one-command demonstration run by ``scripts/quickstart.sh``.

Stages, each run only if what it needs exists (and said so when skipped):

1. model   ``python -m flexarm_model info`` and a short open-loop
           ``python -m flexarm_model simulate`` (holding torque plus a torque
           pulse from the gravity-deflected rest), summarised.
2. graph   ``flexarm launch sim_full_lockstep`` (sim rig + drivers + PDE
           controller + planner + recorder) while this process, an rclpy node on
           the graph's domain, sends one target per move on /target_angle and
           follows /joint_states and /tip_deflection live. Once per sim second
           (``--progress-period``) it prints sim time, θ and the dynamic tip
           deflection ω_dyn = ω(L) − ω_s(θ) (``flexarm_model.metrics``, the
           static sag of the beam model removed). A move ends when the settle
           criterion has held for ``--settle-hold`` sim seconds, or
           ``--settle-timeout`` sim seconds after the arm came within 0.5° of
           the target. The recorder also records /control/estimate and
           /sim/ground_truth/tip_deflection, so that the analysis can put the
           observer's and the true ω̇(L) beside its own estimate.
3. analyze ``flexarm analyze <bag>`` on the recorded bag (report, plots).
4. verdict per move, from the bag's metrics (``flexarm_model.metrics``, the
           definitions ``flexarm evaluate`` uses): settled or not, settling
           time, max |ω_dyn| during and after the motion. A move is settled when
           from some instant until the next move |ω_dyn| ≤ ``--settle-band-mm``
           (default 1 mm, the metrics' default) and |θ_T − θ| ≤
           ``--settle-band-deg`` (default 0.1°). PASS iff every move settled and
           max |ω_dyn| ≤ ``--max-dynamic-tip-mm`` (default 2 mm, the acceptance
           bound of issue 11) in every move and over the whole run. Without a
           readable bag the demo's own live samples (every 10th, 100 Hz) go
           through the same metric code, and the summary says so.

Exit code: 0 when every stage that ran succeeded and the verdict is PASS;
1 when a stage failed (the graph crashed, a target was not reached, ...);
3 when the run completed but the verdict is FAIL (a move did not settle, or
the dynamic tip deflection exceeded the bound). Stages skipped for a missing
part do not fail the demo (they are listed at the end); ``--require-full``
turns a skipped stage into a failure (for CI once everything exists).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import math
import os
import signal
import struct
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Callable, Optional, Sequence

from flexarm_model import metrics as M

EXIT_STAGE_FAILED = 1
EXIT_VERDICT_FAILED = 3

DEFAULT_MAX_DYNAMIC_TIP_MM = 2.0  # issue 11: max dynamic tip deflection ≤ 2 mm
# sim s in band before the next move (6 periods of the 1.55 Hz mode: a ring at the band edge
# decays with a 10 s time constant)
DEFAULT_SETTLE_HOLD_S = 4.0
DEFAULT_SETTLE_TIMEOUT_S = 10.0  # sim s after reaching the target
DEFAULT_REST_BEFORE_S = 3.0  # sim s at rest before the first move: the analysis' noise-floor window
STALL_TIMEOUT_S = 30.0  # wall s without a live sample: the graph has stalled
REACH_TOLERANCE_DEG = 0.5  # "arrived": the settle timeout runs from here
LIVE_DECIMATION = 10  # the live monitor decodes every 10th 1 kHz sample (CPU)
LIVE_BAND_MARGIN = 0.8  # the live settle watch's deflection band, as a share of the verdict's
# Recorded beside the interface table, for the analysis' side-by-side ω̇(L) figures.
EXTRA_RECORDED_TOPICS = ("/control/estimate", "/sim/ground_truth/tip_deflection")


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
    sim = subprocess.run(
        [
            python,
            "-m",
            "flexarm_model",
            "simulate",
            "--torque",
            str(torque_csv),
            "--out",
            str(result_csv),
            "--theta0-deg",
            str(theta0_deg),
            "--duration",
            "3.0",
            "--every",
            "10",
        ],
        text=True,
        capture_output=True,
        timeout=300,
    )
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


# ------------------------------------------------------------------ settle criterion


@dataclass(frozen=True)
class SettleCriterion:
    """What the demo calls settled and what it accepts (documented defaults)."""

    band_deflection: float = M.DEFAULT_BAND_DEFLECTION_M  # m, |ω_dyn| band
    band_angle: float = M.DEFAULT_BAND_ANGLE_RAD  # rad, |θ_T − θ| band
    max_dynamic_tip: float = DEFAULT_MAX_DYNAMIC_TIP_MM * 1e-3  # m, the acceptance bound
    hold: float = DEFAULT_SETTLE_HOLD_S  # sim s in both bands before the next move
    timeout: float = DEFAULT_SETTLE_TIMEOUT_S  # sim s allowed after reaching the target

    def describe(self) -> str:
        return (
            f"settled: |ω_dyn| ≤ {self.band_deflection * 1e3:g} mm and |θ_T − θ| ≤ "
            f"{math.degrees(self.band_angle):g}° until the next move; "
            f"bound: max |ω_dyn| ≤ {self.max_dynamic_tip * 1e3:g} mm"
        )


class MoveWatch:
    """Follows one move on live samples (ROS-free; fed by the demo node).

    ``add(t, theta, w_dyn)`` with sim time t [s], θ [rad] and ω_dyn [m]. Prints a
    progress line every ``progress_period`` sim seconds (θ, ω_dyn now and the
    largest |ω_dyn| since the last line), says when the arm reaches the target
    and when the settle criterion has held for ``criterion.hold``. ``done`` is set
    once settled or ``criterion.timeout`` after reaching.
    """

    def __init__(
        self,
        target: float,
        criterion: SettleCriterion,
        say: Callable[[str], None],
        progress_period: float = 1.0,
        t_origin: float = 0.0,
        reach_tolerance: float = math.radians(REACH_TOLERANCE_DEG),
    ):
        self.target = target
        self.c = criterion
        self.say = say
        self.period = progress_period
        self.t_origin = t_origin
        self.reach_tolerance = reach_tolerance
        self.t_first: Optional[float] = None
        self.t_last: Optional[float] = None
        self.t_reached: Optional[float] = None
        self.in_band_since: Optional[float] = None
        self.t_settled: Optional[float] = None  # start of the in-band stretch that held
        self.max_abs_dyn = 0.0
        self.done = False
        self._next_print: Optional[float] = None
        self._window_max = 0.0

    def _t(self, t: float) -> float:
        return t - self.t_origin

    def add(self, t: float, theta: float, w_dyn: float) -> None:
        if not (math.isfinite(t) and math.isfinite(theta)):
            return
        if self.t_last is not None and t <= self.t_last:
            return  # a late sample (best-effort, reordered): the watch runs forward only
        if self.t_first is None:
            self.t_first = t
            self._next_print = t + self.period
        self.t_last = t
        a = abs(w_dyn) if math.isfinite(w_dyn) else math.inf
        self.max_abs_dyn = max(self.max_abs_dyn, a)
        self._window_max = max(self._window_max, a)
        err = abs(self.target - theta)
        if self.t_reached is None and err <= self.reach_tolerance:
            self.t_reached = t
            self.say(
                f"  t {self._t(t):7.1f} s  reached {math.degrees(self.target):.1f}° "
                f"± {math.degrees(self.reach_tolerance):g}°; waiting up to {self.c.timeout:g} s "
                f"for {self.c.hold:g} s inside the settle bands"
            )
        # The live check sees every 10th sample: a margin on the band, so that the bag's
        # every-sample verdict agrees with it (noise peaks between the decoded samples).
        inside = err <= self.c.band_angle and a <= LIVE_BAND_MARGIN * self.c.band_deflection
        if not inside:
            self.in_band_since = None
        elif self.in_band_since is None:
            self.in_band_since = t
        if t >= self._next_print:
            self.say(
                f"  t {self._t(t):7.1f} s  θ {math.degrees(theta):6.2f}°  "
                f"ω_dyn {w_dyn * 1e3:+7.2f} mm  (max |ω_dyn| {self._window_max * 1e3:6.2f} mm "
                f"over the last {self.period:g} s)"
            )
            self._window_max = 0.0
            while self._next_print <= t:
                self._next_print += self.period
        if self.done:
            return
        if self.in_band_since is not None and t - self.in_band_since >= self.c.hold:
            self.t_settled = self.in_band_since
            self.done = True
            self.say(
                f"  t {self._t(t):7.1f} s  settled (live): inside the bands since t {self._t(self.in_band_since):.1f} s"
            )
        elif self.t_reached is not None and t - self.t_reached >= self.c.timeout:
            self.done = True
            self.say(
                f"  t {self._t(t):7.1f} s  NOT settled {self.c.timeout:g} s after reaching the "
                f"target (|ω_dyn| {a * 1e3:.2f} mm now, max {self.max_abs_dyn * 1e3:.2f} mm)"
            )


# ------------------------------------------------------------------ live monitor (rclpy)


class _DemoNode:
    """An rclpy node that sends /target_angle targets and follows the arm live.

    /joint_states and /tip_deflection are taken raw (CDR bytes, best-effort QoS)
    and only every ``decimation``-th sample by stamp is decoded, so that following
    two 1 kHz topics costs this process little. θ and ω of one stamp are paired;
    ω_dyn = ω − ω_s(θ) goes to the current :class:`MoveWatch` and to ``samples``.
    """

    def __init__(self, domain_id: int, static: Optional[Callable], decimation: int = LIVE_DECIMATION, prefix: str = ""):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import qos_profile_sensor_data
        from rclpy.serialization import deserialize_message
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64
        from trajectory_msgs.msg import JointTrajectory

        from flexarm_bag.bag_reader import header_stamp_ns
        from flexarm_node import topics as T

        self._deserialize = deserialize_message
        self._stamp_ns = header_stamp_ns  # read from the CDR bytes, without deserializing
        self._JointState = JointState
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node("flexarm_demo", context=self.context)
        self.pub = self.node.create_publisher(Float64, prefix + T.TARGET_ANGLE.name, 10)
        self.static = static
        self.decimation = max(1, int(decimation))
        self.theta: Optional[float] = None
        self.t_now: Optional[float] = None  # stamp of the latest paired sample [s]
        self._theta_by_key: dict[int, float] = {}
        self._tip_pending: dict[int, tuple[float, float]] = {}  # ω waiting for its θ
        self.samples: list[tuple[float, float, float, float]] = []  # (t, θ, ω, θ_T)
        self.theta_T = math.nan
        self.watch: Optional[MoveWatch] = None
        qos = qos_profile_sensor_data
        self.node.create_subscription(JointState, prefix + T.JOINT_STATES.name, self._on_joint_states, qos, raw=True)
        self.node.create_subscription(JointState, prefix + T.TIP_DEFLECTION.name, self._on_tip, qos, raw=True)
        # The planner publishes /desired_trajectory only once it has fresh inputs:
        # its first message says it is ready for a target.
        self.theta_d: Optional[float] = None
        # depth 1: only the newest plan matters (a queue of 10 read by a busy executor
        # was up to a second old and made a moving plan look as if it had not started)
        self.node.create_subscription(JointTrajectory, prefix + T.DESIRED_TRAJECTORY.name, self._on_trajectory, 1)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._Float64 = Float64

    def _key(self, raw: bytes) -> Optional[int]:
        try:
            k = round(self._stamp_ns(raw) / 1e6)  # the sample's ms
        except (IndexError, struct.error):  # too short for a CDR header stamp
            return None
        return k if k % self.decimation == 0 else None

    def _on_joint_states(self, raw: bytes) -> None:
        k = self._key(raw)
        if k is None:
            return
        msg = self._deserialize(raw, self._JointState)
        if "theta" in msg.name and len(msg.position) > msg.name.index("theta"):
            value = float(msg.position[msg.name.index("theta")])
            if math.isfinite(value):
                self.theta = value
                self._theta_by_key[k] = value
                if len(self._theta_by_key) > 64:
                    for old in sorted(self._theta_by_key)[:-32]:
                        del self._theta_by_key[old]
                pending = self._tip_pending.pop(k, None)
                if pending is not None:
                    self._take(pending[0], value, pending[1])

    def _on_tip(self, raw: bytes) -> None:
        k = self._key(raw)
        if k is None:
            return
        msg = self._deserialize(raw, self._JointState)
        if not len(msg.position) or not math.isfinite(msg.position[0]):
            return
        t = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        w = float(msg.position[0])
        # θ of the same stamp (the bridge computed ω with it); if it has not come
        # yet, wait for it a few samples, then take the latest θ
        theta = self._theta_by_key.get(k)
        if theta is not None:
            self._take(t, theta, w)
            return
        self._tip_pending[k] = (t, w)
        for old in [j for j in self._tip_pending if j < k - 5 * self.decimation]:
            t_old, w_old = self._tip_pending.pop(old)
            if self.theta is not None:
                self._take(t_old, self.theta, w_old)

    def _take(self, t: float, theta: float, w: float) -> None:
        self.t_now = t if self.t_now is None else max(self.t_now, t)
        self.samples.append((t, theta, w, self.theta_T))
        if self.watch is not None:
            w_dyn = (
                float(M.dynamic_tip_deflection([theta], [w], self.static)[0]) if self.static is not None else math.nan
            )
            self.watch.add(t, theta, w_dyn)

    def _on_trajectory(self, msg) -> None:
        if msg.points and msg.points[-1].positions and math.isfinite(msg.points[-1].positions[0]):
            self.theta_d = msg.points[-1].positions[0]

    def spin(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.02)

    def move(self, target_rad: float, watch: MoveWatch, timeout: float, stop: threading.Event) -> bool:
        """Send one target and follow the move until ``watch.done`` (settled, or the
        settle timeout after reaching) or ``timeout`` wall seconds. True if reached."""
        end = time.monotonic() + timeout
        # One command per move, as a user would send it (a planner restarts its move on
        # every new target): wait until the planner is ready, then send once; send again
        # only if the plan has not started toward the target (the planner refused it).
        while (
            (self.pub.get_subscription_count() == 0 or self.theta_d is None)
            and time.monotonic() < end
            and not stop.is_set()
        ):
            self.spin(0.2)
        self.watch = watch
        sends = 0
        next_check = 0.0
        theta_at_send = None
        n_seen, seen_at = len(self.samples), time.monotonic()
        while time.monotonic() < end and not stop.is_set() and not watch.done:
            if len(self.samples) != n_seen:
                n_seen, seen_at = len(self.samples), time.monotonic()
            elif time.monotonic() - seen_at > STALL_TIMEOUT_S:
                _say(f"  no sample from the rig for {STALL_TIMEOUT_S:g} s (wall): the graph has stalled")
                break
            if time.monotonic() >= next_check:
                started = (
                    sends > 0
                    and self.theta is not None
                    and (
                        (
                            self.theta_d is not None
                            and abs(self.theta_d - target_rad) < abs(self.theta - target_rad) - 1e-4
                        )
                        # or the arm itself has moved toward the target since the send
                        or abs(theta_at_send - target_rad) - abs(self.theta - target_rad) > 1e-3
                    )
                )
                near = self.theta is not None and abs(self.theta - target_rad) < watch.reach_tolerance
                if not started and not near and sends < 3:
                    self.pub.publish(self._Float64(data=target_rad))
                    self.theta_T = target_rad
                    theta_at_send = self.theta if self.theta is not None else math.nan
                    sends += 1
                    _say(f"  sent target (attempt {sends})")
                elif sends == 0:  # already there: still a move for the record
                    self.theta_T = target_rad
                next_check = time.monotonic() + 10.0
            self.spin(0.2)
        self.watch = None
        return watch.t_reached is not None

    def rest(self, seconds: float, wall_timeout: float) -> bool:
        """Hold (send nothing) for ``seconds`` of sample time; False if the samples
        stopped coming."""
        if self.t_now is None:
            return False
        t_end = self.t_now + seconds
        end = time.monotonic() + wall_timeout
        while self.t_now < t_end and time.monotonic() < end:
            self.spin(0.2)
        return self.t_now >= t_end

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


def live_static() -> tuple[Optional[Callable], str]:
    """ω_s(θ) for the live monitor: the analysis' beam model, tabulated once."""
    from flexarm_tools.analyze import static_model

    static, src = static_model(None)
    if static is None:
        return None, src
    return M.static_deflection_interpolant(static), src


@dataclass
class GraphRun:
    status: str
    detail: str
    bag: Optional[Path] = None
    moves: list = field(default_factory=list)  # per move: what the live monitor saw
    live: Optional[M.RunMetrics] = None  # the live samples through flexarm_model.metrics
    samples: list = field(default_factory=list)  # the live samples (t, θ, ω, θ_T)


def live_metrics(samples, static, criterion: SettleCriterion) -> Optional[M.RunMetrics]:
    """The demo's own (decimated) samples through the shared metric code."""
    if len(samples) < 2 or static is None:
        return None
    import numpy as np

    a = np.array(sorted(samples), dtype=float)
    keep = np.append(np.diff(a[:, 0]) > 0, True)
    a = a[keep]
    return M.compute_metrics(
        a[:, 0],
        a[:, 1],
        theta_T=a[:, 3],
        tip_deflection=a[:, 2],
        static_tip_deflection=static,
        band_angle=criterion.band_angle,
        band_deflection=criterion.band_deflection,
    )


def launch_argv(
    graph: str,
    domain: int,
    log_dir: Path,
    *sets: str,
    duration: Optional[float] = None,
    python: str = sys.executable,
) -> list[str]:
    """``flexarm launch GRAPH`` as a process of its own: its ROS domain, log directory, the
    ``--set node.param=value`` overrides ``sets`` and, if given, a ``--duration`` [s]."""
    argv = [python, "-m", "flexarm_tools.cli", "launch", graph, "--domain", str(domain)]
    if duration is not None:
        argv += ["--duration", f"{duration:g}"]
    argv += ["--log-dir", str(log_dir)]
    for s in sets:
        argv += ["--set", s]
    return argv


def stage_graph(
    out_dir: Path,
    targets_deg: Sequence[float],
    move_timeout: float,
    planner: str = "auto",
    python: str = sys.executable,
    graph: str = "sim_full_lockstep",
    criterion: SettleCriterion = SettleCriterion(),
    progress_period: float = 1.0,
    rest_before: float = DEFAULT_REST_BEFORE_S,
) -> GraphRun:
    ok, why = graph_ready(graph)
    if not ok:
        return GraphRun("skipped", f"{graph} graph not complete yet:\n" + why)
    from flexarm_bag.recorder_core import INTERFACE_TOPICS
    from flexarm_bringup.launcher import pick_domain_id

    planner, planner_note = choose_planner(planner)
    _say(planner_note)
    static, static_src = live_static()
    if static is None:
        _say(f"no static deflection model ({static_src}): progress without ω_dyn")

    domain = pick_domain_id(None, {})
    bag = out_dir / "bag"
    duration = 10.0 + move_timeout * (len(targets_deg) + (1 if rest_before > 0 else 0))
    topics = list(INTERFACE_TOPICS) + list(EXTRA_RECORDED_TOPICS)
    cmd = launch_argv(
        graph,
        domain,
        out_dir / "logs",
        f"recorder.output={bag}",
        f"sac_planner.planner={planner}",
        "recorder.topics=[" + ", ".join(topics) + "]",
        duration=duration,
        python=python,
    )
    if graph.startswith("sim_"):
        from flexarm_bringup.graph import load_graph
        from flexarm_bringup.ports import wire_port_sets

        # Free loopback ports: other graphs (tests, another demo) may run on this machine.
        for spec in wire_port_sets(nodes=load_graph(graph).node_names()):
            cmd += ["--set", spec]
    _say("starting: " + " ".join(cmd))
    launch = subprocess.Popen(cmd, start_new_session=True)
    stop = threading.Event()
    results = []
    node = None
    try:
        node = _DemoNode(domain, static)
        wait_end = time.monotonic() + 20.0
        while (node.theta is None or node.t_now is None) and time.monotonic() < wait_end and launch.poll() is None:
            node.spin(0.2)
        if node.theta is None or node.t_now is None:
            return GraphRun("failed", "no /joint_states and /tip_deflection from the simulated rig within 20 s", None)
        # Sim time (lock-step: stamps from 0) is printed as it is; wall-clock stamps
        # (the real-time graph) from the first sample on.
        t_origin = node.t_now if node.t_now > 1e6 else 0.0
        _say(
            f"arm at theta = {math.degrees(node.theta):.2f} deg (t {node.t_now - t_origin:.1f} s); "
            f"{criterion.describe()}; progress every {progress_period:g} sim s"
        )
        if rest_before > 0:
            _say(f"holding {rest_before:g} s at rest (the analysis' noise-floor window)")
            if not node.rest(rest_before, move_timeout):
                return GraphRun(
                    "failed", f"the rig stopped sending samples while at rest (logs in {out_dir / 'logs'})", None
                )
        for target in targets_deg:
            _say(f"target {target:.1f} deg")
            watch = MoveWatch(math.radians(target), criterion, _say, progress_period, t_origin)
            reached = node.move(math.radians(target), watch, move_timeout, stop)
            theta = math.degrees(node.theta) if node.theta is not None else float("nan")
            live_settle = (
                watch.t_settled - watch.t_first if watch.t_settled is not None and watch.t_first is not None else None
            )
            results.append(
                {
                    "target_deg": target,
                    "reached": reached,
                    "theta_deg": theta,
                    "live_settled": watch.t_settled is not None,
                    "live_settling_time_s": live_settle,
                    "live_max_dynamic_tip_mm": watch.max_abs_dyn * 1e3,
                }
            )
            if not reached:
                _say(f"  NOT reached within {move_timeout:g} s (wall): theta = {theta:.2f} deg")
            if launch.poll() is not None:
                break
        node.spin(1.0)  # the recorder takes the last samples
    finally:
        if node is not None:
            node.close()
        if launch.poll() is None:
            os.killpg(launch.pid, signal.SIGINT)  # the launcher stops the graph cleanly
        try:
            rc = launch.wait(60)
        except subprocess.TimeoutExpired:
            os.killpg(launch.pid, signal.SIGKILL)
            rc = launch.wait(10)
    samples = node.samples if node is not None else []
    live = live_metrics(samples, static, criterion)
    (out_dir / "moves.json").write_text(json.dumps(results, indent=2))
    run = GraphRun("ok", "", bag, results, live, samples)
    if rc != 0:
        run.status, run.detail = "failed", f"flexarm launch {graph} exited {rc} (logs in {out_dir / 'logs'})"
    elif len(results) < len(targets_deg) or not all(r["reached"] for r in results):
        run.status, run.detail = "failed", f"targets not all reached: {results}"
    else:
        moves = ", ".join(f"{r['target_deg']:g} deg -> {r['theta_deg']:.2f}" for r in results)
        run.detail = f"raised and lowered with {planner}: {moves}"
    note = recorder_losses(out_dir / "logs" / "recorder.log")
    if note:
        run.detail += "\n" + note
    return run


def recorder_losses(log: Path) -> str:
    """The recorder's exit line, if it lost or dropped messages (the bag then has
    gaps, which the analysis leaves out rather than bridges)."""
    import re

    try:
        text = log.read_text(errors="replace")
    except OSError:
        return ""
    m = re.search(r"closed .*?: (\d+) written, (\d+) dropped, (\d+) lost", text)
    if not m or (m.group(2) == "0" and m.group(3) == "0"):
        return ""
    return (
        f"recorder: {m.group(1)} messages written, {m.group(2)} dropped, {m.group(3)} lost "
        "(DDS sequence gaps): the bag has gaps there"
    )


def stage_analyze(bag: Optional[Path], criterion: SettleCriterion):
    """``flexarm analyze`` of the bag with the demo's settle bands; returns
    (status, detail, Analysis or None)."""
    if bag is None or not bag.exists():
        return "skipped", "no bag recorded", None
    if not _module_exists("flexarm_tools.analyze"):
        return "skipped", "flexarm analyze not available yet", None
    from flexarm_bag.bag_reader import BagError
    from flexarm_tools import analyze as A

    argv = [
        str(bag),
        "--band-deflection",
        f"{criterion.band_deflection:g}",
        "--band-angle-deg",
        f"{math.degrees(criterion.band_angle):g}",
    ]
    try:
        an, report = A.run(argv)
    except BagError as exc:
        return "failed", f"flexarm analyze: {exc}", None
    return "ok", f"analysis of {bag}: {report}", an


def _mm(v: float) -> str:
    return "n/a" if v is None or not math.isfinite(v) else f"{v * 1e3:.2f} mm"


def verdict(
    metrics: M.RunMetrics, criterion: SettleCriterion, n_targets: int, source: str, t_end: float
) -> tuple[bool, list[str]]:
    """PASS/FAIL of a run from its metrics; the lines the summary prints.

    Settled: the metrics' settling time exists (``flexarm_model.metrics``: inside
    both bands from that instant to the move's window end) and the move stays
    inside them for at least half the settle hold before its window ends (the
    next move's start, or ``t_end`` for the last move). Without that, a ring
    whose last sample happens to lie inside the band would count as settled a
    fraction of a period before the window ends."""
    from flexarm_tools.analyze import inside_bands_at_end

    bound = criterion.max_dynamic_tip
    confirm = 0.5 * criterion.hold
    lines = [f"moves ({source}; {criterion.describe()}; settled at least {confirm:g} s before the next move):"]
    reasons = []
    for mv, inside_for in zip(metrics.moves, inside_bands_at_end(metrics, t_end)):
        settled = math.isfinite(mv.settling_time) and inside_for >= confirm
        worst = max(
            (v for v in (mv.max_dynamic_deflection_during, mv.max_dynamic_deflection_after) if math.isfinite(v)),
            default=math.nan,
        )
        ok = settled and math.isfinite(worst) and worst <= bound
        why = []
        if not settled and math.isfinite(mv.settling_time):
            why.append(f"did not settle (inside the bands only the last {inside_for:.2f} s)")
        elif not settled:
            why.append("did not settle")
        if not math.isfinite(worst):
            why.append("no tip deflection")
        elif worst > bound:
            why.append(f"{worst * 1e3:.2f} mm > {bound * 1e3:g} mm")
        settle = f"{mv.settling_time:.2f} s" if settled else "n/a"
        lines.append(
            f"  move {mv.index + 1}: {mv.theta_from_deg:5.1f} → {mv.theta_target_deg:5.1f} deg  "
            f"settled {'yes' if settled else 'NO '}  settling time {settle:>8}  "
            f"max |ω_dyn| during {_mm(mv.max_dynamic_deflection_during)} / after "
            f"{_mm(mv.max_dynamic_deflection_after)}  "
            f"{'PASS' if ok else 'FAIL: ' + ', '.join(why)}"
        )
        if not ok:
            reasons.append(f"move {mv.index + 1} ({mv.theta_target_deg:.1f} deg) " + ", ".join(why))
    run_max = metrics.max_tip_deflection_dynamic
    lines.append(f"  whole run: max |ω_dyn| {_mm(run_max)} (bound {bound * 1e3:g} mm)")
    if not math.isfinite(run_max):
        reasons.append("no dynamic tip deflection in the data")
    elif run_max > bound:
        reasons.append(
            f"max dynamic tip deflection {run_max * 1e3:.2f} mm over the run exceeds the bound {bound * 1e3:g} mm"
        )
    if len(metrics.moves) != n_targets:
        reasons.append(f"{len(metrics.moves)} moves found in the data for {n_targets} targets sent")
    if reasons:
        lines.append("verdict FAIL: " + "; ".join(reasons))
    else:
        lines.append(f"verdict PASS: every move settled, max |ω_dyn| ≤ {bound * 1e3:g} mm")
    return not reasons, lines


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="flexarm demo",
        description=__doc__.split("\n\n")[0],
        epilog="Exit code: 0 PASS; 1 a stage failed; 3 the run completed "
        "but a move did not settle or the dynamic tip exceeded "
        "the bound.",
    )
    ap.add_argument("--out", help="output directory (default runs/demo-<UTC time>)")
    ap.add_argument(
        "--targets-deg",
        type=float,
        nargs="+",
        default=[60.0, 10.0],
        help="targets sent in turn (default: raise to 60, lower to 10)",
    )
    ap.add_argument(
        "--move-timeout",
        type=float,
        default=600.0,
        help="wall-clock seconds allowed per move, settling included (default 600: "
        "lock-step runs slower than real time, 0.2x on a loaded 2-core machine; "
        "the settle criteria are in sim time)",
    )
    ap.add_argument(
        "--max-dynamic-tip-mm",
        type=float,
        default=DEFAULT_MAX_DYNAMIC_TIP_MM,
        help="acceptance bound on max |ω(L) − ω_s(θ)| per move and over the run "
        f"[mm] (default {DEFAULT_MAX_DYNAMIC_TIP_MM:g}, issue 11)",
    )
    ap.add_argument(
        "--settle-band-mm",
        type=float,
        default=M.DEFAULT_BAND_DEFLECTION_M * 1e3,
        help="settled: |ω_dyn| within this [mm] (default "
        f"{M.DEFAULT_BAND_DEFLECTION_M * 1e3:g}, flexarm_model.metrics)",
    )
    ap.add_argument(
        "--settle-band-deg",
        type=float,
        default=math.degrees(M.DEFAULT_BAND_ANGLE_RAD),
        help="settled: |θ_T − θ| within this [deg] (default "
        f"{math.degrees(M.DEFAULT_BAND_ANGLE_RAD):g}, flexarm_model.metrics)",
    )
    ap.add_argument(
        "--settle-hold",
        type=float,
        default=DEFAULT_SETTLE_HOLD_S,
        help=f"sim seconds inside both bands before the next move (default {DEFAULT_SETTLE_HOLD_S:g})",
    )
    ap.add_argument(
        "--settle-timeout",
        type=float,
        default=DEFAULT_SETTLE_TIMEOUT_S,
        help="sim seconds allowed to settle after the arm is within "
        f"{REACH_TOLERANCE_DEG:g}° of the target (default {DEFAULT_SETTLE_TIMEOUT_S:g})",
    )
    ap.add_argument(
        "--rest-before",
        type=float,
        default=DEFAULT_REST_BEFORE_S,
        help="sim seconds the arm rests before the first move: the window where "
        f"the analysis measures the ω̇(L) noise floor (default {DEFAULT_REST_BEFORE_S:g}; 0: none)",
    )
    ap.add_argument("--progress-period", type=float, default=1.0, help="sim seconds between progress lines (default 1)")
    ap.add_argument(
        "--graph",
        default="sim_full_lockstep",
        help="graph of the graph stage (sim_full_lockstep: deterministic on any machine; "
        "sim_full: the plant in real time)",
    )
    ap.add_argument("--theta0-deg", type=float, default=10.0, help="start angle of the open-loop run")
    ap.add_argument(
        "--planner",
        choices=["auto", "sac", "cpt", "zv", "zvd"],
        default="zvd",
        help="planner of the graph stage (default zvd; sac: the shipped policy, a residual on ZVD "
        "trained for the damped law: use it with --graph sim_damped_lockstep, docs/planner.md; "
        "auto: SAC if a policy is shipped, else CPT)",
    )
    ap.add_argument("--skip-model", action="store_true", help="skip the model stage")
    ap.add_argument("--require-full", action="store_true", help="fail if a stage had to be skipped")
    args = ap.parse_args(argv)
    for t in args.targets_deg:
        if not (0.0 <= t <= 90.0):
            ap.error(f"target {t} deg outside the arm's range [0, 90]")
    if not (0.0 <= args.theta0_deg <= 90.0):
        ap.error("--theta0-deg outside [0, 90]")
    from flexarm_tools.analyze import not_positive

    bad = not_positive(
        args,
        (
            "max_dynamic_tip_mm",
            "settle_band_mm",
            "settle_band_deg",
            "settle_hold",
            "settle_timeout",
            "progress_period",
            "move_timeout",
        ),
    )
    if bad:
        ap.error(f"{bad} must be > 0")
    if not (math.isfinite(args.rest_before) and args.rest_before >= 0):
        ap.error("--rest-before must be >= 0")
    criterion = SettleCriterion(
        band_deflection=args.settle_band_mm * 1e-3,
        band_angle=math.radians(args.settle_band_deg),
        max_dynamic_tip=args.max_dynamic_tip_mm * 1e-3,
        hold=args.settle_hold,
        timeout=args.settle_timeout,
    )
    stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    root = Path(os.environ.get("FLEXARM_ROOT", "."))
    out_dir = Path(args.out) if args.out else root / "runs" / f"demo-{stamp}"
    out_dir.mkdir(parents=True, exist_ok=True)
    _say(f"output in {out_dir}")

    stages: list[tuple[str, str, str]] = []
    if not args.skip_model:
        _say("stage 1/4: beam model")
        stages.append(("model", *stage_model(out_dir, args.theta0_deg)))
    _say("stage 2/4: simulated rig, raise and lower")
    run = stage_graph(
        out_dir,
        args.targets_deg,
        args.move_timeout,
        args.planner,
        graph=args.graph,
        criterion=criterion,
        progress_period=args.progress_period,
        rest_before=args.rest_before,
    )
    stages.append(("graph", run.status, run.detail))
    _say("stage 3/4: analysis")
    status, detail, an = stage_analyze(run.bag, criterion)
    stages.append(("analyze", status, detail))

    _say("stage 4/4: verdict")
    passed = None
    verdict_lines: list[str] = []
    if an is not None:
        passed, verdict_lines = verdict(
            an.metrics, criterion, len(args.targets_deg), "from the bag, flexarm_model.metrics", float(an.data.t[-1])
        )
    elif run.live is not None:
        passed, verdict_lines = verdict(
            run.live,
            criterion,
            len(args.targets_deg),
            "from the demo's live samples (no bag analysis), flexarm_model.metrics",
            max(s[0] for s in run.samples),
        )
    if passed is None:
        stages.append(("verdict", "skipped", "no data to judge the moves by"))
    else:
        stages.append(("verdict", "PASS" if passed else "FAIL", "per move below"))

    _say("---- summary ----")
    failed = False
    for name, status, detail in stages:
        first, *rest = detail.splitlines() or [""]
        _say(f"{name:<8} {status:<8} {first}")
        for line in rest:
            _say(f"{'':<17} {line}")
        failed |= status == "failed" or (args.require_full and status == "skipped")
    for line in verdict_lines:
        _say(line)
    (out_dir / "demo.json").write_text(
        json.dumps(
            {
                "stages": [{"stage": n, "status": s, "detail": d} for n, s, d in stages],
                "criterion": {
                    "settle_band_mm": criterion.band_deflection * 1e3,
                    "settle_band_deg": math.degrees(criterion.band_angle),
                    "max_dynamic_tip_mm": criterion.max_dynamic_tip * 1e3,
                    "settle_hold_s": criterion.hold,
                    "settle_timeout_s": criterion.timeout,
                },
                "verdict": None if passed is None else ("PASS" if passed else "FAIL"),
                "verdict_lines": verdict_lines,
                "moves_live": run.moves,
            },
            indent=2,
        )
    )
    if failed:
        return EXIT_STAGE_FAILED
    if passed is False:
        _say(f"exit {EXIT_VERDICT_FAILED}: the demo ran, but its moves do not meet the bound above")
        return EXIT_VERDICT_FAILED
    return 0


if __name__ == "__main__":
    sys.exit(main())
