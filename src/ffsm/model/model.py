"""The model of a kinematic tree on a free-floating base (THEORY §2).

A :class:`Model` holds what never changes during a run: the tree, joint
placements, inertias and named frames. The kernels of :mod:`ffsm.algorithms`
read its flat arrays (``model.arrays``, views into ``model.packed``). The one
thing a call writes is the scratch space at the end of ``model.packed.floats``,
the algorithms' temporaries (the role of Pinocchio's ``Data``, kept with the
model so that a call from Python passes one array less); no result lives there.

Each body i ≥ 1 has a *link frame* (the frame that URDF and the builders define,
and that :func:`ffsm.frame_pose` reports by the body's name). Its joint axis
passes through the link-frame origin: with the placement g_λ(i),i(0) of the link
frame in its parent's frame at Θ = 0 and Y_i = [0; a] (revolute) or [a; 0]
(prismatic), g_λ(i),i(θ) = g_λ(i),i(0) e^{Ŷ_i θ} — the local form of the POE
(seed eq. 5, THEORY §2). Inertias are given about the CoM and stored as the
6×6 spatial inertia in the link frame.

A body's joint may *mimic* another's (URDF ``<mimic>``, THEORY §2a): θ_i = m_i θ_s + o_i. It
then adds no coordinate: Θ holds the other joints only (n of them), the compiled kernels run
on the whole tree (every body keeps its joint, nb − 1 of them) at the *expanded* coordinates,
and the results are reduced by the constant map G, ν_tree = G ν (H = Gᵀ H_tree G, J = J_tree G).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from ..errors import ModelError, ModelWarning, warn
from .perturb import perturbed

REVOLUTE = 0
PRISMATIC = 1
_JOINT_CODES = {"revolute": REVOLUTE, "prismatic": PRISMATIC}


class Mimic(NamedTuple):
    """θ = multiplier · θ_joint + offset: this body's joint follows ``joint`` (URDF ``<mimic>``, THEORY §2a)."""

    joint: str
    multiplier: float = 1.0
    offset: float = 0.0


@dataclass
class Body:
    """One rigid body of the tree and the joint that connects it to its parent.

    ``placement`` is the 4×4 pose of this body's link frame in its parent's link
    frame at Θ = 0; ``axis`` is the joint axis in the link frame; ``com`` and
    ``inertia`` (3×3, about the CoM, link-frame axes) describe the mass (zero for a
    massless link, THEORY §2). ``mimic``: this joint follows another's and adds no
    coordinate. ``limits``: the joint's position limits (lower, upper), None where none are known;
    ``effort`` (N m, or N for a prismatic joint) and ``velocity`` (rad/s, or m/s) its actuator's
    torque and speed limits, ``inf`` where none is known (THEORY §12b). The base is the body with
    ``parent = -1`` and ``joint_type = "base"``.
    """

    name: str
    parent: int
    joint_type: str
    joint_name: str | None
    placement: np.ndarray
    axis: np.ndarray
    mass: float
    com: np.ndarray
    inertia: np.ndarray
    limits: tuple[float, float] | None = None
    mimic: Mimic | None = None
    effort: float = math.inf
    velocity: float = math.inf


@dataclass
class Frame:
    """A named frame fixed to a body: ``offset`` is its pose in the body's link frame."""

    name: str
    body: int
    offset: np.ndarray


class ModelArrays(NamedTuple):
    """The flat arrays the compiled kernels read (index 0 is the base)."""

    parent: np.ndarray  # int64 (nb,), parent[0] = -1
    jtype: np.ndarray  # int64 (nb,), -1 for the base
    placement: np.ndarray  # (nb, 4, 4)
    S: np.ndarray  # (nb, 6) joint motion subspace Y_i in the link frame
    I6: np.ndarray  # (nb, 6, 6) spatial inertia in the link frame
    gravity: np.ndarray  # (3,) inertial gravity (zero in orbit)
    # None, or the coordinate map of a model with mimic joints (THEORY §2a): (cidx int64 (nb,),
    # mult (nb,), off (nb,)), θ_i = mult_i Θ[cidx_i] + off_i for i ≥ 1 (cidx_0 = -1)
    mimic: tuple | None = None


class PackedModel(NamedTuple):
    """The same arrays in two flat buffers, so that a call from Python unboxes two model
    arguments instead of six (each array argument costs the compiled call about 50 ns).

    ints = [parent, jtype] (2 nb); floats = [placement, S, I6, gravity] (58 nb + 3), then
    scratch space for the entry points' temporaries (``SCRATCH_PER_BODY`` nb), so that a call
    allocates nothing but its result. The fields of :class:`ModelArrays` are views into
    them; ``ffsm.algorithms.kinematics.unpack`` reads them back inside compiled code. The
    scratch is safe because the compiled kernels hold the interpreter lock: two threads
    cannot run them on one model at once.

    A model with mimic joints appends its coordinate map: cidx to ``ints`` (3 nb) and mult,
    off to ``floats`` (2 nb more). The entry points, which check the layout above, then
    refuse it, and the Python layer takes the mimic path (``ffsm.algorithms.mimic``) on
    the tree's own layout, ``packed_tree`` (views of the first 2 nb ints and the floats
    before the map).
    """

    ints: np.ndarray
    floats: np.ndarray


SCRATCH_PER_BODY = 96  # ≥ what ffsm.algorithms.entry's largest temporaries need (tested)
MODEL_FLOATS_PER_BODY = 58  # placement 16, S 6, I6 36 per body; gravity's 3 after them, then the scratch


def scratch_start(nb: int) -> int:
    """Where the scratch space begins in ``PackedModel.floats`` (nb bodies)."""
    return MODEL_FLOATS_PER_BODY * nb + 3


def packed_sizes(nb: int) -> tuple[int, int]:
    """(len(ints), len(floats)) of the packed model of a tree of nb bodies."""
    return 2 * nb, scratch_start(nb) + SCRATCH_PER_BODY * nb


def pack(parent, jtype, placement, S, I6, gravity, coords=None) -> tuple[PackedModel, ModelArrays, PackedModel]:
    """(packed buffers, ModelArrays of views into them, the tree's own packed layout) from the
    model's arrays; ``coords`` = (cidx, mult, off) for a model with mimic joints, else None."""
    nb = parent.shape[0]
    n_ints, n_floats = packed_sizes(nb)
    parts_i, parts_f = [parent, jtype], [placement.ravel(), S.ravel(), I6.ravel(), gravity,
                                         np.zeros(SCRATCH_PER_BODY * nb)]
    if coords is not None:
        parts_i.append(coords[0])
        parts_f += [coords[1], coords[2]]
    ints = np.concatenate(parts_i).astype(np.int64)
    floats = np.concatenate(parts_f).astype(np.float64)
    # the views below and ffsm.algorithms.kinematics.unpack read the same layout
    mimic = None if coords is None else (ints[2 * nb:], floats[n_floats:n_floats + nb], floats[n_floats + nb:])
    arrays = ModelArrays(ints[:nb], ints[nb:2 * nb], floats[:16 * nb].reshape(nb, 4, 4),
                         floats[16 * nb:22 * nb].reshape(nb, 6), floats[22 * nb:58 * nb].reshape(nb, 6, 6),
                         floats[58 * nb:58 * nb + 3], mimic)
    packed = PackedModel(ints, floats)
    tree = packed if coords is None else PackedModel(ints[:n_ints], floats[:n_floats])
    assert (tree.ints.size, tree.floats.size) == (n_ints, n_floats)
    return packed, arrays, tree


def spatial_inertia(mass: float, com: np.ndarray, inertia_c: np.ndarray) -> np.ndarray:
    """Spatial inertia in a frame whose origin is ``-com`` from the CoM, [v; ω] order.

    M = [[m I, −m ĉ], [m ĉ, I_c − m ĉ ĉ]]: momentum [m(v + ω×c); m c×v + (I_c − m ĉĉ) ω].
    """
    c = np.asarray(com, dtype=float)
    C = np.array([[0.0, -c[2], c[1]], [c[2], 0.0, -c[0]], [-c[1], c[0], 0.0]])
    M = np.zeros((6, 6))
    M[:3, :3] = mass * np.eye(3)
    M[:3, 3:] = -mass * C
    M[3:, :3] = mass * C
    M[3:, 3:] = inertia_c - mass * C @ C
    return M


def _fmt(x) -> str:
    return np.array2string(np.asarray(x, dtype=float), precision=6, separator=", ",
                           max_line_width=10**6).replace("\n", "")


def inertia_from_values(value, where: str) -> np.ndarray:
    """A 3×3 inertia from 3 principal moments, 6 values (ixx, iyy, izz, ixy, ixz, iyz) or a 3×3 matrix
    (not yet validated: :func:`_check_inertia` does that)."""
    a = np.asarray(value, dtype=float)
    if a.shape == (3, 3):
        return a.copy()
    if a.size == 3:
        return np.diag(a.ravel())
    if a.size == 6:
        ixx, iyy, izz, ixy, ixz, iyz = a.ravel()
        return np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
    raise ModelError(f"{where} has {a.size} values, expected 3 (principal moments), 6 (ixx, iyy, izz, ixy, ixz, "
                     "iyz) or a 3×3 matrix")


def _zero_moment(ev: np.ndarray, mass: float) -> float:
    """How close to 0 a principal moment counts as 0: 1e-9 of the largest, or a radius of gyration of
    1 nm on the body's mass (an exporter's −5e-20 kg·m² on a 0.5 kg link is a zero, not a negative)."""
    return max(1e-9 * float(np.abs(ev).max()), 1e-18 * mass)


def _check_inertia(where: str, inertia: np.ndarray, mass: float) -> list[str]:
    """Refuse an inertia that no body can have (not finite, not symmetric, a negative principal
    moment); return a warning for one that loads but is not a solid body's (THEORY §2): a zero
    principal moment on a body with mass, or moments that break the triangle inequality."""
    I = np.asarray(inertia, dtype=float)
    if I.shape != (3, 3):
        raise ModelError(f"{where}: inertia has shape {I.shape}, expected 3×3")
    if not np.all(np.isfinite(I)):
        raise ModelError(f"{where}: inertia {_fmt(I)} is not finite")
    scale = max(np.abs(I).max(), 1e-300)
    if np.abs(I - I.T).max() > 1e-9 * scale:
        raise ModelError(f"{where}: inertia {_fmt(I)} is not symmetric")
    ev = np.linalg.eigvalsh(0.5 * (I + I.T))
    zero = _zero_moment(ev, mass)
    if ev[0] < -zero:
        raise ModelError(f"{where}: inertia has a negative principal moment (principal moments {_fmt(ev)}), "
                         "expected moments ≥ 0")
    if abs(ev).max() <= zero:
        return [] if mass == 0.0 else [f"{where}: inertia is zero with mass {mass:g} kg (a point mass); loaded as "
                                       "given"]
    if ev[0] <= zero:
        return [f"{where}: principal moments {_fmt(ev)} include a zero (a rod or a plate, not a solid body); "
                "loaded as given"]
    if ev[0] + ev[1] < ev[2] * (1.0 - 1e-9):
        return [f"{where}: principal moments {_fmt(ev)} break the triangle inequality (I1 + I2 = "
                f"{ev[0] + ev[1]:.6g} < I3 = {ev[2]:.6g}), so no rigid body has them; loaded as given "
                "(balance_inertia sets them to their mean)"]
    return []


def balance_inertia(inertia: np.ndarray) -> np.ndarray | None:
    """The inertia with its principal moments set to their mean when they break the triangle inequality
    (as MuJoCo's ``balanceinertia`` does), or None when they do not: the trace, and so the mean
    moment about every axis, is kept; the tensor becomes isotropic (THEORY §2)."""
    I = 0.5 * (np.asarray(inertia, dtype=float) + np.asarray(inertia, dtype=float).T)
    ev = np.linalg.eigvalsh(I)
    if not (ev[0] + ev[1] < ev[2] * (1.0 - 1e-9)):
        return None
    return np.eye(3) * (ev.sum() / 3.0)


def balance_inertias(bodies: list[Body]) -> list[str]:
    """Apply :func:`balance_inertia` to every body in place; one report line per body changed."""
    notes = []
    for b in bodies:
        fixed = balance_inertia(b.inertia)
        if fixed is not None:
            ev = np.linalg.eigvalsh(0.5 * (np.asarray(b.inertia, float) + np.asarray(b.inertia, float).T))
            notes.append(f"body {b.name!r}: inertia balanced: principal moments {_fmt(ev)} broke the triangle "
                         f"inequality, set to their mean {fixed[0, 0]:.6g} (balance_inertia)")
            b.inertia = fixed
    return notes


def _check_pose(where: str, g: np.ndarray) -> np.ndarray:
    g = np.asarray(g, dtype=float)
    if g.shape != (4, 4):
        raise ModelError(f"{where}: pose has shape {g.shape}, expected 4×4")
    if not np.all(np.isfinite(g)):
        raise ModelError(f"{where}: pose contains NaN or inf")
    R = g[:3, :3]
    if np.abs(R.T @ R - np.eye(3)).max() > 1e-6 or np.linalg.det(R) < 0:
        raise ModelError(f"{where}: rotation part is not a rotation matrix (RᵀR ≠ I or det < 0)")
    # re-orthonormalize small rounding (e.g. from a URDF's 6-digit rpy)
    U, _, Vt = np.linalg.svd(R)
    out = g.copy()
    out[:3, :3] = U @ Vt
    out[3, :] = (0.0, 0.0, 0.0, 1.0)
    return out


#: the lightest body a model may have, as a fraction of its heaviest (stock URDFs stay above 1e-4 once their
#: fixed joints are merged; 1e-300 kg is a typo, and makes the mass matrix singular to working precision)
MIN_MASS_RATIO = 1e-9


def _adjoint(g: np.ndarray) -> np.ndarray:
    """Ad_g = [[R, p̂R], [0, R]] for twists [v; ω] (THEORY §1)."""
    R, p = g[:3, :3], g[:3, 3]
    P = np.array([[0.0, -p[2], p[1]], [p[2], 0.0, -p[0]], [-p[1], p[0], 0.0]])
    A = np.zeros((6, 6))
    A[:3, :3] = R
    A[:3, 3:] = P @ R
    A[3:, 3:] = R
    return A


def _joint_motion(b: Body, theta: float) -> np.ndarray:
    """e^{Ŷθ} of a body's joint (unit axis a in the link frame)."""
    g = np.eye(4)
    a = b.axis
    if b.joint_type == "revolute":
        A = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
        g[:3, :3] = np.eye(3) + np.sin(theta) * A + (1.0 - np.cos(theta)) * A @ A
    else:
        g[:3, 3] = a * theta
    return g


@dataclass
class Coordinates:
    """Which coordinate of Θ drives each body's joint (THEORY §2a): θ_i = mult_i Θ[cidx_i] + off_i.

    ``bodies`` lists, in the order of Θ, the body whose joint each coordinate is (the
    joints that mimic none); ``G`` (nb + 5 × n + 6) maps ν to the tree's velocities.
    """

    cidx: np.ndarray  # int64 (nb,), -1 for the base
    mult: np.ndarray  # (nb,)
    off: np.ndarray  # (nb,)
    bodies: list[int]
    mimic: bool

    @property
    def G(self) -> np.ndarray:
        nb = self.cidx.shape[0]
        G = np.zeros((nb + 5, len(self.bodies) + 6))
        G[:6, :6] = np.eye(6)
        for i in range(1, nb):
            G[5 + i, 6 + self.cidx[i]] = self.mult[i]
        return G


def coordinates(bodies: list[Body]) -> Coordinates:
    """The coordinate map of a list of bodies, mimic chains followed to a joint that mimics none
    (θ_a = m_a θ_b + o_a with θ_b = m_b θ_c + o_b gives θ_a = m_a m_b θ_c + m_a o_b + o_a).
    Refuses, naming the joint, a source that is not another body's joint or a cycle of mimics."""
    nb = len(bodies)
    by_joint = {b.joint_name: i for i, b in enumerate(bodies) if i > 0}

    def resolve(i: int, seen: list[int]) -> tuple[int, float, float]:
        mm = bodies[i].mimic
        if mm is None:
            return i, 1.0, 0.0
        jw = f"joint {bodies[i].joint_name!r} of body {bodies[i].name!r}"
        if i in seen:
            cyc = " → ".join(repr(bodies[k].joint_name) for k in seen[seen.index(i):] + [i])
            raise ModelError(f"{jw}: mimic joints form a cycle ({cyc}), expected a chain ending at a joint that "
                             "mimics none")
        try:
            mi, oi = float(mm.multiplier), float(mm.offset)
        except (TypeError, ValueError):
            raise ModelError(f"{jw}: mimic {mm!r}, expected (joint name, multiplier, offset)") from None
        if not (np.isfinite(mi) and np.isfinite(oi)):
            raise ModelError(f"{jw}: mimic multiplier {mi} and offset {oi}, expected finite numbers")
        j = by_joint.get(mm.joint)
        if j is None or j == i:
            what = "itself" if j == i else "not the joint of another body"
            raise ModelError(f"{jw}: mimics joint {mm.joint!r}, which is {what}; expected the name of another "
                             "joint of the model")
        s_, m_, o_ = resolve(j, seen + [i])
        return s_, mi * m_, mi * o_ + oi

    src = np.arange(nb)
    mult, off = np.ones(nb), np.zeros(nb)
    for i in range(1, nb):
        src[i], mult[i], off[i] = resolve(i, [])
    coord_bodies = [i for i in range(1, nb) if bodies[i].mimic is None]
    index = {b: k for k, b in enumerate(coord_bodies)}
    cidx = np.full(nb, -1, dtype=np.int64)
    for i in range(1, nb):
        cidx[i] = index.get(int(src[i]), -1)
    return Coordinates(cidx, mult, off, coord_bodies, len(coord_bodies) < nb - 1)


def _generic_coordinates(bodies: list[Body], co: Coordinates) -> np.ndarray:
    """Θ at a fixed configuration with no special alignment: θ_k = 0.15 + 0.6 sin(1.7 k + 0.4), or, for a joint
    with limits, the point (0.5 + 0.4 sin(1.7 k + 0.4)) of the way through them."""
    theta = np.empty(len(co.bodies))
    for k, i in enumerate(co.bodies):
        s = math.sin(1.7 * k + 0.4)
        lim = bodies[i].limits
        if lim is not None and lim[1] > lim[0]:
            theta[k] = lim[0] + (lim[1] - lim[0]) * (0.5 + 0.4 * s)
        else:
            theta[k] = 0.6 * s + 0.15
    return theta


def _singularity_check(bodies: list[Body], co: Coordinates) -> None:
    """Refuse, naming the link, a model whose mass matrix H is singular at a generic configuration.

    Only called when some body has no mass or a zero principal moment (otherwise H is
    positive definite everywhere). The configuration is :func:`_generic_coordinates`, not
    Θ = 0, where axes often line up: a singularity of one pose (as of a kinematic chain at
    full stretch) is not a defect of the model, one at a generic pose is one at almost every
    pose. H is built in the base frame from composite inertias and reduced by G; an LDLᵀ
    elimination from the last coordinate to the first (leaves first, as the articulated-body
    algorithm), then the base, finds the first joint that moves nothing with inertia about
    it — its pivot is the articulated inertia about that joint — or a base that the joints
    below it can move without resistance.
    """
    nb = len(bodies)
    theta = _generic_coordinates(bodies, co)
    T = [np.eye(4)] * nb
    xi = np.zeros((nb, 6))
    Ic = np.zeros((nb, 6, 6))
    for i, b in enumerate(bodies):
        if i > 0:
            T[i] = T[b.parent] @ b.placement @ _joint_motion(b, co.mult[i] * theta[co.cidx[i]] + co.off[i])
            Y = np.zeros(6)
            Y[3 if b.joint_type == "revolute" else 0:][:3] = b.axis
            xi[i] = _adjoint(T[i]) @ Y
        Ai = _adjoint(np.linalg.inv(T[i]))
        Ic[i] = Ai.T @ spatial_inertia(b.mass, b.com, b.inertia) @ Ai
    mass_below = np.array([b.mass for b in bodies], dtype=float)
    for i in range(nb - 1, 0, -1):
        Ic[bodies[i].parent] += Ic[i]
        mass_below[bodies[i].parent] += mass_below[i]
    nvx = nb + 5
    Hx = np.zeros((nvx, nvx))
    Hx[:6, :6] = Ic[0]
    for i in range(1, nb):
        F = Ic[i] @ xi[i]
        Hx[5 + i, 5 + i] = xi[i] @ F
        Hx[:6, 5 + i] = Hx[5 + i, :6] = F
        j = bodies[i].parent
        while j > 0:
            Hx[5 + j, 5 + i] = Hx[5 + i, 5 + j] = xi[j] @ F
            j = bodies[j].parent
    G = co.G
    H = G.T @ Hx @ G
    total = float(mass_below[0])
    rot = float(np.trace(Ic[0][3:, 3:])) / 3.0
    unit = [total] * 3 + [rot] * 3 + [
        rot if bodies[b].joint_type == "revolute" else total for b in co.bodies]
    order = list(range(H.shape[0] - 1, 5, -1)) + list(range(5, -1, -1))
    A = H.copy()
    left = list(range(H.shape[0]))
    for k in order:
        d = A[k, k]
        if not d > max(1e-12 * unit[k], 1e-12 * H[k, k], 1e-300):
            break
        left.remove(k)
        A[np.ix_(left, left)] -= np.outer(A[left, k], A[k, left]) / d
    else:
        return
    if k < 6:
        b0 = bodies[0]
        what = "has no mass" if b0.mass == 0.0 else f"has mass {b0.mass:g} kg"
        raise ModelError(
            f"body {b0.name!r} (the base): the mass matrix H is singular — the base {what} and the joints below "
            f"it let it move without moving any inertia; expected a base with mass and inertia, or joints that "
            f"cannot absorb its motion")
    c = k - 6
    bi = co.bodies[c]
    b = bodies[bi]
    moved = [i for i in range(1, nb) if co.cidx[i] == c]
    m_moved = float(sum(mass_below[i] for i in moved))
    if m_moved == 0.0:
        why = "moves no mass (it and every link it carries are massless)"
    elif b.joint_type == "revolute":
        why = (f"moves {m_moved:g} kg but no inertia about its axis (or only what the joints below it can move on "
               "their own)")
    else:
        why = (f"moves {m_moved:g} kg, but the joints below it can take up its motion without moving any of it")
    raise ModelError(f"body {b.name!r} (joint {b.joint_name!r}): the joint {why}, so the mass matrix H is singular; "
                     "expected mass that the joint moves")


# built from the bodies by Model._build_arrays, never copied
_DERIVED = ("packed", "arrays", "packed_tree", "coords", "n", "nq", "nv", "_frame_index")


@dataclass
class Model:
    """A free-floating tree: body 0 is the satellite base, bodies 1..N carry one joint each.

    Build one with :func:`ffsm.planar_2dof`, :func:`ffsm.serial_chain_poe`,
    :func:`ffsm.load_urdf`, or directly from :class:`Body` and :class:`Frame`
    lists. Validation happens here (THEORY §2) and names the body or joint at fault.

    ``warnings`` lists, one line each, what loads but is not physically consistent (an
    inertia that breaks the triangle inequality, a zero principal moment) after the
    ``notes`` the builder or reader made (e.g. inertias it balanced); with ``warn`` they
    are also issued as :class:`~ffsm.errors.ModelWarning` (``perturbed`` copies do not
    repeat them).
    """

    bodies: list[Body]
    frames: list[Frame] = field(default_factory=list)
    gravity: np.ndarray = field(default_factory=lambda: np.zeros(3))
    name: str = "model"
    default_tool: str | None = None
    notes: list[str] = field(default_factory=list)
    warn: bool = field(default=True, repr=False, compare=False)

    def __post_init__(self) -> None:
        self._validate()
        self._build_arrays()
        if self.warn:
            for w in self.warnings:
                warn(f"model {self.name!r}: {w}", ModelWarning)

    # A copy or an unpickled model rebuilds its packed arrays, so that ``arrays`` stays a set
    # of views into ``packed`` (a plain copy would give each its own memory).
    def __getstate__(self) -> dict:
        return {k: v for k, v in self.__dict__.items() if k not in _DERIVED}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._build_arrays()

    # ------------------------------------------------------------------ validation
    def _validate(self) -> None:
        if not self.bodies:
            raise ModelError(f"model {self.name!r}: has no bodies (a base is needed)")
        names = set()
        checks: list[str] = []
        degenerate = False
        for i, b in enumerate(self.bodies):
            where = f"body {b.name!r}"
            if b.name in names:
                raise ModelError(f"{where}: name used twice")
            names.add(b.name)
            if i == 0:
                if b.parent != -1 or b.joint_type != "base":
                    raise ModelError(f"{where}: body 0 must be the base (parent -1, joint 'base')")
                if b.mimic is not None:
                    raise ModelError(f"{where}: the base has no joint, so it cannot mimic one")
            else:
                jw = f"joint {b.joint_name!r} of body {b.name!r}"
                if not (0 <= b.parent < i):
                    raise ModelError(
                        f"{where}: parent index {b.parent} is not an earlier body (expected 0..{i - 1})"
                    )
                if b.joint_type not in _JOINT_CODES:
                    raise ModelError(
                        f"{jw}: joint type {b.joint_type!r}, expected 'revolute' or 'prismatic'"
                    )
                ax = np.asarray(b.axis, dtype=float)
                if ax.shape != (3,) or not np.all(np.isfinite(ax)):
                    raise ModelError(f"{jw}: axis {_fmt(ax)} is not a finite 3-vector")
                nrm = float(np.linalg.norm(ax))
                if nrm < 1e-12:
                    raise ModelError(f"{jw}: axis {_fmt(ax)} has zero length")
                b.axis = ax / nrm
                b.placement = _check_pose(f"{jw} placement", b.placement)
                for what, unit in (("effort", "N m or N"), ("velocity", "rad/s or m/s")):
                    x = getattr(b, what)
                    try:
                        x = float(x)
                    except (TypeError, ValueError):
                        x = math.nan
                    if not x > 0.0:  # NaN, 0 and negatives; inf = none known
                        raise ModelError(f"{jw}: {what} limit {getattr(b, what)!r}, expected a number > 0 {unit} "
                                         "(inf: none known)")
                    setattr(b, what, x)
                if b.mimic is not None and not isinstance(b.mimic, Mimic):
                    try:
                        b.mimic = Mimic(*b.mimic)
                    except TypeError:
                        raise ModelError(f"{jw}: mimic {b.mimic!r}, expected (joint name, multiplier, offset)"
                                         ) from None
            m = float(b.mass)
            if not np.isfinite(m):
                raise ModelError(f"{where}: mass {m} is not finite")
            if m < 0.0:
                raise ModelError(f"{where}: mass {m:g} kg, expected ≥ 0")
            com = np.asarray(b.com, dtype=float)
            if com.shape != (3,) or not np.all(np.isfinite(com)):
                raise ModelError(f"{where}: centre of mass {_fmt(com)} is not a finite 3-vector")
            b.com = com
            found = _check_inertia(where, b.inertia, m)
            checks += found
            b.inertia = 0.5 * (np.asarray(b.inertia, float) + np.asarray(b.inertia, float).T)
            ev = np.linalg.eigvalsh(b.inertia)
            degenerate = degenerate or m == 0.0 or ev[0] <= _zero_moment(ev, m)
        heaviest = max(float(b.mass) for b in self.bodies)
        for b in self.bodies:
            if 0.0 < b.mass < MIN_MASS_RATIO * heaviest:  # H would be singular to working precision
                raise ModelError(f"body {b.name!r}: mass {b.mass:g} kg is {b.mass / heaviest:.3g} of the heaviest "
                                 f"body's ({heaviest:g} kg), expected at least {MIN_MASS_RATIO:g} of it")
        g = np.asarray(self.gravity, dtype=float)
        if g.shape != (3,) or not np.all(np.isfinite(g)):
            raise ModelError(f"model {self.name!r}: gravity {_fmt(g)} is not a finite 3-vector")
        self.gravity = g
        jnames = [b.joint_name for b in self.bodies[1:]]
        if len(set(jnames)) != len(jnames):
            raise ModelError(f"model {self.name!r}: joint names are not unique: {jnames}")
        co = coordinates(self.bodies)
        if degenerate:
            _singularity_check(self.bodies, co)
        fnames = set(names)
        for f in self.frames:
            if not (0 <= f.body < len(self.bodies)):
                raise ModelError(
                    f"frame {f.name!r}: body index {f.body} does not exist (model has "
                    f"{len(self.bodies)} bodies)"
                )
            if f.name in fnames:
                raise ModelError(f"frame {f.name!r}: name already used by a body or frame")
            fnames.add(f.name)
            f.offset = _check_pose(f"frame {f.name!r} offset", f.offset)
        if self.default_tool is None and any(f.name == "tool" for f in self.frames):
            self.default_tool = "tool"
        self.notes = [str(x) for x in self.notes]
        self.warnings = self.notes + checks

    def _build_arrays(self) -> None:
        nb = len(self.bodies)
        parent = np.array([b.parent for b in self.bodies], dtype=np.int64)
        jtype = np.array([-1] + [_JOINT_CODES[b.joint_type] for b in self.bodies[1:]], dtype=np.int64)
        placement = np.zeros((nb, 4, 4))
        placement[0] = np.eye(4)
        S = np.zeros((nb, 6))
        I6 = np.zeros((nb, 6, 6))
        for i, b in enumerate(self.bodies):
            if i > 0:
                placement[i] = b.placement
                if jtype[i] == REVOLUTE:
                    S[i, 3:] = b.axis
                else:
                    S[i, :3] = b.axis
            I6[i] = spatial_inertia(b.mass, b.com, b.inertia)
        self.coords = coordinates(self.bodies)
        co = self.coords
        self.packed, self.arrays, self.packed_tree = pack(
            parent, jtype, placement, S, I6, self.gravity, (co.cidx, co.mult, co.off) if co.mimic else None)
        # sizes as plain attributes: the algorithms' thin layer reads them on every call
        self.n = len(co.bodies)  # number of coordinates Θ (joints that mimic none)
        self.nq = 7 + self.n  # q = [p0, quat xyzw, Θ]
        self.nv = 6 + self.n  # ν = [v_b, ω_b, Θ̇]
        # all frames: the bodies' link frames, then the tools
        self._frame_index: dict[str, tuple[int, np.ndarray]] = {}
        for i, b in enumerate(self.bodies):
            self._frame_index[b.name] = (i, np.eye(4))
        for f in self.frames:
            self._frame_index[f.name] = (f.body, f.offset)

    # ------------------------------------------------------------------ properties

    @property
    def joint_names(self) -> list[str]:
        """The joints of Θ, in its order (joints that mimic another are not coordinates)."""
        return [self.bodies[i].joint_name for i in self.coords.bodies]

    @property
    def effort_limits(self) -> np.ndarray:
        """The actuators' torque limits of Θ's joints (N m, N for a prismatic joint), in its order; ``inf``
        where none is known (a URDF's ``<limit effort>`` absent or 0; THEORY §12b). A joint that mimics
        another is driven through it: only the coordinates' own limits are listed."""
        return np.array([self.bodies[i].effort for i in self.coords.bodies], dtype=float)

    @property
    def velocity_limits(self) -> np.ndarray:
        """The joints' speed limits of Θ's joints (rad/s, m/s for a prismatic joint), in its order; ``inf``
        where none is known (a URDF's ``<limit velocity>`` absent or 0)."""
        return np.array([self.bodies[i].velocity for i in self.coords.bodies], dtype=float)

    @property
    def mimic_joints(self) -> dict[str, Mimic]:
        """{mimic joint: Mimic(coordinate joint, multiplier, offset)}, chains resolved (THEORY §2a)."""
        co = self.coords
        return {b.joint_name: Mimic(self.bodies[co.bodies[co.cidx[i]]].joint_name, float(co.mult[i]),
                                    float(co.off[i]))
                for i, b in enumerate(self.bodies) if i > 0 and b.mimic is not None}

    @property
    def body_names(self) -> list[str]:
        return [b.name for b in self.bodies]

    @property
    def frame_names(self) -> list[str]:
        return list(self._frame_index)

    @property
    def tool_names(self) -> list[str]:
        return [f.name for f in self.frames]

    @property
    def total_mass(self) -> float:
        return float(sum(b.mass for b in self.bodies))

    def floating_base_warnings(self) -> list[str]:
        """What is valid but suspicious in a free-floating model, one line each: a base lighter than the
        bodies it carries (the arm then throws it about; a stock arm's URDF root is often a mount or a
        massless ``world`` link, not a satellite)."""
        base, carried = float(self.bodies[0].mass), float(sum(b.mass for b in self.bodies[1:]))
        out = []
        if carried > base:
            out.append(f"model {self.name!r}: the base {self.bodies[0].name!r} ({base:.4g} kg) is lighter than the "
                       f"bodies it carries ({carried:.4g} kg): a free-floating base this light is thrown about by "
                       "its arm; is the root link the satellite?")
        return out

    def frame(self, name: str | None) -> tuple[int, np.ndarray]:
        """(body index, 4×4 offset in the body's link frame) of a named frame."""
        if name is None:
            name = self.default_tool
            if name is None:
                raise ModelError(f"model {self.name!r}: no frame given and the model has no default tool")
        try:
            return self._frame_index[name]
        except KeyError:
            raise ModelError(
                f"model {self.name!r}: no frame named {name!r} (frames: {', '.join(self.frame_names)})"
            ) from None

    def neutral(self) -> np.ndarray:
        """q at the reference pose: base at the origin, identity attitude, Θ = 0."""
        q = np.zeros(self.nq)
        q[6] = 1.0
        return q

    def configuration(self, theta, base_position=(0.0, 0.0, 0.0), base_quaternion=(0.0, 0.0, 0.0, 1.0)):
        """q from joint values and a base pose (quaternion x, y, z, w)."""
        theta = np.asarray(theta, dtype=float).reshape(-1)
        if theta.shape != (self.n,):
            raise ModelError(f"model {self.name!r}: {theta.size} joint values given, expected {self.n}")
        q = np.empty(self.nq)
        q[:3] = base_position
        quat = np.asarray(base_quaternion, dtype=float)
        q[3:7] = quat / np.linalg.norm(quat)
        q[7:] = theta
        return q

    def copy(self) -> Model:
        import copy

        return copy.deepcopy(self)

    def balanced(self) -> Model:
        """A copy with every inertia that breaks the triangle inequality set to the mean of its principal
        moments (:func:`balance_inertia`, MuJoCo's ``balanceinertia``), each change in its ``notes``."""
        out = self.copy()
        notes = balance_inertias(out.bodies)
        return Model(out.bodies, out.frames, out.gravity, out.name, out.default_tool, self.notes + notes,
                     warn=bool(notes) and self.warn)

    def perturbed(self, *args, **kwargs) -> Model:
        """The true plant from this nominal model; see :func:`ffsm.model.perturb.perturbed`."""
        return perturbed(self, *args, **kwargs)

    def __repr__(self) -> str:
        mimic = f", mimic={len(self.mimic_joints)}" if self.coords.mimic else ""
        return (
            f"Model({self.name!r}, n={self.n}{mimic}, bodies={self.body_names}, tools={self.tool_names}, "
            f"mass={self.total_mass:.6g} kg)"
        )
