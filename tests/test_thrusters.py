"""Thrusters on the base and the free-flying mode (THEORY §12d): the plant under the thrust wrench against Pinocchio's
free-flyer ABA with that wrench as an external force on the base joint, the inertial impulse against the momentum,
declared thrusters that never fire against the loop without them, the position hold, the limits and impulse bits,
the momentum management, the base controller's rate, the metrics and the refusals.
"""

from __future__ import annotations

import numpy as np
import pytest

import ffsm
from ffsm.errors import ControlError, ModelError
from ffsm.model.model import Model
from ffsm.model.thrusters import Thrusters
from ffsm.model.urdf import load_urdf_string, to_urdf
from ffsm.model.wheels import BaseControl, ReactionWheels, plant_with_wheels
from ffsm.sim.thruster_kernels import thrust_at_origin
from ffsm.testing import refusal_line

P2_NOMINAL = "scenarios/p2_nominal.toml"
AXES = np.array([[1.0, 0.2, 0.1], [-0.1, 1.0, 0.3], [0.2, -0.3, 1.0]])
J_WHEEL = np.array([0.031, 0.027, 0.045])
BASE_COM = np.array([0.06, -0.09, 0.04])  # a base whose CoM is off its origin: the force's lever shows


def _with_base_com(model: Model, com) -> Model:
    """``model`` with its base body's CoM moved to ``com`` (base frame)."""
    out = model.copy()
    out.bodies[0].com = np.asarray(com, float)
    return Model(out.bodies, out.frames, out.gravity, model.name, out.default_tool, list(model.notes), warn=False)


def _ur5():
    from test_mount import ARMS, MOUNT, SAT, hand_written

    xml, root, tool = ARMS["ur5"]
    arm = load_urdf_string(xml, tools={"tool": tool}, source="ur5.urdf", base=SAT, mount=MOUNT)
    return arm, hand_written(xml, root), {"tool": tool}


def _p2():
    m = _with_base_com(ffsm.planar_2dof(), BASE_COM)
    xml = to_urdf(m)
    return load_urdf_string(xml), xml, None


@pytest.mark.parametrize("case", ["ur5", "p2"])
def test_the_thrust_wrench_agrees_with_pinocchio_as_an_external_force_on_the_base_joint(case):
    """ffsm's plant (with three wheels) under W = [f; n], f through the base's CoM, against Pinocchio's ABA with W
    moved by Pinocchio's own SE3 action from the CoM to the root joint as its fext, the wheels on their own revolute
    joints (tests/test_reaction_wheels.py's model), under random joint and wheel torques."""
    pin = pytest.importorskip("pinocchio")
    from pinocchio_bridge import PinBridge, random_state
    from test_reaction_wheels import _pinocchio_with_rotors

    arm, xml, tools = _ur5() if case == "ur5" else _p2()
    com = np.asarray(arm.bodies[0].com, float)
    assert np.linalg.norm(com) > 0.05  # the CoM is off the origin, so c_0 × f matters
    br = PinBridge(xml, arm, tools=tools)
    wheels = ReactionWheels(AXES, J_WHEEL)
    plant = plant_with_wheels(arm, wheels)
    rng = np.random.default_rng(12)
    pm, pd, ids = _pinocchio_with_rotors(pin, br, wheels, rng)
    root = pm.getJointId("root_joint")
    worst, lever = 0.0, 0.0
    for _ in range(4):
        q, v = random_state(rng, arm)
        phi, dphi = rng.uniform(-np.pi, np.pi, 3), rng.normal(size=3) * 30.0
        tau, tau_w = rng.normal(size=arm.n) * 5.0, rng.normal(size=3) * 0.2
        W = np.concatenate([rng.normal(size=3) * 40.0, rng.normal(size=3) * 8.0])
        a = ffsm.forward_dynamics(plant, np.concatenate([q, phi]), np.concatenate([v, dphi]),
                                  np.concatenate([tau, tau_w]), f_base=thrust_at_origin(com, W))
        qp, vp, tp = np.zeros(pm.nq), np.zeros(pm.nv), np.zeros(pm.nv)
        qp[:br.model.nq], vp[:br.model.nv], tp[:br.model.nv] = br.q(q), br.v(v), br.tau(tau)
        for i, wid in enumerate(ids):
            jm = pm.joints[wid]
            qp[jm.idx_q], vp[jm.idx_v], tp[jm.idx_v] = phi[i], dphi[i], tau_w[i]
        fext = [pin.Force.Zero() for _ in range(pm.njoints)]
        fext[root] = pin.SE3(np.eye(3), com).act(pin.Force(W[:3], W[3:]))
        ap = pin.aba(pm, pd, qp, vp, tp, fext)
        ref = np.concatenate([br.from_v(ap[:br.model.nv]), [ap[pm.joints[w].idx_v] for w in ids]])
        worst = max(worst, float(np.abs(a - ref).max() / np.abs(ref).max()))
        # the same wrench taken at the origin (the lever dropped) is another motion
        wrong = ffsm.forward_dynamics(plant, np.concatenate([q, phi]), np.concatenate([v, dphi]),
                                      np.concatenate([tau, tau_w]), f_base=W)
        lever = max(lever, float(np.abs(wrong - ref).max() / np.abs(ref).max()))
    print(f"\n{case} with 3 wheels and a thrust wrench against Pinocchio: largest relative deviation {worst:.1e} "
          f"(the lever dropped: {lever:.1e})")
    assert worst < 1e-9
    assert lever > 1e-3


# ----------------------------------------------------------------------------------- in the closed loop


@pytest.fixture(scope="module")
def p2case():
    from ffsm.scenario.load import load

    return load(P2_NOMINAL)


def _run(case, horizon=2.0, plant=None, **kw):
    args = dict(case.sim_kwargs, horizon=horizon, log_every=1)
    args.update(kw)
    return ffsm.simulate(case.plant if plant is None else plant, case.controller("PPASTDO"), case.trajectory, **args)


WHEEL = dict(axes=[[0.0, 0.0, 1.0]], inertia=0.05, torque_max=20.0, speed_max=600.0)
THRUST = dict(force_max=20.0, torque_max=5.0)
# P2's base: I = 6.667 kg m² (ω_n = 20 rad/s); the system's 47 kg: k_P = M ω_n², k_D = 2ζ M ω_n at ω_n = 2 rad/s
FLY = dict(kp=2700.0, kd=190.0, kp_position=190.0, kd_position=130.0)


def _inertial(q, W, com):
    """Ad_{g_ib0⁻¹}ᵀ F_b per row, F_b = [f; n + c_0 × f] (THEORY §12d), from the logged base pose."""
    from scipy.spatial.transform import Rotation

    R = Rotation.from_quat(q[:, 3:7]).as_matrix()
    f = np.einsum("kij,kj->ki", R, W[:, :3])
    n = np.einsum("kij,kj->ki", R, W[:, 3:] + np.cross(com, W[:, :3])) + np.cross(q[:, :3], f)
    return np.hstack([f, n])


def test_the_momentum_changes_by_exactly_the_impulse_the_thrusters_deliver(p2case):
    """Free flying, a base CoM off its origin, Ψ0 ≠ 0 and the wheel unloading: the total momentum less Ψ0 is the
    logged inertial impulse to the integrator's error (h_I − Ψ0 = P_I, THEORY §12d); that impulse is the integral of
    Ad_{g⁻¹}ᵀ [f; n + c_0 × f] over the logged thrust and pose (to the O(T_s²) of a trapezoid on the pose), which
    the lever c_0 × f changes; and the fuel is Σ_j ∫|f_j| dt of the logged thrust."""
    plant = _with_base_com(p2case.plant, BASE_COM)
    psi0 = np.array([0.3, -0.2, 0.0, 0.0, 0.0, 0.4])
    wheels = ReactionWheels(**{**WHEEL, "speed_max": 30.0}, speed0=26.0)
    ds = _run(p2case, plant=plant, momentum0=psi0, wheels=wheels, thrusters=Thrusters(**THRUST),
              base_control=BaseControl("free-flying", **FLY, unload_at=0.8, unload_gain=2.0))
    assert ds.attrs["status"] == "ok" and ds.attrs["base_mode"] == "free-flying"
    h, P, W, q = ds.momentum.values, ds.impulse.values, ds.thrust.values, ds.q.values
    assert np.abs(W[:, 5]).max() > 1.0 and np.abs(W[:, :2]).max() > 1.0  # the torque and the force both fired
    gap = np.abs(h - psi0 - P).max()
    print(f"\n|h_I − Ψ0 − P_I| ≤ {gap:.1e} with |P_I| up to {np.abs(P).max():.3g}")
    assert np.abs(P).max() > 0.5
    assert gap <= 1e-9 * np.abs(P).max()
    t = ds.time.values
    dt = np.diff(t)[:, None]

    def held(com):
        """∫ Ad_{g⁻¹}ᵀ F_b dt, the thrust W_k held over [t_k, t_k+1), the pose between its ends by the trapezoid."""
        w = 0.5 * (_inertial(q[:-1], W[:-1], com) + _inertial(q[1:], W[:-1], com))
        return np.vstack([np.zeros(6), np.cumsum(w * dt, axis=0)])

    ok = np.abs(held(BASE_COM) - P).max()
    print(f"the held thrust's trapezoid off P_I by {ok:.1e}")
    assert ok <= 1e-6 * np.abs(P).max()
    assert np.abs(held(np.zeros(3)) - P).max() > 100 * ok  # the lever c_0 × f is in it
    # every logged sample's thrust is held for T_s, the last one's too (the run integrates samples 0 … K − 1)
    assert ds.attrs["thrust_impulse"] == pytest.approx(np.abs(W[:, :3]).sum() * 1e-3, rel=1e-12)
    assert ds.attrs["thrust_angular_impulse"] == pytest.approx(np.abs(W[:, 3:]).sum() * 1e-3, rel=1e-12)


def test_thrusters_declared_but_never_firing_change_nothing(p2case):
    """Free floating (and controlled floating with the wheel) with thrusters declared: they stay idle, the run is the
    one without them bit for bit, and the momentum is conserved as there (THEORY §12d)."""
    thr = Thrusters(**THRUST)
    ref = _run(p2case, horizon=0.5)
    idle = _run(p2case, horizon=0.5, thrusters=thr)
    assert np.all(idle.thrust.values == 0.0) and np.all(idle.impulse.values == 0.0)
    assert idle.attrs["thrust_impulse"] == 0.0 and idle.attrs["base_mode"] == "free-floating"
    for var in ("q", "v", "tau", "e", "momentum"):
        assert np.array_equal(ref[var].values, idle[var].values), var
    assert np.abs(idle.momentum.values).max() < 1e-9  # conserved, Ψ0 = 0, to the integrator's error
    wheels = ReactionWheels(**WHEEL)
    held = BaseControl("controlled-floating", kp=FLY["kp"], kd=FLY["kd"])
    ref = _run(p2case, horizon=0.5, wheels=wheels, base_control=held)
    idle = _run(p2case, horizon=0.5, wheels=wheels, base_control=held, thrusters=thr)
    assert np.all(idle.thrust.values == 0.0)
    for var in ("q", "v", "tau", "e", "momentum", "wheel_speed", "wheel_torque"):
        assert np.array_equal(ref[var].values, idle[var].values), var


def _turned(ds):
    qz = ds.q.values[:, 3:7]
    return 2.0 * np.arccos(np.clip(np.abs(qz @ qz[0]), 0.0, 1.0))


def test_the_free_flying_base_holds_its_position_and_attitude(p2case):
    wheels = ReactionWheels(**WHEEL)
    thr = Thrusters(**THRUST)
    held = _run(p2case, wheels=wheels, base_control=BaseControl("controlled-floating", kp=FLY["kp"], kd=FLY["kd"]))
    fly = _run(p2case, wheels=wheels, thrusters=thr, base_control=BaseControl("free-flying", **FLY))
    assert held.attrs["status"] == fly.attrs["status"] == "ok"
    drift_held = np.linalg.norm(held.q.values[:, :3] - held.q.values[0, :3], axis=1)
    drift_fly = np.linalg.norm(fly.q.values[:, :3] - fly.q.values[0, :3], axis=1)
    print(f"\nP2, 2 s: base moved up to {drift_held.max() * 1e3:.3g} mm controlled floating, "
          f"{drift_fly.max() * 1e3:.3g} mm free flying; turned {np.degrees(_turned(fly).max()):.3g}°")
    assert drift_held.max() > 5e-3 and drift_fly.max() < 0.4 * drift_held.max()
    assert drift_fly[-1] < 0.2 * drift_held[-1]
    assert _turned(fly).max() < 1.2 * _turned(held).max() + 1e-4
    assert np.all(fly.thrust.values[:, 3:] == 0.0)  # no unload_at: the torque never fires


def test_a_target_position_is_tracked(p2case):
    wheels = ReactionWheels(**WHEEL)
    target = np.array([0.03, -0.02, 0.0])
    ds = _run(p2case, horizon=3.0, wheels=wheels, thrusters=Thrusters(**THRUST),
              base_control=BaseControl("free-flying", **FLY, position=target))
    p = ds.q.values[:, :3]
    assert np.linalg.norm(p[0] - target) > 0.03 and np.linalg.norm(p[-1] - target) < 0.006


def test_the_force_stays_within_its_limits_keeping_its_direction(p2case):
    wheels = ReactionWheels(**WHEEL)
    fmax = np.array([0.8, 0.5, 2.0])
    ds = _run(p2case, horizon=1.0, wheels=wheels, thrusters=Thrusters(force_max=fmax, torque_max=1.0),
              base_control=BaseControl("free-flying", **FLY, position=[0.05, 0.05, 0.0]))
    f = ds.thrust.values[:, :3]
    assert np.all(np.abs(f) <= fmax)
    ratio = np.abs(f) / fmax
    at = ratio.max(axis=1) >= 1.0 - 1e-12
    assert at.sum() > 100  # the limit was reached (the target is 7 cm off at 190 N/m)
    # scaled as one vector: the unscaled command's direction, which the PD of the logged state gives
    from scipy.spatial.transform import Rotation

    q, v = ds.q.values, ds.v.values
    R = Rotation.from_quat(q[:, 3:7]).as_matrix()
    fI = -FLY["kp_position"] * (q[:, :3] - [0.05, 0.05, 0.0]) - FLY["kd_position"] * np.einsum("kij,kj->ki", R,
                                                                                               v[:, :3])
    cmd = np.einsum("kji,kj->ki", R, fI)
    cos = np.sum(cmd[at] * f[at], axis=1) / (np.linalg.norm(cmd[at], axis=1) * np.linalg.norm(f[at], axis=1))
    assert cos.min() > 1.0 - 1e-9


def test_an_axis_below_its_impulse_bit_fires_nothing(p2case):
    """Every force the thrusters deliver over a period of 10 ms carries at least the bit; the small commands near
    the hold are not fired (THEORY §12d)."""
    wheels = ReactionWheels(**WHEEL)
    bit = 0.01  # N s over T_c = 10 ms: no force below 1 N on an axis
    ds = _run(p2case, horizon=2.0, wheels=wheels, thrusters=Thrusters(**THRUST, impulse_bit=bit),
              base_control=BaseControl("free-flying", **FLY, rate=100.0))
    f = ds.thrust.values[:, :2]
    fired = f != 0.0
    assert np.all(np.abs(f[fired]) * 0.01 >= bit)
    assert fired.any() and (~fired).sum() > 0.1 * f.size
    free = _run(p2case, horizon=2.0, wheels=wheels, thrusters=Thrusters(**THRUST),
                base_control=BaseControl("free-flying", **FLY, rate=100.0))
    small = (free.thrust.values[:, :2] != 0.0) & (np.abs(free.thrust.values[:, :2]) < 1.0)
    assert small.sum() > 50  # without the bit those commands fire
    k = np.arange(f.shape[0])
    changes = np.flatnonzero(np.any(np.diff(free.thrust.values, axis=0) != 0.0, axis=1)) + 1
    assert changes.size > 5 and np.all(k[changes] % 10 == 0)  # the base controller's own rate, held between


def test_momentum_management_keeps_a_wheel_below_its_limit_under_a_steady_torque(p2case):
    """A steady external torque on the base (1.5 N m about z, as a gravity gradient would put) that the attitude hold
    answers with the wheel: without momentum management the wheel's momentum grows to its speed limit and the
    attitude is lost; with it the thrusters' torque n = −k_u h_w starts at unload_at of the limit, takes the wheel
    down to unload_to of it and stops there (hysteresis), the wheel kept below its limit and the attitude held."""
    wheels = ReactionWheels(**{**WHEEL, "speed_max": 60.0})
    thr = Thrusters(**THRUST)
    steady = ffsm.Disturbance(base_wrench=lambda t: np.array([0.0, 0.0, 0.0, 0.0, 0.0, 1.5]))
    bare = _run(p2case, horizon=3.0, wheels=wheels, thrusters=thr, disturbance=steady,
                base_control=BaseControl("free-flying", **FLY))
    dump = _run(p2case, horizon=3.0, wheels=wheels, thrusters=thr, disturbance=steady,
                base_control=BaseControl("free-flying", **FLY, unload_at=0.8, unload_to=0.3, unload_gain=5.0))
    rb, rd = np.abs(bare.wheel_speed.values[:, 0]), np.abs(dump.wheel_speed.values[:, 0])
    print(f"\nwheel speed max {rb.max():.3g} rad/s without, {rd.max():.3g} with momentum management (limit 60); "
          f"base turned at the end {np.degrees(_turned(bare)[-1]):.3g}° without, "
          f"{np.degrees(_turned(dump)[-1]):.3g}° with")
    assert rb.max() >= 60.0 and bare.attrs["wheel_speed_saturated_time"] > 0.2
    assert rd.max() < 0.9 * 60.0 and dump.attrs["wheel_speed_saturated_time"] == 0.0
    # (both turn alike under the arm's first motion); at the end, the saturated wheel has let the base go, the held
    # one is off by about the PD's answer to the net torque, (5 − 1.5) N m / (2 k_p) = 6.5e-4 rad (THEORY §12d)
    assert _turned(bare)[-1] > 0.04 and _turned(dump)[-1] < 7e-4
    n = dump.thrust.values[:, 5]
    on = n != 0.0
    hw = 0.05 * dump.wheel_speed.values[:, 0]
    assert np.allclose(n[on], np.clip(-5.0 * hw[on], -5.0, 5.0), rtol=1e-12, atol=0)
    starts, stops = np.flatnonzero(on[1:] & ~on[:-1]) + 1, np.flatnonzero(~on[1:] & on[:-1]) + 1
    assert starts.size >= 1 and stops.size >= 1
    assert rd[starts[0]] >= 0.8 * 60.0 > rd[starts[0] - 1]  # it starts at unload_at …
    assert rd[stops[0]] <= 0.3 * 60.0 < rd[stops[0] - 1]  # … and stops at unload_to
    assert np.all(bare.thrust.values[:, 3:] == 0.0)
    assert dump.attrs["thrust_angular_impulse"] > 0.5


# ------------------------------------------------------- momentum management in the controlled-floating mode


def _held_unloading(**kw):
    return BaseControl("controlled-floating", kp=FLY["kp"], kd=FLY["kd"], unload_at=0.8, **kw)


def test_controlled_floating_unloading_fires_the_torque_alone_and_the_momentum_moves_by_its_impulse(p2case):
    """Controlled floating with momentum management (THEORY §12d, "Momentum management in the controlled-floating
    mode"), a base CoM off its origin and Ψ0 ≠ 0: the thrusters' force, the impulse's linear part and the linear fuel
    are exactly zero at every sample, the linear momentum stays Ψ0's, the total momentum less Ψ0 is the logged impulse
    to the integrator's error, the torque is −k_u h_w within its limit while the unloading is on, and the wheel
    is taken down from unload_at to unload_to of its speed limit."""
    plant = _with_base_com(p2case.plant, BASE_COM)
    psi0 = np.array([0.3, -0.2, 0.0, 0.0, 0.0, 0.4])
    wheels = ReactionWheels(**{**WHEEL, "speed_max": 30.0}, speed0=26.0)
    ds = _run(p2case, plant=plant, momentum0=psi0, wheels=wheels, thrusters=Thrusters(**THRUST),
              base_control=_held_unloading(unload_gain=2.0))
    assert ds.attrs["status"] == "ok" and ds.attrs["base_mode"] == "controlled-floating"
    h, P, W = ds.momentum.values, ds.impulse.values, ds.thrust.values
    assert np.all(W[:, :3] == 0.0) and np.all(P[:, :3] == 0.0) and ds.attrs["thrust_impulse"] == 0.0
    gap = np.abs(h - psi0 - P).max()
    print(f"\ncontrolled floating, unloading: |h_I − Ψ0 − P_I| ≤ {gap:.1e} with |P_I| up to {np.abs(P).max():.3g}")
    assert np.abs(P).max() > 0.5
    assert gap <= 1e-9 * np.abs(P).max()
    # the position is untouched by any thrust force: the linear momentum is Ψ0's to the integrator's error
    assert np.abs(h[:, :3] - psi0[:3]).max() < 1e-9  # N s (1.7e-10 here)
    n, rate = W[:, 5], ds.wheel_speed.values[:, 0]
    on = n != 0.0
    assert on.any() and not on.all()
    assert np.allclose(n[on], np.clip(-2.0 * 0.05 * rate[on], -5.0, 5.0), rtol=1e-12, atol=0)
    assert np.all(W[:, 3:5] == 0.0)  # the wheel is about z: so is its momentum, and the torque that unloads it
    assert np.abs(rate[on][0]) >= 0.8 * 30.0 and np.abs(rate[-1]) < 0.45 * 30.0
    assert ds.attrs["thrust_angular_impulse"] == pytest.approx(np.abs(W[:, 3:]).sum() * 1e-3, rel=1e-12)


def test_controlled_floating_unloading_keeps_the_wheel_of_the_long_run_below_its_limit(p2case):
    """P2's long run (400 s) with the steady torque of docs/wheels.md's study (0.03 N m about z on the base) and a
    wheel of 120 rad/s: held by the wheel alone the wheel saturates and the base is lost; with the thrusters' torque
    unloading it (controlled floating, the position free) the wheel stays below unload_at of its limit (and a
    margin of 2 % for the sample that starts the unloading), the attitude is held and the run keeps the funnel."""
    wheels = ReactionWheels(**{**WHEEL, "speed_max": 120.0})
    steady = ffsm.Disturbance(base_wrench=lambda t: np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.03]))
    hold = BaseControl("controlled-floating", kp=FLY["kp"], kd=FLY["kd"])
    bare = _run(p2case, horizon=400.0, wheels=wheels, disturbance=steady, base_control=hold, log_every=100)
    dump = _run(p2case, horizon=400.0, wheels=wheels, disturbance=steady, thrusters=Thrusters(**THRUST),
                base_control=_held_unloading(unload_to=0.4, unload_gain=0.5), log_every=100)
    rb, rd = np.abs(bare.wheel_speed.values[:, 0]), np.abs(dump.wheel_speed.values[:, 0])
    moved = np.linalg.norm(dump.q.values[:, :3] - dump.q.values[0, :3], axis=1).max()
    print(f"\n400 s under 0.03 N m: wheel speed max {rb.max():.4g} rad/s held alone ({bare.attrs['status']} at "
          f"{bare.attrs.get('stop_time', 400.0)} s), {rd.max():.4g} rad/s unloaded ({dump.attrs['status']}); base "
          f"turned at most {np.degrees(_turned(dump).max()):.3g}°, moved {1e3 * moved:.3g} mm")
    assert bare.attrs["wheel_speed_saturated_time"] > 10.0 and bare.attrs["status"] != "ok"
    assert dump.attrs["status"] == "ok" and float(dump.time.values[-1]) >= 399.9
    assert rd.max() < 0.82 * 120.0 and dump.attrs["wheel_speed_saturated_time"] == 0.0
    assert np.degrees(_turned(dump).max()) < 2.0
    assert np.all(dump.thrust.values[:, :3] == 0.0) and dump.attrs["thrust_impulse"] == 0.0
    assert dump.attrs["thrust_angular_impulse"] > 5.0


def test_the_metrics_report_the_impulse_the_wheel_momentum_and_the_saturation_time(p2case):
    from ffsm.results.metrics import metrics

    wheels = ReactionWheels(**{**WHEEL, "speed_max": 30.0}, speed0=29.0)
    ds = _run(p2case, horizon=1.0, wheels=wheels, thrusters=Thrusters(**THRUST),
              base_control=BaseControl("free-flying", **FLY))
    m = metrics(ds)
    rate = np.abs(ds.wheel_speed.values[:, 0])
    assert (rate >= 30.0).any()
    assert m["wheel_speed_saturated_time"] == pytest.approx((rate >= 30.0).sum() * 1e-3)
    assert m["wheel_momentum_max"] == pytest.approx(0.05 * rate.max(), rel=1e-12)
    assert m["thrust_impulse"] == pytest.approx(ds.attrs["thrust_impulse"]) and m["thrust_impulse"] > 0.0
    assert ds.attrs["wheel_momentum_max"] == pytest.approx(m["wheel_momentum_max"])
    # the thrusters' impulse is no drift: the drift is that of h_I − P_I, the integrator's
    assert np.abs(ds.impulse.values).max() > 0.1 and m["momentum_drift_max"] < 1e-9
    from ffsm.results.metrics import summary_row

    row = summary_row("p2", "PPASTDO", m)
    for name in ("wheel_momentum_max", "wheel_speed_saturated_time", "thrust_impulse", "thrust_angular_impulse"):
        assert row[name] == m[name], name
    bare = metrics(_run(p2case, horizon=0.1))
    assert "thrust_impulse" not in bare and "thrust_impulse" not in summary_row("p2", "PPASTDO", bare)


def test_what_a_user_sees_of_a_run_names_the_wheel_momentum_the_saturation_time_and_the_impulse(tmp_path):
    """`ffsm run` of the free-flying P2 (two controllers): its summary lines, summary.md and report.html carry the
    wheels' largest momentum, their time at the speed limit and the thrusters' impulse as metrics.json has them; a
    run without base actuators prints none of them."""
    import json
    from pathlib import Path

    from typer.testing import CliRunner

    from ffsm.cli import app
    from ffsm.results.metrics import BASE_COLUMNS, unit_of

    root = Path(__file__).parents[1]
    text = (root / "scenarios/p2_free_flying.toml").read_text(encoding="utf-8")
    assert "speed_max = 600.0 " in text
    scenario = tmp_path / "p2_free_flying_small_wheel.toml"  # a wheel the arm's reaction takes to its limit
    scenario.write_text(text.replace("speed_max = 600.0 ", "speed_max = 30.0 "), encoding="utf-8")
    out = tmp_path / "ff"
    r = CliRunner().invoke(app, ["run", str(scenario), "-o", str(out), "-c", "PPASTDO,PPSMC", "--horizon", "0.3",
                                 "--no-figures"])
    assert r.exit_code == 0, r.output
    md = (out / "summary.md").read_text(encoding="utf-8")
    r2 = CliRunner().invoke(app, ["report", str(out)])
    assert r2.exit_code == 0, r2.output
    page = (out / "report.html").read_text(encoding="utf-8")
    for kind in ("PPASTDO", "PPSMC"):
        m = json.loads((out / kind / "metrics.json").read_text(encoding="utf-8"))
        assert m["wheel_momentum_max"] > 1.0 and m["thrust_impulse"] > 0.5  # the wheel and thrusters at work
        assert m["wheel_speed_saturated_time"] > 0.0
        line = next(ln for ln in r.output.splitlines() if f" {kind} " in ln and "margin" in ln)
        assert line.endswith("  tau_max: none"), line  # the plant's saturation stays last (API.md)
        for name in BASE_COLUMNS:
            assert f"{name} {m[name]:.3g} {unit_of(name)}" in line, (name, line)
        row = next(ln for ln in md.splitlines() if f"| {kind} |" in ln)
        cells = dict(zip([c.strip() for c in md.splitlines()[0].strip("|").split("|")],
                         [c.strip() for c in row.strip("|").split("|")], strict=True))
        for name in ("wheel_momentum_max", "wheel_speed_saturated_time", "thrust_impulse"):
            assert float(cells[name]) == pytest.approx(m[name], rel=1e-3), name
            assert f'<td data-v="{m[name]!r}">' in page, name  # the report's summary table, sortable by it
    assert "wheel_momentum_max [N m s]" in md and "thrust_impulse [N s]" in md
    for name in ("wheel_<wbr>momentum_<wbr>max", "wheel_<wbr>speed_<wbr>saturated_<wbr>time", "thrust_<wbr>impulse"):
        assert name in page, name
    r = CliRunner().invoke(app, ["run", str(root / P2_NOMINAL), "-o", str(tmp_path / "bare"), "-c", "PPASTDO",
                                 "--horizon", "0.3", "--no-figures"])
    line = next(ln for ln in r.output.splitlines() if "PPASTDO" in ln and "margin" in ln)
    assert not any(name in line for name in BASE_COLUMNS), line


@pytest.mark.parametrize(("kwargs", "words"), [
    ({"force_max": 0.0, "torque_max": 1.0}, ["base.thrusters.force_max", "axis x", "> 0"]),
    ({"force_max": [1.0, 2.0], "torque_max": 1.0}, ["base.thrusters.force_max", "list of 3"]),
    ({"force_max": 1.0, "torque_max": [1.0, float("inf"), 1.0]}, ["base.thrusters.torque_max", "axis y", "inf"]),
    ({"force_max": 1.0, "torque_max": 1.0, "impulse_bit": -0.1}, ["base.thrusters.impulse_bit", "-0.1", "≥ 0"]),
    ({"force_max": 1.0, "torque_max": 1.0, "angular_impulse_bit": float("nan")},
     ["base.thrusters.angular_impulse_bit", "nan"]),
    ({"force_max": "x", "torque_max": 1.0}, ["base.thrusters.force_max", "'x'"]),
])
def test_bad_thrusters_are_refused_in_one_line(kwargs, words):
    refusal_line(ModelError, Thrusters, kwargs, words)


@pytest.mark.parametrize(("kwargs", "words"), [
    ({"mode": "free-flying", "kp": 1.0, "kd": 1.0, "kd_position": 1.0}, ["base.control.kp_position", "None", "> 0"]),
    ({**FLY, "mode": "free-flying", "kd_position": -1.0}, ["base.control.kd_position", "-1.0", "> 0"]),
    ({**FLY, "mode": "free-flying", "position": [0.0, 1.0]}, ["base.control.position", "3-vector"]),
    ({**FLY, "mode": "free-flying", "unload_at": 0.0, "unload_gain": 1.0}, ["base.control.unload_at", "(0, 1]"]),
    ({**FLY, "mode": "free-flying", "unload_at": 0.8}, ["base.control.unload_gain", "None", "> 0"]),
    ({**FLY, "mode": "free-flying", "unload_at": 0.8, "unload_gain": 1.0, "unload_to": 0.8},
     ["base.control.unload_to", "0.8", "[0, unload_at = 0.8)"]),
    ({**FLY, "mode": "free-flying", "unload_to": 0.3}, ["base.control.unload_to", "with unload_at only"]),
    ({"mode": "controlled-floating", "kp": 1.0, "kd": 1.0, "kd_position": 1.0},
     ["base.control.kd_position", "free-flying' only"]),
    ({"mode": "controlled-floating", "kp": 1.0, "kd": 1.0, "unload_at": 0.5},
     ["base.control.unload_gain", "None", "> 0"]),
    ({"mode": "free-floating", "unload_at": 0.5, "unload_gain": 1.0},
     ["base.control.unload_at", "0.5", "'controlled-floating' or 'free-flying' only", "'free-floating'"]),
    ({"mode": "free-floating", "unload_gain": 1.0}, ["base.control.unload_gain", "controlled-floating"]),
    ({"mode": "free-flyer"}, ["base.control.mode", "'free-flyer'", "'free-flying'"]),
])
def test_a_bad_free_flying_control_is_refused_in_one_line(kwargs, words):
    refusal_line(ModelError, BaseControl, kwargs, words)


def test_simulate_refuses_a_free_flying_base_without_its_actuators(p2case):
    fly = BaseControl("free-flying", **FLY)
    with pytest.raises(ControlError, match=r"base\.control\.mode = 'free-flying' needs thrusters"):
        _run(p2case, horizon=0.1, wheels=ReactionWheels(**WHEEL), base_control=fly)
    with pytest.raises(ControlError, match=r"base\.control\.mode = 'free-flying' needs reaction wheels"):
        _run(p2case, horizon=0.1, thrusters=Thrusters(**THRUST), base_control=fly)
    with pytest.raises(ControlError, match=r"thrusters = 3: expected an ffsm\.Thrusters"):
        _run(p2case, horizon=0.1, thrusters=3)
    with pytest.raises(ControlError, match=r"base\.control\.unload_at = 0\.8: momentum management needs thrusters"):
        _run(p2case, horizon=0.1, wheels=ReactionWheels(**WHEEL),
             base_control=BaseControl("controlled-floating", kp=FLY["kp"], kd=FLY["kd"], unload_at=0.8,
                                      unload_gain=1.0))
    with pytest.raises(ControlError, match=r"unload_at = 0\.8: .* no wheel has one"):
        _run(p2case, horizon=0.1, wheels=ReactionWheels([[0, 0, 1]], 0.05), thrusters=Thrusters(**THRUST),
             base_control=BaseControl("free-flying", **FLY, unload_at=0.8, unload_gain=1.0))
