"""The benchmarks' own node in the graph they measure (bench_realtime's probe, the soak's node):
an rclpy context of its own, and the /target_angle publisher that drives the moves."""

from __future__ import annotations

LEVELS = {0: "OK", 1: "WARN", 2: "ERROR", 3: "STALE"}


def diag_level(status) -> str:
    """OK / WARN / ERROR / STALE of a diagnostic_msgs/DiagnosticStatus (its level is a byte)."""
    level = status.level
    return LEVELS.get(level[0] if isinstance(level, (bytes, bytearray)) else int(level), "?")


def events_or_single_threaded():
    """rclpy's EventsExecutor, else (not in this rclpy) the SingleThreadedExecutor."""
    try:
        from rclpy.experimental import EventsExecutor

        return EventsExecutor
    except ImportError:
        from rclpy.executors import SingleThreadedExecutor

        return SingleThreadedExecutor


class ProbeNode:
    """``self.node`` in a context of its own on ROS domain ``domain``, spun by ``executor_cls``;
    ``pub_target`` publishes /target_angle (reliable, as the graph's subscribers take it)."""

    def __init__(self, name: str, domain: int, executor_cls):
        import rclpy
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
        from rclpy.signals import SignalHandlerOptions
        from std_msgs.msg import Float64

        self._Float64 = Float64
        self.context = rclpy.Context()
        # No rclpy signal handlers: SIGINT is the benchmark's (the soak ends early but still writes results).
        rclpy.init(context=self.context, domain_id=domain, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = executor_cls(context=self.context)
        self.executor.add_node(self.node)
        self.pub_target = self.node.create_publisher(
            Float64,
            "/target_angle",
            QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST),
        )

    def publish_target(self, theta_T: float) -> None:
        """θ_T [rad] on /target_angle."""
        self.pub_target.publish(self._Float64(data=float(theta_T)))

    def close(self) -> None:
        try:
            self.executor.shutdown(timeout_sec=1.0)
        except Exception:  # noqa: BLE001 - shutting down anyway
            pass
        self.node.destroy_node()
        self.context.try_shutdown()
