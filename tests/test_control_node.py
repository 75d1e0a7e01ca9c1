"""The controller node as a process over real DDS: refusals at start and at run time,
arming on a live sensor stream, safe state with the reason on bad input, never NaN."""

from __future__ import annotations

import math

import pytest

from conftest import REPO_ROOT

CONTROLLER_YAML = REPO_ROOT / "ros2_ws" / "src" / "flexarm_control" / "config" / "controller.yaml"


def test_refuses_unstable_gains_at_start(processes):
    # alpha I_m = 15 > K_d = 10 breaks Lemma 2: a clear refusal, exit code 2, no clamping.
    ctrl = processes.start_module("flexarm_control.pde_controller", name="pde_controller", ros_args=["-p", "K_d:=10.0"])
    ctrl.wait_for_line(r"refused configuration: .*alpha\*I_m < K_d", timeout=90)
    assert ctrl.wait(30) == 2


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_runtime_refusal_arming_and_safe_state(processes, ros_node):
    from diagnostic_msgs.msg import DiagnosticArray
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import JointState

    from flexarm_model import ArmModel, load_params

    theta = 0.5
    tau_hold = ArmModel(load_params()).holding_torque(theta)
    ctrl = processes.start_module(
        "flexarm_control.pde_controller",
        name="pde_controller",
        ros_args=[
            "--params-file",
            str(CONTROLLER_YAML),
            "-p",
            "safety.joint_timeout:=0.5",
            "-p",
            "autostart:=true",
            # the probe stands in for can_sensors (single-source rule)
            "-p",
            "sources.joint_states:=[control_node_probe]",
        ],
    )
    ctrl.wait_for_line(r"law=pde", timeout=90)

    node = ros_node("control_node_probe")
    diags, taus, cmds, ests = [], [], [], []
    node.create_subscription(
        DiagnosticArray,
        "/diagnostics",
        lambda m: diags.extend(s for s in m.status if s.name.endswith("pde_controller")),
        10,
    )

    def on_tau(m):
        cmds.append(m)
        taus.append(m.effort[0] if len(m.effort) == 1 else math.nan)

    node.create_subscription(JointState, "/torque_command", on_tau, 10)
    node.create_subscription(JointState, "/control/estimate", ests.append, 10)
    pub = node.create_publisher(JointState, "/joint_states", 10)
    state = {"theta": theta}

    def send():
        m = JointState()
        m.header.stamp = node.get_clock().now().to_msg()
        m.name = ["theta"]
        m.position = [state["theta"]]
        m.velocity = [0.0]
        m.effort = [tau_hold]
        pub.publish(m)

    node.create_timer(0.005, send)
    assert ros_node.spin_until(lambda: any(d.message.startswith("armed") for d in diags), timeout=90), [
        d.message for d in diags[-3:]
    ]
    assert ros_node.spin_until(lambda: len(taus) > 20, timeout=30)
    assert all(math.isfinite(t) for t in taus)

    assert taus[-1] == pytest.approx(tau_hold, rel=0.05)  # holds the measured angle, no torque step
    # The stamped command (docs/CONTRACTS.md): joint theta, one effort, nothing else, stamped with the
    # controller's cycle time (ROS time: wall clock here), frame_id empty (joint space).
    m = cmds[-1]
    assert list(m.name) == ["theta"] and len(m.effort) == 1 and not len(m.position) and not len(m.velocity)
    assert m.header.frame_id == ""
    age = node.get_clock().now().nanoseconds * 1e-9 - (m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec)
    assert -0.05 < age < 10.0, age
    stamps = [c.header.stamp.sec + 1e-9 * c.header.stamp.nanosec for c in cmds]
    assert all(b >= a for a, b in zip(stamps, stamps[1:]))  # one per cycle, in cycle order
    # No state in frame_id: the estimate is joint space too (its mode is on /diagnostics).
    assert ros_node.spin_until(lambda: len(ests) > 5, timeout=30)
    assert all(e.header.frame_id == "" for e in ests)
    assert any(kv.key == "estimator_predicting" for d in diags if d.message.startswith("armed") for kv in d.values)

    cli = node.create_client(SetParameters, "/pde_controller/set_parameters")
    assert cli.wait_for_service(timeout_sec=30)

    def set_param(name, value):
        req = SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()])
        fut = cli.call_async(req)
        assert ros_node.spin_until(fut.done, timeout=30)
        return fut.result().results[0]

    r = set_param("K_d", 10.0)
    assert not r.successful and "alpha*I_m < K_d" in r.reason
    r = set_param("alpha", 1.5)  # beyond the descriptor's range and Lemma 1
    assert not r.successful
    assert set_param("K_p", 13000.0).successful

    # Non-finite input: safe state with the reason, commands stay finite (hold torque).
    n_before = len(diags)
    state["theta"] = float("nan")
    assert ros_node.spin_until(lambda: any("non-finite" in d.message for d in diags[n_before:]), timeout=30), [
        d.message for d in diags[-3:]
    ]
    n_tau = len(taus)
    ros_node.spin_for(0.5)
    assert all(math.isfinite(t) for t in taus[n_tau:])
