"""The package floors of docs/architecture.md, read off the imports (ast, every module)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "ros2_ws" / "src"

#: floor of each package: a module may import packages on lower floors only
FLOORS = {
    "flexarm_model": 1,
    "flexarm_node": 1,
    "flexarm_driver": 2,
    "flexarm_sim": 3,
    "flexarm_control": 4,
    "flexarm_planner": 5,
    "flexarm_experiments": 6,
    "flexarm_bag": 2,  # rosbag2 I/O: rclpy, message types and flexarm_node only
    "flexarm_bringup": 7,  # launch tooling
    "flexarm_tools": 8,  # the flexarm command
}
#: what a package above the drivers may take from flexarm_driver: the hardware's formats and
#: gates, never node plumbing (that is flexarm_node's)
DRIVER_MODULES_ALLOWED = {
    # the plant emulates the rig's wire, its hardware description and its parameters
    "flexarm_sim": {"wire", "extrinsics", "common", "hardware"},
    # the sample gates; the linkage the force loop divides by; the hardware interface the rig
    # process (rig_node) reads and writes in its loop, as ros2_control's controller manager does
    "flexarm_control": {"plausibility", "hardware", "rig_hardware"},
    "flexarm_experiments": {"wire", "tip_matching", "hardware"},  # the in-process loop decodes as the drivers do
}


def _imports(path: Path):
    tree = ast.parse(path.read_text(), str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield a.name, node.lineno
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            yield node.module, node.lineno


def _modules(pkg: str):
    return sorted((SRC / pkg / pkg).glob("*.py"))


@pytest.mark.parametrize("pkg", sorted(FLOORS))
def test_a_package_imports_only_lower_floors(pkg):
    bad = []
    for path in _modules(pkg):
        for name, line in _imports(path):
            top = name.split(".")[0]
            if top in FLOORS and top != pkg and FLOORS[top] >= FLOORS[pkg]:
                bad.append(f"{path.relative_to(SRC)}:{line}: {name}")
    assert not bad, "imports of a floor not below: " + "; ".join(bad)


@pytest.mark.parametrize("pkg", [p for p, f in FLOORS.items() if f > FLOORS["flexarm_driver"]])
def test_no_node_plumbing_from_the_driver_package(pkg):
    allowed = DRIVER_MODULES_ALLOWED.get(pkg, set())
    bad = []
    for path in _modules(pkg):
        for name, line in _imports(path):
            parts = name.split(".")
            if parts[0] == "flexarm_driver" and (len(parts) < 2 or parts[1] not in allowed):
                bad.append(f"{path.relative_to(SRC)}:{line}: {name}")
    assert not bad, "flexarm_driver imported beyond its hardware formats: " + "; ".join(bad)
