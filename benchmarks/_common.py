"""Shared helpers of the benchmarks: timing, fresh-subprocess start-up, machine info, P2.

Not a test: nothing here asserts a speed. The scripts print Markdown and can save
the raw numbers as JSON (``--json PATH``); :mod:`run_all` turns them into
``docs/benchmarks.md``.
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
import timeit
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
# ``run_all.py --snapshot REV`` measures a clean copy of src/ and tests/ at a commit
# (on PYTHONPATH, ahead of the editable install); otherwise the working tree.
CODE_ROOT = Path(os.environ.get("FFSM_BENCH_ROOT") or ROOT)
SNAPSHOT_REV = os.environ.get("FFSM_BENCH_REV") or None
TESTS = CODE_ROOT / "tests"


def bridge_module():
    """tests/pinocchio_bridge.py (how the same URDF is loaded in Pinocchio, joints mapped by name)."""
    if str(TESTS) not in sys.path:
        sys.path.insert(0, str(TESTS))
    import pinocchio_bridge

    return pinocchio_bridge


# ----------------------------------------------------------------------------- timing
def time_call(fn, repeat: int = 7, min_time: float = 0.05, warmup: int = 20) -> dict:
    """Per-call time of ``fn()`` in seconds: ``warmup`` calls, then ``repeat`` timeit repeats.

    Each repeat runs ``number`` calls, with ``number`` chosen (timeit's autorange, scaled)
    so that a repeat lasts about ``min_time`` seconds. Returns the median and the best
    (minimum) per-call time over the repeats, and the raw repeat times.
    """
    for _ in range(warmup):
        fn()
    t = timeit.Timer(fn)
    number, elapsed = t.autorange()  # ≥ 0.2 s; scale down to about min_time per repeat
    number = max(1, int(number * min_time / max(elapsed, 1e-9)))
    raw = t.repeat(repeat=repeat, number=number)
    per = np.array(raw) / number
    return {"median": float(np.median(per)), "best": float(per.min()), "number": number,
            "repeat": repeat, "per_call": per.tolist()}


def time_pair(f, g, repeat: int = 7, min_time: float = 0.05, warmup: int = 20) -> tuple[dict, dict]:
    """:func:`time_call` of two callables with their repeats interleaved (f, g, f, g, ...).

    On a shared machine the load drifts; interleaving keeps the ratio f/g honest.
    """
    timers = []
    for fn in (f, g):
        for _ in range(warmup):
            fn()
        t = timeit.Timer(fn)
        number, elapsed = t.autorange()
        timers.append((t, max(1, int(number * min_time / max(elapsed, 1e-9)))))
    raw = ([], [])
    for _ in range(repeat):
        for i, (t, number) in enumerate(timers):
            raw[i].append(t.timeit(number) / number)
    out = []
    for (_, number), per in zip(timers, raw, strict=True):
        per = np.array(per)
        out.append({"median": float(np.median(per)), "best": float(per.min()), "number": number,
                    "repeat": repeat, "per_call": per.tolist()})
    return out[0], out[1]


@contextlib.contextmanager
def loop_clock():
    """Times the compiled loop of every ``ffsm.simulate`` call inside the block: each of its ``run_chunk``
    calls, nothing else (not the trajectory sampling nor the Dataset). Yields a dict whose ``cpu``
    (this thread's CPU time), ``wall`` (s) and ``samples`` accumulate."""
    sim = importlib.import_module("ffsm.sim.simulate")  # the module (ffsm.sim.simulate is also the function)
    inner = sim.run_chunk
    acc = {"cpu": 0.0, "wall": 0.0, "samples": 0}

    def timed(k0, k1, *a):
        c, w = time.thread_time(), time.perf_counter()
        status, k = inner(k0, k1, *a)
        acc["cpu"] += time.thread_time() - c
        acc["wall"] += time.perf_counter() - w
        acc["samples"] += k - k0
        return status, k

    sim.run_chunk = timed
    try:
        yield acc
    finally:
        sim.run_chunk = inner


# ----------------------------------------------------------------------------- fresh processes
def run_fresh(code: str, cache_dir: str | None = None, timeout: float = 900.0) -> dict:
    """Run ``code`` in a fresh ``python -c`` and return the JSON it prints on its last line.

    ``cache_dir`` sets NUMBA_CACHE_DIR (and FFSM_CACHE_DIR, which ffsm reads first), so that the
    compile-from-empty-cache and the load-from-cache times are measured without touching the
    package's own cache.
    """
    env = dict(os.environ)
    if cache_dir is not None:
        env["NUMBA_CACHE_DIR"] = cache_dir
        env["FFSM_CACHE_DIR"] = cache_dir
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                         timeout=timeout, cwd=str(ROOT))
    if out.returncode != 0:
        raise RuntimeError(f"fresh subprocess failed ({out.returncode}):\n{out.stderr[-4000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def source_fingerprint() -> str:
    """A hash of the package's sources by content (paths relative to the checkout): numba's
    cache is invalid once any of them changes, and the same code hashes alike anywhere."""
    h = hashlib.sha256()
    for p in sorted((CODE_ROOT / "src" / "ffsm").rglob("*.py")):
        try:
            h.update(str(p.relative_to(CODE_ROOT)).encode() + p.read_bytes())
        except OSError:
            pass
    return h.hexdigest()


def cold_and_cached(code: str, attempts: int = 3) -> tuple[dict, dict]:
    """(first run with an empty numba cache = compile, second run = cache load) of ``code``.

    If the sources change between the two runs (someone editing the package), the
    second run recompiles instead of loading; the pair is then measured again, and
    flagged with ``"sources_changed": True`` if that keeps happening.
    """
    for _ in range(attempts):
        before = source_fingerprint()
        with tempfile.TemporaryDirectory(prefix="ffsm-bench-numba-") as d:
            cold = run_fresh(code, cache_dir=d)
            cached = run_fresh(code, cache_dir=d)
        if source_fingerprint() == before:
            return cold, cached
    cached["sources_changed"] = True
    return cold, cached


# ----------------------------------------------------------------------------- where the numbers come from
def _git(*args) -> str:
    try:
        return subprocess.run(["git", *args], capture_output=True, text=True, cwd=str(ROOT),
                              timeout=30).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return ""


def machine_info() -> dict:
    import numba
    import pinocchio

    cpu = platform.processor()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import ffsm

    ksha = source_fingerprint()[:12]
    if SNAPSHOT_REV:
        commit, dirty = _git("rev-parse", "--short", SNAPSHOT_REV), ""
    else:
        commit, dirty = _git("rev-parse", "--short", "HEAD"), _git("status", "--porcelain", "--", "src")
    return {
        "cpu": cpu, "cores": os.cpu_count(), "python": platform.python_version(),
        "numpy": np.__version__, "numba": numba.__version__, "pinocchio": pinocchio.__version__,
        "git_commit": commit, "snapshot": bool(SNAPSHOT_REV), "ffsm_file": str(Path(ffsm.__file__).parent),
        "src_modified": bool(dirty), "sources_sha256": ksha,
        "loadavg_1min": os.getloadavg()[0] if hasattr(os, "getloadavg") else None,
        "measured_at": time.strftime("%Y-%m-%d %H:%M"),
    }


def save_json(path: str | None, data: dict) -> None:
    if path:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        Path(path).write_text(json.dumps(data, indent=1))


def report(res: dict, md: str, json_path: str | None, md_path: str | None) -> dict:
    """A benchmark's ending: its Markdown tables on stdout, the raw numbers as JSON, the tables to a
    file if asked; returns ``res``."""
    print(md)
    save_json(json_path, res)
    if md_path:
        Path(md_path).write_text(md + "\n")
    return res


def startup_table(s: dict, first_col: str) -> list[str]:
    """Markdown rows of a :func:`cold_and_cached` result {"cold": ..., "cached": ...}."""
    t = [f"| {first_col} | empty numba cache (compile) | cached (load) |", "|---|---:|---:|"]
    for k, v in s["cold"].items():
        t.append(f"| {k} | {v:.2f} s | {s['cached'].get(k, float('nan')):.3f} s |")
    if s["cached"].get("sources_changed"):
        t += ["", "**The package's sources changed during this measurement (concurrent edits): the cached "
              "column may include recompilation.**"]
    return t


def fmt_us(x: float) -> str:
    """Seconds as µs: 2 decimals below 10 µs, 1 below 100 µs, none above."""
    us = x * 1e6
    return f"{us:.2f}" if us < 10 else (f"{us:.1f}" if us < 100 else f"{us:.0f}")


# ----------------------------------------------------------------------------- benchmark P2 (THEORY §13)
P2_THETA0 = (0.3, 1.2)
P2_E0 = (-0.05, 0.05)
P2_RADIUS, P2_OMEGA = 0.2, 0.5
P2_FUNNEL = (0.1, 0.005, 1.0, 0.2)


def p2_circle_center(model) -> np.ndarray:
    """c of p_d(t) = c + 0.2 [cos 0.5t, sin 0.5t] such that e(0) = p_t(0) − p_d(0) = (−0.05, 0.05)."""
    import ffsm

    p_t = ffsm.frame_pose(model, model.configuration(np.array(P2_THETA0)), "tool")[:3, 3]
    c = p_t.copy()
    c[:2] -= np.array(P2_E0)
    c[0] -= P2_RADIUS
    return c


def p2_nominal():
    """(model, PP-ASTDO controller with default gains, circle trajectory, Θ0) of P2 nominal."""
    import ffsm

    model = ffsm.planar_2dof()
    traj = ffsm.Circle(p2_circle_center(model), P2_RADIUS, P2_OMEGA)
    ctrl = ffsm.PPASTDO(model, ffsm.Task.of("planar_position", "tool"), ffsm.Funnel(*P2_FUNNEL))
    return model, ctrl, traj, np.array(P2_THETA0)


# ----------------------------------------------------------------------------- a 7-joint arm on a satellite
ARM7_SCENARIO = "xarm7_satellite.toml"  # the shipped xArm 7 on a 300 kg satellite, full pose (n = 7 > m = 6)


def arm7_satellite(Ts: float = 1e-3):
    """(model, PP-ASTDO with the gains sized for ``Ts``, trajectory, Θ0) of the shipped xArm 7 scenario.

    The plant is the nominal model (no uncertainty, no disturbance), as for P2: the rows time the
    same loop in ffsm and in Python + Pinocchio. Gains: ``ffsm.size_gains`` at this T_s (THEORY §10c),
    which also sets the null-space terms of n > m (THEORY §6).
    """
    import ffsm
    from ffsm.scenario.load import load
    from ffsm.study import SCENARIO_DIR

    case = load(SCENARIO_DIR / ARM7_SCENARIO)
    kw = case.sim_kwargs
    sized = ffsm.size_gains(case.nominal, case.task, case.funnel, case.trajectory, Ts=Ts, horizon=kw["horizon"],
                            theta0=kw["theta0"], controllers=("PPASTDO",))["PPASTDO"]
    ctrl = ffsm.PPASTDO(case.nominal, case.task, case.funnel, **sized.gains)
    return case.nominal, ctrl, case.trajectory, np.asarray(kw["theta0"], float)
