"""Bag playback core (ROS-free): messages of a bag at their recorded timing.

:class:`Player` walks a bag (clean or crash-cut, via
:func:`flexarm_bag.bag_reader.iter_bag`) and calls ``publish(msg)`` for each
message when its time comes: message k of the selection is due
``(t_k − t_0)/rate`` seconds after playback start, where t_0 is the bag's start
time plus ``start_offset``. ``clock(ns)`` is called with the bag time every
``clock_period`` of *bag* time (for /clock and ``use_sim_time`` consumers) and
before the first message, as ``ros2 bag play --clock`` does. With ``loop`` the
bag restarts after its last message (bag time then jumps back, as with
``ros2 bag play --loop``). Deadlines are absolute (no drift accumulates); a
late message is published at once and counted in ``late``.
"""

from __future__ import annotations

import itertools
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable, Optional

from flexarm_bag.bag_reader import BagError, BagMessage, bag_start_ns, iter_bag


@dataclass
class PlaybackStats:
    published: int = 0
    late: int = 0  # published more than 1 ms after its due time
    max_lateness: float = 0.0  # s
    loops: int = 0
    clock_ticks: int = 0


class Player:
    def __init__(
        self,
        path,
        publish: Callable[[BagMessage], None],
        *,
        clock: Optional[Callable[[int], None]] = None,
        rate: float = 1.0,
        loop: bool = False,
        topics: Optional[Iterable[str]] = None,
        exclude: Iterable[str] = (),
        start_offset: float = 0.0,
        clock_period: float = 0.01,
        stop_event: Optional[threading.Event] = None,
    ):
        if not (rate > 0 and rate < 1e6):
            raise ValueError(f"rate must be > 0, got {rate}")
        if not start_offset >= 0:
            raise ValueError(f"start_offset must be >= 0 s, got {start_offset}")
        if not clock_period > 0:
            raise ValueError("clock_period must be > 0 s")
        self.path = Path(path)
        self.publish = publish
        self.clock = clock
        self.rate = float(rate)
        self.loop = bool(loop)
        self.topics = None if topics is None else list(topics)
        self.exclude = set(exclude)
        self.start_offset = float(start_offset)
        self.clock_period_ns = int(clock_period * 1e9)
        self.stop_event = stop_event or threading.Event()
        self.stats = PlaybackStats()
        self.t0_ns = bag_start_ns(self.path) + int(self.start_offset * 1e9)

    def _messages(self):
        for m in iter_bag(self.path, self.topics):
            if m.timestamp >= self.t0_ns and m.topic not in self.exclude:
                yield m

    def _wait_until(self, deadline: float) -> bool:
        """Sleep to a monotonic deadline; False if stopped meanwhile."""
        while True:
            rem = deadline - time.monotonic()
            if rem <= 0:
                return True
            if self.stop_event.wait(min(rem, 0.05)):
                return False

    def run(self) -> PlaybackStats:
        """Play (blocking) until the end (or forever with loop) or ``stop_event``."""
        while not self.stop_event.is_set():
            it = self._messages()
            first = next(it, None)  # opening the bag must not make the first message late
            if first is None:
                raise BagError(
                    f"{self.path}: no messages to play (topics {self.topics}, start_offset {self.start_offset} s)"
                )
            start = time.monotonic()
            next_clock = None
            for m in itertools.chain([first], it):
                bag_ns = m.timestamp
                due = start + (bag_ns - self.t0_ns) * 1e-9 / self.rate
                # /clock ticks of bag time between the previous message and this one
                if self.clock is not None:
                    if next_clock is None:
                        self.clock(self.t0_ns)
                        self.stats.clock_ticks += 1
                        next_clock = self.t0_ns + self.clock_period_ns
                    while next_clock <= bag_ns:
                        if not self._wait_until(start + (next_clock - self.t0_ns) * 1e-9 / self.rate):
                            return self.stats
                        self.clock(next_clock)
                        self.stats.clock_ticks += 1
                        next_clock += self.clock_period_ns
                if not self._wait_until(due):
                    return self.stats
                late = time.monotonic() - due
                if late > 1e-3:
                    self.stats.late += 1
                self.stats.max_lateness = max(self.stats.max_lateness, late)
                self.publish(m)
                self.stats.published += 1
            if not self.loop:
                break
            self.stats.loops += 1
        return self.stats
