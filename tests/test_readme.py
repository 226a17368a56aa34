"""The README's Python examples run as written (a newcomer copies them)."""

from __future__ import annotations

import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import ffsm
from ffsm.results import read_result

README = Path(__file__).resolve().parents[1] / "README.md"


def _blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", README.read_text(encoding="utf-8"), flags=re.S)


def test_user_controller_example_keeps_its_funnel(capsys):
    block = next(b for b in _blocks() if "class MyPD" in b)
    env: dict = {}
    exec(compile(block, "README.md", "exec"), env)
    ds = env["ds"]
    assert ds.attrs["status"] == "ok"
    assert ds.sizes["time"] == 2000
    # a plain PD through J_g is no prescribed-performance controller, but on the nominal
    # plant it pulls the 1 cm initial error well inside the funnel
    assert float(np.abs(ds.e.values[-1]).max()) < 1e-3
    assert float(ds.margin.values.min()) > 0


def test_check_command_examples_name_real_files():
    text = README.read_text(encoding="utf-8")
    for rel in re.findall(r"\]\(((?:scenarios|docs)/[^)]+)\)", text):
        assert (README.parent / rel).exists(), rel


# --------------------------------------------------------------------------- the README's commands, as written

FFSM = shutil.which("ffsm", path=str(Path(sys.executable).parent)) or shutil.which("ffsm")
SCENARIOS = README.parent / "scenarios"


def _commands_after(heading: str) -> list[str]:
    """The command lines of the first shell block after ``heading`` (comments dropped)."""
    text = README.read_text(encoding="utf-8")
    block = re.search(r"```\n(.*?)```", text[text.index(heading):], flags=re.S).group(1)
    return [line.split("#", 1)[0].strip() for line in block.splitlines() if line.split("#", 1)[0].strip()]


def _ffsm(line: str, cwd: Path) -> subprocess.CompletedProcess:
    args = shlex.split(line)
    assert args[0] == "ffsm", line
    return subprocess.run([FFSM, *args[1:]], cwd=cwd, capture_output=True, text=True, timeout=600)


def test_your_own_scenario_commands_run_as_written(tmp_path, monkeypatch):
    # each line's arguments, exactly, to the ffsm command (in this process: five interpreter starts
    # would double the test's time; the installed program's exit codes are tested in test_cli.py)
    from typer.testing import CliRunner

    from ffsm.cli import app

    lines = _commands_after("## Your own scenario")
    assert [x.split()[1] for x in lines] == ["check", "run", "plot", "export", "sweep", "view", "report"]
    # "Copy one, edit it": the sweep scenario, two of its controllers, a short horizon
    text = (SCENARIOS / "p2_sweep.toml").read_text(encoding="utf-8")
    text, n = re.subn(r"\[controllers\.(GJMComputedTorque|TaskSMC|SuperTwisting)\]\ngains = [^\n]*\n\n", "", text)
    assert n == 3
    assert "horizon = 20.0" in text
    (tmp_path / "my.toml").write_text(text.replace("horizon = 20.0", "horizon = 0.03"), encoding="utf-8")
    monkeypatch.chdir(tmp_path)
    runner = CliRunner()
    for line in lines:
        args = shlex.split(line)
        assert args[0] == "ffsm", line
        res = runner.invoke(app, args[1:])
        assert res.exit_code == 0, f"{line}\n{res.output}"
        assert "Traceback" not in res.stderr and "warning" not in res.stderr, res.stderr
    for kind in ("PPASTDO", "PPSMC"):  # the layout the lines read (API.md: DIR/CONTROLLER)
        assert (tmp_path / "runs" / "my" / kind / "result.nc").is_file()
    assert (tmp_path / "runs" / "my" / "summary.md").is_file()
    assert (tmp_path / "runs" / "my" / "PPASTDO" / "errors.png").is_file()  # written by run and by plot
    assert (tmp_path / "runs" / "my" / "PPASTDO" / "result.mat").stat().st_size > 1000
    assert (tmp_path / "sweeps" / "my" / "sweep.parquet").is_file()
    assert (tmp_path / "runs" / "my" / "PPASTDO" / "view.html").is_file()
    assert (tmp_path / "runs" / "my" / "report.html").is_file()


@pytest.mark.skipif(FFSM is None, reason="the ffsm program is not installed beside this Python")
def test_the_long_run_ends_where_the_readme_says(tmp_path):
    text = README.read_text(encoding="utf-8").replace("\n", " ")
    hit = re.search(r"`(ffsm run scenarios/p2_nominal\.toml[^`]*)`\)?\s+and it ends between t ≈ ([\d.]+) s and "
                    r"([\d.]+) s with a funnel violation", text)
    assert hit, "the README's long-run sentence moved"
    (tmp_path / "scenarios").symlink_to(SCENARIOS)
    proc = _ffsm(hit.group(1), tmp_path)
    assert proc.returncode == 1, proc.stderr
    assert "funnel_violation" in proc.stdout
    ds = read_result(tmp_path / "long" / "result.nc")
    lo, hi = float(hit.group(2)), float(hit.group(3))
    assert lo - 0.5 <= ds.attrs["violation_time"] <= hi + 0.5
    # "−35° of yaw by then", "θ₂ falls to about 0.2 rad"
    from ffsm.results.figures import base_euler

    yaw = np.degrees(base_euler(ds["q"].values[:, 3:7])[-1, 2])
    assert yaw == pytest.approx(-35.0, abs=1.0)
    assert float(ds["q"].values[-1, 8]) == pytest.approx(0.2, abs=0.03)
    assert "−35° of yaw by then" in text and "θ₂ falls to about 0.2 rad" in text


def test_the_long_runs_end_is_decided_by_round_off():
    """The README's reason for a range: starts 1e-15 rad apart end on different laps, at the times it names,
    each with the same yaw and θ₂."""
    text = README.read_text(encoding="utf-8").replace("\n", " ")
    hit = re.search(r"a start 1e-15 rad apart ends at ([\d.]+), ([\d.]+) or ([\d.]+) s", text)
    assert hit, "the README's round-off sentence moved"
    named = [float(x) for x in hit.groups()]
    from ffsm.results.figures import base_euler
    from ffsm.scenario.load import load

    case = load(SCENARIOS / "p2_nominal.toml")
    kw = dict(case.sim_kwargs, horizon=100.0)
    ends = set()
    for eps in (0.0, 8e-16, 5.2e-15, -6.5e-16, 1.8e-13, -3.7e-15, 3.1e-11, -5.1e-12):
        ds = ffsm.simulate(case.plant, case.controller("PPASTDO"), case.trajectory,
                           **dict(kw, theta0=np.asarray(kw["theta0"], float) + eps))
        t = ds.attrs["violation_time"]
        assert min(abs(t - x) for x in named) <= 0.1, (eps, t)
        ends.add(round(t))
        assert np.degrees(base_euler(ds["q"].values[-1:, 3:7])[0, 2]) == pytest.approx(-35.0, abs=1.0)
    assert len(ends) >= 2, "every start ended on the same lap: the README's range is not needed"
