"""Markdown + PNG report of one analysed bag (see analyze.py).

Writes into OUT: ``report.md``, ``metrics.json``, ``theta.png`` (θ, θ_d, θ_T),
``tip_deflection.png`` (ω(L) raw and dynamic, ω̇(L) raw and dynamic),
``torque.png`` (τ and valve command); move starts are marked on every plot.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from flexarm_model import metrics as M


def _fmt(v, scale=1.0, fmt="{:.4g}"):
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "n/a"
    return fmt.format(v * scale)


def _mark(ax, an):
    for mv in an.metrics.moves:
        ax.axvline(mv.t_start, color="0.5", ls="--", lw=0.8)
    es = an.bag.e_stop
    if es is not None:
        for t, v in zip(es.t, es.v["v"]):
            if v:
                ax.axvline(t, color="red", lw=1.2)


def _plots(an, out: Path) -> list[tuple[str, str]]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    a = an.data
    made = []
    fig, ax = plt.subplots(figsize=(9, 3.6))
    ax.plot(a.t, np.degrees(a.theta), label="θ")
    if a.theta_d is not None:
        ax.plot(a.t, np.degrees(a.theta_d), "--", label="θ_d")
    if a.theta_T is not None:
        ax.step(a.t, np.degrees(a.theta_T), where="post", color="k", lw=0.9, label="θ_T")
    _mark(ax, an)
    ax.set(xlabel="t [s]", ylabel="angle [deg]", title="Joint angle (moves marked)")
    ax.legend(loc="best")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "theta.png", dpi=110)
    plt.close(fig)
    made.append(("theta.png", "θ with θ_d and θ_T"))

    if a.w is not None:
        fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(9, 5.6), sharex=True)
        ax1.plot(a.t, a.w * 1e3, lw=0.9, label="ω(L) raw")
        wdot = a.wdot if a.wdot is not None else np.gradient(a.w, a.t)
        ax2.plot(a.t, wdot * 1e3, lw=0.8, label="ω̇(L) raw")
        if an.static is not None:
            w_dyn = M.dynamic_tip_deflection(a.theta, a.w, an.static)
            ax1.plot(a.t, w_dyn * 1e3, lw=0.9, label="ω(L) − ω_s(θ) (dynamic)")
            rate = M.dynamic_tip_deflection_rate(a.t, a.theta, a.w, an.static,
                                                 tip_deflection_rate=wdot, theta_dot=a.theta_dot)
            ax2.plot(a.t, rate * 1e3, lw=0.8, label="ω̇ dynamic")
        for ax in (ax1, ax2):
            _mark(ax, an)
            ax.grid(alpha=0.3)
            ax.legend(loc="best")
        ax1.set(ylabel="ω(L,t) [mm]", title=f"Tip deflection (source {a.w_source})")
        ax2.set(xlabel="t [s]", ylabel="ω̇(L,t) [mm/s]")
        fig.tight_layout()
        fig.savefig(out / "tip_deflection.png", dpi=110)
        plt.close(fig)
        made.append(("tip_deflection.png", "ω(L,t) raw and dynamic, and their rates"))

    if a.torque is not None or a.valve is not None:
        fig, ax = plt.subplots(figsize=(9, 3.6))
        if a.torque is not None:
            ax.plot(a.t, a.torque, color="C0", lw=0.9, label=f"τ ({a.torque_source})")
        ax.set(xlabel="t [s]", ylabel="τ [N·m]", title="Torque and valve command")
        if a.valve is not None:
            ax2 = ax.twinx()
            ax2.plot(a.t, a.valve, color="C3", lw=0.8, label="valve command")
            ax2.set_ylabel("valve command [−1, 1]")
            ax2.set_ylim(-1.05, 1.05)
            ax2.legend(loc="lower right")
        _mark(ax, an)
        ax.grid(alpha=0.3)
        if a.torque is not None:
            ax.legend(loc="upper left")
        fig.tight_layout()
        fig.savefig(out / "torque.png", dpi=110)
        plt.close(fig)
        made.append(("torque.png", "torque and valve command"))
    return made


def metrics_table(m: M.RunMetrics) -> list[str]:
    rows = [
        ("RMSE ω̇(L) raw", _fmt(m.tip_rate_rmse_raw), "m/s", "as measured (paper's figure)"),
        ("RMSE ω̇(L) dynamic", _fmt(m.tip_rate_rmse_dynamic), "m/s",
         "ω̇(L) − ω_s'(θ)·θ̇: static-sag rate removed"),
        ("max ω(L) raw", _fmt(m.max_tip_deflection_raw, 1e3), "mm", "max |ω(L)|, includes sag"),
        ("max ω(L) dynamic", _fmt(m.max_tip_deflection_dynamic, 1e3), "mm",
         "max |ω(L) − ω_s(θ)|"),
        ("settling time (worst move)", _fmt(m.settling_time_max, fmt="{:.2f}"), "s",
         "from θ_T change until |ω_dyn| and |e_T| stay in their bands"),
        ("tracking RMSE", _fmt(m.tracking_rmse_deg), "deg", "θ_d − θ, time-weighted"),
        ("max tracking error", _fmt(m.max_tracking_error_deg), "deg", "max |θ_d − θ|"),
        ("peak torque", _fmt(m.peak_torque, fmt="{:.1f}"), "N·m", "max |τ|"),
        ("largest torque step", _fmt(m.max_torque_step, fmt="{:.1f}"), "N·m",
         "max |τ_k − τ_k−1| between samples"),
        ("hub work", _fmt(m.hub_work_abs, fmt="{:.1f}"), "J", "∫|τ θ̇| dt"),
    ]
    out = ["| metric | value | unit | definition |", "|---|---:|---|---|"]
    # a literal | inside a cell would end it: escape (|ω(L)| in the definitions)
    out += [f"| {a} | {b} | {c} | {d.replace('|', chr(92) + '|')} |" for a, b, c, d in rows]
    return out


def write_report(an, out, command: str = "", plots: bool = True) -> Path:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    m, d, a = an.metrics, an.bag, an.data
    made = _plots(an, out) if plots else []
    (out / "metrics.json").write_text(json.dumps(
        {"bag": str(d.path), "command": command, "static_deflection": an.static_source,
         "missing": an.missing, "metrics": m.to_dict()}, indent=2))
    L = [f"# Run analysis: `{d.path.name}`", ""]
    L += [f"Bag: `{d.path}`  ", f"Produced by: `{command}`  " if command else "",
          f"Static deflection ω_s(θ): {an.static_source}; ω source: {a.w_source}; "
          f"torque source: {a.torque_source}; time axis: {d.time_base}.", ""]
    L += ["## Topics", "", "| topic | type | messages | mean rate [Hz] |", "|---|---|---:|---:|"]
    span = max(float(a.t[-1] - a.t[0]), 1e-9)
    for topic in sorted(d.counts):
        L.append(f"| `{topic}` | {d.types[topic]} | {d.counts[topic]} | "
                 f"{d.counts[topic] / span:.1f} |")
    L.append("")
    if an.missing:
        L += ["## Missing or substituted", ""] + [f"- {x}" for x in an.missing] + [""]
    L += ["## Metrics", ""] + metrics_table(m) + [""]
    if m.moves:
        L += ["## Moves", "",
              "| # | t start [s] | θ from → θ_T [deg] | settling [s] | after motion [s] | "
              "max ω_dyn during / after [mm] | final error [deg] |",
              "|---:|---:|---|---:|---:|---|---:|"]
        for mv in m.moves:
            L.append(f"| {mv.index} | {mv.t_start:.2f} | {_fmt(mv.theta_from_deg, fmt='{:.1f}')}"
                     f" → {mv.theta_target_deg:.1f} | {_fmt(mv.settling_time, fmt='{:.2f}')} | "
                     f"{_fmt(mv.settling_after_motion, fmt='{:.2f}')} | "
                     f"{_fmt(mv.max_dynamic_deflection_during, 1e3, '{:.2f}')} / "
                     f"{_fmt(mv.max_dynamic_deflection_after, 1e3, '{:.2f}')} | "
                     f"{_fmt(mv.final_error_deg, fmt='{:.3f}')} |")
        L.append("")
    if made:
        L += ["## Plots", ""]
        for fn, caption in made:
            L += [f"![{caption}]({fn})", ""]
    L += ["## Definitions", "",
          "Raw ω(L) includes the static gravity sag, which changes with θ; the dynamic figures "
          "subtract the model's static tip deflection at the current θ (DESIGN.md). RMSEs are "
          "time-weighted over the analysed span. A move starts when θ_T changes; its settling "
          "time runs from there until |ω(L) − ω_s(θ)| ≤ band and |θ_T − θ| ≤ band hold to the "
          "next move (n/a: not settled). See `flexarm_model/metrics.py` and docs/analysis.md.",
          ""]
    path = out / "report.md"
    path.write_text("\n".join(L))
    return path
