"""``flexarm train``: SAC (stable-baselines3) on the batched flexible-arm environment.

    flexarm train --config config/sac_paper.yaml --total-steps N --seed S --out runs/NAME [--resume]

Writes into ``--out``: ``progress.csv`` (SB3 logger: losses, entropy
coefficient, episode statistics), ``episodes.csv`` (one row per finished
episode), ``checkpoints/`` (model + replay buffer, every
``train.checkpoint_every`` transitions and on SIGINT/SIGTERM, written
atomically so a kill at any point leaves the last one intact),
``config.yaml`` (the resolved config), ``learning_curve.png`` and the
exported policy (``policy/sac_policy.{onnx,pt,json}`` or ``--policy-out``).
``--resume`` continues from the last checkpoint to the same total.

The export is the deterministic actor with normalisation, tanh and scaling
inside (:mod:`flexarm_planner.policy`); ONNX and torch must agree on 1000
random states (max |Δ| printed and stored in the metadata) or the command
fails.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from .config import dump_ros_params, load_training_config

PARITY_TOL = 1e-5  # rad/s; float32 MLP, identical weights


def _parse_value(text: str) -> Any:
    value = yaml.safe_load(text)
    if isinstance(value, str):
        try:  # YAML 1.1 reads "3e-4" (no dot) as a string
            return float(value)
        except ValueError:
            pass
    return value


def apply_overrides(cfg: dict, items: list[str]) -> dict:
    """``section.key=value`` overrides (YAML values)."""
    for item in items or []:
        if "=" not in item or "." not in item.split("=", 1)[0]:
            raise ValueError(f"override {item!r} is not section.key=value")
        key, value = item.split("=", 1)
        section, name = key.split(".", 1)
        if section not in cfg:
            raise ValueError(f"override {item!r}: unknown section {section!r}")
        cfg[section][name] = _parse_value(value)
    return cfg


#: What a training run imports (a policy's commit is "-dirty" if these differ from HEAD).
TRAINING_SOURCES = (
    "ros2_ws/src/flexarm_planner/flexarm_planner",
    "ros2_ws/src/flexarm_planner/config",
    "ros2_ws/src/flexarm_model/flexarm_model",
    "ros2_ws/src/flexarm_control/flexarm_control/laws.py",
)


def git_commit(repo_dir: Path) -> str:
    try:
        head = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=repo_dir, capture_output=True, text=True, timeout=10
        ).stdout.strip()
        # Dirty only if what training runs differs from HEAD (others may be editing nodes meanwhile).
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no", "--", *TRAINING_SOURCES],
            cwd=repo_dir,
            capture_output=True,
            text=True,
            timeout=10,
        ).stdout.strip()
        return (head or "unknown") + ("-dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def _callbacks():
    from stable_baselines3.common.callbacks import BaseCallback

    class TrainingCallback(BaseCallback):
        """Progress bar, episode CSV, periodic atomic checkpoints, stop on signal."""

        def __init__(self, out: Path, total: int, checkpoint_every: int, progress: bool) -> None:
            super().__init__()
            self.out = out
            self.total = int(total)
            self.checkpoint_every = int(checkpoint_every)
            self.progress = progress
            self.stop_requested = False
            self._t0 = time.monotonic()
            self._n0 = None
            self._last_ckpt = 0
            self._last_bar = 0.0
            new = not (out / "episodes.csv").exists()
            self._csv_file = open(out / "episodes.csv", "a", newline="")
            self._csv = csv.writer(self._csv_file)
            if new:
                self._csv.writerow(["timesteps", "wall_s", "return", "length", "reached", "failed"])
            self.recent: list[float] = []

        def _on_training_start(self) -> None:
            self._n0 = self.num_timesteps
            self._last_ckpt = self.num_timesteps

        def _on_step(self) -> bool:
            for info in self.locals.get("infos", []):
                ep = info.get("episode")
                if ep:
                    self._csv.writerow(
                        [
                            self.num_timesteps,
                            round(time.monotonic() - self._t0, 2),
                            ep["r"],
                            ep["l"],
                            int(info.get("is_success", False)),
                            int(info.get("failed", False)),
                        ]
                    )
                    self.recent = (self.recent + [ep["r"]])[-50:]
            if self.num_timesteps - self._last_ckpt >= self.checkpoint_every:
                self.save_checkpoint()
            if self.progress and time.monotonic() - self._last_bar > 2.0:
                self._bar()
            return not self.stop_requested

        def _bar(self) -> None:
            self._last_bar = time.monotonic()
            done = self.num_timesteps
            frac = min(done / max(self.total, 1), 1.0)
            rate = (done - (self._n0 or 0)) / max(time.monotonic() - self._t0, 1e-9)
            eta = (self.total - done) / rate if rate > 0 else float("inf")
            bar = "#" * int(30 * frac)
            mean = f"{np.mean(self.recent):9.1f}" if self.recent else "      n/a"
            sys.stderr.write(
                f"\r[{bar:<30}] {done:>9}/{self.total} {100 * frac:5.1f}% "
                f"{rate:7.0f} steps/s  ETA {eta / 60:6.1f} min  ep_return(50) {mean}"
            )
            sys.stderr.flush()

        def save_checkpoint(self) -> None:
            if not self._csv_file.closed:
                self._csv_file.flush()
            ck = self.out / "checkpoints"
            ck.mkdir(exist_ok=True)
            # Write-then-rename: a kill mid-save leaves the previous checkpoint.
            self.model.save(ck / "tmp_model.zip")
            self.model.save_replay_buffer(ck / "tmp_replay.pkl")
            os.replace(ck / "tmp_model.zip", ck / "model.zip")
            os.replace(ck / "tmp_replay.pkl", ck / "replay.pkl")
            (ck / "state.json").write_text(
                json.dumps(
                    {
                        "num_timesteps": int(self.num_timesteps),
                        "saved_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                    }
                )
                + "\n"
            )
            self._last_ckpt = self.num_timesteps

        def _on_training_end(self) -> None:
            if self.progress:
                self._bar()
                sys.stderr.write("\n")
            self._csv_file.close()

    return TrainingCallback


def plot_learning_curve(episodes_csv: Path, png: Path, title: str = "") -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = list(csv.DictReader(open(episodes_csv)))
    fig, ax = plt.subplots(figsize=(7, 4))
    if rows:
        t = np.array([float(r["timesteps"]) for r in rows])
        r = np.array([float(r["return"]) for r in rows])
        ax.plot(t, r, ".", ms=2, alpha=0.3, label="episode return")
        w = max(1, min(100, len(r) // 10))
        if len(r) >= w:
            ax.plot(t[w - 1 :], np.convolve(r, np.ones(w) / w, mode="valid"), "-", lw=2, label=f"mean of {w}")
        reached = np.array([int(r["reached"]) for r in rows])
        ax2 = ax.twinx()
        if len(reached) >= w:
            ax2.plot(t[w - 1 :], np.convolve(reached, np.ones(w) / w, mode="valid"), "g-", lw=1, label="reach rate")
        ax2.set_ylabel("reach rate")
        ax2.set_ylim(0, 1)
    ax.set_xlabel("environment steps (transitions)")
    ax.set_ylabel("episode return")
    ax.set_title(title or "SAC training")
    ax.legend(loc="lower right")
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)


def export_policy(model, stem: Path, metadata: dict) -> dict:
    """ONNX + torch weights + metadata; fails if ONNX and torch disagree on 1000 states."""
    from .policy import deployed_actor_from_sac, parity, save_policy

    env = (metadata.get("config") or {}).get("env") or {}
    task = str(env.get("task", "velocity"))
    # The output's scale: θ̇_max (the paper's task), the residual's bound or its increment's.
    if task == "residual_zvd":
        scale_deg_s = float(env.get("residual_increment_deg_s", 0.0)) or float(env.get("residual_scale_deg_s", 1.0))
    else:
        scale_deg_s = float(env.get("theta_dot_max_deg_s", 5.0))
    deployed, net_arch, act = deployed_actor_from_sac(model, math.radians(scale_deg_s), task)
    meta = save_policy(deployed, net_arch, act, stem, metadata)
    err = parity(deployed, stem.with_suffix(".onnx"), n=1000, seed=1)
    meta["onnx_torch_parity_max_abs_rad_s"] = err
    meta["onnx_torch_parity_states"] = 1000
    stem.with_suffix(".json").write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n")
    if not err <= PARITY_TOL:
        raise RuntimeError(f"ONNX and torch disagree: max |delta| = {err:.3g} rad/s > {PARITY_TOL}")
    return meta


def demonstration_action(obs: np.ndarray, T_s: np.ndarray, rate: np.ndarray) -> np.ndarray:
    """A smooth scripted planner in the policy's own terms (normalised state → action).

    a = a_prev + clip(clip(e_T/(T θ̇_max), ±1) − a_prev, ±rate), with a_prev read
    from the measured θ̇ (the PDE loop tracks θ̇_d closely): head for the target
    with a time constant T, never changing the command by more than ``rate``
    per step. It reaches most targets without ringing, which a random policy
    almost never does; its transitions seed the replay buffer
    (``train.demonstrations``) so the critic sees the reach bonus from the start.
    """
    from . import observation as obsmod

    raw = np.asarray(obs, dtype=float) * obsmod.SCALE + obsmod.OFFSET
    vmax = obsmod.SCALE[2]  # θ̇ is normalised by θ̇_max
    a_prev = np.clip(raw[:, 2] / vmax, -1.0, 1.0)
    want = np.clip(raw[:, 0] / (T_s * vmax), -1.0, 1.0)
    return np.clip(a_prev + np.clip(want - a_prev, -rate, rate), -1.0, 1.0)


def prefill_with_demonstrations(model, env, n_transitions: int, seed: int) -> dict:
    """Add ``n_transitions`` of :func:`demonstration_action` (each arm its own T, rate
    and a little noise, fresh per episode) to ``model.replay_buffer``, with SB3's
    own terminal-observation handling. Returns counts for the run record."""
    rng = np.random.default_rng(seed + 7919)
    n = env.num_envs
    residual = getattr(env, "cfg", None) is not None and env.cfg.task == "residual_zvd"
    draw = lambda k: (rng.uniform(2.0, 4.0, k), rng.uniform(0.03, 0.1, k), rng.uniform(0.0, 0.03, k))  # noqa: E731
    T_s, rate, noise = draw(n)
    obs = env.reset()
    added, episodes, reached = 0, 0, 0
    while added < n_transitions:
        # The residual task's demonstration is the reference itself (a zero residual).
        a = (0.0 if residual else demonstration_action(obs, T_s, rate)) + noise * rng.standard_normal(n)
        a = np.clip(a, -1.0, 1.0).astype(np.float32)[:, None]
        new_obs, rewards, dones, infos = env.step(a)
        next_obs = new_obs.copy()
        for i in np.flatnonzero(dones):
            next_obs[i] = infos[i]["terminal_observation"]
            episodes += 1
            reached += int(infos[i].get("is_success", False))
            T_s[i], rate[i], noise[i] = (x[0] for x in draw(1))
        model.replay_buffer.add(obs, next_obs, a, rewards, dones, infos)
        obs = new_obs
        added += n
    return {"transitions": added, "episodes": episodes, "reached": reached}


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="flexarm train", description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument(
        "--config",
        type=Path,
        default=None,
        help="training config (ROS params YAML; default: the package's config/sac_paper.yaml)",
    )
    ap.add_argument("--total-steps", type=int, default=None, help="total environment transitions (default: config)")
    ap.add_argument("--seed", type=int, default=None, help="seed of SB3, torch and the environments (default: config)")
    ap.add_argument("--out", type=Path, default=Path("runs/sac"), help="run directory")
    ap.add_argument("--n-envs", type=int, default=None, help="arms stepped together (default: config)")
    ap.add_argument("--resume", action="store_true", help="continue from <out>/checkpoints")
    ap.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="SECTION.KEY=VALUE",
        help="override a config value, e.g. --set sac.gradient_steps=1 (repeatable)",
    )
    ap.add_argument(
        "--policy-out",
        type=Path,
        default=None,
        help="stem of the exported policy files (default: <out>/policy/sac_policy)",
    )
    ap.add_argument(
        "--reset-buffer",
        action="store_true",
        help="with --resume: keep the networks, start an empty replay buffer (after a reward change)",
    )
    ap.add_argument("--buffer-size", type=int, default=None, help="replay buffer size (default: config)")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        cfg = load_training_config(args.config)
        cfg = apply_overrides(cfg, args.overrides)
    except ValueError as exc:
        print(f"flexarm train: {exc}", file=sys.stderr)
        return 2
    tr = cfg["train"]
    if args.total_steps is not None:
        tr["total_steps"] = args.total_steps
    if args.seed is not None:
        tr["seed"] = args.seed
    if args.n_envs is not None:
        tr["n_envs"] = args.n_envs
    if args.buffer_size is not None:
        cfg["sac"]["buffer_size"] = args.buffer_size
    total, seed, n_envs = int(tr["total_steps"]), int(tr["seed"]), int(tr["n_envs"])
    if total < 1 or n_envs < 1:
        print("flexarm train: --total-steps and --n-envs must be >= 1", file=sys.stderr)
        return 2

    import torch
    from stable_baselines3 import SAC
    from stable_baselines3.common.logger import configure

    from .env import EnvConfig, FlexArmVecEnv

    sac_cfg = dict(cfg["sac"])
    torch.set_num_threads(int(sac_cfg.pop("torch_threads", 1)))
    net_arch = list(sac_cfg.pop("net_arch", [256, 256]))
    try:
        env_cfg = EnvConfig.from_dict(cfg["env"])
    except (ValueError, TypeError) as exc:
        print(f"flexarm train: {exc}", file=sys.stderr)
        return 2
    # The YAML holds only deviations from EnvConfig: record the whole resolved env in the run.
    cfg["env"] = dataclasses.asdict(env_cfg)

    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    ck = out / "checkpoints"
    resuming = args.resume and (ck / "model.zip").exists()
    if args.resume and not resuming:
        print(f"flexarm train: --resume but no checkpoint in {ck}; starting fresh", file=sys.stderr)
    dump_ros_params({**cfg, "train": {**tr}}, out / "config.yaml")

    if resuming:
        done = json.loads((ck / "state.json").read_text())["num_timesteps"] if (ck / "state.json").exists() else 0
        # A different env seed after resuming, so the resumed run does not replay the first episodes.
        env = FlexArmVecEnv(n_envs, env_cfg, seed=seed + 100003 * (1 + done // 1000))
        model = SAC.load(ck / "model.zip", env=env, device="cpu")
        if args.reset_buffer:
            # The reward changed (e.g. a weight): old transitions carry the old reward, so
            # keep the networks and start the buffer afresh (demonstrations first, if any).
            n_demo = int(tr.get("demonstrations", 0))
            if n_demo > 0:
                demo = prefill_with_demonstrations(model, env, n_demo, seed + done)
                print(
                    f"flexarm train: replay buffer reset and seeded with {demo['transitions']} demonstration "
                    f"transitions ({demo['episodes']} episodes, {demo['reached']} reached)",
                    file=sys.stderr,
                )
                env.seed(seed + 100003 * (1 + done // 1000) + 1)
        else:
            model.load_replay_buffer(ck / "replay.pkl")
        print(f"flexarm train: resumed at {model.num_timesteps} steps from {ck}", file=sys.stderr)
    else:
        env = FlexArmVecEnv(n_envs, env_cfg, seed=seed)
        model = SAC(
            "MlpPolicy", env, policy_kwargs={"net_arch": net_arch}, seed=seed, device="cpu", verbose=0, **sac_cfg
        )
        n_demo = int(tr.get("demonstrations", 0))
        if n_demo > 0:
            demo = prefill_with_demonstrations(model, env, n_demo, seed)
            print(
                f"flexarm train: replay buffer seeded with {demo['transitions']} demonstration transitions "
                f"({demo['episodes']} episodes, {demo['reached']} reached)",
                file=sys.stderr,
            )
            env.seed(seed + 1)  # SB3's own episodes then start from fresh streams
    model.set_logger(configure(str(out), ["csv"]))

    remaining = max(total - int(model.num_timesteps), 0)
    Callback = _callbacks()
    cb = Callback(out, total, int(tr.get("checkpoint_every", 25000)), progress=not args.no_progress)

    def _stop(signum, frame):  # finish the current step, checkpoint, export
        cb.stop_requested = True

    old = {s: signal.signal(s, _stop) for s in (signal.SIGINT, signal.SIGTERM)}
    t0 = time.monotonic()
    n0 = int(model.num_timesteps)
    try:
        if remaining > 0:
            model.learn(
                total_timesteps=remaining,
                callback=cb,
                reset_num_timesteps=not resuming,
                log_interval=max(1, int(tr.get("log_interval_episodes", 20))),
            )
    finally:
        for s, h in old.items():
            signal.signal(s, h)
    wall = time.monotonic() - t0
    if remaining > 0:
        cb.save_checkpoint()
    model.logger.close()
    steps = int(model.num_timesteps)
    print(
        f"flexarm train: {steps} steps ({steps - n0} this run in {wall:.0f} s, "
        f"{(steps - n0) / max(wall, 1e-9):.0f} steps/s){' - stopped by signal' if cb.stop_requested else ''}",
        file=sys.stderr,
    )

    repo = Path(__file__).resolve().parents[4]
    stem = args.policy_out or (out / "policy" / "sac_policy")
    command = "flexarm train " + " ".join(sys.argv[1:] if argv is None else argv)
    # Every invocation that contributed to this run (a resume may change the env config).
    hist_path = out / "run_history.json"
    history = json.loads(hist_path.read_text()) if hist_path.exists() else []
    exported_by = command
    if steps > n0 or not history:
        history.append(
            {"command": command, "from_timesteps": n0, "to_timesteps": steps, "config": cfg, "wall_s": round(wall, 1)}
        )
        hist_path.write_text(json.dumps(history, indent=2) + "\n")
    else:
        # Nothing trained (a checkpoint exported as it is): the policy's command is the
        # one that trained it; this invocation is recorded as the exporter.
        command = history[-1]["command"]
        total = int(history[-1]["config"]["train"]["total_steps"])
    meta = {
        "command": command,
        "exported_by": exported_by,
        "history": history,
        "seed": seed,
        "commit": git_commit(repo),
        "config": cfg,
        "total_timesteps": steps,
        "complete": steps >= total,
        "train_wall_s_last_run": round(wall, 1),
        "torch_version": torch.__version__,
        "trained_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "learning_curve": "learning_curve.png",
    }
    try:
        meta = export_policy(model, Path(stem), meta)
    except RuntimeError as exc:
        print(f"flexarm train: {exc}", file=sys.stderr)
        return 1
    if (out / "episodes.csv").exists():
        plot_learning_curve(
            out / "episodes.csv", Path(stem).parent / "learning_curve.png", f"SAC, seed {seed}, {steps} steps"
        )
        if Path(stem).parent != out:
            plot_learning_curve(out / "episodes.csv", out / "learning_curve.png", f"SAC, seed {seed}, {steps} steps")
    print(
        f"flexarm train: policy {Path(stem).with_suffix('.onnx')} "
        f"(ONNX/torch parity {meta['onnx_torch_parity_max_abs_rad_s']:.2e} rad/s on 1000 states)",
        file=sys.stderr,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
