"""Monte Carlo sweep throughput: ``ffsm sweep`` of P2 (scenarios/p2_sweep.toml) with PP-ASTDO.

    python benchmarks/bench_sweep.py [--samples 1000] [--speedup-samples 100] [--horizon H] [--json PATH]

1. The full sweep: ``--samples`` samples × PP-ASTDO, 20 s horizon, on every core (the default
   local pool), from a fresh process as a user runs it (``ffsm sweep``), timed end to end —
   start-up, the runs, the consolidated table, summary and figures.
2. The speed-up from 1 to 2 workers: ``--speedup-samples`` samples run with ``--workers 1`` and
   ``--workers 2``, interleaved (1, 2, 1, 2) so that a drifting machine load biases neither.

Not a test: nothing here asserts a speed. The load average (1 min) is recorded before and
after each measurement: on a shared machine the numbers are only as good as the idle cores.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
SCENARIO = ROOT / "scenarios" / "p2_sweep.toml"
FFSM = shutil.which("ffsm", path=os.path.dirname(sys.executable)) or shutil.which("ffsm")


def loadavg() -> float | None:
    return os.getloadavg()[0] if hasattr(os, "getloadavg") else None


def children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def sweep(out: Path, samples: int, workers: int | None, horizon: float | None, figures: bool = True) -> dict:
    """One ``ffsm sweep`` in a fresh process: wall time, CPU time of it and its workers, load average."""
    cmd = [FFSM, "sweep", str(SCENARIO), "-n", str(samples), "-o", str(out), "-c", "PPASTDO", "--no-progress"]
    if workers is not None:
        cmd += ["--workers", str(workers)]
    if horizon is not None:
        cmd += ["--horizon", str(horizon)]
    if not figures:
        cmd += ["--no-figures"]
    load0, cpu0, t0 = loadavg(), children_cpu(), time.perf_counter()
    res = subprocess.run(cmd, capture_output=True, text=True, cwd=str(ROOT))
    wall = time.perf_counter() - t0
    if res.returncode not in (0, 1):
        raise RuntimeError(f"ffsm sweep failed ({res.returncode}):\n{res.stderr[-3000:]}")
    import pandas as pd

    table = pd.read_parquet(out / "sweep.parquet")
    # steady throughput: samples stored per second between the first and the last part-file
    stamps = sorted(p.stat().st_mtime for p in (out / "rows").glob("s*.parquet"))
    rate = (len(stamps) - 1) / (stamps[-1] - stamps[0]) if len(stamps) > 1 and stamps[-1] > stamps[0] else None
    return {"samples": samples, "workers": workers, "wall_s": wall, "cpu_s": children_cpu() - cpu0,
            "samples_per_s": rate, "loadavg_before": load0, "loadavg_after": loadavg(), "rows": len(table),
            "kept": int((table["status"] == "ok").sum()), "stdout": res.stdout.strip().splitlines()}


def warm(horizon: float | None) -> None:
    """Compile (or load) the kernels once, so that no measurement pays numba's compile."""
    with tempfile.TemporaryDirectory(prefix="ffsm-bench-sweep-") as d:
        sweep(Path(d) / "warm", 2, 1, horizon if horizon is not None else 0.05, figures=False)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=1000)
    ap.add_argument("--speedup-samples", type=int, default=100)
    ap.add_argument("--horizon", type=float, default=None, help="override the 20 s horizon")
    ap.add_argument("--repeat", type=int, default=2, help="interleaved 1-/2-worker pairs")
    ap.add_argument("--skip-full", action="store_true", help="only the speed-up")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    assert FFSM, "the ffsm program is not installed beside this Python"
    from ffsm.sweep.execute import default_workers

    info = {"cores": os.cpu_count(), "usable_cores": default_workers(), "scenario": str(SCENARIO.relative_to(ROOT)),
            "controller": "PPASTDO", "horizon": args.horizon or 20.0}
    warm(args.horizon)
    out: dict = {"machine": info}
    with tempfile.TemporaryDirectory(prefix="ffsm-bench-sweep-") as d:
        d = Path(d)
        if not args.skip_full:
            full = sweep(d / "full", args.samples, None, args.horizon)
            full["per_sample_cpu_s"] = full["cpu_s"] / args.samples
            out["full"] = full
            print(f"full sweep: {args.samples} samples in {full['wall_s']:.1f} s wall, {full['cpu_s']:.1f} s CPU "
                  f"({full['per_sample_cpu_s']:.3f} s/sample), load {full['loadavg_before']:.2f} → "
                  f"{full['loadavg_after']:.2f}; kept {full['kept']}/{full['rows']}", flush=True)
        pairs = []
        for r in range(args.repeat):
            one = sweep(d / f"w1_{r}", args.speedup_samples, 1, args.horizon, figures=False)
            two = sweep(d / f"w2_{r}", args.speedup_samples, 2, args.horizon, figures=False)
            pair = {"one": one, "two": two, "speedup_wall": one["wall_s"] / two["wall_s"],
                    "speedup_throughput": two["samples_per_s"] / one["samples_per_s"]}
            pairs.append(pair)
            print(f"speed-up pair {r}: 1 worker {one['wall_s']:.1f} s, {one['samples_per_s']:.2f} samples/s "
                  f"(load {one['loadavg_before']:.2f}); 2 workers {two['wall_s']:.1f} s, "
                  f"{two['samples_per_s']:.2f} samples/s (load {two['loadavg_before']:.2f}): "
                  f"{pair['speedup_wall']:.2f}× end to end, {pair['speedup_throughput']:.2f}× throughput",
                  flush=True)
        out["speedup"] = {"samples": args.speedup_samples, "pairs": pairs}
        for key in ("speedup_wall", "speedup_throughput"):
            vals = sorted(p[key] for p in pairs)
            out["speedup"][key] = {"best": vals[-1], "median": vals[len(vals) // 2]}
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(out, indent=1))
    return out


if __name__ == "__main__":
    main()
