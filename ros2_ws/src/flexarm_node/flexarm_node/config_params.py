"""Config dataclasses <-> ROS parameters: one derivation for every node.

A core's config dataclass is the only table of its settings: defaults (the
shipped values), and, in each field's ``metadata``, what the ROS parameter
needs::

    K_d: float = field(default=3000.0, metadata={
        "description": "PDE derivative gain", "unit": "N m s/rad", "range": (0.0, 1e7)})

metadata keys (all optional):

* ``description``, ``unit``: the ParameterDescriptor's text;
* ``range`` ``(lo, hi)`` (numbers, inclusive) or ``choices`` (strings): checked on
  every value, and a FloatingPointRange / IntegerRange / "one of" constraint;
* ``read_only``: start-up only;
* ``param``: the parameter's name (after the prefix) when it is not the field's; ``None``
  (or ``ros: False``) keeps the field out of the parameters (an internal setting);
* ``ros``: a unit conversion between the parameter and the field, one of
  :data:`CONVERSIONS` (``deg``: parameter in degrees, field in radians;
  ``inverse``: parameter ``rate_hz``, field ``dt``; ``zero_is_inf``: 0 in the
  parameter means inf in the field);
* on a nested dataclass field, ``prefix``: the names of its fields get it
  (``"safety."`` -> ``safety.joint_timeout``; ``""`` flattens it as is).

Every other field becomes a parameter named after it, so a field added to a
config dataclass is a parameter with no further edit.

The ROS-free part (:func:`param_specs`, :func:`to_parameters`,
:func:`from_parameters`, :func:`read_params_files`) serves the plain-Python
``*_config()`` functions that give the evaluation the values the graph runs;
:func:`declare` and :func:`descriptor` need rclpy (imported when called).
A vector field (a tuple default) is a double array parameter of that length.
:class:`BoundConfig` binds a config to a node: declared, checked at start and on every set.
"""

from __future__ import annotations

import dataclasses
import fnmatch
import math
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping

import yaml


def param(
    default: Any = dataclasses.MISSING,
    description: str = "",
    unit: str = "",
    *,
    name: str | None = None,
    default_factory: Any = dataclasses.MISSING,
    **metadata,
) -> Any:
    """A config field that is a ROS parameter: ``param(6000.0, "hold gain", "N m/rad", range=(1.0, 1e7))``.

    ``name``: the parameter's name when it is not the field's (metadata ``param``); the other
    keywords are the metadata keys above (range, choices, read_only, ros, prefix)."""
    md = {"description": description, "unit": unit, **metadata}
    if name is not None:
        md["param"] = name
    return dataclasses.field(default=default, default_factory=default_factory, metadata=md)


def sources_param(topic: str, default: str, description: str | None = None) -> Any:
    """A read-only ``sources.<topic>`` parameter: the node names allowed to publish /<topic>
    (the single-source rule, docs/rig.md)."""
    return param(
        description=description or f"node names allowed to publish /{topic}",
        default_factory=lambda: [default],
        name=f"sources.{topic}",
        read_only=True,
    )


def check_node_names(name: str, value) -> None:
    """A ``sources.*`` value must be a non-empty list of node names."""
    if not (isinstance(value, (list, tuple)) and value and all(isinstance(x, str) and x for x in value)):
        raise ValueError(f"{name} must be a non-empty list of node names, got {value!r}")


#: a node's ``executor`` parameter: its choices (flexarm_node.run.make_executor builds them)
EXECUTORS = ("single", "events")


def executor_param() -> Any:
    """The ``executor`` field of a node's config. A 1 kHz subscription costs about half a core
    under SingleThreadedExecutor, a seventh under EventsExecutor (rclpy 7.1, docs/realtime.md)."""
    return param(
        "events",
        "events: rclpy EventsExecutor (a fraction of the CPU per message) | single: SingleThreadedExecutor",
        choices=EXECUTORS,
        read_only=True,
    )


class ConfigError(ValueError):
    """A parameter value refused; the message names the parameter and why."""


def _deg(rad: float) -> float:
    return round(math.degrees(rad), 9)  # 2.0 deg round-trips as 2.0, not 1.9999999999999998


def _inf_to_zero(v: float) -> float:
    return 0.0 if math.isinf(v) else v


#: name -> (parameter -> field, field -> parameter)
CONVERSIONS: dict[str, tuple[Callable[[Any], Any], Callable[[Any], Any]]] = {
    "deg": (math.radians, _deg),
    "inverse": (lambda v: 1.0 / v, lambda v: round(1.0 / v, 9)),
    "zero_is_inf": (lambda v: math.inf if v == 0 else v, _inf_to_zero),
}

#: parameters every rclpy node has: never part of a config
ROS_BUILTIN = ("use_sim_time", "start_type_description_service", "qos_overrides")


@dataclasses.dataclass(frozen=True)
class ParamSpec:
    name: str
    path: tuple[str, ...]  # field names from the top-level dataclass down
    default: Any  # ROS value of the dataclass default
    description: str = ""
    unit: str = ""
    range: tuple | None = None
    choices: tuple | None = None
    read_only: bool = False
    conversion: str | None = None

    @property
    def ros_default(self):
        """The default as rclpy declares it (a vector as a list)."""
        return list(self.default) if isinstance(self.default, tuple) else self.default

    def to_field(self, value):
        return CONVERSIONS[self.conversion][0](value) if self.conversion else value

    def to_param(self, value):
        if isinstance(value, tuple):
            return [float(v) for v in value]  # rclpy declares a list of floats as a double array
        return CONVERSIONS[self.conversion][1](value) if self.conversion else value

    def check(self, value) -> Any:
        """The value as the parameter's type, or ConfigError with the reason."""
        d = self.default
        if isinstance(d, bool):
            if not isinstance(value, bool):
                raise ConfigError(f"{self.name} must be true or false, got {value!r}")
        elif isinstance(d, int):
            if isinstance(value, bool) or not isinstance(value, int):
                raise ConfigError(f"{self.name} must be an integer, got {value!r}")
        elif isinstance(d, float):
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ConfigError(f"{self.name} must be a number, got {value!r}")
            value = float(value)
        elif isinstance(d, str):
            if not isinstance(value, str):
                raise ConfigError(f"{self.name} must be a string, got {value!r}")
        elif isinstance(d, tuple):  # a fixed-length vector of numbers (a double array parameter)
            try:
                value = tuple(float(v) for v in value)
            except (TypeError, ValueError):
                raise ConfigError(f"{self.name} must be {len(d)} numbers, got {value!r}") from None
            if len(value) != len(d) or not all(math.isfinite(v) for v in value):
                raise ConfigError(f"{self.name} must be {len(d)} finite numbers, got {list(value)}")
            return value
        if self.choices is not None and value not in self.choices:
            raise ConfigError(f"{self.name} must be one of {list(self.choices)}, got {value!r}")
        if self.range is not None and not (math.isfinite(float(value)) and self.range[0] <= value <= self.range[1]):
            raise ConfigError(f"{self.name} = {value!r} outside [{self.range[0]}, {self.range[1]}]")
        return value


def _nested(f: dataclasses.Field, instance) -> bool:
    return dataclasses.is_dataclass(getattr(instance, f.name))


def param_specs(config) -> dict[str, ParamSpec]:
    """Parameter name -> spec, for a config dataclass (class or instance; defaults from it)."""
    instance = config() if isinstance(config, type) else config
    out: dict[str, ParamSpec] = {}
    _collect(instance, "", (), out)
    return out


def _collect(instance, prefix: str, path: tuple, out: dict) -> None:
    for f in dataclasses.fields(instance):
        md = f.metadata
        value = getattr(instance, f.name)
        if md.get("ros", True) is False or ("param" in md and md["param"] is None):
            continue
        if _nested(f, instance):
            _collect(value, md.get("prefix", prefix + f.name + "."), path + (f.name,), out)
            continue
        name = prefix + md.get("param", f.name)
        conv = md.get("ros") if isinstance(md.get("ros"), str) else None
        spec = ParamSpec(
            name=name,
            path=path + (f.name,),
            default=None,
            description=md.get("description", ""),
            unit=md.get("unit", ""),
            range=md.get("range"),
            choices=tuple(md["choices"]) if "choices" in md else None,
            read_only=bool(md.get("read_only", False)),
            conversion=conv,
        )
        spec = dataclasses.replace(spec, default=value if isinstance(value, tuple) else spec.to_param(value))
        if name in out:
            raise TypeError(f"two config fields map to parameter {name!r}")
        out[name] = spec


def to_parameters(config) -> dict[str, Any]:
    """The flat ROS parameter values of a config instance."""
    return {name: s.ros_default for name, s in param_specs(config).items()}


def from_parameters(base, values: Mapping[str, Any], *, ignore: Iterable[str] = ()) -> Any:
    """``base`` (a config instance) with the parameter ``values`` applied, each checked.

    Unknown names are refused (a typo in a YAML file must not pass silently),
    except ROS' own parameters and ``ignore`` (e.g. another config's names).
    """
    specs = param_specs(base)
    skip = set(ignore)
    unknown = [k for k in values if k not in specs and k not in skip and not k.startswith(ROS_BUILTIN)]
    if unknown:
        raise ConfigError(f"unknown parameter(s) {sorted(unknown)}")
    changes: dict[tuple, Any] = {}
    for name, v in values.items():
        if name in specs:
            s = specs[name]
            changes[s.path] = s.to_field(s.check(v))
    return _apply(base, changes)


def _apply(instance, changes: Mapping[tuple, Any]):
    kw = {}
    for f in dataclasses.fields(instance):
        sub = {p[1:]: v for p, v in changes.items() if p[0] == f.name and len(p) > 1}
        if sub:
            kw[f.name] = _apply(getattr(instance, f.name), sub)
        elif (f.name,) in changes:
            kw[f.name] = changes[(f.name,)]
    return dataclasses.replace(instance, **kw) if kw else instance


def repeated_defaults(config, values: Mapping[str, Any]) -> dict[str, Any]:
    """The entries of ``values`` that only repeat the config's default (a YAML should hold deviations)."""
    specs = param_specs(config)
    return {
        k: v for k, v in values.items() if k in specs and type(v) is type(specs[k].default) and v == specs[k].default
    }


# --------------------------------------------------------------------------- parameter files


def _flatten(d: Mapping, prefix: str = "") -> dict[str, Any]:
    out = {}
    for k, v in d.items():
        if isinstance(v, Mapping):
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def _matches(key: str, node: str) -> bool:
    key = key.lstrip("/")
    return key in ("**", node) or fnmatch.fnmatchcase(node, key) or fnmatch.fnmatchcase(node, key.replace("**/", ""))


def read_params_files(paths: Iterable[str | Path], node: str) -> dict[str, Any]:
    """What ``--params-file`` gives node ``node`` (no namespace): the ``/**`` and ``<node>``
    sections of each file, nested keys joined with '.', later files and sections win (as rcl)."""
    out: dict[str, Any] = {}
    for path in paths:
        try:
            data = yaml.safe_load(Path(path).read_text()) or {}
        except (OSError, yaml.YAMLError) as exc:
            raise ConfigError(f"cannot read parameter file {path}: {exc}") from None
        if not isinstance(data, Mapping):
            raise ConfigError(f"{path}: expected a ROS parameter file ('<node>: ros__parameters: ...')")
        for key, section in data.items():
            if _matches(str(key), node):
                if not isinstance(section, Mapping) or "ros__parameters" not in section:
                    raise ConfigError(f"{path}: section {key!r} has no 'ros__parameters'")
                out.update(_flatten(section["ros__parameters"] or {}))
    return out


# --------------------------------------------------------------------------- rclpy


def descriptor(spec: ParamSpec):
    from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor

    text = spec.description + (f" [{spec.unit}]" if spec.unit else "")
    d = ParameterDescriptor(name=spec.name, description=text, read_only=spec.read_only)
    if spec.choices is not None:
        d.additional_constraints = "one of: " + ", ".join(spec.choices)
    elif spec.range is not None and isinstance(spec.default, float):
        d.floating_point_range = [
            FloatingPointRange(from_value=float(spec.range[0]), to_value=float(spec.range[1]), step=0.0)
        ]
    elif spec.range is not None and isinstance(spec.default, int) and not isinstance(spec.default, bool):
        d.integer_range = [IntegerRange(from_value=int(spec.range[0]), to_value=int(spec.range[1]), step=1)]
    return d


def declare(node, config) -> dict[str, Any]:
    """Declare every parameter of ``config`` (class or instance: its values are the defaults)
    on an rclpy node; returns {name: value} as given at start-up (not yet checked)."""
    values = {}
    for name, spec in param_specs(config).items():
        node.declare_parameter(name, spec.ros_default, descriptor(spec))
        values[name] = node.get_parameter(name).value
    return values


def repo_root() -> Path | None:
    """The flexarm checkout this code runs from (FLEXARM_ROOT, else a parent of this file), or None."""
    import os

    root = os.environ.get("FLEXARM_ROOT")
    if root and (Path(root) / "config" / "fastdds_localhost.xml").is_file():
        return Path(root)
    for parent in Path(__file__).resolve().parents:
        if (parent / "config" / "fastdds_localhost.xml").is_file() and (parent / "ros2_ws").is_dir():
            return parent
    return None


def package_file(package: str, relpath: str) -> Path:
    """``<package>/<relpath>`` where a graph finds it: the package share of a sourced
    prefix (AMENT_PREFIX_PATH), else the package's source tree."""
    import importlib.util
    import os

    for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        if prefix and (Path(prefix) / "share" / "ament_index" / "resource_index" / "packages" / package).is_file():
            cand = Path(prefix) / "share" / package / relpath
            if cand.is_file():
                return cand
    spec = importlib.util.find_spec(package)
    if spec is not None and spec.origin:
        cand = Path(spec.origin).resolve().parent.parent / relpath
        if cand.is_file():
            return cand
    raise ConfigError(f"{package}/{relpath} not found (neither in a sourced share nor in the sources)")


class BoundConfig:
    """A config dataclass bound to a node's parameters: declared from it, checked into it at
    start (ConfigError / ValueError: the node refuses to start) and on every later set (an
    invalid set is refused with the reason). ``config`` is always the accepted value;
    ``on_change(new_config)`` may veto a set by returning an error text."""

    def __init__(self, node, base, on_change: Callable[[Any], str | None] | None = None):
        from rcl_interfaces.msg import SetParametersResult

        self._result = SetParametersResult
        self._base, self._on_change = base, on_change
        self.values = declare(node, base)
        self.config = from_parameters(base, self.values)
        node.add_on_set_parameters_callback(self._on_set)

    def _on_set(self, params):
        changed = {p.name: p.value for p in params if p.name in self.values}
        if not changed:
            return self._result(successful=True)
        new = {**self.values, **changed}
        try:
            cfg = from_parameters(self._base, new)
        except ValueError as exc:
            return self._result(successful=False, reason=str(exc))
        err = self._on_change(cfg) if self._on_change is not None else None
        if err:
            return self._result(successful=False, reason=err)
        self.values, self.config = new, cfg
        return self._result(successful=True)
