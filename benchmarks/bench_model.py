#!/usr/bin/env python3
"""Beam-model benchmark: plant steps per second (one arm, a batch of 256) at
1 ms steps on one core, and the 1 ms integrator's error against a
tight-tolerance reference over 10 s.

    .venv/bin/python benchmarks/bench_model.py [--quick]

Prints the figures and writes benchmarks/results/model.json.
"""

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")  # one core, as the target says
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import numpy as np  # noqa: E402
from scipy.integrate import solve_ivp  # noqa: E402

from flexarm_model import ArmModel, BatchArmModel, load_params  # noqa: E402


def steps_per_second(fn, min_time=2.0):
    n, t0 = 0, time.perf_counter()
    while True:
        fn()
        n += 1
        dt = time.perf_counter() - t0
        if dt >= min_time:
            return n / dt


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="shorter timing runs")
    ap.add_argument("--modes", type=int, default=4)
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "model.json"))
    args = ap.parse_args(argv)
    min_time = 0.5 if args.quick else 3.0
    p = load_params()
    rng = np.random.default_rng(0)

    single = ArmModel(p, n_modes=args.modes)
    b1 = BatchArmModel([p], n_modes=args.modes)
    X1 = b1.equilibrium(0.3)
    T1 = b1.holding_torque(0.3)
    x = single.equilibrium(0.3)
    tau = single.holding_torque(0.3)

    def one_checked():
        nonlocal x
        x = single.step(x, tau)

    def one_raw():
        nonlocal X1
        X1 = b1.step(X1, T1)

    results = {"n_modes": args.modes, "dt_s": single.dt}
    results["single_arm_steps_per_s"] = steps_per_second(one_checked, min_time)
    results["single_arm_raw_steps_per_s"] = steps_per_second(one_raw, min_time)

    for B in (64, 256, 1024):
        params = [
            p.scaled(**{k: 1 + 0.1 * (2 * rng.random() - 1) for k in ("L", "rho", "E", "M", "I_m")}) for _ in range(B)
        ]
        batch = BatchArmModel(params, n_modes=args.modes)
        thetas = rng.uniform(0, np.pi / 2, B)
        XB = batch.equilibrium(thetas)
        TB = batch.holding_torque(thetas) + rng.normal(0, 100, B)

        def stepb():
            nonlocal XB
            XB = batch.step(XB, TB)

        results[f"batch_{B}_arm_steps_per_s"] = B * steps_per_second(stepb, min_time)

    # Integrator error over 10 s against DOP853 at rtol 1e-11, same zero-order-hold torque.
    T = 10.0
    n = int(round(T / single.dt))
    t = np.arange(n) * single.dt
    tau_prof = (
        single.holding_torque(0.2) + 400 * np.sin(2 * np.pi * 0.5 * t) + 300 * np.sign(np.sin(2 * np.pi * 2.3 * t))
    )
    x0 = single.equilibrium(0.2)
    t0 = time.perf_counter()
    X = single.simulate(x0, tau_prof)
    sim_s = time.perf_counter() - t0
    z = x0.copy()
    err_theta = err_tip = 0.0
    t0 = time.perf_counter()
    for k in range(n):
        z = solve_ivp(
            lambda _t, y: single.derivative(y, tau_prof[k]), (0, single.dt), z, method="DOP853", rtol=1e-11, atol=1e-13
        ).y[:, -1]
        err_theta = max(err_theta, abs(z[0] - X[k + 1, 0]))
        err_tip = max(err_tip, abs(single.outputs(z).tip_deflection - single.outputs(X[k + 1]).tip_deflection))
    ref_s = time.perf_counter() - t0
    results.update(
        {
            "integrator_10s_max_theta_error_rad": err_theta,
            "integrator_10s_max_tip_deflection_error_m": err_tip,
            "integrator_10s_wall_s": sim_s,
            "reference_10s_wall_s": ref_s,
            "training_budget_1p5e8_steps_minutes_at_batch_256": 1.5e8 / results["batch_256_arm_steps_per_s"] / 60,
            "machine": platform.processor() or platform.machine(),
            "python": sys.version.split()[0],
            "command": "python benchmarks/bench_model.py" + (" --quick" if args.quick else ""),
        }
    )
    for k, v in results.items():
        print(f"{k:55s} {v:.4g}" if isinstance(v, float) else f"{k:55s} {v}")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(results, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
