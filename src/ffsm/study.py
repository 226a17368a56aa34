"""Runs and studies: a scenario's controllers run, written out, summarized (API.md "Results").

``run_case`` is one (case, controller) run with its result files; ``run_study`` is a
set of scenario files × their controllers with ``summary.csv``/``summary.md``;
``reproduce`` is the paper's 2-DOF study (THEORY §13) on the shipped scenarios.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import xarray as xr

from . import _status
from ._drawing import Drawers
from .errors import FfsmError
from .results import (
    metrics,
    summary_row,
    write_metrics_json,
    write_result,
    write_summary,
)
from .results.io import rescue_result
from .scenario import Case, load
from .sim import simulate

SCENARIO_DIR = Path(__file__).parent / "scenarios"


def _figures():
    """:mod:`ffsm.results.figures`, imported at the first figure (matplotlib costs a run without figures about
    half a second of its start, issue 23)."""
    from .results import figures

    return figures

STUDY_SCENARIOS = ("p2_nominal.toml", "p2_uncertain.toml")
PAPER_CONTROLLERS = ("PPSMC", "PPASTDO")


class ResultWriteError(FfsmError, OSError):
    """A run's result could not be written where asked; the message says where it was kept instead."""


@dataclass
class RunResult:
    case: str
    controller: str
    dataset: xr.Dataset
    metrics: dict
    out_dir: Path | None

    @property
    def status(self) -> str:
        return self.dataset.attrs["status"]


def simulate_case(case: Case, kind: str, *, progress: bool = False, horizon: float | None = None,
                  attrs: dict | None = None) -> xr.Dataset:
    """One run of a case with one of its controllers; the scenario text (and ``attrs``) is stored with the
    result."""
    kw = dict(case.sim_kwargs)
    if horizon is not None:
        kw["horizon"] = horizon
    # the folder the scenario's relative paths (its URDF) resolve against, absolute: a replay rebuilds the plant
    # from it wherever it is written from (the source is the path as given, relative to where the run started)
    stored = {"scenario": case.text, "case": case.name, "scenario_source": case.source,
              "scenario_dir": str(Path(case.base_dir).resolve()), **(attrs or {})}
    return simulate(case.plant, case.controller(kind), case.trajectory, progress=progress, attrs=stored, **kw)


def write_run(ds: xr.Dataset, case: Case, out_dir: Path, *, figures: bool = True, animation: bool = False,
              drawers=None) -> dict:
    """result.nc, metrics.json and figures of one run in ``out_dir``; returns the metrics. ``drawers``
    (:class:`ffsm._drawing.Drawers`) draws the figures, in helper processes, else this process does.

    A result.nc that cannot be written there (no such folder possible, disk full, …) is written
    to a new temporary folder instead, and :class:`ResultWriteError` says where: a computed run is
    never lost to a write.
    """
    target = Path(out_dir) / "result.nc"
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        write_result(ds, target)
    except (OSError, RuntimeError) as exc:
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc).splitlines()[0]
        kept = rescue_result(ds)
        raise ResultWriteError(f"{target}: could not be written ({reason}); the run ({ds.sizes['time']} samples, "
                               f"status {ds.attrs.get('status')}) is kept in {kept}") from None
    m = metrics(ds)
    write_metrics_json(m, out_dir / "metrics.json")
    if ds.sizes["time"] == 0:  # stopped before its first sample (e.g. Ctrl-C at once): nothing to draw
        return m
    if figures and drawers is not None:
        drawers.draw(ds, out_dir)
    elif figures:
        _figures().save_run_figures(ds, out_dir)
    if animation:
        _figures().animate(ds, case.plant, out_dir / "animation.gif")
    return m


def run_case(case: Case, kind: str, out_dir: Path | None, *, figures: bool = True, animation: bool = False,
             progress: bool = False, horizon: float | None = None, drawers=None) -> RunResult:
    ds = simulate_case(case, kind, progress=progress, horizon=horizon)
    if out_dir is None:
        return RunResult(case.name, kind, ds, metrics(ds), None)
    m = write_run(ds, case, out_dir, figures=figures, animation=animation, drawers=drawers)
    return RunResult(case.name, kind, ds, m, out_dir)


def case_folder(out, case: str, cases: int) -> Path:
    """Where :func:`run_study` puts a case's runs and comparison.png: ``out/CASE``, or ``out`` itself when
    the study has one case (``ffsm run`` of a scenario, API.md's layout)."""
    return Path(out) if cases == 1 else Path(out) / case


def run_folder(out, case: str, controller: str, cases: int) -> Path:
    """Where :func:`run_study` puts one run: ``out/CASE/CONTROLLER``, or ``out/CONTROLLER`` for one case."""
    return case_folder(out, case, cases) / controller


def _compile_before_the_bar(jobs) -> None:
    """While the kernels are not cached, a two-sample run of the first job before the progress bar starts: the
    compile (about a minute, its own notice and live line) is then not the bar's first run, whose time the bar
    would otherwise take for a run's and extrapolate to the others (a first ``ffsm reproduce`` said "07:45"
    left after its first run, and ended 26 s later)."""
    import numba

    from . import _cache

    if not jobs or not numba.config.CACHE_DIR or _cache.is_warm(numba.config.CACHE_DIR):
        return
    case, kind = jobs[0]
    simulate_case(case, kind, horizon=2 * case.sim_kwargs["Ts"])


def run_study(cases: Iterable[Case], out: Path, *, controllers: Sequence[str] | None = None, figures: bool = True,
              animate_runs: Sequence[tuple[str, str]] = (), progress: bool = False,
              horizon: float | None = None) -> list[RunResult]:
    """Every case × controller; summary.csv/.md in ``out``.

    Per run a folder ``out/CASE/CONTROLLER`` — or ``out/CONTROLLER`` when there is one case
    (``ffsm run`` of a scenario: API.md's layout). Each case also gets ``comparison.png``
    (its controllers' errors in the funnel) in its folder (``out`` itself for one case).
    """
    out = Path(out)
    results: list[RunResult] = []
    cases = list(cases)
    jobs = [(c, k) for c in cases for k in (controllers or list(c.scenario.controllers))]
    bar = None
    live = contextlib.ExitStack()
    if progress:
        from tqdm import tqdm

        _compile_before_the_bar(jobs)
        bar = tqdm(total=len(jobs), unit="run", desc=", ".join(c.name for c in cases))  # what it runs
        if _status.on_a_terminal():  # its time moves between runs (a run, its GIF, the last figures)
            live.enter_context(_status.kept_live(bar.refresh))
    failing = True  # until the loop ends normally
    drawers = Drawers(len(jobs)) if figures else None  # the run figures drawn beside the runs
    try:
        for case, kind in jobs:
            if bar is not None:
                bar.set_postfix_str(f"{case.name} / {kind}")
            anim = (case.name, kind) in animate_runs
            handed = len(drawers.futures) if drawers is not None else 0
            results.append(run_case(case, kind, run_folder(out, case.name, kind, len(cases)), figures=figures,
                                    animation=anim,
                                    progress=False, horizon=horizon, drawers=drawers))
            if bar is not None:
                if drawers is not None and len(drawers.futures) > handed:  # a run counts once its figures are
                    drawers.futures[-1].add_done_callback(lambda _: bar.update(1))
                else:
                    bar.update(1)
            if results[-1].status == "interrupted":  # Ctrl-C stops the study, not only its current run
                break
        failing = False
    finally:
        draw_error, again = None, False
        if drawers is not None:
            try:
                draw_error = drawers.wait()  # the bar reaches its end with the last run's figures
            except KeyboardInterrupt:  # Ctrl-C while waiting for them: the summary is still written
                again = True
        live.close()
        if bar is not None:
            bar.close()
        if results:
            try:
                with _status.waiting(f"writing the summary{' and comparison figures' * figures} in {out}"):
                    write_summary([summary_row(r.case, r.controller, r.metrics) for r in results], out)
                    if figures:
                        for case in cases:
                            runs = {r.controller: r.dataset for r in results if r.case == case.name}
                            if runs:
                                _figures().plot_comparison(runs, case_folder(out, case.name, len(cases))
                                                           / "comparison.png")
            except (OSError, RuntimeError):
                if not failing:  # else the error already on its way says more
                    raise
        if again:
            raise KeyboardInterrupt
        if draw_error is not None and not failing:
            raise draw_error
    return results


def reproduce(out: Path, *, progress: bool = False, animation: bool = True, horizon: float | None = None,
              figures: bool = True) -> list[RunResult]:
    """The paper's 2-DOF study: P2 nominal and uncertain × PP-SMC, PP-ASTDO and the three baselines."""
    with _status.waiting("ffsm: loading the study's scenarios"):  # their kernels load from the cache: seconds
        cases = [load(SCENARIO_DIR / name) for name in STUDY_SCENARIOS]
    anim = [("p2_uncertain", "PPASTDO")] if animation else []
    results = run_study(cases, out, figures=figures, animate_runs=anim, progress=progress, horizon=horizon)
    if figures:
        unc = {r.controller: r.dataset for r in results if r.case == "p2_uncertain"}
        if unc:
            with _status.waiting(f"drawing {Path(out) / 'key_figure.png'}"):
                _figures().plot_normalized(unc, Path(out) / "key_figure.png")
    return results
