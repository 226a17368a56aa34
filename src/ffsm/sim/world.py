"""The world of a run (THEORY §12): disturbances, sensors, initial state.

Everything random is drawn here, before the loop, from one seeded generator, so
that a seed gives the same numbers whatever runs the loop.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ..algorithms import mass_matrix
from ..algorithms.kernels import cholesky_solve, wrench_inertial_to_base
from ..errors import ControlError
from ..model.model import Model


@dataclass
class Sinusoid:
    """a sin(ω t + φ) per component (scalars broadcast)."""

    amplitude: np.ndarray | float
    omega: np.ndarray | float = 1.0
    phase: np.ndarray | float = 0.0

    def __call__(self, t):
        t = np.asarray(t, dtype=float)[..., None]
        return np.asarray(self.amplitude) * np.sin(np.asarray(self.omega) * t + np.asarray(self.phase))


def _evaluate(fn: Callable | None, times: np.ndarray, size: int, what: str) -> np.ndarray:
    """fn at every time, shape times.shape + (size,); vectorized when fn accepts arrays."""
    if fn is None:
        return np.zeros(times.shape + (size,))
    try:
        out = np.asarray(fn(times), dtype=float)
        if out.shape != times.shape + (size,):
            out = np.broadcast_to(out, times.shape + (size,)).copy()
    except (ValueError, TypeError):
        flat = np.array([np.asarray(fn(float(t)), dtype=float).reshape(-1) for t in times.ravel()])
        if flat.shape[1] != size:
            raise ControlError(f"disturbance {what}: returned {flat.shape[1]} values, expected {size}") from None
        out = flat.reshape(times.shape + (size,))
    if not np.all(np.isfinite(out)):
        raise ControlError(f"disturbance {what}: returned a non-finite value")
    return out


@dataclass
class Disturbance:
    """Joint torques τ_d(t) (n) and a base wrench F_b(t) (6, base frame): callables of t."""

    joint_torque: Callable | None = None
    base_wrench: Callable | None = None

    def stage_values(self, n: int, K: int, Ts: float, nsub: int, k0: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """Values at each substep's start, middle and end of samples k0 … k0 + K − 1: (K, nsub, 3, n) and
        (K, nsub, 3, 6); an absent disturbance is one row of zeros, (1, nsub, 3, ·), which the loop reads
        at every sample (a run at 10 substeps would otherwise stream 10⁵ zeros a second of simulated time
        through the cache)."""
        h = Ts / nsub
        t = ((k0 + np.arange(K))[:, None, None] * Ts + np.arange(nsub)[None, :, None] * h
             + np.array([0.0, 0.5, 1.0])[None, None, :] * h)
        parts = ((self.joint_torque, n, "joint_torque"), (self.base_wrench, 6, "base_wrench"))
        return tuple(np.zeros((1, nsub, 3, size)) if fn is None else _evaluate(fn, t, size, what)
                     for fn, size, what in parts)


@dataclass
class Sensors:
    """Measurement noise (standard deviations, SI) and quantization (THEORY §12).

    ``tool_pose``: "camera" (the plant's tool pose, measured with the tool noise) or
    "nominal" (nominal forward kinematics at the measured q).
    """

    base_position: float = 0.0
    base_attitude: float = 0.0
    joint_position: float = 0.0
    base_twist: float = 0.0
    joint_velocity: float = 0.0
    tool_position: float = 0.0
    tool_attitude: float = 0.0
    joint_position_step: float = 0.0
    joint_velocity_step: float = 0.0
    tool_pose: str = "camera"
    extra: dict = field(default_factory=dict)

    def __post_init__(self):
        for k, v in self.__dict__.items():
            if k in ("tool_pose", "extra"):
                continue
            if not (np.isfinite(v) and v >= 0):
                raise ControlError(f"sensors: {k} = {v}, expected a finite value ≥ 0")
        if self.tool_pose not in ("camera", "nominal"):
            raise ControlError(f"sensors: tool_pose {self.tool_pose!r}, expected 'camera' or 'nominal'")

    def noise(self, n: int, K: int, rng: np.random.Generator) -> np.ndarray:
        """(K, 18 + 2n) noise rows, in the layout :func:`ffsm.sim.loop.measure_into` reads. Drawn row after
        row: K rows, then K' more, are the same numbers as K + K' rows at once (a run staged in windows)."""
        std = np.concatenate([
            np.full(3, self.base_position), np.full(3, self.base_attitude), np.full(n, self.joint_position),
            np.full(6, self.base_twist), np.full(n, self.joint_velocity), np.full(3, self.tool_position),
            np.full(3, self.tool_attitude),
        ])
        if not np.any(std > 0):
            return np.zeros((K, std.size))
        return rng.standard_normal((K, std.size)) * std

    @property
    def quantization(self) -> np.ndarray:
        return np.array([self.joint_position_step, self.joint_velocity_step])


def initial_state(plant: Model, theta0, dtheta0=None, momentum0=None, base_position=(0, 0, 0),
                  base_quaternion=(0, 0, 0, 1)) -> tuple[np.ndarray, np.ndarray]:
    """(q0, ν0) with the base twist that gives the inertial momentum Ψ0 (THEORY §4):
    V_b = H_bb⁻¹(Ad_{g_ib0}ᵀ Ψ0 − H_bm Θ̇0)."""
    q0 = plant.configuration(theta0, base_position, base_quaternion)
    dth = np.zeros(plant.n) if dtheta0 is None else np.asarray(dtheta0, dtype=float).reshape(-1)
    if dth.shape != (plant.n,):
        raise ControlError(f"initial state: {dth.size} joint rates given, expected {plant.n}")
    psi = np.zeros(6) if momentum0 is None else np.asarray(momentum0, dtype=float).reshape(6)
    H = mass_matrix(plant, q0)
    rhs = (wrench_inertial_to_base(q0, psi) - H[:6, 6:] @ dth).reshape(6, 1)
    v0 = np.empty(plant.nv)
    v0[:6] = cholesky_solve(H[:6, :6].copy(), rhs)[:, 0]
    v0[6:] = dth
    return q0, v0
