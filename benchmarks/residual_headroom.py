"""How much a residual on the ZVD reference could buy at all: the best open-loop residual of one
move, searched with the plant known exactly, against the zero residual (the ZVD reference).

    python benchmarks/residual_headroom.py [--moves 11.3:13.3,48.4:41.5] [--generations 40] [--budget]

The residual task's loop (``flexarm_planner.env``, ``config/sac_residual.yaml``: the damped law
with the shipped gains, 10 Hz decisions ramped in between, |δθ̇| ≤ 1 deg/s) on the nominal
plant with 4 modes, no sensor noise, no latency. The cost is the time integral of ω̇_dyn(L)²
over ``--horizon-s`` (each step's RMS over its 1 ms samples, ``vibration_measure:
interval_rms``) plus a price that brings δθ back to zero by the end. The search is the
cross-entropy method over the residual's actions during the reference (64 candidates a
generation, the 8 best refit); what it finds is an upper bound of nothing and a lower bound of
what a residual can do here: a policy sees neither the plant nor the whole move ahead.

Beside it, where ZVD's ring is (``--budget``, the validation moves in the deployed loop of
``flexarm evaluate``, the damped law): its dynamic ω̇ RMSE, the floor (the same window with the
arm holding still at the move's start: the sensor noise through the controller), the share of
the squared rate in the first 3 s, and the spectrum's shares by band.

Prints the figures and writes benchmarks/results/residual_headroom.json.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "ros2_ws" / "src" / "flexarm_planner" / "config" / "sac_residual.yaml"
RESULTS = ROOT / "benchmarks" / "results" / "residual_headroom.json"
CANDIDATES, ELITE = 64, 8


def task_config():
    from flexarm_planner.env import EnvConfig

    env = yaml.safe_load(CONFIG.read_text())["/**"]["ros__parameters"]["env"]
    # One price only, the vibration's (cm/s per step, squared below); the rest of the reward off.
    env.update(
        sensor_noise_max=0.0,
        latency_max_samples=0,
        randomise_fraction=0.0,
        n_modes=4,
        vibration_measure="interval_rms",
        w_e_per_deg=0.0,
        w_theta_dot_per_deg_s=0.0,
        w_theta_d_ddot_per_deg_s2=0.0,
        w_residual_per_deg_s=0.0,
        w_omega_dot_per_cm_s=-1.0,
        r_reach=0.0,
        max_episode_steps=100000,
    )
    return EnvConfig.from_dict(env)


def rollout(task, theta0: float, theta_T: float, actions: np.ndarray, horizon: int) -> np.ndarray:
    """Cost of each row of ``actions`` (n, k): Σ over steps of the step's mean ω̇_dyn² [(cm/s)²]
    plus (100 per deg of δθ left at the end)²."""
    n = actions.shape[0]
    for i in range(n):
        task.seed_arm(i, 0)
        task.reset_arm(i, {"theta0": theta0, "theta_T": theta_T})
    cost = np.zeros(n)
    for k in range(horizon):
        a = actions[:, k] if k < actions.shape[1] else np.zeros(n)
        _, r, _, _, _ = task.step(a)
        cost += np.square(r)
    return cost + np.square(100.0 * np.degrees(np.abs(task.offset)))


def headroom(theta0_deg: float, theta_T_deg: float, horizon_s: float, generations: int, seed: int) -> dict:
    from flexarm_planner.env import _ArmTask
    from flexarm_planner.planners import cubic_duration_s

    cfg = task_config()
    task = _ArmTask(CANDIDATES, cfg)
    th0, thT = math.radians(theta0_deg), math.radians(theta_T_deg)
    horizon = int(round(horizon_s / cfg.planner_dt_s))
    # the residual acts while the reference runs (the cubic and the shaper's one period), then is zero
    ref_s = cubic_duration_s(thT - th0, math.radians(cfg.theta_dot_max_deg_s)) + 1.0 / 1.55
    n_act = min(horizon, int(math.ceil(ref_s / cfg.planner_dt_s)) + 2)
    zero = float(rollout(task, th0, thT, np.zeros((CANDIDATES, n_act)), horizon)[0])
    rng = np.random.default_rng(seed)
    mu, sd = np.zeros(n_act), np.full(n_act, 0.5)
    best, best_a = zero, np.zeros(n_act)
    for _ in range(generations):
        cand = np.clip(mu + sd * rng.standard_normal((CANDIDATES, n_act)), -1.0, 1.0)
        cand[0] = mu
        c = rollout(task, th0, thT, cand, horizon)
        elite = np.argsort(c)[:ELITE]
        if c[elite[0]] < best:
            best, best_a = float(c[elite[0]]), cand[elite[0]].copy()
        mu = 0.7 * cand[elite].mean(axis=0) + 0.3 * mu
        sd = 0.7 * cand[elite].std(axis=0) + 0.3 * sd + 0.01
    return {
        "move_deg": [theta0_deg, theta_T_deg],
        "horizon_s": horizon_s,
        "rms_zero_residual_mm_s": 10.0 * math.sqrt(zero / horizon),
        "rms_best_open_loop_mm_s": 10.0 * math.sqrt(best / horizon),
        "ratio": math.sqrt(best / zero),
        "best_actions": [round(float(a), 3) for a in best_a],
    }


BANDS_HZ = ((0.0, 1.0), (1.0, 2.2), (2.2, 5.0), (5.0, 8.0), (8.0, 15.0), (15.0, 500.0))


def ring_budget() -> list[dict]:
    """ZVD's ring on the validation moves against the floor of the same loop at rest."""
    from flexarm_experiments import evaluate as ev
    from flexarm_experiments.rig_loop import make_rig_loop
    from flexarm_model import load_params
    from flexarm_planner.planner_core import PlannerCore

    nominal = load_params()
    seed, n_pairs = ev._FIXED_SETS["validation"]
    ctrl, planner_kw, noise = ev.loop_configs("pde_damped")
    rows = []
    for case in ev.build_spread_cases(nominal, seed=seed, n_pairs=n_pairs):
        run = ev.run_case("pde_damped", "zvd", case, nominal, 20.0)
        t, th = run["t"], run["theta"]
        rate = run["tip_deflection_rate"] - run["static_gain"] * np.sin(th) * run["theta_dot"]
        power = np.abs(np.fft.rfft(rate)) ** 2
        f = np.fft.rfftfreq(t.size, t[1] - t[0])
        core = PlannerCore("zvd", params=nominal, **planner_kw)
        loop = make_rig_loop(case.params, nominal, ctrl, core, theta0=case.theta0, seed=0, n_modes=4, noise=noise)
        rest = loop.run(float(t[-1] - t[0]), targets=[])
        rest_run = dict(run, t=rest.t, theta=rest.theta, theta_dot=rest.theta_dot, theta_d=rest.theta_d)
        rest_run.update(theta_T=rest.theta_T, tip_deflection=rest.tip_deflection, torque=rest.torque)
        rest_run["tip_deflection_rate"] = rest.tip_deflection_rate
        rows.append(
            {
                "case": case.name,
                "zvd_rmse_mm_s": 1e3 * ev.run_metrics(run)["rmse_tip_rate_dynamic_m_s"],
                "floor_rmse_mm_s": 1e3 * ev.run_metrics(rest_run)["rmse_tip_rate_dynamic_m_s"],
                "share_first_3_s": float(np.sum(rate[t < 3.0] ** 2) / np.sum(rate**2)),
                "band_shares": {
                    f"{lo:g}-{hi:g} Hz": float(power[(f >= lo) & (f < hi)].sum() / power.sum()) for lo, hi in BANDS_HZ
                },
            }
        )
        r = rows[-1]
        print(
            f"{case.name}: ZVD {r['zvd_rmse_mm_s']:.2f} mm/s, at rest {r['floor_rmse_mm_s']:.2f}, "
            f"{100 * r['share_first_3_s']:.0f} % in the first 3 s, "
            + ", ".join(f"{k} {100 * v:.0f} %" for k, v in r["band_shares"].items()),
            flush=True,
        )
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--moves", default="11.3:13.3,48.4:41.5", help="theta0:theta_T pairs [deg] (validation's small moves)"
    )
    ap.add_argument("--horizon-s", type=float, default=3.0)
    ap.add_argument("--generations", type=int, default=40)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--budget", action="store_true", help="also ZVD's ring against the floor on the validation moves")
    ap.add_argument("--out", type=Path, default=RESULTS)
    a = ap.parse_args(argv)
    rows = []
    t0 = time.perf_counter()
    budget = ring_budget() if a.budget else None
    for item in a.moves.split(","):
        th0, thT = (float(x) for x in item.split(":"))
        row = headroom(th0, thT, a.horizon_s, a.generations, a.seed)
        rows.append(row)
        print(
            f"{th0:g} -> {thT:g} deg: zero residual (ZVD) {row['rms_zero_residual_mm_s']:.2f} mm/s, best open-loop "
            f"residual {row['rms_best_open_loop_mm_s']:.2f} mm/s ({row['ratio']:.2f}x) over {a.horizon_s:g} s",
            flush=True,
        )
    out = {
        "command": "python benchmarks/residual_headroom.py " + " ".join(argv if argv is not None else sys.argv[1:]),
        "config": str(CONFIG.relative_to(ROOT)),
        "generations": a.generations,
        "candidates": CANDIDATES,
        "seed": a.seed,
        "wall_s": round(time.perf_counter() - t0, 1),
        "rows": rows,
        "ring_budget": budget,
    }
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
