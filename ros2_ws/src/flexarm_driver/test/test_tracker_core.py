"""TrackerBridgeCore without ROS: tracker lines and theta in, tip samples or counted refusals out.

Expectations are computed here: the tip from the model's kinematics (tip = L e_link +
omega e_normal in the x-z plane), the tracker's view of it with rotation matrices written
out by hand, the NMEA checksum by hand for the malformed lines, the rate filter from its
first-order formula. The static sag is taken as zero (``static_sag``) so the allowance
check is |omega| <= max_dynamic_deflection.
"""

from __future__ import annotations

import dataclasses
import math

import pytest

from flexarm_driver.extrinsics import TrackerPose
from flexarm_driver.tracker_core import (
    JointSample,
    Lifecycle,
    LinkDown,
    LinkUp,
    NothingReceived,
    Now,
    Received,
    Tick,
    TrackerBridgeConfig,
    TrackerBridgeCore,
    TrackerSerialConfig,
)
from flexarm_node.config_params import ConfigError, from_parameters

L = 4.5


def now(t: float, wall: float | None = None) -> Now:
    """ROS clock t [s], wall clock ``wall`` (default: t)."""
    return Now(int(round(t * 1e9)), t if wall is None else wall)


def tip_base(theta: float, omega: float) -> tuple[float, float, float]:
    return (L * math.cos(theta) - omega * math.sin(theta), 0.0, L * math.sin(theta) + omega * math.cos(theta))


def line(seq: int, stamp: float, p: tuple[float, float, float] | None, status: str = "OK") -> bytes:
    """A tracker line written by hand (NMEA-style XOR checksum over what lies between $ and *)."""
    fields = ",,," if p is None else ",".join(f"{v:.9f}" for v in p) + ","
    payload = f"TRK,{seq},{stamp:.9f},{fields}{status}"
    c = 0
    for ch in payload.encode():
        c ^= ch
    return f"${payload}*{c:02X}\r\n".encode()


def make(**over) -> TrackerBridgeCore:
    core = TrackerBridgeCore(dataclasses.replace(TrackerBridgeConfig(), **over), static_sag=lambda theta: 0.0)
    core.update(now(0.0), Lifecycle(opened=True, active=True))
    core.update(now(0.0), LinkUp())
    return core


def feed(core, t: float, *lines: bytes):
    return core.update(now(t), Received(b"".join(lines)))


def theta(core, t: float, th: float, thd: float = 0.0, at: float | None = None, **kw):
    return core.update(now(t if at is None else at), JointSample(t, th, thd, **kw))


def counters(core) -> dict:
    return core.status()["counters"]


# --------------------------------------------------------------------------- the good path


def test_a_line_with_theta_at_its_stamp_gives_position_and_deflection():
    core = make()
    th, w = 0.3, 0.02
    theta(core, 100.001, th)
    out = feed(core, 100.001, line(1, 100.001, tip_base(th, w)))
    assert len(out.positions) == 1 and len(out.deflections) == 1
    p, d = out.positions[0], out.deflections[0]
    assert p.stamp_ns == d.stamp_ns == 100_001_000_000
    assert (p.x, p.y, p.z) == pytest.approx(tip_base(th, w), abs=1e-9)
    assert d.omega == pytest.approx(w, abs=1e-9) and d.rate is None  # no rate filter: unknown
    assert counters(core)["published"] == 1


def test_a_line_before_its_theta_waits_and_is_matched_by_interpolation():
    core = make()
    theta(core, 100.000, 0.2)
    out = feed(core, 100.0005, line(1, 100.0005, tip_base(0.25, -0.01)))
    assert out.positions and not out.deflections  # theta at 100.0005 not known yet
    out = theta(core, 100.001, 0.3)  # theta half-way between the samples: 0.25
    assert [d.omega for d in out.deflections] == pytest.approx([-0.01], abs=1e-9)


def test_theta_that_never_comes_gives_up_the_sample_on_the_line_stamps():
    core = make(theta_wait=0.1)
    theta(core, 100.000, 0.0)
    assert not feed(core, 100.01, line(1, 100.010, tip_base(0.0, 0.0))).deflections
    # the lines ran 0.1 s past it on their stamps: given up (extrapolating 10 ms > theta_max_age)
    out = feed(core, 100.12, line(2, 100.120, tip_base(0.0, 0.0)))
    assert not out.deflections
    assert counters(core)["no_theta_late"] == 1 and counters(core)["no_theta"] == 1


def test_the_pose_turns_the_tracker_frame_into_base_link():
    # The tracker at t = (1, 2, 0.5), turned 90 deg about z (yaw): R = [[0, -1, 0], [1, 0, 0], [0, 0, 1]],
    # so p_tracker = R^T (p_base - t) = (py - 2, -(px - 1), pz - 0.5).
    th, w = 0.4, -0.03
    px, py, pz = tip_base(th, w)
    seen = (py - 2.0, -(px - 1.0), pz - 0.5)
    core = make(tracker_to_base=TrackerPose((1.0, 2.0, 0.5), (0.0, 0.0, math.pi / 2)))
    theta(core, 100.001, th)
    out = feed(core, 100.001, line(1, 100.001, seen))
    p = out.positions[0]
    assert (p.x, p.y, p.z) == pytest.approx((px, py, pz), abs=1e-9)
    assert out.deflections[0].omega == pytest.approx(w, abs=1e-9)


def test_the_pose_with_roll_and_pitch():
    # roll 90 deg then pitch 90 deg (R = Ry(90) Rx(90)), by hand:
    # Rx(90) = [[1,0,0],[0,0,-1],[0,1,0]], Ry(90) = [[0,0,1],[0,1,0],[-1,0,0]]
    # R = Ry Rx = [[0,1,0],[0,0,-1],[-1,0,0]]; p_tracker = R^T p_base = (-pz, px, -py) (no translation).
    th, w = -0.2, 0.01
    px, py, pz = tip_base(th, w)
    core = make(tracker_to_base=TrackerPose((0.0, 0.0, 0.0), (math.pi / 2, math.pi / 2, 0.0)))
    theta(core, 100.001, th)
    out = feed(core, 100.001, line(1, 100.001, (-pz, px, -py)))
    assert (out.positions[0].x, out.positions[0].z) == pytest.approx((px, pz), abs=1e-9)
    assert out.deflections[0].omega == pytest.approx(w, abs=1e-9)


def test_the_rate_filter_is_first_order_on_the_stamps():
    fc = 20.0
    core = make(rate_filter_hz=fc)
    for k, w in ((1, 0.010), (2, 0.0105)):
        t = 100.0 + 1e-3 * k
        theta(core, t, 0.0)
        out = feed(core, t, line(k, t, tip_base(0.0, w)))
    a = 1.0 - math.exp(-2 * math.pi * fc * 1e-3)
    assert out.deflections[0].rate == pytest.approx(a * 0.0005 / 1e-3, rel=1e-6)


def test_receive_stamps_come_from_the_node_clock():
    core = make(stamp_source="receive")
    theta(core, 5.0, 0.0)
    out = core.update(now(7.25), Received(line(1, 5.0, tip_base(0.0, 0.0))))
    assert out.positions[0].stamp_ns == 7_250_000_000


def test_inactive_follows_the_stream_and_publishes_nothing():
    core = make()
    core.update(now(0.0), Lifecycle(opened=True, active=False))
    theta(core, 100.001, 0.0)
    out = feed(core, 100.001, line(1, 100.001, tip_base(0.0, 0.0)))
    assert not out.positions and not out.deflections and "published" not in counters(core)
    core.update(now(100.002), Tick())
    assert core.status()["level"] == "ERROR" and "inactive" in core.status()["message"]


# --------------------------------------------------------------------------- refusals


@pytest.mark.parametrize(
    "raw",
    [
        b"garbage\r\n",
        b"$TRK,1,100.001000000,nan,0.0,0.0,OK*00\r\n",
        line(1, 100.001, (81.0, 0.0, 0.0)),  # beyond the tracker's 80 m
        line(1, 100.001, (4.5, 0.0, 0.0), status="OK").replace(b"OK", b"XX"),
    ],
)
def test_malformed_lines_are_counted_and_never_published(raw):
    core = make()
    theta(core, 100.001, 0.0)
    out = feed(core, 100.001, raw)
    assert not out.positions and not out.deflections
    assert counters(core)["bad_lines"] == 1 and core.status()["values"]["last_bad_line"]


def test_a_bad_checksum_is_refused():
    good = line(1, 100.001, (4.5, 0.0, 0.0))
    bad = good[:-4] + (b"00" if good[-4:-2] != b"00" else b"01") + b"\r\n"
    core = make()
    assert not feed(core, 100.001, bad).positions
    assert "checksum" in core.status()["values"]["last_bad_line"]


def test_a_target_off_the_tip_along_the_link_is_implausible():
    core = make()  # L 4.5 +- 0.10
    theta(core, 100.001, 0.0)
    out = feed(core, 100.001, line(1, 100.001, (4.7, 0.0, 0.0)))
    assert out.positions and not out.deflections  # the point is published, the deflection refused
    st = core.status()
    assert st["counters"]["implausible_target"] == 1 and st["values"]["last_along"] == "4.7000"
    assert "not the tip" in st["values"]["last_dropped_line"]
    core.update(now(100.002), Tick())
    assert core.status()["level"] == "WARN" and "implausible_target" in core.status()["message"]


def test_deflection_beyond_the_allowance_or_the_beam_rate_is_refused():
    core = make()  # 0.06 m allowance, 1 m/s
    theta(core, 100.001, 0.0)
    assert not feed(core, 100.001, line(1, 100.001, tip_base(0.0, 0.08))).deflections
    assert counters(core)["implausible_lines"] == 1
    theta(core, 100.002, 0.0)
    assert feed(core, 100.002, line(2, 100.002, tip_base(0.0, 0.02))).deflections
    theta(core, 100.003, 0.0)  # 30 mm in 1 ms: 30 m/s
    assert not feed(core, 100.003, line(3, 100.003, tip_base(0.0, 0.05))).deflections
    assert counters(core)["implausible_lines"] == 2


def test_replayed_stale_and_future_lines_are_refused():
    core = make()
    theta(core, 100.010, 0.0)
    feed(core, 100.010, line(5, 100.010, tip_base(0.0, 0.0)))
    feed(core, 100.010, line(5, 100.011, tip_base(0.0, 0.0)))  # seq repeated
    feed(core, 100.010, line(6, 100.010, tip_base(0.0, 0.0)))  # stamp not after the last
    assert counters(core)["replayed_lines"] == 2
    theta(core, 100.200, 0.0)
    feed(core, 100.2, line(7, 100.100, tip_base(0.0, 0.0)))  # 0.1 s behind the encoder (> 0.05)
    assert counters(core)["stale_lines"] == 1
    feed(core, 100.2, line(8, 102.000, tip_base(0.0, 0.0)))  # 1.8 s ahead (> 1.0)
    assert counters(core)["future_lines"] == 1
    # a new connection is a new sequence: seq may start again (the stamps must still run on)
    core.update(now(100.2), LinkUp())
    assert feed(core, 100.2, line(1, 100.200, tip_base(0.0, 0.0))).positions


def test_a_beam_interrupt_warns_and_gives_nothing():
    core = make()
    out = feed(core, 100.001, line(1, 100.001, None, status="BI"))
    assert not out.positions and out.status_changed
    st = core.status()
    assert st["counters"]["beam_interrupts"] == 1 and (st["level"], st["message"]) == (
        "WARN",
        "beam interrupted: no tip data",
    )


def test_joint_states_from_another_writer_and_non_finite_theta_are_dropped():
    core = make()
    for k in (1, 2, 3):
        assert not theta(core, 100.0 + 1e-3 * k, 0.0, seq=float(k)).ignored_joint_states
    assert theta(core, 100.004, 0.0, seq=5000.0).ignored_joint_states  # not from the locked stream
    assert counters(core)["ignored_joint_states"] == 1
    theta(core, 100.005, math.nan, seq=4.0)
    assert counters(core)["bad_joint_states"] == 1


# --------------------------------------------------------------------------- silence and staleness


def test_no_valid_sample_for_stale_timeout_is_stale():
    core = make()  # stale_timeout 0.05 s on the node's clock
    core.update(now(100.0), Tick())
    assert core.status()["message"] == "tracker stale: no valid sample"
    theta(core, 100.001, 0.0)
    feed(core, 100.001, line(1, 100.001, tip_base(0.0, 0.0)))
    out = core.update(now(100.03), Tick())
    assert (core.status()["level"], core.status()["message"]) == ("OK", "tracker live") and out.status_changed
    out = core.update(now(100.06), Tick())  # 59 ms since the sample
    assert (core.status()["level"], core.status()["message"]) == ("ERROR", "tracker stale: no valid sample")
    assert out.status_changed


def test_a_silent_link_asks_for_a_reconnect_only_on_both_clocks():
    core = make()  # silence_timeout 0.03 s
    core.update(now(10.0), LinkUp())
    feed(core, 10.0, line(1, 10.0, (4.5, 0.0, 0.0)))
    assert not core.update(now(10.0, wall=11.0), NothingReceived()).reconnect  # sim paused, wall on
    assert not core.update(now(10.5, wall=10.01), NothingReceived()).reconnect  # wall not yet
    out = core.update(now(10.04, wall=10.04), NothingReceived())
    assert "half-open" in out.reconnect and out.retry_at_once  # it had delivered: at once
    st = core.status()
    assert st["counters"]["silence_reconnects"] == 1
    assert float(st["values"]["last_silence_ros_s"]) == pytest.approx(0.04, abs=1e-6)
    out = core.update(now(10.05), LinkDown(out.reconnect))
    assert out.status_changed and core.status()["level"] == "ERROR" and not core.status()["connected"]


def test_a_new_connection_has_the_retry_period_for_its_first_byte():
    core = make(reconnect_period=0.5)
    core.update(now(10.0), LinkUp())
    assert not core.update(now(10.3), NothingReceived()).reconnect
    out = core.update(now(10.6), NothingReceived())
    assert out.reconnect and not out.retry_at_once


# --------------------------------------------------------------------------- configuration


def test_configuration_is_checked():
    base = TrackerBridgeConfig()
    with pytest.raises(ConfigError, match="along_tolerance"):
        from_parameters(base, {"along_tolerance": -0.1})
    with pytest.raises(ConfigError, match="tracker_to_base.translation"):
        from_parameters(base, {"tracker_to_base.translation": [1.0, 2.0]})
    with pytest.raises(ValueError, match="serial.baud must be one of"):
        TrackerSerialConfig(baud=12345)
    with pytest.raises(ValueError, match="sources.joint_states"):
        from_parameters(base, {"sources.joint_states": []})
    cfg = from_parameters(base, {"plausibility.relock_time": 2.0, "tcp.port": 1234})
    assert cfg.relock_time == 2.0 and cfg.tcp.port == 1234


def test_a_parameter_set_applies_to_the_next_line():
    core = make()
    theta(core, 100.001, 0.0)
    assert not feed(core, 100.001, line(1, 100.001, (4.7, 0.0, 0.0))).deflections
    core.configure(dataclasses.replace(core.cfg, along_tolerance=0.3))
    theta(core, 100.002, 0.0)
    assert feed(core, 100.002, line(2, 100.002, (4.7, 0.0, 0.0))).deflections
