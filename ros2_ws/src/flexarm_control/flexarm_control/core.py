"""The controller, ROS-free: one call per 1 kHz cycle.

:class:`ControllerCore` owns everything between the sensor samples and the
actuator command, for both laws (``law = "pde" | "pid"``), so the PDE
controller and the PID baseline share input handling, estimation, trajectory
interpolation, actuation, safety and timing. The ROS node
(:mod:`flexarm_control.controller_node`) only moves messages in and out.

Per cycle (:meth:`ControllerCore.step`):

1. safety on the inputs (stale / non-finite / out of range / e-stop);
2. estimator update with the newest encoder angle, the torque applied over
   the last step (load cell, or the last command in ideal-torque mode) and
   the tracker tip deflection (None during a beam loss);
3. reference from the interpolator;
4. the law -> tau, saturated to +-tau_limit; tracking-error check;
5. hydraulic mode: the force loop -> spool command.
Any fault -> safe output (valve 0; torque: a PD hold on the last trusted
angle with the holding torque as feed-forward, see :mod:`flexarm_control.safety`).
Outputs are always finite.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from flexarm_model import linkage
from flexarm_model.arm import ArmModel
from flexarm_node.config_params import param

from . import laws
from .actuation import ForceLoop, ForceLoopConfig
from .estimator import make_estimator
from .interpolator import TrajectoryError, TrajectoryInterpolator
from .safety import RestMonitor, SafetyLimits, SafetySupervisor, deg_param

LAWS = ("pde", "pid")
_PLAN_EPS = 1e-6  # s: stamps of one plan compare equal within this
ACTUATIONS = ("torque", "hydraulic")
ESTIMATORS = ("observer", "tip_mode")


@dataclass(frozen=True)
class ControllerConfig:
    """Everything the controller core runs with; the defaults are the SHIPPED values (what
    the graph runs). Profiles (config/controller_<name>.yaml, e.g. ``paper``) hold only
    deviations; :func:`flexarm_control.config.controller_config` applies them."""

    law: str = param(
        "pde",
        "control law: pde (paper eqs. 17-18) | pid (baseline, eq. 29); preset by the executable",
        read_only=True,
        choices=LAWS,
    )
    # s, nominal cycle
    dt: float = param(1e-3, "control rate", "Hz", name="rate_hz", read_only=True, ros="inverse", range=(10.0, 5000.0))
    gains: laws.PDEGains = field(default=laws.PDEGains(), metadata={"prefix": ""})  # K_p, K_d, alpha
    cancel_fraction: float = param(
        1.0,
        "PDE law: share of the dynamic root moment H cancels (1: the paper's eq. 18)",
        name="pde.cancel_fraction",
        read_only=True,
        range=(0.0, 1.0),
    )
    pde_K_i: float = param(
        0.0,
        "PDE law: integral gain on the hub error (0: the paper's law)",
        "N m/(rad s)",
        name="pde.K_i",
        read_only=True,
        range=(0.0, 1e7),
    )
    pid_K_p: float = param(laws.PAPER_PID_K_P, "PID proportional gain", "N m/rad", name="pid.K_p", range=(0.0, 1e8))
    pid_K_i: float = param(laws.PAPER_PID_K_I, "PID integral gain", "N m/(rad s)", name="pid.K_i", range=(0.0, 1e8))
    pid_K_d: float = param(laws.PAPER_PID_K_D, "PID derivative gain", "N m s/rad", name="pid.K_d", range=(0.0, 1e8))
    actuation: str = param(
        "torque",
        "torque: ideal-torque plant (/torque_command) | hydraulic: valve via the force loop",
        read_only=True,
        choices=ACTUATIONS,
    )
    estimator: str = param(
        "observer",
        "observer: modal Kalman filter | tip_mode: static + first mode from the tracker",
        read_only=True,
        choices=ESTIMATORS,
    )
    # Observer: random-walk rate of the hub-torque disturbance state (robustness to model
    # error against torque noise; 0: no disturbance state). Not used by tip_mode.
    sigma_bias: float = param(
        3e4,
        "observer: random-walk rate of the hub-torque disturbance state (0: none)",
        "N m/sqrt(s)",
        name="estimator.sigma_bias",
        read_only=True,
        range=(0.0, 1e7),
    )
    root_moment_content: str = param(
        "hub_reaction",
        "what the root-moment estimate contains (see laws.py)",
        read_only=True,
        choices=laws.ROOT_MOMENT_CONTENTS,
    )
    # K_d multiplies theta_dot: the encoder's own rate (model-free, what the
    # driver publishes) by default; True uses the observer's.
    use_estimated_theta_dot: bool = param(False, "feed K_d with the observer's theta_dot instead of the raw one")
    n_modes: int = param(4, "modes in the estimator's beam model", read_only=True, range=(1, 10))
    # Over DDS + CAN to the drive the measured loop delay is several ms (docs/control.md).
    delay_steps: int = param(3, "sensor-to-actuator delay assumed by the sampled-loop check", "cycles", range=(0, 50))
    max_fast_pole_radius: float = param(
        0.9, "refuse gains whose sampled fast hub pole lies beyond this radius", range=(0.01, 0.999)
    )
    force_loop: ForceLoopConfig = field(default=ForceLoopConfig(), metadata={"prefix": "force_loop."})
    limits: SafetyLimits = field(default=SafetyLimits(), metadata={"prefix": "safety."})
    blend_time: float = param(
        0.05, "replanning blend of the trajectory interpolator", "s", name="interp.blend_time", range=(0.002, 1.0)
    )
    stop_time: float = param(
        0.5,
        "the reference comes to rest this long after the last knot",
        "s",
        name="interp.stop_time",
        range=(0.01, 10.0),
    )
    # A plan that does not pass through the reference (a late SAC decision) is joined at the
    # first knot a blend reaches within this (the planners' steps of theta_d_dot: 0.87 rad/s^2).
    blend_max_accel: float = param(
        1.0,
        "joining a plan that does not pass through the reference: the blend's peak acceleration",
        "rad/s^2",
        name="interp.blend_max_accel",
        range=(0.01, 1000.0),
    )
    # rad/s: a plan (or the blend to it) faster than this is refused, not followed: a stale
    # stamp or a wild knot would otherwise become a jump of the reference (planners: 5 deg/s).
    max_reference_speed: float = deg_param(
        30.0,
        "refuse a /desired_trajectory whose knots, or the blend to its first "
        "knot, need a speed beyond this (the planners' limit is 5)",
        "deg/s",
        name="interp.max_speed_deg_s",
        range=(0.1, 1000.0),
    )
    # ideal-torque mode only
    safe_torque: str = param(
        "hold",
        "ideal-torque safe state: hold (holding torque at the last good angle) | zero",
        name="safety.safe_torque",
        choices=("hold", "zero"),
    )
    # Further estimator keyword arguments (tests, benchmarks); they override sigma_bias.
    estimator_options: dict = field(default_factory=dict, metadata={"ros": False})

    def estimator_kwargs(self) -> dict:
        base = {"sigma_bias": self.sigma_bias} if self.estimator == "observer" else {}
        return {**base, **self.estimator_options}

    def validate(self, params) -> "ControllerConfig":
        """Raise ValueError naming what is wrong (gains against the lemmas and the sampled loop)."""
        if self.law not in LAWS:
            raise ValueError(f"law must be one of {LAWS}, got {self.law!r}")
        if self.actuation not in ACTUATIONS:
            raise ValueError(f"actuation must be one of {ACTUATIONS}, got {self.actuation!r}")
        if self.estimator not in ESTIMATORS:
            raise ValueError(f"estimator must be one of {ESTIMATORS}, got {self.estimator!r}")
        if self.root_moment_content not in laws.ROOT_MOMENT_CONTENTS:
            raise ValueError(f"root_moment_content must be one of {laws.ROOT_MOMENT_CONTENTS}")
        if self.safe_torque not in ("hold", "zero"):
            raise ValueError("safe_torque must be 'hold' or 'zero'")
        if not (math.isfinite(self.dt) and 1e-5 <= self.dt <= 0.1):
            raise ValueError(f"dt = {self.dt} s outside [1e-5, 0.1]")
        if not (isinstance(self.n_modes, int) and 1 <= self.n_modes <= 10):
            raise ValueError("n_modes must be an integer in [1, 10]")
        if not (isinstance(self.delay_steps, int) and 0 <= self.delay_steps <= 50):
            raise ValueError("delay_steps must be an integer in [0, 50]")
        if not (math.isfinite(self.max_reference_speed) and self.max_reference_speed > 0):
            raise ValueError(f"max_reference_speed = {self.max_reference_speed} rad/s must be finite and > 0")
        if not (0 < self.max_fast_pole_radius < 1):
            raise ValueError("max_fast_pole_radius must be in (0, 1)")
        if not (math.isfinite(self.cancel_fraction) and 0.0 <= self.cancel_fraction <= 1.0):
            raise ValueError(f"pde.cancel_fraction = {self.cancel_fraction} must be in [0, 1]")
        if not (math.isfinite(self.pde_K_i) and self.pde_K_i >= 0.0):
            raise ValueError(f"pde.K_i = {self.pde_K_i} must be finite and >= 0")
        if self.cancel_fraction < 1.0 and self.root_moment_content != "hub_reaction":
            raise ValueError(
                "pde.cancel_fraction < 1 needs root_moment_content hub_reaction "
                "(the static moment it keeps is the model's hub reaction)"
            )
        if self.law == "pde":
            self.gains.validate(params.I_m, self.dt, self.delay_steps, self.max_fast_pole_radius)
            if self.cancel_fraction < 1.0 or self.pde_K_i > 0.0:
                # The lemmas assume the whole root moment cancelled; this law is certified on
                # the sampled loop with the link's modes instead (docs/control.md).
                laws.check_flexible_loop(
                    params,
                    self.gains.K_p,
                    self.gains.K_d,
                    self.pde_K_i,
                    self.cancel_fraction,
                    self.dt,
                    self.delay_steps,
                    self.n_modes,
                )
        else:
            laws.PIDLaw(self.pid_K_p, self.pid_K_i, self.pid_K_d, self.limits.tau_limit)
        self.force_loop.validate()
        self.limits.validate()
        # The torque-mode hold is a PD law too: the same lemmas and sampled-loop check.
        try:
            laws.PDEGains(self.limits.hold_K_p, self.limits.hold_K_d, self.gains.alpha).validate(
                params.I_m, self.dt, self.delay_steps, self.max_fast_pole_radius
            )
        except ValueError as exc:
            raise ValueError(f"safe-hold gains (safety.hold_K_p/K_d): {exc}") from exc
        return self


@dataclass
class CycleOutput:
    tau: float  # commanded hub torque [N m] (finite)
    valve: float  # spool command [-1, 1] (0 in the safe state; 0 in torque mode)
    armed: bool  # False -> safe state
    reasons: list  # why not armed (empty when armed)
    theta_d: float = math.nan
    theta_d_dot: float = math.nan
    theta_d_ddot: float = math.nan
    e: float = math.nan
    e_dot: float = math.nan
    estimate: object = None  # estimator.Estimate or None
    force_demand: float = math.nan  # N
    released: bool = False  # the hold ran blind too long: send nothing, the drive locks


class ControllerCore:
    def __init__(
        self, params, config: ControllerConfig = ControllerConfig(), geometry: linkage.LinkageGeometry | None = None
    ):
        """``geometry``: the cylinder linkage of the hardware description (flexarm_driver.hardware;
        None: the rig's, flexarm_model.linkage.DEFAULT_GEOMETRY), the force loop's r(theta)."""
        self.params = params
        self.config = config.validate(params)
        self.geometry = geometry if geometry is not None else linkage.DEFAULT_GEOMETRY
        # Holding torque for the safe state and the bumpless start: the
        # controller's own (nominal) model.
        self._model = ArmModel(params, n_modes=config.n_modes, dt=config.dt)
        self.estimator = make_estimator(
            config.estimator, params, config.n_modes, config.dt, **config.estimator_kwargs()
        )
        lim = config.limits
        self.interp = TrajectoryInterpolator(
            config.blend_time, config.stop_time, lim.theta_min, lim.theta_max, config.blend_max_accel
        )
        self.pid = laws.PIDLaw(config.pid_K_p, config.pid_K_i, config.pid_K_d, lim.tau_limit)
        self._pde_integral = laws.PIDLaw(0.0, config.pde_K_i, 0.0, lim.tau_limit)
        self.force_loop = ForceLoop(config.force_loop, self.geometry)
        self.safety = SafetySupervisor(lim)
        self.rest = RestMonitor(lim)
        self.tau_cmd = 0.0  # last torque command actually output
        self._theta_trusted = None
        self._e_stop_hold = False
        self._blind_since = None  # time the safe hold last had no fresh sample since (None: it has one)
        self._was_armed = False
        self._bumpless_torque = None  # measured torque to start from at the first armed cycle
        self._pending_traj = None
        self._last_est = None
        self._last_stamp = None
        self.last_trajectory_error = ""
        self.trajectory_count = 0
        self.trajectories_ignored = 0
        self._plan = None  # (time base, first knot time) of the last accepted message
        self._tip_sample = None  # id of the last tracker sample the estimator used

    # -- parameters changed at run time (already validated by the caller) --
    def set_gains(self, gains: laws.PDEGains) -> None:
        gains.validate(self.params.I_m, self.config.dt, self.config.delay_steps, self.config.max_fast_pole_radius)
        self.config = _replace(self.config, gains=gains)

    def set_pid_gains(self, K_p: float, K_i: float, K_d: float) -> None:
        new = laws.PIDLaw(K_p, K_i, K_d, self.config.limits.tau_limit)
        new.integral = self.pid.integral * (self.pid.K_i / K_i if K_i > 0 else 0.0)  # keep the torque bumpless
        self.pid = new
        self.config = _replace(self.config, pid_K_p=K_p, pid_K_i=K_i, pid_K_d=K_d)

    # -- inputs --
    def set_trajectory(self, t_start, times, positions, velocities=None, accelerations=None, now=None) -> str:
        """Hand a desired trajectory to the interpolator. Returns '' or the refusal reason.

        ``t_start`` is the plan's time base (docs/CONTRACTS.md): a message of an
        older plan, or of the current plan whose first knot is not newer than
        the last accepted one (a duplicate, or reordered), changes nothing and
        is counted in ``trajectories_ignored``.
        """
        try:
            t_first = float(t_start) + float(np.asarray(times, dtype=float).ravel()[0])
        except (TypeError, ValueError, IndexError):
            t_first = math.nan
        if self._plan is not None and math.isfinite(t_first):
            stamp0, first0 = self._plan
            if t_start < stamp0 - _PLAN_EPS:
                # A message of an older plan (late, or a stale stamp): said, and ignored.
                self.trajectories_ignored += 1
                self.last_trajectory_error = f"older plan (stamp {t_start:.3f} s, current plan {stamp0:.3f} s): ignored"
                return self.last_trajectory_error
            if abs(t_start - stamp0) <= _PLAN_EPS and t_first <= first0 + _PLAN_EPS:
                self.trajectories_ignored += 1  # the current plan again (duplicate, reordered)
                return ""
        try:
            if not self.interp.initialised:
                # Not armed yet: keep the newest until we know where the arm is.
                self._pending_traj = (t_start, times, positions, velocities, accelerations)
                return ""
            self._check_speed(t_start, times, positions, velocities, now)
            self.interp.set_trajectory(t_start, times, positions, velocities, accelerations, now)
            self.trajectory_count += 1
            self.last_trajectory_error = ""
            self._plan = (float(t_start), t_first)
            return ""
        except (TrajectoryError, ValueError) as exc:
            self.last_trajectory_error = str(exc)
            return str(exc)

    def _check_speed(self, t_start, times, positions, velocities, now) -> None:
        """Refuse a plan that needs a speed beyond max_reference_speed (TrajectoryError).

        Malformed arrays are left to the interpolator's checks (clearer messages)."""
        vmax = self.config.max_reference_speed
        t = np.asarray(times, dtype=float).ravel()
        p = np.asarray(positions, dtype=float).ravel()
        if p.size == 0 or t.size != p.size or not (np.all(np.isfinite(t)) and np.all(np.isfinite(p))):
            return
        if not math.isfinite(t_start) or (p.size > 1 and np.any(np.diff(t) <= 0)):
            return
        if np.any(p < self.interp.theta_min) or np.any(p > self.interp.theta_max):
            return  # the interpolator names the range violation
        deg = math.degrees
        if velocities is not None and len(velocities):
            v = np.asarray(velocities, dtype=float).ravel()
            if v.size == p.size and np.all(np.isfinite(v)) and np.max(np.abs(v)) > vmax:
                raise TrajectoryError(
                    f"knot velocity {deg(float(np.max(np.abs(v)))):.1f} deg/s beyond {deg(vmax):.1f} deg/s"
                )
        if p.size > 1:
            speed = float(np.max(np.abs(np.diff(p) / np.diff(t))))
            if speed > vmax:
                raise TrajectoryError(f"knots {deg(speed):.1f} deg/s apart beyond {deg(vmax):.1f} deg/s")
        now = t_start if now is None else float(now)
        tk = t_start + t
        keep = tk >= now + self.interp.blend_time
        k = int(np.argmax(keep)) if np.any(keep) else p.size - 1
        t_first = tk[k] if np.any(keep) else now + self.interp.blend_time
        p_now = self.interp.sample(now)[0]
        speed = abs(float(p[k]) - p_now) / (t_first - now)
        if speed > vmax:
            raise TrajectoryError(
                f"joining it needs {deg(speed):.1f} deg/s (theta_d {deg(p_now):.2f} -> {deg(float(p[k])):.2f} deg "
                f"in {t_first - now:.3f} s; stamp {t_start:.3f} s, now {now:.3f} s) beyond {deg(vmax):.1f} deg/s"
            )

    def note_refused_trajectory(self, why: str) -> None:
        """A plan refused before it reached the core (e.g. a malformed message): said in status()."""
        self.last_trajectory_error = str(why)

    def reference(self, t: float):
        """(theta_d, theta_d_dot, theta_d_ddot) the interpolator gives at time t [s]."""
        return self.interp.sample(t)

    def request_reset(self) -> None:
        self.safety.request_reset()

    def configure(self, config: ControllerConfig) -> None:
        """A new configuration at run time (a parameter set): validated, then gains, limits and
        loop tuning apply from the next cycle. Settings fixed at start-up (law, actuation,
        estimator, dt, model) must be unchanged; ValueError says which changed or why refused."""
        config = config.validate(self.params)
        fixed = ("law", "actuation", "estimator", "dt", "n_modes")
        changed = [k for k in fixed if getattr(config, k) != getattr(self.config, k)]
        if changed:
            raise ValueError(f"{', '.join(changed)} cannot change while running")
        old = self.config
        self.config = config
        self.safety.limits = config.limits
        self.force_loop.config = config.force_loop
        self.interp.blend_time = config.blend_time
        self.interp.stop_time = config.stop_time
        self.interp.theta_min = config.limits.theta_min
        self.interp.theta_max = config.limits.theta_max
        if (config.pid_K_p, config.pid_K_i, config.pid_K_d) != (old.pid_K_p, old.pid_K_i, old.pid_K_d):
            self.set_pid_gains(config.pid_K_p, config.pid_K_i, config.pid_K_d)

    def status(self) -> dict:
        """The supervisor's verdict and the plan bookkeeping, for the node's console and diagnostics."""
        st = self.safety.state
        return {
            "armed": st.armed,
            "latched": st.latched,
            "reasons": list(st.reasons),
            "fault_count": st.fault_count,
            "last_fault": self.safety.last_fault,
            # False until a sample passed every check: there is no angle to hold at yet
            "has_trusted_angle": self._theta_trusted is not None,
            "trajectory_count": self.trajectory_count,
            "trajectories_ignored": self.trajectories_ignored,
            "last_trajectory_error": self.last_trajectory_error,
        }

    def command(self, out: CycleOutput | None) -> tuple[float | None, float]:
        """(torque to send, valve) for a cycle's output; ``out`` None: the cycle failed (the last
        torque, valve closed). Torque None: send nothing, as before a first good sample there is
        no angle to hold at (the drive keeps what it holds). Never a non-finite number."""
        tau, valve = (self.tau_cmd, 0.0) if out is None else (out.tau, out.valve)
        tau, valve = (x if math.isfinite(x) else 0.0 for x in (tau, valve))
        if out is not None and not out.armed and (self._theta_trusted is None or out.released):
            return None, valve
        return tau, valve

    # -- the cycle --
    def step(
        self, now: float, joint, tip, e_stop: bool = False, joint_new: bool = True, loop_fault: str = ""
    ) -> CycleOutput:
        """One control cycle.

        now: controller clock [s] (same clock as trajectory times and the
        receipt times below). joint: (theta [rad], theta_dot [rad/s],
        measured torque [N m] or None, t_recv [s][, sensor stamp [s]]) or None;
        the stamp (if given) sets how many model steps the estimator takes. tip: (w(L) [m],
        t_recv [s]) or None. joint_new: False when no new encoder sample came
        since the last cycle (the estimator then only predicts). loop_fault: the loop's own
        timing fault (timing.LoopHealth), a transient reason for the safe state.
        """
        cfg = self.config
        self._e_stop_hold = bool(e_stop)
        self.rest.limits = cfg.limits
        if joint is not None and joint_new:
            self.rest.update(now, joint[0], joint[1])
        faults = self.safety.input_faults(now, joint, e_stop)
        if loop_fault:
            faults.append(loop_fault)
        if not faults and cfg.actuation == "hydraulic" and joint[2] is None:
            faults = ["load-cell torque missing from /joint_states (effort empty): no force loop feedback"]
        if not faults:
            theta, theta_dot, effort = joint[0], joint[1], joint[2]
            stamp = joint[4] if len(joint) > 4 else None
            tau_applied = self._applied_torque(effort)
            if not self._was_armed or not self.estimator.initialised:
                pass  # (re)initialised below once the supervisor agrees
            elif not joint_new and self._last_est is not None:
                est = self._last_est  # no new sample: nothing new to estimate from
            else:
                try:
                    est = self._estimate(theta, tau_applied, tip, now, self._steps_since(stamp), stamp)
                except ValueError as exc:
                    faults = [f"estimator: {exc}"]
        if faults:
            self.safety.decide(faults, e_stop)
            return self._safe_output(now, joint)
        if not self.safety.decide([], e_stop):
            return self._safe_output(now, joint)
        if not self._was_armed:
            self._arm(theta, theta_dot, effort, tau_applied, tip, now)
            self._last_stamp = stamp
            est = self._estimate(theta, tau_applied, tip, now, 1, stamp)
        self._last_est = est
        th_d, thd_d, thdd_d = self.interp.sample(now)
        th_dot_used = est.theta_dot if cfg.use_estimated_theta_dot else theta_dot
        e = th_d - theta
        e_dot = thd_d - th_dot_used
        rm = est.root_moment
        if cfg.law == "pde" and cfg.cancel_fraction < 1.0:
            # Partial cancellation (docs/control.md, profile damped): the static moment and
            # the disturbance state are cancelled, only a share b of the dynamic rest, so the
            # hub's K_d damps the link; the rigid inertia left on the hub is fed forward.
            rm = float(
                laws.partially_cancelled_moment(
                    rm,
                    -self._model.holding_torque(theta) + est.hub_disturbance,
                    cfg.cancel_fraction,
                    self.params.rigid_inertia,
                    thdd_d,
                )
            )
        if cfg.law == "pde":
            tau = float(
                laws.pde_torque(
                    th_d,
                    thd_d,
                    thdd_d,
                    theta,
                    th_dot_used,
                    rm,
                    est.tip_deflection,
                    cfg.gains,
                    self.params,
                    root_moment_content=cfg.root_moment_content,
                )
            )
            if cfg.pde_K_i > 0.0:
                if self._bumpless_torque is not None:
                    # Bumpless start: the integral takes up what the nominal static model
                    # misses of the torque that holds the arm (a heavier payload, a softer link).
                    self._pde_integral.reset(self._bumpless_torque - tau)
                tau += float(self._pde_integral.step(e, 0.0, cfg.dt))
        else:
            tau = float(self.pid.step(e, e_dot, cfg.dt))
        self._bumpless_torque = None
        lim = cfg.limits
        extra = []
        fault = self.safety.tracking_fault(e)
        if fault:
            extra.append(fault)
        if not math.isfinite(tau):
            extra.append("law produced a non-finite torque")
        if est.predicting and est.tip_age > lim.tip_loss_limit:
            extra.append(f"tracker beam lost for {est.tip_age:.2f} s > {lim.tip_loss_limit:.2f} s")
        valve = 0.0
        F_d = math.nan
        if not extra:
            tau = min(max(tau, -lim.tau_limit), lim.tau_limit)
            if cfg.actuation == "hydraulic":
                try:
                    F_meas = (effort if effort is not None and math.isfinite(effort) else tau_applied) / float(
                        linkage.moment_arm(theta, self.geometry)
                    )
                    valve = self.force_loop.step(tau, theta, theta_dot, F_meas, cfg.dt)
                    F_d = self.force_loop.force_demand
                except ValueError as exc:
                    extra.append(f"force loop: {exc}")
        if extra:
            self.safety.decide(extra, e_stop)
            return self._safe_output(now, joint)
        # Only a sample that passed every check of this cycle is one to hold at.
        self._theta_trusted = theta
        self.tau_cmd = tau
        return CycleOutput(tau, valve, True, [], th_d, thd_d, thdd_d, e, e_dot, est, F_d)

    # -- helpers --
    def _applied_torque(self, effort):
        # The load cell (r F) is what really acted; in ideal-torque mode the
        # plant applies the command, and a missing effort falls back to it.
        if effort is not None and math.isfinite(effort):
            return float(effort)
        return self.tau_cmd

    def _steps_since(self, stamp) -> int:
        # Plant steps between samples from their stamps; 1 when unknown. Capped:
        # a long gap is a stale fault anyway, not something to integrate across.
        n = 1
        if stamp is not None and self._last_stamp is not None:
            n = int(round((stamp - self._last_stamp) / self.config.dt))
            n = min(max(n, 1), 50)
        if stamp is not None:
            self._last_stamp = stamp
        return n

    def _estimate(self, theta, tau_applied, tip, now, n_steps=1, joint_stamp=None):
        """Estimator update. ``tip``: (w(L), t_recv[, sample stamp]); with a stamp, a sample
        is a measurement once: a cycle without a new one predicts (a tracker sample used again
        and again would pull the estimate toward a stale deflection), and is not a beam
        loss while the last sample is younger than ``tip_timeout``. A sample more than
        ``tip_fuse_lag`` behind the joint sample (``joint_stamp``) is not fused either."""
        lim = self.config.limits
        w = None
        fresh = False
        if tip is not None:
            w_val, t_tip = tip[0], tip[1]
            fresh = now - t_tip <= lim.tip_timeout and math.isfinite(w_val)
            sample = tip[2] if len(tip) > 2 else None
            lagging = (
                sample is not None
                and joint_stamp is not None
                and joint_stamp > 0
                and joint_stamp - float(sample) > lim.tip_fuse_lag
            )
            if fresh and not lagging and (sample is None or sample != self._tip_sample):
                w = w_val
                self._tip_sample = sample
        est = self.estimator.update(theta, tau_applied, w, now, n_steps)
        if w is None and fresh and est.predicting:
            est = dataclasses.replace(est, predicting=False, tip_age=max(now - tip[1], 0.0))
        return est

    def _arm(self, theta, theta_dot, effort, tau_applied, tip, now):
        """(Re)start bumplessly holding the measured angle."""
        self._blind_since = None
        self.interp.hold(theta)
        # Start from the torque that holds the arm: the load cell's (effort) when it reads one at
        # rest, else the nominal model's. Only a sample at rest tells the model's error apart from
        # motion: a re-arm mid-move (after a sensor gap) keeps what the estimator learnt at rest.
        lim = self.config.limits
        at_rest = math.isfinite(theta_dot) and abs(theta_dot) < lim.rest_speed
        measured = at_rest and effort is not None and math.isfinite(effort)
        tau_hold = float(effort) if measured else self._model.holding_torque(theta)
        w_rest = tip[0] if tip is not None and now - tip[1] <= lim.tip_timeout and math.isfinite(tip[0]) else None
        self.estimator.reset(
            theta,
            tau_applied,
            now,
            holding_torque=tau_hold if measured else None,
            tip_deflection=w_rest,
            at_rest=at_rest,
        )
        self.pid.reset(tau_hold)
        self._pde_integral.reset(0.0)
        self._bumpless_torque = tau_hold if measured else None
        self.force_loop.reset(0.0)
        self._was_armed = True
        self.tau_cmd = tau_applied
        self._plan = None  # after a (re)start the current plan may be joined again
        if self._pending_traj is not None:
            args, self._pending_traj = self._pending_traj, None
            try:
                self.interp.set_trajectory(*args, now=now)
                self.trajectory_count += 1
                self._plan = (float(args[0]), float(args[0]) + float(np.asarray(args[1], float).ravel()[0]))
            except (TrajectoryError, ValueError) as exc:
                self.last_trajectory_error = str(exc)

    def acknowledge_e_stop(self, now: float) -> str:
        """'' and a reset request if the arm is at rest inside its range, else why not."""
        why = self.rest.verdict(now)
        if not why:
            self.safety.request_reset()
        return why

    def _hold_sample(self, now, joint):
        """(theta, theta_dot) of a fresh, finite, in-range sample for the hold's PD, else None."""
        if joint is None:
            return None
        lim = self.config.limits
        theta, theta_dot, _, t_recv = joint[:4]
        if now - t_recv > lim.joint_timeout or not (math.isfinite(theta) and math.isfinite(theta_dot)):
            return None
        if not (lim.theta_min - lim.theta_margin <= theta <= lim.theta_max + lim.theta_margin):
            return None
        return theta, theta_dot

    def _safe_output(self, now=None, joint=None) -> CycleOutput:
        self._was_armed = False
        self.force_loop.reset(0.0)
        lim = self.config.limits
        tau, released = 0.0, False
        if self.config.safe_torque == "hold" and self._theta_trusted is not None:
            sample = self._hold_sample(now, joint) if now is not None else None
            if sample is not None or now is None:
                self._blind_since = None
            elif self._blind_since is None:
                self._blind_since = now
            released = self._blind_since is not None and now - self._blind_since > lim.hold_blind_time
            if self._e_stop_hold and sample is not None and abs(sample[1]) < 4.0 * lim.rest_speed:
                # E-stop (the operator's act, not a doubt about the sensors): hold where the arm
                # came to rest, so that a released valve does not drive it back to where the stop
                # began. Only a slow sample moves the target: a falling or bouncing arm is not
                # followed (that would leave the hold without stiffness).
                self._theta_trusted = sample[0]
            th0 = self._theta_trusted
            tau = float(self._model.holding_torque(th0))
            if sample is not None:
                # PD on the trusted angle: the feed-forward balances gravity there, the PD
                # makes it a stable equilibrium (the error clipped: a wrong sample that got
                # this far moves the torque by a bounded amount).
                e = min(max(th0 - sample[0], -lim.hold_error_limit), lim.hold_error_limit)
                # Bounded correction: an arm bouncing on its end stop gets damping, not 5 kN m.
                pd = lim.hold_K_p * e - lim.hold_K_d * sample[1]
                tau += min(max(pd, -lim.hold_torque_band), lim.hold_torque_band)
            tau = min(max(tau, -lim.tau_limit), lim.tau_limit)
        if not math.isfinite(tau):
            tau = 0.0
        self.tau_cmd = tau
        reasons = list(self.safety.state.reasons)
        if released:
            reasons.append(f"no fresh sample for {lim.hold_blind_time:g} s: the hold is released to the drive's lock")
        return CycleOutput(tau, 0.0, False, reasons, released=released)


def _replace(cfg, **kw):
    import dataclasses

    return dataclasses.replace(cfg, **kw)
