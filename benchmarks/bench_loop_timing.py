#!/usr/bin/env python3
"""Which controller settings hold on the real-time graph's sample timing, in the deployed loop.

    python benchmarks/bench_loop_timing.py [--quick] [--out FILE] [--md FILE]

Each case runs :mod:`flexarm_experiments.rig_loop` (the simulated plant on the wire with its sensor
noise, the drivers' decoding, ControllerCore) starting at rest at 0 deg (the range limit, where
the graphs start), arming there and following a CPT 0 -> 45 deg in 4 s from t = 1 s (the plan
handed to the core as the planner's would be), with the sample timing of

* ``lockstep``: one cycle per plant tick on that tick's sample (the lock-step graph);
* ``realtime``: what the real-time graph showed (``LoopDelays.realtime_graph``: joint samples
  2 ticks old, 25 % of cycles without a new one, the command a tick late, the tracker 3);
* ``realtime+late30``: that, and 30 % of the controller's cycles not run at all (a late period:
  the drive keeps the last command), the share ``loop.max_late_fraction`` bounds on the graph;
* ``sim_full``: the heavier timing of the whole graph (planner and recorder too) on this machine,
  and ``sim_full+late55`` beyond it (55 % of the cycles late, the command 2 ticks late);

against plants at nominal and with every parameter of the uncertainty set at -20 % / +20 %
(``flexarm_model.params.perturbed``; the controller keeps the nominal model).

Figures per case: whether the controller stayed armed from its arming on (a trip is a safe
state: range, tracking error), the largest |theta - theta_d| after arming, the sample-to-sample
torque noise at rest before the move (std of the command's difference, 0.5-1.0 s), and the
final |theta - 45 deg| (mean over the last 0.5 s). Writes JSON and a markdown table.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import multiprocessing as mp
import sys
import time
from pathlib import Path

import numpy as np

from flexarm_control.config import controller_config
from flexarm_experiments.rig_loop import LoopDelays, SchedulePlanner, make_rig_loop
from flexarm_experiments.sim_loop import cpt
from flexarm_model.params import load_params, perturbed

ROOT = Path(__file__).resolve().parents[1]
T_RUN, T0, T1 = 7.0, 1.0, 5.0
THETA_A, THETA_B = 0.0, math.radians(45.0)

#: name -> (law, controller profiles, parameter overrides)
CONTROLLERS = {
    "pde, disturbance state 3e4 (shipped default)": ("pde", [], {}),
    "pde, disturbance state 3e3": ("pde", [], {"estimator.sigma_bias": 3e3}),
    "pde, no disturbance state": ("pde", [], {"estimator.sigma_bias": 0.0}),
    "pde damped, disturbance state 3e3": ("pde", ["damped"], {"estimator.sigma_bias": 3e3}),
    "pde damped + realtime (real-time graphs)": ("pde", ["damped", "realtime"], {}),
    "pid, the paper's gains (shipped default)": ("pid", [], {}),
    "pid + realtime (sim_pid)": ("pid", ["realtime"], {}),
    "pde, hydraulic actuation, profile hydraulic (sim_hydraulic)": ("pde", ["hydraulic"], {}),
}
#: sim_full's own timing (the controller's trace over 10 500 cycles of `flexarm launch sim_full`,
#: no moves): samples 2.6 ms old at the median (p95 7.7 ms), 38 % of cycles without one, 27 % of
#: its periods over 1.5 ms (windows of 200: median 27 %, max 48 %), runs of 1.3 late ticks
SIM_FULL = LoopDelays(
    tip_ticks=4, command_ticks=1, joint_ticks=3, missed_sample_fraction=0.38, late_cycle_fraction=0.27
)
TIMINGS = {
    "lockstep": LoopDelays(),
    "realtime": LoopDelays.realtime_graph(),
    "realtime+late30": dataclasses.replace(LoopDelays.realtime_graph(), late_cycle_fraction=0.3),
    "sim_full": SIM_FULL,
    "sim_full+late55": dataclasses.replace(
        SIM_FULL, command_ticks=2, missed_sample_fraction=0.45, late_cycle_fraction=0.55
    ),
}
PLANTS = {"nominal": 0.0, "-20 %": -0.2, "+20 %": 0.2}


def schedule(t):
    return cpt(np.clip(t, T0, T1), T0, T1, THETA_A, THETA_B)


def run_case(job) -> dict:
    controller, timing, plant_name = job
    law, profiles, overrides = CONTROLLERS[controller]
    cfg = controller_config(profiles, overrides, law=law)
    p = load_params()
    frac = PLANTS[plant_name]
    plant = perturbed(p, frac) if frac else p
    loop = make_rig_loop(plant, p, cfg, SchedulePlanner(schedule, T_RUN), theta0=THETA_A, delays=TIMINGS[timing])
    r = loop.run(T_RUN)
    armed_at = int(np.argmax(r.armed)) if r.armed.any() else len(r.t)
    after = np.arange(len(r.t)) >= armed_at
    e = np.degrees(r.theta - r.theta_d)
    rest = (r.t >= 0.5) & (r.t < 1.0)
    end = r.t >= T_RUN - 0.5
    return {
        "controller": controller,
        "timing": timing,
        "plant": plant_name,
        "armed_at_s": float(r.t[armed_at]) if armed_at < len(r.t) else None,
        "stayed_armed": bool(armed_at < len(r.t) and r.armed[after].all()),
        "max_error_deg": float(np.max(np.abs(e[after]))) if after.any() else None,
        "torque_noise_Nm": float(np.std(np.diff(r.tau[rest]))),
        "final_error_deg": float(np.mean(np.abs(np.degrees(r.theta[end] - THETA_B)))),
        "min_theta_deg": float(np.degrees(np.min(r.theta))),
    }


def table(cases) -> str:
    lines = [
        "| controller | timing | plant | stayed armed | max abs(theta - theta_d) [deg] | torque noise at rest "
        "[N m] | final error [deg] | min theta [deg] |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for c in cases:
        lines.append(
            f"| {c['controller']} | {c['timing']} | {c['plant']} | {'yes' if c['stayed_armed'] else '**no**'} | "
            f"{c['max_error_deg']:.3f} | {c['torque_noise_Nm']:.1f} | {c['final_error_deg']:.3f} | "
            f"{c['min_theta_deg']:.2f} |"
        )
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="nominal plant, lockstep and realtime timing only")
    ap.add_argument("--out", default=str(ROOT / "benchmarks/results/loop_timing.json"))
    ap.add_argument("--md", default=str(ROOT / "docs/results/loop_timing.md"))
    ap.add_argument("--jobs", type=int, default=2)
    args = ap.parse_args(argv)
    timings = ["lockstep", "realtime"] if args.quick else list(TIMINGS)
    plants = ["nominal"] if args.quick else list(PLANTS)
    jobs = [(c, t, p) for c in CONTROLLERS for t in timings for p in plants]
    t0 = time.perf_counter()
    with mp.get_context("spawn").Pool(args.jobs) as pool:
        cases = pool.map(run_case, jobs)
    wall = time.perf_counter() - t0
    out = {
        "command": "python benchmarks/bench_loop_timing.py" + (" --quick" if args.quick else ""),
        "scenario": f"rest at 0 deg, CPT 0 -> 45 deg over {T0:g}-{T1:g} s, {T_RUN:g} s",
        "timings": {k: dataclasses.asdict(v) for k, v in TIMINGS.items() if k in timings},
        "wall_s": round(wall, 1),
        "cases": cases,
    }
    Path(args.out).write_text(json.dumps(out, indent=1) + "\n")
    md = (
        f"# Controller settings on the real-time graph's timing\n\n`{out['command']}` "
        f"({out['scenario']}; rig_loop, the deployed loop in one process).\n\n{table(cases)}\n"
    )
    Path(args.md).write_text(md)
    print(table(cases))
    print(f"wrote {args.out} and {args.md} ({wall:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
