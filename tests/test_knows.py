"""A PP-ASTDO that knows its actuator (THEORY §10d): the observer's prediction with the torque the known lag
delivers, pinned to its formula; on P2 with a slow actuator it keeps the funnel the plain one loses, with the
bandwidth known exactly or 25 % off; bad input refused by name."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

import ffsm
from ffsm.control import PPASTDO
from ffsm.control.base import Desired, Measurement
from ffsm.scenario.load import build
from ffsm.sim.simulate import simulate

SCEN = Path(__file__).parents[1] / "scenarios"
TS = 1e-3


def _first_step(bandwidth):
    model = ffsm.planar_2dof()
    task = ffsm.Task.of("planar_position", "tool")
    funnel = ffsm.Funnel(0.1, 0.005, 1.0, 0.2)
    c = PPASTDO(model, task, funnel, actuator_bandwidth=bandwidth)
    q = model.configuration([0.3, 1.2])
    v = np.zeros(model.nv)
    g = ffsm.frame_pose(model, q, "tool")
    gd = g.copy()
    gd[:3, 3] += [0.03, -0.02, 0.0]
    desired = Desired(gd, np.zeros(6), np.zeros(6))
    meas = Measurement(q, v, g)
    c.reset(0.0, meas, desired)
    tau = c.step(0.0, meas, desired, TS)
    return c, tau, c.signals["sdot_hat"]


def test_the_observer_predicts_with_the_mean_delivered_torque_of_the_known_lag():
    plain, tau, sdot0 = _first_step(None)
    assert plain.state.size == 1 + 4 * 2 and plain.params[-1] == 0.0
    coeff = {}
    for bw in (6.0, 40.0):
        c, tau_k, sdot = _first_step(bw)
        np.testing.assert_array_equal(tau_k, tau)  # the command is the plain one's (D̂ = 0 at the first sample)
        wt = 2 * math.pi * bw * TS
        # τ̂_a starts at 0 (the plant's τ_a(0) = 0) and follows the lag's exact step
        np.testing.assert_allclose(c.state[1 + 4 * 2:1 + 4 * 2 + 2], tau * (1 - math.exp(-wt)), rtol=1e-14, atol=0)
        coeff[bw] = (sdot, 1.0 - (1.0 - math.exp(-wt)) / wt)  # τ̄ = c τ from τ̂_a = 0
    # sdot = F̂ + Ĝ τ̄ = F̂ + c (ŝ̇_plain − F̂): F̂ from one bandwidth, the other predicted from it
    (s1, c1), (s2, c2) = coeff[6.0], coeff[40.0]
    F = (s1 - c1 * sdot0) / (1.0 - c1)
    np.testing.assert_allclose(s2, F + c2 * (sdot0 - F), rtol=1e-9, atol=1e-9)
    assert np.all(np.abs(s1 - sdot0) > 1e-6)  # the prediction differs from the command's


def test_the_command_leads_the_laws_torque_by_the_known_lags_inverse():
    """THEORY §10d: τ_k = τ*_k + (τ*_k − τ*_{k−1})/(ω̂_b T_s), none at the first sample; τ*_k the law's torque, which
    a controller that knows no lag gives from the same observer state and measurement."""
    model = ffsm.planar_2dof()
    task = ffsm.Task.of("planar_position", "tool")
    funnel = ffsm.Funnel(0.1, 0.005, 1.0, 0.2)
    bw = 6.0
    wt = 2 * math.pi * bw * TS
    lag, plain = PPASTDO(model, task, funnel, actuator_bandwidth=bw), PPASTDO(model, task, funnel)
    obs = 1 + 4 * 2  # the observer's state, the same layout in both
    assert lag.state.size == obs + 2 * model.n + 1 and plain.state.size == obs
    q0 = model.configuration([0.3, 1.2])
    g0 = ffsm.frame_pose(model, q0, "tool")
    gd = g0.copy()
    gd[:3, 3] += [0.03, -0.02, 0.0]
    desired = Desired(gd, np.zeros(6), np.zeros(6))
    lag.reset(0.0, Measurement(q0, np.zeros(model.nv), g0), desired)
    plain.reset(0.0, Measurement(q0, np.zeros(model.nv), g0), desired)
    laws, cmds = [], []
    for k, th in enumerate(([0.3, 1.2], [0.31, 1.18], [0.33, 1.15])):  # the arm moved: τ* changes sample to sample
        q = model.configuration(th)
        meas = Measurement(q, np.zeros(model.nv), ffsm.frame_pose(model, q, "tool"))
        plain.state[:obs] = lag.state[:obs]
        laws.append(plain.step(k * TS, meas, desired, TS))
        cmds.append(lag.step(k * TS, meas, desired, TS))
    np.testing.assert_array_equal(cmds[0], laws[0])  # no lead at the first sample
    for k in (1, 2):
        assert np.all(np.abs(laws[k] - laws[k - 1]) > 1e-6)
        np.testing.assert_allclose(cmds[k], laws[k] + (laws[k] - laws[k - 1]) / wt, rtol=1e-12)


# PP-ASTDO's gains sized by `gains = "auto"` for scenarios/xarm7_satellite.toml on its benign plant (no lag): the
# controller whose lag the test varies
XARM7_GAINS = """
[controllers.PPASTDO.gains]
lam = [35.27786518865499, 30.0, 30.0, 30.0, 30.0, 30.0]
K = [35.27786518865499, 30.0, 30.0, 30.0, 30.0, 30.0]
alpha0 = [39387.22, 31221.98, 20922.70, 34337.80, 42943.04, 135695.46]
alpha_min = [39387.22, 31221.98, 20922.70, 34337.80, 42943.04, 135695.46]
omega = [39387.22, 31221.98, 20922.70, 34337.80, 42943.04, 135695.46]
gamma = 2.0
mu = [0.004102835, 0.003252290, 0.002179448, 0.003576854, 0.004473233, 0.014134944]
eps_beta = 1.0
eta_alpha = [39387.22, 31221.98, 20922.70, 34337.80, 42943.04, 135695.46]
null_damping = 60.0
null_stiffness = 900.0
"""


@pytest.mark.parametrize("knows, kept", [(None, False), (8.0, True), (10.0, True), (6.4, True)])
def test_the_xarm7_with_an_8_hz_actuator_keeps_its_funnel_when_the_controller_knows_the_lag(knows, kept):
    """The light wrist (rz): its lumped D in s-units changes by ~1e5 per second, so a cancellation delivered through
    the lag without the lead leaves Ḋ/ω_b in ṡ and the funnel is left (THEORY §10d); the plain observer leaves it at
    0.18 s. Knowing the lag exactly or 25 % off, the lead keeps it."""
    t = (SCEN / "xarm7_satellite.toml").read_text()
    t = t[:t.index("[controllers.PPASTDO]")] + "[controllers.PPASTDO]" + XARM7_GAINS + \
        t[t.index("[timing]"):]
    t = t.replace("horizon = 8.0", "horizon = 2.0")
    t += "\n[plant.actuators]\nbandwidth = 8.0\n"
    if knows is not None:
        t += f"\n[controllers.PPASTDO.knows]\nactuator_bandwidth = {knows!r}\n"
    case = build(t, "xarm7_8hz.toml", SCEN)
    ds = simulate(case.plant, case.controller("PPASTDO"), case.trajectory, **case.sim_kwargs)
    assert (ds.attrs["status"] == "ok") is kept, (knows, ds.attrs["status"])
    if kept:
        assert float(ds.margin.min()) > 0.15


def _p2(bandwidth: float, knows: float | None) -> str:
    t = (SCEN / "p2_uncertain.toml").read_text()
    t = t[:t.index("[controllers.PPSMC]")] + t[t.index("[controllers.PPASTDO]"):t.index("[controllers.GJM")] + \
        t[t.index("[timing]"):]
    t = t.replace("horizon = 20.0", "horizon = 8.0")
    knows_table = "" if knows is None else f"\n[controllers.PPASTDO.knows]\nactuator_bandwidth = {knows!r}\n"
    return t + f"\n[plant.actuators]\nbandwidth = {bandwidth!r}\n" + knows_table


@pytest.mark.parametrize("knows, kept", [(None, False), (6.0, True), (7.5, True), (4.8, True)])
def test_p2_with_a_6_hz_actuator_keeps_the_funnel_when_the_observer_knows_it(knows, kept):
    case = build(_p2(6.0, knows), "p2_6hz.toml", SCEN)
    ds = simulate(case.plant, case.controller("PPASTDO"), case.trajectory, **case.sim_kwargs)
    assert (ds.attrs["status"] == "ok") is kept, (knows, ds.attrs["status"])
    if kept:
        assert float(ds.margin.min()) > 0.1


def test_a_rate_limit_binds_in_the_first_transient_where_no_controller_keeps_the_funnel_whatever_it_knows():
    """Why the known lag's model leaves the rate limit out (THEORY §10d): on P2 with a 6 Hz lag the funnel's first
    transient asks τ̇ beyond 1000 N·m/s in its first 0.1 s and a few N·m/s after 1 s; with a 1000 N·m/s limit PP-SMC
    and PP-ASTDO knowing the lag exactly both leave the funnel within 0.3 s, and `ffsm check`'s verification refuses
    PP-ASTDO's given gains there before any run (the plant's limit, not the observer's model)."""
    free = build(_p2(6.0, 6.0), "p2_6hz.toml", SCEN)
    ds = simulate(free.plant, free.controller("PPASTDO"), free.trajectory, **{**free.sim_kwargs, "log_every": 1})
    t, tau = ds.time.values, ds.tau_delivered.values
    rate = np.abs(np.diff(tau, axis=0)) / np.diff(t)[:, None]
    assert ds.attrs["status"] == "ok" and rate[t[1:] <= 0.1].max() > 1000.0 and rate[t[1:] > 1.0].max() < 10.0
    smc = (SCEN / "p2_uncertain.toml").read_text()
    smc = smc[smc.index("[controllers.PPSMC]"):smc.index("[controllers.PPASTDO]")]
    text = _p2(6.0, 6.0).replace("bandwidth = 6.0\n", "bandwidth = 6.0\nrate_limit = 1000.0\n", 1) + "\n" + smc
    limited = build(text, "p2_6hz_rate.toml", SCEN)
    for kind in ("PPSMC", "PPASTDO"):
        ds = simulate(limited.plant, limited.controller(kind), limited.trajectory, **limited.sim_kwargs)
        assert ds.attrs["status"] == "funnel_violation" and float(ds.attrs["stop_time"]) < 0.3, (kind, ds.attrs)
    assert not limited.sized("PPASTDO", given=True).feasible


def test_the_knows_table_is_refused_by_name_where_it_does_not_apply():
    text = _p2(6.0, 6.0)
    bad = text.replace("[controllers.PPASTDO.knows]", "[controllers.PPASTDO.knows]\nfriction = 1.0")
    with pytest.raises(ffsm.FfsmError, match=r"controllers\.PPASTDO\.knows\.friction"):
        build(bad, "bad.toml", SCEN)
    with pytest.raises(ffsm.FfsmError, match=r"controllers\.PPASTDO\.knows\.actuator_bandwidth"):
        build(text.replace("actuator_bandwidth = 6.0", "actuator_bandwidth = -1.0"), "bad.toml", SCEN)
    smc = text.replace("[controllers.PPASTDO.knows]", "[controllers.PPSMC]\ngains = { lam = 30.0, K = 30.0 }\n\n"
                       "[controllers.PPSMC.knows]")
    case = build(smc, "smc.toml", SCEN)
    with pytest.raises(ffsm.FfsmError, match=r"controllers\.PPSMC\.knows: only PPASTDO"):
        case.controller("PPSMC")


def test_knowing_the_plants_bandwidth_follows_the_declared_one():
    case = build(_p2(6.0, None).replace("[plant.actuators]", '[controllers.PPASTDO.knows]\nactuator_bandwidth = '
                                        '"plant"\n\n[plant.actuators]'), "p2_plant.toml", SCEN)
    assert case.controller("PPASTDO").actuator_bandwidth == 6.0
    text = _p2(6.0, None).replace("\n[plant.actuators]\nbandwidth = 6.0\n", "") + \
        '\n[controllers.PPASTDO.knows]\nactuator_bandwidth = "plant"\ndelay = "plant"\n'
    c = build(text, "p2_none.toml", SCEN).controller("PPASTDO")  # none declared: none known, the plain observer
    assert c.actuator_bandwidth is None and c.delay_samples == 0
    plain = build(text.replace('\n[controllers.PPASTDO.knows]\nactuator_bandwidth = "plant"\ndelay = "plant"\n', ""),
                  "p2.toml", SCEN).controller("PPASTDO")
    np.testing.assert_array_equal(c.params, plain.params)
    assert c.state.size == plain.state.size


def test_check_says_what_the_controller_knows(tmp_path):
    from typer.testing import CliRunner

    from ffsm.cli import app

    f = tmp_path / "p2.toml"
    f.write_text(_p2(6.0, 7.5).replace("horizon = 8.0", "horizon = 1.0"))
    res = CliRunner().invoke(app, ["check", str(f)])
    assert "knows: the actuators' lag, 7.5 Hz" in res.stdout, res.output


def test_a_bandwidth_advised_to_a_controller_that_knows_the_plants_is_accepted_when_followed():
    """knows = "plant": the refusal's bandwidth was verified with the controller knowing that bandwidth, as the
    scenario followed makes it (its advice once ignored the belief moving with the plant)."""
    import re

    def text(bw):
        t = (SCEN / "p2_uncertain.toml").read_text().replace("horizon = 20.0", "horizon = 2.0")
        t = t[:t.index("[controllers.PPSMC]")] + '[controllers.PPASTDO]\ngains = "auto"\n\n' + t[t.index("[timing]"):]
        return t + f'\n[plant.actuators]\nbandwidth = {bw!r}\n\n[controllers.PPASTDO.knows]\n' \
            'actuator_bandwidth = "plant"\n'

    sg = build(text(0.1), "p2_slow.toml", SCEN).sized("PPASTDO")
    assert not sg.feasible
    said = next(a for a in sg.feature_advice if a.startswith("actuators.bandwidth"))
    bw = float(re.match(r"actuators\.bandwidth ≥ ([0-9.e+]+) Hz", said).group(1))
    followed = build(text(bw), "p2_followed.toml", SCEN)
    assert followed.controller("PPASTDO").actuator_bandwidth == bw
    assert followed.sized("PPASTDO").feasible


def _steps(delay_samples, count):
    """``count`` samples of a PP-ASTDO knowing ``delay_samples`` at one measurement and one time (F̂, Ĝ fixed):
    per sample its s, D̂ and ŝ̇."""
    model = ffsm.planar_2dof()
    task = ffsm.Task.of("planar_position", "tool")
    c = PPASTDO(model, task, ffsm.Funnel(0.1, 0.005, 1.0, 0.2), delay_samples=delay_samples)
    q = model.configuration([0.3, 1.2])
    g = ffsm.frame_pose(model, q, "tool")
    gd = g.copy()
    gd[:3, 3] += [0.03, -0.02, 0.0]
    desired, meas = Desired(gd, np.zeros(6), np.zeros(6)), Measurement(q, np.zeros(model.nv), g)
    c.reset(0.0, meas, desired)
    out = []
    for _ in range(count):
        c.step(0.0, meas, desired, TS)
        out.append({k: np.array(c.signals[k], float) for k in ("s", "D_hat", "sdot_hat")})
    return c, out


def test_a_known_delay_predicts_the_measured_s_with_the_command_that_moved_it_and_acts_on_s_carried_over_it():
    """THEORY §10d, d = 2 samples, P2 (m = n = 2, so Ĝτ = u exactly): ŝ̇_k = F̂ + Ĝτ_{k−2} (the ring's oldest, zero
    before the start), and u_k = −F̂ − K ŝ_k − D̂_k with ŝ_k = s + T_s(2(F̂ + D̂_k) + Ĝτ_{k−1} + Ĝτ_{k−2})."""
    c, r = _steps(2, 5)
    K = c.params[:2]
    assert c.params[8 * 2 + 2] == 2.0 and c.state.size == 1 + 4 * 2 + 2 * 2
    F = r[0]["sdot_hat"]
    np.testing.assert_array_equal(r[1]["sdot_hat"], F)  # τ_{−1} = τ_{−2} = 0: F̂ alone, twice
    assert np.all(np.abs(F) > 1e-6)
    s = r[0]["s"]
    u = [r[k + 2]["sdot_hat"] - F for k in range(3)]  # Ĝτ_k, read two samples later
    np.testing.assert_allclose(u[0], -F - K * (s + TS * 2 * F), rtol=1e-9)  # D̂_0 = 0, no command yet
    D2 = r[2]["D_hat"]
    pred = s + TS * (2 * (F + D2) + u[1] + u[0])
    np.testing.assert_allclose(u[2], -F - K * pred - D2, rtol=1e-9)
    plain, rp = _steps(0, 1)
    assert plain.state.size == 1 + 4 * 2 and plain.params[8 * 2 + 2] == 0.0
    np.testing.assert_allclose(rp[0]["sdot_hat"] - F, -F - K * s, rtol=1e-9)  # the plain law on the measured s


def _p2_delay(latency: dict, knows) -> str:
    t = (SCEN / "p2_uncertain.toml").read_text()
    t = t[:t.index("[controllers.PPSMC]")] + t[t.index("[controllers.PPASTDO]"):t.index("[controllers.GJM")] + \
        t[t.index("[timing]"):]
    t = t.replace("horizon = 20.0", "horizon = 8.0")
    knows_table = "" if knows is None else f"\n[controllers.PPASTDO.knows]\ndelay = {knows!r}\n"
    return t + "\n[plant.latency]\n" + "".join(f"{k} = {v!r}\n" for k, v in latency.items()) + knows_table


ALL_4MS = {"encoders": 0.004, "base": 0.004, "tool": 0.004}


@pytest.mark.parametrize("latency, knows, kept", [
    (ALL_4MS, None, False), (ALL_4MS, "plant", True), (ALL_4MS, 0.002, True), (ALL_4MS, 0.006, True),
    ({"encoders": 0.002, "base": 0.002, "tool": 0.002, "compute": 0.002}, "plant", True),
])
def test_p2_with_four_samples_of_delay_keeps_the_funnel_when_the_controller_knows_it(latency, knows, kept):
    case = build(_p2_delay(latency, knows), "p2_delay.toml", SCEN)
    c = case.controller("PPASTDO")
    if knows == "plant":
        assert c.delay_samples == 4  # the longest sensor delay plus the computation's
    ds = simulate(case.plant, c, case.trajectory, **case.sim_kwargs)
    assert (ds.attrs["status"] == "ok") is kept, (latency, knows, ds.attrs["status"])
    if kept:
        assert float(ds.margin.min()) > 0.1


@pytest.mark.parametrize("knows, latency, message", [
    (0.0015, ALL_4MS, r"controllers\.PPASTDO\.knows\.delay = 0\.0015 s is 1\.5 samples .*expected a whole number of "
                      r"samples \(0\.001 s or 0\.002 s\)"),
    (1.025, ALL_4MS, r"controllers\.PPASTDO\.knows\.delay = 1\.025 s is 1025 samples .*expected at most 1024"),
    ("plant", {"encoders": 1.0, "compute": 0.025},
     r"controllers\.PPASTDO\.knows\.delay = \"plant\" \(the declared \[plant\.latency\], longest sensor delay plus "
     r"the computation's\) is 1025 samples .*expected at most 1024"),
])
def test_a_known_delay_that_is_not_one_is_refused_by_name(knows, latency, message):
    text = _p2_delay(latency, knows)
    with pytest.raises(ffsm.FfsmError, match=message):
        build(text, "bad.toml", SCEN).controller("PPASTDO")


def test_theorys_residual_lag_numbers_are_the_tools_and_say_what_the_text_says():
    """THEORY §10d, "What the sizing takes of it": its block is what tools/residual_lag_numbers.py renders from the
    saved numbers; T_r is the known lag's residual on the plant 20 % slower, 1/(0.8 ω_b) − 1/ω_b; sized for it the
    gains are larger and the run asks more torque for no more than a hundredth of margin, both sets accepted."""
    import importlib.util
    import json
    import sys

    root = Path(__file__).parents[1]
    spec = importlib.util.spec_from_file_location("residual_lag_numbers", root / "tools" / "residual_lag_numbers.py")
    tool = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("residual_lag_numbers", tool)
    spec.loader.exec_module(tool)
    from blocks import read_block

    rows = json.loads(tool.SAVED.read_text(encoding="utf-8"))["rows"]
    theory = (root / "docs" / "THEORY.md").read_text(encoding="utf-8")
    assert read_block(theory, "residual-lag", inline=True) == tool.sentence(rows)
    assert [r["f_b"] for r in rows] == list(tool.BANDWIDTHS)
    for r in rows:
        w = 2 * math.pi * r["f_b"]
        assert r["late"] == pytest.approx(1 / (0.8 * w) - 1 / w, rel=1e-12)
        a, b = r["rigid"], r["later"]
        assert a["feasible"] and b["feasible"] and a["verified"] >= 0.05  # δ/4
        assert b["verified"] - a["verified"] < 0.01 and abs(b["run"]["margin"] - a["run"]["margin"]) < 0.05
        assert min(b["lam"]) > max(a["lam"]) and b["run"]["commanded"] > 2 * a["run"]["commanded"]
        assert b["run"]["delivered"] > a["run"]["delivered"]
