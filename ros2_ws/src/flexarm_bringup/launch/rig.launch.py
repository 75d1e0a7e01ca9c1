"""ros2 launch flexarm_bringup rig.launch.py  [localhost_only:=true]

The nodes, parameter files and start order come from config/graphs/rig.yaml,
the same file that `flexarm launch rig` reads.
"""

from flexarm_bringup.launch_support import generate_graph_launch_description

GRAPH = "rig"


def generate_launch_description():
    return generate_graph_launch_description(GRAPH)
