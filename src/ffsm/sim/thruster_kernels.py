"""Thrusters in the compiled loop (THEORY §12d).

The loop (:func:`ffsm.sim.loop.run_chunk`) and the integrator (:func:`ffsm.sim.integrator.rkmk4_step_into`) take
them as one optional group ``thr``, None without thrusters: numba then compiles both without a trace of it.
``thr = (P, T)`` (built by :func:`thruster_group`):

- ``P = (fmax, nmax, bits, gains, pd, com, J, axes, wmax, I3)``: the force and torque limits per base axis, the
  impulse bits as thresholds on |f_j| and |n_j| (bit / T_c), gains = [what fires (0: nothing, 1: free-flying, force
  and torque, 2: controlled-floating, the torque alone), k_P, k_D, N_c, unloading declared, u_at, u_to, k_u], the
  position held p_d, the base body's CoM c_0 (base frame), and the wheels'
  inertias, axes (N × 3) and speed limits for the momentum management (empty without wheels), and the identity;
- ``T = (W, Fb, on, imp, fuel, L, acc, fst, R)``: the wrench [f; n] held this period (base frame, f through the
  CoM), F_b = [f; n + c_0 × f] at the origin, the unloading flag, the inertial impulse P_I (6) and the fuel
  [Σ_j ∫|f_j| dt, Σ_j ∫|n_j| dt] so far, the window's log [W, P_I, fuel] (rows, 14), the step's quadrature
  accumulator (6), the stage's base wrench (6) and a 3 × 3 scratch.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .._pure import pure
from ..algorithms.spatial import force_to_parent, quat_into


@njit(cache=True, _nrt=False)
def at_origin_into(com, W, out, I3):
    """out ← F_b = Ad_{g_c}ᵀ W = [f; n + c_0 × f] (THEORY §12d): the wrench W = [f; n], f through the CoM c_0, at the
    origin (g_c = (I3, c_0), I3 the identity)."""
    force_to_parent(I3, com, W, out)


def thrust_at_origin(com, wrench) -> np.ndarray:
    """F_b = [f; n + c_0 × f]: the thrusters' wrench W = [f; n] (f through the base's CoM c_0, base frame) at the
    base's origin, the plant's base wrench (THEORY §12d; ``ffsm.forward_dynamics(..., f_base=)`` takes it): the
    compiled loop's :func:`at_origin_into`, run as plain Python."""
    out = np.empty(6)
    pure(at_origin_into)(np.asarray(com, float).reshape(3), np.asarray(wrench, float).reshape(6), out, np.eye(3))
    return out


@njit(cache=True, _nrt=False)
def _limit(W, o, lim, bit):
    """W[o:o+3] scaled into the per-axis limits (direction kept), then an axis below its bit threshold to 0."""
    s = 1.0
    for j in range(3):
        a = abs(W[o + j])
        if a > lim[j]:
            s = min(s, lim[j] / a)
    for j in range(3):
        x = min(lim[j], max(-lim[j], W[o + j] * s))  # within its limit, rounding included
        if abs(x) < bit:
            x = 0.0
        W[o + j] = x


@njit(cache=True, _nrt=False)
def thruster_command(thr, whl, k, qm, vm, nv):
    """W and F_b of sample k into T (THEORY §12d): zero when nothing fires; on the samples k ≡ 0 (mod N_c), free
    flying the position PD f = R̂ᵀ(−k_P (p̂ − p_d) − k_D R̂ v̂_b) (controlled floating f = 0: the position is free)
    and, while the unloading is on (hysteresis on the wheels' speeds, ``whl``'s), n = −k_u h_w, each within its
    limits and impulse bit; held between."""
    P, T = thr
    fmax, nmax, bits, gains, pd, com = P[0], P[1], P[2], P[3], P[4], P[5]
    W, Fb, on = T[0], T[1], T[2]
    if gains[0] == 0.0:
        for j in range(6):
            W[j] = 0.0
            Fb[j] = 0.0
        return
    every = int(gains[3])
    if k % every != 0:
        return
    if gains[0] == 1.0:  # free flying: the position hold
        R3 = T[8]
        quat_into(qm, R3)
        kP, kD = gains[1], gains[2]
        for r in range(3):
            pdot = R3[r, 0] * vm[0] + R3[r, 1] * vm[1] + R3[r, 2] * vm[2]
            Fb[r] = -kP * (qm[r] - pd[r]) - kD * pdot  # f_I (Fb is scratch until at_origin_into)
        for c in range(3):
            W[c] = R3[0, c] * Fb[0] + R3[1, c] * Fb[1] + R3[2, c] * Fb[2]
        _limit(W, 0, fmax, bits[0])
    else:  # controlled floating: the torque alone (THEORY §12d, "Momentum management in the controlled-floating mode")
        for j in range(3):
            W[j] = 0.0
    for j in range(3):
        W[3 + j] = 0.0
    if whl is not None and gains[4] != 0.0:
        J, axes, wmax = P[6], P[7], P[8]
        vx = whl[1][1]
        nw = J.shape[0]
        start, below = False, True
        for i in range(nw):
            if np.isfinite(wmax[i]):  # a wheel without a speed limit never starts nor holds the unloading
                rate = abs(vx[nv + i])
                if rate >= gains[5] * wmax[i]:
                    start = True
                if rate > gains[6] * wmax[i]:
                    below = False
        if start:
            on[0] = 1.0
        elif below:
            on[0] = 0.0
        if on[0] != 0.0:
            for i in range(nw):
                hi = J[i] * vx[nv + i]
                for r in range(3):
                    W[3 + r] -= gains[7] * hi * axes[i, r]
            _limit(W, 3, nmax, bits[1])
    at_origin_into(com, W, Fb, P[9])


@njit(cache=True, _nrt=False)
def thruster_log(thr, row):
    """Row ``row`` of the thrusters' log ← [W held over the sample, P_I at t_k, fuel at t_k]."""
    T = thr[1]
    W, imp, fuel, L = T[0], T[3], T[4], T[5]
    for j in range(6):
        L[row, j] = W[j]
        L[row, 6 + j] = imp[j]
    L[row, 12] = fuel[0]
    L[row, 13] = fuel[1]


@njit(cache=True, _nrt=False)
def thrust_stage(T, s, Rs, ps, fbase_w):
    """The base wrench of RK4 stage s, F_b + the disturbance's ``fbase_w``, into T's stage wrench, and the
    stage's term of the impulse quadrature, weight (1, 2, 2, 1)[s] × Ad_{g_s⁻¹}ᵀ F_b at the stage's base pose
    (Rs, ps) (THEORY §12d). ``T``: the group's state, thr[1]."""
    Fb, acc, fst = T[1], T[6], T[7]
    if s == 0:
        for j in range(6):
            acc[j] = 0.0
    wt = 1.0 if (s == 0 or s == 3) else 2.0
    f0 = Rs[0, 0] * Fb[0] + Rs[0, 1] * Fb[1] + Rs[0, 2] * Fb[2]
    f1 = Rs[1, 0] * Fb[0] + Rs[1, 1] * Fb[1] + Rs[1, 2] * Fb[2]
    f2 = Rs[2, 0] * Fb[0] + Rs[2, 1] * Fb[1] + Rs[2, 2] * Fb[2]
    n0 = Rs[0, 0] * Fb[3] + Rs[0, 1] * Fb[4] + Rs[0, 2] * Fb[5] + ps[1] * f2 - ps[2] * f1
    n1 = Rs[1, 0] * Fb[3] + Rs[1, 1] * Fb[4] + Rs[1, 2] * Fb[5] + ps[2] * f0 - ps[0] * f2
    n2 = Rs[2, 0] * Fb[3] + Rs[2, 1] * Fb[4] + Rs[2, 2] * Fb[5] + ps[0] * f1 - ps[1] * f0
    acc[0] += wt * f0
    acc[1] += wt * f1
    acc[2] += wt * f2
    acc[3] += wt * n0
    acc[4] += wt * n1
    acc[5] += wt * n2
    for j in range(6):
        fst[j] = fbase_w[j] + Fb[j]


@njit(cache=True, _nrt=False)
def thrust_finish(T, h):
    """After a step of h: P_I += h/6 Σ_s w_s Ad_{g_s⁻¹}ᵀ F_b, and the fuel += h Σ_j |f_j|, h Σ_j |n_j| (W is held);
    ``T``: the group's state, thr[1]."""
    W, imp, fuel, acc = T[0], T[3], T[4], T[6]
    for j in range(6):
        imp[j] += h / 6.0 * acc[j]
    fuel[0] += h * (abs(W[0]) + abs(W[1]) + abs(W[2]))
    fuel[1] += h * (abs(W[3]) + abs(W[4]) + abs(W[5]))


def thruster_group(thrusters, control, com, wheels, p_hold, rows: int, Ts: float) -> tuple:
    """``thr`` for :func:`ffsm.sim.loop.run_chunk` (module docstring): ``com`` the base body's CoM (base frame),
    ``wheels`` the reaction wheels (or None), ``p_hold`` the position held."""
    flying = control is not None and control.flying
    unload = control is not None and control.unloads and wheels is not None
    fires = 1.0 if flying else 2.0 if unload else 0.0  # controlled floating: the unloading torque alone
    every = control.every(Ts) if fires else 1
    Tc = every * Ts
    gains = np.array([fires, control.kp_position if flying else 0.0,
                      control.kd_position if flying else 0.0, float(every), 1.0 if unload else 0.0,
                      control.unload_at if unload else 0.0, control.unload_to if unload else 0.0,
                      control.unload_gain if unload else 0.0])
    if wheels is None:
        J, axes, wmax = np.zeros(0), np.zeros((0, 3)), np.zeros(0)
    else:
        J, axes, wmax = wheels.inertia.copy(), wheels.axes.copy(), wheels.speed_max.copy()
    P = (thrusters.force_max.copy(), thrusters.torque_max.copy(),
         np.array([thrusters.impulse_bit / Tc, thrusters.angular_impulse_bit / Tc]), gains,
         np.asarray(p_hold, float).copy(), np.asarray(com, float).copy(), J, axes, wmax, np.eye(3))
    T = (np.zeros(6), np.zeros(6), np.zeros(1), np.zeros(6), np.zeros(2), np.zeros((rows, 14)), np.zeros(6),
         np.zeros(6), np.zeros((3, 3)))
    return P, T


__all__ = ["at_origin_into", "thrust_at_origin", "thruster_command", "thruster_log", "thrust_stage", "thrust_finish",
           "thruster_group"]
