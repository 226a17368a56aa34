"""The ``ffsm`` command (API.md "Scenario files and the command line").

Exit codes: 0 success; 1 the run failed (a funnel violation, a non-finite state,
an interruption — results up to the failure are written); 2 bad input (one line
naming the file, the field and what is wrong; ``--debug`` shows the traceback).
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated

import typer

from ._sigint import recorded
from .errors import FfsmError, Refused

# rich_markup_mode=None: plain help, so that "[sweep]" and "[default: …]" stay text and option names are
# never cut to fit a table column
app = typer.Typer(add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False,
                  rich_markup_mode=None,
                  help="Free-floating space manipulators: simulate, reproduce the paper's study, sweep.")

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT = 0, 1, 2
KEEP_WORST = 10  # ffsm.sweep.run.KEEP_WORST, without importing the sweep for every command's help
_state = {"debug": False}
_python_showwarning = None


def _fail(msg: str, code: int) -> None:
    typer.echo(f"ffsm: {msg}", err=True)
    raise typer.Exit(code)


def _guard(fn):
    """Turn ffsm's own errors into one line and exit code 2 (unless --debug)."""
    import functools

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            with recorded():  # a Ctrl-C is never lost in a finaliser (ffsm._sigint)
                return fn(*args, **kwargs)
        except typer.Exit:
            raise
        except FfsmError as exc:
            if _state["debug"]:
                raise
            _fail(f"error: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}", EXIT_BAD_INPUT)
        except KeyboardInterrupt:
            _fail("interrupted", EXIT_FAILED)
        except BrokenPipeError:  # the reader went away (`ffsm check … | head -1`): nothing more to say
            _quiet_stdout()
            raise typer.Exit(EXIT_FAILED) from None
        except OSError as exc:
            if _state["debug"]:
                raise
            _fail(f"error: {exc.filename or ''}: {exc.strerror or exc}", EXIT_BAD_INPUT)
    return wrapper


def _quiet_stdout() -> None:
    """Point stdout at /dev/null, so that the interpreter's last flush into a closed pipe is silent."""
    import os

    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):
        pass


def _controllers(values: list[str] | None, flag: str = "--controllers") -> list[str] | None:
    """--controller/--controllers (or ``flag``'s) values: repeated or comma-separated; None when none is given.
    An empty name (``-c ''``, ``-c A,,B``) is refused: it would otherwise read as "none given", i.e. all."""
    names = []
    for c in values or []:
        for k in c.split(","):
            if not k.strip():
                raise FfsmError(f"{flag} {c!r}: an empty name; expected one or more names separated by commas")
            names.append(k.strip())
    return names or None


#: --controller and --controllers (and -c) on every command that takes them, as one option
_CONTROLLERS_OPTION = ("--controllers", "--controller", "-c")


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """A model's warnings (ffsm.ModelWarning) as one line each, like the errors; others as Python shows them."""
    from .errors import ModelWarning

    if issubclass(category, ModelWarning):
        typer.echo(f"ffsm: warning: {message}", err=True)
    elif issubclass(category, RuntimeWarning) and "encountered in" in str(message) and not _state["debug"]:
        # numpy's floating-point warnings ("overflow encountered in matmul") never reach the terminal: what
        # they warn of is refused by name where the value enters, or ends a run as a non-finite state
        return
    else:
        _python_showwarning(message, category, filename, lineno, file, line)


def _version(value: bool) -> None:
    if value:
        from . import __version__

        typer.echo(f"ffsm {__version__}")
        raise typer.Exit(EXIT_OK)


@app.callback()
def _main(debug: Annotated[bool, typer.Option("--debug", help="Show tracebacks.")] = False,
          version: Annotated[bool, typer.Option("--version", callback=_version, is_eager=True,
                                                help="Print ffsm's version and exit.")] = False) -> None:
    global _python_showwarning
    import warnings

    from ._status import enable

    _state["debug"] = debug
    enable()  # live lines on stderr for the long waits, when stderr is a terminal (ffsm._status)
    if warnings.showwarning is not _show_warning:
        _python_showwarning = warnings.showwarning
        warnings.showwarning = _show_warning


def _status_line(r) -> str:
    m = r.metrics
    margin = m.get("funnel_margin")
    rms = m.get("rms_error_final")
    margin_s = "n/a" if margin is None else f"{margin:.3g}"
    rms_s = "n/a" if rms is None else f"{rms:.3g}"
    extra = "".join(f", {what} on {m[key]} samples" for key, what in
                    (("singular_samples", "damped (near singular)"), ("saturated_samples", "torque saturated"))
                    if m.get(key))
    sat = r.dataset.attrs.get("actuator_tau_max", "none")  # the plant's saturation (THEORY §12b)
    return (f"{r.case:>14s}  {r.controller:<18s} {r.status:<17s} margin {margin_s:>7s}  rms_final {rms_s}{extra}"
            f"{_base_actuators(m)}  tau_max: {sat}")


def _base_actuators(m) -> str:
    """What the base's wheels and thrusters did (THEORY §12c, §12d), as summary.md's columns name them: empty for
    a run without them."""
    from .results.metrics import BASE_COLUMNS, unit_of

    parts = [f"{name} {'n/a' if m[name] is None else format(m[name], '.3g')} {unit_of(name)}"
             for name in BASE_COLUMNS if name in m]
    return ("  " + ", ".join(parts)) if parts else ""


def _warn(lines) -> None:
    for line in lines:
        typer.echo(f"ffsm: warning: {line}", err=True)


def _note_unselected(case, kinds) -> None:
    """The scenario's controllers left out by --controllers: neither sized nor validated, said once."""
    rest = [k for k in case.scenario.controllers if k not in kinds]
    if rest:
        typer.echo(f"ffsm: note: not selected, so neither sized nor checked: {', '.join(rest)}", err=True)


def _warn_runs(results) -> None:
    """Each run's warnings (a spinning base, joints past their limits, a near-singular task)."""
    _warn(f"{r.case}/{r.controller}: {r.dataset.attrs['warning']}" for r in results if r.dataset.attrs.get("warning"))


def judged(kinds, named: bool = False) -> list[str]:
    """The controllers whose runs decide the exit code (API.md "Exit codes"): those named on the command line
    (--controller), else the paper's (PP-SMC, PP-ASTDO) among those run, else all of them. The others are
    baselines to compare with: their failures are results, reported, and leave the exit code 0."""
    from .study import PAPER_CONTROLLERS

    kinds = list(dict.fromkeys(kinds))
    if named:
        return kinds
    return [k for k in kinds if k in PAPER_CONTROLLERS] or kinds


def _exit_for(results, required) -> None:
    for r in results:
        if r.status != "ok" and r.controller not in required:
            typer.echo(f"ffsm: note: {r.case}/{r.controller}: {r.status} — a baseline, reported; the exit code "
                       f"follows {', '.join(required)}", err=True)
    bad = [r for r in results if r.status != "ok" and r.controller in required]
    if bad:
        r = bad[0]
        a = r.dataset.attrs
        detail = f" at t = {a['violation_time']:.4g} s, component {a['violation_component']}" \
            if "violation_time" in a else ""
        _fail(f"run failed: {r.case}/{r.controller}: {r.status}{detail} (results up to the failure are written)",
              EXIT_FAILED)


@app.command(short_help="Run a scenario's controllers and write their results.")
@_guard
def run(scenario: Annotated[Path, typer.Argument(help="Scenario TOML file.")],
        out: Annotated[Path, typer.Option("--out", "-o", help="Output folder.")],
        controllers: Annotated[list[str] | None, typer.Option(
            *_CONTROLLERS_OPTION, help="Run only these controllers (repeat, or comma-separated) "
                                       "[default: all of the scenario's].")] = None,
        seed: Annotated[int | None, typer.Option(help="Override the scenario's seed (with --sweep-sample: the "
                                                      "sweep's seed, as ffsm sweep --seed).")] = None,
        horizon: Annotated[float | None, typer.Option(help="Override the horizon (s).")] = None,
        figures: Annotated[bool, typer.Option(help="Write figures.")] = True,
        animation: Annotated[bool, typer.Option(help="Write an animation (GIF) per run.")] = False,
        sweep_sample: Annotated[int | None, typer.Option(
            "--sweep-sample", metavar="I", help="Run sample I of the scenario's sweep instead (its drawn plant, "
                                                "initial state and seed), as ffsm sweep ran it.")] = None) -> None:
    """Run a scenario's controllers: DIR/result.nc, metrics.json, figures (one folder per controller
    when the scenario has several).

    Exit code 1 if a run fails of the controllers named with --controller, or by default of PP-SMC or
    PP-ASTDO (of every controller when the scenario has neither); a baseline's failure beside them is
    reported (a note line) and leaves it 0.
    """
    from ._cache import notify_first_run
    from .scenario import check_start, load
    from .scenario.load import check_timing
    from .study import run_case, run_study

    case = load(scenario, seed=None if sweep_sample is not None else seed)
    if sweep_sample is not None:
        from .sweep import plan_of, sample_case

        if sweep_sample < 0:
            raise FfsmError(f"--sweep-sample {sweep_sample}: expected a sample number ≥ 0")
        case = sample_case(case, plan_of(case, seed), sweep_sample)
    if horizon is not None:
        check_timing(case, horizon)
    kinds = _controllers(controllers) or list(case.scenario.controllers)
    check_start(case, kinds)  # only the selected controllers are sized and validated
    _warn(case.warnings)
    _note_unselected(case, kinds)
    if sweep_sample is None:  # the wheels' capacity, as ffsm check says it (THEORY §12c; a sample's wheels are drawn)
        for line in case.wheel_capacity()[1]:
            typer.echo(f"ffsm: {line}", err=True)
    out.mkdir(parents=True, exist_ok=True)  # and an --out that cannot be a folder
    notify_first_run()  # say why the first run of a version is slow, before it is
    fig = figures and case.scenario.output.figures
    anim = animation or case.scenario.output.animation
    if len(kinds) == 1:
        results = [run_case(case, kinds[0], out, figures=fig, animation=anim, progress=True, horizon=horizon)]
    else:
        anims = [(case.name, k) for k in kinds] if anim else []
        results = run_study([case], out, controllers=kinds, figures=fig, animate_runs=anims, progress=True,
                            horizon=horizon)
    for r in results:
        typer.echo(_status_line(r))
    typer.echo(f"written to {out}")
    _warn_runs(results)
    _exit_for(results, judged(kinds, named=bool(controllers)))


@app.command(short_help="Reproduce the paper's 2-DOF study, with its figures and report.")
@_guard
def reproduce(out: Annotated[Path, typer.Option("--out", "-o", help="Output folder.")] = Path("ffsm-study"),
              horizon: Annotated[float | None, typer.Option(help="Shorter horizon for a quick look (s).")] = None,
              animation: Annotated[bool, typer.Option(help="Write the GIF of PP-ASTDO, uncertain case.")] = True,
              figures: Annotated[bool, typer.Option(help="Write figures.")] = True,
              report: Annotated[bool, typer.Option(help="Write report.html (the page of the study, with a 3-D "
                                                        "replay).")] = True) -> None:
    """The paper's 2-DOF study: P2 nominal and uncertain × PP-SMC, PP-ASTDO and three baselines.

    Exit code 1 if a run of PP-SMC or PP-ASTDO fails; a baseline's failure is reported (a note line) and
    leaves it 0, as for ffsm run.
    """
    from ._cache import notify_first_run
    from ._status import waiting
    from .scenario import load
    from .scenario.load import check_timing
    from .study import SCENARIO_DIR, STUDY_SCENARIOS
    from .study import reproduce as _reproduce

    notify_first_run()  # say why the first run of a version is slow, before it is (loading compiles too)
    if horizon is not None:
        with waiting("ffsm: loading the study's scenarios"):  # the kernels load from the cache: seconds
            for name in STUDY_SCENARIOS:
                check_timing(load(SCENARIO_DIR / name), horizon)
    results = _reproduce(out, progress=True, animation=animation, horizon=horizon, figures=figures)
    for r in results:
        typer.echo(_status_line(r))
    typer.echo(f"summary: {out / 'summary.md'}")
    if report and results:
        from .pages import report as _report

        with waiting(f"writing {out / 'report.html'} (the study's page, with its 3-D replay)"):
            page = _report(out)
        typer.echo(f"report: {page}")
    _warn_runs(results)
    _exit_for(results, judged([r.controller for r in results]))


@app.command(short_help="Monte Carlo robustness sweep over a scenario's uncertainty.")
@_guard
def sweep(scenario: Annotated[Path, typer.Argument(help="Scenario TOML file (its [sweep] or [plant.random]).")],
          samples: Annotated[int, typer.Option("--samples", "-n", help="Number of samples (plants drawn).")],
          out: Annotated[Path, typer.Option("--out", "-o", help="Output folder (rerun to resume).")],
          workers: Annotated[int | None, typer.Option("--workers", "-j",
                                                      help="Local worker processes [default: every core].")] = None,
          scheduler: Annotated[str | None, typer.Option(help="Address of a Dask scheduler to run on instead, "
                                                             "e.g. tcp://host:8786.")] = None,
          controllers: Annotated[list[str] | None, typer.Option(
              *_CONTROLLERS_OPTION,
              help="Run only these controllers (repeat, or comma-separated) [default: all of the scenario's].")]
          = None,
          seed: Annotated[int | None, typer.Option(help="Override the sweep's seed.")] = None,
          horizon: Annotated[float | None, typer.Option(help="Override the horizon (s).")] = None,
          csv: Annotated[bool, typer.Option("--csv", help="Also write the table as sweep.csv.")] = False,
          keep_results: Annotated[bool, typer.Option("--keep-results",
                                                     help="Write every run's result.nc.")] = False,
          keep_worst: Annotated[int, typer.Option("--keep-worst", metavar="N",
                                                  help="Without --keep-results: write the result.nc of the N "
                                                       "worst failed runs of each controller (0: none).")]
          = KEEP_WORST,
          figures: Annotated[bool, typer.Option(help="Write figures.")] = True,
          progress: Annotated[bool, typer.Option(help="Show a progress bar.")] = True) -> None:
    """Monte Carlo robustness sweep: N drawn plants × the controllers, one row each in DIR/sweep.parquet,
    with DIR/summary.md and figures. Resumable: rerunning the same command skips what is stored.

    Exit code 1 if the sweep did not finish (interrupted, or samples whose runs errored or killed their
    worker); funnel violations are results, reported in the summary.
    """
    from .sweep.report import wilson_interval
    from .sweep.run import run_sweep

    _no_progress(progress)
    kinds = _controllers(controllers)
    r = run_sweep(scenario, out, samples, controllers=kinds, workers=workers, scheduler=scheduler, horizon=horizon,
                  seed=seed, csv=csv, keep_results=keep_results, keep_worst=keep_worst, figures=figures,
                  progress=progress, note=lambda line: typer.echo(f"ffsm: note: {line}", err=True))
    t = r.table
    typer.echo(f"{r.samples} samples: {r.skipped} stored already, {r.ran} run now in {r.wall_time:.1f} s")
    for k in r.controllers:
        d = t[t["controller"] == k]
        n, kept = len(d), int((d["status"] == "ok").sum())
        lo, hi = wilson_interval(kept, n)
        marg = d["funnel_margin"].min()
        worst = "" if d.empty or marg != marg else \
            f"  worst margin {marg:.3g} (sample {int(d.loc[d['funnel_margin'].idxmin(), 'sample'])})"
        typer.echo(f"  {k:<18s} funnel kept {kept}/{n} = {100 * kept / max(n, 1):.1f} % "
                   f"[{100 * lo:.1f}, {100 * hi:.1f}] (95 % Wilson){worst}")
    typer.echo(f"written to {out} (sweep.parquet, summary.md)")
    if r.interrupted:
        _fail(f"sweep interrupted: {r.missing} runs to go (what is stored is in sweep.parquet and summary.md); "
              "rerun the same command to finish", EXIT_FAILED)
    if r.missing:
        _fail(f"sweep incomplete: {r.missing} runs errored or killed their worker (see {out / 'summary.md'}); "
              "rerun to retry them", EXIT_FAILED)


def _limits_line(m) -> str:
    """One line of an arm's actuator limits per joint of Θ (THEORY §12b): effort and velocity, "none" where
    none is known."""
    import math

    kinds = {m.bodies[i].joint_type for i in m.coords.bodies}
    units = {"revolute": ("N m", "rad/s"), "prismatic": ("N", "m/s")}
    eu = " or ".join(dict.fromkeys(units[k][0] for k in sorted(kinds)))
    vu = " or ".join(dict.fromkeys(units[k][1] for k in sorted(kinds)))
    eff, vel = m.effort_limits, m.velocity_limits
    if not any(map(math.isfinite, [*eff, *vel])):
        return "actuator limits: none known (no effort or velocity limit stated)"

    def show(v):
        return "[" + ", ".join("none" if math.isinf(x) else f"{x:.4g}" for x in v) + "]"

    return f"actuator limits: effort {show(eff)} {eu}, velocity {show(vel)} {vu}"


def _describe_urdf(path: Path, tools: dict, mimic: str, balance: bool) -> list[str]:
    """What ``ffsm check MODEL.urdf`` prints: what was understood of the file (THEORY §2, §2a)."""
    import warnings

    from .model import load_urdf

    with warnings.catch_warnings():  # listed below, not also on stderr
        warnings.simplefilter("ignore")
        m = load_urdf(path, tools=tools or None, mimic=mimic, balance_inertia=balance)
    co = m.coords
    mimics = m.mimic_joints
    lines = [f"{path}: robot {m.name!r}: {m.n} joints in Θ"
             + (f" and {len(mimics)} that mimic them" if mimics else "")
             + f", {len(m.bodies)} bodies, total mass {m.total_mass:.6g} kg"]

    def joint(i: int) -> str:
        b = m.bodies[i]
        lim = "" if b.limits is None else f", [{b.limits[0]:g}, {b.limits[1]:g}]"
        return f"{b.joint_name} ({b.joint_type}{lim})"

    lines.append("  joints (Θ order): " + (", ".join(joint(i) for i in co.bodies) or "none"))
    lines.append(f"  {_limits_line(m)}")
    if mimics:
        lines.append("  mimic (coupled, no coordinate): " + "; ".join(
            f"{j} = {mm.multiplier:g} × {mm.joint} {'+' if mm.offset >= 0 else '−'} {abs(mm.offset):g}"
            for j, mm in mimics.items()))
    merged = [f for f in m.frames if f.name not in tools]
    if merged:
        lines.append("  merged fixed links: " + ", ".join(f"{f.name} → {m.bodies[f.body].name}" for f in merged))
    massless = [b.name for b in m.bodies if b.mass == 0.0]
    if massless:
        lines.append("  massless bodies: " + ", ".join(massless))
    lines.append(f"  bodies: {', '.join(m.body_names)}")
    lines.append(f"  frames: {', '.join(m.frame_names)}")
    lines += [f"  warning: {w}" for w in m.warnings + m.floating_base_warnings()] or ["  warnings: none"]
    return lines


@app.command(short_help="Tune a controller's gains over the uncertainty set.")
@_guard
def tune(scenario: Annotated[Path, typer.Argument(help="Scenario TOML file (its [sweep] or [plant.random]).")],
         controller: Annotated[str, typer.Option("--controller", "-c", help="The controller to tune.")],
         trials: Annotated[int, typer.Option("--trials", help="Trials of the search (gain sets tried).")],
         samples: Annotated[int, typer.Option("--samples", "-n", help="Training draws each trial runs.")],
         out: Annotated[Path, typer.Option("--out", "-o", help="Output folder (rerun to resume the study).")],
         objective: Annotated[list[str] | None, typer.Option(
             "--objective", help="margin (the worst funnel margin, maximised; the default), tv or energy (the "
                                 "largest total variation or control energy, minimised); twice for a Pareto "
                                 "front, the winner best in the first.")] = None,
         min_margin: Annotated[str, typer.Option("--min-margin", help="Feasible also needs the worst training "
                                                 "margin ≥ this, or 'auto': ≥ the auto gains' own on the same "
                                                 "draws [default: 0, the funnel kept].")] = "0",
         verify_samples: Annotated[int, typer.Option("--verify-samples", help="Fresh draws the winner and the auto "
                                                     "gains are verified on.")] = 200,
         seed: Annotated[int | None, typer.Option(help="The training draws' seed [default: the sweep's].")] = None,
         workers: Annotated[int | None, typer.Option("--workers", "-j",
                                                     help="Local worker processes [default: every core].")] = None,
         scheduler: Annotated[str | None, typer.Option(help="Address of a Dask scheduler to run on instead.")] = None,
         horizon: Annotated[float | None, typer.Option(help="Override the horizon (s).")] = None,
         progress: Annotated[bool, typer.Option(help="Show progress.")] = True) -> None:
    """Search a controller's gains (factors on its auto gains, docs/tuning.md) for the funnel kept on every
    training draw, then the best objective; verify the winner on fresh draws beside the auto gains, and write
    DIR/gains.toml, DIR/tune.json and DIR/report.html. Resumable: rerunning the same command goes on.

    Exit code 1 when no trial kept the funnel on every training draw (nothing is claimed)."""
    from .sweep.report import wilson_interval
    from .tune import tune as _tune
    from .tune.page import AUTO_REFUSED

    _no_progress(progress)

    try:
        floor = min_margin if min_margin == "auto" else float(min_margin)
    except ValueError:
        raise FfsmError(f"--min-margin {min_margin}: expected a number below 1 (a funnel margin) or 'auto'") from None
    r = _tune(scenario, out, controller, trials=trials, samples=samples, objectives=tuple(objective or ["margin"]),
              min_margin=floor,
              verify_samples=verify_samples, seed=seed, workers=workers, scheduler=scheduler, horizon=horizon,
              progress=progress, say=lambda line: typer.echo(line, err=True) if progress else None)
    typer.echo(f"{r.trials} trials, {r.feasible} kept the funnel on all {samples} training draws")
    for label, e in (("tuned", r.tuned), ("auto", r.auto)):
        if e is None:
            continue
        lo, hi = wilson_interval(e.kept, e.samples)
        typer.echo(f"  {label:<6} on {e.samples} fresh draws: funnel kept {e.kept}/{e.samples} "
                   f"[{100 * lo:.1f}, {100 * hi:.1f}] % (95 % Wilson), worst margin {e.worst_margin:.4g}, "
                   f"largest tv {e.values['tv']:.4g} N m, energy {e.values['energy']:.4g} N² m² s")
        typer.echo(f"         {_torque_line(e, r)}")
    if r.auto_refused:
        typer.echo(f"  (auto: {AUTO_REFUSED})")
    for key in ("gains", "report"):
        if key in r.paths:
            typer.echo(str(r.paths[key]))
    if r.tuned is None:
        typer.echo("ffsm: no trial kept the funnel on every training draw: no tuned gains", err=True)
        raise typer.Exit(1)


def _no_progress(progress: bool) -> None:
    """--no-progress: no live line on a terminal and no stage line in a pipe either (ffsm._status)."""
    if not progress:
        from ._status import enable

        enable(False)


def _torque_line(e, r) -> str:
    """One evaluation's torque per joint over its kept runs: peak |τ| (its actuator limit), then the RMS."""
    peak, rms = e.torque.get("torque_peak"), e.torque.get("torque_rms")
    if not peak:
        return "torque: no run kept the funnel"

    def at(j, x):
        lim = r.tau_limits[j] if j < len(r.tau_limits) else None
        return "—" if x is None else f"{x:.3g}" + ("" if lim is None else f" ({lim:.3g})")

    known = any(x is not None for x in r.tau_limits)
    return (f"peak |τ| per joint [N m]{' (limit)' if known else ', no limit known'}: "
            + " ".join(at(j, x) for j, x in enumerate(peak))
            + "; RMS τ: " + " ".join("—" if x is None else f"{x:.3g}" for x in rms or []))


@app.command(short_help="Each controller's limit along one plant factor, by bisection.")
@_guard
def robustness(scenario: Annotated[Path, typer.Argument(help="Scenario TOML file.")],
               out: Annotated[Path, typer.Option("--out", "-o", help="Output folder (rerun to resume).")],
               controllers: Annotated[list[str] | None, typer.Option(
                   *_CONTROLLERS_OPTION, help="Only these controllers (repeat, or comma-separated) [default: all "
                                              "of the scenario's].")] = None,
               factor: Annotated[list[str] | None, typer.Option(
                   "--factor", help="Only these factors (repeat, or comma-separated) [default: every one the "
                                    "scenario can vary].")] = None,
               samples: Annotated[int, typer.Option("--samples", "-n", help="Draws of the scenario's [sweep] the "
                                                    "funnel must be kept on at each value (1: the scenario's own "
                                                    "plant).")] = 1,
               steps: Annotated[int, typer.Option("--steps", "-K", help="Bisection steps after the bracket.")] = 4,
               workers: Annotated[int | None, typer.Option("--workers", "-j",
                                                           help="Local worker processes [default: every core].")]
               = None,
               scheduler: Annotated[str | None, typer.Option(help="Address of a Dask scheduler to run on instead.")]
               = None,
               horizon: Annotated[float | None, typer.Option(help="Override the horizon (s).")] = None,
               seed: Annotated[int | None, typer.Option(help="The draws' seed [default: the sweep's, or the "
                                                             "scenario's].")] = None,
               progress: Annotated[bool, typer.Option(help="Show progress.")] = True) -> None:
    """For every controller and factor, the boundary value at which the funnel is still kept on every draw: a
    geometric bracket from the factor's benign value, then K bisection steps (docs/robustness.md). Writes
    DIR/robustness.json, DIR/robustness.md and a figure per factor; ffsm report DIR renders them."""
    from .robustness import robustness as _robustness

    _no_progress(progress)
    r = _robustness(scenario, out, controllers=_controllers(controllers), factors=_controllers(factor, "--factor"),
                    samples=samples, steps=steps, workers=workers, scheduler=scheduler, horizon=horizon, seed=seed,
                    progress=progress, say=lambda line: typer.echo(line, err=True) if progress else None)
    md = r.paths["table"].read_text(encoding="utf-8")
    typer.echo("\n".join(line for line in md.splitlines() if line.startswith("|")))  # its table
    typer.echo(f"{len(r.points)} values evaluated in {r.wall_time:.1f} s; written to {out} (robustness.json, "
               "robustness.md, figures)")


@app.command(short_help='Validate a scenario or a URDF and print what was understood.')
@_guard
def check(path: Annotated[Path, typer.Argument(help="Scenario TOML or URDF file.")],
          tool: Annotated[list[str] | None, typer.Option(help="For a URDF: tool frame as NAME=LINK.")] = None,
          mimic: Annotated[str, typer.Option(help="For a URDF: <mimic> joints 'coupled' (no coordinate of their "
                                                  "own, the default) or 'independent'.")] = "coupled",
          balance_inertia: Annotated[bool, typer.Option(
              "--balance-inertia", help="For a URDF: set principal moments that break the triangle inequality "
                                        "to their mean (reported).")] = False,
          controllers: Annotated[list[str] | None, typer.Option(
              *_CONTROLLERS_OPTION, help="For a scenario: check only these controllers (repeat, or "
                                         "comma-separated) [default: all of the scenario's].")] = None) -> None:
    """Validate a scenario or a URDF and print what was understood (for a scenario, a verdict per
    controller: exit 2 if one of those checked is refused)."""
    if path.suffix.lower() == ".urdf":
        tools = {}
        for t in tool or []:
            if "=" not in t:
                raise FfsmError(f"--tool {t!r}: expected NAME=LINK")
            k, v = t.split("=", 1)
            tools[k] = v
        for line in _describe_urdf(path, tools, mimic, balance_inertia):
            typer.echo(line)
        return
    from .scenario import check_start, load
    from .sim.gain_check import FUNNEL_LAWS

    case = load(path)
    sc = case.scenario
    kinds = _controllers(controllers) or list(sc.controllers)
    for k in kinds:
        case.validate(k)  # a bad declaration stops the check; only a refusal is a controller's verdict
    check_start(case, [])  # the start and the capture, before any controller
    _warn(case.warnings)
    _note_unselected(case, kinds)
    typer.echo(f"{path}: scenario {sc.meta.name!r}, seed {sc.seed}")
    typer.echo(f"  nominal model: {case.nominal}")
    typer.echo(f"  plant:         {case.plant}")
    typer.echo(f"  {_limits_line(case.plant)}")
    if case.sim_kwargs.get("wheels") is not None:  # THEORY §12c
        from .model.wheels import describe_base

        typer.echo(f"  {describe_base(case.sim_kwargs['wheels'], case.sim_kwargs['base_control'], sc.timing.Ts)}")
        from .sim.wheel_capacity import SPARE

        needs, lines = case.wheel_capacity()  # the task's wheel momentum against J φ̇_max (THEORY §12c)
        for line in lines:
            typer.echo(f"  {line}")
        if needs and not any(w.speed * SPARE > w.speed_max for w in needs):
            def held(w):
                return f"of {w.available:.3g} N m s" if w.available < float("inf") else "N m s (no speed limit)"

            typer.echo("  wheels: the task needs at most " + ", ".join(
                f"{w.needed:.3g} {held(w)} (wheel {w.wheel})" for w in needs) + " (THEORY §12c)")
    if case.sim_kwargs.get("thrusters") is not None:  # THEORY §12d
        from .model.thrusters import describe_thrusters

        typer.echo(f"  {describe_thrusters(case.sim_kwargs['thrusters'])}")
    typer.echo(f"  task: {', '.join(case.task.names)} of frame {case.task.frame or case.nominal.default_tool!r}")
    f = case.funnel
    typer.echo(f"  funnel: rho0 {f.rho0.tolist()}, rho_inf {f.rho_inf.tolist()}, l {f.l.tolist()}, "
               f"delta {f.delta.tolist()}")
    typer.echo(f"  trajectory: {sc.trajectory.kind}; horizon {sc.timing.horizon} s, Ts {sc.timing.Ts} s")
    if case.sim_kwargs.get("features") is not None:
        from .sim.features import describe

        kw = case.sim_kwargs
        q0 = case.plant.configuration(kw["theta0"], kw["base_position"], kw["base_quaternion"])
        typer.echo(f"  {describe(kw['features'], case.plant, q0, sc.timing.Ts)}")
    if case.capture is not None:
        typer.echo(_capture_line(case))
    f = case.sim_kwargs.get("features")
    features = ""
    if f is not None:
        from .sim.features import saturation_text

        a = f.actuators
        features = " and ".join(
            w for w, x in (("flexible joints", f.joints), ("friction", f.friction), ("latency", f.latency),
                           ("actuator dynamics", a if a is not None and (a.bandwidth or a.rate_limit) else None),
                           ("actuator saturation", saturation_text(a, case.plant, f.where) != "none" or None))
            if x is not None)
    refused, said, errors = [], set(), []  # the refusals, said after every controller's stage lines (ffsm._status)
    for k in kinds:
        spec = sc.controllers[k]
        try:
            check_start(case, [k])
            c = case.controller(k)
        except Refused as exc:  # this controller's verdict, on stderr; the others are still checked
            if _state["debug"]:
                raise
            refused.append(k)
            typer.echo(f"  controller {k}: refused")
            line = str(exc).splitlines()[0]
            if line not in said:  # a refusal every controller shares (a start outside the funnel) is said once
                said.add(line)
                errors.append(f"ffsm: error: {line}")
            continue
        gains = ", ".join(f"{g}={_compact(v)}" for g, v in c.gain_values.items())
        if c.model.n > case.task.m:
            gains += f", null_damping={_compact(c.common[2])}, null_stiffness={_compact(c.common[3])}"
        typer.echo(f"  controller {k}: {gains}")
        if getattr(c, "actuator_bandwidth", None) is not None:
            typer.echo(f"    knows: the actuators' lag, {c.actuator_bandwidth:g} Hz (its observer predicts with the "
                       "delivered torque, THEORY §10d)")
        if getattr(c, "delay_samples", 0):
            d_s = c.delay_samples * case.scenario.timing.Ts
            typer.echo(f"    knows: the loop's delay, {c.delay_samples} samples ({d_s:g} s; its observer predicts "
                       "with the command that moved what it measures, its law acts on s predicted over the delay, "
                       "THEORY §10d)")
        if any(x > 0 for x in getattr(c, "rotor_inertia", ())):
            typer.echo(f"    knows: the drives' rotors, B = {_compact(c.rotor_inertia)} kg·m² (an armature on its "
                       "model's joint diagonal, THEORY §10d)")
        if any(x > 0 for x in getattr(c, "drive_stiffness", ())):
            typer.echo(f"    knows: the drives' stiffness, K = {_compact(c.drive_stiffness)} N·m/rad, damping "
                       f"D = {_compact(c.drive_damping)} N·m·s/rad (its composite term damps the rotor–link "
                       "deflection from the motor-side rates, THEORY §10d)")
        sized = None
        if spec.auto:
            sized = case.sized(k)
            typer.echo(f"    auto: sized for |D| <= {_compact(sized.D_bar)} and |dD/dt| <= {_compact(sized.L_bar)} "
                       f"(s-units, THEORY §10c)")
        elif k in FUNNEL_LAWS:  # explicit gains of a funnel law go through the same verification runs
            sized = case.verified(k)
        if sized is not None and sized.verification:
            plant = (f" of the declared plant with its {features} (stressed: {sized.plant_stress}, THEORY §12b)"
                     if sized.plant_stress else "")
            runs = len(sized.verification)
            ref = "THEORY §10c"
            if case.sim_kwargs.get("wheels") is not None:  # every run has them (THEORY §10c step 4, §12c)
                plant, ref = plant + ", with the base's reaction wheels and its controller as declared", ref + ", §12c"
            if case.sim_kwargs.get("thrusters") is not None:
                plant, ref = plant + " and its thrusters", ref + ", §12d"
            typer.echo(f"    verified on {runs} stressed run{'s' if runs > 1 else ''}{plant} ({ref}): smallest "
                       f"funnel margin {_compact(sized.verified_margin)}, required ≥ "
                       f"{_compact(sized.margin_required)}")
        if sized is not None and not spec.auto and not sized.feasible:
            refused.append(k)
            errors.append(f"ffsm: error: {case.source}: controllers.{k}.gains: the gains given fail the verification "
                          f"runs (THEORY §10c): {sized.worst_run()}"
                          + ("" if sized.torque is None else  # the actuators' limits are what they fail on (§10e)
                             f"; the funnel is not kept within the actuators' torque limits ({sized.torque.text()})")
                          + "; gains = \"auto\" sizes them for this plant")
        for note in ([] if sized is None else sized.notes):
            typer.echo(f"    note: {note}")
    for line in errors:
        typer.echo(line, err=True)
    if refused:
        raise typer.Exit(EXIT_BAD_INPUT)
    typer.echo("ok")


def _capture_line(case) -> str:
    """What ``ffsm check`` says of a [capture] (THEORY §12a)."""
    cap, spec = case.capture, case.scenario.capture
    b = cap.target.body
    tw = "relative to the tool" if cap.target.relative else "absolute"
    est = "no payload (it keeps its model)" if cap.estimate is None else \
        f"the target with mass ×{spec.estimate.mass:g}, inertia ×{spec.estimate.inertia:g}"
    restart = "the funnel goes on" if cap.funnel is None else \
        (f"funnel restarted (rho0 {_compact(cap.funnel.rho0)}, rho_inf {_compact(cap.funnel.rho_inf)}, "
         f"l {_compact(cap.funnel.l)})")
    after = "the trajectory goes on" if spec.after is None else spec.after.kind
    return (f"  capture: at t_c = {cap.sample(case.scenario.timing.Ts) * case.scenario.timing.Ts:g} s a "
            f"{b.mass:g} kg target ({100 * b.mass / case.nominal.total_mass:.3g} % of the chaser), grasp at "
            f"{_compact(b.pose[:3, 3])} m in frame {cap.frame!r}, twist {_compact(cap.target.twist)} {tw}; "
            f"the controller's model: {est}; {restart}; then {after}")


@app.command(short_help='Figures of a stored run.')
@_guard
def plot(result: Annotated[Path, typer.Argument(help="A result.nc file.")],
         out: Annotated[Path | None, typer.Option("--out", "-o", help="Folder for the figures.")] = None) -> None:
    """Figures of a stored run."""
    from .results import save_run_figures

    ds = _read(result)
    paths = save_run_figures(ds, out or result.parent)
    for p in paths:
        typer.echo(str(p))


@app.command(short_help='Export a stored run to MATLAB .mat or CSV.')
@_guard
def export(result: Annotated[Path, typer.Argument(help="A result.nc file.")],
           format: Annotated[str, typer.Option("--format", "-f", help="mat or csv")] = "mat",
           out: Annotated[Path | None, typer.Option("--out", "-o", help="Output file.")] = None) -> None:
    """Export a stored run to MATLAB .mat or CSV."""
    from .results import export_csv, export_mat

    if format not in ("mat", "csv"):
        raise FfsmError(f"--format {format!r}: expected 'mat' or 'csv'")
    ds = _read(result)
    target = out or result.with_suffix(f".{format}")
    (export_mat if format == "mat" else export_csv)(ds, target)
    typer.echo(str(target))


_PACKAGE_PATH = typer.Option("--package-path", metavar="DIR",
                             help="A folder holding the URDF's package:// packages (a package, a folder of packages "
                             "or an install prefix; repeatable), searched before ROS_PACKAGE_PATH, "
                             "AMENT_PREFIX_PATH, CMAKE_PREFIX_PATH, installed Python packages and the URDF's folders.")
_MESHES = typer.Option("--meshes/--no-meshes", help="Draw the URDF's meshes where they are found (else capsules "
                       "along the joints).")


def _looks(package_path, meshes: bool):
    """The replays' drawing options; the line saying which meshes were found where is printed once each."""
    from .pages import Looks

    for d in package_path or ():
        if not Path(d).is_dir():
            raise FfsmError(f"--package-path {d}: not a folder")
    said: set[str] = set()

    def say(line: str) -> None:
        if line not in said:
            said.add(line)
            typer.echo(line)

    return Looks(tuple(package_path or ()), meshes, say)


@app.command(short_help='A 3-D replay of a stored run as one HTML page.')
@_guard
def view(result: Annotated[Path, typer.Argument(help="A result.nc file.")],
         out: Annotated[Path | None, typer.Option("--out", "-o", help="Output file [default: view.html beside "
                                                                      "the result].")] = None,
         frames: Annotated[int, typer.Option(help="At most this many frames (the run is thinned to them).")] = 1000,
         package_path: Annotated[list[Path] | None, _PACKAGE_PATH] = None,
         meshes: Annotated[bool, _MESHES] = True,
         open_: Annotated[bool, typer.Option("--open", help="Open the page in the web browser.")] = False) -> None:
    """A 3-D replay of a stored run as one self-contained HTML page (works offline)."""
    from .pages import view as _view

    if frames < 2:
        raise FfsmError(f"--frames {frames}: expected ≥ 2")
    path = _view(result, out, max_frames=frames, looks=_looks(package_path, meshes))
    typer.echo(str(path))
    if open_:
        _open(path)


@app.command(short_help='One HTML page of a study or sweep folder.')
@_guard
def report(folder: Annotated[Path, typer.Argument(help="A study folder (ffsm reproduce, ffsm run) or a sweep "
                                                       "folder (ffsm sweep).")],
           out: Annotated[Path | None, typer.Option("--out", "-o", help="Output file [default: FOLDER/report.html]."
                                                    )] = None,
           replay: Annotated[list[str] | None, typer.Option(
               help="Runs to replay in 3-D: CASE/CONTROLLER (a study) or SAMPLE/CONTROLLER (a sweep's kept runs), "
                    "'all' or 'none' (repeatable) [default: the animated runs of a study, the worst kept run of "
                    "each controller of a sweep].")] = None,
           package_path: Annotated[list[Path] | None, _PACKAGE_PATH] = None,
           meshes: Annotated[bool, _MESHES] = True,
           open_: Annotated[bool, typer.Option("--open", help="Open the page in the web browser.")] = False) -> None:
    """One self-contained HTML page of a study or sweep: scenario, sortable summary, figures, 3-D replays."""
    from ._status import waiting
    from .pages import report as _report

    with waiting(f"writing the report of {folder}"):
        path = _report(folder, out, replays=replay, looks=_looks(package_path, meshes))
    typer.echo(str(path))
    if open_:
        _open(path)


def _open(path: Path) -> None:
    """--open: the page in the web browser, or a warning line and exit code 1 when none could be started
    (the page is written either way; its path is on stdout)."""
    import webbrowser

    try:
        opened = webbrowser.open(path.resolve().as_uri())
    except webbrowser.Error:
        opened = False
    if not opened:
        _fail(f"--open: no web browser could be started here; open {path} yourself", EXIT_FAILED)


def _compact(v) -> str:
    """A gain for display: one number when every component has the same value."""
    import numpy as np

    v = np.atleast_1d(np.asarray(v, float))
    return f"{float(v[0]):.4g}" if v.size and (v == v[0]).all() else "[" + ", ".join(f"{x:.4g}" for x in v) + "]"


def _read(path: Path):
    from .results import read_result

    if not path.exists():
        raise FfsmError(f"{path}: file does not exist")
    try:
        return read_result(path, check=True)
    except FfsmError:
        raise
    except (OSError, ValueError) as exc:
        raise FfsmError(f"{path}: not a readable result file ({type(exc).__name__})") from None


def _exit_now_if_stuck(code) -> None:
    """A last guard at exit: were a thread of a stopped process pool still blocked (it should end within
    seconds of Ctrl-C), the interpreter would wait for it forever; end the process instead."""
    import threading

    others = [t for t in threading.enumerate() if t is not threading.main_thread() and not t.daemon]
    for t in others:
        t.join(timeout=5.0)
    if any(t.is_alive() for t in others):
        import os

        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code if isinstance(code, int) else EXIT_FAILED)


def _run_app() -> int:
    """The command line, with click's usage errors (a flag's value that is not an integer, a missing argument)
    as one line naming the option, like every other refusal (exit code 2); ``ffsm`` alone prints its help."""
    try:
        code = app(standalone_mode=False)
    except Exception as exc:
        # click's exceptions by name: typer may bring click or a copy of it of its own
        kinds = {c.__name__ for c in type(exc).__mro__}
        if "NoArgsIsHelpError" in kinds or ("ClickException" in kinds and "UsageError" not in kinds):
            exc.show()
            return exc.exit_code
        if "UsageError" in kinds:
            path = exc.ctx.command_path if exc.ctx is not None else "ffsm"
            typer.echo(f"ffsm: error: {exc.format_message()} (see {path} --help)".replace("\n", " "), err=True)
            return exc.exit_code
        if "Abort" in kinds:
            typer.echo("ffsm: interrupted", err=True)
            return EXIT_FAILED
        raise
    return code if isinstance(code, int) else EXIT_OK


def _no_dask_arrays() -> None:
    """Tell xarray, in this command's process, that no dask array will appear in it.

    xarray checks every new variable against dask's array type, and its first check imports dask.array
    (about 0.75 s of a run's start on this project's 2-core machine, issue 23) whenever dask is installed, as it
    is for `ffsm sweep --scheduler`. ffsm's commands build their Datasets from numpy arrays and never load one
    lazily, so the answer "no dask arrays" is true here; it is given only while dask.array is not yet imported,
    and only by the command line (a user's own process, which may use dask arrays, is left alone).
    """
    if "dask.array" in sys.modules:
        return
    try:
        from xarray.namedarray import pycompat

        class _Absent:
            available = False
            type = ()
            module = None

        pycompat._cached_duck_array_modules.setdefault("dask", _Absent())
    except (ImportError, AttributeError):  # another xarray: it only costs the import
        pass


def _no_dask_scheduler() -> None:
    """Let xarray's netCDF writer, in this command's process, find that no dask.distributed client is active
    without importing dask.distributed.

    To choose the lock it writes a file under, xarray asks which dask scheduler is active and imports
    dask.distributed to see whether it is a distributed client's (105 modules, about 0.25 s of a warm run on
    this project's 2-core machine, issue 23). While dask.distributed has not been imported in the process no
    client can exist; with no scheduler configured either, dask finds none and xarray answers "threaded",
    which is the answer here. With dask.distributed imported (``ffsm sweep --scheduler``) or a scheduler
    configured, xarray asks dask as before. Only the command line does this.
    """
    try:
        from xarray.backends import locks, writers

        ask_dask = locks.get_dask_scheduler

        def get_dask_scheduler(get=None, collection=None):
            if "distributed" in sys.modules or get is not None or collection is not None:
                return ask_dask(get, collection)
            try:
                from dask import config
            except ImportError:
                return None
            if config.get("scheduler", None) or config.get("get", None):  # a scheduler configured: dask decides
                return ask_dask(get, collection)
            return "threaded"  # what xarray answers when dask finds neither a configuration nor a client

        for module in (locks, writers):
            if getattr(module, "get_dask_scheduler", None) is ask_dask:
                module.get_dask_scheduler = get_dask_scheduler
    except (ImportError, AttributeError):  # another xarray: it only costs dask.distributed's import
        pass


# the commands that run the closed loop: a first run of them compiles it in a second process meanwhile
_LOOP_COMMANDS = frozenset({"run", "reproduce", "check", "sweep", "tune", "robustness"})


def _precompile(argv: list[str]) -> None:
    """Start the loop's background compile (:mod:`ffsm.precompile`) for a command that runs it, when it is not
    cached yet (not for its --help)."""
    if len(argv) > 1 and argv[1] in _LOOP_COMMANDS and not {"--help", "-h"} & set(argv[2:]):
        from .precompile import start

        start()


def main() -> None:
    _no_dask_arrays()
    _no_dask_scheduler()
    _precompile(sys.argv)
    try:
        sys.exit(_run_app())
    except SystemExit as exc:
        _exit_now_if_stuck(exc.code)
        raise
    except Exception:  # a bug, not bad input: keep the traceback for --debug, one line otherwise
        exc = sys.exc_info()[1]
        if "--debug" in sys.argv:
            import traceback

            traceback.print_exc()
            # --debug re-raises the errors _guard maps to bad input, to show where they came from: still code 2
            sys.exit(EXIT_BAD_INPUT if isinstance(exc, (FfsmError, OSError)) else EXIT_FAILED)
        typer.echo(f"ffsm: internal error: {type(exc).__name__}: {exc} (rerun with --debug for a traceback)", err=True)
        sys.exit(EXIT_FAILED)


if __name__ == "__main__":
    main()
