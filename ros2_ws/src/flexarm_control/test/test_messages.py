"""The controller's message conversions: property tests of the trajectory parser, the sample readers."""

from __future__ import annotations

import math

import pytest
from builtin_interfaces.msg import Duration
from hypothesis import given, settings
from hypothesis import strategies as st
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from flexarm_control import messages

finite = st.floats(-10.0, 10.0, allow_nan=False)


def _traj(names, rows, with_vel=True):
    msg = JointTrajectory(joint_names=list(names))
    for k, row in enumerate(rows):
        p = JointTrajectoryPoint(positions=list(row), time_from_start=Duration(sec=k, nanosec=5_000_000))
        if with_vel:
            p.velocities = [2.0 * x for x in row]
        msg.points.append(p)
    return msg


@settings(max_examples=60, deadline=None)
@given(
    names=st.permutations(["theta", "other", "third"]).map(lambda p: p[: 1 + p.index("theta")]),
    n=st.integers(1, 12),
    data=st.data(),
)
def test_parse_trajectory_takes_theta_s_column_whatever_the_joint_order(names, n, data):
    rows = [data.draw(st.lists(finite, min_size=len(names), max_size=len(names))) for _ in range(n)]
    times, pos, vel, acc = messages.parse_trajectory(_traj(names, rows))
    j = names.index("theta")
    assert pos == [r[j] for r in rows]
    assert vel == [2.0 * r[j] for r in rows]
    assert acc is None
    assert times == pytest.approx([k + 0.005 for k in range(n)])


@settings(max_examples=60, deadline=None)
@given(n=st.integers(2, 8), bad=st.integers(0, 7), extra=st.integers(1, 3))
def test_parse_trajectory_refuses_a_point_of_the_wrong_width(n, bad, extra):
    msg = _traj(["theta"], [[0.1]] * n)
    p = msg.points[bad % n]
    p.positions = [0.1] * (1 + extra)
    with pytest.raises(ValueError, match="positions for 1 joint"):
        messages.parse_trajectory(msg)


@pytest.mark.parametrize(
    "msg,why",
    [
        (_traj(["phi"], [[0.1]]), "no 'theta'"),
        (JointTrajectory(joint_names=["theta"]), "no points"),
    ],
)
def test_parse_trajectory_says_why(msg, why):
    with pytest.raises(ValueError, match=why):
        messages.parse_trajectory(msg)


def test_parse_trajectory_refuses_velocities_on_some_points_only():
    msg = _traj(["theta"], [[0.1], [0.2]])
    msg.points[1].velocities = []
    with pytest.raises(ValueError, match="velocities given for 1 of 2"):
        messages.parse_trajectory(msg)


def test_joint_sample_by_name_unnamed_and_without_rate_or_effort():
    named = JointState(name=["x", "theta"], position=[9.0, 0.5], velocity=[9.0, 0.1], effort=[9.0, 1400.0])
    assert messages.joint_sample(named) == (0.5, 0.1, 1400.0)
    theta, theta_dot, effort = messages.joint_sample(JointState(position=[0.3]))
    assert theta == 0.3 and math.isnan(theta_dot) and effort is None
    for bad in (JointState(name=["x"], position=[1.0]), JointState(name=["theta"])):
        with pytest.raises(ValueError):
            messages.joint_sample(bad)


def test_tip_sample_and_torque_command():
    assert messages.tip_sample(JointState(name=["tip_deflection"], position=[-0.1])) == -0.1
    with pytest.raises(ValueError):
        messages.tip_sample(JointState(name=["theta"], position=[0.1]))
    cmd = messages.torque_command(12.345678901, 1400.5)
    assert (cmd.name, list(cmd.effort)) == (["theta"], [1400.5])
    assert messages.stamp_s(cmd.header) == pytest.approx(12.345678901, abs=1e-9)
