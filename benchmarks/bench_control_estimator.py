"""Estimator comparison: modal Kalman observer vs the simplest reconstruction.

In-process closed loop (flexarm_experiments.sim_loop; flexarm_model plant, 4 modes,
ideal torque; sensors: 18-bit encoder, 2 N m load-cell noise, 50 um tracker
noise) under the PDE law, CPT 10 -> 80 -> 10 deg, with a 2 s tracker beam loss
in the middle of the up move. Figures: RMS error of the root moment, of w(L)
and w_dot(L) against the plant's truth (whole run, and during the loss), and
the tracking RMSE each estimator gives.

Run:  .venv/bin/python benchmarks/bench_control_estimator.py
Writes benchmarks/results/control_estimator.json.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np

from flexarm_control.core import ControllerConfig
from flexarm_control.laws import PDEGains
from flexarm_experiments.sim_loop import cpt_up_down, run_move
from flexarm_model.params import load_params


def rms(a):
    return float(np.sqrt(np.mean(np.square(a))))


def main():
    p = load_params()
    sched, T = cpt_up_down(math.radians(10), math.radians(80), t_move=10.0, t_rest=1.0, t0=0.5)
    loss = (4.0, 6.0)
    out = {"scenario": "CPT 10->80->10 deg, 10 s per direction; beam loss 4-6 s; K_p=12000, K_d=3000", "runs": {}}
    variants = {
        "observer (modal Kalman + disturbance state, default)": ("observer", {}),
        "observer without disturbance state (sigma_bias 0)": ("observer", {"sigma_bias": 0.0}),
        "tip_mode (static + first mode from the tracker)": ("tip_mode", {}),
    }
    for kind, (est, opts) in variants.items():
        t0 = time.perf_counter()
        r = run_move(
            p,
            p,
            ControllerConfig(estimator=est, estimator_options=opts, gains=PDEGains(12000.0, 3000.0, 0.5)),
            sched,
            T,
            math.radians(10),
            beam_loss=(loss,),
        )
        m = (r.t >= loss[0]) & (r.t < loss[1])
        d = {
            "tracking_rmse_deg": r.rmse_deg(),
            "root_moment_err_rms_Nm": rms(r.root_moment_est - r.root_moment_true),
            "root_moment_err_rms_loss_Nm": rms((r.root_moment_est - r.root_moment_true)[m]),
            "tip_err_rms_m": rms(r.tip_est - r.tip_true),
            "tip_err_rms_loss_m": rms((r.tip_est - r.tip_true)[m]),
            "tip_rate_err_rms_mps": rms(r.tip_rate_est - r.tip_rate_true),
            "tip_rate_err_rms_loss_mps": rms((r.tip_rate_est - r.tip_rate_true)[m]),
            "tip_rate_true_rms_mps": rms(r.tip_rate_true),
            "predicting_flag_matches_loss": bool(np.array_equal(r.predicting, m)),
            "wall_s": time.perf_counter() - t0,
        }
        out["runs"][kind] = d
        print(kind, json.dumps(d, indent=None), flush=True)
    # robustness: the same move with the controller's model 20 % light in E, I, m, L, M
    wrong = p.replace(E=0.8 * p.E, I=0.8 * p.I, rho=0.8 * p.rho, L=0.8 * p.L, M=0.8 * p.M)
    for kind, (est, opts) in variants.items():
        r = run_move(
            p,
            wrong,
            ControllerConfig(estimator=est, estimator_options=opts, gains=PDEGains(12000.0, 3000.0, 0.5)),
            sched,
            T,
            math.radians(10),
        )
        out["runs"][kind]["tracking_rmse_deg_model_minus20pct"] = r.rmse_deg()
        out["runs"][kind]["stayed_armed_model_minus20pct"] = bool(r.armed.all())
        print(kind, "-20 % model: RMSE", r.rmse_deg(), "armed", bool(r.armed.all()), flush=True)
    path = Path(__file__).parent / "results" / "control_estimator.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=1))
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
