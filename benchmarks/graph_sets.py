"""The parameter overrides the graph benchmarks (bench_realtime, bench_soak) give a graph:
free link ports, SCHED_FIFO priorities with ``rt``, and which node is its controller."""

from __future__ import annotations

from collections.abc import Iterable

from flexarm_bringup.ports import wire_port_sets

#: the controller's node: the rig process (graphs *_process) where the graph has one
CONTROLLER_NODES = ("rig_controller", "pde_controller")


def controller_of(names: Iterable[str]) -> str:
    """The controller node among a graph's node names."""
    names = set(names)
    return next(n for n in CONTROLLER_NODES if n in names)


def controller_diag_name(names: Iterable[str]) -> str:
    """Its /diagnostics status name."""
    return f"flexarm_control: {controller_of(names)}"


def bench_sets(names: Iterable[str], rt: bool) -> dict[str, dict]:
    """Per node, the overrides: link ports (free ones) and, with ``rt``, the real-time
    priorities: the plant's tick loop above the controller's loop above the processes' other
    threads (executor, DDS: below their loops, so no GIL priority inversion), the drivers'
    CAN receive threads and the valve driver's command thread."""
    names = set(names)
    controller = controller_of(names)
    sets: dict[str, dict] = {n: {} for n in names}
    for spec in wire_port_sets(nodes=names):
        node, rest = spec.split(".", 1)
        key, value = rest.split("=", 1)
        sets[node][key] = int(value)
    if rt:
        loop = {"realtime.priority": 50, "realtime.switch_interval_ms": 0.5}
        wanted = {
            "plant": {**loop, "realtime.priority": 60, "realtime.other_threads_priority": 45},
            # The loop waits up to a switch interval for the GIL its other threads hold: 0.5 ms gave the
            # rig deployment a p99 period error of 0.23-0.27 ms, 0.1 ms 0.12 ms (docs/realtime.md).
            controller: {**loop, "realtime.switch_interval_ms": 0.1, "realtime.other_threads_priority": 40},
            "can_sensors": {"can.rx_realtime_priority": 55},
            "valve_output": {"can.rx_realtime_priority": 55, "realtime.priority": 52},
        }
        for node, values in wanted.items():
            if node in sets:
                sets[node].update(values)
    return sets
