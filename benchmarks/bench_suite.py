"""The README's test command on a clean clone, timed: the number the README states for the suite.

    python3 benchmarks/bench_suite.py [--rev REV] [--write]

Clones REV (default HEAD) of this repository into a temporary folder, makes a fresh virtual environment and an
empty kernel cache there, and runs ``.ci/run`` — the browser check, then exactly the README's test command
(install, lint, tests), as CI does. Records the wall time of the whole command, pytest's own time and its counts,
the load average before and after (the machine may be shared: the sentence says how loaded it was), the commit and
the date, in ``benchmarks/results/suite.json``; ``--write`` puts the sentence between the README's
``suite-time`` markers. Not a test: nothing asserts a time. A failing suite is recorded and exits 1.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
RESULT = ROOT / "benchmarks" / "results" / "suite.json"
BEGIN, END = "<!-- suite-time:start -->", "<!-- suite-time:end -->"
sys.path.insert(0, str(ROOT / "tools"))
from blocks import write_block  # noqa: E402  (tools/blocks.py: the generated blocks of README and docs)

#: pytest's last line: "1861 passed, 3 skipped, 7 warnings in 2057.62s (0:34:17)"
SUMMARY = re.compile(r"=*\s*(?P<counts>(?:\d+ \w+(?:, )?)+) in (?P<seconds>[0-9.]+)s")


def pytest_summary(output: str) -> dict | None:
    """{counts: {word: n}, seconds} of pytest's last summary line in ``output``; None without one."""
    found = None
    for line in output.splitlines():
        m = SUMMARY.search(line)
        if m:
            found = m
    if found is None:
        return None
    counts = {w: int(n) for n, w in re.findall(r"(\d+) (\w+)", found.group("counts"))}
    return {"counts": counts, "seconds": float(found.group("seconds"))}


def measure(rev: str) -> dict:
    commit = subprocess.run(["git", "-C", str(ROOT), "rev-parse", rev], capture_output=True, text=True,
                            check=True).stdout.strip()
    with tempfile.TemporaryDirectory(prefix="ffsm-suite-") as tmp:
        clone, cache, venv = Path(tmp) / "ffsm", Path(tmp) / "cache", Path(tmp) / "venv"
        subprocess.run(["git", "clone", "-q", str(ROOT), str(clone)], check=True)
        subprocess.run(["git", "-C", str(clone), "checkout", "-q", commit], check=True)
        subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
        env = {**os.environ, "FFSM_CACHE_DIR": str(cache), "VIRTUAL_ENV": str(venv),
               "PATH": f"{venv / 'bin'}{os.pathsep}{os.environ.get('PATH', '')}"}
        env.pop("PYTHONPATH", None)
        load_before = os.getloadavg()[0]
        t0 = time.perf_counter()
        proc = subprocess.run(["bash", ".ci/run"], cwd=clone, env=env, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        load_after = os.getloadavg()[0]
    out = proc.stdout + proc.stderr
    return {"commit": commit[:10], "measured_at": time.strftime("%Y-%m-%d %H:%M", time.gmtime()),
            "returncode": proc.returncode, "wall_s": wall, "pytest": pytest_summary(out),
            "load_before": load_before, "load_after": load_after, "cores": os.cpu_count(),
            "tail": output_tail(proc.stdout) + output_tail(proc.stderr, 5)}


def output_tail(out: str, lines: int = 20) -> list[str]:
    """The last lines of the command's output that say something of the run: the installer's notices about the
    machine's package locations (``WARNING: …``) are left out."""
    return [ln for ln in out.splitlines() if not ln.startswith("WARNING:")][-lines:]


def sentence(res: dict) -> str:
    """The README's words for ``res``."""
    py = res["pytest"] or {"counts": {}, "seconds": float("nan")}
    counts = ", ".join(f"{n} {w}" for w, n in py["counts"].items() if w in ("passed", "skipped", "failed", "error",
                                                                             "errors"))
    return (f"{counts} in {res['wall_s'] / 60:.0f} minutes on this project's {res['cores']}-core machine from a clean "
            f"clone with a fresh virtual environment and an empty kernel cache, install included (pytest "
            f"{py['seconds']:.0f} s; load average {res['load_before']:.1f} before, {res['load_after']:.1f} after: "
            f"other work shared the cores; at {res['commit']}, `python3 benchmarks/bench_suite.py --write`)")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rev", default="HEAD", help="the commit to measure (default HEAD)")
    ap.add_argument("--write", action="store_true", help="put the sentence into README.md")
    args = ap.parse_args(argv)
    res = measure(args.rev)
    RESULT.parent.mkdir(parents=True, exist_ok=True)
    RESULT.write_text(json.dumps(res, indent=1) + "\n", encoding="utf-8")
    print(sentence(res))
    if res["returncode"] != 0:
        print("\n".join(res["tail"]), file=sys.stderr)
        return 1
    if args.write:
        write_block(README, "suite-time", sentence(res), inline=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
