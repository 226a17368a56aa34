"""Prescribed-performance funnel and the modified error transformation (THEORY §7)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ffsm import Funnel
from ffsm.control.funnel import funnel_margin, inverse_transform, limits, performance, transform
from ffsm.control.kernels import inside
from ffsm.errors import ControlError

PROP = settings(max_examples=200, deadline=None)  # deadline=None: numba compiles on first call


def _T(z, delta, sign):
    return transform(np.array([float(z)]), np.array([float(delta)]), np.array([float(sign)]))


# ----------------------------------------------------------------------------- performance function
def test_performance_function_ends_and_derivatives():
    f = Funnel([0.1, 0.3], [0.005, 0.02], [1.0, 2.5], 0.2)
    np.testing.assert_allclose(f.rho(0.0), [0.1, 0.3], rtol=0, atol=1e-16)
    np.testing.assert_allclose(f.rho(50.0), [0.005, 0.02], rtol=1e-12)
    rho = f.rho(np.linspace(0, 10, 101))
    assert rho.shape == (101, 2)
    assert np.all(np.diff(rho, axis=0) < 0) and np.all(rho > f.rho_inf)  # decreasing, above ρ∞
    # the closed form, and the compiled kernel's derivatives against differences
    t, h = 0.7, 1e-5
    np.testing.assert_allclose(f.rho(t), (f.rho0 - f.rho_inf) * np.exp(-f.l * t) + f.rho_inf, rtol=1e-15)
    r, rd, rdd = performance(f.rho0, f.rho_inf, f.l, t)
    np.testing.assert_allclose(r, f.rho(t), rtol=1e-15)
    np.testing.assert_allclose(rd, (f.rho(t + h) - f.rho(t - h)) / (2 * h), rtol=1e-8)
    rdp, rdm = performance(f.rho0, f.rho_inf, f.l, t + h)[1], performance(f.rho0, f.rho_inf, f.l, t - h)[1]
    np.testing.assert_allclose(rdd, (rdp - rdm) / (2 * h), rtol=1e-8)


def test_scalars_broadcast_and_for_task():
    f = Funnel(0.1, 0.005, 1.0, 0.2)
    assert f.m == 1
    g = f.for_task(6)
    assert g.m == 6 and np.all(g.delta == 0.2) and np.all(g.rho0 == 0.1)
    assert g.for_task(6) is g
    with pytest.raises(ControlError, match="has 6 components, the task has 2"):
        g.for_task(2)
    with pytest.raises(ControlError, match="rho_inf has 2 values, expected 1 or 3"):
        Funnel([0.1, 0.1, 0.1], [0.01, 0.02], 1.0, 0.2)


# ----------------------------------------------------------------------------- modified transformation
@pytest.mark.parametrize("sign", [1.0, -1.0])
@pytest.mark.parametrize("delta", [0.05, 0.2, 1.0])
def test_transformation_is_zero_at_zero(sign, delta):
    eps, d1, d2 = _T(0.0, delta, sign)
    assert eps[0] == 0.0
    assert d1[0] == pytest.approx(0.5 * (1.0 / delta + 1.0))  # T'(0) = ½(1/δ + 1) (THEORY §10a)
    # the standard (unmodified) transformation would give S(0) = (1 − δ)/2 ≠ 0: here S(0) = 0
    assert inverse_transform(np.zeros(1), np.array([delta]), np.array([sign]))[0] == 0.0


@PROP
@given(delta=st.floats(0.01, 1.0), frac=st.floats(1e-9, 1 - 1e-9), sign=st.sampled_from([1.0, -1.0]))
def test_inverse_transformation_round_trip(delta, frac, sign):
    lo, hi = (-delta, 1.0) if sign > 0 else (-1.0, delta)
    z = lo + frac * (hi - lo)
    if not lo < z < hi:
        return
    eps = _T(z, delta, sign)[0]
    assert np.isfinite(eps[0])
    back = inverse_transform(eps, np.array([delta]), np.array([sign]))[0]
    assert abs(back - z) <= 1e-14
    # ε has the sign of z (T is increasing through T(0) = 0)
    assert np.sign(eps[0]) == np.sign(z) or abs(z) < 1e-15


@pytest.mark.parametrize("sign", [1.0, -1.0])
@pytest.mark.parametrize("delta", [0.2, 0.7, 1.0])
def test_derivatives_against_finite_differences(sign, delta):
    lo, hi = (-delta, 1.0) if sign > 0 else (-1.0, delta)
    zs = np.linspace(lo, hi, 23)[2:-2]  # away from the poles
    h = 1e-6
    m = zs.size
    dv, sv = np.full(m, delta), np.full(m, sign)
    eps, d1, d2 = transform(zs, dv, sv)
    ep, d1p, _ = transform(zs + h, dv, sv)
    em, d1m, _ = transform(zs - h, dv, sv)
    np.testing.assert_allclose(d1, (ep - em) / (2 * h), rtol=1e-6)
    np.testing.assert_allclose(d2, (d1p - d1m) / (2 * h), rtol=1e-6, atol=1e-6)
    assert np.all(d1 > 0)  # strictly increasing: a bijection onto R


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_closed_forms_of_both_cases(sign):
    d = 0.2
    z = np.array([-0.15, 0.0, 0.1, 0.15]) if sign > 0 else np.array([-0.9, -0.3, 0.0, 0.15])
    eps = transform(z, np.full(4, d), np.full(4, sign))[0]
    if sign > 0:
        expected = 0.5 * np.log((d + z) / (d * (1 - z)))
    else:
        expected = 0.5 * np.log(d * (1 + z) / (d - z))
    np.testing.assert_allclose(eps, expected, rtol=1e-15)


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_epsilon_finite_inside_and_unbounded_at_the_bounds(sign):
    d = 0.2
    lo, hi = (-d, 1.0) if sign > 0 else (-1.0, d)
    zl, zh = limits(np.array([d]), np.array([sign]))
    assert (zl[0], zh[0]) == (lo, hi)
    inner = np.linspace(lo, hi, 1001)[1:-1]
    eps = transform(inner, np.full(inner.size, d), np.full(inner.size, sign))[0]
    assert np.all(np.isfinite(eps)) and np.all(np.diff(eps) > 0)
    near = np.array([lo + 1e-12, hi - 1e-12])
    e_near = transform(near, np.full(2, d), np.full(2, sign))[0]
    assert e_near[0] < -10 and e_near[1] > 10


def test_bounds_for_both_signs_of_initial_error():
    f = Funnel(0.1, 0.005, 1.0, 0.2, m=2)
    sign = f.check_initial([-0.05, 0.05])
    np.testing.assert_array_equal(sign, [-1.0, 1.0])
    assert f.sign([0.0])[0] == 1.0  # e(0) = 0 counts as e(0) ≥ 0
    lo, hi = f.bounds(0.0, sign)
    np.testing.assert_allclose(lo, [-0.1, -0.02], rtol=1e-15)  # e(0) < 0: −ρ;  e(0) ≥ 0: −δρ
    np.testing.assert_allclose(hi, [0.02, 0.1], rtol=1e-15)  # e(0) < 0: δρ;  e(0) ≥ 0: ρ
    t = np.array([0.0, 2.0, 30.0])
    lo, hi = f.bounds(t, sign)
    rho = f.rho(t)
    np.testing.assert_allclose(hi[:, 1], rho[:, 1])
    np.testing.assert_allclose(lo[:, 1], -0.2 * rho[:, 1])
    np.testing.assert_allclose(lo[:, 0], -rho[:, 0])
    np.testing.assert_allclose(hi[:, 0], 0.2 * rho[:, 0])


def test_margin_and_inside_agree_with_the_bounds():
    f = Funnel(0.1, 0.005, 1.0, 0.2, m=2)
    sign = np.array([-1.0, 1.0])
    rho = f.rho(0.0)
    # just inside, on (upper) and just outside each bound of component 1 (e(0) ≥ 0: (−0.02, 0.1))
    for e1, expect in ((0.0999, True), (0.1, False), (0.1001, False), (-0.0199, True), (-0.0201, False),
                       (-0.03, False)):
        e = np.array([-0.01, e1])
        m = funnel_margin(e, rho, f.delta, sign)
        assert (m.min() > 0) == expect
        assert inside(e, rho, f.delta, sign) == expect
    np.testing.assert_allclose(funnel_margin(np.array([-0.05, 0.05]), rho, f.delta, sign), [0.5, 0.5])


def test_funnel_transform_wrapper_normalizes_by_rho():
    f = Funnel(0.1, 0.005, 1.0, 0.2, m=2)
    sign = np.array([-1.0, 1.0])
    t = 1.3
    e = np.array([-0.01, 0.02])
    eps = f.transform(e, t, sign)[0]
    np.testing.assert_allclose(eps, transform(e / f.rho(t), f.delta, sign)[0], rtol=1e-15)


# ----------------------------------------------------------------------------- refusals
@pytest.mark.parametrize("rho_inf", [0.1, 0.2])
def test_refuses_rho_inf_not_below_rho0(rho_inf):
    with pytest.raises(ControlError, match=r"funnel component 0: rho_inf = .* ≥ rho0 = 0\.1"):
        Funnel(0.1, rho_inf, 1.0, 0.2)


@pytest.mark.parametrize("delta", [0.0, 1.5, -0.1])
def test_refuses_delta_outside_unit_interval(delta):
    with pytest.raises(ControlError, match=rf"delta = {delta:g}, expected in \(0, 1\]"):
        Funnel(0.1, 0.005, 1.0, delta)


def test_delta_one_is_allowed():
    assert Funnel(0.1, 0.005, 1.0, 1.0).delta[0] == 1.0


@pytest.mark.parametrize("l", [0.0, -1.0])
def test_refuses_non_positive_rate(l):
    with pytest.raises(ControlError, match=rf"l = {l:g}, expected > 0"):
        Funnel(0.1, 0.005, l, 0.2)


@pytest.mark.parametrize("rho_inf", [0.0, -0.005])
def test_refuses_non_positive_rho_inf(rho_inf):
    with pytest.raises(ControlError, match=rf"rho_inf = {rho_inf:g}, expected > 0"):
        Funnel(0.1, rho_inf, 1.0, 0.2)


def test_refuses_non_finite_parameters():
    with pytest.raises(ControlError, match="rho0 .* not finite"):
        Funnel(np.inf, 0.005, 1.0, 0.2)
    with pytest.raises(ControlError, match="l .* not finite"):
        Funnel(0.1, 0.005, np.nan, 0.2)


def test_refusal_names_the_component():
    with pytest.raises(ControlError, match="funnel component 2: delta = 0"):
        Funnel(0.1, 0.005, 1.0, [0.2, 0.5, 0.0])


def test_refuses_initial_error_outside_the_funnel():
    f = Funnel(0.1, 0.005, 1.0, 0.2, m=2)
    # above ρ0
    with pytest.raises(ControlError, match=r"funnel component y: initial error e\(0\) = 0\.15 is outside "
                                           r"the funnel \(-0\.02, 0\.1\); expected \|e\(0\)\| < rho0 = 0\.1"):
        f.check_initial([0.01, 0.15], names=["x", "y"])
    # below −ρ0 (e(0) < 0: the funnel is (−ρ0, δρ0))
    with pytest.raises(ControlError, match=r"funnel component x: initial error e\(0\) = -0\.12 .*"
                                           r"\(-0\.1, 0\.02\)"):
        f.check_initial([-0.12, 0.01], names=["x", "y"])
    # exactly on the bound is outside (strict inequalities)
    with pytest.raises(ControlError, match=r"funnel component 1: initial error e\(0\) = 0\.1 "):
        f.check_initial([0.0, 0.1])
    # just inside is fine
    np.testing.assert_array_equal(f.check_initial([-0.0999, 0.0999]), [-1.0, 1.0])
