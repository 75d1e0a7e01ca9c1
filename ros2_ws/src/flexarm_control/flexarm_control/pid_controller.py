"""``ros2 run flexarm_control pid_controller``: the controller node with law = pid (paper's baseline)."""

import sys

from .controller_node import main_pid as main

if __name__ == "__main__":
    sys.exit(main())
