"""P2's long run with and without its base held by a reaction wheel and thrusters (THEORY §12c, §12d, docs/wheels.md).

Runs ``scenarios/p2_nominal.toml`` (free floating, no wheel), the same with the wheel of ``scenarios/p2_wheels.toml``
left free (mode free-floating), ``scenarios/p2_wheels.toml`` (controlled floating) and ``scenarios/p2_free_flying.toml``
(free flying: the wheel holds the attitude, the thrusters the position), then a steady torque on the base
(:data:`STEADY_TORQUE`) stored in a wheel that it takes to its speed limit (:data:`SMALL_SPEED`), held by the wheel
alone, with the thrusters' torque unloading it (controlled floating, the position free) and free flying with the
thrusters unloading it, each with PP-ASTDO for
``--horizon`` seconds (400 by default), then ``scenarios/ur5_satellite.toml`` free and with three wheels holding its
base, and writes the table between the markers of docs/wheels.md and the sentence between those of README.md:

    python3 tools/wheel_study.py [--horizon 400] [--check]

``--check`` writes nothing and exits 1 if the files differ from what the runs give.

    python3 tools/wheel_study.py --capture [--check]

runs instead the xArm 7 capture with its base held by wheels (``scenarios/xarm7_capture_wheels.toml``, PP-ASTDO):
the wheels' momentum before and after the grasp; what ``ffsm check`` says of the same scenario with wheels 50 times
lighter (too small); and the sweep of wheel sizes of ``scenarios/xarm7_capture_wheels_sweep.toml`` as
``ffsm sweep scenarios/xarm7_capture_wheels_sweep.toml -n 16 -c PPASTDO -o DIR`` runs it; and writes the section
between the ``wheel-capture`` markers of docs/wheels.md.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))  # tools/blocks.py, beside this script
from blocks import replace_block  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def _turned(q: np.ndarray) -> np.ndarray:
    """The base's rotation from its initial attitude at each row, rad."""
    qz = q[:, 3:7]
    return 2.0 * np.arccos(np.clip(np.abs(qz @ qz[0]), 0.0, 1.0))


#: the saturation case: a steady torque about z on the base (N m, as a gravity gradient or a solar pressure puts),
#: which the attitude hold stores in the wheel, and the wheel's speed limit (rad/s) that it reaches within the run
STEADY_TORQUE = 0.03
SMALL_SPEED = 120.0


def row_of(label: str, case, ds, horizon: float) -> dict:
    """One row of the table: the run's status and end, the base's rotation and displacement, the funnel margin, and
    what its wheels and thrusters did."""
    turned = np.degrees(_turned(ds.q.values))
    p = ds.q.values[:, :3]
    row = {"case": label, "status": ds.attrs["status"], "end": float(ds.attrs.get("stop_time", horizon)),
           "turn_max": float(turned.max()), "turn_end": float(turned[-1]),
           "moved": float(1e3 * np.linalg.norm(p - p[0], axis=1).max()), "margin": float(ds.margin.values.min())}
    from ffsm.results.metrics import thrust_record, wheel_momentum_base, wheel_record

    w = wheel_record(ds)  # what the run records of its wheels and thrusters, read as the metrics read it
    if w is not None:
        hw = wheel_momentum_base(ds, w)
        row.update(wheel_h=float(np.linalg.norm(hw, axis=1).max()),
                   wheel_speed=float(np.abs(ds.wheel_speed.values).max()),
                   wheel_torque=float(np.abs(ds.wheel_torque.values).max()),
                   wheel_sat=float(ds.attrs["wheel_speed_saturated_time"]))
    thr = thrust_record(ds)
    if thr is not None:
        row.update(fuel=thr["thrust_impulse"], fuel_n=thr["thrust_angular_impulse"])
    print(row, file=sys.stderr)
    return row


def runs(horizon: float) -> list[dict]:
    import ffsm
    from ffsm.scenario.load import load
    from ffsm.study import simulate_case

    nominal = load(ROOT / "scenarios/p2_nominal.toml")
    held = load(ROOT / "scenarios/p2_wheels.toml")
    flying = load(ROOT / "scenarios/p2_free_flying.toml")
    free_wheel = replace(held, sim_kwargs={**held.sim_kwargs, "base_control": None})
    w = held.sim_kwargs["wheels"]
    small = ffsm.ReactionWheels(w.axes, w.inertia, w.torque_max, SMALL_SPEED)
    steady = ffsm.Disturbance(base_wrench=lambda t: np.array([0.0, 0.0, 0.0, 0.0, 0.0, STEADY_TORQUE]))
    small_held = replace(held, sim_kwargs={**held.sim_kwargs, "wheels": small, "disturbance": steady})
    small_flying = replace(flying, sim_kwargs={**flying.sim_kwargs, "wheels": small, "disturbance": steady})
    fly = flying.sim_kwargs["base_control"]  # its momentum management, in the controlled-floating mode
    unloading = ffsm.BaseControl("controlled-floating", kp=fly.kp, kd=fly.kd, rate=fly.rate, unload_at=fly.unload_at,
                                 unload_to=fly.unload_to, unload_gain=fly.unload_gain)
    small_unloaded = replace(small_held, sim_kwargs={**small_held.sim_kwargs, "base_control": unloading,
                                                     "thrusters": flying.sim_kwargs["thrusters"]})
    cases = (("P2, free floating, no wheel", nominal), ("P2, free floating, the wheel free", free_wheel),
             ("P2, controlled floating, the wheel holding the base", held),
             ("P2, free flying, the wheel and thrusters holding the base", flying),
             (f"P2, controlled floating, {STEADY_TORQUE:g} N m on the base, a wheel of {SMALL_SPEED:g} rad/s",
              small_held),
             (f"P2, controlled floating, {STEADY_TORQUE:g} N m on the base, a wheel of {SMALL_SPEED:g} rad/s unloaded "
              "by the thrusters' torque", small_unloaded),
             (f"P2, free flying, {STEADY_TORQUE:g} N m on the base, a wheel of {SMALL_SPEED:g} rad/s unloaded by the "
              "thrusters", small_flying))
    return [row_of(label, case, simulate_case(case, "PPASTDO", horizon=horizon), horizon) for label, case in cases]


#: the UR5's satellite (300 kg, 50 kg m²) with three orthogonal wheels; k_p = I ω_n², k_d = 2ζ I ω_n at ω_n = 10 rad/s,
#: ζ = 0.7
UR5_WHEELS = dict(axes=np.eye(3).tolist(), inertia=0.1, torque_max=20.0, speed_max=600.0)
UR5_HOLD = dict(kp=5000.0, kd=700.0)


def ur5_runs() -> list[dict]:
    """``scenarios/ur5_satellite.toml`` (its own horizon, PP-ASTDO with its auto gains) free floating, and with
    :data:`UR5_WHEELS` holding the base (:data:`UR5_HOLD`)."""
    import ffsm
    from ffsm.scenario.load import load
    from ffsm.study import simulate_case

    case = load(ROOT / "scenarios/ur5_satellite.toml")
    held = replace(case, sim_kwargs={**case.sim_kwargs, "wheels": ffsm.ReactionWheels(**UR5_WHEELS),
                                     "base_control": ffsm.BaseControl("controlled-floating", **UR5_HOLD)})
    out = []
    for label, c in (("UR5, free floating", case), ("UR5, controlled floating, three wheels", held)):
        ds = simulate_case(c, "PPASTDO")
        out.append(row_of(label, c, ds, float(ds.attrs["horizon"])))
    return out


def table(rows: list[dict], horizon: float, ur5: list[dict]) -> str:
    lines = [f"P2 nominal, PP-ASTDO, {horizon:g} s asked; the UR5 of `scenarios/ur5_satellite.toml` with PP-ASTDO "
             f"(auto gains) over its 8 s, with three orthogonal wheels (J = {UR5_WHEELS['inertia']:g} kg m², "
             f"{UR5_WHEELS['torque_max']:g} N m, k_p = {UR5_HOLD['kp']:g} N m/rad, k_d = {UR5_HOLD['kd']:g} N m s/rad)"
             "; free flying as `scenarios/p2_free_flying.toml` (thrusters of 20 N and 5 N m, k_P = 190 N/m, "
             "k_D = 130 N s/m, unloading from 80 % to 40 % of the wheel's speed limit at k_u = 0.5 1/s) "
             "(`python3 tools/wheel_study.py`):", "",
             "| case | status | ran to [s] | base turned, max [°] | at the end [°] | base moved, max [mm] | "
             "smallest funnel margin logged | wheel momentum, max [N m s] | wheel speed, max [rad/s] | "
             "at its speed limit [s] | wheel torque, max [N m] | thrust impulse [N s] | angular [N m s] |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows + ur5:
        w = [f"{r[k]:.3g}" if k in r else "—"
             for k in ("wheel_h", "wheel_speed", "wheel_sat", "wheel_torque", "fuel", "fuel_n")]
        lines.append(f"| {r['case']} | {r['status']} | {r['end']:.4g} | {r['turn_max']:.3g} | {r['turn_end']:.3g} | "
                     f"{r['moved']:.3g} | {r['margin']:.3g} | {' | '.join(w)} |")
    return "\n".join(lines) + "\n"


def _ended(r: dict) -> str:
    if r["status"] == "ok":
        return f"runs to its end ({r['end']:.4g} s, status ok)"
    return f"stops at {r['end']:.4g} s ({r['status'].replace('_', ' ')})"


def sentence(rows: list[dict], horizon: float) -> str:
    free, held, flying, sat, torque, unloaded = rows[0], rows[2], rows[3], rows[4], rows[5], rows[6]
    return (f"With its attitude held by one reaction wheel (`scenarios/p2_wheels.toml`, the controlled-floating mode, "
            f"THEORY §12c) the same run asked for {horizon:g} s {_ended(held)} with the base turned at most "
            f"{held['turn_max']:.2g}° (free floating: {free['turn_max']:.3g}°, "
            f"{free['status'].replace('_', ' ')} at {free['end']:.4g} s); the wheel's momentum peaks at "
            f"{held['wheel_h']:.3g} N m s. Free flying (`scenarios/p2_free_flying.toml`, THEORY §12d), thrusters also "
            f"hold the base within {flying['moved']:.2g} mm of where it started (controlled floating: "
            f"{held['moved']:.3g} mm) for {flying['fuel']:.3g} N s of impulse, and under a steady "
            f"{STEADY_TORQUE:g} N m on the base a wheel of {SMALL_SPEED:g} rad/s that the attitude hold alone takes to "
            f"its limit ({sat['status'].replace('_', ' ')} at {sat['end']:.4g} s) stays at most "
            f"{unloaded['wheel_speed']:.3g} rad/s when the thrusters unload it, and the run {_ended(unloaded)} on "
            f"{unloaded['fuel_n']:.3g} N m s of angular impulse; the thrusters' torque alone does the same with the "
            f"position free (controlled floating: at most {torque['wheel_speed']:.3g} rad/s, the run "
            f"{_ended(torque)} on {torque['fuel_n']:.3g} N m s and no force) ([docs/wheels.md](docs/wheels.md)).\n")




#: the capture study (``--capture``): the scenario, its sweep of wheel sizes, the samples, and the too-small wheel
CAPTURE = "scenarios/xarm7_capture_wheels.toml"
CAPTURE_SWEEP = "scenarios/xarm7_capture_wheels_sweep.toml"
SWEEP_SAMPLES = 16
SMALL = 50.0  # the too-small wheel: the declared inertia divided by this


def capture_section() -> str:
    """The wheel-capture section of docs/wheels.md (module docstring)."""
    import tempfile

    import pandas as pd

    from ffsm.scenario.load import build, load
    from ffsm.study import simulate_case
    from ffsm.sweep import run_sweep

    case = load(ROOT / CAPTURE)
    w = case.sim_kwargs["wheels"]
    ds = simulate_case(case, "PPASTDO")
    t, tc = ds.time.values, float(ds.attrs["capture_time"])
    hw = (ds.wheel_speed.values * w.inertia) @ w.axes
    norm = np.linalg.norm(hw, axis=1)
    before, after = t < tc, t >= tc
    turned = np.degrees(_turned(ds.q.values))
    lines = [f"The capture of `{CAPTURE}` (PP-ASTDO, auto gains; three orthogonal wheels, J = {w.inertia[0]:g} kg m², "
             f"{w.torque_max[0]:g} N m, {w.speed_max[0]:g} rad/s) (`python3 tools/wheel_study.py --capture`): status "
             f"{ds.attrs['status']}, smallest funnel margin {float(np.nanmin(ds.margin.values)):.3g}; the wheels' "
             f"momentum ‖h_w‖ up to {norm[before].max():.3g} N m s before the grasp at t_c = {tc:g} s, "
             f"{norm[after].max():.3g} N m s after it (wheel speed up to {np.abs(ds.wheel_speed.values).max():.3g} "
             f"rad/s) and {norm[-1]:.3g} N m s at the end, h_w = [{', '.join(f'{x:.3g}' for x in hw[-1])}] N m s "
             f"(base frame); the base turned at most {turned.max():.3g}° ({turned[-1]:.2g}° at the end).", ""]
    text = (ROOT / CAPTURE).read_text(encoding="utf-8")
    small = w.inertia[0] / SMALL
    edited = text.replace("inertia = 0.01 ", f"inertia = {small:g} ")
    said = build(edited, "xarm7_capture_small_wheels.toml", ROOT / "scenarios").wheel_capacity()[1]
    lines += [f"With wheels {SMALL:g} times lighter (inertia = {small:g}) `ffsm check` says, before any run:", "",
              "```", *(f"  {x}" for x in said), "```", ""]
    with tempfile.TemporaryDirectory() as tmp:
        r = run_sweep(ROOT / CAPTURE_SWEEP, Path(tmp) / "sweep", SWEEP_SAMPLES, controllers=("PPASTDO",),
                      figures=False)
        df = pd.DataFrame(r.table).sort_values("wheel_inertia")
    lines += [f"The sweep of wheel sizes, `ffsm sweep {CAPTURE_SWEEP} -n {SWEEP_SAMPLES} -c PPASTDO -o DIR` (one "
              "factor on every wheel's inertia, speed limit 600 rad/s as declared), sorted by the inertia:", "",
              "| sample | J [kg m²] | J φ̇_max [N m s] | wheel speed, max [rad/s] | saturated | wheel momentum, max "
              "[N m s] | at the torque limit [s] | base turned, max [°] | status | smallest funnel margin |",
              "|---:|---:|---:|---:|---|---:|---:|---:|---|---:|"]
    for row in df.itertuples(index=False):
        J = w.inertia[0] * row.wheel_inertia
        lines.append(f"| {row.sample} | {J:.3g} | {J * w.speed_max[0]:.3g} | {row.wheel_speed_peak:.4g} | "
                     f"{'yes' if row.wheel_speed_excess >= 0 else 'no'} | {row.wheel_momentum_max:.3g} | "
                     f"{row.wheel_torque_saturated_time:.3g} | {np.degrees(row.base_attitude_max):.3g} | "
                     f"{row.status} | {row.funnel_margin:.3g} |")
    return "\n".join(lines) + "\n"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--horizon", type=float, default=400.0)
    ap.add_argument("--check", action="store_true")
    ap.add_argument("--capture", action="store_true", help="the xArm 7 capture with wheels and its sweep of sizes")
    a = ap.parse_args()
    if a.capture:
        targets = [(ROOT / "docs/wheels.md", "wheel-capture", capture_section())]
    else:
        rows, ur5 = runs(a.horizon), ur5_runs()
        targets = [(ROOT / "docs/wheels.md", "wheel-study", table(rows, a.horizon, ur5)),
                   (ROOT / "README.md", "wheel-study", sentence(rows, a.horizon))]
    changed = False
    for path, tag, body in targets:
        old = path.read_text(encoding="utf-8")
        new = replace_block(old, tag, body, where=str(path))
        if new != old:
            changed = True
            if not a.check:
                path.write_text(new, encoding="utf-8")
                print(f"wrote {path.relative_to(ROOT)}", file=sys.stderr)
    return 1 if a.check and changed else 0


if __name__ == "__main__":
    raise SystemExit(main())
