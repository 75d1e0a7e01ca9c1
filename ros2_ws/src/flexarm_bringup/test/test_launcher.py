"""The process launcher with tiny dummy processes: crash reports, clean stops, no orphans.

Every test runs real processes through :class:`GraphLauncher` (or the
``flexarm launch`` CLI in a subprocess) and checks /proc afterwards: no
process a test started may survive it.
"""

from __future__ import annotations

import io
import os
import re
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest
import yaml

from flexarm_bringup import graph as g
from flexarm_bringup.launcher import GraphLauncher, graph_environment, pick_domain_id

DUMMY = textwrap.dedent(r"""
    import os, signal, subprocess, sys, time
    mode = sys.argv[1] if len(sys.argv) > 1 else "run"
    if mode in ("ignore_int", "ignore_all"):
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    if mode == "ignore_all":
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
    if mode not in ("ignore_int", "ignore_all"):
        # A SIGINT right after the pid line must still end in "bye" (KeyboardInterrupt
        # could otherwise land before the try below: a race seen in CI).
        def _bye(*_):
            print("bye", flush=True)
            sys.exit(0)
        signal.signal(signal.SIGINT, _bye)
    # Printed once the signal dispositions are set: tests stop the graph only after this line.
    print(f"pid {os.getpid()} pgid {os.getpgid(0)}", flush=True)
    if mode == "crash":
        for i in range(80):
            print(f"work line {i}", flush=True)
        print("fatal: simulated failure", flush=True)
        time.sleep(0.3)
        sys.exit(3)
    if mode == "grandchild":
        child = subprocess.Popen([sys.executable, "-c",
            "import signal, time; signal.signal(signal.SIGINT, signal.SIG_IGN); "
            "signal.signal(signal.SIGTERM, signal.SIG_IGN); time.sleep(60)"])
        print(f"grandchild {child.pid}", flush=True)
    if mode == "slow_ready":
        time.sleep(0.8)
        print("ready now", flush=True)
    if mode == "env":
        for key in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_DOMAIN_ID", "FASTRTPS_DEFAULT_PROFILES_FILE", "EXTRA"):
            print(f"env {key}={os.environ.get(key)}", flush=True)
        print("argv " + " ".join(sys.argv[2:]), flush=True)
    while True:  # until a signal: _bye, SIGTERM or SIGKILL
        time.sleep(0.05)
""")


@pytest.fixture
def dummy(tmp_path) -> Path:
    path = tmp_path / "dummy.py"
    path.write_text(DUMMY)
    return path


def dummy_node(dummy: Path, name: str, mode: str | None = None, **fields) -> dict:
    """A graph node that runs the dummy in ``mode`` (None: until stopped); ``fields``: its other graph keys."""
    return {"name": name, "command": ["{python}", str(dummy), *([mode] if mode else [])], **fields}


def write_graph(tmp_path: Path, nodes: list[dict], name: str = "test_graph", **top) -> Path:
    """A graph file of ``nodes``; ``top``: other top-level keys (global_parameters)."""
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump({**top, "nodes": nodes}, sort_keys=False))
    return path


class _Out(io.StringIO):
    """Launcher output that can be waited on (thread-safe enough: the launcher writes under a lock)."""

    def __init__(self):
        super().__init__()
        self.changed = threading.Condition()

    def write(self, s):
        with self.changed:
            n = super().write(s)
            self.changed.notify_all()
        return n

    def wait_for(self, patterns, timeout):
        deadline = time.monotonic() + timeout
        with self.changed:
            while not all(re.search(p, self.getvalue(), re.M) for p in patterns):
                if time.monotonic() > deadline:
                    return False
                self.changed.wait(0.1)
        return True


def run_graph(path: Path, stop_after=None, duration: float = 60.0, sets=None, **kwargs):
    """Run a graph; with ``stop_after`` (regexes), request the stop once all of them were printed.

    Stopping on output instead of on a fixed time keeps the tests independent of machine load.
    """
    graph = g.load_graph(str(path))
    env = graph_environment(pick_domain_id(150, {}))
    commands = g.resolve_graph(graph, env, g.parse_set(sets or [], graph))
    out = _Out()
    launcher = GraphLauncher(graph, commands, env, out=out, **kwargs)
    if stop_after:

        def stopper():
            if out.wait_for(stop_after, timeout=duration):
                launcher.request_stop("test: expected output seen")

        threading.Thread(target=stopper, daemon=True).start()
    rc = launcher.run(duration=duration)
    return rc, out.getvalue(), launcher


def pid_line(name: str) -> str:
    return rf"^\[{name} *\] pid \d+ pgid"


def pids_in(text: str, key: str = "pid") -> list[int]:
    """Pids the dummies printed themselves (``pid N pgid M`` / ``grandchild N``)."""
    pattern = r"\] pid (\d+) pgid" if key == "pid" else rf"\b{key} (\d+)"
    return sorted({int(m) for m in re.findall(pattern, text)})


def is_alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError, IndexError):
        return False
    return state not in ("Z", "X")


def assert_all_gone(pids, timeout: float = 3.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and any(is_alive(p) for p in pids):
        time.sleep(0.05)
    alive = [p for p in pids if is_alive(p)]
    for p in alive:  # do not leave them behind even when failing
        try:
            os.kill(p, signal.SIGKILL)
        except ProcessLookupError:
            pass
    assert not alive, f"processes still running after the launcher stopped: {alive}"


def test_duration_stops_every_node_cleanly_and_prefixes_output(tmp_path, dummy):
    path = write_graph(tmp_path, [dummy_node(dummy, "alpha"), dummy_node(dummy, "beta_node")])
    rc, out, launcher = run_graph(path, stop_after=[pid_line("alpha"), pid_line("beta_node")])
    assert rc == 0, out
    assert re.search(r"^\[alpha    \] pid \d+", out, re.M), out
    assert re.search(r"^\[beta_node\] bye$", out, re.M), out
    assert [r.exit_code for r in launcher.running] == [0, 0]
    assert "graph stopped cleanly" in out
    pids = pids_in(out)
    assert len(pids) == 2
    assert_all_gone(pids)


def test_each_node_gets_its_own_process_group(tmp_path, dummy):
    path = write_graph(tmp_path, [dummy_node(dummy, "one"), dummy_node(dummy, "two")])
    rc, out, _ = run_graph(path, stop_after=[pid_line("one"), pid_line("two")])
    assert rc == 0
    pairs = [(int(a), int(b)) for a, b in re.findall(r"pid (\d+) pgid (\d+)", out)]
    assert len(pairs) == 2 and all(pid == pgid for pid, pgid in pairs), out
    assert os.getpgid(0) not in {pgid for _, pgid in pairs}


def test_optional_node_crash_is_reported_and_graph_goes_on(tmp_path, dummy):
    path = write_graph(tmp_path, [dummy_node(dummy, "steady"), dummy_node(dummy, "flaky", "crash", required=False)])
    rc, out, launcher = run_graph(path, stop_after=[r"node 'flaky' exited", pid_line("steady")], log_lines=10)
    assert rc == 0, out
    report = re.search(r"node 'flaky' exited with code 3; last 10 lines:\n((?:    .*\n){10})", out)
    assert report, out
    assert "fatal: simulated failure" in report.group(1)
    assert "work line 0" not in report.group(1)  # only the last N lines are kept
    steady = launcher.running[0]
    assert steady.exit_code == 0 and "stop: test: expected output seen" in out
    assert "graph stopped, but 1 node(s) exited non-zero: flaky (3)" in out and "stopped cleanly" not in out
    assert_all_gone(pids_in(out))


def test_required_node_death_stops_graph_with_nonzero_exit(tmp_path, dummy):
    path = write_graph(
        tmp_path, [dummy_node(dummy, "watcher", wait_for="pid"), dummy_node(dummy, "vital", "crash", required=True)]
    )
    rc, out, launcher = run_graph(path, duration=120.0)
    assert rc == 1, out
    assert "--duration" not in out  # stopped by the crash
    assert "graph failed: required node 'vital' exited with code 3" in out
    assert launcher.running[0].exit_code == 0  # the other node was stopped with SIGINT
    assert_all_gone(pids_in(out))


def test_escalates_to_sigterm_and_sigkill(tmp_path, dummy):
    path = write_graph(
        tmp_path, [dummy_node(dummy, "deaf_int", "ignore_int"), dummy_node(dummy, "deaf_all", "ignore_all")]
    )
    rc, out, launcher = run_graph(
        path, stop_after=[pid_line("deaf_int"), pid_line("deaf_all")], sigint_timeout=0.5, sigterm_timeout=0.5
    )
    assert rc == 0, out
    assert "SIGTERM to deaf_all, deaf_int" in out or "SIGTERM to deaf_int, deaf_all" in out, out
    assert "SIGKILL to deaf_all" in out, out
    codes = {r.command.spec.name: r.exit_code for r in launcher.running}
    assert codes == {"deaf_int": -signal.SIGTERM, "deaf_all": -signal.SIGKILL}
    assert "graph stopped, but 2 node(s) exited non-zero" in out and "-9 (SIGKILL)" in out, out
    assert_all_gone(pids_in(out))


def test_grandchildren_are_not_left_behind(tmp_path, dummy):
    path = write_graph(tmp_path, [dummy_node(dummy, "parent", "grandchild")])
    rc, out, _ = run_graph(path, stop_after=[r"\] grandchild \d+"], sigint_timeout=0.5, sigterm_timeout=0.5)
    assert rc == 0, out
    grandchildren = pids_in(out, "grandchild")
    assert len(grandchildren) == 1, out
    assert_all_gone(pids_in(out) + grandchildren)


def test_wait_for_orders_the_start(tmp_path, dummy):
    path = write_graph(
        tmp_path,
        [
            dummy_node(dummy, "server", "slow_ready", wait_for="ready now", wait_timeout_s=5),
            dummy_node(dummy, "client"),
        ],
    )
    rc, out, _ = run_graph(path, stop_after=[pid_line("client")])
    assert rc == 0, out
    assert out.index("ready now") < out.index("started 'client'"), out


def test_wait_for_timeout_of_required_node_fails(tmp_path, dummy):
    path = write_graph(
        tmp_path,
        [dummy_node(dummy, "mute", wait_for="never printed", wait_timeout_s=0.5), dummy_node(dummy, "never_started")],
    )
    rc, out, _ = run_graph(path)
    assert rc == 1, out
    assert "printed no line matching /never printed/ within 0.5 s" in out
    assert "started 'never_started'" not in out
    assert_all_gone(pids_in(out))


def test_unstartable_command_is_a_crash(tmp_path):
    path = write_graph(tmp_path, [{"name": "ghost", "command": ["/nonexistent/binary"], "required": True}])
    rc, out, launcher = run_graph(path)
    assert rc == 1
    assert launcher.running[0].exit_code == 127
    assert "could not start" in out


def test_ros_environment_set_and_ros_args(tmp_path, dummy):
    path = write_graph(
        tmp_path,
        [
            dummy_node(
                dummy,
                "probe",
                "env",
                ros=True,
                overrides={"rate_hz": 100.0, "mode": "true"},
                remaps={"/joint_states": "/sim/joint_states"},
                env={"EXTRA": "42"},
            )
        ],
        global_parameters={"use_sim_time": False},
    )
    rc, out, _ = run_graph(path, stop_after=[r"\] argv "], sets=["probe.rate_hz=250", "probe.label=arm one"])
    assert rc == 0, out
    assert "env ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST" in out
    assert "env ROS_DOMAIN_ID=150" in out
    assert re.search(r"env FASTRTPS_DEFAULT_PROFILES_FILE=\S+/config/fastdds_localhost\.xml", out), out
    assert "env EXTRA=42" in out
    argv = re.search(r"argv (.*)", out).group(1)
    assert (
        "--ros-args -r __node:=probe -p use_sim_time:=false -p rate_hz:=250 -p mode:='true' "
        "-p label:=arm one -r /joint_states:=/sim/joint_states"
    ) in argv


def _cli(args, **kwargs):
    return subprocess.Popen(
        [sys.executable, "-m", "flexarm_tools.cli", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
        **kwargs,
    )


def test_cli_stops_cleanly_on_sigterm(tmp_path, dummy):
    path = write_graph(tmp_path, [dummy_node(dummy, "a"), dummy_node(dummy, "b", "grandchild")])
    proc = _cli(["launch", str(path), "--domain", "170", "--sigint-timeout", "1", "--sigterm-timeout", "1"])
    try:
        lines = []
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and not any("grandchild" in ln for ln in lines):
            lines.append(proc.stdout.readline())
        proc.send_signal(signal.SIGTERM)
        rest, _ = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    out = "".join(lines) + rest
    assert proc.returncode == 0, out
    assert "stop: SIGTERM received" in out
    assert "ROS_DOMAIN_ID=170" in out
    assert_all_gone(pids_in(out) + pids_in(out, "grandchild"))


def test_children_die_with_a_killed_launcher(tmp_path, dummy):
    path = write_graph(tmp_path, [dummy_node(dummy, "orphan_candidate")])
    proc = _cli(["launch", str(path)])
    try:
        line = ""
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and " pgid " not in line:
            line = proc.stdout.readline()
        child = pids_in(line)
        assert child, line
        os.kill(proc.pid, signal.SIGKILL)  # no chance to clean up: PR_SET_PDEATHSIG must
        proc.wait(10)
        assert_all_gone(child)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        proc.stdout.close()


def test_cli_bad_graph_exits_2_without_starting(tmp_path):
    path = write_graph(tmp_path, [{"name": "bad-name", "command": ["x"]}])
    proc = _cli(["launch", str(path)])
    out, _ = proc.communicate(timeout=20)
    assert proc.returncode == 2
    assert "not a valid ROS node name" in out
    proc = _cli(["launch", "no_such_graph"])
    out, _ = proc.communicate(timeout=20)
    assert proc.returncode == 2 and "unknown graph 'no_such_graph'" in out and "sim_full" in out


def test_cli_set_unknown_node_is_refused(tmp_path, dummy):
    path = write_graph(tmp_path, [dummy_node(dummy, "a")])
    proc = _cli(["launch", str(path), "--set", "zzz.rate=1"])
    out, _ = proc.communicate(timeout=20)
    assert proc.returncode == 2 and "no node 'zzz'" in out
