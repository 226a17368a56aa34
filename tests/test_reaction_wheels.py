"""Reaction wheels on the base (THEORY §12c): the plant's dynamics against Pinocchio with each wheel a body on its own
revolute joint under the free-flyer root, the wrench the declared (locked-wheel) model sees, the total momentum over
a run, the loop without wheels against the loop before they existed, the controlled-floating mode and the
refusals.
"""

from __future__ import annotations

import numpy as np
import pytest

import ffsm
from ffsm.errors import ModelError
from ffsm.model.urdf import load_urdf_string, to_urdf
from ffsm.model.wheels import ReactionWheels, plant_with_wheels

# three wheels, none along a base axis, and a fourth skewed (a pyramid-like set)
AXES = np.array([[1.0, 0.2, 0.1], [-0.1, 1.0, 0.3], [0.2, -0.3, 1.0], [1.0, 1.0, 1.0]])
J_WHEEL = np.array([0.031, 0.027, 0.045, 0.022])


def _ur5():
    from test_mount import ARMS, MOUNT, SAT, hand_written

    xml, root, tool = ARMS["ur5"]
    arm = load_urdf_string(xml, tools={"tool": tool}, source="ur5.urdf", base=SAT, mount=MOUNT)
    return arm, hand_written(xml, root), {"tool": tool}


def _p2():
    m = ffsm.planar_2dof()
    xml = to_urdf(m)
    return load_urdf_string(xml), xml, None


def _pinocchio_with_rotors(pin, br, wheels, rng):
    """Pinocchio's model of the declared arm with each wheel a body on its own revolute joint under the free-flyer
    root: the rotor there has a mass, a transverse inertia and an offset from the base's CoM (balanced: its CoM on
    its axis), and is taken out of the root body's inertia, so that the declared base stays the satellite with its
    wheels locked. (ffsm's plant holds each rotor as a massless body with its axial inertia alone: THEORY §12c.)"""
    pm = br.model.copy()
    root = pm.getJointId("root_joint")
    ids = []
    for i, (a, J) in enumerate(zip(wheels.axes, wheels.inertia, strict=True)):
        r = rng.uniform(-0.6, 0.6, 3)  # where the wheel sits on the base (its CoM, on its axis)
        mr, Jt = 3.0 + i, 0.6 * J  # the rotor's mass and transverse inertia
        Ic = J * np.outer(a, a) + Jt * (np.eye(3) - np.outer(a, a))
        rotor_in_base = pin.Inertia(mr, r, Ic)
        pm.inertias[root] = pin.Inertia.FromDynamicParameters(
            pm.inertias[root].toDynamicParameters() - rotor_in_base.toDynamicParameters())
        wid = pm.addJoint(root, pin.JointModelRevoluteUnaligned(a), pin.SE3(np.eye(3), r), f"w{i}")
        pm.appendBodyToJoint(wid, pin.Inertia(mr, np.zeros(3), Ic), pin.SE3.Identity())
        ids.append(wid)
    return pm, pm.createData(), ids


@pytest.mark.parametrize("case", ["ur5", "p2"])
def test_the_plant_with_wheels_agrees_with_pinocchio_rotors_on_their_own_joints(case):
    pin = pytest.importorskip("pinocchio")
    from pinocchio_bridge import PinBridge, random_state

    arm, xml, tools = _ur5() if case == "ur5" else _p2()
    br = PinBridge(xml, arm, tools=tools)
    wheels = ReactionWheels(AXES, J_WHEEL, friction=[0.01, 0.0, 0.02, 0.005])
    plant = plant_with_wheels(arm, wheels)
    assert (plant.n, plant.nv) == (arm.n + 4, arm.nv + 4)
    rng = np.random.default_rng(37)
    pm, pd, ids = _pinocchio_with_rotors(pin, br, wheels, rng)
    worst = 0.0
    for _ in range(4):
        q, v = random_state(rng, arm)
        phi, dphi = rng.uniform(-np.pi, np.pi, 4), rng.normal(size=4) * 50.0
        tau, tau_w = rng.normal(size=arm.n) * 5.0, rng.normal(size=4) * 0.2
        qx, vx = np.concatenate([q, phi]), np.concatenate([v, dphi])
        tx = np.concatenate([tau, tau_w])
        a = ffsm.forward_dynamics(plant, qx, vx, tx)
        qp, vp, tp = np.zeros(pm.nq), np.zeros(pm.nv), np.zeros(pm.nv)
        qp[:br.model.nq], vp[:br.model.nv], tp[:br.model.nv] = br.q(q), br.v(v), br.tau(tau)
        for i, wid in enumerate(ids):
            jm = pm.joints[wid]
            qp[jm.idx_q], vp[jm.idx_v], tp[jm.idx_v] = phi[i], dphi[i], tau_w[i]
        ap = pin.aba(pm, pd, qp, vp, tp)
        ref = np.concatenate([br.from_v(ap[:br.model.nv]), [ap[pm.joints[w].idx_v] for w in ids]])
        worst = max(worst, float(np.abs(a - ref).max() / np.abs(ref).max()))
    print(f"\n{case} with 4 wheels against Pinocchio: largest relative deviation {worst:.1e}")
    assert worst < 1e-9


def test_the_declared_model_sees_the_wheels_as_the_base_wrench_of_theory():
    """H ν̇ + c = [F_w; τ] with the declared (locked-wheel) model's H and c, F_w = [0; n_w] and
    n_w = −Σ a_i (τ_w,i − c_i φ̇_i) + Σ J_i a_i a_iᵀ ω̇_b − ω_b × h_w (THEORY §12c), at the plant's accelerations."""
    arm, _, _ = _ur5()
    wheels = ReactionWheels(AXES, J_WHEEL, friction=[0.01, 0.0, 0.02, 0.005])
    plant = plant_with_wheels(arm, wheels)
    rng = np.random.default_rng(5)
    for _ in range(3):
        q = arm.configuration(rng.uniform(-2, 2, arm.n), rng.normal(size=3), rng.normal(size=4))
        v = rng.normal(size=arm.nv)
        dphi, tau, tau_w = rng.normal(size=4) * 80.0, rng.normal(size=arm.n) * 3.0, rng.normal(size=4) * 0.3
        net = tau_w - wheels.friction * dphi  # the joint torque on each wheel
        ax = ffsm.forward_dynamics(plant, np.concatenate([q, np.zeros(4)]), np.concatenate([v, dphi]),
                                   np.concatenate([tau, net]))
        a = ax[:arm.nv]
        wdot, w = a[3:6], v[3:6]
        hw = wheels.A @ (wheels.inertia * dphi)
        axial = sum(J * np.outer(x, x) for J, x in zip(wheels.inertia, wheels.axes, strict=True))
        nw = -wheels.A @ net + axial @ wdot - np.cross(w, hw)
        lhs = ffsm.mass_matrix(arm, q) @ a + ffsm.bias_force(arm, q, v)
        rhs = np.concatenate([np.zeros(3), nw, tau])
        assert np.abs(lhs - rhs).max() < 1e-9 * np.abs(rhs).max(), np.abs(lhs - rhs).max()
        # and each wheel's row: J_i (a_iᵀ ω̇_b + φ̈_i) = τ_w,i − c_i φ̇_i
        assert np.allclose(wheels.inertia * (wheels.axes @ wdot + ax[arm.nv:]), net, rtol=0, atol=1e-12)


@pytest.mark.parametrize(("kwargs", "words"), [
    ({"axes": [[0, 0, 0]], "inertia": 0.1}, ["base.wheels.axes", "wheel 1", "nonzero"]),
    ({"axes": [[1, 0, 0], [0, 1, 0]], "inertia": [0.1, -0.1]}, ["base.wheels.inertia", "wheel 2", "-0.1", "> 0"]),
    ({"axes": [[1, 0, 0]], "inertia": [0.1, 0.2]}, ["base.wheels.inertia", "one per wheel"]),
    ({"axes": [[1, 0, 0]], "inertia": 0.1, "torque_max": 0.0}, ["base.wheels.torque_max", "> 0"]),
    ({"axes": [[1, 0, 0]], "inertia": 0.1, "speed_max": float("nan")}, ["base.wheels.speed_max", "nan"]),
    ({"axes": [[1, 0, 0]], "inertia": 0.1, "friction": -1.0}, ["base.wheels.friction", "≥ 0"]),
    ({"axes": "x", "inertia": 0.1}, ["base.wheels.axes", "3-vectors"]),
])
def test_bad_wheels_are_refused_in_one_line(kwargs, words):
    with pytest.raises(ModelError) as exc:
        ReactionWheels(**kwargs)
    msg = str(exc.value)
    assert "\n" not in msg
    for w in words:
        assert w in msg, (w, msg)


def test_rotors_heavier_than_the_base_are_refused():
    p2 = ffsm.planar_2dof()
    Iz = float(p2.bodies[0].inertia[2, 2])
    with pytest.raises(ModelError, match=r"base\.wheels\.inertia.*lighter than the base"):
        plant_with_wheels(p2, ReactionWheels([[0, 0, 1]], 1.01 * Iz))
