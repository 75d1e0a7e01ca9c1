"""Valve output node: /valve_command (or /torque_command) -> CAN, with a watchdog.

Run: ``ros2 run flexarm_driver valve_output`` or ``python -m flexarm_driver.valve_output``.
A managed node (flexarm_node.managed): configure opens the bus (safe frames from then on),
activate forwards commands, deactivate is the safe state at once.

A thin shell over :class:`~flexarm_driver.valve_output_core.ValveOutputCore` (mode, gating,
safe state, watchdog, frames: its docstring says what and why). The node subscribes
/valve_command (std_msgs/Float64, spool in [-1, 1]) and /torque_command (sensor_msgs/JointState:
name ``[joint_name]``, effort ``[tau]`` [N m]), /e_stop (TRANSIENT_LOCAL: a late joiner sees the
latest state), serves ``~/acknowledge_e_stop`` (std_srvs/Trigger), runs the watchdog on a thread
of its own and watches the graph for the single-source rule: every publisher of the command
topic other than the configured controller (``sources.command``) is named (console ERROR,
/diagnostics WARN, key ``foreign_publishers``); rclpy 7.1 gives no publisher GID per message,
so the core follows the controller's stream by its publication sequence numbers. CAN ids and
scaling come from ``hardware_file``.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field

from rclpy.exceptions import ParameterException
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Float64
from std_srvs.srv import Trigger

from flexarm_node import realtime as rt
from flexarm_node import topics
from flexarm_node.config_params import BoundConfig, executor_param, param
from flexarm_node.diagnostics import Diagnostics
from flexarm_node.managed import ManagedNode
from flexarm_node.node_support import E_STOP_QOS, LogThrottle, PeriodicThread, SourceWatch, subscribe_with_info
from flexarm_node.run import make_executor, run_node
from flexarm_node.safe_state_log import log_lines

from . import common
from .can_io import CanLink
from .hardware import load_hardware
from .valve_output_core import E_STOP_TOPIC, ValveOutputConfig, ValveOutputCore

__all__ = ["E_STOP_QOS", "PARAMETER_CONFIGS", "ValveOutputNode", "ValveOutputNodeConfig", "main"]


@dataclass(frozen=True)
class ValveOutputNodeConfig:
    """Every parameter of the node: the bus, the hardware description, the node's own, the core's."""

    executor: str = executor_param()
    can: common.CanBusConfig = field(default_factory=common.CanBusConfig)
    hardware_file: str = field(default="", metadata=common.HARDWARE_FILE_METADATA)
    watchdog_period: float = param(0.002, "watchdog check / safe-frame period", "s", range=(5e-4, 1.0), read_only=True)
    diagnostics_period: float = param(1.0, "period of /diagnostics", "s", range=(0.05, 60.0), read_only=True)
    # The command path (subscription -> CAN frame) runs on the executor's thread: with the loop
    # and the plant under SCHED_FIFO and this thread not, commands reach the drive late in
    # bursts (docs/realtime.md).
    realtime: rt.RealtimeConfig = field(default_factory=rt.RealtimeConfig)
    sources_check_period: float = param(
        0.2,
        "graph check of the input topics' publishers",
        "s",
        name="sources.check_period",
        range=(0.01, 10.0),
        read_only=True,
    )
    valve: ValveOutputConfig = field(default_factory=ValveOutputConfig, metadata={"prefix": ""})


#: the config dataclasses this node's parameters come from (flexarm_bringup.param_types reads them)
PARAMETER_CONFIGS = (ValveOutputNodeConfig,)

_GRAPH_MIN_PERIOD_S = 0.05  # a refused burst does not turn into a graph query per message


class _GraphSources:
    """The core's view of the graph (valve_output_core.Sources) over a SourceWatch."""

    def __init__(self, node: ValveOutputNode, watch: SourceWatch):
        self._node, self._watch, self._t = node, watch, -1.0

    @property
    def foreign(self) -> list:
        return self._watch.foreign

    def may_lock(self, topic: str) -> bool:
        return self._watch.may_lock(topic)

    def present(self, topic: str) -> bool:
        return self._watch.present(topic)

    def refresh(self, force: bool = True) -> None:
        t = self._node.get_clock().now().nanoseconds * 1e-9
        if not force and t - self._t < _GRAPH_MIN_PERIOD_S:
            return
        self._t = t
        if self._watch.refresh():
            self._node.show(publish=True)  # a new foreign publisher is said at once


class ValveOutputNode(ManagedNode):
    """Lifecycle (flexarm_node.managed): configure opens the bus (safe frames from then on),
    activate forwards commands, deactivate is the safe state at once."""

    def __init__(self, **kwargs):
        super().__init__("valve_output", **kwargs)
        self.params = BoundConfig(self, ValveOutputNodeConfig(), on_change=self._on_config)
        cfg = self.params.config
        wire = load_hardware(cfg.hardware_file).wire  # HardwareError (a ValueError): refused at start
        self.diag = Diagnostics(
            self, "flexarm_driver: valve_output", f"{cfg.can.interface}:{cfg.can.channel}", cfg.diagnostics_period
        )
        v = cfg.valve
        hydraulic = v.mode == "hydraulic"
        watch = SourceWatch(
            self,
            {v.command_topic: v.sources_command, E_STOP_TOPIC: v.sources_e_stop},
            {
                v.command_topic: "std_msgs/msg/Float64" if hydraulic else "sensor_msgs/msg/JointState",
                E_STOP_TOPIC: "std_msgs/msg/Bool",
            },
        )
        self.sources = _GraphSources(self, watch)
        # Everything that decides what goes on the bus holds _state_lock (re-entrant: the graph
        # view publishes the status from inside a core call).
        self._state_lock = threading.RLock()
        self.link: CanLink | None = None
        self.core = ValveOutputCore(wire, v, self._send, self.sources)
        self._throttle = LogThrottle(1.0)  # per-message error lines: at most one a second per kind
        subscribe_with_info(
            self, Float64, topics.VALVE_COMMAND.name, self._on_valve, topics.reader_qos(topics.VALVE_COMMAND, 10)
        )
        subscribe_with_info(
            self, JointState, topics.TORQUE_COMMAND.name, self._on_torque, topics.reader_qos(topics.TORQUE_COMMAND, 10)
        )
        subscribe_with_info(self, Bool, topics.E_STOP.name, self._on_estop, E_STOP_QOS)
        self.create_service(Trigger, "~/acknowledge_e_stop", self._on_ack)
        # The watchdog on a thread of its own (wall clock): as an executor timer, each of its
        # 500 checks a second cost a whole rclpy executor wake, a quarter of a core.
        self._watchdog_thread = PeriodicThread(
            self, cfg.watchdog_period, self._watchdog, "valve-watchdog", lock=self._state_lock
        )
        self.create_timer(cfg.sources_check_period, self.sources.refresh)
        self.show()
        self.get_logger().info(f"valve_output in {v.mode} mode, timeout {v.command_timeout * 1e3:.0f} ms")
        self._watchdog_thread.start()
        self.autostart()

    def _on_config(self, cfg: ValveOutputNodeConfig) -> str | None:
        with self._state_lock:
            self.core.configure(cfg.valve)
        return None

    def _now(self) -> int:
        return self.get_clock().now().nanoseconds

    def _send(self, can_id: int, data: bytes) -> bool:
        return self.link is not None and self.link.send(can_id, data)

    def status(self) -> dict:
        """The core's status (level, message, counters, values): what /diagnostics shows."""
        with self._state_lock:
            return self.core.status()

    def show(self, publish: bool = False) -> None:
        """The core's status and console lines out (after every core call)."""
        with self._state_lock:
            st, log = self.core.status(), self.core.take_log()
            self.diag.counters, self.diag.values = st["counters"], st["values"]
            self.diag.set(st["level"], st["message"])  # published at once when it changed
        if publish:
            self.diag.publish()
        log_lines(self.get_logger(), [(lvl, text) for lvl, text, key in log if not key or self._throttle(key)])

    # --- lifecycle and bus ------------------------------------------------------------------
    def open_hardware(self) -> None:
        link = CanLink(
            self.params.config.can,
            None,
            self._on_link,
            on_realtime=lambda res: log_lines(self.get_logger(), res.lines("CAN receive thread")),
        )
        with self._state_lock:
            self.link = link
            self.core.set_bus(True)

    def close_hardware(self) -> None:
        with self._state_lock:
            link = self.link
            if link is None:
                return
            self.core.send_safe(3)  # leave the actuator safe on the way out
        link.close()  # not under the lock: it joins the receive thread, which may report to _on_link
        with self._state_lock:
            self.link = None
            self.core.set_bus(False)
        self.show()

    def on_active_changed(self, active: bool) -> None:
        with self._state_lock:
            self.core.set_active(active)
        self.show()

    def _on_link(self, up: bool, reason: str) -> None:
        with self._state_lock:
            self.core.link_changed(up, reason)
        self.show()

    def destroy_node(self):
        self._watchdog_thread.stop()
        return super().destroy_node()

    def close(self) -> None:
        self._watchdog_thread.stop()
        self.close_hardware()

    # --- inputs -------------------------------------------------------------------------------
    def _on_valve(self, msg: Float64, info) -> None:
        with self._state_lock:
            self.core.valve_command(self._now(), msg.data, _seq(info))
        self.show()

    def _on_torque(self, msg: JointState, info) -> None:
        with self._state_lock:
            self.core.torque_command(self._now(), list(msg.name), list(msg.effort), _seq(info))
        self.show()

    def _on_estop(self, msg: Bool, info) -> None:
        with self._state_lock:
            self.core.e_stop_message(bool(msg.data))
        self.show()

    def _on_ack(self, request, response):
        with self._state_lock:
            response.success, response.message = self.core.acknowledge_e_stop()
        self.show()
        self.get_logger().warning(f"acknowledge_e_stop: {response.message}")
        return response

    def _watchdog(self) -> None:  # under _state_lock (PeriodicThread)
        self.core.watchdog(self._now())
        self.show()


def _seq(info) -> int | None:
    return info.get("publication_sequence_number") if isinstance(info, dict) else None


def _executor(node: ValveOutputNode):
    # Called on the thread that then spins it: that thread takes the commands.
    log_lines(node.get_logger(), node.params.config.realtime.apply().lines("command thread"))
    return make_executor(node.params.config.executor, node.context)


def main(args=None):
    return run_node(ValveOutputNode, args, executor=_executor, refused=(ValueError, ParameterException))


if __name__ == "__main__":
    raise SystemExit(main())
