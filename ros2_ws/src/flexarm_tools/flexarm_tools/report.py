"""Markdown + PNG report of one analysed bag (see analyze.py).

Writes into OUT: ``report.md``, ``metrics.json``, ``theta.png`` (θ, θ_d, θ_T),
``tip_deflection.png`` (ω(L) raw and dynamic, ω̇(L) raw and dynamic),
``torque.png`` (τ and valve command), ``tip_rate.png`` (the dynamic ω̇(L)
of every estimate in the bag side by side, when there is more than one);
move starts are marked on every plot. The "Tip rate" section says which ω̇(L)
the metrics use, its bandwidth and noise floor, and puts the others beside it.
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
            rate = M.dynamic_tip_deflection_rate(
                a.t, a.theta, a.w, an.static, tip_deflection_rate=wdot, theta_dot=a.theta_dot
            )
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

    tr = getattr(an, "tip_rates", None)
    if tr is not None and len(tr.rows) > 1 and an.static is not None:
        fig, ax = plt.subplots(figsize=(9, 4.2))
        styles = {
            "smooth": dict(lw=1.1, color="C0", zorder=5),
            "difference": dict(lw=0.4, color="0.7"),
            "recorded": dict(lw=0.7, color="C4"),
            "observer": dict(lw=0.8, color="C2"),
            "truth": dict(lw=0.8, color="k", ls="--"),
            "truth_band": dict(lw=0.8, color="C3", ls=":"),
        }
        peaks = []
        for row in tr.rows:
            r = a.rates[row.key]
            true_sig = row.key in ("truth", "truth_band")
            th = a.theta_truth if true_sig and a.theta_truth is not None else a.theta
            thd = a.theta_dot_truth if true_sig and a.theta_dot_truth is not None else a.theta_dot
            dyn = M.dynamic_tip_deflection_rate(
                a.t, th, np.zeros_like(a.t), an.static, tip_deflection_rate=r, theta_dot=thd
            )
            ax.plot(a.t, dyn * 1e3, label=row.label, **styles.get(row.key, {}))
            if row.key != "difference" and np.isfinite(dyn).any():
                peaks.append(float(np.nanmax(np.abs(dyn))))
        # the noisy sample-to-sample difference would set the scale: the others do
        if peaks:
            ax.set_ylim(-1.1e3 * max(peaks), 1.1e3 * max(peaks))
        if math.isfinite(tr.rest_window[0]):
            ax.axvspan(tr.rest_window[0], tr.rest_window[1], color="C1", alpha=0.15, label="rest window (noise floor)")
        _mark(ax, an)
        ax.set(
            xlabel="t [s]",
            ylabel="dynamic ω̇(L) [mm/s]",
            title=f"Tip rate estimates, static-sag rate removed (metrics use: {tr.source})",
        )
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize=7)
        fig.tight_layout()
        fig.savefig(out / "tip_rate.png", dpi=110)
        plt.close(fig)
        made.append(("tip_rate.png", "dynamic ω̇(L) of every estimate in the bag"))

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


def metrics_table(m: M.RunMetrics, rate_source: str | None = None) -> list[str]:
    src = f" (ω̇(L): {rate_source}, see Tip rate)" if rate_source else ""
    rows = [
        ("RMSE ω̇(L) raw", _fmt(m.tip_rate_rmse_raw), "m/s", "as measured (paper's figure)" + src),
        ("RMSE ω̇(L) dynamic", _fmt(m.tip_rate_rmse_dynamic), "m/s", "ω̇(L) − ω_s'(θ)·θ̇: static-sag rate removed" + src),
        ("max ω(L) raw", _fmt(m.max_tip_deflection_raw, 1e3), "mm", "max |ω(L)|, includes sag"),
        ("max ω(L) dynamic", _fmt(m.max_tip_deflection_dynamic, 1e3), "mm", "max |ω(L) − ω_s(θ)|"),
        (
            "settling time (worst move)",
            _fmt(m.settling_time_max, fmt="{:.2f}"),
            "s",
            "from θ_T change until |ω_dyn| and |e_T| stay in their bands",
        ),
        ("tracking RMSE", _fmt(m.tracking_rmse_deg), "deg", "θ_d − θ, time-weighted"),
        ("max tracking error", _fmt(m.max_tracking_error_deg), "deg", "max |θ_d − θ|"),
        ("peak torque", _fmt(m.peak_torque, fmt="{:.1f}"), "N·m", "max |τ|"),
        ("largest torque step", _fmt(m.max_torque_step, fmt="{:.1f}"), "N·m", "max |τ_k − τ_k−1| between samples"),
        ("hub work", _fmt(m.hub_work_abs, fmt="{:.1f}"), "J", "∫|τ θ̇| dt"),
    ]
    out = ["| metric | value | unit | definition |", "|---|---:|---|---|"]
    # a literal | inside a cell would end it: escape (|ω(L)| in the definitions)
    out += [f"| {a} | {b} | {c} | {d.replace('|', chr(92) + '|')} |" for a, b, c, d in rows]
    return out


def tip_rate_section(an) -> list[str]:
    """The "Tip rate" section: which ω̇(L) the metrics use, its noise floor, and every
    other estimate in the bag beside it (raw and dynamic columns)."""
    from flexarm_tools.analyze import RATE_FILTER_ORDER, rate_source_text

    tr = getattr(an, "tip_rates", None)
    if tr is None:
        return []
    a = an.data
    t0, t1 = tr.rest_window
    L = ["## Tip rate ω̇(L)", "", f"The metrics' ω̇(L) (`--tip-rate {tr.source}`): {rate_source_text(a)}."]
    if tr.source == "smooth":
        L[-1] += (
            f" Each gap-free run of ω(L) samples is low-passed by a Butterworth filter of "
            f"order {RATE_FILTER_ORDER} at {tr.bandwidth_hz:g} Hz run forward and backward "
            f"(`scipy.signal.sosfiltfilt`: no phase lag, gain 1/(1 + (f/{tr.bandwidth_hz:g} Hz)"
            f"^{2 * RATE_FILTER_ORDER}), −6 dB at {tr.bandwidth_hz:g} Hz), then differentiated "
            "by central differences. The first mode (1.55 Hz) passes unchanged; the second "
            "(15.2 Hz with the hub held) is attenuated: where the bag has the simulator's "
            "truth, the row 'true ω(L), same low-pass derivative' against 'true' shows "
            "what the bandwidth leaves out."
        )
    rest = f"t = {t0:.2f}–{t1:.2f} s ({tr.rest_window_note})" if math.isfinite(t0) else tr.rest_window_note
    L += [
        "",
        f"Noise floor: the rms of each estimate in the rest window, {rest}, before any "
        "motion is commanded. *Raw* columns are ω̇(L) as estimated; *dynamic* columns subtract "
        "the static-sag rate ω_s'(θ)·θ̇ (`flexarm_model.metrics.dynamic_tip_deflection_rate`). "
        "RMSEs are over the analysed span. Error columns (raw): rms(ω̇ − ω̇_true), and for "
        "the smoothing derivative also against the true ω(L) through the same filter (its "
        "measurement error alone, the bandwidth's loss taken out).",
        "",
        "| ω̇(L) estimate | RMSE raw [m/s] | RMSE dynamic [m/s] | at rest rms raw [m/s] | "
        "at rest rms dynamic [m/s] | rms error vs truth [m/s] | vs truth, same filter [m/s] |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for r in tr.rows:
        name = r.label + (" **(metrics)**" if r.key == tr.source else "")
        L.append(
            f"| {name} | {_fmt(r.rmse_raw)} | {_fmt(r.rmse_dynamic)} | {_fmt(r.rest_rms_raw)} | "
            f"{_fmt(r.rest_rms_dynamic)} | {_fmt(r.rms_error_vs_truth)} | "
            f"{_fmt(r.rms_error_vs_truth_band)} |"
        )
    absent = [k for k in ("observer", "truth") if tr.row(k) is None]
    if absent:
        L += [
            "",
            "Not in this bag: "
            + ", ".join(
                {
                    "observer": "/control/estimate (the observer's ω̂̇(L))",
                    "truth": "/sim/ground_truth/tip_deflection (the simulator's truth)",
                }[k]
                for k in absent
            )
            + ".",
        ]
    if math.isfinite(tr.max_dynamic_deflection_truth):
        L += [
            "",
            f"Max dynamic tip deflection: measured {_fmt(an.metrics.max_tip_deflection_dynamic, 1e3)} mm, "
            f"true {_fmt(tr.max_dynamic_deflection_truth, 1e3)} mm.",
        ]
    return L + [""]


def write_report(an, out, command: str = "", plots: bool = True) -> Path:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    m, d, a = an.metrics, an.bag, an.data
    made = _plots(an, out) if plots else []
    tr = getattr(an, "tip_rates", None)
    (out / "metrics.json").write_text(
        json.dumps(
            {
                "bag": str(d.path),
                "command": command,
                "static_deflection": an.static_source,
                "missing": an.missing,
                "metrics": m.to_dict(),
                "tip_rates": tr.to_dict() if tr is not None else None,
            },
            indent=2,
        )
    )
    L = [f"# Run analysis: `{d.path.name}`", ""]
    L += [
        f"Bag: `{d.path}`  ",
        f"Produced by: `{command}`  " if command else "",
        f"Static deflection ω_s(θ): {an.static_source}; ω source: {a.w_source}; "
        f"torque source: {a.torque_source}; time axis: {d.time_base}.",
        "",
    ]
    L += ["## Topics", "", "| topic | type | messages | mean rate [Hz] |", "|---|---|---:|---:|"]
    span = max(float(a.t[-1] - a.t[0]), 1e-9)
    for topic in sorted(d.counts):
        L.append(f"| `{topic}` | {d.types[topic]} | {d.counts[topic]} | {d.counts[topic] / span:.1f} |")
    L.append("")
    if an.missing:
        L += ["## Missing or substituted", ""] + [f"- {x}" for x in an.missing] + [""]
    L += ["## Metrics", ""] + metrics_table(m, tr.source if tr is not None else None) + [""]
    L += tip_rate_section(an)
    if m.moves:
        from flexarm_tools.analyze import inside_bands_at_end

        inside = inside_bands_at_end(m, float(a.t[-1]))
        L += [
            "## Moves",
            "",
            "| # | t start [s] | θ from → θ_T [deg] | settling [s] | after motion [s] | "
            "max ω_dyn during / after [mm] | final error [deg] | inside bands at window end [s] |",
            "|---:|---:|---|---:|---:|---|---:|---:|",
        ]
        for mv, ins in zip(m.moves, inside):
            L.append(
                f"| {mv.index} | {mv.t_start:.2f} | {_fmt(mv.theta_from_deg, fmt='{:.1f}')}"
                f" → {mv.theta_target_deg:.1f} | {_fmt(mv.settling_time, fmt='{:.2f}')} | "
                f"{_fmt(mv.settling_after_motion, fmt='{:.2f}')} | "
                f"{_fmt(mv.max_dynamic_deflection_during, 1e3, '{:.2f}')} / "
                f"{_fmt(mv.max_dynamic_deflection_after, 1e3, '{:.2f}')} | "
                f"{_fmt(mv.final_error_deg, fmt='{:.3f}')} | {_fmt(ins, fmt='{:.2f}')} |"
            )
        L += [
            "",
            "*Inside bands at window end*: how long the move stays inside both settling "
            "bands before the next move (or the end of the bag). A settling time whose stretch "
            "is shorter than a period of the first mode (0.65 s) is a ring whose last samples "
            "happen to lie in the band, not a settled arm.",
            "",
        ]
    if made:
        L += ["## Plots", ""]
        for fn, caption in made:
            L += [f"![{caption}]({fn})", ""]
    L += [
        "## Definitions",
        "",
        "Raw ω(L) includes the static gravity sag, which changes with θ; the dynamic figures "
        "subtract the model's static tip deflection at the current θ (docs/analysis.md). RMSEs are "
        "time-weighted over the analysed span. A move starts when θ_T changes; its settling "
        "time runs from there until |ω(L) − ω_s(θ)| ≤ band and |θ_T − θ| ≤ band hold to the "
        "next move (n/a: not settled). See `flexarm_model/metrics.py` and docs/analysis.md.",
        "",
    ]
    path = out / "report.md"
    path.write_text("\n".join(L))
    return path


# --------------------------------------------------------------------------- flexarm report

#: (column, metrics key, scale, format) of the comparison table
COMPARE_COLUMNS = (
    ("RMSE ω̇(L) raw [m/s]", "tip_rate_rmse_raw", 1.0, "{:.3g}"),
    ("RMSE ω̇(L) dyn [m/s]", "tip_rate_rmse_dynamic", 1.0, "{:.3g}"),
    ("max ω_dyn [mm]", "max_tip_deflection_dynamic", 1e3, "{:.2f}"),
    ("settling (worst) [s]", "settling_time_max", 1.0, "{:.2f}"),
    ("tracking RMSE [deg]", "tracking_rmse_deg", 1.0, "{:.3g}"),
    ("peak |τ| [N·m]", "peak_torque", 1.0, "{:.0f}"),
)


def find_metrics(path) -> Path:
    """metrics.json of an analysed run: a report directory, a bag (its ``<bag>_report``), or a
    demo run directory (``bag_report``); the file itself is accepted too."""
    p = Path(path)
    candidates = (
        [p]
        if p.is_file()
        else [p / "metrics.json", p.with_name(p.name + "_report") / "metrics.json", p / "bag_report" / "metrics.json"]
    )
    for c in candidates:
        if c.is_file():
            return c
    raise FileNotFoundError(f"{path}: no metrics.json (analyse the bag first: flexarm analyze BAG)")


def compare_table(runs: list[tuple[str, dict]]) -> list[str]:
    """Markdown table: one row per analysed run, the headline metrics of analyze's report."""
    head = "| run | moves | " + " | ".join(c for c, *_ in COMPARE_COLUMNS) + " |"
    out = [head, "|---|---:|" + "---:|" * len(COMPARE_COLUMNS)]
    for name, data in runs:
        m = data.get("metrics") or {}
        cells = [_fmt(m.get(key), scale, fmt) for _, key, scale, fmt in COMPARE_COLUMNS]
        out.append(f"| {name} | {len(m.get('moves') or [])} | " + " | ".join(cells) + " |")
    return out


def main(argv=None) -> int:
    """``flexarm report RUN [RUN ...] [--out FILE]``: the analysed runs side by side."""
    import argparse
    import sys

    ap = argparse.ArgumentParser(
        prog="flexarm report",
        description="Compare analysed runs in one Markdown table (the headline "
        "metrics of each run's metrics.json, written by flexarm analyze).",
        epilog="A RUN is a report directory, a bag whose <bag>_report exists, a demo run directory "
        "(runs/demo-<time>), or a metrics.json. Example: flexarm analyze runs/a/bag && "
        "flexarm analyze runs/b/bag && flexarm report runs/a/bag runs/b/bag",
    )
    ap.add_argument("runs", nargs="+", metavar="RUN")
    ap.add_argument("--out", metavar="FILE", help="also write the table (Markdown) to FILE")
    a = ap.parse_args(argv)
    runs = []
    for r in a.runs:
        try:
            f = find_metrics(r)
            runs.append((Path(r).name or str(r), json.loads(f.read_text())))
        except (FileNotFoundError, json.JSONDecodeError) as exc:
            print(f"flexarm report: {exc}", file=sys.stderr)
            return 2
    lines = compare_table(runs)
    lines += ["", "Definitions: docs/analysis.md (dyn: the static sag at the current θ removed)."]
    text = "\n".join(lines) + "\n"
    print(text, end="")
    if a.out:
        Path(a.out).parent.mkdir(parents=True, exist_ok=True)
        Path(a.out).write_text(text)
    return 0
