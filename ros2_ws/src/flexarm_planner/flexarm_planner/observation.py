"""The SAC state s_t and its normalisation, shared by training, export and the node.

s_t = ⟨e_T, θ, θ̇, τ, ω(L), ω̇(L)⟩ (paper eq. 24), raw in SI units:

    e_T = θ_T − θ [rad], θ [rad], θ̇ [rad/s], τ hub torque [N m],
    ω(L) tip deflection [m], ω̇(L) its rate [m/s] (raw, as /tip_deflection carries it).

The residual task (``task: residual_zvd``, ours, docs/planner.md) appends what the policy
needs to know about the reference it corrects: θ_ref − θ [rad], θ̇_ref [rad/s], θ̈_ref
[rad/s²] of the ZVD reference at the decision time, the residual's accumulated offset δθ
[rad] and its last command δθ̇ [rad/s], and the reference's time to go [s].

The network sees ``(s − OFFSET) / SCALE`` clipped to ±CLIP: fixed physical
scales rather than running statistics (VecNormalize), so the normalisation
is a constant of the shipped policy, baked into the ONNX graph, identical in
training, evaluation and the node, and not drifting with the data.
"""

from __future__ import annotations

import math

import numpy as np

STATE_NAMES = ("e_T_rad", "theta_rad", "theta_dot_rad_s", "torque_N_m", "tip_deflection_m", "tip_deflection_rate_m_s")

#: centre of each state component (θ around mid-range; τ around the mid-range
#: holding torque; ω(L) around the mid-range static deflection ≈ −0.117·cos 45° m)
OFFSET = np.array([0.0, math.pi / 4, 0.0, 1000.0, -0.08, 0.0])
#: scale of each component: ±90° error, ±45° about mid-range, 5 deg/s,
#: 1 kN m, 5 cm of deflection, 2 cm/s of tip speed
SCALE = np.array([math.pi / 2, math.pi / 4, math.radians(5.0), 1000.0, 0.05, 0.02])
CLIP = 10.0

TASKS = ("velocity", "residual_zvd")
RESIDUAL_NAMES = (
    "theta_ref_error_rad",
    "theta_ref_dot_rad_s",
    "theta_ref_ddot_rad_s2",
    "residual_offset_rad",
    "residual_rate_rad_s",
    "reference_time_to_go_s",
)
#: 0.5° of reference error, 5 deg/s, 5 deg/s² (a 2° move's CPT peaks at 12), 2° of offset,
#: 1 deg/s of residual rate, 10 s to go
RESIDUAL_OFFSET = np.zeros(len(RESIDUAL_NAMES))
RESIDUAL_SCALE = np.array(
    [math.radians(0.5), math.radians(5.0), math.radians(5.0), math.radians(2.0), math.radians(1.0), 10.0]
)


def spec(task: str = "velocity") -> tuple[tuple[str, ...], np.ndarray, np.ndarray]:
    """(names, offset, scale) of the state of a task."""
    if task == "velocity":
        return STATE_NAMES, OFFSET, SCALE
    if task == "residual_zvd":
        return (
            STATE_NAMES + RESIDUAL_NAMES,
            np.concatenate([OFFSET, RESIDUAL_OFFSET]),
            np.concatenate([SCALE, RESIDUAL_SCALE]),
        )
    raise ValueError(f"unknown task {task!r}; one of {TASKS}")


def build_state(theta_T, theta, theta_dot, torque, tip_deflection, tip_deflection_rate) -> np.ndarray:
    """Raw s_t; broadcasts over arrays (last axis = the 6 components)."""
    theta = np.asarray(theta, dtype=float)
    return np.stack(
        np.broadcast_arrays(
            np.asarray(theta_T, dtype=float) - theta,
            theta,
            np.asarray(theta_dot, dtype=float),
            np.asarray(torque, dtype=float),
            np.asarray(tip_deflection, dtype=float),
            np.asarray(tip_deflection_rate, dtype=float),
        ),
        axis=-1,
    )


def normalise(state: np.ndarray, task: str = "velocity") -> np.ndarray:
    """Network input from the raw state (float32)."""
    _, offset, scale = spec(task)
    return np.clip((np.asarray(state, dtype=float) - offset) / scale, -CLIP, CLIP).astype(np.float32)


def normalisation_metadata(task: str = "velocity") -> dict:
    names, offset, scale = spec(task)
    return {
        "task": task,
        "state_names": list(names),
        "offset": offset.tolist(),
        "scale": scale.tolist(),
        "clip": CLIP,
        "formula": "clip((s - offset) / scale, -clip, clip)",
    }


#: window of the tip-rate fit when /tip_deflection carries no rate [s]: the slope of a
#: least-squares line through the last 20 ms of samples. A 1 ms backward difference of the
#: tracker's ±15 µm would be ±2 cm/s of noise, the size of the signal; the fit's is ±0.06 cm/s
#: at the cost of 10 ms of lag (6° of phase at the 1.55 Hz first mode).
TIP_RATE_WINDOW_S = 0.02


def fitted_rate(t, w) -> np.ndarray:
    """Slope of the least-squares line through samples (t, w) along the last axis [w/s]
    (nan with fewer than two distinct times)."""
    t = np.asarray(t, dtype=float)
    w = np.asarray(w, dtype=float)
    tc = t - t.mean(axis=-1, keepdims=True)
    den = np.sum(tc * tc, axis=-1)
    num = np.sum(tc * (w - w.mean(axis=-1, keepdims=True)), axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0, num / np.where(den > 0, den, 1.0), np.nan)
