"""1 kHz interpolation of the planner's 10 Hz desired trajectory.

The planner publishes a JointTrajectory (theta_d, theta_d_dot, theta_d_ddot
at time_from_start, on the plan's own time base, with look-ahead: see
docs/CONTRACTS.md) every 0.1 s. The controller needs
theta_d, theta_d_dot and theta_d_ddot at every 1 ms tick, and theta_d_ddot
enters the torque through I_m theta_d_ddot: a step there is a torque step.

So every segment is a quintic Hermite polynomial matching position, velocity
and acceleration at both knots (theta_d_ddot continuous, jerk bounded), and a
new trajectory is joined to the one being followed by a quintic blend from
the *current* interpolated (p, v, a) to the first new knot at least
``blend_time`` ahead (later if the blend would need more than
``blend_max_accel``): replanning never steps theta_d_ddot. A plan whose own
interpolant passes through the current reference (the same plan re-sent) is
followed from its knots exactly, with no blend. Past the last knot
the reference comes smoothly to rest (a quintic to v = a = 0 over
``stop_time``). With no trajectory at all the interpolator holds the angle it
was initialised with (the measured angle at start, or after a fault).

Times are float seconds on the controller's clock (ROS time, sim time in
lock-step mode).
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

import numpy as np

#: A plan whose interpolant matches the reference to these (rad, rad/s, rad/s^2) is
#: joined without a blend: only the same curve (to rounding) qualifies.
_JOIN_TOL = (1e-9, 1e-8, 1e-6)


class TrajectoryError(ValueError):
    """A desired trajectory was refused (the message says why)."""


def quintic_coeffs(p0, v0, a0, p1, v1, a1, T):
    """Coefficients c0..c5 of p(s) = sum c_k s^k on s in [0, T]."""
    T2, T3, T4, T5 = T * T, T**3, T**4, T**5
    c0, c1, c2 = p0, v0, 0.5 * a0
    dp = p1 - p0 - v0 * T - 0.5 * a0 * T2
    dv = v1 - v0 - a0 * T
    da = a1 - a0
    c3 = (10 * dp - 4 * dv * T + 0.5 * da * T2) / T3
    c4 = (-15 * dp + 7 * dv * T - da * T2) / T4
    c5 = (6 * dp - 3 * dv * T + 0.5 * da * T2) / T5
    return (c0, c1, c2, c3, c4, c5)


def _eval(c, s):
    c0, c1, c2, c3, c4, c5 = c
    p = c0 + s * (c1 + s * (c2 + s * (c3 + s * (c4 + s * c5))))
    v = c1 + s * (2 * c2 + s * (3 * c3 + s * (4 * c4 + s * 5 * c5)))
    a = 2 * c2 + s * (6 * c3 + s * (12 * c4 + s * 20 * c5))
    return p, v, a


@dataclass
class _Segment:
    t0: float
    t1: float
    c: tuple


class TrajectoryInterpolator:
    """theta_d(t), theta_d_dot(t), theta_d_ddot(t) [rad, rad/s, rad/s^2]."""

    def __init__(
        self,
        blend_time: float = 0.05,
        stop_time: float = 0.5,
        theta_min: float = -math.inf,
        theta_max: float = math.inf,
        blend_max_accel: float = math.inf,
    ):
        if not (blend_time > 0 and math.isfinite(blend_time)):
            raise ValueError(f"blend_time = {blend_time} s must be > 0")
        if not (stop_time > 0 and math.isfinite(stop_time)):
            raise ValueError(f"stop_time = {stop_time} s must be > 0")
        if not blend_max_accel > 0:
            raise ValueError(f"blend_max_accel = {blend_max_accel} rad/s^2 must be > 0")
        self.blend_time = float(blend_time)
        self.blend_max_accel = float(blend_max_accel)
        self.stop_time = float(stop_time)
        self.theta_min, self.theta_max = float(theta_min), float(theta_max)
        self._segments: list[_Segment] = []
        self._starts: list[float] = []
        self._hold = None  # (p,) once initialised
        self.has_trajectory = False

    @property
    def initialised(self) -> bool:
        return self._hold is not None or bool(self._segments)

    def hold(self, theta: float) -> None:
        """Drop any trajectory and hold theta [rad] (v = a = 0)."""
        if not math.isfinite(theta):
            raise TrajectoryError(f"cannot hold a non-finite angle {theta!r}")
        self._segments, self._starts = [], []
        self._hold = float(theta)
        self.has_trajectory = False

    def sample(self, t: float):
        """(theta_d, theta_d_dot, theta_d_ddot) at time t [s]."""
        if not self._segments:
            if self._hold is None:
                raise TrajectoryError("interpolator not initialised: call hold(theta) first")
            return self._hold, 0.0, 0.0
        i = bisect.bisect_right(self._starts, t) - 1
        if i < 0:
            i = 0
            t = self._segments[0].t0
        seg = self._segments[i]
        if t >= seg.t1:  # past the final (rest) segment: hold its end point
            p, _, _ = _eval(seg.c, seg.t1 - seg.t0)
            return p, 0.0, 0.0
        return _eval(seg.c, t - seg.t0)

    def set_trajectory(self, t_start: float, times, positions, velocities=None, accelerations=None, now=None):
        """Follow a new trajectory; knots at t_start + times[k].

        velocities/accelerations may be None or empty (then estimated from the
        positions by finite differences). Knots in the past or within
        blend_time of ``now`` are skipped; the first remaining one is reached
        by a blend from the current reference. Raises TrajectoryError (and
        keeps following the previous reference) on malformed input.
        """
        now = t_start if now is None else float(now)
        times = np.asarray(times, dtype=float).ravel()
        pos = np.asarray(positions, dtype=float).ravel()
        n = pos.size
        if n == 0 or times.size != n:
            raise TrajectoryError(f"trajectory needs one time per position (got {times.size} times, {n} positions)")
        if not math.isfinite(t_start):
            raise TrajectoryError("trajectory start time is not finite")
        vel = self._optional(velocities, n, "velocities")
        acc = self._optional(accelerations, n, "accelerations")
        for name, arr in (("time_from_start", times), ("positions", pos)):
            if not np.all(np.isfinite(arr)):
                raise TrajectoryError(f"trajectory {name} contain non-finite values")
        if n > 1 and np.any(np.diff(times) <= 0.0):
            raise TrajectoryError("trajectory time_from_start must be strictly increasing")
        if np.any(pos < self.theta_min) or np.any(pos > self.theta_max):
            raise TrajectoryError(
                f"trajectory leaves the joint range [{math.degrees(self.theta_min):.1f}, "
                f"{math.degrees(self.theta_max):.1f}] deg (min {math.degrees(pos.min()):.2f}, "
                f"max {math.degrees(pos.max()):.2f} deg)"
            )
        if vel is None:
            vel = np.gradient(pos, times) if n > 1 else np.zeros(1)
        if acc is None:
            acc = np.gradient(vel, times) if n > 1 else np.zeros(1)
        for name, arr in (("velocities", vel), ("accelerations", acc)):
            if not np.all(np.isfinite(arr)):
                raise TrajectoryError(f"trajectory {name} contain non-finite values")
        if not self.initialised:
            raise TrajectoryError("interpolator not initialised: hold(theta) before the first trajectory")
        tk = t_start + times
        p0, v0, a0 = self.sample(now)
        join = self._seamless_join(now, (p0, v0, a0), tk, pos, vel, acc)
        if join is not None:
            # The plan passes through the current reference (the same plan again, or one
            # that starts where the reference is): follow its knots exactly, no blend.
            tk, pos, vel, acc = tk[join:], pos[join:], vel[join:], acc[join:]
            if tk[0] <= now:
                now, (p0, v0, a0) = tk[0], (pos[0], vel[0], acc[0])
                tk, pos, vel, acc = tk[1:], pos[1:], vel[1:], acc[1:]
        else:
            keep = tk >= now + self.blend_time
            if not np.any(keep):
                # The whole trajectory is (nearly) past: blend to its last knot.
                tk, pos, vel, acc = np.array([now + self.blend_time]), pos[-1:], vel[-1:], acc[-1:]
            else:
                tk, pos, vel, acc = tk[keep], pos[keep], vel[keep], acc[keep]
                # A plan far from the reference (a late decision) is joined at a later knot,
                # so that the blend needs no more than blend_max_accel.
                j = self._gentle_join(now, (p0, v0, a0), tk, pos, vel, acc)
                tk, pos, vel, acc = tk[j:], pos[j:], vel[j:], acc[j:]
        ta = np.concatenate([[now], tk[:-1]])
        pa = np.concatenate([[p0], pos[:-1]])
        va = np.concatenate([[v0], vel[:-1]])
        aa = np.concatenate([[a0], acc[:-1]])
        C = np.stack(quintic_coeffs(pa, va, aa, pos, vel, acc, tk - ta), axis=1)
        segs = [_Segment(float(t0), float(t1), tuple(c)) for t0, t1, c in zip(ta, tk, C.tolist())]
        t_end, p_end, v_end, a_end = float(tk[-1]), float(pos[-1]), float(vel[-1]), float(acc[-1])
        # Come to rest beyond the last knot: the distance a constant deceleration
        # would need, so the rest segment does not overshoot wildly.
        T = self.stop_time
        p_rest = float(np.clip(p_end + 0.5 * v_end * T, self.theta_min, self.theta_max))
        segs.append(_Segment(t_end, t_end + T, quintic_coeffs(p_end, v_end, a_end, p_rest, 0.0, 0.0, T)))
        self._segments = segs
        self._starts = [s.t0 for s in segs]
        self.has_trajectory = True

    def _gentle_join(self, now, ref, tk, pos, vel, acc) -> int:
        """First knot a quintic blend from the reference reaches within blend_max_accel
        (the last knot if none does)."""
        if not math.isfinite(self.blend_max_accel):
            return 0
        s = np.linspace(0.0, 1.0, 21)
        for j in range(tk.size):
            T = tk[j] - now
            c = quintic_coeffs(*ref, pos[j], vel[j], acc[j], T)
            _, _, a = _eval(c, s * T)
            if np.max(np.abs(a)) <= max(self.blend_max_accel, abs(acc[j])):
                return j
        return tk.size - 1

    @staticmethod
    def _seamless_join(now, ref, tk, pos, vel, acc):
        """Index of the knot to follow the plan from without a blend, or None.

        The plan's own interpolant at ``now`` (the knot interval around it, or the
        hold before a first knot at rest) must equal the current reference: then
        the join is exact by construction."""
        p0, v0, a0 = ref
        n = tk.size
        i = int(np.searchsorted(tk, now, side="right")) - 1
        if i < 0:
            same = (
                abs(pos[0] - p0) < _JOIN_TOL[0]
                and vel[0] == 0.0
                and acc[0] == 0.0
                and abs(v0) < _JOIN_TOL[1]
                and abs(a0) < _JOIN_TOL[2]
            )
            return 0 if same else None
        if i >= n - 1:
            return None
        c = quintic_coeffs(pos[i], vel[i], acc[i], pos[i + 1], vel[i + 1], acc[i + 1], tk[i + 1] - tk[i])
        p, v, a = _eval(c, now - tk[i])
        if abs(p - p0) < _JOIN_TOL[0] and abs(v - v0) < _JOIN_TOL[1] and abs(a - a0) < _JOIN_TOL[2]:
            return i
        return None

    @staticmethod
    def _optional(arr, n, name):
        if arr is None:
            return None
        a = np.asarray(arr, dtype=float).ravel()
        if a.size == 0:
            return None
        if a.size != n:
            raise TrajectoryError(f"trajectory {name}: {a.size} values for {n} points")
        return a

    def finished(self, t: float) -> bool:
        """True when the reference is at rest at its end (or holding)."""
        return not self._segments or t >= self._segments[-1].t1
