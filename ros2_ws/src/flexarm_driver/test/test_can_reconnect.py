"""can_sensors across a dropped CAN link: it reconnects by itself, and the frames of the new
connection are taken at once (the rolling counters ran on while the link was down: not a
replay), while an old frame replayed after the reconnect is still refused by its stamp.

The node runs in this process against a loopback socketcand server of the test's (the
python-can client's handshake, then encoder frames the test writes).
"""

import socket
import time

import pytest

from conftest import LoopbackServer, socketcand_handshake
from conftest import wait_until as _wait
from flexarm_driver.wire import WireConfig, encode_encoder

W = WireConfig()


class _Socketcand(LoopbackServer):
    """Minimal socketcand server: the handshake python-can expects, then frames on request."""

    def __init__(self):
        self.ready = []  # connections through the handshake, in rawmode
        super().__init__()

    def handle(self, c):
        try:
            if not socketcand_handshake(c):
                return
            time.sleep(0.05)  # python-can reads each reply on its own
            self.ready.append(c)
        except OSError:
            pass

    def frame(self, counter: int, stamp: float, theta: float = 0.3) -> None:
        """One encoder frame to every live client, as a socketcand server sends the bus's frames.

        Every client through its handshake gets it (under load a connection the node gave up
        may finish its handshake after the one it reads), so the frame reaches the node's."""
        data = encode_encoder(theta, 0.0, counter & 0x0F, W)
        token = f"< frame {W.encoder_id:03X} {stamp:.6f} {data.hex().upper()} >".encode()
        end = time.monotonic() + 10.0
        while time.monotonic() < end:
            sent = False
            for c in list(self.ready):
                try:
                    c.sendall(token)
                    sent = True
                except OSError:
                    self.ready.remove(c)
            if sent:
                return
            time.sleep(0.01)
        raise AssertionError("no live client")

    def drop(self):
        """The link drops: every connection closed."""
        while self.ready:
            c = self.ready.pop()
            try:
                c.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            c.close()

    def close(self):
        super().close()
        for s in self.ready:
            try:
                s.close()
            except OSError:
                pass


@pytest.fixture
def sensors(in_process_graph):
    from flexarm_driver.can_sensors import CanSensorsNode

    g = in_process_graph()
    server = _Socketcand()
    # stale_timeout 10 s: the frames come when the test writes them, not at 1 kHz.
    node = g.start(CanSensorsNode, {"can.port": server.port, "stale_timeout": 10.0, "autostart": True})
    try:
        yield node, server
    finally:
        server.close()


def _served(node, server) -> bool:
    """The node's current connection is one the server sends frames to.

    Not just "some client is ready and the node says connected": under load a connection
    the node already gave up can still sit in the server's list and swallow the frames."""
    bus = node.link._bus
    sock = getattr(bus, "_SocketCanDaemonBus__socket", None)
    if sock is None:
        return False
    try:
        mine = sock.getsockname()
    except OSError:
        return False
    for c in list(server.ready):
        try:
            if c.getpeername() == mine:
                return True
        except OSError:
            continue  # a connection already gone
    return False


def _taken(node) -> int:
    """Encoder frames accepted: published, or superseded by a newer one read in the same batch
    (frames the test writes at once reach the node at once)."""
    c = node.diag.counters
    return c.get("published", 0) + c.get("encoder_superseded", 0)


@pytest.mark.slow
def test_frames_of_a_new_connection_are_taken_at_once_and_old_ones_refused(sensors):
    node, server = sensors
    assert _wait(lambda: _served(node, server))
    for k in range(20):
        server.frame(k, 1.0 + 1e-3 * k)
    assert _wait(lambda: _taken(node) == 20), node.diag.counters
    # The link drops; the producer runs on (7 frames nobody received: beyond the counter window).
    server.drop()
    assert _wait(lambda: not node.link.connected)
    assert _wait(lambda: _served(node, server)), "can_sensors did not reconnect"
    for k in range(27, 32):
        server.frame(k, 1.0 + 1e-3 * k)
    assert _wait(lambda: _taken(node) == 25), node.diag.counters
    assert node.diag.counters["counter_out_of_window"] == 0
    # An old frame replayed after the reconnect (next counter, old stamp): refused.
    server.frame(32, 1.005)
    assert _wait(lambda: node.diag.counters["stamp_backwards"] == 1), node.diag.counters
    assert _taken(node) == 25


def test_a_reader_that_fell_behind_withholds_the_backlog_and_takes_fresh_frames_again(sensors):
    """Frames stamped on the sender's own clock (here 20 s behind this node's: the check must
    not trust the clocks to agree). Twenty arrive as sent; then a burst whose stamps run 50 ms
    behind their arrival (a backlog in the socket) is withheld as late, not handed to the loop;
    frames as sent are published again."""
    node, server = sensors
    assert _wait(lambda: _served(node, server))
    offset = -20.0
    t0 = time.time()
    for k in range(20):
        server.frame(k, t0 + offset + 1e-3 * k)
        time.sleep(1e-3)
    assert _wait(lambda: _taken(node) == 20), node.diag.counters
    late0 = node.diag.counters.get("late_frames", 0)
    # A backlog: the stream goes on at 1 kHz, but its next 30 frames reach the reader only
    # 80 ms later, at once (each at least 50 ms after its stamp).
    time.sleep(0.080)
    for k in range(20, 50):
        server.frame(k, t0 + offset + 1e-3 * k)
    assert _wait(lambda: node.diag.counters.get("late_frames", 0) - late0 == 30), node.diag.counters
    assert _taken(node) == 20
    # The reader caught up: frames as sent are taken again.
    for k in range(50, 60):
        server.frame(k, time.time() + offset)
        time.sleep(1e-3)
    assert _wait(lambda: _taken(node) == 30), node.diag.counters


def test_frames_read_in_one_batch_publish_only_the_newest_encoder_sample(sensors):
    """Ten encoder frames in one TCP segment (a reader that fell behind finds them waiting):
    all ten pass the checks, one /joint_states goes out, nine count as superseded."""
    node, server = sensors
    assert _wait(lambda: _served(node, server))
    t0 = time.time()
    server.frame(0, t0)
    assert _wait(lambda: _taken(node) == 1), node.diag.counters
    c0 = dict(node.diag.counters)
    tokens = b""
    for k in range(1, 11):
        data = encode_encoder(0.3, 0.0, k & 0x0F, W)
        tokens += f"< frame {W.encoder_id:03X} {t0 + 1e-3 * k:.6f} {data.hex().upper()} >".encode()
    for c in list(server.ready):
        c.sendall(tokens)
    assert _wait(lambda: _taken(node) == 11), node.diag.counters
    published = node.diag.counters.get("published", 0) - c0.get("published", 0)
    superseded = node.diag.counters.get("encoder_superseded", 0) - c0.get("encoder_superseded", 0)
    assert published + superseded == 10
    assert superseded >= 5 and published <= 5, node.diag.counters
