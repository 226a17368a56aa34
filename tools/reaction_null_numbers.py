"""The README's reaction-null-space numbers (THEORY §6): the base's rotation with the self-motion held and with it
spent on the base, on the shipped 7- and 6-joint arms with a position task (n − m = 4 and 3).

    python3 tools/reaction_null_numbers.py          # runs both arms both ways; writes the README block

Each case is the shipped scenario (``scenarios/xarm7_satellite.toml``, ``scenarios/ur5_satellite.toml``) with the
task's components "position", a position funnel, T_s = 1 ms, and PP-ASTDO with the explicit gains below, once with
``null_motion = "hold"`` and once with ``"reaction_null"``.
"""

from __future__ import annotations

import re
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))  # tools/blocks.py, beside this script
from blocks import write_block  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SCEN = ROOT / "scenarios"
README = ROOT / "README.md"
ARMS = {"xArm 7": "xarm7_satellite.toml", "UR5": "ur5_satellite.toml"}
GAINS = ("lam = 30.0, K = 30.0, alpha0 = 50.0, alpha_min = 50.0, omega = 50.0, gamma = 2.0, mu = 1e-7, "
         "eps_beta = 1.0, eta_alpha = 50.0, null_damping = 60.0, null_stiffness = 900.0")


def scenario_text(shipped: str, null_motion: str) -> str:
    """The shipped scenario with a position task, T_s = 1 ms and PP-ASTDO alone with :data:`GAINS`."""
    t = (SCEN / shipped).read_text(encoding="utf-8")
    t = t.replace('components = "pose"', 'components = "position"')
    t = re.sub(r"rho0 = \[[^\]]*\]", "rho0 = [0.05, 0.05, 0.05]", t, count=1)
    t = re.sub(r"rho_inf = \[[^\]]*\]", "rho_inf = [0.005, 0.005, 0.005]", t, count=1)
    t = re.sub(r"initial_error = \[[^\]]*\]", "initial_error = [0.02, -0.015, 0.01, 0.0, 0.0, 0.0]", t, count=1)
    t = re.sub(r"horizon = [0-9.]+", "horizon = 6.0", t, count=1)
    t = re.sub(r"\nTs = [0-9.e-]+", "\nTs = 0.001", t, count=1)
    i, j = t.index("[controllers."), t.index("[timing]")
    return (t[:i] + f'[controllers.PPASTDO]\ngains = {{ {GAINS} }}\nnull_motion = "{null_motion}"\n\n' + t[j:])


def run(shipped: str, null_motion: str) -> dict:
    from ffsm.results.metrics import metrics
    from ffsm.scenario.load import build
    from ffsm.sim.simulate import simulate

    case = build(scenario_text(shipped, null_motion), f"{shipped} ({null_motion})", SCEN)
    t0 = time.perf_counter()
    ds = simulate(case.plant, case.controller("PPASTDO"), case.trajectory, **case.sim_kwargs)
    m = metrics(ds)
    rates = np.abs(ds["v"].values[:, 6:])
    return {"status": ds.attrs["status"], "margin": float(np.nanmin(ds.margin.values)),
            "base_attitude_max": m["base_attitude_max"], "peak_rate": float(rates.max()),
            "limit": float(np.min(case.plant.velocity_limits)), "wall": time.perf_counter() - t0}


def block(rows: dict) -> str:
    import ffsm

    lines = ["| arm (position task) | self-motion | status, smallest margin | base rotation, largest [rad] | "
             "fastest joint [rad/s] (limit) |", "|---|---|---|---|---|"]
    for arm, by in rows.items():
        for nm, r in by.items():
            lines.append(f"| {arm} | `{nm}` | {r['status']}, {r['margin']:.3g} | {r['base_attitude_max']:.4g} | "
                         f"{r['peak_rate']:.3g} ({r['limit']:.3g}) |")
    ratio = "; ".join(f"{arm}: ×{by['reaction_null']['base_attitude_max'] / by['hold']['base_attitude_max']:.2f}"
                      for arm, by in rows.items())
    return (f"\nMeasured at ffsm {ffsm.__version__} by `python3 tools/reaction_null_numbers.py` (6 s, T_s = 1 ms, "
            f"PP-ASTDO with the explicit gains the tool states):\n\n" + "\n".join(lines)
            + f"\n\nThe base's largest rotation with the reaction null space against the hold: {ratio}.\n")


def main() -> int:
    rows = {arm: {nm: run(shipped, nm) for nm in ("hold", "reaction_null")} for arm, shipped in ARMS.items()}
    out = block(rows)
    write_block(README, "reaction-null", out)
    print(out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
