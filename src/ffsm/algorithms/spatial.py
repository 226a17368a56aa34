"""Spatial algebra in [v; ω] order for the compiled kernels (Featherstone 2008): motion and force
transforms between a child and its parent, cross products, the inertia transform, 3×3 helpers.

For g = g_λ(i),i = (R, p): X V = Ad_{g⁻¹} V = [Rᵀ(v + ω × p); Rᵀω] (motion into the child),
Xᵀ F = Ad_{g⁻¹}ᵀ F = [R f; R n + p × R f] (force into the parent).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ..lie import quat_to_rot_into


# ----------------------------------------------------------------------------- small helpers
@njit(cache=True, inline="always")
def cross3(a, b, out):
    """out = a × b (3-vectors)."""
    out[0] = a[1] * b[2] - a[2] * b[1]
    out[1] = a[2] * b[0] - a[0] * b[2]
    out[2] = a[0] * b[1] - a[1] * b[0]


@njit(cache=True, inline="always")
def all_finite(x):
    """Whether every entry of the vector x is finite."""
    for i in range(x.shape[0]):
        if not np.isfinite(x[i]):
            return False
    return True


@njit(cache=True, inline="always")
def motion_to_child(R, p, V, out):
    """out = Ad_{g⁻¹} V for g = (R, p)."""
    w0, w1, w2 = V[3], V[4], V[5]
    # v + ω × p
    a0 = V[0] + w1 * p[2] - w2 * p[1]
    a1 = V[1] + w2 * p[0] - w0 * p[2]
    a2 = V[2] + w0 * p[1] - w1 * p[0]
    for k in range(3):
        out[k] = R[0, k] * a0 + R[1, k] * a1 + R[2, k] * a2
        out[3 + k] = R[0, k] * w0 + R[1, k] * w1 + R[2, k] * w2


@njit(cache=True, inline="always")
def force_to_parent(R, p, F, out):
    """out = Ad_{g⁻¹}ᵀ F for g = (R, p): a child's wrench in the parent's frame."""
    f0 = R[0, 0] * F[0] + R[0, 1] * F[1] + R[0, 2] * F[2]
    f1 = R[1, 0] * F[0] + R[1, 1] * F[1] + R[1, 2] * F[2]
    f2 = R[2, 0] * F[0] + R[2, 1] * F[1] + R[2, 2] * F[2]
    n0 = R[0, 0] * F[3] + R[0, 1] * F[4] + R[0, 2] * F[5]
    n1 = R[1, 0] * F[3] + R[1, 1] * F[4] + R[1, 2] * F[5]
    n2 = R[2, 0] * F[3] + R[2, 1] * F[4] + R[2, 2] * F[5]
    out[0] = f0
    out[1] = f1
    out[2] = f2
    out[3] = n0 + p[1] * f2 - p[2] * f1
    out[4] = n1 + p[2] * f0 - p[0] * f2
    out[5] = n2 + p[0] * f1 - p[1] * f0


@njit(cache=True, inline="always")
def force_cross(V, F, out):
    """out = V ×* F = −ad_Vᵀ F = [ω × f; ω × n + v × f]."""
    v0, v1, v2, w0, w1, w2 = V[0], V[1], V[2], V[3], V[4], V[5]
    out[0] = w1 * F[2] - w2 * F[1]
    out[1] = w2 * F[0] - w0 * F[2]
    out[2] = w0 * F[1] - w1 * F[0]
    out[3] = w1 * F[5] - w2 * F[4] + v1 * F[2] - v2 * F[1]
    out[4] = w2 * F[3] - w0 * F[5] + v2 * F[0] - v0 * F[2]
    out[5] = w0 * F[4] - w1 * F[3] + v0 * F[1] - v1 * F[0]


@njit(cache=True, inline="always")
def _matvec6(M, x, out):
    for r in range(6):
        acc = 0.0
        for c in range(6):
            acc += M[r, c] * x[c]
        out[r] = acc


# 3×3 matrices as 9-tuples (row-major) stay in registers: no heap allocation in the hot loops.
@njit(cache=True, inline="always")
def _blk(M, r, c):
    return (M[r, c], M[r, c + 1], M[r, c + 2], M[r + 1, c], M[r + 1, c + 1], M[r + 1, c + 2],
            M[r + 2, c], M[r + 2, c + 1], M[r + 2, c + 2])


@njit(cache=True, inline="always")
def _mul(a, b):
    return (a[0] * b[0] + a[1] * b[3] + a[2] * b[6], a[0] * b[1] + a[1] * b[4] + a[2] * b[7],
            a[0] * b[2] + a[1] * b[5] + a[2] * b[8],
            a[3] * b[0] + a[4] * b[3] + a[5] * b[6], a[3] * b[1] + a[4] * b[4] + a[5] * b[7],
            a[3] * b[2] + a[4] * b[5] + a[5] * b[8],
            a[6] * b[0] + a[7] * b[3] + a[8] * b[6], a[6] * b[1] + a[7] * b[4] + a[8] * b[7],
            a[6] * b[2] + a[7] * b[5] + a[8] * b[8])


@njit(cache=True, inline="always")
def _mul_t(a, b):
    """a bᵀ."""
    return (a[0] * b[0] + a[1] * b[1] + a[2] * b[2], a[0] * b[3] + a[1] * b[4] + a[2] * b[5],
            a[0] * b[6] + a[1] * b[7] + a[2] * b[8],
            a[3] * b[0] + a[4] * b[1] + a[5] * b[2], a[3] * b[3] + a[4] * b[4] + a[5] * b[5],
            a[3] * b[6] + a[4] * b[7] + a[5] * b[8],
            a[6] * b[0] + a[7] * b[1] + a[8] * b[2], a[6] * b[3] + a[7] * b[4] + a[8] * b[5],
            a[6] * b[6] + a[7] * b[7] + a[8] * b[8])


@njit(cache=True, inline="always")
def _tr(a):
    return (a[0], a[3], a[6], a[1], a[4], a[7], a[2], a[5], a[8])


@njit(cache=True, inline="always")
def _mul_skew(a, p0, p1, p2):
    """a p̂ with p̂ = [[0, −p2, p1], [p2, 0, −p0], [−p1, p0, 0]]."""
    return (a[1] * p2 - a[2] * p1, a[2] * p0 - a[0] * p2, a[0] * p1 - a[1] * p0,
            a[4] * p2 - a[5] * p1, a[5] * p0 - a[3] * p2, a[3] * p1 - a[4] * p0,
            a[7] * p2 - a[8] * p1, a[8] * p0 - a[6] * p2, a[6] * p1 - a[7] * p0)


@njit(cache=True, inline="always")
def _skew_mul(p0, p1, p2, a):
    """p̂ a."""
    return (p1 * a[6] - p2 * a[3], p1 * a[7] - p2 * a[4], p1 * a[8] - p2 * a[5],
            p2 * a[0] - p0 * a[6], p2 * a[1] - p0 * a[7], p2 * a[2] - p0 * a[8],
            p0 * a[3] - p1 * a[0], p0 * a[4] - p1 * a[1], p0 * a[5] - p1 * a[2])


@njit(cache=True, inline="always")
def inertia_to_parent(R, p, I, out):
    """out += Xᵀ I X with X = Ad_{g⁻¹}: a child's (articulated) inertia in the parent frame.

    With the symmetric I = [[A, B], [Bᵀ, C]] rotated to A' = RARᵀ, B' = RBRᵀ, C' = RCRᵀ
    and P = [[1, −p̂], [0, 1]]: Xᵀ I X = Pᵀ M P =
    [[A', B' − A'p̂], [(B' − A'p̂)ᵀ, C' − B'ᵀp̂ + p̂B' − p̂A'p̂]] (blocks of 3).
    """
    Rt = _blk(R, 0, 0)
    A = _mul_t(_mul(Rt, _blk(I, 0, 0)), Rt)
    B = _mul_t(_mul(Rt, _blk(I, 0, 3)), Rt)
    C = _mul_t(_mul(Rt, _blk(I, 3, 3)), Rt)
    p0, p1, p2 = p[0], p[1], p[2]
    Ap = _mul_skew(A, p0, p1, p2)
    BTp = _mul_skew(_tr(B), p0, p1, p2)
    pB = _skew_mul(p0, p1, p2, B)
    pAp = _skew_mul(p0, p1, p2, Ap)
    for r in range(3):
        for c in range(3):
            k = 3 * r + c
            out[r, c] += A[k]
            tr_ = B[k] - Ap[k]
            out[r, 3 + c] += tr_
            out[3 + c, r] += tr_
            out[3 + r, 3 + c] += C[k] - BTp[k] + pB[k] - pAp[k]


@njit(cache=True, inline="always")
def rigid_inertia_to_parent(R, p, I, out):
    """out += Xᵀ I X as :func:`inertia_to_parent`, for I of rigid-body form (a body's or a
    composite's: I = [[m 1, −ĥ], [ĥ, I_o]], h = m c): about half the arithmetic.

    With y = R h, the parent-frame blocks are m 1, ĥ' for h' = y + m p, and
    I_o' = R I_o Rᵀ − (p yᵀ + y pᵀ − 2 (y·p) 1) − m (p pᵀ − |p|² 1)
    (from âb̂ = b aᵀ − (a·b) 1 and the parallel-axis theorem).
    """
    m = I[0, 0]
    h0, h1, h2 = I[5, 1], I[3, 2], I[4, 0]
    y0 = R[0, 0] * h0 + R[0, 1] * h1 + R[0, 2] * h2
    y1 = R[1, 0] * h0 + R[1, 1] * h1 + R[1, 2] * h2
    y2 = R[2, 0] * h0 + R[2, 1] * h1 + R[2, 2] * h2
    p0, p1, p2 = p[0], p[1], p[2]
    # T = R I_o (3×3), then the upper triangle of T Rᵀ
    T = _mul(_blk(R, 0, 0), _blk(I, 3, 3))
    yp = 2.0 * (y0 * p0 + y1 * p1 + y2 * p2) + m * (p0 * p0 + p1 * p1 + p2 * p2)
    y = (y0, y1, y2)
    pp = (p0, p1, p2)
    for r in range(3):
        for c in range(r, 3):
            v = T[3 * r] * R[c, 0] + T[3 * r + 1] * R[c, 1] + T[3 * r + 2] * R[c, 2]
            v -= pp[r] * y[c] + y[r] * pp[c] + m * pp[r] * pp[c]
            if r == c:
                v += yp
            out[3 + r, 3 + c] += v
            if r != c:
                out[3 + c, 3 + r] += v
    hp0, hp1, hp2 = y0 + m * p0, y1 + m * p1, y2 + m * p2
    for k in range(3):
        out[k, k] += m
    # top-right −ĥ', bottom-left ĥ'
    out[0, 4] += hp2
    out[0, 5] -= hp1
    out[1, 3] -= hp2
    out[1, 5] += hp0
    out[2, 3] += hp1
    out[2, 4] -= hp0
    out[4, 0] += hp2
    out[5, 0] -= hp1
    out[3, 1] -= hp2
    out[5, 1] += hp0
    out[3, 2] += hp1
    out[4, 2] -= hp0


# ----------------------------------------------------------------------------- 3×3 helpers
# Explicit loops: numba's ``@`` on 3×3 arrays calls BLAS, which costs more than the product.
@njit(cache=True, inline="always")
def mm3(A, B, out):
    """out = A B (3×3)."""
    for r in range(3):
        a0, a1, a2 = A[r, 0], A[r, 1], A[r, 2]
        for c in range(3):
            out[r, c] = a0 * B[0, c] + a1 * B[1, c] + a2 * B[2, c]


@njit(cache=True, inline="always")
def mv3(A, x, out):
    """out = A x (3×3 · 3)."""
    x0, x1, x2 = x[0], x[1], x[2]
    for r in range(3):
        out[r] = A[r, 0] * x0 + A[r, 1] * x1 + A[r, 2] * x2


@njit(cache=True, inline="always")
def quat_into(qv, R):
    """R from the quaternion (x, y, z, w) stored in qv[3:7] (the base of q, THEORY §1)."""
    quat_to_rot_into(qv[3], qv[4], qv[5], qv[6], R)
