#!/usr/bin/env python3
"""``flexarm analyze`` speed on a synthetic bag (1 kHz JointState ×2 and Float64,
10 Hz trajectories, a raise and a lower).

    source scripts/env.sh && python benchmarks/bench_analyze.py [--seconds 60]

Prints figures and writes benchmarks/results/analyze.json.
"""

import argparse
import json
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
for pkg in ("flexarm_bag", "flexarm_tools", "flexarm_bringup", "flexarm_model"):
    sys.path.insert(0, str(ROOT / "ros2_ws/src" / pkg))


def write_bag(path, seconds):
    from rosbags.rosbag2 import StoragePlugin, Writer

    from flexarm_bag.bag_reader import typestore

    ts = typestore()
    T = ts.types
    w = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    w.open()
    cj = w.add_connection("/joint_states", "sensor_msgs/msg/JointState", typestore=ts)
    cd = w.add_connection("/tip_deflection", "sensor_msgs/msg/JointState", typestore=ts)
    cq = w.add_connection("/torque_command", "sensor_msgs/msg/JointState", typestore=ts)
    ct = w.add_connection("/target_angle", "std_msgs/msg/Float64", typestore=ts)
    cr = w.add_connection("/desired_trajectory", "trajectory_msgs/msg/JointTrajectory", typestore=ts)
    H, Ti, JS, F = (
        T[n]
        for n in (
            "std_msgs/msg/Header",
            "builtin_interfaces/msg/Time",
            "sensor_msgs/msg/JointState",
            "std_msgs/msg/Float64",
        )
    )

    def joint_state(hdr, name: str, position=(), velocity=(), effort=()) -> bytes:
        """A one-joint sensor_msgs/JointState, CDR (empty arrays where not given)."""
        msg = JS(
            header=hdr,
            name=[name],
            position=np.array(position, dtype=float),
            velocity=np.array(velocity, dtype=float),
            effort=np.array(effort, dtype=float),
        )
        return ts.serialize_cdr(msg, "sensor_msgs/msg/JointState")

    n = int(seconds * 1000)
    t = np.arange(n) / 1000.0
    half = seconds / 2
    th = np.where(
        t < half,
        math.radians(10) + math.radians(60) * np.clip(t / 14, 0, 1),
        math.radians(70) - math.radians(60) * np.clip((t - half) / 14, 0, 1),
    )
    for i in range(n):
        ns = 10**12 + i * 10**6
        hdr = H(stamp=Ti(sec=ns // 10**9, nanosec=ns % 10**9), frame_id="")
        if i in (0, n // 2):
            w.write(ct, ns, ts.serialize_cdr(F(data=math.radians(70 if i == 0 else 10)), "std_msgs/msg/Float64"))
        if i % 100 == 0:
            pts = [
                T["trajectory_msgs/msg/JointTrajectoryPoint"](
                    positions=np.array([th[min(i + k * 10, n - 1)]]),
                    velocities=np.array([]),
                    accelerations=np.array([]),
                    effort=np.array([]),
                    time_from_start=T["builtin_interfaces/msg/Duration"](sec=0, nanosec=k * 10**7),
                )
                for k in range(11)
            ]
            w.write(
                cr,
                ns,
                ts.serialize_cdr(
                    T["trajectory_msgs/msg/JointTrajectory"](header=hdr, joint_names=["theta"], points=pts),
                    "trajectory_msgs/msg/JointTrajectory",
                ),
            )
        w.write(cj, ns, joint_state(hdr, "theta", position=[th[i]], velocity=[0.0], effort=[0.0]))
        w.write(cd, ns, joint_state(hdr, "tip_deflection", position=[-0.117 * math.cos(th[i])]))
        w.write(cq, ns, joint_state(hdr, "theta", effort=[1000.0 * math.cos(th[i])]))
    w.close()
    return 3 * n + n // 100 + 2


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=60.0)
    a = ap.parse_args()
    from flexarm_tools import analyze as A
    from flexarm_tools.report import write_report

    with tempfile.TemporaryDirectory() as tmp:
        bag = Path(tmp) / "bag"
        nmsg = write_bag(bag, a.seconds)
        t0 = time.perf_counter()
        an = A.analyze_bag(bag)
        t1 = time.perf_counter()
        write_report(an, Path(tmp) / "rep", plots=True)
        t2 = time.perf_counter()
    res = {
        "command": f"python benchmarks/bench_analyze.py --seconds {a.seconds}",
        "bag_seconds": a.seconds,
        "messages": nmsg,
        "analyze_s": round(t1 - t0, 3),
        "report_with_plots_s": round(t2 - t1, 3),
        "messages_per_s": round(nmsg / (t1 - t0)),
        "machine": "2 shared cores",
    }
    print(json.dumps(res))
    out = ROOT / "benchmarks/results/analyze.json"
    out.write_text(json.dumps(res, indent=2))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
