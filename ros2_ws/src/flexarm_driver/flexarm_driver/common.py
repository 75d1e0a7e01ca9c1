"""Shared plumbing of the driver (and plant) nodes: parameters, CAN bus, diagnostics, main().

Plain helpers around rclpy; the node modules stay thin.
"""

from __future__ import annotations

import math
import sys
import threading
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.node import Node

from flexarm_model.linkage import LinkageGeometry

from .extrinsics import TrackerPose, vector3_error
from .node_support import clean_stop
from .wire import WireConfig


@dataclass(frozen=True)
class Param:
    """One declared parameter: name, default, description, optional range/choices."""

    name: str
    default: Any
    description: str
    lo: float | None = None
    hi: float | None = None
    choices: tuple[str, ...] | None = None
    read_only: bool = False  # needs a restart to change (bus, ports, ids)
    check: Callable[[Any], str | None] | None = None  # returns an error text or None


def _check_value(p: Param, value: Any) -> str | None:
    if p.choices is not None and value not in p.choices:
        return f"{p.name} must be one of {list(p.choices)}, got {value!r}"
    if isinstance(value, float) and not math.isfinite(value):
        return f"{p.name} must be finite, got {value!r}"
    if p.lo is not None and isinstance(value, (int, float)) and value < p.lo:
        return f"{p.name} must be >= {p.lo}, got {value!r}"
    if p.hi is not None and isinstance(value, (int, float)) and value > p.hi:
        return f"{p.name} must be <= {p.hi}, got {value!r}"
    if p.check is not None:
        return p.check(value)
    return None


class ParamError(ValueError):
    """A parameter value was refused (message names the parameter)."""


def declare_params(
    node: Node, params: Sequence[Param], on_change: Callable[[dict[str, Any]], str | None] | None = None
) -> dict[str, Any]:
    """Declare parameters with descriptors, validate them now and on every later set.

    Returns the validated values.  Raises ParamError at start on an invalid value;
    later invalid sets are refused by the on-set-parameters callback with the reason.
    ``on_change`` (optional) sees the new values of an accepted set and may still
    veto it by returning an error text.
    """
    table = {p.name: p for p in params}
    values: dict[str, Any] = {}
    for p in params:
        d = ParameterDescriptor(description=p.description, read_only=p.read_only)
        if p.lo is not None and p.hi is not None and isinstance(p.default, float):
            d.floating_point_range = [FloatingPointRange(from_value=float(p.lo), to_value=float(p.hi), step=0.0)]
        elif p.lo is not None and p.hi is not None and isinstance(p.default, int) and not isinstance(p.default, bool):
            d.integer_range = [IntegerRange(from_value=int(p.lo), to_value=int(p.hi), step=0)]
        if p.choices is not None:
            d.additional_constraints = f"one of {list(p.choices)}"
        try:
            v = node.declare_parameter(p.name, p.default, d).value
        except Exception as exc:  # rclpy raises on out-of-range or wrongly typed overrides
            raise ParamError(f"parameter {p.name}: {exc}") from exc
        err = _check_value(p, v)
        if err:
            raise ParamError(err)
        values[p.name] = v

    def _on_set(changes) -> SetParametersResult:
        new = {}
        for c in changes:
            p = table.get(c.name)
            if p is None:
                continue  # e.g. use_sim_time: rclpy's own
            err = _check_value(p, c.value)
            if err:
                return SetParametersResult(successful=False, reason=err)
            new[c.name] = c.value
        if on_change is not None and new:
            err = on_change(new)
            if err:
                return SetParametersResult(successful=False, reason=err)
        values.update(new)
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(_on_set)
    return values


# --- shared parameter groups -----------------------------------------------------------


def _pair(value) -> str | None:
    if len(value) != 2 or not all(math.isfinite(v) for v in value):
        return "must be two finite numbers [m]"
    return None


CAN_PARAMS = [
    Param(
        "can.interface",
        "socketcand",
        "python-can interface: socketcand (simulator), socketcan (rig)",
        choices=("socketcand", "socketcan", "virtual"),
        read_only=True,
    ),
    Param("can.channel", "can0", "CAN channel (socketcand channel name / SocketCAN device)", read_only=True),
    Param("can.host", "127.0.0.1", "socketcand server host (socketcand interface only)", read_only=True),
    Param("can.port", 29536, "socketcand server TCP port (socketcand interface only)", lo=1, hi=65535, read_only=True),
    Param(
        "can.rx_realtime_priority",
        0,
        "SCHED_FIFO priority of the CAN receive thread (1-99; 0: SCHED_OTHER); "
        "refused with a WARN without CAP_SYS_NICE / an rtprio limit",
        lo=0,
        hi=99,
        read_only=True,
    ),
]

_W = WireConfig()
WIRE_PARAMS = [
    Param("wire.encoder_id", _W.encoder_id, "CAN id of the encoder TPDO", lo=0, hi=0x7FF, read_only=True),
    Param("wire.load_cell_id", _W.load_cell_id, "CAN id of the load-cell TPDO", lo=0, hi=0x7FF, read_only=True),
    Param("wire.valve_id", _W.valve_id, "CAN id of the valve command RPDO", lo=0, hi=0x7FF, read_only=True),
    Param("wire.torque_id", _W.torque_id, "CAN id of the torque command RPDO", lo=0, hi=0x7FF, read_only=True),
    Param(
        "wire.encoder_counts_per_rev",
        _W.encoder_counts_per_rev,
        "encoder resolution [counts/rev]",
        lo=2,
        hi=1 << 30,
        read_only=True,
    ),
    Param(
        "wire.encoder_zero_offset",
        _W.encoder_zero_offset,
        "encoder count at theta = 0",
        lo=-(1 << 30),
        hi=1 << 30,
        read_only=True,
    ),
    Param("wire.velocity_lsb", _W.velocity_lsb, "encoder velocity LSB [rad/s]", lo=1e-9, hi=1.0, read_only=True),
    Param("wire.force_lsb", _W.force_lsb, "load-cell LSB [N]", lo=1e-9, hi=1e3, read_only=True),
    Param("wire.torque_lsb", _W.torque_lsb, "torque command LSB [N m]", lo=1e-9, hi=1e3, read_only=True),
]

_G = LinkageGeometry()
LINKAGE_PARAMS = [
    Param(
        "linkage.kind",
        _G.kind,
        "cylinder linkage: triangle (rig, 0-90 deg) or constant_arm (paper, r = 0.29 m)",
        choices=("triangle", "constant_arm"),
        read_only=True,
    ),
    Param(
        "linkage.base_pivot",
        list(_G.base_pivot),
        "cylinder base pivot (x, z) in base_link's plane of motion [m]",
        check=_pair,
        read_only=True,
    ),
    Param(
        "linkage.link_pivot",
        list(_G.link_pivot),
        "rod-eye pivot (along, normal) in the link frame [m]",
        check=_pair,
        read_only=True,
    ),
    Param(
        "linkage.constant_arm",
        _G.constant_arm,
        "moment arm of the constant_arm linkage [m]",
        lo=1e-3,
        hi=10.0,
        read_only=True,
    ),
    Param("linkage.stroke_max", _G.stroke_max, "cylinder stroke [m]", lo=1e-3, hi=10.0, read_only=True),
    Param("linkage.piston_diameter", _G.piston_diameter, "piston diameter [m]", lo=1e-3, hi=1.0, read_only=True),
]


# The tracker's pose in base_link (flexarm_driver.extrinsics): the bridge's calibration and the
# simulated plant's truth, under the same names (their files say "keep equal").
TRACKER_POSE_PARAMS = [
    Param(
        "tracker_to_base.translation",
        [0.0, 0.0, 0.0],
        "tracker frame origin in base_link [x, y, z] [m] (p_base = R(rpy) p_tracker + t)",
        read_only=True,
        check=lambda v: _vec3("tracker_to_base.translation", v, "m"),
    ),
    Param(
        "tracker_to_base.rpy",
        [0.0, 0.0, 0.0],
        "tracker frame orientation in base_link [roll, pitch, yaw] [rad] "
        "(R = Rz(yaw) Ry(pitch) Rx(roll), REP-103 / tf2)",
        read_only=True,
        check=lambda v: _vec3("tracker_to_base.rpy", v, "rad"),
    ),
]


def _vec3(name: str, value, unit: str) -> str | None:
    err = vector3_error(value, unit)
    return f"{name} {err}" if err else None


def tracker_pose(values: dict[str, Any]) -> TrackerPose:
    return TrackerPose.from_params(values)


def wire_config(values: dict[str, Any]) -> WireConfig:
    return WireConfig.from_dict({k[len("wire.") :]: v for k, v in values.items() if k.startswith("wire.")})


def linkage_geometry(values: dict[str, Any]) -> LinkageGeometry:
    d = {k[len("linkage.") :]: v for k, v in values.items() if k.startswith("linkage.")}
    return LinkageGeometry.from_dict(d)


def open_bus(values: dict[str, Any]):
    """Open the CAN bus named by the can.* parameters (python-can)."""
    import can

    kw: dict[str, Any] = {"interface": values["can.interface"], "channel": values["can.channel"]}
    if values["can.interface"] == "socketcand":
        kw.update(host=values["can.host"], port=int(values["can.port"]), tcp_tune=True)
    return can.Bus(**kw)


# --- diagnostics -------------------------------------------------------------------------

LEVELS = {
    "OK": DiagnosticStatus.OK,
    "WARN": DiagnosticStatus.WARN,
    "ERROR": DiagnosticStatus.ERROR,
    "STALE": DiagnosticStatus.STALE,
}


class Diagnostics:
    """One DiagnosticStatus per node on /diagnostics: periodic, and at once on a change."""

    def __init__(self, node: Node, name: str, hardware_id: str, period: float = 1.0):
        self.node = node
        self.name = name
        self.hardware_id = hardware_id
        self.pub = node.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.level = "OK"
        self.message = "starting"
        self.counters: dict[str, int] = {}
        self.values: dict[str, str] = {}
        self._lock = threading.Lock()
        # The period on the wall clock even for a node on sim time: a lock-step graph runs sim
        # time many times slower than wall, and /diagnostics would fall silent for seconds.
        self.timer = node.create_timer(period, self.publish, clock=Clock(clock_type=ClockType.STEADY_TIME))

    def count(self, key: str, n: int = 1) -> None:
        with self._lock:
            self.counters[key] = self.counters.get(key, 0) + n

    def set(self, level: str, message: str) -> None:
        """Change the level/message; publishes at once when it changes."""
        changed = (level, message) != (self.level, self.message)
        self.level, self.message = level, message
        if changed:
            self.publish()

    def publish(self) -> None:
        with self._lock:
            kv = [KeyValue(key=k, value=str(v)) for k, v in sorted(self.counters.items())]
            kv += [KeyValue(key=k, value=str(v)) for k, v in sorted(self.values.items())]
        st = DiagnosticStatus(
            level=LEVELS[self.level], name=self.name, message=self.message, hardware_id=self.hardware_id, values=kv
        )
        arr = DiagnosticArray(status=[st])
        arr.header.stamp = self.node.get_clock().now().to_msg()
        try:
            self.pub.publish(arr)
        except Exception:  # context shutting down
            pass


def safe_publish(node: Node, pub, msg) -> bool:
    """Publish from a non-executor thread; False (no exception) once the context is shut down."""
    try:
        pub.publish(msg)
        return True
    except Exception:
        if node.context.ok():
            raise
        return False


def run_node(factory: Callable[[], Node], args=None) -> int:
    """main() of every node: init, spin, clean exit on SIGINT/SIGTERM; 2 on a refused config."""
    rclpy.init(args=args)
    node = None
    code = 0
    try:
        node = factory()
        rclpy.spin(node)
    except ParamError as exc:
        print(f"[ERROR] invalid parameter: {exc}", file=sys.stderr, flush=True)
        code = 2
    except BaseException as exc:
        # A signal can shut the context down between two executor calls (rclpy then
        # raises RCLError / RuntimeError instead of ExternalShutdownException): clean stop.
        if not clean_stop(exc):
            raise
    finally:
        if node is not None:
            close = getattr(node, "close", None)
            if close is not None:
                close()
            node.destroy_node()
        rclpy.try_shutdown()
    return code
