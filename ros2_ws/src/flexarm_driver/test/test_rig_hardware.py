"""RigHardware (the rig process's hardware interface) against loopback devices of the test's:
a socketcand server that sends sensor frames built here from docs/wire_format.md and decodes
the command frames it receives by hand, and a tracker stream sending hand-written lines.
ROS-free: the calls a control loop makes (read, write) and its checks thread's (check)."""

from __future__ import annotations

import dataclasses
import math
import struct
import threading
import time
from pathlib import Path

import pytest
from test_tracker_core import line, tip_base
from wire_reference import bitwise_crc8, frame

from conftest import LoopbackServer, SocketcandDevice, wait_until
from flexarm_driver.extrinsics import TrackerPose
from flexarm_driver.hardware import load_hardware
from flexarm_driver.rig_hardware import RigHardware, load_driver_settings

ENC, LC, TORQUE = 0x181, 0x182, 0x211  # docs/wire_format.md
RAD_PER_COUNT = 2 * math.pi / 2**18
TORQUE_LSB = 1e-3  # [N m]
L_M = 4.5  # link length [m]


class Socketcand(SocketcandDevice):
    def torque_frames(self) -> list[tuple[float, bool]]:
        """(torque [N m], enable) of every torque frame received, decoded by hand."""
        out = []
        for data in self.sent_since(0.0, TORQUE):
            assert len(data) == 6 and data[5] == bitwise_crc8(struct.pack("<H", TORQUE) + data[:5])
            raw, status = struct.unpack("<iB", data[:5])
            out.append((raw * TORQUE_LSB, bool(status & 0x10)))
        return out


class TrackerStream(LoopbackServer):
    def __init__(self):
        self.conns = []
        super().__init__()

    def handle(self, c):
        self.conns.append(c)

    def send(self, data: bytes) -> None:
        for c in list(self.conns):
            c.sendall(data)


def encframe(theta: float, theta_dot: float, counter: int) -> bytes:
    return frame(ENC, struct.pack("<ihB", round(theta / RAD_PER_COUNT), round(theta_dot * 1e4), counter | 0x10))


def lcframe(force_n: float, counter: int) -> bytes:
    return frame(LC, struct.pack("<iB", round(force_n * 10), counter | 0x10))


class _NoGraph:
    foreign: list = []

    def may_lock(self, topic):
        return True

    def present(self, topic):
        return False

    def refresh(self, force=True):
        pass


@pytest.fixture
def rig():
    bus, tracker = Socketcand(), TrackerStream()
    base = load_driver_settings()

    cfg = dataclasses.replace(
        base,
        can=dataclasses.replace(base.can, port=bus.port),
        # The tracker at the base's origin, no static sag: the lines below are written in base_link.
        tracker=dataclasses.replace(
            base.tracker, tcp=dataclasses.replace(base.tracker.tcp, port=tracker.port), tracker_to_base=TrackerPose()
        ),
        connect_period=0.05,
    )
    hw = RigHardware(load_hardware(), cfg, _NoGraph(), static_sag=lambda theta: 0.0)
    hw.open()
    hw.set_active(True)
    assert wait_until(lambda: hw.connected == (True, True) and bus.ready and tracker.conns, 10.0)
    yield hw, bus, tracker
    hw.close()
    bus.close()
    tracker.close()


def _read_until(hw, pred, timeout=5.0):
    got = []
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        got.append(hw.read(time.time_ns(), time.monotonic()))
        if pred(got):
            return got
        time.sleep(0.001)
    raise AssertionError(f"not read within {timeout} s: {got[-3:]}")


def test_a_read_gives_theta_and_the_hub_torque_and_a_write_sends_the_torque_frame(rig):
    hw, bus, _ = rig
    t = time.time()
    bus.frames((LC, lcframe(2000.0, 1), t), (ENC, encframe(0.5, 0.1, 1), t))
    joints = [j for r in _read_until(hw, lambda g: any(r.joints for r in g)) for j in r.joints]
    s = joints[-1]
    assert s.theta == pytest.approx(0.5, abs=RAD_PER_COUNT) and s.theta_dot == pytest.approx(0.1, abs=1e-4)
    assert s.effort is not None and s.effort > 0  # r(theta) F with F = 2 kN
    assert s.stamp_ns == pytest.approx(t * 1e9, abs=2e3)
    hw.write(time.time_ns(), 123.456)
    assert wait_until(lambda: (123.456, True) in [(round(v, 3), e) for v, e in bus.torque_frames()], 5.0)


def test_a_loop_that_stops_writing_leaves_the_drive_disabled(rig):
    hw, bus, _ = rig
    hw.write(time.time_ns(), 50.0)
    time.sleep(0.03)  # past command_timeout (20 ms)
    hw.check(time.time_ns(), time.monotonic())
    st = hw.status()["valve"]
    assert st["level"] == "ERROR" and "watchdog" in st["message"]
    assert wait_until(lambda: bus.torque_frames() and bus.torque_frames()[-1] == (0.0, False), 5.0)


def test_tracker_lines_become_tip_deflections_with_theta_at_their_stamp(rig):
    hw, bus, tracker = rig
    t = time.time()
    theta, omega = 0.3, -0.02
    got = []
    for k in range(4):  # theta each ms (each read on its own: a batch gives only its newest), the line at 1.5 ms
        if k == 2:
            tracker.send(line(1, t + 1.5e-3, tip_base(theta, omega)))
        bus.frames((ENC, encframe(theta, 0.0, k + 1), t + k * 1e-3))
        got += _read_until(hw, lambda g: any(r.joints for r in g))
    got += _read_until(hw, lambda g: any(r.deflections for r in g) or any(r.deflections for r in got))
    d = [d for r in got for d in r.deflections][0]
    assert d.omega == pytest.approx(omega, abs=L_M * RAD_PER_COUNT)  # theta quantised to encoder counts
    assert [p for r in got for p in r.positions]


def test_a_closed_bus_is_said_and_reconnected(rig):
    hw, bus, _ = rig
    first = list(bus.ready)
    for c in first:
        c.close()
    bus.ready.clear()
    _read_until(hw, lambda g: not hw.connected[0], 5.0)
    assert "closed" in hw.status()["can_sensors"]["message"] or hw.status()["valve"]["level"] == "ERROR"
    assert wait_until(lambda: hw.connected[0] and bus.ready, 10.0)


def test_the_drivers_settings_come_from_their_file(tmp_path: Path):
    cfg = load_driver_settings()
    assert cfg.valve.mode == "torque" and cfg.can.port == 29536 and cfg.tracker.tcp.port == 29537
    assert cfg.tracker.tracker_to_base.translation == (6.0, -2.5, 0.8)  # driver.yaml, as the plant's
    assert cfg.check_period == 0.002  # valve_output's watchdog_period
    other = tmp_path / "drivers.yaml"
    other.write_text("valve_output:\n  ros__parameters:\n    can.port: 1234\n")
    with pytest.raises(ValueError, match="different CAN buses"):
        load_driver_settings([other])


def test_threads_calling_read_write_and_check_interleave_safely(rig):
    hw, bus, _ = rig
    stop = threading.Event()

    def checks():
        while not stop.is_set():
            hw.check(time.time_ns(), time.monotonic())
            time.sleep(0.002)

    th = threading.Thread(target=checks)
    th.start()
    try:
        t = time.time()
        for k in range(200):
            bus.frames((ENC, encframe(0.2, 0.0, (k + 1) & 0x0F), t + k * 1e-3))
            hw.read(time.time_ns(), time.monotonic())
            hw.write(time.time_ns(), 10.0)
            time.sleep(0.001)
    finally:
        stop.set()
        th.join()
    assert hw.status()["valve"]["counters"].get("frames_failed", 0) == 0


def test_a_loop_clocked_by_the_encoder_waits_for_its_frame(rig):
    hw, bus, _ = rig
    t0 = time.monotonic()
    assert not hw.wait_for_sample(0.05) and time.monotonic() - t0 >= 0.045  # nothing came
    t = time.time()
    bus.frames((LC, lcframe(1000.0, 1), t))
    assert not hw.wait_for_sample(0.1)  # a load-cell frame alone is not the clock
    bus.frames((ENC, encframe(0.4, 0.0, 1), t))
    assert hw.wait_for_sample(5.0)
    r = hw.read(time.time_ns(), time.monotonic())  # the frames the wait took are the read's
    assert [s.theta for s in r.joints] == [pytest.approx(0.4, abs=RAD_PER_COUNT)]
    assert r.joints[0].effort is not None  # with the load cell that came before it
