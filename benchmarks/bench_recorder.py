#!/usr/bin/env python3
"""Recorder at 1 kHz: loss, CPU and bag size over real DDS, per executor.

    source scripts/env.sh && python benchmarks/bench_recorder.py [--seconds 10]

A publisher process sends /joint_states, /tip_deflection, /torque_command (JointState;
the command as the controller sends it: name [theta], effort [tau]) and /valve_command
(a Float64), each at 1 kHz (4000 msg/s);
the recorder node (a separate process) records them; after SIGINT the bag is
read back and every sequence number checked. Prints figures and writes
benchmarks/results/recorder.json.
"""

import argparse
import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

PUBLISHER = r"""
import sys, time, rclpy
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64
rclpy.init()
n = Node('bench_publisher')
pubs = {t: n.create_publisher(JointState, t, 1000) for t in ('/joint_states', '/tip_deflection')}
cmd = n.create_publisher(JointState, '/torque_command', 1000)
fl = {t: n.create_publisher(Float64, t, 1000) for t in ('/valve_command',)}
N, rate = int(sys.argv[1]), float(sys.argv[2])
deadline = time.monotonic() + 10
while time.monotonic() < deadline and any(p.get_subscription_count() == 0 for p in [*pubs.values(), cmd, *fl.values()]):
    time.sleep(0.05)
time.sleep(0.5)
t0 = time.perf_counter()
for i in range(N):
    while time.perf_counter() < t0 + i / rate:
        pass
    for p in pubs.values():
        p.publish(JointState(name=['theta'], position=[float(i)], velocity=[0.0], effort=[0.0]))
    cmd.publish(JointState(name=['theta'], effort=[float(i)]))
    for p in fl.values():
        p.publish(Float64(data=float(i)))
time.sleep(1.0)
n.destroy_node(); rclpy.shutdown()
"""
TOPICS = "[/joint_states,/tip_deflection,/torque_command,/valve_command]"  # what PUBLISHER sends


def cpu_seconds(pid):
    with open(f"/proc/{pid}/stat") as f:
        parts = f.read().rsplit(")", 1)[1].split()
    return (int(parts[11]) + int(parts[12])) / os.sysconf("SC_CLK_TCK")


def record_stream(bag: Path, seconds: float, rate: float, settle_s: float, **params: str):
    """The recorder node (a process of its own, ``-p name:=value`` for each of ``params``) records
    PUBLISHER's stream (``seconds`` at ``rate`` per topic, ``settle_s`` after the recorder starts)
    into ``bag``; then SIGINT. Returns (messages per topic, the recorder's CPU [s] and the wall
    time [s] over the publishing window, its stderr, its exit code)."""
    from flexarm_node.loopback import loopback_env

    env = loopback_env(domain_id=random.randint(100, 200))
    argv = [sys.executable, "-m", "flexarm_bag.recorder_node", "--ros-args", "-p", f"output:={bag}"]
    for name, value in params.items():
        argv += ["-p", f"{name}:={value}"]
    rec = subprocess.Popen(argv, env=env, stderr=subprocess.PIPE, text=True)
    n = int(seconds * rate)
    try:
        time.sleep(settle_s)
        c0, w0 = cpu_seconds(rec.pid), time.monotonic()
        subprocess.run([sys.executable, "-c", PUBLISHER, str(n), str(rate)], env=env, check=True, timeout=seconds + 60)
        cpu, wall = cpu_seconds(rec.pid) - c0, time.monotonic() - w0
    finally:
        rec.send_signal(signal.SIGINT)
        _, err = rec.communicate(timeout=60)
    return n, cpu, wall, err, rec.returncode


def run(executor, seconds, rate, tmp):
    from flexarm_bag.bag_reader import deserialize, iter_bag

    bag = Path(tmp) / f"bag_{executor}"
    n, cpu_s, wall_s, err, returncode = record_stream(bag, seconds, rate, 1.0, executor=executor, topics=TOPICS)
    cpu = cpu_s / wall_s
    counts, ok = {}, True
    for m in iter_bag(bag):
        v = deserialize(m)
        val = (
            v.position[0]
            if m.topic in ("/joint_states", "/tip_deflection")
            else v.effort[0]
            if m.topic == "/torque_command"
            else v.data
        )
        seq = counts.setdefault(m.topic, [])
        seq.append(int(val))
    for _topic, seq in counts.items():
        ok &= seq == list(range(n))
    size = sum(f.stat().st_size for f in bag.iterdir())
    return {
        "executor": executor,
        "messages_sent": 4 * n,
        "rate_hz_per_topic": rate,
        "messages_recorded": sum(len(s) for s in counts.values()),
        "all_in_order_complete": bool(ok and len(counts) == 4),
        "recorder_cpu_fraction": round(cpu, 3),
        "bag_bytes": size,
        "recorder_exit": returncode,
        "recorder_summary": err.strip().splitlines()[-1],
    }


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--rate", type=float, default=1000.0)
    a = ap.parse_args()
    res = []
    with tempfile.TemporaryDirectory() as tmp:
        for ex in ("single_threaded", "events"):
            r = run(ex, a.seconds, a.rate, tmp)
            print(json.dumps(r))
            res.append(r)
    out = ROOT / "benchmarks/results/recorder.json"
    out.write_text(
        json.dumps(
            {
                "command": f"python benchmarks/bench_recorder.py --seconds {a.seconds} --rate {a.rate}",
                "machine": "2 shared cores",
                "results": res,
            },
            indent=2,
        )
    )
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
