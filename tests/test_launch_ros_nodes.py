"""`flexarm launch` with real rclpy nodes: the launched graph talks DDS in the chosen domain,
gets its --set parameters, and stops cleanly (rclpy nodes exit 0 on the launcher's SIGINT)."""

from __future__ import annotations

import re
import sys
import textwrap

TALKER = textwrap.dedent(r"""
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.node import Node
    from std_msgs.msg import Float64

    class Talker(Node):
        def __init__(self):
            super().__init__('talker')
            self.declare_parameter('value', 1.0)
            self.pub = self.create_publisher(Float64, 'launch_probe', 10)
            self.create_timer(0.05, self.tick)
            self.get_logger().info('talker up')

        def tick(self):
            self.pub.publish(Float64(data=self.get_parameter('value').value))

    def main():
        rclpy.init()
        node = Talker()
        try:
            rclpy.spin(node)
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        finally:
            node.destroy_node()
            rclpy.try_shutdown()

    main()
""")


def test_launched_ros_node_is_reachable_and_stops_cleanly(tmp_path, processes, ros_node, ros_domain_id):
    from std_msgs.msg import Float64

    (tmp_path / "talker.py").write_text(TALKER)
    (tmp_path / "g.yaml").write_text(
        textwrap.dedent(f"""
        description: one real rclpy node
        nodes:
          - name: talker_a
            command: ["{{python}}", "{tmp_path / "talker.py"}"]
            ros: true
            overrides: {{value: 2.0}}
    """)
    )
    launch = processes.start(
        [
            sys.executable,
            "-m",
            "flexarm_tools.cli",
            "launch",
            str(tmp_path / "g.yaml"),
            "--domain",
            str(ros_domain_id),
            "--set",
            "talker_a.value=3.5",
        ],
        name="launch",
    )
    launch.wait_for_line(r"\[talker_a\].*talker up", timeout=60)
    node = ros_node("launch_probe_listener")
    got = []
    node.create_subscription(Float64, "launch_probe", lambda m: got.append(m.data), 10)
    assert ros_node.spin_until(lambda: len(got) >= 3, timeout=60), launch.tail()
    assert got[-1] == 3.5  # --set wins over the graph's override
    names = []
    assert ros_node.spin_until(lambda: names.extend(node.get_node_names()) or "talker_a" in names, timeout=10)
    rc = launch.stop()  # SIGINT to the launcher's group ... it forwards SIGINT to the node's group
    out = launch.output()
    assert rc == 0, out
    assert re.search(r"talker_a +pid \d+: exit 0", out), out
    assert "graph stopped cleanly" in out
