"""The compiled closed loop against the same loop written plainly in Python over Pinocchio (issue 13).

``naive_closed_loop`` (benchmarks/bench_closed_loop.py, the speed benchmark's baseline) implements
PP-ASTDO's sample from THEORY §6–10b with numpy and Pinocchio — the SE(3) error, the funnel, the
implicit observer, the kinematic conditioning test, the least-acceleration solve and the self-motion
term when n > m — and integrates the plant by RK4 with ``pin.aba`` and ``pin.integrate``. None of
ffsm's fast paths (joint-type transforms, the tool dynamics from one factorization of H, the shared
task-torque solve, the series of exp) is in it. Bound tested: the tool positions agree to 1e-9 m and
the torques to 1e-7 of their largest value over the run (seen: 1e-13 to 1e-10 m over 2–4 s, the
difference being the two integrators' O(h⁵) local errors, not the controller).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

import ffsm

pytest.importorskip("pinocchio")
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from _common import arm7_satellite, p2_nominal  # noqa: E402
from bench_closed_loop import naive_closed_loop  # noqa: E402

CASES = {"P2": (p2_nominal, 0.5), "arm7": (arm7_satellite, 0.3)}


@pytest.mark.parametrize(("case", "nsub"), [("P2", 1), ("P2", 10), ("arm7", 1)])
def test_compiled_loop_equals_the_plain_loop(case, nsub):
    build, horizon = CASES[case]
    model, ctrl, traj, theta0 = build()
    ds = ffsm.simulate(model, ctrl, traj, theta0=theta0, Ts=1e-3, substeps=nsub, horizon=horizon)
    assert ds.attrs["status"] == "ok"
    ref = naive_closed_loop(model, ctrl, traj, theta0, horizon, Ts=1e-3, nsub=nsub)
    k = min(len(ds.time), ref["tool_position"].shape[0])
    assert k >= int(0.9 * horizon / 1e-3)
    dp = np.abs(ds["tool_position"].values[:k] - ref["tool_position"][:k]).max()
    assert dp <= 1e-9, f"tool positions differ by {dp:.2e} m"
    tau, tau_ref = ds["tau"].values[:k], ref["tau"][:k]
    dt = np.abs(tau - tau_ref).max() / max(1e-12, np.abs(tau_ref).max())
    assert dt <= 1e-7, f"torques differ by {dt:.2e} of their largest"
