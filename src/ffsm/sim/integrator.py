"""Lie-group Runge–Kutta (RKMK4) for the free-floating tree (THEORY §1).

The base evolves on SE(3) by g ← g exp(û) with u from the classical RK4 tableau
applied to u̇ = dexp⁻¹_{−u}(V_b) (left-trivialized, body twists); joints and ν
are Euclidean. Fourth order: halving h divides the error by ≈ 16 (tested).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ..algorithms.aba import aba_workspace, aba_ws
from ..algorithms.kernels import (
    joint_transforms_pose,
    quat_into,
    velocities,
)
from ..algorithms.kinematics import kinematics_workspace
from ..algorithms.mimic import expand_q_into, expand_v_into, forward_dynamics_mimic, mimic_of
from ..lie import dexp_inv_se3_into, exp_coefficients, exp_so3_coefficients_into, rot_to_quat_into
from .plant_kernels import feature_finish, feature_stage
from .thruster_kernels import thrust_finish, thrust_stage


@njit(cache=True, _nrt=False)
def exp_se3_into(u, R, p):
    """(R, p) = exp(û): R = exp(ω̂), p = J_l(ω) v = v + b ω×v + c ω×(ω×v) (:func:`ffsm.lie.exp_coefficients`:
    a step's small rotations take its series, no trigonometry)."""
    w = u[3:6]
    a, b, c = exp_coefficients(w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
    exp_so3_coefficients_into(w, a, b, R)
    v0, v1, v2 = u[0], u[1], u[2]
    x0 = w[1] * v2 - w[2] * v1
    x1 = w[2] * v0 - w[0] * v2
    x2 = w[0] * v1 - w[1] * v0
    y0 = w[1] * x2 - w[2] * x1
    y1 = w[2] * x0 - w[0] * x2
    y2 = w[0] * x1 - w[1] * x0
    p[0] = v0 + b * x0 + c * y0
    p[1] = v1 + b * x1 + c * y1
    p[2] = v2 + b * x2 + c * y2


@njit(cache=True, _nrt=False)
def _compose(R0, p0, Ru, pu, R, p):
    """(R, p) = (R0, p0)(Ru, pu)."""
    for r in range(3):
        p[r] = p0[r] + R0[r, 0] * pu[0] + R0[r, 1] * pu[1] + R0[r, 2] * pu[2]
        for c in range(3):
            R[r, c] = R0[r, 0] * Ru[0, c] + R0[r, 1] * Ru[1, c] + R0[r, 2] * Ru[2, c]


@njit(cache=True)
def rkmk4_workspace(nb, nq, nv):
    """The temporaries of :func:`rkmk4_step_into` for a tree of nb bodies: allocate once per run.

    (kinematics, ABA, stage) where kinematics = (Rrel, prel, V, cvel) holds, after a
    step, the last stage's (with the step start's base pose when there is no gravity); a
    caller may fill it at (q, ν) itself and let the step skip its first pass (``stage0_ready``).
    """
    stage = (np.empty((3, 3, 3)), np.empty((2, 3)), np.empty(nq), np.empty(nv), np.empty(nv), np.empty(6),
             np.empty((4, nv)), np.empty((4, nv)))
    return kinematics_workspace(nb), aba_workspace(nb), stage


@njit(cache=True, _nrt=False)
def rkmk4_step_into(parent, jtype, placement, S, I6, gravity, q, v, tau, fbase, h, ws, qn, vn,
                    stage0_ready=False, mim=None, feat=None, visc=None, thr=None):
    """One RKMK4 step of (q, ν) into (qn, νn), which may be q and ν themselves; τ (3, n) and
    F_base (3, 6) at the step's start, middle and end.

    Inputs that vary within the step (a disturbance τ_d(t)) are thus sampled where
    the RK4 stages need them, and the step keeps its fourth order. ``ws`` is from
    :func:`rkmk4_workspace`; with ``stage0_ready`` its kinematics already hold
    :func:`kinematics_into` at (q, ν), the first stage's (the tree's, at the expanded state,
    for a model with mimic joints). ``mim``: None, or the model's mimic tuple: the stages'
    forward dynamics is then CRBA + Cholesky (:mod:`ffsm.algorithms.mimic`, THEORY §2a).
    ``feat``: None, or the plant's features (:mod:`ffsm.sim.plant_kernels`, THEORY §12b): τ is then the
    link-side input, each stage's joint torques come from the stage's state (springs, friction) and the
    motor state is integrated in the same stages (the Euclidean part of the tableau), in place.
    ``visc``: None, or (c, scratch): a viscous torque −c_j θ̇_j on each joint at each stage's rates (the reaction
    wheels' friction, THEORY §12c; c is 0 on the arm's joints); with ``feat`` too, the joints past the features'
    (the wheels, after Θ) take their τ as given. ``thr``: None, or the thrusters' state (thr[1] of
    :mod:`ffsm.sim.thruster_kernels`, THEORY §12d): their base wrench, held in the base frame, is added to F_base at
    every stage, and the inertial impulse it delivers is integrated at the stages' base poses (computed for it when
    there is no gravity).
    """
    (Rrel, prel, Vb, cv), aba_tmp, (R3, p3, qs, vs, u, negu, kq, kv) = ws
    nv = v.shape[0]
    R0, Ru, Rs = R3[0], R3[1], R3[2]
    pu, ps = p3[0], p3[1]
    quat_into(q, R0)
    p0 = q[0:3]
    for k in range(q.shape[0]):
        qs[k] = q[k]
    for k in range(nv):
        u[k] = 0.0
    # Free-floating dynamics do not depend on where the base is (THEORY §5): without gravity, the
    # stages skip their base poses (Rrel[0], prel[0] then keep the step's start) and only the new
    # state needs exp(û)
    gravity_on = gravity[0] != 0.0 or gravity[1] != 0.0 or gravity[2] != 0.0
    coef = (0.0, 0.5, 0.5, 1.0)
    for s in range(4):
        if s == 0:
            for k in range(nv):
                vs[k] = v[k]
            for r in range(3):
                ps[r] = p0[r]
                for c in range(3):
                    Rs[r, c] = R0[r, c]
        else:
            c_ = coef[s] * h
            for k in range(nv):
                u[k] = c_ * kq[s - 1, k]
                vs[k] = v[k] + c_ * kv[s - 1, k]
            if gravity_on or thr is not None:  # the stage's base pose matters through gravity, and to the impulse
                exp_se3_into(u, Ru, pu)
                _compose(R0, p0, Ru, pu, Rs, ps)
            for k in range(7, q.shape[0]):
                qs[k] = q[k] + u[k - 1]
        for k in range(6):
            negu[k] = -u[k]
        dexp_inv_se3_into(negu, vs[0:6], kq[s, 0:6])  # u̇ = dexp⁻¹_{−u}(V_b)
        for k in range(6, nv):
            kq[s, k] = vs[k]
        w = 0 if s == 0 else (1 if s < 3 else 2)
        if thr is None:
            fb = fbase[w]
        else:  # the thrusters' base wrench beside the disturbance's (THEORY §12d)
            thrust_stage(thr, s, Rs, ps, fbase[w])
            fb = thr[7]
        if feat is None:
            tw = tau[w]
        else:
            feature_stage(feat, s, coef[s] * h, qs, vs, tau[w], w)
            tw = feat[1][3]
        if visc is not None:  # the joints after the features' (the wheels') take τ as given
            vc, vt = visc
            nt = tw.shape[0]
            for j in range(vc.shape[0]):
                vt[j] = (tw[j] if j < nt else tau[w, j]) - vc[j] * vs[6 + j]
            tw = vt
        if mim is None:
            if s > 0 or not stage0_ready:
                joint_transforms_pose(parent, jtype, placement, S, Rs, ps, qs, Rrel, prel)
                velocities(parent, S, Rrel, prel, vs, Vb, cv)
            aba_ws(parent, S, I6, gravity, Rrel, prel, Vb, cv, tw, fb, kv[s], aba_tmp)
        else:
            if s > 0 or not stage0_ready:
                qx, vx = mim[3], mim[4]
                expand_q_into(mim[0], mim[1], mim[2], qs, qx)
                expand_v_into(mim[0], mim[1], vs, vx)
                joint_transforms_pose(parent, jtype, placement, S, Rs, ps, qx, Rrel, prel)
                velocities(parent, S, Rrel, prel, vx, Vb, cv)
            forward_dynamics_mimic(parent, S, I6, gravity, Rrel, prel, Vb, cv, tw, fb, kv[s], mim)
    for k in range(nv):
        u[k] = h / 6.0 * (kq[0, k] + 2.0 * kq[1, k] + 2.0 * kq[2, k] + kq[3, k])
    exp_se3_into(u, Ru, pu)
    _compose(R0, p0, Ru, pu, Rs, ps)
    for k in range(7, q.shape[0]):
        qn[k] = q[k] + u[k - 1]
    for k in range(3):
        qn[k] = ps[k]  # after every read of p0 = q[0:3]: qn may be q
    rot_to_quat_into(Rs, qn[3:7])
    for k in range(nv):
        vn[k] = v[k] + h / 6.0 * (kv[0, k] + 2.0 * kv[1, k] + 2.0 * kv[2, k] + kv[3, k])
    if feat is not None:
        feature_finish(feat, h)
    if thr is not None:
        thrust_finish(thr, h)


@njit(cache=True)
def rkmk4_step(parent, jtype, placement, S, I6, gravity, q, v, tau, fbase, h, cmap=None, feat=None):
    """One RKMK4 step of (q, ν) (see :func:`rkmk4_step_into`); returns the new (q, ν). ``cmap``: the model's
    coordinate map (``model.arrays.mimic``), None without mimic joints; ``feat``: the plant's features
    (their motor state advances in place)."""
    ws = rkmk4_workspace(parent.shape[0], q.shape[0], v.shape[0])
    qn = np.empty_like(q)
    vn = np.empty_like(v)
    rkmk4_step_into(parent, jtype, placement, S, I6, gravity, q, v, tau, fbase, h, ws, qn, vn, False,
                    mimic_of(cmap, v.shape[0]), feat)
    return qn, vn


@njit(cache=True)
def plant_rates(parent, jtype, placement, S, I6, gravity, q, v, tau, feat):
    """(ν̇, ẋ) of the plant with its features at (q, ν, x) (x: feat's motor state), τ the link-side input and
    feat's act_st[0] the delivered torques (THEORY §12b): the first RK stage's slopes (tests compare them
    with an independent model)."""
    ws = rkmk4_workspace(parent.shape[0], q.shape[0], v.shape[0])
    (Rrel, prel, Vb, cv), aba_tmp, _ = ws
    R0 = np.empty((3, 3))
    quat_into(q, R0)
    joint_transforms_pose(parent, jtype, placement, S, R0, q[0:3].copy(), q, Rrel, prel)
    velocities(parent, S, Rrel, prel, v, Vb, cv)
    feature_stage(feat, 0, 0.0, q, v, tau, 0)
    out = np.empty(v.shape[0])
    aba_ws(parent, S, I6, gravity, Rrel, prel, Vb, cv, feat[1][3], np.zeros(6), out, aba_tmp)
    return out, feat[1][2][0].copy()
