"""Where the laser tracker stands: its pose in ``base_link`` (ROS-free; the bridge and the
simulated plant both import it, so the two share one definition).

``base_link`` follows REP-103: x forward (horizontal, along the link at theta = 0), y left,
z up. The arm moves in the x-z plane about the joint axis -y (theta increasing turns x
toward z), so the model's planar tip (u along x, v up) is ``(u, 0, v)`` in ``base_link``
(:func:`plane_to_base_link`).

A real tracker measures in its own frame. Its pose in ``base_link`` is a translation
``t`` [m] and roll, pitch, yaw [rad] (REP-103 / tf2 convention: fixed axes x, y, z, i.e.
``R = Rz(yaw) Ry(pitch) Rx(roll)``):

    p_base = R p_tracker + t,        p_tracker = R^T (p_base - t).

ROS parameters ``tracker_to_base.translation`` [x, y, z] and ``tracker_to_base.rpy``
[roll, pitch, yaw] (tracker_bridge: the calibration it converts with; plant: the truth
of where the simulated tracker stands).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

from flexarm_node.config_params import param

__all__ = ["rpy_matrix", "TrackerPose", "vector3_error", "plane_to_base_link"]

Vec3 = tuple[float, float, float]
Mat3 = tuple[Vec3, Vec3, Vec3]


def vector3_error(value, unit: str) -> str | None:
    """Why ``value`` is not three finite numbers (a parameter check), or None."""
    try:
        ok = len(value) == 3 and all(not isinstance(v, bool) and math.isfinite(float(v)) for v in value)
    except (TypeError, ValueError):
        ok = False
    return None if ok else f"must be three finite numbers [{unit}], got {value!r}"


def rpy_matrix(roll: float, pitch: float, yaw: float) -> Mat3:
    """R = Rz(yaw) Ry(pitch) Rx(roll) (rows), as tf2's Quaternion.setRPY / Matrix3x3.setRPY."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return (
        (cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr),
        (sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr),
        (-sp, cp * sr, cp * cr),
    )


def plane_to_base_link(u: float, v: float) -> Vec3:
    """A point of the plane of motion (u along the link at theta = 0, v up; the model's
    ``tip_x``, ``tip_y``) in ``base_link``: (u, 0, v)."""
    return (float(u), 0.0, float(v))


@dataclass(frozen=True)
class TrackerPose:
    """The tracker frame's pose in ``base_link`` (identity by default)."""

    translation: Vec3 = param(
        (0.0, 0.0, 0.0),
        "tracker frame origin in base_link [x, y, z] (p_base = R(rpy) p_tracker + t)",
        "m",
        read_only=True,
    )
    rpy: Vec3 = param(
        (0.0, 0.0, 0.0),
        "tracker frame orientation in base_link [roll, pitch, yaw] (R = Rz(yaw) Ry(pitch) Rx(roll), REP-103 / tf2)",
        "rad",
        read_only=True,
    )

    def __post_init__(self) -> None:
        for name, unit in (("translation", "m"), ("rpy", "rad")):
            err = vector3_error(getattr(self, name), unit)
            if err:
                raise ValueError(f"tracker_to_base.{name} {err}")
            object.__setattr__(self, name, tuple(float(v) for v in getattr(self, name)))
        object.__setattr__(self, "_R", rpy_matrix(*self.rpy))

    @classmethod
    def from_params(cls, p) -> "TrackerPose":
        """From a node's parameter values (keys ``tracker_to_base.translation`` / ``.rpy``)."""
        return cls(tuple(p["tracker_to_base.translation"]), tuple(p["tracker_to_base.rpy"]))

    @property
    def matrix(self) -> Mat3:
        return self._R  # type: ignore[attr-defined]

    @property
    def is_identity(self) -> bool:
        return self.translation == (0.0, 0.0, 0.0) and self.rpy == (0.0, 0.0, 0.0)

    def to_base(self, p: Sequence[float]) -> Vec3:
        """A point measured in the tracker frame, in ``base_link``: R p + t."""
        R, t = self._R, self.translation  # type: ignore[attr-defined]
        x, y, z = p
        return (
            R[0][0] * x + R[0][1] * y + R[0][2] * z + t[0],
            R[1][0] * x + R[1][1] * y + R[1][2] * z + t[1],
            R[2][0] * x + R[2][1] * y + R[2][2] * z + t[2],
        )

    def to_tracker(self, p: Sequence[float]) -> Vec3:
        """A point of ``base_link`` in the tracker frame: R^T (p - t)."""
        R, t = self._R, self.translation  # type: ignore[attr-defined]
        x, y, z = p[0] - t[0], p[1] - t[1], p[2] - t[2]
        return (
            R[0][0] * x + R[1][0] * y + R[2][0] * z,
            R[0][1] * x + R[1][1] * y + R[2][1] * z,
            R[0][2] * x + R[1][2] * y + R[2][2] * z,
        )

    def vector_to_tracker(self, v: Sequence[float]) -> Vec3:
        """A displacement of ``base_link`` in the tracker frame: R^T v (no translation)."""
        R = self._R  # type: ignore[attr-defined]
        return (
            R[0][0] * v[0] + R[1][0] * v[1] + R[2][0] * v[2],
            R[0][1] * v[0] + R[1][1] * v[1] + R[2][1] * v[2],
            R[0][2] * v[0] + R[1][2] * v[1] + R[2][2] * v[2],
        )
