"""One controller sample in compiled code: task terms, funnel check, surface, control law (THEORY §6–11).

Called by :meth:`ffsm.control.base.Controller.step` from Python and by the
simulator's compiled loop: one implementation for both.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from . import baselines, ppastdo, ppsmc
from .base import STATUS_NONFINITE, STATUS_OK, STATUS_VIOLATION
from .funnel import funnel_margin, performance
from .kernels import damped_solve, surface_terms, task_terms


@njit(cache=True)
def _finite(x):
    for v in x.ravel():
        if not np.isfinite(v):
            return False
    return True


@njit(cache=True)
def _matvec(A, x):
    """A x for small matrices (numba's ``@`` calls BLAS, slower than the loop at this size)."""
    out = np.zeros(A.shape[0])
    for r in range(A.shape[0]):
        for c in range(A.shape[1]):
            out[r] += A[r, c] * x[c]
    return out


@njit(cache=True)
def control_sample(kind, params, common, tau_max, state, parent, jtype, placement, S, I6, gravity,
                   body, offset, sel, rho0, rho_inf, l, delta, sign, lam, t, Ts, q, v, gt, Vt_meas,
                   use_measured_twist, gd, Vd, Vdd, tau, sig):
    """Fill τ (n) and the signal rows sig[8, m]; return (status, singular).

    ``kind`` 0 is an external controller: τ comes in already and is only saturated and
    used for the s-dynamics terms.
    """
    m = sel.shape[0]
    e, ed, fe, Be, Vt = task_terms(parent, jtype, placement, S, I6, gravity, q, v, body, offset,
                                   gt, gd, Vd, Vdd, sel, Vt_meas, use_measured_twist)
    rho, _, _ = performance(rho0, rho_inf, l, t)
    margin = funnel_margin(e, rho, delta, sign)
    sig[0] = e
    sig[1] = ed
    sig[7] = margin
    if kind != 0:
        tau[:] = 0.0
    if not (_finite(e) and _finite(ed) and _finite(fe) and _finite(Be)):
        return STATUS_NONFINITE, False
    if margin.min() <= 0.0:
        return STATUS_VIOLATION, False
    eps, epsd, s, F, G = surface_terms(e, ed, fe, Be, rho0, rho_inf, l, delta, sign, lam, t)
    sig[2] = eps
    sig[3] = s
    ratio, damp = common[0], common[1]
    singular = False
    Dhat = np.zeros(m)
    if kind == ppsmc.KIND:
        u = ppsmc.step(params, state, Ts, s, F, m)
        tau[:], singular = damped_solve(G, u, ratio, damp)
    elif kind == ppastdo.KIND:
        u, Dhat = ppastdo.step(params, state, Ts, s, F, m)
        tau[:], singular = damped_solve(G, u, ratio, damp)
    elif kind == baselines.KIND_GJM:
        u = baselines.gjm_step(params, e, ed, fe, m)
        tau[:], singular = damped_solve(Be, u, ratio, damp)
    elif kind == baselines.KIND_TASK_SMC:
        u = baselines.task_smc_step(params, e, ed, fe, m)
        tau[:], singular = damped_solve(Be, u, ratio, damp)
    elif kind == baselines.KIND_SUPER_TWISTING:
        u = baselines.super_twisting_step(params, state, Ts, s, F, m)
        tau[:], singular = damped_solve(G, u, ratio, damp)
    if kind != 0 and tau.shape[0] > m and common.shape[0] > 2 and common[2] > 0.0:
        # n > m: damp the self-motion the task leaves free, τ += −k_n (I − Ĝ⁺Ĝ) Θ̇ (Hsu, Hauser &
        # Sastry 1989); the minimum-norm Ĝ⁺u alone lets it grow without bound
        Gm = Be if (kind == baselines.KIND_GJM or kind == baselines.KIND_TASK_SMC) else G
        thd = v[6:].copy()
        proj, _ = damped_solve(Gm, _matvec(Gm, thd), ratio, damp)
        tau[:] = tau - common[2] * (thd - proj)
    for j in range(tau.shape[0]):
        if tau_max[j] > 0.0:
            tau[j] = min(tau_max[j], max(-tau_max[j], tau[j]))
    sdot_hat = F + _matvec(G, tau)
    if kind == ppastdo.KIND:
        ppastdo.advance(params, state, Ts, s, sdot_hat, Dhat, m)
        sig[6] = state[1 + 2 * m:1 + 3 * m]
    sig[4] = sdot_hat
    sig[5] = Dhat
    if not (_finite(tau) and _finite(s)):
        return STATUS_NONFINITE, singular
    return STATUS_OK, singular
