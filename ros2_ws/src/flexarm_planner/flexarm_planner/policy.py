"""The deployed SAC policy: export to ONNX and run it (onnxruntime, torch fallback).

The deployed graph maps the raw physical state s_t (float32, shape (B, 6) for the
paper's task, (B, 12) for the residual one, see :mod:`flexarm_planner.observation`)
to a velocity [rad/s], shape (B, 1): the desired joint velocity θ̇_d (paper) or the
residual δθ̇ added to the ZVD reference (``task: residual_zvd``):

    out = scale · tanh(μ(MLP(clip((s − offset)/scale_s))))

with scale = θ̇_max (paper) or the residual's bound.

i.e. SAC's deterministic action (the mean of the squashed Gaussian) with the
observation normalisation, the tanh squashing and the action scaling inside,
so the node feeds it the measured state and gets a velocity out.

Files of a shipped policy (``policies/<name>.*``): ``.onnx`` (the graph),
``.pt`` (the same weights for the torch fallback), ``.json`` (metadata:
architecture, normalisation, command, seed, commit, config).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Sequence

import numpy as np

from . import observation as obsmod
from .planners import THETA_DOT_MAX_RAD_S

INPUT_NAME = "state"
OUTPUT_NAME = "theta_d_dot"


class PolicyLoadError(RuntimeError):
    """The policy files are missing or inconsistent."""


def _torch():
    import torch

    return torch


def build_deployed_actor(
    net_arch: Sequence[int],
    activation: str = "relu",
    theta_dot_max_rad_s: float = THETA_DOT_MAX_RAD_S,
    task: str = "velocity",
):
    """A torch module with the deployed structure (weights uninitialised). ``theta_dot_max_rad_s``
    scales the output (the residual's bound for ``task: residual_zvd``)."""
    torch = _torch()
    nn = torch.nn
    act = {"relu": nn.ReLU, "tanh": nn.Tanh}[activation]
    _, offset, scale = obsmod.spec(task)

    class DeployedActor(nn.Module):
        def __init__(self):
            super().__init__()
            layers, last = [], len(offset)
            for width in net_arch:
                layers += [nn.Linear(last, int(width)), act()]
                last = int(width)
            self.latent_pi = nn.Sequential(*layers)
            self.mu = nn.Linear(last, 1)
            self.register_buffer("offset", torch.tensor(offset, dtype=torch.float32))
            self.register_buffer("scale", torch.tensor(scale, dtype=torch.float32))
            self.task = task
            self.clip = float(obsmod.CLIP)
            self.theta_dot_max = float(theta_dot_max_rad_s)

        def forward(self, state):
            x = torch.clamp((state - self.offset) / self.scale, -self.clip, self.clip)
            return torch.tanh(self.mu(self.latent_pi(x))) * self.theta_dot_max

    return DeployedActor()


def deployed_actor_from_sac(model, theta_dot_max_rad_s: float = THETA_DOT_MAX_RAD_S, task: str = "velocity"):
    """Copy an SB3 SAC actor's weights into the deployed module (eval mode, CPU)."""
    actor = model.actor
    linears = [m for m in actor.latent_pi if hasattr(m, "weight")]
    net_arch = [int(m.out_features) for m in linears]
    act_name = "tanh" if any(type(m).__name__ == "Tanh" for m in actor.latent_pi) else "relu"
    dep = build_deployed_actor(net_arch, act_name, theta_dot_max_rad_s, task)
    dep.latent_pi.load_state_dict(actor.latent_pi.state_dict())
    dep.mu.load_state_dict(actor.mu.state_dict())
    return dep.eval().cpu(), net_arch, act_name


def export_onnx(deployed, path: Path) -> str:
    """Export the deployed module to a single-file ONNX graph with a dynamic batch axis.

    torch 2.13's default exporter (``dynamo=True``, through onnxscript) first;
    the TorchScript exporter as fallback. ``external_data=False`` keeps the
    weights inside the one .onnx file. Returns the exporter used.
    """
    import warnings

    torch = _torch()
    dummy = torch.zeros(1, int(deployed.offset.shape[0]), dtype=torch.float32)

    def export(**exporter_options) -> None:
        # both exporters: the same module, example input, file and tensor names, weights inside
        torch.onnx.export(
            deployed,
            (dummy,),
            str(path),
            input_names=[INPUT_NAME],
            output_names=[OUTPUT_NAME],
            external_data=False,
            **exporter_options,
        )

    try:
        export(dynamic_shapes={"state": {0: torch.export.Dim("batch")}}, dynamo=True, verbose=False)
        return "dynamo"
    except Exception as exc:  # exporter internals raise many types; the fallback is checked by parity
        warnings.warn(f"dynamo ONNX export failed ({exc}); using the TorchScript exporter", stacklevel=2)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        export(dynamic_axes={INPUT_NAME: {0: "batch"}, OUTPUT_NAME: {0: "batch"}}, opset_version=17, dynamo=False)
    return "torchscript"


def save_policy(deployed, net_arch, activation: str, stem: Path, metadata: dict) -> dict:
    """Write ``stem.onnx``, ``stem.pt`` and ``stem.json``; return the metadata written."""
    torch = _torch()
    stem = Path(stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    exporter = export_onnx(deployed, stem.with_suffix(".onnx"))
    torch.save(deployed.state_dict(), stem.with_suffix(".pt"))
    meta = dict(metadata)
    names = obsmod.spec(deployed.task)[0]
    meta.update(
        {
            "onnx": stem.with_suffix(".onnx").name,
            "torch_state_dict": stem.with_suffix(".pt").name,
            "input": {
                "name": INPUT_NAME,
                "shape": ["batch", len(names)],
                "dtype": "float32",
                "units": "SI, radians: " + ", ".join(names),
            },
            "output": {
                "name": OUTPUT_NAME,
                "shape": ["batch", 1],
                "units": "rad/s",
                "meaning": "theta_d_dot"
                if deployed.task == "velocity"
                else "residual rate added to the ZVD reference's theta_d_dot",
            },
            "task": deployed.task,
            "net_arch": list(net_arch),
            "activation": activation,
            "onnx_exporter": exporter,
            "theta_dot_max_rad_s": float(deployed.theta_dot_max),
            "normalisation": obsmod.normalisation_metadata(deployed.task),
        }
    )
    stem.with_suffix(".json").write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n")
    return meta


class OnnxPolicy:
    """onnxruntime session on one thread (the planner is one tiny MLP at 10 Hz)."""

    backend = "onnxruntime"

    def __init__(self, onnx_path: Path, threads: int = 1, width: int = len(obsmod.STATE_NAMES)) -> None:
        import onnxruntime as ort

        so = ort.SessionOptions()
        so.intra_op_num_threads = int(threads)
        so.inter_op_num_threads = 1
        try:
            self.session = ort.InferenceSession(str(onnx_path), sess_options=so, providers=["CPUExecutionProvider"])
        except Exception as exc:  # onnxruntime raises its own exception types
            raise PolicyLoadError(f"cannot load ONNX policy {onnx_path}: {exc}") from exc
        inputs = self.session.get_inputs()
        if len(inputs) != 1 or inputs[0].shape[-1] != width:
            raise PolicyLoadError(f"{onnx_path}: expected one input of width {width}")
        self.input_name = inputs[0].name

    def __call__(self, state: np.ndarray) -> np.ndarray:
        x = np.ascontiguousarray(np.atleast_2d(state), dtype=np.float32)
        return self.session.run(None, {self.input_name: x})[0]


class TorchPolicy:
    """The same network in torch eager mode (fallback when onnxruntime is unavailable)."""

    backend = "torch"

    def __init__(self, pt_path: Path, metadata: dict, threads: int = 1) -> None:
        torch = _torch()
        if threads:
            torch.set_num_threads(int(threads))
        self.module = build_deployed_actor(
            metadata["net_arch"],
            metadata.get("activation", "relu"),
            metadata.get("theta_dot_max_rad_s", THETA_DOT_MAX_RAD_S),
            policy_task(metadata),
        )
        try:
            self.module.load_state_dict(torch.load(str(pt_path), map_location="cpu", weights_only=True))
        except Exception as exc:
            raise PolicyLoadError(f"cannot load torch policy {pt_path}: {exc}") from exc
        self.module.eval()
        self._torch = torch

    def __call__(self, state: np.ndarray) -> np.ndarray:
        with self._torch.inference_mode():
            x = self._torch.as_tensor(np.atleast_2d(state), dtype=self._torch.float32)
            return self.module(x).numpy()


def load_metadata(stem_or_file: Path) -> tuple[Path, dict]:
    p = Path(stem_or_file)
    stem = p.with_suffix("") if p.suffix in (".onnx", ".pt", ".json") else p
    meta_path = stem.with_suffix(".json")
    try:
        meta = json.loads(meta_path.read_text())
    except (OSError, ValueError) as exc:
        raise PolicyLoadError(f"cannot read policy metadata {meta_path}: {exc}") from exc
    norm = meta.get("normalisation", {})
    try:
        _, offset, scale = obsmod.spec(policy_task(meta))
    except ValueError as exc:
        raise PolicyLoadError(f"{meta_path}: {exc}") from None
    if (
        np.shape(norm.get("offset", [])) != offset.shape
        or not np.allclose(norm.get("offset", []), offset)
        or np.shape(norm.get("scale", [])) != scale.shape
        or not np.allclose(norm.get("scale", []), scale)
    ):
        raise PolicyLoadError(f"{meta_path}: normalisation differs from this code's observation module")
    return stem, meta


def policy_task(meta: dict) -> str:
    """The task a policy was trained on (policies exported before tasks existed: the paper's)."""
    return str(meta.get("task") or ((meta.get("config") or {}).get("env") or {}).get("task") or "velocity")


def load_policy(stem_or_file: Path, backend: str = "auto", threads: int = 1):
    """Load a shipped policy. ``backend``: ``onnxruntime``, ``torch`` or ``auto`` (onnxruntime, else torch)."""
    stem, meta = load_metadata(stem_or_file)
    errors = []
    policy = None
    if backend in ("auto", "onnxruntime"):
        try:
            policy = OnnxPolicy(stem.with_suffix(".onnx"), threads, len(obsmod.spec(policy_task(meta))[0]))
        except (ImportError, PolicyLoadError) as exc:
            if backend == "onnxruntime":
                raise PolicyLoadError(str(exc)) from exc
            errors.append(str(exc))
    if policy is None and backend in ("auto", "torch"):
        policy = TorchPolicy(stem.with_suffix(".pt"), meta, threads)
    if policy is not None:
        # The planner reads the task settings (action hold, reach band) from here.
        policy.metadata = meta
        return policy
    raise PolicyLoadError(f"unknown backend {backend!r} (auto, onnxruntime, torch); {errors}")


class ResidualOff:
    """A residual-task policy with its output replaced by zero: the SAC planner then follows its
    ZVD reference alone. The ablation's control (what the learned residual adds), not a planner
    to ship."""

    def __init__(self, policy) -> None:
        meta = getattr(policy, "metadata", None) or {}
        if policy_task(meta) != "residual_zvd":
            raise PolicyLoadError(f"residual off: the policy's task is {policy_task(meta)!r}, not residual_zvd")
        self.metadata = meta
        self.backend = f"{policy.backend}, residual off"

    def __call__(self, state: np.ndarray) -> np.ndarray:
        return np.zeros((np.atleast_2d(state).shape[0], 1), dtype=np.float32)


def default_policy_stem() -> Path:
    """The policy shipped with the package (``policies/sac_policy.*``)."""
    here = Path(__file__).resolve().parent
    for cand in (here.parent / "policies" / "sac_policy", here / "policies" / "sac_policy"):
        if cand.with_suffix(".json").exists():
            return cand
    try:  # installed by colcon: share/flexarm_planner/policies
        from ament_index_python.packages import get_package_share_directory

        return Path(get_package_share_directory("flexarm_planner")) / "policies" / "sac_policy"
    except Exception:
        return here.parent / "policies" / "sac_policy"


def parity(deployed, onnx_path: Path, n: int = 1000, seed: int = 0) -> float:
    """Max |ONNX − torch| over n random raw states spanning (and exceeding) the training range."""
    torch = _torch()
    rng = np.random.default_rng(seed)
    _, offset, scale = obsmod.spec(deployed.task)
    s = offset + scale * rng.uniform(-1.5, 1.5, size=(n, len(offset)))
    s = s.astype(np.float32)
    with torch.inference_mode():
        ref = deployed(torch.as_tensor(s)).numpy()
    out = OnnxPolicy(onnx_path, width=len(offset))(s)
    if out.shape != ref.shape:
        raise AssertionError(f"ONNX output shape {out.shape} != torch {ref.shape}")
    return float(np.max(np.abs(out - ref))) if n else 0.0
