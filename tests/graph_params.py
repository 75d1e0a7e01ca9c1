"""Start a graph's node as its own process (the argv the launcher builds) and read
its parameters back over the real rclpy parameter services."""

from __future__ import annotations

import math

from flexarm_bringup.graph import load_graph, resolve_node

#: (graph, node) pairs whose effective parameters the config tests pin: every shipped graph's
#: controller and planner. tests/data/graph_parameters.json holds what they run (first read from
#: the running nodes of commit fc55383; changed since only on purpose: the real-time graphs'
#: profiles damped + realtime, loop.max_late_fraction 0.25, benchmarks/bench_loop_timing.py).
GRAPH_NODES = (
    ("sim_full_lockstep", "pde_controller"),
    ("sim_full_lockstep", "sac_planner"),
    ("sim_full", "pde_controller"),
    ("sim_full", "sac_planner"),
    ("sim_pid", "pid_controller"),
    ("sim_control", "pde_controller"),
    ("sim_hydraulic", "pde_controller"),
    ("sim_hydraulic", "sac_planner"),
    ("rig", "pde_controller"),
    ("rig", "sac_planner"),
)
#: graph -> the controller profile(s) its parameter files amount to
GRAPH_PROFILE = {
    "sim_full_lockstep": "lockstep",
    "sim_hydraulic": "hydraulic",
    "sim_full": ["damped", "realtime"],
    "sim_control": ["damped", "realtime"],
    "rig": ["damped", "realtime"],
    "sim_pid": "realtime",
}
#: ROS' own parameters, not the node's configuration
ROS_BUILTIN = (
    "use_sim_time",
    "start_type_description_service",
    "qos_overrides",
    "autostart",
)  # how a managed node is driven (flexarm_node.managed), not its configuration


def start_graph_node(processes, graph: str, node: str):
    g = load_graph(graph)
    cmd = resolve_node(g.node(node), g)
    return processes.start(list(cmd.argv), name=node)


def read_parameters(ros_node, probe, node: str, timeout: float = 60.0) -> dict:
    """{name: value} of every parameter of ``/node`` (ListParameters + GetParameters)."""
    from rcl_interfaces.srv import GetParameters, ListParameters
    from rclpy.parameter import parameter_value_to_python

    lst = probe.create_client(ListParameters, f"/{node}/list_parameters")
    get = probe.create_client(GetParameters, f"/{node}/get_parameters")
    assert ros_node.spin_until(lambda: lst.service_is_ready() and get.service_is_ready(), timeout=timeout), (
        f"/{node} parameter services not up"
    )

    def call(client, request):
        # A response can be lost when the server's reply writer has not matched this client's
        # reader yet (the server logs "failed to send response (timeout)"): ask again.
        for _ in range(3):
            fut = client.call_async(request)
            if ros_node.spin_until(fut.done, timeout=10):
                return fut.result()
            client.remove_pending_request(fut)
        raise AssertionError(f"/{node}: no reply to {type(request).__name__} in 3 tries")

    listed = call(lst, ListParameters.Request())
    names = sorted(n for n in listed.result.names if not n.startswith(ROS_BUILTIN))
    got = call(get, GetParameters.Request(names=names))
    out = {}
    for n, v in zip(names, got.values):
        val = parameter_value_to_python(v)
        out[n] = list(val) if isinstance(val, (list, tuple)) else val
    probe.destroy_client(lst)
    probe.destroy_client(get)
    return out


def same(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float):
        return a == b or (math.isnan(a) and math.isnan(b))
    return a == b and type(a) is type(b)
