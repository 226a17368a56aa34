"""Model builders: benchmark P2 (THEORY §13) and serial chains / trees from POE twists (§2)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from ..errors import ModelError
from .model import Body, Frame, Model


def _translation(x: float, y: float = 0.0, z: float = 0.0) -> np.ndarray:
    g = np.eye(4)
    g[:3, 3] = (x, y, z)
    return g


def planar_2dof(
    m0: float = 40.0,
    I0: Sequence[float] = (6.667, 6.667, 6.667),
    mount: float = 0.5,
    m1: float = 4.0,
    l1: float = 1.0,
    c1: float = 0.5,
    I1: Sequence[float] = (0.01, 0.3333, 0.3333),
    m2: float = 3.0,
    l2: float = 1.0,
    c2: float = 0.5,
    I2: Sequence[float] = (0.01, 0.25, 0.25),
) -> Model:
    """Benchmark P2: a 2-DOF planar arm on a free-floating base (THEORY §13).

    Joints are revolute about z. At Θ = 0 both links lie along the base's x axis:
    joint 1 at (``mount``, 0, 0) from the base CoM, joint 2 at ``mount + l1``, the
    tool (frame ``"tool"``) at ``mount + l1 + l2`` = 2.5 m. Inertias are principal
    moments about each CoM (diagonal in the link frame).
    """
    z = np.array([0.0, 0.0, 1.0])
    bodies = [
        Body("base", -1, "base", None, np.eye(4), np.zeros(3), m0, np.zeros(3), np.diag(I0)),
        Body("link1", 0, "revolute", "joint1", _translation(mount), z, m1, np.array([c1, 0, 0.0]), np.diag(I1)),
        Body("link2", 1, "revolute", "joint2", _translation(l1), z, m2, np.array([c2, 0, 0.0]), np.diag(I2)),
    ]
    frames = [Frame("tool", 2, _translation(l2))]
    return Model(bodies, frames, name="P2")


def serial_chain_poe(
    base_mass: float,
    base_inertia: np.ndarray,
    twists: np.ndarray,
    com_poses: Sequence[np.ndarray],
    masses: Sequence[float],
    inertias: Sequence[np.ndarray],
    tools: Mapping[str, tuple[int, np.ndarray]] | None = None,
    parents: Sequence[int] | None = None,
    body_names: Sequence[str] | None = None,
    joint_names: Sequence[str] | None = None,
    name: str = "poe_chain",
) -> Model:
    """A chain (or tree, with ``parents``) from POE data in the base frame at Θ = 0.

    ``twists[i]`` is the unit twist ξ_i = [−ω×q; ω] (revolute, zero pitch) or [v; 0]
    (prismatic) of joint i expressed in Ξ_B0 at Θ = 0 (seed eq. 5); ``com_poses[i]``
    the reference pose g_b0,i(0) of body i's CoM frame, in which ``inertias[i]`` is
    given. ``tools`` maps a tool name to (body number 1..n, pose g_b0,t(0)).
    ``parents[i]`` is the parent body number of body i+1 (0 = base); default a chain.

    Each link frame is put on its joint axis (at the point nearest the CoM, with the
    CoM frame's orientation), so that the local form g_λ(i),i(0) e^{Ŷ_i θ_i} of
    :class:`~ffsm.model.Model` reproduces the POE e^{ξ̂_1θ_1}⋯e^{ξ̂_iθ_i} g_b0,i(0).
    """
    twists = np.asarray(twists, dtype=float).reshape(-1, 6)
    n = twists.shape[0]
    for label, seq in (("com_poses", com_poses), ("masses", masses), ("inertias", inertias)):
        if len(seq) != n:
            raise ModelError(f"serial_chain_poe: {label} has {len(seq)} entries, expected {n} (one per twist)")
    parents = list(range(n)) if parents is None else list(parents)
    body_names = list(body_names) if body_names is not None else [f"link{i + 1}" for i in range(n)]
    joint_names = list(joint_names) if joint_names is not None else [f"joint{i + 1}" for i in range(n)]
    G = [np.eye(4)]  # link frames in the base frame at Θ = 0
    bodies = [Body("base", -1, "base", None, np.eye(4), np.zeros(3), base_mass, np.zeros(3), base_inertia)]
    for i in range(n):
        xi = twists[i]
        v, w = xi[:3], xi[3:]
        gc = np.asarray(com_poses[i], dtype=float)
        Rc, c = gc[:3, :3], gc[:3, 3]
        jname = joint_names[i]
        if np.linalg.norm(w) > 1e-12:
            nw = np.linalg.norm(w)
            if abs(nw - 1.0) > 1e-9:
                raise ModelError(f"joint {jname!r}: twist angular part has norm {nw:.6g}, expected a unit twist")
            if abs(w @ v) > 1e-9:
                raise ModelError(f"joint {jname!r}: twist has pitch ω·v = {w @ v:.3g}; only revolute (zero pitch) "
                                 "and prismatic joints are supported")
            q0 = np.cross(w, v)  # point on the axis: v = −ω × q
            q = q0 + w * (w @ (c - q0))
            jtype, axis_b0 = "revolute", w
        else:
            q = c
            jtype, axis_b0 = "prismatic", v
        Gi = np.eye(4)
        Gi[:3, :3] = Rc
        Gi[:3, 3] = q
        p = parents[i]
        if not (0 <= p <= i):
            raise ModelError(f"body {body_names[i]!r}: parent {p} is not an earlier body (expected 0..{i})")
        placement = np.linalg.inv(G[p]) @ Gi
        G.append(Gi)
        bodies.append(
            Body(body_names[i], p, jtype, jname, placement, Rc.T @ axis_b0, float(masses[i]),
                 Rc.T @ (c - q), np.asarray(inertias[i], dtype=float))
        )
    frames = []
    for tname, (bi, gt) in (tools or {}).items():
        if not (1 <= bi <= n):
            raise ModelError(f"frame {tname!r}: body number {bi} does not exist (expected 1..{n})")
        frames.append(Frame(tname, bi, np.linalg.inv(G[bi]) @ np.asarray(gt, dtype=float)))
    return Model(bodies, frames, name=name)
