"""ROS 2 launch files from the graph configs: one YAML serves ``flexarm launch`` and ``ros2 launch``.

``launch/<graph>.launch.py`` is two lines that call
:func:`generate_graph_launch_description`. The mapping from a graph to the
keyword arguments of ``launch_ros.actions.Node`` is :func:`launch_node_specs`,
plain Python, tested without ``launch`` installed (the pip ROS wheels have
none; the docker image has it).

Differences from ``flexarm launch``, by design of ``ros2 launch``: the domain
id and discovery range come from the caller's environment (launch argument
``localhost_only:=true``, the default, sets LOCALHOST and the loopback
profile); ``wait_for`` is not honoured (nodes start after their ``delay_s``);
a ``required`` node's exit shuts the launch down.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, Mapping

from flexarm_bringup import graph as g
from flexarm_node.loopback import loopback_profile


@dataclasses.dataclass(frozen=True)
class LaunchNodeSpec:
    name: str
    required: bool
    start_at_s: float  # since launch start: the sum of delays up to this node
    node_kwargs: Mapping[str, Any] | None  # launch_ros.actions.Node(**node_kwargs)
    process_kwargs: Mapping[str, Any] | None  # launch.actions.ExecuteProcess(**process_kwargs), for `command` nodes


def launch_node_specs(
    graph_name: str, env: Mapping[str, str] | None = None, resolve_files: bool = True
) -> list[LaunchNodeSpec]:
    """Node/ExecuteProcess kwargs of each node; ``resolve_files=False`` keeps ``pkg/path`` references."""
    from flexarm_bringup import param_types

    graph = g.load_graph(graph_name, env)
    problem = param_types.actuation_problems(graph, env=env) if resolve_files else None
    if problem:
        raise g.GraphError(problem)
    specs, t = [], 0.0
    problems = []
    for node in graph.nodes:
        t += node.delay_s
        try:
            files = [str(g.resolve_package_file(ref, env)) if resolve_files else ref for ref in node.parameters]
        except g.GraphError as exc:
            problems.append(f"  {node.name}: {exc}")
            continue
        params = {**graph.global_parameters, **node.overrides}
        if node.lifecycle and "autostart" not in params:
            # Under ros2 launch no lifecycle manager drives these managed nodes: they take
            # configure and activate themselves (flexarm launch drives them instead).
            params["autostart"] = True
        if node.command is not None:
            cmd = ["python3" if a == "{python}" else a for a in node.command] + list(node.args)
            if node.ros:
                cmd += g.ros_arguments(node, [Path(f) for f in files], graph.global_parameters)
            specs.append(
                LaunchNodeSpec(
                    node.name,
                    node.required,
                    t,
                    None,
                    {
                        "cmd": cmd,
                        "name": node.name,
                        "output": "screen",
                        "additional_env": dict(node.env),
                    },
                )
            )
            continue
        kwargs: dict[str, Any] = {
            "package": node.package,
            "executable": node.executable,
            "name": node.name,
            "parameters": files + ([params] if params else []),
            "remappings": list(node.remaps.items()),
            "output": "screen",
        }
        if node.args:
            kwargs["arguments"] = list(node.args)
        if node.env:
            kwargs["additional_env"] = dict(node.env)
        specs.append(LaunchNodeSpec(node.name, node.required, t, kwargs, None))
    if problems:
        raise g.GraphError(f"graph '{graph.name}':\n" + "\n".join(problems))
    return specs


def generate_graph_launch_description(graph_name: str):  # pragma: no cover - needs a full ROS 2 install
    """The LaunchDescription of a graph (imports ``launch``/``launch_ros``: full ROS 2 installs only)."""
    try:
        from launch import LaunchDescription
        from launch.actions import DeclareLaunchArgument, ExecuteProcess, SetEnvironmentVariable, Shutdown, TimerAction
        from launch.conditions import IfCondition
        from launch.substitutions import LaunchConfiguration
        from launch_ros.actions import Node
    except ImportError as exc:
        raise ImportError(
            f"{exc}: ros2 launch needs a full ROS 2 install (docker/); "
            f"with pip wheels use `flexarm launch {graph_name}`"
        ) from exc

    actions: list = [
        DeclareLaunchArgument(
            "localhost_only",
            default_value="true",
            description="keep DDS on loopback (LOCALHOST range + loopback Fast DDS profile)",
        ),
    ]
    localhost = IfCondition(LaunchConfiguration("localhost_only"))
    actions.append(SetEnvironmentVariable("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST", condition=localhost))
    profile = loopback_profile()
    if profile is not None and profile.is_file():
        actions.append(SetEnvironmentVariable("FASTRTPS_DEFAULT_PROFILES_FILE", str(profile), condition=localhost))
    for spec in launch_node_specs(graph_name):
        on_exit = [Shutdown(reason=f"required node '{spec.name}' exited")] if spec.required else None
        if spec.node_kwargs is not None:
            action = Node(**spec.node_kwargs, on_exit=on_exit)
        else:
            action = ExecuteProcess(**spec.process_kwargs, on_exit=on_exit)
        actions.append(TimerAction(period=spec.start_at_s, actions=[action]) if spec.start_at_s > 0 else action)
    return LaunchDescription(actions)
