"""Pages to share: the 3-D replay of one run (``ffsm view``) and the report of a study or sweep folder
(``ffsm report``), each one self-contained HTML file.

A ``result.nc`` holds the scenario's text in its attributes (API.md "Results"), so
the plant whose q was logged is rebuilt from it — for a sweep sample, with the
sample's draws (:func:`ffsm.sweep.sample_case`) — and with it the link geometry:
the URDF's visuals where they load, capsules otherwise (:mod:`ffsm.results.visuals`).
A result whose scenario cannot be rebuilt (no scenario text, a URDF that moved) is
still replayed: the base and the tool joined by a stick, with a note saying why.
The HTML is written by :mod:`ffsm.results.view` and :mod:`ffsm.results.report`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import xarray as xr

from .errors import FfsmError

#: variables a result must have to be replayed
REPLAY_VARIABLES = ("q", "tool_position", "tool_quaternion")


@dataclass
class RunModel:
    """What a result's scenario gives the replay: the plant, what to draw on it, the desired attitude."""

    model: object | None = None
    shapes: object | None = None
    desired_rotation: object | None = None
    notes: list[str] = field(default_factory=list)


@dataclass
class Looks:
    """How a replay draws the arm: ``package_path`` searched first for the URDF's ``package://`` meshes
    (:func:`ffsm.results.visuals.find_package`), ``meshes=False`` for capsules only; ``say`` is told one line
    per replay saying which meshes were found where."""

    package_path: Sequence[str | Path] = ()
    meshes: bool = True
    say: Callable[[str], None] | None = None


def read_run(path) -> xr.Dataset:
    """A stored result for display, or :class:`FfsmError` (one line) if it is missing, unreadable or not a
    run's result."""
    from ._files import checked
    from .results import read_result

    path = Path(path)
    if not path.exists() and not path.is_symlink():
        raise FfsmError(f"{path}: file does not exist")
    if path.is_dir():
        inside = " (the result.nc in it?)" if (path / "result.nc").is_file() else ""
        raise FfsmError(f"{path}: is a folder, expected a result.nc file{inside}")
    checked(path, "a result.nc file", limit=None)
    try:
        ds = read_result(path)
    except (OSError, ValueError, RuntimeError) as exc:
        raise FfsmError(f"{path}: not a readable result file ({type(exc).__name__}: truncated or not netCDF?)") \
            from None
    missing = [v for v in REPLAY_VARIABLES if v not in ds]
    if missing or "time" not in ds.coords:
        raise FfsmError(f"{path}: not a run's result (no variable {(missing or ['time'])[0]!r}; expected the "
                        "result.nc that ffsm run writes)")
    if ds.sizes["time"] == 0:
        raise FfsmError(f"{path}: the run stopped before its first sample: nothing to replay")
    for name in ("time", *REPLAY_VARIABLES):
        a = np.asarray(ds[name].values, float)
        bad = ~np.isfinite(a.reshape(a.shape[0], -1)).all(axis=1) if a.size else np.zeros(0, bool)
        if bad.any():
            k = int(np.argmax(bad))
            raise FfsmError(f"{path}: {name} is not finite at sample {k} (t = {float(ds['time'].values[k]):g} s): "
                            "not a run ffsm wrote (a run keeps only its finite samples)")
    return ds


def checked_name(value, what: str, source: Path) -> str:
    """A case or controller name read from a file (a summary.csv, a sweep.parquet), checked before a path is made
    of it: a controller ffsm has, a case a single folder name (no ``/``, ``\\`` or ``..``). A page reads and writes
    only under names that passed here, whatever the file says."""
    from .control import CONTROLLERS

    text = "" if value is None else str(value)
    if what == "controller":
        if text not in CONTROLLERS:
            raise FfsmError(f"{source}: controller {text!r} is not one of ffsm's controllers "
                            f"({', '.join(CONTROLLERS)}); expected the file ffsm wrote")
    elif not text or text in (".", "..") or any(c in text for c in "/\\\0"):
        raise FfsmError(f"{source}: {what} {text!r} cannot be a folder's name (a run's folder is named after it); "
                        "expected a name without '/', '\\' or '..'")
    return text


def run_anchor(case: str, controller: str) -> str:
    """The id of a run's section in a report: letters, digits, '-' and '_' as they are, any other character as
    ``~HEX.``, so that every name gives its own id and a link to it needs no escaping beyond the page's."""
    return "run-" + "".join(ch if ch.isascii() and (ch.isalnum() or ch in "-_") else f"~{ord(ch):x}."
                            for ch in f"{case}/{controller}")


def _base_dirs(ds: xr.Dataset, result_path: Path | None) -> list[Path]:
    """Where the scenario's relative paths (its URDF) may resolve: the scenario's folder as recorded (absolute,
    ``scenario_dir``; then the source's folder, as older results record only that), then the result's folder and
    its parents."""
    dirs = [Path(str(ds.attrs["scenario_dir"]))] if ds.attrs.get("scenario_dir") else []
    src = ds.attrs.get("scenario_source")
    if src and not str(src).startswith("<"):
        dirs.append(Path(str(src)).parent)
    if result_path is not None:
        here = Path(result_path).resolve().parent
        dirs += [here, *here.parents][:5]
    return dirs or [Path(".")]


def run_model(ds: xr.Dataset, result_path=None, looks: Looks | None = None) -> RunModel:
    """Rebuild the plant of a stored run from the scenario text in its attributes (module docstring)."""
    from .results.visuals import stick_shapes, urdf_shapes
    from .scenario import build

    a = ds.attrs
    text = a.get("scenario")
    if not text:
        return RunModel(notes=["the result holds no scenario, so no model: the base and the tool are drawn, "
                               "joined by a stick"])
    source = str(a.get("scenario_source", "<scenario>"))
    seed = int(a["seed"]) if "seed" in a and "sweep_sample" not in a else None
    case, error = None, None
    for base_dir in _base_dirs(ds, result_path):
        try:
            case = build(str(text), source, base_dir, seed=seed)
            break
        except FfsmError as exc:  # the note names the first folder's failure: the scenario's own
            error = error or str(exc).splitlines()[0]
    if case is None:
        return RunModel(notes=[f"the model could not be rebuilt ({error}): the base and the tool are drawn, "
                               "joined by a stick"])
    if "sweep_sample" in a:
        from .sweep import plan_of, sample_case

        try:
            case = sample_case(case, plan_of(case, int(a["sweep_seed"])), int(a["sweep_sample"]))
        except (FfsmError, KeyError, ValueError) as exc:
            return RunModel(notes=[f"the sweep sample's plant could not be rebuilt ({str(exc).splitlines()[0]}): "
                                   "the base and the tool are drawn, joined by a stick"])
    plant = case.plant
    joints = [str(j) for j in ds["joint"].values] if "joint" in ds.coords else None
    if joints is not None and joints != list(plant.joint_names):
        return RunModel(notes=[f"the scenario's model has joints {plant.joint_names}, the result {joints}: "
                               "drawn without the model (base and tool joined by a stick)"])
    urdf = case.scenario.model.urdf
    if urdf:
        path = Path(urdf)
        looks = looks or Looks()
        shapes = urdf_shapes(plant, path if path.is_absolute() else case.base_dir / path,
                             package_path=looks.package_path, meshes=looks.meshes)
        line = shapes.mesh_summary() if looks.meshes else None
        if line and looks.say is not None:
            looks.say(line)
    else:
        from .results.visuals import Shapes

        shapes = Shapes(stick_shapes(plant))
    traj = case.trajectory
    return RunModel(plant, shapes, lambda times: traj.sample_many(np.asarray(times, float))[0][:, :3, :3],
                    list(shapes.notes))


def run_payload(ds: xr.Dataset, result_path=None, looks: Looks | None = None, **kw) -> dict:
    """The replay data of a stored run, with its rebuilt plant (or a stick, and a note saying why)."""
    from .results.view import replay_payload

    rm = run_model(ds, result_path, looks)
    return replay_payload(ds, rm.model, rm.shapes, desired_rotation=rm.desired_rotation, notes=rm.notes, **kw)


def view(result, out=None, *, max_frames: int = 1000, looks: Looks | None = None) -> Path:
    """Write the replay page of ``result`` (a result.nc) at ``out`` (default: view.html beside it)."""
    from .results.view import write_view

    result = Path(result)
    ds = read_run(result)
    target = Path(out) if out is not None else result.parent / "view.html"
    if target.is_dir():
        target = target / "view.html"
    return write_view(run_payload(ds, result, looks, max_frames=max_frames), target)


# --------------------------------------------------------------------------- reports

#: a run's figures in the report, in this order (those that exist), with their captions
RUN_FIGURES = (("errors", "tracking error in its funnel"), ("path", "tool path (x-y)"), ("torques", "joint torques"),
               ("base", "base drift"), ("surface", "switching surface"), ("disturbance", "lumped disturbance"),
               ("observer_error", "observer error"), ("alpha", "adaptive observer gain"))


def report(folder, out=None, *, replays: Sequence[str] | None = None, max_frames: int = 600,
           looks: Looks | None = None) -> Path:
    """Write ``report.html`` of a study folder (``ffsm reproduce``, ``ffsm run``), a sweep folder or a robustness
    folder (``ffsm robustness``).

    ``replays``: the runs replayed in 3-D, as ``CASE/CONTROLLER`` (a study) or
    ``SAMPLE/CONTROLLER`` (a sweep's kept runs), ``"all"``, or ``"none"``; by default
    a study replays the runs that have an animation (else its first run) and a
    sweep the worst kept run of each controller. ``looks``: how the replays draw the
    arm (:class:`Looks`). Raises :class:`FfsmError` (one line) for a folder that is neither.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise FfsmError(f"{folder}: not a folder")
    if (folder / "robustness.json").is_file():
        body, title, has_replays = _robustness_report(folder)
    elif (folder / "sweep.parquet").is_file():
        body, title, has_replays = _sweep_report(folder, replays, max_frames, looks)
    elif (folder / "summary.csv").is_file() or (folder / "result.nc").is_file():
        body, title, has_replays = _study_report(folder, replays, max_frames, looks)
    else:
        raise FfsmError(f"{folder}: not a study, sweep or robustness folder (no summary.csv, result.nc, sweep.parquet "
                        "or robustness.json in it)")
    from .results.io import atomic_path
    from .results.report import report_page

    target = Path(out) if out is not None else folder / "report.html"
    if target.is_dir():
        target = target / "report.html"
    with atomic_path(target) as tmp:
        Path(tmp).write_text(report_page(title, body, replays=has_replays), encoding="utf-8")
    return target


def _header(title: str, lines: Sequence[str]) -> str:
    import datetime

    from . import __version__
    from .results.report import esc

    when = datetime.datetime.now().strftime("%Y-%m-%d %H:%M")
    meta = " · ".join([*lines, f"written {when} by ffsm {__version__}"])
    return f"<h1>{esc(title)}</h1><p class=\"meta\">{esc(meta)}</p>"


def _attrs(path: Path) -> dict:
    """A result's attributes without reading its arrays (or {} if it cannot be opened)."""
    from .results.io import netcdf_engines

    for engine in netcdf_engines() or [None]:
        try:
            with xr.open_dataset(path, engine=engine, decode_times=False, decode_timedelta=False) as d:
                return dict(d.attrs)
        except (OSError, ValueError, RuntimeError):
            continue
    return {}


SHIPPED = ", shipped with ffsm"  # after a shipped scenario's name, as a page shows it (shown_path)


def shown_path(path, folder) -> str:
    """A file as a page shows it: relative to the page's folder (``../scenarios/p2.toml``), one of ffsm's shipped
    scenarios by its name there, never the absolute path of someone's folders (the page is shared)."""
    import os

    from .study import SCENARIO_DIR

    text = str(path)
    if not text or text.startswith("<"):
        return text
    p = Path(text).resolve()
    if p.parent == SCENARIO_DIR.resolve():
        return f"scenarios/{p.name}{SHIPPED}"
    try:
        return Path(os.path.relpath(p, Path(folder).resolve())).as_posix()
    except ValueError:  # another drive
        return p.name


def recorded_scenario(texts, source: str | None, digest, digest_of, folder: Path) -> tuple[str | None, str]:
    """(the scenario text a page shows, '') or (None, a note saying why none). A page is shared, so it shows
    only what its folder records: the first of ``texts`` that is a text (an iterable, read lazily), else the
    file ``source`` names when ``digest_of(its text)`` equals the ``digest`` the folder records. A file the
    folder only names is never shown (its json may name any file: ``/etc/passwd``)."""
    from ._files import read_text

    for text in texts:
        if isinstance(text, str) and text:
            return text, ""
    if not isinstance(source, str) or not source:
        return None, "the folder records no scenario"
    shown = shown_path(source, folder)
    if not isinstance(digest, str) or not digest:
        return None, (f"the folder records neither the scenario's text nor its hash, so the file it names "
                      f"({shown}) is not shown")
    try:
        text = read_text(source, "a scenario file (TOML)")
    except FfsmError:
        return None, f"scenario text not found ({shown})"
    try:
        same = digest_of(text) == digest
    except FfsmError:  # not even a scenario
        same = False
    if not same:
        return None, f"{shown} is not the scenario the folder records (its hash differs), so it is not shown"
    return text, ""


def _replay_html(result: Path, label: str, element_id: str, max_frames: int, open_: bool,
                 looks: Looks | None = None) -> str:
    from .results.report import note
    from .results.view import replay_block

    try:
        ds = read_run(result)
        payload = run_payload(ds, result, looks, max_frames=max_frames)
    except (FfsmError, ValueError) as exc:
        return note(f"{label}: no replay ({str(exc).splitlines()[0]})")
    return replay_block(element_id, payload, open_=open_, summary=f"3-D replay: {label}")


def _scenarios(runs: Sequence[tuple[str, Path]], folder: Path) -> str:
    """The scenario text of each case, from the first of its results that holds it; its file relative to
    ``folder``."""
    from .results.report import scenario_block

    seen, parts = set(), []
    for case, path in runs:
        if case in seen:
            continue
        a = _attrs(path)
        if a.get("scenario"):
            seen.add(case)
            source = str(a.get("scenario_source", ""))
            parts.append(scenario_block(case, str(a["scenario"]), shown_path(source, folder) if source else None))
    return "".join(parts)


def _study_report(folder: Path, replays, max_frames: int, looks: Looks | None = None) -> tuple[str, str, bool]:
    import csv
    import io

    from ._files import read_text
    from .results.metrics import SUMMARY_COLUMNS, unit_of
    from .results.report import esc, figure, note, table
    from .study import case_folder, run_folder

    rows: list[dict] = []
    if (folder / "summary.csv").is_file():
        source = folder / "summary.csv"
        text = read_text(source, "a study's summary.csv (UTF-8 text)")
        try:
            reader = csv.DictReader(io.StringIO(text, newline=""))
            rows = list(reader)
        except csv.Error as exc:
            raise FfsmError(f"{source}: not a CSV table ({exc}), expected the summary.csv ffsm writes") from None
        lacking = [c for c in ("case", "controller", "status") if c not in (reader.fieldnames or [])]
        if lacking:
            have = ", ".join(reader.fieldnames or []) or "none"
            raise FfsmError(f"{source}: no column {lacking[0]!r} (columns: {have}); expected the summary.csv ffsm "
                            "writes")
        n_cases = len({r["case"] for r in rows})
        for r in rows:  # every path the page reads or writes is made of names checked here
            if n_cases > 1:  # then each case has its folder (ffsm.study.case_folder)
                r["case"] = checked_name(r["case"], "case", source)
            r["controller"] = checked_name(r["controller"], "controller", source)
        runs = [(r["case"], r["controller"], run_folder(folder, r["case"], r["controller"], n_cases)) for r in rows]
    else:  # one run of `ffsm run`
        a = _attrs(folder / "result.nc")
        case, kind = str(a.get("case", folder.name)), str(a.get("controller", "run"))
        runs = [(case, kind, folder)]
        rows = [_single_row(folder, case, kind)]
    if not runs:
        raise FfsmError(f"{folder / 'summary.csv'}: no runs in it")
    kept = [(c, k, d) for c, k, d in runs if (d / "result.nc").is_file()]
    if not kept:
        raise FfsmError(f"{folder}: summary.csv names {len(runs)} runs but none has its result.nc "
                        f"(expected e.g. {runs[0][0]}/{runs[0][1]}/result.nc)")
    chosen = _chosen(kept, replays, lambda c, k, d: f"{c}/{k}", default=[
        (c, k, d) for c, k, d in kept if (d / "animation.gif").is_file()] or kept[:1])
    cases = list(dict.fromkeys(c for c, _, _ in runs))
    parts = [_header(f"Study: {folder.resolve().name}", [f"{len(cases)} case(s): {', '.join(cases)}",
                                                         f"{len(runs)} runs"])]
    parts.append("<h2>Scenarios</h2>" + (_scenarios([(c, d / "result.nc") for c, _, d in kept], folder)
                                         or note("no result holds its scenario text")))
    cols = [c for c in SUMMARY_COLUMNS if rows and c in rows[0]] + \
        [c for c in (rows[0] if rows else {}) if c not in SUMMARY_COLUMNS]
    numeric = [c for c in cols if c not in ("case", "controller", "status")]
    anchors = {i: f"#{run_anchor(r['case'], r['controller'])}" for i, r in enumerate(rows)}  # table() escapes
    parts.append("<h2>Summary</h2><p class=\"meta\">One row per run; per-component metrics reduced to their "
                 "worst component (THEORY §14). Click a header to sort; a case links to the run's figures.</p>")
    summary = table(cols, rows, numeric=numeric, units={c: unit_of(c) for c in cols}, links=anchors,
                    bad=lambda r: r.get("status") != "ok", cls="summary")
    parts.append(summary)
    key = figure(folder / "key_figure.png", "key figure: normalized error e/ρ of every controller, uncertain case")
    comps = "".join(figure(case_folder(folder, c, len(cases)) / "comparison.png",
                           f"{c}: every controller's error in the funnel") for c in cases)
    if key or comps:
        parts.append("<h2>Key figures</h2>" + key + comps)
    if chosen:
        parts.append("<h2>3-D replay</h2>")
        parts += [_replay_html(d / "result.nc", f"{c} / {k}", f"replay-{j}", max_frames, open_=(j == 0),
                               looks=looks)
                  for j, (c, k, d) in enumerate(chosen)]
    parts.append("<h2>Runs</h2>")
    for c, k, d in runs:
        status = next((r.get("status", "") for r in rows if r["case"] == c and r["controller"] == k), "")
        figs = "".join(figure(d / f"{name}.png", cap, lazy=True) for name, cap in RUN_FIGURES)
        parts.append(f'<details id="{esc(run_anchor(c, k))}"><summary>{esc(c)} / {esc(k)} — {esc(status)}</summary>'
                     f'<div class="figs">{figs or note("no figures in " + shown_path(d, folder))}</div></details>')
    return "".join(parts), f"ffsm study report: {folder.resolve().name}", bool(chosen)


def _single_row(folder: Path, case: str, kind: str) -> dict:
    from ._files import read_json
    from .results.metrics import summary_row

    path = folder / "metrics.json"
    if not path.exists():  # a run whose metrics were not written: its status, from the result
        return {"case": case, "controller": kind, "status": _attrs(folder / "result.nc").get("status", "")}
    m = read_json(path, "the metrics.json ffsm run writes")  # a broken one is refused, not read as no metrics
    try:
        return summary_row(case, kind, m)
    except (KeyError, TypeError, ValueError) as exc:
        raise FfsmError(f"{path}: not the metrics ffsm run writes ({type(exc).__name__}: {exc})") from None


def _chosen(items, replays, name, default):
    if replays is None:
        return default
    wanted = [r for r in replays if r]
    if wanted == ["none"]:
        return []
    if wanted == ["all"]:
        return list(items)
    names = {name(*it): it for it in items}
    unknown = [w for w in wanted if w not in names]
    if unknown:
        raise FfsmError(f"--replay {unknown[0]!r}: no such run with its result.nc (runs: "
                        f"{', '.join(list(names)[:8])}{', …' if len(names) > 8 else ''})")
    return [names[w] for w in wanted]


def _sweep_report(folder: Path, replays, max_frames: int, looks: Looks | None = None) -> tuple[str, str, bool]:
    import pandas as pd

    from ._files import checked
    from .results.report import esc, figure, note, scenario_block, table
    from .stored import SweepManifest, read_stored
    from .sweep import controller_stats, worst_samples
    from .sweep.store import SCENARIO_COPY

    table_path = checked(folder / "sweep.parquet", "a sweep's table (Parquet)", limit=None)
    try:
        df = pd.read_parquet(table_path)
    except (OSError, ValueError, ArithmeticError) as exc:
        raise FfsmError(f"{table_path}: not readable ({type(exc).__name__})") from None
    if df.empty or "controller" not in df or "sample" not in df:
        raise FfsmError(f"{table_path}: no rows (expected the sweep.parquet ffsm sweep writes)")
    if df["sample"].dtype.kind not in "iu" or int(df["sample"].min()) < 0:
        raise FfsmError(f"{table_path}: column 'sample' holds {df['sample'].dtype} values from "
                        f"{df['sample'].min()!r}, expected sample numbers ≥ 0")
    # every path the page reads or writes is made of names checked here, never of what the file says
    df["controller"] = [checked_name(k, "controller", table_path) for k in df["controller"]]
    man = read_stored(folder / "sweep.json", SweepManifest, "a sweep's manifest (JSON)").model_dump(exclude_none=True) \
        if (folder / "sweep.json").exists() else {}
    kinds = list(dict.fromkeys(df["controller"]))
    samples = int(df["sample"].max()) + 1
    params = [c for c in man.get("parameters", []) if c in df]
    run_of = lambda s, k: folder / "runs" / f"s{int(s):06d}" / str(k) / "result.nc"
    kept_runs = [(int(r.sample), str(r.controller), run_of(r.sample, r.controller).parent)
                 for r in df[["sample", "controller"]].itertuples() if run_of(r.sample, r.controller).is_file()]
    worst = {k: worst_samples(df, k) for k in kinds}
    default = []
    for k in kinds:
        for s in worst[k]["sample"]:
            if run_of(s, k).is_file():
                default.append((int(s), k, run_of(s, k).parent))
                break
    chosen = _chosen(kept_runs, replays, lambda s, k, d: f"{s}/{k}", default=default[:3])
    source = man.get("scenario") if isinstance(man.get("scenario"), str) else None
    parts = [_header(f"Sweep: {folder.resolve().name}", [f"{samples} samples × {len(kinds)} controller(s)",
                                                         f"seed {man.get('seed', '?')}",
                                                         f"horizon {man.get('horizon', '?')} s",
                                                         f"drawn from {man.get('origin', '?')}"])]
    scenario_shown = shown_path(source, folder) if source else None

    def digest_of(file_text: str) -> str:
        from .scenario import parse
        from .sweep.store import scenario_digest

        return scenario_digest(parse(file_text, str(source)))

    text, why = recorded_scenario((t for t in (man.get("scenario_text"), *(
        _attrs(d / "result.nc").get("scenario") for _, _, d in kept_runs[:1]))), source,
        man.get("scenario_sha256"), digest_of, folder)
    parts.append("<h2>Scenario</h2>" + (scenario_block(Path(source).stem if source else "scenario", str(text),
                                                       scenario_shown) if text else note(why)))
    if text:  # the controllers in the scenario's order, as the sweep's summary.md lists them
        import tomllib

        try:
            order = list(tomllib.loads(str(text)).get("controllers", {}))
        except tomllib.TOMLDecodeError:
            order = []
        kinds.sort(key=lambda k: order.index(k) if k in order else len(order))
    stats = controller_stats(df, kinds)
    srows = [dict(s, rate=None if s["rate"] is None else 100 * s["rate"], ci=f"[{100 * s['ci_low']:.1f}, "
                  f"{100 * s['ci_high']:.1f}] %") for s in stats]
    scols = ["controller", "runs", "kept", "rate", "ci", "margin_min", "margin_p05", "margin_median",
             "rms_final_median", "rms_final_p95", "rms_final_max", "statuses"]
    heads = {"rate": "kept [%]", "ci": "95 % Wilson interval", "margin_p05": "margin 5 %",
             "rms_final_p95": "rms_final 95 %"}
    parts.append("<h2>Funnel keeping</h2><p class=\"meta\">A run keeps its funnel when it reaches the horizon with "
                 "status ok (THEORY §7, §14); the interval is the Wilson score interval, 95 %.</p>")
    parts.append(table(scols, srows, numeric=scols[1:4] + scols[5:11], headers=heads,
                       bad=lambda r: r["kept"] < r["runs"]))
    figs = "".join(figure(folder / f"{n}.png", cap) for n, cap in (
        ("funnel_rate", "funnel-keeping rate with its Wilson interval"), ("margin_hist", "funnel margin"),
        ("rms_final_hist", "final RMS error (runs that kept the funnel)"),
        ("margin_vs_parameters", "funnel margin against each drawn parameter")))
    if figs:
        parts.append(f'<h2>Figures</h2><div class="figs">{figs}</div>')
    if chosen:
        parts.append("<h2>3-D replay</h2>")
        parts += [_replay_html(d / "result.nc", f"sample {s} / {k}", f"replay-{j}", max_frames, open_=(j == 0),
                               looks=looks)
                  for j, (s, k, d) in enumerate(chosen)]
    wcols = ["sample", "seed", "status", "funnel_margin", "rms_error_final", *params, "rerun"]
    parts.append("<h2>Worst samples</h2><p class=\"meta\">Per controller, the runs not ok first, then the smallest "
                 "funnel margin. A sample links to the replay of its run when the run was kept (failed runs always; "
                 "every run with --keep-results). <code>seed</code> is the run's own seed (sensor noise); the "
                 "command beside it, run in this folder, reruns the sample: its drawn plant, state and seed.</p>")
    # the sweep's copy of its scenario, in this folder (a sweep of an older ffsm kept none: its file as shown)
    rerun_scenario = SCENARIO_COPY if (folder / SCENARIO_COPY).is_file() else scenario_shown
    for k in kinds:
        w = worst[k].to_dict("records")
        for r in w:
            r["rerun"] = rerun_command(man, rerun_scenario, int(r["sample"]), k)
        links = {}
        for i, r in enumerate(w):
            res = run_of(r["sample"], k)
            if res.is_file():
                try:
                    view(res, max_frames=max_frames, looks=looks)
                    links[i] = str(res.parent.relative_to(folder) / "view.html")
                except (FfsmError, ValueError):
                    pass
        parts.append(f"<h3>{esc(k)}</h3>" + table(wcols, w, numeric=["sample", "seed", "funnel_margin",
                                                                     "rms_error_final", *params],
                                                  links=links, code=["rerun"], bad=lambda r: r["status"] != "ok"))
    acols = ["sample", "controller", "status", "funnel_margin", "rms_error_final", "total_variation", *params]
    acols = [c for c in acols if c in df]
    parts.append(f"<details><summary>All {len(df)} runs (sortable)</summary>"
                 + table(acols, df[acols].to_dict("records"), numeric=[c for c in acols
                                                                       if c not in ("controller", "status")],
                         bad=lambda r: r["status"] != "ok") + "</details>")
    return "".join(parts), f"ffsm sweep report: {folder.resolve().name}", bool(chosen)


def _robustness_report(folder: Path) -> tuple[str, str, bool]:
    """The page of an ``ffsm robustness`` folder: its boundary table, a figure per factor, every evaluated value
    (docs/robustness.md)."""
    import hashlib

    from .results.report import esc, figure, note, scenario_block, table
    from .robustness import FACTORS
    from .stored import RobustnessRecord, read_stored

    path = folder / "robustness.json"
    r = read_stored(path, RobustnessRecord, "a robustness study (JSON)")
    factors = [n for n in r.factors if n in FACTORS]  # paths are made of known names only
    kinds = [checked_name(k, "controller", path) for k in r.controllers]
    draws = "the scenario's own plant" if r.nominal else f"{r.samples} draws of its [sweep]"
    parts = [_header(f"Robustness: {folder.resolve().name}",
                     [f"{len(kinds)} controller(s) × {len(factors)} factor(s)", draws,
                      f"seed {r.seed}", f"K = {r.steps} bisection steps", f"ran with ffsm {r.ffsm_version or '?'}"])]
    text, why = recorded_scenario([r.scenario_text], r.scenario, r.scenario_sha256,
                                  lambda t: hashlib.sha256(t.encode()).hexdigest(), folder)
    shown = shown_path(r.scenario, folder) if r.scenario else None
    parts.append("<h2>Scenario</h2>" + (scenario_block(Path(r.scenario or "scenario").stem, str(text), shown)
                                        if text else note(why)))
    cell = {(b.controller, b.factor): b.text for b in r.boundaries}
    meta = r.factors
    heads = {n: f"{n}: {meta[n].words} kept [{meta[n].unit}]" for n in factors}
    parts.append("<h2>Boundaries</h2><p>Each cell: the last value at which the funnel was kept on every draw – the "
                 "first at which it was not (a bracket ×2 from the benign value, then bisection).</p>")
    parts.append(table(["controller", *factors], [{"controller": k, **{n: cell.get((k, n), "") for n in factors}}
                                                  for k in kinds], headers=heads))
    refused = [(b.controller, b.factor, x.value, x.reason) for b in r.boundaries for x in b.refused]
    if refused:  # why a value was not run (robustness.md lists the same)
        def item(k, n, v, why):
            value = f"{v:.4g}" if isinstance(v, float) else str(v)
            unit = meta[n].unit if n in meta else ""
            return f"<li>{esc(k)}, <code>{esc(n)}</code> = {esc(value)} {esc(unit)}: {esc(why)}</li>"

        parts.append("<p>Values ffsm refused to run (not kept: the boundary of what it can integrate or size, not a "
                     "loss of the funnel):</p><ul>" + "".join(item(*x) for x in refused) + "</ul>")
    for n in factors:
        m = meta[n]
        parts.append(f"<h3>{esc(n)}</h3><p>{esc(m.what)}; sets <code>{esc(m.field)}</code>; limit {esc(m.limit)}.</p>")
        parts.append(figure(folder / f"robustness_{n}.png", f"worst funnel margin against {n}, one line per "
                                                            "controller: dashed the last value kept, dotted the "
                                                            "first not kept (× where ffsm refused to run it); 0 "
                                                            "the funnel's edge"))
    cols = ["controller", "factor", "value", "samples", "kept", "worst_margin", "median_margin", "statuses"]
    rows = [{**p.model_dump(include=set(cols)), "statuses": ", ".join(f"{k} {v}" for k, v in p.statuses.items())}
            for p in r.points]
    parts.append("<details><summary>Every evaluated value</summary>"
                 + table(cols, rows, numeric=["value", "samples", "kept", "worst_margin", "median_margin"])
                 + "</details>")
    return "".join(parts), f"ffsm robustness report: {folder.resolve().name}", False


def rerun_command(manifest: dict, scenario: str | None, sample: int, controller: str) -> str | None:
    """The command that reruns one sample of a sweep (``ffsm run … --sweep-sample``) from the sweep's folder, with
    ``scenario`` the file there to run (the sweep's ``scenario.toml``), or as :func:`shown_path` shows it (a shipped
    scenario as ``scenarios/NAME``, as in a checkout of ffsm); None when nothing says what it was run from."""
    import shlex

    if not scenario:
        return None
    words = ["ffsm", "run", scenario.removesuffix(SHIPPED), "--sweep-sample", str(sample),
             "-c", controller]
    if manifest.get("seed") is not None:
        words += ["--seed", str(int(manifest["seed"]))]
    if manifest.get("horizon") is not None:
        words += ["--horizon", f"{float(manifest['horizon']):g}"]
    return shlex.join(words + ["--out", f"rerun/s{sample:06d}"])


__all__ = ["view", "report", "read_run", "run_model", "run_payload", "RunModel", "Looks"]
