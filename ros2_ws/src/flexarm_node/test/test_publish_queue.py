"""PublishQueue: the caller never waits for a publish that blocks, order is kept, a full queue
drops and counts, calls coalesce, and without a worker everything happens at once; the control
loop's outputs go through it while the loop runs. StallDump names what held a loop."""

from __future__ import annotations

import subprocess
import sys
import threading
import time

import pytest
from rclpy.executors import SingleThreadedExecutor
from std_msgs.msg import Int64

from conftest import Counts
from conftest import wait_until as _wait
from flexarm_node.loop import ControlLoop
from flexarm_node.publish_queue import PublishQueue


class BlockingPublisher:
    """Records what it was given; each publish waits for ``release`` (a DDS send that blocks)."""

    def __init__(self):
        self.got, self.release, self.entered = [], threading.Event(), threading.Event()

    def publish(self, msg):
        self.entered.set()
        self.release.wait(10.0)
        self.got.append(msg)


def test_a_blocked_publish_holds_the_worker_not_the_caller_and_order_is_kept(node):
    q = PublishQueue(node, capacity=100, period=0.001)
    pub = BlockingPublisher()
    q.start()
    try:
        q.publish(pub, 0)
        assert pub.entered.wait(5.0)  # the worker is now stuck in the first publish
        t0 = time.perf_counter()
        accepted = [q.publish(pub, i) for i in range(1, 50)]
        assert all(accepted)
        took = time.perf_counter() - t0
        pub.release.set()
        assert _wait(lambda: len(pub.got) == 50)
    finally:
        q.stop()
    assert pub.got == list(range(50))
    assert q.status()["published"] == 50 and q.dropped == 0
    # 49 appends while the worker was blocked: well under the blocked time (the caller never waited)
    assert took < 1.0


def test_a_full_queue_drops_the_new_message_and_counts_it(node):
    q = PublishQueue(node, capacity=5, period=0.001)
    pub = BlockingPublisher()
    q.start()
    try:
        q.publish(pub, "first")
        assert pub.entered.wait(5.0)
        results = [q.publish(pub, i) for i in range(8)]
        assert results == [True] * 5 + [False] * 3
        assert q.dropped == 3 and q.max_depth == 5
        pub.release.set()
        assert _wait(lambda: len(pub.got) == 6)
    finally:
        q.stop()
    assert pub.got == ["first", 0, 1, 2, 3, 4]


def test_calls_coalesce_and_run_on_the_worker(node):
    q = PublishQueue(node, period=0.05)
    ran = []
    q.start()
    try:
        for _ in range(5):
            q.call(lambda: ran.append(threading.current_thread().name))
        f = lambda: ran.append("f")  # noqa: E731
        q.call(f)
        q.call(f)
        assert _wait(lambda: "f" in ran)
    finally:
        q.stop()
    # five distinct lambdas are five calls; the same function asked twice is one
    assert ran.count("f") == 1 and len(ran) == 6
    assert all(name == "publish_queue" for name in ran if name != "f")


def test_without_a_worker_it_publishes_and_calls_at_once(node):
    q = PublishQueue(node)
    got, ran = [], []

    class Pub:
        def publish(self, msg):
            got.append(msg)

    q.publish(Pub(), 1)
    q.call(lambda: ran.append(1))
    assert got == [1] and ran == [1]
    with pytest.raises(ValueError):
        PublishQueue(node, capacity=0)


def test_stop_sends_what_is_queued(node):
    q = PublishQueue(node, period=10.0)  # the worker would not wake by itself in this test
    got = []

    class Pub:
        def publish(self, msg):
            got.append(msg)

    q.start()
    for i in range(20):
        q.publish(Pub(), i)
    q.stop()
    assert got == list(range(20)) and not q.running


def test_the_loops_outputs_reach_a_subscriber_in_order_over_dds(node):
    """ControlLoop.publish in a thread-mode loop: queued while it runs, delivered in order."""
    got = []
    sub = node.create_subscription(Int64, "/pq_test", lambda m: got.append(m.data), 1000)
    pub = node.create_publisher(Int64, "/pq_test", 1000)
    timing, n = Counts(), [0]

    def cycle(scheduled):
        if n[0] < 200:
            loop.publish(pub, Int64(data=n[0]))
            n[0] += 1

    loop = ControlLoop(node, cycle, 1e-3, "thread", timing, lambda: 0.25)
    assert _wait(lambda: pub.get_subscription_count() >= 1)
    loop.start()
    executor = SingleThreadedExecutor(context=node.context)
    executor.add_node(node)
    try:
        end = time.monotonic() + 20.0
        while time.monotonic() < end and len(got) < 200:
            executor.spin_once(timeout_sec=0.05)
    finally:
        loop.stop()
        executor.remove_node(node)
        node.destroy_subscription(sub)
    assert got == list(range(200))
    assert timing.counts.get("publish_queue_dropped") == 0


def test_stall_dump_prints_the_stack_of_the_thread_that_held_the_loop():
    code = (
        "import time\n"
        "from flexarm_node.realtime import StallDump\n"
        "def held_here():\n"
        "    time.sleep(0.5)\n"
        "d = StallDump(0.05)\n"
        "d.kick()\n"
        "held_here()\n"
        "d.cancel()\n"
        "StallDump(0.0).kick()\n"  # off: nothing armed
        "time.sleep(0.2)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stderr.count("Timeout (0:00:00.050000)!") == 1, out.stderr
    assert "held_here" in out.stderr
