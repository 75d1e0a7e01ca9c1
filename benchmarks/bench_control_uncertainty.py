"""Benchmark (b): tracking RMSE under parameter error in the controller's model.

The paper's Table "Uncertainties": RMSE of theta for -40/-20/0/+20/+40 % error
in [E, I, m, L, M] (measured on the rig with a CPT move). Here: in-process
simulation (flexarm_experiments.sim_loop: flexarm_model plant with nominal
parameters, sensors with quantisation and noise, the full ControllerCore with
its observer and the 10 Hz -> 1 kHz interpolator), the *controller's* model
perturbed (flexarm_model.params.perturbed: with m and L both off by u, m = rho A L
is off by u, rho A unchanged), in the controller's model only. Two tables: all five parameters off by the
same fraction at once (the paper's rows), and one parameter at a time.

Run:  .venv/bin/python benchmarks/bench_control_uncertainty.py [--quick]
Writes benchmarks/results/control_uncertainty.json and prints the tables.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

from flexarm_control.config import controller_config
from flexarm_experiments.sim_loop import cpt_up_down, run_move
from flexarm_experiments.uncertainty import PAPER_RIG_RMSE_DEG as PAPER
from flexarm_experiments.uncertainty import PARAMS
from flexarm_model.params import load_params, perturbed

LEVELS = (-40, -20, 0, 20, 40)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="shorter move, joint table only")
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "control_uncertainty.json"))
    a = ap.parse_args()
    p = load_params()
    t_move = 6.0 if a.quick else 14.0
    sched, T = cpt_up_down(math.radians(10), math.radians(80), t_move=t_move, t_rest=1.0, t0=0.5)
    configs = {
        "shipped (K_p=12000, K_d=3000)": controller_config(),
        "paper gains (K_p=12000, K_d=15000)": controller_config("paper"),
    }
    res = {
        "scenario": f"CPT 10->80->10 deg, {t_move:g} s per direction, 1 s rests; plant nominal "
        f"(flexarm_model, 4 modes, ideal torque, 1 ms); sensors: 18-bit encoder, 2 N m load-cell "
        f"noise, 50 um tracker noise; controller model scaled; observer estimator",
        "paper_rig_rmse_deg": PAPER,
        "joint": {},
        "single": {},
    }
    t0 = time.perf_counter()
    for name, cfg in configs.items():
        res["joint"][name] = {}
        for lv in LEVELS:
            cp = perturbed(p, lv / 100, PARAMS)
            r = run_move(p, cp, cfg, sched, T, math.radians(10))
            res["joint"][name][lv] = {
                "rmse_deg": r.rmse_deg(),
                "armed_all": bool(r.armed.all()),
                "max_err_deg": math.degrees(float(abs(r.e).max())),
            }
            print(f"{name:38s} all {lv:+4d} %: RMSE {r.rmse_deg():.4f} deg (paper {PAPER[lv]:.4f})", flush=True)
    if not a.quick:
        cfg = configs["shipped (K_p=12000, K_d=3000)"]
        for w in PARAMS:
            res["single"][w] = {}
            for lv in LEVELS:
                if lv == 0:
                    res["single"][w][lv] = res["joint"]["shipped (K_p=12000, K_d=3000)"][0]
                    continue
                r = run_move(p, perturbed(p, lv / 100, (w,)), cfg, sched, T, math.radians(10))
                res["single"][w][lv] = {
                    "rmse_deg": r.rmse_deg(),
                    "armed_all": bool(r.armed.all()),
                    "max_err_deg": math.degrees(float(abs(r.e).max())),
                }
                print(f"shipped, {w} {lv:+4d} %: RMSE {r.rmse_deg():.4f} deg", flush=True)
    res["wall_s"] = time.perf_counter() - t0
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(res, indent=1))
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
