"""The valve driver's command logic, ROS-free: commands in, valve / torque frames out, a watchdog.

``mode`` says which command the actuator takes: ``hydraulic`` forwards the spool command in
[-1, 1] (/valve_command) as the valve frame; ``torque`` forwards the hub torque [N m]
(/torque_command: name ``[joint_name]``, exactly one effort) as the torque frame of the
simulator's ideal-torque drive (the paper's setting). Each command is sent the moment it
arrives. A torque command that names another joint or has not exactly one effort value is
refused (``malformed_commands``, ``last_malformed_command``) and counts as no command: the
watchdog goes safe on its timeout.

Safe state (spool 0 with enable off: the 4WRPEH's centred, closed spool holds the cylinder;
torque 0 with the drive disabled) whenever

* no fresh command arrived within ``command_timeout`` (watchdog),
* the e-stop is pressed, by anyone (latched: released only after the configured e-stop
  source (``sources.e_stop``) released it *and* it was acknowledged; then a fresh command is
  needed),
* a command is not finite (until the next finite one),
* the bus is down, or the node is not active (lifecycle).

While safe, each watchdog tick sends a disabled frame so the device sees an explicit safe
command, not just silence. Commands beyond range are clipped to it and counted.

Single source (issue 12): commands are taken only from the configured controller's stream,
followed by its DDS publication sequence numbers (flexarm_driver.plausibility.StreamGate);
another writer's commands are dropped and counted (``ignored_commands``); two streams whose
numbers interleave cannot be told apart: safe state.

Two ports, given by the node: ``send(can_id, data) -> bool`` puts a frame on the bus (False:
not sent), and ``sources`` (:class:`Sources`) is the graph's view of who publishes.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Callable, Protocol

from flexarm_node.config_params import param
from flexarm_node.safe_state_log import SafeStateLog

from .plausibility import StreamGate
from .wire import WireConfig, encode_torque, encode_valve

E_STOP_TOPIC = "/e_stop"


def _sources(name: str, default: list, description: str):
    return param(description=description, default_factory=lambda: list(default), name=name, read_only=True)


@dataclass(frozen=True)
class ValveOutputConfig:
    """The command path's settings (command_timeout and max_torque may change at run time)."""

    mode: str = param(
        "torque",
        "which command drives the actuator: hydraulic (/valve_command) or "
        "torque (/torque_command); must match the plant's actuator",
        choices=("hydraulic", "torque"),
        read_only=True,
    )
    command_timeout: float = param(0.020, "no fresh command for this long -> safe state", "s", range=(1e-3, 10.0))
    max_torque: float = param(5000.0, "|torque command| clip", "N m", range=(1.0, 1e5))
    joint_name: str = param(
        "theta", "joint a /torque_command must name (name == [joint_name], one effort)", read_only=True
    )
    sources_command: list = _sources(
        "sources.command",
        ["pde_controller", "pid_controller"],
        "node names allowed to publish the command topic (one publisher at a time)",
    )
    sources_e_stop: list = _sources(
        "sources.e_stop", ["e_stop"], "node names whose /e_stop false may release the e-stop"
    )
    sequence_window: int = param(
        200,
        "publication sequence numbers a command may run ahead of the last (lost messages)",
        name="sources.sequence_window",
        range=(1, 100000),
        read_only=True,
    )

    def __post_init__(self) -> None:
        for name, v in (("sources.command", self.sources_command), ("sources.e_stop", self.sources_e_stop)):
            if not (isinstance(v, (list, tuple)) and v and all(isinstance(x, str) and x for x in v)):
                raise ValueError(f"{name} must be a non-empty list of node names, got {v!r}")

    @property
    def command_topic(self) -> str:
        return "/valve_command" if self.mode == "hydraulic" else "/torque_command"


class Sources(Protocol):
    """Who publishes the input topics, from the graph (flexarm_node.node_support.SourceWatch)."""

    foreign: list  # lines naming every publisher that is not the one allowed

    def may_lock(self, topic: str) -> bool: ...  # exactly one allowed publisher, no other

    def present(self, topic: str) -> bool: ...  # a publisher other than the allowed one

    def refresh(self, force: bool = True) -> None: ...  # re-read the graph (not forced: throttled)


def torque_command_error(names: list, efforts: list, joint_name: str) -> str | None:
    """Why a /torque_command (JointState name, effort) is not a command, or None (a NaN effort
    is one: it trips)."""
    if list(names) != [joint_name]:
        return f"name {list(names)!r}, expected [{joint_name!r}]"
    if len(efforts) != 1:
        return f"{len(efforts)} effort values, expected 1 (tau [N m])"
    return None


class ValveOutputCore:
    """Not thread-safe: the node holds one lock around every call, so a watchdog tick and a
    command never interleave (a trip sent after the command that made it stale). Times are
    the node's clock in ns."""

    def __init__(
        self,
        wire: WireConfig,
        cfg: ValveOutputConfig,
        send: Callable[[int, bytes], bool],
        sources: Sources,
    ):
        self.wire, self.cfg = wire, cfg
        self._send, self.sources = send, sources
        self.topic = cfg.command_topic
        self.counter = 0
        self.last_cmd_ns = None  # time of the last accepted command
        self.e_stop = False
        self.e_stop_released_by_source = False
        self.nonfinite = False
        self.malformed = ""  # why the last torque command was refused (until a good one)
        self.safe_reason: str | None = "no command yet"
        self.bus_open = self.connected = self.active = False
        self._ignored_t = None  # time [s] of the last ignored command
        self.gate = StreamGate(cfg.sequence_window, relock_after=cfg.command_timeout)
        self._counters = dict.fromkeys(("ignored_commands", "ignored_e_stop_releases", "malformed_commands"), 0)
        self._values: dict[str, object] = {}
        self._log: list[tuple[str, str, str]] = []
        self.level, self.message = "ERROR", "safe state: no command yet"
        # The console's account: each trip and recovery at once, a flapping watchdog summarised.
        self._safe_log = SafeStateLog(
            what="valve safe state",
            waiting="valve closed until the first command ({reasons})",
            live="valve live: forwarding the controller's commands",
            live_again="valve live again",
            transient="valve safe state: {reasons}",
            latched="VALVE SAFE STATE (released only by the e-stop's source and ~/acknowledge_e_stop): {reasons}",
        )

    def configure(self, cfg: ValveOutputConfig) -> None:
        self.cfg = cfg
        self.gate.relock_after = cfg.command_timeout

    # --- bus and lifecycle -------------------------------------------------------------------
    def set_bus(self, is_open: bool) -> None:
        self.bus_open = is_open
        if not is_open:
            self.connected = False

    def link_changed(self, up: bool, reason: str) -> None:
        self.connected = up
        if not up:
            self._count("bus_errors")
            self._trip(f"CAN {reason}")

    def set_active(self, active: bool) -> None:
        self.active = active
        if active:
            self.last_cmd_ns = None  # forwarding starts with a command that comes after the activation
            self.safe_reason = "activated, waiting for a command"
            self._set("ERROR", f"safe state: {self.safe_reason}")
        else:
            self._trip("inactive (lifecycle)")

    def send_safe(self, n: int = 1) -> None:
        """n disabled frames (leaving the actuator safe on the way out)."""
        for _ in range(n):
            self._frame(0.0, enable=False)

    # --- frames ---------------------------------------------------------------------------------
    def _frame(self, value: float, enable: bool) -> bool:
        self.counter = (self.counter + 1) & 0x0F
        v = value if enable else 0.0
        if self.cfg.mode == "hydraulic":
            cid, data = self.wire.valve_id, encode_valve(v, self.counter, enable, self.wire)
        else:
            cid, data = self.wire.torque_id, encode_torque(v, self.counter, enable, self.wire)
        ok = self.bus_open and self._send(cid, data)
        self._count("frames_sent" if ok else "frames_failed")
        return ok

    def _trip(self, reason: str) -> None:
        first = self.safe_reason is None
        self.safe_reason = reason
        if first:
            self._count("trips")
            self._say(False, reason)
        self._set("ERROR", f"safe state: {reason}")
        self._frame(0.0, enable=False)

    # --- commands ---------------------------------------------------------------------------------
    def valve_command(self, now_ns: int, spool: float, seq: int | None) -> None:
        """A /valve_command (spool in [-1, 1]); ``seq``: its publication sequence number (None: unknown)."""
        if self.cfg.mode != "hydraulic":
            self._count("ignored_valve_commands")  # the torque drive takes /torque_command
            return
        if self._from_controller(now_ns, seq):
            self._command(now_ns, spool, 1.0, "")

    def torque_command(self, now_ns: int, names: list, efforts: list, seq: int | None) -> None:
        """A /torque_command (JointState name and effort [N m])."""
        if self.cfg.mode != "torque":
            return  # in hydraulic mode /torque_command is the controller's analysis output
        if not self._from_controller(now_ns, seq):
            return
        why = torque_command_error(names, efforts, self.cfg.joint_name)
        if why:
            # Not a command: the watchdog sees none and goes safe on its timeout.
            self._count("malformed_commands")
            self._values["last_malformed_command"] = why
            self.malformed = why
            self._log.append(("error", f"refusing /torque_command: {why}", "malformed"))
            return
        self.malformed = ""
        # A non-finite effort goes on as a non-finite command: safe state at once, as ever.
        self._command(now_ns, float(efforts[0]), self.cfg.max_torque, "N m")

    def _command(self, now_ns: int, value: float, limit: float, unit: str) -> None:
        if not math.isfinite(value):
            self._count("nonfinite_commands")
            self.nonfinite = True
            self._trip(f"non-finite command {value!r}")
            return
        self.nonfinite = False
        if abs(value) > limit:
            self._count("clipped_commands")
            value = math.copysign(limit, value)
        if self.e_stop:
            self._trip(self._e_stop_reason())
            return
        if not self.active:
            self._trip("inactive (lifecycle)")
            return
        self.last_cmd_ns = now_ns
        if not self.connected:
            self._trip("CAN bus down")
            return
        if self._frame(value, enable=True):
            if self.safe_reason is not None:
                self.safe_reason = None
                self._say(True)
            self._values["last_command"] = f"{value:.6g} {unit}"
            self._forwarding_status(now_ns * 1e-9)

    # --- single source -------------------------------------------------------------------------
    def _foreign(self) -> str:
        return "; ".join(self.sources.foreign)

    def _forwarding_status(self, now: float) -> None:
        if self.safe_reason is not None:
            return
        if self.sources.foreign or (self._ignored_t is not None and now - self._ignored_t < 1.0):
            self._set(
                "WARN", f"forwarding {self.topic} from the controller only; ignoring another publisher's commands"
            )
        else:
            self._set("OK", f"forwarding {self.topic}")

    def _from_controller(self, now_ns: int, seq: int | None) -> bool:
        """True if this command continues the configured controller's stream."""
        now = now_ns * 1e-9
        if not self.sources.may_lock(self.topic):
            self.sources.refresh(force=False)
        single = self.sources.may_lock(self.topic)
        if seq is None:
            # No sequence numbers from this rmw: the graph alone decides.
            ok, why = single, "no single allowed publisher on the graph"
        else:
            ok, why = self.gate.check(float(seq), now, single)
        if self.gate.ambiguous(now):
            self._count("ignored_commands")
            self._trip(f"two publishers on {self.topic} cannot be told apart ({self._foreign() or 'second stream'})")
            return False
        if not ok:
            self._count("ignored_commands")
            self._values["last_ignored_command"] = why
            first = self._ignored_t is None or now - self._ignored_t > 1.0
            self._ignored_t = now
            if first:
                # Said at once (not at the next graph check): the level turns WARN below.
                self.sources.refresh(force=True)
                self._forwarding_status(now)
            if self.sources.foreign:
                text = f"ignoring a command not from the configured controller: {why} ({self._foreign()})"
                self._log.append(("error", text, "ignored"))
            return False
        return True

    # --- e-stop ---------------------------------------------------------------------------------
    def e_stop_message(self, pressed: bool) -> None:
        """An /e_stop message: true from anyone stops; false releases only from the configured
        source, the one publisher on the topic."""
        if pressed:
            self._count("e_stops")
            self.e_stop = True
            self.e_stop_released_by_source = False
            self._trip(self._e_stop_reason())
            return
        self.sources.refresh()
        if self.sources.present(E_STOP_TOPIC) or not self.sources.may_lock(E_STOP_TOPIC):
            self._count("ignored_e_stop_releases")
            self._log.append(
                (
                    "error",
                    f"/e_stop false ignored: /e_stop must have exactly one publisher, from "
                    f"{', '.join(self.cfg.sources_e_stop)} ({self._foreign() or 'none on the graph'})",
                    "",
                )
            )
            return
        self.e_stop_released_by_source = True

    def acknowledge_e_stop(self) -> tuple[bool, str]:
        """(accepted, message) of ~/acknowledge_e_stop."""
        self.sources.refresh()
        if not self.e_stop:
            return True, "no e-stop to acknowledge"
        if not self.e_stop_released_by_source:
            return False, (
                f"refused: the e-stop source ({', '.join(self.cfg.sources_e_stop)}) has not released /e_stop"
            )
        if self.sources.present(E_STOP_TOPIC):
            return False, "refused: a second publisher on /e_stop: " + self._foreign()
        self.e_stop = False
        self.last_cmd_ns = None  # resume only on a command that comes after the release
        self.safe_reason = "e-stop acknowledged, waiting for a fresh command"
        self._set("ERROR", f"safe state: {self.safe_reason}")
        return True, "e-stop released: forwarding resumes on a fresh command"

    def _e_stop_reason(self) -> str:
        return "e-stop" + (
            " released by its source, waiting for ~/acknowledge_e_stop" if self.e_stop_released_by_source else ""
        )

    # --- watchdog -------------------------------------------------------------------------------
    def watchdog(self, now_ns: int) -> None:
        """One tick (every watchdog_period): trips, and a disabled frame while safe."""
        if self._safe_log.pending:
            self._say(self.safe_reason is None, self.safe_reason or "")
        if not self.bus_open:
            return  # unconfigured: no bus to send the safe frames on
        timeout = self.cfg.command_timeout
        if self.e_stop:
            self._trip(self._e_stop_reason())
        elif not self.active:
            self._trip("inactive (lifecycle)")
        elif self.nonfinite:
            self._trip("non-finite command")
        elif self.last_cmd_ns is None:
            self._trip(self.safe_reason or "no fresh command")
        elif now_ns - self.last_cmd_ns > timeout * 1e9:
            self._trip(
                f"watchdog: no command for {timeout * 1e3:.0f} ms"
                + (f" (refused: {self.malformed})" if self.malformed else "")
            )

    # --- status ---------------------------------------------------------------------------------
    def _count(self, key: str, n: int = 1) -> None:
        self._counters[key] = self._counters.get(key, 0) + n

    def _set(self, level: str, message: str) -> None:
        self.level, self.message = level, message

    def _say(self, live: bool, reason: str = "") -> None:
        # Wall time: flapping is about the console, whatever the clock of the graph.
        lines = self._safe_log.update(time.monotonic(), live, [reason] if reason else [], latched=self.e_stop)
        self._log += [(level, text, "") for level, text in lines]

    def status(self) -> dict:
        """level 'OK' | 'WARN' | 'ERROR', message, counters and values for /diagnostics."""
        values = {"foreign_publishers": self._foreign() or "none", **self._values}
        return {"level": self.level, "message": self.message, "counters": dict(self._counters), "values": values}

    def take_log(self) -> list[tuple[str, str, str]]:
        """The console lines (level, text, throttle key: '' never throttled) since the last call."""
        out, self._log = self._log, []
        return out
