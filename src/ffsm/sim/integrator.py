"""Lie-group Runge–Kutta (RKMK4) for the free-floating tree (THEORY §1).

The base evolves on SE(3) by g ← g exp(û) with u from the classical RK4 tableau
applied to u̇ = dexp⁻¹_{−u}(V_b) (left-trivialized, body twists); joints and ν
are Euclidean. Fourth order: halving h divides the error by ≈ 16 (tested).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ..algorithms.kernels import aba
from ..lie import dexp_inv_se3, exp_se3, quat_to_rot, rot_to_quat


@njit(cache=True)
def _retract(q0, u, out):
    """out = q0 ⊕ u: base g0 exp(û_b), joints Θ0 + u_Θ."""
    g = np.eye(4)
    g[:3, :3] = quat_to_rot(q0[3:7])
    g[:3, 3] = q0[0:3]
    g = g @ exp_se3(u[0:6].copy())
    out[0:3] = g[:3, 3]
    out[3:7] = rot_to_quat(g[:3, :3])
    out[7:] = q0[7:] + u[6:]


@njit(cache=True)
def _stage_rate(u, v, kq):
    """kq = [dexp⁻¹_{−u_b}(V_b); Θ̇]."""
    kq[0:6] = dexp_inv_se3(-u[0:6].copy(), v[0:6].copy())
    kq[6:] = v[6:]


@njit(cache=True)
def rkmk4_step(parent, jtype, placement, S, I6, gravity, q, v, tau, fbase, h):
    """One RKMK4 step of (q, ν); τ (3, n) and F_base (3, 6) at the step's start, middle and end.

    Inputs that vary within the step (a disturbance τ_d(t)) are thus sampled where
    the RK4 stages need them, and the step keeps its fourth order.
    """
    nv = v.shape[0]
    qs = np.empty_like(q)
    vs = np.empty(nv)
    u = np.zeros(nv)
    kq = np.empty((4, nv))
    kv = np.empty((4, nv))
    coef = (0.0, 0.5, 0.5, 1.0)
    for s in range(4):
        if s == 0:
            qs[:] = q
            vs[:] = v
        else:
            c = coef[s] * h
            for k in range(nv):
                u[k] = c * kq[s - 1, k]
                vs[k] = v[k] + c * kv[s - 1, k]
            _retract(q, u, qs)
        _stage_rate(u, vs, kq[s])
        w = 0 if s == 0 else (1 if s < 3 else 2)
        kv[s] = aba(parent, jtype, placement, S, I6, gravity, qs, vs, tau[w], fbase[w])
    for k in range(nv):
        u[k] = h / 6.0 * (kq[0, k] + 2.0 * kq[1, k] + 2.0 * kq[2, k] + kq[3, k])
    qn = np.empty_like(q)
    _retract(q, u, qn)
    vn = v + h / 6.0 * (kv[0] + 2.0 * kv[1] + 2.0 * kv[2] + kv[3])
    return qn, vn
