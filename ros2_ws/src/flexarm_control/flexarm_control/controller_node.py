"""The 1 kHz controller node (PDE law or PID baseline), a thin shell over ControllerCore.

Subscribes ``/joint_states`` (theta, theta_dot, effort = load-cell torque), ``/tip_deflection`` (w(L)),
``/desired_trajectory``, ``/e_stop``; publishes ``/torque_command``, ``/valve_command`` (hydraulic),
``/control/estimate``, ``/control/reference`` (messages.py) and ``/diagnostics`` (status.py). The loop
is flexarm_node.loop's, the input supervision input_guard.py's. Staleness is judged on the monotonic
clock (a dead peer is caught even when sim time stops); trajectories use ROS time."""

from __future__ import annotations

import functools
import sys
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import SetParametersResult
from rclpy.exceptions import ParameterException
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Float64
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory

from flexarm_driver.hardware import load_hardware
from flexarm_model.params import load_params
from flexarm_node import topics
from flexarm_node.config_params import declare
from flexarm_node.loop import ControlLoop
from flexarm_node.managed import ManagedNode
from flexarm_node.node_support import E_STOP_QOS
from flexarm_node.run import run_node

from . import messages
from .config import ControllerNodeConfig, defaults, split_parameters
from .core import ControllerConfig, ControllerCore
from .input_guard import INPUT_TYPES, InputGuard, LatestSamples
from .status import StateReport, TrajectoryWatch, controller_status, startup_line
from .timing import LoopHealth, TimingStats

__all__ = ["INPUT_TYPES", "ControllerNode", "main", "main_pde", "main_pid"]

#: the config dataclasses this node's parameters come from (flexarm_bringup.param_types reads them)
PARAMETER_CONFIGS = (ControllerConfig, ControllerNodeConfig)


class ControllerNode(ManagedNode):
    """Lifecycle (flexarm_node.managed): the loop runs while active; inactive, no command
    goes out and the valve driver's watchdog takes the valve to its safe state."""

    def __init__(self, law_default: str = "pde", node_name: str = "pde_controller", node_defaults=None, **kwargs):
        super().__init__(node_name, **kwargs)
        self._law = law_default
        core0, node0 = defaults(law_default)
        node0 = node_defaults or node0  # a subclass's own defaults (rig_node.py: its own sources)
        v = self._values = {**declare(self, core0), **declare(self, node0)}
        # An invalid start-up configuration raises ValueError with the reason (main() exits 2).
        self.config, self.node_config = split_parameters(v, law_default)
        self.executor_kind = self.node_config.executor  # read-only: run_node spins this executor
        self.arm_params = load_params(self.node_config.arm_params_file or None)
        self.config = self.config.validate(self.arm_params)
        linkage = load_hardware(self.node_config.hardware_file).linkage
        self.core = ControllerCore(self.arm_params, self.config, linkage)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self._lock = threading.Lock()
        # The whole-run samples only when a report will be written (they cost ~80 MB per 10 min).
        self.timing = TimingStats(self.config.dt, keep_run=bool(v.get("timing_report")))
        self.timing.count("late_cycles", 0)  # on /diagnostics from the start, 0 until seen
        self.samples = LatestSamples(self.timing)  # below: in sensor mode no rate to hold (late bound 1)
        self.health = LoopHealth(self.config.dt, 1.0 if v["loop_mode"] == "sensor" else v["loop.max_late_fraction"])
        self.report, self._last_out, self._aux_count = StateReport(), None, 0
        self.trajectory = TrajectoryWatch(v["trajectory_warn_timeout"])
        say_now = lambda: self.loop.defer(self._publish_diagnostics)  # noqa: E731 - off the loop thread
        self.guard = InputGuard(self, v, self.arm_params, self.config.limits, self.timing, say_now)
        watchdog_period = lambda: 0.5 * self.config.limits.joint_timeout  # noqa: E731 - limits change at run time
        self._loop_args = (self.config.dt, v["loop_mode"], self.timing, watchdog_period, self.node_config.realtime)
        self.loop = ControlLoop(self, self._cycle, *self._loop_args)

        self._open_io()
        self.pub_est = self.create_publisher(JointState, "/control/estimate", 10)
        self.pub_ref = self.create_publisher(JointTrajectory, "/control/reference", 10)
        self.pub_diag = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS.name, 10)
        plan_qos = topics.reader_qos(topics.DESIRED_TRAJECTORY, 10)
        self.create_subscription(JointTrajectory, topics.DESIRED_TRAJECTORY.name, self._on_trajectory, plan_qos)
        self.create_subscription(Bool, topics.E_STOP.name, lambda m: self.guard.on_e_stop(bool(m.data)), E_STOP_QOS)
        self.create_service(Trigger, "~/reset", self._on_reset)
        self.create_service(Trigger, "~/acknowledge_e_stop", self._on_ack_e_stop)
        self.create_timer(0.2, self.guard.refresh)
        self.create_timer(v["diagnostics_period"], self._publish_diagnostics)
        self.create_timer(1.0, self.guard.check_wrong_type)
        self.get_logger().info(startup_line(node_name, self.config, self.arm_params, v["loop_mode"]))
        self.autostart()

    def on_active_changed(self, active: bool) -> None:
        if active:
            self.loop.start()
        else:
            self.loop.stop()
            self.get_logger().warning("inactive: no commands (the valve driver's watchdog takes the valve safe)")
        self._publish_diagnostics()

    def _open_io(self) -> None:
        """Sensor inputs and command output: the drivers' topics (rig_node.py: the hardware itself)."""
        self.pub_tau = self.create_publisher(JointState, topics.TORQUE_COMMAND.name, 10)
        hydraulic = self.config.actuation == "hydraulic"
        self.pub_valve = self.create_publisher(Float64, topics.VALVE_COMMAND.name, 10) if hydraulic else None
        for topic, take in ((topics.JOINT_STATES, self._on_joint_states), (topics.TIP_DEFLECTION, self.guard.take_tip)):
            qos = topics.reader_qos(topic, 5)
            self.loop.subscribe(JointState, topic.name, lambda m, f=take: f(m, self.samples), qos)

    def _read_inputs(self, t0: float) -> None:  # the loop takes the subscriptions before the cycle
        pass

    def _send(self, tau: float | None, valve: float, ros_now: float) -> float:  # returns when it left
        if self.pub_valve is not None:
            self.pub_valve.publish(Float64(data=float(valve)))
        if tau is not None:
            self.pub_tau.publish(messages.torque_command(ros_now, tau))
        return time.perf_counter()

    def _on_joint_states(self, msg: JointState, samples) -> None:
        if self.guard.take_joint(msg, samples):
            self.loop.wake()

    def _on_trajectory(self, msg: JointTrajectory) -> None:
        why = self.guard.trajectory_refusal()
        if why:  # the reference comes to rest at the last accepted plan's end
            return self._trajectory_refused(why)
        now = self._ros_now()
        try:
            times, pos, vel, acc = messages.parse_trajectory(msg)
        except ValueError as exc:
            return self._trajectory_refused(f"malformed /desired_trajectory: {exc}")
        stamp = messages.stamp_s(msg.header)
        with self._lock:
            err = self.core.set_trajectory(stamp if stamp > 0 else now, times, pos, vel, acc, now=now)
        if err:
            self._trajectory_refused(err)
        else:
            self.trajectory.accepted(now)

    def _trajectory_refused(self, why: str) -> None:
        self.timing.count("trajectories_refused")
        self.core.note_refused_trajectory(why)
        self.get_logger().warning(
            f"desired trajectory refused (previous reference kept): {why}", throttle_duration_sec=1
        )
        if self.trajectory.refused(why):  # said at once on /diagnostics too
            self._publish_diagnostics()

    def _on_ack_e_stop(self, request, response):
        response.success, response.message = self.guard.acknowledge_e_stop(self._core_acknowledge_e_stop)
        self.get_logger().warning(f"acknowledge_e_stop: {response.message}")
        self._publish_diagnostics()
        return response

    def _core_acknowledge_e_stop(self):
        with self._lock:
            return self.core.acknowledge_e_stop(self._ros_now())

    def _on_reset(self, request, response):
        self.core.request_reset()
        response.success, response.message = True, "reset requested: re-arms holding the measured angle"
        return response

    def _on_set_parameters(self, params) -> SetParametersResult:
        new = dict(self._values)
        new.update({p.name: p.value for p in params if p.name in new})
        try:
            cfg = split_parameters(new, self._law)[0].validate(self.arm_params)
            with self._lock:
                self.core.configure(cfg)  # gains, limits and loop tuning apply from the next cycle
                self.config = cfg
        except ValueError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        self._values = new
        return SetParametersResult(successful=True)

    def _ros_now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _cycle(self, scheduled: float | None = None) -> None:
        t0, ros_now = time.perf_counter(), self._ros_now()
        self._read_inputs(t0)
        joint, tip, joint_new, t_recv = self.samples.take(t0, ros_now)
        self.health.update(t0)
        try:
            with self._lock:
                out = self.core.step(ros_now, joint, tip, self.guard.e_stop, joint_new, self.health.fault())
        except Exception as exc:  # noqa: BLE001 - never leave the valve open on a bug
            self.get_logger().error(f"control cycle failed: {exc!r}", throttle_duration_sec=1.0)
            out = None
        self._publish(out, ros_now)
        latency = None if t_recv is None else self._t_command - t_recv  # to the command, not the copies after it
        self.timing.cycle(t0 if scheduled is None else scheduled, t0, time.perf_counter(), latency)
        if self.report.update(out, self.trajectory.update(ros_now), self.core.status, self.get_logger()):
            self.loop.defer(self._publish_diagnostics)

    def _publish(self, out, ros_now) -> None:
        tau, valve = self.core.command(out)
        self._last_out = out
        self._t_command = self._send(tau, valve, ros_now)
        if tau is None or out is None or not out.armed:
            return
        self._aux_count += 1
        if self._aux_count % self._values["aux_decimation"]:
            return
        stamp = self.get_clock().now().to_msg()
        if out.estimate is not None:
            self.loop.publish(self.pub_est, messages.estimate(stamp, out.estimate))
        self.loop.publish(self.pub_ref, messages.reference(stamp, out, tau))

    def _publish_diagnostics(self) -> None:
        st = controller_status(
            self.get_name(),
            None if self.active else self.lifecycle_state,
            self._last_out,
            self.report.failed,
            self.core.status(),
            {**self.timing.summary(), "loop_late_fraction": round(self.health.late_fraction, 4)},
            self.config,
            self.trajectory,
            self._ros_now(),
            self.guard,
        )
        arr = DiagnosticArray(status=[st])
        arr.header.stamp = self.get_clock().now().to_msg()
        self.pub_diag.publish(arr)
        self.timing.reset_window()

    def close(self) -> None:
        self.loop.stop()
        if self._values.get("timing_report"):
            self.timing.write_report(self._values["timing_report"])


def main(args=None, law: str = "pde", node_name: str = "pde_controller", node_class=None) -> int:
    return run_node(
        lambda: (node_class or ControllerNode)(law_default=law, node_name=node_name),
        args,
        refused=(ValueError, ParameterException),
        refusal_text=lambda exc: f"[ERROR] {node_name}: refused configuration: {exc}",
    )


main_pde = functools.partial(main, law="pde", node_name="pde_controller")
main_pid = functools.partial(main, law="pid", node_name="pid_controller")


if __name__ == "__main__":
    sys.exit(main())
