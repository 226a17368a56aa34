"""Where a sweep's rows live (``OUT``): Parquet part-files, the manifest, the lock, the table.

Storage. The parent writes each finished sample at once as a small Parquet
part-file ``rows/sNNNNNN.CONTROLLERS.parquet`` (atomically: a temporary file renamed
into place, after the sample's ``runs/`` results), so killing the sweep loses no
finished sample; rerunning the same command skips what is stored. At the end
``sweep.parquet`` (and ``sweep.csv`` on request) holds the table sorted by (sample,
controller). ``sweep.json`` records what the stored rows are a sweep *of*
(scenario, seed, horizon), and a rerun into the same folder with anything else is
refused.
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
from .job import METRIC_COLUMNS, RETRY_STATUSES
from .plan import Plan


def row_schema(columns: Sequence[str]):
    import pyarrow as pa

    fields = [("sample", pa.int64()), ("controller", pa.string()), ("seed", pa.int64()), ("status", pa.string()),
              ("message", pa.string())]
    fields += [(c, pa.float64()) for c in columns]
    fields += [(c, pa.string() if c == "violation_component" else pa.float64()) for c in METRIC_COLUMNS]
    return pa.schema(fields)


def _part_name(i: int, controllers: Sequence[str]) -> str:
    return f"s{i:06d}.{'+'.join(controllers)}.parquet"


def store_sample(out: Path, result: dict, schema) -> None:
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


def manifest(case: Case, plan: Plan, horizon: float) -> dict:
    from .. import __version__

    digest = hashlib.sha256(case.scenario.model_dump_json().encode()).hexdigest()
    return {"scenario": case.source, "scenario_sha256": digest, "seed": plan.seed, "horizon": horizon,
            "parameters": plan.columns, "origin": plan.origin, "ffsm_version": __version__}


def check_manifest(out: Path, man: dict) -> None:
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

