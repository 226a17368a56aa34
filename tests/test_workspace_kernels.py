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
from ffsm.control import CONTROLLERS
from ffsm.control.kernels import tool_dynamics, tool_dynamics_workspace, tool_dynamics_ws
from ffsm.control.sample import control_sample, control_sample_ws, control_workspace
from ffsm.model.urdf import load_urdf_string
from ffsm.sim.integrator import rkmk4_step, rkmk4_step_into, rkmk4_workspace
from ffsm.sim.loop import plant_outputs_from, sense, sense_into, sense_workspace
from ffsm.testing import KNOWN_ARM_TOOLS, known_arm_urdf, random_states, random_tree_urdf

MODELS = {
    "P2": lambda: ffsm.planar_2dof(),
    "tree7": lambda: load_urdf_string(random_tree_urdf(3, 7), source="tree7"),
    "chain5": lambda: load_urdf_string(random_tree_urdf(5, 5, branches=False), source="chain5"),
}


@pytest.fixture(scope="module", params=list(MODELS))
def model(request):
    return MODELS[request.param]()


def _dirty(ws):
    """A workspace (nested tuples of arrays) filled with NaN: a kernel must write before it reads."""
    if isinstance(ws, tuple):
        for x in ws:
            _dirty(x)
    else:
        ws[...] = np.nan
    return ws


def test_kinematics_into_equals_kinematics(model):
    a = model.arrays
    ws = _dirty(kinematics_workspace(a.parent.shape[0]))
    for _, q, v in random_states(model):
        kinematics_into(a.parent, a.jtype, a.placement, a.S, q, v, *ws)
        for got, want in zip(ws, K.kinematics(a.parent, a.jtype, a.placement, a.S, q, v), strict=True):
            np.testing.assert_array_equal(got, want)


def test_aba_ws_equals_aba(model):
    a = model.arrays
    nb = a.parent.shape[0]
    kin = _dirty(kinematics_workspace(nb))
    ws = _dirty(aba_workspace(nb))
    out = np.empty(model.nv)
    for rng, q, v in random_states(model):
        tau, fb = rng.normal(size=model.n), rng.normal(size=6)
        kinematics_into(a.parent, a.jtype, a.placement, a.S, q, v, *kin)
        aba_ws(a.parent, a.S, a.I6, a.gravity, *kin, tau, fb, out, ws)
        want = ffsm.forward_dynamics(model, q, v, tau, f_base=fb)
        np.testing.assert_array_equal(out, want)
        # and it is forward dynamics: RNEA maps ν̇ back to τ
        back = ffsm.inverse_dynamics(model, q, v, out, f_base=fb)
        np.testing.assert_allclose(back[6:], tau, atol=1e-8 * (1 + np.abs(tau).max()))
        np.testing.assert_allclose(back[:6], 0.0, atol=1e-8 * (1 + np.abs(fb).max()))


def test_rkmk4_step_into_equals_rkmk4_step(model):
    a = model.arrays
    nb = a.parent.shape[0]
    ws = _dirty(rkmk4_workspace(nb, model.nq, model.nv))
    h = 2e-3
    for rng, q, v in random_states(model):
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
    """V̇_t = a_t + A_t τ from the tool dynamics (one Cholesky factorization of H) equals J_t H⁻¹([0; τ] − c) +
    J̇_t ν by numpy (THEORY §5), every frame, and the factor it leaves is chol(M*)."""
    a = model.arrays
    g = np.array([0.3, -9.81, 1.2]) if gravity else a.gravity
    nb = a.parent.shape[0]
    ws = _dirty(tool_dynamics_workspace(nb, model.n))
    Vt, a_t, A_t = np.empty(6), np.empty(6), np.empty((6, model.n))
    z6 = np.zeros(6)
    for _, q, v in random_states(model, count=3):
        H = ffsm.mass_matrix(model, q)
        c = np.empty(model.nv)
        K.rnea_from(a.parent, a.S, a.I6, g, *K.kinematics(a.parent, a.jtype, a.placement, a.S, q, v),
                    np.zeros(model.nv), z6, c)
        E = np.zeros((model.nv, model.n))
        E[6:] = np.eye(model.n)
        for fr in model.frames:
            J = ffsm.frame_jacobian(model, q, fr.name)
            drift = ffsm.frame_drift(model, q, v, fr.name)
            tool_dynamics_ws(a.parent, a.jtype, a.placement, a.S, a.I6, g, q, v, fr.body, fr.offset, Vt, a_t, A_t,
                             ws)
            np.testing.assert_allclose(Vt, J @ v, rtol=0, atol=1e-12 * (1 + np.abs(J @ v).max()))
            want_a = drift - J @ np.linalg.solve(H, c)
            want_A = J @ np.linalg.solve(H, E)
            np.testing.assert_allclose(a_t, want_a, rtol=0, atol=1e-10 * (1 + np.abs(want_a).max()))
            np.testing.assert_allclose(A_t, want_A, rtol=0, atol=1e-10 * (1 + np.abs(want_A).max()))
            Lm = ws[2]
            assert np.all(np.triu(Lm, 1) == 0.0)
            Ms = ffsm.generalized_inertia(model, q)
            np.testing.assert_allclose(Lm @ Lm.T, Ms, rtol=0, atol=1e-10 * np.abs(Ms).max())
            got = tool_dynamics(a.parent, a.jtype, a.placement, a.S, a.I6, g, q, v, fr.body, fr.offset)
            for x, y in zip(got, (Vt, a_t, A_t), strict=True):
                np.testing.assert_array_equal(x, y)


def _controllers():
    p2 = ffsm.planar_2dof()
    planar, funnel = ffsm.Task.of("planar_position"), ffsm.Funnel(0.1, 0.005, 1.0, 0.2)
    arm = load_urdf_string(known_arm_urdf(), tools=KNOWN_ARM_TOOLS)
    arm_funnel = ffsm.Funnel([0.05] * 3 + [0.2] * 3, [0.005] * 3 + [0.01] * 3, 1.0, 0.2)
    cases = [(p2, cls(p2, planar, funnel), np.array([0.3, 1.2])) for cls in CONTROLLERS.values()]
    cases.append((p2, ffsm.PPASTDO(p2, planar, funnel, tau_max=[60.0, 20.0]), np.array([0.3, 1.2])))
    # n > m: the null-space damping branch
    cases.append((arm, ffsm.PPASTDO(arm, ffsm.Task.of("pose"), arm_funnel, null_damping=60.0, null_stiffness=900.0),
                  np.array([0.2, -0.4, 0.1, -2.0, 0.2, 1.9, 0.6])))
    return cases


def test_control_sample_ws_with_a_reused_workspace_equals_control_sample():
    """One workspace, dirtied with NaN and reused across controllers' samples, changes nothing."""
    rng = np.random.default_rng(4)
    for model, ctrl, theta0 in _controllers():
        a = model.arrays
        m = ctrl.task.m
        ws = _dirty(control_workspace(a.parent.shape[0], m, model.n))
        q = model.configuration(theta0)
        gt = ffsm.frame_pose(model, q)
        gd = gt.copy()
        gd[:3, 3] -= 0.03  # e = +3 cm: inside the funnels with sign +1
        state = ctrl.state.copy()
        for k in range(6):
            v = rng.normal(size=model.nv) * 0.1
            Vd, Vdd = rng.normal(size=6) * 0.1, rng.normal(size=6) * 0.1
            common = (ctrl.kind, ctrl.params, ctrl.common, ctrl.tau_max)
            rest = (a.parent, a.jtype, a.placement, a.S, a.I6, a.gravity, ctrl.body, ctrl.offset, ctrl.task.index,
                    ctrl.funnel.rho0, ctrl.funnel.rho_inf, ctrl.funnel.l, ctrl.funnel.delta, np.ones(m), ctrl.lam,
                    k * 1e-3, 1e-3, q, v, gt, np.zeros(6), False, gd, Vd, Vdd)
            s1, s2 = state.copy(), state.copy()
            tau1, tau2 = np.zeros(model.n), np.zeros(model.n)
            sig1, sig2 = np.zeros((8, m)), np.zeros((8, m))
            r1 = control_sample(*common, s1, *rest, tau1, sig1, np.zeros(0))
            r2 = control_sample_ws(*common, s2, *rest, tau2, sig2, np.zeros(0), ws)
            assert r1 == r2
            assert r1[0] == 0, ctrl.name
            for x, y in ((tau1, tau2), (sig1, sig2), (s1, s2)):
                np.testing.assert_array_equal(x, y)
            state = s1


@pytest.mark.parametrize("noisy", [False, True])
@pytest.mark.parametrize("tool_from_nominal", [False, True])
def test_loop_sensing_with_dirty_scratch(model, noisy, tool_from_nominal):
    """The loop's plant outputs and measurements equal the public kernels' (stale scratch changes nothing)."""
    a = model.arrays
    nb = a.parent.shape[0]
    fr = model.frames[-1]
    nominal = model.perturbed(length=1.03)  # the controller computes its tool pose on other kinematics
    na = nominal.arrays
    kin = kinematics_workspace(nb)
    for rng, q, v in random_states(model, count=3):
        kinematics_into(a.parent, a.jtype, a.placement, a.S, q, v, *kin)
        gt, hI = _dirty(np.empty((4, 4))), _dirty(np.empty(6))
        plant_outputs_from(a.parent, a.I6, fr.body, fr.offset, q, kin[0], kin[1], kin[2], gt, hI,
                           _dirty(np.empty((nb, 6))), _dirty(np.empty((3, 3))))
        np.testing.assert_array_equal(gt, K.frame_world_pose(a.parent, a.jtype, a.placement, a.S, q, fr.body,
                                                             fr.offset))
        np.testing.assert_array_equal(hI, ffsm.momentum(model, q, v))
        noise = rng.normal(size=18 + 2 * model.n) * 1e-3 * noisy
        quant = np.array([1e-4, 1e-3]) * noisy
        ws = _dirty(sense_workspace(model.nq, model.nv, na.parent.shape[0]))
        sense_into(na.parent, na.jtype, na.placement, na.S, fr.body, fr.offset, q, v, noise, quant,
                   tool_from_nominal, gt, ws)
        want = sense(a.parent, a.jtype, a.placement, a.S, fr.body, fr.offset, na.parent, na.jtype, na.placement,
                     na.S, fr.body, fr.offset, q, v, noise, quant, tool_from_nominal)
        np.testing.assert_array_equal(want[0], gt)
        for got, w in zip(ws[:3], want[1:], strict=True):
            np.testing.assert_array_equal(got, w)
        if noisy:
            assert not np.array_equal(ws[0], q) and not np.array_equal(ws[1], v)
