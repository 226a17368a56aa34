"""Prescribed performance: performance functions and the modified error transformation (THEORY §7).

ρ_k(t) = (ρ_k0 − ρ_k∞) e^{−l_k t} + ρ_k∞. With z = e/ρ and the sign of e_k(0):
  e(0) ≥ 0:  −δρ < e < ρ,  ε = T(z) = ½ ln((δ + z) / (δ(1 − z)));
  e(0) < 0:  −ρ < e < δρ,  ε = T(z) = ½ ln(δ(1 + z) / (δ − z)).
T(0) = 0 in both cases (the *modified* transformation), so ε → 0 means e → 0.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ..errors import ControlError


@njit(cache=True, _nrt=False)
def performance_into(rho0, rho_inf, l, t, rho, rhod, rhodd):
    """(ρ, ρ̇, ρ̈) at time t into the given arrays."""
    for k in range(rho0.shape[0]):
        d = (rho0[k] - rho_inf[k]) * np.exp(-l[k] * t)
        rho[k] = d + rho_inf[k]
        rhod[k] = -l[k] * d
        rhodd[k] = l[k] * l[k] * d


@njit(cache=True)
def performance(rho0, rho_inf, l, t):
    """(ρ, ρ̇, ρ̈) at time t for arrays of parameters (scalar loops: no array temporaries)."""
    m = rho0.shape[0]
    rho = np.empty(m)
    rhod = np.empty(m)
    rhodd = np.empty(m)
    performance_into(rho0, rho_inf, l, t, rho, rhod, rhodd)
    return rho, rhod, rhodd


@njit(cache=True, inline="always")
def _limits1(d, sgn):
    """(z_lo, z_hi) of one component."""
    if sgn > 0:
        return -d, 1.0
    return -1.0, d


@njit(cache=True)
def limits(delta, sign):
    """(z_lo, z_hi): (−δ, 1) where e(0) ≥ 0 (sign = +1), (−1, δ) otherwise."""
    m = delta.shape[0]
    lo = np.empty(m)
    hi = np.empty(m)
    for k in range(m):
        lo[k], hi[k] = _limits1(delta[k], sign[k])
    return lo, hi


@njit(cache=True, _nrt=False)
def transform_into(z, delta, sign, eps, d1, d2):
    """(ε, T'(z), T''(z)) elementwise into the given arrays; z inside its limits."""
    for k in range(z.shape[0]):
        d, x = delta[k], z[k]
        if sign[k] > 0:
            eps[k] = 0.5 * np.log((d + x) / (d * (1.0 - x)))
            d1[k] = 0.5 * (1.0 / (d + x) + 1.0 / (1.0 - x))
            d2[k] = 0.5 * (-1.0 / (d + x) ** 2 + 1.0 / (1.0 - x) ** 2)
        else:
            eps[k] = 0.5 * np.log(d * (1.0 + x) / (d - x))
            d1[k] = 0.5 * (1.0 / (1.0 + x) + 1.0 / (d - x))
            d2[k] = 0.5 * (-1.0 / (1.0 + x) ** 2 + 1.0 / (d - x) ** 2)


@njit(cache=True)
def transform(z, delta, sign):
    """(ε, T'(z), T''(z)) elementwise; the caller guarantees z inside its limits."""
    m = z.shape[0]
    eps = np.empty(m)
    d1 = np.empty(m)
    d2 = np.empty(m)
    transform_into(z, delta, sign, eps, d1, d2)
    return eps, d1, d2


@njit(cache=True)
def inverse_transform(eps, delta, sign):
    """S(ε) = T⁻¹(ε): the normalized error z for a transformed error."""
    m = eps.shape[0]
    z = np.empty(m)
    for k in range(m):
        d = delta[k]
        x = np.exp(2.0 * eps[k])
        if sign[k] > 0:
            z[k] = d * (x - 1.0) / (1.0 + d * x)
        else:
            z[k] = d * (x - 1.0) / (d + x)
    return z


@njit(cache=True, _nrt=False)
def funnel_margin_into(e, rho, delta, sign, out):
    """out ← :func:`funnel_margin`; returns its minimum."""
    worst = np.inf
    for k in range(e.shape[0]):
        lo, hi = _limits1(delta[k], sign[k])
        z = e[k] / rho[k]
        out[k] = min(z - lo, hi - z)
        worst = min(worst, out[k])
    return worst


@njit(cache=True)
def funnel_margin(e, rho, delta, sign):
    """min(e − lower, upper − e)/ρ per component: > 0 inside the funnel, ≤ 0 on or outside it."""
    out = np.empty(e.shape[0])
    funnel_margin_into(e, rho, delta, sign, out)
    return out


class Funnel:
    """A prescribed-performance funnel, one (ρ0, ρ∞, l, δ) per task component (THEORY §7).

    Scalars broadcast to every component. ``Funnel(0.1, 0.005, 1.0, 0.2)`` is P2's.
    """

    def __init__(self, rho0, rho_inf, l, delta, m: int | None = None):
        arrs = [np.atleast_1d(np.asarray(x, dtype=float)) for x in (rho0, rho_inf, l, delta)]
        size = m or max(a.size for a in arrs)
        out = []
        for name, a in zip(("rho0", "rho_inf", "l", "delta"), arrs, strict=True):
            if a.size not in (1, size):
                what = "no value" if a.size == 0 else f"{a.size} values"
                expected = "1" if size == 1 else f"1 or {size} (one per component)"
                raise ControlError(f"funnel: {name} has {what}, expected {expected}")
            if not np.all(np.isfinite(a)):
                raise ControlError(f"funnel: {name} = {a.tolist()} is not finite")
            out.append(np.broadcast_to(a, (size,)).copy())
        self.rho0, self.rho_inf, self.l, self.delta = out
        for k in range(size):
            if not self.rho_inf[k] > 0:
                raise ControlError(f"funnel component {k}: rho_inf = {self.rho_inf[k]:g}, expected > 0")
            if not self.rho_inf[k] < self.rho0[k]:
                raise ControlError(f"funnel component {k}: rho_inf = {self.rho_inf[k]:g} ≥ rho0 = "
                                   f"{self.rho0[k]:g}, expected rho_inf < rho0")
            if not (0.0 < self.delta[k] <= 1.0):
                raise ControlError(f"funnel component {k}: delta = {self.delta[k]:g}, expected in (0, 1]")
            if not self.l[k] > 0:
                raise ControlError(f"funnel component {k}: l = {self.l[k]:g}, expected > 0")

    @property
    def m(self) -> int:
        return self.rho0.size

    def for_task(self, m: int) -> Funnel:
        """This funnel with its parameters broadcast to m components."""
        if self.m == m:
            return self
        if self.m != 1:
            raise ControlError(f"funnel: has {self.m} components, the task has {m}")
        return Funnel(self.rho0, self.rho_inf, self.l, self.delta, m=m)

    def rho(self, t) -> np.ndarray:
        """ρ(t), shape (len(t), m) for an array t or (m,) for a scalar."""
        t = np.asarray(t, dtype=float)
        r = (self.rho0 - self.rho_inf) * np.exp(-np.multiply.outer(t, self.l)) + self.rho_inf
        return r

    def sign(self, e0) -> np.ndarray:
        """+1 where e_k(0) ≥ 0, −1 otherwise: which side gets the overshoot bound δρ."""
        return np.where(np.asarray(e0, dtype=float) >= 0.0, 1.0, -1.0)

    def bounds(self, t, sign) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper) bounds on e at times t."""
        rho = self.rho(t)
        lo = np.where(sign > 0, -self.delta, -1.0) * rho
        hi = np.where(sign > 0, 1.0, self.delta) * rho
        return lo, hi

    def check_initial(self, e0, names=None) -> np.ndarray:
        """Refuse an initial error outside the funnel; return the sign vector."""
        e0 = np.asarray(e0, dtype=float)
        sign = self.sign(e0)
        lo, hi = self.bounds(0.0, sign)
        for k in range(self.m):
            if not (lo[k] < e0[k] < hi[k]):
                label = names[k] if names is not None else str(k)
                raise ControlError(
                    f"funnel component {label}: initial error e(0) = {e0[k]:.6g} is outside the funnel "
                    f"({lo[k]:.6g}, {hi[k]:.6g}); expected |e(0)| < rho0 = {self.rho0[k]:.6g}"
                )
        return sign

    def transform(self, e, t, sign):
        """(ε, T'(z), T''(z)) of an error e (m,) at time t (a thin wrapper of the compiled kernel)."""
        rho = self.rho(float(t))
        return transform(np.asarray(e, float) / rho, self.delta, np.asarray(sign, float))
