#!/usr/bin/env python3
"""Benchmark of the simulated rig + drivers: latency, rates, CPU per node.

Starts the plant and the three driver nodes as processes (loopback DDS, a domain of
its own, free ports), holds the arm with a torque command, and measures for
``--duration`` seconds:

* latency from the plant's sample (the stamp every frame/line/message of a tick
  carries) to the arrival of /joint_states and /tip_deflection in this process
  (p50/p99/max), beside the same figure for the plant's own ground-truth topic (one
  DDS hop, no wire: the baseline);
* achieved rates of those topics;
* CPU of each node process (utime+stime from /proc over the window, % of one core);
* the plant's overruns and max lag from its /diagnostics.

Writes benchmarks/results/drivers.json.  Figures depend on the machine's load, which
is recorded with them (os.getloadavg()).
"""

from __future__ import annotations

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

import numpy as np

from flexarm_bringup.launcher import graph_environment
from flexarm_bringup.ports import free_port

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "ros2_ws" / "src"
RESULTS = ROOT / "benchmarks" / "results" / "drivers.json"
NODES = [
    ("plant", "flexarm_sim.plant_node", SRC / "flexarm_sim" / "config" / "plant.yaml"),
    ("can_sensors", "flexarm_driver.can_sensors", SRC / "flexarm_driver" / "config" / "driver.yaml"),
    ("tracker_bridge", "flexarm_driver.tracker_bridge", SRC / "flexarm_driver" / "config" / "driver.yaml"),
    ("valve_output", "flexarm_driver.valve_output", SRC / "flexarm_driver" / "config" / "driver.yaml"),
]


def _cpu_seconds(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _stats_ms(x: list[float]) -> dict:
    if not x:
        return {"n": 0}
    a = np.asarray(x) * 1e3
    return {
        "n": int(a.size),
        "p50_ms": float(np.percentile(a, 50)),
        "p99_ms": float(np.percentile(a, 99)),
        "max_ms": float(a.max()),
        "mean_ms": float(a.mean()),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=10.0, help="measurement window [s]")
    ap.add_argument("--warmup", type=float, default=3.0, help="settling time after all data flows [s]")
    ap.add_argument("--out", type=Path, default=RESULTS)
    args = ap.parse_args()

    domain = random.SystemRandom().randint(100, 200)
    env = graph_environment(domain)  # the launcher's loopback-only ROS environment
    os.environ.update(
        {k: env[k] for k in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "FASTRTPS_DEFAULT_PROFILES_FILE", "ROS_DOMAIN_ID")}
    )
    can_port, trk_port = free_port(), free_port()
    tmp = Path(tempfile.mkdtemp(prefix="bench_drivers_"))
    over = tmp / "over.yaml"
    over.write_text(
        f"plant:\n  ros__parameters:\n    can.port: {can_port}\n    tracker.port: {trk_port}\n    theta0: 0.5\n"
        f"can_sensors:\n  ros__parameters:\n    can.port: {can_port}\n    autostart: true\n"
        f"valve_output:\n  ros__parameters:\n    can.port: {can_port}\n    command_timeout: 2.0\n    autostart: true\n"
        f"tracker_bridge:\n  ros__parameters:\n    tcp.port: {trk_port}\n    autostart: true\n"
    )
    procs: dict[str, subprocess.Popen] = {}
    logs = {}
    try:
        for name, module, yaml_path in NODES:
            logs[name] = open(tmp / f"{name}.log", "w")
            procs[name] = subprocess.Popen(
                [
                    sys.executable,
                    "-m",
                    module,
                    "--ros-args",
                    "-r",
                    f"__node:={name}",
                    "--params-file",
                    str(yaml_path),
                    "--params-file",
                    str(over),
                ],
                env=env,
                stdout=logs[name],
                stderr=subprocess.STDOUT,
                start_new_session=True,
            )
            if name == "plant":
                time.sleep(1.0)
        return _measure(args, procs, tmp)
    finally:
        for p in procs.values():
            try:
                os.killpg(p.pid, signal.SIGINT)
            except ProcessLookupError:
                pass
        for p in procs.values():
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait(timeout=5)
        for f in logs.values():
            f.close()


def _measure(args, procs, tmp: Path) -> int:
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.qos import QoSProfile
    from sensor_msgs.msg import JointState

    from flexarm_model import ArmModel, load_params

    rclpy.init()
    node = rclpy.create_node("bench_drivers")
    # The events executor costs a fraction of the default one per message (docs/control.md):
    # the measuring process must not be what limits the figures.
    try:
        from rclpy.experimental import EventsExecutor

        executor = EventsExecutor()
    except ImportError:
        from rclpy.executors import SingleThreadedExecutor

        executor = SingleThreadedExecutor()
    executor.add_node(node)

    def spin_once():
        executor.spin_once(timeout_sec=0.01)

    rec = {"js": [], "tip": [], "gt": [], "gt_tip": []}
    arrivals = {"js": {}, "tip": {}, "gt": {}, "gt_tip": {}}  # stamp (us) -> arrival time
    window = {"on": False}
    diag = {}

    state = {"theta": 0.5, "theta_dot": 0.0}

    def cb(key):
        def f(m):
            now = time.time()
            if key == "js":
                state["theta"], state["theta_dot"] = m.position[0], m.velocity[0]
            if window["on"]:
                stamp = m.header.stamp.sec + m.header.stamp.nanosec * 1e-9
                rec[key].append(now - stamp)
                arrivals[key][round(stamp * 1e6)] = now

        return f

    qos = QoSProfile(depth=1000)
    node.create_subscription(JointState, "/joint_states", cb("js"), qos)
    node.create_subscription(JointState, "/tip_deflection", cb("tip"), qos)
    node.create_subscription(JointState, "/sim/ground_truth/joint_states", cb("gt"), qos)
    node.create_subscription(JointState, "/sim/ground_truth/tip_deflection", cb("gt_tip"), qos)
    node.create_subscription(
        DiagnosticArray,
        "/diagnostics",
        lambda m: diag.update(
            {s.name: {kv.key: kv.value for kv in s.values} | {"message": s.message} for s in m.status}
        ),
        50,
    )
    pub = node.create_publisher(JointState, "/torque_command", 10)
    model = ArmModel(load_params())

    def command():
        # Open-loop holding is unstable for a torque-driven arm: a soft PD keeps it at 0.5 rad.
        tau = model.holding_torque(state["theta"]) + 1500.0 * (0.5 - state["theta"]) - 800.0 * state["theta_dot"]
        m = JointState(name=["theta"], effort=[float(tau)])  # the controller's command layout
        m.header.stamp = node.get_clock().now().to_msg()
        pub.publish(m)

    node.create_timer(0.01, command)
    seen = {"js": 0, "tip": 0}
    node.create_subscription(JointState, "/joint_states", lambda m: seen.__setitem__("js", seen["js"] + 1), 10)
    node.create_subscription(JointState, "/tip_deflection", lambda m: seen.__setitem__("tip", seen["tip"] + 1), 10)
    try:
        end = time.monotonic() + 90
        while time.monotonic() < end and not (seen["js"] > 100 and seen["tip"] > 100):
            spin_once()
            for name, p in procs.items():
                if p.poll() is not None:
                    print(f"{name} exited: {(tmp / f'{name}.log').read_text()[-2000:]}", file=sys.stderr)
                    return 1
        if not (seen["js"] > 100 and seen["tip"] > 100):
            print("no data flowing", file=sys.stderr)
            return 1
        t_end = time.monotonic() + args.warmup
        while time.monotonic() < t_end:
            spin_once()
        cpu0 = {n: _cpu_seconds(p.pid) for n, p in procs.items()}
        t0 = time.monotonic()
        load0 = os.getloadavg()
        window["on"] = True
        while time.monotonic() < t0 + args.duration:
            spin_once()
        window["on"] = False
        dt = time.monotonic() - t0
        cpu = {n: 100.0 * (_cpu_seconds(p.pid) - cpu0[n]) / dt for n, p in procs.items()}
        # Let one more /diagnostics round arrive.
        t_end = time.monotonic() + 1.5
        while time.monotonic() < t_end:
            spin_once()
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()

    plant_diag = diag.get("flexarm_sim: plant", {})
    result = {
        "benchmark": "bench_drivers",
        "when_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "duration_s": round(dt, 3),
        "loadavg_1_5_15": list(load0),
        "cpu_count": os.cpu_count(),
        "latency_sample_to_arrival": {
            "joint_states": _stats_ms(rec["js"]),
            "tip_deflection": _stats_ms(rec["tip"]),
            "ground_truth_joint_states (baseline: plant -> DDS, no wire)": _stats_ms(rec["gt"]),
        },
        # Same tick, same receiving process: arrival of the driver's message minus arrival
        # of the plant's truth for that tick = what the wire + driver chain adds on top of
        # one direct DDS hop (plant lateness and this process's own lag cancel out).
        "driver_chain_delay_vs_truth": {
            "joint_states": _stats_ms(
                [t - arrivals["gt"][k] for k, t in arrivals["js"].items() if k in arrivals["gt"]]
            ),
            "tip_deflection": _stats_ms(
                [t - arrivals["gt_tip"][k] for k, t in arrivals["tip"].items() if k in arrivals["gt_tip"]]
            ),
        },
        "rate_hz": {
            "joint_states": len(rec["js"]) / dt,
            "tip_deflection": len(rec["tip"]) / dt,
            "ground_truth_joint_states": len(rec["gt"]) / dt,
        },
        "cpu_percent_of_one_core": cpu,
        "plant": {k: plant_diag.get(k) for k in ("ticks", "overruns", "max_lag_ms", "resyncs")},
        "drivers_diagnostics": {k: v for k, v in diag.items() if k.startswith("flexarm_driver")},
        "note": (
            "latency = arrival time in the benchmark process - the sample's stamp (the plant's "
            "world time of the tick, = wall time when it keeps up); includes the emulated sensor "
            "latencies (encoder 0.3 ms, tracker 1 ms) and any plant lateness"
        ),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2))
    lat = result["latency_sample_to_arrival"]
    print(f"load average {load0[0]:.2f} on {os.cpu_count()} cores, window {dt:.1f} s")
    for k, v in lat.items():
        if v.get("n"):
            print(f"  latency {k:60s} p50 {v['p50_ms']:7.2f} ms  p99 {v['p99_ms']:8.2f} ms  max {v['max_ms']:8.2f} ms")
    for k, v in result["driver_chain_delay_vs_truth"].items():
        if v.get("n"):
            print(
                f"  chain delay vs truth {k:47s} p50 {v['p50_ms']:7.2f} ms  p99 {v['p99_ms']:8.2f} ms  "
                f"max {v['max_ms']:8.2f} ms"
            )
    for k, v in result["rate_hz"].items():
        print(f"  rate {k:28s} {v:7.1f} Hz")
    for k, v in cpu.items():
        print(f"  cpu {k:16s} {v:5.1f} % of one core")
    print(f"  plant {result['plant']}")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
