"""Where a sweep's rows live (``OUT``): Parquet part-files, the manifest, the lock, the table.

Storage. The parent writes each finished sample at once as a small Parquet
part-file ``rows/sNNNNNN.CONTROLLERS.parquet`` (atomically: a temporary file renamed
into place, after the sample's ``runs/`` results), so killing the sweep loses no
finished sample; rerunning the same command skips what is stored. At the end
``sweep.parquet`` (and ``sweep.csv`` on request) holds the table sorted by (sample,
controller). ``sweep.json`` records what the stored rows are a sweep *of*
(scenario, seed, horizon), and a rerun into the same folder with anything else is
refused; ``scenario.toml`` is a copy of the scenario (the file a sample's rerun names).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import FfsmError
from ..results import write_result
from ..results.io import atomic_path
from ..scenario import Case
from .job import METRIC_COLUMNS, RETRY_STATUSES, TEXT_COLUMNS
from .plan import Plan


def row_schema(columns: Sequence[str], metrics: Sequence[str] = ()):
    """The table's schema: the drawn ``columns``, METRIC_COLUMNS and the plan's own ``metrics`` (the wheels')."""
    import pyarrow as pa

    fields = [("sample", pa.int64()), ("controller", pa.string()), ("seed", pa.int64()), ("status", pa.string()),
              ("message", pa.string())]
    fields += [(c, pa.float64()) for c in columns]
    fields += [(c, pa.string() if c in TEXT_COLUMNS else pa.float64()) for c in METRIC_COLUMNS]
    fields += [(c, pa.float64()) for c in metrics]
    return pa.schema(fields)


def _part_name(i: int, controllers: Sequence[str]) -> str:
    return f"s{i:06d}.{'+'.join(controllers)}.parquet"


def run_path(out: Path, sample: int, controller: str) -> Path:
    """Where a run kept in full lives: ``runs/sNNNNNN/CONTROLLER/result.nc``."""
    return Path(out) / "runs" / f"s{int(sample):06d}" / controller / "result.nc"


class KeptRuns:
    """Which failed runs a sweep keeps in full: per controller the ``n`` worst, by funnel margin (a run with
    none, e.g. a non-finite state, counts as the worst; ties go to the lower sample), whichever order the
    samples finish in and however the sweep is split into invocations. Runs of an earlier invocation in
    ``runs/`` count; runs that kept their funnel (an earlier ``--keep-results``) are never touched.
    """

    def __init__(self, out: Path, stored, n: int):
        self.out, self.n = Path(out), int(n)
        self.kept: dict[str, dict[int, tuple[float, int]]] = {}
        rows = {(int(r.sample), str(r.controller)): r for r in stored.itertuples(index=False)} if len(stored) else {}
        for path in sorted((self.out / "runs").glob("s*/*/result.nc")):
            try:
                i, kind = int(path.parent.parent.name[1:]), path.parent.name
            except ValueError:
                continue
            r = rows.get((i, kind))
            if r is not None and r.status != "ok":
                self.kept.setdefault(kind, {})[i] = self._key(i, r.funnel_margin)

    @staticmethod
    def _key(i: int, margin) -> tuple[float, int]:
        m = -float("inf") if margin is None or margin != margin else float(margin)
        return (m, int(i))

    def admit(self, result: dict) -> tuple[dict, list[Path]]:
        """(the sample's Datasets to write, the kept runs they push out, to remove once it is stored)."""
        i = int(result["sample"])
        margins = {r["controller"]: r.get("funnel_margin") for r in result["rows"]}
        write, evict = {}, []
        for kind, ds in result["datasets"].items():
            if str(ds.attrs.get("status", "ok")) == "ok" or self.n <= 0:
                continue
            kept = self.kept.setdefault(kind, {})
            key = self._key(i, margins.get(kind))
            if len(kept) >= self.n:
                least_bad = max(kept, key=kept.get)
                if not key < kept[least_bad]:
                    continue
                del kept[least_bad]
                evict.append(run_path(self.out, least_bad, kind))
            kept[i] = key
            write[kind] = ds
        return write, evict


def store_sample(out: Path, result: dict, schema, kept: KeptRuns | None = None) -> None:
    """A finished sample: its kept runs (all it brings, or those ``kept`` admits), then its part-file (the
    part-file says the sample is stored), then the kept runs it pushed out are removed."""
    import shutil

    import pyarrow as pa
    import pyarrow.parquet as pq

    i = result["sample"]
    datasets, evict = (result["datasets"], []) if kept is None else kept.admit(result)
    for kind, ds in datasets.items():
        write_result(ds, run_path(out, i, kind))
    rows = result["rows"]
    table = pa.Table.from_pylist(rows, schema=schema)
    with atomic_path(out / "rows" / _part_name(i, [r["controller"] for r in rows])) as tmp:
        pq.write_table(table, tmp, compression="zstd")
    for path in evict:
        shutil.rmtree(path.parent, ignore_errors=True)
        with contextlib.suppress(OSError):
            path.parent.parent.rmdir()  # the sample's folder, once it keeps no run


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


def write_table(out: Path, df, schema, csv: bool = False) -> dict:
    """The consolidated table: ``sweep.parquet`` (and ``sweep.csv``); returns their paths."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    paths = {}
    with atomic_path(out / "sweep.parquet") as tmp:
        pq.write_table(pa.Table.from_pandas(df, schema=schema, preserve_index=False), tmp, compression="zstd")
    paths["table"] = out / "sweep.parquet"
    if csv or (out / "sweep.csv").exists():  # an older sweep.csv is kept up to date, never left stale
        with atomic_path(out / "sweep.csv") as tmp:
            df.to_csv(tmp, index=False)
        paths["csv"] = out / "sweep.csv"
    return paths


def scenario_digest(scenario) -> str:
    """The hash ``sweep.json`` records of a sweep's scenario (a :class:`~ffsm.scenario.Scenario`): of what the
    scenario means, so that a comment or a reordered table is the same sweep."""
    return hashlib.sha256(scenario.model_dump_json().encode()).hexdigest()


def manifest(case: Case, plan: Plan, horizon: float) -> dict:
    from .. import __version__

    # the scenario's file resolved (the page names it relative to the sweep) and its text: the page shows the
    # text recorded here, never a file by the path a folder names (pages.recorded_scenario)
    source = case.source if case.source.startswith("<") else str(Path(case.source).resolve())
    return {"scenario": source, "scenario_sha256": scenario_digest(case.scenario), "scenario_text": case.text,
            "seed": plan.seed, "horizon": horizon, "parameters": plan.columns, "origin": plan.origin,
            "ffsm_version": __version__}


def check_manifest(out: Path, man: dict) -> None:
    """Refuse ``out`` if it holds a sweep of something else than ``man`` says, or stored rows whose manifest is
    gone or unreadable (what they are a sweep of is unknown: they are never taken for this sweep's); then
    write ``man`` as ``sweep.json``."""
    from ..stored import SweepManifest, read_stored

    path = out / "sweep.json"
    stored = sorted((out / "rows").glob("s*.parquet"))
    old = None
    if path.exists() or path.is_symlink() or stored:
        try:
            old = read_stored(path, SweepManifest, "a sweep's manifest (JSON)").model_dump()
        except FfsmError as exc:
            if stored:
                raise FfsmError(f"{out}: holds {len(stored)} stored sample(s) in rows/ but no readable manifest "
                                f"({str(exc).splitlines()[0]}): what they are a sweep of is unknown; use another "
                                "--out, or remove the folder to start over") from None
    if old is not None:
        for key, what in (("scenario_sha256", "scenario"), ("seed", "seed"), ("horizon", "horizon"),
                          ("parameters", "drawn parameters")):
            if old.get(key) != man[key]:
                raise FfsmError(f"{out}: holds a sweep with another {what} ({path.name}: {old.get(key)!r}); "
                                "use another --out, or remove the folder to start over")
    with atomic_path(path) as tmp:
        Path(tmp).write_text(json.dumps(man, indent=1) + "\n", encoding="utf-8")


SCENARIO_COPY = "scenario.toml"  # the sweep's scenario, kept in its folder: the file its report's reruns name


def keep_scenario(out: Path, case: Case) -> Path:
    """Write the scenario a sweep runs into its folder (``scenario.toml``; a relative URDF path made absolute), so
    that ``ffsm run scenario.toml --sweep-sample I`` run there reruns a sample wherever the original file is."""
    from ..scenario.load import copy_text

    path = out / SCENARIO_COPY
    with atomic_path(path) as tmp:
        Path(tmp).write_text(copy_text(case.text, case.base_dir), encoding="utf-8")
    return path


@contextlib.contextmanager
def lock(out: Path):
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

