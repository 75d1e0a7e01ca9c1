"""Declared, validated ROS parameters from a table of :class:`Param` (rclpy only).

The drivers' and the plant's hand-written parameter tables use this; the cores' config
dataclasses derive theirs through :mod:`flexarm_node.config_params`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable, Sequence

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.node import Node


@dataclass(frozen=True)
class Param:
    """One declared parameter: name, default, description, optional range/choices."""

    name: str
    default: Any
    description: str
    lo: float | None = None
    hi: float | None = None
    choices: tuple[str, ...] | None = None
    read_only: bool = False  # needs a restart to change (bus, ports, ids)
    check: Callable[[Any], str | None] | None = None  # returns an error text or None


def _check_value(p: Param, value: Any) -> str | None:
    if p.choices is not None and value not in p.choices:
        return f"{p.name} must be one of {list(p.choices)}, got {value!r}"
    if isinstance(value, float) and not math.isfinite(value):
        return f"{p.name} must be finite, got {value!r}"
    if p.lo is not None and isinstance(value, (int, float)) and value < p.lo:
        return f"{p.name} must be >= {p.lo}, got {value!r}"
    if p.hi is not None and isinstance(value, (int, float)) and value > p.hi:
        return f"{p.name} must be <= {p.hi}, got {value!r}"
    if p.check is not None:
        return p.check(value)
    return None


class ParamError(ValueError):
    """A parameter value was refused (message names the parameter)."""


def declare_params(
    node: Node, params: Sequence[Param], on_change: Callable[[dict[str, Any]], str | None] | None = None
) -> dict[str, Any]:
    """Declare parameters with descriptors, validate them now and on every later set.

    Returns the validated values.  Raises ParamError at start on an invalid value;
    later invalid sets are refused by the on-set-parameters callback with the reason.
    ``on_change`` (optional) sees the new values of an accepted set and may still
    veto it by returning an error text.
    """
    table = {p.name: p for p in params}
    values: dict[str, Any] = {}
    for p in params:
        d = ParameterDescriptor(description=p.description, read_only=p.read_only)
        if p.lo is not None and p.hi is not None and isinstance(p.default, float):
            d.floating_point_range = [FloatingPointRange(from_value=float(p.lo), to_value=float(p.hi), step=0.0)]
        elif p.lo is not None and p.hi is not None and isinstance(p.default, int) and not isinstance(p.default, bool):
            d.integer_range = [IntegerRange(from_value=int(p.lo), to_value=int(p.hi), step=0)]
        if p.choices is not None:
            d.additional_constraints = f"one of {list(p.choices)}"
        try:
            v = node.declare_parameter(p.name, p.default, d).value
        except Exception as exc:  # rclpy raises on out-of-range or wrongly typed overrides
            raise ParamError(f"parameter {p.name}: {exc}") from exc
        err = _check_value(p, v)
        if err:
            raise ParamError(err)
        values[p.name] = v

    def _on_set(changes) -> SetParametersResult:
        new = {}
        for c in changes:
            p = table.get(c.name)
            if p is None:
                continue  # e.g. use_sim_time: rclpy's own
            err = _check_value(p, c.value)
            if err:
                return SetParametersResult(successful=False, reason=err)
            new[c.name] = c.value
        if on_change is not None and new:
            err = on_change(new)
            if err:
                return SetParametersResult(successful=False, reason=err)
        values.update(new)
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(_on_set)
    return values
