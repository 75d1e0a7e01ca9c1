"""Safety supervision of the 1 kHz loop.

What "safe" means here. The actuator is a single-acting cylinder holding a
20 kg payload at 4.5 m (~1.4 kN m at 0 deg). Letting oil out drops the arm;
pressurising raises it; a *closed* valve (spool centred, 0 V) traps the oil
and holds the load where it is (up to valve leakage, which lowers it slowly).
So the valve safe state is command 0, not "torque 0". In the plant's
ideal-torque mode there is no valve to close. A constant torque is no
equivalent of the trapped oil: the gravity torque falls as the arm rises, so a
constant holding torque runs the arm away from any angle it is not exactly
balanced at (issue 12: 30 deg -> the 90 deg stop in 3.2 s). The torque-mode
hold (``safe_torque = "hold"``) is therefore a conservative PD on the last
*trusted* angle (the last sample that passed every check of an armed cycle)
with the model's holding torque there as feed-forward, on fresh, finite,
in-range samples only; without such a sample, the feed-forward alone, for at most
``hold_blind_time``: then no command goes out, so that the drive's own watchdog locks the hub
(the closed valve) until fresh samples return (a sensor stream withheld for 16 s once ran the
feed-forward alone from 7 deg to the 90 deg stop).
``"zero"`` lets the arm fall and exists only for benches.

Faults latch: once in the safe state the controller stays there until a reset
(the ``~/reset`` service, or an acknowledged e-stop release) *and* the inputs
are healthy again; it then re-arms holding the measured angle. The e-stop is
engaged by any ``/e_stop`` true and released only after its configured source
published false and ``~/acknowledge_e_stop`` was called with the arm at rest
(``|theta_dot| < rest_speed`` for ``rest_time``) inside its range.
Exception: a stale or missing sensor stream, or a loop that does not hold its rate
(``TRANSIENT``), is a gap, not a verdict on the arm: the valve stays closed while it lasts and the controller
re-arms by itself, holding the measured angle, once fresh samples return.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from flexarm_node.config_params import param

# Faults that clear themselves when the condition goes away (see module docstring).
TRANSIENT = ("/joint_states stale", "no /joint_states received yet", "loop timing")


def deg_param(default_deg: float, description: str, unit: str = "deg", *, name: str, **metadata):
    """A field in radians whose ROS parameter ``name`` is in degrees: the default and the range
    are given in the parameter's unit, so the unit shown and the conversion cannot disagree."""
    return param(math.radians(default_deg), description, unit, name=name, ros="deg", **metadata)


@dataclass(frozen=True)
class SafetyLimits:
    # Parameters safety.<name> (flexarm_node.config_params); angles in degrees there.
    # 50 samples
    joint_timeout: float = param(0.05, "/joint_states older than this -> safe state", "s", range=(1e-4, 10.0))
    tip_timeout: float = param(
        0.02, "tracker older than this -> beam lost, estimator predicts (not a fault)", "s", range=(1e-4, 10.0)
    )
    # A tracker sample corrects the observer only while it is this close behind the joint sample
    # of the cycle: an old deflection taken as the present one drives the estimate (and the law's
    # root moment) off on a ringing link (50 ms is 28 deg of the 1.55 Hz mode). Older samples
    # still count as a live beam (no loss warning) until tip_timeout; the observer predicts.
    tip_fuse_lag: float = param(
        0.005,
        "tracker sample stamp at most this far behind the joint sample's -> fused, else the observer predicts",
        "s",
        range=(1e-4, 10.0),
    )
    tip_loss_limit: float = param(
        math.inf, "beam loss longer than this -> safe state (0: never)", "s", range=(0.0, 3600.0), ros="zero_is_inf"
    )
    # not a fault: the reference comes to rest by itself
    trajectory_timeout: float = field(default=math.inf, metadata={"ros": False})
    theta_min: float = deg_param(0.0, "lower joint limit", name="theta_min_deg", range=(-30.0, 120.0))
    theta_max: float = deg_param(90.0, "upper joint limit", name="theta_max_deg", range=(-30.0, 120.0))
    theta_margin: float = deg_param(
        2.0, "tolerance beyond the joint limits before a fault", name="theta_margin_deg", range=(0.01, 20.0)
    )
    tracking_error_limit: float = deg_param(
        5.0, "|theta_d - theta| beyond this -> safe state", name="tracking_error_limit_deg", range=(0.01, 90.0)
    )
    tau_limit: float = param(5000.0, "torque command saturation", "N m", range=(1.0, 1e6))
    # --- torque-mode safe hold and e-stop release (issue 12) ---
    hold_K_p: float = param(
        6000.0, "torque-mode safe hold: PD gain on the trusted angle (half the law's)", "N m/rad", range=(1.0, 1e7)
    )
    hold_K_d: float = param(
        3000.0, "torque-mode safe hold: damping (checked like the law's gains)", "N m s/rad", range=(1.0, 1e7)
    )
    hold_error_limit: float = deg_param(
        1.0, "the hold's P term acts on at most this error", name="hold_error_limit_deg", range=(0.01, 30.0)
    )
    hold_torque_band: float = param(
        1000.0, "the hold's PD correction around the feed-forward is clipped to this", "N m", range=(1.0, 1e6)
    )
    hold_blind_time: float = param(
        0.2,
        "torque-mode safe hold without a fresh sample (the feed-forward alone runs the arm away): after "
        "this long no command goes out and the drive's watchdog locks it (the closed valve) until "
        "fresh samples return",
        "s",
        range=(0.001, 60.0),
    )
    rest_speed: float = deg_param(
        0.5,
        "e-stop release: |theta_dot| below this counts as at rest",
        "deg/s",
        name="rest_speed_deg_s",
        range=(0.001, 90.0),
    )
    rest_time: float = param(0.5, "e-stop release: at rest inside the range for this long", "s", range=(0.001, 60.0))

    def validate(self) -> "SafetyLimits":
        for k in (
            "joint_timeout",
            "tip_timeout",
            "tip_fuse_lag",
            "theta_margin",
            "tracking_error_limit",
            "tau_limit",
            "hold_K_p",
            "hold_K_d",
            "hold_error_limit",
            "hold_torque_band",
            "hold_blind_time",
            "rest_speed",
            "rest_time",
        ):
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
            return (
                f"tracking error {math.degrees(e):.2f} deg beyond "
                f"{math.degrees(self.limits.tracking_error_limit):.2f} deg"
            )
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
            st.reasons = (
                [f"latched: {self.last_fault}"] if st.latched and self.last_fault not in faults else []
            ) + faults
            self._reset_requested = False if not e_stop else self._reset_requested
            return False
        if st.latched:
            if self._reset_requested:
                st.latched = False
                self._reset_requested = False
            else:
                st.reasons = [f"latched: {self.last_fault} (call ~/reset)"]
                return False
        st.armed = True
        st.reasons = []
        return True


class RestMonitor:
    """How long the arm has been at rest inside its range (for the e-stop release)."""

    def __init__(self, limits: SafetyLimits):
        self.limits = limits
        self.since = None  # time from which every sample was at rest and in range
        self.last = None  # (now, theta, theta_dot) of the newest sample

    def update(self, now: float, theta: float, theta_dot: float) -> None:
        lim = self.limits
        ok = (
            math.isfinite(theta)
            and math.isfinite(theta_dot)
            and abs(theta_dot) < lim.rest_speed
            and lim.theta_min <= theta <= lim.theta_max
        )
        if not ok:
            self.since = None
        elif self.since is None:
            self.since = now
        self.last = (now, theta, theta_dot)

    def verdict(self, now: float) -> str:
        """'' if at rest in range for rest_time (with a fresh sample), else why not."""
        lim = self.limits
        if self.last is None or now - self.last[0] > lim.joint_timeout:
            return "no fresh /joint_states sample"
        _, th, thd = self.last
        if not (lim.theta_min <= th <= lim.theta_max):
            return (
                f"arm outside its range (theta {math.degrees(th):.2f} deg, range "
                f"[{math.degrees(lim.theta_min):.1f}, {math.degrees(lim.theta_max):.1f}] deg)"
            )
        if self.since is None or now - self.since < lim.rest_time:
            return (
                f"arm not at rest (theta_dot {math.degrees(thd):.2f} deg/s; needs < "
                f"{math.degrees(lim.rest_speed):.2f} deg/s for {lim.rest_time:.2f} s)"
            )
        return ""
