"""Momentum of the tree (THEORY §4) and wrench changes of frame between base and inertial.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .spatial import (
    _matvec6,
    cross3,
    force_to_parent,
    quat_into,
)


# ----------------------------------------------------------------------------- momentum
@njit(cache=True, _nrt=False)
def base_momentum_ws(parent, I6, Rrel, prel, V, out, h):
    """out ← h_b = Σ_i Ad_{g_b0,i⁻¹}ᵀ M_i V_i = H_bb V_b + H_bm Θ̇ (THEORY §4), base frame; the per-body
    momenta in the (nb, 6) scratch ``h``."""
    nb = parent.shape[0]
    for i in range(nb):
        _matvec6(I6[i], V[i], h[i])
    for i in range(nb - 1, 0, -1):
        force_to_parent(Rrel[i], prel[i], h[i], h[i])  # in place: it reads F before writing out
        for k in range(6):
            h[parent[i], k] += h[i, k]
    for k in range(6):
        out[k] = h[0, k]


@njit(cache=True, _nrt=False)
def wrench_base_to_inertial_into(q, hb, out, R):
    """out ← h_I = Ad_{g_ib0⁻¹}ᵀ h_b: about the inertial origin, inertial axes (R: 3×3 scratch)."""
    quat_into(q, R)
    force_to_parent(R, q[0:3], hb, out)


@njit(cache=True)
def wrench_base_to_inertial(q, hb):
    """h_I = Ad_{g_ib0⁻¹}ᵀ h_b: about the inertial origin, inertial axes."""
    out = np.empty(6)
    wrench_base_to_inertial_into(q, hb, out, np.empty((3, 3)))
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
    cross3(p, f, pf)
    for k in range(3):
        out[k] = R[0, k] * f[0] + R[1, k] * f[1] + R[2, k] * f[2]
    for k in range(3):
        out[3 + k] = R[0, k] * (n[0] - pf[0]) + R[1, k] * (n[1] - pf[1]) + R[2, k] * (n[2] - pf[2])
    return out
