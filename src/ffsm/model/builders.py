"""Model builders: benchmark P2 (THEORY §13), serial chains / trees from POE twists (§2), and two
classic space robots from published parameters (§13a): ETS-VII and a 7-joint arm on a SPART chaser."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

from ..errors import ModelError
from .model import Body, Frame, Model, balance_inertias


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
    moments about each CoM (diagonal in the link frame). The benchmark states no actuator limits:
    effort and velocity limits are none known (``inf``; a scenario's plant then does not saturate
    unless ``[plant.actuators] tau_max`` says so, THEORY §12b).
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


# ----------------------------------------------------------------------------- classic space robots (THEORY §13a)
def _pose(R: np.ndarray, p) -> np.ndarray:
    g = np.eye(4)
    g[:3, :3] = R
    g[:3, 3] = p
    return g


def _rx(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _ry(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


# ETS-VII, as tabulated in Dimitrov's bMSd model_ETS7 (after Yoshida 2003, Yoshida & Abiko 2002): per arm
# link i = 1..6 (bMSd links 2..7): mass [kg], inertia about the CoM in the link frame [kg m²], the vector t from
# the parent's CoM to joint i in the parent's frame, the vector f from joint i to the link's CoM in its frame
# [m], and the link frame's orientation in the parent's as current-axis X-Y-Z angles (bMSd's rpy) [rad]
ETS_VII_BASE = (2552.0, ((6206.0, 48.16, 78.52), (48.16, 3541.0, -29.22), (78.52, -29.22, 7087.0)))
ETS_VII_LINKS = (
    (35.01, ((1.218, -0.07309, 0.00071), (-0.07309, 0.5132, 0.1132), (0.00071, 0.1132, 1.692)),
     (-0.785, -0.295, 1.0), (0.0, 0.0, 0.175), (0.0, 0.0, 0.0)),
    (22.45, ((0.102, 0.0, -0.00214), (0.0, 3.378, 0.0), (-0.00214, 0.0, 3.752)),
     (0.0, 0.275, 0.175), (0.435, 0.0, 0.0), (-math.pi / 2, 0.0, -math.pi / 2)),
    (21.89, ((0.4327, 0.0, -0.6328), (0.0, 2.266, 0.0), (-0.6328, 0.0, 2.528)),
     (0.435, 0.0, 0.0), (0.315, 0.0, 0.275), (0.0, 0.0, math.pi / 2)),
    (16.54, ((0.3878, 0.0, 0.01675), (0.0, 0.3963, 0.0), (0.01675, 0.0, 0.07271)),
     (0.315, 0.0, 0.0), (0.0, 0.0, -0.1335), (0.0, 0.0, -math.pi / 2)),
    (26.0, ((0.5727, 0.0, -0.2313), (0.0, 0.5987, 0.0), (-0.2313, 0.0, 0.1290)),
     (0.0, 0.0, -0.1335), (0.0, 0.0, 0.1385), (math.pi / 2, math.pi / 2, 0.0)),
    (18.49, ((0.165, 0.000781, -0.0145), (0.000781, 0.241, -0.000137), (-0.0145, -0.000137, 0.2590)),
     (0.0, 0.0, 0.1385), (0.0, 0.0, 0.266), (math.pi, math.pi / 2, 0.0)),
)
ETS_VII_TOOL = (0.0, 0.266, 0.0)  # from the last link's CoM, in its frame

# ETS-VII as two URDF descriptions write it (docs/ets_vii.md): the base's mass [kg] and inertia about its CoM
# (ixx, ixy, ixz, iyy, iyz, izz) [kg m²]; per joint i = 1..6, the origin of link i in its parent's frame (xyz [m],
# rpy [rad], URDF convention), the joint axis in link i's frame, and link i's mass, CoM (in its frame) and inertia
# about the CoM (URDF order); the tool's position in link 6's frame (None: the description names none).
# "trm": ETS-VII/ETSVII.urdf of S. Vyas's TraceableRobotModels (commit f8bbe63, 2020), citing Yoshida 2003 for
# the kinematics and Yoshida & Abiko 2002 for the inertias; its rounded angles 3.1416, 1.570796 and 1.5708 taken
# as π and π/2.
_Z, _X, _NX = (0.0, 0.0, 1.0), (1.0, 0.0, 0.0), (-1.0, 0.0, 0.0)
_O = (0.0, 0.0, 0.0)
ETS_VII_TRM = (
    (2550.0, (6200.0, 48.2, 78.5, 3540.0, -29.2, 7090.0)),
    (((-0.79, -0.29, 1.0), (0.0, 0.0, math.pi), _Z, 35.0, _O, (0.25, 0, 0, 0.25, 0, 1.69)),
     ((0.0, -0.275, 0.35), (-math.pi / 2, 0.0, 0.0), _Z, 22.5, _O, (0.1, 0, 0, 1.31, 0, 3.75)),
     ((0.0, -0.87, 0.0), _O, _Z, 21.9, _O, (0.1, 0, 0, 0.71, 0, 2.53)),
     ((-0.63, 0.0, 0.0), _O, _Z, 16.5, _O, (0.15, 0, 0, 0.15, 0, 0.073)),
     ((0.0, 0.0, 0.26), (math.pi / 2, 0.0, 0.0), _Z, 26.0, _O, (0.15, 0, 0, 0.15, 0, 0.13)),
     ((0.0, 0.0, 0.28), (0.0, -math.pi / 2, 0.0), _Z, 18.5, _O, (0.97, 0, 0, 0.97, 0, 0.26))),
    (0.0, 0.0, 0.53),
)
# "onorbitros": ets_vii/urdf/ets_vii.xacro of OnOrbitROS/Simulation (J. L. Ramón, commit c77030c, 2023, MIT), the
# model whose simulation Ramón, Pomares & Felicetti (SIMPAT 127, 2023) compare with the flight data; its
# pi = 3.14159265 taken as π. No inertial origin: every CoM at its link frame's origin, on the joint.
# its every <limit> says effort="1000.0" velocity="0.5" (N m, rad/s): the simulation's setting, kept as that
# transcription's actuator limits (the flight arm's ratings are in none of the three)
ETS_VII_ONORBITROS_LIMITS = (1000.0, 0.5)
ETS_VII_ONORBITROS = (
    (2552.0, (6221.0, 54.8, 118.1, 3581.0, -16.3, 7073.0)),
    (((-0.79, -0.29, 1.0), (0.0, 0.0, math.pi / 2), _Z, 35.0, _O, (1.22, -0.0731, 0.0007, 0.513, 0.113, 1.33)),
     ((0.15, 0.0, 0.35), _O, _X, 22.7, _O, (0.10, 0, -0.0021, 3.38, 0, 3.36)),
     ((-0.125, 0.0, 0.87), (math.pi / 2, 0.0, 0.0), _NX, 21.4, _O, (0.43, 0, -0.633, 2.27, 0, 1.91)),
     ((-0.262, 0.0, 0.63), (-math.pi / 2, 0.0, 0.0), _X, 16.8, _O, (0.39, 0, 0.0168, 0.396, 0, 0.0727)),
     ((0.0, 0.0, 0.277), (0.0, 0.0, -math.pi / 2), _Z, 26.2, _O, (0.57, 0, -0.231, 0.599, 0, 0.129)),
     ((0.225, 0.0, 0.0), _O, _X, 18.1, _O, (0.17, 0.00078, -0.015, 0.24, -0.000137, 0.14))),
    None,
)
#: the ETS-VII transcriptions ``ets_vii(source=...)`` builds (docs/ets_vii.md); the first is the default
ETS_VII_SOURCES = ("bmsd", "trm", "onorbitros")


def _urdf_inertia(ixx, ixy, ixz, iyy, iyz, izz) -> np.ndarray:
    return np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]], dtype=float)


def _urdf_chain(base_name: str, base_mass: float, base_inertia: np.ndarray, joints) -> list[Body]:
    """A chain of revolute joints written URDF-style: per joint (xyz, rpy, axis, mass, com, inertia 3×3)."""
    bodies = [Body(base_name, -1, "base", None, np.eye(4), np.zeros(3), base_mass, np.zeros(3), base_inertia)]
    for i, (xyz, rpy, axis, m, c, I) in enumerate(joints, start=1):
        R = _rz(rpy[2]) @ _ry(rpy[1]) @ _rx(rpy[0])  # URDF rpy: fixed axes x, y, z
        bodies.append(Body(f"link{i}", i - 1, "revolute", f"joint{i}", _pose(R, xyz),
                           np.array(axis, dtype=float), m, np.array(c, dtype=float), np.asarray(I, dtype=float)))
    return bodies


def _ets_vii_bmsd() -> tuple[list[Body], Frame]:
    m0, I0 = ETS_VII_BASE
    bodies = [Body("base", -1, "base", None, np.eye(4), np.zeros(3), m0, np.zeros(3), np.array(I0))]
    com_prev = np.zeros(3)  # the base frame is at its CoM; a link frame at its joint, its CoM at f
    z = np.array([0.0, 0.0, 1.0])
    for i, (m, I, t, f, rpy) in enumerate(ETS_VII_LINKS, start=1):
        R = _rx(rpy[0]) @ _ry(rpy[1]) @ _rz(rpy[2])  # current axes X, Y, Z
        bodies.append(Body(f"link{i}", i - 1, "revolute", f"joint{i}", _pose(R, com_prev + np.array(t)), z, m,
                           np.array(f), np.array(I)))
        com_prev = np.array(f)
    return bodies, Frame("tool", 6, _pose(np.eye(3), com_prev + np.array(ETS_VII_TOOL)))


def _ets_vii_urdf(table) -> tuple[list[Body], Frame]:
    (m0, I0), joints, tool = table
    bodies = _urdf_chain("base", m0, _urdf_inertia(*I0),
                         [(xyz, rpy, a, m, c, _urdf_inertia(*I)) for xyz, rpy, a, m, c, I in joints])
    return bodies, Frame("tool", 6, _pose(np.eye(3), (0.0, 0.0, 0.0) if tool is None else tool))


def ets_vii(source: str = "bmsd", balance_inertia: bool = False) -> Model:
    """ETS-VII: the 6-joint arm of NASDA's Engineering Test Satellite VII on its ~2550 kg base (THEORY §13a).

    Three public transcriptions of the flight-experiment parameters differ beyond rounding; ``source``
    picks one (their numbers side by side and the differences explained: docs/ets_vii.md):

    - ``"bmsd"`` (default): the ETS-VII model of D. Dimitrov's bMSd toolbox (``models/model_ETS7.m``),
      after K. Yoshida, IJRR 22(5), 2003 (kinematics) and K. Yoshida & S. Abiko, AIAA GNC 2002
      (inertias), as other transcriptions cite them (not checked against the papers here). The only
      one of the three that gives every link's CoM, full inertia tensors and a tool, and the one the
      others draw on (TRM names it for its CoMs; OnOrbitROS's tensors repeat its entries). Its
      conventions are kept: base frame at the base's CoM, each link frame on its joint with the axis
      along its z, inertias about each CoM, the tool 0.266 m from the last link's CoM along its y.
      Its three 1 kg reaction wheels are left out.
    - ``"trm"``: ``ETS-VII/ETSVII.urdf`` of TraceableRobotModels (S. Vyas, commit f8bbe63), citing the
      same papers; masses and base inertia are bMSd's to three figures, every CoM on its joint, no
      products of inertia, the tool 0.53 m along the roll axis.
    - ``"onorbitros"``: ``ets_vii/urdf/ets_vii.xacro`` of OnOrbitROS (commit c77030c), the model Ramón,
      Pomares & Felicetti simulated against flight data (SIMPAT 127, 2023). It gives no CoMs (all on
      the joints) and no end effector: the tool is link 6's frame, on joint 6's axis.

    Actuator limits: bMSd and TRM state none (``effort_limits`` and ``velocity_limits`` are ``inf``);
    OnOrbitROS's xacro gives every joint ``<limit effort="1000.0" velocity="0.5">`` (N m, rad/s), kept
    as that transcription's (its simulation's setting: the flight arm's ratings are in none of the three).

    Inertias that break the triangle inequality (bMSd links 2, 3, 5; TRM links 1, 2, 3; OnOrbitROS
    link 5) load as published with a :class:`~ffsm.errors.ModelWarning` each; ``balance_inertia=True``
    sets those to the mean of their principal moments instead (reported in ``model.warnings``).
    Θ = 0 stretches the arm in all three; a start away from singularities is Θ = (0, 0.4, −0.8, 0.3,
    0.5, 0) in bMSd's joint senses, (0, −0.4, 0.8, −0.3, 0.5, 0) in TRM's, (0, 0.4, 0.8, 0.3, 0.5, 0)
    in OnOrbitROS's.
    """
    if source not in ETS_VII_SOURCES:
        raise ModelError(f"ets_vii: source {source!r} is not one of {', '.join(map(repr, ETS_VII_SOURCES))}")
    if source == "bmsd":
        bodies, tool = _ets_vii_bmsd()
    else:
        bodies, tool = _ets_vii_urdf(ETS_VII_TRM if source == "trm" else ETS_VII_ONORBITROS)
    if source == "onorbitros":
        for b in bodies[1:]:
            b.effort, b.velocity = ETS_VII_ONORBITROS_LIMITS
    notes = balance_inertias(bodies) if balance_inertia else []
    return Model(bodies, [tool], name=f"ETS-VII ({source})", notes=notes)


# The 7-joint arm on a 1579.2 kg chaser of the SPART fork by M. D'Ambrosio (URDF_models/
# floating_7dof_manipulator.urdf, commit dce0b3b): per joint, the origin (xyz [m], rpy [rad], URDF
# convention) of the child link in its parent's frame, and the child's mass [kg], CoM [m] and principal
# moments about it [kg m²]; every joint turns about its z
SPART_BASE = (1579.20, (699.98, 1621.45, 1621.45))
SPART_LINKS = (
    ((1.5, 0.0, 0.0), (math.pi, -math.pi / 2, 0.0), 10.0, (0.0, 0.042, 0.128), (0.0645, 0.0645, 0.0198)),
    ((0.0, 0.084, 0.256), (-math.pi / 2, 0.0, 0.0), 17.0, (0.0, -0.887, 0.042), (4.4752, 0.0337, 4.4752)),
    ((0.0, -1.774, 0.084), (math.pi / 2, math.pi, 0.0), 10.0, (0.0, 0.042, 0.063), (0.0232, 0.0232, 0.0198)),
    ((0.0, 0.084, 0.126), (-math.pi / 2, 0.0, 0.0), 16.0, (0.0, -0.802, 0.042), (3.4463, 0.0318, 3.4463)),
    ((0.0, -1.604, 0.084), (math.pi / 2, math.pi, 0.0), 10.0, (0.0, -0.042, 0.063), (0.0232, 0.0232, 0.0198)),
    ((0.0, -0.084, 0.126), (math.pi / 2, 0.0, 0.0), 10.0, (0.0, 0.063, 0.042), (0.0232, 0.0198, 0.0232)),
    ((0.0, 0.126, 0.084), (-math.pi / 2, 0.0, 0.0), 7.0, (0.0, 0.0, 0.24275), (0.0574, 0.0574, 0.0139)),
)
SPART_END_EFFECTOR = ((0.0, 0.0, 0.294), 2.0, (0.0032, 0.0032, 0.0032))  # fixed to link 7: origin, mass, moments


def spart_chaser() -> Model:
    """A 7-joint arm on a 1579.2 kg chaser spacecraft, the SPART example kind (THEORY §13a).

    The parameters of ``floating_7dof_manipulator.urdf`` in M. D'Ambrosio's fork of SPART
    (Virgili-Llop, Drew & Romano, SPAcecraft Robotics Toolkit), commit dce0b3b: a box-like chaser
    (inertia about its CoM diag(699.98, 1621.45, 1621.45) kg·m²) carrying, 1.5 m out along its x,
    an 82 kg arm of seven revolute joints with two booms of 1.774 m and 1.604 m. The 2 kg end
    effector on its fixed joint is merged into link 7 (parallel-axis theorem), as a URDF reader
    merges it, and stays a frame ``ee``; the tool (frame ``"tool"``) is there. One correction: the
    file's rounded angles 3.1416, 1.5708 and 1.570796 are taken as π and π/2, the evident intent
    (they differ by < 8e-6 rad). Every inertia is consistent. Θ = 0 stretches the arm along the
    chaser's x; a start away from singularities is Θ = (0, 0.6, 0, −1.2, 0, 0.8, 0). The file's
    joints are ``continuous`` with no ``<limit>``: effort and velocity limits are none known (``inf``).
    """
    m0, I0 = SPART_BASE
    bodies = _urdf_chain("chaser", m0, np.diag(I0),
                         [(xyz, rpy, (0.0, 0.0, 1.0), m, c, np.diag(I)) for xyz, rpy, m, c, I in SPART_LINKS])
    # the end effector merged into link 7: combined mass, CoM and inertia about it
    (pe, me, Ie), b7 = SPART_END_EFFECTOR, bodies[-1]
    pe = np.array(pe)
    m = b7.mass + me
    com = (b7.mass * b7.com + me * pe) / m
    inertia = b7.inertia + np.diag(Ie)
    for mk, ck in ((b7.mass, b7.com), (me, pe)):
        d = ck - com
        inertia = inertia + mk * (float(d @ d) * np.eye(3) - np.outer(d, d))
    b7.mass, b7.com, b7.inertia = m, com, inertia
    frames = [Frame("ee", 7, _pose(np.eye(3), pe)), Frame("tool", 7, _pose(np.eye(3), pe))]
    return Model(bodies, frames, name="SPART chaser")


#: the built-in models by name (``[model] builtin`` of a scenario, API.md "Models")
BUILTINS = {"planar_2dof": planar_2dof, "ets_vii": ets_vii, "spart_chaser": spart_chaser}
#: the built-ins published in several transcriptions, and theirs (``[model] source``; the first is the default)
BUILTIN_SOURCES = {"ets_vii": ETS_VII_SOURCES}
