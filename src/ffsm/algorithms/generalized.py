"""The generalized Jacobian J_g and the generalized inertia M* (THEORY §4), and a small SPD solver.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .crba import (
    composite_inertias,
    crba,
)
from .kinematics import (
    _frame_jacobian_from,
    transforms,
)
from .momentum import (
    wrench_inertial_to_base,
)
from .spatial import (
    _matvec6,
    force_to_parent,
)


# ----------------------------------------------------------------------------- linear algebra
@njit(cache=True, _nrt=False)
def cholesky_inplace(A):
    """A's lower triangle ← L with A = L Lᵀ, A symmetric positive definite (n×n).

    A pivot ≤ 0 (A not SPD) is replaced by 1e-300: a huge, finite result for the
    caller's checks.
    """
    n = A.shape[0]
    for j in range(n):
        s = A[j, j]
        for k in range(j):
            s -= A[j, k] * A[j, k]
        if s <= 0.0:
            s = 1e-300
        A[j, j] = np.sqrt(s)
        for i in range(j + 1, n):
            s = A[i, j]
            for k in range(j):
                s -= A[i, k] * A[j, k]
            A[i, j] = s / A[j, j]


@njit(cache=True, _nrt=False)
def cholesky_solve_factored(L, X):
    """X ← (L Lᵀ)⁻¹ X, column by column, with L in the lower triangle of L (n×n), X (n×k)."""
    n = L.shape[0]
    for c in range(X.shape[1]):
        for i in range(n):
            s = X[i, c]
            for k in range(i):
                s -= L[i, k] * X[k, c]
            X[i, c] = s / L[i, i]
        for i in range(n - 1, -1, -1):
            s = X[i, c]
            for k in range(i + 1, n):
                s -= L[k, i] * X[k, c]
            X[i, c] = s / L[i, i]


@njit(cache=True)
def cholesky_solve(A, B):
    """A⁻¹ B for a symmetric positive definite A (n×n) and B (n×k)."""
    L = A.copy()
    cholesky_inplace(L)
    X = B.copy()
    cholesky_solve_factored(L, X)
    return X


@njit(cache=True)
def generalized_jacobian(parent, jtype, placement, S, I6, q, body, offset, psi):
    """J_g = J_m − J_b H_bb⁻¹ H_bm and drift J_b H_bb⁻¹ Ad_{g_ib0}ᵀ Ψ (THEORY §4).

    H_bb and H_bm come from the composite inertias alone (the first six rows of
    CRBA), so this costs one backward pass, not a full H.
    """
    nb = parent.shape[0]
    n = nb - 1
    Rrel, prel = transforms(parent, jtype, placement, S, q)
    Ic = composite_inertias(parent, I6, Rrel, prel)
    # RHS = [H_bm | Ad_{g_ib0}ᵀ Ψ]
    RHS = np.empty((6, n + 1))
    Fc = np.empty(6)
    Fp = np.empty(6)
    for i in range(1, nb):
        _matvec6(Ic[i], S[i], Fc)
        j = i
        while j > 0:
            force_to_parent(Rrel[j], prel[j], Fc, Fp)
            for k in range(6):
                Fc[k] = Fp[k]
            j = parent[j]
        for k in range(6):
            RHS[k, i - 1] = Fc[k]
    hb = wrench_inertial_to_base(q, psi)
    for k in range(6):
        RHS[k, n] = hb[k]
    Y = cholesky_solve(Ic[0], RHS)  # H_bb⁻¹ [H_bm | h_b]
    J = np.empty((6, nb + 5))
    _frame_jacobian_from(parent, S, Rrel, prel, body, offset, J)
    Jg = np.empty((6, n))
    drift = np.zeros(6)
    for r in range(6):
        for c in range(n):
            acc = J[r, 6 + c]
            for k in range(6):
                acc -= J[r, k] * Y[k, c]
            Jg[r, c] = acc
        for k in range(6):
            drift[r] += J[r, k] * Y[k, n]
    return Jg, drift


@njit(cache=True)
def generalized_inertia(parent, jtype, placement, S, I6, q):
    """M* = H_mm − H_bmᵀ H_bb⁻¹ H_bm (THEORY §4)."""
    H = crba(parent, jtype, placement, S, I6, q)
    Y = cholesky_solve(H[:6, :6].copy(), H[:6, 6:].copy())
    n = H.shape[0] - 6
    M = np.empty((n, n))
    for r in range(n):
        for c in range(n):
            acc = H[6 + r, 6 + c]
            for k in range(6):
                acc -= H[k, 6 + r] * Y[k, c]
            M[r, c] = acc
    return M
