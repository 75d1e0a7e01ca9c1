"""SAC trainers compared: SB3 on torch (the reference) against sbx on JAX (issue 13, deliverable 3).

    <a venv with sbx-rl>/bin/python benchmarks/bench_sac_trainers.py [--quick] [options]

Not run by CI, nor in the project's .venv (it has no sbx): make a venv of its own with
sbx-rl==0.28.0, torch==2.13.0 (the CPU wheel), stable_baselines3 at the version in
requirements.txt, numpy, scipy, pyyaml, gymnasium (and onnx, onnxruntime, onnxscript for the
ONNX leg of the export check). Without sbx it exits 2 and says so.

Both trainers run on the same task and settings: ``FlexArmVecEnv`` with the ``env:`` section of
config/sac_residual.yaml and ``train.n_envs`` arms, the ``sac:`` section as ``flexarm train``
passes it to SB3 (batch, net_arch, gamma, lr, tau, buffer, train_freq, gradient_steps,
ent_coef, target_entropy, learning_starts); torch on ``sac.torch_threads`` threads as train.py
sets it, XLA on one thread too unless ``--jax-threads default``.

* gradient steps/s: a replay buffer pre-filled with N random transitions (the same for both),
  then K gradient steps, in calls of ``sac.gradient_steps`` as training makes them (and, for
  reference, one call of K);
* end-to-end training transitions/s: ``learn()`` of M transitions (collection on the real env +
  updates), beside the env alone under random actions (the ceiling of any trainer speed-up);
* the machine is shared (2 cores): the timing blocks are interleaved (SB3, sbx, SB3, sbx, ...),
  the ratio sbx/SB3 is taken per adjacent pair and its median reported, with wall and CPU time;
* equal samples: both trained from seed 0 for the same T transitions (after the same
  ``train.demonstrations`` transitions of the reference, collected once and added to both
  buffers, as ``flexarm train`` seeds its buffer), then the deterministic policy on a fixed
  seeded set of evaluation episodes (one per arm of a VecEnv seeded ``--eval-seed``): mean
  return and reach rate; the zero residual (the ZVD reference alone) for scale;
* export: the trained sbx actor into the deployed torch module
  (:mod:`flexarm_planner.sbx_export`: normalisation, tanh and scaling inside), compared with
  the jax actor's deterministic action on 1000 random states, then exported to ONNX
  (``policy.save_policy``) and compared again through onnxruntime.

Writes benchmarks/results/sac_trainers.json (machine facts, load averages, versions).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
for _p in sorted((ROOT / "ros2_ws" / "src").glob("*")):
    if (_p / "package.xml").exists() and str(_p) not in sys.path:
        sys.path.insert(0, str(_p))

CONFIG = ROOT / "ros2_ws" / "src" / "flexarm_planner" / "config" / "sac_residual.yaml"
PARITY_TOL = 1e-5  # rad/s, as flexarm train's ONNX/torch check
XLA_ONE_THREAD = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
LIBS = ("sb3", "sbx")


# --------------------------------------------------------------------------- setup
def set_jax_threads(mode: str) -> None:
    """Before jax is imported: one XLA CPU thread (as torch has one) or XLA's default."""
    if mode == "1":
        flags = os.environ.get("XLA_FLAGS", "")
        if "xla_cpu_multi_thread_eigen" not in flags:
            os.environ["XLA_FLAGS"] = (flags + " " + XLA_ONE_THREAD).strip()


def have_sbx() -> str | None:
    """None if sbx and jax import, else the reason."""
    try:
        import jax  # noqa: F401
        import sbx  # noqa: F401
    except ImportError as exc:
        return str(exc)
    return None


def load_settings(path: Path = CONFIG) -> dict:
    """The config as flexarm train reads it: SAC kwargs, net_arch, threads, env config, n_envs."""
    from flexarm_planner.config import load_training_config
    from flexarm_planner.env import EnvConfig

    cfg = load_training_config(path)
    sac = dict(cfg["sac"])
    threads = int(sac.pop("torch_threads", 1))
    net_arch = list(sac.pop("net_arch", [256, 256]))
    env = EnvConfig.from_dict(cfg["env"])
    import dataclasses

    return {
        "config": str(path.relative_to(ROOT)),
        "sac_kwargs": sac,
        "net_arch": net_arch,
        "torch_threads": threads,
        "env": dataclasses.asdict(env),
        "n_envs": int(cfg["train"].get("n_envs", 16)),
        "seed": int(cfg["train"].get("seed", 0)),
        "demonstrations": int(cfg["train"].get("demonstrations", 0)),
    }


def make_model(lib: str, env, st: dict, seed: int):
    from stable_baselines3.common.logger import configure

    if lib == "sb3":
        import torch
        from stable_baselines3 import SAC

        torch.set_num_threads(st["torch_threads"])
    else:
        from sbx import SAC
    model = SAC(
        "MlpPolicy",
        env,
        policy_kwargs={"net_arch": st["net_arch"]},
        seed=seed,
        device="cpu",
        verbose=0,
        **st["sac_kwargs"],
    )
    model.set_logger(configure(None, []))  # train() outside learn() needs a logger
    return model


def fill_random(model, n: int, seed: int) -> None:
    """n random transitions (uniform states and actions in their boxes) into the buffer."""
    rng = np.random.default_rng(seed)
    ne = model.n_envs
    obs_dim = model.observation_space.shape[0]
    for _ in range(max(1, n // ne)):
        obs = rng.uniform(-1, 1, (ne, obs_dim)).astype(np.float32)
        nxt = rng.uniform(-1, 1, (ne, obs_dim)).astype(np.float32)
        act = rng.uniform(-1, 1, (ne, 1)).astype(np.float32)
        rew = rng.normal(0, 1, ne).astype(np.float32)
        done = rng.random(ne) < 0.005
        model.replay_buffer.add(obs, nxt, act, rew, done, [{} for _ in range(ne)])


# --------------------------------------------------------------------------- timing
def _timed(fn) -> tuple[float, float]:
    w0, c0 = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - w0, time.process_time() - c0


def grad_block(model, k: int, per_call: int, batch: int) -> dict:
    calls = max(1, k // per_call)

    def run():
        for _ in range(calls):
            model.train(gradient_steps=per_call, batch_size=batch)

    wall, cpu = _timed(run)
    n = calls * per_call
    return {"steps": n, "wall_s": wall, "cpu_s": cpu, "per_s": n / wall, "per_cpu_s": n / max(cpu, 1e-9)}


def learn_block(model, m: int) -> dict:
    n0 = model.num_timesteps
    wall, cpu = _timed(lambda: model.learn(total_timesteps=m, reset_num_timesteps=False))
    n = model.num_timesteps - n0
    return {"transitions": n, "wall_s": wall, "cpu_s": cpu, "per_s": n / wall, "per_cpu_s": n / max(cpu, 1e-9)}


def env_block(env, m: int, rng) -> dict:
    steps = max(1, m // env.num_envs)

    def run():
        for _ in range(steps):
            env.step(rng.uniform(-1, 1, (env.num_envs, 1)).astype(np.float32))

    wall, cpu = _timed(run)
    n = steps * env.num_envs
    return {"transitions": n, "wall_s": wall, "cpu_s": cpu, "per_s": n / wall, "per_cpu_s": n / max(cpu, 1e-9)}


def _pairs_summary(blocks: list[dict], key: str = "per_s") -> dict:
    sb3 = [b["sb3"][key] for b in blocks]
    sbx = [b["sbx"][key] for b in blocks]
    ratios = [x / y for x, y in zip(sbx, sb3)]
    return {
        "sb3_median": statistics.median(sb3),
        "sbx_median": statistics.median(sbx),
        "ratio_sbx_over_sb3_per_pair": ratios,
        "ratio_median": statistics.median(ratios),
        "ratio_min": min(ratios),
        "ratio_max": max(ratios),
    }


def run_timing(st: dict, args) -> dict:
    from flexarm_planner.env import FlexArmVecEnv

    n_envs, seed = st["n_envs"], st["seed"]
    batch, gs = int(st["sac_kwargs"]["batch_size"]), int(st["sac_kwargs"]["gradient_steps"])
    envs = {lib: FlexArmVecEnv(n_envs, st["env"], seed=seed) for lib in LIBS}
    models = {lib: make_model(lib, envs[lib], st, seed) for lib in LIBS}
    for lib in LIBS:
        fill_random(models[lib], args.prefill, seed)
    # Warm-up (sbx compiles one program per gradient_steps value), not timed.
    for lib in LIBS:
        models[lib].train(gradient_steps=gs, batch_size=batch)
        models[lib].train(gradient_steps=args.grad_steps, batch_size=batch)
        grad_block(models[lib], 8 * gs, gs, batch)
    out: dict = {"prefill_random_transitions": args.prefill, "pairs": args.pairs}
    # (a) gradient steps/s, in training's calls of `gradient_steps`, and one call of K.
    for label, per_call in ((f"calls_of_{gs}", gs), (f"one_call_of_{args.grad_steps}", args.grad_steps)):
        blocks = []
        for p in range(args.pairs):
            blk = {lib: grad_block(models[lib], args.grad_steps, per_call, batch) for lib in LIBS}
            blocks.append(blk)
            print(
                f"grad  pair {p} ({label}): SB3 {blk['sb3']['per_s']:6.0f}/s  sbx {blk['sbx']['per_s']:6.0f}/s  "
                f"ratio {blk['sbx']['per_s'] / blk['sb3']['per_s']:.2f}  (load {os.getloadavg()[0]:.1f})",
                flush=True,
            )
        out[f"gradient_steps_{label}"] = {
            "blocks": blocks,
            "wall": _pairs_summary(blocks),
            "cpu": _pairs_summary(blocks, "per_cpu_s"),
        }
    # (b) end to end: learn() on the real env (warm-up past learning_starts first), env alone.
    for lib in LIBS:
        models[lib].learn(
            total_timesteps=int(st["sac_kwargs"].get("learning_starts", 0)) + 4 * n_envs, reset_num_timesteps=False
        )
    rng = np.random.default_rng(seed + 5)
    benv = FlexArmVecEnv(n_envs, st["env"], seed=seed + 3)
    benv.reset()
    blocks = []
    for p in range(args.pairs):
        blk = {"env_random": env_block(benv, args.learn_steps, rng)}
        for lib in LIBS:
            blk[lib] = learn_block(models[lib], args.learn_steps)
        blocks.append(blk)
        print(
            f"learn pair {p}: SB3 {blk['sb3']['per_s']:6.0f} transitions/s  sbx {blk['sbx']['per_s']:6.0f}/s  "
            f"ratio {blk['sbx']['per_s'] / blk['sb3']['per_s']:.2f}  env alone {blk['env_random']['per_s']:6.0f}/s  "
            f"(load {os.getloadavg()[0]:.1f})",
            flush=True,
        )
    env_rates = [b["env_random"]["per_s"] for b in blocks]
    out["learn_end_to_end"] = {
        "transitions_per_block": args.learn_steps,
        "blocks": blocks,
        "wall": _pairs_summary(blocks),
        "cpu": _pairs_summary(blocks, "per_cpu_s"),
        "env_alone_median_per_s": statistics.median(env_rates),
        "env_share_of_sb3_wall_median": statistics.median(
            [b["sb3"]["per_s"] / b["env_random"]["per_s"] for b in blocks]
        ),
    }
    return out


# --------------------------------------------------------------------------- equal samples
class _Recorder:
    """Stands in for a model in train.prefill_with_demonstrations: keeps what it adds."""

    class _Buf:
        def __init__(self):
            self.rows = []

        def add(self, obs, next_obs, action, reward, done, infos):
            self.rows.append(
                (obs.copy(), next_obs.copy(), np.array(action), np.array(reward), np.array(done), list(infos))
            )

    def __init__(self):
        self.replay_buffer = self._Buf()


def collect_demonstrations(st: dict, n: int) -> tuple[list, dict]:
    from flexarm_planner.env import FlexArmVecEnv
    from flexarm_planner.train import prefill_with_demonstrations

    rec = _Recorder()
    env = FlexArmVecEnv(st["n_envs"], st["env"], seed=st["seed"])
    info = prefill_with_demonstrations(rec, env, n, st["seed"]) if n > 0 else {"transitions": 0}
    return rec.replay_buffer.rows, info


def evaluate(predict, env_cfg: dict, n: int, seed: int) -> dict:
    """The first episode of each of n arms (VecEnv seeded ``seed``), deterministic actions."""
    from flexarm_planner.env import FlexArmVecEnv

    env = FlexArmVecEnv(n, env_cfg, seed=seed)
    obs = env.reset()
    ret = [None] * n
    reached = [False] * n
    for _ in range(int(env_cfg["max_episode_steps"]) + 1):
        obs, _, dones, infos = env.step(predict(obs))
        for i in np.flatnonzero(dones):
            if ret[i] is None:
                ret[i] = float(infos[i]["episode"]["r"])
                reached[i] = bool(infos[i]["is_success"])
        if all(r is not None for r in ret):
            break
    return {
        "episodes": n,
        "seed": seed,
        "mean_return": float(np.mean(ret)),
        "reach_rate": float(np.mean(reached)),
        "returns": ret,
    }


def parity_states(task: str, n: int = 1000, seed: int = 1) -> np.ndarray:
    """Raw states spanning (and exceeding) the training range, as policy.parity draws them."""
    from flexarm_planner import observation as obsmod

    _, offset, scale = obsmod.spec(task)
    rng = np.random.default_rng(seed)
    return (offset + scale * rng.uniform(-1.5, 1.5, size=(n, len(offset)))).astype(np.float32)


def train_worker(lib: str, st: dict, total: int, demos: list, eval_n: int, eval_seed: int, jax_threads: str) -> dict:
    """One trainer's equal-samples run (a process of its own)."""
    set_jax_threads(jax_threads)
    from flexarm_planner import observation as obsmod
    from flexarm_planner.env import FlexArmVecEnv

    seed = st["seed"]
    # As flexarm train: the demonstrations came from the env seeded `seed`, learning uses seed + 1.
    env = FlexArmVecEnv(st["n_envs"], st["env"], seed=seed + 1)
    model = make_model(lib, env, st, seed)
    for row in demos:
        model.replay_buffer.add(*row)
    wall, cpu = _timed(lambda: model.learn(total_timesteps=total))
    res = {
        "lib": lib,
        "transitions": int(model.num_timesteps),
        "gradient_steps": int(model._n_updates),
        "wall_s": wall,
        "cpu_s": cpu,
        "train_last_episodes_mean_return": float(np.mean([e["r"] for e in model.ep_info_buffer]))
        if model.ep_info_buffer
        else None,
        "train_last_episodes_success_rate": float(np.mean(model.ep_success_buffer))
        if model.ep_success_buffer
        else None,
        "eval": evaluate(lambda o: model.predict(o, deterministic=True)[0], st["env"], eval_n, eval_seed),
    }
    if lib == "sbx":
        import jax
        from sbx.common.policies import BaseJaxPolicy

        task = st["env"]["task"]
        s = parity_states(task)
        x = obsmod.normalise(s, task)
        res["actor_params"] = jax.tree_util.tree_map(np.asarray, model.policy.actor_state.params)
        res["activation"] = getattr(model.policy.activation_fn, "__name__", "relu")
        # The jax actor's deterministic action (tanh of the mean) and sbx's own predict().
        res["parity_jax_mode"] = np.asarray(BaseJaxPolicy.select_action(model.policy.actor_state, x))
        res["parity_jax_predict"] = model.predict(x, deterministic=True)[0]
    return res


def export_check(res_sbx: dict, st: dict) -> dict:
    """sbx actor -> deployed torch module -> ONNX; max |diff| on 1000 random states [rad/s]."""
    import torch

    from flexarm_planner.sbx_export import deployed_actor_from_sbx_params

    task = st["env"]["task"]
    scale = math.radians(
        st["env"]["residual_scale_deg_s"] if task == "residual_zvd" else st["env"]["theta_dot_max_deg_s"]
    )
    dep, net_arch, act = deployed_actor_from_sbx_params(res_sbx["actor_params"], res_sbx["activation"], scale, task)
    s = parity_states(task)
    with torch.inference_mode():
        out_t = dep(torch.as_tensor(s)).numpy()
    jax_mode = np.asarray(res_sbx["parity_jax_mode"]).reshape(out_t.shape) * scale
    jax_pred = np.asarray(res_sbx["parity_jax_predict"]).reshape(out_t.shape) * scale
    r = {
        "states": len(s),
        "net_arch": net_arch,
        "activation": act,
        "scale_rad_s": scale,
        "torch_vs_jax_mode_max_abs_rad_s": float(np.max(np.abs(out_t - jax_mode))),
        "torch_vs_sbx_predict_max_abs_rad_s": float(np.max(np.abs(out_t - jax_pred))),
        "tolerance_rad_s": PARITY_TOL,
    }
    try:
        import onnxruntime  # noqa: F401

        from flexarm_planner.policy import OnnxPolicy, parity, save_policy

        with tempfile.TemporaryDirectory() as tmp:
            stem = Path(tmp) / "sbx_policy"
            meta = save_policy(dep, net_arch, act, stem, {"note": "bench_sac_trainers: sbx actor"})
            r["onnx_exporter"] = meta["onnx_exporter"]
            r["onnx_vs_torch_max_abs_rad_s"] = parity(dep, stem.with_suffix(".onnx"), n=1000, seed=1)
            out_o = OnnxPolicy(stem.with_suffix(".onnx"), width=s.shape[1])(s)
            r["onnx_vs_jax_mode_max_abs_rad_s"] = float(np.max(np.abs(out_o - jax_mode)))
            import onnx

            ops = sorted({n.op_type for n in onnx.load(str(stem.with_suffix(".onnx"))).graph.node})
            r["onnx_ops"] = ops
    except ImportError as exc:
        r["onnx"] = f"skipped: {exc}"
    keys = [k for k in r if k.endswith("_max_abs_rad_s")]
    r["holds"] = all(r[k] <= PARITY_TOL for k in keys)
    return r


def run_equal(st: dict, args) -> dict:
    import multiprocessing as mp

    t0 = time.perf_counter()
    demos, demo_info = collect_demonstrations(st, args.demonstrations)
    print(f"equal: {demo_info} demonstration transitions in {time.perf_counter() - t0:.0f} s", flush=True)
    work = [(lib, st, args.equal_steps, demos, args.eval_episodes, args.eval_seed, args.jax_threads) for lib in LIBS]
    if args.sequential:
        results = [train_worker(*w) for w in work]
        zero = evaluate(lambda o: np.zeros((len(o), 1), np.float32), st["env"], args.eval_episodes, args.eval_seed)
    else:
        with mp.get_context("spawn").Pool(2) as pool:
            pending = [pool.apply_async(train_worker, w) for w in work]
            zero = evaluate(lambda o: np.zeros((len(o), 1), np.float32), st["env"], args.eval_episodes, args.eval_seed)
            results = [p.get() for p in pending]
    by = {r["lib"]: r for r in results}
    out = {
        "transitions": args.equal_steps,
        "seed": st["seed"],
        "demonstrations": demo_info,
        "concurrent": not args.sequential,
        "zero_residual_eval": zero,
    }
    for lib in LIBS:
        out[lib] = {k: v for k, v in by[lib].items() if not k.startswith(("actor_params", "parity_", "activation"))}
        e = by[lib]["eval"]
        print(
            f"equal {lib}: {by[lib]['transitions']} transitions, {by[lib]['gradient_steps']} gradient steps in "
            f"{by[lib]['wall_s']:.0f} s; eval mean return {e['mean_return']:.1f}, reach {e['reach_rate']:.2f}",
            flush=True,
        )
    print(f"equal zero residual: eval mean return {zero['mean_return']:.1f}, reach {zero['reach_rate']:.2f}")
    out["export"] = export_check(by["sbx"], st)
    print(f"export: {json.dumps(out['export'])}", flush=True)
    return out


# --------------------------------------------------------------------------- main
def versions() -> dict:
    from importlib import metadata

    v = {}
    for name in ("sbx-rl", "jax", "jaxlib", "flax", "optax", "torch", "stable_baselines3", "numpy", "gymnasium"):
        try:
            v[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            v[name] = None
    return v


def cpu_model() -> str:
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="small N/K/M/T (a smoke run)")
    ap.add_argument("--prefill", type=int, default=20000, help="N: random transitions in the buffer")
    ap.add_argument("--grad-steps", type=int, default=800, help="K: gradient steps per timing block")
    ap.add_argument("--learn-steps", type=int, default=1600, help="M: transitions per learn() block")
    ap.add_argument("--pairs", type=int, default=3, help="interleaved SB3/sbx pairs per measure")
    ap.add_argument("--equal-steps", type=int, default=30000, help="T: transitions of each equal-samples run")
    ap.add_argument("--demonstrations", type=int, default=None, help="default: the config's train.demonstrations")
    ap.add_argument("--eval-episodes", type=int, default=16)
    ap.add_argument("--eval-seed", type=int, default=12345)
    ap.add_argument("--jax-threads", choices=("1", "default"), default="1", help="XLA CPU threads")
    ap.add_argument("--sequential", action="store_true", help="equal-samples runs one after the other")
    ap.add_argument("--skip-timing", action="store_true")
    ap.add_argument("--skip-equal", action="store_true")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "sac_trainers.json")
    args = ap.parse_args(argv)
    set_jax_threads(args.jax_threads)
    missing = have_sbx()
    if missing:
        print(
            f"bench_sac_trainers: sbx is not installed here ({missing}); run it in a venv with sbx-rl "
            "(see the module docstring). Nothing measured.",
            file=sys.stderr,
        )
        return 2
    st = load_settings()
    if args.demonstrations is None:
        args.demonstrations = st["demonstrations"]
    if args.quick:
        args.prefill, args.grad_steps, args.learn_steps, args.pairs = 2000, 80, 320, 2
        args.equal_steps, args.demonstrations = 1600, min(args.demonstrations, 800)
    res: dict = {}
    res.update(
        {
            "benchmark": "sac_trainers",
            "command": "bench_sac_trainers.py " + " ".join(sys.argv[1:] if argv is None else argv),
            "time_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "host": {
                "cpus": os.cpu_count(),
                "cpu_model": cpu_model(),
                "python": platform.python_version(),
                "machine": platform.machine(),
                "note": "2 shared cores: other work ran beside it (see load averages)",
                "load_avg_at_start": list(os.getloadavg()),
            },
            "versions": versions(),
            "threads": {
                "torch": st["torch_threads"],
                "jax": args.jax_threads,
                "XLA_FLAGS": os.environ.get("XLA_FLAGS"),
            },
            "settings": {k: st[k] for k in ("config", "sac_kwargs", "net_arch", "n_envs", "seed", "env")},
            "quick": args.quick,
        }
    )

    def write():
        res["host"]["load_avg_at_end"] = list(os.getloadavg())
        # A part skipped keeps what another run (perhaps running beside this one) wrote meanwhile.
        if args.out.exists() and (args.skip_timing or args.skip_equal):
            old = json.loads(args.out.read_text())
            for part, skipped in (("timing", args.skip_timing), ("equal_samples", args.skip_equal)):
                if skipped and part in old:
                    res[part] = old[part]
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(res, indent=2, default=float) + "\n")

    if not args.skip_timing:
        load0 = list(os.getloadavg())
        res["timing"] = run_timing(st, args)
        res["timing"].update(command=res["command"], load_avg_before=load0, load_avg_after=list(os.getloadavg()))
        write()
        for k, v in res["timing"].items():
            if isinstance(v, dict) and "wall" in v:
                w = v["wall"]
                print(
                    f"{k}: SB3 {w['sb3_median']:.0f}/s, sbx {w['sbx_median']:.0f}/s, ratio median "
                    f"{w['ratio_median']:.2f} [{w['ratio_min']:.2f}, {w['ratio_max']:.2f}] "
                    f"(CPU-time ratio {v['cpu']['ratio_median']:.2f})"
                )
    if not args.skip_equal:
        load0 = list(os.getloadavg())
        res["equal_samples"] = run_equal(st, args)
        res["equal_samples"].update(command=res["command"], load_avg_before=load0, load_avg_after=list(os.getloadavg()))
    write()
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
