"""The JSON files ffsm writes into its folders, as they are read back: ``sweep.json`` (a sweep's
manifest) and ``robustness.json`` (a robustness study), validated by pydantic models as scenarios are
(:mod:`ffsm.scenario.schema`), so that a file edited by hand or handed over with a wrong type in it is
refused in one line naming the file, the field and the value (``robustness.json: factors.tau_max: value
3: Input should be a valid dictionary``), never read half-way into a traceback.

The models hold what the readers use; other keys (what a newer ffsm adds) are ignored. A number stored
as JSON is a number (strict: never a string or a boolean); a float may be ±inf or NaN as JSON allows
them (a margin, a limit).
"""

from __future__ import annotations

from pathlib import Path
from typing import TypeVar

from pydantic import BaseModel, ConfigDict, ValidationError

from .errors import FfsmError


class Stored(BaseModel):
    model_config = ConfigDict(extra="ignore", strict=True)


class SweepManifest(Stored):
    """``sweep.json``: what a sweep's stored rows are a sweep *of* (docs/sweep.md)."""

    scenario: str | None = None
    scenario_sha256: str | None = None
    scenario_text: str | None = None
    seed: int | None = None
    horizon: float | None = None
    parameters: list[str] = []
    origin: str | None = None
    ffsm_version: str | None = None


class FactorRecord(Stored):
    what: str = ""
    unit: str = ""
    worse: str = ""
    words: str = ""
    field: str = ""
    limit: str = ""
    integer: bool = False


class RefusalRecord(Stored):
    value: float | None = None
    reason: str = ""


class BoundaryRecord(Stored):
    controller: str
    factor: str
    status: str = ""
    held: float | None = None
    failed: float | None = None
    text: str = ""
    refused: list[RefusalRecord] = []


class PointRecord(Stored):
    controller: str
    factor: str
    value: float
    samples: int
    kept: int
    worst_margin: float | None = None
    median_margin: float | None = None
    statuses: dict[str, int] = {}


class RobustnessRecord(Stored):
    """``robustness.json``: an ``ffsm robustness`` study (docs/robustness.md)."""

    ffsm_version: str | None = None
    scenario: str | None = None
    scenario_sha256: str | None = None
    scenario_text: str | None = None
    seed: int | None = None
    samples: int | None = None
    nominal: bool = False
    steps: int | None = None
    controllers: list[str] = []
    factors: dict[str, FactorRecord] = {}
    boundaries: list[BoundaryRecord]
    points: list[PointRecord]


M = TypeVar("M", bound=Stored)


def read_stored(path, model: type[M], what: str) -> M:
    """The JSON file ``path`` as a ``model``, or :class:`FfsmError`: one line naming the file and the first
    field at fault (``what``: what the file should be, "a robustness study (JSON)")."""
    from ._files import read_json
    from .scenario.load import format_validation_error

    data = read_json(path, what)
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        raise FfsmError(f"{format_validation_error(str(Path(path)), exc)} (expected {what} as ffsm writes it)") \
            from None


__all__ = ["read_stored", "SweepManifest", "RobustnessRecord"]
