"""Replay node: publishes a bag's messages with their recorded timing.

    python -m flexarm_bag.replay_node --ros-args -p bag:=bags/run1 \
        -p rate:=2.0 -p loop:=true -p topics:=[/joint_states] -p start_offset:=5.0 -p clock:=true

Like ``ros2 bag play``: rate factor, loop, topic filter, start offset [s] and
/clock (rosgraph_msgs/Clock, bag time, every ``clock_period`` s of bag time)
for ``use_sim_time`` consumers. The bag's own /clock is not replayed when
``clock`` is true. Messages go out as the recorded CDR bytes (no decode).
Remap with the usual ``-r /joint_states:=/replay/joint_states``. Exits 0 at
the end of the bag (not with loop), on SIGINT/SIGTERM. Each topic is
published with the reliability and durability its publishers offered when it
was recorded (the bag's ``offered_qos_profiles``: a latched ``/e_stop`` stays
TRANSIENT_LOCAL), RELIABLE/VOLATILE where the bag has none, as ``ros2 bag play``.
"""

from __future__ import annotations

import sys
import threading

import rclpy
from rcl_interfaces.msg import ParameterDescriptor, ParameterType, SetParametersResult
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock

from flexarm_bag.bag_reader import BagError, bag_qos, bag_topics
from flexarm_bag.recorder_node import message_class
from flexarm_bag.replay import Player
from flexarm_node.run import run_until_stopped


def playback_qos(offered, default: QoSProfile) -> QoSProfile:
    """The publisher QoS for a recorded topic: ``default`` with the reliability and durability
    every recorded publisher offered (rosbag2's rule: only where they all agree)."""
    from rclpy.qos import DurabilityPolicy

    qos = QoSProfile(
        history=default.history, depth=default.depth, reliability=default.reliability, durability=default.durability
    )
    if offered:
        rel = {p.reliability.name for p in offered}
        dur = {p.durability.name for p in offered}
        if len(rel) == 1 and rel <= {"RELIABLE", "BEST_EFFORT"}:
            qos.reliability = ReliabilityPolicy[rel.pop()]
        if len(dur) == 1 and dur <= {"VOLATILE", "TRANSIENT_LOCAL"}:
            qos.durability = DurabilityPolicy[dur.pop()]
    return qos


class ReplayNode(Node):
    def __init__(self, **kwargs):
        super().__init__("replay", **kwargs)
        d = ParameterDescriptor
        self.declare_parameter("bag", "", d(description="Bag directory to play", read_only=True))
        self.declare_parameter("rate", 1.0, d(description="Playback rate factor (> 0)", read_only=True))
        self.declare_parameter("loop", False, d(description="Restart at the end", read_only=True))
        self.declare_parameter(
            "topics",
            [""],
            d(type=ParameterType.PARAMETER_STRING_ARRAY, read_only=True, description="Topics to play; [''] = all"),
        )
        self.declare_parameter(
            "start_offset", 0.0, d(description="Seconds into the bag to start from (>= 0)", read_only=True)
        )
        self.declare_parameter("clock", False, d(description="Publish /clock", read_only=True))
        self.declare_parameter(
            "clock_period", 0.01, d(description="Bag-time seconds between /clock messages", read_only=True)
        )
        self.declare_parameter(
            "wait_for_subscribers",
            0,
            d(
                description="Before playing, wait until every publisher has this many "
                "subscriptions (at most wait_timeout s)",
                read_only=True,
            ),
        )
        self.declare_parameter("wait_timeout", 10.0, d(description="[s]", read_only=True))
        self.declare_parameter("qos_depth", 1000, d(description="Publisher history depth", read_only=True))
        self.add_on_set_parameters_callback(
            lambda ps: SetParametersResult(successful=False, reason="replay parameters are fixed at start")
        )
        g = lambda n: self.get_parameter(n).value  # noqa: E731
        bag = g("bag")
        if not bag:
            raise ValueError("parameter 'bag' is required")
        for name, ok, why in (
            ("rate", g("rate") > 0, "> 0"),
            ("start_offset", g("start_offset") >= 0, ">= 0"),
            ("clock_period", 1e-4 <= g("clock_period") <= 10, "in [1e-4, 10] s"),
            ("wait_for_subscribers", g("wait_for_subscribers") >= 0, ">= 0"),
            ("qos_depth", g("qos_depth") >= 1, ">= 1"),
        ):
            if not ok:
                raise ValueError(f"parameter {name} must be {why}")
        topics = [t for t in g("topics") if t] or None
        available = bag_topics(bag)
        if topics:
            unknown = [t for t in topics if t not in available]
            if unknown:
                raise ValueError(f"topics not in bag {bag}: {unknown} (bag has {sorted(available)})")
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=g("qos_depth"), reliability=ReliabilityPolicy.RELIABLE)
        recorded = bag_qos(bag)
        exclude = {"/clock"} if g("clock") else set()
        self._pubs = {}
        for topic, msgtype in available.items():
            if (topics and topic not in topics) or topic in exclude:
                continue
            try:
                self._pubs[topic] = self.create_publisher(
                    message_class(msgtype), topic, playback_qos(recorded.get(topic), qos)
                )
            except (ImportError, AttributeError, ValueError) as exc:
                self.get_logger().warning(f"skipping {topic} [{msgtype}]: {exc}")
                exclude.add(topic)
        if not self._pubs:
            raise ValueError("nothing to play")
        self._clock_pub = self.create_publisher(Clock, "/clock", qos) if g("clock") else None
        self.stop_event = threading.Event()
        self.player = Player(
            bag,
            self._publish,
            clock=self._publish_clock if g("clock") else None,
            rate=g("rate"),
            loop=g("loop"),
            topics=topics,
            exclude=exclude,
            start_offset=g("start_offset"),
            clock_period=g("clock_period"),
            stop_event=self.stop_event,
        )
        self.finished = threading.Event()
        self.error = None
        self._thread = threading.Thread(target=self._play, daemon=True, name="replay")
        self.get_logger().info(
            f"playing {bag}: {sorted(self._pubs)} at rate {g('rate')}{' (loop)' if g('loop') else ''}"
        )

    def _publish(self, m):
        self._pubs[m.topic].publish(m.data)

    def _publish_clock(self, ns: int):
        c = Clock()
        c.clock.sec, c.clock.nanosec = divmod(int(ns), 1_000_000_000)
        self._clock_pub.publish(c)

    def start(self):
        self._thread.start()

    def _play(self):
        try:
            n = self.get_parameter("wait_for_subscribers").value
            if n:
                deadline = self.get_clock().now().nanoseconds + self.get_parameter("wait_timeout").value * 1e9
                while not self.stop_event.is_set() and any(p.get_subscription_count() < n for p in self._pubs.values()):
                    if self.get_clock().now().nanoseconds > deadline:
                        self.get_logger().warning("not all topics have subscribers; playing anyway")
                        break
                    self.stop_event.wait(0.05)
            st = self.player.run()
            self.get_logger().info(
                f"replay done: {st.published} messages, {st.loops} loops, "
                f"{st.late} late (max {st.max_lateness * 1e3:.2f} ms)"
            )
        except BaseException as exc:  # a broken bag ends the replay with a message
            self.error = exc
        finally:
            self.finished.set()


def _spin(node: ReplayNode, stop: threading.Event) -> int:
    node.start()
    executor = rclpy.executors.SingleThreadedExecutor()
    executor.add_node(node)
    while not stop.is_set() and not node.finished.is_set() and rclpy.ok():
        executor.spin_once(timeout_sec=0.05)
    if node.finished.is_set():
        # Let reliable DDS deliver the tail before the publishers go away.
        end = node.get_clock().now().nanoseconds + 500_000_000
        while not stop.is_set() and node.get_clock().now().nanoseconds < end:
            executor.spin_once(timeout_sec=0.05)
    if node.error is not None:
        print(f"replay: {node.error}", file=sys.stderr)
        return 1
    return 0


def _close(node: ReplayNode, rc: int) -> int:
    node.stop_event.set()
    node.finished.wait(5.0)
    node.destroy_node()
    return rc


def main(args=None):
    return run_until_stopped(
        ReplayNode, _spin, _close, args, refused=(ValueError, BagError), refusal_text=lambda exc: f"replay: {exc}"
    )


if __name__ == "__main__":
    sys.exit(main())
