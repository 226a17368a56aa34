"""The auto gains sized and verified with the base's reaction wheels and its controller in the loop (THEORY §10c
step 4, §12c "The arm's lumped D"): the wheels' wrench on the declared model, its share of the sizing's bound, and
"check ok ⇒ the run keeps the funnel" on a base held by a slow attitude controller that the free-floating check
would have called safe.
"""

from __future__ import annotations

import re

import numpy as np
import pytest

import ffsm
from ffsm.control import CONTROLLERS
from ffsm.model.wheels import ReactionWheels, plant_with_wheels
from ffsm.scenario.load import build
from ffsm.sim.wheel_sizing import envelope, wheel_wrench

ROOT = __import__("pathlib").Path(__file__).resolve().parents[1]


def test_the_wheels_wrench_is_the_base_wrench_the_locked_model_sees():
    """wheel_wrench's F_w, at the accelerations of the plant with its wheels: H ν̇ + c = [F_w; τ] with the declared
    model's H and c (THEORY §12c), and the tool's acceleration is a_t + A_t τ + A_b F_w (§5), the term the sizing adds
    to the lumped D."""
    from ffsm.sim.sizing import _tool_terms

    arm = ffsm.planar_2dof()
    wheels = ReactionWheels([[0.3, 0.0, 1.0], [0.0, 1.0, 0.2]], [0.05, 0.03], friction=[0.02, 0.01])
    plant = plant_with_wheels(arm, wheels)
    rng = np.random.default_rng(37)
    for _ in range(3):
        q = arm.configuration(rng.uniform(-2, 2, arm.n), rng.normal(size=3), rng.normal(size=4))
        v = rng.normal(size=arm.nv)
        dphi, tau, tau_w = rng.normal(size=2) * 80.0, rng.normal(size=arm.n) * 3.0, rng.normal(size=2) * 0.3
        ax = ffsm.forward_dynamics(plant, np.concatenate([q, np.zeros(2)]), np.concatenate([v, dphi]),
                                   np.concatenate([tau, tau_w - wheels.friction * dphi]))
        a = ax[:arm.nv]
        F = wheel_wrench(wheels, v[3:6], a[3:6], dphi, tau_w)[0]
        lhs = ffsm.mass_matrix(arm, q) @ a + ffsm.bias_force(arm, q, v)
        rhs = np.concatenate([F, tau])
        assert np.abs(lhs - rhs).max() < 1e-10 * np.abs(rhs).max()
        a_t, A_t, A_b = _tool_terms(arm, q, v, "tool")
        Jt = ffsm.frame_jacobian(arm, q, "tool")
        # the tool's acceleration from the plant's: J_t ν̇ + J̇_t ν = a_t + A_t τ + A_b F_w (a_t holds J̇_t ν)
        a0 = ffsm.forward_dynamics(arm, q, v, np.zeros(arm.n))
        assert np.allclose(Jt @ a - Jt @ a0, A_t @ tau + A_b @ F, rtol=0, atol=1e-9 * np.abs(A_b @ F).max())


def test_the_envelope_holds_the_largest_value_between_the_neighbouring_samples():
    F = np.zeros((10, 6))
    F[3, 4], F[7, 5] = -5.0, 2.0
    env = envelope(F, np.array([0, 5, 9]))
    assert env[0, 4] == 5.0 and env[1, 4] == 5.0 and env[2, 4] == 0.0  # row 3 lies between samples 0 and 5
    assert env[1, 5] == 2.0 and env[2, 5] == 2.0 and env[0, 5] == 0.0


#: P2 with its base held by a 100 N·m wheel whose attitude controller samples at 10 Hz: the base rings, the wheel's
#: torque steps every 0.1 s, and the arm takes each step as a base wrench
def _slow_hold(text: str) -> str:
    return text.replace("torque_max = 20.0 ", "torque_max = 100.0 ").replace(
        'mode = "controlled-floating"', 'mode = "controlled-floating"\nrate = 10.0')


def _auto(text: str, kind: str) -> str:
    return re.sub(rf"\[controllers\.{kind}\]\ngains = \{{[^\n]*", f'[controllers.{kind}]\ngains = "auto"', text)


def _free_floating(text: str) -> str:
    return text.split("# The satellite's own actuators")[0]


@pytest.fixture(scope="module")
def p2_slow():
    text = _slow_hold((ROOT / "scenarios/p2_wheels.toml").read_text())
    assert "rate = 10.0" in text and "torque_max = 100.0" in text
    return text


def _run(case, kind, gains=None):
    if gains is None:
        c = case.controller(kind)
    else:
        c = CONTROLLERS[kind](case.nominal, case.task, case.funnel, **gains)
    return ffsm.simulate(case.plant, c, case.trajectory, **case.sim_kwargs)


def test_explicit_gains_the_free_floating_check_accepts_are_refused_on_the_declared_base(p2_slow):
    """PP-SMC's explicit gains of p2_wheels: the check on the free-floating plant (the [base] tables dropped) keeps
    more than δ/4; the run on the base held by the slow controller leaves the funnel; the check that runs the
    declared base refuses them, as the run does."""
    free = build(_free_floating(p2_slow), "p2_free.toml", base_dir=ROOT / "scenarios")
    held = build(p2_slow, "p2_slow.toml", base_dir=ROOT / "scenarios")
    assert free.verified("PPSMC").feasible
    assert float(np.min(free.verified("PPSMC").verified_margin)) > 0.15
    ds = _run(held, "PPSMC")
    assert ds.attrs["status"] == "funnel_violation"
    v = held.verified("PPSMC")
    assert not v.feasible and float(np.min(v.verified_margin)) < 0.05


@pytest.mark.parametrize("kind", ["PPSMC", "PPASTDO"])
def test_auto_gains_sized_on_the_declared_base_keep_the_funnel_there(p2_slow, kind):
    """Auto gains: sized on the free-floating plant they are accepted, and on the held base they leave the funnel;
    sized with the wheels, their wrench enters the bound (a note says how much), the gains are
    accepted and the run on the declared base keeps the funnel with the margin the check promised."""
    free = build(_auto(_free_floating(p2_slow), kind), "p2_free.toml", base_dir=ROOT / "scenarios")
    held = build(_auto(p2_slow, kind), "p2_slow.toml", base_dir=ROOT / "scenarios")
    sf, sh = free.sized(kind), held.sized(kind)
    assert sf.feasible and sh.feasible
    assert np.all(sh.D_bar > 100.0 * sf.D_bar)  # the wheels' steps dominate the bound
    assert any("the base's wheels (controlled-floating)" in n for n in sh.notes)
    ds = _run(held, kind)
    assert ds.attrs["status"] == "ok"
    assert float(np.nanmin(ds.margin.values)) >= float(np.min(sh.margin_required))
    # the free-floating sizing's gains on the declared base: not what the check promised
    d_free = _run(held, kind, gains=sf.gains)
    assert d_free.attrs["status"] == "funnel_violation"
