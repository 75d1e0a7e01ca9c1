"""pytest plugin of the whole suite (pytest.ini loads it for tests/ and the package tests).

* Before the session and before each test, Fast DDS shared-memory files that no live
  process uses are removed (flexarm_bringup.dds_shm: a node killed while starting leaves
  one that hangs the next participant inside rclpy.create_node).
* SIGTERM ends the session as Ctrl-C does (fixtures torn down, no orphaned graphs).
* A hard deadline per test: pytest-timeout's signal method cannot interrupt a thread
  stuck in C++ (rcl, Fast DDS). At the test's timeout plus a grace period, faulthandler's
  own watchdog thread prints every thread's stack and ends the process, so a hung test
  fails the run instead of holding it until CI's own limit.
"""

from __future__ import annotations

import faulthandler
import os
import signal

import pytest

GRACE_S = 120.0  # beyond pytest-timeout's limit: its own (signal) failure comes first
# The real stderr, taken at import (before pytest's capture swaps fd 2 for a file that
# an _exit would lose).
_STDERR = os.fdopen(os.dup(2), "w", buffering=1)


_removed = {"files": 0, "tests": 0}


def _clean() -> int:
    try:
        from flexarm_bringup.dds_shm import clean_stale_segments
    except ImportError:  # not built yet: nothing of ours has run either
        return 0
    n = len(clean_stale_segments())
    if n:
        _removed["files"] += n
        _removed["tests"] += 1
    return n


def _sigterm_as_interrupt(signum, frame):
    # SIGTERM (run_tests.sh's phase limit, a CI runner stopping) ends the run as Ctrl-C does:
    # fixtures are torn down, so the graphs the tests started do not outlive it.
    raise KeyboardInterrupt(f"signal {signal.Signals(signum).name}")


def pytest_sessionstart(session):
    if signal.getsignal(signal.SIGTERM) in (signal.SIG_DFL, None):
        signal.signal(signal.SIGTERM, _sigterm_as_interrupt)
    n = _clean()
    if n:
        _STDERR.write(f"[pytest_guard] removed {n} stale Fast DDS shm file(s) before the session\n")


def pytest_terminal_summary(terminalreporter):
    if _removed["files"]:
        terminalreporter.write_line(
            f"[pytest_guard] removed {_removed['files']} stale Fast DDS shm file(s), before {_removed['tests']} test(s)"
        )


def _timeout_of(item) -> float:
    marker = item.get_closest_marker("timeout")
    if marker is not None and marker.args:
        return float(marker.args[0])
    try:
        return float(item.config.getini("timeout") or 0.0)
    except (ValueError, KeyError):
        return 0.0


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    _clean()
    limit = _timeout_of(item)
    if limit > 0:
        # exit=True: the C watchdog dumps the stacks and calls _exit(1).
        faulthandler.dump_traceback_later(limit + GRACE_S, exit=True, file=_STDERR)
    try:
        yield
    finally:
        if limit > 0:
            faulthandler.cancel_dump_traceback_later()


def pytest_unconfigure(config):
    faulthandler.cancel_dump_traceback_later()
    _STDERR.close()
