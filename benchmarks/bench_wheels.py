"""The compiled loop with reaction wheels (THEORY §12c) and thrusters (§12d) on the base against the loop without them.

    python benchmarks/bench_wheels.py [--rounds N] [--runs N] [--write] [--json PATH] [--md PATH]

P2 nominal, PP-ASTDO (default gains), T_s = 1 ms, 20 s, one substep. Rows, each the compiled loop's time per sample
(``loop_clock``: the ``run_chunk`` calls only), median over the runs of every round, the three loops interleaved run
by run (so that the machine's load drifts over all alike), in one process after a warm-up run of each: no wheel;
one wheel about z, free (free-floating); the same wheel holding the base (controlled-floating, k_p = 2700 N m/rad,
k_d = 190 N m s/rad); free flying, that wheel and thrusters (20 N, 5 N m) holding the base's position
(k_P = 190 N/m, k_D = 130 N s/m) and unloading the wheel from 80 % of its 600 rad/s. Issue 37's target: a loop with
base actuators costs at most :data:`TARGET` times the loop without them. ``--write`` puts the table between the
markers of docs/wheels.md; ``--json`` saves the raw numbers (benchmarks/run_all.py runs it so, in a fresh process, and
renders its section of docs/benchmarks.md from them).
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))
from _common import loop_clock, machine_info, p2_nominal, report  # noqa: E402

sys.path.insert(0, str(ROOT / "tools"))
from blocks import write_block  # noqa: E402  (tools/blocks.py: the generated blocks of README and docs)

#: issue 37: a scenario with base actuators costs at most this many times the loop without them
TARGET = 1.3


def measure(rounds: int, runs: int) -> dict:
    import ffsm

    machine = machine_info()  # at the start: its load is the one the runs met
    model, ctrl, traj, th0 = p2_nominal()
    wheel = ffsm.ReactionWheels([[0.0, 0.0, 1.0]], 0.05, speed_max=600.0)
    fly = ffsm.BaseControl("free-flying", kp=2700.0, kd=190.0, kp_position=190.0, kd_position=130.0, unload_at=0.8,
                           unload_gain=0.5)
    cases = {"none": {}, "free": {"wheels": wheel},
             "held": {"wheels": wheel, "base_control": ffsm.BaseControl("controlled-floating", kp=2700.0, kd=190.0)},
             "flying": {"wheels": wheel, "base_control": fly,
                        "thrusters": ffsm.Thrusters(force_max=20.0, torque_max=5.0)}}
    per = {k: [] for k in cases}
    status = {}
    for i in range(rounds * runs + 1):
        for name, kw in cases.items():
            with loop_clock() as acc:
                ds = ffsm.simulate(model, ctrl, traj, horizon=20.0, Ts=1e-3, substeps=1, theta0=th0, **kw)
            status[name] = ds.attrs["status"]
            if i:  # the first of each warms up
                per[name].append(acc["cpu"] / acc["samples"])
    return {"machine": machine, "cpu_per_sample": {k: statistics.median(v) for k, v in per.items()},
            "status": status, "rounds": rounds, "runs": runs,
            "ratios": {k: [a / b for a, b in zip(per[k], per["none"], strict=True)]
                       for k in ("free", "held", "flying")}}


def markdown(res: dict) -> str:
    c = res["cpu_per_sample"]
    us = lambda x: f"{x * 1e6:.2f} µs"  # noqa: E731
    lines = [f"P2 nominal, PP-ASTDO (default gains), T_s = 1 ms, 20 s, 1 substep; the compiled loop's CPU time per "
             f"sample, median of {res['rounds'] * res['runs']} runs, the four loops interleaved "
             "(`python3 benchmarks/bench_wheels.py --write`):", "",
             "| loop | per sample | against no wheel |", "|---|---:|---:|",
             f"| no wheel | {us(c['none'])} | |",
             f"| one wheel, free floating | {us(c['free'])} | {c['free'] / c['none']:.2f}× |",
             f"| one wheel holding the base (controlled floating) | {us(c['held'])} | {c['held'] / c['none']:.2f}× |",
             f"| the wheel and thrusters holding the base's pose (free flying) | {us(c['flying'])} | "
             f"{c['flying'] / c['none']:.2f}× |",
             "", f"Statuses: {res['status']}; ratio held/none run by run: "
             f"{', '.join(f'{x:.2f}' for x in res['ratios']['held'])}; flying/none: "
             f"{', '.join(f'{x:.2f}' for x in res['ratios']['flying'])}."]
    over = [k for k in ("free", "held", "flying") if c[k] / c["none"] > TARGET]
    lines += ["", f"Target (issue 37): at most {TARGET:g}× the loop without them: "
              + (f"not met by {', '.join(over)}." if over else "met by every row.")]
    mi = res.get("machine")
    if mi:  # where and when (the JSON of benchmarks/run_all.py has it)
        load = mi.get("loadavg_1min")
        lines += ["", f"Measured {mi['measured_at']} at commit `{mi['git_commit']}`"
                  f"{' with uncommitted changes under src/' if mi['src_modified'] else ''}"
                  f"{'' if load is None else f', 1-minute load {load:.1f} when it started'}, on {mi['cpu']}."]
    return "\n".join(lines) + "\n"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--write", action="store_true", help="put the table between the markers of docs/wheels.md")
    ap.add_argument("--json", help="save the raw numbers (benchmarks/run_all.py renders docs/benchmarks.md from them)")
    ap.add_argument("--md", help="also write the Markdown to this file")
    a = ap.parse_args()
    res = measure(a.rounds, a.runs)
    md = markdown(res)
    report(res, md, a.json, a.md)
    if a.write:
        write_block(ROOT / "docs/wheels.md", "wheel-bench", md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
