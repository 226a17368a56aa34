"""The allocation-free kernel variants of the per-sample loop equal the allocating ones.

Each variant takes its temporaries from a workspace allocated once; reusing one
workspace across states (stale contents), and writing the result over the input
where that is allowed, must give exactly what the allocating kernel gives.
"""

from __future__ import annotations

import numpy as np
import pytest

import ffsm
from ffsm.algorithms import kernels as K
from ffsm.algorithms.aba import aba_workspace, aba_ws
from ffsm.algorithms.kinematics import kinematics_into, kinematics_workspace
from ffsm.control.kernels import tool_dynamics, tool_dynamics_workspace, tool_dynamics_ws
from ffsm.model.urdf import load_urdf_string
from ffsm.sim.integrator import rkmk4_step, rkmk4_step_into, rkmk4_workspace
from ffsm.testing import random_tree_urdf

MODELS = {
    "P2": lambda: ffsm.planar_2dof(),
    "tree7": lambda: load_urdf_string(random_tree_urdf(3, 7), source="tree7"),
    "chain5": lambda: load_urdf_string(random_tree_urdf(5, 5, branches=False), source="chain5"),
}


@pytest.fixture(scope="module", params=list(MODELS))
def model(request):
    return MODELS[request.param]()


def _states(model, count=4, seed=0):
    rng = np.random.default_rng(seed)
    for _ in range(count):
        quat = rng.normal(size=4)
        q = model.configuration(rng.uniform(-np.pi, np.pi, model.n), rng.normal(size=3), quat / np.linalg.norm(quat))
        yield rng, q, rng.normal(size=model.nv)


def test_kinematics_into_equals_kinematics(model):
    a = model.arrays
    ws = kinematics_workspace(a.parent.shape[0])
    for _, q, v in _states(model):
        kinematics_into(a.parent, a.jtype, a.placement, a.S, q, v, *ws)
        for got, want in zip(ws, K.kinematics(a.parent, a.jtype, a.placement, a.S, q, v), strict=True):
            np.testing.assert_array_equal(got, want)


def test_aba_ws_equals_aba(model):
    a = model.arrays
    nb = a.parent.shape[0]
    kin = kinematics_workspace(nb)
    ws = aba_workspace(nb)
    out = np.empty(model.nv)
    for rng, q, v in _states(model):
        tau, fb = rng.normal(size=model.n), rng.normal(size=6)
        kinematics_into(a.parent, a.jtype, a.placement, a.S, q, v, *kin)
        aba_ws(a.parent, a.S, a.I6, a.gravity, *kin, tau, fb, out, ws)
        want = K.aba(a.parent, a.jtype, a.placement, a.S, a.I6, a.gravity, q, v, tau, fb)
        np.testing.assert_array_equal(out, want)
        # and it is forward dynamics: RNEA maps ν̇ back to τ
        back = K.rnea(a.parent, a.jtype, a.placement, a.S, a.I6, a.gravity, q, v, out, fb)
        np.testing.assert_allclose(back[6:], tau, atol=1e-8 * (1 + np.abs(tau).max()))
        np.testing.assert_allclose(back[:6], 0.0, atol=1e-8 * (1 + np.abs(fb).max()))


def test_rkmk4_step_into_equals_rkmk4_step(model):
    a = model.arrays
    nb = a.parent.shape[0]
    ws = rkmk4_workspace(nb, model.nq, model.nv)
    h = 2e-3
    for rng, q, v in _states(model):
        tau, fb = rng.normal(size=(3, model.n)), rng.normal(size=(3, 6))
        want_q, want_v = rkmk4_step(a.parent, a.jtype, a.placement, a.S, a.I6, a.gravity, q, v, tau, fb, h)
        qn, vn = np.empty_like(q), np.empty_like(v)
        rkmk4_step_into(a.parent, a.jtype, a.placement, a.S, a.I6, a.gravity, q, v, tau, fb, h, ws, qn, vn)
        np.testing.assert_array_equal(qn, want_q)
        np.testing.assert_array_equal(vn, want_v)
        # the first stage's kinematics supplied by the caller, the result written over (q, ν)
        kinematics_into(a.parent, a.jtype, a.placement, a.S, q, v, *ws[0])
        qi, vi = q.copy(), v.copy()
        rkmk4_step_into(a.parent, a.jtype, a.placement, a.S, a.I6, a.gravity, qi, vi, tau, fb, h, ws, qi, vi, True)
        np.testing.assert_array_equal(qi, want_q)
        np.testing.assert_array_equal(vi, want_v)


@pytest.mark.parametrize("gravity", [False, True])
def test_tool_dynamics_equals_the_crba_cholesky_form(model, gravity):
    """V̇_t = a_t + A_t τ from ABA passes equals J_t H⁻¹([0; τ] − c) + J̇_t ν (THEORY §5), every frame."""
    a = model.arrays
    g = np.array([0.3, -9.81, 1.2]) if gravity else a.gravity
    nb = a.parent.shape[0]
    ws = tool_dynamics_workspace(nb)
    Vt, a_t, A_t = np.empty(6), np.empty(6), np.empty((6, model.n))
    z6 = np.zeros(6)
    for _, q, v in _states(model, count=3):
        H = K.crba(a.parent, a.jtype, a.placement, a.S, a.I6, q)
        c = K.rnea(a.parent, a.jtype, a.placement, a.S, a.I6, g, q, v, np.zeros(model.nv), z6)
        E = np.zeros((model.nv, model.n))
        E[6:] = np.eye(model.n)
        for fr in model.frames:
            J = K.frame_jacobian(a.parent, a.jtype, a.placement, a.S, q, fr.body, fr.offset)
            drift = K.frame_drift(a.parent, a.jtype, a.placement, a.S, q, v, fr.body, fr.offset)
            tool_dynamics_ws(a.parent, a.jtype, a.placement, a.S, a.I6, g, q, v, fr.body, fr.offset, Vt, a_t, A_t,
                             ws)
            np.testing.assert_allclose(Vt, J @ v, rtol=0, atol=1e-12 * (1 + np.abs(J @ v).max()))
            want_a = drift - J @ np.linalg.solve(H, c)
            want_A = J @ np.linalg.solve(H, E)
            np.testing.assert_allclose(a_t, want_a, rtol=0, atol=1e-10 * (1 + np.abs(want_a).max()))
            np.testing.assert_allclose(A_t, want_A, rtol=0, atol=1e-10 * (1 + np.abs(want_A).max()))
            got = tool_dynamics(a.parent, a.jtype, a.placement, a.S, a.I6, g, q, v, fr.body, fr.offset)
            for x, y in zip(got, (Vt, a_t, A_t), strict=True):
                np.testing.assert_array_equal(x, y)
