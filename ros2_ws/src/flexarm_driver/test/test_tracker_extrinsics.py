"""tracker_bridge converts each tracker line from the tracker's frame to base_link
(``tracker_to_base.*``) before its plausibility and deflection math.

In process, over loopback DDS: a fake tracker (TCP) sends lines of a tip whose position is
computed here, in the frame of a tracker standing at a known pose (hand-written rotation
matrices, not flexarm_driver.extrinsics); a helper node named ``can_sensors`` publishes theta
at the lines' stamps. With the bridge told the true pose, /tip_position is the tip in
base_link and /tip_deflection the deflection that made it; with its yaw 10 deg off, the
along-link check refuses every line and /diagnostics says why.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from conftest import LoopbackServer
from flexarm_driver.wire import encode_tracker_line

L, THETA, OMEGA = 4.5, 0.5, -0.09  # link length [m], hub angle [rad], tip deflection [m]
T_TRUE, RPY_TRUE = (6.0, -2.5, 0.8), (0.05, -0.03, 2.3)  # the tracker's true pose in base_link


def _rot(roll, pitch, yaw):
    cr, sr, cp, sp, cy, sy = (
        math.cos(roll),
        math.sin(roll),
        math.cos(pitch),
        math.sin(pitch),
        math.cos(yaw),
        math.sin(yaw),
    )
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


# The tip in base_link (REP-103: x along the link at theta = 0, z up; omega along the normal
# toward increasing theta) and, as the tracker measures it, in its own frame.
TIP_BASE = np.array([L * math.cos(THETA) - OMEGA * math.sin(THETA), 0.0, L * math.sin(THETA) + OMEGA * math.cos(THETA)])
TIP_TRACKER = _rot(*RPY_TRUE).T @ (TIP_BASE - np.array(T_TRUE))


class _Tracker(LoopbackServer):
    """The tracker: the test writes its lines to the newest connection."""


@pytest.fixture
def run_bridge(in_process_graph):
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PointStamped
    from sensor_msgs.msg import JointState

    from flexarm_driver.tracker_bridge import TrackerBridgeNode

    tracker = _Tracker()

    def run(translation, rpy, seconds=3.0):
        """Start the bridge with this calibration, stream lines + theta; what came out."""
        g = in_process_graph(spin_period=0.01)
        node = g.start(
            TrackerBridgeNode,
            {
                "tcp.port": tracker.port,
                "autostart": True,
                "tracker_to_base.translation": list(translation),
                "tracker_to_base.rpy": list(rpy),
                # a starved test process: no silence reconnects, theta may come late
                "silence_timeout": 5.0,
                "reconnect_period": 30.0,
                "theta_wait": 1.0,
            },
        )
        helper = g.helper("can_sensors")  # the allowed /joint_states source
        out = {"def": [], "pos": [], "diag": []}
        helper.create_subscription(JointState, "/tip_deflection", out["def"].append, 1000)
        helper.create_subscription(PointStamped, "/tip_position", out["pos"].append, 1000)
        helper.create_subscription(
            DiagnosticArray,
            "/diagnostics",
            lambda m: out["diag"].extend(s for s in m.status if s.name.endswith("tracker_bridge")),
            100,
        )
        pub = helper.create_publisher(JointState, "/joint_states", 1000)
        end = time.monotonic() + 20
        while not (tracker.socks and node.connected) and time.monotonic() < end:
            time.sleep(0.01)
        assert tracker.socks and node.connected, "the bridge never connected"
        time.sleep(0.5)  # the bridge's graph check sees the helper as the one /joint_states source
        k, t0 = 0, time.monotonic()
        while time.monotonic() - t0 < seconds:
            lines = []
            for _ in range(10):  # 10 ms of the 1 kHz streams at a time
                k += 1
                t = 100.0 + 1e-3 * k
                js = JointState(name=["theta"], position=[THETA], velocity=[0.0])
                js.header.stamp.sec, js.header.stamp.nanosec = int(t), int(round((t - int(t)) * 1e9))
                pub.publish(js)
                lines.append(encode_tracker_line(k, t, tuple(float(v) for v in TIP_TRACKER)))
            tracker.socks[-1].sendall(b"".join(lines))
            time.sleep(0.01)
        time.sleep(1.5)  # the last lines resolved, the 1 Hz diagnostics out
        return node, out, k

    try:
        yield run
    finally:
        tracker.close()


@pytest.mark.slow
def test_matching_extrinsics_give_the_tip_in_base_link_and_its_deflection(run_bridge):
    node, out, sent = run_bridge(T_TRUE, RPY_TRUE)
    assert len(out["pos"]) > 0.5 * sent and len(out["def"]) > 0.5 * sent, (len(out["pos"]), len(out["def"]), sent)
    for m in out["pos"]:
        assert m.header.frame_id == "base_link"
        # the line's 9 decimals are its only error
        assert (m.point.x, m.point.y, m.point.z) == pytest.approx(tuple(TIP_BASE), abs=1e-8)
    for m in out["def"]:
        assert list(m.name) == ["tip_deflection"] and m.position[0] == pytest.approx(OMEGA, abs=1e-8)
    assert node.status()["counters"].get("implausible_target", 0) == 0


@pytest.mark.slow
def test_a_wrong_tracker_pose_is_refused_by_the_along_link_check(run_bridge):
    # The bridge's yaw 10 deg off: the tip lands 0.35 m short along the link (at theta = 0.5).
    rpy = (RPY_TRUE[0], RPY_TRUE[1], RPY_TRUE[2] + math.radians(10.0))
    node, out, sent = run_bridge(T_TRUE, rpy)
    assert out["def"] == [], f"{len(out['def'])} deflections published from a wrong frame"
    counters = node.status()["counters"]
    assert counters["implausible_target"] > 0.5 * sent, (counters, sent)
    # /diagnostics says why: counted, the reason, the level
    last = out["diag"][-1]
    values = {kv.key: kv.value for kv in last.values}
    assert int(values["implausible_target"]) > 0.5 * sent, values
    assert "not the tip" in values["last_dropped_line"] and "tracker_to_base" in values["last_dropped_line"], values
    assert abs(float(values["last_along"]) - L) > 0.2, values
    # while the lines came: WARN (or ERROR by the dropped share), naming the reason
    said = [s for s in out["diag"] if "implausible_target" in s.message]
    assert said and all(s.level in (b"\x01", b"\x02") for s in said), [s.message for s in out["diag"]][-5:]
