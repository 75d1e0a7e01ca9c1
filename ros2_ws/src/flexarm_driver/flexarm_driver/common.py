"""What the drivers (and the simulated plant) configure alike: the CAN bus they open
(``can.*``) and the parameter that names the hardware description.

The wire format and the linkage are the hardware description's (flexarm_driver.hardware),
the tracker's pose is flexarm_driver.extrinsics.TrackerPose; generic node plumbing is
flexarm_node's.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from flexarm_node.config_params import param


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
