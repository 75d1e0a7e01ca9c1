"""The configuration a graph's controller or planner node runs, without starting it.

``effective_config("sim_full_lockstep", "pde_controller")`` reads the graph's
parameter files and overrides (:func:`flexarm_bringup.graph.node_parameters`)
and builds the node's config dataclass the way the node does, so an in-process
loop can run exactly what the graph runs. Per package:
:func:`flexarm_control.config.controller_config` and
:func:`flexarm_planner.config.planner_config` give the same by profile name.
"""

from __future__ import annotations

from typing import Any, Mapping

from .graph import load_graph, node_parameters


def effective_config(graph: str, node: str, overrides: Mapping[str, Any] | None = None):
    """``ControllerConfig`` (validated against the node's arm parameters) for a flexarm_control
    node, ``PlannerConfig`` for the planner; ValueError for other nodes or a config they refuse."""
    g = load_graph(graph)
    spec = g.node(node)
    values = node_parameters(g, node, extra_parameters=overrides)
    if spec.package == "flexarm_control":
        from flexarm_control.config import split_parameters
        from flexarm_model.params import load_params

        core, nc = split_parameters(values, "pid" if spec.executable == "pid_controller" else "pde")
        return core.validate(load_params(nc.arm_params_file or None))
    if spec.package == "flexarm_planner":
        from flexarm_node.config_params import from_parameters
        from flexarm_planner.config import PlannerConfig

        return from_parameters(PlannerConfig(), values).validate()
    raise ValueError(f"node '{node}' ({spec.package}) has no config dataclass here")
