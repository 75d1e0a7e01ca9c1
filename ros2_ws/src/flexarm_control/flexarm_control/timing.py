"""Loop timing statistics of the controller (period error, latency, missed cycles, CPU)."""

from __future__ import annotations

import json
import os
import time
from collections import Counter, deque

import numpy as np

_MAX_SAMPLES = 600_000  # 10 min at 1 kHz for the shutdown report


def _pct(a, q):
    return float(np.percentile(a, q)) if len(a) else float("nan")


class TimingStats:
    """Per-cycle figures; a window for /diagnostics and the whole run for the report.

    period error = (start_k - start_{k-1}) - dt; wake-up lateness = start -
    deadline (thread mode); latency = command sent (before the copies for the graph) - the encoder sample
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


class LoopHealth:
    """Whether the loop holds its rate well enough to drive the arm (ROS-free).

    A period counts late when it started more than half a period after the one before should
    have (a whole skipped period is late too). Over the last ``window`` cycles, a late fraction
    above ``max_late_fraction`` is a fault; it clears only after ``recover_cycles`` cycles in a
    row with that fraction under half the bound, so a marginal machine does not arm and disarm
    the law by turns, while a loop late less often than that, which the law is measured to
    hold (benchmarks/bench_loop_timing.py), does re-arm. :meth:`fault` is the text for the safe state ("" when healthy).
    """

    def __init__(self, dt: float, max_late_fraction: float = 0.1, window: int = 200, recover_cycles: int = 1000):
        self.dt, self.bound = float(dt), float(max_late_fraction)
        self.window, self.recover_cycles = int(window), int(recover_cycles)
        self._late: deque[bool] = deque()
        self._n_late = 0
        self._prev = None
        self._faulted = False
        self._clean = 0
        self._fraction = 0.0

    def update(self, start: float) -> None:
        """A cycle started at ``start`` (perf_counter seconds)."""
        if self._prev is not None:
            late = start - self._prev > 1.5 * self.dt
            self._late.append(late)
            self._n_late += late
            if len(self._late) > self.window:
                self._n_late -= self._late.popleft()
            self._fraction = self._n_late / len(self._late)
            if len(self._late) >= self.window and self._fraction > self.bound:
                self._faulted, self._clean = True, 0
            elif self._faulted:
                self._clean = self._clean + 1 if self._fraction < 0.5 * self.bound else 0
                if self._clean >= self.recover_cycles:
                    self._faulted = False
        self._prev = start

    @property
    def late_fraction(self) -> float:
        """Fraction of the last ``window`` periods that ran late."""
        return self._fraction

    def fault(self) -> str:
        """A fixed text per state (no figures: a changing reason would send /diagnostics at
        every cycle). Until the window has filled, the rate is not known yet: not armed."""
        if self.bound >= 1.0:
            return ""
        if len(self._late) < self.window:
            return f"loop timing: measuring the loop's rate (first {self.window} periods)"
        if not self._faulted:
            return ""
        return (
            f"loop timing: over {100 * self.bound:g} % of the last {self.window} periods ran over "
            f"{1.5 * self.dt * 1e3:g} ms: this machine does not hold the loop's rate"
        )
