"""The plant's actuator saturation |τ_a| ≤ τ_max (THEORY §12b, ``[plant.actuators] tau_max``): the robot
description's effort limits by default, a number, a list or a table to override, "none" to run unlimited.

- an arm that states no limit (P2) runs today's loop bit for bit, and so does the features' path with
  limits never reached;
- a low τ_max bounds the delivered torque at every sample, and it is the command clipped;
- with a lag, the delivered torque follows the clipped closed form sample after sample (a recursion
  written here);
- one saturated sample of the loop against an integration of the plant by scipy with the clipped torque.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import ffsm
import ffsm.sim.features as F
from ffsm.errors import ScenarioError
from ffsm.scenario import load
from ffsm.scenario.load import build

ROOT = Path(__file__).parents[1]
SCEN = ROOT / "scenarios"
P2 = SCEN / "p2_uncertain.toml"


def _p2(actuators: str | None):
    text = P2.read_text()
    if actuators is not None:
        text += f"\n[plant.actuators]\n{actuators}\n"
    return build(text, "p2.toml", SCEN)


def _run(case, kind="PPASTDO", horizon=1.0, features="case"):
    kw = dict(case.sim_kwargs)
    kw.update(horizon=horizon, log_every=1)
    if features != "case":
        kw["features"] = features
    return ffsm.simulate(case.plant, case.controller(kind), case.trajectory, **kw)


def _same(a, b):
    for var in ("q", "v", "tau", "e"):
        assert np.array_equal(a[var].values, b[var].values), var


@pytest.fixture(scope="module")
def ref():
    """P2 as shipped: its builder states no limit, so "urdf" (the default) saturates nothing."""
    case = _p2(None)
    assert "features" not in case.sim_kwargs  # no table, no limit: the loop without features
    return _run(case)


def test_an_arm_without_limits_runs_todays_loop_bit_for_bit(ref, monkeypatch):
    assert ref.attrs["actuator_tau_max"] == "none" and "tau_delivered" not in ref
    _same(_run(_p2('tau_max = "none"')), ref)
    _same(_run(_p2('tau_max = "urdf"')), ref)
    # the features' own path, forced, with τ_max = inf at every joint: the same numbers
    monkeypatch.setattr(F.PlantFeatures, "declared_for", lambda self, plant: True)
    forced = _run(_p2(None), features=ffsm.PlantFeatures(actuators=ffsm.Actuators(tau_max="urdf")))
    assert "tau_delivered" in forced
    _same(forced, ref)
    assert np.array_equal(forced.tau_delivered.values, forced.tau.values)


def test_a_limit_never_reached_changes_nothing(ref):
    big = 10.0 * float(np.abs(ref.tau.values).max())
    ds = _run(_p2(f"tau_max = {big!r}"))
    assert "tau_delivered" in ds and ds.attrs["actuator_tau_max"] == f"[{big:.4g}, {big:.4g}]"
    _same(ds, ref)
    assert np.array_equal(ds.tau_delivered.values, ds.tau.values)


def test_a_low_limit_bounds_the_delivered_torque_at_every_sample(ref):
    peak = np.abs(ref.tau.values).max(axis=0)
    lim = [float(0.3 * peak[0]), float(0.5 * peak[1])]
    ds = _run(_p2(f"tau_max = [{lim[0]!r}, {lim[1]!r}]"))
    tau, td = ds.tau.values, ds.tau_delivered.values
    assert np.all(np.abs(td) <= np.array(lim))  # every sample, no tolerance
    assert np.array_equal(td, np.clip(tau, -np.array(lim), np.array(lim)))  # no lag: the command clipped
    for j in range(2):
        assert np.abs(tau[:, j]).max() > lim[j]  # the command asked for more: the bound was active
        assert np.isclose(np.abs(td[:, j]).max(), lim[j], rtol=0, atol=0)
    assert "actuators at tau_max on" in ds.attrs["warning"]
    assert ds.attrs["actuator_saturated_rows"] == int(np.any(np.abs(tau) >= np.array(lim), axis=1).sum())
    assert not np.array_equal(ds.q.values, ref.q.values[:ds.sizes["time"]])  # the saturation acted on the plant


def test_a_table_overrides_the_joints_it_names():
    case = _p2("tau_max = { joint1 = 2.5 }")
    act = case.sim_kwargs["features"].actuators
    lim = F.saturation_limits(act, case.plant)
    assert lim[0] == 2.5 and math.isinf(lim[1])  # joint2 keeps the description's: none
    assert F.saturation_text(act, case.plant) == "urdf+table [2.5, none]"


def test_the_saturated_lag_follows_its_closed_form_sample_after_sample():
    """τ_a(k+1) = sat(τ_k − (τ_k − τ_a(k)) e^{−ω_b T_s}): the lag's state kept within ±τ_max (THEORY §12b)."""
    case = _p2("bandwidth = 20.0\ntau_max = 2.0")
    ds = _run(case, horizon=0.5)
    tau, td = ds.tau.values, ds.tau_delivered.values
    Ts = case.sim_kwargs["Ts"]
    decay = math.exp(-2 * math.pi * 20.0 * Ts)
    want = np.zeros_like(td)
    for k in range(1, td.shape[0]):
        want[k] = np.clip(tau[k - 1] - (tau[k - 1] - want[k - 1]) * decay, -2.0, 2.0)
    np.testing.assert_allclose(td, want, rtol=0, atol=1e-12)
    assert np.any(np.abs(td) == 2.0) and np.all(np.abs(td) <= 2.0)


class _Constant:
    """A user controller that asks for a constant torque far beyond the limits."""

    def __init__(self, case, tau):
        self.task, self.funnel, self.model, self.tau = case.task, case.funnel, case.nominal, np.array(tau)

    def reset(self, t, meas, desired):
        pass

    def step(self, t, meas, desired, Ts=1e-3):
        return self.tau


def test_one_saturated_sample_against_scipy():
    """One sample of the loop with the command [40, −40] N m clipped at [3, 1] N m against scipy's RK45 (rtol
    1e-12) of ν̇ = FD(q, ν, [3, −1] + τ_d) with ṗ = R v_b, the quaternion's q̇ = ½ q ⊗ ω_b and Θ̇."""
    case = _p2("tau_max = [3.0, 1.0]")
    kw = dict(case.sim_kwargs)
    kw.update(horizon=2 * kw["Ts"], log_every=1, disturbance=None)
    ds = ffsm.simulate(case.plant, _Constant(case, [40.0, -40.0]), case.trajectory, **kw)
    np.testing.assert_array_equal(ds.tau_delivered.values[0], [3.0, -1.0])
    plant, Ts = case.plant, kw["Ts"]
    q0, v0 = ds.q.values[0], ds.v.values[0]
    sat = np.array([3.0, -1.0])

    def rhs(_t, y):
        q, v = y[:plant.nq], y[plant.nq:]
        x, y_, z, w = q[3:7] / np.linalg.norm(q[3:7])
        R = np.array([[1 - 2 * (y_ * y_ + z * z), 2 * (x * y_ - z * w), 2 * (x * z + y_ * w)],
                      [2 * (x * y_ + z * w), 1 - 2 * (x * x + z * z), 2 * (y_ * z - x * w)],
                      [2 * (x * z - y_ * w), 2 * (y_ * z + x * w), 1 - 2 * (x * x + y_ * y_)]])
        wx, wy, wz = v[3:6]
        dquat = 0.5 * np.array([w * wx + y_ * wz - z * wy, w * wy + z * wx - x * wz, w * wz + x * wy - y_ * wx,
                                -x * wx - y_ * wy - z * wz])
        return np.concatenate([R @ v[:3], dquat, v[6:], ffsm.forward_dynamics(plant, q, v, sat)])

    sol = solve_ivp(rhs, (0.0, Ts), np.concatenate([q0, v0]), method="RK45", rtol=1e-12, atol=1e-14)
    y = sol.y[:, -1]
    np.testing.assert_allclose(ds.q.values[1], y[:plant.nq], rtol=0, atol=1e-11)
    np.testing.assert_allclose(ds.v.values[1], y[plant.nq:], rtol=0, atol=1e-10)
    # and the unsaturated command would have moved it elsewhere: the clip is what was integrated
    far = solve_ivp(lambda t, yy: np.concatenate([rhs(t, yy)[:plant.nv + 1],
                                                  ffsm.forward_dynamics(plant, yy[:plant.nq], yy[plant.nq:],
                                                                        np.array([40.0, -40.0]))]),
                    (0.0, Ts), np.concatenate([q0, v0]), rtol=1e-12, atol=1e-14).y[plant.nq:, -1]
    assert np.abs(far - ds.v.values[1]).max() > 1e3 * 1e-10


@pytest.mark.parametrize("value,expected", [
    ('"bogus"', 'expected "urdf"'), ("-3.0", 'expected "urdf"'), ("true", 'expected "urdf"'),
    ("[1.0, 2.0, 3.0]", "3 values, expected 2"), ("{ elbow = 2.0 }", "unknown joint 'elbow'"),
    ("{ joint1 = 0.0 }", 'expected "urdf"'), ("2e7", 'expected "urdf"')])
def test_a_bad_tau_max_is_refused_by_name_in_one_line(value, expected):
    with pytest.raises(ScenarioError) as exc:
        _p2(f"tau_max = {value}")
    msg = str(exc.value)
    assert "\n" not in msg and "plant.actuators.tau_max" in msg and expected in msg, msg


def test_a_urdf_arm_saturates_at_its_effort_by_default():
    case = load(SCEN / "ur5_satellite.toml")
    act = case.sim_kwargs["features"].actuators
    assert act.tau_max == "urdf"
    np.testing.assert_array_equal(F.saturation_limits(act, case.plant), [150, 150, 150, 28, 28, 28])
    assert F.saturation_text(act, case.plant) == "urdf [150, 150, 150, 28, 28, 28]"
    off = build((SCEN / "ur5_satellite.toml").read_text() + '\n[plant.actuators]\ntau_max = "none"\n', "u.toml",
                SCEN)
    assert "features" not in off.sim_kwargs or not off.sim_kwargs["features"].declared_for(off.plant)


def test_a_capture_runs_with_the_saturation_and_refuses_the_other_features():
    text = (SCEN / "xarm7_capture.toml").read_text()
    case = build(text, "cap.toml", SCEN)
    f = case.sim_kwargs["features"]
    assert f.actuators_only and F.saturation_text(f.actuators, case.plant) == "urdf [50, 50, 30, 30, 30, 20, 20]"
    with pytest.raises(ScenarioError, match=r"flexible joints, friction or latency with a \[capture\] are not "
                                            r"supported yet"):
        build(text + "\n[plant.friction]\n", "cap.toml", SCEN)


# ----------------------------------------------------------------------------- speed limits: reported
def test_velocity_excess_by_hand():
    per, above = F.velocity_excess(np.array([[1.0, -4.0], [-3.0, 0.5], [0.5, 9.0]]), np.array([2.0, math.inf]))
    assert per[0] == 0.5 and math.isnan(per[1])
    assert above.tolist() == [False, True, False]


def test_a_joint_over_its_velocity_limit_is_a_warning_and_a_metric_not_a_status(ref):
    from ffsm.results.metrics import metrics

    case = _p2(None)
    peak = np.abs(ref.v.values[:, 6:]).max(axis=0)
    plant = case.plant.copy()
    plant.bodies[1].velocity = float(0.5 * peak[0])  # joint1 twice over; joint2 states none
    kw = dict(case.sim_kwargs)
    kw.update(horizon=1.0, log_every=1)
    ds = ffsm.simulate(plant, case.controller("PPASTDO"), case.trajectory, **kw)
    _same(ds, ref)  # a speed limit changes nothing in the plant
    assert ds.attrs["status"] == ref.attrs["status"] == "ok"
    m = metrics(ds)
    assert m["velocity_limit_excess"] == pytest.approx(peak[0] / (0.5 * peak[0]) - 1.0, rel=1e-12)
    assert m["per_joint"]["velocity_limit_excess"] == {"joint1": m["velocity_limit_excess"], "joint2": None}
    over = np.abs(ds.v.values[:, 6]) > 0.5 * peak[0]
    dt = float(ds.time.values[1] - ds.time.values[0])
    assert m["velocity_limit_time"] == pytest.approx(over.sum() * dt, rel=1e-12) and over.any()
    assert "joint 'joint1' reached" in ds.attrs["warning"] and "100 % over its velocity limit" in ds.attrs["warning"]
    # and none known: no metric, no warning
    m0 = metrics(ref)
    assert m0["velocity_limit_excess"] is None and m0["velocity_limit_time"] is None
    assert "velocity limit" not in ref.attrs.get("warning", "")


def test_the_run_summary_line_says_the_saturation(tmp_path):
    from typer.testing import CliRunner

    from ffsm.cli import app

    f = tmp_path / "p2.toml"
    f.write_text(P2.read_text() +
                 "\n[plant.actuators]\ntau_max = [3.0, 2.0]\n")
    r = CliRunner().invoke(app, ["run", str(f), "-o", str(tmp_path / "out"), "-c", "PPASTDO", "--horizon", "0.2",
                                 "--no-figures"])
    assert r.exit_code in (0, 1), r.output
    line = next(ln for ln in r.output.splitlines() if "PPASTDO" in ln and "margin" in ln)
    assert line.endswith("tau_max: [3, 2]"), line
    r = CliRunner().invoke(app, ["run", str(P2), "-o", str(tmp_path / "out0"), "-c", "PPASTDO", "--horizon", "0.2",
                                 "--no-figures"])
    line = next(ln for ln in r.output.splitlines() if "PPASTDO" in ln and "margin" in ln)
    assert line.endswith("tau_max: none"), line


def test_the_torque_metrics_are_the_commands_at_every_sample_beside_the_limit():
    """metrics' per-joint ``torque_peak`` is the command's largest |τ_j| over every sample, whatever log_every
    keeps, and ``torque_rms`` √(∫τ_j² dt / T); on a saturating plant the peak is the command's (above the limit,
    what the gains ask), the delivered torque within it. A sweep's row carries both as per-joint lists."""
    import json

    from ffsm.results import metrics
    from ffsm.sweep.job import TORQUE_COLUMNS

    # a small e(0): PP-SMC's largest torque comes two samples in, between the rows log_every = 7 keeps
    text = P2.read_text().replace("initial_error = [-0.05, 0.05]", "initial_error = [-0.001, 0.001]")
    lim = [60.0, 15.0]
    case = build(text + f"\n[plant.actuators]\ntau_max = [{lim[0]!r}, {lim[1]!r}]\n", "p2.toml", SCEN)
    every = _run(case, "PPSMC")
    kw = dict(case.sim_kwargs, horizon=1.0, log_every=7)
    sparse = ffsm.simulate(case.plant, case.controller("PPSMC"), case.trajectory, **kw)
    full = np.abs(every.tau.values).max(axis=0)
    m_every, m_sparse = metrics(every), metrics(sparse)
    for m in (m_every, m_sparse):
        got = [m["per_joint"]["torque_peak"][j] for j in m["joints"]]
        assert got == full.tolist()  # every sample's, not the rows kept
        assert all(g > x for g, x in zip(got, lim, strict=True))  # the command asked more than the motor gives
    assert np.abs(sparse.tau.values).max(axis=0).tolist() != full.tolist()  # the rows kept miss the peak here
    assert np.all(np.abs(every.tau_delivered.values).max(axis=0) <= np.array(lim))
    t = every.time.values
    for j, name in enumerate(m_every["joints"]):
        energy = np.trapezoid(every.tau.values[:, j] ** 2, t)
        assert m_every["per_joint"]["torque_rms"][name] == pytest.approx(math.sqrt(energy / (t[-1] - t[0])),
                                                                           rel=1e-12)
    from ffsm.sweep.job import Job, run_sample

    job = Job(case.text, "p2.toml", str(SCEN), 0, 0, ("PPSMC",), horizon=1.0, nominal=True)
    row = run_sample(job)["rows"][0]
    assert set(TORQUE_COLUMNS) <= set(row)
    assert json.loads(row["torque_peak"]) == [m_every["per_joint"]["torque_peak"][j] for j in m_every["joints"]]
    as_run = metrics(ffsm.simulate(case.plant, case.controller("PPSMC"), case.trajectory,
                                   **dict(case.sim_kwargs, horizon=1.0)))  # the scenario's log_every, as the job
    assert json.loads(row["torque_rms"]) == [as_run["per_joint"]["torque_rms"][j] for j in as_run["joints"]]
