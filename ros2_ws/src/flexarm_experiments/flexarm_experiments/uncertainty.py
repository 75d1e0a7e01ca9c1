"""Tracking under parameter error in the controller's model (the paper's Table
"Uncertainties"), in-process: ROS-free, used by ``flexarm reproduce`` and
``benchmarks/bench_control_uncertainty.py``.

Scenario: CPT 10° → 80° → 10° (14 s per direction, 1 s rests) on the nominal
plant, ideal torque, 1 ms, in the deployed loop (:mod:`flexarm_experiments.rig_loop`:
the simulator's sensors on the wire, 18-bit encoder, load-cell and tracker noise,
the drivers' decoding, the full ControllerCore with the shipped configuration,
its modal observer and the interpolator); only the *controller's* model is mis-set: E, I, m,
L, M all scaled by the same 1 + u (``flexarm_model.params.perturbed``: m = ρAL
scaled once, so +20 % is a 1.2x longer, 1.2x heavier beam).
"""

from __future__ import annotations

import math
from typing import Iterable, Sequence

from flexarm_control.core import ControllerConfig
from flexarm_control.laws import PDEGains
from flexarm_model.params import UNCERTAIN_PARAMS, ArmParams, load_params, perturbed

from .sim_loop import cpt_up_down, run_move

PAPER_RIG_RMSE_DEG = {-40: 0.2934, -20: 0.2257, 0: 0.1875, 20: 0.2041, 40: 0.2712}
PARAMS = UNCERTAIN_PARAMS
#: the shipped gains (the PDEGains defaults); the paper's K_d = 15000 needs a larger I_m
#: at the loop delay of the ROS graph (docs/control.md)
SHIPPED_GAINS = PDEGains()


def run(
    levels: Sequence[int] = (-40, -20, 0, 20, 40),
    params: ArmParams | None = None,
    gains: PDEGains = SHIPPED_GAINS,
    which: Iterable[str] = PARAMS,
    t_move: float = 14.0,
) -> list[dict]:
    """One row per level: ``uncertainty_pct``, ``tracking_rmse_deg``, ``max_error_deg``, ``armed_all``."""
    p = params if params is not None else load_params()
    which = tuple(which)
    sched, T = cpt_up_down(math.radians(10), math.radians(80), t_move=t_move, t_rest=1.0, t0=0.5)
    cfg = ControllerConfig(gains=gains)
    rows = []
    for lv in levels:
        r = run_move(p, perturbed(p, lv / 100, which), cfg, sched, T, math.radians(10))
        rows.append(
            {
                "uncertainty_pct": int(lv),
                "tracking_rmse_deg": r.rmse_deg(),
                "max_error_deg": math.degrees(float(abs(r.e).max())),
                "armed_all": bool(r.armed.all()),
                "paper_rig_rmse_deg": PAPER_RIG_RMSE_DEG.get(int(lv)),
            }
        )
    return rows
