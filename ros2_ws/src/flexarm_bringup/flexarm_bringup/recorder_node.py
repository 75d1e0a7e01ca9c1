"""Recorder node: records topics to a rosbag2 (mcap with zstd chunks by default, sqlite3 option).

    python -m flexarm_bringup.recorder_node --ros-args --params-file config/recorder.yaml \
        -p output:=runs/bags/run1
    flexarm record [-o DIR] [--topics ...] ...   (flexarm_bringup.bag_cli: options -> parameters)

The default output is ``runs/bags/flexarm_<UTC time>`` under the repository
(``$FLEXARM_ROOT``; git-ignored), else under the working directory. Each
topic is recorded with the QoS its publishers offer (taken from the graph at
its first message), as ``ros2 bag record`` does.

Subscriptions take raw CDR bytes (no deserialise/serialise round trip), stamp
them with the node clock (sim time under ``use_sim_time``) and hand them to
:class:`flexarm_bringup.recorder.BagRecorder`'s writer thread. Losses are
counted, never silent: ``dropped`` (writer queue full) and ``lost`` (gaps in a
single publisher's DDS sequence numbers, e.g. a subscription history overrun),
reported on /diagnostics (1 Hz, and at once when a count grows) and at exit.
SIGINT/SIGTERM close the bag cleanly; after SIGKILL the bag stays readable up
to the last flush (``flush_period``), see recorder.py.
"""

from __future__ import annotations

import importlib
import signal
import sys
import threading
import time
from datetime import datetime, timezone
from pathlib import Path

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import ParameterDescriptor, ParameterType, SetParametersResult
from rclpy._rclpy_pybind11 import RCLError
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

from flexarm_bringup.recorder import COMPRESSIONS, INTERFACE_TOPICS, STORAGES, BagError, BagRecorder
from flexarm_node import topics
from flexarm_node.node_support import clean_stop, subscribe_with_info

# Parameters fixed once the bag is open (changing them needs a new bag).
_STATIC = ("topics", "output", "storage", "compression", "queue_size", "qos_depth", "qos_reliability", "executor")


def default_output(now: datetime | None = None) -> Path:
    """runs/bags/flexarm_<UTC time> under the repository root if there is one, else the cwd."""
    from flexarm_bringup.launcher import repo_root

    stamp = (now or datetime.now(timezone.utc)).strftime("%Y%m%d_%H%M%S")
    root = repo_root()
    return (root if root is not None else Path.cwd()) / "runs" / "bags" / f"flexarm_{stamp}"


def message_class(msgtype: str):
    """'pkg/msg/Name' → the rclpy message class."""
    pkg, kind, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{pkg}.{kind}"), name)


def _validate(name: str, value) -> str | None:
    """Reason a parameter value is invalid, or None."""
    if name == "storage" and value not in STORAGES:
        return f"storage must be one of {sorted(STORAGES)}"
    if name == "compression" and value not in ("auto", *COMPRESSIONS):
        return f"compression must be auto, {' or '.join(COMPRESSIONS)}"
    if name in ("queue_size", "qos_depth") and not (isinstance(value, int) and value >= 1):
        return f"{name} must be an integer >= 1"
    if name in ("flush_period", "diagnostics_period", "discovery_period", "drain_timeout") and not (
        isinstance(value, float) and 0.01 <= value <= 60.0
    ):
        return f"{name} must be in [0.01, 60] s"
    if name == "qos_reliability" and value not in ("auto", "reliable", "best_effort"):
        return "qos_reliability must be auto, reliable or best_effort"
    if name == "executor" and value not in ("events", "single_threaded"):
        return "executor must be events or single_threaded"
    if name == "topics":
        if not value or any(not t.startswith("/") for t in value):
            return "topics must be a non-empty list of absolute topic names"
    return None


class RecorderNode(Node):
    def __init__(self, **kwargs):
        super().__init__("recorder", **kwargs)
        d = ParameterDescriptor
        self.declare_parameter(
            "topics",
            list(INTERFACE_TOPICS),
            d(
                type=ParameterType.PARAMETER_STRING_ARRAY,
                read_only=True,
                description="Topics to record; types of topics outside the interface table are "
                "taken from the graph once a publisher appears",
            ),
        )
        self.declare_parameter(
            "output",
            "",
            d(
                description="Bag directory to create (must not exist); '' = runs/bags/flexarm_<UTC time> "
                "under the repository (else the working directory)",
                read_only=True,
            ),
        )
        self.declare_parameter("storage", "mcap", d(description="mcap or sqlite3", read_only=True))
        self.declare_parameter(
            "compression",
            "auto",
            d(
                description="mcap chunk compression: auto (zstd for mcap, none for sqlite3), zstd or none",
                read_only=True,
            ),
        )
        self.declare_parameter(
            "queue_size",
            200000,
            d(description="Writer queue length [messages]; a full queue counts drops", read_only=True),
        )
        self.declare_parameter(
            "flush_period", 0.5, d(description="Seconds between flushes to disk (bound on data lost to a crash)")
        )
        self.declare_parameter(
            "qos_depth", 10000, d(description="Subscription history depth [messages]", read_only=True)
        )
        self.declare_parameter(
            "qos_reliability",
            "auto",
            d(
                description="auto (best_effort for the 1 kHz streams and if a publisher is), reliable or best_effort",
                read_only=True,
            ),
        )
        self.declare_parameter("diagnostics_period", 1.0, d(description="[s]"))
        self.declare_parameter(
            "discovery_period", 0.5, d(description="[s] between graph checks for topics not yet subscribed")
        )
        self.declare_parameter(
            "drain_timeout",
            3.0,
            d(
                description="[s] at most, after SIGINT/SIGTERM, to take messages DDS already "
                "delivered before closing the bag"
            ),
        )
        self.declare_parameter(
            "executor",
            "events",
            d(
                description="events (rclpy.experimental.EventsExecutor: a fraction of the CPU "
                "per message) or single_threaded",
                read_only=True,
            ),
        )
        for name in (
            "storage",
            "compression",
            "queue_size",
            "flush_period",
            "qos_depth",
            "qos_reliability",
            "diagnostics_period",
            "discovery_period",
            "drain_timeout",
            "executor",
            "topics",
        ):
            err = _validate(name, self.get_parameter(name).value)
            if err:
                raise ValueError(f"recorder: invalid parameter {name}: {err}")
        self.add_on_set_parameters_callback(self._on_set_parameters)

        out = self.get_parameter("output").value
        self.bag_path = Path(out).resolve() if out else default_output()
        compression = self.get_parameter("compression").value
        self.recorder = BagRecorder(
            self.bag_path,
            storage=self.get_parameter("storage").value,
            queue_size=self.get_parameter("queue_size").value,
            flush_period=self.get_parameter("flush_period").value,
            compression=None if compression == "auto" else compression,
        )
        self._qos_taken: set[str] = set()
        self._retyped: set[str] = set()
        self._retype_pending: dict[str, type] = {}  # topic -> message class, subscribed at the next tick
        # Checks of the subscribed topics' publisher types go on until every topic has a
        # publisher, or for this many discovery periods (60 s at the default 0.5 s) after the rest.
        self._type_checks = 120
        self._wanted = list(dict.fromkeys(self.get_parameter("topics").value))
        self._subs = {}
        self.received = 0
        self.lost: dict[str, int] = {}
        self.before_subscription: dict[str, int] = {}
        self._last_seq: dict[str, int] = {}
        self._reported = (0, 0)
        self._last_diag = 0.0
        self._diag_pub = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS.name, 10)
        self._subscribe_known()
        self._discovery_timer = self.create_timer(self.get_parameter("discovery_period").value, self._discover)
        self._diag_timer = self.create_timer(0.1, self._diag_tick)
        self.get_logger().info(
            f"recording {len(self._wanted)} topics to {self.bag_path} "
            f"({self.get_parameter('storage').value}, compression "
            f"{self.recorder.compression})"
        )

    # -- parameters -------------------------------------------------------
    def _on_set_parameters(self, params):
        for p in params:
            if p.name in _STATIC:
                return SetParametersResult(successful=False, reason=f"{p.name} is fixed while a bag is open")
            err = _validate(p.name, p.value)
            if err:
                return SetParametersResult(successful=False, reason=err)
            if p.name == "flush_period":
                self.recorder.flush_period = float(p.value)
        return SetParametersResult(successful=True)

    # -- subscriptions ----------------------------------------------------
    def _qos_for(self, topic: str) -> QoSProfile:
        mode = self.get_parameter("qos_reliability").value
        rel = ReliabilityPolicy.RELIABLE
        if mode == "best_effort":
            rel = ReliabilityPolicy.BEST_EFFORT
        elif mode == "auto":
            # As the publishers (a reliable subscription never matches a best-effort one). Not
            # the graph's best-effort reading of the 1 kHz streams (topics.reader_qos): a bag
            # must lose nothing: under load (bench_soak's start on sim_full) a best-effort reader
            # lost 522 messages in 2 minutes; a reliable one has the writers' history to recover.
            if any(
                i.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT
                for i in self.get_publishers_info_by_topic(self.resolve_topic_name(topic))
            ):
                rel = ReliabilityPolicy.BEST_EFFORT
        return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=self.get_parameter("qos_depth").value, reliability=rel)

    def _subscribe(self, topic: str, msgtype: str) -> None:
        try:
            cls = message_class(msgtype)
            self.recorder.add_topic(topic, msgtype)
        except (BagError, ImportError, AttributeError, ValueError) as exc:
            self.get_logger().error(f"not recording {topic}: {exc}")
            self._wanted.remove(topic)
            return
        self._subscribe_with(topic, cls)

    def _subscribe_with(self, topic: str, cls) -> None:
        self.lost[topic] = 0

        def cb(data, info, topic=topic):
            self._on_message(topic, data, info)

        self._subs[topic] = subscribe_with_info(self, cls, topic, cb, self._qos_for(topic), raw=True)

    def _subscribe_known(self) -> None:
        for topic in list(self._wanted):
            if topic not in self._subs and topic in INTERFACE_TOPICS:
                self._subscribe(topic, INTERFACE_TOPICS[topic])

    def _check_types(self) -> bool:
        """A topic subscribed with the interface table's type before any publisher existed whose
        publishers all have another type (the table is out of date): resubscribe with theirs, as
        long as nothing was recorded for it (else say so: the bag cannot hold both). Our own
        subscription is on the graph too, so the publishers' types are what counts. Returns True
        once every subscribed topic has a publisher (nothing left to check)."""
        settled = True
        for topic in list(self._subs):
            if topic in self._retyped:
                continue
            pubs = {i.topic_type for i in self.get_publishers_info_by_topic(self.resolve_topic_name(topic))}
            if not pubs:
                settled = False
                continue
            if self.recorder.stats[topic].msgtype in pubs:
                self._retyped.add(topic)  # checked: the table's type is the graph's
                continue
            self._retyped.add(topic)
            new = sorted(pubs)[0]
            try:
                cls = message_class(new)
                self.recorder.retype(topic, new)
            except (BagError, ImportError, AttributeError, ValueError) as exc:
                self.get_logger().error(
                    f"{topic}: publishers are {sorted(pubs)}, recorded as {self.recorder.stats[topic].msgtype}: {exc}"
                )
                continue
            self.destroy_subscription(self._subs.pop(topic))
            self.get_logger().warning(
                f"{topic}: its publishers' type is {new}, not the interface table's; recording it as {new}"
            )
            # Subscribed again at the next discovery tick: the EventsExecutor lets go of the
            # old subscription only once this callback has returned, and until then the topic
            # cannot take a subscription of another type.
            self._retype_pending[topic] = cls
        return settled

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
        settled = self._check_types() and not self._retype_pending
        graph = dict(self.get_topic_names_and_types())
        missing = [t for t in self._wanted if t not in self._subs and t not in self._retype_pending]
        if not missing:
            self._type_checks -= 1
            if settled or self._type_checks <= 0:
                self._discovery_timer.cancel()
            return
        for topic in missing:
            types = graph.get(self.resolve_topic_name(topic))
            if types:
                if len(types) > 1:
                    self.get_logger().warning(f"{topic} has several types {types}; using {types[0]}")
                self._subscribe(topic, types[0])

    def _take_qos(self, topic: str) -> None:
        """Record the QoS the topic's publishers offer (once, before its first message)."""
        self._qos_taken.add(topic)
        try:
            self.recorder.set_qos(
                topic, [i.qos_profile for i in self.get_publishers_info_by_topic(self.resolve_topic_name(topic))]
            )
        except Exception as exc:  # the bag is still good without it
            self.get_logger().warning(f"{topic}: publishers' QoS not recorded: {exc}")

    def _on_message(self, topic: str, data: bytes, info) -> None:
        self.received += 1
        if topic not in self._qos_taken:
            self._take_qos(topic)
        self.recorder.put(topic, self.get_clock().now().nanoseconds, data)
        # Sequence gaps are only meaningful with one publisher (numbers are per writer).
        seq = info.get("publication_sequence_number") if isinstance(info, dict) else None
        if seq is None:
            return
        last = self._last_seq.get(topic)
        if last is None:
            if seq > 1 and self.count_publishers(self.resolve_topic_name(topic)) == 1:
                # published before we matched: not a loss, but worth knowing
                self.before_subscription[topic] = seq - 1
        elif seq > last + 1 and self.count_publishers(self.resolve_topic_name(topic)) == 1:
            self.lost[topic] += seq - last - 1
        self._last_seq[topic] = seq

    # -- diagnostics -------------------------------------------------------
    def _status(self) -> DiagnosticStatus:
        tot = self.recorder.totals()
        lost = sum(self.lost.values())
        st = DiagnosticStatus(name="flexarm recorder", hardware_id=str(self.bag_path))
        if self.recorder.error is not None:
            st.level, st.message = DiagnosticStatus.ERROR, f"writer failed: {self.recorder.error}"
        elif tot["dropped"] or lost:
            st.level = DiagnosticStatus.WARN
            st.message = f"{tot['dropped']} dropped, {lost} lost"
        else:
            st.level, st.message = DiagnosticStatus.OK, f"{tot['written']} messages written"
        vals = [KeyValue(key=k, value=str(v)) for k, v in tot.items()]
        vals.append(KeyValue(key="compression", value=self.recorder.compression))
        vals.append(KeyValue(key="compression_cpu_s", value=f"{self.recorder.compression_cpu_s:.4f}"))
        vals.append(KeyValue(key="lost", value=str(lost)))
        vals.append(KeyValue(key="published before subscription", value=str(sum(self.before_subscription.values()))))
        for topic, s in self.recorder.stats.items():
            vals.append(
                KeyValue(
                    key=f"{topic} received/written/dropped/lost",
                    value=f"{s.received}/{s.written}/{s.dropped}/{self.lost.get(topic, 0)}",
                )
            )
        missing = [t for t in self._wanted if t not in self._subs and t not in self._retype_pending]
        if missing:
            vals.append(KeyValue(key="waiting for publishers", value=" ".join(missing)))
        st.values = vals
        return st

    def _diag_tick(self) -> None:
        now = time.monotonic()
        counts = (self.recorder.totals()["dropped"], sum(self.lost.values()))
        grew = counts != self._reported or self.recorder.error is not None
        if grew or now - self._last_diag >= self.get_parameter("diagnostics_period").value:
            if counts != self._reported:
                self.get_logger().warning(f"recorder: {counts[0]} dropped, {counts[1]} lost so far")
            self._reported = counts
            self._last_diag = now
            msg = DiagnosticArray(status=[self._status()])
            msg.header.stamp = self.get_clock().now().to_msg()
            self._diag_pub.publish(msg)

    def close(self) -> dict:
        """Close the bag; returns the final counts."""
        for topic in self._subs:
            if topic not in self._qos_taken:  # no message: what the graph offers now, if anything
                self._take_qos(topic)
        self.recorder.close()
        tot = self.recorder.totals()
        tot["lost"] = sum(self.lost.values())
        tot["before_subscription"] = sum(self.before_subscription.values())
        return tot


def main(args=None):
    # Our own SIGINT/SIGTERM handling: the loop below must exit and close the bag
    # (EventsExecutor ignores rclpy's SIGTERM handling).
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    node = None
    rc = 0
    try:
        node = RecorderNode()
        if node.get_parameter("executor").value == "events":
            from rclpy.experimental import EventsExecutor

            executor = EventsExecutor()
        else:
            executor = rclpy.executors.SingleThreadedExecutor()
        executor.add_node(node)
        while not stop.is_set() and rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
            if node.recorder.error is not None:
                node.get_logger().fatal(f"bag writer failed: {node.recorder.error}")
                rc = 1
                break
        if rc == 0 and rclpy.ok():
            # Take what DDS already holds for us (a busy executor lags) before closing:
            # spin until 0.3 s pass without a message, at most drain_timeout.
            t_end = time.monotonic() + node.get_parameter("drain_timeout").value
            last_n, quiet_since = node.received, time.monotonic()
            while time.monotonic() < t_end and time.monotonic() - quiet_since < 0.3:
                executor.spin_once(timeout_sec=0.05)
                if node.received != last_n:
                    last_n, quiet_since = node.received, time.monotonic()
    except (ValueError, BagError) as exc:
        print(f"recorder: {exc}", file=sys.stderr)
        rc = 2
    except BaseException as exc:
        # rclpy 7.1 stop race once the context is down: a clean stop (flexarm_node.node_support).
        if not clean_stop(exc):
            raise
    finally:
        if node is not None:
            try:
                tot = node.close()
                print(
                    f"recorder: closed {node.bag_path}: {tot['written']} written, "
                    f"{tot['dropped']} dropped, {tot['lost']} lost "
                    f"({tot['before_subscription']} published before subscription); "
                    f"compression {node.recorder.compression}, "
                    f"{node.recorder.compression_cpu_s:.4f} s CPU compressing",
                    file=sys.stderr,
                )
                if tot["dropped"] or tot["lost"]:
                    rc = rc or 3
            except BagError as exc:
                print(f"recorder: {exc}", file=sys.stderr)
                rc = 1
            node.destroy_node()
        rclpy.try_shutdown()
    return rc


if __name__ == "__main__":
    sys.exit(main())
