"""CanSensorsCore without ROS: frames built here from docs/wire_format.md (not with the wire
module's encoders) go in, the samples and the refusals counted come out."""

from __future__ import annotations

import dataclasses
import math
import struct

import pytest
from wire_reference import bitwise_crc8, frame

from flexarm_driver.can_sensors_core import CanSensorsConfig, CanSensorsCore
from flexarm_driver.hardware import HardwareDescription, load_hardware
from flexarm_model.linkage import LinkageGeometry

ENC, LC, VALVE = 0x181, 0x182, 0x210  # docs/wire_format.md
MS = 1_000_000  # ns
T0 = 1_000.0  # [s] first frame stamp; the node clock runs on the same time base here


def test_crc_reference():
    assert bitwise_crc8(b"123456789") == 0x4B  # the catalogue's check value


def encframe(counts: int, vel_raw: int, counter: int, valid: bool = True) -> bytes:
    """int32 counts, int16 velocity [1e-4 rad/s], status (counter | VALID << 4), CRC."""
    return frame(ENC, struct.pack("<ihB", counts, vel_raw, counter | (0x10 if valid else 0)))


def lcframe(raw: int, counter: int, valid: bool = True) -> bytes:
    """int32 force [0.1 N], status, CRC."""
    return frame(LC, struct.pack("<iB", raw, counter | (0x10 if valid else 0)))


RAD_PER_COUNT = 2 * math.pi / 2**18


def _core(**cfg) -> CanSensorsCore:
    core = CanSensorsCore(load_hardware(), dataclasses.replace(CanSensorsConfig(), **cfg))
    core.set_lifecycle(bus_open=True, active=True)
    core.link_changed(True, "connected")
    return core


def _ns(t: float) -> int:
    return int(round(t * 1e9))


def triangle_arm(theta: float) -> float:
    """r(theta) of the shipped triangle linkage: |OA x OB| / |AB| (flexarm_model.linkage's doc)."""
    ax, az = 0.29, -0.50
    bx, bz = 0.24 * math.cos(theta), 0.24 * math.sin(theta)
    return abs(ax * bz - az * bx) / math.hypot(bx - ax, bz - az)


def test_encoder_and_load_cell_frames_give_theta_theta_dot_and_hub_torque():
    core = _core()
    counts, vel = 20_000, 1234  # 0.4794 rad, 0.1234 rad/s
    ts = T0
    out = core.update(_ns(ts), [(LC, lcframe(15_000, 0), ts), (ENC, encframe(counts, vel, 0), ts)])
    assert len(out) == 1
    s = out[0]
    assert s.theta == pytest.approx(counts * RAD_PER_COUNT, abs=1e-12)
    assert s.theta_dot == pytest.approx(0.1234, abs=1e-12)
    assert s.stamp_ns == _ns(ts)
    # 1500.0 N on the rod through the rig's linkage (0.239 m at theta = 0, less further up)
    assert s.effort == pytest.approx(triangle_arm(s.theta) * 1500.0, rel=1e-9)
    core.check(_ns(ts))
    assert core.status()["level"] == "OK" and core.status()["message"] == "encoder and load cell live"


def test_effort_with_the_papers_constant_arm():
    hw = HardwareDescription(linkage=LinkageGeometry(kind="constant_arm", constant_arm=0.29))
    core = CanSensorsCore(hw)
    core.set_lifecycle(True, True)
    core.link_changed(True, "connected")
    out = core.update(_ns(T0), [(LC, lcframe(-2000, 3), T0), (ENC, encframe(5000, 0, 3), T0)])
    assert out[0].effort == pytest.approx(0.29 * -200.0)


def test_effort_empty_without_a_fresh_valid_load_cell():
    core = _core(load_cell_stale_timeout=0.005)
    ts = T0
    out = core.update(_ns(ts), [(LC, lcframe(1000, 0, valid=False), ts), (ENC, encframe(0, 0, 0), ts)])
    assert out[0].effort is None and core.status()["counters"]["load_cell_invalid"] == 1
    core.update(_ns(ts + 1e-3), [(LC, lcframe(1000, 1), ts + 1e-3)])
    # 6 ms later the load cell's last frame is older than its 5 ms timeout: effort withheld.
    out = core.update(_ns(ts + 7e-3), [(ENC, encframe(0, 0, 1), ts + 7e-3)])
    assert out[0].effort is None
    core.check(_ns(ts + 7e-3))
    assert core.status()["level"] == "WARN" and "load cell stale" in core.status()["message"]


def test_counter_replays_and_duplicates_are_refused_and_counted():
    core = _core()
    published = 0
    for k in range(4):
        published += len(core.update(_ns(T0 + k * 1e-3), [(ENC, encframe(0, 0, k), T0 + k * 1e-3)]))
    assert published == 4
    # A duplicate (same counter, same stamp) is no new sample; a replay of counters 0 and 1
    # (behind the last, with new stamps) is out of the window: 2 refusals.
    t = T0 + 4e-3
    assert core.update(_ns(t), [(ENC, encframe(0, 0, 3), T0 + 3e-3)]) == []
    assert core.update(_ns(t), [(ENC, encframe(0, 0, 0), t)]) == []
    assert core.update(_ns(t + 1e-3), [(ENC, encframe(0, 0, 1), t + 1e-3)]) == []
    c = core.status()["counters"]
    assert c["counter_out_of_window"] == 2 and c["published"] == 4
    # Two lost frames (counter 3 -> 6) are taken and counted as lost.
    assert len(core.update(_ns(t + 2e-3), [(ENC, encframe(0, 0, 6), t + 2e-3)])) == 1
    assert core.status()["counters"]["encoder_lost_frames"] == 2


def test_a_frozen_encoder_is_withheld_and_said():
    core = _core(frozen_frames=5)
    core.update(_ns(T0), [(ENC, encframe(0, 0, 7), T0)])
    for k in range(1, 5):  # counter 7 four more times: five in all
        assert core.update(_ns(T0 + k * 1e-3), [(ENC, encframe(0, 0, 7), T0 + k * 1e-3)]) == []
    core.check(_ns(T0 + 5e-3))
    st = core.status()
    assert st["level"] == "ERROR" and st["message"].startswith("encoder frozen")
    assert st["counters"]["encoder_frozen_frames"] == 1  # the fifth repeat froze it
    assert len(core.update(_ns(T0 + 6e-3), [(ENC, encframe(0, 0, 8), T0 + 6e-3)])) == 1  # moves again


def test_a_frame_stamped_before_the_last_accepted_one_is_refused():
    core = _core()
    core.update(_ns(T0), [(ENC, encframe(0, 0, 0), T0)])
    core.update(_ns(T0 + 1e-3), [(ENC, encframe(0, 0, 1), T0 + 1e-3)])
    assert core.update(_ns(T0 + 2e-3), [(ENC, encframe(0, 0, 2), T0 + 0.5e-3)]) == []
    st = core.status()
    assert st["counters"]["stamp_backwards"] == 1 and "not after" in st["values"]["last_refused_frame"]
    core.check(_ns(T0 + 2e-3))
    assert core.status()["level"] == "WARN" and "(stamp_backwards)" in core.status()["message"]


def test_a_step_the_arm_cannot_make_is_refused():
    core = _core()
    core.update(_ns(T0), [(ENC, encframe(0, 0, 0), T0)])
    # 1 deg in 1 ms at rest: the bound is 0.5 * 928 rad/s^2 * (1 ms)^2 + 2e-4 rad = 0.038 deg.
    step = round(math.radians(1.0) / RAD_PER_COUNT)
    assert core.update(_ns(T0 + 1e-3), [(ENC, encframe(step, 0, 1), T0 + 1e-3)]) == []
    # 0.01 deg is within it
    small = round(math.radians(0.01) / RAD_PER_COUNT)
    assert len(core.update(_ns(T0 + 2e-3), [(ENC, encframe(small, 0, 2), T0 + 2e-3)])) == 1
    assert core.status()["counters"]["encoder_implausible"] == 1


def test_only_the_newest_encoder_frame_of_a_batch_is_published():
    core = _core()
    batch = [(ENC, encframe(0, 0, k), T0 + k * 1e-3) for k in range(10)]
    out = core.update(_ns(T0 + 9e-3), batch)
    assert [s.stamp_ns for s in out] == [_ns(T0 + 9e-3)]
    c = core.status()["counters"]
    assert c["encoder_superseded"] == 9 and c["published"] == 1


def test_frames_read_late_are_withheld():
    core = _core(max_frame_age=0.010)
    for k in range(5):  # read 0.2 ms after their stamps: the stream's floor
        core.update(_ns(T0 + k * 1e-3 + 2e-4), [(ENC, encframe(0, 0, k), T0 + k * 1e-3)])
    # The next 3 reach the reader 50 ms after their stamps (a backlog): withheld, not published.
    late = [core.update(_ns(T0 + 0.055), [(ENC, encframe(0, 0, k), T0 + k * 1e-3)]) for k in range(5, 8)]
    assert late == [[], [], []]
    st = core.status()
    assert st["counters"]["late_frames"] == 3 and st["values"]["last_late_frame_ms"] > 40
    assert [text for _, text, key in core.take_log() if key == "late"]  # the console is told
    core.check(_ns(T0 + 0.060))
    assert core.status()["message"] == "encoder stale: /joint_states withheld (frames read late)"


def test_stale_encoder_is_an_error_and_counted_once_per_event():
    core = _core(stale_timeout=0.010)
    core.update(_ns(T0), [(LC, lcframe(0, 0), T0), (ENC, encframe(0, 0, 0), T0)])
    core.check(_ns(T0 + 0.005))
    assert core.status()["level"] == "OK"
    for dt in (0.011, 0.020, 0.030):
        core.check(_ns(T0 + dt))
    st = core.status()
    assert st["level"] == "ERROR" and st["message"] == "encoder stale: /joint_states withheld"
    assert st["counters"]["encoder_stale_events"] == 1


def test_malformed_foreign_and_command_frames():
    core = _core()
    bad = bytearray(encframe(0, 0, 0))
    bad[0] ^= 0x01  # one bit: the CRC catches it
    core.update(_ns(T0), [(ENC, bytes(bad), T0), (0x123, b"\x00", T0), (VALVE, b"\x00\x00\x00\x00", T0)])
    st = core.status()
    assert st["counters"]["bad_frames"] == 1 and "CRC" in st["values"]["last_bad_frame"]
    assert st["counters"]["foreign_frames"] == 1  # 0x210 is the valve node's: not foreign
    core.check(_ns(T0), malformed_tokens=4)
    assert core.status()["counters"]["malformed_tokens"] == 4


def test_lifecycle_and_link():
    core = CanSensorsCore(load_hardware())
    assert core.status()["message"] == "unconfigured (lifecycle): bus closed"
    core.set_lifecycle(bus_open=True, active=False)
    assert core.link_changed(True, "connected") == "up"
    # Inactive: the stream is followed, nothing published.
    assert core.update(_ns(T0), [(ENC, encframe(0, 0, 0), T0)]) == []
    core.check(_ns(T0))
    assert core.status()["message"] == "inactive (lifecycle): /joint_states withheld"
    core.set_lifecycle(bus_open=True, active=True)
    assert core.link_changed(False, "receive failed: x") == "lost"
    assert core.status()["message"] == "CAN receive failed: x" and core.status()["counters"]["bus_errors"] == 1
    assert core.link_changed(False, "bus unavailable: y") == ""  # still down: no second "lost"
    # A new connection: the producer ran on (counter 0 -> 9, beyond the window) and is taken at
    # once; a frame with an old stamp is still refused.
    assert core.link_changed(True, "connected") == "up"
    assert len(core.update(_ns(T0 + 0.5), [(ENC, encframe(0, 0, 9), T0 + 0.5)])) == 1
    assert core.update(_ns(T0 + 0.6), [(ENC, encframe(0, 0, 10), T0 + 0.2)]) == []
    assert core.status()["counters"]["counter_out_of_window"] == 0
    assert core.status()["counters"]["stamp_backwards"] == 1


def test_receive_stamps_and_run_time_configure():
    core = _core(stamp_source="receive")
    now = _ns(T0) + 123
    assert core.update(now, [(ENC, encframe(0, 0, 0), T0)])[0].stamp_ns == now
    core.configure(dataclasses.replace(CanSensorsConfig(), stale_timeout=1.0))
    core.check(now + _ns(0.5))
    assert core.status()["level"] != "ERROR"  # 0.5 s without a frame is fresh under a 1 s timeout
