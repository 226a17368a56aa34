"""Controller 2: prescribed performance with an adaptive-gain super-twisting observer (THEORY §10).

Observer on s (Levant's super-twisting; adaptive gains of Shtessel, Taleb & Plestan 2012):
  ż = F̂ + Ĝτ + D̂,  σ = s − z,  D̂ = α|σ|^½ sgn σ + ζ,  ζ̇ = β sgn σ,
  α̇ = ω √(γ/2) sgn(|σ| − μ) if α > α_min else η_α,  β = 2 ε α.
Control: τ = Ĝ⁺(−F̂ − K s − D̂), continuous. z(0) = s(0), ζ(0) = 0, α(0) = α_0.
Discretized with the sample period T_s (explicit Euler, the controller runs at T_s).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .base import FunnelController, Gain

KIND = 2


@njit(cache=True, _nrt=False)
def observe_into(params, state, s, m, Dhat):
    """D̂ at this sample, into Dhat; initializes the observer on the first call (state[0] = 0)."""
    z = state[1:1 + m]
    zeta = state[1 + m:1 + 2 * m]
    alpha = state[1 + 2 * m:1 + 3 * m]
    if state[0] == 0.0:
        for k in range(m):
            z[k] = s[k]
            zeta[k] = 0.0
            alpha[k] = params[m + k]  # α_0
        state[0] = 1.0
    for k in range(m):
        sig = s[k] - z[k]
        sg = 1.0 if sig > 0 else (-1.0 if sig < 0 else 0.0)
        Dhat[k] = alpha[k] * np.sqrt(abs(sig)) * sg + zeta[k]


@njit(cache=True, _nrt=False)
def advance(params, state, Ts, s, sdot_hat, Dhat, m):
    """z, ζ, α one sample forward, with the applied torque's F̂ + Ĝτ."""
    alpha_min = params[2 * m:3 * m]
    omega = params[3 * m:4 * m]
    gamma = params[4 * m:5 * m]
    mu = params[5 * m:6 * m]
    epsb = params[6 * m:7 * m]
    eta_a = params[7 * m:8 * m]
    z = state[1:1 + m]
    zeta = state[1 + m:1 + 2 * m]
    alpha = state[1 + 2 * m:1 + 3 * m]
    for k in range(m):
        sig = s[k] - z[k]
        sg = 1.0 if sig > 0 else (-1.0 if sig < 0 else 0.0)
        beta = 2.0 * epsb[k] * alpha[k]
        z[k] += Ts * (sdot_hat[k] + Dhat[k])
        zeta[k] += Ts * beta * sg
        if alpha[k] > alpha_min[k]:
            da = omega[k] * np.sqrt(gamma[k] / 2.0) * (1.0 if abs(sig) > mu[k] else -1.0)
        else:
            da = eta_a[k]
        alpha[k] = max(alpha[k] + Ts * da, alpha_min[k] * 0.5)


@njit(cache=True, _nrt=False)
def step_into(params, state, Ts, s, F, m, u, Dhat):
    """u ← −F̂ − K s − D̂, with D̂ into Dhat."""
    K = params[0:m]
    observe_into(params, state, s, m, Dhat)
    for k in range(m):
        u[k] = -F[k] - K[k] * s[k] - Dhat[k]


@njit(cache=True)
def step(params, state, Ts, s, F, m):
    """u = −F̂ − K s − D̂."""
    u = np.empty(m)
    Dhat = np.empty(m)
    step_into(params, state, Ts, s, F, m, u, Dhat)
    return u, Dhat


class PPASTDO(FunnelController):
    """Prescribed-performance control with the adaptive-gain super-twisting observer (THEORY §10).

    Gains: ``lam``, ``K`` as PP-SMC; observer ``alpha0``, ``alpha_min``, ``omega``,
    ``gamma``, ``mu`` (the σ-neighbourhood where α stops growing), ``eps_beta``
    (β = 2 ε α), ``eta_alpha`` (α's growth rate below α_min).
    """

    kind = KIND
    has_observer = True
    gains = (
        Gain("K", 30.0), Gain("alpha0", 5.0), Gain("alpha_min", 0.5), Gain("omega", 400.0),
        Gain("gamma", 2.0), Gain("mu", 0.02), Gain("eps_beta", 1.0), Gain("eta_alpha", 50.0),
    )
    state_size_per_component = 3
