"""Vibration and tracking metrics of one run (ROS-free, numpy only).

Shared by ``flexarm evaluate`` (planner), ``flexarm analyze`` (bags) and
``flexarm reproduce``. Every function takes plain numpy time series on one
common time base ``t`` [s]; signal names follow the paper:

- ``theta`` θ [rad], ``theta_dot`` θ̇ [rad/s], ``theta_d`` θ_d [rad] (desired),
  ``theta_T`` θ_T [rad] (target, piecewise constant, NaN before the first one)
- ``tip_deflection`` ω(L,t) [m], ``tip_deflection_rate`` ω̇(L,t) [m/s]
- ``torque`` τ [N·m] (commanded or measured hub torque)

Raw versus dynamic vibration (docs/analysis.md): the static gravity sag of the tip changes with θ (≈ −0.117 m·cos θ on
the rig), so the raw ω̇(L) of a slow, vibration-free move is of the order of
mm/s. Every vibration figure therefore exists twice:

- *raw*: ω(L), ω̇(L) as measured/simulated (what the paper's plots show);
- *dynamic*: ω_dyn = ω(L) − ω_s(θ), with ω_s the static tip deflection at
  the current θ (from the beam model), and its rate
  ω̇_dyn = ω̇(L) − ω_s'(θ)·θ̇.

RMSE values are time-weighted (trapezoidal rule: sqrt(∫x² dt / T)), so that
non-uniformly sampled bag data give the continuous-time value; on a uniform
grid this equals the usual sample RMSE up to the end-point weights.

Settling time (per move, see :func:`segment_moves`): measured from the move's
start (the instant θ_T changes) to the last instant within the move's window
(until the next move or the end of data) at which |ω_dyn| > ``band_deflection``
(default 1 mm) or |e_T| = |θ_T − θ| > ``band_angle`` (default 0.1°); after it
both stay inside their bands until the window ends. NaN when the run is still
outside a band at the window's last sample (not settled). ``settling_after_motion``
is the same instant measured from the motion's nominal end, the first time
|θ_T − θ_d| ≤ ``band_angle`` (needs θ_d).

Energy: ``hub_work_abs`` = ∫|τ·θ̇| dt [J], the absolute mechanical work done
at the hub (not the hydraulic energy drawn from the supply).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Callable, Optional, Sequence, Union

import numpy as np

__all__ = [
    "Move",
    "MoveMetrics",
    "RunMetrics",
    "StaticDeflection",
    "time_rmse",
    "segment_moves",
    "static_deflection_interpolant",
    "dynamic_tip_deflection",
    "dynamic_tip_deflection_rate",
    "settling_time",
    "tracking_rmse",
    "peak_abs",
    "hub_work_abs",
    "compute_metrics",
]

# A static tip deflection: either a callable ω_s(θ) [m] (vectorised over a θ
# array) or an array already evaluated on the run's θ samples.
StaticDeflection = Union[Callable[[np.ndarray], np.ndarray], np.ndarray, None]

DEFAULT_BAND_DEFLECTION_M = 1.0e-3
DEFAULT_BAND_ANGLE_RAD = math.radians(0.1)
DEFAULT_TARGET_TOL_RAD = 1.0e-6


def _as_1d(name: str, x, n: Optional[int] = None) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.ndim != 1:
        raise ValueError(f"{name} must be 1-D, got shape {a.shape}")
    if n is not None and a.shape[0] != n:
        raise ValueError(f"{name} has {a.shape[0]} samples, t has {n}")
    return a


def _check_time(t) -> np.ndarray:
    t = _as_1d("t", t)
    if t.size and not np.all(np.isfinite(t)):
        raise ValueError("t contains NaN or inf")
    if t.size > 1 and np.any(np.diff(t) < 0):
        raise ValueError("t must be non-decreasing")
    return t


def time_rmse(t, x) -> float:
    """Time-weighted RMSE sqrt(∫x² dt / T) over the finite samples of ``x``.

    Samples where ``x`` is NaN are left out (with their intervals), so a gap in a
    measurement does not count as zero. NaN if fewer than 2 finite samples or
    zero duration.
    """
    t = _check_time(t)
    x = _as_1d("x", x, t.size)
    ok = np.isfinite(x)
    if ok.sum() < 2:
        return float("nan")
    # Only intervals whose two end samples are both valid contribute.
    both = ok[:-1] & ok[1:]
    dt = np.diff(t)[both]
    T = dt.sum()
    if T <= 0:
        return float("nan")
    x2 = x * x
    integral = (0.5 * (x2[:-1] + x2[1:]))[both] @ dt
    return float(math.sqrt(integral / T))


def peak_abs(x) -> float:
    """max |x| over finite samples (NaN if none)."""
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    return float(np.max(np.abs(x))) if x.size else float("nan")


def hub_work_abs(t, torque, theta_dot) -> float:
    """∫|τ θ̇| dt [J], trapezoidal, over intervals where both are finite."""
    t = _check_time(t)
    p = np.abs(_as_1d("torque", torque, t.size) * _as_1d("theta_dot", theta_dot, t.size))
    ok = np.isfinite(p)
    both = ok[:-1] & ok[1:]
    if not both.any():
        return float("nan")
    return float((0.5 * (p[:-1] + p[1:]))[both] @ np.diff(t)[both])


def tracking_rmse(t, theta_d, theta) -> float:
    """Time-weighted RMSE of e = θ_d − θ [rad] (``math.degrees`` for tables)."""
    return time_rmse(t, np.asarray(theta_d, float) - np.asarray(theta, float))


# --------------------------------------------------------------------- static


def static_deflection_interpolant(
    static_tip_deflection: Callable[[float], float],
    theta_min: float = -math.radians(5.0),
    theta_max: float = math.radians(95.0),
    n: int = 201,
) -> Callable[[np.ndarray], np.ndarray]:
    """Tabulate a scalar ω_s(θ) (e.g. ``ArmModel(p).static_tip_deflection``) once
    on a θ grid and return a cheap vectorised interpolant (cubic in θ, exact on
    the grid; clamped outside [theta_min, theta_max])."""
    from scipy.interpolate import CubicSpline

    if not (theta_max > theta_min) or n < 4:
        raise ValueError("need theta_max > theta_min and n >= 4")
    grid = np.linspace(theta_min, theta_max, n)
    vals = np.array([float(static_tip_deflection(float(th))) for th in grid])
    if not np.all(np.isfinite(vals)):
        raise ValueError("static_tip_deflection returned NaN/inf on the grid")
    spline = CubicSpline(grid, vals)

    def f(theta):
        th = np.clip(np.asarray(theta, dtype=float), theta_min, theta_max)
        return spline(th)

    f.derivative = lambda theta: spline(  # type: ignore[attr-defined]
        np.clip(np.asarray(theta, dtype=float), theta_min, theta_max), 1
    )
    return f


def _eval_static(static: StaticDeflection, theta: np.ndarray) -> Optional[np.ndarray]:
    if static is None:
        return None
    if callable(static):
        s = np.asarray(static(theta), dtype=float)
        if s.shape != theta.shape:  # a scalar-only callable: evaluate per sample
            s = np.array([float(static(float(v))) for v in theta])
        return s
    return _as_1d("static tip deflection", static, theta.size)


def _static_slope(static: StaticDeflection, theta: np.ndarray, s: np.ndarray) -> np.ndarray:
    """dω_s/dθ at the run's θ samples (analytic if the interpolant offers it,
    else a central difference of the callable, else ds/dθ along the samples)."""
    if callable(static):
        d = getattr(static, "derivative", None)
        if d is not None:
            return np.asarray(d(theta), dtype=float)
        h = 1e-4
        return (_eval_static(static, theta + h) - _eval_static(static, theta - h)) / (2 * h)
    # Array given: only the samples exist; differentiate along θ where it moves.
    dth = np.gradient(theta)
    ds = np.gradient(s)
    with np.errstate(divide="ignore", invalid="ignore"):
        slope = np.where(np.abs(dth) > 1e-12, ds / dth, 0.0)
    return slope


def dynamic_tip_deflection(theta, tip_deflection, static: StaticDeflection) -> np.ndarray:
    """ω_dyn = ω(L) − ω_s(θ) [m]."""
    theta = _as_1d("theta", theta)
    w = _as_1d("tip_deflection", tip_deflection, theta.size)
    s = _eval_static(static, theta)
    if s is None:
        raise ValueError("dynamic deflection needs a static deflection")
    return w - s


def dynamic_tip_deflection_rate(
    t,
    theta,
    tip_deflection,
    static: StaticDeflection,
    tip_deflection_rate=None,
    theta_dot=None,
) -> np.ndarray:
    """ω̇_dyn [m/s]: ω̇(L) − ω_s'(θ)·θ̇ when ω̇(L) is given (θ̇ from ``theta_dot``
    or differentiated), else the time derivative of ω_dyn (np.gradient)."""
    t = _check_time(t)
    theta = _as_1d("theta", theta, t.size)
    if tip_deflection_rate is None:
        wd = dynamic_tip_deflection(theta, tip_deflection, static)
        return np.gradient(wd, t) if t.size > 1 else np.full_like(wd, np.nan)
    wdot = _as_1d("tip_deflection_rate", tip_deflection_rate, t.size)
    if theta_dot is None:
        theta_dot = np.gradient(theta, t) if t.size > 1 else np.zeros_like(theta)
    theta_dot = _as_1d("theta_dot", theta_dot, t.size)
    s = _eval_static(static, theta)
    if s is None:
        raise ValueError("dynamic deflection rate needs a static deflection")
    return wdot - _static_slope(static, theta, s) * theta_dot


# ---------------------------------------------------------------------- moves


@dataclass(frozen=True)
class Move:
    """One commanded move: θ_T changes to ``theta_target`` at ``t_start``; the
    move's window ends at ``t_end`` (next move or end of data)."""

    index: int
    i_start: int
    i_end: int  # exclusive sample index
    t_start: float
    t_end: float
    theta_from: float  # θ at t_start [rad]
    theta_target: float  # θ_T [rad]


def segment_moves(t, theta_T, theta=None, tol: float = DEFAULT_TARGET_TOL_RAD) -> list[Move]:
    """Moves from changes of the piecewise-constant θ_T (NaN = no target yet).

    A move starts at the first finite θ_T and at every sample where θ_T differs
    from the previous finite value by more than ``tol`` (a re-published equal
    target is not a move). The first target counts as a move only if it differs
    from θ at that instant by more than ``tol`` (when θ is given).
    """
    t = _check_time(t)
    th_T = _as_1d("theta_T", theta_T, t.size)
    th = None if theta is None else _as_1d("theta", theta, t.size)
    fin = np.flatnonzero(np.isfinite(th_T))
    if fin.size == 0:
        return []
    # vectorised: a change between consecutive finite targets (bags are long)
    starts = [int(i) for i in fin[1:][np.abs(np.diff(th_T[fin])) > tol]]
    i0 = int(fin[0])
    if th is None or abs(th_T[i0] - th[i0]) > tol:
        starts.insert(0, i0)
    moves = []
    for k, i0 in enumerate(starts):
        i1 = starts[k + 1] if k + 1 < len(starts) else t.size
        moves.append(
            Move(
                index=k,
                i_start=i0,
                i_end=i1,
                t_start=float(t[i0]),
                t_end=float(t[i1 - 1]),
                theta_from=float(th[i0]) if th is not None else float("nan"),
                theta_target=float(th_T[i0]),
            )
        )
    return moves


def settling_time(
    t,
    e_T,
    omega_dyn=None,
    t_ref: Optional[float] = None,
    band_angle: float = DEFAULT_BAND_ANGLE_RAD,
    band_deflection: float = DEFAULT_BAND_DEFLECTION_M,
) -> float:
    """Time from ``t_ref`` (default t[0]) to the last sample outside a band,
    after which |e_T| ≤ band_angle and |ω_dyn| ≤ band_deflection hold to the end
    of the arrays. NaN if the last sample is outside (not settled) or no data.
    NaN samples count as outside (unknown is not settled)."""
    t = _check_time(t)
    if t.size == 0:
        return float("nan")
    e = _as_1d("e_T", e_T, t.size)
    out = ~(np.abs(e) <= band_angle)
    if omega_dyn is not None:
        w = _as_1d("omega_dyn", omega_dyn, t.size)
        out |= ~(np.abs(w) <= band_deflection)
    t0 = float(t[0]) if t_ref is None else float(t_ref)
    if out[-1]:
        return float("nan")
    bad = np.flatnonzero(out)
    if bad.size == 0:
        return 0.0 if t_ref is None else max(0.0, float(t[0]) - t0)
    # The run is inside the bands from the sample after the last violation.
    return float(t[bad[-1] + 1]) - t0


# -------------------------------------------------------------------- results


@dataclass
class MoveMetrics:
    index: int
    t_start: float
    theta_from_deg: float
    theta_target_deg: float
    settling_time: float  # s from move start (NaN: not settled)
    motion_end_time: float  # s from move start, first |θ_T−θ_d| ≤ band (NaN if unknown)
    settling_after_motion: float  # s after the nominal motion end
    max_dynamic_deflection_during: float  # m, max |ω_dyn| from start to motion end
    max_dynamic_deflection_after: float  # m, max |ω_dyn| after motion end
    max_tip_deflection_raw: float  # m, max |ω(L)| in the move window
    final_error_deg: float  # |θ_T − θ| at the window's end


@dataclass
class RunMetrics:
    """Metrics of a run; NaN where the needed signal is absent (see ``missing``)."""

    duration: float = float("nan")
    tip_rate_rmse_raw: float = float("nan")  # m/s, RMSE of ω̇(L)
    tip_rate_rmse_dynamic: float = float("nan")  # m/s, RMSE of ω̇_dyn
    max_tip_deflection_raw: float = float("nan")  # m, max |ω(L)|
    max_tip_deflection_dynamic: float = float("nan")  # m, max |ω_dyn|
    tracking_rmse_deg: float = float("nan")  # RMSE of θ_d − θ
    max_tracking_error_deg: float = float("nan")
    peak_torque: float = float("nan")  # N·m, max |τ|
    max_torque_step: float = float("nan")  # N·m, max |τ_k − τ_{k−1}|
    hub_work_abs: float = float("nan")  # J, ∫|τ θ̇| dt
    settling_time_max: float = float("nan")  # s, worst move (NaN if any move unsettled)
    n_moves: int = 0
    n_unsettled: int = 0
    moves: list = field(default_factory=list)
    missing: list = field(default_factory=list)  # human-readable notes

    def to_dict(self) -> dict:
        d = asdict(self)

        # JSON has no NaN: None means "not available".
        def clean(v):
            if isinstance(v, float) and not math.isfinite(v):
                return None
            if isinstance(v, dict):
                return {k: clean(x) for k, x in v.items()}
            if isinstance(v, list):
                return [clean(x) for x in v]
            return v

        return clean(d)


def compute_metrics(
    t: Sequence[float],
    theta: Sequence[float],
    *,
    theta_dot=None,
    theta_d=None,
    theta_T=None,
    tip_deflection=None,
    tip_deflection_rate=None,
    torque=None,
    static_tip_deflection: StaticDeflection = None,
    band_angle: float = DEFAULT_BAND_ANGLE_RAD,
    band_deflection: float = DEFAULT_BAND_DEFLECTION_M,
    target_tol: float = DEFAULT_TARGET_TOL_RAD,
) -> RunMetrics:
    """All metrics of one run on a common time base. Optional signals may be
    None (their metrics stay NaN and a note goes into ``missing``)."""
    t = _check_time(t)
    n = t.size
    theta = _as_1d("theta", theta, n)
    opt = {}
    for name, v in (
        ("theta_dot", theta_dot),
        ("theta_d", theta_d),
        ("theta_T", theta_T),
        ("tip_deflection", tip_deflection),
        ("tip_deflection_rate", tip_deflection_rate),
        ("torque", torque),
    ):
        opt[name] = None if v is None else _as_1d(name, v, n)
    m = RunMetrics()
    if n < 2:
        m.missing.append("fewer than 2 samples: no metrics")
        return m
    m.duration = float(t[-1] - t[0])
    w, wdot = opt["tip_deflection"], opt["tip_deflection_rate"]
    if opt["theta_dot"] is None:
        opt["theta_dot"] = np.gradient(theta, t)
    if wdot is not None and np.isfinite(wdot).sum() < 2:
        wdot = None
    if wdot is None and w is not None:
        m.missing.append("tip_deflection_rate absent: ω̇(L) differentiated from ω(L)")
        wdot = np.gradient(w, t)
    if wdot is not None:
        m.tip_rate_rmse_raw = time_rmse(t, wdot)
    w_dyn = None
    if w is None:
        m.missing.append("tip_deflection absent: no vibration metrics")
    else:
        m.max_tip_deflection_raw = peak_abs(w)
        if static_tip_deflection is None:
            m.missing.append("no static deflection model: dynamic vibration metrics not computed")
        else:
            w_dyn = dynamic_tip_deflection(theta, w, static_tip_deflection)
            m.max_tip_deflection_dynamic = peak_abs(w_dyn)
            wdot_dyn = dynamic_tip_deflection_rate(
                t, theta, w, static_tip_deflection, tip_deflection_rate=wdot, theta_dot=opt["theta_dot"]
            )
            m.tip_rate_rmse_dynamic = time_rmse(t, wdot_dyn)
    if opt["theta_d"] is None:
        m.missing.append("theta_d absent: no tracking metrics")
    else:
        e = opt["theta_d"] - theta
        m.tracking_rmse_deg = math.degrees(time_rmse(t, e))
        m.max_tracking_error_deg = math.degrees(peak_abs(e))
    tau = opt["torque"]
    if tau is None:
        m.missing.append("torque absent: no torque/energy metrics")
    else:
        m.peak_torque = peak_abs(tau)
        fin = tau[np.isfinite(tau)]
        m.max_torque_step = float(np.max(np.abs(np.diff(fin)))) if fin.size > 1 else float("nan")
        m.hub_work_abs = hub_work_abs(t, tau, opt["theta_dot"])
    if opt["theta_T"] is None:
        m.missing.append("theta_T absent: no move segmentation or settling time")
        return m
    moves = segment_moves(t, opt["theta_T"], theta, tol=target_tol)
    m.n_moves = len(moves)
    worst = 0.0
    for mv in moves:
        sl = slice(mv.i_start, mv.i_end)
        ts = t[sl]
        e_T = opt["theta_T"][sl] - theta[sl]
        wd = None if w_dyn is None else w_dyn[sl]
        ts_settle = settling_time(ts, e_T, wd, t_ref=mv.t_start, band_angle=band_angle, band_deflection=band_deflection)
        t_motion = float("nan")
        if opt["theta_d"] is not None:
            ok = np.flatnonzero(np.abs(opt["theta_T"][sl] - opt["theta_d"][sl]) <= band_angle)
            if ok.size:
                t_motion = float(ts[ok[0]] - mv.t_start)
        if math.isfinite(t_motion):
            i_mot = mv.i_start + int(np.searchsorted(ts, mv.t_start + t_motion))
        else:
            i_mot = mv.i_end
        during = peak_abs(w_dyn[mv.i_start : i_mot + 1]) if w_dyn is not None else float("nan")
        after = peak_abs(w_dyn[i_mot : mv.i_end]) if w_dyn is not None and i_mot < mv.i_end else float("nan")
        m.moves.append(
            MoveMetrics(
                index=mv.index,
                t_start=mv.t_start,
                theta_from_deg=math.degrees(mv.theta_from),
                theta_target_deg=math.degrees(mv.theta_target),
                settling_time=ts_settle,
                motion_end_time=t_motion,
                settling_after_motion=(ts_settle - t_motion) if math.isfinite(t_motion) else float("nan"),
                max_dynamic_deflection_during=during,
                max_dynamic_deflection_after=after,
                max_tip_deflection_raw=peak_abs(w[sl]) if w is not None else float("nan"),
                final_error_deg=math.degrees(abs(e_T[-1])),
            )
        )
        if math.isnan(ts_settle):
            m.n_unsettled += 1
        else:
            worst = max(worst, ts_settle)
    if moves:
        m.settling_time_max = float("nan") if m.n_unsettled else worst
    else:
        m.missing.append("no move found in theta_T")
    return m
