"""The paper's cubic polynomial trajectory (CPT), one definition for the planners and the
controller's tests (ROS-free)."""

from __future__ import annotations

import numpy as np


def cubic_trajectory(
    t: np.ndarray, theta0: np.ndarray, theta_T: np.ndarray, duration_s: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """θ, θ̇, θ̈ of the CPT at times t (broadcasts; held at θ_T after T, at θ0 before 0)."""
    t = np.asarray(t, dtype=float)
    T = np.asarray(duration_s, dtype=float)
    d = np.asarray(theta_T, dtype=float) - np.asarray(theta0, dtype=float)
    s = np.clip(t / T, 0.0, 1.0)
    inside = (t > 0.0) & (t < T)
    pos = np.asarray(theta0) + d * (3.0 * s**2 - 2.0 * s**3)
    vel = np.where(inside, d * (6.0 * s - 6.0 * s**2) / T, 0.0)
    acc = np.where(inside, d * (6.0 - 12.0 * s) / T**2, 0.0)
    return pos, vel, acc
