"""Controller 1: robust prescribed-performance sliding mode, PP-SMC (THEORY §9).

τ = Ĝ⁺(−F̂ − K s − η ⊙ sgn(s)), with η_k > D̄_k, the known bound of the lumped
disturbance. The optional boundary layer replaces sgn(s) by sat(s/φ) (φ > 0).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .base import FunnelController, Gain
from .kernels import switch

KIND = 1


@njit(cache=True, _nrt=False)
def step_into(params, state, Ts, s, F, m, u):
    """u ← −F̂ − K s − η ⊙ sgn(s) (or sat(s/φ)); τ = Ĝ⁺ u is solved by the caller."""
    K = params[0:m]
    eta = params[m:2 * m]
    phi = params[2 * m:3 * m]
    for k in range(m):
        u[k] = -F[k] - K[k] * s[k] - eta[k] * switch(s[k], phi[k])


@njit(cache=True)
def step(params, state, Ts, s, F, m):
    """u = −F̂ − K s − η ⊙ sgn(s) (or sat(s/φ)); τ = Ĝ⁺ u is solved by the caller."""
    u = np.empty(m)
    step_into(params, state, Ts, s, F, m, u)
    return u


class PPSMC(FunnelController):
    """Robust prescribed-performance sliding-mode control (THEORY §9).

    Gains (scalars broadcast to the task's m components): ``lam`` (Λ of the
    surface s = ε̇ + Λε), ``K``, ``eta`` (switching gain, > sup|D|), ``phi``
    (boundary layer width; 0 = the pure sign function, the default).
    """

    kind = KIND
    gains = (Gain("K", 30.0), Gain("eta", 300.0), Gain("phi", 0.0, allow_zero=True))
