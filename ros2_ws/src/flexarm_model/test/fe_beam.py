"""An independent finite-element Euler–Bernoulli beam, for the tests only.

Two-node Hermite-cubic elements (w, w' at each node), consistent mass. The
root is either clamped (w = w' = 0) or pinned to a hub of inertia I_m that
turns with the root slope (w = 0, w' = θ: y(x) = xθ + ω(x) in absolute
coordinates). A point mass M sits on the tip's w. Gravity loads use the
consistent load vector. Nothing here imports flexarm_model's dynamics.
"""

import numpy as np
from scipy.linalg import eigh


def element_matrices(le, EI, rhoA):
    k = (
        EI
        / le**3
        * np.array(
            [
                [12, 6 * le, -12, 6 * le],
                [6 * le, 4 * le**2, -6 * le, 2 * le**2],
                [-12, -6 * le, 12, -6 * le],
                [6 * le, 2 * le**2, -6 * le, 4 * le**2],
            ]
        )
    )
    m = (
        rhoA
        * le
        / 420
        * np.array(
            [
                [156, 22 * le, 54, -13 * le],
                [22 * le, 4 * le**2, 13 * le, -3 * le**2],
                [54, 13 * le, 156, -22 * le],
                [-13 * le, -3 * le**2, -22 * le, 4 * le**2],
            ]
        )
    )
    f = rhoA * le / 12 * np.array([6, le, 6, -le])  # per unit g
    return k, m, f


def assemble(L, EI, rhoA, M, ne):
    le = L / ne
    ndof = 2 * (ne + 1)
    K = np.zeros((ndof, ndof))
    Mm = np.zeros((ndof, ndof))
    F = np.zeros(ndof)
    k, m, f = element_matrices(le, EI, rhoA)
    for e in range(ne):
        s = slice(2 * e, 2 * e + 4)
        K[s, s] += k
        Mm[s, s] += m
        F[s] += f
    Mm[-2, -2] += M
    F[-2] += M
    return K, Mm, F


def clamped_frequencies_hz(L, EI, rhoA, M, ne=40, count=5):
    K, Mm, _ = assemble(L, EI, rhoA, M, ne)
    free = slice(2, None)
    w2 = eigh(K[free, free], Mm[free, free], eigvals_only=True)
    return np.sqrt(w2[:count]) / (2 * np.pi)


def hub_free_frequencies_hz(L, EI, rhoA, M, I_m, ne=40, count=5):
    K, Mm, _ = assemble(L, EI, rhoA, M, ne)
    Mm[1, 1] += I_m  # the root slope is the hub angle
    keep = np.r_[1, np.arange(2, K.shape[0])]
    w2 = eigh(K[np.ix_(keep, keep)], Mm[np.ix_(keep, keep)], eigvals_only=True)
    w2 = w2[1:]  # drop the rigid mode (w2 ~ 0)
    return np.sqrt(w2[:count]) / (2 * np.pi)


def clamped_static(L, EI, rhoA, M, g, ne=40):
    """Tip deflection and root moment (EI w''(0)) of the horizontal cantilever under gravity."""
    K, _, F = assemble(L, EI, rhoA, M, ne)
    free = slice(2, None)
    u = np.zeros(K.shape[0])
    u[free] = np.linalg.solve(K[free, free], -g * F[free])
    le = L / ne
    # root moment from the first element's nodal forces (exact for Hermite elements
    # with consistent loads): M(0) = -(k u - f)[1] of element 0
    k, _, f = element_matrices(le, EI, rhoA)
    end_forces = k @ u[0:4] + g * f
    return u[-2], -end_forces[1]
