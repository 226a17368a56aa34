"""The digital closed loop in compiled code (THEORY §12).

Per sample k (t_k = k T_s): measure the plant (noise and quantization drawn
beforehand), run one controller sample against the nominal model, hold τ_k over
[t_k, t_k+1) (zero-order hold) and integrate the plant in ``nsub`` RKMK4 substeps
with the disturbances sampled at the RK4 stage times. Everything is written into
log arrays the caller allocates, one window of samples at a time; the loop returns
where and why it stopped, so a caller can run it in chunks (progress, Ctrl-C,
bounded memory) and keep what was computed.

The per-sample work allocates nothing and counts no references (``_nrt=False``):
:func:`loop_workspace` allocates the workspaces once per run and the caller hands them to
:func:`run_chunk`.

``pcmap``, ``ncmap``: the coordinate maps (``model.arrays.mimic``) of the plant and the
nominal model, None without mimic joints — numba then compiles the loop without a trace of
them; inside, ``pmim`` and ``nmim`` are their mimic tuples
(:func:`ffsm.algorithms.mimic.mimic_of`, THEORY §2a).

``feat``: the plant's features (flexible joints, friction, latency, actuators; THEORY §12b,
:mod:`ffsm.sim.plant_kernels`), None when none is declared — the loop is then compiled without a
trace of them, today's loop bit for bit.

``whl``: the base's reaction wheels and their controller (THEORY §12c, :mod:`ffsm.sim.wheel_kernels`), None
without wheels — compiled without a trace of them too. With them the plant's arrays are those of the tree with
the wheels (their joints after Θ): its kinematics, momentum (the total, wheels included) and integration run on
the extended state the group holds, the loop's (q, ν) being its arm's part.

``thr``: the base's thrusters, the free-flying mode's position hold and the momentum management of either controlled
mode (THEORY §12d, :mod:`ffsm.sim.thruster_kernels`), None without thrusters — compiled without a trace of them: their
base wrench enters the integrator's stages beside the disturbance's.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ..algorithms.kernels import (
    frame_pose_from,
    joint_transforms,
    mm3,
    quat_into,
)
from ..algorithms.kinematics import kinematics_into
from ..algorithms.mimic import frame_pose_tree, joint_transforms_mimic, kinematics_mimic_into, mimic_of
from ..algorithms.momentum import base_momentum_ws, wrench_base_to_inertial_into
from ..control.base import STATUS_NONFINITE, STATUS_OK
from ..control.sample import control_sample_ws, control_workspace
from ..lie import exp_so3_into, rot_to_quat_into
from .integrator import rkmk4_step_into, rkmk4_workspace
from .plant_kernels import feature_command, feature_end_sample, feature_log, feature_substep_inputs
from .thruster_kernels import thruster_command, thruster_log
from .wheel_kernels import wheel_command, wheel_inputs, wheel_log, wheel_state_in, wheel_state_out

# stop reasons beyond the controller's own statuses
STATUS_PLANT_NONFINITE = 3


@njit(cache=True, _nrt=False)
def measure_into(q, v, gt_true, noise_row, quant, n, qm, vm, gm, R3):
    """(q̂, ν̂, ĝ_t) into (qm, vm, gm): the plant state as the sensors report it (THEORY §12).

    noise_row = [base position 3, base attitude 3, Θ n, base twist 6, Θ̇ n, tool position 3,
    tool attitude 3], already scaled by the standard deviations; quant = [Θ step, Θ̇ step].
    R3 (3, 3, 3) is scratch. Attitudes are perturbed on the right, R exp(dθ^).
    """
    for k in range(q.shape[0]):
        qm[k] = q[k]
    for k in range(v.shape[0]):
        vm[k] = v[k]
    for r in range(4):
        for c in range(4):
            gm[r, c] = gt_true[r, c]
    noisy = False
    for x in noise_row:
        if x != 0.0:
            noisy = True
            break
    if not noisy and quant[0] == 0.0 and quant[1] == 0.0:
        return
    R0, E, R = R3[0], R3[1], R3[2]
    for k in range(3):
        qm[k] += noise_row[k]
    quat_into(q, R0)
    exp_so3_into(noise_row[3:6], E)
    mm3(R0, E, R)
    rot_to_quat_into(R, qm[3:7])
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
    exp_so3_into(noise_row[o + 3:o + 6], E)
    mm3(gt_true[:3, :3], E, R)
    for r in range(3):
        gm[r, 3] = gt_true[r, 3] + noise_row[o + r]
        for c in range(3):
            gm[r, c] = R[r, c]


@njit(cache=True)
def sense_workspace(nq, nv, nb_nominal):
    """(q̂, ν̂, ĝ_t, R3, Rrel, prel): outputs and temporaries of :func:`sense_into`."""
    return (np.empty(nq), np.empty(nv), np.empty((4, 4)), np.empty((3, 3, 3)), np.empty((nb_nominal, 3, 3)),
            np.empty((nb_nominal, 3)))


@njit(cache=True, _nrt=False)
def nominal_tool_into(nparent, njtype, nP, nS, n_body, n_off, qm, nRrel, nprel, gm, nmim=None):
    """ĝ_t into ``gm``: the tool's pose from the controller's nominal kinematics at q̂ = ``qm`` (THEORY §12),
    ``nRrel``, ``nprel`` its joint transforms' scratch."""
    if nmim is None:
        joint_transforms(nparent, njtype, nP, nS, qm, nRrel, nprel)
    else:
        joint_transforms_mimic(nparent, njtype, nP, nS, qm, nRrel, nprel, nmim)
    frame_pose_from(nparent, nRrel, nprel, n_body, n_off, gm)


@njit(cache=True, _nrt=False)
def sense_into(nparent, njtype, nP, nS, n_body, n_off, q, v, noise_row, quant, tool_from_nominal, gt_true, ws,
               nmim=None):
    """(q̂, ν̂, ĝ_t) into ws[:3] (:func:`sense_workspace`): the camera sees the plant's tool, or the
    controller computes it from its nominal kinematics at q̂ (THEORY §12)."""
    qm, vm, gm, R3, nRrel, nprel = ws
    measure_into(q, v, gt_true, noise_row, quant, q.shape[0] - 7, qm, vm, gm, R3)
    if tool_from_nominal:
        nominal_tool_into(nparent, njtype, nP, nS, n_body, n_off, qm, nRrel, nprel, gm, nmim)


@njit(cache=True, _nrt=False)
def feature_sense(feat, k, q, v, gt_true, noise_row, quant, tool_from_nominal, s_ws, nparent, njtype, nP, nS,
                  n_body, n_off, nmim=None):
    """(q̂, ν̂, ĝ_t) of sample k into s_ws[:3] with the features (THEORY §12b): the encoders read the motor
    (θ, θ̇) of a flexible joint when they are on the motor side; each sample's measurement
    (:func:`measure_into`) goes into a ring, and each sensor group reads the one of sample max(k − d, 0):
    before d samples have passed, the first. A nominal tool pose is computed from the
    delayed q̂."""
    flex_of, K, iflags = feat[0][0], feat[0][1], feat[0][5]
    W = feat[1]
    x, ring_q, ring_v, ring_g, q_enc, v_enc = W[0], W[8], W[9], W[10], W[11], W[12]
    qm, vm, gm, R3, nRrel, nprel = s_ws
    n = v.shape[0] - 6
    nf = K.shape[0]
    for j in range(q.shape[0]):
        q_enc[j] = q[j]
    for j in range(v.shape[0]):
        v_enc[j] = v[j]
    if iflags[0] == 1:
        for j in range(n):
            i = flex_of[j]
            if i >= 0:
                q_enc[7 + j] = x[i]
                v_enc[6 + j] = x[nf + i]
    L = ring_q.shape[0]
    sl = k % L
    measure_into(q_enc, v_enc, gt_true, noise_row, quant, n, ring_q[sl], ring_v[sl], ring_g[sl], R3)
    se = max(k - iflags[2], 0) % L
    if iflags[0] == 2:
        # encoders on both sides: the motor rate θ̇ beside Θ̇ (a rigid joint's is its link's), quantized as Θ̇ and
        # read with the encoders' delay (THEORY §10d, "The drives")
        ring_m, motor_rate = W[16], W[15]
        for j in range(n):
            i = flex_of[j]
            w = x[nf + i] if i >= 0 else v[6 + j]
            if quant[1] > 0.0:
                w = np.round(w / quant[1]) * quant[1]
            ring_m[sl, j] = w
        for j in range(n):
            motor_rate[j] = ring_m[se, j]
    sb = max(k - iflags[3], 0) % L
    st = max(k - iflags[4], 0) % L
    for j in range(7):
        qm[j] = ring_q[sb, j]
    for j in range(6):
        vm[j] = ring_v[sb, j]
    for j in range(n):
        qm[7 + j] = ring_q[se, 7 + j]
        vm[6 + j] = ring_v[se, 6 + j]
    for r in range(4):
        for c in range(4):
            gm[r, c] = ring_g[st, r, c]
    if tool_from_nominal:
        nominal_tool_into(nparent, njtype, nP, nS, n_body, n_off, qm, nRrel, nprel, gm, nmim)


@njit(cache=True)
def sense(pp, pj, pP, pS, p_body, p_off, nparent, njtype, nP, nS, n_body, n_off, q, v, noise_row, quant,
          tool_from_nominal, gt_true=None, pcmap=None, ncmap=None):
    """(true tool pose, q̂, ν̂, ĝ_t) at a sample (see :func:`sense_into`); ``pcmap``, ``ncmap``: the plant's and
    the nominal model's coordinate maps (None without mimic joints)."""
    if gt_true is None:
        gt_true = np.empty((4, 4))
        nb = pp.shape[0]
        frame_pose_tree(pp, pj, pP, pS, q, p_body, p_off, np.empty((nb, 3, 3)), np.empty((nb, 3)), gt_true,
                        mimic_of(pcmap, v.shape[0]))
    ws = sense_workspace(q.shape[0], v.shape[0], nparent.shape[0])
    sense_into(nparent, njtype, nP, nS, n_body, n_off, q, v, noise_row, quant, tool_from_nominal, gt_true, ws,
               mimic_of(ncmap, v.shape[0]))
    return gt_true, ws[0], ws[1], ws[2]


@njit(cache=True, _nrt=False)
def plant_outputs_from(pp, pI, p_body, p_off, q, Rrel, prel, V, gt, hI, h, R):
    """gt ← the true tool pose, hI ← the inertial momentum h_I, from the plant's kinematics at (q, ν);
    h (nb, 6) and R (3, 3) are scratch."""
    frame_pose_from(pp, Rrel, prel, p_body, p_off, gt)
    base_momentum_ws(pp, pI, Rrel, prel, V, h[0], h)
    wrench_base_to_inertial_into(q, h[0], hI, R)


def tree_args(model, frame: str) -> tuple:
    """A model as :func:`run_chunk` reads it, the plant's or the controller's nominal one:
    ``(parent, jtype, placement, S, I6, gravity, body, offset)``, its arrays
    (:class:`ffsm.model.ModelArrays`) and the tool frame; its coordinate map (``model.arrays.mimic``)
    goes separately, as ``pcmap`` or ``ncmap``."""
    body, offset = model.frame(frame)
    a = model.arrays
    return (a.parent, a.jtype, a.placement, a.S, a.I6, a.gravity, body, offset)


def controller_args(c) -> tuple:
    """A controller as :func:`run_chunk` reads it: ``(kind, params, common, tau_max, state, sel, rho0,
    rho_inf, l, delta, sign, lam, t0)`` (:class:`ffsm.control.base.Controller`; ``state`` advances in
    place; t0 is the funnel's time origin, the time of the last reset: ρ is evaluated at t − t0)."""
    f = c.funnel
    return (c.kind, c.params, c.common, c.tau_max, c.state, c.task.index, f.rho0, f.rho_inf, f.l, f.delta,
            c.sign, c.lam, float(c.t0))


@njit(cache=True)
def loop_workspace(nb, nq, nv, nb_nominal, m, pcmap=None, ncmap=None):
    """``(ws, pmim, nmim)`` for :func:`run_chunk`: its workspaces for a plant of nb bodies (nq, nv
    coordinates), a nominal model of nb_nominal bodies and a task of m components, and the two models'
    mimic tuples from their coordinate maps (module docstring). Allocate once per run (again when a
    capture changes the models)."""
    n = nv - 6
    ws = (np.zeros(n), np.zeros((8, m)), np.empty((3, n)), np.zeros(6), rkmk4_workspace(nb, nq, nv),
          control_workspace(nb_nominal, m, n), sense_workspace(nq, nv, nb_nominal), np.empty((4, 4)),
          np.empty(6), np.empty((nb, 6)), np.empty((3, 3)), np.empty(nq), np.empty(nv), np.zeros(0))
    return ws, mimic_of(pcmap, nv), mimic_of(ncmap, nv)


@njit(cache=True, _nrt=False)
def run_chunk(k0, k1, k_last, k_base, plant, nominal, controller, world, state, logs, ws, pmim=None, nmim=None,
              feat=None, whl=None, thr=None):
    """Samples k0 ≤ k < k1 (k_last: the final sample). Returns (status, k): status 0 = reached k1.

    The arguments travel in groups, plain tuples (numba passes them as cheaply as
    separate arrays; a NamedTuple would cost each call microseconds to type):

    - ``plant``, ``nominal``: :func:`tree_args` of the true plant and of the controller's model;
    - ``controller``: :func:`controller_args`;
    - ``world``: ``(Ts, nsub, gd, Vd, Vdd, taud, fbase, noise, quant, tool_from_nominal, tau_ext)``, the
      clock, the desired motion, the disturbances at the RK4 stages (one row when absent), the sensor
      noise and model, and for ``kind`` 0 (an external controller) its torques ``tau_ext[k]``;
    - ``state``: ``(q, v)``, the plant state, advanced in place;
    - ``logs``: ``(q, v, tau, sig, D, mom, tool, sing)``;
    - ``ws``, ``pmim``, ``nmim``: :func:`loop_workspace` of the two models (the mimic tuples, None
      without mimic joints: numba then compiles the loop without a trace of them);
    - ``feat``: the plant's features (module docstring), None without them;
    - ``whl``: the reaction wheels (module docstring), None without them;
    - ``thr``: the thrusters (module docstring), None without them.

    The inputs of ``world`` (gd, Vd, Vdd, taud, fbase, noise, tau_ext) and the logs hold sample k in
    row k − k_base, so that a caller can stage and log a long run one bounded window at a time; with
    k_base = k0 − 1 the window's row 0 is the sample before it, whose D (THEORY §8) this call completes.

    Row k of the logs is complete (D included) once sample k + 1 has run.

    The loop allocates nothing (``_nrt=False``) and is compiled as the entry point itself: a compiled
    wrapper that allocated the workspaces and called it would make numba optimise and emit the whole
    loop a second time on a first run (docs/benchmarks.md, "Cold start").
    """
    pp, pj, pP, pS, pI, pg, p_body, p_off = plant
    nparent, njtype, nP, nS, nI, ng, n_body, n_off = nominal
    kind, params, common, tau_max, cstate, sel, rho0, rho_inf, l, delta, sign, lam, t0 = controller
    Ts, nsub, gd, Vd, Vdd, taud, fbase, noise, quant, tool_from_nominal, tau_ext = world
    state_q, state_v = state
    L_q, L_v, L_tau, L_sig, L_D, L_mom, L_tool, L_sing = logs
    tau, sig, tau_st, zero_tw, rk_ws, c_ws, s_ws, gt_true, h_inertial, h_scr, R_scr, qn, vn, no_rate = ws
    for j in range(tau.shape[0]):
        tau[j] = 0.0  # every call starts from τ = 0 and zero signals, whatever the last one left
    for r in range(8):
        for c in range(sig.shape[1]):
            sig[r, c] = 0.0
    if whl is None:
        rkw, hs, qp, vp, qnp, vnp = rk_ws, h_scr, state_q, state_v, qn, vn
    else:  # the plant's tree with its wheels: its own workspace and extended state (THEORY §12c)
        Wh = whl[1]
        rkw, hs, qp, vp, qnp, vnp = Wh[5], Wh[6], Wh[0], Wh[1], Wh[2], Wh[3]
    Rrel, prel, V, cv = rkw[0]
    qm, vm, gm = s_ws[0], s_ws[1], s_ws[2]
    n = state_v.shape[0] - 6
    nv_arm = state_v.shape[0]
    m = sel.shape[0]
    h = Ts / nsub
    for k in range(k0, k1):
        q = state_q
        v = state_v
        t = k * Ts - t0  # the funnel's time (a capture may restart it, THEORY §12a)
        r_ = k - k_base  # this sample's row in the inputs and logs
        # the plant's kinematics at (q, ν): the logged outputs, and the first RKMK4 stage's
        if whl is not None:
            wheel_state_in(whl, q, v)  # (q_x, ν_x) = [q; φ], [ν; φ̇]
        if pmim is None:
            kinematics_into(pp, pj, pP, pS, qp, vp, Rrel, prel, V, cv)
        else:
            kinematics_mimic_into(pp, pj, pP, pS, q, v, Rrel, prel, V, cv, pmim)
        plant_outputs_from(pp, pI, p_body, p_off, qp, Rrel, prel, V, gt_true, h_inertial, hs, R_scr)
        if feat is None:
            sense_into(nparent, njtype, nP, nS, n_body, n_off, q, v, noise[r_], quant, tool_from_nominal, gt_true,
                       s_ws, nmim)
            motor_rate = no_rate
        else:
            feature_sense(feat, k, q, v, gt_true, noise[r_], quant, tool_from_nominal, s_ws, nparent, njtype, nP, nS,
                          n_body, n_off, nmim)
            motor_rate = feat[1][15]  # the motor-side rates read beside Θ̇ (encoders "both"), else empty
        if kind == 0:
            for j in range(n):
                tau[j] = tau_ext[r_, j]  # an external (Python) controller's torque for this sample
        status, singular = control_sample_ws(
            kind, params, common, tau_max, cstate, nparent, njtype, nP, nS, nI, ng, n_body, n_off, sel,
            rho0, rho_inf, l, delta, sign, lam, t, Ts, qm, vm, gm, zero_tw, False, gd[r_], Vd[r_], Vdd[r_],
            tau, sig, motor_rate, c_ws, nmim)
        for j in range(q.shape[0]):
            L_q[r_, j] = q[j]
        for j in range(v.shape[0]):
            L_v[r_, j] = v[j]
        for j in range(n):
            L_tau[r_, j] = tau[j]
        for r in range(8):
            for c in range(m):
                L_sig[r_, r, c] = sig[r, c]
        L_sing[r_] = singular
        if whl is not None:
            wheel_command(whl, k, qm, vm, nv_arm)  # the base attitude controller (THEORY §12c)
            wheel_log(whl, r_, nv_arm)
        if thr is not None:
            thruster_command(thr, whl, k, qm, vm, nv_arm)  # the thrusters' wrench (THEORY §12d)
            thruster_log(thr, r_)
        if feat is not None:
            feature_command(feat, k, tau)  # the command held over this sample (THEORY §12b: τ_{k − d_c})
            feature_log(feat, r_)
        for r in range(3):
            L_tool[r_, r] = gt_true[r, 3]
        rot_to_quat_into(gt_true[:3, :3], L_tool[r_, 3:])
        for j in range(6):
            L_mom[r_, j] = h_inertial[j]
        if k > 0 and status == STATUS_OK:
            # D as the residual of the controller's own s-dynamics (THEORY §8)
            for c in range(m):
                L_D[r_ - 1, c] = (sig[3, c] - L_sig[r_ - 1, 3, c]) / Ts - L_sig[r_ - 1, 4, c]
        if status != STATUS_OK:
            return status, k
        if k == k_last:
            # the final sample only completes D of the one before; it is not integrated
            return STATUS_OK, k + 1
        kt = r_ if taud.shape[0] > 1 else 0  # an absent disturbance is one row of zeros (Disturbance.stage_values)
        kf = r_ if fbase.shape[0] > 1 else 0
        for i in range(nsub):
            if feat is None:
                for w in range(3):
                    for j in range(n):
                        tau_st[w, j] = tau[j] + taud[kt, i, w, j]
            else:
                feature_substep_inputs(feat, i, h, taud[kt, i], tau_st)
            # one call with a run-time flag: two calls with the constants True and False made numba compile
            # (and LLVM inline) two specialisations of the whole step (docs/benchmarks.md, "Cold start")
            first = i == 0
            if whl is None:
                q_i, v_i = (q, v) if first else (qn, vn)
                if thr is None:
                    rkmk4_step_into(pp, pj, pP, pS, pI, pg, q_i, v_i, tau_st, fbase[kf, i], h, rk_ws, qn, vn, first,
                                    pmim, feat)
                else:  # the thrusters' state alone goes to the stages (THEORY §12d)
                    rkmk4_step_into(pp, pj, pP, pS, pI, pg, q_i, v_i, tau_st, fbase[kf, i], h, rk_ws, qn, vn, first,
                                    pmim, feat, None, thr[1])
            else:
                wheel_inputs(whl, tau_st)
                q_i, v_i = (qp, vp) if first else (qnp, vnp)
                if thr is None:
                    rkmk4_step_into(pp, pj, pP, pS, pI, pg, q_i, v_i, whl[1][4], fbase[kf, i], h, rkw, qnp, vnp,
                                    first, pmim, feat, whl[0][3])
                else:
                    rkmk4_step_into(pp, pj, pP, pS, pI, pg, q_i, v_i, whl[1][4], fbase[kf, i], h, rkw, qnp, vnp,
                                    first, pmim, feat, whl[0][3], thr[1])
        ok = True
        if feat is not None:
            ok = feature_end_sample(feat, Ts)
        if whl is not None:
            if not (ok and wheel_state_out(whl, state_q, state_v)):
                return STATUS_PLANT_NONFINITE, k
            continue
        for x in qn:
            if not np.isfinite(x):
                ok = False
        for x in vn:
            if not np.isfinite(x):
                ok = False
        if not ok:
            return STATUS_PLANT_NONFINITE, k
        for j in range(qn.shape[0]):
            state_q[j] = qn[j]
        for j in range(vn.shape[0]):
            state_v[j] = vn[j]
    return STATUS_OK, k1


__all__ = ["run_chunk", "loop_workspace", "tree_args", "controller_args", "sense", "measure_into", "feature_sense",
           "STATUS_PLANT_NONFINITE",
           "STATUS_NONFINITE"]
