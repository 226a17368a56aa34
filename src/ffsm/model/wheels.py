"""Reaction wheels on the base and the base's attitude control (THEORY §12c).

:class:`ReactionWheels` declares the wheels (axes in the base frame, axial rotor inertias, limits, friction,
initial spin); :class:`BaseControl` the mode (free-floating, controlled-floating or free-flying, THEORY §12d) and the
base controller's gains and rate. :func:`plant_with_wheels` builds the plant's tree with each wheel a massless body
on its own revolute joint at the base, the base's inertia reduced by the rotors' axial inertia (the declared
base is the satellite with its wheels locked); the wheels' coordinates come after Θ.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..errors import ModelError
from .model import Body, Model

MODES = ("free-floating", "controlled-floating", "free-flying")


def _per_wheel(where: str, key: str, value, nw: int, *, lo: float, open_lo: bool, inf_ok: bool) -> np.ndarray:
    """One number (every wheel) or a list of one per wheel, each > lo (≥ lo if not open_lo); one line naming the
    field otherwise."""
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ModelError(f"{where}.{key} = {value!r}: expected a number or a list of {nw} numbers") from None
    if a.ndim == 0:
        a = np.full(nw, float(a))
    if a.shape != (nw,):
        raise ModelError(f"{where}.{key} = {value!r}: expected one number or a list of {nw} (one per wheel)")
    for i, x in enumerate(a):
        ok = (x > lo if open_lo else x >= lo) and (math.isfinite(x) or (inf_ok and x == math.inf))
        if not ok:
            rel = ">" if open_lo else "≥"
            raise ModelError(f"{where}.{key} = {value!r}: wheel {i + 1} has {x:g}, expected a number {rel} {lo:g}"
                             + (" (inf: none)" if inf_ok else ""))
    return a


@dataclass
class ReactionWheels:
    """N reaction wheels on the base (THEORY §12c).

    ``axes`` (N × 3): each wheel's spin axis in the base frame (normalised); ``inertia``: each rotor's axial
    inertia J_i, kg·m² (one number for all, or a list); ``torque_max`` (N·m) and ``speed_max`` (rad/s, the spin
    relative to the base) their limits, inf for none; ``friction``: viscous, N·m·s/rad; ``speed0``: the
    initial spin rates, rad/s. The declared base (the model's body 0) holds the rotors, locked.
    """

    axes: object
    inertia: object
    torque_max: object = math.inf
    speed_max: object = math.inf
    friction: object = 0.0
    speed0: object = 0.0
    where: str = field(default="base.wheels", compare=False)

    def __post_init__(self) -> None:
        w = self.where
        try:
            ax = np.asarray(self.axes, dtype=float)
        except (TypeError, ValueError):
            raise ModelError(f"{w}.axes = {self.axes!r}: expected a list of 3-vectors (one per wheel)") from None
        if ax.ndim == 1 and ax.shape == (3,):
            ax = ax.reshape(1, 3)
        if ax.ndim != 2 or ax.shape[1] != 3 or ax.shape[0] < 1:
            raise ModelError(f"{w}.axes = {self.axes!r}: expected a list of 3-vectors (one per wheel)")
        for i, a in enumerate(ax):
            nrm = float(np.linalg.norm(a)) if np.all(np.isfinite(a)) else math.nan
            if not nrm > 1e-12:
                raise ModelError(f"{w}.axes: wheel {i + 1}'s axis {a.tolist()} is not a finite nonzero 3-vector")
            ax[i] = a / nrm
        self.axes = ax
        nw = ax.shape[0]
        self.inertia = _per_wheel(w, "inertia", self.inertia, nw, lo=0.0, open_lo=True, inf_ok=False)
        self.torque_max = _per_wheel(w, "torque_max", self.torque_max, nw, lo=0.0, open_lo=True, inf_ok=True)
        self.speed_max = _per_wheel(w, "speed_max", self.speed_max, nw, lo=0.0, open_lo=True, inf_ok=True)
        self.friction = _per_wheel(w, "friction", self.friction, nw, lo=0.0, open_lo=False, inf_ok=False)
        self.speed0 = _per_wheel(w, "speed0", self.speed0, nw, lo=-math.inf, open_lo=True, inf_ok=False)

    @property
    def n(self) -> int:
        return int(self.axes.shape[0])

    @property
    def A(self) -> np.ndarray:
        """[a_1 … a_N], 3 × N."""
        return self.axes.T.copy()

    def as_dict(self) -> dict:
        return {"axes": self.axes.tolist(), "inertia": self.inertia.tolist(),
                "torque_max": [x if math.isfinite(x) else "inf" for x in self.torque_max.tolist()],
                "speed_max": [x if math.isfinite(x) else "inf" for x in self.speed_max.tolist()],
                "friction": self.friction.tolist(), "speed0": self.speed0.tolist()}


def _gain(where: str, key: str, x, why: str, unit: str) -> float:
    if isinstance(x, bool) or not isinstance(x, (int, float, np.integer, np.floating)) \
            or not (math.isfinite(x) and x > 0):
        raise ModelError(f"{where}.{key} = {x!r}: {why} needs a gain > 0 ({unit})")
    return float(x)


@dataclass
class BaseControl:
    """The base's mode (THEORY §12c, §12d): ``"free-floating"`` (the wheels free, τ_w = 0, the thrusters idle),
    ``"controlled-floating"`` (quaternion feedback τ_c = −2 k_p ε − k_d ω̂_b delivered by the wheels, holding the
    attitude ``attitude`` (x, y, z, w; None: the initial one), sampled at ``rate`` Hz (None: every sample)) or
    ``"free-flying"`` (that attitude hold, and the thrusters' force holding the base's origin at ``position``
    (None: the initial one) by a PD of gains ``kp_position`` (N/m), ``kd_position`` (N·s/m)). In either controlled
    mode the thrusters' torque unloads the wheels (momentum management; in controlled-floating their force stays
    zero), n = −``unload_gain`` h_w, from when a wheel reaches ``unload_at`` of its speed limit until every one is
    back to ``unload_to`` of it (None: unload_at/2); ``unload_at`` None: no momentum management."""

    mode: str = "free-floating"
    kp: float | None = None
    kd: float | None = None
    rate: float | None = None
    attitude: object = None
    kp_position: float | None = None
    kd_position: float | None = None
    position: object = None
    unload_at: float | None = None
    unload_to: float | None = None
    unload_gain: float | None = None
    where: str = field(default="base.control", compare=False)

    def __post_init__(self) -> None:
        w = self.where
        if self.mode not in MODES:
            raise ModelError(f"{w}.mode = {self.mode!r}: expected one of {', '.join(map(repr, MODES))}")
        if self.mode in ("controlled-floating", "free-flying"):
            for key in ("kp", "kd"):
                setattr(self, key, _gain(w, key, getattr(self, key), f"the {self.mode} mode",
                                         "N·m/rad" if key == "kp" else "N·m·s/rad"))
        if self.mode == "free-flying":
            self.kp_position = _gain(w, "kp_position", self.kp_position, "the free-flying mode", "N/m")
            self.kd_position = _gain(w, "kd_position", self.kd_position, "the free-flying mode", "N·s/m")
        else:
            for key in ("kp_position", "kd_position", "position"):
                if getattr(self, key) is not None:
                    raise ModelError(f"{w}.{key} = {getattr(self, key)!r}: used by mode = 'free-flying' only (mode "
                                     f"is {self.mode!r})")
        if not self.controlled:  # momentum management unloads wheels that hold the attitude (THEORY §12d)
            for key in ("unload_at", "unload_to", "unload_gain"):
                if getattr(self, key) is not None:
                    raise ModelError(f"{w}.{key} = {getattr(self, key)!r}: used by mode = 'controlled-floating' or "
                                     f"'free-flying' only, whose wheels hold the attitude (mode is {self.mode!r})")
        if self.position is not None:
            try:
                p = np.asarray(self.position, dtype=float).reshape(-1)
            except (TypeError, ValueError):
                p = np.full(1, np.nan)
            if p.shape != (3,) or not np.all(np.isfinite(p)):
                raise ModelError(f"{w}.position = {self.position!r}: expected a finite 3-vector [x, y, z] (m, "
                                 "inertial)")
            self.position = p
        if self.unload_at is not None:
            u = self.unload_at
            if isinstance(u, bool) or not isinstance(u, (int, float, np.integer, np.floating)) \
                    or not (math.isfinite(u) and 0 < u <= 1):
                raise ModelError(f"{w}.unload_at = {u!r}: expected a fraction of the wheels' speed limit in (0, 1]")
            self.unload_at = float(u)
            self.unload_gain = _gain(w, "unload_gain", self.unload_gain, "momentum management (unload_at)", "1/s")
            to = self.unload_at / 2 if self.unload_to is None else self.unload_to
            if isinstance(to, bool) or not isinstance(to, (int, float, np.integer, np.floating)) \
                    or not (math.isfinite(to) and 0 <= to < self.unload_at):
                raise ModelError(f"{w}.unload_to = {to!r}: expected a fraction in [0, unload_at = {self.unload_at:g})")
            self.unload_to = float(to)
        else:
            for key in ("unload_to", "unload_gain"):
                if getattr(self, key) is not None:
                    raise ModelError(f"{w}.{key} = {getattr(self, key)!r}: used with unload_at only (the fraction of "
                                     "the wheels' speed limit that starts the unloading)")
        if self.rate is not None:
            r = self.rate
            if isinstance(r, bool) or not isinstance(r, (int, float, np.integer, np.floating)) \
                    or not (math.isfinite(r) and r > 0):
                raise ModelError(f"{w}.rate = {r!r}: expected a rate > 0 Hz (absent: every sample)")
            self.rate = float(r)
        if self.attitude is not None:
            try:
                qd = np.asarray(self.attitude, dtype=float).reshape(-1)
            except (TypeError, ValueError):
                qd = np.full(1, np.nan)
            if qd.shape != (4,) or not np.all(np.isfinite(qd)) or not np.linalg.norm(qd) > 1e-12:
                raise ModelError(f"{w}.attitude = {self.attitude!r}: expected a quaternion [x, y, z, w], nonzero")
            self.attitude = qd / np.linalg.norm(qd)

    @property
    def controlled(self) -> bool:
        """The wheels hold the attitude (controlled-floating and free-flying)."""
        return self.mode in ("controlled-floating", "free-flying")

    @property
    def flying(self) -> bool:
        """The thrusters hold the position (free-flying, THEORY §12d)."""
        return self.mode == "free-flying"

    @property
    def unloads(self) -> bool:
        """The thrusters' torque unloads the wheels (momentum management, THEORY §12d: either controlled mode)."""
        return self.controlled and self.unload_at is not None

    @property
    def fires(self) -> bool:
        """The thrusters fire: free-flying (force and torque), or controlled-floating with momentum management (the
        torque alone, THEORY §12d)."""
        return self.flying or self.unloads

    def every(self, Ts: float) -> int:
        """N_c: the controller's period in samples of T_s; a rate that is not a whole number of samples is
        refused, naming the two nearest allowed rates."""
        if self.rate is None:
            return 1
        x = 1.0 / (self.rate * Ts)
        k = round(x)
        if k < 1 or abs(x - k) > 1e-9 * max(1.0, x):
            lo, hi = max(1, math.floor(x)), max(1, math.ceil(x))
            near = sorted({1.0 / (lo * Ts), 1.0 / (hi * Ts)}, reverse=True)
            raise ModelError(f"{self.where}.rate = {self.rate:g} Hz is not a whole number of samples of Ts = "
                             f"{Ts:g} s; expected e.g. {' or '.join(f'{r:g}' for r in near)} Hz")
        return int(k)

    def as_dict(self) -> dict:
        out = {"mode": self.mode}
        for key in ("kp", "kd", "rate", "kp_position", "kd_position", "unload_at", "unload_to", "unload_gain"):
            if getattr(self, key) is not None:
                out[key] = getattr(self, key)
        for key in ("attitude", "position"):
            if getattr(self, key) is not None:
                out[key] = np.asarray(getattr(self, key)).tolist()
        return out


def check_unloading(control: BaseControl | None, wheels: ReactionWheels | None) -> None:
    """Momentum management (THEORY §12d) starts at a fraction of the wheels' speed limits: refused, one line, when no
    wheel has one."""
    if control is None or control.unload_at is None or wheels is None:
        return
    if not np.isfinite(wheels.speed_max).any():
        raise ModelError(f"{control.where}.unload_at = {control.unload_at:g}: momentum management starts at a fraction "
                         f"of the wheels' speed limit, and no wheel has one ({wheels.where}.speed_max)")


def describe_base(wheels: ReactionWheels, control: BaseControl | None, Ts: float) -> str:
    """One line of what ``ffsm check`` understood of [base.wheels] and [base.control] (THEORY §12c)."""
    def show(v, unit):
        return "[" + ", ".join("none" if math.isinf(x) else f"{x:.4g}" for x in v) + f"] {unit}"

    mode = "free-floating" if control is None else control.mode
    ctl = ""
    if control is not None and control.controlled:
        ctl = f" (k_p {control.kp:g} N m/rad, k_d {control.kd:g} N m s/rad, every {control.every(Ts)} sample(s))"
    if control is not None and control.flying:
        ctl += f"; position by the thrusters (k_P {control.kp_position:g} N/m, k_D {control.kd_position:g} N s/m)"
    if control is not None and control.fires:
        ctl += (", no momentum management" if control.unload_at is None else
                f"{',' if control.flying else ';'} the thrusters' torque unloading from {control.unload_at:g} to "
                f"{control.unload_to:g} of the wheels' speed limit, k_u {control.unload_gain:g} 1/s")
    return (f"base: {mode}{ctl}; {wheels.n} reaction wheel(s): axes {np.round(wheels.axes, 4).tolist()}, J "
            f"{show(wheels.inertia, 'kg m²')}, torque_max {show(wheels.torque_max, 'N m')}, speed_max "
            f"{show(wheels.speed_max, 'rad/s')}")


def wheel_joint_names(model: Model, wheels: ReactionWheels) -> list[str]:
    """The wheels' joint (and body) names, wheel_1 … wheel_N, refused if the model uses one already."""
    names = [f"wheel_{i + 1}" for i in range(wheels.n)]
    used = set(model.body_names) | set(model.joint_names) | set(model.frame_names)
    for nm in names:
        if nm in used:
            raise ModelError(f"{wheels.where}: the model already has a body, joint or frame named {nm!r}, the name "
                             "of a wheel's joint; rename it")
    return names


def plant_with_wheels(model: Model, wheels: ReactionWheels) -> Model:
    """The plant's tree with the wheels (THEORY §12c): the base's inertia less Σ J_i a_i a_iᵀ, and per wheel a
    massless body of inertia J_i a_i a_iᵀ on a revolute joint of axis a_i at the base's origin, after every
    body of ``model`` (so its coordinates follow Θ and the arm's bodies keep their indices). Refused, one line:
    rotors whose axial inertia the base cannot hold, and a model with mimic joints (not yet)."""
    if model.coords.mimic:
        raise ModelError(f"{wheels.where}: reaction wheels on a model with mimic joints are not supported yet")
    names = wheel_joint_names(model, wheels)
    out = model.copy()
    b0 = out.bodies[0]
    Iw = sum(J * np.outer(a, a) for J, a in zip(wheels.inertia, wheels.axes, strict=True))
    I0 = np.asarray(b0.inertia, float) - Iw
    ev = np.linalg.eigvalsh(0.5 * (I0 + I0.T))
    if not ev[0] > 1e-9 * max(np.abs(np.asarray(b0.inertia, float)).max(), 1e-300):
        raise ModelError(f"{wheels.where}.inertia = {wheels.inertia.tolist()}: the rotors' axial inertia "
                         f"Σ J a aᵀ leaves the base {b0.name!r} (inertia principal moments "
                         f"{np.linalg.eigvalsh(np.asarray(b0.inertia, float)).round(9).tolist()} kg m², wheels "
                         "locked) with principal moments "
                         f"{ev.round(9).tolist()}; expected rotors lighter than the base that holds them")
    b0.inertia = I0
    for nm, J, a in zip(names, wheels.inertia, wheels.axes, strict=True):
        out.bodies.append(Body(nm, 0, "revolute", nm, np.eye(4), a.copy(), 0.0, np.zeros(3), J * np.outer(a, a)))
    return Model(out.bodies, out.frames, out.gravity, f"{model.name}+wheels", out.default_tool, list(model.notes),
                 warn=False)


__all__ = ["ReactionWheels", "BaseControl", "plant_with_wheels", "check_unloading", "wheel_joint_names",
           "describe_base", "MODES"]
