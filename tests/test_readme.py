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
                           ("horizon = 12.0", "horizon = 1.25"), ("log_every = 8", "log_every = 8\nfigures = false"),
                           # a 50 ms berth asks torques beyond the xArm 7's effort limits: unlimited here (the
                           # commands are what is tested, not the saturation: tests/test_actuator_saturation.py)
                           ("", '\n[plant.actuators]\ntau_max = "none"\n')],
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
                text = text + new if not old else text.replace(old, new, 1)  # "": appended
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
    assert sum(x.startswith("ffsm robustness") for x in lines) == 8 and sum(x.startswith("ffsm tune")
                                                                             for x in lines) == 4
    _shortened_scenarios(tmp_path)
    # the scenario copies the tables' commands name, as tools/readme_tables.py writes them (of the shortened files)
    T = _tables_tool()
    T.write_generated(tmp_path, T.TABLES.values(), tmp_path / "scenarios")
    monkeypatch.chdir(tmp_path)
    runner = CliRunner()
    for line in lines:
        if "xarm7_capture_sweep.toml" in line:  # NOT_RUN's reason; the tuning table's test runs a P2 row
            continue
        t0 = time.perf_counter()
        args = _shortened(line) + (["--verify-samples", "2"] if line.startswith("ffsm tune") else [])
        res = runner.invoke(app, args)
        print(f"{time.perf_counter() - t0:6.1f} s  {line}")
        # a shortened search (2 trials of 2 draws, 50 ms) may find no gains that keep the funnel: exit 1 with its
        # report written, the command's documented outcome (docs/tuning.md), not a failure to run it
        no_gains = (line.startswith("ffsm tune") and res.exit_code == 1
                    and "no trial kept the funnel on every training draw" in res.output
                    and (tmp_path / args[args.index("--out") + 1] / "report.html").is_file())
        assert res.exit_code == 0 or no_gains, f"README: {line}\n{res.output}"
        assert "Traceback" not in res.output
    for out in ("robust/p2", "robust/p2_drives", "robust/ur5", "robust/xarm7", "robust/ur5_drives",
                "robust/p2_knows", "robust/ur5_knows", "robust/xarm7_knows"):
        assert (tmp_path / out / "robustness.md").is_file(), out
    for out in ("tune/xarm7_ppsmc", "tune/p2", "tune/p2_tv"):
        assert (tmp_path / out / "tune.json").is_file(), out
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


def test_the_benchmarks_page_is_what_run_all_renders_from_the_saved_numbers(tmp_path):
    """docs/benchmarks.md is `python3 benchmarks/run_all.py --render-only`'s page of benchmarks/results/*.json and
    benchmarks/notes/*.md, byte for byte: nothing on it is written by hand, so a full run_all cannot drop text."""
    out = tmp_path / "benchmarks.md"
    res = subprocess.run([sys.executable, str(README.parent / "benchmarks" / "run_all.py"), "--render-only", "--out",
                          str(out)], capture_output=True, text=True, cwd=README.parent)
    assert res.returncode == 0, res.stderr[-2000:]
    assert out.read_text(encoding="utf-8") == (README.parent / "docs" / "benchmarks.md").read_text(encoding="utf-8")


def test_the_cold_start_times_are_the_benchmarks_and_name_its_commands():
    """README's start-up times are benchmarks/bench_cold_start.py's sentence of its rows (benchmarks/results/
    cold_start.json), each said of the command that row runs: the first reproduce it times is
    `ffsm reproduce --no-animation`; the sentence states the machine's load and the commit measured."""
    import importlib.util
    import json

    path = README.parent / "benchmarks" / "bench_cold_start.py"
    spec = importlib.util.spec_from_file_location("bench_cold_start", path)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    res = json.loads(bench.RESULT.read_text(encoding="utf-8"))
    text = README.read_text(encoding="utf-8")
    said = bench.sentence(res)
    assert f"<!-- cold-start:start -->{said}<!-- cold-start:end -->" in text
    rows = {r["label"]: r["wall"] for r in res["rows"]}
    first = rows["first `ffsm reproduce --no-animation` (empty cache)"]
    assert f"the first `ffsm reproduce --no-animation` with an empty cache {first:.0f} s" in said
    assert f"a warm `ffsm run` of it {rows['warm `ffsm run` P2, PPASTDO']:.1f} s" in said
    assert f"at {res['machine']['git_commit']}" in said and "load average of" in said
    assert "`ffsm reproduce` (no animation)" not in text


def test_the_suites_time_is_the_benchmarks():
    """README's test-suite time is benchmarks/bench_suite.py's sentence of benchmarks/results/suite.json (a clean
    clone, a fresh environment, the README's test command), and that run passed; pytest's summary line parsed."""
    import importlib.util
    import json

    spec = importlib.util.spec_from_file_location("bench_suite", README.parent / "benchmarks" / "bench_suite.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    text = README.read_text(encoding="utf-8")
    path = README.parent / "benchmarks" / "results" / "suite.json"
    if not path.exists():  # the commit the benchmark measures, before it wrote its result: no time stated
        assert f"{bench.BEGIN}{bench.END}" in text
    else:
        res = json.loads(path.read_text(encoding="utf-8"))
        assert res["returncode"] == 0 and res["pytest"]["counts"]["passed"] > 1000
        assert f"{bench.BEGIN}{bench.sentence(res)}{bench.END}" in text
    got = bench.pytest_summary("x\n==== 1861 passed, 3 skipped, 7 warnings in 2057.62s (0:34:17) ====\n")
    assert got == {"counts": {"passed": 1861, "skipped": 3, "warnings": 7}, "seconds": 2057.62}
    assert bench.pytest_summary("no summary") is None
    assert bench.output_tail("a\nWARNING: Location 'x' is ignored\nb") == ["a", "b"]
    assert not any(line.startswith("WARNING:") for line in res["tail"]) if path.exists() else True


# --------------------------------------------------------------------------- the robustness and tuning tables

def _tables_tool():
    """tools/readme_tables.py, imported (it is a script, not a module of ffsm)."""
    import importlib.util

    path = README.parent / "tools" / "readme_tables.py"
    spec = importlib.util.spec_from_file_location("readme_tables", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("readme_tables", mod)
    spec.loader.exec_module(mod)
    return mod


def _shell_lines(block: str) -> list[str]:
    return [x.strip() for b in re.findall(r"```\n(.*?)```", block, flags=re.S) for x in b.splitlines() if x.strip()]


def _rows(block: str) -> list[list[str]]:
    """The table rows of a README block (header and rule left out), each a list of its cells."""
    rows = [[c.strip() for c in line.strip().strip("|").split("|")] for line in block.splitlines()
            if line.startswith("| ")]
    return rows[1:]


_NUM = r"−?[\d.]+(?:e−?\d+)?"


def _robust_cell_numbers(text: str) -> list[tuple[str, float | None, float | None]]:
    """Each '; '-separated part of a robustness cell as (kind, held, failed), read back from its words."""
    T = _tables_tool()
    out = []
    for part in text.split("; "):
        part = re.sub(r" \(`[^`]+`\)$", "", part)  # the folder of a cell's second study
        if m := re.fullmatch(rf"({_NUM})–({_NUM})(?: \(.*\))?", part):
            out.append(("bracketed", T.parse_num(m.group(1)), T.parse_num(m.group(2))))
        elif m := re.fullmatch(rf"kept up to the limit ({_NUM})", part):
            out.append(("kept_to_limit", T.parse_num(m.group(1)), None))
        elif m := re.fullmatch(rf"fails at the benign value ({_NUM})(?: \(margin ({_NUM})\))?", part):
            out.append(("failed_at_benign", None, T.parse_num(m.group(1))))
        elif m := re.fullmatch(rf"kept up to ({_NUM})", part):  # "kept up to h; v refused [i]": two parts
            out.append(("refused", T.parse_num(m.group(1)), None))
        elif m := re.fullmatch(rf"({_NUM}) refused \[\d+\](?: \(.*\))?", part):
            kind, held, _ = out.pop()
            assert kind == "refused", text
            out.append(("refused", held, T.parse_num(m.group(1))))
        else:
            raise AssertionError(f"a cell the test cannot read: {text!r}")
    return out


def test_the_readme_tables_stand_between_their_markers_and_name_their_commands():
    """Each table tools/readme_tables.py writes is a marked block of README.md, showing the commands the tool runs
    (as it runs them), naming each command's output folder with its wall time, and saying when it was measured;
    the tool's estimate of a table's time is read from those stated times."""
    T = _tables_tool()
    text = README.read_text(encoding="utf-8")
    assert set(T.TABLES) == {"robustness-p2", "robustness-arms", "robustness-knows", "tune"}
    walls = T.stated_walls(text)
    for name, table in T.TABLES.items():
        block = _between(text, name)
        assert _shell_lines(block) == [c.line for c in table.commands], name
        assert f"`python3 tools/readme_tables.py --only {name}`" in block
        assert "Measured at ffsm " in block or "Measured before `tools/readme_tables.py` existed" in block
        for c in table.commands:
            assert f"`{c.out}`: " in block.split("Wall clock of each command")[1], (name, c.out)
            if c.args[1].startswith("generated/"):  # a scenario copy the README says what it is
                assert f"`{c.args[1]}`: " in block, c.args[1]
        rows = _rows(block)
        assert rows and all(len(r) == len(_rows(block)[0]) for r in rows), name
        if name != "tune" and "Measured at ffsm " in block:  # every cell in the words the tool writes
            for r in rows:
                for c in r[1:]:
                    assert c == "not run" or _robust_cell_numbers(c), (name, c)
        if name == "tune":  # every case names the command that made it by its --out
            cases = [r[0] for r in rows if r[0]]
            assert len(cases) == len(table.commands)
            for case, c in zip(cases, table.commands, strict=True):
                assert f"`{c.out}`" in case
    assert walls["robust/p2"] > 0
    # a command whose time the README does not state: the estimate says so
    unstated = re.sub(r"`robust/ur5_drives`: [^;.]* wall", "`robust/ur5_drives`: no time stated", text)
    assert "robust/ur5_drives" not in T.stated_walls(unstated)
    assert "robust/ur5_drives: no time stated" in T.estimate(["robustness-arms"], unstated)
    # the interpretation quotes no number of the tables (it reads them; the tool writes them)
    claim = text[text.index("What it says about the paper's claim"):text.index("**A PP-ASTDO that knows its arm.**")]
    for _, rows in ((n, _rows(_between(text, n))) for n in ("robustness-p2", "robustness-arms", "robustness-knows")):
        for r in rows:
            for c in r[1:]:
                for x in re.findall(_NUM, c):
                    assert f" {x} " not in claim and f" {x}," not in claim, x


def test_the_written_tables_are_what_their_commands_wrote(tmp_path):
    """tools/readme_tables.py --short on the P2 robustness table (its two commands, shortened) and the tuning table's
    --min-margin row: every number of the written rows is the one robustness.json / tune.json holds, the
    values evaluated are the points stored, and the README copy's other text is README.md's."""
    import json

    T = _tables_tool()
    written = T.main(["--short", "--only", "robustness-p2", "--keep", str(tmp_path)])
    assert written == tmp_path / "README.md"
    copy = written.read_text(encoding="utf-8")
    original = README.read_text(encoding="utf-8")
    assert copy.replace(_between(copy, "robustness-p2"), "") == original.replace(_between(original, "robustness-p2"),
                                                                                 "")
    block = _between(copy, "robustness-p2")
    studies = {c.out: json.loads((tmp_path / c.out / "robustness.json").read_text()) for c in T.ROBUST_P2.commands}
    assert _shell_lines(block) == ["ffsm " + " ".join(c.shortened()) for c in T.ROBUST_P2.commands]
    assert f"ffsm {studies['robust/p2']['ffsm_version']}, commit " in block
    label = {v: k for k, v in T.LABELS.items()}
    rows = _rows(block)
    assert [label[r[0]] for r in rows] == studies["robust/p2"]["controllers"] == ["PPSMC", "PPASTDO"]
    group = T.ROBUST_P2.groups[0]
    checked = 0
    for r in rows:
        kind = label[r[0]]
        for col, text in zip(T.ROBUST_P2.columns, r[1:], strict=True):
            (got,) = _robust_cell_numbers(text)
            b = next(b for b in studies[group.outs[col.factor][0]]["boundaries"]
                     if (b["controller"], b["factor"]) == (kind, col.factor))
            assert got[0] == b["status"], (kind, col.factor, text)
            for shown, stored in zip(got[1:], (b["held"], b["failed"]), strict=True):
                if shown is not None:
                    assert shown == pytest.approx(stored * col.scale, rel=6e-4), (kind, col.factor, text)
                    checked += 1
    assert checked >= 8
    for out, s in studies.items():
        assert re.search(rf"`{out}`: {len(s['points'])} values, \d+ s wall", block), out
    # the tuning table: one case, its two rows from tune.json (the torque columns over the kept runs)
    import dataclasses

    row = next(c for c in T.TUNE.commands if c.out == "tune/p2")
    tblock = T.run_table(dataclasses.replace(T.TUNE, commands=[row]), tmp_path, True)
    r = json.loads((tmp_path / "tune" / "p2" / "tune.json").read_text())
    (tuned, auto) = _rows(tblock)
    assert "`tune/p2`" in tuned[0] and f"{r['trials']} trials × {r['best_training']['samples']} draws" in tuned[0]
    assert (tuned[1], auto[1]) == ("tuned", "auto")
    for cells, ev in ((tuned, r["tuned_verification"]), (auto, r["auto_verification"])):
        assert cells[2] == f"{ev['kept']}/{ev['samples']}"
        lo, hi = (float(x) for x in re.fullmatch(r"\[([\d.]+), ([\d.]+)\] %", cells[3]).groups())
        assert (lo, hi) == pytest.approx([100 * ev["wilson_95"][0], 100 * ev["wilson_95"][1]], abs=0.051)
        for shown, stored in zip(cells[4:7], (ev["worst_margin"], ev["values"]["tv"], ev["values"]["energy"]),
                                 strict=True):
            assert T.parse_num(shown) == pytest.approx(stored, rel=6e-4)
    # TV, energy and the torque per joint over the kept runs of the verification sweep, whatever the search's objective
    ver = pd_read(Path(r["tuned_verification"]["folder"]), tmp_path)
    kept = ver[ver["status"] == "ok"]
    assert T.parse_num(tuned[5]) == pytest.approx(float(kept["total_variation"].max()), rel=6e-4)
    assert T.parse_num(tuned[6]) == pytest.approx(float(kept["control_energy"].max()), rel=6e-4)
    peaks = np.array([json.loads(x) for x in kept["torque_peak"]]).max(axis=0)
    rms = np.array([json.loads(x) for x in kept["torque_rms"]]).max(axis=0)
    assert [T.parse_num(x) for x in tuned[7].split()] == pytest.approx(peaks.tolist(), rel=6e-4)
    assert tuned[8] == "no limit known" and r["tau_limits"] == [None, None]  # P2 states none
    assert "actuator limits [N m]: none known" in tuned[0]
    assert T.parse_num(tuned[9]) == pytest.approx(float(rms.max()), rel=6e-4)
    # an arm with limits: the largest peak over its limit, and which joint
    ev = {"torque_peak": [300.0, 10.0], "wilson_95": [0.5, 1.0], "kept": 1, "samples": 1, "worst_margin": 0.1,
          "values": {}, "torque_rms": [1.0, 2.0]}
    assert T._ev_cells(ev, [150.0, 28.0])[5:] == ["300 10", "2 (joint 1)", "2"]
    assert re.search(r"`tune/p2`: \d+ s wall", tblock)


def pd_read(folder: Path, work: Path):
    import pandas as pd

    return pd.read_parquet((folder if folder.is_absolute() else work / folder) / "sweep.parquet")


def test_a_robustness_cell_says_each_kind_of_boundary_with_the_studys_numbers():
    """Every status of a boundary (robustness.json) written as a cell and read back: the held and failed values in
    the column's unit, the benign value's margin where it failed there, one note per refusal shared by the
    controllers refused at the same value for the same reason."""
    T = _tables_tool()
    col = T.Column("delay [ms]", "delay", 1e3)

    def b(kind, status, held, failed, refused=(), shape=None, held_margin=None):
        return {"controller": kind, "factor": "delay", "status": status, "held": held, "failed": failed,
                "shape": shape, "held_margin": held_margin, "refused": [{"value": v, "reason": r} for v, r in refused]}

    study = {"scenario": "scenarios/x.toml", "controllers": ["A", "B", "C", "D", "E"],
             "boundaries": [b("A", "bracketed", 0.011, 0.012), b("B", "kept_to_limit", 5.0, None),
                            b("C", "failed_at_benign", None, 0.0), b("D", "refused", 0.00725, 0.00875,
                                                                     [(0.00875, "too stiff")]),
                            b("E", "refused", 0.0005, 0.00875, [(0.00875, "too stiff")], "knife_edge", 0.0012)],
             "points": [{"controller": "C", "factor": "delay", "value": 0.0, "worst_margin": -7.4e-5}]}
    notes: dict = {}
    cells = {k: T.cell(study, k, col, notes) for k in study["controllers"]}
    assert _robust_cell_numbers(cells["A"]) == [("bracketed", 11.0, 12.0)]
    assert _robust_cell_numbers(cells["B"]) == [("kept_to_limit", 5000.0, None)]
    assert _robust_cell_numbers(cells["C"]) == [("failed_at_benign", None, 0.0)]
    assert cells["C"].endswith("(margin −7.4e−5)")
    assert _robust_cell_numbers(cells["D"]) == [("refused", 7.25, 8.75)]
    assert _robust_cell_numbers(cells["E"]) == [("refused", 0.5, 8.75)] and "knife edge: margin 0.0012" in cells["E"]
    assert cells["D"].endswith("refused [1]") and "refused [1]" in cells["E"]
    assert list(notes.items()) == [(("x.toml", "delay", "8.75", "too stiff"), ["D", "E"])]
    assert T.cell(study, "A", T.Column("f", "friction"), notes) == "not run"
