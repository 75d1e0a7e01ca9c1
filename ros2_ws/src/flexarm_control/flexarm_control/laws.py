"""Control laws of the paper, ROS-free and vectorised over a batch of arms.

* :func:`pde_torque` — the nonlinear PDE law, eqs. (17)-(18):
  ``tau = K_p e + K_d e_dot - H``,
  ``H = EI w''(0) - 1/2 m g L cos(theta) + M g w(L) sin(theta) - I_m theta_d_ddot``.
* :class:`PDEGains` — K_p, K_d and the Lyapunov weight alpha, with the
  stability checks of Lemmas 1-2 and a sampled-data check at dt.
* :class:`PIDLaw` — the paper's PID baseline (eq. 29) with a batched integral
  and anti-windup.
* :func:`lyapunov_V`, :func:`lyapunov_V_dot` — the candidate Lyapunov function
  (eq. 19) and its closed-loop derivative (eq. 24), for tests and analysis.

Every function accepts scalars or numpy arrays of shape (B,) and broadcasts.

Gravity bookkeeping (why ``root_moment_content``): the paper's hub equation
(4) carries the beam's own weight as ``1/2 m g L cos(theta)`` and the
deflection term ``M g w(L) sin(theta)`` beside ``EI w''(0)``, and its beam
equation (5) has no gravity, so the paper's ``EI w''(0)`` is the elastic
curvature *without* the beam weight. What an estimate of the root moment
contains decides which of those terms H must still add, or the hub carries a
steady torque error (~1/2 m g L = 530 N m at 0 deg for the beam weight):

* ``"hub_reaction"`` (default): the total moment the link exerts on the hub,
  ``I_m theta_ddot - tau`` -- what ``flexarm_model``'s
  ``outputs().root_moment`` gives (force summation, gravity on the whole
  beam, deflection terms included) and what the modal observer estimates.
  Then ``H = root_moment - I_m theta_d_ddot`` and the closed loop is exactly
  ``I_m e_ddot + K_d e_dot + K_p e = 0``.
* ``"curvature"``: the physical bending moment ``EI w''(0)`` of a beam with
  gravity on it (beam weight included, e.g. a strain gauge at the root):
  ``H = root_moment + M g w(L) sin(theta) - I_m theta_d_ddot``.
* ``"paper"``: the paper's elastic ``EI w''(0)`` without the beam weight:
  eq. (18) verbatim.

``beam_weight_in_root_moment=False`` is shorthand for ``"paper"``.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from flexarm_node.config_params import param

G_DEFAULT = 9.81  # m/s^2, used when the params object carries no g

# Paper values (section IV).
PAPER_K_P = 12000.0  # N m / rad
PAPER_K_D = 15000.0  # N m s / rad
PAPER_PID_K_P = 150000.0  # N m / rad
PAPER_PID_K_I = 100000.0  # N m / (rad s)
PAPER_PID_K_D = 20000.0  # N m s / rad
# Shipped (what the graph runs, docs/control.md): the paper's K_d puts the hub pole at
# K_d/I_m = 500 rad/s, unstable at I_m = 30 kg m^2 with the ROS graph's 3 cycles of delay.
SHIPPED_K_D = 3000.0  # N m s / rad

# The paper gives no alpha: it only weighs the Lyapunov function, not the law.
# 0.5 satisfies every condition for any I_m < 12000 kg m^2 and gives a
# certified decay rate of ~0.84 1/s for V (see docs/control.md).
DEFAULT_ALPHA = 0.5


def _g(params: Any) -> float:
    return float(getattr(params, "g", G_DEFAULT))


# --------------------------------------------------------------------------
# Gains and their checks
# --------------------------------------------------------------------------


@dataclass(frozen=True)
class PDEGains:
    """Gains of the PDE law. K_p [N m/rad], K_d [N m s/rad], alpha [1/s].

    alpha does not enter the torque; it is the weight of the cross term of the
    Lyapunov function and must satisfy the lemmas' conditions together with
    the hub inertia I_m, which is why :meth:`validate` needs I_m.
    """

    # The shipped gains; the paper's (K_d = 15000) are the `paper` profile (flexarm_control.config).
    K_p: float = param(PAPER_K_P, "PDE proportional gain", "N m/rad", range=(0.0, 1e7))
    K_d: float = param(SHIPPED_K_D, "PDE derivative gain", "N m s/rad", range=(0.0, 1e7))
    alpha: float = param(
        DEFAULT_ALPHA, "Lyapunov cross-term weight (checked, not in the torque)", "1/s", range=(0.0, 1.0)
    )

    def replace(self, **kw) -> "PDEGains":
        return replace(self, **kw)

    def conditions(self, I_m: float) -> dict[str, bool]:
        """Each stability condition by name -> satisfied?"""
        a, Kp, Kd = self.alpha, self.K_p, self.K_d
        return {
            "K_p > 0": Kp > 0.0,
            "K_d > 0": Kd > 0.0,
            "alpha > 0": a > 0.0,
            "alpha < 1 (Lemma 1)": a < 1.0,
            "alpha*I_m < K_p (Lemma 1)": a * I_m < Kp,
            "alpha*I_m < K_d (Lemma 2)": a * I_m < Kd,
            # Lemma 2's proof bounds -lambda_3*alpha*I_m*e*e_dot by -lambda*(...)
            # which fails when e*e_dot < 0; V_dot is negative definite exactly
            # when this holds (discriminant of eq. 24's quadratic form).
            "4*K_p*(K_d - alpha*I_m) > alpha*K_d^2 (V_dot < 0 definite)": 4.0 * Kp * (Kd - a * I_m) > a * Kd * Kd,
        }

    def validate(
        self,
        I_m: float,
        dt: float | None = 1e-3,
        delay_steps: int = 1,
        max_fast_pole_radius: float = 0.9,
    ) -> "PDEGains":
        """Raise ValueError naming the broken condition; return self if fine.

        Continuous checks: Lemma 1 (alpha < 1, alpha I_m < K_p), Lemma 2
        (alpha I_m < K_d) and negative definiteness of V_dot. Sampled check at
        ``dt`` (skipped if None): see :func:`check_sampled_loop`.
        """
        vals = {"K_p": self.K_p, "K_d": self.K_d, "alpha": self.alpha, "I_m": I_m}
        for k, v in vals.items():
            if not (isinstance(v, (int, float, np.floating)) and math.isfinite(float(v))):
                raise ValueError(f"PDE gains: {k} = {v!r} is not a finite number")
        if I_m <= 0.0:
            raise ValueError(f"PDE gains: hub inertia I_m = {I_m} kg m^2 must be > 0")
        for name, ok in self.conditions(I_m).items():
            if not ok:
                raise ValueError(
                    f"PDE gains refused: condition {name} violated "
                    f"(K_p={self.K_p:g}, K_d={self.K_d:g}, alpha={self.alpha:g}, I_m={I_m:g} kg m^2)"
                )
        if dt is not None:
            check_sampled_loop(self.K_p, self.K_d, I_m, dt, delay_steps, max_fast_pole_radius)
        return self


def sampled_closed_loop(K_p: float, K_d: float, I_m: float, dt: float, delay_steps: int = 1) -> np.ndarray:
    """Transition matrix of the sampled error loop.

    With H exact the hub reduces to ``I_m e_ddot = -u`` with u = K_p e + K_d e_dot
    (feedforward and gravity cancel), the plant sees u through a zero-order
    hold, and u computed from sample k acts ``delay_steps`` samples later
    (1: compute-publish-apply in one cycle; over DDS + CAN to a drive it is the
    measured sensor-to-actuator delay in cycles). State: [e, e_dot, u_{k-1}, ..., u_{k-d}].
    """
    if not (isinstance(delay_steps, (int, np.integer)) and 0 <= delay_steps <= 50):
        raise ValueError(f"delay_steps must be an integer in [0, 50], got {delay_steps!r}")
    Ad = np.array([[1.0, dt], [0.0, 1.0]])
    Bd = np.array([[0.5 * dt * dt], [dt]]) / I_m
    K = np.array([[K_p, K_d]])
    d = int(delay_steps)
    if d == 0:
        return Ad - Bd @ K
    n = 2 + d
    M = np.zeros((n, n))
    M[:2, :2] = Ad
    M[:2, n - 1 : n] = -Bd  # the oldest command is the one acting now
    M[2, :2] = K
    for i in range(1, d):
        M[2 + i, 2 + i - 1] = 1.0
    return M


def _fast_pole_radii(K_p, K_d, I_m, dt, delay_steps):
    z = np.linalg.eigvals(sampled_closed_loop(K_p, K_d, I_m, dt, delay_steps))
    s_slow = (-K_d + math.sqrt(max(K_d * K_d - 4 * I_m * K_p, 0.0))) / (2 * I_m)
    z_slow = math.exp(s_slow * dt) if K_d * K_d >= 4 * I_m * K_p else None
    if z_slow is not None:
        i = int(np.argmin(np.abs(z - z_slow)))
        fast = np.delete(z, i)
    else:  # under-damped: no separate slow pole, every pole counts
        fast = z
    # The continuous fast pole sampled exactly: a slow "fast" pole (large I_m)
    # is not a sampling artefact and must not be refused.
    disc = K_d * K_d - 4 * I_m * K_p
    re_fast = (-K_d - math.sqrt(disc)) / (2 * I_m) if disc >= 0 else -K_d / (2 * I_m)
    return np.abs(z), np.abs(fast), math.exp(re_fast * dt)


def check_sampled_loop(
    K_p: float, K_d: float, I_m: float, dt: float, delay_steps: int = 1, max_fast_pole_radius: float = 0.9
) -> float:
    """Refuse gains whose sampled loop is unstable or whose fast hub pole
    (near -K_d/I_m) is pushed to the unit circle by sampling.

    Returns the largest fast-pole radius. Allowed radius: max(max_fast_pole_radius,
    exp(Re s_fast dt) + 0.02), so a pole that is slow in continuous time anyway
    passes. Raises ValueError with the figures otherwise.
    """
    if not (dt > 0 and math.isfinite(dt)):
        raise ValueError(f"dt = {dt} s must be > 0")
    all_r, fast_r, z_ref = _fast_pole_radii(K_p, K_d, I_m, dt, delay_steps)
    rho = float(all_r.max())
    r_fast = float(fast_r.max()) if fast_r.size else 0.0
    allowed = max(max_fast_pole_radius, z_ref + 0.02)
    if rho >= 1.0 or r_fast > allowed:
        i_min = min_hub_inertia(K_p, K_d, dt, delay_steps, max_fast_pole_radius)
        raise ValueError(
            f"PDE gains refused: sampled closed loop at dt={dt * 1e3:g} ms (delay {delay_steps} step) "
            f"has fast hub pole radius {r_fast:.3f} (spectral radius {rho:.4f}), allowed {allowed:.3f}; "
            f"K_d*dt/I_m = {K_d * dt / I_m:.2f}. With K_p={K_p:g}, K_d={K_d:g} this needs "
            f"I_m >= {i_min:.2f} kg m^2 (got {I_m:g}), or a smaller K_d"
        )
    return r_fast


def min_hub_inertia(
    K_p: float, K_d: float, dt: float = 1e-3, delay_steps: int = 1, max_fast_pole_radius: float = 0.9
) -> float:
    """Smallest I_m [kg m^2] that passes :func:`check_sampled_loop` (bisection)."""

    def ok(I_m):
        all_r, fast_r, z_ref = _fast_pole_radii(K_p, K_d, I_m, dt, delay_steps)
        return all_r.max() < 1.0 and (fast_r.max() if fast_r.size else 0.0) <= max(max_fast_pole_radius, z_ref + 0.02)

    lo, hi = 1e-6, 1.0
    while not ok(hi):
        hi *= 2.0
        if hi > 1e9:
            return math.inf
    for _ in range(80):
        mid = math.sqrt(lo * hi)
        if ok(mid):
            hi = mid
        else:
            lo = mid
    return hi


def certified_decay_rate(gains: PDEGains, I_m: float) -> float:
    """Largest lambda with V_dot <= -lambda V for the exact closed loop [1/s].

    V = x^T P x, V_dot = -x^T Q x (x = [e, e_dot]); lambda = min eig(P^-1 Q).
    """
    a, Kp, Kd = gains.alpha, gains.K_p, gains.K_d
    P = np.array([[0.5 * Kp, 0.5 * a * I_m], [0.5 * a * I_m, 0.5 * I_m]])
    Q = np.array([[a * Kp, 0.5 * a * Kd], [0.5 * a * Kd, Kd - a * I_m]])
    ev = np.linalg.eigvals(np.linalg.solve(P, Q))
    return float(np.min(ev.real))


# --------------------------------------------------------------------------
# Lyapunov function (eq. 19) and its derivative (eq. 24)
# --------------------------------------------------------------------------


def lyapunov_V(e, e_dot, gains: PDEGains, I_m: float):
    """V = 1/2 K_p e^2 + 1/2 I_m e_dot^2 + alpha I_m e e_dot  [J]."""
    e = np.asarray(e, dtype=float)
    e_dot = np.asarray(e_dot, dtype=float)
    return 0.5 * gains.K_p * e * e + 0.5 * I_m * e_dot * e_dot + gains.alpha * I_m * e * e_dot


def lyapunov_V_dot(e, e_dot, gains: PDEGains, I_m: float):
    """Closed-loop V_dot with H exact (eq. 24) [W]:
    -alpha K_p e^2 - (K_d - alpha I_m) e_dot^2 - K_d alpha e e_dot."""
    e = np.asarray(e, dtype=float)
    e_dot = np.asarray(e_dot, dtype=float)
    a = gains.alpha
    return -a * gains.K_p * e * e - (gains.K_d - a * I_m) * e_dot * e_dot - gains.K_d * a * e * e_dot


def lyapunov_V_dot_general(e, e_dot, e_ddot, gains: PDEGains, I_m: float):
    """V_dot from the error trajectory itself (eq. 21, first line), any plant."""
    e, e_dot, e_ddot = (np.asarray(v, dtype=float) for v in (e, e_dot, e_ddot))
    a = gains.alpha
    return gains.K_p * e * e_dot + I_m * e_dot * e_ddot + a * I_m * (e_dot * e_dot + e * e_ddot)


# --------------------------------------------------------------------------
# The PDE law (eqs. 17-18)
# --------------------------------------------------------------------------


ROOT_MOMENT_CONTENTS = ("hub_reaction", "curvature", "paper")


def _content(beam_weight_in_root_moment: bool, root_moment_content: str | None) -> str:
    if root_moment_content is None:
        return "hub_reaction" if beam_weight_in_root_moment else "paper"
    if root_moment_content not in ROOT_MOMENT_CONTENTS:
        raise ValueError(f"root_moment_content must be one of {ROOT_MOMENT_CONTENTS}, got {root_moment_content!r}")
    if not beam_weight_in_root_moment and root_moment_content != "paper":
        raise ValueError("beam_weight_in_root_moment=False contradicts root_moment_content=" + root_moment_content)
    return root_moment_content


def pde_H(
    theta,
    theta_d_ddot,
    root_moment_est,
    tip_deflection,
    params: Any,
    beam_weight_in_root_moment: bool = True,
    root_moment_content: str | None = None,
):
    """H of eq. (18) [N m].

    root_moment_est: the estimate of the root moment [N m] in the paper's sign;
    what it contains is ``root_moment_content`` (module docstring).
    tip_deflection: w(L,t) [m]. params: needs m [kg], L [m], M [kg], I_m
    [kg m^2] (g optional).
    """
    content = _content(beam_weight_in_root_moment, root_moment_content)
    theta = np.asarray(theta, dtype=float)
    g = _g(params)
    H = np.asarray(root_moment_est, dtype=float) - params.I_m * np.asarray(theta_d_ddot, dtype=float)
    if content != "hub_reaction":
        H = H + params.M * g * np.asarray(tip_deflection, dtype=float) * np.sin(theta)
    if content == "paper":
        H = H - 0.5 * params.m * g * params.L * np.cos(theta)
    return H


def partially_cancelled_moment(root_moment_est, static_moment, cancel_fraction, rigid_inertia, theta_d_ddot):
    """The root moment the PDE law cancels under partial cancellation [N m] (profile ``damped``,
    docs/control.md): the static part ``static_moment`` (the model's hub reaction at rest,
    −holding torque, plus any estimated disturbance) in full, a share b of the dynamic rest, so
    the hub's K_d takes energy out of the link; the rigid inertia the uncancelled share leaves
    on the hub is fed forward on θ̈_d. b = 1 returns ``root_moment_est`` (the paper's law).
    Arrays broadcast."""
    b = cancel_fraction
    rm_s = np.asarray(static_moment, dtype=float)
    return (
        rm_s
        + b * (np.asarray(root_moment_est, dtype=float) - rm_s)
        - (1.0 - b) * rigid_inertia * np.asarray(theta_d_ddot, dtype=float)
    )


def pde_torque(
    theta_d,
    theta_d_dot,
    theta_d_ddot,
    theta,
    theta_dot,
    root_moment_est,
    tip_deflection,
    gains: PDEGains,
    params: Any,
    beam_weight_in_root_moment: bool = True,
    root_moment_content: str | None = None,
):
    """Hub torque tau [N m] of eq. (17): K_p e + K_d e_dot - H.

    Angles [rad], rates [rad/s], theta_d_ddot [rad/s^2], root_moment_est [N m]
    (content: see module docstring), tip_deflection = w(L) [m]. Arrays of
    shape (B,) broadcast.
    """
    e = np.asarray(theta_d, dtype=float) - np.asarray(theta, dtype=float)
    e_dot = np.asarray(theta_d_dot, dtype=float) - np.asarray(theta_dot, dtype=float)
    H = pde_H(
        theta, theta_d_ddot, root_moment_est, tip_deflection, params, beam_weight_in_root_moment, root_moment_content
    )
    return gains.K_p * e + gains.K_d * e_dot - H


# --------------------------------------------------------------------------
# PID baseline (eq. 29)
# --------------------------------------------------------------------------


class PIDLaw:
    """tau = K_p e + K_i int(e) + K_d e_dot, batched, with anti-windup.

    Anti-windup by conditional integration: while the output sits at
    +-tau_limit and the error would drive it further out, the integral is
    frozen; the integral term itself is also clamped to +-tau_limit. The
    paper's PID has no gravity feedforward, so the integral carries the holding
    torque; :meth:`reset` with ``tau0`` preloads it for a bumpless start.
    """

    def __init__(
        self,
        K_p: float = PAPER_PID_K_P,
        K_i: float = PAPER_PID_K_I,
        K_d: float = PAPER_PID_K_D,
        tau_limit: float = math.inf,
        batch: int | None = None,
    ):
        for k, v in {"K_p": K_p, "K_i": K_i, "K_d": K_d}.items():
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"PID gains refused: {k} = {v} must be finite and >= 0")
        if not tau_limit > 0.0:
            raise ValueError(f"PID tau_limit = {tau_limit} N m must be > 0")
        self.K_p, self.K_i, self.K_d, self.tau_limit = float(K_p), float(K_i), float(K_d), float(tau_limit)
        self.integral = np.zeros(()) if batch is None else np.zeros(batch)  # rad s

    def reset(self, tau0=0.0, batch: int | None = None):
        """Zero the state, or preload the integral so the first output is tau0 at e = 0."""
        tau0 = np.asarray(tau0, dtype=float)
        shape = tau0.shape if batch is None else (batch,)
        pre = tau0 / self.K_i if self.K_i > 0 else 0.0 * tau0
        self.integral = np.broadcast_to(pre, shape).astype(float).copy()

    def step(self, e, e_dot, dt: float):
        """Advance by dt [s] and return tau [N m] (same shape as e)."""
        e = np.asarray(e, dtype=float)
        e_dot = np.asarray(e_dot, dtype=float)
        integral_new = self.integral + e * dt
        if self.K_i > 0 and math.isfinite(self.tau_limit):
            lim = self.tau_limit / self.K_i
            integral_new = np.clip(integral_new, -lim, lim)
        tau_unsat = self.K_p * e + self.K_i * integral_new + self.K_d * e_dot
        # Freeze the integral where the output saturates and e pushes outward.
        winding = ((tau_unsat > self.tau_limit) & (e > 0)) | ((tau_unsat < -self.tau_limit) & (e < 0))
        self.integral = np.where(winding, self.integral, integral_new)
        tau = self.K_p * e + self.K_i * self.integral + self.K_d * e_dot
        return np.clip(tau, -self.tau_limit, self.tau_limit)


# --------------------------------------------------------------------------
# The sampled loop with the link's modes (the damped law's certificate)
# --------------------------------------------------------------------------


@functools.lru_cache(maxsize=64)
def _linearised(plant_params: Any, ctrl_params: Any, theta: float, dt: float, n_modes: int):
    """(F, G, r_x, r_t, dR_s/dθ): the plant's step and hub reaction linearised at rest at θ,
    and the slope of the controller model's static root moment."""
    from flexarm_model.arm import ArmModel

    pm = ArmModel(plant_params, n_modes=n_modes, dt=dt)
    cm = pm if ctrl_params == plant_params else ArmModel(ctrl_params, n_modes=n_modes, dt=dt)
    x0, t0 = pm.equilibrium(theta), pm.holding_torque(theta)
    n = x0.size
    F = np.zeros((n, n))
    r_x = np.zeros(n)
    for i in range(n):
        h = 1e-6 * max(1.0, abs(x0[i]))
        xp, xm = x0.copy(), x0.copy()
        xp[i] += h
        xm[i] -= h
        F[:, i] = (pm.step(xp, t0) - pm.step(xm, t0)) / (2 * h)
        r_x[i] = (pm.outputs(xp, t0).root_moment - pm.outputs(xm, t0).root_moment) / (2 * h)
    G = (pm.step(x0, t0 + 1.0) - pm.step(x0, t0 - 1.0)) / 2.0
    r_t = (pm.outputs(x0, t0 + 1.0).root_moment - pm.outputs(x0, t0 - 1.0).root_moment) / 2.0
    h = 1e-6
    s = -(cm.holding_torque(theta + h) - cm.holding_torque(theta - h)) / (2 * h)
    return F, G, r_x, r_t, s


def flexible_closed_loop(
    plant_params: Any,
    ctrl_params: Any,
    K_p: float,
    K_d: float,
    K_i: float,
    cancel_fraction: float,
    dt: float,
    delay_steps: int,
    theta: float,
    estimate_gain: float = 1.0,
    n_modes: int = 4,
) -> np.ndarray:
    """Transition matrix of the regulated loop, linearised at rest at ``theta`` [rad].

    Plant: the assumed-mode arm of ``plant_params`` (flexarm_model.ArmModel, its flexible
    modes and gravity), the torque held over each step and acting ``delay_steps`` cycles
    after the sample it was computed from. Law: the PDE law with partial cancellation
    (docs/control.md): the static root moment R_s(θ) of the controller's model
    (``ctrl_params``) and a share ``cancel_fraction`` of the dynamic rest, whose estimate is
    the plant's true one times ``estimate_gain`` (an estimator that is that far off), the
    hub integral ``K_i``. The root-moment estimate uses the torque acting now (the load
    cell). State: [δx (2N), ∫e (if K_i > 0), u_{k-1} .. u_{k-d}].
    """
    F, G, r_x, r_t, s = _linearised(plant_params, ctrl_params, float(theta), float(dt), int(n_modes))
    n = G.size
    bg = cancel_fraction * estimate_gain
    N = n // 2
    # u = L_x δx + L_z ∫e + L_t τ_now, from τ = K_p e + K_d ė + K_i ∫e - [R_s + bg (R - R_s)]
    L_x = -bg * r_x
    L_x[0] += -K_p - (1.0 - bg) * s
    L_x[N] += -K_d
    L_t = -bg * r_t
    nz = 1 if K_i > 0 else 0
    d = int(delay_steps)
    if d == 0:  # τ = (L_x δx + L_z z) / (1 - L_t)
        c = 1.0 / (1.0 - L_t)
        M = np.zeros((n + nz, n + nz))
        M[:n, :n] = F + np.outer(G, c * L_x)
        if nz:
            M[:n, n] = G * c * K_i
            M[n, 0], M[n, n] = -dt, 1.0
        return M
    m = n + nz + d
    M = np.zeros((m, m))
    u0 = n + nz  # u_{k-1} .. u_{k-d} at u0 .. u0 + d - 1; the oldest acts
    M[:n, :n] = F
    M[:n, u0 + d - 1] = G
    if nz:
        M[n, 0], M[n, n] = -dt, 1.0
    M[u0, :n] = L_x
    if nz:
        M[u0, n] = K_i
    M[u0, u0 + d - 1] += L_t
    for i in range(1, d):
        M[u0 + i, u0 + i - 1] = 1.0
    return M


#: what the certificate covers: the paper's uncertainty set at ±20 %, an estimate of the
#: dynamic root moment 20 % off either way, the whole joint range
CERT_PLANT_ERRORS = (-0.2, 0.0, 0.2)
CERT_ESTIMATE_GAINS = (0.8, 1.0, 1.2)
CERT_THETAS_DEG = (0.0, 45.0, 90.0)
CERT_MAX_RADIUS = 1.0 - 1e-5  # per cycle: decay faster than ~0.01 1/s


def check_flexible_loop(
    params: Any,
    K_p: float,
    K_d: float,
    K_i: float,
    cancel_fraction: float,
    dt: float,
    delay_steps: int,
    n_modes: int = 4,
) -> float:
    """Refuse a PDE law whose sampled loop with the link's modes is not stable over the
    certificate's cases (:data:`CERT_PLANT_ERRORS` × :data:`CERT_ESTIMATE_GAINS` ×
    :data:`CERT_THETAS_DEG`); returns the largest pole radius. ValueError names the case."""
    from flexarm_model.params import perturbed

    worst = 0.0
    for frac in CERT_PLANT_ERRORS:
        plant = perturbed(params, frac) if frac else params
        for g in CERT_ESTIMATE_GAINS:
            for th in CERT_THETAS_DEG:
                M = flexible_closed_loop(
                    plant, params, K_p, K_d, K_i, cancel_fraction, dt, delay_steps, math.radians(th), g, n_modes
                )
                r = float(np.abs(np.linalg.eigvals(M)).max())
                if not (r < CERT_MAX_RADIUS):
                    raise ValueError(
                        f"PDE law refused: the sampled loop with the link's modes is unstable (pole radius "
                        f"{r:.6f} >= {CERT_MAX_RADIUS}) with the plant's parameters {frac:+.0%} off, the root-"
                        f"moment estimate x{g:g}, at {th:g} deg (K_p={K_p:g}, K_d={K_d:g}, K_i={K_i:g}, "
                        f"cancel_fraction={cancel_fraction:g}, delay {delay_steps} cycles)"
                    )
                worst = max(worst, r)
    return worst
