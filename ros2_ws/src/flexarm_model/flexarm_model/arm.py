"""Assumed-mode dynamics of the whole arm: hub angle θ plus n elastic modes.

Generalised coordinates z = [θ, q_1..q_n], ω(x,t) = Σ φ_i(x) q_i(t) with the
mass-normalised clamped–tip-mass modes of :mod:`flexarm_model.modes`. The
kinetic energy is the paper's eq. 1 (small deflection: y = xθ + ω, the
θ̇²ω² foreshortening term neglected as in the paper), so the mass matrix is
constant:

    M = [[I_m + ρAL³/3 + ML²,  bᵀ],     b_i = ∫ρA x φ_i dx + M L φ_i(L)
         [b,                   1 ]]

Gravity acts on the whole link and on the payload (the physical plant):

    U_g = g (½ρAL² + ML) sin θ + g (c·q) cos θ,  c_i = ∫ρA φ_i dx + M φ_i(L),

(``gravity="paper"`` keeps only the payload in c, as the paper's eq. 2 does).
Stiffness K = diag(ω_i²), modal damping D = diag(2ζω_i). Equations of motion:

    M z̈ + D ż + K z = f(z, τ),   f = [τ − g(½ρAL² + ML) cos θ + g (c·q) sin θ,  −g c cos θ].

The hub row is the paper's eq. 4, I_m θ̈ = τ + EI ω''(0), with the root
moment EI ω''(0) given exactly (force summation) by I_m θ̈ − τ; the modal sum
EI Σ φ_i''(0) q_i converges more slowly and is reported beside it.

Time stepping: the linear part (rigid mode + stiff elastic modes + damping) is
integrated exactly by the matrix exponential with the torque held over the
step (zero-order hold, as a sampled-data controller applies it); the slow,
smooth gravity terms by the exponential midpoint rule (second order). This is
unconditionally stable, so the 1 ms step is limited by accuracy only.

Every arm of a :class:`BatchArmModel` has its own parameters; :class:`ArmModel`
is the single-arm view of the same code.
"""

from __future__ import annotations

import math
from typing import NamedTuple, Sequence

import numpy as np
from scipy.linalg import expm

from .modes import Modes, clamped_tip_mass_modes, gauss_points
from .params import ArmParams

DEFAULT_N_MODES = 4
DEFAULT_DT = 1e-3
GRAVITY_MODELS = ("physical", "paper")


class ArmOutputs(NamedTuple):
    """What can be read off a state (arrays for a batch, floats for one arm)."""

    theta: np.ndarray  # θ [rad]
    theta_dot: np.ndarray  # θ̇ [rad/s]
    theta_ddot: np.ndarray  # θ̈ [rad/s²] (needs the torque)
    tip_deflection: np.ndarray  # ω(L) [m]
    tip_deflection_rate: np.ndarray  # ω̇(L) [m/s]
    root_moment: np.ndarray  # EI ω''(0) [N m], paper sign, force summation
    root_moment_modal: np.ndarray  # EI Σ φ_i''(0) q_i [N m]
    tip_x: np.ndarray  # tip position in the plane of motion [m]: along the link at θ = 0
    tip_y: np.ndarray  # ... and up; in base_link (REP-103, z up) it is (tip_x, 0, tip_y)

    @property
    def tip_position(self):
        return self.tip_x, self.tip_y


class ArmMatrices(NamedTuple):
    """Everything one arm's dynamics needs, precomputed."""

    modes: Modes
    mass: np.ndarray  # (N, N)
    stiffness: np.ndarray  # (N, N)
    damping: np.ndarray  # (N, N)
    A: np.ndarray  # (2N, 2N) continuous linear part
    B: np.ndarray  # (2N, N) generalised force -> state rate
    step_full: np.ndarray  # (2N, 3N) [Φ(dt) | Γ(dt)]
    step_half: np.ndarray  # (2N, 3N) [Φ(dt/2) | Γ(dt/2)]
    gravity_theta: float  # g (½ρAL² + ML) [N m]
    gravity_modal: np.ndarray  # g c [N per modal unit]
    static_tip_gain: float  # ω(L) at rest = −static_tip_gain · cos θ [m]


def arm_matrices(
    p: ArmParams, n_modes: int = DEFAULT_N_MODES, dt: float = DEFAULT_DT, gravity: str = "physical"
) -> ArmMatrices:
    if gravity not in GRAVITY_MODELS:
        raise ValueError(f"gravity must be one of {GRAVITY_MODELS}, got {gravity!r}")
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"time step dt must be finite and > 0, got {dt}")
    modes = clamped_tip_mass_modes(p, n_modes)
    N = n_modes + 1
    b = modes.rhoA_x_int + p.M * p.L * modes.tip
    mass = np.eye(N)
    mass[0, 0] = p.I_m + p.rigid_inertia
    mass[0, 1:] = mass[1:, 0] = b
    stiffness = np.zeros((N, N))
    stiffness[1:, 1:] = np.diag(modes.omega**2)
    damping = np.zeros((N, N))
    damping[1:, 1:] = np.diag(2.0 * p.zeta * modes.omega)
    minv = np.linalg.inv(mass)
    A = np.zeros((2 * N, 2 * N))
    A[:N, N:] = np.eye(N)
    A[N:, :N] = -minv @ stiffness
    A[N:, N:] = -minv @ damping
    B = np.zeros((2 * N, N))
    B[N:, :] = minv

    def zoh(h: float) -> np.ndarray:
        aug = np.zeros((3 * N, 3 * N))
        aug[: 2 * N, : 2 * N] = A * h
        aug[: 2 * N, 2 * N :] = B * h
        return expm(aug)[: 2 * N, :]

    c = (modes.rhoA_int if gravity == "physical" else 0.0) + p.M * modes.tip
    gravity_modal = p.g * c
    return ArmMatrices(
        modes=modes,
        mass=mass,
        stiffness=stiffness,
        damping=damping,
        A=A,
        B=B,
        step_full=zoh(dt),
        step_half=zoh(dt / 2.0),
        gravity_theta=p.g * (0.5 * p.rhoA * p.L**2 + p.M * p.L),
        gravity_modal=gravity_modal,
        static_tip_gain=float(np.sum(gravity_modal * modes.tip / modes.omega**2)),
    )


class BatchArmModel:
    """B arms, each with its own parameters, advanced in one vectorised call.

    States are arrays of shape (B, 2N), N = n_modes + 1, laid out
    [θ, q_1..q_n, θ̇, q̇_1..q̇_n]; torques have shape (B,). Hot-path methods do
    not validate their inputs (the callers own that).
    """

    def __init__(
        self,
        params: Sequence[ArmParams],
        n_modes: int = DEFAULT_N_MODES,
        dt: float = DEFAULT_DT,
        gravity: str = "physical",
    ):
        params = list(params)
        if not params:
            raise ValueError("a batch needs at least one arm")
        if int(n_modes) != n_modes or n_modes < 1:
            raise ValueError(f"n_modes must be a positive integer, got {n_modes}")
        self.n_modes = int(n_modes)
        self.N = self.n_modes + 1
        self.state_dim = 2 * self.N
        self.dt = float(dt)
        self.gravity = gravity
        self.size = len(params)
        N, n, B = self.N, self.n_modes, self.size
        self.params: list[ArmParams] = [None] * B  # type: ignore[list-item]
        self.matrices: list[ArmMatrices] = [None] * B  # type: ignore[list-item]
        self._step_full = np.zeros((B, 2 * N, 3 * N))
        self._step_half = np.zeros((B, 2 * N, 3 * N))
        self._A = np.zeros((B, 2 * N, 2 * N))
        self._B = np.zeros((B, 2 * N, N))
        self._g_theta = np.zeros(B)
        self._g_modal = np.zeros((B, n))
        self._tip = np.zeros((B, n))
        self._root_curv_EI = np.zeros((B, n))
        self._static_tip_gain = np.zeros(B)
        self._I_m = np.zeros(B)
        self._L = np.zeros(B)
        self._mass = np.zeros((B, N, N))
        self._stiff_diag = np.zeros((B, n))
        for i, p in enumerate(params):
            self.set_params(i, p)
        self._zf = np.zeros((B, 3 * N))

    def set_params(self, index: int, p: ArmParams) -> None:
        """Re-parameterise one arm (domain randomisation); its state is the caller's."""
        mats = arm_matrices(p, self.n_modes, self.dt, self.gravity)
        self.params[index] = p
        self.matrices[index] = mats
        self._step_full[index] = mats.step_full
        self._step_half[index] = mats.step_half
        self._A[index] = mats.A
        self._B[index] = mats.B
        self._g_theta[index] = mats.gravity_theta
        self._g_modal[index] = mats.gravity_modal
        self._tip[index] = mats.modes.tip
        self._root_curv_EI[index] = p.EI * mats.modes.root_curvature
        self._static_tip_gain[index] = mats.static_tip_gain
        self._I_m[index] = p.I_m
        self._L[index] = p.L
        self._mass[index] = mats.mass
        self._stiff_diag[index] = mats.modes.omega**2

    # --- the dynamics -------------------------------------------------------
    def generalized_forces(self, X: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """f(z, τ): hub torque and gravity as generalised forces, shape (B, N)."""
        N = self.N
        theta = X[:, 0]
        cq = np.einsum("bi,bi->b", self._g_modal, X[:, 1:N])
        f = np.empty((X.shape[0], N))
        f[:, 0] = tau - self._g_theta * np.cos(theta) + cq * np.sin(theta)
        f[:, 1:] = -self._g_modal * np.cos(theta)[:, None]
        return f

    def derivative(self, X: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """Continuous-time state rate, shape (B, 2N)."""
        f = self.generalized_forces(X, tau)
        return np.einsum("bij,bj->bi", self._A, X) + np.einsum("bij,bj->bi", self._B, f)

    def tip_force_generalized(self, tip_force: np.ndarray) -> np.ndarray:
        """Generalised forces of a force F [N] at the tip, normal to the link (along +ω),
        shape (B, N): virtual work F·δω(L) = F (L δθ + Σ φ_i(L) δq_i)."""
        F = np.asarray(tip_force, dtype=float).reshape(-1, 1)
        return F * np.concatenate([self._L[:, None], self._tip], axis=1)

    def step(self, X: np.ndarray, tau: np.ndarray, tip_force: np.ndarray | None = None) -> np.ndarray:
        """Advance every arm by dt with its torque (and ``tip_force`` [N], if any) held over the step."""
        n2 = self.state_dim
        zf = self._zf if X.shape[0] == self.size else np.empty((X.shape[0], 3 * self.N))
        ext = None if tip_force is None else self.tip_force_generalized(tip_force)
        zf[:, :n2] = X
        zf[:, n2:] = self.generalized_forces(X, tau)
        if ext is not None:
            zf[:, n2:] += ext
        Xh = np.matmul(self._step_half, zf[:, :, None])[:, :, 0]
        zf[:, n2:] = self.generalized_forces(Xh, tau)
        if ext is not None:
            zf[:, n2:] += ext
        return np.matmul(self._step_full, zf[:, :, None])[:, :, 0]

    # --- rest ---------------------------------------------------------------
    def static_modal(self, theta: np.ndarray) -> np.ndarray:
        """Modal coordinates at rest under gravity at θ, shape (B, n)."""
        return -self._g_modal * np.cos(np.asarray(theta, float))[..., None] / self._stiff_diag

    def equilibrium(self, theta: np.ndarray) -> np.ndarray:
        """States at rest in the static, gravity-deflected equilibrium at θ."""
        theta = np.broadcast_to(np.asarray(theta, dtype=float), (self.size,))
        X = np.zeros((self.size, self.state_dim))
        X[:, 0] = theta
        X[:, 1 : self.N] = self.static_modal(theta)
        return X

    def holding_torque(self, theta: np.ndarray) -> np.ndarray:
        """Hub torque that holds each arm at rest at θ [N m]: g_θ cos θ − (g_q·q_s) sin θ with the
        static modal deflection q_s = −g_q cos θ / k (static_modal), written out so the 1 kHz
        loops that call it skip the modal sums."""
        theta = np.broadcast_to(np.asarray(theta, dtype=float), (self.size,))
        c = np.cos(theta)
        return c * (self._g_theta + np.sin(theta) * np.sum(self._g_modal**2 / self._stiff_diag, axis=1))

    def static_tip_deflection(self, theta: np.ndarray) -> np.ndarray:
        """ω(L) at rest at θ [m] (negative: the tip sags)."""
        return -self._static_tip_gain * np.cos(np.asarray(theta, dtype=float))

    # --- outputs ------------------------------------------------------------
    def outputs(self, X: np.ndarray, tau: np.ndarray) -> ArmOutputs:
        N = self.N
        theta, q, theta_dot, qd = X[:, 0], X[:, 1:N], X[:, N], X[:, N + 1 :]
        zdd = self.derivative(X, tau)[:, N:]
        theta_ddot = zdd[:, 0]
        w_tip = np.einsum("bi,bi->b", self._tip, q)
        w_tip_rate = np.einsum("bi,bi->b", self._tip, qd)
        c, s = np.cos(theta), np.sin(theta)
        return ArmOutputs(
            theta=theta.copy(),
            theta_dot=theta_dot.copy(),
            theta_ddot=theta_ddot,
            tip_deflection=w_tip,
            tip_deflection_rate=w_tip_rate,
            root_moment=self._I_m * theta_ddot - tau,
            root_moment_modal=np.einsum("bi,bi->b", self._root_curv_EI, q),
            tip_x=self._L * c - w_tip * s,
            tip_y=self._L * s + w_tip * c,
        )

    def deflection(self, X: np.ndarray, xs: np.ndarray) -> np.ndarray:
        """ω(x) along each link, shape (B, len(xs)); xs in metres from the hub."""
        xs = np.atleast_1d(np.asarray(xs, dtype=float))
        out = np.empty((X.shape[0], xs.size))
        for i, mats in enumerate(self.matrices):
            out[i] = X[i, 1 : self.N] @ mats.modes.shape(xs)
        return out

    def energy(self, X: np.ndarray) -> np.ndarray:
        """Kinetic + elastic + gravitational energy of each arm [J]."""
        N = self.N
        z, zd = X[:, :N], X[:, N:]
        kinetic = 0.5 * np.einsum("bi,bij,bj->b", zd, self._mass, zd)
        elastic = 0.5 * np.einsum("bi,bi->b", self._stiff_diag, z[:, 1:] ** 2)
        cq = np.einsum("bi,bi->b", self._g_modal, z[:, 1:])
        grav = self._g_theta * np.sin(z[:, 0]) + cq * np.cos(z[:, 0])
        return kinetic + elastic + grav


class ArmModel:
    """One arm: the single-arm view of :class:`BatchArmModel`.

    States are 1-D arrays of length 2N; torques are floats.
    """

    def __init__(
        self, params: ArmParams, n_modes: int = DEFAULT_N_MODES, dt: float = DEFAULT_DT, gravity: str = "physical"
    ):
        self._batch = BatchArmModel([params], n_modes, dt, gravity)
        self.params = params
        self.n_modes = self._batch.n_modes
        self.N = self._batch.N
        self.state_dim = self._batch.state_dim
        self.dt = self._batch.dt
        self.gravity = gravity
        self.matrices = self._batch.matrices[0]
        self.modes = self.matrices.modes
        # One arm's matrices as plain 1-D/2-D arrays: the per-sample path (plant, estimator)
        # without the batch's einsum overhead; the same arithmetic.
        b = self._batch
        self._sf, self._sh = b._step_full[0], b._step_half[0]
        self._A1, self._B1 = b._A[0], b._B[0]
        self._gt, self._gm = float(b._g_theta[0]), b._g_modal[0]
        self._tip1, self._rc1 = b._tip[0], b._root_curv_EI[0]
        self._Im1, self._L1 = float(b._I_m[0]), float(b._L[0])
        self._zf1 = np.zeros(3 * self.N)

    def _check(self, x: np.ndarray, tau: float) -> tuple[np.ndarray, np.ndarray]:
        x, tau = self._check1(x, tau)
        return x[None, :], np.array([tau])

    def _forces(self, x: np.ndarray, tau: float, out: np.ndarray) -> None:
        th = x[0]
        c, s = math.cos(th), math.sin(th)
        out[0] = tau - self._gt * c + float(self._gm @ x[1 : self.N]) * s
        out[1:] = -self._gm * c

    def _check1(self, x: np.ndarray, tau: float) -> tuple[np.ndarray, float]:
        x = np.asarray(x, dtype=float)
        if x.shape != (self.state_dim,):
            raise ValueError(f"state must have shape ({self.state_dim},), got {x.shape}")
        tau = float(tau)
        if not math.isfinite(tau):
            raise ValueError(f"torque must be finite, got {tau}")
        return x, tau

    def step(self, x: np.ndarray, tau: float, tip_force: float = 0.0) -> np.ndarray:
        """Advance by dt with the hub torque ``tau`` [N m] and a ``tip_force`` [N] (normal to
        the link, along +ω; a disturbance) held over the step."""
        x, tau = self._check1(x, tau)
        n2, zf = self.state_dim, self._zf1
        ext = None
        if tip_force:
            if not math.isfinite(tip_force):
                raise ValueError(f"tip force must be finite, got {tip_force}")
            ext = self._batch.tip_force_generalized(np.array([float(tip_force)]))[0]
        zf[:n2] = x
        self._forces(x, tau, zf[n2:])
        if ext is not None:
            zf[n2:] += ext
        xh = self._sh @ zf
        self._forces(xh, tau, zf[n2:])
        if ext is not None:
            zf[n2:] += ext
        return self._sf @ zf

    def derivative(self, x: np.ndarray, tau: float) -> np.ndarray:
        X, T = self._check(x, tau)
        return self._batch.derivative(X, T)[0]

    def equilibrium(self, theta: float) -> np.ndarray:
        return self._batch.equilibrium(float(theta))[0]

    def holding_torque(self, theta: float) -> float:
        return float(self._batch.holding_torque(float(theta))[0])

    def static_tip_deflection(self, theta):
        """ω(L) at rest at θ [m]; θ may be an array."""
        return -self.matrices.static_tip_gain * np.cos(np.asarray(theta, dtype=float))

    def outputs(self, x: np.ndarray, tau: float = 0.0) -> ArmOutputs:
        x, tau = self._check1(x, tau)
        N = self.N
        f = np.empty(N)
        self._forces(x, tau, f)
        theta_ddot = float(self._A1[N] @ x + self._B1[N] @ f)
        q = x[1:N]
        w_tip = float(self._tip1 @ q)
        theta = float(x[0])
        c, s = math.cos(theta), math.sin(theta)
        return ArmOutputs(
            theta,
            float(x[N]),
            theta_ddot,
            w_tip,
            float(self._tip1 @ x[N + 1 :]),
            self._Im1 * theta_ddot - tau,
            float(self._rc1 @ q),
            self._L1 * c - w_tip * s,
            self._L1 * s + w_tip * c,
        )

    def deflection(self, x: np.ndarray, xs: np.ndarray) -> np.ndarray:
        return self._batch.deflection(np.asarray(x, float)[None, :], xs)[0]

    def energy(self, x: np.ndarray) -> float:
        return float(self._batch.energy(np.asarray(x, float)[None, :])[0])

    def simulate(self, x0: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """States after each of len(tau) steps, shape (len(tau)+1, 2N) with x0 first."""
        tau = np.asarray(tau, dtype=float)
        if not np.all(np.isfinite(tau)):
            raise ValueError("torque profile contains non-finite values")
        X = np.empty((tau.size + 1, self.state_dim))
        X[0] = x0
        b = self._batch
        for k in range(tau.size):
            X[k + 1] = b.step(X[k : k + 1], tau[k : k + 1])[0]
        return X


def transfer_state(x: np.ndarray, old: "ArmModel", new: "ArmModel") -> np.ndarray:
    """The state ``x`` of ``old`` in ``new``'s coordinates: θ and θ̇ as they are, the link's
    deflection ω(x) and its rate projected on ``new``'s modes in its mass inner product
    (∫ρA φ_j ω dx + M φ_j(L) ω(L)). For a parameter change at run time (a payload step): the
    link's shape and its velocity field are kept, so the payload's new mass starts at the tip's
    velocity (no impact modelled). The links must have the same length."""
    if not math.isclose(old.params.L, new.params.L, rel_tol=1e-12):
        raise ValueError(f"transfer_state: link lengths differ ({old.params.L} m, {new.params.L} m)")
    x = np.asarray(x, dtype=float)
    if x.shape != (old.state_dim,):
        raise ValueError(f"state must have shape ({old.state_dim},), got {x.shape}")
    xg, wg = gauss_points(new.params.L)
    phi_old, phi_new = old.modes.shape(xg), new.modes.shape(xg)
    P = new.params.rhoA * (phi_new * wg) @ phi_old.T + new.params.M * np.outer(new.modes.tip, old.modes.tip)
    No, Nn = old.N, new.N
    out = np.zeros(new.state_dim)
    out[0], out[Nn] = x[0], x[No]
    out[1:Nn] = P @ x[1:No]
    out[Nn + 1 :] = P @ x[No + 1 :]
    return out
