"""Graph configs: the nodes of a flexarm graph, validated and resolved to commands.

Plain Python (no rclpy, no ``launch``): used by the ``flexarm launch`` process
launcher and by the ROS 2 launch files in ``launch/``, so one YAML file
(``config/graphs/<graph>.yaml``) serves both.

Graph file format::

    description: one line
    extends: sim_rig              # optional: start from another graph's nodes
    global_parameters:            # optional: given to every ROS node
      use_sim_time: false
    nodes:
      - name: plant               # ROS node name (``-r __node:=plant``)
        package: flexarm_sim
        executable: plant         # console script of the package
        parameters: [flexarm_sim/config/plant.yaml]   # <pkg>/<path in pkg share or source>
        overrides: {rate_hz: 1000.0}                  # -p rate_hz:=1000.0
        remaps: {/joint_states: /sim/joint_states}    # -r from:=to
        args: []                  # extra arguments before --ros-args
        env: {}                   # extra environment variables
        required: true            # its exit stops the graph (non-zero exit)
        delay_s: 0.0              # wait this long after the previous node started
        wait_for: "serving"       # optional regex: later nodes wait for this output line
        wait_timeout_s: 10.0
        lifecycle: false          # a managed node: the launcher drives configure -> activate
                                  # after it starts, deactivate before the stop signal
      - name: helper              # any process: `command` instead of package/executable
        command: ["{python}", "-m", "some.module"]
        ros: false                # no --ros-args appended (default true for package nodes)

A node in a graph that ``extends`` another replaces the inherited node of the
same name (keys given are merged over the inherited ones); ``enabled: false``
drops it.
"""

from __future__ import annotations

import ast
import dataclasses
import importlib.util
import math
import os
import re
import sys
from pathlib import Path
from typing import Any, Mapping, Sequence

import yaml

PACKAGE = "flexarm_bringup"
_NODE_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_PARAM_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*$")
_NODE_KEYS = {
    "name",
    "package",
    "executable",
    "command",
    "ros",
    "parameters",
    "overrides",
    "remaps",
    "args",
    "env",
    "required",
    "delay_s",
    "wait_for",
    "wait_timeout_s",
    "enabled",
    "lifecycle",
}
_GRAPH_KEYS = {"description", "extends", "global_parameters", "nodes"}


class GraphError(ValueError):
    """A graph config that is malformed or cannot be resolved (clear message, no traceback needed)."""


@dataclasses.dataclass(frozen=True)
class NodeSpec:
    name: str
    package: str | None = None
    executable: str | None = None
    command: tuple[str, ...] | None = None
    ros: bool = True
    parameters: tuple[str, ...] = ()
    overrides: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    remaps: Mapping[str, str] = dataclasses.field(default_factory=dict)
    args: tuple[str, ...] = ()
    env: Mapping[str, str] = dataclasses.field(default_factory=dict)
    required: bool = True
    delay_s: float = 0.0
    wait_for: str | None = None
    wait_timeout_s: float = 10.0
    lifecycle: bool = False


@dataclasses.dataclass(frozen=True)
class Graph:
    name: str
    description: str
    nodes: tuple[NodeSpec, ...]
    global_parameters: Mapping[str, Any]
    source: Path

    def node(self, name: str) -> NodeSpec:
        for spec in self.nodes:
            if spec.name == name:
                return spec
        raise GraphError(f"graph '{self.name}' has no node '{name}' (nodes: {', '.join(self.node_names())})")

    def node_names(self) -> list[str]:
        return [n.name for n in self.nodes]


# --------------------------------------------------------------------------- locating files


def ament_prefixes(env: Mapping[str, str] | None = None) -> list[Path]:
    env = os.environ if env is None else env
    return [Path(p) for p in env.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]


def package_share(package: str, env: Mapping[str, str] | None = None) -> Path | None:
    """share/<package> of the first ament prefix that registers it (like get_package_share_directory)."""
    for prefix in ament_prefixes(env):
        if (prefix / "share" / "ament_index" / "resource_index" / "packages" / package).is_file():
            return prefix / "share" / package
    return None


def package_source(package: str) -> Path | None:
    """Source directory of a package (the one holding setup.py), found through its Python package."""
    try:
        spec = importlib.util.find_spec(package)
    except (ImportError, ValueError):
        spec = None
    if spec is not None and spec.submodule_search_locations:
        for loc in spec.submodule_search_locations:
            root = Path(loc).resolve().parent
            if (root / "setup.py").is_file():
                return root
    # Not importable yet (or not a Python package): the workspace layout.
    here = Path(__file__).resolve().parents[2]  # ros2_ws/src when run from sources
    candidate = here / package
    if (candidate / "setup.py").is_file():
        return candidate
    root = os.environ.get("FLEXARM_ROOT")
    if root and (Path(root) / "ros2_ws" / "src" / package / "setup.py").is_file():
        return Path(root) / "ros2_ws" / "src" / package
    return None


def graph_dirs(env: Mapping[str, str] | None = None) -> list[Path]:
    dirs = []
    share = package_share(PACKAGE, env)
    if share is not None:
        dirs.append(share / "config" / "graphs")
    dirs.append(Path(__file__).resolve().parent.parent / "config" / "graphs")  # sources
    src = package_source(PACKAGE)
    if src is not None:
        dirs.append(src / "config" / "graphs")
    unique: list[Path] = []
    for d in dirs:
        if d not in unique:
            unique.append(d)
    return unique


def available_graphs(env: Mapping[str, str] | None = None) -> dict[str, Path]:
    found: dict[str, Path] = {}
    for d in graph_dirs(env):
        if d.is_dir():
            for f in sorted(d.glob("*.yaml")):
                found.setdefault(f.stem, f)
    return found


def find_graph_file(graph: str, env: Mapping[str, str] | None = None) -> Path:
    if graph.endswith((".yaml", ".yml")) or os.sep in graph:
        path = Path(graph)
        if not path.is_file():
            raise GraphError(f"graph file {graph} not found")
        return path
    graphs = available_graphs(env)
    if graph not in graphs:
        known = ", ".join(sorted(graphs)) or "none"
        raise GraphError(
            f"unknown graph '{graph}' (available: {known}; looked in {', '.join(str(d) for d in graph_dirs(env))})"
        )
    return graphs[graph]


def resolve_package_file(ref: str, env: Mapping[str, str] | None = None) -> Path:
    """``pkg/config/file.yaml`` -> the file in the package share, else in its sources; absolute paths as is."""
    path = Path(os.path.expanduser(ref))
    if path.is_absolute():
        if not path.is_file():
            raise GraphError(f"parameter file {ref} not found")
        return path
    package, _, rest = ref.partition("/")
    if not rest:
        raise GraphError(f"parameter file '{ref}' must be '<package>/<path>' or absolute")
    looked = []
    share = package_share(package, env)
    if share is not None:
        looked.append(share / rest)
    src = package_source(package)
    if src is not None:
        looked.append(src / rest)
    for candidate in looked:
        if candidate.is_file():
            return candidate
    where = ", ".join(str(p) for p in looked) or f"package '{package}' not found"
    raise GraphError(f"parameter file {ref} not found (looked in: {where})")


# --------------------------------------------------------------------------- parsing


def _as_str_tuple(value, what: str) -> tuple[str, ...]:
    if value is None:
        return ()
    if isinstance(value, str) or not isinstance(value, (list, tuple)):
        raise GraphError(f"{what} must be a list, got {value!r}")
    out = []
    for item in value:
        if not isinstance(item, (str, int, float)) or isinstance(item, bool):
            raise GraphError(f"{what} entries must be strings, got {item!r}")
        out.append(str(item))
    return tuple(out)


def _as_mapping(value, what: str) -> dict:
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise GraphError(f"{what} must be a mapping, got {value!r}")
    return dict(value)


def _as_float(value, what: str, minimum: float = 0.0) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < minimum:
        raise GraphError(f"{what} must be a finite number >= {minimum}, got {value!r}")
    return float(value)


def _as_bool(value, what: str) -> bool:
    if not isinstance(value, bool):
        raise GraphError(f"{what} must be true or false, got {value!r}")
    return value


def _check_param_names(params: Mapping[str, Any], what: str) -> None:
    for key, value in params.items():
        if not isinstance(key, str) or not _PARAM_NAME.match(key):
            raise GraphError(f"{what}: invalid parameter name {key!r}")
        check_parameter_value(value, f"{what}.{key}")


def check_parameter_value(value, what: str) -> None:
    """ROS parameter values: bool, int, float, str, or a homogeneous list of one of those."""
    scalar = (bool, int, float, str)
    if isinstance(value, float) and not math.isfinite(value):
        return  # NaN/inf are valid doubles; the node's own validation decides
    if isinstance(value, scalar):
        return
    if isinstance(value, list) and value and all(isinstance(v, scalar) for v in value):
        kinds = {bool if isinstance(v, bool) else (float if isinstance(v, (int, float)) else str) for v in value}
        if len(kinds) == 1:
            return
    raise GraphError(
        f"{what}: {value!r} is not a ROS parameter value (bool, int, float, string, or a non-empty list of one type)"
    )


def _parse_node(raw, graph_name: str, index: int) -> dict:
    where = f"graph '{graph_name}', node #{index + 1}"
    if not isinstance(raw, dict):
        raise GraphError(f"{where}: must be a mapping, got {raw!r}")
    unknown = set(raw) - _NODE_KEYS
    if unknown:
        raise GraphError(f"{where}: unknown keys {sorted(unknown)} (allowed: {sorted(_NODE_KEYS)})")
    return dict(raw)


def _build_node(raw: dict, graph_name: str) -> NodeSpec:
    name = raw.get("name")
    if not isinstance(name, str) or not _NODE_NAME.match(name):
        raise GraphError(f"graph '{graph_name}': node name {name!r} is not a valid ROS node name")
    where = f"graph '{graph_name}', node '{name}'"
    command = raw.get("command")
    package, executable = raw.get("package"), raw.get("executable")
    if command is not None:
        command = _as_str_tuple(command, f"{where}: command")
        if not command:
            raise GraphError(f"{where}: command must not be empty")
        if package is not None or executable is not None:
            raise GraphError(f"{where}: give either command or package+executable, not both")
    else:
        if not isinstance(package, str) or not isinstance(executable, str) or not package or not executable:
            raise GraphError(f"{where}: needs package and executable (or command)")
    ros = raw.get("ros", command is None)
    overrides = _as_mapping(raw.get("overrides"), f"{where}: overrides")
    _check_param_names(overrides, where)
    remaps = _as_mapping(raw.get("remaps"), f"{where}: remaps")
    for k, v in remaps.items():
        if not isinstance(k, str) or not isinstance(v, str) or not k or not v:
            raise GraphError(f"{where}: remap {k!r}: {v!r} must map a name to a name")
    env = _as_mapping(raw.get("env"), f"{where}: env")
    env = {str(k): str(v) for k, v in env.items()}
    wait_for = raw.get("wait_for")
    if wait_for is not None:
        if not isinstance(wait_for, str):
            raise GraphError(f"{where}: wait_for must be a regular expression string")
        try:
            re.compile(wait_for)
        except re.error as exc:
            raise GraphError(f"{where}: wait_for /{wait_for}/ is not a valid regex: {exc}") from None
    return NodeSpec(
        name=name,
        package=package,
        executable=executable,
        command=command,
        ros=_as_bool(ros, f"{where}: ros"),
        parameters=_as_str_tuple(raw.get("parameters"), f"{where}: parameters"),
        overrides=overrides,
        remaps=remaps,
        args=_as_str_tuple(raw.get("args"), f"{where}: args"),
        env=env,
        required=_as_bool(raw.get("required", True), f"{where}: required"),
        delay_s=_as_float(raw.get("delay_s", 0.0), f"{where}: delay_s"),
        wait_for=wait_for,
        wait_timeout_s=_as_float(raw.get("wait_timeout_s", 10.0), f"{where}: wait_timeout_s"),
        lifecycle=_as_bool(raw.get("lifecycle", False), f"{where}: lifecycle"),
    )


def load_graph(graph: str, env: Mapping[str, str] | None = None, _seen: tuple[str, ...] = ()) -> Graph:
    """Load and validate a graph by name (``sim_rig``) or path; raises GraphError."""
    path = find_graph_file(graph, env)
    name = path.stem
    if name in _seen:
        raise GraphError(f"graph '{name}' extends itself ({' -> '.join(_seen + (name,))})")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise GraphError(f"graph file {path}: invalid YAML: {exc}") from None
    if not isinstance(data, dict):
        raise GraphError(f"graph file {path}: top level must be a mapping")
    unknown = set(data) - _GRAPH_KEYS
    if unknown:
        raise GraphError(f"graph file {path}: unknown keys {sorted(unknown)} (allowed: {sorted(_GRAPH_KEYS)})")

    raw_nodes: list[dict] = []
    global_parameters: dict = {}
    if data.get("extends") is not None:
        base_name = data["extends"]
        if not isinstance(base_name, str):
            raise GraphError(f"graph file {path}: extends must be a graph name")
        base_path = find_graph_file(base_name, env)
        base = load_graph(str(base_path), env, _seen + (name,))
        global_parameters.update(base.global_parameters)
        raw_nodes = [dataclasses.asdict(n) for n in base.nodes]
    global_parameters.update(_as_mapping(data.get("global_parameters"), f"graph '{name}': global_parameters"))
    _check_param_names(global_parameters, f"graph '{name}': global_parameters")

    nodes_data = data.get("nodes") or []
    if not isinstance(nodes_data, list):
        raise GraphError(f"graph '{name}': nodes must be a list")
    inherited = {n["name"] for n in raw_nodes}
    own: set = set()
    for i, raw in enumerate(nodes_data):
        node = _parse_node(raw, name, i)
        if node.get("name") in own:
            raise GraphError(f"graph '{name}': duplicate node names [{node.get('name')!r}]")
        own.add(node.get("name"))
        existing = next((n for n in raw_nodes if n.get("name") == node.get("name")), None)
        if existing is not None and node.get("name") in inherited:
            if node.get("enabled", True) is False:
                raw_nodes.remove(existing)
                continue
            merged = {**existing, **node}
            if "command" in node:  # a command replaces an inherited package node, and vice versa
                merged.pop("package", None), merged.pop("executable", None)
            elif "package" in node or "executable" in node:
                merged.pop("command", None)
            raw_nodes[raw_nodes.index(existing)] = merged
        elif node.get("enabled", True) is not False:
            raw_nodes.append(node)

    specs = []
    for raw in raw_nodes:
        raw = {k: v for k, v in raw.items() if k != "enabled" and v is not None}
        specs.append(_build_node(raw, name))
    names = [s.name for s in specs]
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise GraphError(f"graph '{name}': duplicate node names {dupes}")
    if not specs:
        raise GraphError(f"graph '{name}' has no nodes")
    description = data.get("description") or ""
    return Graph(
        name=name,
        description=str(description).strip(),
        nodes=tuple(specs),
        global_parameters=global_parameters,
        source=path,
    )


# --------------------------------------------------------------------------- --set


def parse_set(items: Sequence[str], graph: Graph) -> dict[str, dict[str, Any]]:
    """``["plant.rate_hz=500", ...]`` -> ``{"plant": {"rate_hz": 500}}`` (values parsed as YAML)."""
    out: dict[str, dict[str, Any]] = {}
    names = set(graph.node_names())
    for item in items:
        target, sep, value_text = item.partition("=")
        node, dot, param = target.partition(".")
        if not sep or not dot or not node or not param:
            raise GraphError(f"--set {item!r}: expected node.param=value")
        if node not in names:
            raise GraphError(
                f"--set {item!r}: no node '{node}' in graph '{graph.name}' (nodes: {', '.join(graph.node_names())})"
            )
        if not _PARAM_NAME.match(param):
            raise GraphError(f"--set {item!r}: invalid parameter name {param!r}")
        try:
            value = yaml.safe_load(value_text) if value_text.strip() else ""
        except yaml.YAMLError as exc:
            raise GraphError(f"--set {item!r}: value is not valid YAML: {exc}") from None
        check_parameter_value(value, f"--set {item}")
        out.setdefault(node, {})[param] = value
    return out


# --------------------------------------------------------------------------- executables


def console_scripts_from_setup(setup_py: Path) -> dict[str, str]:
    """console_scripts of a setup.py, read statically: ``{"plant": "flexarm_sim.plant_node:main"}``."""
    try:
        tree = ast.parse(setup_py.read_text(), filename=str(setup_py))
    except (OSError, SyntaxError) as exc:
        raise GraphError(f"cannot read {setup_py}: {exc}") from None
    scripts: dict[str, str] = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.Dict):
            for key, value in zip(node.keys, node.values):
                if (
                    isinstance(key, ast.Constant)
                    and key.value == "console_scripts"
                    and isinstance(value, (ast.List, ast.Tuple))
                ):
                    for elt in value.elts:
                        if isinstance(elt, ast.Constant) and isinstance(elt.value, str) and "=" in elt.value:
                            exe, _, target = elt.value.partition("=")
                            scripts[exe.strip()] = target.strip()
    return scripts


def _module_exists(module: str) -> bool:
    try:
        return importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):
        return False


@dataclasses.dataclass(frozen=True)
class ResolvedExecutable:
    argv: tuple[str, ...]
    how: str  # "installed" | "entry point" | "command"


def resolve_executable(
    package: str, executable: str, env: Mapping[str, str] | None = None, python: str = sys.executable
) -> ResolvedExecutable:
    """Like ``ros2 run``: lib/<pkg>/<exe> of a sourced prefix, else the console_scripts entry point."""
    for prefix in ament_prefixes(env):
        candidate = prefix / "lib" / package / executable
        if candidate.is_file() and os.access(candidate, os.X_OK):
            return ResolvedExecutable((str(candidate),), "installed")
    src = package_source(package)
    if src is None:
        raise GraphError(f"package '{package}' not found (not in AMENT_PREFIX_PATH, no sources)")
    scripts = console_scripts_from_setup(src / "setup.py")
    if executable not in scripts:
        known = ", ".join(sorted(scripts)) or "none yet"
        raise GraphError(
            f"package '{package}' has no executable '{executable}' (console_scripts in {src / 'setup.py'}: {known})"
        )
    target = scripts[executable]
    module, _, func = target.partition(":")
    func = func.strip() or "main"
    if not _module_exists(module):
        raise GraphError(
            f"executable '{executable}' of '{package}' points to module '{module}', which does not exist yet"
        )
    if func == "main":
        return ResolvedExecutable((python, "-m", module), "entry point")
    code = f"import sys; from {module} import {func} as _f; sys.exit(_f())"
    return ResolvedExecutable((python, "-c", code), "entry point")


# --------------------------------------------------------------------------- commands


def format_parameter_value(value: Any) -> str:
    """A value for ``-p name:=value`` (rcl parses it as YAML, so strings get quoted where needed)."""
    text = yaml.safe_dump(value, default_flow_style=True, width=1 << 20).strip()
    if text.endswith("\n..."):
        text = text[: -len("\n...")]
    elif text.endswith("..."):
        text = text[:-3].strip()
    return text


@dataclasses.dataclass(frozen=True)
class NodeCommand:
    spec: NodeSpec
    argv: tuple[str, ...]
    env: Mapping[str, str]
    how: str
    parameter_files: tuple[Path, ...]


def ros_arguments(
    spec: NodeSpec,
    parameter_files: Sequence[Path],
    global_parameters: Mapping[str, Any],
    extra: Mapping[str, Any] | None = None,
) -> list[str]:
    """The ``--ros-args`` part: node name, parameter files, parameters (later wins), remaps."""
    out = ["--ros-args", "-r", f"__node:={spec.name}"]
    for f in parameter_files:
        out += ["--params-file", str(f)]
    params = {**global_parameters, **spec.overrides, **(extra or {})}
    for key, value in params.items():
        out += ["-p", f"{key}:={format_parameter_value(value)}"]
    for src, dst in spec.remaps.items():
        out += ["-r", f"{src}:={dst}"]
    return out


def node_parameters(
    graph: Graph | str,
    node: str,
    env: Mapping[str, str] | None = None,
    extra_parameters: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """The parameter values a graph's node gets from its files and ``-p`` arguments, resolved
    as rcl does (its name's and ``/**`` sections, later wins); unset ones keep the node's defaults."""
    from flexarm_node.config_params import read_params_files

    g = load_graph(graph, env) if isinstance(graph, str) else graph
    spec = g.node(node)
    values = read_params_files([resolve_package_file(ref, env) for ref in spec.parameters], spec.name)
    values.update({**g.global_parameters, **spec.overrides, **(extra_parameters or {})})
    return values


def resolve_node(
    spec: NodeSpec,
    graph: Graph,
    env: Mapping[str, str] | None = None,
    extra_parameters: Mapping[str, Any] | None = None,
    python: str = sys.executable,
) -> NodeCommand:
    problems: list[str] = []
    files = []
    for ref in spec.parameters:
        try:
            files.append(resolve_package_file(ref, env))
        except GraphError as exc:
            problems.append(str(exc))
    argv, how = [], "command"
    if spec.command is not None:
        argv = [python if a == "{python}" else a for a in spec.command]
    else:
        try:
            resolved = resolve_executable(spec.package, spec.executable, env, python=python)
            argv, how = list(resolved.argv), resolved.how
        except GraphError as exc:
            problems.insert(0, str(exc))
    if problems:
        raise GraphError("; ".join(problems))
    files = tuple(files)
    argv += list(spec.args)
    if spec.ros:
        argv += ros_arguments(spec, files, graph.global_parameters, extra_parameters)
    return NodeCommand(spec=spec, argv=tuple(argv), env=dict(spec.env), how=how, parameter_files=files)


def resolve_graph(
    graph: Graph,
    env: Mapping[str, str] | None = None,
    sets: Mapping[str, Mapping[str, Any]] | None = None,
    python: str = sys.executable,
) -> list[NodeCommand]:
    """Resolve every node, collecting all problems into one GraphError."""
    commands, problems = [], []
    for spec in graph.nodes:
        try:
            commands.append(resolve_node(spec, graph, env, (sets or {}).get(spec.name), python=python))
        except GraphError as exc:
            problems.append(f"  {spec.name}: {exc}")
    if problems:
        raise GraphError(f"graph '{graph.name}' cannot start:\n" + "\n".join(problems))
    return commands
