"""Articulated bodies: forward dynamics ν̇, O(n) (THEORY §5).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .spatial import (
    _dot_S,
    _joint_kind,
    _matvec6,
    _times_S,
    articulated_to_parent,
    force_to_parent,
    motion_to_child,
)


# ----------------------------------------------------------------------------- ABA
@njit(cache=True, inline="always")
def _sym3_inverse(a00, a01, a02, a11, a12, a22):
    """The upper triangle of the inverse of a symmetric positive definite 3×3 matrix (its upper triangle
    given): the adjugate over the determinant, one division."""
    c00 = a11 * a22 - a12 * a12
    c01 = a02 * a12 - a01 * a22
    c02 = a01 * a12 - a02 * a11
    c11 = a00 * a22 - a02 * a02
    c12 = a01 * a02 - a00 * a12
    c22 = a00 * a11 - a01 * a01
    r = 1.0 / (a00 * c00 + a01 * c01 + a02 * c02)
    return c00 * r, c01 * r, c02 * r, c11 * r, c12 * r, c22 * r


@njit(cache=True, inline="always")
def _spd6_solve(M, b, out):
    """out = M⁻¹ b for a 6×6 symmetric positive definite M (read from its lower triangle) by block
    elimination on its 3×3 blocks M = [[A, B], [Bᵀ, C]]: x₂ = S⁻¹(b₂ − Bᵀ A⁻¹ b₁) with the Schur
    complement S = C − Bᵀ A⁻¹ B (positive definite as M is), x₁ = A⁻¹ b₁ − (A⁻¹B) x₂, the two 3×3
    inverses by their adjugates. On the ABA's critical path (the base, THEORY §5): two divisions
    instead of a factorization's six, each a chain of several products' latency; the residual stays
    round-off of M's size (tests/test_specialised_paths.py). ``out`` may be ``b``; M is left as it was."""
    i00, i01, i02, i11, i12, i22 = _sym3_inverse(M[0, 0], M[1, 0], M[2, 0], M[1, 1], M[2, 1], M[2, 2])
    # Y = A⁻¹ B, with B[r, c] = M[3 + c, r] from the lower triangle
    y00 = i00 * M[3, 0] + i01 * M[3, 1] + i02 * M[3, 2]
    y10 = i01 * M[3, 0] + i11 * M[3, 1] + i12 * M[3, 2]
    y20 = i02 * M[3, 0] + i12 * M[3, 1] + i22 * M[3, 2]
    y01 = i00 * M[4, 0] + i01 * M[4, 1] + i02 * M[4, 2]
    y11 = i01 * M[4, 0] + i11 * M[4, 1] + i12 * M[4, 2]
    y21 = i02 * M[4, 0] + i12 * M[4, 1] + i22 * M[4, 2]
    y02 = i00 * M[5, 0] + i01 * M[5, 1] + i02 * M[5, 2]
    y12 = i01 * M[5, 0] + i11 * M[5, 1] + i12 * M[5, 2]
    y22 = i02 * M[5, 0] + i12 * M[5, 1] + i22 * M[5, 2]
    j00, j01, j02, j11, j12, j22 = _sym3_inverse(
        M[3, 3] - (M[3, 0] * y00 + M[3, 1] * y10 + M[3, 2] * y20),
        M[4, 3] - (M[3, 0] * y01 + M[3, 1] * y11 + M[3, 2] * y21),
        M[5, 3] - (M[3, 0] * y02 + M[3, 1] * y12 + M[3, 2] * y22),
        M[4, 4] - (M[4, 0] * y01 + M[4, 1] * y11 + M[4, 2] * y21),
        M[5, 4] - (M[4, 0] * y02 + M[4, 1] * y12 + M[4, 2] * y22),
        M[5, 5] - (M[5, 0] * y02 + M[5, 1] * y12 + M[5, 2] * y22))
    b0, b1, b2, b3, b4, b5 = b[0], b[1], b[2], b[3], b[4], b[5]
    z0 = i00 * b0 + i01 * b1 + i02 * b2
    z1 = i01 * b0 + i11 * b1 + i12 * b2
    z2 = i02 * b0 + i12 * b1 + i22 * b2
    r0 = b3 - (M[3, 0] * z0 + M[3, 1] * z1 + M[3, 2] * z2)
    r1 = b4 - (M[4, 0] * z0 + M[4, 1] * z1 + M[4, 2] * z2)
    r2 = b5 - (M[5, 0] * z0 + M[5, 1] * z1 + M[5, 2] * z2)
    x3 = j00 * r0 + j01 * r1 + j02 * r2
    x4 = j01 * r0 + j11 * r1 + j12 * r2
    x5 = j02 * r0 + j12 * r1 + j22 * r2
    out[0] = z0 - (y00 * x3 + y01 * x4 + y02 * x5)
    out[1] = z1 - (y10 * x3 + y11 * x4 + y12 * x5)
    out[2] = z2 - (y20 * x3 + y21 * x4 + y22 * x5)
    out[3] = x3
    out[4] = x4
    out[5] = x5


@njit(cache=True)
def aba_workspace(nb):
    """The temporaries of :func:`aba_ws` for a tree of nb bodies, (IA, pA, U, A, Dinv, u): allocate
    once, reuse for every call."""
    return (np.empty((nb, 6, 6)), np.empty((nb, 6)), np.empty((nb, 6)), np.empty((nb, 6)), np.empty(nb),
            np.empty(nb))


@njit(cache=True, inline="always")
def _copy_inertias(I6, IA):
    for i in range(I6.shape[0]):
        for r in range(6):
            for c in range(6):
                IA[i, r, c] = I6[i, r, c]


@njit(cache=True, inline="always")
def _articulated_step(parent, S, Rrel, prel, ws, i, kind):
    """Body i's U_i = I^A_i S_i and D_i⁻¹ = 1/(S_iᵀU_i), and its reduced I^a_i = I^A_i − U_i D_i⁻¹ U_iᵀ added to
    the parent's as it is formed (:func:`~ffsm.algorithms.spatial.articulated_to_parent`; I^A_i is left as
    it was). A revolute or prismatic S_i has three nonzero entries: U_i reads three columns of I^A_i."""
    IA, _, U, _, Dinv, _ = ws
    Ii = IA[i]
    Ui = U[i]
    _times_S(Ii, S, i, kind, Ui)
    Dinv[i] = 1.0 / _dot_S(S, i, kind, Ui)
    articulated_to_parent(Rrel[i], prel[i], Ii, Ui, Dinv[i], IA[parent[i]])


@njit(cache=True, inline="always")
def _bias_step(parent, S, Rrel, prel, cv, tau, ws, i, kind):
    """Body i's u_i = τ_i − S_iᵀ p^A_i and p^a_i = p^A_i + I^A_i c_i + U_i D_i⁻¹ (u_i − U_iᵀ c_i) added to the
    parent's bias (p^a_i = p^A_i + I^a_i c_i + U_i D_i⁻¹ u_i with I^a_i = I^A_i − U_i D_i⁻¹ U_iᵀ)."""
    IA, pA, U, A, Dinv, u = ws
    u[i] = tau[i - 1] - _dot_S(S, i, kind, pA[i])
    pa = A[i]
    ci = cv[i]
    _matvec6(IA[i], ci, pa)
    Ui = U[i]
    w = (u[i] - (Ui[0] * ci[0] + Ui[1] * ci[1] + Ui[2] * ci[2] + Ui[3] * ci[3] + Ui[4] * ci[4] + Ui[5] * ci[5])) \
        * Dinv[i]
    for k in range(6):
        pa[k] += pA[i, k] + Ui[k] * w
    lam = parent[i]
    force_to_parent(Rrel[i], prel[i], pa, pa)  # in place: it reads F before writing out
    for k in range(6):
        pA[lam, k] += pa[k]


@njit(cache=True, inline="always")
def _forward_pass(parent, S, Rrel, prel, cv, ws, out, general):
    """The base's acceleration from I^A_0 and p^A_0 (I^A_0 a_0 = −p^A_0), then each body's, A[i] = X_i A[λ(i)] + c_i +
    S_i θ̈_i with θ̈_i = D_i⁻¹ (u_i − U_iᵀ (X_i A[λ(i)] + c_i)), relative to the gravity field."""
    IA, pA, U, A, Dinv, u = ws
    for k in range(6):
        pA[0, k] = -pA[0, k]
    _spd6_solve(IA[0], pA[0], A[0])
    for k in range(6):
        out[k] = A[0, k]
    for i in range(1, parent.shape[0]):
        Ai = A[i]
        motion_to_child(Rrel[i], prel[i], A[parent[i]], Ai)
        Ui = U[i]
        acc = 0.0
        for k in range(6):
            Ai[k] += cv[i, k]
            acc += Ui[k] * Ai[k]
        qdd = (u[i] - acc) * Dinv[i]
        out[5 + i] = qdd
        kind = _joint_kind(S, i, general)
        if kind == 1:
            Ai[3] += S[i, 3] * qdd
            Ai[4] += S[i, 4] * qdd
            Ai[5] += S[i, 5] * qdd
        elif kind == 2:
            Ai[0] += S[i, 0] * qdd
            Ai[1] += S[i, 1] * qdd
            Ai[2] += S[i, 2] * qdd
        else:
            for k in range(6):
                Ai[k] += S[i, k] * qdd


@njit(cache=True, inline="always")
def velocity_bias(I6, V, pA, tmp):
    """pA[i] ← V_i ×* I_i V_i, the velocity-product wrench of every body (tmp: an (nb, 6) scratch, unused).

    A body's inertia has rigid-body form, I = [[m 1, −ĥ], [ĥ, I_o]] (h = m c, :func:`ffsm.model.model.
    spatial_inertia`), so I V = [m v − h × ω; h × v + I_o ω], and V ×* F = [ω × f; ω × n + v × f]."""
    for i in range(V.shape[0]):
        I = I6[i]
        m, h0, h1, h2 = I[0, 0], I[5, 1], I[3, 2], I[4, 0]
        v0, v1, v2, w0, w1, w2 = V[i, 0], V[i, 1], V[i, 2], V[i, 3], V[i, 4], V[i, 5]
        f0 = m * v0 - (h1 * w2 - h2 * w1)
        f1 = m * v1 - (h2 * w0 - h0 * w2)
        f2 = m * v2 - (h0 * w1 - h1 * w0)
        n0 = h1 * v2 - h2 * v1 + I[3, 3] * w0 + I[3, 4] * w1 + I[3, 5] * w2
        n1 = h2 * v0 - h0 * v2 + I[4, 3] * w0 + I[4, 4] * w1 + I[4, 5] * w2
        n2 = h0 * v1 - h1 * v0 + I[5, 3] * w0 + I[5, 4] * w1 + I[5, 5] * w2
        p = pA[i]
        p[0] = w1 * f2 - w2 * f1
        p[1] = w2 * f0 - w0 * f2
        p[2] = w0 * f1 - w1 * f0
        p[3] = w1 * n2 - w2 * n1 + v1 * f2 - v2 * f1
        p[4] = w2 * n0 - w0 * n2 + v2 * f0 - v0 * f2
        p[5] = w0 * n1 - w1 * n0 + v0 * f1 - v1 * f0


@njit(cache=True, _nrt=False)
def aba_ws(parent, S, I6, gravity, Rrel, prel, V, cv, tau, fext_base, out, ws, general=False):
    """out ← ν̇ by Featherstone's floating-base ABA, O(n) (THEORY §5), from precomputed transforms and
    velocities, its temporaries in ``ws`` (from :func:`aba_workspace`): allocation-free. ``general``:
    every joint through the 6-vector S_i (the reference of the joint-type paths).

    One backward pass carries each body's articulated inertia and bias to its parent together; the
    base's system I^A_0 a_0 = −p^A_0 is solved by block elimination (:func:`_spd6_solve`) and the
    forward pass gives the accelerations, relative to the gravity field (a' = a − a_g), the base's a_g
    added back at the end. Compiled once, not inlined into its callers: LLVM inlines it where that pays,
    and numba's own inlining of it into each caller doubled the first run's compile time (51 → 121 s for
    a P2 simulate) for no measured speed.
    """
    IA, pA, _, A, _, _ = ws
    _copy_inertias(I6, IA)
    velocity_bias(I6, V, pA, A)
    for k in range(6):
        pA[0, k] -= fext_base[k]
    for i in range(parent.shape[0] - 1, 0, -1):
        kind = _joint_kind(S, i, general)
        _articulated_step(parent, S, Rrel, prel, ws, i, kind)
        _bias_step(parent, S, Rrel, prel, cv, tau, ws, i, kind)
    _forward_pass(parent, S, Rrel, prel, cv, ws, out, general)
    if gravity[0] != 0.0 or gravity[1] != 0.0 or gravity[2] != 0.0:
        R0 = Rrel[0]
        for k in range(3):
            out[k] += R0[0, k] * gravity[0] + R0[1, k] * gravity[1] + R0[2, k] * gravity[2]
