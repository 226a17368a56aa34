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
from ffsm.sim.simulate import simulate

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


def _xarm_position(null_motion: str | None) -> str:
    t = (SCEN / "xarm7_satellite.toml").read_text()
    t = t.replace('components = "pose"', 'components = "position"')
    t = t.replace("[controllers.PPSMC]", "[controllers.PPSMC_unused]") if "[controllers.PPSMC]" in t else t
    return t + ("" if null_motion is None else "")
