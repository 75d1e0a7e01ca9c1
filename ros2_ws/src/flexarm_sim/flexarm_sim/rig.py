"""The simulated rig at the wire, ROS-free: :class:`PlantCore` plus its emulated hardware.

:class:`PlantRig` is what the plant node runs: it builds the core from a
:class:`~flexarm_sim.config.PlantConfig` and the hardware description, serves the
core's frames on the socketcand bus and its tracker lines on TCP (and a pty), holds
each sensor's frames back by its latency (realtime timing; lock-step sends at once),
turns run-time parameter changes into the core's faults and disturbance schedule, and
keeps the counters /diagnostics shows. The node schedules the ticks::

    tick = rig.sample(t)          # sensor frames, tracker line and truth of the state at t
    rig.emit(tick, tick_perf)     # on the wire now (lock-step) or when their latency is up
    rig.wait_command()            # lock-step only: until a command frame came (or the timeout)
    rig.advance(t)                # one step dt with what the drive holds
    rig.send_due(now_perf)        # realtime: frames whose latency is up, while waiting

Time ``t`` is the plant's clock (wall time in realtime, k dt in lock-step).
"""

from __future__ import annotations

import heapq
import itertools
import math
import threading
import time
from dataclasses import dataclass
from typing import Any, Callable, Collection

from flexarm_driver.hardware import HardwareDescription, load_hardware
from flexarm_model import ArmParams, load_params
from flexarm_model.hydraulics import HydraulicParams
from flexarm_model.linkage import LinkageError, check_stroke_covers, check_supply_pressure
from flexarm_node.config_params import to_parameters

from .config import DisturbanceConfig, PlantConfig
from .plant import Disturbances, PlantCore, Truth
from .socketcand_server import SocketcandServer
from .tracker_server import TrackerPty, TrackerTcpServer

TIP_FORCE_PARAMS = ("disturbance.tip_force", "disturbance.tip_force_duration")
#: a tick this far behind (machine stalled): the world pauses instead of racing to catch up
RESYNC_LAG_S = 0.1


class LatencyQueue:
    """Items held until their due time (perf_counter seconds); equal times leave in push order."""

    def __init__(self) -> None:
        self._heap: list = []
        self._seq = itertools.count()

    def __len__(self) -> int:
        return len(self._heap)

    def push(self, due: float, item: Any) -> None:
        heapq.heappush(self._heap, (due, next(self._seq), item))

    def pop_due(self, now: float) -> list:
        """The items due at ``now``, oldest due first."""
        out = []
        while self._heap and self._heap[0][0] <= now:
            out.append(heapq.heappop(self._heap)[2])
        return out

    @property
    def next_due(self) -> float | None:
        return self._heap[0][0] if self._heap else None


def scheduled_disturbances(
    current: Disturbances, cfg: DisturbanceConfig, t: float, restart_tip_force: bool
) -> Disturbances:
    """The disturbances from plant time ``t`` on after ``cfg`` was set: the payload change as
    set; the tip force restarted at ``t`` (for ``tip_force_duration`` s, 0: until reset) when
    the force or its duration was set, else the running one kept."""
    if not restart_tip_force:
        return Disturbances(current.tip_force, current.tip_force_until, cfg.payload_change)
    dur = cfg.tip_force_duration
    return Disturbances(cfg.tip_force, t + dur if dur > 0 else math.inf, cfg.payload_change)


def changed_parameters(old: PlantConfig, new: PlantConfig) -> set[str]:
    """Names of the parameters whose values differ between two configs."""
    a, b = to_parameters(old), to_parameters(new)
    return {n for n in b if a.get(n) != b[n]}


@dataclass
class Tick:
    """What one tick's sample gives: its time, the truth and whether to publish it, and the
    wire output (for :meth:`PlantRig.emit`)."""

    t: float
    truth: Truth
    publish_truth: bool  # ground_truth.decimation
    full: bool  # ground_truth.full_decimation: the state/actuator/tip_position topics too
    frames: list
    line: bytes | None


def _load_arm(path: str) -> ArmParams:
    try:
        return load_params(path or None)
    except Exception as exc:  # a missing or malformed file: refused at start like a bad value
        raise ValueError(f"arm_params_file: {exc}") from exc


class PlantRig:
    """The plant and its wire (see the module doc). ``log(level, text)``: level 'info' |
    'warn' | 'error' (what the node says on its console)."""

    def __init__(
        self,
        cfg: PlantConfig,
        *,
        arm: ArmParams | None = None,
        hardware: HardwareDescription | None = None,
        log: Callable[[str, str], None] = lambda level, text: None,
    ):
        arm = arm if arm is not None else _load_arm(cfg.arm_params_file)
        hw = hardware if hardware is not None else load_hardware(cfg.hardware_file)
        self.cfg, self.wire, self._log = cfg, hw.wire, log
        self.dt, self.lockstep = cfg.dt, cfg.lockstep
        hyd = HydraulicParams(supply_pressure=cfg.supply_pressure)
        self.core = PlantCore(
            arm,
            actuator=cfg.actuator,
            dt=self.dt,
            n_modes=cfg.n_modes,
            theta0=cfg.theta0,
            geometry=hw.linkage,
            hydraulics=hyd,
            wire=hw.wire,
            noise=cfg.noise,
            device_timeout=cfg.device_timeout,
            seed=cfg.seed,
            hold_until_first_command=cfg.hold_until_first_command,
            # Lock-step: sim time stands still without commands; the drive's watchdog counts wall time too.
            wall_watchdog=self.lockstep,
            tracker_pose=cfg.tracker_to_base,
        )
        if cfg.actuator == "hydraulic":
            # Refuse a rig that cannot hold itself or reach its range.
            model = self.core.model
            try:
                check_stroke_covers(arm.theta_min, arm.theta_max, hw.linkage)
                check_supply_pressure(
                    hyd.supply_pressure,
                    lambda th: [model.holding_torque(x) for x in th],
                    hw.linkage,
                    arm.theta_min,
                    arm.theta_max,
                    hyd.tank_pressure,
                )
            except LinkageError as exc:
                raise ValueError(f"hydraulic actuator: {exc}") from exc
        self.t_now = 0.0  # the tick being run (the time a parameter change applies after)
        self._k = 0
        self._queue = LatencyQueue()
        self._disturbances = Disturbances()
        self._lock = threading.Lock()
        self._counts: dict[str, int] = {}  # said on /diagnostics once non-zero
        self._changed_at: dict[str, float] = {}
        self.overruns, self.max_lag, self.lockstep_timeouts = 0, 0.0, 0
        self.bus = self.tracker_tcp = self.tracker_pty = None
        self.core.configure(faults=cfg.fault)  # set at launch: no change to report
        if cfg.disturbance.tip_force or cfg.disturbance.payload_change:
            err = self.check(cfg)
            if err:
                raise ValueError(err)
            self._disturb(cfg.disturbance, restart_tip_force=True)

    # --- the wire ---------------------------------------------------------------------------
    def start(self) -> "PlantRig":
        """Open the socketcand server and the tracker's TCP server (and pty)."""
        c, tr = self.cfg.can, self.cfg.tracker
        self.bus = SocketcandServer(on_frame=self._on_can, host=c.host, port=c.port, channel=c.channel).start()
        self.tracker_tcp = TrackerTcpServer(tr.host, tr.port)
        self.tracker_pty = TrackerPty(tr.serial_link) if tr.serial_link else None
        return self

    def interrupt(self) -> None:
        """End a :meth:`wait_command` now (shutting down)."""
        self.core.release_waiters()

    def close(self) -> None:
        self.interrupt()
        for server in (self.bus, self.tracker_tcp, self.tracker_pty):
            if server is not None:
                server.stop()

    def startup_line(self) -> str:
        c = self.cfg
        pty = f", tracker pty {self.tracker_pty.slave_name}" if self.tracker_pty else ""
        return (
            f"plant up: {c.actuator} actuator, {c.timing} at {c.rate_hz:.0f} Hz, theta0 {c.theta0:.3f} rad; "
            f"socketcand 127.0.0.1:{self.bus.port} channel {c.can.channel}, "
            f"tracker tcp 127.0.0.1:{self.tracker_tcp.port}{pty}"
        )

    def _count(self, key: str) -> None:
        with self._lock:
            self._counts[key] = self._counts.get(key, 0) + 1

    def _on_can(self, can_id: int, data: bytes, ext: bool) -> None:
        w = self.wire
        if ext or can_id not in (w.valve_id, w.torque_id):
            return  # another device's frame on the bus
        # The arrival time on the plant's clock: the drive's watchdog counts from it.
        if not self.core.on_command_frame(can_id, data, self.t_now if self.lockstep else time.time()):
            self._count("bad_or_foreign_command_frames")

    def _send(self, kind: str, payload) -> None:
        if kind == "can":
            self.bus.send_frame(*payload)
            return
        self.tracker_tcp.send(payload)
        if self.tracker_pty:
            self.tracker_pty.send(payload)

    # --- one tick -----------------------------------------------------------------------------
    def sample(self, t: float) -> Tick:
        self.t_now = t
        frames, line, truth = self.core.sample(t)
        k, gt = self._k, self.cfg.ground_truth
        if k % self.cfg.tracker.decimation != 0:
            line = None
        if self.lockstep:
            self.core.expect_command()  # before the frames go out: the reply to them must count
        return Tick(t, truth, k % gt.decimation == 0, k % gt.full_decimation == 0, frames, line)

    def emit(self, tick: Tick, tick_perf: float) -> None:
        """Lock-step: the tick's frames and line on the wire now; realtime: queued to leave at
        ``tick_perf`` (perf_counter of the tick) + their sensor's latency."""
        if self.lockstep:
            for cid, data in tick.frames:
                self._send("can", (cid, data, tick.t))
            if tick.line:
                self._send("trk", tick.line)
            return
        lat, w = self.cfg.latency, self.wire
        by_id = {w.encoder_id: lat.encoder, w.load_cell_id: lat.load_cell}
        for cid, data in tick.frames:
            self._queue.push(tick_perf + by_id.get(cid, 0.0), ("can", (cid, data, tick.t)))
        if tick.line:
            self._queue.push(tick_perf + lat.tracker, ("trk", tick.line))

    def send_due(self, now_perf: float) -> float | None:
        """Send what is due at ``now_perf``; the due time of the next held item (None: none)."""
        for kind, payload in self._queue.pop_due(now_perf):
            self._send(kind, payload)
        return self._queue.next_due

    def wait_command(self) -> bool:
        """Lock-step: wait for a command frame (up to ``lockstep_timeout`` wall seconds, counted)."""
        if self.core.wait_for_command(self.cfg.lockstep_timeout):
            return True
        self.lockstep_timeouts += 1
        return False

    def advance(self, t: float) -> None:
        self.core.advance(t)
        self._k += 1

    def note_lag(self, lag: float) -> float:
        """Realtime: how late the tick ended [s]; returns the time to skip (far behind: the
        world pauses, stamps jump by the skipped time) or 0."""
        self.max_lag = max(self.max_lag, lag)
        if lag > self.dt:
            self.overruns += 1
        if lag <= RESYNC_LAG_S:
            return 0.0
        self._count("resyncs")
        return int(lag / self.dt) * self.dt

    # --- run-time parameters -----------------------------------------------------------------
    def check(self, cfg: PlantConfig) -> str | None:
        """Why ``cfg`` cannot be applied now, or None."""
        err = self.core.payload_change_error(cfg.disturbance.payload_change)
        return f"disturbance.payload_change: {err}" if err else None

    def configure(self, cfg: PlantConfig, touched: Collection[str] | None = None) -> None:
        """Apply a run-time change. ``touched``: the parameters just set (a tip force set again
        starts again); None: those whose value changed. Read-only settings keep their start value."""
        err = self.check(cfg)
        if err:
            raise ValueError(err)
        names = set(changed_parameters(self.cfg, cfg) if touched is None else touched)
        self.cfg = cfg
        self.core.configure(noise=cfg.noise, device_timeout=cfg.device_timeout)
        if any(n.startswith("disturbance.") for n in names):
            self._disturb(cfg.disturbance, restart_tip_force=bool(names & set(TIP_FORCE_PARAMS)))
        if any(n.startswith("fault.") for n in names):
            self.core.configure(faults=cfg.fault)
            # The tick time the change applies after (sim time in lock-step): lets a test or an
            # analysis judge stamped data against the exact start/end of a fault.
            t = self._changed_at["faults_changed_at"] = self.t_now
            self._log("warn", f"faults now: {self.core.status()['faults'] or 'none'} (from t = {t:.6f} s)")

    def _disturb(self, cfg: DisturbanceConfig, restart_tip_force: bool) -> None:
        t = self._changed_at["disturbance_changed_at"] = self.t_now
        self._disturbances = scheduled_disturbances(self._disturbances, cfg, t, restart_tip_force)
        self.core.configure(disturbances=self._disturbances)
        self._log("warn", f"disturbance now: {self._disturbances.active() or 'none'} (from t = {t:.6f} s)")

    # --- /diagnostics ---------------------------------------------------------------------------
    def status(self) -> dict:
        """level ('OK' | 'WARN'), message and the values /diagnostics shows (strings)."""
        core = self.core.status()
        values = {
            k: str(core[k])
            for k in (
                "ticks",
                "command_frames",
                "bad_command_frames",
                "device_timeouts",
                "lost_frames",
                "corrupted_frames",
                "drive_locks",
            )
        }
        values.update(
            overruns=str(self.overruns),
            max_lag_ms=f"{self.max_lag * 1e3:.3f}",
            lockstep_timeouts=str(self.lockstep_timeouts),
            faults=",".join(core["faults"]) or "none",
        )
        if self.bus is not None:
            values.update(bus_clients=str(self.bus.stats.clients), bus_bad_commands=str(self.bus.stats.bad_commands))
        if self.tracker_tcp is not None:
            values["tracker_clients"] = str(self.tracker_tcp.clients)
        if "drive_lock" in core:
            values["drive_lock"] = core["drive_lock"]
        with self._lock:
            values.update({k: str(n) for k, n in self._counts.items()})
        values.update({k: f"{t:.6f}" for k, t in self._changed_at.items()})
        faults = core["faults"]
        if faults:
            return {"level": "WARN", "message": f"faults: {', '.join(faults)}", "values": values}
        return {"level": "OK", "message": "running", "values": values}
