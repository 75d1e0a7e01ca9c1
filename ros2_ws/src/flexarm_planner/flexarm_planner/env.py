"""Training environment of the SAC planner: a gymnasium env and a truly batched SB3 VecEnv.

One planner step = 0.1 s = 100 samples of the 1 kHz PDE closed loop
(:class:`flexarm_planner.closed_loop.BatchClosedLoop`); all arms of the
:class:`FlexArmVecEnv` advance in one vectorised call per sample.

Paper section III-B / IV-C, with the choices the paper leaves open:

* state s_t = ⟨e_T, θ, θ̇, τ, ω(L), ω̇(L)⟩, raw ω̇(L); normalised by fixed
  physical scales (:mod:`flexarm_planner.observation`);
* action a ∈ [−1, 1]; θ̇_d = θ̇_max·a (θ̇_max = 5 deg/s), θ_d = ∫θ̇_d, θ_d
  starts at θ(0). ``action_hold``: ``foh`` (default, ours) ramps θ̇_d from the
  previous command to the new one over the step (θ̈_d = Δθ̇_d/0.1 s), ``zoh``
  (the paper) holds it (θ̈_d = 0): with ``zoh`` every change of command is a
  velocity step, which rings a 1.55 Hz beam by centimetres and which no
  exploration noise avoids (:func:`flexarm_planner.planners.velocity_hold`,
  the same code the planner node runs);
* reward R = W_e|e_T| + W_θ̇|θ̇| + W_ω̇|ω̇_dyn(L)| + W_θ̈d|θ̈_d| + R_reach + R_failure with the
  paper's weights, reading its units as degrees for angles (its failure test
  is "θ > 90") and SI for the beam: W_e = −5e-3 per deg, W_θ̇ = −1e-3 per deg/s,
  W_ω̇ = −0.3 per m/s (the config key is per cm/s: −0.003). Reach: |e_T| <
  0.1°, |θ̇| < 0.1°/s as printed; for the tip the printed 0.1 m/s would never
  bind, so ours is 0.1 cm/s = 1 mm/s (≈ 0.1 mm of residual amplitude at the
  1.55 Hz first mode): the +200 then pays for a move that ends without
  ringing, since at ζ = 0.01 a CPT's residual vibration takes ~20 s to decay
  below it. The reach test (:class:`~flexarm_planner.planners.ReachBand`,
  shared with the planner) also bounds |ω_dyn(L)| < 1 mm, ours: a rate test
  alone passes at each turning point of a ringing tip; with it the band is the
  evaluation's settling band (1 mm), so 0.1 cm/s is relaxed to 1 cm/s (the
  rate of a 1 mm first-mode ring is 0.97 cm/s). (A first run with W_ω̇ = −0.3 per cm/s made the vibration term
  100× larger than the target term; with the exploration noise it drowned
  the target signal: in two runs of 50k and 120k steps the policy did not learn
  to head for the target.) W_θ̈d (ours, −2e-3 per deg/s², 0 = the paper)
  prices a change of command directly, where the vibration it causes is paid
  for later and noisily: a 1 deg/s change costs 0.02, a smooth 0→5 deg/s
  start over 1 s 0.01 per step;
* the vibration term and the reach test use the *dynamic* tip rate
  ω̇_dyn = ω̇(L) − ω_s'(θ)θ̇ (ω_s the static sag, ≈ −0.117 m·cos θ): the raw
  rate of a vibration-free 5 deg/s move is ≈ 1 cm/s from the changing static
  sag alone (flexarm_model.metrics), which is not vibration and would make the reach test
  depend on speed;
* reaching ends the episode (terminated, +200); leaving [0°, 90°] at any
  1 ms sample ends it (terminated, −200); 300 steps truncate it;
* random θ(0), θ_T uniform in [0°, 90°] (at least ``min_move_deg`` apart);
  domain randomisation ±10 % (uniform) on L, M, I_m, ρA (via ρ) and EI (via E)
  per arm per episode; the beam mass m = ρA·L follows from ρA and L (the
  paper lists m separately, but it is not an independent parameter of the
  beam). The PDE controller keeps the nominal parameters.

Seeding: arm i of a VecEnv seeded with s draws from ``np.random.default_rng(s + i)``,
exactly as a single :class:`FlexArmEnv` seeded with s + i, so the two agree
step by step (tested).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Sequence

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecEnv

from flexarm_model import ArmParams, load_params

from . import observation as obsmod
from .closed_loop import CONTROLLERS, BatchClosedLoop
from .planners import (
    ACTION_HOLDS,
    InputShaper,
    ReachBand,
    cubic_duration_s,
    first_mode,
    residual_command,
    shaped_cubic,
    velocity_hold,
)

RANDOMISED = ("L", "M", "I_m", "rho", "E")
MOVE_SIZES = ("uniform", "log_uniform")
VIBRATION_MEASURES = ("sample", "interval_rms")


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """Environment settings (``env:`` section of the training config)."""

    n_modes: int = 3  # the paper simulates three modes
    plant_dt_s: float = 1e-3  # 1 kHz controller and plant step
    planner_dt_s: float = 0.1  # 10 Hz decisions
    max_episode_steps: int = 300
    theta_dot_max_deg_s: float = 5.0
    theta_min_deg: float = 0.0
    theta_max_deg: float = 90.0
    min_move_deg: float = 1.0
    # How a move is drawn (ours): "uniform" = θ(0) and θ_T uniform (the paper); "log_uniform" =
    # its size log-uniform over [min_move_deg, the range], a random direction, θ(0) uniform where
    # it fits. Uniform ends give few small moves, and a small move's episode is short: moves
    # under 5° are ~1 % of the transitions, yet they ring the most (a 2° move's cubic has 42×
    # the peak acceleration of an 85° one).
    move_sizes: str = "uniform"
    w_e_per_deg: float = -5e-3
    w_theta_dot_per_deg_s: float = -1e-3
    w_omega_dot_per_cm_s: float = -0.003  # = paper's -0.3 per m/s
    # What W_ω̇ prices (ours): "sample" = |ω̇_dyn(L)| at the decision (the paper's state); with
    # "interval_rms" the RMS of ω̇_dyn(L) over the step's 1 ms samples, what the evaluation's
    # RMSE integrates. One sample in 100 of a 2-15 Hz ring is an aliased, noisy price.
    vibration_measure: str = "sample"
    r_reach: float = 200.0
    r_failure: float = -200.0
    reach_e_T_deg: float = 0.1
    reach_theta_dot_deg_s: float = 0.1
    reach_omega_dot_cm_s: float = 1.0
    reach_tip_deflection_mm: float = 1.0
    action_hold: str = "foh"  # foh (ours) | zoh (the paper)
    w_theta_d_ddot_per_deg_s2: float = -2e-3  # ours; 0 = the paper's reward
    randomise_fraction: float = 0.1
    controller: str = "pde"
    # The controller's gains: its config profile (flexarm_control.config), "lockstep" = what the
    # graph and `flexarm evaluate` run; "paper" = the paper's printed gains.
    controller_profile: str = "lockstep"
    params_file: str = ""  # "" = the rig (flexarm_model/config/rig.yaml)
    # The task (ours, docs/planner.md): "velocity" = the paper's (the action is θ̇_d);
    # "residual_zvd" = the action is a bounded residual rate added to the ZVD-shaped CPT.
    task: str = "velocity"
    residual_scale_deg_s: float = 1.0  # |δθ̇| bound of the residual task
    w_residual_per_deg_s: float = 0.0  # residual task: price on |δθ̇| (0 = none)
    # Residual task: > 0 makes the action a change of δθ̇, at most this per decision (smooth by
    # construction: a noisy policy cannot step the residual); 0: the action is δθ̇ itself.
    residual_increment_deg_s: float = 0.0
    # Residual task: |action| up to this is a zero residual (planners.residual_command); 0: none.
    residual_deadband: float = 0.0
    # Sensing as the deployed planner sees it (ours): per episode a factor u in [0, max] on the
    # simulator's sensor noise (flexarm_sim SensorNoise: tracker, encoder rate), the tip rate
    # then fitted over tip_rate_window_s as planner_core does; 0 = ideal sensing.
    sensor_noise_max: float = 0.0
    # Window of that fit [s] (ours): the policy's metadata carries it and the node fits over the
    # same. 20 ms: ±0.6 mm/s of noise at the tracker's 15 µm, 10 ms late; 80 ms: 8x less, 40 ms late.
    tip_rate_window_s: float = obsmod.TIP_RATE_WINDOW_S
    # Decision latency (ours): each step the observation is taken this many 1 ms samples
    # before the decision's interval starts, uniform in [0, max].
    latency_max_samples: int = 0

    def __post_init__(self) -> None:
        checks = {
            "n_modes": self.n_modes >= 1,
            "plant_dt_s": self.plant_dt_s > 0,
            "planner_dt_s": self.planner_dt_s >= self.plant_dt_s,
            "max_episode_steps": self.max_episode_steps >= 1,
            "theta_dot_max_deg_s": self.theta_dot_max_deg_s > 0,
            "theta range": 0 <= self.theta_min_deg < self.theta_max_deg <= 90,
            "min_move_deg": 0 <= self.min_move_deg < self.theta_max_deg - self.theta_min_deg,
            "vibration_measure": self.vibration_measure in VIBRATION_MEASURES,
            "move_sizes": self.move_sizes in MOVE_SIZES and (self.move_sizes == "uniform" or self.min_move_deg > 0),
            "randomise_fraction": 0 <= self.randomise_fraction < 0.5,
            "reach thresholds": min(
                self.reach_e_T_deg, self.reach_theta_dot_deg_s, self.reach_omega_dot_cm_s, self.reach_tip_deflection_mm
            )
            > 0,
            "action_hold": self.action_hold in ACTION_HOLDS,
            "w_theta_d_ddot_per_deg_s2": self.w_theta_d_ddot_per_deg_s2 <= 0,
            "controller": self.controller in CONTROLLERS,
            "task": self.task in obsmod.TASKS,
            "residual_scale_deg_s": 0 < self.residual_scale_deg_s <= self.theta_dot_max_deg_s,
            "w_residual_per_deg_s": self.w_residual_per_deg_s <= 0,
            "residual_increment_deg_s": 0 <= self.residual_increment_deg_s <= self.residual_scale_deg_s,
            "residual_deadband": 0 <= self.residual_deadband < 1,
            "sensor_noise_max": 0 <= self.sensor_noise_max <= 10,
            "latency_max_samples": 0 <= self.latency_max_samples < self.planner_dt_s / self.plant_dt_s,
            "controller_profile": self.controller_profile in ("lockstep", "paper"),
            # whole samples, at least two, all inside one interval after the latency
            "tip_rate_window_s": 2 * self.plant_dt_s
            <= self.tip_rate_window_s
            <= (self.planner_dt_s / self.plant_dt_s - self.latency_max_samples) * self.plant_dt_s + 1e-12,
        }
        bad = [k for k, ok in checks.items() if not ok]
        if bad:
            raise ValueError(f"invalid env config: {', '.join(bad)} ({self})")
        ratio = self.planner_dt_s / self.plant_dt_s
        if abs(ratio - round(ratio)) > 1e-9:
            raise ValueError("planner_dt_s must be a whole number of plant steps")

    @property
    def substeps(self) -> int:
        return int(round(self.planner_dt_s / self.plant_dt_s))

    @classmethod
    def from_dict(cls, d: dict | None) -> "EnvConfig":
        d = dict(d or {})
        unknown = set(d) - {f.name for f in dataclasses.fields(cls)}
        if unknown:
            raise ValueError(f"unknown env config key(s) {sorted(unknown)}")
        return cls(**d)


def draw_move(rng: np.random.Generator, lo: float, hi: float, min_move: float, sizes: str) -> tuple[float, float]:
    """(θ(0), θ_T) [rad] of one episode (``EnvConfig.move_sizes``)."""
    if sizes == "log_uniform":
        size = math.exp(rng.uniform(math.log(min_move), math.log(hi - lo)))
        theta0 = rng.uniform(lo, hi - size)
        return (theta0, theta0 + size) if rng.uniform() < 0.5 else (theta0 + size, theta0)
    theta0 = rng.uniform(lo, hi)
    theta_T = rng.uniform(lo, hi)
    while abs(theta_T - theta0) < min_move:
        theta_T = rng.uniform(lo, hi)
    return theta0, theta_T


def nominal_params(cfg: EnvConfig) -> ArmParams:
    return load_params(cfg.params_file or None)


def randomise_params(p: ArmParams, rng: np.random.Generator, fraction: float) -> ArmParams:
    """±fraction uniform on L, M, I_m, ρ (→ ρA) and E (→ EI)."""
    f = rng.uniform(1.0 - fraction, 1.0 + fraction, size=len(RANDOMISED))
    return p.scaled(**dict(zip(RANDOMISED, f)))


class _ArmTask:
    """The batched task core shared by the single env and the VecEnv."""

    def __init__(self, n: int, cfg: EnvConfig) -> None:
        from flexarm_sim.plant import SensorNoise

        self.cfg = cfg
        self.n = n
        self.nominal = nominal_params(cfg)
        self.loop = BatchClosedLoop(
            [self.nominal] * n,
            self.nominal,
            controller=cfg.controller,
            n_modes=cfg.n_modes,
            dt_s=cfg.plant_dt_s,
            profile=["lockstep"] + (["paper"] if cfg.controller_profile == "paper" else []),
        )
        self.rngs = [np.random.default_rng() for _ in range(n)]
        self.theta_T = np.zeros(n)
        self.theta_d = np.zeros(n)
        self.theta_d_dot = np.zeros(n)  # last command [rad/s] (the ramp's start with foh)
        self.reach = ReachBand(
            cfg.reach_e_T_deg, cfg.reach_theta_dot_deg_s, cfg.reach_omega_dot_cm_s, cfg.reach_tip_deflection_mm
        )
        self.steps = np.zeros(n, dtype=np.int64)
        self.static_gain = self.loop.static_tip_gain()
        self.lo = math.radians(cfg.theta_min_deg)
        self.hi = math.radians(cfg.theta_max_deg)
        self.theta_dot_max = math.radians(cfg.theta_dot_max_deg_s)
        self.episode_params: list[ArmParams] = [self.nominal] * n
        self._tau_axis = np.arange(cfg.substeps) * cfg.plant_dt_s
        # Sensing: the deployed planner's (simulator noise × a per-episode factor, fitted tip rate).
        noise = SensorNoise()
        self.sigma_tip_m, self.sigma_theta_dot = float(noise.tracker), float(noise.encoder_velocity)
        self.noise_factor = np.zeros(n)
        self.n_fit = max(2, int(round(cfg.tip_rate_window_s / cfg.plant_dt_s)))
        self._fit_t = np.arange(self.n_fit) * cfg.plant_dt_s
        self._tail = None  # (B, n_fit) ω(L) samples behind the last observation
        self._latency = 0
        self._noise_rng = np.random.default_rng()
        # Residual task: the ZVD-shaped CPT each arm follows (the shaper tuned to the nominal
        # arm, as the planner node tunes it), the residual's offset δθ and last rate δθ̇.
        self.residual = cfg.task == "residual_zvd"
        self.residual_max = math.radians(cfg.residual_scale_deg_s)
        self.residual_increment = math.radians(cfg.residual_increment_deg_s)
        w, z = first_mode(self.nominal, "clamped")
        self.shaper = InputShaper.design("zvd", w, z)
        self.ref_theta0 = np.zeros(n)
        self.ref_T = np.ones(n)  # the CPT's duration [s]
        self.t_move = np.zeros(n)  # time since the episode's start [s]
        self.offset = np.zeros(n)  # δθ [rad]
        self.r_prev = np.zeros(n)  # δθ̇ [rad/s]

    def seed_arm(self, i: int, seed: int | None) -> None:
        self.rngs[i] = np.random.default_rng(seed)
        if i == 0:
            # Sensor noise and latency draw from a stream of their own (the arms' streams stay
            # those of the paper's task).
            self._noise_rng = np.random.default_rng(None if seed is None else [int(seed), 1])

    def reset_arm(self, i: int, options: dict | None = None) -> None:
        rng, cfg = self.rngs[i], self.cfg
        options = options or {}
        p = randomise_params(self.nominal, rng, cfg.randomise_fraction) if cfg.randomise_fraction > 0 else self.nominal
        if "params" in options:
            p = options["params"]
        theta0, theta_T = draw_move(rng, self.lo, self.hi, math.radians(cfg.min_move_deg), cfg.move_sizes)
        # Drawn only when used, so the paper's task keeps its random streams.
        if cfg.sensor_noise_max > 0:
            self.noise_factor[i] = rng.uniform(0.0, cfg.sensor_noise_max)
        theta0 = float(options.get("theta0", theta0))
        theta_T = float(options.get("theta_T", theta_T))
        self.loop.set_params(i, p)
        self.episode_params[i] = p
        self.static_gain[i] = self.loop.static_tip_gain()[i]
        self.loop.reset_arm(i, theta0)
        self.theta_T[i] = theta_T
        self.theta_d[i] = theta0
        self.theta_d_dot[i] = 0.0
        self.steps[i] = 0
        self.ref_theta0[i] = theta0
        self.ref_T[i] = cubic_duration_s(theta_T - theta0, self.theta_dot_max)
        self.t_move[i] = 0.0
        self.offset[i] = 0.0
        self.r_prev[i] = 0.0
        if self._tail is not None:
            self._tail[i] = self.loop.outputs().tip_deflection[i]

    # ------------------------------------------------------------------ reference
    def reference(self, t: np.ndarray):
        """θ_ref, θ̇_ref, θ̈_ref of each arm's ZVD-shaped CPT at times ``t`` since its start
        ((n,) or (n, K)); the same sum of delayed CPTs as planners.ShapedCubicPlanner."""
        t = np.asarray(t, dtype=float)
        shape = (self.n,) + (1,) * (t.ndim - 1)
        return shaped_cubic(
            t, self.ref_theta0.reshape(shape), self.theta_T.reshape(shape), self.ref_T.reshape(shape), self.shaper
        )

    def reference_time_to_go(self) -> np.ndarray:
        return np.maximum(self.ref_T + self.shaper.duration_s - self.t_move, 0.0)

    # ------------------------------------------------------------------ observation
    def _sensed(self, o):
        """(ω(L), ω̇(L), θ̇) as the deployed planner sees them."""
        if self.cfg.sensor_noise_max <= 0 or self._tail is None:
            return o.tip_deflection, o.tip_deflection_rate, o.theta_dot
        rng = self._noise_rng
        f = self.noise_factor[:, None]
        w = self._tail + f * self.sigma_tip_m * rng.standard_normal(self._tail.shape)
        rate = obsmod.fitted_rate(self._fit_t[None, :], w)
        theta_dot = o.theta_dot + self.noise_factor * self.sigma_theta_dot * rng.standard_normal(self.n)
        return w[:, -1], rate, theta_dot

    def observe(self, o=None) -> np.ndarray:
        o = o if o is not None else self.loop.outputs()
        w, wd, thd = self._sensed(o)
        raw = obsmod.build_state(self.theta_T, o.theta, thd, self.loop.tau, w, wd)
        if self.residual:
            ref, ref_v, ref_a = self.reference(self.t_move)
            raw = np.concatenate(
                [
                    raw,
                    np.stack(
                        [ref - o.theta, ref_v, ref_a, self.offset, self.r_prev, self.reference_time_to_go()], axis=-1
                    ),
                ],
                axis=-1,
            )
        return obsmod.normalise(raw, self.cfg.task)

    def dynamic_rate(self, tip_deflection_rate, theta, theta_dot) -> np.ndarray:
        """ω̇_dyn = ω̇(L) − ω_s'(θ)θ̇ with ω_s = −g_s cos θ [m/s], per arm: (B,) samples or a
        recorded interval's (B, K) logs (``BatchClosedLoop.advance(record=True)``)."""
        gain = self.static_gain.reshape((-1,) + (1,) * (np.ndim(theta) - 1))
        return tip_deflection_rate - gain * np.sin(theta) * theta_dot

    def _interval_rate(self, logs: dict) -> np.ndarray:
        return self.dynamic_rate(logs["tip_deflection_rate"], logs["theta"], logs["theta_dot"])

    # ------------------------------------------------------------------ step
    def _plan(self, a: np.ndarray):
        """θ_d, θ̇_d, θ̈_d (n, K) of this interval for the actions, the interval's end state, and
        |Δ command|/dt [deg/s²] (the θ̈_d price)."""
        cfg = self.cfg
        if not self.residual:
            v = self.theta_dot_max * a
            (theta_d, vel, acc), end, price = self._hold(self.theta_d, self.theta_d_dot, v)
            return theta_d, vel, acc, (end[0], end[1], None, v), price
        # residual: θ_d = θ_ref + δθ; δθ̇ ramps (foh) or holds (zoh) to r, where r is bounded so
        # that |θ̇_ref + r| ≤ θ̇_max at the interval's end (the reference alone never exceeds it).
        r = residual_command(self.r_prev, a, self.residual_max, self.residual_increment, self.cfg.residual_deadband)
        ref_end = self.reference(self.t_move + cfg.planner_dt_s)
        r = np.clip(r, -self.theta_dot_max - ref_end[1], self.theta_dot_max - ref_end[1])
        ref, ref_v, ref_a = self.reference(self.t_move[:, None] + self._tau_axis[None, :])
        (dp, dv, da), end, price = self._hold(self.offset, self.r_prev, r)
        return (ref + dp, ref_v + dv, ref_a + da, (ref_end[0] + end[0], ref_end[1] + end[1], end[0], end[1]), price)

    def _hold(self, start: np.ndarray, v_prev: np.ndarray, v: np.ndarray):
        """The velocity command ``v`` held (cfg.action_hold) from ``start``, ``v_prev`` over this
        interval: (position, rate, acceleration) (n, K) on the substep axis, the same at the
        interval's end (n,), and |Δ command|/dt [deg/s²]."""
        cfg = self.cfg
        profile = velocity_hold(
            start[:, None], v_prev[:, None], v[:, None], self._tau_axis[None, :], cfg.planner_dt_s, cfg.action_hold
        )
        end = velocity_hold(start, v_prev, v, cfg.planner_dt_s, cfg.planner_dt_s, cfg.action_hold)
        return profile, end, np.degrees(np.abs(v - v_prev)) / cfg.planner_dt_s

    def step(self, actions: np.ndarray):
        cfg = self.cfg
        a = np.clip(np.asarray(actions, dtype=float).reshape(self.n), -1.0, 1.0)
        a = np.where(np.isfinite(a), a, 0.0)  # a NaN action holds θ_d (SB3 never sends one)
        theta_d, vel, acc, end, theta_d_ddot_deg_s2 = self._plan(a)
        K = theta_d.shape[1]
        self.theta_d, self.theta_d_dot = end[0], end[1]  # at the interval's end
        if self.residual:
            self.offset, self.r_prev = end[2], end[3]
            self.t_move = self.t_move + cfg.planner_dt_s
        # The next decision's observation is taken `latency` samples before its interval starts.
        lat = self._latency
        tail = self.n_fit if cfg.sensor_noise_max > 0 else 0
        record = cfg.vibration_measure == "interval_rms"
        res = self.loop.advance(theta_d[:, : K - lat], vel[:, : K - lat], acc[:, : K - lat], record=record, tail=tail)
        if tail:
            self._tail = res["tail_tip_deflection"]
        obs = self.observe(res["outputs"])
        if record:
            sq = np.sum(self._interval_rate(res["logs"]) ** 2, axis=1)
        if lat:
            res2 = self.loop.advance(theta_d[:, K - lat :], vel[:, K - lat :], acc[:, K - lat :], record=record)
            if record:
                sq = sq + np.sum(self._interval_rate(res2["logs"]) ** 2, axis=1)
            res = {
                "outputs": res2["outputs"],
                "theta_min": np.minimum(res["theta_min"], res2["theta_min"]),
                "theta_max": np.maximum(res["theta_max"], res2["theta_max"]),
                "finite": res["finite"] & res2["finite"],
            }
        self.steps += 1
        o = res["outputs"]
        e_T_deg = np.degrees(self.theta_T - o.theta)
        theta_dot_deg_s = np.degrees(o.theta_dot)
        omega_dot_dyn = self.dynamic_rate(o.tip_deflection_rate, o.theta, o.theta_dot)
        omega_dot_cm_s = 100.0 * omega_dot_dyn
        vibration_cm_s = 100.0 * np.sqrt(sq / K) if record else np.abs(omega_dot_cm_s)
        omega_dyn = o.tip_deflection + self.static_gain * np.cos(o.theta)
        failed = (res["theta_min"] < self.lo) | (res["theta_max"] > self.hi) | ~res["finite"]
        reached = self.reach.holds(self.theta_T - o.theta, o.theta_dot, omega_dyn, omega_dot_dyn) & ~failed
        if self.residual:
            # The move is over when the reference is (θ_d then holds θ_T + δθ, inside the band).
            reached &= self.reference_time_to_go() <= 1e-9
        reward = (
            cfg.w_e_per_deg * np.abs(e_T_deg)
            + cfg.w_theta_dot_per_deg_s * np.abs(theta_dot_deg_s)
            + cfg.w_omega_dot_per_cm_s * vibration_cm_s
            + cfg.w_theta_d_ddot_per_deg_s2 * theta_d_ddot_deg_s2
            + (cfg.w_residual_per_deg_s * np.degrees(np.abs(self.r_prev)) if self.residual else 0.0)
            + np.where(reached, cfg.r_reach, 0.0)
            + np.where(failed, cfg.r_failure, 0.0)
        )
        reward = np.where(np.isfinite(reward), reward, cfg.r_failure)
        terminated = reached | failed
        truncated = (self.steps >= cfg.max_episode_steps) & ~terminated
        obs = np.where(np.isfinite(obs), obs, 0.0).astype(np.float32)
        if cfg.latency_max_samples > 0:
            self._latency = int(self._noise_rng.integers(0, cfg.latency_max_samples + 1))
        info = {"reached": reached, "failed": failed, "e_T_deg": e_T_deg, "omega_dot_dyn_cm_s": omega_dot_cm_s}
        return obs, reward.astype(np.float64), terminated, truncated, info


def _spaces(task: str = "velocity"):
    obs = spaces.Box(-obsmod.CLIP, obsmod.CLIP, shape=(len(obsmod.spec(task)[0]),), dtype=np.float32)
    act = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
    return obs, act


class FlexArmEnv(gym.Env):
    """One arm (gymnasium API). ``reset(options=...)`` accepts ``theta0``, ``theta_T`` [rad] and ``params``."""

    metadata = {"render_modes": []}

    def __init__(self, config: EnvConfig | dict | None = None) -> None:
        super().__init__()
        self.cfg = config if isinstance(config, EnvConfig) else EnvConfig.from_dict(config)
        self.observation_space, self.action_space = _spaces(self.cfg.task)
        self.task = _ArmTask(1, self.cfg)
        self.render_mode = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self.task.seed_arm(0, seed)
        self.task.reset_arm(0, options)
        return self.task.observe()[0], {}

    def step(self, action):
        obs, r, term, trunc, info = self.task.step(np.asarray(action, dtype=float).reshape(1))
        return (
            obs[0],
            float(r[0]),
            bool(term[0]),
            bool(trunc[0]),
            {k: (bool(v[0]) if v.dtype == bool else float(v[0])) for k, v in info.items()},
        )


class FlexArmVecEnv(VecEnv):
    """N arms stepped in one vectorised call (not a loop over envs), SB3 auto-reset semantics."""

    def __init__(self, num_envs: int, config: EnvConfig | dict | None = None, seed: int | None = None) -> None:
        self.cfg = config if isinstance(config, EnvConfig) else EnvConfig.from_dict(config)
        self.render_mode = None
        obs_space, act_space = _spaces(self.cfg.task)
        self.task = _ArmTask(int(num_envs), self.cfg)
        super().__init__(int(num_envs), obs_space, act_space)
        self._actions = np.zeros(self.num_envs)
        self._episode_returns = np.zeros(self.num_envs)
        self._episode_lengths = np.zeros(self.num_envs, dtype=np.int64)
        if seed is not None:
            self.seed(seed)

    def seed(self, seed: int | None = None):
        seeds = [None if seed is None else int(seed) + i for i in range(self.num_envs)]
        self._seeds = list(seeds)
        return seeds

    def reset(self):
        for i in range(self.num_envs):
            if self._seeds[i] is not None:
                self.task.seed_arm(i, self._seeds[i])
            self.task.reset_arm(i, self._options[i] or None)
        self._reset_seeds()
        self._reset_options()
        self._episode_returns[:] = 0.0
        self._episode_lengths[:] = 0
        self.reset_infos = [{} for _ in range(self.num_envs)]
        return self.task.observe()

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions, dtype=float).reshape(self.num_envs)

    def step_wait(self):
        obs, rew, term, trunc, info = self.task.step(self._actions)
        self._episode_returns += rew
        self._episode_lengths += 1
        dones = term | trunc
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        for i in np.flatnonzero(dones):
            infos[i] = {
                "terminal_observation": obs[i].copy(),
                "TimeLimit.truncated": bool(trunc[i]),
                "episode": {"r": float(self._episode_returns[i]), "l": int(self._episode_lengths[i])},
                "is_success": bool(info["reached"][i]),
                "failed": bool(info["failed"][i]),
            }
            self.task.reset_arm(i)
            obs[i] = self.task.observe()[i]
            self._episode_returns[i] = 0.0
            self._episode_lengths[i] = 0
        return obs, rew.astype(np.float32), dones, infos

    def close(self) -> None:
        pass

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        idx = self._get_indices(indices)
        if attr_name == "render_mode":
            return [None for _ in idx]
        if not hasattr(self, attr_name):
            raise AttributeError(attr_name)
        return [getattr(self, attr_name) for _ in idx]

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        setattr(self, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list[Any]:
        raise AttributeError(f"FlexArmVecEnv has no per-env method {method_name!r}")

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]

    def _get_indices(self, indices) -> Sequence[int]:
        if indices is None:
            return range(self.num_envs)
        if isinstance(indices, int):
            return [indices]
        return list(indices)
