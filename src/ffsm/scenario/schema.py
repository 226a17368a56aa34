"""The scenario file format (TOML), validated with pydantic (API.md "Scenario files").

Unknown keys are errors everywhere; values are strict (no string read as a number).
docs/scenario.md, the format's reference, is generated from these classes and their
field docstrings (``python3 -m ffsm.scenario.reference --write``). A scenario is one *case* — model, plant
uncertainty, disturbances, sensors, initial state, trajectory, task, funnel, timing,
seed — and the set of controllers to run on it, each with its gains.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Annotated, ClassVar, Literal

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, field_validator, model_validator
from pydantic_core import core_schema

from ..control import CONTROLLERS
from ..errors import FfsmError
from ..model import BUILTINS
from ..model.builders import BUILTIN_SOURCES, ETS_VII_SOURCES
from ..sim.features import RANGES as FEATURE_RANGES
from ..sim.simulate import check_seed

# --------------------------------------------------------------------------- plausible ranges, with units


@dataclass(frozen=True)
class Within:
    """A plausible range of a physical value, with its unit: checked where the value enters, so that an absurd
    value is refused under its own name ("capture.mass: value 1e+30: expected a mass in (0, 1e+06] kg") before
    anything derived from it (an inertia, a merged body, a sizing run) fails in its place. Used as the
    metadata of a number, ``Annotated[float, MASS]``; docs/scenario.md shows it (ffsm.scenario.reference)."""

    what: str  # "a mass"
    unit: str  # "kg"; "" for a factor
    hi: float
    lo: float | None = None  # None: |x| ≤ hi
    lo_open: bool = False  # (lo, hi] rather than [lo, hi]
    hi_text: str | None = None  # how hi is written ("2π")

    def __get_pydantic_core_schema__(self, source, handler):
        return core_schema.no_info_after_validator_function(self.check, handler(source))

    def holds(self, x: float) -> bool:
        if self.lo is None:
            return abs(x) <= self.hi
        return (x > self.lo if self.lo_open else x >= self.lo) and x <= self.hi

    def check(self, x):
        if not self.holds(x):
            raise ValueError(f"expected {self.what} {self.text}")
        return x

    @property
    def text(self) -> str:
        hi = self.hi_text or f"{self.hi:g}"
        unit = f" {self.unit}" if self.unit else ""
        if self.lo is None:
            return f"with |x| ≤ {hi}{unit}"
        return f"in {'(' if self.lo_open else '['}{self.lo:g}, {hi}]{unit}"


#: the ranges (THEORY §2, §12, §12a): far beyond any spacecraft or arm, well inside what the dynamics computes
#: without overflow (a mass of 1e30 kg times a lever of 1e6 m squared is not a number an inertia can hold)
MASS = Within("a mass", "kg", 1e6, 1e-6)  # the ISS: 4.2e5 kg; a milligram
INERTIA = Within("an inertia component", "kg m²", 1e9)  # the ISS: ~1e8 kg m²
LENGTH = Within("a length", "m", 100.0)  # in a body's frame: CoMs, mounts, grasps, offsets
POSITION = Within("a position", "m", 1e4)  # in the inertial frame
ANGLE = Within("an angle", "rad", 2 * math.pi, hi_text="2π")
JOINT = Within("a joint coordinate", "rad or m", 100.0)
JOINT_RATE = Within("a joint rate", "rad/s or m/s", 100.0)
TWIST = Within("a twist component", "m/s or rad/s", 10.0)  # a target's, relative to the tool at grasp
RATE = Within("an angular rate", "rad/s", 1e3)
MOMENTUM = Within("a momentum component", "N s or N m s", 1e6)
GRAVITY = Within("a gravity component", "m/s²", 100.0)
FORCE = Within("a force or torque amplitude", "N or N m", 1e6)
PHASE = Within("a phase", "rad", 1e3)
FACTOR = Within("a factor", "", 1e3, 1e-3)
NOISE = Within("a standard deviation or step (in the field's unit)", "", 10.0, 0.0)
SPREAD = Within("a funnel width", "m or rad", 100.0, 0.0, lo_open=True)
FUNNEL_RATE = Within("a convergence rate", "1/s", 1e4, 1e-3)  # settling in a fraction of a ms to an hour
DURATION = Within("a duration", "s", 1e7, 0.0, lo_open=True)
PERIOD = Within("a control period", "s", 1.0, 0.0, lo_open=True)

Mass = Annotated[float, MASS]
Length = Annotated[float, LENGTH]
Angle = Annotated[float, ANGLE]
Factor = Annotated[float, FACTOR]


def _sizes(*sizes: int, what: str, rows: int | None = None):
    """A list of one of these lengths (or ``rows`` rows of ``rows``); its message says which lengths and what they
    mean (not "at most 3 items", which is what a union of lengths would say of a list of 4)."""
    def check(v):
        if not isinstance(v, list):
            return v
        if rows is not None and v and all(isinstance(r, list) for r in v):
            if len(v) != rows or any(len(r) != rows for r in v):
                raise ValueError(f"rows of {', '.join(str(len(r)) for r in v)} values, expected {what}")
            return v
        if len(v) not in sizes:
            raise ValueError(f"{len(v)} values, expected {what}")
        return v
    return BeforeValidator(check)


def vec(n: int, within: Within | None = None):
    """n numbers, each within ``within``."""
    item = float if within is None else Annotated[float, within]
    return Annotated[list[item], _sizes(n, what=f"{n}"), Field(min_length=n, max_length=n)]


Vec3 = vec(3)
Vec4 = vec(4)
Vec6 = vec(6)
PerBody = Factor | list[Factor] | dict[str, Factor]
LengthVec = vec(3, LENGTH)
PerBodyVec = LengthVec | list[LengthVec] | dict[str, LengthVec]
#: an inertia about a CoM: 3 principal moments or 6 components (3 × 3 where a matrix is allowed)
Inertia36 = Annotated[vec(3, INERTIA) | vec(6, INERTIA),
                      _sizes(3, 6, what="3 (principal moments) or 6 (ixx, iyy, izz, ixy, ixz, iyz)")]
Inertia369 = Annotated[vec(3, INERTIA) | vec(6, INERTIA) | Annotated[list[vec(3, INERTIA)],
                                                                     Field(min_length=3, max_length=3)],
                       _sizes(3, 6, what="3 (principal moments), 6 (ixx, iyy, izz, ixy, ixz, iyz) or 3 rows of 3",
                              rows=3)]


class SubfieldError(ValueError):
    """A validator's refusal of one entry of its field (a gain in a gains table): the message names the entry
    (``format_validation_error`` appends ``key`` to the field's path and shows ``value``)."""

    def __init__(self, key: str, value, message: str):
        super().__init__(message)
        self.key, self.value = key, value


class Strict(BaseModel):
    # strict: a number is a number, never a string or a boolean ("20" is refused, not read as 20.0); the
    # docstring under a field is its description (docs/scenario.md is generated from them)
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, validate_default=True, strict=True,
                              use_attribute_docstrings=True)


def _seed(v):
    if v is not None:
        try:
            check_seed(v, "seed")
        except FfsmError as exc:
            raise ValueError(str(exc).split(": ", 1)[1]) from None
    return v


class Meta(Strict):
    name: str = "scenario"
    """the case's name: folder names, tables and titles use it."""
    description: str = ""
    """free text, kept with the results."""


class BaseSpec(Strict):
    """The satellite body a URDF arm is mounted on (THEORY §2, "Mounting")."""

    mass: Mass = Field(description="kg")
    inertia: Inertia36 = Field(description="kg m² about the CoM, satellite frame: principal moments "
                               "[ixx, iyy, izz] or [ixx, iyy, izz, ixy, ixz, iyz]")
    com: LengthVec = Field([0.0, 0.0, 0.0], description="m, in the satellite frame")


class MountSpec(Strict):
    xyz: LengthVec = Field([0.0, 0.0, 0.0], description="m, the arm's root link in the satellite frame")
    rpy: vec(3, ANGLE) = Field([0.0, 0.0, 0.0], description="rad, roll-pitch-yaw of the arm's root link")


class ModelSpec(Strict):
    """The nominal model: exactly one of builtin and urdf."""

    builtin: Literal[tuple(BUILTINS)] | None = None
    """a built-in model (planar_2dof is benchmark P2, THEORY §13; `ffsm check` shows the others)."""
    urdf: str | None = None
    """a URDF file, relative to the scenario's folder; its root link is the satellite base."""
    source: Literal[ETS_VII_SOURCES] | None = None
    """which published transcription of a built-in that has several (ets_vii: bmsd, the default, trm or
    onorbitros; docs/ets_vii.md compares them)."""
    params: dict[str, float | list[float]] = Field(default_factory=dict,
                                                   description="arguments of the built-in builder")
    tools: dict[str, str] = Field(default_factory=dict, description="tool frame name → URDF link")
    gravity: vec(3, GRAVITY) = [0.0, 0.0, 0.0]
    """inertial gravity, m/s² (zero in orbit; for ground tests)."""
    mimic: Literal["coupled", "independent"] = Field(
        "coupled", description="URDF <mimic> joints: coupled (no coordinate of their own) or independent")
    balance_inertia: bool = Field(False, description="set principal moments that break the triangle inequality "
                                                     "to their mean (reported)")
    base: BaseSpec | None = Field(None, description="a satellite body that carries the URDF's root link "
                                  "(instead of the root link being the base)")
    mount: MountSpec | None = Field(None, description="pose of the URDF's root link on the satellite base")

    @model_validator(mode="after")
    def _one_source(self):
        if (self.builtin is None) == (self.urdf is None):
            raise ValueError(f"give exactly one of builtin = {' | '.join(map(repr, BUILTINS))} or urdf = 'PATH'")
        if self.source is not None and self.source not in BUILTIN_SOURCES.get(self.builtin, ()):
            with_sources = " or ".join(f"builtin = {b!r}" for b in BUILTIN_SOURCES)
            raise ValueError(f"source = {self.source!r} picks a transcription of a built-in model: it needs "
                             f"{with_sources}, not {'urdf' if self.builtin is None else f'builtin = {self.builtin!r}'}")
        if self.urdf is None and (self.base is not None or self.mount is not None):
            raise ValueError("base and mount put a URDF arm on a satellite: they need urdf = 'PATH'")
        if self.mount is not None and self.base is None:
            raise ValueError("mount needs base = { mass, inertia, com } (the satellite that carries the arm)")
        return self


class RandomSpec(Strict):
    mass: float | None = Field(None, ge=0.0, lt=1.0)
    """relative spread a of each body's mass factor: uniform on [1 − a, 1 + a], or normal with std a."""
    inertia: float | None = Field(None, ge=0.0, lt=1.0)
    """relative spread of each body's inertia factor (as mass)."""
    length: float | None = Field(None, ge=0.0, lt=1.0)
    """relative spread of each link's length factor (links 1..n, as mass)."""
    distribution: Literal["uniform", "normal"] = "uniform"
    """how the factors are drawn (from the scenario's seed)."""


def _feature(key: str, what: str) -> Within:
    """The range of a plant feature's field (``ffsm.sim.features.RANGES``, THEORY §12b), as a Within."""
    lo, hi, lo_open, unit = FEATURE_RANGES[key]
    return Within(what, unit, hi, lo, lo_open=lo_open)


def _per_joint(w: Within):
    """One number (every joint concerned), a list over them, or a table {joint name = value}."""
    x = Annotated[float, w]
    return x | list[x] | dict[str, x]


class JointsSpec(Strict):
    """Flexible joints, Spong's reduced model (THEORY §12b): per joint a torsional spring-damper between the link
    and a rotor behind a gear. Each number: one for every flexible joint, a list over them (in the order of
    `flexible`) or a table {joint = value}. Defaults: a mid-size harmonic drive (THEORY §12b gives the sources)."""

    stiffness: _per_joint(_feature("joints.stiffness", "a joint stiffness")) = 2.0e4
    """K, N·m/rad: harmonic drives of mid-size arms 1e4–1e5 (THEORY §12b)."""
    damping: _per_joint(_feature("joints.damping", "a joint damping")) = 5.0
    """D, N·m·s/rad, the spring's."""
    rotor_inertia: _per_joint(_feature("joints.rotor_inertia", "a rotor inertia")) = 1.0e-4
    """J, kg·m², the rotor's at the motor; the link sees B = N² J."""
    gear_ratio: _per_joint(_feature("joints.gear_ratio", "a gear ratio")) = 100.0
    """N, motor turns per link turn."""
    encoders: Literal["link", "motor", "both"] = "link"
    """where the encoders read Θ, Θ̇: the link, or the motor (θ = θ_m/N of a flexible joint); "both": Θ, Θ̇ from the
    link and the motor rate θ̇ beside them, read with the encoders' delay (PP-ASTDO's composite term, THEORY §10d)."""
    flexible: list[str] | None = None
    """which joints are flexible (names); default every joint."""


class FrictionSpec(Strict):
    """Joint friction at the link side (after the gear): on the motor of a flexible joint, on the joint itself when it
    is rigid (THEORY §12b), τ_f(w) = (F_c + (F_s − F_c) exp(−(w/v_s)²)) tanh(w/ε) + F_v w. Each number per joint
    as in [plant.joints]."""

    coulomb: _per_joint(_feature("friction.coulomb", "a friction torque")) = 0.5
    """F_c, N·m, sliding."""
    static: _per_joint(_feature("friction.static", "a friction torque")) = 0.8
    """F_s, N·m, breakaway; ≥ coulomb."""
    stribeck_velocity: _per_joint(_feature("friction.stribeck_velocity", "a velocity")) = 0.01
    """v_s, rad/s."""
    viscous: _per_joint(_feature("friction.viscous", "a viscous coefficient")) = 0.1
    """F_v, N·m·s/rad."""
    smoothing: _per_joint(_feature("friction.smoothing", "a velocity")) = 1e-3
    """ε, rad/s, the tanh's width: below breakaway a joint creeps at ≈ ε atanh(τ/F_s) (THEORY §12b)."""


class LatencySpec(Strict):
    """Delays, s, each a whole number of samples timing.Ts (THEORY §12b); before d samples have passed a sensor
    reports the first measurement, and the actuators deliver zero before the first command arrives."""

    encoders: Annotated[float, _feature("latency.encoders", "a delay")] = 0.0
    """of Θ, Θ̇."""
    base: Annotated[float, _feature("latency.base", "a delay")] = 0.0
    """of the base's pose and twist."""
    tool: Annotated[float, _feature("latency.tool", "a delay")] = 0.0
    """of the tool pose (the camera's, or the nominal one computed from the delayed Θ̂)."""
    compute: Annotated[float, _feature("latency.compute", "a delay")] = 0.0
    """of the control output: τ_k applied from sample k + d_c."""


class ActuatorSpec(Strict):
    """The actuators between the command and the joint (THEORY §12b), beside the controller's saturation. Present or
    not, the delivered torque saturates at the robot description's effort limits unless tau_max says otherwise."""

    bandwidth: Annotated[float, _feature("actuators.bandwidth", "a bandwidth")] | None = None
    """f_b, Hz: a first-order lag τ̇_a = 2π f_b (τ_cmd − τ_a) (absent: none)."""
    rate_limit: Annotated[float, _feature("actuators.rate_limit", "a torque rate")] | None = None
    """r, N·m/s: |τ̇_a| ≤ r (absent: none)."""
    tau_max: Literal["urdf", "none"] | _per_joint(_feature("actuators.tau_max", "a torque bound")) = "urdf"
    """τ_max, N·m: the delivered torque is clipped, |τ_a| ≤ τ_max, after the lag and rate limit: "urdf" (the robot
    description's effort limits; none at a joint, or an arm, that states none), one number (every joint), a list over
    the joints, a table {joint = value} (the others keep the description's), or "none" (THEORY §12b)."""

    @field_validator("tau_max", mode="before")
    @classmethod
    def _tau_max(cls, v):
        """One message for every wrong value (not one per member of the union)."""
        w = _feature("actuators.tau_max", "a torque bound")

        def number(x) -> bool:
            return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) and w.holds(x)

        if isinstance(v, str):
            ok = v in ("urdf", "none")
        else:
            vals = list(v.values()) if isinstance(v, dict) else v if isinstance(v, list) else [v]
            ok = bool(vals) and all(number(x) for x in vals)
        if ok:
            return v
        raise ValueError(f'expected "urdf" (the robot description\'s effort limits), "none", a torque bound '
                         f'{w.text}, a list of them (one per joint) or a table {{joint = torque bound}}')


class PlantSpec(Strict):
    """The true plant: the nominal model with these factors and offsets (THEORY §12), and what a real arm adds
    (THEORY §12b); the controller's model stays rigid and delay-free."""

    mass: PerBody | None = None
    """factor on each body's mass: one number (every body), a list over the bodies (base first) or a table {body =
    factor}."""
    inertia: PerBody | None = None
    """factor on each body's inertia about its CoM (as mass)."""
    length: PerBody | None = None
    """factor on each link's length: its children's joints, its tools and its CoM lever; one number applies to links
    1..n, not the base's mounts."""
    com: PerBodyVec | None = None
    """offset of each body's CoM in its link frame, m: one 3-vector (links 1..n), a list over the bodies or a table."""
    joint_offset: PerBodyVec | None = None
    """offset of each joint's placement, m (as com)."""
    random: RandomSpec | None = None
    """factors drawn at random, multiplying the ones above."""
    joints: JointsSpec | None = None
    """flexible joints (THEORY §12b)."""
    friction: FrictionSpec | None = None
    """joint friction (THEORY §12b)."""
    latency: LatencySpec | None = None
    """sensor and computation delays (THEORY §12b)."""
    actuators: ActuatorSpec | None = None
    """actuator lag, torque-rate limit and saturation (THEORY §12b; absent: saturation at the description's effort
    limits)."""

    @field_validator("mass", "inertia", "length")
    @classmethod
    def _positive(cls, v):
        vals = v.values() if isinstance(v, dict) else (v if isinstance(v, list) else [v] if v is not None else [])
        for x in vals:
            if not x > 0:
                raise ValueError(f"factor {x} must be > 0")
        return v


#: the reaction wheels' ranges (THEORY §12c): past any spacecraft's wheels or control moment gyros
WHEEL_INERTIA = Within("a rotor inertia", "kg m²", 1e6, 0.0, lo_open=True)
WHEEL_TORQUE = Within("a wheel torque limit", "N m", 1e6, 0.0, lo_open=True)
WHEEL_SPEED = Within("a wheel speed limit", "rad/s", 1e5, 0.0, lo_open=True)
WHEEL_SPIN = Within("a wheel speed", "rad/s", 1e5)
WHEEL_FRICTION = Within("a viscous coefficient", "N m s/rad", 1e6, 0.0)
ATTITUDE_GAIN = Within("an attitude gain", "N m/rad or N m s/rad", 1e9, 0.0, lo_open=True)
CONTROL_RATE = Within("a control rate", "Hz", 1e6, 0.0, lo_open=True)
#: the thrusters' and the free-flying mode's ranges (THEORY §12d)
THRUST = Within("a thrust limit", "N or N m", 1e6, 0.0, lo_open=True)
IMPULSE_BIT = Within("a minimum impulse bit", "N s or N m s", 1e6, 0.0)
POSITION_GAIN = Within("a position gain", "N/m or N s/m", 1e9, 0.0, lo_open=True)
UNLOAD_GAIN = Within("an unloading gain", "1/s", 1e4, 0.0, lo_open=True)
UNLOAD_AT = Within("a fraction of the speed limit", "", 1.0, 0.0, lo_open=True)
FRACTION = Within("a fraction of the speed limit", "", 1.0, 0.0)


def _per_base_axis(x):
    """One number (the three base axes) or a list of three (x, y, z): a list of another length is refused here,
    before its items are read as one number."""
    if isinstance(x, list) and len(x) != 3:
        raise ValueError(f"{len(x)} values, expected one number or 3 (x, y, z of the base frame)")
    return x


def _thrust_value():
    x = Annotated[float, THRUST]
    return Annotated[x | list[x], BeforeValidator(_per_base_axis)]


def _per_wheel_value(w: Within):
    """One number (every wheel) or a list of one per wheel."""
    x = Annotated[float, w]
    return x | list[x]


class WheelsSpec(Strict):
    """Reaction wheels on the base (THEORY §12c): each a rotor spinning about its axis, fixed in the base frame. The
    base ([model] base, or the model's root body) is the satellite with its wheels locked: it holds the rotors' mass
    and inertia. Each number: one for every wheel, or a list of one per wheel (in the order of `axes`)."""

    axes: Annotated[list[vec(3)], Field(min_length=1)]
    """each wheel's spin axis in the base frame (normalised), e.g. [[1, 0, 0], [0, 1, 0], [0, 0, 1]]."""
    inertia: _per_wheel_value(WHEEL_INERTIA)
    """J, kg m²: each rotor's inertia about its axis."""
    torque_max: _per_wheel_value(WHEEL_TORQUE) | None = None
    """N m: each motor's torque limit (absent: none)."""
    speed_max: _per_wheel_value(WHEEL_SPEED) | None = None
    """rad/s: each wheel's speed limit, relative to the base (absent: none)."""
    friction: _per_wheel_value(WHEEL_FRICTION) = 0.0
    """N m s/rad: viscous friction between rotor and base."""
    speed0: _per_wheel_value(WHEEL_SPIN) = 0.0
    """rad/s: the initial spin, relative to the base (initial.momentum is the total, the wheels' included)."""


class ThrustersSpec(Strict):
    """The base's thrusters as one bounded body wrench (THEORY §12d): the force acts through the base body's CoM, the
    torque is pure; each limit is one number for the three base axes or a list of three (x, y, z)."""

    force_max: _thrust_value()
    """N: the force limit per axis of the base frame."""
    torque_max: _thrust_value()
    """N m: the torque limit per axis of the base frame."""
    impulse_bit: Annotated[float, IMPULSE_BIT] = 0.0
    """N s: an axis whose force over one firing period (base.control.rate) delivers less fires nothing (0: none)."""
    angular_impulse_bit: Annotated[float, IMPULSE_BIT] = 0.0
    """N m s: the same for the torque."""


class BaseControlSpec(Strict):
    """The base's mode (THEORY §12c, §12d)."""

    mode: Literal["free-floating", "controlled-floating", "free-flying"] = "free-floating"
    """free-floating: the wheels, if any, are free (no motor torque), the thrusters idle; controlled-floating: a
    quaternion-feedback attitude controller drives the wheels to hold the base's attitude (its position is free);
    free-flying: that, and the thrusters hold the base's position; in either controlled mode the thrusters' torque
    unloads the wheels when unload_at is set."""
    kp: Annotated[float, ATTITUDE_GAIN] | None = None
    """k_p, N m/rad: τ_c = −2 k_p ε − k_d ω̂_b, ε the attitude error quaternion's vector part (needed when
    controlled)."""
    kd: Annotated[float, ATTITUDE_GAIN] | None = None
    """k_d, N m s/rad (needed when controlled)."""
    rate: Annotated[float, CONTROL_RATE] | None = None
    """Hz: the attitude controller's rate, a whole number of samples timing.Ts (absent: every sample)."""
    attitude: Vec4 | None = None
    """the base attitude held, quaternion [x, y, z, w] (absent: the initial one)."""
    kp_position: Annotated[float, POSITION_GAIN] | None = None
    """k_P, N/m (free-flying): f_I = −k_P (p̂ − p_d) − k_D ṗ̂, the thrusters' force in the inertial frame."""
    kd_position: Annotated[float, POSITION_GAIN] | None = None
    """k_D, N s/m (free-flying)."""
    position: vec(3, POSITION) | None = None
    """p_d, m (free-flying): the base origin's position held, inertial frame (absent: the initial one)."""
    unload_at: Annotated[float, UNLOAD_AT] | None = None
    """controlled-floating or free-flying: the thrusters' torque unloads the wheels from when one reaches this
    fraction of its speed limit, in (0, 1] (absent: no momentum management; controlled-floating: their force stays
    zero)."""
    unload_to: Annotated[float, FRACTION] | None = None
    """… until every wheel is back to this fraction of its limit (absent: unload_at / 2)."""
    unload_gain: Annotated[float, UNLOAD_GAIN] | None = None
    """k_u, 1/s: the unloading torque n = −k_u h_w (needed with unload_at)."""

    @model_validator(mode="after")
    def _gains(self):
        if self.mode in ("controlled-floating", "free-flying") and (self.kp is None or self.kd is None):
            missing = " and ".join(k for k in ("kp", "kd") if getattr(self, k) is None)
            raise ValueError(f"mode = {self.mode!r} needs the attitude gains {missing} (kp in N m/rad, kd in "
                             "N m s/rad)")
        if self.mode == "free-flying" and (self.kp_position is None or self.kd_position is None):
            missing = " and ".join(k for k in ("kp_position", "kd_position") if getattr(self, k) is None)
            raise ValueError(f"mode = 'free-flying' needs the position gains {missing} (kp_position in N/m, "
                             "kd_position in N s/m)")
        return self


class SatelliteSpec(Strict):
    """The satellite's own actuators (THEORY §12c, §12d)."""

    wheels: WheelsSpec | None = None
    """reaction wheels, [base.wheels]."""
    thrusters: ThrustersSpec | None = None
    """thrusters, [base.thrusters] (THEORY §12d)."""
    control: BaseControlSpec = Field(default_factory=BaseControlSpec)
    """the base's mode and controller, [base.control]."""

    @model_validator(mode="after")
    def _wheels_to_act_with(self):
        if self.control.mode in ("controlled-floating", "free-flying") and self.wheels is None:
            raise ValueError(f"control.mode = {self.control.mode!r} needs reaction wheels to act with: a "
                             "[base.wheels] table")
        if self.control.mode == "free-flying" and self.thrusters is None:
            raise ValueError("control.mode = 'free-flying' needs thrusters to hold the position with: a "
                             "[base.thrusters] table")
        if self.control.unload_at is not None and self.thrusters is None:
            raise ValueError(f"control.unload_at = {self.control.unload_at:g}: momentum management needs thrusters to "
                             "unload the wheels with: a [base.thrusters] table")
        return self


class InitialSpec(Strict):
    theta: list[Annotated[float, JOINT]]
    """Θ(0), one value per joint (rad, or m for a prismatic joint)."""
    dtheta: list[Annotated[float, JOINT_RATE]] | None = None
    """Θ̇(0), one value per joint (default zeros)."""
    momentum: vec(6, MOMENTUM) | None = None
    """Ψ0, the inertial momentum [linear; angular] about the inertial origin, N s and N m s (default zero); the base
    twist is chosen to give it."""
    base_position: vec(3, POSITION) = [0.0, 0.0, 0.0]
    """the base's position in the inertial frame, m."""
    base_quaternion: Vec4 = [0.0, 0.0, 0.0, 1.0]
    """the base's attitude (x, y, z, w); normalised before use, a zero quaternion is refused."""

    @field_validator("base_quaternion")
    @classmethod
    def _unit(cls, q):
        n = math.sqrt(sum(x * x for x in q))
        if n < 1e-9:
            raise ValueError("quaternion has zero norm")
        return q


class SinusoidSpec(Strict):
    amplitude: Annotated[float, FORCE] | list[Annotated[float, FORCE]]
    """a of a sin(ω t + φ): one number (every component) or one per component (joints for joint_torque; fx, fy, fz, nx,
    ny, nz for base_wrench), N m, N or N and N m."""
    omega: Annotated[float, RATE] | list[Annotated[float, RATE]] = 1.0
    """ω, rad/s (one number or one per component)."""
    phase: Annotated[float, PHASE] | list[Annotated[float, PHASE]] = 0.0
    """φ, rad (one number or one per component)."""


class DisturbanceSpec(Strict):
    joint_torque: SinusoidSpec | None = None
    """τ_d(t) added to the joint torques (THEORY §12)."""
    base_wrench: SinusoidSpec | None = None
    """an external wrench on the base, in the base frame."""


class SensorSpec(Strict):
    base_position: Annotated[float, NOISE] = 0.0
    """standard deviation of the base position noise, m."""
    base_attitude: Annotated[float, NOISE] = 0.0
    """standard deviation of the base attitude noise (a rotation vector on the right), rad."""
    joint_position: Annotated[float, NOISE] = 0.0
    """standard deviation of the encoder noise, rad (or m)."""
    base_twist: Annotated[float, NOISE] = 0.0
    """standard deviation of the base twist noise, m/s and rad/s."""
    joint_velocity: Annotated[float, NOISE] = 0.0
    """standard deviation of the joint rate noise, rad/s (or m/s)."""
    tool_position: Annotated[float, NOISE] = 0.0
    """standard deviation of the camera's tool position noise, m."""
    tool_attitude: Annotated[float, NOISE] = 0.0
    """standard deviation of the camera's tool attitude noise, rad."""
    joint_position_step: Annotated[float, NOISE] = 0.0
    """encoder quantization step, rad (0: none)."""
    joint_velocity_step: Annotated[float, NOISE] = 0.0
    """joint rate quantization step, rad/s (0: none)."""
    tool_pose: Literal["camera", "nominal"] = "camera"
    """camera: the plant's tool pose, measured; nominal: the nominal kinematics at the measured q."""


class CircleSpec(Strict):
    """A circle: exactly one of center and initial_error."""

    kind: Literal["circle"]
    """a circle at a fixed attitude (the tool's at t = 0)."""
    radius: Annotated[float, Within("a radius", "m", 100.0, 0.0, lo_open=True)]
    """r, m."""
    omega: Annotated[float, RATE]
    """Ω of p_d = c + r (cos(Ωt + φ) u + sin(Ωt + φ) w), rad/s; |Ω| T_s < π."""
    phase: Annotated[float, PHASE] = 0.0
    """φ, rad."""
    plane_u: Vec3 = [1.0, 0.0, 0.0]
    """u, the first direction of the circle's plane (inertial frame)."""
    plane_w: Vec3 = [0.0, 1.0, 0.0]
    """w, the second (made orthogonal to u)."""
    center: vec(3, POSITION) | None = None
    """c, m (inertial frame); or give initial_error."""
    initial_error: list[Length] | None = Field(
        None, description="choose the centre so that e(0) equals this (position components)")

    @model_validator(mode="after")
    def _center(self):
        if (self.center is None) == (self.initial_error is None):
            raise ValueError("give exactly one of center or initial_error")
        return self


class PointToPointSpec(Strict):
    kind: Literal["point_to_point"]
    """a geodesic on SE(3) with a quintic time scaling, at rest before t0 and after t0 + duration."""
    displacement: LengthVec = [0.0, 0.0, 0.0]
    """the goal's translation from the start, m (inertial frame)."""
    rotation: vec(3, ANGLE) = Field([0.0, 0.0, 0.0], description="rotation vector (rad) of the goal, tool frame")
    duration: Annotated[float, DURATION]
    """the motion's duration, s."""
    t0: Annotated[float, Within("a start time", "s", 1e7, 0.0)] = 0.0
    """when the motion starts, s."""
    initial_error: vec(6, Within("an error component", "m or rad", 100.0)) = Field(
        [0.0] * 6, description="e(0): [position (m); orientation rotation vector (rad)]")


class TaskSpec(Strict):
    components: str | list[str] = "pose"
    """a preset (planar_position, position, pose, orientation) or a list of components from x, y, z, rx, ry, rz (THEORY
    §6)."""
    frame: str | None = None
    """the tool frame to track (default: the model's default tool)."""


class FunnelSpec(Strict):
    rho0: Annotated[float, SPREAD] | list[Annotated[float, SPREAD]]
    """ρ_0 of ρ(t) = (ρ_0 − ρ_∞) e^{−l t} + ρ_∞, m or rad: one number (every component) or one per component (THEORY
    §7)."""
    rho_inf: Annotated[float, SPREAD] | list[Annotated[float, SPREAD]]
    """ρ_∞ (0 < ρ_∞ < ρ_0): the largest steady-state error."""
    l: Annotated[float, FUNNEL_RATE] | list[Annotated[float, FUNNEL_RATE]] = 1.0
    """l > 0, 1/s: the least convergence rate."""
    delta: float | list[float] = 0.2
    """δ in (0, 1]: the overshoot side of the funnel is δ ρ."""


ControllerKind = Literal[tuple(CONTROLLERS)]  # the built-in controllers, by name
TORQUE_BOUND = Within("a torque bound", "N m or N", 1e6, 0.0, lo_open=True)
GAIN_MAX = 1e12  # 1/s, 1/s², s-units: beyond any gain a sampled loop can use


def _toml_type(x) -> str:
    return {str: "string", dict: "table", list: "list"}.get(type(x), type(x).__name__)


KNOWN_ROTOR = Within("a rotor inertia at the link side", "kg·m²", 1e6, 0.0)
KNOWN_STIFFNESS = Within("a joint stiffness", "N·m/rad", 1e9, 0.0)
KNOWN_DAMPING = Within("a joint damping", "N·m·s/rad", 1e6, 0.0)


class KnowsSpec(Strict):
    """What a controller is told of the true plant beyond its rigid model (THEORY §10d): PP-ASTDO's observer then
    predicts with the torque the plant receives instead of the command, and its model and law hold the drives it
    knows."""

    actuator_bandwidth: (Annotated[float, _feature("actuators.bandwidth", "a bandwidth")] | Literal["plant"]
                         | None) = None
    """f_b, Hz: the actuators' first-order lag as the controller believes it; "plant": the [plant.actuators]
    bandwidth the scenario declares (and a robustness study along it sets; none declared: no lag known)."""
    delay: Annotated[float, _feature("latency.encoders", "a delay")] | Literal["plant"] | None = None
    """d, s, a whole number of samples: the loop's delay as the controller believes it (the sensors' and the
    computation's together); "plant": the [plant.latency] the scenario declares, its longest sensor delay plus
    the computation's (none declared: no delay; THEORY §10d)."""
    rotor_inertia: _per_joint(KNOWN_ROTOR) | Literal["plant"] | None = None
    """B̂, kg·m² at the link side (N² J): the drives' rotors as the controller believes them, an armature on its model's
    joint diagonal (THEORY §10d, "The drives"); per joint as in [plant.joints] (one number, a list over its flexible
    joints, or a table {joint = value}; without [plant.joints], over every joint); "plant": the declared [plant.joints]'
    N² J."""
    stiffness: _per_joint(KNOWN_STIFFNESS) | Literal["plant"] | None = None
    """K̂, N·m/rad: the drives' stiffness as the controller believes it, per flexible joint as in [plant.joints], or
    "plant"; with rotor_inertia and [plant.joints] encoders = "both", the composite term damps the rotor–link
    deflection (THEORY §10d)."""
    damping: _per_joint(KNOWN_DAMPING) | Literal["plant"] | None = None
    """D̂, N·m·s/rad: the drives' own damping as the controller believes it (the composite term adds what the mode
    lacks; absent: none believed), per flexible joint, or "plant"."""


class ControllerSpec(Strict):
    gains: dict[str, bool | float | list[float]] | Literal["auto"] = Field(
        default_factory=dict, description='the gains, or "auto" (sized from the model, THEORY §10c); '
        "{ auto = true, K = 50 } sizes the rest")
    tau_max: Annotated[float, TORQUE_BOUND] | list[Annotated[float, TORQUE_BOUND]] | None = None
    """actuator saturation |τ_k| ≤ τ_max, N m (one number or one per joint; none if absent)."""
    discretization: Literal["implicit", "explicit"] | None = Field(
        None, description="PP-ASTDO's observer discretization (THEORY §10b; default implicit)")
    knows: KnowsSpec | None = None
    """what PP-ASTDO is told of the plant beyond its rigid model (THEORY §10d); absent: nothing."""
    null_motion: Literal["hold", "reaction_null"] | None = None
    """n > m, the self-motion: "hold" (about the first measurement, the default) or "reaction_null" (its velocity
    the one that cancels the base rotation the joints make, THEORY §6)."""

    @field_validator("gains", mode="before")
    @classmethod
    def _entries(cls, v):
        """Each entry by its own name: auto a boolean (``auto = 1`` is not read as "not auto"), every gain a
        finite number or a non-empty list of them (a string or NaN beside auto is not "a valid boolean")."""
        if isinstance(v, str) and v != "auto":
            raise ValueError('expected "auto" or a table of gains, e.g. { lam = 30.0, K = 30.0 }')
        if not isinstance(v, dict):
            return v
        for k, x in v.items():
            if k == "auto":
                if not isinstance(x, bool):
                    raise SubfieldError(k, x, "expected true or false (a number is not a boolean)")
                continue
            items = x if isinstance(x, list) else [x]
            if isinstance(x, list) and not x:
                raise SubfieldError(k, x, "no value, expected a number or one per task component")
            for y in items:
                if isinstance(y, bool):
                    raise SubfieldError(k, x, "expected a number (only auto = true is a flag)")
                if not isinstance(y, (int, float)):
                    raise SubfieldError(k, x, f"expected a number, not a {_toml_type(y)}")
                if not math.isfinite(y):
                    raise SubfieldError(k, x, "expected a finite number")
                if abs(y) > GAIN_MAX:  # no gain of any unit is this large; the controller checks its sign
                    raise SubfieldError(k, x, f"expected a gain with |x| ≤ {GAIN_MAX:g}")
        return v

    @field_validator("gains")
    @classmethod
    def _auto_flag(cls, v):
        if isinstance(v, dict) and v.get("auto") is False:
            v = {k: x for k, x in v.items() if k != "auto"}
        return v

    @property
    def auto(self) -> bool:
        return self.gains == "auto" or (isinstance(self.gains, dict) and self.gains.get("auto") is True)

    @property
    def explicit_gains(self) -> dict:
        return {} if self.gains == "auto" else {k: v for k, v in self.gains.items() if k != "auto"}


# --------------------------------------------------------------------------- [capture]: grasping a target


def _inertia_values(v):
    """Refuse an inertia (3 principal moments, 6 components or 3×3) that is not positive definite."""
    from ..errors import FfsmError
    from ..model.payload import inertia_matrix

    try:
        inertia_matrix(v, "inertia")
    except FfsmError as exc:
        raise ValueError(str(exc).removeprefix("inertia: ")) from None
    return v


class GraspSpec(Strict):
    """The target frame's pose in the tool frame at grasp (g_tp)."""

    xyz: LengthVec = Field([0.0, 0.0, 0.0], description="m, the target frame's origin in the tool frame")
    rpy: vec(3, ANGLE) | None = Field(None, description="rad, roll-pitch-yaw of the target frame in the tool frame")
    rotation: Annotated[list[Vec3], Field(min_length=3, max_length=3)] | None = Field(
        None, description="3×3 rotation matrix of the target frame in the tool frame (rows), instead of rpy")

    @model_validator(mode="after")
    def _rotation(self):
        if self.rpy is not None and self.rotation is not None:
            raise ValueError("give rpy or rotation, not both")
        if self.rotation is not None:
            import numpy as np

            R = np.asarray(self.rotation, float)
            err, det = float(np.abs(R.T @ R - np.eye(3)).max()), float(np.linalg.det(R))
            if err > 1e-6 or det < 0:
                raise ValueError(f"rotation is not a rotation matrix: max |RᵀR − I| = {err:.3g}, det R = {det:.3g} "
                                 "(expected RᵀR = I, det R = +1)")
        return self


class EstimateSpec(Strict):
    """The controller's model of the target from t_c on: the declared target with these factors."""

    mass: Factor = Field(1.0, description="factor on the target's mass")
    inertia: Factor = Field(1.0, description="factor on the target's inertia about its CoM")


class HoldSpec(Strict):
    """Rest at the desired pose of t_c (the grasp pose) from t_c on."""

    kind: Literal["hold"]
    """rest at the grasp pose."""


class BerthSpec(Strict):
    """Bring the target from the desired pose of t_c to a berthing pose: a geodesic with a quintic time
    scaling (as point_to_point), from t_c over ``duration``."""

    kind: Literal["berth"]
    """move the target from the grasp pose to the berthing pose."""
    displacement: LengthVec = Field([0.0, 0.0, 0.0], description="m, inertial frame, from the grasp pose")
    rotation: vec(3, ANGLE) = Field([0.0, 0.0, 0.0], description="rad, rotation vector of the berthing pose, "
                                    "tool frame")
    duration: Annotated[float, DURATION] = Field(description="s, from t_c")


class CaptureSpec(Strict):
    """A target grasped at t_c as an inelastic impact (THEORY §12a). Its true values; the controller
    knows only ``estimate`` (none: its model keeps no payload)."""

    time: Annotated[float, DURATION] = Field(description="s, t_c (the sample nearest it), within [T_s, "
                                             "horizon − T_s]")
    mass: Mass = Field(description="kg, the target's mass")
    inertia: Inertia369 = Field(
        description="kg m² about the target's CoM, target axes: principal moments, [ixx, iyy, izz, ixy, ixz, iyz] "
        "or 3×3")
    com: LengthVec = Field([0.0, 0.0, 0.0], description="m, the target's CoM in the target frame")
    grasp: GraspSpec = Field(default_factory=GraspSpec)
    """the target frame's pose in the tool frame at grasp (default: the tool frame itself)."""
    relative_twist: vec(6, TWIST) | None = Field(None, description="[m/s; rad/s], the target's body twist relative to "
                                        "the tool just before the grasp, target frame (default zero)")
    twist: vec(6, TWIST) | None = Field(None, description="[m/s; rad/s], the target's absolute body twist, instead")
    estimate: EstimateSpec | None = None
    """the controller's model of the target from t_c (default: none, its model keeps no payload)."""
    funnel: FunnelSpec | None = Field(None, description="a funnel restarted at t_c (with the controller)")
    after: Annotated[HoldSpec | BerthSpec, Field(discriminator="kind")] | None = Field(
        None, description='the desired motion from t_c: { kind = "hold" } rests at the grasp pose; '
        '{ kind = "berth", displacement (m, inertial), rotation (rad, rotation vector, tool frame), duration (s) } '
        "moves there from it; default: the trajectory goes on")
    frame: str | None = Field(None, description="the frame the target is fixed to (default: the task's)")

    _inertia = field_validator("inertia")(_inertia_values)

    @model_validator(mode="after")
    def _one_twist(self):
        if self.relative_twist is not None and self.twist is not None:
            raise ValueError("give relative_twist or twist, not both")
        return self


class TimingSpec(Strict):
    horizon: float = Field(20.0, gt=0.0)
    """the run's length, s (at least one control period)."""
    Ts: Annotated[float, PERIOD] = 1e-3
    """the control period T_s, s (zero-order hold)."""
    substeps: int | None = Field(None, ge=1)
    """RKMK4 steps of the plant per control period (default: enough for steps ≤ 1 ms)."""


class OutputSpec(Strict):
    log_every: int = Field(1, ge=1)
    """keep every log_every-th sample in result.nc (metrics of effort use every sample)."""
    figures: bool = True
    """write the figures of each run."""
    animation: bool = False
    """write an animated GIF of each run."""


# --------------------------------------------------------------------------- [sweep]: Monte Carlo draws


class Distribution(Strict):
    """uniform(low, high), or normal(mean, std) optionally clipped to [low, high]."""

    bound: ClassVar[Within | None] = None  # the plausible range of a draw (low, high, mean; std up to its size)
    default_mean: ClassVar[float] = 0.0

    distribution: Literal["uniform", "normal"] = "uniform"
    """uniform(low, high), or normal(mean, std) clipped to [low, high] where given."""
    low: float | None = None
    """the lower end (uniform) or clip (normal)."""
    high: float | None = None
    """the upper end (uniform) or clip (normal)."""
    mean: float | None = None
    """the mean of a normal distribution (default: 1 for a factor, 0 for an offset)."""
    std: float | None = Field(None, gt=0.0)
    """the standard deviation of a normal distribution."""

    @model_validator(mode="after")
    def _complete(self):
        if self.distribution == "uniform":
            if self.low is None or self.high is None:
                raise ValueError("a uniform distribution needs low and high")
            if self.mean is not None or self.std is not None:
                raise ValueError("mean and std are for distribution = 'normal'; a uniform one has low and high")
        elif self.std is None:
            raise ValueError("a normal distribution needs std (and optionally mean, low, high to clip)")
        if self.low is not None and self.high is not None and not self.low < self.high:
            raise ValueError(f"low = {self.low} must be < high = {self.high}")
        b = self.bound
        if b is not None:
            for key in ("low", "high", "mean"):
                x = getattr(self, key)
                if x is not None and not b.holds(x) and not (key == "low" and x <= 0 and b.lo is not None):
                    raise SubfieldError(key, x, f"expected {b.what} {b.text}")
            if self.std is not None and not self.std <= b.hi:
                raise SubfieldError("std", self.std, f"expected at most {b.hi:g}{' ' + b.unit if b.unit else ''} "
                                                     f"(the range of {b.what}, {b.text})")
        return self

    def reach(self) -> tuple[float, float]:
        """(low, high) the draws reach: the clip or the uniform's ends, mean ± 3σ where a normal one is not
        clipped (what the auto gains are sized for, THEORY §10c)."""
        lo, hi = self.low, self.high
        if self.distribution == "normal":
            mean = self.default_mean if self.mean is None else self.mean
            lo = mean - 3 * self.std if lo is None else lo
            hi = mean + 3 * self.std if hi is None else hi
        return lo, hi


class FactorDistribution(Distribution):
    """A relative factor on a nominal value (mean 1 if normal); it must stay > 0."""

    bound: ClassVar[Within] = FACTOR
    default_mean: ClassVar[float] = 1.0

    @model_validator(mode="after")
    def _positive(self):
        if self.low is None or not self.low > 0:
            hint = "" if self.distribution == "uniform" else " (a normal factor needs low > 0 to clip it)"
            raise ValueError(f"a factor must stay > 0: low = {self.low}, expected > 0{hint}")
        if self.high is not None and not self.high > 0:
            raise ValueError(f"a factor must stay > 0: high = {self.high}, expected > 0")
        return self


class AmplitudeDistribution(Distribution):
    """A factor on the disturbance amplitudes (mean 1 if normal); ≥ 0 (0 = no disturbance)."""

    what: ClassVar[str] = "an amplitude factor"
    bound: ClassVar[Within] = Within("a factor", "", 1e3, 0.0)
    default_mean: ClassVar[float] = 1.0

    @model_validator(mode="after")
    def _nonnegative(self):
        if self.low is None or not self.low >= 0:
            hint = "" if self.distribution == "uniform" else " (a normal factor needs low ≥ 0 to clip it)"
            raise ValueError(f"{self.what} must stay ≥ 0: low = {self.low}, expected ≥ 0{hint}")
        return self


class TumbleDistribution(AmplitudeDistribution):
    """A factor on the angular part of the target's twist (mean 1 if normal); ≥ 0 (0 = no tumble)."""

    what: ClassVar[str] = "a tumble-rate factor"


class JointOffsetDistribution(Distribution):
    """An additive offset (rad or m) on Θ0, drawn per joint (mean 0 if normal)."""

    bound: ClassVar[Within] = JOINT
    joints: list[str] | None = Field(None, min_length=1, description="joints to vary (default: all)")


Axis6 = Literal["fx", "fy", "fz", "nx", "ny", "nz"]


class MomentumOffsetDistribution(Distribution):
    """An additive offset on the components of Ψ0 = [linear; angular] (N s, N m s; mean 0 if normal)."""

    bound: ClassVar[Within] = MOMENTUM
    components: list[Axis6] | None = Field(None, min_length=1,
                                           description="components of Ψ0 to vary (default: all six)")


Axis3 = Literal["x", "y", "z"]


class GraspOffsetDistribution(Distribution):
    """An additive offset (m) on the target's grasp point, per axis of the tool frame (mean 0 if normal)."""

    bound: ClassVar[Within] = LENGTH
    axes: list[Axis3] | None = Field(None, min_length=1, description="axes to vary (default: x, y, z)")


class SweepSpec(Strict):
    """What ``ffsm sweep`` draws per sample (THEORY §12); each class independently per body/joint/component.

    mass, inertia, length: factors on the nominal model's values (length: links 1..n,
    the base's mounts unchanged), multiplying any explicit [plant] values;
    disturbance_amplitude: one factor on every disturbance amplitude; theta0 and
    momentum: offsets added to [initial]. With a [capture]: target_mass and target_inertia,
    factors on the target's (one each); grasp_offset, an offset of its grasp point per tool
    axis (m); tumble_rate, one factor on the angular part of its twist. The controller's
    estimate stays the declared target's. With [base.wheels]: wheel_inertia and wheel_speed_max, one
    factor each on every wheel's rotor inertia and speed limit (THEORY §12c). ``seed``: the sweep's
    seed (default: the scenario's).
    """

    seed: int | None = None
    """the sweep's seed (default: the scenario's), an integer in [0, 2**63 − 1]."""
    mass: FactorDistribution | None = None
    """factor on each body's mass, drawn per body."""
    inertia: FactorDistribution | None = None
    """factor on each body's inertia about its CoM, drawn per body."""
    length: FactorDistribution | None = None
    """factor on each link's length (links 1..n), drawn per link."""
    disturbance_amplitude: AmplitudeDistribution | None = None
    """one factor on every disturbance amplitude."""
    theta0: JointOffsetDistribution | None = None
    """offset added to Θ(0), drawn per joint, rad or m."""
    momentum: MomentumOffsetDistribution | None = None
    """offset added to the components of Ψ0, N s or N m s."""
    target_mass: FactorDistribution | None = None
    """with a [capture]: one factor on the target's mass (its estimate stays the declared one's)."""
    target_inertia: FactorDistribution | None = None
    """with a [capture]: one factor on the target's inertia about its CoM."""
    grasp_offset: GraspOffsetDistribution | None = None
    """with a [capture]: offset added to the target's grasp point, m, drawn per tool axis."""
    tumble_rate: TumbleDistribution | None = None
    """with a [capture]: one factor (≥ 0) on the angular part of the target's twist."""
    wheel_inertia: FactorDistribution | None = None
    """with [base.wheels]: one factor on every wheel's rotor inertia (THEORY §12c)."""
    wheel_speed_max: FactorDistribution | None = None
    """with [base.wheels]: one factor on every wheel's speed limit."""

    _check_seed = field_validator("seed")(classmethod(lambda cls, v: _seed(v)))


class TuneSpec(Strict):
    """What ``ffsm tune`` searches (docs/tuning.md): per gain, the range of the factor on its auto value
    (log-scaled); gains not named keep the default range [0.25, 4]."""

    box: dict[str, list[float]] = Field(default_factory=dict)
    """per gain, [low, high] of the factor on its auto value, 0 < low < high (e.g. { K = [0.5, 2.0] })."""

    @model_validator(mode="after")
    def _ranges(self):
        for name, rng in self.box.items():
            if len(rng) != 2:
                raise ValueError(f"box.{name} = {rng!r}: expected [low, high] (factors on the auto gain)")
            lo, hi = rng
            if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 < lo < hi):
                raise ValueError(f"box.{name} = [{lo!r}, {hi!r}]: expected 0 < low < high (factors on the auto gain)")
        return self


class Scenario(Strict):
    meta: Meta = Field(default_factory=Meta)
    """what the case is called."""
    seed: int = 0
    """the run's seed (sensor noise, [plant.random]): an integer in [0, 2**63 − 1]."""
    model: ModelSpec
    """the nominal model: what the controllers know."""
    plant: PlantSpec = Field(default_factory=PlantSpec)
    """the true plant: the nominal model perturbed (THEORY §12)."""
    initial: InitialSpec
    """the initial state."""
    disturbance: DisturbanceSpec = Field(default_factory=DisturbanceSpec)
    """disturbances."""
    sensors: SensorSpec = Field(default_factory=SensorSpec)
    """measurement noise and quantization."""
    trajectory: Annotated[CircleSpec | PointToPointSpec, Field(discriminator="kind")]
    """the desired tool trajectory (kind = circle or point_to_point)."""
    task: TaskSpec = Field(default_factory=TaskSpec)
    """which error components are controlled."""
    funnel: FunnelSpec
    """the prescribed-performance funnel."""
    controllers: dict[ControllerKind, ControllerSpec]
    """one table per controller to run, [controllers.NAME]."""
    timing: TimingSpec = Field(default_factory=TimingSpec)
    """horizon, control period, substeps."""
    output: OutputSpec = Field(default_factory=OutputSpec)
    """what is written."""
    sweep: SweepSpec | None = None
    """what ffsm sweep draws per sample (docs/sweep.md)."""
    capture: CaptureSpec | None = None
    """a target grasped mid-run (THEORY §12a, docs/capture.md)."""
    tune: TuneSpec | None = None
    """what ffsm tune searches (docs/tuning.md)."""
    base: SatelliteSpec | None = None
    """the satellite's own actuators: reaction wheels, thrusters and the base's mode (THEORY §12c, §12d)."""

    _check_seed = field_validator("seed")(classmethod(lambda cls, v: _seed(v)))

    @field_validator("controllers")
    @classmethod
    def _some(cls, v):
        if not v:
            raise ValueError("at least one controller table, e.g. [controllers.PPASTDO]")
        return v

    @model_validator(mode="after")
    def _products_in_range(self):
        """A factor on a value makes a value, which stays in that value's range: a capture's estimate, and the
        targets a [sweep] draws (a target_mass factor of 1e30 on a 1.5 kg target is a 1.5e30 kg target)."""
        _wheel_products(self)
        cap, sw = self.capture, self.sweep
        if cap is None:
            return self
        inertia = max(abs(x) for x in _flat(cap.inertia))
        tumble = max(abs(x) for x in (cap.twist or cap.relative_twist or [0.0] * 6)[3:])
        twist_key = "capture.twist" if cap.twist is not None else "capture.relative_twist"
        est = cap.estimate
        checks = [] if est is None else [
            ("capture.estimate.mass", est.mass, cap.mass * est.mass, MASS, f"capture.mass = {cap.mass:g} kg"),
            ("capture.estimate.inertia", est.inertia, inertia * est.inertia, INERTIA,
             f"capture.inertia up to {inertia:g} kg m²")]
        if sw is not None:
            for key, base, bound, given, scale in (
                    ("target_mass", cap.mass, MASS, f"capture.mass = {cap.mass:g} kg", True),
                    ("target_inertia", inertia, INERTIA, f"capture.inertia up to {inertia:g} kg m²", True),
                    ("tumble_rate", tumble, TWIST, f"{twist_key} up to {tumble:g} rad/s", True),
                    ("grasp_offset", max(abs(x) for x in cap.grasp.xyz), LENGTH,
                     f"capture.grasp.xyz up to {max(abs(x) for x in cap.grasp.xyz):g} m", False)):
                dist = getattr(sw, key)
                if dist is None:
                    continue
                for end, x in zip(("low", "high"), dist.reach(), strict=True):
                    named = end if getattr(dist, end) is not None else "std"  # an unclipped normal's mean ± 3σ
                    checks.append((f"sweep.{key}.{named}", getattr(dist, named), base * x if scale else base + abs(x),
                                   bound, given))
        for key, x, made, bound, given in checks:
            if not bound.holds(made) and not (made == 0.0 and bound.lo is not None):
                raise SubfieldError(key, x, f"with {given} it makes {made:.4g}{' ' + bound.unit if bound.unit else ''}"
                                            f"; expected {bound.what} {bound.text}")
        return self


def _wheel_products(sc) -> None:
    """A [sweep]'s wheel factor on the declared wheels makes values that stay in their ranges (THEORY §12c)."""
    sw, b = sc.sweep, sc.base
    if sw is None:
        return
    for key, field_, bound in (("wheel_inertia", "inertia", WHEEL_INERTIA), ("wheel_speed_max", "speed_max",
                                                                            WHEEL_SPEED)):
        dist = getattr(sw, key)
        if dist is None:
            continue
        if b is None or b.wheels is None:
            raise SubfieldError(f"sweep.{key}", dist.model_dump(exclude_none=True),
                                "the scenario has no [base.wheels] to vary")
        declared = getattr(b.wheels, field_)
        if declared is None:
            raise SubfieldError(f"sweep.{key}", dist.model_dump(exclude_none=True),
                                f"base.wheels.{field_} is not declared (no limit to vary)")
        values = _flat(declared if isinstance(declared, list) else [declared])
        for end, x in zip(("low", "high"), dist.reach(), strict=True):
            named = end if getattr(dist, end) is not None else "std"
            for v in values:
                if not bound.holds(v * x):
                    raise SubfieldError(f"sweep.{key}.{named}", getattr(dist, named),
                                        f"with base.wheels.{field_} = {v:g} it makes {v * x:.4g} {bound.unit}; "
                                        f"expected {bound.what} {bound.text}")


def _flat(v) -> list[float]:
    return [y for x in v for y in (x if isinstance(x, list) else [x])]
