"""The digital closed loop in compiled code (THEORY §12).

Per sample k (t_k = k T_s): measure the plant (noise and quantization drawn
beforehand), run one controller sample against the nominal model, hold τ_k over
[t_k, t_k+1) (zero-order hold) and integrate the plant in ``nsub`` RKMK4 substeps
with the disturbances sampled at the RK4 stage times. Everything is written into
preallocated log arrays; the loop returns where and why it stopped, so a caller
can run it in chunks (progress, Ctrl-C) and keep what was computed.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ..algorithms.kernels import (
    base_momentum_from,
    frame_pose_from,
    frame_world_pose,
    kinematics,
    mm3,
    quat_into,
    wrench_base_to_inertial,
)
from ..algorithms.kinematics import kinematics_into
from ..control.base import STATUS_NONFINITE, STATUS_OK
from ..control.sample import control_sample_ws, control_workspace
from ..lie import exp_so3, rot_to_quat
from .integrator import rkmk4_step_into, rkmk4_workspace

# stop reasons beyond the controller's own statuses
STATUS_PLANT_NONFINITE = 3


@njit(cache=True)
def _perturb_pose(g, dp, dth):
    """g with its position moved by dp and its attitude by exp(dθ^) on the right."""
    out = g.copy()
    Rn = np.empty((3, 3))
    mm3(g[:3, :3], exp_so3(dth), Rn)
    for r in range(3):
        out[r, 3] = g[r, 3] + dp[r]
        for c in range(3):
            out[r, c] = Rn[r, c]
    return out


@njit(cache=True)
def measure(q, v, gt_true, noise_row, quant, n):
    """(q̂, ν̂, ĝ_t): the plant state as the sensors report it (THEORY §12).

    noise_row = [base position 3, base attitude 3, Θ n, base twist 6, Θ̇ n, tool position 3,
    tool attitude 3], already scaled by the standard deviations; quant = [Θ step, Θ̇ step].
    """
    noisy = False
    for x in noise_row:
        if x != 0.0:
            noisy = True
            break
    if not noisy and quant[0] == 0.0 and quant[1] == 0.0:
        return q.copy(), v.copy(), gt_true.copy()
    qm = q.copy()
    vm = v.copy()
    qm[0:3] += noise_row[0:3]
    R0 = np.empty((3, 3))
    quat_into(q, R0)
    R = np.empty((3, 3))
    mm3(R0, exp_so3(noise_row[3:6]), R)
    qm[3:7] = rot_to_quat(R)
    o = 6
    for j in range(n):
        th = q[7 + j] + noise_row[o + j]
        if quant[0] > 0.0:
            th = np.round(th / quant[0]) * quant[0]
        qm[7 + j] = th
    o += n
    for k in range(6):
        vm[k] += noise_row[o + k]
    o += 6
    for j in range(n):
        w = v[6 + j] + noise_row[o + j]
        if quant[1] > 0.0:
            w = np.round(w / quant[1]) * quant[1]
        vm[6 + j] = w
    o += n
    gm = _perturb_pose(gt_true, noise_row[o:o + 3], noise_row[o + 3:o + 6])
    return qm, vm, gm


@njit(cache=True)
def plant_outputs_from(pp, pI, p_body, p_off, q, Rrel, prel, V, gt):
    """gt ← the true tool pose; returns the inertial momentum h_I, both from the plant's kinematics
    at (q, ν)."""
    frame_pose_from(pp, Rrel, prel, p_body, p_off, gt)
    hb = np.empty(6)
    base_momentum_from(pp, pI, Rrel, prel, V, hb)
    return wrench_base_to_inertial(q, hb)


@njit(cache=True)
def plant_outputs(pp, pj, pP, pS, pI, p_body, p_off, q, v):
    """(true tool pose, inertial momentum h_I) of the plant from one kinematics pass."""
    Rrel, prel, V, _ = kinematics(pp, pj, pP, pS, q, v)
    gt = np.empty((4, 4))
    return gt, plant_outputs_from(pp, pI, p_body, p_off, q, Rrel, prel, V, gt)


@njit(cache=True)
def sense(pp, pj, pP, pS, p_body, p_off, nparent, njtype, nP, nS, n_body, n_off, q, v, noise_row, quant,
          tool_from_nominal, gt_true=None):
    """(true tool pose, q̂, ν̂, ĝ_t) at a sample: the camera sees the plant's tool, or the
    controller computes it from its nominal kinematics at q̂ (THEORY §12)."""
    n = pp.shape[0] - 1
    if gt_true is None:
        gt_true = frame_world_pose(pp, pj, pP, pS, q, p_body, p_off)
    qm, vm, gm = measure(q, v, gt_true, noise_row, quant, n)
    if tool_from_nominal:
        gm = frame_world_pose(nparent, njtype, nP, nS, qm, n_body, n_off)
    return gt_true, qm, vm, gm


@njit(cache=True)
def run_chunk(k0, k1, k_last,
              # plant
              pp, pj, pP, pS, pI, pg, p_body, p_off,
              # nominal model (the controller's)
              nparent, njtype, nP, nS, nI, ng, n_body, n_off,
              # controller
              kind, params, common, tau_max, cstate, sel, rho0, rho_inf, l, delta, sign, lam,
              # world
              Ts, nsub, gd, Vd, Vdd, taud, fbase, noise, quant, tool_from_nominal, state_q, state_v, tau_ext,
              # logs (rows k = 0..K)
              L_q, L_v, L_tau, L_sig, L_D, L_mom, L_tool, L_sing):
    """Samples k0 ≤ k < k1 (k_last: the final sample). Returns (status, k): status 0 = reached k1.

    ``kind`` 0 is an external controller: its torques come in ``tau_ext[k]``.

    Row k of the logs is complete (D included) once sample k + 1 has run.
    """
    n = pp.shape[0] - 1
    m = sel.shape[0]
    h = Ts / nsub
    tau = np.zeros(n)
    sig = np.zeros((8, m))
    tau_st = np.empty((3, n))
    zero_tw = np.zeros(6)
    rk_ws = rkmk4_workspace(n + 1, state_q.shape[0], state_v.shape[0])
    c_ws = control_workspace(nparent.shape[0], m)
    Rrel, prel, V, cv = rk_ws[0]
    gt_plant = np.empty((4, 4))
    qn = np.empty_like(state_q)
    vn = np.empty_like(state_v)
    for k in range(k0, k1):
        q = state_q
        v = state_v
        t = k * Ts
        # the plant's kinematics at (q, ν): the logged outputs, and the first RKMK4 stage's
        kinematics_into(pp, pj, pP, pS, q, v, Rrel, prel, V, cv)
        h_inertial = plant_outputs_from(pp, pI, p_body, p_off, q, Rrel, prel, V, gt_plant)
        gt_true, qm, vm, gm = sense(pp, pj, pP, pS, p_body, p_off, nparent, njtype, nP, nS, n_body, n_off,
                                    q, v, noise[k], quant, tool_from_nominal, gt_plant)
        if kind == 0:
            tau[:] = tau_ext[k]  # an external (Python) controller's torque for this sample
        status, singular = control_sample_ws(
            kind, params, common, tau_max, cstate, nparent, njtype, nP, nS, nI, ng, n_body, n_off, sel,
            rho0, rho_inf, l, delta, sign, lam, t, Ts, qm, vm, gm, zero_tw, False, gd[k], Vd[k], Vdd[k],
            tau, sig, c_ws)
        L_q[k] = q
        L_v[k] = v
        L_tau[k] = tau
        L_sig[k] = sig
        L_sing[k] = singular
        L_tool[k, :3] = gt_true[:3, 3]
        L_tool[k, 3:] = rot_to_quat(gt_true[:3, :3])
        L_mom[k] = h_inertial
        if k > 0 and status == STATUS_OK:
            # D as the residual of the controller's own s-dynamics (THEORY §8)
            for c in range(m):
                L_D[k - 1, c] = (sig[3, c] - L_sig[k - 1, 3, c]) / Ts - L_sig[k - 1, 4, c]
        if status != STATUS_OK:
            return status, k
        if k == k_last:
            # the final sample only completes D of the one before; it is not integrated
            return STATUS_OK, k + 1
        for i in range(nsub):
            for w in range(3):
                for j in range(n):
                    tau_st[w, j] = tau[j] + taud[k, i, w, j]
            if i == 0:
                rkmk4_step_into(pp, pj, pP, pS, pI, pg, q, v, tau_st, fbase[k, i], h, rk_ws, qn, vn, True)
            else:
                rkmk4_step_into(pp, pj, pP, pS, pI, pg, qn, vn, tau_st, fbase[k, i], h, rk_ws, qn, vn)
        ok = True
        for x in qn:
            if not np.isfinite(x):
                ok = False
        for x in vn:
            if not np.isfinite(x):
                ok = False
        if not ok:
            return STATUS_PLANT_NONFINITE, k
        state_q[:] = qn
        state_v[:] = vn
    return STATUS_OK, k1


__all__ = ["run_chunk", "sense", "measure", "STATUS_PLANT_NONFINITE", "STATUS_NONFINITE"]
