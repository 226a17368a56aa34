"""Mimic joints and a massless link between two joints (THEORY §2, §2a), against Pinocchio 4.

The model is :func:`ffsm.testing.gripper_arm_urdf`: a satellite, a shoulder whose two
joints meet in a link with no ``<inertial>``, an elbow, and a gripper whose fingers follow
one drive joint with multipliers −0.8 and 3 and offsets 0.01 and −0.2. Both readings are
checked against Pinocchio's corresponding one — ``mimic="coupled"`` (ffsm's default)
against ``buildModelFromXML(..., mimic=True)``, ``mimic="independent"`` against its
default — for every quantity of the public surface; then the coupling itself, the
controller's tool dynamics, free motion (energy and momentum kept) and a closed loop with
a built-in controller on the coupled model.
"""

from __future__ import annotations

import numpy as np
import pytest

pin = pytest.importorskip("pinocchio")

import ffsm  # noqa: E402
from ffsm.algorithms.mimic import mimic_of  # noqa: E402
from ffsm.control.kernels import tool_dynamics, tool_dynamics_workspace, tool_dynamics_ws  # noqa: E402
from ffsm.model.urdf import load_urdf_string, to_urdf  # noqa: E402
from ffsm.sim.integrator import rkmk4_step  # noqa: E402
from ffsm.testing import GRIPPER_ARM_TOOLS, gripper_arm_urdf  # noqa: E402
from pinocchio_bridge import PinBridge, random_state, rel_err  # noqa: E402

TOL = 1e-9
XML = gripper_arm_urdf()


def check(what: str, a, b, tol: float = TOL) -> None:
    e = rel_err(a, b)
    assert e <= tol, f"{what}: relative error {e:.3e} > {tol:g}"


@pytest.fixture(scope="module", params=["coupled", "independent"])
def reading(request):
    model = load_urdf_string(XML, tools=GRIPPER_ARM_TOOLS, mimic=request.param)
    return model, PinBridge(XML, model, tools=GRIPPER_ARM_TOOLS, mimic=request.param == "coupled")


def test_the_two_readings():
    coupled = load_urdf_string(XML, tools=GRIPPER_ARM_TOOLS)
    independent = load_urdf_string(XML, tools=GRIPPER_ARM_TOOLS, mimic="independent")
    assert coupled.joint_names == ["shoulder_yaw", "shoulder_pitch", "elbow", "finger_a"]
    assert (coupled.n, coupled.nq, coupled.nv) == (4, 11, 10)
    assert coupled.mimic_joints == {"finger_b": ("finger_a", -0.8, 0.01), "tip_b": ("finger_a", 3.0, -0.2)}
    assert independent.n == 6 and independent.mimic_joints == {}
    assert coupled.bodies[1].name == "shoulder_virtual" and coupled.bodies[1].mass == 0.0
    assert coupled.warnings == []


def test_against_pinocchio(reading):
    model, br = reading
    rng = np.random.default_rng(7)
    for _ in range(4):
        q, v = random_state(rng, model)
        a = rng.normal(size=model.nv)
        tau = rng.normal(size=model.n)
        psi = rng.normal(size=6)
        check("H", ffsm.mass_matrix(model, q), br.mass_matrix(q))
        check("c", ffsm.bias_force(model, q, v), br.rnea(q, v, np.zeros(model.nv)))
        check("rnea", ffsm.inverse_dynamics(model, q, v, a), br.rnea(q, v, a))
        check("forward dynamics", ffsm.forward_dynamics(model, q, v, tau), br.aba(q, v, tau))
        check("momentum", ffsm.momentum(model, q, v), br.momentum(q, v))
        check("M*", ffsm.generalized_inertia(model, q), br.generalized_inertia(q))
        for frame in model.frame_names:
            check(f"pose {frame}", ffsm.frame_pose(model, q, frame), br.frame_pose(q, frame))
            J = ffsm.frame_jacobian(model, q, frame)
            check(f"J {frame}", J, br.frame_jacobian(q, frame))
            check(f"twist {frame}", ffsm.frame_twist(model, q, v, frame), J @ v)
            check(f"drift {frame}", ffsm.frame_drift(model, q, v, frame), br.frame_drift(q, v, frame))
            Jg, drift = ffsm.generalized_jacobian(model, q, frame, momentum=psi)
            Jg_p, drift_p = br.generalized_jacobian(q, frame, psi)
            check(f"J_g {frame}", Jg, Jg_p)
            check(f"J_g drift {frame}", drift, drift_p)


def test_out_arrays_and_bad_input_on_the_mimic_path():
    model = load_urdf_string(XML, tools=GRIPPER_ARM_TOOLS)
    q, v = random_state(np.random.default_rng(1), model)
    # the fast path refuses the mimic layout before it writes anything: repeated calls agree and the
    # coordinate map at the end of model.packed stays as built
    tail = model.packed.floats[model.packed_tree.floats.size:].copy()
    first = [ffsm.inverse_dynamics(model, q, v, v), ffsm.forward_dynamics(model, q, v, np.ones(model.n))]
    for _ in range(2):
        again = [ffsm.inverse_dynamics(model, q, v, v), ffsm.forward_dynamics(model, q, v, np.ones(model.n))]
        for x, y in zip(first, again, strict=True):
            np.testing.assert_array_equal(x, y)
    np.testing.assert_array_equal(model.packed.floats[model.packed_tree.floats.size:], tail)
    H = np.empty((model.nv, model.nv))
    assert ffsm.mass_matrix(model, q, out=H) is H
    np.testing.assert_array_equal(H, ffsm.mass_matrix(model, q))
    out = np.empty(model.nv)
    assert ffsm.forward_dynamics(model, q, v, np.ones(model.n), out=out) is out
    # the tree's own sizes are refused, not silently used
    qx = np.zeros(len(model.bodies) + 6)
    qx[6] = 1.0
    with pytest.raises(ffsm.ModelError, match=r"q has shape \(13,\), expected \(11,\)"):
        ffsm.frame_pose(model, qx, "tool")
    with pytest.raises(ffsm.ModelError, match="out is a ndarray"):
        ffsm.mass_matrix(model, q, out=np.empty((12, 12)))


def test_the_coupling_is_the_tree_at_the_expanded_coordinates():
    """The coupled model at q is the independent one at θ_i = m_i Θ[c_i] + o_i, with H = Gᵀ H_tree G."""
    coupled = load_urdf_string(XML, tools=GRIPPER_ARM_TOOLS)
    tree = load_urdf_string(XML, tools=GRIPPER_ARM_TOOLS, mimic="independent")
    assert tree.joint_names == [b.joint_name for b in coupled.bodies[1:]]
    q, v = random_state(np.random.default_rng(3), coupled)
    fa = q[7 + coupled.joint_names.index("finger_a")]
    qx = np.concatenate([q[:7], q[7:10], [fa, -0.8 * fa + 0.01, 3.0 * fa - 0.2]])
    G = coupled.coords.G
    for frame in coupled.frame_names:
        np.testing.assert_allclose(ffsm.frame_pose(coupled, q, frame), ffsm.frame_pose(tree, qx, frame), atol=1e-15)
    np.testing.assert_allclose(ffsm.mass_matrix(coupled, q), G.T @ ffsm.mass_matrix(tree, qx) @ G, atol=1e-14)
    # tip_b turns about finger_b's z by 3 Θ_fa − 0.2
    rel = np.linalg.inv(ffsm.frame_pose(coupled, q, "finger_b")) @ ffsm.frame_pose(coupled, q, "tip_b")
    th = 3.0 * fa - 0.2
    np.testing.assert_allclose(rel[:2, :2], [[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]], atol=1e-15)


def test_tool_dynamics_with_mimic_joints():
    """The controller's V̇_t = a_t + A_t τ: A_t = J H⁻¹[0; I], a_t = −J H⁻¹ c + J̇ν (THEORY §5), from the
    public algorithms (checked against Pinocchio above), with gravity on."""
    model = load_urdf_string(XML, tools=GRIPPER_ARM_TOOLS, gravity=[0.0, 0.0, -9.81])
    a = model.arrays
    body, off = model.frame("tool")
    rng = np.random.default_rng(5)
    for _ in range(3):
        q, v = random_state(rng, model)
        Vt, a_t, A_t = tool_dynamics(a.parent, a.jtype, a.placement, a.S, a.I6, a.gravity, q, v, body, off, a.mimic)
        J = ffsm.frame_jacobian(model, q, "tool")
        H = ffsm.mass_matrix(model, q)
        c = ffsm.bias_force(model, q, v)
        check("V_t", Vt, J @ v)
        check("A_t", A_t, J @ np.linalg.solve(H, np.vstack([np.zeros((6, model.n)), np.eye(model.n)])))
        check("a_t", a_t, -J @ np.linalg.solve(H, c) + ffsm.frame_drift(model, q, v, "tool"))
        # and V̇_t for a τ is the frame's acceleration under the forward dynamics
        tau = rng.normal(size=model.n)
        nud = ffsm.forward_dynamics(model, q, v, tau)
        check("V̇_t", a_t + A_t @ tau, J @ nud + ffsm.frame_drift(model, q, v, "tool"))
        # the workspace form leaves chol(M*) for the controller's kinematic conditioning test (THEORY §4–6)
        ws = tool_dynamics_workspace(len(model.bodies), model.n)
        out = np.empty(6), np.empty(6), np.empty((6, model.n))
        tool_dynamics_ws(a.parent, a.jtype, a.placement, a.S, a.I6, a.gravity, q, v, body, off, *out, ws,
                         mimic_of(a.mimic, model.nv))
        check("A_t (ws)", out[2], A_t)
        assert np.all(np.triu(ws[2], 1) == 0.0)  # a lower triangular factor
        check("chol(M*) chol(M*)ᵀ", ws[2] @ ws[2].T, ffsm.generalized_inertia(model, q))


def test_free_motion_keeps_energy_and_momentum():
    """No torque, no gravity: RKMK4 on the coupled model keeps T and h_I (the mimic constraints do no work)."""
    model = load_urdf_string(XML, tools=GRIPPER_ARM_TOOLS)
    a = model.arrays
    q, v = random_state(np.random.default_rng(11), model)
    T0, h0 = ffsm.kinetic_energy(model, q, v), ffsm.momentum(model, q, v)
    tau, fb = np.zeros((3, model.n)), np.zeros((3, 6))
    for _ in range(400):
        q, v = rkmk4_step(a.parent, a.jtype, a.placement, a.S, a.I6, a.gravity, q, v, tau, fb, 2.5e-3, a.mimic)
    assert abs(ffsm.kinetic_energy(model, q, v) - T0) < 1e-8 * T0
    np.testing.assert_allclose(ffsm.momentum(model, q, v), h0, atol=1e-9 * np.abs(h0).max())
    assert np.ptp(q[7:]) > 0.1  # it moved


def test_closed_loop_on_the_mimic_model():
    """PP-ASTDO (compiled loop) keeps a 3-D position funnel on a perturbed plant with mimic joints."""
    nominal = load_urdf_string(XML, tools=GRIPPER_ARM_TOOLS)
    plant = nominal.perturbed(mass=1.1, inertia=0.9)
    assert plant.mimic_joints == nominal.mimic_joints
    theta0 = np.array([0.3, -0.4, 1.0, 0.0])
    ctrl = ffsm.PPASTDO(nominal, ffsm.Task.of("position"), ffsm.Funnel(0.05, 0.003, 2.0, 0.3), null_damping=2.0)
    p0 = ffsm.frame_pose(nominal, nominal.configuration(theta0), "tool")[:3, 3]
    circle = ffsm.Circle(center=p0 - [0.06, 0.0, 0.0], radius=0.05, omega=1.0)  # starts 1 cm off
    ds = ffsm.simulate(plant, ctrl, circle, horizon=2.0, theta0=theta0)
    assert ds.attrs["status"] == "ok"
    assert ds.sizes["q_index"] == 11 and list(ds.joint.values) == nominal.joint_names
    assert float(ds.margin.min()) > 0.0
    assert float(np.abs(ds.e[-1]).max()) < 0.003  # inside ρ∞ at the end
    assert float(np.abs(ds.momentum).max()) < 1e-8  # zero momentum kept by the plant
    assert np.ptp(ds.tool_position.values, axis=0).max() > 0.05  # it followed the circle


def test_round_trip_and_a_model_built_from_bodies():
    coupled = load_urdf_string(XML, tools=GRIPPER_ARM_TOOLS)
    again = load_urdf_string(to_urdf(coupled))
    assert again.joint_names == coupled.joint_names and again.mimic_joints == coupled.mimic_joints
    q, v = random_state(np.random.default_rng(9), coupled)
    np.testing.assert_allclose(ffsm.mass_matrix(again, q), ffsm.mass_matrix(coupled, q), rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(ffsm.frame_pose(again, q, "tool"), ffsm.frame_pose(coupled, q, "tool"), atol=1e-14)
    # the same coupling written with Body(..., mimic=Mimic(...)) directly
    bodies = [ffsm.Body(b.name, b.parent, b.joint_type, b.joint_name, b.placement, b.axis, b.mass, b.com, b.inertia,
                        b.limits, None if b.mimic is None else ffsm.Mimic(*b.mimic)) for b in coupled.bodies]
    direct = ffsm.Model(bodies, coupled.frames, name="direct")
    np.testing.assert_array_equal(ffsm.mass_matrix(direct, q), ffsm.mass_matrix(coupled, q))
    # refused, naming the joint: a mimic of nothing, of itself
    for target, what in (("nope", "not the joint of another body"), ("tip_b", "itself")):
        b = [ffsm.Body(x.name, x.parent, x.joint_type, x.joint_name, x.placement, x.axis, x.mass, x.com, x.inertia,
                       x.limits, x.mimic) for x in coupled.bodies]
        b[-1].mimic = ffsm.Mimic(target, 1.0, 0.0)
        with pytest.raises(ffsm.ModelError, match=rf"joint 'tip_b' of body 'tip_b': mimics joint '{target}', which "
                                                  rf"is {what}"):
            ffsm.Model(b)
