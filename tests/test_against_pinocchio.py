"""ffsm's algorithms against Pinocchio on the same URDF (THEORY §3–5: all agree to ~1e-9).

Cases: benchmark P2 written with ``to_urdf``, 24 random trees of 1–12 joints
(:func:`ffsm.testing.random_tree_urdf`, with extra tool frames, some on merged
fixed links and with offsets) and a Franka Emika Panda on a satellite
(:func:`ffsm.testing.known_arm_urdf`). Errors are norm-wise relative,
‖a − b‖ ≤ 1e-9 · max(1, ‖b‖).
"""

from __future__ import annotations

import functools
import zlib

import numpy as np
import pytest

pin = pytest.importorskip("pinocchio")

import ffsm  # noqa: E402
from ffsm.model.urdf import load_urdf_string, to_urdf  # noqa: E402
from ffsm.testing import KNOWN_ARM_TOOLS, known_arm_urdf, random_tree_urdf  # noqa: E402
from pinocchio_bridge import PinBridge, random_state, rel_err  # noqa: E402

TOL = 1e-9
N_STATES = 3
MAX_ERR: dict[str, float] = {}


def check(what: str, a, b) -> None:
    e = rel_err(a, b)
    MAX_ERR[what] = max(MAX_ERR.get(what, 0.0), e)
    assert e <= TOL, f"{what}: relative error {e:.3e} > {TOL:g}"


@pytest.fixture(scope="module", autouse=True)
def _report_errors():
    yield
    if MAX_ERR:
        print("\nmax relative errors against Pinocchio:")
        for k in sorted(MAX_ERR):
            print(f"  {k:22s} {MAX_ERR[k]:.2e}")


def _random_tools(seed: int, xml: str) -> dict:
    """Tool frames on random links of a random tree (merged fixed links included), random offsets."""
    rng = np.random.default_rng(1000 + seed)
    links = sorted(load_urdf_string(xml).frame_names)
    tools = {}
    for k in range(2):
        link = links[int(rng.integers(len(links)))]
        q = rng.normal(size=4)
        tools[f"tcp{k}"] = (link, _pose_from_quat(q / np.linalg.norm(q), rng.uniform(-0.3, 0.3, 3)))
    fixed = [ln for ln in links if ln.startswith("fixed_link")]
    if fixed:
        g = np.eye(4)
        g[:3, 3] = (0.1, -0.2, 0.05)
        tools["on_merged"] = (fixed[0], g)
    return tools


def _pose_from_quat(qxyzw, p) -> np.ndarray:
    x, y, z, w = qxyzw
    g = np.eye(4)
    g[:3, :3] = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ]
    g[:3, 3] = p
    return g


def _random_case(seed: int):
    n = 1 + seed % 12
    flags = dict(prismatic=seed % 3 != 1, fixed=seed % 4 != 3, branches=seed % 5 != 4)
    xml = random_tree_urdf(seed, n, **flags)
    return xml, _random_tools(seed, xml)


CASES = ["P2", "panda"] + [f"tree{s}" for s in range(24)]


@functools.cache
def case(name: str, gravity: tuple | None = None):
    """(ffsm model, Pinocchio bridge, states) of a named case."""
    if name == "P2":
        xml, tools = to_urdf(ffsm.planar_2dof()), None
    elif name == "panda":
        xml, tools = known_arm_urdf(), KNOWN_ARM_TOOLS
    else:
        xml, tools = _random_case(int(name[4:]))
    model = load_urdf_string(xml, tools=tools, gravity=gravity)
    bridge = PinBridge(xml, model, tools=tools, gravity=gravity)
    rng = np.random.default_rng(zlib.crc32(name.encode()))
    states = [random_state(rng, model) for _ in range(N_STATES)]
    taus = [rng.normal(size=model.n) for _ in range(N_STATES)]
    accs = [rng.normal(size=model.nv) for _ in range(N_STATES)]
    return model, bridge, states, taus, accs


def test_random_trees_cover_the_ground():
    """At least 20 random trees, 1 to 12 joints, all joint kinds, fixed links with and without mass."""
    kinds = set()
    sizes = set()
    massless_fixed = 0
    continuous = 0
    for name in CASES[2:]:
        model, br, _, _, _ = case(name)
        continuous += br.q_size.count(2)  # Pinocchio's (cos θ, sin θ) joints
        sizes.add(model.n)
        kinds.update(b.joint_type for b in model.bodies[1:])
        massless_fixed += sum(1 for f in model.frames if f.name.startswith("fixed_link"))
    assert len(CASES) - 2 >= 20
    assert sizes == set(range(1, 13))
    assert kinds == {"revolute", "prismatic"}
    assert massless_fixed > 0 and continuous > 0


@pytest.mark.parametrize("name", CASES)
def test_mass_matrix(name):
    model, br, states, _, _ = case(name)
    for q, _ in states:
        check("H", ffsm.mass_matrix(model, q), br.mass_matrix(q))


@pytest.mark.parametrize("name", CASES)
def test_bias_and_inverse_dynamics(name):
    model, br, states, _, accs = case(name)
    for (q, v), a in zip(states, accs, strict=True):
        check("c", ffsm.bias_force(model, q, v), br.rnea(q, v, np.zeros(model.nv)))
        check("rnea", ffsm.inverse_dynamics(model, q, v, a), br.rnea(q, v, a))


@pytest.mark.parametrize("name", CASES)
def test_forward_dynamics(name):
    model, br, states, taus, _ = case(name)
    for (q, v), tau in zip(states, taus, strict=True):
        check("aba", ffsm.forward_dynamics(model, q, v, tau), br.aba(q, v, tau))


@pytest.mark.parametrize("name", CASES)
def test_frame_poses(name):
    model, br, states, _, _ = case(name)
    for q, _ in states:
        for f in model.frame_names:
            check("pose", ffsm.frame_pose(model, q, f), br.frame_pose(q, f))


@pytest.mark.parametrize("name", CASES)
def test_frame_jacobians_local(name):
    model, br, states, _, _ = case(name)
    for q, _ in states:
        for f in model.frame_names:
            check("J", ffsm.frame_jacobian(model, q, f), br.frame_jacobian(q, f))


@pytest.mark.parametrize("name", CASES)
def test_frame_drift(name):
    model, br, states, _, _ = case(name)
    for q, v in states:
        for f in model.frame_names:
            check("Jdot_v", ffsm.frame_drift(model, q, v, f), br.frame_drift(q, v, f))


@pytest.mark.parametrize("name", CASES)
def test_momentum(name):
    model, br, states, _, _ = case(name)
    for q, v in states:
        check("momentum", ffsm.momentum(model, q, v), br.momentum(q, v))


@pytest.mark.parametrize("name", CASES)
def test_generalized_jacobian_and_drift(name):
    model, br, states, _, _ = case(name)
    rng = np.random.default_rng(7)
    frames = [model.body_names[-1]] + model.tool_names
    for q, _ in states:
        psi = rng.normal(size=6) * 5.0
        for f in frames:
            Jg, d0 = ffsm.generalized_jacobian(model, q, f)
            Jg_ref, _ = br.generalized_jacobian(q, f)
            check("J_g", Jg, Jg_ref)
            assert np.all(d0 == 0.0)
            Jg2, drift = ffsm.generalized_jacobian(model, q, f, momentum=psi)
            _, drift_ref = br.generalized_jacobian(q, f, psi)
            check("J_g", Jg2, Jg_ref)
            check("J_g drift", drift, drift_ref)


@pytest.mark.parametrize("name", CASES)
def test_generalized_inertia(name):
    model, br, states, _, _ = case(name)
    for q, _ in states:
        check("M*", ffsm.generalized_inertia(model, q), br.generalized_inertia(q))


@pytest.mark.parametrize("name", CASES)
def test_integrate(name):
    model, br, states, _, _ = case(name)
    for q, v in states:
        for dt in (1e-3, 0.37):
            got = br.q(ffsm.integrate(model, q, v, dt))
            ref = br.integrate(q, v, dt)
            check("integrate p", got[:3], ref[:3])
            # the quaternion is defined up to its sign: compare rotations
            check("integrate R", pin.Quaternion(got[3:7]).matrix(), pin.Quaternion(ref[3:7]).matrix())
            check("integrate Θ", got[7:], ref[7:])


@pytest.mark.parametrize("name", ["P2", "panda", "tree5", "tree11", "tree16"])
def test_gravity(name):
    g = (0.0, 0.0, -9.81)
    model, br, states, taus, accs = case(name, gravity=g)
    assert np.array_equal(model.gravity, g)
    for (q, v), tau, a in zip(states, taus, accs, strict=True):
        check("rnea (gravity)", ffsm.inverse_dynamics(model, q, v, a), br.rnea(q, v, a))
        check("c (gravity)", ffsm.bias_force(model, q, v), br.rnea(q, v, np.zeros(model.nv)))
        check("aba (gravity)", ffsm.forward_dynamics(model, q, v, tau), br.aba(q, v, tau))


def test_known_arm_is_the_panda():
    """The real arm: 7 joints, published total arm mass, tool 0.107 + 0.1034 m past the wrist."""
    model, br, _, _, _ = case("panda")
    assert model.n == 7
    assert model.joint_names == [f"panda_joint{k}" for k in range(1, 8)]
    arm_mass = model.total_mass - 200.0 - 0.629769
    assert arm_mass == pytest.approx(4.970684 + 0.646926 + 3.228604 + 3.587895 + 1.225946 + 1.666555
                                     + 0.735522 + 0.73 + 0.03)
    g = ffsm.frame_pose(model, model.neutral(), "tool")
    # at Θ = 0 the Panda's flange points down, 0.088 m out from the column
    z = 0.6 + 0.333 + 0.316 + 0.384 - 0.107 - 0.1034
    np.testing.assert_allclose(g[:3, 3], [0.088, 0.0, z], atol=1e-12)
    np.testing.assert_allclose(g, br.frame_pose(model.neutral(), "tool"), atol=1e-12)
