"""The SE(3) tracking error, the switching surface's affine dynamics and the damped solve (THEORY §6, §8).

- se3_error: e_o = sin φ · axis; ė and ë = Π V̇_t + h against finite differences along a
  smooth 6-D motion of both the tool and the desired pose.
- task_terms/surface_terms: F̂ + Ĝτ predicts ṡ along a free motion of the nominal model
  (integrated with the library's RKMK4 at small steps): the finite-difference error is O(h).
- Task and damped_solve refusals and limits.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import expm
from scipy.spatial.transform import Rotation

import ffsm
from ffsm.algorithms.kernels import frame_world_pose
from ffsm.control.kernels import damped_solve, inside, se3_error, surface_terms, task_terms
from ffsm.errors import ControlError, ModelError
from ffsm.model import load_urdf_string
from ffsm.sim.integrator import rkmk4_step
from ffsm.testing import KNOWN_ARM_TOOLS, known_arm_urdf


def _hat6(V):
    X = np.zeros((4, 4))
    w = V[3:]
    X[:3, :3] = [[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]]
    X[:3, 3] = V[:3]
    return X


def _pose(R, p):
    g = np.eye(4)
    g[:3, :3] = R
    g[:3, 3] = p
    return g


class ScrewMotion:
    """g(t) = g0 exp(f(t) X̂): body twist V = f'(t) X, V̇ = f''(t) X (exact, full 6-D)."""

    def __init__(self, g0, X, f, fd, fdd):
        self.g0, self.X, self.f, self.fd, self.fdd = g0, np.asarray(X, float), f, fd, fdd

    def __call__(self, t):
        return self.g0 @ expm(self.f(t) * _hat6(self.X)), self.fd(t) * self.X, self.fdd(t) * self.X


def _motions(seed):
    rng = np.random.default_rng(seed)
    gt0 = _pose(Rotation.from_rotvec(rng.normal(size=3) * 0.8).as_matrix(), rng.normal(size=3))
    gd0 = gt0 @ _pose(Rotation.from_rotvec(rng.normal(size=3) * 0.3).as_matrix(), rng.normal(size=3) * 0.1)
    tool = ScrewMotion(gt0, rng.normal(size=6), lambda t: np.sin(t) + 0.3 * t, lambda t: np.cos(t) + 0.3,
                       lambda t: -np.sin(t))
    desired = ScrewMotion(gd0, rng.normal(size=6), lambda t: t + 0.2 * t * t, lambda t: 1 + 0.4 * t,
                          lambda t: 0.4 + 0 * t)
    return tool, desired


def _error_at(tool, desired, t):
    gt, Vt, At = tool(t)
    gd, Vd, Ad = desired(t)
    e, ed, Pi, h = se3_error(gt, Vt, gd, Vd, Ad)
    return e, ed, Pi @ At + h


# ----------------------------------------------------------------------------- se3_error
@pytest.mark.parametrize("phi", [0.0, 0.3, 1.0, 1.5, 2.5])
def test_orientation_error_is_sin_phi_axis(phi):
    rng = np.random.default_rng(3)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    Rd = Rotation.from_rotvec(rng.normal(size=3)).as_matrix()
    Rt = Rd @ Rotation.from_rotvec(phi * axis).as_matrix()
    pt, pd = rng.normal(size=3), rng.normal(size=3)
    e, ed, Pi, h = se3_error(_pose(Rt, pt), np.zeros(6), _pose(Rd, pd), np.zeros(6), np.zeros(6))
    np.testing.assert_allclose(e[:3], pt - pd, atol=1e-15)
    np.testing.assert_allclose(e[3:], np.sin(phi) * axis, atol=1e-14)
    np.testing.assert_allclose(ed, 0.0, atol=0)
    # Π = blockdiag(R_t, E(R_e)), E = ½(tr R_e I − R_eᵀ)
    Re = Rd.T @ Rt
    np.testing.assert_allclose(Pi[:3, :3], Rt, atol=0)
    np.testing.assert_allclose(Pi[3:, 3:], 0.5 * (np.trace(Re) * np.eye(3) - Re.T), atol=1e-15)
    np.testing.assert_array_equal(Pi[:3, 3:], 0.0)
    np.testing.assert_array_equal(Pi[3:, :3], 0.0)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_error_rate_against_finite_differences(seed):
    tool, desired = _motions(seed)
    h = 1e-5
    for t in (0.0, 0.4, 1.1):
        e, ed, _ = _error_at(tool, desired, t)
        e_fd = (_error_at(tool, desired, t + h)[0] - _error_at(tool, desired, t - h)[0]) / (2 * h)
        np.testing.assert_allclose(ed, e_fd, rtol=1e-6, atol=1e-8)
        assert np.abs(ed[3:]).max() > 1e-2  # the orientation part is really exercised


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_error_acceleration_is_pi_vdot_plus_h(seed):
    tool, desired = _motions(seed)
    h = 1e-5
    for t in (0.0, 0.4, 1.1):
        _, _, edd = _error_at(tool, desired, t)
        edd_fd = (_error_at(tool, desired, t + h)[1] - _error_at(tool, desired, t - h)[1]) / (2 * h)
        np.testing.assert_allclose(edd, edd_fd, rtol=1e-6, atol=1e-7)


def test_error_acceleration_depends_on_the_tool_acceleration_through_pi():
    """ë is affine in V̇_t with the matrix Π: changing V̇_t by δ changes ë by Π δ."""
    tool, desired = _motions(5)
    gt, Vt, _ = tool(0.3)
    gd, Vd, Ad = desired(0.3)
    e, ed, Pi, h = se3_error(gt, Vt, gd, Vd, Ad)
    delta = np.arange(1.0, 7.0)
    assert np.abs(Pi @ delta).min() > 1e-3
    # h does not depend on V̇_t, so ë(V̇_t + δ) − ë(V̇_t) = Π δ holds by construction; check h's other
    # dependencies instead: it must change with V̇_d (the −ẇ_d term)
    h2 = se3_error(gt, Vt, gd, Vd, Ad + delta)[3]
    np.testing.assert_allclose(h - h2, _pi_wd(gt, gd) @ delta, atol=1e-12)


def _pi_wd(gt, gd):
    """∂ẇ_d/∂V̇_d = blockdiag(R_d, E R_eᵀ)."""
    Rd, Rt = gd[:3, :3], gt[:3, :3]
    Re = Rd.T @ Rt
    E = 0.5 * (np.trace(Re) * np.eye(3) - Re.T)
    M = np.zeros((6, 6))
    M[:3, :3] = Rd
    M[3:, 3:] = E @ Re.T
    return M


# ----------------------------------------------------------------------------- F̂ + Ĝτ predicts ṡ
THETA_P2 = np.array([0.3, 1.2])
THETA_ARM = np.array([0.2, -0.4, 0.1, -2.0, 0.2, 1.9, 0.6])


@pytest.fixture(scope="module")
def arm():
    return load_urdf_string(known_arm_urdf(), tools=KNOWN_ARM_TOOLS)


class Surface:
    """s(t) along a free motion of ``model`` driven by τ(t) (nominal model = plant)."""

    def __init__(self, model, task, funnel, traj, q0, v0, tau_fn, lam, t0):
        self.model, self.traj, self.tau_fn, self.t0 = model, traj, tau_fn, t0
        a = model.arrays
        self.a = a
        self.body, self.off = model.frame(task.frame)
        self.sel = task.index
        self.f = funnel.for_task(task.m)
        self.lam = np.full(task.m, lam)
        self.q0, self.v0 = q0, v0
        gt = frame_world_pose(a.parent, a.jtype, a.placement, a.S, q0, self.body, self.off)
        gd, Vd, Ad = traj.sample(t0)
        e0 = se3_error(gt, np.zeros(6), gd, Vd, Ad)[0][self.sel]
        self.sign = self.f.sign(e0)

    def terms(self, t, q, v):
        a, f = self.a, self.f
        gt = frame_world_pose(a.parent, a.jtype, a.placement, a.S, q, self.body, self.off)
        gd, Vd, Ad = self.traj.sample(t)
        e, ed, fe, Be, _ = task_terms(a.parent, a.jtype, a.placement, a.S, a.I6, a.gravity, q, v, self.body,
                                      self.off, gt, gd, Vd, Ad, self.sel, np.zeros(6), False)
        rho = f.rho(t)
        assert inside(e, rho, f.delta, self.sign)
        return surface_terms(e, ed, fe, Be, f.rho0, f.rho_inf, f.l, f.delta, self.sign, self.lam, t)

    def advance(self, t, h):
        a = self.a
        taus = np.array([self.tau_fn(t), self.tau_fn(t + h / 2), self.tau_fn(t + h)])
        return rkmk4_step(a.parent, a.jtype, a.placement, a.S, a.I6, a.gravity, self.q0, self.v0, taus,
                          np.zeros((3, 6)), h)

    def prediction_error(self, h):
        t = self.t0
        _, _, s0, F, G = self.terms(t, self.q0, self.v0)
        q1, v1 = self.advance(t, h)
        s1 = self.terms(t + h, q1, v1)[2]
        predicted = F + G @ self.tau_fn(t)
        return np.abs((s1 - s0) / h - predicted).max(), np.abs(predicted).max()


def _check_first_order(surf):
    errs = []
    for h in (2e-4, 1e-4, 5e-5):
        err, scale = surf.prediction_error(h)
        errs.append(err)
    assert scale > 1.0  # ṡ is not trivially small
    assert errs[-1] < 1e-3 * scale
    # one-sided difference: error ≈ ½ s̈ h, halves with h (a wrong F̂ would leave an O(1) floor)
    assert errs[1] < 0.6 * errs[0] and errs[2] < 0.6 * errs[1], errs


def test_surface_prediction_p2_planar_position():
    model = ffsm.planar_2dof()
    task = ffsm.Task.of("planar_position")
    funnel = ffsm.Funnel(0.1, 0.005, 1.0, 0.2)
    q0 = model.configuration(THETA_P2)
    v0 = np.array([0.01, -0.02, 0.0, 0.0, 0.0, 0.03, 0.2, -0.3])
    pt = ffsm.frame_pose(model, q0)[:3, 3]
    t0 = 0.7
    # a circle through a point 2 cm from the tool at t0, moving (V_d and V̇_d ≠ 0)
    c0 = ffsm.Circle(np.zeros(3), 0.2, 0.5)
    offset = pt - c0.position(t0) + np.array([0.015, -0.01, 0.0])
    traj = ffsm.Circle(offset, 0.2, 0.5)
    surf = Surface(model, task, funnel, traj, q0, v0, lambda t: np.array([3.0 * np.sin(2 * t), -2.0 + t]),
                   30.0, t0)
    _check_first_order(surf)


def test_surface_prediction_7dof_full_pose(arm):
    task = ffsm.Task.of("pose")
    funnel = ffsm.Funnel([0.1, 0.1, 0.1, 0.3, 0.3, 0.3], [0.005] * 3 + [0.01] * 3, 1.0, 0.5)
    q0 = arm.configuration(THETA_ARM)
    rng = np.random.default_rng(7)
    v0 = np.concatenate([rng.normal(size=6) * 0.02, rng.normal(size=7) * 0.2])
    g_tool = ffsm.frame_pose(arm, q0)
    t0 = 0.4
    # desired: a point-to-point motion, in its window at t0 (V_d, V̇_d ≠ 0), 1–3 cm / 0.05–0.1 rad off
    g_start = g_tool @ _pose(Rotation.from_rotvec([0.05, -0.08, 0.06]).as_matrix(), [0.02, -0.01, 0.015])
    g_goal = g_start @ _pose(Rotation.from_rotvec([0.2, 0.1, -0.3]).as_matrix(), [0.1, 0.05, -0.05])
    traj = ffsm.PointToPoint(g_start, g_goal, duration=4.0)
    assert np.linalg.norm(traj.sample(t0)[1]) > 0.01 and np.linalg.norm(traj.sample(t0)[2]) > 0.01
    surf = Surface(arm, task, funnel, traj, q0, v0,
                   lambda t: np.array([2.0, -1.0, 0.5, 1.5, -0.3, 0.2, 0.1]) * (1 + np.sin(3 * t)), 10.0, t0)
    _check_first_order(surf)


def test_surface_terms_match_their_definitions():
    """ε = T(e/ρ), ε̇ = r(ė − ρ̇e/ρ), s = ε̇ + Λε and G = r ⊙ B_e, computed here independently."""
    f = ffsm.Funnel(0.1, 0.005, 1.0, 0.2, m=2)
    e, ed = np.array([-0.03, 0.01]), np.array([0.2, -0.1])
    fe, Be = np.array([1.0, -2.0]), np.array([[1.0, 2.0, 0.5], [0.3, -1.0, 4.0]])
    sign, lam, t = np.array([-1.0, 1.0]), np.array([30.0, 20.0]), 0.8
    eps, epsd, s, F, G = surface_terms(e, ed, fe, Be, f.rho0, f.rho_inf, f.l, f.delta, sign, lam, t)
    rho = f.rho(t)
    rhod = -f.l * (f.rho0 - f.rho_inf) * np.exp(-f.l * t)
    z = e / rho
    d = 0.2
    # component 0 has e(0) < 0, component 1 e(0) ≥ 0
    T = np.array([0.5 * np.log(d * (1 + z[0]) / (d - z[0])), 0.5 * np.log((d + z[1]) / (d * (1 - z[1])))])
    Tp = np.array([0.5 * (1 / (1 + z[0]) + 1 / (d - z[0])), 0.5 * (1 / (d + z[1]) + 1 / (1 - z[1]))])
    r = Tp / rho
    np.testing.assert_allclose(eps, T, rtol=1e-14)
    np.testing.assert_allclose(epsd, r * (ed - rhod * e / rho), rtol=1e-13)
    np.testing.assert_allclose(s, epsd + lam * eps, rtol=1e-13)
    np.testing.assert_allclose(G, r[:, None] * Be, rtol=1e-14)


# ----------------------------------------------------------------------------- Task
def test_task_presets_and_selection():
    t = ffsm.Task.of("planar_position")
    assert t.m == 2 and t.names == ["x", "y"]
    np.testing.assert_array_equal(t.selection, [[1, 0, 0, 0, 0, 0], [0, 1, 0, 0, 0, 0]])
    assert ffsm.Task.of("pose").m == 6 and ffsm.Task.of("orientation").names == ["rx", "ry", "rz"]
    custom = ffsm.Task.of(["rz", "x"])  # sorted into the layout of e
    assert custom.components == (0, 5) and custom.names == ["x", "rz"]


def test_task_refuses_more_components_than_joints():
    p2 = ffsm.planar_2dof()
    with pytest.raises(ControlError, match=r"3 components \(x, y, z\) but the model 'P2' has only 2 joints"):
        ffsm.Task.of("position").check_model(p2)
    with pytest.raises(ControlError, match="only 2 joints"):
        ffsm.PPASTDO(p2, ffsm.Task.of("pose"), ffsm.Funnel(0.1, 0.005, 1.0, 0.2))
    ffsm.Task.of(["x", "rz"]).check_model(p2)  # m = n is fine


def test_task_refuses_unknown_components_and_frames():
    with pytest.raises(ControlError, match="component 'w' unknown"):
        ffsm.Task.of(["x", "w"])
    with pytest.raises(ControlError, match="components 'full' unknown"):
        ffsm.Task.of("full")
    with pytest.raises(ControlError, match="non-empty and distinct"):
        ffsm.Task.of(["x", "x"])
    with pytest.raises(ControlError, match="non-empty and distinct"):
        ffsm.Task.of([])
    with pytest.raises(ModelError, match="no frame named 'gripper'"):
        ffsm.Task.of("planar_position", frame="gripper").check_model(ffsm.planar_2dof())


# ----------------------------------------------------------------------------- damped_solve
def test_damped_solve_is_the_exact_pseudo_inverse_when_well_conditioned():
    rng = np.random.default_rng(0)
    for m, n in ((2, 2), (3, 7), (6, 7)):
        G = rng.normal(size=(m, n))
        u = rng.normal(size=m)
        tau, singular = damped_solve(G, u, 1e-3, 0.05)
        assert not singular
        np.testing.assert_allclose(G @ tau, u, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(tau, np.linalg.pinv(G) @ u, rtol=1e-10, atol=1e-12)


def test_damped_solve_flags_and_stays_finite_when_rank_deficient():
    rng = np.random.default_rng(1)
    G = rng.normal(size=(3, 5))
    G[2] = 2.0 * G[0]  # rank 2
    u = np.array([1.0, -1.0, 5.0])  # not in the range of G
    tau, singular = damped_solve(G, u, 1e-3, 0.05)
    assert singular
    assert np.all(np.isfinite(tau))
    smax = np.linalg.svd(G, compute_uv=False)[0]
    # damped least squares: ‖τ‖ ≤ ‖u‖ / (2 λ) with λ = damping · σ_max
    assert np.linalg.norm(tau) <= np.linalg.norm(u) / (2 * 0.05 * smax) * (1 + 1e-9)
    # near singular (σ_min/σ_max = 1e-6): flagged, and far smaller than the undamped pseudo-inverse
    G2 = G.copy()
    G2[2] = 2.0 * G[0] + 1e-6 * smax * rng.normal(size=5)
    tau2, singular2 = damped_solve(G2, u, 1e-3, 0.05)
    assert singular2 and np.all(np.isfinite(tau2))
    assert np.linalg.norm(tau2) < 1e-3 * np.linalg.norm(np.linalg.pinv(G2) @ u)
    # just above the threshold: no damping
    U, sv, Vt = np.linalg.svd(G2, full_matrices=False)
    G3 = U @ np.diag([sv[0], sv[1], 2e-3 * sv[0]]) @ Vt
    tau3, singular3 = damped_solve(G3, u, 1e-3, 0.05)
    assert not singular3
    np.testing.assert_allclose(G3 @ tau3, u, rtol=1e-9, atol=1e-9)
