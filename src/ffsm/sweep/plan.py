"""What a sweep draws: its plan from the scenario, and the case of each sample (THEORY §12).

Reproducibility. Sample ``i`` depends only on the sweep seed and ``i``: each
parameter class draws from ``SeedSequence(seed, spawn_key=(i, class))`` and the
run's own seed (sensor noise) is ``SeedSequence(seed, spawn_key=(i, 0))``'s first
word. So the table is the same whatever the number of workers or the order in
which samples finish, and extending a sweep from N to 2N samples keeps the first N.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..errors import FfsmError, ScenarioError
from ..model.perturb import per_body
from ..scenario import Case
from ..scenario.load import build_capture, build_trajectory, capture_target, derived
from ..scenario.schema import AmplitudeDistribution, Distribution, FactorDistribution
from ..sim.world import Disturbance

#: parameter classes, in the order of the table's columns; the number is the class's spawn-key tail
CLASSES = ("mass", "inertia", "length", "disturbance_amplitude", "theta0", "momentum",
           "target_mass", "target_inertia", "grasp_offset", "tumble_rate",
           "wheel_inertia", "wheel_speed_max")  # new classes go last: streams stay
TARGET_CLASSES = ("target_mass", "target_inertia", "grasp_offset", "tumble_rate")  # need a [capture]
#: a scenario with reaction wheels adds their metrics to the table (THEORY §12c, §14)
WHEEL_METRICS = ("wheel_momentum_max", "wheel_speed_peak", "wheel_speed_excess", "wheel_torque_saturated_time")
WHEEL_CLASSES = ("wheel_inertia", "wheel_speed_max")  # need [base.wheels] (THEORY §12c)
#: what each class's drawn value is (summary.md says it)
CLASS_KIND = {"mass": "factor", "inertia": "factor", "length": "factor", "disturbance_amplitude": "factor",
              "theta0": "offset [rad or m]", "momentum": "offset [N s, N m s]", "target_mass": "factor",
              "target_inertia": "factor", "grasp_offset": "offset [m], tool frame", "tumble_rate": "factor",
              "wheel_inertia": "factor", "wheel_speed_max": "factor"}
_STREAM = {name: k + 1 for k, name in enumerate(CLASSES)}  # 0 is the run's own seed
AXIS6 = ("fx", "fy", "fz", "nx", "ny", "nz")  # Ψ0 = [linear; angular], as the Dataset's axis6


@dataclass(frozen=True)
class Draw:
    """One parameter class of a sweep, resolved against the nominal model."""

    cls: str
    dist: Distribution
    index: tuple[int, ...]  # bodies (mass, inertia, length), joints (theta0), components (momentum)
    columns: tuple[str, ...]


@dataclass(frozen=True)
class Plan:
    """What a sweep draws per sample, and from which seed."""

    seed: int
    draws: tuple[Draw, ...]
    origin: str  # "[sweep]", "[plant.random]" or both; "the scenario's own plant" when nominal
    nominal: bool = False  # one sample: the scenario's own case, as ``ffsm run`` runs it (its seed the run's)
    metrics: tuple[str, ...] = ()  # metric columns beyond job.METRIC_COLUMNS: the wheels' (WHEEL_METRICS)

    @property
    def columns(self) -> list[str]:
        return [c for d in self.draws for c in d.columns]

    def sample_seed(self, i: int) -> int:
        """The run's own seed (sensor noise) of sample ``i`` (of a nominal plan: the plan's seed itself)."""
        if self.nominal:
            return int(self.seed)
        return int(_seq(self.seed, i, 0).generate_state(1, np.uint32)[0])

    def draw(self, i: int) -> dict[str, np.ndarray]:
        """Sample ``i``'s drawn values per class (independent streams: adding a class moves no other)."""
        return {d.cls: _sample(d, np.random.default_rng(_seq(self.seed, i, _STREAM[d.cls]))) for d in self.draws}

    def values(self, i: int, drawn: dict[str, np.ndarray] | None = None) -> dict[str, float]:
        """Sample ``i``'s drawn values as the table's columns (``mass[link1]``, ``theta0[joint2]``, ...)."""
        drawn = self.draw(i) if drawn is None else drawn
        return {c: float(x) for d in self.draws for c, x in zip(d.columns, drawn[d.cls], strict=True)}


def _seq(seed: int, i: int, stream: int) -> np.random.SeedSequence:
    return np.random.SeedSequence(int(seed) % 2**64, spawn_key=(int(i), int(stream)))


def _sample(d: Draw, rng: np.random.Generator) -> np.ndarray:
    dist, size = d.dist, len(d.index)
    if dist.distribution == "uniform":
        return rng.uniform(dist.low, dist.high, size)
    factor = isinstance(dist, (FactorDistribution, AmplitudeDistribution))
    mean = dist.mean if dist.mean is not None else (1.0 if factor else 0.0)
    x = rng.normal(mean, dist.std, size)
    if dist.low is not None or dist.high is not None:
        x = np.clip(x, -np.inf if dist.low is None else dist.low, np.inf if dist.high is None else dist.high)
    return x


def plan_of(case: Case, seed: int | None = None, nominal: bool = False) -> Plan:
    """The sweep of a case: its ``[sweep]`` table, and ``[plant.random]`` for the classes it does not name.

    ``nominal``: nothing drawn, one sample, the scenario's own case with ``seed`` (default: the scenario's) as
    its run seed, i.e. what ``ffsm run`` runs (the robustness study's M = 1, docs/robustness.md).

    Raises :class:`ScenarioError` (one line) when there is nothing to draw or a class
    does not fit the model (an unknown joint, a disturbance factor without a disturbance).
    """
    sc, src, model = case.scenario, case.source, case.nominal
    extra = WHEEL_METRICS if case.sim_kwargs.get("wheels") is not None else ()
    if nominal:
        return Plan(int(case.sim_kwargs["seed"] if seed is None else seed), (), "the scenario's own plant", True,
                    extra)
    spec = sc.sweep
    given: dict[str, Distribution] = {}
    origin = []
    if spec is not None:
        given = {c: getattr(spec, c) for c in CLASSES if getattr(spec, c) is not None}
        origin.append("[sweep]")
    rnd = sc.plant.random
    if rnd is not None:
        added = False
        for c in ("mass", "inertia", "length"):
            a = getattr(rnd, c)
            if c in given or not a:
                continue
            if rnd.distribution == "uniform":
                given[c] = FactorDistribution(distribution="uniform", low=1.0 - a, high=1.0 + a)
            else:  # as model.perturbed draws it: normal(1, a) clipped at 0.05
                given[c] = FactorDistribution(distribution="normal", mean=1.0, std=a, low=0.05)
            added = True
        if added:
            origin.append("[plant.random]")
    if spec is None and not given:
        raise ScenarioError(f"{src}: sweep: nothing to draw: the scenario has no [sweep] table and no "
                            "[plant.random] (add e.g. [sweep.mass] distribution = 'uniform', low = 0.9, high = 1.1)")
    bodies = model.body_names
    draws = []
    for c in CLASSES:
        dist = given.get(c)
        if dist is None:
            continue
        if c in TARGET_CLASSES and sc.capture is None:
            raise ScenarioError(f"{src}: sweep.{c}: the scenario has no [capture] target to vary")
        if c in ("target_mass", "target_inertia", "tumble_rate") or c in WHEEL_CLASSES:
            idx, cols = (0,), (c,)
        elif c == "grasp_offset":
            chosen = dist.axes or ["x", "y", "z"]
            idx = tuple("xyz".index(a) for a in chosen)
            cols = tuple(f"grasp_offset[{a}]" for a in chosen)
        elif c in ("mass", "inertia"):
            idx = tuple(range(len(bodies)))
            cols = tuple(f"{c}[{bodies[i]}]" for i in idx)
        elif c == "length":  # links 1..n: the base's mounts are not a link length (model.perturbed)
            idx = tuple(range(1, len(bodies)))
            cols = tuple(f"length[{bodies[i]}]" for i in idx)
        elif c == "disturbance_amplitude":
            if sc.disturbance.joint_torque is None and sc.disturbance.base_wrench is None:
                raise ScenarioError(f"{src}: sweep.disturbance_amplitude: the scenario has no [disturbance] "
                                    "to scale")
            idx, cols = (0,), ("disturbance_amplitude",)
        elif c == "theta0":
            names = model.joint_names
            chosen = dist.joints or names
            unknown = [j for j in chosen if j not in names]
            if unknown:
                raise ScenarioError(f"{src}: sweep.theta0.joints: {unknown[0]!r} is not a joint of the model "
                                    f"(joints: {', '.join(names)})")
            idx = tuple(names.index(j) for j in chosen)
            cols = tuple(f"theta0[{names[i]}]" for i in idx)
        else:
            chosen = dist.components or list(AXIS6)
            idx = tuple(AXIS6.index(a) for a in chosen)
            cols = tuple(f"momentum[{AXIS6[i]}]" for i in idx)
        if len(set(idx)) != len(idx):
            raise ScenarioError(f"{src}: sweep.{c}: a joint or component is named twice")
        draws.append(Draw(c, dist, idx, cols))
    sweep_seed = seed if seed is not None else (spec.seed if spec is not None and spec.seed is not None
                                                else sc.seed)
    return Plan(int(sweep_seed), tuple(draws), " and ".join(origin) or "[sweep]", False, extra)


def sample_case(case: Case, plan: Plan, i: int) -> Case:
    """The case of sample ``i``: its plant, initial state, trajectory, disturbance and run seed.

    The plant is the *nominal* model perturbed by the scenario's explicit [plant]
    values times the drawn factors (THEORY §12); Θ0 and Ψ0 get the drawn offsets, and
    the trajectory is rebuilt from the sample's start as the scenario defines it (an
    ``initial_error`` stays the initial error). A [capture]'s target gets its drawn mass,
    inertia, grasp offset and tumble rate (THEORY §12a); what the controller assumes does not.
    """
    sc, nominal = case.scenario, case.nominal
    if plan.nominal:  # the case as built (its [plant] and [plant.random] applied), the plan's seed its run's
        return replace(case, sim_kwargs=dict(case.sim_kwargs, seed=plan.sample_seed(i)))
    values = plan.draw(i)
    by_cls = {d.cls: d for d in plan.draws}
    kw: dict = {}
    for c in ("mass", "inertia", "length"):
        explicit = getattr(sc.plant, c)
        if explicit is None and c not in values:
            continue
        f = per_body(nominal, c, explicit, 1.0, False, c == "length")
        if c in values:
            f[list(by_cls[c].index)] *= values[c]
        kw[c] = f
    for c in ("com", "joint_offset"):
        if getattr(sc.plant, c) is not None:
            kw[c] = getattr(sc.plant, c)
    try:
        plant = nominal.perturbed(**kw, name=f"{nominal.name}~sample{i}") if kw else nominal
    except FfsmError as exc:
        raise ScenarioError(f"{case.source}: plant of sample {i}: {exc}") from None
    ini = sc.initial
    theta = np.asarray(ini.theta, float).copy()
    if "theta0" in values:
        theta[list(by_cls["theta0"].index)] += values["theta0"]
    momentum = None if ini.momentum is None else np.asarray(ini.momentum, float).copy()
    if "momentum" in values:
        momentum = np.zeros(6) if momentum is None else momentum
        momentum[list(by_cls["momentum"].index)] += values["momentum"]
    sc_i = sc.model_copy(update={"initial": ini.model_copy(update={"theta": theta.tolist()})})
    trajectory = build_trajectory(sc_i, plant, case.task, case.source)
    disturbance = case.disturbance
    if "disturbance_amplitude" in values:
        a = float(values["disturbance_amplitude"][0])
        scale = lambda s: None if s is None else replace(s, amplitude=np.asarray(s.amplitude, float) * a)
        disturbance = Disturbance(scale(disturbance.joint_torque), scale(disturbance.base_wrench))
    sim_kwargs = dict(case.sim_kwargs, theta0=theta, momentum0=momentum, disturbance=disturbance,
                      seed=plan.sample_seed(i))
    if any(c in values for c in TARGET_CLASSES):
        # the true target of this sample; the controller's estimate stays the declared target's
        offset = np.zeros(3)
        if "grasp_offset" in values:
            offset[list(by_cls["grasp_offset"].index)] = values["grasp_offset"]
        one = lambda c: float(values[c][0]) if c in values else 1.0  # noqa: E731
        drawn = ", ".join(c for c in TARGET_CLASSES if c in values)
        with derived(case.source, f"sweep ({drawn}) of sample {i}", "its target: "):
            target = capture_target(sc.capture, case.source, one("target_mass"), one("target_inertia"), offset,
                                    one("tumble_rate"))
            sim_kwargs["capture"] = build_capture(sc_i, nominal, case.task, case.source, target=target)
    if any(c in values for c in WHEEL_CLASSES):
        # this sample's wheels (THEORY §12c): every wheel's inertia and speed limit times the drawn factors
        from ..model.wheels import ReactionWheels

        w = case.sim_kwargs["wheels"]
        k_J = float(values["wheel_inertia"][0]) if "wheel_inertia" in values else 1.0
        k_w = float(values["wheel_speed_max"][0]) if "wheel_speed_max" in values else 1.0
        with derived(case.source, f"sweep (wheels) of sample {i}", "its wheels: "):
            wheels = ReactionWheels(w.axes, w.inertia * k_J, w.torque_max, w.speed_max * k_w, w.friction, w.speed0,
                                    where=w.where)
            from ..model.wheels import plant_with_wheels

            plant_with_wheels(plant, wheels)  # rotors the sample's base cannot hold: refused, one line
        sim_kwargs["wheels"] = wheels
    return replace(case, scenario=sc_i, plant=plant, trajectory=trajectory, disturbance=disturbance,
                   sim_kwargs=sim_kwargs)

