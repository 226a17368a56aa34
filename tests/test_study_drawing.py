"""A study's run figures drawn in helper processes (ffsm._drawing): the same files as drawn in the study's own
process, an error met there raised by the study, the runs' results written either way."""

from __future__ import annotations

from pathlib import Path

import pytest

from ffsm import _drawing
from ffsm.scenario import load
from ffsm.study import run_study

SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "p2_nominal.toml"
KINDS = ["PPASTDO", "PPSMC", "TaskSMC"]


def _study(out, monkeypatch, helpers: int):
    monkeypatch.setattr(_drawing, "helpers_here", lambda: helpers)
    used = []
    draw = _drawing.Drawers.draw

    def spy(self, ds, out_dir):
        used.append(self.pool is not None)
        return draw(self, ds, out_dir)

    monkeypatch.setattr(_drawing.Drawers, "draw", spy)
    run_study([load(SCENARIO)], out, controllers=KINDS, figures=True, horizon=0.3)
    return used


def test_figures_drawn_by_helpers_are_the_ones_the_study_draws_itself(tmp_path, monkeypatch):
    assert _study(tmp_path / "here", monkeypatch, 0) == [False] * len(KINDS)
    assert _study(tmp_path / "helpers", monkeypatch, 2) == [True] * len(KINDS)  # its figures all drawn on return
    drawn = sorted(p.relative_to(tmp_path / "here") for p in (tmp_path / "here").rglob("*.png"))
    assert len(drawn) >= 6 * len(KINDS) + 1  # each run's figures and the comparison
    assert drawn == sorted(p.relative_to(tmp_path / "helpers") for p in (tmp_path / "helpers").rglob("*.png"))
    for rel in drawn:
        assert (tmp_path / "helpers" / rel).read_bytes() == (tmp_path / "here" / rel).read_bytes(), rel


def _full_disk(ds, out_dir):
    raise OSError(28, "No space left on device", str(Path(out_dir) / "errors.png"))


def test_an_error_in_a_helpers_drawing_is_the_studys_and_the_results_are_written(tmp_path, monkeypatch):
    monkeypatch.setattr(_drawing, "helpers_here", lambda: 2)
    monkeypatch.setattr(_drawing, "draw_run_figures", _full_disk)
    with pytest.raises(OSError, match="No space left on device"):
        run_study([load(SCENARIO)], tmp_path, controllers=KINDS, figures=True, horizon=0.1)
    for kind in KINDS:
        assert (tmp_path / kind / "result.nc").is_file() and (tmp_path / kind / "metrics.json").is_file()
    assert (tmp_path / "summary.md").is_file()


def test_one_run_or_one_core_draws_in_the_studys_process(monkeypatch):
    import os

    monkeypatch.setattr(_drawing, "helpers_here", lambda: 2)
    assert _drawing.Drawers(1).pool is None
    monkeypatch.setattr(_drawing, "helpers_here", lambda: 0)
    assert _drawing.Drawers(5).pool is None
    monkeypatch.undo()
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0})
    assert _drawing.helpers_here() == 0
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: set(range(8)))
    assert _drawing.helpers_here() == _drawing.MAX_HELPERS


def _slow_marker(ds, out_dir):
    """A drawing that takes its time and leaves a marker when done."""
    import time

    time.sleep(0.5)
    (Path(out_dir) / "drawn").write_text("1")
    return []


def test_the_bar_counts_a_run_once_its_figures_are_drawn(tmp_path, monkeypatch):
    # a bar at 10/10 while the helpers still draw would promise an end that is not there
    import tqdm

    seen = []

    class Bar(tqdm.tqdm):
        def update(self, n=1):
            seen.append(len(list(tmp_path.rglob("drawn"))))
            return super().update(n)

    monkeypatch.setattr(tqdm, "tqdm", Bar)
    monkeypatch.setattr(_drawing, "helpers_here", lambda: 2)
    monkeypatch.setattr(_drawing, "draw_run_figures", _slow_marker)
    run_study([load(SCENARIO)], tmp_path, controllers=KINDS, figures=True, progress=True, horizon=0.1)
    assert len(seen) == len(KINDS)
    assert all(drawn >= k for k, drawn in enumerate(seen, start=1)), seen
