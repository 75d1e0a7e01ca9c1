"""The controller's input supervision: one allowed source per input, the sample gates, the e-stop.

Each input has one allowed publisher (``sources.*``, node names; docs/rig.md). A second one is
named on the console and on /diagnostics (``second_sources``); its /joint_states samples fail
the continuity gate (stamps, steps, velocity: flexarm_driver.plausibility) and are dropped;
while it is on /desired_trajectory no plan is followed. Tip samples must come in stamp order
and not from the future of the joint stream. /e_stop: any true engages it; it is released only
after its source published false and an acknowledgement found the arm at rest in its range.
"""

from __future__ import annotations

import math
import time

from flexarm_driver.plausibility import ContinuityGate, joint_bounds
from flexarm_node import topics
from flexarm_node.node_support import LogThrottle, SourceWatch, changed_foreign_publishers

from . import messages

INPUT_TYPES = topics.types(topics.JOINT_STATES, topics.TIP_DEFLECTION, topics.DESIRED_TRAJECTORY, topics.E_STOP)
NOTE_S = 2.0  # a refused input stays on /diagnostics this long [s, wall]


class InputGuard:
    def __init__(self, node, values: dict, arm_params, limits, timing, on_change):
        """``values``: the node's parameters (``sources.*``); ``timing``: counts the refusals;
        ``on_change()``: publish /diagnostics now (a new refusal, a source seen or gone)."""
        self._node, self._values, self._timing, self._on_change = node, values, timing, on_change
        self._log = node.get_logger()
        self._say = LogThrottle(1.0)  # refusal lines: at most one a second per kind
        self.sources = SourceWatch(
            node,
            {t: values[f"sources.{t.strip('/')}"] for t in INPUT_TYPES},
            INPUT_TYPES,
        )
        vmax, amax = joint_bounds(arm_params, limits.tau_limit)
        self._joint_gate = ContinuityGate(
            vmax, amax, relock_time=values["sources.relock_time"], max_gap=limits.joint_timeout
        )
        self._tip_last_stamp = None
        self.e_stop = False
        self.e_stop_released_by_source = False
        self._note, self._note_wall = "", -1e9
        self.wrong_type: list[str] = []  # publishers of another type on an input (they never match in DDS)
        for key in ("joint_states_refused", "tip_deflection_refused", "e_stop_releases_ignored"):
            timing.count(key, 0)

    # ---------------------------------------------------------------- sources
    def refresh(self) -> None:
        if self.sources.refresh():
            self._on_change()

    def check_wrong_type(self) -> None:
        """Look for a wrong-type publisher on an input (a timer, 1 Hz): it never matches in DDS,
        so only the graph shows it."""
        found = changed_foreign_publishers(self._node, INPUT_TYPES, self.wrong_type)
        if found is not None:
            self.wrong_type = found
            self._on_change()

    def _foreign_on(self, topic: str) -> str:
        return "; ".join(x for x in self.sources.foreign if x.startswith(topic))

    def trajectory_refusal(self) -> str:
        """Why no /desired_trajectory may be followed now ('' if it may): without a publisher
        GID the plans of two publishers cannot be told apart."""
        if self.sources.unallowed("/desired_trajectory"):
            return "second publisher on /desired_trajectory: " + self._foreign_on("/desired_trajectory")
        return ""

    def _refuse(self, key: str, why: str) -> None:
        self._timing.count(key)
        first = time.monotonic() - self._note_wall > NOTE_S
        topic = key.replace("_refused", "")
        self._note, self._note_wall = f"{topic} refused: {why}", time.monotonic()
        if self._say(key):
            self._log.warning(f"/{topic} sample refused: {why}")
        if first:
            self._on_change()

    # ---------------------------------------------------------------- sample intake
    def take_joint(self, msg, samples: "LatestSamples") -> bool:
        """A /joint_states message into ``samples`` if it parses and passes the gate (True: new sample)."""
        t = time.perf_counter()
        try:
            theta, theta_dot, effort = messages.joint_sample(msg)
        except ValueError:
            self._timing.count("joint_states_malformed")
            return False  # no update: staleness catches a stream of malformed samples
        stamp = messages.stamp_s(msg.header)
        if not self.joint_ok(stamp if stamp > 0 else t, theta, theta_dot):
            return False
        samples.put_joint(theta, theta_dot, effort, t, stamp)
        return True

    def take_tip(self, msg, samples: "LatestSamples") -> None:
        """A /tip_deflection message into ``samples`` if it parses, is finite and in stamp order."""
        t = time.perf_counter()
        try:
            w = messages.tip_sample(msg)
        except ValueError:
            self._timing.count("tip_deflection_malformed")
            return
        stamp = messages.stamp_s(msg.header)
        joint = samples.joint
        if self.tip_ok(stamp, joint[4] if joint is not None else None) and math.isfinite(w):
            samples.put_tip(w, t, stamp)

    # ---------------------------------------------------------------- sample gates
    def joint_ok(self, t: float, theta: float, theta_dot: float) -> bool:
        """Continuity gate on /joint_states (stamps, steps, velocity): drops a second source's samples."""
        if not (math.isfinite(theta) and math.isfinite(theta_dot)):
            return True  # the core's input check latches on it with the reason
        foreign = self.sources.present("/joint_states")
        # While a second publisher is on the graph, a stream that jumped is never taken again.
        v = self._joint_gate.check(t, theta, theta_dot, allow_relock=not foreign)
        if v.ok:
            if v.relocked:
                self._log.warning(f"/joint_states: {v.reason}")
            return True
        self._refuse("joint_states_refused", v.reason + (f" ({self._foreign_on('/joint_states')})" if foreign else ""))
        return False

    def tip_ok(self, stamp: float, joint_stamp: float | None) -> bool:
        """Tip samples in stamp order, not from the future of the joint stream (clock sanity)."""
        if stamp <= 0:
            return True  # unstamped (tests): judged on arrival time only
        if self._tip_last_stamp is not None and stamp <= self._tip_last_stamp:
            self._refuse(
                "tip_deflection_refused",
                f"stamp {stamp:.6f} s not after the last {self._tip_last_stamp:.6f} s (replay or a second source)",
            )
            return False
        if joint_stamp is not None and joint_stamp > 0 and stamp - joint_stamp > self._values["sources.tip_max_lag"]:
            self._refuse("tip_deflection_refused", f"stamp {stamp - joint_stamp:+.3f} s ahead of /joint_states")
            return False
        self._tip_last_stamp = stamp
        return True

    # ---------------------------------------------------------------- e-stop
    def on_e_stop(self, engaged: bool) -> None:
        if engaged:
            # From anyone: stopping is never refused.
            if not self.e_stop:
                self._log.error("e-stop engaged: safe state until released by its source and acknowledged")
            self.e_stop, self.e_stop_released_by_source = True, False
            return
        self.sources.refresh()
        if not self.sources.may_lock("/e_stop"):
            self._timing.count("e_stop_releases_ignored")
            self._log.error(
                f"/e_stop false ignored: it must come from the only /e_stop publisher, "
                f"{', '.join(self._values['sources.e_stop'])} ({'; '.join(self.sources.foreign) or 'none seen'})"
            )
            return
        self.e_stop_released_by_source = True
        if self.e_stop:
            self._log.warning("e-stop released by its source: waiting for ~/acknowledge_e_stop")

    def acknowledge_e_stop(self, core_verdict) -> tuple[bool, str]:
        """(success, message); ``core_verdict()``: '' if the core takes the release (the arm at
        rest in its range), else why not."""
        self.sources.refresh()
        if not self.e_stop:
            return True, "no e-stop to acknowledge"
        if not self.e_stop_released_by_source:
            return (
                False,
                f"refused: the e-stop source ({', '.join(self._values['sources.e_stop'])}) has not released /e_stop",
            )
        if self.sources.present("/e_stop"):
            return False, "refused: a second publisher on /e_stop: " + "; ".join(self.sources.foreign)
        why = core_verdict()
        if why:
            return False, f"refused: {why}"
        self.e_stop = False
        return True, "e-stop released: re-arms on the next healthy cycle, holding the measured angle"

    # ---------------------------------------------------------------- for /diagnostics
    def notes(self) -> list[str]:
        notes = []
        if self.sources.foreign:
            notes.append("second source(s), ignored: " + "; ".join(self.sources.foreign))
        if time.monotonic() - self._note_wall < NOTE_S:
            notes.append(self._note)
        if self.e_stop and self.e_stop_released_by_source:
            notes.append("e-stop released by its source: call ~/acknowledge_e_stop")
        return notes

    def e_stop_text(self) -> str:
        if not self.e_stop:
            return "clear"
        return "engaged" + (", released by its source: acknowledge" if self.e_stop_released_by_source else "")


class LatestSamples:
    """The newest accepted joint and tip samples, as the cycle hands them to the core."""

    def __init__(self, timing):
        self._timing = timing
        self.joint = None  # (theta, theta_dot, effort|None, t_recv perf_counter, stamp_s)
        self.tip = None  # (w, t_recv perf_counter, stamp_s)
        self._seq, self._seq_used = 0, -1
        timing.count("samples_skipped", 0)
        timing.count("cycles_without_new_joint_sample", 0)

    def put_joint(self, theta, theta_dot, effort, t_recv, stamp) -> None:
        self.joint = (theta, theta_dot, effort, t_recv, stamp)
        self._seq += 1

    def put_tip(self, w, t_recv, stamp) -> None:
        self.tip = (w, t_recv, stamp)

    def take(self, t0: float, ros_now: float):
        """(joint, tip, joint_new, t_recv of a new joint sample or None) for ControllerCore.step:
        receipt times on ROS time (t_recv = now - age, ages on perf_counter)."""
        joint, tip, j, new = self.joint, self.tip, None, False
        if joint is not None:
            seq = self._seq
            new = seq != self._seq_used
            if self._seq_used > 0 and seq - self._seq_used > 1:
                # Samples that arrived and were overwritten before a cycle used them.
                self._timing.count("samples_skipped", seq - self._seq_used - 1)
            self._seq_used = seq
            j = (joint[0], joint[1], joint[2], ros_now - (t0 - joint[3]), joint[4] if joint[4] > 0 else None)
        if not new:
            self._timing.count("cycles_without_new_joint_sample")
        # The sample's stamp identifies it: the estimator takes each tracker sample once.
        tp = (tip[0], ros_now - (t0 - _tip_taken(tip, joint)), tip[2]) if tip is not None else None
        return j, tp, new, (joint[3] if new else None)


def _tip_taken(tip, joint) -> float:
    """perf_counter time the tip sample counts as taken: its arrival, or earlier if its stamp lags
    the newest joint sample's (a delayed or flooded tracker stream is judged by its stamps)."""
    arrival = tip[1]
    if tip[2] > 0 and joint is not None and joint[4] > 0 and joint[4] - tip[2] > 0:
        return min(arrival, joint[3] - (joint[4] - tip[2]))
    return arrival
