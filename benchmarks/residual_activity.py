"""What a residual policy does on the validation set's large moves, against its own reference.

    python benchmarks/residual_activity.py STEM [STEM ...] [--min-move-deg 20]

For each policy (a residual-task export, e.g. ``runs/NAME/policy/sac_policy``) and each
validation move of at least ``--min-move-deg`` (``flexarm evaluate --moves validation``: the
deployed loop in one process, the damped law): the RMS and mean of the policy's output δθ̇ while
its ZVD reference runs and after it, and the dynamic ω̇ RMSE of the move with the policy and
with its output replaced by zero (``--residual-off``: the reference alone). On these moves ZVD
is 1.5-2x the loop's floor at rest (``benchmarks/residual_headroom.py --budget``), so what the
residual adds shows here.

Prints the figures and writes benchmarks/results/residual_activity.json.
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
RESULTS = ROOT / "benchmarks" / "results" / "residual_activity.json"
TIME_TO_GO = -1  # the reference's time to go: the last component of the residual task's state


class Recorded:
    """The policy, with each (state, output) kept."""

    def __init__(self, policy) -> None:
        self.policy, self.metadata, self.backend = policy, policy.metadata, policy.backend
        self.calls: list[tuple[float, float]] = []

    def __call__(self, state):
        out = self.policy(state)
        self.calls.append((float(np.atleast_2d(state)[0, TIME_TO_GO]), float(np.ravel(out)[0])))
        return out


def activity(stem: str, min_move_deg: float) -> list[dict]:
    from flexarm_experiments import evaluate as ev
    from flexarm_model import load_params
    from flexarm_planner.policy import ResidualOff, load_policy

    nominal = load_params()
    seed, n_pairs = ev._FIXED_SETS["validation"]
    policy = load_policy(stem)
    rows = []
    for case in ev.build_spread_cases(nominal, seed=seed, n_pairs=n_pairs):
        if abs(math.degrees(case.theta_T - case.theta0)) < min_move_deg:
            continue
        rec = Recorded(policy)
        run = ev.run_case("pde_damped", "sac", case, nominal, 20.0, policy=rec)
        off = ev.run_case("pde_damped", "sac", case, nominal, 20.0, policy=ResidualOff(policy))
        ttg = np.array([c[0] for c in rec.calls])
        rate = np.degrees([c[1] for c in rec.calls])
        during = ttg > 0
        rows.append(
            {
                "case": case.name,
                "residual_rms_during_deg_s": float(np.sqrt(np.mean(rate[during] ** 2))),
                "residual_mean_during_deg_s": float(np.mean(rate[during])),
                "residual_rms_after_deg_s": float(np.sqrt(np.mean(rate[~during] ** 2))) if (~during).any() else None,
                "rmse_mm_s": 1e3 * ev.run_metrics(run)["rmse_tip_rate_dynamic_m_s"],
                "rmse_residual_off_mm_s": 1e3 * ev.run_metrics(off)["rmse_tip_rate_dynamic_m_s"],
            }
        )
        r = rows[-1]
        print(
            f"{stem}: {case.name}: δθ̇ RMS {r['residual_rms_during_deg_s']:.3f} deg/s during the reference "
            f"(mean {r['residual_mean_during_deg_s']:+.3f}); RMSE {r['rmse_mm_s']:.2f} mm/s, "
            f"residual off {r['rmse_residual_off_mm_s']:.2f}",
            flush=True,
        )
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("stems", nargs="+", help="residual-task policy stems")
    ap.add_argument("--min-move-deg", type=float, default=20.0)
    ap.add_argument("--out", type=Path, default=RESULTS)
    a = ap.parse_args(argv)
    t0 = time.perf_counter()
    policies = {stem: activity(stem, a.min_move_deg) for stem in a.stems}
    out = {
        "command": "python benchmarks/residual_activity.py " + " ".join(argv if argv is not None else sys.argv[1:]),
        "min_move_deg": a.min_move_deg,
        "wall_s": round(time.perf_counter() - t0, 1),
        "policies": policies,
    }
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
