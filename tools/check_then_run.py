"""Does ``ffsm check``'s "ok" hold on the plant the scenario declares? For each case: ``ffsm check FILE -c K``, then,
for each controller the check accepted, ``ffsm run FILE -c K`` (its sized gains, kept by the check), and the run's
verdict. A row "accepted, then lost" is a defect of the verification (THEORY §10c step 4, "The declared plant").

The cases: the shipped scenarios with real-arm features added as a user would (each value inside what THEORY §12b
calls typical), and three arms ffsm does not ship (example-robot-data's UR10, Kinova Jaco 2 and Unitree Z1 on the
UR5 scenario's satellite and task) with drives, friction, a sensor delay and an actuator lag.

    python3 tools/check_then_run.py                 # every case; writes the table into docs/gains.md
    python3 tools/check_then_run.py --only ur10,p2   # the cases whose name contains one of these

Each case's scenario, the two commands' output and verdicts are kept in ``--work`` (default
``check_then_run/``), with the commit they were measured at, so a case already done at this commit is not run
again. The table holds every case measured in ``--work`` and names the commit of each and the cases not measured.
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import tomllib
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))  # tools/erd.py, beside this script
from erd import example_robot_data  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SCEN = ROOT / "scenarios"
DOC = ROOT / "docs" / "gains.md"
BEGIN, END = "<!-- check-then-run: begin -->", "<!-- check-then-run: end -->"
KINDS = ("PPSMC", "PPASTDO")


def _toml(value) -> str:
    if isinstance(value, dict):
        return "{ " + ", ".join(f"{k} = {_toml(v)}" for k, v in value.items()) + " }"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    if isinstance(value, str):
        return json.dumps(value)
    return repr(value)


def with_tables(src: Path, tables: dict[str, dict], replace: dict[str, str] | None = None) -> str:
    """The text of ``src`` with each ``[TABLE]`` of ``tables`` appended (a table ``src`` has is refused: add
    only new ones), its relative URDF path made absolute, and each ``replace`` line substituted."""
    text = src.read_text(encoding="utf-8")
    have = tomllib.loads(text)
    for line_from, line_to in (replace or {}).items():
        if line_from not in text:
            raise SystemExit(f"{src}: has no line {line_from!r}")
        text = text.replace(line_from, line_to, 1)
    urdf = have.get("model", {}).get("urdf")
    if urdf and not Path(urdf).is_absolute():
        text = text.replace(f'urdf = "{urdf}"', f'urdf = "{(src.parent / urdf).resolve()}"', 1)
    for name, fields in tables.items():
        head, _, sub = name.partition(".")
        if sub in have.get(head, {}):
            raise SystemExit(f"{src}: already has [{name}]")
        text += f"\n[{name}]\n" + "".join(f"{k} = {_toml(v)}\n" for k, v in fields.items())
    return text


def cases() -> dict[str, tuple[str, str]]:
    """name → (what was added, scenario text)."""
    out = {
        "ur5_drives": ("as shipped", with_tables(SCEN / "ur5_drives.toml", {})),
        "ur5_drives+friction": ("+ friction 0.2/0.3 N m (ε 1e-2)", with_tables(SCEN / "ur5_drives.toml", {
            "plant.friction": {"coulomb": 0.2, "static": 0.3, "smoothing": 1e-2}})),
        "ur5_satellite+delay+lag": ("+ 1 ms sensor delay (4 samples), 50 Hz actuator", with_tables(
            SCEN / "ur5_satellite.toml", {"plant.latency": {"encoders": 0.001, "base": 0.001, "tool": 0.001},
                                          "plant.actuators": {"bandwidth": 50.0}})),
        "p2_drives+friction+delay+lag": ("+ friction 0.3/0.45 N m, 2 ms delay on all sensors, 30 Hz actuator",
                                         with_tables(SCEN / "p2_drives.toml", {
                                             "plant.friction": {"coulomb": 0.3, "static": 0.45},
                                             "plant.latency": {"encoders": 0.002, "base": 0.002, "tool": 0.002},
                                             "plant.actuators": {"bandwidth": 30.0}})),
        "xarm7_satellite+drives+friction+delay+lag": (
            "+ K 5e4 (B 0.01), friction 0.1/0.15 N m, 1 ms delay, 30 Hz actuator", with_tables(
                SCEN / "xarm7_satellite.toml", {
                    "plant.joints": {"stiffness": 5e4, "rotor_inertia": 1e-6, "gear_ratio": 100.0},
                    "plant.friction": {"coulomb": 0.1, "static": 0.15},
                    "plant.latency": {"encoders": 0.001, "base": 0.001, "tool": 0.001},
                    "plant.actuators": {"bandwidth": 30.0}})),
    }
    erd = example_robot_data()
    if erd is None:
        return out
    arms = {"ur10": ("ur_description/urdf/ur10_robot.urdf", "tool0", [0.0, -1.2, 1.57, -1.9, -1.57, 0.0]),
            "jaco2": ("kinova_description/robots/kinova.urdf", "j2s6s200_end_effector",
                      [0.0, 2.9, 1.3, -2.07, 1.4, 0.0]),
            "z1": ("z1_description/urdf/z1.urdf", "link06", [0.0, 1.2, -1.0, -0.3, 0.0, 0.0, 0.0])}
    src = SCEN / "ur5_satellite.toml"
    for name, (urdf, tool, theta) in arms.items():
        text = with_tables(src, {"plant.joints": {"stiffness": 5e4, "rotor_inertia": 1e-6, "gear_ratio": 100.0},
                                 "plant.friction": {"coulomb": 0.1, "static": 0.15},
                                 "plant.latency": {"encoders": 0.00025, "base": 0.00025, "tool": 0.00025},
                                 "plant.actuators": {"bandwidth": 50.0}},
                           {'tools = { tool = "tool0" }': f'tools = {{ tool = "{tool}" }}',
                            "theta = [0.0, -1.2, 1.57, -1.9, -1.57, 0.0]": f"theta = {_toml(theta)}"})
        text = re.sub(r'urdf = "[^"]*"', f'urdf = "{erd / urdf}"', text, count=1)
        text = re.sub(r"phase = \[[^\]]*\]", f"phase = {_toml([0.4 * j for j in range(len(theta))])}", text, count=1)
        text = text.replace('name = "ur5_satellite"', f'name = "{name}_satellite"', 1)
        out[name] = (f"{name} (not shipped) on the UR5's satellite and task: K 5e4, friction 0.1/0.15 N m, "
                     "one-sample delay, 50 Hz actuator", text)
    return out


def _ffsm(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "ffsm.cli", *args], capture_output=True, text=True)


def run_case(name: str, text: str, work: Path) -> dict:
    folder = work / name
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "scenario.toml"
    done = folder / "verdict.json"
    if done.exists() and path.exists() and path.read_text(encoding="utf-8") == text:
        kept = json.loads(done.read_text(encoding="utf-8"))
        if kept.get("_commit") == _commit():
            return kept
    path.write_text(text, encoding="utf-8")
    kinds = [k for k in KINDS if k in tomllib.loads(text).get("controllers", {})]
    verdict = {}
    for kind in kinds:
        chk = _ffsm("check", str(path), "-c", kind)
        (folder / f"check_{kind}.txt").write_text(chk.stdout + chk.stderr, encoding="utf-8")
        lines = (chk.stdout + chk.stderr).splitlines()
        row = {"check": "ok" if chk.returncode == 0 else "refused", "check_line": next(
            (ln.strip() for ln in lines if ln.strip().startswith((f"{kind}:", "ffsm: error"))), "")}
        if chk.returncode == 0:
            out = folder / kind
            run = _ffsm("run", str(path), "-c", kind, "--out", str(out), "--no-figures")
            (folder / f"run_{kind}.txt").write_text(run.stdout + run.stderr, encoding="utf-8")
            row.update(_run_verdict(out))
        verdict[kind] = row
    verdict["_commit"] = _commit()
    done.write_text(json.dumps(verdict, indent=1), encoding="utf-8")
    return verdict


def stored(name: str, text: str, work: Path) -> dict | None:
    """A case's verdicts kept in ``work`` for this very scenario text (at whatever commit), or None."""
    folder = work / name
    done, path = folder / "verdict.json", folder / "scenario.toml"
    if done.exists() and path.exists() and path.read_text(encoding="utf-8") == text:
        return json.loads(done.read_text(encoding="utf-8"))
    return None


def _commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short=10", "HEAD"], cwd=ROOT, capture_output=True, text=True,
                              check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "no git checkout"


def _run_verdict(out: Path) -> dict:
    metrics = out / "metrics.json"
    if not metrics.exists():
        return {"run": "no result"}
    m = json.loads(metrics.read_text(encoding="utf-8"))
    viol = m.get("violation") or {}
    return {"run": m.get("status"), "margin": m.get("funnel_margin"), "left_at": viol.get("time"),
            "component": viol.get("component")}


def _cell(row: dict) -> str:
    if row["check"] != "ok":
        return "refused before the run"
    if row.get("run") == "ok":
        return f"ok → kept, margin {row['margin']:.3g}"
    where = f" at {row['left_at']:.3g} s ({row['component']})" if row.get("left_at") is not None else ""
    return f"**ok → {row.get('run')}{where}**"


def table(results: dict[str, tuple[str, dict]], missing: list[str]) -> str:
    head = ("| case | features | PP-SMC: check → run | PP-ASTDO: check → run | at commit |\n"
            "|---|---|---|---|---|\n")
    body = "".join(f"| `{name}` | {added} | {_cell(v['PPSMC']) if 'PPSMC' in v else '—'} | "
                   f"{_cell(v['PPASTDO']) if 'PPASTDO' in v else '—'} | {v.get('_commit', '?')} |\n"
                   for name, (added, v) in results.items())
    rows = [r for _, v in results.values() for k, r in v.items() if k in KINDS]
    lost = sum(1 for r in rows if r["check"] == "ok" and r.get("run") != "ok")
    tail = f" Not measured yet: {', '.join(f'`{n}`' for n in missing)}." if missing else ""
    return head + body + f"\n\"Check ok, then lost\": {lost} of {len(rows)} checked.{tail}\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", default=None, help="comma-separated parts of case names")
    ap.add_argument("--work", type=Path, default=ROOT / "check_then_run")
    a = ap.parse_args(argv)
    wanted = None if a.only is None else [w.strip() for w in a.only.split(",")]
    results, missing = {}, []
    for name, (added, text) in cases().items():
        if wanted is None or any(w in name for w in wanted):
            print(f"{name}: checking and running …", file=sys.stderr, flush=True)
            results[name] = (added, run_case(name, text, a.work))
            print(f"{name}: {json.dumps(results[name][1])}", file=sys.stderr, flush=True)
        elif (kept := stored(name, text, a.work)) is not None:
            results[name] = (added, kept)
        else:
            missing.append(name)
    md = table(results, missing)
    print(md)
    doc = DOC.read_text(encoding="utf-8")
    i, j = doc.index(BEGIN) + len(BEGIN), doc.index(END)
    DOC.write_text(doc[:i] + "\n" + md + doc[j:], encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
