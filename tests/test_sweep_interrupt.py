"""Ctrl-C during a sweep, and which failed runs a sweep keeps in full (issue 11).

A sweep once hung after Ctrl-C about one time in six (the main process and its workers each
waiting on a lock or a pipe) and wrote no table of what had finished. Here 20 SIGINTs land at
random times in a process that runs one sweep after another; every sweep must stop within a few
seconds, leave no thread behind, and keep ``sweep.parquet`` and ``summary.md`` of what it stored;
the process must then exit. The command line is interrupted for real too.
"""

from __future__ import annotations

import json
import os
import queue
import random
import re
import shutil
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from ffsm.sweep import read_rows, run_sweep
from ffsm.sweep.store import KeptRuns, run_path

SCENARIOS = Path(__file__).parents[1] / "scenarios"
FFSM = shutil.which("ffsm", path=os.path.dirname(sys.executable)) or shutil.which("ffsm")
posix = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="POSIX signals and fork")

DRIVER = textwrap.dedent("""
    import json, os, random, signal, sys, threading, time
    from pathlib import Path
    from ffsm.sweep import run_sweep

    work, scenario, count, seed = Path(sys.argv[1]), sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
    rng = random.Random(seed)
    print(json.dumps({"imported": True}), flush=True)
    for j in range(count):
        delay = rng.uniform(0.05, 1.5)
        fired = []

        def fire():
            time.sleep(delay)
            fired.append(time.monotonic())
            os.kill(os.getpid(), signal.SIGINT)

        threading.Thread(target=fire, daemon=True).start()
        row = {"delay": delay}
        try:
            r = run_sweep(scenario, work / f"s{j}", 100000, controllers=["PPASTDO"], horizon=0.05, workers=2,
                          figures=False, keep_worst=0)
            row.update(interrupted=r.interrupted, stored=len(r.table), missing=r.missing)
        except KeyboardInterrupt:  # before the sweep began (building the case): nothing ran, nothing to keep
            row.update(interrupted=None)
        end = time.monotonic()
        while not fired:
            time.sleep(0.01)
        row["stop_s"] = end - fired[0]
        row["lingering"] = [t.name for t in threading.enumerate()
                            if t is not threading.main_thread() and not t.daemon and t.is_alive()]
        print(json.dumps(row), flush=True)  # one line per sweep: the test's measure of progress
""")


def _single_sweep_seconds(work: Path) -> float:
    """How long one short uninterrupted sweep takes on this machine now (the second of two: the first may
    compile the kernels); the hang test's time limits are multiples of it, so they measure the sweep, not the
    machine's load."""
    seconds = []
    for j in range(2):
        t0 = time.monotonic()
        run_sweep(SCENARIOS / "p2_sweep.toml", work / f"warm{j}", 2, controllers=["PPASTDO"], horizon=0.05, workers=2,
                  figures=False, keep_worst=0, progress=False)
        seconds.append(time.monotonic() - t0)
    return seconds[-1]


def _lines_until_silent(proc: subprocess.Popen, silence: float) -> list[str]:
    """The lines ``proc`` prints until it exits; fails the test as hung when it prints nothing new for
    ``silence`` seconds (a slow machine only makes the lines come slower; a hang stops them)."""
    lines: queue.Queue = queue.Queue()

    def read():
        for line in proc.stdout:
            lines.put(line)
        lines.put(None)

    threading.Thread(target=read, daemon=True).start()
    out = []
    while True:
        try:
            line = lines.get(timeout=silence)
        except queue.Empty:
            proc.kill()
            pytest.fail(f"nothing new for {silence:.0f} s after {len(out) - 1} of the sweeps: a sweep hung after "
                        f"Ctrl-C (last line: {out[-1:]})")
        if line is None:
            break
        out.append(line)
    try:
        proc.wait(timeout=silence)
    except subprocess.TimeoutExpired:
        proc.kill()
        pytest.fail(f"the process did not exit within {silence:.0f} s of its last sweep")
    return out


@posix
def test_twenty_interrupts_at_random_times_always_stop_and_keep_a_summary(tmp_path):
    single = _single_sweep_seconds(tmp_path)
    # a sweep here: a delay of at most 1.5 s, then the stop; a hang is no new line for much longer than that
    silence = 30.0 + 40.0 * single
    stop_limit = max(5.0, 20.0 * single)  # "stops within a few seconds": 5 s when one sweep takes 0.25 s
    err_path = tmp_path / "stderr.txt"
    with open(err_path, "w") as err:
        proc = subprocess.Popen([sys.executable, "-c", DRIVER, str(tmp_path), str(SCENARIOS / "p2_sweep.toml"), "20",
                                 "11"], stdout=subprocess.PIPE, stderr=err, text=True)
        lines = _lines_until_silent(proc, silence)
    stderr = err_path.read_text(encoding="utf-8")
    assert proc.returncode == 0, stderr[-2000:]
    assert json.loads(lines[0]) == {"imported": True}
    runs = [json.loads(line) for line in lines[1:]]
    assert len(runs) == 20
    stopped = [r for r in runs if r["interrupted"] is not None]
    assert len(stopped) >= 15  # most signals land inside the sweep (the rest before it began)
    for j, r in enumerate(runs):
        assert r["stop_s"] < stop_limit, (j, r, single)
        assert r["lingering"] == [], (j, r)
        if r["interrupted"] is None:
            continue
        assert r["interrupted"] is True, (j, r)
        out = tmp_path / f"s{j}"
        table = pd.read_parquet(out / "sweep.parquet")
        assert len(table) == r["stored"] == len(read_rows(out))  # the table is what is stored
        assert not table.duplicated(["sample", "controller"]).any()
        assert r["missing"] == 100000 - r["stored"]
        summary = (out / "summary.md").read_text(encoding="utf-8")
        assert "Interrupted (Ctrl-C)" in summary and f"Stored rows: {r['stored']} of 100000" in summary
    assert sum(r.get("stored", 0) > 0 for r in stopped) >= 5  # and many had stored samples by then


@posix
@pytest.mark.skipif(FFSM is None, reason="the ffsm program is not installed beside this Python")
def test_ctrl_c_on_the_command_line(tmp_path):
    rng = random.Random(5)
    for j in range(3):
        out = tmp_path / f"cli{j}"
        err_path = tmp_path / f"err{j}.txt"
        with open(err_path, "w") as err:
            proc = subprocess.Popen([FFSM, "sweep", str(SCENARIOS / "p2_sweep.toml"), "-n", "100000", "-o", str(out),
                                     "-c", "PPASTDO", "--horizon", "0.05", "-j", "2", "--no-figures"],
                                    stdout=subprocess.PIPE, stderr=err, text=True)
        deadline = time.monotonic() + 120
        while not re.search(r"sweep:\s+\d+%", err_path.read_text()):  # the pool is running
            assert proc.poll() is None and time.monotonic() < deadline, err_path.read_text()
            time.sleep(0.05)
        time.sleep(rng.uniform(0.0, 1.5))
        proc.send_signal(signal.SIGINT)
        t0 = time.monotonic()
        stdout, _ = proc.communicate(timeout=30)
        assert time.monotonic() - t0 < 8.0
        err = err_path.read_text()
        assert proc.returncode == 1, err[-1000:]
        assert "sweep interrupted:" in err and "sweep.parquet and summary.md" in err and "Traceback" not in err
        assert "written to" in stdout
        assert len(pd.read_parquet(out / "sweep.parquet")) == len(read_rows(out))
        assert "Interrupted (Ctrl-C)" in (out / "summary.md").read_text(encoding="utf-8")
    # and the interrupted sweep resumes: the same command with fewer samples finishes from what is stored
    res = subprocess.run([FFSM, "sweep", str(SCENARIOS / "p2_sweep.toml"), "-n", "3", "-o", str(tmp_path / "cli0"),
                          "-c", "PPASTDO", "--horizon", "0.05", "-j", "1", "--no-figures", "--no-progress"],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr


# --------------------------------------------------------------------------- which runs are kept


def _tight(work: Path) -> Path:
    # a tiny funnel: the start (e(0) = 0.05 m) is inside it, but rho reaches 0.1 mm within the first second
    text = (SCENARIOS / "p2_sweep.toml").read_text(encoding="utf-8")
    assert "rho_inf = 0.005\nl = 1.0" in text
    path = work / "tight.toml"
    path.write_text(text.replace("rho_inf = 0.005\nl = 1.0", "rho_inf = 0.0001\nl = 20.0"), encoding="utf-8")
    return path


def _kept(out: Path, kind: str) -> set[int]:
    return {int(p.parent.parent.name[1:]) for p in (out / "runs").glob(f"s*/{kind}/result.nc")}


def _worst(table: pd.DataFrame, kind: str, n: int) -> set[int]:
    d = table[(table["controller"] == kind) & (table["status"] != "ok")]
    keys = sorted((-np.inf if m != m else m, s) for s, m in zip(d["sample"], d["funnel_margin"], strict=True))
    return {int(s) for _, s in keys[:n]}


def test_a_sweep_keeps_the_worst_failed_runs_by_default(tmp_path):
    scenario = _tight(tmp_path)
    out = tmp_path / "keep"
    r = run_sweep(scenario, out, 6, controllers=["TaskSMC", "PPASTDO"], horizon=1.0, workers=1, figures=False,
                  keep_worst=2)
    failed = r.table[r.table["status"] != "ok"]
    assert (failed["controller"] == "TaskSMC").sum() == 6  # every TaskSMC run fails in this funnel
    assert _kept(out, "TaskSMC") == _worst(r.table, "TaskSMC", 2)
    assert _kept(out, "PPASTDO") == _worst(r.table, "PPASTDO", 2)
    assert "runs kept in full (" in (out / "summary.md").read_text(encoding="utf-8")
    # extended to 12 samples: still the 2 worst, now of 12 (a worse run replaced a kept one, or none did)
    r = run_sweep(scenario, out, 12, controllers=["TaskSMC", "PPASTDO"], horizon=1.0, workers=1, figures=False,
                  keep_worst=2)
    assert r.ran == 6
    assert _kept(out, "TaskSMC") == _worst(r.table, "TaskSMC", 2)
    assert not [p for p in (out / "runs").iterdir() if not any(p.iterdir())]  # no empty sample folders
    r0 = run_sweep(scenario, tmp_path / "none", 3, controllers=["TaskSMC"], horizon=1.0, workers=1, figures=False,
                   keep_worst=0)
    assert (r0.table["status"] != "ok").all() and not (tmp_path / "none" / "runs").exists()


def test_the_default_is_ten_and_the_command_line_says_so():
    from ffsm import cli
    from ffsm.sweep import run

    assert cli.KEEP_WORST == run.KEEP_WORST == 10
    from typer.testing import CliRunner

    assert "--keep-worst N" in CliRunner().invoke(cli.app, ["sweep", "--help"]).stdout


class _Run:
    def __init__(self, status):
        self.attrs = {"status": status}


def test_kept_runs_do_not_depend_on_the_order_samples_finish(tmp_path):
    rng = np.random.default_rng(3)
    margins = {i: (None if i % 7 == 0 else float(rng.uniform(-1.0, 0.5))) for i in range(40)}
    status = {i: "ok" if (m is not None and m > 0) else "funnel_violation" for i, m in margins.items()}
    expected = sorted((-np.inf if m is None else m, i) for i, m in margins.items() if status[i] != "ok")[:5]
    for order in range(3):
        out = tmp_path / f"o{order}"
        kept = KeptRuns(out, pd.DataFrame(), 5)
        on_disk: set[int] = set()
        for i in rng.permutation(40):
            i = int(i)
            res = {"sample": i, "rows": [{"controller": "C", "funnel_margin": margins[i]}],
                   "datasets": {"C": _Run(status[i])}}
            write, evict = kept.admit(res)
            on_disk |= {i for _ in write}
            on_disk -= {int(p.parent.parent.name[1:]) for p in evict}
            assert all(p == run_path(out, int(p.parent.parent.name[1:]), "C") for p in evict)
        assert on_disk == {i for _, i in expected}
