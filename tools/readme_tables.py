"""The README's robustness and tuning tables, made by the commands they name.

Run from the repository root, with the project's interpreter::

    python3 tools/readme_tables.py                          # every table (it prints how long each took last time)
    python3 tools/readme_tables.py --only robustness-p2,tune
    python3 tools/readme_tables.py --short                  # every command shortened; writes a README copy

Each table is a block of README.md between ``<!-- NAME:start -->`` and ``<!-- NAME:end -->``: the ``ffsm``
commands that make it (a shell block, as a reader copies them), the ffsm version and commit it was measured
at, the table, and each command's values evaluated and wall clock. The script runs every command as the
block shows it, in a work folder (a temporary one unless ``--keep``) holding a link to ``scenarios/`` and
the scenario files the commands name under ``generated/`` (copies of shipped scenarios, each said in the
block), reads what the commands write (``robustness.json``; ``tune.json``) and writes the block from it.

``--short`` runs each command with ``--steps 1``, a short ``--horizon`` and PP-SMC and PP-ASTDO alone where
it names no ``-c`` (robustness), or 2 trials on 2 draws, 4 fresh draws and a short horizon (tune), and writes
the README copy ``WORK/README.md`` instead of README.md (its blocks show the
shortened commands and their numbers), for a test (tests/test_readme.py) to compare with what the commands
wrote.

Before it runs anything it prints how long each table took when the README's numbers were measured (each block
states its commands' wall times).
"""

from __future__ import annotations

import argparse
import json
import math
import re
import subprocess
import sys
import tempfile
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from blocks import replace_block  # noqa: E402
from readme_assets import README, ROOT, ffsm  # noqa: E402

SHORT_HORIZON = "0.2"  # s: --short's horizon for every command


@dataclass
class Command:
    """One ``ffsm`` command of a table, as the README shows it, and the folder it writes (its ``--out``)."""

    args: tuple[str, ...]
    short_horizon: str = SHORT_HORIZON  # --short's horizon (a capture's: past its t_c)

    @property
    def line(self) -> str:
        return "ffsm " + " ".join(self.args)

    @property
    def out(self) -> str:
        return self.args[self.args.index("--out") + 1]

    def shortened(self) -> list[str]:
        """The arguments with few steps, trials and draws and a short horizon (``--short``)."""
        h = self.short_horizon
        short = ({"--steps": "1", "--horizon": h, "-c": "PPSMC,PPASTDO"} if self.args[0] == "robustness"
                 else {"--trials": "2", "--samples": "2", "--verify-samples": "4", "--horizon": h})
        args = list(self.args)
        for flag, value in short.items():
            if flag == "-c" and flag in args:  # the command's own selection kept
                continue
            if flag in args:
                args[args.index(flag) + 1] = value
            else:
                args += [flag, value]
        return args


def cmd(line: str, short_horizon: str = SHORT_HORIZON) -> Command:
    assert line.startswith("ffsm "), line
    return Command(tuple(line.split()[1:]), short_horizon)


# --------------------------------------------------------------------------- scenario copies the commands name


def _xarm7_sweep_ppsmc(data: dict, case) -> None:
    data["controllers"]["PPSMC"] = {"gains": "auto"}


def _knows_plant(data: dict, case) -> None:
    data["controllers"]["PPASTDO"]["knows"] = {"delay": "plant", "actuator_bandwidth": "plant"}


_KNOWS = "with `[controllers.PPASTDO.knows] delay = \"plant\", actuator_bandwidth = \"plant\"`"

#: generated/NAME: (the shipped scenario it copies, the edit, what the README says of it)
GENERATED = {
    "p2_knows.toml": ("p2_uncertain.toml", _knows_plant, f"`scenarios/p2_uncertain.toml` {_KNOWS}"),
    "ur5_knows.toml": ("ur5_satellite.toml", _knows_plant, f"`scenarios/ur5_satellite.toml` {_KNOWS}"),
    "xarm7_knows.toml": ("xarm7_satellite.toml", _knows_plant, f"`scenarios/xarm7_satellite.toml` {_KNOWS}"),
    "xarm7_sweep_ppsmc.toml": ("xarm7_sweep.toml", _xarm7_sweep_ppsmc,
                               "`scenarios/xarm7_sweep.toml` with a `[controllers.PPSMC] gains = \"auto\"` table "
                               "(the shipped file has PP-ASTDO alone)"),
}


def write_generated(work: Path, tables, source: Path = ROOT / "scenarios") -> None:
    """``work/generated/``: the scenario copies of :data:`GENERATED` the ``tables``' commands name, of the files in
    ``source`` (URDF paths made absolute)."""
    from ffsm.scenario.load import load, scenario_text_for

    (work / "generated").mkdir(parents=True, exist_ok=True)
    for name, (shipped, edit, _) in GENERATED.items():
        if not any(f"generated/{name}" in c.line for t in tables for c in t.commands):
            continue
        path = source / shipped
        text = path.read_text(encoding="utf-8")
        case = load(path)
        kinds = list(tomllib.loads(text)["controllers"])
        (work / "generated" / name).write_text(
            scenario_text_for(text, path.parent, kinds, lambda d, e=edit, c=case: e(d, c)), encoding="utf-8")


# --------------------------------------------------------------------------- the tables


@dataclass
class Column:
    header: str
    factor: str
    scale: float = 1.0  # json value × scale = the number shown (a delay in ms)


@dataclass
class Group:
    """Rows of a robustness table: each controller of ``outs[factor][0]``'s study, one row each."""

    label: str  # "" or "UR5, "
    outs: dict  # factor → the --out folders whose boundary fills the cell (joined with "; "), [] = not run


@dataclass
class Table:
    name: str
    commands: list
    intro: str  # what stands before the measured line (the cell's meaning)
    columns: list = field(default_factory=list)
    groups: list = field(default_factory=list)
    after: str = ""  # a shell block that follows the table's commands, not run (e.g. ffsm report)
    suffix: str = ""  # after each row's controller name


LABELS = {"PPSMC": "PP-SMC", "PPASTDO": "PP-ASTDO", "SuperTwisting": "super-twisting (PP-ASTDO's surface, no observer)",
          "TaskSMC": "task-space SMC (no funnel)", "GJMComputedTorque": "GJM computed torque"}

ROBUST_P2 = Table(
    "robustness-p2",
    [cmd("ffsm robustness scenarios/p2_uncertain.toml --factor delay,friction,bandwidth --steps 3 --out robust/p2"),
     cmd("ffsm robustness scenarios/p2_drives.toml --factor stiffness --steps 3 --out robust/p2_drives")],
    "Each cell: the last value kept – the first lost; P2 is the paper's plant with its disturbance, 20 s.",
    [Column("sensor delay (all sensors) [ms]", "delay", 1e3), Column("Coulomb friction [N m]", "friction"),
     Column("actuator bandwidth [Hz]", "bandwidth"), Column("joint stiffness, `p2_drives` [N m/rad]", "stiffness")],
    [Group("", {"delay": ["robust/p2"], "friction": ["robust/p2"], "bandwidth": ["robust/p2"],
                "stiffness": ["robust/p2_drives"]})],
    after="ffsm report robust/p2")

ROBUST_ARMS = Table(
    "robustness-arms",
    [cmd("ffsm robustness scenarios/ur5_satellite.toml -c PPSMC,PPASTDO --factor delay,bandwidth,friction --steps 2 "
         "--out robust/ur5"),
     cmd("ffsm robustness scenarios/xarm7_satellite.toml -c PPSMC,PPASTDO --factor delay,bandwidth,friction --steps 2 "
         "--out robust/xarm7"),
     cmd("ffsm robustness scenarios/ur5_drives.toml -c PPSMC,PPASTDO --factor stiffness --steps 2 "
         "--out robust/ur5_drives")],
    "The shipped 6- and 7-joint arms on their satellites (4 kHz, auto gains). Each cell: the last value kept – "
    "the first lost.",
    [Column("sensor delay (all sensors) [ms]", "delay", 1e3), Column("actuator bandwidth [Hz]", "bandwidth"),
     Column("Coulomb friction [N m]", "friction"),
     Column("joint stiffness, `ur5_drives` [N m/rad at the shoulder; elbow ½, wrists ⅒]", "stiffness")],
    [Group("UR5, ", {"delay": ["robust/ur5"], "bandwidth": ["robust/ur5"], "friction": ["robust/ur5"],
                     "stiffness": ["robust/ur5_drives"]}),
     Group("xArm 7, ", {"delay": ["robust/xarm7"], "bandwidth": ["robust/xarm7"], "friction": ["robust/xarm7"],
                        "stiffness": []})])

ROBUST_KNOWS = Table(
    "robustness-knows",
    [cmd("ffsm robustness generated/p2_knows.toml -c PPASTDO --factor delay,bandwidth --steps 3 --out robust/p2_knows"),
     cmd("ffsm robustness generated/ur5_knows.toml -c PPASTDO --factor delay,bandwidth --steps 2 "
         "--out robust/ur5_knows"),
     cmd("ffsm robustness generated/xarm7_knows.toml -c PPASTDO --factor delay,bandwidth --steps 2 "
         "--out robust/xarm7_knows")],
    "PP-ASTDO told the plant's delay and actuator lag (THEORY §10d: at every value of the study it knows the "
    "value), the studies of the tables above otherwise. Each cell: the last value kept – the first lost.",
    [Column("sensor delay (all sensors) [ms]", "delay", 1e3), Column("actuator bandwidth [Hz]", "bandwidth")],
    [Group("P2, ", {"delay": ["robust/p2_knows"], "bandwidth": ["robust/p2_knows"]}),
     Group("UR5, ", {"delay": ["robust/ur5_knows"], "bandwidth": ["robust/ur5_knows"]}),
     Group("xArm 7, ", {"delay": ["robust/xarm7_knows"], "bandwidth": ["robust/xarm7_knows"]})],
    suffix=" knowing its delay and lag")

#: the tuning table: (the case's words, the command)
TUNE_ROWS = [
    ("xArm 7 sweep at 1 kHz", cmd("ffsm tune generated/xarm7_sweep_ppsmc.toml -c PPSMC --trials 20 --samples 10 "
                                  "--out tune/xarm7_ppsmc")),
    ("P2 sweep, `--objective tv --min-margin auto`",
     cmd("ffsm tune scenarios/p2_sweep.toml -c PPASTDO --objective tv --min-margin auto --trials 30 --samples 20 "
         "--out tune/p2")),
    ("P2 sweep, `--objective tv` (no `--min-margin`)",
     cmd("ffsm tune scenarios/p2_sweep.toml -c PPASTDO --objective tv --trials 30 --samples 20 --out tune/p2_tv")),
    ("xArm 7 capture sweep (targets drawn: mass, inertia, grasp offset, tumble; 12 s at 4 kHz)",
     cmd("ffsm tune scenarios/xarm7_capture_sweep.toml -c PPASTDO --trials 16 --samples 20 --out tune/capture",
         short_horizon="6.3")),  # t_c = 6 s
]
TUNE = Table("tune", [c for _, c in TUNE_ROWS],
             "Each case: the winner (tuned) and the auto gains on the same fresh draws, which no trial saw; the "
             "torque columns over the runs that kept the funnel, of the torque the controller commands (the plant "
             "delivers it clipped at the actuator limits the case names; peak / limit above 1: the gains ask more "
             "than the motor gives; joints in the arm's order).")

TABLES = {t.name: t for t in (ROBUST_P2, ROBUST_ARMS, ROBUST_KNOWS, TUNE)}


# --------------------------------------------------------------------------- numbers → markdown


def num(x: float) -> str:
    """A number as the tables print it: 4 significant digits, a true minus sign."""
    return f"{x:.4g}".replace("e+0", "e").replace("e+", "e").replace("e-0", "e-").replace("-", "−")


def parse_num(s: str) -> float:
    """:func:`num`'s inverse (the test reads the tables back)."""
    return float(s.replace("−", "-"))


def _boundary(study: dict, kind: str, factor: str) -> dict | None:
    return next((b for b in study["boundaries"] if (b["controller"], b["factor"]) == (kind, factor)), None)


def _margin_at(study: dict, kind: str, factor: str, value: float) -> float | None:
    at = [p["worst_margin"] for p in study["points"] if (p["controller"], p["factor"], p["value"]) == (kind, factor,
                                                                                                      value)]
    return at[-1] if at else None


def cell(study: dict, kind: str, col: Column, refusals: dict) -> str:
    """One controller's boundary along ``col.factor`` in ``study`` (robustness.json), in ``col``'s unit; a refusal's
    reason kept in ``refusals`` (the same value and reason for two controllers: one note) and marked by its
    number."""
    b = _boundary(study, kind, col.factor)
    if b is None:
        return "not run"
    h = None if b["held"] is None else num(b["held"] * col.scale)
    f = None if b["failed"] is None else num(b["failed"] * col.scale)
    if b["status"] == "failed_at_benign":
        m = _margin_at(study, kind, col.factor, b["failed"])
        return f"fails at the benign value {f}" + ("" if m is None else f" (margin {num(m)})")
    if b["status"] == "kept_to_limit":
        return f"kept up to the limit {h}"
    text = f"{h}–{f}"
    if b["status"] == "refused":
        for r in b["refused"]:
            key = (Path(study["scenario"]).name, col.factor, num(r["value"] * col.scale), r["reason"])
            refusals.setdefault(key, []).append(LABELS.get(kind, kind))
        text = f"kept up to {h}; {f} refused [{list(refusals).index(key) + 1}]"
    if b["shape"] == "knife_edge":
        text += f" (knife edge: margin {num(b['held_margin'])})"
    elif b["shape"] == "not_monotone":
        text += " (not monotone)"
    return text


def _commit() -> str:
    try:
        sha = subprocess.run(["git", "rev-parse", "--short=10", "HEAD"], cwd=ROOT, capture_output=True, text=True,
                             check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=ROOT,
                               capture_output=True, text=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "no git checkout"
    return f"commit {sha}" + (" with uncommitted changes" if dirty else "")


def _measured(version: str, name: str, short: bool) -> str:
    how = " (`--short`: the commands shortened, as shown; not the README's numbers)" if short else ""
    return (f"Measured at ffsm {version}, {_commit()}, on this project's 2-core machine by "
            f"`python3 tools/readme_tables.py --only {name}`{how}.")


def _commands_block(table: Table, short: bool) -> str:
    """The shell block of the table's commands (``short``: as --short ran them)."""
    lines = ["ffsm " + " ".join(c.shortened()) if short else c.line for c in table.commands]
    block = "```\n" + "\n".join(lines) + "\n```\n"
    gen = [f"`generated/{n}`: {GENERATED[n][2]}" for n in GENERATED if any(f"generated/{n}" in c.line
                                                                            for c in table.commands)]
    if gen:
        block += "\n" + "; ".join(gen) + " — `tools/readme_tables.py` writes it.\n"
    return block


def _walls(table: Table, walls: dict, counts: dict | None = None) -> str:
    parts = []
    for c in table.commands:
        what = f"{counts[c.out]} values, " if counts is not None else ""
        parts.append(f"`{c.out}`: {what}{walls[c.out]:.0f} s wall")
    return "Wall clock of each command (start-up included): " + "; ".join(parts) + "."


def robustness_block(table: Table, studies: dict, walls: dict, short: bool = False) -> str:
    """The block of a robustness table, from each command's robustness.json (``studies``, by --out)."""
    refusals: dict = {}
    lines = ["| " + ("arm, controller" if table.groups[0].label else "P2, controller") + " | "
             + " | ".join(c.header for c in table.columns) + " |", "|---|" + "---|" * len(table.columns)]
    for g in table.groups:
        first = next(outs[0] for outs in g.outs.values() if outs)
        for kind in studies[first]["controllers"]:
            cells = []
            for col in table.columns:
                outs = [o for o in g.outs[col.factor] if kind in studies[o]["controllers"]]
                parts = [cell(studies[o], kind, col, refusals) + ("" if o == g.outs[col.factor][0] else f" (`{o}`)")
                         for o in outs]  # a second study's part names its folder
                cells.append("; ".join(parts) if parts else "not run")
            lines.append(f"| {g.label}{LABELS.get(kind, kind)}{table.suffix} | " + " | ".join(cells) + " |")
    version = studies[table.commands[0].out]["ffsm_version"]
    body = [_commands_block(table, short), table.intro + " " + _measured(version, table.name, short), "", *lines, ""]
    if refusals:
        body += ["Values ffsm refused to run (not a loss of the funnel: the reach of what it integrates or sizes, "
                 "THEORY §12b):", ""]
        for i, ((scen, factor, at, why), kinds) in enumerate(refusals.items(), 1):
            body.append(f"[{i}] `{scen}`, {' and '.join(kinds)}, `{factor}` = {at}: {why}"
                        + ("  " if i < len(refusals) else ""))
        body.append("")
    body.append(_walls(table, walls, {o: len(s["points"]) for o, s in studies.items()}))
    return "\n".join(body) + "\n"


def _peaks(ev: dict, limits: list) -> tuple[str, str]:
    """(each joint's peak |τ| over the kept runs, space-separated; the largest peak/limit and its joint)."""
    peak = ev.get("torque_peak")
    if not peak:
        return "", ""
    shown = " ".join("—" if x is None else num(x) for x in peak)
    ratios = [(x / lim, j) for j, (x, lim) in enumerate(zip(peak, limits, strict=True)) if x is not None and lim]
    if not ratios:
        return shown, "no limit known"
    r, j = max(ratios)
    return shown, f"{num(r)} (joint {j + 1})"


def _ev_cells(ev: dict, limits: list) -> list[str]:
    lo, hi = ev["wilson_95"]
    v = ev["values"]
    rms = [x for x in ev.get("torque_rms") or [] if x is not None]
    def over_kept(name):  # none kept: no torque to state (the objectives' inf)
        return "" if name not in v else num(v[name]) if math.isfinite(v[name]) else "— (no run kept the funnel)"

    return [f"{ev['kept']}/{ev['samples']}", f"[{100 * lo:.1f}, {100 * hi:.1f}] %", num(ev["worst_margin"]),
            over_kept("tv"), over_kept("energy"), *_peaks(ev, limits), num(max(rms)) if rms else ""]


def _limits_text(limits: list) -> str:
    return "none known" if not any(limits) else " ".join("—" if x is None else num(x) for x in limits)


def tune_block(table: Table, results: dict, walls: dict, short: bool = False) -> str:
    """The tuning table's block, from each command's tune.json (``results``, by --out)."""
    lines = ["| case | gains | funnel kept | 95 % Wilson | worst margin | largest TV [N m] | "
             "largest energy [N² m² s] | peak \\|τ\\| per joint [N m] | largest peak / limit | largest RMS τ [N m] |",
             "|---|---|---:|---|---:|---:|---:|---|---:|---:|"]
    words_of = {c.out: w for w, c in TUNE_ROWS}
    for c in table.commands:
        r, words = results[c.out], words_of[c.out]
        limits = r.get("tau_limits") or []
        args = c.shortened() if short else list(c.args)  # as it ran
        case = (f"{LABELS.get(r['controller'], r['controller'])}, {words}, {r['trials']} trials × "
                f"{args[args.index('--samples') + 1]} draws, `{c.out}`; actuator limits "
                f"[N m]: {_limits_text(limits)}")
        if r["tuned_verification"] is None:
            lines.append(f"| {case} | tuned: no trial kept the funnel on every training draw | | | | | | | | |")
        else:
            lines.append(f"| {case} | tuned | " + " | ".join(_ev_cells(r["tuned_verification"], limits)) + " |")
        auto = r.get("auto_label") or ("auto (refused by auto)" if r["auto_refused"] else "auto")
        lines.append(f"| | {auto} | " + " | ".join(_ev_cells(r["auto_verification"], limits)) + " |")
    samples = sorted({r["auto_verification"]["samples"] for r in results.values()})
    version = results[table.commands[0].out]["ffsm_version"]
    return "\n".join([_commands_block(table, short),
                      f"{table.intro} Fresh draws per case: {', '.join(map(str, samples))}. "
                      + _measured(version, table.name, short), "", *lines, "", _walls(table, walls)]) + "\n"


# --------------------------------------------------------------------------- running


def stated_walls(text: str) -> dict:
    """Each table's commands' wall times as the README states them (``--out``: seconds)."""
    out = {}
    for name in TABLES:
        m = re.search(rf"<!-- {name}:start -->\n(.*?)<!-- {name}:end -->", text, re.S)
        for o, s in re.findall(r"`([^`]+)`: (?:\d+ values, )?(\d+) s wall", m.group(1) if m else ""):
            out[o] = float(s)
    return out


def estimate(names: list[str], text: str) -> str:
    walls = stated_walls(text)
    lines, total = [], 0.0
    for n in names:
        known = [walls[c.out] for c in TABLES[n].commands if c.out in walls]
        unknown = [c.out for c in TABLES[n].commands if c.out not in walls]
        total += sum(known)
        lines.append(f"  {n}: about {sum(known) / 60:.0f} min" + (f" (+ {', '.join(unknown)}: no time stated)"
                                                                   if unknown else ""))
    return ("estimated from the README's stated wall times (full commands; --short takes a small part):\n"
            + "\n".join(lines) + f"\n  total: about {total / 60:.0f} min")


def run_table(table: Table, work: Path, short: bool) -> str:
    """Run the table's commands in ``work`` and return its README block."""
    walls, outputs = {}, {}
    for c in table.commands:
        args = c.shortened() if short else list(c.args)
        # as the README shows it (its progress lines captured); a search that found no gains is an answer
        walls[c.out] = ffsm(*args, cwd=work, outcome="no trial kept the funnel on every training draw"
                            if c.args[0] == "tune" else None)
        kind = "robustness.json" if c.args[0] == "robustness" else "tune.json"
        outputs[c.out] = json.loads((work / c.out / kind).read_text(encoding="utf-8"))
    if table.commands[0].args[0] == "tune":
        return tune_block(table, outputs, walls, short)
    return robustness_block(table, outputs, walls, short)


def main(argv: list[str] | None = None) -> Path:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--only", help=f"comma-separated tables to regenerate: {', '.join(TABLES)}")
    ap.add_argument("--short", action="store_true",
                    help="every command shortened; writes WORK/README.md, not README.md")
    ap.add_argument("--keep", type=Path, help="the work folder (default: a temporary one)")
    args = ap.parse_args(argv)
    names = [n.strip() for n in args.only.split(",")] if args.only else list(TABLES)
    for n in names:
        if n not in TABLES:
            sys.exit(f"--only {n}: no such table; expected one of {', '.join(TABLES)}")
    text = README.read_text(encoding="utf-8")
    print(estimate(names, text), file=sys.stderr)
    work = args.keep or Path(tempfile.mkdtemp(prefix="ffsm-tables-"))
    work.mkdir(parents=True, exist_ok=True)
    if not (work / "scenarios").exists():
        (work / "scenarios").symlink_to(ROOT / "scenarios")
    write_generated(work, [TABLES[n] for n in names])
    for n in names:
        text = replace_block(text, n, run_table(TABLES[n], work, args.short), where="README.md")
    target = work / "README.md" if args.short else README
    target.write_text(text, encoding="utf-8")
    print(f"{target} written ({', '.join(names)}); the commands' outputs are in {work}", file=sys.stderr)
    return target


if __name__ == "__main__":
    main()
