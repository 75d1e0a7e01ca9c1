"""The rig process: the drivers and the controller in one loop, as ros2_control's controller
manager runs its hardware and its controllers (read, update, write, each cycle).

``rig_controller`` is the controller node (controller_node.py: the same law, parameters,
lifecycle, services and diagnostics) whose loop thread reads the CAN sensors and the tracker
stream itself and writes the valve itself (flexarm_driver.rig_hardware: the three driver nodes'
checks, from their cores, on one CAN connection). No sample and no command crosses a process
or DDS. For the recorder, the planner and the tools it publishes what the driver nodes publish
(/joint_states, /tip_deflection, /tip_position, /torque_command), every ``state_decimation``-th
sample, after the cycle's command is out. It replaces can_sensors + tracker_bridge +
valve_output + pde_controller (graphs ``rig_process``, ``sim_rig_process``); the separate
processes stay available (``rig``, ``sim_full``).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import sys
import time
from dataclasses import dataclass

from geometry_msgs.msg import PointStamped
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool

from flexarm_driver.hardware import load_hardware
from flexarm_driver.rig_hardware import RigHardware, RigHardwareConfig, RigSamples, load_driver_settings
from flexarm_node import topics
from flexarm_node.config_params import BoundConfig, param
from flexarm_node.diagnostics import Diagnostics
from flexarm_node.loop import ControlLoop, SamplePhase
from flexarm_node.node_support import E_STOP_QOS, LogThrottle, PeriodicThread, SourceWatch
from flexarm_node.realtime import make_other_threads_realtime
from flexarm_node.safe_state_log import log_lines

from . import controller_node, messages
from .config import ControllerNodeConfig
from .controller_node import ControllerNode
from .core import ControllerConfig
from .timing import LoopHealth

SAME_CLOCK_S = 0.1  # a sample stamped this close before the read is on the node's clock: its age counts


@dataclass(frozen=True)
class RigNodeConfig:
    """The rig process's own parameters, beside the controller's. The drivers' settings have one
    home, their parameter file, read as the driver nodes read it."""

    drivers_files: list = param(
        description="the drivers' parameter files, later ones win (the bus, the sensor checks, the tracker, "
        "the valve; sections /**, can_sensors, tracker_bridge, valve_output), each a path or "
        "<package>/<path>",
        default_factory=lambda: ["flexarm_driver/config/driver.yaml"],
        read_only=True,
    )
    state_decimation: int = param(
        1,
        "publish every n-th sample of /joint_states, /tip_deflection, /tip_position and every n-th "
        "/torque_command (the recorder's and the planner's copy; the loop uses every sample)",
        range=(1, 1000),
        read_only=True,
    )
    loop_phase_step: float = param(
        0.0,
        "loop_mode thread: lock the loop's deadlines on to the encoder's frames (flexarm_node.loop.SamplePhase: "
        "they creep 1 us a cycle earlier, and a cycle that finds no new frame moves them this much later), so "
        "a cycle starts just after a frame came; 0: free-running deadlines, a cycle reads a frame up to a "
        "period after it came",
        "s",
        name="loop.phase_step",
        range=(0.0, 5e-4),
        read_only=True,
    )


#: the config dataclasses this node's parameters come from (flexarm_bringup.param_types reads them)
PARAMETER_CONFIGS = (ControllerConfig, ControllerNodeConfig, RigNodeConfig, RigHardwareConfig)

#: the hardware parts, each a DiagnosticStatus of its own ("rig_controller: can_sensors", ...)
_PARTS = ("can_sensors", "tracker", "valve")


def _stamp(header, ns: int) -> None:
    header.stamp.sec, header.stamp.nanosec = divmod(int(ns), 1_000_000_000)


class RigControllerNode(ControllerNode):
    def __init__(self, law_default: str = "pde", node_name: str = "rig_controller", **kwargs):
        # Its samples come from its own hardware read; on the graph it is their publisher.
        own = dataclasses.replace(
            ControllerNodeConfig(), sources_joint_states=[node_name], sources_tip_deflection=[node_name]
        )
        super().__init__(law_default, node_name, node_defaults=own, **kwargs)

    # ---------------------------------------------------------------- the hardware in the loop
    def _open_io(self) -> None:
        self.rig = BoundConfig(self, RigNodeConfig())
        cfg = self.rig.config
        # The drivers' file gives the defaults; parameters (e.g. the launcher's ports) override them.
        self.hw_params = BoundConfig(self, load_driver_settings(cfg.drivers_files), on_change=self._on_hw_config)
        hw_cfg = self.hw_params.config
        valve = hw_cfg.valve
        if (valve.mode == "hydraulic") != (self.config.actuation == "hydraulic"):
            raise ValueError(f"valve.mode {valve.mode!r} does not match actuation {self.config.actuation!r}")
        self._e_stop_watch = SourceWatch(self, {topics.E_STOP.name: valve.sources_e_stop}, topics.types(topics.E_STOP))
        self.hw = RigHardware(
            load_hardware(self.node_config.hardware_file),
            hw_cfg,
            self._e_stop_watch,
            clock_ns=lambda: self.get_clock().now().nanoseconds,
        )
        self.pub_js = self.create_publisher(JointState, topics.JOINT_STATES.name, 100)
        self.pub_def = self.create_publisher(JointState, topics.TIP_DEFLECTION.name, 100)
        self.pub_pos = self.create_publisher(PointStamped, topics.TIP_POSITION.name, 100)
        self.pub_tau = self.create_publisher(JointState, topics.TORQUE_COMMAND.name, 10)
        self.pub_valve = None
        self.create_subscription(Bool, topics.E_STOP.name, lambda m: self.hw.e_stop(bool(m.data)), E_STOP_QOS)
        self._batch = RigSamples()
        self._n = dict.fromkeys(("joint", "tip", "pos"), 0)
        self._throttle = LogThrottle(5.0)
        self._joint_name, self._frame_id = valve.joint_name, hw_cfg.tracker.frame_id
        where = f"{hw_cfg.can.interface}:{hw_cfg.can.channel}"
        self.hw_diag = {
            part: Diagnostics(self, f"{self.get_name()}: {part}", where, self.node_config.diagnostics_period)
            for part in _PARTS
        }
        self._n_checks = 0
        self._checker = PeriodicThread(self, hw_cfg.check_period, self._check, "rig-check")
        self._checker.start()
        self.phase = None
        if self.loop.mode == "thread" and cfg.loop_phase_step > 0:
            self.phase = SamplePhase(step=cfg.loop_phase_step)
            self.loop = ControlLoop(self, self._cycle, *self._loop_args, phase=self.phase)
        if self.loop.mode == "sensor":
            # Clocked by the sensor frames: the loop thread waits on the bus itself, one cycle per
            # arrival (lock-step; in real time, the encoder's 1 kHz is the clock, as a SYNC).
            self.loop = ControlLoop(
                self, self._cycle, *self._loop_args, wait_for_sample=lambda timeout: self.hw.wait_for_sample(timeout)
            )
            if not self.get_parameter("use_sim_time").value:  # a wall-clock rate to hold after all
                self.health = LoopHealth(self.config.dt, self._values["loop.max_late_fraction"])

    def _on_hw_config(self, cfg) -> None:
        self.hw.configure(cfg)

    def open_hardware(self) -> None:
        self.hw.open()

    def close_hardware(self) -> None:
        self.hw.close()

    def on_active_changed(self, active: bool) -> None:
        self.hw.set_active(active)
        super().on_active_changed(active)

    def _read_inputs(self, t0: float) -> None:
        now_ns = self.get_clock().now().nanoseconds
        self._batch = batch = self.hw.read(now_ns, time.monotonic())
        if self.phase is not None:
            self.phase.note(bool(batch.joints))
        for s in batch.joints:
            stamp = s.stamp_ns * 1e-9
            if self.guard.joint_ok(stamp, s.theta, s.theta_dot):
                # Received when sampled (the wire and the wait for this read count as latency).
                age = (now_ns - s.stamp_ns) * 1e-9
                self.samples.put_joint(
                    s.theta, s.theta_dot, s.effort, t0 - age if 0 <= age < SAME_CLOCK_S else t0, stamp
                )
        for d in batch.deflections:
            joint = self.samples.joint
            stamp = d.stamp_ns * 1e-9
            if self.guard.tip_ok(stamp, joint[4] if joint is not None else None) and math.isfinite(d.omega):
                self.samples.put_tip(d.omega, t0, stamp)

    def _send(self, tau: float | None, valve: float, ros_now: float) -> float:
        now_ns = self.get_clock().now().nanoseconds
        if self.config.actuation == "hydraulic":
            self.hw.write(now_ns, valve)
        elif tau is not None:
            self.hw.write(now_ns, tau)
        t_command = time.perf_counter()
        # The copies for the rest of the graph go out after the command.
        self._publish_states(self._batch)
        if tau is not None and self._every("tau"):
            self.loop.publish(self.pub_tau, messages.torque_command(ros_now, tau))
        return t_command

    def _every(self, key: str) -> bool:
        n = self._n.get(key, 0)
        self._n[key] = n + 1
        return n % self.rig.config.state_decimation == 0

    def _publish_states(self, batch: RigSamples) -> None:
        name = self._joint_name
        for s in batch.joints:
            if self._every("joint"):
                msg = JointState(name=[name], position=[s.theta], velocity=[s.theta_dot])
                msg.effort = [s.effort] if s.effort is not None else []
                _stamp(msg.header, s.stamp_ns)
                self.loop.publish(self.pub_js, msg)
        frame = self._frame_id
        for d in batch.deflections:
            if self._every("tip"):
                msg = JointState(name=["tip_deflection"], position=[d.omega])
                msg.velocity = [d.rate] if d.rate is not None else []
                msg.header.frame_id = frame
                _stamp(msg.header, d.stamp_ns)
                self.loop.publish(self.pub_def, msg)
        for p in batch.positions:
            if self._every("pos"):
                msg = PointStamped()
                msg.header.frame_id = frame
                _stamp(msg.header, p.stamp_ns)
                msg.point.x, msg.point.y, msg.point.z = p.x, p.y, p.z
                self.loop.publish(self.pub_pos, msg)

    # ---------------------------------------------------------------- checks and e-stop
    def _check(self) -> None:
        self.hw.check(self.get_clock().now().nanoseconds, time.monotonic())
        log = self.hw.take_log()
        log_lines(self.get_logger(), [(lvl, text) for lvl, text, key in log if not key or self._throttle(key)])
        self._n_checks += 1
        other = self.node_config.realtime.other_threads_priority
        if self._n_checks % 1000 == 0 and other and self.active:
            make_other_threads_realtime(other)  # threads started since the loop's start
        if self._n_checks % 10:
            return  # /diagnostics from the parts at a tenth of the check rate (a change is said within 50 ms)
        for part, st in self.hw.status().items():
            d = self.hw_diag[part]
            d.counters, d.values = st.get("counters", {}), st.get("values", {})
            d.set(st["level"], st["message"])

    def _core_acknowledge_e_stop(self):
        why = super()._core_acknowledge_e_stop()
        if why:
            return why
        ok, text = self.hw.acknowledge_e_stop()
        return "" if ok else f"valve: {text}"

    def close(self) -> None:
        self._checker.stop()
        super().close()
        self.hw.close()


main = functools.partial(controller_node.main, law="pde", node_name="rig_controller", node_class=RigControllerNode)
main_pid = functools.partial(
    controller_node.main, law="pid", node_name="rig_pid_controller", node_class=RigControllerNode
)


if __name__ == "__main__":
    sys.exit(main())
