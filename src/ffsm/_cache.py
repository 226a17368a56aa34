"""Where numba keeps ffsm's compiled kernels.

numba's ``cache=True`` notices when a function's own file changes, not when a
function it calls (in another module) does: an edited kernel would keep running
its stale compiled callers. The cache therefore lives in a folder named by a hash
of the kernels' source — every module that uses numba, every ffsm module those
import, transitively, and ffsm's changes to numba's compiler (``ffsm._compile``;
:func:`kernel_sources`) — so that any change to a kernel, to what it reads or to
how it is compiled compiles afresh, while a change elsewhere (the command line, the
scenario format, the figures, the sizing) keeps the compiled kernels, and an
unchanged ffsm loads them in about half a second. ``NUMBA_CACHE_DIR`` (numba's own) or
``FFSM_CACHE_DIR`` choose the parent folder.

Each version leaves a folder of a few tens of MB; :func:`prune` keeps the
``KEEP`` most recently used and removes the others once unused for a day (so
that two versions running side by side keep theirs).
"""

from __future__ import annotations

import hashlib
import os
import re
import shutil
import sys
import tempfile
import time
from pathlib import Path

KEEP = 8


ROOT = Path(__file__).resolve().parent


def _module_file(name: str) -> Path | None:
    """The file of ffsm module ``name`` (dotted), or None when it is not one (a function, a constant)."""
    p = ROOT.parent.joinpath(*name.split("."))
    if (p / "__init__.py").is_file():
        return p / "__init__.py"
    if p.with_suffix(".py").is_file():
        return p.with_suffix(".py")
    return None


# a module defining compiled code, and the import statements whose modules its kernels may read
_COMPILES = re.compile(r"^\s*@(?:numba\.)?(?:njit|jit|cfunc|vectorize|guvectorize|overload|generated_jit)\b"
                       r"|\b(?:njit|cfunc|vectorize|guvectorize|overload)\(", re.M)
_FROM = re.compile(r"^[ \t]*from[ \t]+(\.+[\w.]*|ffsm(?:\.[\w.]*)?)[ \t]+import[ \t]+(\([^)]*\)|[^\n]*)", re.M)
_IMPORT = re.compile(r"^[ \t]*import[ \t]+(ffsm\.[\w.]+)", re.M)


def _imported_files(path: Path, text: str) -> set[Path]:
    """The ffsm modules that ``path`` imports (``from .x import f`` names module x; ``from . import y`` y)."""
    parts = path.relative_to(ROOT.parent).with_suffix("").parts
    package = parts[:-1]  # a module's package; a package's __init__ is in its own package
    found = set()
    for where, names in _FROM.findall(text):
        dots = len(where) - len(where.lstrip("."))
        rest = where[dots:]
        base = list(package[:len(package) - dots + 1]) if dots else []
        module = ".".join(base + ([rest] if rest else []))
        if not module.startswith("ffsm"):
            continue
        listed = [n.split(" as ")[0].strip() for n in names.strip("()").replace("\\", " ").split(",")]
        listed = [n for n in (x.split("#")[0].strip() for x in listed) if n and n != "*"]
        subs = [f for f in (_module_file(f"{module}.{n}") for n in listed) if f is not None]
        found.update(subs)
        if len(subs) < len(listed) and _module_file(module) is not None:
            found.add(_module_file(module))
    found.update(f for f in map(_module_file, _IMPORT.findall(text)) if f is not None)
    return found


# ffsm's changes to numba's compiler (ffsm._compile): a change there may change what every kernel compiles to
COMPILER_FILES = ("_compile.py",)


def kernel_sources() -> list[Path]:
    """The files whose text the compiled kernels depend on: every ffsm module that defines compiled code
    (``@njit`` and numba's other decorators), every ffsm module those import, transitively (the constants
    and functions a kernel reads are compiled into it), and ffsm's changes to numba's compiler
    (``COMPILER_FILES``)."""
    texts = {path: path.read_text(encoding="utf-8") for path in ROOT.rglob("*.py")}
    seen = {path for path, text in texts.items() if _COMPILES.search(text)}
    seen |= {ROOT / name for name in COMPILER_FILES}
    todo = list(seen)
    while todo:
        path = todo.pop()
        for dep in _imported_files(path, texts[path]):
            if dep not in seen:
                seen.add(dep)
                todo.append(dep)
    return sorted(seen)


def source_hash() -> str:
    """A short hash of the kernels' source (:func:`kernel_sources`)."""
    h = hashlib.sha1()
    for path in kernel_sources():
        h.update(path.relative_to(ROOT).as_posix().encode())
        h.update(path.read_bytes())
    return h.hexdigest()[:16]


def _locked_save(self, key, data):
    """numba's ``IndexDataCacheFile.save``, safe when processes save into one cache at once.

    numba reads the index, adds its entry and writes it back, then writes the data file it named: two
    processes compiling different specialisations of one kernel (a run and the loop's precompile, two sweep
    workers, two test workers) can each pick data file 1, the last index written keeps one entry and the
    last data written may be the other's code, which the next load would run under the wrong types. Here
    the index's update holds an exclusive lock on ``<index>.lock``, reads the index afresh under it, and a
    new entry's data is written before the index that names it (a reader sees no entry or a whole one).
    """
    import fcntl
    import itertools

    with open(self._index_path + ".lock", "ab") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            overloads = self._load_index()
            name = overloads.get(key)
            if name is not None:  # the same key: the same signature's code, rewritten in place
                self._save_data(name, data)
                return
            existing = set(overloads.values())
            name = next(n for n in map(self._data_name, itertools.count(1)) if n not in existing)
            self._save_data(name, data)
            overloads[key] = name
            self._save_index(overloads)
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


def _save_safely() -> None:
    """Make numba's cache saves safe across processes (:func:`_locked_save`), where file locks exist."""
    try:
        import fcntl  # noqa: F401
    except ImportError:  # not a POSIX system: numba's own save
        return
    from numba.core import caching

    caching.IndexDataCacheFile.save = _locked_save


#: the cache files found unreadable by this process (each said once)
_UNREADABLE: set[str] = set()


def _unreadable(path: str, exc: BaseException) -> None:
    """Say, once per file, that a cache file could not be read and its kernel compiles again."""
    if path not in _UNREADABLE:
        _UNREADABLE.add(path)
        print(f"ffsm: note: the kernel cache's {Path(path).name} in {Path(path).parent} cannot be read "
              f"({type(exc).__name__}: cut short or damaged?): compiling that kernel again, the cache rewritten",
              file=sys.stderr, flush=True)


def _load_tolerantly() -> None:
    """Make numba read an unreadable cache file as no entry, so that its kernel compiles again and the file is
    rewritten: an index or a data file cut short (a full disk, a killed process) would otherwise stop every run
    with numba's UnpicklingError until the user finds and deletes the cache. Whatever unpickling a damaged
    file raises is the file's fault, and the kernel is compiled instead (the note says which file)."""
    from numba.core import caching

    cls = caching.IndexDataCacheFile
    if getattr(cls, "_ffsm_tolerant", False):
        return
    load_index, load_data = cls._load_index, cls._load_data

    def _load_index(self):
        try:
            return load_index(self)
        except Exception as exc:  # noqa: BLE001 - any unpickling failure: an unreadable index is no index
            _unreadable(self._index_path, exc)
            return {}

    def _load_data(self, name):
        try:
            return load_data(self, name)
        except OSError:
            raise
        except Exception as exc:  # noqa: BLE001 - as above; numba's load reads an OSError as no entry
            _unreadable(self._data_path(name), exc)
            raise OSError(f"{self._data_path(name)}: unreadable") from None

    cls._load_index, cls._load_data, cls._ffsm_tolerant = _load_index, _load_data, True


def configure() -> str:
    import numba

    _save_safely()
    _load_tolerantly()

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
        prune(base, keep=target)
        return str(target)
    return numba.config.CACHE_DIR  # numba's default (next to the sources)


def prune(base: Path, keep: Path, now: float | None = None) -> list[Path]:
    """Remove old versions' folders under ``base`` (see the module's docstring); returns them.

    A folder's last use is the time of its ``.writable`` probe, touched at every import.
    """
    now = time.time() if now is None else now
    folders = []
    for d in base.glob("numba-*"):
        try:
            folders.append(((d / ".writable").stat().st_mtime, d))
        except OSError:
            continue
    folders.sort(reverse=True)
    removed = []
    for used, d in folders[KEEP:]:
        if d != keep and now - used > 86400.0:
            shutil.rmtree(d, ignore_errors=True)
            removed.append(d)
    return removed


def is_warm(cache_dir: str) -> bool:
    """Whether the closed loop, most of the first run's compile time, is in ``cache_dir`` yet
    (numba's index file of ``ffsm.sim.loop.run_chunk``, in a subfolder per source folder)."""
    try:
        return any(Path(cache_dir).rglob("loop.run_chunk-*.nbi"))
    except OSError:
        return False


# the processes compiling the loop for this one (ffsm.precompile.start): a run waits for them before its first
# sample, then numba loads the loop from the cache instead of compiling it again
_BACKGROUND: list = []


def compiling_elsewhere(proc) -> None:
    """Register a process (a ``subprocess.Popen``) that compiles the loop into this cache for this process."""
    proc.ffsm_owner = os.getpid()  # its parent: the one process that can wait for it and end it
    _BACKGROUND.append(proc)


def _owned(proc) -> bool:
    """Whether this process is the background compile's parent (a fake without the mark counts as owned)."""
    return getattr(proc, "ffsm_owner", os.getpid()) == os.getpid()


def process_state(pid: int) -> str | None:
    """A process's state letter in /proc (Linux: R running, S sleeping, Z ended but not yet reaped by its parent,
    X dead), or None when it is gone (or /proc cannot say)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return None


def _ended(proc) -> bool:
    """Whether a background compile has ended. Its parent asks for its exit status; a process forked from that
    parent after it started (a sweep's warm-up, ``ffsm.sweep.execute._compiled_aside``) cannot wait for another's
    child, and reads its state in /proc: gone, or ended and not yet reaped by its parent (Z)."""
    if _owned(proc):
        return proc.poll() is not None
    return process_state(proc.pid) in (None, "Z", "X")


def wait_for_the_loop() -> None:
    """Before a run's first sample: let the loop's background compile finish (:func:`compiling_elsewhere`), so
    that numba loads it from the cache; a live line says what the wait is. Returns at once without one."""
    from ._status import waiting

    while _BACKGROUND:
        proc = _BACKGROUND[-1]
        if not _ended(proc):
            with waiting("ffsm: compiling the closed loop in a second process (once per version)"):
                if _owned(proc):
                    proc.wait()
                else:
                    while not _ended(proc):
                        time.sleep(0.05)
        _BACKGROUND.pop()


def stop_compiling_elsewhere() -> None:
    """End the background compiles this process started (at its exit, or when it was interrupted); a process
    forked from their parent only forgets them."""
    while _BACKGROUND:
        proc = _BACKGROUND.pop()
        if _owned(proc) and proc.poll() is None:
            proc.terminate()


# A first `ffsm run` of one controller on P2 with an empty cache, measured by
# benchmarks/bench_cold_start.py on this project's 2-core machine (docs/benchmarks.md, "Cold start"):
# the estimate the notice prints
FIRST_RUN_SECONDS = 70


def first_run_notice(cache_dir: str) -> str | None:
    """The line to print before a first run compiles the kernels, or None once they are cached."""
    if is_warm(cache_dir):
        return None
    return (f"ffsm: first run of this version: compiling the kernels (about {FIRST_RUN_SECONDS} s, once; "
            f"cached in {cache_dir})")


def notify_first_run() -> None:
    """Print :func:`first_run_notice` of the cache in use to stderr, if there is one to print, and from
    then on show what compiles (:func:`show_compiling`)."""
    import numba

    if not numba.config.CACHE_DIR:  # numba's default, next to the sources: nothing to look at
        return
    line = first_run_notice(numba.config.CACHE_DIR)
    if line:
        print(line, file=sys.stderr, flush=True)
    show_compiling()


def _compile_listener(stream):
    """A listener of numba's ``numba:compile`` events that keeps one line of ``stream`` up to date with the
    kernel compiling now, how many have compiled and for how long; the line is cleared when the
    outermost compile ends (a progress bar on that line takes it back at its next update)."""
    import contextlib
    import threading

    from numba.core import event

    from . import _status

    class CompileLine(event.Listener):
        depth, done, t0, name, live = 0, 0, None, "", None
        lock = threading.Lock()

        def text(self) -> str:
            return f"ffsm: compiling {self.name} ({self.done} kernels compiled, {time.perf_counter() - self.t0:.0f} s)"

        def tick(self):  # the same line again, its seconds moving while one kernel compiles for long
            with self.lock:
                if self.depth > 0:
                    stream.write(f"\r{self.text()}\x1b[K")
                    stream.flush()

        def on_start(self, ev):
            f = ev.data["dispatcher"].py_func
            if self.t0 is None:
                self.t0 = time.perf_counter()
            with self.lock:
                self.depth += 1
                self.name = f"{f.__module__.removeprefix('ffsm.')}.{f.__qualname__}"
                if not _status._on["active"]:  # a waiting line (rich's) has the terminal: its spinner shows
                    stream.write(f"\r\x1b[K{self.text()}")
                    stream.flush()
            if self.depth == 1:
                _status._on["compiling"] = True
                self.live = contextlib.ExitStack()
                self.live.enter_context(_status.kept_live(self.tick, during_compiles=True))

        def on_end(self, ev):
            with self.lock:
                self.depth -= 1
                self.done += 1
                outermost = self.depth == 0
                if outermost and not _status._on["active"]:
                    stream.write("\r\x1b[K")
                    stream.flush()
            if outermost:
                live, self.live = self.live, None
                _status._on["compiling"] = False
                if live is not None:
                    live.close()

    return CompileLine()


_listening: list = []


def show_compiling(stream=None) -> bool:
    """From now on, while numba compiles a kernel, show its name and the count so far on one line of
    ``stream`` (stderr; :func:`_compile_listener`), when it is a terminal and the command line shows
    live lines (:func:`ffsm._status.enabled`). Once per process; returns whether it shows."""
    from numba.core import event

    from . import _status

    stream = sys.stderr if stream is None else stream
    try:
        tty = stream.isatty()
    except (AttributeError, ValueError):
        tty = False
    if not _listening and tty and _status.enabled():
        _listening.append(_compile_listener(stream))
        event.register("numba:compile", _listening[0])
    return bool(_listening)
