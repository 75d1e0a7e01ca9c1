"""Loopback ports of a simulated rig's wire links, so that graphs can run side by side.

The sim graphs' plant serves socketcand and the tracker on fixed default ports
(29536, 29537); a second graph on the same machine (a test, a benchmark, another
demo) would collide. :func:`wire_port_sets` gives the ``--set`` specs that move
one graph's links to free ports.
"""

from __future__ import annotations

from typing import Iterable

from flexarm_node.loopback import free_port

__all__ = ["free_port", "wire_port_sets"]


def wire_port_sets(
    can_port: int | None = None, tracker_port: int | None = None, nodes: Iterable[str] | None = None
) -> list[str]:
    """``--set`` specs of the plant and the drivers for these (default: free) link ports;
    ``nodes``: only for these node names (a graph's)."""
    can_port = free_port() if can_port is None else int(can_port)
    tracker_port = free_port() if tracker_port is None else int(tracker_port)
    specs = [
        f"plant.can.port={can_port}",
        f"plant.tracker.port={tracker_port}",
        f"can_sensors.can.port={can_port}",
        f"valve_output.can.port={can_port}",
        f"tracker_bridge.tcp.port={tracker_port}",
        f"rig_controller.can.port={can_port}",
        f"rig_controller.tracker.tcp.port={tracker_port}",
    ]
    keep = None if nodes is None else set(nodes)
    return [s for s in specs if keep is None or s.split(".", 1)[0] in keep]
