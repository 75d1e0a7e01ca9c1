"""Publications a real-time loop hands to a thread of its own, as ros2_control's controllers use
realtime_tools' RealtimePublisher: the loop never waits on DDS for what is not its command.

A DDS publish can block: at start-up a writer matching the readers of a node just discovered
held the controller's loop thread 325 ms in ``publish(/diagnostics)`` (faulthandler dump of
``bench_realtime --graph sim_process --rt``), the sensors went stale and the valve tripped.
The command itself still leaves from the loop (it is the loop's output); the copies for the
recorder and the planner, the estimate, the reference and /diagnostics go through here.

:meth:`PublishQueue.publish` appends to a bounded FIFO (order kept per publisher); a worker
thread drains it every ``period`` seconds. A full queue drops the new message and counts it
(``dropped``); :meth:`PublishQueue.call` runs a function on the worker (several requests before
it runs are one call). Not started, both act at once in the caller's thread.
"""

from __future__ import annotations

import collections
import threading
from typing import Callable


class PublishQueue:
    def __init__(self, node, capacity: int = 4096, period: float = 0.002, name: str = "publish_queue"):
        if capacity < 1 or not period > 0:
            raise ValueError(f"capacity {capacity} must be >= 1 and period {period} > 0")
        self._node, self.capacity, self.period, self.name = node, int(capacity), float(period), name
        self._queue: collections.deque = collections.deque()
        self._calls: dict[Callable, None] = {}  # insertion-ordered, one entry per function
        self._calls_lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.dropped = 0
        self.published = 0
        self.max_depth = 0

    @property
    def running(self) -> bool:
        return self._thread is not None

    def start(self) -> None:
        if self._thread is not None:
            return
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name=self.name, daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop the worker after it has sent what is queued (at most 1 s)."""
        thread, self._thread = self._thread, None
        if thread is None:
            return
        self._stop.set()
        if thread is not threading.current_thread():
            thread.join(timeout=1.0)
        self._drain()  # what a late caller queued while the worker was ending

    def publish(self, publisher, msg) -> bool:
        """Queue ``publisher.publish(msg)``; False when the queue was full (the message dropped)."""
        if self._thread is None:
            publisher.publish(msg)
            return True
        depth = len(self._queue)
        if depth >= self.capacity:
            self.dropped += 1
            return False
        self._queue.append((publisher, msg))
        if depth >= self.max_depth:
            self.max_depth = depth + 1
        return True

    def call(self, fn: Callable[[], None]) -> None:
        """Run ``fn()`` on the worker, once however often it was asked for before it ran."""
        if self._thread is None:
            fn()
            return
        with self._calls_lock:
            self._calls[fn] = None

    def status(self) -> dict:
        return {"published": self.published, "dropped": self.dropped, "max_depth": self.max_depth}

    def _run(self) -> None:
        while not self._stop.wait(self.period):
            if not self._drain():
                return
        self._drain()

    def _drain(self) -> bool:
        """Send what is queued, then the calls; False once the node's context is down."""
        queue = self._queue
        try:
            while queue:
                publisher, msg = queue.popleft()
                publisher.publish(msg)
                self.published += 1
            if self._calls:
                with self._calls_lock:
                    calls, self._calls = list(self._calls), {}
                for fn in calls:
                    fn()
        except Exception as exc:  # noqa: BLE001 - the context going down at the process's end
            if not self._node.context.ok():
                queue.clear()
                return False
            self._node.get_logger().error(f"{self.name}: publish failed: {exc!r}", throttle_duration_sec=1.0)
        return True
