"""A rigid payload fixed to a frame of the tree: the model after a capture (THEORY §12a).

A grasped target is a rigid body fixed to the tool frame. The model that carries it is
the same tree with the target's spatial inertia added to the body that holds the tool:
the coordinates q, ν do not change, only that body's mass, centre of mass and inertia.
In the body's link frame, with g_bp the pose of the target frame there,

  M_b⁺ = M_b + Ad_{g_bp⁻¹}ᵀ M_p Ad_{g_bp⁻¹},  M_p = [[m I, −m ĉ], [m ĉ, I_c − m ĉ ĉ]]

(M_p the target's spatial inertia in its own frame, c its CoM there, I_c about the CoM),
and the merged body's mass, CoM and inertia about the CoM are read back from M_b⁺.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from ..errors import ModelError
from ..lie import Ad, inv_se3
from .model import Model, _check_inertia, _check_pose, _fmt, inertia_from_values, spatial_inertia

__all__ = ["Payload", "with_payload", "payload_inertia", "rigid_body_parameters", "inertia_matrix"]


def inertia_matrix(value, where: str) -> np.ndarray:
    """A validated 3×3 inertia about a CoM (symmetric positive definite, triangle inequality) from 3
    principal moments, 6 values (ixx, iyy, izz, ixy, ixz, iyz) or a 3×3 matrix; :class:`ModelError`
    naming ``where`` otherwise."""
    I = inertia_from_values(value, where)
    notes = _check_inertia(where, I, 1.0)  # refuses what no body can have
    ev = np.linalg.eigvalsh(0.5 * (I + I.T))
    if ev[0] <= 0.0:
        raise ModelError(f"{where}: inertia is not positive definite (principal moments {_fmt(ev)})")
    if notes:  # what a model would load with a warning, a rigid target cannot be
        raise ModelError(notes[0].split("; loaded as given")[0].split(", so no rigid body")[0]
                         + ": not a rigid body's inertia")
    return 0.5 * (I + I.T)


@dataclass
class Payload:
    """A rigid body to fix to a frame: ``mass`` (kg), ``com`` (m, in its own frame), ``inertia``
    (3×3 about the CoM, its own axes) and ``pose``, the 4×4 pose of its frame in the frame it is
    fixed to (for a grasped target: in the tool frame at grasp). Validated on construction:
    mass > 0 and finite, inertia symmetric positive definite (triangle inequality), pose a rigid
    transform; ``name`` is what the messages call it."""

    mass: float
    com: np.ndarray = field(default_factory=lambda: np.zeros(3))
    inertia: np.ndarray = field(default_factory=lambda: np.eye(3))
    pose: np.ndarray = field(default_factory=lambda: np.eye(4))
    name: str = "payload"

    def __post_init__(self) -> None:
        m = float(self.mass)
        if not (np.isfinite(m) and m > 0):
            raise ModelError(f"{self.name}: mass {self.mass!r} kg, expected a finite mass > 0")
        self.mass = m
        com = np.asarray(self.com, dtype=float)
        if com.shape != (3,) or not np.all(np.isfinite(com)):
            raise ModelError(f"{self.name}: centre of mass {_fmt(com)} is not a finite 3-vector")
        self.com = com
        self.inertia = inertia_matrix(self.inertia, self.name)
        self.pose = _check_pose(f"{self.name} pose", self.pose)

    @property
    def spatial_inertia(self) -> np.ndarray:
        """M_p, 6×6 in the payload's own frame ([v; ω] order)."""
        return spatial_inertia(self.mass, self.com, self.inertia)

    def scaled(self, mass: float = 1.0, inertia: float = 1.0, name: str | None = None) -> Payload:
        """The same body with its mass and its inertia about the CoM multiplied by these factors
        (a controller's estimate of it, or a sweep's draw)."""
        return replace(self, mass=self.mass * mass, inertia=self.inertia * inertia, name=name or self.name)


def payload_inertia(payload: Payload, offset: np.ndarray) -> np.ndarray:
    """The payload's spatial inertia in a frame where its own frame sits at ``offset`` @ ``pose``:
    Ad_{g⁻¹}ᵀ M_p Ad_{g⁻¹} with g = offset · pose (module docstring)."""
    A = Ad(inv_se3(np.ascontiguousarray(np.asarray(offset, float) @ payload.pose)))
    return A.T @ payload.spatial_inertia @ A


def rigid_body_parameters(M: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """(mass, CoM, inertia about the CoM) of a 6×6 spatial inertia (inverse of :func:`spatial_inertia`)."""
    m = float(M[0, 0])
    C = M[3:, :3] / m  # m ĉ
    c = np.array([C[2, 1], C[0, 2], C[1, 0]])
    Ch = np.array([[0.0, -c[2], c[1]], [c[2], 0.0, -c[0]], [-c[1], c[0], 0.0]])
    Ic = M[3:, 3:] + m * Ch @ Ch
    return m, c, 0.5 * (Ic + Ic.T)


def with_payload(model: Model, frame: str | None, payload: Payload, name: str | None = None) -> Model:
    """``model`` with ``payload`` fixed to ``frame``: the body that holds the frame gets the
    payload's mass and inertia (module docstring). Same joints, frames and coordinates."""
    body, offset = model.frame(frame)
    b = model.bodies[body]
    M = spatial_inertia(b.mass, b.com, b.inertia) + payload_inertia(payload, offset)
    if not np.all(np.isfinite(M)):
        raise ModelError(f"{payload.name}: fixed to frame {frame!r} it gives body {b.name!r} a non-finite inertia")
    mass, com, inertia = rigid_body_parameters(M)
    out = model.copy()  # every other field (frames, gravity, …) as it is
    out.bodies[body] = replace(out.bodies[body], mass=mass, com=com, inertia=inertia)
    out.name = name or f"{model.name}+{payload.name}"
    out.__post_init__()  # validate the merged body and rebuild the packed arrays
    return out
