"""The algorithms of the public surface (API.md "Algorithms"): free functions, model first.

A thin typed layer over the compiled kernels of :mod:`ffsm.algorithms.kernels`.
Shapes are checked here, once, where the values enter; the kernels trust them.
"""

from __future__ import annotations

import numpy as np

from ..errors import ModelError
from ..lie import exp_se3, quat_to_rot, rot_to_quat
from ..model.model import Model
from . import kernels as _k

__all__ = [
    "integrate", "frame_pose", "frame_jacobian", "frame_twist", "frame_drift", "mass_matrix",
    "bias_force", "inverse_dynamics", "forward_dynamics", "momentum", "base_momentum",
    "generalized_jacobian", "generalized_inertia", "kinetic_energy", "difference",
]


_F64 = np.dtype(np.float64)


def _vec(model: Model, x, size: int, what: str) -> np.ndarray:
    # fast path: already a contiguous float64 vector of the right size (the common case in loops)
    if type(x) is np.ndarray and x.dtype is _F64 and x.shape == (size,) and x.flags.c_contiguous:
        return x
    a = np.ascontiguousarray(x, dtype=np.float64)
    if a.shape != (size,):
        raise ModelError(f"model {model.name!r}: {what} has shape {a.shape}, expected ({size},)")
    return a


def _q(model, q):
    return _vec(model, q, model.nq, "q")


def _v(model, v):
    return _vec(model, v, model.nv, "v")


def integrate(model: Model, q, v, dt: float = 1.0) -> np.ndarray:
    """q ⊕ v·dt on the group: g_ib0 ← g_ib0 exp(V̂_b dt), Θ ← Θ + Θ̇ dt (THEORY §1)."""
    q, v = _q(model, q), _v(model, v)
    out = np.empty_like(q)
    g = np.eye(4)
    g[:3, :3] = quat_to_rot(q[3:7])
    g[:3, 3] = q[:3]
    g = g @ exp_se3(v[:6] * dt)
    out[:3] = g[:3, 3]
    out[3:7] = rot_to_quat(g[:3, :3])
    out[7:] = q[7:] + v[6:] * dt
    return out


def difference(model: Model, q0, q1) -> np.ndarray:
    """v with integrate(q0, v) = q1 (the group logarithm of the base part)."""
    from ..lie import log_se3, pose

    q0, q1 = _q(model, q0), _q(model, q1)
    g0 = pose(quat_to_rot(q0[3:7]), q0[:3])
    g1 = pose(quat_to_rot(q1[3:7]), q1[:3])
    out = np.empty(model.nv)
    out[:6] = log_se3(np.linalg.inv(g0) @ g1)
    out[6:] = q1[7:] - q0[7:]
    return out


def frame_pose(model: Model, q, frame: str | None = None) -> np.ndarray:
    """4×4 pose g_i,frame of a named frame in the inertial frame."""
    body, off = model.frame(frame)
    a = model.arrays
    return _k.frame_world_pose(a.parent, a.jtype, a.placement, a.S, _q(model, q), body, off)


def frame_jacobian(model: Model, q, frame: str | None = None) -> np.ndarray:
    """6×nv Jacobian J_t = [J_b, J_m] in the frame's body frame: V_frame = J_t ν (THEORY §3)."""
    body, off = model.frame(frame)
    a = model.arrays
    return _k.frame_jacobian(a.parent, a.jtype, a.placement, a.S, _q(model, q), body, off)


def frame_twist(model: Model, q, v, frame: str | None = None) -> np.ndarray:
    """Body twist V_frame = J_t ν of a frame."""
    body, off = model.frame(frame)
    a = model.arrays
    return _k.frame_twist(a.parent, a.jtype, a.placement, a.S, _q(model, q), _v(model, v), body, off)


def frame_drift(model: Model, q, v, frame: str | None = None) -> np.ndarray:
    """J̇_t ν: the frame's body acceleration when ν̇ = 0 (THEORY §3)."""
    body, off = model.frame(frame)
    a = model.arrays
    return _k.frame_drift(a.parent, a.jtype, a.placement, a.S, _q(model, q), _v(model, v), body, off)


def mass_matrix(model: Model, q) -> np.ndarray:
    """H(q), nv×nv (CRBA)."""
    a = model.arrays
    return _k.crba(a.parent, a.jtype, a.placement, a.S, a.I6, _q(model, q))


_ZERO6 = np.zeros(6)


def inverse_dynamics(model: Model, q, v, a_, f_base=None) -> np.ndarray:
    """H ν̇ + c − [F_base; 0] (RNEA). With ``f_base`` None this is H a + c."""
    m = model.arrays
    fb = _ZERO6 if f_base is None else _vec(model, f_base, 6, "f_base")
    return _k.rnea(m.parent, m.jtype, m.placement, m.S, m.I6, m.gravity, _q(model, q), _v(model, v),
                   _v(model, a_), fb)


def bias_force(model: Model, q, v) -> np.ndarray:
    """c(q, ν): Coriolis, centrifugal (and gravity if the model has one)."""
    return inverse_dynamics(model, q, v, np.zeros(model.nv))


def forward_dynamics(model: Model, q, v, tau, f_base=None) -> np.ndarray:
    """ν̇ from H ν̇ + c = [F_base; τ] (THEORY §5), O(n) articulated-body algorithm."""
    m = model.arrays
    fb = _ZERO6 if f_base is None else _vec(model, f_base, 6, "f_base")
    return _k.aba(m.parent, m.jtype, m.placement, m.S, m.I6, m.gravity, _q(model, q), _v(model, v),
                  _vec(model, tau, model.n, "tau"), fb)


def base_momentum(model: Model, q, v) -> np.ndarray:
    """h_b = H_bb V_b + H_bm Θ̇, in the base frame about its origin (THEORY §4)."""
    m = model.arrays
    return _k.base_momentum(m.parent, m.jtype, m.placement, m.S, m.I6, _q(model, q), _v(model, v))


def momentum(model: Model, q, v) -> np.ndarray:
    """h_I = [linear; angular] in the inertial frame, about its origin (THEORY §4)."""
    q = _q(model, q)
    return _k.wrench_base_to_inertial(q, base_momentum(model, q, v))


def kinetic_energy(model: Model, q, v) -> float:
    """T = ½ νᵀ H ν."""
    v = _v(model, v)
    return 0.5 * float(v @ mass_matrix(model, q) @ v)


def generalized_jacobian(model: Model, q, frame: str | None = None, momentum=None):
    """(J_g, drift): V_frame = J_g Θ̇ + drift in the frame's body frame (THEORY §4).

    J_g = J_m − J_b H_bb⁻¹ H_bm; drift = J_b H_bb⁻¹ Ad_{g_ib0}ᵀ Ψ with Ψ the
    inertial momentum (zero if None).
    """
    body, off = model.frame(frame)
    m = model.arrays
    psi = _ZERO6 if momentum is None else _vec(model, momentum, 6, "momentum")
    return _k.generalized_jacobian(m.parent, m.jtype, m.placement, m.S, m.I6, _q(model, q), body, off, psi)


def generalized_inertia(model: Model, q) -> np.ndarray:
    """M* = H_mm − H_bmᵀ H_bb⁻¹ H_bm, n×n (THEORY §4)."""
    m = model.arrays
    return _k.generalized_inertia(m.parent, m.jtype, m.placement, m.S, m.I6, _q(model, q))


