"""The shared fixtures of tests/conftest.py work as documented (others' integration tests rely on them)."""

from __future__ import annotations

import os
import signal
import sys
import time

from conftest import ProcessGroup

PUBLISHER = r"""
import sys, rclpy
from std_msgs.msg import Float64
rclpy.init(args=sys.argv)
node = rclpy.create_node('fixture_pub')
pub = node.create_publisher(Float64, 'fixture_topic', 10)
node.create_timer(0.05, lambda: pub.publish(Float64(data=4.25)))
print('publishing', flush=True)
try:
    rclpy.spin(node)
except KeyboardInterrupt:
    pass
finally:
    node.destroy_node()
    rclpy.try_shutdown()
"""


def test_process_and_in_test_node_share_the_session_domain(processes, ros_node, ros_env, ros_domain_id):
    from std_msgs.msg import Float64

    assert ros_env["ROS_DOMAIN_ID"] == str(ros_domain_id) and 100 <= ros_domain_id <= 200
    pub = processes.start([sys.executable, "-c", PUBLISHER], name="fixture_pub")
    pub.wait_for_line("publishing", timeout=60)
    node = ros_node("fixture_probe")
    got = []
    node.create_subscription(Float64, "fixture_topic", lambda m: got.append(m.data), 10)
    assert ros_node.spin_until(lambda: len(got) >= 3, timeout=60), pub.tail()
    assert got[0] == 4.25


def test_start_module_builds_ros_args_and_stop_kills_the_group(tmp_path, ros_env):
    (tmp_path / "argv_probe.py").write_text(
        "import signal, subprocess, sys, time\n"
        "signal.signal(signal.SIGINT, signal.SIG_IGN)\n"
        "child = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(60)'])\n"
        "print('argv', sys.argv[1:], 'child', child.pid, flush=True)\n"
        "time.sleep(60)\n"
    )
    group = ProcessGroup(ros_env)
    proc = group.start_module(
        "argv_probe",
        args=["--flag"],
        ros_args=["-p", "rate:=5"],
        name="probe",
        env={"PYTHONPATH": str(tmp_path) + os.pathsep + ros_env["PYTHONPATH"]},
    )
    try:
        m = proc.wait_for_line(r"argv (.*) child (\d+)", timeout=20)
        assert m.group(1) == "['--flag', '--ros-args', '-r', '__node:=probe', '-p', 'rate:=5']"
        child = int(m.group(2))
    finally:
        t0 = time.monotonic()
        group.stop_all()
    # SIGINT ignored: escalated to SIGTERM; the grandchild went with the group.
    assert proc.returncode == -signal.SIGTERM
    assert time.monotonic() - t0 < 15
    deadline = time.monotonic() + 3
    while (
        time.monotonic() < deadline
        and os.path.exists(f"/proc/{child}")
        and open(f"/proc/{child}/stat").read().split(") ")[1][0] != "Z"
    ):
        time.sleep(0.05)
    assert not os.path.exists(f"/proc/{child}") or open(f"/proc/{child}/stat").read().split(") ")[1][0] == "Z"


def test_wait_for_line_reports_an_early_exit(processes):
    proc = processes.start([sys.executable, "-c", "print('oops', flush=True); raise SystemExit(4)"], name="early")
    try:
        proc.wait_for_line("never", timeout=20)
    except AssertionError as exc:
        assert "exited with 4" in str(exc) and "oops" in str(exc)
    else:
        raise AssertionError("wait_for_line should have failed")
