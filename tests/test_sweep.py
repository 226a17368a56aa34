"""Monte Carlo sweeps (``ffsm sweep``, :mod:`ffsm.sweep`): the same table on a local process pool, one
worker, and a real Dask cluster; worker crashes and a SIGKILLed sweep lose nothing and repeat nothing;
bad ``[sweep]`` tables are refused with exit code 2 and one line.

Short horizon (1 s) and 6 samples × 2 controllers keep the whole file well under a minute on 2 cores.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from ffsm.cli import app
from ffsm.scenario import build, load
from ffsm.sweep import METRIC_COLUMNS, plan_of, read_rows, run_sweep, sample_case, wilson_interval

SCENARIOS = Path(__file__).parents[1] / "scenarios"
FFSM = shutil.which("ffsm", path=os.path.dirname(sys.executable)) or shutil.which("ffsm")
N, HORIZON, CONTROLLERS = 6, 1.0, ("PPASTDO", "PPSMC")
CRASH, DELAY = "_FFSM_SWEEP_TEST_CRASH", "_FFSM_SWEEP_TEST_DELAY"  # the worker's test hooks (ffsm.sweep)
PARAMS = ["mass[base]", "mass[link1]", "mass[link2]", "inertia[base]", "inertia[link1]", "inertia[link2]",
          "length[link1]", "length[link2]", "disturbance_amplitude", "theta0[joint1]", "theta0[joint2]",
          "momentum[fx]", "momentum[fy]", "momentum[nz]"]


def sweep(scenario: Path, out: Path, **kw):
    kw = {"controllers": CONTROLLERS, "horizon": HORIZON, **kw}
    return run_sweep(scenario, out, kw.pop("samples", N), **kw)


def assert_same(a: pd.DataFrame, b: pd.DataFrame) -> None:
    pd.testing.assert_frame_equal(a.reset_index(drop=True), b.reset_index(drop=True), check_exact=True)


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("sweep")


@pytest.fixture(scope="module")
def scenario(work) -> Path:
    return Path(shutil.copy(SCENARIOS / "p2_sweep.toml", work / "p2_sweep.toml"))


@pytest.fixture(scope="module")
def reference(work, scenario):
    """The sweep on the local pool, 2 workers: the table every other way of running it must reproduce."""
    r = sweep(scenario, work / "pool2", workers=2)
    assert r.complete and r.ran == N and r.skipped == 0
    return r


# --------------------------------------------------------------------------- draws


def test_draws_depend_on_the_seed_and_the_sample_only(scenario):
    case = load(scenario)
    plan = plan_of(case)
    assert plan.columns == PARAMS and plan.seed == 2024
    a = [plan.values(i) for i in range(50)]
    assert a[7] == plan_of(load(scenario)).values(7)  # a fresh plan, the same draws
    assert a[7] != a[8] and plan.sample_seed(7) != plan.sample_seed(8)
    x = pd.DataFrame(a)
    assert x.filter(like="mass[").stack().between(0.8, 1.2).all()
    assert x.filter(like="length[").stack().between(0.97, 1.03).all()
    assert x["disturbance_amplitude"].between(0.5, 1.5).all()
    assert x.filter(like="theta0[").stack().between(-0.05, 0.05).all()
    assert x.filter(like="theta0[").stack().std() < 0.03  # normal(0, 0.02), clipped
    assert len({tuple(r.values()) for r in a}) == 50
    # a class's stream is its own: another seed moves everything, removing a class moves no other
    assert plan_of(case, seed=1).values(7) != a[7]
    text = scenario.read_text().replace("[sweep.length]", "[sweep.unused_length]")
    cut = text[: text.index("[sweep.unused_length]")] + text[text.index("[sweep.disturbance_amplitude]"):]
    fewer = plan_of(build(cut, "cut.toml")).values(7)
    assert "length[link1]" not in fewer and all(fewer[k] == v for k, v in a[7].items() if k in fewer)


def test_a_sample_is_the_nominal_model_perturbed(scenario):
    case = load(scenario)
    plan = plan_of(case)
    s = sample_case(case, plan, 3)
    v = plan.values(3)
    for j, body in enumerate(case.nominal.body_names):
        assert s.plant.bodies[j].mass == pytest.approx(case.nominal.bodies[j].mass * v[f"mass[{body}]"], rel=1e-14)
    assert np.allclose(s.sim_kwargs["theta0"], np.array([0.3, 1.2]) + [v["theta0[joint1]"], v["theta0[joint2]"]])
    assert np.allclose(s.sim_kwargs["momentum0"], [v["momentum[fx]"], v["momentum[fy]"], 0, 0, 0, v["momentum[nz]"]])
    assert np.allclose(s.disturbance.joint_torque.amplitude, 0.5 * v["disturbance_amplitude"])
    assert s.sim_kwargs["seed"] == plan.sample_seed(3)


def test_plant_random_is_swept_when_there_is_no_sweep_table():
    text = (SCENARIOS / "p2_nominal.toml").read_text() + "\n[plant.random]\nmass = 0.1\nlength = 0.02\n"
    plan = plan_of(build(text, "random.toml"))
    assert plan.columns == ["mass[base]", "mass[link1]", "mass[link2]", "length[link1]", "length[link2]"]
    x = pd.DataFrame([plan.values(i) for i in range(30)])
    assert x.filter(like="mass[").stack().between(0.9, 1.1).all()
    assert x.filter(like="length[").stack().between(0.98, 1.02).all()


def test_wilson_interval():
    assert wilson_interval(0, 10) == (0.0, pytest.approx(0.27753, abs=1e-5))
    lo, hi = wilson_interval(5, 10)
    assert (lo, hi) == (pytest.approx(0.23659, abs=1e-5), pytest.approx(0.76341, abs=1e-5))
    assert wilson_interval(10, 10) == (pytest.approx(0.72247, abs=1e-5), 1.0)


# --------------------------------------------------------------------------- one table, however it runs


def test_the_table(reference):
    t = reference.table
    assert list(t[["sample", "controller"]].itertuples(index=False, name=None)) == \
        [(i, k) for i in range(N) for k in sorted(CONTROLLERS)]
    assert list(t.columns) == ["sample", "controller", "seed", "status", "message", *PARAMS, *METRIC_COLUMNS]
    assert (t["status"] == "ok").all() and t["funnel_margin"].gt(0).all() and t["rms_error_final"].gt(0).all()
    # both controllers ran on the same draws and seeds
    per = t.groupby("sample")[["seed", *PARAMS]].nunique()
    assert (per == 1).all().all()
    assert_same(pd.read_parquet(reference.out / "sweep.parquet"), t)
    assert len(list((reference.out / "rows").glob("*.parquet"))) == N
    for name in ("summary.md", "funnel_rate.png", "margin_hist.png", "rms_final_hist.png",
                 "margin_vs_parameters.png", "sweep.json"):
        assert (reference.out / name).stat().st_size > 0, name
    md = (reference.out / "summary.md").read_text()
    assert "Wilson" in md and "## Worst samples: PPASTDO" in md and "mass[link1]" in md
    assert not (reference.out / "runs").exists()  # nothing failed, nothing kept


def test_one_worker_cli_csv_and_kept_results(work, scenario, reference):
    out = work / "cli1"
    res = CliRunner().invoke(app, ["sweep", str(scenario), "--samples", str(N), "--out", str(out), "--workers", "1",
                                   "--horizon", str(HORIZON), "--controllers", ",".join(CONTROLLERS), "--csv",
                                   "--keep-results", "--no-progress", "--no-figures"])
    assert res.exit_code == 0, res.output
    assert f"{N} samples: 0 stored already, {N} run now" in res.stdout and "funnel kept 6/6" in res.stdout
    assert_same(pd.read_parquet(out / "sweep.parquet"), reference.table)
    csv = pd.read_csv(out / "sweep.csv")
    assert len(csv) == 2 * N and np.allclose(csv["funnel_margin"], reference.table["funnel_margin"], rtol=1e-15)
    assert len(list((out / "runs").glob("s*/*/result.nc"))) == 2 * N
    again = CliRunner().invoke(app, ["sweep", str(scenario), "-n", str(N), "-o", str(out), "--horizon", str(HORIZON),
                                     "-c", "PPASTDO", "-c", "PPSMC", "--no-progress", "--no-figures"])
    assert again.exit_code == 0 and f"{N} stored already, 0 run now" in again.stdout


def test_the_progress_bar_a_user_sees_by_default(work, scenario, reference):
    """Without --no-progress (what a user types): the bar counts every sample and the rows are the same."""
    out = work / "progress"
    res = CliRunner().invoke(app, ["sweep", str(scenario), "-n", "2", "-o", str(out), "-j", "1", "--horizon",
                                   str(HORIZON), "-c", ",".join(CONTROLLERS), "--no-figures"])
    assert res.exit_code == 0, res.output
    assert "2/2" in res.stderr
    assert_same(pd.read_parquet(out / "sweep.parquet"), reference.table[reference.table["sample"] < 2])


def test_a_dask_cluster_gives_the_same_table(work, scenario, reference, monkeypatch):
    distributed = pytest.importorskip("distributed")
    marks = work / "dask_marks"
    marks.mkdir()
    monkeypatch.setenv(CRASH, f"{marks}:3")  # sample 3 kills its Dask worker once; the nanny restarts it
    with distributed.LocalCluster(n_workers=2, processes=True, threads_per_worker=1, dashboard_address=None) as cl:
        r = sweep(scenario, work / "dask", scheduler=cl.scheduler_address)
    assert r.complete and r.ran == N
    assert (marks / "crashed-3").exists()
    assert_same(r.table, reference.table)


def test_a_worker_crash_on_the_local_pool(work, scenario, reference, monkeypatch):
    marks = work / "pool_marks"
    marks.mkdir()
    monkeypatch.setenv(CRASH, f"{marks}:1,4")
    r = sweep(scenario, work / "crash", workers=2)
    assert r.complete and r.ran == N
    assert (marks / "crashed-1").exists() and (marks / "crashed-4").exists()
    assert_same(r.table, reference.table)


def test_a_sample_that_always_kills_its_worker(work, scenario, reference, monkeypatch):
    out = work / "always"
    monkeypatch.setenv(CRASH, ":2")  # on every attempt
    r = sweep(scenario, out, workers=2)
    assert not r.complete and r.missing == 2
    bad = r.table[r.table["sample"] == 2]
    assert (bad["status"] == "worker_crash").all() and bad["message"].str.contains("killed its worker").all()
    assert (r.table[r.table["sample"] != 2]["status"] == "ok").all()
    monkeypatch.delenv(CRASH)
    r2 = sweep(scenario, out, workers=2)  # crashed rows are rerun, the others kept
    assert r2.complete and r2.ran == 1 and r2.skipped == N - 1
    assert_same(r2.table, reference.table)


def test_a_killed_sweep_resumes_with_every_sample_once(work, scenario, reference):
    assert FFSM, "the ffsm program is not installed beside this Python"
    out = work / "killed"
    cmd = [FFSM, "sweep", str(scenario), "-n", str(N), "-o", str(out), "--horizon", str(HORIZON),
           "-c", ",".join(CONTROLLERS), "--workers", "2", "--no-progress"]
    env = {**os.environ, DELAY: "1.0"}  # each sample sleeps 1 s: time to kill it part-way
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    rows = out / "rows"
    try:
        deadline = time.monotonic() + 120
        while len(list(rows.glob("s*.parquet"))) < 2:
            assert proc.poll() is None, "the sweep ended before it could be killed"
            assert time.monotonic() < deadline, "no sample stored in 120 s"
            time.sleep(0.05)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the sweep and its workers, at once
        proc.wait(timeout=60)
    assert proc.returncode == -signal.SIGKILL
    parts = {p.name: p.stat().st_mtime_ns for p in rows.glob("s*.parquet")}
    assert 2 <= len(parts) < N and not (out / "sweep.parquet").exists()
    assert len(read_rows(out)) == 2 * len(parts)  # what is stored is whole samples

    res = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert f"{len(parts)} stored already, {N - len(parts)} run now" in res.stdout
    assert {p.name: p.stat().st_mtime_ns for p in rows.glob("s*.parquet") if p.name in parts} == parts
    assert len(list(rows.glob("s*.parquet"))) == N
    t = pd.read_parquet(out / "sweep.parquet")
    assert not t.duplicated(["sample", "controller"]).any()
    assert_same(t, reference.table)


def test_another_horizon_into_the_same_folder_is_refused(reference, scenario):
    res = CliRunner().invoke(app, ["sweep", str(scenario), "-n", "2", "-o", str(reference.out), "--horizon", "2"])
    assert res.exit_code == 2
    assert res.stderr.count("\n") == 1 and "another horizon" in res.stderr


def test_failed_runs_keep_their_results(work, scenario):
    # a tiny funnel: the start (e(0) = 0.05 m) is inside it, but rho reaches 1 mm within the first second
    text = scenario.read_text().replace("rho_inf = 0.005\nl = 1.0", "rho_inf = 0.0001\nl = 20.0")
    tight = work / "tight.toml"
    tight.write_text(text)
    r = sweep(tight, work / "tight", samples=2, controllers=("TaskSMC",), workers=1, figures=False)
    assert r.complete and (r.table["status"] == "funnel_violation").all()
    assert r.table["funnel_margin"].lt(0).all() and r.table["violation_time"].gt(0).all()
    assert len(list((work / "tight" / "runs").glob("s*/TaskSMC/result.nc"))) == 2
    assert "| TaskSMC | 2 | 0 | 0.0 % |" in (work / "tight" / "summary.md").read_text()


# --------------------------------------------------------------------------- bad input


BAD_SWEEPS = [
    ("[sweep.mass]\nlow = 0.0\nhigh = 1.2\n", "sweep.mass", "must stay > 0"),
    ("[sweep.inertia]\nlow = -0.2\nhigh = 1.2\n", "sweep.inertia", "must stay > 0"),
    ("[sweep.length]\ndistribution = 'normal'\nstd = 0.01\n", "sweep.length", "low > 0 to clip"),
    ("[sweep.mass]\nlow = 1.2\nhigh = 0.8\n", "sweep.mass", "must be < high"),
    ("[sweep.mass]\nlow = 1.0\nhigh = 1.0\n", "sweep.mass", "must be < high"),
    ("[sweep.mass]\ndistribution = 'lognormal'\nlow = 0.9\nhigh = 1.1\n", "sweep.mass.distribution", "'uniform'"),
    ("[sweep.masses]\nlow = 0.9\nhigh = 1.1\n", "sweep.masses", "unknown key"),
    ("[sweep.mass]\nlow = 0.9\nhigh = 1.1\nspread = 2\n", "sweep.mass.spread", "unknown key"),
    ("[sweep.mass]\nlow = 0.9\n", "sweep.mass", "needs low and high"),
    ("[sweep.theta0]\ndistribution = 'normal'\nstd = -0.1\n", "sweep.theta0.std", "greater than 0"),
    ("[sweep.theta0]\nlow = -0.1\nhigh = 0.1\njoints = ['elbow']\n", "sweep.theta0.joints", "'elbow'"),
    ("[sweep.momentum]\nlow = -0.1\nhigh = 0.1\ncomponents = ['wz']\n", "sweep.momentum.components", "'nz'"),
    ("[sweep.disturbance_amplitude]\nlow = -1\nhigh = 2\n", "sweep.disturbance_amplitude", "must stay ≥ 0"),
]


@pytest.mark.parametrize("table, field, what", BAD_SWEEPS, ids=[b[1] + ":" + b[2] for b in BAD_SWEEPS])
def test_bad_distributions_are_refused(work, table, field, what):
    text = (SCENARIOS / "p2_nominal.toml").read_text() + "\n" + table
    path = work / "bad.toml"
    path.write_text(text)
    res = CliRunner().invoke(app, ["sweep", str(path), "-n", "2", "-o", str(work / "bad_out")])
    assert res.exit_code == 2, res.output
    assert res.stderr.count("\n") == 1 and "Traceback" not in res.stderr, res.stderr
    assert res.stderr.startswith(f"ffsm: error: {path}: {field}") and what in res.stderr, res.stderr
    assert not (work / "bad_out" / "rows").exists()


def test_nothing_to_draw_or_to_scale_is_refused(work):
    nominal = (SCENARIOS / "p2_nominal.toml").read_text()  # no [disturbance], no [plant.random]
    assert "[disturbance]" not in nominal and "[plant" not in nominal
    for text, what in ((nominal, "sweep: nothing to draw"),
                       (nominal + "\n[sweep.disturbance_amplitude]\nlow = 0.5\nhigh = 1.5\n",
                        "sweep.disturbance_amplitude: the scenario has no [disturbance]")):
        path = work / "nothing.toml"
        path.write_text(text)
        res = CliRunner().invoke(app, ["sweep", str(path), "-n", "2", "-o", str(work / "nothing_out")])
        assert res.exit_code == 2 and res.stderr.count("\n") == 1 and what in res.stderr, res.stderr


def test_a_sweep_keeps_a_copy_of_its_scenario_that_runs_from_anywhere(tmp_path):
    """The sweep's folder holds ``scenario.toml``, the file its report's rerun commands name: the scenario's own
    text, a relative URDF path made absolute, so that the copy moved anywhere draws the same samples."""
    from ffsm.scenario.load import copy_text
    from ffsm.sweep.store import SCENARIO_COPY

    out = tmp_path / "p2"
    run_sweep(SCENARIOS / "p2_sweep.toml", out, 1, controllers=["PPASTDO"], horizon=0.05, workers=1, figures=False)
    assert (out / SCENARIO_COPY).read_text(encoding="utf-8") == (SCENARIOS / "p2_sweep.toml").read_text("utf-8")
    text = (SCENARIOS / "xarm7_sweep.toml").read_text(encoding="utf-8")
    assert 'urdf = "robots/xarm7.urdf"' in text
    elsewhere = tmp_path / "elsewhere" / SCENARIO_COPY
    elsewhere.parent.mkdir()
    elsewhere.write_text(copy_text(text, SCENARIOS), encoding="utf-8")
    original, copy = load(SCENARIOS / "xarm7_sweep.toml"), load(elsewhere)
    assert copy.scenario.model.urdf == str((SCENARIOS / "robots" / "xarm7.urdf").resolve())
    assert copy.nominal.body_names == original.nominal.body_names and len(copy.nominal.bodies) == 8
    a, b = sample_case(original, plan_of(original), 3), sample_case(copy, plan_of(copy), 3)
    assert [x.mass for x in a.plant.bodies] == [x.mass for x in b.plant.bodies]
    assert np.array_equal(a.sim_kwargs["theta0"], b.sim_kwargs["theta0"])
    assert a.sim_kwargs["seed"] == b.sim_kwargs["seed"]
