"""The graph's effective controller and planner parameters, read from the running nodes over
the real rclpy parameter services, equal what the evaluation uses (the plain-Python config
functions) and what the graph ran before the parameters were derived from the dataclasses."""

from __future__ import annotations

import json

import pytest
from graph_params import GRAPH_NODES, GRAPH_PROFILE, read_parameters, start_graph_node

from conftest import REPO_ROOT

GOLDEN = json.loads((REPO_ROOT / "tests" / "data" / "graph_parameters.json").read_text())


def _expected(graph: str, node: str) -> dict:
    from flexarm_control.config import controller_parameters
    from flexarm_node.config_params import to_parameters
    from flexarm_planner.config import planner_config

    if node == "sac_planner":
        return to_parameters(planner_config("lockstep" if graph == "sim_full_lockstep" else None))
    return controller_parameters(GRAPH_PROFILE.get(graph), law=node[:3])


@pytest.mark.timeout(240)
def test_graph_nodes_run_what_the_evaluation_uses(processes, ros_node):
    from rcl_interfaces.srv import DescribeParameters

    from flexarm_control.config import controller_config

    probe = ros_node("config_probe")
    for graph, node in GRAPH_NODES:
        proc = start_graph_node(processes, graph, node)
        live = read_parameters(ros_node, probe, node)
        assert live == _expected(graph, node), f"{graph}/{node}"
        assert live == GOLDEN[f"{graph}/{node}"], f"{graph}/{node} changed from before"
        assert all(type(live[k]) is type(v) for k, v in GOLDEN[f"{graph}/{node}"].items())
        if (graph, node) == ("sim_full_lockstep", "pde_controller"):
            cfg = controller_config("lockstep")
            assert (
                (live["K_d"], live["delay_steps"], live["estimator.sigma_bias"])
                == (cfg.gains.K_d, cfg.delay_steps, cfg.sigma_bias)
                == (3000.0, 3, 0.0)
            )
            # the descriptors come from the dataclass metadata too
            cli = probe.create_client(DescribeParameters, f"/{node}/describe_parameters")
            assert cli.wait_for_service(timeout_sec=30)
            fut = cli.call_async(DescribeParameters.Request(names=["K_d", "rate_hz", "law", "n_modes"]))
            assert ros_node.spin_until(fut.done, timeout=30)
            kd, rate, law, n_modes = fut.result().descriptors
            assert "derivative gain" in kd.description and "N m s/rad" in kd.description and not kd.read_only
            assert (kd.floating_point_range[0].from_value, kd.floating_point_range[0].to_value) == (0.0, 1e7)
            assert rate.read_only and law.read_only and "one of: pde, pid" in law.additional_constraints
            assert (n_modes.integer_range[0].from_value, n_modes.integer_range[0].to_value) == (1, 10)
        proc.stop()
