"""Monte Carlo robustness sweeps (API.md "ffsm sweep"; THEORY §12, §14).

A sweep draws N plants (and optionally disturbance amplitudes, initial
configurations and initial momenta) from a scenario's ``[sweep]`` table — or from
its ``[plant.random]`` — and runs every sample with every chosen controller on the
*same* draws. One row per (sample, controller): the sample's seed, the drawn
values, the run's status and THEORY §14's metrics.

Its parts, each importing only those before it (their docstrings say more):

- ``plan``: what a sweep draws (:class:`Plan`) and the case of each sample; reproducibility.
- ``job``: one sample on a worker (:class:`Job`, :func:`run_sample`), its rows, the test hooks.
- ``store``: the Parquet part-files, the manifest ``sweep.json``, the folder lock, the table.
- ``execute``: the local process pool and the Dask cluster behind one :class:`SampleExecutor`.
- ``report``: funnel-keeping statistics (Wilson intervals), ``summary.md`` and the figures.
- ``run``: :func:`run_sweep`, the run loop with its crash handling, and :func:`finish`.
"""

from .execute import DaskExecutor, PoolExecutor, SampleExecutor, default_workers
from .job import METRIC_COLUMNS, RETRY_STATUSES, STATUS_REFUSED, Job, run_sample
from .plan import CLASSES, Draw, Plan, plan_of, sample_case
from .report import controller_stats, wilson_interval, worst_samples, write_report
from .run import finish, run_sweep
from .store import SweepResult, read_rows

__all__ = ["run_sweep", "run_sample", "sample_case", "plan_of", "read_rows", "finish", "wilson_interval",
           "default_workers", "controller_stats", "worst_samples", "write_report", "Plan", "Draw", "Job",
           "SweepResult", "CLASSES", "METRIC_COLUMNS", "RETRY_STATUSES", "STATUS_REFUSED", "SampleExecutor",
           "PoolExecutor", "DaskExecutor"]
