"""Where one P2 ``ffsm.simulate`` run spends its time (a quick profile, not a benchmark of record).

    python benchmarks/profile_closed_loop.py [--json PATH] [--md PATH]

Two views:

1. Python level (cProfile of one 20 s run): the compiled loop ``run_chunk`` against
   the Python work around it (trajectory sampling, disturbance tables, the Dataset).
2. Inside the compiled loop: each kernel a sample calls, timed *in compiled code*
   (a numba loop calling it N times, so that no Python dispatch is counted), times
   the number of calls per sample, against the loop's measured time per sample.

Kernels are looked up by their current names and signatures; one that has been
renamed or changed by an optimization is reported as n/a rather than failing.
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine_info, p2_nominal, save_json  # noqa: E402

HORIZON = 20.0
TS = 1e-3


def _repeat_kernel():
    from numba import njit

    @njit
    def rep(f, N, args):
        for _ in range(N):
            f(*args)

    return rep


def _time_in_compiled(rep, f, args, target: float = 0.05, repeat: int = 5) -> float:
    """Median seconds per call of the compiled ``f(*args)`` called from compiled code."""
    rep(f, 2, args)  # compile this specialization
    n = 16
    while True:
        t = time.perf_counter()
        rep(f, n, args)
        dt = time.perf_counter() - t
        if dt > target / 4 or n > 1 << 22:
            break
        n *= 4
    n = max(1, int(n * target / max(dt, 1e-9)))
    per = []
    for _ in range(repeat):
        t = time.perf_counter()
        rep(f, n, args)
        per.append((time.perf_counter() - t) / n)
    return float(np.median(per))


def python_profile(model, ctrl, traj, th0) -> list[dict]:
    import ffsm

    pr = cProfile.Profile()
    pr.enable()
    ffsm.simulate(model, ctrl, traj, horizon=HORIZON, Ts=TS, theta0=th0)
    pr.disable()
    st = pstats.Stats(pr)
    total = max(v[3] for v in st.stats.values())
    rows = []
    for (file, _line, func), (_cc, nc, tt, ct, _callers) in st.stats.items():
        if "ffsm" not in file:
            continue
        rows.append({"function": f"{Path(file).parent.name}/{Path(file).name}:{func}", "calls": nc,
                     "cumtime": ct, "tottime": tt, "share": ct / total})
    rows.sort(key=lambda r: -r["cumtime"])
    return [r for r in rows if r["function"].split(":")[1] != "simulate"][:8], total


def kernel_breakdown(model, ctrl, traj, th0) -> dict:
    import ffsm
    from ffsm.sim.simulate import default_substeps

    loops = []
    for _ in range(3):  # the best of 3: the machine may be shared
        ds = ffsm.simulate(model, ctrl, traj, horizon=HORIZON, Ts=TS, theta0=th0)
        loops.append(float(ds.attrs["wall_time_s"]))
    loop_per_sample = min(loops) / (HORIZON / TS)
    nsub = default_substeps(TS)
    k = len(ds.time) // 2
    q = np.ascontiguousarray(ds.q.values[k])
    v = np.ascontiguousarray(ds.v.values[k])
    tau = np.ascontiguousarray(ds.tau.values[k])
    t = float(ds.time.values[k])
    a = model.arrays
    body, off = model.frame("tool")
    gd, Vd, Vdd = traj.sample(t)
    z6 = np.zeros(6)
    rep = _repeat_kernel()

    def lazy(modname, attr):
        import importlib

        return getattr(importlib.import_module(modname), attr)

    AK, CK = "ffsm.algorithms.kernels", "ffsm.control.kernels"
    gt = lazy(AK, "frame_world_pose")(a.parent, a.jtype, a.placement, a.S, q, body, off)
    m = ctrl.task.m
    state = ctrl.state.copy()
    fn = ctrl.funnel
    tt = lazy(CK, "task_terms")(a.parent, a.jtype, a.placement, a.S, a.I6, a.gravity, q, v, body, off, gt, gd,
                                 Vd, Vdd, ctrl.task.index, z6, False)
    e, ed, fe, Be = tt[0], tt[1], tt[2], tt[3]
    st = lazy(CK, "surface_terms")(e, ed, fe, Be, fn.rho0, fn.rho_inf, fn.l, fn.delta, ctrl.sign, ctrl.lam, t)
    G, u = st[4], -st[3]
    H = lazy(AK, "crba")(a.parent, a.jtype, a.placement, a.S, a.I6, q)
    rhs = np.zeros((model.nv, model.n + 1))
    rhs[6:, 1:] = np.eye(model.n)
    cases = [
        # (label, module, name, args thunk, calls per sample, nesting level)
        ("control_sample (one controller sample)", "ffsm.control.sample", "control_sample", lambda: (
            ctrl.kind, ctrl.params, ctrl.common, ctrl.tau_max, state, a.parent, a.jtype, a.placement, a.S,
            a.I6, a.gravity, body, off, ctrl.task.index, fn.rho0, fn.rho_inf, fn.l, fn.delta, ctrl.sign,
            ctrl.lam, t, TS, q, v, gt, z6, False, gd, Vd, Vdd, np.zeros(model.n), np.zeros((8, m))), 1, 0),
        ("task_terms (e, ė, f_e, B_e)", CK, "task_terms", lambda: (
            a.parent, a.jtype, a.placement, a.S, a.I6, a.gravity, q, v, body, off, gt, gd, Vd, Vdd,
            ctrl.task.index, z6, False), 1, 1),
        ("tool_dynamics (a_t, A_t)", CK, "tool_dynamics", lambda: (
            a.parent, a.jtype, a.placement, a.S, a.I6, a.gravity, q, v, body, off), 1, 2),
        ("crba", AK, "crba", lambda: (a.parent, a.jtype, a.placement, a.S, a.I6, q), 1, 3),
        ("rnea (bias c)", AK, "rnea", lambda: (
            a.parent, a.jtype, a.placement, a.S, a.I6, a.gravity, q, v, np.zeros(model.nv), z6), 1, 3),
        ("frame_jacobian", AK, "frame_jacobian", lambda: (a.parent, a.jtype, a.placement, a.S, q, body, off),
         1, 3),
        ("frame_drift", AK, "frame_drift", lambda: (a.parent, a.jtype, a.placement, a.S, q, v, body, off),
         1, 3),
        ("cholesky_solve (H X = [c, E])", AK, "cholesky_solve", lambda: (H, rhs), 1, 3),
        ("se3_error", CK, "se3_error", lambda: (gt, z6 + 0.01, gd, Vd, Vdd), 1, 2),
        ("surface_terms (ε, s, F, G)", CK, "surface_terms", lambda: (
            e, ed, fe, Be, fn.rho0, fn.rho_inf, fn.l, fn.delta, ctrl.sign, ctrl.lam, t), 1, 1),
        ("damped_solve (eigvalsh + solve)", CK, "damped_solve",
         lambda: (G, u, ctrl.common[0], ctrl.common[1]), 1, 1),
        ("rkmk4_step (plant, 4 ABA)", "ffsm.sim.integrator", "rkmk4_step", lambda: (
            a.parent, a.jtype, a.placement, a.S, a.I6, a.gravity, q, v, np.tile(tau, (3, 1)),
            np.zeros((3, 6)), TS / nsub), nsub, 0),
        ("aba alone, for reference (a substep runs 4 ABA stages)", AK, "aba",
         lambda: (a.parent, a.jtype, a.placement, a.S, a.I6, a.gravity, q, v, tau, z6), 4 * nsub, -1),
        ("frame_world_pose (true tool pose)", AK, "frame_world_pose", lambda: (
            a.parent, a.jtype, a.placement, a.S, q, body, off), 1, 0),
        ("base_momentum (logged momentum)", AK, "base_momentum", lambda: (
            a.parent, a.jtype, a.placement, a.S, a.I6, q, v), 1, 0),
        ("measure (sensor model)", "ffsm.sim.loop", "measure", lambda: (
            q, v, gt, np.zeros(18 + 2 * model.n), np.zeros(2), model.n), 1, 0),
    ]
    rows = []
    for label, mod, name, args, per_sample, level in cases:
        try:
            sec = _time_in_compiled(rep, lazy(mod, name), args())
        except Exception as exc:  # renamed or re-signed by an optimization: skip it
            print(f"  {name}: n/a ({type(exc).__name__})", file=sys.stderr)
            sec = None
        rows.append({"label": label, "function": f"{mod}.{name}",
                     "us_per_call": None if sec is None else sec * 1e6,
                     "calls_per_sample": per_sample, "level": level,
                     "us_per_sample": None if sec is None else sec * 1e6 * per_sample})
    return {"loop_us_per_sample": loop_per_sample * 1e6, "nsub": nsub, "rows": rows}


def markdown(res: dict) -> str:
    py, kb = res["python"], res["kernels"]
    lines = [f"One 20 s P2 run under cProfile: {res['python_total']:.3f} s in `ffsm.simulate`.", "",
             "| function (Python level) | calls | cumulative s | share |", "|---|---:|---:|---:|"]
    for r in py:
        lines.append(f"| `{r['function']}` | {r['calls']} | {r['cumtime']:.3f} | {100 * r['share']:.0f} % |")
    lines += ["", f"Inside the compiled loop: {kb['loop_us_per_sample']:.1f} µs per sample measured "
              f"(best of 3 runs; {kb['nsub']} substep(s) per sample). Kernels timed from compiled code at a "
              "state of the run. Rows marked · are what the row above computes, each timed on its own (a fused "
              "caller that shares passes between them can take less than their sum); the loop's time less the "
              "top-level rows is the loop's own work (logging, copies, checks):", "",
              "| kernel | µs per call | calls per sample | µs per sample | share of the loop |",
              "|---|---:|---:|---:|---:|"]
    for r in kb["rows"]:
        pad = "· " * max(r["level"], 0)
        if r["us_per_call"] is None:
            lines.append(f"| {pad}`{r['label']}` | n/a | {r['calls_per_sample']} | n/a | |")
            continue
        share = f"{100 * r['us_per_sample'] / kb['loop_us_per_sample']:.0f} %"
        if r["level"] < 0:  # a reference row, not a part of the loop
            share = f"({share})"
        lines.append(f"| {pad}{r['label']} | {r['us_per_call']:.2f} | {r['calls_per_sample']} | "
                     f"{r['us_per_sample']:.2f} | {share} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", metavar="PATH")
    ap.add_argument("--md", metavar="PATH")
    args = ap.parse_args(argv)
    import ffsm

    model, ctrl, traj, th0 = p2_nominal()
    ffsm.simulate(model, ctrl, traj, horizon=0.01, Ts=TS, theta0=th0)  # compile / load
    py, total = python_profile(model, ctrl, traj, th0)
    res = {"benchmark": "profile_closed_loop", "machine": machine_info(), "python": py, "python_total": total,
           "kernels": kernel_breakdown(model, ctrl, traj, th0)}
    md = markdown(res)
    print(md)
    save_json(args.json, res)
    if args.md:
        Path(args.md).write_text(md)
    return res


if __name__ == "__main__":
    main()
