"""Valve output node: /valve_command (or /torque_command) -> CAN, with a watchdog.

Run: ``ros2 run flexarm_driver valve_output`` or ``python -m flexarm_driver.valve_output``.

``mode`` says which command the actuator takes: ``hydraulic`` forwards /valve_command
(a Float64 spool command in [-1, 1]) as the valve frame;
``torque`` forwards /torque_command (sensor_msgs/JointState: name ``[joint_name]``,
effort ``[tau]`` [N m], header.stamp the controller's cycle time) as the torque frame of
the simulator's ideal-torque drive (the paper's setting).  Each command is sent the moment it arrives.
A torque command that names another joint or has not exactly one effort value is
refused (``malformed_commands``, ``last_malformed_command`` on /diagnostics, a throttled
console ERROR) and counts as no command: the watchdog goes safe on its timeout.
Freshness stays the arrival time (the stamp is for analysis: sensor -> command latency).

Safe state (spool 0 with enable off: the 4WRPEH's centred, closed spool holds the
cylinder; torque 0 with the drive disabled) whenever

* no fresh command arrived within ``command_timeout`` (watchdog),
* /e_stop is true, from any publisher (latched: released only after the configured
  e-stop source (``sources.e_stop``) published false *and* ``~/acknowledge_e_stop``
  (std_srvs/Trigger) was called; then a fresh command is needed),
* a command is not finite (until the next finite one),
* the bus is down.

While safe, disabled frames go out every ``watchdog_period`` so the device sees an
explicit safe command, not just silence.  Every trip is said on /diagnostics at
once.  Commands beyond range are clipped to it and counted (WARN).

Single source (issue 12): commands are taken only from the configured controller
(``sources.command``, node names).  The graph names every other publisher of the
command topic (console ERROR, /diagnostics WARN, key ``foreign_publishers``);
per message, rclpy 7.1 gives no publisher GID, so the controller's stream is
followed by its DDS publication sequence numbers (flexarm_driver.plausibility.
StreamGate) and the other writer's messages are dropped and counted
(``ignored_commands``).  Two streams whose numbers interleave cannot be told
apart: safe state.  /e_stop is TRANSIENT_LOCAL (a late joiner sees the latest state).
"""

from __future__ import annotations

import math
import threading
import time

from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Float64
from std_srvs.srv import Trigger

from flexarm_node import topics
from flexarm_node.diagnostics import Diagnostics
from flexarm_node.managed import ManagedNode
from flexarm_node.node_support import E_STOP_QOS, LogThrottle, PeriodicThread, SourceWatch, subscribe_with_info
from flexarm_node.params import Param, declare_params
from flexarm_node.realtime import make_current_thread_realtime
from flexarm_node.run import EXECUTOR_PARAM, executor_from_param, run_node
from flexarm_node.safe_state_log import SafeStateLog, log_lines

from .can_io import CanLink
from .common import CAN_PARAMS, WIRE_PARAMS, wire_config
from .plausibility import StreamGate
from .wire import encode_torque, encode_valve

NODE_PARAMS = [
    EXECUTOR_PARAM,
    Param(
        "mode",
        "torque",
        "which command drives the actuator: hydraulic (/valve_command) or torque "
        "(/torque_command); must match the plant's actuator",
        choices=("hydraulic", "torque"),
        read_only=True,
    ),
    Param("command_timeout", 0.020, "no fresh command for this long [s] -> safe state", lo=1e-3, hi=10.0),
    Param("watchdog_period", 0.002, "watchdog check / safe-frame period [s]", lo=5e-4, hi=1.0, read_only=True),
    Param("max_torque", 5000.0, "|torque command| clip [N m]", lo=1.0, hi=1e5),
    Param(
        "joint_name", "theta", "joint a /torque_command must name (name == [joint_name], one effort)", read_only=True
    ),
    Param("diagnostics_period", 1.0, "period of /diagnostics [s]", lo=0.05, hi=60.0, read_only=True),
    # The command path (subscription -> CAN frame) runs on the executor's thread: with the loop
    # and the plant under SCHED_FIFO and this thread not, commands reach the drive late in
    # bursts (docs/realtime.md).
    Param(
        "realtime.priority",
        0,
        "SCHED_FIFO priority of the thread that takes the commands and sends them (the executor's; "
        "1-99; 0: SCHED_OTHER); refused with a WARN without CAP_SYS_NICE / an rtprio limit",
        lo=0,
        hi=99,
        read_only=True,
    ),
    # --- single source and e-stop (issue 12) ---
    Param(
        "sources.command",
        ["pde_controller", "pid_controller"],
        "node names allowed to publish the command topic (one publisher at a time)",
        read_only=True,
        check=lambda v: _names(v),
    ),
    Param(
        "sources.e_stop",
        ["e_stop"],
        "node names whose /e_stop false may release the e-stop",
        read_only=True,
        check=lambda v: _names(v),
    ),
    Param(
        "sources.check_period", 0.2, "graph check of the input topics' publishers [s]", lo=0.01, hi=10.0, read_only=True
    ),
    Param(
        "sources.sequence_window",
        200,
        "publication sequence numbers a command may run ahead of the last (lost messages)",
        lo=1,
        hi=100000,
        read_only=True,
    ),
]


def _names(v) -> str | None:
    if not (isinstance(v, (list, tuple)) and v and all(isinstance(x, str) and x for x in v)):
        return "must be a non-empty list of node names"
    return None


class ValveOutputNode(ManagedNode):
    """Lifecycle (flexarm_node.managed): configure opens the bus (safe frames from then on),
    activate forwards commands, deactivate is the safe state at once."""

    def __init__(self, **kwargs):
        super().__init__("valve_output", **kwargs)
        self.p = declare_params(self, CAN_PARAMS + WIRE_PARAMS + NODE_PARAMS)
        self.wire = wire_config(self.p)
        self.mode = self.p["mode"]
        self.diag = Diagnostics(
            self,
            "flexarm_driver: valve_output",
            f"{self.p['can.interface']}:{self.p['can.channel']}",
            self.p["diagnostics_period"],
        )
        self._lock = threading.Lock()
        self.counter = 0
        self.last_cmd_ns = None  # node-clock time of the last accepted command
        self.e_stop = False
        self.nonfinite = False
        self._malformed = ""  # why the last torque command was refused (until a good one)
        self.safe_reason = "no command yet"
        self.connected = False
        self.e_stop_released_by_source = False
        self.cmd_topic = "/valve_command" if self.mode == "hydraulic" else "/torque_command"
        self.watch = SourceWatch(
            self,
            {self.cmd_topic: self.p["sources.command"], "/e_stop": self.p["sources.e_stop"]},
            {
                self.cmd_topic: ("std_msgs/msg/Float64" if self.mode == "hydraulic" else "sensor_msgs/msg/JointState"),
                "/e_stop": "std_msgs/msg/Bool",
            },
        )
        self._watch_t = -1.0
        self._ignored_t = None  # node-clock time [s] of the last ignored command
        self.gate = StreamGate(self.p["sources.sequence_window"], relock_after=self.p["command_timeout"])
        self.diag.values["foreign_publishers"] = "none"
        for key in ("ignored_commands", "ignored_e_stop_releases", "malformed_commands"):
            self.diag.count(key, 0)
        self.link: CanLink | None = None
        subscribe_with_info(
            self, Float64, topics.VALVE_COMMAND.name, self._on_valve, topics.reader_qos(topics.VALVE_COMMAND, 10)
        )
        subscribe_with_info(
            self, JointState, topics.TORQUE_COMMAND.name, self._on_torque, topics.reader_qos(topics.TORQUE_COMMAND, 10)
        )
        subscribe_with_info(self, Bool, topics.E_STOP.name, self._on_estop, E_STOP_QOS)
        self.create_service(Trigger, "~/acknowledge_e_stop", self._on_ack)
        # The watchdog on a thread of its own (wall clock): as an executor timer, each of its
        # 500 checks a second cost a whole rclpy executor wake, a quarter of a core. Everything
        # that decides what goes on the bus holds _state_lock, so a check and a command never
        # interleave (a trip sent after the command that made it stale).
        self._throttle = LogThrottle(1.0)  # per-message error lines: at most one a second per kind
        self._state_lock = threading.RLock()
        self._watchdog_thread = PeriodicThread(
            self, self.p["watchdog_period"], self._watchdog, "valve-watchdog", lock=self._state_lock
        )
        self.create_timer(self.p["sources.check_period"], self._refresh_sources)
        self.diag.set("ERROR", "safe state: no command yet")
        # The console's account: each trip and recovery at once, a flapping watchdog summarised.
        self._safe_log = SafeStateLog(
            what="valve safe state",
            waiting="valve closed until the first command ({reasons})",
            live="valve live: forwarding the controller's commands",
            live_again="valve live again",
            transient="valve safe state: {reasons}",
            latched="VALVE SAFE STATE (released only by the e-stop's source and ~/acknowledge_e_stop): {reasons}",
        )
        self.get_logger().info(f"valve_output in {self.mode} mode, timeout {self.p['command_timeout'] * 1e3:.0f} ms")
        self._watchdog_thread.start()
        self.autostart()

    def open_hardware(self) -> None:
        self.link = CanLink(
            self.p,
            None,
            self._on_link,
            on_realtime=lambda res: log_lines(self.get_logger(), res.lines("CAN receive thread")),
        )

    def close_hardware(self) -> None:
        if self.link is None:
            return
        # Leave the actuator safe on the way out.
        for _ in range(3):
            self._send(0.0, enable=False)
        self.link.close()
        self.link, self.connected = None, False

    def on_active_changed(self, active: bool) -> None:
        with self._state_lock:
            self._on_active_changed(active)

    def _on_active_changed(self, active: bool) -> None:
        if active:
            self.last_cmd_ns = None  # forwarding starts with a command that comes after the activation
            self.safe_reason = "activated, waiting for a command"
            self.diag.set("ERROR", f"safe state: {self.safe_reason}")
        else:
            self._trip("inactive (lifecycle)")

    def destroy_node(self):
        self._watchdog_thread.stop()
        return super().destroy_node()

    def close(self) -> None:
        self._watchdog_thread.stop()
        with self._state_lock:
            self.close_hardware()

    def _on_link(self, up: bool, reason: str) -> None:
        with self._state_lock:
            self.connected = up
            if not up:
                self.diag.count("bus_errors")
                self._trip(f"CAN {reason}")

    # --- frames ----------------------------------------------------------------------------
    def _send(self, value: float, enable: bool) -> bool:
        with self._lock:
            self.counter = (self.counter + 1) & 0x0F
            c = self.counter
        if self.mode == "hydraulic":
            data, cid = encode_valve(value if enable else 0.0, c, enable, self.wire), self.wire.valve_id
        else:
            data, cid = encode_torque(value if enable else 0.0, c, enable, self.wire), self.wire.torque_id
        ok = self.link is not None and self.link.send(cid, data)
        self.diag.count("frames_sent" if ok else "frames_failed")
        return ok

    def _trip(self, reason: str) -> None:
        first = self.safe_reason is None
        self.safe_reason = reason
        if first:
            self.diag.count("trips")
            self._say(False, reason)
        self.diag.set("ERROR", f"safe state: {reason}")
        self._send(0.0, enable=False)

    # --- commands ----------------------------------------------------------------------------
    def _command(self, value: float, limit: float, unit: str) -> None:
        if not math.isfinite(value):
            self.diag.count("nonfinite_commands")
            self.nonfinite = True
            self._trip(f"non-finite command {value!r}")
            return
        self.nonfinite = False
        if abs(value) > limit:
            self.diag.count("clipped_commands")
            value = math.copysign(limit, value)
        if self.e_stop:
            self._trip(self._e_stop_reason())
            return
        if not self.active:
            self._trip("inactive (lifecycle)")
            return
        self.last_cmd_ns = self.get_clock().now().nanoseconds
        if not self.connected:
            self._trip("CAN bus down")
            return
        if self._send(value, enable=True):
            if self.safe_reason is not None:
                self.safe_reason = None
                self._say(True)
            self.diag.values["last_command"] = f"{value:.6g} {unit}"
            self._forwarding_status()

    # --- single source -------------------------------------------------------------------------
    def _refresh_sources(self, force: bool = True) -> None:
        t = self.get_clock().now().nanoseconds * 1e-9
        if not force and t - self._watch_t < 0.05:
            return  # a refused burst does not turn into a graph query per message
        self._watch_t = t
        if self.watch.refresh():
            self.diag.values["foreign_publishers"] = "; ".join(self.watch.foreign) or "none"
            self.diag.publish()

    def _forwarding_status(self) -> None:
        if self.safe_reason is not None:
            return
        now = self.get_clock().now().nanoseconds * 1e-9
        if self.watch.foreign or (self._ignored_t is not None and now - self._ignored_t < 1.0):
            self.diag.set(
                "WARN", f"forwarding {self.cmd_topic} from the controller only; ignoring another publisher's commands"
            )
        else:
            self.diag.set("OK", f"forwarding {self.cmd_topic}")

    def _from_controller(self, info) -> bool:
        """True if this command continues the configured controller's stream."""
        now = self.get_clock().now().nanoseconds * 1e-9
        if not self.watch.may_lock(self.cmd_topic):
            self._refresh_sources(force=False)
        seq = info.get("publication_sequence_number") if isinstance(info, dict) else None
        single = self.watch.may_lock(self.cmd_topic)
        if seq is None:
            # No sequence numbers from this rmw: the graph alone decides.
            ok, why = single, "no single allowed publisher on the graph"
        else:
            ok, why = self.gate.check(float(seq), now, single)
        if self.gate.ambiguous(now):
            self.diag.count("ignored_commands")
            self._trip(
                f"two publishers on {self.cmd_topic} cannot be told apart "
                f"({'; '.join(self.watch.foreign) or 'second stream'})"
            )
            return False
        if not ok:
            self.diag.count("ignored_commands")
            self.diag.values["last_ignored_command"] = why
            first = self._ignored_t is None or now - self._ignored_t > 1.0
            self._ignored_t = now
            if first:
                # Said at once (not at the next graph check): the level turns WARN below.
                self._refresh_sources(force=True)
                self._forwarding_status()
            if self.watch.foreign and self._throttle("ignored"):
                self.get_logger().error(
                    f"ignoring a command not from the configured controller: {why} ({'; '.join(self.watch.foreign)})"
                )
            return False
        return True

    def _on_valve(self, msg: Float64, info) -> None:
        if self.mode != "hydraulic":
            self.diag.count("ignored_valve_commands")  # the torque drive takes /torque_command
            return
        if self._from_controller(info):
            with self._state_lock:
                self._command(msg.data, 1.0, "")

    def _on_torque(self, msg: JointState, info) -> None:
        if self.mode != "torque":
            return  # in hydraulic mode /torque_command is the controller's analysis output
        if not self._from_controller(info):
            return
        why = torque_command_error(msg, self.p["joint_name"])
        if why:
            # Not a command: the watchdog sees none and goes safe on its timeout.
            self.diag.count("malformed_commands")
            self.diag.values["last_malformed_command"] = why
            self._malformed = why
            if self._throttle("malformed"):
                self.get_logger().error(f"refusing /torque_command: {why}")
            return
        self._malformed = ""
        # A non-finite effort goes on as a non-finite command: safe state at once, as ever.
        with self._state_lock:
            self._command(float(msg.effort[0]), self.p["max_torque"], "N m")

    # --- e-stop ----------------------------------------------------------------------------------
    def _on_estop(self, msg: Bool, info) -> None:
        if msg.data:
            # From anyone: stopping is never refused.
            self.diag.count("e_stops")
            with self._state_lock:
                self.e_stop = True
                self.e_stop_released_by_source = False
                self._trip(self._e_stop_reason())
            return
        self._refresh_sources()
        if self.watch.present("/e_stop") or not self.watch.may_lock("/e_stop"):
            self.diag.count("ignored_e_stop_releases")
            self.get_logger().error(
                "/e_stop false ignored: /e_stop must have exactly one publisher, from "
                f"{', '.join(self.p['sources.e_stop'])} ({'; '.join(self.watch.foreign) or 'none on the graph'})"
            )
            return
        self.e_stop_released_by_source = True

    def _e_stop_reason(self) -> str:
        return "e-stop" + (
            " released by its source, waiting for ~/acknowledge_e_stop" if self.e_stop_released_by_source else ""
        )

    def _on_ack(self, request, response):
        self._refresh_sources()
        if not self.e_stop:
            response.success, response.message = True, "no e-stop to acknowledge"
        elif not self.e_stop_released_by_source:
            response.success = False
            response.message = (
                f"refused: the e-stop source ({', '.join(self.p['sources.e_stop'])}) has not released /e_stop"
            )
        elif self.watch.present("/e_stop"):
            response.success = False
            response.message = "refused: a second publisher on /e_stop: " + "; ".join(self.watch.foreign)
        else:
            with self._state_lock:
                self.e_stop = False
                self.last_cmd_ns = None  # resume only on a command that comes after the release
                self.safe_reason = "e-stop acknowledged, waiting for a fresh command"
                self.diag.set("ERROR", f"safe state: {self.safe_reason}")
            response.success, response.message = True, "e-stop released: forwarding resumes on a fresh command"
        self.get_logger().warning(f"acknowledge_e_stop: {response.message}")
        return response

    def _say(self, live: bool, reason: str = "") -> None:
        # Wall time: flapping is about the console, whatever the clock of the graph.
        log_lines(
            self.get_logger(),
            self._safe_log.update(time.monotonic(), live, [reason] if reason else [], latched=self.e_stop),
        )

    def _watchdog(self) -> None:
        if self._safe_log.pending:
            self._say(self.safe_reason is None, self.safe_reason or "")
        now = self.get_clock().now().nanoseconds
        if self.link is None:
            return  # unconfigured: no bus to send the safe frames on
        if self.e_stop:
            self._trip(self._e_stop_reason())
        elif not self.active:
            self._trip("inactive (lifecycle)")
        elif self.nonfinite:
            self._trip("non-finite command")
        elif self.last_cmd_ns is None:
            self._trip(self.safe_reason or "no fresh command")
        elif now - self.last_cmd_ns > self.p["command_timeout"] * 1e9:
            self._trip(
                f"watchdog: no command for {self.p['command_timeout'] * 1e3:.0f} ms"
                + (f" (refused: {self._malformed})" if self._malformed else "")
            )


def torque_command_error(msg, joint_name: str) -> str | None:
    """Why a /torque_command JointState is not a command, or None (a NaN effort is one: it trips)."""
    if list(msg.name) != [joint_name]:
        return f"name {list(msg.name)!r}, expected [{joint_name!r}]"
    if len(msg.effort) != 1:
        return f"{len(msg.effort)} effort values, expected 1 (tau [N m])"
    return None


def _executor(node):
    # Called on the thread that then spins it: that thread takes the commands.
    if node.p["realtime.priority"] > 0:
        res = make_current_thread_realtime(node.p["realtime.priority"])
        log_lines(node.get_logger(), res.lines("command thread"))
    return executor_from_param(node)


def main(args=None):
    return run_node(ValveOutputNode, args, executor=_executor)


if __name__ == "__main__":
    raise SystemExit(main())
