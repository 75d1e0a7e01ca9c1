"""TimingStats: window figures by hand; the whole-run samples only when asked for."""

import pytest

from flexarm_control.timing import LoopHealth, TimingStats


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


def _feed(h: LoopHealth, periods):
    t = 0.0
    h.update(t)
    for p in periods:
        t += p
        h.update(t)


def test_loop_health_faults_over_the_late_bound_and_recovers_only_after_a_clean_stretch():
    h = LoopHealth(1e-3, max_late_fraction=0.1, window=200, recover_cycles=1000)
    _feed(h, [1e-3] * 100)
    assert "measuring" in h.fault()  # the rate is not known before the window has filled
    _feed(h, [1e-3] * 400)
    assert h.fault() == ""
    # Every fifth period 2 ms (over 1.5 ms): 20 % late over the window, twice the bound.
    _feed(h, [1e-3, 1e-3, 1e-3, 1e-3, 2e-3] * 60)
    assert h.late_fraction == pytest.approx(0.2) and "over 10 %" in h.fault()
    # Clean again: the window must drain under 5 % (half the bound) and then stay clean 1000 cycles.
    _feed(h, [1e-3] * 1000)
    assert h.fault() != ""
    _feed(h, [1e-3] * 300)
    assert h.fault() == ""


def test_loop_health_takes_a_skipped_period_as_late_and_ignores_jitter_under_half_a_period():
    h = LoopHealth(1e-3, max_late_fraction=0.1, window=100, recover_cycles=10)
    _feed(h, [1.4e-3, 0.6e-3] * 200)  # 0.4 ms of jitter either way: never late
    assert h.fault() == ""
    _feed(h, [1e-3] * 85 + [3e-3] * 15)  # 15 whole skipped periods in the last 100
    assert h.fault() != ""


def test_loop_health_at_bound_one_never_faults():
    h = LoopHealth(1e-3, max_late_fraction=1.0, window=10)
    _feed(h, [5e-3] * 100)
    assert h.fault() == ""
