"""can_sensors across a dropped CAN link: it reconnects by itself, and the frames of the new
connection are taken at once (the rolling counters ran on while the link was down: not a
replay), while an old frame replayed after the reconnect is still refused by its stamp.

The node runs in this process against a loopback socketcand server of the test's (the
python-can client's handshake, then encoder frames the test writes).
"""

import os
import random
import socket
import threading
import time
from pathlib import Path

import pytest

from flexarm_driver.wire import WireConfig, encode_encoder

ROOT = Path(__file__).resolve().parents[4]
W = WireConfig()


class _Socketcand:
    """Minimal socketcand server: the handshake python-can expects, then frames on request."""

    def __init__(self):
        self.srv = socket.socket()
        self.srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.srv.bind(("127.0.0.1", 0))
        self.srv.listen(4)
        self.port = self.srv.getsockname()[1]
        self.ready = []          # connections through the handshake, in rawmode
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self):
        while True:
            try:
                c, _ = self.srv.accept()
            except OSError:
                return
            threading.Thread(target=self._handshake, args=(c,), daemon=True).start()

    def _handshake(self, c):
        try:
            c.sendall(b"< hi >")
            for _ in range(2):  # < open can0 >, < rawmode >
                if not c.recv(256):
                    return      # can_io's connect probe: closed at once
                c.sendall(b"< ok >")
            time.sleep(0.05)    # python-can reads each reply on its own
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
        for s in [self.srv, *self.ready]:
            try:
                s.close()
            except OSError:
                pass


def _wait(pred, timeout=20.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.005)
    return False


@pytest.fixture
def sensors():
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ.setdefault("FASTRTPS_DEFAULT_PROFILES_FILE", str(ROOT / "config" / "fastdds_localhost.xml"))
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter

    from flexarm_driver.can_sensors import CanSensorsNode

    domain = int(os.environ.get("FLEXARM_TEST_DOMAIN_ID") or random.SystemRandom().randint(100, 200))
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain)
    server = _Socketcand()
    # stale_timeout 10 s: the frames come when the test writes them, not at 1 kHz.
    node = CanSensorsNode(context=ctx, parameter_overrides=[
        Parameter("can.port", value=server.port), Parameter("stale_timeout", value=10.0)])
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    stop = threading.Event()

    def spin():
        while not stop.is_set() and ctx.ok():
            ex.spin_once(timeout_sec=0.02)
    t = threading.Thread(target=spin, daemon=True)
    t.start()
    try:
        yield node, server
    finally:
        stop.set()
        t.join(2.0)
        node.close()
        node.destroy_node()
        server.close()
        ctx.try_shutdown()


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
            continue    # a connection already gone
    return False


def _published(node) -> int:
    return node.diag.counters.get("published", 0)


@pytest.mark.slow
def test_frames_of_a_new_connection_are_taken_at_once_and_old_ones_refused(sensors):
    node, server = sensors
    assert _wait(lambda: _served(node, server))
    for k in range(20):
        server.frame(k, 1.0 + 1e-3 * k)
    assert _wait(lambda: _published(node) == 20), node.diag.counters
    # The link drops; the producer runs on (7 frames nobody received: beyond the counter window).
    server.drop()
    assert _wait(lambda: not node.connected)
    assert _wait(lambda: _served(node, server)), "can_sensors did not reconnect"
    for k in range(27, 32):
        server.frame(k, 1.0 + 1e-3 * k)
    assert _wait(lambda: _published(node) == 25), node.diag.counters
    assert node.diag.counters["counter_out_of_window"] == 0
    # An old frame replayed after the reconnect (next counter, old stamp): refused.
    server.frame(32, 1.005)
    assert _wait(lambda: node.diag.counters["stamp_backwards"] == 1), node.diag.counters
    assert _published(node) == 25
