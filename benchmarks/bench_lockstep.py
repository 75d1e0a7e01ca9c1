"""Lock-step graph throughput: sim time per wall second, and each node's CPU.

    .venv/bin/python benchmarks/bench_lockstep.py [--graph sim_full_lockstep] [--duration 20]
        [--set node.param=value ...] [--exclude NODE ...] [--label NAME] [--out FILE]

Runs ``flexarm launch GRAPH`` (the real graph: seven processes over DDS, socketcand CAN
and the tracker's TCP line; the plant steps one 1 ms tick per command frame), holding
at theta0. From the moment the controller is active it samples, for ``--duration`` wall
seconds, each node's CPU time (/proc/PID/stat, children included) and the plant's sim
clock (the last /joint_states stamp in the bag: the recorder and the plant run on sim
time, which barely advances before the controller is active; the benchmark subscribes to
nothing, so it adds no load). Prints and writes (key ``--label``) to
benchmarks/results/lockstep.json:

* ``sim_per_wall``: sim seconds per wall second (1.0 = real time at 1 kHz);
* ``ticks_per_s``: plant ticks per wall second;
* ``cpu_percent``: per node, % of one core; ``cpu_ms_per_tick``: per node, CPU per tick.

A lock-step tick is a serial chain (plant -> can_sensors -> controller -> valve_output ->
plant), so on 2 cores the rate is set by how many processes wake for each tick and what
each wake costs. Compare runs made one after another on an otherwise idle machine.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from datetime import datetime, timezone
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
for _pkg in ("flexarm_bringup", "flexarm_bag", "flexarm_tools"):
    sys.path.insert(0, str(ROOT / "ros2_ws" / "src" / _pkg))
OUT = ROOT / "benchmarks" / "results" / "lockstep.json"
NODES = ("plant", "can_sensors", "tracker_bridge", "valve_output", "pde_controller", "sac_planner", "recorder")
CLK_TCK = os.sysconf("SC_CLK_TCK")


def cpu_seconds(pid: int) -> float:
    """utime + stime of a process and its reaped children [s]."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return sum(int(fields[i]) for i in (11, 12, 13, 14)) / CLK_TCK


def joint_stamps(bag: Path) -> list[float]:
    """Sim-time stamps [s] of the /joint_states samples in the bag."""
    from flexarm_bag.bag_reader import deserialize, iter_bag

    return [(lambda s: s.sec + 1e-9 * s.nanosec)(deserialize(m).header.stamp) for m in iter_bag(bag, ["/joint_states"])]


def run(graph: str, duration: float, sets: list[str], domain: int, exclude: list[str] = ()) -> dict:
    from flexarm_tools.demo import launch_argv

    tmp = Path(tempfile.mkdtemp(prefix="bench_lockstep_"))
    bag = tmp / "bag"
    from flexarm_node.loopback import loopback_env

    env = dict(loopback_env(), PYTHONUNBUFFERED="1")
    argv = launch_argv(graph, domain, tmp / "logs", f"recorder.output={bag}", *sets)
    argv += [a for n in exclude for a in ("--exclude", n)]
    proc = subprocess.Popen(
        argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env, start_new_session=True
    )
    pids: dict[str, int] = {}
    t_active = None
    lines = []
    try:
        for line in proc.stdout:
            lines.append(line)
            m = re.search(r"started '(\w+)' pid (\d+)", line)
            if m:
                pids[m.group(1)] = int(m.group(2))
            if re.search(r"node '(pde|pid)_controller' configured and active", line):
                t_active = time.time()
                break
        if t_active is None:
            raise RuntimeError("the graph did not come up:\n" + "".join(lines[-30:]))
        c0 = {n: cpu_seconds(p) for n, p in pids.items()}
        w0 = time.time()
        time.sleep(duration)
        c1 = {n: cpu_seconds(p) for n, p in pids.items()}
        w1 = time.time()
    finally:
        os.killpg(proc.pid, 2)
        try:
            proc.communicate(timeout=90)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, 9)
    stamps = joint_stamps(bag)
    if len(stamps) < 2:
        raise RuntimeError(f"{len(stamps)} /joint_states in the bag")
    sim = max(stamps)  # ticks before activation: one per lockstep_timeout, a few ms of sim time
    wall = w1 - w0
    return {
        "graph": graph,
        "sets": sets,
        "excluded": list(exclude),
        "wall_s": round(wall, 2),
        "sim_s": round(sim, 3),
        "sim_per_wall": round(sim / wall, 4),
        "ticks_per_s": round(sim * 1000.0 / wall, 1),
        "cpu_percent": {n: round(100 * (c1[n] - c0[n]) / wall, 1) for n in pids},
        "cpu_percent_total": round(100 * sum(c1[n] - c0[n] for n in pids) / wall, 1),
        "cpu_ms_per_tick": {n: round(1000 * (c1[n] - c0[n]) / max(sim * 1000.0, 1), 3) for n in pids},
        "load_average_1min": round(os.getloadavg()[0], 2),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--graph", default="sim_full_lockstep")
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--set", action="append", default=[], dest="sets")
    ap.add_argument("--exclude", action="append", default=[], help="leave a node out (not the recorder)")
    ap.add_argument("--label", default=None, help="key in the results file (default: the graph)")
    ap.add_argument("--domain", type=int, default=int(os.environ.get("ROS_DOMAIN_ID", "0") or 0) or 87)
    ap.add_argument("--out", type=Path, default=OUT)
    a = ap.parse_args(argv)
    if "recorder" in a.exclude:
        ap.error("the recorder's bag is where the sim time is read")
    res = run(a.graph, a.duration, a.sets, a.domain, a.exclude)
    res["command"] = "benchmarks/bench_lockstep.py " + " ".join(sys.argv[1:] if argv is None else argv)
    res["updated"] = datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")
    print(
        f"{res['graph']}: {res['ticks_per_s']:.0f} ticks/s ({res['sim_per_wall']:.3f} x real time) over "
        f"{res['wall_s']:.0f} s; CPU {res['cpu_percent_total']:.0f} % of a core"
    )
    for n in res["cpu_percent"]:
        print(f"  {n:<15} {res['cpu_percent'][n]:6.1f} %   {res['cpu_ms_per_tick'][n]:7.3f} ms/tick")
    doc = json.loads(a.out.read_text()) if a.out.exists() else {}
    doc[a.label or a.graph] = res
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(doc, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
