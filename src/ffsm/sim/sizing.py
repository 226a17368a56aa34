"""Gains sized from the model (THEORY §10c; docs/gains.md "Auto gains"): the bounds and the rules.

:func:`ffsm.sim.gain_check.size_gains` (the entry point, ``ffsm.size_gains``) takes what a scenario
declares — the nominal model, the task, the funnel,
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

from dataclasses import dataclass, field, replace

import numpy as np

from ..algorithms import frame_jacobian, frame_pose, generalized_inertia, generalized_jacobian, mass_matrix
from ..control import PPASTDO
from ..control.funnel import Funnel
from ..control.kernels import tool_dynamics
from ..control.task import Task
from ..control.trajectory import Trajectory
from ..errors import ControlError
from ..model.model import Model
from ..model.payload import with_payload
from .capture import Capture
from .wheel_sizing import envelope, thrust_wrench_along, wheel_wrench_along
from .world import Disturbance

__all__ = ["Uncertainty", "TargetRange", "SizedGains", "Verification", "TorqueShortfall", "Problem", "SIZABLE"]

LAMBDA_L = 30.0  # λ = K = 30 l by default (30 s⁻¹ for l = 1 s⁻¹, the hand-sized P2 value)...
LAMBDA_TS = 0.03  # ...but at most 0.03/T_s, so that a slow T_s keeps its margin
LAMBDA_TS_MAX = 0.2  # the largest λ T_s, K T_s kept for the sampled loop's margin
NULL_RATE = 30.0  # self-motion bandwidth (rad/s, n > m), at most NULL_TS/T_s
NULL_TS = 0.03
NULL_TS_MAX = 0.2  # the largest ω_N T_s of the self-motion hold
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
class Verification:
    """One run of the sized gains on a stressed corner (:mod:`ffsm.sim.gain_check`): which plant and
    disturbance, and the smallest funnel margin of each component (negative: the run left the funnel)."""

    label: str
    margin: np.ndarray
    status: str
    past_limits: np.ndarray | None = None  # how far each joint went past its stated limits (0: within)
    peak_tau: np.ndarray | None = None  # the largest |τ| the plant received, per joint (the delivered torque)
    saturated: int = 0  # the samples at which some joint's delivered torque sat at its limit (THEORY §10e)


@dataclass
class TorqueShortfall:
    """Why a controller is refused at the actuators' torque limits (THEORY §10e): a verification run left the
    funnel (or came closer than δ/4) with the delivered torque saturated, and the same run with the limits lifted
    kept δ/4. ``needed``: that run's largest |τ| per joint with the limits lifted, the torque it would need."""

    label: str  # the verification run
    joints: list[str]
    limits: np.ndarray  # τ_max per joint (inf: none)
    needed: np.ndarray  # peak |τ| per joint of the run with the limits lifted
    margin: float  # the smallest margin of the run under the limits
    margin_lifted: float  # the smallest margin of the same run with the limits lifted

    def text(self) -> str:
        """The torque it would need, per joint, beside each joint's limit."""
        over = [j for j, x, lim in zip(self.joints, self.needed, self.limits, strict=True) if x > lim]
        lims = ", ".join("none" if not np.isfinite(x) else f"{x:g}" for x in self.limits)
        return (f"on the stressed run '{self.label}' the delivered torque saturated and the funnel margin fell to "
                f"{self.margin:.3g}; with the limits lifted the same run keeps it (margin {self.margin_lifted:.3g}) "
                f"with peak |τ| per joint {_compact(self.needed)} N·m against the limits [{lims}] N·m "
                f"(over on {', '.join(over) if over else 'no joint'})")


@dataclass
class SizedGains:
    """What :func:`size_gains` found for one controller."""

    controller: str
    gains: dict
    D_bar: np.ndarray  # bound on |D| in s-units (per task component)
    L_bar: np.ndarray  # bound on |Ḋ|
    feasible: bool = True
    Ts_needed: float | None = None  # a T_s at which the re-sized gains passed verification (a refusal's advice)
    Ts_refused: float | None = None  # the smallest T_s above Ts_needed the search refused (its bracket)
    rho_inf_reachable: np.ndarray | None = None  # a ρ∞ that passed at this T_s (None: none below ρ0 found)
    notes: list[str] = field(default_factory=list)
    need: np.ndarray | None = None  # the λ the bounds ask for (THEORY §10c)
    analytic_feasible: bool = True  # need ≤ 0.2/T_s
    verification: list[Verification] = field(default_factory=list)
    margin_required: np.ndarray | None = None  # the margin every verification run had to keep (δ/4)
    advice_notes: list[str] = field(default_factory=list)
    plant_stress: str = ""  # how the declared plant features were stressed on the verification runs ("": none)
    feature_advice: list[str] = field(default_factory=list)  # verified values of the features that keep it
    torque: TorqueShortfall | None = None  # refused at the actuators' torque limits (THEORY §10e)
    torque_advice: list[str] = field(default_factory=list)  # verified edits that keep it within the limits
    # PP-ASTDO: how late its cancellation still is on the plant verified, past what it knows (s; THEORY §10d)
    residual_lateness: float = 0.0

    @property
    def verified_margin(self) -> np.ndarray | None:
        """The smallest margin of each component over the verification runs."""
        if not self.verification:
            return None
        return np.min([v.margin for v in self.verification], axis=0)

    def worst_run(self) -> str:
        """"on the stressed run 'LABEL' the funnel margin fell to m (needed ≥ r)" of the verification run that came
        closest, "" without verification runs."""
        worst = min(self.verification, key=lambda v: float(np.min(v.margin)), default=None)
        return "" if worst is None else (f"on the stressed run '{worst.label}' the funnel margin fell to "
                                         f"{float(np.min(worst.margin)):.3g} (needed ≥ "
                                         f"{float(np.min(self.margin_required)):.3g})")

    def why(self, Ts: float, rho_inf) -> str:
        """One line: why this controller cannot keep the funnel at this T_s, and what would."""
        seen = self.worst_run() and f"; {self.worst_run()}"
        now = ", ".join(f"{x:.3g}" for x in np.atleast_1d(rho_inf))
        if self.Ts_needed is None:
            fix = "no T_s found that keeps it (searched down to a tenth of this one)"
        else:
            fix = f"needs T_s ≤ {self.Ts_needed:g} s"
        if self.rho_inf_reachable is not None:
            reach = ", ".join(f"{x:g}" for x in np.atleast_1d(self.rho_inf_reachable))
            fix += f", or rho_inf ≥ [{reach}] (now {now}) at this T_s"
        else:
            fix += f"; no rho_inf below rho0 keeps it at this T_s (now {now})"
        if self.torque is not None:  # the actuators' limits are what it failed on (THEORY §10e)
            what = "; ".join(self.torque_advice + self.feature_advice) or (
                "none of a longer or smaller motion, a smaller initial error, a wider rho0, a slower l or the "
                "controller told the limits keeps it within the searched range")
            others = self.plant_stress.replace("torque limits as declared", "").strip(", ")
            where = f" on the declared plant (its features stressed: {self.plant_stress})" if others else ""
            return (f"{self.controller}: the funnel is not kept within the actuators' torque limits{where} "
                    f"({self.torque.text()}): {what}; {fix if fix.startswith('no ') else 'it ' + fix}")
        if self.plant_stress:  # the features of the declared plant (THEORY §12b) are part of what it failed on
            what = "; ".join(self.feature_advice) or "no single feature relaxed within the searched range keeps it"
            return (f"{self.controller}: the funnel is not kept on the declared plant (its features stressed: "
                    f"{self.plant_stress}; bound on |D| {self.D_bar.max():.3g} in s-units{seen}): {what}; "
                    f"{fix if fix.startswith('no ') else 'it ' + fix}")
        return (f"{self.controller}: T_s = {Ts:g} s is too slow for this funnel and disturbance (bound on |D| "
                f"{self.D_bar.max():.3g} in s-units{seen}): {fix}")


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


@dataclass(frozen=True)
class Problem:
    """What the gains are sized for: everything :func:`size_gains` takes, so that the sizing can be redone at
    another T_s or ρ∞ (a refusal's advice, THEORY §10c) or verified in simulation."""

    nominal: Model
    task: Task
    funnel: Funnel
    trajectory: Trajectory
    Ts: float
    horizon: float
    theta0: object
    uncertainty: Uncertainty = Uncertainty()
    disturbance: Disturbance | None = None
    samples: int = 200
    capture: Capture | None = None
    target_range: TargetRange = TargetRange()
    initial: dict = field(default_factory=dict)
    tau_max: object = None
    fixed: dict = field(default_factory=dict)
    trajectory_for: object = None  # model → its desired trajectory, anchored where that model starts
    features: object = None  # the true plant's declared features (THEORY §12b), which the verification runs have
    # what of the plant the controller knows as the scenario declares it ("plant", §10d): "actuator_bandwidth", "delay",
    # "stiffness"
    knows_plant: frozenset = frozenset()
    # the scenario's motion edited: (what, factor) → (changes to this Problem, the edit as the scenario says it), or
    # None where it does not apply (what: "longer", "smaller", "initial_error"; THEORY §10e's advice)
    motion_edit: object = None
    sensors: object = None  # the declared sensors (noise, quantization; §12), which the verification runs have
    seed: int = 0  # their noise's seed
    # PP-ASTDO's rules sized for an estimate this much later (s) than the one sample of the rigid bounds; a
    # scenario's sizing leaves it 0: sized for the residual lateness of what the controller knows
    # (gain_check.residual_lateness) the gains ask several times the torque for no margin (THEORY §10d, "What the
    # sizing takes of it", measured by tools/residual_lag_numbers.py)
    late: float = 0.0

    def at(self, **changes) -> Problem:
        return replace(self, **changes)

    def trajectory_of(self, model: Model) -> Trajectory:
        """The desired trajectory a run on ``model`` follows: a scenario anchors it at the plant's own initial
        tool pose (so that e(0) is the declared one, whatever the plant), and so does each run of the sizing;
        without ``trajectory_for``, the one given."""
        return self.trajectory if self.trajectory_for is None else self.trajectory_for(model)


@dataclass
class Bounds:
    """What step 2 of THEORY §10c finds along the nominal run, shared by every controller."""

    D_bar: np.ndarray
    L_bar: np.ndarray
    lam_kin: np.ndarray
    r: np.ndarray  # T'(0)/ρ∞ of the funnel (THEORY §10a)
    lam0: float
    wN: float
    eps_room: np.ndarray
    rho_inf: np.ndarray
    delta: np.ndarray
    l_rate: float
    m: int
    n: int
    notes: list[str]
    times: np.ndarray  # the nominal run's sampled times
    D_ext: np.ndarray  # per sample, the disturbance's part of |D| (s-units)
    SPA: np.ndarray  # per sample, SΠA_t (m × n): how each joint torque moves each component


def nominal_run(pb: Problem, plant: Model | None = None, **initial):
    """Step 1 of THEORY §10c: the nominal closed loop along the desired trajectory (the nominal plant, no
    disturbance, the provisional PP-ASTDO; a capture's target known exactly; the base's wheels and controller as
    declared). ``plant`` in place of the nominal one, and ``initial`` (simulate's arguments) replacing what
    ``pb.initial`` says, e.g. ``wheels`` with their speed limits lifted and a ``disturbance`` (THEORY §12c, the
    wheels' capacity)."""
    from .simulate import computed, simulate

    nominal, task, Ts = pb.nominal, pb.task, pb.Ts
    funnel = pb.funnel.for_task(task.m)
    l_rate = float(np.max(funnel.l))
    if pb.capture is not None and pb.capture.funnel is not None:
        l_rate = max(l_rate, float(np.max(pb.capture.funnel.for_task(task.m).l)))
    # the defaults do not grow with the sample rate: a faster T_s buys accuracy, not a harsher
    # transient (λ² e(0) sets the first torques)
    lam0 = min(LAMBDA_L * l_rate, LAMBDA_TS / Ts)
    wN = min(NULL_RATE, NULL_TS / Ts)
    prov = dict(lam=lam0, K=lam0, alpha0=10.0, discretization="implicit")
    if nominal.n > task.m:
        prov.update(null_damping=2 * wN, null_stiffness=wN * wN)
    ideal = None if pb.capture is None else replace(pb.capture, estimate=pb.capture.target.body)
    plant = nominal if plant is None else plant
    return computed(simulate(plant, PPASTDO(nominal, task, funnel, **prov), pb.trajectory_of(plant),
                             horizon=pb.horizon, Ts=Ts, theta0=pb.theta0, capture=ideal,
                             **{**pb.initial, **initial}))


def _bounds(pb: Problem) -> Bounds:
    """Steps 1–2 of THEORY §10c: the nominal closed loop and the bounds along it."""
    nominal, task, Ts = pb.nominal, pb.task, pb.Ts
    funnel = pb.funnel.for_task(task.m)
    m, n = task.m, nominal.n
    sel = np.asarray(task.index)
    rho_inf = np.asarray(funnel.rho_inf, float)
    delta = np.asarray(funnel.delta, float)
    l_rate = float(np.max(funnel.l))
    r = 0.5 * (1.0 / delta + 1.0) / rho_inf  # T'(0)/ρ∞ (THEORY §10a)
    eps_room = 0.5 * np.abs(_T(-0.5 * delta, delta))  # half the tight side, |ε| at z = −δ/2
    r_after = r
    capture = pb.capture
    if capture is not None and capture.funnel is not None:  # the restarted funnel's (THEORY §12a)
        f2 = capture.funnel.for_task(m)
        r_after = 0.5 * (1.0 / f2.delta + 1.0) / f2.rho_inf
        eps_room = np.minimum(eps_room, 0.5 * np.abs(_T(-0.5 * f2.delta, f2.delta)))
        l_rate = max(l_rate, float(np.max(f2.l)))
        rho_inf = np.minimum(rho_inf, f2.rho_inf)
        delta = np.minimum(delta, f2.delta)
    tau_bar, wb_bar, omega_d = _disturbance_bounds(pb.disturbance, n)

    # 1. the nominal closed loop along the desired trajectory
    # the defaults do not grow with the sample rate: a faster T_s buys accuracy, not a harsher
    # transient (λ² e(0) sets the first torques)
    lam0 = min(LAMBDA_L * l_rate, LAMBDA_TS / Ts)
    wN = min(NULL_RATE, NULL_TS / Ts)
    ds = nominal_run(pb)
    notes = []
    T = ds.sizes["time"]
    if ds.attrs["status"] != "ok":
        a = ds.attrs
        stop = f"at t = {float(a.get('stop_time', 0.0)):g} s ({a['status']}" + \
            (f", component {a['violation_component']})" if "violation_component" in a else ")")
        if T < 2:  # nothing to take a bound of (THEORY §10c, step 2)
            raise ControlError(f"the nominal run with provisional gains stopped {stop} before its second sample: no "
                               f"bound can be taken along it; the start (initial state, trajectory, funnel, gravity) "
                               f"asks more than gains at T_s = {Ts:g} s can give")
        notes.append(f"the nominal run with provisional gains stopped {stop}: bounds from the part before it")
    idx = np.unique(np.linspace(0, T - 1, min(pb.samples, T)).astype(int))
    tt = ds.time.values[idx]
    Q, V, TAU = ds.q.values[idx], ds.v.values[idx], ds.tau.values[idx]
    corners = _corners(nominal, pb.uncertainty)
    after = np.zeros(len(idx), bool)
    if capture is not None:
        # after t_c: the controller's model against the arm's corners (or the nominal arm) with each candidate
        t_cap = capture.sample(Ts) * Ts
        after = tt >= t_cap - 0.5 * Ts
        frame_c = capture.frame if capture.frame is not None else task.frame
        nominal_after = nominal if capture.estimate is None else with_payload(nominal, frame_c, capture.estimate)
        corners_after = [with_payload(c, frame_c, p) for c in (corners or [nominal])
                         for p in _payload_candidates(capture, pb.target_range)]

    # the base's wheels and controller (THEORY §12c): the wrench they put on the locked model, along the nominal run
    # (which has them), its envelope between the bound's samples
    wheels = pb.initial.get("wheels")
    cut = None if capture is None else capture.sample(Ts) * Ts  # the impact: no finite wrench across it
    F_w = None if wheels is None or "wheel_speed" not in ds else envelope(wheel_wrench_along(ds, wheels, cut), idx)
    # and the thrusters' (THEORY §12d, free flying): F_b = [f; n + c_0 × f] on the base, as the nominal run fired them
    F_t = None if "thrust" not in ds else envelope(thrust_wrench_along(ds, nominal.bodies[0].com), idx)
    D_ext = np.zeros((len(idx), m))
    D_w = np.zeros((len(idx), m))  # the wheels' share of D_ext
    D_th = np.zeros((len(idx), m))  # the thrusters' share
    D_mod = np.zeros((len(idx), m))
    de_kin = np.zeros((len(idx), m))
    SPA = np.zeros((len(idx), m, n))
    feedback = np.zeros(len(idx))  # spectral radius of GĜ⁻¹ − I after a capture: how much of u the error returns
    frame = task.frame
    for k in range(len(idx)):
        q, v, tau = Q[k], V[k], TAU[k]
        model_k, cands = (nominal_after, corners_after) if after[k] else (nominal, corners)
        SP = _Pi(frame_pose(nominal, q, frame))[sel]
        a_t, A_t, A_b = _tool_terms(model_k, q, v, frame)
        SPA[k] = SP @ A_t
        D_ext[k] = np.abs(SPA[k]) @ tau_bar + np.abs(SP @ A_b) @ wb_bar
        if F_w is not None:  # ΔD = SΠ J_t H⁻¹ [F_w; 0] = SΠA_b F_w
            D_w[k] = np.abs(SP @ A_b) @ F_w[k]
            D_ext[k] += D_w[k]
        if F_t is not None:  # the thrust the same way, SΠA_b F_b (THEORY §12d)
            D_th[k] = np.abs(SP @ A_b) @ F_t[k]
            D_ext[k] += D_th[k]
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
    p_dyn = max(pb.uncertainty.mass, pb.uncertainty.inertia)
    p_k = np.where(after, np.maximum(feedback, 2.0 * p_dyn), 2.0 * p_dyn)
    gain = 1.0 / np.maximum(1.0 - p_k, 0.2)
    r_k = np.where(after[:, None], r_after, r)
    D_t = r_k * (D_ext + D_mod) * gain[:, None]
    # a floor: the sampling residual of an exact model (D ≈ T_s · d(F + Gτ)/dt, the sample-and-hold error)
    dt = np.diff(tt) if len(tt) > 1 else np.array([Ts])
    rate = np.abs(np.diff(D_t, axis=0)) / dt[:, None] if len(tt) > 1 else np.zeros((1, m))
    if len(tt) > 1:
        rate[after[1:] != after[:-1]] = 0.0  # the impact is a step of the model, not a rate D̂ must follow
    D_bar = D_t.max(axis=0) + 1.0
    L_bar = rate.max(axis=0) + D_bar * max(omega_d, l_rate) + D_bar / max(pb.horizon, 1.0)
    if capture is not None and after.any() and (~after).any():
        notes.append(f"capture at t_c = {t_cap:g} s: |D| up to {_compact(D_t[~after].max(axis=0))} before, "
                     f"{_compact(D_t[after].max(axis=0))} after (the payload's model error, feedback "
                     f"{float(p_k[after].max()):.3g})")
        if float(p_k[after].max()) >= 1.0:
            notes.append(f"after t_c the model error returns p = {float(p_k[after].max()):.3g} ≥ 1 of the control "
                         "(THEORY §12a): the controller's model of the target is too far from the truth for the "
                         "bounds to hold; declare a closer [capture] estimate")
    if F_w is not None:
        control = pb.initial.get("base_control")
        notes.append(f"the base's wheels ({'free-floating' if control is None else control.mode}): their torque on "
                     f"the base along the nominal run up to {float(np.abs(F_w[:, 3:]).max()):.3g} N·m, up to "
                     f"{_compact((r_k * D_w * gain[:, None]).max(axis=0))} of |D| (s-units, THEORY §12c)")
    if F_t is not None:
        f_max, n_max = float(np.abs(F_t[:, :3]).max()), float(np.abs(F_t[:, 3:]).max())
        notes.append(f"the base's thrusters: their force along the nominal run up to {f_max:.3g} N, their torque "
                     f"about the base's origin up to {n_max:.3g} N·m, up to "
                     f"{_compact((r_k * D_th * gain[:, None]).max(axis=0))} of |D| (s-units, THEORY §12d)")
    lam_kin = r * de_kin.max(axis=0) / (0.5 * eps_room)  # ε ≈ r Δė / λ within half the room (THEORY §10a)
    if n > m and np.any(tau_bar > 0):
        wN = _null_rate(pb, Q, tau_bar, omega_d, wN, notes)
    return Bounds(D_bar, L_bar, lam_kin, r, lam0, wN, eps_room, rho_inf, delta, l_rate, m, n, notes, tt,
                  r_k * D_ext * gain[:, None], SPA)


def joint_limits(model: Model) -> tuple[np.ndarray, np.ndarray]:
    """(lower, upper) of Θ's joints in Θ's order, from the model's stated limits (±inf where none)."""
    body_of = {b.joint_name: b for b in model.bodies[1:]}
    lim = [body_of[j].limits or (-np.inf, np.inf) for j in model.joint_names]
    return np.array([x[0] for x in lim], float), np.array([x[1] for x in lim], float)


def null_acceleration(nominal: Model, task, Q, tau_bar) -> np.ndarray:
    """a_N = max over the configurations Q of |P_N M*⁻¹| τ̄_d (THEORY §10c): the largest acceleration the joint
    torque disturbance τ̄_d gives each joint within the task's null space, P_N = I − J_k⁺J_k with J_k the task
    rows of SΠJ_g."""
    sel = np.asarray(task.index)
    a_N = np.zeros(nominal.n)
    for q in Q:
        Jg, _ = generalized_jacobian(nominal, q, task.frame)
        Jk = (_Pi(frame_pose(nominal, q, task.frame)) @ Jg)[sel]
        P_N = np.eye(nominal.n) - np.linalg.pinv(Jk) @ Jk
        a_N = np.maximum(a_N, np.abs(P_N @ np.linalg.inv(generalized_inertia(nominal, q))) @ tau_bar)
    return a_N


def null_velocity_rate(a_N, vmax, names, wN: float, cap: float, notes: list) -> float:
    """ω_N of the reaction null space (THEORY §6, §10c): its self-motion is a velocity servo at k_n = 2ω_N with
    no position term, so a null-space acceleration a_N (rad/s²) moves a joint's rate by a_N/k_n; ω_N keeps that
    within each stated velocity limit, a_N/(2ω_N) ≤ Θ̇_max ⟺ ω_N ≥ a_N/(2Θ̇_max), over the joints that state one
    (Θ̇_max > 0), at least ``wN``, at most ``cap`` (noted)."""
    a_N, vmax = np.asarray(a_N, float), np.asarray(vmax, float)
    ok = vmax > 0
    if not ok.any():
        return wN
    need = a_N[ok] / (2.0 * vmax[ok])
    j = int(np.argmax(need))
    w_need, name = float(need[j]), str(names[ok][j])
    if w_need <= wN:
        return wN
    if w_need > cap:
        notes.append(f"the reaction null space needs ω_N = {w_need:.3g} rad/s for joint {name!r} to stay within "
                     f"its velocity limit ({vmax[ok][j]:.3g} rad/s) under the declared disturbance; at most "
                     f"{NULL_TS_MAX:g}/T_s = {cap:.3g} rad/s here, where its rate may move by "
                     f"{a_N[ok][j] / (2 * cap):.3g} rad/s (THEORY §10c)")
        return cap
    notes.append(f"reaction null space damped at k_n = {2 * w_need:.3g} (not {2 * wN:.3g}): joint {name!r} keeps "
                 f"its rate within its velocity limit ({vmax[ok][j]:.3g} rad/s) under the declared disturbance")
    return w_need


def _null_rate(pb: Problem, Q, tau_bar, omega_d: float, wN: float, notes: list) -> float:
    """The self-motion bandwidth ω_N (n > m, THEORY §6 and §10c): the disturbance's null-space acceleration
    a_N = |P_N M*⁻¹| τ̄_d moves the self-motion by a_N/(ω_N² + ω_d²) (critically damped, k_n = 2ω_N); ω_N
    keeps that within half of each joint's room to its stated limits along the nominal run, at most
    NULL_TS_MAX/T_s. With the reaction null space (no k_p, the self-motion a velocity servo at k_n) a_N
    moves the joint's rate by a_N/k_n instead: ω_N keeps that within each stated velocity limit,
    ω_N ≥ a_N/(2Θ̇_max) (:func:`null_velocity_rate`)."""
    nominal, task = pb.nominal, pb.task
    lo, hi = joint_limits(nominal)
    room = np.full(nominal.n, np.inf)
    for q in Q:
        th = q[7:]
        room = np.minimum(room, np.minimum(th - lo, hi - th))
    a_N = null_acceleration(nominal, task, Q, tau_bar)
    if pb.fixed.get("null_motion") == "reaction_null":
        return null_velocity_rate(a_N, nominal.velocity_limits, np.asarray(nominal.joint_names), wN,
                                  NULL_TS_MAX / pb.Ts, notes)
    ok = np.isfinite(room) & (room > 0)
    if not ok.any():
        return wN
    need = np.sqrt(np.maximum(a_N[ok] / (0.5 * room[ok]) - omega_d ** 2, 0.0))
    j = int(np.argmax(need))
    w_need = float(need[j])
    cap = NULL_TS_MAX / pb.Ts
    if w_need <= wN:
        return wN
    name = str(np.asarray(nominal.joint_names)[ok][j])
    if w_need > cap:
        reach = a_N[ok][j] / (cap ** 2 + omega_d ** 2)
        notes.append(f"the self-motion hold needs ω_N = {w_need:.3g} rad/s for joint {name!r} to stay within half "
                     f"its room to its limits ({room[ok][j]:.3g}) under the declared disturbance; at most "
                     f"{NULL_TS_MAX:g}/T_s = {cap:.3g} rad/s here, where it may move {reach:.3g} (THEORY §10c)")
        return cap
    notes.append(f"self-motion held at ω_N = {w_need:.3g} rad/s (not {wN:.3g}): joint {name!r} stays within half its "
                 f"room to its limits ({room[ok][j]:.3g}) under the declared disturbance")
    return w_need


def delay_feedback(Ts: float, D_bar, delta):
    """c = T_s D̄ · 2(1 − δ)/(1 + δ): how strongly PP-ASTDO's one-sample-late estimate feeds the error back
    into s (THEORY §10c). D ∝ r = T'(z)/ρ, so D̂ = D_{k−1} misses T_s D T''/T'² ε̇; at z = 0,
    |T''|/T'² = 2(1 − δ)/(1 + δ). The s–ε loop ṡ = −Ks + cε̇, ε̇ = s − λε is stable iff K + λ > c."""
    delta = np.asarray(delta, float)
    return Ts * np.asarray(D_bar, float) * 2.0 * (1.0 - delta) / (1.0 + delta)


def _rules(pb: Problem, b: Bounds, name: str) -> tuple[SizedGains, np.ndarray]:
    """Step 3 of THEORY §10c: the gains of controller ``name`` from the bounds, and the λ it needs (PP-ASTDO's with
    its estimate ``pb.late`` later than the sample, which its residual and the late estimate's feedback take with
    T_s)."""
    Ts, m = pb.Ts, b.m
    D_bar, L_bar, eps_room, lam0 = b.D_bar, b.L_bar, b.eps_room, b.lam0
    lam_max = LAMBDA_TS_MAX / Ts
    common = dict(null_damping=2 * b.wN, null_stiffness=b.wN * b.wN) if b.n > m else {}
    need = np.zeros(m)
    notes = list(b.notes)
    if name == "PPSMC":
        eta = 1.5 * D_bar
        # s ≈ T_s D̄ inside the layer φ = η T_s: ε ≈ T_s D̄ / λ within half the room
        need = np.maximum(b.lam_kin, 2.0 * Ts * D_bar / eps_room)
        lam = np.clip(np.maximum(lam0, need), lam0, lam_max)
        gains = dict(lam=lam, K=lam, eta=eta, phi=eta * Ts, **common)
    elif name == "PPASTDO":
        eps_b = 1.0
        alpha = np.maximum(1.2 * L_bar / (2.0 * eps_b), 1.5 * np.sqrt(L_bar))
        # one-sample-delayed estimate: s ≈ T_s L̄ / K, ε ≈ s/λ; with K = λ, λ ≥ √(T_s L̄ / room); a residual
        # lateness (Problem.late, §10d) adds to the sample
        T_late = Ts + pb.late
        need = np.maximum(b.lam_kin, np.sqrt(2.0 * T_late * L_bar / eps_room))
        lam = np.clip(np.maximum(lam0, need), lam0, lam_max)
        # and the late estimate's feedback through r(z): K + λ > c (delay_feedback)
        c = delay_feedback(T_late, D_bar, b.delta)
        if pb.late > 0:
            notes.append(f"sized for a cancellation {pb.late * 1e3:.3g} ms later than the sample (THEORY §10d)")
        K = np.maximum(lam, c - lam)
        over = K > lam_max  # K at its limit: λ takes the rest of c, as far as it can
        lam = np.where(over, np.minimum(lam_max, np.maximum(lam, c - lam_max)), lam)
        K = np.minimum(K, lam_max)
        need = np.maximum(need, 0.5 * c)  # K + λ ≥ c with both ≤ λ_max ⟺ c/2 ≤ λ_max
        gains = dict(lam=lam, K=K, alpha0=alpha, alpha_min=alpha, omega=alpha * b.l_rate, gamma=2.0,
                     mu=np.maximum(Ts * Ts * L_bar, 1e-9), eps_beta=eps_b, eta_alpha=alpha * b.l_rate, **common)
    elif name == "SuperTwisting":
        k2 = 1.2 * L_bar
        need = np.maximum(b.lam_kin, 2.0 * Ts * D_bar / eps_room)
        lam = np.clip(np.maximum(lam0, need), lam0, lam_max)
        gains = dict(lam=lam, K=lam, k1=1.5 * np.sqrt(k2), k2=k2, **common)
    elif name == "GJMComputedTorque":
        wn = 0.02 / Ts
        gains = dict(lam=np.full(m, lam0), Kp=np.full(m, wn * wn), Kd=np.full(m, 2.0 * wn), **common)
        notes.append("no funnel in its law: sized for bandwidth 0.02/T_s, not for the funnel")
    else:  # TaskSMC
        lt = 0.01 / Ts
        eta = 1.5 * D_bar / b.r  # in task-acceleration units
        gains = dict(lam=np.full(m, lam0), lam_task=np.full(m, lt), K=np.full(m, lt), eta=eta, phi=eta * Ts,
                     **common)
        notes.append("no funnel in its law: η covers the disturbance in task units")
    gains.update(pb.fixed)
    return SizedGains(name, gains, D_bar, L_bar, notes=notes), need


def _ts_estimate(Ts: float, need, ts_power: float) -> float:
    """The T_s at which the λ needed meets the sampled loop's limit 0.2/T_s, from need/λ_max ∝ T_s^ts_power
    (the start of the search for the T_s a refusal names, THEORY §10c)."""
    worst = float(np.max(np.asarray(need) / (LAMBDA_TS_MAX / Ts)))
    return Ts * worst ** (-1.0 / ts_power)


#: how need/λ_max grows with T_s and falls with ρ∞ (D ∝ r ∝ 1/ρ∞), per controller: (T_s power, ρ∞ power)
_POWERS = {"PPSMC": (2.0, 1.0), "PPASTDO": (1.5, 0.5), "SuperTwisting": (2.0, 1.0)}
