"""``ros2 run flexarm_control pde_controller``: the controller node with law = pde."""

import sys

from .controller_node import main_pde as main

if __name__ == "__main__":
    sys.exit(main())
