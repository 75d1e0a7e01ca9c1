"""Helpers shared by the recorder/replay/analyze tests (no tests here).

Child processes get a loopback-only DDS environment in a ROS domain of this
test session's own (random in [100, 200], or FLEXARM_TEST_DOMAIN_ID).
"""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

from flexarm_node.loopback import loopback_env

PKG = Path(__file__).resolve().parents[1]
REPO = PKG.parents[2]
_DOMAIN = int(os.environ.get("FLEXARM_TEST_DOMAIN_ID", random.randint(100, 200)))
# Domains 100-200 are shared by every run on this machine; a prefix of our own
# keeps another graph's /joint_states out of the tests' streams.
PREFIX = f"/t{os.getpid()}_{random.randint(0, 10**6)}"


def ros_env(**extra) -> dict:
    env = dict(os.environ)
    srcs = sorted(str(p) for p in (REPO / "ros2_ws/src").iterdir() if p.is_dir())
    env["PYTHONPATH"] = os.pathsep.join(srcs + [env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    venv = str(REPO / ".venv")
    if venv not in env.get("AMENT_PREFIX_PATH", ""):
        env["AMENT_PREFIX_PATH"] = os.pathsep.join([p for p in (env.get("AMENT_PREFIX_PATH"), venv) if p])
    env["PYTHONUNBUFFERED"] = "1"
    env.update(extra)
    return loopback_env(env, _DOMAIN)


def apply_ros_env_here() -> None:
    """Confine an in-test rclpy context the same way."""
    for k in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "FASTRTPS_DEFAULT_PROFILES_FILE", "ROS_DOMAIN_ID", "AMENT_PREFIX_PATH"):
        os.environ[k] = ros_env()[k]


def start(argv, log: Path, **env) -> subprocess.Popen:
    """Start a process in its own process group, output to ``log``."""
    with open(log, "w") as f:  # the child keeps its own copy of the descriptor
        return subprocess.Popen(argv, env=ros_env(**env), stdout=f, stderr=subprocess.STDOUT, start_new_session=True)


def stop(proc: subprocess.Popen, sig=signal.SIGINT, timeout: float = 20.0) -> int:
    """Signal, wait, escalate to SIGKILL; returns the exit code."""
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            pass
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(5)
    return proc.returncode


def wait_for_text(log: Path, text: str, timeout: float = 20.0, proc=None) -> bool:
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if log.exists() and text in log.read_text(errors="replace"):
            return True
        if proc is not None and proc.poll() is not None:
            return text in log.read_text(errors="replace")
        time.sleep(0.05)
    return False


def node_argv(module: str, *params: str, remap=()) -> list[str]:
    """``python -m module --ros-args``, the ``remap`` topics PREFIX-ed, then ``-p`` each of ``params``."""
    argv = [sys.executable, "-m", module, "--ros-args", *remap_args(*remap)]
    for p in params:
        argv += ["-p", p]
    return argv


def recorder_argv(bag: Path, *params: str, remap=()) -> list[str]:
    return node_argv("flexarm_bag.recorder_node", f"output:={bag}", *params, remap=remap)


def replay_argv(bag: Path, *params: str, remap=()) -> list[str]:
    return node_argv("flexarm_bag.replay_node", f"bag:={bag}", *params, remap=remap)


# A publisher of numbered messages: PREFIX/joint_states (JointState, position = i,
# header.stamp = i ms) and PREFIX/torque_command (the controller's JointState command,
# effort = [i], header.stamp = i ms) at RATE Hz, N each;
# waits until both have a subscription first.
PUBLISHER = r"""
import sys, time, rclpy
from rclpy.node import Node
from sensor_msgs.msg import JointState
N, rate, hold, prefix = int(sys.argv[1]), float(sys.argv[2]), float(sys.argv[3]), sys.argv[4]
rclpy.init()
n = Node('numbered_publisher')
pj = n.create_publisher(JointState, prefix + '/joint_states', 10000)
pt = n.create_publisher(JointState, prefix + '/torque_command', 10000)
deadline = time.monotonic() + 15
while time.monotonic() < deadline and (pj.get_subscription_count() == 0 or pt.get_subscription_count() == 0):
    time.sleep(0.05)
time.sleep(0.3)
print('publishing', flush=True)
t0 = time.perf_counter()
for i in range(N):
    while time.perf_counter() < t0 + i / rate:
        pass
    m = JointState(name=['theta'], position=[float(i)], velocity=[0.0], effort=[0.0])
    m.header.stamp.sec, m.header.stamp.nanosec = i // 1000, (i % 1000) * 1000000
    pj.publish(m)
    c = JointState(name=['theta'], effort=[float(i)])
    c.header.stamp = m.header.stamp
    pt.publish(c)
# reliable QoS: a writer that exits before its reader acknowledged takes the
# unacknowledged tail with it, so wait for the acks (as a long-lived node would)
from rclpy.duration import Duration
acked = all(p.wait_for_all_acked(Duration(seconds=30)) for p in (pj, pt))
print('published', N, 'acked', acked, flush=True)
time.sleep(hold)
n.destroy_node(); rclpy.try_shutdown()
"""


def publisher_argv(n: int, rate: float, hold: float = 0.5, prefix: str = PREFIX) -> list[str]:
    return [sys.executable, "-c", PUBLISHER, str(n), str(rate), str(hold), prefix]


def remap_args(*topics: str) -> list[str]:
    """--ros-args remaps of interface topics to their PREFIX-ed names."""
    out = []
    for t in topics:
        out += ["-r", f"{t}:={PREFIX}{t}"]
    return out
