"""flexarm demo: its settle watch, its verdict and its live monitor.

The watch and the verdict are fed synthetic rings whose settling instant is
known in closed form; the verdict's numbers come from flexarm_model.metrics
(the code the evaluation uses). The live monitor is the real rclpy node over
real DDS (loopback, a domain and topic prefix of this test's own) against a
publisher in another rclpy context.
"""

import math
import threading
import time

import numpy as np
import pytest
from test_recorder_helpers import _DOMAIN, PREFIX, apply_ros_env_here

from flexarm_model import metrics as M
from flexarm_tools import demo as D

OMEGA = 2 * math.pi * 1.55
ZETA = 0.05  # fast decay, so the test signals are short
TARGET = math.radians(60.0)


def ring(t, amp, zeta=ZETA):
    return amp * np.exp(-zeta * OMEGA * t) * np.sin(OMEGA * t)


def feed(watch, t, theta, w_dyn):
    for ti, thi, wi in zip(t, theta, w_dyn):
        watch.add(float(ti), float(thi), float(wi))
        if watch.done:
            break


def test_watch_settles_when_the_envelope_enters_the_band():
    lines = []
    c = D.SettleCriterion()
    w = D.MoveWatch(TARGET, c, lines.append, progress_period=1.0)
    t = np.arange(0, 30, 0.01)
    amp = 5e-3
    feed(w, t, np.full(t.size, TARGET), ring(t, amp))
    # the envelope amp·e^{−ζωt} crosses the live band (0.8 mm) at t* (closed form); the last
    # excursion above the band lies within half a period before t*
    t_star = math.log(amp / (D.LIVE_BAND_MARGIN * c.band_deflection)) / (ZETA * OMEGA)
    assert w.t_reached == 0.0
    assert w.done and w.t_settled is not None
    assert t_star - 0.5 * 2 * math.pi / OMEGA - 0.02 <= w.t_settled <= t_star + 0.02
    assert w.t_last == pytest.approx(w.t_settled + c.hold, abs=0.011)
    assert w.max_abs_dyn == pytest.approx(np.max(np.abs(ring(t[t <= w.t_last], amp))), rel=1e-9)
    progress = [x for x in lines if "θ " in x]
    assert len(progress) == int(w.t_last)  # one line per sim second
    assert "settled (live)" in lines[-1]


def test_watch_gives_up_on_a_sustained_ring_after_the_timeout():
    lines = []
    c = D.SettleCriterion(timeout=6.0)
    w = D.MoveWatch(TARGET, c, lines.append, progress_period=2.0, t_origin=100.0)
    t = 100.0 + np.arange(0, 20, 0.01)
    theta = TARGET - math.radians(20) * np.clip(1 - (t - 100.0) / 4.0, 0, None)  # arrives at 104 s
    feed(w, t, theta, ring(t - 100.0, 3e-3, zeta=0.0))
    assert w.t_reached == pytest.approx(104.0 - 4.0 * 0.5 / 20, abs=0.011)  # within 0.5° of it
    assert w.done and w.t_settled is None
    assert w.t_last == pytest.approx(w.t_reached + 6.0, abs=0.011)
    assert "NOT settled" in lines[-1]
    assert any(x.lstrip().startswith("t     2.0 s") for x in lines)  # printed on sim time − origin


def run_metrics(t, theta, theta_T, w_dyn):
    return M.compute_metrics(
        t, theta, theta_T=theta_T, tip_deflection=static(theta) + w_dyn, static_tip_deflection=static
    )


def static(theta):
    return -0.117 * np.cos(theta)


def two_moves(w1, w2, t1=20.0, t_end=40.0):
    """Two step moves at 1 s and t1 (θ jumps onto the target): ω_dyn given per move."""
    t = np.arange(0, t_end, 0.001)
    theta_T = np.where(t < 1.0, math.radians(10), np.where(t < t1, math.radians(60), math.radians(10)))
    theta = theta_T.copy()
    theta[t < 1.0] = math.radians(10)
    w = np.where(t < 1.0, 0.0, np.where(t < t1, w1(t - 1.0), w2(t - t1)))
    return t, theta, theta_T, w


def test_verdict_passes_settled_moves_within_the_bound():
    t, th, thT, w = two_moves(lambda s: ring(s, 1.8e-3), lambda s: ring(s, 1.5e-3))
    ok, lines = D.verdict(run_metrics(t, th, thT, w), D.SettleCriterion(), 2, "test", t[-1])
    assert ok, lines
    assert lines[-1].startswith("verdict PASS")
    assert sum("settled yes" in x for x in lines) == 2


def test_verdict_fails_above_the_bound_and_says_by_how_much():
    t, th, thT, w = two_moves(lambda s: ring(s, 3e-3), lambda s: ring(s, 1.5e-3))
    m = run_metrics(t, th, thT, w)
    ok, lines = D.verdict(m, D.SettleCriterion(), 2, "test", t[-1])
    assert not ok
    worst = np.max(np.abs(w[(t >= 1.0) & (t < 20.0)]))
    assert f"{worst * 1e3:.2f} mm > 2 mm" in lines[-1]
    # a looser bound, as an option: passes
    ok, _ = D.verdict(m, D.SettleCriterion(max_dynamic_tip=3.5e-3), 2, "test", t[-1])
    assert ok


def test_verdict_does_not_take_a_ring_through_the_band_for_settled():
    """A sustained 1.5 mm ring whose window ends at a zero crossing: the metrics'
    last-sample rule calls it settled a few ms before the end; the verdict does not."""
    period = 2 * math.pi / OMEGA
    t1 = 1.0 + 12 * period  # the first move's window ends exactly at a zero crossing
    t, th, thT, w = two_moves(lambda s: ring(s, 1.5e-3, zeta=0.0), lambda s: 0.0 * s, t1=t1)
    m = run_metrics(t, th, thT, w)
    assert math.isfinite(m.moves[0].settling_time)  # what the metrics say
    ok, lines = D.verdict(m, D.SettleCriterion(), 2, "test", t[-1])
    assert not ok
    assert "move 1 (60.0 deg) did not settle (inside the bands only the last" in lines[-1]
    assert "settled yes" in lines[2]  # the second move (ω_dyn = 0) settles


def test_verdict_counts_moves():
    t, th, thT, w = two_moves(lambda s: 0 * s, lambda s: 0 * s)
    ok, lines = D.verdict(run_metrics(t, th, thT, w), D.SettleCriterion(), 3, "test", t[-1])
    assert not ok and "2 moves found in the data for 3 targets sent" in lines[-1]


def test_cdr_stamp_is_read_from_rclpy_serialized_bytes():
    # The live monitor keys samples by flexarm_bag.bag_reader.header_stamp_ns of the raw bytes.
    import struct

    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState

    from flexarm_bag.bag_reader import header_stamp_ns

    for sec, nsec in ((0, 0), (12, 345_000_000), (1_797_475_306, 999_999_999)):
        m = JointState()
        m.header.stamp.sec, m.header.stamp.nanosec = sec, nsec
        m.header.frame_id = "base_link"
        m.name = ["theta"]
        m.position = [0.5]
        assert header_stamp_ns(serialize_message(m)) == sec * 10**9 + nsec
    with pytest.raises(struct.error):  # what the monitor's _key takes as "no sample"
        header_stamp_ns(b"\x00\x01\x00\x00")


def test_cli_rejects_bad_bounds():
    for argv in (
        ["--max-dynamic-tip-mm", "0"],
        ["--settle-band-mm", "-1"],
        ["--settle-timeout", "nan"],
        ["--rest-before", "-1"],
    ):
        with pytest.raises(SystemExit) as e:
            D.main(argv)
        assert e.value.code == 2


@pytest.mark.timeout(120)
def test_live_monitor_over_dds_pairs_and_decimates_real_messages():
    """A publisher (own rclpy context) sends /joint_states and /tip_deflection at
    1 kHz stamps; the demo's node takes every 10th stamp of each, pairs θ and ω
    of the same stamp and feeds ω − ω_s(θ) to the watch."""
    import rclpy
    from sensor_msgs.msg import JointState

    apply_ros_env_here()
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=_DOMAIN)
    pub_node = rclpy.create_node("fake_rig", context=ctx)
    pub_js = pub_node.create_publisher(JointState, PREFIX + "/joint_states", 100)
    pub_tip = pub_node.create_publisher(JointState, PREFIX + "/tip_deflection", 100)
    node = D._DemoNode(_DOMAIN, static, prefix=PREFIX)
    lines = []
    watch = D.MoveWatch(TARGET, D.SettleCriterion(timeout=1e9), lines.append, progress_period=0.5)
    node.watch = watch

    def theta_of(k):
        return TARGET - 0.01 + 1e-5 * k

    def w_dyn_of(k):
        return 3e-3 * math.sin(2 * math.pi * k / 640.0)

    sent = {}
    stop = threading.Event()

    def publish():
        k = 0
        while not stop.is_set() and k < 4000:
            if pub_js.get_subscription_count() == 0 or pub_tip.get_subscription_count() == 0:
                time.sleep(0.05)
                continue
            order = ((pub_js, theta_of(k)), (pub_tip, None))
            if k % 20 == 10:  # ω before its θ: the node must wait for the θ of that stamp
                order = order[::-1]
            for pub, value in order:
                m = JointState()
                m.header.stamp.sec, m.header.stamp.nanosec = divmod(k * 1_000_000, 10**9)
                if value is not None:
                    m.name, m.position = ["theta"], [value]
                else:
                    m.name = ["tip_deflection"]
                    m.position = [float(static(theta_of(k))) + w_dyn_of(k)]
                pub.publish(m)
            sent[k] = True
            k += 1
            time.sleep(0.001)

    th = threading.Thread(target=publish, daemon=True)
    th.start()
    try:
        end = time.monotonic() + 60
        while th.is_alive() and time.monotonic() < end:
            node.spin(0.2)
        node.spin(0.5)
    finally:
        stop.set()
        th.join(5)
        node.close()
        pub_node.destroy_node()
        ctx.try_shutdown()
    got = node.samples
    assert len(got) >= 0.5 * len(sent) / D.LIVE_DECIMATION, (len(got), len(sent))
    for t, theta, w, _ in got:
        k = round(t * 1000)
        assert k % D.LIVE_DECIMATION == 0 and abs(t * 1000 - k) < 1e-6
        assert theta == theta_of(k)  # paired with θ of its own stamp, exactly
        assert w == pytest.approx(float(static(theta_of(k))) + w_dyn_of(k), abs=1e-15)
    ks = [round(s[0] * 1000) for s in got]
    expected_max = max(abs(w_dyn_of(k)) for k in ks)
    assert watch.max_abs_dyn == pytest.approx(expected_max, abs=1e-12)
    assert any("θ " in x for x in lines)  # progress lines on the sample stamps


def test_recorder_losses_are_reported(tmp_path):
    """The recorder's exit line (recorder_node's format) with losses gives a note; a
    clean one or no log gives none."""
    log = tmp_path / "recorder.log"
    log.write_text("recorder: closed /x/bag: 288776 written, 0 dropped, 34 lost (714 published before subscription)\n")
    assert D.recorder_losses(log) == (
        "recorder: 288776 messages written, 0 dropped, 34 lost (DDS sequence gaps): the bag has gaps there"
    )
    log.write_text("recorder: closed /x/bag: 10 written, 0 dropped, 0 lost\n")
    assert D.recorder_losses(log) == ""
    assert D.recorder_losses(tmp_path / "absent.log") == ""
