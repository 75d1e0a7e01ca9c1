"""subscribe_with_info under both executors a node may run (run.EXECUTORS): the callback gets the
message and its MessageInfo (the publication sequence number the source checks and the recorder's
gap count read), and a plain two-argument callback under the EventsExecutor is what it works
around (rclpy 7.1 ends that spin with a SystemError)."""

from __future__ import annotations

import random
import time

import pytest
import rclpy
from std_msgs.msg import Float64

from flexarm_node.loopback import loopback_context
from flexarm_node.node_support import subscribe_with_info
from flexarm_node.run import EXECUTORS, make_executor


@pytest.fixture
def ctx():
    # A domain of its own: the publisher's sequence numbers start at 1 with nobody else on it.
    with loopback_context(random.randint(150, 230)) as c:
        yield c


def _deliver(ctx, kind, callback, n=5):
    node = rclpy.create_node(f"info_test_{kind}", context=ctx, start_parameter_services=False)
    pub = node.create_publisher(Float64, "/info_test", 10)
    sub = subscribe_with_info(node, Float64, "/info_test", callback, 10)
    ex = make_executor(kind, ctx)
    ex.add_node(node)
    try:
        end = time.monotonic() + 10.0
        while pub.get_subscription_count() < 1 and time.monotonic() < end:
            ex.spin_once(timeout_sec=0.05)
        for k in range(n):
            pub.publish(Float64(data=float(k)))
        end = time.monotonic() + 10.0
        while time.monotonic() < end and len(getattr(callback, "got", [])) < n:
            ex.spin_once(timeout_sec=0.05)
    finally:
        ex.shutdown(timeout_sec=1.0)
        node.destroy_subscription(sub)
        node.destroy_node()


class _Recorder:
    def __init__(self):
        self.got = []

    def __call__(self, msg, info):
        self.got.append((msg.data, info.get("publication_sequence_number")))


@pytest.mark.parametrize("kind", EXECUTORS)
def test_the_callback_gets_message_and_sequence_number_under_each_executor(ctx, kind):
    cb = _Recorder()
    _deliver(ctx, kind, cb)
    assert [d for d, _ in cb.got] == [0.0, 1.0, 2.0, 3.0, 4.0]
    assert [s for _, s in cb.got] == [1, 2, 3, 4, 5]


def test_a_plain_two_argument_callback_is_what_the_events_executor_cannot_run(ctx):
    """The reason for the shim, checked against the installed rclpy: if this stops failing, the
    shim can go."""
    node = rclpy.create_node("info_test_plain", context=ctx, start_parameter_services=False)
    pub = node.create_publisher(Float64, "/info_test_plain", 10)
    node.create_subscription(Float64, "/info_test_plain", lambda msg, info: None, 10)
    ex = make_executor("events", ctx)
    ex.add_node(node)
    try:
        end = time.monotonic() + 10.0
        while pub.get_subscription_count() < 1 and time.monotonic() < end:
            ex.spin_once(timeout_sec=0.05)
        pub.publish(Float64(data=1.0))
        with pytest.raises(SystemError):
            end = time.monotonic() + 5.0
            while time.monotonic() < end:
                ex.spin_once(timeout_sec=0.05)
    finally:
        ex.shutdown(timeout_sec=1.0)
        node.destroy_node()


def test_log_throttle_lets_one_line_per_key_and_period_through(monkeypatch):
    from flexarm_node import node_support

    now = [100.0]
    monkeypatch.setattr(node_support.time, "monotonic", lambda: now[0])
    say = node_support.LogThrottle(1.0)
    assert say("a") and not say("a")
    assert say("b")  # another kind has its own budget
    now[0] += 0.999
    assert not say("a")
    now[0] += 0.002
    assert say("a") and not say("a")
