"""``ros2 run flexarm_planner sac_planner``: the 10 Hz motion planner node.

Subscribes ``/joint_states`` (θ, θ̇), ``/tip_deflection`` (ω(L), ω̇(L)),
``/torque_command`` (τ: sensor_msgs/JointState, joint ``theta``, effort[0]) and
``/target_angle`` (θ_T [rad]); publishes
``/desired_trajectory`` (θ_d, θ̇_d, θ̈_d over the next interval plus look-ahead,
stamped on the plan's own time base; joint ``theta``) at ``rate_hz`` and ``/diagnostics`` at 1 Hz (and at once on a
refusal or a fault). Parameter ``planner``: ``sac`` (the exported ONNX policy,
onnxruntime with torch as fallback), ``cpt``, ``zv`` or ``zvd``. The logic
lives in :class:`flexarm_planner.planner_core.PlannerCore`.
"""

from __future__ import annotations

import math
from pathlib import Path

from builtin_interfaces.msg import Duration
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import SetParametersResult
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from flexarm_node import topics
from flexarm_node.config_params import declare, from_parameters
from flexarm_node.node_support import PolledSubscription, SourceWatch, changed_foreign_publishers
from flexarm_node.run import run_node

from .config import PlannerConfig
from .planner_core import ERROR, OK, WARN, PlannerCore, sample_time
from .planners import PlannerError
from .policy import PolicyLoadError

NODE_NAME = "sac_planner"
INPUT_TYPES = topics.types(topics.JOINT_STATES, topics.TIP_DEFLECTION, topics.TORQUE_COMMAND, topics.TARGET_ANGLE)
MEASURED = topics.types(topics.JOINT_STATES, topics.TIP_DEFLECTION, topics.TORQUE_COMMAND)
CORE_SETTINGS = ("stale_timeout_s", "rate_hz", "n_points", "theta_dot_max_deg_s", "shaper_mode", "plan_lead_s")


def _validate(name: str, value) -> str | None:
    """Reason to refuse a parameter value, or None (the checks are PlannerConfig's fields')."""
    try:
        from_parameters(PlannerConfig(), {name: value})
    except ValueError as exc:
        return str(exc)
    return None


def _stamp_s(msg) -> float:
    return msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec


class SacPlannerNode(Node):
    """Planner node: one planner (by parameter) behind one interface."""

    def __init__(self) -> None:
        super().__init__(NODE_NAME)
        # Parameters, ranges and defaults: PlannerConfig's fields (no table here).
        values = declare(self, PlannerConfig())
        try:
            self.planner_config = from_parameters(PlannerConfig(), values).validate()
        except ValueError as exc:
            raise ValueError(f"parameter refused at start: {exc}") from None
        self.add_on_set_parameters_callback(self._on_set_parameters)

        from flexarm_model import load_params

        self.arm_params = load_params(values["params_file"] or None)
        self.rate_hz = float(values["rate_hz"])
        self.policy = None
        self.backend = "-"
        self._policy_args = (values["policy_path"], values["backend"])
        self.core = self._make_core(values["planner"], values)

        qos_sensor = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT, history=HistoryPolicy.KEEP_LAST)
        qos_cmd = QoSProfile(
            depth=10,
            reliability=ReliabilityPolicy.RELIABLE,
            history=HistoryPolicy.KEEP_LAST,
            durability=DurabilityPolicy.VOLATILE,
        )
        # Sensors: best effort accepts both reliable and best-effort publishers.
        self.tick_source = values["tick_source"]
        # On the timer the 1 kHz inputs are read at each tick (the newest joint state and
        # command, every tip sample since the last): the node wakes 10 times a second, not
        # 3000 (flexarm_node.node_support.PolledSubscription). Ticking on the sensor, the
        # joint states come by callback.
        self._polled: list[tuple[PolledSubscription, object]] = []
        inputs = (
            (topics.JOINT_STATES.name, self._on_joint_states, 1),
            (topics.TIP_DEFLECTION.name, self._on_tip, 20),
            (topics.TORQUE_COMMAND.name, self._on_torque, 1),
        )
        for topic, handler, depth in inputs:
            if self.tick_source == "sensor" and topic == topics.JOINT_STATES.name:
                self.create_subscription(JointState, topic, handler, qos_sensor)
            else:
                qos = QoSProfile(
                    depth=depth, reliability=ReliabilityPolicy.BEST_EFFORT, history=HistoryPolicy.KEEP_LAST
                )
                self._polled.append((PolledSubscription(self, JointState, topic, qos), handler))
        self.create_subscription(Float64, topics.TARGET_ANGLE.name, self._on_target, qos_cmd)
        self.pub_traj = self.create_publisher(JointTrajectory, topics.DESIRED_TRAJECTORY.name, qos_cmd)
        self.pub_diag = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS.name, 10)
        self.last = None
        self._tick_index = None  # sensor ticks: index of the last period ticked
        if self.tick_source == "timer":
            self.create_timer(1.0 / self.rate_hz, self._tick)
        self.create_timer(1.0, self._publish_diagnostics)
        # A wrong-type publisher on an input never matches in DDS: look for one on the graph. A
        # second publisher of the right type does match: while one is there no move starts.
        self.foreign: list[str] = []
        sources = {t: values[f"sources.{t.strip('/')}"] for t in MEASURED}
        self.sources = SourceWatch(self, sources, MEASURED, consequence="no move starts while it is there")
        self.create_timer(1.0, self._check_foreign_publishers)
        self.get_logger().info(f"planner '{self.core.kind}' at {self.rate_hz:g} Hz (policy backend: {self.backend})")

    def destroy_node(self):
        PolledSubscription.destroy(self)
        return super().destroy_node()

    # -------------------------------------------------------------- set-up
    def _load_policy(self):
        if self.policy is None:
            from .policy import default_policy_stem, load_policy

            path, backend = self._policy_args
            stem = Path(path) if path else default_policy_stem()
            self.policy = load_policy(stem, backend)
            self.backend = self.policy.backend
        return self.policy

    def _make_core(self, kind: str, values: dict) -> PlannerCore:
        policy = self._load_policy() if kind == "sac" else None
        return PlannerCore(
            kind,
            params=self.arm_params,
            policy=policy,
            stale_timeout_s=float(values["stale_timeout_s"]),
            dt_s=1.0 / float(values["rate_hz"]),
            n_points=int(values["n_points"]),
            theta_dot_max_rad_s=math.radians(float(values["theta_dot_max_deg_s"])),
            shaper_mode=values["shaper_mode"],
            plan_lead_s=float(values["plan_lead_s"]),
        )

    def _on_set_parameters(self, params) -> SetParametersResult:
        for prm in params:
            reason = _validate(prm.name, prm.value)
            if reason:
                return SetParametersResult(successful=False, reason=reason)
            if prm.name == "planner" and prm.value != self.core.kind:
                if prm.value == "sac" and abs(self.rate_hz - 10.0) > 1e-9:
                    return SetParametersResult(successful=False, reason="planner 'sac' needs rate_hz = 10")
                if self.core.status()["moving"]:
                    return SetParametersResult(successful=False, reason="planner cannot change while a move is running")
                try:
                    new = self._make_core(prm.value, {n: self.get_parameter(n).value for n in CORE_SETTINGS})
                except Exception as exc:  # a missing policy must refuse the change, not kill the node
                    return SetParametersResult(successful=False, reason=f"cannot switch to {prm.value}: {exc}")
                new.take_over(self.core)
                self.core = new
                self.get_logger().info(f"planner switched to '{prm.value}'")
            if prm.name == "stale_timeout_s":
                self.core.configure(stale_timeout_s=float(prm.value))
        return SetParametersResult(successful=True)

    # -------------------------------------------------------------- inputs
    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _on_joint_states(self, msg: JointState) -> None:
        try:
            i = list(msg.name).index("theta") if msg.name else 0
            theta = msg.position[i]
            theta_dot = msg.velocity[i] if len(msg.velocity) > i else math.nan
            effort = msg.effort[i] if len(msg.effort) > i else math.nan
        except (ValueError, IndexError):
            self.core.count_dropped("joint_states")
            return
        stamp = _stamp_s(msg)
        self.core.on_joint_state(theta, theta_dot, effort, sample_time(stamp, self._now()))
        if self.tick_source == "sensor":
            k = math.floor(stamp * self.rate_hz + 1e-6)
            if self._tick_index is None or k > self._tick_index:
                self._tick_index = k
                self._tick(stamp)

    def _on_tip(self, msg: JointState) -> None:
        if not msg.position:
            self.core.count_dropped("tip_deflection")
            return
        rate = msg.velocity[0] if msg.velocity else None
        self.core.on_tip_deflection(msg.position[0], rate, sample_time(_stamp_s(msg), self._now()))

    def _on_torque(self, msg: JointState) -> None:
        # The controller's command: name ['theta'], effort [tau], stamped with its cycle time.
        if list(msg.name) != ["theta"] or len(msg.effort) != 1:
            self.core.count_dropped("torque_command")
            return
        self.core.on_torque(msg.effort[0], sample_time(_stamp_s(msg), self._now()))

    def _on_target(self, msg: Float64) -> None:
        ok, text = self.core.request_target(msg.data, self._now())
        if ok:
            self.get_logger().info(text)
        else:
            self.get_logger().error(text)
            self._publish_diagnostics(ERROR, text)

    # ---------------------------------------------------------------- tick
    def _tick(self, now: float | None = None) -> None:
        for polled, handler in self._polled:
            for msg in polled.take_all():
                handler(msg)
        res = self.core.tick(self._now() if now is None else now)
        if res.level == ERROR and (self.last is None or self.last.message != res.message):
            self.get_logger().error(res.message)
            self._publish_diagnostics(ERROR, res.message)
        self.last = res
        if res.segment is None:
            return
        msg = JointTrajectory()
        # The plan's own time base (docs/CONTRACTS.md): knots at stamp + time_from_start.
        ns = int(round(res.stamp_s * 1e9))
        msg.header.stamp.sec, msg.header.stamp.nanosec = ns // 1_000_000_000, ns % 1_000_000_000
        msg.header.frame_id = "base_link"
        msg.joint_names = ["theta"]
        seg = res.segment
        for k in range(seg.t.size):
            pt = JointTrajectoryPoint()
            pt.positions = [float(seg.theta_d[k])]
            pt.velocities = [float(seg.theta_d_dot[k])]
            pt.accelerations = [float(seg.theta_d_ddot[k])]
            ns = int(round(float(seg.t[k]) * 1e9))
            pt.time_from_start = Duration(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
            msg.points.append(pt)
        self.pub_traj.publish(msg)

    def _check_foreign_publishers(self) -> None:
        found = changed_foreign_publishers(self, INPUT_TYPES, self.foreign)
        if found is not None:
            self.foreign = found
            if found:
                self._publish_diagnostics(WARN, "wrong-type publisher(s): " + "; ".join(found))
        self.sources.refresh()
        second = "; ".join(self.sources.confirmed)
        if second != self.core.second_sources:
            self.core.configure(second_sources=second)
            self._publish_diagnostics(WARN if second else None, f"second source(s): {second}" if second else None)

    def _publish_diagnostics(self, level: int | None = None, message: str | None = None) -> None:
        st = DiagnosticStatus(name=f"{self.get_name()}: planner", hardware_id="flexarm")
        res, cs = self.last, self.core.status()
        lvl = level if level is not None else (res.level if res else WARN)
        text = message or (res.message if res else "starting")
        for what, lines in (
            ("wrong-type publisher(s)", "; ".join(self.foreign)),
            ("second source(s)", cs["second_sources"]),
        ):
            if lines and message is None:
                lvl, text = max(lvl, WARN), f"{text}; {what}: {lines}"
        st.level = bytes([{OK: 0, WARN: 1, ERROR: 2}[lvl]])
        st.message = text
        kv = {
            "planner": cs["planner"],
            "backend": self.backend,
            "state": res.state if res else "starting",
            "theta_T_deg": f"{math.degrees(cs['theta_T']):.3f}",
            "theta_d_deg": f"{math.degrees(cs['theta_d']):.3f}",
            "last_refusal": cs["last_refusal"] or "-",
            "dropped_inputs": ", ".join(f"{k}={v}" for k, v in cs["dropped"].items()) or "0",
            "step_latency_p50_us": f"{cs['step_latency_p50_us']:.1f}",
            "step_latency_p99_us": f"{cs['step_latency_p99_us']:.1f}",
            "foreign_publishers": "; ".join(self.foreign) or "none",
            "second_sources": cs["second_sources"] or "none",
        }
        st.values = [KeyValue(key=k, value=str(v)) for k, v in kv.items()]
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        arr.status = [st]
        self.pub_diag.publish(arr)


def main(args=None) -> int:
    return run_node(
        SacPlannerNode,
        args,
        refused=(ValueError, ParameterException, PlannerError, PolicyLoadError),
        refusal_text=lambda exc: f"{NODE_NAME}: {exc}",
    )


if __name__ == "__main__":
    raise SystemExit(main())
