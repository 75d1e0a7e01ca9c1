"""ROS-free half of the tracker bridge: θ at a tracker sample's time, and the tip's
deflection across the link.

The tracker line and the encoder frame of one instant reach the bridge by different
paths (TCP against CAN → can_sensors → DDS), so a line often arrives before θ at its
time. :class:`TipMatcher` holds such samples until θ at their stamp is known, and gives
up only when the stream has moved on ``wait`` past them (on their own stamps: in
lock-step θ is late in wall time, by seconds on a loaded machine, but never in sim
time), or when θ and the lines have both stood still for ``stall_s`` of wall time (a
stopped graph: what waits is flushed).
"""

from __future__ import annotations

import bisect
import math
import threading
from collections import deque

#: stamps this close [s] are the same sample (socketcand frame timestamps have 1 us resolution)
STAMP_TOLERANCE = 1e-6


def tip_deflection(x: float, z: float, theta: float) -> tuple[float, float]:
    """(omega(L), along-link distance) of a tip at (x, ·, z) in base_link (REP-103: x forward,
    z up; the plane of motion is x-z) for hub angle theta: (-x sin + z cos, x cos + z sin)."""
    c, s = math.cos(theta), math.sin(theta)
    return -x * s + z * c, x * c + z * s


class ThetaHistory:
    """Recent (stamp [s], theta, theta_dot) samples for interpolation at a tracker stamp."""

    def __init__(self, size: int = 512):
        self.t: deque[float] = deque(maxlen=size)
        self.th: deque[float] = deque(maxlen=size)
        self.thd: deque[float] = deque(maxlen=size)
        self.lock = threading.Lock()

    def add(self, t: float, theta: float, theta_dot: float) -> None:
        with self.lock:
            if self.t and t <= self.t[-1]:
                if t == self.t[-1]:
                    return
                # time went back (sim restart): forget the old timeline
                self.t.clear()
                self.th.clear()
                self.thd.clear()
            self.t.append(t)
            self.th.append(theta)
            self.thd.append(theta_dot)

    def at(self, t: float, max_age: float, max_gap: float = math.inf) -> float | None:
        """theta at t, or None if the samples cannot answer it well enough.

        Interpolates only between samples at most ``max_gap`` apart (lost encoder
        samples around t would make a linear interpolation wrong on a vibrating arm);
        extrapolates at most ``max_age`` beyond the newest sample.
        """
        with self.lock:
            if not self.t:
                return None
            i = bisect.bisect_left(self.t, t)
            # Same sample: CAN frame stamps carry microseconds, tracker lines nanoseconds.
            for j in (i - 1, i):
                if 0 <= j < len(self.t) and abs(self.t[j] - t) <= STAMP_TOLERANCE:
                    return self.th[j]
            if 0 < i < len(self.t):
                t0, t1 = self.t[i - 1], self.t[i]
                if t1 - t0 > max_gap:
                    return None
                a = (t - t0) / (t1 - t0)
                return self.th[i - 1] + a * (self.th[i] - self.th[i - 1])
            if i == len(self.t) and t - self.t[-1] <= max_age:
                return self.th[-1] + self.thd[-1] * (t - self.t[-1])
            return None

    def newest(self) -> float | None:
        with self.lock:
            return self.t[-1] if self.t else None

    def oldest(self) -> float | None:
        with self.lock:
            return self.t[0] if self.t else None


class TipMatcher:
    """Tracker samples waiting for θ at their stamp (not thread-safe: the caller locks,
    so that resolving and publishing stay in order)."""

    def __init__(self, history: ThetaHistory, stall_s: float = 1.0):
        self.history = history
        self.stall_s = float(stall_s)
        self._pending: deque = deque()  # (item, t [s], wall time queued)
        self._theta_rx = -math.inf  # wall time of the last θ received

    def __len__(self) -> int:
        return len(self._pending)

    def add_theta(self, t: float, theta: float, theta_dot: float, wall: float) -> None:
        self.history.add(t, theta, theta_dot)
        self._theta_rx = wall

    def add(self, item, t: float, wall: float) -> None:
        self._pending.append((item, t, wall))

    def resolve(
        self, wall: float, wait: float, max_age: float, max_gap: float, force: bool = False
    ) -> list[tuple[object, float, float | None, str]]:
        """(item, t, theta, why) of the samples that are done waiting, in order; theta None
        where θ at t cannot be known, ``why`` then says so: "gap" (encoder samples around t
        missing), "evicted" (t older than the history kept), "late" (θ given up on)."""
        out = []
        newest = self.history.newest()
        oldest = self.history.oldest()
        theta_stopped = wall - self._theta_rx > self.stall_s
        t_last = self._pending[-1][1] if self._pending else -math.inf
        while self._pending:
            item, t, since = self._pending[0]
            if newest is not None and t <= newest + STAMP_TOLERANCE:
                theta = self.history.at(t, 0.0, max_gap)  # between encoder samples
                why = "" if theta is not None else ("evicted" if t < oldest - STAMP_TOLERANCE else "gap")
            elif force or t_last - t > wait or (theta_stopped and wall - since > self.stall_s):
                theta = self.history.at(t, max_age, max_gap)  # late θ: extrapolate a little, else none
                why = "" if theta is not None else "late"
            else:
                break
            self._pending.popleft()
            out.append((item, t, theta, why))
        return out
