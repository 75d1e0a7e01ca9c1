"""The controller's messages to and from plain values (docs/CONTRACTS.md): no state, no node.

Malformed input raises ValueError saying why; the node counts and refuses it.
"""

from __future__ import annotations

from rclpy.time import Time
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint


def stamp_s(header) -> float:
    return header.stamp.sec + 1e-9 * header.stamp.nanosec


def joint_sample(msg: JointState) -> tuple[float, float, float | None]:
    """(theta [rad], theta_dot [rad/s] or NaN, effort [N m] or None) of joint ``theta``
    (the first joint of an unnamed message)."""
    try:
        i = list(msg.name).index("theta") if msg.name else 0
        theta = float(msg.position[i])
        theta_dot = float(msg.velocity[i]) if len(msg.velocity) > i else float("nan")
        effort = float(msg.effort[i]) if len(msg.effort) > i else None
    except (ValueError, IndexError) as exc:
        raise ValueError(f"no theta in /joint_states: {exc}") from None
    return theta, theta_dot, effort


def tip_sample(msg: JointState) -> float:
    """w(L) [m] of joint ``tip_deflection`` (the first of an unnamed message)."""
    try:
        i = list(msg.name).index("tip_deflection") if msg.name else 0
        return float(msg.position[i])
    except (ValueError, IndexError) as exc:
        raise ValueError(f"no tip_deflection in /tip_deflection: {exc}") from None


def parse_trajectory(msg: JointTrajectory):
    """(times, positions, velocities|None, accelerations|None) of joint ``theta``; ValueError says why.

    Each point holds one value per joint name in positions, and in velocities /
    accelerations either one per joint or none, the same for every point.
    """
    names = list(msg.joint_names)
    if "theta" not in names:
        raise ValueError(f"joint_names {names} has no 'theta'")
    j, n_j = names.index("theta"), len(names)
    if not msg.points:
        raise ValueError("no points")
    times, pos, vel, acc = [], [], [], []
    for k, p in enumerate(msg.points):
        if len(p.positions) != n_j:
            raise ValueError(f"point {k}: {len(p.positions)} positions for {n_j} joint(s)")
        for field, out in (("velocities", vel), ("accelerations", acc)):
            values = getattr(p, field)
            if len(values) not in (0, n_j):
                raise ValueError(f"point {k}: {len(values)} {field} for {n_j} joint(s)")
            if len(values):
                out.append(values[j])
        times.append(p.time_from_start.sec + 1e-9 * p.time_from_start.nanosec)
        pos.append(p.positions[j])
    for field, out in (("velocities", vel), ("accelerations", acc)):
        if out and len(out) != len(pos):
            raise ValueError(f"{field} given for {len(out)} of {len(pos)} points")
    return times, pos, vel or None, acc or None


def torque_command(ros_now_s: float, tau: float) -> JointState:
    """/torque_command: name ['theta'], effort [tau N m], stamped with the cycle's ROS time
    (analysis measures sensor -> command latency from it)."""
    cmd = JointState()
    cmd.header.stamp = Time(nanoseconds=int(round(ros_now_s * 1e9))).to_msg()
    cmd.name = ["theta"]
    cmd.effort = [float(tau)]
    return cmd


def estimate(stamp, est) -> JointState:
    """/control/estimate: names ['theta', 'tip_deflection'], position [theta_hat, w_hat(L)],
    velocity their rates, effort [root moment estimate N m, 0]; frame_id empty (joint space)."""
    m = JointState()
    m.header.stamp = stamp
    m.name = ["theta", "tip_deflection"]
    m.position = [est.theta, est.tip_deflection]
    m.velocity = [est.theta_dot, est.tip_deflection_rate]
    m.effort = [est.root_moment, 0.0]
    return m


def reference(stamp, out, tau: float) -> JointTrajectory:
    """/control/reference: one point, theta_d and its rates, effort [tau N m]."""
    r = JointTrajectory()
    r.header.stamp = stamp
    r.joint_names = ["theta"]
    pt = JointTrajectoryPoint()
    pt.positions = [out.theta_d]
    pt.velocities = [out.theta_d_dot]
    pt.accelerations = [out.theta_d_ddot]
    pt.effort = [float(tau)]
    r.points = [pt]
    return r
