"""The verification on the declared plant (THEORY §10c step 4, §12b): what `ffsm check` accepts with a
scenario's [plant.*] features keeps the funnel when run with them, what it refuses it refuses with values
that, followed, are accepted, and explicit gains of a funnel law go through the same runs."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from typer.testing import CliRunner

from ffsm.cli import app
from ffsm.scenario.load import build
from ffsm.sim.simulate import simulate

SCEN = Path(__file__).parents[1] / "scenarios"


def p2_auto(kind: str, features: str, horizon: float = 2.0) -> str:
    """P2's uncertain case with one auto controller, a short horizon and the given [plant.*] tables."""
    text = (SCEN / "p2_uncertain.toml").read_text().replace("horizon = 20.0", f"horizon = {horizon}")
    text = text[:text.index("[controllers.PPSMC]")] + f'[controllers.{kind}]\ngains = "auto"\n\n' + \
        text[text.index("[timing]"):]
    return text + "\n" + features


def run(case, kind, gains=None):
    """A run of the declared plant (its features as declared); ``gains``: these (a refused controller's)."""
    ctrl = case.controller(kind) if gains is None else case._build(kind, gains)
    return simulate(case.plant, ctrl, case.trajectory, **case.sim_kwargs)


def test_a_bandwidth_the_refusal_names_is_accepted_and_the_run_keeps_the_funnel():
    kind = "SuperTwisting"
    case = build(p2_auto(kind, "[plant.actuators]\nbandwidth = 5.0\n"), "p2_5hz.toml", SCEN)
    sg = case.sized(kind)
    assert not sg.feasible and sg.plant_stress == "bandwidth ×0.8"
    assert run(case, kind, sg.gains).attrs["status"] == "funnel_violation"  # the refusal was right: it leaves
    said = next(a for a in sg.feature_advice if a.startswith("actuators.bandwidth"))
    bw = float(re.match(r"actuators\.bandwidth ≥ ([0-9.e+]+) Hz \(declared 5\) keeps it", said).group(1))
    assert 5.0 < bw < 5.0 * 1024
    followed = build(p2_auto(kind, f"[plant.actuators]\nbandwidth = {bw!r}\n"), "p2_followed.toml", SCEN)
    ok = followed.sized(kind)
    assert ok.feasible and float(ok.verified_margin.min()) >= 0.25 * 0.2
    ds = run(followed, kind)
    assert ds.attrs["status"] == "ok" and float(ds.margin.min()) > 0.0


def test_a_delay_the_refusal_names_is_accepted():
    kind = "PPASTDO"
    case = build(p2_auto(kind, "[plant.latency]\nencoders = 0.002\n"), "p2_delay.toml", SCEN)
    sg = case.sized(kind)
    assert not sg.feasible and sg.plant_stress == "delays encoders 3 samples"
    said = [a for a in sg.feature_advice if "latency.encoders" in a]
    assert said == ["no latency.encoders (declared 2 samples; 1 is refused) keeps it"]
    # 1 sample is refused (stressed to 2), none is accepted: what the advice says, checked both ways
    assert not build(p2_auto(kind, "[plant.latency]\nencoders = 0.001\n"), "p2_d1.toml", SCEN).sized(kind).feasible
    assert build(p2_auto(kind, "[plant.latency]\nencoders = 0.0\n"), "p2_d0.toml", SCEN).sized(kind).feasible


@pytest.mark.parametrize("features", [
    "[plant.latency]\ntool = 0.001\n\n[plant.actuators]\nbandwidth = 200.0\n",
    "[plant.joints]\nstiffness = 1.0e5\ndamping = 5.0\nrotor_inertia = 1.0e-6\ngear_ratio = 100.0\n\n"
    "[plant.friction]\ncoulomb = 0.2\nstatic = 0.3\nsmoothing = 1.0e-2\n",
])
def test_accepted_on_the_declared_plant_means_the_run_with_its_features_keeps_the_funnel(features):
    for kind in ("PPASTDO", "SuperTwisting"):
        case = build(p2_auto(kind, features, horizon=4.0), "p2_feat.toml", SCEN)
        sg = case.sized(kind)
        assert sg.plant_stress
        if sg.feasible:
            ds = run(case, kind)
            assert ds.attrs["status"] == "ok" and float(ds.margin.min()) > 0.0, (kind, features)


def test_check_verifies_explicit_gains_of_a_funnel_law_and_refuses_those_that_fail():
    """The paper's P2 gains: PP-SMC's (φ = 0) leave the funnel at a stressed corner and are refused by
    ffsm check, naming the run; PP-ASTDO's and super-twisting's keep δ/4; the baselines hold no funnel and
    are not verified."""
    res = CliRunner().invoke(app, ["check", str(SCEN / "p2_uncertain.toml")])
    assert res.exit_code == 2, res.output
    line = next(ln for ln in res.stderr.splitlines() if "controllers.PPSMC.gains" in ln)
    assert "the gains given fail the verification runs" in line and "on the stressed run 'mass ×0.76" in line
    margins = {}
    block = res.stdout.split("  controller ")
    for part in block[1:]:
        name = part.split(":")[0]
        m = re.search(r"smallest funnel margin \[([^\]]+)\], required ≥ 0.05", part)
        margins[name] = None if m is None else min(float(x) for x in m.group(1).split(","))
    assert margins["PPSMC"] < 0.0
    assert margins["PPASTDO"] >= 0.05 and margins["SuperTwisting"] >= 0.05
    assert margins["GJMComputedTorque"] is None and margins["TaskSMC"] is None
    ok = CliRunner().invoke(app, ["check", str(SCEN / "p2_uncertain.toml"), "-c", "PPASTDO"])
    assert ok.exit_code == 0 and ok.stdout.splitlines()[-1] == "ok"


@pytest.mark.parametrize("noise, kept", [(0.0, True), (5e-4, False)])
def test_the_verification_runs_have_the_declared_sensors_noise(noise, kept):
    """A camera whose tool position is 0.5 mm noisy (ρ∞ = 5 mm, δρ∞ = 1 mm): P2's given PP-ASTDO gains leave the
    funnel in the run, and the verification, which draws the declared noise, refuses them; noiseless, both keep
    it. Without the sensors in the verification runs the noisy case was accepted, then lost."""
    t = (SCEN / "p2_uncertain.toml").read_text().replace("horizon = 20.0", "horizon = 8.0")
    t = t[:t.index("[controllers.PPSMC]")] + t[t.index("[controllers.PPASTDO]"):t.index("[controllers.GJM")] + \
        t[t.index("[timing]"):]
    case = build(t + f"\n[sensors]\ntool_position = {noise!r}\n", "p2_noisy.toml", SCEN)
    assert (run(case, "PPASTDO").attrs["status"] == "ok") is kept
    assert case.sized("PPASTDO", given=True).feasible is kept
