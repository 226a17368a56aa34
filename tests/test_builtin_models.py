"""The built-in classic space robots (THEORY §13a): ETS-VII in three transcriptions and the 7-joint arm on a
SPART chaser.

Their masses, inertias and joint placements against the cited tables (copied here from the
sources the builders cite, not from the builders): ETS-VII's bMSd table and the two URDF
descriptions as their files write them (docs/ets_vii.md); inconsistent links loading with a
warning or balanced on request; each model against Pinocchio reading a URDF written here from
its source's own numbers; and a short closed loop on each that keeps its funnel.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import ffsm
from ffsm.model.urdf import load_urdf_string, to_urdf

# ETS-VII (Yoshida 2003; Yoshida & Abiko 2002; as tabulated in bMSd's model_ETS7.m): masses [kg]
ETS_MASSES = [2552.0, 35.01, 22.45, 21.89, 16.54, 26.0, 18.49]
ETS_INERTIA = {
    0: [[6206.0, 48.16, 78.52], [48.16, 3541.0, -29.22], [78.52, -29.22, 7087.0]],
    1: [[1.218, -0.07309, 0.00071], [-0.07309, 0.5132, 0.1132], [0.00071, 0.1132, 1.692]],
    2: [[0.102, 0, -0.00214], [0, 3.378, 0], [-0.00214, 0, 3.752]],
    3: [[0.4327, 0, -0.6328], [0, 2.266, 0], [-0.6328, 0, 2.528]],
    4: [[0.3878, 0, 0.01675], [0, 0.3963, 0], [0.01675, 0, 0.07271]],
    5: [[0.5727, 0, -0.2313], [0, 0.5987, 0], [-0.2313, 0, 0.1290]],
    6: [[0.165, 0.000781, -0.0145], [0.000781, 0.241, -0.000137], [-0.0145, -0.000137, 0.2590]],
}
# vector from the parent's CoM to joint i (parent frame) and from joint i to link i's CoM (link frame) [m]
ETS_T = [(-0.785, -0.295, 1.0), (0, 0.275, 0.175), (0.435, 0, 0), (0.315, 0, 0), (0, 0, -0.1335), (0, 0, 0.1385)]
ETS_F = [(0, 0, 0.175), (0.435, 0, 0), (0.315, 0, 0.275), (0, 0, -0.1335), (0, 0, 0.1385), (0, 0, 0.266)]

# bMSd's end effector: 0.266 m from link 6's CoM along its y (SP.bP), in link 6's frame
ETS_BP = (0.0, 0.266, 0.0)
# bMSd's link-frame orientations (SP.J(i).rpy: current axes X, Y, Z, rpy2R = Rx Ry Rz)
ETS_RPY = [(0, 0, 0), (-math.pi / 2, 0, -math.pi / 2), (0, 0, math.pi / 2), (0, 0, -math.pi / 2),
           (math.pi / 2, math.pi / 2, 0), (math.pi, math.pi / 2, 0)]

# ETS-VII as the two URDF descriptions write it, attribute text as in the files: base (mass, inertia ixx ixy ixz
# iyy iyz izz); per joint: origin xyz, origin rpy, axis, child mass, inertial origin xyz, inertia; the tool (a fixed
# child's origin in link 6, or None)
# TraceableRobotModels ETS-VII/ETSVII.urdf (commit f8bbe63)
TRM_FILE = (
    ("2550", "6200 48.2 78.5 3540 -29.2 7090"),
    [("-0.79 -0.29 1", "0 0 3.1416", "0 0 1", "35", "0 0 0", "0.25 0 0 0.25 0 1.69"),
     ("0 -0.275 0.35", "-1.570796 0 0", "0 0 1", "22.5", "0 0 0", "0.1 0 0 1.31 0 3.75"),
     ("0 -0.87 0.0", "0 0 0", "0 0 1", "21.9", "0 0 0", "0.1 0 0 0.71 0 2.53"),
     ("-0.63 0 0", "0 0 0", "0 0 1", "16.5", "0 0 0", "0.15 0 0.0 0.15 0 0.073"),
     ("0 0 0.26", "1.5708 0 0", "0 0 1", "26", "0 0 0", "0.15 0 0.0 0.15 0 0.13"),
     ("0 0 0.28", "0 -1.5708 0", "0 0 1", "18.5", "0 0 0", "0.97 0 0 0.97 0 0.26")],
    "0 0 0.53",
)
# OnOrbitROS/Simulation ets_vii/urdf/ets_vii.xacro (commit c77030c); its ${0.5 * pi} with pi = 3.14159265
_HALF_PI_XACRO = repr(0.5 * 3.14159265)
ONORBITROS_FILE = (
    ("2552", "6221 54.8 118.1 3581 -16.3 7073"),
    [("-0.79 -0.29 1", f"0.0 0.0 {_HALF_PI_XACRO}", "0 0 1", "35", "0 0 0", "1.22 -0.0731 0.0007 0.513 0.113 1.33"),
     ("0.15 0 0.35", "0 0 0", "1 0 0", "22.7", "0 0 0", "0.10 0 -0.0021 3.38 0 3.36"),
     ("-0.125 0 0.87", f"{_HALF_PI_XACRO} 0.0 0.0", "-1 0 0", "21.4", "0 0 0", "0.43 0 -0.633 2.27 0 1.91"),
     ("-0.262 0 0.63", f"-{_HALF_PI_XACRO} 0.0 0.0", "1 0 0", "16.8", "0 0 0", "0.39 0 0.0168 0.396 0 0.0727"),
     ("0 0 0.277", f"0.0 0.0 -{_HALF_PI_XACRO}", "0 0 1", "26.2", "0 0 0", "0.57 0 -0.231 0.599 0 0.129"),
     ("0.225 0 0", "0 0 0", "1 0 0", "18.1", "0 0 0", "0.17 0.00078 -0.015 0.24 -0.000137 0.14")],
    None,
)
URDF_SOURCES = {"trm": TRM_FILE, "onorbitros": ONORBITROS_FILE}


def _floats(text):
    return [float(x) for x in text.split()]


def _tensor(text):
    ixx, ixy, ixz, iyy, iyz, izz = _floats(text)
    return np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])


def _exact(text):
    """The file's rounded multiples of π/2 as exact ones (what the builders take them for)."""
    return [round(a / (math.pi / 2)) * math.pi / 2 if abs(a) > 1.0 else a for a in _floats(text)]


def _urdf_text(base, joints, tool, rpy_of=lambda t: t):
    """A URDF of a 6-joint ETS-VII from a source's numbers (ffsm's link and joint names, the tool a fixed child)."""
    def inertial(m, c, I):
        return (f'<inertial><origin xyz="{c}" rpy="0 0 0"/><mass value="{m}"/><inertia ixx="{I[0]}" ixy="{I[1]}" '
                f'ixz="{I[2]}" iyy="{I[3]}" iyz="{I[4]}" izz="{I[5]}"/></inertial>')

    parts = [f'<link name="base">{inertial(base[0], "0 0 0", base[1].split())}</link>']
    parent = "base"
    for k, (xyz, rpy, axis, m, c, I) in enumerate(joints, start=1):
        parts.append(f'<link name="link{k}">{inertial(m, c, I.split())}</link>')
        parts.append(f'<joint name="joint{k}" type="continuous"><parent link="{parent}"/><child link="link{k}"/>'
                     f'<origin xyz="{xyz}" rpy="{rpy_of(rpy)}"/><axis xyz="{axis}"/></joint>')
        parent = f"link{k}"
    if tool is not None:
        parts.append('<link name="tool"/><joint name="tool_fixed" type="fixed"><parent link="link6"/>'
                     f'<child link="tool"/><origin xyz="{tool}" rpy="0 0 0"/></joint>')
    return '<robot name="ETS_VII">' + "".join(parts) + "</robot>"


def _num_text(xs) -> str:
    return " ".join(repr(float(x)) for x in xs)


def _tensor_text(I) -> str:
    return _num_text(I[a, b] for a, b in ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)))


def _bmsd_urdf() -> str:
    """bMSd's table as a URDF: joint i at f_(i-1) + t_i from the parent's joint, its rpy turned into URDF's
    fixed-axis angles by scipy, the CoM at f_i, the tool at f_6 + bP."""
    joints = []
    f_prev = np.zeros(3)
    for i in range(6):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # gimbal lock at pitch π/2: any split of the angles will do
            rpy = Rotation.from_euler("XYZ", ETS_RPY[i]).as_euler("xyz")
        joints.append((_num_text(f_prev + np.array(ETS_T[i], float)), _num_text(rpy), "0 0 1",
                       repr(ETS_MASSES[i + 1]), _num_text(ETS_F[i]), _tensor_text(np.array(ETS_INERTIA[i + 1]))))
        f_prev = np.array(ETS_F[i], float)
    base = (repr(ETS_MASSES[0]), _tensor_text(np.array(ETS_INERTIA[0], float)))
    return _urdf_text(base, joints, _num_text(f_prev + np.array(ETS_BP)))


def _source_chain_at_zero(joints, tool, exact=True):
    """Each link frame's pose in the base frame at Θ = 0, and the tool's, composed from the file's origins."""
    G, g = [], np.eye(4)
    for xyz, rpy, *_ in joints:
        step = np.eye(4)
        step[:3, :3] = Rotation.from_euler("xyz", _exact(rpy) if exact else _floats(rpy)).as_matrix()
        step[:3, 3] = _floats(xyz)
        g = g @ step
        G.append(g)
    t = np.eye(4)
    if tool is not None:
        t[:3, 3] = _floats(tool)
    return G, G[-1] @ t


# the SPART chaser: floating_7dof_manipulator.urdf (D'Ambrosio's SPART fork, commit dce0b3b), as written there
SPART_URDF_JOINTS = [  # origin xyz, rpy (the file's rounded angles), child mass, CoM, principal moments
    ("1.5 0 0", "3.1416 -1.570796 0", 10, "0 0.042 0.128", (0.0645, 0.0645, 0.0198)),
    ("0 0.084 0.256", "-1.570796 0 0", 17, "0 -0.887 0.042", (4.4752, 0.0337, 4.4752)),
    ("0 -1.774 0.084", "1.5708 3.1416 0", 10, "0 0.042 0.063", (0.0232, 0.0232, 0.0198)),
    ("0 0.084 0.126", "-1.5708 0 0", 16, "0 -0.802 0.042", (3.4463, 0.0318, 3.4463)),
    ("0 -1.604 0.084", "1.5708 3.1416 0", 10, "0 -0.042 0.063", (0.0232, 0.0232, 0.0198)),
    ("0 -0.084 0.126", "1.5708 0 0", 10, "0 0.063 0.042", (0.0232, 0.0198, 0.0232)),
    ("0 0.126 0.084", "-1.5708 0 0", 7, "0 0 0.24275", (0.0574, 0.0574, 0.0139)),
]


def _ets(**kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ffsm.ModelWarning)
        return ffsm.ets_vii(**kw)


def _spart_urdf(exact_angles: bool) -> str:
    def ang(text):
        if not exact_angles:
            return text
        subs = {"3.1416": math.pi, "1.570796": math.pi / 2, "1.5708": math.pi / 2}
        return " ".join(repr(math.copysign(subs[x.lstrip("-")], -1.0 if x.startswith("-") else 1.0))
                        if x.lstrip("-") in subs else x for x in text.split())

    def inertial(m, c, I):
        return (f'<inertial><origin xyz="{c}" rpy="0 0 0"/><mass value="{m}"/><inertia ixx="{I[0]}" ixy="0" '
                f'ixz="0" iyy="{I[1]}" iyz="0" izz="{I[2]}"/></inertial>')

    parts = [f'<link name="chaser">{inertial(1579.20, "0 0 0", (699.98, 1621.45, 1621.45))}</link>']
    parent = "chaser"
    for k, (xyz, rpy, m, c, I) in enumerate(SPART_URDF_JOINTS, start=1):
        parts.append(f'<link name="link{k}">{inertial(m, c, I)}</link>')
        parts.append(f'<joint name="joint{k}" type="continuous"><parent link="{parent}"/><child link="link{k}"/>'
                     f'<origin xyz="{xyz}" rpy="{ang(rpy)}"/><axis xyz="0 0 1"/></joint>')
        parent = f"link{k}"
    parts.append(f'<link name="ee">{inertial(2, "0 0 0", (0.0032, 0.0032, 0.0032))}</link>')
    parts.append('<joint name="joint_ee" type="fixed"><parent link="link7"/><child link="ee"/>'
                 '<origin xyz="0 0 0.294" rpy="0 0 0"/></joint>')
    return '<robot name="Chaser_Robot">' + "".join(parts) + "</robot>"


def test_ets_vii_matches_its_table():
    m = _ets()
    assert m.n == 6 and [b.mass for b in m.bodies] == ETS_MASSES
    assert m.total_mass == pytest.approx(2692.38)
    for i, I in ETS_INERTIA.items():
        np.testing.assert_array_equal(m.bodies[i].inertia, np.array(I, dtype=float))
    for i in range(1, 7):
        b = m.bodies[i]
        np.testing.assert_allclose(b.com, ETS_F[i - 1], atol=1e-15)
        parent_com = np.zeros(3) if i == 1 else np.array(ETS_F[i - 2])
        np.testing.assert_allclose(b.placement[:3, 3] - parent_com, ETS_T[i - 1], atol=1e-15)
        np.testing.assert_array_equal(b.axis, [0.0, 0.0, 1.0])
    # the link lengths (joint to joint) as the table gives them: |f_(i-1) + t_i| for i ≥ 2
    lengths = [np.linalg.norm(m.bodies[i].placement[:3, 3]) for i in range(2, 7)]
    np.testing.assert_allclose(lengths, [0.445, 0.87, math.hypot(0.63, 0.275), 0.267, 0.277], rtol=1e-3)
    # the tool: 0.266 m from the last link's CoM along its y
    body, off = m.frame("tool")
    assert body == 6
    np.testing.assert_allclose(off[:3, 3], [0.0, 0.266, 0.266], atol=1e-15)


def _source_tensors(source):
    """Each body's inertia as the source tabulates it (base first)."""
    if source == "bmsd":
        return [np.array(ETS_INERTIA[i], float) for i in range(7)]
    base, joints, _ = URDF_SOURCES[source]
    return [_tensor(base[1])] + [_tensor(j[5]) for j in joints]


@pytest.mark.parametrize("source, broken", [("bmsd", (2, 3, 5)), ("trm", (1, 2, 3)), ("onorbitros", (5,))])
def test_ets_vii_inconsistent_links_warn_or_balance(source, broken):
    tensors = _source_tensors(source)
    gaps = {}
    for i, I in enumerate(tensors):  # the triangle inequality, from the source's own numbers
        ev = np.linalg.eigvalsh(I)
        if ev[0] + ev[1] < ev[2]:
            gaps[i] = ev[0] + ev[1] - ev[2]
    assert tuple(gaps) == broken
    with pytest.warns(ffsm.ModelWarning) as rec:
        m = ffsm.ets_vii(source=source)
    texts = [str(r.message) for r in rec]
    assert len(texts) == len(broken) and len(m.warnings) == len(broken)
    for i, gap in gaps.items():
        (w,) = [t for t in texts if f"'link{i}'" in t]
        assert "triangle inequality" in w
        ev = np.linalg.eigvalsh(m.bodies[i].inertia)
        assert ev[0] + ev[1] - ev[2] == pytest.approx(gap, abs=1e-12)
    with pytest.warns(ffsm.ModelWarning, match="inertia balanced"):
        b = ffsm.ets_vii(source=source, balance_inertia=True)
    assert len(b.warnings) == len(broken) and all("balanced" in w for w in b.warnings)
    for i in range(7):
        if i in broken:
            np.testing.assert_allclose(b.bodies[i].inertia, np.eye(3) * np.trace(tensors[i]) / 3, rtol=1e-12)
        else:
            np.testing.assert_array_equal(b.bodies[i].inertia, tensors[i])


def test_ets_vii_bmsd_is_the_default_and_others_are_refused():
    a, b = _ets(), _ets(source="bmsd")
    assert a.name == b.name == "ETS-VII (bmsd)"
    for x, y in zip(a.bodies, b.bodies, strict=True):
        np.testing.assert_array_equal(x.placement, y.placement)
        np.testing.assert_array_equal(x.inertia, y.inertia)
    with pytest.raises(ffsm.ModelError, match=r"source 'yoshida' is not one of 'bmsd', 'trm', 'onorbitros'"):
        ffsm.ets_vii(source="yoshida")


@pytest.mark.parametrize("source", ["trm", "onorbitros"])
def test_ets_vii_urdf_sources_match_their_files(source):
    """Masses, inertias, CoMs, joint axes and origins as the file writes them; the tool at Θ = 0 where the file's
    chain puts it (composed here from its origins), exactly with the angles read as π/2 multiples and within their
    rounding as written."""
    base, joints, tool = URDF_SOURCES[source]
    m = _ets(source=source)
    assert m.n == 6
    assert [b.mass for b in m.bodies] == [float(base[0])] + [float(j[3]) for j in joints]
    np.testing.assert_array_equal(m.bodies[0].inertia, _tensor(base[1]))
    G, tool_pose = _source_chain_at_zero(joints, tool)
    gm = [np.eye(4)]
    for i, (xyz, rpy, axis, _, com, I) in enumerate(joints, start=1):
        b = m.bodies[i]
        np.testing.assert_array_equal(b.inertia, _tensor(I))
        np.testing.assert_array_equal(b.com, _floats(com))
        np.testing.assert_array_equal(b.axis, _floats(axis))
        np.testing.assert_array_equal(b.placement[:3, 3], _floats(xyz))
        np.testing.assert_allclose(b.placement[:3, :3], Rotation.from_euler("xyz", _floats(rpy)).as_matrix(),
                                   atol=1e-5)  # the file's rounding of π/2 (≤ 7.3e-6 rad)
        gm.append(gm[-1] @ b.placement)
        np.testing.assert_allclose(gm[-1], G[i - 1], atol=1e-14)
    q0 = m.configuration(np.zeros(6))
    np.testing.assert_allclose(ffsm.frame_pose(m, q0, "tool"), tool_pose, atol=1e-14)
    _, as_written = _source_chain_at_zero(joints, tool, exact=False)
    assert np.linalg.norm(ffsm.frame_pose(m, q0, "tool")[:3, 3] - as_written[:3, 3]) < 7.3e-6 * 3.0  # a 3 m arm


def test_ets_vii_sources_geometry_as_the_docs_say():
    """docs/ets_vii.md: at Θ = 0 joint 5's axis lies 0.283 m (bMSd), 0.015 m (TRM) and 0.237 m (OnOrbitROS, on the
    other side) from joint 1's along the pitch axes; bMSd's tool is 0.266 m along and 0.266 m off the roll axis
    from joint 6, TRM's 0.53 m along it; the pitch joints turn the same way in bMSd and OnOrbitROS except joint 3,
    all three the other way in TRM."""
    for source, lateral, tool_along, tool_off, signs in (
            ("bmsd", 0.283, 0.266, 0.266, (1, 1, 1)), ("trm", 0.015, 0.53, 0.0, (-1, -1, -1)),
            ("onorbitros", -0.237, 0.0, 0.0, (1, -1, 1))):
        m = _ets(source=source)
        G = [np.eye(4)]
        for b in m.bodies[1:]:
            G.append(G[b.parent] @ b.placement)
        axes = [G[i][:3, :3] @ m.bodies[i].axis for i in range(1, 7)]
        np.testing.assert_allclose(axes[0], [0, 0, 1], atol=1e-15)
        for k, sgn in zip((1, 2, 3), signs, strict=True):
            np.testing.assert_allclose(axes[k], [0, sgn, 0], atol=1e-15)
        np.testing.assert_allclose(axes[4], [0, 0, 1], atol=1e-15)
        np.testing.assert_allclose(axes[5], [1, 0, 0], atol=1e-15)
        assert G[5][1, 3] - G[1][1, 3] == pytest.approx(lateral, abs=1e-12)
        d = ffsm.frame_pose(m, m.configuration(np.zeros(6)), "tool")[:3, 3] - G[6][:3, 3]
        assert d[0] == pytest.approx(tool_along, abs=1e-12)  # along the roll axis (base x at Θ = 0)
        assert math.hypot(d[1], d[2]) == pytest.approx(tool_off, abs=1e-12)


def test_spart_chaser_matches_the_published_file():
    m = ffsm.spart_chaser()
    assert m.n == 7 and m.warnings == []
    assert [b.mass for b in m.bodies] == [1579.20, 10, 17, 10, 16, 10, 10, 7 + 2]
    assert m.total_mass == pytest.approx(1661.2)
    np.testing.assert_array_equal(m.bodies[0].inertia, np.diag([699.98, 1621.45, 1621.45]))
    for i, (xyz, _, _, c, I) in enumerate(SPART_URDF_JOINTS[:6], start=1):
        np.testing.assert_array_equal(m.bodies[i].placement[:3, 3], [float(x) for x in xyz.split()])
        np.testing.assert_array_equal(m.bodies[i].com, [float(x) for x in c.split()])
        np.testing.assert_array_equal(m.bodies[i].inertia, np.diag(I))
    # the booms: 1.774 m and 1.604 m
    assert abs(m.bodies[3].placement[1, 3]) == 1.774 and abs(m.bodies[5].placement[1, 3]) == 1.604
    # the same as a URDF reader makes of the file with exact angles (the end effector merged into link 7) ...
    exact = load_urdf_string(_spart_urdf(exact_angles=True), tools={"tool": "ee"})
    rounded = load_urdf_string(_spart_urdf(exact_angles=False), tools={"tool": "ee"})
    rng = np.random.default_rng(2)
    for _ in range(3):
        q = m.configuration(rng.uniform(-np.pi, np.pi, 7))
        H = ffsm.mass_matrix(m, q)
        np.testing.assert_allclose(H, ffsm.mass_matrix(exact, q), rtol=1e-13, atol=1e-12 * np.abs(H).max())
        np.testing.assert_allclose(ffsm.frame_pose(m, q, "tool"), ffsm.frame_pose(exact, q, "tool"), atol=1e-13)
        # ... and within the correction of the file's rounded angles (< 8e-6 rad) of what it says as written
        dp = np.linalg.norm(ffsm.frame_pose(m, q, "tool")[:3, 3] - ffsm.frame_pose(rounded, q, "tool")[:3, 3])
        assert 0.0 < dp < 8e-6 * 6.0  # an arm of about 6 m


@pytest.mark.parametrize("source", ["bmsd", "trm", "onorbitros"])
def test_ets_vii_against_pinocchio_from_its_source(source):
    """Each transcription against Pinocchio reading a URDF written here from the source's own numbers (bMSd's
    table with its angles converted by scipy; the URDF files' values with their π/2 roundings made exact)."""
    pytest.importorskip("pinocchio")
    from pinocchio_bridge import PinBridge, random_state, rel_err

    m = _ets(source=source)
    if source == "bmsd":
        xml, tools = _bmsd_urdf(), None
    else:
        base, joints, tool = URDF_SOURCES[source]
        xml = _urdf_text(base, joints, tool, rpy_of=lambda t: _num_text(_exact(t)))
        tools = None if tool is not None else {"tool": "link6"}  # OnOrbitROS names no end effector
    br = PinBridge(xml, m, tools=tools)
    rng = np.random.default_rng(5)
    for _ in range(3):
        q, v = random_state(rng, m)
        tau = rng.normal(size=m.n)
        assert rel_err(ffsm.mass_matrix(m, q), br.mass_matrix(q)) < 1e-12
        assert rel_err(ffsm.forward_dynamics(m, q, v, tau), br.aba(q, v, tau)) < 1e-10
        assert rel_err(ffsm.frame_pose(m, q, "tool"), br.frame_pose(q, "tool")) < 1e-12


@pytest.mark.parametrize("build", [ffsm.spart_chaser], ids=["spart_chaser"])
def test_builtin_models_against_pinocchio(build):
    pin = pytest.importorskip("pinocchio")  # noqa: F841
    from pinocchio_bridge import PinBridge, random_state, rel_err

    m = build()
    xml = to_urdf(m)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ffsm.ModelWarning)
        again = load_urdf_string(xml)
    br = PinBridge(xml, again)
    rng = np.random.default_rng(4)
    for _ in range(2):
        q, v = random_state(rng, m)
        assert rel_err(ffsm.mass_matrix(m, q), br.mass_matrix(q)) < 1e-9
        assert rel_err(ffsm.forward_dynamics(m, q, v, np.ones(m.n)), br.aba(q, v, np.ones(m.n))) < 1e-9
        assert rel_err(ffsm.frame_pose(m, q, "tool"), br.frame_pose(q, "tool")) < 1e-9


@pytest.mark.parametrize("build, theta0", [(_ets, (0.0, 0.4, -0.8, 0.3, 0.5, 0.0)),
                                           (lambda: _ets(source="trm"), (0.0, -0.4, 0.8, -0.3, 0.5, 0.0)),
                                           (lambda: _ets(source="onorbitros"), (0.0, 0.4, 0.8, 0.3, 0.5, 0.0)),
                                           (ffsm.spart_chaser, (0.0, 0.6, 0.0, -1.2, 0.0, 0.8, 0.0))],
                         ids=["ets_vii", "ets_vii_trm", "ets_vii_onorbitros", "spart_chaser"])
def test_a_closed_loop_on_each_keeps_its_funnel(build, theta0):
    """PP-ASTDO tracks a 0.1 m circle with the tool's position, starting 1 cm off, on a plant with 5 % heavier
    links and 5 % smaller inertias than its nominal model."""
    nominal = build()
    plant = nominal.perturbed(mass=1.05, inertia=0.95)
    ctrl = ffsm.PPASTDO(nominal, ffsm.Task.of("position"), ffsm.Funnel(0.05, 0.005, 1.0, 0.3), lam=30.0, K=30.0)
    p0 = ffsm.frame_pose(nominal, nominal.configuration(theta0), "tool")[:3, 3]
    circle = ffsm.Circle(center=p0 - [0.11, 0.0, 0.0], radius=0.1, omega=0.5)
    ds = ffsm.simulate(plant, ctrl, circle, horizon=3.0, theta0=theta0)
    assert ds.attrs["status"] == "ok"
    assert float(ds.margin.min()) > 0.2
    assert float(np.abs(ds.e[-1]).max()) < 0.005  # below ρ∞ already
    assert np.ptp(ds.tool_position.values, axis=0).max() > 0.05  # it moved along the circle


@pytest.mark.parametrize("name, balance, source", [("ets_vii", True, None), ("ets_vii", False, "trm"),
                                                   ("ets_vii", True, "onorbitros"), ("spart_chaser", False, None)])
def test_builtin_names_in_a_scenario(tmp_path, name, balance, source):
    from ffsm.scenario import load

    src = (tmp_path / "s.toml")
    src.write_text(f'[model]\nbuiltin = "{name}"\nbalance_inertia = {str(balance).lower()}\n'
                   + (f'source = "{source}"\n' if source else '')
                   + '[initial]\ntheta = [' + ", ".join(["0.1"] * (6 if name == "ets_vii" else 7)) + ']\n'
                   '[trajectory]\nkind = "circle"\nradius = 0.1\nomega = 0.5\ninitial_error = [0.01, 0.0, 0.0]\n'
                   '[task]\ncomponents = "position"\n[funnel]\nrho0 = 0.05\nrho_inf = 0.005\nl = 1.0\ndelta = 0.3\n'
                   '[controllers.PPASTDO]\n', encoding="utf-8")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ffsm.ModelWarning)
        case = load(src)
        direct = ffsm.ets_vii(**({"source": source} if source else {}), balance_inertia=balance) \
            if name == "ets_vii" else ffsm.spart_chaser()
    assert case.nominal.n == (6 if name == "ets_vii" else 7)
    assert case.nominal.name == direct.name
    for a, b in zip(case.nominal.bodies, direct.bodies, strict=True):
        np.testing.assert_array_equal(a.inertia, b.inertia)
        np.testing.assert_array_equal(a.placement, b.placement)
    if name == "ets_vii":
        expected = {None: 3, "trm": 3, "onorbitros": 1}[source]
        assert len(case.nominal.warnings) == expected
        assert all(("balanced" in w) == balance for w in case.nominal.warnings)


def test_a_source_needs_a_builtin_that_has_several(tmp_path):
    from ffsm.errors import ScenarioError
    from ffsm.scenario import load

    src = tmp_path / "s.toml"
    src.write_text('[model]\nbuiltin = "spart_chaser"\nsource = "trm"\n[initial]\ntheta = [0.0, 0.0]\n'
                   '[trajectory]\nkind = "circle"\nradius = 0.1\nomega = 0.5\n[task]\ncomponents = "position"\n'
                   '[funnel]\nrho0 = 0.05\nrho_inf = 0.005\nl = 1.0\ndelta = 0.3\n[controllers.PPASTDO]\n',
                   encoding="utf-8")
    with pytest.raises(ScenarioError) as exc:
        load(src)
    msg = str(exc.value)
    assert "\n" not in msg and "s.toml" in msg and "source = 'trm'" in msg and "builtin = 'ets_vii'" in msg
    assert "builtin = 'spart_chaser'" in msg


def test_the_ets_vii_pages_numbers_are_the_ones_its_script_computes():
    """docs/ets_vii.md's "What the differences do" is what tools/ets_vii_numbers.py writes (bMSd's M*₅₅ at the
    start, 1.5646, once printed 1.57, now 1.56), and the diagonal it prints is ffsm's own."""
    import importlib.util
    from pathlib import Path

    root = Path(__file__).parents[1]
    spec = importlib.util.spec_from_file_location("ets_vii_numbers", root / "tools" / "ets_vii_numbers.py")
    tool = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tool)
    arms = tool.models()
    diag = tool.start_diagonals(arms)
    assert diag["bmsd"][4] == pytest.approx(1.5646, abs=5e-5)
    page = (root / "docs" / "ets_vii.md").read_text(encoding="utf-8")
    held = page[page.index(tool.START):page.index(tool.END) + len(tool.END)]
    assert held == tool.section(arms)
    assert "3.65, 1.56, 0.259) for bMSd" in " ".join(held.split())
