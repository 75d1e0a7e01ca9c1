"""The planner node's logic without ROS: inputs, target handling, staleness, one tick.

The node (:mod:`flexarm_planner.planner_node`) only converts messages and
calls this; the tests drive it directly.

* Measurements arrive with their receive time; a non-finite value is
  dropped (counted) rather than used, so a corrupt message never becomes a
  state the policy acts on.
* ``request_target`` validates θ_T (finite, inside [0°, 90°]); a refused target
  changes nothing — an ongoing move continues, a resting arm stays put —
  and the refusal is returned for the log and the diagnostics.
* ``tick`` returns the plan to publish (the trajectory contract,
  docs/CONTRACTS.md): the next 0.1 s of θ_d plus look-ahead (open-loop
  planners: the whole rest of the plan; SAC: the continuation of its
  command), with times relative to ``stamp_s``, the plan's own time base
  (the ROS time at which the move started), not the publish time. Repeated
  messages of one plan therefore describe the same curve, and a late, lost,
  duplicated or reordered message does not change the reference. With no
  target yet, or when an input the planner needs is stale (older than
  ``stale_timeout_s``) or missing, it returns a *hold* (θ_d constant at its
  last value, zero velocity and acceleration): a planner in doubt stops the
  reference where it is and reports an error, it never extrapolates. Before
  the first joint state it returns nothing (there is no safe angle to hold yet).
* An open-loop move the arm stopped following (over ``OFF_PLAN_RAD`` off the plan for
  ``OFF_PLAN_S`` of sample time: the controller held it in a safe state or an e-stop) ends
  there, said as an error: θ_d holds where the arm is until the next target. Its rest cannot
  be joined (the controller refuses a plan it would need a jump to follow), and resuming it
  by itself once the controller re-arms would start a motion nobody asked for.
* ``second_sources`` (the node's graph check, :meth:`configure`): while a publisher other than
  the allowed one is on a measured input, its samples cannot be told from the sensors'. No
  target is taken; a SAC move holds (it decides on the measurements); an open-loop move goes on
  along its plan, which needs no measurement, and is not ended as "off the plan".
"""

from __future__ import annotations

import collections
import dataclasses
import math
import time
from typing import Callable

import numpy as np

from .planners import (
    PLANNER_DT_S,
    THETA_DOT_MAX_RAD_S,
    Observation,
    Planner,
    PlannerError,
    Segment,
    make_planner,
    validate_angle,
)

OK, WARN, ERROR = 0, 1, 2


#: a sample stamped further ahead of the node's clock than this is timed on receipt instead
MAX_STAMP_AHEAD_S = 0.05
#: an open-loop move ends when the arm stays this far off its plan for this long (the controller's
#: tracking error in a move is under 1 deg, docs/control.md; a safe state mid-move leaves it tens)
OFF_PLAN_RAD, OFF_PLAN_S = math.radians(5.0), 1.0


def sample_time(stamp_s: float, now_s: float, max_ahead_s: float = MAX_STAMP_AHEAD_S) -> float:
    """When a sensor sample was taken: its stamp, which the tip rate is differenced on (receive
    times bunch up when a busy node drains its queue, so their differences are no rate); the
    receive time ``now_s`` when unstamped (0) or stamped beyond ``max_ahead_s`` ahead of it
    (a stamp from the future would never go stale)."""
    return stamp_s if 0.0 < stamp_s <= now_s + max_ahead_s else now_s


@dataclasses.dataclass
class _Sample:
    value: tuple
    t_s: float


@dataclasses.dataclass(frozen=True)
class TickResult:
    segment: Segment | None  # knots; ``segment.t`` relative to stamp_s [s]
    state: str  # waiting | idle | moving | settled | holding
    level: int  # OK / WARN / ERROR
    message: str
    stamp_s: float = math.nan  # the plan's time base [s, the caller's clock]
    n_interval: int = 0  # the first n knots are the interval decided now; the rest is look-ahead

    @property
    def interval(self) -> Segment | None:
        """The knots of the interval decided this tick (without the look-ahead)."""
        if self.segment is None:
            return None
        n = self.n_interval or self.segment.t.size
        s = self.segment
        return Segment(s.t[:n], s.theta_d[:n], s.theta_d_dot[:n], s.theta_d_ddot[:n])


class PlannerCore:
    """State machine of the planner node (ROS-free)."""

    def __init__(
        self,
        kind: str,
        params=None,
        policy: Callable | None = None,
        stale_timeout_s: float = 0.5,
        dt_s: float = PLANNER_DT_S,
        n_points: int = 10,
        theta_dot_max_rad_s: float = THETA_DOT_MAX_RAD_S,
        shaper_mode: str = "clamped",
        plan_lead_s: float = 0.5,
        off_plan_rad: float = OFF_PLAN_RAD,
        off_plan_s: float = OFF_PLAN_S,
    ) -> None:
        if not (math.isfinite(stale_timeout_s) and stale_timeout_s > 0):
            raise PlannerError(f"stale_timeout_s must be > 0, got {stale_timeout_s}")
        if not (math.isfinite(plan_lead_s) and 0.0 <= plan_lead_s <= 10.0):
            raise PlannerError(f"plan_lead_s must be in [0, 10] s, got {plan_lead_s}")
        # Open-loop plans start this long after their first message, so a message up to
        # this late still joins the plan exactly (SAC decides in closed loop: no lead).
        self.plan_lead_s = float(plan_lead_s)
        self.kind = str(kind).lower()
        self.stale_timeout_s = float(stale_timeout_s)
        self.dt_s = float(dt_s)
        self.n_points = int(n_points)
        self._make_planner = lambda: make_planner(
            self.kind,
            params=params,
            policy=policy,
            shaper_mode=shaper_mode,
            dt_s=dt_s,
            n_samples=n_points,
            theta_dot_max_rad_s=theta_dot_max_rad_s,
        )
        self.planner: Planner = self._make_planner()
        # Open-loop plans chain: a target that comes during a move is queued and starts,
        # at rest, where the current plan ends (offsets on the chain's time base).
        self._offset_s = 0.0
        self._queued: Planner | None = None
        self.joint: _Sample | None = None  # (θ, θ̇, effort)
        self.tip: _Sample | None = None  # (ω(L), ω̇(L))
        self.torque: _Sample | None = None  # (τ,)
        # Recent (t, ω(L)) for the fitted rate when /tip_deflection carries none.
        self._tip_hist: collections.deque = collections.deque(maxlen=256)
        self._tip_rate_fitted = False
        self.theta_hold = float("nan")  # θ_d when not moving [rad]
        self.theta_T = float("nan")
        self.moving = False
        self.dropped = collections.Counter()
        self.last_refusal = ""
        self.ticks = 0
        # The plan being published: its time base and, when holding, the hold's knot time.
        self.plan_stamp_s = math.nan
        self.hold_t_s = 0.0
        self._interrupted = False
        self.latencies_s: collections.deque = collections.deque(maxlen=200)
        self.off_plan_rad, self.off_plan_s = float(off_plan_rad), float(off_plan_s)
        self._off_plan_since = math.nan  # stamp of the first sample of the current spell off the plan
        self.moves_ended_off_plan = 0
        self.second_sources = ""  # publishers on a measured input other than the allowed ones

    # ----------------------------------------------------------------- inputs
    def on_joint_state(self, theta: float, theta_dot: float, effort: float, t_s: float) -> bool:
        vals = (float(theta), float(theta_dot), float(effort))
        if not all(math.isfinite(v) for v in vals[:2]):
            self.dropped["joint_states"] += 1
            return False
        self.joint = _Sample(vals, t_s)
        if not math.isfinite(self.theta_hold):
            # First angle seen: the reference holds here until a target arrives.
            self.theta_hold = min(max(vals[0], 0.0), math.pi / 2)
        return True

    def on_tip_deflection(self, deflection: float, rate: float | None, t_s: float) -> bool:
        w = float(deflection)
        if not math.isfinite(w):
            self.dropped["tip_deflection"] += 1
            return False
        if self._tip_hist and t_s < self._tip_hist[-1][0] - 1.0:
            self._tip_hist.clear()  # time jumped back (a restarted sim clock): a new series
        if not self._tip_hist or t_s > self._tip_hist[-1][0]:
            self._tip_hist.append((float(t_s), w))
        elif t_s == self._tip_hist[-1][0]:
            self._tip_hist[-1] = (float(t_s), w)  # the same instant again (a burst timed on receipt)
        else:
            return True  # older than the newest (reordered): neither fitted nor the latest
        self._tip_rate_fitted = rate is None or not math.isfinite(float(rate))
        # No rate in the message: fitted when the observation is formed (tip_rate()).
        self.tip = _Sample((w, math.nan if self._tip_rate_fitted else float(rate)), t_s)
        return True

    def tip_rate(self) -> float:
        """ω̇(L) for the observation: the message's, or the slope of a least-squares line through
        the samples of the planner's ``tip_rate_window_s`` (a SAC policy's: what its training env did)."""
        if self.tip is None:
            return math.nan
        if not self._tip_rate_fitted:
            return self.tip.value[1]
        from .observation import fitted_rate

        t_last = self._tip_hist[-1][0]
        pts = [p for p in self._tip_hist if p[0] >= t_last - self.planner.tip_rate_window_s + 1e-9]
        if len(pts) < 2:
            # Sparse samples: the last two, however far apart (the staleness check bounds them).
            pts = list(self._tip_hist)[-2:]
            if len(pts) < 2:
                return math.nan
        a = np.array(pts)
        return float(fitted_rate(a[:, 0], a[:, 1]))

    def on_torque(self, tau: float, t_s: float) -> bool:
        if not math.isfinite(float(tau)):
            self.dropped["torque_command"] += 1
            return False
        self.torque = _Sample((float(tau),), t_s)
        return True

    # ----------------------------------------------------------------- target
    def request_target(self, theta_T, now_s: float) -> tuple[bool, str]:
        """Start a move to θ_T [rad]; returns (accepted, message)."""
        try:
            target = validate_angle("target angle", theta_T)
        except PlannerError as exc:
            self.last_refusal = f"refused target: {exc}; nothing moves"
            return False, self.last_refusal
        if not math.isfinite(self.theta_hold) or self.joint is None:
            self.last_refusal = "refused target: no /joint_states received yet; nothing moves"
            return False, self.last_refusal
        if self.second_sources:
            self.last_refusal = (
                f"refused target: a second source on an input ({self.second_sources}): its samples cannot be "
                "told from the sensors'; nothing moves"
            )
            return False, self.last_refusal
        if self.moving and target == self.theta_T:
            # The same target again (a client retrying): restarting the move would
            # re-plan from rest at the current θ_d, a velocity step of the reference.
            return True, f"already moving to {math.degrees(target):.2f} deg"
        if self.moving and self.kind != "sac" and math.isfinite(self.plan_stamp_s) and not self._interrupted:
            # An open-loop plan cannot be left mid-way without exciting the link: the new
            # move follows on from the end of this one (replacing any queued move).
            nxt = self._make_planner()
            nxt.reset(self.planner.theta_T, target, self._observation())
            self._queued = nxt
            self.theta_T = target
            return True, (
                f"move to {math.degrees(target):.2f} deg queued: starts when the move to "
                f"{math.degrees(self.planner.theta_T):.2f} deg ends"
            )
        start = self.current_theta_d()
        self.planner.reset(start, target, self._observation())
        self._offset_s, self._queued = 0.0, None
        self.theta_T = target
        self.moving = True
        self._interrupted = False
        self.plan_stamp_s = math.nan  # a new plan: its time base is set by the next tick
        return True, (f"move {math.degrees(start):.2f} deg -> {math.degrees(target):.2f} deg with planner {self.kind}")

    def current_theta_d(self) -> float:
        if self.moving and self.kind == "sac":
            return float(self.planner.theta_d)
        return self.theta_hold

    # ------------------------------------------------------------------- tick
    def _stale(self, now_s: float) -> list[str]:
        need = {"joint_states": self.joint}
        if self.kind == "sac":
            need.update({"tip_deflection": self.tip, "torque_command": self.torque})
        return [name for name, s in need.items() if s is None or now_s - s.t_s > self.stale_timeout_s]

    def _observation(self) -> Observation:
        j = self.joint.value if self.joint else (math.nan,) * 3
        w = self.tip.value[0] if self.tip else math.nan
        tau = self.torque.value[0] if self.torque else math.nan
        return Observation(j[0], j[1], tau, w, self.tip_rate())

    def _hold(self, now_s: float, state: str, level: int, message: str, new: bool) -> TickResult:
        """A hold of θ_hold: one knot. ``new``: a new plan from now (the reference stops
        here); else the current plan's end, re-sent (the same curve, a no-op)."""
        if new or not math.isfinite(self.plan_stamp_s):
            self.plan_stamp_s, self.hold_t_s = float(now_s), 0.0
        t = np.array([self.hold_t_s])
        seg = Segment(t, np.array([self.theta_hold]), np.zeros(1), np.zeros(1))
        return TickResult(seg, state, level, message, self.plan_stamp_s)

    def tick(self, now_s: float) -> TickResult:
        self.ticks += 1
        if not math.isfinite(self.theta_hold):
            return TickResult(None, "waiting", WARN, "waiting for /joint_states")
        if not self.moving:
            return self._hold(now_s, "idle", OK, "holding; no target", new=False)
        stale = self._stale(now_s)
        # SAC decides on the measurements: with a second source on an input it holds as on stale ones.
        second = self.second_sources if self.kind == "sac" else ""
        if stale or second:
            self.theta_hold = self.current_theta_d()
            if self.kind != "sac" and math.isfinite(self.plan_stamp_s) and not self._interrupted:
                # Where the reference is now (not at the last tick): no step back. Only on the
                # first stale tick: from then on plan_stamp_s is the hold's, not the plan's.
                t_local = float(now_s) - self.plan_stamp_s - self._offset_s
                t_local = min(max(t_local, 0.0), self.planner.total_duration_s)
                self.theta_hold = float(self.planner.sample(np.array([t_local]))[0][0])
            self._interrupted = True
            if self.kind == "sac":
                self.planner.last_theta_d_dot = 0.0  # the hold stopped the reference
            return self._hold(
                now_s,
                "holding",
                ERROR,
                "; ".join(
                    ([f"input(s) stale or missing: {', '.join(stale)} (> {self.stale_timeout_s:g} s)"] if stale else [])
                    + ([f"a second source on an input ({second})"] if second else [])
                )
                + f": holding theta_d at {math.degrees(self.theta_hold):.3f} deg",
                new=True,
            )
        if self._interrupted:
            # After a hold mid-move the plan restarts from where θ_d stopped (a new plan).
            self._interrupted = False
            self.planner.reset(self.theta_hold, self.theta_T, self._observation())
            self.plan_stamp_s, self._offset_s, self._queued = math.nan, 0.0, None
        if self.kind == "sac":
            return self._tick_sac(now_s)
        off = self._arm_off_the_plan()
        if off is not None:
            return self._end_move_off_plan(now_s, off)
        return self._tick_open_loop(now_s)

    def _arm_off_the_plan(self) -> float | None:
        """How far [rad] the measured θ is off the open-loop plan once it has stayed over
        ``off_plan_rad`` off it for ``off_plan_s`` of sample time, else None. Compared where θ_d
        was at the sample's own stamp: a sample that waited in a queue is not a lag of the arm."""
        j = self.joint
        if j is None or not math.isfinite(self.plan_stamp_s) or self.second_sources:
            self._off_plan_since = math.nan  # a second source's samples say nothing of the arm
            return None
        t_local = min(max(j.t_s - self.plan_stamp_s - self._offset_s, 0.0), self.planner.total_duration_s)
        off = abs(j.value[0] - float(self.planner.sample(np.array([t_local]))[0][0]))
        if not off > self.off_plan_rad:
            self._off_plan_since = math.nan
            return None
        if not math.isfinite(self._off_plan_since):
            self._off_plan_since = j.t_s
        return off if j.t_s - self._off_plan_since >= self.off_plan_s else None

    def _end_move_off_plan(self, now_s: float, off: float) -> TickResult:
        """The arm stopped following the plan (the controller held it: a safe state, an e-stop):
        the rest of the plan cannot be joined from there, and resuming the move by itself once the
        controller re-arms would start a motion nobody asked for. The move ends; θ_d holds where
        the arm is until the next target."""
        deg = math.degrees
        theta = min(max(self.joint.value[0], 0.0), math.pi / 2)
        text = (
            f"move to {deg(self.theta_T):.2f} deg ended at {deg(theta):.2f} deg: the arm stayed over "
            f"{deg(self.off_plan_rad):g} deg off the plan for {self.off_plan_s:g} s ({deg(off):.1f} deg; the "
            "controller held it: a safe state or an e-stop); holding there, send the target again"
        )
        self.theta_hold, self.moving, self._queued, self._off_plan_since = theta, False, None, math.nan
        self.moves_ended_off_plan += 1
        self.last_refusal = text
        return self._hold(now_s, "holding", ERROR, text, new=True)

    def _tick_open_loop(self, now_s: float) -> TickResult:
        """CPT / ZV / ZVD: the whole rest of the plan (and of a queued move), on the plan's
        time base."""
        if not math.isfinite(self.plan_stamp_s):
            self.plan_stamp_s, self.hold_t_s, self._offset_s = float(now_s) + self.plan_lead_s, 0.0, 0.0
        t_plan = max(float(now_s) - self.plan_stamp_s, 0.0)
        t0 = time.perf_counter()
        try:
            if self._queued is not None and t_plan >= self._offset_s + self.planner.total_duration_s:
                self._offset_s += self.planner.total_duration_s
                self.planner, self._queued = self._queued, None
            t_local = t_plan - self._offset_s
            seg = self._shifted(self.planner.knots_from(t_local), self._offset_s)
            if self._queued is not None:
                nxt = self._shifted(self._queued.knots_from(0.0), self._offset_s + self.planner.total_duration_s)
                keep = nxt.t > seg.t[-1] + 1e-9
                seg = Segment(
                    *(
                        np.concatenate([a, b[keep]])
                        for a, b in zip(
                            (seg.t, seg.theta_d, seg.theta_d_dot, seg.theta_d_ddot),
                            (nxt.t, nxt.theta_d, nxt.theta_d_dot, nxt.theta_d_ddot),
                        )
                    )
                )
            self.theta_hold = float(self.planner.sample(np.array([max(t_local, 0.0)]))[0][0])
        except PlannerError as exc:
            self._interrupted = True
            return self._hold(now_s, "holding", ERROR, f"{exc}: holding theta_d", new=True)
        self.latencies_s.append(time.perf_counter() - t0)
        if self._queued is None and t_local >= self.planner.total_duration_s:
            self.moving = False
            # Later holds re-send the plan's last knot: the same curve, no new plan.
            self.theta_hold, self.hold_t_s = self.theta_T, float(seg.t[-1])
            return TickResult(
                seg, "settled", OK, f"move done at {math.degrees(self.theta_T):.2f} deg", self.plan_stamp_s, seg.t.size
            )
        return TickResult(
            seg, "moving", OK, f"moving to {math.degrees(self.theta_T):.2f} deg", self.plan_stamp_s, seg.t.size
        )

    @staticmethod
    def _shifted(seg: Segment, offset_s: float) -> Segment:
        return Segment(seg.t + offset_s, seg.theta_d, seg.theta_d_dot, seg.theta_d_ddot)

    def _tick_sac(self, now_s: float) -> TickResult:
        """SAC: this interval's decision plus the continuation of its command."""
        if self.planner.t_s == 0.0:
            self.plan_stamp_s, self.hold_t_s = float(now_s), 0.0
        t0 = time.perf_counter()
        try:
            seg = self.planner.step(self._observation())
            cont = self.planner.continuation()
        except PlannerError as exc:
            self.theta_hold = self.current_theta_d()
            self._interrupted = True
            self.planner.last_theta_d_dot = 0.0
            return self._hold(now_s, "holding", ERROR, f"{exc}: holding theta_d", new=True)
        self.latencies_s.append(time.perf_counter() - t0)
        n_interval = seg.t.size
        self.theta_hold = float(seg.theta_d[-1])
        if cont is not None:
            seg = Segment(
                *(
                    np.concatenate([a, b])
                    for a, b in zip(
                        (seg.t, seg.theta_d, seg.theta_d_dot, seg.theta_d_ddot),
                        (cont.t, cont.theta_d, cont.theta_d_dot, cont.theta_d_ddot),
                    )
                )
            )
        if self.planner.done():
            # SAC ends inside its reach band, where θ_d already holds (jumping to θ_T
            # would step the reference).
            self.moving = False
            self.hold_t_s = float(seg.t[-1])
            return TickResult(
                seg, "settled", OK, f"move done at {math.degrees(self.theta_T):.2f} deg", self.plan_stamp_s, n_interval
            )
        return TickResult(
            seg, "moving", OK, f"moving to {math.degrees(self.theta_T):.2f} deg", self.plan_stamp_s, n_interval
        )

    def count_dropped(self, topic: str) -> None:
        """A message of ``topic`` the node could not parse (said in status())."""
        self.dropped[topic] += 1

    def take_over(self, previous: "PlannerCore") -> None:
        """Start where ``previous`` (a core of another planner, being replaced at rest) stands:
        its latest measurements, the angle it holds and the second sources it knows of."""
        if previous.moving:
            raise ValueError("a planner cannot be replaced while a move is running")
        self.joint, self.tip, self.torque = previous.joint, previous.tip, previous.torque
        self.theta_hold, self.second_sources = previous.theta_hold, previous.second_sources

    def configure(self, *, stale_timeout_s: float | None = None, second_sources: str | None = None) -> None:
        """Settings that may change at run time (the node's parameter set; ``second_sources``: the
        graph check's lines naming publishers other than the allowed ones, "" for none)."""
        if second_sources is not None:
            self.second_sources = str(second_sources)
        if stale_timeout_s is not None:
            if not (math.isfinite(stale_timeout_s) and stale_timeout_s > 0):
                raise ValueError(f"stale_timeout_s = {stale_timeout_s} s must be finite and > 0")
            self.stale_timeout_s = float(stale_timeout_s)

    def status(self) -> dict:
        """What the node reports on /diagnostics."""
        p50, p99 = self.latency_percentiles_us()
        return {
            "planner": self.kind,
            "moving": self.moving,
            "theta_T": self.theta_T,
            "theta_d": self.current_theta_d(),
            "last_refusal": self.last_refusal,
            "moves_ended_off_plan": self.moves_ended_off_plan,
            "second_sources": self.second_sources,
            "dropped": dict(self.dropped),
            "step_latency_p50_us": p50,
            "step_latency_p99_us": p99,
        }

    def latency_percentiles_us(self) -> tuple[float, float]:
        if not self.latencies_s:
            return math.nan, math.nan
        a = np.array(self.latencies_s) * 1e6
        return float(np.percentile(a, 50)), float(np.percentile(a, 99))
