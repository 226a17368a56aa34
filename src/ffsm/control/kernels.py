"""Compiled task-space terms shared by every controller (THEORY §5, §6, §8).

One sample of a controller needs, from the *nominal* model and the measurements:
- the tool dynamics V̇_t = a_t + A_t τ (§5);
- the SE(3) error e, ė and the affine terms of ë = f_e + B_e τ (§6);
- for the funnel controllers, ε, ε̇, s = ε̇ + Λε and ṡ = F̂ + Ĝ τ (§7–8).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ..algorithms.kernels import cholesky_solve, crba, frame_drift, frame_jacobian, rnea
from ..lie import hat3, vee3
from .funnel import limits, performance, transform


@njit(cache=True)
def tool_dynamics(parent, jtype, placement, S, I6, gravity, q, v, body, offset):
    """(V_t, a_t, A_t): V̇_t = a_t + A_t τ with A_t = J_t H⁻¹[0; I], a_t = −J_t H⁻¹ c + J̇_t ν (§5)."""
    nv = v.shape[0]
    n = nv - 6
    H = crba(parent, jtype, placement, S, I6, q)
    c = rnea(parent, jtype, placement, S, I6, gravity, q, v, np.zeros(nv), np.zeros(6))
    J = frame_jacobian(parent, jtype, placement, S, q, body, offset)
    drift = frame_drift(parent, jtype, placement, S, q, v, body, offset)
    RHS = np.zeros((nv, n + 1))
    RHS[:, 0] = c
    for j in range(n):
        RHS[6 + j, 1 + j] = 1.0
    X = cholesky_solve(H, RHS)
    JX = J @ X
    Vt = J @ v
    a_t = drift - JX[:, 0]
    A_t = JX[:, 1:].copy()
    return Vt, a_t, A_t


@njit(cache=True)
def se3_error(gt, Vt, gd, Vd, Vdd):
    """(e, ė, Π, h) with ë = Π V̇_t + h, h = Π̇ V_t − ẇ_d (THEORY §6, Lee et al. 2010)."""
    Rt = gt[:3, :3].copy()
    Rd = gd[:3, :3].copy()
    Re = Rd.T @ Rt
    e = np.empty(6)
    e[:3] = gt[:3, 3] - gd[:3, 3]
    e[3:] = vee3(Re)  # ½(R_e − R_eᵀ)^∨ = sin φ · axis
    I3 = np.eye(3)
    E = 0.5 * ((Re[0, 0] + Re[1, 1] + Re[2, 2]) * I3 - Re.T)
    vt, wt = Vt[:3].copy(), Vt[3:].copy()
    vd, wd = Vd[:3].copy(), Vd[3:].copy()
    vdd, wdd = Vdd[:3].copy(), Vdd[3:].copy()
    Wt, Wd = hat3(wt), hat3(wd)
    pd_dot = Rd @ vd
    pd_ddot = Rd @ (vdd + Wd @ vd)
    ReTwd = Re.T @ wd
    Pi = np.zeros((6, 6))
    Pi[:3, :3] = Rt
    Pi[3:, 3:] = E
    edot = np.empty(6)
    edot[:3] = Rt @ vt - pd_dot
    edot[3:] = E @ (wt - ReTwd)
    Re_dot = Re @ Wt - Wd @ Re
    E_dot = 0.5 * ((Re_dot[0, 0] + Re_dot[1, 1] + Re_dot[2, 2]) * I3 - Re_dot.T)
    h = np.empty(6)
    h[:3] = Rt @ (Wt @ vt) - pd_ddot
    h[3:] = E_dot @ wt - (E_dot @ ReTwd + E @ (Re_dot.T @ wd) + E @ (Re.T @ wdd))
    return e, edot, Pi, h


@njit(cache=True)
def task_terms(parent, jtype, placement, S, I6, gravity, q, v, body, offset, gt, gd, Vd, Vdd, sel,
               Vt_meas, use_measured_twist):
    """(e, ė, f_e, B_e, V_t) of the selected components: ë = f_e + B_e τ (§6).

    The tool twist is V̂_t = Ĵ_t ν from the nominal kinematics (THEORY §12), or the
    measured one when ``use_measured_twist``.
    """
    Vt, a_t, A_t = tool_dynamics(parent, jtype, placement, S, I6, gravity, q, v, body, offset)
    if use_measured_twist:
        Vt = Vt_meas.copy()
    e6, ed6, Pi, h = se3_error(gt, Vt, gd, Vd, Vdd)
    f6 = Pi @ a_t + h
    B6 = Pi @ A_t
    m = sel.shape[0]
    n = A_t.shape[1]
    e = np.empty(m)
    ed = np.empty(m)
    fe = np.empty(m)
    Be = np.empty((m, n))
    for k in range(m):
        i = sel[k]
        e[k] = e6[i]
        ed[k] = ed6[i]
        fe[k] = f6[i]
        Be[k] = B6[i]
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


@njit(cache=True)
def surface_terms(e, ed, fe, Be, rho0, rho_inf, l, delta, sign, lam, t):
    """(ε, ε̇, s, F, G) of the linear switching surface s = ε̇ + Λε, ṡ = F + G τ (§8).

    With r = T'(z)/ρ: ε̇ = r(ė − ρ̇e/ρ), ṙ = T''(z)ż/ρ − T'(z)ρ̇/ρ², ż = (ė − ρ̇z)/ρ,
    F = ṙ(ė − ρ̇e/ρ) + r(f_e − (ρ̈/ρ − ρ̇²/ρ²)e − (ρ̇/ρ)ė) + Λε̇, G = r ⊙ B_e.
    The caller checks :func:`inside` first.
    """
    rho, rhod, rhodd = performance(rho0, rho_inf, l, t)
    z = e / rho
    eps, d1, d2 = transform(z, delta, sign)
    r = d1 / rho
    zd = (ed - rhod * z) / rho
    rd = d2 * zd / rho - d1 * rhod / (rho * rho)
    w = ed - rhod * e / rho
    epsd = r * w
    s = epsd + lam * eps
    F = rd * w + r * (fe - (rhodd / rho - rhod * rhod / (rho * rho)) * e - (rhod / rho) * ed) + lam * epsd
    m, n = Be.shape
    G = np.empty((m, n))
    for k in range(m):
        G[k] = r[k] * Be[k]
    return eps, epsd, s, F, G


@njit(cache=True)
def damped_solve(G, u, sigma_min_ratio, lam_max):
    """τ = Gᵀ(GGᵀ + λ²I)⁻¹ u, λ = 0 unless G is near singular (Nakamura & Hanafusa).

    Returns (τ, singular): ``singular`` when σ_min(G) < ratio·σ_max(G), where the
    damping λ² = (1 − (σ_min/σ_th)²) λ_max² (scaled by σ_max²) is switched on.
    """
    m = G.shape[0]
    A = G @ G.T
    ev = np.linalg.eigvalsh(A)  # σ² of G, ascending
    smax = np.sqrt(max(ev[m - 1], 0.0))
    smin = np.sqrt(max(ev[0], 0.0))
    th = sigma_min_ratio * smax
    lam2 = 0.0
    singular = False
    if smin < th:
        singular = True
        lam2 = (1.0 - (smin / th) ** 2) * (lam_max * smax) ** 2
    for k in range(m):
        A[k, k] += lam2
    y = np.linalg.solve(A, u)
    return G.T @ y, singular


@njit(cache=True)
def sgn(x):
    return np.where(x > 0.0, 1.0, np.where(x < 0.0, -1.0, 0.0))
