"""Reading scenario files and turning them into the objects of a run (THEORY §12–13).

Every error is one line: ``FILE: field.path: value ...: what was expected``.
"""

from __future__ import annotations

import contextlib
import functools
import inspect
import math
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pydantic import ValidationError

from .._files import checked
from ..algorithms import frame_pose
from ..control import (
    CONTROLLERS,
    Circle,
    Funnel,
    Hold,
    PointToPoint,
    Switched,
    Task,
)
from ..control.base import Controller
from ..control.ppastdo import DELAY_SAMPLES_MAX
from ..control.trajectory import Trajectory
from ..errors import ControlError, FfsmError, ModelError, Refused, ScenarioError
from ..lie import exp_se3
from ..model import BUILTINS, load_urdf
from ..model.model import Model
from ..model.payload import Payload, with_payload
from ..model.thrusters import Thrusters
from ..model.wheels import BaseControl, ReactionWheels, check_unloading, plant_with_wheels
from ..sim.capture import Capture, Target
from ..sim.features import (
    Actuators,
    FlexibleJoints,
    Friction,
    Latency,
    PlantFeatures,
    check_features,
    feature_log_bytes,
    feature_ring_bytes,
    feature_substeps,
    flexible_parameters,
)
from ..sim.simulate import check_run_size, check_seed, default_substeps, memory_budget
from ..sim.world import Disturbance, Sensors, Sinusoid
from .schema import ActuatorSpec, Scenario, SubfieldError


def _compact(v) -> str:
    """A gain for a message: one number when every component has the same value."""
    a = np.atleast_1d(np.asarray(v, float))
    return f"{float(a[0]):.4g}" if a.size and (a == a[0]).all() else "[" + ", ".join(f"{x:.4g}" for x in a) + "]"


def _short(value, limit: int = 60) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


_NOT_A_FIELD = re.compile(r"^(circle|point_to_point|float|int|str|bool|\[key\]|(list|dict|tuple)\[.*\]|"
                          r"function-(after|before|wrap|plain)\[.*\])$")
_FUNNEL_PARAM = re.compile(r"\b(rho0|rho_inf|l|delta)\b (=|has)")


def format_validation_error(source: str, err: ValidationError) -> str:
    """The first pydantic error as one line naming the file, the field path and the value."""
    e = err.errors()[0]
    # pydantic's loc also names union members ("float", "list[float]"), the tagged-union tag and
    # "[key]" for a bad dict key: only the field path is the user's; a list's item is field[i]
    loc = ""
    for x in e["loc"]:
        if isinstance(x, int):
            loc += f"[{x}]"
        elif not _NOT_A_FIELD.match(x):
            loc += f".{x}" if loc else x
    sub = (e.get("ctx") or {}).get("error")
    if isinstance(sub, SubfieldError):  # a validator's refusal of one entry: a gain, a distribution's end
        loc = f"{loc}.{sub.key}" if loc else sub.key
        return f"{source}: {loc}: value {_short(sub.value)}: {sub}".replace("\n", " ")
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


@contextlib.contextmanager
def derived(source: str, fields: str, what: str = ""):
    """The field-naming layer around a derived check: a value made of several fields (a body merged with its
    satellite, a grasped target on the arm, a drawn sample, an initial state) that is refused, or whose numbers
    overflow, is refused under the fields it was made of — ``FILE: capture (mass, inertia, grasp): …`` — and
    no numpy warning reaches the terminal (an overflow is an error here, named the same way)."""
    try:
        with np.errstate(over="raise", invalid="raise", divide="raise", under="ignore"):
            yield
    except ScenarioError:
        raise
    except FfsmError as exc:
        raise ScenarioError(f"{source}: {fields}: {what}{str(exc).splitlines()[0]}") from None
    except (FloatingPointError, np.linalg.LinAlgError) as exc:
        raise ScenarioError(f"{source}: {fields}: {what}the numbers made of them overflow or are singular "
                            f"({exc}): expected values of one physical scale") from None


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
    #: a callable taking one line of what the case is doing (the sizing's stages), for a live status line
    progress: object = None

    @property
    def name(self) -> str:
        return self.scenario.meta.name

    @property
    def capture(self) -> Capture | None:
        """The case's capture event ([capture], THEORY §12a), or None."""
        return self.sim_kwargs.get("capture")

    def declared_capture(self) -> Capture | None:
        """The capture of the scenario's declared target (a sweep's sample draws another one): what the
        auto gains are sized around, whichever sample sizes them first."""
        return build_capture(self.scenario, self.nominal, self.task, self.source)

    @property
    def warnings(self) -> list[str]:
        """What is valid but suspicious in the case, one line each (``ffsm check`` and ``ffsm run`` print
        them): a base lighter than the arm it carries (:meth:`ffsm.model.model.Model.floating_base_warnings`)."""
        return [f"{self.source}: {w}" for w in self.nominal.floating_base_warnings()]

    def validate(self, kind: str) -> None:
        """Refuse a bad declaration of controller ``kind`` (no such table, unknown gains, a bad value) without
        sizing its auto gains: what a check does for every controller before any is sized."""
        spec = self._declared(kind)[0]
        if not spec.auto:
            self.controller(kind)

    def _declared(self, kind: str):
        """(spec, the gains it states) of controller ``kind``, the declaration checked (not sized)."""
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
        if spec.null_motion is not None:
            gains["null_motion"] = spec.null_motion
        gains.update(self._knows(kind))
        if spec.auto:
            names = ["lam"] + [g.name for g in CONTROLLERS[kind].gains]
            unknown = set(spec.explicit_gains) - set(names) - {"sigma_ratio", "damping", "null_damping",
                                                                "null_stiffness"}
            if unknown:
                raise ScenarioError(f"{self.source}: controllers.{kind}.gains: unknown gain(s) {sorted(unknown)} "
                                    f"beside auto; expected {', '.join(names)}")
        return spec, gains

    def _knows(self, kind: str) -> dict:
        """The controller's options from its [controllers.KIND.knows] table (THEORY §10d)."""
        spec = self.scenario.controllers[kind]
        knows = spec.knows
        if knows is None or all(getattr(knows, k) is None for k in type(knows).model_fields):
            return {}
        if kind != "PPASTDO":
            raise ScenarioError(f"{self.source}: controllers.{kind}.knows: only PPASTDO uses what it knows (its "
                                "observer predicts with the delivered torque, THEORY §10d)")
        out = {}
        bw = knows.actuator_bandwidth
        if bw == "plant":  # the plant's as declared: no lag declared, none known (a study along a factor sets it)
            act = self.scenario.plant.actuators
            bw = None if act is None else act.bandwidth
        if bw is not None:
            out["actuator_bandwidth"] = float(bw)
        if knows.delay is not None:
            out["delay_samples"] = self._known_delay(kind, knows.delay)
        out.update(self._known_drives(kind))
        return out

    def _known_drives(self, kind: str) -> dict:
        """The drives PP-ASTDO knows (THEORY §10d, "The drives"), each over the arm's joints (zero where not known):
        ``rotor_inertia`` B̂, ``drive_stiffness`` K̂, ``drive_damping`` D̂, from numbers per flexible joint of
        [plant.joints] (without it, B̂ over every joint) or "plant" (its N² J, K, D); refused in one line where the
        plant has no drive to know or the composite term could not use what is known."""
        knows = self.scenario.controllers[kind].knows
        where = f"{self.source}: controllers.{kind}.knows"
        names, n = self.nominal.joint_names, self.nominal.n
        pj = self.scenario.plant.joints
        if pj is not None:
            idx, K, D, B = flexible_parameters(FlexibleJoints(**pj.model_dump()), names, "plant")
        out = {}
        for key, arg in (("rotor_inertia", "rotor_inertia"), ("stiffness", "drive_stiffness"),
                         ("damping", "drive_damping")):
            x = getattr(knows, key)
            if x is None:
                continue
            if pj is None and (x == "plant" or key != "rotor_inertia"):
                raise ScenarioError(f"{where}.{key} = {x!r}: no [plant.joints] declared, no flexible joint whose "
                                    "drive to know")
            over = list(range(n)) if pj is None else idx
            vals = np.zeros(n)
            if x == "plant":
                vals[idx] = {"rotor_inertia": B, "stiffness": K, "damping": D}[key]
            else:
                vals[over] = _over_joints(f"{where}.{key}", x, [names[j] for j in over])
            out[arg] = vals
        if "drive_damping" in out and "drive_stiffness" not in out:
            raise ScenarioError(f"{where}.damping: known without stiffness: it sizes only the composite term, whose "
                                "gain needs the stiffness (THEORY §10d)")
        if "drive_stiffness" in out:
            if "rotor_inertia" not in out:
                raise ScenarioError(f"{where}.stiffness: known without rotor_inertia: the composite term's gain needs "
                                    "both (THEORY §10d)")
            if pj.encoders != "both":
                raise ScenarioError(f"{where}.stiffness: the composite term damps the rotor–link deflection rate, "
                                    f"which needs the motor-side rate beside the link's: plant.joints.encoders = "
                                    f"\"both\" (declared {pj.encoders!r}; THEORY §10d)")
            lone = [names[j] for j in range(n) if out["drive_stiffness"][j] > 0 and out["rotor_inertia"][j] == 0]
            if lone:
                raise ScenarioError(f"{where}.stiffness at joint {lone[0]!r} without its rotor_inertia: the composite "
                                    "term's gain needs both (THEORY §10d)")
        return out

    def _known_delay(self, kind: str, delay) -> int:
        """The delay PP-ASTDO knows, in samples of timing.Ts (THEORY §10d): a whole number of them, or "plant": the
        declared [plant.latency]'s longest sensor delay plus the computation's."""
        Ts = self.scenario.timing.Ts
        where = f"{self.source}: controllers.{kind}.knows"
        if delay == "plant":  # as declared: no [plant.latency], no delay
            lat = self.scenario.plant.latency
            k = 0 if lat is None else Latency(lat.encoders, lat.base, lat.tool, lat.compute).loop_samples(Ts, where)
            said = '"plant" (the declared [plant.latency], longest sensor delay plus the computation\'s)'
        else:
            try:
                k = int(Latency(encoders=float(delay)).samples(Ts, where)[0])
            except ControlError as exc:
                raise ScenarioError(str(exc).replace(".latency.encoders", ".delay")) from None
            said = f"{delay:g} s"
        if k > DELAY_SAMPLES_MAX:
            raise ScenarioError(f"{where}.delay = {said} is {k} samples of timing.Ts = {Ts:g} s: expected at most "
                                f"{DELAY_SAMPLES_MAX} samples (the controller predicts over its last commands)")
        return k

    def controller(self, kind: str, nominal: Model | None = None) -> Controller:
        """A controller of this case, built from the nominal model with the scenario's gains."""
        spec, gains = self._declared(kind)
        if spec.auto:
            self._check_fixed(kind, gains, nominal)
            sized = self.sized(kind)
            if not sized.feasible:
                raise Refused(f"{self.source}: {self._refusal(kind, sized)}")
            gains = {**sized.gains, **gains}
        return self._build(kind, gains, nominal)

    def _build(self, kind: str, gains: dict, nominal: Model | None = None) -> Controller:
        """The controller with these gains (the others at their defaults); its refusal names the gain's field."""
        spec = self.scenario.controllers[kind]
        try:
            return CONTROLLERS[kind](nominal or self.nominal, self.task, self.funnel, tau_max=spec.tau_max, **gains)
        except FfsmError as exc:
            # name the gain's own field where the message says which one
            msg, where = str(exc), f"controllers.{kind}"
            hit = re.search(r"unknown gain\(s\) \['(\w+)'", msg) or re.search(r"\bgain (\w+) ", msg) \
                or re.search(r"\b(null_damping|null_stiffness|sigma_ratio|tau_max)\b", msg)
            if hit:
                where += ".tau_max" if hit.group(1) == "tau_max" else f".gains.{hit.group(1)}"
            raise ScenarioError(f"{self.source}: {where}: {msg}") from None

    def _drift_cause(self) -> str | None:
        """The initial field whose motion alone carries the tool out of the funnel within the first control
        period — the initial velocity held over T_s, before any torque can act (THEORY §7) — as
        ``initial.FIELD: value V: …``; None when the start does not. A sizing whose nominal run then stops is
        the start's fault, not the gains' (a momentum of 1e6 N s on P2 moves its tool by metres in 1 ms).
        The field: the one whose removal keeps the tool in (``initial.momentum``, else ``initial.dtheta``)."""
        from ..algorithms import integrate
        from ..control.kernels import se3_error
        from ..sim.world import initial_state

        kw, ini, model = self.sim_kwargs, self.scenario.initial, self.nominal
        Ts = kw["Ts"]
        funnel = self.funnel.for_task(self.task.m)
        gd0, gd1 = (tuple(map(np.asarray, self.trajectory.sample(t))) for t in (0.0, Ts))

        def leaves(momentum, dtheta):
            """(component, its error after one period, its bound) where the drift leaves the funnel, or None."""
            q0, v0 = initial_state(model, kw["theta0"], dtheta, momentum, kw["base_position"], kw["base_quaternion"])
            e0 = se3_error(frame_pose(model, q0, self.task.frame), np.zeros(6), *gd0)[0][self.task.index]
            q1 = integrate(model, q0, v0, Ts)
            e1 = se3_error(frame_pose(model, q1, self.task.frame), np.zeros(6), *gd1)[0][self.task.index]
            lo, hi = funnel.bounds(Ts, funnel.sign(e0))
            out = [k for k in range(self.task.m) if not (np.isfinite(e1[k]) and lo[k] < e1[k] < hi[k])]
            return None if not out else (out[0], float(e1[out[0]]), float(hi[out[0]] if e1[out[0]] > 0 else lo[out[0]]))

        try:
            with np.errstate(all="ignore"):
                hit = leaves(kw["momentum0"], kw["dtheta0"])
                if hit is None:
                    return None
                field = next((name for name, without in (("momentum", (None, kw["dtheta0"])),
                                                        ("dtheta", (kw["momentum0"], None)))
                              if getattr(ini, name) is not None and np.any(getattr(ini, name))
                              and leaves(*without) is None), None)
        except (FfsmError, ValueError, np.linalg.LinAlgError):
            return None
        k, e1, bound = hit
        name = self.task.names[k]
        where = f"initial.{field}: value {_short(list(getattr(ini, field)))}" if field else \
            "initial (dtheta, momentum)"
        what = {"momentum": "an initial momentum", "dtheta": "initial joint rates"}.get(field, "an initial state")
        return (f"{where}: the initial velocity alone carries the tool out of the funnel within the first control "
                f"period (component {name}: e = {e1:.3g} at t = timing.Ts = {Ts:g} s, the funnel's bound "
                f"{bound:.3g}), before any torque can act; expected {what} the funnel can hold")

    def _sizing_cause(self, exc: FfsmError) -> str:
        """A sizing's refusal with what it was computed on, where that is not the scenario as written: the nominal
        model on the desired motion the plant's start defines (its e(0) is not the declared one when [plant]
        moves the tool), the models at the corners of the uncertainty and the targets a [sweep] may draw."""
        msg = str(exc).splitlines()[0]
        sc = self.scenario
        if "outside the funnel" in msg and "initial error" in msg:
            kw = self.sim_kwargs
            q0 = self.plant.configuration(kw["theta0"], kw["base_position"], kw["base_quaternion"])
            d = float(np.linalg.norm(frame_pose(self.plant, q0, self.task.frame)[:3, 3]
                                     - frame_pose(self.nominal, q0, self.task.frame)[:3, 3]))
            moved = [f"plant.{k}" for k in ("length", "joint_offset", "random") if getattr(sc.plant, k) is not None]
            if moved and d > 0:
                return (f"its nominal run (the nominal model on the desired motion, which starts from the plant's "
                        f"tool, THEORY §10c) starts outside the funnel: {' and '.join(moved)} put the plant's tool "
                        f"{d:.3g} m from the nominal model's, so its e(0) is not the declared one ({msg}); expected "
                        "plant factors that keep the two tools within the funnel of each other")
        if isinstance(exc, ModelError):
            spread = [f"[{t}]" for t, v in (("plant", sc.plant.mass or sc.plant.inertia or sc.plant.length),
                                             ("plant.random", sc.plant.random), ("sweep", sc.sweep)) if v]
            return (f"on the models it is sized on (the nominal model at the corners of the uncertainty"
                    f"{' of ' + ', '.join(spread) if spread else ''}"
                    f"{', carrying the targets the [capture] and its ranges allow' if sc.capture else ''}): {msg}")
        return msg

    def _fixed_gains(self, kind: str) -> dict:
        """The gains set beside auto (not the pseudo-inverse's options): sized around, and verified with the rest."""
        return {k: v for k, v in self.scenario.controllers[kind].explicit_gains.items()
                if k not in ("sigma_ratio", "damping")}

    def _check_fixed(self, kind: str, gains: dict, nominal: Model | None) -> None:
        """A gain set beside auto meets what a sized one does (THEORY §10c), before any sizing: the controller
        takes it (its value, its length), and λ, K and the self-motion hold stay within the sampled loop's
        limits the sizing keeps its own gains to (λ T_s, K T_s, ω_N T_s ≤ 0.2); then it goes through the same
        verification runs as the sized gains (:meth:`sized`, :meth:`_refusal`)."""
        from ..sim.sizing import LAMBDA_TS_MAX, NULL_TS_MAX

        self._build(kind, gains, nominal)
        Ts = self.scenario.timing.Ts
        limits = {"lam": (LAMBDA_TS_MAX / Ts, "λ T_s"), "K": (LAMBDA_TS_MAX / Ts, "K T_s"),
                  "null_damping": (2 * NULL_TS_MAX / Ts, "k_n T_s/2 = ω_N T_s"),
                  "null_stiffness": ((NULL_TS_MAX / Ts) ** 2, "√k_p T_s = ω_N T_s")}
        for g, (most, what) in limits.items():
            if g in gains and float(np.max(gains[g])) > most:
                raise ScenarioError(
                    f"{self.source}: controllers.{kind}.gains.{g}: value {_short(gains[g])}: beside auto it must "
                    f"keep {what} ≤ {LAMBDA_TS_MAX:g} at timing.Ts = {Ts:g} s, the sampled loop's limit the sized "
                    f"gains keep to (THEORY §10c); expected {g} ≤ {most:.4g}")

    def _refusal(self, kind: str, sized) -> str:
        """Why the auto gains of ``kind`` are refused, under the field at fault: the gains set beside auto when the
        sized gains alone pass the verification runs, else the sizing's own verdict (THEORY §10c)."""
        Ts, rho_inf = self.scenario.timing.Ts, self.funnel.rho_inf
        fixed = self._fixed_gains(kind)
        if not fixed:
            return f"controllers.{kind}.gains: auto: {sized.why(Ts, rho_inf)}"
        alone = self.sized(kind, with_fixed=False)
        set_ = ", ".join(f"{k} = {_short(v)}" for k, v in fixed.items())
        if alone.feasible:
            seen = sized.worst_run() and f": {sized.worst_run()}"
            first = next(iter(fixed))
            return (f"controllers.{kind}.gains.{first}: value {_short(fixed[first])}: the gains set beside auto "
                    f"({set_}) fail the verification runs the sized gains pass (THEORY §10c){seen}; without them "
                    f"the sizing gives {', '.join(f'{k} = {_compact(alone.gains.get(k))}' for k in fixed)}")
        return f"controllers.{kind}.gains: auto: {alone.why(Ts, rho_inf)} (and with {set_} set beside auto)"


    def wheel_capacity(self):
        """(each wheel's need, the lines ``ffsm check`` prints) of the scenario's reaction wheels against the task
        (THEORY §12c, "The wheels' capacity"; :func:`ffsm.sim.wheel_capacity.capacity`): the task run on the plant
        with the wheels' speed limits lifted (without the declared disturbance, which the provisional controller of
        that run is not sized for). ([], []) without wheels; computed once per scenario text, and kept on disk beside
        the sized gains (:mod:`ffsm.scenario.sized_store`): ``ffsm run`` after ``ffsm check`` reads the check's."""
        kw = self.sim_kwargs
        if kw.get("wheels") is None:
            return [], []
        key = (_sizing_key(self.text), "wheel capacity")
        if key not in _SIZED:
            from . import sized_store

            stored_as = sized_store.key(key[0], "wheel capacity", False, self._urdf_path())
            kept = sized_store.load_capacity(stored_as)
            if kept is not None:
                _SIZED[key] = kept
                return kept
            from ..sim.sizing import Problem
            from ..sim.wheel_capacity import capacity

            pb = Problem(self.nominal, self.task, self.funnel, self.trajectory, kw["Ts"], kw["horizon"], kw["theta0"],
                         capture=self.declared_capture(),
                         initial={k: kw[k] for k in ("dtheta0", "momentum0", "base_position", "base_quaternion",
                                                      "wheels", "base_control", "thrusters") if k in kw},
                         trajectory_for=lambda model: build_trajectory(self.scenario, model, self.task, self.source))
            try:
                _SIZED[key] = capacity(pb, self.plant)
            except FfsmError as exc:
                raise ScenarioError(f"{self.source}: base.wheels: the task's run with the wheels could not be made "
                                    f"({exc})") from None
            sized_store.save_capacity(stored_as, *_SIZED[key])
        return _SIZED[key]

    def verified(self, kind: str):
        """Controller ``kind``'s explicit gains (a funnel law's, not auto) run on the verification runs of the auto
        gains, the declared plant's features included (THEORY §10c step 4, :func:`ffsm.sim.gain_check.verify_given`):
        what ``ffsm check`` says of them. Computed once per scenario text."""
        return self.sized(kind, given=True)

    def sized(self, kind: str, *, with_fixed: bool = True, given: bool = False):
        """The auto gains of controller ``kind`` (THEORY §10c), computed once per scenario text and seed-free;
        ``with_fixed=False``: sized without the gains set beside auto (what :meth:`_refusal` compares with);
        ``given``: not sized, the explicit gains verified (:meth:`verified`).

        The one place where the sizing's failures become refusals: one line under ``controllers.KIND.gains``
        whatever stops it (a nominal run that ends at once, a singular matrix along it), and no numpy warning
        reaches the terminal (the values it would warn of are refused by the finiteness checks instead)."""
        import warnings

        key = (_sizing_key(self.text), kind, with_fixed, given)
        if key not in _SIZED:
            from . import sized_store

            stored_as = sized_store.key(key[0], kind, with_fixed, self._urdf_path(), given)
            kept = sized_store.load(stored_as)  # a check's or run's sizing of this very text, arm and ffsm
            if kept is not None:
                _SIZED[key] = kept
                return kept
            from .._status import waiting
            from ..sim.gain_check import size_gains

            unc, dist = sizing_inputs(self)
            kw = self.sim_kwargs
            spec = self.scenario.controllers[kind]
            fixed = self._fixed_gains(kind) if with_fixed else {}
            if spec.discretization is not None:
                fixed["discretization"] = spec.discretization
            if spec.null_motion is not None:
                fixed["null_motion"] = spec.null_motion
            fixed.update(self._knows(kind))
            where = f"{self.source}: controllers.{kind}.gains" + ("" if given else ": auto")
            doing = f"verifying {kind}'s gains" if given else f"sizing {kind}'s auto gains"
            try:
                with waiting(f"{self.name}: {doing} (a nominal run of {kw['horizon']:g} s, "
                             "THEORY §10c)") as say, np.errstate(all="ignore"), warnings.catch_warnings():
                    warnings.simplefilter("ignore", RuntimeWarning)
                    sized = size_gains(
                        self.nominal, self.task, self.funnel, self.trajectory, Ts=kw["Ts"], horizon=kw["horizon"],
                        theta0=kw["theta0"], uncertainty=unc, disturbance=dist, controllers=(kind,),
                        dtheta0=kw["dtheta0"], momentum0=kw["momentum0"], base_position=kw["base_position"],
                        base_quaternion=kw["base_quaternion"], capture=self.declared_capture(),
                        # the base's wheels and controller as declared (THEORY §10c step 4, §12c): in every run
                        **{k: kw[k] for k in ("wheels", "base_control", "thrusters") if kw.get(k) is not None},
                        target_range=target_range(self), tau_max=spec.tau_max, fixed=fixed,
                        # the advice (a T_s and a ρ∞ that pass) is for the sized gains, not for fixed ones
                        advise=not (with_fixed and self._fixed_gains(kind)),
                        progress=self.progress or (lambda line: say(f"{self.name}: {line}")),
                        trajectory_for=lambda model: build_trajectory(self.scenario, model, self.task, self.source),
                        features=kw.get("features"), given={kind: self._declared(kind)[1]} if given else None,
                        knows_plant=frozenset() if spec.knows is None else frozenset(
                            k for k in ("actuator_bandwidth", "delay", "stiffness")
                            if getattr(spec.knows, k) == "plant"),
                        motion_edit=self._motion_edit, sensors=self.sensors,
                    )[kind]
            except FfsmError as exc:
                drift = self._drift_cause()  # the start's fault, not the gains': under the initial field
                raise ScenarioError(f"{self.source}: {drift}" if drift else f"{where}: {self._sizing_cause(exc)}") \
                    from None
            except np.linalg.LinAlgError as exc:
                raise ScenarioError(f"{where}: the model is singular along the nominal run ({exc}): its masses, "
                                    "inertias or lengths (and a [capture]'s target) are too far apart for the "
                                    "dynamics to be computed") from None
            bad = [k for k, v in sized.gains.items() if not isinstance(v, str) and not np.all(np.isfinite(v))]
            if bad:
                raise ScenarioError(f"{where}: the sizing gave {bad[0]} = {sized.gains[bad[0]]}: the bounds along "
                                    "the nominal run are not finite (THEORY §10c)")
            _SIZED[key] = sized
            sized_store.save(stored_as, sized)
        return _SIZED[key]

    def _motion_edit(self, what: str, k: float):
        """[trajectory] edited for a torque refusal's advice (THEORY §10e), as ``Problem.motion_edit`` asks:
        ``what`` = "longer" (a point-to-point's duration ×k, rounded up to two digits, the horizon keeping the time
        after the motion; a circle's period ×k, its omega rounded down), "smaller" (the displacement and rotation,
        or a circle's radius, ×k) or "initial_error" (×k). (The sizing's changes, the edit as the scenario writes
        it), or None where it does not apply."""
        from ..sim.gain_check import two_digits

        sc, tr, horizon = self.scenario, self.scenario.trajectory, self.sim_kwargs["horizon"]
        point = tr.kind == "point_to_point"

        def vec(x):
            return [float(f"{k * v:.4g}") for v in x]

        def text(x):
            return "[" + ", ".join(f"{v:g}" for v in x) + "]"

        if what == "longer" and point:
            d = two_digits(tr.duration * k, up=True)
            horizon = float(f"{horizon + d - tr.duration:.6g}")
            new = {"duration": d}
            said = (f"trajectory.duration = {d:g} s with timing.horizon = {horizon:g} s (declared {tr.duration:g} "
                    f"and {self.sim_kwargs['horizon']:g}: the motion slower, the time after it kept)")
        elif what == "longer":
            w = math.copysign(two_digits(abs(tr.omega) / k, up=False), tr.omega)
            new = {"omega": w}
            said = f"trajectory.omega = {w:g} rad/s (declared {tr.omega:g}: a period {abs(tr.omega / w):.3g}× as long)"
        elif what == "smaller" and point:
            if not (any(tr.displacement) or any(tr.rotation)):
                return None
            new = {"displacement": vec(tr.displacement), "rotation": vec(tr.rotation)}
            said = (f"trajectory.displacement = {text(new['displacement'])} m and trajectory.rotation = "
                    f"{text(new['rotation'])} rad (×{k:g} of the declared)")
        elif what == "smaller":
            new = {"radius": float(f"{k * tr.radius:.4g}")}
            said = f"trajectory.radius = {new['radius']:g} m (declared {tr.radius:g})"
        elif what == "initial_error":
            if not tr.initial_error or not any(tr.initial_error):  # a circle given by its center has none
                return None
            new = {"initial_error": vec(tr.initial_error)}
            said = f"trajectory.initial_error = {text(new['initial_error'])} (×{k:g} of the declared)"
        else:
            return None
        edited = sc.model_copy(update={"trajectory": tr.model_copy(update=new)})

        def trajectory_for(model):
            return build_trajectory(edited, model, self.task, self.source)

        try:
            first = trajectory_for(self.nominal)
        except FfsmError:
            return None
        return {"trajectory": first, "trajectory_for": trajectory_for, "horizon": horizon}, said

    def _urdf_path(self) -> Path | None:
        """The arm's URDF file (None for a built-in model)."""
        urdf = self.scenario.model.urdf
        if urdf is None:
            return None
        path = Path(urdf)
        return path if path.is_absolute() else Path(self.base_dir) / path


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
    lo, hi = dist.reach()
    return max(abs(lo - 1.0), abs(hi - 1.0))


def target_range(case: Case):
    """The range of targets the auto gains are sized for after a capture (THEORY §12a): the [sweep]
    target_mass and target_inertia factors and the largest grasp_offset (the declared target alone
    without a [sweep])."""
    from ..sim.sizing import TargetRange

    sw = case.scenario.sweep
    if sw is None:
        return TargetRange()
    fm = (1.0, 1.0) if sw.target_mass is None else sw.target_mass.reach()
    fi = (1.0, 1.0) if sw.target_inertia is None else sw.target_inertia.reach()
    off = 0.0 if sw.grasp_offset is None else max(abs(x) for x in sw.grasp_offset.reach())
    return TargetRange((min(fm[0], 1.0), max(fm[1], 1.0)), (min(fi[0], 1.0), max(fi[1], 1.0)), off)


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
    scale = 1.0 if amp is None else max(1.0, amp.reach()[1])
    if scale != 1.0:
        dist = Disturbance(*(None if x is None else Sinusoid(np.asarray(x.amplitude) * scale, x.omega, x.phase)
                             for x in (dist.joint_torque, dist.base_wrench)))
    return Uncertainty(dev["mass"], dev["inertia"], dev["length"]), dist


def check_start(case: Case, kinds=None) -> None:
    """Refuse an initial error outside the funnel before anything runs (THEORY §7), for the controllers
    ``kinds`` (all of the scenario's when None): a controller nobody asked for is neither sized nor refused."""
    from ..control.base import Desired, Measurement
    from ..sim.world import initial_state

    kw = case.sim_kwargs
    with derived(case.source, "initial (theta, dtheta, momentum, base pose)", "the initial state: "):
        q0, v0 = initial_state(case.plant, kw["theta0"], kw["dtheta0"], kw["momentum0"], kw["base_position"],
                               kw["base_quaternion"])
        g0 = frame_pose(case.plant, q0, case.task.frame)
    check_capture(case)
    for kind in (case.scenario.controllers if kinds is None else kinds):
        c = case.controller(kind)
        try:
            c.reset(0.0, Measurement(q0, v0, g0), Desired(*case.trajectory.sample(0.0)))
        except FfsmError as exc:
            raise ScenarioError(f"{case.source}: funnel: {exc}") from None


def build_model(sc: Scenario, source: str, base_dir: Path) -> Model:
    """The nominal model of [model]; refused under its field (model.urdf, model.params, the base and mount), an
    overflow included (no numpy warning)."""
    with np.errstate(over="raise", invalid="raise", divide="raise", under="ignore"):
        return _build_model(sc, source, base_dir)


def _build_model(sc: Scenario, source: str, base_dir: Path) -> Model:
    m = sc.model
    try:
        if m.builtin is not None:
            build = BUILTINS[m.builtin]
            if m.source is not None:
                build = functools.partial(build, source=m.source)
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
            try:
                checked(path, "a URDF file", error=ScenarioError)
            except ScenarioError as exc:
                raise ScenarioError(f"{source}: model.urdf: {exc}") from None
            base = None if m.base is None else m.base.model_dump()
            mount = None if m.mount is None else m.mount.model_dump()
            model = load_urdf(path, tools=dict(m.tools) or None, base=base, mount=mount, mimic=m.mimic,
                              balance_inertia=m.balance_inertia)
    except TypeError as exc:
        raise ScenarioError(f"{source}: model.params: {exc}") from None
    except ScenarioError:
        raise
    except FfsmError as exc:
        msg = str(exc)
        hit = re.match(r"mount: (base|mount)\.(\w+)", msg)  # the satellite's own fields (ffsm.model.mount)
        where = f"model.{hit.group(1)}.{hit.group(2)}" if hit else "model.params" if m.builtin is not None \
            and m.params else "model" if m.builtin is not None else \
            "model (urdf, base, mount)" if m.base is not None else "model.urdf"
        raise ScenarioError(f"{source}: {where}: {msg}") from None
    except (FloatingPointError, np.linalg.LinAlgError) as exc:
        raise ScenarioError(f"{source}: model: its numbers overflow or are singular ({exc})") from None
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
    """The desired motion of [trajectory], switched at t_c to [capture] after's manoeuvre if it has one."""
    first = _first_trajectory(sc, plant, task, source)
    cap = sc.capture
    if cap is None or cap.after is None:
        return first
    Ts = sc.timing.Ts
    t_c = round(cap.time / Ts) * Ts  # the capture's sample (ffsm.sim.capture.Capture.sample)
    g_c = first.sample(t_c)[0]
    if cap.after.kind == "hold":
        then = Hold(g_c)
    else:
        b = cap.after
        goal = g_c @ exp_se3(np.concatenate([np.zeros(3), np.asarray(b.rotation, float)]))
        goal[:3, 3] = g_c[:3, 3] + np.asarray(b.displacement, float)
        try:
            then = PointToPoint(g_c, goal, b.duration, t_c)
        except FfsmError as exc:
            raise ScenarioError(f"{source}: capture.after: {exc}") from None
    return Switched(first, then, t_c - 0.5 * Ts)


def _first_trajectory(sc: Scenario, plant: Model, task: Task, source: str) -> Trajectory:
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
    for where, dur in (("trajectory.duration", getattr(sc.trajectory, "duration", None)),
                       ("capture.after.duration", getattr(getattr(sc.capture, "after", None), "duration", None))):
        if dur is not None and dur < sc.timing.Ts:  # a motion between two samples is a step, not a motion
            raise ScenarioError(f"{source}: {where}: value {dur:g} s is shorter than one control period "
                                f"(timing.Ts = {sc.timing.Ts:g} s); expected a duration ≥ {sc.timing.Ts:g} s")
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
    capture = build_capture(sc, nominal, task, source)
    ini = sc.initial
    sim_kwargs = dict(horizon=sc.timing.horizon, Ts=sc.timing.Ts, substeps=sc.timing.substeps,
                      theta0=np.asarray(ini.theta, float),
                      dtheta0=None if ini.dtheta is None else np.asarray(ini.dtheta, float),
                      momentum0=None if ini.momentum is None else np.asarray(ini.momentum, float),
                      base_position=tuple(ini.base_position), base_quaternion=tuple(ini.base_quaternion),
                      disturbance=disturbance, sensors=sensors, log_every=sc.output.log_every,
                      seed=sc.seed if seed is None else seed)
    if capture is not None:
        sim_kwargs["capture"] = capture
    features = build_features(sc, plant, source, sim_kwargs)
    if features is not None:
        sim_kwargs["features"] = features
    sim_kwargs.update(build_wheels(sc, plant, source))
    case = Case(sc, text, source, base_dir, nominal, plant, task, funnel, trajectory, disturbance, sensors,
                sim_kwargs)
    check_timing(case)
    return case


def _over_joints(where: str, x, names: list[str]) -> np.ndarray:
    """A value per joint of ``names``, as [plant.joints] takes it: one number (each), a list over them, a table
    {joint = value} (a joint it does not name: 0), or one line naming the field."""
    if isinstance(x, dict):
        unknown = [k for k in x if k not in names]
        if unknown:
            raise ScenarioError(f"{where}: unknown joint {unknown[0]!r}; expected one of {names}")
        return np.array([float(x.get(nm, 0.0)) for nm in names])
    if isinstance(x, list):
        if len(x) != len(names):
            raise ScenarioError(f"{where}: {len(x)} values, expected {len(names)} (one per joint: {names}) or one "
                                "number")
        return np.array(x, float)
    return np.full(len(names), float(x))


def build_features(sc: Scenario, plant: Model, source: str, sim_kwargs: dict) -> PlantFeatures | None:
    """The [plant] features (THEORY §12b) as ``ffsm.PlantFeatures``, checked against the plant and the timing
    (a delay not a whole number of samples, a stiff spring that needs more substeps than allowed or than
    timing.substeps gives) before anything runs; None when none is declared."""
    p = sc.plant
    # [plant.actuators] absent or not, the delivered torque saturates at tau_max = "urdf" by default (THEORY §12b)
    act = Actuators(**(p.actuators or ActuatorSpec()).model_dump())
    f = PlantFeatures(
        joints=None if p.joints is None else FlexibleJoints(**p.joints.model_dump()),
        friction=None if p.friction is None else Friction(**p.friction.model_dump()),
        latency=None if p.latency is None else Latency(**p.latency.model_dump()),
        actuators=act, where="plant")
    Ts, substeps = sc.timing.Ts, sc.timing.substeps
    if p.joints is not None and p.joints.encoders == "both" and sc.sensors.joint_velocity > 0:
        raise ScenarioError(f"{source}: plant.joints.encoders = \"both\" with sensors.joint_velocity = "
                            f"{sc.sensors.joint_velocity:g} rad/s: the motor-side rate's noise is not modelled yet "
                            "(expected joint_velocity = 0, or encoders \"link\" or \"motor\")")
    try:
        check_features(f, plant, Ts, "timing.Ts")
        if p.joints is None and p.friction is None and p.latency is None and p.actuators is None \
                and not f.declared_for(plant):
            return None  # no table and an arm that states no effort limit: today's plant
        if sc.capture is not None and not f.actuators_only and f.declared_for(plant):
            raise ControlError("plant: flexible joints, friction or latency with a [capture] are not supported yet "
                               "(drop one of the two; the actuators' lag, rate limit and saturation are)")
        q0 = plant.configuration(sim_kwargs["theta0"], sim_kwargs["base_position"], sim_kwargs["base_quaternion"])
        nsub = default_substeps(Ts) if substeps is None else substeps
        feature_substeps(f, plant, q0, Ts, substeps, nsub, names={"substeps": "timing.substeps", "Ts": "timing.Ts"})
    except ControlError as exc:
        raise ScenarioError(f"{source}: {exc}") from None
    return f


def build_wheels(sc: Scenario, plant: Model, source: str) -> dict:
    """``{wheels, base_control, thrusters}`` of ``simulate`` from [base.wheels], [base.thrusters] and [base.control]
    (THEORY §12c, §12d), checked against the plant and the timing before anything runs (rotors the base cannot hold,
    a rate that is not a whole number of samples, momentum management without a wheel speed limit); {} without
    them."""
    b = sc.base
    if b is None:
        return {}
    out = {}
    try:
        c = b.control
        control = BaseControl(c.mode, c.kp, c.kd, c.rate, c.attitude, c.kp_position, c.kd_position, c.position,
                              c.unload_at, c.unload_to, c.unload_gain, where="base.control")
        if b.wheels is None and b.thrusters is None and c.mode == "free-floating":
            return {}  # nothing on the base (its fields checked all the same)
        control.every(sc.timing.Ts)
        out["base_control"] = control
        if b.wheels is not None:
            w = b.wheels
            wheels = ReactionWheels(w.axes, w.inertia, math.inf if w.torque_max is None else w.torque_max,
                                    math.inf if w.speed_max is None else w.speed_max, w.friction, w.speed0,
                                    where="base.wheels")
            plant_with_wheels(plant, wheels)
            out["wheels"] = wheels
            check_unloading(control, wheels)
        if b.thrusters is not None:
            t = b.thrusters
            out["thrusters"] = Thrusters(t.force_max, t.torque_max, t.impulse_bit, t.angular_impulse_bit,
                                         where="base.thrusters")
    except ModelError as exc:
        raise ScenarioError(f"{source}: {exc}") from None
    return out


def check_timing(case: Case, horizon: float | None = None) -> int:
    """The number of control periods of a run of ``case`` (``horizon``: the command line's --horizon, in
    place of the file's), after refusing a run that has no sample or whose log would not fit in memory:
    one line naming the field (``timing.horizon``, ``timing.Ts``, ``output.log_every``, ``--horizon``) and
    the numbers (:func:`ffsm.sim.simulate.check_run_size`)."""
    sc, m = case.scenario, case.plant
    names = {"horizon": "timing.horizon" if horizon is None else "--horizon", "Ts": "timing.Ts",
             "log_every": "output.log_every", "substeps": "timing.substeps"}
    try:
        f = case.sim_kwargs.get("features")
        K = check_run_size(sc.timing.horizon if horizon is None else horizon, sc.timing.Ts, sc.output.log_every,
                           sc.timing.substeps, nq=m.nq, nv=m.nv, n=m.n, m=case.task.m, names=names,
                           extra_row=0 if f is None else feature_log_bytes(f, m))
    except FfsmError as exc:
        raise ScenarioError(f"{case.source}: {exc}") from None
    lat = f.latency if isinstance(f, PlantFeatures) else None
    if lat is not None:  # the delay rings, sized by the run (features.ring_rows): a long run of long delays
        need, budget = feature_ring_bytes(f, m, sc.timing.Ts, K + 1), memory_budget()
        if need > budget:
            key = max(("encoders", "base", "tool", "compute"), key=lambda k: getattr(lat, k))
            raise ScenarioError(f"{case.source}: plant.latency.{key} = {getattr(lat, key):g} s at timing.Ts = "
                                f"{sc.timing.Ts:g} s over {K + 1} samples: delay rings of {need / 1e9:.3g} GB, more "
                                f"than the {budget / 1e9:.3g} GB a run may use here (half the memory available): "
                                f"shorten plant.latency.{key} or the horizon, or lengthen timing.Ts")
    return K


def capture_target(spec, source: str, mass: float = 1.0, inertia: float = 1.0, offset=None,
                   tumble: float = 1.0) -> Target:
    """The target of a [capture] table; a sweep's draws scale its mass, its inertia and the angular part of
    its twist (the tumble rate) and move its grasp point by ``offset`` (m, tool frame)."""
    from ..model.payload import inertia_matrix
    from ..model.urdf import rpy_to_rot

    g = np.eye(4)
    if spec.grasp.rotation is not None:
        g[:3, :3] = np.asarray(spec.grasp.rotation, float)
    elif spec.grasp.rpy is not None:
        g[:3, :3] = rpy_to_rot(spec.grasp.rpy)
    g[:3, 3] = np.asarray(spec.grasp.xyz, float) + (0.0 if offset is None else np.asarray(offset, float))
    try:
        body = Payload(spec.mass * mass, np.asarray(spec.com, float),
                       inertia_matrix(spec.inertia, "capture.inertia") * inertia, g, name="capture")
    except FfsmError as exc:
        raise ScenarioError(f"{source}: {exc}") from None
    relative = spec.twist is None
    twist = np.asarray(spec.twist if spec.twist is not None else (spec.relative_twist or [0.0] * 6), float)
    twist[3:] *= tumble
    return Target(body, twist, relative=relative)


def build_capture(sc: Scenario, nominal: Model, task: Task, source: str, target: Target | None = None
                  ) -> Capture | None:
    """The [capture] table as a :class:`~ffsm.sim.capture.Capture` (THEORY §12a), or None; ``target``
    replaces the declared one (a sweep's draw; the controller's estimate stays the declared target's)."""
    spec = sc.capture
    if spec is None:
        return None
    Ts, horizon = sc.timing.Ts, sc.timing.horizon
    k = round(spec.time / Ts)
    if not (1 <= k and (k + 1) * Ts <= horizon + 1e-12):
        raise ScenarioError(f"{source}: capture.time: value {spec.time:g} s: beyond the run (timing.horizon = "
                            f"{horizon:g} s, Ts = {Ts:g} s); expected Ts ≤ time ≤ horizon − Ts")
    if any(sc.model.gravity):
        raise ScenarioError(f"{source}: capture: model.gravity = {sc.model.gravity}: a capture is for orbit "
                            "(its momentum bookkeeping assumes gravity = 0)")
    frame = spec.frame if spec.frame is not None else task.frame
    try:
        nominal.frame(frame)
    except FfsmError as exc:
        raise ScenarioError(f"{source}: capture.frame: {exc}") from None
    declared = capture_target(spec, source)
    est = None
    if spec.estimate is not None:
        with derived(source, "capture.estimate", "the controller's model of the target: "):
            est = declared.body.scaled(spec.estimate.mass, spec.estimate.inertia, name="estimate")
    funnel = None
    if spec.funnel is not None:
        f = spec.funnel
        try:
            funnel = Funnel(f.rho0, f.rho_inf, f.l, f.delta).for_task(task.m)
        except FfsmError as exc:
            hit = _FUNNEL_PARAM.search(str(exc))
            raise ScenarioError(f"{source}: capture.funnel{'.' + hit.group(1) if hit else ''}: {exc}") from None
    return Capture(spec.time, target or declared, est, funnel, frame)


def arm_reach(model: Model, frame: str | None) -> tuple[np.ndarray, float]:
    """(origin of the first joint on the path to ``frame``, in the base frame; the largest distance from it
    that the frame can reach: the sum of the link lengths along the path, ∞ with an unlimited prismatic
    joint)."""
    body, off = model.frame(frame)
    path = []
    i = body
    while i > 0:
        path.append(i)
        i = model.bodies[i].parent
    path.reverse()
    if not path:
        return np.zeros(3), 0.0
    reach = float(np.linalg.norm(off[:3, 3]))
    for i in path[1:]:
        reach += float(np.linalg.norm(model.bodies[i].placement[:3, 3]))
    for i in path:
        b = model.bodies[i]
        if b.joint_type == "prismatic":
            if b.limits is None:
                return model.bodies[path[0]].placement[:3, 3].copy(), np.inf
            reach += max(abs(b.limits[0]), abs(b.limits[1]))
    return model.bodies[path[0]].placement[:3, 3].copy(), reach


def check_capture(case: Case) -> None:
    """Refuse, before anything runs, a capture (THEORY §12a) whose grasp lies beyond the arm's reach (the
    desired tool position at t_c and at the end of a berth, from the first joint at the initial base pose), or
    whose restarted funnel is narrower at t_c than the funnel before it (an error that funnel allows at t_c
    would already be outside the restarted one)."""
    cap = case.capture
    if cap is None:
        return
    sc, src = case.scenario, case.source
    frame = cap.frame if cap.frame is not None else case.task.frame
    # the models after t_c (ffsm.sim.capture.CaptureEvent), built now rather than at t_c: a target the arm cannot
    # carry is refused before the run, under its fields, not half-way through it
    with derived(src, "capture (mass, inertia, com, grasp)", f"the target fixed to frame {frame!r}: "):
        with_payload(case.plant, frame, cap.target.body)
    if cap.estimate is not None:
        with derived(src, "capture.estimate", f"the controller's model of the target fixed to frame {frame!r}: "):
            with_payload(case.nominal, frame, cap.estimate)
    Ts = sc.timing.Ts
    t_c = cap.sample(Ts) * Ts
    shoulder_b, reach = arm_reach(case.nominal, case.task.frame)  # the desired motion is the task frame's
    ini = sc.initial
    q0 = case.nominal.configuration(ini.theta, ini.base_position, ini.base_quaternion)
    g_b = frame_pose(case.nominal, q0, case.nominal.body_names[0])
    shoulder = g_b[:3, :3] @ shoulder_b + g_b[:3, 3]
    when = [("the grasp", t_c, "grasped")]
    if sc.capture.after is not None and sc.capture.after.kind == "berth":
        when.append(("the berthing pose", t_c + sc.capture.after.duration, "brought"))
    for what, t, verb in when:
        p = case.trajectory.sample(t)[0][:3, 3]
        d = float(np.linalg.norm(p - shoulder))
        if d > reach:
            raise ScenarioError(
                f"{src}: capture: {what} (t = {t:g} s) is at {np.round(p, 4).tolist()} m, {d:.4g} m from the "
                f"arm's first joint, beyond its reach {reach:.4g} m (the sum of its link lengths): the target "
                f"cannot be {verb} there")
    if cap.funnel is not None:
        lo, hi = case.funnel.bounds(t_c, np.ones(case.task.m))
        wide = np.maximum(hi, -lo)  # the wide side: e(t_c) may be anywhere up to it
        for k, name in enumerate(case.task.names):
            if not cap.funnel.rho0[k] > wide[k]:
                raise ScenarioError(
                    f"{src}: capture.funnel.rho0: component {name}: {cap.funnel.rho0[k]:.6g} is not above the "
                    f"funnel's bound at t_c = {t_c:g} s ({wide[k]:.6g}): an error that funnel allows there would "
                    f"already be outside the restarted funnel; expected rho0 > {wide[k]:.6g}")


def read_text(path: str | Path) -> str:
    """A scenario file's text, or one line saying why it cannot be read."""
    from .._files import read_text as checked_text

    return checked_text(path, "a scenario file (TOML)", error=ScenarioError)


def _absolute_urdf(data: dict, base_dir: Path) -> bool:
    """Make a relative ``model.urdf`` in a scenario's TOML data absolute (against ``base_dir``); whether it was."""
    model = data.get("model", {})
    if isinstance(model.get("urdf"), str) and not Path(model["urdf"]).is_absolute():
        model["urdf"] = str((Path(base_dir) / model["urdf"]).resolve())
        return True
    return False


def copy_text(text: str, base_dir: Path) -> str:
    """A scenario's text as a copy of it written elsewhere (a sweep's ``scenario.toml``) runs it: the text itself,
    unless its URDF path is relative, which is then made absolute (the rest as read)."""
    import tomli_w

    data = tomllib.loads(text)
    return tomli_w.dumps(data) if _absolute_urdf(data, base_dir) else text


def scenario_text_for(text: str, base_dir: Path, controllers, edit=None) -> str:
    """The scenario's text with only ``controllers`` (their tables as given), no ``[tune]``, a relative URDF path
    made absolute (the file is written elsewhere, e.g. in an output folder), and ``edit(data)`` applied to its
    TOML data: the scenario file a trial of ``ffsm tune`` or a point of ``ffsm robustness`` runs."""
    import tomli_w

    data = tomllib.loads(text)
    data["controllers"] = {k: dict(data["controllers"][k]) for k in controllers}
    data.pop("tune", None)
    _absolute_urdf(data, base_dir)
    if edit is not None:
        edit(data)
    return tomli_w.dumps(data)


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
