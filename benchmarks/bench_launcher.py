"""Launcher figures: start, stop and log-relay costs of `flexarm launch` with dummy nodes.

    .venv/bin/python benchmarks/bench_launcher.py [--nodes 8] [--repeats 3]

Measures, with N plain-Python dummy processes (no ROS, so the launcher's own
cost is what is timed):
  * start: launcher start -> every node has printed its first line [s]
  * stop: stop requested -> every process group gone (SIGINT path) [s]
  * relay: lines per second relayed from one chatty node to the launcher's output
Prints the figures and writes benchmarks/results/launcher.json.
"""

from __future__ import annotations

import argparse
import io
import json
import platform
import statistics
import sys
import tempfile
import textwrap
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "ros2_ws" / "src" / "flexarm_bringup"))

from flexarm_bringup import graph as g  # noqa: E402
from flexarm_bringup.launcher import GraphLauncher, graph_environment  # noqa: E402

DUMMY = textwrap.dedent("""
    import sys, time
    n = int(sys.argv[1])
    print("up", flush=True)
    try:
        for i in range(n):
            print(f"line {i}")
        sys.stdout.flush()
        print("done", flush=True)
        while True:
            time.sleep(0.05)
    except KeyboardInterrupt:
        pass
""")


class _Sink(io.TextIOBase):
    def __init__(self):
        self.lines = 0
        self.t_first_done = None
        self.ups = 0
        self.t_all_up = None
        self.expected_ups = 0
        self.t0 = 0.0

    def write(self, s):
        for line in s.splitlines():
            if line.endswith("] up"):
                self.ups += 1
                if self.ups == self.expected_ups:
                    self.t_all_up = time.perf_counter() - self.t0
            elif line.endswith("] done") and self.t_first_done is None:
                self.t_first_done = time.perf_counter() - self.t0
            self.lines += 1
        return len(s)


def one_run(tmp: Path, n_nodes: int, chatty_lines: int) -> dict:
    script = tmp / "dummy.py"
    script.write_text(DUMMY)
    nodes = "\n".join(
        f'  - {{name: n{i}, command: ["{{python}}", "{script}", "{chatty_lines if i == 0 else 0}"]}}'
        for i in range(n_nodes)
    )
    path = tmp / "bench.yaml"
    path.write_text("nodes:\n" + nodes + "\n")
    graph = g.load_graph(str(path))
    env = graph_environment(150)
    sink = _Sink()
    sink.expected_ups = n_nodes
    launcher = GraphLauncher(graph, g.resolve_graph(graph, env), env, out=sink)
    result = {}

    def stopper():
        while sink.t_first_done is None or sink.t_all_up is None:
            time.sleep(0.01)
        result["t_stop_request"] = time.perf_counter()
        launcher.request_stop("benchmark")

    th = threading.Thread(target=stopper, daemon=True)
    sink.t0 = time.perf_counter()
    th.start()
    rc = launcher.run(duration=120.0)
    t_end = time.perf_counter()
    assert rc == 0
    return {
        "start_all_up_s": sink.t_all_up,
        "relay_lines_per_s": chatty_lines / sink.t_first_done,
        "stop_s": t_end - result["t_stop_request"],
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--nodes", type=int, default=8)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--lines", type=int, default=50000, help="lines printed by the chatty node")
    args = ap.parse_args()
    runs = []
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(args.repeats):
            runs.append(one_run(Path(tmp), args.nodes, args.lines))
    summary = {k: {"median": statistics.median(r[k] for r in runs), "max": max(r[k] for r in runs)} for k in runs[0]}
    out = {
        "benchmark": "launcher",
        "nodes": args.nodes,
        "repeats": args.repeats,
        "chatty_lines": args.lines,
        "machine": {"cpus": __import__("os").cpu_count(), "python": platform.python_version()},
        "runs": runs,
        "summary": summary,
    }
    print(f"launcher, {args.nodes} dummy nodes, {args.repeats} runs (median / max):")
    print(
        f"  start (all nodes printed)  {summary['start_all_up_s']['median']:.3f} / "
        f"{summary['start_all_up_s']['max']:.3f} s"
    )
    print(f"  stop (SIGINT, all gone)    {summary['stop_s']['median']:.3f} / {summary['stop_s']['max']:.3f} s")
    print(f"  log relay, one node        {summary['relay_lines_per_s']['median']:.0f} lines/s (median)")
    dest = ROOT / "benchmarks" / "results" / "launcher.json"
    dest.parent.mkdir(parents=True, exist_ok=True)
    dest.write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {dest}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
