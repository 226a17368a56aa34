"""Per-call time of ffsm's rigid-body algorithms against Pinocchio's, both called from Python.

    python benchmarks/bench_dynamics.py [--json PATH] [--md PATH] [--quick] [--no-startup]

Models: P2 (``ffsm.planar_2dof`` written with ``to_urdf``), the 7-joint arm
(``known_arm_urdf``) and random trees of 14 and 28 joints (``random_tree_urdf``),
all with zero gravity, each loaded from the same URDF text in ffsm and in
Pinocchio (free-flyer root, joints mapped by name with tests/pinocchio_bridge.py).

Pairs timed, with the same random state (q, ν, τ, ν̇) for both, converted to
Pinocchio's layout once, outside the timing:

- ``ffsm.forward_dynamics``     vs ``pin.aba``
- ``ffsm.mass_matrix``          vs ``pin.crba``
- ``ffsm.generalized_jacobian`` vs ``pin.crba`` + ``pin.computeFrameJacobian(LOCAL)`` + numpy:
  J_g = J_m − J_b H_bb⁻¹ H_bm (THEORY §4), for the deepest body (the tool on P2 and the arm)
- ``ffsm.inverse_dynamics``     vs ``pin.rnea``

For the first, second and fourth, ffsm is also timed writing into a preallocated array
(``out=``), as Pinocchio writes into its ``Data``.

Each result is checked against the other before it is timed. Timing: timeit, 20
warm-up calls, 7 repeats of about 50 ms each, ffsm's and Pinocchio's repeats
interleaved; the table shows the median per-call time over the repeats (the JSON
also has the best). The first-call cost of ffsm
(numba compile with an empty cache, and loading the compiled code from the cache)
is measured in fresh subprocesses.
"""

from __future__ import annotations

import argparse
import sys
import zlib
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import (  # noqa: E402
    bridge_module,
    cold_and_cached,
    fmt_us,
    machine_info,
    report,
    startup_table,
    time_pair,
)

ALGORITHMS = [
    # (key, ffsm name, Pinocchio name)
    ("fd", "forward_dynamics", "aba"),
    ("crba", "mass_matrix", "crba"),
    ("gj", "generalized_jacobian", "crba + computeFrameJacobian + solve"),
    ("id", "inverse_dynamics", "rnea"),
]
MODELS = ["P2", "arm7", "tree14", "tree28"]


def build_case(name: str):
    """(xml, tools, frame) of a named model."""
    import ffsm
    from ffsm.model.urdf import to_urdf
    from ffsm.testing import KNOWN_ARM_TOOLS, known_arm_urdf, random_tree_urdf

    if name == "P2":
        return to_urdf(ffsm.planar_2dof()), None, "tool"
    if name == "arm7":
        return known_arm_urdf(), KNOWN_ARM_TOOLS, "tool"
    n = int(name[4:])
    return random_tree_urdf(n, n), None, None  # frame: the deepest body, chosen below


def deepest_body(model) -> str:
    depth = [0] * len(model.bodies)
    for i, b in enumerate(model.bodies):
        if b.parent >= 0:
            depth[i] = depth[b.parent] + 1
    return model.bodies[int(np.argmax(depth))].name


def bench_model(name: str, repeat: int, min_time: float) -> dict:
    import pinocchio as pin

    import ffsm
    from ffsm.model.urdf import load_urdf_string

    pb = bridge_module()
    xml, tools, frame = build_case(name)
    model = load_urdf_string(xml, tools=tools)
    frame = frame or deepest_body(model)
    br = pb.PinBridge(xml, model, tools=tools)
    pm, pd = br.model, br.data
    fid = br.frame_ids[frame]

    rng = np.random.default_rng(zlib.crc32(name.encode()))
    q, v = pb.random_state(rng, model)
    tau = rng.normal(size=model.n)
    acc = rng.normal(size=model.nv)
    qp, vp, taup, accp = br.q(q), br.v(v), br.tau(tau), br.v(acc)

    def pin_gj():
        H = pin.crba(pm, pd, qp)  # Pinocchio ≥ 3 fills both triangles
        J = pin.computeFrameJacobian(pm, pd, qp, fid, pin.LOCAL)
        return J[:, 6:] - J[:, :6] @ np.linalg.solve(H[:6, :6], H[:6, 6:])

    calls = {
        "fd": (lambda: ffsm.forward_dynamics(model, q, v, tau), lambda: pin.aba(pm, pd, qp, vp, taup)),
        "crba": (lambda: ffsm.mass_matrix(model, q), lambda: pin.crba(pm, pd, qp)),
        "gj": (lambda: ffsm.generalized_jacobian(model, q, frame), pin_gj),
        "id": (lambda: ffsm.inverse_dynamics(model, q, v, acc), lambda: pin.rnea(pm, pd, qp, vp, accp)),
    }
    H, nu = np.empty((model.nv, model.nv)), np.empty(model.nv)
    calls_out = {
        "fd": lambda: ffsm.forward_dynamics(model, q, v, tau, out=nu),
        "crba": lambda: ffsm.mass_matrix(model, q, out=H),
        "id": lambda: ffsm.inverse_dynamics(model, q, v, acc, out=nu),
    }
    for key, f in calls_out.items():
        if not np.array_equal(f(), calls[key][0]()):
            print(f"warning: {name} {key}: the out= form differs", file=sys.stderr)
    # the two sides compute the same thing (Pinocchio's results mapped to ffsm's order)
    jcols = br.v_index[6:] - 6
    agree = {
        "fd": (calls["fd"][0](), br.from_v(calls["fd"][1]())),
        "crba": (calls["crba"][0](), br.from_vv(calls["crba"][1]())),
        "gj": (calls["gj"][0]()[0], pin_gj()[:, jcols]),
        "id": (calls["id"][0](), br.from_v(calls["id"][1]())),
    }
    out = {"model": name, "n": model.n, "nv": model.nv, "frame": frame, "algorithms": {}}
    for key, fname, pname in ALGORITHMS:
        a, b = agree[key]
        err = float(np.linalg.norm(a - b) / max(1.0, np.linalg.norm(b)))
        if not err < 1e-8:
            print(f"warning: {name} {fname}: ffsm and Pinocchio differ, relative error {err:.2e}",
                  file=sys.stderr)
        f_ffsm, f_pin = calls[key]
        tf, tp = time_pair(f_ffsm, f_pin, repeat=repeat, min_time=min_time)
        rec = {"ffsm_name": fname, "pin_name": pname, "ffsm": tf, "pin": tp,
               "ratio": tf["median"] / tp["median"], "rel_err": err}
        line = (f"  {name:7s} n={model.n:2d} {fname:21s} ffsm {fmt_us(tf['median']):>6s} µs   "
                f"pin {fmt_us(tp['median']):>6s} µs   ratio {tf['median'] / tp['median']:.2f}")
        if key in calls_out:
            to, tp2 = time_pair(calls_out[key], f_pin, repeat=repeat, min_time=min_time)
            rec.update(ffsm_out=to, pin_out=tp2, ratio_out=to["median"] / tp2["median"])
            line += f"   out= {fmt_us(to['median']):>6s} µs ratio {rec['ratio_out']:.2f}"
        out["algorithms"][key] = rec
        print(line, file=sys.stderr)
    return out


# ----------------------------------------------------------------------------- first call in a fresh process
STARTUP_CODE = r"""
import json, time
t0 = time.perf_counter()
import numpy as np
import ffsm
from ffsm.model.urdf import load_urdf_string
from ffsm.testing import KNOWN_ARM_TOOLS, known_arm_urdf
out = {"import ffsm": time.perf_counter() - t0}
t = time.perf_counter()
m = load_urdf_string(known_arm_urdf(), tools=KNOWN_ARM_TOOLS)
out["load model (arm7)"] = time.perf_counter() - t
q = m.neutral(); v = np.full(m.nv, 0.1); tau = np.ones(m.n); a = np.ones(m.nv)
for name, f in [("forward_dynamics", lambda: ffsm.forward_dynamics(m, q, v, tau)),
                ("mass_matrix", lambda: ffsm.mass_matrix(m, q)),
                ("generalized_jacobian", lambda: ffsm.generalized_jacobian(m, q, "tool")),
                ("inverse_dynamics", lambda: ffsm.inverse_dynamics(m, q, v, a))]:
    t = time.perf_counter(); f(); out[name + " (1st call)"] = time.perf_counter() - t
out["total"] = time.perf_counter() - t0
print(json.dumps(out))
"""


def bench_startup() -> dict:
    cold, cached = cold_and_cached(STARTUP_CODE)
    return {"cold": cold, "cached": cached}


# ----------------------------------------------------------------------------- report
def markdown(res: dict) -> str:
    rows = ["| model | n | algorithm (ffsm vs Pinocchio) | ffsm µs | Pinocchio µs | ffsm/Pinocchio "
            "| ffsm `out=` µs | `out=`/Pinocchio |",
            "|---|---:|---|---:|---:|---:|---:|---:|"]
    by = {m["model"]: m for m in res["models"]}
    for m in res["models"]:
        for key, fname, pname in ALGORITHMS:
            a = m["algorithms"][key]
            o = (f"{fmt_us(a['ffsm_out']['median'])} | {a['ratio_out']:.2f}" if "ratio_out" in a else "— | —")
            rows.append(f"| {m['model']} | {m['n']} | `{fname}` vs `{pname}` | "
                        f"{fmt_us(a['ffsm']['median'])} | {fmt_us(a['pin']['median'])} | {a['ratio']:.2f} | {o} |")
    parts = [f"Median per-call time from Python (µs; timeit, {res['repeat']} repeats of "
             f"≈{res['min_time'] * 1e3:.0f} ms each after 20 warm-up calls, ffsm and Pinocchio repeats "
             "interleaved; zero gravity; same random state for both). `out=`: ffsm writing into a "
             "preallocated array, as Pinocchio writes into its `Data` (timed in a second interleaved pair, "
             "so its Pinocchio time, in the JSON, differs slightly).", "", *rows, ""]
    if "arm7" in by and "tree28" in by:
        g = ["| algorithm | ffsm time(28)/time(7) | Pinocchio time(28)/time(7) | ffsm µs per added joint "
             "| Pinocchio µs per added joint |", "|---|---:|---:|---:|---:|"]
        for key, fname, pname in ALGORITHMS:
            a7, a28 = by["arm7"]["algorithms"][key], by["tree28"]["algorithms"][key]
            f7, f28, p7, p28 = (a7["ffsm"]["median"], a28["ffsm"]["median"], a7["pin"]["median"],
                                a28["pin"]["median"])
            g.append(f"| `{fname}` / `{pname}` | {f28 / f7:.2f} | {p28 / p7:.2f} | {(f28 - f7) / 21 * 1e6:.3f} | "
                     f"{(p28 - p7) / 21 * 1e6:.3f} |")
        parts += ["Growth from n = 7 (the arm, a chain) to n = 28 (a random branched tree), as a ratio and as "
                  "the slope (t(28) − t(7)) / 21. A ratio mixes the fixed cost of a call with the cost per "
                  "joint; the slope is the cost per joint alone.", "", *g, ""]
    if "arm7" in by and "tree28" in by:
        worst = max((a["ratio"], m["model"], a["ffsm_name"]) for m in res["models"]
                     for a in m["algorithms"].values())
        slower = [a7["ffsm_name"] for a7, a28 in ((by["arm7"]["algorithms"][k], by["tree28"]["algorithms"][k])
                                                  for k, _, _ in ALGORITHMS)
                  if a28["ffsm"]["median"] - a7["ffsm"]["median"] > a28["pin"]["median"] - a7["pin"]["median"]]
        parts += ["| target (issue) | measured | met |", "|---|---|---|",
                  f"| every algorithm ≤ 2× Pinocchio per call from Python, every model | worst {worst[0]:.2f}× "
                  f"(`{worst[2]}`, {worst[1]}) | {'yes' if worst[0] <= 2.0 else '**no**'} |",
                  "| cost growing no faster than Pinocchio's with n (cost per added joint, n = 7 → 28) | "
                  + (f"higher for {', '.join(f'`{x}`' for x in slower)}" if slower else "lower for every algorithm")
                  + f" | {'**no**' if slower else 'yes'} |", ""]
    if res.get("startup"):
        t = startup_table(res["startup"], "fresh `python -c` (arm7)")
        parts += ["First-call cost of ffsm in a fresh process (each algorithm in turn, so later ones reuse "
                  "kernels the earlier ones compiled; NUMBA_CACHE_DIR set to a new temporary directory, "
                  "run twice):", "", *t, ""]
    return "\n".join(parts)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", metavar="PATH", help="save the raw numbers as JSON")
    ap.add_argument("--md", metavar="PATH", help="also write the Markdown tables to PATH")
    ap.add_argument("--quick", action="store_true", help="3 repeats of ≈20 ms (a rough, faster run)")
    ap.add_argument("--no-startup", action="store_true", help="skip the fresh-subprocess first-call timing")
    ap.add_argument("--models", nargs="+", default=MODELS, choices=MODELS)
    args = ap.parse_args(argv)
    repeat, min_time = (3, 0.02) if args.quick else (7, 0.05)
    res = {"benchmark": "dynamics", "machine": machine_info(), "repeat": repeat, "min_time": min_time,
           "models": []}
    for name in args.models:
        res["models"].append(bench_model(name, repeat, min_time))
    if not args.no_startup:
        print("  first calls in fresh subprocesses ...", file=sys.stderr)
        res["startup"] = bench_startup()
    return report(res, markdown(res), args.json, args.md)


if __name__ == "__main__":
    main()
