"""The Lie-group integrator (THEORY §1) and the conservation laws of a free-floating tree (§4).

Free floating, no external wrench: the inertial momentum h_I stays Ψ0 whatever the
joint torques (they are internal), and with zero torque the kinetic energy stays too.
"""

from __future__ import annotations

import numpy as np
import pytest

import ffsm
from ffsm.model.urdf import load_urdf_string
from ffsm.sim.integrator import rkmk4_step
from ffsm.testing import random_tree_urdf


def _models():
    return {"P2": ffsm.planar_2dof(), "tree9": load_urdf_string(random_tree_urdf(11, 9), source="tree9")}


def _run(model, q, v, h, T, tau_fn=None):
    a = model.arrays
    fb = np.zeros((3, 6))
    steps = int(round(T / h))
    for k in range(steps):
        t = k * h
        if tau_fn is None:
            tau = np.zeros((3, model.n))
        else:
            tau = np.stack([tau_fn(t), tau_fn(t + 0.5 * h), tau_fn(t + h)])
        q, v = rkmk4_step(a.parent, a.jtype, a.placement, a.S, a.I6, a.gravity, q, v, tau, fb, h)
    return q, v


def _state(model, seed):
    rng = np.random.default_rng(seed)
    quat = rng.normal(size=4)
    q = model.configuration(rng.uniform(-1, 1, model.n), rng.normal(size=3), quat / np.linalg.norm(quat))
    v = rng.normal(size=model.nv) * 0.5  # nonzero base twist: nonzero momentum
    return q, v


@pytest.mark.parametrize("name", ["P2", "tree9"])
def test_momentum_and_energy_conserved_over_20_s_with_zero_torque(name):
    model = _models()[name]
    q0, v0 = _state(model, 1)
    h0 = ffsm.momentum(model, q0, v0)
    T0 = ffsm.kinetic_energy(model, q0, v0)
    assert np.linalg.norm(h0) > 0.1 and T0 > 0.1
    q, v = _run(model, q0, v0, 2e-3, 20.0)
    drift = np.linalg.norm(ffsm.momentum(model, q, v) - h0) / np.linalg.norm(h0)
    assert drift < 1e-9, drift
    assert abs(ffsm.kinetic_energy(model, q, v) - T0) / T0 < 1e-8
    # and the system really moved
    assert np.linalg.norm(q[7:] - q0[7:]) > 0.1


def test_momentum_conserved_under_joint_torques_over_20_s():
    model = ffsm.planar_2dof()
    q0, v0 = _state(model, 2)
    v0 *= 0.4
    h0 = ffsm.momentum(model, q0, v0)
    T0 = ffsm.kinetic_energy(model, q0, v0)
    q, v = _run(model, q0, v0, 1e-3, 20.0, tau_fn=lambda t: np.array([0.5 * np.sin(t), -0.4 * np.cos(2 * t)]))
    assert np.linalg.norm(ffsm.momentum(model, q, v) - h0) / np.linalg.norm(h0) < 1e-9
    # the torques did work: energy is not conserved (the test would pass vacuously otherwise)
    assert abs(ffsm.kinetic_energy(model, q, v) - T0) / T0 > 1e-3


def test_rkmk4_is_fourth_order():
    """Halving h divides the global error by ≈ 16 (against a run with h/16)."""
    model = _models()["tree9"]
    q0, v0 = _state(model, 3)
    T = 1.0
    ref_q, ref_v = _run(model, q0, v0, 1e-3 / 2, T)
    errs = []
    for h in (0.04, 0.02, 0.01):
        q, v = _run(model, q0, v0, h, T)
        errs.append(np.linalg.norm(ffsm.difference(model, ref_q, q)) + np.linalg.norm(v - ref_v))
    r1, r2 = errs[0] / errs[1], errs[1] / errs[2]
    assert 12.0 < r1 < 20.0 and 12.0 < r2 < 20.0, (errs, r1, r2)
