"""Auto gains sized, verified in simulation, and the advice a refusal gives (THEORY §10c, steps 4–5):
:func:`size_gains`, the entry point, over :mod:`ffsm.sim.sizing`'s bounds and rules.

The bounds of :mod:`ffsm.sim.sizing` are estimates along one nominal run; what they promise is checked
here before anything is accepted. The sized gains of a funnel law are run on *stressed corners*: the
nominal model at the corners of the declared uncertainty widened by ``STRESS`` (1.2×), with the declared
disturbance ``STRESS`` times as large and phased so that its peak, in the direction that moves the most
demanding task component, falls in the funnel's steady phase, once with each sign. Every run must keep
a funnel margin of at least ``MARGIN_FRACTION`` δ (a quarter of the tight side) on every component;
where it does not, λ and K are raised on the thin components (×1.5, at most 0.2/T_s) and the runs
repeated. A controller is accepted only when every run keeps that margin; otherwise it is refused, and
the T_s and ρ∞ a refusal names are found by redoing the whole sizing and verification at each
candidate, so that a number it names is one at which the same procedure accepts the controller. A refusal whose
run saturated the actuators and keeps δ/4 with their limits lifted is a refusal at the torque limits (THEORY
§10e): it names the torque that run would need per joint and the edits of the scenario that, sized and verified
again under the limits, are accepted (:func:`torque_advice`).
"""

from __future__ import annotations

import math

import numpy as np

from .._forked import in_order
from ..control import CONTROLLERS
from ..control.funnel import Funnel
from ..control.task import Task
from ..control.trajectory import Trajectory
from ..errors import ControlError
from ..model.model import Model
from .capture import Capture
from .sizing import (
    _POWERS,
    LAMBDA_TS_MAX,
    NULL_TS_MAX,
    SIZABLE,
    Bounds,
    Problem,
    SizedGains,
    TargetRange,
    Uncertainty,
    Verification,
    _bounds,
    _compact,
    _corners,
    _rules,
    _ts_estimate,
    delay_feedback,
    joint_limits,
)
from .world import Disturbance, Sinusoid

STRESS = 1.2  # the verification's uncertainty and disturbance, relative to the declared ones
FEATURE_STRESS = 0.2  # the plant features' stress: stiffness, bandwidth, rate limit ×0.8, friction ×1.2
MARGIN_FRACTION = 0.25  # the margin every verification run must keep, in units of δ
RAISE = 1.5  # λ and K grow by this on a component whose margin was thin...
RAISE_ROUNDS = 4  # ...at most this many times
SEARCH_FLOOR = 0.1  # the T_s search goes down to a tenth of the scenario's T_s


def _say(progress, line: str) -> None:
    if progress is not None:
        progress(line)


def stressed(unc: Uncertainty) -> Uncertainty:
    """The declared relative errors widened by STRESS (each below 0.95, so that no factor reaches 0)."""
    return Uncertainty(*(min(STRESS * x, 0.95) for x in (unc.mass, unc.inertia, unc.length)))


def steady_start(funnel: Funnel) -> float:
    """When every component's ρ is within 10 % of ρ∞: (ρ0 − ρ∞) e^{−lt} ≤ 0.1 ρ∞."""
    f = funnel
    return float(np.max(np.log(10.0 * (f.rho0 - f.rho_inf) / f.rho_inf) / f.l))


def _scaled(sin, size: int):
    """A declared sinusoid STRESS times as large (a callable that is not a Sinusoid is kept as it is)."""
    if not isinstance(sin, Sinusoid):
        return sin
    return Sinusoid(np.broadcast_to(np.asarray(sin.amplitude, float), (size,)) * STRESS, sin.omega, sin.phase)


def _stiffness(features, names: list[str]) -> np.ndarray:
    """The flexible joints' declared stiffness, one per flexible joint (``features.flexible_parameters``)."""
    from .features import flexible_parameters

    return flexible_parameters(features.joints, names, features.where)[1]


def _scaled_friction(features, names: list[str], k: float):
    """The declared friction with its Coulomb, static and viscous terms ×k (each at most its field's range), the
    Stribeck velocity and the smoothing as declared, per joint."""
    from dataclasses import replace

    from .features import RANGES, friction_rows

    rows = friction_rows(features.friction, names, features.where)
    top = {key: RANGES[f"friction.{key}"][1] for key in ("coulomb", "static", "viscous")}
    return replace(features.friction, coulomb=np.minimum(k * rows[:, 0], top["coulomb"]).tolist(),
                   static=np.minimum(k * rows[:, 1], top["static"]).tolist(), stribeck_velocity=rows[:, 2].tolist(),
                   viscous=np.minimum(k * rows[:, 3], top["viscous"]).tolist(), smoothing=rows[:, 4].tolist())


def stressed_features(features, plant: Model, Ts: float):
    """(features, what was stressed) of the verification runs (THEORY §10c step 4, §12b): the declared
    [plant.*] features made worse by what a declared value may be off by — each flexible joint's stiffness
    and the actuators' bandwidth and rate limit ×(1 − FEATURE_STRESS), the friction's Coulomb, static and
    viscous terms ×(1 + FEATURE_STRESS), every declared delay one sample longer (a delay in seconds rounded
    up to whole samples of ``Ts`` first, so that the same features can be verified at another T_s). The
    rotors' inertia, the damping, the smoothing and the actuators' saturation (a motor's rating, THEORY §12b)
    stay as declared. (None, "") when none is declared for ``plant``."""
    from dataclasses import replace

    from .features import saturation_limits

    if features is None or not features.declared_for(plant):
        return None, ""
    names = plant.joint_names
    w, down, up = features.where, 1.0 - FEATURE_STRESS, 1.0 + FEATURE_STRESS
    out, said = features, []
    if features.joints is not None:
        out = replace(out, joints=replace(features.joints, stiffness=(down * _stiffness(features, names)).tolist()))
        said.append(f"stiffness ×{down:g}")
    if features.friction is not None:
        out = replace(out, friction=_scaled_friction(features, names, up))
        said.append(f"friction ×{up:g}")
    lat = features.latency
    if lat is not None:
        keys = ("encoders", "base", "tool", "compute")
        longer = {k: (math.ceil(getattr(lat, k) / Ts - 1e-9) + 1) * Ts if getattr(lat, k) > 0 else 0.0 for k in keys}
        if any(longer.values()):
            out = replace(out, latency=replace(lat, **longer))
            said.append("delays " + ", ".join(f"{k} {round(longer[k] / Ts)}" for k in keys if longer[k]) + " samples")
    act = features.actuators
    if act is not None and (act.bandwidth is not None or act.rate_limit is not None):
        out = replace(out, actuators=replace(
            act, bandwidth=None if act.bandwidth is None else down * act.bandwidth,
            rate_limit=None if act.rate_limit is None else down * act.rate_limit))
        said.append(" and ".join(x for x, v in (("bandwidth", act.bandwidth), ("rate limit", act.rate_limit))
                                 if v is not None) + f" ×{down:g}")
    if np.isfinite(saturation_limits(act, plant, w)).any():
        said.append("torque limits as declared")
    return out, ", ".join(said)


def residual_lateness(pb: Problem) -> float:
    """T_r (s): how much later than the one sample of the rigid model's bounds PP-ASTDO's cancellation still
    reaches the arm on the verification's plant, past what the controller knows (THEORY §10d, "What the sizing
    takes of it"). A known lag's lead removes 1/ω̂_b of the plant's 1/ω_b (stressed: the bandwidth ×0.8), leaving
    |1/ω_b − 1/ω̂_b|; a known delay's prediction carries d̂ samples of the plant's d (stressed: each declared delay
    one sample longer), leaving |d − d̂| T_s. Zero where the controller knows neither (the bounds stay the rigid
    model's, as without a knows table)."""
    known_bw, known_d = pb.fixed.get("actuator_bandwidth"), pb.fixed.get("delay_samples")
    if known_bw is None and known_d is None:
        return 0.0
    feats, _ = stressed_features(pb.features, pb.nominal, pb.Ts)
    late = 0.0
    if known_bw is not None:
        bw = None if feats is None or feats.actuators is None else feats.actuators.bandwidth
        plant_lag = 0.0 if bw is None else 1.0 / (2.0 * math.pi * bw)
        late += abs(plant_lag - 1.0 / (2.0 * math.pi * float(known_bw)))
    if known_d is not None:
        d = 0 if feats is None or feats.latency is None else feats.latency.loop_samples(pb.Ts)
        late += abs(d - int(known_d)) * pb.Ts
    return late


def worst_phase(pb: Problem, b: Bounds, k_crit: int) -> list[tuple[str, Disturbance | None]]:
    """The verification's disturbances: the declared joint-torque sinusoid STRESS times as large, phased so
    that at t* — the sample of the steady phase where it moves component ``k_crit`` most — every joint's
    torque is at its peak in the direction that moves k_crit (sign(SΠA_t) of that row), once with each sign.
    A disturbance that is not a sinusoid is used as declared."""
    d, n = pb.disturbance, pb.nominal.n
    if d is None or (d.joint_torque is None and d.base_wrench is None):
        return [("no disturbance", None)]
    wrench = _scaled(d.base_wrench, 6)
    jt = d.joint_torque
    if not isinstance(jt, Sinusoid):
        return [("the declared disturbance", Disturbance(jt, wrench))]
    amp = np.broadcast_to(np.abs(np.asarray(jt.amplitude, float)), (n,)) * STRESS
    omega = np.broadcast_to(np.asarray(jt.omega, float), (n,)).copy()
    t0 = min(steady_start(pb.funnel.for_task(pb.task.m)), 0.5 * pb.horizon)
    rows = np.flatnonzero(b.times >= t0)
    if rows.size == 0:
        rows = np.arange(len(b.times))
    k = rows[int(np.argmax(np.abs(b.SPA[rows, k_crit]) @ amp))]
    t_star = float(b.times[k])
    direction = np.where(b.SPA[k, k_crit] >= 0.0, 1.0, -1.0)
    out = []
    for sign, word in ((1.0, "+"), (-1.0, "−")):
        phase = sign * direction * 0.5 * math.pi - omega * t_star
        out.append((f"disturbance ×{STRESS:g} peaking ({word}) at t = {t_star:.3g} s",
                    Disturbance(Sinusoid(amp, omega, phase), wrench)))
    return out


def verification_runs(pb: Problem, b: Bounds, k_crit: int):
    """(label, plant, disturbance) of every verification run: the stressed corners × the worst phases."""
    unc = stressed(pb.uncertainty)
    plants = _corners(pb.nominal, unc)
    labels = _corner_labels(unc)
    if not plants:
        plants, labels = [pb.nominal], ["nominal plant"]
    phases = worst_phase(pb, b, k_crit)
    return [(f"{lab}, {dl}", p, d) for p, lab in zip(plants, labels, strict=True) for dl, d in phases]


def _corner_labels(unc: Uncertainty) -> list[str]:
    """The names of the corners :func:`ffsm.sim.sizing._corners` builds, in its order."""
    out = []
    for sm, si, sl in ((1, 1, 1), (-1, -1, -1), (1, -1, 1), (-1, 1, -1)):
        parts = [f"{name} ×{1 + s * x:.4g}" for name, s, x in
                 (("mass", sm, unc.mass), ("inertia", si, unc.inertia), ("length", sl, unc.length)) if x]
        if parts:
            out.append(", ".join(parts))
    return out


def run_one(pb: Problem, name: str, gains: dict, plant, disturbance, features=None) -> Verification:
    """One verification run: the smallest margin of each component (the violation's where it left);
    ``features``: the true plant's (stressed) features."""
    from .simulate import computed, simulate

    ctrl = CONTROLLERS[name](pb.nominal, pb.task, pb.funnel, tau_max=pb.tau_max, **gains)
    ds = computed(simulate(plant, ctrl, pb.trajectory_of(plant), horizon=pb.horizon, Ts=pb.Ts, theta0=pb.theta0,
                           disturbance=disturbance, capture=pb.capture, features=features, sensors=pb.sensors,
                           seed=pb.seed, **pb.initial))
    m = pb.task.m
    marg = ds.margin.values
    margin = np.nanmin(marg, axis=0) if marg.shape[0] else np.full(m, -1.0)
    margin = np.where(np.isfinite(margin), margin, -1.0)
    status = ds.attrs["status"]
    lo, hi = joint_limits(pb.nominal)
    th = ds.q.values[:, 7:]
    past = np.zeros(pb.nominal.n) if not th.shape[0] else np.maximum(lo - th.min(axis=0), th.max(axis=0) - hi)
    got = ds["tau_delivered"].values if "tau_delivered" in ds else ds.tau.values  # what the plant received
    peak = np.abs(got).max(axis=0) if got.shape[0] else np.zeros(pb.nominal.n)
    sat = int(ds.attrs.get("actuator_saturated_rows", 0))
    if status != "ok":
        k = ds.attrs.get("violation_component")
        names = list(pb.task.names)
        vm = ds.attrs.get("violation_margin")
        if k in names:
            margin[names.index(k)] = min(margin[names.index(k)], -1e-9 if vm is None else float(vm))
        else:
            margin[:] = np.minimum(margin, -1e-9)
    return Verification("", margin, status, np.maximum(past, 0.0), peak, sat)


def limits_lifted(features, plant: Model):
    """The features with the actuators' saturation lifted (``tau_max = "none"``), the rest as they are; None when
    nothing else is declared (THEORY §10e: the run a torque refusal compares with)."""
    from dataclasses import replace

    if features is None or features.actuators is None:
        return features
    out = replace(features, actuators=replace(features.actuators, tau_max="none"))
    return out if out.declared_for(plant) else None


def torque_limits(features, plant: Model) -> np.ndarray:
    """τ_max per joint of the (stressed) features' actuators (inf: none; all inf without features)."""
    from .features import saturation_limits

    if features is None:
        return np.full(plant.n, np.inf)
    return saturation_limits(features.actuators, plant, features.where)


def _torque_short(pb: Problem, name: str, gains: dict, v: Verification, plant, dist, features, req,
                  sg: SizedGains) -> bool:
    """The verification run ``v`` that refused the final ``gains``, if it saturated: run it again with the limits
    lifted; when that keeps the required margin, the torque limits are what it failed on (THEORY §10e): say so in
    ``sg.torque`` and return True."""
    from .sizing import TorqueShortfall

    if v.saturated == 0:  # it never reached a limit (or none is declared)
        return False
    lim = torque_limits(features, pb.nominal)
    free = run_one(pb, name, gains, plant, dist, limits_lifted(features, pb.nominal))
    if np.any(free.margin < req):
        return False
    sg.torque = TorqueShortfall(v.label, list(pb.nominal.joint_names), lim, free.peak_tau,
                                float(np.min(v.margin)), float(np.min(free.margin)))
    return True


def verify_and_raise(pb: Problem, b: Bounds, sg: SizedGains, progress=None) -> None:
    """Run sg's gains on the verification runs; raise λ and K where a margin is thin; set sg.feasible."""
    name, m = sg.controller, b.m
    lam_max = LAMBDA_TS_MAX / pb.Ts
    req = MARGIN_FRACTION * np.broadcast_to(b.delta, (m,))
    sg.margin_required = req
    k_crit = int(np.argmax(sg.need)) if sg.need is not None else 0
    runs = verification_runs(pb, b, k_crit)
    features, sg.plant_stress = stressed_features(pb.features, pb.nominal, pb.Ts)
    gains = {k: (np.array(v, float) if np.ndim(v) else v) for k, v in sg.gains.items()}
    for g in ("lam", "K"):
        if g in gains and not np.ndim(gains[g]):
            gains[g] = np.full(m, float(gains[g]))
    raisable = [g for g in ("lam", "K") if g in gains and g not in pb.fixed]
    for rnd in range(RAISE_ROUNDS + 1):
        results, thin = [], np.zeros(m, bool)
        # the round's runs are independent: on every core, taken in order (ffsm._forked), as the plain loop would
        _say(progress, f"verifying {name}'s gains (round {rnd + 1}): {len(runs)} run{'s' * (len(runs) != 1)}")
        order = in_order(lambda i, runs=runs: run_one(pb, name, gains, runs[i][1], runs[i][2], features), len(runs))
        for i, v in enumerate(order):
            label = runs[i][0]
            _say(progress, f"verifying {name}'s gains (round {rnd + 1}): run {i + 1}/{len(runs)}, {label}")
            v.label = label
            results.append(v)
            thin |= v.margin < req
            if thin.any():  # the next round starts with the run that found it
                order.close()
                runs.insert(0, runs.pop(i))
                break
        sg.gains, sg.verification = gains, results
        past = np.max([v.past_limits for v in results], axis=0)
        if not thin.any() and np.any(past > 1e-6) and b.n > m and rnd < RAISE_ROUNDS:
            if _raise_null(pb, gains, past, results, sg):
                continue
        if not thin.any():
            sg.feasible = True
            _note_saturation(results, sg)
            if not sg.analytic_feasible:
                sg.notes.append(f"the bounds ask λ up to {float(np.max(sg.need)):.3g} > 0.2/T_s = {lam_max:.3g}; "
                                "the gains clipped there kept the funnel on every verification run")
            break
        worst = results[-1]
        room = [g for g in raisable if np.any(gains[g][thin] < lam_max * (1 - 1e-12))]
        if not room or rnd == RAISE_ROUNDS:
            sg.feasible = False
            # the limits what it failed on? (the thin run, moved to the front of the runs above)
            _torque_short(pb, name, gains, worst, runs[0][1], runs[0][2], features, req, sg)
            break
        comps = [pb.task.names[k] for k in np.flatnonzero(thin)]
        for g in room:
            gains[g] = np.where(thin, np.minimum(gains[g] * RAISE, lam_max), gains[g])
        sg.notes.append(f"raised {' and '.join(room)} ×{RAISE:g} on {', '.join(comps)}: the margin fell to "
                        f"{float(np.min(worst.margin)):.3g} on the verification run '{worst.label}'")


def _note_saturation(results: list[Verification], sg: SizedGains) -> None:
    """Accepted gains whose verification runs saturated the actuators: a note says on how many samples, and the
    largest |τ| per joint beside the limits (THEORY §10e: kept under the limits, not within them)."""
    hit = [v for v in results if v.saturated]
    if not hit:
        return
    peak = np.max([v.peak_tau for v in results], axis=0)
    sg.notes.append(f"the delivered torque sat at the actuators' limits on {sum(v.saturated for v in hit)} samples of "
                    f"{len(hit)} of the {len(results)} verification runs (peak |τ| per joint {_compact(peak)} N·m); "
                    "the funnel kept δ/4 with it (THEORY §10e)")


def _raise_null(pb: Problem, gains: dict, past, results, sg: SizedGains) -> bool:
    """A verification run took a joint past its stated limits: hold the self-motion faster (ω_N ×1.5, at
    most NULL_TS_MAX/T_s) and say so; False when it cannot be raised (then a note says what remains)."""
    j = int(np.argmax(past))
    name = pb.nominal.joint_names[j]
    cap = NULL_TS_MAX / pb.Ts
    wN = 0.5 * float(np.max(gains.get("null_damping", 0.0)))
    if "null_damping" in pb.fixed or "null_stiffness" in pb.fixed or wN >= cap * (1 - 1e-12):
        sg.notes.append(f"joint {name!r} went {past[j]:.3g} past its stated limits on a verification run, with the "
                        f"self-motion held at ω_N = {wN:.3g} rad/s (at most {cap:.3g}): the task or the disturbance "
                        "moves it there")
        return False
    w = min(RAISE * wN, cap)
    gains["null_damping"], gains["null_stiffness"] = 2.0 * w, w * w
    sg.notes.append(f"self-motion held faster, ω_N {wN:.3g} → {w:.3g} rad/s: joint {name!r} went {past[j]:.3g} past "
                    "its stated limits on a verification run")
    return True


def two_digits(x: float, up: bool) -> float:
    """x to two significant digits, rounded in the safe direction; the float a user types for it."""
    e = math.floor(math.log10(x)) - 1
    mant = x / 10.0 ** e
    mant = math.ceil(mant - 1e-9) if up else math.floor(mant + 1e-9)
    return float(f"{mant * 10.0 ** e:.2g}")


def _passes(pb: Problem, name: str) -> bool:
    return size_one(pb, name, verify=True).feasible


def _verified(pb: Problem, b: Bounds, name: str, progress=None) -> SizedGains | None:
    """The sizing's rules and verification on bounds already found (features do not change them: the nominal
    run is of the rigid model); None when the plant cannot be run (its features ask for more substeps than
    allowed)."""
    sg, need = _rules(pb, b, name)
    sg.need, sg.analytic_feasible = need, bool(np.all(need <= LAMBDA_TS_MAX / pb.Ts))
    try:
        verify_and_raise(pb, b, sg, progress=progress)
    except ControlError:
        return None
    return sg


#: the feature advice's search: factors tried, in this order, on the declared value, then REFINE bisections
_UP = tuple(2.0 ** k for k in range(1, 11))  # stiffness, bandwidth, rate limit: ×2 … ×1024
_DOWN = tuple(0.5 ** k for k in range(1, 7))  # friction: ×1/2 … ×1/64
REFINE = 2


def _first_accepted(try_factor, factors, up: bool):
    """The label of the accepted candidate closest to the declared value: the first factor of ``factors``
    that ``try_factor(k) → (accepted, label)`` accepts, then REFINE geometric bisections between it and the
    last refused one (factors rounded to two digits away from the declared value, ``up`` for factors > 1);
    None when none is accepted. ``try_factor`` returns (None, None) where the search must stop."""
    bad, good, label = 1.0, None, None
    for k in factors:
        ok, lab = try_factor(k)
        if ok is None:
            return None
        if ok:
            good, label = k, lab
            break
        bad = k
    for _ in range(REFINE if good is not None else 0):
        mid = two_digits(math.sqrt(bad * good), up=up)
        if not min(bad, good) < mid < max(bad, good):
            break
        ok, lab = try_factor(mid)
        if ok:
            good, label = mid, lab
        else:
            bad = mid
    return label


def feature_advice(pb: Problem, sg: SizedGains, progress=None) -> None:
    """For a controller refused on a plant with declared features (THEORY §10c step 5, §12b): the values of each
    declared feature, the others as declared, at which the same sizing and verification accept it, and the
    other funnel laws that keep the funnel on this plant. Each value named was itself accepted: the largest
    delay of each group (in whole samples), the smallest actuator bandwidth and rate limit and the smallest
    joint stiffness (as a factor on the declared ones, rounded up to two digits), the largest friction (as a
    factor, rounded down). Stored in ``sg.feature_advice``."""
    from dataclasses import replace

    from .features import flexible_parameters

    f, name, names = pb.features, sg.controller, pb.nominal.joint_names
    if f is None or not f.declared_for(pb.nominal):
        return
    b = _bounds(pb)

    def passes(features, what, **fixed):
        _say(progress, f"{name} refused on the declared plant: verifying with {what}")
        v = _verified(pb.at(features=features, fixed={**pb.fixed, **fixed}), b, name)
        return v is not None and v.feasible

    out = []
    lat = f.latency
    if lat is not None:
        for key in ("encoders", "base", "tool", "compute"):
            d = math.ceil(getattr(lat, key) / pb.Ts - 1e-9)
            good, lo, hi = None, 0, d - 1  # the largest passing delay below the declared one, by bisection
            while lo <= hi:
                mid = (lo + hi) // 2
                cand = replace(lat, **{key: mid * pb.Ts})
                # a controller told to know the plant's delay ("plant", THEORY §10d) knows the candidate's
                belief = {"delay_samples": cand.loop_samples(pb.Ts)} if "delay" in pb.knows_plant else {}
                if passes(replace(f, latency=cand), f"latency.{key} = {mid} samples", **belief):
                    good, lo = mid, mid + 1
                else:
                    hi = mid - 1
            if good == 0:
                out.append(f"no latency.{key} (declared {d} samples; 1 is refused) keeps it")
            elif good is not None:
                out.append(f"latency.{key} ≤ {good * pb.Ts:g} s ({good} samples; declared {d}) keeps it")
    act = f.actuators
    for key, unit in (("bandwidth", "Hz"), ("rate_limit", "N·m/s")):
        x = None if act is None else getattr(act, key)
        if x is None:
            continue

        def faster(k, key=key, unit=unit, x=x):
            cand = two_digits(x * k, up=True)
            if key == "bandwidth" and cand * pb.Ts > 1.0:  # a lag shorter than a sample: beyond what is searched
                return None, None
            # a controller told to know the plant's bandwidth ("plant", THEORY §10d) knows the candidate's
            belief = {"actuator_bandwidth": cand} if key == "bandwidth" and "actuator_bandwidth" in pb.knows_plant \
                else {}
            return (passes(replace(f, actuators=replace(act, **{key: cand})), f"actuators.{key} = {cand:g} {unit}",
                           **belief),
                    f"actuators.{key} ≥ {cand:g} {unit} (declared {x:g}) keeps it")

        if (said := _first_accepted(faster, _UP, up=True)) is not None:
            out.append(said)
    if f.joints is not None:
        fj, K = f.joints, _stiffness(f, names)

        def stiffer(k):
            cand = [two_digits(x * k, up=True) for x in K]
            # a controller told to know the plant's stiffness ("plant", THEORY §10d) knows the candidate's
            belief = {}
            if "stiffness" in pb.knows_plant:
                known = np.zeros(len(names))
                known[flexible_parameters(fj, names, f.where)[0]] = cand
                belief = {"drive_stiffness": known}
            return (passes(replace(f, joints=replace(fj, stiffness=cand)), f"joints {k:g}× stiffer", **belief),
                    f"joints {k:g}× stiffer (joints.stiffness = [{', '.join(f'{x:g}' for x in cand)}] N·m/rad) "
                    "keep it")

        if (said := _first_accepted(stiffer, _UP, up=True)) is not None:
            out.append(said)
    if f.friction is not None:
        def lighter(k):
            return (passes(replace(f, friction=_scaled_friction(f, names, k)), f"friction ×{k:g}"),
                    f"friction ×{k:g} of the declared (Coulomb, static and viscous) keeps it")

        if (said := _first_accepted(lighter, _DOWN, up=False)) is not None:
            out.append(said)
    for other in FUNNEL_LAWS:
        if other == name:
            continue
        _say(progress, f"{name} refused on the declared plant: sizing and verifying {other} on it")
        v = _verified(pb, b, other)
        if v is not None and v.feasible:
            out.append(f"{other} keeps it (auto gains, smallest margin {float(np.min(v.verified_margin)):.3g} on "
                       "its verification runs)")
    sg.feature_advice = out


#: the torque advice's search (THEORY §10e): factors on the declared value, in this order, then REFINE bisections
_LONGER = (2.0, 4.0, 8.0)  # the motion's duration (a circle's period)
_WIDER = (2.0, 4.0, 8.0)  # rho0
_SLOWER = (0.5, 0.25, 0.125, 0.0625)  # l
_SMALLER = (0.5, 0.25, 0.125)  # the motion's size, the initial error
ORIENTATION_RHO_MAX = 0.57  # an orientation funnel stays below 1/√3 (THEORY §6)


def _list(x) -> str:
    x = np.atleast_1d(x)
    return f"{x[0]:g}" if np.all(x == x[0]) else "[" + ", ".join(f"{v:g}" for v in x) + "]"


def torque_advice(pb: Problem, sg: SizedGains, progress=None) -> None:
    """For a controller refused at the actuators' torque limits (``sg.torque``, THEORY §10e): the edits of the
    scenario at which the whole sizing and verification, under the same limits, accept it — a longer motion (a
    point-to-point's duration with the horizon keeping the time after it, a circle's period), a smaller motion, a
    smaller initial error (``pb.motion_edit``), a wider ρ0, a slower l, each alone as the first of a few factors
    then REFINE bisections (each value rounded to two digits away from the declared one), and the controller told
    the limits (its own ``tau_max`` at the plant's, so that what it predicts with is what the motors give). Each
    edit named was itself accepted. Stored in ``sg.torque_advice``."""
    name, f = sg.controller, pb.funnel.for_task(pb.task.m)

    def passes(p: Problem, what: str) -> bool:
        _say(progress, f"{name} refused at the torque limits: re-sizing and verifying with {what}")
        try:
            return size_one(p, name, verify=True).feasible
        except ControlError:  # its nominal run cannot start, or its plant cannot be run
            return False

    out = []
    for what, factors, up in (("longer", _LONGER, True), ("smaller", _SMALLER, False),
                              ("initial_error", _SMALLER, False)):
        if pb.motion_edit is None:
            break

        def edited(k, what=what):
            e = pb.motion_edit(what, k)
            if e is None:
                return None, None
            changes, said = e
            return passes(pb.at(**changes), said), f"{said} keeps it"

        if (said := _first_accepted(edited, factors, up=up)) is not None:
            out.append(said)
    orient = np.array([c.startswith("r") for c in pb.task.names])

    def wider(k):
        rho0 = np.array([min(two_digits(x * k, up=True), ORIENTATION_RHO_MAX) if o else two_digits(x * k, up=True)
                         for x, o in zip(f.rho0, orient, strict=True)])
        if not np.any(rho0 > f.rho0):
            return None, None
        said = f"funnel.rho0 = {_list(rho0)} (declared {_list(f.rho0)})"
        return passes(pb.at(funnel=Funnel(rho0, f.rho_inf, f.l, f.delta)), said), f"{said} keeps it"

    def slower(k):
        l_rate = np.array([two_digits(x * k, up=False) for x in f.l])
        said = f"funnel.l = {_list(l_rate)} (declared {_list(f.l)})"
        return passes(pb.at(funnel=Funnel(f.rho0, f.rho_inf, l_rate, f.delta)), said), f"{said} keeps it"

    for fn, factors, up in ((wider, _WIDER, True), (slower, _SLOWER, False)):
        if (said := _first_accepted(fn, factors, up=up)) is not None:
            out.append(said)
    lim = torque_limits(pb.features, pb.nominal)  # the declared ones (the verification keeps them as declared)
    if pb.tau_max is None and np.all(np.isfinite(lim)):
        said = f"controllers.{name}.tau_max = {_list(lim)}"
        _say(progress, f"{name} refused at the torque limits: verifying with {said}")
        v = _verified(pb.at(tau_max=lim.tolist()), _bounds(pb), name)
        if v is not None and v.feasible:
            out.append(f"{said} (the controller told the limits: it predicts with the torque the motors give) "
                       "keeps it")
    sg.torque_advice = out


def search_advice(pb: Problem, sg: SizedGains, progress=None) -> None:
    """For a refused controller: the largest T_s (two significant digits, rounded down) and the smallest ρ∞
    (rounded up) found at which the whole sizing and verification accept it (THEORY §10c)."""
    name = sg.controller
    ts_power, rho_power = _POWERS[name]
    lam_max = LAMBDA_TS_MAX / pb.Ts
    # T_s: from the bounds' estimate (or half this T_s) down by halves, then two bisection steps
    est = _ts_estimate(pb.Ts, sg.need, ts_power) if not sg.analytic_feasible else 0.5 * pb.Ts
    cand, good, bad = two_digits(min(est, 0.7 * pb.Ts), up=False), None, pb.Ts
    while cand >= SEARCH_FLOOR * pb.Ts:
        _say(progress, f"{name} refused at T_s = {pb.Ts:g} s: re-sizing and verifying at T_s = {cand:g} s")
        if _passes(pb.at(Ts=cand), name):
            good = cand
            break
        bad, cand = cand, two_digits(0.5 * cand, up=False)
    for _ in range(2 if good is not None else 0):
        mid = two_digits(math.sqrt(good * bad), up=False)
        if not good < mid < bad:
            break
        _say(progress, f"{name}: refining the T_s it needs, trying {mid:g} s")
        if _passes(pb.at(Ts=mid), name):
            good = mid
        else:
            bad = mid
    sg.Ts_needed = good
    sg.Ts_refused = bad if good is not None else None  # the smallest refused T_s above it
    # ρ∞ at this T_s: the components the bounds or the verification found short, by a common factor
    f = pb.funnel.for_task(pb.task.m)
    short = np.asarray(sg.need) > lam_max
    if sg.verification:
        short |= sg.verification[-1].margin < sg.margin_required
    if not short.any():
        short[:] = True
    need = np.asarray(sg.need, float)
    # need/λ_max falls as ρ∞^(−power): PP-ASTDO's √(T_s L̄) term as ρ∞^½, its late-estimate term c/2 ∝ D̄ as ρ∞
    power = np.full(need.shape, rho_power)
    if name == "PPASTDO":
        power = np.where(need <= 0.5 * delay_feedback(pb.Ts, sg.D_bar, f.delta) * (1 + 1e-9), 1.0, power)
    over = short & (need > lam_max)
    factor = float(np.max((need[over] / lam_max) ** (1.0 / power[over]))) if over.any() else 1.5
    factor = max(factor, 1.2)
    cap = float(np.min((0.95 * f.rho0 / f.rho_inf)[short]))  # every short component stays below its ρ0

    def funnel_at(k):
        rho = np.where(short, [min(two_digits(x * k, up=True), two_digits(0.95 * r0, up=False))
                               for x, r0 in zip(f.rho_inf, f.rho0, strict=True)], f.rho_inf)
        return rho, (None if np.any(rho >= f.rho0) or np.all(rho <= f.rho_inf) else Funnel(f.rho0, rho, f.l, f.delta))

    good_rho, bad_k, good_k = None, 1.0, None
    factor = min(factor, cap)
    for _ in range(6):
        rho, fun = funnel_at(factor)
        if fun is None:
            break
        _say(progress, f"{name}: re-sizing and verifying at rho_inf = [{', '.join(f'{x:g}' for x in rho)}]")
        if _passes(pb.at(funnel=fun), name):
            good_rho, good_k = rho, factor
            break
        if factor >= cap:
            break
        bad_k, factor = factor, min(factor * 2.0, cap)
    if good_rho is not None:
        mid = math.sqrt(bad_k * good_k)
        rho, fun = funnel_at(mid)
        if fun is not None and np.any(rho < good_rho) and _passes(pb.at(funnel=fun), name):
            good_rho = rho
    sg.rho_inf_reachable = good_rho


#: the controllers whose law holds a funnel: their sized gains are verified in simulation
FUNNEL_LAWS = tuple(_POWERS)


def verify_given(pb: Problem, name: str, gains: dict, progress=None) -> SizedGains:
    """Gains given explicitly (not auto) for funnel law ``name``, run on the same verification runs as sized
    gains (THEORY §10c step 4: the stressed corners, the worst phases, the declared plant's stressed features),
    none of them raised: ``feasible`` says whether every run kept δ/4. The bounds are the sizing's own (the
    worst phase needs them); the gains reported are the ones given."""
    pb = pb.at(fixed={**dict(gains), "null_damping": None, "null_stiffness": None})  # nothing is raised
    b = _bounds(pb)
    sg, need = _rules(pb, b, name)
    sg.gains, sg.need, sg.notes = dict(gains), need, []
    verify_and_raise(pb, b, sg, progress=progress)
    return sg


def size_one(pb: Problem, name: str, *, verify: bool = True, progress=None) -> SizedGains:
    """Size controller ``name`` for ``pb`` and, for a funnel law, verify the gains in simulation, raising
    them where the margin is thin (THEORY §10c). No advice is searched for (see :func:`size_gains`)."""
    b = _bounds(pb)
    sg, need = _rules(pb, b, name)
    sg.need = need
    sg.analytic_feasible = bool(np.all(need <= LAMBDA_TS_MAX / pb.Ts))
    if name == "PPASTDO":
        sg.residual_lateness = residual_lateness(pb)
        if sg.residual_lateness > 0 and pb.late == 0:
            sg.notes.append(f"what it knows of the lag or delay leaves the cancellation "
                            f"{sg.residual_lateness * 1e3:.3g} ms late on the plant verified; the bounds leave it "
                            "out and the verification runs it (THEORY §10d, \"What the sizing takes of it\")")
    if verify and name in FUNNEL_LAWS:
        verify_and_raise(pb, b, sg, progress=progress)
    elif not sg.analytic_feasible:
        sg.feasible = False
    return sg


def size_gains(nominal: Model, task: Task, funnel: Funnel, trajectory: Trajectory, *, Ts: float,
               horizon: float, theta0, uncertainty: Uncertainty = Uncertainty(),
               disturbance: Disturbance | None = None, controllers=SIZABLE, samples: int = 200,
               capture: Capture | None = None, target_range: TargetRange = TargetRange(),
               tau_max=None, fixed: dict | None = None, verify: bool = True, advise: bool = True,
               progress=None, trajectory_for=None, features=None, given: dict | None = None,
               knows_plant=frozenset(), motion_edit=None, sensors=None, seed: int = 0, late: float = 0.0,
               **initial) -> dict[str, SizedGains]:
    """Gains for each of ``controllers``, sized from the model (module docstring; THEORY §10c).

    ``initial``: the rest of the initial state as :func:`ffsm.simulate` takes it (dtheta0,
    momentum0, base_position, base_quaternion). Raises :class:`ControlError` for a controller
    with no sizing rule.

    ``capture`` (THEORY §12a): the nominal run captures the declared target (its controller knowing it
    exactly, so that the run is representative); after t_c the model error is that of the controller's
    post-capture model (the capture's estimate, or no payload) against the arm's corners carrying the
    targets of ``target_range``, the funnel that of the restart, and the rates skip the impact.

    ``fixed``: gains the user sets beside auto (they override the sized ones and are verified with them);
    ``tau_max``: the controller's saturation, which the verification runs apply. ``verify``: run the sized
    gains of a funnel law on the stressed corners (:func:`verify_and_raise`); ``advise``: for a controller
    that fails there, search the T_s and the ρ∞ at which it passes; ``progress``: a callable taking one line
    of what is being done (for a live status line); ``trajectory_for``: a callable giving the desired
    trajectory for a model, anchored where that model's tool starts (a scenario's initial error is declared
    against whatever plant runs it): the nominal run and every verification run then start from the
    declared e(0), not from the error the given trajectory would leave on another model. ``features``: the
    true plant's declared features (``ffsm.PlantFeatures``, THEORY §12b): the controller's model stays rigid,
    and every verification run has them, stressed (:func:`stressed_features`). ``given``: {controller: gains}
    set explicitly: those are not sized but verified as they are (:func:`verify_given`). ``knows_plant``: what
    of the plant the controller knows as declared (THEORY §10d; "actuator_bandwidth", "delay", "stiffness", in
    ``fixed``), so that an advised bandwidth, delay or stiffness is verified with the controller knowing it.
    ``motion_edit``: the scenario's motion edited
    for a torque refusal's advice (:func:`torque_advice`; :class:`ffsm.sim.sizing.Problem`). ``sensors``
    (``ffsm.Sensors``) and ``seed``: the declared sensors, their noise drawn from ``seed``, in every verification
    run (the nominal run that the bounds are taken along stays exact). A scenario's sizing draws it from seed 0
    whatever the scenario's seed, so that its sized gains do not depend on the run's draw. ``late``: PP-ASTDO's
    rules sized for an estimate that much later than the sample (:class:`~ffsm.sim.sizing.Problem`; a scenario's
    sizing leaves it 0, THEORY §10d).
    """
    for name in controllers:
        if name not in SIZABLE:
            raise ControlError(f"gains = 'auto': no sizing rule for controller {name!r}; sizable: "
                               f"{', '.join(SIZABLE)}")
    pb = Problem(nominal, task, funnel, trajectory, Ts, horizon, theta0, uncertainty, disturbance, samples, capture,
                 target_range, dict(initial), tau_max, dict(fixed or {}), trajectory_for, features,
                 frozenset(knows_plant), motion_edit, sensors, int(seed), float(late))
    out: dict[str, SizedGains] = {}
    for name in controllers:
        if given and name in given:
            _say(progress, f"verifying {name}'s given gains: the nominal run and the bounds along it")
            out[name] = verify_given(pb, name, given[name], progress=progress)
            continue
        if progress is not None:
            progress(f"sizing {name}: the nominal run and the bounds along it")
        sg = size_one(pb, name, verify=verify, progress=progress)
        if not sg.feasible and advise and name in FUNNEL_LAWS:
            search_advice(pb, sg, progress=progress)
            feature_advice(pb, sg, progress=progress)
            if sg.torque is not None:
                torque_advice(pb, sg, progress=progress)
        sg.gains = {k: (float(v[0]) if np.ndim(v) and np.allclose(v, v[0]) else
                        (np.asarray(v, float).tolist() if np.ndim(v) else float(v)))
                    for k, v in sg.gains.items()}
        if not math.isfinite(float(np.max(sg.D_bar))):
            raise ControlError(f"gains = 'auto': the disturbance bound for {sg.controller} is not finite")
        out[name] = sg
    return out


__all__ = ["size_gains", "size_one", "FUNNEL_LAWS", "STRESS", "FEATURE_STRESS", "MARGIN_FRACTION",
           "stressed_features", "verify_given", "feature_advice", "verify_and_raise", "search_advice",
           "verification_runs", "worst_phase", "stressed", "steady_start", "torque_advice", "limits_lifted",
           "torque_limits"]
