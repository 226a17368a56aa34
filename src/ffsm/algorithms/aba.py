"""Articulated bodies: forward dynamics ν̇, O(n) (THEORY §5).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .kinematics import (
    kinematics,
)
from .spatial import (
    _matvec6,
    force_cross,
    force_to_parent,
    inertia_to_parent,
    motion_to_child,
)


# ----------------------------------------------------------------------------- ABA
@njit(cache=True, inline="always")
def _solve6_spd_inplace(A, b, out):
    """out = A⁻¹ b for a 6×6 SPD matrix (Cholesky, no pivoting), factorizing A's lower triangle in
    place; ``out`` may be ``b``."""
    for j in range(6):
        s = A[j, j]
        for k in range(j):
            s -= A[j, k] * A[j, k]
        A[j, j] = np.sqrt(s)
        for i in range(j + 1, 6):
            s = A[i, j]
            for k in range(j):
                s -= A[i, k] * A[j, k]
            A[i, j] = s / A[j, j]
    for i in range(6):
        s = b[i]
        for k in range(i):
            s -= A[i, k] * out[k]
        out[i] = s / A[i, i]
    for i in range(5, -1, -1):
        s = out[i]
        for k in range(i + 1, 6):
            s -= A[k, i] * out[k]
        out[i] = s / A[i, i]


@njit(cache=True, inline="always")
def _solve6_spd(A, b, out):
    """out = A⁻¹ b for a 6×6 SPD matrix (Cholesky, no pivoting); A is left as it is."""
    _solve6_spd_inplace(A.copy(), b, out)


@njit(cache=True)
def aba_workspace(nb):
    """The temporaries of :func:`aba_ws` for a tree of nb bodies, (IA, pA, U, A, Dinv, u): allocate
    once, reuse for every call."""
    return (np.empty((nb, 6, 6)), np.empty((nb, 6)), np.empty((nb, 6)), np.empty((nb, 6)), np.empty(nb),
            np.empty(nb))


@njit(cache=True)
def aba_ws(parent, S, I6, gravity, Rrel, prel, V, cv, tau, fext_base, out, ws):
    """:func:`aba_from` with its temporaries in ``ws`` (from :func:`aba_workspace`): allocation-free.

    Accelerations are computed relative to the gravity field (a' = a − a_g) and the
    base's a_g added back at the end. Each body's articulated inertia is reduced in
    place, I^a_i = I^A_i − U_i D_i⁻¹ U_iᵀ, and A[i] holds its bias p^a_i until the
    forward pass overwrites it with the acceleration.
    """
    IA, pA, U, A, Dinv, u = ws
    nb = parent.shape[0]
    for i in range(nb):
        for r in range(6):
            for c in range(6):
                IA[i, r, c] = I6[i, r, c]
        _matvec6(I6[i], V[i], A[i])
        force_cross(V[i], A[i], pA[i])
    for k in range(6):
        pA[0, k] -= fext_base[k]
    for i in range(nb - 1, 0, -1):
        Ii = IA[i]
        Ui = U[i]
        _matvec6(Ii, S[i], Ui)
        d = 0.0
        sp = 0.0
        for k in range(6):
            d += S[i, k] * Ui[k]
            sp += S[i, k] * pA[i, k]
        Dinv[i] = 1.0 / d
        u[i] = tau[i - 1] - sp
        for r in range(6):
            for c in range(6):
                Ii[r, c] = Ii[r, c] - Ui[r] * Ui[c] * Dinv[i]
        pa = A[i]
        _matvec6(Ii, cv[i], pa)
        for k in range(6):
            pa[k] += pA[i, k] + Ui[k] * u[i] * Dinv[i]
        lam = parent[i]
        inertia_to_parent(Rrel[i], prel[i], Ii, IA[lam])
        force_to_parent(Rrel[i], prel[i], pa, pa)  # in place: it reads F before writing out
        for k in range(6):
            pA[lam, k] += pa[k]
    for k in range(6):
        pA[0, k] = -pA[0, k]
    _solve6_spd_inplace(IA[0], pA[0], A[0])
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


@njit(cache=True)
def aba_from(parent, S, I6, gravity, Rrel, prel, V, cv, tau, fext_base, out):
    """ν̇ by Featherstone's floating-base ABA, O(n), from precomputed transforms and velocities."""
    aba_ws(parent, S, I6, gravity, Rrel, prel, V, cv, tau, fext_base, out, aba_workspace(parent.shape[0]))


@njit(cache=True)
def aba(parent, jtype, placement, S, I6, gravity, q, v, tau, fext_base):
    """Forward dynamics ν̇ of the free-floating tree (THEORY §5)."""
    nb = parent.shape[0]
    Rrel, prel, V, cv = kinematics(parent, jtype, placement, S, q, v)
    out = np.empty(nb + 5)
    aba_from(parent, S, I6, gravity, Rrel, prel, V, cv, tau, fext_base, out)
    return out
