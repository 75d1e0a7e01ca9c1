"""Motion planners behind one interface (ROS-free).

Every planner produces the desired joint trajectory θ_d(t) for the PDE (or
PID) controller, one 0.1 s planner interval at a time:

    planner.reset(theta0, theta_T, observation)   # start a move θ0 → θ_T [rad]
    seg = planner.step(observation)               # the next 0.1 s
    seg.t, seg.theta_d, seg.theta_d_dot, seg.theta_d_ddot   # [s], [rad], [rad/s], [rad/s^2]

``seg.t`` is the time since ``reset`` of each sample (``n_samples + 1``
points from the start to the end of the interval, both included, so that a
controller interpolating the segments sees no gap).

Planners:

* :class:`CubicPlanner` — the paper's cubic polynomial trajectory (CPT),
  θ_d = θ0 + Δ(3s² − 2s³), s = t/T, zero velocity at both ends. Its peak
  velocity is 1.5·Δ/T (at s = ½), so the duration is T = 1.5·|Δ|/θ̇_max: the
  CPT just reaches the planner's speed limit θ̇_max = 5 deg/s, as the SAC
  planner's action bound does (``min_duration_s`` keeps tiny moves from
  becoming steps).
* :class:`ShapedCubicPlanner` — classical input shaping (ZV or ZVD) of that
  CPT: θ_d = Σ A_k θ_cpt(t − t_k). The impulses are a convex combination, so
  the shaped path never exceeds θ̇_max or leaves [θ0, θ_T]; it ends
  ``shaper.duration`` later. Tuned from the first mode (ω_n, ζ).
* :class:`SACPlanner` — the trained policy: θ̇_d = θ̇_max·a, θ_d = ∫θ̇_d
  (paper eqs. 25–27). ``zoh``: θ̇_d held over the interval (the paper, θ̈_d =
  0, a velocity step each 0.1 s); ``foh`` (ours, the shipped policy): θ̇_d
  ramps from the previous command to the new one over the interval, so θ_d
  is C¹ and a change of command is a bounded θ̈_d, not an impulse. The
  policy's metadata says which one it was trained with (:func:`velocity_hold`
  is the one implementation, used by the training env too). A move ends when
  the arm is inside the reach band (:class:`ReachBand`, the env's terminal
  test): θ_d then holds.
"""

from __future__ import annotations

import abc
import dataclasses
import math
from typing import Callable, Sequence

import numpy as np

from flexarm_model.trajectory import cubic_trajectory  # noqa: F401  (the one CPT; re-exported)

from .observation import TIP_RATE_WINDOW_S

#: Planner interval [s] (10 Hz, paper Table "Parameters of the DRL agent").
PLANNER_DT_S = 0.1
#: Maximum desired joint speed [rad/s] (paper: 5 deg/s).
THETA_DOT_MAX_RAD_S = math.radians(5.0)
#: The joint's operating range [rad] (paper: [0°, 90°]).
THETA_MIN_RAD = 0.0
THETA_MAX_RAD = math.pi / 2
#: Half-width of the knot pair that brackets a jump of θ̈_d in a plan [s].
_BREAK_S = 1e-3


@dataclasses.dataclass(frozen=True)
class Observation:
    """What a planner may look at each interval (all SI, radians).

    Field names follow the paper's state s_t (eq. 24) minus e_T, which the
    planner forms from its target.
    """

    theta: float = float("nan")  # θ [rad]
    theta_dot: float = float("nan")  # θ̇ [rad/s]
    torque: float = float("nan")  # τ, hub torque [N m]
    tip_deflection: float = float("nan")  # ω(L) [m]
    tip_deflection_rate: float = float("nan")  # ω̇(L) [m/s]

    def as_array(self) -> np.ndarray:
        return np.array(
            [self.theta, self.theta_dot, self.torque, self.tip_deflection, self.tip_deflection_rate], dtype=float
        )

    def is_finite(self) -> bool:
        return bool(np.all(np.isfinite(self.as_array())))


@dataclasses.dataclass(frozen=True)
class Segment:
    """The desired trajectory over one planner interval."""

    t: np.ndarray  # time since reset [s]
    theta_d: np.ndarray  # [rad]
    theta_d_dot: np.ndarray  # [rad/s]
    theta_d_ddot: np.ndarray  # [rad/s^2]


class PlannerError(ValueError):
    """A planner was asked for something it must refuse (the message says why)."""


def validate_angle(name: str, value: float, lo: float = THETA_MIN_RAD, hi: float = THETA_MAX_RAD) -> float:
    """Return ``value`` as float or raise :class:`PlannerError` (non-finite or outside [lo, hi])."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise PlannerError(f"{name} must be a number in rad, got {value!r}") from None
    if not math.isfinite(v):
        raise PlannerError(f"{name} must be finite, got {v}")
    if not lo <= v <= hi:
        raise PlannerError(
            f"{name} = {v:.6g} rad ({math.degrees(v):.3f} deg) is outside "
            f"[{math.degrees(lo):.1f}, {math.degrees(hi):.1f}] deg"
        )
    return v


ACTION_HOLDS = ("zoh", "foh")


def velocity_hold(theta_d0, v_prev, v, tau, dt_s: float, hold: str):
    """θ_d, θ̇_d, θ̈_d over one interval for the commanded velocity ``v`` [rad/s].

    ``tau`` are the sample times in the interval [s] (0 … dt_s); arrays broadcast
    (e.g. (B, 1) commands with a (1, K) time axis). ``zoh`` holds ``v``;
    ``foh`` ramps linearly from ``v_prev`` (the previous command) to ``v`` and
    integrates the ramp exactly.
    """
    if hold == "zoh":
        vel = v + 0.0 * tau
        return theta_d0 + v * tau, vel, 0.0 * vel
    if hold == "foh":
        acc = (v - v_prev) / dt_s
        vel = v_prev + acc * tau
        return theta_d0 + v_prev * tau + 0.5 * acc * tau * tau, vel, acc + 0.0 * tau
    raise PlannerError(f"action hold must be one of {ACTION_HOLDS}, got {hold!r}")


@dataclasses.dataclass(frozen=True)
class ReachBand:
    """The reach test of the SAC task (paper eq. 28), on the *dynamic* tip motion.

    |e_T| < e_T_deg, |θ̇| < theta_dot_deg_s, |ω̇_dyn(L)| < omega_dot_cm_s and
    |ω_dyn(L)| < tip_deflection_mm, where ω_dyn = ω(L) − ω_s(θ) is the
    deflection minus the static sag (ω_s = −g_s cos θ). The deflection bound is
    ours: an instantaneous rate test alone passes at every turning point of a
    ringing tip.
    """

    e_T_deg: float = 0.1
    theta_dot_deg_s: float = 0.1
    omega_dot_cm_s: float = 1.0
    tip_deflection_mm: float = 1.0

    def holds(self, e_T_rad, theta_dot_rad_s, omega_dyn_m, omega_dot_dyn_m_s):
        """Elementwise: inside the band (arrays or floats)."""
        return (
            (np.abs(np.degrees(e_T_rad)) < self.e_T_deg)
            & (np.abs(np.degrees(theta_dot_rad_s)) < self.theta_dot_deg_s)
            & (np.abs(100.0 * np.asarray(omega_dot_dyn_m_s)) < self.omega_dot_cm_s)
            & (np.abs(1000.0 * np.asarray(omega_dyn_m)) < self.tip_deflection_mm)
        )


class Planner(abc.ABC):
    """One interface for every planner (see the module docstring)."""

    name = "planner"
    #: the window of the tip-rate fit of the planner's observation [s] (a SAC policy's own)
    tip_rate_window_s = TIP_RATE_WINDOW_S

    def __init__(
        self, dt_s: float = PLANNER_DT_S, n_samples: int = 10, theta_dot_max_rad_s: float = THETA_DOT_MAX_RAD_S
    ) -> None:
        if not (math.isfinite(dt_s) and dt_s > 0):
            raise PlannerError(f"dt_s must be > 0, got {dt_s}")
        if int(n_samples) < 1:
            raise PlannerError(f"n_samples must be >= 1, got {n_samples}")
        if not (math.isfinite(theta_dot_max_rad_s) and theta_dot_max_rad_s > 0):
            raise PlannerError(f"theta_dot_max_rad_s must be > 0, got {theta_dot_max_rad_s}")
        self.dt_s = float(dt_s)
        self.n_samples = int(n_samples)
        self.theta_dot_max_rad_s = float(theta_dot_max_rad_s)
        self.t_s = 0.0  # time since reset at the start of the next interval
        self.theta0 = float("nan")
        self.theta_T = float("nan")
        self.active = False

    def reset(self, theta0: float, theta_T: float, observation: Observation | None = None) -> None:
        """Start a move from θ0 to θ_T [rad]; both must lie in [0°, 90°]."""
        self.theta0 = validate_angle("theta0", theta0)
        self.theta_T = validate_angle("theta_T (target angle)", theta_T)
        self.t_s = 0.0
        self.active = True
        self._reset(observation)

    def _reset(self, observation: Observation | None) -> None:  # noqa: B027 - optional hook  # pragma: no cover - hook
        pass

    def _times(self) -> np.ndarray:
        return self.t_s + np.linspace(0.0, self.dt_s, self.n_samples + 1)

    def step(self, observation: Observation | None = None) -> Segment:
        """The desired trajectory over the next interval; advances the clock by dt."""
        if not self.active:
            raise PlannerError(f"{self.name}: step() before reset()")
        seg = self._step(observation)
        self.t_s += self.dt_s
        return seg

    @abc.abstractmethod
    def _step(self, observation: Observation | None) -> Segment: ...

    @abc.abstractmethod
    def done(self) -> bool:
        """True once θ_d has come to rest at θ_T for good."""

    def continuation(self) -> Segment | None:
        """What the plan does after the interval the last :meth:`step` returned
        (look-ahead published with it, docs/CONTRACTS.md), or None. The open-loop
        planners publish their whole plan instead (:meth:`CubicPlanner.knots_from`)."""
        return None


# --------------------------------------------------------------------------- CPT


def cubic_duration_s(
    delta_rad: float, theta_dot_max_rad_s: float = THETA_DOT_MAX_RAD_S, min_duration_s: float = 1.0
) -> float:
    """Duration of the CPT whose peak speed 1.5·|Δ|/T equals θ̇_max."""
    return max(1.5 * abs(delta_rad) / theta_dot_max_rad_s, min_duration_s)


class CubicPlanner(Planner):
    """The paper's cubic polynomial trajectory between two angles."""

    name = "cpt"

    def __init__(self, min_duration_s: float = 1.0, **kw) -> None:
        super().__init__(**kw)
        if not (math.isfinite(min_duration_s) and min_duration_s > 0):
            raise PlannerError(f"min_duration_s must be > 0, got {min_duration_s}")
        self.min_duration_s = float(min_duration_s)
        self.duration_s = float("nan")

    def _reset(self, observation: Observation | None) -> None:
        self.duration_s = cubic_duration_s(self.theta_T - self.theta0, self.theta_dot_max_rad_s, self.min_duration_s)

    def sample(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """θ_d, θ̇_d, θ̈_d at times t since reset."""
        return cubic_trajectory(t, self.theta0, self.theta_T, self.duration_s)

    @property
    def total_duration_s(self) -> float:
        return self.duration_s

    def _step(self, observation: Observation | None) -> Segment:
        t = self._times()
        return Segment(t, *self.sample(t))

    def done(self) -> bool:
        return self.active and self.t_s >= self.total_duration_s

    def breakpoints_s(self) -> np.ndarray:
        """Times where θ̈_d jumps (knots must sit there for exact interpolation)."""
        return np.array([0.0, self.duration_s])

    def knots_from(self, t_from: float) -> Segment:
        """The whole plan from plan time ``t_from`` [s] to its end, as knots: every
        ``dt_s`` on a grid fixed to the plan (so successive messages share their knots),
        the breakpoints, and the end. Between breakpoints θ_d is a cubic, which the
        controller's quintic Hermite interpolation reproduces exactly."""
        t_end = self.total_duration_s
        k0 = math.floor(min(max(t_from, 0.0), t_end) / self.dt_s + 1e-9)
        grid = np.arange(k0, math.ceil(t_end / self.dt_s) + 1) * self.dt_s
        # θ̈_d jumps at a breakpoint: a knot just before and just after it carry the
        # one-sided values, so the interpolated θ̈_d steps within 2 ms, never overshoots.
        bp = self.breakpoints_s()
        bp = np.concatenate([bp - _BREAK_S, bp + _BREAK_S])
        grid = grid[np.all(np.abs(grid[:, None] - bp[None, :]) > 1.5 * _BREAK_S, axis=1)]
        t = np.unique(np.round(np.concatenate([[0.0], grid, bp, [t_end]]), 9))
        t = t[t <= t_end + 1e-9]
        # From the last knot at or before the grid's first: a grid point between a breakpoint's
        # two knots was dropped, and a message that starts after ``now`` is blended into, not
        # followed (the interpolator follows a plan exactly only from a knot it has passed).
        first = max(int(np.searchsorted(t, k0 * self.dt_s + 1e-9, side="right")) - 1, 0)
        t = t[first:]
        pos, vel, acc = self.sample(t)
        # The last knot is the plan at rest. Rounded to the ns, the end time can fall inside the
        # last cubic, whose θ̈_d there is −6Δ/T²·A: the controller's stop segment beyond the last
        # knot then starts with that acceleration and θ_d dips past θ_T (9 mdeg on a 7° ZVD move).
        if t[-1] >= t_end - 1e-9:
            pos[-1], vel[-1], acc[-1] = self.theta_T, 0.0, 0.0
        return Segment(t, pos, vel, acc)


# ------------------------------------------------------------------ input shaping


@dataclasses.dataclass(frozen=True)
class InputShaper:
    """Impulse sequence (amplitudes sum to 1) at times ``times_s``."""

    kind: str
    amplitudes: np.ndarray
    times_s: np.ndarray
    omega_n_rad_s: float
    zeta: float

    @property
    def duration_s(self) -> float:
        return float(self.times_s[-1])

    @classmethod
    def design(cls, kind: str, omega_n_rad_s: float, zeta: float) -> "InputShaper":
        """ZV or ZVD shaper for a mode of natural frequency ω_n and damping ratio ζ.

        K = exp(−ζπ/√(1−ζ²)), damped half period T_d/2 = π/(ω_n√(1−ζ²))
        (Singer & Seering 1990): ZV = [1, K]/(1+K) at [0, T_d/2];
        ZVD = [1, 2K, K²]/(1+K)² at [0, T_d/2, T_d].
        """
        kind = str(kind).lower()
        if not (math.isfinite(omega_n_rad_s) and omega_n_rad_s > 0):
            raise PlannerError(f"shaper frequency must be > 0 rad/s, got {omega_n_rad_s}")
        if not (math.isfinite(zeta) and 0 <= zeta < 1):
            raise PlannerError(f"shaper damping ratio must be in [0, 1), got {zeta}")
        wd = omega_n_rad_s * math.sqrt(1.0 - zeta**2)
        half = math.pi / wd
        K = math.exp(-zeta * math.pi / math.sqrt(1.0 - zeta**2))
        if kind == "zv":
            a = np.array([1.0, K]) / (1.0 + K)
            t = np.array([0.0, half])
        elif kind == "zvd":
            a = np.array([1.0, 2.0 * K, K * K]) / (1.0 + K) ** 2
            t = np.array([0.0, half, 2.0 * half])
        else:
            raise PlannerError(f"unknown shaper kind {kind!r} (zv or zvd)")
        return cls(kind, a, t, float(omega_n_rad_s), float(zeta))

    def residual_vibration(self, omega_rad_s: float, zeta: float | None = None) -> float:
        """Residual vibration ratio V(ω) of the shaper on a mode (1 = unshaped)."""
        z = self.zeta if zeta is None else zeta
        wd = omega_rad_s * math.sqrt(1.0 - z**2)
        tn = self.times_s[-1]
        w = self.amplitudes * np.exp(-z * omega_rad_s * (tn - self.times_s))
        return float(math.hypot(np.sum(w * np.cos(wd * self.times_s)), np.sum(w * np.sin(wd * self.times_s))))


def shaped_cubic(t, theta0, theta_T, duration_s, shaper: InputShaper):
    """θ_d, θ̇_d, θ̈_d of the shaped CPT Σ A_k θ_cpt(t − t_k) (arguments broadcast): the ZV/ZVD
    planner's path and the residual task's reference."""
    t = np.asarray(t, dtype=float)
    shape = np.broadcast_shapes(t.shape, np.shape(theta0), np.shape(theta_T), np.shape(duration_s))
    pos, vel, acc = np.zeros(shape), np.zeros(shape), np.zeros(shape)
    for a, tk in zip(shaper.amplitudes, shaper.times_s):
        p, v, ac = cubic_trajectory(t - tk, theta0, theta_T, duration_s)
        pos += a * p
        vel += a * v
        acc += a * ac
    return pos, vel, acc


class ShapedCubicPlanner(CubicPlanner):
    """ZV/ZVD input shaping of the CPT."""

    def __init__(self, shaper: InputShaper, **kw) -> None:
        super().__init__(**kw)
        self.shaper = shaper
        self.name = shaper.kind

    def sample(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return shaped_cubic(t, self.theta0, self.theta_T, self.duration_s, self.shaper)

    @property
    def total_duration_s(self) -> float:
        return self.duration_s + self.shaper.duration_s

    def breakpoints_s(self) -> np.ndarray:
        tk = np.asarray(self.shaper.times_s, dtype=float)
        return np.concatenate([tk, tk + self.duration_s])


def first_mode(params, mode: str = "clamped") -> tuple[float, float]:
    """(ω_n [rad/s], ζ) of the mode the shaper is tuned to.

    ``clamped``: the first clamped–tip-mass mode of ``flexarm_model.modes``
    (hub held fixed). Under the PDE controller the hub is held stiffly
    (K_p = 12000 N m/rad against a link stiffness of order 3EI/L·L² ≈ 1e4
    N m/rad at the tip): docs/planner.md gives the ring frequency measured
    in closed loop, which is what this must match.
    ``pinned``: the hub-free (pinned, I_m) first mode from a modal model with
    the hub inertia, for reference.
    """
    from flexarm_model.modes import clamped_tip_mass_modes

    modes = clamped_tip_mass_modes(params, 1)
    if mode == "clamped":
        return float(modes.omega[0]), float(params.zeta)
    if mode == "pinned":
        # Free hub: the coupled hub+modes mass matrix [[J, b], [b, 1]] with
        # J = I_m + ∫ρA x² + M L², b = ∫ρA x φ + M L φ(L); stiffness diag(0, ω²).
        J = params.I_m + params.rigid_inertia
        b = float(modes.rhoA_x_int[0] + params.M * params.L * modes.tip[0])
        w1 = float(modes.omega[0])
        # det(K − λ M) = 0 with K = diag(0, w1²): λ = w1² J / (J − b²)
        return math.sqrt(w1**2 * J / (J - b * b)), float(params.zeta)
    raise PlannerError(f"unknown mode {mode!r} (clamped or pinned)")


# -------------------------------------------------------------------------- SAC


def residual_command(rate, a, residual_max: float, increment: float = 0.0, deadband: float = 0.0):
    """The residual task's δθ̇ for action(s) ``a`` in [-1, 1] [rad/s]: ``residual_max``·a, or with
    ``increment`` > 0 the last rate changed by at most ``increment``; within ±``residual_max``
    either way. ``deadband`` in [0, 1): |a| up to it means zero, beyond it the rest is rescaled to
    the full range (a policy must commit to act; a small drift of its output changes nothing).
    One function for the training env and the planner."""
    a = np.asarray(a, dtype=float)
    if deadband > 0:
        a = np.sign(a) * np.maximum(np.abs(a) - deadband, 0.0) / (1.0 - deadband)
    if increment > 0:
        return np.clip(rate + increment * a, -residual_max, residual_max)
    return residual_max * a


class SACPlanner(Planner):
    """Runs a trained policy: θ̇_d = θ̇_max·a each interval (``action_hold``), θ_d = ∫θ̇_d.

    ``policy`` maps the raw physical state s_t (see :mod:`flexarm_planner.observation`)
    to a velocity [rad/s] (the exported ONNX graph includes normalisation, tanh and
    scaling). ``task``: ``velocity`` (the paper) — that velocity is θ̇_d;
    ``residual_zvd`` (ours) — it is a residual δθ̇ (|δθ̇| ≤ ``residual_max_rad_s``)
    added to the ZVD-shaped CPT ``reference`` (a shaper tuned as the ZVD planner's):
    θ_d = θ_ref + ∫δθ̇, with |θ̇_d| ≤ θ̇_max at every decision. θ_d is kept inside
    [0°, 90°] as a safety net: the policy was trained to stay inside (R_failure), so
    this only acts on a fault. Once the measured state is inside ``reach`` (the
    training task's terminal test; ``static_tip_gain_m`` = g_s of the static sag
    ω_s = −g_s cos θ) the move is done and θ_d holds where it is.
    """

    name = "sac"

    def __init__(
        self,
        policy: Callable[[np.ndarray], np.ndarray],
        action_hold: str = "zoh",
        reach: ReachBand | None = None,
        static_tip_gain_m: float = 0.0,
        lookahead_s: float = 0.5,
        task: str = "velocity",
        reference: InputShaper | None = None,
        residual_max_rad_s: float = math.radians(1.0),
        residual_increment_rad_s: float = 0.0,
        residual_deadband: float = 0.0,
        tip_rate_window_s: float = TIP_RATE_WINDOW_S,
        **kw,
    ) -> None:
        super().__init__(**kw)
        if not (math.isfinite(tip_rate_window_s) and tip_rate_window_s > 0):
            raise PlannerError(f"tip_rate_window_s must be > 0, got {tip_rate_window_s}")
        self.tip_rate_window_s = float(tip_rate_window_s)
        if not (math.isfinite(lookahead_s) and lookahead_s >= 0):
            raise PlannerError(f"lookahead_s must be >= 0, got {lookahead_s}")
        self.lookahead_s = float(lookahead_s)
        if action_hold not in ACTION_HOLDS:
            raise PlannerError(f"action hold must be one of {ACTION_HOLDS}, got {action_hold!r}")
        if not math.isfinite(static_tip_gain_m):
            raise PlannerError(f"static_tip_gain_m must be finite, got {static_tip_gain_m}")
        if task not in ("velocity", "residual_zvd"):
            raise PlannerError(f"sac: unknown task {task!r} (velocity or residual_zvd)")
        if task == "residual_zvd" and reference is None:
            raise PlannerError("sac: the residual task needs its reference shaper")
        if not (math.isfinite(residual_max_rad_s) and residual_max_rad_s > 0):
            raise PlannerError(f"residual_max_rad_s must be > 0, got {residual_max_rad_s}")
        self.policy = policy
        self.action_hold = action_hold
        self.reach = reach or ReachBand()
        self.static_tip_gain_m = float(static_tip_gain_m)
        self.task = task
        self.reference = reference
        self.residual_max_rad_s = float(residual_max_rad_s)
        if not (math.isfinite(residual_increment_rad_s) and 0 <= residual_increment_rad_s <= residual_max_rad_s):
            raise PlannerError(f"residual_increment_rad_s must be in [0, residual max], got {residual_increment_rad_s}")
        self.residual_increment_rad_s = float(residual_increment_rad_s)
        if not (math.isfinite(residual_deadband) and 0 <= residual_deadband < 1):
            raise PlannerError(f"residual_deadband must be in [0, 1), got {residual_deadband}")
        self.residual_deadband = float(residual_deadband)
        self.theta_d = float("nan")
        self.last_theta_d_dot = 0.0
        self.reached = False
        self.ref_duration_s = float("nan")  # the reference CPT's duration
        self.offset = 0.0  # δθ [rad]
        self.residual_rate = 0.0  # δθ̇, last command [rad/s]

    def _reset(self, observation: Observation | None) -> None:
        # θ_d starts at θ0: the measured angle at rest (as in training) or, when
        # re-targeted mid-move, the current θ_d, so θ_d never steps; the ramp
        # starts from the last command so θ̇_d does not step either (for the residual
        # task the reference starts at rest, so the residual carries that command).
        self.theta_d = self.theta0
        self.reached = False
        self.ref_duration_s = cubic_duration_s(self.theta_T - self.theta0, self.theta_dot_max_rad_s)
        self.offset = 0.0
        self.residual_rate = self.last_theta_d_dot

    def reference_at(self, t_s) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """θ_ref, θ̇_ref, θ̈_ref at time(s) since reset (residual task)."""
        return shaped_cubic(t_s, self.theta0, self.theta_T, self.ref_duration_s, self.reference)

    def state(self, observation: Observation) -> np.ndarray:
        """The raw policy input for this decision (the task's state, observation module)."""
        from .observation import build_state

        o = observation
        s = build_state(self.theta_T, o.theta, o.theta_dot, o.torque, o.tip_deflection, o.tip_deflection_rate)
        if self.task == "residual_zvd":
            ref, ref_v, ref_a = (float(x) for x in self.reference_at(self.t_s))
            to_go = max(self.ref_duration_s + self.reference.duration_s - self.t_s, 0.0)
            s = np.concatenate([s, [ref - o.theta, ref_v, ref_a, self.offset, self.residual_rate, to_go]])
        return s

    def in_reach(self, observation: Observation) -> bool:
        g = self.static_tip_gain_m
        o = observation
        omega_dyn = o.tip_deflection + g * math.cos(o.theta)
        omega_dot_dyn = o.tip_deflection_rate - g * math.sin(o.theta) * o.theta_dot
        return bool(self.reach.holds(self.theta_T - o.theta, o.theta_dot, omega_dyn, omega_dot_dyn))

    def _decide(self, observation: Observation) -> float:
        v = float(np.asarray(self.policy(self.state(observation)[None, :].astype(np.float32))).reshape(-1)[0])
        if not math.isfinite(v):
            raise PlannerError("sac: the policy returned a non-finite velocity")
        return v

    def _step(self, observation: Observation | None) -> Segment:
        if observation is None or not observation.is_finite():
            raise PlannerError("sac: the observation is missing or not finite")
        ref_over = self.task != "residual_zvd" or self.t_s >= self.ref_duration_s + self.reference.duration_s - 1e-9
        if not self.reached and ref_over and self.in_reach(observation):
            self.reached = True
        tau = np.linspace(0.0, self.dt_s, self.n_samples + 1)
        if self.task == "residual_zvd" and not self.reached:
            # As the training env: r bounded, and |θ̇_ref + r| ≤ θ̇_max at the interval's end.
            # The policy's output is scaled to its action's bound (the residual or its increment).
            inc = self.residual_increment_rad_s
            bound = inc if inc > 0 else self.residual_max_rad_s
            a = min(max(self._decide(observation) / bound, -1.0), 1.0)
            r = float(residual_command(self.residual_rate, a, self.residual_max_rad_s, inc, self.residual_deadband))
            ref, ref_v, ref_a = self.reference_at(self.t_s + tau)  # tau ends at dt: the decision's end
            r = min(max(r, -self.theta_dot_max_rad_s - ref_v[-1]), self.theta_dot_max_rad_s - ref_v[-1])
            dp, dv, da = velocity_hold(self.offset, self.residual_rate, r, tau, self.dt_s, self.action_hold)
            pos, vel, acc = ref + dp, ref_v + dv, ref_a + da
            self.offset, self.residual_rate = float(dp[-1]), float(dv[-1])
        else:
            if self.reached:
                v = 0.0
            else:
                v = min(max(self._decide(observation), -self.theta_dot_max_rad_s), self.theta_dot_max_rad_s)
            pos, vel, acc = velocity_hold(self.theta_d, self.last_theta_d_dot, v, tau, self.dt_s, self.action_hold)
        clipped = (pos < THETA_MIN_RAD) | (pos > THETA_MAX_RAD)
        pos = np.clip(pos, THETA_MIN_RAD, THETA_MAX_RAD)
        vel = np.where(clipped, 0.0, vel)
        acc = np.where(clipped, 0.0, acc)
        self.theta_d = float(pos[-1])
        self.last_theta_d_dot = float(vel[-1])
        return Segment(self.t_s + tau, pos, vel, acc)

    def done(self) -> bool:
        return self.active and self.reached

    def continuation(self) -> Segment | None:
        """What the next decision continues from (called after :meth:`step`, so ``t_s`` is the
        next interval's start), for ``lookahead_s``: the last command θ̇_d
        held (velocity task) or the reference with the last residual rate held (residual task),
        inside [0°, 90°]; so a late decision is a small blend, not a stop of the reference."""
        if self.lookahead_s <= 0:
            return None
        n = max(1, int(round(self.lookahead_s / self.dt_s)))
        tau = np.linspace(0.0, self.lookahead_s, n + 1)[1:]
        if self.task == "residual_zvd" and not self.reached:
            ref, ref_v, ref_a = self.reference_at(self.t_s + tau)
            pos = ref + self.offset + self.residual_rate * tau
            vel, acc = ref_v + self.residual_rate, ref_a
        else:
            v = self.last_theta_d_dot
            if v == 0.0:
                return None
            pos, vel, acc = self.theta_d + v * tau, np.full_like(tau, v), np.zeros_like(tau)
        inside = (pos >= THETA_MIN_RAD) & (pos <= THETA_MAX_RAD)
        if not np.any(inside):
            return None
        return Segment(self.t_s + tau[inside], pos[inside], vel[inside], acc[inside])


def sac_settings_from_policy(policy) -> dict:
    """``action_hold`` and ``reach`` of the task a policy was trained on (its metadata).

    Policies exported before these settings existed were trained with the
    paper's zero-order hold and the rate-only reach test of 0.1 cm/s.
    """
    meta = getattr(policy, "metadata", None) or {}
    env = (meta.get("config") or {}).get("env") or {}
    return {
        "task": str(meta.get("task") or env.get("task") or "velocity"),
        "residual_max_rad_s": math.radians(float(env.get("residual_scale_deg_s", 1.0))),
        "residual_increment_rad_s": math.radians(float(env.get("residual_increment_deg_s", 0.0))),
        "residual_deadband": float(env.get("residual_deadband", 0.0)),
        "action_hold": env.get("action_hold", "zoh"),
        "tip_rate_window_s": float(env.get("tip_rate_window_s", TIP_RATE_WINDOW_S)),
        "reach": ReachBand(
            e_T_deg=float(env.get("reach_e_T_deg", 0.1)),
            theta_dot_deg_s=float(env.get("reach_theta_dot_deg_s", 0.1)),
            omega_dot_cm_s=float(env.get("reach_omega_dot_cm_s", 0.1)),
            tip_deflection_mm=float(env.get("reach_tip_deflection_mm", math.inf)),
        ),
    }


def static_tip_gain(params, n_modes: int = 3) -> float:
    """g_s [m] of the static sag ω_s(θ) = −g_s cos θ (flexarm_model)."""
    from flexarm_model import ArmModel

    return float(ArmModel(params, n_modes=n_modes).matrices.static_tip_gain)


def make_planner(
    kind: str,
    params=None,
    policy=None,
    shaper_mode: str = "clamped",
    shaper_omega_rad_s: float | None = None,
    shaper_zeta: float | None = None,
    **kw,
) -> Planner:
    """Build a planner by name: ``cpt``, ``zv``, ``zvd`` or ``sac``.

    The shapers are tuned from ``params`` (an ``ArmParams``) via
    :func:`first_mode`, unless ``shaper_omega_rad_s``/``shaper_zeta`` are given.
    """
    kind = str(kind).lower()
    if kind == "cpt":
        return CubicPlanner(**kw)
    if kind in ("zv", "zvd"):
        if shaper_omega_rad_s is None or shaper_zeta is None:
            if params is None:
                raise PlannerError(f"{kind}: need the arm parameters (or an explicit frequency) to tune the shaper")
            w, z = first_mode(params, shaper_mode)
            shaper_omega_rad_s = w if shaper_omega_rad_s is None else shaper_omega_rad_s
            shaper_zeta = z if shaper_zeta is None else shaper_zeta
        return ShapedCubicPlanner(InputShaper.design(kind, float(shaper_omega_rad_s), float(shaper_zeta)), **kw)
    if kind == "sac":
        if policy is None:
            raise PlannerError("sac: need a policy")
        gain = static_tip_gain(params) if params is not None else 0.0
        settings = sac_settings_from_policy(policy)
        if settings["task"] == "residual_zvd":
            if params is None:
                raise PlannerError("sac: the residual task needs the arm parameters to tune its ZVD reference")
            # The reference the policy was trained on: ZVD tuned to the clamped first mode.
            settings["reference"] = InputShaper.design("zvd", *first_mode(params, "clamped"))
        return SACPlanner(policy, static_tip_gain_m=gain, **settings, **kw)
    raise PlannerError(f"unknown planner {kind!r}: one of cpt, zv, zvd, sac")


def planner_kinds() -> Sequence[str]:
    return ("cpt", "zv", "zvd", "sac")
