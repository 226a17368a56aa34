"""The built-in classic space robots (THEORY §13a): ETS-VII and the 7-joint arm on a SPART chaser.

Their masses, inertias and joint placements against the cited tables (copied here from the
sources the builders cite, not from the builders), ETS-VII's inconsistent links loading with a
warning or balanced on request, the SPART model against a URDF reading of the published file,
both against Pinocchio, and a short closed loop on each that keeps its funnel.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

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


def test_ets_vii_inconsistent_links_warn_or_balance():
    with pytest.warns(ffsm.ModelWarning) as rec:
        m = ffsm.ets_vii()
    texts = [str(r.message) for r in rec]
    assert len(texts) == 3 and len(m.warnings) == 3
    for name, gap in (("link2", -0.2720025), ("link3", -0.1818614), ("link5", -0.0422902)):
        (w,) = [t for t in texts if f"'{name}'" in t]
        assert "triangle inequality" in w
        ev = np.linalg.eigvalsh(m.bodies[int(name[-1])].inertia)
        assert ev[0] + ev[1] - ev[2] == pytest.approx(gap, abs=1e-6)
    with pytest.warns(ffsm.ModelWarning, match="inertia balanced"):
        b = ffsm.ets_vii(balance_inertia=True)
    assert len(b.warnings) == 3 and all("balanced" in w for w in b.warnings)
    for i in (2, 3, 5):
        np.testing.assert_allclose(b.bodies[i].inertia, np.eye(3) * np.trace(m.bodies[i].inertia) / 3, rtol=1e-12)
    for i in (0, 1, 4, 6):
        np.testing.assert_array_equal(b.bodies[i].inertia, m.bodies[i].inertia)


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


@pytest.mark.parametrize("build", [_ets, ffsm.spart_chaser], ids=["ets_vii", "spart_chaser"])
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
                                           (ffsm.spart_chaser, (0.0, 0.6, 0.0, -1.2, 0.0, 0.8, 0.0))],
                         ids=["ets_vii", "spart_chaser"])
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


@pytest.mark.parametrize("name, balance", [("ets_vii", True), ("spart_chaser", False)])
def test_builtin_names_in_a_scenario(tmp_path, name, balance):
    from ffsm.scenario import load

    src = (tmp_path / "s.toml")
    src.write_text(f'[model]\nbuiltin = "{name}"\nbalance_inertia = {str(balance).lower()}\n'
                   '[initial]\ntheta = [' + ", ".join(["0.1"] * (6 if name == "ets_vii" else 7)) + ']\n'
                   '[trajectory]\nkind = "circle"\nradius = 0.1\nomega = 0.5\ninitial_error = [0.01, 0.0, 0.0]\n'
                   '[task]\ncomponents = "position"\n[funnel]\nrho0 = 0.05\nrho_inf = 0.005\nl = 1.0\ndelta = 0.3\n'
                   '[controllers.PPASTDO]\n', encoding="utf-8")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ffsm.ModelWarning)
        case = load(src)
    assert case.nominal.n == (6 if name == "ets_vii" else 7)
    if name == "ets_vii":
        assert len(case.nominal.warnings) == 3 and all("balanced" in w for w in case.nominal.warnings)
