"""The job of one sample on a worker: build its case, run its controllers, return its rows.

A task is one sample (all its controllers); it carries the scenario *text* and the
sample index, and the worker builds the case itself (cached per process), so
nothing big is pickled. Two hidden hooks (environment variables) let
tests/test_sweep.py slow samples down and kill a worker.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from dataclasses import dataclass
from pathlib import Path

from .._forked import running_a_sample
from ..errors import FfsmError
from ..results import metrics, summary_row
from ..results.metrics import EXTRA_COLUMNS, SUMMARY_COLUMNS
from ..scenario import Case, build
from ..study import simulate_case
from .plan import Plan, plan_of, sample_case

#: the per-joint torque columns of a row: the command's largest |τ_j| and its RMS, a JSON list in the joints' order
#: (metrics' ``per_joint``; what ``ffsm tune`` sets beside the actuators' limits)
TORQUE_COLUMNS = ("torque_peak", "torque_rms")
#: metric columns of a row: summary.csv's (API.md "Results"), where a violation happened, the funnel margin after
#: a capture's t_c (THEORY §12a; empty without a capture) and the per-joint torque (TORQUE_COLUMNS)
METRIC_COLUMNS = SUMMARY_COLUMNS[3:] + EXTRA_COLUMNS + ("violation_time", "violation_component", "capture_margin") \
    + TORQUE_COLUMNS
#: the columns that hold text (the rest are numbers)
TEXT_COLUMNS = ("violation_component", *TORQUE_COLUMNS)
#: statuses that say the machinery failed, not the controller: stored, but rerun by the next invocation
RETRY_STATUSES = ("error", "worker_crash")
#: a run refused before it started (e.g. a drawn initial error outside the funnel): a result, not retried
STATUS_REFUSED = "refused"
_CRASH_ENV = "_FFSM_SWEEP_TEST_CRASH"  # test hook "DIR:k1,k2": sample k kills its worker once (":k": always)
_DELAY_ENV = "_FFSM_SWEEP_TEST_DELAY"  # test hook: seconds of sleep per sample (to kill a sweep part-way)


@dataclass(frozen=True)
class Job:
    """One task: a sample and the controllers to run on it. Small to pickle: the scenario travels as text."""

    text: str
    source: str
    base_dir: str
    seed: int | None
    sample: int
    controllers: tuple[str, ...]
    horizon: float | None = None
    keep_results: bool = False
    ship_failed: bool = True  # return the Datasets of failed runs (the parent keeps the worst)
    nominal: bool = False  # the scenario's own case, one sample (plan_of's ``nominal``)


_PREPARED: dict = {}


def _prepared(job: Job) -> tuple[Case, Plan]:
    """The case and plan of a job's scenario, built once per worker process."""
    key = (hashlib.sha256(job.text.encode()).hexdigest(), job.source, job.base_dir, job.seed, job.nominal)
    got = _PREPARED.get(key)
    if got is None:
        case = build(job.text, job.source, Path(job.base_dir))
        got = (case, plan_of(case, job.seed, job.nominal))
        _PREPARED.clear()
        _PREPARED[key] = got
    return got


def _test_hooks(i: int) -> None:
    """Hidden hooks of tests/test_sweep.py: slow samples down, kill the worker on a sample's first attempt."""
    delay = os.environ.get(_DELAY_ENV)
    if delay:
        time.sleep(float(delay))
    crash = os.environ.get(_CRASH_ENV)
    if crash:
        folder, _, which = crash.rpartition(":")
        if str(i) in which.split(","):
            if not folder:  # no marker folder: on every attempt
                os._exit(70)
            marker = Path(folder) / f"crashed-{i}"
            if not marker.exists():
                marker.touch()
                os._exit(70)


class Interrupted(RuntimeError):
    """A worker's run was interrupted (its result is not a sample's result)."""


def _empty_row(job: Job, kind: str, seed: int, values: dict[str, float], status: str, message: str,
               extra=()) -> dict:
    row = {"sample": job.sample, "controller": kind, "seed": seed, "status": status, "message": message}
    row.update(values)
    row.update({c: None for c in METRIC_COLUMNS + tuple(extra)})
    return row


def run_sample(job: Job) -> dict:
    """Run one sample with each of the job's controllers (in a worker process).

    Returns ``{"sample", "rows", "datasets"}``: a row per controller, and the
    Datasets to keep (every run with ``keep_results``, else the failed ones if ``ship_failed``). Its sizing
    starts no pool of its own (``ffsm._forked.running_a_sample``), whatever executor runs it.
    """
    with running_a_sample():
        return _run_sample(job)


def _run_sample(job: Job) -> dict:
    _test_hooks(job.sample)
    case, plan = _prepared(job)
    seed = plan.sample_seed(job.sample)
    values = plan.values(job.sample)
    rows, keep = [], {}
    try:
        case_i = sample_case(case, plan, job.sample)
    except FfsmError as exc:
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        rows = [_empty_row(job, k, seed, values, STATUS_REFUSED, msg, plan.metrics) for k in job.controllers]
        return {"sample": job.sample, "rows": rows, "datasets": {}}
    draws = json.dumps({k: round(v, 15) for k, v in values.items()})
    attrs = {"sweep_sample": job.sample, "sweep_seed": plan.seed, "sweep_draws": draws}
    for kind in job.controllers:
        try:
            ds = simulate_case(case_i, kind, horizon=job.horizon, attrs=attrs)
        except FfsmError as exc:  # refused before it started: e.g. e(0) outside the funnel
            rows.append(_empty_row(job, kind, seed, values, STATUS_REFUSED, str(exc).splitlines()[0], plan.metrics))
            continue
        except Exception as exc:  # a bug, not a result: stored as "error", rerun by the next invocation
            rows.append(_empty_row(job, kind, seed, values, "error", f"{type(exc).__name__}: {exc}"[:500],
                                   plan.metrics))
            continue
        status = str(ds.attrs.get("status"))
        if status == "interrupted":
            raise Interrupted(f"sample {job.sample}, {kind}: interrupted")
        m = metrics(ds)
        row = _empty_row(job, kind, seed, values, status, "", plan.metrics)
        row.update({k: v for k, v in summary_row(case.name, kind, m).items() if k in METRIC_COLUMNS})
        row.update({k: m.get(k) for k in plan.metrics})  # the wheels' (THEORY §12c)
        viol = m.get("violation") or {}
        row["violation_time"], row["violation_component"] = viol.get("time"), viol.get("component")
        for col in TORQUE_COLUMNS:
            per = m["per_joint"].get(col)
            row[col] = None if per is None else json.dumps([per[j] for j in m["joints"]])
        rows.append(row)
        if job.keep_results or (status != "ok" and job.ship_failed):
            keep[kind] = ds
    return {"sample": job.sample, "rows": rows, "datasets": keep}


def crash_result(job: Job, message: str) -> dict:
    """The rows of a sample whose worker died (computed here: the draws need no simulation)."""
    case, plan = _prepared(job)
    seed, values = plan.sample_seed(job.sample), plan.values(job.sample)
    return {"sample": job.sample, "rows": [_empty_row(job, k, seed, values, "worker_crash", message, plan.metrics)
                                           for k in job.controllers], "datasets": {}}

