"""Loop timing statistics of the controller (period error, latency, missed cycles, CPU)."""

from __future__ import annotations

import json
import os
import time
from collections import Counter

import numpy as np

_MAX_SAMPLES = 600_000  # 10 min at 1 kHz for the shutdown report


def _pct(a, q):
    return float(np.percentile(a, q)) if len(a) else float("nan")


class TimingStats:
    """Per-cycle figures; a window for /diagnostics and the whole run for the report.

    period error = (start_k - start_{k-1}) - dt; wake-up lateness = start -
    deadline (thread mode); latency = command published - the encoder sample
    it used arrived in the node (None when the cycle reused an old sample);
    missed = deadlines skipped because a cycle overran whole periods.
    ``keep_run``: also keep every cycle (up to 10 min) for :meth:`report`; off,
    only the 1 s window is held (four lists of floats for 10 min are ~80 MB,
    which a soak showed as growth of the node's memory).
    """

    def __init__(self, dt: float, keep_run: bool = True):
        self.dt = dt
        self.keep_run = bool(keep_run)
        self.missed = 0
        self.cycles = 0
        self.counters = Counter()
        self._prev_start = None
        self._t0_wall = time.perf_counter()
        self._cpu0 = time.process_time()
        self._all = {"period_error": [], "latency": [], "compute": [], "lateness": []}
        self.reset_window()

    def reset_window(self):
        self._win = {"period_error": [], "latency": [], "compute": []}
        self._win_missed0 = self.missed
        self._win_cpu = (time.perf_counter(), time.process_time())

    def count(self, key: str, n: int = 1):
        self.counters[key] += n

    def cycle(self, scheduled: float, start: float, end: float, latency: float | None):
        self.cycles += 1
        if self._prev_start is not None:
            pe = start - self._prev_start - self.dt
            self._win["period_error"].append(pe)
            if self.keep_run and len(self._all["period_error"]) < _MAX_SAMPLES:
                self._all["period_error"].append(pe)
        self._prev_start = start
        c = end - start
        self._win["compute"].append(c)
        if self.keep_run and len(self._all["compute"]) < _MAX_SAMPLES:
            self._all["compute"].append(c)
            self._all["lateness"].append(start - scheduled)
        if latency is not None:
            self._win["latency"].append(latency)
            if self.keep_run and len(self._all["latency"]) < _MAX_SAMPLES:
                self._all["latency"].append(latency)

    def summary(self) -> dict:
        """Figures over the current window (ms), for /diagnostics."""
        w = self._win
        pe = np.abs(np.asarray(w["period_error"]))
        lat = np.asarray(w["latency"])
        comp = np.asarray(w["compute"])
        wall = time.perf_counter() - self._win_cpu[0]
        cpu = time.process_time() - self._win_cpu[1]
        out = {
            "cycles": self.cycles,
            "missed_cycles": self.missed,
            "missed_in_window": self.missed - self._win_missed0,
            "period_error_p50_ms": _pct(pe, 50) * 1e3,
            "period_error_p99_ms": _pct(pe, 99) * 1e3,
            "period_error_max_ms": (float(pe.max()) if pe.size else float("nan")) * 1e3,
            "latency_p50_ms": _pct(lat, 50) * 1e3,
            "latency_p99_ms": _pct(lat, 99) * 1e3,
            "compute_p99_ms": _pct(comp, 99) * 1e3,
            "cpu_percent": 100.0 * cpu / wall if wall > 0 else float("nan"),
        }
        for k, v in self.counters.items():
            out[k] = v
        return out

    def write_report(self, path: str) -> None:
        """The whole-run report as JSON at ``path`` (its folder made if missing)."""
        os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
        with open(path, "w") as f:
            json.dump(self.report(), f, indent=1)

    def report(self) -> dict:
        """The whole run (seconds -> ms), for benchmarks."""
        a = {k: np.asarray(v) for k, v in self._all.items()}
        pe = np.abs(a["period_error"])
        wall = time.perf_counter() - self._t0_wall
        cpu = time.process_time() - self._cpu0
        return {
            "pid": os.getpid(),
            "cycles": self.cycles,
            "missed_cycles": self.missed,
            "duration_s": wall,
            "cpu_percent_process": 100.0 * cpu / wall if wall > 0 else None,
            "period_error_ms": {
                "p50": _pct(pe, 50) * 1e3,
                "p99": _pct(pe, 99) * 1e3,
                "max": float(pe.max()) * 1e3 if pe.size else None,
            },
            "period_over_1p5dt": int(np.sum(a["period_error"] > 0.5 * self.dt)),
            "latency_ms": {
                "p50": _pct(a["latency"], 50) * 1e3,
                "p99": _pct(a["latency"], 99) * 1e3,
                "max": float(a["latency"].max()) * 1e3 if a["latency"].size else None,
                "samples": int(a["latency"].size),
            },
            "compute_ms": {
                "p50": _pct(a["compute"], 50) * 1e3,
                "p99": _pct(a["compute"], 99) * 1e3,
                "max": float(a["compute"].max()) * 1e3 if a["compute"].size else None,
            },
            "counters": dict(self.counters),
        }
