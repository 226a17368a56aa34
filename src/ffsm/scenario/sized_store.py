"""Sized and verified auto gains kept on disk, so that ``ffsm run`` after ``ffsm check`` (and a second check)
starts at once instead of sizing and verifying again (THEORY §10c: the sizing and its verification runs take
minutes on a 7-joint arm); the wheels' capacity check (THEORY §12c) is kept the same way (:func:`load_capacity`,
:func:`save_capacity`), which both commands make before a run.

A result is stored as JSON in ``sized/`` beside the compiled kernels' folders (:func:`ffsm._cache.configure`'s
parent folder: ``~/.cache/ffsm`` by default, ``FFSM_CACHE_DIR`` to choose; ``FFSM_SIZED_DIR`` names this folder
itself), one file per key. The key is a hash of everything the sizing reads: the scenario's text without its
seed lines (the sizing does not draw), the controller, whether the gains set beside auto take part and whether
it is the explicit gains' verification, the contents of the arm's URDF, ffsm's version and the text of ffsm's
own modules (an edited checkout sizes afresh), and numpy's version. A file that cannot be read or does not hold
what is expected is ignored (sized again, and rewritten); a folder that cannot be written keeps nothing,
silently — the gains are then sized as before.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
from pathlib import Path

import numpy as np

from ..sim.sizing import SizedGains, TorqueShortfall, Verification

FORMAT = 1  # of the stored JSON; another is ignored


@functools.cache
def _code_hash() -> str:
    """A hash of ffsm's version and of the text of its modules (computed once per process)."""
    from .. import __version__

    root = Path(__file__).resolve().parents[1]
    h = hashlib.sha256(f"{__version__}\n{np.__version__}\n{FORMAT}\n".encode())
    for path in sorted(root.rglob("*.py")):
        h.update(path.relative_to(root).as_posix().encode())
        h.update(path.read_bytes())
    return h.hexdigest()


def folder() -> Path | None:
    """Where the sized gains are kept: ``FFSM_SIZED_DIR`` if set (the tests' session sets its own), else ``sized/``
    beside the compiled kernels' folder (None: numba's default cache, next to the sources, not ours to write in)."""
    import numba

    if os.environ.get("FFSM_SIZED_DIR"):
        return Path(os.environ["FFSM_SIZED_DIR"])

    cache = numba.config.CACHE_DIR
    if not cache or not os.path.basename(cache).startswith("numba-"):
        return None
    return Path(cache).parent / "sized"


def key(text: str, kind: str, with_fixed: bool, urdf: Path | None, given: bool = False) -> str:
    """The file name of one sizing's result (module docstring); ``given``: the explicit gains' verification
    (``Case.verified``), not a sizing."""
    h = hashlib.sha256(_code_hash().encode())
    h.update(b"\0" + text.encode() + b"\0" + kind.encode() + (b"\0fixed" if with_fixed else b"\0alone")
             + (b"\0given" if given else b"\0auto"))
    if urdf is not None:
        try:
            h.update(b"\0urdf\0" + urdf.read_bytes())
        except OSError:
            h.update(b"\0urdf unreadable\0" + str(urdf).encode())
    return h.hexdigest()[:32]


def _encode(x):
    if isinstance(x, np.ndarray):
        return {"ndarray": x.tolist(), "dtype": str(x.dtype)}
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, dict):
        return {"dict": {str(k): _encode(v) for k, v in x.items()}}
    if isinstance(x, (list, tuple)):
        return [_encode(v) for v in x]
    return x


def _decode(x):
    if isinstance(x, dict) and "ndarray" in x:
        return np.asarray(x["ndarray"], dtype=np.dtype(x["dtype"]))
    if isinstance(x, dict) and "dict" in x:
        return {k: _decode(v) for k, v in x["dict"].items()}
    if isinstance(x, list):
        return [_decode(v) for v in x]
    return x


def _to_json(sized: SizedGains) -> str:
    fields = {k: _encode(v) for k, v in vars(sized).items() if k not in ("verification", "torque")}
    fields["verification"] = [{k: _encode(v) for k, v in vars(r).items()} for r in sized.verification]
    fields["torque"] = None if sized.torque is None else {k: _encode(v) for k, v in vars(sized.torque).items()}
    return json.dumps({"format": FORMAT, "sized": fields})


def _from_json(text: str) -> SizedGains:
    data = json.loads(text)
    if not isinstance(data, dict) or data.get("format") != FORMAT or not isinstance(data.get("sized"), dict):
        raise ValueError("not a stored sizing of this format")
    fields = {k: _decode(v) for k, v in data["sized"].items()}
    fields["verification"] = [Verification(**{k: _decode(v) for k, v in r.items()})
                              for r in data["sized"].get("verification", [])]
    torque = data["sized"].get("torque")
    fields["torque"] = None if torque is None else TorqueShortfall(**{k: _decode(v) for k, v in torque.items()})
    sized = SizedGains(**fields)
    if not isinstance(sized.gains, dict) or not isinstance(sized.D_bar, np.ndarray):
        raise ValueError("not a stored sizing")
    return sized


def _read(name: str) -> str | None:
    where = folder()
    if where is None:
        return None
    try:
        return (where / f"{name}.json").read_text(encoding="utf-8")
    except OSError:
        return None


def _write(name: str, text: str) -> Path | None:
    where = folder()
    if where is None:
        return None
    try:
        where.mkdir(parents=True, exist_ok=True)
        target = where / f"{name}.json"
        tmp = where / f".{name}.{os.getpid()}.tmp"
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, target)  # whole or not at all, for a process reading it meanwhile
        return target
    except OSError:
        return None


def load_capacity(name: str) -> tuple[list, list[str]] | None:
    """The stored wheels' capacity check under ``name`` (:func:`key`): (each wheel's
    :class:`ffsm.sim.wheel_sizing.WheelNeed`, the lines it prints), or None (none, or unreadable: checked again)."""
    from ..sim.wheel_sizing import WheelNeed

    text = _read(name)
    if text is None:
        return None
    try:
        data = json.loads(text)
        cap = data["capacity"] if isinstance(data, dict) and data.get("format") == FORMAT else None
        needs = [WheelNeed(**w) for w in cap["needs"]]
        lines = cap["lines"]
    except (ValueError, TypeError, KeyError):
        return None
    if not all(isinstance(x, str) for x in lines):
        return None
    return needs, list(lines)


def save_capacity(name: str, needs, lines) -> Path | None:
    """Keep a wheels' capacity check under ``name``; the file written, or None where nothing can be written."""
    return _write(name, json.dumps({"format": FORMAT, "capacity": {"needs": [vars(w) for w in needs],
                                                                    "lines": list(lines)}}))


def load(name: str) -> SizedGains | None:
    """The stored sizing under ``name`` (:func:`key`), or None (none, or unreadable: sized again)."""
    text = _read(name)
    if text is None:
        return None
    try:
        return _from_json(text)
    except (ValueError, TypeError, KeyError):
        return None


def save(name: str, sized: SizedGains) -> Path | None:
    """Keep ``sized`` under ``name``; the file written, or None where nothing can be written."""
    try:
        text = _to_json(sized)
    except (TypeError, ValueError):
        return None
    return _write(name, text)
