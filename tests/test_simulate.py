"""The closed loop (THEORY §12, API.md "Control and simulation"): integration accuracy, events,
momentum, disturbances, sensors, saturation and user (Python) controllers.

Runs are P2 (THEORY §13) from the shipped scenarios, on horizons of a few seconds.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import ffsm
from ffsm.errors import ControlError
from ffsm.scenario import build, load
from ffsm.sim.simulate import default_substeps, simulate

SCENARIOS = Path(__file__).parents[1] / "scenarios"


@pytest.fixture(scope="module")
def uncertain():
    return load(SCENARIOS / "p2_uncertain.toml")


@pytest.fixture(scope="module")
def nominal():
    return load(SCENARIOS / "p2_nominal.toml")


def run(case, kind="PPASTDO", controller=None, **overrides):
    kw = dict(case.sim_kwargs)
    kw.update(overrides)
    return simulate(case.plant, controller or case.controller(kind), case.trajectory, **kw)


def assert_finite(ds):
    for name, var in ds.data_vars.items():
        if var.dtype.kind == "f":
            assert np.all(np.isfinite(var.values)), name


# ------------------------------------------------------------------------------ integration accuracy


@pytest.mark.parametrize("Ts", [1e-3, 5e-3])
def test_default_substeps_match_a_20x_finer_run(uncertain, Ts):
    n = default_substeps(Ts)
    assert n >= 1
    coarse = run(uncertain, horizon=3.0, log_every=1, Ts=Ts)
    fine = run(uncertain, horizon=3.0, log_every=1, Ts=Ts, substeps=20 * n)
    assert coarse.attrs["substeps"] == n and fine.attrs["substeps"] == 20 * n
    assert coarse.attrs["status"] == fine.attrs["status"] == "ok"
    assert len(coarse.time) == len(fine.time) == round(3.0 / Ts)
    dp = np.abs(coarse["tool_position"].values - fine["tool_position"].values).max()
    assert dp < 1e-6
    # and the tool did move (the comparison is not of two resting arms)
    assert np.ptp(coarse["tool_position"].values, axis=0).max() > 0.1


def test_scenario_substeps_reach_the_loop(uncertain):
    text = (SCENARIOS / "p2_uncertain.toml").read_text(encoding="utf-8")
    text = text.replace("Ts = 0.001", "Ts = 0.001\nsubsteps = 3", 1)
    case = build(text, "substeps.toml", SCENARIOS)
    ds = run(case, horizon=0.05)
    assert ds.attrs["substeps"] == 3
    assert run(uncertain, horizon=0.05).attrs["substeps"] == default_substeps(1e-3)


# ------------------------------------------------------------------------------------------ events


@pytest.fixture(scope="module")
def violated(uncertain):
    weak = ffsm.PPSMC(uncertain.nominal, uncertain.task, uncertain.funnel, lam=30.0, K=1.0, eta=1.0)
    return run(uncertain, controller=weak, horizon=7.0, log_every=1)


def test_funnel_violation_ends_the_run_cleanly(violated):
    ds = violated
    a = ds.attrs
    assert a["status"] == "funnel_violation"
    t_v = float(a["violation_time"])
    Ts = float(a["Ts"])
    assert 0.0 < t_v < 7.0 and float(a["stop_time"]) == t_v
    assert len(ds.time) < round(7.0 / Ts)
    # rows only up to the violation: the last complete row is a sample or two before it
    assert t_v - 3 * Ts < float(ds.time[-1]) < t_v
    assert a["violation_component"] in ("x", "y")
    assert float(a["violation_margin"]) <= 0.0
    assert_finite(ds)
    # every logged row is still inside the funnel
    e, lo, hi = ds["e"].values, ds["rho_lower"].values, ds["rho_upper"].values
    assert np.all((lo < e) & (e < hi))


def test_violation_does_not_depend_on_the_horizon(uncertain, violated):
    weak = ffsm.PPSMC(uncertain.nominal, uncertain.task, uncertain.funnel, lam=30.0, K=1.0, eta=1.0)
    longer = run(uncertain, controller=weak, horizon=20.0, log_every=1)
    assert longer.attrs["violation_time"] == violated.attrs["violation_time"]
    assert np.array_equal(longer["q"].values, violated["q"].values)


def test_start_outside_the_funnel_is_refused(uncertain):
    tight = ffsm.Funnel(0.01, 0.005, 1.0, 0.2)
    c = ffsm.PPASTDO(uncertain.nominal, uncertain.task, tight)
    with pytest.raises(ControlError, match="outside the funnel"):
        run(uncertain, controller=c, horizon=0.1)


# ----------------------------------------------------------------------------------------- momentum


def test_initial_momentum_is_conserved_without_base_wrench(nominal):
    psi0 = np.array([0.5, -0.3, 0.0, 0.0, 0.0, 0.2])
    ds = run(nominal, horizon=3.0, log_every=1, momentum0=psi0)
    assert ds.attrs["status"] == "ok"
    h = ds["momentum"].values
    assert np.abs(h - psi0).max() <= 1e-9 * np.linalg.norm(psi0)
    # Ψ0 ≠ 0 really set the base moving (not a resting base with a zero-momentum log)
    assert np.linalg.norm(ds["v"].values[0, :6]) > 1e-3
    assert np.ptp(ds["q"].values[:, 0]) > 1e-3


def test_base_wrench_changes_momentum_by_its_impulse(nominal):
    F = np.array([0.5, 0.0, 0.0, 0.0, 0.0, 0.2])  # base frame: force along x_b, torque about z_b
    dist = ffsm.Disturbance(base_wrench=lambda t: F)
    ds = run(nominal, horizon=2.0, log_every=1, disturbance=dist)
    assert ds.attrs["status"] == "ok"
    t, q = ds["time"].values, ds["q"].values
    # d h_I/dt = the wrench about the inertial origin, in the inertial frame: (R f, p × R f + R n)
    w = np.empty((len(t), 6))
    for i, qi in enumerate(q):
        g = ffsm.frame_pose(nominal.plant, qi, "base")
        R, p = g[:3, :3], g[:3, 3]
        f = R @ F[:3]
        w[i, :3] = f
        w[i, 3:] = np.cross(p, f) + R @ F[3:]
    impulse = np.vstack([np.zeros(6), np.cumsum(0.5 * (w[1:] + w[:-1]) * np.diff(t)[:, None], axis=0)])
    dh = ds["momentum"].values - ds["momentum"].values[0]
    assert np.abs(dh[-1]).max() > 0.3  # an impulse of ~1 N s and ~0.4 N m s
    assert np.abs(dh - impulse).max() < 1e-6
    # the base did turn: the mapping to the inertial frame mattered
    assert np.abs(dh - F * t[:, None]).max() > 1e-3


# ---------------------------------------------------------------------------------- sensors, seeds


NOISE = dict(joint_position=1e-4, joint_velocity=1e-3, tool_position=1e-4, base_attitude=1e-5)


def test_measurement_noise_changes_tau_but_the_seed_reproduces(uncertain):
    clean = run(uncertain, horizon=0.5, log_every=1)
    noisy = [run(uncertain, horizon=0.5, log_every=1, sensors=ffsm.Sensors(**NOISE), seed=s) for s in (3, 3, 4)]
    a, b, c = noisy
    assert np.array_equal(a["tau"].values, b["tau"].values)
    assert np.array_equal(a["q"].values, b["q"].values)
    assert not np.array_equal(a["tau"].values, c["tau"].values)
    assert np.abs(a["tau"].values - clean["tau"].values).max() > 1e-3
    # noise is on the measurements only: the true initial state is the same
    assert np.array_equal(a["q"].values[0], clean["q"].values[0])
    assert np.array_equal(a["v"].values[0], clean["v"].values[0])


def test_quantization_changes_tau_and_is_deterministic(uncertain):
    clean = run(uncertain, horizon=0.5, log_every=1)
    quant = ffsm.Sensors(joint_position_step=1e-4, joint_velocity_step=1e-3)
    a = run(uncertain, horizon=0.5, log_every=1, sensors=quant, seed=1)
    b = run(uncertain, horizon=0.5, log_every=1, sensors=quant, seed=2)
    assert np.array_equal(a["tau"].values, b["tau"].values)  # no randomness in rounding
    assert np.abs(a["tau"].values - clean["tau"].values).max() > 1e-3


def test_sensors_refuse_negative_noise():
    with pytest.raises(ControlError, match="joint_position"):
        ffsm.Sensors(joint_position=-1.0)


# --------------------------------------------------------------------------------------- saturation


def test_actuator_saturation_bounds_tau(uncertain):
    free = run(uncertain, horizon=1.0, log_every=1)
    tau_max = np.array([20.0, 5.0])
    assert np.any(np.abs(free["tau"].values) > tau_max)  # the bound is active
    # from a scenario file: [controllers.PPASTDO] tau_max = [20, 5]
    text = (SCENARIOS / "p2_uncertain.toml").read_text(encoding="utf-8")
    marker = "[controllers.GJMComputedTorque]"
    text = text.replace(marker, f"tau_max = [20.0, 5.0]\n\n{marker}", 1)
    case = build(text, "sat.toml", SCENARIOS)
    assert case.scenario.controllers["PPASTDO"].tau_max == [20.0, 5.0]
    sat = run(case, horizon=1.0, log_every=1)
    tau = sat["tau"].values
    assert np.all(np.abs(tau) <= tau_max + 1e-12)
    assert np.isclose(np.abs(tau[:, 0]).max(), 20.0) and np.isclose(np.abs(tau[:, 1]).max(), 5.0)
    assert_finite(sat)


def test_saturation_is_per_controller_option(uncertain):
    c = ffsm.GJMComputedTorque(uncertain.nominal, uncertain.task, uncertain.funnel, tau_max=3.0)
    ds = run(uncertain, controller=c, horizon=0.3, log_every=1)
    assert np.abs(ds["tau"].values).max() <= 3.0 + 1e-12
    assert np.isclose(np.abs(ds["tau"].values).max(), 3.0)
    with pytest.raises(ControlError, match="tau_max"):
        ffsm.GJMComputedTorque(uncertain.nominal, uncertain.task, uncertain.funnel, tau_max=-1.0)


# ------------------------------------------------------------------------------- user controllers


class Delegate:
    """A Python controller that hands every sample to a built-in one and records what it saw."""

    def __init__(self, inner):
        self.inner = inner
        self.task, self.funnel, self.model = inner.task, inner.funnel, inner.model
        self.seen_q: list[np.ndarray] = []
        self.resets = 0

    def reset(self, t, meas, desired):
        self.resets += 1
        self.inner.reset(t, meas, desired)

    def step(self, t, meas, desired, Ts=1e-3):
        self.seen_q.append(np.array(meas.q))
        return self.inner.step(t, meas, desired, Ts)


def test_python_controller_runs_like_the_builtin(uncertain):
    builtin = run(uncertain, horizon=0.1, log_every=1)
    user = Delegate(uncertain.controller("PPASTDO"))
    ds = run(uncertain, controller=user, horizon=0.1, log_every=1)
    assert ds.attrs["status"] == "ok"
    assert user.resets == 1 and len(user.seen_q) >= len(ds.time)
    assert np.allclose(ds["tau"].values, builtin["tau"].values, rtol=0, atol=1e-12)
    assert np.allclose(ds["q"].values, builtin["q"].values, rtol=0, atol=1e-12)
    assert np.allclose(ds["e"].values, builtin["e"].values, rtol=0, atol=1e-12)
    # the controller was handed the sampled plant state (no sensor noise here)
    assert np.array_equal(np.array(user.seen_q[: len(ds.time)]), ds["q"].values)


def test_python_controller_output_is_checked(uncertain):
    class Bad(Delegate):
        def step(self, t, meas, desired, Ts=1e-3):
            return np.zeros(3)  # three torques for two joints

    with pytest.raises(ControlError, match="expected 2"):
        run(uncertain, controller=Bad(uncertain.controller("PPASTDO")), horizon=0.05)

    class NoTask:
        def reset(self, t, meas, desired):
            pass

        def step(self, t, meas, desired, Ts=1e-3):
            return np.zeros(2)

    with pytest.raises(ControlError, match="task"):
        run(uncertain, controller=NoTask(), horizon=0.05)
