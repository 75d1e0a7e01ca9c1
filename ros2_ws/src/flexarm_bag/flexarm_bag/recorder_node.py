"""Recorder node: records topics to a rosbag2 (mcap with zstd chunks by default, sqlite3 option).

    python -m flexarm_bag.recorder_node --ros-args --params-file config/recorder.yaml \
        -p output:=runs/bags/run1
    flexarm record [-o DIR] [--topics ...] ...   (flexarm_tools.bag_cli: options -> parameters)

The default output is ``runs/bags/flexarm_<UTC time>`` under the repository
(``$FLEXARM_ROOT``; git-ignored), else under the working directory. Each
topic is recorded with the QoS its publishers offer (taken from the graph at
its first message), as ``ros2 bag record`` does.

Subscriptions take raw CDR bytes (no deserialise/serialise round trip), stamp
them with the node clock (sim time under ``use_sim_time``) and hand them to
:class:`flexarm_bag.recorder_core.RecorderCore` (topic selection, loss
counting, status; its writer thread is :mod:`flexarm_bag.bag_writer`). Losses
are counted, never silent: ``dropped`` (writer queue full) and ``lost`` (gaps in a
single publisher's DDS sequence numbers, e.g. a subscription history overrun),
reported on /diagnostics (1 Hz, and at once when a count grows) and at exit.
SIGINT/SIGTERM close the bag cleanly; after SIGKILL the bag stays readable up
to the last flush (``flush_period``), see bag_writer.py.
"""

from __future__ import annotations

import dataclasses
import importlib
import sys
import threading
import time

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import ParameterDescriptor, ParameterType
from rclpy._rclpy_pybind11 import RCLError
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

from flexarm_bag.bag_reader import BagError
from flexarm_bag.recorder_core import INTERFACE_TOPICS, RecorderConfig, RecorderCore
from flexarm_node import topics
from flexarm_node.config_params import BoundConfig, ConfigError
from flexarm_node.node_support import subscribe_with_info
from flexarm_node.run import run_until_stopped

PARAMETER_CONFIGS = (RecorderConfig,)
_LEVELS = {"OK": DiagnosticStatus.OK, "WARN": DiagnosticStatus.WARN, "ERROR": DiagnosticStatus.ERROR}
_NOT_RECORDABLE = (BagError, ImportError, AttributeError, ValueError)


def message_class(msgtype: str):
    """'pkg/msg/Name' → the rclpy message class."""
    pkg, kind, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{pkg}.{kind}"), name)


class RecorderNode(Node):
    def __init__(self, **kwargs):
        super().__init__("recorder", **kwargs)
        self.declare_parameter(
            "topics",
            list(INTERFACE_TOPICS),
            ParameterDescriptor(
                type=ParameterType.PARAMETER_STRING_ARRAY,
                read_only=True,
                description="Topics to record; types of topics outside the interface table are "
                "taken from the graph once a publisher appears",
            ),
        )
        self.core = RecorderCore()
        self.params = BoundConfig(self, RecorderConfig(), on_change=self._on_change)
        self.core.configure(self._config(self.params.config))
        cfg = self.core.config
        self._subs = {}
        self._retype_pending: dict[str, type] = {}  # topic -> message class, subscribed at the next tick
        self._diag_pub = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS.name, 10)
        for topic, msgtype in self.core.interface_topics():
            self._subscribe(topic, msgtype)
        self._discovery_timer = self.create_timer(cfg.discovery_period, self._discover)
        self._diag_timer = self.create_timer(0.1, self._diag_tick)
        self.get_logger().info(
            f"recording {len(self.core.wanted)} topics to {self.core.bag_path} "
            f"({cfg.storage}, compression {self.core.compression})"
        )

    # -- parameters -------------------------------------------------------
    def _config(self, cfg: RecorderConfig) -> RecorderConfig:
        return dataclasses.replace(cfg, topics=tuple(self.get_parameter("topics").value))

    def _on_change(self, cfg: RecorderConfig) -> str | None:
        try:
            self.core.configure(self._config(cfg))
        except ConfigError as exc:
            return str(exc)
        return None

    # -- subscriptions ----------------------------------------------------
    def _publishers_of(self, topic: str):
        return self.get_publishers_info_by_topic(self.resolve_topic_name(topic))

    def _qos_for(self, topic: str) -> QoSProfile:
        mode = self.core.config.qos_reliability
        rel = ReliabilityPolicy.RELIABLE
        if mode == "best_effort":
            rel = ReliabilityPolicy.BEST_EFFORT
        elif mode == "auto":
            # As the publishers (a reliable subscription never matches a best-effort one). Not
            # the graph's best-effort reading of the 1 kHz streams (topics.reader_qos): a bag
            # must lose nothing: under load (bench_soak's start on sim_full) a best-effort reader
            # lost 522 messages in 2 minutes; a reliable one has the writers' history to recover.
            if any(i.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT for i in self._publishers_of(topic)):
                rel = ReliabilityPolicy.BEST_EFFORT
        return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=self.core.config.qos_depth, reliability=rel)

    def _subscribe(self, topic: str, msgtype: str) -> None:
        try:
            cls = message_class(msgtype)
            self.core.add_topic(topic, msgtype)
        except _NOT_RECORDABLE as exc:
            self.get_logger().error(f"not recording {topic}: {exc}")
            return
        self._subscribe_with(topic, cls)

    def _subscribe_with(self, topic: str, cls) -> None:
        def cb(data, info, topic=topic):
            self._on_message(topic, data, info)

        self._subs[topic] = subscribe_with_info(self, cls, topic, cb, self._qos_for(topic), raw=True)

    def _check_types(self) -> None:
        """Resubscribe a table topic whose publishers have another type (RecorderCore.check_type)."""
        for topic in self.core.unchecked():
            pubs = {i.topic_type for i in self._publishers_of(topic)}
            new = self.core.check_type(topic, pubs)
            if new is None:
                continue
            try:
                cls = message_class(new)
                self.core.retype(topic, new)
            except _NOT_RECORDABLE as exc:
                was = self.core.recorded_type(topic)
                self.get_logger().error(f"{topic}: publishers are {sorted(pubs)}, recorded as {was}: {exc}")
                continue
            self.destroy_subscription(self._subs.pop(topic))
            self.get_logger().warning(
                f"{topic}: its publishers' type is {new}, not the interface table's; recording it as {new}"
            )
            # Subscribed again at the next discovery tick: the EventsExecutor lets go of the
            # old subscription only once this callback has returned, and until then the topic
            # cannot take a subscription of another type.
            self._retype_pending[topic] = cls

    def _subscribe_retyped(self) -> None:
        for topic, cls in list(self._retype_pending.items()):
            try:
                self._subscribe_with(topic, cls)
            except RCLError as exc:
                self.get_logger().warning(f"{topic}: not subscribed again yet ({exc}); retrying")
                continue
            del self._retype_pending[topic]

    def _discover(self) -> None:
        self._subscribe_retyped()
        self._check_types()
        missing = self.core.missing()
        if not missing:
            if self.core.discovery_done(not self.core.unchecked() and not self._retype_pending):
                self._discovery_timer.cancel()
            return
        graph = dict(self.get_topic_names_and_types())
        for topic in missing:
            types = graph.get(self.resolve_topic_name(topic))
            if types:
                if len(types) > 1:
                    self.get_logger().warning(f"{topic} has several types {types}; using {types[0]}")
                self._subscribe(topic, types[0])

    def _take_qos(self, topic: str) -> None:
        try:
            self.core.set_qos(topic, [i.qos_profile for i in self._publishers_of(topic)])
        except Exception as exc:  # the bag is still good without it
            self.get_logger().warning(f"{topic}: publishers' QoS not recorded: {exc}")

    def _on_message(self, topic: str, data: bytes, info) -> None:
        if self.core.needs_qos(topic):
            self._take_qos(topic)
        seq = info.get("publication_sequence_number") if isinstance(info, dict) else None
        self.core.record(
            topic,
            self.get_clock().now().nanoseconds,
            data,
            seq,
            lambda: self.count_publishers(self.resolve_topic_name(topic)) == 1,
        )

    # -- diagnostics -------------------------------------------------------
    def _diag_tick(self) -> None:
        out = self.core.update(time.monotonic())
        if out.warning:
            self.get_logger().warning(out.warning)
        if not out.report:
            return
        s = self.core.status()
        st = DiagnosticStatus(name="flexarm recorder", hardware_id=s["bag"], level=_LEVELS[s["level"]])
        st.message = s["message"]
        st.values = [KeyValue(key=k, value=v) for k, v in s["values"].items()]
        msg = DiagnosticArray(status=[st])
        msg.header.stamp = self.get_clock().now().to_msg()
        self._diag_pub.publish(msg)

    def close(self) -> dict:
        """Close the bag; returns the final counts."""
        for topic in self._subs:
            if self.core.needs_qos(topic):  # no message: what the graph offers now, if anything
                self._take_qos(topic)
        return self.core.close()


def _spin(node: RecorderNode, stop: threading.Event) -> int:
    if node.core.config.executor == "events":
        from rclpy.experimental import EventsExecutor

        executor = EventsExecutor()
    else:
        executor = rclpy.executors.SingleThreadedExecutor()
    executor.add_node(node)
    while not stop.is_set() and rclpy.ok():
        executor.spin_once(timeout_sec=0.1)
        if node.core.error is not None:
            node.get_logger().fatal(f"bag writer failed: {node.core.error}")
            return 1
    if rclpy.ok():
        # Take what DDS already holds for us (a busy executor lags) before closing:
        # spin until 0.3 s pass without a message, at most drain_timeout.
        t_end = time.monotonic() + node.core.config.drain_timeout
        last_n, quiet_since = node.core.messages_received, time.monotonic()
        while time.monotonic() < t_end and time.monotonic() - quiet_since < 0.3:
            executor.spin_once(timeout_sec=0.05)
            if node.core.messages_received != last_n:
                last_n, quiet_since = node.core.messages_received, time.monotonic()
    return 0


def _refusal(exc: BaseException) -> str:
    return f"recorder: invalid parameter: {exc}" if isinstance(exc, ConfigError) else f"recorder: {exc}"


def _close(node: RecorderNode, rc: int) -> int:
    """Close the bag and say what it holds; 3 if anything was dropped or lost, 1 if closing failed."""
    try:
        tot = node.close()
        print(
            f"recorder: closed {node.core.bag_path}: {tot['written']} written, "
            f"{tot['dropped']} dropped, {tot['lost']} lost "
            f"({tot['before_subscription']} published before subscription); "
            f"compression {tot['compression']}, "
            f"{tot['compression_cpu_s']:.4f} s CPU compressing",
            file=sys.stderr,
        )
        if tot["dropped"] or tot["lost"]:
            rc = rc or 3
    except BagError as exc:
        print(f"recorder: {exc}", file=sys.stderr)
        rc = 1
    node.destroy_node()
    return rc


def main(args=None):
    # Own signal handling: the loop must exit and close the bag. ConfigError is a ValueError.
    return run_until_stopped(
        RecorderNode, _spin, _close, args, refused=(ValueError, BagError, ParameterException), refusal_text=_refusal
    )


if __name__ == "__main__":
    sys.exit(main())
