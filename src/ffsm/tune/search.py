"""``ffsm tune``: a controller's gains searched over an uncertainty set (docs/tuning.md).

The search. Each gain the controller's law scales (``TUNED``) gets a factor on its auto value
(THEORY §10c; the clipped sized gains even where auto refuses the controller), log-uniform in a box
([0.25, 4] unless the scenario's ``[tune] box`` narrows it); gains tied to another (PP-SMC's boundary
layer φ to η, PP-ASTDO's α_min, ω, η_α to α_0) move with it, the rest keep their auto values. Optuna's
TPE sampler proposes the factors: it takes the constraint natively (``Trial.set_constraint``: a trial is
feasible only when the funnel is kept on every training draw — a constraint, not a penalty), handles
one or two objectives (a Pareto front), and needs no gradient and few trials; CMA-ES, the other
candidate, takes no constraint in Optuna. Its RDB storage (SQLite in the output folder) is the study's
persistent state: rerunning the command resumes it.

Evaluation. A trial is a sweep (:func:`ffsm.sweep.run_sweep`, so every core or a Dask cluster, and a
trial cut off by Ctrl-C resumes from its stored samples) of a scenario file written with the trial's
gains, over the training draws: the scenario's ``[sweep]`` / ``[plant.random]`` distributions,
samples 0..M−1 of the training seed (``--min-margin``: feasible also needs the worst margin at least
that, or at least the auto gains' own on the same draws). Objectives, over those M runs: ``margin`` the smallest funnel
margin (maximised), ``tv`` the largest torque total variation, ``energy`` the largest control energy
(minimised).

Reproducibility. The sampler of trial k is seeded by (seed, k), so a trial's proposal depends only on the
stored trials before it and a resumed study proposes what an uninterrupted one would.

Verification. The winner (the feasible trial best in the first objective) is run on V fresh draws, a
sweep with another seed (no training sample shares a seed with them), beside the auto gains on the same
draws; only that set is reported as the result.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .._sigint import interruptible
from ..errors import FfsmError
from ..scenario import load
from ..scenario.load import read_text, scenario_text_for
from ..sweep import plan_of, run_sweep, wilson_interval
from ..sweep.job import TORQUE_COLUMNS

#: the gains a search scales, per controller: gain → the gains tied to it (scaled by the same factor)
TUNED = {
    "PPSMC": {"lam": (), "K": (), "eta": ("phi",)},
    "PPASTDO": {"lam": (), "K": (), "alpha0": ("alpha_min", "omega", "eta_alpha"), "mu": ()},
    "SuperTwisting": {"lam": (), "K": (), "k1": (), "k2": ()},
    "GJMComputedTorque": {"lam": (), "Kp": (), "Kd": ()},
    "TaskSMC": {"lam": (), "lam_task": (), "K": (), "eta": ("phi",)},
}
DEFAULT_BOX = (0.25, 4.0)
OBJECTIVES = {"margin": ("funnel_margin", "maximize", min), "tv": ("total_variation", "minimize", max),
              "energy": ("control_energy", "minimize", max)}
VERIFY_SAMPLES = 200
_SALT = 0x7E57  # the verification seed is drawn from (training seed, _SALT)


@dataclass
class Evaluation:
    """What a set of runs of one gain set gave (a trial's training draws, or a verification)."""

    gains: dict
    samples: int
    kept: int
    worst_margin: float
    worst_sample: int | None
    worst_seed: int | None
    values: dict  # objective name → its value over the runs
    folder: Path
    #: over the runs that kept the funnel, per joint (the joints' order): the command's largest |τ_j|
    #: (``torque_peak``) and the largest RMS (``torque_rms``), N m; None without a kept run
    torque: dict = field(default_factory=dict)

    @property
    def wilson(self) -> tuple[float, float]:
        return wilson_interval(self.kept, self.samples)


@dataclass
class TuneResult:
    """What ``ffsm tune`` found and verified (module docstring)."""

    out: Path
    controller: str
    objectives: tuple[str, ...]
    trials: int
    feasible: int
    best: Evaluation | None  # the winner on the training draws (None: no feasible trial)
    tuned: Evaluation | None  # the winner on the fresh draws
    auto: Evaluation  # the auto gains on the same fresh draws
    auto_refused: str | None  # why auto sizing refuses this controller here (None: it accepts)
    train_seed: int
    verify_seed: int
    history: list = field(default_factory=list)  # per trial: number, state, values, feasible, factors
    pareto: list = field(default_factory=list)  # trial numbers on the feasible Pareto front (two objectives)
    min_margin: float = 0.0  # the worst training margin a feasible trial kept at least (0: the funnel kept)
    paths: dict = field(default_factory=dict)
    joints: list = field(default_factory=list)  # the plant's joints, the order of Evaluation.torque
    tau_limits: list = field(default_factory=list)  # the plant's actuator limit per joint, N m (None: none)


def _seed_of(*words: int) -> int:
    return int(np.random.SeedSequence([int(w) % 2**63 for w in words]).generate_state(1, np.uint32)[0])


def _plain(v):
    """A gain as TOML writes it: a float, or a list of floats."""
    return [float(x) for x in v] if np.ndim(v) else float(v)


def scaled_gains(auto: dict, kind: str, factors: dict[str, float]) -> dict:
    """The auto gains with each tuned gain (and those tied to it) times its factor."""
    out = {k: _plain(v) for k, v in auto.items() if k != "discretization"}
    for g, f in factors.items():
        for name in (g, *TUNED[kind][g]):
            if name in out:
                out[name] = _plain(np.asarray(out[name], float) * f)
    return out


def scenario_with_gains(text: str, base_dir: Path, kind: str, gains: dict) -> str:
    """The scenario's text with controller ``kind`` alone, its gains explicit, and a URDF path made absolute
    (the trial's file lives in the output folder)."""
    return scenario_text_for(text, base_dir, [kind], lambda data: data["controllers"][kind].update(gains=gains))


def _evaluate(path: Path, out: Path, samples: int, kind: str, seed: int, objectives, *, workers, scheduler,
              horizon, progress, gains: dict) -> Evaluation:
    """A sweep of the scenario file ``path`` into ``out`` (resumed if stored), and what it says."""
    res = run_sweep(path, out, samples, controllers=[kind], workers=workers, scheduler=scheduler,
                    horizon=horizon, seed=seed, keep_worst=1, figures=False, progress=progress)
    if res.interrupted:
        raise KeyboardInterrupt
    df = res.table
    df = df[df["controller"] == kind]
    ok = df["status"] == "ok"
    margin = df["funnel_margin"].astype(float).fillna(-1.0)
    worst = int(margin.values.argmin()) if len(df) else None
    values = {}
    for name in objectives:
        col, _, pick = OBJECTIVES[name]
        if name == "margin":  # over every run: a run that left the funnel has its (negative) margin
            values[name] = float(pick(margin)) if len(df) else -1.0
        else:  # the torque of the runs that kept the funnel (a run cut short at a violation says nothing of it)
            x = df[col].astype(float)[ok]
            values[name] = float(pick(x.fillna(math.inf))) if len(x) else math.inf
    return Evaluation(gains, samples, int(ok.sum()), float(margin.min()),
                      None if worst is None else int(df["sample"].values[worst]),
                      None if worst is None else int(df["seed"].values[worst]), values, out, _torque(df[ok]))


def _torque(kept) -> dict:
    """Per joint, over the runs ``kept`` (rows that kept the funnel): the largest of each TORQUE_COLUMNS list."""
    out = {}
    for col in TORQUE_COLUMNS:
        rows = [json.loads(x) for x in (kept[col] if col in kept else ()) if isinstance(x, str)]
        if rows:
            a = np.array([[math.nan if v is None else v for v in r] for r in rows], float)
            out[col] = [None if not np.isfinite(x) else float(x) for x in np.nanmax(np.where(np.isnan(a), -np.inf, a),
                                                                                     axis=0)]
        else:
            out[col] = None
    return out


def actuator_limits(case) -> list:
    """The plant's saturation per joint (THEORY §12b: [plant.actuators] tau_max, the URDF's effort by default),
    N m, None where the torque is not clipped: what a trial's runs deliver at most."""
    from ..sim.features import saturation_limits

    f = case.sim_kwargs.get("features")
    lim = np.full(case.plant.n, np.inf) if f is None else saturation_limits(f.actuators, case.plant, f.where)
    return [float(x) if np.isfinite(x) else None for x in lim]


def _box(case, kind: str) -> dict[str, tuple[float, float]]:
    spec = case.scenario.tune
    box = {g: DEFAULT_BOX for g in TUNED[kind]}
    for g, rng in (spec.box.items() if spec is not None else ()):
        if g not in TUNED[kind]:
            raise FfsmError(f"{case.source}: tune.box.{g}: not a gain ffsm tune searches for {kind}; expected one "
                            f"of {', '.join(TUNED[kind])}")
        box[g] = (float(rng[0]), float(rng[1]))
    return box


def check_box(box: dict, auto_gains: dict, kind: str, text: str, base_dir: Path, source: str) -> None:
    """Refuse, before any trial, a box whose gains ffsm would refuse: the scenario written with the gains at
    each corner of the box (every factor at its low or high end) is validated as every trial's file is, and
    the first refusal names ``tune.box`` and the gain it came from (``[1e-300, 1e300]`` would otherwise
    pass and stop the study at its first trial, naming that trial's file)."""
    import itertools

    from ..scenario import parse

    names = list(box)
    for ends in itertools.product((0, 1), repeat=len(names)):
        factors = {g: box[g][e] for g, e in zip(names, ends, strict=True)}
        try:
            parse(scenario_with_gains(text, base_dir, kind, scaled_gains(auto_gains, kind, factors)), source)
        except FfsmError as exc:
            why = str(exc).splitlines()[0].removeprefix(f"{source}: ")
            hit = next((g for g in names for t in (g, *TUNED[kind][g]) if f"gains.{t}:" in why), None)
            at = ", ".join(f"{g} × {f:g}" for g, f in factors.items())
            where = f"tune.box.{hit} = [{box[hit][0]:g}, {box[hit][1]:g}]" if hit else "tune.box"
            raise FfsmError(f"{source}: {where}: the auto gains scaled to a corner of the box ({at}) are refused "
                            f"({why}); expected a box whose gains ffsm accepts") from None


#: the tables every Optuna study storage has (its schema's version and its studies)
_STUDY_TABLES = frozenset({"studies", "version_info"})


def study_storage(path: Path) -> str:
    """The storage URL of the study kept in ``path`` (``OUT/tune.db``), after checking that the file, if there,
    is such a study: a regular file, a SQLite database that reads whole, with the tables of one (an empty
    database is a new study). Anything else (random bytes, a file cut short, a text file, a folder, another
    program's SQLite database, which Optuna would add its tables to) is one line naming the file."""
    import contextlib
    import sqlite3

    from .._files import checked

    path = Path(path).resolve()
    fix = "remove it to start the study over, or use another --out"
    if path.exists() or path.is_symlink():
        checked(path, f"the tuning study ffsm tune keeps (SQLite); {fix}", limit=None)
        try:
            with contextlib.closing(sqlite3.connect(path.as_uri() + "?mode=ro", uri=True)) as db:
                health = db.execute("PRAGMA quick_check").fetchone()[0]
                tables = {r[0] for r in db.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
        except sqlite3.Error as exc:
            raise FfsmError(f"{path}: not a readable SQLite database ({exc}), expected the tuning study ffsm tune "
                            f"keeps; {fix}") from None
        if health != "ok":
            raise FfsmError(f"{path}: a damaged SQLite database ({str(health).splitlines()[0]}), expected the tuning "
                            f"study ffsm tune keeps; {fix}")
        if tables and not _STUDY_TABLES <= tables:
            raise FfsmError(f"{path}: another program's SQLite database (tables {', '.join(sorted(tables)[:5])}), "
                            f"expected the tuning study ffsm tune keeps; {fix}")
    return f"sqlite:///{path}"


@interruptible
def tune(scenario, out, controller: str, *, trials: int, samples: int, objectives=("margin",),
         min_margin: float | str = 0.0, verify_samples: int = VERIFY_SAMPLES, seed: int | None = None,
         workers: int | None = None, scheduler=None, horizon: float | None = None, progress: bool = False,
         say=None) -> TuneResult:
    """Search ``controller``'s gains over the scenario's draws and verify the winner (module docstring).

    ``objectives``: one or two of ``margin``, ``tv``, ``energy`` (two: a Pareto front, the winner best in
    the first). ``min_margin``: feasible also needs the worst training margin ≥ this (``"auto"``: the auto
    gains' own worst margin on the training draws, run first), e.g. to trade torque for nothing in margin.
    ``seed``: the training draws' seed (default: the scenario's sweep seed). Rerunning with the
    same arguments resumes the study in ``out`` (its trials are kept); other arguments are refused.
    ``say``: a callable taking one line per trial.
    """
    import optuna

    say = say or (lambda line: None)
    path = Path(scenario)
    objectives = tuple(dict.fromkeys(objectives))
    if not (min_margin == "auto" or (isinstance(min_margin, (int, float)) and not isinstance(min_margin, bool)
                                     and math.isfinite(min_margin) and min_margin < 1.0)):
        raise FfsmError(f"--min-margin {min_margin}: expected a number below 1 (a funnel margin) or 'auto'")
    for name in objectives:
        if name not in OBJECTIVES:
            raise FfsmError(f"--objective {name}: expected one of {', '.join(OBJECTIVES)}")
    if not 1 <= len(objectives) <= 2:
        raise FfsmError(f"--objective given {len(objectives)} times: expected one, or two for a Pareto front")
    for flag, v, low in (("--trials", trials, 1), ("--samples", samples, 1), ("--verify-samples", verify_samples, 1)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < low:
            raise FfsmError(f"{flag} {v}: expected an integer ≥ {low}")
    case = load(path)
    if controller not in case.scenario.controllers:
        raise FfsmError(f"{path}: controllers: no table [controllers.{controller}] (the scenario has "
                        f"{', '.join(case.scenario.controllers)}); ffsm tune searches one of them")
    if controller not in TUNED:
        raise FfsmError(f"--controller {controller}: ffsm tune searches {', '.join(TUNED)}")
    plan = plan_of(case, seed)
    if not plan.draws:
        raise FfsmError(f"{path}: nothing to draw: ffsm tune needs a [sweep] table or [plant.random] spreads "
                        "(the uncertainty set the gains must hold on)")
    box = _box(case, controller)
    spec = case.scenario.controllers[controller]
    auto_refused = None
    if spec.auto:
        sized = case.sized(controller)
        auto_gains = {**sized.gains, **spec.explicit_gains}
        if not sized.feasible:
            auto_refused = sized.why(case.scenario.timing.Ts, case.funnel.rho_inf)
    else:
        auto_gains = dict(spec.explicit_gains)
    missing = [g for g in TUNED[controller] if g not in auto_gains]
    for g in missing:
        box.pop(g)
    text, base_dir = read_text(path), path.resolve().parent
    check_box(box, auto_gains, controller, text, base_dir, str(path))
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    train_seed = plan.seed
    verify_seed = _seed_of(train_seed, _SALT)
    settings = {"scenario": hashlib.sha256(text.encode()).hexdigest()[:16], "controller": controller,
                "objectives": list(objectives), "samples": samples, "seed": train_seed, "horizon": horizon,
                "min_margin": min_margin,
                "box": {g: list(b) for g, b in box.items()}}
    storage = study_storage(out / "tune.db")
    directions = [OBJECTIVES[o][1] for o in objectives]
    optuna.logging.set_verbosity(optuna.logging.WARNING)

    def study_for(k: int):
        from sqlalchemy.exc import SQLAlchemyError

        sampler = optuna.samplers.TPESampler(seed=_seed_of(train_seed, k), n_startup_trials=min(8, max(2, trials // 3)))
        try:
            return optuna.create_study(study_name="ffsm-tune", storage=storage, sampler=sampler,
                                       directions=directions, load_if_exists=True)
        except SQLAlchemyError as exc:  # what study_storage could not see (a file changed since)
            raise FfsmError(f"{out / 'tune.db'}: the tuning study cannot be opened ({type(exc).__name__}: "
                            f"{str(exc.orig if getattr(exc, 'orig', None) else exc).splitlines()[0]})") from None

    # trials' stored samples are this study's only as its tune.db says (its settings): never without it
    kept = sorted((out / "trials").glob("*/sweep/rows/s*.parquet"))
    lost = (f"{out}: holds the stored samples of {len({p.parent.parent.parent for p in kept})} trial(s) in trials/ "
            "but {}: what they are trials of is unknown; use another --out, or remove the folder to start over")
    if kept and not (out / "tune.db").exists():
        raise FfsmError(lost.format("no tune.db"))
    study = study_for(0)
    stored = study.user_attrs.get("settings")
    if stored is None:
        if kept or study.get_trials(deepcopy=False):
            raise FfsmError(lost.format("its tune.db records no settings") if kept else
                            f"{out / 'tune.db'}: holds trials but no settings; use another --out, or remove the "
                            "folder to start over")
        study.set_user_attr("settings", settings)
    elif stored != json.loads(json.dumps(settings)):
        diff = [k for k in settings if json.loads(json.dumps(settings))[k] != stored.get(k)]
        raise FfsmError(f"{out}: holds a tuning study with other settings ({', '.join(diff)} differ); "
                        "use another --out")
    # a trial cut off mid-way: failed in the study, its factors proposed again first (its samples are stored)
    for t in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.RUNNING,)):
        study.tell(t.number, state=optuna.trial.TrialState.FAIL)
        study.enqueue_trial(t.params, skip_if_exists=False)

    def done() -> int:
        return len(study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.COMPLETE,)))

    kw = dict(workers=workers, scheduler=scheduler, horizon=horizon, progress=progress)
    auto_plain = {k: _plain(v) for k, v in auto_gains.items() if k != "discretization"}
    ap = out / "auto.toml"
    ap.write_text(scenario_with_gains(text, base_dir, controller, auto_plain), encoding="utf-8")
    floor = float(min_margin) if min_margin != "auto" else None
    if floor is None:  # the auto gains on the training draws set the margin a trial must keep
        say(f"the auto gains on the {samples} training draws (--min-margin auto)")
        floor = _evaluate(ap, out / "trials" / "auto" / "sweep", samples, controller, train_seed, objectives,
                          gains=auto_plain, **kw).worst_margin
    while done() < trials:
        study = study_for(done())  # seeded by how many trials are complete: a resumed study proposes the same
        trial = study.ask({g: optuna.distributions.FloatDistribution(lo, hi, log=True) for g, (lo, hi) in box.items()})
        gains = scaled_gains(auto_gains, controller, trial.params)
        tag = hashlib.sha256(json.dumps(trial.params, sort_keys=True).encode()).hexdigest()[:12]
        folder = out / "trials" / tag
        folder.mkdir(parents=True, exist_ok=True)
        tpath = folder / "scenario.toml"
        tpath.write_text(scenario_with_gains(text, base_dir, controller, gains), encoding="utf-8")
        ev = _evaluate(tpath, folder / "sweep", samples, controller, train_seed, objectives, gains=gains, **kw)
        # the draws that left the funnel, how far the worst went, and how far it is below the margin asked for
        violation = float(samples - ev.kept) + (0.0 if ev.kept == samples else max(0.0, -ev.worst_margin))
        violation += max(0.0, floor - ev.worst_margin) if floor > 0.0 else 0.0
        trial.set_constraint("funnel", violation)  # feasible ⟺ ≤ 0: kept on every training draw
        for key, v in (("violation", violation), ("kept", ev.kept), ("worst_margin", ev.worst_margin),
                       ("folder", str(folder.relative_to(out)))):
            trial.set_user_attr(key, v)
        study.tell(trial, [ev.values[o] for o in objectives])
        say(f"trial {done()}/{trials}: {', '.join(f'{g}×{f:.3g}' for g, f in trial.params.items())}: kept "
            f"{ev.kept}/{samples}, worst margin {ev.worst_margin:.3g}"
            + "".join(f", {o} {ev.values[o]:.4g}" for o in objectives if o != "margin"))

    complete = study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.COMPLETE,))
    feasible = [t for t in complete if t.user_attrs.get("violation", 1.0) <= 0.0]
    sign = 1.0 if directions[0] == "maximize" else -1.0
    history = [{"number": t.number, "values": list(t.values), "feasible": t in feasible,
                "kept": t.user_attrs.get("kept"), "worst_margin": t.user_attrs.get("worst_margin"),
                "factors": dict(t.params)} for t in complete]
    pareto = _front(feasible, directions) if len(objectives) == 2 else []
    best_t = max(feasible, key=lambda t: sign * t.values[0]) if feasible else None
    best = None
    if best_t is not None:
        gains = scaled_gains(auto_gains, controller, best_t.params)
        best = Evaluation(gains, samples, int(best_t.user_attrs["kept"]), float(best_t.user_attrs["worst_margin"]),
                          None, None, dict(zip(objectives, best_t.values, strict=True)),
                          out / best_t.user_attrs["folder"])
    # verification on fresh draws: the winner and the auto gains, the same samples of another seed, each with every
    # objective's value (the searched ones and the others: tune.json states margin, TV and energy of both)
    vdir = out / "verify"
    vdir.mkdir(exist_ok=True)
    say(f"verifying on {verify_samples} fresh draws (seed {verify_seed})")
    tuned = None
    if best is not None:  # the winner's own folder: more trials may find another winner, verified anew
        vp = vdir / "tuned.toml"
        vp.write_text(scenario_with_gains(text, base_dir, controller, best.gains), encoding="utf-8")
        tuned = _evaluate(vp, vdir / "tuned" / Path(best_t.user_attrs["folder"]).name, verify_samples, controller,
                          verify_seed, tuple(OBJECTIVES), gains=best.gains, **kw)
    auto = _evaluate(ap, vdir / "auto", verify_samples, controller, verify_seed, tuple(OBJECTIVES), gains=auto_plain,
                     **kw)
    result = TuneResult(out, controller, objectives, len(complete), len(feasible), best, tuned, auto, auto_refused,
                        train_seed, verify_seed, history, pareto, min_margin=floor, joints=list(case.plant.joint_names),
                        tau_limits=actuator_limits(case))
    from .page import write_outputs

    result.paths = write_outputs(result, case, path)
    return result


def _front(trials, directions) -> list[int]:
    """The feasible trials no other feasible trial dominates (two objectives)."""
    s = np.array([[v if d == "maximize" else -v for v, d in zip(t.values, directions, strict=True)] for t in trials])
    front = []
    for i, t in enumerate(trials):
        dominated = np.any(np.all(s >= s[i], axis=1) & np.any(s > s[i], axis=1))
        if not dominated:
            front.append(t.number)
    return front


__all__ = ["tune", "TuneResult", "Evaluation", "TUNED", "OBJECTIVES", "scaled_gains", "scenario_with_gains"]
