"""Plausibility of sensor streams and single-source checks, ROS-free (drivers and controller).

A frame with a valid CRC is only well-formed; these checks ask whether it can be
what the sensor measured (issue 12):

* :class:`ContinuityGate`: a joint sample must follow from the last accepted one
  within what the arm can do (hub speed and acceleration bounded from the
  model: :func:`joint_bounds`), its velocity field must agree with the position
  difference, and its stamp must be after the last one.  A stream that jumps
  and then stays self-consistent (a re-zeroed encoder) is taken again only
  after ``relock_time`` of continuity: a short burst of wrong samples never is.
* :class:`CounterWindow`: the 4-bit rolling counter must advance by 1..``window``
  (a few lost frames); a repeat is a duplicate, anything further back is a
  replay (or a long gap) and is refused until the counter runs on from the new
  value for ``resync`` frames.
* :class:`StreamGate`: one DDS stream per topic.  rclpy 7.1 (Jazzy) gives no
  publisher GID in the message info (ros2/rclpy#1465, added after Jazzy), so a
  stream is followed by its order key (the per-writer
  ``publication_sequence_number``, or a header stamp): keys that do not run on
  from the locked stream are another writer's and are dropped; two streams whose
  keys interleave closely cannot be told apart, which the gate reports as
  ``ambiguous`` (the caller then goes to its safe state).
"""

from __future__ import annotations

import math
from dataclasses import dataclass


def joint_bounds(
    params, tau_limit: float, dynamic_factor: float = 2.0, end_stop_moment: float = 20000.0
) -> tuple[float, float]:
    """(max hub speed [rad/s], max hub acceleration [rad/s^2]) the arm can reach.

    Acceleration: the hub alone (I_m) under the full torque, the root moment
    (``dynamic_factor`` times the static (M g L + m g L / 2), the beam's pull at 0 deg)
    and an end-stop contact (``end_stop_moment``: issue 12 measured 17.5 kN m on the
    simulated stop); the beam can only slow it.  A real impact must not be taken for a
    forged step (the encoder would be dropped for ``relock_time``); a forged step of
    0.1 deg is still 3x beyond one sample's bound.  Speed: the velocity field's full
    scale (3.28 rad/s at 1e-4) is the hard bound; the acceleration does the work.
    """
    g = 9.81
    root = dynamic_factor * (params.M * g * params.L + 0.5 * params.m * g * params.L)
    return 3.2767, (tau_limit + root + end_stop_moment) / params.I_m


@dataclass
class GateVerdict:
    ok: bool
    reason: str = ""  # why refused (or "relocked ...")
    relocked: bool = False


class ContinuityGate:
    """Accept a joint sample (t, theta, theta_dot) only if it can follow the last accepted one."""

    def __init__(
        self,
        max_speed: float,
        max_accel: float,
        theta_margin: float = 2e-4,
        speed_margin: float = 0.01,
        relock_time: float = 0.5,
        max_gap: float = 0.05,
    ):
        self.max_speed = max_speed
        self.max_accel = max_accel
        self.theta_margin = theta_margin
        self.speed_margin = speed_margin
        self.relock_time = relock_time
        self.max_gap = max_gap  # beyond this silence the prediction is no longer tight
        self.last = None  # (t, theta, theta_dot) of the last accepted sample
        self._cand = None  # (t, theta, theta_dot) last refused sample
        self._cand_since = None  # stamp from which the refused samples were self-consistent
        self.refused = 0
        self.relocks = 0

    def reset(self) -> None:
        self.last = self._cand = self._cand_since = None

    def _follows(self, prev, t, theta, theta_dot) -> str:
        """'' if (t, theta, theta_dot) can follow prev, else why not."""
        t0, th0, thd0 = prev
        dt = t - t0
        if abs(theta_dot) > self.max_speed:
            return f"velocity {theta_dot:.3f} rad/s beyond {self.max_speed:.3f}"
        # No bound on the velocity step alone: an end-stop impact reverses the velocity within a
        # sample while the position stays continuous, and must not cost the encoder for
        # relock_time. The trapezoid prediction from both velocity fields catches what matters:
        # a position step the velocities do not explain, and a velocity field the positions
        # do not follow.
        pred = th0 + 0.5 * (thd0 + theta_dot) * dt
        tol = 0.5 * self.max_accel * dt * dt + self.theta_margin
        tol = min(tol, self.max_speed * dt + self.theta_margin)
        if abs(theta - pred) > tol:
            return (
                f"step {math.degrees(theta - th0):+.3f} deg in {dt * 1e3:.1f} ms not explained by the "
                f"velocity (predicted {math.degrees(pred - th0):+.4f} deg, tolerance {math.degrees(tol):.4f})"
            )
        return ""

    def check(self, t: float, theta: float, theta_dot: float, allow_relock: bool = True) -> GateVerdict:
        """allow_relock False (a second publisher on the topic): a jumped stream is never taken."""
        if not (math.isfinite(t) and math.isfinite(theta) and math.isfinite(theta_dot)):
            self.refused += 1
            return GateVerdict(False, "non-finite sample")
        if self.last is None:
            self.last = (t, theta, theta_dot)
            return GateVerdict(True)
        if t <= self.last[0]:
            self.refused += 1
            return GateVerdict(False, f"stamp {t:.6f} s not after the last accepted {self.last[0]:.6f} s")
        if t - self.last[0] > self.max_gap and self._cand is None:
            # After a silence (stale link) the arm may have moved anywhere the speed
            # bound allows: take the first sample, the consumer re-arms on it anyway.
            self.last = (t, theta, theta_dot)
            return GateVerdict(True)
        # A sample that runs on from the stream that jumped is that stream, however far the
        # tolerance from the last accepted sample has grown meanwhile (it grows with dt^2).
        on_cand = self._cand is not None and t > self._cand[0] and not self._follows(self._cand, t, theta, theta_dot)
        why = "continues the refused stream" if on_cand else self._follows(self.last, t, theta, theta_dot)
        if not why:
            self.last = (t, theta, theta_dot)
            self._cand = self._cand_since = None
            return GateVerdict(True)
        # Refused: is it a new stream that stays self-consistent (re-zeroed encoder)?
        if on_cand:
            if allow_relock and t - self._cand_since >= self.relock_time:
                self.relocks += 1
                step = theta - self.last[1]
                self.last = (t, theta, theta_dot)
                self._cand = self._cand_since = None
                return GateVerdict(
                    True,
                    f"relocked after {self.relock_time:.2f} s of a consistent stream "
                    f"{math.degrees(step):+.3f} deg away",
                    relocked=True,
                )
        else:
            self._cand_since = t
        self._cand = (t, theta, theta_dot)
        self.refused += 1
        return GateVerdict(False, why)


class CounterWindow:
    """4-bit rolling counter of one CAN producer: duplicates, gaps and replays."""

    def __init__(self, window: int = 4, resync: int = 3, modulo: int = 16):
        self.window = window
        self.resync = resync
        self.modulo = modulo
        self.last = None
        self.repeats = 0
        self._cand = None
        self._cand_run = 0

    def check(self, c: int) -> tuple[str, int]:
        """('ok' | 'repeat' | 'out_of_window', frames lost) for a frame with counter c."""
        if self.last is None:
            self.last = c
            return "ok", 0
        step = (c - self.last) % self.modulo
        if step == 0:
            self.repeats += 1
            return "repeat", 0
        if step <= self.window:
            self.repeats = 0
            self.last = c
            self._cand, self._cand_run = None, 0
            return "ok", step - 1
        # Behind (a replayed frame) or a jump beyond a few lost frames: refused until the
        # counter runs on from the new value (a real long gap resynchronises by itself).
        if self._cand is not None and (c - self._cand) % self.modulo == 1:
            self._cand_run += 1
        else:
            self._cand_run = 1
        self._cand = c
        if self._cand_run >= self.resync:
            self.last = c
            self.repeats = 0
            self._cand, self._cand_run = None, 0
            return "ok", 0
        return "out_of_window", 0


class StreamGate:
    """Follow one DDS writer's messages by their order key; drop the others'.

    ``key``: the message's ``publication_sequence_number`` (or a stamp, with
    ``window`` in its units).  A key in (last, last + window] continues the
    locked stream.  Anything else is another writer (or a replay) and is dropped; while the
    graph shows a second writer (``may_lock`` false), one whose keys come within ``window``
    of the locked stream's (or repeat its last) is about to cross it: ``ambiguous``.
    A key that skips ahead (a gap: lost messages, or another writer's key that
    happened to land just ahead) followed by keys between the one before the gap
    and the new one means the gate followed the wrong writer: it cannot tell them
    apart and sets ``ambiguous_until``.
    ``may_lock``: the caller's graph check says exactly one publisher, the allowed
    one, is on the topic: only then does the gate (re)lock onto a new stream
    (first message, or after ``relock_after`` of nothing accepted).
    """

    def __init__(self, window: float, relock_after: float, ambiguous_hold: float = 1.0):
        self.window = window
        self.relock_after = relock_after
        self.ambiguous_hold = ambiguous_hold
        self.last_key = None
        self.last_accept = None  # caller's clock [s]
        self.ambiguous_until = -math.inf
        self._jump = None  # (key before a gap, key after it, when)
        self.dropped = 0
        self.accepted = 0

    def ambiguous(self, now: float) -> bool:
        return now < self.ambiguous_until

    def check(self, key: float, now: float, may_lock: bool) -> tuple[bool, str]:
        stale = self.last_accept is None or now - self.last_accept > self.relock_after
        if self.last_key is None or (stale and may_lock and not (self.last_key < key <= self.last_key + self.window)):
            if not may_lock:
                self.dropped += 1
                return False, "no single allowed publisher on the graph: not locked"
            self.last_key, self.last_accept = key, now
            self.accepted += 1
            return True, "locked"
        if self.last_key < key <= self.last_key + self.window:
            if key - self.last_key > 1:
                self._jump = (self.last_key, key, now)
            elif self._jump is not None and now - self._jump[2] > self.ambiguous_hold:
                self._jump = None
            self.last_key, self.last_accept = key, now
            self.accepted += 1
            return True, ""
        self.dropped += 1
        if not may_lock and self.last_key - self.window <= key <= self.last_key:
            # A second writer is on the graph and its keys run within the window of the locked
            # stream: it is about to cross it (or did: a repeated key), after which the two
            # could no longer be told apart. Said before that happens.
            self.ambiguous_until = now + self.ambiguous_hold
            return False, (
                "another writer's keys run within the window of the locked stream: sources cannot be told apart"
            )
        # Only right after the gap: the wrongly followed writer's successor keys come at once,
        # a slower writer far behind falls into an old gap only by chance.
        if self._jump is not None and self._jump[0] < key < self._jump[1] and now - self._jump[2] < 0.05:
            self.ambiguous_until = now + self.ambiguous_hold
            return False, "another writer's keys interleave with the locked stream: sources cannot be told apart"
        return False, "not from the locked stream"


class RateGate:
    """A scalar stream (the tip deflection) may change by at most ``max_rate`` * dt + ``margin``
    between accepted samples; a stream that jumped is taken again after ``relock_time`` of
    self-consistent samples (as :class:`ContinuityGate`)."""

    def __init__(self, max_rate: float, margin: float, relock_time: float, max_gap: float):
        self.max_rate = max_rate
        self.margin = margin
        self.relock_time = relock_time
        self.max_gap = max_gap
        self.last = None
        self._cand = None
        self._cand_since = None

    def reset(self) -> None:
        self.last = self._cand = self._cand_since = None

    def _follows(self, prev, t, x) -> bool:
        return t > prev[0] and abs(x - prev[1]) <= self.max_rate * (t - prev[0]) + self.margin

    def check(self, t: float, x: float) -> GateVerdict:
        if self.last is None or (t - self.last[0] > self.max_gap and self._cand is None):
            self.last = (t, x)
            return GateVerdict(True)
        on_cand = self._cand is not None and self._follows(self._cand, t, x)
        if not on_cand and self._follows(self.last, t, x):
            self.last = (t, x)
            self._cand = self._cand_since = None
            return GateVerdict(True)
        if on_cand:
            if t - self._cand_since >= self.relock_time:
                step = x - self.last[1]
                self.last = (t, x)
                self._cand = self._cand_since = None
                return GateVerdict(
                    True,
                    f"relocked after {self.relock_time:.2f} s of a consistent stream {step * 1e3:+.1f} mm away",
                    relocked=True,
                )
        else:
            self._cand_since = t
        self._cand = (t, x)
        dt = t - self.last[0]
        return GateVerdict(
            False,
            f"step {(x - self.last[1]) * 1e3:+.1f} mm in {dt * 1e3:.1f} ms beyond "
            f"{(self.max_rate * dt + self.margin) * 1e3:.2f} mm",
        )


class ReadLateness:
    """How late a stamped stream is being read, without trusting the two clocks to agree.

    A frame's stamp comes from the sender's clock (the socketcand host's, the plant's world),
    its reading from this node's. Their difference is transport delay plus an unknown clock
    offset; its floor (the least difference seen, allowed to rise ``drift`` seconds per
    second so clock drift is followed) is the delay of a reader keeping up. Lateness is the
    difference above that floor: a reader that fell behind (a backlog in the socket) reads
    frames late by the backlog, whatever the clocks say. :meth:`reset` on a new connection
    (a new sender clock).

    The offset can also step (the sender's or this host's clock set, a stray stamp), which
    the floor must not follow at the drift's pace (a 30 ms step withheld 30 s of frames):

    * a difference more than ``jump`` below the floor is taken as the new floor only once
      the differences have stayed that low for ``settle`` seconds (one stray stamp is not);
    * lateness above ``jump`` that persists for ``rebase`` seconds is a step too: a backlog
      drains within a few reads of a reader that keeps reading; the floor moves to the least
      difference of that spell. ``steps`` counts both.
    """

    def __init__(self, drift: float = 1e-3, jump: float = 5e-3, settle: float = 0.05, rebase: float = 0.25):
        self.drift, self.jump, self.settle, self.rebase = float(drift), float(jump), float(settle), float(rebase)
        self.steps = 0
        self.reset()

    def reset(self) -> None:
        self._floor: float | None = None
        self._t_floor = 0.0
        self._spell: tuple[bool, float, float] | None = None  # (below?, since [s], least difference)

    def update(self, stamp: float, now: float) -> float:
        """Lateness [s] (>= 0) of a frame stamped ``stamp`` read at ``now`` (both seconds)."""
        offset = now - stamp
        if self._floor is None:
            self._floor, self._t_floor = offset, now
            return 0.0
        floor = self._floor + self.drift * max(now - self._t_floor, 0.0)
        self._t_floor = now
        below, above = offset < floor - self.jump, offset > floor + self.jump
        if not (below or above):
            self._spell = None
        else:
            spell = self._spell
            if spell is None or spell[0] != below:
                spell = (below, now, offset)
            spell = (below, spell[1], min(spell[2], offset))
            if now - spell[1] >= (self.settle if below else self.rebase):
                self.steps += 1
                self._floor, self._spell = spell[2], None
                return max(offset - spell[2], 0.0)
            self._spell = spell
            if below:  # not the floor yet: on time
                self._floor = floor
                return 0.0
        if offset <= floor:
            self._floor = offset
            return 0.0
        self._floor = floor
        return offset - floor
