"""The controller's /diagnostics status: armed or safe and why, the plan's age, loop timing.

Built from the core's ``status()``, the cycle's output and the node's input supervision; the
node only publishes it (1 Hz, and at once on a change of state or of the kind of fault).
"""

from __future__ import annotations

import math
import time

from diagnostic_msgs.msg import DiagnosticStatus, KeyValue

from flexarm_node.safe_state_log import SafeStateLog, log_lines

from . import laws

REFUSAL_NOTE_S = 2.0  # a refused plan stays on /diagnostics this long [s, wall]
REFUSAL_DIAG_S = 0.1  # a refusal goes to /diagnostics at once at most this often [s, wall]


class TrajectoryWatch:
    """When the last plan was taken (ROS time) and the last refusal (wall time, text)."""

    def __init__(self, warn_timeout_s: float):
        self.warn_timeout_s = warn_timeout_s
        self.last_ros = None
        self.refusal_wall, self.refusal_text = -1e9, ""
        self.stale = False
        self._refusal_said = -1e9

    def accepted(self, ros_now: float) -> None:
        if ros_now > 0.0:  # sim time before the first /clock is 0: no age to judge from yet
            self.last_ros = ros_now

    def refused(self, why: str) -> bool:
        """True if /diagnostics should say it now (at most 10 Hz: a flood of bad plans is no
        diagnostics storm)."""
        self.refusal_wall, self.refusal_text = time.monotonic(), why
        if self.refusal_wall - self._refusal_said <= REFUSAL_DIAG_S:
            return False
        self._refusal_said = self.refusal_wall
        return True

    def update(self, ros_now: float) -> bool:
        self.stale = self.last_ros is not None and ros_now - self.last_ros > self.warn_timeout_s
        return self.stale

    def age_text(self, ros_now: float) -> str:
        return f"{ros_now - self.last_ros:.3f}" if self.last_ros is not None else "-"

    def notes(self, ros_now: float, theta_d: float) -> list[str]:
        notes = []
        if self.stale:
            notes.append(
                f"no /desired_trajectory for {ros_now - self.last_ros:.2f} s: "
                f"reference at rest at the last plan's end (theta_d {math.degrees(theta_d):.3f} deg)"
            )
        if time.monotonic() - self.refusal_wall < REFUSAL_NOTE_S:
            notes.append(f"/desired_trajectory refused, previous reference kept: {self.refusal_text}")
        return notes


def controller_status(
    node_name: str,
    lifecycle: str | None,
    out,
    failed: bool,
    core_status: dict,
    timing_summary: dict,
    config,
    trajectory: TrajectoryWatch,
    ros_now: float,
    guard,
) -> DiagnosticStatus:
    """``lifecycle``: None when active, else the state's name; ``out``: the last cycle's output
    (None: no cycle yet, or it failed: ``failed``); ``guard``: the InputGuard."""
    st = DiagnosticStatus(name=f"flexarm_control: {node_name}", hardware_id="flexarm")
    if lifecycle is not None:
        st.level, st.message = DiagnosticStatus.ERROR, f"{lifecycle} (lifecycle): no commands"
    elif out is None:
        st.level = DiagnosticStatus.ERROR
        st.message = "safe state: control cycle failed" if failed else "starting"
    elif out.armed:
        notes = []
        if out.estimate is not None and out.estimate.predicting:
            notes.append(f"tracker beam lost {out.estimate.tip_age:.2f} s: estimator predicting")
        notes += trajectory.notes(ros_now, out.theta_d)
        if guard.wrong_type:
            notes.append("wrong-type publisher(s): " + "; ".join(guard.wrong_type))
        notes += guard.notes()
        st.level = DiagnosticStatus.WARN if notes else DiagnosticStatus.OK
        st.message = "; ".join(["armed"] + notes)
    else:
        st.level = DiagnosticStatus.ERROR
        st.message = "safe state (valve closed / holding): " + "; ".join(out.reasons + guard.notes())
    kv = [KeyValue(key=k, value=f"{v:.6g}" if isinstance(v, float) else str(v)) for k, v in timing_summary.items()]
    if out is not None and out.armed:
        kv += [
            KeyValue(key="tau_Nm", value=f"{out.tau:.3f}"),
            KeyValue(key="e_deg", value=f"{math.degrees(out.e):.5f}"),
            KeyValue(key="estimator_predicting", value=str(bool(out.estimate and out.estimate.predicting))),
        ]
    values = {
        "law": config.law,
        "actuation": config.actuation,
        "estimator": config.estimator,
        "trajectories": str(core_status["trajectory_count"]),
        "trajectories_ignored": str(core_status["trajectories_ignored"]),
        "last_trajectory_error": core_status["last_trajectory_error"],
        "trajectory_age_s": trajectory.age_text(ros_now),
        "foreign_publishers": "; ".join(guard.wrong_type) or "none",
        "second_sources": "; ".join(guard.sources.foreign) or "none",
        "e_stop": guard.e_stop_text(),
    }
    st.values = kv + [KeyValue(key=k, value=v) for k, v in values.items()]
    return st


class StateReport:
    """Whether a cycle changed the state /diagnostics shows (armed, the kinds of fault, a stale
    plan, the estimator predicting): then it is published at once, not on every changing figure
    (no 1 kHz diagnostics storm); and the console's lines on entering and leaving the safe state
    (flexarm_node.safe_state_log: throttled, flapping summarised)."""

    def __init__(self):
        self.last = (None, ())
        self._safe_log, self._console_armed = SafeStateLog(), None

    @property
    def failed(self) -> bool:
        """The last cycle ended unarmed: with no output (the node's out None), its cycle failed;
        before the first cycle, False ("starting")."""
        return self.last[0] is False

    def update(self, out, trajectory_stale: bool, core_status, logger) -> bool:
        """True if /diagnostics should go out now; ``core_status()``: the core's status()."""
        kinds = tuple(r.split("(")[0] for r in out.reasons) if out is not None else ("exception",)
        predicting = bool(out is not None and out.armed and out.estimate is not None and out.estimate.predicting)
        armed = bool(out is not None and out.armed)
        state = (armed, kinds + (("trajectory stale",) if trajectory_stale else ()) + (("predicting",) * predicting))
        changed = state != self.last
        self.last = state
        if armed != self._console_armed or self._safe_log.pending:
            self._console_armed = armed
            status = core_status()
            reasons = status["reasons"] if out is not None else ["control cycle failed"]
            # Wall time: flapping is about the console, whatever the clock of the graph.
            log_lines(logger, self._safe_log.update(time.monotonic(), armed, reasons, status["latched"]))
        return changed


def startup_line(node_name: str, config, arm_params, loop_mode: str) -> str:
    """What the node says at start: law, actuation, loop, gains and the sampled-loop bound."""
    c, g = config, config.gains
    i_m_min = laws.min_hub_inertia(g.K_p, g.K_d, c.dt, c.delay_steps, c.max_fast_pole_radius)
    damped = c.law == "pde" and (c.cancel_fraction != 1.0 or c.pde_K_i != 0.0)
    return (
        f"{node_name}: law={c.law} actuation={c.actuation} estimator={c.estimator} loop={loop_mode} "
        f"at {1.0 / c.dt:.0f} Hz; K_p={g.K_p:g} K_d={g.K_d:g} alpha={g.alpha:g} I_m={arm_params.I_m:g} "
        f"kg m^2 (sampled-loop bound I_m >= {i_m_min:.1f})"
        + (f"; damped: cancel_fraction={c.cancel_fraction:g} K_i={c.pde_K_i:g}" if damped else "")
    )
