"""Safety supervision of the 1 kHz loop.

What "safe" means here. The actuator is a single-acting cylinder holding a
20 kg payload at 4.5 m (~1.4 kN m at 0 deg). Letting oil out drops the arm;
pressurising raises it; a *closed* valve (spool centred, 0 V) traps the oil
and holds the load where it is (up to valve leakage, which lowers it slowly).
So the valve safe state is command 0, not "torque 0". In the plant's
ideal-torque mode there is no valve to close; the equivalent of the trapped
oil is the model's holding torque at the last trusted angle
(``safe_torque = "hold"``); ``"zero"`` lets the arm fall and exists only for
benches.

Faults latch: once in the safe state the controller stays there until a reset
(the ``~/reset`` service, or clearing ``/e_stop`` after it was set) *and* the
inputs are healthy again; it then re-arms holding the measured angle.
Exception: a stale or missing sensor stream (``TRANSIENT``) is a gap, not a
verdict on the arm: the valve stays closed while it lasts and the controller
re-arms by itself, holding the measured angle, once fresh samples return.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field


# Faults that clear themselves when the condition goes away (see module docstring).
TRANSIENT = ("/joint_states stale", "no /joint_states received yet")


@dataclass(frozen=True)
class SafetyLimits:
    # Parameters safety.<name> (flexarm_driver.config_params); angles in degrees there.
    joint_timeout: float = field(default=0.05, metadata={  # 50 samples
        "description": "/joint_states older than this -> safe state", "unit": "s", "range": (1e-4, 10.0)})
    tip_timeout: float = field(default=0.02, metadata={
        "description": "tracker older than this -> beam lost, estimator predicts (not a fault)", "unit": "s",
        "range": (1e-4, 10.0)})
    tip_loss_limit: float = field(default=math.inf, metadata={
        "description": "beam loss longer than this -> safe state (0: never)", "unit": "s",
        "range": (0.0, 3600.0), "ros": "zero_is_inf"})
    # not a fault: the reference comes to rest by itself
    trajectory_timeout: float = field(default=math.inf, metadata={"ros": False})
    theta_min: float = field(default=0.0, metadata={
        "param": "theta_min_deg", "ros": "deg", "description": "lower joint limit", "unit": "deg",
        "range": (-30.0, 120.0)})
    theta_max: float = field(default=math.pi / 2, metadata={
        "param": "theta_max_deg", "ros": "deg", "description": "upper joint limit", "unit": "deg",
        "range": (-30.0, 120.0)})
    theta_margin: float = field(default=math.radians(2.0), metadata={
        "param": "theta_margin_deg", "ros": "deg", "description": "tolerance beyond the joint limits before a fault",
        "unit": "deg", "range": (0.01, 20.0)})
    tracking_error_limit: float = field(default=math.radians(5.0), metadata={
        "param": "tracking_error_limit_deg", "ros": "deg", "description": "|theta_d - theta| beyond this -> safe state",
        "unit": "deg", "range": (0.01, 90.0)})
    tau_limit: float = field(default=5000.0, metadata={
        "description": "torque command saturation", "unit": "N m", "range": (1.0, 1e6)})

    def validate(self) -> "SafetyLimits":
        for k in ("joint_timeout", "tip_timeout", "theta_margin", "tracking_error_limit", "tau_limit"):
            v = getattr(self, k)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"safety: {k} = {v} must be finite and > 0")
        for k in ("tip_loss_limit", "trajectory_timeout"):
            if not getattr(self, k) > 0:
                raise ValueError(f"safety: {k} must be > 0 (inf disables)")
        if not (math.isfinite(self.theta_min) and math.isfinite(self.theta_max) and self.theta_min < self.theta_max):
            raise ValueError("safety: need finite theta_min < theta_max")
        return self


@dataclass
class SafetyState:
    armed: bool = False
    latched: bool = False
    reasons: list = field(default_factory=list)  # why we are safe (latched reasons first)
    fault_count: int = 0


class SafetySupervisor:
    """Decides each cycle whether the law's output may reach the actuator."""

    def __init__(self, limits: SafetyLimits = SafetyLimits()):
        self.limits = limits.validate()
        self.state = SafetyState()
        self._reset_requested = False
        self.last_fault: str = ""

    def request_reset(self) -> None:
        self._reset_requested = True

    def input_faults(self, now: float, joint, e_stop: bool) -> list[str]:
        """Faults visible before the law runs. joint: (theta, theta_dot, effort, t_recv) or None."""
        lim = self.limits
        out = []
        if e_stop:
            out.append("e-stop active")
        if joint is None:
            out.append("no /joint_states received yet")
            return out
        theta, theta_dot, effort, t_recv = joint[:4]
        age = now - t_recv
        if age > lim.joint_timeout:
            out.append(f"/joint_states stale ({age * 1e3:.1f} ms > {lim.joint_timeout * 1e3:.1f} ms)")
        if not (math.isfinite(theta) and math.isfinite(theta_dot)):
            out.append(f"/joint_states non-finite (theta={theta!r}, theta_dot={theta_dot!r})")
        elif not (lim.theta_min - lim.theta_margin <= theta <= lim.theta_max + lim.theta_margin):
            out.append(
                f"theta {math.degrees(theta):.2f} deg outside [{math.degrees(lim.theta_min):.1f}, "
                f"{math.degrees(lim.theta_max):.1f}] deg (+-{math.degrees(lim.theta_margin):.1f})"
            )
        if effort is not None and not math.isfinite(effort):
            out.append(f"measured torque (load cell) non-finite ({effort!r})")
        return out

    def tracking_fault(self, e: float) -> str | None:
        if not math.isfinite(e):
            return "tracking error non-finite"
        if abs(e) > self.limits.tracking_error_limit:
            return (f"tracking error {math.degrees(e):.2f} deg beyond "
                    f"{math.degrees(self.limits.tracking_error_limit):.2f} deg")
        return None

    def decide(self, faults: list[str], e_stop: bool) -> bool:
        """Update the latch with this cycle's faults; True -> run the law (armed)."""
        st = self.state
        if faults:
            latching = [f for f in faults if not f.startswith(TRANSIENT)]
            if st.armed and latching:
                st.latched = True
                st.fault_count += 1
                self.last_fault = "; ".join(latching)
            st.armed = False
            if st.armed:
                st.fault_count += 1 if not latching else 0
            st.reasons = ([f"latched: {self.last_fault}"] if st.latched and self.last_fault not in faults
                          else []) + faults
            self._reset_requested = False if not e_stop else self._reset_requested
            return False
        if st.latched:
            if self._reset_requested:
                st.latched = False
                self._reset_requested = False
            else:
                st.reasons = [f"latched: {self.last_fault} (call ~/reset or cycle /e_stop)"]
                return False
        st.armed = True
        st.reasons = []
        return True
