"""Valve output node: /valve_command (or /torque_command) -> CAN, with a watchdog.

Run: ``ros2 run flexarm_driver valve_output`` or ``python -m flexarm_driver.valve_output``.

``mode`` says which command the actuator takes: ``hydraulic`` forwards /valve_command
(spool in [-1, 1]) as the valve frame, ``torque`` forwards /torque_command [N m] as the
torque frame of the simulator's ideal-torque drive (the paper's setting).  Each
command is sent the moment it arrives.

Safe state (spool 0 with enable off: the 4WRPEH's centred, closed spool holds the
cylinder; torque 0 with the drive disabled) whenever

* no fresh command arrived within ``command_timeout`` (watchdog),
* /e_stop is true (latched until a false /e_stop, then a fresh command is needed),
* a command is not finite (until the next finite one),
* the bus is down.

While safe, disabled frames go out every ``watchdog_period`` so the device sees an
explicit safe command, not just silence.  Every trip is said on /diagnostics at
once.  Commands beyond range are clipped to it and counted (WARN).
"""

from __future__ import annotations

import math
import threading

from rclpy.node import Node
from std_msgs.msg import Bool, Float64

from .can_io import CanLink
from .common import CAN_PARAMS, WIRE_PARAMS, Diagnostics, Param, declare_params, run_node, wire_config
from .wire import encode_torque, encode_valve

NODE_PARAMS = [
    Param("mode", "torque", "which command drives the actuator: hydraulic (/valve_command) or torque "
          "(/torque_command); must match the plant's actuator", choices=("hydraulic", "torque"),
          read_only=True),
    Param("command_timeout", 0.020, "no fresh command for this long [s] -> safe state", lo=1e-3, hi=10.0),
    Param("watchdog_period", 0.002, "watchdog check / safe-frame period [s]", lo=5e-4, hi=1.0, read_only=True),
    Param("max_torque", 5000.0, "|torque command| clip [N m]", lo=1.0, hi=1e5),
    Param("diagnostics_period", 1.0, "period of /diagnostics [s]", lo=0.05, hi=60.0, read_only=True),
]


class ValveOutputNode(Node):
    def __init__(self, **kwargs):
        super().__init__("valve_output", **kwargs)
        self.p = declare_params(self, CAN_PARAMS + WIRE_PARAMS + NODE_PARAMS)
        self.wire = wire_config(self.p)
        self.mode = self.p["mode"]
        self.diag = Diagnostics(self, "flexarm_driver: valve_output",
                                f"{self.p['can.interface']}:{self.p['can.channel']}",
                                self.p["diagnostics_period"])
        self._lock = threading.Lock()
        self.counter = 0
        self.last_cmd_ns = None       # node-clock time of the last accepted command
        self.e_stop = False
        self.nonfinite = False
        self.safe_reason = "no command yet"
        self.connected = False
        self.link = CanLink(self.p, None, self._on_link)
        self.create_subscription(Float64, "/valve_command", self._on_valve, 10)
        self.create_subscription(Float64, "/torque_command", self._on_torque, 10)
        self.create_subscription(Bool, "/e_stop", self._on_estop, 10)
        self.create_timer(self.p["watchdog_period"], self._watchdog)
        self.diag.set("ERROR", "safe state: no command yet")
        self.get_logger().info(f"valve_output in {self.mode} mode, timeout {self.p['command_timeout']*1e3:.0f} ms")

    def close(self) -> None:
        # Leave the actuator safe on the way out.
        for _ in range(3):
            self._send(0.0, enable=False)
        self.link.close()

    def _on_link(self, up: bool, reason: str) -> None:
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
        ok = self.link.send(cid, data)
        self.diag.count("frames_sent" if ok else "frames_failed")
        return ok

    def _trip(self, reason: str) -> None:
        first = self.safe_reason is None
        self.safe_reason = reason
        if first:
            self.diag.count("trips")
            self.get_logger().warning(f"valve safe state: {reason}")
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
            self._trip("e-stop")
            return
        self.last_cmd_ns = self.get_clock().now().nanoseconds
        if not self.connected:
            self._trip("CAN bus down")
            return
        if self._send(value, enable=True):
            if self.safe_reason is not None:
                self.get_logger().info(f"valve live again (was: {self.safe_reason})")
                self.safe_reason = None
            self.diag.values["last_command"] = f"{value:.6g} {unit}"
            self.diag.set("OK", f"forwarding {'/valve_command' if self.mode == 'hydraulic' else '/torque_command'}")

    def _on_valve(self, msg: Float64) -> None:
        if self.mode != "hydraulic":
            self.diag.count("ignored_valve_commands")  # the torque drive takes /torque_command
            return
        self._command(msg.data, 1.0, "")

    def _on_torque(self, msg: Float64) -> None:
        if self.mode != "torque":
            return  # in hydraulic mode /torque_command is the controller's analysis output
        self._command(msg.data, self.p["max_torque"], "N m")

    def _on_estop(self, msg: Bool) -> None:
        if msg.data:
            self.diag.count("e_stops")
            self.e_stop = True
            self._trip("e-stop")
        elif self.e_stop:
            self.e_stop = False
            self.last_cmd_ns = None  # resume only on a command that comes after the clear
            self.diag.set("ERROR", "safe state: e-stop cleared, waiting for a fresh command")

    def _watchdog(self) -> None:
        now = self.get_clock().now().nanoseconds
        if self.e_stop:
            self._trip("e-stop")
        elif self.nonfinite:
            self._trip("non-finite command")
        elif self.last_cmd_ns is None:
            self._trip(self.safe_reason or "no fresh command")
        elif now - self.last_cmd_ns > self.p["command_timeout"] * 1e9:
            self._trip(f"watchdog: no command for {self.p['command_timeout']*1e3:.0f} ms")


def main(args=None):
    return run_node(ValveOutputNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
