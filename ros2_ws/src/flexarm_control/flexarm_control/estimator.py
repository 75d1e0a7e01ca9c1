"""Estimation of what the PDE law needs and the rig does not measure.

The law (eqs. 17-18) needs the root moment EI w''(0,t) and, for the planner
state and analysis, the tip rate w_dot(L,t). The rig measures the hub angle
(encoder), the cylinder force (load cell: the applied hub torque r(theta) F)
and the tip position (laser tracker: w(L) = y(L) - L theta), the last with
beam interruptions.

Two estimators, same interface (:meth:`update` -> :class:`Estimate`):

* :class:`ModalObserver` -- a steady-state Kalman filter on the beam model
  (flexarm_model.ArmModel, n modes). Prediction is the model's own nonlinear
  exponential-integrator step driven by the measured hub torque; the
  correction uses gains from the model's discrete linearisation (numerical
  Jacobian of ``ArmModel.step``) at a grid of angles, interpolated in theta.
  Two gain sets: with the tracker (y = [theta, w(L)]) and without
  (y = [theta]). During a beam loss it keeps predicting and correcting with
  the encoder alone, and says so (``Estimate.predicting``). The root moment
  is the model's force-summation hub reaction ``I_m theta_ddot - tau``
  (``root_moment_content = "hub_reaction"`` in :mod:`flexarm_control.laws`).
* :class:`TipModeReconstruction` -- the simplest reconstruction: the static
  gravity part of the root moment at the measured angle plus the first mode's
  share, with q_1 read off the tip deflection through phi_1(L); w_dot(L) by a
  filtered difference of the tracker. During a beam loss it holds the last
  dynamic deflection (and says so).

Which one the controller uses is the ``estimator`` parameter; the
comparison is benchmarks/bench_control_estimator.py and docs/control.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import solve_discrete_are

from flexarm_model.arm import ArmModel


@dataclass(frozen=True)
class Estimate:
    theta: float  # rad
    theta_dot: float  # rad/s
    tip_deflection: float  # w(L) [m]
    tip_deflection_rate: float  # w_dot(L) [m/s]
    root_moment: float  # hub reaction I_m theta_ddot - tau [N m], paper sign
    predicting: bool  # True: no tracker data this cycle, the tip comes from the model
    tip_age: float  # s since the last tracker sample used (0 when fresh)
    hub_disturbance: float = 0.0  # the part of root_moment the model does not explain [N m]


def _finite(*vals) -> bool:
    return all(math.isfinite(v) for v in vals)


class _Estimator:
    """The interface both estimators share: the arguments and the input check are written here,
    what each one does with them in its ``_reset`` and ``_update``."""

    #: what a refused input's message calls the estimator
    _NAME = "estimator"

    def reset(
        self,
        theta: float,
        tau: float | None = None,
        t: float | None = None,
        holding_torque: float | None = None,
        tip_deflection: float | None = None,
        at_rest: bool = True,
    ) -> None:
        """Start at theta [rad] (time t [s], torque tau [N m]); ``holding_torque`` [N m] and
        ``tip_deflection`` w(L) [m] as measured, ``at_rest``: whether the arm is (see each
        estimator's ``_reset`` for what it takes of them)."""
        self._reset(theta, tau, t, holding_torque, tip_deflection, at_rest)

    def update(
        self,
        theta_meas: float,
        tau_applied: float,
        tip_meas: float | None = None,
        t: float | None = None,
        n_steps: int = 1,
    ) -> Estimate:
        """n_steps x dt: predict with the torque applied over the last step, correct.

        n_steps: plant steps since the previous sample (from the sample stamps),
        so a late or skipped cycle does not slow the model's clock down.

        theta_meas [rad]; tau_applied [N m] (load cell r F, or the commanded
        torque in ideal-torque mode); tip_meas w(L) [m] or None during a beam
        loss. Raises ValueError on non-finite theta/tau (a non-finite tip
        sample counts as a loss).
        """
        if not _finite(theta_meas, tau_applied):
            raise ValueError(f"{self._NAME} input not finite: theta={theta_meas!r}, tau={tau_applied!r}")
        return self._update(theta_meas, tau_applied, tip_meas, t, max(1, int(n_steps)))

    def _tip_age(self, use_tip: bool, t: float | None) -> float:
        """Estimate.tip_age: 0 when this cycle used a tracker sample (or there is no clock)."""
        return 0.0 if use_tip or t is None or self._tip_last_t is None else float(t - self._tip_last_t)


class ModalObserver(_Estimator):
    """Steady-state Kalman filter on the assumed-mode beam model at dt.

    Noise figures (standard deviations) set the gains: ``sigma_theta`` encoder
    [rad], ``sigma_tip`` tracker w(L) [m], ``sigma_torque`` unmodelled hub
    torque (friction, load-cell error) [N m], ``sigma_modal`` unmodelled modal
    force per mode [N per modal unit], ``sigma_bias`` random-walk rate of the
    hub-torque disturbance state [N m / sqrt(s)] (0: no disturbance state).

    The disturbance state d (a hub torque the model does not explain: a wrong
    payload or beam mass, friction, a load-cell offset) is why the root-moment
    estimate stays unbiased when the controller's model is off: the model
    alone would put e.g. a 20 % payload error (~280 N m at 0 deg) straight into
    H, a 1.3 deg steady error at K_p = 12000. The estimate handed to the law is
    ``root_moment = (I_m theta_ddot - tau)_model + d``, i.e. what the hub must
    be given beside K_p e + K_d e_dot to follow theta_d_ddot.
    """

    def __init__(
        self,
        params,
        n_modes: int = 4,
        dt: float = 1e-3,
        sigma_theta: float = 2e-5,
        sigma_tip: float = 2e-4,
        sigma_torque: float = 5.0,
        sigma_modal: float = 0.5,
        sigma_bias: float = 3e4,
        theta_grid_deg=tuple(range(-10, 101, 10)),
        tip_gate: float = 0.05,
    ):
        for k, v in dict(
            sigma_theta=sigma_theta,
            sigma_tip=sigma_tip,
            sigma_torque=sigma_torque,
            sigma_modal=sigma_modal,
            tip_gate=tip_gate,
        ).items():
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"ModalObserver: {k} = {v} must be finite and > 0")
        if not (math.isfinite(sigma_bias) and sigma_bias >= 0):
            raise ValueError(f"ModalObserver: sigma_bias = {sigma_bias} must be finite and >= 0")
        self.with_bias = sigma_bias > 0
        self.model = ArmModel(params, n_modes=n_modes, dt=dt)
        self.params = params
        self.dt = float(dt)
        self.N = self.model.N
        self.tip_gate = float(tip_gate)  # m: innovations beyond this are outliers
        self._tip_row = np.zeros(2 * self.N)
        self._tip_row[1 : self.N] = self.model.modes.tip
        self._theta_grid = np.radians(np.asarray(theta_grid_deg, dtype=float))
        gam = self.model.matrices.step_full[:, 2 * self.N :]  # generalised force -> state, over dt
        W = np.diag([sigma_torque**2] + [sigma_modal**2] * n_modes)
        nx = 2 * self.N
        nz = nx + (1 if self.with_bias else 0)
        Qd = np.zeros((nz, nz))
        Qd[:nx, :nx] = gam @ W @ gam.T
        if self.with_bias:
            Qd[nx, nx] = sigma_bias**2 * dt
        Qd += 1e-12 * np.eye(nz)
        tip_row = np.zeros(nz)
        tip_row[:nx] = self._tip_row
        C_full = np.vstack([np.eye(1, nz), tip_row])
        C_theta = np.eye(1, nz)
        R_full = np.diag([sigma_theta**2, sigma_tip**2])
        R_theta = np.array([[sigma_theta**2]])
        self._K_full, self._K_theta = [], []
        for th in self._theta_grid:
            F = self._jacobian(th)
            self._K_full.append(self._kalman_gain(F, C_full, Qd, R_full))
            self._K_theta.append(self._kalman_gain(F, C_theta, Qd, R_theta))
        self._K_full = np.array(self._K_full)
        self._K_theta = np.array(self._K_theta)
        self.x = None
        self.d = 0.0  # hub-torque disturbance estimate [N m]
        self._tip_excess = 0.0  # measured static sag / modelled - 1, from the tare at rest
        self._tare_by = None  # time until which the first tip sample is the tare [s]
        self._tau_prev = 0.0
        self._tip_last_t = None

    def _jacobian(self, theta0: float) -> np.ndarray:
        """Discrete Jacobian of ArmModel.step at rest at theta0 (augmented with d)."""
        x0 = self.model.equilibrium(theta0)
        tau0 = self.model.holding_torque(theta0)
        n = x0.size
        nz = n + (1 if self.with_bias else 0)
        F = np.zeros((nz, nz))
        for i in range(n):
            h = 1e-6 * max(1.0, abs(x0[i]))
            xp, xm = x0.copy(), x0.copy()
            xp[i] += h
            xm[i] -= h
            F[:n, i] = (self.model.step(xp, tau0) - self.model.step(xm, tau0)) / (2 * h)
        if self.with_bias:
            F[:n, n] = (self.model.step(x0, tau0 + 1.0) - self.model.step(x0, tau0 - 1.0)) / 2.0
            F[n, n] = 1.0
        return F

    @staticmethod
    def _kalman_gain(F, C, Q, R):
        # Filter form: P = a-priori covariance, K = P C^T (C P C^T + R)^-1
        P = solve_discrete_are(F.T, C.T, Q, R)
        return P @ C.T @ np.linalg.inv(C @ P @ C.T + R)

    def _gain(self, table, theta):
        g = self._theta_grid
        th = min(max(theta, g[0]), g[-1])
        i = int(np.clip(np.searchsorted(g, th) - 1, 0, g.size - 2))
        w = (th - g[i]) / (g[i + 1] - g[i])
        return (1 - w) * table[i] + w * table[i + 1]

    @property
    def initialised(self) -> bool:
        return self.x is not None

    #: the tare needs this much modelled sag to read a gain off [m], and accepts a gain error up to
    #: this: ±10 % on L, E, M, rho gives +68 % / -42 % of sag at the most (a larger error is a sensor
    #: fault or a wrong model, left to the gate and the supervisor)
    TARE_MIN_SAG_M = 0.02
    TARE_MAX_GAIN_ERROR = 0.8
    #: without a tip sample at the reset, the first one this soon after it is the tare [s]
    TARE_WINDOW_S = 0.1

    _NAME = "observer"

    def _reset(self, theta, tau, t, holding_torque, tip_deflection, at_rest) -> None:
        """Start in the gravity-deflected equilibrium at theta [rad]. Measured at rest:
        ``holding_torque`` [N m] (load cell) starts the disturbance state with what the model
        does not explain of it, ``tip_deflection`` w(L) [m] (or the first tip sample within
        TARE_WINDOW_S) scales the model's static sag, so a model error (a heavier payload, a
        softer link) does not read as motion. ``at_rest`` False (a re-arm mid-move): both would
        read the motion as model error, so neither is taken and the last tare's gain stays (it
        is the plant's, not the motion's)."""
        if not math.isfinite(theta):
            raise ValueError(f"observer reset with non-finite theta {theta!r}")
        self.x = self.model.equilibrium(theta)
        self.d = 0.0
        if at_rest and holding_torque is not None and math.isfinite(holding_torque):
            self.d = float(self.model.holding_torque(theta)) - float(holding_torque)
        self._tau_prev = self.model.holding_torque(theta) if tau is None or not math.isfinite(tau) else float(tau)
        self._tip_last_t = t
        if at_rest:
            self._tip_excess = 0.0
        self._tare_by = None if (t is None or not at_rest) else t + self.TARE_WINDOW_S
        if at_rest and tip_deflection is not None and math.isfinite(tip_deflection):
            self._tare(theta, tip_deflection)

    def _tare(self, theta: float, tip_deflection: float) -> None:
        # At rest, a static sag the model does not predict (a softer or heavier link) is a gain
        # on the model's -g_s cos(theta), not a deflection to damp.
        self._tare_by = None
        w_s = float(self.model.static_tip_deflection(theta))
        k = tip_deflection / w_s if abs(w_s) > self.TARE_MIN_SAG_M else 1.0
        if abs(k - 1.0) <= self.TARE_MAX_GAIN_ERROR:
            self._tip_excess = k - 1.0

    def _update(self, theta_meas, tau_applied, tip_meas, t, n_steps) -> Estimate:
        if self.x is None:
            self.reset(theta_meas, tau_applied, t)
        # One designed predict/correct step per plant step: after a gap of n steps
        # the sample is applied at each of them (a held measurement), since the
        # one-step steady-state gain after an n-step prediction is not stable.
        x = self.x
        use_tip = tip_meas is not None and math.isfinite(tip_meas)
        if use_tip and self._tare_by is not None:
            if t is not None and t <= self._tare_by:
                self._tare(theta_meas, tip_meas)
            else:
                self._tare_by = None
        tip_tare = self._tip_excess * float(self.model.static_tip_deflection(theta_meas)) if self._tip_excess else 0.0
        if use_tip:
            tip_meas = tip_meas - tip_tare
        if use_tip and abs(tip_meas - float(self._tip_row @ x)) > self.tip_gate + 0.01:
            use_tip = False  # an outlier (reflector glitch) against the current estimate
        K_full = self._gain(self._K_full, theta_meas) if use_tip else None
        K_theta = None if use_tip else self._gain(self._K_theta, theta_meas)
        nx = x.size
        for _ in range(n_steps):
            x = self.model.step(x, tau_applied + self.d)
            if use_tip:
                innov_tip = tip_meas - float(self._tip_row @ x)
                if abs(innov_tip) > self.tip_gate:
                    use_tip = False  # an outlier (reflector glitch): trust the model this cycle
                    K_theta = self._gain(self._K_theta, theta_meas)
            if use_tip:
                dz = K_full @ np.array([theta_meas - x[0], innov_tip])
            else:
                dz = K_theta[:, 0] * (theta_meas - x[0])
            x = x + dz[:nx]
            if self.with_bias:
                self.d += float(dz[nx])
        if use_tip:
            self._tip_last_t = t
        if not (np.all(np.isfinite(x)) and math.isfinite(self.d)):
            # Cannot happen with finite inputs and a stable filter; never pass NaN on.
            self.reset(theta_meas, tau_applied, t)
            x = self.x
        self.x = x
        self._tau_prev = float(tau_applied)
        o = self.model.outputs(x, tau_applied + self.d)
        return Estimate(
            o.theta,
            o.theta_dot,
            o.tip_deflection + tip_tare,
            o.tip_deflection_rate,
            o.root_moment + self.d,
            predicting=not use_tip,
            tip_age=self._tip_age(use_tip, t),
            hub_disturbance=self.d,
        )


class TipModeReconstruction(_Estimator):
    """Static gravity part + first mode read off the tracker (the simplest way).

    root_moment = RM_static(theta) + kappa * (w(L) - w_static(theta)), with
    RM_static = -holding_torque(theta) and kappa = d RM / d q_1 / phi_1(L) of
    the model; w_dot(L) by a first-order filtered difference (cut-off
    ``rate_cutoff_hz``); theta_dot by the same filter on the encoder.
    """

    def __init__(self, params, n_modes: int = 4, dt: float = 1e-3, rate_cutoff_hz: float = 20.0):
        if not (math.isfinite(rate_cutoff_hz) and rate_cutoff_hz > 0):
            raise ValueError(f"rate_cutoff_hz = {rate_cutoff_hz} must be > 0")
        self.model = ArmModel(params, n_modes=n_modes, dt=dt)
        self.dt = float(dt)
        N = self.model.N
        phi1 = float(self.model.modes.tip[0])
        x0 = self.model.equilibrium(0.0)
        tau0 = self.model.holding_torque(0.0)
        h = 1e-4
        xp = x0.copy()
        xp[1] += h
        d_rm = (self.model.outputs(xp, tau0).root_moment - self.model.outputs(x0, tau0).root_moment) / h
        self.kappa = d_rm / phi1  # N m per m of tip deflection
        self._a = math.exp(-2 * math.pi * rate_cutoff_hz * dt)  # low-pass pole
        self._N = N
        self.reset_state()

    def reset_state(self):
        self._w_dyn = 0.0
        self._w_prev = None
        self._w_rate = 0.0
        self._th_prev = None
        self._th_rate = 0.0
        self._tip_last_t = None

    @property
    def initialised(self) -> bool:
        return self._th_prev is not None

    _NAME = "reconstruction"

    def _reset(self, theta, tau, t, holding_torque, tip_deflection, at_rest) -> None:
        # The measurements at rest are not taken: the static part is the model's at each cycle's angle.
        self.reset_state()
        self._th_prev = float(theta)
        self._tip_last_t = t

    def _update(self, theta_meas, tau_applied, tip_meas, t, n_steps) -> Estimate:
        if self._th_prev is None:
            self._th_prev = theta_meas
        a, dt = self._a**n_steps, self.dt * n_steps
        self._th_rate = a * self._th_rate + (1 - a) * (theta_meas - self._th_prev) / dt
        self._th_prev = theta_meas
        w_static = float(self.model.static_tip_deflection(theta_meas))
        use_tip = tip_meas is not None and math.isfinite(tip_meas)
        if use_tip:
            if self._w_prev is not None:
                self._w_rate = a * self._w_rate + (1 - a) * (tip_meas - self._w_prev) / dt
            self._w_prev = tip_meas
            self._w_dyn = tip_meas - w_static
            self._tip_last_t = t
        else:
            # Beam lost: keep the last dynamic part, no rate information.
            self._w_rate = 0.0
            self._w_prev = None
        w = w_static + self._w_dyn
        rm = -self.model.holding_torque(theta_meas) + self.kappa * self._w_dyn
        return Estimate(
            theta_meas, self._th_rate, w, self._w_rate, rm, predicting=not use_tip, tip_age=self._tip_age(use_tip, t)
        )


def make_estimator(kind: str, params, n_modes: int = 4, dt: float = 1e-3, **kw):
    """'observer' -> ModalObserver, 'tip_mode' -> TipModeReconstruction."""
    if kind == "observer":
        return ModalObserver(params, n_modes=n_modes, dt=dt, **kw)
    if kind == "tip_mode":
        return TipModeReconstruction(params, n_modes=n_modes, dt=dt, **kw)
    raise ValueError(f"estimator must be 'observer' or 'tip_mode', got {kind!r}")
