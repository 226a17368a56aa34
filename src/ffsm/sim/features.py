"""What a real arm adds to the true plant (THEORY §12b): flexible joints, friction, latency, actuators.

Plain dataclasses (``ffsm.FlexibleJoints``, ``ffsm.Friction``, ``ffsm.Latency``, ``ffsm.Actuators``,
grouped in ``ffsm.PlantFeatures``) given to ``ffsm.simulate(..., features=...)``; a scenario's
``[plant.joints]``, ``[plant.friction]``, ``[plant.latency]`` and ``[plant.actuators]`` build the same.
The controller's model stays rigid and delay-free: only the true plant gets these.

Each value is checked where it enters, one line naming the field, the value and the range expected
(:data:`RANGES`); a value given per joint is one number (every joint concerned), a list over the
joints or a table {joint name: value}. :func:`feature_group` turns them into the compiled loop's
``feat`` group (:mod:`ffsm.sim.plant_kernels`); :func:`substeps_needed` is the step-size rule.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field

import numpy as np

from ..errors import ControlError
from ..model.model import Model

#: (lo, hi, lo_open, unit) of each field (THEORY §12b): far beyond any arm's drive, well inside what the
#: integration handles
RANGES = {
    "joints.stiffness": (0.0, 1e9, True, "N·m/rad"),
    "joints.damping": (0.0, 1e6, False, "N·m·s/rad"),
    "joints.rotor_inertia": (0.0, 10.0, True, "kg·m²"),
    "joints.gear_ratio": (1.0, 1e4, False, ""),
    "friction.coulomb": (0.0, 1e4, False, "N·m"),
    "friction.static": (0.0, 1e4, False, "N·m"),
    "friction.stribeck_velocity": (0.0, 1e3, True, "rad/s"),
    "friction.viscous": (0.0, 1e5, False, "N·m·s/rad"),
    "friction.smoothing": (0.0, 10.0, True, "rad/s"),
    "latency.encoders": (0.0, 10.0, False, "s"),
    "latency.base": (0.0, 10.0, False, "s"),
    "latency.tool": (0.0, 10.0, False, "s"),
    "latency.compute": (0.0, 10.0, False, "s"),
    "actuators.bandwidth": (0.0, 1e5, True, "Hz"),
    "actuators.rate_limit": (0.0, 1e9, True, "N·m/s"),
    "actuators.tau_max": (0.0, 1e6, True, "N·m"),
}

#: RK4 resolves an oscillation of ω with h ω ≤ this (amplitude error per step (hω)⁶/144 ≈ 2e-6, phase
#: (hω)⁵/120 ≈ 8e-6), and a friction slope λ = ∂τ_f/∂w / J with h λ ≤ FRICTION_STEP (well inside RK4's
#: real stability interval, 2.78)
OSCILLATION_STEP = 0.25
FRICTION_STEP = 0.5
#: substeps per sample a feature may ask for at most before the run is refused
SUBSTEP_CAP = 200


def _range_text(key: str) -> str:
    lo, hi, lo_open, unit = RANGES[key]
    return f"{'(' if lo_open else '['}{lo:g}, {hi:g}]" + (f" {unit}" if unit else "")


def _number(where: str, key: str, x) -> float:
    lo, hi, lo_open, _ = RANGES[key]
    if isinstance(x, (bool, np.bool_)) or not isinstance(x, (int, float, np.integer, np.floating)) \
            or not math.isfinite(x) or not ((x > lo if lo_open else x >= lo) and x <= hi):
        raise ControlError(f"{where}.{key} = {x!r}: expected a number in {_range_text(key)}")
    return float(x)


def _resolve(where: str, key: str, value, default: float, names: list[str]) -> np.ndarray:
    """``value`` over the joints ``names``: one number, a list of len(names) or a table {name: value} (a joint
    the table does not name keeps ``default``)."""
    if isinstance(value, Mapping):
        unknown = [k for k in value if k not in names]
        if unknown:
            raise ControlError(f"{where}.{key}: unknown joint {unknown[0]!r}; expected one of {names}")
        return np.array([_number(where, key, value.get(nm, default)) for nm in names])
    if isinstance(value, (list, tuple, np.ndarray)):
        if len(value) != len(names):
            raise ControlError(f"{where}.{key}: {len(value)} values, expected {len(names)} (one per joint: "
                               f"{names}) or one number")
        return np.array([_number(where, key, x) for x in value])
    return np.full(len(names), _number(where, key, value))


PerJoint = float | Sequence[float] | Mapping[str, float]
#: where the encoders read (THEORY §12b): the link (Θ, Θ̇), the motor (θ, θ̇), or both (Θ, Θ̇ and the motor rate θ̇)
ENCODERS = ("link", "motor", "both")


@dataclass
class FlexibleJoints:
    """Spong's reduced flexible-joint model (THEORY §12b): per flexible joint a torsional spring-damper
    (``stiffness`` K, N·m/rad; ``damping`` D, N·m·s/rad) between the link and a rotor of inertia
    ``rotor_inertia`` J (kg·m², at the motor) behind a gear of ratio ``gear_ratio`` N (B = N² J at the
    link side). ``encoders``: "link", "motor" (θ = θ_m/N and its rate) or "both" (Θ, Θ̇ from the link, and the motor
    rate θ̇ beside them, for a controller's composite term, THEORY §10d); ``flexible``: the joints
    concerned (names; None: every joint). Defaults: a mid-size harmonic drive (docs/THEORY.md §12b)."""

    stiffness: PerJoint = 2.0e4
    damping: PerJoint = 5.0
    rotor_inertia: PerJoint = 1.0e-4
    gear_ratio: PerJoint = 100.0
    encoders: str = "link"
    flexible: Sequence[str] | None = None


@dataclass
class Friction:
    """τ_f(w) = (F_c + (F_s − F_c) exp(−(w/v_s)²)) tanh(w/ε) + F_v w at the link side (after the gear), on the
    motor of a flexible joint, on the joint itself when it is rigid (THEORY §12b)."""

    coulomb: PerJoint = 0.5
    static: PerJoint = 0.8
    stribeck_velocity: PerJoint = 0.01
    viscous: PerJoint = 0.1
    smoothing: PerJoint = 1e-3

    def creep_velocity(self, tau: float, joint: int = 0, names: list[str] | None = None) -> float:
        """The stated creep bound (THEORY §12b): under a constant |τ| below breakaway a joint at rest speeds up
        to the smallest w ≥ 0 with τ_f(w) = |τ| and no further; ≈ ε atanh(|τ|/F_s) while that is ≪ v_s."""
        names = names or ["j"]
        row = friction_rows(self, names)[joint]
        t = abs(float(tau))
        if t >= row[1]:
            return math.inf
        lo, hi = 0.0, row[4]
        while _tau_f(row, hi) < t:
            lo, hi = hi, 2.0 * hi
            if hi > 1e6:
                return math.inf
        for _ in range(200):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if _tau_f(row, mid) < t else (lo, mid)
        return hi


def _tau_f(f, w):
    x = w / f[2]
    return (f[0] + (f[1] - f[0]) * math.exp(-x * x)) * math.tanh(w / f[4]) + f[3] * w


@dataclass
class Latency:
    """Delays, s, each a whole number of samples T_s (THEORY §12b): the encoders' (Θ, Θ̇), the base's
    (pose and twist), the tool pose's, and the computation's (τ_k applied from sample k + d_c)."""

    encoders: float = 0.0
    base: float = 0.0
    tool: float = 0.0
    compute: float = 0.0

    def samples(self, Ts: float, where: str = "features", ts_name: str = "Ts") -> np.ndarray:
        """[d_enc, d_base, d_tool, d_compute] in samples, or one line naming a delay that is not a whole
        number of samples, with the nearest allowed values."""
        out = []
        for key in ("encoders", "base", "tool", "compute"):
            x = _number(where, f"latency.{key}", getattr(self, key))
            d = x / Ts
            k = round(d)
            if abs(d - k) > 1e-9 * max(1.0, d):
                lo, hi = math.floor(d), math.ceil(d)
                raise ControlError(f"{where}.latency.{key} = {x:g} s is {d:.6g} samples of {ts_name} = {Ts:g} s: "
                                   f"expected a whole number of samples ({lo * Ts:g} s or {hi * Ts:g} s)")
            out.append(int(k))
        return np.array(out, dtype=np.int64)

    def loop_samples(self, Ts: float, where: str = "features") -> int:
        """The loop's delay as PP-ASTDO's prediction takes it (THEORY §10d): the longest sensor delay plus the
        computation's, in samples."""
        d = self.samples(Ts, where)
        return int(max(d[:3]) + d[3])


@dataclass
class Actuators:
    """First-order lag τ̇_a = ω_b (τ_cmd − τ_a), ω_b = 2π ``bandwidth`` (Hz; None: no lag), a torque-rate
    limit |τ̇_a| ≤ ``rate_limit`` (N·m/s; None: none) and a saturation |τ_a| ≤ ``tau_max`` after them, beside
    the controller's own (THEORY §12b). ``tau_max``: "urdf" (the robot description's effort limits,
    ``plant.effort_limits``: none at a joint that states none), one number (N·m, every joint), a list over
    the joints, a table {joint name: value} (the joints it does not name keep the description's), or None /
    "none": no saturation. A scenario's default is "urdf"; this class's is None."""

    bandwidth: float | None = None
    rate_limit: float | None = None
    tau_max: str | float | Sequence[float] | Mapping[str, float] | None = None


@dataclass
class PlantFeatures:
    """The true plant's features (THEORY §12b); each None when absent."""

    joints: FlexibleJoints | None = None
    friction: Friction | None = None
    latency: Latency | None = None
    actuators: Actuators | None = None
    where: str = field(default="features", repr=False, compare=False)

    def declared_for(self, plant: Model) -> bool:
        """Whether any feature would change ``plant`` (a latency of zero samples everywhere does not, nor a
        saturation at the description's effort limits on an arm that states none)."""
        lat = self.latency
        zero_lat = lat is None or all(getattr(lat, k) == 0 for k in ("encoders", "base", "tool", "compute"))
        act = self.actuators
        no_act = act is None or (act.bandwidth is None and act.rate_limit is None
                                 and not np.isfinite(saturation_limits(act, plant, self.where)).any())
        return self.joints is not None or self.friction is not None or not zero_lat or not no_act

    @property
    def actuators_only(self) -> bool:
        """No flexible joint, friction or latency (of more than zero samples): what a capture allows (THEORY §12a)."""
        lat = self.latency
        zero_lat = lat is None or all(getattr(lat, k) == 0 for k in ("encoders", "base", "tool", "compute"))
        return self.joints is None and self.friction is None and zero_lat

    def as_dict(self) -> dict:
        """The features as plain data (stored in a result's attributes)."""
        return {k: asdict(v) for k in ("joints", "friction", "latency", "actuators")
                if (v := getattr(self, k)) is not None}


def flexible_indices(fj: FlexibleJoints, names: list[str], where: str = "features") -> list[int]:
    """The indices (in Θ's order) of the flexible joints, or one line naming an unknown one."""
    if fj.flexible is None:
        return list(range(len(names)))
    if isinstance(fj.flexible, str) or not isinstance(fj.flexible, (list, tuple)):
        raise ControlError(f"{where}.joints.flexible = {fj.flexible!r}: expected a list of joint names")
    out = []
    for nm in fj.flexible:
        if nm not in names:
            raise ControlError(f"{where}.joints.flexible: unknown joint {nm!r}; expected one of {names}")
        if names.index(nm) in out:
            raise ControlError(f"{where}.joints.flexible: joint {nm!r} named twice")
        out.append(names.index(nm))
    return out


_FLEX_DEFAULTS = {f.name: f.default for f in FlexibleJoints.__dataclass_fields__.values()}
_FRICTION_DEFAULTS = {f.name: f.default for f in Friction.__dataclass_fields__.values()}


def flexible_parameters(fj: FlexibleJoints, names: list[str], where: str = "features"):
    """(indices, K, D, B = N² J) of the flexible joints (refused in one line where a value is wrong)."""
    if fj.encoders not in ENCODERS:
        raise ControlError(f"{where}.joints.encoders = {fj.encoders!r}: expected one of "
                           f"{', '.join(map(repr, ENCODERS))}")
    idx = flexible_indices(fj, names, where)
    sub = [names[i] for i in idx]
    vals = {k: _resolve(where, f"joints.{k}", getattr(fj, k), _FLEX_DEFAULTS[k], sub)
            for k in ("stiffness", "damping", "rotor_inertia", "gear_ratio")}
    B = vals["gear_ratio"] ** 2 * vals["rotor_inertia"]  # THEORY §12b: the rotor at the link side
    return idx, vals["stiffness"], vals["damping"], B


def friction_rows(fr: Friction, names: list[str], where: str = "features") -> np.ndarray:
    """(n, 5) rows [F_c, F_s, v_s, F_v, ε] per joint, static ≥ coulomb checked."""
    cols = [_resolve(where, f"friction.{k}", getattr(fr, k), _FRICTION_DEFAULTS[k], names)
            for k in ("coulomb", "static", "stribeck_velocity", "viscous", "smoothing")]
    rows = np.stack(cols, axis=1)
    for j, nm in enumerate(names):
        if rows[j, 1] < rows[j, 0]:
            raise ControlError(f"{where}.friction.static = {rows[j, 1]:g} N·m at joint {nm!r}: expected ≥ coulomb "
                               f"= {rows[j, 0]:g} N·m (breakaway is at least the sliding friction)")
    return rows


def actuator_parameters(act: Actuators | None, where: str = "features") -> np.ndarray:
    """[ω_b, r]: 0 where absent."""
    if act is None:
        return np.zeros(2)
    wb = 0.0 if act.bandwidth is None else 2.0 * math.pi * _number(where, "actuators.bandwidth", act.bandwidth)
    r = 0.0 if act.rate_limit is None else _number(where, "actuators.rate_limit", act.rate_limit)
    return np.array([wb, r])


def saturation_limits(act: Actuators | None, plant: Model, where: str = "features") -> np.ndarray:
    """τ_max per joint of Θ (THEORY §12b), ``inf`` where the delivered torque is not clipped: from
    ``act.tau_max`` ("urdf": ``plant.effort_limits``; a number, a list or a table; None or "none": none), or
    one line naming the field, the value and what was expected."""
    names = plant.joint_names
    n = len(names)
    tm = None if act is None else act.tau_max
    if tm is None or (isinstance(tm, str) and tm == "none"):
        return np.full(n, math.inf)
    if isinstance(tm, str):
        if tm != "urdf":
            raise ControlError(f"{where}.actuators.tau_max = {tm!r}: expected \"urdf\" (the robot description's "
                               f"effort limits), \"none\", a torque in {_range_text('actuators.tau_max')}, a list "
                               f"of {n} (one per joint) or a table {{joint = torque}}")
        return plant.effort_limits.copy()
    if isinstance(tm, Mapping):  # the joints it names; the others keep the description's
        out = plant.effort_limits.copy()
        given = _resolve(where, "actuators.tau_max", tm, 1.0, names)
        named = [names.index(k) for k in tm]
        out[named] = given[named]
        return out
    return _resolve(where, "actuators.tau_max", tm, 1.0, names)


def saturation_text(act: Actuators | None, plant: Model, where: str = "features") -> str:
    """How a run's actuators saturate, as its attributes and summary line say it: "urdf [150, 150, …]",
    "[20, 20]" (given), or "none"."""
    lim = saturation_limits(act, plant, where)
    if not np.isfinite(lim).any():
        return "none"
    tm = act.tau_max
    src = "urdf " if isinstance(tm, str) else ("urdf+table " if isinstance(tm, Mapping) else "")
    return src + "[" + ", ".join("none" if math.isinf(x) else f"{x:.4g}" for x in lim) + "]"


def velocity_excess(rates: np.ndarray, limits: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Joint rates against their speed limits (``model.velocity_limits``, THEORY §12b): (per joint, max over the
    samples of |θ̇_j|/limit_j − 1, NaN where no limit is known (or no sample); per sample, whether some joint is
    above its limit). ``rates``: (samples, n)."""
    rates = np.asarray(rates, float).reshape(-1, len(limits))
    lim = np.asarray(limits, float)
    known = np.isfinite(lim)
    ratio = np.abs(rates[:, known]) / lim[known]
    per = np.full(lim.shape, np.nan)
    if rates.shape[0]:
        per[known] = ratio.max(axis=0) - 1.0
    return per, np.any(ratio > 1.0, axis=1) if known.any() else np.zeros(rates.shape[0], dtype=bool)


def feature_log_bytes(features: PlantFeatures, plant: Model) -> int:
    """Bytes the features add to one logged sample: the motor states (2 per flexible joint) and τ_a (n)."""
    nf = 0
    if isinstance(features, PlantFeatures) and features.joints is not None:
        nf = len(flexible_indices(features.joints, plant.joint_names, features.where))
    return 8 * (2 * nf + plant.n)


def ring_rows(features: PlantFeatures, Ts: float, samples: int | None = None) -> tuple[int, int]:
    """(rows of the measurements' ring, rows of the commands' ring) of a run of ``samples`` control samples
    (THEORY §12b): one more than the longest delay, but never more than the run's samples + 1. A delay of
    the run's length or more reads the first measurement (delivers no command) at every sample whatever its
    length, so the ring is sized by the run, not by the delay (10 s at T_s = 1e-7 s is 10⁸ samples)."""
    d = features.latency.samples(Ts, features.where) if features.latency is not None else np.zeros(4, np.int64)
    cap = None if samples is None else max(int(samples) - 1, 0)
    ds, dc = int(max(d[0], d[1], d[2])), int(d[3])
    if cap is not None:
        ds, dc = min(ds, cap), min(dc, cap)
    return ds + 1, dc + 1


def feature_ring_bytes(features: PlantFeatures, plant: Model, Ts: float, samples: int) -> int:
    """Bytes of a run's delay rings (:func:`ring_rows`): q, v and the tool pose per measurement, τ per command."""
    Ls, Lc = ring_rows(features, Ts, samples)
    return 8 * (Ls * (plant.nq + plant.nv + 16) + Lc * plant.n)


def check_features(features: PlantFeatures, plant: Model, Ts: float, ts_name: str = "Ts") -> None:
    """Refuse a wrong value in one line before anything runs (everything :func:`feature_group` reads)."""
    names = plant.joint_names
    w = features.where
    if features.joints is not None:
        flexible_parameters(features.joints, names, w)
    if features.friction is not None:
        friction_rows(features.friction, names, w)
    if features.latency is not None:
        features.latency.samples(Ts, w, ts_name)
    actuator_parameters(features.actuators, w)
    saturation_limits(features.actuators, plant, w)


def natural_frequencies(features: PlantFeatures, plant: Model, q0: np.ndarray) -> tuple[list[int], np.ndarray]:
    """(indices, ω) of the flexible joints: ω_j² = K_j (1/B_j + 1/M*_jj), M* the generalized inertia at q0 (§4),
    the two-inertia resonance of rotor and link with the rest of the arm held (THEORY §12b; exact for one
    joint whose M* does not depend on Θ)."""
    from ..algorithms import generalized_inertia

    idx, K, D, B = flexible_parameters(features.joints, plant.joint_names, features.where)
    Mjj = np.diag(generalized_inertia(plant, q0))
    return idx, np.sqrt(K * (1.0 / B + 1.0 / Mjj[np.array(idx, dtype=np.int64)]))


def substeps_needed(features: PlantFeatures, plant: Model, q0: np.ndarray, Ts: float) -> tuple[int, str]:
    """(substeps per sample the features need, why): a flexible joint's natural frequency
    ω² ≈ K (1/B + 1/M*_jj) (M* the generalized inertia at the start) asks h ω ≤ OSCILLATION_STEP, a
    friction slope λ = (F_s/ε + F_v)/J (J = B on a motor, M*_jj on a rigid joint) h λ ≤ FRICTION_STEP
    (THEORY §12b). (1, "") when nothing asks."""
    from ..algorithms import generalized_inertia

    names = plant.joint_names
    w = features.where
    Mjj = np.diag(generalized_inertia(plant, q0))
    need, why = 1, ""
    J = Mjj.copy()
    if features.joints is not None:
        idx, K, D, B = flexible_parameters(features.joints, names, w)
        oms = natural_frequencies(features, plant, q0)[1]
        for i, j in enumerate(idx):
            om = float(oms[i])
            k = math.ceil(Ts * om / OSCILLATION_STEP - 1e-9)
            if k > need:
                need = k
                why = (f"joint {names[j]!r}: K = {K[i]:g} N·m/rad, B = {B[i]:.3g} kg·m², M*_jj = {Mjj[j]:.3g} kg·m² "
                       f"give ω = {om:.4g} rad/s; RK4 needs h ≤ {OSCILLATION_STEP}/ω = {OSCILLATION_STEP / om:.3g} s")
            J[j] = B[i]
    if features.friction is not None:
        rows = friction_rows(features.friction, names, w)
        for j in range(len(names)):
            lam = (rows[j, 1] / rows[j, 4] + rows[j, 3]) / J[j]
            k = math.ceil(Ts * lam / FRICTION_STEP - 1e-9)
            if k > need:
                need = k
                why = (f"friction at joint {names[j]!r}: slope (F_s/ε + F_v)/J = {lam:.4g} 1/s (J = {J[j]:.3g} kg·m²); "
                       f"RK4 needs h ≤ {FRICTION_STEP}/λ = {FRICTION_STEP / lam:.3g} s")
    return need, why


def _sig3(x: float, up: bool) -> float:
    """``x`` to 3 significant digits, rounded up (``up``) or down: a printed bound that still holds."""
    e = math.floor(math.log10(x)) - 2
    q = x / 10.0 ** e
    q = math.ceil(q - 1e-9) if up else math.floor(q + 1e-9)
    return float(f"{q * 10.0 ** e:.3g}")


def substep_advice(features: PlantFeatures, plant: Model, q0: np.ndarray, Ts: float, cap: int = SUBSTEP_CAP,
                   names: dict[str, str] | None = None) -> str:
    """What brings the substeps :func:`substeps_needed` asks within ``cap``, with the numbers (THEORY §12b):
    T_s ≤ min(cap·OSCILLATION_STEP/ω, cap·FRICTION_STEP/λ) over every joint; each flexible joint over the cap
    its stiffness ≤ K (ω_max/ω)² (ω ∝ √K); the friction smoothing ε ≥ F_s / (cap·FRICTION_STEP·J/T_s − F_v)
    over every joint with friction (the joint's own J: B on a motor). Each bound rounded to 3 digits the way
    that keeps it true."""
    from ..algorithms import generalized_inertia

    nm = {"Ts": "Ts", **(names or {})}
    w = features.where
    jn = plant.joint_names
    Mjj = np.diag(generalized_inertia(plant, q0))
    J = Mjj.copy()
    ts_max, parts = math.inf, []
    if features.joints is not None:
        idx, K, _, B = flexible_parameters(features.joints, jn, w)
        oms = natural_frequencies(features, plant, q0)[1]
        om_max = cap * OSCILLATION_STEP / Ts
        soft = []
        for i, j in enumerate(idx):
            ts_max = min(ts_max, cap * OSCILLATION_STEP / float(oms[i]))
            if Ts * float(oms[i]) / OSCILLATION_STEP > cap + 1e-9:
                soft.append(f"{_sig3(float(K[i]) * (om_max / float(oms[i])) ** 2, up=False):g} at {jn[j]!r}")
            J[j] = B[i]
        if soft:
            parts.append(f"{w}.joints.stiffness ≤ " + ", ".join(soft) + " N·m/rad")
    if features.friction is not None:
        rows = friction_rows(features.friction, jn, w)
        eps, over = 0.0, False
        for j in range(len(jn)):
            lam = (rows[j, 1] / rows[j, 4] + rows[j, 3]) / J[j]
            ts_max = min(ts_max, cap * FRICTION_STEP / lam)
            over |= Ts * lam / FRICTION_STEP > cap + 1e-9
            room = cap * FRICTION_STEP * J[j] / Ts - rows[j, 3]  # what F_s/ε may be
            eps = max(eps, rows[j, 1] / room if room > 0 else math.inf)
        if over and 0 < eps <= RANGES["friction.smoothing"][1]:  # a smoothing the field accepts
            parts.append(f"{w}.friction.smoothing ≥ {_sig3(eps, up=True):g} rad/s")
    parts.append(f"{nm['Ts']} ≤ {_sig3(ts_max, up=False):g} s")
    return "; or ".join(parts)


def feature_substeps(features: PlantFeatures, plant: Model, q0: np.ndarray, Ts: float, substeps: int | None,
                     nsub: int, names: dict[str, str] | None = None) -> int:
    """The substeps a run with ``features`` takes: at least what they need (:func:`substeps_needed`), or one
    line with the numbers when they need more than SUBSTEP_CAP, or more than ``substeps`` (the caller's,
    None: its default ``nsub``) asked for. ``names``: how the message names substeps and Ts."""
    nm = {"substeps": "substeps", "Ts": "Ts", **(names or {})}
    need, why = substeps_needed(features, plant, q0, Ts)
    if need > SUBSTEP_CAP:
        raise ControlError(f"{features.where}: {why}, {need} substeps per {nm['Ts']} = {Ts:g} s, more than the "
                           f"{SUBSTEP_CAP} allowed; to stay within them: "
                           f"{substep_advice(features, plant, q0, Ts, names=names)}")
    if substeps is not None and need > nsub:
        raise ControlError(f"{nm['substeps']} = {substeps}: {features.where}: {why}, {need} substeps per "
                           f"{nm['Ts']} = {Ts:g} s: raise {nm['substeps']} to {need} or leave it to the default")
    return max(nsub, need)


def describe(features: PlantFeatures, plant: Model, q0: np.ndarray, Ts: float) -> str:
    """One line of what the features are for this plant (``ffsm check``): the flexible joints and their natural
    frequencies, friction, the delays in samples, the actuators, and the substeps per sample they ask."""
    names, parts = plant.joint_names, []
    if features.joints is not None:
        idx, K, D, B = flexible_parameters(features.joints, names, features.where)
        om = natural_frequencies(features, plant, q0)[1]
        parts.append(f"flexible joints {', '.join(names[j] for j in idx)} (ω = {', '.join(f'{w:.4g}' for w in om)} "
                     f"rad/s, B = {', '.join(f'{b:.3g}' for b in B)} kg·m², encoders on the "
                     f"{ {'both': 'link and the motor'}.get(features.joints.encoders, features.joints.encoders)})")
    if features.friction is not None:
        rows = friction_rows(features.friction, names, features.where)
        parts.append(f"friction (F_s up to {rows[:, 1].max():g} N·m, ε = {rows[:, 4].min():g} rad/s)")
    if features.latency is not None:
        d = features.latency.samples(Ts, features.where)
        parts.append(f"delays of {d[0]} (encoders), {d[1]} (base), {d[2]} (tool), {d[3]} (compute) samples")
    act = actuator_parameters(features.actuators, features.where)
    if act[0] > 0 or act[1] > 0:
        lag = f"a {act[0] / (2 * math.pi):g} Hz lag" if act[0] > 0 else "no lag"
        parts.append(f"actuators with {lag}" + (f", ≤ {act[1]:g} N·m/s" if act[1] > 0 else ""))
    sat = saturation_text(features.actuators, plant, features.where)
    if sat != "none":
        parts.append(f"the delivered torque saturated at tau_max: {sat} N·m")
    need, _ = substeps_needed(features, plant, q0, Ts)
    return f"plant features (THEORY §12b): {'; '.join(parts)}; they ask {need} substeps per sample"


def feature_group(features: PlantFeatures, plant: Model, Ts: float, q0: np.ndarray, v0: np.ndarray,
                  window_rows: int, samples: int | None = None) -> tuple:
    """The compiled loop's ``feat`` group (:mod:`ffsm.sim.plant_kernels`) for a run, its state at the start:
    θ = q (a free-floating arm has no static deflection: gravity, if any, accelerates every body alike),
    θ̇ = q̇, τ_a = 0, the rings full of nothing yet (the loop's first sample fills what the delays read
    before it), sized by the run's ``samples`` (:func:`ring_rows`)."""
    names = plant.joint_names
    n = plant.n
    w = features.where
    flex_of = -np.ones(n, dtype=np.int64)
    if features.joints is not None:
        idx, K, D, B = flexible_parameters(features.joints, names, w)
        motor = ENCODERS.index(features.joints.encoders)  # 0 link, 1 motor, 2 both
    else:
        idx, K, D, B, motor = [], np.zeros(0), np.zeros(0), np.zeros(0), 0
    for i, j in enumerate(idx):
        flex_of[j] = i
    nf = len(idx)
    if features.friction is not None:
        fric, has_f = friction_rows(features.friction, names, w), 1
    else:
        fric, has_f = np.ones((n, 5)), 0
    d = features.latency.samples(Ts, w) if features.latency is not None else np.zeros(4, dtype=np.int64)
    act = actuator_parameters(features.actuators, w)
    tsat = np.ascontiguousarray(saturation_limits(features.actuators, plant, w), float)
    iflags = np.array([motor, has_f, d[0], d[1], d[2], d[3]], dtype=np.int64)
    P = (flex_of, np.ascontiguousarray(K, float), np.ascontiguousarray(D, float), np.ascontiguousarray(B, float),
         np.ascontiguousarray(fric), iflags, act, tsat)
    x = np.concatenate([q0[7 + np.array(idx, dtype=np.int64)], v0[6 + np.array(idx, dtype=np.int64)]])
    Ls, Lc = ring_rows(features, Ts, samples)
    nq, nv = plant.nq, plant.nv
    W = (np.ascontiguousarray(x, float), np.zeros(2 * nf), np.zeros((4, 2 * nf)), np.zeros(n), np.zeros((3, n)),
         np.zeros(n), np.zeros(n), np.zeros((Lc, n)), np.zeros((Ls, nq)), np.zeros((Ls, nv)), np.zeros((Ls, 4, 4)),
         np.zeros(nq), np.zeros(nv), np.zeros((window_rows, 2 * nf)), np.zeros((window_rows, n)),
         np.zeros(n if motor == 2 else 0), np.zeros((Ls, n if motor == 2 else 0)))
    return P, W


__all__ = ["FlexibleJoints", "Friction", "Latency", "Actuators", "PlantFeatures", "feature_group", "check_features",
           "describe", "natural_frequencies", "feature_log_bytes", "feature_ring_bytes", "ring_rows",
           "saturation_limits", "saturation_text", "velocity_excess",
           "substeps_needed", "feature_substeps", "friction_rows", "flexible_parameters", "RANGES", "SUBSTEP_CAP"]
