"""Compiled task-space terms shared by every controller (THEORY §5, §6, §8).

One sample of a controller needs, from the *nominal* model and the measurements:
- the tool dynamics V̇_t = a_t + A_t τ (§5);
- the SE(3) error e, ė and the affine terms of ë = f_e + B_e τ (§6);
- for the funnel controllers, ε, ε̇, s = ε̇ + Λε and ṡ = F̂ + Ĝ τ (§7–8).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ..algorithms.crba import crba_into
from ..algorithms.generalized import cholesky_inplace, cholesky_solve_factored, tool_dynamics_factored
from ..algorithms.kernels import (
    cross3,
    motion_to_child,
    mv3,
)
from ..algorithms.kinematics import drift_into, frame_jacobian_from, kinematics_into, kinematics_workspace
from ..algorithms.mimic import mimic_of, tool_dynamics_mimic
from ..algorithms.rnea import rnea_into
from .funnel import limits, performance, transform_into


@njit(cache=True)
def tool_dynamics_workspace(nb, n):
    """The temporaries of :func:`tool_dynamics_ws` for a tree of nb bodies and n coordinates (nb − 1 without
    mimic joints): (kinematics, scratch, chol(M*))."""
    nv = n + 6
    scratch = (np.empty((nv, nv)), np.empty((nb, 6, 6)), np.empty((2, 6)), np.empty((nb, 6)), np.empty((nb, 6)),
               np.empty((2, 6)), np.empty(nv), np.empty(6), np.empty(nv), np.empty((6, nv)), np.empty((6, nv)),
               np.empty((2, nv)), np.empty(6))
    return kinematics_workspace(nb), scratch, np.empty((n, n))


@njit(cache=True, _nrt=False)
def tool_dynamics_ws(parent, jtype, placement, S, I6, gravity, q, v, body, offset, Vt, a_t, A_t, ws, mim=None,
                     arm=None):
    """(V_t, a_t, A_t) of :func:`tool_dynamics` into the given arrays, temporaries in ``ws``.

    V̇_t = a_t + A_t τ is the frame's acceleration under the forward dynamics, affine in τ (§5):
    A_t = J_t H⁻¹[0; I], a_t = J̇_t ν − J_t H⁻¹ c. One kinematics pass, CRBA for H, RNEA with ν̇ = 0 for
    c (its forward pass is J̇ν at every body when there is no gravity), the frame's Jacobian, and one
    Cholesky factorization of H (:func:`ffsm.algorithms.generalized.tool_dynamics_factored`), which also
    gives chol(M*), left in ``ws[2]`` (n×n, lower triangle) for the kinematic conditioning test and the
    least-acceleration solve (:func:`kinematic_conditioning_into`, THEORY §4–6). The frame is fixed to
    its body, so V_t = Ad_{off⁻¹} V_body. A model with mimic joints (``mim``,
    :mod:`ffsm.algorithms.mimic`) reduces H, c and J_t by its coordinate map first (THEORY §2a). ``arm`` (n, or
    None): an armature B̂ on the joints' diagonal of H, H_jj ← H_jj + B̂_j, the rotors the controller knows (the
    slow model of a flexible-joint arm, THEORY §10d, §12b's K → ∞ limit); a zero adds nothing. Not with mimic joints.
    """
    (Rrel, prel, V, cv), (H, Ic, F2, A, F, T2, za, z6, c, J, Z, y, acc), Lm = ws
    if mim is not None:
        tool_dynamics_mimic(parent, jtype, placement, S, I6, gravity, q, v, body, offset, Vt, a_t, A_t, Lm, ws[0],
                            mim)
        return
    nv = H.shape[0]
    Ro = offset[:3, :3]
    po = offset[:3, 3]
    kinematics_into(parent, jtype, placement, S, q, v, Rrel, prel, V, cv)
    motion_to_child(Ro, po, V[body], Vt)
    for r in range(nv):
        za[r] = 0.0  # ν̇ = 0 for the bias
        for k in range(nv):
            H[r, k] = 0.0  # CRBA writes the tree's ancestor pairs only
    for k in range(6):
        z6[k] = 0.0  # no base wrench
    crba_into(parent, S, I6, Rrel, prel, H, Ic, F2)
    if arm is not None:
        for j in range(arm.shape[0]):
            if arm[j] != 0.0:
                H[6 + j, 6 + j] += arm[j]  # the rotor's spin, ½ B̂ Θ̇_j² (THEORY §10d)
    rnea_into(parent, S, I6, gravity, Rrel, prel, V, cv, za, z6, c, A, F, T2)
    if gravity[0] != 0.0 or gravity[1] != 0.0 or gravity[2] != 0.0:
        drift_into(parent, Rrel, prel, cv, body, offset, acc, A)  # RNEA's A is relative to the field
    else:
        motion_to_child(Ro, po, A[body], acc)
    frame_jacobian_from(parent, S, Rrel, prel, body, offset, J)
    cholesky_inplace(H)
    tool_dynamics_factored(H, J, c, acc, A_t, a_t, Lm, Z, y)


@njit(cache=True)
def tool_dynamics(parent, jtype, placement, S, I6, gravity, q, v, body, offset, cmap=None, arm=None):
    """(V_t, a_t, A_t): V̇_t = a_t + A_t τ with A_t = J_t H⁻¹[0; I], a_t = −J_t H⁻¹ c + J̇_t ν (§5); ``cmap``: the
    model's coordinate map (``model.arrays.mimic``), None without mimic joints; ``arm``: an armature on H's joint
    diagonal (:func:`tool_dynamics_ws`)."""
    nb = parent.shape[0]
    Vt = np.empty(6)
    a_t = np.empty(6)
    A_t = np.empty((6, v.shape[0] - 6))
    tool_dynamics_ws(parent, jtype, placement, S, I6, gravity, q, v, body, offset, Vt, a_t, A_t,
                     tool_dynamics_workspace(nb, v.shape[0] - 6), mimic_of(cmap, v.shape[0]), arm)
    return Vt, a_t, A_t


@njit(cache=True, inline="always")
def _mTm3(A, B, out):
    """out = Aᵀ B (3×3)."""
    for r in range(3):
        for c in range(3):
            out[r, c] = A[0, r] * B[0, c] + A[1, r] * B[1, c] + A[2, r] * B[2, c]


@njit(cache=True, inline="always")
def _mTv3(A, x, out):
    for r in range(3):
        out[r] = A[0, r] * x[0] + A[1, r] * x[1] + A[2, r] * x[2]


@njit(cache=True, inline="always")
def _E_of(Re, E):
    """E(R) = ½(tr(R) I − Rᵀ) (THEORY §6)."""
    tr = Re[0, 0] + Re[1, 1] + Re[2, 2]
    for r in range(3):
        for c in range(3):
            E[r, c] = -0.5 * Re[c, r]
        E[r, r] += 0.5 * tr


@njit(cache=True, _nrt=False)
def se3_error_into(gt, Vt, gd, Vd, Vdd, e, edot, Pi, h, M3, v3):
    """(e, ė, Π, h) with ë = Π V̇_t + h, h = Π̇ V_t − ẇ_d (THEORY §6, Lee et al. 2010).

    e = [p_t − p_d; ½(R_e − R_eᵀ)^∨], R_e = R_dᵀR_t; Π = diag(R_t, E(R_e));
    ė = Π V_t − w_d, w_d = [ṗ_d; E R_eᵀ ω_d]; Ṙ_e = R_e ω̂_t − ω̂_d R_e.
    Into (e, ė, Π, h); M3 (4, 3, 3) and v3 (7, 3) are scratch.
    """
    Rt = gt[:3, :3]
    Rd = gd[:3, :3]
    Re, E, Red, Ed = M3[0], M3[1], M3[2], M3[3]
    t1, t2, pd_dot, pd_ddot, ReTwd, a1, b1 = v3[0], v3[1], v3[2], v3[3], v3[4], v3[5], v3[6]
    _mTm3(Rd, Rt, Re)
    for r in range(3):
        e[r] = gt[r, 3] - gd[r, 3]
    e[3] = 0.5 * (Re[2, 1] - Re[1, 2])
    e[4] = 0.5 * (Re[0, 2] - Re[2, 0])
    e[5] = 0.5 * (Re[1, 0] - Re[0, 1])
    _E_of(Re, E)
    vt, wt = Vt[0:3], Vt[3:6]
    vd, wd = Vd[0:3], Vd[3:6]
    vdd, wdd = Vdd[0:3], Vdd[3:6]
    mv3(Rd, vd, pd_dot)
    cross3(wd, vd, t1)
    for r in range(3):
        t1[r] += vdd[r]
    mv3(Rd, t1, pd_ddot)
    _mTv3(Re, wd, ReTwd)
    for r in range(3):
        for c in range(3):
            Pi[r, c] = Rt[r, c]
            Pi[3 + r, 3 + c] = E[r, c]
            Pi[r, 3 + c] = 0.0
            Pi[3 + r, c] = 0.0
    mv3(Rt, vt, t1)
    for r in range(3):
        edot[r] = t1[r] - pd_dot[r]
        t2[r] = wt[r] - ReTwd[r]
    mv3(E, t2, t1)
    for r in range(3):
        edot[3 + r] = t1[r]
    # Ṙ_e = R_e ω̂_t − ω̂_d R_e, column-wise: (R_e ω̂_t)[:, c] = R_e (e_c × ...) → write explicitly
    for r in range(3):
        # row r of R_e ω̂_t = (R_e[r, :] × ... ) : (x ω̂)_c = Σ_k x_k ŵ[k, c] = (ω × x)_c... use ŵ entries
        x0, x1, x2 = Re[r, 0], Re[r, 1], Re[r, 2]
        Red[r, 0] = x1 * wt[2] - x2 * wt[1]
        Red[r, 1] = -x0 * wt[2] + x2 * wt[0]
        Red[r, 2] = x0 * wt[1] - x1 * wt[0]
    for c in range(3):
        y0, y1, y2 = Re[0, c], Re[1, c], Re[2, c]
        Red[0, c] -= wd[1] * y2 - wd[2] * y1
        Red[1, c] -= wd[2] * y0 - wd[0] * y2
        Red[2, c] -= wd[0] * y1 - wd[1] * y0
    _E_of(Red, Ed)
    cross3(wt, vt, t1)
    mv3(Rt, t1, t2)
    for r in range(3):
        h[r] = t2[r] - pd_ddot[r]
    # h_o = Ė ω_t − (Ė R_eᵀω_d + E Ṙ_eᵀ ω_d + E R_eᵀ ω̇_d)
    for r in range(3):
        a1[r] = wt[r] - ReTwd[r]
    mv3(Ed, a1, t1)
    _mTv3(Red, wd, t2)
    _mTv3(Re, wdd, b1)
    for r in range(3):
        t2[r] += b1[r]
    mv3(E, t2, b1)
    for r in range(3):
        h[3 + r] = t1[r] - b1[r]


@njit(cache=True)
def se3_error(gt, Vt, gd, Vd, Vdd):
    """(e, ė, Π, h) with ë = Π V̇_t + h (THEORY §6); see :func:`se3_error_into`."""
    e = np.empty(6)
    edot = np.empty(6)
    Pi = np.empty((6, 6))
    h = np.empty(6)
    se3_error_into(gt, Vt, gd, Vd, Vdd, e, edot, Pi, h, np.empty((4, 3, 3)), np.empty((7, 3)))
    return e, edot, Pi, h


@njit(cache=True)
def task_terms_workspace(nb, m, n):
    """The temporaries of :func:`task_terms_ws` for a tree of nb bodies, n coordinates (nb − 1 without
    mimic joints) and a task of m components."""
    return (tool_dynamics_workspace(nb, n), np.empty((4, 6)), np.empty((6, n)), np.empty((6, 6)),
            np.empty((4, 3, 3)), np.empty((7, 3)))


@njit(cache=True, _nrt=False)
def task_terms_ws(parent, jtype, placement, S, I6, gravity, q, v, body, offset, gt, gd, Vd, Vdd, sel,
                  Vt_meas, use_measured_twist, e, ed, fe, Be, Vt, ws, mim=None, arm=None):
    """:func:`task_terms` into (e, ė, f_e, B_e, V_t), temporaries in ``ws`` (:func:`task_terms_workspace`); ``arm``:
    the armature the controller's model holds (:func:`tool_dynamics_ws`)."""
    tws, v6, A_t, Pi, M3, v3 = ws
    a_t, e6, ed6, h = v6[0], v6[1], v6[2], v6[3]
    tool_dynamics_ws(parent, jtype, placement, S, I6, gravity, q, v, body, offset, Vt, a_t, A_t, tws, mim, arm)
    if use_measured_twist:
        for k in range(6):
            Vt[k] = Vt_meas[k]
    se3_error_into(gt, Vt, gd, Vd, Vdd, e6, ed6, Pi, h, M3, v3)
    n = A_t.shape[1]
    for k in range(sel.shape[0]):
        i = sel[k]
        e[k] = e6[i]
        ed[k] = ed6[i]
        blk = 0 if i < 3 else 3  # Π is block diagonal
        acc = h[i]
        for c in range(3):
            acc += Pi[i, blk + c] * a_t[blk + c]
        fe[k] = acc
        for j in range(n):
            acc = 0.0
            for c in range(3):
                acc += Pi[i, blk + c] * A_t[blk + c, j]
            Be[k, j] = acc


@njit(cache=True)
def task_terms(parent, jtype, placement, S, I6, gravity, q, v, body, offset, gt, gd, Vd, Vdd, sel,
               Vt_meas, use_measured_twist, cmap=None):
    """(e, ė, f_e, B_e, V_t) of the selected components: ë = f_e + B_e τ (§6).

    The tool twist is V̂_t = Ĵ_t ν from the nominal kinematics (THEORY §12), or the
    measured one when ``use_measured_twist``.
    """
    nb = parent.shape[0]
    n = v.shape[0] - 6
    m = sel.shape[0]
    e = np.empty(m)
    ed = np.empty(m)
    fe = np.empty(m)
    Be = np.empty((m, n))
    Vt = np.empty(6)
    task_terms_ws(parent, jtype, placement, S, I6, gravity, q, v, body, offset, gt, gd, Vd, Vdd, sel, Vt_meas,
                  use_measured_twist, e, ed, fe, Be, Vt, task_terms_workspace(nb, m, n), mimic_of(cmap, v.shape[0]))
    return e, ed, fe, Be, Vt


@njit(cache=True)
def inside(e, rho, delta, sign):
    """True when every component of z = e/ρ is strictly inside its limits."""
    lo, hi = limits(delta, sign)
    for k in range(e.shape[0]):
        z = e[k] / rho[k]
        if not (z > lo[k] and z < hi[k]):
            return False
    return True


@njit(cache=True, _nrt=False)
def surface_terms_into(e, ed, fe, Be, rho, rhod, rhodd, delta, sign, lam, eps, epsd, s, F, G, z, d1, d2):
    """:func:`surface_terms` into (ε, ε̇, s, F, G) from (ρ, ρ̇, ρ̈) at the sample; z, d1, d2 (m) are scratch."""
    m, n = Be.shape
    for k in range(m):
        z[k] = e[k] / rho[k]
    transform_into(z, delta, sign, eps, d1, d2)
    for k in range(m):
        r = d1[k] / rho[k]
        zd = (ed[k] - rhod[k] * z[k]) / rho[k]
        rd = d2[k] * zd / rho[k] - d1[k] * rhod[k] / (rho[k] * rho[k])
        w = ed[k] - rhod[k] * e[k] / rho[k]
        epsd[k] = r * w
        s[k] = epsd[k] + lam[k] * eps[k]
        F[k] = (rd * w + r * (fe[k] - (rhodd[k] / rho[k] - rhod[k] * rhod[k] / (rho[k] * rho[k])) * e[k]
                              - (rhod[k] / rho[k]) * ed[k])
                + lam[k] * epsd[k])
        for j in range(n):
            G[k, j] = r * Be[k, j]


@njit(cache=True)
def surface_terms(e, ed, fe, Be, rho0, rho_inf, l, delta, sign, lam, t):
    """(ε, ε̇, s, F, G) of the linear switching surface s = ε̇ + Λε, ṡ = F + G τ (§8).

    With r = T'(z)/ρ: ε̇ = r(ė − ρ̇e/ρ), ṙ = T''(z)ż/ρ − T'(z)ρ̇/ρ², ż = (ė − ρ̇z)/ρ,
    F = ṙ(ė − ρ̇e/ρ) + r(f_e − (ρ̈/ρ − ρ̇²/ρ²)e − (ρ̇/ρ)ė) + Λε̇, G = r ⊙ B_e.
    The caller checks :func:`inside` first.
    """
    m, n = Be.shape
    rho, rhod, rhodd = performance(rho0, rho_inf, l, t)
    eps = np.empty(m)
    epsd = np.empty(m)
    s = np.empty(m)
    F = np.empty(m)
    G = np.empty((m, n))
    surface_terms_into(e, ed, fe, Be, rho, rhod, rhodd, delta, sign, lam, eps, epsd, s, F, G, np.empty(m),
                       np.empty(m), np.empty(m))
    return eps, epsd, s, F, G


@njit(cache=True, _nrt=False)
def sym_eig_extremes_into(A, B):
    """(λ_min, λ_max) of a small symmetric matrix A by cyclic Jacobi rotations of B ← A (m×m scratch).

    Written here rather than LAPACK's because the task matrices are at most 6×6 and
    sit in the per-sample path, where a LAPACK call costs more than the sweep.
    """
    m = A.shape[0]
    for i in range(m):
        for j in range(m):
            B[i, j] = A[i, j]
    for _ in range(30):
        off = 0.0
        for i in range(m):
            for j in range(i + 1, m):
                off += B[i, j] * B[i, j]
        scale = 0.0
        for i in range(m):
            scale += B[i, i] * B[i, i]
        if off <= 1e-30 * scale or off == 0.0:
            break
        for p_ in range(m):
            for q_ in range(p_ + 1, m):
                if B[p_, q_] == 0.0:
                    continue
                theta = (B[q_, q_] - B[p_, p_]) / (2.0 * B[p_, q_])
                t = (1.0 if theta >= 0 else -1.0) / (abs(theta) + np.sqrt(theta * theta + 1.0))
                c = 1.0 / np.sqrt(t * t + 1.0)
                s_ = t * c
                for k in range(m):
                    bkp, bkq = B[k, p_], B[k, q_]
                    B[k, p_] = c * bkp - s_ * bkq
                    B[k, q_] = s_ * bkp + c * bkq
                for k in range(m):
                    bpk, bqk = B[p_, k], B[q_, k]
                    B[p_, k] = c * bpk - s_ * bqk
                    B[q_, k] = s_ * bpk + c * bqk
    lo = B[0, 0]
    hi = B[0, 0]
    for i in range(1, m):
        lo = min(lo, B[i, i])
        hi = max(hi, B[i, i])
    return lo, hi


@njit(cache=True)
def damped_solve_workspace(m):
    """(A, B, y): the temporaries of :func:`damped_solve_into` for m task components."""
    return np.empty((m, m)), np.empty((m, m)), np.empty((m, 1))


@njit(cache=True, _nrt=False)
def _gram_into(G, A):
    """A ← G Gᵀ (m×m)."""
    m, n = G.shape
    for r in range(m):
        for c in range(r, m):
            acc = 0.0
            for k in range(n):
                acc += G[r, k] * G[c, k]
            A[r, c] = acc
            A[c, r] = acc


@njit(cache=True, _nrt=False)
def damped_solve_into(G, u, kappa, kappa_min, lam_max, tau, ws):
    """τ ← Gᵀ(GGᵀ + λ²I)⁻¹ u, damped when the task's conditioning ``kappa`` < ``kappa_min``; returns ``singular``.

    ``kappa`` is measured by the caller on the task's *kinematic* map (THEORY §6,
    :func:`kinematic_conditioning_into`), not on G, whose singular values also spread with the
    arm's inertias. Damping (Nakamura & Hanafusa): λ² = (1 − (κ/κ_min)²)(λ_max σ_max(G))²,
    continuous at κ = κ_min; otherwise the exact pseudo-inverse (one Cholesky solve, no eigenvalues).
    """
    A, B, y = ws
    m, n = G.shape
    _gram_into(G, A)
    singular = kappa < kappa_min
    lam2 = 0.0
    if singular:
        ev_lo, ev_hi = sym_eig_extremes_into(A, B)  # σ² of G
        lam2 = (1.0 - (max(kappa, 0.0) / kappa_min) ** 2) * lam_max * lam_max * max(ev_hi, 0.0)
        if lam2 <= 0.0:
            lam2 = 1e-300
    for k in range(m):
        A[k, k] += lam2
        y[k, 0] = u[k]
    cholesky_inplace(A)
    cholesky_solve_factored(A, y)
    for k in range(n):
        acc = 0.0
        for r in range(m):
            acc += G[r, k] * y[r, 0]
        tau[k] = acc
    return singular


@njit(cache=True)
def conditioning_workspace(m, n):
    """(L, Bk, A, B, x, Gw, nu): the temporaries of :func:`kinematic_conditioning_into`,
    :func:`redundant_solve_into` and :func:`task_torque_into` (x: n×1, Gw: m×n, nu: m, the reciprocal
    row norms of B_e M*)."""
    return (np.empty((n, n)), np.empty((m, n)), np.empty((m, m)), np.empty((m, m)), np.empty((n, 1)),
            np.empty((m, n)), np.empty(m))


@njit(cache=True, _nrt=False)
def times_mstar_into(X, L, out):
    """out ← X M* (m×n) with L = chol(M*) in its lower triangle: (X L) Lᵀ, two triangular products."""
    m, n = X.shape
    for k in range(m):
        for j in range(n):  # w = (X L)[k, :] into out[k]: w_j = Σ_{i ≥ j} X[k, i] L[i, j]
            s = 0.0
            for i in range(j, n):
                s += X[k, i] * L[i, j]
            out[k, j] = s
        for j in range(n - 1, -1, -1):  # (w Lᵀ)_j = Σ_{i ≤ j} w_i L[j, i], from the last: w_i (i ≤ j) unread yet
            s = 0.0
            for i in range(j + 1):
                s += out[k, i] * L[j, i]
            out[k, j] = s


@njit(cache=True, _nrt=False)
def mstar_times_into(L, x):
    """x ← M* x (x an n×1 column) with L = chol(M*) in its lower triangle: L (Lᵀ x)."""
    n = L.shape[0]
    for i in range(n):  # y = Lᵀx: y_i = Σ_{k ≥ i} L[k, i] x_k, in place from the top
        s = 0.0
        for k in range(i, n):
            s += L[k, i] * x[k, 0]
        x[i, 0] = s
    for i in range(n - 1, -1, -1):  # L y: (L y)_i = Σ_{k ≤ i} L[i, k] y_k, in place from the bottom
        s = 0.0
        for k in range(i + 1):
            s += L[i, k] * x[k, 0]
        x[i, 0] = s


@njit(cache=True, _nrt=False)
def gram_exceeds(A, c, B):
    """Whether λ_min(A) > c λ̄ for a symmetric positive semi-definite A (m×m), λ̄ ≥ λ_max(A) the smaller of
    its largest absolute row sum and its Frobenius norm (both bound λ_max); so ``True`` proves
    λ_min/λ_max > c. One Cholesky factorization of A − cλ̄ I into the scratch B: it has positive pivots
    exactly when that matrix is positive definite. ``False`` proves nothing (λ̄ may exceed λ_max): the
    caller then finds the eigenvalues. Computed in floating point, the factorization is that of
    A − cλ̄ I + δ with |δ| ~ m ε‖A‖ (Cholesky is backward stable), so the two decisions differ only
    within round-off of the threshold.
    """
    m = A.shape[0]
    row_max = 0.0
    frob = 0.0
    for i in range(m):
        r = 0.0
        for j in range(m):
            r += abs(A[i, j])
            frob += A[i, j] * A[i, j]
        row_max = max(row_max, r)
    lam_bar = min(row_max, np.sqrt(frob))
    if not lam_bar > 0.0:
        return False
    shift = c * lam_bar
    for j in range(m):
        s = A[j, j] - shift
        for k in range(j):
            s -= B[j, k] * B[j, k]
        if not s > 0.0:
            return False
        B[j, j] = np.sqrt(s)
        for i in range(j + 1, m):
            s = A[i, j]
            for k in range(j):
                s -= B[i, k] * B[j, k]
            B[i, j] = s / B[j, j]
    return True


@njit(cache=True, _nrt=False)
def kinematic_conditioning_into(Be, Lm, kappa_min, ws):
    """κ = σ_min/σ_max of the task's kinematic map with its rows scaled to unit length (THEORY §6), or
    ``kappa_min`` itself when a cheaper test proves κ ≥ kappa_min (a lower bound, enough for the one
    decision taken on κ: the damping switches on below kappa_min, and is continuous there).

    B_e = SΠA_t = SΠ J_g M*⁻¹ mixes the kinematics (J_g) with the arm's inertias (M*⁻¹): a light
    wrist spreads B_e's singular values over decades at a well-conditioned pose. B_e M* = SΠ J_g is
    the kinematic map alone; scaling its rows to unit length removes the units (m against rad)
    and the funnel's r, which are row scalings and cannot hide a rank loss. κ → 0 only at a
    kinematic singularity of the task. κ² is the eigenvalue ratio of the Gram matrix A = J_k J_kᵀ:
    one Cholesky factorization decides κ ≥ kappa_min (:func:`gram_exceeds`), and only when it cannot
    (κ below about kappa_min √m) are A's eigenvalues found (cyclic Jacobi). ``Lm`` = chol(M*) from the
    tool dynamics (:func:`tool_dynamics_ws`); leaves a copy of it, the row-scaled map, its Gram matrix A
    and the reciprocal row norms in ``ws`` (the task torque of :func:`task_torque_into` or
    :func:`redundant_solve_into` and the null-space term of :func:`ffsm.control.sample.control_sample_ws`
    use them).
    """
    L, Bk, A, B, nu = ws[0], ws[1], ws[2], ws[3], ws[6]
    m, n = Be.shape
    for r in range(n):
        for c in range(n):
            L[r, c] = Lm[r, c]
    times_mstar_into(Be, L, Bk)
    for k in range(m):
        nrm = 0.0
        for i in range(n):
            nrm += Bk[k, i] * Bk[k, i]
        if nrm > 0.0:
            nrm = 1.0 / np.sqrt(nrm)
        nu[k] = nrm
        for i in range(n):
            Bk[k, i] *= nrm
    _gram_into(Bk, A)
    if gram_exceeds(A, kappa_min * kappa_min, B):
        return kappa_min
    ev_lo, ev_hi = sym_eig_extremes_into(A, B)
    if not ev_hi > 0.0:
        return 0.0
    return np.sqrt(max(ev_lo, 0.0) / ev_hi)


@njit(cache=True, _nrt=False)
def redundant_solve_into(G, u, kappa, kappa_min, lam_max, tau, dws, cws):
    """τ with G τ = u (THEORY §6): G⁺u when n = m; τ = M̂*(G M̂*)⁺u when n > m; returns ``singular``.

    For n > m, τ = M̂*(GM̂*)⁺u is the solution of least joint acceleration ‖M̂*⁻¹τ‖ (the pseudo-inverse
    in acceleration coordinates, GM̂* being the task's kinematic map up to row scaling): unlike the
    least-torque G⁺u it does not throw the torque onto the lightest links, whose accelerations then
    drive the self-motion. Needs :func:`kinematic_conditioning_into` first (L = chol(M̂*) in ``cws``).
    """
    m, n = G.shape
    if n == m:
        return damped_solve_into(G, u, kappa, kappa_min, lam_max, tau, dws)
    L, x, Gw = cws[0], cws[4], cws[5]
    times_mstar_into(G, L, Gw)
    singular = damped_solve_into(Gw, u, kappa, kappa_min, lam_max, tau, dws)
    for j in range(n):
        x[j, 0] = tau[j]
    mstar_times_into(L, x)  # M̂* y
    for j in range(n):
        tau[j] = x[j, 0]
    return singular


@njit(cache=True, _nrt=False)
def task_torque_into(w, u, thd, null, tau, cws):
    """τ = M*(J_k⁺ D⁻¹u − P_N θ̇') in one Cholesky solve, when the task is well conditioned (THEORY §6).

    The solve's matrix is G = diag(w) B_e (w = r of the surface, or ones for a law on ë), and
    :func:`kinematic_conditioning_into` has left J_k = diag(ν) B_e M* (rows of unit length, ν the
    reciprocal row norms), its Gram matrix A = J_k J_kᵀ and L = chol(M*) in ``cws``. With D = diag(w/ν),
    G M* = D J_k, so the least-acceleration solution of G τ = u is
    M*(GM*)⁺u = M* J_kᵀ (D A D)⁻¹ D u = M* J_kᵀ A⁻¹ D⁻¹u, the same as :func:`redundant_solve_into`
    (for n = m it is G⁻¹u). The self-motion term −M* P_N θ̇' (``null``: θ̇' = k_nΘ̇ + k_p(Θ − Θ_0), or
    none) has P_N = I − J_kᵀA⁻¹J_k, so the two share the solve:
    τ = M*(J_kᵀ A⁻¹(D⁻¹u + J_k θ̇') − θ̇'). One factorization of A replaces the two Gram matrices,
    two factorizations, the product G M* and the second product by M* of the separate steps; the
    result differs from theirs by round-off only (tests/test_specialised_paths.py). Only for κ ≥ κ_min:
    the damped solve near a singularity is :func:`redundant_solve_into`'s.
    """
    L, Bk, A, C, x, nu = cws[0], cws[1], cws[2], cws[3], cws[4], cws[6]
    m, n = Bk.shape
    for r in range(m):
        for c in range(r + 1):
            C[r, c] = A[r, c]
    cholesky_inplace(C)
    y = cws[5][:, 0]  # an m-vector of the m×n scratch
    for k in range(m):
        acc = u[k] * nu[k] / w[k]
        if null:
            for j in range(n):
                acc += Bk[k, j] * thd[j]
        y[k] = acc
    for i in range(m):  # A⁻¹ y = C⁻ᵀ C⁻¹ y
        acc = y[i]
        for k in range(i):
            acc -= C[i, k] * y[k]
        y[i] = acc / C[i, i]
    for i in range(m - 1, -1, -1):
        acc = y[i]
        for k in range(i + 1, m):
            acc -= C[k, i] * y[k]
        y[i] = acc / C[i, i]
    for j in range(n):
        acc = 0.0
        for k in range(m):
            acc += Bk[k, j] * y[k]
        x[j, 0] = acc - thd[j] if null else acc
    mstar_times_into(L, x)
    for j in range(n):
        tau[j] = x[j, 0]


@njit(cache=True)
def damped_solve(G, u, sigma_min_ratio, lam_max):
    """τ = Gᵀ(GGᵀ + λ²I)⁻¹ u, λ = 0 unless G is near singular (Nakamura & Hanafusa).

    Returns (τ, singular): ``singular`` when σ_min(G) < ratio·σ_max(G) — here the test is on
    G itself; the controllers measure it on the kinematic map instead
    (:func:`kinematic_conditioning_into`).
    """
    m = G.shape[0]
    ws = damped_solve_workspace(m)
    _gram_into(G, ws[0])
    ev_lo, ev_hi = sym_eig_extremes_into(ws[0], ws[1])
    kappa = np.sqrt(max(ev_lo, 0.0) / ev_hi) if ev_hi > 0.0 else 0.0
    tau = np.empty(G.shape[1])
    singular = damped_solve_into(G, u, kappa, sigma_min_ratio, lam_max, tau, ws)
    return tau, singular


@njit(cache=True, inline="always")
def switch(s, phi):
    """sgn(s), or sat(s/φ) inside a boundary layer φ > 0 (THEORY §9)."""
    if phi > 0.0:
        return min(1.0, max(-1.0, s / phi))
    return 1.0 if s > 0 else (-1.0 if s < 0 else 0.0)


@njit(cache=True)
def sgn(x):
    return np.where(x > 0.0, 1.0, np.where(x < 0.0, -1.0, 0.0))


RNS_DAMPING = 1e-4  # μ²/tr S of the reaction-null-space solve (reaction_null_velocity_into)


@njit(cache=True, _nrt=False)
def within_velocity_limits(v, xr, vmax):
    """v scaled by the largest factor s ∈ [0, 1] (its direction kept) with which the joint rates it asks,
    xr + s v, stay within each stated limit (vmax_j > 0), or within |xr_j| where the task's own rate xr_j
    already passes it: the reaction null space makes no joint faster than its limit (THEORY §6)."""
    scale = 1.0
    for j in range(v.shape[0]):
        if vmax[j] > 0.0 and v[j] != 0.0:
            b = max(vmax[j], abs(xr[j]))
            most = (b - xr[j]) / v[j] if v[j] > 0.0 else (b + xr[j]) / -v[j]
            scale = min(scale, max(most, 0.0))
    for j in range(v.shape[0]):
        v[j] *= scale


@njit(cache=True)
def reaction_null_workspace(m, n):
    """The temporaries of :func:`reaction_null_velocity_into`: (A_ω 3×n, W n×3, chol(A) m×m, S 3×3, Θ̇_r (n), an m×1
    and a 3×1 right-hand side for :func:`~ffsm.algorithms.generalized.cholesky_solve_factored`)."""
    return (np.empty((3, n)), np.empty((n, 3)), np.empty((m, m)), np.empty((3, 3)), np.empty(n), np.empty((m, 1)),
            np.empty((3, 1)))


@njit(cache=True, _nrt=False)
def _null_project(Bk, C, x, out, tmp):
    """out ← P_N x = x − J_kᵀ A⁻¹ J_k x, with J_k = ``Bk`` (m×n), chol(A) = ``C`` (A = J_k J_kᵀ), ``tmp`` m×1."""
    m, n = Bk.shape
    for k in range(m):
        acc = 0.0
        for j in range(n):
            acc += Bk[k, j] * x[j]
        tmp[k, 0] = acc
    cholesky_solve_factored(C, tmp)
    for j in range(n):
        acc = x[j]
        for k in range(m):
            acc -= Bk[k, j] * tmp[k, 0]
        out[j] = acc


@njit(cache=True, _nrt=False)
def reaction_null_velocity_into(L, Bk, A, x, vstar, ws):
    """v* ∈ null(J_k): the self-motion that cancels, as far as the null space reaches, the base rotation the
    joints' motion makes (reaction null space, THEORY §6).

    With the system's momentum fixed, ω_b = −A_ω Θ̇ + (the momentum's part), A_ω the angular rows of
    H_bb⁻¹H_bm (§4); from H = L Lᵀ, base first (``L``, :func:`tool_dynamics_ws`), H_bb⁻¹H_bm = L_bb⁻ᵀ L_mbᵀ,
    whose rows 3–5 a back-substitution gives first. With Θ̇_r = Θ̇ − P_N Θ̇ the motion that moves the task
    (``x`` = Θ̇; J_k = ``Bk`` and its Gram matrix A = J_k J_kᵀ of :func:`kinematic_conditioning_into`),
    v* = argmin over v ∈ null(J_k) of |A_ω(Θ̇_r + v)|² (damped): with W = P_N A_ωᵀ and S = A_ω W,
    v* = −W (S + μ²I)⁻¹ A_ω Θ̇_r, μ² = RNS_DAMPING · tr S: a direction of S a thousand times weaker than the
    strongest (a light wrist's, or one the null space barely reaches) is not chased at any joint speed.
    """
    aw, W, C, S, xr, tmp, y3 = ws
    m, n = Bk.shape
    for r in range(5, 2, -1):  # rows 5, 4, 3 of X: L_bbᵀ X = L_mbᵀ
        for j in range(n):
            acc = L[6 + j, r]
            for k in range(r + 1, 6):
                acc -= L[k, r] * aw[k - 3, j]
            aw[r - 3, j] = acc / L[r, r]
    for r in range(m):
        for c in range(r + 1):
            C[r, c] = A[r, c]
    cholesky_inplace(C)
    _null_project(Bk, C, x, xr, tmp)
    for j in range(n):
        xr[j] = x[j] - xr[j]  # Θ̇_r = Θ̇ − P_N Θ̇
    for i in range(3):
        _null_project(Bk, C, aw[i], vstar, tmp)
        for j in range(n):
            W[j, i] = vstar[j]
    tr = 0.0
    for i in range(3):
        acc = 0.0
        for j in range(n):
            acc += aw[i, j] * xr[j]
        y3[i, 0] = acc
        for c in range(3):
            acc = 0.0
            for j in range(n):
                acc += aw[i, j] * W[j, c]
            S[i, c] = acc
        tr += S[i, i]
    mu2 = RNS_DAMPING * tr + 1e-300
    for i in range(3):
        S[i, i] += mu2
    cholesky_inplace(S)
    cholesky_solve_factored(S, y3)
    for j in range(n):
        acc = 0.0
        for i in range(3):
            acc -= W[j, i] * y3[i, 0]
        vstar[j] = acc
