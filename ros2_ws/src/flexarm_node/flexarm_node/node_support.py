"""Helpers every flexarm node's main() and diagnostics share (rclpy, no node state).

* :func:`clean_stop`: rclpy 7.1 stop race. A SIGINT/SIGTERM that shuts the
  context down while the executor is inside ``take_message`` surfaces as a
  ``RuntimeError("Unable to convert call argument '0'")`` (or an RCLError)
  instead of ``ExternalShutdownException`` (seen in CI and in the demo at
  stop). Once the context is down, any such exception is a clean stop; while
  it is up, it is a real error and must propagate.
* :func:`foreign_publishers`: a publisher of the wrong type on one of a
  node's input topics never matches in DDS, so its messages silently never
  arrive. The graph still lists it: this names it, for /diagnostics.

* :func:`subscribe_with_info`: a subscription whose callback gets the message and its
  MessageInfo under every executor.
* :class:`LogThrottle`: throttling decided before the logger is called.
"""

from __future__ import annotations

import contextlib
import threading
import time
from typing import Mapping

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.subscription import Subscription

#: QoS of /e_stop for every publisher and subscriber: reliable, TRANSIENT_LOCAL, depth 1, so a
#: node that starts (or restarts) after the e-stop was pressed still sees it.
E_STOP_QOS = QoSProfile(
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    history=HistoryPolicy.KEEP_LAST,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)


def clean_stop(exc: BaseException, context=None) -> bool:
    """True if ``exc`` ends a node's spin as a normal stop (re-raise it otherwise).

    KeyboardInterrupt and ExternalShutdownException always are; any other
    exception only once the rclpy context (``context``, default: the global
    one) is shut down.
    """
    import rclpy

    if isinstance(exc, (KeyboardInterrupt, ExternalShutdownException)):
        return True
    if not isinstance(exc, Exception):
        return False  # SystemExit and friends: not ours to swallow
    import time

    def up() -> bool:
        try:
            return rclpy.ok(context=context) if context is not None else rclpy.ok()
        except Exception:  # noqa: BLE001 - a context torn down far enough to raise is down
            return False

    # rclpy's signal handling shuts the context down from a thread of its own: the spin can
    # fail on the half-torn-down context (take_message's "Unable to convert call argument")
    # a moment before ok() turns False. Give the shutdown that moment.
    deadline = time.monotonic() + 1.0
    while up():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.01)
    return True


def foreign_publishers(node, expected: Mapping[str, str]) -> list[str]:
    """Publishers on ``expected``'s topics whose type differs from the expected one.

    ``expected``: topic -> type name as the graph reports it (``std_msgs/msg/Float64``).
    Returns human-readable lines, e.g. ``"/target_angle: std_msgs/msg/String from
    /bad_node (expected std_msgs/msg/Float64; never delivered)"``; empty when all match.
    """
    out = []
    for topic, want in expected.items():
        try:
            infos = node.get_publishers_info_by_topic(topic)
        except Exception:  # noqa: BLE001 - graph query during shutdown
            return out
        for info in infos:
            if info.topic_type != want:
                known = info.node_name and not info.node_name.startswith("_NODE_NAME_UNKNOWN_")
                who = f"{info.node_namespace.rstrip('/')}/{info.node_name}" if known else "a node not discovered yet"
                out.append(f"{topic}: {info.topic_type} from {who} (expected {want}; never delivered)")
    return sorted(set(out))


def changed_foreign_publishers(node, expected: Mapping[str, str], previous: list[str]) -> list[str] | None:
    """:func:`foreign_publishers`, logged once per change: the new list when it
    differs from ``previous`` (each line logged as an error), else None."""
    found = foreign_publishers(node, expected)
    if found == previous:
        return None
    for line in found:
        node.get_logger().error(f"publisher of the wrong type on an input topic: {line}")
    return found


def publisher_sources(
    node, topic: str, allowed: "tuple[str, ...] | list[str]", type_name: str | None = None
) -> tuple[int, list[str]]:
    """(publishers of ``topic`` from an allowed node, lines naming every other publisher).

    ``allowed``: node names (without namespace) whose publisher on the topic is the
    one expected source.  Node names are not authenticated on a DDS without security
    (docs/rig.md): this catches a second publisher, not a determined impostor.
    """
    try:
        infos = node.get_publishers_info_by_topic(topic)
    except Exception:  # noqa: BLE001 - graph query during shutdown
        return 0, []
    ok, other = 0, []
    for info in infos:
        if type_name is not None and info.topic_type != type_name:
            continue  # never delivered: foreign_publishers names it
        known = info.node_name and not info.node_name.startswith("_NODE_NAME_UNKNOWN_")
        who = f"{info.node_namespace.rstrip('/')}/{info.node_name}" if known else "a node not discovered yet"
        if known and info.node_name in allowed:
            ok += 1
            if ok > 1:
                other.append(f"{topic}: a second publisher from {who} ({info.topic_type})")
        else:
            other.append(f"{topic}: {info.topic_type} from {who} (allowed: {', '.join(allowed)})")
    return ok, sorted(set(other))


class SourceWatch:
    """Graph side of the single-source rule for a node's input topics.

    ``sources``: topic -> allowed node names.  :meth:`refresh` (a timer, a few Hz)
    re-reads the graph; :meth:`may_lock` says whether exactly one allowed publisher,
    and no other, is on the topic; :attr:`foreign` names the others (logged once per
    change as errors, and for /diagnostics).

    A publisher whose node has no name yet (its endpoint discovered before the ROS graph
    information, the normal order at every start) counts as a second source at once (no lock,
    its messages ignored) but is logged only once it stays unnamed for ``unnamed_grace_s``: at
    start-up the expected source is such a publisher for a fraction of a second, and an ERROR
    line for it at every start would be a false alarm.
    """

    UNNAMED = "a node not discovered yet"

    def __init__(
        self,
        node,
        sources: Mapping[str, "tuple[str, ...] | list[str]"],
        types: Mapping[str, str] | None = None,
        unnamed_grace_s: float = 2.0,
        consequence: str = "its messages are ignored",
    ):
        self.node = node
        self.consequence = consequence  # what the node does about one, for the console line
        self.sources = {t: tuple(a) for t, a in sources.items()}
        self.types = dict(types or {})
        self._single = {t: False for t in self.sources}
        self.foreign: list[str] = []
        self.changed = False
        self.unnamed_grace_s = float(unnamed_grace_s)
        self._unnamed_since: dict[str, float] = {}
        self._said: set[str] = set()  # the lines logged as second sources (and not gone since)

    def refresh(self) -> bool:
        """Re-read the graph; True when the list of foreign publishers changed."""
        found = []
        for topic, allowed in self.sources.items():
            ok, other = publisher_sources(self.node, topic, allowed, self.types.get(topic))
            self._single[topic] = ok == 1 and not other
            found += other
        found = sorted(set(found))
        now = time.monotonic()
        self._unnamed_since = {line: self._unnamed_since.get(line, now) for line in found if self.UNNAMED in line}
        said = {line for line in found if line not in self._unnamed_since or self._said_unnamed(line, now)}
        changed = found != self.foreign
        for line in sorted(said - self._said):
            self.node.get_logger().error(f"second source on an input topic ({self.consequence}): {line}")
        for line in sorted(self._said - set(found)):
            self.node.get_logger().info(f"second source gone: {line}")
        self._said = said
        self.foreign = found
        return changed

    def _said_unnamed(self, line: str, now: float) -> bool:
        return now - self._unnamed_since[line] >= self.unnamed_grace_s

    def may_lock(self, topic: str) -> bool:
        return self._single.get(topic, False)

    @property
    def confirmed(self) -> list[str]:
        """The other publishers that were said on the console: named ones, and unnamed ones that
        stayed so for ``unnamed_grace_s`` (not yet the expected source at a start)."""
        return sorted(self._said)

    def present(self, topic: str) -> bool:
        """True if a publisher other than the one allowed is on ``topic``."""
        return any(line.startswith(topic + ":") for line in self.foreign)

    def unallowed(self, topic: str) -> bool:
        """True if a publisher from a node not in the allowed list is on ``topic`` (a second
        publisher from an allowed node, configured on purpose, does not count)."""
        return any(line.startswith(topic + ":") and "a second publisher from" not in line for line in self.foreign)


def subscribe_with_info(node, msg_type, topic: str, callback, qos, **kwargs):
    """``node.create_subscription`` for a ``callback(msg, info)`` that works under every executor.

    rclpy 7.1's SingleThreadedExecutor calls such a callback with two arguments, its
    EventsExecutor with one ``(msg, info)`` tuple (a two-argument callback there ends the
    spin with "SystemError: null argument to internal routine"). The trampoline takes
    either; ``info`` is the dict with ``publication_sequence_number``, the source checks'
    and the recorder's gap count's input."""

    def deliver(*args):
        msg, info = args if len(args) == 2 else args[0]
        return callback(msg, info)

    sub = node.create_subscription(msg_type, topic, deliver, qos, **kwargs)
    # ``deliver`` binds one argument, so rclpy typed it MessageOnly: ask for the info.
    sub._callback_type = Subscription.CallbackType.WithMessageInfo
    return sub


class LogThrottle:
    """At most one line per ``period`` seconds per key, decided before the logger is called.

    rclpy's own ``throttle_duration_sec`` finds its caller with ``inspect`` on every call, about
    half a millisecond: on a per-message path (a refused 1 kHz stream, frames read late) that
    is half a core, and a node that falls behind falls further."""

    def __init__(self, period: float = 1.0):
        self.period = float(period)
        self._last: dict[str, float] = {}

    def __call__(self, key: str = "") -> bool:
        """True if a line for ``key`` may go out now (and counts it as said)."""
        now = time.monotonic()
        last = self._last.get(key)
        if last is not None and now - last < self.period:
            return False
        self._last[key] = now
        return True


class PolledSubscription:
    """A subscription read on its owner's schedule, as rclcpp's ``Subscription::take``: the
    executor never wakes for its messages; ``take_all()`` returns those that arrived since
    the last call (at most ``depth``, oldest first).

    For a slow node on fast topics (the 10 Hz planner on 1 kHz /joint_states): one wake per
    tick instead of one per message. The subscription lives on a helper node of the same
    context (``<owner>_inputs``) that is never added to an executor, so it is on the graph
    as a subscriber like any other.
    """

    def __init__(self, owner, msg_type, topic: str, qos):
        if not hasattr(owner, "_polled_inputs_node"):
            owner._polled_inputs_node = rclpy.create_node(
                f"{owner.get_name()}_inputs",
                namespace=owner.get_namespace(),
                context=owner.context,
                start_parameter_services=False,
                enable_rosout=False,
            )
        self.node = owner._polled_inputs_node
        self.topic = topic
        self._sub = self.node.create_subscription(msg_type, topic, lambda _msg: None, qos)

    def take_all(self) -> list:
        out = []
        sub = self._sub
        with sub.handle:
            while True:
                taken = sub.handle.take_message(sub.msg_type, sub.raw)
                if taken is None:
                    return out
                out.append(taken[0])

    @staticmethod
    def destroy(owner) -> None:
        node = getattr(owner, "_polled_inputs_node", None)
        if node is not None:
            owner._polled_inputs_node = None
            node.destroy_node()


class PeriodicThread:
    """``fn()`` every ``period`` wall seconds on a thread of its own, for a node's fast checks
    (the valve's watchdog, the sensors' staleness): as an rclpy timer, each call would cost a
    whole executor wake (about 0.5 ms of CPU in rclpy 7.1), a quarter of a core at 500 Hz.

    ``lock``: held around each call, the node's lock for whatever ``fn`` decides. A late call
    is not repeated to catch up. An exception while the node's context is up is logged
    (throttled) and the checks go on; once it is down, the thread ends.
    """

    def __init__(self, node, period: float, fn, name: str, lock=None):
        self.node, self.period, self.fn, self.lock = node, float(period), fn, lock
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout=1.0)

    def _run(self) -> None:
        next_t = time.monotonic()
        while not self._stop.wait(max(0.0, next_t - time.monotonic())):
            next_t = max(next_t + self.period, time.monotonic())
            if not self.node.context.ok():
                return
            try:
                with self.lock if self.lock is not None else contextlib.nullcontext():
                    self.fn()
            except Exception as exc:  # noqa: BLE001 - the context going down at the process's end
                if self._stop.is_set() or not self.node.context.ok():
                    return
                self.node.get_logger().error(f"{self._thread.name} failed: {exc!r}", throttle_duration_sec=1.0)
