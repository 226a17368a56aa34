"""Capturing a tumbling target (THEORY §12a): the grasp as a perfectly inelastic impact.

- momentum is conserved across the impact to round-off, against the target's momentum computed
  from its own pose and twist; the kinetic energy lost is Carnot's ½ΔᵀW⁻¹Δ; nothing jumps at zero
  relative velocity;
- the impact is the limit of a stiff, short, critically damped grasp (a 6-DOF spring-damper between
  the tool and the free target), integrated as an ordinary tree: the state after it converges to
  the closed form as the stiffness grows;
- the merged model (the target fixed to the tool) has Pinocchio's H, c and ABA, read from a URDF
  with the target as a fixed link;
- in ffsm.simulate: the logged momentum (chaser and target) is constant through t_c, the logged
  velocities jump by the impact's, the funnel restarts at t_c with its own ρ0, ρ∞, l and the signs
  of e(t_c), and an error already outside the restarted funnel ends the run there.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import ffsm
from ffsm.errors import ControlError, ModelError
from ffsm.lie import Ad, inv_se3
from ffsm.model import load_urdf_string
from ffsm.model.model import Body
from ffsm.model.mount import mount_urdf
from ffsm.sim.capture import impact
from ffsm.sim.integrator import rkmk4_step
from pinocchio_bridge import PinBridge, random_state

ROOT = Path(__file__).parents[1]
XARM = ROOT / "scenarios" / "robots" / "xarm7.urdf"
SAT = {"mass": 80.0, "inertia": [5.0, 6.0, 4.0], "com": [0.01, -0.02, 0.0]}
MOUNT = {"xyz": [0.1, 0.0, 0.4], "rpy": [0.0, 0.2, 0.0]}
FRAME = "link_eef"  # a fixed frame on link 7 with a non-trivial offset
THETA = [0.1, -0.6, 0.2, 0.8, -0.1, 1.4, 0.3]


def _grasp(rotvec, xyz):
    g = np.eye(4)
    g[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    g[:3, 3] = xyz
    return g


TARGET = ffsm.Payload(12.0, [0.02, 0.01, 0.15], np.array([[0.3, 0.01, 0.0], [0.01, 0.35, -0.02], [0.0, -0.02, 0.4]]),
                      _grasp([0.2, -0.1, 0.3], [0.03, 0.0, 0.05]), name="target")
V_REL = np.array([0.03, -0.02, 0.04, 0.05, -0.08, 0.1])  # m/s, rad/s: a tumbling target


@pytest.fixture(scope="module")
def chaser():
    xml = mount_urdf(XARM.read_text(), SAT, MOUNT)
    return xml, load_urdf_string(xml, tools={"tool": "link7"})


def _independent_momentum(g_ip, payload, V):
    """A free body's inertial momentum from its CoM motion: [m ċ; c × m ċ + R I_c ω] (no spatial algebra)."""
    R, p = g_ip[:3, :3], g_ip[:3, 3]
    v, w = V[:3], V[3:]
    c_w = p + R @ payload.com
    cdot = R @ (v + np.cross(w, payload.com))
    lin = payload.mass * cdot
    return np.concatenate([lin, np.cross(c_w, lin) + R @ payload.inertia @ w])


def test_impact_conserves_momentum_and_loses_the_inelastic_energy(chaser):
    _, m = chaser
    merged = ffsm.with_payload(m, FRAME, TARGET)
    rng = np.random.default_rng(7)
    for _ in range(5):
        q, v = random_state(rng, m)
        v *= 0.2
        tw = rng.normal(size=6) * 0.05
        for relative in (True, False):
            tgt = ffsm.Target(TARGET, tw, relative=relative)
            r = impact(m, merged, q, v, FRAME, tgt)
            g_ip = ffsm.frame_pose(m, q, FRAME) @ TARGET.pose
            Jp = Ad(inv_se3(TARGET.pose)) @ ffsm.frame_jacobian(m, q, FRAME)
            Vp = Jp @ v + tw if relative else tw
            before = ffsm.momentum(m, q, v) + _independent_momentum(g_ip, TARGET, Vp)
            after = ffsm.momentum(merged, q, r.v_plus)
            scale = max(1.0, np.abs(before).max())
            assert np.abs(after - before).max() < 1e-12 * scale
            # the impulse acts on the chaser and (opposite) on the target, which then moves with the tool
            H = ffsm.mass_matrix(m, q)
            assert np.allclose(H @ (r.v_plus - v), Jp.T @ r.impulse, atol=1e-12 * scale)
            Mp = TARGET.spatial_inertia
            assert np.allclose(Mp @ (Jp @ r.v_plus - Vp), -r.impulse, atol=1e-12 * scale)
            # Carnot: T⁻ − T⁺ = ½ΔᵀW⁻¹Δ with Δ = J_p ν⁻ − V_p⁻, W = J_p H⁻¹ J_pᵀ + M_p⁻¹
            T0 = 0.5 * v @ H @ v + 0.5 * Vp @ Mp @ Vp
            T1 = ffsm.kinetic_energy(merged, q, r.v_plus)
            delta = Jp @ v - Vp
            W = Jp @ np.linalg.solve(H, Jp.T) + np.linalg.inv(Mp)
            lost = 0.5 * delta @ np.linalg.solve(W, delta)
            assert lost > 0
            assert abs((T0 - T1) - lost) < 1e-10 * max(lost, 1e-12) + 1e-14 * T0
            assert abs(r.energy_lost - lost) < 1e-10 * lost + 1e-14 * T0


def test_the_merged_model_carries_the_target_in_H(chaser):
    """H⁺ = H + J_pᵀ M_p J_p: the payload adds exactly the target's kinetic energy ½V_pᵀM_pV_p."""
    _, m = chaser
    merged = ffsm.with_payload(m, FRAME, TARGET)
    assert merged.total_mass == pytest.approx(m.total_mass + TARGET.mass, rel=1e-14)
    rng = np.random.default_rng(1)
    for _ in range(3):
        q, _ = random_state(rng, m)
        Jp = Ad(inv_se3(TARGET.pose)) @ ffsm.frame_jacobian(m, q, FRAME)
        H, Hp = ffsm.mass_matrix(m, q), ffsm.mass_matrix(merged, q)
        assert np.abs(Hp - H - Jp.T @ TARGET.spatial_inertia @ Jp).max() < 1e-12 * np.abs(Hp).max()


def test_nothing_jumps_at_zero_relative_velocity(chaser):
    _, m = chaser
    merged = ffsm.with_payload(m, FRAME, TARGET)
    rng = np.random.default_rng(3)
    q, v = random_state(rng, m)
    r = impact(m, merged, q, v, FRAME, ffsm.Target(TARGET, np.zeros(6)))
    assert np.abs(r.v_plus - v).max() < 1e-13 * max(1.0, np.abs(v).max())
    assert abs(r.energy_lost_formula) < 1e-30 and abs(r.energy_lost) < 1e-13 * ffsm.kinetic_energy(m, q, v)
    assert np.abs(r.impulse).max() < 1e-13


def _grasp_chain(model, frame, payload, eps=1e-6):
    """The chaser with the target on a 6-DOF chain at the grasp frame (3 prismatic, 3 revolute joints
    along the target's axes, bodies of mass ε between them): at θ = 0 the target sits at its grasp pose
    and θ̇ is its body twist relative to the tool."""
    body, off = model.frame(frame)
    bodies = [replace(b) for b in model.bodies]
    nb = len(bodies)
    parent = body
    for k in range(6):
        last = k == 5
        bodies.append(Body(f"grasp{k}", parent, "prismatic" if k < 3 else "revolute", f"grasp_joint{k}",
                           off @ payload.pose if k == 0 else np.eye(4), np.eye(3)[k % 3],
                           payload.mass if last else eps, payload.com if last else np.zeros(3),
                           payload.inertia if last else eps * 1e-3 * np.eye(3)))
        parent = nb + k
    return ffsm.Model(bodies, [replace(f) for f in model.frames], name="grasp_chain")


def test_the_impact_is_the_limit_of_a_stiff_short_grasp(chaser):
    """A critically damped spring-damper K = ω²W⁻¹, D = 2ωW⁻¹ on the grasp chain closes the relative
    motion in a few 1/ω; 30/ω later the chaser's ν agrees with the rigid model started from the
    closed-form ν⁺, and the disagreement falls like 1/ω (the grasp's duration)."""
    _, m = chaser
    rng = np.random.default_rng(11)
    q = m.configuration(THETA)
    v = rng.normal(size=m.nv) * 0.05
    merged = ffsm.with_payload(m, FRAME, TARGET)
    chain = _grasp_chain(m, FRAME, TARGET)
    r = impact(m, merged, q, v, FRAME, ffsm.Target(TARGET, V_REL))
    Jp = Ad(inv_se3(TARGET.pose)) @ ffsm.frame_jacobian(m, q, FRAME)
    Mu = np.linalg.inv(Jp @ np.linalg.solve(ffsm.mass_matrix(m, q), Jp.T) + np.linalg.inv(TARGET.spatial_inertia))
    n, fb = m.n, np.zeros((3, 6))
    a, b = chain.arrays, merged.arrays
    errs = []
    for omega in (100.0, 400.0, 1600.0):
        steps = 1500
        h = 30.0 / omega / steps
        qc, vc = np.concatenate([q, np.zeros(6)]), np.concatenate([v, V_REL])
        h0 = ffsm.momentum(chain, qc, vc)
        K, D = omega**2 * Mu, 2.0 * omega * Mu
        qr, vr = q.copy(), r.v_plus.copy()
        for _ in range(steps):
            tau = np.zeros((3, n + 6))
            tau[:, n:] = -K @ qc[7 + n:] - D @ vc[6 + n:]
            qc, vc = rkmk4_step(a.parent, a.jtype, a.placement, a.S, a.I6, a.gravity, qc, vc, tau, fb, h)
            qr, vr = rkmk4_step(b.parent, b.jtype, b.placement, b.S, b.I6, b.gravity, qr, vr, np.zeros((3, n)), fb, h)
        # the spring is internal: the chaser and target's momentum stays
        assert np.abs(ffsm.momentum(chain, qc, vc) - h0).max() < 1e-11
        assert np.abs(vc[6 + n:]).max() < 1e-4 * np.abs(V_REL).max()  # the relative motion has stopped
        errs.append(np.linalg.norm(vc[:m.nv] - vr) / np.linalg.norm(r.v_plus - v))
    assert errs[-1] < 1e-5
    assert errs[1] < errs[0] / 3 and errs[2] < errs[1] / 3


def _merged_urdf(xml: str, frame_link: str, payload) -> str:
    """The chaser's URDF with the target as a link fixed to ``frame_link`` at its grasp pose."""
    g = payload.pose
    rpy = Rotation.from_matrix(g[:3, :3]).as_euler("xyz")
    I = [[float(x) for x in row] for row in payload.inertia]

    def f(x):
        return " ".join(repr(float(v)) for v in x)

    extra = (f'<link name="target"><inertial><origin xyz="{f(payload.com)}" rpy="0 0 0"/>'
             f'<mass value="{float(payload.mass)!r}"/><inertia ixx="{I[0][0]!r}" ixy="{I[0][1]!r}" ixz="{I[0][2]!r}" '
             f'iyy="{I[1][1]!r}" iyz="{I[1][2]!r}" izz="{I[2][2]!r}"/></inertial></link>'
             f'<joint name="grasp" type="fixed"><parent link="{frame_link}"/><child link="target"/>'
             f'<origin xyz="{f(g[:3, 3])}" rpy="{f(rpy)}"/></joint>')
    return xml.replace("</robot>", extra + "</robot>")


def test_the_merged_model_matches_pinocchio(chaser):
    """with_payload's model against Pinocchio reading the URDF with the target as a fixed link: H, the
    bias c (RNEA at zero acceleration) and ABA at random states."""
    xml, m = chaser
    merged = ffsm.with_payload(m, FRAME, TARGET)
    bridge = PinBridge(_merged_urdf(xml, FRAME, TARGET), merged, tools={"tool": "link7"})
    rng = np.random.default_rng(5)
    for _ in range(4):
        q, v = random_state(rng, merged)
        tau = rng.normal(size=merged.n)
        H = ffsm.mass_matrix(merged, q)
        assert np.abs(H - bridge.mass_matrix(q)).max() < 1e-11 * np.abs(H).max()
        c = ffsm.bias_force(merged, q, v)
        assert np.abs(c - bridge.rnea(q, v, np.zeros(merged.nv))).max() < 1e-10 * max(1.0, np.abs(c).max())
        a_ = ffsm.forward_dynamics(merged, q, v, tau)
        assert np.abs(a_ - bridge.aba(q, v, tau)).max() < 1e-9 * max(1.0, np.abs(a_).max())


@pytest.mark.parametrize("field, kwargs, expected", [
    ("mass", dict(mass=0.0), "mass 0.0 kg, expected a finite mass > 0"),
    ("mass", dict(mass=-3.0), "expected a finite mass > 0"),
    ("inertia", dict(inertia=np.diag([1.0, 1.0, -0.1])), "negative principal moment"),
    ("inertia", dict(inertia=np.diag([1.0, 1.0, 0.0])), "not positive definite"),
    ("inertia", dict(inertia=np.diag([1.0, 0.1, 3.0])), "triangle inequality"),
    ("pose", dict(pose=np.diag([1.0, 1.0, -1.0, 1.0])), "not a rotation matrix"),
    ("pose", dict(pose=np.array([[1, 0.2, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])), "not a rotation"),
])
def test_a_bad_payload_is_refused_in_one_line(field, kwargs, expected):
    base = dict(mass=5.0, com=np.zeros(3), inertia=np.eye(3) * 0.1, pose=np.eye(4), name="capture.target")
    with pytest.raises(ModelError) as exc:
        ffsm.Payload(**{**base, **kwargs})
    msg = str(exc.value)
    assert expected in msg and "capture.target" in msg and "\n" not in msg


# --------------------------------------------------------------------------- in the closed loop (P2)


def _p2(capture_kw=None, horizon=3.0, t_c=1.5, twist=(0.02, -0.03, 0.0, 0.0, 0.0, 0.1), funnel=True, plant=None,
        **ckw):
    nominal = ffsm.planar_2dof()
    plant = plant or nominal
    task = ffsm.Task.of("planar_position")
    f0 = ffsm.Funnel(0.1, 0.005, 1.0, 0.2)
    q0 = plant.configuration([0.3, 1.2])
    p0 = ffsm.frame_pose(plant, q0, "tool")[:3, 3]
    traj = ffsm.Circle(p0[:3] - np.array([-0.05, 0.05, 0.0]) - np.array([0.2, 0.0, 0.0]), 0.2, 0.5)
    c = ffsm.PPASTDO(nominal, task, f0, lam=30.0, K=30.0, **ckw)
    tgt = ffsm.Payload(1.5, [0.1, 0.0, 0.0], np.diag([0.002, 0.01, 0.01]), _grasp([0, 0, 0.3], [0.05, 0, 0]),
                       name="target")
    kw = dict(time=t_c, target=ffsm.Target(tgt, np.asarray(twist, float)), estimate=tgt.scaled(0.8, 1.2),
              funnel=ffsm.Funnel(0.05, 0.005, 2.0, 0.2) if funnel else None)
    kw.update(capture_kw or {})
    cap = ffsm.Capture(**kw)
    ds = ffsm.simulate(plant, c, traj, horizon=horizon, Ts=1e-3, theta0=[0.3, 1.2], capture=cap)
    return ds, cap, c


def test_capture_in_the_closed_loop_keeps_the_momentum_and_restarts_the_funnel():
    ds, cap, c = _p2()
    a = ds.attrs
    assert a["status"] == "ok" and a["capture_status"] == "done"
    kc = int(round(a["capture_time"] / a["Ts"]))
    assert kc == 1500
    # the whole system's momentum (target included before t_c) is constant through the impact
    h = ds["momentum"].values
    steps = np.abs(np.diff(h, axis=0)).max(axis=1)
    assert steps[kc - 1] < 1e-13 * np.abs(h).max()  # across the impact: round-off
    assert np.abs(h - h[0]).max() < 1e-9  # over the run: the integrator's (RKMK4, h = 1 ms)
    assert np.linalg.norm(np.asarray(eval(a["capture_target_momentum"]))) > 1e-3  # the target brought some
    assert a["capture_momentum_jump"] < 1e-13
    assert a["capture_energy_lost"] == pytest.approx(a["capture_energy_lost_formula"], rel=1e-9)
    # the logged velocities jump by the impact's at t_c, not elsewhere
    v = ds["v"].values
    dv = np.asarray(eval(a["capture_velocity_jump"]))
    assert np.abs(dv).max() > 1e-3
    step = np.abs(np.diff(v, axis=0)).max(axis=1)
    assert np.abs((v[kc] - v[kc - 1]) - dv).max() < 0.05 * np.abs(dv).max()
    near = np.r_[step[kc - 100:kc - 1], step[kc:kc + 100]]  # the sample-to-sample change around it
    assert near.max() < 0.1 * np.abs(dv).max()
    # D is undefined across the impact (an impulse), finite elsewhere
    D = ds["D"].values
    assert np.all(np.isnan(D[kc - 1])) and np.all(np.isfinite(np.delete(D, kc - 1, axis=0)))
    # the funnel restarts at t_c: ρ(t) = (ρ0' − ρ∞')e^{−l'(t − t_c)} + ρ∞', sides from e(t_c)
    t = ds["time"].values
    e, hi, lo = ds["e"].values, ds["rho_upper"].values, ds["rho_lower"].values
    rho_new = (0.05 - 0.005) * np.exp(-2.0 * (t[kc:] - t[kc])) + 0.005
    sign = np.where(e[kc] >= 0, 1.0, -1.0)
    assert np.allclose(hi[kc:], np.where(sign > 0, 1.0, 0.2) * rho_new[:, None], rtol=1e-12)
    assert np.allclose(lo[kc:], np.where(sign > 0, -0.2, -1.0) * rho_new[:, None], rtol=1e-12)
    rho_old = (0.1 - 0.005) * np.exp(-t[:kc]) + 0.005
    assert np.allclose(np.maximum(hi[:kc], -lo[:kc]), rho_old[:, None], rtol=1e-12)
    assert eval(a["capture_funnel_sign"]) == sign.tolist()
    # the loop evaluated that same funnel: the logged margin is min(e − lo, hi − e)/ρ
    marg = ds["margin"].values
    assert np.allclose(marg[kc:], np.minimum(e[kc:] - lo[kc:], hi[kc:] - e[kc:]) / rho_new[:, None], atol=1e-9)
    assert marg.min() > 0
    # the controller object is left with the funnel it was built with
    assert np.array_equal(c.funnel.rho0, [0.1, 0.1]) and np.array_equal(cap.funnel.rho0, [0.05])


def test_zero_relative_velocity_in_the_closed_loop_jumps_nothing():
    ds, _, _ = _p2(twist=np.zeros(6))
    a = ds.attrs
    kc = int(round(a["capture_time"] / a["Ts"]))
    assert np.abs(np.asarray(eval(a["capture_velocity_jump"]))).max() < 1e-14
    assert abs(a["capture_energy_lost"]) < 1e-14
    v = ds["v"].values
    step = np.abs(np.diff(v, axis=0)).max(axis=1)
    assert step[kc - 1] < 2 * np.r_[step[kc - 100:kc - 1], step[kc:kc + 100]].max()


def test_an_error_outside_the_restarted_funnel_ends_the_run_at_capture():
    plant = ffsm.planar_2dof().perturbed(mass=1.2, length=1.03)  # e(t_c) ~ 1e-5 m
    ds, _, _ = _p2(capture_kw=dict(funnel=ffsm.Funnel(1e-7, 5e-8, 1.0, 0.2)), plant=plant)
    a = ds.attrs
    assert a["status"] == "funnel_violation"
    assert a["stop_time"] == pytest.approx(1.5)
    assert "restarting the funnel" in a["stop_reason"] and "outside the funnel" in a["stop_reason"]
    assert a["violation_margin"] < 0 and abs(a["violation_error"]) > 1e-7
    assert ds.sizes["time"] == 1499


def test_a_capture_after_the_horizon_is_not_reached_and_one_at_the_start_is_refused():
    ds, _, _ = _p2(capture_kw=dict(time=3.5))  # e.g. --horizon shortened to look at the approach
    a = ds.attrs
    assert a["status"] == "ok" and a["capture_status"] == "not reached" and "capture_energy_lost" not in a
    h = ds["momentum"].values
    assert np.abs(h - h[0]).max() < 1e-9 and np.all(np.isfinite(ds["D"].values))
    with pytest.raises(ControlError, match="expected ≥ Ts"):
        _p2(capture_kw=dict(time=0.0))


# --------------------------------------------------------------------------- scenarios, sweep, command line

SCEN = ROOT / "scenarios"
DATA = Path(__file__).parent / "data"


@pytest.fixture(scope="module")
def shipped():
    from ffsm.scenario import load

    case = load(SCEN / "xarm7_capture.toml")
    case.controller("PPASTDO")  # sizes the auto gains once (THEORY §10c, §12a)
    return case


@pytest.mark.parametrize("mass, inertia", [(0.7, 0.7), (0.7, 1.3), (1.3, 0.7), (1.3, 1.3)])
def test_ppastdo_keeps_the_post_capture_funnel_with_estimates_30_percent_off(shipped, mass, inertia):
    """The shipped scenario (xArm 7 on an 80 kg satellite grasps an 18 kg target tumbling at 11 deg/s),
    with its auto gains, whatever corner of ±30 % the controller's payload estimate is at."""
    from ffsm.results import capture_metrics

    case = shipped
    cap = replace(case.capture, estimate=case.capture.target.body.scaled(mass, inertia, name="estimate"))
    ds = ffsm.simulate(case.plant, case.controller("PPASTDO"), case.trajectory,
                       **dict(case.sim_kwargs, capture=cap))
    a = ds.attrs
    assert a["status"] == "ok", (a.get("violation_time"), a.get("violation_component"))
    cm = capture_metrics(ds)
    assert cm["status"] == "done" and cm["time"] == pytest.approx(6.0)
    assert cm["funnel_margin_after"] > 0.15  # the funnel after t_c (restarted), with room to spare
    assert cm["joint_rate_jump_max"] > 0.05  # the impact did jolt the arm
    assert cm["momentum_jump"] < 1e-12 and cm["energy_lost"] == pytest.approx(a["capture_energy_lost_formula"])
    assert np.abs(ds["momentum"].values - ds["momentum"].values[0]).max() < 1e-7
    assert cap.estimate.mass == pytest.approx(18.0 * mass)


def test_the_shipped_capture_run_writes_its_figure(shipped, tmp_path):
    from ffsm.results import read_result
    from ffsm.study import run_case

    r = run_case(shipped, "PPASTDO", tmp_path / "run", horizon=7.0)
    assert r.status == "ok"
    assert (tmp_path / "run" / "capture.png").stat().st_size > 20_000
    ds = read_result(tmp_path / "run" / "result.nc")
    assert ds.attrs["capture_status"] == "done" and "capture" in r.metrics and r.metrics["capture"]["time"] == 6.0


def test_a_sweep_draws_the_target_not_the_estimate():
    from ffsm.scenario import load
    from ffsm.sweep import plan_of, sample_case

    case = load(SCEN / "xarm7_capture_sweep.toml")
    plan = plan_of(case)
    assert plan.columns == ["target_mass", "target_inertia", "grasp_offset[x]", "grasp_offset[y]",
                            "grasp_offset[z]", "tumble_rate"]
    declared = case.capture
    for i in (0, 1, 7):
        v = plan.values(i)
        ci = sample_case(case, plan, i).capture
        b = ci.target.body
        assert b.mass == pytest.approx(18.0 * v["target_mass"], rel=1e-12)
        assert np.allclose(b.inertia, declared.target.body.inertia * v["target_inertia"], rtol=1e-12)
        assert np.allclose(b.pose[:3, 3] - declared.target.body.pose[:3, 3],
                           [v["grasp_offset[x]"], v["grasp_offset[y]"], v["grasp_offset[z]"]], atol=1e-15)
        assert np.allclose(ci.target.twist[:3], declared.target.twist[:3])
        assert np.allclose(ci.target.twist[3:], declared.target.twist[3:] * v["tumble_rate"])
        # the controller's model of the target is the declared one's, whatever was drawn
        assert ci.estimate.mass == declared.estimate.mass == pytest.approx(0.7 * 18.0)
        assert np.array_equal(ci.estimate.inertia, declared.estimate.inertia)
        assert ci.funnel is declared.funnel or np.array_equal(ci.funnel.rho0, declared.funnel.rho0)
    assert 0.5 <= min(plan.values(i)["target_mass"] for i in range(20)) < 0.7


def test_target_classes_need_a_capture(tmp_path):
    from ffsm.errors import ScenarioError
    from ffsm.scenario import load
    from ffsm.sweep import plan_of

    text = (SCEN / "p2_nominal.toml").read_text() + "\n[sweep]\ntarget_mass = { low = 0.5, high = 1.5 }\n"
    (tmp_path / "s.toml").write_text(text)
    with pytest.raises(ScenarioError, match=r"sweep\.target_mass: the scenario has no \[capture\]"):
        plan_of(load(tmp_path / "s.toml"))


def test_check_describes_the_capture():
    from typer.testing import CliRunner

    from ffsm.cli import app

    res = CliRunner().invoke(app, ["check", str(DATA / "capture_p2.toml")])
    assert res.exit_code == 0, res.output
    line = next(x for x in res.stdout.splitlines() if x.strip().startswith("capture:"))
    assert "t_c = 10 s" in line and "1.5 kg target" in line and "mass ×0.8, inertia ×1.2" in line
    assert "funnel restarted (rho0 0.05" in line and "then hold" in line


def test_refusals_give_the_numbers():
    from ffsm.errors import ScenarioError
    from ffsm.scenario import check_start, load

    bad = DATA / "bad_scenarios"
    with pytest.raises(ScenarioError, match=r"4\.071 m from the arm's first joint, beyond its reach 2 m"):
        check_start(load(bad / "capture_out_of_reach.toml"))
    with pytest.raises(ScenarioError, match=r"component x: 0\.004 is not above the funnel's bound at t_c = 10 s "
                                            r"\(0\.00500431\)"):
        check_start(load(bad / "capture_funnel_inside.toml"))
    with pytest.raises(ScenarioError, match=r"capture\.grasp: .*det R = -1"):
        load(bad / "capture_grasp_not_rotation.toml")
