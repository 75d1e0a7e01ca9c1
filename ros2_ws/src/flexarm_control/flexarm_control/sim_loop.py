"""In-process closed loop (no ROS): flexarm_model plant + sensors + ControllerCore.

For tests and benchmarks of the control core: the plant is
``flexarm_model.ArmModel`` (its own, possibly perturbed, parameters) with, in
hydraulic mode, ``flexarm_model.hydraulics.HydraulicActuator``; the sensors
add encoder quantisation, load-cell and tracker noise and optional beam-loss
windows. Nothing here is a second beam model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from flexarm_model.arm import ArmModel

from .core import ControllerConfig, ControllerCore


def cpt(t, t0, t1, a, b):
    """The paper's cubic polynomial trajectory from a (t0) to b (t1): (p, v, acc)."""
    t = np.asarray(t, dtype=float)
    T = t1 - t0
    s = np.clip((t - t0) / T, 0.0, 1.0)
    inside = (t >= t0) & (t <= t1)
    return (a + (b - a) * (3 * s * s - 2 * s**3),
            np.where(inside, (b - a) * (6 * s - 6 * s * s) / T, 0.0),
            np.where(inside, (b - a) * (6 - 12 * s) / T**2, 0.0))


@dataclass
class SensorModel:
    encoder_resolution: float = 2 * math.pi / 2**18  # rad (18-bit absolute encoder)
    torque_noise: float = 2.0  # N m std (load cell through the linkage)
    velocity_noise: float = 2e-4  # rad/s std (encoder rate)
    tip_noise: float = 5e-5  # m std (tracker)
    beam_loss: tuple = ()  # ((t0, t1), ...) windows without tracker data
    seed: int = 0


@dataclass
class RunResult:
    t: np.ndarray
    theta: np.ndarray
    theta_d: np.ndarray
    tau: np.ndarray
    armed: np.ndarray
    root_moment_true: np.ndarray
    root_moment_est: np.ndarray
    tip_rate_true: np.ndarray
    tip_rate_est: np.ndarray
    tip_true: np.ndarray
    tip_est: np.ndarray
    predicting: np.ndarray
    valve: np.ndarray

    @property
    def e(self):
        return self.theta_d - self.theta

    def rmse_deg(self, mask=None):
        e = self.e if mask is None else self.e[mask]
        return math.degrees(float(np.sqrt(np.mean(e * e))))


def run_move(plant_params, ctrl_params, config: ControllerConfig, schedule, T: float,
             theta0: float, sensors: SensorModel | None = None, n_modes_plant: int = 4,
             hydraulic_params=None, command_delay_steps: int = 0) -> RunResult:
    """Simulate T seconds. schedule(t) -> (theta_d, theta_d_dot, theta_d_ddot) or None.

    The reference is handed to the controller as a 10 Hz trajectory of 11
    knots over the next 0.1 s (what the planner publishes), so the
    interpolator is in the loop. Controller clock = sim time.
    command_delay_steps: extra cycles between the command and the actuator
    (what DDS + CAN + the drive add on the simulated rig).
    """
    from collections import deque
    dt = config.dt
    sensors = sensors or SensorModel()
    rng = np.random.default_rng(sensors.seed)
    plant = ArmModel(plant_params, n_modes=n_modes_plant, dt=dt)
    ctrl = ControllerCore(ctrl_params, config)
    x = plant.equilibrium(theta0)
    tau_applied = plant.holding_torque(theta0)
    hyd = None
    if config.actuation == "hydraulic":
        from flexarm_model.hydraulics import HydraulicActuator, HydraulicParams

        hyd = HydraulicActuator(hydraulic_params or HydraulicParams(), ctrl.geometry)
        hyd.hold(theta0, tau_applied)
        force = hyd.last_force
    n = int(round(T / dt))
    rec = {k: np.empty(n) for k in ("t", "theta", "theta_d", "tau", "armed", "rm", "rme", "wd", "wde",
                                     "w", "we", "pred", "valve")}
    knots = np.linspace(0.0, 0.1, 11)
    pipe = deque()
    for k in range(n):
        t = k * dt
        if k % 100 == 0 and schedule is not None:
            ref = schedule(t + knots)
            if ref is not None:
                ctrl.set_trajectory(t, knots, *ref, now=t)
        o = plant.outputs(x, tau_applied)
        th_meas = round(o.theta / sensors.encoder_resolution) * sensors.encoder_resolution
        effort = tau_applied + sensors.torque_noise * rng.standard_normal()
        lost = any(a <= t < b for a, b in sensors.beam_loss)
        tip = None if lost else (o.tip_deflection + sensors.tip_noise * rng.standard_normal(), t)
        thd_meas = o.theta_dot + sensors.velocity_noise * rng.standard_normal()
        out = ctrl.step(t, (th_meas, thd_meas, effort, t), tip)
        pipe.append((out.tau, out.valve))
        cmd_tau, cmd_valve = pipe.popleft() if len(pipe) > command_delay_steps else (tau_applied, 0.0)
        if hyd is None:
            tau_next = cmd_tau
        else:
            force = hyd.step(cmd_valve, o.theta, o.theta_dot, dt)
            tau_next = hyd.torque(o.theta, force)
        est = out.estimate
        rec["t"][k] = t
        rec["theta"][k] = o.theta
        rec["theta_d"][k] = out.theta_d if out.armed else o.theta
        rec["tau"][k] = out.tau
        rec["armed"][k] = out.armed
        rec["rm"][k] = o.root_moment
        rec["rme"][k] = est.root_moment if est else math.nan
        rec["wd"][k] = o.tip_deflection_rate
        rec["wde"][k] = est.tip_deflection_rate if est else math.nan
        rec["w"][k] = o.tip_deflection
        rec["we"][k] = est.tip_deflection if est else math.nan
        rec["pred"][k] = est.predicting if est else True
        rec["valve"][k] = out.valve
        x = plant.step(x, tau_next)
        tau_applied = tau_next
    return RunResult(rec["t"], rec["theta"], rec["theta_d"], rec["tau"], rec["armed"].astype(bool),
                     rec["rm"], rec["rme"], rec["wd"], rec["wde"], rec["w"], rec["we"],
                     rec["pred"].astype(bool), rec["valve"])


def cpt_up_down(theta_a=math.radians(10), theta_b=math.radians(80), t_move=14.0, t_rest=2.0, t0=1.0):
    """CPT theta_a -> theta_b, rest, and back: schedule(t) for :func:`run_move`; total duration."""
    t1 = t0 + t_move
    t2 = t1 + t_rest
    t3 = t2 + t_move

    def schedule(t):
        t = np.asarray(t)
        up = cpt(t, t0, t1, theta_a, theta_b)
        down = cpt(t, t2, t3, theta_b, theta_a)
        sel = t < t2
        return tuple(np.where(sel, u, d) for u, d in zip(up, down))

    return schedule, t3 + t_rest
