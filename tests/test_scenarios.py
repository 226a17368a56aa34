"""Broken scenario files are refused (API.md "Scenario files and the command line").

Each file in ``tests/data/bad_scenarios`` is a small edit of ``p2_nominal.toml``; its first
line says which field the one-line error must name (``# expect: funnel.rho0``). Both
``ffsm check FILE`` and ``ffsm run FILE --out DIR`` must exit with code 2, print exactly one
line on stderr naming the file and that field, write nothing, and show no traceback.
Relative URDF paths in a scenario resolve against the scenario's folder, whatever the cwd.
"""

from __future__ import annotations

import shutil
import warnings
from pathlib import Path

import pytest
from typer.testing import CliRunner

import ffsm
from ffsm._status import PROGRESS
from ffsm.cli import app
from ffsm.errors import ScenarioError
from ffsm.model.urdf import to_urdf
from ffsm.scenario import load

DATA = Path(__file__).parent / "data"
BAD = sorted((DATA / "bad_scenarios").glob("*.toml"))
SCENARIOS = Path(__file__).parents[1] / "scenarios"


def expected_field(path: Path) -> str:
    first = path.read_text(encoding="utf-8").splitlines()[0]
    assert first.startswith("# expect: "), f"{path.name}: first line must be '# expect: FIELD'"
    return first[len("# expect: "):].strip()


def header(path: Path, key: str) -> str | None:
    """A file's ``# value: …`` or ``# expected: …`` line (issue 21's files name the value and what was expected
    too), or None."""
    for line in path.read_text(encoding="utf-8").splitlines()[1:4]:
        if line.startswith(f"# {key}: "):
            return line[len(f"# {key}: "):].strip()
    return None


def assert_names(path: Path, line: str) -> None:
    """The refusal names the file, the field, and where the file says so, the value and what was expected."""
    assert path.name in line and expected_field(path) in line, line
    for key in ("value", "expected"):
        want = header(path, key)
        assert want is None or want in line, f"{path.name}: {key} {want!r} not in {line!r}"


def refusal_lines(stderr: str) -> list[str]:
    """stderr without the stage lines a pipe gets (ffsm._status.PROGRESS), which all come before the rest."""
    lines = stderr.splitlines()
    stages = [i for i, x in enumerate(lines) if x.startswith(PROGRESS)]
    assert stages == list(range(len(stages))), f"a stage line after the refusal:\n{stderr}"
    return lines[len(stages):]


def one_line(stderr: str) -> str:
    lines = refusal_lines(stderr)
    assert len(lines) == 1, f"expected exactly one line on stderr, got {len(lines)}:\n{stderr}"
    assert "Traceback" not in stderr
    return lines[0]


def no_numpy_warning(caught) -> None:
    """No floating-point warning was issued (pytest would catch one before it reached the terminal)."""
    raised = [str(w.message) for w in caught if issubclass(w.category, RuntimeWarning)]
    assert not raised, raised


@pytest.fixture(scope="module")
def runner() -> CliRunner:
    return CliRunner()


def test_corpus_is_complete():
    # the issue asks for at least 15 broken files, each naming its field
    assert len(BAD) >= 15
    fields = {expected_field(p) for p in BAD}
    for required in ("initial.theta", "funnel.rho0", "controllers", "model.urdf", "funnel.delta",
                     "timing.horizon", "model.builtin", "initial.base_quaternion", "plant.mass",
                     "disturbance.joint_torque.amplitude",
                     # issue 11's fuzzing pass: sizes, seeds, strict types, nonsense values
                     "timing.Ts", "output.log_every", "trajectory.omega", "sweep.seed", "body 'link1'",
                     "seed: value -1", "seed: value 1180591620717411303424",
                     # issue 21's: ranges with units, gains beside auto, the sizing's refusals, a [sweep]'s products
                     "capture.mass", "capture.grasp.xyz[0]", "capture.estimate.mass", "capture.twist[5]",
                     "capture.relative_twist[5]", "model.base.com[0]", "model.mount.xyz[2]", "model.base.inertia",
                     "model.gravity[1]", "controllers.PPASTDO.gains.auto", "controllers.PPASTDO.gains.K",
                     "controllers.PPASTDO.gains", "sweep.target_inertia.high", "sweep.tumble_rate.high",
                     "sweep.grasp_offset.low", "capture.after.duration"):
        assert required in fields
    assert sum(header(p, "value") is not None for p in BAD) >= 25


@pytest.mark.parametrize("path", BAD, ids=[p.stem for p in BAD])
def test_check_refuses_with_one_line(runner, path):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = runner.invoke(app, ["check", str(path)])
    assert res.exit_code == 2, res.output
    line = one_line(res.stderr)
    assert line.startswith("ffsm: error: ")
    assert_names(path, line)
    assert "ok" not in res.stdout.split()
    no_numpy_warning(caught)


@pytest.mark.parametrize("path", BAD, ids=[p.stem for p in BAD])
def test_run_refuses_with_one_line(runner, path, tmp_path):
    out = tmp_path / "out"
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = runner.invoke(app, ["run", str(path), "--out", str(out), "--horizon", "0.01"])
    assert res.exit_code == 2, res.output
    line = one_line(res.stderr)
    assert_names(path, line)
    assert not (out / "result.nc").exists()
    no_numpy_warning(caught)


@pytest.mark.parametrize("path", BAD, ids=[p.stem for p in BAD])
def test_load_raises_scenario_error(path):
    # the library refuses the same files with the same one-line ScenarioError (check_start
    # is where a start outside the funnel is found)
    from ffsm.scenario import check_start

    with pytest.raises(ScenarioError) as info, warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_start(load(path))
    msg = str(info.value)
    assert "\n" not in msg
    assert_names(path, msg)
    no_numpy_warning(caught)


def test_start_outside_funnel_names_component_and_numbers(runner):
    # THEORY §7: refused before the run starts, with the component and the numbers
    res = runner.invoke(app, ["check", str(DATA / "bad_scenarios" / "funnel_excludes_start.toml")])
    line = one_line(res.stderr)
    assert "component x" in line
    assert "-0.05" in line and "0.01" in line


def test_good_scenarios_pass_check(runner):
    # the corpus's originals are fine: the errors above come from the edits
    for name in ("p2_nominal.toml", "p2_uncertain.toml"):
        res = runner.invoke(app, ["check", str(SCENARIOS / name)])
        if name == "p2_uncertain.toml":  # the paper's PP-SMC gains fail a stressed verification run: its verdict,
            assert res.exit_code == 2, res.output  # one line (tests/test_plant_verification.py)
            assert "controllers.PPSMC.gains: the gains given fail" in one_line(res.stderr)
            continue
        assert res.exit_code == 0, res.output
        assert res.stdout.splitlines()[-1] == "ok"
        assert refusal_lines(res.stderr) == []


def test_relative_urdf_resolves_against_scenario_file(tmp_path, monkeypatch, runner):
    scen_dir, elsewhere = tmp_path / "scenario", tmp_path / "elsewhere"
    scen_dir.mkdir()
    elsewhere.mkdir()
    (scen_dir / "models").mkdir()
    (scen_dir / "models" / "p2.urdf").write_text(to_urdf(ffsm.planar_2dof()), encoding="utf-8")
    text = (SCENARIOS / "p2_nominal.toml").read_text(encoding="utf-8")
    text = text.replace('builtin = "planar_2dof"', 'urdf = "models/p2.urdf"', 1)
    assert 'urdf = "models/p2.urdf"' in text
    (scen_dir / "s.toml").write_text(text, encoding="utf-8")
    monkeypatch.chdir(elsewhere)  # neither the scenario's folder nor where the URDF is

    case = load(Path("..") / "scenario" / "s.toml")
    assert case.nominal.n == 2 and case.nominal.joint_names == ["joint1", "joint2"]
    assert case.nominal.total_mass == pytest.approx(ffsm.planar_2dof().total_mass)

    res = runner.invoke(app, ["check", "../scenario/s.toml"])
    assert res.exit_code == 0, res.output
    res = runner.invoke(app, ["run", "../scenario/s.toml", "-c", "PPASTDO", "--out", "res", "--horizon", "0.05",
                              "--no-figures"])
    assert res.exit_code == 0, res.output
    assert (elsewhere / "res" / "result.nc").is_file()

    # and a URDF beside the cwd but not beside the scenario is *not* found
    shutil.move(scen_dir / "models", elsewhere / "models")
    res = runner.invoke(app, ["check", "../scenario/s.toml"])
    assert res.exit_code == 2
    line = one_line(res.stderr)
    assert "model.urdf" in line and str(scen_dir / "models" / "p2.urdf") in line
