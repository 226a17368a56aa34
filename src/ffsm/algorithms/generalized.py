"""The generalized Jacobian J_g and the generalized inertia M* (THEORY §4), and a small SPD solver.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .crba import (
    composite_inertias,
    crba_from,
)
from .kinematics import (
    frame_jacobian_from,
    transforms,
)
from .momentum import (
    wrench_inertial_to_base,
)
from .spatial import (
    _matvec6,
    force_to_parent,
    mm3,
    mv3,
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
        d = np.sqrt(s)
        A[j, j] = d
        r = 1.0 / d  # one division a column; the column's entries multiply
        for i in range(j + 1, n):
            s = A[i, j]
            for k in range(j):
                s -= A[i, k] * A[j, k]
            A[i, j] = s * r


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
def generalized_jacobian_into(parent, jtype, placement, S, I6, q, body, offset, psi, Jg, drift):
    """(Jg, drift) ← J_g = J_m − J_b H_bb⁻¹ H_bm and J_b H_bb⁻¹ Ad_{g_ib0}ᵀ Ψ (THEORY §4).

    H_bb and H_bm come from the composite inertias alone (the first six rows of
    CRBA), so this costs one backward pass, not a full H; column i of H_bm is
    Ad_{g_b0,i⁻¹}ᵀ Ic_i Y_i, with each body's pose g_b0,i relative to the base found in one
    forward pass, so the whole is O(n) for any tree.
    """
    nb = parent.shape[0]
    n = nb - 1
    Rrel, prel = transforms(parent, jtype, placement, S, q)
    Ic = composite_inertias(parent, I6, Rrel, prel)
    # poses relative to the base: (Rb, pb)_i = (Rb, pb)_λ(i) g_λ(i),i, identity at the base
    Rb = np.empty((nb, 3, 3))
    pb = np.zeros((nb, 3))
    for r in range(3):
        for c in range(3):
            Rb[0, r, c] = 1.0 if r == c else 0.0
    for i in range(1, nb):
        lam = parent[i]
        mm3(Rb[lam], Rrel[i], Rb[i])
        mv3(Rb[lam], prel[i], pb[i])
        for r in range(3):
            pb[i, r] += pb[lam, r]
    # RHS = [H_bm | Ad_{g_ib0}ᵀ Ψ]
    RHS = np.empty((6, n + 1))
    Fc = np.empty(6)
    Fp = np.empty(6)
    for i in range(1, nb):
        _matvec6(Ic[i], S[i], Fc)
        force_to_parent(Rb[i], pb[i], Fc, Fp)
        for k in range(6):
            RHS[k, i - 1] = Fp[k]
    hb = wrench_inertial_to_base(q, psi)
    for k in range(6):
        RHS[k, n] = hb[k]
    Y = cholesky_solve(Ic[0], RHS)  # H_bb⁻¹ [H_bm | h_b]
    J = np.empty((6, nb + 5))
    frame_jacobian_from(parent, S, Rrel, prel, body, offset, J)
    for r in range(6):
        for c in range(n):
            acc = J[r, 6 + c]
            for k in range(6):
                acc -= J[r, k] * Y[k, c]
            Jg[r, c] = acc
        acc = 0.0
        for k in range(6):
            acc += J[r, k] * Y[k, n]
        drift[r] = acc


@njit(cache=True)
def generalized_inertia_into(parent, jtype, placement, S, I6, q, M):
    """M ← M* = H_mm − H_bmᵀ H_bb⁻¹ H_bm (THEORY §4)."""
    nv = parent.shape[0] + 5
    Rrel, prel = transforms(parent, jtype, placement, S, q)
    H = np.zeros((nv, nv))
    crba_from(parent, S, I6, Rrel, prel, H)
    Y = cholesky_solve(H[:6, :6].copy(), H[:6, 6:].copy())
    n = nv - 6
    for r in range(n):
        for c in range(n):
            acc = H[6 + r, 6 + c]
            for k in range(6):
                acc -= H[k, 6 + r] * Y[k, c]
            M[r, c] = acc


@njit(cache=True, _nrt=False)
def tool_dynamics_factored(L, J, c, drift, A_t, a_t, Lm, Z, y):
    """(A_t, a_t) of V̇_t = a_t + A_t τ and chol(M*) from the Cholesky factor of H (THEORY §4–5).

    ``L``: H = L Lᵀ in its lower triangle (nv×nv); ``J``: the frame's body Jacobian (6×nv); ``c``: the
    bias (nv, gravity included); ``drift``: J̇ν (6). A_t = J H⁻¹[0; I] and a_t = J̇ν − J H⁻¹ c. With
    Z = J L⁻ᵀ, J H⁻¹ = Z L⁻¹, and L being block lower triangular, L⁻¹[0; I] = [0; L_mm⁻¹]: A_t = Z_m L_mm⁻¹,
    one triangular solve per row, and a_t = J̇ν − Z (L⁻¹c). The trailing block L_mm is the Cholesky
    factor of the Schur complement M* = H_mm − H_bmᵀ H_bb⁻¹ H_bm (H_mm = L_mb L_mbᵀ + L_mm L_mmᵀ, H_bm =
    L_bb L_mbᵀ): it goes to ``Lm`` (n×n, lower triangle; zeros above). ``Z`` (6×nv) and ``y`` (2, nv)
    are scratch.
    """
    nv = L.shape[0]
    n = nv - 6
    rd, yc = y[0], y[1]
    for i in range(nv):
        rd[i] = 1.0 / L[i, i]  # all of them first: the substitutions below multiply
    for r in range(6):  # Z = J L⁻ᵀ: L zᵀ = jᵀ for each row
        for i in range(nv):
            s = J[r, i]
            for k in range(i):
                s -= L[i, k] * Z[r, k]
            Z[r, i] = s * rd[i]
    for i in range(nv):  # L⁻¹ c
        s = c[i]
        for k in range(i):
            s -= L[i, k] * yc[k]
        yc[i] = s * rd[i]
    for r in range(6):
        s = drift[r]
        for k in range(nv):
            s -= Z[r, k] * yc[k]
        a_t[r] = s
        for j in range(n - 1, -1, -1):  # a L_mm = z_m, from the last column
            s = Z[r, 6 + j]
            for k in range(j + 1, n):
                s -= A_t[r, k] * L[6 + k, 6 + j]
            A_t[r, j] = s * rd[6 + j]
    for i in range(n):
        for j in range(n):
            Lm[i, j] = L[6 + i, 6 + j] if j <= i else 0.0
