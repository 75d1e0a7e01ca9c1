"""In-process graphs for the driver tests: a node of the package, the test's own helper nodes,
one executor spun in a thread, a ROS domain of the test's own, DDS on loopback."""

from __future__ import annotations

import os
import random
import re
import threading
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[4]


def wait_until(pred, timeout: float = 20.0, poll: float = 0.005) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(poll)
    return False


class InProcessGraph:
    """rclpy context + executor thread; ``add(node)`` spins a node, ``helper(name)`` makes one,
    ``start(NodeClass, params)`` one of the package's.

    Every node added is closed (``close()`` if it has one) and destroyed at the end."""

    def __init__(self, threads: int = 1, spin_period: float = 0.02):
        import rclpy
        from rclpy.executors import MultiThreadedExecutor, SingleThreadedExecutor

        from flexarm_node.loopback import confine_this_process

        confine_this_process()
        self._rclpy = rclpy
        domain = int(os.environ.get("FLEXARM_TEST_DOMAIN_ID") or random.SystemRandom().randint(100, 200))
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=domain)
        self.executor = (
            SingleThreadedExecutor(context=self.ctx)
            if threads == 1
            else MultiThreadedExecutor(num_threads=threads, context=self.ctx)
        )
        self.nodes: list = []
        self._stop = threading.Event()
        self._period = spin_period
        self._thread = threading.Thread(target=self._spin, daemon=True)

    def _spin(self) -> None:
        while not self._stop.is_set() and self.ctx.ok():
            self.executor.spin_once(timeout_sec=self._period)

    def add(self, node):
        self.nodes.append(node)
        self.executor.add_node(node)
        if not self._thread.is_alive() and not self._stop.is_set():
            self._thread.start()
        return node

    def helper(self, name: str, **kwargs):
        return self.add(self._rclpy.create_node(name, context=self.ctx, **kwargs))

    def start(self, node_class, params: dict):
        """A node of the package in this graph, its parameters ({name: value}) overridden."""
        from rclpy.parameter import Parameter

        overrides = [Parameter(name, value=value) for name, value in params.items()]
        return self.add(node_class(context=self.ctx, parameter_overrides=overrides))

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(2.0)
        for n in self.nodes:
            close = getattr(n, "close", None)
            if close is not None:
                close()
            n.destroy_node()
        self.ctx.try_shutdown()


@pytest.fixture
def in_process_graph():
    """A factory: ``graph = in_process_graph(threads=1)``; closed at the test's end."""
    made = []

    def make(**kwargs) -> InProcessGraph:
        made.append(InProcessGraph(**kwargs))
        return made[-1]

    try:
        yield make
    finally:
        for g in made:
            g.close()


class LoopbackServer:
    """A TCP server on 127.0.0.1 (a free port) standing in for a device: each accepted
    connection goes to ``handle(conn)`` in a thread of its own (default: kept, silent)."""

    def __init__(self):
        import socket

        self.srv = socket.socket()
        self.srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.srv.bind(("127.0.0.1", 0))
        self.srv.listen(4)
        self.port = self.srv.getsockname()[1]
        self.socks: list = []
        self.connections = 0
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self) -> None:
        while True:
            try:
                c, _ = self.srv.accept()
            except OSError:
                return
            self.socks.append(c)
            self.connections += 1
            threading.Thread(target=self.handle, args=(c,), daemon=True).start()

    def handle(self, conn) -> None:
        """What the device does with a connection (override)."""

    def close(self) -> None:
        for s in [self.srv, *self.socks]:
            try:
                s.close()
            except OSError:
                pass


def socketcand_handshake(conn) -> bool:
    """The server's side of python-can's socketcand handshake (``< hi >``, open, rawmode);
    False for can_io's connect probe (closed at once)."""
    conn.sendall(b"< hi >")
    for _ in range(2):  # < open can0 >, < rawmode >
        if not conn.recv(256):
            return False
        conn.sendall(b"< ok >")
    return True


class SocketcandDevice(LoopbackServer):
    """A socketcand server standing in for the bus's devices: the handshake python-can expects,
    then every ``< send >`` a client makes kept as (monotonic time, can_id, data), and sensor
    frames sent to every client on request (:meth:`frames`)."""

    _SEND = re.compile(rb"< send ([0-9A-Fa-f]+) ([0-9A-Fa-f]+) ?([0-9A-Fa-f ]*)>")

    def __init__(self):
        self.ready: list = []  # connections through the handshake
        self.clients = 0
        self.sent: list[tuple[float, int, bytes]] = []
        self.lock = threading.Lock()
        super().__init__()

    def handle(self, c) -> None:
        try:
            if not socketcand_handshake(c):
                return
            self.clients += 1
            self.ready.append(c)
            buf = b""
            while True:
                chunk = c.recv(4096)
                if not chunk:
                    return
                buf += chunk
                for m in self._SEND.finditer(buf):
                    frame = (time.monotonic(), int(m[1], 16), bytes(int(x, 16) for x in m[3].split()))
                    with self.lock:
                        self.sent.append(frame)
                buf = buf[buf.rfind(b">") + 1 :] if b">" in buf else buf
        except OSError:
            pass

    def sent_since(self, t: float, can_id: int) -> list[bytes]:
        with self.lock:
            return [d for ts, i, d in self.sent if ts >= t and i == can_id]

    def frames(self, *frames: tuple[int, bytes, float]) -> None:
        """(can_id, data, timestamp) frames to every client, as the bus delivers them."""
        tokens = b"".join(f"< frame {i:03X} {ts:.6f} {d.hex().upper()} >".encode() for i, d, ts in frames)
        for c in list(self.ready):
            c.sendall(tokens)
