"""The compiled entry points of the public algorithms, called from Python once per call.

A call from Python into compiled code costs about 0.15 µs plus about 50 ns per array
argument, and a returned array about 0.3 µs more: on P2 that is as much as the
arithmetic. So each entry point
- takes the model packed in two arrays, ``ints, floats`` (:class:`ffsm.model.PackedModel`,
  opened by :func:`ffsm.algorithms.kinematics.unpack`);
- writes its results into arrays the caller allocated;
- checks what the Python layer no longer checks on its fast path: the sizes of its
  arguments and that the inputs are finite. It returns False, without writing, when they
  are not; the Python layer then finds and names the argument at fault;
- keeps its temporaries in the packed model's scratch space, so that it allocates nothing
  and can be compiled without numba's reference counting (``_nrt=False``, as the
  per-sample loop's kernels are): no atomic counts on each array and view, and the call
  from Python unboxes its arrays without wrapping them (CRBA on P2: 0.61 → 0.36 µs a call).
  ``generalized_jacobian`` and ``generalized_inertia`` still allocate (they are not on
  anyone's hot path) and keep reference counting.

Argument *types* are checked by the dispatcher itself: :mod:`ffsm.algorithms` lets these
functions compile only for float64 C-contiguous arrays, so anything else (a list, an int
array, a strided view) takes the Python layer's checked path instead of compiling a
specialisation of its own.
"""

from __future__ import annotations

from numba import njit

from ..model.model import MODEL_FLOATS_PER_BODY, SCRATCH_PER_BODY
from .aba import aba_ws
from .crba import crba_into
from .generalized import generalized_inertia_into, generalized_jacobian_into
from .kinematics import (
    drift_into,
    frame_jacobian_from,
    frame_pose_from,
    joint_transforms,
    kinematics_into,
    unpack,
)
from .momentum import base_momentum_ws
from .rnea import rnea_into
from .spatial import all_finite, motion_to_child
from .views import view


def scratch_needed(nb: int) -> int:
    """Floats of scratch the entry points use on a tree of nb bodies: the kinematics (24 nb),
    then CRBA's composite inertias and two wrenches (36 nb + 12), RNEA's accelerations,
    wrenches and two more (12 nb + 12) or ABA's workspace (56 nb); and a zero wrench in the
    last 6 floats. ``ffsm.model.SCRATCH_PER_BODY`` nb must cover it."""
    return 24 * nb + max(36 * nb + 12, 12 * nb + 12, 56 * nb) + 6


@njit(cache=True, inline="always")
def _scratch(ints, floats):
    """(Rrel, prel, V, cv, o): the kinematics' arrays in the packed model's scratch space
    (:class:`ffsm.model.PackedModel`), and the offset in ``floats`` of the 72 nb floats left."""
    nb = ints.shape[0] // 2
    o = MODEL_FLOATS_PER_BODY * nb + 3  # model.scratch_start(nb)
    return (view(floats, o, (nb, 3, 3)), view(floats, o + 9 * nb, (nb, 3)), view(floats, o + 12 * nb, (nb, 6)),
            view(floats, o + 18 * nb, (nb, 6)), o + 24 * nb)


@njit(cache=True, inline="always")
def _zero_wrench(ints, floats):
    """A zero 6-vector in the last 6 floats of the scratch (no allocation)."""
    z = view(floats, floats.shape[0] - 6, (6,))
    for k in range(6):
        z[k] = 0.0
    return z


@njit(cache=True, inline="always")
def _q_ok(ints, floats, q):
    """The packed model has its layout (:class:`ffsm.model.PackedModel`: every offset here trusts
    it) and q its size, nq = nb + 6, finite, with a nonzero base quaternion."""
    nb = ints.shape[0] // 2
    if ints.shape[0] != 2 * nb or floats.shape[0] != (MODEL_FLOATS_PER_BODY + SCRATCH_PER_BODY) * nb + 3:
        return False
    if q.shape[0] != nb + 6 or not all_finite(q):
        return False
    return q[3] * q[3] + q[4] * q[4] + q[5] * q[5] + q[6] * q[6] > 0.0


@njit(cache=True, inline="always")
def _apart(out, floats):
    """``out`` shares no memory with the packed model (its data or the scratch written meanwhile)."""
    a0 = out.ctypes.data
    a1 = a0 + out.size * out.itemsize
    b0 = floats.ctypes.data
    b1 = b0 + floats.size * floats.itemsize
    return a1 <= b0 or b1 <= a0


@njit(cache=True, inline="always")
def _qv_ok(ints, floats, q, v):
    """As :func:`_q_ok`, and ν has nv = nb + 5 finite entries."""
    return _q_ok(ints, floats, q) and v.shape[0] == ints.shape[0] // 2 + 5 and all_finite(v)


@njit(cache=True, _nrt=False)
def crba(ints, floats, q, H):
    """H ← the joint-space inertia (THEORY §4)."""
    nv = ints.shape[0] // 2 + 5
    if not (_q_ok(ints, floats, q) and H.shape[0] == nv and H.shape[1] == nv and _apart(H, floats)):
        return False
    parent, jtype, placement, S, I6, _ = unpack(ints, floats)
    Rrel, prel, _, _, o = _scratch(ints, floats)
    nb = nv - 5
    joint_transforms(parent, jtype, placement, S, q, Rrel, prel)
    for r in range(nv):
        for c in range(nv):
            H[r, c] = 0.0
    crba_into(parent, S, I6, Rrel, prel, H, view(floats, o, (nb, 6, 6)), view(floats, o + 36 * nb, (2, 6)))
    return True


@njit(cache=True, _nrt=False)
def rnea(ints, floats, q, v, a, fext_base, out):
    """out ← inverse dynamics H a + c − [F_base; 0] (THEORY §5); ``fext_base`` None is zero."""
    nv = ints.shape[0] // 2 + 5
    if not (_qv_ok(ints, floats, q, v) and a.shape[0] == nv and all_finite(a) and out.shape[0] == nv
            and _apart(out, floats)):
        return False
    if fext_base is None:  # only now: the zero wrench is written into the scratch, which _qv_ok vouched for
        fb = _zero_wrench(ints, floats)
    else:
        fb = fext_base
        if not (fb.shape[0] == 6 and all_finite(fb)):
            return False
    parent, jtype, placement, S, I6, gravity = unpack(ints, floats)
    Rrel, prel, V, cv, o = _scratch(ints, floats)
    nb = nv - 5
    kinematics_into(parent, jtype, placement, S, q, v, Rrel, prel, V, cv)
    rnea_into(parent, S, I6, gravity, Rrel, prel, V, cv, a, fb, out, view(floats, o, (nb, 6)),
              view(floats, o + 6 * nb, (nb, 6)), view(floats, o + 12 * nb, (2, 6)))
    return True


@njit(cache=True, _nrt=False)
def aba(ints, floats, q, v, tau, fext_base, out):
    """out ← forward dynamics ν̇ (THEORY §5), articulated bodies; ``fext_base`` None is zero."""
    nv = ints.shape[0] // 2 + 5
    if not (_qv_ok(ints, floats, q, v) and tau.shape[0] == nv - 6 and all_finite(tau) and out.shape[0] == nv
            and _apart(out, floats)):
        return False
    if fext_base is None:  # only now: the zero wrench is written into the scratch, which _qv_ok vouched for
        fb = _zero_wrench(ints, floats)
    else:
        fb = fext_base
        if not (fb.shape[0] == 6 and all_finite(fb)):
            return False
    parent, jtype, placement, S, I6, gravity = unpack(ints, floats)
    Rrel, prel, V, cv, o = _scratch(ints, floats)
    nb = nv - 5
    kinematics_into(parent, jtype, placement, S, q, v, Rrel, prel, V, cv)
    ws = (view(floats, o, (nb, 6, 6)), view(floats, o + 36 * nb, (nb, 6)), view(floats, o + 42 * nb, (nb, 6)),
          view(floats, o + 48 * nb, (nb, 6)), view(floats, o + 54 * nb, (nb,)), view(floats, o + 55 * nb, (nb,)))
    aba_ws(parent, S, I6, gravity, Rrel, prel, V, cv, tau, fb, out, ws)  # ws as aba.aba_workspace lays it out
    return True


@njit(cache=True, _nrt=False)
def frame_pose(ints, floats, q, body, offset, g):
    """g ← the 4×4 pose in the inertial frame of a frame fixed to ``body`` (THEORY §3)."""
    if not (_q_ok(ints, floats, q) and g.shape[0] == 4 and g.shape[1] == 4 and _apart(g, floats)):
        return False
    parent, jtype, placement, S, _, _ = unpack(ints, floats)
    Rrel, prel, _, _, _ = _scratch(ints, floats)
    joint_transforms(parent, jtype, placement, S, q, Rrel, prel)
    frame_pose_from(parent, Rrel, prel, body, offset, g)
    return True


@njit(cache=True, _nrt=False)
def frame_jacobian(ints, floats, q, body, offset, J):
    """J ← the 6×nv body Jacobian of a frame (THEORY §3)."""
    if not (_q_ok(ints, floats, q) and J.shape[0] == 6 and J.shape[1] == q.shape[0] - 1 and _apart(J, floats)):
        return False
    parent, jtype, placement, S, _, _ = unpack(ints, floats)
    Rrel, prel, _, _, _ = _scratch(ints, floats)
    joint_transforms(parent, jtype, placement, S, q, Rrel, prel)
    frame_jacobian_from(parent, S, Rrel, prel, body, offset, J)
    return True


@njit(cache=True, _nrt=False)
def frame_twist(ints, floats, q, v, body, offset, out):
    """out ← the body twist of a frame, V_t = J_t ν (THEORY §3)."""
    if not (_qv_ok(ints, floats, q, v) and out.shape[0] == 6 and _apart(out, floats)):
        return False
    parent, jtype, placement, S, _, _ = unpack(ints, floats)
    Rrel, prel, V, cv, _ = _scratch(ints, floats)
    kinematics_into(parent, jtype, placement, S, q, v, Rrel, prel, V, cv)
    motion_to_child(offset[:3, :3], offset[:3, 3], V[body], out)
    return True


@njit(cache=True, _nrt=False)
def frame_drift(ints, floats, q, v, body, offset, out):
    """out ← J̇_t ν of a frame: its body acceleration when ν̇ = 0 (THEORY §3)."""
    if not (_qv_ok(ints, floats, q, v) and out.shape[0] == 6 and _apart(out, floats)):
        return False
    parent, jtype, placement, S, _, _ = unpack(ints, floats)
    Rrel, prel, V, cv, o = _scratch(ints, floats)
    kinematics_into(parent, jtype, placement, S, q, v, Rrel, prel, V, cv)
    drift_into(parent, Rrel, prel, cv, body, offset, out, view(floats, o, (ints.shape[0] // 2, 6)))
    return True


@njit(cache=True, _nrt=False)
def base_momentum(ints, floats, q, v, out):
    """out ← h_b, in the base frame about its origin (THEORY §4)."""
    if not (_qv_ok(ints, floats, q, v) and out.shape[0] == 6 and _apart(out, floats)):
        return False
    parent, jtype, placement, S, I6, _ = unpack(ints, floats)
    Rrel, prel, V, cv, o = _scratch(ints, floats)
    kinematics_into(parent, jtype, placement, S, q, v, Rrel, prel, V, cv)
    base_momentum_ws(parent, I6, Rrel, prel, V, out, view(floats, o, (ints.shape[0] // 2, 6)))
    return True


@njit(cache=True)
def generalized_jacobian(ints, floats, q, body, offset, psi, Jg, drift):
    """(Jg, drift) ← J_g and its momentum drift (THEORY §4)."""
    n = ints.shape[0] // 2 - 1
    if not (_q_ok(ints, floats, q) and psi.shape[0] == 6 and all_finite(psi) and Jg.shape[0] == 6
            and Jg.shape[1] == n and drift.shape[0] == 6):
        return False
    parent, jtype, placement, S, I6, _ = unpack(ints, floats)
    generalized_jacobian_into(parent, jtype, placement, S, I6, q, body, offset, psi, Jg, drift)
    return True


@njit(cache=True)
def generalized_inertia(ints, floats, q, M):
    """M ← M* = H_mm − H_bmᵀ H_bb⁻¹ H_bm (THEORY §4)."""
    n = ints.shape[0] // 2 - 1
    if not (_q_ok(ints, floats, q) and M.shape[0] == n and M.shape[1] == n):
        return False
    parent, jtype, placement, S, I6, _ = unpack(ints, floats)
    generalized_inertia_into(parent, jtype, placement, S, I6, q, M)
    return True


ENTRY_POINTS = (crba, rnea, aba, frame_pose, frame_jacobian, frame_twist, frame_drift, base_momentum,
                generalized_jacobian, generalized_inertia)
