"""A fixed reference through the deployed loop: the controller's tests and benchmarks.

``run_move`` drives :class:`flexarm_experiments.rig_loop.RigLoop` (the one
in-process loop: the simulated plant on the wire with its sensor noise, the
drivers' decoding, ControllerCore) with a reference θ_d(t) given as a
schedule, published as one plan on the trajectory contract, instead of a
planner core. Nothing here is a second plant, sensor model or loop.
"""

from __future__ import annotations

import math

import numpy as np

from flexarm_control.core import ControllerConfig
from flexarm_model.trajectory import cubic_trajectory

from .rig_loop import LoopDelays, LoopResult, SchedulePlanner, make_rig_loop


def cpt(t, t0, t1, a, b):
    """The paper's CPT from a (at t0) to b (at t1): (p, v, acc)."""
    return cubic_trajectory(np.asarray(t, dtype=float) - t0, a, b, t1 - t0)


def run_move(
    plant_params,
    ctrl_params,
    config: ControllerConfig,
    schedule,
    T: float,
    theta0: float,
    noise=None,
    beam_loss=(),
    n_modes_plant: int = 4,
    hydraulic_params=None,
    command_delay_steps: int = 0,
    seed: int = 0,
) -> LoopResult:
    """Simulate T seconds of the loop following schedule(t) -> (θ_d, θ̇_d, θ̈_d).

    ``noise``: the simulator's sensor noise (None: its defaults; "ideal": none);
    ``beam_loss``: ((t0, t1), ...) tracker beam interrupts; ``command_delay_steps``:
    ticks between the command and the drive (DDS + CAN on a real-time graph)."""
    loop = make_rig_loop(
        plant_params,
        ctrl_params,
        config,
        SchedulePlanner(schedule, T),
        theta0=theta0,
        seed=seed,
        n_modes=n_modes_plant,
        noise=noise,
        hydraulics=hydraulic_params,
        delays=LoopDelays(command_ticks=command_delay_steps),
    )
    return loop.run(T, faults=[(a, b, "tracker_beam_interrupt") for a, b in beam_loss])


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
