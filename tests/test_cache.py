"""The compiled-kernel cache (ffsm._cache): old versions' folders pruned, the first-run notice."""

from __future__ import annotations

import os
import time

from ffsm import _cache


def _folder(base, name, age_s, now):
    d = base / f"numba-{name}"
    (d / "sim_x").mkdir(parents=True)
    probe = d / ".writable"
    probe.touch()
    os.utime(probe, (now - age_s, now - age_s))
    return d


def test_prune_keeps_the_recent_and_the_current_version(tmp_path):
    now = time.time()
    day = 86400.0
    old = [_folder(tmp_path, f"old{i:02d}", 2 * day + 60.0 * i, now) for i in range(12)]
    recent = [_folder(tmp_path, f"new{i}", 600.0 * (i + 1), now) for i in range(3)]
    current = old[-1]  # the oldest probe, but the folder this process uses
    (tmp_path / "unrelated").mkdir()
    removed = _cache.prune(tmp_path, keep=current, now=now)
    left = {p.name for p in tmp_path.iterdir()}
    # the KEEP most recently used stay: the 3 recent ones and the 5 newest old ones
    expected_kept = {d.name for d in recent} | {d.name for d in old[:_cache.KEEP - len(recent)]}
    assert expected_kept | {current.name, "unrelated"} == left
    assert sorted(removed) == sorted(set(old) - {current} - {tmp_path / n for n in expected_kept})
    assert len(removed) == 12 - (_cache.KEEP - 3) - 1


def test_prune_spares_folders_used_within_a_day(tmp_path):
    now = time.time()
    folders = [_folder(tmp_path, f"v{i:02d}", 3600.0 * i, now) for i in range(_cache.KEEP + 4)]
    assert _cache.prune(tmp_path, keep=folders[0], now=now) == []
    assert len(list(tmp_path.iterdir())) == _cache.KEEP + 4


def test_first_run_notice_until_the_loop_is_cached(tmp_path):
    line = _cache.first_run_notice(str(tmp_path))
    assert line is not None and "compiling" in line and str(tmp_path) in line and "\n" not in line
    (tmp_path / "sim_0123").mkdir()
    (tmp_path / "sim_0123" / "loop.run_chunk-150.py311.nbi").touch()
    assert _cache.first_run_notice(str(tmp_path)) is None


def test_the_folder_in_use_is_the_versions_own(tmp_path):
    import numba

    from ffsm import CACHE_DIR

    assert numba.config.CACHE_DIR == CACHE_DIR
    assert os.path.basename(CACHE_DIR) == f"numba-{_cache.source_hash()}"
    assert os.path.exists(os.path.join(CACHE_DIR, ".writable"))


def test_the_loop_leaves_the_index_the_notice_looks_for():
    """After a real simulate the cache in use counts as warm (numba's index file name for the loop
    is what is_warm looks for)."""
    from pathlib import Path

    from ffsm import CACHE_DIR
    from ffsm.scenario import load
    from ffsm.study import simulate_case

    case = load(Path(__file__).resolve().parents[1] / "scenarios" / "p2_nominal.toml")
    assert simulate_case(case, "PPASTDO", horizon=0.01).attrs["status"] == "ok"
    assert _cache.is_warm(CACHE_DIR)


class _Terminal:
    """A stream that says it is a terminal and keeps what is written to it."""

    def __init__(self, tty=True):
        self.text, self.tty = [], tty

    def write(self, s):
        self.text.append(s)

    def flush(self):
        pass

    def isatty(self):
        return self.tty


def test_the_wait_names_what_compiles_and_counts_it():
    from numba import njit
    from numba.core import event

    @njit  # not cached: it compiles now, inside the listener
    def _inner_kernel(x):
        return x + 1.0

    @njit
    def _outer_kernel(x):
        return _inner_kernel(x) * 2.0

    @njit
    def _later_kernel(x):
        return x - 1.0

    term = _Terminal()
    with event.install_listener("numba:compile", _cache._compile_listener(term)):
        assert _outer_kernel(1.0) == 4.0
        cleared = term.text[-1] == "\r\x1b[K"  # when the outermost compile ends
        assert _later_kernel(1.0) == 0.0
    assert cleared and term.text[-1] == "\r\x1b[K"
    assert term.text.count("\r\x1b[K") == 2  # the line cleared once per outermost compile, not inside one
    shown = [x for x in "".join(term.text).split("\r\x1b[K") if x]
    # the outer kernel starts first (its typing compiles the inner one), each line with the count so far
    assert shown[0].startswith("ffsm: compiling ") and "_outer_kernel" in shown[0] and "(0 kernels compiled" in shown[0]
    assert "_inner_kernel" in shown[1] and "(0 kernels compiled" in shown[1]
    assert "_later_kernel" in shown[2] and "(2 kernels compiled" in shown[2]
    assert len(shown) == 3


def test_the_compile_line_moves_while_one_kernel_compiles_for_long(monkeypatch):
    """A kernel that compiles for many seconds (the closed loop's parts take 30 s on a loaded machine) keeps its
    line live: rewritten every half second with its seconds, until the outermost compile ends; then nothing."""
    import time
    from types import SimpleNamespace

    from ffsm import _status

    def _slow_kernel():
        pass

    monkeypatch.setattr(_status, "_on", {"enabled": True, "active": False, "compiling": False})
    term = _Terminal()
    line = _cache._compile_listener(term)
    ev = SimpleNamespace(data={"dispatcher": SimpleNamespace(py_func=_slow_kernel)})
    line.on_start(ev)
    assert _status._on["compiling"]  # the study's bar leaves the terminal to it meanwhile
    time.sleep(1.8)
    redrawn = [x for x in term.text if x.startswith("\r") and x.endswith("\x1b[K") and "_slow_kernel" in x]
    assert len(redrawn) >= 2, term.text
    import re

    seconds = re.search(r"ffsm: compiling .*_slow_kernel \(0 kernels compiled, (\d+) s\)", redrawn[-1])
    assert seconds and int(seconds.group(1)) >= 1, redrawn[-1]  # its time moved
    line.on_end(ev)
    assert term.text[-1] == "\r\x1b[K" and not _status._on["compiling"]
    n = len(term.text)
    time.sleep(1.2)
    assert len(term.text) == n  # the ticking stopped with the compile


def test_the_compile_line_shows_only_on_a_terminal_of_the_command_line(monkeypatch):
    from ffsm import _status

    monkeypatch.setattr(_cache, "_listening", [])
    monkeypatch.setattr(_status, "_on", {"enabled": True, "active": False, "compiling": False})
    assert not _cache.show_compiling(_Terminal(tty=False))  # a pipe, a log file
    monkeypatch.setattr(_status, "_on", {"enabled": False, "active": False, "compiling": False})
    assert not _cache.show_compiling(_Terminal())  # a library call
    monkeypatch.setattr(_status, "_on", {"enabled": True, "active": False, "compiling": False})
    from numba.core import event

    term = _Terminal()
    try:
        assert _cache.show_compiling(term)
        assert _cache.show_compiling(_Terminal())  # once per process: the second call adds nothing
        assert len(_cache._listening) == 1
    finally:
        event.unregister("numba:compile", _cache._listening[0])


def _modules_with_kernels():
    """Every ffsm module that defines a compiled function, found by importing them all and looking at what
    they hold (not by reading their text, as ffsm._cache does)."""
    import importlib
    import pkgutil

    import numba.core.registry

    import ffsm

    found = set()
    for info in pkgutil.walk_packages(ffsm.__path__, "ffsm."):
        mod = importlib.import_module(info.name)
        for obj in vars(mod).values():
            if isinstance(obj, numba.core.registry.CPUDispatcher) and obj.py_func.__module__ == info.name:
                found.add(os.path.realpath(mod.__file__))
    return found


def test_the_kernel_cache_is_keyed_by_every_module_that_compiles():
    sources = {os.path.realpath(p) for p in _cache.kernel_sources()}
    compiled = _modules_with_kernels()
    assert len(compiled) >= 15
    assert compiled <= sources, sorted(compiled - sources)


def test_the_kernel_sources_hold_what_the_kernels_import():
    """Closed under ffsm's own imports, checked by Python's parser (ffsm._cache reads import lines by pattern)."""
    import ast

    root = _cache.ROOT
    sources = set(_cache.kernel_sources())
    for path in sources:
        package = path.relative_to(root.parent).with_suffix("").parts[:-1]
        for node in ast.walk(ast.parse(path.read_text())):
            if not isinstance(node, ast.ImportFrom) or not (node.level or (node.module or "").startswith("ffsm")):
                continue
            base = list(package[:len(package) - node.level + 1]) if node.level else []
            dotted = ".".join(base + ([node.module] if node.module else []))
            for alias in node.names:
                for cand in (f"{dotted}.{alias.name}", dotted):
                    f = root.parent.joinpath(*cand.split("."))
                    f = f / "__init__.py" if f.is_dir() else f.with_suffix(".py")
                    if f.is_file():
                        assert f in sources, f"{path.name} imports {cand}, not in the kernel sources"
                        break


def test_only_a_kernel_change_compiles_afresh(tmp_path, monkeypatch):
    import shutil

    copy = tmp_path / "ffsm"
    shutil.copytree(_cache.ROOT, copy, ignore=shutil.ignore_patterns("__pycache__"))
    monkeypatch.setattr(_cache, "ROOT", copy)
    before = _cache.source_hash()
    for path in ["cli.py", "study.py", "scenario/schema.py", "sim/sizing.py", "results/figures.py"]:
        (copy / path).write_text((copy / path).read_text() + "\n# edited\n")
        assert _cache.source_hash() == before, path
    # a kernel, a module whose names a kernel reads (control/task.py, through control/base.py), and ffsm's
    # changes to numba's compiler (an existing cache would otherwise hide what they change)
    for path in ["algorithms/aba.py", "control/task.py", "sim/loop.py", "_compile.py"]:
        (copy / path).write_text((copy / path).read_text() + "\n# edited\n")
        after = _cache.source_hash()
        assert after != before, path
        before = after


def _save_many(args):
    """One process's saves into a shared numba cache index: ``count`` keys of its own, each with its data."""
    folder, worker, count = args
    from numba.core import caching

    store = caching.IndexDataCacheFile(folder, "shared.kernel-1.py311", ("stamp", 1))
    for k in range(count):
        store.save((worker, k), f"code of {worker}/{k}".encode())


def test_processes_saving_into_one_cache_at_once_keep_every_entry_with_its_own_code(tmp_path):
    # a run and its loop's precompile, or two sweep workers, save specialisations of one kernel at once:
    # numba's own save loses index entries and can give one key another's code (ffsm._cache._locked_save)
    import multiprocessing

    from numba.core import caching

    import ffsm  # noqa: F401  (installs the locked save)

    workers, count = 4, 40
    with multiprocessing.get_context("fork").Pool(workers) as pool:
        pool.map(_save_many, [(str(tmp_path), w, count) for w in range(workers)])
    store = caching.IndexDataCacheFile(str(tmp_path), "shared.kernel-1.py311", ("stamp", 1))
    got = {(w, k): store.load((w, k)) for w in range(workers) for k in range(count)}
    assert {key for key, data in got.items() if data is None} == set()
    assert {key for key, data in got.items() if data != f"code of {key[0]}/{key[1]}".encode()} == set()
    assert len(list(tmp_path.glob("shared.kernel-1.py311.*.nbc"))) == workers * count
