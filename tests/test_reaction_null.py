"""Reaction-null-space motion (THEORY §6): the self-motion that cancels the base rotation the joints make.

The kernel's v* is pinned to its formula (A_ω the angular rows of H_bb⁻¹H_bm from ffsm's own inertia, which
tests/test_against_pinocchio.py checks against Pinocchio's), stays in the task's null space, and where the null
space has three directions or more (the xArm 7 with a position task: n − m = 4) leaves no base rotation at all; a
closed-loop run with it turns the base less than the hold about Θ_0 while keeping the funnel."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import ffsm
from ffsm.control.kernels import RNS_DAMPING, reaction_null_velocity_into, reaction_null_workspace
from ffsm.scenario.load import build

SCEN = Path(__file__).parents[1] / "scenarios"
SAT = {"mass": 300.0, "inertia": [50.0, 50.0, 50.0], "com": [0.0, 0.0, 0.0]}


def _arm():
    return ffsm.load_urdf(SCEN / "robots" / "xarm7.urdf", tools={"tool": "link7"}, base=SAT,
                          mount={"xyz": [0.0, 0.0, 0.5]})


def _reference(H, Bk, x):
    Ab = np.linalg.solve(H[:6, :6], H[:6, 6:])
    Aw = Ab[3:6]
    N = np.eye(Bk.shape[1]) - Bk.T @ np.linalg.solve(Bk @ Bk.T, Bk)
    xr = x - N @ x
    S = Aw @ N @ Aw.T
    v = -N @ Aw.T @ np.linalg.solve(S + RNS_DAMPING * np.trace(S) * np.eye(3), Aw @ xr)
    return Aw, N, xr, v


@pytest.mark.parametrize("m", [3, 5])
def test_the_reaction_null_velocity_is_its_formula_and_cancels_the_base_rotation_where_the_null_space_reaches(m):
    rng = np.random.default_rng(4)
    arm = _arm()
    q = arm.configuration(np.array([0.1, -0.6, 0.2, 0.8, -0.1, 1.4, 0.3]))
    H = ffsm.mass_matrix(arm, q)
    Jg, _ = ffsm.generalized_jacobian(arm, q, "tool")
    Bk = Jg[:m] / np.linalg.norm(Jg[:m], axis=1, keepdims=True)  # the task's rows, unit length (THEORY §6)
    x = rng.normal(size=arm.n)
    L = np.linalg.cholesky(H)  # H = L Lᵀ, base first, as the tool dynamics leaves it
    ws = reaction_null_workspace(m, arm.n)
    v = np.empty(arm.n)
    reaction_null_velocity_into(L, Bk, Bk @ Bk.T, x, v, ws)
    Aw, N, xr, ref = _reference(H, Bk, x)
    np.testing.assert_allclose(ws[0], Aw, rtol=1e-10, atol=1e-12 * np.abs(Aw).max())
    np.testing.assert_allclose(v, ref, rtol=1e-8, atol=1e-10 * np.abs(ref).max())
    np.testing.assert_allclose(Bk @ v, 0.0, atol=1e-10 * np.abs(v).max())  # the task is left alone
    w_task, w_rns = np.linalg.norm(Aw @ xr), np.linalg.norm(Aw @ (xr + v))
    if arm.n - m >= 3:  # three null directions or more: the base rotation gone but for the damping's share
        assert w_rns < 1e-2 * w_task
    else:  # fewer: reduced, not cancelled (two directions for three axes)
        assert 0.1 * w_task < w_rns < 0.9 * w_task


def _tool():
    import importlib.util
    import sys

    path = Path(__file__).parents[1] / "tools" / "reaction_null_numbers.py"
    spec = importlib.util.spec_from_file_location("reaction_null_numbers", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("reaction_null_numbers", mod)
    spec.loader.exec_module(mod)
    return mod


def test_the_reaction_null_space_turns_the_xarms_base_less_and_keeps_the_funnel():
    """The README's case (tools/reaction_null_numbers.py): the xArm 7 with a position task (n − m = 4), 6 s at 1 kHz,
    the same gains: with the self-motion spent on the base its largest rotation is well below the hold's."""
    T = _tool()
    hold, rns = (T.run("xarm7_satellite.toml", nm) for nm in ("hold", "reaction_null"))
    assert hold["status"] == rns["status"] == "ok" and rns["margin"] > 0.1
    assert rns["base_attitude_max"] < 0.8 * hold["base_attitude_max"], (hold, rns)


def test_the_reaction_null_space_turns_an_unshipped_arms_base_less_and_keeps_the_funnel():
    """An arm ffsm does not ship and was not tuned on (example-robot-data's Jaco 2, six joints, position task:
    n − m = 3) on the xArm 7's satellite and task, the tool's gains: the base turns less than with the hold, by a
    margin that the three null directions allow, and the funnel is kept both ways."""
    T = _tool()
    if T.example_robot_data() is None:
        pytest.skip("example-robot-data is not installed")
    hold, rns = (T.run("jaco2", nm) for nm in ("hold", "reaction_null"))
    assert hold["status"] == rns["status"] == "ok" and min(hold["margin"], rns["margin"]) > 0.1
    assert rns["base_attitude_max"] < 0.5 * hold["base_attitude_max"], (hold, rns)


def test_the_reaction_null_spaces_damping_keeps_the_light_wrist_within_its_velocity_limit():
    """THEORY §10c's rule for the reaction null space: the self-motion is a velocity servo at k_n, the disturbance's
    null-space acceleration a_N moves a joint's rate by a_N/k_n, so k_n = 2ω_N with ω_N = a_N/(2Θ̇_max). On the
    xArm 7 (position task, the declared 0.05 N m): a_N = 367 rad/s² on the light wrist, k_n = 117; at the hold's 60
    the wrist passes twice its limit, at the rule's k_n it stays within it, and at 2.4 times it the funnel is lost."""
    import re

    from ffsm.sim.sizing import NULL_TS_MAX, null_acceleration, null_velocity_rate

    T = _tool()
    text = T.scenario_text("xarm7_satellite.toml", "reaction_null")
    k_n = float(re.search(r"null_damping = ([0-9.e+]+)", text).group(1))
    case = build(text, "rns.toml", SCEN)
    c = case.controller("PPASTDO")
    q0 = c.model.configuration(np.asarray(case.sim_kwargs["theta0"], float))
    a_N = null_acceleration(c.model, c.task, [q0], np.full(c.model.n, 0.05))
    vmax = c.model.velocity_limits
    assert a_N[6] == pytest.approx(367.0, rel=5e-3) and int(np.argmax(a_N / vmax)) == 6  # the wrist
    assert k_n == pytest.approx(float(np.max(a_N / vmax)), rel=1e-3)  # k_n = 2 ω_N = a_N/Θ̇_max
    notes = []
    assert null_velocity_rate(a_N, vmax, np.asarray(c.model.joint_names), 30.0, 1e9, notes) == \
        pytest.approx(float(np.max(a_N / (2 * vmax))), rel=1e-12) and "joint7" in notes[0]
    assert null_velocity_rate(a_N, vmax, np.asarray(c.model.joint_names), 10.0, 20.0, []) == 20.0  # at most the cap
    assert null_velocity_rate(a_N, np.zeros_like(vmax), np.asarray(c.model.joint_names), 30.0, 1e9, []) == 30.0
    assert NULL_TS_MAX / 1e-3 > k_n / 2  # within the cap at T_s = 1 ms: the rule's own value is what runs

    def wrist(kn):
        from ffsm.sim.simulate import simulate

        cs = build(text.replace(f"null_damping = {k_n:.4g}", f"null_damping = {kn:.4g}"), "rns.toml", SCEN)
        ds = simulate(cs.plant, cs.controller("PPASTDO"), cs.trajectory, **cs.sim_kwargs)
        return ds.attrs["status"], float(np.abs(ds.v.values[:, 6 + 6]).max())

    slow, sized, stiff = wrist(60.0), wrist(k_n), wrist(2.4 * k_n)
    assert slow[1] > 2 * vmax[6], slow
    assert sized[0] == "ok" and sized[1] <= vmax[6], sized
    assert stiff[0] == "funnel_violation", stiff


def test_the_auto_sizing_takes_the_velocity_rule_for_the_reaction_null_space_and_the_position_rule_for_the_hold():
    """sizing._null_rate: with ``null_motion = "reaction_null"`` among the fixed options, ω_N is the velocity rule's
    (a_N/(2Θ̇_max)); otherwise the hold's rule on the room to the joint limits, which here asks less."""
    from types import SimpleNamespace

    from ffsm.sim.sizing import _null_rate, null_acceleration

    arm = _arm()
    q = arm.configuration(np.array([0.0, -0.6, 0.0, 0.8, 0.0, 1.4, 0.0]))
    task = ffsm.Task.of("position", "tool")
    tau_bar = np.full(arm.n, 0.05)
    a_N = null_acceleration(arm, task, [q], tau_bar)
    for motion in ("reaction_null", "hold"):
        pb = SimpleNamespace(nominal=arm, task=task, Ts=1e-3, fixed={"null_motion": motion})
        w = _null_rate(pb, [q], tau_bar, 1.0, 30.0, [])
        if motion == "reaction_null":
            assert w == pytest.approx(float(np.max(a_N / (2 * arm.velocity_limits))), rel=1e-12)
        else:
            assert w != pytest.approx(float(np.max(a_N / (2 * arm.velocity_limits))), rel=1e-3)


def test_a_reaction_null_space_where_the_task_takes_every_joint_is_refused_saying_why():
    model = ffsm.planar_2dof()
    with pytest.raises(ffsm.FfsmError, match=r"null_motion 'reaction_null' .*\(n = 2 joints, m = 2 components\): none "
                                             r"is left; expected an arm with n > m"):
        ffsm.PPASTDO(model, ffsm.Task.of("planar_position", "tool"), ffsm.Funnel(0.1, 0.005, 1.0, 0.2),
                     null_damping=10.0, null_motion="reaction_null")
    with pytest.raises(ffsm.FfsmError, match=r"null_motion 'sideways', expected one of hold, reaction_null"):
        ffsm.PPASTDO(_arm(), ffsm.Task.of("position", "tool"), ffsm.Funnel(0.1, 0.005, 1.0, 0.2),
                     null_damping=10.0, null_motion="sideways")
    text = (SCEN / "xarm7_satellite.toml").read_text().replace('[controllers.PPASTDO]\n',
                                                               '[controllers.PPASTDO]\nnull_motion = "sideways"\n')
    with pytest.raises(ffsm.FfsmError, match=r"controllers\.PPASTDO\.null_motion"):
        build(text, "bad.toml", SCEN)


def test_without_reaction_null_the_common_options_are_the_hold():
    """The hold's layout is unchanged: Θ_0 at [4, 4 + n), the flag off (the loop's hold term, bit for bit)."""
    c = ffsm.PPASTDO(_arm(), ffsm.Task.of("position", "tool"), ffsm.Funnel(0.1, 0.005, 1.0, 0.2),
                     null_damping=10.0, null_stiffness=25.0)
    n = c.model.n
    assert c.common.shape == (5 + 2 * n,) and c.common[4 + n] == 0.0
    np.testing.assert_array_equal(c.common[5 + n:], c.model.velocity_limits)


def test_the_reaction_null_velocity_is_scaled_to_keep_every_joint_within_its_limit():
    """within_velocity_limits: the largest s ∈ [0, 1] with |Θ̇_r + s v| ≤ max(limit, |Θ̇_r|) at every joint that states
    a limit; a joint without one (0) does not bind."""
    from ffsm.control.kernels import within_velocity_limits

    rng = np.random.default_rng(7)
    tight = 0
    for _ in range(200):
        xr, v0 = rng.normal(size=6), 3.0 * rng.normal(size=6)
        vmax = np.where(rng.random(6) < 0.2, 0.0, rng.uniform(0.5, 2.0, size=6))
        v = v0.copy()
        within_velocity_limits(v, xr, vmax)
        s = v[np.argmax(np.abs(v0))] / v0[np.argmax(np.abs(v0))]
        np.testing.assert_allclose(v, s * v0, rtol=1e-12)  # one factor, the direction kept
        assert 0.0 <= s <= 1.0
        lim = vmax > 0
        assert np.all(np.abs(xr + v)[lim] <= np.maximum(vmax, np.abs(xr))[lim] * (1 + 1e-12))
        if s < 1.0:  # the largest such factor: some limited joint is at its bound
            slack = np.maximum(vmax, np.abs(xr))[lim] - np.abs(xr + v)[lim]
            assert slack.min() < 1e-9
            tight += 1
    assert tight > 50
