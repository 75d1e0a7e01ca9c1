"""Planner benchmarks: training throughput and policy inference latency.

    .venv/bin/python benchmarks/bench_planner.py [--quick]

* env steps/s: the batched VecEnv (n arms, each step = 100 PDE-loop samples
  of 1 ms) under random actions, and the single gymnasium env;
* gradient steps/s: SB3 SAC updates (batch 128, 256x256 MLPs, one torch
  thread) on a filled replay buffer;
* SAC training steps/s end to end (collection + updates with the paper
  config's train_freq/gradient_steps);
* policy inference latency, batch 1, one thread: onnxruntime vs torch eager,
  p50/p99 over many calls, on the shipped policy (or, if absent, a freshly
  exported network of the same shape).

Prints the figures and writes benchmarks/results/planner.json.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
for _p in sorted((ROOT / "ros2_ws" / "src").glob("*")):
    if (_p / "package.xml").exists() and str(_p) not in sys.path:
        sys.path.insert(0, str(_p))


def bench_env(n_envs: int, vec_steps: int, n_modes: int) -> dict:
    from flexarm_planner.env import FlexArmEnv, FlexArmVecEnv

    rng = np.random.default_rng(0)
    v = FlexArmVecEnv(n_envs, {"n_modes": n_modes}, seed=0)
    v.reset()
    v.step(rng.uniform(-1, 1, (n_envs, 1)))
    t = time.perf_counter()
    for _ in range(vec_steps):
        v.step(rng.uniform(-1, 1, (n_envs, 1)))
    dt = time.perf_counter() - t
    e = FlexArmEnv({"n_modes": n_modes})
    e.reset(seed=0)
    t1 = time.perf_counter()
    for _ in range(vec_steps):
        _, _, term, trunc, _ = e.step(rng.uniform(-1, 1, 1))
        if term or trunc:
            e.reset()
    dt1 = time.perf_counter() - t1
    return {
        "n_envs": n_envs,
        "n_modes": n_modes,
        "vec_env_steps_per_s": n_envs * vec_steps / dt,
        "vec_step_ms": 1e3 * dt / vec_steps,
        "single_env_steps_per_s": vec_steps / dt1,
        "plant_samples_per_env_step": 100,
    }


def bench_sac(n_envs: int, grad_steps: int, n_modes: int) -> dict:
    import torch
    from stable_baselines3 import SAC

    from flexarm_planner.env import FlexArmVecEnv

    torch.set_num_threads(1)
    env = FlexArmVecEnv(n_envs, {"n_modes": n_modes}, seed=0)
    model = SAC(
        "MlpPolicy",
        env,
        batch_size=128,
        buffer_size=20000,
        learning_rate=1e-4,
        gamma=0.99,
        tau=1e-3,
        learning_starts=500,
        train_freq=1,
        gradient_steps=2,
        policy_kwargs={"net_arch": [256, 256]},
        seed=0,
        device="cpu",
        verbose=0,
    )
    model.learn(total_timesteps=1000)  # fills the buffer past learning_starts
    model.train(gradient_steps=10, batch_size=128)
    t = time.perf_counter()
    model.train(gradient_steps=grad_steps, batch_size=128)
    g = grad_steps / (time.perf_counter() - t)
    n0 = model.num_timesteps
    t = time.perf_counter()
    model.learn(total_timesteps=50 * n_envs, reset_num_timesteps=False)
    e2e = (model.num_timesteps - n0) / (time.perf_counter() - t)
    return {
        "gradient_steps_per_s": g,
        "train_env_steps_per_s_end_to_end": e2e,
        "train_config": {
            "n_envs": n_envs,
            "train_freq": 1,
            "gradient_steps": 2,
            "batch_size": 128,
            "net_arch": [256, 256],
            "torch_threads": 1,
        },
    }


def bench_inference(calls: int) -> dict:
    import torch

    from flexarm_planner import observation as obsmod
    from flexarm_planner.policy import (
        OnnxPolicy,
        TorchPolicy,
        build_deployed_actor,
        default_policy_stem,
        load_metadata,
        policy_task,
        save_policy,
    )

    torch.set_num_threads(1)
    stem = default_policy_stem()
    source = str(stem)
    if not stem.with_suffix(".json").exists():
        tmp = Path(tempfile.mkdtemp()) / "bench_policy"
        save_policy(build_deployed_actor([256, 256]).eval(), [256, 256], "relu", tmp, {"note": "benchmark"})
        stem, source = tmp, "random weights, 256x256 (no shipped policy)"
    _, meta = load_metadata(stem)
    _, offset, scale = obsmod.spec(policy_task(meta))
    pols = {
        "onnxruntime": OnnxPolicy(stem.with_suffix(".onnx"), width=len(offset)),
        "torch": TorchPolicy(stem.with_suffix(".pt"), meta),
    }
    rng = np.random.default_rng(0)
    states = (offset + scale * rng.uniform(-1, 1, (calls, len(offset)))).astype(np.float32)
    out = {"policy": source, "net_arch": meta.get("net_arch"), "batch": 1, "threads": 1, "calls": calls}
    for name, pol in pols.items():
        for s in states[:50]:
            pol(s[None])
        lat = np.empty(calls)
        for i, s in enumerate(states):
            t = time.perf_counter()
            pol(s[None])
            lat[i] = time.perf_counter() - t
        out[name] = {
            "p50_us": float(np.percentile(lat, 50) * 1e6),
            "p99_us": float(np.percentile(lat, 99) * 1e6),
            "max_us": float(lat.max() * 1e6),
        }
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer repetitions")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "planner.json")
    args = ap.parse_args(argv)
    q = args.quick
    res = {
        "benchmark": "planner",
        "host": {
            "cpus": os.cpu_count(),
            "python": platform.python_version(),
            "machine": platform.machine(),
            "load_avg_at_start": os.getloadavg(),
        },
        "time_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    res["env"] = [bench_env(n, 20 if q else 60, m) for n, m in ((1, 3), (8, 3), (16, 3), (8, 4))]
    for r in res["env"]:
        print(
            f"env  n_envs={r['n_envs']:2d} n_modes={r['n_modes']}: {r['vec_env_steps_per_s']:7.0f} env steps/s "
            f"({r['vec_step_ms']:.1f} ms per vectorised step; single env {r['single_env_steps_per_s']:.0f}/s)"
        )
    res["sac"] = bench_sac(8, 100 if q else 400, 3)
    print(
        f"sac  {res['sac']['gradient_steps_per_s']:.0f} gradient steps/s, "
        f"{res['sac']['train_env_steps_per_s_end_to_end']:.0f} env steps/s end to end (8 envs, 2 grad steps/step)"
    )
    res["inference"] = bench_inference(500 if q else 5000)
    for k in ("onnxruntime", "torch"):
        r = res["inference"][k]
        print(f"infer {k:11s}: p50 {r['p50_us']:.1f} us, p99 {r['p99_us']:.1f} us")
    res["host"]["load_avg_at_end"] = os.getloadavg()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(res, indent=2) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
