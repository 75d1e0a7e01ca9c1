#!/usr/bin/env python3
"""What one rclpy publish of a 1 kHz JointState costs, by the readers' reliability.

    python benchmarks/bench_dds_publish.py [--seconds 8] [--readers 2] [--out FILE]

A reliable publisher (as every flexarm publisher is) sends a 1 kHz JointState (the
/joint_states shape) for ``--seconds``; ``--readers`` subscriber processes (EventsExecutor)
read it reliable, best effort, or there are none. Figures: the mean time inside
``Publisher.publish`` (stamping included), the publishing process's CPU share, and what each
reader received. DDS stays on loopback: the launcher's environment (loopback profile,
ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, a random domain of its own), which the readers inherit.
Writes ``benchmarks/results/dds_publish.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

READER = r"""
import sys, time, rclpy
from rclpy.experimental import EventsExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
rclpy.init()
node = rclpy.create_node("bench_dds_reader_" + sys.argv[2])
rel = ReliabilityPolicy.RELIABLE if sys.argv[1] == "reliable" else ReliabilityPolicy.BEST_EFFORT
got = [0]
node.create_subscription(JointState, "/bench_dds_publish", lambda m: got.__setitem__(0, got[0] + 1),
                         QoSProfile(depth=10, reliability=rel))
ex = EventsExecutor()
ex.add_node(node)
end = time.monotonic() + float(sys.argv[3])
while time.monotonic() < end:
    ex.spin_once(timeout_sec=0.2)
print(got[0], flush=True)
"""


def publish_run(seconds: float, node, pub) -> dict:
    from sensor_msgs.msg import JointState

    msg = JointState(name=["theta"], position=[0.1], velocity=[0.0], effort=[1400.0])
    inside, n = 0.0, 0
    c0, w0 = os.times(), time.perf_counter()
    next_t = w0
    while time.perf_counter() - w0 < seconds:
        next_t += 1e-3
        wait = next_t - time.perf_counter()
        if wait > 0:
            time.sleep(wait)
        a = time.perf_counter()
        msg.header.stamp = node.get_clock().now().to_msg()
        pub.publish(msg)
        inside += time.perf_counter() - a
        n += 1
    c1, wall = os.times(), time.perf_counter() - w0
    return {
        "messages": n,
        "publish_us": round(inside / n * 1e6, 1),
        "process_cpu_percent": round((c1.user + c1.system - c0.user - c0.system) / wall * 100, 1),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=8.0)
    ap.add_argument("--readers", type=int, default=2)
    ap.add_argument("--out", default=str(ROOT / "benchmarks/results/dds_publish.json"))
    args = ap.parse_args(argv)

    from flexarm_bringup.launcher import graph_environment

    env = graph_environment(random.SystemRandom().randint(100, 200))  # loopback-only DDS
    os.environ.update(
        {k: env[k] for k in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "FASTRTPS_DEFAULT_PROFILES_FILE", "ROS_DOMAIN_ID")}
    )
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    rclpy.init()
    node = rclpy.create_node("bench_dds_publisher")
    pub = node.create_publisher(
        JointState, "/bench_dds_publish", QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    )
    rows = []
    for readers in ("none", "best_effort", "reliable"):
        procs = []
        if readers != "none":
            for i in range(args.readers):
                procs.append(
                    subprocess.Popen(
                        [sys.executable, "-c", READER, readers, str(i), str(args.seconds + 6.0)],
                        stdout=subprocess.PIPE,
                        text=True,
                    )
                )
            deadline = time.monotonic() + 10.0
            while pub.get_subscription_count() < args.readers and time.monotonic() < deadline:
                time.sleep(0.1)
            time.sleep(1.0)
        row = {"readers": readers, "n_readers": len(procs), **publish_run(args.seconds, node, pub)}
        row["received"] = [int(p.communicate(timeout=30)[0].strip() or 0) for p in procs]
        rows.append(row)
        print(
            f"{readers:12s} x{len(procs)}: publish {row['publish_us']:6.1f} us, publisher CPU "
            f"{row['process_cpu_percent']:5.1f} %, received {row['received']} of {row['messages']}",
            flush=True,
        )
        time.sleep(1.0)
    node.destroy_node()
    rclpy.shutdown()
    out = {
        "command": "python benchmarks/bench_dds_publish.py",
        "what": "reliable JointState publisher at 1 kHz, mean time in Publisher.publish by the readers' reliability",
        "rows": rows,
    }
    Path(args.out).write_text(json.dumps(out, indent=1) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
