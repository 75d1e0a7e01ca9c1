"""ros2 launch flexarm_bringup rig_process.launch.py  [localhost_only:=true]

The nodes, parameter files and start order come from config/graphs/rig_process.yaml,
the same file that `flexarm launch rig_process` reads.
"""

from flexarm_bringup.launch_support import generate_graph_launch_description

GRAPH = "rig_process"


def generate_launch_description():
    return generate_graph_launch_description(GRAPH)
