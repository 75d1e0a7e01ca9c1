"""An sbx actor's flax parameters in the deployed torch module: the same deterministic action."""

import math

import numpy as np
import pytest
import torch

from flexarm_planner import observation as obsmod
from flexarm_planner.sbx_export import deployed_actor_from_sbx_params


def _flax_params(rng, sizes):
    # flax Dense: kernel (in, out); the last two are the mean and the log-std heads
    return {
        "params": {
            f"Dense_{i}": {"kernel": rng.normal(0, 0.3, (a, b)), "bias": rng.normal(0, 0.1, b)}
            for i, (a, b) in enumerate(sizes)
        }
    }


def test_deterministic_action_matches_the_flax_forward_pass_written_out():
    rng = np.random.default_rng(0)
    n_in = len(obsmod.STATE_NAMES) + len(obsmod.RESIDUAL_NAMES)  # the residual task's 12 values
    params = _flax_params(rng, [(n_in, 16), (16, 16), (16, 1), (16, 1)])
    scale = math.radians(1.0)
    dep, net_arch, act = deployed_actor_from_sbx_params(params, "relu", scale, "residual_zvd")
    assert net_arch == [16, 16] and act == "relu"
    raw = rng.normal(0, 1, (50, n_in)).astype(np.float32)
    x = obsmod.normalise(raw, "residual_zvd").astype(np.float64)
    p = params["params"]
    h = np.maximum(x @ p["Dense_0"]["kernel"] + p["Dense_0"]["bias"], 0)
    h = np.maximum(h @ p["Dense_1"]["kernel"] + p["Dense_1"]["bias"], 0)
    want = np.tanh(h @ p["Dense_2"]["kernel"] + p["Dense_2"]["bias"])[:, 0] * scale
    with torch.no_grad():
        got = dep(torch.from_numpy(raw)).numpy().reshape(-1)
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-7)


def test_wrong_shapes_are_refused():
    rng = np.random.default_rng(1)
    with pytest.raises(ValueError, match="SquashedGaussianActor"):
        deployed_actor_from_sbx_params({"params": {"Dense_0": {"kernel": np.zeros((3, 2)), "bias": np.zeros(2)}}})
    with pytest.raises(ValueError, match="deployed one"):
        deployed_actor_from_sbx_params(_flax_params(rng, [(5, 8), (8, 1), (8, 1)]), task="residual_zvd")
