"""Benchmark (a): the controller's 1 kHz loop timing while the whole simulated rig runs.

Starts the simulated rig (flexarm_sim plant in realtime timing, the three
drivers over the emulated CAN bus and the tracker stream) and the PDE
controller, holds for --duration seconds (the controller arms and holds its
start angle), stops everything with SIGINT and reads the controller's own
timing report (parameter timing_report): period error |t_k - t_{k-1} - 1 ms|
p50/p99/max, sensor-to-command latency (encoder sample received -> torque
command published) p50/p99/max, missed cycles, compute time and CPU of the
controller process. One run per --modes entry (loop_mode thread | timer |
sensor) for the before/after comparison.

Run:  .venv/bin/python benchmarks/bench_control_timing.py --duration 60 --modes thread timer
      .venv/bin/python benchmarks/bench_control_timing.py --duration 40 --modes thread thread-rt
Writes benchmarks/results/control_timing.json. Figures depend on the machine's
load at the time (printed with them: load average, cores).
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

import yaml

from flexarm_bringup.ports import free_port
from flexarm_node.loopback import loopback_env

ROOT = Path(__file__).resolve().parent.parent
SRC = ROOT / "ros2_ws" / "src"


def _env():
    env = loopback_env(domain_id=random.randint(100, 200))
    env["PYTHONPATH"] = ":".join(str(p) for p in sorted(SRC.iterdir()) if p.is_dir()) + (
        ":" + env["PYTHONPATH"] if env.get("PYTHONPATH") else ""
    )
    venv = ROOT / ".venv"
    env["AMENT_PREFIX_PATH"] = str(venv) + (":" + env["AMENT_PREFIX_PATH"] if env.get("AMENT_PREFIX_PATH") else "")
    env["PYTHONUNBUFFERED"] = "1"
    return env


def _start(module, name, params, env, log):
    argv = [sys.executable, "-m", module, "--ros-args", "-r", f"__node:={name}"]
    for p in params:
        argv += ["--params-file", str(p)]
    return subprocess.Popen(argv, env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)


def _stop(procs):
    for p in procs:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGINT)
    deadline = time.monotonic() + 20
    for p in procs:
        try:
            p.wait(max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait(5)


def run(mode, duration, tmp, rt_priority=50, rt_switch_ms=0.5):
    """``mode``: a loop_mode, or ``<loop_mode>-rt``: the same with the controller's loop thread,
    the plant's tick loop and the drivers' CAN receive threads under SCHED_FIFO ``rt_priority``,
    the GIL switch interval at ``rt_switch_ms`` (realtime.*, can.rx_realtime_priority)."""
    loop_mode, _, rt = mode.partition("-")
    ctrl = {"loop_mode": loop_mode, "timing_report": str(Path(tmp) / f"timing_{mode}.json")}
    plant = {"can.port": None, "tracker.port": None, "theta0": 0.5}
    can_rx = {}
    if rt == "rt":
        ctrl.update({"realtime.priority": rt_priority, "realtime.switch_interval_ms": rt_switch_ms})
        plant.update({"realtime.priority": rt_priority, "realtime.switch_interval_ms": rt_switch_ms})
        can_rx = {"can.rx_realtime_priority": rt_priority}
    elif rt:
        raise SystemExit(f"unknown mode {mode!r}: a loop_mode, optionally with -rt")
    can_port, trk_port = free_port(), free_port()
    report = Path(tmp) / f"timing_{mode}.json"
    over = Path(tmp) / f"over_{mode}.yaml"
    over.write_text(
        yaml.safe_dump(
            {
                "plant": {"ros__parameters": {**plant, "can.port": can_port, "tracker.port": trk_port}},
                # Managed nodes with no launcher to drive them: autostart.
                "can_sensors": {"ros__parameters": {"can.port": can_port, "autostart": True, **can_rx}},
                "valve_output": {"ros__parameters": {"can.port": can_port, "autostart": True, **can_rx}},
                "tracker_bridge": {"ros__parameters": {"tcp.port": trk_port, "autostart": True}},
                "pde_controller": {"ros__parameters": {**ctrl, "autostart": True}},
            }
        )
    )
    env = _env()
    log = open(Path(tmp) / f"log_{mode}.txt", "w")
    procs = [_start("flexarm_sim.plant_node", "plant", [SRC / "flexarm_sim/config/plant.yaml", over], env, log)]
    time.sleep(3.0)
    for n in ("can_sensors", "tracker_bridge", "valve_output"):
        procs.append(_start(f"flexarm_driver.{n}", n, [SRC / "flexarm_driver/config/driver.yaml", over], env, log))
    procs.append(
        _start(
            "flexarm_control.pde_controller",
            "pde_controller",
            [SRC / "flexarm_control/config/controller.yaml", over],
            env,
            log,
        )
    )
    load0 = os.getloadavg()
    time.sleep(duration + 8.0)  # + start-up of the controller
    load1 = os.getloadavg()
    _stop(procs)
    log.close()
    if not report.exists():
        raise RuntimeError(f"{mode}: no timing report; log:\n" + (Path(tmp) / f"log_{mode}.txt").read_text()[-3000:])
    r = json.loads(report.read_text())
    r["loadavg_1min_start_end"] = [load0[0], load1[0]]
    r["cpu_count"] = os.cpu_count()
    return r


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument(
        "--modes",
        nargs="+",
        default=["thread", "timer", "sensor"],
        help="loop modes; <mode>-rt: the loop thread under SCHED_FIFO (realtime.*)",
    )
    ap.add_argument("--rt-priority", type=int, default=50)
    ap.add_argument("--rt-switch-ms", type=float, default=0.5)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "control_timing.json"))
    a = ap.parse_args()
    out = {
        "duration_s": a.duration,
        "scenario": "sim rig realtime (plant + can_sensors + tracker_bridge + "
        "valve_output) + pde_controller holding, controller.yaml",
        "runs": {},
    }
    with tempfile.TemporaryDirectory() as tmp:
        for m in a.modes:
            r = run(m, a.duration, tmp, a.rt_priority, a.rt_switch_ms)
            out["runs"][m] = r
            print(
                f"{m:7s} cycles {r['cycles']} missed {r['missed_cycles']} | period error p50/p99/max "
                f"{r['period_error_ms']['p50']:.3f}/{r['period_error_ms']['p99']:.3f}/"
                f"{r['period_error_ms']['max']:.1f} ms"
                f" | latency p50/p99 {r['latency_ms']['p50']:.3f}/{r['latency_ms']['p99']:.3f} ms"
                f" | CPU {r['cpu_percent_process']:.1f} % | load {r['loadavg_1min_start_end']}",
                flush=True,
            )
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(out, indent=1))
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
