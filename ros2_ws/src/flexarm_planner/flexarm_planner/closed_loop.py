"""Batched closed loop: B arms (``flexarm_model.BatchArmModel``) under the PDE, damped PDE or PID law.

The training environment and ``flexarm evaluate`` both drive the plant
through this one loop, so what the policy is trained on is what it is
evaluated on. Per 1 ms sample k, for every arm at once:

    o_k   = plant outputs at x_k with the torque held over the last step
    τ_k   = law(θ_d[k], θ̇_d[k], θ̈_d[k], o_k)           (flexarm_control.laws)
    x_k+1 = plant step with τ_k held (zero-order hold)

The gains are the controller's (``flexarm_control.config.controller_config``:
profile ``lockstep``, what the graph and ``flexarm evaluate`` run; ``paper``: the
paper's printed gains). ``pde_damped`` is the PDE law with the controller profile
``damped`` (partial cancellation and an integral on the hub error,
:func:`flexarm_control.laws.partially_cancelled_moment`, the function ControllerCore runs).
What batching leaves out of the deployed loop
(:mod:`flexarm_experiments.rig_loop`), measured by ``benchmarks/bench_loop_simplifications.py``:
the root moment EI ω''(0) fed to the PDE law is the plant's own (force summation,
:class:`flexarm_model.ArmOutputs`.root_moment) at the sample, i.e. ideal sensing,
no estimator; θ_d is handed over per 1 ms sample (no interpolator, no plan
contract); no delays. The controller uses the *nominal* parameters even when the
plant's are perturbed (domain randomisation, robustness runs), as on the rig.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from flexarm_control.laws import PIDLaw, partially_cancelled_moment, pde_torque
from flexarm_model import ArmParams, BatchArmModel

#: controller name -> (law, extra controller profiles on top of the loop's): ``pde_damped`` is the
#: PDE law with profile ``damped`` (docs/control.md). `flexarm evaluate` uses the same names.
CONTROLLER_PROFILES = {"pid": ("pid", []), "pde": ("pde", []), "pde_damped": ("pde", ["damped"])}
CONTROLLERS = tuple(CONTROLLER_PROFILES)


class BatchClosedLoop:
    """B arms with their own (possibly perturbed) parameters under one control law."""

    def __init__(
        self,
        plant_params: Sequence[ArmParams],
        controller_params: ArmParams,
        controller: str = "pde",
        n_modes: int = 3,
        dt_s: float = 1e-3,
        profile: str | Sequence[str] | None = "lockstep",
    ) -> None:
        from flexarm_control.config import controller_config

        if controller not in CONTROLLERS:
            raise ValueError(f"controller must be one of {CONTROLLERS}, got {controller!r}")
        self.controller = controller
        law, extra = CONTROLLER_PROFILES[controller]
        self.law = law
        self.batch = BatchArmModel(list(plant_params), n_modes=n_modes, dt=dt_s)
        self.B = self.batch.size
        self.dt_s = self.batch.dt
        self.controller_params = controller_params
        # The controller's own (nominal) model: the static moment of partial cancellation.
        self._nominal = BatchArmModel([controller_params] * self.B, n_modes=n_modes, dt=dt_s)
        # The gains from the controller's own config home (validated as the node validates them).
        profiles = ([profile] if isinstance(profile, str) else list(profile or [])) + list(extra)
        self.config = controller_config(profiles, law=law, params=controller_params)
        self.gains = self.config.gains.validate(controller_params.I_m, dt=dt_s)
        self.pid = (
            PIDLaw(self.config.pid_K_p, self.config.pid_K_i, self.config.pid_K_d, batch=self.B)
            if law == "pid"
            else None
        )
        self.cancel_fraction = float(self.config.cancel_fraction) if law == "pde" else 1.0
        self.pde_integral = (
            PIDLaw(0.0, self.config.pde_K_i, 0.0, self.config.limits.tau_limit, batch=self.B)
            if law == "pde" and self.config.pde_K_i > 0.0
            else None
        )
        self.X = self.batch.equilibrium(np.full(self.B, np.pi / 4))
        self.tau = self.batch.holding_torque(self.X[:, 0])  # torque held over the last step [N m]

    # ------------------------------------------------------------------ arms
    def set_params(self, index: int, p: ArmParams) -> None:
        self.batch.set_params(index, p)

    def reset_arm(self, index: int, theta0: float) -> None:
        """Put one arm at rest in its gravity-deflected equilibrium at θ0, holding it."""
        th = self.X[:, 0].copy()
        th[index] = theta0
        self.X[index] = self.batch.equilibrium(th)[index]
        self.tau[index] = self.batch.holding_torque(th)[index]
        if self.pid is not None:
            # Bumpless start: the integral carries the holding torque.
            self.pid.integral[index] = self.tau[index] / self.pid.K_i if self.pid.K_i > 0 else 0.0
        if self.pde_integral is not None:
            self.pde_integral.integral[index] = self._preload_integral()[index] / self.pde_integral.K_i

    def reset_all(self, theta0: np.ndarray) -> None:
        theta0 = np.broadcast_to(np.asarray(theta0, float), (self.B,))
        self.X = self.batch.equilibrium(theta0)
        self.tau = self.batch.holding_torque(theta0)
        if self.pid is not None:
            self.pid.reset(self.tau)
        if self.pde_integral is not None:
            self.pde_integral.reset(self._preload_integral())

    def static_tip_gain(self) -> np.ndarray:
        """g_s with ω_s(θ) = −g_s cos θ for each arm [m]."""
        return -self.batch.static_tip_deflection(np.zeros(self.B))

    def _pde_law(self, theta_d, theta_d_dot, theta_d_ddot, o):
        """The PDE law's torque without the integral [N m], (B,)."""
        p = self.controller_params
        rm = o.root_moment
        if self.cancel_fraction < 1.0:
            rm = partially_cancelled_moment(
                rm, -self._nominal.holding_torque(o.theta), self.cancel_fraction, p.rigid_inertia, theta_d_ddot
            )
        return pde_torque(theta_d, theta_d_dot, theta_d_ddot, o.theta, o.theta_dot, rm, o.tip_deflection, self.gains, p)

    def _preload_integral(self) -> np.ndarray:
        """Bumpless start at rest (as ControllerCore arms): the integral's share of the torque
        that holds each arm, what the law at zero error leaves of it [N m]."""
        o = self.batch.outputs(self.X, self.tau)
        zero = np.zeros(self.B)
        return self.tau - self._pde_law(o.theta, zero, zero, o)

    # ------------------------------------------------------------------ loop
    def outputs(self):
        return self.batch.outputs(self.X, self.tau)

    def advance(
        self,
        theta_d: np.ndarray,
        theta_d_dot: np.ndarray,
        theta_d_ddot: np.ndarray,
        record: bool = False,
        tail: int = 0,
    ) -> dict:
        """Run K samples; θ_d arrays have shape (B, K). Returns the final outputs
        (and, with ``record``, (B, K) logs of every sample before its step; with ``tail`` = n,
        ``tail_tip_deflection``: ω(L) of the last n samples, the final one included, (B, n)).

        Also returns ``theta_min``/``theta_max`` over the samples (failure checks)
        and ``finite`` (False for an arm whose state went non-finite).
        """
        K = theta_d.shape[1]
        th_min = np.full(self.B, np.inf)
        th_max = np.full(self.B, -np.inf)
        n_tail = min(int(tail), K + 1)
        tail_w = np.empty((self.B, n_tail)) if n_tail else None
        logs = (
            {
                k: np.empty((self.B, K))
                for k in ("theta", "theta_dot", "tip_deflection", "tip_deflection_rate", "torque", "root_moment")
            }
            if record
            else None
        )
        for k in range(K):
            o = self.batch.outputs(self.X, self.tau)
            if self.law == "pde":
                tau = self._pde_law(theta_d[:, k], theta_d_dot[:, k], theta_d_ddot[:, k], o)
                if self.pde_integral is not None:
                    tau = tau + self.pde_integral.step(theta_d[:, k] - o.theta, 0.0, self.dt_s)
            else:
                tau = self.pid.step(theta_d[:, k] - o.theta, theta_d_dot[:, k] - o.theta_dot, self.dt_s)
            if record:
                logs["theta"][:, k] = o.theta
                logs["theta_dot"][:, k] = o.theta_dot
                logs["tip_deflection"][:, k] = o.tip_deflection
                logs["tip_deflection_rate"][:, k] = o.tip_deflection_rate
                logs["torque"][:, k] = tau
                logs["root_moment"][:, k] = o.root_moment
            j = k - (K + 1 - n_tail)
            if n_tail and j >= 0:
                tail_w[:, j] = o.tip_deflection
            np.minimum(th_min, o.theta, out=th_min)
            np.maximum(th_max, o.theta, out=th_max)
            self.tau = tau
            self.X = self.batch.step(self.X, tau)
        finite = np.all(np.isfinite(self.X), axis=1) & np.isfinite(self.tau)
        o = self.batch.outputs(self.X, self.tau)
        out = {
            "outputs": o,
            "theta_min": np.minimum(th_min, o.theta),
            "theta_max": np.maximum(th_max, o.theta),
            "finite": finite,
        }
        if record:
            out["logs"] = logs
        if n_tail:
            tail_w[:, -1] = o.tip_deflection
            out["tail_tip_deflection"] = tail_w
        return out
