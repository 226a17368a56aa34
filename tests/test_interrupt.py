"""Ctrl-C during a run keeps what was computed (issue: results written, status says why)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from ffsm.results import read_result

SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "p2_nominal.toml"


@pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals")
def test_ctrl_c_keeps_the_samples_computed_so_far(tmp_path):
    # P2 for 80 s (before the base's attitude drift takes the circle out of reach, ~89 s) with
    # 100 RK4 substeps per sample: ~50 µs a sample, so the run lasts seconds and the
    # interrupt lands inside the loop on any machine this suite runs on
    text = SCENARIO.read_text().replace("horizon = 20.0", "horizon = 80.0\nsubsteps = 100")
    assert "substeps = 100" in text
    scenario = tmp_path / "long.toml"
    scenario.write_text(text)
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "ffsm.cli", "run", str(scenario), "--out", str(out), "-c", "PPASTDO",
           "--no-figures"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    # wait until the loop is running (the progress bar has moved), then interrupt as Ctrl-C does
    deadline = time.time() + 240
    buf = ""
    while time.time() < deadline:
        ch = proc.stderr.read(1)
        if not ch:
            break
        buf += ch
        if "sample/s" in buf and "/80001" in buf:
            break
    time.sleep(1.0)
    os.kill(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 1, err[-500:]
    assert "interrupted" in err
    ds = read_result(out / "result.nc")
    assert ds.attrs["status"] == "interrupted"
    n = ds.sizes["time"]
    assert 0 < n < 8_000  # part of the run (logged every 10th sample), not all of it, and not nothing
    assert ds.attrs["stop_time"] < 80.0
    for name in ("q", "v", "tau", "e", "s", "D", "momentum"):
        assert np.all(np.isfinite(ds[name].values)), name
    assert (out / "metrics.json").exists()
