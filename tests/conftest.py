"""Shared fixtures for flexarm's cross-package integration tests (``tests/``).

Every process a test starts talks DDS on loopback only, in a ROS domain of
the test session's own, so parallel runs on one machine never cross-talk.

Fixtures
--------
``ros_env`` (session)
    ``dict`` environment for child processes: the current environment plus
    ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``,
    ``FASTRTPS_DEFAULT_PROFILES_FILE=config/fastdds_localhost.xml``, a random
    ``ROS_DOMAIN_ID`` in [100, 200] drawn once per session (override with
    ``FLEXARM_TEST_DOMAIN_ID``), ``PYTHONPATH`` with the package sources
    first, ``AMENT_PREFIX_PATH`` with the workspace install (if built) and the
    venv, and ``PYTHONUNBUFFERED=1`` so logs arrive line by line.
    The same variables are also set in the pytest process itself at start-up,
    so an rclpy context created inside a test is just as confined.

``ros_domain_id`` (session)
    The ``int`` domain id of ``ros_env``.

``processes`` (function)
    A :class:`ProcessGroup`: ``processes.start_module("flexarm_sim.plant_node",
    ros_args=["-p", "rate_hz:=500.0"], name="plant")`` starts
    ``python -m flexarm_sim.plant_node --ros-args -r __node:=plant -p ...`` in
    a process group of its own with ``ros_env``; ``processes.start([...argv])``
    starts any command; ``env={...}`` adds to ``ros_env`` (a ``None`` value
    removes a variable).  Each returns a :class:`ManagedProcess` with
    ``wait_for_line(regex, timeout)``, ``output()``, ``lines``, ``poll()``,
    ``stop()`` and ``returncode``.  At teardown every started group gets
    SIGINT, then SIGTERM, then SIGKILL (after timeouts), even when the test
    failed, and the last log lines of each process are printed (pytest shows
    them with the failure).

``ros_node`` (function)
    Factory for an in-test rclpy node in a fresh ``rclpy.Context`` on the
    session domain: ``node = ros_node("probe")``; spin it with
    ``ros_node.spin_until(lambda: cond, timeout=5.0)`` or
    ``ros_node.spin_for(seconds)``.  Contexts are shut down at teardown.

Helpers (importable as ``from conftest import ...`` from tests in ``tests/``):
``REPO_ROOT``, ``ProcessGroup``, ``ManagedProcess``, ``flexarm_ros_env``,
``udp_sockets_of(pid)``.
"""

from __future__ import annotations

import collections
import os
import random
import re
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Callable, Iterable, Mapping, Sequence

import pytest

REPO_ROOT = Path(__file__).resolve().parent.parent
WS_SRC = REPO_ROOT / "ros2_ws" / "src"
WS_INSTALL = REPO_ROOT / "ros2_ws" / "install"
FASTDDS_PROFILE = REPO_ROOT / "config" / "fastdds_localhost.xml"

for _p in sorted(str(p) for p in WS_SRC.glob("*") if (p / "package.xml").is_file()):
    if _p not in sys.path:
        sys.path.insert(0, _p)

from flexarm_node.loopback import confine_this_process, loopback_env  # noqa: E402 - needs the paths above

# Time allowed for each escalation step when stopping a process group.
SIGINT_GRACE_S = 5.0
SIGTERM_GRACE_S = 3.0


def _session_domain_id() -> int:
    forced = os.environ.get("FLEXARM_TEST_DOMAIN_ID")
    if forced:
        value = int(forced)
        if not 0 <= value <= 232:
            raise ValueError(f"FLEXARM_TEST_DOMAIN_ID={forced} outside the valid DDS range 0..232")
        return value
    return random.SystemRandom().randint(100, 200)


def _prepend_paths(existing: str | None, paths: Iterable[str]) -> str:
    out: list[str] = []
    for p in list(paths) + (existing.split(os.pathsep) if existing else []):
        if p and p not in out:
            out.append(p)
    return os.pathsep.join(out)


def flexarm_ros_env(domain_id: int, base: Mapping[str, str] | None = None) -> dict[str, str]:
    """Environment for a child process that confines DDS to loopback in ``domain_id``.

    Mirrors ``scripts/env.sh`` (kept in Python so tests need no shell).
    """
    env = dict(os.environ if base is None else base)
    sources = sorted(str(p) for p in WS_SRC.iterdir() if (p / "package.xml").is_file()) if WS_SRC.is_dir() else []
    env["PYTHONPATH"] = _prepend_paths(env.get("PYTHONPATH"), sources)
    prefixes: list[str] = []
    if WS_INSTALL.is_dir():
        prefixes = sorted(str(p) for p in WS_INSTALL.iterdir() if (p / "share").is_dir())
    venv = REPO_ROOT / ".venv"
    existing = env.get("AMENT_PREFIX_PATH")
    ament = _prepend_paths(existing, prefixes)
    # The pip ROS wheels install type support into the venv prefix: keep it last.
    venv_prefix = str(venv) if venv.is_dir() else sys.prefix
    if venv_prefix not in ament.split(os.pathsep):
        ament = ament + os.pathsep + venv_prefix if ament else venv_prefix
    env["AMENT_PREFIX_PATH"] = ament
    env = loopback_env(env, domain_id)
    env.pop("ROS_STATIC_PEERS", None)
    env["PYTHONUNBUFFERED"] = "1"
    env["FLEXARM_ROOT"] = str(REPO_ROOT)
    return env


_DOMAIN_ID = _session_domain_id()
# Confine the pytest process itself, before any test imports rclpy.
confine_this_process(_DOMAIN_ID)
os.environ["AMENT_PREFIX_PATH"] = flexarm_ros_env(_DOMAIN_ID)["AMENT_PREFIX_PATH"]


def pytest_report_header(config):
    return f"flexarm: ROS_DOMAIN_ID={_DOMAIN_ID}, DDS profile {FASTDDS_PROFILE}"


@pytest.fixture(scope="session")
def ros_domain_id() -> int:
    return _DOMAIN_ID


@pytest.fixture(scope="session")
def ros_env(ros_domain_id) -> dict[str, str]:
    return flexarm_ros_env(ros_domain_id)


# --------------------------------------------------------------------------- processes


class ManagedProcess:
    """A child process in its own process group, with its output collected line by line."""

    def __init__(
        self,
        argv: Sequence[str],
        name: str,
        env: Mapping[str, str],
        cwd: str | os.PathLike | None = None,
        keep_lines: int = 2000,
    ):
        self.name = name
        self.argv = list(argv)
        self.lines: collections.deque[str] = collections.deque(maxlen=keep_lines)
        self._cond = threading.Condition()
        self._popen = subprocess.Popen(
            self.argv,
            env=dict(env),
            cwd=str(cwd or REPO_ROOT),
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            start_new_session=True,  # own session and process group: killpg reaches its children
            text=True,
            errors="replace",
            bufsize=1,
        )
        self.pid = self._popen.pid
        self._reader = threading.Thread(target=self._read, name=f"reader-{name}", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self._popen.stdout is not None
        for line in self._popen.stdout:
            with self._cond:
                self.lines.append(line.rstrip("\n"))
                self._cond.notify_all()
        with self._cond:
            self._cond.notify_all()

    @property
    def returncode(self) -> int | None:
        return self._popen.poll()

    def poll(self) -> int | None:
        return self._popen.poll()

    def output(self) -> str:
        with self._cond:
            return "\n".join(self.lines)

    def wait_for_line(self, pattern: str, timeout: float = 10.0) -> re.Match:
        """Block until a line matches ``pattern`` (regex); raise with the log on timeout or exit."""
        rx = re.compile(pattern)
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                for line in self.lines:
                    m = rx.search(line)
                    if m:
                        return m
                if self._popen.poll() is not None and not self._reader.is_alive():
                    raise AssertionError(
                        f"{self.name} exited with {self._popen.returncode} before printing "
                        f"/{pattern}/; last output:\n{self.tail()}"
                    )
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise AssertionError(
                        f"{self.name}: no line matching /{pattern}/ within {timeout} s; last output:\n{self.tail()}"
                    )
                self._cond.wait(min(remaining, 0.2))

    def wait(self, timeout: float) -> int:
        return self._popen.wait(timeout)

    def tail(self, n: int = 40) -> str:
        with self._cond:
            return "\n".join(list(self.lines)[-n:])

    def send_signal(self, sig: int) -> None:
        try:
            os.killpg(self.pid, sig)
        except ProcessLookupError:
            pass

    def stop(self, sigint_grace: float = SIGINT_GRACE_S, sigterm_grace: float = SIGTERM_GRACE_S) -> int:
        """SIGINT, then SIGTERM, then SIGKILL to the whole group; returns the exit code."""
        for sig, grace in ((signal.SIGINT, sigint_grace), (signal.SIGTERM, sigterm_grace)):
            if self._popen.poll() is not None:
                break
            self.send_signal(sig)
            try:
                self._popen.wait(grace)
            except subprocess.TimeoutExpired:
                continue
        if self._popen.poll() is None:
            self.send_signal(signal.SIGKILL)
            self._popen.wait(5.0)
        # Children that outlived the leader still belong to the group: reap them too.
        self.send_signal(signal.SIGKILL)
        self._reader.join(2.0)
        if self._popen.stdout is not None and not self._reader.is_alive():
            self._popen.stdout.close()
        return self._popen.returncode


class ProcessGroup:
    """Starts processes for one test and always stops them (see module docstring)."""

    def __init__(self, env: Mapping[str, str]):
        self.env = dict(env)
        self.procs: list[ManagedProcess] = []

    def start(
        self,
        argv: Sequence[str],
        name: str | None = None,
        env: Mapping[str, str] | None = None,
        cwd: str | os.PathLike | None = None,
    ) -> ManagedProcess:
        merged = dict(self.env)
        for key, value in (env or {}).items():
            if value is None:
                merged.pop(key, None)  # None removes a variable from the environment
            else:
                merged[key] = value
        proc = ManagedProcess(argv, name or Path(argv[0]).name, merged, cwd=cwd)
        self.procs.append(proc)
        return proc

    def start_module(
        self,
        module: str,
        args: Sequence[str] = (),
        ros_args: Sequence[str] = (),
        name: str | None = None,
        env: Mapping[str, str] | None = None,
    ) -> ManagedProcess:
        """``python -m module args --ros-args [-r __node:=name] ros_args``."""
        argv = [sys.executable, "-m", module, *args]
        extra = (["-r", f"__node:={name}"] if name else []) + list(ros_args)
        if extra:
            argv += ["--ros-args", *extra]
        return self.start(argv, name=name or module.rsplit(".", 1)[-1], env=env)

    def stop_all(self) -> None:
        for proc in reversed(self.procs):
            proc.stop()


@pytest.fixture
def processes(ros_env):
    group = ProcessGroup(ros_env)
    try:
        yield group
    finally:
        group.stop_all()
        for proc in group.procs:
            sys.stderr.write(f"----- {proc.name} (pid {proc.pid}, exit {proc.returncode}) last output -----\n")
            sys.stderr.write(proc.tail(60) + "\n")


# --------------------------------------------------------------------------- in-test rclpy


class _RosNodeFactory:
    def __init__(self, domain_id: int):
        self.domain_id = domain_id
        self._items: list[tuple] = []

    def __call__(self, name: str, **node_kwargs):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        context = rclpy.Context()
        rclpy.init(context=context, domain_id=self.domain_id)
        node = rclpy.create_node(name, context=context, **node_kwargs)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        self._items.append((context, node, executor))
        return node

    def spin_for(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            for _, _, executor in self._items:
                executor.spin_once(timeout_sec=0.01)

    def spin_until(self, predicate: Callable[[], bool], timeout: float = 10.0) -> bool:
        """Spin every node until ``predicate()`` is true; False on timeout."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate():
                return True
            for _, _, executor in self._items:
                executor.spin_once(timeout_sec=0.01)
        return bool(predicate())

    def close(self) -> None:
        for context, node, executor in reversed(self._items):
            try:
                executor.shutdown(timeout_sec=1.0)
                node.destroy_node()
            finally:
                if context.ok():
                    context.try_shutdown()
        self._items.clear()


@pytest.fixture
def ros_node(ros_domain_id):
    factory = _RosNodeFactory(ros_domain_id)
    try:
        yield factory
    finally:
        factory.close()


# --------------------------------------------------------------------------- sockets


def _socket_inodes(pid: int) -> set[str]:
    inodes = set()
    fd_dir = Path(f"/proc/{pid}/fd")
    for fd in fd_dir.iterdir():
        try:
            target = os.readlink(fd)
        except OSError:
            continue  # fd closed meanwhile
        if target.startswith("socket:["):
            inodes.add(target[len("socket:[") : -1])
    return inodes


def _decode_addr(hex_addr: str) -> str:
    # /proc/net/udp stores addresses in host byte order (little-endian on x86).
    raw = bytes.fromhex(hex_addr)
    if len(raw) == 4:
        return socket.inet_ntop(socket.AF_INET, struct.pack("<I", int(hex_addr, 16)))
    words = struct.unpack(">4I", raw)
    return socket.inet_ntop(socket.AF_INET6, struct.pack("<4I", *words))


def udp_sockets_of(pid: int) -> list[tuple[str, str, int]]:
    """UDP sockets owned by ``pid``: ``[(family, local_address, local_port)]``, from /proc (no ss)."""
    inodes = _socket_inodes(pid)
    found = []
    for family, table in (("udp", f"/proc/{pid}/net/udp"), ("udp6", f"/proc/{pid}/net/udp6")):
        try:
            rows = Path(table).read_text().splitlines()[1:]
        except FileNotFoundError:
            continue
        for row in rows:
            fields = row.split()
            if len(fields) > 9 and fields[9] in inodes:
                addr, port = fields[1].split(":")
                found.append((family, _decode_addr(addr), int(port, 16)))
    return sorted(found)
