"""The planner node as a real process over DDS (loopback, own domain).

A probe node publishes /joint_states, /tip_deflection and /torque_command
like the driver and controller do, sends targets and listens to
/desired_trajectory and /diagnostics.
"""

from __future__ import annotations

import math
import time

import pytest

from conftest import REPO_ROOT

pytestmark = pytest.mark.slow  # real SB3 training / real processes

POLICY = REPO_ROOT / "ros2_ws" / "src" / "flexarm_planner" / "policies" / "sac_policy"


def _probe(ros_node):
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64
    from trajectory_msgs.msg import JointTrajectory

    node = ros_node("planner_probe")
    got = {"traj": [], "diag": []}
    node.create_subscription(JointTrajectory, "/desired_trajectory", got["traj"].append, 10)
    node.create_subscription(DiagnosticArray, "/diagnostics", got["diag"].append, 10)
    pub_js = node.create_publisher(JointState, "/joint_states", 10)
    pub_tip = node.create_publisher(JointState, "/tip_deflection", 10)
    pub_tau = node.create_publisher(JointState, "/torque_command", 10)
    pub_target = node.create_publisher(Float64, "/target_angle", 10)

    def sense():
        js = JointState(name=["theta"], position=[0.5], velocity=[0.0], effort=[900.0])
        js.header.stamp = node.get_clock().now().to_msg()
        pub_js.publish(js)
        pub_tip.publish(JointState(name=["tip_deflection"], position=[-0.1], velocity=[0.0]))
        tau = JointState(name=["theta"], effort=[900.0])  # the controller's stamped command
        tau.header.stamp = js.header.stamp
        pub_tau.publish(tau)

    node.create_timer(0.02, sense)
    return node, got, pub_target


#: the probe stands in for the sensors and the controller (the planner's single-source check)
PROBE_SOURCES = [
    x for t in ("joint_states", "tip_deflection", "torque_command") for x in ("-p", f"sources.{t}:=[planner_probe]")
]


def _wait_traj(ros_node, got, n, timeout=20.0):
    k = len(got["traj"])
    assert ros_node.spin_until(lambda: len(got["traj"]) >= k + n, timeout), "no /desired_trajectory"
    return got["traj"][-1]


@pytest.mark.parametrize("planner", ["cpt", "sac"])
def test_refuses_bad_targets_and_moves_on_a_good_one(processes, ros_node, planner):
    from std_msgs.msg import Float64

    if planner == "sac":
        assert POLICY.with_suffix(".onnx").exists(), "the shipped policy is missing"
    proc = processes.start_module(
        "flexarm_planner.planner_node", name="sac_planner", ros_args=["-p", f"planner:={planner}", *PROBE_SOURCES]
    )
    proc.wait_for_line(r"planner '%s' at 10 Hz" % planner, timeout=30)
    node, got, pub_target = _probe(ros_node)
    first = _wait_traj(ros_node, got, 3)
    # A hold is a plan of one knot, on the plan's own time base (docs/CONTRACTS.md).
    assert list(first.joint_names) == ["theta"] and len(first.points) == 1
    assert all(p.positions[0] == pytest.approx(0.5) for p in first.points)
    assert first.points[0].velocities[0] == 0.0
    # wait until the planner has subscribed to /target_angle
    assert ros_node.spin_until(lambda: pub_target.get_subscription_count() > 0, 10)
    for bad in (float("nan"), float("inf"), -0.2, math.radians(95.0)):
        pub_target.publish(Float64(data=bad))
        proc.wait_for_line(r"refused target", timeout=10)
    ros_node.spin_for(0.5)
    held = _wait_traj(ros_node, got, 3)
    assert all(p.positions[0] == pytest.approx(0.5) and p.velocities[0] == 0.0 for p in held.points)
    assert proc.output().count("refused target") >= 4
    assert any(st.level == b"\x02" and "refused" in st.message for a in got["diag"] for st in a.status)
    # a valid target starts a move
    pub_target.publish(Float64(data=0.8))
    proc.wait_for_line(r"move 28\.6\d deg -> 45\.84 deg", timeout=10)
    if planner == "sac":
        # The node must send exactly what the shipped policy, run by SACPlanner offline on the
        # probe's (constant) measurements, says: one of its decisions' intervals, point by point.
        import numpy as np

        from flexarm_model import load_params
        from flexarm_planner.planners import Observation, make_planner
        from flexarm_planner.policy import load_policy

        offline = make_planner("sac", params=load_params(), policy=load_policy(POLICY))
        offline.reset(0.5, 0.8)
        obs = Observation(0.5, 0.0, 900.0, -0.1, 0.0)
        segs = [offline.step(obs) for _ in range(300)]
        moving = [s.theta_d for s in segs[1:] if np.ptp(s.theta_d) > 1e-9]
        assert moving, "the shipped policy does not move the probe's arm offline"

        def ok(m):
            pos = np.array([p.positions[0] for p in m.points[: len(segs[0].t)]])
            if any(pos.shape == q.shape and np.max(np.abs(pos - q)) < 1e-6 for q in moving):
                return True
            # A hold on a late input (a loaded machine) restarts the move from where θ_d
            # stopped: then the message is the first decision of a move from there.
            again = make_planner("sac", params=load_params(), policy=load_policy(POLICY))
            again.reset(float(pos[0]), 0.8)
            q = again.step(obs).theta_d
            return pos.shape == q.shape and np.ptp(q) > 1e-9 and np.max(np.abs(pos - q)) < 1e-6
    else:
        # The whole plan (docs/CONTRACTS.md): knots that head up to the target and end at rest there.
        def ok(m):
            last = m.points[-1]
            rising = max(p.velocities[0] for p in m.points) > 0
            return len(m.points) > 1 and rising and last.positions[0] == pytest.approx(0.8) and last.velocities[0] == 0

    deadline = time.monotonic() + 10
    moved = False
    while time.monotonic() < deadline and not moved:
        moved = ok(_wait_traj(ros_node, got, 1))
    assert moved, f"theta_d did not start the move as the planner prescribes; node said: {proc.output()[-1500:]}"
    assert proc.poll() is None
    assert proc.stop() == 0


def test_invalid_parameter_refused_at_start(processes):
    proc = processes.start_module("flexarm_planner.planner_node", name="sac_planner", ros_args=["-p", "planner:=bogus"])
    proc.wait_for_line(r"planner must be one of", timeout=30)
    assert proc.wait(15) != 0


def test_runtime_parameter_changes_validated(processes, ros_node):
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters

    proc = processes.start_module("flexarm_planner.planner_node", name="sac_planner", ros_args=["-p", "planner:=cpt"])
    proc.wait_for_line(r"planner 'cpt' at 10 Hz", timeout=30)
    node = ros_node("param_probe")
    cli = node.create_client(SetParameters, "/sac_planner/set_parameters")
    assert ros_node.spin_until(lambda: cli.service_is_ready(), 15)

    def set_param(name, value):
        pv = (
            ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=value)
            if isinstance(value, str)
            else ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=value)
        )
        fut = cli.call_async(SetParameters.Request(parameters=[Parameter(name=name, value=pv)]))
        assert ros_node.spin_until(fut.done, 10)
        return fut.result().results[0]

    r = set_param("planner", "bogus")
    assert not r.successful and "planner must be one of" in r.reason
    r = set_param("stale_timeout_s", float("nan"))
    assert not r.successful
    r = set_param("planner", "zvd")
    assert r.successful
    proc.wait_for_line(r"planner switched to 'zvd'", timeout=10)
    assert proc.stop() == 0


def test_no_move_starts_while_a_second_source_is_on_joint_states(processes, ros_node):
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64

    proc = processes.start_module(
        "flexarm_planner.planner_node", name="sac_planner", ros_args=["-p", "planner:=zvd", *PROBE_SOURCES]
    )
    proc.wait_for_line(r"planner 'zvd' at 10 Hz", timeout=30)
    node, got, pub_target = _probe(ros_node)
    _wait_traj(ros_node, got, 3)
    assert ros_node.spin_until(lambda: pub_target.get_subscription_count() > 0, 10)
    rogue = ros_node("rogue_sensor")
    pub_rogue = rogue.create_publisher(JointState, "/joint_states", 10)
    proc.wait_for_line(r"second source on an input topic \(no move starts while it is there\).*rogue_sensor", 20)

    def diag(pred):
        return [st for a in got["diag"] for st in a.status if st.name.endswith("planner") and pred(st)]

    assert ros_node.spin_until(
        lambda: diag(lambda st: "rogue_sensor" in dict((kv.key, kv.value) for kv in st.values)["second_sources"]), 10
    )
    pub_target.publish(Float64(data=0.8))
    proc.wait_for_line(r"refused target: a second source on an input .*rogue_sensor.*nothing moves", 20)
    # The reference stays where it held.
    for _ in range(5):
        last = _wait_traj(ros_node, got, 1)
        assert len(last.points) == 1 and last.points[0].positions[0] == pytest.approx(0.5)
    rogue.destroy_publisher(pub_rogue)
    proc.wait_for_line(r"second source gone: .*rogue_sensor", 20)
    ros_node.spin_for(1.5)  # the planner's check runs once a second
    pub_target.publish(Float64(data=0.8))
    proc.wait_for_line(r"move 28.65 deg -> 45.84 deg with planner zvd", 20)
    assert proc.stop() == 0
