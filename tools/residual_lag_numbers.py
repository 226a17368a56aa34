"""THEORY §10d's "What the sizing takes of it": PP-ASTDO's gains sized with and without the residual lateness of
a known lag, on the xArm 7 with a slow actuator.

    python3 tools/residual_lag_numbers.py            # measures, saves benchmarks/results/residual_lag.json,
                                                     # writes THEORY's block
    python3 tools/residual_lag_numbers.py --render-only   # THEORY's block from the saved numbers

Each case is ``scenarios/xarm7_satellite.toml`` (4 kHz, auto gains) with ``[plant.actuators] bandwidth = f_b`` and
``[controllers.PPASTDO.knows] actuator_bandwidth = "plant"``. "rigid": the scenario's own sizing (the rigid
model's rules, verified on the declared plant, its lag 20 % slower); "sized for T_r": the rules with the estimate
T_r later than the sample (``size_gains(late=T_r)``, T_r the sizing's ``residual_lateness``), those λ and K set
beside auto and verified the same way. For each, the smallest verified margin and the scenario's own run: its
smallest margin and the peak commanded and delivered torque of the joint that asks the most.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))  # tools/blocks.py, beside this script
from blocks import write_block  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SCEN = ROOT / "scenarios"
THEORY = ROOT / "docs" / "THEORY.md"
SAVED = ROOT / "benchmarks" / "results" / "residual_lag.json"
BANDWIDTHS = (8.0, 2.0)  # Hz
COMMAND = "python3 tools/residual_lag_numbers.py"


def scenario_text(f_b: float, lam=None, K=None) -> str:
    """The xArm 7 scenario with an ``f_b`` Hz actuator PP-ASTDO knows; with ``lam``, ``K``: those set beside auto."""
    t = (SCEN / "xarm7_satellite.toml").read_text(encoding="utf-8")
    if lam is not None:
        t = t.replace('[controllers.PPASTDO]\ngains = "auto"',
                      f"[controllers.PPASTDO]\ngains = {{ auto = true, lam = {list(map(float, lam))}, "
                      f"K = {list(map(float, K))} }}", 1)
    return t + (f"\n[plant.actuators]\nbandwidth = {f_b!r}\n\n[controllers.PPASTDO.knows]\n"
                'actuator_bandwidth = "plant"\n')


def _rules_later(case, late: float):
    """PP-ASTDO's rules for ``case`` with the estimate ``late`` s later (not verified), as the scenario sizes."""
    from ffsm.scenario.load import build_trajectory, sizing_inputs
    from ffsm.sim.gain_check import size_gains

    unc, dist = sizing_inputs(case)
    k = case.sim_kwargs
    return size_gains(case.nominal, case.task, case.funnel, case.trajectory, Ts=k["Ts"], horizon=k["horizon"],
                      theta0=k["theta0"], uncertainty=unc, disturbance=dist, controllers=("PPASTDO",),
                      verify=False, advise=False, dtheta0=k["dtheta0"], momentum0=k["momentum0"],
                      trajectory_for=lambda m: build_trajectory(case.scenario, m, case.task, case.source),
                      features=k.get("features"), late=late)["PPASTDO"]


def _run(case) -> dict:
    from ffsm.sim.simulate import simulate

    ds = simulate(case.plant, case.controller("PPASTDO"), case.trajectory, **case.sim_kwargs)
    cmd, got = np.abs(ds["tau"].values).max(axis=0), np.abs(ds["tau_delivered"].values).max(axis=0)
    j = int(np.argmax(cmd))
    return {"status": ds.attrs["status"], "margin": float(ds.margin.min()), "joint": case.nominal.joint_names[j],
            "commanded": float(cmd[j]), "delivered": float(got[j])}


def measure(f_b: float) -> dict:
    from ffsm.scenario.load import build

    case = build(scenario_text(f_b), f"xarm7 {f_b:g} Hz", SCEN)
    rigid = case.sized("PPASTDO")
    late = rigid.residual_lateness
    rules = _rules_later(case, late)
    lam, K = rules.gains["lam"], rules.gains["K"]
    case_r = build(scenario_text(f_b, lam, K), f"xarm7 {f_b:g} Hz, sized for T_r", SCEN)
    later = case_r.sized("PPASTDO")
    row = {"f_b": f_b, "Ts": case.sim_kwargs["Ts"], "late": late}
    for key, sg, c in (("rigid", rigid, case), ("later", later, case_r)):
        run = _run(c)
        row[key] = {"feasible": bool(sg.feasible), "verified": float(np.min(sg.verified_margin)),
                    "lam": [float(x) for x in np.asarray(sg.gains["lam"], float)],
                    "K": [float(x) for x in np.asarray(sg.gains["K"], float)], "run": run,
                    "joint_limit": float(dict(zip(case.nominal.joint_names, case.nominal.effort_limits,
                                                  strict=True))[run["joint"]])}
    return row


def _range(xs) -> str:
    lo, hi = min(xs), max(xs)
    return f"{lo:.3g}" if abs(hi - lo) < 1e-9 * max(1.0, hi) else f"{lo:.3g}–{hi:.3g}"


def sentence(rows: list[dict]) -> str:
    """THEORY's block from the measured rows."""
    parts = []
    for r in rows:
        a, b = r["rigid"], r["later"]
        parts.append(
            f"at {r['f_b']:g} Hz T_r = {1e3 * r['late']:.3g} ms ({r['late'] / r['Ts']:.3g} samples): the rigid rules "
            f"give λ {_range(a['lam'])}, K {_range(a['K'])}, verified margin ≥ {a['verified']:.3g}, and the run "
            f"commands at most {a['run']['commanded']:.3g} N·m ({a['run']['joint']}, limit "
            f"{a['joint_limit']:.3g} N·m), {a['run']['delivered']:.3g} delivered, margin {a['run']['margin']:.3g}; "
            f"sized for T_r, λ {_range(b['lam'])}, K {_range(b['K'])} (λ_max {0.2 / r['Ts']:.3g}), verified "
            f"≥ {b['verified']:.3g}, and the run commands {b['run']['commanded']:.3g} N·m ({b['run']['joint']}), "
            f"{b['run']['delivered']:.3g} delivered, margin {b['run']['margin']:.3g}")
    return ("Measured on the xArm 7 (`scenarios/xarm7_satellite.toml`, 4 kHz, auto gains) with an actuator PP-ASTDO "
            "knows (`actuator_bandwidth = \"plant\"`): " + "; ".join(parts) + f" (`{COMMAND}`).")


def main(argv: list[str]) -> int:
    if "--render-only" not in argv:
        rows = [measure(f) for f in BANDWIDTHS]
        SAVED.write_text(json.dumps({"command": COMMAND, "rows": rows}, indent=1) + "\n", encoding="utf-8")
    rows = json.loads(SAVED.read_text(encoding="utf-8"))["rows"]
    write_block(THEORY, "residual-lag", sentence(rows), inline=True)
    print(sentence(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
