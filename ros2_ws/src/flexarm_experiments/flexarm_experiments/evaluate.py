"""``flexarm evaluate``: every planner × controller combination on a fixed, seeded set of moves.

    flexarm evaluate [--policy STEM] [--seed 2024] [--n-random 4] [--out docs/results]

Combinations: PID+CPT, PDE+CPT, PDE+ZV, PDE+ZVD, PDE+SAC. Moves: 10°→80°
(raise), 80°→10° (lower) and ``--n-random`` random pairs (≥ 10° apart), or
``--pairs``, each on the nominal plant and on a plant whose L, M, I_m, ρ (ρA),
E (EI) are perturbed by seeded uniform ±10 % factors (the controllers keep the
nominal values). Every run is the deployed loop in one process
(:mod:`flexarm_experiments.rig_loop`: plant on the wire, the drivers' decoding,
ControllerCore, PlannerCore), configured as the graph ``sim_full_lockstep``
(``--profile paper``: the paper's printed gains and ideal sensing). Each run
lasts the plan lead plus the CPT duration 1.5·|Δ|/θ̇_max plus ``--settle-s``
for every planner, so all planners of a move are judged on the same window.

Metrics from :mod:`flexarm_model.metrics` (one definition for evaluate,
analyze and reproduce): RMSE of ω̇(L) raw and dynamic (minus the static-sag
rate), max |ω(L) − ω_s(θ)| during and after the move, settling time (|e_T| ≤
0.1° and |ω_dyn| ≤ 1 mm for good), tracking RMSE θ_d − θ, peak |τ|, hub work
∫|τθ̇|dt. Writes ``evaluation.md`` (tables, verdict, the command) and
``evaluation.csv`` (one row per combination × move).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import math
import sys
import time
from pathlib import Path

import numpy as np

from flexarm_model import ArmParams, load_params
from flexarm_model import metrics as fm
from flexarm_planner.closed_loop import CONTROLLER_PROFILES
from flexarm_planner.env import RANDOMISED
from flexarm_planner.planner_core import PlannerCore
from flexarm_planner.planners import cubic_duration_s, static_tip_gain

COMBOS = (
    ("pid", "cpt"),
    ("pde", "cpt"),
    ("pde", "zv"),
    ("pde", "zvd"),
    ("pde", "sac"),
    ("pde_damped", "cpt"),
    ("pde_damped", "zvd"),
    ("pde_damped", "sac"),
)
#: controller name -> (law, extra controller profiles): pde_damped is the PDE law with the
#: ``damped`` profile (partial cancellation; docs/control.md)
CONTROLLERS = CONTROLLER_PROFILES


@dataclasses.dataclass(frozen=True)
class Case:
    name: str
    group: str  # raise / lower / random
    theta0: float  # rad
    theta_T: float  # rad
    perturbed: bool
    params: ArmParams
    factors: dict


def _parse_pairs(text: str) -> list[tuple[float, float]]:
    out = []
    for item in text.split(","):
        a, b = (float(x) for x in item.split(":"))
        if not (0.0 <= a <= 90.0 and 0.0 <= b <= 90.0 and a != b):
            raise ValueError(f"{item!r}: two different angles in [0, 90] deg")
        out.append((a, b))
    return out


def build_cases(
    nominal: ArmParams, seed: int, n_random: int, fraction: float = 0.1, pairs: list[tuple[float, float]] | None = None
) -> list[Case]:
    rng = np.random.default_rng(seed)
    if pairs is not None:
        named = [
            (f"{'raise' if b > a else 'lower'} {a:g}->{b:g}", "raise" if b > a else "lower", a, b) for a, b in pairs
        ]
        n_random = 0
    else:
        named = [("raise 10->80", "raise", 10.0, 80.0), ("lower 80->10", "lower", 80.0, 10.0)]
    pairs = named
    for _ in range(n_random):
        while True:
            a, b = rng.uniform(0.0, 90.0, size=2)
            if abs(a - b) >= 10.0:
                break
        pairs.append((f"random {a:.1f}->{b:.1f}", "random", float(a), float(b)))
    cases = []
    for name, group, a, b in pairs:
        cases.append(Case(name, group, math.radians(a), math.radians(b), False, nominal, {}))
        f = dict(zip(RANDOMISED, (float(x) for x in rng.uniform(1 - fraction, 1 + fraction, len(RANDOMISED)))))
        cases.append(Case(name + " perturbed", group, math.radians(a), math.radians(b), True, nominal.scaled(**f), f))
    return cases


def build_spread_cases(nominal: ArmParams, seed: int = 7, n_pairs: int = 12, fraction: float = 0.1) -> list[Case]:
    """A fixed move set (``MOVE_SETS``): ``n_pairs`` moves whose sizes are spread log-uniformly
    over 2°–85° (smallest to largest, alternating raise and lower, a seeded start), each nominal
    and perturbed (seeded ±``fraction`` factors). The held-out set's seed (7) is used nowhere in
    training (seeds 0… and their offsets) or tuning (validation 11, evaluation 2024)."""
    rng = np.random.default_rng(seed)
    sizes = np.geomspace(2.0, 85.0, n_pairs)
    pairs = []
    for k, d in enumerate(sizes):
        up = k % 2 == 0
        a = float(rng.uniform(0.0, 90.0 - d))
        pairs.append((a, a + d) if up else (a + d, a))
    cases = []
    for a, b in pairs:
        name = f"{'raise' if b > a else 'lower'} {a:.1f}->{b:.1f}"
        group = "raise" if b > a else "lower"
        cases.append(Case(name, group, math.radians(a), math.radians(b), False, nominal, {}))
        f = dict(zip(RANDOMISED, (float(x) for x in rng.uniform(1 - fraction, 1 + fraction, len(RANDOMISED)))))
        cases.append(Case(name + " perturbed", group, math.radians(a), math.radians(b), True, nominal.scaled(**f), f))
    return cases


#: name -> (seed, number of angle pairs) of the fixed move sets besides the evaluation set:
#: ``heldout`` is reported beside the evaluation, never tuned on; ``validation`` is what the
#: ablation tunes on.
MOVE_SETS = ("evaluation", "heldout", "validation")
_FIXED_SETS = {"heldout": (7, 12), "validation": (11, 4)}


#: The target is sent this long after the start (the arm at rest, the controller armed).
TARGET_AT_S = 0.5


def run_case(
    controller: str,
    planner: str,
    case: Case,
    nominal: ArmParams,
    settle_s: float,
    profile: str | None = None,
    policy=None,
    n_modes: int = 4,
    seed: int = 0,
) -> dict:
    """One move in the unified loop (:mod:`flexarm_experiments.rig_loop`): the plant on the wire,
    the drivers' decoding, ControllerCore and PlannerCore with the graph's configuration
    (``profile``: see :func:`loop_configs`). Returns the run's logs."""
    from flexarm_experiments.rig_loop import make_rig_loop

    ctrl_cfg, planner_kw, noise = loop_configs(controller, profile)
    core = PlannerCore(planner, params=nominal, policy=policy, **planner_kw)
    loop = make_rig_loop(
        case.params, nominal, ctrl_cfg, core, theta0=case.theta0, seed=seed, n_modes=n_modes, noise=noise
    )
    horizon = TARGET_AT_S + core.plan_lead_s + cubic_duration_s(case.theta_T - case.theta0) + settle_s
    r = loop.run(horizon, targets=[(TARGET_AT_S, case.theta_T)])
    return {
        "controller": controller,
        "planner": planner,
        "case": case,
        "static_gain": static_tip_gain(case.params, n_modes),
        "t": r.t,
        "theta": r.theta,
        "theta_dot": r.theta_dot,
        "theta_d": r.theta_d,
        "theta_T": r.theta_T,
        "tip_deflection": r.tip_deflection,
        "tip_deflection_rate": r.tip_deflection_rate,
        "torque": r.torque,
        "armed_all": bool(r.armed.all()),
    }


def loop_configs(controller: str, profile: str | None = None):
    """(ControllerConfig, PlannerCore keyword arguments, sensor noise) of the graph.

    ``profile`` None: the lock-step simulated rig (graph ``sim_full_lockstep``, what the
    demo runs: the controller and planner ``lockstep`` profiles); ``"paper"``: on top, the
    paper's printed gains (controller profile ``paper``) and ideal sensing (its tables)."""
    from flexarm_control.config import controller_config
    from flexarm_planner.config import planner_config

    if controller not in CONTROLLERS:
        raise ValueError(f"unknown controller {controller!r}; known: {', '.join(CONTROLLERS)}")
    law, extra = CONTROLLERS[controller]
    profiles = ["lockstep"] + ([profile] if profile else []) + extra
    ctrl = controller_config(profiles, law=law)
    pc = planner_config("lockstep")
    planner_kw = {
        "stale_timeout_s": pc.stale_timeout_s,
        "dt_s": 1.0 / pc.rate_hz,
        "n_points": pc.n_points,
        "theta_dot_max_rad_s": math.radians(pc.theta_dot_max_deg_s),
        "shaper_mode": pc.shaper_mode,
        "plan_lead_s": pc.plan_lead_s,
    }
    return ctrl, planner_kw, ("ideal" if profile == "paper" else None)


def _run_job(job):
    controller, planner, case, nominal, settle_s, profile, policy_stem, backend, n_modes, residual_off = job
    policy = None
    if planner == "sac":
        from flexarm_planner.policy import ResidualOff, load_policy

        policy = load_policy(policy_stem, backend)
        if residual_off:
            policy = ResidualOff(policy)
    return run_metrics(run_case(controller, planner, case, nominal, settle_s, profile, policy, n_modes))


def simulate(
    combos,
    cases: list[Case],
    nominal: ArmParams,
    settle_s: float,
    profile: str | None = None,
    policy_stem=None,
    backend: str = "auto",
    n_modes: int = 4,
    jobs: int = 1,
    residual_off: bool = False,
) -> list[dict]:
    """Metrics rows for every (controller, planner) × case, ``jobs`` processes at once
    (``residual_off``: the SAC planner's residual policy replaced by zero, policy.ResidualOff)."""
    work = [
        (c, p, case, nominal, settle_s, profile, policy_stem, backend, n_modes, residual_off)
        for c, p in combos
        for case in cases
    ]
    if jobs <= 1:
        return [_run_job(w) for w in work]
    import multiprocessing as mp

    with mp.get_context("spawn").Pool(jobs) as pool:
        return pool.map(_run_job, work, chunksize=1)


def static_model(gain: float):
    """ω_s(θ) = −g_s cos θ with its θ-derivative (what fm.compute_metrics uses for ω̇_dyn)."""

    def f(theta):
        return -gain * np.cos(np.asarray(theta, dtype=float))

    f.derivative = lambda theta: gain * np.sin(np.asarray(theta, dtype=float))  # type: ignore[attr-defined]
    return f


def run_metrics(run: dict) -> dict:
    c: Case = run["case"]
    m = fm.compute_metrics(
        run["t"],
        run["theta"],
        theta_dot=run["theta_dot"],
        theta_d=run["theta_d"],
        theta_T=run["theta_T"],
        tip_deflection=run["tip_deflection"],
        tip_deflection_rate=run["tip_deflection_rate"],
        torque=run["torque"],
        static_tip_deflection=static_model(run["static_gain"]),
    )
    mv = m.moves[0] if m.moves else None
    return {
        "combo": f"{run['controller'].upper()}+{run['planner'].upper()}",
        "controller": run["controller"],
        "planner": run["planner"],
        "case": c.name,
        "group": c.group,
        "perturbed": c.perturbed,
        "theta0_deg": round(math.degrees(c.theta0), 3),
        "theta_T_deg": round(math.degrees(c.theta_T), 3),
        "duration_s": m.duration,
        "rmse_tip_rate_dynamic_m_s": m.tip_rate_rmse_dynamic,
        "rmse_tip_rate_raw_m_s": m.tip_rate_rmse_raw,
        "max_dyn_deflection_during_mm": 1e3 * mv.max_dynamic_deflection_during if mv else float("nan"),
        "max_dyn_deflection_after_mm": 1e3 * mv.max_dynamic_deflection_after if mv else float("nan"),
        "settling_time_s": mv.settling_time if mv else float("nan"),
        "motion_end_s": mv.motion_end_time if mv else float("nan"),
        "final_error_deg": mv.final_error_deg if mv else float("nan"),
        "tracking_rmse_deg": m.tracking_rmse_deg,
        "peak_torque_N_m": m.peak_torque,
        "hub_work_J": m.hub_work_abs,
        "armed_all": run.get("armed_all", True),
    }


def _mean(rows, key):
    v = np.array([r[key] for r in rows], dtype=float)
    v = v[np.isfinite(v)]
    return float(v.mean()) if v.size else float("nan")


def summarise(rows: list[dict]) -> list[dict]:
    out = []
    for ctrl, pk in COMBOS:
        sel = [r for r in rows if r["controller"] == ctrl and r["planner"] == pk]
        if not sel:
            continue
        unsettled = sum(1 for r in sel if not math.isfinite(r["settling_time_s"]))
        out.append(
            {
                "combo": sel[0]["combo"],
                "n": len(sel),
                "unsettled": unsettled,
                **{
                    k: _mean(sel, k)
                    for k in (
                        "rmse_tip_rate_dynamic_m_s",
                        "rmse_tip_rate_raw_m_s",
                        "max_dyn_deflection_during_mm",
                        "max_dyn_deflection_after_mm",
                        "settling_time_s",
                        "tracking_rmse_deg",
                        "peak_torque_N_m",
                        "hub_work_J",
                        "final_error_deg",
                    )
                },
            }
        )
    return out


def _fmt(v, spec):
    return "n/a" if not (isinstance(v, (int, float)) and math.isfinite(v)) else format(v, spec)


#: The issue's bound on the dynamic tip deflection during a move [mm] (the paper's < 1.5 cm).
MAX_DURING_MM = 15.0


def verdict(rows: list[dict]) -> tuple[bool, str]:
    """For each controller C with a SAC run: C+SAC must have a lower dynamic ω̇(L) RMSE than C+CPT
    and PID+CPT on every move (the paper's claim), be at least as good as C+ZVD on both that RMSE
    and the settling time on at least half of the moves, and keep the dynamic tip deflection
    during the motion under MAX_DURING_MM on every move."""
    by = {(r["combo"], r["case"]): r for r in rows}
    cases = list(dict.fromkeys(r["case"] for r in rows))
    lines, ok_all, any_sac = [], True, False
    for ctrl in dict.fromkeys(r["controller"] for r in rows if r["planner"] == "sac"):
        any_sac = True
        sac = f"{ctrl.upper()}+SAC"
        lines.append(f"**{sac}**")
        for ref in (f"{ctrl.upper()}+CPT", "PID+CPT"):
            pairs = [(by[(sac, c)], by[(ref, c)]) for c in cases if (sac, c) in by and (ref, c) in by]
            if not pairs:
                continue
            better = sum(s["rmse_tip_rate_dynamic_m_s"] < b["rmse_tip_rate_dynamic_m_s"] for s, b in pairs)
            ok = better == len(pairs)
            ok_all &= ok
            lines.append(
                f"- vs {ref}: lower dynamic ω̇(L) RMSE on {better}/{len(pairs)} moves "
                f"(target: all) → **{'met' if ok else 'missed'}**"
            )
        ref = f"{ctrl.upper()}+ZVD"
        pairs = [(by[(sac, c)], by[(ref, c)]) for c in cases if (sac, c) in by and (ref, c) in by]
        if pairs:

            def settle(r):
                v = r["settling_time_s"]
                return v if math.isfinite(v) else math.inf

            good = sum(
                s["rmse_tip_rate_dynamic_m_s"] <= b["rmse_tip_rate_dynamic_m_s"] and settle(s) <= settle(b)
                for s, b in pairs
            )
            ok = 2 * good >= len(pairs)
            ok_all &= ok
            lines.append(
                f"- vs {ref}: at least as good on both dynamic ω̇(L) RMSE and settling time on "
                f"{good}/{len(pairs)} moves (target: half) → **{'met' if ok else 'missed'}**"
            )
        sel = [by[(sac, c)] for c in cases if (sac, c) in by]
        worst = max((r["max_dyn_deflection_during_mm"] for r in sel), default=math.nan)
        ok = all(r["max_dyn_deflection_during_mm"] < MAX_DURING_MM for r in sel)
        ok_all &= ok
        lines.append(
            f"- max dynamic tip deflection during the motion: worst {worst:.2f} mm "
            f"(target: < {MAX_DURING_MM:g} mm on every move) → **{'met' if ok else 'missed'}**"
        )
    return ok_all and any_sac, "\n".join(lines)


def write_outputs(rows, summary, out_dir: Path, command: str, meta: dict, note: str, name: str = "evaluation") -> None:
    out_dir.mkdir(parents=True, exist_ok=True)
    with open(out_dir / f"{name}.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0].keys()))
        w.writeheader()
        w.writerows(rows)
    ok, vtext = verdict(rows)
    L = [
        "# Planner × controller evaluation (simulation)",
        "",
        f"Produced by: `{command}`",
        "",
        f"Loop: the deployed loop in one process (`flexarm_experiments.rig_loop`: the simulated plant, "
        f"{meta['n_modes']} modes, on the wire with {meta['sensing']}; the drivers' decoding; ControllerCore "
        f"and PlannerCore with the configuration of {meta['config']}; lock-step delays). "
        f"{meta['n_cases']} moves ({meta['n_moves']} angle pairs, each nominal and ±10 % perturbed plant, seed "
        f"{meta['seed']}); target at {TARGET_AT_S:g} s, window = plan lead + CPT duration + "
        f"{meta['settle_s']:g} s. SAC policy: "
        f"`{meta['policy']}` ({meta['policy_info']}). Wall time {meta['wall_s']:.0f} s.",
        "",
        "Vibration columns: *dyn* = ω(L) minus the static sag at the current θ (and its rate), "
        "*raw* = ω̇(L) as simulated (contains the ≈ mm/s static-sag rate of any move). "
        "Settling: |e_T| ≤ 0.1° and |ω_dyn| ≤ 1 mm from then on (mean over settled moves; "
        "'unsettled' counts moves that never settle in the window).",
        "",
        "## Mean over all moves",
        "",
        "| combination | RMSE ω̇ dyn [m/s] | RMSE ω̇ raw [m/s] | max ω_dyn during [mm] | max ω_dyn after [mm] "
        "| settling [s] | unsettled | tracking RMSE [deg] | peak τ [N m] | hub work [J] | final error [deg] |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for s in summary:
        L.append(
            f"| {s['combo']} | {_fmt(s['rmse_tip_rate_dynamic_m_s'], '.3e')} | "
            f"{_fmt(s['rmse_tip_rate_raw_m_s'], '.3e')} | {_fmt(s['max_dyn_deflection_during_mm'], '.2f')} | "
            f"{_fmt(s['max_dyn_deflection_after_mm'], '.2f')} | {_fmt(s['settling_time_s'], '.1f')} | "
            f"{s['unsettled']}/{s['n']} | {_fmt(s['tracking_rmse_deg'], '.4f')} | "
            f"{_fmt(s['peak_torque_N_m'], '.0f')} | {_fmt(s['hub_work_J'], '.0f')} | "
            f"{_fmt(s['final_error_deg'], '.3f')} |"
        )
    for title, key, spec in (
        ("RMSE of dynamic ω̇(L) [m/s]", "rmse_tip_rate_dynamic_m_s", ".2e"),
        ("Settling time [s]", "settling_time_s", ".1f"),
    ):
        L += [
            "",
            f"## {title} per move",
            "",
            "| move | " + " | ".join(s["combo"] for s in summary) + " |",
            "|---|" + "---|" * len(summary),
        ]
        for case in dict.fromkeys(r["case"] for r in rows):
            cells = []
            for s in summary:
                r = next((x for x in rows if x["combo"] == s["combo"] and x["case"] == case), None)
                cells.append(_fmt(r[key], spec) if r else "")
            L.append(f"| {case} | " + " | ".join(cells) + " |")
    L += [
        "",
        "## Verdict: the SAC planner's targets",
        "",
        vtext,
        "",
        f"Overall: **{'all met' if ok else 'not all met'}**.",
        "",
    ]
    if note:
        L += ["## Note", "", note, ""]
    L += [f"Per-move figures: `{name}.csv` next to this file."]
    (out_dir / f"{name}.md").write_text("\n".join(L) + "\n")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="flexarm evaluate", description=__doc__.split("\n\n")[0])
    ap.add_argument("--policy", type=Path, default=None, help="policy stem (default: the shipped policy)")
    ap.add_argument("--backend", default="auto", choices=("auto", "onnxruntime", "torch"))
    ap.add_argument("--seed", type=int, default=2024, help="seed of the random moves and perturbations")
    ap.add_argument("--n-random", type=int, default=4, help="random angle pairs (besides the raise and lower)")
    ap.add_argument("--settle-s", type=float, default=20.0, help="window after the CPT duration [s]")
    ap.add_argument("--n-modes", type=int, default=4, help="modes of the simulated plant")
    ap.add_argument("--params", type=Path, default=None, help="nominal arm parameters (default: the rig)")
    ap.add_argument("--out", type=Path, default=Path("docs/results"), help="directory for evaluation.md/.csv")
    ap.add_argument("--combos", default="all", help="comma list, e.g. pde+cpt,pde+sac (default: all)")
    ap.add_argument("--note", default="", help="text for the note section (or @file)")
    ap.add_argument(
        "--profile",
        default=None,
        choices=("paper",),
        help="default: the graph the demo runs (sim_full_lockstep); paper: its printed gains, ideal sensing",
    )
    ap.add_argument(
        "--pairs",
        default="",
        help="angle pairs instead of the default moves, e.g. 10:80,80:10 (deg; each also perturbed)",
    )
    ap.add_argument(
        "--moves",
        default="evaluation",
        choices=MOVE_SETS,
        help="evaluation: raise, lower and --n-random seeded pairs (--seed); heldout: the "
        "generalisation set (build_spread_cases: 12 sizes 2-85 deg, seed 7, 24 moves); "
        "validation: the tuning set of the ablation (4 sizes 2-85 deg, seed 11, 8 moves)",
    )
    ap.add_argument("--jobs", type=int, default=2, help="processes (these machines have 2 cores)")
    ap.add_argument(
        "--residual-off",
        action="store_true",
        help="SAC with a residual policy: its output replaced by zero, so the planner follows its ZVD "
        "reference alone (the ablation's control: what the learned residual adds)",
    )
    return ap


def _shown_path(path) -> str:
    """A path as the page shows it: relative to the working directory when inside it (the repo),
    so that a results file does not carry the machine's layout."""
    p = Path(path).resolve()
    try:
        return str(p.relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(p)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.n_random < 0 or not (args.settle_s > 0) or args.n_modes < 1 or args.jobs < 1:
        print(
            "flexarm evaluate: --n-random >= 0, --settle-s > 0, --n-modes >= 1, --jobs >= 1 required", file=sys.stderr
        )
        return 2
    combos = (
        list(COMBOS) if args.combos == "all" else [tuple(c.strip().lower().split("+")) for c in args.combos.split(",")]
    )
    for c in combos:
        if c not in COMBOS:
            print(
                f"flexarm evaluate: unknown combination {'+'.join(c)}; known: {', '.join('+'.join(x) for x in COMBOS)}",
                file=sys.stderr,
            )
            return 2
    nominal = load_params(args.params)
    try:
        pairs = _parse_pairs(args.pairs) if args.pairs else None
    except ValueError as exc:
        print(f"flexarm evaluate: --pairs: {exc}", file=sys.stderr)
        return 2
    if args.moves in _FIXED_SETS:
        set_seed, n_pairs = _FIXED_SETS[args.moves]
        cases = build_spread_cases(nominal, set_seed, n_pairs)
    else:
        set_seed = args.seed
        cases = build_cases(nominal, args.seed, args.n_random, pairs=pairs)
    policy, policy_info, policy_name = None, "not used", "-"
    if any(p == "sac" for _, p in combos):
        from flexarm_planner.policy import (
            PolicyLoadError,
            ResidualOff,
            default_policy_stem,
            load_metadata,
            load_policy,
        )

        stem = args.policy or default_policy_stem()
        try:
            policy = load_policy(stem, args.backend)
            _, meta = load_metadata(stem)
            if args.residual_off:
                policy = ResidualOff(policy)
        except PolicyLoadError as exc:
            print(f"flexarm evaluate: {exc}", file=sys.stderr)
            return 1
        policy_name = _shown_path(stem)
        policy_info = (
            f"{policy.backend}, {meta.get('total_timesteps', '?')} training steps, seed "
            f"{meta.get('seed', '?')}, commit {meta.get('commit', '?')}"
        )
    t0 = time.monotonic()
    rows = simulate(
        combos,
        cases,
        nominal,
        args.settle_s,
        args.profile,
        policy_name if policy else None,
        args.backend,
        args.n_modes,
        args.jobs,
        args.residual_off,
    )
    print(f"flexarm evaluate: {len(rows)} runs done ({time.monotonic() - t0:.0f} s)", file=sys.stderr)
    summary = summarise(rows)
    note = args.note
    if note.startswith("@"):
        note = Path(note[1:]).read_text()
    # The note is prose added to the page, not an input of the figures: the command
    # that reproduces them leaves it out.
    words = list(sys.argv[1:] if argv is None else argv)
    keep = [
        w
        for i, w in enumerate(words)
        if not (w == "--note" or w.startswith("--note=") or (i > 0 and words[i - 1] == "--note"))
    ]
    command = "flexarm evaluate " + " ".join(keep)
    meta = {
        "n_modes": args.n_modes,
        "n_cases": len(cases),
        "n_moves": len(cases) // 2,
        "seed": set_seed,
        "settle_s": args.settle_s,
        "policy": policy_name,
        "policy_info": policy_info,
        "sensing": "ideal sensing" if args.profile == "paper" else "the simulator's sensor noise",
        "config": (
            "the paper's printed gains (profile paper)"
            if args.profile == "paper"
            else "graph sim_full_lockstep (what `flexarm demo` runs)"
        ),
        "wall_s": time.monotonic() - t0,
    }
    write_outputs(rows, summary, args.out, command.strip(), meta, note, args.moves)
    for s in summary:
        print(
            f"{s['combo']:8s} rmse_dyn {s['rmse_tip_rate_dynamic_m_s']:.3e} raw {s['rmse_tip_rate_raw_m_s']:.3e} "
            f"settle {s['settling_time_s']:.1f} s (unsettled {s['unsettled']}/{s['n']}) "
            f"track {s['tracking_rmse_deg']:.4f} deg peak_tau {s['peak_torque_N_m']:.0f}"
        )
    ok, vtext = verdict(rows)
    print(vtext)
    print(f"flexarm evaluate: wrote {args.out / (args.moves + '.md')} and {args.out / (args.moves + '.csv')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
