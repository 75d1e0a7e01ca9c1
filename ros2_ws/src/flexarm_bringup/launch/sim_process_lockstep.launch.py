"""ros2 launch flexarm_bringup sim_process_lockstep.launch.py  [localhost_only:=true]

The nodes, parameter files and start order come from config/graphs/sim_process_lockstep.yaml,
the same file that `flexarm launch sim_process_lockstep` reads.
"""

from flexarm_bringup.launch_support import generate_graph_launch_description

GRAPH = "sim_process_lockstep"


def generate_launch_description():
    return generate_graph_launch_description(GRAPH)
