"""CAN sensors node: encoder + load cell -> /joint_states (theta, theta_dot, r(theta) F).

Run: ``ros2 run flexarm_driver can_sensors`` or ``python -m flexarm_driver.can_sensors``
(``--ros-args --params-file config/driver.yaml``). A managed node (flexarm_node.managed):
configure opens the bus, activate starts /joint_states; ``autostart:=true`` does both at start.

A thin shell over :class:`~flexarm_driver.can_sensors_core.CanSensorsCore` (what is checked,
refused and counted, and why): frames from the bus (flexarm_driver.can_io, its own thread)
go in, one JointState per accepted encoder frame (1 kHz on the rig) comes out, stamped with
the frame's timestamp (SocketCAN receive time on the rig; the plant's sample time in the
simulator) unless ``stamp_source`` is ``receive``; effort empty when the load cell is stale.
No valid encoder frame within ``stale_timeout``: nothing is published and /diagnostics
says ERROR at once. CAN ids, scaling and the linkage come from ``hardware_file``.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field

from rclpy.exceptions import ParameterException
from sensor_msgs.msg import JointState

from flexarm_node import topics
from flexarm_node.config_params import BoundConfig, executor_param, param
from flexarm_node.diagnostics import Diagnostics
from flexarm_node.managed import ManagedNode
from flexarm_node.node_support import LogThrottle, PeriodicThread
from flexarm_node.run import run_node, safe_publish
from flexarm_node.safe_state_log import log_lines

from . import can_io, common
from .can_io import CanLink
from .can_sensors_core import CanSensorsConfig, CanSensorsCore
from .hardware import load_hardware


@dataclass(frozen=True)
class CanSensorsNodeConfig:
    """Every parameter of the node: the bus, the hardware description, the node's own, the checks'."""

    executor: str = executor_param()
    can: common.CanBusConfig = field(default_factory=common.CanBusConfig)
    hardware_file: str = field(default="", metadata=common.HARDWARE_FILE_METADATA)
    joint_name: str = param("theta", "joint name in /joint_states", read_only=True)
    diagnostics_period: float = param(1.0, "period of /diagnostics", "s", range=(0.05, 60.0), read_only=True)
    check_period: float = param(0.005, "period of the stale-data check", "s", range=(1e-3, 1.0), read_only=True)
    checks: CanSensorsConfig = field(default_factory=CanSensorsConfig, metadata={"prefix": ""})


#: the config dataclasses this node's parameters come from (flexarm_bringup.param_types reads them)
PARAMETER_CONFIGS = (CanSensorsNodeConfig,)


class CanSensorsNode(ManagedNode):
    """Lifecycle (flexarm_node.managed): configure opens the bus, activate publishes."""

    def __init__(self, **kwargs):
        super().__init__("can_sensors", **kwargs)
        self.params = BoundConfig(self, CanSensorsNodeConfig(), on_change=self._on_config)
        self.executor_kind = self.params.config.executor  # read-only: run_node spins this executor
        cfg = self.params.config
        hardware = load_hardware(cfg.hardware_file)  # HardwareError (a ValueError): refused at start
        self._lock = threading.Lock()  # the bus thread, the check thread and parameter sets share the core
        self.core = CanSensorsCore(hardware, cfg.checks)
        self.joint_name = cfg.joint_name
        # Deep history: a slow reliable reader (a loaded bridge) must not lose samples.
        self.pub = self.create_publisher(JointState, topics.JOINT_STATES.name, 100)
        self.diag = Diagnostics(
            self, "flexarm_driver: can_sensors", f"{cfg.can.interface}:{cfg.can.channel}", cfg.diagnostics_period
        )
        self.link: CanLink | None = None
        self._throttle = LogThrottle(5.0)  # per-frame console lines: at most one per kind every 5 s
        # A thread, not an executor timer: 200 checks a second would be 200 executor wakes.
        self._checker = PeriodicThread(self, cfg.check_period, self._check, "can-sensors-check")
        self._show()
        w = hardware.wire
        self.get_logger().info(
            f"can_sensors on {cfg.can.interface}:{cfg.can.channel} "
            f"(encoder 0x{w.encoder_id:x}, load cell 0x{w.load_cell_id:x})"
        )
        self._checker.start()
        self.autostart()

    def _on_config(self, cfg: CanSensorsNodeConfig) -> str | None:
        with self._lock:
            self.core.configure(cfg.checks)
        return None

    def status(self) -> dict:
        """The core's status (level, message, counters, values): what /diagnostics shows."""
        with self._lock:
            return self.core.status()

    def _show(self) -> None:
        st = self.status()
        self.diag.counters, self.diag.values = st["counters"], st["values"]
        self.diag.set(st["level"], st["message"])  # published at once when it changed

    # --- lifecycle ------------------------------------------------------------------------
    def open_hardware(self) -> None:
        with self._lock:
            self.core.set_lifecycle(bus_open=True, active=self.active)
        self.link = CanLink(
            self.params.config.can,
            None,
            self._on_link,
            on_realtime=lambda res: log_lines(self.get_logger(), res.lines("CAN receive thread")),
            on_frames=self._on_frames,
        )

    def close_hardware(self) -> None:
        if self.link is not None:
            self.link.close()
        self.link = None
        with self._lock:
            self.core.set_lifecycle(bus_open=False, active=self.active)

    def on_active_changed(self, active: bool) -> None:
        with self._lock:
            self.core.set_lifecycle(bus_open=self.link is not None, active=active)

    def destroy_node(self):
        self._checker.stop()
        return super().destroy_node()

    def close(self) -> None:
        self._checker.stop()
        self.close_hardware()

    # --- bus thread -----------------------------------------------------------------------
    def _on_link(self, up: bool, reason: str) -> None:
        with self._lock:
            news = self.core.link_changed(up, reason)
        if news == "lost":  # the console says it once per loss, not at every retry
            self.get_logger().error(f"CAN link lost: {reason}; /joint_states withheld, reconnecting")
        elif news == "up":
            self.get_logger().info("CAN link up")
        self._show()

    def _on_frames(self, frames: list[tuple[int, bytes, float]]) -> None:
        now = self.get_clock().now().nanoseconds
        with self._lock:
            samples = self.core.update(now, frames)
            log = self.core.take_log()
        log_lines(self.get_logger(), [(lvl, text) for lvl, text, key in log if not key or self._throttle(key)])
        for s in samples:
            msg = JointState()
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(s.stamp_ns, 1_000_000_000)
            msg.name = [self.joint_name]
            msg.position = [s.theta]
            msg.velocity = [s.theta_dot]
            msg.effort = [s.effort] if s.effort is not None else []
            safe_publish(self, self.pub, msg)

    # --- check thread -------------------------------------------------------------------------
    def _check(self) -> None:
        now = self.get_clock().now().nanoseconds
        with self._lock:
            self.core.check(now, can_io.MALFORMED_TOKENS[0])
        self._show()


def main(args=None):
    return run_node(
        CanSensorsNode,
        args,
        refused=(ValueError, ParameterException),
    )


if __name__ == "__main__":
    raise SystemExit(main())
