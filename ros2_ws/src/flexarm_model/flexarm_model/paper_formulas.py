"""The paper's printed formulas, kept callable so that the tests and the docs
can show where they hold and where they slip (docs/model.md, "The paper's
formulas").

The ν transformation (paper eqs. 8–14) homogenises the tip boundary condition
ω'''' + p ω''' = f, p = ρA/M, f = ρAg cos θ / EI. ν must satisfy
ν(0) = ν'(0) = ν''(L) = 0 and ν''''(L) + p ν'''(L) = −f; the printed Γ₁ is what
ν(L) = 0 adds as a fifth condition. We find two slips in the printed form:
Γ₂ = Γ₁e^{−pL}/(2p²) − 1/(2p) should read ... − L/(2p) (else ν''(L) = f(L−1)/p),
and the whole bracket carries the wrong sign (as printed ν'''' + pν''' = +f).
"""

from __future__ import annotations

import math

import numpy as np


def gamma1(p: float, L: float) -> float:
    """Γ₁ as printed (eq. 13); it is also what ν(L) = 0 gives with the corrected Γ₂."""
    return 2 * p**3 * L**3 / ((3 * p**2 * L**2 - 6) * math.exp(-p * L) + 6 - 6 * p * L)


def nu_derivatives(x, p: float, L: float, f: float, corrected: bool):
    """ν and its first four x-derivatives at x, printed (corrected=False) or corrected."""
    x = np.asarray(x, dtype=float)
    g1 = gamma1(p, L)
    g2 = g1 * math.exp(-p * L) / (2 * p**2) - (L if corrected else 1.0) / (2 * p)
    sign = -1.0 if corrected else 1.0
    e = np.exp(-p * x)
    nu0 = -g1 / p**4 * e + x**3 / (6 * p) + g2 * x**2 - g1 / p**3 * x + g1 / p**4
    nu1 = g1 / p**3 * e + x**2 / (2 * p) + 2 * g2 * x - g1 / p**3
    nu2 = -g1 / p**2 * e + x / p + 2 * g2
    nu3 = g1 / p * e + 1.0 / p
    nu4 = -g1 * e
    return tuple(sign * f * v for v in (nu0, nu1, nu2, nu3, nu4))


def nu_residuals(p: float, L: float, f: float, corrected: bool) -> dict[str, float]:
    """Residuals of the five conditions ν must meet (zero when the formula is right)."""
    at0 = nu_derivatives(0.0, p, L, f, corrected)
    atL = nu_derivatives(L, p, L, f, corrected)
    return {
        "nu(0)": float(at0[0]),
        "nu'(0)": float(at0[1]),
        "nu''(L)": float(atL[2]),
        "nu''''(L)+p nu'''(L)+f": float(atL[4] + p * atL[3] + f),
        "nu(L)": float(atL[0]),
    }
