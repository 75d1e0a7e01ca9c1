"""Actuation chain: hub torque -> cylinder force -> valve spool command.

The rig's actuator is a single-acting cylinder through a linkage
(``flexarm_model.linkage``): it pushes, it cannot pull, and the link comes
down by gravity when oil is let out. So:

1. F_d = tau / r(theta), with the linkage's moment arm r(theta) (or the
   paper's constant r = 0.29 m), clipped to [force_min, force_max] -- push
   only (force_min >= 0) and what the supply can give.
2. A PI force loop on the load-cell force F (the load cell sits on the rod):
   u = k_p (F_d - F) + k_i int(F_d - F) + k_v s_dot, where the rod-speed
   feedforward k_v s_dot (s_dot = r(theta) theta_dot) supplies the flow the
   motion needs so the loop only corrects what is left.
3. Saturation to [-1, 1] (+-10 V), anti-windup by back-calculation (the
   integral is bled by (u_sat - u_unsat)/k_p / tracking_time), and a rate
   limit on u [1/s].

In the plant's ideal-torque mode the torque goes straight through; this
chain only runs in hydraulic mode.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from flexarm_model import linkage
from flexarm_node.config_params import param


@dataclass(frozen=True)
class ForceLoopConfig:
    # Parameters force_loop.<name>; the valve/cylinder constants below are not parameters.
    # spool per newton of force error
    k_p: float = param(2e-4, "force loop P gain", "1/N", range=(1e-9, 1.0))
    k_i: float = param(2e-3, "force loop I gain", "1/(N s)", range=(0.0, 10.0))
    # A_p / (Q_N sqrt(2)) at p ~ p_s/2
    k_v: float = param(3.4, "rod-speed feedforward", "s/m", range=(0.0, 100.0))
    force_min: float = param(0.0, "minimum rod force (push only: >= 0)", "N", range=(0.0, 1e5))
    # ~ supply pressure x piston area
    force_max: float = param(12000.0, "maximum rod force", "N", range=(1.0, 1e6))
    # full travel in 10 ms at most
    rate_limit: float = param(200.0, "spool command rate limit", "1/s", range=(1.0, 1e5))
    tracking_time: float = field(default=0.05, metadata={"ros": False})  # s, anti-windup time constant
    u_limit: float = field(default=1.0, metadata={"ros": False})  # spool command saturation (+-10 V)
    # Flow linearisation: the valve's flow goes with sqrt of the metering-edge drop
    # (p_s - p raising, p - p_t lowering), so the same spool moves the force 2-4x
    # slower when lowering near 90 deg (low chamber pressure). Dividing by
    # sqrt(dp / dp_ref) keeps the loop gain uniform. 0 disables.
    supply_pressure: float = field(default=140e5, metadata={"ros": False})  # Pa
    tank_pressure: float = field(default=2e5, metadata={"ros": False})  # Pa
    piston_area: float = field(default=9.621e-4, metadata={"ros": False})  # m^2 (35 mm bore)
    max_flow_gain: float = field(default=4.0, metadata={"ros": False})  # cap of the linearisation factor

    def validate(self) -> "ForceLoopConfig":
        for k in (
            "k_p",
            "k_i",
            "k_v",
            "force_min",
            "force_max",
            "rate_limit",
            "tracking_time",
            "u_limit",
            "supply_pressure",
            "tank_pressure",
            "piston_area",
            "max_flow_gain",
        ):
            v = getattr(self, k)
            if not math.isfinite(v):
                raise ValueError(f"force loop: {k} = {v} must be finite")
        if self.k_p <= 0 or self.k_i < 0 or self.k_v < 0:
            raise ValueError("force loop: k_p must be > 0, k_i and k_v >= 0")
        if self.force_min < 0:
            raise ValueError(f"force loop: force_min = {self.force_min} N < 0: the cylinder cannot pull")
        if not self.force_max > self.force_min:
            raise ValueError("force loop: force_max must exceed force_min")
        if not (self.supply_pressure > self.tank_pressure >= 0 and self.piston_area > 0):
            raise ValueError("force loop: need supply_pressure > tank_pressure >= 0 and piston_area > 0")
        if self.max_flow_gain < 0:
            raise ValueError("force loop: max_flow_gain must be >= 0 (0 disables the flow linearisation)")
        if self.rate_limit <= 0 or self.tracking_time <= 0 or not (0 < self.u_limit <= 1.0):
            raise ValueError("force loop: rate_limit, tracking_time > 0 and 0 < u_limit <= 1 required")
        return self


class ForceLoop:
    """Hydraulic force loop at dt; state: integral [N s] and the last command."""

    def __init__(self, config: ForceLoopConfig = ForceLoopConfig(), geometry: linkage.LinkageGeometry = None):
        self.config = config.validate()
        self.geometry = geometry if geometry is not None else linkage.DEFAULT_GEOMETRY
        self.reset()

    def reset(self, u0: float = 0.0) -> None:
        """Bumpless restart from spool command u0 (0 = closed valve)."""
        self.integral = 0.0
        self.u = float(np.clip(u0, -self.config.u_limit, self.config.u_limit))
        self.force_demand = 0.0
        self.saturated = False

    def moment_arm(self, theta: float) -> float:
        return float(linkage.moment_arm(theta, self.geometry))

    def force_demand_for(self, tau: float, theta: float) -> float:
        c = self.config
        r = self.moment_arm(theta)
        if not (math.isfinite(r) and r > 1e-3):
            raise ValueError(f"moment arm r({theta:.3f} rad) = {r} m: outside the linkage's working range")
        return float(min(max(tau / r, c.force_min), c.force_max))

    def _flow_gain(self, u_sign_hint: float, F: float) -> float:
        c = self.config
        if c.max_flow_gain <= 0:
            return 1.0
        p = c.tank_pressure + max(F, 0.0) / c.piston_area  # chamber pressure from the load cell
        dp_ref = 0.5 * (c.supply_pressure - c.tank_pressure)  # both edges at hold, mid pressure
        dp = (c.supply_pressure - p) if u_sign_hint >= 0 else (p - c.tank_pressure)
        return min(math.sqrt(dp_ref / max(dp, 1.0)), c.max_flow_gain)

    def step(self, tau: float, theta: float, theta_dot: float, force_meas: float, dt: float) -> float:
        """One cycle: torque demand [N m], theta [rad], theta_dot [rad/s],
        load-cell force [N] -> spool command in [-1, 1]."""
        if not all(math.isfinite(v) for v in (tau, theta, theta_dot, force_meas, dt)) or dt <= 0:
            raise ValueError("force loop input not finite")
        c = self.config
        F_d = self.force_demand_for(tau, theta)
        err = F_d - force_meas
        s_dot = self.moment_arm(theta) * theta_dot
        u_unsat = (c.k_p * err + c.k_i * self.integral + c.k_v * s_dot) * self._flow_gain(u_sign_hint=err, F=force_meas)
        u_sat = min(max(u_unsat, -c.u_limit), c.u_limit)
        # Rate limit relative to the last command actually sent.
        du_max = c.rate_limit * dt
        u = min(max(u_sat, self.u - du_max), self.u + du_max)
        # Back-calculation: bleed the integral by what saturation/rate limit removed.
        if c.k_i > 0:
            self.integral += dt * (err + (u - u_unsat) / (c.k_i * c.tracking_time))
        self.saturated = u != u_unsat
        self.u = u
        self.force_demand = F_d
        return u
