"""Model validation (THEORY §2) and the builders: P2 (§13) and POE chains / trees (seed eq. 5, §2-3).

The builder tests compare the kernels' local form g_λ(i),i(0) e^{Ŷ_i θ_i} with the
product of exponentials e^{ξ̂_1θ_1}⋯e^{ξ̂_nθ_n} g_b0,t(0) computed directly with
``scipy.linalg.expm``, and the frame Jacobian with THEORY §3's column formula and
with finite differences of ``frame_pose`` along ``integrate``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.linalg import expm
from scipy.spatial.transform import Rotation

import ffsm
from ffsm import Body, Frame, Model, ModelError
from ffsm.lie import Ad, hat6, inv_se3, log_se3


# ============================================================================ validation
def _trans(x, y=0.0, z=0.0):
    g = np.eye(4)
    g[:3, 3] = (x, y, z)
    return g


def _bodies():
    """A valid three-body tree (base, link1, link2) to break one field at a time."""
    z = np.array([0.0, 0.0, 1.0])
    return [
        Body("base", -1, "base", None, np.eye(4), np.zeros(3), 40.0, np.zeros(3), np.diag([6.0, 6.0, 6.0])),
        Body("link1", 0, "revolute", "joint1", _trans(0.5), z, 4.0, np.array([0.5, 0, 0]),
             np.diag([0.01, 0.33, 0.33])),
        Body("link2", 1, "prismatic", "joint2", _trans(1.0), np.array([1.0, 0, 0]), 3.0,
             np.array([0.5, 0, 0]), np.diag([0.01, 0.25, 0.25])),
    ]


def _frames():
    return [Frame("tool", 2, _trans(1.0))]


def _expect_error(bodies, frames=None, *needles, **model_kw) -> str:
    """Building fails with a one-line ModelError that contains every needle (case-insensitive)."""
    with pytest.raises(ModelError) as exc:
        Model(bodies, _frames() if frames is None else frames, **model_kw)
    msg = str(exc.value)
    assert isinstance(exc.value, ValueError)
    assert "\n" not in msg, f"message is not one line: {msg!r}"
    for needle in needles:
        assert needle.lower() in msg.lower(), f"{needle!r} not in {msg!r}"
    return msg


def test_valid_model_is_accepted():
    m = Model(_bodies(), _frames())
    assert m.n == 2 and m.nq == 9 and m.nv == 8
    assert m.body_names == ["base", "link1", "link2"]
    assert m.joint_names == ["joint1", "joint2"]
    assert m.default_tool == "tool"
    np.testing.assert_allclose(ffsm.frame_pose(m, m.neutral(), "tool")[:3, 3], [2.5, 0, 0], atol=1e-15)


@pytest.mark.parametrize("index", [0, 1, 2])
def test_negative_mass(index):
    b = _bodies()
    b[index].mass = -2.5
    msg = _expect_error(b, None, f"'{b[index].name}'", "mass", "-2.5", "≥ 0")
    assert "kg" in msg


def test_inertia_not_symmetric():
    b = _bodies()
    b[1].inertia = np.array([[0.3, 0.07, 0.0], [0.0, 0.3, 0.0], [0.0, 0.0, 0.3]])
    _expect_error(b, None, "'link1'", "symmetric", "0.07")


@pytest.mark.parametrize("rotated", [False, True])
def test_inertia_with_a_negative_moment_refused(rotated):
    b = _bodies()
    R = Rotation.from_rotvec([0.3, -0.2, 0.5]).as_matrix() if rotated else np.eye(3)
    b[2].inertia = R @ np.diag((1.0, 1.0, -0.5)) @ R.T
    _expect_error(b, None, "'link2'", "negative principal moment", "-0.5")


@pytest.mark.parametrize("rotated", [False, True])
def test_inertia_with_a_zero_moment_loads_with_a_warning(rotated):
    # a zero moment seen through a rotation: the computed eigenvalue is ±1e-17, so it must be
    # classed as zero (a warning), not as negative (refused), whichever sign it comes out with
    b = _bodies()
    R = Rotation.from_rotvec([0.3, -0.2, 0.5]).as_matrix() if rotated else np.eye(3)
    b[2].inertia = R @ np.diag((0.0, 1.0, 1.0)) @ R.T
    with pytest.warns(ffsm.errors.ModelWarning, match="'link2'.*zero") as rec:
        m = Model(b, _frames())
    assert len(rec) == 1 and "\n" not in str(rec[0].message)
    assert len(m.warnings) == 1 and "'link2'" in m.warnings[0]


def test_inertia_breaks_triangle_inequality():
    b = _bodies()
    R = Rotation.from_rotvec([0.1, 0.7, -0.4]).as_matrix()
    b[1].inertia = R @ np.diag([0.1, 0.2, 0.5]) @ R.T  # 0.1 + 0.2 < 0.5
    with pytest.warns(ffsm.errors.ModelWarning) as rec:
        m = Model(b, _frames())
    (w,) = m.warnings
    for needle in ("'link1'", "triangle", "0.5", "0.3"):
        assert needle in w and needle in str(rec[0].message)
    # the opt-in fix: the moments' mean, the trace kept, and said so
    with pytest.warns(ffsm.ModelWarning, match="'link1': inertia balanced"):
        fixed = m.balanced()
    np.testing.assert_allclose(fixed.bodies[1].inertia, np.eye(3) * 0.8 / 3, rtol=1e-14)
    assert any("balanced" in x and "'link1'" in x for x in fixed.warnings)
    np.testing.assert_array_equal(m.bodies[1].inertia, R @ np.diag([0.1, 0.2, 0.5]) @ R.T)  # a copy was fixed
    # the limiting case (a thin rod / flat plate, I1 + I2 = I3) is physical
    b = _bodies()
    b[1].inertia = np.diag([0.2, 0.3, 0.5])
    assert Model(b, _frames()).warnings == []


def test_base_inertia_is_checked_too():
    b = _bodies()
    b[0].inertia = np.diag([1.0, 1.0, 5.0])
    with pytest.warns(ffsm.errors.ModelWarning, match="'base'.*triangle.*5"):
        Model(b, _frames())


@pytest.mark.parametrize("index", [1, 2])
def test_zero_length_joint_axis(index):
    b = _bodies()
    b[index].axis = np.zeros(3)
    _expect_error(b, None, f"'{b[index].joint_name}'", f"'{b[index].name}'", "axis", "zero length", "0")


def test_axis_is_normalized():
    b = _bodies()
    b[1].axis = np.array([0.0, 0.0, 7.0])
    m = Model(b, _frames())
    np.testing.assert_allclose(m.arrays.S[1], [0, 0, 0, 0, 0, 1.0])


@pytest.mark.parametrize("index, parent", [(1, 1), (1, 2), (2, 2), (2, 5), (1, -1), (2, -3)])
def test_parent_not_earlier(index, parent):
    b = _bodies()
    b[index].parent = parent
    _expect_error(b, None, f"'{b[index].name}'", "parent", str(parent))


def test_body_zero_must_be_the_base():
    b = _bodies()
    b[0].parent = 0
    _expect_error(b, None, "'base'", "base")


@pytest.mark.parametrize("body", [3, 7, -1])
def test_frame_on_nonexistent_body(body):
    _expect_error(_bodies(), [Frame("tool", body, np.eye(4))], "'tool'", "does not exist", str(body))


def test_unknown_joint_type():
    b = _bodies()
    b[2].joint_type = "spherical"
    _expect_error(b, None, "'joint2'", "'link2'", "'spherical'")


def test_duplicate_body_names():
    b = _bodies()
    b[2].name = "link1"
    _expect_error(b, None, "'link1'", "twice")


def test_duplicate_joint_names():
    b = _bodies()
    b[2].joint_name = "joint1"
    _expect_error(b, None, "joint1", "unique")


@pytest.mark.parametrize("clash", ["link2", "base"])
def test_frame_name_clashes_with_body(clash):
    _expect_error(_bodies(), [Frame(clash, 2, np.eye(4))], f"'{clash}'", "already used")


def test_duplicate_frame_names():
    frames = [Frame("tool", 2, np.eye(4)), Frame("tool", 1, np.eye(4))]
    _expect_error(_bodies(), frames, "'tool'", "already used")


BAD = [math.nan, math.inf, -math.inf]


def _bad_label(x: float) -> str:
    return "nan" if math.isnan(x) else "inf"


@pytest.mark.parametrize("bad", BAD)
@pytest.mark.parametrize("index", [0, 2])
def test_non_finite_mass(index, bad):
    b = _bodies()
    b[index].mass = bad
    _expect_error(b, None, f"'{b[index].name}'", "mass", _bad_label(bad))


@pytest.mark.parametrize("bad", BAD)
@pytest.mark.parametrize("k", [0, 2])
def test_non_finite_com(k, bad):
    b = _bodies()
    b[1].com = np.array([0.5, 0.0, 0.0])
    b[1].com[k] = bad
    _expect_error(b, None, "'link1'", "centre of mass", _bad_label(bad))


@pytest.mark.parametrize("bad", BAD)
@pytest.mark.parametrize("entry", [(0, 0), (1, 2)])
def test_non_finite_inertia(entry, bad):
    b = _bodies()
    b[2].inertia = np.diag([0.01, 0.25, 0.25])
    b[2].inertia[entry] = bad
    _expect_error(b, None, "'link2'", "inertia", _bad_label(bad))


@pytest.mark.parametrize("bad", BAD)
@pytest.mark.parametrize("entry", [(0, 3), (1, 1)])
def test_non_finite_placement(entry, bad):
    b = _bodies()
    b[1].placement = _trans(0.5)
    b[1].placement[entry] = bad
    _expect_error(b, None, "'joint1'", "'link1'", "placement", _bad_label(bad))


@pytest.mark.parametrize("bad", BAD)
def test_non_finite_frame_offset(bad):
    off = _trans(1.0)
    off[2, 3] = bad
    _expect_error(_bodies(), [Frame("tool", 2, off)], "'tool'", "offset", _bad_label(bad))


@pytest.mark.parametrize("bad", BAD)
@pytest.mark.parametrize("index", [1, 2])
def test_non_finite_axis(index, bad):
    b = _bodies()
    b[index].axis = np.array([0.0, bad, 1.0])
    _expect_error(b, None, f"'{b[index].joint_name}'", "axis", _bad_label(bad))


@pytest.mark.parametrize("bad", BAD)
def test_non_finite_gravity(bad):
    _expect_error(_bodies(), None, "gravity", _bad_label(bad), gravity=np.array([0.0, 0.0, bad]))


def test_placement_that_is_not_a_rotation():
    b = _bodies()
    b[2].placement = np.diag([1.0, 1.0, -1.0, 1.0])  # a reflection
    _expect_error(b, None, "'joint2'", "rotation")


# ============================================================================ P2 builder
def test_planar_2dof_tool_at_reference():
    m = ffsm.planar_2dof()
    assert m.n == 2 and m.default_tool == "tool"
    assert m.total_mass == pytest.approx(47.0)
    g = ffsm.frame_pose(m, m.configuration([0.0, 0.0]), "tool")
    np.testing.assert_allclose(g, _trans(2.5), atol=1e-15)
    # a right angle at either joint, in the plane
    np.testing.assert_allclose(ffsm.frame_pose(m, m.configuration([np.pi / 2, 0]))[:3, 3], [0.5, 2.0, 0],
                               atol=1e-14)
    np.testing.assert_allclose(ffsm.frame_pose(m, m.configuration([0, -np.pi / 2]))[:3, 3], [1.5, -1.0, 0],
                               atol=1e-14)


def test_planar_2dof_parameters_are_used():
    kw = dict(m0=30.0, I0=(5.0, 6.0, 7.0), mount=0.3, m1=5.0, l1=0.7, c1=0.2, I1=(0.02, 0.4, 0.41),
              m2=2.0, l2=1.2, c2=0.9, I2=(0.03, 0.2, 0.2))
    m = ffsm.planar_2dof(**kw)
    assert m.total_mass == pytest.approx(37.0)
    th = np.array([0.4, -1.1])
    base_p, base_q = np.array([1.0, -2.0, 0.5]), Rotation.from_rotvec([0.2, 0.1, -0.3]).as_quat()
    q = m.configuration(th, base_p, base_q)
    g_ib0 = ffsm.frame_pose(m, q, "base")
    np.testing.assert_allclose(g_ib0[:3, :3], Rotation.from_quat(base_q).as_matrix(), atol=1e-15)
    np.testing.assert_allclose(g_ib0[:3, 3], base_p, atol=1e-15)
    # planar geometry in the base frame: joint 1 at mount, joint 2 at mount + l1 e^{iθ1}, tip beyond
    c1, s1, c12, s12 = np.cos(th[0]), np.sin(th[0]), np.cos(th.sum()), np.sin(th.sum())
    tip_b0 = np.array([0.3 + 0.7 * c1 + 1.2 * c12, 0.7 * s1 + 1.2 * s12, 0.0])
    g_t = ffsm.frame_pose(m, q, "tool")
    np.testing.assert_allclose(g_t[:3, 3], g_ib0[:3, :3] @ tip_b0 + base_p, atol=1e-14)
    np.testing.assert_allclose(g_ib0[:3, :3].T @ g_t[:3, :3],
                               Rotation.from_rotvec([0, 0, th.sum()]).as_matrix(), atol=1e-14)
    # masses, CoMs and inertias reach the dynamics: H_bb's linear block is the total mass,
    # and its coupling block is −m_tot ĉ with c the system CoM in the base frame
    H = ffsm.mass_matrix(m, q)
    np.testing.assert_allclose(H[:3, :3], 37.0 * np.eye(3), atol=1e-12)
    com1 = np.array([0.3 + 0.2 * c1, 0.2 * s1, 0.0])
    com2 = np.array([0.3 + 0.7 * c1 + 0.9 * c12, 0.7 * s1 + 0.9 * s12, 0.0])
    c_sys = (5.0 * com1 + 2.0 * com2) / 37.0
    np.testing.assert_allclose(H[:3, 3:6], -37.0 * np.array([[0, -c_sys[2], c_sys[1]], [c_sys[2], 0, -c_sys[0]],
                                                            [-c_sys[1], c_sys[0], 0]]), atol=1e-12)
    np.testing.assert_allclose(m.bodies[2].inertia, np.diag(kw["I2"]))
    np.testing.assert_allclose(m.bodies[0].inertia, np.diag(kw["I0"]))


def test_planar_2dof_rejects_bad_parameters():
    with pytest.raises(ModelError, match="link1"):
        ffsm.planar_2dof(m1=-1.0)
    with pytest.raises(ModelError, match="link2.*negative"):
        ffsm.planar_2dof(I2=(0.01, -0.01, 0.25))
    with pytest.warns(ffsm.ModelWarning, match="link2.*triangle"):
        ffsm.planar_2dof(I2=(0.01, 0.01, 0.25))


# ============================================================================ POE builder
def random_poe_data(rng, n=6, parents=None, prismatic=()):
    """Random POE data in the base frame at Θ = 0: unit twists, CoM poses, masses, inertias."""
    twists = np.empty((n, 6))
    for i in range(n):
        if i in prismatic:
            v = rng.normal(size=3)
            twists[i] = np.r_[v / np.linalg.norm(v), 0.0, 0.0, 0.0]
        else:
            w = rng.normal(size=3)
            w /= np.linalg.norm(w)
            p = rng.uniform(-1.0, 1.0, 3)
            twists[i] = np.r_[-np.cross(w, p), w]  # ξ = [−ω × q; ω]
    com_poses, inertias = [], []
    for _ in range(n):
        g = np.eye(4)
        g[:3, :3] = Rotation.random(random_state=rng).as_matrix()
        g[:3, 3] = rng.uniform(-1.5, 1.5, 3)
        com_poses.append(g)
        Rm = Rotation.random(random_state=rng).as_matrix()
        inertias.append(Rm @ np.diag(rng.uniform(1.0, 1.9, 3) * 0.1) @ Rm.T)  # triangle holds
    masses = rng.uniform(0.5, 5.0, n)
    return dict(base_mass=50.0, base_inertia=np.diag(rng.uniform(5.0, 9.0, 3)), twists=twists,
                com_poses=com_poses, masses=masses, inertias=inertias, parents=parents)


def _random_pose(rng):
    g = np.eye(4)
    g[:3, :3] = Rotation.random(random_state=rng).as_matrix()
    g[:3, 3] = rng.uniform(-2.0, 2.0, 3)
    return g


def build(rng, n=6, parents=None, prismatic=(), tool_bodies=None):
    """A POE model with tools 'tool<k>' on the given bodies (random poses) and 'com<k>' on every CoM."""
    data = random_poe_data(rng, n, parents, prismatic)
    tool_bodies = [n] if tool_bodies is None else tool_bodies
    tools = {f"tool{k}": (k, _random_pose(rng)) for k in tool_bodies}
    tools.update({f"com{k}": (k, data["com_poses"][k - 1]) for k in range(1, n + 1)})
    model = ffsm.serial_chain_poe(tools=tools, **data)
    return model, data, tools


def _path(parents, k):
    """Bodies from the base to body k (1-based), in order."""
    out = []
    while k > 0:
        out.append(k)
        k = k - 1 if parents is None else parents[k - 1]
    return out[::-1]


def _random_q(rng, model):
    theta = rng.uniform(-np.pi, np.pi, model.n)
    return model.configuration(theta, rng.uniform(-3, 3, 3), Rotation.random(random_state=rng).as_quat())


def _g_ib0(q):
    g = np.eye(4)
    g[:3, :3] = Rotation.from_quat(q[3:7]).as_matrix()
    g[:3, 3] = q[:3]
    return g


def _poe(data, k, theta):
    """e^{ξ̂_1θ_1}⋯e^{ξ̂_kθ_k} along the path to body k, and the partial products before each joint."""
    g = np.eye(4)
    before = {}
    for j in _path(data["parents"], k):
        before[j] = g.copy()
        g = g @ expm(hat6(data["twists"][j - 1]) * theta[j - 1])
    return g, before


CASES = {
    "chain": dict(),
    "tree": dict(parents=[0, 1, 2, 1, 4, 0], tool_bodies=[3, 5, 6]),
    "prismatic": dict(prismatic=(1, 4), tool_bodies=[6, 3]),
    "tree_prismatic": dict(parents=[0, 0, 1, 2, 2, 3], prismatic=(0, 3, 5), tool_bodies=[4, 5, 6]),
}


@pytest.mark.parametrize("case", list(CASES))
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_serial_chain_poe_matches_product_of_exponentials(case, seed):
    rng = np.random.default_rng(100 * seed + len(case))
    model, data, tools = build(rng, **CASES[case])
    assert model.n == 6
    if "prismatic" in case:
        assert sum(b.joint_type == "prismatic" for b in model.bodies) == len(CASES[case]["prismatic"])
    worst = 0.0
    for _ in range(4):
        q = _random_q(rng, model)
        theta = q[7:]
        for name, (k, g0) in tools.items():
            expected = _g_ib0(q) @ _poe(data, k, theta)[0] @ g0  # seed eq. (4)-(5)
            got = ffsm.frame_pose(model, q, name)
            worst = max(worst, np.abs(got - expected).max())
    assert worst < 1e-12
    # and at Θ = 0 with the base at the origin, every frame sits at its reference pose
    for name, (_, g0) in tools.items():
        np.testing.assert_allclose(ffsm.frame_pose(model, model.neutral(), name), g0, atol=1e-14)


@pytest.mark.parametrize("case", list(CASES))
@pytest.mark.parametrize("seed", [0, 1])
def test_frame_jacobian_matches_theory_columns(case, seed):
    rng = np.random.default_rng(7 + 10 * seed + len(case))
    model, data, tools = build(rng, **CASES[case])
    for _ in range(3):
        q = _random_q(rng, model)
        theta = q[7:]
        for name, (k, g0) in tools.items():
            P, before = _poe(data, k, theta)
            g_b0t = P @ g0  # g_b0,t(Θ)
            Ad_t_inv = Ad(inv_se3(g_b0t))
            J = ffsm.frame_jacobian(model, q, name)
            assert J.shape == (6, model.nv)
            np.testing.assert_allclose(J[:, :6], Ad_t_inv, atol=1e-12)  # J_b = Ad_{g_b0,t⁻¹}
            for j in range(1, model.n + 1):
                col = J[:, 5 + j]
                if j in before:
                    xi_prime = Ad(before[j]) @ data["twists"][j - 1]  # ξ'_j (THEORY §3)
                    np.testing.assert_allclose(col, Ad_t_inv @ xi_prime, atol=1e-12)
                else:
                    np.testing.assert_array_equal(col, np.zeros(6))  # joint not on the path


@pytest.mark.parametrize("case", ["chain", "tree_prismatic"])
def test_frame_jacobian_matches_finite_differences(case):
    rng = np.random.default_rng(42 + len(case))
    model, _, tools = build(rng, **CASES[case])
    h = 1e-6
    worst = 0.0
    for _ in range(3):
        q = _random_q(rng, model)
        for name in tools:
            g = ffsm.frame_pose(model, q, name)
            g_inv = inv_se3(g)
            J = ffsm.frame_jacobian(model, q, name)
            for k in range(model.nv):
                e = np.zeros(model.nv)
                e[k] = h
                gp = ffsm.frame_pose(model, ffsm.integrate(model, q, e), name)
                gm = ffsm.frame_pose(model, ffsm.integrate(model, q, -e), name)
                fd = (log_se3(g_inv @ gp) - log_se3(g_inv @ gm)) / (2 * h)
                err = np.abs(fd - J[:, k]).max()
                worst = max(worst, err)
                assert err < 1e-6 * max(1.0, np.abs(J[:, k]).max()), (name, k, err)
    assert worst > 0.0  # the comparison ran on real numbers


def test_twist_of_frame_is_jacobian_times_velocity():
    rng = np.random.default_rng(5)
    model, _, tools = build(rng, **CASES["tree"])
    q = _random_q(rng, model)
    v = rng.normal(size=model.nv)
    for name in [*tools, *model.body_names]:
        np.testing.assert_allclose(ffsm.frame_twist(model, q, v, name), ffsm.frame_jacobian(model, q, name) @ v,
                                   atol=1e-12)


def test_serial_chain_poe_rejects_bad_input():
    rng = np.random.default_rng(3)
    data = random_poe_data(rng, 3)
    bad = dict(data, twists=data["twists"] * np.r_[1, 1, 1, 2, 2, 2])  # |ω| = 2
    with pytest.raises(ModelError, match="joint1"):
        ffsm.serial_chain_poe(**bad)
    pitched = data["twists"].copy()
    pitched[1, :3] += 0.3 * pitched[1, 3:]  # ω·v ≠ 0
    with pytest.raises(ModelError, match="joint2.*pitch"):
        ffsm.serial_chain_poe(**dict(data, twists=pitched))
    with pytest.raises(ModelError, match="masses"):
        ffsm.serial_chain_poe(**dict(data, masses=data["masses"][:2]))
    with pytest.raises(ModelError, match="'t'.*4"):
        ffsm.serial_chain_poe(tools={"t": (4, np.eye(4))}, **data)
    with pytest.raises(ModelError, match="link2.*parent 2"):
        ffsm.serial_chain_poe(**dict(data, parents=[0, 2, 1]))
    with pytest.raises(ModelError, match="link3"):
        ffsm.serial_chain_poe(**dict(data, masses=[1.0, 1.0, -1.0]))
