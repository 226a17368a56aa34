"""Monte Carlo robustness sweeps (API.md "ffsm sweep"; THEORY §12, §14).

A sweep draws N plants (and optionally disturbance amplitudes, initial
configurations and initial momenta) from a scenario's ``[sweep]`` table — or from
its ``[plant.random]`` — and runs every sample with every chosen controller on the
*same* draws. One row per (sample, controller): the sample's seed, the drawn
values, the run's status and THEORY §14's metrics.

Reproducibility. Sample ``i`` depends only on the sweep seed and ``i``: each
parameter class draws from ``SeedSequence(seed, spawn_key=(i, class))`` and the
run's own seed (sensor noise) is ``SeedSequence(seed, spawn_key=(i, 0))``'s first
word. So the table is the same whatever the number of workers or the order in
which samples finish, and extending a sweep from N to 2N samples keeps the first N.

Execution. One code path behind a :class:`concurrent.futures.Executor`: a local
process pool (every core by default; forked after the parent has loaded the
compiled kernels, so a worker starts in milliseconds and is reused for many
samples) or, with ``scheduler=ADDRESS``, an existing Dask cluster through
``dask.distributed.Client(ADDRESS).get_executor()``. A task is one sample (all its
controllers); it carries the scenario *text* and the sample index, and the worker
builds the case itself (cached per process), so nothing big is pickled.

Storage (``OUT``): the parent writes each finished sample at once as a small
Parquet part-file ``rows/sNNNNNN.CONTROLLERS.parquet`` (atomically: a temporary
file renamed into place, after the sample's ``runs/`` results), so killing the
sweep loses no finished sample; rerunning the same command skips what is stored.
At the end ``sweep.parquet`` (and ``sweep.csv`` on request) holds the table sorted
by (sample, controller); ``summary.md`` and the figures describe it.
``sweep.json`` records what the stored rows are a sweep *of* (scenario, seed,
horizon), and a rerun into the same folder with anything else is refused.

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
import hashlib
import json
import math
import os
import sys
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from .errors import FfsmError, ScenarioError
from .model.perturb import per_body
from .results import metrics, summary_row, write_result
from .results.io import atomic_path
from .results.metrics import EXTRA_COLUMNS, SUMMARY_COLUMNS
from .scenario import Case, build, check_start
from .scenario.load import build_trajectory, read_text
from .scenario.schema import AmplitudeDistribution, Distribution, FactorDistribution
from .sim import simulate
from .sim.world import Disturbance
from .study import simulate_case

#: parameter classes, in the order of the table's columns; the number is the class's spawn-key tail
CLASSES = ("mass", "inertia", "length", "disturbance_amplitude", "theta0", "momentum")
_STREAM = {name: k + 1 for k, name in enumerate(CLASSES)}  # 0 is the run's own seed
AXIS6 = ("fx", "fy", "fz", "nx", "ny", "nz")  # Ψ0 = [linear; angular], as the Dataset's axis6
#: metric columns of a row: summary.csv's (API.md "Results") and where a violation happened
METRIC_COLUMNS = SUMMARY_COLUMNS[3:] + EXTRA_COLUMNS + ("violation_time", "violation_component")
#: statuses that say the machinery failed, not the controller: stored, but rerun by the next invocation
RETRY_STATUSES = ("error", "worker_crash")
#: a run refused before it started (e.g. a drawn initial error outside the funnel): a result, not retried
STATUS_REFUSED = "refused"
_CRASH_ENV = "_FFSM_SWEEP_TEST_CRASH"  # test hook "DIR:k1,k2": sample k kills its worker once (":k": always)
_DELAY_ENV = "_FFSM_SWEEP_TEST_DELAY"  # test hook: seconds of sleep per sample (to kill a sweep part-way)
_MAX_CRASHES = 2  # a sample that kills its worker this many times, alone, is stored as worker_crash


# --------------------------------------------------------------------------- the draws


@dataclass(frozen=True)
class Draw:
    """One parameter class of a sweep, resolved against the nominal model."""

    cls: str
    dist: Distribution
    index: tuple[int, ...]  # bodies (mass, inertia, length), joints (theta0), components (momentum)
    columns: tuple[str, ...]


@dataclass(frozen=True)
class Plan:
    """What a sweep draws per sample, and from which seed."""

    seed: int
    draws: tuple[Draw, ...]
    origin: str  # "[sweep]", "[plant.random]" or both

    @property
    def columns(self) -> list[str]:
        return [c for d in self.draws for c in d.columns]

    def sample_seed(self, i: int) -> int:
        """The run's own seed (sensor noise) of sample ``i``."""
        return int(_seq(self.seed, i, 0).generate_state(1, np.uint32)[0])

    def draw(self, i: int) -> dict[str, np.ndarray]:
        """Sample ``i``'s drawn values per class (independent streams: adding a class moves no other)."""
        return {d.cls: _sample(d, np.random.default_rng(_seq(self.seed, i, _STREAM[d.cls]))) for d in self.draws}

    def values(self, i: int, drawn: dict[str, np.ndarray] | None = None) -> dict[str, float]:
        """Sample ``i``'s drawn values as the table's columns (``mass[link1]``, ``theta0[joint2]``, ...)."""
        drawn = self.draw(i) if drawn is None else drawn
        return {c: float(x) for d in self.draws for c, x in zip(d.columns, drawn[d.cls], strict=True)}


def _seq(seed: int, i: int, stream: int) -> np.random.SeedSequence:
    return np.random.SeedSequence(int(seed) % 2**64, spawn_key=(int(i), int(stream)))


def _sample(d: Draw, rng: np.random.Generator) -> np.ndarray:
    dist, size = d.dist, len(d.index)
    if dist.distribution == "uniform":
        return rng.uniform(dist.low, dist.high, size)
    factor = isinstance(dist, (FactorDistribution, AmplitudeDistribution))
    mean = dist.mean if dist.mean is not None else (1.0 if factor else 0.0)
    x = rng.normal(mean, dist.std, size)
    if dist.low is not None or dist.high is not None:
        x = np.clip(x, -np.inf if dist.low is None else dist.low, np.inf if dist.high is None else dist.high)
    return x


def plan_of(case: Case, seed: int | None = None) -> Plan:
    """The sweep of a case: its ``[sweep]`` table, and ``[plant.random]`` for the classes it does not name.

    Raises :class:`ScenarioError` (one line) when there is nothing to draw or a class
    does not fit the model (an unknown joint, a disturbance factor without a disturbance).
    """
    sc, src, model = case.scenario, case.source, case.nominal
    spec = sc.sweep
    given: dict[str, Distribution] = {}
    origin = []
    if spec is not None:
        given = {c: getattr(spec, c) for c in CLASSES if getattr(spec, c) is not None}
        origin.append("[sweep]")
    rnd = sc.plant.random
    if rnd is not None:
        added = False
        for c in ("mass", "inertia", "length"):
            a = getattr(rnd, c)
            if c in given or not a:
                continue
            if rnd.distribution == "uniform":
                given[c] = FactorDistribution(distribution="uniform", low=1.0 - a, high=1.0 + a)
            else:  # as model.perturbed draws it: normal(1, a) clipped at 0.05
                given[c] = FactorDistribution(distribution="normal", mean=1.0, std=a, low=0.05)
            added = True
        if added:
            origin.append("[plant.random]")
    if spec is None and not given:
        raise ScenarioError(f"{src}: sweep: nothing to draw: the scenario has no [sweep] table and no "
                            "[plant.random] (add e.g. [sweep.mass] distribution = 'uniform', low = 0.9, high = 1.1)")
    bodies = model.body_names
    draws = []
    for c in CLASSES:
        dist = given.get(c)
        if dist is None:
            continue
        if c in ("mass", "inertia"):
            idx = tuple(range(len(bodies)))
            cols = tuple(f"{c}[{bodies[i]}]" for i in idx)
        elif c == "length":  # links 1..n: the base's mounts are not a link length (model.perturbed)
            idx = tuple(range(1, len(bodies)))
            cols = tuple(f"length[{bodies[i]}]" for i in idx)
        elif c == "disturbance_amplitude":
            if sc.disturbance.joint_torque is None and sc.disturbance.base_wrench is None:
                raise ScenarioError(f"{src}: sweep.disturbance_amplitude: the scenario has no [disturbance] "
                                    "to scale")
            idx, cols = (0,), ("disturbance_amplitude",)
        elif c == "theta0":
            names = model.joint_names
            chosen = dist.joints or names
            unknown = [j for j in chosen if j not in names]
            if unknown:
                raise ScenarioError(f"{src}: sweep.theta0.joints: {unknown[0]!r} is not a joint of the model "
                                    f"(joints: {', '.join(names)})")
            idx = tuple(names.index(j) for j in chosen)
            cols = tuple(f"theta0[{names[i]}]" for i in idx)
        else:
            chosen = dist.components or list(AXIS6)
            idx = tuple(AXIS6.index(a) for a in chosen)
            cols = tuple(f"momentum[{AXIS6[i]}]" for i in idx)
        if len(set(idx)) != len(idx):
            raise ScenarioError(f"{src}: sweep.{c}: a joint or component is named twice")
        draws.append(Draw(c, dist, idx, cols))
    sweep_seed = seed if seed is not None else (spec.seed if spec is not None and spec.seed is not None
                                                else sc.seed)
    return Plan(int(sweep_seed), tuple(draws), " and ".join(origin) or "[sweep]")


def sample_case(case: Case, plan: Plan, i: int) -> Case:
    """The case of sample ``i``: its plant, initial state, trajectory, disturbance and run seed.

    The plant is the *nominal* model perturbed by the scenario's explicit [plant]
    values times the drawn factors (THEORY §12); Θ0 and Ψ0 get the drawn offsets, and
    the trajectory is rebuilt from the sample's start as the scenario defines it (an
    ``initial_error`` stays the initial error).
    """
    sc, nominal = case.scenario, case.nominal
    values = plan.draw(i)
    by_cls = {d.cls: d for d in plan.draws}
    kw: dict = {}
    for c in ("mass", "inertia", "length"):
        explicit = getattr(sc.plant, c)
        if explicit is None and c not in values:
            continue
        f = per_body(nominal, c, explicit, 1.0, False, c == "length")
        if c in values:
            f[list(by_cls[c].index)] *= values[c]
        kw[c] = f
    for c in ("com", "joint_offset"):
        if getattr(sc.plant, c) is not None:
            kw[c] = getattr(sc.plant, c)
    try:
        plant = nominal.perturbed(**kw, name=f"{nominal.name}~sample{i}") if kw else nominal
    except FfsmError as exc:
        raise ScenarioError(f"{case.source}: plant of sample {i}: {exc}") from None
    ini = sc.initial
    theta = np.asarray(ini.theta, float).copy()
    if "theta0" in values:
        theta[list(by_cls["theta0"].index)] += values["theta0"]
    momentum = None if ini.momentum is None else np.asarray(ini.momentum, float).copy()
    if "momentum" in values:
        momentum = np.zeros(6) if momentum is None else momentum
        momentum[list(by_cls["momentum"].index)] += values["momentum"]
    sc_i = sc.model_copy(update={"initial": ini.model_copy(update={"theta": theta.tolist()})})
    trajectory = build_trajectory(sc_i, plant, case.task, case.source)
    disturbance = case.disturbance
    if "disturbance_amplitude" in values:
        a = float(values["disturbance_amplitude"][0])
        scale = lambda s: None if s is None else replace(s, amplitude=np.asarray(s.amplitude, float) * a)
        disturbance = Disturbance(scale(disturbance.joint_torque), scale(disturbance.base_wrench))
    sim_kwargs = dict(case.sim_kwargs, theta0=theta, momentum0=momentum, disturbance=disturbance,
                      seed=plan.sample_seed(i))
    return replace(case, scenario=sc_i, plant=plant, trajectory=trajectory, disturbance=disturbance,
                   sim_kwargs=sim_kwargs)


# --------------------------------------------------------------------------- the worker side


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


_PREPARED: dict = {}


def _prepared(job: Job) -> tuple[Case, Plan]:
    """The case and plan of a job's scenario, built once per worker process."""
    key = (hashlib.sha256(job.text.encode()).hexdigest(), job.source, job.base_dir, job.seed)
    got = _PREPARED.get(key)
    if got is None:
        case = build(job.text, job.source, Path(job.base_dir))
        got = (case, plan_of(case, job.seed))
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


def _empty_row(job: Job, kind: str, seed: int, values: dict[str, float], status: str, message: str) -> dict:
    row = {"sample": job.sample, "controller": kind, "seed": seed, "status": status, "message": message}
    row.update(values)
    row.update({c: None for c in METRIC_COLUMNS})
    return row


def run_sample(job: Job) -> dict:
    """Run one sample with each of the job's controllers (in a worker process).

    Returns ``{"sample", "rows", "datasets"}``: a row per controller, and the
    Datasets to keep (every run with ``keep_results``, else the failed ones).
    """
    _test_hooks(job.sample)
    case, plan = _prepared(job)
    seed = plan.sample_seed(job.sample)
    values = plan.values(job.sample)
    rows, keep = [], {}
    try:
        case_i = sample_case(case, plan, job.sample)
    except FfsmError as exc:
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        rows = [_empty_row(job, k, seed, values, STATUS_REFUSED, msg) for k in job.controllers]
        return {"sample": job.sample, "rows": rows, "datasets": {}}
    draws = json.dumps({k: round(v, 15) for k, v in values.items()})
    attrs = {"sweep_sample": job.sample, "sweep_seed": plan.seed, "sweep_draws": draws}
    for kind in job.controllers:
        try:
            ds = simulate_case(case_i, kind, horizon=job.horizon, attrs=attrs)
        except FfsmError as exc:  # refused before it started: e.g. e(0) outside the funnel
            rows.append(_empty_row(job, kind, seed, values, STATUS_REFUSED, str(exc).splitlines()[0]))
            continue
        except Exception as exc:  # a bug, not a result: stored as "error", rerun by the next invocation
            rows.append(_empty_row(job, kind, seed, values, "error", f"{type(exc).__name__}: {exc}"[:500]))
            continue
        status = str(ds.attrs.get("status"))
        if status == "interrupted":
            raise Interrupted(f"sample {job.sample}, {kind}: interrupted")
        m = metrics(ds)
        row = _empty_row(job, kind, seed, values, status, "")
        row.update({k: v for k, v in summary_row(case.name, kind, m).items() if k in METRIC_COLUMNS})
        viol = m.get("violation") or {}
        row["violation_time"], row["violation_component"] = viol.get("time"), viol.get("component")
        rows.append(row)
        if job.keep_results or status != "ok":
            keep[kind] = ds
    return {"sample": job.sample, "rows": rows, "datasets": keep}


def _worker_init(parent: int) -> None:
    """Pool workers leave Ctrl-C to the parent, which stops the sweep and keeps what is stored, and die
    with it (a SIGKILLed sweep leaves no orphan workers; on Linux, through PR_SET_PDEATHSIG)."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            import ctypes

            ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG = 1
        if os.getppid() != parent:  # the parent died before prctl took effect
            os._exit(0)


def _warm(case: Case, controllers: Sequence[str]) -> None:
    """Load the compiled kernels (numba's on-disk cache) in this process before the pool forks from it."""
    kw = dict(case.sim_kwargs, horizon=4 * case.sim_kwargs["Ts"])
    for kind in controllers:
        with contextlib.suppress(FfsmError):
            simulate(case.plant, case.controller(kind), case.trajectory, **kw)


# --------------------------------------------------------------------------- storage


def _schema(columns: Sequence[str]):
    import pyarrow as pa

    fields = [("sample", pa.int64()), ("controller", pa.string()), ("seed", pa.int64()), ("status", pa.string()),
              ("message", pa.string())]
    fields += [(c, pa.float64()) for c in columns]
    fields += [(c, pa.string() if c == "violation_component" else pa.float64()) for c in METRIC_COLUMNS]
    return pa.schema(fields)


def _part_name(i: int, controllers: Sequence[str]) -> str:
    return f"s{i:06d}.{'+'.join(controllers)}.parquet"


def _store(out: Path, result: dict, schema) -> None:
    """A finished sample: its kept runs, then its part-file (the part-file says the sample is stored)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    i = result["sample"]
    for kind, ds in result["datasets"].items():
        write_result(ds, out / "runs" / f"s{i:06d}" / kind / "result.nc")
    rows = result["rows"]
    table = pa.Table.from_pylist(rows, schema=schema)
    with atomic_path(out / "rows" / _part_name(i, [r["controller"] for r in rows])) as tmp:
        pq.write_table(table, tmp, compression="zstd")


def read_rows(out: Path, schema=None):
    """Every row stored in ``out/rows`` as a DataFrame, one per (sample, controller).

    Where a (sample, controller) is stored twice (an ``error`` row and its rerun), the
    row with a final status wins. Unreadable part-files are skipped (and rerun).
    """
    import pandas as pd
    import pyarrow as pa
    import pyarrow.parquet as pq

    tables = []
    for p in sorted((Path(out) / "rows").glob("s*.parquet")):
        try:
            tables.append(pq.read_table(p, schema=schema))
        except (OSError, ValueError, pa.ArrowException):
            continue
    if not tables:
        return pd.DataFrame(columns=schema.names if schema is not None else ["sample", "controller", "status"])
    df = pa.concat_tables(tables).to_pandas()
    df["_retry"] = df["status"].isin(RETRY_STATUSES)
    df = df.sort_values(["sample", "controller", "_retry"], kind="stable")
    df = df.drop_duplicates(["sample", "controller"], keep="first").drop(columns="_retry")
    return df.reset_index(drop=True)


def _manifest(case: Case, plan: Plan, horizon: float) -> dict:
    from . import __version__

    digest = hashlib.sha256(case.scenario.model_dump_json().encode()).hexdigest()
    return {"scenario": case.source, "scenario_sha256": digest, "seed": plan.seed, "horizon": horizon,
            "parameters": plan.columns, "origin": plan.origin, "ffsm_version": __version__}


def _check_manifest(out: Path, man: dict) -> None:
    path = out / "sweep.json"
    if path.exists():
        try:
            old = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            old = None
        if old is not None:
            for key, what in (("scenario_sha256", "scenario"), ("seed", "seed"), ("horizon", "horizon"),
                              ("parameters", "drawn parameters")):
                if old.get(key) != man[key]:
                    raise FfsmError(f"{out}: holds a sweep with another {what} ({path.name}: {old.get(key)!r}); "
                                    "use another --out, or remove the folder to start over")
    with atomic_path(path) as tmp:
        Path(tmp).write_text(json.dumps(man, indent=1) + "\n", encoding="utf-8")


@contextlib.contextmanager
def _lock(out: Path):
    """One sweep at a time per folder (an advisory lock the kernel releases if the process dies)."""
    try:
        import fcntl
    except ImportError:  # not POSIX: no lock
        yield
        return
    fh = open(out / ".sweep.lock", "w")  # noqa: SIM115 (held for the whole sweep)
    try:
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise FfsmError(f"{out}: another ffsm sweep is writing to this folder") from None
        yield
    finally:
        fh.close()


# --------------------------------------------------------------------------- executors


def default_workers() -> int:
    """Every core this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


class _Pool:
    """A local process pool that can be rebuilt when a worker dies (BrokenProcessPool)."""

    def __init__(self, workers: int, case: Case, controllers: Sequence[str]):
        import multiprocessing as mp

        self.workers = workers
        # fork where it is safe and cheap (Linux): the workers inherit the loaded kernels
        linux = sys.platform.startswith("linux") and "fork" in mp.get_all_start_methods()
        self.ctx = mp.get_context("fork" if linux else None)
        if self.ctx.get_start_method() == "fork":
            _warm(case, controllers)  # forked workers inherit the loaded kernels
        self.executor = self._new()

    def _new(self) -> cf.Executor:
        return cf.ProcessPoolExecutor(self.workers, mp_context=self.ctx, initializer=_worker_init,
                                      initargs=(os.getpid(),))

    @property
    def capacity(self) -> int:
        return self.workers

    def rebuild(self) -> None:
        self.executor.shutdown(wait=True, cancel_futures=True)
        self.executor = self._new()

    def close(self, cancel: bool = False) -> None:
        self.executor.shutdown(wait=not cancel, cancel_futures=True)


class _Dask:
    """An existing Dask cluster behind its concurrent.futures executor."""

    def __init__(self, address):
        try:
            from distributed import Client
        except ImportError as exc:
            raise FfsmError(f"--scheduler needs dask.distributed ({exc})") from None
        if isinstance(address, Client):
            self.client, self._own = address, False
        else:
            try:
                self.client, self._own = Client(address, timeout="20s"), True
            except (OSError, TimeoutError, ValueError) as exc:
                raise FfsmError(f"--scheduler {address}: cannot connect ({type(exc).__name__}: {exc})") from None
        self.executor = self.client.get_executor(pure=False)

    @property
    def capacity(self) -> int:
        return max(1, sum(self.client.nthreads().values()))

    def rebuild(self) -> None:  # Dask replaces dead workers itself
        pass

    def close(self, cancel: bool = False) -> None:
        with contextlib.suppress(Exception):
            self.executor.shutdown(wait=not cancel)
        if self._own:
            with contextlib.suppress(Exception):
                self.client.close()


# --------------------------------------------------------------------------- the sweep


@dataclass
class SweepResult:
    """What a sweep left in ``out``: the table (every stored requested row) and how complete it is."""

    out: Path
    table: object  # pandas.DataFrame, sorted by (sample, controller)
    samples: int
    controllers: list[str]
    parameters: list[str]
    ran: int = 0  # samples run by this invocation
    skipped: int = 0  # samples already stored
    interrupted: bool = False
    wall_time: float = 0.0
    paths: dict = field(default_factory=dict)

    @property
    def missing(self) -> int:
        """(sample, controller) rows not stored, or stored with a status that asks for a rerun."""
        t = self.table
        final = 0 if t is None else int((~t["status"].isin(RETRY_STATUSES)).sum())
        return self.samples * len(self.controllers) - final

    @property
    def complete(self) -> bool:
        return not self.interrupted and self.missing == 0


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
    schema = _schema(plan.columns)
    with _lock(out):
        _check_manifest(out, _manifest(case, plan, eff_horizon))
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
                from ._cache import notify_first_run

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
    from concurrent.futures.process import BrokenProcessPool

    runner = _Dask(scheduler) if scheduler is not None else _Pool(workers or default_workers(), case, kinds)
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
        except BrokenProcessPool:
            if alone:  # it was the only task in flight: it killed its worker
                crashes[i] = crashes.get(i, 0) + 1
            if crashes.get(i, 0) < _MAX_CRASHES:
                quarantine.append((i, ks))
                return False
            res = _crash_result(job(i, ks), f"killed its worker process {crashes[i]} times")
        except Exception as exc:
            if type(exc).__name__ != "KilledWorker":  # Dask gave up on it: its workers kept dying
                raise
            res = _crash_result(job(i, ks), f"Dask: {exc}"[:500])
        _store(out, res, schema)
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
                    fut = runner.executor.submit(run_sample, job(*src[0]))
                except BrokenProcessPool:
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


def _crash_result(job: Job, message: str) -> dict:
    """The rows of a sample whose worker died (computed here: the draws need no simulation)."""
    case, plan = _prepared(job)
    seed, values = plan.sample_seed(job.sample), plan.values(job.sample)
    return {"sample": job.sample, "rows": [_empty_row(job, k, seed, values, "worker_crash", message)
                                           for k in job.controllers], "datasets": {}}


def finish(out: Path, samples: int, kinds: Sequence[str], plan: Plan, case: Case, *, csv: bool = False,
           figures: bool = True) -> SweepResult:
    """Consolidate the stored rows into ``sweep.parquet`` (and ``sweep.csv``), ``summary.md`` and figures."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    out = Path(out)
    schema = _schema(plan.columns)
    df = read_rows(out, schema)
    df = df[(df["sample"] < samples) & df["controller"].isin(list(kinds))]
    df = df.sort_values(["sample", "controller"], kind="stable").reset_index(drop=True)
    paths = {}
    with atomic_path(out / "sweep.parquet") as tmp:
        pq.write_table(pa.Table.from_pandas(df, schema=schema, preserve_index=False), tmp, compression="zstd")
    paths["table"] = out / "sweep.parquet"
    if csv or (out / "sweep.csv").exists():  # an older sweep.csv is kept up to date, never left stale
        with atomic_path(out / "sweep.csv") as tmp:
            df.to_csv(tmp, index=False)
        paths["csv"] = out / "sweep.csv"
    result = SweepResult(out, df, samples, list(kinds), plan.columns, paths=paths)
    paths.update(write_report(result, plan, case, figures=figures))
    return result


def wilson_interval(k: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """Wilson score interval of a proportion k/n (default 95 %): (p̂ + z²/2n ± z√(p̂(1−p̂)/n + z²/4n²))/(1 + z²/n)."""
    if n <= 0:
        return (0.0, 1.0)
    p = k / n
    den = 1.0 + z * z / n
    center = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1.0 - p) / n + z * z / (4 * n * n)) / den
    # k = 0 and k = n give exactly 0 and 1; keep p̂ inside against rounding
    return (0.0 if k == 0 else min(p, center - half), 1.0 if k == n else max(p, center + half))



# --------------------------------------------------------------------------- the report


def _kept(df):
    """Funnel kept: the run went to its horizon inside the funnel (status ok)."""
    return df["status"] == "ok"


def controller_stats(df, kinds: Sequence[str]) -> list[dict]:
    """Per controller: runs, funnel kept (with its Wilson 95 % interval), margin and final-RMS statistics."""
    out = []
    for k in kinds:
        d = df[df["controller"] == k]
        n, kept = len(d), int(_kept(d).sum())
        lo, hi = wilson_interval(kept, n)
        marg = d["funnel_margin"].dropna().to_numpy(float)
        rms = d["rms_error_final"].dropna().to_numpy(float)
        q = lambda a, p: float(np.quantile(a, p)) if a.size else None
        statuses = d["status"].value_counts().to_dict()
        out.append({"controller": k, "runs": n, "kept": kept, "rate": kept / n if n else None, "ci_low": lo,
                    "ci_high": hi, "margin_min": float(marg.min()) if marg.size else None,
                    "margin_p05": q(marg, 0.05), "margin_median": q(marg, 0.5),
                    "rms_final_median": q(rms, 0.5), "rms_final_p95": q(rms, 0.95),
                    "rms_final_max": float(rms.max()) if rms.size else None,
                    "statuses": ", ".join(f"{s} {c}" for s, c in sorted(statuses.items()))})
    return out


def worst_samples(df, kind: str, count: int = 10):
    """A controller's worst rows: those not ok first, then the smallest funnel margin."""
    d = df[df["controller"] == kind].copy()
    d["_ok"] = _kept(d)
    d["_m"] = d["funnel_margin"].fillna(-np.inf)
    return d.sort_values(["_ok", "_m", "sample"], kind="stable").head(count).drop(columns=["_ok", "_m"])


def _fmt(v, digits: int = 4) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "—"
    if isinstance(v, (float, np.floating)):
        v = float(v)
        if v == 0.0:
            return "0"
        return f"{v:.{digits}g}" if 1e-3 <= abs(v) < 1e5 else f"{v:.{digits - 1}e}"
    return str(v).replace("|", "\\|")


def _dist_text(d: Draw) -> str:
    x = d.dist
    if x.distribution == "uniform":
        text = f"uniform({x.low:g}, {x.high:g})"
    else:
        factor = isinstance(x, (FactorDistribution, AmplitudeDistribution))
        mean = x.mean if x.mean is not None else (1.0 if factor else 0.0)
        clip = "" if x.low is None and x.high is None else \
            f" clipped to [{'-∞' if x.low is None else f'{x.low:g}'}, {'∞' if x.high is None else f'{x.high:g}'}]"
        text = f"normal({mean:g}, {x.std:g}){clip}"
    kind = {"mass": "factor", "inertia": "factor", "length": "factor", "disturbance_amplitude": "factor",
            "theta0": "offset [rad or m]", "momentum": "offset [N s, N m s]"}[d.cls]
    return f"{text} ({kind}; {', '.join(d.columns)})"


def write_report(result: SweepResult, plan: Plan, case: Case, *, figures: bool = True) -> dict:
    """``summary.md`` (and the figures beside it) of a sweep's table; returns their paths."""
    out, df, kinds = result.out, result.table, result.controllers
    stats = controller_stats(df, kinds)
    paths = {}
    if figures and len(df):
        paths.update(_figures(df, kinds, stats, plan, out))
    lines = [f"# Sweep of `{case.name}` ({case.source})", "",
             f"{result.samples} samples × {len(kinds)} controller(s) ({', '.join(kinds)}); sweep seed {plan.seed} "
             f"(sample i draws from SeedSequence({plan.seed}, spawn_key=(i, class))); drawn from {plan.origin}.",
             f"Stored rows: {len(df)} of {result.samples * len(kinds)}"
             + ("" if result.missing == 0 else f" — **incomplete: {result.missing} to run** (rerun the command)")
             + ".", "", "## Drawn parameters", ""]
    lines += [f"- `{d.cls}`: {_dist_text(d)}" for d in plan.draws] or ["- (none: only the run seeds differ)"]
    lines += ["", "## Funnel keeping", "",
              "A run keeps its funnel when it reaches the horizon with status `ok` (THEORY §7, §14). "
              "Interval: Wilson score, 95 %.", "",
              "| controller | runs | kept | rate | 95 % CI | margin min | margin 5 % | margin median | "
              "rms_final median | rms_final 95 % | rms_final max | statuses |",
              "|---|---:|---:|---:|---|---:|---:|---:|---:|---:|---:|---|"]
    for s in stats:
        rate = "—" if s["rate"] is None else f"{100 * s['rate']:.1f} %"
        lines.append(f"| {s['controller']} | {s['runs']} | {s['kept']} | {rate} | "
                     f"[{100 * s['ci_low']:.1f}, {100 * s['ci_high']:.1f}] % | {_fmt(s['margin_min'])} | "
                     f"{_fmt(s['margin_p05'])} | {_fmt(s['margin_median'])} | {_fmt(s['rms_final_median'])} | "
                     f"{_fmt(s['rms_final_p95'])} | {_fmt(s['rms_final_max'])} | {s['statuses']} |")
    lines += ["", "`funnel_margin`: min over t, k of the normalized distance to the nearer bound (negative = "
              "violated); `rms_final`: RMS error over the last quarter [m or rad] (THEORY §14)."]
    cols = ["sample", "seed", "status", "funnel_margin", "rms_error_final"] + plan.columns
    for k in kinds:
        w = worst_samples(df, k)
        if not len(w):
            continue
        lines += ["", f"## Worst samples: {k}", "", "| " + " | ".join(cols) + " |",
                  "|" + "|".join("---" if c == "status" else "---:" for c in cols) + "|"]
        for _, r in w.iterrows():
            lines.append("| " + " | ".join(_fmt(r[c]) if isinstance(r[c], float) else str(r[c]) for c in cols) + " |")
        msgs = [f"sample {int(r['sample'])}: {r['message']}" for _, r in w.iterrows() if r["message"]]
        lines += [f"- {m}" for m in msgs[:5]]
    if "funnel_rate" in paths:
        lines += ["", "## Figures", ""] + [f"![{name}]({p.name})" for name, p in paths.items()]
    also_csv = " and `sweep.csv`" if result.paths.get("csv") else ""
    lines += ["", f"Table: `sweep.parquet`{also_csv}, one row per sample and controller; runs kept in full "
              "(failed ones, or all with --keep-results): `runs/sNNNNNN/CONTROLLER/result.nc`."]
    with atomic_path(out / "summary.md") as tmp:
        Path(tmp).write_text("\n".join(lines) + "\n", encoding="utf-8")
    paths["summary"] = out / "summary.md"
    return paths


def _figures(df, kinds, stats, plan: Plan, out: Path) -> dict:
    import matplotlib as mpl
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from .results.figures import STYLE

    def figure(w, h):
        fig = Figure(figsize=(w, h), layout="constrained")
        FigureCanvasAgg(fig)
        return fig

    def save(fig, name):
        with atomic_path(out / name) as tmp:
            fig.savefig(tmp)
        return out / name

    colors = {k: f"C{j}" for j, k in enumerate(kinds)}
    paths = {}
    with mpl.rc_context(STYLE):
        fig = figure(1.2 + 0.9 * len(kinds), 2.8)
        ax = fig.add_subplot()
        x = np.arange(len(kinds))
        rate = np.array([100 * (s["rate"] or 0.0) for s in stats])
        lo = np.maximum(0.0, rate - np.array([100 * s["ci_low"] for s in stats]))
        hi = np.maximum(0.0, np.array([100 * s["ci_high"] for s in stats]) - rate)
        ax.bar(x, rate, color=[colors[k] for k in kinds], alpha=0.8)
        ax.errorbar(x, rate, yerr=[lo, hi], fmt="none", ecolor="k", capsize=4, lw=1)
        for xi, s in zip(x, stats, strict=True):
            ax.annotate(f"{s['kept']}/{s['runs']}", (xi, 100 * s["ci_high"] + 2), ha="center", fontsize=7)
        ax.set_xticks(x, kinds, rotation=20 if len(kinds) > 2 else 0)
        ax.set_ylim(0, 112)
        ax.set_ylabel("funnel kept [%]")
        ax.set_title("funnel-keeping rate (95 % Wilson interval)")
        paths["funnel_rate"] = save(fig, "funnel_rate.png")

        # the final RMS error of a run stopped by a violation is not comparable: kept runs only
        for col, name, label, log, sel in (
                ("funnel_margin", "margin_hist.png", "funnel margin", False, df["status"].notna()),
                ("rms_error_final", "rms_final_hist.png", "final RMS error [m or rad]", True, _kept(df))):
            fig = figure(4.8, 2.8)
            ax = fig.add_subplot()
            vals = df.loc[sel, col].dropna().to_numpy(float)
            if log:
                vals = vals[vals > 0]
            if vals.size:
                edges = (np.geomspace(vals.min(), vals.max(), 31) if log and vals.max() > vals.min()
                         else np.linspace(vals.min(), vals.max(), 31) if vals.max() > vals.min() else 10)
                for k in kinds:
                    v = df.loc[sel & (df["controller"] == k), col].dropna().to_numpy(float)
                    v = v[v > 0] if log else v
                    ax.hist(v, bins=edges, histtype="step", lw=1.3, color=colors[k], label=f"{k} ({v.size})")
                if log:
                    ax.set_xscale("log")
                if col == "funnel_margin":
                    ax.axvline(0.0, color="k", lw=0.8, ls="--")
                ax.legend()
            ax.set_xlabel(label)
            ax.set_ylabel("runs")
            what = label.split(" [")[0]
            ax.set_title(f"distribution of the {what}" + (" (runs that kept the funnel)" if log else ""))
            paths[name.removesuffix(".png")] = save(fig, name)

        params = plan.columns
        if params:
            ncol = min(4, len(params))
            nrow = math.ceil(len(params) / ncol)
            fig = figure(2.4 * ncol, 2.0 * nrow + 0.3)
            axes = fig.subplots(nrow, ncol, squeeze=False, sharey=True)
            for j, p in enumerate(params):
                ax = axes[j // ncol][j % ncol]
                for k in kinds:
                    d = df[df["controller"] == k]
                    ok = _kept(d)
                    ax.scatter(d.loc[ok, p], d.loc[ok, "funnel_margin"], s=5, color=colors[k], alpha=0.6,
                               lw=0, label=k)
                    if (~ok).any():
                        ax.scatter(d.loc[~ok, p], d.loc[~ok, "funnel_margin"].fillna(0.0), s=14, marker="x",
                                   color=colors[k], lw=0.8)
                ax.axhline(0.0, color="k", lw=0.6, ls="--")
                ax.set_xlabel(p)
                if j % ncol == 0:
                    ax.set_ylabel("funnel margin")
            for j in range(len(params), nrow * ncol):
                axes[j // ncol][j % ncol].set_visible(False)
            handles, labels = axes[0][0].get_legend_handles_labels()
            fig.legend(handles, labels, loc="outside lower center", ncol=len(kinds), markerscale=2.5)
            fig.suptitle("funnel margin against each drawn parameter (× = not ok)")
            paths["margin_vs_parameters"] = save(fig, "margin_vs_parameters.png")
    return paths


__all__ = ["run_sweep", "run_sample", "sample_case", "plan_of", "read_rows", "finish", "wilson_interval",
           "default_workers", "controller_stats", "worst_samples", "write_report", "Plan", "Draw", "Job",
           "SweepResult", "CLASSES", "METRIC_COLUMNS", "RETRY_STATUSES"]
