"""The algorithms of the public surface (API.md "Algorithms"): free functions, model first.

A thin layer over the compiled entry points of :mod:`ffsm.algorithms.entry`, built so that
a call costs little more than the arithmetic (docs/benchmarks.md):

- fast path: the arguments go straight to the entry point, which checks their sizes and
  finiteness itself and returns False when one is wrong; the entry points compile only for
  float64 C-contiguous arrays, so any other argument type raises TypeError (ValueError for
  what numba cannot type at all, such as an empty list) at the call;
- checked path, taken on either of those: each argument is converted to a float64 array
  (a list, an int array, a strided view are fine) or refused with one line naming it, its
  value and what was expected, and the call is made again.

``out``, where a function takes it: an array to write the result into (and return) instead
of a new one, for loops that call these many times. It must be a writeable C-contiguous
float64 array of the result's shape; it is overwritten on every call.

A model with mimic joints always fails the fast path (its packed layout carries the
coordinate map, which the entry points refuse) and takes the mimic path after it: the
checked arguments expanded to the tree's coordinates, the same entry points on
``model.packed_tree``, the results reduced by G (:mod:`ffsm.algorithms.mimic`, THEORY §2a).
A model without mimic joints pays nothing for them.
"""

from __future__ import annotations

import threading

import numba
import numpy as np

from ..errors import ModelError
from ..lie import exp_se3, quat_to_rot, rot_to_quat
from ..model.model import SCRATCH_PER_BODY, Model, packed_sizes
from . import entry as _e
from . import kernels as _k
from . import mimic as _mi

__all__ = [
    "integrate", "frame_pose", "frame_jacobian", "frame_twist", "frame_drift", "mass_matrix",
    "bias_force", "inverse_dynamics", "forward_dynamics", "momentum", "base_momentum",
    "generalized_jacobian", "generalized_inertia", "kinetic_energy", "difference",
]


_F64 = np.dtype(np.float64)

# The entry points compile only through :func:`_checked`, for the argument types it
# produces; elsewhere an unexpected type is a TypeError that sends the call there.
# (numba's public disable_compile() refuses a dispatcher with no signature yet.)
for _entry in _e.ENTRY_POINTS:
    _entry._can_compile = False


def _vec(model: Model, x, size: int, what: str) -> np.ndarray:
    """x as a finite float64 C-contiguous vector of ``size`` entries, or one clear error."""
    if not (x.__class__ is np.ndarray and x.dtype is _F64 and x.shape == (size,) and x.flags.c_contiguous
            and x.flags.writeable):
        if np.iscomplexobj(x):  # numpy would drop the imaginary part with a mere warning
            raise ModelError(f"model {model.name!r}: {what} is complex, expected {size} real numbers")
        try:
            x = np.array(x, dtype=np.float64, order="C")  # a copy: the caller's array is never written
        except (TypeError, ValueError) as exc:
            raise ModelError(f"model {model.name!r}: {what} is not a vector of numbers ({exc}), "
                             f"expected {size} numbers") from None
        if x.shape != (size,):
            raise ModelError(f"model {model.name!r}: {what} has shape {x.shape}, expected ({size},)")
    bad = np.flatnonzero(~np.isfinite(x))
    if bad.size:
        raise ModelError(f"model {model.name!r}: {what}[{bad[0]}] is {x[bad[0]]}, expected a finite number")
    return x


def _q(model, q):
    q = _vec(model, q, model.nq, "q")
    if not np.any(q[3:7]):
        raise ModelError(f"model {model.name!r}: q[3:7], the base quaternion (x, y, z, w), is zero, expected a "
                         "nonzero quaternion")
    return q


def _v(model, v):
    return _vec(model, v, model.nv, "v")


def _out(model: Model, out, shape: tuple) -> np.ndarray:
    """A caller's output array, checked: it is written in place, so it must be exactly that."""
    if not (out.__class__ is np.ndarray and out.dtype is _F64 and out.shape == shape and out.flags.c_contiguous
            and out.flags.writeable):
        what = f"{type(out).__name__} of dtype {getattr(out, 'dtype', None)} and shape {getattr(out, 'shape', None)}"
        raise ModelError(f"model {model.name!r}: out is a {what}, expected a writeable C-contiguous float64 "
                         f"array of shape {shape}")
    if np.shares_memory(out, model.packed.floats):
        raise ModelError(f"model {model.name!r}: out shares memory with the model's own arrays "
                         "(model.packed, model.arrays), expected an array of its own")
    return out


_COMPILING = threading.Lock()


def _checked(kernel, ints, floats, *args):
    """Call an entry point with checked arguments (compiling it for them if needed).

    One thread at a time: compiling is switched on for the call. (Another thread's fast-path
    call with an odd argument type during that window could compile a specialisation of
    its own: harmless, only slower to load.)
    """
    nb = ints.shape[0] // 2
    if (ints.shape[0], floats.shape[0]) != packed_sizes(nb) or ints.ndim != 1 or floats.ndim != 1:
        raise ModelError(f"a packed model of {ints.shape[0]} ints and {floats.shape[0]} floats, expected "
                         f"{packed_sizes(nb)} for {nb} bodies (58 nb + 3 + {SCRATCH_PER_BODY} nb floats): a model "
                         "packed by another version of ffsm? Rebuild it")
    if not floats.flags.writeable:
        raise ModelError("model.packed.floats is read-only, expected it writeable (it holds the algorithms' "
                         "scratch space)")
    with _COMPILING:
        _compile_and_call(kernel, ints, floats, *args)


def _load(kernel, *args) -> None:
    """Compile (or load from the cache) an entry point for these arguments' types without calling it: the
    fast path of a call that the entry refuses by its checks (a model with mimic joints) then costs
    nothing more than the refusal, instead of a failed dispatch (≈ 100 µs)."""
    with _COMPILING:
        kernel.disable_compile(False)
        try:
            kernel.compile(tuple(numba.typeof(x) for x in args))
        finally:
            kernel._can_compile = False


def _compile_and_call(kernel, *args):
    kernel.disable_compile(False)
    try:
        ok = kernel(*args)
    finally:
        kernel._can_compile = False  # as at import (disable_compile() refuses a kernel that failed to compile)
    if not ok:  # every argument was checked above: an entry point and its checks disagree
        raise RuntimeError(f"ffsm: {kernel.__name__} refused arguments its Python layer accepted")


def _scalar(model: Model, x, what: str) -> float:
    """x as a finite real number, or one clear error."""
    if isinstance(x, (bool, np.bool_)) or np.iscomplexobj(x) or np.ndim(x) != 0:
        raise ModelError(f"model {model.name!r}: {what} = {x!r}, expected a finite real number")
    try:
        f = float(x)
    except (TypeError, ValueError):
        raise ModelError(f"model {model.name!r}: {what} = {x!r}, expected a finite real number") from None
    if not np.isfinite(f):
        raise ModelError(f"model {model.name!r}: {what} = {f}, expected a finite real number")
    return f


def integrate(model: Model, q, v, dt: float = 1.0) -> np.ndarray:
    """q ⊕ v·dt on the group: g_ib0 ← g_ib0 exp(V̂_b dt), Θ ← Θ + Θ̇ dt (THEORY §1)."""
    q, v, dt = _q(model, q), _v(model, v), _scalar(model, dt, "dt")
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
    p = model.packed
    g = np.empty((4, 4))
    try:
        if _e.frame_pose(p.ints, p.floats, q, body, off, g):
            return g
    except (TypeError, ValueError):  # numba cannot type the argument (a list, an empty list, …)
        pass
    if model.arrays.mimic is not None:
        t = model.packed_tree
        _checked(_e.frame_pose, t.ints, t.floats, _mi.q_tree(model, _q(model, q)), body, off, g)
        return g
    _checked(_e.frame_pose, p.ints, p.floats, _q(model, q), body, off, g)
    return g


def frame_jacobian(model: Model, q, frame: str | None = None, out=None) -> np.ndarray:
    """6×nv Jacobian J_t = [J_b, J_m] in the frame's body frame: V_frame = J_t ν (THEORY §3)."""
    body, off = model.frame(frame)
    p = model.packed
    J = np.empty((6, model.nv)) if out is None else out
    try:
        if _e.frame_jacobian(p.ints, p.floats, q, body, off, J):
            return J
    except (TypeError, ValueError):  # numba cannot type the argument (a list, an empty list, …)
        pass
    if model.arrays.mimic is not None:
        t, (cidx, mult, _) = model.packed_tree, model.arrays.mimic
        J = _out(model, J, (6, model.nv))
        Jx = np.empty((6, cidx.shape[0] + 5))
        _checked(_e.frame_jacobian, t.ints, t.floats, _mi.q_tree(model, _q(model, q)), body, off, Jx)
        _mi.reduce_cols_into(cidx, mult, Jx, J)
        return J
    _checked(_e.frame_jacobian, p.ints, p.floats, _q(model, q), body, off, _out(model, J, (6, model.nv)))
    return J


def frame_twist(model: Model, q, v, frame: str | None = None) -> np.ndarray:
    """Body twist V_frame = J_t ν of a frame."""
    body, off = model.frame(frame)
    p = model.packed
    out = np.empty(6)
    try:
        if _e.frame_twist(p.ints, p.floats, q, v, body, off, out):
            return out
    except (TypeError, ValueError):  # numba cannot type the argument (a list, an empty list, …)
        pass
    if model.arrays.mimic is not None:
        t = model.packed_tree
        qx, vx = _mi.q_tree(model, _q(model, q)), _mi.v_tree(model, _v(model, v))
        _checked(_e.frame_twist, t.ints, t.floats, qx, vx, body, off, out)
        return out
    _checked(_e.frame_twist, p.ints, p.floats, _q(model, q), _v(model, v), body, off, out)
    return out


def frame_drift(model: Model, q, v, frame: str | None = None) -> np.ndarray:
    """J̇_t ν: the frame's body acceleration when ν̇ = 0 (THEORY §3)."""
    body, off = model.frame(frame)
    p = model.packed
    out = np.empty(6)
    try:
        if _e.frame_drift(p.ints, p.floats, q, v, body, off, out):
            return out
    except (TypeError, ValueError):  # numba cannot type the argument (a list, an empty list, …)
        pass
    if model.arrays.mimic is not None:
        t = model.packed_tree
        qx, vx = _mi.q_tree(model, _q(model, q)), _mi.v_tree(model, _v(model, v))
        _checked(_e.frame_drift, t.ints, t.floats, qx, vx, body, off, out)
        return out
    _checked(_e.frame_drift, p.ints, p.floats, _q(model, q), _v(model, v), body, off, out)
    return out


def mass_matrix(model: Model, q, out=None) -> np.ndarray:
    """H(q), nv×nv (CRBA)."""
    p = model.packed
    H = np.empty((model.nv, model.nv)) if out is None else out
    try:
        if _e.crba(p.ints, p.floats, q, H):
            return H
    except (TypeError, ValueError):  # numba cannot type the argument (a list, an empty list, …)
        pass
    if model.arrays.mimic is not None:
        t, (cidx, mult, _) = model.packed_tree, model.arrays.mimic
        H = _out(model, H, (model.nv, model.nv))
        Hx = np.empty((cidx.shape[0] + 5, cidx.shape[0] + 5))
        _checked(_e.crba, t.ints, t.floats, _mi.q_tree(model, _q(model, q)), Hx)
        _mi.reduce_sym_into(cidx, mult, Hx, H)
        return H
    _checked(_e.crba, p.ints, p.floats, _q(model, q), _out(model, H, (model.nv, model.nv)))
    return H


def inverse_dynamics(model: Model, q, v, a_, f_base=None, out=None) -> np.ndarray:
    """H ν̇ + c − [F_base; 0] (RNEA). With ``f_base`` None this is H a + c."""
    p = model.packed
    r = np.empty(model.nv) if out is None else out
    try:
        if _e.rnea(p.ints, p.floats, q, v, a_, f_base, r):
            return r
    except (TypeError, ValueError):  # numba cannot type the argument (a list, an empty list, …)
        pass
    fb = None if f_base is None else _vec(model, f_base, 6, "f_base")
    if model.arrays.mimic is not None:
        t, (cidx, mult, _) = model.packed_tree, model.arrays.mimic
        r = _out(model, r, (model.nv,))
        rx = np.empty(cidx.shape[0] + 5)
        _checked(_e.rnea, t.ints, t.floats, _mi.q_tree(model, _q(model, q)), _mi.v_tree(model, _v(model, v)),
                 _mi.v_tree(model, _vec(model, a_, model.nv, "a")), fb, rx)
        _mi.reduce_vec_into(cidx, mult, rx, r)
        return r
    _checked(_e.rnea, p.ints, p.floats, _q(model, q), _v(model, v), _vec(model, a_, model.nv, "a"), fb,
             _out(model, r, (model.nv,)))
    return r


def bias_force(model: Model, q, v, out=None) -> np.ndarray:
    """c(q, ν): Coriolis, centrifugal (and gravity if the model has one)."""
    return inverse_dynamics(model, q, v, np.zeros(model.nv), out=out)


def forward_dynamics(model: Model, q, v, tau, f_base=None, out=None) -> np.ndarray:
    """ν̇ from H ν̇ + c = [F_base; τ] (THEORY §5), O(n) articulated-body algorithm."""
    p = model.packed
    a_ = np.empty(model.nv) if out is None else out
    typed = True
    try:
        if _e.aba(p.ints, p.floats, q, v, tau, f_base, a_):
            return a_
    except (TypeError, ValueError):  # numba cannot type the argument (a list, an empty list, …)
        typed = False
    fb = None if f_base is None else _vec(model, f_base, 6, "f_base")
    if model.arrays.mimic is not None:  # CRBA + Cholesky (ffsm.algorithms.mimic)
        a = model.arrays
        args = (_q(model, q), _v(model, v), _vec(model, tau, model.n, "tau"), fb, _out(model, a_, (model.nv,)))
        if not typed:  # load the ABA entry for these types, so that the next call's fast path refuses in 0.3 µs
            _load(_e.aba, p.ints, p.floats, *args)
        _mi.forward_dynamics_coupled(a.parent, a.jtype, a.placement, a.S, a.I6, a.gravity, *a.mimic, *args[:3],
                                     _ZERO6 if fb is None else fb, args[4])
        return args[4]
    _checked(_e.aba, p.ints, p.floats, _q(model, q), _v(model, v), _vec(model, tau, model.n, "tau"), fb,
             _out(model, a_, (model.nv,)))
    return a_


def base_momentum(model: Model, q, v) -> np.ndarray:
    """h_b = H_bb V_b + H_bm Θ̇, in the base frame about its origin (THEORY §4)."""
    p = model.packed
    out = np.empty(6)
    try:
        if _e.base_momentum(p.ints, p.floats, q, v, out):
            return out
    except (TypeError, ValueError):  # numba cannot type the argument (a list, an empty list, …)
        pass
    if model.arrays.mimic is not None:
        t = model.packed_tree
        _checked(_e.base_momentum, t.ints, t.floats, _mi.q_tree(model, _q(model, q)), _mi.v_tree(model, _v(model, v)),
                 out)
        return out
    _checked(_e.base_momentum, p.ints, p.floats, _q(model, q), _v(model, v), out)
    return out


def momentum(model: Model, q, v) -> np.ndarray:
    """h_I = [linear; angular] in the inertial frame, about its origin (THEORY §4)."""
    q = _q(model, q)
    return _k.wrench_base_to_inertial(q, base_momentum(model, q, v))


_ZERO6 = np.zeros(6)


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
    p = model.packed
    psi = _ZERO6 if momentum is None else momentum
    Jg, drift = np.empty((6, model.n)), np.empty(6)
    try:
        if _e.generalized_jacobian(p.ints, p.floats, q, body, off, psi, Jg, drift):
            return Jg, drift
    except (TypeError, ValueError):  # numba cannot type the argument (a list, an empty list, …)
        pass
    if model.arrays.mimic is not None:  # J_g = J_g,tree G_m
        t = model.packed_tree
        Jgx = np.empty((6, len(model.bodies) - 1))
        _checked(_e.generalized_jacobian, t.ints, t.floats, _mi.q_tree(model, _q(model, q)), body, off,
                 _vec(model, psi, 6, "momentum"), Jgx, drift)
        return Jgx @ model.coords.G[6:, 6:], drift
    _checked(_e.generalized_jacobian, p.ints, p.floats, _q(model, q), body, off, _vec(model, psi, 6, "momentum"),
             Jg, drift)
    return Jg, drift


def generalized_inertia(model: Model, q) -> np.ndarray:
    """M* = H_mm − H_bmᵀ H_bb⁻¹ H_bm, n×n (THEORY §4)."""
    p = model.packed
    M = np.empty((model.n, model.n))
    try:
        if _e.generalized_inertia(p.ints, p.floats, q, M):
            return M
    except (TypeError, ValueError):  # numba cannot type the argument (a list, an empty list, …)
        pass
    if model.arrays.mimic is not None:  # M* = G_mᵀ M*_tree G_m
        t = model.packed_tree
        Mx = np.empty((len(model.bodies) - 1, len(model.bodies) - 1))
        _checked(_e.generalized_inertia, t.ints, t.floats, _mi.q_tree(model, _q(model, q)), Mx)
        Gm = model.coords.G[6:, 6:]
        return Gm.T @ Mx @ Gm
    _checked(_e.generalized_inertia, p.ints, p.floats, _q(model, q), M)
    return M


