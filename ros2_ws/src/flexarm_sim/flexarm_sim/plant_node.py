"""Simulated plant node: the arm at 1 kHz, its hardware emulated at the wire.

Run: ``ros2 run flexarm_sim plant`` or ``python -m flexarm_sim.plant_node``
(``--ros-args --params-file config/plant.yaml``).  See docs/sim.md.

* CAN: serves the socketcand protocol on 127.0.0.1:``can.port`` (python-can's
  ``socketcand`` interface connects to it); sends encoder and load-cell frames every
  tick, reads valve/torque command frames (wire formats: flexarm_driver.wire).
* Tracker: lines on TCP 127.0.0.1:``tracker.port`` and on a pty whose slave is
  symlinked at ``tracker.serial_link`` (empty = no pty); the tip in the tracker's own
  frame, the tracker standing at ``tracker_to_base.*`` in base_link.
* ``timing: realtime`` (default): ticks on time.perf_counter deadlines, stamps are
  wall time.  ``timing: lockstep``: tick k is stamped k*dt, /clock is published, and
  the plant steps only after a command frame for the tick arrived (or after
  ``lockstep_timeout`` wall seconds, counted).
* Ground truth under /sim/ground_truth/ (docs/sim.md).
* Faults: parameters ``fault.*``, settable at run time.
"""

from __future__ import annotations

import heapq
import itertools
import math
import threading
import time

from geometry_msgs.msg import PointStamped
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Header

from flexarm_driver.common import (
    LINKAGE_PARAMS,
    TRACKER_POSE_PARAMS,
    WIRE_PARAMS,
    linkage_geometry,
    tracker_pose,
    wire_config,
)
from flexarm_driver.extrinsics import plane_to_base_link
from flexarm_model import load_params
from flexarm_model.hydraulics import HydraulicParams
from flexarm_model.linkage import LinkageError, check_stroke_covers, check_supply_pressure
from flexarm_node import topics
from flexarm_node.diagnostics import Diagnostics
from flexarm_node.params import Param, ParamError, declare_params
from flexarm_node.realtime import make_current_thread_realtime
from flexarm_node.run import EXECUTOR_PARAM, executor_from_param, run_node
from flexarm_node.safe_state_log import log_lines

from .plant import ACTUATORS, BOOL_FAULTS, RATE_FAULTS, PlantCore, SensorNoise
from .socketcand_server import SocketcandServer
from .tracker_server import TrackerPty, TrackerTcpServer

_HYD = HydraulicParams()

NODE_PARAMS = [
    EXECUTOR_PARAM,
    Param(
        "actuator",
        "torque",
        "actuator mode: torque (ideal, the paper's) or hydraulic (valve + cylinder)",
        choices=ACTUATORS,
        read_only=True,
    ),
    Param(
        "timing",
        "realtime",
        "realtime (perf_counter deadlines) or lockstep (publishes /clock)",
        choices=("realtime", "lockstep"),
        read_only=True,
    ),
    Param("rate_hz", 1000.0, "plant and sensor rate [Hz]", lo=10.0, hi=5000.0, read_only=True),
    Param("n_modes", 4, "number of assumed modes", lo=1, hi=10, read_only=True),
    Param(
        "theta0",
        0.0,
        "initial angle [rad] (starts at rest in the gravity-deflected equilibrium)",
        lo=0.0,
        hi=math.pi / 2,
        read_only=True,
    ),
    Param("arm_params_file", "", "ArmParams YAML (empty = the rig, flexarm_model/config/rig.yaml)", read_only=True),
    Param("seed", 0, "noise / fault RNG seed", lo=0, hi=2**31 - 1, read_only=True),
    Param(
        "hold_until_first_command",
        True,
        "torque drive: start with its hydraulic lock engaged at theta0 (the "
        "static torque) until the first enabled command frame (false: no torque before it)",
        read_only=True,
    ),
    Param(
        "realtime.priority",
        0,
        "SCHED_FIFO priority of the tick loop (1-99; 0: SCHED_OTHER); refused with a "
        "WARN without CAP_SYS_NICE / an rtprio limit",
        lo=0,
        hi=99,
        read_only=True,
    ),
    Param(
        "realtime.switch_interval_ms",
        0.0,
        "the process's GIL switch interval (0: Python's 5 ms)",
        lo=0.0,
        hi=100.0,
        read_only=True,
    ),
    Param(
        "lockstep_timeout",
        1.0,
        "lock-step: wall seconds to wait for a command before stepping anyway",
        lo=1e-3,
        hi=60.0,
    ),
    Param(
        "device_timeout",
        0.05,
        "drive electronics' own watchdog: no command frame for this long [s] -> safe "
        "(lock-step: of sim time or of wall time, sim time standing still without commands)",
        lo=1e-3,
        hi=10.0,
    ),
    Param(
        "can.host",
        "127.0.0.1",
        "socketcand server bind address (loopback only)",
        read_only=True,
        check=lambda v: None if v.startswith("127.") else "can.host must be a loopback address",
    ),
    Param("can.port", 29536, "socketcand server TCP port", lo=0, hi=65535, read_only=True),
    Param("can.channel", "can0", "channel name the socketcand server offers", read_only=True),
    Param(
        "tracker.host",
        "127.0.0.1",
        "tracker TCP bind address (loopback only)",
        read_only=True,
        check=lambda v: None if v.startswith("127.") else "tracker.host must be a loopback address",
    ),
    Param("tracker.port", 29537, "tracker TCP port", lo=0, hi=65535, read_only=True),
    Param("tracker.serial_link", "", "path of a symlink to the tracker pty (empty = no serial line)", read_only=True),
    Param("tracker.decimation", 1, "tracker line every N ticks", lo=1, hi=1000, read_only=True),
    Param("latency.encoder", 0.0003, "encoder sample-to-wire latency [s] (realtime timing)", lo=0.0, hi=0.1),
    Param("latency.load_cell", 0.0005, "load-cell latency [s] (amplifier filter + PDO)", lo=0.0, hi=0.1),
    Param("latency.tracker", 0.0010, "tracker latency [s] (AT960 real-time output)", lo=0.0, hi=0.1),
    Param("noise.encoder", 0.0, "encoder noise std [rad] (quantisation is on the wire)", lo=0.0, hi=0.1),
    Param("noise.encoder_velocity", 2e-4, "encoder velocity noise std [rad/s]", lo=0.0, hi=1.0),
    Param("noise.force", 5.0, "load-cell noise std [N]", lo=0.0, hi=1000.0),
    Param("noise.tracker", 1.5e-5, "tracker noise std per axis [m]", lo=0.0, hi=0.01),
    Param(
        "ground_truth.decimation",
        1,
        "ground-truth joint_states/tip_deflection every N ticks",
        lo=1,
        hi=1000,
        read_only=True,
    ),
    Param(
        "ground_truth.full_decimation",
        10,
        "ground-truth state/actuator/tip_position every N ticks",
        lo=1,
        hi=10000,
        read_only=True,
    ),
    Param("hydraulics.supply_pressure", _HYD.supply_pressure, "supply pressure [Pa]", lo=1e5, hi=4e7, read_only=True),
    Param("diagnostics_period", 1.0, "period of /diagnostics [s]", lo=0.05, hi=60.0, read_only=True),
]
FAULT_PARAMS = [Param(f"fault.{n}", False, f"fault: {n.replace('_', ' ')}") for n in BOOL_FAULTS] + [
    Param(f"fault.{n}", 0.0, f"fault: {n.replace('_', ' ')} [0..1]", lo=0.0, hi=1.0) for n in RATE_FAULTS
]
# Disturbances on the link, set at run time like the faults: setting either starts the force
# at the next tick (duration 0: until set back to 0; > 0: an impulse of force x duration).
DISTURBANCE_PARAMS = [
    Param("disturbance.tip_force", 0.0, "force at the tip normal to the link, + lifting [N]", lo=-5000.0, hi=5000.0),
    Param(
        "disturbance.tip_force_duration",
        0.0,
        "how long the tip force acts, plant time; 0: until reset [s]",
        lo=0.0,
        hi=3600.0,
    ),
    Param(
        "disturbance.payload_change",
        0.0,
        "added to the arm file's payload M from the next tick (a payload step; the payload stays >= 0) [kg]",
        lo=-1000.0,
        hi=1000.0,
    ),
]


def _set_time(stamp, t: float) -> None:
    """A builtin_interfaces/Time from seconds (the header stamps and /clock)."""
    sec = math.floor(t)
    stamp.sec = int(sec)
    stamp.nanosec = min(int(round((t - sec) * 1e9)), 999_999_999)


class PlantNode(Node):
    def __init__(self, **kwargs):
        super().__init__("plant", **kwargs)
        self.p = declare_params(
            self,
            WIRE_PARAMS + LINKAGE_PARAMS + TRACKER_POSE_PARAMS + NODE_PARAMS + FAULT_PARAMS + DISTURBANCE_PARAMS,
            on_change=self._on_params,
        )
        p = self.p
        try:
            arm = load_params(p["arm_params_file"] or None)
            geometry = linkage_geometry(p)
            hyd = HydraulicParams(supply_pressure=p["hydraulics.supply_pressure"])
            pose = tracker_pose(p)  # where the simulated tracker stands in base_link
        except Exception as exc:
            raise ParamError(str(exc)) from exc
        self.dt = 1.0 / p["rate_hz"]
        self.core = PlantCore(
            arm,
            actuator=p["actuator"],
            dt=self.dt,
            n_modes=p["n_modes"],
            theta0=p["theta0"],
            geometry=geometry,
            hydraulics=hyd,
            wire=wire_config(p),
            noise=SensorNoise(
                encoder=p["noise.encoder"],
                encoder_velocity=p["noise.encoder_velocity"],
                force=p["noise.force"],
                tracker=p["noise.tracker"],
            ),
            device_timeout=p["device_timeout"],
            seed=p["seed"],
            hold_until_first_command=p["hold_until_first_command"],
            wall_watchdog=p["timing"] == "lockstep",
            tracker_pose=pose,
        )
        self._apply_faults(p)
        if p["actuator"] == "hydraulic":
            # Refuse a rig that cannot hold itself or reach its range.
            try:
                check_stroke_covers(arm.theta_min, arm.theta_max, geometry)
                check_supply_pressure(
                    hyd.supply_pressure,
                    lambda th: [self.core.model.holding_torque(t) for t in th],
                    geometry,
                    arm.theta_min,
                    arm.theta_max,
                    hyd.tank_pressure,
                )
            except LinkageError as exc:
                raise ParamError(f"hydraulic actuator: {exc}") from exc
        self.lockstep = p["timing"] == "lockstep"
        # Publishers.
        self.pub_gt_js = self.create_publisher(JointState, "/sim/ground_truth/joint_states", 100)
        self.pub_gt_tip = self.create_publisher(JointState, "/sim/ground_truth/tip_deflection", 100)
        self.pub_gt_state = self.create_publisher(JointState, "/sim/ground_truth/state", 100)
        self.pub_gt_act = self.create_publisher(JointState, "/sim/ground_truth/actuator", 100)
        self._truth_listened: set = set()  # ground-truth publishers with a subscriber (_refresh_truth_listeners)
        self.pub_gt_pos = self.create_publisher(PointStamped, "/sim/ground_truth/tip_position", 100)
        self.pub_clock = self.create_publisher(Clock, topics.CLOCK.name, 10) if self.lockstep else None
        self.diag = Diagnostics(
            self, "flexarm_sim: plant", f"socketcand 127.0.0.1:{p['can.port']}", p["diagnostics_period"]
        )
        self.n_modes = self.core.model.n_modes
        if p["disturbance.tip_force"] or p["disturbance.payload_change"]:  # set at launch
            err = self._apply_disturbance(p)
            if err:
                raise ParamError(err)
        # Wire servers.
        self.bus = SocketcandServer(
            on_frame=self._on_can, host=p["can.host"], port=p["can.port"], channel=p["can.channel"]
        ).start()
        self.tracker_tcp = TrackerTcpServer(p["tracker.host"], p["tracker.port"])
        self.tracker_pty = TrackerPty(p["tracker.serial_link"] or None) if p["tracker.serial_link"] else None
        self.overruns = 0
        self.lockstep_timeouts = 0
        self.max_lag = 0.0
        self._running = True
        self._error = None
        self._thread = threading.Thread(target=self._loop, name="plant-loop", daemon=True)
        self._thread.start()
        self.create_timer(p["diagnostics_period"], self._diag_values)
        pty = f", tracker pty {self.tracker_pty.slave_name}" if self.tracker_pty else ""
        self.get_logger().info(
            f"plant up: {p['actuator']} actuator, {p['timing']} at {p['rate_hz']:.0f} Hz, "
            f"theta0 {p['theta0']:.3f} rad; socketcand 127.0.0.1:{self.bus.port} channel {p['can.channel']}, "
            f"tracker tcp 127.0.0.1:{self.tracker_tcp.port}{pty}"
        )

    def close(self) -> None:
        self._running = False
        self.core.new_command.set()
        self._thread.join(timeout=2.0)
        self.bus.stop()
        self.tracker_tcp.stop()
        if self.tracker_pty:
            self.tracker_pty.stop()

    # --- parameters -------------------------------------------------------------------------
    def _apply_faults(self, values) -> None:
        f = self.core.faults
        for n in BOOL_FAULTS + RATE_FAULTS:
            key = f"fault.{n}"
            if key in values:
                setattr(f, n, values[key])

    def _apply_disturbance(self, new) -> str | None:
        if not any(k.startswith("disturbance.") for k in new):
            return None
        t = getattr(self, "_t_now", 0.0)
        if "disturbance.payload_change" in new:
            dM = float(new["disturbance.payload_change"])
            err = self.core.payload_change_error(dM)
            if err:
                return f"disturbance.payload_change: {err}"
            self.core.disturbances.payload_change = dM
        d = self.core.disturbances
        if "disturbance.tip_force" in new or "disturbance.tip_force_duration" in new:
            F = float(new.get("disturbance.tip_force", self.p["disturbance.tip_force"]))
            dur = float(new.get("disturbance.tip_force_duration", self.p["disturbance.tip_force_duration"]))
            d.tip_force_until = t + dur if dur > 0 else math.inf
            d.tip_force = F
        self.diag.values["disturbance_changed_at"] = f"{t:.6f}"
        self.get_logger().warning(f"disturbance now: {d.active() or 'none'} (from t = {t:.6f} s)")
        return None

    def _on_params(self, new) -> str | None:
        if hasattr(self, "core"):
            err = self._apply_disturbance(new)
            if err:
                return err
            self._apply_faults(new)
            if "device_timeout" in new:
                self.core.device_timeout = new["device_timeout"]
            active = self.core.faults.active()
            if any(k.startswith("fault.") for k in new):
                # The tick time the change applies after (sim time in lock-step): lets a test or
                # an analysis judge stamped data against the exact start/end of a fault.
                t = getattr(self, "_t_now", 0.0)
                self.diag.values["faults_changed_at"] = f"{t:.6f}"
                self.get_logger().warning(f"faults now: {active or 'none'} (from t = {t:.6f} s)")
                self.diag.set("WARN" if active else "OK", f"faults: {', '.join(active)}" if active else "running")
        return None

    # --- bus ------------------------------------------------------------------------------------
    def _clock_now(self) -> float:
        return self._t_now if self.lockstep else time.time()

    def _on_can(self, can_id: int, data: bytes, ext: bool) -> None:
        if ext:
            return
        w = self.core.wire
        if can_id in (w.valve_id, w.torque_id):
            if not self.core.on_command_frame(can_id, data, self._clock_now()):
                self.diag.count("bad_or_foreign_command_frames")

    # --- loop -------------------------------------------------------------------------------------
    def _loop(self) -> None:
        res = make_current_thread_realtime(
            self.p["realtime.priority"], switch_interval_s=self.p["realtime.switch_interval_ms"] * 1e-3
        )
        log_lines(self.get_logger(), res.lines("tick loop"))
        try:
            self._run()
        except Exception as exc:  # the plant is dead: say so loudly, then stop the node
            if not self._running or not self.context.ok():
                return  # shutting down (SIGINT/SIGTERM): publishers are gone, not an error
            self._error = exc
            self.get_logger().fatal(f"plant loop died: {exc!r}")
            self.diag.set("ERROR", f"plant loop died: {exc!r}")

    def _run(self) -> None:
        p = self.p
        dt = self.dt
        gt_dec, full_dec, trk_dec = (
            p["ground_truth.decimation"],
            p["ground_truth.full_decimation"],
            p["tracker.decimation"],
        )
        pending: list = []  # heap of (due perf_counter, seq, kind, payload)
        seq = itertools.count()
        k = 0
        self._t_now = 0.0
        t0_perf = time.perf_counter()
        t0_wall = time.time()
        skipped = 0.0
        while self._running:
            if self.lockstep:
                t = k * dt
                sample_perf = 0.0
            else:
                # The simulated world's clock: tick k happens at t0 + k dt (+ resync skips),
                # so samples stay dt apart in their stamps; if the plant runs late its frames
                # leave late, which the receivers see as latency (and /diagnostics as lag).
                sample_perf = t0_perf + k * dt + skipped
                t = t0_wall + k * dt + skipped
            self._t_now = t
            frames, line, truth = self.core.sample(t)
            if k % trk_dec != 0:
                line = None
            if self.lockstep:
                self.core.new_command.clear()
                clk = Clock()
                _set_time(clk.clock, t)
                self.pub_clock.publish(clk)
                for cid, data in frames:
                    self.bus.send_frame(cid, data, t)
                if line:
                    self._send_line(line)
            else:
                tick_perf = sample_perf
                lat = {
                    self.core.wire.encoder_id: p["latency.encoder"],
                    self.core.wire.load_cell_id: p["latency.load_cell"],
                }
                for cid, data in frames:
                    heapq.heappush(pending, (tick_perf + lat.get(cid, 0.0), next(seq), "can", (cid, data, t)))
                if line:
                    heapq.heappush(pending, (tick_perf + p["latency.tracker"], next(seq), "trk", line))
            if k % 50 == 0:
                self._refresh_truth_listeners()
            if k % gt_dec == 0 and self._truth_listened:
                self._publish_truth(truth, full=(k % full_dec == 0))
            if self.lockstep:
                if not self.core.new_command.wait(p["lockstep_timeout"]):
                    self.lockstep_timeouts += 1
                if not self._running:
                    break
                self.core.advance(t)
            else:
                self.core.advance(t)
                # Wait for the next tick, sending delayed frames when they fall due.
                next_tick = t0_perf + (k + 1) * dt + skipped
                while True:
                    now = time.perf_counter()
                    while pending and pending[0][0] <= now:
                        _, _, kind, payload = heapq.heappop(pending)
                        if kind == "can":
                            self.bus.send_frame(*payload)
                        else:
                            self._send_line(payload)
                    if now >= next_tick:
                        break
                    due = min(next_tick, pending[0][0]) if pending else next_tick
                    time.sleep(max(due - now, 0.0))
                lag = time.perf_counter() - next_tick
                self.max_lag = max(self.max_lag, lag)
                if lag > dt:
                    self.overruns += 1
                if lag > 0.1:
                    # Far behind (machine stalled): the world pauses (stamps jump by the
                    # skipped time) instead of racing through ticks to catch up.
                    skipped += int(lag / dt) * dt
                    self.diag.count("resyncs")
            k += 1

    def _send_line(self, line: bytes) -> None:
        self.tracker_tcp.send(line)
        if self.tracker_pty:
            self.tracker_pty.send(line)

    def _refresh_truth_listeners(self) -> None:
        """Which ground-truth topics have a subscriber (checked every 50 ticks): building and
        publishing five messages a tick that nobody reads was a third of the tick loop's CPU."""
        pubs = (self.pub_gt_js, self.pub_gt_tip, self.pub_gt_state, self.pub_gt_act, self.pub_gt_pos)
        self._truth_listened = {p for p in pubs if p.get_subscription_count() > 0}

    def _publish_truth(self, tr, full: bool) -> None:
        listened = self._truth_listened
        header = Header(frame_id="base_link")
        _set_time(header.stamp, tr.t)
        if self.pub_gt_js in listened:
            js = JointState(header=header, name=["theta"])
            js.position, js.velocity, js.effort = [tr.theta], [tr.theta_dot], [tr.torque]
            self.pub_gt_js.publish(js)
        if self.pub_gt_tip in listened:
            tip = JointState(header=header, name=["tip_deflection"])
            tip.position, tip.velocity = [tr.tip_deflection], [tr.tip_deflection_rate]
            self.pub_gt_tip.publish(tip)
        if not full:
            return
        if self.pub_gt_state in listened:
            n = self.n_modes
            st = JointState(header=header, name=["theta"] + [f"q{i + 1}" for i in range(n)])
            st.position = [float(v) for v in tr.x[: n + 1]]
            st.velocity = [float(v) for v in tr.x[n + 1 :]]
            self.pub_gt_state.publish(st)
        if self.pub_gt_act in listened:
            act = JointState(header=header)
            act.name = ["torque", "root_moment", "rod_force", "spool", "chamber_pressure", "tip_force", "payload"]
            act.position = [
                tr.torque,
                tr.root_moment,
                tr.rod_force,
                tr.spool,
                tr.chamber_pressure,
                tr.tip_force,
                tr.payload,
            ]
            self.pub_gt_act.publish(act)
        if self.pub_gt_pos in listened:
            pos = PointStamped(header=header)
            pos.point.x, pos.point.y, pos.point.z = plane_to_base_link(tr.tip_x, tr.tip_y)  # REP-103: (x, 0, z)
            self.pub_gt_pos.publish(pos)

    def _diag_values(self) -> None:
        s = self.core.stats
        v = self.diag.values
        v.update(
            ticks=str(s.ticks),
            overruns=str(self.overruns),
            max_lag_ms=f"{self.max_lag * 1e3:.3f}",
            lockstep_timeouts=str(self.lockstep_timeouts),
            command_frames=str(s.command_frames),
            bad_command_frames=str(s.bad_command_frames),
            device_timeouts=str(s.device_timeouts),
            lost_frames=str(s.lost_frames),
            corrupted_frames=str(s.corrupted_frames),
            bus_clients=str(self.bus.stats.clients),
            bus_bad_commands=str(self.bus.stats.bad_commands),
            tracker_clients=str(self.tracker_tcp.clients),
            faults=",".join(self.core.faults.active()) or "none",
            drive_locks=str(s.drive_locks),
        )
        if self.core.actuator == "torque":
            lock = self.core.lock
            v["drive_lock"] = (
                f"engaged at {math.degrees(lock.theta):.3f} deg, {lock.tau:.1f} N m" if lock.engaged else "released"
            )
        if self._error is not None:
            self.diag.set("ERROR", f"plant loop died: {self._error!r}")
            raise SystemExit(1)
        if self.diag.level == "OK" and self.diag.message == "starting":
            self.diag.set("OK", "running")


def main(args=None):
    return run_node(PlantNode, args, executor=executor_from_param)


if __name__ == "__main__":
    raise SystemExit(main())
