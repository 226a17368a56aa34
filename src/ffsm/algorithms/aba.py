"""Articulated bodies: forward dynamics ν̇, O(n) (THEORY §5).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .spatial import (
    _matvec6,
    force_cross,
    force_to_parent,
    inertia_to_parent,
    motion_to_child,
)


# ----------------------------------------------------------------------------- ABA
@njit(cache=True, inline="always")
def _solve6_spd(A, b, out):
    """out = A⁻¹ b for a 6×6 SPD matrix (Cholesky, no pivoting)."""
    L = np.zeros((6, 6))
    for j in range(6):
        s = A[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        L[j, j] = np.sqrt(s)
        for i in range(j + 1, 6):
            s = A[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            L[i, j] = s / L[j, j]
    y = np.empty(6)
    for i in range(6):
        s = b[i]
        for k in range(i):
            s -= L[i, k] * y[k]
        y[i] = s / L[i, i]
    for i in range(5, -1, -1):
        s = y[i]
        for k in range(i + 1, 6):
            s -= L[k, i] * out[k]
        out[i] = s / L[i, i]


@njit(cache=True)
def aba_from(parent, S, I6, gravity, Rrel, prel, V, cv, tau, fext_base, out):
    """ν̇ by Featherstone's floating-base ABA, O(n), from precomputed transforms and velocities.

    Accelerations are computed relative to the gravity field (a' = a − a_g) and the
    base's a_g added back at the end.
    """
    nb = parent.shape[0]
    IA = I6.copy()
    pA = np.empty((nb, 6))
    tmp = np.empty(6)
    for i in range(nb):
        _matvec6(I6[i], V[i], tmp)
        force_cross(V[i], tmp, pA[i])
    for k in range(6):
        pA[0, k] -= fext_base[k]
    U = np.empty((nb, 6))
    Dinv = np.empty(nb)
    u = np.empty(nb)
    Ia = np.empty((6, 6))
    pa = np.empty(6)
    for i in range(nb - 1, 0, -1):
        _matvec6(IA[i], S[i], U[i])
        d = 0.0
        sp = 0.0
        for k in range(6):
            d += S[i, k] * U[i, k]
            sp += S[i, k] * pA[i, k]
        Dinv[i] = 1.0 / d
        u[i] = tau[i - 1] - sp
        for r in range(6):
            for c in range(6):
                Ia[r, c] = IA[i, r, c] - U[i, r] * U[i, c] * Dinv[i]
        _matvec6(Ia, cv[i], pa)
        for k in range(6):
            pa[k] += pA[i, k] + U[i, k] * u[i] * Dinv[i]
        lam = parent[i]
        inertia_to_parent(Rrel[i], prel[i], Ia, IA[lam])
        force_to_parent(Rrel[i], prel[i], pa, tmp)
        for k in range(6):
            pA[lam, k] += tmp[k]
    A = np.empty((nb, 6))
    for k in range(6):
        tmp[k] = -pA[0, k]
    _solve6_spd(IA[0], tmp, A[0])
    R0 = Rrel[0]
    for k in range(6):
        out[k] = A[0, k]
    for k in range(3):
        out[k] += R0[0, k] * gravity[0] + R0[1, k] * gravity[1] + R0[2, k] * gravity[2]
    for i in range(1, nb):
        motion_to_child(Rrel[i], prel[i], A[parent[i]], A[i])
        acc = 0.0
        for k in range(6):
            A[i, k] += cv[i, k]
            acc += U[i, k] * A[i, k]
        qdd = (u[i] - acc) * Dinv[i]
        out[5 + i] = qdd
        for k in range(6):
            A[i, k] += S[i, k] * qdd
