"""Compiled kernels of the rigid-body algorithms (THEORY §3–5), over plain arrays.

All quantities are in body (link-frame) coordinates with twists [v; ω]. Index 0 is
the base with the free-flyer layout of THEORY §1: q = [p0, quat xyzw, Θ],
ν = [v_b, ω_b, Θ̇]. Arguments ``parent, jtype, placement, S, I6, gravity`` are the
fields of :class:`ffsm.model.ModelArrays`.

Notation (Featherstone 2008, in [v; ω] order): for body i with parent λ(i) and the
relative pose g = g_λ(i),i(θ_i) = (R, p),
  motion into the child:  X V  = Ad_{g⁻¹} V  = [Rᵀ(v + ω × p); Rᵀω],
  force into the parent:  Xᵀ F = Ad_{g⁻¹}ᵀ F = [R f; R n + p × R f].
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ..lie import bracket_into as motion_cross  # out = ad_V W
from ..lie import quat_to_rot_into

REVOLUTE = 0
PRISMATIC = 1


# ----------------------------------------------------------------------------- small helpers
@njit(cache=True, inline="always")
def _cross(a, b, out):
    out[0] = a[1] * b[2] - a[2] * b[1]
    out[1] = a[2] * b[0] - a[0] * b[2]
    out[2] = a[0] * b[1] - a[1] * b[0]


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


# ----------------------------------------------------------------------------- kinematics
@njit(cache=True)
def joint_transforms_pose(parent, jtype, placement, S, R0, p0, q, Rrel, prel):
    """g_λ(i),i(θ_i) = placement_i e^{Ŷ_i θ_i} for i ≥ 1 (Θ read from q[7:]); index 0 = (R0, p0).

    Revolute about the unit axis a: e^{âθ} = cosθ I + sinθ â + (1 − cosθ) a aᵀ.
    """
    nb = parent.shape[0]
    for r in range(3):
        prel[0, r] = p0[r]
        for c in range(3):
            Rrel[0, r, c] = R0[r, c]
    for i in range(1, nb):
        th = q[6 + i]
        if jtype[i] == REVOLUTE:
            x, y, z = S[i, 3], S[i, 4], S[i, 5]
            cth, sth = np.cos(th), np.sin(th)
            v = 1.0 - cth
            Rj = (cth + v * x * x, v * x * y - sth * z, v * x * z + sth * y,
                  v * x * y + sth * z, cth + v * y * y, v * y * z - sth * x,
                  v * x * z - sth * y, v * y * z + sth * x, cth + v * z * z)
            P = _blk(placement[i], 0, 0)
            M = _mul(P, Rj)
            for r in range(3):
                prel[i, r] = placement[i, r, 3]
                for c in range(3):
                    Rrel[i, r, c] = M[3 * r + c]
        else:
            for r in range(3):
                for c in range(3):
                    Rrel[i, r, c] = placement[i, r, c]
                prel[i, r] = placement[i, r, 3] + (placement[i, r, 0] * S[i, 0] + placement[i, r, 1] * S[i, 1]
                                                   + placement[i, r, 2] * S[i, 2]) * th


@njit(cache=True)
def joint_transforms(parent, jtype, placement, S, q, Rrel, prel):
    """As :func:`joint_transforms_pose` with the base pose read from q = [p0, quat, Θ]."""
    R0 = np.empty((3, 3))
    quat_into(q, R0)
    joint_transforms_pose(parent, jtype, placement, S, R0, q[0:3], q, Rrel, prel)


@njit(cache=True)
def world_poses(parent, Rrel, prel, oR, op):
    """Poses of the link frames in the inertial frame from the relative ones."""
    nb = parent.shape[0]
    oR[0] = Rrel[0]
    op[0] = prel[0]
    tmp = np.empty(3)
    for i in range(1, nb):
        lam = parent[i]
        mm3(oR[lam], Rrel[i], oR[i])
        mv3(oR[lam], prel[i], tmp)
        for r in range(3):
            op[i, r] = tmp[r] + op[lam, r]


@njit(cache=True)
def velocities(parent, S, Rrel, prel, v, V, cvel):
    """Body twists V_i = X_i V_λ(i) + Y_i θ̇_i (THEORY §3) and cvel_i = ad_{V_i} Y_i θ̇_i."""
    nb = parent.shape[0]
    for k in range(6):
        V[0, k] = v[k]
        cvel[0, k] = 0.0
    for i in range(1, nb):
        motion_to_child(Rrel[i], prel[i], V[parent[i]], V[i])
        qd = v[5 + i]
        for k in range(6):
            V[i, k] += S[i, k] * qd
        motion_cross(V[i], S[i], cvel[i])
        for k in range(6):
            cvel[i, k] *= qd


@njit(cache=True)
def kinematics(parent, jtype, placement, S, q, v):
    """(Rrel, prel, V, cvel): the joint transforms and body velocities every algorithm starts from."""
    nb = parent.shape[0]
    Rrel = np.empty((nb, 3, 3))
    prel = np.empty((nb, 3))
    joint_transforms(parent, jtype, placement, S, q, Rrel, prel)
    V = np.empty((nb, 6))
    cv = np.empty((nb, 6))
    velocities(parent, S, Rrel, prel, v, V, cv)
    return Rrel, prel, V, cv


# ----------------------------------------------------------------------------- RNEA
@njit(cache=True)
def rnea_from(parent, S, I6, gravity, Rrel, prel, V, cv, a, fext_base, out):
    """out = H a + c − [F_base; 0] from precomputed transforms and velocities (Featherstone's RNEA).

    Gravity enters as a fictitious base acceleration −R_ib0ᵀ g.
    """
    nb = parent.shape[0]
    A = np.empty((nb, 6))
    F = np.empty((nb, 6))
    tmp = np.empty(6)
    h = np.empty(6)
    R0 = Rrel[0]
    for k in range(6):
        A[0, k] = a[k]
    for k in range(3):
        A[0, k] -= R0[0, k] * gravity[0] + R0[1, k] * gravity[1] + R0[2, k] * gravity[2]
    for i in range(nb):
        if i > 0:
            motion_to_child(Rrel[i], prel[i], A[parent[i]], A[i])
            ai = a[5 + i]
            for k in range(6):
                A[i, k] += S[i, k] * ai + cv[i, k]
        _matvec6(I6[i], A[i], F[i])
        _matvec6(I6[i], V[i], tmp)
        force_cross(V[i], tmp, h)
        for k in range(6):
            F[i, k] += h[k]
    for i in range(nb - 1, 0, -1):
        acc = 0.0
        for k in range(6):
            acc += S[i, k] * F[i, k]
        out[5 + i] = acc
        force_to_parent(Rrel[i], prel[i], F[i], tmp)
        lam = parent[i]
        for k in range(6):
            F[lam, k] += tmp[k]
    for k in range(6):
        out[k] = F[0, k] - fext_base[k]


@njit(cache=True)
def rnea(parent, jtype, placement, S, I6, gravity, q, v, a, fext_base):
    """Inverse dynamics H a + c − [F_base; 0] (THEORY §5)."""
    nb = parent.shape[0]
    Rrel, prel, V, cv = kinematics(parent, jtype, placement, S, q, v)
    out = np.empty(nb + 5)
    rnea_from(parent, S, I6, gravity, Rrel, prel, V, cv, a, fext_base, out)
    return out


# ----------------------------------------------------------------------------- CRBA
@njit(cache=True)
def composite_inertias(parent, I6, Rrel, prel):
    """Ic_i = M_i + Σ_children Xᵀ Ic_c X; Ic_0 = H_bb (THEORY §4)."""
    nb = parent.shape[0]
    Ic = I6.copy()
    for i in range(nb - 1, 0, -1):
        inertia_to_parent(Rrel[i], prel[i], Ic[i], Ic[parent[i]])
    return Ic


@njit(cache=True)
def crba_from(parent, S, I6, Rrel, prel, H):
    """H (nv×nv) by composite rigid bodies (Featherstone), from precomputed transforms."""
    nb = parent.shape[0]
    Ic = composite_inertias(parent, I6, Rrel, prel)
    for r in range(6):
        for c in range(6):
            H[r, c] = Ic[0, r, c]
    Fc = np.empty(6)
    Fp = np.empty(6)
    for i in range(1, nb):
        _matvec6(Ic[i], S[i], Fc)
        ii = 5 + i
        acc = 0.0
        for k in range(6):
            acc += S[i, k] * Fc[k]
        H[ii, ii] = acc
        j = i
        while parent[j] > 0:
            force_to_parent(Rrel[j], prel[j], Fc, Fp)
            j = parent[j]
            acc = 0.0
            for k in range(6):
                Fc[k] = Fp[k]
                acc += S[j, k] * Fp[k]
            H[ii, 5 + j] = acc
            H[5 + j, ii] = acc
        force_to_parent(Rrel[j], prel[j], Fc, Fp)
        for k in range(6):
            H[k, ii] = Fp[k]
            H[ii, k] = Fp[k]


@njit(cache=True)
def crba(parent, jtype, placement, S, I6, q):
    """Joint-space inertia H (THEORY §4)."""
    nb = parent.shape[0]
    Rrel = np.empty((nb, 3, 3))
    prel = np.empty((nb, 3))
    joint_transforms(parent, jtype, placement, S, q, Rrel, prel)
    H = np.zeros((nb + 5, nb + 5))
    crba_from(parent, S, I6, Rrel, prel, H)
    return H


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


@njit(cache=True)
def aba(parent, jtype, placement, S, I6, gravity, q, v, tau, fext_base):
    """Forward dynamics ν̇ of the free-floating tree (THEORY §5)."""
    nb = parent.shape[0]
    Rrel, prel, V, cv = kinematics(parent, jtype, placement, S, q, v)
    out = np.empty(nb + 5)
    aba_from(parent, S, I6, gravity, Rrel, prel, V, cv, tau, fext_base, out)
    return out


# ----------------------------------------------------------------------------- frames
@njit(cache=True)
def frame_pose_from(parent, Rrel, prel, body, offset, g):
    """g ← 4×4 pose in the inertial frame of a frame fixed to ``body``."""
    R = np.empty((3, 3))
    Rn = np.empty((3, 3))
    p = np.empty(3)
    pn = np.empty(3)
    for r in range(3):
        p[r] = offset[r, 3]
        for c in range(3):
            R[r, c] = offset[r, c]
    j = body
    while j >= 0:
        mv3(Rrel[j], p, pn)
        mm3(Rrel[j], R, Rn)
        for r in range(3):
            p[r] = pn[r] + prel[j, r]
            for c in range(3):
                R[r, c] = Rn[r, c]
        j = parent[j]
    for r in range(3):
        g[r, 3] = p[r]
        g[3, r] = 0.0
        for c in range(3):
            g[r, c] = R[r, c]
    g[3, 3] = 1.0


@njit(cache=True)
def frame_world_pose(parent, jtype, placement, S, q, body, offset):
    """4×4 pose g_i,frame in the inertial frame of a frame fixed to ``body``."""
    nb = parent.shape[0]
    Rrel = np.empty((nb, 3, 3))
    prel = np.empty((nb, 3))
    joint_transforms(parent, jtype, placement, S, q, Rrel, prel)
    g = np.empty((4, 4))
    frame_pose_from(parent, Rrel, prel, body, offset, g)
    return g


@njit(cache=True)
def _frame_jacobian_from(parent, S, Rrel, prel, body, offset, J):
    """J ← the 6×nv body Jacobian of a frame (THEORY §3): [Ad_{g_b0,t⁻¹}, J_m].

    Pose of the frame relative to each ancestor j, built from the frame upwards:
    g_j,t = g_j,body · offset. Column of joint j: Ad_{g_j,t⁻¹} Y_j.
    """
    R = np.empty((3, 3))
    Rn = np.empty((3, 3))
    p = np.empty(3)
    pn = np.empty(3)
    for r in range(3):
        p[r] = offset[r, 3]
        for c in range(3):
            R[r, c] = offset[r, c]
    for r in range(6):
        for c in range(J.shape[1]):
            J[r, c] = 0.0
    col = np.empty(6)
    e = np.zeros(6)
    j = body
    while True:
        if j == 0:
            # base columns: Ad_{g_b0,t⁻¹} applied to the unit twists
            for k in range(6):
                e[k] = 1.0
                motion_to_child(R, p, e, col)
                e[k] = 0.0
                for r in range(6):
                    J[r, k] = col[r]
            break
        motion_to_child(R, p, S[j], col)
        for r in range(6):
            J[r, 5 + j] = col[r]
        mv3(Rrel[j], p, pn)
        mm3(Rrel[j], R, Rn)
        for r in range(3):
            p[r] = pn[r] + prel[j, r]
            for c in range(3):
                R[r, c] = Rn[r, c]
        j = parent[j]


@njit(cache=True)
def frame_jacobian(parent, jtype, placement, S, q, body, offset):
    nb = parent.shape[0]
    Rrel = np.empty((nb, 3, 3))
    prel = np.empty((nb, 3))
    joint_transforms(parent, jtype, placement, S, q, Rrel, prel)
    J = np.empty((6, nb + 5))
    _frame_jacobian_from(parent, S, Rrel, prel, body, offset, J)
    return J


@njit(cache=True)
def drift_from(parent, Rrel, prel, cv, body, offset, out):
    """out ← J̇_t ν: the frame's body acceleration when ν̇ = 0, RNEA's forward pass (THEORY §3)."""
    nb = parent.shape[0]
    A = np.zeros((nb, 6))
    for i in range(1, nb):
        motion_to_child(Rrel[i], prel[i], A[parent[i]], A[i])
        for k in range(6):
            A[i, k] += cv[i, k]
    motion_to_child(offset[:3, :3], offset[:3, 3], A[body], out)


@njit(cache=True)
def frame_drift(parent, jtype, placement, S, q, v, body, offset):
    """J̇_t ν of a frame (THEORY §3)."""
    Rrel, prel, V, cv = kinematics(parent, jtype, placement, S, q, v)
    out = np.empty(6)
    drift_from(parent, Rrel, prel, cv, body, offset, out)
    return out


@njit(cache=True)
def frame_twist(parent, jtype, placement, S, q, v, body, offset):
    """Body twist of a frame, V_t = J_t ν."""
    Rrel, prel, V, cv = kinematics(parent, jtype, placement, S, q, v)
    out = np.empty(6)
    motion_to_child(offset[:3, :3], offset[:3, 3], V[body], out)
    return out


# ----------------------------------------------------------------------------- momentum
@njit(cache=True)
def base_momentum_from(parent, I6, Rrel, prel, V, out):
    """h_b = Σ_i Ad_{g_b0,i⁻¹}ᵀ M_i V_i = H_bb V_b + H_bm Θ̇ (THEORY §4), base frame."""
    nb = parent.shape[0]
    h = np.empty((nb, 6))
    tmp = np.empty(6)
    for i in range(nb):
        _matvec6(I6[i], V[i], h[i])
    for i in range(nb - 1, 0, -1):
        force_to_parent(Rrel[i], prel[i], h[i], tmp)
        for k in range(6):
            h[parent[i], k] += tmp[k]
    for k in range(6):
        out[k] = h[0, k]


@njit(cache=True)
def base_momentum(parent, jtype, placement, S, I6, q, v):
    """h_b, in the base frame about its origin (THEORY §4)."""
    Rrel, prel, V, cv = kinematics(parent, jtype, placement, S, q, v)
    out = np.empty(6)
    base_momentum_from(parent, I6, Rrel, prel, V, out)
    return out


@njit(cache=True)
def wrench_base_to_inertial(q, hb):
    """h_I = Ad_{g_ib0⁻¹}ᵀ h_b: about the inertial origin, inertial axes."""
    R = np.empty((3, 3))
    quat_into(q, R)
    out = np.empty(6)
    force_to_parent(R, q[0:3], hb, out)
    return out


@njit(cache=True)
def wrench_inertial_to_base(q, hI):
    """h_b = Ad_{g_ib0}ᵀ h_I = [Rᵀ f; Rᵀ(n − p × f)]."""
    R = np.empty((3, 3))
    quat_into(q, R)
    p = q[0:3]
    out = np.empty(6)
    f = hI[0:3]
    n = hI[3:6]
    pf = np.empty(3)
    _cross(p, f, pf)
    for k in range(3):
        out[k] = R[0, k] * f[0] + R[1, k] * f[1] + R[2, k] * f[2]
    for k in range(3):
        out[3 + k] = R[0, k] * (n[0] - pf[0]) + R[1, k] * (n[1] - pf[1]) + R[2, k] * (n[2] - pf[2])
    return out


# ----------------------------------------------------------------------------- linear algebra
@njit(cache=True)
def cholesky_solve(A, B):
    """A⁻¹ B for a symmetric positive definite A (n×n) and B (n×k)."""
    n = A.shape[0]
    L = np.zeros((n, n))
    for j in range(n):
        s = A[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        if s <= 0.0:
            s = 1e-300  # not SPD: leave a huge, finite result for the caller's checks
        L[j, j] = np.sqrt(s)
        for i in range(j + 1, n):
            s = A[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            L[i, j] = s / L[j, j]
    m = B.shape[1]
    X = np.empty((n, m))
    y = np.empty(n)
    for c in range(m):
        for i in range(n):
            s = B[i, c]
            for k in range(i):
                s -= L[i, k] * y[k]
            y[i] = s / L[i, i]
        for i in range(n - 1, -1, -1):
            s = y[i]
            for k in range(i + 1, n):
                s -= L[k, i] * X[k, c]
            X[i, c] = s / L[i, i]
    return X


@njit(cache=True)
def generalized_jacobian(parent, jtype, placement, S, I6, q, body, offset, psi):
    """J_g = J_m − J_b H_bb⁻¹ H_bm and drift J_b H_bb⁻¹ Ad_{g_ib0}ᵀ Ψ (THEORY §4).

    H_bb and H_bm come from the composite inertias alone (the first six rows of
    CRBA), so this costs one backward pass, not a full H.
    """
    nb = parent.shape[0]
    n = nb - 1
    Rrel = np.empty((nb, 3, 3))
    prel = np.empty((nb, 3))
    joint_transforms(parent, jtype, placement, S, q, Rrel, prel)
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
