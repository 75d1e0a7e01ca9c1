"""Simulated rig: the plant plus the three drivers (full ROS 2 install).

    ros2 launch flexarm_sim sim_rig.launch.py actuator:=hydraulic

The same graph as ``flexarm launch sim_rig`` on a pip install.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, IncludeLaunchDescription
from launch.launch_description_sources import PythonLaunchDescriptionSource
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def generate_launch_description():
    plant_yaml = os.path.join(get_package_share_directory("flexarm_sim"), "config", "plant.yaml")
    drivers = os.path.join(get_package_share_directory("flexarm_driver"), "launch", "drivers.launch.py")
    actuator = LaunchConfiguration("actuator")
    return LaunchDescription(
        [
            DeclareLaunchArgument("actuator", default_value="torque", description="torque | hydraulic"),
            DeclareLaunchArgument("timing", default_value="realtime", description="realtime | lockstep"),
            Node(
                package="flexarm_sim",
                executable="plant",
                name="plant",
                output="screen",
                parameters=[plant_yaml, {"actuator": actuator, "timing": LaunchConfiguration("timing")}],
            ),
            IncludeLaunchDescription(
                PythonLaunchDescriptionSource(drivers), launch_arguments={"valve_mode": actuator}.items()
            ),
        ]
    )
