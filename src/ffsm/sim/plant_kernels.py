"""The plant's features in compiled code (THEORY §12b): flexible joints, friction, latency, actuators.

The loop (:func:`ffsm.sim.loop.run_chunk`) and the integrator (:func:`ffsm.sim.integrator.rkmk4_step_into`)
take them as one optional group ``feat``, None when no feature is declared: numba then compiles both
without a trace of them. ``feat = (P, W)`` (built by :func:`ffsm.sim.features.feature_group`):

- ``P = (flex_of, K, D, B, fric, iflags, act, tsat)``: ``flex_of[j]`` the index of joint j among the flexible
  joints (−1: rigid), K, D, B (nf) their stiffness, damping and link-side rotor inertia N² J_rotor;
  ``fric`` (n, 5) the friction rows [F_c, F_s, v_s, F_v, ε]; ``iflags`` = [encoders (0 link, 1 motor, 2 both), friction,
  d_enc, d_base, d_tool, d_compute] (the delays in samples); ``act`` = [ω_b, r] (0: no lag, no limit);
  ``tsat`` (n) the saturation τ_max,j of the delivered torque (inf: none);
- ``W = (x, xs, kx, tau_link, act_st, ta, tcmd, ring_tau, ring_q, ring_v, ring_g, q_enc, v_enc,
  L_motor, L_delivered, motor_rate, ring_motor_rate)``: the motor state x = [θ (nf), θ̇ (nf)] advanced in place,
  its RK stage value and slopes, the link torques and actuator torques of a stage, the delivered torque τ_a (state), the
  command held this sample, the ring buffers of the commands and the measurements, scratch for the
  encoder-side state, the window's logs of x and of τ_a, and with encoders on both sides (iflags[0] = 2) the
  motor-side rates the controller reads (n) and their ring (empty otherwise).
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, _nrt=False)
def friction_torque(f, w):
    """τ_f(w) = (F_c + (F_s − F_c) exp(−(w/v_s)²)) tanh(w/ε) + F_v w, f = [F_c, F_s, v_s, F_v, ε] (THEORY §12b)."""
    x = w / f[2]
    return (f[0] + (f[1] - f[0]) * np.exp(-x * x)) * np.tanh(w / f[4]) + f[3] * w


@njit(cache=True, _nrt=False)
def actuator_at(tc, t0, wb, r, t):
    """τ_a(t) from τ_a(0) = t0 with τ_cmd = tc held: τ̇_a = sat_r(ω_b (τ_cmd − τ_a)) in closed form
    (THEORY §12b): a ramp at ±r while |ω_b e| > r, then e decays as exp(−ω_b t). ω_b ≤ 0: no lag (a pure
    rate limit ramps to τ_cmd); r ≤ 0: no limit; neither: τ_cmd itself."""
    e0 = tc - t0
    if wb > 0.0:
        if r > 0.0 and abs(wb * e0) > r:
            sg = 1.0 if e0 > 0.0 else -1.0
            t1 = (abs(e0) - r / wb) / r
            if t <= t1:
                return t0 + sg * r * t
            return tc - sg * (r / wb) * np.exp(-wb * (t - t1))
        return tc - e0 * np.exp(-wb * t)
    if r > 0.0:
        if abs(e0) <= r * t:
            return tc
        return t0 + (r * t if e0 > 0.0 else -r * t)
    return tc


@njit(cache=True, _nrt=False)
def saturate(a, tmax):
    """sat(a) = min(τ_max, max(−τ_max, a)): the delivered torque within the actuator's limit (THEORY §12b);
    τ_max = inf returns a itself, bit for bit."""
    return min(tmax, max(-tmax, a))


@njit(cache=True, _nrt=False)
def delivered_at(tc, t0, wb, r, tmax, t):
    """τ_a(t) = sat(lag and rate limit from τ_a(0) = t0 ∈ [−τ_max, τ_max] toward τ_cmd = tc) (THEORY §12b): the
    lagged torque moves monotonically toward τ_cmd, so clipping it is the solution of the lag with τ_a kept
    within ±τ_max (it reaches the bound and stays there while the command lies beyond it)."""
    return saturate(actuator_at(tc, t0, wb, r, t), tmax)


@njit(cache=True, _nrt=False)
def feature_stage(feat, s, c_, qs, vs, tau_w, w):
    """RK stage s (at c_ = c_s h into the step) of the plant's joints: W's tau_link ← the torques the links
    see, and the motor state's slope kx[s] (THEORY §12b). ``tau_w``: this stage's link-side inputs (the
    disturbance, plus the delivered torque at a rigid joint); W's act_st[w]: the delivered torques.

    Rigid joint: τ_link = τ_w − τ_f(q̇). Flexible: τ_j = K(θ − q) + D(θ̇ − q̇), τ_link = τ_w + τ_j and
    B θ̈ = τ_a − τ_f(θ̇) − τ_j."""
    flex_of, K, D, B, fric, iflags = feat[0][0], feat[0][1], feat[0][2], feat[0][3], feat[0][4], feat[0][5]
    W = feat[1]
    x, xs, kx, tau_link, act_st = W[0], W[1], W[2], W[3], W[4]
    nf = K.shape[0]
    has_fric = iflags[1] != 0
    for k in range(2 * nf):
        xs[k] = x[k] if s == 0 else x[k] + c_ * kx[s - 1, k]
    for j in range(tau_link.shape[0]):
        i = flex_of[j]
        if i < 0:
            t = tau_w[j]
            if has_fric:
                t -= friction_torque(fric[j], vs[6 + j])
            tau_link[j] = t
        else:
            th = xs[i]
            om = xs[nf + i]
            tj = K[i] * (th - qs[7 + j]) + D[i] * (om - vs[6 + j])
            tau_link[j] = tau_w[j] + tj
            tm = act_st[w, j] - tj
            if has_fric:
                tm -= friction_torque(fric[j], om)
            kx[s, i] = om
            kx[s, nf + i] = tm / B[i]


@njit(cache=True, _nrt=False)
def feature_finish(feat, h):
    """x ← x + h/6 (k0 + 2 k1 + 2 k2 + k3): the motor state's RK4 update (the tableau of the joints)."""
    W = feat[1]
    x, kx = W[0], W[2]
    for k in range(x.shape[0]):
        x[k] = x[k] + h / 6.0 * (kx[0, k] + 2.0 * kx[1, k] + 2.0 * kx[2, k] + kx[3, k])


@njit(cache=True, _nrt=False)
def feature_substep_inputs(feat, i, h, taud_i, tau_st):
    """Substep i's stage inputs: act_st[w] ← τ_a at the stage times (i + 0, ½, 1) h into the sample (the
    actuator's closed form, exact, saturated), tau_st[w] ← the link-side inputs (τ_d, plus τ_a at a rigid
    joint)."""
    flex_of, act, tsat = feat[0][0], feat[0][6], feat[0][7]
    W = feat[1]
    act_st, ta, tcmd = W[4], W[5], W[6]
    wb, r = act[0], act[1]
    coef = (0.0, 0.5, 1.0)
    for w in range(3):
        t = (i + coef[w]) * h
        for j in range(ta.shape[0]):
            a = delivered_at(tcmd[j], ta[j], wb, r, tsat[j], t)
            act_st[w, j] = a
            if flex_of[j] < 0:
                tau_st[w, j] = a + taud_i[w, j]
            else:
                tau_st[w, j] = taud_i[w, j]


@njit(cache=True, _nrt=False)
def feature_command(feat, k, tau):
    """The command of sample k into W's tcmd: τ computed at k − d_c (zero before the first, THEORY §12b)."""
    d_c = feat[0][5][5]
    W = feat[1]
    tcmd, ring = W[6], W[7]
    L = ring.shape[0]
    for j in range(tau.shape[0]):
        ring[k % L, j] = tau[j]
    for j in range(tau.shape[0]):
        tcmd[j] = ring[(k - d_c) % L, j] if k >= d_c else 0.0


@njit(cache=True, _nrt=False)
def feature_log(feat, row):
    """Row ``row`` of the motor log ← x, of the delivered-torque log ← τ_a just after t_k (the command's
    value itself without a lag, saturated; with one, the state: τ_a is continuous)."""
    act, tsat = feat[0][6], feat[0][7]
    W = feat[1]
    x, ta, tcmd, L_x, L_del = W[0], W[5], W[6], W[13], W[14]
    for k in range(x.shape[0]):
        L_x[row, k] = x[k]
    for j in range(ta.shape[0]):
        L_del[row, j] = ta[j] if act[0] > 0.0 else delivered_at(tcmd[j], ta[j], 0.0, act[1], tsat[j], 0.0)


@njit(cache=True, _nrt=False)
def feature_end_sample(feat, Ts):
    """τ_a at the sample's end, from its start and the command held (the closed form at T_s, saturated).
    Returns False if the motor state is not finite."""
    act, tsat = feat[0][6], feat[0][7]
    W = feat[1]
    x, ta, tcmd = W[0], W[5], W[6]
    for j in range(ta.shape[0]):
        ta[j] = delivered_at(tcmd[j], ta[j], act[0], act[1], tsat[j], Ts)
    for k in range(x.shape[0]):
        if not np.isfinite(x[k]):
            return False
    return True


__all__ = ["friction_torque", "actuator_at", "saturate", "delivered_at", "feature_stage", "feature_finish",
           "feature_substep_inputs", "feature_command", "feature_log", "feature_end_sample"]
