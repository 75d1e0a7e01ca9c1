"""Simulated plant node: the arm at 1 kHz, its hardware emulated at the wire.

Run: ``ros2 run flexarm_sim plant`` or ``python -m flexarm_sim.plant_node``
(``--ros-args --params-file config/plant.yaml``).  See docs/sim.md.

* CAN: serves the socketcand protocol on 127.0.0.1:``can.port`` (python-can's
  ``socketcand`` interface connects to it); sends encoder and load-cell frames every
  tick, reads valve/torque command frames (wire formats: flexarm_driver.wire, ids and
  scaling from the hardware description ``hardware_file``).
* Tracker: lines on TCP 127.0.0.1:``tracker.port`` and on a pty whose slave is
  symlinked at ``tracker.serial_link`` (empty = no pty); the tip in the tracker's own
  frame, the tracker standing at ``tracker_to_base.*`` in base_link.
* ``timing: realtime`` (default): ticks on time.perf_counter deadlines, stamps are
  wall time.  ``timing: lockstep``: tick k is stamped k*dt, /clock is published, and
  the plant steps only after a command frame for the tick arrived (or after
  ``lockstep_timeout`` wall seconds, counted).
* Ground truth under /sim/ground_truth/ (docs/sim.md).
* Faults ``fault.*`` and disturbances ``disturbance.*``: parameters, settable at run time.

The node declares the parameters (flexarm_sim.config.PlantConfig), runs the tick thread and
publishes; the plant and its wire are flexarm_sim.rig.PlantRig's (ROS-free).
"""

from __future__ import annotations

import math
import threading
import time

from geometry_msgs.msg import PointStamped
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Header

from flexarm_driver.extrinsics import plane_to_base_link
from flexarm_node import topics
from flexarm_node.config_params import BoundConfig
from flexarm_node.diagnostics import Diagnostics
from flexarm_node.realtime import StallDump
from flexarm_node.run import run_node
from flexarm_node.safe_state_log import log_lines

from .config import PlantConfig
from .rig import PlantRig

#: the config dataclasses this node's parameters come from (flexarm_bringup.param_types reads them)
PARAMETER_CONFIGS = (PlantConfig,)

ACTUATOR_NAMES = ["torque", "root_moment", "rod_force", "spool", "chamber_pressure", "tip_force", "payload"]


def _set_time(stamp, t: float) -> None:
    """A builtin_interfaces/Time from seconds (the header stamps and /clock)."""
    sec = math.floor(t)
    stamp.sec = int(sec)
    stamp.nanosec = min(int(round((t - sec) * 1e9)), 999_999_999)


class PlantNode(Node):
    def __init__(self, **kwargs):
        super().__init__("plant", **kwargs)
        # Invalid start-up values raise ValueError / ParameterException: main() exits 2.
        self.params = BoundConfig(self, PlantConfig(), on_change=self._check)
        cfg = self.cfg = self.params.config
        self.executor_kind = cfg.executor  # read-only: run_node spins this executor
        self.rig = PlantRig(cfg, log=self._log)
        self.lockstep = cfg.lockstep
        truth = ("joint_states", "tip_deflection", "state", "actuator")
        self.pub_gt = {n: self.create_publisher(JointState, f"/sim/ground_truth/{n}", 100) for n in truth}
        self.pub_gt_pos = self.create_publisher(PointStamped, "/sim/ground_truth/tip_position", 100)
        self._truth_listened: set = set()  # ground-truth publishers with a subscriber (_refresh_truth_listeners)
        self.pub_clock = self.create_publisher(Clock, topics.CLOCK.name, 10) if self.lockstep else None
        self.diag = Diagnostics(
            self, "flexarm_sim: plant", f"socketcand 127.0.0.1:{cfg.can.port}", cfg.diagnostics_period
        )
        # After BoundConfig accepted a set: the rig applies it, knowing which names were set.
        self.add_post_set_parameters_callback(self._on_set)
        self.rig.start()
        self._running = True
        self._error = None
        self._thread = threading.Thread(target=self._loop, name="plant-loop", daemon=True)
        self._thread.start()
        self.create_timer(cfg.diagnostics_period, self._diag_values)
        self.get_logger().info(self.rig.startup_line())

    def close(self) -> None:
        self._running = False
        self.rig.interrupt()
        self._thread.join(timeout=2.0)  # before the servers close: the loop may be sending
        self.rig.close()

    def _log(self, level: str, text: str) -> None:
        log_lines(self.get_logger(), [(level, text)])

    # --- parameters -------------------------------------------------------------------------
    def _check(self, cfg: PlantConfig) -> str | None:
        return self.rig.check(cfg)

    def _on_set(self, params) -> None:
        touched = {p.name for p in params} & set(self.params.values)
        if touched:
            self.rig.configure(self.params.config, touched)
            self._status()

    # --- the tick loop ------------------------------------------------------------------------
    def _loop(self) -> None:
        log_lines(self.get_logger(), self.cfg.realtime.apply().lines("tick loop"))
        try:
            self._run()
        except Exception as exc:  # the plant is dead: say so loudly, then stop the node
            if not self._running or not self.context.ok():
                return  # shutting down (SIGINT/SIGTERM): publishers are gone, not an error
            self._error = exc
            self.get_logger().fatal(f"plant loop died: {exc!r}")
            self.diag.set("ERROR", f"plant loop died: {exc!r}")

    def _run(self) -> None:
        rig, dt = self.rig, self.rig.dt
        k, skipped = 0, 0.0
        t0_perf, t0_wall = time.perf_counter(), time.time()
        stall = StallDump(self.cfg.realtime.stall_dump_ms * 1e-3)
        while self._running:
            stall.kick()
            # Realtime: tick k happens at t0 + k dt (+ resync skips), so samples stay dt apart in
            # their stamps; if the plant runs late its frames leave late, which the receivers
            # see as latency (and /diagnostics as lag).
            tick_perf = t0_perf + k * dt + skipped
            t = k * dt if self.lockstep else t0_wall + k * dt + skipped
            tick = rig.sample(t)
            if self.lockstep:
                clk = Clock()
                _set_time(clk.clock, t)
                self.pub_clock.publish(clk)
            rig.emit(tick, tick_perf)
            if k % 50 == 0:
                self._refresh_truth_listeners()
            if tick.publish_truth and self._truth_listened:
                self._publish_truth(tick.truth, tick.full)
            if self.lockstep:
                rig.wait_command()
                if not self._running:
                    break
                rig.advance(t)
            else:
                rig.advance(t)
                # Wait for the next tick, sending delayed frames when they fall due.
                next_tick = tick_perf + dt
                while True:
                    now = time.perf_counter()
                    due = rig.send_due(now)
                    if now >= next_tick:
                        break
                    time.sleep(max(min(next_tick, due if due is not None else next_tick) - now, 0.0))
                skipped += rig.note_lag(time.perf_counter() - next_tick)
            k += 1
        stall.cancel()

    # --- ground truth ---------------------------------------------------------------------------
    def _refresh_truth_listeners(self) -> None:
        """Which ground-truth topics have a subscriber (checked every 50 ticks): building and
        publishing five messages a tick that nobody reads was a third of the tick loop's CPU."""
        pubs = (*self.pub_gt.values(), self.pub_gt_pos)
        self._truth_listened = {p for p in pubs if p.get_subscription_count() > 0}

    def _publish_truth(self, tr, full: bool) -> None:
        listened, pub = self._truth_listened, self.pub_gt
        header = Header(frame_id="base_link")
        _set_time(header.stamp, tr.t)
        if pub["joint_states"] in listened:
            js = JointState(header=header, name=["theta"])
            js.position, js.velocity, js.effort = [tr.theta], [tr.theta_dot], [tr.torque]
            pub["joint_states"].publish(js)
        if pub["tip_deflection"] in listened:
            tip = JointState(header=header, name=["tip_deflection"])
            tip.position, tip.velocity = [tr.tip_deflection], [tr.tip_deflection_rate]
            pub["tip_deflection"].publish(tip)
        if not full:
            return
        if pub["state"] in listened:
            n = (len(tr.x) - 2) // 2  # x = (theta, q_1..q_n, their rates)
            st = JointState(header=header, name=["theta"] + [f"q{i + 1}" for i in range(n)])
            st.position = [float(v) for v in tr.x[: n + 1]]
            st.velocity = [float(v) for v in tr.x[n + 1 :]]
            pub["state"].publish(st)
        if pub["actuator"] in listened:
            act = JointState(header=header, name=ACTUATOR_NAMES)
            act.position = [float(getattr(tr, name)) for name in ACTUATOR_NAMES]
            pub["actuator"].publish(act)
        if self.pub_gt_pos in listened:
            pos = PointStamped(header=header)
            pos.point.x, pos.point.y, pos.point.z = plane_to_base_link(tr.tip_x, tr.tip_y)  # REP-103: (x, 0, z)
            self.pub_gt_pos.publish(pos)

    # --- /diagnostics ---------------------------------------------------------------------------
    def _status(self) -> None:
        st = self.rig.status()
        self.diag.values.update(st["values"])
        if self._error is None:
            self.diag.set(st["level"], st["message"])

    def _diag_values(self) -> None:
        self._status()
        if self._error is not None:
            self.diag.set("ERROR", f"plant loop died: {self._error!r}")
            raise SystemExit(1)


def main(args=None):
    return run_node(
        PlantNode,
        args,
        refused=(ValueError, ParameterException),
    )


if __name__ == "__main__":
    raise SystemExit(main())
