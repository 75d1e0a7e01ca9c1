"""SourceWatch: what counts as a second source at once, and what is said when (no rclpy graph:
a node stand-in that answers get_publishers_info_by_topic)."""

import time
from types import SimpleNamespace

from flexarm_node.node_support import SourceWatch


class _Node:
    def __init__(self):
        self.publishers = {}
        self.lines = []
        log = SimpleNamespace(
            error=lambda m: self.lines.append(("error", m)), info=lambda m: self.lines.append(("info", m))
        )
        self.get_logger = lambda: log

    def get_publishers_info_by_topic(self, topic):
        return [
            SimpleNamespace(node_name=name, node_namespace="/", topic_type="std_msgs/msg/Float64")
            for name in self.publishers.get(topic, [])
        ]


def test_an_unnamed_publisher_blocks_the_lock_at_once_and_is_said_only_when_it_stays_unnamed():
    node = _Node()
    watch = SourceWatch(node, {"/torque_command": ("pde_controller",)}, unnamed_grace_s=0.2)
    # start-up: the controller's endpoint is known before its node name
    node.publishers["/torque_command"] = ["_NODE_NAME_UNKNOWN_"]
    watch.refresh()
    assert not watch.may_lock("/torque_command") and watch.present("/torque_command")
    assert watch.unallowed("/torque_command")  # the safety predicates see it at once
    assert node.lines == []  # ... but nothing is said yet
    node.publishers["/torque_command"] = ["pde_controller"]  # discovery completes
    watch.refresh()
    assert watch.may_lock("/torque_command") and not watch.present("/torque_command")
    assert node.lines == []  # no false alarm, no "gone" for what was never said

    # an unnamed publisher that stays so is said once the grace is over, and its end too
    node.publishers["/torque_command"] = ["pde_controller", "_NODE_NAME_UNKNOWN_"]
    watch.refresh()
    assert not watch.may_lock("/torque_command") and node.lines == []
    time.sleep(0.25)
    watch.refresh()
    assert [lvl for lvl, _ in node.lines] == ["error"] and "a node not discovered yet" in node.lines[0][1]
    watch.refresh()
    assert len(node.lines) == 1  # said once
    node.publishers["/torque_command"] = ["pde_controller"]
    watch.refresh()
    assert node.lines[-1][0] == "info" and "second source gone" in node.lines[-1][1]


def test_a_named_second_source_is_said_at_once():
    node = _Node()
    watch = SourceWatch(node, {"/torque_command": ("pde_controller",)})
    node.publishers["/torque_command"] = ["pde_controller", "rogue"]
    assert watch.refresh()
    assert not watch.may_lock("/torque_command")
    assert node.lines[0][0] == "error" and "/torque_command: std_msgs/msg/Float64 from /rogue" in node.lines[0][1]
