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
from ffsm.testing import refusal_line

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
    refusal_line(ModelError, ReactionWheels, kwargs, words)


def test_rotors_heavier_than_the_base_are_refused():
    p2 = ffsm.planar_2dof()
    Iz = float(p2.bodies[0].inertia[2, 2])
    with pytest.raises(ModelError, match=r"base\.wheels\.inertia.*lighter than the base"):
        plant_with_wheels(p2, ReactionWheels([[0, 0, 1]], 1.01 * Iz))


# ----------------------------------------------------------------------------------- in the closed loop

P2_NOMINAL = "scenarios/p2_nominal.toml"


@pytest.fixture(scope="module")
def p2case():
    from ffsm.scenario.load import load

    return load(P2_NOMINAL)


def _run(case, horizon=2.0, **kw):
    args = dict(case.sim_kwargs, horizon=horizon, log_every=1)
    args.update(kw)
    return ffsm.simulate(case.plant, case.controller("PPASTDO"), case.trajectory, **args)


def _inertial_wheel_momentum(ds, wheels):
    """Ad_{g_ib0⁻¹}ᵀ [0; h_w] = [0; R_ib0 A J φ̇]: the wheels' momentum relative to the base, inertial axes."""
    from scipy.spatial.transform import Rotation

    R = Rotation.from_quat(ds.q.values[:, 3:7]).as_matrix()
    hw = ds.wheel_speed.values * wheels.inertia @ wheels.axes  # Σ_i J_i φ̇_i a_i, base frame, per row
    return np.einsum("kij,kj->ki", R, hw)


TWO_WHEELS = dict(axes=[[0.3, 0.0, 1.0], [0.0, 1.0, 0.2]], inertia=[0.05, 0.03], friction=[0.02, 0.01])


def test_total_momentum_is_conserved_with_the_wheels_driven(p2case):
    """Controlled floating (the wheels driven hard), a nonzero Ψ0, friction: the total momentum (base + arm +
    wheels) stays Ψ0 to the integrator's error, while the wheels take up a momentum many orders larger, which the
    base and the arm alone do not keep."""
    wheels = ffsm.ReactionWheels(**TWO_WHEELS, speed0=[40.0, -25.0])
    psi0 = np.array([0.2, -0.1, 0.0, 0.0, 0.05, 0.3])
    ds = _run(p2case, wheels=wheels, momentum0=psi0,
              base_control=ffsm.BaseControl("controlled-floating", kp=80.0, kd=60.0))
    assert ds.attrs["status"] == "ok" and ds.attrs["base_mode"] == "controlled-floating"
    h = ds.momentum.values
    hw = _inertial_wheel_momentum(ds, wheels)
    drift = np.abs(h - psi0).max()
    moved = np.abs(hw - hw[0]).max()  # what the wheels exchanged with the base and the arm
    print(f"\ntotal momentum drift {drift:.2e} against {moved:.3g} N m s exchanged with the wheels")
    assert moved > 0.5
    assert drift <= 1e-9 * max(moved, np.linalg.norm(psi0))
    # the base and the arm alone: their momentum changed by what the wheels took
    arm_base = h.copy()
    arm_base[:, 3:] -= hw
    assert np.abs(arm_base - arm_base[0]).max() > 0.4 * moved


def test_free_wheels_keep_their_absolute_spin_and_friction_takes_it_at_its_rate(p2case):
    """Free floating: τ_w = 0, so each rotor's absolute spin Ω_i = a_iᵀω_b + φ̇_i changes only by its friction,
    J_i Ω̇_i = −c_i φ̇_i (THEORY §12c): without friction it is constant, with it J_i ΔΩ_i = −c_i ∫φ̇_i dt."""
    for friction in ([0.0, 0.0], [0.02, 0.01]):
        wheels = ffsm.ReactionWheels(TWO_WHEELS["axes"], TWO_WHEELS["inertia"], friction=friction,
                                     speed0=[6.0, -4.5])
        ds = _run(p2case, wheels=wheels, horizon=1.5)
        assert ds.attrs["status"] == "ok"
        assert np.all(ds.wheel_torque.values == 0.0)
        dphi = ds.wheel_speed.values
        omega = ds.v.values[:, 3:6] @ wheels.axes.T + dphi
        t = ds.time.values
        lost = -np.array(friction) / wheels.inertia * np.concatenate(
            [np.zeros((1, 2)), np.cumsum(0.5 * (dphi[1:] + dphi[:-1]) * np.diff(t)[:, None], axis=0)])
        dev = np.abs(omega - omega[0] - lost).max()
        print(f"\nfriction {friction}: absolute spin off its law by {dev:.1e} rad/s (moved {np.ptp(dphi):.3g})")
        assert dev < 1e-7 * np.abs(omega).max()
        assert np.ptp(dphi, axis=0).min() > 1e-3  # the wheels' relative spin did change: the base turned under them


def _turned(ds):
    """The base's rotation from its initial attitude at each row, rad."""
    qz = ds.q.values[:, 3:7]
    return 2.0 * np.arccos(np.clip(np.abs(qz @ qz[0]), 0.0, 1.0))


HOLD = dict(kp=2700.0, kd=190.0)  # P2's base, I = 6.667 kg m²: ω_n = 20 rad/s, ζ = 0.71 (THEORY §12c)


def test_the_controlled_base_holds_its_attitude(p2case):
    wheels = ffsm.ReactionWheels([[0, 0, 1]], 0.05)
    free = _run(p2case, wheels=wheels)
    held = _run(p2case, wheels=wheels, base_control=ffsm.BaseControl("controlled-floating", **HOLD))
    assert free.attrs["status"] == held.attrs["status"] == "ok"
    a_free, a_held = _turned(free).max(), _turned(held).max()
    print(f"\nP2, 2 s: base turned up to {np.degrees(a_free):.3g}° free, {np.degrees(a_held):.3g}° held")
    assert a_free > 0.1 and a_held < 0.15 * a_free
    assert _turned(held)[-1] < 0.05 * _turned(free)[-1]


def test_the_wheel_torques_stay_within_their_limit(p2case):
    wheels = ffsm.ReactionWheels([[0, 0, 1], [0.6, 0.0, 0.8]], 0.05, torque_max=[5.0, 3.0])
    held = _run(p2case, wheels=wheels, base_control=ffsm.BaseControl("controlled-floating", **HOLD))
    tw = held.wheel_torque.values
    assert np.all(np.abs(tw) <= [5.0, 3.0])
    ratio = np.abs(tw) / [5.0, 3.0]
    assert np.isclose(ratio.max(), 1.0)  # the limit was reached
    # scaled as one vector: where one wheel is at its limit the torques keep the direction A⁺ gives
    assert held.attrs["wheel_torque_saturated_rows"] > 0 and "at torque_max" in held.attrs["warning"]


def test_a_wheel_at_its_speed_limit_gets_no_torque_that_spins_it_further(p2case):
    """At or over its limit a wheel gets no torque that spins it further; with no friction its absolute spin is then
    kept (its relative spin still moves as the base turns under it, THEORY §12c)."""
    wheels = ffsm.ReactionWheels([[0, 0, 1]], 0.05, torque_max=5.0, speed_max=4.0)
    ds = _run(p2case, wheels=wheels, base_control=ffsm.BaseControl("controlled-floating", **HOLD))
    rate, tw = ds.wheel_speed.values[:, 0], ds.wheel_torque.values[:, 0]
    at = np.abs(rate) >= 4.0
    assert at.sum() > 10
    assert np.all(tw[at] * rate[at] <= 0.0) and np.any(tw[at] == 0.0)
    omega = ds.v.values[:, 5] + rate  # the absolute spin about z
    idle = np.flatnonzero(tw[:-1] == 0.0)
    assert idle.size > 10 and np.abs(omega[idle + 1] - omega[idle]).max() < 1e-9 * np.abs(omega).max()
    assert ds.attrs["wheel_speed_excess"] > 0.0 and "over its speed limit" in ds.attrs["warning"]


def test_the_attitude_controller_runs_at_its_own_rate(p2case):
    wheels = ffsm.ReactionWheels([[0, 0, 1]], 0.05)
    ds = _run(p2case, horizon=0.2, wheels=wheels,
              base_control=ffsm.BaseControl("controlled-floating", kp=50.0, kd=40.0, rate=100.0))
    tw = ds.wheel_torque.values[:, 0]
    k = np.arange(tw.size)
    changes = np.flatnonzero(np.diff(tw) != 0.0) + 1
    assert changes.size > 5 and np.all(k[changes] % 10 == 0)  # a new torque every 10 samples of 1 ms, held between
    with pytest.raises(ModelError, match=r"base\.control\.rate = 300 Hz .* whole number .* 333\.333 or 250 Hz"):
        ffsm.BaseControl("controlled-floating", kp=1.0, kd=1.0, rate=300.0).every(1e-3)


def test_without_wheels_the_run_is_the_one_of_the_loop_without_them(p2case):
    """A free-floating base without wheels (declared as such) is dispatched to today's loop: no wheel variables,
    the same numbers as a run that never heard of wheels (compared with the loop before wheels existed, bit for bit,
    when this was written: q, ν, τ, e, momentum of three shipped P2 scenarios)."""
    ref = _run(p2case, horizon=0.5)
    same = _run(p2case, horizon=0.5, base_control=ffsm.BaseControl())
    assert "wheel_speed" not in same and "base_mode" not in same.attrs
    for var in ("q", "v", "tau", "e", "momentum"):
        assert np.array_equal(ref[var].values, same[var].values), var
    with pytest.raises(ffsm.ControlError, match="controlled-floating' needs reaction wheels"):
        _run(p2case, horizon=0.5, base_control=ffsm.BaseControl("controlled-floating", kp=1.0, kd=1.0))


def test_the_wheels_run_beside_the_plant_features_and_the_momentum_is_still_kept(p2case):
    """Flexible joints, friction and an actuator lag on the arm (THEORY §12b) with the wheels driven: the features act
    on the arm's joints, the wheels' joints take their torques as given; the total momentum is kept (the springs,
    friction and motors being internal) and each wheel's spin follows its own law."""
    feats = ffsm.PlantFeatures(joints=ffsm.FlexibleJoints(stiffness=1e5, rotor_inertia=1e-6),
                               friction=ffsm.Friction(smoothing=1e-2), actuators=ffsm.Actuators(bandwidth=200.0))
    wheels = ffsm.ReactionWheels([[0, 0, 1]], 0.05, friction=0.01, torque_max=20.0)
    ds = _run(p2case, horizon=1.0, features=feats, wheels=wheels,
              base_control=ffsm.BaseControl("controlled-floating", **HOLD))
    assert ds.attrs["status"] == "ok" and "motor_position" in ds and "wheel_speed" in ds
    h = ds.momentum.values
    hw = _inertial_wheel_momentum(ds, wheels)
    moved = np.abs(hw - hw[0]).max()
    assert moved > 0.3 and np.abs(h - h[0]).max() <= 1e-9 * moved
    assert _turned(ds).max() < 0.03


def test_the_metrics_report_the_wheels_momentum_and_saturation_time(p2case):
    from ffsm.results.metrics import metrics

    wheels = ffsm.ReactionWheels([[0, 0, 1], [1, 0, 0]], [0.05, 0.04], torque_max=[5.0, 5.0])
    ds = _run(p2case, horizon=1.0, wheels=wheels, base_control=ffsm.BaseControl("controlled-floating", **HOLD))
    m = metrics(ds)
    hw = np.linalg.norm(ds.wheel_speed.values * [0.05, 0.04] @ wheels.axes, axis=1)
    assert m["wheel_momentum_max"] == pytest.approx(hw.max(), rel=1e-12) and hw.max() > 0.1
    at = (np.abs(ds.wheel_torque.values) >= 5.0 * (1 - 1e-12)).any(axis=1)
    assert at.any() and m["wheel_torque_saturated_time"] == pytest.approx(at.sum() * 1e-3)
    assert "wheel_momentum_max" not in metrics(_run(p2case, horizon=0.1))


def test_wheels_on_a_model_with_mimic_joints_are_refused_and_their_names_must_be_free():
    from ffsm.model.model import Body, Mimic, Model

    I3 = np.eye(3) * 0.1

    def body(name, parent, jt="revolute", mimic=None):
        g = np.eye(4)
        g[0, 3] = 0.3 if parent >= 0 else 0.0
        return Body(name, parent, jt, None if jt == "base" else f"j_{name}", g, np.array([0.0, 0.0, 1.0]),
                    1.0 if jt != "base" else 50.0, np.zeros(3), I3 if jt != "base" else np.eye(3) * 5.0, mimic=mimic)

    mim = Model([body("base", -1, "base"), body("a", 0), body("b", 1, mimic=Mimic("j_a", 1.0, 0.0))])
    with pytest.raises(ModelError, match=r"base\.wheels: reaction wheels on a model with mimic joints are not "):
        plant_with_wheels(mim, ReactionWheels([[0, 0, 1]], 0.1))
    taken = Model([body("base", -1, "base"), body("wheel_1", 0)])
    with pytest.raises(ModelError, match=r"already has a body, joint or frame named 'wheel_1'"):
        plant_with_wheels(taken, ReactionWheels([[0, 0, 1]], 0.1))


def test_the_base_twist_the_arm_sees_is_the_declared_models_with_the_wheels_momentum_taken_from_psi0():
    """THEORY §12c: V_b = H_bb⁻¹(Ad_{g_ib0}ᵀ Ψ0 − [0; h_w] − H_bm Θ̇) with the declared (locked-wheel) model's H, Ψ0
    the total momentum and h_w = A J φ̇: to the arm, the wheels' momentum is a part of Ψ0."""
    from ffsm.algorithms.momentum import wrench_inertial_to_base

    arm, _, _ = _ur5()
    wheels = ReactionWheels(AXES, J_WHEEL)
    plant = plant_with_wheels(arm, wheels)
    rng = np.random.default_rng(12)
    for _ in range(3):
        q = arm.configuration(rng.uniform(-2, 2, arm.n), rng.normal(size=3), rng.normal(size=4))
        v, dphi = rng.normal(size=arm.nv), rng.normal(size=4) * 100.0
        psi = ffsm.momentum(plant, np.concatenate([q, np.zeros(4)]), np.concatenate([v, dphi]))
        H = ffsm.mass_matrix(arm, q)
        hw = wheels.A @ (wheels.inertia * dphi)
        rhs = wrench_inertial_to_base(q, psi) - np.concatenate([np.zeros(3), hw]) - H[:6, 6:] @ v[6:]
        assert np.allclose(np.linalg.solve(H[:6, :6], rhs), v[:6], rtol=0, atol=1e-10 * np.abs(v).max())
        # and without the wheels' part the formula is off by what they hold
        wrong = np.linalg.solve(H[:6, :6], rhs + np.concatenate([np.zeros(3), hw]))
        assert np.abs(wrong - v[:6]).max() > 1e-3


@pytest.mark.parametrize(("kwargs", "words"), [
    ({"mode": "free-flyer"}, ["base.control.mode", "'free-flyer'", "'controlled-floating'"]),
    ({"mode": "controlled-floating", "kd": 1.0}, ["base.control.kp", "None", "gain > 0"]),
    ({"mode": "controlled-floating", "kp": 1.0, "kd": -2.0}, ["base.control.kd", "-2.0", "gain > 0"]),
    ({"rate": 0.0}, ["base.control.rate", "0.0", "> 0 Hz"]),
    ({"attitude": [0, 0, 0, 0]}, ["base.control.attitude", "quaternion"]),
])
def test_a_bad_base_control_is_refused_in_one_line(kwargs, words):
    from ffsm.model.wheels import BaseControl

    with pytest.raises(ModelError) as exc:
        BaseControl(**kwargs)
    msg = str(exc.value)
    assert "\n" not in msg
    for w in words:
        assert w in msg, (w, msg)
