"""Closed-loop behaviour of the controllers (THEORY §9–13).

P2 (THEORY §13), nominal and uncertain (masses/inertias −10/+20/−15 %, lengths +3 %,
τ_d = (0.5 sin t, 0.5 cos t)): PP-SMC and PP-ASTDO keep the funnel and reach the
steady-state bound, PP-ASTDO's observer tracks the logged lumped disturbance, and its
torque chatters far less. The baselines run on the nominal P2. A run forced out of its
funnel stops cleanly; saturation is respected; the Python interface gives the loop's τ.
A full-pose task on the 7-DOF Panda-on-a-satellite (n > m = 6) under random uncertainty.

Each closed-loop case is simulated once per module (``_run`` is cached): a 20 s P2 run
costs about 2 s once compiled.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import ffsm
from ffsm.control.base import Desired, Measurement
from ffsm.errors import ControlError
from ffsm.model import load_urdf_string
from ffsm.testing import KNOWN_ARM_TOOLS, known_arm_urdf

THETA0 = np.array([0.3, 1.2])
HORIZON = 20.0
TS = 1e-3
RHO_INF = 0.005
NOMINAL = ffsm.planar_2dof()
UNCERTAIN = NOMINAL.perturbed(mass={"base": 0.9, "link1": 1.2, "link2": 0.85},
                              inertia={"base": 0.9, "link1": 1.2, "link2": 0.85}, length=1.03)
TASK = ffsm.Task.of("planar_position")
FUNNEL = ffsm.Funnel(0.1, RHO_INF, 1.0, 0.2)


def _taud(t):
    return np.stack([0.5 * np.sin(t), 0.5 * np.cos(t)], -1)


def circle_for(plant):
    """THEORY §13's circle, centred so that e(0) = (−0.05, 0.05) m on this plant."""
    pt = ffsm.frame_pose(plant, plant.configuration(THETA0))[:3, 3]
    return ffsm.Circle(pt - np.array([-0.05, 0.05, 0.0]) - np.array([0.2, 0.0, 0.0]), 0.2, 0.5)


CONTROLLERS = {
    "PPSMC": lambda: ffsm.PPSMC(NOMINAL, TASK, FUNNEL, eta=600.0),
    "PPASTDO": lambda: ffsm.PPASTDO(NOMINAL, TASK, FUNNEL),
    "GJMComputedTorque": lambda: ffsm.GJMComputedTorque(NOMINAL, TASK, FUNNEL),
    "TaskSMC": lambda: ffsm.TaskSMC(NOMINAL, TASK, FUNNEL),
    "SuperTwisting": lambda: ffsm.SuperTwisting(NOMINAL, TASK, FUNNEL),
    "PPSMC_weak": lambda: ffsm.PPSMC(NOMINAL, TASK, FUNNEL, eta=1.0, K=1.0),
    "PPASTDO_sat": lambda: ffsm.PPASTDO(NOMINAL, TASK, FUNNEL, tau_max=[60.0, 20.0]),
}


@functools.cache
def _run(controller: str, case: str, horizon: float = HORIZON):
    plant = NOMINAL if case == "nominal" else UNCERTAIN
    dist = None if case == "nominal" else ffsm.Disturbance(joint_torque=_taud)
    return ffsm.simulate(plant, CONTROLLERS[controller](), circle_for(plant), horizon=horizon, Ts=TS,
                         theta0=THETA0, disturbance=dist)


def _final_quarter_rms(ds):
    n = ds.sizes["time"]
    return np.sqrt((ds.e.values[3 * n // 4:] ** 2).mean(axis=0))


def _total_variation(ds):
    return float(np.abs(np.diff(ds.tau.values, axis=0)).sum())


def _all_finite(ds):
    return all(np.all(np.isfinite(ds[v].values)) for v in ds.data_vars)


# ----------------------------------------------------------------------------- P2: the funnel controllers
@pytest.mark.parametrize("case", ["nominal", "uncertain"])
@pytest.mark.parametrize("controller", ["PPSMC", "PPASTDO"])
def test_funnel_controllers_keep_the_funnel_and_converge(controller, case):
    ds = _run(controller, case)
    assert ds.attrs["status"] == "ok"
    assert ds.sizes["time"] == round(HORIZON / TS)  # every sample of the horizon is logged
    assert float(ds.time[-1]) == pytest.approx(HORIZON - TS)
    np.testing.assert_allclose(ds.e.values[0], [-0.05, 0.05], atol=1e-12)  # THEORY §13's e(0)
    assert ds.attrs["funnel_sign"] == "[-1.0, 1.0]"
    # inside the funnel at every sample: margin > 0, and e between the logged bounds
    assert float(ds.margin.min()) > 0.0
    assert np.all(ds.e.values < ds.rho_upper.values) and np.all(ds.e.values > ds.rho_lower.values)
    # steady state well inside ρ∞: final-quarter RMS ≤ 0.2 ρ∞ = 1 mm per component
    assert np.all(_final_quarter_rms(ds) <= 0.2 * RHO_INF)
    assert _all_finite(ds)


def test_uncertain_case_is_really_perturbed():
    """The uncertain run must differ from the nominal one (else the robustness tests prove nothing)."""
    nom, unc = _run("PPASTDO", "nominal"), _run("PPASTDO", "uncertain")
    assert float(np.abs(unc.D.values[2000:]).mean()) > 100 * float(np.abs(nom.D.values[2000:]).mean())
    assert _final_quarter_rms(unc).max() > 10 * _final_quarter_rms(nom).max()


def test_astdo_observer_tracks_the_lumped_disturbance():
    ds = _run("PPASTDO", "uncertain")
    k = round(2.0 / TS)
    D, Dhat = ds.D.values[k:], ds.D_hat.values[k:]
    rms_D = np.sqrt((D**2).mean(axis=0))
    rms_err = np.sqrt(((Dhat - D) ** 2).mean(axis=0))
    assert np.all(rms_D > 1.0)  # a real disturbance in s-units
    assert np.all(rms_err <= 0.1 * rms_D), (rms_err, rms_D)
    # the adaptive gains grew from α0 = 5 as far as the disturbance needed, and stay finite
    assert np.all(ds.alpha.values[-1] > 5.0) and np.all(np.isfinite(ds.alpha.values))


def test_astdo_chatters_far_less_than_smc():
    smc, astdo = _run("PPSMC", "uncertain"), _run("PPASTDO", "uncertain")
    tv_smc, tv_astdo = _total_variation(smc), _total_variation(astdo)
    assert tv_astdo <= tv_smc / 5, (tv_astdo, tv_smc)


# ----------------------------------------------------------------------------- P2: baselines
@pytest.mark.parametrize("controller", ["GJMComputedTorque", "TaskSMC", "SuperTwisting"])
def test_baselines_run_to_the_end_on_nominal(controller):
    ds = _run(controller, "nominal")
    # a baseline has no funnel in its law, but on the exact model it stays inside (else the run stops)
    assert ds.attrs["status"] == "ok" and ds.sizes["time"] == round(HORIZON / TS)
    assert _all_finite(ds)
    assert ds.attrs["controller"] == controller
    assert "D_hat" not in ds  # only PP-ASTDO has an observer


def test_gjm_computed_torque_on_the_exact_model_drives_the_error_to_zero():
    ds = _run("GJMComputedTorque", "nominal")
    # exact feedback linearization: ë + K_d ė + K_p e = 0 up to the zero-order hold
    assert np.all(_final_quarter_rms(ds) < 1e-6)
    e = np.abs(ds.e.values)
    assert e[round(1.0 / TS):].max() < 1e-4 < e[0].max()
    # and the error decays like the PD model (K_p = 400, K_d = 40: critically damped at 20 rad/s)
    t = 0.2
    model = 0.05 * (1 + 20 * t) * np.exp(-20 * t)
    assert e[round(t / TS)].max() == pytest.approx(model, rel=0.1)


@pytest.mark.parametrize("controller", ["TaskSMC", "SuperTwisting"])
def test_other_baselines_on_the_exact_model_converge(controller):
    assert np.all(_final_quarter_rms(_run(controller, "nominal")) < 1e-5)


# ----------------------------------------------------------------------------- leaving the funnel
def test_forced_funnel_violation_stops_cleanly():
    ds = _run("PPSMC_weak", "uncertain")
    a = ds.attrs
    assert a["status"] == "funnel_violation"
    t_v = a["violation_time"]
    assert 0.0 < t_v < HORIZON and a["stop_time"] == t_v
    assert a["violation_component"] in ("x", "y")
    assert a["violation_margin"] <= 0.0
    # the violating component's error really is outside its bound at t_v
    j = TASK.names.index(a["violation_component"])
    sign = FUNNEL.for_task(2).sign([-0.05, 0.05])
    lo, hi = FUNNEL.for_task(2).bounds(t_v, sign)
    assert not (lo[j] < a["violation_error"] < hi[j])
    # everything logged so far is kept, before the violation, and finite
    assert 0 < ds.sizes["time"] and float(ds.time[-1]) < t_v
    assert float(ds.time[-1]) >= t_v - 2 * TS - 1e-9  # the sample before t_v lacks its D
    assert _all_finite(ds)
    assert float(ds.margin.min()) > 0.0  # the logged samples were all inside


# ----------------------------------------------------------------------------- saturation
def test_actuator_saturation_is_respected():
    ds = _run("PPASTDO_sat", "nominal", 5.0)
    tau = np.abs(ds.tau.values)
    limits = np.array([60.0, 20.0])
    assert np.all(tau <= limits + 1e-12)
    # and it was active (unsaturated, the first samples ask for ≈ 280 N m)
    assert np.all(tau.max(axis=0) == limits)
    assert np.abs(_run("PPASTDO", "nominal").tau.values[0]).max() > 100


# ----------------------------------------------------------------------------- Python interface
def test_python_step_gives_the_loop_torque():
    """reset + step from Python, fed the logged states, reproduces simulate's τ sample by sample."""
    ds = _run("PPASTDO", "uncertain")
    ctrl = CONTROLLERS["PPASTDO"]()
    traj = circle_for(UNCERTAIN)
    q, v = ds.q.values, ds.v.values
    for k in range(200):
        t = k * TS
        meas = Measurement(q[k], v[k], ffsm.frame_pose(UNCERTAIN, q[k]))
        des = Desired(*traj.sample(t))
        if k == 0:
            ctrl.reset(t, meas, des)
            np.testing.assert_array_equal(ctrl.sign, [-1.0, 1.0])
        tau = ctrl.step(t, meas, des, TS)
        np.testing.assert_allclose(tau, ds.tau.values[k], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(ctrl.signals["e"], ds.e.values[k], rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(ctrl.signals["D_hat"], ds.D_hat.values[k], rtol=1e-10, atol=1e-10)
        assert ctrl.signals["status"] == 0
    assert np.abs(ds.tau.values[0]).max() > 1.0  # a non-trivial torque was compared


def test_simulate_refuses_an_initial_error_outside_the_funnel():
    narrow = ffsm.Funnel(0.04, RHO_INF, 1.0, 0.2)
    with pytest.raises(ControlError, match=r"funnel component x: initial error e\(0\) = -0\.05 .*"
                                           r"expected \|e\(0\)\| < rho0 = 0\.04"):
        ffsm.simulate(NOMINAL, ffsm.PPASTDO(NOMINAL, TASK, narrow), circle_for(NOMINAL), horizon=1.0,
                      theta0=THETA0)


# ----------------------------------------------------------------------------- gains
@pytest.mark.parametrize("cls, kw, match", [
    (ffsm.PPSMC, {"K": -1.0}, r"gain K = \[-1\.0\], expected > 0"),
    (ffsm.PPSMC, {"eta": 0.0}, r"gain eta = \[0\.0\], expected > 0"),
    (ffsm.PPSMC, {"phi": -0.1}, r"gain phi = \[-0\.1\], expected ≥ 0"),
    (ffsm.PPASTDO, {"lam": -30.0}, r"gain lam = \[-30\.0\]"),
    (ffsm.PPASTDO, {"omega": float("nan")}, "gain omega"),
    (ffsm.PPASTDO, {"K": [1.0, 2.0, 3.0]}, "gain K has 3 values, expected 1 or 2"),
    (ffsm.PPASTDO, {"kappa": 1.0}, r"unknown gain\(s\) \['kappa'\]"),
    (ffsm.PPSMC, {"alpha0": 1.0}, r"PPSMC: unknown gain\(s\) \['alpha0'\]"),
    (ffsm.GJMComputedTorque, {"Kp": -400.0}, "gain Kp"),
    (ffsm.PPASTDO, {"tau_max": -1.0}, "gain tau_max"),
    (ffsm.PPASTDO, {"sigma_ratio": 1.5}, "sigma_ratio"),
    (ffsm.PPASTDO, {"null_damping": -1.0}, "null_damping"),
])
def test_gain_refusals(cls, kw, match):
    with pytest.raises(ControlError, match=match):
        cls(NOMINAL, TASK, FUNNEL, **kw)


def test_gains_broadcast_and_allow_zero_where_documented():
    c = ffsm.PPSMC(NOMINAL, TASK, FUNNEL, K=[10.0, 20.0], phi=0.0)
    np.testing.assert_array_equal(c.gain_values["K"], [10.0, 20.0])
    np.testing.assert_array_equal(c.gain_values["eta"], [300.0, 300.0])
    np.testing.assert_array_equal(c.gain_values["lam"], [30.0, 30.0])


# ----------------------------------------------------------------------------- 7-DOF arm, full pose
ARM_THETA0 = np.array([0.2, -0.4, 0.1, -2.0, 0.2, 1.9, 0.6])  # σ_min/σ_max(J_g) ≈ 0.09: away from singularities
ARM_RHO_INF = np.array([0.005] * 3 + [0.01] * 3)
ARM_FUNNEL = ffsm.Funnel([0.05] * 3 + [0.2] * 3, ARM_RHO_INF, 1.0, 0.2)  # orientation ρ0 < 1/√3 (THEORY §6)
# observer gains: the defaults; the self-motion held at 30 rad/s, critically damped (THEORY §6)
ARM_GAINS = {"lam": 30.0, "K": 30.0, "null_damping": 60.0, "null_stiffness": 900.0}
ARM_HORIZON = 8.0


@functools.cache
def _arm():
    return load_urdf_string(known_arm_urdf(), tools=KNOWN_ARM_TOOLS)


def _pose(R, p):
    g = np.eye(4)
    g[:3, :3] = R
    g[:3, 3] = p
    return g


def _arm_trajectory(plant):
    """e(0) = (2, −1.5, 1) cm and ≈ (0.04, −0.05, 0.03) rad, then a 5 s point-to-point move of
    (10, 8, −6) cm and 0.44 rad in the tool frame, from t = 0.5 s."""
    gt = ffsm.frame_pose(plant, plant.configuration(ARM_THETA0))
    start = _pose(gt[:3, :3] @ Rotation.from_rotvec([-0.04, 0.05, -0.03]).as_matrix(),
                  gt[:3, 3] - np.array([0.02, -0.015, 0.01]))
    goal = start @ _pose(Rotation.from_rotvec([0.3, -0.2, 0.25]).as_matrix(), [0.10, 0.08, -0.06])
    return ffsm.PointToPoint(start, goal, duration=5.0, t0=0.5)


def _plant_for(seed: int | None):
    """The nominal arm (seed None) or a draw of ±15 % masses and inertias, ±2 % link lengths."""
    arm = _arm()
    return arm if seed is None else arm.perturbed(random={"mass": 0.15, "inertia": 0.15, "length": 0.02},
                                                  seed=seed)


@functools.cache
def _arm_run(seed: int | None, null_damping: float = ARM_GAINS["null_damping"],
             null_stiffness: float = ARM_GAINS["null_stiffness"]):
    arm = _arm()
    plant = _plant_for(seed)
    gains = dict(ARM_GAINS, null_damping=null_damping, null_stiffness=null_stiffness)
    ctrl = ffsm.PPASTDO(arm, ffsm.Task.of("pose"), ARM_FUNNEL, **gains)
    return ffsm.simulate(plant, ctrl, _arm_trajectory(plant), horizon=ARM_HORIZON, Ts=TS, theta0=ARM_THETA0)


@pytest.mark.parametrize("seed", [1, 3])
def test_full_pose_7dof_under_uncertainty_keeps_the_funnel(seed):
    ds = _arm_run(seed)
    assert _arm().n == 7 and ds.sizes["component"] == 6
    assert ds.attrs["plant"] != ds.attrs["nominal_model"]
    assert ds.attrs["status"] == "ok", {k: ds.attrs.get(k) for k in ("violation_time", "violation_component")}
    assert ds.sizes["time"] == round(ARM_HORIZON / TS)
    e0 = ds.e.values[0]
    np.testing.assert_allclose(e0[:3], [0.02, -0.015, 0.01], atol=1e-12)
    assert np.all(np.abs(e0[3:]) > 0.02)  # a real attitude error to start with
    assert float(ds.margin.min()) > 0.1
    assert np.all(_final_quarter_rms(ds) <= 0.2 * ARM_RHO_INF)
    assert ds.attrs["singular_samples"] == 0
    # the task is reached and held: the tool ends at the goal, the arm at rest
    goal = _arm_trajectory(_plant_for(seed)).sample(ARM_HORIZON)[0]
    np.testing.assert_allclose(ds.tool_position.values[-1], goal[:3, 3], atol=1e-3)
    # with null-space damping the self-motion dies out: bounded joint excursion, joints at rest
    theta = ds.q.values[:, 7:]
    assert np.abs(theta - ARM_THETA0).max() < 1.5
    assert np.abs(ds.v.values[-1, 6:]).max() < 1e-2
    assert _all_finite(ds)


def test_null_space_damping_stops_the_self_motion():
    """n > m: the least-acceleration τ = M̂*(ĜM̂*)⁺u leaves the arm's self-motion free. On the exact model the
    tool tracks either way, but without null-space damping the joints keep moving once the tool is
    at rest; with it they come to rest."""
    free, damped = _arm_run(None, 0.0, 0.0), _arm_run(None)
    for ds in (free, damped):
        assert ds.attrs["status"] == "ok" and np.all(_final_quarter_rms(ds) <= 0.2 * ARM_RHO_INF)
    late = slice(round(6.5 / TS), None)  # the tool has been at rest since t = 5.5 s
    free_rate = np.abs(free.v.values[late, 6:]).max()
    assert free_rate > 0.03  # the least-acceleration solve leaves it slow, but free
    assert np.abs(damped.v.values[late, 6:]).max() < min(1e-2, 0.1 * free_rate)
    assert np.abs(damped.q.values[:, 7:] - ARM_THETA0).max() < np.abs(free.q.values[:, 7:] - ARM_THETA0).max()
