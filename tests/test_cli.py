"""The ``ffsm`` command end to end, on short horizons (API.md "Scenario files and the command line",
"Results").

Most calls go through ``typer.testing.CliRunner`` on :data:`ffsm.cli.app`; the exit codes that
the installed program really returns (0, 1, 2, with ``--debug`` too) are checked with
``subprocess`` on the ``ffsm`` executable.
"""

from __future__ import annotations

import csv
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import ffsm
from ffsm.cli import app
from ffsm.model.urdf import to_urdf
from ffsm.results import read_result
from ffsm.scenario import load
from ffsm.study import simulate_case
from scenario_files import edited

SCENARIOS = Path(__file__).parents[1] / "scenarios"
BAD = Path(__file__).parent / "data" / "bad_scenarios"
FFSM = shutil.which("ffsm", path=os.path.dirname(sys.executable)) or shutil.which("ffsm")
SUMMARY_COLUMNS = ["case", "controller", "status", "funnel_margin", "settling_time", "rms_error_final",
                   "overshoot", "control_energy", "total_variation", "base_attitude_max", "momentum_drift_max"]
API_VARIABLES = {"q": ("time", "q_index"), "v": ("time", "v_index"), "tau": ("time", "joint"),
                 "e": ("time", "component"), "rho_upper": ("time", "component"),
                 "rho_lower": ("time", "component"), "s": ("time", "component"), "D": ("time", "component"),
                 "D_hat": ("time", "component"), "momentum": ("time", "axis6")}
HORIZON = "0.5"


def ffsm_exe(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    assert FFSM, "the ffsm program is not installed beside this Python"
    return subprocess.run([FFSM, *args], capture_output=True, text=True, cwd=cwd, timeout=300)


def png_ok(path: Path) -> tuple[int, int]:
    from PIL import Image

    with Image.open(path) as im:
        im.verify()
    with Image.open(path) as im:
        assert im.format == "PNG"
        return im.size


@pytest.fixture(scope="module")
def runner() -> CliRunner:
    return CliRunner()


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("cli")


@pytest.fixture(scope="module")
def uncertain(work) -> Path:
    return Path(shutil.copy(SCENARIOS / "p2_uncertain.toml", work / "p2_uncertain.toml"))


@pytest.fixture(scope="module")
def single_run(runner, work, uncertain) -> Path:
    """``ffsm run`` of one controller with figures: DIR/result.nc, metrics.json, *.png."""
    out = work / "run_ppastdo"
    res = runner.invoke(app, ["run", str(uncertain), "-c", "PPASTDO", "--horizon", HORIZON, "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert "p2_uncertain" in res.stdout and "PPASTDO" in res.stdout and f"written to {out}" in res.stdout
    return out


# ----------------------------------------------------------------------------------------- check


def test_check_scenario(runner):
    res = runner.invoke(app, ["check", str(SCENARIOS / "p2_uncertain.toml")])
    # the paper's PP-SMC gains fail a stressed verification run (tests/test_plant_verification.py): exit 2,
    # every controller still printed
    assert res.exit_code == 2, res.output
    assert "controllers.PPSMC.gains: the gains given fail the verification runs" in res.stderr
    lines = res.stdout.splitlines()
    assert lines[-1] != "ok"
    text = res.stdout
    assert "scenario 'p2_uncertain', seed 0" in lines[0]
    # the plant is the perturbed model: 0.9·40 + 1.2·4 + 0.85·3 = 43.35 kg, the nominal one 47 kg
    nominal = next(line for line in lines if "nominal model" in line)
    plant = next(line for line in lines if line.strip().startswith("plant:"))
    assert "47" in nominal and "43.35" in plant
    assert "task: x, y of frame 'tool'" in text
    assert "rho0 [0.1, 0.1], rho_inf [0.005, 0.005]" in text
    for k in ("PPSMC", "PPASTDO", "GJMComputedTorque", "TaskSMC", "SuperTwisting"):
        assert f"controller {k}:" in text
    assert "eta=600" in text  # the file's gains, not the defaults


def test_check_urdf(runner, work):
    path = work / "p2.urdf"
    path.write_text(to_urdf(ffsm.planar_2dof()), encoding="utf-8")
    res = runner.invoke(app, ["check", str(path), "--tool", "tip=link2"])
    assert res.exit_code == 0, res.output
    lines = res.stdout.splitlines()
    assert lines[0] == f"{path}: robot 'P2': 2 joints in Θ, 3 bodies, total mass 47 kg"
    assert lines[1] == "  joints (Θ order): joint1 (revolute), joint2 (revolute)"
    assert "  merged fixed links: tool → link2" in lines  # to_urdf writes the tool as a fixed link
    assert "  bodies: base, link1, link2" in lines
    frames = next(x for x in lines if x.startswith("  frames: ")).split(": ", 1)[1].split(", ")
    assert "tool" in frames and "tip" in frames
    assert lines[-1] == "  warnings: none"
    # the installed program, for real
    proc = ffsm_exe("check", str(path))
    assert proc.returncode == 0, proc.stderr
    assert "2 joints in Θ, 3 bodies, total mass 47 kg" in proc.stdout
    # a URDF that is not there: bad input
    proc = ffsm_exe("check", str(work / "nope.urdf"))
    assert proc.returncode == 2
    assert len(proc.stderr.splitlines()) == 1 and "nope.urdf" in proc.stderr


def test_check_urdf_shows_mimic_massless_and_warnings(runner, work):
    from ffsm.testing import gripper_arm_urdf

    path = work / "gripper.urdf"
    path.write_text(gripper_arm_urdf(), encoding="utf-8")
    res = runner.invoke(app, ["check", str(path), "--tool", "tool=palm_tcp"])
    assert res.exit_code == 0, res.output
    lines = res.stdout.splitlines()
    assert lines[0] == f"{path}: robot 'gripper_arm': 4 joints in Θ and 2 that mimic them, 7 bodies, total mass " \
                       "211.55 kg"
    assert lines[1].endswith("elbow (revolute), finger_a (prismatic, [-0.05, 0.05])")
    assert "  mimic (coupled, no coordinate): finger_b = -0.8 × finger_a + 0.01; tip_b = 3 × finger_a − 0.2" in lines
    assert "  merged fixed links: palm → fore, palm_tcp → fore" in lines
    assert "  massless bodies: shoulder_virtual" in lines
    res = runner.invoke(app, ["check", str(path), "--mimic", "independent"])
    assert res.exit_code == 0 and res.stdout.startswith(f"{path}: robot 'gripper_arm': 6 joints in Θ, 7 bodies")
    assert "mimic (" not in res.stdout
    res = runner.invoke(app, ["check", str(path), "--mimic", "both"])
    assert res.exit_code == 2 and "mimic='both', expected 'coupled' or 'independent'" in res.output
    # an inconsistent inertia: listed, not refused; balanced on request, and said so
    bad = work / "bad.urdf"
    bad.write_text('<robot name="b"><link name="base"><inertial><mass value="2"/><inertia ixx="1" ixy="0" ixz="0" '
                   'iyy="1" iyz="0" izz="3"/></inertial></link></robot>', encoding="utf-8")
    res = runner.invoke(app, ["check", str(bad)])
    assert res.exit_code == 0, res.output
    assert "  warning: body 'base': principal moments [1., 1., 3.] break the triangle inequality" in res.stdout
    res = runner.invoke(app, ["check", str(bad), "--balance-inertia"])
    assert "  warning: body 'base': inertia balanced: principal moments [1., 1., 3.] broke the triangle " \
           "inequality, set to their mean 1.66667 (balance_inertia)" in res.stdout
    # a joint that moves no mass: refused in one line naming the link, exit 2
    bad.write_text('<robot name="b"><link name="base"><inertial><mass value="2"/><inertia ixx="1" ixy="0" ixz="0" '
                   'iyy="1" iyz="0" izz="1"/></inertial></link><link name="l1"/><joint name="j1" type="continuous">'
                   '<parent link="base"/><child link="l1"/></joint></robot>', encoding="utf-8")
    proc = ffsm_exe("check", str(bad))
    assert proc.returncode == 2 and len(proc.stderr.splitlines()) == 1
    assert "body 'l1' (joint 'j1'): the joint moves no mass" in proc.stderr


# ------------------------------------------------------------------------------------------- run


def test_run_writes_result_metrics_and_figures(single_run):
    assert (single_run / "result.nc").is_file()
    m = json.loads((single_run / "metrics.json").read_text(encoding="utf-8"))
    assert m["status"] == "ok" and m["controller"] == "PPASTDO"
    assert m["horizon"] == pytest.approx(0.5)
    for key in SUMMARY_COLUMNS[3:]:
        assert key in m
    assert set(m["per_component"]["funnel_margin"]) == {"x", "y"}
    assert m["funnel_margin"] == min(m["per_component"]["funnel_margin"].values())
    pngs = sorted(single_run.glob("*.png"))
    names = {p.stem for p in pngs}
    assert {"errors", "torques"} <= names, names
    for p in pngs:
        w, h = png_ok(p)
        assert w > 100 and h > 100


def test_result_file_equals_the_simulation(single_run, uncertain):
    ds_file = read_result(single_run / "result.nc")
    ds_mem = simulate_case(load(uncertain), "PPASTDO", horizon=0.5)
    for name, dims in API_VARIABLES.items():
        assert ds_file[name].dims == dims
    assert set(ds_file.data_vars) == set(ds_mem.data_vars)
    assert len(ds_mem.time) == 50  # 0.5 s, Ts 1 ms, log_every 10
    for name in ds_mem.variables:
        a, b = ds_file[name].values, ds_mem[name].values
        assert a.shape == b.shape, name
        if a.dtype.kind in "fiu":
            assert np.array_equal(a, b), name
        else:
            assert [str(x) for x in a.ravel()] == [str(x) for x in b.ravel()], name
    a = ds_file.attrs
    assert a["status"] == "ok" and a["controller"] == "PPASTDO" and int(a["seed"]) == 0
    assert a["scenario"] == uncertain.read_text(encoding="utf-8")
    assert a["ffsm_version"] == ffsm.__version__
    assert float(a["horizon"]) == 0.5


def test_same_seed_same_arrays_other_seed_differs(runner, work):
    noisy = edited(SCENARIOS / "p2_uncertain.toml", work / "noisy.toml",
                   ("[trajectory]", "[sensors]\njoint_position = 1e-4\njoint_velocity = 1e-3\n"
                                    "tool_position = 1e-4\n\n[trajectory]"))
    runs = {}
    for label, seed in (("a", "7"), ("b", "7"), ("c", "8")):
        out = work / f"seed_{label}"
        res = runner.invoke(app, ["run", str(noisy), "-c", "PPASTDO", "--seed", seed, "--horizon", "0.3",
                                  "--out", str(out), "--no-figures"])
        assert res.exit_code == 0, res.output
        runs[label] = read_result(out / "result.nc")
    a, b, c = runs["a"], runs["b"], runs["c"]
    assert int(a.attrs["seed"]) == 7 and int(c.attrs["seed"]) == 8
    for name in ("q", "v", "tau", "e", "s", "D", "D_hat", "momentum"):
        assert np.array_equal(a[name].values, b[name].values), name
    assert not np.array_equal(a["tau"].values, c["tau"].values)
    assert not np.array_equal(a["q"].values, c["q"].values)
    # both start from the same state: only the noise draws differ
    assert np.array_equal(a["q"].values[0], c["q"].values[0])


def test_run_several_controllers_writes_a_study(runner, work, uncertain):
    out = work / "two"
    res = runner.invoke(app, ["run", str(uncertain), "-c", "PPSMC", "-c", "GJMComputedTorque",
                              "--horizon", "0.2", "--out", str(out), "--no-figures"])
    assert res.exit_code == 0, res.output
    with open(out / "summary.csv", newline="", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    assert [(r["case"], r["controller"]) for r in rows] == [("p2_uncertain", "PPSMC"),
                                                            ("p2_uncertain", "GJMComputedTorque")]
    for r in rows:  # one case: DIR/CONTROLLER (API.md), as the README's `ffsm plot` line reads it
        ds = read_result(out / r["controller"] / "result.nc")
        assert ds.attrs["controller"] == r["controller"] and ds.attrs["case"] == r["case"]


def test_run_unknown_controller_is_bad_input(runner, uncertain, work):
    res = runner.invoke(app, ["run", str(uncertain), "-c", "Nope", "--out", str(work / "nope")])
    assert res.exit_code == 2
    assert len(res.stderr.splitlines()) == 1 and "Nope" in res.stderr
    assert not (work / "nope" / "result.nc").exists()


# ----------------------------------------------------------------------------------- plot, export


def test_plot_a_stored_result(runner, single_run, work):
    out = work / "replot"
    res = runner.invoke(app, ["plot", str(single_run / "result.nc"), "--out", str(out)])
    assert res.exit_code == 0, res.output
    listed = [Path(line) for line in res.stdout.splitlines()]
    assert listed and all(p.parent == out and p.suffix == ".png" for p in listed)
    assert {p.name for p in listed} == {p.name for p in single_run.glob("*.png")}
    for p in listed:
        png_ok(p)
    res = runner.invoke(app, ["plot", str(work / "missing.nc")])
    assert res.exit_code == 2 and len(res.stderr.splitlines()) == 1 and "missing.nc" in res.stderr


def test_export_mat_and_csv(runner, single_run, work):
    from scipy.io import loadmat

    ds = read_result(single_run / "result.nc")
    mat = work / "run.mat"
    res = runner.invoke(app, ["export", str(single_run / "result.nc"), "--format", "mat", "--out", str(mat)])
    assert res.exit_code == 0, res.output
    assert res.stdout.strip() == str(mat)
    md = loadmat(mat, squeeze_me=False)
    assert np.array_equal(md["time"].ravel(), ds["time"].values)
    for name in ("tau", "e", "q", "momentum", "rho_upper"):
        assert np.array_equal(md[name], ds[name].values), name
    assert str(md["attrs"]["status"][0, 0][0]) == "ok"

    res = runner.invoke(app, ["export", str(single_run / "result.nc"), "--format", "csv"])
    assert res.exit_code == 0, res.output
    path = single_run / "result.csv"  # default: beside the result, new suffix
    assert res.stdout.strip() == str(path)
    import pandas as pd

    frame = pd.read_csv(path)
    assert len(frame) == len(ds.time)
    assert np.array_equal(frame["time"].to_numpy(), ds["time"].values)
    assert np.array_equal(frame["e[x]"].to_numpy(), ds["e"].sel(component="x").values)
    assert np.array_equal(frame["tau[joint2]"].to_numpy(), ds["tau"].sel(joint="joint2").values)
    assert np.array_equal(frame["q[qw]"].to_numpy(), ds["q"].sel(q_index="qw").values)

    res = runner.invoke(app, ["export", str(single_run / "result.nc"), "--format", "xls"])
    assert res.exit_code == 2 and len(res.stderr.splitlines()) == 1 and "xls" in res.stderr


# -------------------------------------------------------------------------------------- reproduce


def test_reproduce_writes_the_study(runner, work):
    out = work / "study"
    # figures are tested with `ffsm run` and `ffsm plot`; without them the study takes seconds
    res = runner.invoke(app, ["reproduce", "--out", str(out), "--horizon", HORIZON, "--no-animation",
                              "--no-figures"])
    assert res.exit_code == 0, res.output
    with open(out / "summary.csv", newline="", encoding="utf-8") as f:
        reader = csv.DictReader(f)
        header = reader.fieldnames
        rows = list(reader)
    assert header[: len(SUMMARY_COLUMNS)] == SUMMARY_COLUMNS
    pairs = [(r["case"], r["controller"]) for r in rows]
    controllers = ["PPSMC", "PPASTDO", "GJMComputedTorque", "TaskSMC", "SuperTwisting"]
    assert sorted(pairs) == sorted((c, k) for c in ("p2_nominal", "p2_uncertain") for k in controllers)
    for r in rows:
        run_dir = out / r["case"] / r["controller"]
        ds = read_result(run_dir / "result.nc")
        m = json.loads((run_dir / "metrics.json").read_text(encoding="utf-8"))
        assert r["status"] == ds.attrs["status"] == m["status"] == "ok"
        assert ds.attrs["case"] == r["case"] and ds.attrs["controller"] == r["controller"]
        assert float(ds["time"][-1]) < 0.5
        # worst component, as API.md says, and the same number as the run's metrics.json
        assert float(r["funnel_margin"]) == pytest.approx(min(m["per_component"]["funnel_margin"].values()))
        assert float(r["rms_error_final"]) == pytest.approx(max(m["per_component"]["rms_error_final"].values()))
        assert not (run_dir / "animation.gif").exists()
    md = (out / "summary.md").read_text(encoding="utf-8").splitlines()
    head = next(line for line in md if line.startswith("|"))
    cells = [c.strip() for c in head.strip("|").split("|")]
    assert cells[: len(SUMMARY_COLUMNS)] == SUMMARY_COLUMNS
    table = [line for line in md if line.startswith("| p2_")]
    assert len(table) == 10


# ------------------------------------------------------------------------------ failures, --debug


@pytest.fixture(scope="module")
def violation(work) -> tuple[subprocess.CompletedProcess, Path]:
    """PP-SMC with eta = 1, K = 1 on the uncertain case leaves its funnel (at about 5 s)."""
    weak = edited(SCENARIOS / "p2_uncertain.toml", work / "weak.toml",
                  ("gains = { lam = 30.0, K = 30.0, eta = 600.0 }", "gains = { lam = 30.0, K = 1.0, eta = 1.0 }"))
    out = work / "violation"
    proc = ffsm_exe("run", str(weak), "-c", "PPSMC", "--horizon", "7", "--out", str(out))
    return proc, out


def test_violation_exits_1_and_keeps_results(violation):
    proc, out = violation
    assert proc.returncode == 1, proc.stderr
    last = proc.stderr.splitlines()[-1]
    assert last.startswith("ffsm: run failed: p2_uncertain/PPSMC: funnel_violation at t = ")
    ds = read_result(out / "result.nc")
    a = ds.attrs
    assert a["status"] == "funnel_violation"
    t_v = float(a["violation_time"])
    assert 0.0 < t_v < 7.0
    assert a["violation_component"] in ("x", "y") and f"component {a['violation_component']}" in last
    assert float(a["violation_margin"]) <= 0.0
    assert float(ds["time"][-1]) < t_v and float(ds["time"][-1]) > t_v - 0.1
    for name, var in ds.data_vars.items():
        if var.dtype.kind == "f":
            assert np.all(np.isfinite(var.values)), name
    # inside the funnel on every logged row: the violation itself is the record, not a row
    assert float(ds["margin"].min()) > 0.0
    m = json.loads((out / "metrics.json").read_text(encoding="utf-8"))
    assert m["status"] == "funnel_violation"
    assert (out / "errors.png").is_file()  # figures of a failed run are written too


def test_bad_input_one_line_and_debug_traceback(tmp_path):
    bad = BAD / "delta_too_large.toml"
    proc = ffsm_exe("check", str(bad))
    assert proc.returncode == 2
    assert proc.stderr.splitlines() == [proc.stderr.strip()]
    assert "Traceback" not in proc.stderr and "funnel.delta" in proc.stderr

    proc = ffsm_exe("run", str(bad), "--out", str(tmp_path / "x"))
    assert proc.returncode == 2 and len(proc.stderr.splitlines()) == 1

    proc = ffsm_exe("--debug", "check", str(bad))
    assert proc.returncode == 2
    assert "Traceback (most recent call last)" in proc.stderr
    assert "ScenarioError" in proc.stderr and "funnel.delta" in proc.stderr
    assert len(proc.stderr.splitlines()) > 3

    # no arguments: the usage (click's code 2 for a usage error), not a traceback
    proc = ffsm_exe()
    assert proc.returncode == 2
    assert "Usage: ffsm" in proc.stdout + proc.stderr and "Traceback" not in proc.stderr


def test_ok_run_exit_code_0_for_real(tmp_path):
    proc = ffsm_exe("run", str(SCENARIOS / "p2_nominal.toml"), "-c", "GJMComputedTorque", "--horizon", "0.1",
                    "--out", str(tmp_path / "ok"), "--no-figures")
    assert proc.returncode == 0, proc.stderr
    assert read_result(tmp_path / "ok" / "result.nc").attrs["status"] == "ok"
