"""Cylinder linkage of the rig: hub angle theta <-> cylinder length, moment arm r(theta).

Why a linkage at all: the paper writes T = r * F with r = 0.29 m, but a 300 mm stroke
on a fixed 0.29 m lever turns the link only 0.3 / 0.29 rad = 59 deg, not the 90 deg the
rig moves through.  So the cylinder must act through a linkage whose moment arm
changes with theta.  This module models the simplest one that fits, a triangle
(slider-crank) linkage, and keeps the paper's constant arm as the option
``kind="constant_arm"`` for reproducing the paper.

Assumed geometry (``kind="triangle"``, the default; base frame of CONTRACTS.md: origin
at the revolute joint O, x horizontal along the link at theta = 0, y vertical up):

* the cylinder's base (barrel) pivot A is fixed to the basement at
  ``base_pivot = (0.29, -0.50)`` m: 0.29 m in front of the joint (the paper's "29 cm
  from the revolute joint") and 0.50 m below it, so the cylinder stands almost upright;
* the rod-eye pivot B sits on the link at ``link_pivot = (0.24, 0.0)`` m in the link's
  own frame (0.24 m along the link axis from the joint, on the axis);
* a ⌀35/25-300 mm single-acting cylinder between A and B; pushing (extending) raises
  the link.

With these numbers the pin-to-pin length goes from 0.502 m (theta = 0) to 0.795 m
(theta = 90 deg): 0.292 m of the 0.300 m stroke, leaving 3.8 mm of cushion at each end.
The moment arm is 0.239 m at theta = 0 (where gravity loads the hub most, ~1.42 kN m)
and falls to 0.088 m at 90 deg (where gravity torque is zero); the holding pressure
peaks at ~62 bar at theta = 0, so a 140 bar supply keeps a 2.3x margin at every
angle (see :func:`check_supply_pressure`).  The search that picked these
numbers minimised the peak holding pressure under the stroke and a ~0.5 m retracted
length (a 300 mm-stroke cylinder is at least ~0.2 m longer than its stroke).

Virtual work gives the moment arm: T dtheta = F dl, so r(theta) = dl/dtheta, which for
the triangle is the perpendicular distance from O to the cylinder line,
r = |OA x OB| / l.

All functions accept numpy arrays (broadcasting) or floats.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Callable, Mapping

import numpy as np

__all__ = [
    "LinkageGeometry",
    "LinkageError",
    "DEFAULT_GEOMETRY",
    "PAPER_GEOMETRY",
    "moment_arm",
    "cylinder_length",
    "stroke",
    "theta_from_length",
    "theta_from_stroke",
    "rod_velocity",
    "theta_dot_from_rod_velocity",
    "torque_from_force",
    "force_from_torque",
    "piston_area",
    "holding_pressure",
    "check_supply_pressure",
    "check_stroke_covers",
]


class LinkageError(ValueError):
    """Invalid linkage geometry, or an angle/stroke the linkage cannot reach."""


@dataclass(frozen=True)
class LinkageGeometry:
    """Geometry of the cylinder linkage (all lengths in metres).

    kind:
        ``"triangle"`` (default, covers 0-90 deg) or ``"constant_arm"`` (the paper:
        T = r F with r = ``constant_arm``; stroke = r * theta, which covers only
        ``stroke_max / constant_arm`` rad of travel).
    base_pivot:
        (x, y) of the cylinder's barrel pivot A in the base frame [m].
    link_pivot:
        (along, normal) of the rod-eye pivot B in the link frame [m].
    retracted_length:
        pin-to-pin cylinder length when fully retracted [m] (stroke 0).
    stroke_max:
        cylinder stroke [m] (300 mm on the rig).
    piston_diameter, rod_diameter:
        ⌀35/25 mm on the rig [m]; only the piston side is pressurised
        (single-acting), so the force is p * pi/4 * piston_diameter^2.
    constant_arm:
        the paper's lever r = 0.29 m, used when ``kind == "constant_arm"``.
    theta_at_retracted:
        angle [rad] at stroke 0 in the constant-arm case (the triangle derives it).
    """

    kind: str = "triangle"
    base_pivot: tuple[float, float] = (0.29, -0.50)
    link_pivot: tuple[float, float] = (0.24, 0.0)
    retracted_length: float = float("nan")  # nan -> centred: derived in __post_init__
    stroke_max: float = 0.300
    piston_diameter: float = 0.035
    rod_diameter: float = 0.025
    constant_arm: float = 0.29
    theta_at_retracted: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in ("triangle", "constant_arm"):
            raise LinkageError(f"linkage kind must be 'triangle' or 'constant_arm', got {self.kind!r}")
        object.__setattr__(self, "base_pivot", tuple(float(v) for v in self.base_pivot))
        object.__setattr__(self, "link_pivot", tuple(float(v) for v in self.link_pivot))
        if len(self.base_pivot) != 2 or len(self.link_pivot) != 2:
            raise LinkageError("base_pivot and link_pivot must be (x, y) pairs [m]")
        scalars = {
            "stroke_max": self.stroke_max,
            "piston_diameter": self.piston_diameter,
            "rod_diameter": self.rod_diameter,
            "constant_arm": self.constant_arm,
        }
        for name, v in scalars.items():
            if not (math.isfinite(v) and v > 0.0):
                raise LinkageError(f"linkage {name} must be finite and > 0, got {v!r}")
        if not all(math.isfinite(v) for v in self.base_pivot + self.link_pivot):
            raise LinkageError("linkage pivots must be finite")
        if not math.isfinite(self.theta_at_retracted):
            raise LinkageError("theta_at_retracted must be finite")
        if self.rod_diameter >= self.piston_diameter:
            raise LinkageError("rod_diameter must be smaller than piston_diameter")
        if self.kind == "triangle":
            a = math.hypot(*self.base_pivot)
            b = math.hypot(*self.link_pivot)
            if a < 1e-6 or b < 1e-6:
                raise LinkageError("pivots must not coincide with the joint")
        if math.isnan(self.retracted_length) and self.kind == "constant_arm":
            # Only the stroke r*(theta - theta0) matters on a fixed lever; 0.5 m is a
            # nominal pin-to-pin length of a 300 mm-stroke cylinder.
            object.__setattr__(self, "retracted_length", 0.5)
        elif math.isnan(self.retracted_length):
            # Centre the 0..90 deg travel inside the stroke (equal cushion at both ends).
            l0 = float(_length_raw(0.0, self))
            l90 = float(_length_raw(math.pi / 2, self))
            lo, hi = min(l0, l90), max(l0, l90)
            object.__setattr__(self, "retracted_length", lo - 0.5 * (self.stroke_max - (hi - lo)))
        elif not (math.isfinite(self.retracted_length) and self.retracted_length >= 0.0):
            raise LinkageError(f"retracted_length must be finite and >= 0, got {self.retracted_length!r}")

    # --- derived geometry (triangle) -------------------------------------------------
    @property
    def base_distance(self) -> float:
        """|OA| [m]."""
        return math.hypot(*self.base_pivot)

    @property
    def link_distance(self) -> float:
        """|OB| [m]."""
        return math.hypot(*self.link_pivot)

    @property
    def gamma_offset(self) -> float:
        """gamma(theta) = theta + gamma_offset: angle AOB [rad] measured from OA to OB."""
        alpha_a = math.atan2(self.base_pivot[1], self.base_pivot[0])
        delta_b = math.atan2(self.link_pivot[1], self.link_pivot[0])
        return delta_b - alpha_a

    @property
    def piston_area(self) -> float:
        """Piston-side area [m^2] (the pressurised side of the single-acting cylinder)."""
        return math.pi / 4.0 * self.piston_diameter**2

    @classmethod
    def from_dict(cls, d: Mapping[str, Any] | None) -> "LinkageGeometry":
        """Build from a mapping (e.g. the ``linkage`` section of a YAML file).

        Unknown keys are refused, so a typo does not silently fall back to a default.
        """
        if d is None:
            return cls()
        if not isinstance(d, Mapping):
            raise LinkageError(f"linkage config must be a mapping, got {type(d).__name__}")
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise LinkageError(f"unknown linkage keys: {sorted(unknown)} (known: {sorted(names)})")
        kw = dict(d)
        for k in ("base_pivot", "link_pivot"):
            if k in kw:
                kw[k] = tuple(kw[k])
        for k in (
            "retracted_length",
            "stroke_max",
            "piston_diameter",
            "rod_diameter",
            "constant_arm",
            "theta_at_retracted",
        ):
            if k in kw:
                kw[k] = float(kw[k])
        return cls(**kw)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["base_pivot"] = list(self.base_pivot)
        d["link_pivot"] = list(self.link_pivot)
        return d


def _length_raw(theta, g: LinkageGeometry):
    theta = np.asarray(theta, dtype=float)
    if g.kind == "constant_arm":
        # Stroke grows linearly with theta on a fixed lever.
        return g.retracted_length + g.constant_arm * (theta - g.theta_at_retracted)
    a, b = g.base_distance, g.link_distance
    gamma = theta + g.gamma_offset
    # Law of cosines in triangle O-A-B.
    return np.sqrt(a * a + b * b - 2.0 * a * b * np.cos(gamma))


# The rig's linkage (module docstring) and the paper's constant 0.29 m lever.
DEFAULT_GEOMETRY = LinkageGeometry()
PAPER_GEOMETRY = LinkageGeometry(kind="constant_arm")


def cylinder_length(theta, geometry: LinkageGeometry = DEFAULT_GEOMETRY):
    """Pin-to-pin cylinder length l(theta) [m]."""
    return _length_raw(theta, geometry)


def stroke(theta, geometry: LinkageGeometry = DEFAULT_GEOMETRY):
    """Rod extension s(theta) = l(theta) - retracted_length [m] (0 = fully retracted)."""
    return _length_raw(theta, geometry) - geometry.retracted_length


def moment_arm(theta, geometry: LinkageGeometry = DEFAULT_GEOMETRY):
    """Moment arm r(theta) = dl/dtheta [m]: hub torque per unit rod force (T = r F)."""
    theta = np.asarray(theta, dtype=float)
    if geometry.kind == "constant_arm":
        return np.full_like(theta, geometry.constant_arm)
    a, b = geometry.base_distance, geometry.link_distance
    gamma = theta + geometry.gamma_offset
    return a * b * np.sin(gamma) / _length_raw(theta, geometry)


def theta_from_length(length, geometry: LinkageGeometry = DEFAULT_GEOMETRY):
    """Inverse of :func:`cylinder_length` on the branch that contains theta in [0, pi/2].

    Raises LinkageError if a length is outside what the triangle can form.
    """
    length = np.asarray(length, dtype=float)
    if geometry.kind == "constant_arm":
        return geometry.theta_at_retracted + (length - geometry.retracted_length) / geometry.constant_arm
    a, b = geometry.base_distance, geometry.link_distance
    c = (a * a + b * b - length * length) / (2.0 * a * b)
    if np.any(~np.isfinite(c)) or np.any(np.abs(c) > 1.0 + 1e-12):
        raise LinkageError("cylinder length outside the range the linkage can form")
    gamma = np.arccos(np.clip(c, -1.0, 1.0))  # in [0, pi]: the branch with r > 0
    return gamma - geometry.gamma_offset


def theta_from_stroke(s, geometry: LinkageGeometry = DEFAULT_GEOMETRY):
    """theta(s) [rad] for a rod extension s [m] (inverse of :func:`stroke`)."""
    return theta_from_length(np.asarray(s, dtype=float) + geometry.retracted_length, geometry)


def rod_velocity(theta, theta_dot, geometry: LinkageGeometry = DEFAULT_GEOMETRY):
    """Rod extension speed ds/dt = r(theta) * theta_dot [m/s]."""
    return moment_arm(theta, geometry) * np.asarray(theta_dot, dtype=float)


def theta_dot_from_rod_velocity(theta, s_dot, geometry: LinkageGeometry = DEFAULT_GEOMETRY):
    """theta_dot [rad/s] from the rod speed [m/s]."""
    return np.asarray(s_dot, dtype=float) / moment_arm(theta, geometry)


def torque_from_force(theta, force, geometry: LinkageGeometry = DEFAULT_GEOMETRY):
    """Hub torque T = r(theta) F [N m] from the rod force F [N] (push positive)."""
    return moment_arm(theta, geometry) * np.asarray(force, dtype=float)


def force_from_torque(theta, torque, geometry: LinkageGeometry = DEFAULT_GEOMETRY):
    """Rod force F = T / r(theta) [N] for a hub torque T [N m]."""
    return np.asarray(torque, dtype=float) / moment_arm(theta, geometry)


def piston_area(geometry: LinkageGeometry = DEFAULT_GEOMETRY) -> float:
    """Pressurised piston area [m^2]."""
    return geometry.piston_area


def holding_pressure(theta, holding_torque, geometry: LinkageGeometry = DEFAULT_GEOMETRY):
    """Chamber pressure [Pa] that holds a hub torque [N m] at theta (friction aside)."""
    return force_from_torque(theta, holding_torque, geometry) / geometry.piston_area


def check_stroke_covers(
    theta_min: float, theta_max: float, geometry: LinkageGeometry = DEFAULT_GEOMETRY, n: int = 181
) -> None:
    """Raise LinkageError unless [theta_min, theta_max] stays inside the stroke with r > 0."""
    th = np.linspace(theta_min, theta_max, n)
    s = stroke(th, geometry)
    r = moment_arm(th, geometry)
    if np.any(r <= 0.0):
        raise LinkageError("moment arm changes sign inside the range: the cylinder could not raise the link there")
    if s.min() < -1e-12 or s.max() > geometry.stroke_max + 1e-12:
        raise LinkageError(
            f"theta range [{math.degrees(theta_min):.1f}, {math.degrees(theta_max):.1f}] deg needs stroke "
            f"[{s.min() * 1e3:.1f}, {s.max() * 1e3:.1f}] mm, cylinder has [0, {geometry.stroke_max * 1e3:.0f}] mm"
        )


def check_supply_pressure(
    supply_pressure: float,
    holding_torque: Callable[[np.ndarray], np.ndarray],
    geometry: LinkageGeometry = DEFAULT_GEOMETRY,
    theta_min: float = 0.0,
    theta_max: float = math.pi / 2,
    tank_pressure: float = 0.0,
    min_margin: float = 1.0,
    n: int = 181,
) -> dict[str, float]:
    """Check that the supply pressure holds the arm at every angle of the range.

    holding_torque: callable theta -> static hub torque [N m] (e.g.
    ``np.vectorize(model.holding_torque)``).  The usable pressure is the supply
    minus the tank pressure (the valve meters between them).  Raises LinkageError
    if supply / required < min_margin anywhere; returns the figures otherwise.
    """
    th = np.linspace(theta_min, theta_max, n)
    tau = np.asarray(holding_torque(th), dtype=float)
    p_req = np.maximum(holding_pressure(th, tau, geometry), 0.0) + tank_pressure
    i = int(np.argmax(p_req))
    margin = float(supply_pressure / p_req[i]) if p_req[i] > 0 else math.inf
    out = {
        "max_holding_pressure": float(p_req[i]),
        "theta_at_max": float(th[i]),
        "margin": margin,
        "supply_pressure": float(supply_pressure),
    }
    if margin < min_margin:
        raise LinkageError(
            f"supply {supply_pressure / 1e5:.0f} bar does not hold the arm: needs "
            f"{p_req[i] / 1e5:.1f} bar at theta = {math.degrees(th[i]):.1f} deg (margin {margin:.2f} < {min_margin})"
        )
    return out
