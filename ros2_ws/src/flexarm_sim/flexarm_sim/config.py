"""The simulated plant's settings as config dataclasses (ROS-free).

:class:`PlantConfig` is the one table of the plant node's parameters: each field's
``metadata`` gives its ROS parameter (flexarm_node.config_params), nested dataclasses
give the prefixes (``can.port``, ``fault.encoder_dropout``, ``latency.tracker``, ...).
Wire ids, scaling and the linkage are not parameters: they come from the hardware
description (``hardware_file``, flexarm_driver.hardware).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

from flexarm_driver.common import HARDWARE_FILE_METADATA
from flexarm_driver.extrinsics import TrackerPose
from flexarm_model.hydraulics import HydraulicParams
from flexarm_node.config_params import executor_param
from flexarm_node.realtime import RealtimeConfig

from .plant import ACTUATORS, BOOL_FAULTS, RATE_FAULTS, SensorNoise

TIMINGS = ("realtime", "lockstep")


def _ro(description: str, **more) -> dict:
    return {"description": description, "read_only": True, **more}


def _loopback(name: str, host: str) -> None:
    if not host.startswith("127."):
        raise ValueError(f"{name} must be a loopback address")


@dataclass(frozen=True)
class CanServerConfig:
    """The socketcand server the plant's CAN bus is reached through."""

    host: str = field(default="127.0.0.1", metadata=_ro("socketcand server bind address (loopback only)"))
    port: int = field(default=29536, metadata=_ro("socketcand server TCP port (0: any free port)", range=(0, 65535)))
    channel: str = field(default="can0", metadata=_ro("channel name the socketcand server offers"))

    def __post_init__(self) -> None:
        _loopback("can.host", self.host)


@dataclass(frozen=True)
class TrackerServerConfig:
    """Where the tracker's lines go out (TCP, optionally a pty) and how often."""

    host: str = field(default="127.0.0.1", metadata=_ro("tracker TCP bind address (loopback only)"))
    port: int = field(default=29537, metadata=_ro("tracker TCP port (0: any free port)", range=(0, 65535)))
    serial_link: str = field(default="", metadata=_ro("path of a symlink to the tracker pty (empty = no serial line)"))
    decimation: int = field(default=1, metadata=_ro("tracker line every N ticks", range=(1, 1000)))

    def __post_init__(self) -> None:
        _loopback("tracker.host", self.host)


@dataclass(frozen=True)
class LatencyConfig:
    """Sample-to-wire latency of each sensor (realtime timing; lock-step sends at once)."""

    encoder: float = field(
        default=0.0003, metadata={"description": "encoder sample-to-wire latency", "unit": "s", "range": (0.0, 0.1)}
    )
    load_cell: float = field(
        default=0.0005,
        metadata={"description": "load-cell latency (amplifier filter + PDO)", "unit": "s", "range": (0.0, 0.1)},
    )
    tracker: float = field(
        default=0.0010,
        metadata={"description": "tracker latency (AT960 real-time output)", "unit": "s", "range": (0.0, 0.1)},
    )


@dataclass(frozen=True)
class GroundTruthConfig:
    decimation: int = field(
        default=1, metadata=_ro("ground-truth joint_states/tip_deflection every N ticks", range=(1, 1000))
    )
    full_decimation: int = field(
        default=10, metadata=_ro("ground-truth state/actuator/tip_position every N ticks", range=(1, 10000))
    )


def _fault_field(name: str):
    text = f"fault: {name.replace('_', ' ')}"
    if name in RATE_FAULTS:
        return field(default=0.0, metadata={"description": text, "unit": "0..1", "range": (0.0, 1.0)})
    return field(default=False, metadata={"description": text})


#: The ``fault.*`` parameters, settable at run time: one field per fault of flexarm_sim.plant.
FaultConfig = dataclasses.make_dataclass(
    "FaultConfig",
    [(n, float if n in RATE_FAULTS else bool, _fault_field(n)) for n in BOOL_FAULTS + RATE_FAULTS],
    frozen=True,
)
FaultConfig.__module__ = __name__


@dataclass(frozen=True)
class DisturbanceConfig:
    """Loads on the link, set at run time like the faults: setting the tip force or its
    duration starts the force at the next tick (duration 0: until set back to 0; > 0: an
    impulse of force x duration)."""

    tip_force: float = field(
        default=0.0,
        metadata={
            "description": "force at the tip normal to the link, + lifting",
            "unit": "N",
            "range": (-5000.0, 5000.0),
        },
    )
    tip_force_duration: float = field(
        default=0.0,
        metadata={
            "description": "how long the tip force acts, plant time; 0: until reset",
            "unit": "s",
            "range": (0.0, 3600.0),
        },
    )
    payload_change: float = field(
        default=0.0,
        metadata={
            "description": "added to the arm file's payload M from the next tick (a payload step; "
            "the payload stays >= 0)",
            "unit": "kg",
            "range": (-1000.0, 1000.0),
        },
    )


@dataclass(frozen=True)
class PlantConfig:
    """Every parameter of the plant node."""

    executor: str = executor_param()
    actuator: str = field(
        default="torque",
        metadata=_ro("actuator mode: torque (ideal, the paper's) or hydraulic (valve + cylinder)", choices=ACTUATORS),
    )
    timing: str = field(
        default="realtime",
        metadata=_ro("realtime (perf_counter deadlines) or lockstep (publishes /clock)", choices=TIMINGS),
    )
    rate_hz: float = field(default=1000.0, metadata=_ro("plant and sensor rate", unit="Hz", range=(10.0, 5000.0)))
    n_modes: int = field(default=4, metadata=_ro("number of assumed modes", range=(1, 10)))
    theta0: float = field(
        default=0.0,
        metadata=_ro(
            "initial angle (starts at rest in the gravity-deflected equilibrium)", unit="rad", range=(0.0, math.pi / 2)
        ),
    )
    arm_params_file: str = field(
        default="", metadata=_ro("ArmParams YAML (empty = the rig, flexarm_model/config/rig.yaml)")
    )
    hardware_file: str = field(default="", metadata=HARDWARE_FILE_METADATA)
    seed: int = field(default=0, metadata=_ro("noise / fault RNG seed", range=(0, 2**31 - 1)))
    hold_until_first_command: bool = field(
        default=True,
        metadata=_ro(
            "torque drive: start with its hydraulic lock engaged at theta0 (the static torque) until the "
            "first enabled command frame (false: no torque before it)"
        ),
    )
    # The tick loop's thread.
    realtime: RealtimeConfig = field(default_factory=RealtimeConfig)
    lockstep_timeout: float = field(
        default=1.0,
        metadata={
            "description": "lock-step: wall seconds to wait for a command before stepping anyway",
            "unit": "s",
            "range": (1e-3, 60.0),
        },
    )
    device_timeout: float = field(
        default=0.05,
        metadata={
            "description": "drive electronics' own watchdog: no command frame for this long -> safe "
            "(lock-step: of sim time or of wall time, sim time standing still without commands)",
            "unit": "s",
            "range": (1e-3, 10.0),
        },
    )
    can: CanServerConfig = field(default_factory=CanServerConfig)
    tracker: TrackerServerConfig = field(default_factory=TrackerServerConfig)
    # Where the simulated tracker stands in base_link (the tip goes out in its frame).
    tracker_to_base: TrackerPose = field(default_factory=TrackerPose)
    latency: LatencyConfig = field(default_factory=LatencyConfig)
    noise: SensorNoise = field(default_factory=SensorNoise)
    ground_truth: GroundTruthConfig = field(default_factory=GroundTruthConfig)
    supply_pressure: float = field(
        default=HydraulicParams().supply_pressure,
        metadata=_ro("supply pressure", param="hydraulics.supply_pressure", unit="Pa", range=(1e5, 4e7)),
    )
    diagnostics_period: float = field(default=1.0, metadata=_ro("period of /diagnostics", unit="s", range=(0.05, 60.0)))
    fault: FaultConfig = field(default_factory=FaultConfig)
    disturbance: DisturbanceConfig = field(default_factory=DisturbanceConfig)

    @property
    def dt(self) -> float:
        return 1.0 / self.rate_hz

    @property
    def lockstep(self) -> bool:
        return self.timing == "lockstep"
