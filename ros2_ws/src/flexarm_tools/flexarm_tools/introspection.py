"""Graph-tool helpers without a node: message types, YAML printing, rate statistics.

What ``ros2 topic`` / ``ros2 param`` get from ``rosidl_runtime_py`` and
``ros2cli``, which are not on PyPI (the pip ROS wheels stop at rclpy and the
message packages). Where the real ``rosidl_runtime_py`` is importable (the
docker image, a full ROS install) it is used; otherwise the functions below
reproduce its output: :func:`message_to_yaml` prints the fields in ``.msg``
order as block YAML, sequences longer than ``truncate_length`` (128, as
``ros2 topic echo``) cut with ``'...'``.

Nothing here creates an rclpy node; message classes are imported on demand
(``sensor_msgs.msg`` etc. need no rclpy context).
"""

from __future__ import annotations

import array
import importlib
import math
import sys
from collections import OrderedDict, deque
from dataclasses import dataclass
from typing import Iterable

import yaml

try:  # a full ROS 2 install (docker image): the real converters
    from rosidl_runtime_py.convert import message_to_yaml as _ros_message_to_yaml  # type: ignore
    from rosidl_runtime_py.utilities import get_message as _ros_get_message  # type: ignore
except ImportError:  # pip wheels: ours below
    _ros_message_to_yaml = None
    _ros_get_message = None

DEFAULT_TRUNCATE_LENGTH = 128  # ros2 topic echo's default


class TypeNotFound(LookupError):
    """A message type name that does not name an importable message class."""


def split_type(type_name: str) -> tuple[str, str, str]:
    """``'sensor_msgs/msg/JointState'`` (or ``sensor_msgs/JointState``) -> (pkg, 'msg', name)."""
    parts = [p for p in type_name.strip().split("/") if p]
    if len(parts) == 2:
        parts.insert(1, "msg")
    if len(parts) != 3 or not all(p.replace("_", "").isalnum() for p in parts):
        raise TypeNotFound(f"'{type_name}' is not a message type name (package/msg/Name)")
    return parts[0], parts[1], parts[2]


def get_message(type_name: str):
    """The Python class of a message type name, as ``rosidl_runtime_py.utilities.get_message``."""
    pkg, kind, name = split_type(type_name)
    if _ros_get_message is not None:
        try:
            return _ros_get_message(f"{pkg}/{kind}/{name}")
        except (AttributeError, ModuleNotFoundError, ValueError) as exc:
            raise TypeNotFound(f"message type {type_name} not found: {exc}") from None
    try:
        cls = getattr(importlib.import_module(f"{pkg}.{kind}"), name)
    except (ImportError, AttributeError) as exc:
        raise TypeNotFound(f"message type {type_name} not found ({exc}); is its package installed?") from None
    if not hasattr(cls, "SLOT_TYPES"):
        raise TypeNotFound(f"{type_name} is not a message")
    return cls


# --------------------------------------------------------------------------- YAML


def _abbreviate(value, field_type) -> str:
    from rosidl_parser import definition as d

    vt = getattr(field_type, "value_type", None)
    if isinstance(vt, d.BasicType):
        name = vt.typename
    elif isinstance(vt, d.AbstractString):
        name = "string"
    elif isinstance(vt, d.AbstractWString):
        name = "wstring"
    elif isinstance(vt, d.NamespacedType):
        name = "/".join(vt.namespaced_name())
    else:
        name = "unknown"
    if isinstance(field_type, d.Array):
        return f"<array type: {name}[{field_type.size}]>"
    if isinstance(field_type, d.BoundedSequence):
        return f"<sequence type: {name}[{field_type.maximum_size}], length: {len(value)}>"
    return f"<sequence type: {name}, length: {len(value)}>"


def _convert(value, field_type=None, truncate_length=None, no_arr=False, no_str=False):
    """One field value as plain Python (rosidl_runtime_py.convert._convert_value)."""
    import numpy

    if isinstance(value, bytes):
        if truncate_length is not None and len(value) > truncate_length:
            return "".join(chr(c) for c in value[:truncate_length]) + "..."
        return "".join(chr(c) for c in value)
    if isinstance(value, str):
        if no_str:
            return f"<string length: <{len(value)}>>"
        if truncate_length is not None and len(value) > truncate_length:
            return value[:truncate_length] + "..."
        return value
    if isinstance(value, (list, tuple, array.array, numpy.ndarray)):
        kind = tuple if isinstance(value, tuple) else list
        if no_arr and field_type is not None:
            return _abbreviate(value, field_type)
        items = list(value)
        cut = truncate_length is not None and len(items) > truncate_length
        if cut:
            items = items[:truncate_length]
        out = [_convert(v, truncate_length=truncate_length, no_arr=no_arr, no_str=no_str) for v in items]
        return kind(out + ["..."] if cut else out)
    if isinstance(value, dict):
        return {
            _convert(k): _convert(v, truncate_length=truncate_length, no_arr=no_arr, no_str=no_str)
            for k, v in value.items()
        }
    if isinstance(value, numpy.number):
        return value.item()
    if isinstance(value, (bool, float, int)) or value is None:
        return value
    return message_to_ordereddict(value, truncate_length=truncate_length, no_arr=no_arr, no_str=no_str)


def message_to_ordereddict(msg, *, truncate_length=None, no_arr=False, no_str=False) -> OrderedDict:
    """Fields in ``.msg`` order (``get_fields_and_field_types`` zipped with ``SLOT_TYPES``)."""
    out: OrderedDict = OrderedDict()
    for name, ftype in zip(msg.get_fields_and_field_types().keys(), msg.SLOT_TYPES):
        out[name] = _convert(
            getattr(msg, name, None), field_type=ftype, truncate_length=truncate_length, no_arr=no_arr, no_str=no_str
        )
    return out


class _OrderedDumper(yaml.SafeDumper):
    pass


def _represent_ordereddict(dumper, data):
    return dumper.represent_mapping("tag:yaml.org,2002:map", data.items(), flow_style=None)


_OrderedDumper.add_representer(OrderedDict, _represent_ordereddict)


def message_to_yaml(
    msg,
    *,
    truncate_length: int | None = DEFAULT_TRUNCATE_LENGTH,
    no_arr: bool = False,
    no_str: bool = False,
    flow_style: bool = False,
) -> str:
    """A message as ``ros2 topic echo`` prints it (without the ``---`` that follows)."""
    if _ros_message_to_yaml is not None:
        return _ros_message_to_yaml(
            msg, truncate_length=truncate_length, no_arr=no_arr, no_str=no_str, flow_style=flow_style
        )
    data = message_to_ordereddict(msg, truncate_length=truncate_length, no_arr=no_arr, no_str=no_str)
    return yaml.dump(
        data,
        Dumper=_OrderedDumper,
        allow_unicode=True,
        width=sys.maxsize,
        default_flow_style=flow_style,
        sort_keys=False,
    )


def select_field(msg, path: str | None):
    """``msg.a.b`` for ``--field a.b``; AttributeError names the bad part."""
    if not path:
        return msg
    out = msg
    for part in [p for p in path.split(".") if p]:
        if not hasattr(out, part):
            raise AttributeError(f"invalid field '{path}': no '{part}' in {type(out).__name__}")
        out = getattr(out, part)
    return out


def field_to_text(value, **kw) -> str:
    """A selected field: a message prints as YAML, anything else as its YAML scalar/list."""
    if hasattr(value, "SLOT_TYPES"):
        return message_to_yaml(value, **kw)
    plain = _convert(value, truncate_length=kw.get("truncate_length"))
    return yaml.dump(
        plain,
        Dumper=_OrderedDumper,
        allow_unicode=True,
        width=sys.maxsize,
        default_flow_style=kw.get("flow_style", False),
        sort_keys=False,
    )


# --------------------------------------------------------------------------- rate


@dataclass(frozen=True)
class RateStats:
    rate: float  # Hz: 1 / mean interval
    min_delta: float  # s
    max_delta: float  # s
    std_dev: float  # s
    window: int  # intervals in the window

    def line(self) -> str:
        """``ros2 topic hz``'s two lines."""
        return (
            f"average rate: {self.rate:.3f}\n\tmin: {self.min_delta:.3f}s max: {self.max_delta:.3f}s "
            f"std dev: {self.std_dev:.5f}s window: {self.window}"
        )


class RateWindow:
    """Intervals between arrivals over the last ``window`` messages (``ros2 topic hz``'s statistics).

    ``add(t_ns)`` with a monotonic arrival time; a time that goes back (a clock
    reset under sim time) restarts the window.
    """

    def __init__(self, window: int = 10000):
        if window < 1:
            raise ValueError("window must be >= 1")
        self.intervals: deque[int] = deque(maxlen=window)
        self.last_ns: int | None = None
        self.count = 0

    def add(self, t_ns: int) -> None:
        self.count += 1
        if self.last_ns is not None and t_ns >= self.last_ns:
            self.intervals.append(t_ns - self.last_ns)
        elif self.last_ns is not None:
            self.intervals.clear()
        self.last_ns = t_ns

    def stats(self) -> RateStats | None:
        n = len(self.intervals)
        if n == 0:
            return None
        mean = sum(self.intervals) / n
        std = math.sqrt(sum((x - mean) ** 2 for x in self.intervals) / n)
        return RateStats(
            rate=1e9 / mean if mean > 0 else 0.0,
            min_delta=min(self.intervals) * 1e-9,
            max_delta=max(self.intervals) * 1e-9,
            std_dev=std * 1e-9,
            window=n,
        )


# --------------------------------------------------------------------------- names


def absolute_name(name: str) -> str:
    """``plant`` -> ``/plant`` (node and topic names given without the leading slash)."""
    name = name.strip()
    return name if name.startswith("/") else "/" + name


def node_full_name(name: str, namespace: str) -> str:
    ns = namespace.rstrip("/")
    return f"{ns}/{name}" if ns else f"/{name}"


def visible(names: Iterable[str], include_hidden: bool) -> list[str]:
    """Drop hidden names (a path part that starts with '_', as ROS does) unless asked for."""
    out = []
    for n in names:
        if include_hidden or not any(part.startswith("_") for part in n.split("/") if part):
            out.append(n)
    return out


# diagnostic_msgs/DiagnosticStatus levels (bytes on the wire)
DIAGNOSTIC_LEVELS = {0: "OK", 1: "WARN", 2: "ERROR", 3: "STALE"}


def level_name(level) -> str:
    if isinstance(level, (bytes, bytearray)):
        level = level[0] if level else 0
    return DIAGNOSTIC_LEVELS.get(int(level), f"LEVEL {int(level)}")
