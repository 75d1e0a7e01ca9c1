"""``flexarm topic | node | param | status``: the ros2 CLI's graph tools on the pip install.

    flexarm topic list [-t] [-c] [--include-hidden-topics]
    flexarm topic info TOPIC [-v]
    flexarm topic echo TOPIC [TYPE] [--once] [--timeout S] [--field a.b] [--no-arr] [--full-length]
    flexarm topic hz TOPIC [--window N] [--duration S]
    flexarm node list [-a] [-c]
    flexarm param list [NODE] [--param-type] | get NODE NAME | set NODE NAME VALUE | describe NODE NAME...
    flexarm status [--duration S] [-v]

There is no ``ros2`` CLI on PyPI; these do what ``ros2 topic``, ``ros2 node``
and ``ros2 param`` do, with the real rclpy graph API and nothing hard-coded:
topic types come from ``get_topic_names_and_types`` and the message class from
the type name (:mod:`flexarm_tools.introspection`, or ``rosidl_runtime_py``
where installed), messages print as ros2cli prints them (YAML fields, ``---``
after each), parameters go through each node's standard ``rcl_interfaces``
services (``AsyncParameterClient``). The tool's own node is hidden
(``_flexarm_cli_<pid>``) and offers no parameter services.

Differences from ros2cli: no daemon (each call waits for discovery, up to
``--wait`` seconds, 5 by default, for the topic or node it needs, and for a
publisher of the topic: ``topic info`` of a topic nobody publishes takes the
whole wait); ``echo
--once`` and ``hz`` exit 1 when nothing arrives within ``--timeout`` /
``--duration``; ``param set`` converts a number to the parameter's declared
type (``param set /plant rate_hz 1000`` sets the DOUBLE 1000.0, where ros2cli
would send an INTEGER and be refused); ``status`` prints the latest
``/diagnostics`` status of every name, as a diagnostics monitor does.
Environment: run inside ``scripts/env.sh`` (loopback DDS, the graph's
``ROS_DOMAIN_ID``), e.g. ``scripts/flexarm topic echo /tip_deflection --once``.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
import time
from typing import Callable, Iterator, Sequence

import yaml

from flexarm_tools import introspection as ins

DEFAULT_WAIT_S = 5.0


class ToolError(RuntimeError):
    """A failure to report in one line (exit 1)."""


# --------------------------------------------------------------------------- the tool node


class ToolNode:
    """A hidden rclpy node in a context of its own, with an executor; a context manager."""

    def __init__(self, name: str = "flexarm_cli"):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from rclpy.signals import SignalHandlerOptions

        self.rclpy = rclpy
        self.context = rclpy.Context()
        # Ctrl-C stays a KeyboardInterrupt (a clean exit), not rclpy's shutdown of the context.
        rclpy.init(args=[], context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        self.node = Node(
            f"_{name}_{os.getpid()}", context=self.context, start_parameter_services=False, enable_rosout=False
        )
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def __enter__(self) -> "ToolNode":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        try:
            self.executor.shutdown(timeout_sec=1.0)
            self.node.destroy_node()
        finally:
            self.rclpy.try_shutdown(context=self.context)

    def spin_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=min(0.05, max(0.0, end - time.monotonic())))

    def spin_until(self, done: Callable[[], bool], timeout: float | None) -> bool:
        end = None if timeout is None else time.monotonic() + timeout
        while not done():
            if end is not None and time.monotonic() >= end:
                return done()
            self.executor.spin_once(timeout_sec=0.05)
        return True

    # -- graph ----------------------------------------------------------------
    def topics(self, include_hidden: bool = True) -> dict[str, list[str]]:
        names = dict(self.node.get_topic_names_and_types())
        keep = set(ins.visible(names, include_hidden))
        return {k: list(v) for k, v in names.items() if k in keep}

    def nodes(self, include_hidden: bool = False) -> list[str]:
        full = [ins.node_full_name(n, ns) for n, ns in self.node.get_node_names_and_namespaces()]
        own = self.node.get_fully_qualified_name()
        return sorted(set(n for n in ins.visible(full, include_hidden) if n != own))

    def wait_for_topic(self, topic: str, timeout: float) -> list[str]:
        """The types of ``topic`` once the graph shows it; ToolError after ``timeout``."""
        types: list[str] = []

        def seen():
            nonlocal types
            types = self.topics().get(topic, [])
            return bool(types)

        if not self.spin_until(seen, timeout):
            raise ToolError(
                f"topic {topic} not on the graph within {timeout:g} s "
                f"(ROS_DOMAIN_ID={os.environ.get('ROS_DOMAIN_ID', '0')}; "
                f"`flexarm topic list` shows what is)"
            )
        return types

    def settle_publishers(self, topic: str, timeout: float) -> int:
        """Wait (at most ``timeout``) until the graph shows a publisher of ``topic``: a topic seen
        through a subscriber first, or a loaded machine, shows its publishers later, and the QoS
        choice needs them. Returns the publisher count."""
        self.spin_until(lambda: self.node.count_publishers(topic) > 0, timeout)
        self.spin_for(0.2)  # the rest of a burst of endpoint announcements
        return self.node.count_publishers(topic)

    def wait_for_node(self, name: str, timeout: float) -> str:
        full = ins.absolute_name(name)
        if not self.spin_until(lambda: full in self.nodes(include_hidden=True), timeout):
            raise ToolError(
                f"node {full} not on the graph within {timeout:g} s "
                f"(ROS_DOMAIN_ID={os.environ.get('ROS_DOMAIN_ID', '0')}; "
                f"`flexarm node list` shows what is)"
            )
        return full

    def call(self, future, timeout: float, what: str):
        if not self.spin_until(future.done, timeout):
            raise ToolError(f"{what}: no answer within {timeout:g} s")
        if future.exception() is not None:
            raise ToolError(f"{what}: {future.exception()}")
        return future.result()


def subscriber_qos(node, topic: str, reliability: str | None = None, durability: str | None = None, depth: int = 5):
    """ros2cli's choice: the sensor-data profile, reliable if every publisher is, transient-local
    if every publisher is (so a latched /e_stop is seen); explicit choices win."""
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data

    qos = QoSProfile(
        history=qos_profile_sensor_data.history,
        depth=depth,
        reliability=ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.VOLATILE,
    )
    pubs = node.get_publishers_info_by_topic(topic)
    if pubs and all(p.qos_profile.reliability == ReliabilityPolicy.RELIABLE for p in pubs):
        qos.reliability = ReliabilityPolicy.RELIABLE
    if pubs and all(p.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in pubs):
        qos.durability = DurabilityPolicy.TRANSIENT_LOCAL
    if reliability:
        qos.reliability = ReliabilityPolicy.get_from_short_key(reliability)
    if durability:
        qos.durability = DurabilityPolicy.get_from_short_key(durability)
    return qos


def _one_type(topic: str, types: list[str], explicit: str | None) -> str:
    if explicit:
        return explicit
    if len(types) > 1:
        raise ToolError(f"topic {topic} has several types {types}: give one as TYPE")
    return types[0]


# --------------------------------------------------------------------------- topic


def topic_list(t: ToolNode, a) -> int:
    t.spin_for(a.spin_time)
    topics = t.topics(a.include_hidden_topics)
    if a.count_topics:
        print(len(topics))
        return 0
    for name in sorted(topics):
        print(f"{name} [{', '.join(topics[name])}]" if a.show_types else name)
    return 0


def topic_info(t: ToolNode, a) -> int:
    types = t.wait_for_topic(a.topic, a.wait)
    # The whole --wait, not a shorter cap: a loaded box showed a subscriber first and its
    # publisher more than 2 s later. A topic without publishers costs the full wait.
    t.settle_publishers(a.topic, a.wait)
    end = "\n\n" if a.verbose else "\n"
    print(f"Type: {types[0] if len(types) == 1 else types}", end=end)
    print(f"Publisher count: {t.node.count_publishers(a.topic)}", end=end)
    if a.verbose:
        for info in t.node.get_publishers_info_by_topic(a.topic):
            print(info, end=end)
    print(f"Subscription count: {t.node.count_subscribers(a.topic)}", end=end)
    if a.verbose:
        for info in t.node.get_subscriptions_info_by_topic(a.topic):
            print(info, end=end)
    return 0


def topic_echo(t: ToolNode, a) -> int:
    types = t.wait_for_topic(a.topic, a.wait)
    t.settle_publishers(a.topic, a.wait)
    type_name = _one_type(a.topic, types, a.type)
    cls = ins.get_message(type_name)
    qos = subscriber_qos(t.node, a.topic, a.qos_reliability, a.qos_durability, a.qos_depth)
    truncate = None if a.full_length else a.truncate_length
    state = {"n": 0}

    def callback(msg):
        if a.once and state["n"]:
            return
        try:
            sub = ins.select_field(msg, a.field)
        except AttributeError as exc:
            raise ToolError(str(exc)) from None
        print(
            ins.field_to_text(sub, truncate_length=truncate, no_arr=a.no_arr, no_str=a.no_str, flow_style=a.flow_style),
            end="---\n",
            flush=True,
        )
        state["n"] += 1

    t.node.create_subscription(cls, a.topic, callback, qos)
    if a.once:
        if not t.spin_until(lambda: state["n"] > 0, a.timeout):
            print(f"no message on {a.topic} within {a.timeout:g} s", file=sys.stderr)
            return 1
        return 0
    t.spin_until(lambda: False, a.timeout)
    return 0


def topic_hz(t: ToolNode, a) -> int:
    types = t.wait_for_topic(a.topic, a.wait)
    t.settle_publishers(a.topic, a.wait)
    cls = ins.get_message(_one_type(a.topic, types, a.type))
    window = ins.RateWindow(a.window)
    # Raw bytes: counting needs no decode (a 1 kHz JointState costs a quarter of a core decoded).
    t.node.create_subscription(
        cls,
        a.topic,
        lambda _data: window.add(time.monotonic_ns()),
        subscriber_qos(t.node, a.topic, depth=1000),
        raw=True,
    )
    start = time.monotonic()
    last_print, last_count = start, 0
    try:
        while a.duration is None or time.monotonic() - start < a.duration:
            t.executor.spin_once(timeout_sec=0.05)
            now = time.monotonic()
            if now - last_print >= 1.0:
                last_print = now
                st = window.stats()
                if st is not None and window.count != last_count:
                    print(st.line(), flush=True)
                    last_count = window.count
    except KeyboardInterrupt:
        pass
    if window.stats() is None:
        print(f"no messages on {a.topic}" + (f" within {a.duration:g} s" if a.duration else ""), file=sys.stderr)
        return 1
    if a.duration is not None:
        print(window.stats().line(), flush=True)
    return 0


# --------------------------------------------------------------------------- node


def node_list(t: ToolNode, a) -> int:
    t.spin_for(a.spin_time)
    names = t.nodes(include_hidden=a.all)
    if a.count_nodes:
        print(len(names))
    else:
        for n in names:
            print(n)
    return 0


# --------------------------------------------------------------------------- param

TYPE_STRINGS = {
    0: "not set",
    1: "boolean",
    2: "integer",
    3: "double",
    4: "string",
    5: "byte array",
    6: "boolean array",
    7: "integer array",
    8: "double array",
    9: "string array",
}
VALUE_LABELS = {
    1: ("Boolean value is:", "bool_value"),
    2: ("Integer value is:", "integer_value"),
    3: ("Double value is:", "double_value"),
    4: ("String value is:", "string_value"),
    5: ("Byte values are:", "byte_array_value"),
    6: ("Boolean values are:", "bool_array_value"),
    7: ("Integer values are:", "integer_array_value"),
    8: ("Double values are:", "double_array_value"),
    9: ("String values are:", "string_array_value"),
}


def _client(t: ToolNode, node_name: str, wait: float):
    from rclpy.parameter_client import AsyncParameterClient

    full = t.wait_for_node(node_name, wait)
    client = AsyncParameterClient(t.node, full)
    if not t.spin_until(client.services_are_ready, wait):
        raise ToolError(f"node {full} offers no parameter services (within {wait:g} s)")
    return full, client


def param_list(t: ToolNode, a) -> int:
    if a.node_name:
        targets = [t.wait_for_node(a.node_name, a.wait)]
    else:
        t.spin_for(a.spin_time)
        targets = t.nodes()
    rc = 0
    for full in targets:
        from rclpy.parameter_client import AsyncParameterClient

        client = AsyncParameterClient(t.node, full)
        if not t.spin_until(client.services_are_ready, a.wait if a.node_name else 1.0):
            print(f"Wait for service timed out waiting for parameter services for node {full}")
            rc = 1 if a.node_name else rc
            continue
        names = sorted(
            t.call(
                client.list_parameters(prefixes=a.param_prefixes or None), a.wait, f"list_parameters of {full}"
            ).result.names
        )
        if a.filter:
            import re

            rx = re.compile(a.filter)
            names = [n for n in names if rx.match(n)]
        if not a.node_name and names:
            print(f"{full}:")
        kinds = {}
        if a.param_type and names:
            resp = t.call(client.describe_parameters(names), a.wait, f"describe_parameters of {full}")
            kinds = {d.name: TYPE_STRINGS.get(d.type, str(d.type)) for d in resp.descriptors}
        for n in names:
            print(f"  {n} (type: {kinds[n]})" if a.param_type else f"  {n}")
    return rc


def param_get(t: ToolNode, a) -> int:
    full, client = _client(t, a.node_name, a.wait)
    resp = t.call(client.get_parameters([a.parameter_name]), a.wait, f"get_parameters of {full}")
    if not resp.values or resp.values[0].type == 0:
        print("Parameter not set." if resp.values else "Parameter not set", file=sys.stderr)
        return 1
    pv = resp.values[0]
    label, attr = VALUE_LABELS[pv.type]
    value = getattr(pv, attr)
    if hasattr(value, "tolist"):
        value = value.tolist()
    elif isinstance(value, (list, tuple)) or type(value).__name__ == "array":
        value = list(value)
    print(value if a.hide_type else f"{label} {value}")
    return 0


def parse_parameter_text(text: str):
    """A ``param set`` VALUE as ros2cli reads it: YAML, '' for an empty text."""
    if not text.strip():
        return ""
    try:
        value = yaml.safe_load(text)
    except yaml.YAMLError:
        return text
    return text if value is None else value


def param_set(t: ToolNode, a) -> int:
    from rclpy.parameter import Parameter

    from flexarm_bringup.param_types import TYPE_KINDS, coerce_to_kind

    full, client = _client(t, a.node_name, a.wait)
    value = parse_parameter_text(a.value)
    desc = t.call(client.describe_parameters([a.parameter_name]), a.wait, f"describe_parameters of {full}")
    if desc.descriptors:
        value = coerce_to_kind(value, TYPE_KINDS.get(desc.descriptors[0].type))
    try:
        msg = Parameter(a.parameter_name, value=value).to_parameter_msg()
    except (TypeError, ValueError) as exc:
        raise ToolError(f"cannot send {a.value!r} as a parameter value: {exc}") from None
    resp = t.call(client.set_parameters([msg]), a.wait, f"set_parameters of {full}")
    result = resp.results[0]
    if result.successful:
        print("Set parameter successful" + (f": {result.reason}" if result.reason else ""))
        return 0
    print("Setting parameter failed" + (f": {result.reason}" if result.reason else ""), file=sys.stderr)
    return 1


def param_describe(t: ToolNode, a) -> int:
    full, client = _client(t, a.node_name, a.wait)
    resp = t.call(client.describe_parameters(a.parameter_names), a.wait, f"describe_parameters of {full}")
    for d in resp.descriptors:
        print("Parameter name:", d.name)
        print("  Type:", TYPE_STRINGS.get(d.type, str(d.type)))
        if d.description:
            print("  Description:", d.description)
        print("  Constraints:")
        if d.read_only:
            print("    Read only: true")
        ranges = list(d.floating_point_range) + list(d.integer_range)
        if ranges:
            print("    Min value:", ranges[0].from_value)
            print("    Max value:", ranges[0].to_value)
            if ranges[0].step:
                print("    Step:", ranges[0].step)
        if d.additional_constraints:
            print("    Additional constraints:", d.additional_constraints)
    return 0


# --------------------------------------------------------------------------- status


def collect_status(latest: dict, msg, now: float) -> None:
    """Keep the newest status of each (name, hardware_id) of a DiagnosticArray."""
    for st in msg.status:
        latest[(st.name, st.hardware_id)] = (st, now)


def status_table(latest: dict, now: float, verbose: bool = False) -> list[str]:
    rows = sorted(latest.items(), key=lambda kv: kv[0])
    width = max([len(k[0]) for k in latest] + [4])
    lines = [f"{'LEVEL':<6} {'NAME':<{width}} {'AGE':>6}  MESSAGE"]
    for (name, hw), (st, t) in rows:
        lines.append(f"{ins.level_name(st.level):<6} {name:<{width}} {now - t:5.1f}s  {st.message}")
        if verbose:
            if hw:
                lines.append(f"{'':<6} {'':<{width}}         hardware_id: {hw}")
            for kv in st.values:
                lines.append(f"{'':<6} {'':<{width}}         {kv.key}: {kv.value}")
    return lines


def status(t: ToolNode, a) -> int:
    from diagnostic_msgs.msg import DiagnosticArray

    from flexarm_node.topics import DIAGNOSTICS

    latest: dict = {}
    try:
        t.wait_for_topic(DIAGNOSTICS.name, a.wait)
        t.settle_publishers(DIAGNOSTICS.name, a.wait)
    except ToolError:
        print(f"no /diagnostics publisher within {a.wait:g} s", file=sys.stderr)
        return 1
    qos = subscriber_qos(t.node, DIAGNOSTICS.name, depth=100)
    t.node.create_subscription(
        DiagnosticArray, DIAGNOSTICS.name, lambda m: collect_status(latest, m, time.monotonic()), qos
    )
    t.spin_for(a.duration)
    if not latest:
        print(f"no /diagnostics message within {a.duration:g} s", file=sys.stderr)
        return 1
    for line in status_table(latest, time.monotonic(), a.verbose):
        print(line)
    levels = [ins.level_name(st.level) for st, _ in latest.values()]
    counts = {lv: levels.count(lv) for lv in ("OK", "WARN", "ERROR", "STALE") if lv in levels}
    print("summary: " + ", ".join(f"{n} {lv}" for lv, n in counts.items()))
    return 3 if ("ERROR" in levels or "STALE" in levels) else 0


# --------------------------------------------------------------------------- lifecycle


#: lifecycle_msgs/State ids of the primary states, as ros2 lifecycle get prints them.
STATE_IDS = {"unconfigured": 1, "inactive": 2, "active": 3, "finalized": 4}


def _lifecycle_nodes(t: ToolNode) -> list[str]:
    """Nodes that offer the lifecycle services (ros2 lifecycle nodes)."""
    out = []
    for name, ns in t.node.get_node_names_and_namespaces():
        full = ins.node_full_name(name, ns)
        try:
            services = t.node.get_service_names_and_types_by_node(name, ns)
        except Exception:  # the node left the graph meanwhile
            continue
        if any(n == f"{full}/change_state" and "lifecycle_msgs/srv/ChangeState" in ty for n, ty in services):
            out.append(full)
    return sorted(set(out))


def lifecycle_nodes(t: ToolNode, a) -> int:
    t.spin_for(a.spin_time)
    for name in _lifecycle_nodes(t):
        print(name)
    return 0


def _lifecycle(t: ToolNode, node_name: str, wait: float):
    """(full name, LifecycleClient): through flexarm_bringup.lifecycle, which asks for the state
    when a service's answer is lost (a server that has not matched our response reader yet)."""
    from flexarm_bringup.lifecycle import LifecycleClient

    full = t.wait_for_node(node_name, wait)
    return full, LifecycleClient(f"_flexarm_cli_lifecycle_{os.getpid()}")


def lifecycle_get(t: ToolNode, a) -> int:
    full, client = _lifecycle(t, a.node_name, a.wait)
    try:
        state = client.get_state(full, timeout=a.wait)
    finally:
        client.close()
    if state is None:
        raise ToolError(f"node {full} is not a managed (lifecycle) node, or did not answer within {a.wait:g} s")
    print(f"{state} [{STATE_IDS.get(state, '?')}]")
    return 0


def lifecycle_set(t: ToolNode, a) -> int:
    full, client = _lifecycle(t, a.node_name, a.wait)
    try:
        ok, what = client.change_state(full, a.transition, timeout=a.wait)
    finally:
        client.close()
    if not ok:
        raise ToolError(what)
    print("Transitioning successful")
    return 0


# --------------------------------------------------------------------------- parsers


def _common(p: argparse.ArgumentParser, spin: bool = False) -> None:
    p.add_argument(
        "--wait",
        type=float,
        default=DEFAULT_WAIT_S,
        metavar="S",
        help=f"seconds to wait for discovery of the topic or node (default {DEFAULT_WAIT_S:g})",
    )
    if spin:
        p.add_argument(
            "--spin-time",
            type=float,
            default=1.0,
            metavar="S",
            help="seconds of discovery before listing (default 1; no daemon here)",
        )


def _tool_parser(prog: str, description: str, metavar: str):
    """``flexarm <tool> VERB ...``: the parser and the subparsers that :func:`_verb` adds the verbs to."""
    ap = argparse.ArgumentParser(prog=prog, description=description)
    return ap, ap.add_subparsers(dest="verb", required=True, metavar=metavar)


@contextlib.contextmanager
def _verb(sub, name: str, fn: Callable, help: str, spin: bool = False) -> Iterator[argparse.ArgumentParser]:
    """A verb's parser: the ``with`` block adds the verb's own arguments, then the common options follow
    and ``fn`` is what it runs."""
    p = sub.add_parser(name, help=help)
    yield p
    _common(p, spin=spin)
    p.set_defaults(fn=fn)


def build_topic_parser() -> argparse.ArgumentParser:
    ap, sub = _tool_parser(
        "flexarm topic", "Topics of the running graph (ros2 topic on the pip install).", "{list,info,echo,hz}"
    )
    with _verb(sub, "list", topic_list, "names (and types) of the graph's topics", spin=True) as p:
        p.add_argument("-t", "--show-types", action="store_true", help="also the types")
        p.add_argument("-c", "--count-topics", action="store_true", help="only how many")
        p.add_argument("--include-hidden-topics", action="store_true")
    with _verb(sub, "info", topic_info, "type, publishers and subscribers of a topic") as p:
        p.add_argument("topic")
        p.add_argument("-v", "--verbose", action="store_true", help="every endpoint with node, GID and QoS")
    with _verb(sub, "echo", topic_echo, "print a topic's messages as YAML") as p:
        p.add_argument("topic")
        p.add_argument("type", nargs="?", help="message type (default: from the graph)")
        p.add_argument("--once", action="store_true", help="print one message and exit (1 if none in --timeout)")
        p.add_argument(
            "--timeout", type=float, default=None, metavar="S", help="stop after S seconds (with --once: default 10)"
        )
        p.add_argument("--field", help="only this field, e.g. position or header.stamp")
        p.add_argument("--no-arr", action="store_true", help="arrays as their type and length")
        p.add_argument("--no-str", action="store_true", help="strings as their length")
        p.add_argument(
            "-l",
            "--truncate-length",
            type=int,
            default=ins.DEFAULT_TRUNCATE_LENGTH,
            metavar="N",
            help=f"cut arrays and strings to N (default {ins.DEFAULT_TRUNCATE_LENGTH})",
        )
        p.add_argument("--full-length", "-f", action="store_true", help="do not cut arrays and strings")
        p.add_argument("--flow-style", action="store_true", help="YAML flow style")
        p.add_argument("--qos-reliability", choices=("reliable", "best_effort"))
        p.add_argument("--qos-durability", choices=("volatile", "transient_local"))
        p.add_argument("--qos-depth", type=int, default=5, metavar="N")
    with _verb(sub, "hz", topic_hz, "rate of a topic (ros2 topic hz statistics, every second)") as p:
        p.add_argument("topic")
        p.add_argument("type", nargs="?", help="message type (default: from the graph)")
        p.add_argument(
            "-w", "--window", type=int, default=10000, metavar="N", help="intervals in the statistics (default 10000)"
        )
        p.add_argument(
            "--duration",
            type=float,
            default=None,
            metavar="S",
            help="stop after S seconds and print the final figures (default: until Ctrl-C)",
        )
    return ap


def build_node_parser() -> argparse.ArgumentParser:
    ap, sub = _tool_parser("flexarm node", "Nodes of the running graph.", "{list}")
    with _verb(sub, "list", node_list, "full names of the graph's nodes", spin=True) as p:
        p.add_argument("-a", "--all", action="store_true", help="hidden nodes too")
        p.add_argument("-c", "--count-nodes", action="store_true", help="only how many")
    return ap


def build_param_parser() -> argparse.ArgumentParser:
    ap, sub = _tool_parser(
        "flexarm param",
        "Parameters of running nodes, through their rcl_interfaces services (ros2 param on the pip install).",
        "{list,get,set,describe}",
    )
    with _verb(sub, "list", param_list, "parameter names of one node or of every node", spin=True) as p:
        p.add_argument("node_name", nargs="?")
        p.add_argument("--param-prefixes", nargs="+", default=[])
        p.add_argument("--param-type", action="store_true", help="also each parameter's type")
        p.add_argument("--filter", metavar="REGEX", help="only names matching REGEX")
    with _verb(sub, "get", param_get, "a parameter's value") as p:
        p.add_argument("node_name")
        p.add_argument("parameter_name")
        p.add_argument("--hide-type", action="store_true", help="only the value")
    with _verb(sub, "set", param_set, "set a parameter (a number takes the declared type)") as p:
        p.add_argument("node_name")
        p.add_argument("parameter_name")
        p.add_argument("value", help="YAML: 1.5, 1000, true, text, [1, 2]")
    with _verb(sub, "describe", param_describe, "type, description and constraints of parameters") as p:
        p.add_argument("node_name")
        p.add_argument("parameter_names", nargs="+")
    return ap


def build_lifecycle_parser() -> argparse.ArgumentParser:
    from flexarm_bringup.lifecycle import TRANSITIONS

    ap, sub = _tool_parser(
        "flexarm lifecycle",
        "States of managed (lifecycle) nodes (ros2 lifecycle on the pip install): the drivers and the controller.",
        "{nodes,get,set}",
    )
    with _verb(sub, "nodes", lifecycle_nodes, "the graph's managed nodes", spin=True):
        pass  # no arguments of its own
    with _verb(sub, "get", lifecycle_get, "a node's current state") as p:
        p.add_argument("node_name")
    with _verb(sub, "set", lifecycle_set, "ask a node for a transition") as p:
        p.add_argument("node_name")
        p.add_argument("transition", choices=TRANSITIONS)
    return ap


def build_status_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="flexarm status",
        description="The latest /diagnostics status of "
        "every node (by status name), as a diagnostics monitor shows them. "
        "Exit 0: all OK or WARN; 3: some ERROR or STALE; 1: no diagnostics.",
    )
    ap.add_argument(
        "--duration",
        type=float,
        default=2.5,
        metavar="S",
        help="seconds to listen (default 2.5: the nodes report at 1 Hz)",
    )
    ap.add_argument("-v", "--verbose", action="store_true", help="also every key/value of each status")
    _common(ap)
    ap.set_defaults(fn=status)
    return ap


def _run(parser: argparse.ArgumentParser, argv: Sequence[str] | None, name: str) -> int:
    a = parser.parse_args(argv)
    if getattr(a, "fn", None) is topic_echo and a.once and a.timeout is None:
        a.timeout = 10.0
    for key in ("wait", "timeout", "duration", "spin_time"):
        v = getattr(a, key, None)
        if v is not None and not v >= 0:
            parser.error(f"--{key.replace('_', '-')} must be >= 0")
    try:
        with ToolNode() as t:
            return int(a.fn(t, a) or 0)
    except ToolError as exc:
        print(f"flexarm {name}: {exc}", file=sys.stderr)
        return 1
    except ins.TypeNotFound as exc:
        print(f"flexarm {name}: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 0


def topic_main(argv: Sequence[str] | None = None) -> int:
    return _run(build_topic_parser(), argv, "topic")


def node_main(argv: Sequence[str] | None = None) -> int:
    return _run(build_node_parser(), argv, "node")


def param_main(argv: Sequence[str] | None = None) -> int:
    return _run(build_param_parser(), argv, "param")


def lifecycle_main(argv: Sequence[str] | None = None) -> int:
    return _run(build_lifecycle_parser(), argv, "lifecycle")


def status_main(argv: Sequence[str] | None = None) -> int:
    return _run(build_status_parser(), argv, "status")
