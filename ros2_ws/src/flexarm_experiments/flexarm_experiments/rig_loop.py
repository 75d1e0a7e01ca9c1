"""The deployed loop, in one process: what `flexarm evaluate`, `reproduce`, the
uncertainty table and the parity benchmark run.

Per 1 ms tick, exactly the graph's path without DDS:

    PlantCore.sample   sensor frames on the wire (encoder counts, load-cell force,
                       tracker line): the simulator's noise and quantisation
    drivers' decoding  flexarm_driver.wire decoders; effort = r(θ)·F (can_sensors);
                       ω(L) from the tracker point and θ (tracker_bridge)
    ControllerCore     the node's core with its config (estimator, interpolator,
                       safety, force loop), one cycle per encoder sample
                       (lock-step ``loop_mode: sensor``)
    command frame      encode_torque / encode_valve → PlantCore.on_command_frame
    PlantCore.advance  one step with what the drive holds

and at 10 Hz a planner core (:class:`flexarm_planner.planner_core.PlannerCore`,
or anything with its ``on_*``/``tick``/``request_target`` interface) whose
plans reach the controller after ``transport_delay_s``, as messages do.

Delays (``LoopDelays``) default to what the lock-step graph has: the controller
acts on tick k's encoder sample within tick k (the plant waits for the
command), the tracker's ω(L) reaches it one tick later (the bridge waits for
θ at the line's stamp), a plan a few ms after its tick.
"""

from __future__ import annotations

import collections
import dataclasses
import math

import numpy as np

from flexarm_control.core import ControllerConfig, ControllerCore
from flexarm_driver.tip_matching import tip_deflection as bridge_tip_deflection
from flexarm_driver.wire import (
    WireConfig,
    WireFormatError,
    decode_encoder,
    decode_load_cell,
    decode_tracker_line,
    encode_torque,
    encode_valve,
)
from flexarm_model import ArmParams
from flexarm_model.linkage import moment_arm


def tip_deflection(x: float, z: float, theta: float) -> float:
    """ω(L) of a tip at (x, ·, z) in base_link (REP-103, z up) for hub angle θ (tracker_bridge's formula)."""
    return bridge_tip_deflection(x, z, theta)[0]


@dataclasses.dataclass(frozen=True)
class LoopDelays:
    tip_ticks: int = 1  # tracker ω(L): ticks between its sample and the controller using it
    command_ticks: int = 0  # extra ticks between the command and the drive (0 in lock-step)
    transport_delay_s: float = 2e-3  # planner tick → controller (/desired_trajectory over DDS)
    planner_input_ticks: int = 0  # planner sees measurements this many ticks old (lock-step: its own sample)
    joint_ticks: int = 0  # encoder + load-cell sample: ticks between the plant's sample and the controller
    # Share of cycles in which no new joint sample reaches the controller (it holds the last one,
    # ``joint_new`` False); the next cycle that gets one gets the newest, the ones between are
    # superseded, as can_sensors does with a backlog. 0 in lock-step.
    missed_sample_fraction: float = 0.0
    # Share of ticks in which the controller does not run at all (a late cycle: the drive keeps
    # the last command); the timing check (timing.LoopHealth) bounds it on the graph.
    late_cycle_fraction: float = 0.0
    seed: int = 0  # of the missed-sample and late-cycle draws

    @classmethod
    def realtime_graph(cls) -> "LoopDelays":
        """The sample timing the real-time graph showed (sim_control at 1 kHz on 2 cores, the
        controller's own trace over 8400 cycles): joint samples 1.8 ms old at the median, 25 %
        of cycles without a new one (stamp gaps of 2-8 ms), the command acting ~1 ms after the
        cycle; docs/realtime.md."""
        return cls(tip_ticks=3, command_ticks=1, joint_ticks=2, missed_sample_fraction=0.25)

    def validate(self) -> "LoopDelays":
        for name in ("tip_ticks", "command_ticks", "planner_input_ticks", "joint_ticks"):
            v = getattr(self, name)
            if not (isinstance(v, int) and 0 <= v <= 1000):
                raise ValueError(f"LoopDelays.{name} = {v!r} must be an integer in [0, 1000]")
        for name in ("missed_sample_fraction", "late_cycle_fraction"):
            v = getattr(self, name)
            if not (0.0 <= v < 1.0):
                raise ValueError(f"LoopDelays.{name} = {v} must be in [0, 1)")
        return self


def _alias(field: str) -> property:
    """A read-only second name for the result field ``field``."""
    return property(lambda self: getattr(self, field))


@dataclasses.dataclass
class LoopResult:
    t: np.ndarray
    theta: np.ndarray  # true θ [rad]
    theta_dot: np.ndarray
    theta_d: np.ndarray  # controller reference (θ when not armed)
    theta_T: np.ndarray  # the active target [rad] (nan before the first)
    tip_deflection: np.ndarray  # true ω(L) [m]
    tip_deflection_rate: np.ndarray  # true ω̇(L) [m/s]
    torque: np.ndarray  # commanded τ [N m]
    armed: np.ndarray
    tip_estimate: np.ndarray  # controller's ω̂(L)
    planner_states: list  # (t, state) whenever the planner's state changed
    root_moment: np.ndarray = None  # true EI ω''(0) [N m]
    root_moment_estimate: np.ndarray = None
    tip_rate_estimate: np.ndarray = None
    predicting: np.ndarray = None  # estimator without tracker data
    valve: np.ndarray = None  # spool command

    # The names of the schedule-driven loop's results (flexarm_experiments.sim_loop).
    tau = _alias("torque")
    tip_true = _alias("tip_deflection")
    tip_est = _alias("tip_estimate")
    root_moment_true = _alias("root_moment")
    root_moment_est = _alias("root_moment_estimate")
    tip_rate_true = _alias("tip_deflection_rate")
    tip_rate_est = _alias("tip_rate_estimate")

    @property
    def e(self):
        return self.theta_d - self.theta

    def rmse_deg(self, mask=None) -> float:
        e = self.e if mask is None else self.e[mask]
        return math.degrees(float(np.sqrt(np.mean(e * e))))


def make_rig_loop(
    plant_params: ArmParams,
    controller_params: ArmParams,
    config: ControllerConfig,
    planner=None,
    theta0: float = 0.0,
    seed: int = 0,
    n_modes: int = 4,
    noise=None,
    delays: LoopDelays = LoopDelays(),
    hardware=None,
    hydraulics=None,
) -> "RigLoop":
    """A RigLoop on the simulator's plant (:class:`flexarm_sim.plant.PlantCore`) with the
    hardware description (flexarm_driver.hardware; None: the shipped file) for the plant, the
    drivers' decoding and the controller's linkage, as the graph loads it; ``noise=None``: the
    simulator's sensor noise, ``"ideal"``: none (the paper's ideal sensing; the encoder's counts remain)."""
    from flexarm_driver.hardware import load_hardware
    from flexarm_sim.plant import PlantCore, SensorNoise

    if noise is None:
        noise = SensorNoise()
    elif noise == "ideal":
        noise = SensorNoise(encoder=0.0, encoder_velocity=0.0, force=0.0, tracker=0.0)
    if hardware is None:
        hardware = load_hardware()
    kw = {} if hydraulics is None else {"hydraulics": hydraulics}
    plant = PlantCore(
        plant_params,
        actuator=config.actuation,
        dt=config.dt,
        n_modes=n_modes,
        theta0=theta0,
        geometry=hardware.linkage,
        wire=hardware.wire,
        noise=noise,
        seed=seed,
        **kw,
    )
    return RigLoop(plant, controller_params, config, planner, delays)


class RigLoop:
    """One simulated rig: plant + drivers' decoding + controller core (+ a planner core)."""

    def __init__(
        self,
        plant,
        controller_params: ArmParams,
        config: ControllerConfig,
        planner=None,
        delays: LoopDelays = LoopDelays(),
    ):
        self.plant = plant  # flexarm_sim.plant.PlantCore
        self.wire: WireConfig = plant.wire
        self.ctrl = ControllerCore(controller_params, config, plant.geometry)
        if plant.actuator != config.actuation:
            raise ValueError(
                f"plant actuator {plant.actuator!r} does not match the controller's actuation {config.actuation!r}"
            )
        self.planner = planner
        self.delays = delays.validate()
        self._joints = collections.deque()  # (joint tuple, tick time) on their way to the controller
        self._joint_latest = None
        self._miss = np.random.default_rng(delays.seed)
        self.dt = plant.dt
        self._counter = 0
        self._force = None
        self._tips = collections.deque()
        self._tip_latest = None  # newest (ω, t_recv, stamp) the controller has
        self._plans = collections.deque()  # (arrival time, stamp, t, p, v, a)
        self._k = 0
        self.theta_T = math.nan

    # ----------------------------------------------------------------- driver side
    def _decode(self, frames, line, t):
        w = self.wire
        joint = None
        for can_id, data in frames:
            try:
                if can_id == w.load_cell_id:
                    s = decode_load_cell(can_id, data, w)
                    self._force = s.force if (s.valid and not s.saturated) else None
                elif can_id == w.encoder_id:
                    s = decode_encoder(can_id, data, w)
                    if s.valid and not s.saturated:
                        joint = (s.theta, s.theta_dot)
            except WireFormatError:
                pass  # counted by the drivers; here a lost sample
        tip = None
        if line is not None and joint is not None:
            try:
                ts = decode_tracker_line(line)
                if ts.beam_ok:
                    # the line is in the tracker's frame: to base_link with the plant's tracker pose
                    x, _, z = self.plant.tracker_pose.to_base((ts.x, ts.y, ts.z))
                    tip = tip_deflection(x, z, joint[0])
            except WireFormatError:
                pass
        return joint, tip

    def _send(self, out, t):
        self._counter = (self._counter + 1) & 0x0F
        w = self.wire
        if self.plant.actuator == "hydraulic":
            data = encode_valve(out.valve if out.armed else 0.0, self._counter, out.armed, w)
            self.plant.on_command_frame(w.valve_id, data, t)
        else:
            data = encode_torque(out.tau, self._counter, True, w)
            self.plant.on_command_frame(w.torque_id, data, t)

    def _joint_for_controller(self, joint, effort, t):
        """(joint tuple, joint_new) the controller gets at tick t: the sample of ``joint_ticks``
        ago, or in a missed cycle the one it already has (received when it came)."""
        d = self.delays
        if d.joint_ticks == 0 and d.missed_sample_fraction == 0.0:
            return ((joint[0], joint[1], effort, t, t) if joint is not None else None), joint is not None
        self._joints.append(((joint[0], joint[1], effort) if joint is not None else None, t))
        ready = None
        if not (d.missed_sample_fraction > 0.0 and self._miss.random() < d.missed_sample_fraction):
            while len(self._joints) > d.joint_ticks:
                sample, ts = self._joints.popleft()
                if sample is not None:
                    ready = (sample, ts)
        if ready is not None:
            (theta, theta_dot, eff), ts = ready
            self._joint_latest = (theta, theta_dot, eff, t, ts)
            return self._joint_latest, True
        return self._joint_latest, False

    # ----------------------------------------------------------------- the run
    def run(
        self, duration_s: float, targets=(), record: bool = True, faults=(), tip_forces=(), payload_steps=()
    ) -> LoopResult:
        """Run ``duration_s``; ``targets``: [(t [s], θ_T [rad]), ...] sent to the planner;
        ``faults``: [(t0, t1, name), ...] plant faults (``flexarm_sim.plant.BOOL_FAULTS``) on in [t0, t1);
        ``tip_forces``: [(t0, t1, F [N]), ...] a tip force (``Disturbances.tip_force``) in [t0, t1);
        ``payload_steps``: [(t, ΔM [kg]), ...] the payload is the nominal + ΔM from t on."""
        n = int(round(duration_s / self.dt))
        pipe = collections.deque()
        targets = sorted(targets)
        ti = 0
        keys = (
            "t",
            "theta",
            "theta_dot",
            "theta_d",
            "theta_T",
            "w",
            "wd",
            "tau",
            "armed",
            "we",
            "rm",
            "rme",
            "wde",
            "pred",
            "valve",
        )
        rec = {k: np.full(n, np.nan) for k in keys}
        sub = int(round(0.1 / self.dt))
        states = []
        last_state = None
        hist = collections.deque(maxlen=self.delays.planner_input_ticks + 1)
        out = None
        for i in range(n):
            k = self._k
            t = k * self.dt
            if faults:
                on = {name: False for _, _, name in faults}
                for t0, t1, name in faults:
                    on[name] = on[name] or t0 <= t < t1
                for name, v in on.items():
                    setattr(self.plant.faults, name, v)
            if tip_forces:
                self.plant.disturbances.tip_force = sum(F for t0, t1, F in tip_forces if t0 <= t < t1)
            for ts, dM in payload_steps:
                if ts <= t:
                    self.plant.disturbances.payload_change = dM
            frames, line, truth = self.plant.sample(t)
            joint, tip = self._decode(frames, line, t)
            effort = None
            if joint is not None and self._force is not None:
                effort = float(moment_arm(joint[0], self.plant.geometry)) * self._force
            self._tips.append((tip, t))
            tip_in = None
            if len(self._tips) > self.delays.tip_ticks:
                w, tw = self._tips.popleft()
                tip_in = (w, tw, tw) if w is not None else None  # the sample time identifies it
            # Keep the newest tip the controller has (as the node does), through beam losses.
            if tip_in is not None:
                self._tip_latest = tip_in
            tip_for_ctrl = self._tip_latest
            if self.planner is not None:
                hist.append((joint, effort, tip_in, t))
                while ti < len(targets) and targets[ti][0] <= t:
                    self.theta_T = float(targets[ti][1])
                    self.planner.request_target(self.theta_T, t)
                    ti += 1
                old = hist[0]
                if old[2] is not None:
                    self.planner.on_tip_deflection(old[2][0], None, old[3])
                if k % sub == 0:
                    if old[0] is not None:
                        self.planner.on_joint_state(
                            old[0][0], old[0][1], old[1] if old[1] is not None else math.nan, old[3]
                        )
                    self.planner.on_torque(self.ctrl.tau_cmd, t)
                    res = self.planner.tick(t)
                    if res.state != last_state:
                        states.append((t, res.state))
                        last_state = res.state
                    if res.segment is not None:
                        s = res.segment
                        self._plans.append(
                            (
                                t + self.delays.transport_delay_s,
                                res.stamp_s,
                                s.t,
                                s.theta_d,
                                s.theta_d_dot,
                                s.theta_d_ddot,
                            )
                        )
            while self._plans and self._plans[0][0] <= t + 1e-12:
                _, stamp, tt, p, v, a = self._plans.popleft()
                self.ctrl.set_trajectory(stamp, tt, p, v, a, now=t)
            j, joint_new = self._joint_for_controller(joint, effort, t)
            late = self.delays.late_cycle_fraction > 0.0 and self._miss.random() < self.delays.late_cycle_fraction
            if not late or out is None:
                out = self.ctrl.step(t, j, tip_for_ctrl, False, joint_new)
                if self.ctrl.command(out)[0] is not None:  # what the node sends
                    pipe.append(out)
            if len(pipe) > self.delays.command_ticks:
                self._send(pipe.popleft(), t)
            self.plant.advance(t)
            self._k += 1
            if record:
                rec["t"][i] = t
                rec["theta"][i] = truth.theta
                rec["theta_dot"][i] = truth.theta_dot
                rec["theta_d"][i] = out.theta_d if out.armed else truth.theta
                rec["theta_T"][i] = self.theta_T
                rec["w"][i] = truth.tip_deflection
                rec["wd"][i] = truth.tip_deflection_rate
                rec["tau"][i] = out.tau
                rec["armed"][i] = out.armed
                est = out.estimate
                rec["we"][i] = est.tip_deflection if est is not None else math.nan
                rec["rm"][i] = truth.root_moment
                rec["rme"][i] = est.root_moment if est is not None else math.nan
                rec["wde"][i] = est.tip_deflection_rate if est is not None else math.nan
                rec["pred"][i] = est.predicting if est is not None else True
                rec["valve"][i] = out.valve
        return LoopResult(
            rec["t"],
            rec["theta"],
            rec["theta_dot"],
            rec["theta_d"],
            rec["theta_T"],
            rec["w"],
            rec["wd"],
            rec["tau"],
            rec["armed"].astype(bool),
            rec["we"],
            states,
            rec["rm"],
            rec["rme"],
            rec["wde"],
            rec["pred"].astype(bool),
            rec["valve"],
        )


@dataclasses.dataclass(frozen=True)
class Plan:
    """A plan message: knots at ``stamp_s + t`` (the trajectory contract, docs/CONTRACTS.md)."""

    stamp_s: float
    t: np.ndarray
    theta_d: np.ndarray
    theta_d_dot: np.ndarray
    theta_d_ddot: np.ndarray
    state: str = "moving"

    @property
    def segment(self):
        return self


class SchedulePlanner:
    """A fixed reference θ_d(t) = schedule(t) (controller tests and benchmarks), published
    as one plan with every 10 ms a knot, as an open-loop planner would."""

    def __init__(self, schedule, duration_s: float, knot_s: float = 0.01):
        t = np.arange(0.0, duration_s + knot_s, knot_s)
        self.plan = Plan(0.0, t, *(np.asarray(a, dtype=float) for a in schedule(t)))

    def request_target(self, theta_T, now_s):
        return True, ""

    def on_joint_state(self, *a):
        return True

    def on_tip_deflection(self, *a):
        return True

    def on_torque(self, *a):
        return True

    def tick(self, now_s):
        return self.plan
