"""Process launcher of flexarm graphs: ``flexarm launch <graph>``.

Plain Python (no rclpy, no ``launch``): starts the nodes of a graph config
(see :mod:`flexarm_bringup.graph`) each in a process group of its own, with
DDS confined to loopback in a ROS domain of the run's own; prefixes their
output with the node name and keeps the last lines of each; supervises them
(a crashed node is reported with its exit code and last lines; the death of a
``required`` node stops the graph with a non-zero exit); and stops everything
on Ctrl-C / SIGTERM / ``--duration`` expiry: SIGINT to every group, then
SIGTERM, then SIGKILL after timeouts, so nothing is left running.

Managed nodes (``lifecycle: true``: the drivers and the controller) are driven as a
lifecycle manager drives them: each is configured as soon as it has started (the next
node starts after that); once every node has started and the other ROS nodes are on the
graph (their imports and set-up, the CPU spike of a start, are over), all are activated
in graph order, drivers before the controller; before the stop signal they are
deactivated in reverse order (the controller first, the valve driver into its safe state). The launcher's
own rclpy node for this (:mod:`flexarm_bringup.lifecycle`) runs in the graph's domain
on the same loopback-only DDS settings as the nodes.

Exit codes: 0 clean stop; 1 a required node died or failed to get ready;
2 bad graph/arguments (nothing started).
"""

from __future__ import annotations

import collections
import ctypes
import dataclasses
import os
import random
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import IO, Mapping, Sequence

from flexarm_bringup.dds_shm import clean_stale_segments
from flexarm_bringup.graph import Graph, NodeCommand
from flexarm_node.config_params import repo_root
from flexarm_node.loopback import loopback_env, loopback_profile

_PR_SET_PDEATHSIG = 1
try:  # looked up once here: the child between fork and exec must not dlopen
    _prctl = ctypes.CDLL(None, use_errno=True).prctl if sys.platform.startswith("linux") else None
except (OSError, AttributeError):
    _prctl = None


def _die_with_parent() -> None:  # pragma: no cover - runs in the child between fork and exec
    """Child gets SIGTERM if the launcher itself dies (SIGKILL of the launcher leaves no orphans)."""
    if _prctl is not None:
        _prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)


def _signal_name(code: int | None) -> str:
    if code is None:
        return "running"
    if code < 0:
        try:
            return f"{code} ({signal.Signals(-code).name})"
        except ValueError:
            return str(code)
    return str(code)


def pick_domain_id(explicit: int | None, env: Mapping[str, str]) -> int:
    """--domain, else ROS_DOMAIN_ID of the environment, else a random one in [100, 200]."""
    if explicit is not None:
        value = explicit
    elif env.get("ROS_DOMAIN_ID", "").strip():
        try:
            value = int(env["ROS_DOMAIN_ID"])
        except ValueError:
            raise ValueError(f"ROS_DOMAIN_ID={env['ROS_DOMAIN_ID']!r} is not an integer") from None
    else:
        value = random.SystemRandom().randint(100, 200)
    if not 0 <= value <= 232:  # Fast DDS: port arithmetic overflows beyond 232
        raise ValueError(f"ROS domain id {value} outside 0..232")
    return value


def graph_environment(domain_id: int, base: Mapping[str, str] | None = None) -> dict[str, str]:
    """Environment for the nodes: loopback-only DDS (unless FLEXARM_DDS_NETWORK=1), sources importable."""
    env = dict(os.environ if base is None else base)
    root = repo_root()
    if env.get("FLEXARM_DDS_NETWORK", "0") != "1":
        env = loopback_env(env)
        if loopback_profile() is None and "FASTRTPS_DEFAULT_PROFILES_FILE" not in env:
            print(
                "flexarm launch: warning: config/fastdds_localhost.xml not found; "
                "DDS relies on ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST alone",
                file=sys.stderr,
            )
    env["ROS_DOMAIN_ID"] = str(domain_id)
    paths = [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p]
    if root is not None:
        # Fallback for unbuilt workspaces; an installed (sourced) package earlier on the path wins.
        for src in sorted((root / "ros2_ws" / "src").glob("*/package.xml")):
            if str(src.parent) not in paths:
                paths.append(str(src.parent))
        venv = root / ".venv"
        ament = [p for p in env.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
        if venv.is_dir() and str(venv) not in ament:
            ament.append(str(venv))
            env["AMENT_PREFIX_PATH"] = os.pathsep.join(ament)
    env["PYTHONPATH"] = os.pathsep.join(paths)
    env.setdefault("PYTHONUNBUFFERED", "1")  # line-by-line logs through the pipes
    env.setdefault("RCUTILS_COLORIZED_OUTPUT", "0")
    return env


@dataclasses.dataclass
class _Running:
    command: NodeCommand
    popen: subprocess.Popen | None
    lines: collections.deque
    reader: threading.Thread | None = None
    started_at: float = 0.0
    ready: bool = False
    exit_code: int | None = None
    reported: bool = False
    log_file: IO | None = None
    configured: bool = False
    activated: bool = False


class GraphLauncher:
    """Start, supervise and stop the processes of one resolved graph."""

    def __init__(
        self,
        graph: Graph,
        commands: Sequence[NodeCommand],
        env: Mapping[str, str],
        out: IO | None = None,
        log_lines: int = 50,
        sigint_timeout: float = 10.0,
        sigterm_timeout: float = 5.0,
        log_dir: str | os.PathLike | None = None,
    ):
        self.graph = graph
        self.commands = list(commands)
        self.env = dict(env)
        self.out = out if out is not None else sys.stdout
        self.log_lines = log_lines
        self.sigint_timeout = sigint_timeout
        self.sigterm_timeout = sigterm_timeout
        self.log_dir = Path(log_dir) if log_dir else None
        self.stop_event = threading.Event()
        self.stop_reason = ""
        self.failed = False
        self.running: list[_Running] = []
        self._print_lock = threading.Lock()
        self._width = max((len(c.spec.name) for c in self.commands), default=8)
        self._signals = 0
        self._lifecycle = None  # flexarm_bringup.lifecycle.LifecycleClient, made at the first managed node

    # ------------------------------------------------------------------ output

    def say(self, text: str) -> None:
        self._emit("launch", text)

    def _emit(self, name: str, text: str) -> None:
        with self._print_lock:
            try:
                self.out.write(f"[{name:<{self._width}}] {text}\n")
                self.out.flush()
            except (ValueError, OSError):
                pass  # our stdout went away (closed pipe): keep supervising

    def _reader(self, run: _Running) -> None:
        assert run.popen is not None and run.popen.stdout is not None
        wait_rx = re.compile(run.command.spec.wait_for) if run.command.spec.wait_for else None
        for raw in run.popen.stdout:
            line = raw.rstrip("\n")
            run.lines.append(line)
            if run.log_file is not None:
                try:
                    run.log_file.write(line + "\n")
                    run.log_file.flush()
                except (ValueError, OSError):
                    pass
            if wait_rx is not None and not run.ready and wait_rx.search(line):
                run.ready = True
            self._emit(run.command.spec.name, line)

    # ------------------------------------------------------------------ processes

    def _start(self, command: NodeCommand) -> _Running:
        spec = command.spec
        run = _Running(command=command, popen=None, lines=collections.deque(maxlen=self.log_lines))
        env = {**self.env, **command.env}
        if self.log_dir is not None:
            self.log_dir.mkdir(parents=True, exist_ok=True)
            run.log_file = open(self.log_dir / f"{spec.name}.log", "w", encoding="utf-8")
        try:
            run.popen = subprocess.Popen(
                list(command.argv),
                env=env,
                stdin=subprocess.DEVNULL,
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                start_new_session=True,  # own process group; Ctrl-C reaches it only through us
                preexec_fn=_die_with_parent if _prctl is not None else None,
                text=True,
                errors="replace",
                bufsize=1,
            )
        except OSError as exc:
            run.exit_code = 127
            run.lines.append(f"cannot start {command.argv[0]}: {exc}")
            self.say(f"node '{spec.name}' could not start: {exc}")
            self.running.append(run)
            return run
        run.started_at = time.monotonic()
        run.ready = spec.wait_for is None
        run.reader = threading.Thread(target=self._reader, args=(run,), daemon=True, name=f"log-{spec.name}")
        run.reader.start()
        self.say(f"started '{spec.name}' pid {run.popen.pid} ({command.how}): {' '.join(command.argv)}")
        self.running.append(run)
        return run

    def _check_exits(self) -> None:
        for run in self.running:
            if run.reported:
                continue
            if run.popen is not None:
                code = run.popen.poll()
                if code is None:
                    continue
                run.exit_code = code
                if run.reader is not None:
                    run.reader.join(1.0)  # flush its last lines before the report
            run.reported = True
            spec = run.command.spec
            if self.stop_event.is_set():
                continue  # exits during the stop are summarised later
            tail = "\n".join(f"    {line}" for line in run.lines)
            self.say(
                f"node '{spec.name}' exited with code {_signal_name(run.exit_code)}"
                + (f"; last {len(run.lines)} lines:\n{tail}" if run.lines else " (no output)")
            )
            if spec.required:
                self.failed = True
                self.request_stop(f"required node '{spec.name}' exited with code {_signal_name(run.exit_code)}")

    def _signal_group(self, run: _Running, sig: int) -> None:
        if run.popen is None:
            return
        try:
            os.killpg(run.popen.pid, sig)
        except (ProcessLookupError, PermissionError):
            pass

    def _alive(self) -> list[_Running]:
        return [r for r in self.running if r.popen is not None and r.popen.poll() is None]

    def _wait_all(self, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        signals_at_start = self._signals
        while time.monotonic() < deadline:
            if not self._alive():
                return True
            if self._signals > signals_at_start:
                return False  # another Ctrl-C: escalate now
            time.sleep(0.02)
        return not self._alive()

    # ------------------------------------------------------------------ managed nodes

    def _lifecycle_client(self):
        if self._lifecycle is None:
            from flexarm_bringup.lifecycle import LifecycleClient

            # The launcher's own participant: the graph's domain, on the graph's DDS settings.
            for key in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "FASTRTPS_DEFAULT_PROFILES_FILE", "ROS_STATIC_PEERS"):
                if key in self.env:
                    os.environ[key] = self.env[key]
                else:
                    os.environ.pop(key, None)
            os.environ.pop("ROS_LOCALHOST_ONLY", None)
            self._lifecycle = LifecycleClient("flexarm_launch", domain_id=int(self.env.get("ROS_DOMAIN_ID", "0")))
        return self._lifecycle

    def _transition(self, run: _Running, transition: str) -> bool:
        """One lifecycle transition of a started managed node; on failure say why and stop the
        graph if the node is required. False if it did not happen."""
        spec = run.command.spec
        timeout = max(spec.wait_timeout_s, 30.0)  # the process's start and discovery included

        def cancelled() -> bool:
            return self.stop_event.is_set() or run.popen is None or run.popen.poll() is not None

        ok, what = self._lifecycle_client().change_state(spec.name, transition, timeout=timeout, cancelled=cancelled)
        if not ok and not cancelled():  # a dead node: _check_exits reports it
            msg = f"managed node '{spec.name}': lifecycle {what}"
            if spec.required:
                self.say(msg + "; stopping (required)")
                self.failed = True
                self.request_stop(msg)
            else:
                self.say(msg + "; going on")
        return ok

    def _activate_managed(self) -> None:
        """Activate the configured managed nodes in graph order once the rest of the graph is up."""
        managed = [r for r in self.running if r.configured and not r.activated]
        if not managed:
            return
        others = {
            r.command.spec.name
            for r in self.running
            if r.command.spec.ros and not r.command.spec.lifecycle and r.popen is not None
        }
        client = self._lifecycle_client()
        deadline = time.monotonic() + 60.0
        while not self.stop_event.is_set() and time.monotonic() < deadline:
            self._check_exits()
            alive = {r.command.spec.name for r in self._alive()}
            if others & alive <= set(client.node.get_node_names()):
                break
            time.sleep(0.05)
        for run in managed:
            if self.stop_event.is_set():
                return
            if self._transition(run, "activate"):
                run.activated = True
                self.say(f"node '{run.command.spec.name}' configured and active (lifecycle)")

    def _deactivate_managed(self) -> None:
        """Deactivate the active managed nodes, last started first, before the stop signal."""
        for run in reversed(self.running):
            if not run.activated or run.popen is None or run.popen.poll() is not None:
                continue
            ok, what = self._lifecycle.change_state(
                run.command.spec.name, "deactivate", timeout=3.0, cancelled=lambda: self._signals > 1
            )
            self.say(
                f"node '{run.command.spec.name}' deactivated (lifecycle)"
                if ok
                else f"node '{run.command.spec.name}': lifecycle {what}"
            )

    def stop_all(self) -> None:
        alive = self._alive()
        if alive:
            self.say(f"stopping {len(alive)} node(s): SIGINT")
            for run in reversed(alive):
                self._signal_group(run, signal.SIGINT)
            if not self._wait_all(self.sigint_timeout):
                stubborn = self._alive()
                self.say(
                    "SIGTERM to "
                    + ", ".join(r.command.spec.name for r in stubborn)
                    + f" (still running {self.sigint_timeout:g} s after SIGINT)"
                )
                for run in stubborn:
                    self._signal_group(run, signal.SIGTERM)
                if not self._wait_all(self.sigterm_timeout):
                    stubborn = self._alive()
                    self.say("SIGKILL to " + ", ".join(r.command.spec.name for r in stubborn))
                    for run in stubborn:
                        self._signal_group(run, signal.SIGKILL)
                    for run in stubborn:
                        run.popen.wait(5.0)
        for run in self.running:
            # Whatever the leader left behind in its group (its children) goes too.
            self._signal_group(run, signal.SIGKILL)
            if run.popen is not None:
                try:
                    run.exit_code = run.popen.wait(5.0)
                except subprocess.TimeoutExpired:
                    pass
            if run.reader is not None:
                run.reader.join(2.0)
            if (
                run.popen is not None
                and run.popen.stdout is not None
                and (run.reader is None or not run.reader.is_alive())
            ):
                run.popen.stdout.close()
            if run.log_file is not None:
                run.log_file.close()

    # ------------------------------------------------------------------ control

    def request_stop(self, reason: str) -> None:
        if not self.stop_event.is_set():
            self.stop_reason = reason
            self.stop_event.set()

    def _on_signal(self, signum, _frame) -> None:
        self._signals += 1
        name = signal.Signals(signum).name
        if self._signals == 1:
            self.request_stop(f"{name} received")
        else:
            self._emit("launch", f"{name} again: escalating")

    def run(self, duration: float | None = None) -> int:
        """Start the graph, supervise it until stopped; returns the exit code."""
        installed = []
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
                installed.append((sig, signal.signal(sig, self._on_signal)))
        try:
            return self._run(duration)
        finally:
            for sig, old in installed:
                signal.signal(sig, old)

    def _run(self, duration: float | None) -> int:
        removed = clean_stale_segments()
        if removed:
            # Left by nodes that were killed; one would hang a node's start (dds_shm.py).
            self.say(f"removed {len(removed)} stale Fast DDS shared-memory file(s) from /dev/shm")
        self.say(
            f"graph '{self.graph.name}' ({len(self.commands)} nodes), "
            f"ROS_DOMAIN_ID={self.env.get('ROS_DOMAIN_ID')}, "
            f"discovery {self.env.get('ROS_AUTOMATIC_DISCOVERY_RANGE', 'default')}"
            + (f", for {duration:g} s" if duration is not None else ", Ctrl-C to stop")
        )
        managed = [c.spec.name for c in self.commands if c.spec.lifecycle]
        if managed:
            client = self._lifecycle_client()
            for name in managed:
                client.prepare(name)
        t0 = time.monotonic()
        pending = list(self.commands)
        last_start = t0
        waiting_on: _Running | None = None
        activation_done = False
        try:
            while True:
                self._check_exits()
                if self.stop_event.is_set():
                    break
                now = time.monotonic()
                if pending:
                    if waiting_on is not None and not waiting_on.ready:
                        spec = waiting_on.command.spec
                        if waiting_on.popen is None or waiting_on.popen.poll() is not None:
                            waiting_on.ready = True  # it died; _check_exits reports it (and stops if required)
                        elif now - waiting_on.started_at > spec.wait_timeout_s:
                            msg = (
                                f"node '{spec.name}' printed no line matching /{spec.wait_for}/ "
                                f"within {spec.wait_timeout_s:g} s"
                            )
                            if spec.required:
                                self.say(msg + "; stopping (required)")
                                self.failed = True
                                self.request_stop(msg)
                                continue
                            self.say(msg + "; going on")
                            waiting_on.ready = True
                    elif now - last_start >= pending[0].spec.delay_s:
                        waiting_on = self._start(pending.pop(0))
                        last_start = time.monotonic()
                        if waiting_on.command.spec.lifecycle and waiting_on.popen is not None:
                            waiting_on.configured = self._transition(waiting_on, "configure")
                            last_start = time.monotonic()
                        continue  # a failed start is reported at once
                elif not activation_done:
                    self._activate_managed()
                    activation_done = True
                if duration is not None and now - t0 >= duration:
                    self.request_stop(f"--duration {duration:g} s elapsed")
                    continue
                self.stop_event.wait(0.02)
        finally:
            self.say(f"stop: {self.stop_reason or 'launcher exiting'}")
            if self._lifecycle is not None:
                try:
                    self._deactivate_managed()
                finally:
                    self._lifecycle.close()
                    self._lifecycle = None
            self.stop_all()
        self._summary()
        # Exit 1 only for what stopped the graph (a required node, a failed start): an
        # optional node's code, or a node the stop had to force, is said in the summary.
        return 1 if self.failed else 0

    def _summary(self) -> list[str]:
        """Say how each node ended; return the nodes that exited non-zero."""
        bad = []
        for run in self.running:
            spec = run.command.spec
            pid = run.popen.pid if run.popen is not None else "-"
            self.say(
                f"  {spec.name:<{self._width}} pid {pid}: exit {_signal_name(run.exit_code)}"
                + ("  [required]" if spec.required else "")
            )
            if run.exit_code not in (0, None):
                bad.append(f"{spec.name} ({_signal_name(run.exit_code)})")
        if self.failed:
            self.say("graph failed: " + self.stop_reason)
        elif bad:
            # e.g. the recorder's 3: messages dropped or lost (its last lines say how many).
            self.say(f"graph stopped, but {len(bad)} node(s) exited non-zero: {', '.join(bad)}")
        else:
            self.say("graph stopped cleanly")
        return bad
