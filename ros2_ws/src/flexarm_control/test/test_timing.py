"""TimingStats: window figures by hand; the whole-run samples only when asked for."""

import pytest

from flexarm_control.timing import TimingStats


def _run(stats: TimingStats, n: int = 2000):
    dt = stats.dt
    for k in range(n):
        start = k * dt + (0.0002 if k % 10 == 0 else 0.0)  # every 10th cycle starts 0.2 ms late
        stats.cycle(scheduled=k * dt, start=start, end=start + 0.0001, latency=0.0003)


def test_window_figures_by_hand():
    s = TimingStats(1e-3, keep_run=False)
    _run(s, 1000)
    w = s.summary()
    assert w["cycles"] == 1000
    # period errors: +0.2 ms into a late cycle, -0.2 ms out of it, 0 otherwise -> max 0.2 ms
    assert w["period_error_max_ms"] == pytest.approx(0.2, abs=1e-6)
    assert w["latency_p50_ms"] == pytest.approx(0.3)
    assert w["compute_p99_ms"] == pytest.approx(0.1)


def test_run_samples_kept_only_with_keep_run():
    off, on = TimingStats(1e-3, keep_run=False), TimingStats(1e-3, keep_run=True)
    _run(off)
    _run(on)
    assert all(len(v) == 0 for v in off._all.values())  # nothing grows without a report
    assert off.report()["latency_ms"]["samples"] == 0
    rep = on.report()
    assert rep["latency_ms"]["samples"] == 2000 and rep["cycles"] == 2000
    assert rep["period_over_1p5dt"] == 0
    assert rep["latency_ms"]["p50"] == pytest.approx(0.3)
