"""An sbx (SAC on JAX) actor in the deployed torch module, so it exports like an SB3 one.

sbx's ``SquashedGaussianActor`` is ``Flatten → (Dense, act)×n → Dense (mean), Dense (log_std)``
with a tanh-squashed Gaussian on top; its deterministic action is ``tanh(mean)``, SB3's
``actor.mu`` the same. The flax parameters are ``Dense_0 … Dense_{n-1}`` (hidden),
``Dense_n`` (mean), ``Dense_{n+1}`` (log_std, not deployed); a flax kernel is (in, out),
a torch weight (out, in). The result is :func:`flexarm_planner.policy.build_deployed_actor`'s
module (normalisation, tanh and scaling inside), i.e. what ``deployed_actor_from_sac`` returns
for an SB3 model, so :func:`flexarm_planner.policy.save_policy` writes the same ONNX graph.

Needs numpy and torch only (the parameters may be jax arrays: they are read with np.asarray).
Used by benchmarks/bench_sac_trainers.py (issue 13: is sbx worth adopting); SB3 stays the
reference trainer.
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from .planners import THETA_DOT_MAX_RAD_S
from .policy import build_deployed_actor


def _dense_layers(params: Mapping[str, Any]) -> list[tuple[np.ndarray, np.ndarray]]:
    p = params.get("params", params)
    names = sorted((k for k in p if k.startswith("Dense_")), key=lambda k: int(k.split("_")[1]))
    if len(names) < 3 or [int(k.split("_")[1]) for k in names] != list(range(len(names))):
        raise ValueError(f"not an sbx SquashedGaussianActor's parameters: {sorted(p)}")
    return [(np.asarray(p[k]["kernel"], dtype=np.float32), np.asarray(p[k]["bias"], dtype=np.float32)) for k in names]


def deployed_actor_from_sbx_params(
    params: Mapping[str, Any],
    activation: str = "relu",
    theta_dot_max_rad_s: float = THETA_DOT_MAX_RAD_S,
    task: str = "velocity",
):
    """The deployed module (eval, CPU) from an sbx actor's flax parameters; returns
    (module, net_arch, activation) like ``policy.deployed_actor_from_sac``."""
    import torch

    layers = _dense_layers(params)
    hidden, (mu_k, mu_b) = layers[:-2], layers[-2]
    net_arch = [int(k.shape[1]) for k, _ in hidden]
    dep = build_deployed_actor(net_arch, activation, theta_dot_max_rad_s, task)
    linears = [m for m in dep.latent_pi if isinstance(m, torch.nn.Linear)]
    if hidden[0][0].shape[0] != linears[0].in_features or mu_k.shape[1] != 1:
        raise ValueError(
            f"sbx actor maps {hidden[0][0].shape[0]} -> {mu_k.shape[1]}, the deployed one "
            f"{linears[0].in_features} -> 1 (task {task!r})"
        )
    with torch.no_grad():
        for lin, (k, b) in zip(linears, hidden):
            lin.weight.copy_(torch.from_numpy(k.T.copy()))
            lin.bias.copy_(torch.from_numpy(b))
        dep.mu.weight.copy_(torch.from_numpy(mu_k.T.copy()))
        dep.mu.bias.copy_(torch.from_numpy(mu_b))
    return dep.eval().cpu(), net_arch, activation


def deployed_actor_from_sbx(model, theta_dot_max_rad_s: float = THETA_DOT_MAX_RAD_S, task: str = "velocity"):
    """The deployed module from a trained ``sbx.SAC`` (its ``policy.actor_state.params``)."""
    fn = model.policy.activation_fn
    name = getattr(fn, "__name__", str(fn))
    if name not in ("relu", "tanh"):
        raise ValueError(f"sbx actor activation {name!r}: the deployed actor has relu or tanh")
    return deployed_actor_from_sbx_params(model.policy.actor_state.params, name, theta_dot_max_rad_s, task)
