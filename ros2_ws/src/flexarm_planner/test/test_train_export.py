"""Training smoke test (real SB3 SAC, real torch), ONNX export and parity, resume."""

import csv
import json
import math

import numpy as np
import pytest

from flexarm_planner import observation as obsmod
from flexarm_planner.policy import OnnxPolicy, PolicyLoadError, TorchPolicy, load_metadata, load_policy
from flexarm_planner.train import main as train_main

pytestmark = pytest.mark.slow  # real SB3 training / real processes

SMALL = [
    "--n-envs",
    "2",
    "--buffer-size",
    "2000",
    "--no-progress",
    "--set",
    "env.n_modes=2",
    "--set",
    "sac.learning_starts=50",
    "--set",
    "sac.net_arch=[32, 32]",
    "--set",
    "sac.gradient_steps=1",
    "--set",
    "train.checkpoint_every=100",
    "--set",
    "env.max_episode_steps=40",
]


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    rc = train_main(["--total-steps", "300", "--seed", "7", "--out", str(out), *SMALL])
    assert rc == 0
    return out


def test_training_writes_logs_checkpoints_and_policy(trained):
    out = trained
    assert (out / "checkpoints" / "model.zip").exists() and (out / "checkpoints" / "replay.pkl").exists()
    state = json.loads((out / "checkpoints" / "state.json").read_text())
    assert state["num_timesteps"] >= 300
    rows = list(csv.DictReader(open(out / "episodes.csv")))
    assert len(rows) >= 2 and all(int(r["length"]) <= 40 for r in rows)
    assert (out / "progress.csv").exists() and (out / "learning_curve.png").stat().st_size > 1000
    stem, meta = load_metadata(out / "policy" / "sac_policy")
    assert meta["seed"] == 7 and meta["command"].startswith("flexarm train") and meta["commit"]
    assert meta["config"]["sac"]["batch_size"] == 128 and meta["net_arch"] == [32, 32]
    assert meta["onnx_torch_parity_max_abs_rad_s"] <= 1e-5


def test_onnx_equals_torch_on_1000_random_states_and_bounds(trained):
    stem = trained / "policy" / "sac_policy"
    _, meta = load_metadata(stem)
    onnx, torch_p = OnnxPolicy(stem.with_suffix(".onnx")), TorchPolicy(stem.with_suffix(".pt"), meta)
    rng = np.random.default_rng(123)
    s = (obsmod.OFFSET + obsmod.SCALE * rng.uniform(-2, 2, size=(1000, 6))).astype(np.float32)
    a, b = onnx(s), torch_p(s)
    assert a.shape == (1000, 1)
    np.testing.assert_allclose(a, b, atol=1e-5, rtol=0)
    assert np.all(np.abs(a) <= math.radians(5.0) * (1 + 1e-6))  # tanh squashing + scaling inside


def test_exported_policy_matches_sb3_deterministic_action(trained):
    from stable_baselines3 import SAC

    model = SAC.load(trained / "checkpoints" / "model.zip", device="cpu")
    rng = np.random.default_rng(5)
    raw = obsmod.OFFSET + obsmod.SCALE * rng.uniform(-1, 1, size=(200, 6))
    a_sb3, _ = model.predict(obsmod.normalise(raw), deterministic=True)
    a_onnx = load_policy(trained / "policy" / "sac_policy", "onnxruntime")(raw.astype(np.float32))
    np.testing.assert_allclose(a_onnx, a_sb3 * math.radians(5.0), atol=1e-5)


def test_resume_continues_to_the_new_total(trained, tmp_path):
    import shutil

    run = tmp_path / "run"
    shutil.copytree(trained, run)
    rc = train_main(["--total-steps", "400", "--seed", "7", "--out", str(run), "--resume", *SMALL])
    assert rc == 0
    state = json.loads((run / "checkpoints" / "state.json").read_text())
    assert state["num_timesteps"] >= 400
    _, meta = load_metadata(run / "policy" / "sac_policy")
    assert meta["total_timesteps"] >= 400 and meta["complete"]


def test_bad_config_is_refused(tmp_path):
    assert train_main(["--out", str(tmp_path), "--set", "env.no_such=1", "--total-steps", "10"]) == 2
    assert train_main(["--out", str(tmp_path), "--set", "nosection", "--total-steps", "10"]) == 2


def test_missing_policy_is_a_clear_error(tmp_path):
    with pytest.raises(PolicyLoadError):
        load_policy(tmp_path / "nothing")


def test_demonstration_action_by_hand():
    from flexarm_planner import observation as obsmod
    from flexarm_planner.train import demonstration_action

    vmax = math.radians(5.0)
    # e_T = +10°, at rest: the command may only rise by `rate` this step
    s = obsmod.normalise(obsmod.build_state(math.radians(40.0), math.radians(30.0), 0.0, 1000.0, -0.1, 0.0))
    assert demonstration_action(s[None, :], np.array([3.0]), np.array([0.05]))[0] == pytest.approx(0.05, abs=1e-6)
    # moving at full speed 0.2° short of the target with T = 2 s: wants 0.2°/(2 s·5°/s) = 0.02, falls by 0.1
    s = obsmod.normalise(obsmod.build_state(math.radians(40.0), math.radians(39.8), vmax, 1000.0, -0.1, 0.0))
    assert demonstration_action(s[None, :], np.array([2.0]), np.array([0.1]))[0] == pytest.approx(0.9, abs=1e-5)


def test_replay_buffer_prefill_with_demonstrations():
    from stable_baselines3 import SAC

    from flexarm_planner.env import EnvConfig, FlexArmVecEnv
    from flexarm_planner.train import prefill_with_demonstrations

    env = FlexArmVecEnv(4, EnvConfig(n_modes=2, max_episode_steps=60), seed=3)
    model = SAC(
        "MlpPolicy",
        env,
        policy_kwargs={"net_arch": [16, 16]},
        seed=0,
        device="cpu",
        buffer_size=2000,
        learning_starts=10,
        batch_size=16,
    )
    info = prefill_with_demonstrations(model, env, 400, seed=0)
    assert info["transitions"] == 400 and model.replay_buffer.size() == 100  # rows of 4 arms
    assert info["episodes"] >= 4
    rb = model.replay_buffer
    acts = rb.actions[:100]
    assert np.all(np.abs(acts) <= 1.0) and np.isfinite(rb.rewards[:100]).all()
    # consecutive commands of one arm differ by at most the largest rate (0.1) plus noise
    steps = np.abs(np.diff(acts[:, 0, 0]))
    assert np.percentile(steps, 90) < 0.2
    model.learn(total_timesteps=40)  # trains on top of the demonstrations
