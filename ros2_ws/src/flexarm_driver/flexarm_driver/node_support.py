"""Helpers every flexarm node's main() and diagnostics share (rclpy, no node state).

* :func:`clean_stop`: rclpy 7.1 stop race. A SIGINT/SIGTERM that shuts the
  context down while the executor is inside ``take_message`` surfaces as a
  ``RuntimeError("Unable to convert call argument '0'")`` (or an RCLError)
  instead of ``ExternalShutdownException`` (seen in CI and in the demo at
  stop). Once the context is down, any such exception is a clean stop; while
  it is up, it is a real error and must propagate.
* :func:`foreign_publishers`: a publisher of the wrong type on one of a
  node's input topics never matches in DDS, so its messages silently never
  arrive. The graph still lists it: this names it, for /diagnostics.

Lives in flexarm_driver because every node package can import it without a
dependency cycle (flexarm_driver depends only on flexarm_model).
"""

from __future__ import annotations

from typing import Mapping

from rclpy.executors import ExternalShutdownException


def clean_stop(exc: BaseException, context=None) -> bool:
    """True if ``exc`` ends a node's spin as a normal stop (re-raise it otherwise).

    KeyboardInterrupt and ExternalShutdownException always are; any other
    exception only once the rclpy context (``context``, default: the global
    one) is shut down.
    """
    import rclpy

    if isinstance(exc, (KeyboardInterrupt, ExternalShutdownException)):
        return True
    if not isinstance(exc, Exception):
        return False  # SystemExit and friends: not ours to swallow
    try:
        up = rclpy.ok(context=context) if context is not None else rclpy.ok()
    except Exception:  # noqa: BLE001 - a context torn down far enough to raise is down
        up = False
    return not up


def foreign_publishers(node, expected: Mapping[str, str]) -> list[str]:
    """Publishers on ``expected``'s topics whose type differs from the expected one.

    ``expected``: topic -> type name as the graph reports it (``std_msgs/msg/Float64``).
    Returns human-readable lines, e.g. ``"/target_angle: std_msgs/msg/String from
    /bad_node (expected std_msgs/msg/Float64; never delivered)"``; empty when all match.
    """
    out = []
    for topic, want in expected.items():
        try:
            infos = node.get_publishers_info_by_topic(topic)
        except Exception:  # noqa: BLE001 - graph query during shutdown
            return out
        for info in infos:
            if info.topic_type != want:
                known = info.node_name and not info.node_name.startswith("_NODE_NAME_UNKNOWN_")
                who = f"{info.node_namespace.rstrip('/')}/{info.node_name}" if known else "a node not discovered yet"
                out.append(f"{topic}: {info.topic_type} from {who} (expected {want}; never delivered)")
    return sorted(set(out))


def changed_foreign_publishers(node, expected: Mapping[str, str], previous: list[str]) -> list[str] | None:
    """:func:`foreign_publishers`, logged once per change: the new list when it
    differs from ``previous`` (each line logged as an error), else None."""
    found = foreign_publishers(node, expected)
    if found == previous:
        return None
    for line in found:
        node.get_logger().error(f"publisher of the wrong type on an input topic: {line}")
    return found
