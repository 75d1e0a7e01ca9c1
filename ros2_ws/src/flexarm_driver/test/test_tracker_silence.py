"""tracker_bridge: a half-open link (peer silent, socket open) is reconnected, judged on two clocks.

Silence counts only after a read that found no byte, and only when the node's ROS clock
(sim time in lock-step) and the wall clock both passed ``silence_timeout``. The node runs
in this process against a loopback TCP tracker of the test's; no wall-clock speed is
asserted, only what the node judged and did.
"""

import time

import pytest

from conftest import LoopbackServer
from conftest import wait_until as _wait
from flexarm_driver.tracker_core import LinkSilence
from flexarm_driver.wire import encode_tracker_line


def test_link_silence_needs_both_clocks():
    s = LinkSilence(0.03)
    s.heard(10.0, 100.0)
    assert not s.quiet(10.0, 101.0)  # sim paused (plant waiting), wall went on: not silent
    assert not s.quiet(10.5, 100.01)  # sim ahead of a briefly late stream: not silent
    assert s.quiet(10.031, 100.031)
    assert s.silent_for(10.031, 100.031) == pytest.approx((0.031, 0.031))
    s.heard(10.031, 100.031)
    assert not s.quiet(10.05, 100.05)
    # Sim time going back (a plant restart) is not silence either.
    assert not s.quiet(0.0, 101.0)


def test_link_silence_on_the_encoders_timeline():
    """With the encoder stream moving, silence is how far its stamps ran past the last line's:
    a ROS clock that jumps (a burst of /clock at a busy node) does not count."""
    s = LinkSilence(0.03)
    s.heard(10.0, 100.0, encoder_s=10.000)
    # /clock caught up by 50 ms at once, the wall clock 40 ms on, the encoder 2 ms past the last line.
    assert not s.quiet(10.05, 100.04, encoder_s=10.002, line_s=10.000)
    # The encoder 40 ms past the last line (the plant sends lines with its frames): silent.
    assert s.quiet(10.05, 100.04, encoder_s=10.040, line_s=10.000)
    assert s.silent_for(10.05, 100.04, encoder_s=10.040, line_s=10.000) == pytest.approx((0.040, 0.040))
    # The encoder standing still as well: the ROS clock decides (as above).
    assert s.quiet(10.031, 100.04, encoder_s=10.000, line_s=10.000)


class _Tracker(LoopbackServer):
    """A loopback tracker that sends lines only when told to (``send(n)``: n lines in one write
    to the newest connection) and otherwise keeps the socket open and silent (half-open). What
    the node judges then does not depend on how this process is scheduled."""

    def __init__(self):
        super().__init__()
        self.seq = 0

    def send(self, n: int) -> None:
        lines = []
        for _ in range(n):
            self.seq += 1
            lines.append(encode_tracker_line(self.seq, 1.0 + 1e-3 * self.seq, (4.5, 0.0, -0.1)))
        self.socks[-1].sendall(b"".join(lines))


@pytest.fixture
def bridge(in_process_graph):
    from flexarm_driver.tracker_bridge import TrackerBridgeNode

    tracker = _Tracker()

    def make(sim_time: bool, silence_timeout: float = 0.03):
        g = in_process_graph()
        # reconnect_period 30 s: a new connection's grace for its first byte, so only a link that
        # delivered and went silent is judged here.
        node = g.start(
            TrackerBridgeNode,
            {
                "tcp.port": tracker.port,
                "use_sim_time": sim_time,
                "reconnect_period": 30.0,
                "silence_timeout": silence_timeout,
                "autostart": True,
            },
        )
        helper = g.helper("silence_test")
        assert _wait(lambda: tracker.connections == 1 and node.connected)
        return node, helper

    try:
        yield make, tracker
    finally:
        tracker.close()


def _counters(node) -> dict:
    return node.status()["counters"]


def _lines(node) -> int:
    return _counters(node).get("lines_received", 0)


def _silence(node) -> tuple[float, float]:
    values = node.status()["values"]
    return tuple(float(values[f"last_silence_{k}_s"]) for k in ("ros", "wall"))


@pytest.mark.slow
def test_half_open_link_is_reconnected_on_wall_time(bridge):
    make, tracker = bridge
    node, _ = make(sim_time=False)  # the rig: the node's clock is wall time
    tracker.send(100)
    assert _wait(lambda: tracker.connections >= 2), "never reconnected"
    assert _counters(node)["silence_reconnects"] == 1 and _lines(node) == 100
    timeout = node.cfg.silence_timeout
    assert all(v > timeout for v in _silence(node)), _silence(node)
    assert "half-open" in node.status()["values"]["last_silence"]


@pytest.mark.slow
def test_a_descheduled_reader_with_bytes_waiting_does_not_reconnect(bridge):
    make, tracker = bridge
    # a timeout long enough for this test to take the core's lock before it runs out
    node, _ = make(sim_time=False, silence_timeout=0.3)
    tracker.send(1)
    assert _wait(lambda: _lines(node) == 1)
    # Stop the reader thread after a read that found no byte (it waits for the core's lock to
    # say so) for three silence timeouts while 1000 lines arrive in the socket: that empty
    # read is judged on when it happened, and the reader reads the lines before it may judge
    # silence again (judged on when the lock came free, it would reconnect and drop them).
    with node.lock:
        time.sleep(0.05)  # the reader's next read finds nothing and blocks on the lock
        tracker.send(1000)
        time.sleep(3 * node.cfg.silence_timeout)
    # Then the tracker is silent for real: one reconnect, after every line was read.
    assert _wait(lambda: tracker.connections >= 2), "never reconnected"
    assert _counters(node)["silence_reconnects"] == 1 and _lines(node) == 1001


@pytest.mark.slow
def test_on_sim_time_a_paused_plant_is_not_silence(bridge):
    from rosgraph_msgs.msg import Clock

    make, tracker = bridge
    node, helper = make(sim_time=True)
    pub = helper.create_publisher(Clock, "/clock", 10)

    def clock(t):
        msg = Clock()
        msg.clock.sec, msg.clock.nanosec = int(t), int(round((t - int(t)) * 1e9))
        pub.publish(msg)

    clock(5.0)
    assert _wait(lambda: node.get_clock().now().nanoseconds == 5_000_000_000)
    tracker.send(100)
    assert _wait(lambda: _lines(node) == 100)
    # The plant pauses (sim time stands still) and sends nothing for 20 silence timeouts of wall.
    time.sleep(20 * node.cfg.silence_timeout)
    assert tracker.connections == 1 and _counters(node)["silence_reconnects"] == 0
    # Sim time goes on 40 ms (> silence_timeout) with nothing on the link: half-open.
    clock(5.04)
    assert _wait(lambda: tracker.connections >= 2), "never reconnected"
    ros_s, wall_s = _silence(node)
    assert ros_s == pytest.approx(0.04, abs=1e-6) and wall_s >= 20 * node.cfg.silence_timeout
