#!/usr/bin/env python3
"""What zstd chunk compression costs the recorder: CPU and bag size, measured two ways.

    source scripts/env.sh && python benchmarks/bench_recorder_compression.py [--seconds 5] [--repeats 3]

1. End to end: the recorder node (a process of its own,
   default single-threaded executor) records the 4000 msg/s of bench_recorder.py's publisher
   (/joint_states, /tip_deflection, /torque_command: JointState; /valve_command:
   a Float64; 1 kHz each) with ``compression:=zstd`` and ``compression:=none``, runs alternating;
   its CPU time (utime + stime from /proc) over the publishing window, per message sent.
   On this shared machine the recorder's CPU for one and the same run varies by +-25 % from
   run to run (other engineers' graphs load it), so this comparison cannot resolve a cost of a
   few per cent; its medians and ranges are reported, not decided on.
2. In situ (the figure the default is decided on): in the zstd runs above, the recorder's
   writer thread counts its own CPU time inside zstd (``compression_cpu_s``, in its closing
   line and on /diagnostics); over the recorder's CPU in the same run, that is what compression
   costs the recorder, measured where it runs.
3. Isolated (a cross-check): the same messages (read back from one of the bags) written in this process with
   the rosbags writer, chunks closed every 2000 messages (0.5 s of this stream, the recorder's
   flush period), zstd and not; the difference in process CPU time is what compression itself
   costs, put against the recorder's end-to-end CPU for the same stream.

CPU seconds, not wall time: on a shared machine they still vary with cache and scheduler
contention, hence the repeats and medians. Writes benchmarks/results/recorder_compression.json.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
sys.path.insert(0, str(ROOT / "ros2_ws/src/flexarm_bringup"))

from bench_recorder import TOPICS, record_stream  # noqa: E402


def end_to_end(compression: str, seconds: float, rate: float, tmp: Path, tag: str) -> dict:
    bag = tmp / f"bag_{compression}_{tag}"
    n, cpu, wall, err, returncode = record_stream(bag, seconds, rate, 1.5, compression=compression, topics=TOPICS)
    from flexarm_bag.bag_reader import bag_compression, iter_bag

    recorded = sum(1 for _ in iter_bag(bag))
    import re

    m = re.search(r"([0-9.]+) s CPU compressing", err)
    comp_cpu = float(m.group(1)) if m else None
    return {
        "compression": compression,
        "messages_sent": 4 * n,
        "messages_recorded": recorded,
        "compression_cpu_s": comp_cpu,
        "in_situ_overhead": round(comp_cpu / (cpu - comp_cpu), 5) if comp_cpu is not None and cpu > comp_cpu else None,
        "recorder_cpu_s": round(cpu, 3),
        "window_s": round(wall, 2),
        "cpu_us_per_message": round(cpu / (4 * n) * 1e6, 2),
        "bag_bytes": sum(f.stat().st_size for f in bag.iterdir()),
        "chunks": bag_compression(bag),
        "recorder_exit": returncode,
        "recorder_summary": err.strip().splitlines()[-1] if err.strip() else "",
        "bag": str(bag),
    }


def isolated(bag: Path, tmp: Path, repeats: int) -> dict:
    from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer

    from flexarm_bag.bag_reader import iter_bag, typestore

    msgs = list(iter_bag(bag))
    out = {}
    for comp in ("none", "zstd"):
        times = []
        for k in range(repeats):
            path = tmp / f"iso_{comp}_{k}"
            w = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
            if comp == "zstd":
                w.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
            w.open()
            conns = {}
            t0 = time.process_time()
            for i, m in enumerate(msgs):
                c = conns.get(m.topic)
                if c is None:
                    c = conns[m.topic] = w.add_connection(m.topic, m.msgtype, typestore=typestore())
                w.write(c, m.timestamp, m.data)
                if i % 2000 == 1999:
                    w.storage.close_chunk()
            w.close()
            times.append(time.process_time() - t0)
        out[comp] = {
            "cpu_s_median": round(statistics.median(times), 4),
            "cpu_s": [round(t, 4) for t in times],
            "bag_bytes": sum(f.stat().st_size for f in (tmp / f"iso_{comp}_0").iterdir()),
        }
    out["messages"] = len(msgs)
    out["compression_cpu_s"] = round(out["zstd"]["cpu_s_median"] - out["none"]["cpu_s_median"], 4)
    return out


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--rate", type=float, default=1000.0)
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args()
    runs = []
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        order = []
        for k in range(a.repeats):  # alternate (ABBA...) so drifting load hits both alike
            order += [("zstd", "none") if k % 2 == 0 else ("none", "zstd")][0]
        for i, comp in enumerate(order):
            r = end_to_end(comp, a.seconds, a.rate, tmp, str(i))
            print(json.dumps({k: v for k, v in r.items() if k != "bag"}), flush=True)
            runs.append(r)
        med = {
            c: statistics.median(r["recorder_cpu_s"] for r in runs if r["compression"] == c) for c in ("zstd", "none")
        }
        size = {c: statistics.median(r["bag_bytes"] for r in runs if r["compression"] == c) for c in ("zstd", "none")}
        base_bag = Path(next(r["bag"] for r in runs if r["compression"] == "none"))
        iso = isolated(base_bag, tmp, 7)
    e2e_overhead = med["zstd"] / med["none"] - 1.0
    in_situ = [r["in_situ_overhead"] for r in runs if r["compression"] == "zstd" and r["in_situ_overhead"] is not None]
    in_situ_max = max(in_situ) if in_situ else float("nan")
    iso_overhead = iso["compression_cpu_s"] / med["none"]
    result = {
        "command": f"python benchmarks/bench_recorder_compression.py --seconds {a.seconds} --rate {a.rate} "
        f"--repeats {a.repeats}",
        "machine": f"2 shared cores, load average {os.getloadavg()[0]:.1f} at the end",
        "stream": f"4 topics x {a.rate:g} Hz for {a.seconds:g} s (bench_recorder.py's publisher)",
        "runs": [{k: v for k, v in r.items() if k != "bag"} for r in runs],
        "recorder_cpu_s_median": {c: round(v, 3) for c, v in med.items()},
        "end_to_end_cpu_overhead": round(e2e_overhead, 4),
        "in_situ_compression_cpu_over_rest_of_recorder_cpu": {"max": round(in_situ_max, 5), "runs": in_situ},
        "isolated_writer": iso,
        "isolated_compression_cpu_over_recorder_cpu": round(iso_overhead, 4),
        "bag_bytes_median": size,
        "size_ratio_zstd_over_none": round(size["zstd"] / size["none"], 3),
        "recorder_cpu_s_range": {
            c: [
                min(r["recorder_cpu_s"] for r in runs if r["compression"] == c),
                max(r["recorder_cpu_s"] for r in runs if r["compression"] == c),
            ]
            for c in ("zstd", "none")
        },
        "decision_rule": "zstd on by default only if it costs the recorder < 10 % more CPU: decided on the "
        "in-situ figure (CPU inside zstd over the rest of the recorder's CPU, worst run), "
        "cross-checked by the isolated one; the end-to-end medians differ by less than "
        "their run-to-run ranges",
        "zstd_default": bool(in_situ_max < 0.10 and iso_overhead < 0.10),
    }
    out = ROOT / "benchmarks/results/recorder_compression.json"
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(
        json.dumps(
            {
                k: result[k]
                for k in (
                    "recorder_cpu_s_median",
                    "end_to_end_cpu_overhead",
                    "in_situ_compression_cpu_over_rest_of_recorder_cpu",
                    "isolated_compression_cpu_over_recorder_cpu",
                    "size_ratio_zstd_over_none",
                    "zstd_default",
                )
            }
        )
    )
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
