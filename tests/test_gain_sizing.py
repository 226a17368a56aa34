"""Auto gains (THEORY §10c) held to what the theory says, computed here independently of ffsm's sizing.

- every sized gain against its rule, from the bounds the sizing returns (P2, three T_s and ρ∞, one of
  them where PP-ASTDO's K covers the late estimate's feedback c);
- the bounds themselves (D̄, L̄) recomputed from the nominal run with A_t from Pinocchio;
- the T_s estimate and the rounding of a refusal's numbers;
- the guarantee: accepted gains kept the margin δ/4 on every verification run, and plants drawn
  inside the declared set keep the funnel;
- a refusal's advice, followed both ways, is accepted and keeps the funnel; the search's bracket;
- check and run size only the selected controllers; a verdict per controller;
- the self-motion hold keeps a light free joint within its limits (n > m).
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

import ffsm
from ffsm.cli import app
from ffsm.control import CONTROLLERS, PPASTDO
from ffsm.model.urdf import to_urdf
from ffsm.scenario.load import build, build_trajectory, sizing_inputs
from ffsm.sim.gain_check import size_gains, two_digits
from ffsm.sim.sizing import _ts_estimate
from pinocchio_bridge import PinBridge

ROOT = Path(__file__).parents[1]
SCEN = ROOT / "scenarios"
DELTA = 0.2
FUNNEL_LAWS = ("PPSMC", "PPASTDO", "SuperTwisting")


def p2_text(Ts=0.001, rho_inf=0.005, *, model_error=True, length=False) -> str:
    """P2 uncertain with every controller on auto; without ``length`` its link lengths are exact, so that no
    kinematic bias enters λ (and the rules can be checked from D̄ and L̄ alone)."""
    text = (SCEN / "p2_uncertain.toml").read_text(encoding="utf-8")
    text = re.sub(r"(?m)^gains = .*$", 'gains = "auto"', text)
    text = text.replace("Ts = 0.001", f"Ts = {Ts!r}").replace("rho_inf = 0.005", f"rho_inf = {rho_inf!r}")
    if not length:
        text = re.sub(r"(?m)^length = .*$", "", text)
    if not model_error:
        text = re.sub(r"(?m)^(mass|inertia|length) = .*$", "", text)
    return text


def sized(case, controllers, **kw):
    """ffsm.size_gains for a scenario, as the scenario's own sizing calls it."""
    unc, dist = sizing_inputs(case)
    k = case.sim_kwargs
    return size_gains(case.nominal, case.task, case.funnel, case.trajectory, Ts=k["Ts"], horizon=k["horizon"],
                      theta0=k["theta0"], uncertainty=unc, disturbance=dist, controllers=controllers,
                      dtheta0=k["dtheta0"], momentum0=k["momentum0"],
                      trajectory_for=lambda m: build_trajectory(case.scenario, m, case.task, case.source), **kw)


def T(z, delta=DELTA):
    """The modified transformation of THEORY §7 (e(0) ≥ 0)."""
    return 0.5 * math.log((delta + z) / (delta * (1.0 - z)))


def run(case, kind, controller=None):
    return ffsm.simulate(case.plant, controller or case.controller(kind), case.trajectory,
                         **{k: v for k, v in case.sim_kwargs.items() if k != "log_every"})


# ----------------------------------------------------------------------------------------- the rules
@pytest.mark.parametrize("Ts, rho_inf", [(0.001, 0.005), (0.004, 0.005), (0.001, 0.0003), (0.002, 0.0002)])
def test_sized_gains_follow_the_rules_of_theory_10c(Ts, rho_inf):
    case = build(p2_text(Ts, rho_inf), "p2_auto.toml", SCEN)
    out = sized(case, FUNNEL_LAWS, verify=False, advise=False)
    room = 0.5 * abs(T(-0.5 * DELTA))  # ε_room = ½|T(−δ/2)|
    lam0, lam_max, l_rate = min(30.0 * 1.0, 0.03 / Ts), 0.2 / Ts, 1.0

    def lam_of(need):
        return np.clip(np.maximum(lam0, need), lam0, lam_max)

    D, L = out["PPSMC"].D_bar, out["PPSMC"].L_bar
    for sg in out.values():  # one set of bounds for every controller
        np.testing.assert_array_equal(sg.D_bar, D)
        np.testing.assert_array_equal(sg.L_bar, L)
    g = out["PPSMC"].gains
    need = 2.0 * Ts * D / room
    np.testing.assert_allclose(out["PPSMC"].need, need, rtol=1e-12)
    np.testing.assert_allclose(g["eta"], 1.5 * D, rtol=1e-12)
    np.testing.assert_allclose(g["phi"], 1.5 * D * Ts, rtol=1e-12)
    np.testing.assert_allclose(g["lam"], lam_of(need), rtol=1e-12)
    np.testing.assert_allclose(g["K"], lam_of(need), rtol=1e-12)
    assert out["PPSMC"].analytic_feasible == bool(np.all(need <= lam_max))

    g = out["SuperTwisting"].gains
    np.testing.assert_allclose(g["k2"], 1.2 * L, rtol=1e-12)
    np.testing.assert_allclose(g["k1"], 1.5 * np.sqrt(1.2 * L), rtol=1e-12)
    np.testing.assert_allclose(g["lam"], lam_of(need), rtol=1e-12)

    g = out["PPASTDO"].gains
    alpha = np.maximum(1.2 * L / 2.0, 1.5 * np.sqrt(L))  # ε_β = 1
    for name in ("alpha0", "alpha_min"):
        np.testing.assert_allclose(g[name], alpha, rtol=1e-12)
    for name in ("omega", "eta_alpha"):
        np.testing.assert_allclose(g[name], alpha * l_rate, rtol=1e-12)
    np.testing.assert_allclose(g["mu"], np.maximum(Ts * Ts * L, 1e-9), rtol=1e-12)
    assert g["gamma"] == 2.0 and g["eps_beta"] == 1.0
    lam1, c = _astdo_lam_K(out["PPASTDO"], D, L, Ts, Ts, room)
    if rho_inf == 0.0003:  # K = c − λ below λ_max: the feedback rule is the one that decides
        assert np.any((c - lam1 > lam1) & (c - lam1 < lam_max))
    if rho_inf == 0.0002:  # c − λ past λ_max: K = λ_max and λ takes the rest
        assert np.any(c - lam1 > lam_max)


def _astdo_lam_K(sg, D, L, Ts, late, room):
    """PP-ASTDO's λ, K and need against THEORY §10c's rules with the estimate ``late`` s late (T_s, or T_s + T_r
    for what the controller knows, §10d); returns (λ from the residual, c)."""
    lam0, lam_max = min(30.0, 0.03 / Ts), 0.2 / Ts
    lam1 = np.clip(np.maximum(lam0, np.sqrt(2.0 * late * L / room)), lam0, lam_max)
    c = late * D * 2.0 * (1.0 - DELTA) / (1.0 + DELTA)  # the late estimate's feedback
    K = np.maximum(lam1, c - lam1)
    lam = np.where(K > lam_max, np.minimum(lam_max, np.maximum(lam1, c - lam_max)), lam1)
    np.testing.assert_allclose(sg.gains["K"], np.minimum(K, lam_max), rtol=1e-12)
    np.testing.assert_allclose(sg.gains["lam"], lam, rtol=1e-12)
    np.testing.assert_allclose(sg.need, np.maximum(np.sqrt(2.0 * late * L / room), 0.5 * c), rtol=1e-12)
    return lam1, c


@pytest.mark.parametrize("knows, rho_inf", [({"actuator_bandwidth": 7.5}, 0.005), ({"delay_samples": 2}, 0.005),
                                            ({"actuator_bandwidth": 6.0, "delay_samples": 7}, 0.005),
                                            ({"actuator_bandwidth": 7.5}, 0.002)])
def test_the_residual_lateness_of_what_ppastdo_knows_is_stated_and_the_rules_take_a_lateness_with_ts(knows, rho_inf):
    """THEORY §10d, "What the sizing takes of it": P2 with a 6 Hz actuator and delays (encoders 2 ms, the
    computation 1 ms). Knowing a lag or a delay, the cancellation is still T_r late on the verification's plant
    (bandwidth ×0.8, each delay a sample longer: a loop of 3 + 2 samples), T_r pinned to its formula and stated
    in a note; the gains stay the rigid model's, bit for bit (measured: sized for T_r they ask several times the
    torque for no margin). Sized for a lateness (``late``), the rules take T_s + late where they take T_s, the
    bounds unchanged; at ρ∞ = 2 mm the late estimate's feedback c then decides K."""
    Ts = 0.001
    case = build(p2_text(Ts, rho_inf) + "\n[plant.actuators]\nbandwidth = 6.0\n\n[plant.latency]\nencoders = 0.002\n"
                 "compute = 0.001\n", "p2_lag.toml", SCEN)
    feats = case.sim_kwargs["features"]
    late = 0.0
    if "actuator_bandwidth" in knows:
        late += abs(1.0 / (2 * math.pi * 0.8 * 6.0) - 1.0 / (2 * math.pi * knows["actuator_bandwidth"]))
    if "delay_samples" in knows:
        late += abs((3 + 2) - knows["delay_samples"]) * Ts
    knowing = sized(case, ("PPASTDO",), verify=False, advise=False, features=feats, fixed=dict(knows))["PPASTDO"]
    plain = sized(case, ("PPASTDO",), verify=False, advise=False, features=feats)["PPASTDO"]
    rigid = sized(case, ("PPASTDO",), verify=False, advise=False)["PPASTDO"]
    assert knowing.residual_lateness == pytest.approx(late, rel=1e-12)
    assert plain.residual_lateness == 0.0 and rigid.residual_lateness == 0.0
    assert any(f"leaves the cancellation {late * 1e3:.3g} ms late on the plant verified" in n for n in knowing.notes)
    for name in ("lam", "K"):
        np.testing.assert_array_equal(knowing.gains[name], rigid.gains[name])
        np.testing.assert_array_equal(plain.gains[name], rigid.gains[name])
    later = sized(case, ("PPASTDO",), verify=False, advise=False, features=feats, fixed=dict(knows),
                  late=late)["PPASTDO"]
    room = 0.5 * abs(T(-0.5 * DELTA))
    np.testing.assert_array_equal(later.D_bar, rigid.D_bar)
    np.testing.assert_array_equal(later.L_bar, rigid.L_bar)
    lam1, c = _astdo_lam_K(later, rigid.D_bar, rigid.L_bar, Ts, Ts + late, room)
    assert any(f"sized for a cancellation {late * 1e3:.3g} ms later than the sample" in n for n in later.notes)
    if rho_inf == 0.002:
        assert np.any(c - lam1 > lam1)


def test_disturbance_bounds_recomputed_with_pinocchio():
    """No model error: D̄ = r ⊙ max_k |SΠA_t(q_k)| τ̄_d + 1 over the nominal run's 200 samples and
    L̄ = max |ΔD/Δt| + D̄ max(ω_d, l) + D̄/horizon, with A_t = J_t M⁻¹[0; I] from Pinocchio (THEORY §10c)."""
    Ts = 0.001
    case = build(p2_text(Ts, model_error=False), "p2_auto.toml", SCEN)
    assert sizing_inputs(case)[0] == ffsm.Uncertainty()
    sg = sized(case, ("PPASTDO",), verify=False, advise=False)["PPASTDO"]
    nominal, task, funnel = case.nominal, case.task, case.funnel.for_task(2)
    lam0 = min(30.0, 0.03 / Ts)
    prov = PPASTDO(nominal, task, funnel, lam=lam0, K=lam0, alpha0=10.0, discretization="implicit")
    k = case.sim_kwargs
    ds = ffsm.simulate(nominal, prov, case.trajectory, horizon=k["horizon"], Ts=Ts, theta0=k["theta0"],
                       dtheta0=k["dtheta0"], momentum0=k["momentum0"])
    n_t = ds.sizes["time"]
    idx = np.unique(np.linspace(0, n_t - 1, 200).astype(int))
    br = PinBridge(to_urdf(nominal), nominal)
    tau_bar = np.array([0.5, 0.5])
    r = 0.5 * (1.0 / DELTA + 1.0) / 0.005  # T'(0)/ρ∞
    sel = list(task.index)
    D_t = []
    for q in ds.q.values[idx]:
        J, M = br.frame_jacobian(q, "tool"), br.mass_matrix(q)
        A = J @ np.linalg.solve(M, np.eye(nominal.nv)[:, 6:])
        P = np.eye(6)
        P[:3, :3] = br.frame_pose(q, "tool")[:3, :3]
        D_t.append(r * (np.abs((P @ A)[sel]) @ tau_bar))
    D_t = np.array(D_t)
    D_bar = D_t.max(axis=0) + 1.0
    np.testing.assert_allclose(sg.D_bar, D_bar, rtol=1e-8)
    rate = np.abs(np.diff(D_t, axis=0)) / np.diff(ds.time.values[idx])[:, None]
    L_bar = rate.max(axis=0) + D_bar * 1.0 + D_bar / 20.0
    np.testing.assert_allclose(sg.L_bar, L_bar, rtol=1e-8)


def test_ts_estimate_is_where_the_need_meets_the_limit():
    """need/λ_max ∝ T_s^p: at the estimate, need · (T_est/T_s)^p reaches λ_max(T_est) = 0.2/T_est."""
    for Ts, need, p in [(0.01, np.array([30.0, 83.0]), 2.0), (0.001, np.array([420.0]), 1.5)]:
        est = _ts_estimate(Ts, need, p)
        assert np.max(need) / (0.2 / Ts) * (est / Ts) ** p == pytest.approx(1.0, rel=1e-12)


@settings(max_examples=200, deadline=None)
@given(st.floats(1e-7, 1e4, allow_nan=False))
def test_advice_rounding_is_in_the_safe_direction(x):
    """A T_s is rounded down, a ρ∞ up, to two significant digits (what a user types back)."""
    down, up = two_digits(x, up=False), two_digits(x, up=True)
    assert down <= x * (1 + 1e-12) and up >= x * (1 - 1e-12)
    assert up / x < 1.1 + 1e-9 and x / down < 1.1 + 1e-9
    for y in (down, up):
        assert float(f"{y:.2g}") == y


# ----------------------------------------------------------------------------------------- the guarantee
def test_accepted_gains_kept_the_margin_and_interior_plants_keep_the_funnel():
    """P2 at 4 ms: each funnel law is accepted after 8 verification runs, each with margin ≥ δ/4 on every
    component; then plants and disturbances drawn inside the declared set all keep the funnel."""
    case = build(p2_text(0.004, length=True), "p2_auto.toml", SCEN)
    rng = np.random.default_rng(20)
    unc = sizing_inputs(case)[0]
    assert unc.mass == pytest.approx(0.2) and unc.length == pytest.approx(0.03)
    for kind in ("PPASTDO", "PPSMC"):
        sg = case.sized(kind)
        assert sg.feasible and len(sg.verification) == 8
        # the stressed corners: the declared uncertainty and disturbance ×1.2, both signs of the peak
        labels = " | ".join(v.label for v in sg.verification)
        for word in ("mass ×1.24", "mass ×0.76", "inertia ×1.24", "length ×1.036", "length ×0.964",
                     "disturbance ×1.2 peaking (+)", "disturbance ×1.2 peaking (−)"):
            assert word in labels, (word, labels)
        for v in sg.verification:
            assert v.status == "ok" and np.all(v.margin >= 0.25 * DELTA), (v.label, v.margin)  # δ/4, as stated
        np.testing.assert_array_equal(sg.margin_required, 0.25 * DELTA)
        ctrl_gains = case.controller(kind).gain_values
        for _ in range(6):
            f = rng.uniform(-1.0, 1.0, size=3) * np.array([unc.mass, unc.inertia, unc.length])
            plant = case.nominal.perturbed(mass=1 + f[0], inertia=1 + f[1], length=1 + f[2], name="draw")
            traj = build_trajectory(case.scenario, plant, case.task, case.source)
            amp = 0.5 * rng.uniform(0.0, 1.0)
            dist = ffsm.Disturbance(joint_torque=ffsm.Sinusoid(amp, rng.uniform(0.2, 1.0), rng.uniform(0, 6.3, 2)))
            ctrl = CONTROLLERS[kind](case.nominal, case.task, case.funnel, **ctrl_gains)
            kw = {k: v for k, v in case.sim_kwargs.items() if k not in ("log_every", "disturbance")}
            ds = ffsm.simulate(plant, ctrl, traj, disturbance=dist, **kw)
            assert ds.attrs["status"] == "ok", (kind, f, amp)
            assert float(ds.margin.min()) > 0.0


# ----------------------------------------------------------------------------------------- the advice
def _refusal(res, kind):
    line = next(ln for ln in res.stderr.splitlines() if f"controllers.{kind}.gains" in ln)
    ts = float(re.search(r"needs T_s ≤ ([0-9.e-]+) s", line).group(1))
    rho = re.search(r"rho_inf ≥ \[([^\]]+)\]", line)
    return ts, (None if rho is None else [float(x) for x in rho.group(1).split(",")])


@pytest.mark.parametrize("Ts, kinds", [(0.02, FUNNEL_LAWS), (0.04, ("PPASTDO",))])
def test_a_refusals_advice_followed_both_ways_is_accepted_and_keeps_the_funnel(tmp_path, Ts, kinds):
    """P2 at 20 ms: the three funnel laws are refused; the T_s each names, and the ρ∞ each names at 20 ms,
    are accepted by ffsm check and the runs there keep the funnel (issue: every number a refusal names).
    At 40 ms PP-ASTDO's first ρ∞ guess passes ρ0: the search stays below it (0.95 ρ0) and still finds one."""
    f = tmp_path / "p2.toml"
    f.write_text(p2_text(Ts, length=True), encoding="utf-8")
    res = CliRunner().invoke(app, ["check", str(f), *sum((["-c", k] for k in kinds), [])])
    assert res.exit_code == 2, res.output
    for kind in kinds:
        assert f"controller {kind}: refused" in res.stdout
        ts, rho = _refusal(res, kind)
        assert ts < Ts and two_digits(ts, up=False) == ts
        follow = [p2_text(ts, length=True)]
        assert rho is not None, (kind, res.stderr)  # a ρ∞ below ρ0 exists in every one of these cases
        if rho is not None:
            assert len(rho) == 2 and all(0.005 < x < 0.1 for x in rho)
            follow.append(p2_text(Ts, length=True).replace("rho_inf = 0.005", f"rho_inf = {rho!r}"))
        for text in follow:
            case = build(text, "followed.toml", SCEN)
            sg = case.sized(kind)
            assert sg.feasible, sg.why(case.scenario.timing.Ts, case.funnel.rho_inf)
            ds = run(case, kind)
            assert ds.attrs["status"] == "ok" and float(ds.margin.min()) > 0.0, kind


def test_the_named_ts_is_bracketed_by_a_refused_one():
    """The search keeps the smallest T_s it refused above the one it names: refused there by the same
    procedure, and within 1.5× of the named one (the search's resolution)."""
    case = build(p2_text(0.01, length=True), "p2_10ms.toml", SCEN)
    sg = sized(case, ("PPSMC",))["PPSMC"]
    assert not sg.feasible and sg.Ts_needed is not None and sg.Ts_refused is not None
    assert sg.Ts_needed < sg.Ts_refused <= 1.5 * sg.Ts_needed
    again = build(p2_text(sg.Ts_refused, length=True), "p2_refused.toml", SCEN)
    with pytest.raises(ffsm.FfsmError, match="too slow"):
        again.controller("PPSMC")
    ok = build(p2_text(sg.Ts_needed, length=True), "p2_named.toml", SCEN)
    assert ok.sized("PPSMC").feasible


# ----------------------------------------------------------------------------------------- selected controllers
def test_check_and_run_size_only_the_selected_controllers(tmp_path):
    """P2 at 10 ms: PP-SMC is refused, PP-ASTDO is not. check -c PPASTDO: exit 0, PP-SMC only named as not
    selected; check of all: a verdict per controller, one error line for PP-SMC, exit 2; run -c PPASTDO runs."""
    f = tmp_path / "p2_10ms.toml"
    f.write_text(p2_text(0.01, length=True), encoding="utf-8")
    runner = CliRunner()
    res = runner.invoke(app, ["check", str(f), "-c", "PPASTDO"])
    assert res.exit_code == 0, res.output
    assert "controller PPASTDO: lam=" in res.stdout and "PPSMC" not in res.stdout
    assert re.search(r"note: not selected, so neither sized nor checked: .*PPSMC", res.stderr)
    res = runner.invoke(app, ["check", str(f)])
    assert res.exit_code == 2
    assert "controller PPSMC: refused" in res.stdout and "controller PPASTDO: lam=" in res.stdout
    errors = [ln for ln in res.stderr.splitlines() if ln.startswith("ffsm: error:")]
    assert len(errors) == 1 and "controllers.PPSMC.gains: auto:" in errors[0], res.stderr
    assert not res.stdout.rstrip().endswith("ok")
    res = runner.invoke(app, ["run", str(f), "-c", "PPASTDO", "--horizon", "2", "--out", str(tmp_path / "o"),
                              "--no-figures"])
    assert res.exit_code == 0, res.output
    assert list((tmp_path / "o").rglob("result.nc"))
    res = runner.invoke(app, ["run", str(f), "-c", "PPSMC", "--horizon", "2", "--out", str(tmp_path / "p")])
    assert res.exit_code == 2 and "controllers.PPSMC.gains: auto:" in res.stderr
