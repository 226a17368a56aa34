"""Reading scenario files and turning them into the objects of a run (THEORY §12–13).

Every error is one line: ``FILE: field.path: value ...: what was expected``.
"""

from __future__ import annotations

import inspect
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pydantic import ValidationError

from ..algorithms import frame_pose
from ..control import (
    CONTROLLERS,
    Circle,
    Funnel,
    PointToPoint,
    Task,
)
from ..control.base import Controller
from ..control.trajectory import Trajectory
from ..errors import FfsmError, ScenarioError
from ..lie import exp_se3
from ..model import BUILTINS, load_urdf
from ..model.model import Model
from ..sim.simulate import check_run_size, check_seed
from ..sim.world import Disturbance, Sensors, Sinusoid
from .schema import Scenario


def _short(value, limit: int = 60) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


_NOT_A_FIELD = re.compile(r"^(circle|point_to_point|float|int|str|bool|\[key\]|(list|dict|tuple)\[.*\])$")
_FUNNEL_PARAM = re.compile(r"\b(rho0|rho_inf|l|delta)\b (=|has)")


def format_validation_error(source: str, err: ValidationError) -> str:
    """The first pydantic error as one line naming the file, the field path and the value."""
    e = err.errors()[0]
    # pydantic's loc also names union members ("float", "list[float]"), the tagged-union tag and
    # "[key]" for a bad dict key: only the field path is the user's
    loc = ".".join(str(x) for x in e["loc"] if not (isinstance(x, str) and _NOT_A_FIELD.match(x)))
    if e["type"] == "union_tag_invalid":  # e.g. trajectory.kind = "spiral": name the tag's field
        loc = f"{loc}.{str(e['ctx']['discriminator']).strip(chr(39))}"
        return f"{source}: {loc}: value {_short(e['ctx']['tag'])}: expected one of {e['ctx']['expected_tags']}"
    msg = e["msg"]
    if e["type"] == "extra_forbidden":
        return f"{source}: {loc}: unknown key (value {_short(e.get('input'))})"
    if e["type"] == "missing":
        return f"{source}: {loc}: missing (required)"
    if msg.startswith("Value error, "):
        msg = msg[len("Value error, "):]
    return f"{source}: {loc or '(top level)'}: value {_short(e.get('input'))}: {msg}".replace("\n", " ")


def parse(text: str, source: str = "<scenario>") -> Scenario:
    """Validate TOML text as a :class:`Scenario` (raises :class:`ScenarioError`, one line)."""
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{source}: not valid TOML: {exc}") from None
    try:
        return Scenario.model_validate(raw)
    except ValidationError as exc:
        raise ScenarioError(format_validation_error(source, exc)) from None


@dataclass
class Case:
    """Everything a run needs, built from a scenario file."""

    scenario: Scenario
    text: str
    source: str
    base_dir: Path
    nominal: Model
    plant: Model
    task: Task
    funnel: Funnel
    trajectory: Trajectory
    disturbance: Disturbance
    sensors: Sensors
    sim_kwargs: dict = field(default_factory=dict)

    @property
    def name(self) -> str:
        return self.scenario.meta.name

    @property
    def warnings(self) -> list[str]:
        """What is valid but suspicious in the case, one line each (``ffsm check`` and ``ffsm run`` print
        them): a base lighter than the arm it carries (:meth:`ffsm.model.model.Model.floating_base_warnings`)."""
        return [f"{self.source}: {w}" for w in self.nominal.floating_base_warnings()]

    def controller(self, kind: str, nominal: Model | None = None) -> Controller:
        """A controller of this case, built from the nominal model with the scenario's gains."""
        spec = self.scenario.controllers.get(kind)
        if spec is None:
            raise ScenarioError(f"{self.source}: controllers: no table [controllers.{kind}] "
                                f"(the scenario has {', '.join(self.scenario.controllers)})")
        gains = dict(spec.explicit_gains)
        if spec.discretization is not None:
            if kind != "PPASTDO":
                raise ScenarioError(f"{self.source}: controllers.{kind}.discretization: only PPASTDO has an "
                                    "observer to discretize")
            gains["discretization"] = spec.discretization
        if spec.auto:
            sized = self.sized(kind)
            if not sized.feasible:
                raise ScenarioError(f"{self.source}: controllers.{kind}.gains: auto: "
                                    f"{sized.why(self.scenario.timing.Ts, self.funnel.rho_inf)}")
            unknown = set(spec.explicit_gains) - set(sized.gains) - {"sigma_ratio", "damping", "null_damping",
                                                                      "null_stiffness", "lam"}
            if unknown:
                valid = CONTROLLERS[kind]
                names = ["lam"] + [g.name for g in valid.gains]
                raise ScenarioError(f"{self.source}: controllers.{kind}.gains: unknown gain(s) {sorted(unknown)} "
                                    f"beside auto; expected {', '.join(names)}")
            gains = {**sized.gains, **gains}
        try:
            return CONTROLLERS[kind](nominal or self.nominal, self.task, self.funnel, tau_max=spec.tau_max, **gains)
        except FfsmError as exc:
            # name the gain's own field where the message says which one
            msg, where = str(exc), f"controllers.{kind}"
            hit = re.search(r"unknown gain\(s\) \['(\w+)'", msg) or re.search(r"\bgain (\w+) ", msg)
            if hit:
                where += ".tau_max" if hit.group(1) == "tau_max" else f".gains.{hit.group(1)}"
            raise ScenarioError(f"{self.source}: {where}: {msg}") from None


    def sized(self, kind: str):
        """The auto gains of controller ``kind`` (THEORY §10c), computed once per scenario text and seed-free."""
        key = (_sizing_key(self.text), kind)
        if key not in _SIZED:
            from ..sim.sizing import size_gains

            unc, dist = sizing_inputs(self)
            kw = self.sim_kwargs
            try:
                _SIZED[key] = size_gains(
                    self.nominal, self.task, self.funnel, self.trajectory, Ts=kw["Ts"], horizon=kw["horizon"],
                    theta0=kw["theta0"], uncertainty=unc, disturbance=dist, controllers=(kind,),
                    dtheta0=kw["dtheta0"], momentum0=kw["momentum0"], base_position=kw["base_position"],
                    base_quaternion=kw["base_quaternion"])[kind]
            except FfsmError as exc:
                raise ScenarioError(f"{self.source}: controllers.{kind}.gains: auto: {exc}") from None
        return _SIZED[key]


_SIZED: dict = {}


def _sizing_key(text: str) -> str:
    """The scenario text without its seed lines: the sizing does not depend on the draws."""
    return "\n".join(line for line in text.splitlines() if not line.strip().startswith("seed"))


def _largest_deviation(value) -> float:
    """max |f − 1| of a factor given as a number, a list or a per-body table."""
    if value is None:
        return 0.0
    vals = list(value.values()) if isinstance(value, dict) else (value if isinstance(value, list) else [value])
    return max((abs(float(v) - 1.0) for v in vals), default=0.0)


def _range_deviation(dist) -> float:
    """The largest relative deviation a [sweep] factor distribution reaches (3σ for an unclipped normal)."""
    if dist is None:
        return 0.0
    lo, hi = dist.low, dist.high
    if dist.distribution == "normal":
        mean = 1.0 if dist.mean is None else dist.mean
        lo = mean - 3 * dist.std if lo is None else lo
        hi = mean + 3 * dist.std if hi is None else hi
    return max(abs(lo - 1.0), abs(hi - 1.0))


def sizing_inputs(case: Case):
    """(Uncertainty, Disturbance) the auto gains are sized for: the [plant] factors and [plant.random]
    spreads, widened to the [sweep] ranges, and the disturbance at its largest swept amplitude."""
    from ..sim.sizing import Uncertainty

    sc = case.scenario
    p, sw = sc.plant, sc.sweep
    rnd = p.random
    dev = {}
    for name in ("mass", "inertia", "length"):
        d = _largest_deviation(getattr(p, name))
        if rnd is not None and getattr(rnd, name) is not None:
            d = max(d, getattr(rnd, name) * (3.0 if rnd.distribution == "normal" else 1.0))
        if sw is not None:
            d = max(d, _range_deviation(getattr(sw, name)))
        dev[name] = min(d, 0.9)
    dist = case.disturbance
    amp = None if sw is None else sw.disturbance_amplitude
    scale = 1.0 if amp is None else max(1.0, amp.high if amp.high is not None else
                                        (1.0 if amp.mean is None else amp.mean) + 3 * amp.std)
    if scale != 1.0:
        dist = Disturbance(*(None if x is None else Sinusoid(np.asarray(x.amplitude) * scale, x.omega, x.phase)
                             for x in (dist.joint_torque, dist.base_wrench)))
    return Uncertainty(dev["mass"], dev["inertia"], dev["length"]), dist


def check_start(case: Case) -> None:
    """Refuse an initial error outside the funnel before anything runs (THEORY §7)."""
    from ..control.base import Desired, Measurement
    from ..sim.world import initial_state

    kw = case.sim_kwargs
    q0, v0 = initial_state(case.plant, kw["theta0"], kw["dtheta0"], kw["momentum0"], kw["base_position"],
                           kw["base_quaternion"])
    g0 = frame_pose(case.plant, q0, case.task.frame)
    for kind in case.scenario.controllers:
        c = case.controller(kind)
        try:
            c.reset(0.0, Measurement(q0, v0, g0), Desired(*case.trajectory.sample(0.0)))
        except FfsmError as exc:
            raise ScenarioError(f"{case.source}: funnel: {exc}") from None


def build_model(sc: Scenario, source: str, base_dir: Path) -> Model:
    m = sc.model
    try:
        if m.builtin is not None:
            build = BUILTINS[m.builtin]
            if m.balance_inertia and "balance_inertia" in inspect.signature(build).parameters:
                model = build(balance_inertia=True, **m.params)
            else:
                model = build(**m.params)
                if m.balance_inertia:
                    model = model.balanced()
        else:
            path = Path(m.urdf)
            if not path.is_absolute():
                path = base_dir / path
            if not path.exists():
                raise ScenarioError(f"{source}: model.urdf: file {str(path)!r} does not exist")
            base = None if m.base is None else m.base.model_dump()
            mount = None if m.mount is None else m.mount.model_dump()
            model = load_urdf(path, tools=dict(m.tools) or None, base=base, mount=mount, mimic=m.mimic,
                              balance_inertia=m.balance_inertia)
    except TypeError as exc:
        raise ScenarioError(f"{source}: model.params: {exc}") from None
    except ScenarioError:
        raise
    except FfsmError as exc:
        raise ScenarioError(f"{source}: model: {exc}") from None
    if any(m.gravity):
        model.gravity = np.asarray(m.gravity, float)
        model = Model(model.bodies, model.frames, model.gravity, model.name, model.default_tool, model.notes,
                      warn=False)  # its warnings were issued when it was built
    return model


def build_plant(sc: Scenario, nominal: Model, source: str, seed: int | None = None) -> Model:
    p = sc.plant
    kw = {}
    for name in ("mass", "inertia", "length", "com", "joint_offset"):
        v = getattr(p, name)
        if v is not None:
            kw[name] = v
    if p.random is not None:
        rnd = {k: getattr(p.random, k) for k in ("mass", "inertia", "length") if getattr(p.random, k) is not None}
        kw.update(random=rnd, distribution=p.random.distribution, seed=sc.seed if seed is None else seed)
    if not kw:
        return nominal
    try:
        return nominal.perturbed(**kw, name=f"{nominal.name}~plant")
    except FfsmError as exc:
        raise ScenarioError(f"{source}: plant: {exc}") from None


def build_trajectory(sc: Scenario, plant: Model, task: Task, source: str) -> Trajectory:
    ini, tr = sc.initial, sc.trajectory
    q0 = plant.configuration(ini.theta, ini.base_position, ini.base_quaternion)
    g0 = frame_pose(plant, q0, task.frame)
    if tr.kind == "circle":
        u, w = np.asarray(tr.plane_u, float), np.asarray(tr.plane_w, float)
        if tr.center is not None:
            center = np.asarray(tr.center, float)
        else:
            e0 = np.zeros(3)
            err = np.asarray(tr.initial_error, float)
            if err.size > 3:
                raise ScenarioError(f"{source}: trajectory.initial_error: {err.size} values, expected ≤ 3 "
                                    "(position components)")
            e0[: err.size] = err
            # p_d(0) = p_t(0) − e(0), and p_d(0) = c + r (cos φ u + sin φ w)
            un = u / np.linalg.norm(u)
            wn = w - un * (un @ w)
            wn /= np.linalg.norm(wn)
            center = g0[:3, 3] - e0 - tr.radius * (np.cos(tr.phase) * un + np.sin(tr.phase) * wn)
        return Circle(center, tr.radius, tr.omega, tr.phase, u, w, orientation=g0[:3, :3])
    # point to point: start so that e(0) is the requested initial error
    e0 = np.asarray(tr.initial_error, float)
    start = g0.copy()
    start[:3, 3] = g0[:3, 3] - e0[:3]
    start[:3, :3] = g0[:3, :3] @ exp_se3(np.concatenate([np.zeros(3), -e0[3:]]))[:3, :3]
    goal = start @ exp_se3(np.concatenate([np.zeros(3), np.asarray(tr.rotation, float)]))
    goal[:3, 3] = start[:3, 3] + np.asarray(tr.displacement, float)
    return PointToPoint(start, goal, tr.duration, tr.t0)


def _sinusoid(spec) -> Sinusoid | None:
    if spec is None:
        return None
    return Sinusoid(np.asarray(spec.amplitude, float), np.asarray(spec.omega, float), np.asarray(spec.phase, float))


def build(text: str, source: str = "<scenario>", base_dir: Path | None = None, seed: int | None = None) -> Case:
    """A :class:`Case` from scenario text; ``seed`` overrides the file's (a sweep's draws)."""
    sc = parse(text, source)
    base_dir = Path(base_dir or ".")
    nominal = build_model(sc, source, base_dir)
    plant = build_plant(sc, nominal, source, seed)
    try:
        task = Task.of(sc.task.components, sc.task.frame)
        task.check_model(nominal)
    except FfsmError as exc:
        where = "task.frame" if "frame" in str(exc) else "task.components"
        raise ScenarioError(f"{source}: {where}: {exc}") from None
    try:
        funnel = Funnel(sc.funnel.rho0, sc.funnel.rho_inf, sc.funnel.l, sc.funnel.delta, m=task.m)
    except FfsmError as exc:
        hit = _FUNNEL_PARAM.search(str(exc))  # the first parameter the message names is the offender
        raise ScenarioError(f"{source}: funnel{'.' + hit.group(1) if hit else ''}: {exc}") from None
    if len(sc.initial.theta) != nominal.n:
        raise ScenarioError(f"{source}: initial.theta: {len(sc.initial.theta)} values, expected {nominal.n} "
                            f"(joints {', '.join(nominal.joint_names)})")
    for name in ("dtheta",):
        v = getattr(sc.initial, name)
        if v is not None and len(v) != nominal.n:
            raise ScenarioError(f"{source}: initial.{name}: {len(v)} values, expected {nominal.n}")
    if sc.trajectory.kind == "circle" and not abs(sc.trajectory.omega) * sc.timing.Ts < np.pi:
        raise ScenarioError(f"{source}: trajectory.omega: value {sc.trajectory.omega:g} rad/s turns the desired "
                            f"point by half a circle or more per control period (timing.Ts = {sc.timing.Ts:g} s), "
                            f"expected |omega| < π/Ts = {np.pi / sc.timing.Ts:.6g} rad/s")
    try:
        trajectory = build_trajectory(sc, plant, task, source)
        disturbance = Disturbance(_sinusoid(sc.disturbance.joint_torque), _sinusoid(sc.disturbance.base_wrench))
        sensors = Sensors(**sc.sensors.model_dump())
    except ScenarioError:
        raise
    except FfsmError as exc:
        raise ScenarioError(f"{source}: {exc}") from None
    for what, spec, size in (("joint_torque", sc.disturbance.joint_torque, nominal.n),
                             ("base_wrench", sc.disturbance.base_wrench, 6)):
        if spec is not None:
            for fld in ("amplitude", "omega", "phase"):
                val = np.atleast_1d(np.asarray(getattr(spec, fld), float))
                if val.size not in (1, size):
                    raise ScenarioError(f"{source}: disturbance.{what}.{fld}: {val.size} values, expected 1 or {size}")
    ini = sc.initial
    sim_kwargs = dict(horizon=sc.timing.horizon, Ts=sc.timing.Ts, substeps=sc.timing.substeps,
                      theta0=np.asarray(ini.theta, float),
                      dtheta0=None if ini.dtheta is None else np.asarray(ini.dtheta, float),
                      momentum0=None if ini.momentum is None else np.asarray(ini.momentum, float),
                      base_position=tuple(ini.base_position), base_quaternion=tuple(ini.base_quaternion),
                      disturbance=disturbance, sensors=sensors, log_every=sc.output.log_every,
                      seed=sc.seed if seed is None else seed)
    case = Case(sc, text, source, base_dir, nominal, plant, task, funnel, trajectory, disturbance, sensors,
                sim_kwargs)
    check_timing(case)
    return case


def check_timing(case: Case, horizon: float | None = None) -> int:
    """The number of control periods of a run of ``case`` (``horizon``: the command line's --horizon, in
    place of the file's), after refusing a run that has no sample or whose log would not fit in memory:
    one line naming the field (``timing.horizon``, ``timing.Ts``, ``output.log_every``, ``--horizon``) and
    the numbers (:func:`ffsm.sim.simulate.check_run_size`)."""
    sc, m = case.scenario, case.plant
    names = {"horizon": "timing.horizon" if horizon is None else "--horizon", "Ts": "timing.Ts",
             "log_every": "output.log_every", "substeps": "timing.substeps"}
    try:
        return check_run_size(sc.timing.horizon if horizon is None else horizon, sc.timing.Ts, sc.output.log_every,
                              sc.timing.substeps, nq=m.nq, nv=m.nv, n=m.n, m=case.task.m, names=names)
    except FfsmError as exc:
        raise ScenarioError(f"{case.source}: {exc}") from None


def read_text(path: str | Path) -> str:
    """A scenario file's text, or one line saying why it cannot be read."""
    path = Path(path)
    try:
        return path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ScenarioError(f"{path}: file does not exist") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"{path}: cannot be read: {exc}") from None


def load(path: str | Path, seed: int | None = None) -> Case:
    """A :class:`Case` from a scenario file (relative paths in it resolve against its folder); ``seed``
    overrides the file's (the command line's --seed)."""
    path = Path(path)
    if seed is not None:
        try:
            check_seed(seed, "--seed")
        except FfsmError as exc:
            raise ScenarioError(str(exc)) from None
    return build(read_text(path), str(path), path.resolve().parent, seed)
