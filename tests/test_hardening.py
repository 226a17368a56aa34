"""Faults from a newcomer's run and a fuzzing pass (issue 11), one test each.

The broken scenario files of the pass are in ``tests/data/bad_scenarios`` (tested by
tests/test_scenarios.py); this file holds what is not a scenario file: command-line
overrides, the library's calls, files that are not results, writes that fail, warnings.
"""

from __future__ import annotations

import errno
import re
import shutil
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import ffsm
from ffsm._status import PROGRESS
from ffsm.cli import app
from ffsm.errors import ControlError, ModelError, ResultError, ScenarioError
from ffsm.model.model import Body, Model
from ffsm.results import read_result
from ffsm.scenario import load
from ffsm.sim.simulate import SEED_MAX, check_run_size, run_warnings
from scenario_files import edited

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "scenarios"
DATA = Path(__file__).parent / "data"
BAD = DATA / "bad_scenarios"
FFSM = shutil.which("ffsm", path=str(Path(sys.executable).parent)) or shutil.which("ffsm")


@pytest.fixture(scope="module")
def runner() -> CliRunner:
    return CliRunner()


def ffsm_lines(stderr: str) -> list[str]:
    """ffsm's own lines on stderr (a progress bar, redrawn with carriage returns, is not one; nor is the
    notice that a cold cache compiles the kernels, nor the note of the controllers -c left out, nor a stage line
    a pipe gets, ffsm._status.PROGRESS)."""
    return [x.strip() for x in re.split(r"[\r\n]", stderr)
            if x.strip().startswith("ffsm:") and not x.strip().startswith(("ffsm: first run of this version",
                                                                           "ffsm: note: not selected", PROGRESS))]


def one_line(stderr: str) -> str:
    lines = ffsm_lines(stderr)
    assert len(lines) == 1, stderr
    assert "Traceback" not in stderr and "internal error" not in stderr
    return lines[0]


# --------------------------------------------------------------------------- runs too big to fit


def test_size_refusals_name_the_field_and_the_numbers(runner):
    # Ts = 1e-12: 2e13 samples, 2e12 rows kept (log_every = 10); refused by check as by run
    for cmd in (["check"], ["run", "--out", "never"]):
        res = runner.invoke(app, [cmd[0], str(BAD / "ts_too_small.toml"), *cmd[1:]])
        assert res.exit_code == 2, res.output
        line = one_line(res.stderr)
        assert "timing.Ts = 1e-12 s" in line and "2e+13 samples" in line and "output.log_every = 10" in line
        assert "2e+12 rows" in line and "TB" in line, line
    assert not Path("never").exists()
    line = one_line(runner.invoke(app, ["check", str(BAD / "horizon_too_long.toml")]).stderr)
    assert "timing.horizon = 1e+12 s" in line and "1e+15 samples" in line


def test_command_line_horizon_and_seed_are_checked_before_the_run(runner, tmp_path):
    scen = str(SCENARIOS / "p2_nominal.toml")
    cases = [(["--horizon", "inf"], "--horizon = inf: expected a finite number of seconds > 0"),
             (["--horizon", "1e12"], "--horizon = 1e+12 s at timing.Ts = 0.001 s is 1e+15 samples"),
             (["--horizon", "0.0001"], "--horizon = 0.0001 s is shorter than one control period"),
             (["--seed", "-5"], "--seed = -5: expected an integer in [0, 2**63 − 1]"),
             (["--seed", str(2**70)], f"--seed = {2**70}: expected an integer in [0, 2**63 − 1]")]
    for args, expected in cases:
        for command in ("run", "sweep"):
            extra = ["-n", "2"] if command == "sweep" else []
            out = tmp_path / f"{command}{args[1]}"
            res = runner.invoke(app, [command, scen, "--out", str(out), *extra, *args])
            assert res.exit_code == 2, (command, args, res.output)
            assert expected in one_line(res.stderr), (command, res.stderr)
            assert not (out / "result.nc").exists() and not (out / "sweep.json").exists()
    res = runner.invoke(app, ["reproduce", "--out", str(tmp_path / "r"), "--horizon", "nan"])
    assert res.exit_code == 2 and "--horizon = nan" in one_line(res.stderr)


def test_check_run_size_in_the_library():
    kw = dict(nq=9, nv=8, n=2, m=2)
    assert check_run_size(20.0, 1e-3, 10, **kw) == 20000
    with pytest.raises(ControlError, match=r"log_every = 1 that is 2e\+04 rows of 465 B = 9.3 MB, more than "
                                           r"the 1 MB"):
        check_run_size(20.0, 1e-3, 1, budget=10**6, **kw)
    assert check_run_size(20.0, 1e-3, 20, budget=10**6, **kw) == 20000  # 1000 rows fit in 1 MB
    with pytest.raises(ControlError, match=r"substeps: 1e\+08 substeps per sample"):
        check_run_size(1.0, 1e-3, 1, 10**8, **kw)
    model = ffsm.planar_2dof()
    ctrl = ffsm.PPASTDO(model, ffsm.Task.of("planar_position"), ffsm.Funnel(0.1, 0.005, 1.0, 0.2))
    circle = ffsm.Circle([1.0, 1.0, 0.0], 0.2, 0.5)
    for kw, msg in (({"horizon": np.inf}, "simulate: horizon = inf"), ({"Ts": "1e-3"}, "simulate: Ts = '1e-3'"),
                    ({"horizon": 1e-4}, "shorter than one control period"), ({"seed": -1}, "seed = -1"),
                    ({"seed": 2**70}, "expected an integer in"), ({"log_every": 0}, "simulate: log_every = 0")):
        with pytest.raises(ControlError, match=msg):
            ffsm.simulate(model, ctrl, circle, theta0=[0.3, 1.2], **kw)
    assert SEED_MAX == 2**63 - 1


def test_big_seed_attribute_is_stored_as_text(tmp_path):
    # whatever reaches the writer, an integer beyond 64 bits never loses the run at the end
    from ffsm.results.io import _attr_value

    assert _attr_value(2**70) == str(2**70) and _attr_value(2**63 - 1) == 2**63 - 1
    assert _attr_value(-(2**63)) == -(2**63)


# --------------------------------------------------------------------------- writes that fail


def test_a_write_failure_keeps_the_run(runner, tmp_path, monkeypatch):
    import ffsm.study as study

    calls = []

    def disk_full(ds, path, **kw):
        calls.append(Path(path))
        raise OSError(errno.ENOSPC, "No space left on device", str(path))

    monkeypatch.setattr(study, "write_result", disk_full)  # the run's own target; the rescue writes elsewhere
    out = tmp_path / "run"
    res = runner.invoke(app, ["run", str(SCENARIOS / "p2_nominal.toml"), "-c", "PPASTDO", "--horizon", "0.2",
                              "--out", str(out), "--no-figures"])
    assert res.exit_code == 2, res.output
    line = one_line(res.stderr)
    assert calls == [out / "result.nc"]
    assert f"{out / 'result.nc'}: could not be written (No space left on device)" in line
    kept = Path(line.rsplit(" is kept in ", 1)[1])
    ds = read_result(kept)
    assert ds.sizes["time"] == 20 and ds.attrs["status"] == "ok"  # 0.2 s at 1 ms, every 10th sample
    shutil.rmtree(kept.parent)


def test_an_out_that_cannot_be_a_folder_is_refused_before_the_run(runner, tmp_path, monkeypatch):
    import ffsm.study as study

    def must_not_run(*a, **k):
        raise AssertionError("the run started")

    monkeypatch.setattr(study, "simulate", must_not_run)
    blocker = tmp_path / "a-file"
    blocker.write_text("x")
    res = runner.invoke(app, ["run", str(SCENARIOS / "p2_nominal.toml"), "--out", str(blocker / "run")])
    assert res.exit_code == 2 and str(blocker) in one_line(res.stderr)


# --------------------------------------------------------------------------- files that are not results


@pytest.mark.parametrize("command", [["plot"], ["export", "--format", "mat"], ["export", "--format", "csv"]])
def test_plot_and_export_refuse_a_netcdf_that_is_no_ffsm_result(runner, tmp_path, command):
    src = Path(shutil.copy(DATA / "not_a_result.nc", tmp_path / "weather.nc"))
    res = runner.invoke(app, [command[0], str(src), *command[1:], "--out", str(tmp_path / "x")])
    assert res.exit_code == 2, res.output
    line = one_line(res.stderr)
    assert "weather.nc: not an ffsm result" in line and "'ffsm_version'" in line and "'q'" in line
    assert res.stdout == "" and not (tmp_path / "x").exists()
    with pytest.raises(ResultError, match="weather.nc: not an ffsm result"):
        read_result(src, check=True)
    assert "temperature" in read_result(src)  # the library's reader reads any netCDF unless asked to check


# --------------------------------------------------------------------------- the library's calls


def test_integrate_refuses_a_bad_dt():
    m = ffsm.planar_2dof()
    q, v = m.neutral(), np.ones(m.nv)
    for dt in (np.nan, np.inf, "x", 1 + 2j, True, [0.1]):
        with pytest.raises(ModelError, match=r"dt = .*expected a finite real number"):
            ffsm.integrate(m, q, v, dt)
    assert np.allclose(ffsm.integrate(m, q, v, np.float32(0.5)), ffsm.integrate(m, q, v, 0.5))


def test_complex_input_is_refused_not_truncated():
    m = ffsm.planar_2dof()
    q = m.neutral()
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # numpy's ComplexWarning would be the old behaviour
        for bad in (q.astype(complex), list(q.astype(complex) + 1e-3j)):
            with pytest.raises(ModelError, match="q is complex, expected 9 real numbers"):
                ffsm.mass_matrix(m, bad)
        with pytest.raises(ModelError, match="tau is complex"):
            ffsm.forward_dynamics(m, q, np.zeros(m.nv), [1j, 0.0])


def test_forward_dynamics_of_a_model_without_joints():
    # a lone base: tau = [] is its (empty) vector of joint torques; ν̇ = M⁻¹ F_base
    I = np.diag([2.0, 3.0, 4.0])
    base = Model([Body("sat", -1, "base", None, np.eye(4), np.zeros(3), 10.0, np.zeros(3), I)], name="lone")
    assert base.n == 0
    q, v = base.neutral(), np.zeros(6)
    assert np.array_equal(ffsm.forward_dynamics(base, q, v, tau=[]), np.zeros(6))
    a = ffsm.forward_dynamics(base, q, v, tau=[], f_base=[10.0, 0, 0, 0, 0, 8.0])
    assert np.allclose(a, [1.0, 0, 0, 0, 0, 2.0], atol=1e-14)
    with pytest.raises(ModelError, match="tau has shape"):
        ffsm.forward_dynamics(base, q, v, tau=[1.0])


def test_a_non_unit_quaternion_means_its_unit_quaternion():
    # documented in API.md: normalised before use (only a zero quaternion is refused)
    m = ffsm.planar_2dof()
    q = m.configuration([0.3, 1.2], base_quaternion=[0.0, 0.0, 0.6, 0.8])
    q2 = q.copy()
    q2[3:7] *= 2.5
    assert np.allclose(ffsm.frame_pose(m, q2, "tool"), ffsm.frame_pose(m, q, "tool"), atol=1e-15)
    assert np.allclose(ffsm.mass_matrix(m, q2), ffsm.mass_matrix(m, q), atol=1e-13)
    assert np.isclose(np.linalg.norm(ffsm.integrate(m, q2, np.zeros(m.nv), 0.1)[3:7]), 1.0)
    assert "normalised" in (ROOT / "docs" / "API.md").read_text(encoding="utf-8")


def test_a_body_of_negligible_mass_is_refused():
    with pytest.raises(ModelError, match=r"body 'link1': mass 1e-300 kg .* expected at least 1e-09 of it"):
        ffsm.planar_2dof(m1=1e-300)
    ffsm.planar_2dof(m1=1e-6)  # light, but not a typo


# --------------------------------------------------------------------------- silent nonsense → warnings


def test_a_base_lighter_than_its_arm_is_reported_by_check(runner, tmp_path):
    light = edited(SCENARIOS / "p2_nominal.toml", tmp_path / "light.toml", ('builtin = "planar_2dof"',
                                             'builtin = "planar_2dof"\nparams = { m0 = 0.5 }'))
    res = runner.invoke(app, ["check", str(light)])
    assert res.exit_code == 0 and res.stdout.splitlines()[-1] == "ok"
    line = one_line(res.stderr)
    assert line.startswith("ffsm: warning: ") and "light.toml" in line
    assert "the base 'base' (0.5 kg) is lighter than the bodies it carries (7 kg)" in line
    assert ffsm_lines(runner.invoke(app, ["check", str(SCENARIOS / "p2_nominal.toml")]).stderr) == []


def test_a_stock_arm_on_a_light_root_is_reported(runner, tmp_path):
    from importlib import metadata

    try:
        dist = metadata.distribution("example-robot-data")
    except metadata.PackageNotFoundError:
        pytest.skip("example-robot-data is not installed")
    urdf = next((Path(dist.locate_file(f)) for f in dist.files or []
                 if str(f).endswith("ur_description/urdf/ur5_robot.urdf")), None)
    if urdf is None:
        pytest.skip("example-robot-data has no UR5")
    res = runner.invoke(app, ["check", str(urdf)])
    assert res.exit_code == 0
    warned = [x for x in res.stdout.splitlines() if x.startswith("  warning: ")]
    assert any("(4 kg) is lighter than the bodies it carries (16.99 kg)" in x for x in warned), res.stdout


def test_run_warnings_spinning_base_and_joint_limits():
    m = ffsm.planar_2dof()
    m.bodies[1].limits = (-1.0, 1.0)
    t = np.linspace(0.0, 2.0, 201)
    q = np.zeros((t.size, m.nq))
    v = np.zeros((t.size, m.nv))
    assert run_warnings(m, t, q, v) == []
    v[:, 5] = 4.0  # 8 rad in 2 s: more than a turn
    q[:, 7] = np.linspace(0.0, 3.0, t.size)  # joint 1 to 3 rad, its limit 1 rad
    w = run_warnings(m, t, q, v)
    assert len(w) == 2
    assert w[0].startswith("the base turned through 8 rad (1.27 turns, up to 4 rad/s)")
    assert w[1] == "joint 'joint1' went to 3 rad, past its stated limits [-1, 1] rad"
    v[:, 5] = 3.0  # 6 rad: less than a turn
    q[:, 7] = -1.0
    assert run_warnings(m, t, q, v) == []


def test_a_spinning_base_is_reported_after_the_run(runner, tmp_path):
    # a 0.3 kg base under a 7 kg arm keeps the funnel (status ok) but turns through ~12 rad in 16 s
    light = edited(SCENARIOS / "p2_nominal.toml", tmp_path / "light.toml", ('builtin = "planar_2dof"',
                                             'builtin = "planar_2dof"\nparams = { m0 = 0.3, I0 = [0.25, 0.25, '
                                             '0.25] }'))
    res = runner.invoke(app, ["run", str(light), "-c", "PPASTDO", "--horizon", "16", "--out", str(tmp_path / "o"),
                              "--no-figures"])
    assert res.exit_code == 0, res.output
    lines = ffsm_lines(res.stderr)
    assert any("is lighter than the bodies it carries" in x for x in lines)
    spin = [x for x in lines if "the base turned through" in x]
    assert len(spin) == 1 and spin[0].startswith("ffsm: warning: p2_nominal/PPASTDO: the base turned through")
    assert "turned through" in read_result(tmp_path / "o" / "result.nc").attrs["warning"]


# --------------------------------------------------------------------------- messages


def test_rho0_empty_says_what_was_expected():
    with pytest.raises(ScenarioError) as info:
        load(BAD / "rho0_empty.toml")
    assert "rho0 has no value, expected 1 or 2 (one per component)" in str(info.value)
    with pytest.raises(ControlError, match=r"rho0 has 3 values, expected 1 or 2 \(one per component\)"):
        ffsm.Funnel([0.1, 0.1, 0.1], 0.005, 1.0, 0.2, m=2)


def test_a_fast_circle_is_one_line_without_numpy_warnings(runner, tmp_path):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(ScenarioError, match=r"trajectory.omega: value 1e\+300: expected an angular rate with "
                                                r"\|x\| ≤ 1000 rad/s"):
            load(BAD / "omega_huge.toml")
        # within its range, but half a circle per sample at a slow T_s
        slow = edited(SCENARIOS / "p2_nominal.toml", tmp_path / "slow.toml", ("omega = 0.5 ", "omega = 500.0 "),
                      ("Ts = 0.001", "Ts = 0.01"))
        with pytest.raises(ScenarioError, match=r"trajectory.omega: value 500 rad/s .* expected \|omega\| < "
                                                r"π/Ts = 314.159 rad/s"):
            load(slow)
        with pytest.raises(ControlError, match=r"acceleration r ω² = inf m/s², expected a finite one"):
            ffsm.Circle([0.0, 0.0, 0.0], 0.2, 1e300)


@pytest.mark.skipif(FFSM is None, reason="the ffsm program is not installed beside this Python")
def test_a_closed_stdout_pipe_ends_quietly():
    # `ffsm check … | head -1`: the reader goes away; no "Broken pipe" line, no traceback
    proc = subprocess.Popen([FFSM, "check", str(SCENARIOS / "p2_nominal.toml")], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    proc.stdout.close()  # before ffsm writes its first line
    err = proc.stderr.read()
    proc.stderr.close()
    assert proc.wait(timeout=120) == 1
    assert err == b""


def test_help_keeps_brackets_and_whole_option_names(runner):
    res = runner.invoke(app, ["sweep", "--help"], terminal_width=80)
    assert res.exit_code == 0
    text = res.stdout
    assert "Scenario TOML file (its [sweep] or [plant.random])." in text
    assert "[default: every" in text and "[default: all of the" in text
    assert "-c, --controllers, --controller" in text and "…" not in text
    run_help = runner.invoke(app, ["run", "--help"], terminal_width=80).stdout
    assert "-c, --controllers, --controller" in run_help


def test_controller_and_controllers_on_both_commands(runner, tmp_path):
    scen = str(SCENARIOS / "p2_nominal.toml")
    res = runner.invoke(app, ["run", scen, "--controllers", "PPASTDO,PPSMC", "--horizon", "0.05",
                              "--out", str(tmp_path / "a"), "--no-figures"])
    assert res.exit_code == 0, res.output
    assert {p.name for p in (tmp_path / "a").iterdir() if p.is_dir()} == {"PPASTDO", "PPSMC"}
    res = runner.invoke(app, ["run", scen, "--controller", "PPSMC", "--horizon", "0.05", "--out",
                              str(tmp_path / "b"), "--no-figures"])
    assert res.exit_code == 0 and read_result(tmp_path / "b" / "result.nc").attrs["controller"] == "PPSMC"
    sweep = str(SCENARIOS / "p2_sweep.toml")
    for opt in ("--controller", "--controllers"):
        res = runner.invoke(app, ["sweep", sweep, "-n", "1", opt, "PPASTDO", "--horizon", "0.02", "--workers", "1",
                                  "--out", str(tmp_path / opt), "--no-figures", "--no-progress"])
        assert res.exit_code == 0, res.output
        assert "PPASTDO" in res.stdout and "PPSMC" not in res.stdout


# --------------------------------------------------------------------------- docs and defaults


def test_first_run_notice_gives_the_measured_time():
    """The estimate the notice and the README give is the first run measured by benchmarks/bench_cold_start.py
    (its saved numbers, rounded up to 10 s), not a guess."""
    import json
    import math

    from ffsm._cache import FIRST_RUN_SECONDS, first_run_notice

    rows = json.loads((ROOT / "benchmarks" / "results" / "cold_start.json").read_text())["rows"]
    first = next(r for r in rows if r["label"].startswith("first `ffsm run`"))
    assert FIRST_RUN_SECONDS == 10 * math.ceil(first["wall"] / 10)
    assert f"about {FIRST_RUN_SECONDS} s" in first_run_notice("/nonexistent")
    assert f"compiles the kernels (about {FIRST_RUN_SECONDS} s" in (ROOT / "README.md").read_text(encoding="utf-8")


def test_what_the_readme_writes_is_ignored_by_git():
    ignored = (ROOT / ".gitignore").read_text(encoding="utf-8").split()
    for folder in ("/study/", "/runs/", "/sweeps/", "/long/"):
        assert folder in ignored


# --------------------------------------------------------------------------- figures


@pytest.fixture(scope="module")
def study_runs():
    from ffsm.study import simulate_case

    case = load(SCENARIOS / "p2_uncertain.toml")
    return {k: simulate_case(case, k, horizon=0.4) for k in ("PPSMC", "PPASTDO", "GJMComputedTorque")}


def _dashed_levels(ax) -> list[float]:
    return sorted(float(line.get_ydata()[0]) for line in ax.get_lines()
                  if line.get_linestyle() == "--" and len(set(np.ravel(line.get_ydata()))) == 1)


def test_errors_figure_draws_the_funnels_own_steady_bounds(study_runs):
    from ffsm.results import plot_errors

    ds = study_runs["PPASTDO"]
    fig = plot_errors(ds)
    rho_inf, delta = 0.005, 0.2  # p2_uncertain's funnel; e(0) = (−0.05, 0.05)
    ax_x, ax_y = fig.axes[0], fig.axes[2]
    assert np.allclose(_dashed_levels(ax_x), [-rho_inf, delta * rho_inf])  # e_x(0) < 0: (−ρ∞, δρ∞)
    assert np.allclose(_dashed_levels(ax_y), [-delta * rho_inf, rho_inf])  # e_y(0) > 0: (−δρ∞, ρ∞)
    assert np.allclose(_dashed_levels(fig.axes[1]), [-rho_inf, delta * rho_inf])  # the zoom too


def _rgb(c):
    import matplotlib.colors as mcolors

    return np.array(mcolors.to_rgb(c))


def test_study_figures_never_draw_a_controller_in_the_funnels_blue(study_runs):
    from ffsm.results import comparison_figure, normalized_figure
    from ffsm.results.figures import FUNNEL_COLOR, FUNNEL_EDGE

    blues = [_rgb(FUNNEL_COLOR), _rgb(FUNNEL_EDGE), _rgb("C0")]
    for fig in (comparison_figure(study_runs), normalized_figure(study_runs)):
        handles, labels = fig.legends[0].legend_handles, [t.get_text() for t in fig.legends[0].get_texts()]
        for h, lab in zip(handles, labels, strict=True):
            if lab in study_runs:
                assert min(np.abs(_rgb(h.get_color()) - b).sum() for b in blues) > 0.5, (lab, h.get_color())
        assert set(study_runs) <= set(labels)
        colours = {tuple(_rgb(h.get_color())) for h, lab in zip(handles, labels, strict=True) if lab in study_runs}
        assert len(colours) == len(study_runs)


def test_disturbance_figure_has_units_and_its_legend_off_the_curves(study_runs):
    from ffsm.results import plot_disturbance, plot_surface

    fig = plot_disturbance(study_runs["PPASTDO"], zoom_after=0.2)
    labels = [ax.get_ylabel() for ax in fig.axes if ax.get_ylabel()]
    assert labels == ["$D_{x}$ [1/s²]", "$D_{y}$ [1/s²]"]
    assert all(ax.get_legend() is None for ax in fig.axes) and len(fig.legends) == 1  # below the panels
    assert [t.get_text() for t in fig.legends[0].get_texts()] == ["$D$", r"$\hat D$"]
    assert plot_surface(study_runs["PPASTDO"]).axes[0].get_ylabel() == "$s_{x}$ [1/s]"


def test_base_figure_keeps_roll_visible_under_pitch(study_runs):
    from ffsm.results import plot_base

    ax = plot_base(study_runs["PPASTDO"]).axes[1]
    lines = {line.get_label(): line for line in ax.get_lines()}
    roll, pitch = lines["roll"], lines["pitch"]
    assert np.allclose(roll.get_ydata(), 0.0) and np.allclose(pitch.get_ydata(), 0.0)  # planar: they coincide
    assert roll.get_linewidth() > 2 * pitch.get_linewidth() and pitch.get_linestyle() != "-"


def test_key_figure_says_which_case_it_shows(study_runs):
    from ffsm.results import comparison_figure, normalized_figure

    for fig in (normalized_figure(study_runs), comparison_figure(study_runs)):
        title = fig._suptitle.get_text()
        assert "case p2_uncertain: P2, uncertain plant" in title


# --------------------------------------------------------------------------- issue 21: the new surfaces
# (the broken scenario files are in tests/data/bad_scenarios; here: gains beside auto that fail their runs,
# files that are not what a page reads, names from files, the pages' policy, runs that fail at t_c, sweep flags)


def _p2(tmp_path, name: str, *edits) -> Path:
    return edited(SCENARIOS / "p2_nominal.toml", tmp_path / name, *edits)


PPASTDO_GAINS = ("gains = { lam = 30.0, K = 30.0, alpha0 = 5.0, alpha_min = 0.5, omega = 400.0, gamma = 2.0, "
                 "mu = 0.02, eps_beta = 1.0, eta_alpha = 50.0 }")


def test_a_gain_beside_auto_is_verified_like_a_sized_one(runner, tmp_path):
    # within the sampled loop's limits, but too slow to keep the funnel: blamed by name, with what the sizing
    # gives without it; a fixed gain that passes is kept
    slow = _p2(tmp_path, "slow.toml", (PPASTDO_GAINS, "gains = { auto = true, K = 0.01, lam = 0.5 }"))
    res = runner.invoke(app, ["check", str(slow), "-c", "PPASTDO"])
    assert res.exit_code == 2, res.output
    line = [x for x in ffsm_lines(res.stderr) if x.startswith("ffsm: error:")]
    assert len(line) == 1 and "slow.toml: controllers.PPASTDO.gains.K: value 0.01: the gains set beside auto " \
        "(K = 0.01, lam = 0.5) fail the verification runs the sized gains pass" in line[0], res.stderr
    assert "without them the sizing gives K = 30, lam = 30" in line[0]
    kept = _p2(tmp_path, "kept.toml", (PPASTDO_GAINS, "gains = { auto = true, K = 150.0 }"))
    res = runner.invoke(app, ["check", str(kept), "-c", "PPASTDO"])
    assert res.exit_code == 0 and "controller PPASTDO: lam=30, K=150," in res.stdout, res.output


@pytest.fixture(scope="module")
def one_run(tmp_path_factory):
    """A folder of one ``ffsm run`` (PP-ASTDO, 0.05 s): its result.nc and metrics.json."""
    out = tmp_path_factory.mktemp("run") / "run"
    res = CliRunner().invoke(app, ["run", str(SCENARIOS / "p2_nominal.toml"), "-c", "PPASTDO", "--horizon", "0.05",
                                   "--out", str(out), "--no-figures"])
    assert res.exit_code == 0, res.output
    return out


def _copy(folder: Path, tmp_path: Path, name: str) -> Path:
    return Path(shutil.copytree(folder, tmp_path / name))


def _refused(runner, args, *words) -> str:
    res = runner.invoke(app, args)
    assert res.exit_code == 2, res.output
    line = one_line(res.stderr)
    for w in words:
        assert w in line, (w, line)
    return line


def test_report_refuses_files_it_cannot_read_by_name(runner, one_run, tmp_path):
    bad = _copy(one_run, tmp_path, "json")
    (bad / "metrics.json").write_text('{"rms_error_final": [0.1, ')
    _refused(runner, ["report", str(bad)], "metrics.json: not valid JSON (Expecting value at line 1, column 27)")
    (bad / "metrics.json").write_text("[1, 2, 3]")
    _refused(runner, ["report", str(bad)], "metrics.json: a JSON array, expected the metrics.json ffsm run writes")
    (bad / "metrics.json").unlink()
    (bad / "metrics.json").symlink_to("/dev/zero")
    _refused(runner, ["report", str(bad)], "metrics.json: a device, not a regular file")
    assert not (bad / "report.html").exists()


def test_report_of_a_study_checks_its_summary(runner, tmp_path):
    study = tmp_path / "study"
    res = runner.invoke(app, ["run", str(SCENARIOS / "p2_nominal.toml"), "-c", "PPASTDO,PPSMC", "--horizon", "0.05",
                              "--out", str(study), "--no-figures"])
    assert res.exit_code == 0, res.output
    csv = study / "summary.csv"
    good = csv.read_bytes()
    csv.write_bytes(good.replace(b"p2_nominal", b"p2_nom\xffinal", 1))
    _refused(runner, ["report", str(study)], "summary.csv: byte 0xff at line 2", "is not UTF-8 text")
    # two cases make a folder of each: a case named as a path is refused before any path is made of it
    head, first, second = good.decode().splitlines()[:3]
    csv.write_text("\n".join([head, first, second.replace("p2_nominal", "../../outside")]) + "\n")
    _refused(runner, ["report", str(study)], "summary.csv: case '../../outside' cannot be a folder's name")
    csv.write_text("\n".join([head, first.replace("PPASTDO", "../x")]) + "\n")
    _refused(runner, ["report", str(study)], "summary.csv: controller '../x' is not one of ffsm's controllers")
    csv.write_text("a,b\n1,2\n")
    _refused(runner, ["report", str(study)], "summary.csv: no column 'case' (columns: a, b)")
    with open(csv, "wb") as fh:
        fh.truncate(3 << 30)  # sparse: 3 GB on paper
    _refused(runner, ["report", str(study)], "summary.csv: 3.22 GB, more than the 67.1 MB")
    assert not (study / "report.html").exists()


def test_a_case_link_reaches_its_run_whatever_the_name(runner, tmp_path):
    import html

    odd = 'a&b<c>"d\'e f'
    scen = _p2(tmp_path, "odd.toml", ('name = "p2_nominal"', 'name = "a&b<c>\\"d\'e f"'))
    assert load(scen).name == odd
    out = tmp_path / "study"
    assert runner.invoke(app, ["run", str(scen), "-c", "PPASTDO,PPSMC", "--horizon", "0.05", "--out", str(out),
                               "--no-figures"]).exit_code == 0
    assert runner.invoke(app, ["report", str(out)]).exit_code == 0
    page = (out / "report.html").read_text(encoding="utf-8")
    hrefs = [html.unescape(x) for x in re.findall(r'<a href="#([^"]*)"', page)]
    ids = {html.unescape(x) for x in re.findall(r' id="([^"]*)"', page)}
    assert len(hrefs) == 2 and all(h in ids for h in hrefs), (hrefs, sorted(ids))
    assert len(set(hrefs)) == 2 and all(re.fullmatch(r"[\w~.-]+", h) for h in hrefs)  # no character to escape


def test_the_pages_allow_their_own_scripts_only(one_run, runner):
    import base64
    import hashlib

    from ffsm.results.view import csp, page

    text = page("t", "<p>x</p>", replays=False, scripts=["one()", "two()"])
    policy = re.search(r'http-equiv="Content-Security-Policy" content="([^"]*)"', text).group(1)
    scripts = policy.split("script-src ", 1)[1].split(";")[0].split()
    want = [f"'sha256-{base64.b64encode(hashlib.sha256(s.encode()).digest()).decode()}'" for s in ("one()", "two()")]
    assert scripts == want and "unsafe-inline" not in policy.split("style-src")[0]
    assert policy == csp(["one()", "two()"])
    assert runner.invoke(app, ["report", str(one_run)]).exit_code == 0
    report = (one_run / "report.html").read_text(encoding="utf-8")
    policy = re.search(r'content="(default-src[^"]*)"', report).group(1)
    bodies = re.findall(r"<script>(.*?)</script>", report, flags=re.S)
    assert bodies and all(f"'sha256-{base64.b64encode(hashlib.sha256(b.encode()).digest()).decode()}'" in policy
                          for b in bodies)
    assert "'unsafe-inline'" not in policy.split("script-src", 1)[1].split(";")[0]


def test_view_says_what_a_path_is(runner, one_run, tmp_path):
    import xarray as xr

    _refused(runner, ["view", str(one_run)], f"{one_run}: is a folder, expected a result.nc file (the result.nc "
                                             "in it?)")
    _refused(runner, ["view", "/dev/zero"], "/dev/zero: a device, not a regular file; expected a result.nc file")
    ds = xr.load_dataset(one_run / "result.nc")
    q = ds["q"].values.copy()
    q[3, 0] = np.nan
    ds["q"] = (ds["q"].dims, q)
    bad = tmp_path / "nan" / "result.nc"
    bad.parent.mkdir()
    ds.to_netcdf(bad)
    _refused(runner, ["view", str(bad)], f"{bad}: q is not finite at sample 3 (t = 0.03 s)")
    line = _refused(runner, ["view", str(one_run / "result.nc"), "--out", "/proc/x.html"], "/proc/x.html")
    assert ".tmp" not in line and "/proc/." not in line


def test_check_of_a_urdf_refuses_what_no_robot_has(runner, tmp_path):
    from ffsm.testing import gripper_arm_urdf

    huge = tmp_path / "gear.urdf"
    huge.write_text(gripper_arm_urdf().replace('multiplier="-0.8"', 'multiplier="1e300"'))
    _refused(runner, ["check", str(huge)], "gear.urdf: joint 'finger_b': <mimic multiplier='1e300'>, expected "
                                           "|multiplier| ≤ 1000")
    far = tmp_path / "far.urdf"
    far.write_text(gripper_arm_urdf().replace('xyz="0.6 0 0"', 'xyz="1e300 0 0"'))
    _refused(runner, ["check", str(far)], "joint 'elbow': <origin xyz='1e300 0 0'>, expected |xyz| ≤ 1000 m")
    zero = tmp_path / "zero.urdf"
    zero.symlink_to("/dev/zero")
    _refused(runner, ["check", str(zero)], "zero.urdf: a device, not a regular file; expected a URDF file")
    _refused(runner, ["check", "/dev/zero"], "/dev/zero: a device, not a regular file; expected a scenario file")


def test_a_capture_that_fails_at_t_c_keeps_the_run(monkeypatch):
    import ffsm.sim.capture as capture
    from ffsm.study import simulate_case

    def broken(*a, **k):
        raise ModelError("merged: the inertia is singular")

    monkeypatch.setattr(capture, "impact", broken)
    ds = simulate_case(load(DATA / "capture_p2.toml"), "PPASTDO", horizon=10.2)
    assert ds.attrs["status"] == "capture_failed" and ds.attrs["stop_time"] == pytest.approx(10.0)
    assert "merged: the inertia is singular" in ds.attrs["stop_reason"]
    assert 9.9 < ds["time"].values[-1] < 10.0 and np.all(np.isfinite(ds["q"].values))  # all up to t_c


def test_sweep_flags_are_refused_or_capped_by_name(runner, tmp_path):
    from ffsm.sweep import run_sweep
    from ffsm.sweep.execute import capped_workers, default_workers

    scen = SCENARIOS / "p2_sweep.toml"
    for n, word in ((2**63, f"--samples {2**63}: expected an integer in [1, 2**63 − 1]"),
                    (0, "--samples 0: expected an integer in [1, 2**63 − 1]")):
        res = runner.invoke(app, ["sweep", str(scen), "-n", str(n), "-o", str(tmp_path / "no")])
        assert res.exit_code == 2 and word in one_line(res.stderr), res.output
    notes = []
    r = run_sweep(scen, tmp_path / "capped", 1, controllers=["PPASTDO"], workers=10_000, horizon=0.02,
                  figures=False, note=notes.append)
    cores = default_workers()
    assert capped_workers(10_000)[0] == cores and capped_workers(cores) == (cores, None)
    assert r.complete and notes == [f"--workers 10000: this machine gives the sweep {cores} core"
                                    f"{'s' * (cores != 1)}, so it starts {cores} worker{'s' * (cores != 1)}"]


def test_a_sweep_plans_its_samples_as_it_runs_them():
    # the queue holds one sample ahead of what was taken from it, not the sweep (10**18 samples here)
    from ffsm.sweep.run import Pending

    taken = []

    def samples():
        for i in range(10**18):
            taken.append(i)
            yield i, ("PPASTDO",)

    todo = Pending(samples())
    assert todo and todo[0] == (0, ("PPASTDO",)) and taken == [0]
    assert [todo.popleft()[0] for _ in range(3)] == [0, 1, 2] and taken == [0, 1, 2, 3]
    empty = Pending(iter(()))
    assert not empty
    with pytest.raises(IndexError):
        empty.popleft()


@pytest.mark.skipif(FFSM is None, reason="the ffsm program is not installed beside this Python")
def test_a_huge_sweep_starts_storing_at_once_and_a_bad_flag_is_one_line(tmp_path):
    import signal
    import time

    out = tmp_path / "huge"
    proc = subprocess.Popen([FFSM, "sweep", str(SCENARIOS / "p2_sweep.toml"), "-n", str(10**12), "--workers", "1",
                             "-c", "PPASTDO", "--horizon", "0.02", "--no-figures", "--no-progress", "-o", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    t0 = time.monotonic()
    while not list((out / "rows").glob("*.parquet")) and time.monotonic() - t0 < 240 and proc.poll() is None:
        time.sleep(0.5)
    stored = list((out / "rows").glob("*.parquet"))
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert stored, err
    assert proc.returncode == 1 and "sweep interrupted" in err, err
    res = subprocess.run([FFSM, "sweep", str(SCENARIOS / "p2_sweep.toml"), "-n", "1e20", "-o", str(tmp_path / "x")],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 2 and len(res.stderr.splitlines()) == 1, res.stderr
    assert res.stderr.startswith("ffsm: error: Invalid value for '--samples' / '-n'") and "ffsm sweep --help" in \
        res.stderr


def test_numpy_floating_point_warnings_never_reach_the_terminal(capsys, monkeypatch):
    import ffsm.cli as cli

    shown = []
    monkeypatch.setattr(cli, "_python_showwarning", lambda *a, **k: shown.append(a[0]))
    monkeypatch.setitem(cli._state, "debug", False)
    cli._show_warning("overflow encountered in matmul", RuntimeWarning, "x.py", 1)
    assert shown == [] and capsys.readouterr().err == ""
    cli._show_warning("something else", RuntimeWarning, "x.py", 1)  # not numpy's: as Python shows it
    monkeypatch.setitem(cli._state, "debug", True)  # --debug shows them
    cli._show_warning("overflow encountered in matmul", RuntimeWarning, "x.py", 1)
    assert shown == ["something else", "overflow encountered in matmul"]


def test_the_naming_layer_names_the_fields_a_derived_value_was_made_of():
    from ffsm.scenario.load import derived

    with pytest.raises(ScenarioError, match=r"^s\.toml: capture \(mass, grasp\): the target: the numbers made of "
                                            r"them overflow or are singular \(overflow encountered in multiply\)"):
        with derived("s.toml", "capture (mass, grasp)", "the target: "):
            np.array([1e300]) * np.array([1e300])  # an overflow is an error here, not a warning
    with pytest.raises(ScenarioError, match=r"^s\.toml: capture\.estimate: its model: body 'x': mass 0 kg$"):
        with derived("s.toml", "capture.estimate", "its model: "):
            raise ModelError("body 'x': mass 0 kg")
    with derived("s.toml", "x"):
        assert np.array([1e-300]) * np.array([1e-300]) == 0.0  # an underflow is a zero


# --------------------------------------------------------------------------- issue 35: crafted folders, pages

SECRET = "root:x:0:0:do-not-publish-7f3a"


def _secret(tmp_path: Path) -> Path:
    path = tmp_path / "secret.toml"  # a file of the user's, named by a folder handed over
    path.write_text(f"# {SECRET}\n[meta]\nname = 'x'\n", encoding="utf-8")
    return path


def _robustness_folder(tmp_path: Path, **fields) -> Path:
    import json

    folder = tmp_path / "robust"
    folder.mkdir(exist_ok=True)
    study = {"ffsm_version": ffsm.__version__, "controllers": ["PPSMC"], "factors": {}, "boundaries": [],
             "points": [], "seed": 1, "samples": 1, "nominal": True, "steps": 3, **fields}
    (folder / "robustness.json").write_text(json.dumps(study), encoding="utf-8")
    return folder


def _sweep_folder(tmp_path: Path, **fields) -> Path:
    import json

    import pyarrow as pa
    import pyarrow.parquet as pq

    from ffsm.sweep.store import row_schema

    folder = tmp_path / "sweep"
    folder.mkdir(exist_ok=True)
    row = {"sample": 0, "controller": "PPSMC", "seed": 3, "status": "ok", "message": "", "funnel_margin": 0.5,
           "rms_error_final": 0.01}
    pq.write_table(pa.Table.from_pylist([row], schema=row_schema([])), folder / "sweep.parquet")
    (folder / "sweep.json").write_text(json.dumps({"seed": 1, "horizon": 0.1, "parameters": [], **fields}),
                                       encoding="utf-8")
    return folder


@pytest.mark.parametrize("make", [_robustness_folder, _sweep_folder], ids=["robustness", "sweep"])
def test_a_page_never_shows_a_file_its_folder_only_names(runner, tmp_path, make):
    secret = _secret(tmp_path)
    for named in ("/etc/passwd", str(secret)):
        folder = make(tmp_path, scenario=named)
        res = runner.invoke(app, ["report", str(folder)])
        assert res.exit_code == 0, res.output
        page = (folder / "report.html").read_text(encoding="utf-8")
        assert SECRET not in page and "root:x:0:0" not in page
        assert "records neither the scenario&#x27;s text nor its hash" in page, page[:3000]
    # a hash recorded that is not the file's: still not shown, and said so
    folder = make(tmp_path, scenario=str(secret), scenario_sha256="0" * 64)
    assert runner.invoke(app, ["report", str(folder)]).exit_code == 0
    page = (folder / "report.html").read_text(encoding="utf-8")
    assert SECRET not in page and "its hash differs" in page


def test_a_page_shows_the_scenario_its_folder_records(runner, tmp_path):
    import hashlib

    from ffsm.scenario import parse
    from ffsm.sweep.store import scenario_digest

    path = SCENARIOS / "p2_nominal.toml"
    text = path.read_text(encoding="utf-8")
    marker = text.splitlines()[0]
    for make, digest in ((_robustness_folder, hashlib.sha256(text.encode()).hexdigest()),
                         (_sweep_folder, scenario_digest(parse(text)))):
        folder = make(tmp_path, scenario=str(path), scenario_sha256=digest)  # the file whose hash is recorded
        assert runner.invoke(app, ["report", str(folder)]).exit_code == 0
        assert html_text(folder / "report.html").count(marker) == 1
        folder = make(tmp_path, scenario="/nowhere/x.toml", scenario_text=text)  # the text recorded
        assert runner.invoke(app, ["report", str(folder)]).exit_code == 0
        assert html_text(folder / "report.html").count(marker) == 1


def html_text(path: Path) -> str:
    import html

    return html.unescape(path.read_text(encoding="utf-8"))


def test_a_figure_is_embedded_only_if_it_is_the_image_its_name_says(tmp_path):
    from ffsm.results.report import figure

    secret = _secret(tmp_path)
    for name, kind in (("funnel_rate.png", "a PNG"), ("x.gif", "a GIF"), ("x.svg", "an SVG")):
        link = tmp_path / name  # a folder handed over: its figures links to a user's files
        link.symlink_to(secret)
        assert figure(link, "a figure") == f'<p class="note">{name}: not {kind} image, not shown</p>'
    png = tmp_path / "real.png"
    png.write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(8) + (300).to_bytes(4, "big") + (150).to_bytes(4, "big"))
    assert 'src="data:image/png;base64,' in figure(png) and 'width="192" height="96"' in figure(png)


@pytest.mark.parametrize("fields, where", [
    ({"factors": [1, 2]}, "factors: value [1, 2]: Input should be a valid dictionary"),
    ({"factors": {"tau_max": 3}}, "factors.tau_max: value 3: Input should be a valid dictionary"),
    ({"factors": {"tau_max": {"unit": 7}}}, "factors.tau_max.unit: value 7: Input should be a valid string"),
    ({"points": [{"controller": "PPSMC", "factor": "tau_max", "value": 1.0, "samples": 1, "kept": 1,
                  "statuses": [1]}]}, "points[0].statuses: value [1]: Input should be a valid dictionary"),
    ({"points": [{"controller": "PPSMC", "factor": "tau_max", "value": "1", "samples": 1, "kept": 1}]},
     "points[0].value: value '1': Input should be a valid number"),
    ({"boundaries": [{"controller": "PPSMC", "factor": "tau_max", "refused": {"a": 1}}]},
     "boundaries[0].refused: value {'a': 1}: Input should be a valid list"),
    ({"boundaries": None}, "boundaries: value None: Input should be a valid list"),
], ids=["factors", "factors.NAME", "factor-field", "statuses", "value", "refused", "boundaries"])
def test_a_stored_study_of_the_wrong_shape_is_one_line(runner, tmp_path, fields, where):
    folder = _robustness_folder(tmp_path, scenario_text="[meta]\n", **fields)
    line = _refused(runner, ["report", str(folder)], f"robustness.json: {where}")
    assert line.startswith(f"ffsm: error: {folder / 'robustness.json'}: ") and "robustness study" in line
    assert not (folder / "report.html").exists()


def test_a_sweep_manifest_of_the_wrong_shape_is_one_line(runner, tmp_path):
    folder = _sweep_folder(tmp_path, parameters="mass")
    _refused(runner, ["report", str(folder)], "sweep.json: parameters: value 'mass': Input should be a valid list")
    folder = _sweep_folder(tmp_path, parameters=[], seed="1")
    _refused(runner, ["report", str(folder)], "sweep.json: seed: value '1': Input should be a valid integer")


def test_the_study_ffsm_writes_is_read_back_by_its_model(tmp_path):
    from ffsm.pages import report
    from ffsm.robustness import Point, ValueRefused, robustness
    from ffsm.stored import RobustnessRecord, read_stored

    def fake(kind, f, value):  # kept below 0.01 m, refused from there: every kind of record
        if value >= 0.01:
            raise ValueRefused(f"p2: --factor {f.name} = {value:g} {f.unit}: refused", "refused here")
        return Point(kind, f.name, value, 1, 1, 0.1, None, {"ok": 1}, "d", "x")

    robustness(SCENARIOS / "p2_uncertain.toml", tmp_path, controllers=["PPSMC"], factors=["tool_noise"],
               evaluate=fake)
    r = read_stored(tmp_path / "robustness.json", RobustnessRecord, "a robustness study (JSON)")
    assert r.factors["tool_noise"].unit == "m" and r.boundaries[0].refused[0].reason == "refused here"
    assert r.points[0].statuses == {"ok": 1} and r.points[0].median_margin is None
    page = html_text(report(tmp_path))
    assert r.boundaries[0].text in page and "refused here" in page


@pytest.mark.parametrize("args, flag", [
    (["robustness", "P2", "--factor", "", "-o", "OUT"], "--factor ''"),
    (["robustness", "P2", "--factor", "tool_noise,", "-o", "OUT"], "--factor 'tool_noise,'"),
    (["robustness", "P2", "-c", "", "-o", "OUT"], "--controllers ''"),
    (["sweep", "P2", "-n", "2", "-c", "PPSMC,,TaskSMC", "-o", "OUT"], "--controllers 'PPSMC,,TaskSMC'"),
    (["run", "P2", "-c", " ", "-o", "OUT"], "--controllers ' '"),
    (["check", "P2", "-c", ""], "--controllers ''"),
], ids=["factor", "factor-trailing-comma", "robustness-c", "sweep-c", "run-c", "check-c"])
def test_an_empty_name_is_refused_not_read_as_all(runner, tmp_path, args, flag):
    args = [str(SCENARIOS / "p2_uncertain.toml") if a == "P2" else str(tmp_path / "out") if a == "OUT" else a
            for a in args]
    _refused(runner, args, f"{flag}: an empty name; expected one or more names separated by commas")
    assert not (tmp_path / "out").exists()


def _tune_db(kind: str, path: Path) -> None:
    import os
    import sqlite3

    if kind == "folder":
        path.mkdir()
    elif kind == "random":
        path.write_bytes(np.random.default_rng(3).bytes(6000))
    elif kind == "text":
        path.write_text("trials = 3\n")
    elif kind in ("truncated", "other"):
        db = sqlite3.connect(path)
        if kind == "other":  # another program's database: not Optuna's tables
            db.execute("CREATE TABLE people (name TEXT)")
            db.executemany("INSERT INTO people VALUES (?)", [("x" * 500,)] * 200)
        else:  # an Optuna study's tables, then the file cut in half
            db.executescript("CREATE TABLE studies (id INTEGER); CREATE TABLE version_info (v TEXT);")
            db.executemany("INSERT INTO studies VALUES (?)", [(i,) for i in range(20000)])
        db.commit()
        db.close()
        if kind == "truncated":
            os.truncate(path, path.stat().st_size // 2)


@pytest.mark.parametrize("kind, words", [
    ("random", "not a readable SQLite database (file is not a database)"),
    ("text", "not a readable SQLite database (file is not a database)"),
    ("truncated", "not a readable SQLite database (database disk image is malformed)"),
    ("folder", "is a folder, expected the tuning study ffsm tune keeps (SQLite)"),
    ("other", "another program's SQLite database (tables people)"),
])
def test_a_tune_db_that_is_no_study_is_one_line_naming_it(runner, tmp_path, kind, words):
    out = tmp_path / "tune"
    out.mkdir()
    db = out / "tune.db"
    _tune_db(kind, db)
    before = None if kind == "folder" else db.read_bytes()
    line = _refused(runner, ["tune", str(SCENARIOS / "p2_sweep.toml"), "-c", "PPSMC", "--trials", "2", "-n", "1",
                             "-o", str(out), "--no-progress"], str(db.resolve()), words)
    assert "remove it to start the study over, or use another --out" in line
    assert not (out / "trials").exists()  # refused before any trial
    if before is not None:
        assert db.read_bytes() == before  # the file is left as it was (another program's is not written to)


def test_a_robustness_study_limits_its_factors_by_the_horizon_it_runs(tmp_path):
    """--horizon 0.2 on a 20 s scenario: the delay's limit min(2^10 samples, horizon / 4) and T_s's
    min(2^6 T_s, horizon / 20) are of the 0.2 s runs (docs/robustness.md), and nothing above them is run."""
    from ffsm.robustness import KEPT_TO_LIMIT, Point, robustness

    asked = []

    def fake(kind, f, value):  # kept everywhere: each search goes to its limit
        asked.append((f.name, value))
        return Point(kind, f.name, value, 1, 1, 0.1, 0.1, {"ok": 1}, "d", "x")

    st = robustness(SCENARIOS / "p2_uncertain.toml", tmp_path, controllers=["PPSMC"], factors=["delay", "Ts"],
                    horizon=0.2, evaluate=fake)
    delay, ts = st.searches[("PPSMC", "delay")], st.searches[("PPSMC", "Ts")]
    assert delay.status == ts.status == KEPT_TO_LIMIT
    assert delay.limit == pytest.approx(0.2 / 4) and ts.limit == pytest.approx(0.2 / 20)
    assert max(v for n, v in asked if n == "delay") <= 0.05 + 1e-12
    assert max(v for n, v in asked if n == "Ts") <= 0.01 + 1e-12


def _stored_rows(folder: Path) -> None:
    """A sample's part-file, as a sweep stores it (rows/s000000.PPSMC.parquet)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from ffsm.sweep.store import row_schema

    (folder / "rows").mkdir(parents=True)
    row = {"sample": 0, "controller": "PPSMC", "seed": 3, "status": "ok", "message": "", "funnel_margin": 0.5}
    pq.write_table(pa.Table.from_pylist([row], schema=row_schema([])), folder / "rows" / "s000000.PPSMC.parquet")


@pytest.mark.parametrize("manifest", ["", None, "{\"seed\": \"x\"}"], ids=["emptied", "removed", "wrong-type"])
def test_stored_rows_without_a_readable_manifest_are_refused(runner, tmp_path, manifest):
    out = tmp_path / "sweep"
    _stored_rows(out)
    if manifest is not None:
        (out / "sweep.json").write_text(manifest)
    line = _refused(runner, ["sweep", str(SCENARIOS / "p2_sweep.toml"), "-n", "2", "-c", "PPSMC", "--horizon", "0.05",
                             "-o", str(out), "--no-progress"],
                    f"{out}: holds 1 stored sample(s) in rows/ but no readable manifest (", "sweep.json",
                    "what they are a sweep of is unknown")
    assert len(list((out / "rows").iterdir())) == 1 and (manifest is None) == (not (out / "sweep.json").exists())
    assert line


def test_a_robustness_point_without_its_manifest_is_refused(runner, tmp_path):
    import tomllib

    from ffsm.robustness import FACTORS, _for, _tag

    p2 = SCENARIOS / "p2_uncertain.toml"
    f = FACTORS["tool_noise"]
    benign = f.benign(_for(tomllib.loads(p2.read_text()), "PPSMC"), load(p2))
    point = tmp_path / "robust" / "points" / "PPSMC" / "tool_noise" / _tag(benign) / "sweep"
    _stored_rows(point)
    (point / "sweep.json").write_text("")  # emptied: the margins stored are of an unknown scenario
    _refused(runner, ["robustness", str(p2), "-c", "PPSMC", "--factor", "tool_noise", "--horizon", "0.05",
                      "-o", str(tmp_path / "robust"), "--no-progress"],
             f"--factor tool_noise = {_tag(benign)} m: {point}: holds 1 stored sample(s) in rows/ but no readable "
             "manifest")


def test_tune_trials_without_their_study_are_refused(runner, tmp_path):
    import optuna

    out = tmp_path / "tune"
    _stored_rows(out / "trials" / "0123456789ab" / "sweep")
    args = ["tune", str(SCENARIOS / "p2_sweep.toml"), "-c", "PPSMC", "--trials", "2", "-n", "1", "-o", str(out),
            "--no-progress"]
    _refused(runner, args, f"{out}: holds the stored samples of 1 trial(s) in trials/ but no tune.db")
    assert not (out / "tune.db").exists()
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    optuna.create_study(study_name="ffsm-tune", storage=f"sqlite:///{out / 'tune.db'}")  # a study, no settings
    _refused(runner, args, "1 trial(s) in trials/ but its tune.db records no settings")


def _odd_meshes_urdf(folder: Path) -> Path:
    """The Panda on its satellite, its link meshes no reader knows (a .step and an extension-less text file) and
    a package:// mesh that climbs out of its package to a real STL beside it."""
    import trimesh

    from ffsm.testing import known_arm_urdf

    (folder / "meshes").mkdir(parents=True)
    (folder / "meshes" / "link.step").write_text(f"ISO-10303-21; {SECRET}\n")
    (folder / "meshes" / "passwd").write_text(f"{SECRET}:/root:/bin/bash\n")
    (folder / "share" / "my_pkg" / "meshes").mkdir(parents=True)
    trimesh.creation.box(extents=(0.1, 0.1, 0.1)).export(folder / "outside.stl")  # readable, outside the package
    xml = known_arm_urdf()
    for link, name in (("panda_link1", "meshes/link.step"), ("panda_link2", "meshes/passwd"),
                       ("panda_link3", "package://my_pkg/../../outside.stl")):
        tag = f'<link name="{link}">'
        xml = xml.replace(tag, f'{tag}<visual><geometry><mesh filename="{name}"/></geometry></visual>', 1)
    path = folder / "odd.urdf"
    path.write_text(xml, encoding="utf-8")
    return path


def test_a_mesh_no_reader_knows_is_a_capsule_and_package_paths_stay_in_their_package(tmp_path, monkeypatch):
    from ffsm import load_urdf
    from ffsm.results.visuals import locate_mesh, urdf_shapes
    from ffsm.testing import KNOWN_ARM_TOOLS

    monkeypatch.setenv("ROS_PACKAGE_PATH", str(tmp_path / "share"))
    urdf = _odd_meshes_urdf(tmp_path)
    model = load_urdf(urdf, tools=KNOWN_ARM_TOOLS)
    got = urdf_shapes(model, urdf)
    for link in ("panda_link1", "panda_link2", "panda_link3"):  # each drawn as a capsule, no mesh
        kinds = {s.kind for s in got.shapes if s.body == model.body_names.index(link)}
        assert kinds == {"capsule", "cylinder"}, (link, kinds)
    notes = " ".join(got.notes)
    assert "3 visual(s) not drawn" in notes and "link.step: not a mesh trimesh reads (" in notes
    assert "passwd: not a mesh trimesh reads (NotImplementedError)" in notes and SECRET not in notes
    assert "a path that leaves the package is not followed" in got.mesh_summary()
    for name in ("package://../outside.stl", "package://./outside.stl", "package:///outside.stl"):
        assert locate_mesh(name, tmp_path)[0] is None, name  # not a package's name: never a folder above
    assert locate_mesh("package://my_pkg/meshes/../meshes", tmp_path)[0] is None  # inside, but not a file


def test_view_of_a_urdf_with_meshes_no_reader_knows(runner, tmp_path, monkeypatch):
    monkeypatch.setenv("ROS_PACKAGE_PATH", str(tmp_path / "share"))
    _odd_meshes_urdf(tmp_path)
    scenario = tmp_path / "odd.toml"
    scenario.write_text(
        'seed = 0\n[model]\nurdf = "odd.urdf"\ntools = { tool = "panda_hand_tcp" }\n'
        "[initial]\ntheta = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]\n"
        '[trajectory]\nkind = "circle"\nradius = 0.1\nomega = 0.6\nplane_u = [0.0, 1.0, 0.0]\n'
        "plane_w = [0.0, 0.0, 1.0]\ninitial_error = [0.02, -0.02, 0.02]\n"
        '[task]\ncomponents = "position"\nframe = "tool"\n'
        "[funnel]\nrho0 = 0.1\nrho_inf = 0.005\nl = 1.0\ndelta = 0.3\n"
        "[controllers.PPASTDO.gains]\nlam = 20.0\nK = 20.0\nalpha0 = 5.0\nalpha_min = 0.5\nomega = 400.0\n"
        "gamma = 2.0\nmu = 0.02\neps_beta = 1.0\neta_alpha = 50.0\nnull_damping = 2.0\n"
        "[timing]\nhorizon = 0.02\n", encoding="utf-8")
    res = runner.invoke(app, ["run", str(scenario), "-c", "PPASTDO", "--no-figures", "-o", str(tmp_path / "run")])
    assert res.exit_code == 0, res.output
    res = runner.invoke(app, ["view", str(tmp_path / "run" / "result.nc")])
    assert res.exit_code == 0, res.output
    page = html_text(tmp_path / "run" / "view.html")
    assert "passwd: not a mesh trimesh reads (NotImplementedError)" in page and SECRET not in page


def _long_delay(tmp_path: Path, tool: str, horizon: str, ts: str) -> Path:
    return _p2(tmp_path, "delay.toml", ("[timing]\nhorizon = 20.0\nTs = 0.001",
                                        f"[plant.latency]\ntool = {tool}\n\n[timing]\nhorizon = {horizon}\nTs = {ts}"),
               ("log_every = 10", "log_every = 1"))


def test_a_delay_longer_than_the_run_sizes_its_ring_by_the_run(tmp_path):
    """10 s of tool delay at T_s = 1e-7 s is 10⁸ samples; the run has 101: its ring holds 101 rows, not 10⁸
    (6.7 GiB), and the run ends (within 3 GB of address space) with the first measurement held throughout."""
    import resource

    from ffsm.sim.features import Latency, PlantFeatures, ring_rows

    f = PlantFeatures(latency=Latency(tool=10.0, compute=2e-7))
    assert ring_rows(f, 1e-7, 101) == (101, 3) and ring_rows(f, 1e-7) == (10**8 + 1, 3)
    assert ring_rows(PlantFeatures(latency=Latency(tool=3e-7)), 1e-7, 101) == (4, 1)  # shorter than the run
    scenario = _long_delay(tmp_path, "10.0", "1e-5", "1e-7")

    def limit():
        resource.setrlimit(resource.RLIMIT_AS, (3 << 30, 3 << 30))

    res = subprocess.run([FFSM, "run", str(scenario), "-c", "PPSMC", "--no-figures", "-o", str(tmp_path / "run")],
                         capture_output=True, text=True, preexec_fn=limit, timeout=600)
    assert res.returncode == 0, res.stderr
    ds = read_result(tmp_path / "run" / "result.nc")
    assert ds.attrs["status"] == "ok" and ds.sizes["time"] >= 100


def test_delay_rings_beyond_the_memory_are_refused_naming_the_delay_and_ts(runner, tmp_path, monkeypatch):
    # 1 MB: the rings of 10⁴ samples do not fit
    monkeypatch.setattr(sys.modules["ffsm.scenario.load"], "memory_budget", lambda: 10**6)
    scenario = _long_delay(tmp_path, "1.0", "10.0", "1e-4")
    _refused(runner, ["check", str(scenario), "-c", "PPSMC"],
             "delay.toml: plant.latency.tool = 1 s at timing.Ts = 0.0001 s over 100001 samples: delay rings of "
             "0.00264 GB, more than the 0.001 GB a run may use here")


@pytest.mark.parametrize("which", ["nbi", "nbc"], ids=["index", "data"])
def test_a_kernel_cache_file_cut_short_compiles_again_and_says_so(tmp_path, which):
    """A cache file cut short (a full disk, a killed process): the kernel compiles again, one note names the
    file, the cache is rewritten, and the next process loads it quietly."""
    import os

    (tmp_path / "kern.py").write_text("from numba import njit\n\n\n@njit(cache=True)\ndef twice(x):\n"
                                      "    return 2 * x + 1\n")
    script = f"import sys; sys.path.insert(0, {str(tmp_path)!r}); import ffsm, kern; print(kern.twice(20))"
    env = {**os.environ, "FFSM_CACHE_DIR": str(tmp_path / "cache")}
    env.pop("NUMBA_CACHE_DIR", None)

    def run():
        res = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env, timeout=600)
        assert res.returncode == 0 and res.stdout.strip() == "41", res.stderr
        return [x for x in res.stderr.splitlines() if x.startswith("ffsm:")]

    assert run() == []
    (cached,) = (tmp_path / "cache").rglob(f"kern.twice-*.{which}")
    os.truncate(cached, cached.stat().st_size // 2)
    (note,) = run()
    assert note.startswith(f"ffsm: note: the kernel cache's {cached.name} in {cached.parent} cannot be read (")
    assert "compiling that kernel again" in note
    assert run() == []  # rewritten whole


@pytest.mark.parametrize("box, words", [
    ("{ K = [1e-300, 1e300] }", "tune.box.K = [1e-300, 1e+300]: the auto gains scaled to a corner of the box "
                                "(lam × 0.25, K × 1e+300, eta × 0.25) are refused (controllers.PPSMC.gains.K: "
                                "value 3e+301: expected a gain with |x| ≤ 1e+12)"),
    ("{ eta = [0.5, 1e300] }", "tune.box.eta = [0.5, 1e+300]: "),
])
def test_a_tune_box_whose_gains_ffsm_refuses_is_refused_before_any_trial(runner, tmp_path, box, words):
    scenario = edited(SCENARIOS / "p2_sweep.toml", tmp_path / "box.toml",
                      ("[sweep]\n", f"[tune]\nbox = {box}\n\n[sweep]\n"))
    out = tmp_path / "tune"
    line = _refused(runner, ["tune", str(scenario), "-c", "PPSMC", "--trials", "2", "-n", "1", "-o", str(out),
                             "--no-progress"], f"box.toml: {words}")
    assert "expected a box whose gains ffsm accepts" in line and "trials" not in line
    assert not out.exists()  # nothing written, no trial run


# Ctrl-C in a study of many sweeps (ffsm robustness, ffsm tune): each value or trial is a sweep with its own SIGINT
# handler; a SIGINT that lands anywhere, its finish() included, must stop the study

STUDY_DRIVER = r"""
import json, os, random, signal, sys, threading, time
from pathlib import Path

import numba

import ffsm._cache
import ffsm.sweep.execute
import ffsm.sweep.run
from ffsm.robustness import robustness
from ffsm.tune import tune

work, scenarios, mode, count, seed = Path(sys.argv[1]), Path(sys.argv[2]), sys.argv[3], int(sys.argv[4]), \
    int(sys.argv[5])
rng = random.Random(seed)
plain_finish = ffsm.sweep.run.finish


def fire(delay):
    time.sleep(delay)
    fired.append(time.monotonic())
    os.kill(os.getpid(), signal.SIGINT)



def study(j):
    if mode == "compile" and j == 0:  # a sweep alone: stopped, it keeps what it stored and writes its summary
        res = ffsm.sweep.run.run_sweep(scenarios / "p2_sweep.toml", work / "s0", 4, controllers=["PPSMC"],
                                       horizon=0.05, workers=1, figures=False)
        row["summary"] = (work / "s0" / "summary.md").exists()
        return res
    if j % 2 == 0:
        return robustness(scenarios / "p2_uncertain.toml", work / f"r{j}", controllers=["PPSMC"],
                          factors=["tool_noise"], steps=3, horizon=0.05, workers=1)
    return tune(scenarios / "p2_sweep.toml", work / f"t{j}", "PPSMC", trials=30, samples=1, verify_samples=2,
                horizon=0.05, workers=1)


reference = {}
if mode == "random":  # each kind of study run to its end, twice (the first loads the kernels): the random moments
    for j in (-4, -3, -2, -1):  # are drawn within the second's length
        t = time.monotonic()
        study(j)
        reference[j % 2] = time.monotonic() - t
plain_warm = ffsm.sweep.execute._warm
for j in range(count):
    fired = []
    if mode == "finish":  # the SIGINT lands inside a sweep's finish(), every time
        def finish(*a, **k):
            if not fired:
                fired.append(time.monotonic())
                os.kill(os.getpid(), signal.SIGINT)
                time.sleep(0.05)  # the handler runs here, in finish()
            return plain_finish(*a, **k)

        ffsm.sweep.run.finish = finish
    elif mode == "compile":  # a few seconds into the pool's warm-up, which compiles the loop (an empty cache)
        def warm(*a, armed=[], **k):
            if not armed:
                armed.append(1)
                threading.Thread(target=fire, args=(3.0,), daemon=True).start()
            return plain_warm(*a, **k)

        ffsm.sweep.execute._warm = warm
    else:  # at a random moment of the study
        delay = rng.uniform(0.02, 0.9) * reference[j % 2]

        threading.Thread(target=fire, args=(delay,), daemon=True).start()
    row = {"study": j}
    try:
        row["ended"] = "stopped" if getattr(study(j), "interrupted", False) else "returned"
    except KeyboardInterrupt:
        row["ended"] = "interrupted"
    end = time.monotonic()
    late = False
    try:  # a study that ended first: its signal still comes (and is this driver's, not the study's to handle)
        time.sleep(0.1)
        while not fired:
            time.sleep(0.01)
        time.sleep(0.1)
    except KeyboardInterrupt:  # delivered after the study returned (the timer fired as it returned): not its
        late = True
        time.sleep(0.1)
    row["fired_before_end"] = bool(fired) and fired[0] < end and not late
    row["stop_s"] = end - fired[0] if fired and fired[0] < end else None
    row["loop_cached"] = ffsm._cache.is_warm(numba.config.CACHE_DIR)
    print(json.dumps(row), flush=True)
"""


def _cpu_seconds(pid: int) -> float:
    """CPU time of a process and its descendants (Linux /proc): what a hung process does not spend."""
    import os

    tick, procs = os.sysconf("SC_CLK_TCK"), {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        procs[int(stat.parent.name)] = (int(fields[1]), (int(fields[11]) + int(fields[12])) / tick)
    tree, grew = {pid}, True
    while grew:
        grew = False
        for p, (ppid, _) in procs.items():
            if ppid in tree and p not in tree:
                tree.add(p)
                grew = True
    return sum(procs[p][1] for p in tree if p in procs)


def _watched(args, *, idle: float = 60.0, env=None) -> list[dict]:
    """Run ``args`` and collect its JSON lines; a hang is no new line and no CPU spent for ``idle`` seconds
    (not a fixed wall time: a first run compiling the kernels for a minute is progress)."""
    import json
    import queue
    import threading
    import time

    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    lines: queue.Queue = queue.Queue()
    threading.Thread(target=lambda: [lines.put(x) for x in proc.stdout], daemon=True).start()
    err: list[str] = []
    threading.Thread(target=lambda: err.extend(proc.stderr), daemon=True).start()
    rows, last, cpu = [], time.monotonic(), -1.0
    while proc.poll() is None or not lines.empty():
        try:
            rows.append(json.loads(lines.get(timeout=1.0)))
            last = time.monotonic()
        except queue.Empty:
            now_cpu = _cpu_seconds(proc.pid) if proc.poll() is None else cpu
            if now_cpu > cpu + 0.05:
                cpu, last = now_cpu, time.monotonic()
            if time.monotonic() - last > idle:
                proc.kill()
                pytest.fail(f"no progress for {idle:.0f} s (no line, no CPU): hung after study {len(rows)}; "
                            f"{''.join(err)[-2000:]}")
    assert proc.wait() == 0, "".join(err)[-3000:]
    return rows


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="POSIX signals, /proc")
def test_a_ctrl_c_inside_a_sweeps_finish_stops_the_study(tmp_path):
    rows = _watched([sys.executable, "-c", STUDY_DRIVER, str(tmp_path), str(SCENARIOS), "finish", "2", "0"])
    assert [r["ended"] for r in rows] == ["interrupted", "interrupted"], rows  # robustness, then tune
    assert all(r["stop_s"] < 10 for r in rows), rows


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="POSIX signals, /proc")
def test_ctrl_c_at_random_times_always_stops_a_study(tmp_path):
    rows = _watched([sys.executable, "-c", STUDY_DRIVER, str(tmp_path), str(SCENARIOS), "random", "8", "35"])
    assert len(rows) == 8
    for r in rows:  # a study either ended before its signal, or stopped at it
        if r["fired_before_end"]:
            assert r["ended"] == "interrupted" and r["stop_s"] < 10, rows
    assert sum(r["fired_before_end"] for r in rows) >= 6, rows


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="POSIX signals, /proc")
def test_a_ctrl_c_while_a_sweep_compiles_the_loop_stops_the_study_at_once(tmp_path):
    """An empty kernel cache: the pool's warm-up compiles the loop in the sweep's own process (about a minute),
    where no sample's end looks at the stop flag. A Ctrl-C 3 s into it stops a sweep within seconds, the compile
    abandoned (the loop is not in the cache after it), the sweep's summary written; then a study (ffsm tune), its
    compile started again, stops so too."""
    import os

    env = {**os.environ, "FFSM_CACHE_DIR": str(tmp_path / "cache")}
    rows = _watched([sys.executable, "-c", STUDY_DRIVER, str(tmp_path), str(SCENARIOS), "compile", "2", "0"],
                    env=env)
    assert [r["ended"] for r in rows] == ["stopped", "interrupted"], rows  # a sweep, then a study
    assert all(r["fired_before_end"] and r["stop_s"] < 10 for r in rows), rows  # the compile: a minute
    assert not any(r["loop_cached"] for r in rows), rows
    assert rows[0]["summary"], rows



LOST_DRIVER = r"""
import json, os, signal, sys
from pathlib import Path

import ffsm.robustness, ffsm.tune.search

work, scenarios = Path(sys.argv[1]), Path(sys.argv[2])
signal.signal(signal.SIGINT, signal.default_int_handler)


class Finaliser:
    def __del__(self):  # the garbage collector's code: a KeyboardInterrupt raised here is dropped by CPython
        os.kill(os.getpid(), signal.SIGINT)
        for _ in range(1000):  # the handler runs at one of these bytecodes, inside __del__
            pass


def losing(module, name, at, sweeps, lost):
    plain, calls = getattr(module, name), []

    def wrapped(*a, **k):
        calls.append(1)
        if len(calls) == at:
            lost.append(len(sweeps))  # the sweeps begun before the Ctrl-C
            Finaliser()  # dropped at once: the SIGINT lands in its __del__
        return plain(*a, **k)
    setattr(module, name, wrapped)


def counting(module):
    plain, calls = module.run_sweep, []

    def wrapped(*a, **k):
        calls.append(1)
        return plain(*a, **k)
    module.run_sweep = wrapped
    return calls


rows = []
for study, module, name in (("tune", ffsm.tune.search, "scenario_with_gains"),
                            ("robustness", ffsm.robustness, "scenario_text_for")):
    sweeps, lost = counting(module), []
    losing(module, name, 3, sweeps, lost)
    try:
        if study == "tune":
            ffsm.tune.search.tune(scenarios / "p2_sweep.toml", work / "t", "PPSMC", trials=12, samples=1,
                                  verify_samples=1, horizon=0.02, workers=1)
        else:
            ffsm.robustness.robustness(scenarios / "p2_uncertain.toml", work / "r", controllers=["PPSMC"],
                                       factors=["tool_noise"], steps=6, horizon=0.02, workers=1)
        ended = "returned"
    except KeyboardInterrupt:
        ended = "interrupted"
    print(json.dumps({"study": study, "ended": ended, "sweeps": len(sweeps), "before": lost}), flush=True)
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="POSIX signals")
def test_a_ctrl_c_a_finaliser_swallows_still_stops_the_study(tmp_path):
    """CPython drops a KeyboardInterrupt its handler raises inside a finaliser or a weakref callback ("Exception
    ignored in …"); a study the Ctrl-C reached there went on to its end (the random Ctrl-C test above met it in
    a WeakKeyDictionary's callback). Here the SIGINT lands in an object's __del__ before a study's third sweep
    is built: the study still stops, at that sweep (ffsm._sigint records the signal; the next sweep checks)."""
    out = subprocess.run([sys.executable, "-c", LOST_DRIVER, str(tmp_path), str(SCENARIOS)], capture_output=True,
                         text=True, timeout=900)
    import json

    rows = [json.loads(line) for line in out.stdout.splitlines() if line.startswith("{")]
    assert [r["ended"] for r in rows] == ["interrupted", "interrupted"], (rows, out.stderr[-2000:])
    assert "Exception ignored" in out.stderr  # the interrupt was indeed lost where it landed
    for r in rows:  # the sweep after the lost Ctrl-C is the last begun (it checks first, and stops)
        assert r["before"] and r["sweeps"] == r["before"][0] + 1, rows

def test_joint_rates_that_leave_the_funnel_at_once_are_refused_under_initial_dtheta(runner, tmp_path):
    """The start's fault named under its own field (the sizing's nominal run would stop at its first step):
    the momentum file is tests/data/bad_scenarios/auto_nominal_run_stops_at_once.toml; here the joint rates."""
    auto = (PPASTDO_GAINS, 'gains = "auto"')
    fast = _p2(tmp_path, "fast.toml", ("dtheta = [0.0, 0.0]", "dtheta = [99.0, 0.0]"), auto)
    _refused(runner, ["check", str(fast), "-c", "PPASTDO"],
             "fast.toml: initial.dtheta: value [99.0, 0.0]: the initial velocity alone carries the tool out of the "
             "funnel within the first control period (component ", "expected initial joint rates the funnel can hold")
    slow = _p2(tmp_path, "slow.toml", ("dtheta = [0.0, 0.0]", "dtheta = [0.5, 0.0]"), auto)
    res = runner.invoke(app, ["check", str(slow), "-c", "PPASTDO"])  # a drift the funnel holds: sized, not refused
    assert res.exit_code == 0, res.output
