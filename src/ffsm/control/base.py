"""The controller interface (THEORY §8–11): built from the nominal model, a task, a funnel and gains;
reset with the first measurement; stepped once per sample; reporting its internal signals.

A built-in controller is a numeric ``kind`` with packed gains and state, so that the
simulator runs it inside its compiled loop (:func:`ffsm.control.sample.control_sample`);
:meth:`Controller.step` calls the very same kernel from Python. This module is the
bottom of the controller layer: the statuses, signals and interface, importing no
controller; the controllers (``ppsmc``, ``ppastdo``, ``baselines``) import it, and the
compiled dispatch over them (``sample``) sits above them and hands itself to
:class:`Controller` when it is imported (:func:`use_compiled_sample`). A user controller only
needs ``reset(t, meas, desired)`` and ``step(t, meas, desired) -> tau`` (see
:class:`ffsm.control.base.UserController`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, NamedTuple

import numpy as np

from ..errors import ControlError
from ..model.model import Model
from .funnel import Funnel
from .task import Task


class Measurement(NamedTuple):
    """What the controller sees at a sample: q, ν (encoders, star tracker, gyro) and the tool pose."""

    q: np.ndarray
    v: np.ndarray
    g_tool: np.ndarray
    V_tool: np.ndarray | None = None  # measured tool twist; None: V̂_t = Ĵ_t ν (nominal)
    motor_rate: np.ndarray | None = None  # the motor-side rates θ̇ (n) beside Θ̇ (THEORY §10d); None: not read


class Desired(NamedTuple):
    """The desired tool motion at a sample: g_d, V_d, V̇_d (body frame)."""

    g: np.ndarray
    V: np.ndarray
    Vdot: np.ndarray


# layout of the signal vector a sample reports (each block has m entries)
SIGNALS = ("e", "edot", "epsilon", "s", "sdot_hat", "D_hat", "alpha", "margin")
STATUS_OK, STATUS_VIOLATION, STATUS_NONFINITE = 0, 1, 2


def funnel_sign_at_start(task: Task, funnel: Funnel, meas: Measurement, desired: Desired) -> np.ndarray:
    """The funnel's sides from the first measurement's e(0) (THEORY §7); refuses e(0) outside the funnel."""
    from .kernels import se3_error

    e6 = se3_error(np.asarray(meas.g_tool, float), np.zeros(6), *map(np.asarray, desired))[0]
    return funnel.check_initial(e6[task.index], task.names)


@dataclass(frozen=True)
class Gain:
    name: str
    default: float
    allow_zero: bool = False


class Controller:
    """A built-in task-space controller (subclasses set ``kind`` and ``gains``).

    Common options: ``lam`` (Λ of s = ε̇ + Λε, used by every controller for the
    logged s and by the funnel controllers for control), ``tau_max`` (actuator
    saturation |τ_k| ≤ τ_max, scalar or per joint; None = none), ``sigma_ratio``
    and ``damping`` (the damped pseudo-inverse switches on when σ_min(Ĝ) <
    sigma_ratio·σ_max(Ĝ), with λ_max = damping·σ_max), ``null_damping`` and ``null_stiffness``
    (k_n ≥ 0 in 1/s and k_p ≥ 0 in 1/s²: when n > m, τ += −M̂* P_N (k_n Θ̇ + k_p (Θ − Θ_0)) holds the
    self-motion that the task leaves free, about the first measurement's Θ_0, without touching the
    task (THEORY §6); 0 = off, the default). ``null_motion``: ``"hold"`` (that term, the default) or
    ``"reaction_null"``: the self-motion's velocity tracks the one that cancels the base rotation the joints
    make, τ += −M̂* P_N k_n (Θ̇ − v*) (reaction null space, THEORY §6; needs null_damping > 0, no mimic joints).
    "Near singular" is measured on the task's kinematic map, σ_min/σ_max < sigma_ratio (THEORY §6).
    """

    NULL_MOTIONS: ClassVar[tuple[str, ...]] = ("hold", "reaction_null")

    kind: ClassVar[int] = 0
    gains: ClassVar[tuple[Gain, ...]] = ()
    #: the compiled sample of every built-in controller (control_sample, set by control/sample.py)
    compiled_sample: ClassVar = None
    has_observer: ClassVar[bool] = False
    state_size_per_component: ClassVar[int] = 0

    def __init__(self, model: Model, task: Task, funnel: Funnel, *, lam=30.0, tau_max=None,
                 sigma_ratio: float = 1e-3, damping: float = 0.05, null_damping: float = 0.0,
                 null_stiffness: float = 0.0, null_motion: str = "hold", **gains):
        task.check_model(model)
        self.model, self.task = model, task
        self.funnel = funnel.for_task(task.m)
        m = task.m
        unknown = set(gains) - {g.name for g in self.gains}
        if unknown:
            raise ControlError(f"{type(self).__name__}: unknown gain(s) {sorted(unknown)}; expected "
                               f"{', '.join(['lam'] + [g.name for g in self.gains])}")
        self.lam = self._gain("lam", lam, m, False)
        blocks, self.gain_values = [], {"lam": self.lam}
        for g in self.gains:
            val = self._gain(g.name, gains.get(g.name, g.default), m, g.allow_zero)
            self.gain_values[g.name] = val
            blocks.append(val)
        self.params = np.concatenate(blocks) if blocks else np.zeros(0)
        if tau_max is None:
            self.tau_max = np.zeros(model.n)
        else:
            self.tau_max = self._gain("tau_max", tau_max, model.n, False)
        if not (0 < sigma_ratio < 1) or not (0 < damping):
            raise ControlError(f"{type(self).__name__}: sigma_ratio {sigma_ratio} must be in (0, 1) "
                               f"and damping {damping} > 0")
        for key, val in (("null_damping", null_damping), ("null_stiffness", null_stiffness)):
            if not (np.isfinite(val) and val >= 0):
                raise ControlError(f"{type(self).__name__}: {key} {val} must be finite and ≥ 0")
        if null_motion not in self.NULL_MOTIONS:
            raise ControlError(f"{type(self).__name__}: null_motion {null_motion!r}, expected one of "
                               f"{', '.join(self.NULL_MOTIONS)}")
        rns = null_motion == "reaction_null"
        if rns and model.n <= task.m:
            raise ControlError(f"{type(self).__name__}: null_motion 'reaction_null' spends the self-motion the task "
                               f"leaves free on the base, and the task takes every joint (n = {model.n} joints, "
                               f"m = {task.m} components): none is left; expected an arm with n > m (n − m ≥ 3 "
                               "holds all three attitude axes), or a task of fewer components")
        if rns and not null_damping > 0:
            raise ControlError(f"{type(self).__name__}: null_motion 'reaction_null' steers the self-motion's "
                               "velocity with null_damping, which is 0; expected null_damping > 0")
        if rns and model.arrays.mimic is not None:
            raise ControlError(f"{type(self).__name__}: null_motion 'reaction_null' on a model with mimic joints "
                               "is not supported (its base coupling is taken from the unreduced inertia)")
        self.null_motion = null_motion
        # [σ ratio, damping, k_n, k_p, Θ_0 (n, set at reset), reaction null space (1: on), the joints' velocity
        # limits the reaction null space's velocity keeps within (n; 0: none stated)]
        vmax = np.asarray(model.velocity_limits, float)
        self.common = np.concatenate([[sigma_ratio, damping, float(null_damping), float(null_stiffness)],
                                      np.zeros(model.n), [1.0 if rns else 0.0],
                                      np.where(np.isfinite(vmax), vmax, 0.0)])
        self.body, self.offset = model.frame(task.frame)
        self.state = np.zeros(1 + self.state_size_per_component * m)
        self.sign = np.ones(m)
        self.t0 = 0.0  # the funnel's time origin: the last reset (a capture may restart it, THEORY §12a)
        self.signals: dict[str, np.ndarray] = {}

    def _gain(self, name, value, size, allow_zero) -> np.ndarray:
        a = np.atleast_1d(np.asarray(value, dtype=float))
        if a.size not in (1, size):
            raise ControlError(f"{type(self).__name__}: gain {name} has {a.size} values, expected 1 or {size}")
        if not np.all(np.isfinite(a)) or np.any(a < 0) or (not allow_zero and np.any(a == 0)):
            raise ControlError(f"{type(self).__name__}: gain {name} = {a.tolist()}, expected "
                               f"{'≥ 0' if allow_zero else '> 0'} and finite")
        return np.broadcast_to(a, (size,)).copy()

    @property
    def name(self) -> str:
        return type(self).__name__

    # ------------------------------------------------------------------ life cycle
    def reset(self, t: float, meas: Measurement, desired: Desired) -> None:
        """Start from the first measurement: fix the funnel's sides from e(0) and clear the state.

        Refuses an initial error outside the funnel (THEORY §7).
        """
        self.sign = funnel_sign_at_start(self.task, self.funnel, meas, desired)
        self.t0 = float(t)
        self.state[:] = 0.0
        self.common[4:4 + self.model.n] = np.asarray(meas.q, float)[7:]

    def step(self, t: float, meas: Measurement, desired: Desired, Ts: float = 1e-3) -> np.ndarray:
        """τ for this sample; ``self.signals`` gets e, ė, ε, s, F̂ + Ĝτ, D̂, α, margin."""
        control_sample = Controller.compiled_sample
        a = self.model.arrays
        if meas.motor_rate is not None and np.shape(meas.motor_rate) != (self.model.n,):
            raise ControlError(f"{self.name}: Measurement.motor_rate of shape {np.shape(meas.motor_rate)}, expected "
                               f"({self.model.n},): one motor-side rate per joint, or None")
        tau = np.zeros(self.model.n)
        sig = np.zeros((len(SIGNALS), self.task.m))
        status, singular = control_sample(
            self.kind, self.params, self.common, self.tau_max, self.state,
            a.parent, a.jtype, a.placement, a.S, a.I6, a.gravity, self.body, self.offset, self.task.index,
            self.funnel.rho0, self.funnel.rho_inf, self.funnel.l, self.funnel.delta, self.sign, self.lam,
            float(t) - self.t0, float(Ts),
            np.ascontiguousarray(meas.q, float), np.ascontiguousarray(meas.v, float),
            np.ascontiguousarray(meas.g_tool, float),
            np.zeros(6) if meas.V_tool is None else np.ascontiguousarray(meas.V_tool, float),
            meas.V_tool is not None, np.ascontiguousarray(desired.g, float),
            np.ascontiguousarray(desired.V, float), np.ascontiguousarray(desired.Vdot, float), tau, sig,
            np.zeros(0) if meas.motor_rate is None else np.ascontiguousarray(meas.motor_rate, float), a.mimic)
        self.signals = dict(zip(SIGNALS, sig, strict=True))
        self.signals["status"] = status
        self.signals["singular"] = singular
        return tau


def use_compiled_sample(control_sample) -> None:
    """The compiled dispatch (control/sample.py, above the controllers) that :meth:`Controller.step` runs."""
    Controller.compiled_sample = staticmethod(control_sample)


class FunnelController(Controller):
    """A controller on the prescribed-performance surface s (PP-SMC, PP-ASTDO, super-twisting)."""


class UserController:
    """What a user controller implements to run in :func:`ffsm.simulate` (in a Python loop).

    ``reset(t, meas, desired)`` once, then ``step(t, meas, desired) -> tau`` per sample.
    Optional ``signals`` (dict of arrays of the task size) are logged where names match.
    """

    task: Task
    funnel: Funnel

    def reset(self, t: float, meas: Measurement, desired: Desired) -> None:  # pragma: no cover
        raise NotImplementedError

    def step(self, t: float, meas: Measurement, desired: Desired, Ts: float = 1e-3) -> np.ndarray:
        raise NotImplementedError  # pragma: no cover
