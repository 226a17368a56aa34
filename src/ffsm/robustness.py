"""``ffsm robustness``: each controller's boundary along one plant factor at a time (docs/robustness.md,
THEORY §14a).

A *factor* is one scalar the scenario file sets (the camera's tool-position noise, the joint disturbance's
amplitude, the torque saturation, the sample time; with issue 24's plant tables, the sensor delay, the joint
stiffness, the friction and the actuator bandwidth), with a benign value, a direction in which it gets worse
and a stated limit (:data:`FACTORS`). "Kept at a value": the funnel kept (status ``ok``) on every one of the
M draws of the scenario's ``[sweep]`` uncertainty with the factor set to that value (the scenario's own plant,
as ``ffsm run`` runs it, when M = 1 or it has no ``[sweep]``). Each value is a sweep
(:func:`ffsm.sweep.run_sweep`: the local pool or a Dask cluster, resumed from what is stored), with the same
seed at every value: the same draws and run seeds (common random numbers), so two values differ only by the
factor.

The boundary (THEORY §14a). From the benign value the bracket steps geometrically (×2 the way the factor gets
worse; a delay in samples 0, 1, 2, 4, ...) until the funnel is lost, or the limit is reached and kept ("kept
up to the limit"); the benign value lost is "failed at the benign value". Then K bisection steps between the
last value kept and the first lost (the geometric mean; a delay: the middle sample). Evaluations: one at the
benign value, one per bracket step up to and including the first loss, then at most K. Resolution: failed /
held ≤ 2^(2^−K) × (1 + 10^−3) for a geometric factor (a bracket cut at the limit is narrower), failed − held ≤
⌈n / 2^K⌉ samples for a delay whose bracket is (n, 2n]. Every evaluated value is rounded to 4 significant
digits first (the 10^−3), so the value printed is the value run (bisection stops early when rounding leaves
no value strictly inside). A value ffsm refuses to run (the plant's substeps over their cap, the auto gains
refused at that T_s: a scenario, control or model error of the scenario written at that value; any other
error, of the output folder or the cluster, stops the study) counts as not
kept and is recorded with its one-line reason, and so does a value whose every draw was refused before it
started (the sweep's status ``refused``; some draws refused and others run: not kept, a loss). When the first
value not kept is such a refusal, the boundary is "refused" (kept up to the last value run, the tool's reach
ends there), not a loss of the funnel. A refusal at the benign value stops the study: the scenario itself is
refused. It assumes the funnel, once lost along the factor, stays lost (monotone); the figure shows every
evaluated margin to judge that.
"""

from __future__ import annotations

import hashlib
import json
import math
import time
import typing
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from ._sigint import interruptible
from .errors import ControlError, FfsmError, ModelError, ScenarioError
from .scenario import Case, load
from .scenario.load import check_timing, read_text, scenario_text_for
from .scenario.schema import Scenario
from .sim.simulate import check_seed
from .sweep import run_sweep

#: the study's outcome along one factor, per controller
BRACKETED, KEPT_TO_LIMIT, FAILED_AT_BENIGN, REFUSED = "bracketed", "kept_to_limit", "failed_at_benign", "refused"
DIGITS = 4  # significant digits of every evaluated value (the value printed is the value run)
_MAX_BRACKET = 200  # bracket steps at most (×2 each: far beyond any limit's ratio to its benign value)
STEPS = 4  # default K: failed / held ≤ 2^(1/16) ≈ 1.044


def rounded(x: float) -> float:
    """``x`` to :data:`DIGITS` significant digits."""
    return float(f"{x:.{DIGITS}g}")


# --------------------------------------------------------------------------- the factors


@dataclass(frozen=True)
class Factor:
    """One factor of the study: the field it sets, its unit, the way it gets worse, its benign value and limit.

    ``worse``: ``"up"`` (the largest value kept is the boundary: delay, noise, disturbance, friction) or
    ``"down"`` (the lowest: stiffness, bandwidth, torque bound). ``table``: the scenario table the schema must
    have (``"plant.joints"``); ``benign(data, case)``, ``limit(data, case)``: the start and the stated limit;
    ``apply(data, value, case)``: sets the field(s) in the scenario's TOML data; ``absent(data, case)``: why the
    scenario cannot vary it (None: it can). ``integer``: an integer number of samples T_s (a delay).
    """

    name: str
    what: str
    unit: str
    worse: str
    field: str
    limit_text: str
    benign: Callable
    limit: Callable
    apply: Callable
    table: str | None = None
    absent: Callable | None = None
    integer: bool = False
    words: str = ""  # "largest", "lowest", "highest": how the docs and the table say the boundary

    @property
    def up(self) -> bool:
        return self.worse == "up"


def _ts(data: dict) -> float:
    return float(data.get("timing", {}).get("Ts", 1e-3))


def _largest(v) -> float:
    """The largest magnitude of one number, a list of them or a table {name: number} (0 if none)."""
    if isinstance(v, dict):
        v = list(v.values())
    return float(np.max(np.abs(np.asarray(v, float)))) if v is not None and np.size(v) else 0.0


def _scaled(v, value: float):
    """``v`` (a number, list or {name: number} table) scaled so that its largest magnitude is ``value``."""
    f = value / _largest(v)
    if isinstance(v, dict):
        return {k: float(x) * f for k, x in v.items()}
    return [float(x) * f for x in v] if isinstance(v, list) else float(v) * f


def _disturbance_absent(data, case):
    jt = data.get("disturbance", {}).get("joint_torque")
    if jt is None or _largest(jt.get("amplitude", 0.0)) == 0.0:
        return ("the scenario has no joint disturbance to scale: add [disturbance] joint_torque = "
                "{ amplitude = 0.5, omega = 1.0 } (N m, rad/s)")
    return None


def _set_disturbance(data, value, case):
    jt = data["disturbance"]["joint_torque"]
    jt["amplitude"] = _scaled(jt["amplitude"], value)  # its shape kept: every component scaled by one factor


def _set_sensor(key):
    def apply(data, value, case):
        data.setdefault("sensors", {})[key] = float(value)
    return apply


def _tau_max_of(data, kind) -> float | None:
    t = data["controllers"][kind].get("tau_max")
    return None if t is None else _largest(t)


def _set_tau_max(data, value, case):
    for spec in data["controllers"].values():  # the written scenario holds one controller
        spec["tau_max"] = float(value)


def _set_ts(data, value, case):
    data.setdefault("timing", {})["Ts"] = float(value)


def _table(data, dotted: str) -> dict:
    d = data
    for k in dotted.split("."):
        d = d.setdefault(k, {})
    return d


def _first(data, dotted: str, key: str):
    d = data
    for k in dotted.split("."):
        d = d.get(k, {}) if isinstance(d, dict) else {}
    v = d.get(key) if isinstance(d, dict) else None
    return None if v is None else _largest(v)


def _set_latency(data, value, case):
    t = _table(data, "plant.latency")
    for k in ("encoders", "base", "tool"):
        t[k] = float(value)


def _set_in(dotted, key):
    """Set ``[dotted] key`` to ``value``: per-joint values given (a list, a table) scaled, their largest to it."""
    def apply(data, value, case):
        t = _table(data, dotted)
        old = t.get(key)
        t[key] = _scaled(old, value) if old is not None and _largest(old) > 0 else float(value)
    return apply


def _set_stiffness(data, value, case):
    """``[plant.joints] stiffness`` to ``value`` (per-joint values scaled, their largest to it) and the damping with
    it as √stiffness, so that each joint's damping ratio ζ = D / (2 √(K B)) stays the scenario's (THEORY §12b):
    with the damping held instead, a soft joint would pass the motor's torque through its damper, a viscous
    coupling, not a flexible joint."""
    t = _table(data, "plant.joints")
    k0 = t.get("stiffness")
    k_ref = _largest(k0) if k0 is not None and _largest(k0) > 0 else _default("plant.joints", "stiffness", 1e4)
    d0 = t.get("damping")
    d0 = _default("plant.joints", "damping", 0.0) if d0 is None else d0
    t["stiffness"] = _scaled(k0, value) if k0 is not None and _largest(k0) > 0 else float(value)
    if _largest(d0) > 0:
        t["damping"] = _scaled(d0, _largest(d0) * float(np.sqrt(value / k_ref)))


def _set_friction(data, value, case):
    t = _table(data, "plant.friction")
    c0, s0 = t.get("coulomb"), t.get("static")
    ratio = _largest(s0) / _largest(c0) if c0 is not None and s0 is not None and _largest(c0) > 0 else 1.0
    f = max(ratio, 1.0)  # static ≥ coulomb, their ratio kept; per-joint values scaled, the largest to value
    t["coulomb"] = _scaled(c0, value) if c0 is not None and _largest(c0) > 0 else float(value)
    t["static"] = _scaled(s0, value * f) if s0 is not None and _largest(s0) > 0 else float(value) * f


#: the factors, by name (a new one is one more entry)
FACTORS: dict[str, Factor] = {f.name: f for f in (
    Factor("disturbance", "the joint disturbance's amplitude (its largest component)", "N m", "up",
           "disturbance.joint_torque.amplitude", "2^10 × the scenario's",
           benign=lambda d, c: _largest(d["disturbance"]["joint_torque"]["amplitude"]),
           limit=lambda d, c: 2.0**10 * _largest(d["disturbance"]["joint_torque"]["amplitude"]),
           apply=_set_disturbance, absent=_disturbance_absent, words="largest"),
    Factor("tool_noise", "the camera's tool-position noise (standard deviation)", "m", "up",
           "sensors.tool_position", "the funnel's largest initial width ρ0",
           benign=lambda d, c: _first(d, "sensors", "tool_position") or 1e-5,
           limit=lambda d, c: _largest(d["funnel"]["rho0"]), apply=_set_sensor("tool_position"),
           words="largest"),
    Factor("tau_max", "the actuator saturation |τ| ≤ τ_max", "N m", "down", "controllers.NAME.tau_max",
           "2^-16 × the benign value",
           benign=lambda d, c: _first(d, "controllers." + next(iter(d["controllers"])), "tau_max") or 1e3,
           limit=lambda d, c: 2.0**-16 * (_first(d, "controllers." + next(iter(d["controllers"])), "tau_max")
                                          or 1e3),
           apply=_set_tau_max, words="lowest"),
    Factor("Ts", "the control period T_s", "s", "up", "timing.Ts", "min(2^6 × the scenario's, horizon / 20)",
           benign=lambda d, c: _ts(d), limit=lambda d, c: min(64 * _ts(d), float(c.sim_kwargs["horizon"]) / 20),
           apply=_set_ts, words="largest"),
    # issue 24's plant tables (part 1): their fields are a contract; a scenario schema without the table refuses
    Factor("delay", "the sensors' delay (encoders, base, tool; an integer number of samples)", "s", "up",
           "plant.latency.encoders/base/tool", "min(2^10 samples, horizon / 4)", table="plant.latency",
           integer=True,
           benign=lambda d, c: max((_first(d, "plant.latency", k) or 0.0) for k in ("encoders", "base", "tool")),
           limit=lambda d, c: min(2**10 * _ts(d), float(c.sim_kwargs["horizon"]) / 4),
           apply=_set_latency, words="largest"),
    Factor("stiffness", "the flexible joints' stiffness, their damping with it as √stiffness (the damping ratio "
           "kept; the other [plant.joints] fields the scenario's or their defaults)", "N m/rad", "down",
           "plant.joints.stiffness, damping", "2^-20 × the benign value", table="plant.joints",
           benign=lambda d, c: _first(d, "plant.joints", "stiffness") or _default("plant.joints", "stiffness", 1e4),
           limit=lambda d, c: 2.0**-20 * (_first(d, "plant.joints", "stiffness")
                                          or _default("plant.joints", "stiffness", 1e4)),
           apply=_set_stiffness, words="lowest"),
    Factor("friction", "the joints' Coulomb friction (static kept at its ratio to it, ≥ 1, or equal to it where "
           "the scenario declares no coulomb and static; the other [plant.friction] fields the scenario's or their "
           "defaults)", "N m", "up",
           "plant.friction.coulomb, static", "2^16 × the benign value", table="plant.friction",
           benign=lambda d, c: _first(d, "plant.friction", "coulomb") or 1e-3,
           limit=lambda d, c: 2.0**16 * (_first(d, "plant.friction", "coulomb") or 1e-3),
           apply=_set_friction, words="highest"),
    Factor("bandwidth", "the actuators' first-order bandwidth", "Hz", "down", "plant.actuators.bandwidth",
           "2^-16 × the benign value", table="plant.actuators",
           benign=lambda d, c: _first(d, "plant.actuators", "bandwidth") or 0.5 / _ts(d),
           limit=lambda d, c: 2.0**-16 * (_first(d, "plant.actuators", "bandwidth") or 0.5 / _ts(d)),
           apply=_set_in("plant.actuators", "bandwidth"), words="lowest"),
)}


def _schema_table(table: str):
    """The schema's model of ``table`` (``"plant.joints"`` → its pydantic model), or None if it has none."""
    from pydantic import BaseModel

    model = Scenario
    for key in table.split("."):
        fields = getattr(model, "model_fields", {})
        if key not in fields:
            return None
        ann = fields[key].annotation
        subs = [a for a in (ann, *typing.get_args(ann)) if isinstance(a, type) and issubclass(a, BaseModel)]
        model = subs[0] if subs else None
    return model


def schema_has(table: str | None) -> bool:
    """Whether this ffsm's scenario schema has ``table`` (``"plant.joints"``): read from the schema itself."""
    return table is None or _schema_table(table) is not None


def _default(table: str, key: str, fallback: float) -> float:
    """The schema's default of ``[table] key`` when it is a number (the value a table without the key gets), else
    ``fallback``."""
    model = _schema_table(table)
    f = getattr(model, "model_fields", {}).get(key)
    v = None if f is None else f.default
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) and v > 0 else fallback


def check_factor(name: str, data: dict, case: Case, source) -> Factor:
    """The factor ``name``, or one line why it cannot be varied here."""
    f = FACTORS.get(name)
    if f is None:
        raise FfsmError(f"--factor {name}: unknown factor; expected one of {', '.join(FACTORS)}")
    if not schema_has(f.table):
        raise FfsmError(f"--factor {name}: sets [{f.table}] ({f.field}), which this ffsm's scenarios do not have "
                        f"(issue 24 part 1); add the [{f.table}] table to the scenario schema first")
    why = f.absent(data, case) if f.absent is not None else None
    if why:
        raise FfsmError(f"{source}: --factor {name}: {why}")
    return f


def applicable(data: dict, case: Case) -> list[str]:
    """The factors this scenario can vary (the default of ``--factor``)."""
    return [n for n, f in FACTORS.items() if schema_has(f.table) and (f.absent is None or not f.absent(data, case))]


# --------------------------------------------------------------------------- the search (THEORY §14a)


class ValueRefused(FfsmError):
    """Raised by a search's predicate: ffsm refuses to run the scenario at this value (the message says why;
    ``reason``, the line the study records: the refusal itself, without the files' paths)."""

    def __init__(self, message: str, reason: str | None = None):
        super().__init__(message)
        self.reason = reason or message.splitlines()[0]


@dataclass
class Search:
    """The bracket and bisection along one factor: ``held`` the last value kept (None: failed at the benign
    value), ``failed`` the first not kept (None: kept up to the limit), ``evaluated`` (value, kept) in order,
    ``refused`` (value, reason) of the values ffsm refused to run (status ``refused``: ``failed`` is one)."""

    status: str
    held: float | None
    failed: float | None
    benign: float
    limit: float
    bracket: tuple[float | None, float | None]
    evaluated: list = field(default_factory=list)
    refused: list = field(default_factory=list)
    held_margin: float | None = None  # the worst margin at ``held`` (:func:`sharpen`)
    checked: list = field(default_factory=list)  # (value, kept) of the values checked below ``held``
    shape: str = ""  # "", KNIFE_EDGE or NOT_MONOTONE (:func:`sharpen`)

    @property
    def evaluations(self) -> int:
        return len(self.evaluated) + len(self.checked)


def search(kept_at: Callable[[float], bool], benign: float, limit: float, *, up: bool, steps: int,
           quantum: float | None = None) -> Search:
    """The boundary of a monotone predicate ``kept_at`` (module docstring): from ``benign``, ×2 (``up``) or ÷2
    until it fails or ``limit`` is reached, then ``steps`` bisection steps. ``quantum``: an integer factor, in
    multiples of it (a delay in samples T_s): the bracket 0, 1, 2, 4, ... and the middle sample.
    ``kept_at`` raising :class:`ValueRefused`: that value is not kept, its reason recorded (module docstring);
    at the benign value the refusal is raised on."""
    seen: dict[float, bool] = {}
    order: list[tuple[float, bool]] = []
    refused: dict[float, str] = {}

    def ok(v: float) -> bool:
        if v not in seen:
            try:
                seen[v] = bool(kept_at(v))
            except ValueRefused as exc:
                if not order:  # the benign value: the scenario itself is refused
                    raise
                seen[v], refused[v] = False, exc.reason
            order.append((v, seen[v]))
        return seen[v]

    def done(status, held, failed, b, lim, bracket) -> Search:
        if status == BRACKETED and failed in refused:
            status = REFUSED
        return Search(status, held, failed, b, lim, bracket, order, sorted(refused.items()))

    if quantum is not None:
        to_n = lambda v: int(round(v / quantum))  # noqa: E731
        to_v = lambda n: float(f"{n * quantum:.12g}")  # noqa: E731  (n samples, in the factor's unit)
        n0, n_lim = to_n(benign), max(to_n(limit), to_n(benign))
        if not ok(to_v(n0)):
            return done(FAILED_AT_BENIGN, None, to_v(n0), to_v(n0), to_v(n_lim), (None, to_v(n0)))
        n = n0
        for _ in range(_MAX_BRACKET):
            if n >= n_lim:
                return done(KEPT_TO_LIMIT, to_v(n), None, to_v(n0), to_v(n_lim), (to_v(n), None))
            nxt = min(max(1, 2 * n), n_lim)
            if not ok(to_v(nxt)):
                break
            n = nxt
        else:
            raise FfsmError(f"the bracket from {n0} samples towards the limit {n_lim} took over {_MAX_BRACKET} steps")
        h, f = n, nxt
        bracket = (to_v(h), to_v(f))
        for _ in range(steps):
            if f - h <= 1:
                break
            mid = (h + f) // 2
            if ok(to_v(mid)):
                h = mid
            else:
                f = mid
        return done(BRACKETED, to_v(h), to_v(f), to_v(n0), to_v(n_lim), bracket)

    if not (benign > 0 and limit > 0 and math.isfinite(benign) and math.isfinite(limit)):
        raise FfsmError(f"benign value {benign:g} and limit {limit:g}: expected positive numbers (a geometric factor)")
    b, lim = rounded(benign), rounded(limit)
    if not ok(b):
        return done(FAILED_AT_BENIGN, None, b, b, lim, (None, b))
    worse = (lambda a, c: a > c) if up else (lambda a, c: a < c)  # a is worse than c
    v = b
    for _ in range(_MAX_BRACKET):
        if not worse(lim, v):
            return done(KEPT_TO_LIMIT, v, None, b, lim, (v, None))
        nxt = rounded(v * 2.0) if up else rounded(v / 2.0)
        if not worse(lim, nxt):
            nxt = lim
        if not ok(nxt):
            break
        v = nxt
    else:
        raise FfsmError(f"the bracket from {b:g} towards the limit {lim:g} took over {_MAX_BRACKET} steps")
    h, f = v, nxt
    bracket = (h, f)
    for _ in range(steps):
        mid = rounded(math.sqrt(h * f))
        if not (worse(mid, h) and worse(f, mid)):  # no 4-digit value strictly inside: resolution reached
            break
        if ok(mid):
            h = mid
        else:
            f = mid
    return done(BRACKETED, h, f, b, lim, bracket)


#: how sharp a boundary is (THEORY §14a): values checked on the benign side of the one held, and the margin
#: there below which it is a knife edge (a fraction of the funnel's tight side δ)
CHECKS = 3
KNIFE_FRACTION = 0.01
KNIFE_EDGE, NOT_MONOTONE = "knife edge", "not monotone"


def sharpen(s: Search, kept_at: Callable[[float], bool], held_margin: float | None, delta: float, *, up: bool,
            quantum: float | None = None) -> Search:
    """How sharp the boundary of ``s`` is, before it is printed (THEORY §14a): its worst margin at the held
    value, and CHECKS values on the benign side of it (a delay: the CHECKS samples below; a geometric factor:
    steps of the final bracket's ratio, at most ×2 each), stopping at the benign value. A value checked there
    that is lost (or refused) makes it NOT_MONOTONE: the study's answer is not a boundary; else a margin at the
    held value below KNIFE_FRACTION δ makes it a KNIFE_EDGE: the error rides the funnel's wall there, and any
    value near it may go either way."""
    s.held_margin = held_margin
    if s.status not in (BRACKETED, REFUSED) or s.held is None:
        return s
    seen = dict(s.evaluated)
    if quantum is not None:
        n_h, n_b = int(round(s.held / quantum)), int(round(s.benign / quantum))
        values = [float(f"{n * quantum:.12g}") for n in range(n_h - 1, max(n_b - 1, n_h - 1 - CHECKS), -1)]
    else:
        q = min(max(s.failed / s.held, s.held / s.failed), 2.0)
        values, v = [], s.held
        for _ in range(CHECKS):
            v = rounded(v / q if up else v * q)
            if (v < s.benign) if up else (v > s.benign):
                break
            values.append(v)
    for v in values:
        if v in seen:
            ok = seen[v]
        else:
            try:
                ok = bool(kept_at(v))
            except ValueRefused:
                ok = False
            s.checked.append((v, ok))
        if not ok:
            s.shape = NOT_MONOTONE
            return s
    if held_margin is not None and held_margin < KNIFE_FRACTION * delta:
        s.shape = KNIFE_EDGE
    return s


# --------------------------------------------------------------------------- one evaluated value


@dataclass
class Point:
    """One evaluated value: the sweep of M draws of one controller with the factor set to ``value``."""

    controller: str
    factor: str
    value: float
    samples: int
    kept: int
    worst_margin: float | None
    median_margin: float | None
    statuses: dict
    draws: str  # a digest of the draws (sample, run seed, drawn values): the same at every value (common numbers)
    folder: str

    @property
    def held(self) -> bool:
        return self.kept == self.samples


def _tag(value: float) -> str:
    return f"{value:.{DIGITS}g}".replace("+", "")


def _margin(x) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


@dataclass
class Study:
    """What ``ffsm robustness`` found (module docstring)."""

    out: Path
    scenario: str
    scenario_sha256: str
    scenario_text: str
    seed: int | None
    samples: int
    nominal: bool
    steps: int
    horizon: float | None
    controllers: list
    factors: list
    points: list = field(default_factory=list)  # Point
    searches: dict = field(default_factory=dict)  # (controller, factor) → Search
    wall_time: float = 0.0
    paths: dict = field(default_factory=dict)


def held_text(f: Factor, s: Search) -> str:
    """The boundary in words and units: ``0.0004–0.0008 m``, ``kept up to the limit 0.1 m``, ``failed at the
    benign value 1e-05 m``."""
    def v(x):
        return f"{x:.{DIGITS}g}"

    if s.status == FAILED_AT_BENIGN:
        return f"failed at the benign value {v(s.failed)} {f.unit}"
    if s.status == KEPT_TO_LIMIT:
        return f"kept up to the limit {v(s.held)} {f.unit}"
    sharp = ""
    if s.shape == NOT_MONOTONE:
        lost = next(x for x, ok in s.checked if not ok)
        sharp = f" (not monotone: {v(lost)} {f.unit}, better, was lost)"
    elif s.shape == KNIFE_EDGE:
        sharp = f" (knife edge: worst margin {s.held_margin:.2g} at {v(s.held)})"
    if s.status == REFUSED:
        return f"kept up to {v(s.held)} {f.unit}; {v(s.failed)} {f.unit} refused{sharp}"
    return f"{v(s.held)}–{v(s.failed)} {f.unit}{sharp}"


@interruptible
def robustness(scenario, out, *, controllers: Sequence[str] | None = None, factors: Sequence[str] | None = None,
               samples: int = 1, steps: int = STEPS, workers: int | None = None, scheduler=None,
               horizon: float | None = None, seed: int | None = None, progress: bool = False, say=None,
               evaluate=None) -> Study:
    """Each selected controller's boundary along each selected factor (module docstring), written to ``out``.

    ``say``: a callable taking one line per evaluated value. ``evaluate``: the function evaluating one value
    (``evaluate(kind, factor, value) -> Point``; default: a sweep of the written scenario), a test's hook.
    Raises :class:`FfsmError` (one line) for bad input before anything runs.
    """
    import tomllib

    say = say or (lambda line: None)
    t0 = time.perf_counter()
    path = Path(scenario)
    for flag, v in (("--samples", samples), ("--steps", steps)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
            raise FfsmError(f"{flag} {v}: expected an integer ≥ 1")
    if workers is not None and scheduler is not None:
        raise FfsmError("--workers and --scheduler: give one (a Dask cluster has its own workers)")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, (int, np.integer))
                                or workers < 1):
        raise FfsmError(f"--workers {workers}: expected an integer ≥ 1")
    case = load(path)
    if seed is not None:
        check_seed(seed, "--seed")
    if horizon is not None:
        check_timing(case, horizon)  # a horizon with no sample, or too long to log, before anything runs
        # the case the points run: every factor's benign value and limit (delay, T_s) is of the asked horizon
        case = replace(case, sim_kwargs={**case.sim_kwargs, "horizon": float(horizon)})
    text, base_dir = read_text(path), path.resolve().parent
    data = tomllib.loads(text)
    kinds = list(dict.fromkeys(controllers or case.scenario.controllers))
    for k in kinds:
        if k not in case.scenario.controllers:
            raise FfsmError(f"{path}: controllers: no table [controllers.{k}] (the scenario has "
                            f"{', '.join(case.scenario.controllers)})")
    names = list(dict.fromkeys(factors or applicable(data, case)))
    chosen = [check_factor(n, data, case, path) for n in names]
    if not chosen:
        raise FfsmError(f"{path}: no factor this scenario can vary; expected one of {', '.join(FACTORS)}")
    # M = 1, or no [sweep]: the scenario's own plant, one run as ffsm run runs it
    nominal = samples == 1 or case.scenario.sweep is None
    m = 1 if nominal else samples
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    from .sweep import plan_of

    drawn_seed = plan_of(case, seed, nominal).seed  # the seed of every value's draws (and run seeds)
    study = Study(out, str(path), hashlib.sha256(text.encode()).hexdigest(), text, drawn_seed, m, nominal, steps,
                  horizon, kinds, names)
    if nominal and samples > 1:
        say(f"{path} has no [sweep]: the scenario's own plant, one run per value (--samples {samples} ignored)")

    held_gains: dict = {}

    def benign_gains(kind: str, f: Factor) -> dict | None:
        """Along a plant-feature factor, the auto gains sized and verified at the benign value (the declared
        plant's features included, THEORY §10c), held at every value: the study measures the controller, not
        the sizing's verdict at each value (THEORY §14a). None: the controller's gains are explicit."""
        spec = case.scenario.controllers[kind]
        if f.table is None or not f.table.startswith("plant.") or not spec.auto:
            return None
        if (kind, f.name) not in held_gains:
            from .scenario.load import build

            def at_benign(d):
                f.apply(d, f.benign(_for(data, kind), case), case)
            btext = scenario_text_for(text, base_dir, [kind], at_benign)
            where = f"{path}: --factor {f.name} = {_tag(f.benign(_for(data, kind), case))} {f.unit}"
            try:
                bcase = build(btext, str(path), base_dir)
                sized = bcase.sized(kind)
                if not sized.feasible:
                    bcase.controller(kind)  # raises the refusal, in its words
            except (ScenarioError, ControlError, ModelError) as exc:
                line = str(exc).splitlines()[0]
                raise ValueRefused(f"{where}: {line}", line.removeprefix(f"{path}: ")) from None
            # the controller's options, not gains: kept in their tables
            options = ("discretization", "actuator_bandwidth", "delay_samples", "null_motion", "rotor_inertia",
                       "drive_stiffness", "drive_damping")
            held_gains[kind, f.name] = {g: v for g, v in sized.gains.items() if g not in options}
        return held_gains[kind, f.name]

    def sweep_point(kind: str, f: Factor, value: float) -> Point:
        folder = out / "points" / kind / f.name / _tag(value)
        folder.mkdir(parents=True, exist_ok=True)
        held = benign_gains(kind, f)

        def edit(d):
            f.apply(d, value, case)
            if held is not None:
                d["controllers"][kind]["gains"] = held
        spath = folder / "scenario.toml"
        spath.write_text(scenario_text_for(text, base_dir, [kind], edit), encoding="utf-8")
        try:
            res = run_sweep(spath, folder / "sweep", m, controllers=[kind], workers=workers, scheduler=scheduler,
                            horizon=horizon, seed=drawn_seed, keep_worst=0, figures=False, progress=progress,
                            nominal=nominal, desc=f"{kind} {f.name}={_tag(value)} {f.unit}")
        except (ScenarioError, ControlError, ModelError) as exc:  # the scenario at this value refused: a value's
            line = str(exc).splitlines()[0]                          # refusal, the search's to judge
            raise ValueRefused(f"{path}: --factor {f.name} = {_tag(value)} {f.unit}: {line}",
                               line.removeprefix(f"{spath}: ")) from None
        except FfsmError as exc:  # anything else (the output folder, the cluster) stops the study
            raise FfsmError(f"{path}: --factor {f.name} = {_tag(value)} {f.unit}: "
                            f"{str(exc).splitlines()[0]}") from None
        if res.interrupted:
            raise KeyboardInterrupt
        df = res.table[res.table["controller"] == kind]
        if len(df) and set(df["status"]) == {"refused"}:  # every draw refused before it started (auto gains, e(0))
            why = str(df["message"].iloc[0]).splitlines()[0]
            raise ValueRefused(f"{path}: --factor {f.name} = {_tag(value)} {f.unit}: {why}", why)
        marg = df["funnel_margin"].astype(float).dropna()
        drawn = [c for c in df.columns if c in res.parameters]
        digest = hashlib.sha256(df[["sample", "seed", *drawn]].to_json(orient="values").encode()).hexdigest()[:16]
        return Point(kind, f.name, value, len(df), int((df["status"] == "ok").sum()),
                     _margin(marg.min()) if len(marg) else None, _margin(marg.median()) if len(marg) else None,
                     {str(k): int(n) for k, n in df["status"].value_counts().items()}, digest,
                     str(folder.relative_to(out)))

    cluster = None
    if scheduler is not None and evaluate is None:  # one connection, every value's sweep on it
        from .sweep import DaskExecutor

        cluster = DaskExecutor(scheduler)
        scheduler = cluster.client
    evaluate = evaluate or sweep_point
    try:
        for f in chosen:
            for kind in kinds:
                def kept_at(value, kind=kind, f=f):
                    try:
                        p = evaluate(kind, f, value)
                    except ValueRefused as exc:
                        say(f"{kind} {f.name} = {_tag(value)} {f.unit}: refused ({exc.reason})")
                        raise
                    study.points.append(p)
                    wm = "—" if p.worst_margin is None else f"{p.worst_margin:.3g}"
                    say(f"{kind} {f.name} = {_tag(value)} {f.unit}: kept {p.kept}/{p.samples}, worst margin {wm}")
                    return p.held

                benign, limit = f.benign(_for(data, kind), case), f.limit(_for(data, kind), case)
                quantum = _ts(data) if f.integer else None
                s = search(kept_at, benign, limit, up=f.up, steps=steps, quantum=quantum)
                at = [p.worst_margin for p in study.points if (p.controller, p.factor, p.value) == (kind, f.name,
                                                                                                 s.held)]
                sharpen(s, kept_at, at[-1] if at else None, float(np.min(case.funnel.delta)), up=f.up,
                        quantum=quantum)
                study.searches[(kind, f.name)] = s
                say(f"{kind} {f.name}: {held_text(f, s)} ({s.evaluations} evaluations)")
    finally:
        if cluster is not None:
            cluster.close()
    study.wall_time = time.perf_counter() - t0
    study.paths = write_outputs(study)
    return study


def _for(data: dict, kind: str) -> dict:
    """The scenario's data as a point of controller ``kind`` sees it (its table alone)."""
    return {**data, "controllers": {kind: data["controllers"][kind]}}


# --------------------------------------------------------------------------- outputs


def summary(study: Study) -> dict:
    """robustness.json's content."""
    from . import __version__

    return {"ffsm_version": __version__, "scenario": study.scenario, "scenario_sha256": study.scenario_sha256,
            "scenario_text": study.scenario_text,
            "seed": study.seed, "samples": study.samples, "nominal": study.nominal, "steps": study.steps,
            "horizon": study.horizon, "controllers": study.controllers, "wall_time_s": study.wall_time,
            "factors": {n: {"what": FACTORS[n].what, "unit": FACTORS[n].unit, "worse": FACTORS[n].worse,
                            "words": FACTORS[n].words, "field": FACTORS[n].field, "limit": FACTORS[n].limit_text,
                            "integer": FACTORS[n].integer} for n in study.factors},
            "boundaries": [{"controller": k, "factor": n, "status": s.status, "held": s.held, "failed": s.failed,
                            "benign": s.benign, "limit": s.limit, "bracket": list(s.bracket),
                            "evaluations": s.evaluations, "text": held_text(FACTORS[n], s),
                            "held_margin": s.held_margin, "shape": s.shape,
                            "checked": [{"value": v, "kept": ok} for v, ok in s.checked],
                            "refused": [{"value": v, "reason": why} for v, why in s.refused]}
                           for (k, n), s in study.searches.items()],
            "points": [asdict(p) for p in study.points]}


def table_md(study: Study) -> str:
    """robustness.md: the controller × factor table of boundaries ("held–failed" with units)."""
    from . import __version__

    fs = [FACTORS[n] for n in study.factors]
    draws = ("the scenario's own plant (one run, as ffsm run runs it)" if study.nominal else
             f"{study.samples} draws of its [sweep] (the same at every value)")
    lines = [f"# Robustness boundaries: {Path(study.scenario).name}", "",
             f"ffsm {__version__}; {draws}; seed {study.seed}; "
             f"horizon {study.horizon if study.horizon is not None else 'the scenario’s'}; K = {study.steps} "
             "bisection steps (docs/robustness.md).", "",
             "Each cell: the last value at which the funnel was kept on every draw – the first at which it was "
             "not.", "",
             "| controller | " + " | ".join(f"{f.name}: {f.words} kept [{f.unit}]" for f in fs) + " |",
             "|---|" + "---|" * len(fs)]
    for k in study.controllers:
        cells = [held_text(f, study.searches[(k, f.name)]) for f in fs]
        lines.append(f"| {k} | " + " | ".join(cells) + " |")
    refusals = [f"- {k}, `{n}` = {v:.{DIGITS}g} {FACTORS[n].unit}: {why}" for (k, n), s in study.searches.items()
                for v, why in s.refused]
    if refusals:
        lines += ["", "Values ffsm refused to run (not kept: the boundary of what it can integrate or size, not a "
                  "loss of the funnel):", *refusals]
    lines += ["", "Factors:", *[f"- `{f.name}`: {f.what}, sets `{f.field}`; limit {f.limit_text}" for f in fs], ""]
    return "\n".join(lines)


def figure(study: Study, name: str, target: Path) -> Path:
    """Worst funnel margin against the factor's value, one line per controller, the boundary marked, 0 drawn."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    f = FACTORS[name]
    fig, ax = plt.subplots(figsize=(6.4, 3.8))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, k in enumerate(study.controllers):
        c = colors[i % len(colors)]
        pts = sorted((p for p in study.points if p.controller == k and p.factor == name), key=lambda p: p.value)
        xs = [p.value for p in pts if p.worst_margin is not None]
        ys = [p.worst_margin for p in pts if p.worst_margin is not None]
        ax.plot(xs, ys, "o-", color=c, label=k, ms=4)
        s = study.searches.get((k, name))
        if s is not None and s.held is not None:
            ax.axvline(s.held, color=c, ls="--", lw=1)
        if s is not None and s.failed is not None:
            ax.axvline(s.failed, color=c, ls=":", lw=1)
        for v, _ in (s.refused if s is not None else ()):
            ax.plot([v], [0.0], "x", color=c, ms=8, mew=2)
    ax.axhline(0.0, color="k", lw=0.8)
    if not f.integer:
        ax.set_xscale("log")
    ax.set_xlabel(f"{f.name} [{f.unit}]" + (" (worse →)" if f.up else " (← worse)"))
    ax.set_ylabel("worst funnel margin")
    ax.set_title(f"{f.name}: dashed, the last value kept; dotted, the first lost"
                 + ("; ×, refused" if any(s.refused for (_, n), s in study.searches.items() if n == name) else ""),
                 fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(target)
    plt.close(fig)
    return target


def write_outputs(study: Study) -> dict:
    """robustness.json, robustness.md and one figure per factor in ``study.out``."""
    out = study.out
    paths = {"summary": out / "robustness.json", "table": out / "robustness.md"}
    paths["summary"].write_text(json.dumps(summary(study), indent=1, default=float) + "\n", encoding="utf-8")
    paths["table"].write_text(table_md(study), encoding="utf-8")
    for n in study.factors:
        paths[f"figure:{n}"] = figure(study, n, out / f"robustness_{n}.png")
    return paths


__all__ = ["robustness", "search", "Search", "Study", "Point", "Factor", "FACTORS", "schema_has", "check_factor",
           "applicable", "held_text", "summary", "table_md", "BRACKETED", "KEPT_TO_LIMIT", "FAILED_AT_BENIGN",
           "REFUSED", "ValueRefused",
           "STEPS", "DIGITS", "rounded"]
