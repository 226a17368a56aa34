"""The README's Python examples run as written (a newcomer copies them)."""

from __future__ import annotations

import re
import shlex
import shutil
import subprocess
import sys
import time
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


# --------------------------------------------------------------------------- the README's table, the docs' commands


def _between(text: str, name: str) -> str:
    return re.search(rf"<!-- {name}:start -->\n(.*?)<!-- {name}:end -->", text, flags=re.S).group(1)


def test_the_readme_summary_is_what_reproduce_writes(tmp_path):
    """The table labelled `study/summary.md` is that file, as `ffsm reproduce` writes it (tools/readme_assets.py
    copies it there): the same columns in the same order, the same numbers."""
    from ffsm.study import reproduce

    reproduce(tmp_path, figures=False, animation=False)
    text = README.read_text(encoding="utf-8")
    assert "`study/summary.md` as `ffsm reproduce` writes it" in text
    assert _between(text, "summary") == (tmp_path / "summary.md").read_text(encoding="utf-8")


DOCS = sorted((README.parent / "docs").glob("*.md"))
#: documented commands this test cannot run here, and why
NOT_RUN = {"--scheduler": "needs a Dask cluster (tests/test_sweep.py runs one in-process)",
           "xarm7_capture_sweep.toml": "its auto gains are sized for the 6 s capture and 4 s berth it declares, "
                                       "and no shortened timing keeps them feasible; tests/test_capture.py builds "
                                       "its samples"}
#: how each scenario is shortened for the test: (old, new) edits of its text
SHORT = {
    "p2_sweep.toml": [("horizon = 20.0", "horizon = 0.05")],
    "xarm7_sweep.toml": [("horizon = 8.0", "horizon = 0.05")],
    "p2_uncertain.toml": [("horizon = 20.0", "horizon = 0.05")],
    "p2_drives.toml": [("horizon = 20.0", "horizon = 0.05")],
    "ur5_satellite.toml": [("horizon = 8.0", "horizon = 0.05")],
    "ur5_drives.toml": [("horizon = 8.0", "horizon = 0.05")],
    # the capture once the first funnel is inside the restarted one (t_c ≥ 1.1 s), a short berth, and no
    # figures (a 7-joint run's figures take longer than its runs)
    "xarm7_capture.toml": [("time = 6.0 ", "time = 1.2 "), ("duration = 4.0", "duration = 0.05"),
                           ("horizon = 12.0", "horizon = 1.25"), ("log_every = 8", "log_every = 8\nfigures = false")],
}


def documented_commands() -> list[tuple[str, str]]:
    """(doc, command) for every `ffsm …` line of a shell block in docs/*.md, and every inline `ffsm …` command
    that names a shipped scenario; synopses (SCENARIO.toml, [options]) and transcripts ($ …) left out."""
    found = []
    for doc in DOCS:
        text = doc.read_text(encoding="utf-8")
        lines = [line.split("#", 1)[0].strip() for block in re.findall(r"```[a-z]*\n(.*?)```", text, flags=re.S)
                 for line in block.splitlines()]
        lines += re.findall(r"`(ffsm [a-z]+ scenarios/[^`]+)`", text)
        for line in lines:
            placeholders = set(re.findall(r"\b[A-Z][A-Z_]{2,}\b", line)) - {"RUN", "STUDY", "SWEEP", "PPSMC",
                                                                            "PPASTDO", "HOST"}
            if line.startswith("ffsm ") and not placeholders and "[" not in line and "|" not in line:
                found.append((doc.name, line))
    first: dict[str, tuple[str, str]] = {}
    for doc, line in found:  # each command once, where it is first shown (what it needs is shown before it)
        first.setdefault(line, (doc, line))
    return list(first.values())


def _shortened(line: str) -> list[str]:
    """A documented command's arguments with few samples and trials (the horizons are the scenario files')."""
    args = shlex.split(line)[1:]
    for i, a in enumerate(args[:-1]):
        if a in ("-n", "--samples", "--trials"):
            args[i + 1] = "2"
    return args


def _shortened_scenarios(folder: Path) -> None:
    """``folder/scenarios``: the shipped scenarios, those of :data:`SHORT` with their edits."""
    (folder / "scenarios").mkdir()
    for path in SCENARIOS.iterdir():
        target = folder / "scenarios" / path.name
        if path.name in SHORT:
            text = path.read_text(encoding="utf-8")
            for old, new in SHORT[path.name]:
                assert old in text, (path.name, old)
                text = text.replace(old, new, 1)
            target.write_text(text, encoding="utf-8")
        else:
            target.symlink_to(path)


def readme_commands() -> list[str]:
    """Every `ffsm …` line of the README's shell blocks but the set-up's and "Your own scenario"'s (tested by
    test_your_own_scenario_commands_run_as_written, on a copied scenario)."""
    text = README.read_text(encoding="utf-8")
    own = text.index("## Your own scenario")
    own_end = text.index("```", text.index("```", own) + 3)
    lines = []
    for m in re.finditer(r"```\n(.*?)```", text, flags=re.S):
        if own <= m.start() <= own_end:
            continue
        for line in m.group(1).splitlines():
            line = line.split("#", 1)[0].strip()
            if line.startswith("ffsm "):
                lines.append(line)
    return lines


def test_every_command_the_readme_shows_runs_as_written(tmp_path, monkeypatch):
    """The README's own commands (tuning, the robustness studies, the report), as written, on the shipped
    scenarios with a shortened horizon and 2 trials or samples: each exits 0 and writes what it says. The
    robustness studies' sweeps are replaced by a kept point at every value (a real study runs about 120 sweeps
    here; tests/test_robustness.py runs them for real, these factors included): the command line, the
    scenario, the factors and controllers it selects, the search, the outputs and the report are the real ones."""
    from typer.testing import CliRunner

    import ffsm.robustness as R
    from ffsm.cli import app

    real = R.robustness

    def kept(kind, f, value):
        return R.Point(kind, f.name, value, 1, 1, 0.1, 0.1, {"ok": 1}, "d", "x")

    monkeypatch.setattr(R, "robustness", lambda *a, **k: real(*a, **{**k, "evaluate": kept}))
    lines = readme_commands()
    assert sum(x.startswith("ffsm robustness") for x in lines) == 4 and any(x.startswith("ffsm tune") for x in lines)
    _shortened_scenarios(tmp_path)
    monkeypatch.chdir(tmp_path)
    runner = CliRunner()
    for line in lines:
        t0 = time.perf_counter()
        res = runner.invoke(app, _shortened(line))
        print(f"{time.perf_counter() - t0:6.1f} s  {line}")
        assert res.exit_code == 0, f"README: {line}\n{res.output}"
        assert "Traceback" not in res.output
    for out in ("robust/p2", "robust/p2_drives", "robust/ur5", "robust/ur5_drives"):
        assert (tmp_path / out / "robustness.md").is_file(), out
    assert (tmp_path / "robust" / "p2" / "report.html").is_file()


def test_every_command_the_docs_show_runs_as_written(tmp_path, monkeypatch):
    """Each documented command, as written, on the shipped scenarios with a shortened horizon (and 2 samples
    for a sweep); pages.md's RUN, STUDY and SWEEP are folders the commands before it wrote."""
    import webbrowser

    from typer.testing import CliRunner

    from ffsm.cli import app

    commands = documented_commands()
    docs_with = {doc for doc, _ in commands}
    assert {"capture.md", "sweep.md", "pages.md"} <= docs_with, docs_with
    assert any("xarm7_sweep.toml --samples 200 --workers 2 --out" in c for _, c in commands)
    _shortened_scenarios(tmp_path)
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(webbrowser, "open", lambda url, *a, **k: True)  # --open, as on a desktop
    runner = CliRunner()
    # pages.md's placeholders: a run, a study and a sweep with sample 17's PP-SMC run kept
    setup = [["run", "scenarios/p2_sweep.toml", "-c", "PPASTDO", "--horizon", "0.05", "--no-figures", "-o", "RUN"],
             ["reproduce", "--horizon", "0.05", "--no-animation", "--no-figures", "--no-report", "-o", "STUDY"],
             ["sweep", "scenarios/p2_sweep.toml", "-n", "18", "-c", "PPSMC", "--keep-results", "--no-figures",
              "--workers", "1", "-o", "SWEEP"]]
    for args in setup:
        t0 = time.perf_counter()
        res = runner.invoke(app, args)
        print(f"{time.perf_counter() - t0:6.1f} s  {args}")
        assert res.exit_code == 0, f"{args}\n{res.output}"
    ran, skipped = [], []
    for doc, line in commands:
        why = next((w for k, w in NOT_RUN.items() if k in line), None)
        if why:
            skipped.append(line)
            continue
        t0 = time.perf_counter()
        res = runner.invoke(app, _shortened(line))
        print(f"{time.perf_counter() - t0:6.1f} s  {line}")
        assert res.exit_code == 0, f"{doc}: {line}\n{res.output}"
        assert "Traceback" not in res.output
        ran.append(line)
    assert len(ran) >= 9 and len(skipped) == 3, (ran, skipped)
    assert (tmp_path / "sweeps" / "xarm7" / "sweep.parquet").is_file()
    assert (tmp_path / "capture" / "PPASTDO" / "result.nc").is_file()
    assert (tmp_path / "arm.html").is_file() and (tmp_path / "SWEEP" / "report.html").is_file()


def test_the_cold_start_times_are_the_benchmarks_and_name_its_commands():
    """README's start-up times are benchmarks/bench_cold_start.py's rows (benchmarks/results/cold_start.json), each
    said of the command that row runs: the first reproduce it times is `ffsm reproduce --no-animation`."""
    import json

    rows = {r["label"]: r["wall"] for r in json.loads((README.parent / "benchmarks" / "results" / "cold_start.json")
                                                      .read_text(encoding="utf-8"))["rows"]}
    text = " ".join(README.read_text(encoding="utf-8").split())
    first = rows["first `ffsm reproduce --no-animation` (empty cache)"]
    assert f"the first `ffsm reproduce --no-animation` with an empty cache {first:.0f} s" in text
    assert f"a warm `ffsm run` of it {rows['warm `ffsm run` P2, PPASTDO']:.1f} s" in text
    assert "`ffsm reproduce` (no animation)" not in text
