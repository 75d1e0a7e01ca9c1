"""docs/CONTRACTS.md's topic table, the recorder's list and the nodes' inputs against the
contract's one home, flexarm_node.topics."""

from __future__ import annotations

import re
from pathlib import Path

import yaml

from flexarm_node import topics

ROOT = Path(__file__).resolve().parents[1]


def _doc_table() -> dict[str, str]:
    text = (ROOT / "docs" / "CONTRACTS.md").read_text()
    section = text.split("## Topics", 1)[1].split("\n## ", 1)[0]
    rows = re.findall(r"^\| `(/[a-z_/]+)` \| ([a-z_]+)/([A-Za-z0-9]+) \|", section, flags=re.M)
    return {name: f"{pkg}/msg/{msg}" for name, pkg, msg in rows}


def test_the_documented_table_is_the_contract():
    want = topics.types(*topics.INTERFACE, topics.CLOCK)
    assert _doc_table() == want


def test_the_recorder_records_the_interface_by_default():
    from flexarm_bag.recorder_core import INTERFACE_TOPICS

    cfg = yaml.safe_load((ROOT / "ros2_ws/src/flexarm_bag/config/recorder.yaml").read_text())
    listed = cfg["/**"]["ros__parameters"]["topics"]
    assert listed == [t.name for t in topics.INTERFACE]
    assert INTERFACE_TOPICS == topics.types(*topics.INTERFACE)


def test_node_inputs_are_contract_topics():
    from flexarm_control.controller_node import INPUT_TYPES as controller_inputs
    from flexarm_planner.planner_node import INPUT_TYPES as planner_inputs

    contract = topics.types(*topics.INTERFACE)
    for inputs in (controller_inputs, planner_inputs):
        assert inputs and all(contract[name] == t for name, t in inputs.items())
