"""The soak's results file: the figures derived from a session (rates, latency, counters, memory),
and the summary printed at the end."""

from __future__ import annotations

import os
import platform
import subprocess
from array import array
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from .driver import BY_RECEIVE, PLANT, STAMPED, Session

ROOT = Path(__file__).resolve().parents[2]
# Integer diagnostics values that are not counters (no window delta).
GAUGES = {"missed_in_window", "bus_clients", "tracker_clients"}


def _stats_ms(x) -> dict:
    a = np.frombuffer(x, dtype=np.float64) if isinstance(x, array) else np.asarray(x, dtype=np.float64)
    if a.size == 0:
        return {"n": 0}
    a = a * 1e3
    p = np.percentile(a, [50, 99, 99.9])
    return {
        "n": int(a.size),
        "p50_ms": round(float(p[0]), 4),
        "p99_ms": round(float(p[1]), 4),
        "p99.9_ms": round(float(p[2]), 4),
        "max_ms": round(float(a.max()), 4),
        "mean_ms": round(float(a.mean()), 4),
    }


def _git(*args: str) -> str:
    try:
        return subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return ""


def _slope_mb_per_h(t: np.ndarray, y: np.ndarray) -> float | None:
    if t.size < 3 or t[-1] - t[0] < 30.0:
        return None
    return round(float(np.polyfit(t / 3600.0, y, 1)[0]), 3)


def _int(v) -> int | None:
    try:
        return int(v)
    except (TypeError, ValueError):
        return None


def _counter_deltas(start: dict, end: dict) -> dict:
    """Window delta of every integer-valued diagnostics key present at both ends."""
    out = {}
    for k, v in end.items():
        if k in GAUGES:
            continue
        # A counter that first appeared during the window (diag.count keys) started at 0.
        a, b = _int(start.get(k, 0 if start else None)), _int(v)
        if a is not None and b is not None:
            out[k] = b - a
    return out


def machine_info() -> dict:
    """The machine the soak ran on, at the start (the load is recorded with the figures)."""
    from .driver import training_running

    return {
        "cpu_count": os.cpu_count(),
        "python": platform.python_version(),
        "host": platform.node(),
        "loadavg_before_1_5_15": [round(x, 2) for x in os.getloadavg()],
        "training_running_at_start": training_running(),
        "git_commit": _git("rev-parse", "HEAD"),
        "git_dirty_files": len(_git("status", "--porcelain").splitlines()),
    }


def add_results(result: dict, s: Session, args, machine: dict, stopped: bool, why: str) -> None:
    """The figures of session ``s`` into ``result`` (all but the bag)."""
    node, window_s = s.node, s.window_s
    result["complete"] = bool(s.complete and not stopped)
    result["stop_reason"] = "duration elapsed" if result["complete"] else (why or "ended early")
    result["window_s"] = round(window_s, 2)
    result["window_utc"] = [
        datetime.fromtimestamp(s.w0_wall, timezone.utc).isoformat(timespec="seconds"),
        datetime.fromtimestamp(s.w1_wall, timezone.utc).isoformat(timespec="seconds"),
    ]
    result["machine"] = machine
    result["moves"] = s.mover.summary()
    result["moves"]["list"] = s.mover.moves
    result["rates_hz"] = {
        t: round(node.counts_window[t] / window_s, 2) if window_s > 0 else None for t in STAMPED + BY_RECEIVE
    }
    result["latency"] = {k: _stats_ms(v) for k, v in node.lat.items()}
    result["latency"]["definition"] = (
        "sample_to_*: arrival here - the sample's time (real time: its header stamp, the plant's world time of the "
        "tick; lock-step: the arrival here of that tick's /clock); joint_states_to_torque_command: arrival of the "
        "first /torque_command after each /joint_states - that sample's arrival (both arrivals here)"
    )
    result["plant"] = _plant(s.diag_start.get(PLANT, {}), s.diag_end.get(PLANT, {}), window_s)
    result["controller"] = _controller(s, window_s)
    result["diagnostics"] = {
        name: {
            "reports": dict(node.diag_levels[name]),
            "error_entries": node.diag_error_entries[name],
            "warn_error_messages": {node.diag_examples[name][k]: c for k, c in node.diag_messages[name].most_common(6)},
            "counters_delta": _counter_deltas(s.diag_start.get(name, {}), s.diag_end.get(name, {})),
        }
        for name in sorted(set(node.diag_levels) | set(s.diag_end))
    }
    # The valve driver: its own node, or the rig process's part (rig_controller: valve).
    valve = next((v for k, v in result["diagnostics"].items() if k.endswith(("valve_output", ": valve"))), {})
    result["safe_state"] = {
        "controller_entries_into_safe_state": node.diag_error_entries[node.controller],
        "valve_output_trips": valve.get("counters_delta", {}).get("trips"),
        "error_entries_all_nodes": sum(node.diag_error_entries.values()),
    }
    result["processes"] = _processes(s, args.mem_warmup)
    result["memory_series"] = {
        "t_s": s.series_t,
        "rss_mb": {k: [round(v[0], 1) for v in vals] for k, vals in s.series.items()},
    }


def _plant(pl0: dict, pl1: dict, window_s: float) -> dict:
    plant_d = _counter_deltas(pl0, pl1)
    return {
        "ticks": plant_d.get("ticks"),
        "tick_rate_hz": (
            round(plant_d["ticks"] / window_s, 1) if plant_d.get("ticks") is not None and window_s else None
        ),
        # Simulated seconds per wall second (1 kHz ticks): < 1 = the plant fell behind / lock-step pacing.
        "real_time_factor": (
            round(plant_d["ticks"] / 1000.0 / window_s, 3) if plant_d.get("ticks") and window_s else None
        ),
        "overruns (tick > 1 ms late)": plant_d.get("overruns"),
        "resyncs (> 100 ms behind, world paused)": plant_d.get("resyncs", 0 if pl1 else None),
        "lockstep_timeouts": plant_d.get("lockstep_timeouts"),
        "device_timeouts": plant_d.get("device_timeouts"),
        "max_lag_ms (whole run)": pl1.get("max_lag_ms"),
        "counters_delta": plant_d,
    }


def _controller(s: Session, window_s: float) -> dict:
    c0, c1 = s.diag_start.get(s.node.controller, {}), s.diag_end.get(s.node.controller, {})
    ctrl_d = _counter_deltas(c0, c1)
    return {
        "cycles": ctrl_d.get("cycles"),
        "cycle_rate_hz": (
            round(ctrl_d["cycles"] / window_s, 1) if ctrl_d.get("cycles") is not None and window_s else None
        ),
        "missed_cycles": ctrl_d.get("missed_cycles"),
        "late_cycles (> 0.5 ms late)": ctrl_d.get("late_cycles"),
        "samples_skipped": ctrl_d.get("samples_skipped"),
        "watchdog_cycles": ctrl_d.get("watchdog_cycles", 0 if c1 else None),
        "per_window (1 s /diagnostics windows): median / max": {
            k: [round(float(np.median(v)), 3), round(float(np.max(v)), 3)] if v else None
            for k, v in s.node.ctrl_windows.items()
        },
        "counters_delta": ctrl_d,
    }


def _processes(s: Session, mem_warmup: float) -> dict:
    """Memory and CPU of every process."""
    t = np.asarray(s.series_t)
    procs = {}
    for name, vals in s.series.items():
        a = np.asarray(vals, dtype=float)
        if a.size == 0:
            continue
        rss, cpu = a[:, 0], a[:, 1]
        ok = np.isfinite(rss)
        warm = ok & (t >= mem_warmup)
        late = ok & (t >= t[-1] / 2)
        procs[name] = {
            "pid": s.pids.get(name, os.getpid()),
            "rss_mb": {
                "start": round(float(rss[ok][0]), 1) if ok.any() else None,
                "end": round(float(rss[ok][-1]), 1) if ok.any() else None,
                "max": round(float(rss[ok].max()), 1) if ok.any() else None,
            },
            "rss_slope_mb_per_h_after_warmup": _slope_mb_per_h(t[warm], rss[warm]),
            "rss_slope_mb_per_h_last_half": _slope_mb_per_h(t[late], rss[late]),
            "cpu_percent_of_one_core": (
                round(float(100 * (cpu[ok][-1] - cpu[ok][0]) / (t[ok][-1] - t[ok][0])), 1)
                if ok.sum() > 1 and t[ok][-1] > t[ok][0]
                else None
            ),
            "exit_code": s.exits.get(name),
        }
    return procs


def print_summary(r: dict) -> None:
    m = r["machine"]
    print(
        f"\n== soak {r['graph']} / {r['planner']}, window {r['window_s']:.0f} s, complete {r['complete']} "
        f"({r['stop_reason']}); {m['cpu_count']} cores, load {m.get('loadavg_before_1_5_15')} -> "
        f"{m.get('loadavg_after_1_5_15')}, commit {m['git_commit'][:10]}"
    )
    mv = r["moves"]
    print(
        f"moves: {mv['sent']} sent, {mv['completed']} completed, {mv['timed_out']} timed out, "
        f"{mv['unfinished_at_end']} unfinished at the end; completed in {mv['completed_duration_s']} s"
    )
    print("| figure | value |\n|---|---|")
    pl, ct = r["plant"], r["controller"]
    rows = [
        (
            "plant ticks / rate / real-time factor",
            f"{pl['ticks']} / {pl['tick_rate_hz']} Hz / {pl['real_time_factor']}",
        ),
        (
            "plant overruns / resyncs / lock-step timeouts",
            f"{pl['overruns (tick > 1 ms late)']} / {pl['resyncs (> 100 ms behind, world paused)']} / "
            f"{pl['lockstep_timeouts']}",
        ),
        ("controller cycles / rate", f"{ct['cycles']} / {ct['cycle_rate_hz']} Hz"),
        (
            "controller missed / late / samples skipped",
            f"{ct['missed_cycles']} / {ct['late_cycles (> 0.5 ms late)']} / {ct['samples_skipped']}",
        ),
        (
            "safe-state entries (controller) / valve trips / ERROR entries (all)",
            f"{r['safe_state']['controller_entries_into_safe_state']} / {r['safe_state']['valve_output_trips']} / "
            f"{r['safe_state']['error_entries_all_nodes']}",
        ),
    ]
    for k, v in r["latency"].items():
        if isinstance(v, dict) and v.get("n"):
            rows.append(
                (
                    f"latency {k} p50 / p99 / p99.9 / max [ms]",
                    f"{v['p50_ms']:.2f} / {v['p99_ms']:.2f} / {v['p99.9_ms']:.2f} / {v['max_ms']:.1f}",
                )
            )
    rows.append(("rates [Hz]", ", ".join(f"{k} {v}" for k, v in r["rates_hz"].items() if v)))
    for k, v in rows:
        print(f"| {k} | {v} |")
    print("\n| process | RSS start / end / max [MB] | slope after warm-up / last half [MB/h] | CPU [% core] | exit |")
    print("|---|---|---|---|---|")
    for name, p in r["processes"].items():
        rs = p["rss_mb"]
        print(
            f"| {name} | {rs['start']} / {rs['end']} / {rs['max']} | {p['rss_slope_mb_per_h_after_warmup']} / "
            f"{p['rss_slope_mb_per_h_last_half']} | {p['cpu_percent_of_one_core']} | {p['exit_code']} |"
        )
    b = r["bag"]
    print(
        f"\nbag {b.get('path')}: {b.get('size_mb')} MB, integrity_ok {b.get('integrity_ok')}, "
        f"no_loss {b.get('no_loss')}, recorder exit "
        f"{r.get('recorder_stop', {}).get('exit_code')} {b.get('recorder_exit')}"
        + (f", open error {b['open_error']}" if "open_error" in b else "")
    )
    if b.get("topics"):
        print(
            "| topic | bag | metadata | bag / here in window | missing in bag (stamped) or count diff "
            "| not increasing | NaN |"
        )
        print("|---|---|---|---|---|---|---|")
        for t, v in b["topics"].items():
            print(
                f"| {t} | {v['bag']} | {v['metadata']} | {v.get('bag_in_window')} / {v.get('bench_in_window')} | "
                f"{v.get('missing_in_bag', v.get('count_difference'))} | "
                f"{v.get('stamp_not_increasing', v['receive_time_decreases'])} | {v['nan_messages']} |"
            )
