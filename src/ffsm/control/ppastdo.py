"""Controller 2: prescribed performance with an adaptive-gain super-twisting observer (THEORY §10).

Observer on s (Levant's super-twisting; adaptive gains of Shtessel, Taleb & Plestan 2012):
  ż = F̂ + Ĝτ + D̂,  σ = s − z,  D̂ = α|σ|^½ sgn σ + ζ,  ζ̇ = β sgn σ,
  α̇ = ω √(γ/2) sgn(|σ| − μ) if α > α_min else η_α,  β = 2 ε α.
Control: τ = Ĝ⁺(−F̂ − K s − D̂), continuous. z(0) = s(0), ζ(0) = 0, α(0) = α_0.

Two discretizations with the sample period T_s (THEORY §10b):
- ``"implicit"`` (the default): the super-twisting terms at the new sample, solved exactly
  with the set-valued sign (implicit Euler, after Brogliato, Polyakov & Efimov 2020). It
  cannot overshoot σ = 0, so high gains do not chatter at a slow T_s; in its sliding phase
  D̂_k equals the lumped disturbance of the previous interval.
- ``"explicit"``: explicit Euler of the continuous law, the original form. Its correction
  T_s α|σ|^½ overshoots when |σ| < (α T_s)², which bounds the gains usable at a given T_s.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..errors import ControlError
from .base import FunnelController, Gain

KIND = 2
DELAY_SAMPLES_MAX = 2**10  # the longest delay the controller predicts over (its ring of commands): the plant's
#: ζ of the rotor–link mode the composite term damps (THEORY §10d, "The drives")
COMPOSITE_DAMPING = 0.7


@njit(cache=True, inline="always")
def _sign(x):
    return 1.0 if x > 0 else (-1.0 if x < 0 else 0.0)


@njit(cache=True, inline="always")
def implicit_correction(w, a, b):
    """(σ̃, v) solving σ̃ + (a|σ̃|^½ + b) v = w, v ∈ Sgn(σ̃) (set-valued: v ∈ [−1, 1] at σ̃ = 0).

    The implicit super-twisting step (THEORY §10b) with a = T_s α, b = T_s² β: |w| ≤ b gives
    σ̃ = 0 and v = w/b; otherwise √|σ̃| is the positive root of y² + a y + b − |w| = 0.
    """
    if abs(w) <= b:
        return 0.0, (w / b if b > 0.0 else 0.0)
    y = 0.5 * (-a + np.sqrt(a * a + 4.0 * (abs(w) - b)))
    v = _sign(w)
    return v * y * y, v


@njit(cache=True, _nrt=False)
def observe_into(params, state, s, m, Dhat, Ts):
    """D̂ at this sample, into Dhat; initializes the observer on the first call (state[0] = 0).

    Explicit: D̂ = α|σ|^½ sgn σ + ζ with σ = s − z. Implicit: z holds the prediction
    z_{k−1} + T_s(ŝ̇_{k−1} + ζ_{k−1}); with w = s_k − z, σ̃ and ζ_k = ζ + T_s β v are solved at
    the new sample, z ← s_k − σ̃, and D̂ = ζ_k + α|σ̃|^½ sgn σ̃.
    """
    z = state[1:1 + m]
    zeta = state[1 + m:1 + 2 * m]
    alpha = state[1 + 2 * m:1 + 3 * m]
    sig_t = state[1 + 3 * m:1 + 4 * m]
    epsb = params[6 * m:7 * m]
    implicit = params[8 * m] != 0.0
    if state[0] == 0.0:
        for k in range(m):
            z[k] = s[k]
            zeta[k] = 0.0
            alpha[k] = params[m + k]  # α_0
            sig_t[k] = 0.0
        state[0] = 1.0
    for k in range(m):
        if implicit:
            beta = 2.0 * epsb[k] * alpha[k]
            st, v = implicit_correction(s[k] - z[k], Ts * alpha[k], Ts * Ts * beta)
            zeta[k] += Ts * beta * v
            z[k] = s[k] - st
            sig_t[k] = st
            Dhat[k] = alpha[k] * np.sqrt(abs(st)) * _sign(st) + zeta[k]
        else:
            sig = s[k] - z[k]
            Dhat[k] = alpha[k] * np.sqrt(abs(sig)) * _sign(sig) + zeta[k]


@njit(cache=True, _nrt=False)
def advance(params, state, Ts, s, sdot_hat, Dhat, m):
    """z, ζ, α one sample forward, with the applied torque's F̂ + Ĝτ."""
    alpha_min = params[2 * m:3 * m]
    omega = params[3 * m:4 * m]
    gamma = params[4 * m:5 * m]
    mu = params[5 * m:6 * m]
    epsb = params[6 * m:7 * m]
    eta_a = params[7 * m:8 * m]
    implicit = params[8 * m] != 0.0
    z = state[1:1 + m]
    zeta = state[1 + m:1 + 2 * m]
    alpha = state[1 + 2 * m:1 + 3 * m]
    sig_t = state[1 + 3 * m:1 + 4 * m]
    for k in range(m):
        if implicit:
            sig = sig_t[k]
            z[k] += Ts * (sdot_hat[k] + zeta[k])  # the prediction the next sample corrects
        else:
            sig = s[k] - z[k]
            beta = 2.0 * epsb[k] * alpha[k]
            z[k] += Ts * (sdot_hat[k] + Dhat[k])
            zeta[k] += Ts * beta * _sign(sig)
        if alpha[k] > alpha_min[k]:
            da = omega[k] * np.sqrt(gamma[k] / 2.0) * (1.0 if abs(sig) > mu[k] else -1.0)
        else:
            da = eta_a[k]
        alpha[k] = max(alpha[k] + Ts * da, alpha_min[k] * 0.5)


@njit(cache=True, inline="always")
def composite_gain(B, K, D, mjj):
    """k_f of the composite term at one joint (THEORY §10d, "The drives"): the two-inertia mode of the rotor B̂ and
    the link M = M̂*_jj − B̂ (``mjj``: the diagonal of the model's generalized inertia, which holds the armature B̂),
    μ = (1/B̂ + 1/M)⁻¹, damped to ζ = COMPOSITE_DAMPING: k_f = (B̂/μ) max(0, 2ζ√(K̂μ) − D̂); 0 where the drive is
    not known (K̂ = 0 or B̂ = 0) or the model's link inertia is not positive."""
    link = mjj - B
    if not (K > 0.0 and B > 0.0 and link > 0.0):
        return 0.0
    mu = 1.0 / (1.0 / B + 1.0 / link)
    return (B / mu) * max(0.0, 2.0 * COMPOSITE_DAMPING * np.sqrt(K * mu) - D)


@njit(cache=True, _nrt=False)
def composite_into(params, m, n, Lm, v, motor_rate, tau):
    """τ ← τ − k_f ⊙ (θ̇ − Θ̇): the composite (singular-perturbation) term on the deflection rate, θ̇ the motor-side
    rates read, Θ̇ = v[6:] the link-side ones, k_f (:func:`composite_gain`) from the drive it knows and M̂*_jj =
    Σ_c Lm[j, c]² (Lm = chol(M̂*), lower triangle, THEORY §5) at this sample (THEORY §10d, "The drives")."""
    o = 8 * m + 3
    for j in range(n):
        if params[o + n + j] > 0.0:
            mjj = 0.0
            for c in range(j + 1):
                mjj += Lm[j, c] * Lm[j, c]
            kf = composite_gain(params[o + j], params[o + n + j], params[o + 2 * n + j], mjj)
            tau[j] -= kf * (motor_rate[j] - v[6 + j])


@njit(cache=True, _nrt=False)
def law_into(params, s, F, Dhat, m, u):
    """u ← −F̂ − K s − D̂ (THEORY §10)."""
    K = params[0:m]
    for k in range(m):
        u[k] = -F[k] - K[k] * s[k] - Dhat[k]


@njit(cache=True, _nrt=False)
def step_into(params, state, Ts, s, F, m, u, Dhat):
    """u ← −F̂ − K s − D̂, with D̂ into Dhat."""
    observe_into(params, state, s, m, Dhat, Ts)
    law_into(params, s, F, Dhat, m, u)


@njit(cache=True)
def step(params, state, Ts, s, F, m):
    """u = −F̂ − K s − D̂."""
    u = np.empty(m)
    Dhat = np.empty(m)
    step_into(params, state, Ts, s, F, m, u, Dhat)
    return u, Dhat


def _per_joint(model, name: str, x) -> np.ndarray:
    """A drive's value over the joints (n, ≥ 0, finite; None: zeros), or one line naming it."""
    n = model.n
    if x is None:
        return np.zeros(n)
    try:
        a = np.asarray(x, float) if not isinstance(x, bool) else np.array([np.nan])
    except (TypeError, ValueError):
        a = np.array([np.nan])
    a = np.full(n, float(a)) if a.ndim == 0 else a
    if a.shape != (n,) or not np.all(np.isfinite(a)) or np.any(a < 0):
        raise ControlError(f"PPASTDO: {name} {x!r}, expected one number ≥ 0 or {n} (one per joint: "
                           f"{model.joint_names})")
    return a.copy()


class PPASTDO(FunnelController):
    """Prescribed-performance control with the adaptive-gain super-twisting observer (THEORY §10).

    Gains: ``lam``, ``K`` as PP-SMC; observer ``alpha0``, ``alpha_min``, ``omega``,
    ``gamma``, ``mu`` (the σ-neighbourhood where α stops growing), ``eps_beta``
    (β = 2 ε α), ``eta_alpha`` (α's growth rate below α_min). ``discretization``:
    ``"implicit"`` (default) or ``"explicit"`` (THEORY §10b). ``actuator_bandwidth`` (Hz): the plant's
    first-order actuator lag as the controller knows it; the observer then predicts with the torque that
    lag delivers over each sample instead of the command, and the command leads the law's torque by the lag's
    inverse (THEORY §10d). None: neither.
    ``delay_samples``: the loop's delay as the controller knows it, in samples (the sensors' delay and the
    computation's, THEORY §10d): the observer predicts the measured s with the command that moved it, and
    the law acts on s predicted over the delay. 0: none.
    ``rotor_inertia`` (n, kg·m² at the link side; None: none): the drives' rotors B̂ it knows, an armature on its
    model's joint diagonal (the slow model of a flexible-joint arm, THEORY §10d "The drives"). ``drive_stiffness``
    K̂ and ``drive_damping`` D̂ (n; 0 or None: not known): with the motor-side rates measured
    (``Measurement.motor_rate``) the composite term τ_f = −k_f (θ̇ − Θ̇) damps the rotor–link deflection of each joint
    whose K̂ and B̂ it knows. Not on a model with mimic joints.
    """

    kind = KIND
    has_observer = True
    gains = (
        Gain("K", 30.0), Gain("alpha0", 5.0), Gain("alpha_min", 0.5), Gain("omega", 400.0),
        Gain("gamma", 2.0), Gain("mu", 0.02), Gain("eps_beta", 1.0), Gain("eta_alpha", 50.0),
    )
    state_size_per_component = 4
    DISCRETIZATIONS = ("implicit", "explicit")

    def __init__(self, model, task, funnel, *, discretization: str = "implicit", actuator_bandwidth=None,
                 delay_samples: int = 0, rotor_inertia=None, drive_stiffness=None, drive_damping=None, **kw):
        if discretization not in self.DISCRETIZATIONS:
            raise ControlError(f"PPASTDO: discretization {discretization!r}, expected one of "
                               f"{', '.join(self.DISCRETIZATIONS)}")
        if actuator_bandwidth is not None and not (isinstance(actuator_bandwidth, (int, float))
                                                   and math.isfinite(actuator_bandwidth) and actuator_bandwidth > 0):
            raise ControlError(f"PPASTDO: actuator_bandwidth {actuator_bandwidth!r}, expected a bandwidth > 0 Hz")
        if isinstance(delay_samples, bool) or not isinstance(delay_samples, (int, np.integer)) \
                or not 0 <= delay_samples <= DELAY_SAMPLES_MAX:
            raise ControlError(f"PPASTDO: delay_samples {delay_samples!r}, expected a whole number of samples in "
                               f"[0, {DELAY_SAMPLES_MAX}]")
        drives = {k: _per_joint(model, k, x) for k, x in (("rotor_inertia", rotor_inertia),
                                                          ("drive_stiffness", drive_stiffness),
                                                          ("drive_damping", drive_damping))}
        if model.arrays.mimic is not None and any(np.any(x > 0) for x in drives.values()):
            raise ControlError("PPASTDO: rotor_inertia, drive_stiffness, drive_damping: a model with mimic joints "
                               "holds no armature (not supported yet)")
        lone = np.flatnonzero((drives["drive_stiffness"] > 0) & (drives["rotor_inertia"] == 0))
        if lone.size:
            raise ControlError(f"PPASTDO: drive_stiffness at joint {model.joint_names[lone[0]]!r} without its "
                               "rotor_inertia: the composite term's gain needs both (THEORY §10d)")
        super().__init__(model, task, funnel, **kw)
        self.discretization = discretization
        self.delay_samples = int(delay_samples)
        self.actuator_bandwidth = None if actuator_bandwidth is None else float(actuator_bandwidth)
        wb = 0.0 if actuator_bandwidth is None else 2.0 * math.pi * float(actuator_bandwidth)
        # [gains (8m), implicit, ω_b of the actuator it knows (0: none), the delay it knows in samples (THEORY §10d)]
        # … then the drives it knows (THEORY §10d, "The drives"): B̂ (n), K̂ (n), D̂ (n), zeros where not known
        self.rotor_inertia, self.drive_stiffness, self.drive_damping = (
            drives["rotor_inertia"], drives["drive_stiffness"], drives["drive_damping"])
        self.params = np.concatenate([self.params, [1.0 if discretization == "implicit" else 0.0, wb,
                                                    float(self.delay_samples)],
                                      self.rotor_inertia, self.drive_stiffness, self.drive_damping])
        # after the observer's state, with ω_b: the modelled delivered torque τ̂_a (n), the law's last torque (n)
        # and the flag that it was issued (1, for the command's lead); then the last d commands (d × n, newest first)
        extra = (2 * model.n + 1 if wb > 0.0 else 0) + self.delay_samples * model.n
        if extra:
            self.state = np.zeros(self.state.size + extra)
