"""One controller sample in compiled code: task terms, funnel check, surface, control law (THEORY §6–11).

Called by :meth:`ffsm.control.base.Controller.step` from Python and by the
simulator's compiled loop: one implementation for both. The dispatch over the
built-in controllers' laws (one branch each) sits above them; it hands
:func:`control_sample` to :class:`~ffsm.control.base.Controller` below, which
imports no controller.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ..algorithms.mimic import mimic_of
from ..algorithms.spatial import all_finite
from . import baselines, ppastdo, ppsmc
from .base import STATUS_NONFINITE, STATUS_OK, STATUS_VIOLATION, use_compiled_sample
from .funnel import funnel_margin_into, performance_into
from .kernels import (
    conditioning_workspace,
    damped_solve_into,
    damped_solve_workspace,
    kinematic_conditioning_into,
    mstar_times_into,
    reaction_null_velocity_into,
    reaction_null_workspace,
    redundant_solve_into,
    surface_terms_into,
    task_terms_workspace,
    task_terms_ws,
    task_torque_into,
    within_velocity_limits,
)


@njit(cache=True, inline="always")
def _finite2(A):
    for r in range(A.shape[0]):
        if not all_finite(A[r]):
            return False
    return True


@njit(cache=True, inline="always")
def _matvec_into(A, x, out):
    """out = A x for small matrices (numba's ``@`` calls BLAS, slower than the loop at this size)."""
    for r in range(A.shape[0]):
        acc = 0.0
        for c in range(A.shape[1]):
            acc += A[r, c] * x[c]
        out[r] = acc


@njit(cache=True, inline="always")
def _ring_start(params, m, n):
    """Where PP-ASTDO's ring of its last commands starts in its state: after the observer's 1 + 4m entries and,
    when it knows a lag (THEORY §10d), the modelled delivered torque τ̂_a (n), the law's last torque τ*_{k−1} (n)
    and the flag that one was issued (1)."""
    return 1 + 4 * m + (2 * n + 1 if params[8 * m + 1] > 0.0 else 0)


@njit(cache=True)
def control_workspace(nb, m, n):
    """The temporaries of :func:`control_sample_ws` for a tree of nb bodies, n coordinates (nb − 1
    without mimic joints) and a task of m components: allocate once per run."""
    return (task_terms_workspace(nb, m, n), np.empty((19, m)), np.empty((2, m, n)), np.empty(6),
            damped_solve_workspace(m), np.empty((3, n)), conditioning_workspace(m, n), reaction_null_workspace(m, n))


@njit(cache=True, _nrt=False)
def control_sample_ws(kind, params, common, tau_max, state, parent, jtype, placement, S, I6, gravity,
                      body, offset, sel, rho0, rho_inf, l, delta, sign, lam, t, Ts, q, v, gt, Vt_meas,
                      use_measured_twist, gd, Vd, Vdd, tau, sig, motor_rate, ws, mim=None):
    """:func:`control_sample` with its temporaries in ``ws`` (:func:`control_workspace`): allocation-free.
    ``mim``: None, or the nominal model's mimic tuple (:mod:`ffsm.algorithms.mimic`). ``motor_rate``: the motor-side
    rates θ̇ (n) read beside the link-side Θ̇ (encoders on both sides, THEORY §12b), or empty: none read."""
    tws, mv, mn, Vt, dws, nvec, cws, rws = ws
    e, ed, fe, rho, rhod, rhodd, margin, eps = mv[0], mv[1], mv[2], mv[3], mv[4], mv[5], mv[6], mv[7]
    epsd, s, F, z, d1, d2, u, Dhat, sdot_hat = mv[8], mv[9], mv[10], mv[11], mv[12], mv[13], mv[14], mv[15], mv[16]
    w, s_pred = mv[17], mv[18]
    Be, G = mn[0], mn[1]
    thd, proj, delivered = nvec[0], nvec[1], nvec[2]
    m = sel.shape[0]
    n = tau.shape[0]
    # PP-ASTDO's model holds the rotors it knows as an armature on its joint diagonal (THEORY §10d, "The drives")
    arm = params[8 * m + 3:8 * m + 3 + n] if kind == ppastdo.KIND else params[0:0]
    task_terms_ws(parent, jtype, placement, S, I6, gravity, q, v, body, offset, gt, gd, Vd, Vdd, sel, Vt_meas,
                  use_measured_twist, e, ed, fe, Be, Vt, tws, mim, arm)
    performance_into(rho0, rho_inf, l, t, rho, rhod, rhodd)
    worst = funnel_margin_into(e, rho, delta, sign, margin)
    for k in range(m):
        sig[0, k] = e[k]
        sig[1, k] = ed[k]
        sig[7, k] = margin[k]
    if kind != 0:
        for j in range(n):
            tau[j] = 0.0
    if not (all_finite(e) and all_finite(ed) and all_finite(fe) and _finite2(Be)):
        return STATUS_NONFINITE, False
    if worst <= 0.0:
        return STATUS_VIOLATION, False
    surface_terms_into(e, ed, fe, Be, rho, rhod, rhodd, delta, sign, lam, eps, epsd, s, F, G, z, d1, d2)
    for k in range(m):
        sig[2, k] = eps[k]
        sig[3, k] = s[k]
        Dhat[k] = 0.0
    ratio, damp = common[0], common[1]
    singular = False
    # near singular is decided on the task's kinematic map, not on Ĝ (THEORY §6)
    kappa = 1.0 if kind == 0 else kinematic_conditioning_into(Be, tws[0][2], ratio, cws)
    on_s = kind == ppsmc.KIND or kind == ppastdo.KIND or kind == baselines.KIND_SUPER_TWISTING
    if kind == ppsmc.KIND:
        ppsmc.step_into(params, state, Ts, s, F, m, u)
    elif kind == ppastdo.KIND and params[8 * m + 2] > 0.0:
        # THEORY §10d, a known delay of d samples: the law acts on s predicted over it from the measured one,
        # ŝ = s + T_s (d (F̂ + D̂) + Ĝ Σ_{i=1..d} τ_{k−i}), the last d commands kept newest first
        nd = int(params[8 * m + 2])
        ring = state[_ring_start(params, m, n):]
        ppastdo.observe_into(params, state, s, m, Dhat, Ts)
        for j in range(n):
            acc = 0.0
            for i in range(nd):
                acc += ring[i * n + j]
            delivered[j] = acc  # Σ τ_{k−i} (the vector is free until the observer's torque below)
        _matvec_into(G, delivered, s_pred)
        for k in range(m):
            s_pred[k] = s[k] + Ts * (nd * (F[k] + Dhat[k]) + s_pred[k])
        ppastdo.law_into(params, s_pred, F, Dhat, m, u)
    elif kind == ppastdo.KIND:
        ppastdo.step_into(params, state, Ts, s, F, m, u, Dhat)
    elif kind == baselines.KIND_GJM:
        baselines.gjm_step_into(params, e, ed, fe, m, u)
    elif kind == baselines.KIND_TASK_SMC:
        baselines.task_smc_step_into(params, e, ed, fe, m, u)
    elif kind == baselines.KIND_SUPER_TWISTING:
        baselines.super_twisting_step_into(params, state, Ts, s, F, m, u)
    # n > m: hold the self-motion that the task leaves free (THEORY §6),
    # τ += −M̂* P_N (k_n Θ̇ + k_p (Θ − Θ_0)) with P_N = I − J_k⁺J_k the projector onto the null space
    # of the task's kinematic map J_k = SΠĴ_g. Ĝ M̂* P_N = r J_k P_N = 0: the task is left exactly
    # alone, and the self-motion obeys ẍ = −k_n ẋ − k_p x whatever the link inertias
    null = kind != 0 and n > m and common.shape[0] >= 4 + n and (common[2] > 0.0 or common[3] > 0.0)
    rns = null and common.shape[0] > 4 + n and common[4 + n] > 0.0
    if rns and kappa >= ratio:
        # reaction null space (THEORY §6): the self-motion's velocity tracks v*, the one that cancels the base
        # rotation the joints make; H = L Lᵀ from the tool dynamics, J_k and its Gram matrix from the conditioning
        reaction_null_velocity_into(tws[0][1][0], cws[1], cws[2], v[6:], proj, rws)
        within_velocity_limits(proj, rws[4], common[5 + n:5 + 2 * n])  # rws[4]: Θ̇_r
        for j in range(n):
            thd[j] = common[2] * (v[6 + j] - proj[j])
    elif null:  # the hold about Θ_0 (near a singularity with the reaction null space: its damping alone)
        kp = 0.0 if rns else common[3]
        for j in range(n):
            thd[j] = common[2] * v[6 + j] + kp * (q[7 + j] - common[4 + j])
    if kind != 0 and kappa >= ratio:
        # well conditioned: the task torque and the self-motion term from one solve (task_torque_into);
        # the law acts on ṡ = F + Gτ with G = diag(r) B_e, or on ë = f_e + B_e τ (w = 1)
        for k in range(m):
            w[k] = d1[k] / rho[k] if on_s else 1.0  # r of surface_terms_into, the same rounding
        task_torque_into(w, u, thd, null, tau, cws)
    elif kind != 0:
        # near a singularity: the damped solves, each on its own (redundant_solve_into)
        singular = redundant_solve_into(G if on_s else Be, u, kappa, ratio, damp, tau, dws, cws)
        if null:
            L, Bk, x = cws[0], cws[1], cws[4]
            _matvec_into(Bk, thd, u)
            damped_solve_into(Bk, u, kappa, ratio, damp, proj, dws)
            for j in range(n):
                x[j, 0] = thd[j] - proj[j]
            mstar_times_into(L, x)  # M̂* P_N (…), with L = chol(M̂*)
            for j in range(n):
                tau[j] = tau[j] - x[j, 0]
    if kind == ppastdo.KIND and motor_rate.shape[0] == n:
        # THEORY §10d, "The drives": the composite term τ_f,j = −k_f,j (θ̇_j − Θ̇_j) damps the rotor–link deflection
        ppastdo.composite_into(params, m, n, tws[0][2], v, motor_rate, tau)
    if kind == ppastdo.KIND and params[8 * m + 1] > 0.0:
        # THEORY §10d, a known lag: the command leads the law's torque by the lag's inverse, 1 + s/ω_b,
        # τ_k = τ*_k + (τ*_k − τ*_{k−1})/(ω_b T_s) (none at the first sample), before the torque limits
        wt = params[8 * m + 1] * Ts
        prev = state[1 + 4 * m + n:1 + 4 * m + 2 * n]
        started = state[1 + 4 * m + 2 * n] > 0.0
        for j in range(n):
            law = tau[j]
            if started:
                tau[j] = law + (law - prev[j]) / wt
            prev[j] = law
        state[1 + 4 * m + 2 * n] = 1.0
    for j in range(n):
        if tau_max[j] > 0.0:
            tau[j] = min(tau_max[j], max(-tau_max[j], tau[j]))
    # the command that moves the measured s over the next sample: this one, or with a known delay of d samples
    # the one issued d samples ago (THEORY §10d)
    nd = int(params[8 * m + 2]) if kind == ppastdo.KIND else 0
    if nd > 0:
        ring = state[_ring_start(params, m, n):]
        for j in range(n):
            delivered[j] = ring[(nd - 1) * n + j]
        for i in range(nd - 1, 0, -1):  # the ring one sample on: this command becomes the newest
            for j in range(n):
                ring[i * n + j] = ring[(i - 1) * n + j]
        for j in range(n):
            ring[j] = tau[j]
    else:
        for j in range(n):
            delivered[j] = tau[j]
    if kind == ppastdo.KIND and params[8 * m + 1] > 0.0:
        # THEORY §10d: the observer predicts with the mean torque the known lag delivers over the sample,
        # τ̄ = τ + (τ̂_a − τ)(1 − e^{−ω_b T_s})/(ω_b T_s), and τ̂_a ← τ + (τ̂_a − τ) e^{−ω_b T_s}
        wt = params[8 * m + 1] * Ts
        decay = np.exp(-wt)
        ta = state[1 + 4 * m:1 + 4 * m + n]
        for j in range(n):
            cmd = delivered[j]
            delivered[j] = cmd + (ta[j] - cmd) * (1.0 - decay) / wt
            ta[j] = cmd + (ta[j] - cmd) * decay
    _matvec_into(G, delivered, sdot_hat)
    for k in range(m):
        sdot_hat[k] = F[k] + sdot_hat[k]
    if kind == ppastdo.KIND:
        ppastdo.advance(params, state, Ts, s, sdot_hat, Dhat, m)
        for k in range(m):
            sig[6, k] = state[1 + 2 * m + k]
    for k in range(m):
        sig[4, k] = sdot_hat[k]
        sig[5, k] = Dhat[k]
    if not (all_finite(tau) and all_finite(s)):
        return STATUS_NONFINITE, singular
    return STATUS_OK, singular


@njit(cache=True)
def control_sample(kind, params, common, tau_max, state, parent, jtype, placement, S, I6, gravity,
                   body, offset, sel, rho0, rho_inf, l, delta, sign, lam, t, Ts, q, v, gt, Vt_meas,
                   use_measured_twist, gd, Vd, Vdd, tau, sig, motor_rate, cmap=None):
    """Fill τ (n) and the signal rows sig[8, m]; return (status, singular). ``cmap``: the model's coordinate
    map (``model.arrays.mimic``), None without mimic joints; ``motor_rate``: the motor-side rates (n) or empty
    (:func:`control_sample_ws`).

    ``kind`` 0 is an external controller: τ comes in already and is only saturated and
    used for the s-dynamics terms.
    """
    return control_sample_ws(kind, params, common, tau_max, state, parent, jtype, placement, S, I6, gravity,
                             body, offset, sel, rho0, rho_inf, l, delta, sign, lam, t, Ts, q, v, gt, Vt_meas,
                             use_measured_twist, gd, Vd, Vdd, tau, sig, motor_rate,
                             control_workspace(parent.shape[0], sel.shape[0], tau.shape[0]), mimic_of(cmap, v.shape[0]))


use_compiled_sample(control_sample)
