"""The rig's hardware description: CAN ids and scaling (:class:`~flexarm_driver.wire.WireConfig`)
and the cylinder linkage (:class:`~flexarm_model.linkage.LinkageGeometry`), in one YAML file.

As ros2_control's robot description: one file says what is wired, and every part that talks
to the hardware or models it loads the same file (the plant, the three drivers, the
controller's force loop, the in-process loops). Nodes take its path as the read-only
parameter ``hardware_file`` (empty: the shipped ``flexarm_driver/config/hardware.yaml``).
ROS-free.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import yaml

from flexarm_model.linkage import LinkageError, LinkageGeometry

from .wire import WireConfig, WireFormatError

PACKAGE = "flexarm_driver"
SHIPPED = "config/hardware.yaml"


class HardwareError(ValueError):
    """The hardware description cannot be read or is invalid (the message says which)."""


@dataclass(frozen=True)
class HardwareDescription:
    wire: WireConfig = field(default_factory=WireConfig)
    linkage: LinkageGeometry = field(default_factory=LinkageGeometry)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], source: str = "hardware description") -> "HardwareDescription":
        if not isinstance(d, Mapping):
            raise HardwareError(f"{source}: expected a mapping with 'wire' and 'linkage'")
        unknown = set(d) - {"wire", "linkage"}
        if unknown:
            raise HardwareError(f"{source}: unknown sections {sorted(unknown)} (known: wire, linkage)")
        try:
            return cls(WireConfig.from_dict(d.get("wire")), LinkageGeometry.from_dict(d.get("linkage")))
        except (WireFormatError, LinkageError, TypeError, ValueError) as exc:
            raise HardwareError(f"{source}: {exc}") from None


def shipped_path() -> Path:
    from flexarm_node.config_params import ConfigError, package_file

    try:
        return package_file(PACKAGE, SHIPPED)
    except ConfigError as exc:
        raise HardwareError(str(exc)) from None


def load_hardware(path: str | Path | None = None) -> HardwareDescription:
    """The description in ``path`` (None or empty: the shipped file); HardwareError says why not."""
    p = Path(path) if path else shipped_path()
    try:
        data = yaml.safe_load(p.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise HardwareError(f"cannot read hardware description {p}: {exc}") from None
    return HardwareDescription.from_dict(data or {}, str(p))
