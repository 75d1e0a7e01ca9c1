"""ValveOutputCore without ROS: commands in, the frames it puts on the bus out, checked
byte for byte against docs/wire_format.md (encoded here, not with the wire module), and
the watchdog's safe state."""

from __future__ import annotations

import dataclasses
import math
import struct

import pytest
from wire_reference import frame

from flexarm_driver.valve_output_core import ValveOutputConfig, ValveOutputCore
from flexarm_driver.wire import WireConfig

VALVE, TORQUE = 0x210, 0x211  # docs/wire_format.md
MS = 1_000_000  # ns
ENABLE = 0x10  # status bit 4


def valveframe(spool: float, counter: int, enable: bool) -> tuple[int, bytes]:
    """int16 spool * 32767, status (counter | ENABLE), CRC."""
    raw = round(spool * 32767) if enable else 0
    return VALVE, frame(VALVE, struct.pack("<hB", raw, counter | (ENABLE if enable else 0)))


def torqueframe(tau: float, counter: int, enable: bool) -> tuple[int, bytes]:
    """int32 tau / 1e-3 N m, status, CRC."""
    raw = round(tau / 1e-3) if enable else 0
    return TORQUE, frame(TORQUE, struct.pack("<iB", raw, counter | (ENABLE if enable else 0)))


class Sources:
    """The graph as the test says it is: one allowed publisher on each topic unless told otherwise."""

    def __init__(self):
        self.foreign: list[str] = []
        self.single = {"/valve_command": True, "/torque_command": True, "/e_stop": True}
        self.refreshes = 0

    def may_lock(self, topic):
        return self.single.get(topic, False)

    def present(self, topic):
        return any(line.startswith(topic + ":") for line in self.foreign)

    def refresh(self, force=True):
        self.refreshes += 1


class Bus:
    def __init__(self):
        self.frames: list[tuple[int, bytes]] = []
        self.up = True

    def send(self, can_id, data):
        if not self.up:
            return False
        self.frames.append((can_id, data))
        return True


def _core(mode="hydraulic", **cfg):
    bus, sources = Bus(), Sources()
    core = ValveOutputCore(WireConfig(), ValveOutputConfig(mode=mode, **cfg), bus.send, sources)
    core.set_bus(True)
    core.link_changed(True, "connected")
    core.set_active(True)
    bus.frames.clear()
    return core, bus, sources


def _counter(frame) -> int:
    return frame[1][-2] & 0x0F


def test_a_valve_command_goes_out_as_the_valveframe():
    core, bus, _ = _core("hydraulic")
    core.valve_command(0, 0.4, seq=1)
    (frame,) = bus.frames
    assert frame == valveframe(0.4, _counter(frame), True)
    assert core.status()["level"] == "OK" and core.status()["message"] == "forwarding /valve_command"
    # The next command carries the next rolling counter (mod 16).
    for k in range(20):
        core.valve_command((k + 1) * MS, -0.25, seq=k + 2)
    counters = [_counter(f) for f in bus.frames]
    assert all((b - a) % 16 == 1 for a, b in zip(counters, counters[1:]))
    assert bus.frames[-1] == valveframe(-0.25, counters[-1], True)


def test_a_torque_command_goes_out_as_the_torque_frame_and_is_clipped():
    core, bus, _ = _core("torque", max_torque=5000.0)
    core.torque_command(0, ["theta"], [1234.5], seq=1)
    assert bus.frames[-1] == torqueframe(1234.5, _counter(bus.frames[-1]), True)
    core.torque_command(MS, ["theta"], [-7000.0], seq=2)
    assert bus.frames[-1] == torqueframe(-5000.0, _counter(bus.frames[-1]), True)
    assert core.status()["counters"]["clipped_commands"] == 1
    assert core.status()["values"]["last_command"] == "-5000 N m"
    # A valve command in torque mode is no command for this drive.
    core.valve_command(2 * MS, 0.5, seq=3)
    assert len(bus.frames) == 2 and core.status()["counters"]["ignored_valve_commands"] == 1


def test_the_watchdog_goes_safe_after_command_timeout_and_sends_safe_frames_while_safe():
    core, bus, _ = _core("hydraulic", command_timeout=0.020)
    core.valve_command(0, 0.4, seq=1)
    n = len(bus.frames)
    for t in range(2, 21, 2):  # within 20 ms: live, the watchdog sends nothing
        core.watchdog(t * MS)
    assert len(bus.frames) == n and core.status()["level"] == "OK"
    core.watchdog(22 * MS)
    assert bus.frames[-1] == valveframe(0.0, _counter(bus.frames[-1]), False)
    st = core.status()
    assert st["level"] == "ERROR" and st["message"] == "safe state: watchdog: no command for 20 ms"
    assert st["counters"]["trips"] == 1
    for t in (24, 26, 28):  # a disabled frame on every tick while safe
        core.watchdog(t * MS)
    assert len(bus.frames) == n + 4 and not any(f[1][-2] & ENABLE for f in bus.frames[n:])
    core.valve_command(30 * MS, 0.1, seq=2)  # a fresh command: live again
    assert bus.frames[-1] == valveframe(0.1, _counter(bus.frames[-1]), True)
    assert core.status()["level"] == "OK"


def test_a_non_finite_command_trips_at_once():
    core, bus, _ = _core("torque")
    core.torque_command(0, ["theta"], [10.0], seq=1)
    core.torque_command(MS, ["theta"], [math.nan], seq=2)
    assert bus.frames[-1] == torqueframe(0.0, _counter(bus.frames[-1]), False)
    assert "non-finite" in core.status()["message"] and core.status()["counters"]["nonfinite_commands"] == 1
    core.watchdog(2 * MS)
    assert core.status()["message"] == "safe state: non-finite command"


def test_a_malformed_torque_command_is_no_command():
    core, bus, _ = _core("torque", command_timeout=0.020)
    core.torque_command(0, ["theta"], [10.0], seq=1)
    n = len(bus.frames)
    core.torque_command(MS, ["tip_deflection"], [10.0], seq=2)
    core.torque_command(2 * MS, ["theta"], [1.0, 2.0], seq=3)
    assert len(bus.frames) == n  # refused: nothing sent, the valve stays live until the timeout
    st = core.status()
    assert st["counters"]["malformed_commands"] == 2 and st["values"]["last_malformed_command"].startswith("2 effort")
    assert [key for level, _, key in core.take_log() if level == "error"] == ["malformed", "malformed"]
    core.watchdog(21 * MS)
    assert core.status()["message"] == (
        "safe state: watchdog: no command for 20 ms (refused: 2 effort values, expected 1 (tau [N m]))"
    )


def test_e_stop_latches_until_its_source_released_it_and_it_was_acknowledged():
    core, bus, sources = _core("hydraulic")
    core.valve_command(0, 0.4, seq=1)
    core.e_stop_message(True)
    assert bus.frames[-1] == valveframe(0.0, _counter(bus.frames[-1]), False)
    assert core.status()["message"] == "safe state: e-stop"
    core.valve_command(MS, 0.4, seq=2)
    assert not bus.frames[-1][1][-2] & ENABLE  # commands refused while latched
    assert core.acknowledge_e_stop()[0] is False  # not released by its source yet
    # A release while a second publisher is on /e_stop: ignored.
    sources.foreign = ["/e_stop: std_msgs/msg/Bool from /intruder (allowed: e_stop)"]
    core.e_stop_message(False)
    assert core.status()["counters"]["ignored_e_stop_releases"] == 1
    sources.foreign = []
    core.e_stop_message(False)
    core.watchdog(2 * MS)
    assert "waiting for ~/acknowledge_e_stop" in core.status()["message"]
    ok, text = core.acknowledge_e_stop()
    assert ok and "released" in text
    core.watchdog(3 * MS)  # released, but no command since: still safe
    assert not bus.frames[-1][1][-2] & ENABLE
    core.valve_command(4 * MS, 0.3, seq=3)
    assert bus.frames[-1] == valveframe(0.3, _counter(bus.frames[-1]), True)


def test_another_writers_commands_are_ignored():
    core, bus, sources = _core("hydraulic")
    for k in range(1, 4):
        core.valve_command(k * MS, 0.2, seq=k)
    n = len(bus.frames)
    sources.foreign = ["/valve_command: std_msgs/msg/Float64 from /impostor (allowed: pde_controller)"]
    sources.single["/valve_command"] = False
    core.valve_command(4 * MS, 0.9, seq=5000)  # another writer's sequence numbers, far ahead
    assert len(bus.frames) == n
    st = core.status()
    assert st["counters"]["ignored_commands"] == 1 and st["values"]["foreign_publishers"].startswith("/valve_command")
    core.valve_command(5 * MS, 0.2, seq=4)  # the controller's stream goes on, with a WARN
    assert bus.frames[-1] == valveframe(0.2, _counter(bus.frames[-1]), True)
    assert core.status()["level"] == "WARN"


def test_inactive_bus_down_and_unconfigured():
    core, bus, _ = _core("hydraulic")
    core.set_active(False)
    assert core.status()["message"] == "safe state: inactive (lifecycle)"
    core.valve_command(0, 0.4, seq=1)
    assert not any(f[1][-2] & ENABLE for f in bus.frames)
    core.set_active(True)
    assert core.status()["message"] == "safe state: activated, waiting for a command"
    core.link_changed(False, "receive failed: gone")
    assert core.status()["message"] == "safe state: CAN receive failed: gone"
    core.valve_command(MS, 0.4, seq=2)
    assert core.status()["message"] == "safe state: CAN bus down"
    core.set_bus(False)
    n = len(bus.frames)
    core.watchdog(2 * MS)
    assert len(bus.frames) == n  # no bus: nothing to send the safe frames on


def test_run_time_configure_and_refused_source_lists():
    core, bus, _ = _core("hydraulic", command_timeout=0.020)
    core.configure(dataclasses.replace(core.cfg, command_timeout=0.100))
    core.valve_command(0, 0.4, seq=1)
    core.watchdog(50 * MS)
    assert core.status()["level"] == "OK"
    with pytest.raises(ValueError, match="sources.command"):
        ValveOutputConfig(sources_command=[])
