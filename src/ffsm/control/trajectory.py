"""Desired tool trajectories on SE(3): g_d(t), body twist V_d(t) and its derivative (THEORY §6).

Every trajectory gives ``sample(t) -> (g_d 4×4, V_d 6, V̇_d 6)`` with
V_d = (g_d⁻¹ ġ_d)^∨ (body twist, [v; ω]) and V̇_d its time derivative, and
``sample_many(times)`` for a whole grid (what the simulator precomputes).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ..errors import ControlError
from ..lie import exp_se3, hat3, inv_se3, log_se3


class Trajectory:
    """Base class: subclasses implement :meth:`sample`."""

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        raise NotImplementedError

    def sample_many(self, times) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        times = np.asarray(times, dtype=float)
        G = np.empty((times.size, 4, 4))
        V = np.empty((times.size, 6))
        A = np.empty((times.size, 6))
        for k, t in enumerate(times):
            G[k], V[k], A[k] = self.sample(float(t))
        return G, V, A

    def position(self, t: float) -> np.ndarray:
        return self.sample(t)[0][:3, 3]


def _rotation(R) -> np.ndarray:
    R = np.eye(3) if R is None else np.asarray(R, dtype=float)
    if R.shape != (3, 3) or np.abs(R.T @ R - np.eye(3)).max() > 1e-9 or np.linalg.det(R) < 0:
        raise ControlError(f"trajectory: orientation {R.tolist()} is not a rotation matrix")
    return R


class Circle(Trajectory):
    """p_d(t) = c + r (cos(Ωt + φ) u + sin(Ωt + φ) w) at a fixed attitude R_d.

    ``u``, ``w`` span the plane (default the x–y plane, P2's, THEORY §13).
    """

    def __init__(self, center, radius: float, omega: float, phase: float = 0.0,
                 u=(1.0, 0.0, 0.0), w=(0.0, 1.0, 0.0), orientation=None):
        self.center = np.asarray(center, dtype=float).reshape(3)
        if not radius > 0:
            raise ControlError(f"trajectory circle: radius {radius}, expected > 0")
        self.radius, self.omega, self.phase = float(radius), float(omega), float(phase)
        with np.errstate(over="ignore"):
            acc = np.float64(self.radius) * np.float64(self.omega) ** 2
        if not (np.isfinite(acc) and np.isfinite(self.phase)):
            raise ControlError(f"trajectory circle: omega = {omega:g} rad/s and radius {radius:g} m give the "
                               f"acceleration r ω² = {acc:g} m/s², expected a finite one (and a finite phase)")
        u = np.asarray(u, float).reshape(3)
        w = np.asarray(w, float).reshape(3)
        nu = np.linalg.norm(u)
        w_perp = w - u * (u @ w) / nu**2 if nu > 0 else w
        if not (nu > 0 and np.linalg.norm(w_perp) > 1e-9 * max(1.0, np.linalg.norm(w))):
            raise ControlError(f"trajectory circle: u = {u.tolist()} and w = {w.tolist()} do not span a "
                               "plane, expected two non-parallel non-zero vectors")
        self.u = u / nu
        self.w = w_perp / np.linalg.norm(w_perp)
        self.R = _rotation(orientation)

    def sample_many(self, times):
        t = np.asarray(times, dtype=float)
        a = self.omega * t + self.phase
        c, s = np.cos(a)[:, None], np.sin(a)[:, None]
        r, W = self.radius, self.omega
        G = np.broadcast_to(np.eye(4), (t.size, 4, 4)).copy()
        G[:, :3, :3] = self.R
        G[:, :3, 3] = self.center + r * (c * self.u + s * self.w)
        V = np.zeros((t.size, 6))
        A = np.zeros((t.size, 6))
        V[:, :3] = (r * W * (-s * self.u + c * self.w)) @ self.R  # Rᵀ ṗ, row-wise
        A[:, :3] = (-r * W * W * (c * self.u + s * self.w)) @ self.R
        return G, V, A

    def sample(self, t):
        a = self.omega * t + self.phase
        c, s = np.cos(a), np.sin(a)
        r, W = self.radius, self.omega
        p = self.center + r * (c * self.u + s * self.w)
        pd = r * W * (-s * self.u + c * self.w)
        pdd = -r * W * W * (c * self.u + s * self.w)
        g = np.eye(4)
        g[:3, :3] = self.R
        g[:3, 3] = p
        V = np.zeros(6)
        A = np.zeros(6)
        V[:3] = self.R.T @ pd  # ω_d = 0: V̇_d = [Rᵀ p̈; 0]
        A[:3] = self.R.T @ pdd
        return g, V, A


def _exp_se3_batch(U: np.ndarray) -> np.ndarray:
    """exp(Û) for a stack of twists (k, 6), vectorized Rodrigues and left Jacobian."""
    v, w = U[:, :3], U[:, 3:]
    th2 = np.einsum("ij,ij->i", w, w)
    th = np.sqrt(th2)
    small = th < 1e-6
    ths = np.where(small, 1.0, th)
    a = np.where(small, 1.0 - th2 / 6.0, np.sin(ths) / ths)
    b = np.where(small, 0.5 - th2 / 24.0, (1.0 - np.cos(ths)) / ths**2)
    c = np.where(small, 1.0 / 6.0 - th2 / 120.0, (ths - np.sin(ths)) / ths**3)
    W = np.zeros((U.shape[0], 3, 3))
    W[:, 0, 1], W[:, 0, 2], W[:, 1, 2] = -w[:, 2], w[:, 1], -w[:, 0]
    W[:, 1, 0], W[:, 2, 0], W[:, 2, 1] = w[:, 2], -w[:, 1], w[:, 0]
    W2 = W @ W
    eye = np.eye(3)
    G = np.zeros((U.shape[0], 4, 4))
    G[:, :3, :3] = eye + a[:, None, None] * W + b[:, None, None] * W2
    Jl = eye + b[:, None, None] * W + c[:, None, None] * W2
    G[:, :3, 3] = np.einsum("kij,kj->ki", Jl, v)
    G[:, 3, 3] = 1.0
    return G


def quintic(tau: float) -> tuple[float, float, float]:
    """s(τ) = 10τ³ − 15τ⁴ + 6τ⁵ and its first two derivatives, τ clipped to [0, 1]."""
    if tau <= 0.0:
        return 0.0, 0.0, 0.0
    if tau >= 1.0:
        return 1.0, 0.0, 0.0
    t2 = tau * tau
    return (10 * t2 * tau - 15 * t2 * t2 + 6 * t2 * t2 * tau,
            30 * t2 - 60 * t2 * tau + 30 * t2 * t2,
            60 * tau - 180 * t2 + 120 * t2 * tau)


class PointToPoint(Trajectory):
    """g_d(t) = g_0 exp(s(t) X̂), X = log(g_0⁻¹ g_1): the geodesic with a quintic time scaling.

    Body twist V_d = ṡ X and V̇_d = s̈ X (X is constant in the body frame). Rest before
    ``t0`` and after ``t0 + duration``.
    """

    def __init__(self, start, goal, duration: float, t0: float = 0.0):
        self.g0 = np.asarray(start, dtype=float)
        self.g1 = np.asarray(goal, dtype=float)
        if not duration > 0:
            raise ControlError(f"trajectory point_to_point: duration {duration}, expected > 0")
        self.T, self.t0 = float(duration), float(t0)
        self.X = log_se3(inv_se3(self.g0) @ self.g1)
        if np.linalg.norm(self.X[3:]) > np.pi - 1e-6:
            raise ControlError("trajectory point_to_point: start and goal are a half-turn apart; the geodesic "
                               "is not unique")

    def sample_many(self, times):
        tau = np.clip((np.asarray(times, dtype=float) - self.t0) / self.T, 0.0, 1.0)
        s = tau**3 * (10 - 15 * tau + 6 * tau**2)
        sd = 30 * tau**2 * (1 - tau) ** 2
        sdd = 60 * tau * (1 - tau) * (1 - 2 * tau)
        G = self.g0 @ _exp_se3_batch(s[:, None] * self.X)
        return G, (sd / self.T)[:, None] * self.X, (sdd / self.T**2)[:, None] * self.X

    def sample(self, t):
        s, sd, sdd = quintic((t - self.t0) / self.T)
        g = self.g0 @ exp_se3(s * self.X)
        return g, sd / self.T * self.X, sdd / self.T**2 * self.X


class Hold(Trajectory):
    """Rest at a fixed pose g: V_d = V̇_d = 0 (e.g. the grasp pose after a capture, THEORY §12a)."""

    def __init__(self, pose):
        self.g = np.asarray(pose, dtype=float).reshape(4, 4).copy()

    def sample(self, t):
        return self.g.copy(), np.zeros(6), np.zeros(6)


class Switched(Trajectory):
    """``first`` before ``t_switch``, ``then`` from it on (a post-capture manoeuvre, THEORY §12a)."""

    def __init__(self, first: Trajectory, then: Trajectory, t_switch: float):
        self.first, self.then, self.t_switch = first, then, float(t_switch)

    def sample(self, t):
        return (self.first if t < self.t_switch else self.then).sample(t)

    def sample_many(self, times):
        times = np.asarray(times, dtype=float)
        after = times >= self.t_switch
        G, V, A = np.empty((times.size, 4, 4)), np.empty((times.size, 6)), np.empty((times.size, 6))
        for sel, traj in ((~after, self.first), (after, self.then)):
            if np.any(sel):
                G[sel], V[sel], A[sel] = traj.sample_many(times[sel])
        return G, V, A


class FunctionTrajectory(Trajectory):
    """A user trajectory: ``pose(t) -> 4×4``, optionally ``twist(t)`` and ``accel(t)`` (body frame).

    Missing derivatives come from central differences on the group (step ``h``).
    """

    def __init__(self, pose: Callable[[float], np.ndarray], twist: Callable | None = None,
                 accel: Callable | None = None, h: float = 1e-4):
        self.pose, self.twist, self.accel, self.h = pose, twist, accel, float(h)

    def _twist(self, t):
        if self.twist is not None:
            return np.asarray(self.twist(t), dtype=float)
        h = self.h
        gm, gp = np.asarray(self.pose(t - h), float), np.asarray(self.pose(t + h), float)
        return log_se3(inv_se3(gm) @ gp) / (2 * h)

    def sample(self, t):
        g = np.asarray(self.pose(t), dtype=float)
        V = self._twist(t)
        if self.accel is not None:
            A = np.asarray(self.accel(t), dtype=float)
        else:
            A = (self._twist(t + self.h) - self._twist(t - self.h)) / (2 * self.h)
        if g.shape != (4, 4) or V.shape != (6,) or A.shape != (6,) or not (
            np.all(np.isfinite(g)) and np.all(np.isfinite(V)) and np.all(np.isfinite(A))
        ):
            raise ControlError(f"trajectory function: at t = {t:g} s it returned a non-finite or "
                               "wrongly shaped pose/twist (expected 4×4, 6, 6)")
        return g, V, A


def spatial_rates(g: np.ndarray, V: np.ndarray, A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(ṗ, p̈) in the inertial frame from a body twist and its derivative: ṗ = R v, p̈ = R(v̇ + ω × v)."""
    R = g[:3, :3]
    return R @ V[:3], R @ (A[:3] + hat3(V[3:]) @ V[:3])
