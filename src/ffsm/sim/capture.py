"""Capturing a target: the grasp as a perfectly inelastic impact (THEORY §12a).

At t_c a rigid target becomes fixed to the tool frame. Its grasp is an impact: the
contact impulse Λ (a wrench on the tool at the target's frame, −Λ on the target) is
whatever makes the two move as one body afterwards, the joints transmit no impulse
(finite torques), and the configuration q does not change across it. With H(q) the
chaser's inertia, J_p the body Jacobian of the target frame on the chaser
(J_p = Ad_{g_tp⁻¹} J_t) and M_p the target's spatial inertia in its frame,

  H (ν⁺ − ν⁻) = J_pᵀ Λ,   M_p (V_p⁺ − V_p⁻) = −Λ,   V_p⁺ = J_p ν⁺,

so ν⁺ solves H⁺ ν⁺ = H ν⁻ + J_pᵀ M_p V_p⁻ with H⁺ = H + J_pᵀ M_p J_p, the inertia of the
merged model (:func:`ffsm.model.payload.with_payload`). Its first six rows are the
system's momentum in the base frame: conserved. With Δ = J_p ν⁻ − V_p⁻ (the tool's twist
relative to the target, in the target frame) and W = J_p H⁻¹ J_pᵀ + M_p⁻¹,
Λ = −W⁻¹ Δ and the kinetic energy lost is ½ Δᵀ W⁻¹ Δ (Carnot's theorem).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..algorithms import frame_jacobian, frame_pose, kinetic_energy, mass_matrix, momentum
from ..control.funnel import Funnel
from ..errors import ControlError
from ..lie import Ad, inv_se3
from ..model.model import Model
from ..model.payload import Payload, with_payload

__all__ = ["Target", "Capture", "Impact", "impact", "target_momentum"]


@dataclass
class Target:
    """The target to capture: a rigid body (:class:`~ffsm.model.payload.Payload`, whose ``pose``
    is the target frame in the tool frame at grasp, g_tp) and its body twist just before the grasp,
    [v; ω] in its own frame: relative to the tool (``relative=True``: V_p⁻ = Ad_{g_tp⁻¹} V_t⁻ + twist,
    so zero means no impact) or absolute."""

    body: Payload
    twist: np.ndarray
    relative: bool = True

    def __post_init__(self) -> None:
        tw = np.asarray(self.twist, dtype=float)
        if tw.shape != (6,) or not np.all(np.isfinite(tw)):
            raise ControlError(f"{self.body.name}: twist {np.asarray(self.twist).tolist()}, expected 6 finite "
                               "values [v (m/s); ω (rad/s)]")
        self.twist = tw


@dataclass
class Capture:
    """A capture event for :func:`ffsm.simulate` (THEORY §12a).

    ``time``: t_c (the capture acts at the sample nearest it); ``target``; ``estimate``: the
    payload the controller's model carries from t_c on (None: its model stays as it was);
    ``funnel``: a funnel restarted at t_c with the controller (None: the funnel goes on);
    ``frame``: the frame the target is fixed to (default: the controller's task frame).
    """

    time: float
    target: Target
    estimate: Payload | None = None
    funnel: Funnel | None = None
    frame: str | None = None

    def sample(self, Ts: float) -> int:
        """k_c, the first sample that measures the captured system (t_c rounded to the sample grid)."""
        return int(round(self.time / Ts))


@dataclass
class Impact:
    """What the impact of :func:`impact` did (THEORY §12a); wrenches and twists in the target frame."""

    v_minus: np.ndarray
    v_plus: np.ndarray
    V_target: np.ndarray  # V_p⁻, the target's body twist just before the grasp
    relative: np.ndarray  # Δ = J_p ν⁻ − V_p⁻
    impulse: np.ndarray  # Λ, the impulse on the chaser (−Λ on the target)
    energy_lost: float  # T⁻ − T⁺, from the kinetic energies
    energy_lost_formula: float  # ½ Δᵀ W⁻¹ Δ
    momentum_before: np.ndarray  # inertial, chaser + target
    momentum_after: np.ndarray  # inertial, merged model
    target_momentum: np.ndarray  # the target's share of momentum_before (constant before t_c)


def _target_jacobian(chaser: Model, q, frame, target: Target):
    """(g_ip, J_p): the target frame's inertial pose and body Jacobian on the chaser at q."""
    g_tp = target.body.pose
    return frame_pose(chaser, q, frame) @ g_tp, Ad(inv_se3(g_tp)) @ frame_jacobian(chaser, q, frame)


def target_momentum(g_ip: np.ndarray, M_p: np.ndarray, V_p: np.ndarray) -> np.ndarray:
    """h_I = Ad_{g_ip⁻¹}ᵀ M_p V_p: a free body's momentum in the inertial frame, about its origin (THEORY §4)."""
    return Ad(inv_se3(g_ip)).T @ (M_p @ V_p)


def impact(chaser: Model, merged: Model, q, v, frame: str | None, target: Target) -> Impact:
    """The post-impact velocities ν⁺ of the capture of ``target`` at (q, ν⁻) (module docstring).

    ``merged`` is ``chaser`` with the target fixed to ``frame`` (:func:`with_payload`).
    """
    q = np.asarray(q, dtype=float)
    v = np.asarray(v, dtype=float)
    g_ip, J_p = _target_jacobian(chaser, q, frame, target)
    M_p = target.body.spatial_inertia
    V_p = J_p @ v + target.twist if target.relative else target.twist.copy()
    H = mass_matrix(chaser, q)
    H_plus = mass_matrix(merged, q)
    v_plus = np.linalg.solve(H_plus, H @ v + J_p.T @ (M_p @ V_p))
    delta = J_p @ v - V_p
    W = J_p @ np.linalg.solve(H, J_p.T) + np.linalg.inv(M_p)
    Lam = -np.linalg.solve(W, delta)
    h_p = target_momentum(g_ip, M_p, V_p)
    before = kinetic_energy(chaser, q, v) + 0.5 * float(V_p @ M_p @ V_p)
    return Impact(v.copy(), v_plus, V_p, delta, Lam, before - kinetic_energy(merged, q, v_plus),
                  0.5 * float(delta @ np.linalg.solve(W, delta)), momentum(chaser, q, v) + h_p,
                  momentum(merged, q, v_plus), h_p)


class CaptureEvent:
    """What :func:`ffsm.simulate` does at t_c: the models after it and the impact on the state."""

    def __init__(self, capture: Capture, plant: Model, nominal: Model, frame: str | None, Ts: float, K: int,
                 tree: Model | None = None):
        if np.any(plant.gravity != 0.0):
            raise ControlError("capture: the plant has gravity; a capture's momentum bookkeeping assumes orbit "
                               "(gravity = 0)")
        self.capture = capture
        self.k = capture.sample(Ts)
        if self.k < 1:
            raise ControlError(f"capture: time = {capture.time:g} s is before the first sample after the start, "
                               f"expected ≥ Ts = {Ts:g} s")
        # a capture after the last sample (a horizon shortened to look at the approach) is not reached
        self.reached_by = self.k <= K - 1
        self.frame = capture.frame if capture.frame is not None else frame
        self.plant_after = with_payload(plant, self.frame, capture.target.body)
        est = capture.estimate
        self.nominal_after = nominal if est is None else with_payload(nominal, self.frame, est)
        self.plant_before = plant
        # the tree the loop integrates: the plant, or the plant with its reaction wheels on their own joints after
        # Θ (THEORY §12c), the target joining the same body of it (the wheels stay on the base)
        self.tree_before = plant if tree is None else tree
        self.tree_after = self.plant_after if tree is None else with_payload(tree, self.frame, capture.target.body)
        self.result: Impact | None = None

    def apply(self, q: np.ndarray, v: np.ndarray) -> Impact:
        """ν ← ν⁺ in place (the configuration does not change); returns the impact. (q, ν) are the state of the
        tree the loop integrates: with reaction wheels, [q; φ], [ν; φ̇] — a wheel takes no impulse (its motor torque
        is finite), so its absolute spin a_iᵀω_b + φ̇_i is the same after (THEORY §12a, §12c)."""
        self.result = impact(self.tree_before, self.tree_after, q, v, self.frame, self.capture.target)
        v[:] = self.result.v_plus
        return self.result

    def attrs(self, Ts: float, segments) -> dict:
        """The capture as a run's attributes (API.md "Results"): what was grasped, what the
        controller assumed, what the impact did and the funnel it restarted."""
        cap, tgt = self.capture, self.capture.target
        b = tgt.body
        a = {"capture_time": self.k * Ts, "capture_frame": str(self.frame),
             "capture_status": "done" if self.result is not None else "not reached",
             "capture_target_mass": b.mass, "capture_target_com": b.com.tolist(),
             "capture_target_inertia": b.inertia.ravel().tolist(), "capture_grasp": b.pose.ravel().tolist(),
             "capture_twist": tgt.twist.tolist(), "capture_twist_frame": "relative" if tgt.relative else "absolute",
             "capture_plant_model": self.plant_after.name, "capture_nominal_model": self.nominal_after.name,
             "capture_estimate": "none" if cap.estimate is None else
             repr({"mass": cap.estimate.mass, "inertia": cap.estimate.inertia.ravel().tolist()}),
             "capture_funnel_restart": int(len(segments) > 1)}
        if self.result is not None:
            r = self.result
            a.update(capture_energy_lost=r.energy_lost, capture_energy_lost_formula=r.energy_lost_formula,
                     capture_momentum_jump=float(np.linalg.norm(r.momentum_after - r.momentum_before)),
                     # ν's jump (base and joints; the wheels' rates, with wheels, jump by −a_iᵀΔω_b, THEORY §12c)
                     capture_velocity_jump=(r.v_plus - r.v_minus)[:self.plant_before.nv].tolist(),
                     capture_impulse=r.impulse.tolist(),
                     capture_target_momentum=r.target_momentum.tolist())
        if len(segments) > 1:
            _, f, sign = segments[-1]
            a.update(capture_funnel_rho0=f.rho0.tolist(), capture_funnel_rho_inf=f.rho_inf.tolist(),
                     capture_funnel_l=f.l.tolist(), capture_funnel_delta=f.delta.tolist(),
                     capture_funnel_sign=sign.tolist())
        return a


def funnel_bounds(t: np.ndarray, segments) -> tuple[np.ndarray, np.ndarray]:
    """(lower, upper) bounds at times t of a funnel restarted along the run: ``segments`` is
    [(t_start, funnel, sign)], each active from t_start (its time origin) until the next."""
    t = np.asarray(t, dtype=float)
    m = segments[0][1].m
    lo, hi = np.zeros((t.size, m)), np.zeros((t.size, m))
    for i, (t0, f, sign) in enumerate(segments):
        t1 = segments[i + 1][0] if i + 1 < len(segments) else np.inf
        sel = (t >= t0 - 1e-12) & (t < t1 - 1e-12)
        if np.any(sel):
            lo[sel], hi[sel] = f.bounds(t[sel] - t0, sign)
    return lo, hi
