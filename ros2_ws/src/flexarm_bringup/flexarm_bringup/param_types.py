"""Parameter values against their declared type, and the graph's actuator-mode agreement.

ROS-free. Used by ``flexarm launch --set`` (:mod:`flexarm_bringup.graph`),
``ros2 launch`` (:mod:`flexarm_bringup.launch_support`) and ``flexarm param set``.

Typing. rcl parses ``-p rate_hz:=1000`` as an INTEGER, and a node that
declared ``rate_hz`` as a DOUBLE refuses it. :func:`coerce` turns a value into
the kind of a reference value of the declared type: an integer where a double
is declared becomes a float (``1000`` -> ``1000.0``), an integral float where an
integer is declared an int, a number where a string is declared its text;
lists likewise, element by element. Anything else (``true`` for a double,
``1.5`` for an integer) is left for the node to refuse with its own message.

Where the declared type comes from, for a graph's node, without starting it
(:func:`declared_values`): the values the graph's parameter files and
overrides give the node (the node accepts them, so they have its declared
types); for a name not there, the node's own parameter table, read from its
executable's module (the config dataclasses whose fields carry parameter
metadata, see ``flexarm_node.config_params``). A parameter found in neither is passed as
parsed.

Actuator mode. The plant's ``actuator``, the valve driver's ``mode`` and the
controller's ``actuation`` must name the same actuator (``torque`` or
``hydraulic``): a hydraulic plant under a torque-mode driver gets no command
at all. :func:`actuation_problems` says which nodes disagree; the launchers
refuse such a graph.
"""

from __future__ import annotations

import dataclasses
import functools
import importlib
import math
from typing import Any, Mapping

#: (package, executable) -> the parameter that names the actuator it drives / simulates.
#: Defaults: the nodes' declared defaults (tests/test_graph_tools_params.py checks them
#: against the nodes' own tables).
ACTUATION_PARAMS: dict[tuple[str, str], tuple[str, str]] = {
    ("flexarm_sim", "plant"): ("actuator", "torque"),
    ("flexarm_driver", "valve_output"): ("mode", "torque"),
    ("flexarm_control", "pde_controller"): ("actuation", "torque"),
    ("flexarm_control", "pid_controller"): ("actuation", "torque"),
}


def _kind(v) -> str | None:
    if isinstance(v, bool):
        return "bool"
    if isinstance(v, int):
        return "int"
    if isinstance(v, float):
        return "float"
    if isinstance(v, str):
        return "str"
    if isinstance(v, (list, tuple)):
        kinds = {_kind(x) for x in v}
        if len(kinds) == 1:
            return f"list[{kinds.pop()}]"
        if kinds == {"int", "float"}:
            return "list[float]"
        return "list" if not v else None
    return None


#: rcl_interfaces/ParameterType -> kind
TYPE_KINDS = {
    1: "bool",
    2: "int",
    3: "float",
    4: "str",
    6: "list[bool]",
    7: "list[int]",
    8: "list[float]",
    9: "list[str]",
}


def _scalar(value, kind: str):
    if kind == "float" and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if kind == "int" and isinstance(value, float) and math.isfinite(value) and value.is_integer():
        return int(value)
    if kind == "str" and isinstance(value, (int, float)) and not isinstance(value, bool):
        return str(value)
    return value


def coerce_to_kind(value, kind: str | None):
    """``value`` converted to ``kind`` ('float', 'int', 'str', 'bool', 'list[float]', ...) where
    that loses nothing; unchanged otherwise (the node refuses it then)."""
    if kind is None:
        return value
    if kind.startswith("list["):
        inner = kind[5:-1]
        if isinstance(value, (list, tuple)):
            return [_scalar(v, inner) for v in value]
        return value
    if isinstance(value, (list, tuple)):
        return value
    return _scalar(value, kind)


def coerce(value, reference):
    """``value`` as the type of ``reference`` (a value of the declared type), see the module doc."""
    return coerce_to_kind(value, _kind(reference))


# --------------------------------------------------------------------------- declared tables


def _config_dataclass(x) -> bool:
    if not (isinstance(x, type) and dataclasses.is_dataclass(x)):
        return False
    return any(f.metadata for f in dataclasses.fields(x))


def module_parameter_table(module_name: str) -> dict[str, Any]:
    """name -> default of the parameters a node module declares from tables (see module doc).
    Empty if the module cannot be imported."""
    return dict(_module_table(module_name))


@functools.lru_cache(maxsize=None)
def _module_table(module_name: str) -> tuple[tuple[str, Any], ...]:
    try:
        mod = importlib.import_module(module_name)
    except Exception:  # not importable here (missing dependency): fall back to the files
        return ()
    table: dict[str, Any] = {}
    for value in list(vars(mod).values()):
        if _config_dataclass(value):
            try:
                from flexarm_node.config_params import param_specs

                for name, spec in param_specs(value).items():
                    table.setdefault(name, spec.default)
            except Exception:
                continue
    return tuple(table.items())


def executable_module(package: str, executable: str) -> str | None:
    """The module of a package's console script (``flexarm_sim``, ``plant`` -> ``flexarm_sim.plant_node``)."""
    from flexarm_bringup import graph as g

    src = g.package_source(package)
    if src is None:
        return None
    try:
        scripts = g.console_scripts_from_setup(src / "setup.py")
    except g.GraphError:
        return None
    target = scripts.get(executable)
    return target.partition(":")[0] if target else None


def declared_values(graph, node: str, need: tuple[str, ...] = ()) -> dict[str, Any]:
    """Reference values of a node's parameters: what the graph's files and overrides give (the
    nodes accept those, so their types are the declared ones), and, when a name in ``need`` is
    not among them, the node module's own table (an import: a second or so)."""
    from flexarm_bringup import graph as g

    spec = graph.node(node)
    try:
        values = g.node_parameters(graph, node)
    except Exception:
        values = {}
    if spec.package and spec.executable and any(n not in values for n in need):
        module = executable_module(spec.package, spec.executable)
        if module:
            values = {**module_parameter_table(module), **values}
    return values


def convert_sets(graph, sets: Mapping[str, Mapping[str, Any]]) -> dict[str, dict[str, Any]]:
    """``--set`` values converted to the declared types of their nodes' parameters."""
    out: dict[str, dict[str, Any]] = {}
    for node, params in sets.items():
        numeric = {k: v for k, v in params.items() if _needs_reference(v)}
        refs = declared_values(graph, node, tuple(numeric)) if numeric else {}
        out[node] = {k: (coerce(v, refs[k]) if k in refs else v) for k, v in params.items()}
    return out


def _needs_reference(v) -> bool:
    if isinstance(v, bool):
        return False
    if isinstance(v, (int, float)):
        return True
    return isinstance(v, (list, tuple)) and any(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v)


# --------------------------------------------------------------------------- actuator mode


def actuation_settings(
    graph, sets: Mapping[str, Mapping[str, Any]] | None = None, env: Mapping[str, str] | None = None
) -> dict[str, tuple[str, Any]]:
    """node -> (parameter, value) of every node of the graph that names an actuator mode."""
    from flexarm_bringup import graph as g

    out = {}
    for spec in graph.nodes:
        key = ACTUATION_PARAMS.get((spec.package, spec.executable))
        if key is None:
            continue
        param, default = key
        values = g.node_parameters(graph, spec.name, env, extra_parameters=(sets or {}).get(spec.name))
        out[spec.name] = (param, values.get(param, default))
    return out


def actuation_problems(
    graph, sets: Mapping[str, Mapping[str, Any]] | None = None, env: Mapping[str, str] | None = None
) -> str | None:
    """None if the graph's nodes agree on the actuator mode, else the message that says which."""
    settings = actuation_settings(graph, sets, env)
    modes = {v for _, v in settings.values()}
    if len(modes) <= 1:
        return None
    listing = ", ".join(f"{n}.{p}={v}" for n, (p, v) in settings.items())
    options = []
    for mode in ("torque", "hydraulic"):
        fix = " ".join(f"--set {n}.{p}={mode}" for n, (p, v) in settings.items() if v != mode)
        options.append(f"all {mode}: {fix}")
    return (
        f"graph '{graph.name}': the nodes disagree on the actuator mode ({listing}); the plant, "
        f"the valve driver and the controller must name the same actuator, either "
        f"{options[0]}, or {options[1]} (graph sim_hydraulic is the hydraulic one, with the "
        f"controller's hydraulic profile)"
    )
