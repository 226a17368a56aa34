"""Baselines for comparison (THEORY §11; not in the paper, standard).

- GJM computed torque: τ = (SΠÂ_t)⁺(−K_d ė − K_p e − S(Πâ_t + Π̇V_t − ẇ_d)).
- Task-space SMC without a funnel: s_c = ė + Λ_c e, τ = B_e⁺(−f_e − Λ_c ė − K s_c − η sgn s_c).
- Super-twisting SMC (Moreno & Osorio 2012) on the prescribed-performance surface s,
  without the observer: τ = Ĝ⁺(−F̂ − K s − k_1|s|^½ sgn s − w), ẇ = k_2 sgn s.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .base import Controller, FunnelController, Gain
from .kernels import switch

KIND_GJM, KIND_TASK_SMC, KIND_SUPER_TWISTING = 3, 4, 5


@njit(cache=True, _nrt=False)
def gjm_step_into(params, e, ed, fe, m, u):
    """u ← −K_d ė − K_p e − f_e."""
    Kp = params[0:m]
    Kd = params[m:2 * m]
    for k in range(m):
        u[k] = -Kd[k] * ed[k] - Kp[k] * e[k] - fe[k]


@njit(cache=True, _nrt=False)
def task_smc_step_into(params, e, ed, fe, m, u):
    """u ← −f_e − Λ_c ė − K s_c − η sgn(s_c), s_c = ė + Λ_c e."""
    lc = params[0:m]
    K = params[m:2 * m]
    eta = params[2 * m:3 * m]
    phi = params[3 * m:4 * m]
    for k in range(m):
        sc = ed[k] + lc[k] * e[k]
        u[k] = -fe[k] - lc[k] * ed[k] - K[k] * sc - eta[k] * switch(sc, phi[k])


@njit(cache=True, _nrt=False)
def super_twisting_step_into(params, state, Ts, s, F, m, u):
    """u ← −F̂ − K s − k_1|s|^½ sgn s − w, and w one sample forward."""
    K = params[0:m]
    k1 = params[m:2 * m]
    k2 = params[2 * m:3 * m]
    w = state[1:1 + m]
    for k in range(m):
        sg = 1.0 if s[k] > 0 else (-1.0 if s[k] < 0 else 0.0)
        u[k] = -F[k] - K[k] * s[k] - k1[k] * np.sqrt(abs(s[k])) * sg - w[k]
        w[k] += Ts * k2[k] * sg


class GJMComputedTorque(Controller):
    """Computed torque through the generalized Jacobian (§11): PD on e, no funnel in the law."""

    kind = KIND_GJM
    gains = (Gain("Kp", 400.0), Gain("Kd", 40.0))


class TaskSMC(Controller):
    """Conventional task-space sliding mode on s_c = ė + Λ_c e, no funnel in the law (§11)."""

    kind = KIND_TASK_SMC
    gains = (Gain("lam_task", 10.0), Gain("K", 10.0), Gain("eta", 0.5), Gain("phi", 0.0, allow_zero=True))


class SuperTwisting(FunnelController):
    """Super-twisting sliding mode on the prescribed-performance surface, no observer (§11)."""

    kind = KIND_SUPER_TWISTING
    gains = (Gain("K", 30.0), Gain("k1", 30.0), Gain("k2", 500.0))
    state_size_per_component = 1
