"""socketcand server against python-can's real socketcand client, plus hostile input."""

import socket
import time

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flexarm_sim.socketcand_server import (
    MAX_COMMAND,
    SocketcandError,
    SocketcandServer,
    format_frame,
    parse_send,
)


@pytest.fixture
def server():
    got = []
    srv = SocketcandServer(on_frame=lambda i, d, e: got.append((i, d, e)), port=0).start()
    srv.got = got
    yield srv
    srv.stop()


def _bus(port):
    return can.Bus(interface="socketcand", channel="can0", host="127.0.0.1", port=port)


def _wait(pred, timeout=3.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.005)
    return False


def test_python_can_round_trip(server):
    bus = _bus(server.port)
    try:
        time.sleep(0.1)  # past the rawmode start delay
        bus.send(can.Message(arbitration_id=0x210, data=bytes([1, 2, 0xAB, 0]), is_extended_id=False))
        assert _wait(lambda: server.got)
        assert server.got[0] == (0x210, bytes([1, 2, 0xAB, 0]), False)
        n = server.send_frame(0x181, bytes(range(8)), 12.000345)
        assert n == 1
        msg = bus.recv(timeout=2.0)
        assert msg is not None and msg.arbitration_id == 0x181 and bytes(msg.data) == bytes(range(8))
        assert not msg.is_extended_id and msg.timestamp == pytest.approx(12.000345)
        # 1000 frames in a burst arrive complete and in order.
        for k in range(1000):
            server.send_frame(0x182, k.to_bytes(2, "little"), 1.0 + k * 1e-3)
        seen = []
        while len(seen) < 1000:
            m = bus.recv(timeout=2.0)
            assert m is not None
            seen.append(int.from_bytes(m.data, "little"))
        assert seen == list(range(1000))
    finally:
        bus.shutdown()


def test_frames_go_to_other_clients(server):
    a, b = _bus(server.port), _bus(server.port)
    try:
        time.sleep(0.1)
        a.send(can.Message(arbitration_id=0x211, data=b"\x01\x02", is_extended_id=False))
        m = b.recv(timeout=2.0)
        assert m is not None and m.arbitration_id == 0x211 and bytes(m.data) == b"\x01\x02"
        assert a.recv(timeout=0.2) is None  # no echo to the sender
    finally:
        a.shutdown()
        b.shutdown()


def test_hostile_client_does_not_hurt_the_bus(server):
    s = socket.create_connection(("127.0.0.1", server.port))
    try:
        assert s.recv(64) == b"< hi >"
        s.sendall(b"< open vcan9 >")
        assert b"error" in s.recv(64)
        s.sendall(b"< open can0 >")
        assert s.recv(64) == b"< ok >"
        s.sendall(b"< rawmode >")
        assert s.recv(64) == b"< ok >"
        s.sendall(b"garbage < send 999 1 1 > < send 12 9 1 > < send 123 2 1 > " + b"x" * 500 + b"< send 123 1 ff >")
        assert _wait(lambda: server.got)
        assert server.got == [(0x123, b"\xff", False)]  # 3 hex digits: standard id
        assert server.stats.bad_commands >= 4
    finally:
        s.close()
    # A python-can client still works after that.
    bus = _bus(server.port)
    try:
        time.sleep(0.1)
        assert server.send_frame(0x181, b"\x00", 1.0) >= 1
        assert bus.recv(timeout=2.0) is not None
    finally:
        bus.shutdown()


def test_dead_client_is_dropped(server):
    s = socket.create_connection(("127.0.0.1", server.port))
    s.recv(64)
    s.sendall(b"< open can0 >")
    s.recv(64)
    s.sendall(b"< rawmode >")
    s.recv(64)
    time.sleep(0.1)
    s.close()
    assert _wait(lambda: server.stats.clients == 0)
    server.send_frame(0x181, b"\x00", 1.0)  # must not raise


def test_parse_send_examples():
    assert parse_send("< send 181 2 a b >") == (0x181, b"\x0a\x0b", False)
    assert parse_send("< send 00000181 0 >") == (0x181, b"", True)
    for bad in (
        "< send 800 0 >",
        "< send 181 2 a >",
        "< send 181 9 1 2 3 4 5 6 7 8 9 >",
        "< send 181 1 100 >",
        "<send 181 1 1>",
        "< send 3FFFFFFFF 0 >",
        "< frame 181 1 >",
    ):
        with pytest.raises(SocketcandError):
            parse_send(bad)


@settings(max_examples=300)
@given(st.integers(0, 0x7FF), st.binary(max_size=8))
def test_send_round_trip_python_can_format(can_id, data):
    # Exactly the string python-can's client writes.
    from can.interfaces.socketcand.socketcand import convert_can_message_to_ascii_message

    text = convert_can_message_to_ascii_message(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))
    assert parse_send(text) == (can_id, data, False)


@settings(max_examples=300)
@given(st.integers(0, 0x7FF), st.binary(max_size=8), st.floats(0, 1e9))
def test_frame_format_parsed_by_python_can(can_id, data, ts):
    from can.interfaces.socketcand.socketcand import convert_ascii_message_to_can_message

    m = convert_ascii_message_to_can_message(format_frame(can_id, data, ts).decode())
    assert m.arbitration_id == can_id and bytes(m.data) == data and not m.is_extended_id
    assert m.timestamp == pytest.approx(ts, abs=1e-6)


@settings(max_examples=500)
@given(st.text(max_size=MAX_COMMAND + 20))
def test_parse_send_hostile_text(text):
    try:
        can_id, data, ext = parse_send(text)
    except SocketcandError:
        return
    assert len(data) <= 8 and (can_id <= 0x7FF or ext)
