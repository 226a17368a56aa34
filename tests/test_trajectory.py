"""Desired trajectories (THEORY §6): g_d, V_d = (g_d⁻¹ ġ_d)^∨ and V̇_d must agree with each other.

Every check is against finite differences of the trajectory's own pose (matrix
differences, not the library's log), so an error in a twist formula, a frame
(body vs inertial) or a time scaling shows.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import expm, logm
from scipy.spatial.transform import Rotation

from ffsm import Circle, FunctionTrajectory, PointToPoint
from ffsm.errors import ControlError

H_POSE = 1e-5  # central difference of g_d: truncation ~h², round-off ~1e-16/h
H_TWIST = 1e-5


def _hat(w):
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def _pose(R, p):
    g = np.eye(4)
    g[:3, :3] = R
    g[:3, 3] = p
    return g


def _twist_fd(traj, t, h=H_POSE):
    """(g⁻¹ ġ)^∨ with ġ by central differences of the 4×4 matrices."""
    g = traj.sample(t)[0]
    gdot = (traj.sample(t + h)[0] - traj.sample(t - h)[0]) / (2 * h)
    X = np.linalg.solve(g, gdot)
    W = X[:3, :3]
    return np.concatenate([X[:3, 3], [W[2, 1], W[0, 2], W[1, 0]]]), W


def _accel_fd(traj, t, h=H_TWIST):
    return (traj.sample(t + h)[1] - traj.sample(t - h)[1]) / (2 * h)


def _check_consistent(traj, times, atol=1e-7, rtol=1e-6):
    for t in times:
        g, V, A = traj.sample(t)
        assert g.shape == (4, 4) and V.shape == (6,) and A.shape == (6,)
        R = g[:3, :3]
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
        np.testing.assert_allclose(g[3], [0, 0, 0, 1], atol=0)
        Vfd, W = _twist_fd(traj, t)
        np.testing.assert_allclose(W, -W.T, atol=1e-7)  # g⁻¹ġ is in se(3)
        np.testing.assert_allclose(V, Vfd, rtol=rtol, atol=atol)
        np.testing.assert_allclose(A, _accel_fd(traj, t), rtol=rtol, atol=atol)


# ----------------------------------------------------------------------------- Circle
def test_circle_default_plane_matches_formula_and_derivatives():
    c = Circle([1.0, 2.0, 0.5], 0.2, 0.5, phase=0.3)
    for t in (0.0, 1.7, 12.0):
        g, V, A = c.sample(t)
        a = 0.5 * t + 0.3
        np.testing.assert_allclose(g[:3, 3], [1.0 + 0.2 * np.cos(a), 2.0 + 0.2 * np.sin(a), 0.5], atol=1e-15)
        np.testing.assert_allclose(g[:3, :3], np.eye(3), atol=0)
        np.testing.assert_allclose(V[3:], 0.0, atol=0)
        assert np.linalg.norm(V[:3]) == pytest.approx(0.2 * 0.5, rel=1e-14)  # speed r Ω
        assert np.linalg.norm(A[:3]) == pytest.approx(0.2 * 0.25, rel=1e-14)  # centripetal r Ω²
    _check_consistent(c, np.linspace(0.0, 13.0, 7))


def test_circle_tilted_plane_and_attitude_body_frame():
    R = Rotation.from_rotvec([0.4, -0.7, 1.1]).as_matrix()
    c = Circle([0.3, -0.2, 1.0], 0.35, 1.3, u=(1.0, 1.0, 0.0), w=(0.0, 1.0, 2.0), orientation=R)
    # the circle stays in the plane spanned by u and w, at radius r from the centre
    n = np.cross([1.0, 1.0, 0.0], [0.0, 1.0, 2.0])
    for t in np.linspace(0, 5, 11):
        d = c.position(t) - c.center
        assert abs(d @ n) < 1e-13
        assert np.linalg.norm(d) == pytest.approx(0.35, rel=1e-13)
    # the twist is the *body* twist: with R ≠ I it is not the inertial velocity
    _, V, _ = c.sample(0.8)
    p_dot = (c.position(0.8 + 1e-6) - c.position(0.8 - 1e-6)) / 2e-6
    np.testing.assert_allclose(R @ V[:3], p_dot, atol=1e-8)
    assert np.linalg.norm(V[:3] - p_dot) > 0.1
    _check_consistent(c, np.linspace(0.0, 6.0, 9))


def _check_sample_many(traj, times):
    """The simulator samples the whole grid at once (``sample_many``): it must equal ``sample``."""
    G, V, A = traj.sample_many(times)
    assert G.shape == (len(times), 4, 4) and V.shape == A.shape == (len(times), 6)
    for k, t in enumerate(times):
        g, v, a = traj.sample(float(t))
        np.testing.assert_allclose(G[k], g, rtol=0, atol=1e-13)
        np.testing.assert_allclose(V[k], v, rtol=0, atol=1e-13)
        np.testing.assert_allclose(A[k], a, rtol=0, atol=1e-13)


def test_circle_sample_many_equals_sample():
    _check_sample_many(Circle([0, 0, 0], 0.2, 0.5), np.linspace(0, 3, 5))
    R = Rotation.from_rotvec([0.4, -0.7, 1.1]).as_matrix()
    _check_sample_many(Circle([0.3, -0.2, 1.0], 0.35, 1.3, phase=0.2, u=(1.0, 1.0, 0.0), w=(0.0, 1.0, 2.0),
                              orientation=R), np.linspace(-1, 6, 15))


@pytest.mark.parametrize("radius", [0.0, -0.1, float("nan")])
def test_circle_refuses_bad_radius(radius):
    with pytest.raises(ControlError, match="radius"):
        Circle([0, 0, 0], radius, 0.5)


@pytest.mark.parametrize("R", [np.diag([1.0, 1.0, -1.0]), 2 * np.eye(3), np.ones((3, 3)), np.eye(2)])
def test_circle_refuses_non_rotation(R):
    with pytest.raises(ControlError, match="not a rotation"):
        Circle([0, 0, 0], 0.2, 0.5, orientation=R)


@pytest.mark.parametrize("u, w", [((1.0, 0.0, 0.0), (2.0, 0.0, 0.0)), ((0.0, 0.0, 0.0), (0.0, 1.0, 0.0))])
def test_circle_refuses_degenerate_plane(u, w):
    with pytest.raises(ControlError, match="plane"):
        Circle([0, 0, 0], 0.2, 0.5, u=u, w=w)


# ----------------------------------------------------------------------------- PointToPoint
def _p2p_poses():
    g0 = _pose(Rotation.from_rotvec([0.3, -0.2, 0.5]).as_matrix(), [0.4, -0.1, 0.9])
    g1 = _pose(Rotation.from_rotvec([-0.6, 0.9, 0.1]).as_matrix(), [0.1, 0.5, 0.6])
    return g0, g1


def test_point_to_point_endpoints_and_rest():
    g0, g1 = _p2p_poses()
    traj = PointToPoint(g0, g1, duration=2.5, t0=1.0)
    for t in (-1.0, 0.0, 0.5, 1.0):
        g, V, A = traj.sample(t)
        np.testing.assert_allclose(g, g0, atol=1e-14)
        np.testing.assert_array_equal(V, 0.0)
        np.testing.assert_array_equal(A, 0.0)
    for t in (3.5, 4.0, 100.0):
        g, V, A = traj.sample(t)
        np.testing.assert_allclose(g, g1, atol=1e-12)
        np.testing.assert_array_equal(V, 0.0)
        np.testing.assert_array_equal(A, 0.0)
    # it moves in between
    g, V, _ = traj.sample(2.25)
    assert np.linalg.norm(V) > 0.1 and np.abs(g - g0).max() > 0.05 and np.abs(g - g1).max() > 0.05


def test_point_to_point_follows_the_geodesic():
    """At mid-time the quintic is at s = ½, so (g0⁻¹ g_mid)² = g0⁻¹ g1 (the geodesic's midpoint)."""
    g0, g1 = _p2p_poses()
    traj = PointToPoint(g0, g1, duration=2.0)
    M = np.linalg.solve(g0, traj.sample(1.0)[0])
    np.testing.assert_allclose(M @ M, np.linalg.solve(g0, g1), atol=1e-12)
    # and every pose lies on g0 exp(s X) with the scalar s of the quintic
    X = np.linalg.solve(g0, g1)
    Xlog = np.real(logm(X))
    for t, s in ((0.5, 0.103515625), (1.5, 0.896484375)):  # 10τ³ − 15τ⁴ + 6τ⁵ at τ = ¼, ¾
        np.testing.assert_allclose(traj.sample(t)[0], g0 @ expm(s * Xlog), atol=1e-12)


def test_point_to_point_derivatives_consistent():
    g0, g1 = _p2p_poses()
    traj = PointToPoint(g0, g1, duration=2.5, t0=0.5)
    _check_consistent(traj, np.linspace(0.6, 2.9, 8))
    # C²: twist and acceleration are continuous at the window's ends (both vanish there)
    for t in (0.5, 3.0):
        for dt in (-1e-6, 1e-6):
            _, V, A = traj.sample(t + dt)
            assert np.abs(V).max() < 1e-9 and np.abs(A).max() < 1e-4


def test_point_to_point_sample_many_equals_sample():
    g0, g1 = _p2p_poses()
    times = np.concatenate([[-1.0, 0.5], np.linspace(0.5, 3.0, 21), [3.0, 7.0]])
    _check_sample_many(PointToPoint(g0, g1, duration=2.5, t0=0.5), times)
    # a pure translation (ω = 0: the small-angle branch of the batch exponential)
    _check_sample_many(PointToPoint(g0, _pose(g0[:3, :3], [1.0, 2.0, 3.0]), duration=2.0), np.linspace(0, 2, 9))
    # a tiny rotation
    tiny = _pose(g0[:3, :3] @ Rotation.from_rotvec([1e-8, 0, 2e-8]).as_matrix(), [0.5, 0.0, 0.1])
    _check_sample_many(PointToPoint(g0, tiny, duration=1.0), np.linspace(0, 1, 7))


def test_point_to_point_refuses_bad_input():
    g0, g1 = _p2p_poses()
    for T in (0.0, -1.0, float("nan")):
        with pytest.raises(ControlError, match="duration"):
            PointToPoint(g0, g1, T)
    half_turn = _pose(g0[:3, :3] @ Rotation.from_rotvec([0, 0, np.pi]).as_matrix(), [1.0, 0, 0])
    with pytest.raises(ControlError, match="half-turn"):
        PointToPoint(g0, half_turn, 1.0)


# ----------------------------------------------------------------------------- FunctionTrajectory
A_RATE, B_RATE = 0.7, -0.4  # R(t) = Rz(a t) Rx(b t)


def _fn_pose(t):
    R = Rotation.from_rotvec([0, 0, A_RATE * t]).as_matrix() @ Rotation.from_rotvec([B_RATE * t, 0, 0]).as_matrix()
    p = np.array([np.sin(t), np.cos(2 * t), 0.5 * t * t])
    return _pose(R, p)


def _fn_pdot(t):
    return np.array([np.cos(t), -2 * np.sin(2 * t), t]), np.array([-np.sin(t), -4 * np.cos(2 * t), 1.0])


def _fn_twist(t):
    """Body twist: ω = Rx(bt)ᵀ a e_z + b e_x, v = Rᵀ ṗ."""
    R = _fn_pose(t)[:3, :3]
    Rx = Rotation.from_rotvec([B_RATE * t, 0, 0]).as_matrix()
    w = A_RATE * Rx.T @ [0, 0, 1.0] + B_RATE * np.array([1.0, 0, 0])
    return np.concatenate([R.T @ _fn_pdot(t)[0], w])


def _fn_accel(t):
    """v̇ = −ω × v + Rᵀ p̈, ω̇ = −a b e_x × (Rx(bt)ᵀ e_z)."""
    R = _fn_pose(t)[:3, :3]
    Rx = Rotation.from_rotvec([B_RATE * t, 0, 0]).as_matrix()
    V = _fn_twist(t)
    vd = -np.cross(V[3:], V[:3]) + R.T @ _fn_pdot(t)[1]
    wd = -A_RATE * B_RATE * np.cross([1.0, 0, 0], Rx.T @ [0, 0, 1.0])
    return np.concatenate([vd, wd])


def test_function_trajectory_analytic_derivatives_are_consistent():
    traj = FunctionTrajectory(_fn_pose, _fn_twist, _fn_accel)
    for t in (0.0, 0.9, 2.3):
        g, V, A = traj.sample(t)
        np.testing.assert_array_equal(V, _fn_twist(t))  # given derivatives are passed through
        np.testing.assert_array_equal(A, _fn_accel(t))
    _check_consistent(traj, np.linspace(-1.0, 3.0, 7))


def test_function_trajectory_finite_difference_derivatives_match_analytic():
    traj = FunctionTrajectory(_fn_pose)  # twist and acceleration by differences on the group
    for t in np.linspace(-1.0, 3.0, 9):
        g, V, A = traj.sample(t)
        np.testing.assert_allclose(g, _fn_pose(t), atol=0)
        np.testing.assert_allclose(V, _fn_twist(t), rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(A, _fn_accel(t), rtol=1e-6, atol=1e-6)
    # only the acceleration by differences
    traj2 = FunctionTrajectory(_fn_pose, twist=_fn_twist)
    np.testing.assert_allclose(traj2.sample(1.1)[2], _fn_accel(1.1), rtol=1e-6, atol=1e-6)


def test_function_trajectory_refuses_bad_values():
    with pytest.raises(ControlError, match="non-finite or wrongly shaped"):
        FunctionTrajectory(lambda t: np.full((4, 4), np.nan)).sample(0.0)
    with pytest.raises(ControlError, match="t = 0.5"):
        FunctionTrajectory(_fn_pose, twist=lambda t: np.zeros(5), accel=lambda t: np.zeros(6)).sample(0.5)
    with pytest.raises(ControlError, match="non-finite or wrongly shaped"):
        FunctionTrajectory(_fn_pose, twist=_fn_twist, accel=lambda t: np.full(6, np.inf)).sample(1.0)
    with pytest.raises(ControlError):
        FunctionTrajectory(lambda t: np.eye(3), twist=lambda t: np.zeros(6),
                           accel=lambda t: np.zeros(6)).sample(0.0)
