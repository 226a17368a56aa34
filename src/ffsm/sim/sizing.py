"""Gains sized from the model (THEORY §10c; docs/gains.md "Auto gains").

:func:`size_gains` takes what a scenario declares — the nominal model, the task, the funnel,
the desired trajectory, the control period T_s, the uncertainty (relative mass, inertia and
length errors) and the disturbance amplitudes — and returns the gains of each built-in
controller with the bounds they were sized for. The method, in short:

1. The nominal closed loop is run once (nominal plant, no disturbance, conservative
   provisional gains) to get the configurations, velocities and torques along the
   desired trajectory.
2. Along that run, in s-units at the end of the funnel (r = T'(0)/ρ∞, THEORY §10a):
   - the disturbance bound D̄ = r ⊙ (|SΠA_t| τ̄_d + |SΠA_b| w̄_b) + r ⊙ |ΔD_model|, where ΔD_model
     is the change of the tool dynamics (a_t + A_t τ) between the nominal model and models
     at the corners of the declared uncertainty, evaluated on the logged (q, ν, τ);
   - its rate L̄ (the bound on Ḋ that the observer must follow), by finite differences along
     the run plus the disturbances' own frequencies;
   - the twist bias that length errors leave on the computed ė, Δė = |SΠ(Ĵ_t − J_t)ν|.
3. The gains follow from discrete-time rules at T_s: λ = K = max(min(30 l, 0.03/T_s), what the
   bounds need), at most 0.2/T_s; PP-SMC η = 1.5 D̄ with the boundary layer φ = η T_s of
   its implicit discretization; PP-ASTDO's observer (implicit) with β = 2ε_β α ≥ 1.2 L̄ from the
   start; the self-motion held at min(30, 0.03/T_s) rad/s (n > m).
4. The residual each controller leaves at T_s (PP-SMC: s ≈ T_s D̄; PP-ASTDO: s ≈ T_s² L̄ ... /K
   T_s) is compared with the room the funnel gives at ρ∞ (|ε| ≤ ½|T(−δ/2)|). When it does not fit,
   the controller is marked infeasible with the T_s it needs and the ρ∞ it could keep at this T_s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from ..algorithms import frame_jacobian, frame_pose, generalized_inertia, mass_matrix
from ..control import PPASTDO
from ..control.funnel import Funnel
from ..control.kernels import tool_dynamics
from ..control.task import Task
from ..control.trajectory import Trajectory
from ..errors import ControlError
from ..model.model import Model
from ..model.payload import with_payload
from .capture import Capture
from .world import Disturbance

__all__ = ["Uncertainty", "TargetRange", "SizedGains", "size_gains", "SIZABLE"]

LAMBDA_L = 30.0  # λ = K = 30 l by default (30 s⁻¹ for l = 1 s⁻¹, the hand-sized P2 value)...
LAMBDA_TS = 0.03  # ...but at most 0.03/T_s, so that a slow T_s keeps its margin
LAMBDA_TS_MAX = 0.2  # the largest λ T_s, K T_s kept for the sampled loop's margin
NULL_RATE = 30.0  # self-motion bandwidth (rad/s, n > m), at most NULL_TS/T_s
NULL_TS = 0.03
SIZABLE = ("PPSMC", "PPASTDO", "SuperTwisting", "GJMComputedTorque", "TaskSMC")


@dataclass(frozen=True)
class Uncertainty:
    """Relative model errors the gains must cover (0.1 = ±10 %)."""

    mass: float = 0.0
    inertia: float = 0.0
    length: float = 0.0


@dataclass(frozen=True)
class TargetRange:
    """How far a captured target may be from the declared one (THEORY §12a): factors on its mass and
    inertia and the largest move of its grasp point (m); a sweep's ranges."""

    mass: tuple[float, float] = (1.0, 1.0)
    inertia: tuple[float, float] = (1.0, 1.0)
    offset: float = 0.0


@dataclass
class SizedGains:
    """What :func:`size_gains` found for one controller."""

    controller: str
    gains: dict
    D_bar: np.ndarray  # bound on |D| in s-units (per task component)
    L_bar: np.ndarray  # bound on |Ḋ|
    feasible: bool = True
    Ts_needed: float | None = None
    rho_inf_reachable: np.ndarray | None = None
    notes: list[str] = field(default_factory=list)

    def why(self, Ts: float, rho_inf) -> str:
        """One line: why this controller cannot keep the funnel at this T_s, and what would."""
        reach = ", ".join(f"{x:.3g}" for x in np.atleast_1d(self.rho_inf_reachable))
        return (f"{self.controller}: T_s = {Ts:g} s is too slow for this funnel and disturbance (bound on |D| "
                f"{self.D_bar.max():.3g} in s-units): needs T_s ≤ {self.Ts_needed:.3g} s, or rho_inf ≥ [{reach}] "
                f"(now {', '.join(f'{x:.3g}' for x in np.atleast_1d(rho_inf))}) at this T_s")


def _compact(x) -> str:
    return "[" + ", ".join(f"{v:.3g}" for v in np.atleast_1d(x)) + "]"


def _T(z, delta):
    """The modified transformation (THEORY §7) for e(0) ≥ 0."""
    return 0.5 * np.log((delta + z) / (delta * (1.0 - z)))


def _corners(nominal: Model, unc: Uncertainty) -> list[Model]:
    """Models at the corners of the declared uncertainty that matter most: all up, all down, mixed."""
    out = []
    signs = [(1, 1, 1), (-1, -1, -1), (1, -1, 1), (-1, 1, -1)]
    for sm, si, sl in signs:
        kw = {}
        if unc.mass:
            kw["mass"] = 1.0 + sm * unc.mass
        if unc.inertia:
            kw["inertia"] = 1.0 + si * unc.inertia
        if unc.length:
            kw["length"] = 1.0 + sl * unc.length
        if kw:
            out.append(nominal.perturbed(**kw, name=f"{nominal.name}~corner"))
    return out


def _payload_candidates(capture, rng: TargetRange):
    """Targets the true one may be, for a capture's post-capture bounds: the mass and inertia factors at
    the corners of their ranges, the grasp point moved by ±offset along each tool axis."""
    body = capture.target.body
    combos = {(a, b) for a in rng.mass for b in rng.inertia}
    moves = [np.zeros(3)] + ([s * rng.offset * e for e in np.eye(3) for s in (1.0, -1.0)] if rng.offset else [])
    out = []
    for a, b in sorted(combos):
        for d in moves:
            p = body.scaled(a, b)
            pose = p.pose.copy()
            pose[:3, 3] += d
            out.append(replace(p, pose=pose))
    return out


def _tool_terms(model: Model, q, v, frame):
    """(a_t, A_t, A_b): V̇_t = a_t + A_t τ + A_b F_b (THEORY §5)."""
    a = model.arrays
    body, offset = model.frame(frame)
    _, a_t, A_t = tool_dynamics(a.parent, a.jtype, a.placement, a.S, a.I6, a.gravity, q, v, body, offset, a.mimic)
    Jt = frame_jacobian(model, q, frame)
    A_b = Jt @ np.linalg.solve(mass_matrix(model, q), np.eye(model.nv)[:, :6])
    return a_t, A_t, A_b


def _Pi(g):
    """Π ≈ blockdiag(R_t, I) near the desired pose (R_e ≈ I, E(R_e) ≈ I; THEORY §6)."""
    P = np.eye(6)
    P[:3, :3] = g[:3, :3]
    return P


def _disturbance_bounds(dist: Disturbance | None, n: int):
    """(τ̄_d per joint, w̄_b per axis, largest frequency) of the declared sinusoids."""
    tau_bar, wb_bar, omega = np.zeros(n), np.zeros(6), 0.0
    if dist is not None:
        for sin, size, name in ((dist.joint_torque, n, "tau"), (dist.base_wrench, 6, "wb")):
            if sin is None or not hasattr(sin, "amplitude"):
                continue
            amp = np.broadcast_to(np.abs(np.asarray(sin.amplitude, float)), (size,))
            omega = max(omega, float(np.max(np.abs(np.asarray(sin.omega, float)))))
            if name == "tau":
                tau_bar = amp.copy()
            else:
                wb_bar = amp.copy()
    return tau_bar, wb_bar, omega


def size_gains(nominal: Model, task: Task, funnel: Funnel, trajectory: Trajectory, *, Ts: float,
               horizon: float, theta0, uncertainty: Uncertainty = Uncertainty(),
               disturbance: Disturbance | None = None, controllers=SIZABLE, samples: int = 200,
               capture: Capture | None = None, target_range: TargetRange = TargetRange(),
               **initial) -> dict[str, SizedGains]:
    """Gains for each of ``controllers``, sized from the model (module docstring; THEORY §10c).

    ``initial``: the rest of the initial state as :func:`ffsm.simulate` takes it (dtheta0,
    momentum0, base_position, base_quaternion). Raises :class:`ControlError` for a controller
    with no sizing rule.

    ``capture`` (THEORY §12a): the nominal run captures the declared target (its controller knowing it
    exactly, so that the run is representative); after t_c the model error is that of the controller's
    post-capture model (the capture's estimate, or no payload) against the arm's corners carrying the
    targets of ``target_range``, the funnel that of the restart, and the rates skip the impact.
    """
    from .simulate import simulate

    for name in controllers:
        if name not in SIZABLE:
            raise ControlError(f"gains = 'auto': no sizing rule for controller {name!r}; sizable: "
                               f"{', '.join(SIZABLE)}")
    funnel = funnel.for_task(task.m)
    m, n = task.m, nominal.n
    sel = np.asarray(task.index)
    rho_inf = np.asarray(funnel.rho_inf, float)
    delta = np.asarray(funnel.delta, float)
    l_rate = float(np.max(funnel.l))
    r = 0.5 * (1.0 / delta + 1.0) / rho_inf  # T'(0)/ρ∞ (THEORY §10a)
    eps_room = 0.5 * np.abs(_T(-0.5 * delta, delta))  # half the tight side, |ε| at z = −δ/2
    r_after = r
    if capture is not None and capture.funnel is not None:  # the restarted funnel's (THEORY §12a)
        f2 = capture.funnel.for_task(m)
        r_after = 0.5 * (1.0 / f2.delta + 1.0) / f2.rho_inf
        eps_room = np.minimum(eps_room, 0.5 * np.abs(_T(-0.5 * f2.delta, f2.delta)))
        l_rate = max(l_rate, float(np.max(f2.l)))
        rho_inf = np.minimum(rho_inf, f2.rho_inf)
    tau_bar, wb_bar, omega_d = _disturbance_bounds(disturbance, n)

    # 1. the nominal closed loop along the desired trajectory
    # the defaults do not grow with the sample rate: a faster T_s buys accuracy, not a harsher
    # transient (λ² e(0) sets the first torques)
    lam0 = min(LAMBDA_L * l_rate, LAMBDA_TS / Ts)
    wN = min(NULL_RATE, NULL_TS / Ts)
    prov = dict(lam=lam0, K=lam0, alpha0=10.0, discretization="implicit")
    if n > m:
        prov.update(null_damping=2 * wN, null_stiffness=wN * wN)
    ideal = None if capture is None else replace(capture, estimate=capture.target.body)
    ds = simulate(nominal, PPASTDO(nominal, task, funnel, **prov), trajectory, horizon=horizon, Ts=Ts,
                  theta0=theta0, capture=ideal, **initial)
    notes = []
    if ds.attrs["status"] != "ok":
        notes.append(f"the nominal run with provisional gains stopped at t = {ds.attrs.get('violation_time')} s "
                     f"({ds.attrs['status']}): bounds from the part before it")
    T = ds.sizes["time"]
    idx = np.unique(np.linspace(0, T - 1, min(samples, T)).astype(int))
    tt = ds.time.values[idx]
    Q, V, TAU = ds.q.values[idx], ds.v.values[idx], ds.tau.values[idx]
    corners = _corners(nominal, uncertainty)
    after = np.zeros(len(idx), bool)
    if capture is not None:
        # after t_c: the controller's model against the arm's corners (or the nominal arm) with each candidate
        t_cap = capture.sample(Ts) * Ts
        after = tt >= t_cap - 0.5 * Ts
        frame_c = capture.frame if capture.frame is not None else task.frame
        nominal_after = nominal if capture.estimate is None else with_payload(nominal, frame_c, capture.estimate)
        corners_after = [with_payload(c, frame_c, p) for c in (corners or [nominal])
                         for p in _payload_candidates(capture, target_range)]

    D_ext = np.zeros((len(idx), m))
    D_mod = np.zeros((len(idx), m))
    de_kin = np.zeros((len(idx), m))
    feedback = np.zeros(len(idx))  # spectral radius of GĜ⁻¹ − I after a capture: how much of u the error returns
    frame = task.frame
    for k in range(len(idx)):
        q, v, tau = Q[k], V[k], TAU[k]
        model_k, cands = (nominal_after, corners_after) if after[k] else (nominal, corners)
        SP = _Pi(frame_pose(nominal, q, frame))[sel]
        a_t, A_t, A_b = _tool_terms(model_k, q, v, frame)
        D_ext[k] = np.abs(SP @ A_t) @ tau_bar + np.abs(SP @ A_b) @ wb_bar
        nom_acc = a_t + A_t @ tau
        Jt = frame_jacobian(nominal, q, frame)
        X = None
        if after[k]:
            # the controller's solve τ = X R⁻¹u, X = M̂*(SΠĴ_g)⁺ (THEORY §6; Ĝ⁻¹ when n = m)
            Mstar = generalized_inertia(model_k, q)
            X = Mstar @ np.linalg.pinv(SP @ A_t @ Mstar)
        for c in cands:
            ca, cA, _ = _tool_terms(c, q, v, frame)
            D_mod[k] = np.maximum(D_mod[k], np.abs(SP @ (ca + cA @ tau - nom_acc)))
            if X is not None:  # R SΠA_t X R⁻¹ − I has the spectrum of SΠA_t X − I (R is diagonal)
                feedback[k] = max(feedback[k], float(np.abs(np.linalg.eigvals(SP @ cA @ X - np.eye(m))).max()))
        for c in corners:
            de_kin[k] = np.maximum(de_kin[k], np.abs(SP @ ((frame_jacobian(c, q, frame) - Jt) @ v)))
    # the cancellation torque is computed with the nominal Ĝ: its error feeds back (≈ the relative
    # error of A_t), so the bound grows by 1/(1 − p); after a capture, p is measured: the payload's error
    p_dyn = max(uncertainty.mass, uncertainty.inertia)
    p_k = np.where(after, np.maximum(feedback, 2.0 * p_dyn), 2.0 * p_dyn)
    gain = 1.0 / np.maximum(1.0 - p_k, 0.2)
    D_t = np.where(after[:, None], r_after, r) * (D_ext + D_mod) * gain[:, None]
    # a floor: the sampling residual of an exact model (D ≈ T_s · d(F + Gτ)/dt, the sample-and-hold error)
    dt = np.diff(tt) if len(tt) > 1 else np.array([Ts])
    rate = np.abs(np.diff(D_t, axis=0)) / dt[:, None] if len(tt) > 1 else np.zeros((1, m))
    if len(tt) > 1:
        rate[after[1:] != after[:-1]] = 0.0  # the impact is a step of the model, not a rate D̂ must follow
    D_bar = D_t.max(axis=0) + 1.0
    L_bar = rate.max(axis=0) + D_bar * max(omega_d, l_rate) + D_bar / max(horizon, 1.0)
    if capture is not None and after.any() and (~after).any():
        notes.append(f"capture at t_c = {t_cap:g} s: |D| up to {_compact(D_t[~after].max(axis=0))} before, "
                     f"{_compact(D_t[after].max(axis=0))} after (the payload's model error, feedback "
                     f"{float(p_k[after].max()):.3g})")
        if float(p_k[after].max()) >= 1.0:
            notes.append(f"after t_c the model error returns p = {float(p_k[after].max()):.3g} ≥ 1 of the control "
                         "(THEORY §12a): the controller's model of the target is too far from the truth for the "
                         "bounds to hold; declare a closer [capture] estimate")
    de_bar = de_kin.max(axis=0)

    # 3. gains
    lam_kin = r * de_bar / (0.5 * eps_room)  # ε ≈ r Δė / λ within half the room (THEORY §10a)
    lam_max = LAMBDA_TS_MAX / Ts
    out: dict[str, SizedGains] = {}
    common = {}
    if n > m:
        common = dict(null_damping=2 * wN, null_stiffness=wN * wN)

    def finish(name, gains, needed_lam, ts_power, rho_power):
        """Mark infeasible when the λ it needs exceeds the sampled loop's limit 0.2/T_s.

        need/λ_max grows as T_s^ts_power and as ρ∞^(−rho_power) (D ∝ r ∝ 1/ρ∞): the T_s needed and
        the ρ∞ reachable at this T_s follow."""
        sg = SizedGains(name, gains, D_bar, L_bar, notes=list(notes))
        ratio = needed_lam / lam_max
        worst = float(np.max(ratio))
        if worst > 1.0:
            sg.feasible = False
            # 20 % below the estimate: the bounds themselves move with T_s (a faster loop drives the
            # nominal run harder), so the estimate at the new T_s is a little smaller again
            sg.Ts_needed = 0.8 * Ts * worst ** (-1.0 / ts_power)
            sg.rho_inf_reachable = rho_inf * np.maximum(ratio, 1.0) ** (1.0 / rho_power)
        return sg

    if "PPSMC" in controllers:
        eta = 1.5 * D_bar
        # s ≈ T_s D̄ inside the layer φ = η T_s: ε ≈ T_s D̄ / λ within half the room
        need = np.maximum(lam_kin, 2.0 * Ts * D_bar / eps_room)
        lam = np.clip(np.maximum(lam0, need), lam0, lam_max)
        out["PPSMC"] = finish("PPSMC", dict(lam=lam, K=lam, eta=eta, phi=eta * Ts, **common), need, 2.0, 1.0)
    if "PPASTDO" in controllers:
        eps_b = 1.0
        alpha = np.maximum(1.2 * L_bar / (2.0 * eps_b), 1.5 * np.sqrt(L_bar))
        # one-sample-delayed estimate: s ≈ T_s L̄ / K, ε ≈ s/λ; with K = λ, λ ≥ √(T_s L̄ / room)
        need = np.maximum(lam_kin, np.sqrt(2.0 * Ts * L_bar / eps_room))
        lam = np.clip(np.maximum(lam0, need), lam0, lam_max)
        g = dict(lam=lam, K=lam, alpha0=alpha, alpha_min=alpha, omega=alpha * l_rate, gamma=2.0,
                 mu=np.maximum(Ts * Ts * L_bar, 1e-9), eps_beta=eps_b, eta_alpha=alpha * l_rate, **common)
        out["PPASTDO"] = finish("PPASTDO", g, need, 1.5, 0.5)
    if "SuperTwisting" in controllers:
        k2 = 1.2 * L_bar
        need = np.maximum(lam_kin, 2.0 * Ts * D_bar / eps_room)
        lam = np.clip(np.maximum(lam0, need), lam0, lam_max)
        out["SuperTwisting"] = finish("SuperTwisting", dict(lam=lam, K=lam, k1=1.5 * np.sqrt(k2), k2=k2, **common),
                                      need, 2.0, 1.0)
    if "GJMComputedTorque" in controllers:
        wn = 0.02 / Ts
        sg = SizedGains("GJMComputedTorque", dict(lam=np.full(m, lam0), Kp=np.full(m, wn * wn),
                                                  Kd=np.full(m, 2.0 * wn), **common), D_bar, L_bar,
                        notes=notes + ["no funnel in its law: sized for bandwidth 0.02/T_s, not for the funnel"])
        out["GJMComputedTorque"] = sg
    if "TaskSMC" in controllers:
        lt = 0.01 / Ts
        eta = 1.5 * D_bar / r  # in task-acceleration units
        sg = SizedGains("TaskSMC", dict(lam=np.full(m, lam0), lam_task=np.full(m, lt), K=np.full(m, lt), eta=eta,
                                        phi=eta * Ts, **common), D_bar, L_bar,
                        notes=notes + ["no funnel in its law: η covers the disturbance in task units"])
        out["TaskSMC"] = sg
    for sg in out.values():
        sg.gains = {k: (float(v[0]) if np.ndim(v) and np.allclose(v, v[0]) else
                        (np.asarray(v, float).tolist() if np.ndim(v) else float(v)))
                    for k, v in sg.gains.items()}
        if not math.isfinite(float(np.max(sg.D_bar))):
            raise ControlError(f"gains = 'auto': the disturbance bound for {sg.controller} is not finite")
    return {name: out[name] for name in controllers}

