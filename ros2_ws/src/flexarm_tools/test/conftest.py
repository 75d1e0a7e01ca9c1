"""The recorder's test helpers (ROS environment, node processes) are flexarm_bag's: shared, not copied."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "flexarm_bag" / "test"))
