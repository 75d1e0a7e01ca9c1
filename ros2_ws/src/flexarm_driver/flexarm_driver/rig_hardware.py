"""The rig's hardware read and written by the control loop itself, ROS-free.

As a ros2_control SystemInterface: the loop thread calls :meth:`RigHardware.read` at the start
of each cycle and :meth:`RigHardware.write` with its command, so no sample and no command
crosses a process or a DDS topic on the way (every 1 kHz hop cost a Python process about
0.1 ms of CPU: docs/realtime.md). The same checks as the three driver nodes, from the same
cores: the CAN sensors' (:class:`CanSensorsCore`), the tracker bridge's
(:class:`~flexarm_driver.tracker_core.TrackerBridgeCore`) and the valve's
(:class:`ValveOutputCore`, its watchdog included).

One CAN connection carries the sensor frames in and the command frames out. Reads never
block: the bus and the tracker stream are polled; connecting and reconnecting happen in a
thread of this class's own (a connect may take a second), and :meth:`check`, called from a
thread of the caller's every few ms, runs the valve watchdog and the stale-sensor checks, so
a loop that stops still ends in the valve's safe state.
"""

from __future__ import annotations

import os
import select
import termios
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import can

from flexarm_node.config_params import param

from . import can_io
from . import tracker_core as trk
from .can_sensors_core import CanSensorsConfig, CanSensorsCore, JointSample
from .common import CanBusConfig
from .hardware import HardwareDescription
from .tracker_stream import open_stream
from .valve_output_core import Sources, ValveOutputConfig, ValveOutputCore

CAN_SILENCE_S = 2.0  # no frame for this long on socketcand: the peer is dead (the sensors send 3 kHz)
TRACKER_POLL_S = 0.005  # an empty tracker read counts as "nothing received" at most this often


@dataclass(frozen=True)
class RigHardwareConfig:
    """The bus (``can.*``) and the three drivers' settings (``sensors.*``, ``tracker.*``,
    ``valve.*``: their defaults are what the driver nodes read, :func:`load_driver_settings`),
    and the rig process's own."""

    can: CanBusConfig = field(default_factory=CanBusConfig)
    sensors: CanSensorsConfig = field(default_factory=CanSensorsConfig)
    tracker: trk.TrackerBridgeConfig = field(default_factory=trk.TrackerBridgeConfig)
    valve: ValveOutputConfig = field(default_factory=ValveOutputConfig)
    check_period: float = param(
        0.002,
        "period of the checks: valve watchdog, stale sensors (valve_output's watchdog_period)",
        "s",
        range=(5e-4, 0.1),
        read_only=True,
    )
    max_frames_per_read: int = param(
        64, "CAN frames taken in one cycle's read (a backlog beyond it waits a cycle)", range=(1, 4096), read_only=True
    )
    connect_period: float = param(0.5, "retry period of a lost bus or tracker stream", "s", range=(0.01, 60.0))


def load_driver_settings(paths=()) -> RigHardwareConfig:
    """The drivers' settings from their parameter files (``paths``, later ones win; each a path
    or ``<package>/<path in the package>``; none: the shipped ``flexarm_driver/config/driver.yaml``),
    each driver's as its node reads them (the ``/**`` section and its own). ConfigError (a
    ValueError) says what is wrong."""
    from flexarm_node.config_params import from_parameters, package_file, param_specs, read_params_files

    from .can_sensors import CanSensorsNodeConfig
    from .valve_output import ValveOutputNodeConfig

    def resolve(p: str) -> Path:
        if Path(p).is_file() or "/" not in p:
            return Path(p)
        package, rel = p.split("/", 1)
        return package_file(package, rel)

    files = [resolve(str(p)) for p in paths] or [package_file("flexarm_driver", "config/driver.yaml")]

    def node_config(base, node: str):
        specs = param_specs(base)
        return from_parameters(base, {k: v for k, v in read_params_files(files, node).items() if k in specs})

    sensors = node_config(CanSensorsNodeConfig(), "can_sensors")
    valve = node_config(ValveOutputNodeConfig(), "valve_output")
    if valve.can != sensors.can:
        raise ValueError("can_sensors and valve_output name different CAN buses: the rig process opens one")
    return RigHardwareConfig(
        can=sensors.can,
        sensors=sensors.checks,
        tracker=node_config(trk.TrackerBridgeConfig(), "tracker_bridge"),
        valve=valve.valve,
        check_period=valve.watchdog_period,
    )


@dataclass
class RigSamples:
    """What one read gave: encoder samples (with the load-cell effort), tip positions and
    deflections, in the order they came."""

    joints: list[JointSample] = field(default_factory=list)
    positions: list[trk.TipPosition] = field(default_factory=list)
    deflections: list[trk.TipDeflection] = field(default_factory=list)


class LocalCommandSource:
    """The valve core's view of who commands it: the loop in this process (the command topic has
    no other writer by construction); the e-stop's sources come from the graph (``graph``)."""

    def __init__(self, command_topic: str, graph: Sources):
        self._topic, self._graph = command_topic, graph

    @property
    def foreign(self) -> list[str]:
        return list(self._graph.foreign)

    def may_lock(self, topic: str) -> bool:
        return True if topic == self._topic else self._graph.may_lock(topic)

    def present(self, topic: str) -> bool:
        return False if topic == self._topic else self._graph.present(topic)

    def refresh(self, force: bool = True) -> None:
        self._graph.refresh(force)


def _open_tracker(cfg: trk.TrackerBridgeConfig):
    """(socket, None) or (None, fd), as the bridge opens them; a socket non-blocking (a tty
    reads without waiting already: VMIN 0, VTIME 0)."""
    sock, fd = open_stream(cfg)
    if sock is not None:
        sock.setblocking(False)
    return sock, fd


class RigHardware:
    """read / write / check from the caller's threads; one lock keeps the cores' calls in order.

    Times: ``now_ns`` the node's clock (sim time in lock-step), ``wall`` time.monotonic(). Each core
    keeps the clock its driver node runs on: the tracker's the node's (the bridge is on sim time in
    lock-step), the sensors' and the valve's the wall clock (``time.time_ns``: their freshness and
    watchdog are about the wire, which a paused simulation does not pause).
    """

    def __init__(
        self,
        hardware: HardwareDescription,
        cfg: RigHardwareConfig,
        e_stop_sources: Sources,
        static_sag: Callable[[float], float] | None = None,
        clock_ns: Callable[[], int] = time.time_ns,
    ):
        self.cfg, self.wire = cfg, hardware.wire
        self._clock_ns = clock_ns
        self._lock = threading.RLock()
        self.sensors = CanSensorsCore(hardware, cfg.sensors)
        self.tracker = trk.TrackerBridgeCore(cfg.tracker, static_sag)
        self.valve = ValveOutputCore(
            hardware.wire, cfg.valve, self._send, LocalCommandSource(cfg.valve.command_topic, e_stop_sources)
        )
        self._bus = None
        self._bus_failed: str | None = None
        self._last_rx = 0.0
        self._sock = self._fd = None
        self._retry_tracker_now = False
        self._nothing_t = 0.0
        self._seq = 0
        self._pending = RigSamples()  # tip samples given by the tracker core, for the next read
        self._early: list[tuple[int, bytes, float]] = []  # frames a wait for a sample took off the bus
        self._opened = self._active = False
        self._stop = threading.Event()
        self._connector: threading.Thread | None = None

    # ------------------------------------------------------------------ lifecycle
    def configure(self, cfg: RigHardwareConfig) -> None:
        """Run-time settings (the read-only ones are the node's to refuse)."""
        with self._lock:
            self.cfg = cfg
            self.sensors.configure(cfg.sensors)
            self.tracker.configure(cfg.tracker)
            self.valve.configure(cfg.valve)

    def open(self) -> None:
        """Start connecting (the bus and the tracker stream, retried until close)."""
        with self._lock:
            self._opened = True
            self.sensors.set_lifecycle(bus_open=True, active=self._active)
            self.valve.set_bus(True)
            self._tracker_event(trk.Lifecycle(opened=True, active=self._active))
        self._stop.clear()
        self._connector = threading.Thread(target=self._connect_loop, name="rig-connect", daemon=True)
        self._connector.start()

    def set_active(self, active: bool) -> None:
        with self._lock:
            self._active = active
            self.sensors.set_lifecycle(bus_open=self._opened, active=active)
            self.valve.set_active(active)
            self._tracker_event(trk.Lifecycle(opened=self._opened, active=active))

    def close(self) -> None:
        """Safe frames out, then every connection closed."""
        self._stop.set()
        if self._connector is not None:
            self._connector.join(timeout=2.0)
        with self._lock:
            if self._bus is not None:
                self.valve.send_safe(3)
            self._drop_bus("closed", report=False)
            self._drop_tracker("closed")
            self._opened = False
            self.sensors.set_lifecycle(bus_open=False, active=self._active)
            self.valve.set_bus(False)
            self._tracker_event(trk.Lifecycle(opened=False, active=self._active))

    # ------------------------------------------------------------------ the loop's calls
    def read(self, now_ns: int, wall: float) -> RigSamples:
        """Everything that arrived since the last read, through the drivers' checks (non-blocking);
        tip samples the checks thread resolved meanwhile included."""
        with self._lock:
            frames = self._read_bus(wall)
            joints = self.sensors.update(time.time_ns(), frames) if frames else []
            now = trk.Now(now_ns, wall)
            for s in joints:  # theta for the tracker's samples, as its /joint_states input
                self._tracker_event(trk.JointSample(s.stamp_ns * 1e-9, s.theta, s.theta_dot), now)
            self._read_tracker(now)
            out, self._pending = self._pending, RigSamples()
        out.joints = joints
        return out

    def write(self, now_ns: int, command: float) -> None:
        """The loop's command: torque [N m] or spool [-1, 1], as the valve's ``mode`` says."""
        with self._lock:
            self._seq += 1
            if self.valve.cfg.mode == "torque":
                self.valve.torque_command(time.time_ns(), [self.valve.cfg.joint_name], [command], self._seq)
            else:
                self.valve.valve_command(time.time_ns(), command, self._seq)

    def wait_for_sample(self, timeout: float) -> bool:
        """Wait until an encoder frame has arrived (True; it and the frames before it are taken
        by the next read) or ``timeout`` [s] passed: a loop clocked by the encoder (lock-step, or
        the encoder's 1 kHz as the rig's SYNC) waits here instead of on a period."""
        end = time.monotonic() + timeout
        while True:
            with self._lock:
                bus = self._bus if self._bus_failed is None else None
                try:
                    while bus is not None and len(self._early) < self.cfg.max_frames_per_read:
                        msg = bus.recv(timeout=0.0)
                        if msg is None:
                            break
                        self._early.append(can_io.frame_tuple(msg))
                        if self._early[-1][0] == self.wire.encoder_id:
                            return True
                except (can.CanError, OSError, AttributeError):
                    return True  # the read says what failed
                if len(self._early) >= self.cfg.max_frames_per_read:
                    return True
            remaining = end - time.monotonic()
            if remaining <= 0:
                return False
            sock = getattr(bus, "_SocketCanDaemonBus__socket", None) if bus is not None else None
            if sock is None:
                self._stop.wait(min(remaining, 1e-3 if bus is not None else 0.01))
                continue
            try:
                select.select([sock], [], [], remaining)
            except (OSError, ValueError):
                self._stop.wait(min(remaining, 1e-3))

    def e_stop(self, pressed: bool) -> None:
        with self._lock:
            self.valve.e_stop_message(pressed)

    def acknowledge_e_stop(self) -> tuple[bool, str]:
        with self._lock:
            return self.valve.acknowledge_e_stop()

    def check(self, now_ns: int, wall: float) -> None:
        """The periodic checks (every few ms, from a thread other than the loop's): the valve
        watchdog, stale sensors, the tracker's waiting samples and drop window."""
        with self._lock:
            self.valve.watchdog(time.time_ns())
            self.sensors.check(time.time_ns(), can_io.MALFORMED_TOKENS[0])
            self._tracker_event(trk.Tick(), trk.Now(now_ns, wall))

    def status(self) -> dict[str, dict]:
        """Each driver core's status (level, message, counters, values), by part."""
        with self._lock:
            return {
                "can_sensors": self.sensors.status(),
                "tracker": self.tracker.status(),
                "valve": self.valve.status(),
            }

    def take_log(self) -> list[tuple[str, str, str]]:
        """Console lines (level, text, throttle key) of the three cores since the last call."""
        with self._lock:
            return self.sensors.take_log() + self.valve.take_log()

    @property
    def connected(self) -> tuple[bool, bool]:
        """(bus, tracker stream)."""
        return self._bus is not None, self._sock is not None or self._fd is not None

    # ------------------------------------------------------------------ CAN
    def _send(self, can_id: int, data: bytes) -> bool:
        bus = self._bus
        if bus is None:
            return False
        try:
            bus.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))
            return True
        except (can.CanError, OSError) as exc:
            self._bus_failed = f"send failed: {exc}"
            return False

    def _read_bus(self, wall: float) -> list[tuple[int, bytes, float]]:
        bus, frames, self._early = self._bus, self._early, []
        if bus is None:
            return frames
        if self._bus_failed:
            self._drop_bus(self._bus_failed)
            return frames
        try:
            while len(frames) < self.cfg.max_frames_per_read:
                msg = bus.recv(timeout=0.0)
                if msg is None:
                    break
                frames.append(can_io.frame_tuple(msg))
        except (can.CanError, OSError, AttributeError) as exc:
            self._drop_bus(f"receive failed: {exc}")
            return frames
        if frames:
            self._last_rx = wall
        elif self.cfg.can.interface == "socketcand" and wall - self._last_rx > 0.05:
            # A closed socketcand peer reads as "no frame": look for EOF once the bus is quiet.
            if can_io.peer_closed(bus):
                self._drop_bus("socketcand server closed the connection")
            elif wall - self._last_rx > CAN_SILENCE_S:
                self._drop_bus(f"no frames for {CAN_SILENCE_S:.1f} s: peer dead?")
        return frames

    def _drop_bus(self, reason: str, report: bool = True) -> None:
        bus, self._bus, self._bus_failed = self._bus, None, None
        if bus is None:
            return
        try:
            bus.shutdown()
        except Exception:  # noqa: BLE001 - a bus that failed may fail to close too
            pass
        if report:
            self.sensors.link_changed(False, reason)
            self.valve.link_changed(False, reason)

    # ------------------------------------------------------------------ tracker
    def _tracker_event(self, event, now: trk.Now | None = None) -> None:
        """One event into the tracker core; its tip samples wait for the next read."""
        if now is None:
            now = trk.Now(self._clock_ns(), time.monotonic())
        res = self.tracker.update(now, event)
        self._pending.positions += res.positions
        self._pending.deflections += res.deflections
        if res.reconnect:
            self._retry_tracker_now = res.retry_at_once
            self._drop_tracker(res.reconnect)

    def _read_tracker(self, now: trk.Now) -> None:
        sock, fd = self._sock, self._fd
        if sock is None and fd is None:
            return
        try:
            if sock is not None:
                try:
                    chunk = sock.recv(65536)
                except BlockingIOError:
                    chunk = None
                if chunk == b"":
                    return self._drop_tracker("tracker stream closed by peer")
            else:
                ready = select.select([fd], [], [], 0.0)[0]
                chunk = (os.read(fd, 65536) or None) if ready else None
        except OSError as exc:
            return self._drop_tracker(f"tracker stream lost: {exc}")
        if chunk is not None:
            self._nothing_t = now.wall
            self._tracker_event(trk.Received(chunk), now)
        elif now.wall - self._nothing_t >= TRACKER_POLL_S:
            self._nothing_t = now.wall
            self._tracker_event(trk.NothingReceived(), now)

    def _drop_tracker(self, reason: str) -> None:
        sock, fd, self._sock, self._fd = self._sock, self._fd, None, None
        if sock is None and fd is None:
            return
        if sock is not None:
            sock.close()
        if fd is not None:
            os.close(fd)
        self._tracker_event(trk.LinkDown(reason))

    # ------------------------------------------------------------------ connecting
    def _connect_loop(self) -> None:
        next_bus = next_tracker = 0.0
        while not self._stop.is_set():
            t = time.monotonic()
            if self._bus is None and t >= next_bus:
                next_bus = t + self.cfg.connect_period
                self._connect_bus()
            # A half-open stream the core closed on purpose is reopened at once.
            if self._sock is None and self._fd is None and (t >= next_tracker or self._retry_tracker_now):
                self._retry_tracker_now = False
                next_tracker = t + self.cfg.connect_period
                self._connect_tracker()
            self._stop.wait(0.02)

    def _connect_bus(self) -> None:
        try:
            bus = can_io.open_bus(self.cfg.can)
        except (OSError, can.CanError, TimeoutError, ValueError) as exc:
            with self._lock:
                self.sensors.link_changed(False, f"bus unavailable: {exc}")
                self.valve.link_changed(False, f"bus unavailable: {exc}")
            return
        with self._lock:
            self._bus, self._bus_failed, self._last_rx = bus, None, time.monotonic()
            self.sensors.link_changed(True, "connected")
            self.valve.link_changed(True, "connected")

    def _connect_tracker(self) -> None:
        try:
            sock, fd = _open_tracker(self.cfg.tracker)
        except (OSError, termios.error) as exc:
            with self._lock:
                self._tracker_event(trk.LinkDown(f"tracker stream unavailable: {exc}"))
            return
        with self._lock:
            self._sock, self._fd = sock, fd
            self._nothing_t = time.monotonic()
            self._tracker_event(trk.LinkUp())
