"""The sweep itself: check the input, skip what is stored, run the rest, store each sample, report.

Ctrl-C. While a sweep runs, the first SIGINT only asks it to stop: the loop notices
within a fraction of a second, stores the samples that finish in a short grace, stops
the workers (the samples they were running are rerun by the next invocation), and
still writes ``sweep.parquet`` and ``summary.md`` of what is stored. A KeyboardInterrupt
raised at an arbitrary point of the main thread could leave a lock of
:mod:`concurrent.futures` held and the process waiting forever at exit; the flag
cannot. A second SIGINT raises KeyboardInterrupt as usual.

A worker process that dies (a crash, the OOM killer) does not stop the sweep: on
a local pool the samples it had in flight are rerun one at a time, so the one that
kills its worker is found and, if it does so twice, stored with status
``worker_crash``; Dask retries tasks of dead workers itself (``KilledWorker`` after
its ``allowed-failures``). Rows with status ``error`` or ``worker_crash`` are stored
but rerun by the next invocation.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import signal
import threading
import time
from collections import deque
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from .._sigint import check, record
from ..errors import FfsmError
from ..scenario import Case, build, check_start
from ..scenario.load import check_timing, read_text
from ..sim.simulate import check_seed
from .execute import capped_workers, executor_for
from .job import RETRY_STATUSES, Job, crash_result, run_sample
from .plan import Plan, plan_of
from .report import write_report
from .store import (
    KeptRuns,
    SweepResult,
    check_manifest,
    keep_scenario,
    lock,
    manifest,
    read_rows,
    row_schema,
    store_sample,
    write_table,
)

_MAX_CRASHES = 2  # a sample that kills its worker this many times, alone, is stored as worker_crash
_POLL = 0.2  # s: how often the loop looks at the stop flag while it waits for samples
_GRACE = 1.0  # s: after Ctrl-C, how long samples in flight may take to finish and be stored
#: the runs kept in full by default: per controller, the worst ones (as summary.md lists them)
KEEP_WORST = 10
SAMPLES_MAX = 2**63 - 1  # the table's sample column is an int64


@contextlib.contextmanager
def stop_on_sigint():
    """An Event the first SIGINT sets (in the main thread; elsewhere one that nothing sets); the second
    SIGINT raises KeyboardInterrupt. The previous handler is restored on exit."""
    stop = threading.Event()
    if threading.current_thread() is not threading.main_thread():
        yield stop
        return

    def handler(signum, frame):
        record()  # the study this sweep belongs to stops too (ffsm._sigint)
        if stop.is_set():
            raise KeyboardInterrupt
        stop.set()

    previous = signal.signal(signal.SIGINT, handler)
    try:
        yield stop
    finally:
        signal.signal(signal.SIGINT, previous)


def run_sweep(scenario, out, samples: int, *, controllers: Sequence[str] | None = None, workers: int | None = None,
              scheduler=None, horizon: float | None = None, seed: int | None = None, csv: bool = False,
              keep_results: bool = False, keep_worst: int = KEEP_WORST, figures: bool = True,
              progress: bool = False, note=None, nominal: bool = False, desc: str = "sweep") -> SweepResult:
    """Run (or finish) a Monte Carlo sweep of a scenario file into ``out`` (module docstring).

    ``workers``: local processes (default: every core); ``scheduler``: the address of
    a Dask scheduler (or a ``distributed.Client``) instead. Runs kept in full
    (``runs/sNNNNNN/CONTROLLER/result.nc``): every one with ``keep_results``, else the
    ``keep_worst`` worst failed runs of each controller (0: none). Raises
    :class:`FfsmError` for bad input (one line) before anything runs. More local ``workers`` than
    cores are capped at the cores (:func:`~ffsm.sweep.execute.capped_workers`); ``note``, a callable
    taking one line, is told so once the input is checked. ``nominal``: one sample, the scenario's own case as
    ``ffsm run`` runs it (:func:`~ffsm.sweep.plan.plan_of`); ``desc``: the progress bar's label.
    """
    check()  # a Ctrl-C an earlier step of the study lost (ffsm._sigint): this sweep does not start
    t_start = time.perf_counter()
    path = Path(scenario)
    text = read_text(path)
    base_dir = str(path.resolve().parent)
    case = build(text, str(path), Path(base_dir))
    if isinstance(samples, bool) or not isinstance(samples, (int, np.integer)) or not 1 <= samples <= SAMPLES_MAX:
        raise FfsmError(f"--samples {samples}: expected an integer in [1, 2**63 − 1] (a sample's number is a "
                        "64-bit integer of the table)")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, (int, np.integer))
                                or workers < 1):
        raise FfsmError(f"--workers {workers}: expected an integer ≥ 1")
    if workers is not None and scheduler is not None:
        raise FfsmError("--workers and --scheduler: give one (a Dask cluster has its own workers)")
    if isinstance(keep_worst, bool) or not isinstance(keep_worst, (int, np.integer)) or keep_worst < 0:
        raise FfsmError(f"--keep-worst {keep_worst}: expected an integer ≥ 0")
    if seed is not None:
        check_seed(seed, "--seed")
    if horizon is not None:
        check_timing(case, horizon)  # a horizon with no sample, or one too big to fit, before anything runs
    kinds = list(dict.fromkeys(controllers or case.scenario.controllers))
    check_start(case, kinds)  # only the selected controllers are sized and validated
    if nominal and samples != 1:
        raise FfsmError(f"--samples {samples}: the scenario's own plant is one sample")
    plan = plan_of(case, seed, nominal)
    if workers is not None:
        workers, capped = capped_workers(workers)
        if capped and note is not None:
            note(capped)
    eff_horizon = float(horizon if horizon is not None else case.sim_kwargs["horizon"])

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    schema = row_schema(plan.columns, plan.metrics)
    with lock(out), stop_on_sigint() as stop:
        check_manifest(out, manifest(case, plan, eff_horizon))
        keep_scenario(out, case)
        for stale in (out / "rows").glob(".*.tmp*"):  # a temporary of a sweep killed mid-write
            with contextlib.suppress(OSError):
                stale.unlink()
        stored = read_rows(out, schema)
        done = {(int(s), str(c)) for s, c, st in zip(stored["sample"], stored["controller"], stored["status"],
                                                     strict=True) if st not in RETRY_STATUSES}
        # planned lazily: a sweep of any size starts at once, in memory that grows with what is stored only
        todo = Pending((i, ks) for i in range(samples)
                       if (ks := tuple(k for k in kinds if (i, k) not in done)))
        skipped = len({i for i, _ in done if i < samples and all((i, k) in done for k in kinds)})
        ran = 0
        if todo and not stop.is_set():
            if progress:
                from .._cache import notify_first_run

                notify_first_run()
            seed_arg = seed
            # a worker ships every failed run's Dataset (all with keep_results); KeptRuns keeps the worst
            job = lambda i, ks: Job(text, str(path), base_dir, seed_arg, i, ks, horizon, keep_results,
                                    keep_results or keep_worst > 0, nominal)
            kept = None if keep_results else KeptRuns(out, stored, keep_worst)
            ran = _execute(todo, job, case, kinds, out, schema, workers, scheduler, progress, stop, kept,
                           total=samples, initial=skipped, desc=desc)
        result = finish(out, samples, kinds, plan, case, csv=csv, figures=figures, interrupted=stop.is_set())
    # read once the previous handler is back: a Ctrl-C at any moment up to here (in finish() too) set the flag,
    # and one from here on is the caller's KeyboardInterrupt; a study of many sweeps (ffsm robustness, ffsm tune)
    # stops either way
    result.ran, result.skipped, result.interrupted = ran, skipped, stop.is_set()
    result.wall_time = time.perf_counter() - t_start
    return result


class Pending:
    """The samples still to run, drawn one at a time from an iterator (``todo[0]``, ``popleft()``, truth:
    whether one is left), so that none is planned before the executor has room for it."""

    def __init__(self, items):
        self._items = iter(items)
        self._next = next(self._items, None)

    def __bool__(self) -> bool:
        return self._next is not None

    def __getitem__(self, k: int):
        if k != 0 or self._next is None:
            raise IndexError(k)
        return self._next

    def popleft(self):
        item = self[0]
        self._next = next(self._items, None)
        return item


def _execute(todo: Pending, job, case: Case, kinds, out: Path, schema, workers, scheduler, progress: bool,
             stop: threading.Event, kept: KeptRuns | None, total: int, initial: int, desc: str = "sweep") -> int:
    """Run the samples of ``todo`` on the executor, storing each as it finishes, until done or ``stop`` is
    set; returns how many samples it stored."""
    runner = executor_for(workers, scheduler, case, kinds, stop)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=total, initial=initial, unit="sample", desc=desc, smoothing=0.05, dynamic_ncols=True,
                   leave=desc == "sweep")  # a labelled sweep (one value of ffsm robustness) leaves its own line
    inflight: dict[cf.Future, tuple[int, tuple[str, ...]]] = {}
    quarantine: deque = deque()  # in flight when a worker died: rerun one at a time to find the culprit
    crashes: dict[int, int] = {}
    counts = {"ran": 0, "not_ok": 0}

    def collect(fut: cf.Future, i: int, ks: tuple[str, ...], alone: bool) -> bool:
        """Store a finished task's sample; False if its worker pool died under it (the task is requeued)."""
        try:
            res = fut.result()
        except Exception as exc:
            if runner.workers_died(exc):
                if alone:  # it was the only task in flight: it killed its worker
                    crashes[i] = crashes.get(i, 0) + 1
                if crashes.get(i, 0) < _MAX_CRASHES:
                    quarantine.append((i, ks))
                    return False
                res = crash_result(job(i, ks), f"killed its worker process {crashes[i]} times")
            elif runner.gave_up(exc):  # Dask gave up on it: its workers kept dying
                res = crash_result(job(i, ks), f"Dask: {exc}"[:500])
            else:
                raise
        store_sample(out, res, schema, kept)
        counts["ran"] += 1
        counts["not_ok"] += sum(r["status"] != "ok" for r in res["rows"])
        if bar is not None:
            bar.set_postfix_str(f"not ok {counts['not_ok']}", refresh=False)
            bar.update(1)
        return True

    try:
        while (todo or quarantine or inflight) and not stop.is_set():
            broken = False
            window = 1 if quarantine else 2 * runner.capacity
            src = quarantine if quarantine else todo
            while src and len(inflight) < window and not stop.is_set():
                try:
                    fut = runner.submit(run_sample, job(*src[0]))
                except Exception as exc:
                    if not runner.workers_died(exc):
                        raise
                    broken = True
                    break
                inflight[fut] = src.popleft()
            if not broken and inflight:
                alone = len(inflight) == 1
                finished, _ = cf.wait(list(inflight), timeout=_POLL, return_when=cf.FIRST_COMPLETED)
                for fut in sorted(finished, key=lambda f: inflight[f][0]):
                    broken |= not collect(fut, *inflight.pop(fut), alone)
            if broken:  # the other tasks of a dead pool fail too: store those that finished, requeue the rest
                cf.wait(list(inflight))
                for fut in sorted(inflight, key=lambda f: inflight[f][0]):
                    collect(fut, *inflight[fut], False)
                inflight.clear()
                runner.rebuild()
        if stop.is_set() and inflight:  # Ctrl-C: keep what finishes within the grace, drop the rest
            for fut in inflight:
                fut.cancel()
            finished, _ = cf.wait(list(inflight), timeout=_GRACE)
            for fut in sorted(finished, key=lambda f: inflight[f][0]):
                if not fut.cancelled() and fut.exception() is None:
                    collect(fut, *inflight.pop(fut), False)
    finally:
        for fut in inflight:
            fut.cancel()
        runner.close(cancel=bool(inflight) or stop.is_set())
        if bar is not None:
            bar.close()
    return counts["ran"]


def finish(out: Path, samples: int, kinds: Sequence[str], plan: Plan, case: Case, *, csv: bool = False,
           figures: bool = True, interrupted: bool = False) -> SweepResult:
    """Consolidate the stored rows into ``sweep.parquet`` (and ``sweep.csv``), ``summary.md`` and figures
    (after a Ctrl-C too: of what is stored)."""
    out = Path(out)
    schema = row_schema(plan.columns, plan.metrics)
    df = read_rows(out, schema)
    df = df[(df["sample"] < samples) & df["controller"].isin(list(kinds))]
    df = df.sort_values(["sample", "controller"], kind="stable").reset_index(drop=True)
    paths = write_table(out, df, schema, csv)
    result = SweepResult(out, df, samples, list(kinds), plan.columns, paths=paths, interrupted=interrupted)
    paths.update(write_report(result, plan, case, figures=figures))
    return result

