"""The 1 kHz controller node (PDE law or PID baseline), a thin shell over ControllerCore.

Subscribes ``/joint_states`` (theta, theta_dot, effort = load-cell torque),
``/tip_deflection`` (w(L)), ``/desired_trajectory``, ``/e_stop``; publishes
``/torque_command`` (sensor_msgs/JointState, always: name ``['theta']``, effort
[tau] [N m], header.stamp the cycle's ROS time, frame_id empty), ``/valve_command``
(spool [-1, 1], hydraulic mode), ``/control/estimate`` (sensor_msgs/JointState,
names ``['theta', 'tip_deflection']``: position [theta_hat, w_hat(L)], velocity
[theta_dot_hat, w_dot_hat(L)], effort [root moment estimate (hub reaction,
N m), 0]; frame_id empty (joint space); whether the estimator is predicting
through a tracker beam loss is the /diagnostics key ``estimator_predicting``),
``/control/reference`` (trajectory_msgs/JointTrajectory, one
point: theta_d, theta_d_dot, theta_d_ddot and effort [tau]) and
``/diagnostics`` (1 Hz and at once on a state change: armed/safe and why,
estimator mode, loop timing).

Loop modes (parameter ``loop_mode``, read-only):
* ``thread`` (default): a dedicated thread on ``time.perf_counter`` deadlines
  (rclpy timers jitter with the executor's load; see benchmarks/bench_control_timing.py);
* ``timer``: an rclpy wall timer in the executor (kept for comparison);
* ``sensor``: one cycle per ``/joint_states`` sample (lowest latency; the
  sensor stream clocks the loop, as in lock-step simulation), with a watchdog
  that runs a (safe) cycle if samples stop.

Staleness is judged on the monotonic clock, so a dead peer is caught even when
ROS time (sim time) stops; trajectories use ROS time.

Single source and e-stop (issue 12): each input has one allowed publisher
(``sources.*``, node names; docs/rig.md). A second one is named on the console
and on /diagnostics (``second_sources``); its /joint_states samples fail the
continuity gate (stamps, steps, velocity: flexarm_driver.plausibility) and are
dropped; while it is on /desired_trajectory no plan is followed. /e_stop is
TRANSIENT_LOCAL; any true engages it; it is released only after its source
published false and ``~/acknowledge_e_stop`` (std_srvs/Trigger) found the arm at
rest inside its range.
"""

from __future__ import annotations

import json
import math
import os
import sys
import threading
import time

import rclpy
import rclpy.executors
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import SetParametersResult
from rclpy.exceptions import ParameterException
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from rclpy.time import Time
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Float64
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from flexarm_driver.plausibility import ContinuityGate, joint_bounds
from flexarm_model.params import load_params
from flexarm_node import topics
from flexarm_node.config_params import declare
from flexarm_node.managed import ManagedNode
from flexarm_node.node_support import E_STOP_QOS, SourceWatch, changed_foreign_publishers
from flexarm_node.realtime import make_current_thread_realtime, parse_cpus
from flexarm_node.run import run_node
from flexarm_node.safe_state_log import SafeStateLog, log_lines

from . import laws
from .config import ControllerNodeConfig, defaults, split_parameters
from .core import ControllerConfig, ControllerCore
from .timing import TimingStats


class ConfigError(ValueError):
    pass


INPUT_TYPES = topics.types(topics.JOINT_STATES, topics.TIP_DEFLECTION, topics.DESIRED_TRAJECTORY, topics.E_STOP)


def parse_trajectory(msg):
    """(times, positions, velocities|None, accelerations|None) of joint ``theta``; ValueError says why.

    Each point holds one value per joint name in positions, and in velocities /
    accelerations either one per joint or none, the same for every point.
    """
    names = list(msg.joint_names)
    if "theta" not in names:
        raise ValueError(f"joint_names {names} has no 'theta'")
    j, n_j = names.index("theta"), len(names)
    if not msg.points:
        raise ValueError("no points")
    times, pos, vel, acc = [], [], [], []
    for k, p in enumerate(msg.points):
        if len(p.positions) != n_j:
            raise ValueError(f"point {k}: {len(p.positions)} positions for {n_j} joint(s)")
        for field, out in (("velocities", vel), ("accelerations", acc)):
            values = getattr(p, field)
            if len(values) not in (0, n_j):
                raise ValueError(f"point {k}: {len(values)} {field} for {n_j} joint(s)")
            if len(values):
                out.append(values[j])
        times.append(p.time_from_start.sec + 1e-9 * p.time_from_start.nanosec)
        pos.append(p.positions[j])
    for field, out in (("velocities", vel), ("accelerations", acc)):
        if out and len(out) != len(pos):
            raise ValueError(f"{field} given for {len(out)} of {len(pos)} points")
    return times, pos, vel or None, acc or None


def build_config(values: dict, law: str = "pde") -> tuple[ControllerConfig, ControllerNodeConfig]:
    """(core config, node config) from flat parameter values; ConfigError says why.

    The parameters, their ranges and defaults are the config dataclasses' fields
    (flexarm_node.config_params): there is no table here."""
    try:
        return split_parameters(values, law)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None


class ControllerNode(ManagedNode):
    """Lifecycle (flexarm_node.managed): the loop runs while active; inactive, no command
    goes out and the valve driver's watchdog takes the valve to its safe state."""

    def __init__(self, law_default: str = "pde", node_name: str = "pde_controller", **kwargs):
        super().__init__(node_name, **kwargs)
        self._law = law_default
        core0, node0 = defaults(law_default)
        self._values = {**declare(self, core0), **declare(self, node0)}
        # Refuse an invalid start-up configuration with the reason (main() exits 2).
        self.config, self.node_config = build_config(self._values, law_default)
        self.arm_params = load_params(self.node_config.arm_params_file or None)
        self.config = self.config.validate(self.arm_params)
        self.core = ControllerCore(self.arm_params, self.config)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.dt = self.config.dt
        self._lock = threading.Lock()
        self._joint = None  # (theta, theta_dot, effort|None, t_recv_wall, stamp_s)
        self._joint_seq = 0
        self._joint_seq_used = -1
        self._tip = None  # (w, t_recv_wall)
        self._e_stop = False
        # The whole-run samples only when a report will be written (they cost ~80 MB per 10 min).
        self.timing = TimingStats(self.dt, keep_run=bool(self._values.get("timing_report")))
        for key in ("late_cycles", "samples_skipped"):  # on /diagnostics from the start, 0 until seen
            self.timing.count(key, 0)
        self._last_armed = None
        self._last_reasons = ()
        self._safe_log = SafeStateLog()  # entries into the safe state, on the console
        self._console_armed = None
        self._last_out = None
        self._running = True
        self._aux_count = 0
        self._traj_last_ros = None  # ROS time of the last accepted /desired_trajectory
        self._refusal_wall = -1e9  # monotonic time of the last refused trajectory
        self._refusal_text = ""
        self._refusal_diag_wall = -1e9
        self._traj_stale = False
        self._foreign = []
        self._init_sources()

        self.pub_tau = self.create_publisher(JointState, topics.TORQUE_COMMAND.name, 10)
        self.pub_valve = (
            self.create_publisher(Float64, topics.VALVE_COMMAND.name, 10)
            if self.config.actuation == "hydraulic"
            else None
        )
        self.pub_est = self.create_publisher(JointState, "/control/estimate", 10)
        self.pub_ref = self.create_publisher(JointTrajectory, "/control/reference", 10)
        self.pub_diag = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS.name, 10)
        self._cycle_event = threading.Event()
        mode = self._values["loop_mode"]
        self._rt_cpus = parse_cpus(self._values["realtime.cpus"])  # ValueError: refused configuration
        self.create_subscription(JointState, topics.JOINT_STATES.name, self._on_joint_states, qos_profile_sensor_data)
        self.create_subscription(JointState, topics.TIP_DEFLECTION.name, self._on_tip, qos_profile_sensor_data)
        reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)
        self.create_subscription(JointTrajectory, topics.DESIRED_TRAJECTORY.name, self._on_trajectory, reliable)
        self.create_subscription(Bool, topics.E_STOP.name, self._on_e_stop, E_STOP_QOS)
        self.create_service(Trigger, "~/reset", self._on_reset)
        self.create_service(Trigger, "~/acknowledge_e_stop", self._on_ack_e_stop)
        self.create_timer(0.2, self._refresh_sources)
        self.create_timer(self._values["diagnostics_period"], self._publish_diagnostics)
        # A wrong-type publisher on an input never matches in DDS: look for one on the graph.
        self.create_timer(1.0, self._check_foreign_publishers)
        self._thread = None
        self._cycle_timer = None
        g = self.config.gains
        i_m_min = laws.min_hub_inertia(g.K_p, g.K_d, self.dt, self.config.delay_steps, self.config.max_fast_pole_radius)
        self.get_logger().info(
            f"{node_name}: law={self.config.law} actuation={self.config.actuation} "
            f"estimator={self.config.estimator} loop={mode} at {1.0 / self.dt:.0f} Hz; "
            f"K_p={g.K_p:g} K_d={g.K_d:g} alpha={g.alpha:g} I_m={self.arm_params.I_m:g} kg m^2 "
            f"(sampled-loop bound I_m >= {i_m_min:.1f})"
            + (
                ""
                if self.config.law != "pde" or (self.config.cancel_fraction == 1.0 and self.config.pde_K_i == 0.0)
                else f"; damped: cancel_fraction={self.config.cancel_fraction:g} K_i={self.config.pde_K_i:g}"
            )
        )
        self.autostart()

    # ---------------------------------------------------------------- lifecycle
    def on_active_changed(self, active: bool) -> None:
        if active:
            self._start_loop()
        else:
            self._stop_loop()
            self.get_logger().warning("inactive: no commands (the valve driver's watchdog takes the valve safe)")
        self._publish_diagnostics()

    def _start_loop(self) -> None:
        self._running = True
        mode = self._values["loop_mode"]
        if mode == "thread":
            self._thread = threading.Thread(target=self._loop_thread, name="control_1khz", daemon=True)
            self._thread.start()
        elif mode == "timer":
            self._cycle_timer = self.create_timer(self.dt, self._cycle)
        else:  # sensor-clocked, with a watchdog so a dead sensor still ends in the safe state
            self._thread = threading.Thread(target=self._sensor_thread, name="control_sensor", daemon=True)
            self._thread.start()

    def _stop_loop(self) -> None:
        self._running = False
        self._cycle_event.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=1.0)
        self._thread = None
        if self._cycle_timer is not None:
            try:
                self.destroy_timer(self._cycle_timer)
            except Exception:  # the context already down at the process's end
                pass
            self._cycle_timer = None

    # ---------------------------------------------------------------- inputs
    def _on_joint_states(self, msg: JointState) -> None:
        t = time.perf_counter()
        try:
            i = list(msg.name).index("theta") if msg.name else 0
            theta = float(msg.position[i])
            theta_dot = float(msg.velocity[i]) if len(msg.velocity) > i else math.nan
            effort = float(msg.effort[i]) if len(msg.effort) > i else None
        except (ValueError, IndexError):
            self.timing.count("joint_states_malformed")
            return  # no update: staleness catches a stream of malformed samples
        stamp = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
        if not self._joint_plausible(stamp if stamp > 0 else t, theta, theta_dot):
            return
        self._joint = (theta, theta_dot, effort, t, stamp)
        self._joint_seq += 1
        if self._values["loop_mode"] == "sensor":
            self._cycle_event.set()

    def _on_tip(self, msg: JointState) -> None:
        t = time.perf_counter()
        try:
            i = list(msg.name).index("tip_deflection") if msg.name else 0
            w = float(msg.position[i])
        except (ValueError, IndexError):
            self.timing.count("tip_deflection_malformed")
            return
        stamp = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
        if not self._tip_plausible(stamp):
            return
        if math.isfinite(w):
            self._tip = (w, t, stamp)

    def _on_trajectory(self, msg: JointTrajectory) -> None:
        if self._sources.unallowed("/desired_trajectory"):
            # Without a publisher GID the plans cannot be told apart: follow none (the reference
            # comes to rest at the last accepted plan's end).
            self._trajectory_refused(
                "second publisher on /desired_trajectory: "
                + "; ".join(line for line in self._sources.foreign if line.startswith("/desired_trajectory"))
            )
            return
        now = self._ros_now()
        try:
            times, pos, vel, acc = parse_trajectory(msg)
        except ValueError as exc:
            self._trajectory_refused(f"malformed /desired_trajectory: {exc}")
            return
        stamp = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
        t_start = stamp if stamp > 0 else now
        with self._lock:
            err = self.core.set_trajectory(t_start, times, pos, vel, acc, now=now)
        if err:
            self._trajectory_refused(err)
        elif now > 0.0:  # sim time before the first /clock is 0: no age to judge from yet
            self._traj_last_ros = now

    def _trajectory_refused(self, why: str) -> None:
        self.timing.count("trajectories_refused")
        self.core.note_refused_trajectory(why)
        self.get_logger().warning(
            f"desired trajectory refused (previous reference kept): {why}", throttle_duration_sec=1.0
        )
        # Said at once on /diagnostics too (at most 10 Hz: a flood of bad plans is no diagnostics storm).
        t = time.monotonic()
        self._refusal_wall, self._refusal_text = t, why
        if t - self._refusal_diag_wall > 0.1:
            self._refusal_diag_wall = t
            self._publish_diagnostics()

    # ---------------------------------------------------------------- single source, e-stop (issue 12)
    def _init_sources(self) -> None:
        v = self._values
        self._sources = SourceWatch(
            self,
            {
                "/joint_states": v["sources.joint_states"],
                "/tip_deflection": v["sources.tip_deflection"],
                "/desired_trajectory": v["sources.desired_trajectory"],
                "/e_stop": v["sources.e_stop"],
            },
            INPUT_TYPES,
        )
        vmax, amax = joint_bounds(self.arm_params, self.config.limits.tau_limit)
        self._joint_gate = ContinuityGate(
            vmax, amax, relock_time=v["sources.relock_time"], max_gap=self.config.limits.joint_timeout
        )
        self._tip_last_stamp = None
        self._e_stop_released_by_source = False
        self._input_note = ""  # last refused input, for /diagnostics
        self._input_note_wall = -1e9
        for key in ("joint_states_refused", "tip_deflection_refused", "e_stop_releases_ignored"):
            self.timing.count(key, 0)

    def _safety_notes(self) -> list:
        notes = []
        if self._sources.foreign:
            notes.append("second source(s), ignored: " + "; ".join(self._sources.foreign))
        if time.monotonic() - self._input_note_wall < 2.0:
            notes.append(self._input_note)
        if self._e_stop and self._e_stop_released_by_source:
            notes.append("e-stop released by its source: call ~/acknowledge_e_stop")
        return notes

    def _refresh_sources(self) -> None:
        if self._sources.refresh():
            self._publish_diagnostics()

    def _refuse_input(self, key: str, why: str) -> None:
        self.timing.count(key)
        first = time.monotonic() - self._input_note_wall > 2.0
        self._input_note, self._input_note_wall = f"{key.replace('_refused', '')} refused: {why}", time.monotonic()
        self.get_logger().warning(f"/{key.replace('_refused', '')} sample refused: {why}", throttle_duration_sec=1.0)
        if first:
            self._publish_diagnostics()

    def _joint_plausible(self, t: float, theta: float, theta_dot: float) -> bool:
        """Continuity gate on /joint_states (stamps, steps, velocity): drops a second source's samples."""
        if not (math.isfinite(theta) and math.isfinite(theta_dot)):
            return True  # the core's input check latches on it with the reason
        foreign = self._sources.present("/joint_states")
        # While a second publisher is on the graph, a stream that jumped is never taken again.
        v = self._joint_gate.check(t, theta, theta_dot, allow_relock=not foreign)
        if v.ok:
            if v.relocked:
                self.get_logger().warning(f"/joint_states: {v.reason}")
            return True
        extra = (
            " (" + "; ".join(x for x in self._sources.foreign if x.startswith("/joint_states")) + ")" if foreign else ""
        )
        self._refuse_input("joint_states_refused", v.reason + extra)
        return False

    def _tip_plausible(self, stamp: float) -> bool:
        """Tip samples in stamp order, not from the future of the joint stream (clock sanity)."""
        if stamp <= 0:
            return True  # unstamped (tests): judged on arrival time only
        if self._tip_last_stamp is not None and stamp <= self._tip_last_stamp:
            self._refuse_input(
                "tip_deflection_refused",
                f"stamp {stamp:.6f} s not after the last {self._tip_last_stamp:.6f} s (replay or a second source)",
            )
            return False
        joint = self._joint
        if joint is not None and joint[4] > 0 and stamp - joint[4] > self._values["sources.tip_max_lag"]:
            self._refuse_input("tip_deflection_refused", f"stamp {stamp - joint[4]:+.3f} s ahead of /joint_states")
            return False
        self._tip_last_stamp = stamp
        return True

    def _on_e_stop(self, msg: Bool) -> None:
        if msg.data:
            # From anyone: stopping is never refused.
            if not self._e_stop:
                self.get_logger().error("e-stop engaged: safe state until released by its source and acknowledged")
            self._e_stop = True
            self._e_stop_released_by_source = False
            return
        self._sources.refresh()
        if not self._sources.may_lock("/e_stop"):
            self.timing.count("e_stop_releases_ignored")
            self.get_logger().error(
                f"/e_stop false ignored: it must come from the only /e_stop publisher, "
                f"{', '.join(self._values['sources.e_stop'])} ({'; '.join(self._sources.foreign) or 'none seen'})"
            )
            return
        self._e_stop_released_by_source = True
        if self._e_stop:
            self.get_logger().warning("e-stop released by its source: waiting for ~/acknowledge_e_stop")

    def _on_ack_e_stop(self, request, response):
        self._sources.refresh()
        if not self._e_stop:
            response.success, response.message = True, "no e-stop to acknowledge"
        elif not self._e_stop_released_by_source:
            response.success = False
            response.message = (
                f"refused: the e-stop source ({', '.join(self._values['sources.e_stop'])}) has not released /e_stop"
            )
        elif self._sources.present("/e_stop"):
            response.success = False
            response.message = "refused: a second publisher on /e_stop: " + "; ".join(self._sources.foreign)
        else:
            with self._lock:
                why = self.core.acknowledge_e_stop(self._ros_now())
            if why:
                response.success, response.message = False, f"refused: {why}"
            else:
                self._e_stop = False
                response.success = True
                response.message = "e-stop released: re-arms on the next healthy cycle, holding the measured angle"
        self.get_logger().warning(f"acknowledge_e_stop: {response.message}")
        self._publish_diagnostics()
        return response

    def _on_reset(self, request, response):
        self.core.request_reset()
        response.success = True
        response.message = "reset requested: re-arms on the next healthy cycle, holding the measured angle"
        return response

    def _on_set_parameters(self, params) -> SetParametersResult:
        new = dict(self._values)
        for p in params:
            if p.name not in new:
                continue
            new[p.name] = p.value
        try:
            cfg = build_config(new, self._law)[0].validate(self.arm_params)
            with self._lock:
                self.core.configure(cfg)  # gains, limits and loop tuning apply from the next cycle
                self.config = cfg
        except ValueError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        self._values = new
        return SetParametersResult(successful=True)

    # ---------------------------------------------------------------- loop
    def _ros_now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _make_realtime(self) -> None:
        """The loop thread's scheduling (realtime.*), said on the console either way."""
        v = self._values
        res = make_current_thread_realtime(
            v["realtime.priority"], self._rt_cpus, v["realtime.switch_interval_ms"] * 1e-3
        )
        log_lines(self.get_logger(), res.lines("loop thread"))

    def _loop_thread(self) -> None:
        self._make_realtime()
        dt = self.dt
        next_t = time.perf_counter() + dt
        while self._running and rclpy.ok(context=self.context):
            now = time.perf_counter()
            if now < next_t:
                time.sleep(next_t - now)
            start = time.perf_counter()
            late = start - next_t
            if late > 0.5 * dt:
                # Started over half a period after its deadline (the sample it acts on is
                # that much older): counted on /diagnostics for soak runs, missed or not.
                self.timing.count("late_cycles")
            if late > dt:
                # Overran whole periods: count them missed, do not burst to catch up.
                missed = int(late // dt)
                self.timing.missed += missed
                next_t += missed * dt
            try:
                self._cycle(scheduled=next_t)
            except Exception as exc:  # noqa: BLE001 - shutdown races (context gone) end the loop
                if not rclpy.ok(context=self.context) or not self._running:
                    return
                self.get_logger().error(f"control cycle failed: {exc!r}", throttle_duration_sec=1.0)
            next_t += dt

    def _sensor_thread(self) -> None:
        self._make_realtime()
        while self._running and rclpy.ok(context=self.context):
            # Half the stale timeout: a single lost sample (a corrupt CAN frame) gets a cycle
            # on the last sample while it is still fresh, so the command stream (and, in
            # lock-step, the plant) goes on; samples that stay away are stale at the next
            # watchdog cycle -> safe state. Read each time: joint_timeout may change at run time.
            got = self._cycle_event.wait(0.5 * self.config.limits.joint_timeout)
            self._cycle_event.clear()
            try:
                self._cycle()
            except Exception as exc:  # noqa: BLE001
                if not rclpy.ok(context=self.context) or not self._running:
                    return
                self.get_logger().error(f"control cycle failed: {exc!r}", throttle_duration_sec=1.0)
            if not got:
                self.timing.count("watchdog_cycles")

    def _cycle(self, scheduled: float | None = None) -> None:
        t0 = time.perf_counter()
        ros_now = self._ros_now()
        joint = self._joint
        tip = self._tip
        j = None
        joint_new = False
        if joint is not None:
            seq = self._joint_seq
            joint_new = seq != self._joint_seq_used
            if self._joint_seq_used > 0 and seq - self._joint_seq_used > 1:
                # Samples that arrived and were overwritten before a cycle used them.
                self.timing.count("samples_skipped", seq - self._joint_seq_used - 1)
            self._joint_seq_used = seq
            # Ages on the monotonic clock, times on ROS time: t_recv = now - age.
            j = (joint[0], joint[1], joint[2], ros_now - (t0 - joint[3]), joint[4] if joint[4] > 0 else None)
        # The sample's stamp identifies it: the estimator takes each tracker sample once.
        tp = (tip[0], ros_now - (t0 - self._tip_age_ref(tip, joint, t0)), tip[2]) if tip is not None else None
        try:
            with self._lock:
                out = self.core.step(ros_now, j, tp, self._e_stop, joint_new)
        except Exception as exc:  # never leave the valve open on a bug
            self.get_logger().error(f"control cycle failed: {exc!r}", throttle_duration_sec=1.0)
            out = None
        self._publish(out, ros_now)
        t1 = time.perf_counter()
        self.timing.cycle(
            t0 if scheduled is None else scheduled,
            t0,
            t1,
            (t1 - joint[3]) if (joint is not None and joint_new) else None,
        )
        # At once on a change of state or of the kind of fault (text before the
        # figures), not on every changing number: no 1 kHz diagnostics storm.
        kinds = tuple(r.split("(")[0] for r in out.reasons) if out is not None else ("exception",)
        self._traj_stale = (
            self._traj_last_ros is not None and ros_now - self._traj_last_ros > self._values["trajectory_warn_timeout"]
        )
        predicting = bool(out is not None and out.armed and out.estimate is not None and out.estimate.predicting)
        state = (
            out.armed if out is not None else False,
            kinds + (("trajectory stale",) if self._traj_stale else ()) + (("predicting",) if predicting else ()),
        )
        if state != (self._last_armed, self._last_reasons):
            self._last_armed, self._last_reasons = state
            self._publish_diagnostics()
        armed = bool(out is not None and out.armed)
        if armed != self._console_armed or self._safe_log.pending:
            self._console_armed = armed
            status = self.core.status()
            reasons = status["reasons"] if out is not None else ["control cycle failed"]
            # Wall time: flapping is about the console, whatever the clock of the graph.
            log_lines(self.get_logger(), self._safe_log.update(time.monotonic(), armed, reasons, status["latched"]))

    def _tip_age_ref(self, tip, joint, t0) -> float:
        """Monotonic time the tip sample counts as taken: its arrival, or earlier if its stamp lags
        the newest joint sample's (a delayed or flooded tracker stream is judged by its stamps)."""
        arrival = tip[1]
        if len(tip) > 2 and tip[2] > 0 and joint is not None and joint[4] > 0:
            lag = joint[4] - tip[2]
            if lag > 0:
                return min(arrival, joint[3] - lag)
        return arrival

    def _publish(self, out, ros_now) -> None:
        if out is None:
            tau, valve = self.core.tau_cmd if math.isfinite(self.core.tau_cmd) else 0.0, 0.0
        else:
            tau, valve = out.tau, out.valve
        if not math.isfinite(tau):
            tau = 0.0
        if not math.isfinite(valve):
            valve = 0.0
        self._last_out = out
        if self.pub_valve is not None:
            self.pub_valve.publish(Float64(data=float(valve)))
        if out is not None and not out.armed and not self.core.status()["has_trusted_angle"]:
            return  # never had a good sample: no torque to hold with, say nothing rather than 0
        cmd = JointState()  # stamped with the cycle's ROS time: analysis measures sensor -> command latency
        cmd.header.stamp = Time(nanoseconds=int(round(ros_now * 1e9))).to_msg()
        cmd.name = ["theta"]
        cmd.effort = [float(tau)]
        self.pub_tau.publish(cmd)
        if out is None or not out.armed:
            return
        self._aux_count += 1
        if self._aux_count % self._values["aux_decimation"]:
            return
        stamp = self.get_clock().now().to_msg()
        est = out.estimate
        if est is not None:
            m = JointState()
            m.header.stamp = stamp
            # frame_id stays empty (joint space); the mode is /diagnostics' estimator_predicting
            m.name = ["theta", "tip_deflection"]
            m.position = [est.theta, est.tip_deflection]
            m.velocity = [est.theta_dot, est.tip_deflection_rate]
            m.effort = [est.root_moment, 0.0]
            self.pub_est.publish(m)
        r = JointTrajectory()
        r.header.stamp = stamp
        r.joint_names = ["theta"]
        pt = JointTrajectoryPoint()
        pt.positions = [out.theta_d]
        pt.velocities = [out.theta_d_dot]
        pt.accelerations = [out.theta_d_ddot]
        pt.effort = [tau]
        r.points = [pt]
        self.pub_ref.publish(r)

    # ---------------------------------------------------------------- diagnostics
    def _check_foreign_publishers(self) -> None:
        found = changed_foreign_publishers(self, INPUT_TYPES, self._foreign)
        if found is not None:
            self._foreign = found
            self._publish_diagnostics()

    def _publish_diagnostics(self) -> None:
        out = self._last_out
        core_status = self.core.status()
        st = DiagnosticStatus()
        st.name = f"flexarm_control: {self.get_name()}"
        st.hardware_id = "flexarm"
        kv = []
        if not self.active:
            st.level = DiagnosticStatus.ERROR
            st.message = f"{self.lifecycle_state} (lifecycle): no commands"
        elif out is None:
            st.level = DiagnosticStatus.ERROR
            st.message = "safe state: control cycle failed" if self._last_armed is False else "starting"
        elif out.armed:
            st.level = DiagnosticStatus.OK
            st.message = "armed"
            notes = []
            if out.estimate is not None and out.estimate.predicting:
                notes.append(f"tracker beam lost {out.estimate.tip_age:.2f} s: estimator predicting")
            if self._traj_stale:
                notes.append(
                    f"no /desired_trajectory for {self._ros_now() - self._traj_last_ros:.2f} s: "
                    f"reference at rest at the last plan's end (theta_d {math.degrees(out.theta_d):.3f} deg)"
                )
            if time.monotonic() - self._refusal_wall < 2.0:
                notes.append(f"/desired_trajectory refused, previous reference kept: {self._refusal_text}")
            if self._foreign:
                notes.append("wrong-type publisher(s): " + "; ".join(self._foreign))
            notes += self._safety_notes()
            if notes:
                st.level = DiagnosticStatus.WARN
                st.message = "armed; " + "; ".join(notes)
        else:
            st.level = DiagnosticStatus.ERROR
            st.message = "safe state (valve closed / holding): " + "; ".join(out.reasons + self._safety_notes())
        s = self.timing.summary()
        kv += [KeyValue(key=k, value=f"{v:.6g}" if isinstance(v, float) else str(v)) for k, v in s.items()]
        if out is not None and out.armed:
            kv += [
                KeyValue(key="tau_Nm", value=f"{out.tau:.3f}"),
                KeyValue(key="e_deg", value=f"{math.degrees(out.e):.5f}"),
                KeyValue(key="estimator_predicting", value=str(bool(out.estimate and out.estimate.predicting))),
            ]
        kv += [
            KeyValue(key="law", value=self.config.law),
            KeyValue(key="actuation", value=self.config.actuation),
            KeyValue(key="estimator", value=self.config.estimator),
            KeyValue(key="trajectories", value=str(core_status["trajectory_count"])),
            KeyValue(key="trajectories_ignored", value=str(core_status["trajectories_ignored"])),
            KeyValue(key="last_trajectory_error", value=core_status["last_trajectory_error"]),
            KeyValue(
                key="trajectory_age_s",
                value=(f"{self._ros_now() - self._traj_last_ros:.3f}" if self._traj_last_ros is not None else "-"),
            ),
            KeyValue(key="foreign_publishers", value="; ".join(self._foreign) or "none"),
            KeyValue(key="second_sources", value="; ".join(self._sources.foreign) or "none"),
            KeyValue(
                key="e_stop",
                value=("engaged" + (", released by its source: acknowledge" if self._e_stop_released_by_source else ""))
                if self._e_stop
                else "clear",
            ),
        ]
        st.values = kv
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        arr.status = [st]
        self.pub_diag.publish(arr)
        self.timing.reset_window()

    def close(self) -> None:
        self._stop_loop()
        path = self._values.get("timing_report")
        if path:
            os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
            with open(path, "w") as f:
                json.dump(self.timing.report(), f, indent=1)


def _executor(node):
    if node._values["executor"] == "events":
        from rclpy.experimental import EventsExecutor

        return EventsExecutor(context=node.context)
    return rclpy.executors.SingleThreadedExecutor(context=node.context)


def main(args=None, law: str = "pde", node_name: str = "pde_controller") -> int:
    return run_node(
        lambda: ControllerNode(law_default=law, node_name=node_name),
        args,
        executor=_executor,
        refused=(ValueError, ParameterException),
        refusal_text=lambda exc: f"[ERROR] {node_name}: refused configuration: {exc}",
    )


def main_pde(args=None) -> int:
    return main(args, "pde", "pde_controller")


def main_pid(args=None) -> int:
    return main(args, "pid", "pid_controller")


if __name__ == "__main__":
    sys.exit(main())
