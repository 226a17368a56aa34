"""Run every benchmark and rewrite docs/benchmarks.md from the numbers of this run.

    python benchmarks/run_all.py [--quick] [--no-profile] [--json-dir DIR] [--out PATH]

Each benchmark runs in its own fresh process (bench_closed_loop.py,
bench_dynamics.py, profile_closed_loop.py, bench_cold_start.py, bench_plant_features.py,
bench_wheels.py) and saves its raw numbers as JSON in
``--json-dir`` (default benchmarks/results/); the Markdown is then rendered from
those files, so ``--render-only`` rebuilds the page from saved numbers.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import io
import json
import os
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))

import advice_calibration  # noqa: E402
import bench_closed_loop  # noqa: E402
import bench_cold_start  # noqa: E402
import bench_dynamics  # noqa: E402
import bench_plant_features  # noqa: E402
import bench_wheels  # noqa: E402
import profile_closed_loop  # noqa: E402

RUNS = [
    # (name, script, args, extra args for --quick)
    ("closed_loop", "bench_closed_loop.py", [], ["--naive-horizon", "2", "--runs", "3"]),
    ("dynamics", "bench_dynamics.py", [], ["--quick"]),
    ("profile", "profile_closed_loop.py", [], []),
    ("profile_arm7", "profile_closed_loop.py", ["--case", "arm7"], []),
    ("cold_start", "bench_cold_start.py", [], ["--no-reproduce"]),
    ("plant_features", "bench_plant_features.py", [], ["--rounds", "1", "--runs", "1"]),
    ("wheels", "bench_wheels.py", [], ["--runs", "2"]),
]
PROFILES = ("profile", "profile_arm7")


def snapshot(rev: str) -> tuple[dict, str]:
    """Environment for measuring a clean copy of src/ and tests/ at ``rev`` (read-only for git).

    The copy lives in the temporary directory under the commit's hash and is reused, so
    its numba cache survives between runs.
    """
    sha = subprocess.run(["git", "rev-parse", rev], capture_output=True, text=True, check=True,
                         cwd=str(ROOT)).stdout.strip()
    dest = Path(tempfile.gettempdir()) / f"ffsm-bench-src-{sha[:12]}"
    if not (dest / "src" / "ffsm" / "__init__.py").exists():
        tar = subprocess.run(["git", "archive", "--format=tar", sha, "src", "tests"], capture_output=True,
                             check=True, cwd=str(ROOT)).stdout
        with tarfile.open(fileobj=io.BytesIO(tar)) as tf:
            tf.extractall(dest, filter="data")
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(dest / "src")] + [p for p in [env.get("PYTHONPATH")] if p])
    env["FFSM_BENCH_ROOT"] = str(dest)
    env["FFSM_BENCH_REV"] = sha
    return env, sha


def run(json_dir: Path, quick: bool, profile: bool, naive_horizon: float | None, rev: str | None = None) -> None:
    json_dir.mkdir(parents=True, exist_ok=True)
    env = None
    if rev:
        env, sha = snapshot(rev)
        print(f"measuring a snapshot of {rev} ({sha[:12]}) in {env['FFSM_BENCH_ROOT']}", file=sys.stderr)
    for name, script, base_args, quick_args in RUNS:
        if name in PROFILES and not profile:
            (json_dir / f"{name}.json").unlink(missing_ok=True)  # no stale profile on the page
            continue
        cmd = [sys.executable, str(HERE / script), *base_args, "--json", str(json_dir / f"{name}.json")]
        if quick:
            cmd += quick_args
        if name == "closed_loop" and naive_horizon is not None:
            cmd += ["--naive-horizon", str(naive_horizon)]
        print(f"$ {' '.join(cmd[1:])}", file=sys.stderr, flush=True)
        subprocess.run(cmd, check=True, cwd=str(ROOT), stdout=subprocess.DEVNULL, env=env)


def _notes(name: str) -> str:
    """benchmarks/notes/NAME.md verbatim: what was measured once, at the commits it names, to decide a route (not
    re-measured by this script; edited there, never on the rendered page)."""
    return (HERE / "notes" / f"{name}.md").read_text(encoding="utf-8").rstrip("\n") + "\n"


def render(json_dir: Path) -> str:
    load = lambda name: json.loads((json_dir / f"{name}.json").read_text())
    cl, dy = load("closed_loop"), load("dynamics")
    prs = [load(name) for name in PROFILES if (json_dir / f"{name}.json").exists()]
    mi = cl["machine"]
    date = mi.get("measured_at")  # older JSON: the file's time (which a checkout resets)
    if date is None:
        mtime = (json_dir / "closed_loop.json").stat().st_mtime
        date = _dt.datetime.fromtimestamp(mtime).strftime("%Y-%m-%d %H:%M")
    dirty = " with uncommitted changes under src/" if mi["src_modified"] else ""
    if mi.get("snapshot"):
        dirty = " (a clean snapshot of the commit, `run_all.py --snapshot`)"
    if "sources_sha256" in mi:
        src = f"commit `{mi['git_commit']}`{dirty}, sources (src/ffsm/**.py) sha256 `{mi['sources_sha256']}…`"
    else:  # JSON from before the whole-source hash
        src = f"commit `{mi['git_commit']}`{dirty}, `algorithms/kernels.py` sha256 `{mi['kernels_sha256']}…`"
    loads = ", ".join(f"{x['machine'].get('loadavg_1min', float('nan')):.1f}" for x in (cl, dy, *prs))
    rows = {(r["case"], r["substeps"]): r for r in cl["rows"]}
    head = []
    if ("P2", 1) in rows:
        f, speed = rows["P2", 1]["ffsm"], rows["P2", 1]["speedup"]
        head.append(f"one 20 s P2 closed-loop run takes **{f['wall_median']:.2f} s** with `ffsm.simulate` (median "
                    f"wall time; best {f['wall_best']:.2f} s; CPU time {f['cpu_median']:.2f} s; target ≤ "
                    f"{bench_closed_loop.TARGET_WALL} s wall) and is **{speed:.1f}×** faster than the plain Python + "
                    f"Pinocchio loop (target ≥ {bench_closed_loop.TARGET_SPEEDUP:g}×)")
    if ("P2", 10) in rows:
        head.append(f"at 10 RKMK4 substeps per sample it is **{rows['P2', 10]['speedup']:.1f}×** faster (target ≥ "
                    f"{bench_closed_loop.TARGET_SPEEDUP:g}×)")
    if ("arm7", 1) in rows:
        r = rows["arm7", 1]
        head.append(f"a sample of the 7-joint arm on a satellite (full pose) costs **"
                    f"{r['ffsm']['loop_cpu_median'] / r['samples'] * 1e6:.1f} µs** in the compiled loop (CPU time; "
                    f"target ≤ {bench_closed_loop.TARGET_ARM7_US:g} µs), **{r['speedup']:.1f}×** faster than the "
                    "Python + Pinocchio loop")
    parts = [
        "# Benchmarks",
        "",
        "<!-- generated by benchmarks/run_all.py; rerun it rather than editing this page -->",
        "",
        f"Measured {date} on {mi['cpu']}, {mi['cores']} cores; Python {mi['python']}, numpy {mi['numpy']}, "
        f"numba {mi['numba']}, Pinocchio {mi['pinocchio']}; ffsm {src}. 1-minute load average when each "
        f"benchmark started: {loads} (a shared machine: absolute times are noisy, ratios less so).",
        "",
        "Headline: " + "; ".join(head) + ".",
        "",
        "## How to rerun",
        "",
        "```sh",
        "python benchmarks/bench_dynamics.py        # algorithms vs Pinocchio        [--json PATH]",
        "python benchmarks/bench_closed_loop.py     # closed loops vs naive loops    [--json PATH]",
        "python benchmarks/profile_closed_loop.py   # where a simulate() run spends its time",
        "python benchmarks/bench_cold_start.py      # first run with an empty kernel cache, warm start",
        "python benchmarks/bench_plant_features.py  # the loop with and without the plant features [--main SRC]",
        "python benchmarks/bench_wheels.py          # the loop with the base's wheels and thrusters and without",
        "python benchmarks/run_all.py               # all of these, then rewrites this page",
        "python benchmarks/advice_calibration.py    # auto gains: a refusal's T_s against the true limit "
        "(≈ 10 min; not run by run_all.py) [--json benchmarks/results/advice_calibration.json]",
        "```",
        "",
        "Use the interpreter ffsm is installed in, with its test extra (`pip install -e '.[test]'`: "
        "Pinocchio). `run_all.py --snapshot HEAD` measures "
        "a clean copy of a commit rather than the working tree; `--quick` is a rougher, faster pass; "
        "`--render-only` rebuilds the page from the JSON in benchmarks/results/.",
        "",
        "## Closed loop: P2 and a 7-joint arm, PP-ASTDO, against Python + Pinocchio",
        "",
        bench_closed_loop.markdown(cl),
        "## Rigid-body algorithms against Pinocchio",
        "",
        bench_dynamics.markdown(dy),
    ]
    if prs:
        parts += ["## Where a `simulate` run spends its time", ""]
        for p in prs:
            parts += [profile_closed_loop.markdown(p)]
    if (json_dir / "cold_start.json").exists():
        parts += ["## Cold start: the first result with an empty kernel cache", "",
                  bench_cold_start.markdown(load("cold_start")), "", _notes("cold_start")]
    if (json_dir / "plant_features.json").exists():
        parts += ["## The loop with the plant's features and without them", "",
                  "THEORY §12b: flexible joints, friction, latency and actuators in the true plant. None declared, the "
                  "loop is compiled without a trace of them (bit-identical results, tests/test_plant_features.py); "
                  "this table says what they cost when declared, and that their absence costs nothing against the "
                  "tree named in its second row (within this shared machine's spread: in the sessions of issue 24 "
                  "the featureless ratio moved between 0.86 and 1.10 from round to round, its medians between 0.99 "
                  "and 1.08).", "",
                  bench_plant_features.markdown(load("plant_features")), ""]
    if (json_dir / "wheels.json").exists():
        parts += ["## The loop with the base's reaction wheels and thrusters and without them", "",
                  "THEORY §12c, §12d (docs/wheels.md): a scenario without base actuators runs the loop compiled "
                  "without a trace of them (the same results bit for bit, tests/test_reaction_wheels.py and "
                  f"tests/test_thrusters.py); issue 37's target is that one with them cost at most "
                  f"{bench_wheels.TARGET:g}× that loop.", "",
                  bench_wheels.markdown(load("wheels")), ""]
    if (json_dir / "advice_calibration.json").exists():
        parts += ["## Auto gains: how close a refusal's T_s is to the true limit", "",
                  "Not a speed benchmark (THEORY §10c step 5, issue 20 item 5); what the columns mean and what "
                  "follows from them: docs/gains.md, \"How close a refusal's T_s is to the true limit\". "
                  "`run_all.py` does not run it; `--render-only` takes its saved JSON.", "",
                  advice_calibration.render(load("advice_calibration")), ""]
    parts += [_notes("cold_start_routes"), ""]
    parts += [
        "## Routes measured for the loop's speed",
        "",
        "Where the per-sample time went (issue 13: a 7-joint sample was 23 µs, P2 at 10 substeps 18× the "
        "naive loop), each route measured before it was kept; the numbers are those of the run that decided, "
        "on this machine, not of this page's run:",
        "",
        "- Joint-type paths (a revolute or prismatic S has three nonzero entries; an axis along a "
        "coordinate axis is a plane rotation) in kinematics, ABA, CRBA and the velocity products; the ABA's "
        "inertias and biases in one backward pass. Kept; equal to the general forms to 1e-12 "
        "(tests/test_specialised_paths.py).",
        "- The controller's tool dynamics from CRBA, RNEA with ν̇ = 0, the frame Jacobian and one "
        "Cholesky factorization of H, instead of n + 1 ABA passes; chol(M*) read off H's factor (THEORY "
        "§5–6). Kept.",
        "- The conditioning test by one Cholesky factorization of the shifted Gram matrix, the Jacobi "
        "eigenvalues only when it cannot decide (THEORY §6). Kept.",
        "- The task torque and the self-motion term from one solve of that Gram matrix (THEORY §6): "
        "7-joint sample 10.0 → 9.5 µs. Kept.",
        "- The base's 6×6 system in the ABA by 3×3 block elimination instead of L D Lᵀ (THEORY §5): "
        "50 → 29 ns per solve, about 0.8 µs per P2 sample at 10 substeps (40 ABA passes). Kept.",
        "- `aba_ws` compiled once rather than inlined by numba into each caller: the same speed, and a "
        "first `simulate` compiles in 68 s instead of 121 s. Kept.",
        "- The first RKMK4 stage's kinematics shared with the plant's outputs; without gravity the stages "
        "skip the base pose; an absent disturbance is one row of zeros. Kept.",
        "- Floating-point contraction (fused multiply–add) in every kernel: 7-joint sample 10.0 → 9.4 µs, "
        "P2 at 10 substeps 20.6 → 18.8 µs. Not kept: LLVM contracts each compiled specialisation "
        "differently, so a kernel and its workspace form no longer agree bit for bit (8 tests), and results "
        "would differ between processors with and without FMA.",
        "",
        "## Method",
        "",
        "- Per-call times: `timeit`, warm-up calls first, then several repeats of a fixed number of calls; "
        "the median per-call time over the repeats is shown (the JSON also has the best). ffsm and Pinocchio "
        "repeats are interleaved so that load drift on the machine affects both alike. The closed-loop runs "
        "report wall time (what the targets are about) and the process's CPU time, which other processes on "
        "a busy machine inflate less.",
        "- Both libraries are called from Python with inputs prepared beforehand in each one's layout "
        "(Pinocchio's continuous joints take (cos θ, sin θ)); each pair is checked to agree before it is "
        "timed. ffsm's times include its thin Python layer, numba's dispatch and the entry points' checks of "
        "sizes and finiteness.",
        "- The Pinocchio generalized Jacobian is what a user writes: `pin.crba`, "
        "`pin.computeFrameJacobian(..., LOCAL)` and `np.linalg.solve` for J_m − J_b H_bb⁻¹ H_bm.",
        "- First-call costs run in fresh `python -c` processes with `NUMBA_CACHE_DIR` pointing at a new "
        "temporary directory: the first process compiles everything, the second loads it from that cache.",
        "- The naive closed loop is `naive_closed_loop` in benchmarks/bench_closed_loop.py: one Python "
        "function per sample (SE(3) error, funnel transform, s, F̂, Ĝ, the implicit observer, the conditioning "
        "test on J_k, τ by the (least-acceleration) pseudo-inverse and the self-motion term) on Pinocchio's "
        "`crba`, `aba`, `computeFrameJacobian`, `getFrameVelocity`/`getFrameAcceleration`, then RK4 substeps "
        "with `pin.aba` and `pin.integrate`. Its settings are read from the ffsm controller it is compared with.",
        "",
    ]
    return "\n".join(parts)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repeats; naive loop timed on 2 s and scaled")
    ap.add_argument("--no-profile", action="store_true", help="skip profile_closed_loop.py")
    ap.add_argument("--naive-horizon", type=float, help="horizon of the timed naive run (default 20 s)")
    ap.add_argument("--json-dir", type=Path, default=HERE / "results")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "benchmarks.md")
    ap.add_argument("--render-only", action="store_true", help="rebuild the page from the saved JSON")
    ap.add_argument("--snapshot", metavar="REV", help="measure a clean copy of src/ at a commit (e.g. HEAD) "
                    "instead of the working tree, which someone may be editing")
    args = ap.parse_args(argv)
    if not args.render_only:
        run(args.json_dir, args.quick, not args.no_profile, args.naive_horizon, args.snapshot)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(render(args.json_dir))
    print(f"wrote {args.out}", file=sys.stderr)


if __name__ == "__main__":
    main()
