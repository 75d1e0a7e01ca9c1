"""Real-time scheduling helper: CPU lists parsed strictly; the calling thread's policy set or refused."""

import os
import sys
import threading

import pytest

from flexarm_node.realtime import make_current_thread_realtime, parse_cpus


def test_cpu_lists():
    assert parse_cpus("") == set()
    assert parse_cpus("1") == {1}
    assert parse_cpus("0, 2-3") == {0, 2, 3}
    for bad in ("x", "3-1", "-1", "1-"):
        with pytest.raises(ValueError):
            parse_cpus(bad)


def test_nothing_asked_nothing_changed():
    before = (os.sched_getscheduler(0), sys.getswitchinterval())
    res = make_current_thread_realtime()
    assert res.applied == [] and res.refused == [] and "off" in res.summary()
    assert (os.sched_getscheduler(0), sys.getswitchinterval()) == before


def test_fifo_applies_to_the_calling_thread_only_or_is_refused_with_the_reason():
    seen = {}

    def worker():
        seen["res"] = make_current_thread_realtime(priority=10)
        seen["policy"] = os.sched_getscheduler(0)
        seen["prio"] = os.sched_getparam(0).sched_priority

    t = threading.Thread(target=worker)
    t.start()
    t.join()
    res = seen["res"]
    if res.refused:  # no CAP_SYS_NICE here: said, and the thread runs as before
        assert "SCHED_FIFO 10 not permitted" in res.refused[0] and "rtprio" in res.refused[0]
        assert seen["policy"] == os.SCHED_OTHER
    else:
        assert res.applied == ["SCHED_FIFO 10"]
        assert seen["policy"] == os.SCHED_FIFO and seen["prio"] == 10
    assert os.sched_getscheduler(0) == os.SCHED_OTHER  # this (main) thread untouched


def test_switch_interval_is_set_and_restorable():
    old = sys.getswitchinterval()
    try:
        res = make_current_thread_realtime(switch_interval_s=2e-4)
        assert sys.getswitchinterval() == pytest.approx(2e-4) and res.applied == ["GIL switch interval 0.2 ms"]
    finally:
        sys.setswitchinterval(old)


def test_what_a_node_logs_of_the_result():
    from flexarm_node.realtime import RealtimeResult

    assert RealtimeResult([], []).lines("loop thread") == []
    assert RealtimeResult(["SCHED_FIFO 50"], []).lines("loop thread") == [
        ("info", "loop thread: real time: SCHED_FIFO 50")
    ]
    ((level, text),) = RealtimeResult([], ["SCHED_FIFO 50 not permitted"]).lines("tick loop")
    assert level == "warn" and text.startswith("tick loop: not applied: SCHED_FIFO 50 not permitted")


OTHER_THREADS = r"""
import json, os, threading
from flexarm_node.realtime import make_other_threads_realtime
stop = threading.Event()
threads = [threading.Thread(target=stop.wait) for _ in range(2)]
for t in threads:
    t.start()
os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(7))  # the loop thread, already real time
res = make_other_threads_realtime(5)
out = {"applied": res.applied, "refused": res.refused,
       "others": [(os.sched_getscheduler(t.native_id), os.sched_getparam(t.native_id).sched_priority) for t in threads],
       "caller": os.sched_getparam(0).sched_priority}
stop.set()
print(json.dumps(out))
"""


def test_the_other_threads_go_below_the_loop_or_the_refusal_is_said():
    """In a process of its own: the threads it changes stay changed."""
    import json
    import subprocess

    probe = subprocess.run(
        [sys.executable, "-c", "import os; os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))"]
    )
    fifo_ok = probe.returncode == 0
    if not fifo_ok:
        pytest.skip("SCHED_FIFO not permitted here: nothing to change")
    r = subprocess.run([sys.executable, "-c", OTHER_THREADS], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["refused"] == []
    assert out["others"] == [[os.SCHED_FIFO, 5], [os.SCHED_FIFO, 5]]  # every SCHED_OTHER thread
    assert out["caller"] == 7  # a thread already real time is left as it is
    assert out["applied"] and out["applied"][0].endswith("SCHED_FIFO 5")


def test_the_start_up_heap_is_frozen_so_a_full_collection_skips_it():
    import gc

    from flexarm_node.realtime import RealtimeConfig

    heap = [[i] for i in range(50_000)]  # containers the collector would scan on every full pass
    try:
        res = RealtimeConfig(freeze_gc=True).apply()
        # Frozen objects sit in the permanent generation, which no collection scans (Python's gc docs).
        assert gc.get_freeze_count() >= len(heap)
        assert any(line.startswith("GC: ") and "frozen" in line for line in res.applied)
        gc.unfreeze()
        assert RealtimeConfig(freeze_gc=False).apply().applied == []
        assert gc.get_freeze_count() == 0
    finally:
        gc.unfreeze()
        del heap
