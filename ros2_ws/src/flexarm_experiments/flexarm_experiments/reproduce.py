"""``flexarm reproduce``: the paper's simulation results regenerated, beside the paper's.

    flexarm reproduce [--out docs/results] [--quick] [--policy STEM] [--skip-comparison]

Three steps, progress on stderr:

1. Simulation comparison PID+CPT, PDE+CPT, PDE+SAC (+ PDE+ZVD, the industrial
   reference): runs ``flexarm evaluate`` (flexarm_experiments.evaluate, the
   planner engineer's) into OUT (evaluation.md/.csv). If no trained SAC
   policy is available, the other three run and the report says so.
2. Uncertainty table (paper, Table "Uncertainties"): PDE controller + CPT on
   the nominal plant, the controller's model parameters [E, I, m, L, M] all
   scaled by 1+u for u ∈ {−40, −20, 0, +20, +40} %, m through L (ρA held, as
   m = ρAL), in the deployed loop (``flexarm_experiments.uncertainty.run``).
   Writes uncertainty.md/.csv/.png.
3. reproduce.md + paper_comparison.png: our figures beside the paper's, each
   table naming the command that produced it and the metric it uses (the
   paper's ω̇(L) RMSE is compared with both our raw and our dynamic figure).

The paper's numbers are its simulation (MATLAB/Simulink, three modes) for the
ω̇(L) RMSEs and the 1.5 cm vibration bound, and its rig experiment for the
uncertainty table; its scenario (moves, duration) is not stated. Ours: the
moves of ``flexarm evaluate`` (10°→80°, 80°→10°, seeded random pairs) in the
deployed loop (the lock-step graph's configuration and sensor models; see
``flexarm evaluate --profile paper`` for the paper's idealised setting).
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
import time
from pathlib import Path
from typing import Sequence

import numpy as np

# The paper's figures (seed paper, sections "Numerical Simulation" and "Experimental Results").
PAPER_TIP_RATE_RMSE = {"PID+CPT": 2.0807e-4, "PDE+CPT": 1.6e-3, "PDE+SAC": 1.2906e-4}  # m/s
PAPER_SAC_MAX_VIBRATION_M = 0.015  # "keeping them under 1.5 cm"
PAPER_UNCERTAINTY_RMSE_DEG = {-40: 0.2934, -20: 0.2257, 0: 0.1875, 20: 0.2041, 40: 0.2712}
UNCERTAINTY_LEVELS = (-40, -20, 0, 20, 40)
COMPARISON_COMBOS = "pid+cpt,pde+cpt,pde+zvd,pde+sac"


def progress(msg: str) -> None:
    print(f"flexarm reproduce: {msg}", file=sys.stderr, flush=True)


def _fmt(v, spec):
    return "n/a" if v is None or not (isinstance(v, (int, float)) and math.isfinite(v)) else format(v, spec)


# --------------------------------------------------------------- step 1


def run_comparison(out: Path, args) -> dict:
    """flexarm evaluate into OUT; returns {'command', 'rows', 'note'}."""
    from flexarm_experiments import evaluate as ev

    base = [
        "--out",
        str(out),
        "--seed",
        str(args.seed),
        "--n-random",
        str(args.n_random),
        "--settle-s",
        str(args.settle_s),
        "--n-modes",
        str(args.n_modes),
    ]
    if args.policy:
        base += ["--policy", str(args.policy)]
    argv = base + ["--combos", COMPARISON_COMBOS]
    note = ""
    progress(f"[1/3] simulation comparison: flexarm evaluate {' '.join(argv)}")
    rc = ev.main(argv)
    if rc == 1:  # no SAC policy: the rest still says something
        note = "SAC policy not available: PDE+SAC not run (train one with `flexarm train`)."
        progress(note)
        argv = base + ["--combos", "pid+cpt,pde+cpt,pde+zvd"]
        rc = ev.main(argv)
    if rc != 0:
        raise RuntimeError(f"flexarm evaluate failed (exit {rc})")
    with open(out / "evaluation.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    for r in rows:
        for k, v in r.items():
            try:
                r[k] = float(v)
            except (TypeError, ValueError):
                pass
        r["perturbed"] = str(r["perturbed"]) == "True"
    return {"command": "flexarm evaluate " + " ".join(argv), "rows": rows, "note": note}


# --------------------------------------------------------------- step 2


def run_uncertainty(out: Path, args) -> dict:
    from flexarm_model import load_params

    nominal = load_params(args.params) if args.params else load_params()
    levels = list(UNCERTAINTY_LEVELS)
    from flexarm_experiments import uncertainty

    progress("[2/3] uncertainty table: flexarm_experiments.uncertainty.run (the deployed loop)")
    res = uncertainty.run(levels=levels, params=nominal)
    rows = [
        {"uncertainty_pct": int(r["uncertainty_pct"]), "tracking_rmse_deg": float(r["tracking_rmse_deg"])} for r in res
    ]
    paras = [" ".join(x.split()) for x in (uncertainty.__doc__ or "").split("\n\n")]
    scenario = next(
        (x[len("Scenario: ") :] for x in paras if x.startswith("Scenario: ")), "see flexarm_experiments.uncertainty"
    )
    return {"rows": rows, "source": "flexarm_experiments.uncertainty.run", "moves": scenario}


def uncertainty_table(rows: list[dict], columns: Sequence[tuple[str, str]]) -> list[str]:
    """The sweep's rows as Markdown table lines: the uncertainty, then ``columns``, each
    ``(heading, "ours" | "paper")``: our tracking RMSE or the paper's rig figure [deg]."""
    cells = {
        "ours": lambda r: _fmt(r["tracking_rmse_deg"], ".4f"),
        "paper": lambda r: _fmt(PAPER_UNCERTAINTY_RMSE_DEG.get(r["uncertainty_pct"]), ".4f"),
    }
    lines = ["| uncertainty | " + " | ".join(h for h, _ in columns) + " |", "|---|" + "---:|" * len(columns)]
    for r in rows:
        lines.append(f"| {r['uncertainty_pct']:+d} % | " + " | ".join(cells[c](r) for _, c in columns) + " |")
    return lines


def write_uncertainty(out: Path, res: dict, command: str) -> None:
    with open(out / "uncertainty.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(res["rows"][0].keys()))
        w.writeheader()
        w.writerows(res["rows"])
    L = [
        "# Tracking under parameter uncertainty (simulation)",
        "",
        f"Produced by: `{command}`  ",
        f"Source: {res['source']}; moves: {res['moves']}.",
        "",
        "The controller's model parameters [E, I, m, L, M] are all off by the given fraction "
        "(m through L, ρA held); the plant is nominal. Metric: time-weighted RMSE of θ_d − θ "
        "over both moves. The paper's column is its rig experiment (CPT).",
        "",
        *uncertainty_table(res["rows"], [("ours: tracking RMSE [deg]", "ours"), ("paper (rig) [deg]", "paper")]),
    ]
    if res.get("note"):
        L += ["", f"Note: {res['note']}"]
    (out / "uncertainty.md").write_text("\n".join(L) + "\n")


# --------------------------------------------------------------- step 3


def comparison_summary(rows: list[dict]) -> dict:
    """Per combination, over the nominal (unperturbed) moves: mean raw and dynamic
    ω̇(L) RMSE, worst max ω_dyn, mean tracking RMSE."""
    out = {}
    for combo in dict.fromkeys(r["combo"] for r in rows):
        sel = [r for r in rows if r["combo"] == combo and not r["perturbed"]]
        if not sel:
            continue

        def col(k):
            v = np.array([r[k] for r in sel], dtype=float)
            return v[np.isfinite(v)]

        mx = np.concatenate([col("max_dyn_deflection_during_mm"), col("max_dyn_deflection_after_mm")])
        out[combo] = {
            "n": len(sel),
            "raw": float(col("rmse_tip_rate_raw_m_s").mean()),
            "dyn": float(col("rmse_tip_rate_dynamic_m_s").mean()),
            "max_dyn_mm": float(mx.max()) if mx.size else float("nan"),
            "track_deg": float(col("tracking_rmse_deg").mean()),
        }
    return out


def plot_comparison(out: Path, summ: dict, unc: dict | None) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2 if unc else 1, figsize=(11 if unc else 6, 4))
    axes = np.atleast_1d(axes)
    combos = [c for c in ("PID+CPT", "PDE+CPT", "PDE+ZVD", "PDE+SAC") if c in summ or c in PAPER_TIP_RATE_RMSE]
    x = np.arange(len(combos))
    ax = axes[0]
    ax.bar(x - 0.27, [PAPER_TIP_RATE_RMSE.get(c, np.nan) for c in combos], 0.27, label="paper")
    ax.bar(x, [summ.get(c, {}).get("raw", np.nan) for c in combos], 0.27, label="ours, raw")
    ax.bar(x + 0.27, [summ.get(c, {}).get("dyn", np.nan) for c in combos], 0.27, label="ours, dynamic")
    ax.set_yscale("log")
    ax.set_xticks(x, combos)
    ax.set_ylabel("RMSE ω̇(L) [m/s]")
    ax.set_title("Tip-rate RMSE (simulation)")
    ax.legend()
    ax.grid(alpha=0.3, axis="y")
    if unc:
        ax = axes[1]
        us = [r["uncertainty_pct"] for r in unc["rows"]]
        ax.plot(us, [PAPER_UNCERTAINTY_RMSE_DEG.get(u, np.nan) for u in us], "o-", label="paper (rig)")
        ax.plot(us, [r["tracking_rmse_deg"] for r in unc["rows"]], "s-", label="ours (sim)")
        ax.set(xlabel="parameter uncertainty [%]", ylabel="tracking RMSE [deg]", title="Tracking under uncertainty")
        ax.set_yscale("log")
        ax.legend()
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "paper_comparison.png", dpi=110)
    plt.close(fig)
    return "paper_comparison.png"


def write_reproduce_md(
    out: Path, command: str, comp: dict | None, unc: dict | None, png: str | None, wall_s: float
) -> Path:
    L = [
        "# The paper's results, reproduced in simulation",
        "",
        f"Produced by: `{command}` ({wall_s:.0f} s wall time on this machine).",
        "",
        "Paper: its simulation (MATLAB/Simulink, three modes) for the ω̇(L) RMSEs and the "
        "1.5 cm bound; its rig experiment for the uncertainty table; its scenario is not stated. "
        "Ours: the deployed loop in one process (flexarm_experiments.rig_loop: the lock-step graph's "
        "configuration, the simulator's sensors on the wire, the drivers' decoding), ideal torque, "
        "the moves of `flexarm evaluate`; "
        "nominal plant (the ±10 % perturbed moves are in evaluation.md). "
        "*raw* = ω̇(L) as simulated; *dynamic* = minus the static-sag rate (docs/analysis.md): compare "
        "like with like, the paper does not say which it used.",
        "",
    ]
    if comp is not None:
        summ = comparison_summary(comp["rows"])
        L += [
            "## RMSE of ω̇(L,t)",
            "",
            f"Command: `{comp['command']}`",
            "",
            "| combination | paper [m/s] | ours raw [m/s] | ours dynamic [m/s] | "
            "max ω_dyn [mm] | tracking RMSE [deg] | moves |",
            "|---|---:|---:|---:|---:|---:|---:|",
        ]
        for c in ("PID+CPT", "PDE+CPT", "PDE+ZVD", "PDE+SAC"):
            s = summ.get(c)
            p = PAPER_TIP_RATE_RMSE.get(c)
            if s is None:
                L.append(f"| {c} | {_fmt(p, '.3e')} | not run | not run | | | |")
                continue
            L.append(
                f"| {c} | {_fmt(p, '.3e')} | {_fmt(s['raw'], '.3e')} | {_fmt(s['dyn'], '.3e')} "
                f"| {_fmt(s['max_dyn_mm'], '.2f')} | {_fmt(s['track_deg'], '.4f')} | {s['n']} |"
            )
        L.append("")
        if "PDE+SAC" in summ:
            v = summ["PDE+SAC"]["max_dyn_mm"]
            L += [
                f"Paper: PDE+SAC keeps the vibration under 15 mm. Ours: max |ω_dyn| = "
                f"{_fmt(v, '.2f')} mm → {'holds' if v < 15 else 'does not hold'}.",
                "",
            ]
        ranking = sorted((s["dyn"], c) for c, s in summ.items() if math.isfinite(s["dyn"]))
        L += [
            "Ranking by dynamic ω̇(L) RMSE (lowest first): "
            + ", ".join(c for _, c in ranking)
            + ". Paper: PDE+SAC < PID+CPT < PDE+CPT.",
            "",
        ]
        if comp["note"]:
            L += [f"Note: {comp['note']}", ""]
        L += ["Full tables (per move, settling, verdict): [evaluation.md](evaluation.md).", ""]
    if unc is not None:
        L += [
            "## Tracking RMSE under parameter uncertainty",
            "",
            f"Command: `{command}`",
            "",
            *uncertainty_table(unc["rows"], [("paper (rig) [deg]", "paper"), ("ours (sim) [deg]", "ours")]),
        ]
        L += ["", f"Scenario: {unc['moves']}; source {unc['source']}. Details: [uncertainty.md](uncertainty.md).", ""]
        if unc.get("note"):
            L += [f"Note: {unc['note']}", ""]
    if png:
        L += [f"![paper vs ours]({png})", ""]
    path = out / "reproduce.md"
    path.write_text("\n".join(L))
    return path


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="flexarm reproduce", description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, default=Path("docs/results"), help="output directory")
    ap.add_argument("--policy", type=Path, help="SAC policy stem (default: the shipped policy)")
    ap.add_argument("--params", type=Path, help="nominal arm parameters (default: the rig)")
    ap.add_argument("--seed", type=int, default=2024)
    ap.add_argument("--n-random", type=int, default=4, help="random moves besides raise and lower")
    ap.add_argument("--settle-s", type=float, default=20.0, help="window after each CPT duration [s]")
    ap.add_argument("--n-modes", type=int, default=4)
    ap.add_argument(
        "--quick",
        action="store_true",
        help="smoke run: no random moves, 2 s settling window (not the published tables)",
    )
    ap.add_argument("--skip-comparison", action="store_true", help="only the uncertainty table")
    ap.add_argument("--skip-uncertainty", action="store_true", help="only the comparison")
    return ap


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    if args.quick:
        args.n_random, args.settle_s = 0, 2.0
    if args.n_random < 0 or not (args.settle_s > 0) or args.n_modes < 1:
        print("flexarm reproduce: --n-random >= 0, --settle-s > 0, --n-modes >= 1", file=sys.stderr)
        return 2
    command = "flexarm reproduce " + " ".join(sys.argv[1:] if argv is None else argv)
    command = command.strip()
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    comp = unc = None
    try:
        if not args.skip_comparison:
            comp = run_comparison(out, args)
        if not args.skip_uncertainty:
            unc = run_uncertainty(out, args)
            write_uncertainty(out, unc, command)
    except (RuntimeError, ImportError) as exc:
        print(f"flexarm reproduce: {exc}", file=sys.stderr)
        return 1
    progress("[3/3] writing reproduce.md and paper_comparison.png")
    png = plot_comparison(out, comparison_summary(comp["rows"]) if comp else {}, unc)
    path = write_reproduce_md(out, command, comp, unc, png, time.monotonic() - t0)
    print(path.read_text())
    progress(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
