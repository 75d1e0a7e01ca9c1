"""Tracker stream servers: TCP broadcast and the serial line through a pty (bridge's tty setup)."""

import os
import socket
import time

from flexarm_driver.tracker_bridge import open_stream
from flexarm_driver.tracker_core import TrackerBridgeConfig
from flexarm_driver.wire import TrackerLineSplitter, decode_tracker_line, encode_tracker_line
from flexarm_node.config_params import from_parameters
from flexarm_sim.tracker_server import TrackerPty, TrackerTcpServer


def _read_lines(read, n, timeout=5.0):
    sp = TrackerLineSplitter()
    out = []
    end = time.monotonic() + timeout
    while len(out) < n and time.monotonic() < end:
        chunk = read()
        if chunk:
            out += [decode_tracker_line(ln) for ln in sp.feed(chunk)]
    return out


def test_tcp_broadcast_to_clients():
    srv = TrackerTcpServer(port=0)
    try:
        a = socket.create_connection(("127.0.0.1", srv.port))
        b = socket.create_connection(("127.0.0.1", srv.port))
        a.settimeout(0.2)
        b.settimeout(0.2)
        end = time.monotonic() + 5
        while srv.clients < 2 and time.monotonic() < end:
            time.sleep(0.01)
        for k in range(20):
            srv.send(encode_tracker_line(k, 1.0 + k * 1e-3, (4.5, 0.1 * k, 0.0)))

        def reader(s):
            def f():
                try:
                    return s.recv(4096)
                except socket.timeout:
                    return b""

            return f

        for s in (a, b):
            got = _read_lines(reader(s), 20)
            assert [g.seq for g in got] == list(range(20))
        a.close()
        srv.send(encode_tracker_line(99, 2.0, None))  # a closed client must not break the server
        srv.send(encode_tracker_line(100, 2.0, None))
        assert _read_lines(reader(b), 2)[-1].seq == 100
        b.close()
    finally:
        srv.stop()


def test_serial_line_through_pty(tmp_path):
    link = str(tmp_path / "tracker")
    pty = TrackerPty(link)
    try:
        assert os.path.islink(link)
        # The bridge's own tty setup (raw 8N1, VMIN 0 / VTIME 1) on the pty slave.
        cfg = from_parameters(
            TrackerBridgeConfig(), {"transport": "serial", "serial.device": link, "serial.baud": 921600}
        )
        sock, fd = open_stream(cfg)
        assert sock is None
        try:
            for k in range(10):
                pty.send(encode_tracker_line(k, 3.0 + k * 1e-3, (4.4, -0.1, 0.0)))
            got = _read_lines(lambda: os.read(fd, 4096), 10)
            assert [g.seq for g in got] == list(range(10))
            assert got[0].x == 4.4 and got[0].beam_ok
        finally:
            os.close(fd)
        for k in range(5000):  # nobody reading: lines are dropped, never blocking the plant
            pty.send(encode_tracker_line(k, 4.0, None))
        assert pty.dropped > 0
    finally:
        pty.stop()
    assert not os.path.exists(link)
