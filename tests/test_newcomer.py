"""What a newcomer meets first (issue 22): the version, the help, warnings, the exit-code rule, --open,
the live lines of long waits, the skip reasons, and the report's paths, units and seeds."""

from __future__ import annotations

import io
import os
import re
import subprocess
import sys
import warnings
from pathlib import Path

import pytest
from typer.testing import CliRunner

import ffsm
from ffsm import _status
from ffsm.cli import app, judged
from ffsm.scenario import load
from ffsm.study import run_study, simulate_case, write_run

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "scenarios"


@pytest.fixture(scope="module")
def runner() -> CliRunner:
    return CliRunner()


def test_version(runner):
    from importlib.metadata import version

    res = runner.invoke(app, ["--version"])
    assert res.exit_code == 0
    assert res.stdout.strip() == f"ffsm {ffsm.__version__}" == f"ffsm {version('ffsm')}"


def test_top_level_help_cuts_no_description(runner):
    res = runner.invoke(app, ["--help"], terminal_width=80)
    assert res.exit_code == 0
    listed = res.stdout.split("Commands:", 1)[1].strip().splitlines()
    assert len(listed) == len(app.registered_commands) == 10
    for line in listed:  # each command with a whole sentence, on its line
        assert "..." not in line and "…" not in line, line
        assert line.rstrip().endswith("."), line
    assert [line.split()[0] for line in listed] == [c.callback.__name__ for c in app.registered_commands]


def test_model_warnings_point_at_the_callers_line():
    with warnings.catch_warnings(record=True) as got:
        warnings.simplefilter("always")
        ffsm.ets_vii()
    assert len(got) == 3
    assert {w.filename for w in got} == {__file__}  # this line, not one of ffsm's
    # as a user sees them: three lines, no source line under them
    proc = subprocess.run([sys.executable, "-c", "import ffsm; ffsm.ets_vii()"], capture_output=True, text=True,
                          env={**os.environ, "PYTHONPATH": str(ROOT / "src")}, timeout=120)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 3 and all("ModelWarning: model 'ETS-VII (bmsd)': body 'link" in x for x in lines), proc.stderr


def test_one_exit_code_rule():
    assert judged(["PPSMC", "PPASTDO", "GJMComputedTorque"]) == ["PPSMC", "PPASTDO"]
    assert judged(["GJMComputedTorque", "PPASTDO"]) == ["PPASTDO"]
    assert judged(["TaskSMC", "GJMComputedTorque"]) == ["TaskSMC", "GJMComputedTorque"]  # no paper controller
    assert judged(["GJMComputedTorque"], named=True) == ["GJMComputedTorque"]


def _weak_baseline(tmp_path: Path) -> Path:
    """P2 uncertain with PP-ASTDO and a GJM computed torque too soft to keep the funnel."""
    text = (SCENARIOS / "p2_uncertain.toml").read_text(encoding="utf-8")
    text, n = re.subn(r"\[controllers\.(PPSMC|TaskSMC|SuperTwisting)\]\ngains = [^\n]*\n", "", text)
    assert n == 3
    old = "gains = { lam = 30.0, Kp = 400.0, Kd = 40.0 }"
    assert old in text
    path = tmp_path / "weak.toml"
    path.write_text(text.replace(old, "gains = { lam = 1.0, Kp = 1.0, Kd = 1.0 }"), encoding="utf-8")
    return path


def test_a_failing_baseline_is_reported_and_exits_0_a_named_one_exits_1(runner, tmp_path):
    path = _weak_baseline(tmp_path)
    res = runner.invoke(app, ["run", str(path), "--horizon", "1.5", "--no-figures", "-o", str(tmp_path / "a")])
    assert res.exit_code == 0, res.output
    assert re.search(r"GJMComputedTorque\s+funnel_violation", res.stdout)
    assert re.search(r"PPASTDO\s+ok", res.stdout)
    assert "ffsm: note: p2_uncertain/GJMComputedTorque: funnel_violation — a baseline" in res.stderr
    res = runner.invoke(app, ["run", str(path), "-c", "GJMComputedTorque", "--horizon", "1.5", "--no-figures",
                              "-o", str(tmp_path / "b")])
    assert res.exit_code == 1, res.output
    assert "run failed: p2_uncertain/GJMComputedTorque: funnel_violation" in res.stderr


@pytest.fixture(scope="module")
def short_run(tmp_path_factory) -> Path:
    case = load(SCENARIOS / "p2_nominal.toml")
    out = tmp_path_factory.mktemp("run") / "PPASTDO"
    write_run(simulate_case(case, "PPASTDO", horizon=0.2), case, out, figures=False)
    return out / "result.nc"


@pytest.mark.parametrize("command", ["view", "report"])
def test_open_without_a_browser_says_so_and_exits_1(runner, short_run, monkeypatch, command):
    import webbrowser

    opened = []
    target = short_run if command == "view" else short_run.parent
    monkeypatch.setattr(webbrowser, "open", lambda url, *a, **k: opened.append(url) or False)
    res = runner.invoke(app, [command, str(target), "--open"])
    assert res.exit_code == 1, res.output
    page = Path(res.stdout.strip())
    assert page.is_file() and opened == [page.resolve().as_uri()]
    said = [x for x in res.stderr.splitlines() if not x.startswith(_status.PROGRESS)]  # a stage line: the page
    assert said == [f"ffsm: --open: no web browser could be started here; open {page} yourself"]
    monkeypatch.setattr(webbrowser, "open", lambda url, *a, **k: opened.append(url) or True)
    res = runner.invoke(app, [command, str(target), "--open"])
    assert res.exit_code == 0 and [x for x in res.stderr.splitlines() if not x.startswith(_status.PROGRESS)] == [], \
        res.output


# --------------------------------------------------------------------------- live lines


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_a_wait_shows_its_line_on_a_terminal_only(monkeypatch):
    monkeypatch.setitem(_status._on, "enabled", True)
    tty = _Terminal()
    monkeypatch.setattr(sys, "stderr", tty)
    with _status.waiting("sizing PPASTDO's auto gains"):
        assert not _status.shown()  # one line at a time
    assert "sizing PPASTDO's auto gains" in tty.getvalue()
    pipe = io.StringIO()  # a pipe or a log file: one line per stage, none for a run of a series
    monkeypatch.setattr(sys, "stderr", pipe)
    with _status.waiting("sizing PPASTDO's auto gains") as say:
        say("verifying PPASTDO's gains (round 1): 8 runs")
        for i in range(8):
            say(f"verifying PPASTDO's gains (round 1): run {i + 1}/8, mass ×1.2")
        say("verifying PPASTDO's gains (round 1): 8 runs")  # the same stage again: not repeated
        say("PPASTDO refused at T_s = 0.001 s: re-sizing and verifying at T_s = 0.0005 s")
    lines = pipe.getvalue().splitlines()
    assert [re.sub(r"^ffsm: progress \[\d+\.\d s\]: ", "", x) for x in lines] == [
        "sizing PPASTDO's auto gains", "verifying PPASTDO's gains (round 1): 8 runs",
        "PPASTDO refused at T_s = 0.001 s: re-sizing and verifying at T_s = 0.0005 s"], lines
    assert all(x.startswith(_status.PROGRESS) for x in lines)
    monkeypatch.setitem(_status._on, "enabled", False)  # a library call, even on a terminal
    monkeypatch.setattr(sys, "stderr", tty := _Terminal())
    with _status.waiting("sizing"):
        pass
    assert tty.getvalue() == ""


def test_a_check_to_a_pipe_says_each_stage_and_its_refusal_last(tmp_path):
    """``ffsm check`` with stderr to a pipe (a log file): a line per stage as it begins — the sizing, each
    verification round, each candidate of the advice's searches — with the seconds since the start, then the
    refusal as the one ``ffsm: error:`` line, last; the same check on a terminal would show them as a live line."""
    text = (SCENARIOS / "p2_uncertain.toml").read_text(encoding="utf-8")
    text, n = re.subn(r"\[controllers\.(GJMComputedTorque|TaskSMC|SuperTwisting)\]\ngains = [^\n]*\n", "", text)
    assert n == 3  # PP-SMC and PP-ASTDO on auto, a funnel too tight for PP-SMC at 4 ms under a larger disturbance
    text, n = re.subn(r"(\[controllers\.PPASTDO\]\n)gains = [^\n]*\n", r'\1gains = "auto"\n', text)
    assert n == 1
    edits = (("horizon = 20.0", "horizon = 3.0"), ("rho_inf = 0.005", "rho_inf = 0.0005"),
             ("Ts = 0.001", "Ts = 0.004"), ("amplitude = 0.5", "amplitude = 5.0"),
             ("gains = { lam = 30.0, K = 30.0, eta = 600.0 }", 'gains = "auto"'))
    for a, b in edits:
        assert a in text
        text = text.replace(a, b)
    path = tmp_path / "tight.toml"
    path.write_text(text, encoding="utf-8")
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src"), "FFSM_SIZED_DIR": str(tmp_path / "sized")}
    proc = subprocess.run([sys.executable, "-m", "ffsm.cli", "check", str(path)], capture_output=True, text=True,
                          env=env, timeout=900)
    lines = proc.stderr.splitlines()
    stages = [x for x in lines if x.startswith(_status.PROGRESS)]
    rest = [x for x in lines if not x.startswith(_status.PROGRESS) and not x.startswith("ffsm: first run")]
    assert proc.returncode == 2 and len(rest) == 1 and rest[0].startswith("ffsm: error: ") and lines[-1] == rest[0], \
        proc.stderr
    said = [re.fullmatch(r"ffsm: progress \[(\d+\.\d) s\]: (.*)", x).groups() for x in stages]
    times, words = [float(t) for t, _ in said], [w for _, w in said]
    assert times == sorted(times)
    assert any("sizing PPSMC's auto gains" in w for w in words)
    assert any(re.search(r"verifying PPSMC's gains \(round 1\): \d+ runs?$", w) for w in words)
    assert any("re-sizing and verifying at T_s = " in w for w in words)  # the advice's search, each candidate
    assert not any(re.search(r": run \d+/\d+", w) for w in words)  # the runs of a round are not stages
    # PP-SMC refused, PP-ASTDO then sized and accepted: its stages too come before PP-SMC's refusal
    assert any("sizing PPASTDO's auto gains" in w for w in words) and "controllers.PPSMC.gains" in rest[0]
    assert "  controller PPASTDO: " in proc.stdout and "  controller PPSMC: refused" in proc.stdout
    assert len(words) == len(set(words))


def _auto_p2(tmp_path: Path) -> Path:
    text = (SCENARIOS / "p2_nominal.toml").read_text(encoding="utf-8")
    text, n = re.subn(r"\[controllers\.(PPSMC|GJMComputedTorque|TaskSMC|SuperTwisting)\]\ngains = [^\n]*\n", "",
                      text)
    assert n == 4
    text, n = re.subn(r"(\[controllers\.PPASTDO\]\n)gains = [^\n]*\n", r'\1gains = "auto"\n', text)
    assert n == 1
    assert "horizon = 20.0" in text
    path = tmp_path / "auto.toml"
    path.write_text(text.replace("horizon = 20.0", "horizon = 0.3"), encoding="utf-8")
    return path


def test_ffsm_check_shows_which_controller_it_sizes_on_a_terminal(tmp_path):
    import pty

    path = _auto_p2(tmp_path)
    exe = [sys.executable, "-c", "from ffsm.cli import main; main()", "check", str(path)]
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src"), "COLUMNS": "120"}
    master, slave = pty.openpty()
    proc = subprocess.Popen(exe, stdout=subprocess.PIPE, stderr=slave, env=env)
    os.close(slave)
    seen = b""
    while True:
        try:
            chunk = os.read(master, 4096)
        except OSError:
            break
        if not chunk:
            break
        seen += chunk
    out = proc.communicate(timeout=300)[0].decode()
    os.close(master)
    assert proc.returncode == 0, seen
    assert b"p2_nominal: sizing PPASTDO's auto gains (a nominal run of 0.3 s" in seen
    assert out.rstrip().endswith("ok")
    env["FFSM_SIZED_DIR"] = str(tmp_path / "sized-piped")  # a fresh store: the check above stored its sizing
    piped = subprocess.run(exe, capture_output=True, text=True, env=env, timeout=300)
    # in a pipe: no live line (no carriage return, no escape code), a line per stage instead, each said once
    lines = piped.stderr.splitlines()
    assert piped.returncode == 0 and "\r" not in piped.stderr and "\x1b" not in piped.stderr, piped.stderr
    assert lines and all(x.startswith(_status.PROGRESS) for x in lines if "first run" not in x), piped.stderr
    assert any("p2_nominal: sizing PPASTDO's auto gains (a nominal run of 0.3 s" in x for x in lines)
    assert len(lines) == len(set(lines))


def test_a_checks_sized_gains_are_kept_for_the_run_and_the_next_check(tmp_path, monkeypatch):
    """``ffsm check`` of a scenario with auto gains keeps what it sized and verified on disk: ``ffsm run`` of the
    same file and a second check size nothing (the sizing is not called again) and say the same gains; a change to
    the scenario's text sizes afresh, and so does a change to the arm's URDF (its contents are in the key)."""
    import importlib

    import ffsm.sim.gain_check as gain_check
    from ffsm.scenario import sized_store

    load_module = importlib.import_module("ffsm.scenario.load")  # the module (ffsm.scenario.load is a function)
    monkeypatch.setenv("FFSM_SIZED_DIR", str(tmp_path / "sized"))
    calls = []
    real = gain_check.size_gains
    monkeypatch.setattr(gain_check, "size_gains", lambda *a, **k: calls.append(k["controllers"]) or real(*a, **k))
    path = _auto_p2(tmp_path)
    runner = CliRunner()

    def fresh_process():  # what a new `ffsm` process starts with: nothing sized in memory
        monkeypatch.setattr(load_module, "_SIZED", {})

    fresh_process()
    first = runner.invoke(app, ["check", str(path)])
    assert first.exit_code == 0, first.output
    assert calls == [("PPASTDO",)] and len(list((tmp_path / "sized").glob("*.json"))) == 1
    fresh_process()
    run = runner.invoke(app, ["run", str(path), "-c", "PPASTDO", "--out", str(tmp_path / "run"), "--no-figures"])
    assert run.exit_code == 0, run.output
    assert calls == [("PPASTDO",)]  # the run started from the check's gains
    fresh_process()
    again = runner.invoke(app, ["check", str(path)])
    assert again.exit_code == 0 and calls == [("PPASTDO",)]
    assert again.stdout == first.stdout and "sizing" not in again.stderr  # the same verdict and gains, at once
    # another text: sized again (a comment is text too)
    path.write_text(path.read_text(encoding="utf-8") + "\n# edited\n", encoding="utf-8")
    fresh_process()
    assert runner.invoke(app, ["check", str(path)]).exit_code == 0 and calls == [("PPASTDO",)] * 2
    # the URDF's contents are in the key: the same text, an edited arm file, another key
    urdf = tmp_path / "arm.urdf"
    urdf.write_text((SCENARIOS / "robots" / "xarm7.urdf").read_text(encoding="utf-8"), encoding="utf-8")
    text = path.read_text(encoding="utf-8")
    before = sized_store.key(text, "PPASTDO", True, urdf)
    assert sized_store.key(text, "PPASTDO", True, urdf) == before
    urdf.write_text(urdf.read_text(encoding="utf-8").replace('<mass value="', '<mass value="1', 1), encoding="utf-8")
    assert sized_store.key(text, "PPASTDO", True, urdf) != before
    assert sized_store.key(text, "PPASTDO", False, urdf) != sized_store.key(text, "PPASTDO", True, urdf)
    assert sized_store.key(text, "PPASTDO", True, urdf, given=True) != sized_store.key(text, "PPASTDO", True, urdf)
    # a stored file that is not what is expected is ignored (sized again), never trusted
    for f in (tmp_path / "sized").glob("*.json"):
        f.write_text('{"format": 1, "sized": {"gains": 3}}', encoding="utf-8")
    fresh_process()
    assert runner.invoke(app, ["check", str(path)]).exit_code == 0 and calls == [("PPASTDO",)] * 3


def _on_a_terminal(argv: list[str], env: dict) -> tuple[int, list[tuple[float, bytes]]]:
    """Run ``argv`` with stdout and stderr on a pseudo-terminal of 40 × 120 characters: its exit code and what it
    wrote, chunk by chunk, each with the time it came (s from the start)."""
    import fcntl
    import pty
    import select
    import struct
    import termios
    import time

    pid, fd = pty.fork()
    if pid == 0:  # the child: the command, its output on the terminal
        try:
            os.execve(argv[0], argv, env)
        finally:
            os._exit(127)
    fcntl.ioctl(fd, termios.TIOCSWINSZ, struct.pack("HHHH", 40, 120, 0, 0))
    t0, chunks = time.monotonic(), []
    while True:
        if select.select([fd], [], [], 1.0)[0]:
            try:
                data = os.read(fd, 65536)
            except OSError:  # the terminal closed: the child ended
                break
            if not data:
                break
            chunks.append((time.monotonic() - t0, data))
    _, status = os.waitpid(pid, 0)
    os.close(fd)
    return os.waitstatus_to_exitcode(status), chunks


def test_every_phase_of_reproduce_shows_a_live_line_on_a_terminal(tmp_path):
    """``ffsm reproduce`` in a terminal: from its first line to its last, the terminal is never left unchanged for
    more than 3 s (its live lines are redrawn every half second: ffsm._status.kept_live) — through the loading of
    the scenarios, the runs and their GIF, the figures after them and the report. It once showed nothing for two
    minutes while the runs went on (the study's bar was redrawn only when a run's figures were done)."""
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src"), "TERM": "xterm"}
    code, chunks = _on_a_terminal([sys.executable, "-c", "from ffsm.cli import main; main()", "reproduce",
                                   "--out", str(tmp_path / "study"), "--horizon", "0.3"], env)
    text = b"".join(d for _, d in chunks).decode(errors="replace")
    assert code == 0, text[-2000:]
    # the phases that last (a spinner of a phase shorter than its first redraw, the key figure's, need not show:
    # the gaps below are the property)
    for said in ("loading the study's scenarios", "p2_nominal, p2_uncertain:", "10/10", "report.html"):
        assert said in text, said
    times = [t for t, _ in chunks]
    gaps = sorted((b - a, a) for a, b in zip(times[:-1], times[1:], strict=True))
    assert gaps[-1][0] < 3.0, (gaps[-3:], text[-1500:])


def test_the_study_bar_names_what_it_runs(tmp_path, capsys):
    cases = [load(SCENARIOS / "p2_nominal.toml")]
    run_study(cases, tmp_path, controllers=["PPASTDO"], figures=False, progress=True, horizon=0.05)
    err = capsys.readouterr().err
    assert "p2_nominal: " in err and "study:" not in err


@pytest.mark.parametrize("cached", [False, True])
def test_the_study_bar_starts_after_the_compile(tmp_path, monkeypatch, cached):
    """With the kernels not cached, a two-sample run compiles them before the bar starts, so that the bar's rate
    and time left are of runs, not of the compile (ffsm.study._compile_before_the_bar)."""
    import tqdm

    import ffsm.study as study
    from ffsm import _cache

    events = []
    simulate_case = study.simulate_case

    def recorded(case, kind, **kw):
        events.append(("run", kw.get("horizon")))
        return simulate_case(case, kind, **kw)

    class Bar(tqdm.tqdm):
        def __init__(self, *a, **kw):
            events.append(("bar", kw.get("total")))
            super().__init__(*a, **kw)

    monkeypatch.setattr(study, "simulate_case", recorded)
    monkeypatch.setattr(tqdm, "tqdm", Bar)
    monkeypatch.setattr(_cache, "is_warm", lambda folder: cached)
    case = load(SCENARIOS / "p2_nominal.toml")
    run_study([case], tmp_path, controllers=["PPASTDO", "PPSMC"], figures=False, progress=True, horizon=0.05)
    runs = [("run", 0.05), ("run", 0.05)]
    assert events == ([("bar", 2)] if cached else [("run", 2 * case.sim_kwargs["Ts"]), ("bar", 2)]) + runs


# --------------------------------------------------------------------------- docs

def test_pytest_summary_says_why_tests_skipped(tmp_path):
    (tmp_path / "conftest.py").write_text((ROOT / "tests" / "conftest.py").read_text(encoding="utf-8"))
    (tmp_path / "test_x.py").write_text("import pytest\n\ndef test_a():\n    pytest.skip('no chromium on PATH')\n")
    proc = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(tmp_path)],
                          capture_output=True, text=True, cwd=tmp_path, timeout=120)
    assert "why tests were skipped" in proc.stdout and "1 skipped: no chromium on PATH" in proc.stdout, proc.stdout
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    assert "Debian's `chromium`" in readme and "skipped, and pytest's summary says so and why" in readme


def test_scenario_comments_do_not_restate_what_ffsm_check_computes():
    for path in SCENARIOS.glob("*.toml"):
        comments = "\n".join(line for line in path.read_text(encoding="utf-8").splitlines()
                             if line.lstrip().startswith("#"))
        assert not re.search(r"needs?[^.\n]*\(about [\d.]+ ?ms\)", comments), path.name


# --------------------------------------------------------------------------- the report's text

def test_study_report_names_scenarios_relative_to_it_with_units(runner, tmp_path):
    user = tmp_path / "zq_user_folder" / "work"
    user.mkdir(parents=True)
    mine = user / "mine.toml"
    mine.write_text((SCENARIOS / "p2_nominal.toml").read_text(encoding="utf-8").replace(
        'name = "p2_nominal"', 'name = "mine"'), encoding="utf-8")
    study = user / "study"
    run_study([load(mine), load(SCENARIOS / "p2_uncertain.toml")], study, controllers=["PPASTDO"], figures=False,
              horizon=0.1)
    res = runner.invoke(app, ["report", str(study)])
    assert res.exit_code == 0, res.output
    text = (study / "report.html").read_text(encoding="utf-8")
    assert str(tmp_path) not in text and "zq_user_folder" not in text  # the folders of the one who wrote it
    assert "(../mine.toml)" in text
    assert "(scenarios/p2_uncertain.toml, shipped with ffsm)" in text
    assert "shipped with ffsm)" not in text.replace("(scenarios/p2_uncertain.toml, shipped with ffsm)", "")
    head = text[text.index('<table class="data sortable summary">'):]
    head = head[:head.index("</thead>")]
    for col, unit in (("total_<wbr>variation", "N m"), ("settling_<wbr>time", "s"),
                      ("control_<wbr>energy", "N² m² s"), ("base_<wbr>attitude_<wbr>max", "rad")):
        assert re.search(rf"{re.escape(col)}<span class=unit>\[{re.escape(unit)}\]</span>", head), col
    assert head.count("</th>") == 13


def test_a_table_shows_seeds_as_integers():
    from ffsm.results.report import fmt, table

    assert fmt(1454012345) == "1454012345"
    assert fmt(0.000123456) == "1.235e-04"
    html = table(["sample", "seed"], [{"sample": 3, "seed": 1454012345}], numeric=["sample", "seed"])
    assert ">1454012345</td>" in html and "e+09" not in html
