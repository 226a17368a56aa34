"""Cold start: the first result with an empty kernel cache, and the warm start after it (issue 23).

    python benchmarks/bench_cold_start.py [--no-reproduce] [--json PATH] [--write]

``--write`` keeps the raw numbers in benchmarks/results/cold_start.json and puts the README's sentence on the
start-up times (:func:`sentence`) between its ``<!-- cold-start:start -->`` markers.

Each row is a fresh process, as a user starts it, timed end to end (wall time, and the CPU time
of the child, user + system, which other processes on a shared machine inflate less):

1. ``import ffsm``;
2. the first ``ffsm run scenarios/p2_nominal.toml -c PPASTDO --no-figures`` with an empty
   ``FFSM_CACHE_DIR`` (every kernel the run uses compiles);
3. the same run again on that cache (the warm start), then with its figures;
4. the first ``ffsm reproduce --no-animation`` with an empty cache (the study: two scenarios × five
   controllers, figures, summary and report.html), unless ``--no-reproduce``.

The CLI rows run ``ffsm.cli.main`` under a listener of numba's ``numba:compile`` events, which
records each compiled function's time: inclusive (with the callees it compiled) and exclusive
(its own typing, lowering and LLVM; a caller's LLVM pass also re-optimises the callees it
inlines). Not a test: nothing here asserts a speed; the 1-minute load average is recorded
with each row.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import ROOT, machine_info, report  # noqa: E402

sys.path.insert(0, str(ROOT / "tools"))
from blocks import write_block  # noqa: E402  (tools/blocks.py: the generated blocks of README and docs)

README = ROOT / "README.md"
RESULT = ROOT / "benchmarks" / "results" / "cold_start.json"

SCENARIO = ROOT / "scenarios" / "p2_nominal.toml"
# targets of issue 23, on the 2-core machine of docs/benchmarks.md
TARGET_FIRST_RUN = 20.0
TARGET_FIRST_REPRODUCE = 40.0
TARGET_WARM_RUN = 1.5

# earlier measurements of this table, each by this script on this machine (wall s, CPU s of the child, the
# 1-minute load); the route each row measured is in docs/benchmarks.md, "Routes measured for the cold start"
HISTORY = [
    # (commit or state, first run wall, CPU, first reproduce wall, CPU, warm run wall, CPU, load)
    ("d03fd6c (before issue 23's work)", 209.0, 139.9, 265.3, 174.6, 4.0, 3.6, 5.9),
    ("+ the loop as the compiled entry point (loop_workspace)", 185.5, 131.7, None, None, 5.3, 4.9, 3.9),
    ("+ crba_into, rnea_into, kinematics_into compiled once, not inlined", 159.7, 109.0, None, None, 6.5, 4.3, 2.1),
    # the machine ran out of memory (others' processes) during this one: its import and reproduce rows, and
    # the reproduce's CPU time, are inflated by the thrashing (1-minute load up to 2100)
    ("+ one RKMK4 call site (fd5f80c)", 108.4, 99.3, 606.7, 232.4, 5.9, 3.8, 8.2),
    # the CPU of a first run counts the second process that compiles the loop meanwhile (ffsm.precompile)
    ("+ kernel-only cache key, lazy figures, no dask.array, plain workspaces, the loop precompiled (5e1b400)",
     76.4, 87.0, None, None, 2.4, 2.4, 0.6),
    # numba's front end without its redundant work (ffsm._compile: the inlined callee's untyped IR once per
    # function, the flags' hash and equality, uncoloured error messages), bit for bit the same code
    ("+ numba's front end without its repeated work (ee426b0)", 52.4, 65.9, 78.3, 92.4, 2.3, 2.5, 1.3),
    # the command line's netCDF writes without importing dask.distributed (ffsm.cli._no_dask_scheduler)
    ("+ the writer without dask.distributed's import (a0240ab)", 52.0, 65.3, 77.9, 91.6, 2.0, 2.2, 0.9),
    # a study's run figures drawn in helper processes beside its runs (ffsm._drawing); load 2.4 at its start
    ("+ a study's figures drawn in two helper processes (6d25f69)", 55.7, 70.5, 66.7, 93.5, 2.0, 2.2, 2.4),
    # the loop grown with the base's wheels and thrusters and what PP-ASTDO knows (lag, delay, drives): load 0.0
    ("+ wheels, thrusters, the known lag, delay and drives in the loop (16dd345)", 69.7, 84.0, 84.9, 113.8, 2.5, 2.7,
     0.0),
]

# the child: ffsm's CLI under a recorder of numba's compile events, written to FFSM_BENCH_EVENTS
_CLI = r"""
import json, os, sys, time
from numba.core import event as ev

stack, rows = [], []

class Rec(ev.Listener):
    def on_start(self, e):
        d = e.data["dispatcher"]
        stack.append([f"{d.py_func.__module__}.{d.py_func.__qualname__}", time.perf_counter(), 0.0])

    def on_end(self, e):
        name, t0, child = stack.pop()
        dt = time.perf_counter() - t0
        if stack:
            stack[-1][2] += dt
        rows.append({"name": name, "inclusive": dt, "exclusive": dt - child})

ev.register("numba:compile", Rec())
sys.argv = ["ffsm", *json.loads(os.environ["FFSM_BENCH_ARGV"])]
from ffsm.cli import main
try:
    main()
except SystemExit as exc:
    code = exc.code
else:
    code = 0
with open(os.environ["FFSM_BENCH_EVENTS"], "w") as f:
    json.dump({"code": code, "compiled": rows}, f)
sys.stdout.flush()
os._exit(code if isinstance(code, int) else 1)
"""


def _children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def fresh(label: str, code: str, cache: str, argv: list[str] | None = None) -> dict:
    """One fresh ``python -c code`` with ``FFSM_CACHE_DIR=cache``: wall and CPU time, load, compile events."""
    env = dict(os.environ, FFSM_CACHE_DIR=cache, NUMBA_CACHE_DIR=cache)
    events = None
    if argv is not None:
        fd, events = tempfile.mkstemp(prefix="ffsm-bench-events-", suffix=".json")
        os.close(fd)
        env.update(FFSM_BENCH_ARGV=json.dumps(argv), FFSM_BENCH_EVENTS=events)
    load0, cpu0, t0 = os.getloadavg()[0], _children_cpu(), time.perf_counter()
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=str(ROOT))
    wall, cpu = time.perf_counter() - t0, _children_cpu() - cpu0
    row = {"label": label, "wall": wall, "cpu": cpu, "load_before": load0, "load_after": os.getloadavg()[0],
           "argv": argv, "compiled": []}
    if events is not None:
        try:
            data = json.loads(Path(events).read_text() or "{}")
        finally:
            Path(events).unlink(missing_ok=True)
        row["exit_code"] = data.get("code")
        row["compiled"] = data.get("compiled", [])
    if res.returncode not in (0, 1) or (events is not None and "exit_code" not in row):
        raise RuntimeError(f"{label} failed ({res.returncode}):\n{res.stderr[-3000:]}")
    row["n_compiled"] = len(row["compiled"])
    row["compile_total"] = sum(c["exclusive"] for c in row["compiled"])
    print(f"{label}: {wall:.1f} s wall, {cpu:.1f} s CPU, {row['n_compiled']} functions compiled "
          f"(load {load0:.1f})", file=sys.stderr, flush=True)
    return row


def measure(reproduce: bool = True) -> dict:
    rows = []
    with tempfile.TemporaryDirectory(prefix="ffsm-bench-cold-") as tmp:
        tmp = Path(tmp)
        rows.append(fresh("import ffsm", "import ffsm", str(tmp / "cache-import")))
        run = ["run", str(SCENARIO), "-c", "PPASTDO", "-o", str(tmp / "run")]
        cache = str(tmp / "cache-run")
        rows.append(fresh("first `ffsm run` P2, PPASTDO (empty cache)", _CLI, cache, run + ["--no-figures"]))
        rows.append(fresh("warm `ffsm run` P2, PPASTDO", _CLI, cache, run + ["--no-figures"]))
        rows.append(fresh("warm `ffsm run` P2, PPASTDO, with figures", _CLI, cache, run))
        if reproduce:
            rows.append(fresh("first `ffsm reproduce --no-animation` (empty cache)", _CLI, str(tmp / "cache-study"),
                              ["reproduce", "--no-animation", "-o", str(tmp / "study")]))
    return {"machine": machine_info(), "rows": rows,
            "targets": {"first_run": TARGET_FIRST_RUN, "first_reproduce": TARGET_FIRST_REPRODUCE,
                        "warm_run": TARGET_WARM_RUN}}


def _target(label: str) -> str:
    if label.startswith("first `ffsm run`"):
        return f"≤ {TARGET_FIRST_RUN:g} s"
    if label.startswith("first `ffsm reproduce"):
        return f"≤ {TARGET_FIRST_REPRODUCE:g} s"
    if label == "warm `ffsm run` P2, PPASTDO":
        return f"≤ {TARGET_WARM_RUN:g} s"
    return ""


def markdown(res: dict, top: int = 8) -> str:
    mi = res["machine"]
    out = [f"Fresh processes on {mi['cpu']}, {mi['cores']} cores; commit `{mi['git_commit']}`"
           f"{' (uncommitted changes under src/)' if mi.get('src_modified') else ''}, measured {mi['measured_at']}.",
           "", "| start | wall (s) | CPU (s) | target (wall) | kernels compiled | their compile time (s) "
           "| load (1 min) |",
           "|---|---:|---:|---|---:|---:|---:|"]
    for r in res["rows"]:
        comp = f"{r['n_compiled']}" if r["argv"] is not None else ""
        ct = f"{r['compile_total']:.1f}" if r["argv"] is not None else ""
        out.append(f"| {r['label']} | {r['wall']:.1f} | {r['cpu']:.1f} | {_target(r['label'])} | {comp} | {ct} | "
                   f"{r['load_before']:.1f} |")
    out.append("")
    if HISTORY:
        fmt = lambda w, c: "" if w is None else f"{w:.0f} / {c:.0f}"  # noqa: E731
        out += ["History (wall / CPU s; earlier rows of this table):", "",
                "| state | first `ffsm run` | first `ffsm reproduce` | warm `ffsm run` | load |",
                "|---|---:|---:|---:|---:|"]
        for state, rw, rc, pw, pc, ww, wc, ld in HISTORY:
            out.append(f"| {state} | {fmt(rw, rc)} | {fmt(pw, pc)} | {ww:.1f} / {wc:.1f} | {ld:.1f} |")
        out.append("")
    first = next((r for r in res["rows"] if r["label"].startswith("first `ffsm run`")), None)
    if first and first["compiled"]:
        out += [f"Where the first run's compile time goes ({first['n_compiled']} functions; the {top} longest by "
                "exclusive time — its own typing, lowering and LLVM passes, a caller's including the callees it "
                "inlines):", "", "| function | exclusive (s) | inclusive (s) |", "|---|---:|---:|"]
        for c in sorted(first["compiled"], key=lambda c: -c["exclusive"])[:top]:
            out.append(f"| `{c['name']}` | {c['exclusive']:.1f} | {c['inclusive']:.1f} |")
        out.append("")
    return "\n".join(out)


def sentence(res: dict) -> str:
    """The README's words for ``res``: each time said of the command its row runs, with the machine's load."""
    rows = {r["label"]: r for r in res["rows"]}
    first = rows["first `ffsm run` P2, PPASTDO (empty cache)"]
    warm = rows["warm `ffsm run` P2, PPASTDO"]
    study = rows.get("first `ffsm reproduce --no-animation` (empty cache)")
    loads = [x for r in res["rows"] for x in (r["load_before"], r["load_after"])]
    mi, before = res["machine"], HISTORY[0]
    said = (f"with an empty kernel cache the first `ffsm run` of one controller on P2 took {first['wall']:.0f} s "
            f"({first['cpu']:.0f} s of CPU, the loop compiling in a second process meanwhile), down from "
            f"{before[1]:.0f} s ({before[2]:.0f} s of CPU) before issue 23's work, ")
    if study is not None:
        said += (f"the first `ffsm reproduce --no-animation` with an empty cache {study['wall']:.0f} s (the study "
                 "without its GIF; the set-up's `ffsm reproduce --out study` also writes the GIF, which this does "
                 "not time), ")
    return said + (f"and a warm `ffsm run` of it {warm['wall']:.1f} s, on this project's {mi['cores']}-core machine "
                   f"with a 1-minute load average of {min(loads):.1f}–{max(loads):.1f} (at {mi['git_commit']}, "
                   "`python3 benchmarks/bench_cold_start.py --write`)")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--no-reproduce", action="store_true", help="skip the first `ffsm reproduce` (about 2 min)")
    ap.add_argument("--json", help="save the raw numbers here")
    ap.add_argument("--md", help="save the Markdown here")
    ap.add_argument("--write", action="store_true",
                    help=f"keep the numbers in {RESULT.relative_to(ROOT)} and put the sentence into README.md")
    args = ap.parse_args(argv)
    res = measure(reproduce=not args.no_reproduce)
    report(res, markdown(res), str(RESULT) if args.write and not args.json else args.json, args.md)
    if args.write:
        write_block(README, "cold-start", sentence(res), inline=True)


if __name__ == "__main__":
    main()
