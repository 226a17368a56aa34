"""Property tests of the SO(3)/SE(3) algebra in :mod:`ffsm.lie` (THEORY §1).

Every identity is checked against an independent computation: the matrix
commutator, ``scipy.linalg.expm``, ``scipy.spatial.transform.Rotation``, a long
series of dexp or finite differences of the matrix exponential.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.linalg import expm
from scipy.spatial.transform import Rotation

from ffsm import lie

# deadline=None: the first call of each numba function compiles (or loads its cache)
PROP = settings(max_examples=60, deadline=None)
FEW = settings(max_examples=25, deadline=None)


# ----------------------------------------------------------------------------- strategies
def _vec(n: int, bound: float):
    return arrays(np.float64, n, elements=st.floats(-bound, bound, allow_nan=False, allow_infinity=False))


vec3 = _vec(3, 10.0)
twist6 = _vec(6, 5.0)


@st.composite
def unit_axis(draw):
    a = draw(_vec(3, 1.0).filter(lambda x: np.linalg.norm(x) > 0.1))
    return a / np.linalg.norm(a)


@st.composite
def rotation(draw):
    """Any rotation, angle in [0, π]."""
    return lie.exp_so3(draw(unit_axis()) * draw(st.floats(0.0, np.pi)))


@st.composite
def se3_pose(draw):
    return lie.pose(draw(rotation()), draw(_vec(3, 5.0)))


@st.composite
def twist_small_angle(draw, max_angle: float = np.pi - 1e-3):
    """A twist whose rotation angle is below ``max_angle`` (log∘exp = id there)."""
    w = draw(unit_axis()) * draw(st.floats(0.0, max_angle))
    return np.concatenate([draw(_vec(3, 5.0)), w])


def _rel(a, b) -> float:
    return float(np.abs(np.asarray(a) - np.asarray(b)).max() / max(1.0, np.abs(b).max()))


# ----------------------------------------------------------------------------- hat / vee
@PROP
@given(vec3, vec3)
def test_hat3_is_cross_product_and_vee3_inverts_it(w, x):
    W = lie.hat3(w)
    np.testing.assert_allclose(W, -W.T, atol=0)
    np.testing.assert_allclose(W @ x, np.cross(w, x), rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(lie.vee3(W), w)


@PROP
@given(arrays(np.float64, (3, 3), elements=st.floats(-10, 10)))
def test_vee3_reads_the_skew_part(M):
    np.testing.assert_allclose(lie.hat3(lie.vee3(M)), 0.5 * (M - M.T), rtol=0, atol=1e-14)


@PROP
@given(twist6)
def test_hat6_vee6_inverse(V):
    X = lie.hat6(V)
    assert X.shape == (4, 4)
    np.testing.assert_array_equal(X[3], np.zeros(4))
    np.testing.assert_array_equal(X[:3, 3], V[:3])
    np.testing.assert_array_equal(lie.vee6(X), V)


# ----------------------------------------------------------------------------- SO(3) exp / log
@PROP
@given(unit_axis(), st.floats(0.0, np.pi - 1e-3))
def test_log_exp_so3_is_identity_below_pi(a, th):
    w = a * th
    R = lie.exp_so3(w)
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-14)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-14)
    np.testing.assert_allclose(R, expm(lie.hat3(w)), atol=1e-14)
    np.testing.assert_allclose(lie.log_so3(R), w, rtol=0, atol=1e-12)


@PROP
@given(unit_axis(), st.floats(1e-12, 1e-6))
def test_exp_log_so3_near_zero(a, th):
    w = a * th
    R = lie.exp_so3(w)
    np.testing.assert_allclose(R, expm(lie.hat3(w)), atol=1e-16)
    w2 = lie.log_so3(R)
    # relative accuracy of the rotation vector, not only of R
    assert np.linalg.norm(w2 - w) <= 1e-9 * th


@PROP
@given(unit_axis(), st.floats(1e-9, 1e-3))
def test_log_so3_near_pi_reproduces_R(a, eps):
    th = np.pi - eps
    R = lie.exp_so3(a * th)
    w = lie.log_so3(R)
    assert np.linalg.norm(w) <= np.pi + 1e-15
    assert np.abs(lie.exp_so3(w) - R).max() <= 1e-9
    # below π the rotation vector is unique: same axis, same sign
    np.testing.assert_allclose(w, a * th, rtol=0, atol=1e-9)


@pytest.mark.parametrize(
    "axis", [(1, 0, 0), (0, 1, 0), (0, 0, 1), (1, 1, 0), (1, -1, 1), (0.3, -0.2, 0.9), (-1, 0, 0)]
)
def test_log_so3_at_exactly_pi(axis):
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    R = 2.0 * np.outer(a, a) - np.eye(3)  # rotation by π about a
    w = lie.log_so3(R)
    assert np.linalg.norm(w) == pytest.approx(np.pi, abs=1e-12)
    assert abs(abs(w @ a) - np.pi) < 1e-12  # ±a: both are the same rotation
    np.testing.assert_allclose(lie.exp_so3(w), R, atol=1e-14)


@PROP
@given(st.integers(0, 2**32 - 1))
def test_exp_log_so3_on_uniform_rotations(seed):
    R = Rotation.random(random_state=seed).as_matrix()
    w = lie.log_so3(R)
    assert np.linalg.norm(w) <= np.pi + 1e-12
    np.testing.assert_allclose(lie.exp_so3(w), R, atol=1e-13)
    np.testing.assert_allclose(w, Rotation.from_matrix(R).as_rotvec(), atol=1e-9)


# ----------------------------------------------------------------------------- SE(3) exp / log
@PROP
@given(st.one_of(twist6, twist_small_angle()))
def test_exp_se3_matches_expm_of_hat6(V):
    g = lie.exp_se3(V)
    G = expm(lie.hat6(V))
    assert _rel(g, G) < 1e-12


@PROP
@given(_vec(3, 5.0), unit_axis(), st.floats(1e-12, 1e-6))
def test_exp_se3_near_zero_angle(v, a, th):
    V = np.concatenate([v, a * th])
    assert _rel(lie.exp_se3(V), expm(lie.hat6(V))) < 1e-14
    np.testing.assert_allclose(lie.log_se3(lie.exp_se3(V)), V, rtol=0, atol=1e-12)


@PROP
@given(_vec(3, 5.0), unit_axis(), st.floats(1e-6, 1e-2))
def test_log_exp_se3_small_angles_keep_full_precision(v, a, th):
    # the range where (1 − cosθ)-based coefficients of J_l⁻¹ lose their digits
    V = np.concatenate([v, a * th])
    g = lie.exp_se3(V)
    assert _rel(g, expm(lie.hat6(V))) < 1e-14
    np.testing.assert_allclose(lie.log_se3(g), V, rtol=0, atol=1e-13)


@PROP
@given(twist_small_angle())
def test_log_exp_se3_is_identity_below_pi(V):
    np.testing.assert_allclose(lie.log_se3(lie.exp_se3(V)), V, rtol=0, atol=1e-10)


@PROP
@given(_vec(3, 5.0), unit_axis(), st.floats(1e-9, 1e-3))
def test_log_exp_se3_near_pi(v, a, eps):
    V = np.concatenate([v, a * (np.pi - eps)])
    g = lie.exp_se3(V)
    np.testing.assert_allclose(lie.log_se3(g), V, rtol=0, atol=1e-9)
    assert _rel(lie.exp_se3(lie.log_se3(g)), g) < 1e-9


@PROP
@given(se3_pose())
def test_exp_log_se3_is_identity(g):
    V = lie.log_se3(g)
    assert np.linalg.norm(V[3:]) <= np.pi + 1e-12
    assert _rel(lie.exp_se3(V), g) < 1e-9


@PROP
@given(se3_pose())
def test_inv_se3(g):
    np.testing.assert_allclose(lie.inv_se3(g) @ g, np.eye(4), atol=1e-13)
    np.testing.assert_allclose(lie.inv_se3(g), np.linalg.inv(g), atol=1e-12)


# ----------------------------------------------------------------------------- adjoints
@PROP
@given(se3_pose(), twist6)
def test_Ad_is_conjugation(g, V):
    # Ad_g V = (g V̂ g⁻¹)^∨ (the definition behind [[R, p̂R], [0, R]])
    lhs = lie.Ad(g) @ V
    rhs = lie.vee6(g @ lie.hat6(V) @ np.linalg.inv(g))
    np.testing.assert_allclose(lhs, rhs, rtol=1e-12, atol=1e-12)


@PROP
@given(se3_pose(), se3_pose())
def test_Ad_of_product(g, h):
    np.testing.assert_allclose(lie.Ad(g @ h), lie.Ad(g) @ lie.Ad(h), rtol=1e-12, atol=1e-12)


@PROP
@given(se3_pose())
def test_Ad_of_inverse(g):
    Ai = lie.Ad_inv(g)
    np.testing.assert_allclose(Ai, np.linalg.inv(lie.Ad(g)), rtol=1e-11, atol=1e-11)
    np.testing.assert_allclose(Ai @ lie.Ad(g), np.eye(6), atol=1e-12)
    np.testing.assert_allclose(Ai, lie.Ad(lie.inv_se3(g)), atol=1e-13)


@PROP
@given(twist6, twist6)
def test_ad_is_matrix_commutator(V, W):
    Vh, Wh = lie.hat6(V), lie.hat6(W)
    np.testing.assert_allclose(lie.ad(V) @ W, lie.vee6(Vh @ Wh - Wh @ Vh), rtol=1e-12, atol=1e-12)
    # antisymmetry of the bracket
    np.testing.assert_allclose(lie.ad(V) @ W, -(lie.ad(W) @ V), rtol=1e-12, atol=1e-12)


@PROP
@given(se3_pose(), twist6)
def test_Ad_conjugates_ad(g, V):
    lhs = lie.Ad(g) @ lie.ad(V) @ lie.Ad_inv(g)
    rhs = lie.ad(lie.Ad(g) @ V)
    np.testing.assert_allclose(lhs, rhs, rtol=1e-11, atol=1e-11)


@PROP
@given(twist6, st.floats(-2.0, 2.0))
def test_Ad_of_exp_is_exp_of_ad(V, t):
    # Ad_{exp(tV̂)} = expm(t ad_V): ties Ad and ad together
    np.testing.assert_allclose(lie.Ad(lie.exp_se3(t * V)), expm(t * lie.ad(V)), rtol=1e-10, atol=1e-10)


# ----------------------------------------------------------------------------- quaternions
@st.composite
def quaternion(draw):
    q = draw(_vec(4, 1.0).filter(lambda x: np.linalg.norm(x) > 0.1))
    return q / np.linalg.norm(q)


@st.composite
def quaternion_near_half_turn(draw):
    """w ≈ 0: the rotations near π where Shepperd's branches take over."""
    xyz = draw(unit_axis())
    w = draw(st.floats(-1e-6, 1e-6))
    q = np.append(xyz, w)
    return q / np.linalg.norm(q)


@PROP
@given(st.one_of(quaternion(), quaternion_near_half_turn()), st.floats(0.1, 10.0))
def test_quat_to_rot_matches_scipy_xyzw(q, scale):
    R = lie.quat_to_rot(q)
    np.testing.assert_allclose(R, Rotation.from_quat(q).as_matrix(), atol=1e-14)  # scipy: (x, y, z, w)
    np.testing.assert_allclose(lie.quat_to_rot(-q), R, atol=1e-15)  # q and −q: same rotation
    np.testing.assert_allclose(lie.quat_to_rot(scale * q), R, atol=1e-14)  # normalizes its input
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-14)


@PROP
@given(st.one_of(quaternion(), quaternion_near_half_turn()))
def test_quat_round_trip_both_signs(q):
    for s in (1.0, -1.0):
        q2 = lie.rot_to_quat(lie.quat_to_rot(s * q))
        assert q2[3] >= 0.0
        assert np.linalg.norm(q2) == pytest.approx(1.0, abs=1e-15)
        # the same rotation, so ±q; with w ≥ 0 the sign is q's unless w = 0
        assert min(np.abs(q2 - q).max(), np.abs(q2 + q).max()) < 1e-12
        if abs(q[3]) > 1e-3:
            np.testing.assert_allclose(q2, np.sign(q[3]) * q, atol=1e-13)


@PROP
@given(st.integers(0, 2**32 - 1))
def test_rot_to_quat_matches_scipy(seed):
    R = Rotation.random(random_state=seed).as_matrix()
    q = lie.rot_to_quat(R)
    qs = Rotation.from_matrix(R).as_quat()  # (x, y, z, w)
    assert min(np.abs(q - qs).max(), np.abs(q + qs).max()) < 1e-12
    np.testing.assert_allclose(lie.quat_to_rot(q), R, atol=1e-13)


@pytest.mark.parametrize("axis", [(1, 0, 0), (0, 1, 0), (0, 0, 1), (1, 1, 1), (1, -2, 0.5)])
def test_rot_to_quat_at_half_turn(axis):
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    R = 2.0 * np.outer(a, a) - np.eye(3)
    q = lie.rot_to_quat(R)
    assert abs(q[3]) < 1e-15
    assert abs(abs(q[:3] @ a) - 1.0) < 1e-14
    np.testing.assert_allclose(lie.quat_to_rot(q), R, atol=1e-15)


# ----------------------------------------------------------------------------- dexp⁻¹
def _dexp_series(u, w, terms: int = 40):
    """dexp_u(w) = Σ_k ad_u^k w / (k+1)! (left trivialized: d/dt exp(u + t w) = dexp_u(w)^ exp(u))."""
    A = lie.ad(u)
    out = np.zeros(6)
    term = np.array(w, dtype=float)
    fact = 1.0
    for k in range(terms):
        fact *= k + 1
        out += term / fact
        term = A @ term
    return out


def _fd_left_dexp(u, w, t=1e-6):
    """(d/dt exp(û + t ŵ)) exp(−û), by central differences of scipy's expm."""
    D = (expm(lie.hat6(u + t * w)) - expm(lie.hat6(u - t * w))) / (2 * t)
    return lie.vee6(D @ expm(-lie.hat6(u)))


def _fd_right_dexp(u, w, t=1e-6):
    """exp(−û) (d/dt exp(û + t ŵ)) = dexp_{−u}(w): the form RKMK uses with g ← g exp(V̂h)."""
    D = (expm(lie.hat6(u + t * w)) - expm(lie.hat6(u - t * w))) / (2 * t)
    return lie.vee6(expm(-lie.hat6(u)) @ D)


@FEW
@given(_vec(6, 1.0), _vec(6, 1.0))
def test_reference_dexp_series_matches_finite_differences(u, w):
    # validates the reference used below, on |u| ~ 1 where dexp is far from I
    np.testing.assert_allclose(_dexp_series(u, w), _fd_left_dexp(u, w), rtol=0, atol=1e-7)
    np.testing.assert_allclose(_dexp_series(-u, w), _fd_right_dexp(u, w), rtol=0, atol=1e-7)


def _norm_ad(u) -> float:
    return float(np.linalg.norm(lie.ad(u), 2))


@PROP
@given(_vec(6, 1.0).filter(lambda x: np.linalg.norm(x) > 1e-3), st.floats(1e-3, 3e-2), twist6)
def test_dexp_inv_inverts_dexp_to_fourth_order(u_dir, r, V):
    u = u_dir / np.linalg.norm(u_dir) * r
    for uu in (u, -u):
        err = np.linalg.norm(_dexp_series(uu, lie.dexp_inv_se3(uu, V)) - V)
        # truncated after B_2 (B_3 = 0): the first term left out is −B_4/4! ad_u⁴ = ad_u⁴/720
        bound = _norm_ad(uu) ** 4 / 720.0 * 1.5 * np.linalg.norm(V) + 1e-14 * (1 + np.linalg.norm(V))
        assert err <= bound


def test_dexp_inv_truncation_is_fourth_order():
    rng = np.random.default_rng(1)
    for _ in range(5):
        u = rng.normal(size=6)
        u /= np.linalg.norm(u)
        V = rng.normal(size=6)
        errs = [np.linalg.norm(_dexp_series(h * u, lie.dexp_inv_se3(h * u, V)) - V) for h in (0.2, 0.1, 0.05)]
        assert errs[0] > 0.0
        # halving u divides the error by ~16 (fourth order), not 8 (third) or 4
        assert 12.0 < errs[0] / errs[1] < 20.0
        assert 12.0 < errs[1] / errs[2] < 20.0


@FEW
@given(_vec(6, 1.0).filter(lambda x: np.linalg.norm(x) > 1e-3), st.floats(0.05, 0.3), _vec(6, 1.0))
def test_dexp_inv_defining_property_by_finite_differences(u_dir, r, V):
    # with u̇ = dexp⁻¹_{−u}(V): exp(−û) d/dt exp(û) = V̂ (body velocity of g0 exp(u(t)))
    u = u_dir / np.linalg.norm(u_dir) * r
    w = lie.dexp_inv_se3(-u, V)
    err = np.linalg.norm(_fd_right_dexp(u, w) - V)
    assert err <= _norm_ad(u) ** 4 / 720.0 * 1.5 * np.linalg.norm(V) + 1e-8
    # the exact inverse would do no better than the truncation: the check has teeth
    assert np.linalg.norm(_fd_right_dexp(u, V) - V) > 10 * err or np.linalg.norm(lie.ad(u) @ V) < 1e-6


# ----------------------------------------------------------------------------- attitude error
@PROP
@given(rotation(), unit_axis(), st.floats(-np.pi + 1e-6, np.pi - 1e-6))
def test_rot_error_vee_is_sin_phi_axis(Rd, a, phi):
    R = Rd @ lie.exp_so3(phi * a)
    e = lie.rot_error_vee(Rd, R)
    np.testing.assert_allclose(e, np.sin(phi) * a, rtol=0, atol=1e-13)
    # swapping the arguments flips the sign; identical attitudes give zero
    np.testing.assert_allclose(lie.rot_error_vee(R, Rd), -np.sin(phi) * a, rtol=0, atol=1e-13)
    np.testing.assert_allclose(lie.rot_error_vee(Rd, Rd), np.zeros(3), atol=1e-15)


@PROP
@given(rotation(), unit_axis(), st.floats(1e-12, 1e-6))
def test_rot_error_vee_small_angle(Rd, a, phi):
    e = lie.rot_error_vee(Rd, Rd @ lie.exp_so3(phi * a))
    np.testing.assert_allclose(e, phi * a, rtol=0, atol=1e-15 + 1e-3 * phi)


@PROP
@given(rotation(), _vec(3, 5.0))
def test_pose_assembles_homogeneous_matrix(R, p):
    g = lie.pose(R, p)
    np.testing.assert_array_equal(g[:3, :3], R)
    np.testing.assert_array_equal(g[:3, 3], p)
    np.testing.assert_array_equal(g[3], [0, 0, 0, 1])
