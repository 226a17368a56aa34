"""Metrics of a run (THEORY §14), read from the Dataset that :func:`ffsm.simulate` returns.

``metrics(ds)`` gives a JSON-ready dict: the per-component metrics under
``"per_component"`` (dicts keyed by component name), the per-joint ones under
``"per_joint"``, and at the top level the scalar metrics and the *worst
component* of each per-component metric — the same names as the columns of
``summary.csv`` (API.md "Results"). A metric that does not exist for a run
(never settled, a variable not logged, an empty run) is ``None``, never NaN.
"""

from __future__ import annotations

import ast
import csv
import math
from collections.abc import Iterable, Mapping
from pathlib import Path

import numpy as np
import xarray as xr

from ..sim.features import velocity_excess
from .io import atomic_path

#: columns of summary.csv, in order (API.md "Results"), then the extra ones this module adds
SUMMARY_COLUMNS = (
    "case", "controller", "status", "funnel_margin", "settling_time", "rms_error_final", "overshoot",
    "control_energy", "total_variation", "base_attitude_max", "momentum_drift_max",
)
EXTRA_COLUMNS = ("stop_time", "D_hat_rel_rms")
#: the columns a run with reaction wheels or thrusters adds (THEORY §12c, §12d)
BASE_COLUMNS = ("wheel_momentum_max", "wheel_speed_saturated_time", "wheel_torque_saturated_time", "thrust_impulse",
                "thrust_angular_impulse")

#: how each per-component metric is reduced to its worst component
_WORST = {"funnel_margin": "min", "settling_time": "max", "rms_error_final": "max", "overshoot": "max",
          "D_hat_rel_rms": "max"}
_UNITS = {"funnel_margin": "", "settling_time": "s", "rms_error_final": "m or rad", "overshoot": "m or rad",
          "control_energy": "N² m² s", "total_variation": "N m", "base_attitude_max": "rad",
          "momentum_drift_max": "N s, N m s", "stop_time": "s", "D_hat_rel_rms": "", "capture_margin": "",
          "capture_energy_lost": "J", "velocity_limit_excess": "", "velocity_limit_time": "s",
          "torque_peak": "N m", "torque_rms": "N m",
          "wheel_momentum_max": "N m s", "wheel_torque_saturated_time": "s", "wheel_speed_peak": "rad/s",
          "wheel_speed_excess": "", "wheel_speed_saturated_time": "s", "thrust_impulse": "N s",
          "thrust_angular_impulse": "N m s"}


def unit_of(column: str) -> str:
    """The unit of a summary column ('' for a ratio or none known), as summary.md's units line states it."""
    return _UNITS.get(column, "")


_OBSERVER_AFTER = 2.0  # s: D̂ is judged after its transient (brief: "after 2 s")


# --------------------------------------------------------------------------- helpers


def _f(x) -> float | None:
    """A finite Python float, or None."""
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def _trapezoid(y: np.ndarray, t: np.ndarray) -> float:
    if t.size < 2:
        return 0.0
    return float(np.trapezoid(y, t, axis=0))


def _parse_list(value) -> np.ndarray | None:
    """An attribute holding a list: a numpy array, a list, or its ``str()`` (simulate writes the latter)."""
    if value is None:
        return None
    if isinstance(value, str):
        try:
            value = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            return None
    try:
        return np.atleast_1d(np.asarray(value, dtype=float))
    except (TypeError, ValueError):
        return None


def _none_as_inf(value):
    """An attribute list whose None entries mean "none known" (``joint_velocity_limits``), with inf for them."""
    if isinstance(value, str):
        try:
            value = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            return None
    if isinstance(value, (list, tuple)):
        return [math.inf if x is None else x for x in value]
    return value


def funnel_sign(ds: xr.Dataset) -> np.ndarray:
    """sign_k = +1 where e_k(0) ≥ 0, −1 otherwise (THEORY §7): from ``attrs["funnel_sign"]`` or from e(0)."""
    m = ds.sizes.get("component", 0)
    s = _parse_list(ds.attrs.get("funnel_sign"))
    if s is not None and s.size == m:
        return np.where(s > 0, 1.0, -1.0)
    if "e" in ds and ds.sizes.get("time", 0) > 0:
        return np.where(ds["e"].values[0] >= 0.0, 1.0, -1.0)
    return np.ones(m)


def funnel_rho(ds: xr.Dataset) -> np.ndarray:
    """ρ_k(t) (time × component): the wider of the two bounds, max(ρ_upper, −ρ_lower) (δ ≤ 1, THEORY §7)."""
    return np.maximum(ds["rho_upper"].values, -ds["rho_lower"].values)


def funnel_rho_inf(ds: xr.Dataset) -> np.ndarray:
    """ρ_k∞ of the run's funnel, per component.

    From ``attrs["funnel_rho_inf"]`` when the run recorded it; otherwise recovered
    from the logged ρ(t) = (ρ0 − ρ∞) e^{−l t} + ρ∞ (THEORY §7): three samples at
    t0, (t0 + t2)/2, t2 give ρ∞ = (ρ0 ρ2 − ρ1²)/(ρ0 + ρ2 − 2ρ1) exactly. Where that
    is ill-conditioned (a run much shorter than 1/l) the final ρ is used: it is
    within (ρ0 − ρ∞) e^{−l t_end} of ρ∞, from above.
    """
    m = ds.sizes.get("component", 0)
    given = _parse_list(ds.attrs.get("funnel_rho_inf"))
    if given is not None and given.size in (1, m):
        return np.broadcast_to(given, (m,)).astype(float)
    rho = funnel_rho(ds)
    if rho.shape[0] == 0:
        return np.full(m, np.nan)
    final = rho[-1].copy()
    t = ds["time"].values
    i2 = (t.size - 1) // 2 * 2
    if i2 < 2:
        return final
    i1 = i2 // 2
    if not np.isclose(t[i1] - t[0], t[i2] - t[i1], rtol=1e-9, atol=1e-12):
        return final
    r0, r1, r2 = rho[0], rho[i1], rho[i2]
    den = r0 + r2 - 2.0 * r1
    with np.errstate(divide="ignore", invalid="ignore"):
        fit = (r0 * r2 - r1 * r1) / den
    good = (den > 1e-6 * np.abs(r0)) & np.isfinite(fit) & (fit > 0) & (fit <= final * (1 + 1e-9))
    return np.where(good, fit, final)


def _violation(ds: xr.Dataset) -> dict | None:
    a = ds.attrs
    if a.get("status") != "funnel_violation" or "violation_component" not in a:
        return None
    return {"time": _f(a.get("violation_time", a.get("stop_time"))),
            "component": str(a["violation_component"]),
            "margin": _f(a.get("violation_margin")), "error": _f(a.get("violation_error"))}


def _with_violation(t: np.ndarray, e: np.ndarray, k: int, comp: str, viol: dict | None):
    """(t, e_k) with the violating sample (kept in attrs, not in the log) appended to its component."""
    if viol is not None and viol["component"] == comp and None not in (viol["error"], viol["time"]):
        return np.append(t, viol["time"]), np.append(e[:, k], viol["error"])
    return t, e[:, k]


def settling_time(t: np.ndarray, e: np.ndarray, rho_inf: float) -> float | None:
    """The first time after which |e(t)| ≤ ρ∞ for the rest of the run; None if it never settles."""
    ok = np.abs(e) <= rho_inf
    if ok.size == 0 or not ok[-1]:
        return None
    bad = np.flatnonzero(~ok)
    return float(t[0] if bad.size == 0 else t[bad[-1] + 1])


def rms_last_quarter(t: np.ndarray, y: np.ndarray) -> float | None:
    """√(mean of y² over the last quarter of the logged time), trapezoidal in time."""
    if t.size == 0:
        return None
    t_start = t[0] + 0.75 * (t[-1] - t[0])
    i = t >= t_start - 1e-12 * max(1.0, abs(t[-1]))
    ti, yi = t[i], y[i]
    if ti.size < 2 or ti[-1] == ti[0]:
        return float(np.sqrt(np.mean(yi**2)))
    return float(np.sqrt(_trapezoid(yi**2, ti) / (ti[-1] - ti[0])))


def rotation_angle_from_initial(quat_xyzw: np.ndarray) -> np.ndarray:
    """Angle (rad) of R(0)ᵀ R(t) for quaternions (x, y, z, w), robust for small angles.

    The relative quaternion q(0)* ⊗ q(t) has vector part w0 v − w v0 − v0 × v and
    scalar part w0 w + v0·v; the angle is 2 atan2(‖vec‖, |scalar|).
    """
    qn = quat_xyzw / np.linalg.norm(quat_xyzw, axis=1, keepdims=True)
    v0, w0 = qn[0, :3], qn[0, 3]
    v, w = qn[:, :3], qn[:, 3]
    vec = w0 * v - w[:, None] * v0 - np.cross(v0, v)
    sca = w0 * w + v @ v0
    return 2.0 * np.arctan2(np.linalg.norm(vec, axis=1), np.abs(sca))


def _worst(values: Mapping[str, float | None], how: str) -> float | None:
    vals = list(values.values())
    if not vals:
        return None
    if how == "max" and any(v is None for v in vals):  # e.g. one component never settles
        return None
    finite = [v for v in vals if v is not None]
    if not finite:
        return None
    return float(min(finite) if how == "min" else max(finite))


# --------------------------------------------------------------------------- metrics


def wheel_record(ds: xr.Dataset) -> dict | None:
    """The reaction wheels a run had, as its ``base_wheels`` attribute records them (``ReactionWheels.as_dict``:
    unit axes, inertias, limits), or None for a run without wheels."""
    if "wheel_speed" not in ds or "base_wheels" not in ds.attrs:
        return None
    return ast.literal_eval(str(ds.attrs["base_wheels"]))


def wheel_momentum_base(ds: xr.Dataset, w: dict) -> np.ndarray:
    """The wheels' angular momentum relative to the base, h_w = Σ_i J_i φ̇_i a_i (THEORY §12c), in the base frame,
    one row per logged sample; ``w`` the run's :func:`wheel_record`."""
    return (ds["wheel_speed"].values * np.asarray(w["inertia"], float)) @ np.asarray(w["axes"], float)


def thrust_record(ds: xr.Dataset) -> dict | None:
    """The thrusters a run had (THEORY §12d), as its attributes record them: ``base_thrusters``
    (``Thrusters.as_dict``: the per-axis limits and impulse bits) with the fuel over the whole run,
    ``thrust_impulse`` Σ_j ∫|f_j| dt (N s) and ``thrust_angular_impulse`` Σ_j ∫|n_j| dt (N m s); None for a run
    without thrusters. Their wrench W = [f; n] (base frame, f through the base body's CoM) at each logged sample
    is the run's ``thrust``."""
    if "base_thrusters" not in ds.attrs:
        return None
    rec = ast.literal_eval(str(ds.attrs["base_thrusters"]))
    return {**rec, **{k: float(ds.attrs[k]) for k in ("thrust_impulse", "thrust_angular_impulse")}}


def wheel_metrics(ds: xr.Dataset, t: np.ndarray) -> dict:
    """The reaction wheels' metrics of a run that has them (THEORY §12c), else {}: ``wheel_momentum_max`` the
    largest ‖h_w‖ = ‖Σ_i J_i φ̇_i a_i‖ (their momentum relative to the base) over the logged samples,
    ``wheel_torque_saturated_time`` the logged time with some wheel at its torque limit, ``wheel_speed_peak`` the
    largest |φ̇_i| (rad/s), ``wheel_speed_excess`` max_i |φ̇_i|/φ̇_max,i − 1 (≥ 0: a wheel reached its speed limit;
    None when no wheel states one) and ``wheel_speed_saturated_time`` the logged time with some wheel at or over
    its speed limit; with thrusters (THEORY §12d) also the fuel, ``thrust_impulse`` Σ_j ∫|f_j| dt and
    ``thrust_angular_impulse`` Σ_j ∫|n_j| dt over the whole run."""
    thr = thrust_record(ds)
    out = {} if thr is None else {k: _f(thr[k]) for k in ("thrust_impulse", "thrust_angular_impulse")}
    w = wheel_record(ds)
    if w is None:
        return out
    tmax = np.array([np.inf if x == "inf" else float(x) for x in w["torque_max"]])
    wmax = np.array([np.inf if x == "inf" else float(x) for x in w["speed_max"]])
    if not t.size:
        return {**out, "wheel_momentum_max": None, "wheel_torque_saturated_time": None, "wheel_speed_peak": None,
                "wheel_speed_excess": None, "wheel_speed_saturated_time": None}
    hw = wheel_momentum_base(ds, w)
    at = np.any(np.abs(ds["wheel_torque"].values) >= tmax * (1.0 - 1e-12), axis=1)
    fast = np.any(np.abs(ds["wheel_speed"].values) >= wmax, axis=1)
    dt = float(t[1] - t[0]) if t.size > 1 else 0.0
    speed = np.abs(ds["wheel_speed"].values).max(axis=0)
    return {**out, "wheel_momentum_max": _f(np.max(np.linalg.norm(hw, axis=1))),
            "wheel_torque_saturated_time": _f(at.sum() * dt), "wheel_speed_peak": _f(speed.max()),
            "wheel_speed_excess": _f(np.max(speed / wmax) - 1.0) if np.isfinite(wmax).any() else None,
            "wheel_speed_saturated_time": _f(fast.sum() * dt)}


def metrics(ds: xr.Dataset) -> dict:
    """THEORY §14's metrics of one run, per component where they are per component.

    Per component k (``m["per_component"][name][comp]``), with the worst component
    at the top level (``m[name]``):

    - ``funnel_margin``: min over t of the normalized distance to the nearer bound,
      min(e − lower, upper − e)/ρ (``ds.margin``); negative = violated. For a
      funnel violation the margin of the violating sample (``attrs["violation_margin"]``)
      counts too.
    - ``settling_time``: the first time after which |e_k| ≤ ρ_k∞ for the rest of
      the run (None if it never settles; the violating sample counts).
    - ``rms_error_final``: RMS of e_k over the last quarter of the logged time.
    - ``overshoot``: the largest excursion of e_k to the side opposite to e_k(0),
      max(0, max_t(−sign_k e_k)).
    - ``D_hat_rel_rms`` (observer controllers): RMS(D̂_k − D_k)/RMS(D_k) after 2 s.

    Scalars: ``control_energy`` ∫‖τ‖² dt (trapezoid), ``total_variation``
    Σ_t Σ_j |Δτ_j| (chattering) — each also per joint in ``per_joint``, beside ``torque_peak`` (max_t |τ_j|)
    and ``torque_rms`` (√(∫τ_j² dt / T)); τ is the controller's command, which a plant with [plant.actuators]
    saturation delivers clipped (its ``tau_delivered``), so that a peak above the joint's limit says how much
    more the gains ask than the motor gives —, ``base_attitude_max`` the largest rotation angle
    of the base from its initial attitude (rad), ``momentum_drift_max``
    max_t ‖h_I(t) − h_I(0)‖ (the 6-vector [linear; angular]); ``velocity_limit_excess``, the largest
    |θ̇_j|/limit_j − 1 over the logged samples and the joints whose speed limit is known (> 0: a joint went
    over its limit; None: none known; per joint in ``per_joint``) and ``velocity_limit_time``, the logged
    time with some joint over its limit (s) — a report, not a status (THEORY §12b); and the run's
    ``status``, ``stop_time``, ``controller``, ``seed``.
    """
    a = ds.attrs
    t = ds["time"].values.astype(float) if "time" in ds.coords else np.zeros(0)
    comps = [str(c) for c in ds["component"].values] if "component" in ds.coords else []
    joints = [str(j) for j in ds["joint"].values] if "joint" in ds.coords else []
    viol = _violation(ds)
    status = str(a.get("status", "ok"))
    stop = a.get("stop_time", a.get("horizon", t[-1] if t.size else None))
    out: dict = {
        "controller": str(a.get("controller", "")) or None,
        "status": status,
        "stop_time": _f(stop),
        "time_end": _f(t[-1]) if t.size else None,
        "horizon": _f(a.get("horizon")),
        "seed": int(a["seed"]) if "seed" in a else None,
        "samples": int(t.size),
        "singular_samples": int(a.get("singular_samples", 0)),
        "saturated_samples": int(a.get("saturated_samples", 0)),
        "components": comps,
        "joints": joints,
        "violation": viol,
    }
    per: dict[str, dict[str, float | None]] = {}

    # funnel margin (THEORY §14): logged margin, or recomputed from the bounds
    if comps:
        if "margin" in ds:
            marg = ds["margin"].values
        elif {"e", "rho_upper", "rho_lower"} <= set(ds.data_vars):
            e_, lo, hi = ds["e"].values, ds["rho_lower"].values, ds["rho_upper"].values
            marg = np.minimum(e_ - lo, hi - e_) / funnel_rho(ds)
        else:
            marg = None
        if marg is not None:
            fm = {}
            for k, c in enumerate(comps):
                v = float(np.min(marg[:, k])) if marg.shape[0] else math.inf
                if viol is not None and viol["component"] == c and viol["margin"] is not None:
                    v = min(v, viol["margin"])
                fm[c] = _f(v)
            per["funnel_margin"] = fm

    if comps and "e" in ds:
        e = ds["e"].values
        sign = funnel_sign(ds)
        have_rho = {"rho_upper", "rho_lower"} <= set(ds.data_vars)
        rinf = funnel_rho_inf(ds) if have_rho else None
        out["rho_inf"] = {c: _f(rinf[k]) for k, c in enumerate(comps)} if rinf is not None else None
        st, rms, ov = {}, {}, {}
        for k, c in enumerate(comps):
            tk, ek = _with_violation(t, e, k, c, viol)
            st[c] = settling_time(tk, ek, rinf[k]) if rinf is not None and np.isfinite(rinf[k]) else None
            rms[c] = _f(rms_last_quarter(t, e[:, k]))
            ov[c] = _f(max(0.0, float(np.max(-sign[k] * ek)))) if ek.size else None
        per["settling_time"], per["rms_error_final"], per["overshoot"] = st, rms, ov

    # observer: D̂ against the lumped disturbance D it estimates (THEORY §10)
    if comps and "D_hat" in ds and "D" in ds:
        i = t >= (t[0] if t.size else 0.0) + _OBSERVER_AFTER
        rel = {}
        for k, c in enumerate(comps):
            D, Dh = ds["D"].values[i, k], ds["D_hat"].values[i, k]
            ok = np.isfinite(D)  # a capture's impact has no finite D (THEORY §12a)
            D, Dh = D[ok], Dh[ok]
            if D.size == 0:
                rel[c] = None
                continue
            den = float(np.sqrt(np.mean(D**2)))
            rel[c] = _f(np.sqrt(np.mean((Dh - D) ** 2)) / den) if den > 0 else None
        per["D_hat_rel_rms"] = rel

    out["per_component"] = per
    for name, values in per.items():
        out[name] = _worst(values, _WORST[name])

    # control effort (THEORY §14): energy and total variation, per joint and summed
    per_joint: dict[str, dict[str, float | None]] = {}
    if "tau" in ds and t.size:
        tau = ds["tau"].values
        energy = [_trapezoid(tau[:, j] ** 2, t) for j in range(tau.shape[1])]
        tv = np.sum(np.abs(np.diff(tau, axis=0)), axis=0) if t.size > 1 else np.zeros(tau.shape[1])
        # the simulator's full-rate values, when present: logging every k-th sample hides chattering
        full_tv = _parse_list(ds.attrs.get("total_variation_per_joint"))
        full_energy = _parse_list(ds.attrs.get("control_energy_per_joint"))
        if full_tv is not None and full_tv.size == tau.shape[1]:
            tv = full_tv
        if full_energy is not None and full_energy.size == tau.shape[1]:
            energy = list(full_energy)
        per_joint["control_energy"] = {jn: _f(energy[j]) for j, jn in enumerate(joints)}
        per_joint["total_variation"] = {jn: _f(tv[j]) for j, jn in enumerate(joints)}
        # the command's largest |τ_j| (every sample when simulate summed it) and its RMS over the run, √(∫τ_j² dt / T)
        peak = _parse_list(ds.attrs.get("torque_peak_per_joint"))
        if peak is None or peak.size != tau.shape[1]:
            peak = np.max(np.abs(tau), axis=0)
        span = float(t[-1] - t[0])
        per_joint["torque_peak"] = {jn: _f(peak[j]) for j, jn in enumerate(joints)}
        per_joint["torque_rms"] = {jn: _f(math.sqrt(max(energy[j], 0.0) / span)) if span > 0 else None
                                   for j, jn in enumerate(joints)}
        out["control_energy"] = _f(sum(energy))
        out["total_variation"] = _f(np.sum(tv))
    else:
        out["control_energy"] = out["total_variation"] = None
    # the joints' speed against their limits (THEORY §12b): a report, not a status
    vlim = _parse_list(_none_as_inf(a.get("joint_velocity_limits")))
    out["velocity_limit_excess"] = out["velocity_limit_time"] = None
    if vlim is not None and "v" in ds and t.size and vlim.size == len(joints) and np.isfinite(vlim).any():
        per_v, above = velocity_excess(ds["v"].values[:, 6:], vlim)
        per_joint["velocity_limit_excess"] = {jn: _f(per_v[j]) if np.isfinite(vlim[j]) else None
                                              for j, jn in enumerate(joints)}
        out["velocity_limit_excess"] = _f(np.nanmax(per_v))
        out["velocity_limit_time"] = _f(above.sum() * (t[1] - t[0]) if t.size > 1 else 0.0)
    out["per_joint"] = per_joint

    # the base and the momentum (THEORY §4, §14)
    if "q" in ds and t.size:
        ang = rotation_angle_from_initial(ds["q"].values[:, 3:7])
        out["base_attitude_max"] = _f(np.max(ang))
        p0 = ds["q"].values[:, :3]
        out["base_position_drift_max"] = _f(np.max(np.linalg.norm(p0 - p0[0], axis=1)))
    else:
        out["base_attitude_max"] = out["base_position_drift_max"] = None
    if "momentum" in ds and t.size:
        h = ds["momentum"].values
        if "impulse" in ds:  # the thrusters' impulse is no drift (THEORY §12d): h_I − Ψ0 − P_I
            h = h - ds["impulse"].values
        out["momentum_drift_max"] = _f(np.max(np.linalg.norm(h - h[0], axis=1)))
    else:
        out["momentum_drift_max"] = None
    out.update(wheel_metrics(ds, t))
    out["capture"] = capture_metrics(ds)
    return out


def capture_metrics(ds: xr.Dataset) -> dict | None:
    """What a capture did (THEORY §12a), None without one: its time and energy lost, the momentum's jump
    across it (round-off), the largest jump of a joint rate (rad/s) and of the base's angular rate
    (rad/s), and after t_c the smallest funnel margin, each component's largest |e| and the base's
    rotation from its attitude at t_c to the end (rad)."""
    a = ds.attrs
    if a.get("capture_status") is None:
        return None
    out: dict = {"time": _f(a.get("capture_time")), "status": str(a["capture_status"])}
    if a["capture_status"] != "done":
        return out
    dv = _parse_list(a.get("capture_velocity_jump"))
    out.update(energy_lost=_f(a.get("capture_energy_lost")), momentum_jump=_f(a.get("capture_momentum_jump")),
               joint_rate_jump_max=_f(np.max(np.abs(dv[6:]))) if dv is not None and dv.size > 6 else None,
               base_rate_jump=_f(np.linalg.norm(dv[3:6])) if dv is not None and dv.size >= 6 else None)
    t = ds["time"].values.astype(float) if "time" in ds.coords else np.zeros(0)
    after = t >= float(a["capture_time"]) - 1e-12
    comps = [str(c) for c in ds["component"].values] if "component" in ds.coords else []
    if after.any() and "margin" in ds:
        marg = float(np.min(ds["margin"].values[after]))
        if a.get("status") == "funnel_violation" and float(a.get("violation_time", -np.inf)) >= t[after][0]:
            marg = min(marg, float(a["violation_margin"]))  # the violating sample is not logged
        out["funnel_margin_after"] = _f(marg)
    if after.any() and "e" in ds:
        out["error_peak_after"] = {c: _f(np.max(np.abs(ds["e"].values[after, k]))) for k, c in enumerate(comps)}
    if after.any() and "q" in ds:
        out["base_rotation_after"] = _f(rotation_angle_from_initial(ds["q"].values[after, 3:7])[-1])
    return out


# --------------------------------------------------------------------------- study tables


def summary_row(case: str, controller: str, metrics: Mapping) -> dict:
    """One row of summary.csv: the columns of API.md "Results", worst component for per-component metrics.

    Adds ``stop_time`` and ``D_hat_rel_rms`` (None where the controller has no observer), and with wheels or
    thrusters :data:`BASE_COLUMNS`.
    """
    row: dict = {"case": str(case), "controller": str(controller), "status": metrics.get("status")}
    per = metrics.get("per_component", {})
    for name in SUMMARY_COLUMNS[3:] + EXTRA_COLUMNS:
        v = metrics.get(name)
        if isinstance(v, Mapping):  # a per-component dict given directly
            v = _worst(v, _WORST.get(name, "max"))
        elif v is None and name in per:
            v = _worst(per[name], _WORST[name])
        row[name] = _f(v) if v is not None else None
    for name in BASE_COLUMNS:  # a run with wheels or thrusters (THEORY §12c, §12d)
        if name in metrics:
            row[name] = metrics[name]
    cap = metrics.get("capture")
    if cap:
        row["capture_margin"] = cap.get("funnel_margin_after")
        row["capture_energy_lost"] = cap.get("energy_lost")
    return row


def _fmt_md(v) -> str:
    if v is None:
        return "—"
    if isinstance(v, float):
        if v == 0.0:
            return "0"
        if 1e-3 <= abs(v) < 1e5:
            return f"{v:.4g}"
        return f"{v:.3e}"
    return str(v).replace("|", "\\|")


def write_summary(rows: Iterable[Mapping], out_dir) -> tuple[Path, Path]:
    """Write ``summary.csv`` and ``summary.md`` (a Markdown table) in ``out_dir``; return their paths.

    Columns: those of :data:`SUMMARY_COLUMNS`, then :data:`EXTRA_COLUMNS`, then any
    other key the rows carry. A missing value is an empty CSV cell and "—" in Markdown.
    """
    rows = [dict(r) for r in rows]
    cols: list[str] = list(SUMMARY_COLUMNS + EXTRA_COLUMNS)
    for r in rows:
        cols += [k for k in r if k not in cols]
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    csv_path, md_path = out_dir / "summary.csv", out_dir / "summary.md"

    with atomic_path(csv_path) as tmp, open(tmp, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        for r in rows:
            cells = [_f_or_keep(r.get(c)) for c in cols]
            w.writerow(["" if v is None else v for v in cells])

    lines = ["| " + " | ".join(cols) + " |", "|" + "|".join("---" if c in ("case", "controller", "status")
                                                             else "---:" for c in cols) + "|"]
    for r in rows:
        lines.append("| " + " | ".join(_fmt_md(_f_or_keep(r.get(c))) for c in cols) + " |")
    units = ", ".join(f"{c} [{_UNITS[c]}]" for c in cols if _UNITS.get(c))
    lines += ["", f"Units: {units}. Per-component metrics are their worst component "
              "(smallest funnel margin, largest of the others); — = none (e.g. never settled)."]
    with atomic_path(md_path) as tmp:
        Path(tmp).write_text("\n".join(lines) + "\n", encoding="utf-8")
    return csv_path, md_path


def _f_or_keep(v):
    """Floats made finite-or-None; other values as they are."""
    if isinstance(v, (float, np.floating)):
        return _f(v)
    if isinstance(v, (np.integer,)):
        return int(v)
    return v


def worst_components(metrics: Mapping) -> dict[str, str | None]:
    """Which component is the worst for each per-component metric (for captions and reports)."""
    out: dict[str, str | None] = {}
    for name, values in metrics.get("per_component", {}).items():
        w = _worst(values, _WORST[name])
        out[name] = next((c for c, v in values.items() if v is not None and v == w), None)
    return out


__all__ = ["metrics", "summary_row", "write_summary", "settling_time", "rms_last_quarter",
                          "rotation_angle_from_initial", "funnel_rho", "funnel_rho_inf", "funnel_sign",
                          "worst_components", "capture_metrics", "SUMMARY_COLUMNS", "EXTRA_COLUMNS"]
