"""The rules of the auto gains' verification (THEORY §10c step 4), each pinned with faked runs.

The verification's simulations are replaced by runs whose margins the test chooses, so that each rule — a
run is thin below δ/4 (not below 0), the raise is ×1.5 capped at 0.2/T_s, the worst-phase disturbance
peaks at t* in the direction that moves the critical component — is checked by its formula, not by the
outcome of a whole sizing."""

from __future__ import annotations

import importlib
import math
from types import SimpleNamespace

import numpy as np
import pytest

from ffsm.control.funnel import Funnel
from ffsm.sim import gain_check
from ffsm.sim.gain_check import MARGIN_FRACTION, RAISE, RAISE_ROUNDS, STRESS, verify_and_raise, worst_phase
from ffsm.sim.sizing import LAMBDA_TS_MAX, SizedGains, Verification
from ffsm.sim.world import Disturbance, Sinusoid

DELTA = 0.2
TS = 1e-3
M = 2


@pytest.fixture(autouse=True)
def _sequential(monkeypatch):
    """The faked runs count their calls in this process: the verification runs them here, in order
    (``FFSM_VERIFY_WORKERS=1``; tests/test_verify_parallel.py compares that with the runs on every core)."""
    monkeypatch.setenv("FFSM_VERIFY_WORKERS", "1")


def _problem(fixed=()):
    return SimpleNamespace(Ts=TS, fixed=dict.fromkeys(fixed, 1.0), task=SimpleNamespace(names=("x", "y"), m=M),
                           features=None, nominal=SimpleNamespace(joint_names=["j1", "j2"],
                                                                  effort_limits=np.full(2, np.inf)))


def _bounds():
    return SimpleNamespace(delta=np.full(M, DELTA), m=M, n=2)


def _sized(lam=(30.0, 30.0), K=(30.0, 30.0)):
    return SizedGains("PPASTDO", {"lam": np.array(lam, float), "K": np.array(K, float), "alpha0": 10.0},
                      np.ones(M), np.ones(M), need=np.array([1.0, 2.0]))


def _fake(monkeypatch, margins_of):
    """verification_runs gives two labelled runs; run_one answers margins_of(round's gains, run label)."""
    monkeypatch.setattr(gain_check, "verification_runs",
                        lambda pb, b, k: [("run A", None, None), ("run B", None, None)])
    calls = []

    def run_one(pb, name, gains, plant, dist, features=None):
        calls.append({k: np.array(v, float) for k, v in gains.items() if np.ndim(v)})
        m = np.asarray(margins_of(gains), float)
        return Verification("", m, "ok" if np.all(m >= 0) else "funnel_violation", np.zeros(2))

    monkeypatch.setattr(gain_check, "run_one", run_one)
    return calls


def test_a_margin_between_zero_and_a_quarter_delta_is_thin_and_raises_the_gains(monkeypatch):
    req = MARGIN_FRACTION * DELTA
    # component y keeps the funnel (margin > 0) but with less than δ/4 until its λ was raised once
    calls = _fake(monkeypatch, lambda g: [0.19, 0.5 * req if g["lam"][1] < 40 else 0.19])
    sg = _sized()
    verify_and_raise(_problem(), _bounds(), sg)
    assert sg.feasible
    np.testing.assert_array_equal(sg.gains["lam"], [30.0, 30.0 * RAISE])
    np.testing.assert_array_equal(sg.gains["K"], [30.0, 30.0 * RAISE])
    np.testing.assert_array_equal(sg.margin_required, [req, req])
    assert len(calls) == 1 + 2  # the thin run stops round 1; round 2 runs both
    assert any("raised lam and K ×1.5 on y" in n for n in sg.notes)


def test_a_margin_that_stays_between_zero_and_a_quarter_delta_is_refused(monkeypatch):
    req = MARGIN_FRACTION * DELTA
    _fake(monkeypatch, lambda g: [0.19, 0.9 * req])
    sg = _sized()
    verify_and_raise(_problem(), _bounds(), sg)
    assert not sg.feasible
    assert all(v.status == "ok" for v in sg.verification)  # never left the funnel, yet refused


def test_a_margin_of_a_quarter_delta_is_kept(monkeypatch):
    req = MARGIN_FRACTION * DELTA
    _fake(monkeypatch, lambda g: [req, req * (1 + 1e-12)])
    sg = _sized()
    verify_and_raise(_problem(), _bounds(), sg)
    assert sg.feasible and not sg.notes
    np.testing.assert_array_equal(sg.gains["lam"], [30.0, 30.0])


def test_raised_gains_never_pass_the_sampled_loops_limit(monkeypatch):
    cap = LAMBDA_TS_MAX / TS  # 200 s⁻¹
    calls = _fake(monkeypatch, lambda g: [0.19, -0.01])  # y always thin
    sg = _sized(lam=(30.0, 150.0), K=(30.0, 100.0))
    verify_and_raise(_problem(), _bounds(), sg)
    assert not sg.feasible
    lam_y = [c["lam"][1] for c in calls]
    K_y = [c["K"][1] for c in calls]
    # round by round: min(g ×1.5^k, 0.2/T_s); the untouched component keeps its gains
    assert lam_y == [150.0, cap, cap]
    assert K_y == [100.0, 150.0, cap]
    assert max(max(c["lam"]) for c in calls) <= cap and max(max(c["K"]) for c in calls) <= cap
    assert all(c["lam"][0] == 30.0 and c["K"][0] == 30.0 for c in calls)
    # once both are at the cap no round is left to raise them: stops with the gains at the cap
    assert len(calls) == 3 and sg.gains["lam"][1] == cap == sg.gains["K"][1]


def test_the_raise_rounds_are_counted(monkeypatch):
    calls = _fake(monkeypatch, lambda g: [0.19, -0.01])
    sg = _sized(lam=(1.0, 1.0), K=(1.0, 1.0))
    verify_and_raise(_problem(), _bounds(), sg)
    assert [c["lam"][1] for c in calls] == [RAISE ** k for k in range(RAISE_ROUNDS + 1)]


def test_fixed_gains_are_not_raised(monkeypatch):
    calls = _fake(monkeypatch, lambda g: [0.19, -0.01])
    sg = _sized()
    verify_and_raise(_problem(fixed=("lam",)), _bounds(), sg)
    assert all(c["lam"][1] == 30.0 for c in calls) and calls[-1]["K"][1] > 30.0


def _phase_problem(amplitude, omega, *, l_rate=2.0, horizon=10.0):
    funnel = Funnel(0.1, 0.005, l_rate, DELTA)
    task = SimpleNamespace(m=M, names=("x", "y"))
    return SimpleNamespace(disturbance=Disturbance(Sinusoid(np.array(amplitude), np.array(omega), 0.0), None),
                           nominal=SimpleNamespace(n=3), funnel=funnel, task=task, horizon=horizon)


@pytest.mark.parametrize("k_crit", [0, 1])
def test_the_worst_phase_peaks_at_t_star_in_the_direction_that_moves_the_critical_component(k_crit):
    amp, omega = [0.5, 0.2, 0.1], [1.0, 3.0, 0.7]
    pb = _phase_problem(amp, omega)
    times = np.linspace(0.0, 10.0, 201)
    rng = np.random.default_rng(3)
    SPA = rng.normal(size=(times.size, M, 3))
    t0 = min(gain_check.steady_start(pb.funnel), 0.5 * pb.horizon)
    steady = np.flatnonzero(times >= t0)
    k_star = steady[7]
    SPA[k_star] *= 50.0  # the sample where the disturbance moves every component most
    SPA[2] *= 500.0  # larger still, but in the transient: not a candidate
    b = SimpleNamespace(times=times, SPA=SPA)
    runs = worst_phase(pb, b, k_crit)
    assert len(runs) == 2
    t_star = times[k_star]
    direction = np.sign(SPA[k_star, k_crit])
    for (label, dist), sign in zip(runs, (1.0, -1.0), strict=True):
        assert f"at t = {t_star:.3g} s" in label
        tau = dist.joint_torque(np.array([t_star]))[0]
        np.testing.assert_allclose(tau, sign * direction * STRESS * np.array(amp), rtol=0, atol=1e-12)
        # a peak: the torque's rate is zero there, and it moves k_crit by the largest amount it can
        rate = (dist.joint_torque(np.array([t_star + 1e-6]))[0] - dist.joint_torque(np.array([t_star - 1e-6]))[0])
        np.testing.assert_allclose(rate / 2e-6, 0.0, atol=1e-5)
        push = SPA[k_star, k_crit] @ tau
        assert math.isclose(abs(push), STRESS * np.abs(SPA[k_star, k_crit]) @ np.array(amp), rel_tol=1e-12)
        assert np.sign(push) == sign


def test_the_worst_phase_of_a_disturbance_that_is_not_a_sinusoid_is_the_declared_one():
    pb = _phase_problem([0.5, 0.2, 0.1], [1.0, 1.0, 1.0])
    fn = lambda t: np.zeros(np.shape(t) + (3,))  # noqa: E731
    pb.disturbance = Disturbance(fn, None)
    runs = worst_phase(pb, SimpleNamespace(times=np.zeros(1), SPA=np.zeros((1, M, 3))), 0)
    assert [lab for lab, _ in runs] == ["the declared disturbance"] and runs[0][1].joint_torque is fn


def test_the_declared_features_are_stressed_by_their_rule():
    from ffsm.sim.features import Actuators, FlexibleJoints, Friction, Latency, PlantFeatures

    names = ["a", "b", "c"]
    plant = SimpleNamespace(joint_names=names, effort_limits=np.full(3, np.inf))
    f = PlantFeatures(
        joints=FlexibleJoints(stiffness={"b": 5e4}, damping=3.0, rotor_inertia=2e-5, flexible=["a", "b"]),
        friction=Friction(coulomb=[0.1, 0.2, 0.3], static=[0.2, 0.3, 0.4], viscous=0.05, smoothing=1e-2),
        latency=Latency(encoders=2e-3, base=0.0, tool=1e-3, compute=0.0),
        actuators=Actuators(bandwidth=30.0, rate_limit=None), where="plant")
    s, said = gain_check.stressed_features(f, plant, 1e-3)
    # the flexible joints' stiffness ×0.8 (a joint a table leaves out at the default 2e4), the rest as declared
    np.testing.assert_array_equal(s.joints.stiffness, [0.8 * 2e4, 0.8 * 5e4])
    assert (s.joints.damping, s.joints.rotor_inertia, s.joints.flexible) == (3.0, 2e-5, ["a", "b"])
    np.testing.assert_allclose(s.friction.coulomb, [0.12, 0.24, 0.36], rtol=1e-15)
    np.testing.assert_allclose(s.friction.static, [0.24, 0.36, 0.48], rtol=1e-15)
    np.testing.assert_allclose(s.friction.viscous, [0.06] * 3, rtol=1e-15)
    np.testing.assert_array_equal(s.friction.smoothing, [1e-2] * 3)
    np.testing.assert_array_equal(s.friction.stribeck_velocity, [0.01] * 3)
    # one sample longer where declared, none where not
    np.testing.assert_array_equal(s.latency.samples(1e-3), [3, 0, 2, 0])
    assert s.actuators.bandwidth == pytest.approx(24.0, rel=1e-15) and s.actuators.rate_limit is None
    assert said == "stiffness ×0.8, friction ×1.2, delays encoders 3, tool 2 samples, bandwidth ×0.8"
    assert f.joints.stiffness == {"b": 5e4} and f.latency.encoders == 2e-3  # the declared ones untouched
    # a delay is rounded up to whole samples of another T_s (the advice's), then one longer
    np.testing.assert_array_equal(gain_check.stressed_features(f, plant, 1.5e-3)[0].latency.samples(1.5e-3),
                                  [3, 0, 2, 0])
    assert gain_check.stressed_features(None, plant, 1e-3) == (None, "")
    assert gain_check.stressed_features(PlantFeatures(latency=Latency()), plant, 1e-3) == (None, "")


def test_every_verification_run_has_the_stressed_features(monkeypatch):
    from ffsm.sim.features import Actuators, PlantFeatures

    seen = []
    monkeypatch.setattr(gain_check, "verification_runs",
                        lambda pb, b, k: [("run A", None, None), ("run B", None, None)])

    def run_one(pb, name, gains, plant, dist, features=None):
        seen.append(features)
        return Verification("", np.full(M, 0.19), "ok", np.zeros(2))

    monkeypatch.setattr(gain_check, "run_one", run_one)
    pb = _problem()
    pb.features = PlantFeatures(actuators=Actuators(bandwidth=10.0), where="plant")
    sg = _sized()
    verify_and_raise(pb, _bounds(), sg)
    assert sg.feasible and len(seen) == 2
    assert all(f.actuators.bandwidth == pytest.approx(8.0) for f in seen)
    assert sg.plant_stress == "bandwidth ×0.8"


@pytest.mark.parametrize("kind", ["PPSMC", "PPASTDO"])
@pytest.mark.parametrize("at", [0, 1], ids=["nominal run", "verification run"])
def test_a_ctrl_c_during_the_sizing_or_the_verification_stops_it_and_stores_no_verdict(monkeypatch, tmp_path, kind,
                                                                                         at):
    """A Ctrl-C inside a sizing's own run (the nominal run, a verification run) is no verdict on the gains: it
    raises KeyboardInterrupt (the study stops) and nothing is kept on disk. A run made for the user keeps what
    it computed and says "interrupted"; a computation's run must not turn that into "the gains left the funnel"
    (which a study took for a refused value and went on, a Ctrl-C lost)."""
    from pathlib import Path

    load = importlib.import_module("ffsm.scenario.load")  # the module (ffsm.scenario.load is the function)
    from ffsm.scenario.load import build, check_start

    sim_module = importlib.import_module("ffsm.sim.simulate")  # the module (ffsm.sim.simulate is the function)
    monkeypatch.setenv("FFSM_SIZED_DIR", str(tmp_path / "sized"))
    monkeypatch.setattr(load, "_SIZED", {})  # sized afresh here, whatever this process sized before
    path = Path(__file__).resolve().parents[1] / "scenarios" / "ur5_satellite.toml"
    case = build(path.read_text(), str(path), path.parent)
    runs, chunks = [], []
    plain_simulate, plain_chunk = sim_module.simulate, sim_module.run_chunk

    def simulate(*a, **k):
        runs.append(1)
        return plain_simulate(*a, **k)

    def run_chunk(*a, **k):
        if len(runs) > at:  # the Ctrl-C lands in run number `at` (0: the nominal run)
            chunks.append(1)
            raise KeyboardInterrupt
        return plain_chunk(*a, **k)

    monkeypatch.setattr(sim_module, "simulate", simulate)
    monkeypatch.setattr(sim_module, "run_chunk", run_chunk)
    with pytest.raises(KeyboardInterrupt):
        check_start(case, [kind])
    assert chunks and len(runs) == at + 1  # it landed in that run, and no run followed it
    stored = tmp_path / "sized"
    assert not stored.exists() or not any(p.is_file() for p in stored.rglob("*"))

