"""The topic contract: every interface topic's name and message type, in one place.

docs/CONTRACTS.md ("Topics") says what each carries; tests/test_topic_contract.py checks that
its table and this one agree. Node inputs (the foreign-publisher checks), the recorder's
default list and its type table derive from here.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Topic:
    name: str
    type: str  # ROS 2 type name, e.g. "sensor_msgs/msg/JointState"
    # A 1 kHz stream: published reliable (every subscriber matches, ``ros2 topic echo`` too), read
    # best effort by the graph's own nodes (reader_qos): a lost sample is superseded within a
    # millisecond, and a reliable reader costs its writer more (benchmarks/bench_dds_publish.py:
    # 124 us a publish to two reliable readers, 89 us to two best-effort ones).
    stream: bool = False


JOINT_STATES = Topic("/joint_states", "sensor_msgs/msg/JointState", stream=True)
TIP_POSITION = Topic("/tip_position", "geometry_msgs/msg/PointStamped", stream=True)
TIP_DEFLECTION = Topic("/tip_deflection", "sensor_msgs/msg/JointState", stream=True)
TARGET_ANGLE = Topic("/target_angle", "std_msgs/msg/Float64")
DESIRED_TRAJECTORY = Topic("/desired_trajectory", "trajectory_msgs/msg/JointTrajectory")
TORQUE_COMMAND = Topic("/torque_command", "sensor_msgs/msg/JointState", stream=True)  # name [theta], effort [tau]
VALVE_COMMAND = Topic("/valve_command", "std_msgs/msg/Float64", stream=True)
E_STOP = Topic("/e_stop", "std_msgs/msg/Bool")
DIAGNOSTICS = Topic("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray")
CLOCK = Topic("/clock", "rosgraph_msgs/msg/Clock")

#: the interface between the rig's nodes, in the order of docs/CONTRACTS.md; what a bag records
INTERFACE = (
    JOINT_STATES,
    TIP_POSITION,
    TIP_DEFLECTION,
    TARGET_ANGLE,
    DESIRED_TRAJECTORY,
    TORQUE_COMMAND,
    VALVE_COMMAND,
    E_STOP,
    DIAGNOSTICS,
)


def types(*topics: Topic) -> dict[str, str]:
    """name -> type of ``topics`` (e.g. a node's inputs, for the foreign-publisher check)."""
    return {t.name: t.type for t in topics}


def reader_qos(topic: Topic, depth: int):
    """What the graph's nodes subscribe ``topic`` with: best effort for a stream, else reliable
    (keep last ``depth`` either way). rclpy is imported here, not above: the names alone serve
    tools without a ROS graph (bag analysis)."""
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

    rel = ReliabilityPolicy.BEST_EFFORT if topic.stream else ReliabilityPolicy.RELIABLE
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=int(depth), reliability=rel)
