#!/usr/bin/env python3
"""Disturbances on the link: the paper's PDE law against the damped profile, in the deployed loop.

    python benchmarks/bench_disturbance.py [--quick] [--out FILE] [--md FILE]

Each case runs :mod:`flexarm_experiments.rig_loop` (the simulated plant on the wire with its
sensor noise, the drivers' decoding, ControllerCore with the lock-step graph's configuration)
with a tip force from the plant's ``Disturbances`` (ground truth):

* ``tip_impulse``: 200 N for 50 ms (10 N s) normal to the link, holding at 45 deg;
* ``tip_impulse_moving``: the same at the middle of a CPT move 10 -> 80 deg (planner: CPT);
* ``tip_force_step``: a sustained 50 N from t0 on, holding at 45 deg;
* ``payload_step``: the payload grows by 10 kg (20 -> 30 kg) at t0, holding at 45 deg
  (the link's shape carries over; ω_dyn after it against the new payload's static sag).

Laws: ``pde`` (the paper's eqs. 17-18, profile lockstep), ``pde_damped`` (+ profile
``damped``: partial cancellation of the root moment, docs/control.md) and ``pid`` (eq. 29).
Plants: nominal and every parameter of the paper's uncertainty set at -20 % and +20 %
(``flexarm_model.params.perturbed``); the controller always has the nominal model.

Settling: the dynamic tip deflection |ω(L) − ω_s(θ)| (ground truth) stays within 1 mm from
then on, counted from the disturbance's start (for the step: from when it is applied; the new
static deflection under the load is part of ω_dyn, so the step case reports the max only);
``null`` when it never does in the window. ``--quick``: the tip-impulse cases at hold.
Writes JSON ``{"cases": [{"law", "disturbance", "plant", "settling_s", "max_tip_mm",
"tracking_rmse_deg", "peak_torque_Nm"}, ...]}`` and a markdown table.
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "results" / "disturbance.json"
MD = ROOT / "docs" / "results" / "disturbance.md"
LAWS = ("pde", "pde_damped", "pid")
PLANTS = {"nominal": 0.0, "-20 %": -0.2, "+20 %": 0.2}
T0 = 2.0  # s: the disturbance starts
IMPULSE = (200.0, 0.05)  # N, s
STEP_FORCE = 50.0  # N
PAYLOAD_STEP_KG = 10.0
HOLD_DEG = 45.0
WINDOW_S = 30.0  # after the disturbance


def run_case(job) -> dict:
    law, disturbance, plant_name = job
    from flexarm_experiments.evaluate import TARGET_AT_S, loop_configs
    from flexarm_experiments.rig_loop import SchedulePlanner, make_rig_loop
    from flexarm_model import load_params
    from flexarm_model.params import perturbed
    from flexarm_planner.planner_core import PlannerCore
    from flexarm_planner.planners import cubic_duration_s, static_tip_gain

    nominal = load_params()
    frac = PLANTS[plant_name]
    plant = perturbed(nominal, frac) if frac else nominal
    ctrl, planner_kw, noise = loop_configs(law)
    targets = ()
    if disturbance == "tip_impulse_moving":
        th0, thT = math.radians(10.0), math.radians(80.0)
        core = PlannerCore("cpt", params=nominal, **planner_kw)
        t_move = cubic_duration_s(thT - th0)
        t_dist = TARGET_AT_S + core.plan_lead_s + 0.5 * t_move
        T = TARGET_AT_S + core.plan_lead_s + t_move + 20.0
        targets = [(TARGET_AT_S, thT)]
        planner = core
    else:
        th0 = math.radians(HOLD_DEG)
        t_dist, T = T0, T0 + WINDOW_S

        def hold(t):
            t = np.asarray(t, dtype=float)
            return np.full_like(t, th0), np.zeros_like(t), np.zeros_like(t)

        planner = SchedulePlanner(hold, T)
    payload = []
    if disturbance == "tip_force_step":
        forces = [(t_dist, math.inf, STEP_FORCE)]
    elif disturbance == "payload_step":
        forces, payload = [], [(t_dist, PAYLOAD_STEP_KG)]
    else:
        forces = [(t_dist, t_dist + IMPULSE[1], IMPULSE[0])]
    loop = make_rig_loop(plant, nominal, ctrl, planner, theta0=th0, seed=0, n_modes=4, noise=noise)
    wall = time.perf_counter()
    r = loop.run(T, targets=targets, tip_forces=forces, payload_steps=payload)
    wall = time.perf_counter() - wall
    after = r.t >= t_dist
    gain = np.full(r.t.shape, static_tip_gain(plant, 4))
    if payload:
        gain[after] = static_tip_gain(plant.replace(M=plant.M + PAYLOAD_STEP_KG), 4)
    w_dyn = r.tip_deflection + gain * np.cos(r.theta)
    out = np.nonzero((np.abs(w_dyn) > 1e-3) & after)[0]
    settling = None
    if disturbance != "tip_force_step":
        if out.size == 0:
            settling = 0.0
        elif out[-1] < r.t.size - 1 - int(1.0 / loop.dt):  # within 1 mm for the window's last second
            settling = float(r.t[out[-1] + 1] - t_dist)
    e = r.theta_d - r.theta
    return {
        "law": law,
        "disturbance": disturbance,
        "plant": plant_name,
        "settling_s": settling,
        "max_tip_mm": float(1e3 * np.abs(w_dyn[after]).max()),
        "tracking_rmse_deg": float(np.degrees(np.sqrt(np.mean(e[r.armed] ** 2)))),
        "peak_torque_Nm": float(np.abs(r.tau).max()),
        "armed_all": bool(r.armed.all()),
        "wall_s": round(wall, 1),
    }


def _fmt(v, spec):
    return "never" if v is None else format(v, spec)


def write_md(path: Path, cases: list[dict], command: str) -> None:
    L = [
        "# Disturbances on the link: the paper's law against the damped profile",
        "",
        f"Produced by: `{command}`; the JSON is `benchmarks/results/disturbance.json`.",
        "",
        "Deployed loop in one process (`flexarm_experiments.rig_loop`, graph sim_full_lockstep's controller "
        "configuration, the simulator's sensor noise); the controller always has the nominal model. "
        f"Tip impulse {IMPULSE[0]:g} N × {IMPULSE[1] * 1e3:g} ms normal to the link, at hold {HOLD_DEG:g}° "
        f"or mid-move (CPT 10° → 80°); step: {STEP_FORCE:g} N sustained; payload step +{PAYLOAD_STEP_KG:g} kg at hold "
        "(ω_dyn against the new static sag). Settling: |ω_dyn| ≤ 1 mm from "
        "then on, from the disturbance ('never': not within the window).",
        "",
        "| disturbance | plant | law | settling [s] | max ω_dyn [mm] | tracking RMSE [deg] | peak τ [N m] |",
        "|---|---|---|---|---|---|---|",
    ]
    for c in cases:
        L.append(
            f"| {c['disturbance']} | {c['plant']} | {c['law']} | {_fmt(c['settling_s'], '.2f')} | "
            f"{c['max_tip_mm']:.1f} | {c['tracking_rmse_deg']:.3f} | {c['peak_torque_Nm']:.0f} |"
        )
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(L) + "\n")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="the tip impulse at hold only")
    ap.add_argument("--out", type=Path, default=OUT)
    ap.add_argument("--md", type=Path, default=MD)
    ap.add_argument("--jobs", type=int, default=2)
    args = ap.parse_args(argv)
    kinds = ("tip_impulse",) if args.quick else ("tip_impulse", "tip_impulse_moving", "tip_force_step", "payload_step")
    jobs = [(law, d, p) for d in kinds for p in PLANTS for law in LAWS]
    t0 = time.perf_counter()
    with mp.get_context("spawn").Pool(max(1, args.jobs)) as pool:
        cases = pool.map(run_case, jobs, chunksize=1)
    for c in cases:
        print(
            f"{c['disturbance']:19s} {c['plant']:8s} {c['law']:10s} settling {_fmt(c['settling_s'], '6.2f')} s  "
            f"max {c['max_tip_mm']:6.1f} mm  rmse {c['tracking_rmse_deg']:.3f} deg  "
            f"peak {c['peak_torque_Nm']:5.0f} N m"
        )
    command = "python benchmarks/bench_disturbance.py" + (" --quick" if args.quick else "")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(
        json.dumps({"command": command, "wall_s": round(time.perf_counter() - t0, 1), "cases": cases}, indent=1) + "\n"
    )
    if not args.quick:
        write_md(args.md, cases, command)
    print(f"wrote {args.out}" + ("" if args.quick else f" and {args.md}"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
