"""P2's long run with and without its base attitude held by a reaction wheel (THEORY §12c, docs/wheels.md).

Runs ``scenarios/p2_nominal.toml`` (free floating, no wheel), the same with the wheel of ``scenarios/p2_wheels.toml``
left free (mode free-floating), and ``scenarios/p2_wheels.toml`` (controlled floating), each with PP-ASTDO for
``--horizon`` seconds (400 by default), then ``scenarios/ur5_satellite.toml`` free and with three wheels holding its
base, and writes the table between the markers of docs/wheels.md and the sentence between those of README.md:

    python3 tools/wheel_study.py [--horizon 400] [--check]

``--check`` writes nothing and exits 1 if the files differ from what the runs give.
"""

from __future__ import annotations

import argparse
import re
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def _turned(q: np.ndarray) -> np.ndarray:
    """The base's rotation from its initial attitude at each row, rad."""
    qz = q[:, 3:7]
    return 2.0 * np.arccos(np.clip(np.abs(qz @ qz[0]), 0.0, 1.0))


def runs(horizon: float) -> list[dict]:
    from ffsm.scenario.load import load
    from ffsm.study import simulate_case

    nominal = load(ROOT / "scenarios/p2_nominal.toml")
    held = load(ROOT / "scenarios/p2_wheels.toml")
    free_wheel = replace(held, sim_kwargs={**held.sim_kwargs, "base_control": None})
    out = []
    for label, case in (("P2, free floating, no wheel", nominal), ("P2, free floating, the wheel free", free_wheel),
                        ("P2, controlled floating, the wheel holding the base", held)):
        ds = simulate_case(case, "PPASTDO", horizon=horizon)
        turned = np.degrees(_turned(ds.q.values))
        row = {"case": label, "status": ds.attrs["status"], "end": float(ds.attrs.get("stop_time", horizon)),
               "turn_max": float(turned.max()), "turn_end": float(turned[-1]),
               "margin": float(ds.margin.values.min())}
        if "wheel_speed" in ds:
            w = case.sim_kwargs["wheels"]
            h = np.abs(ds.wheel_speed.values * w.inertia).max()
            row.update(wheel_h=float(h), wheel_speed=float(np.abs(ds.wheel_speed.values).max()),
                       wheel_torque=float(np.abs(ds.wheel_torque.values).max()))
        out.append(row)
        print(row, file=sys.stderr)
    return out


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
        turned = np.degrees(_turned(ds.q.values))
        row = {"case": label, "status": ds.attrs["status"], "end": float(ds.attrs.get("stop_time",
                                                                                       ds.attrs["horizon"])),
               "turn_max": float(turned.max()), "turn_end": float(turned[-1]), "margin": float(ds.margin.values.min())}
        if "wheel_speed" in ds:
            hw = (ds.wheel_speed.values * UR5_WHEELS["inertia"]) @ np.asarray(UR5_WHEELS["axes"])
            row.update(wheel_h=float(np.linalg.norm(hw, axis=1).max()),
                       wheel_speed=float(np.abs(ds.wheel_speed.values).max()),
                       wheel_torque=float(np.abs(ds.wheel_torque.values).max()))
        out.append(row)
        print(row, file=sys.stderr)
    return out


def table(rows: list[dict], horizon: float, ur5: list[dict]) -> str:
    lines = [f"P2 nominal, PP-ASTDO, {horizon:g} s asked; the UR5 of `scenarios/ur5_satellite.toml` with PP-ASTDO "
             f"(auto gains) over its 8 s, with three orthogonal wheels (J = {UR5_WHEELS['inertia']:g} kg m², "
             f"{UR5_WHEELS['torque_max']:g} N m, k_p = {UR5_HOLD['kp']:g} N m/rad, k_d = {UR5_HOLD['kd']:g} N m s/rad) "
             "(`python3 tools/wheel_study.py`):", "",
             "| case | status | ran to [s] | base turned, max [°] | at the end [°] | smallest funnel margin logged | "
             "wheel momentum, max [N m s] | wheel speed, max [rad/s] | wheel torque, max [N m] |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows + ur5:
        w = [f"{r[k]:.3g}" if k in r else "—" for k in ("wheel_h", "wheel_speed", "wheel_torque")]
        lines.append(f"| {r['case']} | {r['status']} | {r['end']:.4g} | {r['turn_max']:.3g} | {r['turn_end']:.3g} | "
                     f"{r['margin']:.3g} | {' | '.join(w)} |")
    return "\n".join(lines) + "\n"


def _ended(r: dict) -> str:
    if r["status"] == "ok":
        return f"runs to its end ({r['end']:.4g} s, status ok)"
    return f"stops at {r['end']:.4g} s ({r['status'].replace('_', ' ')})"


def sentence(rows: list[dict], horizon: float) -> str:
    free, _, held = rows
    return (f"With its attitude held by one reaction wheel (`scenarios/p2_wheels.toml`, the controlled-floating mode, "
            f"THEORY §12c) the same run asked for {horizon:g} s {_ended(held)} with the base turned at most "
            f"{held['turn_max']:.2g}° (free floating: {free['turn_max']:.3g}°, "
            f"{free['status'].replace('_', ' ')} at {free['end']:.4g} s); the wheel's momentum peaks at "
            f"{held['wheel_h']:.3g} N m s ([docs/wheels.md](docs/wheels.md)).\n")


def replace_between(text: str, tag: str, body: str) -> str:
    pat = re.compile(rf"(<!-- {tag}:start -->\n).*?(<!-- {tag}:end -->)", re.S)
    if not pat.search(text):
        raise SystemExit(f"no <!-- {tag}:start --> … <!-- {tag}:end --> markers")
    return pat.sub(lambda m: m.group(1) + body + m.group(2), text)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--horizon", type=float, default=400.0)
    ap.add_argument("--check", action="store_true")
    a = ap.parse_args()
    rows, ur5 = runs(a.horizon), ur5_runs()
    changed = False
    for path, tag, body in ((ROOT / "docs/wheels.md", "wheel-study", table(rows, a.horizon, ur5)),
                            (ROOT / "README.md", "wheel-study", sentence(rows, a.horizon))):
        old = path.read_text(encoding="utf-8")
        new = replace_between(old, tag, body)
        if new != old:
            changed = True
            if not a.check:
                path.write_text(new, encoding="utf-8")
                print(f"wrote {path.relative_to(ROOT)}", file=sys.stderr)
    return 1 if a.check and changed else 0


if __name__ == "__main__":
    raise SystemExit(main())
