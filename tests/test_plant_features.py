"""The true plant's features (THEORY §12b): flexible joints, friction, latency, actuators.

Each against another way of computing the same thing: the stiff limit against the rigid arm with the
rotors' inertia on its diagonal (an independent RK4 on H + diag(0, B)), energy and momentum over a free
motion, the accelerations against Pinocchio's ABA, stick–slip against a single joint whose inertia is
constant, the actuator's closed form against a fine Euler integration, the delays against the state
they delay, and the features' absence bit for bit against the loop without them.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import ffsm
import ffsm.sim.features as F
from ffsm.errors import ControlError
from ffsm.model.model import Body, Frame, Model
from ffsm.scenario.load import load
from ffsm.sim.features import feature_group
from ffsm.sim.integrator import plant_rates, rkmk4_step
from ffsm.sim.loop import feature_sense, sense, sense_workspace
from ffsm.sim.plant_kernels import actuator_at

P2_UNCERTAIN = "scenarios/p2_uncertain.toml"


def _group(model, features, q0, v0, Ts=1e-3, rows=4):
    return feature_group(features, model, Ts, q0, v0, rows)


def _step(model, q, v, tau3, h, feat):
    a = model.arrays
    return rkmk4_step(a.parent, a.jtype, a.placement, a.S, a.I6, a.gravity, q, v, tau3, np.zeros((3, 6)), h, None,
                      feat)


def _p2_state(seed=3):
    """P2 moving (joint rates) with a nonzero momentum."""
    m = ffsm.planar_2dof()
    rng = np.random.default_rng(seed)
    q0 = m.configuration(np.array([0.4, 1.1]))
    v0 = ffsm.initial_state(m, np.array([0.4, 1.1]), rng.normal(size=2) * 1.5, rng.normal(size=6))[1]
    return m, q0, v0


# ----------------------------------------------------------------------------------- stiffness → ∞


def _rigid_with_rotors(model, q0, v0, B, h, steps):
    """Θ(t) of the rigid arm with each rotor's B added to its joint's diagonal, (H + diag(0, B)) ν̇ = −c, by
    classical RK4 on (Θ, ν): free floating without gravity, H and c do not depend on the base pose."""
    n = model.n
    Ba = np.concatenate([np.zeros(6), B])

    def f(th, v):
        q = model.configuration(th)
        H = ffsm.mass_matrix(model, q) + np.diag(Ba)
        return v[6:], np.linalg.solve(H, -ffsm.bias_force(model, q, v))

    th, v = q0[7:].copy(), v0.copy()
    out = [th.copy()]
    for _ in range(steps):
        k1 = f(th, v)
        k2 = f(th + 0.5 * h * k1[0], v + 0.5 * h * k1[1])
        k3 = f(th + 0.5 * h * k2[0], v + 0.5 * h * k2[1])
        k4 = f(th + h * k3[0], v + h * k3[1])
        th = th + h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        v = v + h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
        out.append(th.copy())
    assert th.shape == (n,)
    return np.array(out)


def _flexible_run(model, q0, v0, fj, h, steps, tau=None):
    feat = _group(model, ffsm.PlantFeatures(joints=fj), q0, v0)
    tau3 = np.zeros((3, model.n)) if tau is None else tau
    q, v = q0.copy(), v0.copy()
    th = [q[7:].copy()]
    for _ in range(steps):
        q, v = _step(model, q, v, tau3, h, feat)
        th.append(q[7:].copy())
    return np.array(th), q, v, feat


def test_stiff_joints_converge_to_the_rigid_arm_with_its_rotors_like_one_over_k():
    m, q0, v0 = _p2_state()
    h, steps = 2e-4, 1500  # 0.3 s of free motion: the Coriolis torques load the springs
    B = 100.0**2 * 1e-4 * np.ones(2)
    ref = _rigid_with_rotors(m, q0, v0, B, h, steps)
    Ks = [2e4, 8e4, 3.2e5]
    errs = []
    for K in Ks:
        th, *_ = _flexible_run(m, q0, v0, ffsm.FlexibleJoints(stiffness=K, damping=0.0), h, steps)
        errs.append(float(np.abs(th - ref).max()))
    slope = np.polyfit(np.log(Ks), np.log(errs), 1)[0]
    print(f"\nstiff limit: max |Θ − Θ_rigid+B| = {errs} for K = {Ks}; slope {slope:.3f}")
    assert errs[-1] < 1e-4
    assert -1.15 < slope < -0.85, (errs, slope)


# ----------------------------------------------------------------------------------- energy, momentum


def _energy(model, q, v, feat):
    P, W = feat
    K, B = P[1], P[3]
    nf = K.shape[0]
    x = W[0]
    th, om = x[:nf], x[nf:]
    link = 0.5 * v @ ffsm.mass_matrix(model, q) @ v
    return link + 0.5 * np.sum(B * om**2) + 0.5 * np.sum(K * (th - q[7:])**2)


def test_energy_with_the_springs_and_momentum_are_kept_to_fourth_order():
    """No damping, friction or torque: E = ½νᵀHν + ½Bθ̇² + ½K(θ − q)² and h_I drift at least like h⁴ (the
    energy of RK4's oscillatory part like h⁵: its amplitude error per step is (hω)⁶/144)."""
    m, q0, v0 = _p2_state(5)
    fj = ffsm.FlexibleJoints(stiffness=3e3, damping=0.0, rotor_inertia=2e-5)
    T = 0.5
    drift, mom = [], []
    for h in (2e-3, 1e-3, 5e-4):
        feat = _group(m, ffsm.PlantFeatures(joints=fj), q0, v0)
        feat[1][0][:2] += np.array([0.02, -0.03])  # the springs start loaded
        e0 = _energy(m, q0, v0, feat)
        h0 = ffsm.momentum(m, q0, v0)
        q, v = q0.copy(), v0.copy()
        for _ in range(int(round(T / h))):
            q, v = _step(m, q, v, np.zeros((3, 2)), h, feat)
        drift.append(abs(_energy(m, q, v, feat) - e0) / e0)
        mom.append(float(np.linalg.norm(ffsm.momentum(m, q, v) - h0) / np.linalg.norm(h0)))
    re = [drift[i] / drift[i + 1] for i in range(2)]
    rm = [mom[i] / mom[i + 1] for i in range(2)]
    print(f"\nenergy drift {drift} (ratios {re}); momentum drift {mom} (ratios {rm})")
    assert min(re) > 12.0 and min(rm) > 12.0, (drift, mom)
    assert drift[-1] < 1e-5 and mom[-1] < 1e-7


# ----------------------------------------------------------------------------------- against Pinocchio


def test_flexible_accelerations_agree_with_pinocchio_aba_plus_the_rotor_equation():
    pin = pytest.importorskip("pinocchio")
    from pinocchio_bridge import PinBridge, random_state, rel_err
    from test_mount import ARMS, MOUNT, SAT, hand_written

    xml, root, tool = ARMS["ur5"]
    from ffsm.model.urdf import load_urdf_string

    arm = load_urdf_string(xml, tools={"tool": tool}, source="ur5.urdf", base=SAT, mount=MOUNT)
    br = PinBridge(hand_written(xml, root), arm, tools={"tool": tool})
    names = arm.joint_names
    flexible = names[::2]
    fj = ffsm.FlexibleJoints(stiffness={names[0]: 3e4, names[2]: 1e4}, damping=[2.0, 3.0, 4.0],
                             rotor_inertia=2e-4, gear_ratio=[100.0, 120.0, 80.0], flexible=flexible)
    fr = ffsm.Friction(coulomb=0.4, static=0.6, stribeck_velocity=0.05, viscous=0.2, smoothing=0.01)
    rng = np.random.default_rng(11)
    worst = 0.0
    for _ in range(4):
        q, v = random_state(rng, arm)
        feat = _group(arm, ffsm.PlantFeatures(joints=fj, friction=fr), q, v)
        idx = [0, 2, 4]  # the values as written above, not as ffsm reads them
        K, D = np.array([3e4, 1e4, 2e4]), np.array([2.0, 3.0, 4.0])
        B = np.array([100.0, 120.0, 80.0])**2 * 2e-4
        x = feat[1][0]
        x[:] = np.concatenate([q[7 + np.array(idx)] + rng.normal(size=3) * 0.01,
                               v[6 + np.array(idx)] + rng.normal(size=3)])
        tau_a = rng.normal(size=arm.n) * 5.0  # delivered torques
        tau_d = rng.normal(size=arm.n)  # link-side inputs (a disturbance)
        tau_w = tau_d.copy()
        rigid = [j for j in range(arm.n) if j not in idx]
        tau_w[rigid] += tau_a[rigid]
        feat[1][4][0] = tau_a
        a = arm.arrays
        vdot, xdot = plant_rates(a.parent, a.jtype, a.placement, a.S, a.I6, a.gravity, q, v, tau_w, feat)
        # the independent model: friction and springs written out here, the links by Pinocchio
        def tf(j, w):
            c, s, vs, fv, eps = 0.4, 0.6, 0.05, 0.2, 0.01
            return (c + (s - c) * math.exp(-(w / vs)**2)) * math.tanh(w / eps) + fv * w

        nf = len(idx)
        tau_link = tau_d.copy()
        th_dd = np.empty(nf)
        for j in range(arm.n):
            if j in idx:
                i = idx.index(j)
                tj = K[i] * (x[i] - q[7 + j]) + D[i] * (x[nf + i] - v[6 + j])
                tau_link[j] += tj
                th_dd[i] = (tau_a[j] - tf(j, x[nf + i]) - tj) / B[i]
            else:
                tau_link[j] += tau_a[j] - tf(j, v[6 + j])
        ref = br.from_v(pin.aba(br.model, br.data, br.q(q), br.v(v), br.tau(tau_link)))
        worst = max(worst, rel_err(vdot, ref), rel_err(xdot[nf:], th_dd), rel_err(xdot[:nf], x[nf:]))
    print(f"\nflexible UR5 against Pinocchio: largest relative deviation {worst:.1e}")
    assert worst < 1e-9


def test_the_reduced_model_is_the_limit_of_rotors_as_bodies_like_one_over_the_gear_ratio():
    """Pinocchio with each rotor a body on its own joint, on the parent link at the joint's place and axis (axial
    inertia J, its coordinate φ = N θ, driven by (τ_a − τ_j)/N, the link by τ_j): it has the coupling of the rotor's
    spin with its carrier that the reduced model neglects (THEORY §12b), of order J N = B/N. At fixed B, the
    reduced model's accelerations are its limit as N → ∞, the difference ∝ 1/N."""
    pin = pytest.importorskip("pinocchio")
    from ffsm.model.urdf import load_urdf_string
    from pinocchio_bridge import PinBridge, random_state
    from test_mount import ARMS, MOUNT, SAT, hand_written

    xml, root, tool = ARMS["ur5"]
    arm = load_urdf_string(xml, tools={"tool": tool}, source="ur5.urdf", base=SAT, mount=MOUNT)
    br = PinBridge(hand_written(xml, root), arm, tools={"tool": tool})
    names, n = arm.joint_names, arm.n
    K, D, B = 2e4, 3.0, 0.5  # B fixed: J = B/N²
    rng = np.random.default_rng(8)
    states = [random_state(rng, arm) for _ in range(3)]
    extra = [(rng.normal(size=n) * 0.01, rng.normal(size=n), rng.normal(size=n) * 5.0) for _ in states]
    diffs = []
    Ns = [50.0, 100.0, 200.0, 400.0]
    for N in Ns:
        J = B / N**2
        pm = br.model.copy()
        rotor = []
        for j, nm in enumerate(names):
            jid = pm.getJointId(nm)
            axis = np.asarray(arm.bodies[j + 1].axis, float)
            rid = pm.addJoint(pm.parents[jid], br.model.joints[jid], pm.jointPlacements[jid], f"rotor_{nm}")
            pm.appendBodyToJoint(rid, pin.Inertia(0.0, np.zeros(3), J * np.outer(axis, axis)), pin.SE3.Identity())
            rotor.append(rid)
        pd = pm.createData()
        worst = 0.0
        for (q, v), (dth, dom, tau_a) in zip(states, extra, strict=True):
            th, om = q[7:] + dth, v[6:] + dom
            tj = K * (th - q[7:]) + D * (om - v[6:])
            qe, ve, te = np.zeros(pm.nq), np.zeros(pm.nv), np.zeros(pm.nv)
            qe[:br.model.nq], ve[:br.model.nv], te[:br.model.nv] = br.q(q), br.v(v), br.tau(tj)
            for j, rid in enumerate(rotor):
                jm = pm.joints[rid]
                qe[jm.idx_q], ve[jm.idx_v], te[jm.idx_v] = N * th[j], N * om[j], (tau_a[j] - tj[j]) / N
            a = pin.aba(pm, pd, qe, ve, te)
            full_links = br.from_v(a[:br.model.nv])
            full_motor = np.array([a[pm.joints[rid].idx_v] / N for rid in rotor])
            feat = _group(arm, ffsm.PlantFeatures(joints=ffsm.FlexibleJoints(stiffness=K, damping=D,
                                                                               rotor_inertia=J, gear_ratio=N)), q, v)
            feat[1][0][:] = np.concatenate([th, om])
            feat[1][4][0] = tau_a
            ar = arm.arrays
            vdot, xdot = plant_rates(ar.parent, ar.jtype, ar.placement, ar.S, ar.I6, ar.gravity, q, v, np.zeros(n),
                                     feat)
            scale = np.abs(np.concatenate([full_links, full_motor])).max()
            worst = max(worst, np.abs(np.concatenate([vdot - full_links, xdot[n:] - full_motor])).max() / scale)
        diffs.append(worst)
    slope = np.polyfit(np.log(Ns), np.log(diffs), 1)[0]
    print(f"\nreduced vs rotors as bodies (UR5, B = {B} kg·m²): relative difference {diffs} for N = {Ns}; "
          f"slope {slope:.3f}")
    assert -1.15 < slope < -0.85, (diffs, slope)
    assert diffs[1] < 0.05


# ----------------------------------------------------------------------------------- friction


def _wheel():
    """A wheel on the base's CoM, its axis through both CoMs: M* = J_w J_b/(J_w + J_b) whatever Θ."""
    bodies = [Body("base", -1, "base", None, np.eye(4), np.zeros(3), 10.0, np.zeros(3), np.diag([1.0, 1.0, 2.0])),
              Body("wheel", 0, "revolute", "j", np.eye(4), np.array([0.0, 0.0, 1.0]), 1.0, np.zeros(3),
                   np.diag([0.3, 0.3, 0.5]))]
    return Model(bodies, [Frame("tool", 1, np.eye(4))], name="wheel"), 0.5 * 2.0 / 2.5


def _wheel_run(fr, tau, T, h):
    m, J = _wheel()
    q0, v0 = m.configuration(np.zeros(1)), np.zeros(m.nv)
    feat = _group(m, ffsm.PlantFeatures(friction=fr), q0, v0)
    q, v = q0, v0
    w = [0.0]
    for _ in range(int(round(T / h))):
        q, v = _step(m, q, v, np.full((3, 1), tau), h, feat)
        w.append(v[6])
    return np.array(w), J, q


def test_above_breakaway_the_joint_slides_at_coulomb_acceleration():
    fr = ffsm.Friction(coulomb=0.5, static=0.5, stribeck_velocity=0.01, viscous=0.0, smoothing=1e-4)
    tau = 0.9
    w, J, _ = _wheel_run(fr, tau, 0.2, 2e-5)
    acc = (w[10000] - w[5000]) / 0.1  # past the regularisation: w ≫ ε
    assert w[5000] > 1e3 * 1e-4
    assert acc == pytest.approx((tau - 0.5) / J, rel=1e-9)


def test_below_breakaway_the_joint_creeps_no_faster_than_the_stated_bound():
    fr = ffsm.Friction(coulomb=0.5, static=0.8, stribeck_velocity=0.01, viscous=0.1, smoothing=1e-3)
    tau = 0.6  # between coulomb and static: a Coulomb joint would slide, this one must stick
    bound = fr.creep_velocity(tau)
    assert bound == pytest.approx(1e-3 * math.atanh(tau / 0.8), rel=0.05)  # ε atanh(τ/F_s) while ≪ v_s
    w, _, q = _wheel_run(fr, tau, 2.0, 2.5e-4)
    print(f"\ncreep: max |w| = {np.abs(w).max():.4e} rad/s, bound {bound:.4e} rad/s, moved {q[7]:.3e} rad in 2 s")
    assert np.abs(w).max() <= bound * (1 + 1e-9)
    assert w[-1] >= 0.99 * bound  # the bound is what it reaches, not a loose one
    assert q[7] <= bound * 2.0


# ----------------------------------------------------------------------------------- actuators


@pytest.mark.parametrize("wb,r,tc,t0", [(2 * np.pi * 50, 1e3, 8.0, -1.0),  # ramp, then the exponential
                                        (2 * np.pi * 50, 1e5, -3.0, 2.0),  # the lag alone (never at the limit)
                                        (0.0, 500.0, -2.0, 1.5),  # the rate limit alone
                                        (2 * np.pi * 5, 40.0, -2.0, 1.5)])
def test_actuator_closed_form_against_fine_euler(wb, r, tc, t0):
    dt, T = 2e-7, 0.02
    x, worst = t0, 0.0
    for k in range(1, int(round(T / dt)) + 1):
        rate = wb * (tc - x) if wb > 0 else (math.inf if tc > x else -math.inf)
        rate = max(-r, min(r, rate))
        x = x + dt * rate
        if wb == 0.0 and (x - tc) * (t0 - tc) < 0:
            x = tc  # a pure rate limit stops at the command
        if k % 1000 == 0:
            worst = max(worst, abs(actuator_at(tc, t0, wb, r, k * dt) - x))
    assert worst < 2e-5 * abs(tc - t0), worst


# ----------------------------------------------------------------------------------- latency


def test_each_sensor_group_reads_the_state_of_d_samples_before():
    m, q0, v0 = _p2_state()
    Ts = 1e-3
    lat = ffsm.Latency(encoders=2e-3, base=1e-3, tool=4e-3, compute=3e-3)
    feat = _group(m, ffsm.PlantFeatures(latency=lat), q0, v0, Ts)
    a = m.arrays
    body, off = m.frame("tool")
    rng = np.random.default_rng(2)
    states = [(q0, v0)] + [(m.configuration(rng.uniform(-1, 1, 2), rng.normal(size=3)), rng.normal(size=m.nv))
                           for _ in range(8)]
    ws = sense_workspace(m.nq, m.nv, a.parent.shape[0])
    zero_noise, quant = np.zeros(18 + 2 * m.n), np.zeros(2)
    for k, (q, v) in enumerate(states):
        gt = sense(a.parent, a.jtype, a.placement, a.S, body, off, a.parent, a.jtype, a.placement, a.S, body, off, q, v,
                   zero_noise, quant, False)[0]
        feature_sense(feat, k, q, v, gt, zero_noise, quant, False, ws, a.parent, a.jtype, a.placement, a.S, body, off)
        qe, ve = states[max(k - 2, 0)]
        qb, vb = states[max(k - 1, 0)]
        qt, vt = states[max(k - 4, 0)]
        assert np.array_equal(ws[0][7:], qe[7:]) and np.array_equal(ws[1][6:], ve[6:])
        assert np.array_equal(ws[0][:7], qb[:7]) and np.array_equal(ws[1][:6], vb[:6])
        gt_d = sense(a.parent, a.jtype, a.placement, a.S, body, off, a.parent, a.jtype, a.placement, a.S, body, off,
                     qt, vt, zero_noise, quant, False)[0]
        assert np.array_equal(ws[2], gt_d)


def test_motor_side_encoders_read_the_rotor_of_a_flexible_joint_and_the_link_of_a_rigid_one():
    m, q0, v0 = _p2_state()
    fj = ffsm.FlexibleJoints(encoders="motor", flexible=["joint2"])
    feat = _group(m, ffsm.PlantFeatures(joints=fj), q0, v0)
    feat[1][0][:] = [q0[8] + 0.01, v0[7] - 0.2]  # the rotor of joint2, deflected
    a = m.arrays
    body, off = m.frame("tool")
    ws = sense_workspace(m.nq, m.nv, a.parent.shape[0])
    zero_noise, quant = np.zeros(18 + 2 * m.n), np.zeros(2)
    gt = sense(a.parent, a.jtype, a.placement, a.S, body, off, a.parent, a.jtype, a.placement, a.S, body, off, q0, v0,
               zero_noise, quant, False)[0]
    feature_sense(feat, 0, q0, v0, gt, zero_noise, quant, False, ws, a.parent, a.jtype, a.placement, a.S, body, off)
    assert ws[0][7] == q0[7] and ws[1][6] == v0[6]  # joint1 is rigid: its link
    assert ws[0][8] == q0[8] + 0.01 and ws[1][7] == v0[7] - 0.2  # joint2: its motor
    assert np.array_equal(ws[0][:7], q0[:7]) and np.array_equal(ws[2], gt)


@pytest.fixture(scope="module")
def p2():
    return load(P2_UNCERTAIN)


def _run(case, features, horizon=2.0, kind="PPASTDO"):
    kw = dict(case.sim_kwargs)
    kw["horizon"] = horizon
    kw["log_every"] = 1
    return ffsm.simulate(case.plant, case.controller(kind), case.trajectory, features=features, **kw)


def test_compute_delay_applies_the_command_of_d_samples_before(p2):
    ds = _run(p2, ffsm.PlantFeatures(latency=ffsm.Latency(compute=3e-3)), horizon=0.5)
    tau, dl = ds.tau.values, ds.tau_delivered.values
    assert np.array_equal(dl[3:], tau[:-3])
    assert np.all(dl[:3] == 0.0)


def test_the_loop_delivers_the_actuator_closed_form_sample_after_sample(p2):
    act = ffsm.Actuators(bandwidth=80.0, rate_limit=2e4)
    ds = _run(p2, ffsm.PlantFeatures(actuators=act), horizon=0.3)
    tau, dl = ds.tau.values, ds.tau_delivered.values
    wb, Ts = 2 * np.pi * 80.0, 1e-3
    assert np.array_equal(dl[0], np.zeros(2))  # τ_a(0) = 0, and the lag is continuous
    for k in range(1, 50):
        for j in range(2):
            want = actuator_at(tau[k - 1, j], dl[k - 1, j], wb, 2e4, Ts)
            assert dl[k, j] == pytest.approx(want, rel=1e-13, abs=1e-12)


# ----------------------------------------------------------------------------------- absent = today's loop


def test_no_feature_and_zero_delays_are_todays_loop_bit_for_bit(p2, monkeypatch):
    ref = _run(p2, None)
    none = _run(p2, ffsm.PlantFeatures(latency=ffsm.Latency()))  # declared but zero: dispatched to today's loop
    assert "tau_delivered" not in none and "plant_features" not in none.attrs
    # and the features' own path with zero delays, nothing else: the same numbers
    monkeypatch.setattr(F.PlantFeatures, "declared_for", lambda self, plant: True)
    forced = _run(p2, ffsm.PlantFeatures(latency=ffsm.Latency()))
    assert "tau_delivered" in forced
    for ds in (none, forced):
        for var in ("q", "v", "tau", "e"):
            assert np.array_equal(ds[var].values, ref[var].values), var
    assert np.array_equal(forced.tau_delivered.values, forced.tau.values)


# ----------------------------------------------------------------------------------- the funnel with them


def test_p2_keeps_its_funnel_with_mild_features_and_fails_cleanly_with_a_harsh_delay(p2):
    """Mild: a stiff joint with a light rotor (B = 0.01 kg·m², against P2's M*_jj of 2.2 and 0.75 kg·m²: the
    controller's rigid model does not know B), the default friction smoothed to 0.01 rad/s, the base and the
    camera one sample late, a 200 Hz actuator. (One sample more in the velocity loop, encoders or compute,
    and this funnel breaks between 5 and 15 s.) Harsh: the camera 40 samples late (20 still keep it)."""
    mild = ffsm.PlantFeatures(joints=ffsm.FlexibleJoints(stiffness=1e5, rotor_inertia=1e-6),
                              friction=ffsm.Friction(smoothing=1e-2),
                              latency=ffsm.Latency(base=1e-3, tool=1e-3),
                              actuators=ffsm.Actuators(bandwidth=200.0, rate_limit=1e5))
    ds = _run(p2, mild, horizon=p2.sim_kwargs["horizon"])
    assert ds.attrs["status"] == "ok", (ds.attrs["status"], ds.attrs.get("stop_time"))
    assert "motor_position" in ds and "plant_features" in ds.attrs
    harsh = _run(p2, ffsm.PlantFeatures(latency=ffsm.Latency(tool=40e-3)), horizon=p2.sim_kwargs["horizon"])
    assert harsh.attrs["status"] == "funnel_violation"
    assert harsh.sizes["time"] > 1 and harsh.attrs["stop_time"] < p2.sim_kwargs["horizon"]
    assert np.all(np.isfinite(harsh.q.values))


# ----------------------------------------------------------------------------------- refusals


@pytest.mark.parametrize("features,words", [
    (ffsm.PlantFeatures(joints=ffsm.FlexibleJoints(stiffness=-1.0)), ["joints.stiffness = -1.0", "(0, 1e+09]"]),
    (ffsm.PlantFeatures(friction=ffsm.Friction(coulomb=0.9, static=0.5)), ["friction.static = 0.5", "coulomb = 0.9"]),
    (ffsm.PlantFeatures(latency=ffsm.Latency(tool=1.5e-3)), ["latency.tool = 0.0015 s", "1.5 samples",
                                                             "0.001 s or 0.002 s"]),
    (ffsm.PlantFeatures(joints=ffsm.FlexibleJoints(flexible=["joint1", "elbow"])), ["joints.flexible",
                                                                                    "'elbow'"]),
    (ffsm.PlantFeatures(joints=ffsm.FlexibleJoints(encoders="shaft")), ["joints.encoders = 'shaft'"]),
    (ffsm.PlantFeatures(actuators=ffsm.Actuators(bandwidth=0.0)), ["actuators.bandwidth = 0.0"]),
    (ffsm.PlantFeatures(joints=ffsm.FlexibleJoints(stiffness=1e9, rotor_inertia=1e-6)),
     ["rad/s", "substeps per Ts", "features.joints.stiffness ≤ ", "Ts ≤ "]),
])
def test_bad_values_are_refused_in_one_line(p2, features, words):
    with pytest.raises(ControlError) as exc:
        _run(p2, features, horizon=0.01)
    msg = str(exc.value)
    assert "\n" not in msg
    for w in words:
        assert w in msg, (w, msg)


def test_explicit_substeps_below_what_a_spring_needs_are_refused(p2):
    stiff = ffsm.PlantFeatures(joints=ffsm.FlexibleJoints(stiffness=1e6))
    with pytest.raises(ControlError, match="raise substeps to"):
        kw = dict(p2.sim_kwargs, horizon=0.01, substeps=1)
        ffsm.simulate(p2.plant, p2.controller("PPASTDO"), p2.trajectory, features=stiff, **kw)
    ds = _run(p2, stiff, horizon=0.01)  # left to the rule, it takes what the spring needs
    need, _ = F.substeps_needed(stiff, p2.plant, p2.plant.configuration(np.array([0.3, 1.2])), 1e-3)
    assert ds.attrs["substeps"] == need > 1


def _ur5():
    case = load("scenarios/ur5_satellite.toml")
    kw = case.sim_kwargs
    return case.plant, case.plant.configuration(kw["theta0"], kw["base_position"], kw["base_quaternion"])


def _advised(msg: str):
    """The refusal's advice as numbers: ({joint: K_max}, ε_min or None, T_s max)."""
    import re

    m = re.search(r"joints\.stiffness ≤ (.+?) N·m/rad", msg)
    soft = {nm: float(k) for k, nm in re.findall(r"([0-9.e+-]+) at '([^']+)'", m[1])} if m else {}
    e = re.search(r"friction\.smoothing ≥ ([0-9.e+-]+) rad/s", msg)
    ts = re.search(r"Ts ≤ ([0-9.e+-]+) s", msg)
    return soft, (float(e[1]) if e else None), float(ts[1])


def _with_stiffness(features, plant, soft: dict, factor: float = 1.0):
    import dataclasses

    idx, K, _, _ = F.flexible_parameters(features.joints, plant.joint_names)
    table = {plant.joint_names[j]: soft.get(plant.joint_names[j], float(K[i]) / factor) * factor
             for i, j in enumerate(idx)}
    return dataclasses.replace(features, joints=dataclasses.replace(features.joints, stiffness=table))


@pytest.mark.parametrize("case", ["friction on the UR5's light wrist", "a stiff spring on P2", "both on the UR5",
                                  "friction with a large viscous term on the UR5"])
def test_following_the_substep_refusals_numbers_runs_and_just_past_them_is_refused(p2, case):
    """THEORY §12b's substep rule refused with numbers: each bound it prints (T_s, each stiffness, the
    friction smoothing), followed alone, brings the substeps within the cap; 2 % past it is refused again."""
    import dataclasses

    fr = ffsm.Friction(coulomb=8.192, static=8.192 * 1.6, viscous=3000.0 if "viscous" in case else 0.1)
    if case == "a stiff spring on P2":
        plant, q0 = p2.plant, p2.plant.configuration(np.array([0.3, 1.2]))
        feats = ffsm.PlantFeatures(joints=ffsm.FlexibleJoints(stiffness=1e9, rotor_inertia=1e-6))
    else:
        plant, q0 = _ur5()
        joints = ffsm.FlexibleJoints(stiffness=5e8, rotor_inertia=1e-6) if case.startswith("both") else None
        feats = ffsm.PlantFeatures(joints=joints, friction=fr)
    ts = 2.5e-4
    with pytest.raises(ControlError) as exc:
        F.feature_substeps(feats, plant, q0, ts, None, 1)
    soft, eps, ts_max = _advised(str(exc.value))
    assert bool(soft) == (feats.joints is not None) and (eps is not None) == (feats.friction is not None)

    def ok(f, t):
        return F.feature_substeps(f, plant, q0, t, None, 1) <= F.SUBSTEP_CAP

    assert ok(feats, ts_max)
    with pytest.raises(ControlError):
        ok(feats, ts_max * 1.02)
    if soft and eps is None:  # a spring alone: the stiffness it names is enough
        assert ok(_with_stiffness(feats, plant, soft), ts)
        with pytest.raises(ControlError):
            ok(_with_stiffness(feats, plant, soft, 1.02), ts)
    if eps is not None and not soft:  # friction alone: the smoothing it names is enough
        assert ok(dataclasses.replace(feats, friction=dataclasses.replace(fr, smoothing=eps)), ts)
        with pytest.raises(ControlError):
            ok(dataclasses.replace(feats, friction=dataclasses.replace(fr, smoothing=eps / 1.02)), ts)
    if soft and eps is not None:  # both over the cap: both bounds together
        both = _with_stiffness(dataclasses.replace(feats, friction=dataclasses.replace(fr, smoothing=eps)), plant,
                               soft)
        assert ok(both, ts)


# ----------------------------------------------------------------------------------- scenario files


FEATURES_TOML = """
[plant.joints]
stiffness = { joint1 = 1.0e5 }
damping = 5.0
rotor_inertia = 1.0e-6
gear_ratio = [100.0, 80.0]
encoders = "link"

[plant.friction]
smoothing = 1e-2

[plant.latency]
base = 0.001
tool = 0.001

[plant.actuators]
bandwidth = 200.0
rate_limit = 1.0e5
"""


def _scenario(extra: str):
    from ffsm.scenario.load import build

    text = open(P2_UNCERTAIN).read() + extra
    return build(text, source="p2_features.toml", base_dir="scenarios")


def test_a_scenario_declares_the_features_and_its_result_logs_them():
    case = _scenario(FEATURES_TOML)
    f = case.sim_kwargs["features"]
    assert f.joints.stiffness == {"joint1": 1e5} and f.latency.tool == 1e-3 and f.actuators.bandwidth == 200.0
    idx, K, D, B = F.flexible_parameters(f.joints, case.plant.joint_names)
    assert K.tolist() == [1e5, 2e4] and B.tolist() == pytest.approx([1e-2, 80.0**2 * 1e-6])
    kw = dict(case.sim_kwargs, horizon=0.05, log_every=1)
    ds = ffsm.simulate(case.plant, case.controller("PPASTDO"), case.trajectory, **kw)
    assert ds.motor_position.dims == ("time", "flexible_joint") and list(ds.flexible_joint.values) == ["joint1",
                                                                                                        "joint2"]
    assert "'bandwidth': 200.0" in ds.attrs["plant_features"]
    assert np.array_equal(ds.motor_position.values[0], ds.q.values[0, 7:])  # θ(0) = q(0): no static deflection


@pytest.mark.parametrize("extra,words", [
    ("[plant.joints]\nstiffness = -1.0\n", ["plant.joints.stiffness", "-1", "N·m/rad"]),
    ("[plant.joints]\nflexible = ['joint1', 'elbow']\n", ["plant.joints.flexible", "'elbow'"]),
    ("[plant.friction]\ncoulomb = 0.9\nstatic = 0.5\n", ["plant.friction.static = 0.5", "coulomb = 0.9"]),
    ("[plant.latency]\ntool = 0.0015\n", ["plant.latency.tool = 0.0015 s", "0.001 s or 0.002 s"]),
    ("[plant.actuators]\nbandwidth = -5.0\n", ["plant.actuators.bandwidth", "-5", "Hz"]),
    ("[plant.joints]\nstiffness = 1e9\nrotor_inertia = 1e-6\n", ["substeps per timing.Ts", "plant.joints.stiffness ≤ ",
                                                              "timing.Ts ≤ "]),
])
def test_a_bad_feature_in_a_scenario_is_refused_in_one_line(extra, words):
    from ffsm.errors import ScenarioError

    with pytest.raises(ScenarioError) as exc:
        _scenario(extra)
    msg = str(exc.value)
    assert "\n" not in msg and msg.startswith("p2_features.toml"), msg
    for w in words:
        assert w in msg, (w, msg)


def test_the_command_line_checks_and_runs_a_scenario_with_features(tmp_path):
    from typer.testing import CliRunner

    from ffsm.cli import app
    from ffsm.results import read_result

    text = open(P2_UNCERTAIN).read().replace("horizon = 20.0", "horizon = 0.5") + FEATURES_TOML
    path = tmp_path / "p2_features.toml"
    path.write_text(text)
    runner = CliRunner()
    out = runner.invoke(app, ["check", str(path)])
    assert out.exit_code == 0, out.output
    assert "plant features (THEORY §12b): flexible joints joint1, joint2" in out.output
    assert "delays of 0 (encoders), 1 (base), 1 (tool), 0 (compute) samples" in out.output
    res = runner.invoke(app, ["run", str(path), "-o", str(tmp_path / "out"), "--controllers", "PPASTDO"])
    assert res.exit_code == 0, res.output
    ds = read_result(tmp_path / "out" / "result.nc")
    assert {"motor_position", "motor_velocity", "tau_delivered"} <= set(ds.data_vars)
    path.write_text(text.replace("tool = 0.001", "tool = 0.0015"))
    out = runner.invoke(app, ["check", str(path)])
    assert out.exit_code == 2 and "plant.latency.tool = 0.0015 s" in out.output and "Traceback" not in out.output


def test_check_verifies_the_auto_gains_on_the_declared_plant_with_its_features(tmp_path):
    """The auto gains' verification runs have the scenario's [plant] features, stressed (THEORY §10c step 4):
    `ffsm check` says which and how; without features it says nothing of the kind."""
    from typer.testing import CliRunner

    from ffsm.cli import app

    text = open(P2_UNCERTAIN).read().replace("horizon = 20.0", "horizon = 0.5")
    text = text[:text.index("[controllers.PPSMC]")] + '[controllers.PPASTDO]\ngains = "auto"\n\n' + \
        text[text.index("[timing]"):]
    runner = CliRunner()
    for extra, said in (("", None), ("[plant.actuators]\nbandwidth = 200.0\n\n[plant.latency]\ntool = 0.001\n",
                                     "of the declared plant with its latency and actuator dynamics (stressed: "
                                     "delays tool 2 samples, bandwidth ×0.8, THEORY §12b)")):
        path = tmp_path / "p2_auto.toml"
        path.write_text(text + "\n" + extra)
        out = runner.invoke(app, ["check", str(path)])
        assert out.exit_code == 0, out.output
        assert "verified on 8 stressed runs" in out.output
        assert ("of the declared plant" in out.output) == (said is not None)
        assert "rigid plant" not in out.output
        if said:
            assert said in out.output


def test_the_memory_check_counts_the_features_logs(p2):
    from ffsm.sim.simulate import check_run_size, log_row_bytes

    m = p2.plant
    f = ffsm.PlantFeatures(joints=ffsm.FlexibleJoints(flexible=["joint2"]))
    extra = F.feature_log_bytes(f, m)
    assert extra == 8 * (2 * 1 + 2)
    row = log_row_bytes(m.nq, m.nv, m.n, 2)
    kw = dict(nq=m.nq, nv=m.nv, n=m.n, m=2)
    # a budget that holds 1000 rows without the features' logs and not with them
    budget = 1000 * row + 10
    assert check_run_size(1.0, 1e-3, budget=budget, **kw) == 1000
    with pytest.raises(ControlError, match="more than"):
        check_run_size(1.0, 1e-3, budget=budget, extra_row=extra, **kw)


def test_the_substep_rule_knows_the_natural_frequency_of_a_flexible_wheel():
    """The rule's ω² = K (1/B + 1/M*) against the oscillation of a flexible wheel (M* constant, no damping):
    the deflection θ − q swings at exactly that frequency."""
    m, Mstar = _wheel()
    fj = ffsm.FlexibleJoints(stiffness=50.0, damping=0.0, rotor_inertia=2e-5, gear_ratio=100.0)  # B = 0.2
    q0, v0 = m.configuration(np.zeros(1)), np.zeros(m.nv)
    f = ffsm.PlantFeatures(joints=fj)
    _, om = F.natural_frequencies(f, m, q0)
    assert om[0] == pytest.approx(math.sqrt(50.0 * (1 / 0.2 + 1 / Mstar)), rel=1e-12)
    feat = _group(m, f, q0, v0)
    feat[1][0][0] = 0.01  # the rotor deflected, everything at rest
    h, q, v = 1e-4, q0, v0
    defl = []
    for _ in range(20000):
        q, v = _step(m, q, v, np.zeros((3, 1)), h, feat)
        defl.append(feat[1][0][0] - q[7])
    d = np.array(defl)
    up = np.nonzero((d[:-1] < 0) & (d[1:] >= 0))[0]  # upward zero crossings, interpolated
    t = (up + d[up] / (d[up] - d[up + 1]) + 1) * h
    period = np.mean(np.diff(t))
    assert 2 * np.pi / period == pytest.approx(om[0], rel=1e-5)
