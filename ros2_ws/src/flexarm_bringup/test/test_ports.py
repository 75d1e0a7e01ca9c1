"""Free loopback ports for a sim graph's wire links."""

import socket

from flexarm_bringup.graph import load_graph, parse_set
from flexarm_bringup.ports import free_port, wire_port_sets


def test_free_port_can_be_bound_on_loopback():
    p = free_port()
    with socket.socket() as s:
        s.bind(("127.0.0.1", p))


def test_port_sets_move_plant_and_drivers_together_and_parse_on_each_sim_graph():
    for name in ("sim_full_lockstep", "sim_full", "sim_pid_lockstep", "sim_control", "sim_process"):
        g = load_graph(name)
        specs = wire_port_sets(40001, 40002, nodes=g.node_names())
        parsed = parse_set(specs, g)  # every node named exists in the graph
        if "plant" in parsed:
            assert parsed["plant"] == {"can.port": 40001, "tracker.port": 40002}
        for node, key, port in (
            ("can_sensors", "can.port", 40001),
            ("valve_output", "can.port", 40001),
            ("tracker_bridge", "tcp.port", 40002),
        ):
            if node in g.node_names():
                assert parsed[node] == {key: port}
        if "rig_controller" in g.node_names():  # the rig process opens both links itself
            assert parsed["rig_controller"] == {"can.port": 40001, "tracker.tcp.port": 40002}
