"""What the base's reaction wheels mean to the arm's sizing (THEORY §12c, "The arm's lumped D") and what a run
asked of them.

:func:`wheel_wrench` is the wrench F_w = [0; n_w] the wheels put on the declared (locked-wheel) model;
:func:`wheel_wrench_along` evaluates it along a logged run (the sizing's nominal run, which has the wheels and the
base controller), so that :func:`ffsm.sim.sizing._bounds` adds its share SΠA_b F_w to the lumped D the gains are
sized for. :func:`wheel_needs` says per wheel the momentum and speed a run asked against J_i φ̇_max,i (what
:mod:`ffsm.sim.wheel_capacity` checks before a run).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


def wheel_wrench(wheels, omega, domega, dphi, tau_w) -> np.ndarray:
    """F_w = [0; n_w] (THEORY §12c, "Seen from the base and the arm"), rows over time (…, 6):
    n_w = −A(τ_w − Cφ̇) + A J Aᵀ ω̇_b − ω_b × A J φ̇, with ω_b, ω̇_b the base's angular rate and acceleration (base
    frame), φ̇ the wheels' spin relative to the base, τ_w their motor torques."""
    A, J, C = wheels.A, np.asarray(wheels.inertia, float), np.asarray(wheels.friction, float)
    omega, domega = np.atleast_2d(omega), np.atleast_2d(domega)
    dphi, tau_w = np.atleast_2d(dphi), np.atleast_2d(tau_w)
    h_w = (dphi * J) @ A.T
    n_w = -(tau_w - dphi * C) @ A.T + ((domega @ A) * J) @ A.T - np.cross(omega, h_w)
    out = np.zeros((n_w.shape[0], 6))
    out[:, 3:] = n_w
    return out


def wheel_wrench_along(ds, wheels, cut: float | None = None) -> np.ndarray:
    """F_w at every logged row of run ``ds`` (which logged ``wheel_speed`` and ``wheel_torque``), ω̇_b by central
    differences of the logged base rate (one-sided at the ends); ``cut``: the time of a capture's impact, where ω_b
    jumps — the differences stay on either side of it (an impulse is no finite wrench, THEORY §12a)."""
    t = ds.time.values
    omega = ds.v.values[:, 3:6]
    domega = np.zeros_like(omega)
    edges = [0, len(t)] if cut is None else [0, int(np.searchsorted(t, cut - 1e-12)), len(t)]
    for a, b in zip(edges[:-1], edges[1:], strict=False):
        if b - a > 1:
            domega[a:b] = np.gradient(omega[a:b], t[a:b], axis=0)
    return wheel_wrench(wheels, omega, domega, ds.wheel_speed.values, ds.wheel_torque.values)


def thrust_wrench_along(ds, com) -> np.ndarray:
    """F_b = [f; n + c_0 × f] at every logged row of run ``ds`` (which logged ``thrust``, W = [f; n] in the base
    frame with f through the base body's CoM c_0): the thrusters' generalized force on the base (THEORY §12d)."""
    from .thruster_kernels import thrust_at_origin

    return np.array([thrust_at_origin(com, w) for w in ds.thrust.values]).reshape(-1, 6)


def envelope(F: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """|F| component by component, the largest over the rows between the neighbours of each row of ``rows``
    (the bound's samples): what the wrench reached between two samples the sizing looks at."""
    out = np.zeros((len(rows), F.shape[1]))
    a = np.abs(F)
    for k in range(len(rows)):
        lo = rows[k - 1] if k > 0 else 0
        hi = rows[k + 1] if k + 1 < len(rows) else len(F) - 1
        out[k] = a[lo:hi + 1].max(axis=0)
    return out


@dataclass
class WheelNeed:
    """One wheel's momentum along a run against its capacity (THEORY §12c, "The wheels' capacity")."""

    wheel: int  # 1-based
    needed: float  # N m s, the largest |J_i φ̇_i| the run asked
    speed: float  # rad/s, the largest |φ̇_i|
    available: float  # N m s, J_i φ̇_max,i (inf: no speed limit)
    speed_max: float
    inertia: float
    torque_max: float
    torque_time: float  # s of the run with the wheel at its torque limit

    @property
    def saturates(self) -> bool:
        return self.speed > self.speed_max


def wheel_needs(ds, wheels) -> list[WheelNeed]:
    """Per wheel: the momentum and speed run ``ds`` asked of it, its capacity J_i φ̇_max,i, and how long it sat at
    its torque limit."""
    w = np.abs(ds.wheel_speed.values)
    tw = np.abs(ds.wheel_torque.values)
    dt = float(ds.time.values[1] - ds.time.values[0]) if ds.sizes["time"] > 1 else 0.0
    out = []
    for i in range(wheels.n):
        J, wmax, tmax = float(wheels.inertia[i]), float(wheels.speed_max[i]), float(wheels.torque_max[i])
        peak = float(w[:, i].max()) if len(w) else 0.0
        at = int(np.sum(tw[:, i] >= tmax * (1.0 - 1e-12))) if math.isfinite(tmax) else 0
        out.append(WheelNeed(i + 1, J * peak, peak, J * wmax, wmax, J, tmax, at * dt))
    return out




__all__ = ["wheel_wrench", "wheel_wrench_along", "envelope", "WheelNeed", "wheel_needs"]
