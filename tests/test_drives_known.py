"""A PP-ASTDO that knows its drives (THEORY §10d, "The drives"): the rotors as an armature of its model, pinned to
Pinocchio's CRBA with ``model.armature``; the composite term's gain pinned to its formula and its torque to
−k_f (θ̇ − Θ̇); on P2 the armature keeps the funnel a stiff drive's heavy rotor breaks, and the composite term keeps
the one the default drives' lightly damped rotor–link mode breaks, what it knows exact or 20 % off; bad input
refused by name, one line; the verification runs the stressed plant with what the controller knows as declared."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

import ffsm
from ffsm.control import PPASTDO
from ffsm.control.base import Desired, Measurement
from ffsm.control.kernels import tool_dynamics_workspace, tool_dynamics_ws
from ffsm.control.ppastdo import COMPOSITE_DAMPING, composite_gain
from ffsm.scenario.load import build
from ffsm.sim.simulate import simulate
from ffsm.testing import refusal_line

SCEN = Path(__file__).parents[1] / "scenarios"
TS = 1e-3


def _mstar_of_the_controllers_model(arm_model, q, v, arm):
    """M̂* = L Lᵀ from the controller's tool dynamics with the armature ``arm`` (L = chol(M̂*), THEORY §5)."""
    a = arm_model.arrays
    body, offset = arm_model.frame("tool")
    ws = tool_dynamics_workspace(a.parent.shape[0], arm_model.n)
    tool_dynamics_ws(a.parent, a.jtype, a.placement, a.S, a.I6, a.gravity, q, v, body, offset, np.empty(6),
                     np.empty(6), np.empty((6, arm_model.n)), ws, None, arm)
    L = np.tril(ws[2])
    return L @ L.T


def test_the_controllers_model_with_the_rotors_is_pinocchios_crba_with_their_armature():
    """A UR5 on a satellite at random states: M̂* of the controller's model with the armature B̂ against the Schur
    complement of Pinocchio's CRBA with ``model.armature`` = [0 (base); B̂], to 1e-12."""
    pin = pytest.importorskip("pinocchio")
    from ffsm.model.urdf import load_urdf_string
    from pinocchio_bridge import PinBridge, random_state
    from test_mount import ARMS, MOUNT, SAT, hand_written

    xml, root, tool = ARMS["ur5"]
    arm = load_urdf_string(xml, tools={"tool": tool}, source="ur5.urdf", base=SAT, mount=MOUNT)
    br = PinBridge(hand_written(xml, root), arm, tools={"tool": tool})
    rng = np.random.default_rng(33)
    worst = 0.0
    for _ in range(4):
        q, v = random_state(rng, arm)
        B = rng.uniform(0.05, 2.0, arm.n)
        B[rng.integers(arm.n)] = 0.0  # a joint whose rotor it does not know
        br.model.armature = br.v(np.concatenate([np.zeros(6), B]))
        H = br.from_vv(pin.crba(br.model, br.data, br.q(q)))
        H = np.triu(H) + np.triu(H, 1).T
        ref = H[6:, 6:] - H[6:, :6] @ np.linalg.solve(H[:6, :6], H[:6, 6:])
        got = _mstar_of_the_controllers_model(arm, q, v, B)
        worst = max(worst, float(np.abs(got - ref).max() / np.abs(ref).max()))
        # and it is the rigid model's M* with B̂ on its diagonal, nowhere else
        rigid = ffsm.generalized_inertia(arm, q)
        assert np.abs(np.diag(got - rigid) - B).max() < 1e-12 * np.abs(rigid).max()
    print(f"\nM̂* with the armature against Pinocchio: largest relative deviation {worst:.1e}")
    assert worst < 1e-12


def _p2_first_torque(**drives):
    """P2 at rest far in the funnel's steady phase (t = 60 s: ρ̇ ≈ 0), a desired pose at rest: F̂ = 0 and ε̇ = 0, so
    τ = Ĝ⁻¹(−K λ ε) = M̂* (SΠĴ_g)⁻¹ x, x set by the error alone (m = n = 2)."""
    model = ffsm.planar_2dof()
    task = ffsm.Task.of("planar_position", "tool")
    c = PPASTDO(model, task, ffsm.Funnel(0.1, 0.005, 1.0, 0.2), **drives)
    q = model.configuration([0.3, 1.2])
    g = ffsm.frame_pose(model, q, "tool")
    gd = g.copy()
    gd[:3, 3] += [0.002, -0.001, 0.0]
    desired = Desired(gd, np.zeros(6), np.zeros(6))
    meas = Measurement(q, np.zeros(model.nv), g)
    c.reset(0.0, meas, desired)
    return model, q, c.step(60.0, meas, desired, TS)


def test_the_controller_computes_with_the_armature_it_knows():
    """τ with B̂ = (M̂* + diag B̂) M̂*⁻¹ τ without it (THEORY §10d: the armature in the model, nothing else changed)."""
    model, q, plain = _p2_first_torque()
    B = np.array([0.7, 0.3])
    _, _, known = _p2_first_torque(rotor_inertia=B)
    M = ffsm.generalized_inertia(model, q)
    assert np.all(np.abs(known - plain) > 1e-3 * np.abs(plain))
    np.testing.assert_allclose(known, (M + np.diag(B)) @ np.linalg.solve(M, plain), rtol=1e-9)
    _, _, zero = _p2_first_torque(rotor_inertia=0.0)
    np.testing.assert_array_equal(zero, plain)  # knowing none is the plain controller, bit for bit


def _formula(B, K, D, Mjj):
    """THEORY §10d: M = M̂*_jj − B̂, μ = (1/B̂ + 1/M)⁻¹, k_f = (B̂/μ) max(0, 2ζ√(K̂μ) − D̂)."""
    link = Mjj - B
    mu = 1.0 / (1.0 / B + 1.0 / link)
    return (B / mu) * max(0.0, 2.0 * COMPOSITE_DAMPING * math.sqrt(K * mu) - D)


def test_the_composite_gain_is_its_formula_and_damps_the_mode_to_zeta():
    assert COMPOSITE_DAMPING == 0.7
    for B, K, D, Mjj in ((1.0, 2e4, 5.0, 3.2), (0.01, 1e5, 5.0, 0.76), (2.0, 4e4, 0.0, 2.5)):
        kf = composite_gain(B, K, D, Mjj)
        assert kf > 0.0
        assert kf == pytest.approx(_formula(B, K, D, Mjj), rel=1e-14)
        # the two-inertia mode (rotor B̂ driven by −k_f δ̇, link M): δ̈ = −(K/μ) δ − (D/μ + k_f/B) δ̇, damped to ζ
        mu = 1.0 / (1.0 / B + 1.0 / (Mjj - B))
        zeta = (D / mu + kf / B) / (2.0 * math.sqrt(K / mu))
        assert zeta == pytest.approx(COMPOSITE_DAMPING, rel=1e-12)
    assert composite_gain(1.0, 2e4, 1e4, 3.2) == 0.0  # a drive damped beyond ζ gets no term, never a negative one
    assert composite_gain(0.0, 2e4, 5.0, 3.2) == 0.0 and composite_gain(1.0, 0.0, 5.0, 3.2) == 0.0


def test_the_composite_term_is_minus_kf_times_the_deflection_rate():
    """With the motor-side rates read, τ = τ_slow − k_f (θ̇ − Θ̇) at each joint whose drive it knows; k_f at M̂*_jj of
    the model with its armature at this state. Without them, the slow torque alone."""
    model = ffsm.planar_2dof()
    task = ffsm.Task.of("planar_position", "tool")
    B, K, D = np.array([1.0, 0.5]), np.array([2e4, 0.0]), np.array([5.0, 0.0])  # joint 2's stiffness not known
    c = PPASTDO(model, task, ffsm.Funnel(0.1, 0.005, 1.0, 0.2), rotor_inertia=B, drive_stiffness=K, drive_damping=D)
    q = model.configuration([0.3, 1.2])
    v = np.zeros(model.nv)
    v[6:] = [0.2, -0.1]
    g = ffsm.frame_pose(model, q, "tool")
    gd = g.copy()
    gd[:3, 3] += [0.03, -0.02, 0.0]
    desired = Desired(gd, np.zeros(6), np.zeros(6))
    rate = np.array([0.35, 0.4])
    taus = []
    for motor in (None, rate):
        c.reset(0.0, Measurement(q, v, g), desired)
        taus.append(c.step(0.0, Measurement(q, v, g, motor_rate=motor), desired, TS))
    M = ffsm.generalized_inertia(model, q) + np.diag(B)
    kf = _formula(B[0], K[0], D[0], M[0, 0])
    np.testing.assert_allclose(taus[1] - taus[0], [-kf * (rate[0] - v[6]), 0.0], rtol=1e-12, atol=1e-12)
    assert abs(taus[1][0] - taus[0][0]) > 1.0


# ----------------------------------------------------------------------------------- runs on P2


def _p2(joints: str, knows: str | None, horizon: float = 4.0) -> str:
    """P2 uncertain, PP-ASTDO with §13's explicit gains alone, these [plant.joints] and [controllers.PPASTDO.knows]."""
    t = (SCEN / "p2_uncertain.toml").read_text()
    t = t[:t.index("[controllers.PPSMC]")] + t[t.index("[controllers.PPASTDO]"):t.index("[controllers.GJM")] + \
        t[t.index("[timing]"):]
    t = t.replace("horizon = 20.0", f"horizon = {horizon!r}")
    t += "\n[plant.joints]\n" + joints + "\n"
    return t if knows is None else t + "\n[controllers.PPASTDO.knows]\n" + knows + "\n"


def _run(text: str):
    case = build(text, "p2_drives_known.toml", SCEN)
    return simulate(case.plant, case.controller("PPASTDO"), case.trajectory, **case.sim_kwargs)


# a stiff, damped drive with a heavy rotor: B = 100² · 4e-4 = 4 kg·m² against P2's M*_jj of 2.35 and 0.83 kg·m²,
# its mode (ζ = 0.26 and 0.38) out of the way: what is left is the inertia the rigid model does not know
HEAVY_ROTOR = "stiffness = 1.0e7\ndamping = 2000.0\nrotor_inertia = 4.0e-4\ngear_ratio = 100.0"


@pytest.mark.parametrize("knows, kept", [(None, False), ('rotor_inertia = "plant"', True),
                                         ("rotor_inertia = 3.2", True), ("rotor_inertia = 4.8", True)])
def test_p2_with_a_heavy_rotor_keeps_the_funnel_when_the_controller_knows_it(knows, kept):
    ds = _run(_p2(HEAVY_ROTOR, knows))
    assert (ds.attrs["status"] == "ok") is kept, (knows, ds.attrs["status"])
    if kept:
        assert float(ds.margin.min()) > 0.15


# [plant.joints]' defaults (K = 2e4 N·m/rad, D = 5, B = 1 kg·m²; THEORY §12b's "default rotor"), both encoders: the
# rotor–link mode (ω = 169 and 210 rad/s, ζ = 0.021 and 0.026, the nominal model's M*_jj at the start) is what breaks
# the plain controller — the same drives damped to ζ ≈ 0.7 (D = 170) keep it — and the armature alone does not mend
# it; the composite term does
DEFAULT_DRIVES = 'encoders = "both"'
COMPOSITE = 'rotor_inertia = "plant"\ndamping = "plant"\nstiffness = '


@pytest.mark.parametrize("joints, knows, kept", [
    (DEFAULT_DRIVES, None, False), (DEFAULT_DRIVES + "\ndamping = 170.0", None, True),
    (DEFAULT_DRIVES, 'rotor_inertia = "plant"', False),
    (DEFAULT_DRIVES, COMPOSITE + '"plant"', True), (DEFAULT_DRIVES, COMPOSITE + "1.6e4", True),
    (DEFAULT_DRIVES, COMPOSITE + "2.4e4", True),
    # how soft a drive the term keeps: half the stiffness is kept, a quarter not
    (DEFAULT_DRIVES + "\nstiffness = 1.0e4", None, False),
    (DEFAULT_DRIVES + "\nstiffness = 1.0e4", COMPOSITE + '"plant"', True),
    (DEFAULT_DRIVES + "\nstiffness = 5.0e3", COMPOSITE + '"plant"', False),
])
def test_p2_with_the_default_drives_keeps_the_funnel_with_the_composite_term(joints, knows, kept):
    ds = _run(_p2(joints, knows))
    assert (ds.attrs["status"] == "ok") is kept, (knows, ds.attrs["status"])
    if kept:
        assert float(ds.margin.min()) > 0.15


def test_both_encoders_and_a_zero_armature_leave_the_run_bit_for_bit():
    """Encoders on both sides read the motor rate for a controller that may use it: without a knows table the run is
    the link encoders' one; knowing rotors of zero inertia is knowing none."""
    joints = "stiffness = 1.0e5\nrotor_inertia = 1.0e-6"
    ref = _run(_p2(joints, None, horizon=0.5))
    for text in (_p2(joints + '\nencoders = "both"', None, 0.5), _p2(joints, "rotor_inertia = 0.0", 0.5)):
        ds = _run(text)
        for k in ("q", "v", "tau"):
            np.testing.assert_array_equal(ds[k].values, ref[k].values)


def test_the_verification_runs_the_stressed_drives_with_what_the_controller_knows_as_declared():
    """THEORY §10c step 4: the plant's stiffness ×0.8, the controller's K̂ as declared ("plant": the declared one).
    P2's given PP-ASTDO gains on the default drives: refused without the composite term, accepted with it."""
    plain = build(_p2(DEFAULT_DRIVES, None, 2.0), "p2_plain.toml", SCEN).sized("PPASTDO", given=True)
    assert not plain.feasible and plain.plant_stress == "stiffness ×0.8"
    case = build(_p2(DEFAULT_DRIVES, COMPOSITE + '"plant"', 2.0), "p2_composite.toml", SCEN)
    c = case.controller("PPASTDO")
    np.testing.assert_array_equal(c.drive_stiffness, [2e4, 2e4])  # as declared, not stressed
    sg = case.sized("PPASTDO", given=True)
    assert sg.feasible and sg.plant_stress == "stiffness ×0.8"
    assert float(sg.verified_margin.min()) >= 0.25 * 0.2


def test_knowing_the_plants_drives_reads_the_declared_ones():
    joints = 'stiffness = [3.0e4, 1.0e4]\ndamping = [4.0, 2.0]\nrotor_inertia = [1.0e-4, 2.0e-5]\nencoders = "both"'
    c = build(_p2(joints, COMPOSITE + '"plant"'), "p2.toml", SCEN).controller("PPASTDO")
    np.testing.assert_allclose(c.rotor_inertia, [1.0, 0.2], rtol=1e-14)  # N² J
    np.testing.assert_array_equal(c.drive_stiffness, [3e4, 1e4])
    np.testing.assert_array_equal(c.drive_damping, [4.0, 2.0])
    one = build(_p2('encoders = "both"\nflexible = ["joint2"]', "rotor_inertia = 0.5\nstiffness = { joint2 = 9.0e3 }"),
                "p2.toml", SCEN).controller("PPASTDO")
    np.testing.assert_array_equal(one.rotor_inertia, [0.0, 0.5])  # over the flexible joints only
    np.testing.assert_array_equal(one.drive_stiffness, [0.0, 9e3])


RIGID = (SCEN / "p2_uncertain.toml").read_text()


@pytest.mark.parametrize("joints, knows, field, says", [
    ("stiffness = 1.0e5", "rotor_inertia = -1.0", "controllers.PPASTDO.knows.rotor_inertia",
     "expected a rotor inertia at the link side in [0, 1e+06] kg·m²"),
    (None, 'rotor_inertia = "plant"', "controllers.PPASTDO.knows.rotor_inertia",
     "no [plant.joints] declared"),
    (None, "stiffness = 1.0e4", "controllers.PPASTDO.knows.stiffness", "no [plant.joints] declared"),
    ('encoders = "both"', "stiffness = 1.0e4", "controllers.PPASTDO.knows.stiffness", "known without rotor_inertia"),
    ("encoders = \"link\"", 'rotor_inertia = "plant"\nstiffness = "plant"', "controllers.PPASTDO.knows.stiffness",
     'plant.joints.encoders = "both" (declared \'link\''),
    ('encoders = "both"', 'rotor_inertia = "plant"\ndamping = 2.0', "controllers.PPASTDO.knows.damping",
     "known without stiffness"),
    ('encoders = "both"', "rotor_inertia = [1.0, 1.0, 1.0]", "controllers.PPASTDO.knows.rotor_inertia",
     "3 values, expected 2"),
    ('encoders = "both"', "rotor_inertia = { elbow = 1.0 }", "controllers.PPASTDO.knows.rotor_inertia",
     "unknown joint 'elbow'"),
    ('encoders = "both"\nflexible = ["joint2"]', 'rotor_inertia = 1.0\nstiffness = 1.0e4', None, None),
    ('encoders = "sideways"', None, "plant.joints.encoders", None),
])
def test_bad_drives_are_refused_by_name_in_one_line(joints, knows, field, says):
    t = RIGID
    if joints is not None:
        t += "\n[plant.joints]\n" + joints + "\n"
    if knows is not None:
        t += "\n[controllers.PPASTDO.knows]\n" + knows + "\n"
    if field is None:  # a drive known at its flexible joint only: accepted
        build(t, "ok.toml", SCEN).controller("PPASTDO")
        return
    line = refusal_line(ffsm.FfsmError, _controller, {"text": t}, [field] + ([] if says is None else [says]))
    assert line.startswith("bad.toml: "), line


def _controller(text):
    return build(text, "bad.toml", SCEN).controller("PPASTDO")


def test_both_encoders_with_rate_noise_are_refused():
    t = _p2(DEFAULT_DRIVES, None) + "\n[sensors]\njoint_velocity = 1e-3\n"
    refusal_line(ffsm.FfsmError, _controller, {"text": t},
                 ['bad.toml: plant.joints.encoders = "both" with sensors.joint_velocity = 0.001 rad/s'])


def test_both_encoders_read_the_motor_rate_with_the_encoders_delay_and_quantization():
    """THEORY §10d: θ̇ of a flexible joint (a rigid joint's: its link's Θ̇) beside the link's Θ̇, both from the sample
    d_enc back (the first before d_enc samples have passed), θ̇ quantized as Θ̇."""
    from ffsm.sim.features import feature_group
    from ffsm.sim.loop import feature_sense, sense_workspace

    model = ffsm.planar_2dof()
    d, Ts, step = 2, 1e-3, 1e-3
    f = ffsm.PlantFeatures(joints=ffsm.FlexibleJoints(encoders="both", flexible=["joint1"]),
                           latency=ffsm.Latency(encoders=d * Ts))
    q = model.configuration([0.3, 1.2])
    v = np.zeros(model.nv)
    feat = feature_group(f, model, Ts, q, v, 1, samples=10)
    a = model.arrays
    body, offset = model.frame("tool")
    ws = sense_workspace(model.nq, model.nv, a.parent.shape[0])
    quant = np.array([0.0, step])
    motor, link = [], []
    for k in range(6):
        v[6:] = [0.1 * k + 0.01234, -0.2 * k]
        feat[1][0][1] = 0.5 * k + 0.04321  # the motor's rate (joint1 is the one flexible joint)
        feature_sense(feat, k, q, v, np.eye(4), np.zeros(6 + model.n + 6 + model.n + 6), quant, False, ws,
                      a.parent, a.jtype, a.placement, a.S, body, offset)
        motor.append(feat[1][15].copy())
        link.append(ws[1][6:].copy())
    for k in range(6):
        r = max(k - d, 0)
        np.testing.assert_allclose(motor[k], np.round(np.array([0.5 * r + 0.04321, -0.2 * r]) / step) * step,
                                   rtol=0, atol=1e-15)
        np.testing.assert_allclose(link[k], np.round(np.array([0.1 * r + 0.01234, -0.2 * r]) / step) * step,
                                   rtol=0, atol=1e-15)


def test_check_says_what_the_controller_knows_of_its_drives(tmp_path):
    from typer.testing import CliRunner

    from ffsm.cli import app

    f = tmp_path / "p2.toml"
    f.write_text(_p2(DEFAULT_DRIVES, COMPOSITE + "1.6e4", horizon=1.0))
    res = CliRunner().invoke(app, ["check", str(f)])
    assert "knows: the drives' rotors, B = 1 kg·m²" in res.stdout, res.output
    assert "knows: the drives' stiffness, K = 1.6e+04 N·m/rad, damping D = 5 N·m·s/rad" in res.stdout, res.output


def test_bad_drives_through_the_python_api_are_refused_in_one_line():
    model = ffsm.planar_2dof()
    task = ffsm.Task.of("planar_position", "tool")
    funnel = ffsm.Funnel(0.1, 0.005, 1.0, 0.2)
    for kw, words in (({"rotor_inertia": -1.0}, ["PPASTDO: rotor_inertia -1.0", "one number ≥ 0 or 2"]),
                      ({"rotor_inertia": [1.0, 2.0, 3.0]}, ["PPASTDO: rotor_inertia [1.0, 2.0, 3.0]"]),
                      ({"rotor_inertia": "heavy"}, ["PPASTDO: rotor_inertia 'heavy'"]),
                      ({"drive_stiffness": 1e4, "rotor_inertia": [1.0, 0.0]},
                       ["drive_stiffness at joint 'joint2' without its rotor_inertia"])):
        refusal_line(ffsm.FfsmError, lambda **k: PPASTDO(model, task, funnel, **k), kw, words)
    c = PPASTDO(model, task, funnel, rotor_inertia=1.0, drive_stiffness=1e4)
    q = model.configuration([0.3, 1.2])
    g = ffsm.frame_pose(model, q, "tool")
    desired = Desired(g, np.zeros(6), np.zeros(6))
    c.reset(0.0, Measurement(q, np.zeros(model.nv), g), desired)
    refusal_line(ffsm.FfsmError, lambda meas: c.step(0.0, meas, desired, TS),
                 {"meas": Measurement(q, np.zeros(model.nv), g, motor_rate=np.zeros(3))},
                 ["Measurement.motor_rate of shape (3,), expected (2,)"])
