"""``ffsm.simulate``: one closed-loop run, returned as an ``xarray.Dataset`` (THEORY §12, API.md "Results")."""

from __future__ import annotations

import math
import os
import time as _time
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .._cache import wait_for_the_loop
from .._pure import pure
from .._sigint import check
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
from ..errors import ControlError, FfsmError, ModelError
from ..model.model import Model
from ..model.thrusters import Thrusters
from ..model.wheels import BaseControl, ReactionWheels, check_unloading, plant_with_wheels
from .capture import Capture, CaptureEvent, funnel_bounds
from .features import (
    PlantFeatures,
    check_features,
    feature_group,
    feature_log_bytes,
    feature_substeps,
    saturation_limits,
    saturation_text,
    velocity_excess,
)
from .loop import STATUS_PLANT_NONFINITE, controller_args, loop_workspace, run_chunk, sense, tree_args
from .thruster_kernels import thruster_group
from .wheel_kernels import wheel_group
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


# ----------------------------------------------------------------------------- sizes a run may have

SEED_MAX = 2**63 - 1  # a seed is stored as a 64-bit netCDF attribute and a Parquet int64
_WINDOW = 500  # samples per compiled call at most: progress and Ctrl-C are this fine-grained
_WINDOW_BYTES = 32 << 20  # staged inputs (trajectory, disturbance, noise) of one window at most
_NAMES = {"horizon": "horizon", "Ts": "Ts", "log_every": "log_every", "substeps": "substeps"}


def check_seed(seed, what: str = "seed") -> int:
    """``seed`` as an int, or one line naming ``what``: it must be an integer in [0, 2**63 − 1]."""
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)) \
            or not 0 <= int(seed) <= SEED_MAX:
        raise ControlError(f"{what} = {seed!r}: expected an integer in [0, 2**63 − 1]")
    return int(seed)


def memory_budget() -> int:
    """Bytes the log of one run may take: half the memory available now (Linux's MemAvailable), else half
    the physical memory, else 4 GiB."""
    try:
        with open("/proc/meminfo", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024 // 2
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE") // 2
    except (AttributeError, OSError, ValueError):
        return 4 << 30


def log_row_bytes(nq: int, nv: int, n: int, m: int) -> int:
    """Bytes of one logged sample, in the log and in the Dataset made of it: q, ν, τ, the controller's
    signals, D, momentum, tool pose, desired position, funnel bounds, time and the singular flag."""
    return 8 * (nq + nv + n + len(SIGNALS) * m + m + 6 + 7 + 3 + 2 * m + 1) + 1


def staged_bytes(n: int, nsub: int) -> int:
    """Bytes of one sample's staged inputs: g_d, V_d, V̇_d, the disturbances at every RK4 stage, the
    sensor noise and an external controller's torque."""
    return 8 * (16 + 12 + 3 * nsub * (n + 6) + 18 + 3 * n)


def _bytes(x: float) -> str:
    for unit in ("B", "kB", "MB", "GB", "TB", "PB"):
        if x < 1000 or unit == "PB":
            return f"{x:.3g} {unit}"
        x /= 1000
    return f"{x:.3g} PB"


def check_run_size(horizon, Ts, log_every: int = 1, substeps: int | None = None, *, nq: int, nv: int, n: int,
                   m: int, names: dict[str, str] | None = None, budget: int | None = None,
                   extra_row: int = 0) -> int:
    """K, the number of control periods of a run, after refusing one that cannot run: a horizon or T_s
    that is not a finite positive number, a horizon shorter than T_s (no sample), or a run whose log
    (every ``log_every``-th sample) or one sample's staged inputs would not fit in :func:`memory_budget`.

    ``names`` maps horizon, Ts, log_every and substeps to the names the message uses (a scenario's
    ``timing.horizon``, the command line's ``--horizon``); the message gives the numbers.
    """
    nm = {**_NAMES, **(names or {})}
    for key, x in (("horizon", horizon), ("Ts", Ts)):
        if isinstance(x, (bool, np.bool_)) or not isinstance(x, (int, float, np.integer, np.floating)) \
                or not (math.isfinite(x) and x > 0):
            raise ControlError(f"{nm[key]} = {x!r}: expected a finite number of seconds > 0")
    if isinstance(log_every, (bool, np.bool_)) or not isinstance(log_every, (int, np.integer)) or log_every < 1:
        raise ControlError(f"{nm['log_every']} = {log_every!r}: expected an integer ≥ 1")
    nsub = default_substeps(Ts) if substeps is None else substeps
    if isinstance(nsub, (bool, np.bool_)) or not isinstance(nsub, (int, np.integer)) or nsub < 1:
        raise ControlError(f"{nm['substeps']} = {substeps!r}: expected an integer ≥ 1")
    K = int(round(horizon / Ts))
    if K < 1:
        raise ControlError(f"{nm['horizon']} = {horizon:g} s is shorter than one control period "
                           f"({nm['Ts']} = {Ts:g} s): the run would have no sample")
    budget = memory_budget() if budget is None else budget
    rows = -(-K // int(log_every))
    row = log_row_bytes(nq, nv, n, m) + extra_row  # extra_row: the plant features' logs (features.log_row_bytes)
    if rows * row > budget:
        raise ControlError(
            f"{nm['horizon']} = {horizon:g} s at {nm['Ts']} = {Ts:g} s is {K:.4g} samples; logged every "
            f"{nm['log_every']} = {log_every} that is {rows:.4g} rows of {row} B = {_bytes(rows * row)}, more than "
            f"the {_bytes(budget)} a run may use here (half the memory available): shorten {nm['horizon']}, "
            f"lengthen {nm['Ts']} or raise {nm['log_every']}")
    one = staged_bytes(n, int(nsub))
    if one > budget:
        what = nm["substeps"] if substeps is not None else f"{nm['Ts']} (its default substeps)"
        raise ControlError(f"{what}: {nsub:.4g} substeps per sample stage {_bytes(one)} of inputs for each "
                           f"sample, more than the {_bytes(budget)} a run may use here: fewer substeps")
    return K


def simulate(plant: Model, controller: Controller, trajectory: Trajectory, *, horizon: float = 20.0,
             Ts: float = 1e-3, substeps: int | None = None, theta0=None, dtheta0=None, momentum0=None,
             base_position=(0.0, 0.0, 0.0), base_quaternion=(0.0, 0.0, 0.0, 1.0),
             disturbance: Disturbance | None = None, sensors: Sensors | None = None, log_every: int = 1,
             seed: int = 0, progress: bool = False, attrs: dict | None = None,
             capture: Capture | None = None, features: PlantFeatures | None = None,
             wheels: ReactionWheels | None = None, base_control: BaseControl | None = None,
             thrusters: Thrusters | None = None) -> xr.Dataset:
    """Run ``controller`` (built on the nominal model) against ``plant`` and log the run.

    The controller is sampled every ``Ts`` (zero-order hold), the plant integrated by
    RKMK4 in ``substeps`` per sample. A funnel violation, a non-finite state or
    control ends the run cleanly: the Dataset holds every complete sample logged so
    far and ``attrs["status"]`` says why it stopped. Ctrl-C does the same.

    Memory is bounded: the inputs (desired trajectory, disturbances, sensor noise) are
    staged one window of samples at a time, and only every ``log_every``-th sample is
    kept; a run whose log would not fit is refused before it starts
    (:func:`check_run_size`), as is a seed outside [0, 2**63 − 1].

    ``capture`` (:class:`ffsm.sim.capture.Capture`): at its sample the target is fixed to the
    tool as an inelastic impact, the plant becomes the merged model, the controller's model
    takes the declared estimate, and the controller restarts with the capture's funnel if it
    has one (THEORY §12a).

    ``features`` (:class:`ffsm.PlantFeatures`): flexible joints, friction, latency and actuator dynamics of
    the true plant (THEORY §12b); the controller's model stays rigid and delay-free. They may raise the
    substeps (a stiff spring, a steep friction) or refuse the run with the numbers; none declared (or
    delays of zero samples) runs today's loop bit for bit. The run then also logs the motor states and
    the delivered torque.

    ``wheels`` (:class:`ffsm.ReactionWheels`) and ``base_control`` (:class:`ffsm.BaseControl`): the base's reaction
    wheels and its mode (THEORY §12c): free-floating (the wheels free) or controlled-floating (a quaternion-feedback
    attitude controller drives the wheels in the same compiled loop). The plant is then ``plant`` with the wheels on
    their own joints (the declared base holds the rotors, locked); the run also logs ``wheel_speed`` and
    ``wheel_torque``, and its ``momentum`` is the total, wheels included. No wheels: today's loop bit for bit.

    ``thrusters`` (:class:`ffsm.Thrusters`): the base's thrusters, a bounded body wrench (THEORY §12d), fired by the
    free-flying mode (``base_control`` mode "free-flying": the wheels hold the attitude, the thrusters' force the
    base's position, their torque unloads the wheels) and by the controlled-floating mode with momentum management
    (``unload_at``: their torque alone unloads the wheels, their force stays zero); idle otherwise. The run then also
    logs ``thrust`` and
    ``impulse`` (the inertial impulse delivered: ``momentum`` − Ψ0).
    """
    seed = check_seed(seed)
    n = plant.n
    if not isinstance(controller, Controller):
        controller = _External(controller)
    if controller.model.n != n:
        raise ControlError(f"simulate: the controller's model has {controller.model.n} joints, the plant {n}")
    m = controller.task.m
    K = check_run_size(horizon, Ts, log_every, substeps, nq=plant.nq, nv=plant.nv, n=n, m=m,
                       names={k: f"simulate: {k}" for k in _NAMES},
                       extra_row=(0 if features is None else feature_log_bytes(features, plant))
                       + (0 if wheels is None else 16 * wheels.n)  # the wheels' log: φ̇ and τ_w
                       + (0 if thrusters is None else 8 * 14))  # the thrusters': W, P_I, fuel
    nsub = default_substeps(Ts) if substeps is None else int(substeps)
    log_every = int(log_every)
    disturbance = disturbance or Disturbance()
    sensors = sensors or Sensors()
    rng = np.random.default_rng(seed)
    theta0 = np.zeros(n) if theta0 is None else theta0
    check_thrusters(thrusters, base_control)
    wheel_setup = None
    if wheels is not None or (base_control is not None and base_control.controlled):
        wheel_setup = wheel_plant(plant, wheels, base_control, theta0, dtheta0, momentum0, base_position,
                                  base_quaternion)
        q0, v0 = wheel_setup[1][:plant.nq], wheel_setup[2][:plant.nv]
    else:
        q0, v0 = initial_state(plant, theta0, dtheta0, momentum0, base_position, base_quaternion)
    if features is not None:
        if not isinstance(features, PlantFeatures):
            raise ControlError(f"simulate: features = {features!r}: expected an ffsm.PlantFeatures")
        check_features(features, plant, Ts)
        if not features.declared_for(plant):
            # delays of zero samples, a saturation at limits the arm does not state: today's plant (THEORY §12b)
            features = None
    if features is not None:
        try:
            nsub = feature_substeps(features, plant, q0, Ts, substeps, nsub)
        except ControlError as exc:
            raise ControlError(f"simulate: {exc}") from None
        if capture is not None and not features.actuators_only:
            raise ControlError(f"simulate: {features.where}: flexible joints, friction or latency with a capture are "
                               "not supported yet (drop one of the two; the actuators' lag, rate limit and saturation "
                               "are)")
        lat = features.latency.samples(Ts, features.where) if features.latency is not None else np.zeros(4)
        if controller.kind == 0 and (np.any(lat[:3] > 0) or (features.joints is not None
                                                             and features.joints.encoders == "motor")):
            raise ControlError(f"simulate: {features.where}: sensor latency or motor-side encoders need one of "
                               "ffsm's controllers (an external controller measures in Python, without them)")
    quant = sensors.quantization
    p_body, p_off = plant.frame(controller.task.frame)
    nominal = controller.model
    n_body, n_off = nominal.frame(controller.task.frame)
    nominal_tool = sensors.tool_pose == "nominal"
    c = controller
    external = c.kind == 0
    cap = None if capture is None else CaptureEvent(capture, plant, nominal, c.task.frame, Ts, K,
                                                    None if wheel_setup is None else wheel_setup[0])
    models = [plant, nominal]  # the plant and the controller's model now (a capture changes both)

    # one window of staged inputs and of the full-rate log; row 0 is the sample before the window
    W = int(max(1, min(_WINDOW, _WINDOW_BYTES // staged_bytes(n, nsub))))
    # an absent disturbance is one row of zeros the loop reads at every sample (Disturbance.stage_values)
    win = _Window(W + 1, plant.nq, plant.nv, n, m, nsub, 18 + 2 * n,
                  W + 1 if disturbance.joint_torque is not None else 1,
                  W + 1 if disturbance.base_wrench is not None else 1)
    # the kept log: every log_every-th sample (rows 0, le, 2 le, … below K)
    log = _Log(-(-K // log_every), log_every, plant.nq, plant.nv, n, m, getattr(controller, "tau_max", ()))

    def measured(row, q, v):
        """What the controller sees, exactly as the compiled loop measures it (noise of that row)."""
        pa, na = models[0].arrays, models[1].arrays
        _, qk, vk, gk = sense(pa.parent, pa.jtype, pa.placement, pa.S, p_body, p_off, na.parent, na.jtype,
                              na.placement, na.S, n_body, n_off, q, v, win.noise[row], quant, nominal_tool, None,
                              pa.mimic, na.mimic)
        return Measurement(qk, vk, gk)

    def stage(k0, k1):
        """The inputs of samples k0 … k1 − 1 into rows 1 … of the window."""
        r = k1 - k0
        times = np.arange(k0, k1) * Ts
        win.gd[1:r + 1], win.Vd[1:r + 1], win.Vdd[1:r + 1] = trajectory.sample_many(times)
        taud, fbase = disturbance.stage_values(n, r, Ts, nsub, k0)
        if win.taud.shape[0] > 1:
            win.taud[1:r + 1] = taud
        if win.fbase.shape[0] > 1:
            win.fbase[1:r + 1] = fbase
        win.noise[1:r + 1] = sensors.noise(n, r, rng)

    # the first window's inputs, and the first measurement: reset (refuses an initial error outside the funnel)
    base = -1  # the window's row r holds sample base + r
    stage(0, min(K + 1, W))
    controller.reset(0.0, measured(1, q0, v0), Desired(win.gd[1], win.Vd[1], win.Vdd[1]))
    segments = [(0.0, controller.funnel, controller.sign.copy())]  # the funnel and its restarts

    state_q, state_v = q0.copy(), v0.copy()
    status, k_stop = STATUS_OK, K + 1
    interrupted = False
    done = 0  # samples k < done have run (their rows are in the window or the log)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=K + 1, unit="sample", desc=f"{c.name}", leave=False)

    args = (tree_args(plant if wheel_setup is None else wheel_setup[0], c.task.frame),
            tree_args(nominal, c.task.frame), controller_args(c),
            (Ts, nsub, win.gd, win.Vd, win.Vdd, win.taud, win.fbase, win.noise, quant, nominal_tool, win.tau_ext),
            (state_q, state_v), win.logs)

    def workspace():
        """The loop's workspaces and mimic tuples for the models now (loop.loop_workspace), allocated by its plain
        Python (numpy's arrays of the types the loop is compiled for): compiling it cost a first run 8–14 s."""
        pa, na = models[0].arrays, models[1].arrays
        return pure(loop_workspace)(pa.parent.shape[0], models[0].nq, models[0].nv, na.parent.shape[0], m, pa.mimic,
                              na.mimic)

    loop_ws = workspace()
    feat = None
    if features is not None:
        feat = feature_group(features, plant, Ts, q0, v0, W + 1, samples=K + 1)
        win.extra = {"motor": feat[1][13], "tau_delivered": feat[1][14]}
        log.add_extra({k: a.shape[1] for k, a in win.extra.items()})
    whl = None
    if wheel_setup is not None:
        plant_x, q0x, v0x = wheel_setup
        check_unload(base_control, wheels)
        hold = base_quaternion if base_control is None or base_control.attitude is None else base_control.attitude
        whl = wheel_group(wheels, base_control, plant_x, q0x, v0x, W + 1, Ts, np.asarray(hold, float)
                          / np.linalg.norm(np.asarray(hold, float)))
        win.extra = {**win.extra, "wheels": whl[1][8]}  # beside the features' logs, if any
        log.add_extra({k: a.shape[1] for k, a in win.extra.items()})
    thr = None
    if thrusters is not None:
        held = base_position if base_control is None or base_control.position is None else base_control.position
        thr = thruster_group(thrusters, base_control, plant.bodies[0].com, wheels, held, W + 1, Ts)
        win.extra = {**win.extra, "thrusters": thr[1][5]}
        log.add_extra({k: a.shape[1] for k, a in win.extra.items()})

    if models[0].arrays.mimic is None and models[1].arrays.mimic is None:
        wait_for_the_loop()  # a first run's loop may be compiling in a second process (ffsm.precompile)

    def advance(k0, k1, base):
        return run_chunk(k0, k1, K, base, *args, *loop_ws, feat, whl, thr)

    k_cap = cap.k if cap is not None and cap.reached_by else -1  # the capture's sample, if the run has it

    def capture_now(k, base):
        """The impact on the state, the models after it and the funnel's restart (THEORY §12a). Returns the
        restart's refusal (an error at t_c outside the restarted funnel: the run ends there) or None."""
        nonlocal args, loop_ws
        try:
            if whl is None:
                cap.apply(state_q, state_v)
            else:  # the extended state [q; φ], [ν; φ̇] takes the impact; the loop's (q, ν) is its arm's part
                cap.apply(whl[1][0], whl[1][1])
                state_v[:] = whl[1][1][:state_v.shape[0]]
        except (FfsmError, np.linalg.LinAlgError, FloatingPointError) as exc:
            # the run keeps what it computed up to t_c; its status says why it stopped there
            return Event("capture_failed", k * Ts, reason=f"capture: the impact could not be computed ({exc})")
        models[:] = [cap.plant_after, cap.nominal_after]
        args = (tree_args(cap.tree_after, c.task.frame), tree_args(cap.nominal_after, c.task.frame), *args[2:])
        loop_ws = workspace()
        if capture.funnel is None:
            return None
        c.funnel = capture.funnel.for_task(m)
        r = k - base
        meas, des = measured(r, state_q, state_v), Desired(win.gd[r], win.Vd[r], win.Vdd[r])
        try:
            c.reset(k * Ts, meas, des)
        except ControlError as exc:
            e = se3_error(np.asarray(meas.g_tool, float), np.zeros(6), *map(np.asarray, des))[0][c.task.index]
            j = int(np.argmax(np.abs(e) / c.funnel.rho0))
            return Event("funnel_violation", k * Ts, c.task.names[j], float(1.0 - abs(e[j]) / c.funnel.rho0[j]),
                         float(e[j]), f"capture: restarting the funnel: {exc}")
        segments.append((k * Ts, c.funnel, c.sign.copy()))
        args = (args[0], args[1], controller_args(c), *args[3:])
        return None

    refused = None
    wall0 = _time.perf_counter()
    try:
        for w0 in range(0, K + 1, W):
            check()  # a Ctrl-C a finaliser swallowed (ffsm._sigint) stops the run here, as one the loop met
            w1 = min(K + 1, w0 + W)
            if w0 > 0:
                win.shift(done - 1 - base)  # the last sample run becomes row 0
                base = w0 - 1
                stage(w0, w1)
            if external:  # a Python controller: one sample at a time
                for k in range(w0, w1):
                    r = k - base
                    if k == k_cap:
                        refused = capture_now(k, base)
                        if refused is not None:
                            break
                    win.tau_ext[r] = c.step(k * Ts, measured(r, state_q, state_v),
                                            Desired(win.gd[r], win.Vd[r], win.Vdd[r]), Ts)
                    status, k_stop = advance(k, k + 1, base)
                    done = k_stop
                    if status != STATUS_OK:
                        break
            else:
                # a capture inside the window splits it: the impact acts between two compiled calls
                cuts = [w0] + ([k_cap] if w0 < k_cap < w1 else []) + [w1]
                for a0, a1 in zip(cuts[:-1], cuts[1:], strict=True):
                    if a0 == k_cap:
                        refused = capture_now(a0, base)
                        if refused is not None:
                            break
                    status, k_stop = advance(a0, a1, base)
                    done = k_stop
                    if status != STATUS_OK:
                        break
            if k_cap >= 0 and refused is None and done > k_cap >= w0:
                # the impact is an impulse: no finite D over the interval that holds it (row k_c − 1)
                win.D[k_cap - 1 - base] = np.nan
            # the samples below done − 1 have their D (the last one run waits for the next): keep them
            log.keep(win, base, done, Ts)
            if refused is not None:
                break
            if bar is not None:
                bar.update(w1 - w0)
            if status != STATUS_OK:
                break
    except KeyboardInterrupt:
        interrupted = True
        log.keep(win, base, done, Ts)  # what the window holds (kept once)
    finally:
        if bar is not None:
            bar.close()
    wall = _time.perf_counter() - wall0
    c.funnel = segments[0][1]  # a restart changed the controller's funnel for this run only
    if cap is not None and cap.result is not None:
        # the target's momentum is constant while it floats free: the log is the whole system's
        log.mom[:min(log.rows, -(-cap.k // log.every))] += cap.result.target_momentum

    event = None
    if refused is not None:
        event = refused
    elif interrupted:
        event = Event("interrupted", done * Ts)
    elif status != STATUS_OK:
        ev_kind = STATUS_NAMES[status]
        r = k_stop - base
        if status == STATUS_VIOLATION:
            marg = win.sig[r, SIGNALS.index("margin")]
            j = int(np.argmin(marg))
            event = Event(ev_kind, k_stop * Ts, c.task.names[j], float(marg[j]), float(win.sig[r, 0, j]))
        else:
            event = Event(ev_kind, k_stop * Ts)
    attrs = dict(attrs or {})
    if cap is not None:
        attrs.update(cap.attrs(Ts, segments))
    if features is not None:
        attrs["plant_features"] = repr(features.as_dict())
    # the plant's actuator saturation (THEORY §12b): "urdf [150, …]", "[20, 20]" or "none"
    attrs["actuator_tau_max"] = "none" if features is None else saturation_text(features.actuators, plant,
                                                                                features.where)
    if wheel_setup is not None:
        attrs["base_mode"] = "free-floating" if base_control is None else base_control.mode
        attrs["base_wheels"] = repr(wheels.as_dict())
        if base_control is not None:
            attrs["base_control"] = repr(base_control.as_dict())
    if thrusters is not None:  # THEORY §12d: the fuel over the whole run, whatever log_every is
        attrs["base_mode"] = "free-floating" if base_control is None else base_control.mode
        attrs["base_thrusters"] = repr(thrusters.as_dict())
        attrs["thrust_impulse"] = float(thr[1][4][0])
        attrs["thrust_angular_impulse"] = float(thr[1][4][1])
    return _dataset(plant, controller, log, event, attrs, seed=seed, Ts=Ts, nsub=nsub,
                    horizon=horizon, wall=wall,
                    momentum0=np.zeros(6) if momentum0 is None else np.asarray(momentum0, float), segments=segments,
                    features=features, wheels=wheels if wheel_setup is not None else None,
                    thrusters=thrusters)


def check_thrusters(thrusters, base_control) -> None:
    """Refused, one line (THEORY §12d): thrusters that are not an ffsm.Thrusters, a free-flying mode or momentum
    management without them."""
    if thrusters is not None and not isinstance(thrusters, Thrusters):
        raise ControlError(f"simulate: thrusters = {thrusters!r}: expected an ffsm.Thrusters")
    if base_control is not None and isinstance(base_control, BaseControl) and base_control.flying \
            and thrusters is None:
        raise ControlError(f"simulate: {base_control.where}.mode = 'free-flying' needs thrusters (base.thrusters) to "
                           "hold the base's position with")
    if base_control is not None and isinstance(base_control, BaseControl) and base_control.unloads \
            and thrusters is None:
        raise ControlError(f"simulate: {base_control.where}.unload_at = {base_control.unload_at:g}: momentum "
                           "management needs thrusters (base.thrusters) to unload the wheels with")


def check_unload(base_control, wheels) -> None:
    """:func:`ffsm.model.wheels.check_unloading` as simulate says it."""
    try:
        check_unloading(base_control, wheels)
    except ModelError as exc:
        raise ControlError(f"simulate: {exc}") from None


def wheel_plant(plant: Model, wheels, base_control, theta0, dtheta0, momentum0, base_position, base_quaternion):
    """(the plant's tree with its wheels, q_x0, ν_x0) (THEORY §12c): the initial base twist from the total momentum
    Ψ0, the wheels spinning at their ``speed0``. Refused, one line: a controlled-floating mode without wheels."""
    if wheels is None:
        raise ControlError(f"simulate: {base_control.where}.mode = {base_control.mode!r} needs reaction wheels "
                           "(base.wheels) to act with")
    if not isinstance(wheels, ReactionWheels):
        raise ControlError(f"simulate: wheels = {wheels!r}: expected an ffsm.ReactionWheels")
    if base_control is not None and not isinstance(base_control, BaseControl):
        raise ControlError(f"simulate: base_control = {base_control!r}: expected an ffsm.BaseControl")
    try:
        plant_x = plant_with_wheels(plant, wheels)
    except FfsmError as exc:
        raise ControlError(f"simulate: {exc}") from None
    dth = np.zeros(plant.n) if dtheta0 is None else np.asarray(dtheta0, float).reshape(-1)
    if dth.shape != (plant.n,):
        raise ControlError(f"initial state: {dth.size} joint rates given, expected {plant.n}")
    q0x, v0x = initial_state(plant_x, np.concatenate([np.asarray(theta0, float).reshape(-1), np.zeros(wheels.n)]),
                             np.concatenate([dth, wheels.speed0]), momentum0, base_position, base_quaternion)
    return plant_x, q0x, v0x


#: a base that turns through more than this during a run (∫‖ω_b‖ dt, rad) is reported: it spins
BASE_TURN_WARNING = 2 * np.pi


def run_warnings(plant: Model, t: np.ndarray, q: np.ndarray, v: np.ndarray) -> list[str]:
    """What is suspicious in a run that stayed in its funnel, one line each: the base spinning (turning
    through more than a full turn) and joints past the limits their model states (a URDF's)."""
    out = []
    if t.size > 1:
        w = np.linalg.norm(v[:, 3:6], axis=1)
        turned = float(np.sum(0.5 * (w[1:] + w[:-1]) * np.diff(t)))
        if turned > BASE_TURN_WARNING:
            out.append(f"the base turned through {turned:.3g} rad ({turned / (2 * np.pi):.3g} turns, up to "
                       f"{w.max():.3g} rad/s): the arm throws its base about (is the base heavy enough?)")
    body_of = {b.joint_name: b for b in plant.bodies[1:]}
    for j, name in enumerate(plant.joint_names):  # Θ's joints, in its order
        b = body_of[name]
        if b.limits is None or not q.shape[0]:
            continue
        lo, hi = b.limits
        th = q[:, 7 + j]
        tol = 1e-6 * (1.0 + max(abs(lo), abs(hi)))
        worst = th.min() if lo - th.min() > th.max() - hi else th.max()
        if worst < lo - tol or worst > hi + tol:
            unit = "rad" if b.joint_type == "revolute" else "m"
            out.append(f"joint {b.joint_name!r} went to {worst:.4g} {unit}, past its stated limits [{lo:.4g}, "
                       f"{hi:.4g}] {unit}")
    # speed limits (THEORY §12b): a warning, not a status — a velocity limit is a motor's rating, not the task's
    lim = plant.velocity_limits
    if v.shape[0] and np.isfinite(lim).any():
        per, _ = velocity_excess(v[:, 6:], lim)
        dt = float(t[1] - t[0]) if t.size > 1 else 0.0
        for j in np.flatnonzero(per > 0.0):
            b = body_of[plant.joint_names[j]]
            unit = "rad/s" if b.joint_type == "revolute" else "m/s"
            rate = np.abs(v[:, 6 + j])
            out.append(f"joint {b.joint_name!r} reached {rate.max():.4g} {unit}, {100 * per[j]:.3g} % over its "
                       f"velocity limit {lim[j]:.4g} {unit} (over it for {(rate > lim[j]).sum() * dt:.3g} s)")
    return out


def computed(ds):
    """``ds``, a run made inside a computation (the sizing's nominal run, a verification run): one a Ctrl-C cut
    short raises KeyboardInterrupt again, so that the Ctrl-C stops the computation (a user's run keeps what it
    computed and says "interrupted"; for a sizing, an interrupted run is no verdict on the gains)."""
    if ds.attrs.get("status") == "interrupted":
        raise KeyboardInterrupt
    return ds


# the per-sample logs of the compiled loop, in its ``logs`` order (loop.run_chunk): a window fills them,
# a run keeps every log_every-th row of them
_LOGGED = ("q", "v", "tau", "sig", "D", "mom", "tool", "sing")


def _logged_arrays(rows, nq, nv, n, m) -> dict[str, np.ndarray]:
    """Zeroed arrays of ``rows`` rows for each of :data:`_LOGGED`."""
    return {"q": np.zeros((rows, nq)), "v": np.zeros((rows, nv)), "tau": np.zeros((rows, n)),
            "sig": np.zeros((rows, len(SIGNALS), m)), "D": np.zeros((rows, m)), "mom": np.zeros((rows, 6)),
            "tool": np.zeros((rows, 7)), "sing": np.zeros(rows, dtype=np.bool_)}


class _Window:
    """One window of a run: its staged inputs and its full-rate log, ``rows`` rows (row 0 = the sample
    before the window, whose D the window's first sample completes)."""

    def __init__(self, rows, nq, nv, n, m, nsub, noise_width, taud_rows, fbase_rows):
        self.gd = np.zeros((rows, 4, 4))
        self.Vd = np.zeros((rows, 6))
        self.Vdd = np.zeros((rows, 6))
        self.taud = np.zeros((taud_rows, nsub, 3, n))
        self.fbase = np.zeros((fbase_rows, nsub, 3, 6))
        self.noise = np.zeros((rows, noise_width))
        self.tau_ext = np.zeros((rows, n))
        for name, a in _logged_arrays(rows, nq, nv, n, m).items():
            setattr(self, name, a)
        self.extra = {}  # the plant features' logs (the loop's feat group writes them, THEORY §12b)

    @property
    def logs(self) -> tuple[np.ndarray, ...]:
        """The arrays the compiled loop logs into, in its order."""
        return tuple(getattr(self, name) for name in _LOGGED)

    def shift(self, r: int) -> None:
        """Row r (the last sample run) becomes row 0 of the next window."""
        for a in (self.gd, *self.logs, *self.extra.values()):
            a[0] = a[r]


class _Log:
    """The kept log of a run: every log_every-th complete sample, and what is summed at the full sample
    rate up to the last row kept, whatever log_every is: the effort (THEORY §14: chattering shows in
    Σ|Δτ|), the samples whose torque sat at its bound ``tau_max`` (> 0 where a joint has one) and each
    joint's largest |τ|."""

    def __init__(self, rows, every, nq, nv, n, m, tau_max):
        self.every = every
        for name, a in _logged_arrays(rows, nq, nv, n, m).items():
            setattr(self, name, a)
        self.pd = np.zeros((rows, 3))
        self.extra = {}
        tmax = np.asarray(tau_max, float).reshape(-1)
        self.tau_max = tmax if tmax.size == n and np.any(tmax > 0) else None
        zero = (np.zeros(n), np.zeros(n), 0, np.zeros(n))  # (Σ|Δτ|, ∫τ² dt, saturated samples, max |τ|)
        # (complete samples kept: all below it; samples run whose sums are in: all below it; rows filled;
        # the last row's sample; the sums so far; the sums up to the last row kept)
        self.state = (0, 0, 0, 0, zero, zero)

    def add_extra(self, widths: dict[str, int]) -> None:
        """Keep these logs of the window too (the plant features', by name and width)."""
        self.extra = {k: np.zeros((self.q.shape[0], w)) for k, w in widths.items()}

    def keep(self, win: _Window, base: int, ran: int, Ts: float) -> None:
        """Keep what the window adds: the samples below ``ran`` − 1 (complete: their D is known) every
        ``every``-th, and the sums of the samples below ``ran`` (their τ is known once they have run).
        Safe to call again after a Ctrl-C inside it: the state moves in one assignment, after the copies."""
        upto, run_upto, filled, last, acc, acc_row = self.state
        complete = max(0, ran - 1)
        if complete <= upto and ran <= run_upto:
            return
        every = self.every
        ks = np.arange(upto, max(upto, complete))
        kept = ks[ks % every == 0]
        r, dst = kept - base, kept // every
        for name in _LOGGED:
            getattr(self, name)[dst] = getattr(win, name)[r]
        self.pd[dst] = win.gd[r, :3, 3]
        for name, a in self.extra.items():
            a[dst] = win.extra[name][r]
        # the samples run since the last call, and their steps (k − 1, k): k − 1 is at least row 0
        kr = np.arange(run_upto, max(run_upto, ran))
        steps = kr[kr >= 1]
        now, prev = win.tau[steps - base], win.tau[steps - 1 - base]
        d_tv = np.cumsum(np.abs(now - prev), axis=0)
        d_en = np.cumsum(0.5 * Ts * (now**2 + prev**2), axis=0)
        if self.tau_max is None:
            d_sat = np.zeros(kr.size, dtype=np.int64)
        else:
            at = (self.tau_max > 0) & (np.abs(win.tau[kr - base]) >= self.tau_max * (1.0 - 1e-12))
            d_sat = np.cumsum(np.any(at, axis=1))
        d_pk = np.maximum.accumulate(np.abs(win.tau[kr - base]), axis=0)

        def plus(j_step, j_sample):
            return (acc[0] + (d_tv[j_step - 1] if j_step else 0.0), acc[1] + (d_en[j_step - 1] if j_step else 0.0),
                    acc[2] + (int(d_sat[j_sample - 1]) if j_sample else 0),
                    np.maximum(acc[3], d_pk[j_sample - 1]) if j_sample else acc[3])

        if kept.size:
            last = int(kept[-1])
            acc_row = plus(np.searchsorted(steps, last, side="right"), np.searchsorted(kr, last, side="right"))
        acc = plus(steps.size, kr.size)
        self.state = (max(upto, complete), max(run_upto, ran), filled + kept.size, last, acc, acc_row)

    @property
    def rows(self) -> int:
        """Rows kept so far."""
        return self.state[2]

    @property
    def full_rate(self) -> tuple[int, np.ndarray, np.ndarray, int, np.ndarray]:
        """(the last row's sample, Σ|Δτ|, ∫τ² dt, saturated samples, max |τ| per joint), at the full sample
        rate up to the last row kept."""
        return (self.state[3], *self.state[5])


def _dataset(plant, c, log: _Log, event, attrs, *, seed, Ts, nsub, horizon, wall, momentum0, segments,
             features=None, wheels=None, thrusters=None):
    from .. import __version__

    nrow = log.rows
    t = (np.arange(nrow) * log.every) * Ts
    sig = {name: log.sig[:nrow, i] for i, name in enumerate(SIGNALS)}
    lo, hi = funnel_bounds(t, segments)
    comp = c.task.names
    T, C = ("time",), ("time", "component")
    data = {
        "q": (("time", "q_index"), log.q[:nrow]),
        "v": (("time", "v_index"), log.v[:nrow]),
        "tau": (("time", "joint"), log.tau[:nrow]),
        "e": (C, sig["e"]),
        "edot": (C, sig["edot"]),
        "epsilon": (C, sig["epsilon"]),
        "rho_upper": (C, hi.reshape(len(t), len(comp))),  # (len(comp): a run stopped before its first row)
        "rho_lower": (C, lo.reshape(len(t), len(comp))),
        "s": (C, sig["s"]),
        "D": (C, log.D[:nrow]),
        "margin": (C, sig["margin"]),
        "momentum": (("time", "axis6"), log.mom[:nrow]),
        "tool_position": (("time", "axis3"), log.tool[:nrow, :3]),
        "tool_quaternion": (("time", "axis4"), log.tool[:nrow, 3:]),
        "desired_position": (("time", "axis3"), log.pd[:nrow]),
        "singular": (T, log.sing[:nrow].astype(np.int8)),
    }
    if c.has_observer:
        data["D_hat"] = (C, sig["D_hat"])
        data["alpha"] = (C, sig["alpha"])
    flexible = []
    if features is not None:  # THEORY §12b
        from .features import flexible_indices

        if features.joints is not None:
            flexible = [plant.joint_names[i] for i in flexible_indices(features.joints, plant.joint_names)]
        nf = len(flexible)
        if nf:
            data["motor_position"] = (("time", "flexible_joint"), log.extra["motor"][:nrow, :nf])
            data["motor_velocity"] = (("time", "flexible_joint"), log.extra["motor"][:nrow, nf:])
        data["tau_delivered"] = (("time", "joint"), log.extra["tau_delivered"][:nrow])
    coords = {
        "time": t, "component": comp, "joint": plant.joint_names,
        "q_index": ["x", "y", "z", "qx", "qy", "qz", "qw"] + plant.joint_names,
        "v_index": ["vx", "vy", "vz", "wx", "wy", "wz"] + plant.joint_names,
        "axis6": ["fx", "fy", "fz", "nx", "ny", "nz"], "axis3": ["x", "y", "z"], "axis4": ["qx", "qy", "qz", "qw"],
    }
    if flexible:
        coords["flexible_joint"] = flexible
    if wheels is not None:  # THEORY §12c
        nw = wheels.n
        data["wheel_speed"] = (("time", "wheel"), log.extra["wheels"][:nrow, :nw])
        data["wheel_torque"] = (("time", "wheel"), log.extra["wheels"][:nrow, nw:])
        coords["wheel"] = [f"wheel_{i + 1}" for i in range(nw)]
    if thrusters is not None:  # THEORY §12d
        data["thrust"] = (("time", "axis6"), log.extra["thrusters"][:nrow, :6])
        data["impulse"] = (("time", "axis6"), log.extra["thrusters"][:nrow, 6:12])
    import xarray as xr

    ds = xr.Dataset(data, coords=coords)
    ds["time"].attrs["units"] = "s"
    ds["tau"].attrs["units"] = "N m (or N for prismatic joints)"
    ds["momentum"].attrs["description"] = ("inertial momentum [linear; angular] about the inertial origin (with a "
                                           "capture: of the chaser and the target, THEORY §12a)")
    if "wheel_speed" in ds:
        ds["wheel_speed"].attrs["description"] = ("φ̇, each reaction wheel's spin relative to the base, rad/s "
                                                  "(THEORY §12c)")
        ds["wheel_torque"].attrs["description"] = ("τ_w, each wheel's motor torque held over the sample (on the rotor "
                                                   "about +a_i, on the base about −a_i), N m (THEORY §12c)")
    if "thrust" in ds:
        ds["thrust"].attrs["description"] = ("W = [f; n], the thrusters' wrench held over the sample, base frame, f "
                                             "through the base body's CoM, N and N m (THEORY §12d)")
        ds["impulse"].attrs["description"] = ("P_I, the inertial impulse the thrusters delivered up to the sample, "
                                              "about the inertial origin (momentum − Ψ0 without other external "
                                              "wrench), N s and N m s (THEORY §12d)")
    ds["D"].attrs["description"] = "lumped disturbance: residual of the controller's s-dynamics (THEORY §8)"
    ds["margin"].attrs["description"] = "min(e - lower, upper - e)/rho (THEORY §14)"
    if "motor_position" in ds:
        ds["motor_position"].attrs["description"] = "θ = θ_m/N, the rotor's angle at the link side (THEORY §12b)"
        ds["motor_velocity"].attrs["description"] = "θ̇, the rotor's rate at the link side (THEORY §12b)"
    if "tau_delivered" in ds:
        ds["tau_delivered"].attrs["description"] = ("τ_a, the torque the actuators deliver just after t_k (the "
                                                    "command τ_(k − d_c) through the lag and rate limit, saturated "
                                                    "at ±tau_max, THEORY §12b)")
    a = {
        "ffsm_version": __version__, "seed": int(seed), "controller": c.name, "plant": plant.name,
        "nominal_model": c.model.name, "Ts": float(Ts), "substeps": int(nsub), "horizon": float(horizon),
        "status": "ok" if event is None else event.kind, "wall_time_s": float(wall),
        "momentum0": momentum0.tolist(), "funnel_sign": segments[0][2].tolist(),
        "singular_samples": int(log.sing[:nrow].sum()),
        "gains": repr({k: v.tolist() for k, v in c.gain_values.items()}),
        "funnel_rho0": segments[0][1].rho0.tolist(), "funnel_rho_inf": segments[0][1].rho_inf.tolist(),
        "funnel_l": segments[0][1].l.tolist(), "funnel_delta": segments[0][1].delta.tolist(),
        # the joints' speed limits, None where none is known (THEORY §12b; metrics' velocity_limit_excess)
        "joint_velocity_limits": [float(x) if np.isfinite(x) else None for x in plant.velocity_limits],
    }
    # the full sample rate's sums, whatever log_every is (THEORY §14: chattering shows in Σ|Δτ|), up to
    # the last row kept
    last, tv, energy, saturated, peak = log.full_rate
    a["saturated_samples"] = int(saturated)
    if last > 0:
        a["total_variation_per_joint"] = tv.tolist()
        a["control_energy_per_joint"] = energy.tolist()
        a["torque_peak_per_joint"] = peak.tolist()  # the command's largest |τ| (THEORY §14), every sample
    if event is not None:
        a["stop_time"] = float(event.time)
        if event.reason:
            a["stop_reason"] = event.reason
        if event.component is not None:
            a["violation_time"] = float(event.time)
            a["violation_component"] = event.component
            a["violation_margin"] = float(event.margin)
            a["violation_error"] = float(event.error)
    warnings = run_warnings(plant, t, log.q[:nrow], log.v[:nrow])
    if features is not None and nrow:  # the plant's saturation (THEORY §12b), on the samples kept
        lim = saturation_limits(features.actuators, plant, features.where)
        at = np.any(np.abs(log.extra["tau_delivered"][:nrow]) >= lim * (1.0 - 1e-12), axis=1)
        a["actuator_saturated_rows"] = int(at.sum())
        if at.any():
            warnings.append(f"actuators at tau_max on {at.sum()} of {nrow} logged samples ({100 * at.mean():.3g} %)")
    if a["singular_samples"]:
        warnings.insert(0, f"task near singular on {a['singular_samples']} samples (damped pseudo-inverse used)")
    if a["saturated_samples"]:
        warnings.insert(1 if a["singular_samples"] else 0, f"torque saturated on {a['saturated_samples']} samples")
    if warnings:
        a["warning"] = "; ".join(warnings)
    if wheels is not None and nrow:
        w_rate = np.abs(log.extra["wheels"][:nrow, :wheels.n])
        excess = float(np.max(w_rate / wheels.speed_max) - 1.0)
        a["wheel_speed_excess"] = excess
        if excess > 0.0:
            warnings.append(f"a reaction wheel went {100 * excess:.3g} % over its speed limit")
        J, axes = wheels.inertia, wheels.axes
        a["wheel_momentum_max"] = float(np.max(np.linalg.norm((log.extra["wheels"][:nrow, :wheels.n] * J) @ axes,
                                                              axis=1)))
        dt_row = log.every * Ts
        a["wheel_speed_saturated_time"] = float(np.any(w_rate >= wheels.speed_max, axis=1).sum() * dt_row)
        tsat = np.any(np.abs(log.extra["wheels"][:nrow, wheels.n:]) >= wheels.torque_max * (1.0 - 1e-12), axis=1)
        a["wheel_torque_saturated_rows"] = int(tsat.sum())
        if tsat.any():
            warnings.append(f"reaction wheels at torque_max on {tsat.sum()} of {nrow} logged samples")
        if warnings:
            a["warning"] = "; ".join(warnings)
    a.update(attrs)
    ds.attrs.update({k: (v if isinstance(v, (str, int, float)) else str(v)) for k, v in a.items()})
    return ds
