"""The sweep itself: check the input, skip what is stored, run the rest, store each sample, report.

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
import math
import time
from collections import deque
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ..errors import FfsmError
from ..scenario import Case, build, check_start
from ..scenario.load import read_text
from .execute import executor_for
from .job import RETRY_STATUSES, Job, crash_result, run_sample
from .plan import Plan, plan_of
from .report import write_report
from .store import SweepResult, check_manifest, lock, manifest, read_rows, row_schema, store_sample, write_table

_MAX_CRASHES = 2  # a sample that kills its worker this many times, alone, is stored as worker_crash


def run_sweep(scenario, out, samples: int, *, controllers: Sequence[str] | None = None, workers: int | None = None,
              scheduler=None, horizon: float | None = None, seed: int | None = None, csv: bool = False,
              keep_results: bool = False, figures: bool = True, progress: bool = False) -> SweepResult:
    """Run (or finish) a Monte Carlo sweep of a scenario file into ``out`` (module docstring).

    ``workers``: local processes (default: every core); ``scheduler``: the address of
    a Dask scheduler (or a ``distributed.Client``) instead. Raises :class:`FfsmError`
    for bad input (one line) before anything runs.
    """
    t_start = time.perf_counter()
    path = Path(scenario)
    text = read_text(path)
    base_dir = str(path.resolve().parent)
    case = build(text, str(path), Path(base_dir))
    if isinstance(samples, bool) or not isinstance(samples, (int, np.integer)) or samples < 1:
        raise FfsmError(f"--samples {samples}: expected an integer ≥ 1")
    if workers is not None and workers < 1:
        raise FfsmError(f"--workers {workers}: expected ≥ 1")
    if workers is not None and scheduler is not None:
        raise FfsmError("--workers and --scheduler: give one (a Dask cluster has its own workers)")
    if horizon is not None and not (horizon > 0 and math.isfinite(horizon)):
        raise FfsmError(f"--horizon {horizon}: expected a duration > 0")
    kinds = list(dict.fromkeys(controllers or case.scenario.controllers))
    for k in kinds:
        case.controller(k)  # refuses an unknown controller before anything runs
    check_start(case)
    plan = plan_of(case, seed)
    eff_horizon = float(horizon if horizon is not None else case.sim_kwargs["horizon"])

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    schema = row_schema(plan.columns)
    with lock(out):
        check_manifest(out, manifest(case, plan, eff_horizon))
        for stale in (out / "rows").glob(".*.tmp*"):  # a temporary of a sweep killed mid-write
            with contextlib.suppress(OSError):
                stale.unlink()
        stored = read_rows(out, schema)
        done = {(int(s), str(c)) for s, c, st in zip(stored["sample"], stored["controller"], stored["status"],
                                                     strict=True) if st not in RETRY_STATUSES}
        todo = deque((i, tuple(k for k in kinds if (i, k) not in done)) for i in range(samples))
        todo = deque((i, ks) for i, ks in todo if ks)
        skipped = samples - len(todo)
        ran, interrupted = 0, False
        if todo:
            if progress:
                from .._cache import notify_first_run

                notify_first_run()
            seed_arg = seed
            job = lambda i, ks: Job(text, str(path), base_dir, seed_arg, i, ks, horizon, keep_results)
            ran, interrupted = _execute(todo, job, case, kinds, out, schema, workers, scheduler, progress,
                                        total=samples, initial=skipped)
        result = finish(out, samples, kinds, plan, case, csv=csv, figures=figures)
    result.ran, result.skipped, result.interrupted = ran, skipped, interrupted
    result.wall_time = time.perf_counter() - t_start
    return result


def _execute(todo: deque, job, case: Case, kinds, out: Path, schema, workers, scheduler, progress: bool,
             total: int, initial: int) -> tuple[int, bool]:
    """Run the samples of ``todo`` on the executor, storing each as it finishes; (samples run, interrupted)."""
    runner = executor_for(workers, scheduler, case, kinds)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=total, initial=initial, unit="sample", desc="sweep", smoothing=0.05, dynamic_ncols=True)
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
        store_sample(out, res, schema)
        counts["ran"] += 1
        counts["not_ok"] += sum(r["status"] != "ok" for r in res["rows"])
        if bar is not None:
            bar.set_postfix_str(f"not ok {counts['not_ok']}", refresh=False)
            bar.update(1)
        return True

    interrupted = False
    try:
        while todo or quarantine or inflight:
            broken = False
            window = 1 if quarantine else 2 * runner.capacity
            src = quarantine if quarantine else todo
            while src and len(inflight) < window:
                try:
                    fut = runner.submit(run_sample, job(*src[0]))
                except Exception as exc:
                    if not runner.workers_died(exc):
                        raise
                    broken = True
                    break
                inflight[fut] = src.popleft()
            if not broken:
                alone = len(inflight) == 1
                finished, _ = cf.wait(list(inflight), return_when=cf.FIRST_COMPLETED)
                for fut in sorted(finished, key=lambda f: inflight[f][0]):
                    broken |= not collect(fut, *inflight.pop(fut), alone)
            if broken:  # the other tasks of a dead pool fail too: store those that finished, requeue the rest
                cf.wait(list(inflight))
                for fut in sorted(inflight, key=lambda f: inflight[f][0]):
                    collect(fut, *inflight[fut], False)
                inflight.clear()
                runner.rebuild()
    except KeyboardInterrupt:
        interrupted = True
    finally:
        for fut in inflight:
            fut.cancel()
        runner.close(cancel=True)
        if bar is not None:
            bar.close()
    return counts["ran"], interrupted


def finish(out: Path, samples: int, kinds: Sequence[str], plan: Plan, case: Case, *, csv: bool = False,
           figures: bool = True) -> SweepResult:
    """Consolidate the stored rows into ``sweep.parquet`` (and ``sweep.csv``), ``summary.md`` and figures."""
    out = Path(out)
    schema = row_schema(plan.columns)
    df = read_rows(out, schema)
    df = df[(df["sample"] < samples) & df["controller"].isin(list(kinds))]
    df = df.sort_values(["sample", "controller"], kind="stable").reset_index(drop=True)
    paths = write_table(out, df, schema, csv)
    result = SweepResult(out, df, samples, list(kinds), plan.columns, paths=paths)
    paths.update(write_report(result, plan, case, figures=figures))
    return result

