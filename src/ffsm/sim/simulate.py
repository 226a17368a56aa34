"""``ffsm.simulate``: one closed-loop run, returned as an ``xarray.Dataset`` (THEORY §12, API.md "Results")."""

from __future__ import annotations

import time as _time
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ..control.base import (
    SIGNALS,
    STATUS_NONFINITE,
    STATUS_OK,
    STATUS_VIOLATION,
    Controller,
    Desired,
    Measurement,
    funnel_sign_at_start,
)
from ..control.kernels import se3_error
from ..control.trajectory import Trajectory
from ..errors import ControlError
from ..model.model import Model
from .capture import Capture, CaptureEvent, funnel_bounds
from .loop import STATUS_PLANT_NONFINITE, controller_args, run_chunk, sense, tree_args
from .world import Disturbance, Sensors, initial_state

if TYPE_CHECKING:  # xarray (with pandas) costs ~0.4 s to import: only a run's output needs it
    import xarray as xr

STATUS_NAMES = {STATUS_OK: "ok", STATUS_VIOLATION: "funnel_violation", STATUS_NONFINITE: "nonfinite_control",
                STATUS_PLANT_NONFINITE: "nonfinite_state"}
_CHUNK = 500


@dataclass
class Event:
    """Why a run stopped early: kind, time, and for a funnel violation the component and margin."""

    kind: str
    time: float
    component: str | None = None
    margin: float | None = None
    error: float | None = None
    reason: str | None = None


class _External:
    """A user controller seen by the compiled loop as kind 0: the loop logs its funnel
    signals (e, s, margin, D …) with the user's task, funnel and nominal model."""

    kind = 0
    has_observer = False
    params = np.zeros(0)
    common = np.array([1e-3, 0.05])

    def __init__(self, user):
        for attr in ("task", "funnel", "model"):
            if not hasattr(user, attr):
                raise ControlError(f"simulate: controller {type(user).__name__} has no attribute {attr!r}; a user "
                                   "controller needs task, funnel and model (its nominal model), reset() and step()")
        self.user = user
        self.task, self.model = user.task, user.model
        self.funnel = user.funnel.for_task(self.task.m)
        self.lam = np.broadcast_to(np.asarray(getattr(user, "lam", 30.0), float), (self.task.m,)).copy()
        tm = getattr(user, "tau_max", None)
        self.tau_max = np.zeros(self.model.n) if tm is None else np.broadcast_to(np.asarray(tm, float),
                                                                                  (self.model.n,)).copy()
        self.state = np.zeros(1)
        self.sign = np.ones(self.task.m)
        self.t0 = 0.0
        self.name = getattr(user, "name", type(user).__name__)
        self.gain_values = {}

    def reset(self, t, meas, desired):
        self.sign = funnel_sign_at_start(self.task, self.funnel, meas, desired)
        self.t0 = float(t)
        self.user.reset(t, meas, desired)

    def step(self, t, meas, desired, Ts):
        tau = np.asarray(self.user.step(t, meas, desired, Ts), dtype=float).reshape(-1)
        if tau.shape != (self.model.n,) or not np.all(np.isfinite(tau)):
            raise ControlError(f"simulate: controller {self.name} returned τ = {tau.tolist()} at t = {t:g} s; "
                               f"expected {self.model.n} finite values")
        return tau


def default_substeps(Ts: float) -> int:
    """Substeps per sample so that h = T_s/N ≤ 1 ms: on P2 the tool positions then agree with a 20× finer
    run to ~1e-12 m (the bound tested is 1e-6 m)."""
    return max(1, int(np.ceil(Ts / 1e-3 - 1e-9)))


def simulate(plant: Model, controller: Controller, trajectory: Trajectory, *, horizon: float = 20.0,
             Ts: float = 1e-3, substeps: int | None = None, theta0=None, dtheta0=None, momentum0=None,
             base_position=(0.0, 0.0, 0.0), base_quaternion=(0.0, 0.0, 0.0, 1.0),
             disturbance: Disturbance | None = None, sensors: Sensors | None = None, log_every: int = 1,
             seed: int = 0, progress: bool = False, attrs: dict | None = None,
             capture: Capture | None = None) -> xr.Dataset:
    """Run ``controller`` (built on the nominal model) against ``plant`` and log the run.

    The controller is sampled every ``Ts`` (zero-order hold), the plant integrated by
    RKMK4 in ``substeps`` per sample. A funnel violation, a non-finite state or
    control ends the run cleanly: the Dataset holds every complete sample logged so
    far and ``attrs["status"]`` says why it stopped. Ctrl-C does the same.

    ``capture`` (:class:`ffsm.sim.capture.Capture`): at its sample the target is fixed to the
    tool as an inelastic impact, the plant becomes the merged model, the controller's model
    takes the declared estimate, and the controller restarts with the capture's funnel if it
    has one (THEORY §12a).
    """
    if not (Ts > 0 and horizon > 0):
        raise ControlError(f"simulate: Ts = {Ts} and horizon = {horizon} must be > 0")
    nsub = default_substeps(Ts) if substeps is None else int(substeps)
    if nsub < 1:
        raise ControlError(f"simulate: substeps = {substeps}, expected ≥ 1")
    if log_every < 1:
        raise ControlError(f"simulate: log_every = {log_every}, expected ≥ 1")
    disturbance = disturbance or Disturbance()
    sensors = sensors or Sensors()
    rng = np.random.default_rng(seed)
    n = plant.n
    if not isinstance(controller, Controller):
        controller = _External(controller)
    if controller.model.n != n:
        raise ControlError(f"simulate: the controller's model has {controller.model.n} joints, the plant {n}")
    theta0 = np.zeros(n) if theta0 is None else theta0
    q0, v0 = initial_state(plant, theta0, dtheta0, momentum0, base_position, base_quaternion)
    K = int(round(horizon / Ts))
    times = np.arange(K + 1) * Ts
    gd, Vd, Vdd = trajectory.sample_many(times)
    taud, fbase = disturbance.stage_values(n, K + 1, Ts, nsub)
    noise = sensors.noise(n, K + 1, rng)
    quant = sensors.quantization
    p_body, p_off = plant.frame(controller.task.frame)
    nominal = controller.model
    n_body, n_off = nominal.frame(controller.task.frame)
    m = controller.task.m

    nominal_tool = sensors.tool_pose == "nominal"
    cap = None if capture is None else CaptureEvent(capture, plant, nominal, controller.task.frame, Ts, K)
    models = [plant, nominal]  # the plant and the controller's model now (a capture changes both)

    def measured(k, q, v):
        """What the controller sees at sample k, exactly as the compiled loop measures it."""
        pa, na = models[0].arrays, models[1].arrays
        _, qk, vk, gk = sense(pa.parent, pa.jtype, pa.placement, pa.S, p_body, p_off, na.parent, na.jtype,
                              na.placement, na.S, n_body, n_off, q, v, noise[k], quant, nominal_tool, None, pa.mimic,
                              na.mimic)
        return Measurement(qk, vk, gk)

    # first measurement: reset (refuses an initial error outside the funnel)
    controller.reset(0.0, measured(0, q0, v0), Desired(gd[0], Vd[0], Vdd[0]))
    segments = [(0.0, controller.funnel, controller.sign.copy())]  # the funnel and its restarts

    L_q = np.zeros((K + 1, plant.nq))
    L_v = np.zeros((K + 1, plant.nv))
    L_tau = np.zeros((K + 1, n))
    L_sig = np.zeros((K + 1, len(SIGNALS), m))
    L_D = np.zeros((K + 1, m))
    L_mom = np.zeros((K + 1, 6))
    L_tool = np.zeros((K + 1, 7))
    L_sing = np.zeros(K + 1, dtype=np.bool_)
    state_q, state_v = q0.copy(), v0.copy()
    c = controller
    status, k_stop = STATUS_OK, K + 1
    interrupted = False
    done_k = 0  # samples k < done_k have run
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=K + 1, unit="sample", desc=f"{c.name}", leave=False)
    external = c.kind == 0
    tau_ext = np.zeros((K + 1 if external else 1, n))
    chunk = 1 if external else _CHUNK

    args = (tree_args(plant, c.task.frame), tree_args(nominal, c.task.frame), controller_args(c),
            (Ts, nsub, gd, Vd, Vdd, taud, fbase, noise, quant, nominal_tool, tau_ext), (state_q, state_v),
            (L_q, L_v, L_tau, L_sig, L_D, L_mom, L_tool, L_sing))

    def advance(k0, k1):
        return run_chunk(k0, k1, K, *args, models[0].arrays.mimic, models[1].arrays.mimic)

    def capture_now(k):
        """The impact on the state, the models after it and the funnel's restart (THEORY §12a).
        Returns the restart's refusal (an error outside the restarted funnel) or None."""
        nonlocal args
        cap.apply(state_q, state_v)
        models[:] = [cap.plant_after, cap.nominal_after]
        args = (tree_args(cap.plant_after, c.task.frame), tree_args(cap.nominal_after, c.task.frame), *args[2:])
        if capture.funnel is None:
            return None
        c.funnel = capture.funnel.for_task(m)
        meas, des = measured(k, state_q, state_v), Desired(gd[k], Vd[k], Vdd[k])
        try:
            c.reset(k * Ts, meas, des)
        except ControlError as exc:
            # the error at t_c is already outside the restarted funnel: the run ends there
            e = se3_error(np.asarray(meas.g_tool, float), np.zeros(6), *map(np.asarray, des))[0][c.task.index]
            j = int(np.argmax(np.abs(e) / c.funnel.rho0))
            return Event("funnel_violation", k * Ts, c.task.names[j], float(1.0 - abs(e[j]) / c.funnel.rho0[j]),
                         float(e[j]), f"capture: restarting the funnel: {exc}")
        segments.append((k * Ts, c.funnel, c.sign.copy()))
        args = (args[0], args[1], controller_args(c), *args[3:])
        return None

    starts = list(range(0, K + 1, chunk))
    if cap is not None and cap.reached_by and cap.k not in starts:
        starts = sorted(starts + [cap.k])
    refused = None
    wall0 = _time.perf_counter()
    try:
        for i_chunk, k0 in enumerate(starts):
            k1 = starts[i_chunk + 1] if i_chunk + 1 < len(starts) else K + 1
            if cap is not None and cap.reached_by and k0 == cap.k:
                refused = capture_now(k0)
                if refused is not None:
                    break
            if external:  # a Python controller: one sample at a time
                tau_ext[k0] = c.step(k0 * Ts, measured(k0, state_q, state_v), Desired(gd[k0], Vd[k0], Vdd[k0]), Ts)
            status, k_stop = advance(k0, k1)
            done_k = k_stop
            if bar is not None and (not external or k1 % _CHUNK == 0):
                bar.update(k1 - k0 if not external else _CHUNK)
            if status != STATUS_OK:
                break
    except KeyboardInterrupt:
        interrupted = True
    finally:
        if bar is not None:
            bar.close()
    wall = _time.perf_counter() - wall0
    c.funnel = segments[0][1]  # a restart changed the controller's funnel for this run only
    if cap is not None and cap.result is not None:
        # the target's momentum is constant while it floats free: the log is the whole system's
        L_mom[:cap.k] += cap.result.target_momentum
        L_D[cap.k - 1] = np.nan  # the impact is an impulse: no finite D in the interval that holds it

    event = None
    if refused is not None:
        complete = cap.k - 1  # row k_c − 1 would need sample k_c for its D
        event = refused
    elif interrupted:
        complete = max(0, done_k - 1)
        event = Event("interrupted", done_k * Ts)
    elif status == STATUS_OK:
        complete = K  # rows 0..K−1 (row K only served D of row K−1)
    else:
        complete = max(0, k_stop - 1)
        ev_kind = STATUS_NAMES[status]
        if status == STATUS_VIOLATION:
            marg = L_sig[k_stop, SIGNALS.index("margin")]
            j = int(np.argmin(marg))
            event = Event(ev_kind, k_stop * Ts, c.task.names[j], float(marg[j]),
                          float(L_sig[k_stop, 0, j]))
        else:
            event = Event(ev_kind, k_stop * Ts)
    rows = np.arange(0, complete, log_every)
    attrs = dict(attrs or {})
    if cap is not None:
        attrs.update(cap.attrs(Ts, segments))
    return _dataset(plant, controller, times[rows], rows, L_q, L_v, L_tau, L_sig, L_D, L_mom, L_tool, L_sing,
                    gd, event, attrs, seed=seed, Ts=Ts, nsub=nsub, horizon=horizon, wall=wall,
                    momentum0=np.zeros(6) if momentum0 is None else np.asarray(momentum0, float), segments=segments)


def _dataset(plant, c, t, rows, L_q, L_v, L_tau, L_sig, L_D, L_mom, L_tool, L_sing, gd, event, attrs, *,
             seed, Ts, nsub, horizon, wall, momentum0, segments):
    from .. import __version__

    sig = {name: L_sig[rows, i] for i, name in enumerate(SIGNALS)}
    lo, hi = funnel_bounds(t, segments)
    comp = c.task.names
    T, C = ("time",), ("time", "component")
    data = {
        "q": (("time", "q_index"), L_q[rows]),
        "v": (("time", "v_index"), L_v[rows]),
        "tau": (("time", "joint"), L_tau[rows]),
        "e": (C, sig["e"]),
        "edot": (C, sig["edot"]),
        "epsilon": (C, sig["epsilon"]),
        "rho_upper": (C, hi.reshape(len(t), len(comp))),  # (len(comp): a run stopped before its first row)
        "rho_lower": (C, lo.reshape(len(t), len(comp))),
        "s": (C, sig["s"]),
        "D": (C, L_D[rows]),
        "margin": (C, sig["margin"]),
        "momentum": (("time", "axis6"), L_mom[rows]),
        "tool_position": (("time", "axis3"), L_tool[rows, :3]),
        "tool_quaternion": (("time", "axis4"), L_tool[rows, 3:]),
        "desired_position": (("time", "axis3"), gd[rows, :3, 3]),
        "singular": (T, L_sing[rows].astype(np.int8)),
    }
    if c.has_observer:
        data["D_hat"] = (C, sig["D_hat"])
        data["alpha"] = (C, sig["alpha"])
    coords = {
        "time": t, "component": comp, "joint": plant.joint_names,
        "q_index": ["x", "y", "z", "qx", "qy", "qz", "qw"] + plant.joint_names,
        "v_index": ["vx", "vy", "vz", "wx", "wy", "wz"] + plant.joint_names,
        "axis6": ["fx", "fy", "fz", "nx", "ny", "nz"], "axis3": ["x", "y", "z"], "axis4": ["qx", "qy", "qz", "qw"],
    }
    import xarray as xr

    ds = xr.Dataset(data, coords=coords)
    ds["time"].attrs["units"] = "s"
    ds["tau"].attrs["units"] = "N m (or N for prismatic joints)"
    ds["momentum"].attrs["description"] = ("inertial momentum [linear; angular] about the inertial origin (with a "
                                           "capture: of the chaser and the target, THEORY §12a)")
    ds["D"].attrs["description"] = "lumped disturbance: residual of the controller's s-dynamics (THEORY §8)"
    ds["margin"].attrs["description"] = "min(e - lower, upper - e)/rho (THEORY §14)"
    a = {
        "ffsm_version": __version__, "seed": int(seed), "controller": c.name, "plant": plant.name,
        "nominal_model": c.model.name, "Ts": float(Ts), "substeps": int(nsub), "horizon": float(horizon),
        "status": "ok" if event is None else event.kind, "wall_time_s": float(wall),
        "momentum0": momentum0.tolist(), "funnel_sign": segments[0][2].tolist(),
        "singular_samples": int(L_sing[rows].sum()),
        "gains": repr({k: v.tolist() for k, v in c.gain_values.items()}),
        "funnel_rho0": segments[0][1].rho0.tolist(), "funnel_rho_inf": segments[0][1].rho_inf.tolist(),
        "funnel_l": segments[0][1].l.tolist(), "funnel_delta": segments[0][1].delta.tolist(),
    }
    # effort at the full sample rate, whatever log_every is (THEORY §14: chattering shows in Σ|Δτ|)
    full = L_tau[: rows[-1] + 1] if rows.size else L_tau[:0]
    tmax = np.asarray(getattr(c, "tau_max", np.zeros(0)), float)
    if tmax.size == full.shape[1] and np.any(tmax > 0):
        at_bound = (tmax > 0) & (np.abs(full) >= tmax * (1.0 - 1e-12))
        a["saturated_samples"] = int(np.any(at_bound, axis=1).sum())
    else:
        a["saturated_samples"] = 0
    if full.shape[0] > 1:
        a["total_variation_per_joint"] = np.abs(np.diff(full, axis=0)).sum(axis=0).tolist()
        a["control_energy_per_joint"] = (0.5 * Ts * (full[1:] ** 2 + full[:-1] ** 2).sum(axis=0)).tolist()
    if event is not None:
        a["stop_time"] = float(event.time)
        if event.reason:
            a["stop_reason"] = event.reason
        if event.component is not None:
            a["violation_time"] = float(event.time)
            a["violation_component"] = event.component
            a["violation_margin"] = float(event.margin)
            a["violation_error"] = float(event.error)
    warn = []
    if a["singular_samples"]:
        warn.append(f"task near singular on {a['singular_samples']} samples (damped pseudo-inverse used)")
    if a["saturated_samples"]:
        warn.append(f"torque saturated on {a['saturated_samples']} samples")
    if warn:
        a["warning"] = "; ".join(warn)
    a.update(attrs)
    ds.attrs.update({k: (v if isinstance(v, (str, int, float)) else str(v)) for k, v in a.items()})
    return ds
