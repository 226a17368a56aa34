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
def _joint_kind(S, i, general):
    """1 if body i's joint is revolute (S_i = [0; a]), 2 if prismatic (S_i = [a; 0]), 0 for the general
    path (a joint twist with both parts, or ``general`` asked for: the reference the tests compare with)."""
    if general:
        return 0
    if S[i, 0] == 0.0 and S[i, 1] == 0.0 and S[i, 2] == 0.0:
        return 1
    if S[i, 3] == 0.0 and S[i, 4] == 0.0 and S[i, 5] == 0.0:
        return 2
    return 0


@njit(cache=True, inline="always")
def _dot_S(S, i, kind, x):
    """S_iᵀ x, over the three entries S_i can have (``kind`` of :func:`_joint_kind`), or all six."""
    if kind == 1:
        return S[i, 3] * x[3] + S[i, 4] * x[4] + S[i, 5] * x[5]
    if kind == 2:
        return S[i, 0] * x[0] + S[i, 1] * x[1] + S[i, 2] * x[2]
    acc = 0.0
    for k in range(6):
        acc += S[i, k] * x[k]
    return acc


@njit(cache=True, inline="always")
def _times_S(M, S, i, kind, out):
    """out = M S_i (M 6×6), over the three columns of M that S_i weighs when it is revolute or prismatic."""
    if kind == 1:
        a0, a1, a2 = S[i, 3], S[i, 4], S[i, 5]
        for r in range(6):
            out[r] = M[r, 3] * a0 + M[r, 4] * a1 + M[r, 5] * a2
    elif kind == 2:
        a0, a1, a2 = S[i, 0], S[i, 1], S[i, 2]
        for r in range(6):
            out[r] = M[r, 0] * a0 + M[r, 1] * a1 + M[r, 2] * a2
    else:
        _matvec6(M, S[i], out)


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
def _rot_sym(R, a00, a01, a02, a11, a12, a22):
    """The upper triangle (00, 01, 02, 11, 12, 22) of R A Rᵀ for a symmetric A given by its upper
    triangle; R a row-major 9-tuple. T = R A, then only the six entries of T Rᵀ that differ."""
    t00 = R[0] * a00 + R[1] * a01 + R[2] * a02
    t01 = R[0] * a01 + R[1] * a11 + R[2] * a12
    t02 = R[0] * a02 + R[1] * a12 + R[2] * a22
    t10 = R[3] * a00 + R[4] * a01 + R[5] * a02
    t11 = R[3] * a01 + R[4] * a11 + R[5] * a12
    t12 = R[3] * a02 + R[4] * a12 + R[5] * a22
    t20 = R[6] * a00 + R[7] * a01 + R[8] * a02
    t21 = R[6] * a01 + R[7] * a11 + R[8] * a12
    t22 = R[6] * a02 + R[7] * a12 + R[8] * a22
    return (t00 * R[0] + t01 * R[1] + t02 * R[2], t00 * R[3] + t01 * R[4] + t02 * R[5],
            t00 * R[6] + t01 * R[7] + t02 * R[8], t10 * R[3] + t11 * R[4] + t12 * R[5],
            t10 * R[6] + t11 * R[7] + t12 * R[8], t20 * R[6] + t21 * R[7] + t22 * R[8])


@njit(cache=True, inline="always")
def _congruence_into(R, p, a, b, c, out):
    """out += Xᵀ I X with X = Ad_{g⁻¹}, g = (R, p), for a symmetric I = [[A, B], [Bᵀ, C]] given as A's and
    C's upper triangles (6-tuples) and B (row-major 9-tuple).

    Rotated, A' = RARᵀ, B' = RBRᵀ, C' = RCRᵀ (A', C' symmetric: six entries each); with P = [[1, −p̂],
    [0, 1]], Xᵀ I X = Pᵀ I' P = [[A', B' − A'p̂], [(B' − A'p̂)ᵀ, C'']], and C'' = C' − B'ᵀp̂ + p̂B' − p̂A'p̂ =
    C' + W + Wᵀ − p̂(A'p̂) with W = p̂B' (p̂ᵀ = −p̂), of which only the upper triangle is computed.
    """
    A00, A01, A02, A11, A12, A22 = _rot_sym(R, a[0], a[1], a[2], a[3], a[4], a[5])
    B = _mul_t(_mul(R, b), R)
    C00, C01, C02, C11, C12, C22 = _rot_sym(R, c[0], c[1], c[2], c[3], c[4], c[5])
    p0, p1, p2 = p[0], p[1], p[2]
    # Q = A'p̂, row r = A'[r, :] × p
    q00, q01, q02 = A01 * p2 - A02 * p1, A02 * p0 - A00 * p2, A00 * p1 - A01 * p0
    q10, q11, q12 = A11 * p2 - A12 * p1, A12 * p0 - A01 * p2, A01 * p1 - A11 * p0
    q20, q21, q22 = A12 * p2 - A22 * p1, A22 * p0 - A02 * p2, A02 * p1 - A12 * p0
    # W = p̂B', column c = p × B'[:, c]
    w00, w01, w02 = p1 * B[6] - p2 * B[3], p1 * B[7] - p2 * B[4], p1 * B[8] - p2 * B[5]
    w10, w11, w12 = p2 * B[0] - p0 * B[6], p2 * B[1] - p0 * B[7], p2 * B[2] - p0 * B[8]
    w20, w21, w22 = p0 * B[3] - p1 * B[0], p0 * B[4] - p1 * B[1], p0 * B[5] - p1 * B[2]
    # C'' (upper triangle), p̂Q likewise column by column
    c00 = C00 + 2.0 * w00 - (p1 * q20 - p2 * q10)
    c01 = C01 + w01 + w10 - (p1 * q21 - p2 * q11)
    c02 = C02 + w02 + w20 - (p1 * q22 - p2 * q12)
    c11 = C11 + 2.0 * w11 - (p2 * q01 - p0 * q21)
    c12 = C12 + w12 + w21 - (p2 * q02 - p0 * q22)
    c22 = C22 + 2.0 * w22 - (p0 * q12 - p1 * q02)
    d = (B[0] - q00, B[1] - q01, B[2] - q02, B[3] - q10, B[4] - q11, B[5] - q12, B[6] - q20, B[7] - q21,
         B[8] - q22)
    out[0, 0] += A00
    out[1, 1] += A11
    out[2, 2] += A22
    out[0, 1] += A01
    out[1, 0] += A01
    out[0, 2] += A02
    out[2, 0] += A02
    out[1, 2] += A12
    out[2, 1] += A12
    for r in range(3):
        for k in range(3):
            out[r, 3 + k] += d[3 * r + k]
            out[3 + k, r] += d[3 * r + k]
    out[3, 3] += c00
    out[4, 4] += c11
    out[5, 5] += c22
    out[3, 4] += c01
    out[4, 3] += c01
    out[3, 5] += c02
    out[5, 3] += c02
    out[4, 5] += c12
    out[5, 4] += c12


@njit(cache=True, inline="always")
def inertia_to_parent(R, p, I, out):
    """out += Xᵀ I X with X = Ad_{g⁻¹}: a child's (articulated) inertia I (symmetric 6×6) in the parent
    frame (:func:`_congruence_into`)."""
    _congruence_into(_blk(R, 0, 0), p, (I[0, 0], I[0, 1], I[0, 2], I[1, 1], I[1, 2], I[2, 2]), _blk(I, 0, 3),
                     (I[3, 3], I[3, 4], I[3, 5], I[4, 4], I[4, 5], I[5, 5]), out)


@njit(cache=True, inline="always")
def articulated_to_parent(R, p, I, U, dinv, out):
    """out += Xᵀ (I − U Uᵀ dinv) X: the ABA's step of an articulated inertia to the parent (THEORY §5),
    the rank-one reduction by the joint (U = I S, dinv = 1/(SᵀU)) taken as the blocks are read, so
    that I itself is left as it was."""
    w0, w1, w2, w3, w4, w5 = U[0] * dinv, U[1] * dinv, U[2] * dinv, U[3] * dinv, U[4] * dinv, U[5] * dinv
    u0, u1, u2, u3, u4, u5 = U[0], U[1], U[2], U[3], U[4], U[5]
    a = (I[0, 0] - w0 * u0, I[0, 1] - w0 * u1, I[0, 2] - w0 * u2, I[1, 1] - w1 * u1, I[1, 2] - w1 * u2,
         I[2, 2] - w2 * u2)
    b = (I[0, 3] - w0 * u3, I[0, 4] - w0 * u4, I[0, 5] - w0 * u5, I[1, 3] - w1 * u3, I[1, 4] - w1 * u4,
         I[1, 5] - w1 * u5, I[2, 3] - w2 * u3, I[2, 4] - w2 * u4, I[2, 5] - w2 * u5)
    c = (I[3, 3] - w3 * u3, I[3, 4] - w3 * u4, I[3, 5] - w3 * u5, I[4, 4] - w4 * u4, I[4, 5] - w4 * u5,
         I[5, 5] - w5 * u5)
    _congruence_into(_blk(R, 0, 0), p, a, b, c, out)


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
