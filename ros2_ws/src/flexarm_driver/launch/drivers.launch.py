"""The rig's three driver nodes (full ROS 2 install): ros2 launch flexarm_driver drivers.launch.py.

On the rig: ``can_interface:=socketcan`` (channel can0); against the simulator the
defaults (socketcand on 127.0.0.1:29536, tracker TCP 127.0.0.1:29537) apply.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def generate_launch_description():
    config = os.path.join(get_package_share_directory("flexarm_driver"), "config", "driver.yaml")
    params = [
        config,
        {"can.interface": LaunchConfiguration("can_interface"), "can.channel": LaunchConfiguration("can_channel")},
    ]
    return LaunchDescription(
        [
            DeclareLaunchArgument(
                "can_interface",
                default_value="socketcand",
                description="python-can interface: socketcand (simulator) or socketcan (rig)",
            ),
            DeclareLaunchArgument("can_channel", default_value="can0"),
            DeclareLaunchArgument(
                "valve_mode",
                default_value="torque",
                description="torque (ideal drive) or hydraulic; must match the plant/rig",
            ),
            Node(
                package="flexarm_driver",
                executable="can_sensors",
                name="can_sensors",
                parameters=params,
                output="screen",
            ),
            Node(
                package="flexarm_driver",
                executable="tracker_bridge",
                name="tracker_bridge",
                parameters=[config],
                output="screen",
            ),
            Node(
                package="flexarm_driver",
                executable="valve_output",
                name="valve_output",
                parameters=params + [{"mode": LaunchConfiguration("valve_mode")}],
                output="screen",
            ),
        ]
    )
