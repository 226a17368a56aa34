"""``ffsm check`` with its verification runs on one core and on every core (issue 36).

    python benchmarks/bench_check_parallel.py [SCENARIO] [--json PATH] [--no-write]

Times ``ffsm check SCENARIO`` (default ``scenarios/ur5_satellite.toml``) in fresh processes, each with an empty
sized-gains cache (``FFSM_SIZED_DIR`` a new empty folder: every controller is sized and verified): once with
``FFSM_VERIFY_WORKERS=1`` (each verification round's runs one after the other) and once with every core this
process may use, then the two again in the other order (a shared machine's load moves: the median of each pair
is kept). Wall and CPU time (user + system of the child and its workers), the 1-minute load average at each
start. Unless ``--no-write``, the result replaces the block between ``<!-- check-parallel:start -->`` and
``<!-- check-parallel:end -->`` in docs/gains.md. Not a test: nothing here asserts a speed.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import ROOT, machine_info  # noqa: E402

DOC = ROOT / "docs" / "gains.md"


def _cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def one(scenario: Path, workers: int | None) -> dict:
    """One cold ``ffsm check``: its wall and CPU time, its exit code and last stdout line."""
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src"), "FFSM_SIZED_DIR": tempfile.mkdtemp(prefix="ffsm-bench-")}
    env.pop("FFSM_VERIFY_WORKERS", None)
    if workers is not None:
        env["FFSM_VERIFY_WORKERS"] = str(workers)
    load = os.getloadavg()[0]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "ffsm.cli", "check", str(scenario)], cwd=ROOT, env=env,
                          capture_output=True, text=True)
    wall = time.perf_counter() - t
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    last = (proc.stdout.strip().splitlines() or [""])[-1]
    print(f"  workers {workers or 'all'}: {wall:.1f} s wall, {cpu:.1f} s CPU, exit {proc.returncode} ({last})",
          file=sys.stderr)
    return {"workers": workers or _cores(), "wall_s": wall, "cpu_s": cpu, "load1": load, "exit": proc.returncode,
            "last_line": last}


def block(res: dict) -> str:
    seq, par = res["sequential"], res["parallel"]
    m = res["machine"]
    loads = ", ".join(f"{r['load1']:.1f}" for r in res["runs"])
    return (f"Measured by `python3 benchmarks/bench_check_parallel.py` at ffsm commit `{m.get('git_commit', '?')}` on "
            f"{m.get('cpu', 'this machine')}, {res['cores']} cores (1-minute load "
            f"{loads} at each start; a shared machine): "
            f"`ffsm check {res['scenario']}` with an empty sized-gains cache takes {seq['wall_s']:.0f} s with the "
            f"verification runs one after the other (`FFSM_VERIFY_WORKERS=1`) and {par['wall_s']:.0f} s on "
            f"{res['cores']} cores: **{seq['wall_s'] / par['wall_s']:.2f}×** (median of {res['pairs']} runs each; "
            f"exit {par['exit']}, \"{par['last_line']}\")." + _busy(res) + "\n")


def _autogroup() -> str | None:
    try:
        return Path("/proc/sys/kernel/sched_autogroup_enabled").read_text().strip()
    except OSError:
        return None


def _busy(res: dict) -> str:
    """What a ratio measured on a busy machine says (the load at or above the cores at some start)."""
    if max(r["load1"] for r in res["runs"]) < res["cores"]:
        return ""
    group = (" and Linux schedules a session's processes as one group (`kernel.sched_autogroup_enabled` = 1 "
             "here), so more of them get no more of the machine" if res.get("autogroup") == "1" else "")
    return (f" The load was at or above the {res['cores']} cores: other sessions held the cores the workers would "
            f"use{group}; the ratio says the machine was busy, not what the workers gain on free cores.")


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scenario", nargs="?", default="scenarios/ur5_satellite.toml")
    ap.add_argument("--json", type=Path, default=ROOT / "benchmarks" / "results" / "check_parallel.json")
    ap.add_argument("--no-write", action="store_true", help="do not rewrite docs/gains.md's block")
    args = ap.parse_args(argv)
    scenario = Path(args.scenario)
    runs = []
    for order in ((1, None), (None, 1)):
        for w in order:
            runs.append(one(ROOT / scenario, w))

    def median(rows):
        rows = sorted(rows, key=lambda r: r["wall_s"])
        return rows[len(rows) // 2] if len(rows) % 2 else {**rows[0], "wall_s": 0.5 * (rows[0]["wall_s"]
                                                                                         + rows[1]["wall_s"]),
                                                            "cpu_s": 0.5 * (rows[0]["cpu_s"] + rows[1]["cpu_s"])}

    res = {"scenario": str(scenario), "cores": _cores(), "pairs": 2, "machine": machine_info(), "runs": runs,
           "autogroup": _autogroup(),
           "sequential": median([r for r in runs if r["workers"] == 1]),
           "parallel": median([r for r in runs if r["workers"] != 1])}
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(res, indent=1, default=str), encoding="utf-8")
    print(block(res), file=sys.stderr)
    if not args.no_write:
        text = DOC.read_text(encoding="utf-8")
        pattern = re.compile(r"(<!-- check-parallel:start -->\n).*?(<!-- check-parallel:end -->)", re.S)
        if not pattern.search(text):
            sys.exit(f"{DOC}: no <!-- check-parallel:start --> … <!-- check-parallel:end --> block")
        DOC.write_text(pattern.sub(lambda mm: mm.group(1) + block(res) + mm.group(2), text), encoding="utf-8")
    return res


if __name__ == "__main__":
    main()
