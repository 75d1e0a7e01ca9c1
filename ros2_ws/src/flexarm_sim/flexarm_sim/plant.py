"""ROS-free core of the simulated plant: arm + actuator + sensors + faults at the wire.

:class:`PlantCore` owns one :class:`flexarm_model.ArmModel`, the actuator (ideal
torque or :class:`flexarm_model.hydraulics.HydraulicActuator`), the emulated devices
(encoder, load cell, tracker, valve/torque drive electronics) and the faults.  Each
tick its user (flexarm_sim.rig.PlantRig, the in-process rig loop) calls :meth:`sample`
(sensor frames and tracker line for the current state), then :meth:`advance` (one step
with the command the drive holds).  Command frames from the bus go to
:meth:`on_command_frame` (any thread); run-time settings to :meth:`configure`.

Time ``t`` is whatever clock the node runs on (wall time in real time, sim time in
lock-step); frames carry it as their sample time.

The tracker line carries the tip in the tracker's own frame, as a real laser tracker
does: the model's planar tip (tip_x along the link at theta = 0, tip_y up) is
(tip_x, 0, tip_y) in base_link (REP-103), and ``tracker_pose`` (where the simulated
tracker stands in base_link, flexarm_driver.extrinsics) maps it to
p_tracker = R^T (p_base - t); the tracker's noise is added in its frame.

The ideal-torque drive stands for the rig's valve and cylinder, so when it stops
applying its command (a disabled frame, its own ``device_timeout`` watchdog, and
before the first command) it does what the closed 4WRPEH does: the trapped oil holds
the load (:class:`HydraulicLock`), never zero torque.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field, fields

import numpy as np

from flexarm_driver.extrinsics import TrackerPose, plane_to_base_link
from flexarm_driver.wire import (
    WireConfig,
    WireFormatError,
    decode_torque,
    decode_valve,
    encode_encoder,
    encode_load_cell,
    encode_tracker_line,
)
from flexarm_model import ArmModel, ArmParams
from flexarm_model.arm import transfer_state
from flexarm_model.hydraulics import HydraulicActuator, HydraulicParams
from flexarm_model.linkage import LinkageGeometry, moment_arm, stroke

ACTUATORS = ("torque", "hydraulic")

#: Faults that can be switched at run time (plant parameters ``fault.<name>``).
BOOL_FAULTS = (
    "encoder_dropout",  # encoder sends nothing
    "encoder_frozen",  # encoder repeats its last frame (counter included)
    "load_cell_dropout",
    "load_cell_frozen",
    "tracker_beam_interrupt",  # tracker sends BI lines (no position)
    "tracker_dropout",  # tracker sends nothing
    "valve_stuck",  # spool frozen where it is (hydraulic) / torque frozen (torque)
)
RATE_FAULTS = (
    "can_corrupt_rate",  # probability a sensor frame has one bit flipped (fails its CRC)
    "can_loss_rate",  # probability a sensor frame is lost
)


def _std(description: str, unit: str, hi: float) -> dict:
    return {"description": description, "unit": unit, "range": (0.0, hi)}


@dataclass
class SensorNoise:
    """Standard deviations of the sensor noise (before quantisation on the wire); the plant
    node's ``noise.*`` parameters (flexarm_sim.config)."""

    # An absolute encoder's error is its quantisation.
    encoder: float = field(default=0.0, metadata=_std("encoder noise std (quantisation is on the wire)", "rad", 0.1))
    encoder_velocity: float = field(default=2e-4, metadata=_std("encoder velocity noise std", "rad/s", 1.0))
    # U9B 20 kN class 0.1 % -> ~20 N, amplifier-filtered.
    force: float = field(default=5.0, metadata=_std("load-cell noise std", "N", 1000.0))
    # AT960 MPE +-15 um + 6 um/m (dynamic mode).
    tracker: float = field(default=1.5e-5, metadata=_std("tracker noise std per axis", "m", 0.01))


@dataclass
class Faults:
    encoder_dropout: bool = False
    encoder_frozen: bool = False
    load_cell_dropout: bool = False
    load_cell_frozen: bool = False
    tracker_beam_interrupt: bool = False
    tracker_dropout: bool = False
    valve_stuck: bool = False
    can_corrupt_rate: float = 0.0
    can_loss_rate: float = 0.0

    def active(self) -> list[str]:
        out = [n for n in BOOL_FAULTS if getattr(self, n)]
        out += [f"{n}={getattr(self, n):g}" for n in RATE_FAULTS if getattr(self, n) > 0]
        return out


@dataclass
class Disturbances:
    """External loads on the link, set at run time like the faults (ground truth in Truth)."""

    tip_force: float = 0.0  # [N] at the tip, normal to the link (+ along +ω, i.e. lifting)
    tip_force_until: float = math.inf  # [s] plant time the force ends (an impulse: force x duration)
    payload_change: float = 0.0  # [kg] added to the arm file's payload M (a payload step), from the next tick

    def tip_force_at(self, t: float) -> float:
        return self.tip_force if t < self.tip_force_until else 0.0

    def active(self) -> list[str]:
        out = []
        if self.tip_force:
            until = "" if math.isinf(self.tip_force_until) else f" until t = {self.tip_force_until:.3f} s"
            out.append(f"tip_force={self.tip_force:g} N{until}")
        if self.payload_change:
            out.append(f"payload_change={self.payload_change:+g} kg")
        return out


@dataclass
class Truth:
    """Ground truth of one tick."""

    t: float
    x: np.ndarray
    theta: float
    theta_dot: float
    tip_deflection: float
    tip_deflection_rate: float
    tip_x: float  # tip in the plane of motion [m]: along the link at theta = 0 (base_link x)
    tip_y: float  # ... and up (base_link z): base_link (tip_x, 0, tip_y)
    torque: float  # true hub torque acting now (applied over the step that just ended) [N m]
    root_moment: float  # EI w''(0) [N m]
    rod_force: float  # force the rod puts on the link now [N] (what the load cell reads)
    spool: float
    chamber_pressure: float
    tip_force: float = 0.0  # external tip force acting over the step that just ended [N]
    payload: float = math.nan  # the payload mass M the link carries now [kg]


@dataclass
class PlantStats:
    ticks: int = 0
    bad_command_frames: int = 0
    command_frames: int = 0
    device_timeouts: int = 0
    lost_frames: int = 0
    corrupted_frames: int = 0
    endstop_ticks: int = 0
    drive_locks: int = 0  # torque drive: times the hydraulic lock engaged after a command


class HydraulicLock:
    """The torque drive's closed valve: the trapped oil holds the hub where it locked.

    Engaged with the torque the drive applied at that instant (the pressure the oil is
    trapped at) and the hub angle; while engaged the hub torque is

        tau = tau_lock - k (theta - theta_lock) - c theta_dot.

    k is the trapped oil column seen at the hub (why these values: they are the rig's
    hydraulics, ``flexarm_model.hydraulics.HydraulicParams`` and the linkage):
    k = r(theta)^2 beta A_p^2 / (V_dead + A_p s(theta)) at the lock angle: 6.1e5 N m/rad at
    0 deg, 3.3e5 at 20 deg, 2.2e4 at 90 deg (longer column, shorter arm).  c gives the
    oil-column mode (the hub, I_m, on k: 23 Hz at 0 deg) a damping ratio of
    ``damping_ratio`` 0.3, the order hydraulics texts give for a valve-closed column
    (seal friction, hose walls, leakage across the lands); it is also what keeps the
    explicit 1 ms evaluation stable (the torque is held over the step: with no damping
    the sampled spring undamps the 23 Hz mode at 0 deg; flexarm_sim/test checks that
    every mode of a locked plant tick decays).  The oil pushes, it cannot pull: the torque
    stays between what the chamber gives at vapour pressure and at the relief setting
    (single-acting cylinder; an arm rising fast near 90 deg, where gravity barely loads
    it, coasts on).  Not modelled: the leakage drift of the real valve (the hydraulic
    actuator mode has it).
    """

    def __init__(
        self, model: ArmModel, geometry: LinkageGeometry, hydraulics: HydraulicParams, damping_ratio: float = 0.3
    ):
        self.model = model
        self.geometry = geometry
        self.hydraulics = hydraulics
        self.damping_ratio = damping_ratio
        self.engaged = False
        self.theta = 0.0
        self.tau = 0.0
        self.k = 0.0
        self.c = 0.0
        self.tau_min = self.tau_max = 0.0

    def stiffness(self, theta: float) -> float:
        """Hub stiffness of the trapped oil at theta [N m/rad]."""
        h, g = self.hydraulics, self.geometry
        area = g.piston_area
        s = min(max(float(stroke(theta, g)), 0.0), g.stroke_max)
        k_rod = h.bulk_modulus * area * area / (h.dead_volume + area * s)
        return float(moment_arm(theta, g)) ** 2 * k_rod

    def engage(self, theta: float, tau: float) -> None:
        self.engaged = True
        self.theta, self.tau = float(theta), float(tau)
        self.k = self.stiffness(self.theta)
        self.c = 2.0 * self.damping_ratio * math.sqrt(self.k * self.model.params.I_m)
        h, r = self.hydraulics, float(moment_arm(self.theta, self.geometry))
        area = self.geometry.piston_area
        self.tau_min = (h.vapour_pressure - h.tank_pressure) * area * r
        self.tau_max = (h.relief_pressure - h.tank_pressure) * area * r

    def release(self) -> None:
        self.engaged = False

    def torque(self, theta: float, theta_dot: float) -> float:
        tau = self.tau - self.k * (theta - self.theta) - self.c * theta_dot
        return min(max(tau, self.tau_min), self.tau_max)


class PlantCore:
    def __init__(
        self,
        arm: ArmParams,
        actuator: str = "torque",
        dt: float = 1e-3,
        n_modes: int = 4,
        theta0: float = 0.0,
        geometry: LinkageGeometry = LinkageGeometry(),
        hydraulics: HydraulicParams = HydraulicParams(),
        wire: WireConfig = WireConfig(),
        noise: SensorNoise = SensorNoise(),
        device_timeout: float = 0.05,
        seed: int = 0,
        gravity: str = "physical",
        hold_until_first_command: bool = True,
        wall_watchdog: bool = False,
        tracker_pose: TrackerPose = TrackerPose(),
    ):
        if actuator not in ACTUATORS:
            raise ValueError(f"actuator must be one of {ACTUATORS}, got {actuator!r}")
        if not (arm.theta_min <= theta0 <= arm.theta_max):
            raise ValueError(f"theta0 {theta0} outside [{arm.theta_min}, {arm.theta_max}] rad")
        self.arm_params = arm
        self.model = ArmModel(arm, n_modes=n_modes, dt=dt, gravity=gravity)
        self.dt = dt
        self.actuator = actuator
        self.geometry = geometry
        self.wire = wire
        self.noise = noise
        self.tracker_pose = tracker_pose
        self.faults = Faults()
        self.disturbances = Disturbances()
        self._tip_force = 0.0  # what acted over the last step
        self._payload_change = 0.0  # the payload change the model has
        self.device_timeout = device_timeout
        # Lock-step: sim time stands still while no command comes (the plant waits for one), so
        # the drive's watchdog also counts wall-clock silence, as every other lock-step watchdog.
        self.wall_watchdog = wall_watchdog
        self.rng = np.random.default_rng(seed)
        self.stats = PlantStats()
        self._lock = threading.Lock()
        self.x = self.model.equilibrium(theta0)
        self.tau_hold0 = self.model.holding_torque(theta0)
        self.hyd = None
        if actuator == "hydraulic":
            self.hyd = HydraulicActuator(hydraulics, geometry)
            self.hyd.hold(theta0, self.tau_hold0)
        # Drive electronics: the last valid enabled command and when it arrived.
        self.command = 0.0
        self.enabled = False
        self.command_t: float | None = None
        self.command_wall = 0.0  # time.monotonic() of the last valid command frame
        self.new_command = threading.Event()
        self.torque = 0.0
        self.rod_force = self.hyd.last_force if self.hyd else 0.0
        self._stuck_value = None
        # Torque drive: the closed valve's hydraulic lock. At the start it is the same lock
        # as after a stop, trapped at the exact static torque at theta0: the arm stays at rest
        # in its equilibrium until the first enabled command.
        self.lock = HydraulicLock(self.model, geometry, hydraulics)
        self._drive_tau: float | None = None  # torque the drive applied last step, None if it did not
        if hold_until_first_command and actuator == "torque":
            self.lock.engage(theta0, self.tau_hold0)
            # The lock holds the static torque from the first tick on: the load cell reads it
            # (a controller arming on the first sample starts from the torque that acts).
            self.torque = self.tau_hold0
            self.rod_force = self.tau_hold0 / float(moment_arm(theta0, geometry))
        # Device counters and the last frames (for frozen faults).
        self._counters = {"enc": 0, "lc": 0}
        self._last = {"enc": None, "lc": None}
        self.tracker_seq = 0
        self.t = 0.0
        self._noise_block = np.empty((0, 6))
        self._noise_i = 0

    # --- run-time settings and status -------------------------------------------------------
    def configure(
        self,
        *,
        faults=None,
        disturbances: Disturbances | None = None,
        noise: SensorNoise | None = None,
        device_timeout: float | None = None,
    ) -> None:
        """Change what may change at run time (None: keep). ``faults``: any object with the
        fields of :class:`Faults` (e.g. flexarm_sim.config.FaultConfig); each applies from the
        next :meth:`sample` / :meth:`advance`."""
        if disturbances is not None:
            err = self.payload_change_error(disturbances.payload_change)
            if err:
                raise ValueError(err)
            self.disturbances = Disturbances(**{f.name: getattr(disturbances, f.name) for f in fields(Disturbances)})
        if faults is not None:
            self.faults = Faults(**{f.name: getattr(faults, f.name) for f in fields(Faults)})
        if noise is not None:
            self.noise = SensorNoise(**{f.name: getattr(noise, f.name) for f in fields(SensorNoise)})
        if device_timeout is not None:
            self.device_timeout = float(device_timeout)

    def status(self) -> dict:
        """Counters and state for /diagnostics (plain values)."""
        s = self.stats
        out = {
            "ticks": s.ticks,
            "command_frames": s.command_frames,
            "bad_command_frames": s.bad_command_frames,
            "device_timeouts": s.device_timeouts,
            "lost_frames": s.lost_frames,
            "corrupted_frames": s.corrupted_frames,
            "drive_locks": s.drive_locks,
            "faults": self.faults.active(),
            "disturbances": self.disturbances.active(),
        }
        if self.actuator == "torque":
            lock = self.lock
            out["drive_lock"] = (
                f"engaged at {math.degrees(lock.theta):.3f} deg, {lock.tau:.1f} N m" if lock.engaged else "released"
            )
        return out

    def expect_command(self) -> None:
        """Lock-step: from now on :meth:`wait_for_command` waits for a new command frame."""
        self.new_command.clear()

    def wait_for_command(self, timeout: float) -> bool:
        """Lock-step: wait up to ``timeout`` wall seconds for a command frame since
        :meth:`expect_command`; False on timeout."""
        return self.new_command.wait(timeout)

    def release_waiters(self) -> None:
        """Stop a :meth:`wait_for_command` now (shutting down)."""
        self.new_command.set()

    # --- commands from the bus ----------------------------------------------------------
    def on_command_frame(self, can_id: int, data: bytes, t: float) -> bool:
        """Handle a frame from the bus (valve or torque command); False if not ours/bad."""
        w = self.wire
        want = w.valve_id if self.actuator == "hydraulic" else w.torque_id
        if can_id not in (w.valve_id, w.torque_id):
            return False
        try:
            if can_id != want:
                return False  # a frame for the other drive: not connected to this actuator
            if self.actuator == "hydraulic":
                c = decode_valve(can_id, data, w)
                value = c.spool
            else:
                c = decode_torque(can_id, data, w)
                value = c.torque
        except WireFormatError:
            with self._lock:
                self.stats.bad_command_frames += 1
            return False
        with self._lock:
            self.stats.command_frames += 1
            self.enabled = c.enable
            self.command = value if c.enable else 0.0
            self.command_t = t
            self.command_wall = time.monotonic()
        self.new_command.set()
        return True

    def _drive_command(self, t: float) -> tuple[float, bool]:
        """Command the drive applies at t: its own watchdog drops to safe on silence."""
        with self._lock:
            if self.command_t is None or not self.enabled:
                return 0.0, False
            silent = t - self.command_t > self.device_timeout or (
                self.wall_watchdog and time.monotonic() - self.command_wall > self.device_timeout
            )
            if silent:
                if self.enabled:
                    self.stats.device_timeouts += 1
                    self.enabled = False
                return 0.0, False
            return self.command, True

    # --- one tick -----------------------------------------------------------------------------
    def truth(self) -> Truth:
        o = self.model.outputs(self.x, self.torque)
        return Truth(
            t=self.t,
            x=self.x.copy(),
            theta=o.theta,
            theta_dot=o.theta_dot,
            tip_deflection=o.tip_deflection,
            tip_deflection_rate=o.tip_deflection_rate,
            tip_x=o.tip_x,
            tip_y=o.tip_y,
            torque=self.torque,
            root_moment=o.root_moment,
            rod_force=self.rod_force,
            spool=self.hyd.state.spool if self.hyd else 0.0,
            chamber_pressure=self.hyd.state.pressure if self.hyd else 0.0,
            tip_force=self._tip_force,
            payload=self.model.params.M,
        )

    def _frame(self, key: str, can_id: int, make) -> tuple[int, bytes] | None:
        f = self.faults
        if getattr(f, "encoder_dropout" if key == "enc" else "load_cell_dropout"):
            return None
        if getattr(f, "encoder_frozen" if key == "enc" else "load_cell_frozen") and self._last[key] is not None:
            data = self._last[key]
        else:
            self._counters[key] = (self._counters[key] + 1) & 0x0F
            data = make(self._counters[key])
            self._last[key] = data
        if f.can_loss_rate > 0 and self.rng.random() < f.can_loss_rate:
            self.stats.lost_frames += 1
            return None
        if f.can_corrupt_rate > 0 and self.rng.random() < f.can_corrupt_rate:
            b = bytearray(data)
            i = int(self.rng.integers(len(b)))
            b[i] ^= 1 << int(self.rng.integers(8))
            data = bytes(b)
            self.stats.corrupted_frames += 1
        return can_id, data

    def _normals(self) -> np.ndarray:
        """Six standard normals for this tick (drawn in blocks: one RNG call per 1000 ticks)."""
        if self._noise_i >= len(self._noise_block):
            self._noise_block = self.rng.standard_normal((1000, 6))
            self._noise_i = 0
        z = self._noise_block[self._noise_i]
        self._noise_i += 1
        return z

    def sample(self, t: float) -> tuple[list[tuple[int, bytes]], bytes | None, Truth]:
        """Sensor frames and tracker line for the state at time t (plus the truth)."""
        self.t = t
        tr = self.truth()
        n = self.noise
        z = self._normals()
        theta_m = tr.theta + n.encoder * z[0]
        thd_m = tr.theta_dot + n.encoder_velocity * z[1]
        force_m = tr.rod_force + n.force * z[2]
        frames = []
        w = self.wire
        # Load cell first: with equal latencies its frame reaches the bus before the
        # encoder's, so a joint state built on the encoder frame carries this tick's force.
        lc = self._frame("lc", w.load_cell_id, lambda c: encode_load_cell(force_m, c, w))
        if lc:
            frames.append(lc)
        enc = self._frame("enc", w.encoder_id, lambda c: encode_encoder(theta_m, thd_m, c, w))
        if enc:
            frames.append(enc)
        line = None
        if not self.faults.tracker_dropout:
            self.tracker_seq = (self.tracker_seq + 1) & 0xFFFFFFFF
            if self.faults.tracker_beam_interrupt:
                line = encode_tracker_line(self.tracker_seq, max(t, 0.0), None)
            else:
                e = n.tracker * z[3:6]  # in the tracker's frame
                p = self.tracker_pose.to_tracker(plane_to_base_link(tr.tip_x, tr.tip_y))
                line = encode_tracker_line(
                    self.tracker_seq, max(t, 0.0), (p[0] + float(e[0]), p[1] + float(e[1]), p[2] + float(e[2]))
                )
        return frames, line, tr

    def advance(self, t: float) -> None:
        """One step dt from time t with what the drive applies."""
        cmd, on = self._drive_command(t)
        theta, theta_dot = float(self.x[0]), float(self.x[self.model.N])
        if self.hyd is not None:
            self.hyd.stuck = self.faults.valve_stuck
            f = self.hyd.step(cmd if on else 0.0, theta, theta_dot, self.dt)
            tau = float(moment_arm(theta, self.geometry)) * f
            self.rod_force = f
        else:
            tau = self._torque_drive(cmd, on, theta, theta_dot) + self._hub_endstop(theta, theta_dot)
            self.rod_force = tau / float(moment_arm(theta, self.geometry))
        self.torque = tau
        self._tip_force = float(self.disturbances.tip_force_at(t))
        if self.disturbances.payload_change != self._payload_change:
            self._set_payload(self.disturbances.payload_change)
        self.x = self.model.step(self.x, tau, self._tip_force)
        if not np.all(np.isfinite(self.x)):
            raise FloatingPointError("plant state became non-finite")
        self.stats.ticks += 1

    def payload_change_error(self, change: float) -> str | None:
        """Why ``disturbances.payload_change = change`` [kg] is refused, or None."""
        M = self.arm_params.M + float(change)
        if not (math.isfinite(M) and M >= 0.0):
            return f"payload change {float(change):+g} kg leaves a payload of {M:g} kg: it must be finite and >= 0"
        return None

    def _set_payload(self, change: float) -> None:
        """The payload becomes the arm file's M + ``change`` [kg]: the link's shape and velocity
        carry over into the new modes (flexarm_model.arm.transfer_state)."""
        err = self.payload_change_error(change)
        if err:
            raise ValueError(err)
        M = self.arm_params.M + float(change)
        new = ArmModel(self.arm_params.replace(M=M), n_modes=self.model.n_modes, dt=self.dt, gravity=self.model.gravity)
        self.x = transfer_state(self.x, self.model, new)
        self.model = new
        self.lock.model = new
        self._payload_change = float(change)

    def _torque_drive(self, cmd: float, on: bool, theta: float, theta_dot: float) -> float:
        """Hub torque of the ideal-torque drive (end stops aside) over the next step."""
        if self.faults.valve_stuck and self._stuck_value is not None:
            # Frozen as it was when it stuck, whatever the command: its torque, or locked.
            if self._stuck_value != "locked":
                return self._stuck_value
            return self.lock.torque(theta, theta_dot) if self.lock.engaged else 0.0
        if not self.faults.valve_stuck:
            self._stuck_value = None
        if on:
            self.lock.release()
            self._drive_tau = cmd
            out = cmd
        else:
            if self._drive_tau is not None:
                # The drive stops applying its command: the valve closes on the oil, trapped at
                # the torque of this instant, about the angle the hub is at.
                self.lock.engage(theta, self._drive_tau)
                self.stats.drive_locks += 1
                self._drive_tau = None
            out = self.lock.torque(theta, theta_dot) if self.lock.engaged else 0.0
        if self.faults.valve_stuck:  # sticks now: keeps what it does at this tick
            self._stuck_value = cmd if on else "locked"
        return out

    def _hub_endstop(self, theta: float, theta_dot: float) -> float:
        """Mechanical stops just outside [theta_min, theta_max] for the torque drive
        (the hydraulic mode has the cylinder's own end stops)."""
        p = self.arm_params
        k, c, margin = 2e5, 2e4, math.radians(2.0)
        if theta < p.theta_min - margin:
            self.stats.endstop_ticks += 1
            return k * (p.theta_min - margin - theta) - c * min(theta_dot, 0.0)
        if theta > p.theta_max + margin:
            self.stats.endstop_ticks += 1
            return -k * (theta - p.theta_max - margin) - c * max(theta_dot, 0.0)
        return 0.0
