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
def _chol6_inplace(A):
    """A's lower triangle ← L with A = L Lᵀ for a 6×6 SPD matrix (Cholesky, no pivoting)."""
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


@njit(cache=True, inline="always")
def _chol6_solve(L, b, out):
    """out = (L Lᵀ)⁻¹ b with L in the lower triangle of a 6×6 array; ``out`` may be ``b``."""
    for i in range(6):
        s = b[i]
        for k in range(i):
            s -= L[i, k] * out[k]
        out[i] = s / L[i, i]
    for i in range(5, -1, -1):
        s = out[i]
        for k in range(i + 1, 6):
            s -= L[k, i] * out[k]
        out[i] = s / L[i, i]


@njit(cache=True)
def aba_workspace(nb):
    """The temporaries of :func:`aba_ws` for a tree of nb bodies, (IA, pA, U, A, Dinv, u): allocate
    once, reuse for every call."""
    return (np.empty((nb, 6, 6)), np.empty((nb, 6)), np.empty((nb, 6)), np.empty((nb, 6)), np.empty(nb),
            np.empty(nb))


@njit(cache=True, _nrt=False)
def aba_inertias(parent, S, I6, Rrel, prel, ws):
    """The half of the ABA that depends on the configuration alone (THEORY §5), into ``ws``.

    Each body's articulated inertia is reduced in place to I^a_i = I^A_i − U_i D_i⁻¹ U_iᵀ
    (U_i = I^A_i S_i, D_i = S_iᵀ U_i) and added to its parent's; the base's I^A_0 is left
    Cholesky-factorized. Any number of :func:`aba_accelerations` can follow.
    """
    IA, _, U, _, Dinv, _ = ws
    nb = parent.shape[0]
    for i in range(nb):
        for r in range(6):
            for c in range(6):
                IA[i, r, c] = I6[i, r, c]
    for i in range(nb - 1, 0, -1):
        Ii = IA[i]
        Ui = U[i]
        _matvec6(Ii, S[i], Ui)
        d = 0.0
        for k in range(6):
            d += S[i, k] * Ui[k]
        Dinv[i] = 1.0 / d
        for r in range(6):
            for c in range(6):
                Ii[r, c] = Ii[r, c] - Ui[r] * Ui[c] * Dinv[i]
        inertia_to_parent(Rrel[i], prel[i], Ii, IA[parent[i]])
    _chol6_inplace(IA[0])


@njit(cache=True, _nrt=False)
def aba_accelerations(parent, S, Rrel, prel, cv, tau, ws, out):
    """ν̇ (gravity aside) from the bias wrenches the caller left in ws's pA, after :func:`aba_inertias`.

    The backward pass adds p^a_i = p^A_i + I^a_i c_i + U_i D_i⁻¹ u_i to the parent's bias,
    u_i = τ_i − S_iᵀ p^A_i; the forward pass gives each body's acceleration relative to
    the gravity field, A[i] = X_i A[λ(i)] + c_i + S_i θ̈_i (A[i] holds p^a_i until then).
    """
    IA, pA, U, A, Dinv, u = ws
    nb = parent.shape[0]
    for i in range(nb - 1, 0, -1):
        sp = 0.0
        for k in range(6):
            sp += S[i, k] * pA[i, k]
        u[i] = tau[i - 1] - sp
        pa = A[i]
        _matvec6(IA[i], cv[i], pa)
        for k in range(6):
            pa[k] += pA[i, k] + U[i, k] * u[i] * Dinv[i]
        lam = parent[i]
        force_to_parent(Rrel[i], prel[i], pa, pa)  # in place: it reads F before writing out
        for k in range(6):
            pA[lam, k] += pa[k]
    for k in range(6):
        pA[0, k] = -pA[0, k]
    _chol6_solve(IA[0], pA[0], A[0])
    for k in range(6):
        out[k] = A[0, k]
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


@njit(cache=True, inline="always")
def velocity_bias(I6, V, pA, tmp):
    """pA[i] ← V_i ×* I_i V_i, the velocity-product wrench of every body (tmp: an (nb, 6) scratch)."""
    for i in range(V.shape[0]):
        _matvec6(I6[i], V[i], tmp[i])
        force_cross(V[i], tmp[i], pA[i])


@njit(cache=True, _nrt=False)
def aba_ws(parent, S, I6, gravity, Rrel, prel, V, cv, tau, fext_base, out, ws):
    """out ← ν̇ by Featherstone's floating-base ABA, O(n) (THEORY §5), from precomputed transforms and
    velocities, its temporaries in ``ws`` (from :func:`aba_workspace`): allocation-free.

    Accelerations are computed relative to the gravity field (a' = a − a_g) and the
    base's a_g added back at the end.
    """
    _, pA, _, A, _, _ = ws
    aba_inertias(parent, S, I6, Rrel, prel, ws)
    velocity_bias(I6, V, pA, A)
    for k in range(6):
        pA[0, k] -= fext_base[k]
    aba_accelerations(parent, S, Rrel, prel, cv, tau, ws, out)
    R0 = Rrel[0]
    for k in range(3):
        out[k] += R0[0, k] * gravity[0] + R0[1, k] * gravity[1] + R0[2, k] * gravity[2]


