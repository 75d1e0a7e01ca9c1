"""Clamped–tip-mass modes of the Euler–Bernoulli link.

The link is clamped at the hub (ω(0) = ω'(0) = 0) and carries a point mass M at
the free end (ω''(L) = 0, EI ω'''(L) = −M ω_n² ω(L)); this is the paper's
boundary value problem (eqs. 7 and 10–11, with the tip condition written as
z'''' + p z''' = 0, p = ρA/M). With λ = βL and μ = M/(ρAL) the frequency
equation is

    1 + cos λ cosh λ + μ λ (cos λ sinh λ − sin λ cosh λ) = 0,

which is the paper's determinant (eq. 16) divided by a non-zero factor (see
:func:`paper_frequency_determinant` and docs/model.md). The mode shape is

    φ(x) = C [cos βx − cosh βx − σ (sin βx − sinh βx)],
    σ = (cos βL + cosh βL) / (sin βL + sinh βL),

normalised with the tip mass included: ∫ρAφ_iφ_j dx + Mφ_i(L)φ_j(L) = δ_ij.
(The paper's eqs. 18–20 write C4 = +Ω C2 with Ω at x; from the first row of
eq. 15 it is C4 = −Ω C2 with Ω at x = L, which is what the bracket of eq. 18
uses.)  The hyperbolic parts are evaluated in a cancellation-free form so that
high modes stay accurate.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from scipy.optimize import brentq

from .params import ArmParams

#: Gauss–Legendre nodes used for the modal integrals; exact far beyond the
#: smoothness of the shapes for the mode counts used here (βL < 40).
_GL_POINTS = 256


def frequency_function(lam: np.ndarray | float, mu: float) -> np.ndarray:
    """The frequency equation divided by cosh λ (bounded for large λ)."""
    lam = np.asarray(lam, dtype=float)
    return 1.0 / np.cosh(lam) + np.cos(lam) + mu * lam * (np.cos(lam) * np.tanh(lam) - np.sin(lam))


def paper_frequency_determinant(beta: float, L: float, p: float) -> float:
    """det(B) of the paper's eqs. 12–16, exactly as printed (p = ρA/M)."""
    bl = beta * L
    b11 = -math.cos(bl) - math.cosh(bl)
    b12 = -math.sin(bl) - math.sinh(bl)
    b21 = beta**2 * (math.cos(bl) - math.cosh(bl)) + p * beta * (math.sin(bl) - math.sinh(bl))
    b22 = beta**2 * (math.sin(bl) - math.sinh(bl)) - p * beta * (math.cos(bl) + math.cosh(bl))
    return b11 * b22 - b12 * b21


def frequency_roots(mu: float, n: int) -> np.ndarray:
    """First n roots λ_i = β_i L of the clamped–tip-mass frequency equation."""
    if n < 1:
        raise ValueError(f"need at least one mode, got n={n}")
    if mu < 0 or not math.isfinite(mu):
        raise ValueError(f"mass ratio mu must be finite and >= 0, got {mu}")
    grid = np.arange(1e-3, (n + 2) * math.pi, 1e-2)
    vals = frequency_function(grid, mu)
    roots = []
    for a, b, fa, fb in zip(grid[:-1], grid[1:], vals[:-1], vals[1:]):
        if fa == 0.0:
            roots.append(a)
        elif fa * fb < 0.0:
            roots.append(brentq(frequency_function, a, b, args=(mu,), xtol=1e-14, rtol=1e-15))
        if len(roots) == n:
            break
    if len(roots) < n:
        raise RuntimeError(f"found only {len(roots)} of {n} roots (mu={mu})")
    return np.array(roots)


@dataclasses.dataclass(frozen=True)
class Modes:
    """n clamped–tip-mass modes of one link, mass-normalised."""

    L: float
    beta: np.ndarray  # wave numbers β_i [1/m]
    omega: np.ndarray  # natural frequencies with the hub held fixed [rad/s]
    amplitude: np.ndarray  # C_i [m / sqrt(kg)] (mass normalisation)
    sigma: np.ndarray  # σ_i [-]
    one_minus_sigma: np.ndarray
    tip: np.ndarray  # φ_i(L)
    root_curvature: np.ndarray  # φ_i''(0) [1/m^2 per modal unit]
    rhoA_int: np.ndarray  # ∫ρA φ_i dx
    rhoA_x_int: np.ndarray  # ∫ρA x φ_i dx

    @property
    def n(self) -> int:
        return int(self.beta.size)

    @property
    def frequencies_hz(self) -> np.ndarray:
        return self.omega / (2.0 * math.pi)

    def shape(self, x: np.ndarray | float, deriv: int = 0) -> np.ndarray:
        """φ_i^(deriv)(x) for every mode: array of shape (n, len(x))."""
        x = np.atleast_1d(np.asarray(x, dtype=float))
        u = np.outer(self.beta, x)  # (n, m)
        s, oms = self.sigma[:, None], self.one_minus_sigma[:, None]
        k = int(deriv)
        trig = np.cos(u + k * math.pi / 2) - s * np.sin(u + k * math.pi / 2)
        # −cosh u + σ sinh u = −½ e^u (1−σ) − ½ e^−u (1+σ), differentiated k times
        hyp = -0.5 * np.exp(u) * oms - 0.5 * (-1.0) ** k * np.exp(-u) * (1.0 + s)
        return (self.amplitude * self.beta**k)[:, None] * (trig + hyp)


def clamped_tip_mass_modes(p: ArmParams, n: int) -> Modes:
    """The first n mass-normalised modes of the link with its payload."""
    mu = p.M / p.m
    lam = frequency_roots(mu, n)
    beta = lam / p.L
    omega = beta**2 * math.sqrt(p.EI / p.rhoA)
    sigma = (np.cos(lam) + np.cosh(lam)) / (np.sin(lam) + np.sinh(lam))
    one_minus_sigma = (np.sin(lam) - np.cos(lam) - np.exp(-lam)) / (np.sin(lam) + np.sinh(lam))
    unit = Modes(
        p.L, beta, omega, np.ones(n), sigma, one_minus_sigma, np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n)
    )
    xg, wg = np.polynomial.legendre.leggauss(_GL_POINTS)
    x = 0.5 * p.L * (xg + 1.0)
    w = 0.5 * p.L * wg
    phi = unit.shape(x)
    tip = unit.shape(p.L)[:, 0]
    norm2 = p.rhoA * (phi**2) @ w + p.M * tip**2
    # sign chosen so that every mode has a positive tip deflection
    amp = np.sign(tip) / np.sqrt(norm2)
    phi = phi * amp[:, None]
    return Modes(
        L=p.L,
        beta=beta,
        omega=omega,
        amplitude=amp,
        sigma=sigma,
        one_minus_sigma=one_minus_sigma,
        tip=tip * amp,
        root_curvature=unit.shape(0.0, 2)[:, 0] * amp,
        rhoA_int=p.rhoA * phi @ w,
        rhoA_x_int=p.rhoA * (phi * x) @ w,
    )


def gauss_points(L: float, n: int = _GL_POINTS) -> tuple[np.ndarray, np.ndarray]:
    """Gauss–Legendre nodes and weights on [0, L]."""
    xg, wg = np.polynomial.legendre.leggauss(n)
    return 0.5 * L * (xg + 1.0), 0.5 * L * wg
