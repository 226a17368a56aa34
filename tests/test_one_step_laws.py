"""Every control law pinned to its equations: one sample from a hand-chosen state (THEORY §5–§11).

Each test takes one sample of a built-in controller (through its public ``reset``/``step``)
from a state chosen by hand — σ ≠ 0 of both signs, several components, α above and below
α_min, |σ| above and below μ, s inside and outside a boundary layer — and compares every
output (τ, the logged e, ė, ε, s, F̂ + Ĝτ, D̂, α, margin) and every state update (z, ζ, α of
the observer, w of super-twisting) with THEORY's equations, written out below in plain numpy,
to round-off.

The reference is independent of the controller kernels: the tool dynamics V̇_t = a_t + A_t τ
come from the public rigid-body algorithms (CRBA, RNEA, frame Jacobian and drift:
A_t = J_t H⁻¹[0; I], a_t = −J_t H⁻¹c + J̇_t ν, §5, cross-checked against J_g M*⁻¹), while the
kernels use ABA; the SE(3) error and its derivatives (§6) are matrix products of Ṙ = R ω̂, the
funnel (§7), the surface and its affine dynamics (§8) and the laws (§9–§11) are transcribed,
and Ĝ⁺ is numpy's pseudo-inverse.

Two states: P2 (THEORY §13, planar position, m = n = 2, the base moved, turned and drifting)
and the 7-DOF Panda on its satellite (full pose, m = 6 < n = 7, a different funnel per component).
PP-ASTDO is parametrized by its observer discretisation (:data:`OBSERVER_SCHEMES`): a new
discretisation is one more entry, with its constructor options and its one-step formula.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import pytest
from scipy.linalg import block_diag
from scipy.spatial.transform import Rotation

import ffsm
from ffsm.control.kernels import surface_terms, task_terms
from ffsm.model import load_urdf_string
from ffsm.testing import KNOWN_ARM_TOOLS, known_arm_urdf

TS = 2e-3  # not the default 1 ms: a law that ignored T_s would show


# ============================================================================ reference (plain numpy)
def hat(w):
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def vee(W):
    return np.array([W[2, 1], W[0, 2], W[1, 0]])


def E_of(R):
    """E(R) = ½(tr(R) I − Rᵀ) (THEORY §6); linear in R, so Ė = E(Ṙ)."""
    return 0.5 * (np.trace(R) * np.eye(3) - R.T)


def sgn(x):
    return np.sign(x)


def tool_dynamics_ref(model, q, v, frame=None):
    """(V_t, a_t, A_t): V_t = J_t ν and V̇_t = a_t + A_t τ with A_t = J_t H⁻¹[0; I],
    a_t = −J_t H⁻¹ c + J̇_t ν (THEORY §3, §5), from CRBA/RNEA/Jacobians (the kernels use ABA)."""
    n = model.n
    J = ffsm.frame_jacobian(model, q, frame)
    H = ffsm.mass_matrix(model, q)
    c = ffsm.bias_force(model, q, v)
    A_t = J @ np.linalg.solve(H, np.vstack([np.zeros((6, n)), np.eye(n)]))
    a_t = -J @ np.linalg.solve(H, c) + ffsm.frame_drift(model, q, v, frame)
    # the other form of §5, through the generalized Jacobian and inertia (the base is free, Ψ-independent)
    Jg, _ = ffsm.generalized_jacobian(model, q, frame)
    np.testing.assert_allclose(A_t, Jg @ np.linalg.inv(ffsm.generalized_inertia(model, q)),
                               rtol=1e-9, atol=1e-9 * np.abs(A_t).max())
    return J @ v, a_t, A_t


def se3_error_ref(gt, Vt, gd, Vd, Vdd):
    """(e, ė, Π, h) with ë = Π V̇_t + h, h = Π̇ V_t − ẇ_d (THEORY §6).

    e = [p_t − p_d; ½(R_e − R_eᵀ)^∨], R_e = R_dᵀ R_t; Π = blockdiag(R_t, E(R_e));
    ė = Π V_t − w_d, w_d = [ṗ_d; E R_eᵀ ω_d]; body twists, so Ṙ_t = R_t ω̂_t, Ṙ_d = R_d ω̂_d, ṗ_d = R_d v_d.
    """
    Rt, pt, Rd, pd = gt[:3, :3], gt[:3, 3], gd[:3, :3], gd[:3, 3]
    vd, wd, vdd, wdd = Vd[:3], Vd[3:], Vdd[:3], Vdd[3:]
    Re = Rd.T @ Rt
    e = np.concatenate([pt - pd, vee(0.5 * (Re - Re.T))])
    Pi = block_diag(Rt, E_of(Re))
    w_d = np.concatenate([Rd @ vd, E_of(Re) @ Re.T @ wd])
    edot = Pi @ Vt - w_d
    Rt_dot, Rd_dot = Rt @ hat(Vt[3:]), Rd @ hat(wd)
    Re_dot = Rd_dot.T @ Rt + Rd.T @ Rt_dot
    Pi_dot = block_diag(Rt_dot, E_of(Re_dot))
    w_d_dot = np.concatenate([Rd_dot @ vd + Rd @ vdd,
                              E_of(Re_dot) @ Re.T @ wd + E_of(Re) @ Re_dot.T @ wd + E_of(Re) @ Re.T @ wdd])
    return e, edot, Pi, Pi_dot @ Vt - w_d_dot


def performance_ref(funnel, t):
    """(ρ, ρ̇, ρ̈) of ρ(t) = (ρ0 − ρ∞) e^{−lt} + ρ∞ (THEORY §7)."""
    d = (funnel.rho0 - funnel.rho_inf) * np.exp(-funnel.l * t)
    return d + funnel.rho_inf, -funnel.l * d, funnel.l**2 * d


def transform_ref(z, delta, sign):
    """(T(z), T'(z), T''(z)) of the modified transformation, each side of the funnel (THEORY §7)."""
    up = sign > 0  # e(0) ≥ 0: z ∈ (−δ, 1)
    with np.errstate(invalid="ignore", divide="ignore"):  # np.where evaluates the other side's formula too
        T = np.where(up, 0.5 * np.log((delta + z) / (delta * (1 - z))), 0.5 * np.log(delta * (1 + z) / (delta - z)))
        T1 = np.where(up, 0.5 * (1 / (delta + z) + 1 / (1 - z)), 0.5 * (1 / (1 + z) + 1 / (delta - z)))
        T2 = np.where(up, 0.5 * (-1 / (delta + z) ** 2 + 1 / (1 - z) ** 2),
                      0.5 * (-1 / (1 + z) ** 2 + 1 / (delta - z) ** 2))
    return T, T1, T2


@dataclass
class Terms:
    """Everything one sample computes before its control law, by the reference."""

    e: np.ndarray
    edot: np.ndarray
    fe: np.ndarray      # ë = f_e + B_e τ (selected rows)
    Be: np.ndarray
    Vt: np.ndarray
    eps: np.ndarray
    epsdot: np.ndarray
    s: np.ndarray
    F: np.ndarray       # ṡ = F̂ + Ĝ τ
    G: np.ndarray
    margin: np.ndarray
    Mstar: np.ndarray   # M̂*, for the least-acceleration solve when n > m (THEORY §6)


def terms_ref(model, task, funnel, sign, lam, t, q, v, gt, gd, Vd, Vdd, V_meas=None) -> Terms:
    """THEORY §5–§8 at one sample: tool dynamics, SE(3) error, funnel, surface s = ε̇ + Λε, F̂, Ĝ."""
    Vt, a_t, A_t = tool_dynamics_ref(model, q, v, task.frame)
    if V_meas is not None:  # a measured tool twist replaces Ĵ_t ν; the dynamics stay nominal (§12)
        Vt = np.asarray(V_meas, float)
    e6, ed6, Pi, h = se3_error_ref(gt, Vt, gd, Vd, Vdd)
    S = task.selection
    e, ed = S @ e6, S @ ed6
    fe, Be = S @ (Pi @ a_t + h), S @ Pi @ A_t  # ë = S(Π(a_t + A_t τ) + Π̇V_t − ẇ_d)
    rho, rhod, rhodd = performance_ref(funnel, t)
    delta = funnel.delta
    z = e / rho
    T, T1, T2 = transform_ref(z, delta, sign)
    r = T1 / rho
    w = ed - rhod / rho * e
    epsdot = r * w                                            # ε̇ = r(ė − ρ̇ρ⁻¹e)
    s = epsdot + lam * T                                      # s = ε̇ + Λε
    zdot = ed / rho - e * rhod / rho**2
    rdot = T2 * zdot / rho - T1 * rhod / rho**2               # r = T'(z)/ρ
    F = rdot * w + r * (fe - (rhodd / rho - rhod**2 / rho**2) * e - rhod / rho * ed) + lam * epsdot  # §8
    G = r[:, None] * Be                                       # Ĝ = R S Π A_t
    lo, hi = np.where(sign > 0, -delta, -1.0), np.where(sign > 0, 1.0, delta)
    margin = np.minimum(z - lo, hi - z)
    return Terms(e, ed, fe, Be, Vt, T, epsdot, s, F, G, margin, ffsm.generalized_inertia(model, q))


def pinv_solve(A, u, Mstar):
    """τ with A τ = u (THEORY §6): A⁺u when n = m, the least-acceleration M̂*(A M̂*)⁺u when n > m;
    A is well conditioned in every state here."""
    if A.shape[0] == A.shape[1]:
        return np.linalg.pinv(A) @ u
    return Mstar @ np.linalg.pinv(A @ Mstar) @ u


def switch_ref(s, phi):
    """sgn(s), or sat(s/φ) where φ > 0 (THEORY §9's boundary layer)."""
    return np.where(phi > 0, np.clip(s / np.where(phi > 0, phi, 1.0), -1.0, 1.0), sgn(s))


# ============================================================================ the hand-chosen states
@dataclass
class Case:
    """One sample's world: nominal model, task, funnel, the reset measurement (which fixes the
    funnel's sides) and the sample's measurement and desired motion, at t − t0 = ``t``."""

    model: ffsm.Model
    task: ffsm.Task
    funnel: ffsm.Funnel
    meas0: ffsm.Measurement
    desired0: ffsm.Desired
    meas: ffsm.Measurement
    desired: ffsm.Desired
    t: float
    sign: np.ndarray
    lam: np.ndarray
    ref: Terms = field(init=False)

    def __post_init__(self):
        self.ref = terms_ref(self.model, self.task, self.funnel, self.sign, self.lam, self.t, self.meas.q,
                             self.meas.v, self.meas.g_tool, *self.desired, V_meas=self.meas.V_tool)

    def sample(self, ctrl, state=None):
        """reset, optionally load the controller's state, then one step at t; returns τ."""
        ctrl.reset(0.0, self.meas0, self.desired0)
        np.testing.assert_array_equal(ctrl.sign, self.sign)
        if state is not None:
            ctrl.state[:] = state
        tau = ctrl.step(self.t, self.meas, self.desired, TS)
        assert ctrl.signals["status"] == 0 and not ctrl.signals["singular"]
        return tau


def _pose(R, p):
    g = np.eye(4)
    g[:3, :3] = R
    g[:3, 3] = p
    return g


def _rot(rotvec):
    return Rotation.from_rotvec(rotvec).as_matrix()


def _desired_at(gt, e_pos, rotvec, V, Vdot):
    """g_d with p_t − p_d = e_pos and R_e = R_dᵀR_t = exp(rotvec^), i.e. e_o = sin φ · axis."""
    return ffsm.Desired(_pose(gt[:3, :3] @ _rot(rotvec).T, gt[:3, 3] - np.asarray(e_pos)), np.asarray(V, float),
                        np.asarray(Vdot, float))


def _case(model, task, funnel, lam, theta, base_p, base_rotvec, v, e0, rot0, e, rot, Vd, Vdd, t, V_meas=None):
    q = model.configuration(theta, base_p, Rotation.from_rotvec(base_rotvec).as_quat())
    gt = ffsm.frame_pose(model, q, task.frame)
    v = np.asarray(v, float)
    meas = ffsm.Measurement(q, v, gt, None if V_meas is None else np.asarray(V_meas, float))
    desired0 = _desired_at(gt, e0, rot0, Vd, Vdd)
    sign = np.where(task.selection @ se3_error_ref(gt, np.zeros(6), *desired0)[0] >= 0, 1.0, -1.0)  # §7: sgn e(0)
    return Case(model, task, funnel.for_task(task.m), ffsm.Measurement(q, v, gt), desired0, meas,
                _desired_at(gt, e, rot, Vd, Vdd), t, sign, np.broadcast_to(np.asarray(lam, float), (task.m,)).copy())


@functools.cache
def _panda():
    return load_urdf_string(known_arm_urdf(), tools=KNOWN_ARM_TOOLS)


@functools.cache
def case(name: str) -> Case:
    if name.startswith("p2"):
        # P2 (THEORY §13): e(0) = (+3, −5) cm, so x has its overshoot side below (z ∈ (−δ, 1)) and y above;
        # at the sample x sits on its overshoot side (e < 0) and y on its main side
        return _case(
            ffsm.planar_2dof(), ffsm.Task.of("planar_position"), ffsm.Funnel(0.1, 0.005, [1.0, 1.6], [0.2, 0.35]),
            lam=[30.0, 22.0], theta=[0.3, 1.2], base_p=[0.2, -0.1, 0.05], base_rotvec=[0.05, -0.03, 0.4],
            v=[0.01, -0.02, 0.004, 0.02, -0.01, 0.03, 0.2, -0.3], e0=[0.03, -0.05, 0.0], rot0=[0.0, 0.0, 0.0],
            e=[-0.006, -0.021, 0.004], rot=[0.0, 0.0, 0.02], Vd=[0.174, 0.312, 0.018, 0.02, -0.01, 0.3],
            Vdd=[-0.1, 0.04, 0.02, 0.0, 0.05, -0.2], t=0.4,
            V_meas=[0.11, -0.23, 0.02, 0.01, -0.02, 0.35] if name == "p2_measured_twist" else None)
    if name == "panda_pose":
        # the 7-DOF Panda on its satellite, full pose (n > m), a different funnel per component
        return _case(
            _panda(), ffsm.Task.of("pose"),
            ffsm.Funnel([0.05, 0.06, 0.05, 0.2, 0.25, 0.2], [0.005, 0.004, 0.006, 0.01, 0.012, 0.01],
                        [1.0, 1.3, 0.8, 1.1, 0.9, 1.5], [0.2, 0.3, 0.5, 0.25, 0.4, 1.0]),
            lam=[30.0, 25.0, 28.0, 15.0, 18.0, 20.0], theta=[0.2, -0.4, 0.1, -2.0, 0.2, 1.9, 0.6],
            base_p=[0.3, -0.2, 0.1], base_rotvec=[0.2, -0.1, 0.3],
            v=[0.01, -0.02, 0.015, 0.02, -0.01, 0.015, 0.3, -0.2, 0.1, 0.25, -0.3, 0.2, -0.15],
            e0=[0.02, -0.015, 0.01], rot0=[-0.06, 0.05, 0.08], e=[-0.002, -0.01, 0.008], rot=[0.02, -0.03, 0.05],
            Vd=[0.03, -0.02, 0.05, 0.1, -0.05, 0.08], Vdd=[-0.05, 0.1, 0.02, -0.1, 0.2, 0.05], t=0.3)
    raise KeyError(name)


CASES = ["p2", "panda_pose"]


def assert_roundoff(actual, expected, what, rtol=1e-10):
    """|actual − expected| ≤ rtol · max|expected| (entry by entry against the block's scale)."""
    actual, expected = np.asarray(actual, float), np.asarray(expected, float)
    scale = max(np.abs(expected).max(), 1e-300)
    err = np.abs(actual - expected).max()
    assert err <= rtol * scale, f"{what}: |Δ| = {err:.3g} > {rtol:g}·{scale:.3g}\n{actual}\n{expected}"


def assert_logged_terms(ctrl, c: Case):
    """The sample's logged e, ė, ε, s and margin are THEORY §6–§8's."""
    sig, ref = ctrl.signals, c.ref
    for name, value in (("e", ref.e), ("edot", ref.edot), ("epsilon", ref.eps), ("s", ref.s),
                        ("margin", ref.margin)):
        assert_roundoff(sig[name], value, name)


# ============================================================================ surface terms (§5–§8)
@pytest.mark.parametrize("name", CASES + ["p2_measured_twist"])
def test_surface_terms_one_sample(name):
    """task_terms and surface_terms at one state: e, ė, f_e, B_e, V_t, ε, ε̇, s, F̂, Ĝ as THEORY §5–§8."""
    c = case(name)
    ref = c.ref
    m, a = c.task.m, c.model.arrays
    body, off = c.model.frame(c.task.frame)
    use_meas = c.meas.V_tool is not None
    e, ed, fe, Be, Vt = task_terms(a.parent, a.jtype, a.placement, a.S, a.I6, a.gravity, c.meas.q, c.meas.v, body,
                                   off, c.meas.g_tool, *c.desired, c.task.index,
                                   c.meas.V_tool if use_meas else np.zeros(6), use_meas)
    f = c.funnel
    eps, epsd, s, F, G = surface_terms(e, ed, fe, Be, f.rho0, f.rho_inf, f.l, f.delta, c.sign, c.lam, c.t)
    for what, got, want in (("e", e, ref.e), ("edot", ed, ref.edot), ("f_e", fe, ref.fe), ("B_e", Be, ref.Be),
                            ("V_t", Vt, ref.Vt), ("epsilon", eps, ref.eps), ("epsilon_dot", epsd, ref.epsdot),
                            ("s", s, ref.s), ("F", F, ref.F), ("G", G, ref.G)):
        assert_roundoff(got, want, what)
    # the state is the one the docstring promises: both sides of the funnel, s of both signs
    assert m >= 2 and np.all(ref.margin > 0.05)
    assert set(c.sign) == {-1.0, 1.0} and np.any(c.sign * ref.e < 0)
    assert np.all(np.abs(ref.s) > 1e-2) and set(sgn(ref.s)) == {-1.0, 1.0}
    assert np.all(np.abs(ref.F) > 1e-1)


# ============================================================================ PP-SMC (§9)
@pytest.mark.parametrize("name", CASES)
@pytest.mark.parametrize("layer", ["sign", "boundary_layer"])
def test_ppsmc_one_sample(name, layer):
    """τ = Ĝ⁺(−F̂ − K s − η ⊙ sgn(s)), or sat(s/φ) in the boundary layer (THEORY §9)."""
    c = case(name)
    m, ref = c.task.m, c.ref
    K = np.linspace(20.0, 35.0, m)
    eta = np.linspace(150.0, 400.0, m)[::-1]
    # the layer: every other component inside it (|s| < φ, linear) and the rest saturated
    phi = np.where(np.arange(m) % 2 == 0, 3.0, 0.4) * np.abs(ref.s) if layer == "boundary_layer" else np.zeros(m)
    ctrl = ffsm.PPSMC(c.model, c.task, c.funnel, lam=c.lam, K=K, eta=eta, phi=phi)
    tau = c.sample(ctrl)
    u = -ref.F - K * ref.s - eta * switch_ref(ref.s, phi)
    tau_ref = pinv_solve(ref.G, u, ref.Mstar)
    assert_roundoff(tau, tau_ref, "tau")
    assert_logged_terms(ctrl, c)
    assert_roundoff(ctrl.signals["sdot_hat"], ref.F + ref.G @ tau_ref, "F + G tau")
    assert_roundoff(ctrl.signals["sdot_hat"], -K * ref.s - eta * switch_ref(ref.s, phi), "sdot_hat = u")
    np.testing.assert_array_equal(ctrl.signals["D_hat"], 0.0)
    if layer == "boundary_layer":
        inside_layer = np.abs(ref.s) < phi
        assert inside_layer.any() and not inside_layer.all()


# ============================================================================ PP-ASTDO (§10)
def _load_observer(s, sigma, zeta, alpha):
    """PPASTDO's state vector [initialized, z, ζ, α, σ̃] for σ = s − z (σ̃: the implicit scheme's, unused here)."""
    return np.concatenate([[1.0], s - np.asarray(sigma), zeta, alpha, np.zeros(len(zeta))])


def _read_observer(state, m):
    """(z, ζ, α) from PPASTDO's state vector."""
    return state[1:1 + m], state[1 + m:1 + 2 * m], state[1 + 2 * m:1 + 3 * m]


@dataclass(frozen=True)
class ObserverScheme:
    """One discretisation of THEORY §10's observer: the PPASTDO options that select it, its one-step map
    ``reference(gains, Ts, s, z, zeta, alpha, sdot_hat, Dhat) -> (z⁺, ζ⁺, α⁺)`` (D̂ is observed before the
    step), and how (σ, ζ, α) sit in the controller's state vector (``load(s, σ, ζ, α)``, ``read(state, m)``)."""

    options: dict
    reference: Callable
    load: Callable = _load_observer
    read: Callable = _read_observer


def _alpha_rate(g, sigma, alpha):
    """α̇ = ω √(γ/2) sgn(|σ| − μ) while α > α_min, else η_α (THEORY §10)."""
    return np.where(alpha > g["alpha_min"], g["omega"] * np.sqrt(g["gamma"] / 2.0) * sgn(np.abs(sigma) - g["mu"]),
                    g["eta_alpha"])


def explicit_euler(g, Ts, s, z, zeta, alpha, sdot_hat, Dhat):
    """Explicit Euler of ż = F̂ + Ĝτ + D̂, ζ̇ = β sgn σ (β = 2 ε_β α) and α̇ at T_s (ppastdo.py).

    Not in THEORY §10: the step keeps α ≥ α_min/2 (a single step of the decreasing rate could
    otherwise make α negative)."""
    sigma = s - z
    beta = 2.0 * g["eps_beta"] * alpha
    return (z + Ts * (sdot_hat + Dhat), zeta + Ts * beta * sgn(sigma),
            np.maximum(alpha + Ts * _alpha_rate(g, sigma, alpha), 0.5 * g["alpha_min"]))


OBSERVER_SCHEMES = {
    "explicit_euler": ObserverScheme({"discretization": "explicit"}, explicit_euler),
}


def _observer_gains(m):
    """Per-component gains, none at a value (γ = 2, ε_β = 1) where a wrong factor would cancel."""
    k = np.arange(m)
    return {
        "K": 20.0 + 3.0 * k, "alpha0": 4.0 + 0.5 * k, "alpha_min": np.array([0.5, 0.8, 0.6, 0.7, 1.0, 0.9])[:m],
        "omega": 300.0 + 40.0 * k, "gamma": 3.0 + 0.5 * k, "mu": np.array([0.02, 0.01, 0.03, 0.015, 0.02, 0.025])[:m],
        "eps_beta": 0.7 + 0.2 * k, "eta_alpha": 40.0 + 5.0 * k,
    }


# (σ, ζ, α) before the sample, per component: every branch of α̇, σ of both signs
OBSERVER_STATES = {
    "p2": {
        "alpha_above_min": ([0.05, -0.004], [0.8, -1.5], [3.0, 2.0]),   # |σ| > μ grows, |σ| < μ shrinks
        "alpha_below_min": ([-0.003, 0.04], [-0.4, 0.9], [0.3, 0.5]),   # α ≤ α_min: α̇ = η_α
        "alpha_floor": ([0.01, -0.005], [0.2, 0.3], [0.6, 0.9]),         # shrinking past α_min/2: held there
    },
    "panda_pose": {
        # grow, η_α, shrink, η_α, grow, shrink
        "mixed": ([0.05, -0.03, 0.004, -0.002, -0.1, 0.005], [0.8, -1.2, 0.4, 0.1, -0.5, 0.6],
                  [6.0, 0.3, 4.0, 0.5, 2.5, 3.0]),
    },
}


def _observer_cases():
    for scheme in OBSERVER_SCHEMES:
        for name, states in OBSERVER_STATES.items():
            for label in states:
                yield pytest.param(scheme, name, label, id=f"{scheme}-{name}-{label}")


def _check_astdo_sample(ctrl, c: Case, scheme: ObserverScheme, g, z, zeta, alpha, tau):
    """THEORY §10 at one sample: σ = s − z, D̂ = α|σ|^½ sgn σ + ζ, τ = Ĝ⁺(−F̂ − K s − D̂), then the observer step."""
    ref, m = c.ref, c.task.m
    sigma = ref.s - z
    Dhat = alpha * np.sqrt(np.abs(sigma)) * sgn(sigma) + zeta
    tau_ref = pinv_solve(ref.G, -ref.F - g["K"] * ref.s - Dhat, ref.Mstar)
    sdot_hat = ref.F + ref.G @ tau_ref
    z1, zeta1, alpha1 = scheme.reference(g, TS, ref.s, z, zeta, alpha, sdot_hat, Dhat)
    assert_roundoff(tau, tau_ref, "tau")
    assert_logged_terms(ctrl, c)
    assert_roundoff(ctrl.signals["D_hat"], Dhat, "D_hat")
    assert_roundoff(ctrl.signals["sdot_hat"], sdot_hat, "F + G tau")
    z_new, zeta_new, alpha_new = scheme.read(ctrl.state, m)
    assert_roundoff(z_new, z1, "z+")
    # ζ and α move by T_s × a rate: compare the increments, so that round-off is judged against the step
    assert_roundoff(zeta_new - zeta, zeta1 - zeta, "zeta+ - zeta")
    assert_roundoff(alpha_new - alpha, alpha1 - alpha, "alpha+ - alpha")
    assert_roundoff(ctrl.signals["alpha"], alpha1, "logged alpha")
    return sigma


@pytest.mark.parametrize("scheme, name, label", list(_observer_cases()))
def test_ppastdo_one_sample(scheme, name, label):
    """One PP-ASTDO sample from a loaded observer state: D̂, τ, F̂ + Ĝτ and z⁺, ζ⁺, α⁺ (THEORY §10)."""
    c = case(name)
    m = c.task.m
    g = _observer_gains(m)
    sigma, zeta, alpha = (np.asarray(x, float) for x in OBSERVER_STATES[name][label])
    sch = OBSERVER_SCHEMES[scheme]
    ctrl = ffsm.PPASTDO(c.model, c.task, c.funnel, lam=c.lam, **g, **sch.options)
    tau = c.sample(ctrl, sch.load(c.ref.s, sigma, zeta, alpha))
    _check_astdo_sample(ctrl, c, sch, g, c.ref.s - sigma, zeta, alpha, tau)
    # the state exercises what its label says
    above = alpha > g["alpha_min"]
    if label == "alpha_above_min":
        assert above.all() and {True, False} == set(np.abs(sigma) > g["mu"])
    elif label == "alpha_below_min":
        assert not above.any()
    elif label == "alpha_floor":
        assert above.all() and np.all(np.abs(sigma) < g["mu"])
        assert np.all(alpha - TS * g["omega"] * np.sqrt(g["gamma"] / 2) < 0.5 * g["alpha_min"])
    else:
        assert above.any() and not above.all()
        assert {True, False} == set(np.abs(sigma[above]) > g["mu"][above])
    assert set(sgn(sigma)) == {-1.0, 1.0} and np.all(zeta != 0)


@pytest.mark.parametrize("scheme", list(OBSERVER_SCHEMES))
@pytest.mark.parametrize("name", CASES)
def test_ppastdo_first_sample_starts_the_observer(scheme, name):
    """z(0) = s(0), ζ(0) = 0, α(0) = α_0 (THEORY §10): D̂ = 0 at the first sample, then one observer step."""
    c = case(name)
    m = c.task.m
    g = _observer_gains(m)
    ctrl = ffsm.PPASTDO(c.model, c.task, c.funnel, lam=c.lam, **g, **OBSERVER_SCHEMES[scheme].options)
    tau = c.sample(ctrl)
    _check_astdo_sample(ctrl, c, OBSERVER_SCHEMES[scheme], g, c.ref.s.copy(), np.zeros(m), g["alpha0"], tau)
    np.testing.assert_array_equal(ctrl.signals["D_hat"], 0.0)


# ============================================================================ baselines (§11)
@pytest.mark.parametrize("name", CASES)
def test_super_twisting_one_sample(name):
    """τ = Ĝ⁺(−F̂ − K s − k₁|s|^½ sgn s − w), w⁺ = w + T_s k₂ sgn s (THEORY §11, Moreno & Osorio 2012)."""
    c = case(name)
    m, ref = c.task.m, c.ref
    K, k1, k2 = np.linspace(25.0, 32.0, m), np.linspace(20.0, 45.0, m), np.linspace(600.0, 300.0, m)
    w = np.array([0.7, -1.3, 0.4, -0.2, 1.1, -0.6])[:m]
    ctrl = ffsm.SuperTwisting(c.model, c.task, c.funnel, lam=c.lam, K=K, k1=k1, k2=k2)
    tau = c.sample(ctrl, np.concatenate([[0.0], w]))
    u = -ref.F - K * ref.s - k1 * np.sqrt(np.abs(ref.s)) * sgn(ref.s) - w
    tau_ref = pinv_solve(ref.G, u, ref.Mstar)
    assert_roundoff(tau, tau_ref, "tau")
    assert_logged_terms(ctrl, c)
    assert_roundoff(ctrl.signals["sdot_hat"], ref.F + ref.G @ tau_ref, "F + G tau")
    assert_roundoff(ctrl.state[1:1 + m] - w, TS * k2 * sgn(ref.s), "w+ - w")


@pytest.mark.parametrize("name", CASES)
@pytest.mark.parametrize("layer", ["sign", "boundary_layer"])
def test_task_smc_one_sample(name, layer):
    """s_c = ė + Λ_c e, τ = B_e⁺(−f_e − Λ_c ė − K s_c − η sgn s_c) (THEORY §11: §9's law on ė + Λe, no funnel)."""
    c = case(name)
    m, ref = c.task.m, c.ref
    lam_c, K, eta = np.linspace(8.0, 14.0, m), np.linspace(12.0, 6.0, m), np.linspace(0.3, 0.9, m)
    sc = ref.edot + lam_c * ref.e
    phi = np.where(np.arange(m) % 2 == 0, 2.5, 0.3) * np.abs(sc) if layer == "boundary_layer" else np.zeros(m)
    ctrl = ffsm.TaskSMC(c.model, c.task, c.funnel, lam=c.lam, lam_task=lam_c, K=K, eta=eta, phi=phi)
    tau = c.sample(ctrl)
    tau_ref = pinv_solve(ref.Be, -ref.fe - lam_c * ref.edot - K * sc - eta * switch_ref(sc, phi), ref.Mstar)
    assert_roundoff(tau, tau_ref, "tau")
    assert_logged_terms(ctrl, c)  # s is still the funnel's, logged with Λ = lam
    assert_roundoff(ctrl.signals["sdot_hat"], ref.F + ref.G @ tau_ref, "F + G tau")
    assert set(sgn(sc)) == {-1.0, 1.0}
    if layer == "boundary_layer":
        assert {True, False} == set(np.abs(sc) < phi)


@pytest.mark.parametrize("name", CASES)
def test_gjm_computed_torque_one_sample(name):
    """τ = (SΠÂ_t)⁺(−K_d ė − K_p e − S(Πâ_t + Π̇V_t − ẇ_d)) (THEORY §11)."""
    c = case(name)
    m, ref = c.task.m, c.ref
    Kp, Kd = np.linspace(300.0, 500.0, m), np.linspace(45.0, 30.0, m)
    ctrl = ffsm.GJMComputedTorque(c.model, c.task, c.funnel, lam=c.lam, Kp=Kp, Kd=Kd)
    tau = c.sample(ctrl)
    tau_ref = pinv_solve(ref.Be, -Kd * ref.edot - Kp * ref.e - ref.fe, ref.Mstar)
    assert_roundoff(tau, tau_ref, "tau")
    assert_logged_terms(ctrl, c)
    assert_roundoff(ctrl.signals["sdot_hat"], ref.F + ref.G @ tau_ref, "F + G tau")
