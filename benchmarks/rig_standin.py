#!/usr/bin/env python3
"""The rig's devices without its physics: what the rig deployment (no plant) reads, for timing it.

    .venv/bin/python benchmarks/rig_standin.py --can-port P --tracker-port Q [--theta-deg 45]

A socketcand server sends the load-cell and encoder frames every millisecond and a TCP stream the
tracker's lines at the plant's tracker rate, as the rig's bus and laser tracker do, stamped with
this host's clock. The values are the plant's own sensor model (``flexarm_sim`` PlantCore.sample,
noise included) for the arm held at rest at ``--theta-deg``: the state is never advanced, so no
physics runs. The controller's command frames reach the drive's model, which never moves the arm. On the rig
this work is done by the hardware; here it costs a share of a core, which the benchmark reports
beside the graph's. Prints ``READY`` once both servers listen; SIGINT/SIGTERM ends it with a
line of counts.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import signal
import sys
import threading
import time

from flexarm_node.config_params import from_parameters, package_file, param_specs, read_params_files
from flexarm_node.realtime import make_current_thread_realtime, make_other_threads_realtime
from flexarm_sim.config import PlantConfig
from flexarm_sim.rig import PlantRig


def plant_config(can_port: int, tracker_port: int, theta_deg: float, seed: int) -> PlantConfig:
    """The shipped plant.yaml's settings (real time), at rest at ``theta_deg``, on these ports."""
    base = PlantConfig()
    files = [package_file("flexarm_sim", "config/plant.yaml")]
    specs = param_specs(base)
    cfg = from_parameters(base, {k: v for k, v in read_params_files(files, "plant").items() if k in specs})
    return dataclasses.replace(
        cfg,
        theta0=math.radians(theta_deg),
        seed=seed,
        timing="realtime",
        can=dataclasses.replace(cfg.can, port=can_port),
        tracker=dataclasses.replace(cfg.tracker, port=tracker_port),
    )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--can-port", type=int, required=True)
    ap.add_argument("--tracker-port", type=int, required=True)
    ap.add_argument("--theta-deg", type=float, default=45.0, help="the arm's angle at rest [deg]")
    ap.add_argument("--seed", type=int, default=0, help="the sensor noise's seed")
    ap.add_argument(
        "--rt-priority",
        type=int,
        default=0,
        help="SCHED_FIFO priority of the send loop (its servers' threads 15 below); 0: SCHED_OTHER. "
        "The rig's devices do not share the PC's cores: above the controller's loop, they keep their time",
    )
    args = ap.parse_args(argv)
    cfg = plant_config(args.can_port, args.tracker_port, args.theta_deg, args.seed)
    rig = PlantRig(cfg)
    rig.start()
    if args.rt_priority > 0:
        for res in (make_other_threads_realtime(args.rt_priority - 15), make_current_thread_realtime(args.rt_priority)):
            for line in res.refused:
                print(f"rig_standin: {line}", file=sys.stderr, flush=True)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    print(f"READY can {rig.bus.port} tracker {rig.tracker_tcp.port}", flush=True)
    dt, decimation = cfg.dt, cfg.tracker.decimation
    t0_perf, t0_wall = time.perf_counter(), time.time()
    k = late = 0
    try:
        while not stop.is_set():
            due = t0_perf + k * dt
            now = time.perf_counter()
            if due > now:
                time.sleep(due - now)
            elif now - due > dt:
                late += 1
            frames, line, _ = rig.core.sample(t0_wall + k * dt)  # the sensors' model; the state stays
            for can_id, data in frames:
                rig.bus.send_frame(can_id, data, t0_wall + k * dt)
            if line is not None and k % decimation == 0:
                rig.tracker_tcp.send(line)
            k += 1
    finally:
        rig.close()
        counts = f"{rig.core.stats.command_frames} command frames ({rig.bus.stats.bad_commands} bad)"
        print(f"rig_standin: {k} ticks, {late} late by > {dt * 1e3:g} ms, {counts}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
