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
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from ..errors import ModelError
from .perturb import perturbed

REVOLUTE = 0
PRISMATIC = 1
_JOINT_CODES = {"revolute": REVOLUTE, "prismatic": PRISMATIC}


@dataclass
class Body:
    """One rigid body of the tree and the joint that connects it to its parent.

    ``placement`` is the 4×4 pose of this body's link frame in its parent's link
    frame at Θ = 0; ``axis`` is the joint axis in the link frame; ``com`` and
    ``inertia`` (3×3, about the CoM, link-frame axes) describe the mass.
    The base is the body with ``parent = -1`` and ``joint_type = "base"``.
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


class PackedModel(NamedTuple):
    """The same arrays in two flat buffers, so that a call from Python unboxes two model
    arguments instead of six (each array argument costs the compiled call about 50 ns).

    ints = [parent, jtype] (2 nb); floats = [placement, S, I6, gravity] (58 nb + 3), then
    scratch space for the entry points' temporaries (``SCRATCH_PER_BODY`` nb), so that a call
    allocates nothing but its result. The fields of :class:`ModelArrays` are views into
    them; ``ffsm.algorithms.kinematics.unpack`` reads them back inside compiled code. The
    scratch is safe because the compiled kernels hold the interpreter lock: two threads
    cannot run them on one model at once.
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


def pack(parent, jtype, placement, S, I6, gravity) -> tuple[PackedModel, ModelArrays]:
    """(packed buffers, ModelArrays of views into them) from the model's arrays."""
    nb = parent.shape[0]
    ints = np.concatenate([parent, jtype]).astype(np.int64)
    floats = np.concatenate([placement.ravel(), S.ravel(), I6.ravel(), gravity,
                             np.zeros(SCRATCH_PER_BODY * nb)]).astype(np.float64)
    assert (ints.size, floats.size) == packed_sizes(nb)
    # the views below and ffsm.algorithms.kinematics.unpack read the same layout
    arrays = ModelArrays(ints[:nb], ints[nb:], floats[:16 * nb].reshape(nb, 4, 4),
                         floats[16 * nb:22 * nb].reshape(nb, 6), floats[22 * nb:58 * nb].reshape(nb, 6, 6),
                         floats[58 * nb:58 * nb + 3])
    return PackedModel(ints, floats), arrays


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


def _check_inertia(where: str, inertia: np.ndarray) -> None:
    I = np.asarray(inertia, dtype=float)
    if I.shape != (3, 3):
        raise ModelError(f"{where}: inertia has shape {I.shape}, expected 3×3")
    if not np.all(np.isfinite(I)):
        raise ModelError(f"{where}: inertia {_fmt(I)} is not finite")
    scale = max(np.abs(I).max(), 1e-300)
    if np.abs(I - I.T).max() > 1e-9 * scale:
        raise ModelError(f"{where}: inertia {_fmt(I)} is not symmetric")
    ev = np.linalg.eigvalsh(0.5 * (I + I.T))
    if ev[0] <= 1e-12 * max(abs(ev[2]), 1e-300):
        raise ModelError(f"{where}: inertia is not positive definite (principal moments {_fmt(ev)})")
    if ev[0] + ev[1] < ev[2] * (1.0 - 1e-9):
        raise ModelError(
            f"{where}: principal moments {_fmt(ev)} break the triangle inequality "
            f"(I1 + I2 = {ev[0] + ev[1]:.6g} < I3 = {ev[2]:.6g})"
        )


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


# built from the bodies by Model._build_arrays, never copied
_DERIVED = ("packed", "arrays", "n", "nq", "nv", "_frame_index")


@dataclass
class Model:
    """A free-floating tree: body 0 is the satellite base, bodies 1..N carry one joint each.

    Build one with :func:`ffsm.planar_2dof`, :func:`ffsm.serial_chain_poe`,
    :func:`ffsm.load_urdf`, or directly from :class:`Body` and :class:`Frame`
    lists. Validation happens here (THEORY §2) and names the body or joint at fault.
    """

    bodies: list[Body]
    frames: list[Frame] = field(default_factory=list)
    gravity: np.ndarray = field(default_factory=lambda: np.zeros(3))
    name: str = "model"
    default_tool: str | None = None

    def __post_init__(self) -> None:
        self._validate()
        self._build_arrays()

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
        for i, b in enumerate(self.bodies):
            where = f"body {b.name!r}"
            if b.name in names:
                raise ModelError(f"{where}: name used twice")
            names.add(b.name)
            if i == 0:
                if b.parent != -1 or b.joint_type != "base":
                    raise ModelError(f"{where}: body 0 must be the base (parent -1, joint 'base')")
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
            m = float(b.mass)
            if not np.isfinite(m):
                raise ModelError(f"{where}: mass {m} is not finite")
            if m <= 0.0:
                raise ModelError(f"{where}: mass {m:g} kg, expected > 0")
            com = np.asarray(b.com, dtype=float)
            if com.shape != (3,) or not np.all(np.isfinite(com)):
                raise ModelError(f"{where}: centre of mass {_fmt(com)} is not a finite 3-vector")
            b.com = com
            _check_inertia(where, b.inertia)
            b.inertia = 0.5 * (np.asarray(b.inertia, float) + np.asarray(b.inertia, float).T)
        g = np.asarray(self.gravity, dtype=float)
        if g.shape != (3,) or not np.all(np.isfinite(g)):
            raise ModelError(f"model {self.name!r}: gravity {_fmt(g)} is not a finite 3-vector")
        self.gravity = g
        jnames = [b.joint_name for b in self.bodies[1:]]
        if len(set(jnames)) != len(jnames):
            raise ModelError(f"model {self.name!r}: joint names are not unique: {jnames}")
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
        self.packed, self.arrays = pack(parent, jtype, placement, S, I6, self.gravity)
        # sizes as plain attributes: the algorithms' thin layer reads them on every call
        self.n = nb - 1  # number of joints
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
        return [b.joint_name for b in self.bodies[1:]]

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

    def perturbed(self, *args, **kwargs) -> Model:
        """The true plant from this nominal model; see :func:`ffsm.model.perturb.perturbed`."""
        return perturbed(self, *args, **kwargs)

    def __repr__(self) -> str:
        return (
            f"Model({self.name!r}, n={self.n}, bodies={self.body_names}, tools={self.tool_names}, "
            f"mass={self.total_mass:.6g} kg)"
        )
