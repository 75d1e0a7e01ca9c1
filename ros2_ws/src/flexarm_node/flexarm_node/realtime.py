"""Real-time scheduling of a loop thread, where the OS allows it (ROS-free).

A 1 kHz loop in a Python process shares two cores with the rest of the graph: under
SCHED_OTHER it waits behind whatever the kernel prefers (the issue's bare 1 kHz loop:
p99 period error 1.0 ms, 242 late periods in 15 s under load, against 0.020 ms and 10
under SCHED_FIFO). Inside the process it also waits for the GIL: a thread that asks for
it waits up to ``sys.getswitchinterval()`` (5 ms by default) for the holder to let go.

:func:`make_current_thread_realtime` puts the *calling* thread under SCHED_FIFO (Linux:
pid 0 names the calling thread), optionally pins it to CPUs, and shortens the
interpreter's switch interval. Without the privilege (CAP_SYS_NICE, or an rtprio limit
as a rig PC gets from /etc/security/limits.conf) it says so and the loop runs as before.
"""

from __future__ import annotations

import faulthandler
import gc
import os
import sys
from dataclasses import dataclass

from .config_params import param


@dataclass(frozen=True)
class RealtimeConfig:
    """A node's ``realtime.*`` parameters (nest it as field ``realtime`` of the node's config):
    the scheduling of its time-critical thread (the controller's loop, the valve's command
    thread, the plant's tick thread)."""

    priority: int = param(
        0,
        "SCHED_FIFO priority of the node's time-critical thread (1-99; 0: "
        "SCHED_OTHER). Needs CAP_SYS_NICE or an rtprio limit; refused with a "
        "WARN otherwise",
        read_only=True,
        range=(0, 99),
    )
    cpus: str = param("", "CPUs for that thread, e.g. '1' or '0-1' (empty: any)", read_only=True)
    other_threads_priority: int = param(
        0,
        "SCHED_FIFO priority (1-99, below priority) of the process's other threads once that thread "
        "runs (executor, checks, DDS): one holding the GIL it waits for is then not preempted by the "
        "rest of the machine; 0: leave them SCHED_OTHER",
        read_only=True,
        range=(0, 99),
    )
    switch_interval_ms: float = param(
        0.0,
        "the process's GIL switch interval (0: Python's 5 ms): how long the "
        "thread waits at most for another holding the GIL",
        "ms",
        read_only=True,
        range=(0.0, 100.0),
    )

    freeze_gc: bool = param(
        True,
        "once that thread runs, move every object the process made so far into the garbage collector's "
        "permanent generation (gc.freeze): a full collection then scans only what came since. A full "
        "collection of the rig process's start-up heap takes 34 ms, in whichever thread triggers it, "
        "holding the GIL: the loop stalls (1.1 ms frozen)",
        read_only=True,
    )

    stall_dump_ms: float = param(
        0.0,
        "diagnosis: when the time-critical thread does not come round for this long, every thread's Python "
        "stack goes to stderr (faulthandler; it shows what held the loop, e.g. a publish holding the GIL); "
        "0: off",
        "ms",
        read_only=True,
        range=(0.0, 10000.0),
    )

    def __post_init__(self) -> None:
        parse_cpus(self.cpus)  # ValueError on a bad CPU list, at start

    def apply(self) -> RealtimeResult:
        """Apply to the calling thread (and the process's switch interval, other threads and GC)."""
        res = make_current_thread_realtime(self.priority, parse_cpus(self.cpus), self.switch_interval_ms * 1e-3)
        others = make_other_threads_realtime(self.other_threads_priority)
        frozen = [freeze_start_up_heap()] if self.freeze_gc else []
        return RealtimeResult(res.applied + others.applied + frozen, res.refused + others.refused)


class StallDump:
    """``realtime.stall_dump_ms``: :meth:`kick` once per round of the loop; a round that takes
    longer than ``after_s`` gets every thread's stack on stderr, from faulthandler's own C thread
    (it needs no GIL, so it catches a thread that holds it). ``after_s`` 0: does nothing."""

    def __init__(self, after_s: float):
        self.after_s = float(after_s)

    def kick(self) -> None:
        if self.after_s > 0:
            faulthandler.dump_traceback_later(self.after_s, file=sys.stderr)

    def cancel(self) -> None:
        if self.after_s > 0:
            faulthandler.cancel_dump_traceback_later()


@dataclass(frozen=True)
class RealtimeResult:
    applied: list  # what took effect, e.g. ["SCHED_FIFO 50", "CPUs {1}"]
    refused: list  # what did not, with why

    def summary(self) -> str:
        parts = []
        if self.applied:
            parts.append("real time: " + ", ".join(self.applied))
        if self.refused:
            parts.append("not applied: " + "; ".join(self.refused))
        return "; ".join(parts) or "real time: off (SCHED_OTHER)"

    def lines(self, what: str) -> list[tuple[str, str]]:
        """What a node logs about ``what`` (safe_state_log.log_lines): WARN if anything was
        refused, INFO if something took effect, nothing if nothing was asked."""
        if self.refused:
            return [("warn", f"{what}: {self.summary()}")]
        return [("info", f"{what}: {self.summary()}")] if self.applied else []


def freeze_start_up_heap() -> str:
    """Collect once, then gc.freeze() what is left (the modules, the node, its config): the
    collector's full passes, which hold the GIL for as long as they scan, skip it from then on."""
    gc.collect()
    gc.freeze()
    return f"GC: {gc.get_freeze_count()} start-up objects frozen"


def parse_cpus(text: str) -> set[int]:
    """'' -> empty; '1' / '0,1' / '0-1' -> CPU numbers (ValueError on anything else)."""
    cpus: set[int] = set()
    for part in (p.strip() for p in str(text).split(",") if p.strip()):
        lo, sep, hi = part.partition("-")
        a, b = int(lo), int(hi) if sep else int(lo)
        if a < 0 or b < a:
            raise ValueError(f"bad CPU range {part!r}")
        cpus.update(range(a, b + 1))
    return cpus


def make_current_thread_realtime(
    priority: int = 0, cpus: set[int] | frozenset = frozenset(), switch_interval_s: float = 0.0
) -> RealtimeResult:
    """SCHED_FIFO at ``priority`` (1-99; 0: leave the policy), affinity ``cpus`` (empty: leave it),
    ``sys.setswitchinterval(switch_interval_s)`` (0: leave it) for the calling thread/process."""
    applied, refused = [], []
    if switch_interval_s > 0:
        sys.setswitchinterval(switch_interval_s)
        applied.append(f"GIL switch interval {switch_interval_s * 1e3:g} ms")
    if cpus:
        try:
            os.sched_setaffinity(0, cpus)
            applied.append(f"CPUs {sorted(cpus)}")
        except (OSError, ValueError) as exc:
            refused.append(f"CPU affinity {sorted(cpus)}: {exc}")
    if priority > 0:
        if not hasattr(os, "SCHED_FIFO"):
            refused.append("SCHED_FIFO: not on this OS")
        else:
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(priority)))
                applied.append(f"SCHED_FIFO {int(priority)}")
            except PermissionError as exc:
                refused.append(
                    f"SCHED_FIFO {int(priority)} not permitted ({exc.strerror}): grant CAP_SYS_NICE "
                    "or an rtprio limit (/etc/security/limits.conf: '<user> - rtprio 60')"
                )
            except OSError as exc:
                refused.append(f"SCHED_FIFO {int(priority)}: {exc}")
    return RealtimeResult(applied, refused)


def make_other_threads_realtime(priority: int) -> RealtimeResult:
    """SCHED_FIFO at ``priority`` for every thread of this process still under SCHED_OTHER (the
    executor, the checks, the DDS middleware's threads; Linux: /proc/self/task).

    Why: a loop thread under SCHED_FIFO still waits for the GIL, and a SCHED_OTHER thread of its
    process that holds it can be preempted by any other process on the machine while the loop
    waits (priority inversion). Put below the loop's priority, they only run when the loop
    sleeps or waits for them. Threads started later need another call (it only adds)."""
    if priority <= 0:
        return RealtimeResult([], [])
    if not hasattr(os, "SCHED_FIFO") or not os.path.isdir("/proc/self/task"):
        return RealtimeResult([], ["the other threads under SCHED_FIFO: not on this OS"])
    done, refused = 0, []
    for name in os.listdir("/proc/self/task"):
        tid = int(name)
        try:
            if os.sched_getscheduler(tid) != os.SCHED_OTHER:
                continue
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(int(priority)))
            done += 1
        except ProcessLookupError:
            continue  # ended meanwhile
        except PermissionError as exc:
            return RealtimeResult([], [f"the other threads under SCHED_FIFO {priority} not permitted ({exc.strerror})"])
        except OSError as exc:
            refused.append(f"thread {tid}: {exc}")
    applied = [f"{done} other thread(s) SCHED_FIFO {int(priority)}"] if done else []
    return RealtimeResult(applied, refused)
