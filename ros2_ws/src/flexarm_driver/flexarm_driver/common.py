"""The drivers' (and the simulated plant's) shared parameter groups: CAN bus, wire format,
linkage geometry, tracker pose, and the objects built from them.

Generic node plumbing (Param, diagnostics, main()) is flexarm_node's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from flexarm_model.linkage import LinkageGeometry
from flexarm_node.config_params import param
from flexarm_node.params import Param

from .extrinsics import TrackerPose, vector3_error
from .wire import WireConfig

# --- shared config groups (config dataclasses: flexarm_node.config_params derives the parameters)


@dataclass(frozen=True)
class CanBusConfig:
    """The ``can.*`` parameters: which CAN bus a driver opens (python-can)."""

    interface: str = param(
        "socketcand",
        "python-can interface: socketcand (simulator), socketcan (rig)",
        choices=("socketcand", "socketcan", "virtual"),
        read_only=True,
    )
    channel: str = param("can0", "CAN channel (socketcand channel name / SocketCAN device)", read_only=True)
    host: str = param("127.0.0.1", "socketcand server host (socketcand only)", read_only=True)
    port: int = param(29536, "socketcand server TCP port (socketcand only)", range=(1, 65535), read_only=True)
    rx_realtime_priority: int = param(
        0,
        "SCHED_FIFO priority of the CAN receive thread (1-99; 0: SCHED_OTHER); "
        "refused with a WARN without CAP_SYS_NICE / an rtprio limit",
        range=(0, 99),
        read_only=True,
    )

    def open(self):
        """Open the bus (python-can)."""
        import can

        kw: dict[str, Any] = {"interface": self.interface, "channel": self.channel}
        if self.interface == "socketcand":
            kw.update(host=self.host, port=int(self.port), tcp_tune=True)
        return can.Bus(**kw)


HARDWARE_FILE_METADATA = {
    "description": "hardware description YAML (flexarm_driver.hardware: CAN ids, scaling, linkage); "
    "empty: the shipped flexarm_driver/config/hardware.yaml",
    "read_only": True,
}


# --- shared parameter groups (Param tables; being replaced by the config groups above) ----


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
