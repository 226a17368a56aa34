"""Reaction wheels in the compiled loop (THEORY §12c).

The loop (:func:`ffsm.sim.loop.run_chunk`) takes them as one optional group ``whl``, None without wheels: numba
then compiles it without a trace of them. With wheels, the plant's tree is :func:`ffsm.model.wheels.
plant_with_wheels`'s (each wheel a joint after Θ); the loop's state (q, ν) stays the arm's, and the extended state
q_x = [q; φ], ν_x = [ν; φ̇] lives here. ``whl = (P, W)`` (built by :func:`wheel_group`):

- ``P = (J, tmax, wmax, visc, Apinv, gains, qd)``: the rotors' axial inertias, torque and speed limits (inf:
  none), visc = (the viscous coefficients over the extended joints, 0 on the arm's; the integrator's scratch),
  A⁺ (N × 3), gains = [controlled, k_p, k_d, N_c] and the attitude held q_d (x, y, z, w);
- ``W = (qx, vx, qxn, vxn, tx, rk_ws, h, tw, L_w)``: the extended state and the step's new one, the
  stage inputs (3, n + N), the extended tree's RKMK4 workspace and momentum scratch, the wheel torques held
  this sample and the window's log [φ̇, τ_w] (rows, 2N).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .._pure import pure
from .integrator import rkmk4_workspace


@njit(cache=True, _nrt=False)
def wheel_state_in(whl, q, v):
    """q_x[:nq] ← q, ν_x[:nv] ← ν (the wheels' part of the extended state stays)."""
    W = whl[1]
    qx, vx = W[0], W[1]
    for j in range(q.shape[0]):
        qx[j] = q[j]
    for j in range(v.shape[0]):
        vx[j] = v[j]


@njit(cache=True, _nrt=False)
def wheel_command(whl, k, qm, vm, nv):
    """τ_w of sample k into W's tw (THEORY §12c): zero when free floating; controlled floating, on the samples
    k ≡ 0 (mod N_c), quaternion feedback on the measured base attitude and rate, τ_c = −2 k_p sgn(η) ε − k_d ω̂,
    τ_w = −A⁺ τ_c scaled into the torque limits (direction kept), then no torque that spins a wheel at or over its
    speed limit further; held between."""
    P, W = whl
    tmax, wmax, Apinv, gains, qd = P[1], P[2], P[4], P[5], P[6]
    vx, tw = W[1], W[7]
    nw = tw.shape[0]
    if gains[0] == 0.0:
        for i in range(nw):
            tw[i] = 0.0
        return
    every = int(gains[3])
    if k % every != 0:
        return
    # q_e = q_d⁻¹ ⊗ q̂ (Hamilton, x y z w): ε = w_d q_v − w q_dv − q_dv × q_v, η = w_d w + q_dv · q_v
    x, y, z, w = qm[3], qm[4], qm[5], qm[6]
    a, b, c, d = qd[0], qd[1], qd[2], qd[3]
    e0 = d * x - w * a - (b * z - c * y)
    e1 = d * y - w * b - (c * x - a * z)
    e2 = d * z - w * c - (a * y - b * x)
    eta = d * w + a * x + b * y + c * z
    sg = -1.0 if eta < 0.0 else 1.0
    kp, kd = gains[1], gains[2]
    t0 = -2.0 * kp * sg * e0 - kd * vm[3]
    t1 = -2.0 * kp * sg * e1 - kd * vm[4]
    t2 = -2.0 * kp * sg * e2 - kd * vm[5]
    s = 1.0
    for i in range(nw):
        ti = -(Apinv[i, 0] * t0 + Apinv[i, 1] * t1 + Apinv[i, 2] * t2)
        tw[i] = ti
        if abs(ti) > tmax[i]:
            s = min(s, tmax[i] / abs(ti))
    for i in range(nw):
        ti = min(tmax[i], max(-tmax[i], tw[i] * s))  # the scaled torque within its limit, rounding included
        rate = vx[nv + i]
        if abs(rate) >= wmax[i] and ti * rate > 0.0:
            ti = 0.0
        tw[i] = ti


@njit(cache=True, _nrt=False)
def wheel_log(whl, row, nv):
    """Row ``row`` of the wheel log ← [φ̇ at t_k, τ_w held over the sample]."""
    W = whl[1]
    vx, tw, L = W[1], W[7], W[8]
    nw = tw.shape[0]
    for i in range(nw):
        L[row, i] = vx[nv + i]
        L[row, nw + i] = tw[i]


@njit(cache=True, _nrt=False)
def wheel_inputs(whl, tau_st):
    """The extended tree's stage inputs: tx[w] ← [τ_st[w]; τ_w] (the wheels' motor torques held)."""
    W = whl[1]
    tx, tw = W[4], W[7]
    n = tau_st.shape[1]
    for w in range(3):
        for j in range(n):
            tx[w, j] = tau_st[w, j]
        for i in range(tw.shape[0]):
            tx[w, n + i] = tw[i]


@njit(cache=True, _nrt=False)
def wheel_state_out(whl, q, v):
    """The step's new extended state becomes the state: q_x ← q_xn, ν_x ← ν_xn, and (q, ν) ← their arm's part.
    Returns False if it is not finite."""
    W = whl[1]
    qx, vx, qxn, vxn = W[0], W[1], W[2], W[3]
    ok = True
    for j in range(qxn.shape[0]):
        if not np.isfinite(qxn[j]):
            ok = False
    for j in range(vxn.shape[0]):
        if not np.isfinite(vxn[j]):
            ok = False
    if not ok:
        return False
    for j in range(qxn.shape[0]):
        qx[j] = qxn[j]
    for j in range(vxn.shape[0]):
        vx[j] = vxn[j]
    for j in range(q.shape[0]):
        q[j] = qxn[j]
    for j in range(v.shape[0]):
        v[j] = vxn[j]
    return True


def wheel_group(wheels, control, plant_x, q0x, v0x, rows: int, Ts: float, q_hold) -> tuple:
    """``whl`` for :func:`ffsm.sim.loop.run_chunk` (module docstring): ``plant_x`` the plant's tree with the
    wheels, (q0x, ν0x) its initial state, ``rows`` the window's, ``q_hold`` the attitude held (x, y, z, w)."""
    nw = wheels.n
    n = plant_x.n
    visc = np.zeros(n)
    visc[n - nw:] = wheels.friction
    A = wheels.A
    Apinv = np.linalg.pinv(A, rcond=1e-9)
    controlled = control is not None and control.controlled
    gains = np.array([1.0 if controlled else 0.0, control.kp if controlled else 0.0,
                      control.kd if controlled else 0.0, float(control.every(Ts)) if controlled else 1.0])
    qd = np.asarray(q_hold, float).copy()
    P = (wheels.inertia.copy(), wheels.torque_max.copy(), wheels.speed_max.copy(), (visc, np.zeros(n)), Apinv, gains,
         qd)
    nbx = plant_x.arrays.parent.shape[0]
    rk = pure(rkmk4_workspace)(nbx, plant_x.nq, plant_x.nv)
    W = (q0x.copy(), v0x.copy(), q0x.copy(), v0x.copy(), np.zeros((3, n)), rk, np.zeros((nbx, 6)), np.zeros(nw),
         np.zeros((rows, 2 * nw)))
    return P, W


__all__ = ["wheel_state_in", "wheel_command", "wheel_log", "wheel_inputs", "wheel_state_out", "wheel_group"]
