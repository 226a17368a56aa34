"""Where numba keeps ffsm's compiled kernels.

numba's ``cache=True`` notices when a function's own file changes, not when a
function it calls (in another module) does: an edited kernel would keep running
its stale compiled callers. The cache therefore lives in a folder named by a hash
of the whole package's source, so any change to ffsm compiles afresh and an
unchanged ffsm loads in about a second. ``NUMBA_CACHE_DIR`` (numba's own) or
``FFSM_CACHE_DIR`` choose the parent folder.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from pathlib import Path


def source_hash() -> str:
    """A short hash of every Python file of the package."""
    root = Path(__file__).resolve().parent
    h = hashlib.sha1()
    for path in sorted(root.rglob("*.py")):
        h.update(path.relative_to(root).as_posix().encode())
        h.update(path.read_bytes())
    return h.hexdigest()[:16]


def configure() -> str:
    import numba

    parent = os.environ.get("FFSM_CACHE_DIR") or os.environ.get("NUMBA_CACHE_DIR")
    candidates = [Path(parent)] if parent else []
    candidates += [Path.home() / ".cache" / "ffsm", Path(tempfile.gettempdir()) / "ffsm-cache"]
    tag = f"numba-{source_hash()}"
    for base in candidates:
        target = base / tag
        try:
            target.mkdir(parents=True, exist_ok=True)
            probe = target / ".writable"
            probe.touch()
        except OSError:
            continue
        numba.config.CACHE_DIR = str(target)
        return str(target)
    return numba.config.CACHE_DIR  # numba's default (next to the sources)
