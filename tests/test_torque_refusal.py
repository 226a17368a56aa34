"""Auto gains under the actuators' torque limits (THEORY §10e): a controller whose verification runs leave the
funnel with the delivered torque saturated, and keep it with the limits lifted, is refused with the torque it
would need per joint (the peak |τ| of that very run with the limits lifted, beside each joint's limit) and the
edits of the scenario that, sized and verified again under the same limits, are accepted.

The case: P2's uncertain scenario (THEORY §13) with auto PP-SMC, a 2 s horizon and its actuators limited to
100 N m: the auto gains ask more than a hundred times that in the first samples (the transient from e(0)), and the
saturated runs overshoot the tight side of the funnel.
"""

from __future__ import annotations

import contextlib
import importlib
import math
import re
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import ffsm
import ffsm.sim.gain_check as gain_check
from ffsm.cli import app
from ffsm.scenario.load import build

SCEN = Path(__file__).parents[1] / "scenarios"
KIND = "PPSMC"
LIMIT = 100.0


def p2_limited(edit=lambda text: text, tau_max=LIMIT, kind=KIND) -> str:
    """P2's uncertain case with one auto controller (PP-SMC), a 2 s horizon and [plant.actuators] tau_max;
    ``edit``: the advice followed on the text."""
    text = (SCEN / "p2_uncertain.toml").read_text().replace("horizon = 20.0", "horizon = 2.0")
    text = text[:text.index("[controllers.PPSMC]")] + f'[controllers.{kind}]\ngains = "auto"\n\n' + \
        text[text.index("[timing]"):]
    return edit(text) + f"\n[plant.actuators]\ntau_max = {tau_max}\n"


@pytest.fixture(autouse=True)
def _in_order(monkeypatch):
    """The verification runs in this process, one after the other, so that a spy on them sees every one
    (tests/test_verify_parallel.py compares that with the runs on every core)."""
    monkeypatch.setenv("FFSM_VERIFY_WORKERS", "1")


@pytest.fixture(scope="module")
def refused(tmp_path_factory):
    """The refused sizing, every verification run it made (the arguments and the result) and its progress lines:
    sized here, in this process, run after run (not read from what another test sized)."""
    load = importlib.import_module("ffsm.scenario.load")  # the module (ffsm.scenario.load is the function)

    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("FFSM_VERIFY_WORKERS", "1")
        mp.setenv("FFSM_SIZED_DIR", str(tmp_path_factory.mktemp("sized")))
        mp.setattr(load, "_SIZED", {})
        return _refused()


def _refused():
    calls, lines = [], []
    real = gain_check.run_one

    def spy(pb, name, gains, plant, disturbance, features=None):
        v = real(pb, name, gains, plant, disturbance, features)
        calls.append((pb, name, {k: np.copy(x) if np.ndim(x) else x for k, x in gains.items()}, plant, disturbance,
                      features, v))
        return v

    gain_check.run_one = spy
    try:
        case = build(p2_limited(), "p2_limited.toml", SCEN)
        case.progress = lines.append
        sg = case.sized(KIND)
    finally:
        gain_check.run_one = real
    return case, sg, calls, lines


def test_the_refusal_names_the_torque_the_run_would_need(refused):
    case, sg, calls, _ = refused
    assert not sg.feasible and sg.torque is not None
    t = sg.torque
    np.testing.assert_array_equal(t.limits, [LIMIT, LIMIT])
    # the run that failed under the limits, and the same run with them lifted: the first call whose features have
    # no saturation left (P2 states nothing else, so none), right after the saturated one
    k = next(i for i, c in enumerate(calls) if c[5] is None)
    (pb, name, gains, plant, dist, feats, v), lifted = calls[k - 1], calls[k]
    assert feats is not None and np.array_equal(gain_check.torque_limits(feats, plant), [LIMIT, LIMIT])
    assert v.saturated > 0 and float(v.margin.min()) < 0.25 * 0.2 and float(v.margin.min()) == t.margin
    assert lifted[3] is plant and lifted[4] is dist and all(np.array_equal(lifted[2][g], gains[g]) for g in gains)
    # the needed torque is that run's peak |τ| with the limits lifted, simulated here again from what it was given
    ctrl = getattr(ffsm, name)(pb.nominal, pb.task, pb.funnel, tau_max=pb.tau_max, **gains)
    ds = ffsm.simulate(plant, ctrl, pb.trajectory_of(plant), horizon=pb.horizon, Ts=pb.Ts, theta0=pb.theta0,
                       disturbance=dist, **pb.initial)
    assert ds.attrs["status"] == "ok"
    np.testing.assert_array_equal(t.needed, np.abs(ds.tau.values).max(axis=0))
    assert t.margin_lifted == pytest.approx(float(np.nanmin(ds.margin.values)), abs=1e-12)
    assert t.margin_lifted >= 0.25 * 0.2 and np.all(t.needed > t.limits)
    # THEORY §10e: the transient asks it, more than a hundred times the limit within the first tenth of a second
    assert t.needed[0] > 100 * LIMIT and ds.time.values[np.argmax(np.abs(ds.tau.values[:, 0]))] < 0.1
    # and the line says it: the needed peak per joint beside each joint's limit
    line = case._refusal(KIND, sg)
    assert "\n" not in line and "not kept within the actuators' torque limits" in line
    assert f"peak |τ| per joint [{t.needed[0]:.3g}, {t.needed[1]:.3g}] N·m against the limits [100, 100] N·m" in line
    assert "(over on joint1, joint2)" in line and f"'{t.label}'" in line
    # the run is of the final gains, those reported (raised where the margin was thin, THEORY §10c step 4)
    assert all(np.array_equal(np.broadcast_to(sg.gains[g], np.shape(gains[g])), gains[g]) for g in gains)


def _advised(sg, pattern: str) -> re.Match:
    said = [a for a in sg.torque_advice if re.match(pattern, a)]
    assert len(said) == 1, sg.torque_advice
    return re.match(pattern, said[0])


def test_the_advised_value_is_the_last_one_the_search_accepted(refused):
    """funnel.l: the factors ½, ¼, … then bisections; the value printed is the one the last accepted candidate
    had, and every candidate the search tried closer to the declared l was refused (checked here by sizing it)."""
    _, sg, _, lines = refused
    advised = float(_advised(sg, r"funnel\.l = ([0-9.]+) \(declared 1\) keeps it$").group(1))
    tried = [float(x) for x in re.findall(r"with funnel\.l = ([0-9.]+) \(declared 1\)", "\n".join(lines))]
    assert tried[0] == 0.5 and advised in tried and 0.0 < advised < 1.0
    closer = [x for x in tried if x > advised]
    assert closer and max(closer) == 0.5
    assert {x: _accepted(x) for x in (advised, min(closer))} == {advised: True, min(closer): False}


@contextlib.contextmanager
def _no_advice(skip=("search_advice", "feature_advice", "torque_advice")):
    """Sizings within search none of the advice ``skip`` names (their verdict alone, or the rest)."""
    saved = {k: getattr(gain_check, k) for k in skip}
    for k in saved:
        setattr(gain_check, k, lambda *a, **kw: None)
    try:
        yield
    finally:
        for k, f in saved.items():
            setattr(gain_check, k, f)


def _accepted(l_rate: float) -> bool:
    """Whether the scenario with funnel.l = l_rate is accepted (sized and verified; no advice searched for)."""
    case = build(p2_limited(lambda t: t.replace("l = 1.0", f"l = {l_rate!r}")), "p2_l.toml", SCEN)
    with _no_advice():
        return case.sized(KIND).feasible


@pytest.mark.parametrize("what", ["initial_error", "l"])
def test_the_advice_followed_is_accepted_and_keeps_the_funnel_within_the_limits(refused, what, tmp_path):
    _, sg, _, _ = refused
    if what == "l":
        x = _advised(sg, r"funnel\.l = ([0-9.]+) \(declared 1\) keeps it$").group(1)
        text = p2_limited(lambda t: t.replace("l = 1.0", f"l = {x}"))
    else:
        x = _advised(sg, r"trajectory\.initial_error = (\[[-0-9., ]+\]) \(×[0-9.]+ of the declared\) keeps it$")
        text = p2_limited(lambda t: t.replace("initial_error = [-0.05, 0.05]", f"initial_error = {x.group(1)}"))
    path = tmp_path / "followed.toml"
    path.write_text(text)
    r = CliRunner().invoke(app, ["check", str(path)])
    assert r.exit_code == 0 and r.output.rstrip().endswith("ok"), r.output
    assert "the delivered torque sat at the actuators' limits" in r.output  # kept under the limits, saturated
    case = build(text, str(path), SCEN)
    ds = ffsm.simulate(case.plant, case.controller(KIND), case.trajectory, **{**case.sim_kwargs, "log_every": 1})
    assert ds.attrs["status"] == "ok" and float(np.nanmin(ds.margin.values)) > 0.0
    delivered = np.abs(ds.tau_delivered.values)
    assert delivered.max() <= LIMIT and np.any(delivered == LIMIT)  # within the limits, which bind


def test_check_prints_the_torque_refusal_in_one_line(refused, tmp_path):
    path = tmp_path / "p2_limited.toml"
    path.write_text(p2_limited())
    r = CliRunner().invoke(app, ["check", str(path)])
    assert r.exit_code == 2, r.output
    err = [ln for ln in r.output.splitlines() if ln.startswith("ffsm: error:")]
    assert len(err) == 1 and "controllers.PPSMC.gains: auto: PPSMC: the funnel is not kept within the actuators' " \
        "torque limits" in err[0] and "keeps it" in err[0]


def test_a_limit_the_runs_never_reach_changes_no_verdict():
    """Limits far above what the runs ask: accepted, no torque refusal, no saturation note."""
    sg = build(p2_limited(tau_max=1e5), "p2_wide.toml", SCEN).sized(KIND)
    assert sg.feasible and sg.torque is None
    assert all(v.saturated == 0 for v in sg.verification)
    assert not any("sat at the actuators' limits" in n for n in sg.notes)


def test_a_urdf_arm_with_a_fast_funnel_is_refused_at_its_urdf_limits():
    """scenarios/ur5_satellite.toml with funnel l = 6 (a 4 s horizon): auto PP-SMC's verification runs saturate at
    the UR5's URDF effort limits (the default) and leave δ/4; with the limits lifted the same run keeps it, asking
    more than the limit on every joint."""
    text = (SCEN / "ur5_satellite.toml").read_text()
    text = text.replace("\nl = 1.0", "\nl = 6.0").replace("horizon = 8.0", "horizon = 4.0")
    case = build(text, str(SCEN / "ur5_fast_funnel.toml"), SCEN)
    with _no_advice():
        sg = case.sized(KIND)
    assert not sg.feasible and sg.torque is not None
    np.testing.assert_array_equal(sg.torque.limits, [150, 150, 150, 28, 28, 28])  # the URDF's, by default
    assert np.all(sg.torque.needed > sg.torque.limits) and sg.torque.margin < 0.05 <= sg.torque.margin_lifted
    assert "the funnel is not kept within the actuators' torque limits" in case._refusal(KIND, sg)


def test_an_observer_told_the_limits_does_not_wind_up_and_the_advice_says_so(tmp_path):
    """P2 with auto PP-ASTDO at 1000 N m: refused at the limits (its observer estimates the torque the motors do
    not give as a disturbance and feeds it back); told the limits (its own tau_max at the plant's, THEORY §10e) it
    is accepted, which the refusal says, and followed, the run keeps the funnel within the limits."""
    kind, limit = "PPASTDO", 1000.0
    with _no_advice(("search_advice", "feature_advice", "_first_accepted")):  # the told line alone is searched
        sg = build(p2_limited(tau_max=limit, kind=kind), "p2_astdo.toml", SCEN).sized(kind)
    assert not sg.feasible and sg.torque is not None and np.all(sg.torque.needed[:1] > limit)
    said = "controllers.PPASTDO.tau_max = 1000 (the controller told the limits: it predicts with the torque the " \
        "motors give) keeps it"
    assert said in sg.torque_advice
    text = p2_limited(lambda t: t.replace('gains = "auto"\n', 'gains = "auto"\ntau_max = 1000\n', 1),
                      tau_max=limit, kind=kind)
    path = tmp_path / "told.toml"
    path.write_text(text)
    r = CliRunner().invoke(app, ["check", str(path)])
    assert r.exit_code == 0 and r.output.rstrip().endswith("ok"), r.output
    case = build(text, str(path), SCEN)
    ds = ffsm.simulate(case.plant, case.controller(kind), case.trajectory, **{**case.sim_kwargs, "log_every": 1})
    assert ds.attrs["status"] == "ok" and float(np.nanmin(ds.margin.values)) > 0.0
    delivered = np.abs(ds.tau_delivered.values)
    assert delivered.max() <= limit and np.any(delivered == limit)


@pytest.mark.parametrize("stress", ["torque limits as declared", "bandwidth ×0.8, torque limits as declared"])
def test_the_refusal_line_by_hand(stress):
    """SizedGains.why for a torque refusal: the needed peaks beside the limits (none where a joint states none),
    the joints over, the advice, and the other stressed features where there are some."""
    from ffsm.sim.sizing import SizedGains, TorqueShortfall, Verification

    t = TorqueShortfall("corner A", ["a", "b", "c"], np.array([10.0, np.inf, 5.0]), np.array([12.5, 300.0, 4.0]),
                        -0.01, 0.19)
    sg = SizedGains("PPSMC", {}, np.array([3.0]), np.array([1.0]), feasible=False, torque=t, plant_stress=stress,
                    verification=[Verification("corner A", np.array([-0.01]), "funnel_violation")],
                    margin_required=np.array([0.05]), torque_advice=["funnel.l = 0.5 (declared 1) keeps it"],
                    feature_advice=["SuperTwisting keeps it (auto gains, smallest margin 0.1 on its verification "
                                    "runs)"])
    line = sg.why(1e-3, [0.005])
    assert line.startswith("PPSMC: the funnel is not kept within the actuators' torque limits")
    assert ("on the declared plant (its features stressed: bandwidth ×0.8, torque limits as declared)" in line) == \
        stress.startswith("bandwidth")
    assert ("on the stressed run 'corner A' the delivered torque saturated and the funnel margin fell to -0.01; with "
            "the limits lifted the same run keeps it (margin 0.19) with peak |τ| per joint [12.5, 300, 4] N·m against "
            "the limits [10, none, 5] N·m (over on a)): funnel.l = 0.5 (declared 1) keeps it; SuperTwisting keeps "
            "it") in line
    assert line.endswith("no T_s found that keeps it (searched down to a tenth of this one); no rho_inf below rho0 "
                         "keeps it at this T_s (now 0.005)")


def test_a_stored_torque_refusal_reads_back_the_same(refused):
    """The sizing kept on disk (a second check answers from it) keeps the torque refusal and its advice."""
    from ffsm.scenario import sized_store

    case, sg, _, _ = refused
    back = sized_store._from_json(sized_store._to_json(sg))
    assert back.torque is not None and back.torque.label == sg.torque.label
    np.testing.assert_array_equal(back.torque.needed, sg.torque.needed)
    np.testing.assert_array_equal(back.torque.limits, sg.torque.limits)
    assert back.torque_advice == sg.torque_advice and [v.saturated for v in back.verification] == \
        [v.saturated for v in sg.verification]
    assert back.why(0.001, case.funnel.rho_inf) == sg.why(0.001, case.funnel.rho_inf)


def test_a_longer_or_smaller_motion_the_refusal_names_is_accepted_and_keeps_the_funnel(tmp_path):
    """P2's circle at 2 rad/s from e(0) = (−0.005, 0.005) m at 20 N m: refused at the limits; the circle's omega and
    radius the refusal names (a longer period, a smaller motion), each written into the scenario, are accepted and
    the run keeps the funnel with the delivered torque within the limits."""
    limit = 20.0

    def fast(t):
        return t.replace("omega = 0.5 ", "omega = 2.0 ").replace("initial_error = [-0.05, 0.05]",
                                                                 "initial_error = [-0.005, 0.005]")

    with _no_advice(("search_advice", "feature_advice")):
        sg = build(p2_limited(fast, tau_max=limit), "p2_fast.toml", SCEN).sized(KIND)
    assert not sg.feasible and sg.torque is not None
    omega = _advised(sg, r"trajectory\.omega = ([0-9.]+) rad/s \(declared 2: a period ([0-9.]+)× as long\) keeps it$")
    period = 2.0 / float(omega.group(1))  # printed to three digits
    assert 0.0 < float(omega.group(1)) < 2.0 and abs(float(omega.group(2)) - period) <= 0.5 * 10 ** (
        math.floor(math.log10(period)) - 2)
    radius = _advised(sg, r"trajectory\.radius = ([0-9.]+) m \(declared 0\.2\) keeps it$").group(1)
    for edit in (lambda t: fast(t).replace("omega = 2.0 ", f"omega = {omega.group(1)} "),
                 lambda t: fast(t).replace("radius = 0.2", f"radius = {radius}")):
        text = p2_limited(edit, tau_max=limit)
        path = tmp_path / "followed.toml"
        path.write_text(text)
        r = CliRunner().invoke(app, ["check", str(path)])
        assert r.exit_code == 0 and r.output.rstrip().endswith("ok"), r.output
        case = build(text, str(path), SCEN)
        ds = ffsm.simulate(case.plant, case.controller(KIND), case.trajectory, **{**case.sim_kwargs, "log_every": 1})
        assert ds.attrs["status"] == "ok" and float(np.nanmin(ds.margin.values)) > 0.0
        assert np.abs(ds.tau_delivered.values).max() <= limit


def test_a_point_to_points_motion_edits_are_the_scenario_edited_as_they_say():
    """Case._motion_edit on the UR5's point-to-point: what each edit says is what its trajectory and horizon are —
    the scenario text edited as written gives the same desired motion at every sampled time."""
    from ffsm.scenario.load import build_trajectory

    text = (SCEN / "ur5_satellite.toml").read_text()
    case = build(text, str(SCEN / "ur5.toml"), SCEN)
    times = np.linspace(0.0, 13.0, 27)
    for what, k, said, edit, horizon in (
            ("longer", 2.0, "trajectory.duration = 10 s with timing.horizon = 13 s (declared 5 and 8: the motion "
                            "slower, the time after it kept)", {"duration = 5.0": "duration = 10.0"}, 13.0),
            ("smaller", 0.5, "trajectory.displacement = [0.05, 0.04, -0.03] m and trajectory.rotation = [0.15, -0.1, "
                             "0.125] rad (×0.5 of the declared)",
             {"displacement = [0.10, 0.08, -0.06]": "displacement = [0.05, 0.04, -0.03]",
              "rotation = [0.3, -0.2, 0.25]": "rotation = [0.15, -0.1, 0.125]"}, 8.0),
            ("initial_error", 0.25, "trajectory.initial_error = [0.005, -0.00375, 0.0025, 0.01, -0.0125, 0.0075] "
                                    "(×0.25 of the declared)",
             {"initial_error = [0.02, -0.015, 0.01, 0.04, -0.05, 0.03]":
              "initial_error = [0.005, -0.00375, 0.0025, 0.01, -0.0125, 0.0075]"}, 8.0)):
        changes, line = case._motion_edit(what, k)
        assert line == said and changes["horizon"] == horizon
        edited = text
        for a, b in edit.items():
            assert a in edited
            edited = edited.replace(a, b)
        other = build(edited, str(SCEN / "ur5.toml"), SCEN)
        want = build_trajectory(other.scenario, case.nominal, case.task, "x").sample_many(times)
        got = changes["trajectory_for"](case.nominal).sample_many(times)
        for a, b in zip(got, want, strict=True):
            np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(changes["trajectory"].sample_many(times)[0], want[0])


def test_explicit_gains_refused_at_the_limits_say_the_torque_too(tmp_path):
    """P2's explicit PP-ASTDO gains (kept by the verification runs without limits) at 2 N m: `ffsm check` refuses them,
    and its line names the torque the run would need beside the limits."""
    text = (SCEN / "p2_uncertain.toml").read_text().replace("horizon = 20.0", "horizon = 2.0")
    text = text[:text.index("[controllers.PPSMC]")] + text[text.index("[controllers.PPASTDO]"):
                                                           text.index("[controllers.GJMComputedTorque]")] + \
        text[text.index("[timing]"):]
    path = tmp_path / "p2_given.toml"
    path.write_text(text)
    assert CliRunner().invoke(app, ["check", str(path)]).exit_code == 0  # unlimited: kept
    path.write_text(text + "\n[plant.actuators]\ntau_max = 2.0\n")
    r = CliRunner().invoke(app, ["check", str(path)])
    assert r.exit_code == 2, r.output
    err = [ln for ln in r.output.splitlines() if ln.startswith("ffsm: error:")]
    assert len(err) == 1 and "controllers.PPASTDO.gains: the gains given fail the verification runs" in err[0]
    sg = build(path.read_text(), str(path), SCEN).verified("PPASTDO")
    assert sg.torque is not None
    assert f"; the funnel is not kept within the actuators' torque limits ({sg.torque.text()})" in err[0]
    assert "against the limits [2, 2] N·m" in err[0]
