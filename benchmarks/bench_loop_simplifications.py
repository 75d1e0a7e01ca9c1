#!/usr/bin/env python3
"""What the batched training loop leaves out, measured against the deployed loop.

    python benchmarks/bench_loop_simplifications.py [--out FILE]

``flexarm train`` steps many arms at once through
:class:`flexarm_planner.closed_loop.BatchClosedLoop`, which has the deployed
controller's gains (profile ``lockstep``) but simplifies the loop the graph runs:
the plant's own root moment (ideal sensing: no estimator, no sensor noise or
quantisation), θ_d handed over per 1 ms sample (no interpolator, no plan
contract), no delays. This runs the same moves through it (with the shipped and
with the paper's gains) and through :mod:`flexarm_experiments.rig_loop` (the deployed
loop, graph ``sim_full_lockstep``'s configuration) and writes each metric to
``benchmarks/results/loop_simplifications.json``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "results" / "loop_simplifications.json"
MOVES = ((10.0, 80.0), (80.0, 10.0), (30.0, 40.0))
SETTLE_S = 8.0
KEYS = (
    "max_dyn_deflection_during_mm",
    "max_dyn_deflection_after_mm",
    "rmse_tip_rate_dynamic_m_s",
    "settling_time_s",
    "tracking_rmse_deg",
    "peak_torque_N_m",
)


def batched_run(planner: str, case, P, settle_s: float, profile: str = "lockstep") -> dict:
    """The move through BatchClosedLoop, as the training environment drives it."""
    from flexarm_experiments import evaluate as ev
    from flexarm_planner.closed_loop import BatchClosedLoop
    from flexarm_planner.planners import cubic_duration_s, make_planner

    loop = BatchClosedLoop(
        [case.params], P, controller="pde", n_modes=4, profile=["lockstep"] + (["paper"] if profile == "paper" else [])
    )
    loop.reset_all(np.array([case.theta0]))
    pl = make_planner(planner, params=P, n_samples=100)
    pl.reset(case.theta0, case.theta_T)
    n_int = int(math.ceil((ev.TARGET_AT_S + cubic_duration_s(case.theta_T - case.theta0) + settle_s) / 0.1))
    logs = {k: [] for k in ("theta", "theta_dot", "tip_deflection", "tip_deflection_rate", "torque", "theta_d")}
    hold = int(round(ev.TARGET_AT_S / 0.1))
    for k in range(n_int):
        if k < hold:
            td = np.full((1, 100), case.theta0)
            tdd = tddd = np.zeros((1, 100))
        else:
            seg = pl.step()
            td, tdd, tddd = (a[None, :-1] for a in (seg.theta_d, seg.theta_d_dot, seg.theta_d_ddot))
        r = loop.advance(td, tdd, tddd, record=True)
        for key in logs:
            logs[key].append(r["logs"][key][0] if key != "theta_d" else td[0])
    out = {k: np.concatenate(v) for k, v in logs.items()}
    t = np.arange(out["theta"].size) * 1e-3
    return {
        "controller": "pde",
        "planner": planner,
        "case": case,
        "static_gain": ev.static_tip_gain(case.params, 4),
        "t": t,
        "theta_T": np.where(t >= ev.TARGET_AT_S, case.theta_T, np.nan),
        **out,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args(argv)
    from flexarm_experiments import evaluate as ev
    from flexarm_model import load_params

    P = load_params()
    rows = []
    t0 = time.monotonic()
    for planner in ("cpt", "zvd"):
        for a, b in MOVES:
            case = ev.Case(
                f"{a:g}->{b:g}", "raise" if b > a else "lower", math.radians(a), math.radians(b), False, P, {}
            )
            dep = ev.run_metrics(ev.run_case("pde", planner, case, P, SETTLE_S))
            bat = ev.run_metrics(batched_run(planner, case, P, SETTLE_S))
            pap = ev.run_metrics(batched_run(planner, case, P, SETTLE_S, "paper"))
            row = {
                "planner": planner,
                "move": case.name,
                "deployed": {k: dep[k] for k in KEYS},
                "batched": {k: bat[k] for k in KEYS},
                "batched_paper_gains": {k: pap[k] for k in KEYS},
            }
            rows.append(row)
            print(
                f"PDE+{planner.upper():4s} {case.name:6s} "
                + "  ".join(f"{k}: {dep[k]:.3g} / {bat[k]:.3g} / {pap[k]:.3g}" for k in KEYS),
                flush=True,
            )
    res = {
        "command": "python benchmarks/bench_loop_simplifications.py",
        "settle_s": SETTLE_S,
        "columns": "deployed = flexarm_experiments.rig_loop (sim_full_lockstep configuration), "
        "batched = flexarm_planner.closed_loop.BatchClosedLoop as flexarm train uses it "
        "(lockstep gains), "
        "batched_paper_gains = the same with the paper's printed gains (training config sac_paper.yaml)",
        "rows": rows,
        "wall_s": round(time.monotonic() - t0, 1),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(
        json.dumps(res, indent=2, default=lambda v: None if isinstance(v, float) and not math.isfinite(v) else v)
    )
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
