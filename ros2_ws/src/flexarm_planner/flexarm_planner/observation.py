"""The SAC state s_t and its normalisation, shared by training, export and the node.

s_t = ⟨e_T, θ, θ̇, τ, ω(L), ω̇(L)⟩ (paper eq. 24), raw in SI units:

    e_T = θ_T − θ [rad], θ [rad], θ̇ [rad/s], τ hub torque [N m],
    ω(L) tip deflection [m], ω̇(L) its rate [m/s] (raw, as /tip_deflection carries it).

The network sees ``(s − OFFSET) / SCALE`` clipped to ±CLIP: fixed physical
scales rather than running statistics (VecNormalize), so the normalisation
is a constant of the shipped policy, baked into the ONNX graph, identical in
training, evaluation and the node, and not drifting with the data.
"""
from __future__ import annotations

import math

import numpy as np

STATE_NAMES = ("e_T_rad", "theta_rad", "theta_dot_rad_s", "torque_N_m",
               "tip_deflection_m", "tip_deflection_rate_m_s")

#: centre of each state component (θ around mid-range; τ around the mid-range
#: holding torque; ω(L) around the mid-range static deflection ≈ −0.117·cos 45° m)
OFFSET = np.array([0.0, math.pi / 4, 0.0, 1000.0, -0.08, 0.0])
#: scale of each component: ±90° error, ±45° about mid-range, 5 deg/s,
#: 1 kN m, 5 cm of deflection, 2 cm/s of tip speed
SCALE = np.array([math.pi / 2, math.pi / 4, math.radians(5.0), 1000.0, 0.05, 0.02])
CLIP = 10.0


def build_state(theta_T, theta, theta_dot, torque, tip_deflection, tip_deflection_rate) -> np.ndarray:
    """Raw s_t; broadcasts over arrays (last axis = the 6 components)."""
    theta = np.asarray(theta, dtype=float)
    return np.stack(np.broadcast_arrays(
        np.asarray(theta_T, dtype=float) - theta, theta, np.asarray(theta_dot, dtype=float),
        np.asarray(torque, dtype=float), np.asarray(tip_deflection, dtype=float),
        np.asarray(tip_deflection_rate, dtype=float)), axis=-1)


def normalise(state: np.ndarray) -> np.ndarray:
    """Network input from the raw state (float32)."""
    return np.clip((np.asarray(state, dtype=float) - OFFSET) / SCALE, -CLIP, CLIP).astype(np.float32)


def normalisation_metadata() -> dict:
    return {"state_names": list(STATE_NAMES), "offset": OFFSET.tolist(), "scale": SCALE.tolist(),
            "clip": CLIP, "formula": "clip((s - offset) / scale, -clip, clip)"}
