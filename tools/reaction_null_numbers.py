"""The README's reaction-null-space numbers (THEORY §6): the base's rotation with the self-motion held and with it
spent on the base, on the shipped 7- and 6-joint arms with a position task (n − m = 4 and 3), and on an arm ffsm
does not ship (example-robot-data's Kinova Jaco 2, 6 joints, on the xArm 7's satellite and task).

    python3 tools/reaction_null_numbers.py          # runs every arm both ways; writes the README block

Each case is the shipped scenario (``scenarios/xarm7_satellite.toml``, ``scenarios/ur5_satellite.toml``; for the
Jaco 2 the xArm 7's with its URDF, tool frame and start) with the task's components "position", a position funnel,
T_s = 1 ms, and PP-ASTDO with the explicit gains below, once with ``null_motion = "hold"`` and once with
``"reaction_null"``.
"""

from __future__ import annotations

import re
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))  # tools/blocks.py, beside this script
from blocks import write_block  # noqa: E402
from erd import example_robot_data  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SCEN = ROOT / "scenarios"
README = ROOT / "README.md"
ARMS = {"xArm 7": "xarm7_satellite.toml", "UR5": "ur5_satellite.toml", "Jaco 2 (not shipped)": "jaco2"}
#: the unshipped arm: its file in example-robot-data, its tool frame and a start away from its limits
JACO2 = ("kinova_description/robots/kinova.urdf", "j2s6s200_end_effector", [0.0, 2.9, 1.3, -2.07, 1.4, 0.0])


def base_text(shipped: str) -> str:
    """The shipped scenario's text; for "jaco2" the xArm 7's with the Jaco 2's URDF, tool frame and start."""
    if shipped != "jaco2":
        return (SCEN / shipped).read_text(encoding="utf-8")
    erd = example_robot_data()
    if erd is None:
        raise SystemExit("the Jaco 2 case needs example-robot-data: pip install -e '.[test]'")
    urdf, tool, theta = JACO2
    t = (SCEN / "xarm7_satellite.toml").read_text(encoding="utf-8")
    t = t.replace('urdf = "robots/xarm7.urdf"', f'urdf = "{erd / urdf}"', 1)
    t = t.replace('tools = { tool = "link7" }', f'tools = {{ tool = "{tool}" }}', 1)
    t = re.sub(r"theta = \[[^\]]*\]", f"theta = {theta}", t, count=1)
    return re.sub(r"phase = \[[^\]]*\]", f"phase = {[round(j / 3, 2) for j in range(len(theta))]}", t, count=1)
GAINS = ("lam = 30.0, K = 30.0, alpha0 = 50.0, alpha_min = 50.0, omega = 50.0, gamma = 2.0, mu = 1e-7, "
         "eps_beta = 1.0, eta_alpha = 50.0, null_damping = 60.0, null_stiffness = 900.0")


def scenario_text(shipped: str, null_motion: str) -> str:
    """The shipped scenario with a position task, T_s = 1 ms and PP-ASTDO alone with :data:`GAINS`."""
    t = base_text(shipped)
    t = t.replace('components = "pose"', 'components = "position"')
    t = re.sub(r"rho0 = \[[^\]]*\]", "rho0 = [0.05, 0.05, 0.05]", t, count=1)
    t = re.sub(r"rho_inf = \[[^\]]*\]", "rho_inf = [0.005, 0.005, 0.005]", t, count=1)
    t = re.sub(r"initial_error = \[[^\]]*\]", "initial_error = [0.02, -0.015, 0.01, 0.0, 0.0, 0.0]", t, count=1)
    t = re.sub(r"horizon = [0-9.]+", "horizon = 6.0", t, count=1)
    t = re.sub(r"\nTs = [0-9.e-]+", "\nTs = 0.001", t, count=1)
    i, j = t.index("[controllers."), t.index("[timing]")
    t = t[:i] + f'[controllers.PPASTDO]\ngains = {{ {GAINS} }}\nnull_motion = "{null_motion}"\n\n' + t[j:]
    if null_motion == "reaction_null":
        t = t.replace("null_damping = 60.0", f"null_damping = {null_damping(t):.4g}", 1)
    return t


def null_damping(text: str) -> float:
    """The reaction null space's k_n by the sizing's rule (THEORY §10c, ``sizing.null_velocity_rate``) at the start:
    the declared joint-torque disturbance's null-space acceleration a_N moves a joint's rate by a_N/k_n, kept within
    its velocity limit; at least the hold's 60."""
    from ffsm.scenario.load import build
    from ffsm.sim.sizing import NULL_TS_MAX, null_acceleration, null_velocity_rate

    case = build(text, "reaction null", SCEN)
    c = case.controller("PPASTDO")
    nominal, kw = c.model, case.sim_kwargs
    tau_bar = np.abs(np.broadcast_to(np.asarray(kw["disturbance"].joint_torque.amplitude, float), (nominal.n,)))
    a_N = null_acceleration(nominal, c.task, [nominal.configuration(np.asarray(kw["theta0"], float))], tau_bar)
    w = null_velocity_rate(a_N, nominal.velocity_limits, np.asarray(nominal.joint_names), 30.0, NULL_TS_MAX / kw["Ts"],
                           [])
    return 2.0 * w


def run(shipped: str, null_motion: str) -> dict:
    from ffsm.results.metrics import metrics
    from ffsm.scenario.load import build
    from ffsm.sim.simulate import simulate

    text = scenario_text(shipped, null_motion)
    case = build(text, f"{shipped} ({null_motion})", SCEN)
    t0 = time.perf_counter()
    ds = simulate(case.plant, case.controller("PPASTDO"), case.trajectory, **case.sim_kwargs)
    m = metrics(ds)
    rates = np.abs(ds["v"].values[:, 6:])
    j = int(np.argmax(rates.max(axis=0) / case.plant.velocity_limits))  # the joint nearest (or most over) its limit
    return {"status": ds.attrs["status"], "margin": float(np.nanmin(ds.margin.values)),
            "base_attitude_max": m["base_attitude_max"], "peak_rate": float(rates[:, j].max()),
            "limit": float(case.plant.velocity_limits[j]), "over_time": m["velocity_limit_time"],
            "null_damping": float(re.search(r"null_damping = ([0-9.e+]+)", text).group(1)),
            "wall": time.perf_counter() - t0}


def block(rows: dict) -> str:
    import ffsm

    lines = ["| arm (position task) | self-motion, k_n | status, smallest margin | base rotation, largest [rad] | "
             "joint nearest its velocity limit: fastest [rad/s] (limit) | time over a velocity limit [s] |",
             "|---|---|---|---|---|---|"]
    for arm, by in rows.items():
        for nm, r in by.items():
            lines.append(f"| {arm} | `{nm}`, {r['null_damping']:.3g} | {r['status']}, {r['margin']:.3g} | "
                         f"{r['base_attitude_max']:.4g} | {r['peak_rate']:.3g} ({r['limit']:.3g}) | "
                         f"{r['over_time']:.3g} |")
    ratio = "; ".join(f"{arm}: ×{by['reaction_null']['base_attitude_max'] / by['hold']['base_attitude_max']:.2f}"
                      for arm, by in rows.items())
    return (f"\nMeasured at ffsm {ffsm.__version__} by `python3 tools/reaction_null_numbers.py` (6 s, T_s = 1 ms, "
            f"PP-ASTDO with the explicit gains the tool states, the reaction null space's k_n by the sizing's rule of "
            f"THEORY §10c):\n\n" + "\n".join(lines)
            + f"\n\nThe base's largest rotation with the reaction null space against the hold: {ratio}.\n")


def main() -> int:
    rows = {arm: {nm: run(shipped, nm) for nm in ("hold", "reaction_null")} for arm, shipped in ARMS.items()}
    out = block(rows)
    write_block(README, "reaction-null", out)
    print(out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
