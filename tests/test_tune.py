"""ffsm tune (docs/tuning.md): a small search on P2 that meets its constraint, the verification set disjoint
from the training draws, the pasted gains giving the verified numbers, a resumed study equal to an
uninterrupted one, the constraint as a constraint, and bad input in one line."""

from __future__ import annotations

import json
import re
import tomllib
from pathlib import Path

import numpy as np
import optuna
import pandas as pd
import pytest
from typer.testing import CliRunner

from ffsm._status import PROGRESS
from ffsm.cli import app
from ffsm.scenario import load
from ffsm.sweep import sample_case
from ffsm.sweep.plan import plan_of
from ffsm.tune import TUNED, scaled_gains, tune
from ffsm.tune.search import _seed_of

ROOT = Path(__file__).parents[1]
SCEN = ROOT / "scenarios"
P2 = SCEN / "p2_sweep.toml"
SMALL = dict(trials=3, samples=3, verify_samples=5, horizon=3.0, workers=1)


def _history(out: Path):
    s = json.loads((out / "tune.json").read_text())
    return [(h["number"], h["factors"], h["values"], h["kept"]) for h in s["history"]]


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    out = tmp_path_factory.mktemp("tune") / "ppsmc"
    return tune(P2, out, "PPSMC", **SMALL), out


def test_a_small_tune_meets_its_constraint_and_is_verified_on_fresh_draws(small):
    r, out = small
    assert r.trials == 3 and r.feasible >= 1 and r.best is not None and r.best.kept == 3
    assert r.tuned.samples == 5 and r.auto.samples == 5
    assert r.best.values["margin"] == max(h["values"][0] for h in r.history if h["feasible"])
    # every training trial ran the same 3 draws; the verification ran 5 others, with another seed
    trials = sorted((out / "trials").glob("*/sweep/sweep.parquet"))
    assert len(trials) == 3
    seeds_train = set()
    for p in trials:
        t = pd.read_parquet(p)
        assert sorted(t["sample"]) == [0, 1, 2]
        seeds_train |= set(t["seed"])
    assert len(seeds_train) == 3  # the same draws for every trial
    ver = pd.read_parquet(r.tuned.folder / "sweep.parquet")
    assert r.tuned.folder.parent == out / "verify" / "tuned"  # the winner's own folder
    auto = pd.read_parquet(out / "verify" / "auto" / "sweep.parquet")
    assert list(ver["seed"]) == list(auto["seed"]) and len(ver) == 5  # tuned and auto on the same draws
    assert not seeds_train & set(ver["seed"])
    assert r.verify_seed != r.train_seed
    assert r.tuned.kept == int((ver["status"] == "ok").sum())
    assert r.tuned.worst_margin == pytest.approx(float(ver["funnel_margin"].min()), rel=1e-12)


def test_the_written_gains_are_the_winners_and_rerun_to_the_verified_numbers(small):
    """gains.toml pasted into the scenario gives, on a verification sample, the margin the table stored."""
    r, out = small
    table = tomllib.loads((out / "gains.toml").read_text())["controllers"]["PPSMC"]["gains"]
    best = next(h for h in r.history if h["feasible"] and h["values"][0] == r.best.values["margin"])
    case = load(P2)
    expect = scaled_gains(dict(case.scenario.controllers["PPSMC"].explicit_gains), "PPSMC", best["factors"])
    assert table == pytest.approx(expect, rel=1e-12)
    for g, f in best["factors"].items():  # each factor inside the default box, the tied φ moved with η
        assert 0.25 <= f <= 4.0 and g in TUNED["PPSMC"]
    vcase = load(out / "verify" / "tuned.toml")
    assert vcase.scenario.controllers["PPSMC"].explicit_gains == pytest.approx(table)
    ver = pd.read_parquet(r.tuned.folder / "sweep.parquet")
    k = int(ver["sample"].iloc[int(ver["funnel_margin"].values.argmin())])
    from ffsm.study import simulate_case

    ds = simulate_case(sample_case(vcase, plan_of(vcase, r.verify_seed), k), "PPSMC", horizon=3.0)
    assert float(ds.margin.min()) == pytest.approx(float(ver["funnel_margin"].min()), rel=1e-9, abs=1e-12)
    page = (out / "report.html").read_text()
    assert "Verification on fresh draws" in page and f"--sweep-sample {k}" in page and "<img" in page


def test_a_resumed_study_is_the_uninterrupted_one(small, tmp_path):
    r, out = small
    resumed = tmp_path / "resumed"
    tune(P2, resumed, "PPSMC", **{**SMALL, "trials": 1})
    # a trial cut off mid-way: proposed as the module proposes trial 1, never told
    study = optuna.load_study(study_name="ffsm-tune", storage=f"sqlite:///{resumed / 'tune.db'}",
                              sampler=optuna.samplers.TPESampler(seed=_seed_of(r.train_seed, 1), n_startup_trials=2))
    study.ask({g: optuna.distributions.FloatDistribution(0.25, 4.0, log=True) for g in TUNED["PPSMC"]})
    tune(P2, resumed, "PPSMC", **SMALL)
    a, b = _history(out), _history(resumed)
    assert [x[1:] for x in a] == [x[1:] for x in b]  # the same factors, values and counts, in order
    states = [t.state for t in optuna.load_study(study_name="ffsm-tune",
                                                 storage=f"sqlite:///{resumed / 'tune.db'}").trials]
    assert states.count(optuna.trial.TrialState.FAIL) == 1  # the cut-off trial, rerun from its factors


def test_more_trials_resume_the_study_and_verify_its_new_winner(small, tmp_path):
    """A finished study rerun with a larger --trials runs only the new trials and verifies whichever trial wins
    now (its own verification folder), writing gains.toml and tune.json for it (docs/tuning.md)."""
    import shutil

    r, out = small
    more = tmp_path / "more"
    shutil.copytree(out, more)
    r2 = tune(P2, more, "PPSMC", **{**SMALL, "trials": 5})
    assert r2.trials == 5 and _history(more)[:3] == _history(out)
    best = max((h for h in r2.history if h["feasible"]), key=lambda h: h["values"][0])
    table = tomllib.loads((more / "gains.toml").read_text())["controllers"]["PPSMC"]["gains"]
    expect = scaled_gains(dict(load(P2).scenario.controllers["PPSMC"].explicit_gains), "PPSMC", best["factors"])
    assert table == pytest.approx(expect, rel=1e-12)
    assert load(more / "verify" / "tuned.toml").scenario.controllers["PPSMC"].explicit_gains == pytest.approx(table)
    ver = pd.read_parquet(r2.tuned.folder / "sweep.parquet")
    assert r2.tuned.worst_margin == pytest.approx(float(ver["funnel_margin"].min()), rel=1e-12)


def test_torque_objectives_are_over_the_kept_runs(monkeypatch, tmp_path):
    """TV and energy over the runs that kept the funnel (a run cut at its violation says nothing of the torque);
    the margin over every run."""
    from types import SimpleNamespace

    from ffsm.tune import search as ts

    table = pd.DataFrame({"controller": ["PPSMC"] * 3, "status": ["ok", "funnel_violation", "ok"],
                          "funnel_margin": [0.1, -0.02, 0.05], "total_variation": [70.0, 1666.0, 75.0],
                          "control_energy": [3.0, 99.0, 4.0], "sample": [0, 1, 2], "seed": [5, 6, 7]})
    monkeypatch.setattr(ts, "run_sweep", lambda *a, **k: SimpleNamespace(interrupted=False, table=table))
    ev = ts._evaluate(tmp_path / "s.toml", tmp_path, 3, "PPSMC", 0, ("margin", "tv", "energy"), workers=1,
                      scheduler=None, horizon=None, progress=False, gains={})
    assert ev.values == {"margin": -0.02, "tv": 75.0, "energy": 4.0}
    assert ev.kept == 2 and ev.worst_sample == 1


def test_the_constraint_is_not_traded_away(tmp_path):
    """Every gain boxed a thousand times below its value: every trial leaves the funnel, so no gains are
    claimed (exit 1), whatever the objective says."""
    text = P2.read_text(encoding="utf-8") + ("\n[tune]\nbox = { lam = [0.001, 0.002], K = [0.001, 0.002], "
                                             "eta = [0.001, 0.002] }\n")
    f = tmp_path / "p2_low_eta.toml"
    f.write_text(text, encoding="utf-8")
    res = CliRunner().invoke(app, ["tune", str(f), "-c", "PPSMC", "--trials", "2", "-n", "2", "--verify-samples", "2",
                                   "--horizon", "3", "-j", "1", "-o", str(tmp_path / "o"), "--no-progress"])
    assert res.exit_code == 1, res.output
    assert "0 kept the funnel" in res.stdout and "no tuned gains" in res.stderr
    assert not (tmp_path / "o" / "gains.toml").exists()
    s = json.loads((tmp_path / "o" / "tune.json").read_text())
    assert s["tuned_verification"] is None and all(not h["feasible"] for h in s["history"])
    assert all(0.001 <= h["factors"]["eta"] <= 0.002 for h in s["history"])


@pytest.mark.parametrize("args, extra, match", [
    (["--objective", "speed"], "", r"--objective speed: expected one of margin, tv, energy"),
    (["--trials", "0"], "", r"--trials 0: expected an integer ≥ 1"),
    (["-c", "PPSMC", "--objective", "margin", "--objective", "tv", "--objective", "energy"], "",
     r"--objective given 3 times"),
    ([], "\n[tune]\nbox = { zeta = [0.5, 2.0] }\n", r"tune\.box\.zeta: not a gain ffsm tune searches for PPSMC"),
    ([], "\n[tune]\nbox = { K = [2.0, 0.5] }\n", r"tune.*box\.K = \[2\.0, 0\.5\]: expected 0 < low < high"),
])
def test_bad_tune_input_is_one_line(tmp_path, args, extra, match):
    f = tmp_path / "p2.toml"
    f.write_text(P2.read_text(encoding="utf-8") + extra, encoding="utf-8")
    base = ["tune", str(f), "-c", "PPSMC", "--trials", "2", "-n", "2", "-o", str(tmp_path / "o"), "--no-progress"]
    res = CliRunner().invoke(app, base + args)
    assert res.exit_code == 2, res.output
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and re.search(match, lines[0]), res.output


def test_tune_needs_draws_and_refuses_a_folder_of_another_study(tmp_path):
    runner = CliRunner()
    res = runner.invoke(app, ["tune", str(SCEN / "p2_uncertain.toml"), "-c", "PPSMC", "--trials", "1", "-n", "1",
                              "-o", str(tmp_path / "a"), "--no-progress"])
    assert res.exit_code == 2 and "nothing to draw" in res.output and len(res.output.strip().splitlines()) == 1
    out = tmp_path / "b"
    tune(P2, out, "PPSMC", **{**SMALL, "trials": 1, "verify_samples": 1})
    with pytest.raises(Exception, match=r"holds a tuning study with other settings \(samples differ\)"):
        tune(P2, out, "PPSMC", **{**SMALL, "trials": 1, "samples": 2, "verify_samples": 1})
    assert np.isfinite(json.loads((out / "tune.json").read_text())["auto_verification"]["worst_margin"])


def test_min_margin_auto_asks_every_feasible_trial_for_the_auto_gains_margin(tmp_path):
    """--min-margin auto: the auto gains run on the training draws first; a trial is feasible only with a worst
    margin at least theirs (so a torque objective is bought with no margin)."""
    out = tmp_path / "mm"
    r = tune(P2, out, "PPSMC", **{**SMALL, "trials": 3}, objectives=("tv",), min_margin="auto")
    auto_train = float(pd.read_parquet(out / "trials" / "auto" / "sweep" / "sweep.parquet")["funnel_margin"].min())
    assert r.min_margin == pytest.approx(auto_train, rel=1e-12) and auto_train > 0
    for h in r.history:
        assert h["feasible"] == (h["kept"] == 3 and h["worst_margin"] >= auto_train)


def test_the_torque_per_joint_is_over_the_kept_runs(monkeypatch, tmp_path):
    """An evaluation's peak |τ| and RMS τ per joint: the largest of each joint's over the runs that kept the funnel
    (a run cut at its violation, with the largest torque here, is left out), a joint with no value none."""
    from types import SimpleNamespace

    from ffsm.tune import search as ts

    table = pd.DataFrame({"controller": ["PPSMC"] * 3, "status": ["ok", "funnel_violation", "ok"],
                          "funnel_margin": [0.1, -0.02, 0.05], "total_variation": [70.0, 1666.0, 75.0],
                          "control_energy": [3.0, 99.0, 4.0], "sample": [0, 1, 2], "seed": [5, 6, 7],
                          "torque_peak": ["[10.0, 2.0, null]", "[900.0, 900.0, 900.0]", "[4.0, 3.0, null]"],
                          "torque_rms": ["[1.0, 0.5, null]", "[90.0, 90.0, 90.0]", "[2.0, 0.25, null]"]})
    monkeypatch.setattr(ts, "run_sweep", lambda *a, **k: SimpleNamespace(interrupted=False, table=table))
    ev = ts._evaluate(tmp_path / "s.toml", tmp_path, 3, "PPSMC", 0, ("margin", "tv", "energy"), workers=1,
                      scheduler=None, horizon=None, progress=False, gains={})
    assert ev.torque == {"torque_peak": [10.0, 3.0, None], "torque_rms": [2.0, 0.5, None]}
    none_kept = table.assign(status="funnel_violation")
    monkeypatch.setattr(ts, "run_sweep", lambda *a, **k: SimpleNamespace(interrupted=False, table=none_kept))
    ev = ts._evaluate(tmp_path / "s.toml", tmp_path, 3, "PPSMC", 0, ("margin",), workers=1, scheduler=None,
                      horizon=None, progress=False, gains={})
    assert ev.torque == {"torque_peak": None, "torque_rms": None}


def test_a_tune_on_a_urdf_arm_runs_and_reports_within_its_actuators_limits(tmp_path):
    """The xArm 7 sweep (PP-ASTDO on auto): every trial and verification file keeps the plant's saturation at the
    URDF's effort limits (the torque the plant receives is the clipped command), and the winner's report — tune.json,
    the printed lines, the page — sets each joint's peak |τ| (the largest over the kept runs of the verification
    sweep's per-joint lists), RMS τ, TV and energy beside the auto gains' on the same draws and the joint's limit."""
    from ffsm.sim.features import saturation_limits

    xarm = SCEN / "xarm7_sweep.toml"
    out = tmp_path / "xarm"
    res = CliRunner().invoke(app, ["tune", str(xarm), "-c", "PPASTDO", "--trials", "1", "-n", "1",
                                   "--verify-samples", "2", "--horizon", "0.3", "-j", "1", "-o", str(out)])
    assert res.exit_code in (0, 1), res.output
    s = json.loads((out / "tune.json").read_text())
    efforts = [50.0, 50.0, 30.0, 30.0, 30.0, 20.0, 20.0]  # the xArm 7's URDF (tests/test_actuator_limits.py)
    assert s["tau_limits"] == efforts and len(s["joints"]) == 7
    files = [*(out / "trials").glob("*/scenario.toml"), out / "auto.toml", *(out / "verify").glob("tuned.toml")]
    assert len(files) >= 2
    for f in files:
        c = load(f)
        feats = c.sim_kwargs["features"]
        assert saturation_limits(feats.actuators, c.plant, feats.where).tolist() == efforts, f
    for key, label in (("tuned_verification", "tuned"), ("auto_verification", "auto")):
        ev = s[key]
        if ev is None:
            continue
        rows = pd.read_parquet(Path(ev["folder"]) / "sweep.parquet")
        kept = rows[rows["status"] == "ok"]
        if len(kept):
            peaks = np.array([json.loads(x) for x in kept["torque_peak"]])
            rms = np.array([json.loads(x) for x in kept["torque_rms"]])
            assert ev["torque_peak"] == peaks.max(axis=0).tolist() and ev["torque_rms"] == rms.max(axis=0).tolist()
            assert ev["values"]["tv"] == float(kept["total_variation"].max())
        line = next(x for x in res.stdout.splitlines() if x.strip().startswith(label))
        nxt = res.stdout.splitlines()[res.stdout.splitlines().index(line) + 1]
        assert "largest tv " in line and "energy " in line
        if len(kept):
            assert nxt.strip().startswith("peak |τ| per joint [N m] (limit): ") and "(50)" in nxt and "(20)" in nxt
    page = (out / "report.html").read_text()
    assert "the plant delivers the command clipped there" in page and "auto peak / limit" in page
    torque = page[page.index("the plant delivers the command clipped there"):]
    assert all(f">{j}<" in torque for j in s["joints"])


def test_a_baseline_auto_refuses_is_labelled_as_such(tmp_path):
    """Where auto sizing refuses the controller (PP-SMC on P2 at 4 ms with a funnel too tight for it), the auto
    gains beside the winner are its clipped gains, which gains = "auto" would not run: tune.json, the printed
    lines and the page say so in those words."""
    from ffsm.tune.page import AUTO_REFUSED

    text = P2.read_text(encoding="utf-8")
    for a, b in (("rho_inf = 0.005", "rho_inf = 0.0005"), ("Ts = 0.001", "Ts = 0.004"),
                 ("gains = { lam = 30.0, K = 30.0, eta = 600.0 }", 'gains = "auto"')):
        assert a in text
        text = text.replace(a, b)
    f = tmp_path / "p2_tight.toml"
    f.write_text(text, encoding="utf-8")
    out = tmp_path / "o"
    res = CliRunner().invoke(app, ["tune", str(f), "-c", "PPSMC", "--trials", "1", "-n", "1", "--verify-samples", "1",
                                   "--horizon", "0.3", "-j", "1", "-o", str(out), "--no-progress"])
    assert res.exit_code in (0, 1), res.output
    s = json.loads((out / "tune.json").read_text())
    assert s["auto_refused"] and s["auto_label"] == f"auto ({AUTO_REFUSED})"
    assert AUTO_REFUSED == 'refused by auto at this T_s; its clipped gains, not runnable with gains = "auto"'
    assert f"(auto: {AUTO_REFUSED})" in res.stdout
    assert not any(x.startswith(PROGRESS) for x in res.stderr.splitlines()), res.stderr  # --no-progress: no stage
    assert "refused by auto at this T_s; its clipped gains, not runnable with gains = &quot;auto&quot;" in \
        (out / "report.html").read_text()
