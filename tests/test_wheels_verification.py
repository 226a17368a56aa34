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
from ffsm.sim.wheel_sizing import envelope, wheel_wrench, wheel_wrench_along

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


# ----------------------------------------------------------------------------------- wheels with a capture

TWO_WHEELS = dict(axes=[[0.3, 0.0, 1.0], [0.0, 1.0, 0.2]], inertia=[0.05, 0.03], friction=[0.02, 0.01])


def _p2_target():
    from test_capture import _grasp

    return ffsm.Payload(1.5, [0.1, 0.0, 0.0], np.diag([0.002, 0.01, 0.01]), _grasp([0, 0, 0.3], [0.05, 0, 0]),
                        name="target")


def test_the_impact_with_wheels_keeps_the_total_momentum_and_each_rotors_absolute_spin():
    """The grasp on the tree with the wheels (THEORY §12a, §12c): the target joins the arm's last body, the wheels stay
    on the base; the system's momentum (base, arm, wheels and target) is the same after to round-off, and a wheel
    takes no impulse, so its absolute spin a_iᵀω_b + φ̇_i does not change while the base's rate jumps."""
    from ffsm.algorithms import mass_matrix, momentum
    from ffsm.model.payload import with_payload
    from ffsm.sim.capture import impact

    arm, tgt = ffsm.planar_2dof(), _p2_target()
    wheels = ReactionWheels(**TWO_WHEELS)
    tree = plant_with_wheels(arm, wheels)
    merged = with_payload(tree, "tool", tgt)
    # the target on the tree with wheels is the merged arm with the wheels: the two constructions agree
    q = np.concatenate([arm.configuration([0.3, 1.2], [0.1, -0.2, 0.0], [0.1, 0.2, -0.1, 0.97]), [0.4, -1.0]])
    other = plant_with_wheels(with_payload(arm, "tool", tgt), wheels)
    assert np.allclose(mass_matrix(merged, q), mass_matrix(other, q), rtol=0, atol=1e-12)
    rng = np.random.default_rng(3)
    v = np.concatenate([rng.normal(size=arm.nv) * 0.3, [120.0, -80.0]])
    r = impact(tree, merged, q, v, "tool", ffsm.Target(tgt, np.array([0.05, -0.1, 0.02, 0.1, -0.2, 0.3])))
    assert np.abs(r.momentum_after - r.momentum_before).max() < 1e-13 * np.abs(r.momentum_before).max()
    assert np.abs(momentum(merged, q, r.v_plus) - r.momentum_before).max() < 1e-12
    spin = wheels.axes @ v[3:6] + v[arm.nv:]
    spin_after = wheels.axes @ r.v_plus[3:6] + r.v_plus[arm.nv:]
    assert np.abs(r.v_plus[3:6] - v[3:6]).max() > 1e-3  # the base's rate jumps...
    assert np.allclose(spin_after, spin, rtol=1e-13, atol=0)  # ...each rotor's absolute spin does not
    assert r.energy_lost == pytest.approx(r.energy_lost_formula, rel=1e-9)


def test_a_capture_with_the_base_held_by_wheels_keeps_the_total_momentum_in_the_closed_loop():
    """P2 holding its base with three skewed wheels grasps a tumbling target at t_c = 1.5 s: the logged momentum (the
    whole system's, target included before t_c) is constant across the impact to round-off and over the run to the
    integrator's error; the wheels take up the momentum the target brought about the base, and bring the base back
    to its attitude."""
    arm, tgt = ffsm.planar_2dof(), _p2_target()
    task = ffsm.Task.of("planar_position")
    q0 = arm.configuration([0.3, 1.2])
    p0 = ffsm.frame_pose(arm, q0, "tool")[:3, 3]
    traj = ffsm.Circle(p0 - np.array([-0.05, 0.05, 0.0]) - np.array([0.2, 0.0, 0.0]), 0.2, 0.5)
    c = ffsm.PPASTDO(arm, task, ffsm.Funnel(0.1, 0.005, 1.0, 0.2), lam=30.0, K=30.0)
    cap = ffsm.Capture(1.5, ffsm.Target(tgt, np.array([0.02, -0.03, 0.0, 0.0, 0.0, 0.1])),
                       estimate=tgt.scaled(0.8, 1.2), funnel=ffsm.Funnel(0.05, 0.005, 2.0, 0.2))
    wheels = ffsm.ReactionWheels([[0.3, 0.0, 1.0], [0.0, 1.0, 0.2], [1.0, 0.0, 0.0]], [0.05, 0.03, 0.04],
                                 torque_max=20.0, friction=[0.02, 0.01, 0.0])
    ds = ffsm.simulate(arm, c, traj, horizon=3.0, Ts=1e-3, theta0=[0.3, 1.2], capture=cap, wheels=wheels,
                       base_control=ffsm.BaseControl("controlled-floating", kp=2700.0, kd=190.0))
    a = ds.attrs
    assert a["status"] == "ok" and a["capture_status"] == "done"
    kc = int(round(a["capture_time"] / a["Ts"]))
    h = ds["momentum"].values
    steps = np.abs(np.diff(h, axis=0)).max(axis=1)
    assert steps[kc - 1] < 1e-13 * np.abs(h).max()
    assert np.abs(h - h[0]).max() < 1e-9
    assert a["capture_momentum_jump"] < 1e-13
    assert np.linalg.norm(np.asarray(eval(a["capture_target_momentum"]))) > 1e-3
    assert len(eval(a["capture_velocity_jump"])) == arm.nv  # ν's jump, the arm's and base's (not the wheels')
    # the wheels' momentum about z changes at the grasp and holds what the base would have taken
    hw = ds.wheel_speed.values * wheels.inertia @ wheels.axes
    assert abs(hw[kc + 5, 2] - hw[kc - 1, 2]) > 1e-3
    turned = 2.0 * np.arccos(np.clip(np.abs(ds.q.values[:, 3:7] @ ds.q.values[0, 3:7]), 0.0, 1.0))
    assert np.degrees(turned[-1]) < 0.02  # the grasp jolts it (by about 1.6°), the wheels bring it back


# ----------------------------------------------------------------------------------- a wheel too small

def _held_and_turned(ds):
    turned = 2.0 * np.arccos(np.clip(np.abs(ds.q.values[:, 3:7] @ ds.q.values[0, 3:7]), 0.0, 1.0))
    return float(np.degrees(turned).max())


def test_check_says_a_wheel_is_too_small_and_its_numbers_hold_the_base(tmp_path):
    """p2_wheels with its wheel's speed limit at 5 rad/s (0.25 N m s): `ffsm check` says in one line, naming
    base.wheels and the wheel, that it would saturate, with the momentum needed (the task's run with the limit lifted
    peaks at 44.8 rad/s, 2.24 N m s), the available one and the inertia and speed limit that hold it; the run as
    declared does saturate the wheel and lets the base turn; each of the printed values, written into the scenario,
    keeps the wheel below its limit, the base held and the funnel."""
    from typer.testing import CliRunner

    from ffsm.cli import app

    text = (ROOT / "scenarios/p2_wheels.toml").read_text().replace("speed_max = 600.0 ", "speed_max = 5.0 ")
    path = tmp_path / "p2_small_wheel.toml"
    path.write_text(text.replace('"robots/', f'"{ROOT}/scenarios/robots/'))
    res = CliRunner().invoke(app, ["check", str(path), "-c", "PPASTDO"])
    assert res.exit_code == 0, res.output
    said = [ln for ln in res.output.splitlines() if "would saturate" in ln]
    assert len(said) == 1, res.output
    line = said[0]
    assert line.strip().startswith("warning: base.wheels: wheel 1 would saturate")
    hit = re.search(r"needs ([\d.]+) N m s of it \(([\d.]+) rad/s\), it holds ([\d.]+) N m s .*inertia ≥ ([\d.]+) "
                    r"kg m² .* speed_max ≥ ([\d.]+) rad/s", line)
    assert hit, line
    need, speed, avail, J_adv, w_adv = map(float, hit.groups())
    assert avail == pytest.approx(0.05 * 5.0)
    assert need == pytest.approx(0.05 * speed, rel=2e-3) and need > avail
    # as declared: the wheel reaches its limit and the base is not held as it is with room to spin
    case = build(text, "p2_small_wheel.toml", base_dir=ROOT / "scenarios")
    ds = _run(case, "PPASTDO")
    assert ds.attrs["wheel_speed_excess"] >= 0.0
    turned_small = _held_and_turned(ds)
    roomy = _held_and_turned(_run(build((ROOT / "scenarios/p2_wheels.toml").read_text(), "p2_wheels.toml",
                                        base_dir=ROOT / "scenarios"), "PPASTDO"))
    assert turned_small > 3.0 * roomy
    # following each printed number
    for edited in (text.replace("inertia = 0.05 ", f"inertia = {J_adv!r} "),
                   text.replace("speed_max = 5.0 ", f"speed_max = {w_adv!r} ")):
        assert edited != text
        c = build(edited, "p2_advised.toml", base_dir=ROOT / "scenarios")
        assert all("would saturate" not in ln for ln in c.wheel_capacity()[1])
        d = _run(c, "PPASTDO")
        assert d.attrs["status"] == "ok"
        assert d.attrs["wheel_speed_excess"] < 0.0
        assert _held_and_turned(d) < 1.5 * roomy
    # and `ffsm check` of the advised inertia says how much of the wheel the task takes, no warning
    path.write_text(text.replace("inertia = 0.05 ", f"inertia = {J_adv!r} "))
    res = CliRunner().invoke(app, ["check", str(path), "-c", "PPASTDO"])
    assert res.exit_code == 0 and "would saturate" not in res.output
    took = re.search(r"wheels: the task needs at most ([\d.]+) of ([\d.]+) N m s \(wheel 1\)", res.output)
    assert took, res.output
    assert float(took.group(2)) == pytest.approx(J_adv * 5.0, rel=1e-2) and float(took.group(1)) * 1.1 <= J_adv * 5.0


def test_run_says_what_check_says_of_a_wheel_too_small_before_it_runs(tmp_path, monkeypatch):
    """`ffsm run` checks the wheels' capacity as `ffsm check` does (THEORY §12c, "The wheels' capacity"): the same
    warning line, on stderr before the run. After a check it reads the check's stored result (the capacity run is not
    made again: here it would fail); with no stored result it makes it itself, and says the same."""
    import importlib

    from typer.testing import CliRunner

    from ffsm.cli import app

    load_module = importlib.import_module("ffsm.scenario.load")
    wheel_capacity = importlib.import_module("ffsm.sim.wheel_capacity")

    text = (ROOT / "scenarios/p2_wheels.toml").read_text().replace("speed_max = 600.0 ", "speed_max = 5.0 ")
    path = tmp_path / "p2_small_wheel.toml"
    path.write_text(text)
    monkeypatch.setenv("FFSM_SIZED_DIR", str(tmp_path / "sized"))
    monkeypatch.setattr(load_module, "_SIZED", {})
    res = CliRunner().invoke(app, ["check", str(path), "-c", "PPASTDO"])
    assert res.exit_code == 0, res.output
    said = [ln.strip() for ln in res.stdout.splitlines() if ln.strip().startswith(("warning: base.wheels",
                                                                                    "note: base.wheels"))]
    assert len(said) == 2 and "wheel 1 would saturate" in said[1] and "torque limit" in said[0], res.output

    def warned(res):
        assert res.exit_code == 0, res.output
        return [ln.strip()[len("ffsm: "):] for ln in res.stderr.splitlines() if "base.wheels" in ln]

    run = ["run", str(path), "-c", "PPASTDO", "--horizon", "0.2", "--no-figures"]

    def refuse(*a, **kw):
        raise AssertionError("the capacity run was made again")

    monkeypatch.setattr(load_module, "_SIZED", {})  # a new process: what the check left on disk only
    with monkeypatch.context() as mp:
        mp.setattr(wheel_capacity, "capacity", refuse)
        after = CliRunner().invoke(app, [*run, "--out", str(tmp_path / "after")])
    assert warned(after) == said, after.stderr
    assert (tmp_path / "after" / "result.nc").exists()
    monkeypatch.setenv("FFSM_SIZED_DIR", str(tmp_path / "fresh"))  # nothing stored: the run checks by itself
    monkeypatch.setattr(load_module, "_SIZED", {})
    alone = CliRunner().invoke(app, [*run, "--out", str(tmp_path / "alone")])
    assert warned(alone) == said, alone.stderr
    kept = list((tmp_path / "fresh").glob("*.json"))
    assert len(kept) == 1  # and keeps it for the next
    # a stored file that is not what is expected is ignored (checked again), never trusted
    kept[0].write_text('{"format": 1, "capacity": {"needs": [{"wheel": 1}], "lines": []}}', encoding="utf-8")
    monkeypatch.setattr(load_module, "_SIZED", {})
    again = CliRunner().invoke(app, [*run, "--out", str(tmp_path / "again")])
    assert warned(again) == said, again.stderr
    roomy = CliRunner().invoke(app, ["run", str(ROOT / "scenarios/p2_wheels.toml"), "-c", "PPASTDO", "--horizon",
                                     "0.2", "--no-figures", "--out", str(tmp_path / "roomy")])
    assert not any("would saturate" in ln for ln in warned(roomy)), roomy.stderr  # a wheel with room: no warning


# ----------------------------------------------------------------------------------- a sweep of wheel sizes

def test_a_sweep_of_the_wheels_inertia_finds_the_size_the_check_advises(tmp_path):
    """[sweep.wheel_inertia] on p2_wheels with its 5 rad/s wheel: each sample's wheels are the declared ones with
    the drawn factor on the inertia (the speed limit as declared), the table's wheel columns are that run's, and the
    samples whose wheel saturates are exactly those below the inertia `ffsm check` advises."""
    from ffsm.scenario.load import load
    from ffsm.sweep import plan_of, run_sweep, sample_case

    text = (ROOT / "scenarios/p2_wheels.toml").read_text().replace("speed_max = 600.0 ", "speed_max = 5.0 ")
    path = tmp_path / "p2_wheel_sizes.toml"
    path.write_text(text + '\n[sweep.wheel_inertia]\ndistribution = "uniform"\nlow = 1.0\nhigh = 12.0\n')
    r = run_sweep(path, tmp_path / "out", 6, controllers=("PPASTDO",), workers=1, figures=False)
    df = r.table.sort_values("wheel_inertia")
    assert {"wheel_speed_peak", "wheel_speed_excess", "wheel_momentum_max"} <= set(df.columns)
    case = load(path)
    plan = plan_of(case)
    row = df.iloc[0]
    ci = sample_case(case, plan, int(row["sample"]))
    assert ci.sim_kwargs["wheels"].inertia[0] == pytest.approx(0.05 * row["wheel_inertia"], rel=1e-15)
    assert ci.sim_kwargs["wheels"].speed_max[0] == 5.0
    ds = ffsm.simulate(ci.plant, ci.controller("PPASTDO"), ci.trajectory, **ci.sim_kwargs)
    assert row["wheel_speed_peak"] == pytest.approx(float(np.abs(ds.wheel_speed.values).max()), rel=1e-12)
    advised = float(re.search(r"inertia ≥ ([\d.]+) kg m²", "\n".join(case.wheel_capacity()[1])).group(1))
    saturated = df["wheel_speed_excess"].to_numpy() >= 0.0
    assert saturated.any() and not saturated.all()
    assert np.array_equal(saturated, 0.05 * df["wheel_inertia"].to_numpy() < advised)


def test_a_wheel_sweep_without_wheels_is_refused_in_one_line(tmp_path):
    from ffsm.errors import ScenarioError

    text = (ROOT / "scenarios/p2_nominal.toml").read_text()
    with pytest.raises(ScenarioError) as exc:
        build(text + '\n[sweep.wheel_inertia]\nlow = 0.5\nhigh = 2.0\n', "p2.toml", base_dir=ROOT / "scenarios")
    msg = str(exc.value)
    assert "sweep.wheel_inertia" in msg and "no [base.wheels]" in msg and "\n" not in msg
    wheels = (ROOT / "scenarios/p2_wheels.toml").read_text()
    with pytest.raises(ScenarioError, match=r"sweep\.wheel_speed_max\.high: value 1000.0: with "
                                            r"base.wheels.speed_max = 600 it makes 6e\+05 rad/s"):
        build(wheels + '\n[sweep.wheel_speed_max]\nlow = 0.5\nhigh = 1000.0\n', "p2.toml", base_dir=ROOT / "scenarios")


def test_the_xarm7_capture_with_its_base_held_by_wheels():
    """scenarios/xarm7_capture_wheels.toml (PP-ASTDO, auto gains sized and verified with the wheels): the funnel is
    kept through the grasp, the whole system's momentum (target included before t_c) does not step across it, the
    wheels hold the momentum the target brought about the base after it, within their speed limit, and the base is
    back at its attitude at the end."""
    from ffsm.scenario.load import load

    case = load(ROOT / "scenarios/xarm7_capture_wheels.toml")
    w = case.sim_kwargs["wheels"]
    assert case.sized("PPASTDO").feasible
    ds = _run(case, "PPASTDO")
    a = ds.attrs
    assert a["status"] == "ok" and a["capture_status"] == "done"
    assert a["capture_momentum_jump"] < 1e-12 * np.abs(ds.momentum.values).max()
    t, tc = ds.time.values, float(a["capture_time"])
    hw = (ds.wheel_speed.values * w.inertia) @ w.axes
    k, k1 = int(np.searchsorted(t, tc)), int(np.searchsorted(t, tc + 0.1))
    # the impact itself barely moves them (a wheel keeps its absolute spin); within 0.1 s they take the jolt up
    assert np.linalg.norm(hw[k] - hw[k - 1]) < 0.01 < 0.2 < np.linalg.norm(hw[k1] - hw[k - 1])
    assert np.linalg.norm(hw[-1]) > 0.1 and a["wheel_speed_excess"] < 0.0
    turned = 2.0 * np.arccos(np.clip(np.abs(ds.q.values[:, 3:7] @ ds.q.values[0, 3:7]), 0.0, 1.0))
    assert np.degrees(turned[-1]) < 0.01 and np.degrees(turned).max() < 1.0
    needs, lines = case.wheel_capacity()
    assert all(n.needed < n.available for n in needs) and not [x for x in lines if "would saturate" in x]


def test_thrusters_with_a_capture_keep_the_momentum_less_their_impulse_across_the_grasp():
    """scenarios/xarm7_capture_wheels.toml flown free (THEORY §12a with §12d): the wheels hold the attitude, the
    thrusters the base's position, and their torque unloads the wheels from a speed the grasp's jolt passes. The
    impact is an impulse inside no thrust (the thrust is finite): the logged impulse goes on across t_c, and the whole
    system's momentum (target included before t_c) less that impulse is constant over the run, across the grasp too,
    to the integrator's error, while the thrusters deliver tens of N s."""
    from ffsm.scenario.load import load

    case = load(ROOT / "scenarios/xarm7_capture_wheels.toml")
    held = case.sim_kwargs["base_control"]
    # the system's mass after the grasp, about 118 kg: k_P = M ω_n², k_D = 2ζ M ω_n at ω_n = 2 rad/s, ζ = 0.7
    fly = ffsm.BaseControl("free-flying", kp=held.kp, kd=held.kd, kp_position=470.0, kd_position=330.0,
                           unload_at=0.08, unload_to=0.04, unload_gain=2.0)
    kw = {**case.sim_kwargs, "base_control": fly, "thrusters": ffsm.Thrusters(force_max=40.0, torque_max=2.0),
          "horizon": 8.0}
    # the auto gains sized for the scenario as declared (the test above's), the base flown free
    ds = ffsm.simulate(case.plant, case.controller("PPASTDO"), case.trajectory, **kw)
    a = ds.attrs
    assert a["status"] == "ok" and a["capture_status"] == "done" and a["base_mode"] == "free-flying"
    t, tc = ds.time.values, float(a["capture_time"])
    k = int(np.searchsorted(t, tc))
    h, P, W = ds.momentum.values, ds.impulse.values, ds.thrust.values
    kept = h - P
    drift = np.abs(kept - kept[0]).max()
    step = np.abs(kept[k] - kept[k - 1]).max()
    print(f"\nxArm 7 capture flown free: |h − P_I − (h − P_I)(0)| ≤ {drift:.1e} (across t_c: {step:.1e}) with "
          f"|P_I| up to {np.abs(P).max():.3g}")
    assert np.abs(P[-1, :3]).max() > 1.0 and np.abs(P[k:, 3:] - P[k, 3:]).max() > 0.01  # force and torque fired
    on = np.any(W[:, 3:] != 0.0, axis=1)
    assert on[k:].any()  # the unloading is on after the grasp
    assert np.abs(P[k] - P[k - 1]).max() < 1e-2  # one logged interval's impulse: no jump at the impact
    assert drift <= 1e-9 * max(np.abs(P).max(), np.abs(h).max())
    assert step <= 1e-10 * max(np.abs(P).max(), np.abs(h).max())
    # without the thrusters' impulse the momentum is not constant: the bookkeeping needs it
    assert np.abs(h - h[0]).max() > 1e4 * drift


def test_the_wrench_along_a_run_does_not_difference_across_a_capture():
    """wheel_wrench_along with the capture's time: ω̇_b differenced on either side of the jump, so the rows next to
    it hold no 1/T_s spike; without the cut they do (the impact is an impulse, THEORY §12a)."""
    import xarray as xr

    wheels = ReactionWheels([[0, 0, 1.0]], 0.5)
    t = np.arange(10) * 1e-3
    v = np.zeros((10, 8))
    v[5:, 5] = 0.2  # ω_z jumps between t = 4 and 5 ms
    ds = xr.Dataset({"v": (("time", "v_index"), v), "wheel_speed": (("time", "wheel"), np.zeros((10, 1))),
                     "wheel_torque": (("time", "wheel"), np.zeros((10, 1)))}, coords={"time": t})
    spiked = wheel_wrench_along(ds, wheels, None)
    cut = wheel_wrench_along(ds, wheels, 5e-3)
    assert np.abs(spiked[4:6, 5]).max() == pytest.approx(0.5 * 0.2 / 2e-3)
    assert np.abs(cut).max() < 1e-9


def test_a_free_flying_base_is_checked_with_its_thrusters_and_its_unloading(monkeypatch):
    """scenarios/p2_free_flying.toml (THEORY §12d): the capacity check keeps the wheels' declared speed limits when the
    thrusters unload them (its unloading starts at a fraction of those limits; it stopped the check with an error),
    and every verification run has the thrusters the scenario declares."""
    import importlib

    sim = importlib.import_module("ffsm.sim.simulate")
    case = build((ROOT / "scenarios" / "p2_free_flying.toml").read_text().replace("horizon = 20.0", "horizon = 2.0"),
                 "p2_free_flying.toml", ROOT / "scenarios")
    needs, lines = case.wheel_capacity()
    assert needs and all(w.speed <= w.speed_max for w in needs), (needs, lines)
    seen, real = [], sim.simulate

    def spy(*a, **kw):
        seen.append(kw.get("thrusters"))
        return real(*a, **kw)

    monkeypatch.setattr(sim, "simulate", spy)
    monkeypatch.setenv("FFSM_VERIFY_WORKERS", "1")  # the runs in this process, where the spy sees them
    assert case.sized("PPASTDO", given=True).feasible
    assert seen and all(t is case.sim_kwargs["thrusters"] for t in seen)


def test_the_thrusters_wrench_along_a_run_is_the_generalized_force_on_the_base():
    """thrust_wrench_along: F_b = [f; n + c_0 × f] at each logged row (THEORY §12d), c_0 the base body's CoM."""
    import xarray as xr

    from ffsm.sim.wheel_sizing import thrust_wrench_along

    rng = np.random.default_rng(3)
    W, c0 = rng.normal(size=(5, 6)), np.array([0.1, -0.2, 0.05])
    ds = xr.Dataset({"thrust": (("time", "axis6"), W)})
    F = thrust_wrench_along(ds, c0)
    np.testing.assert_allclose(F[:, :3], W[:, :3], rtol=0, atol=0)
    np.testing.assert_allclose(F[:, 3:], W[:, 3:] + np.cross(c0, W[:, :3]), rtol=1e-14, atol=1e-15)


def test_the_sizings_bound_on_d_holds_the_thrust_the_nominal_run_fired(monkeypatch):
    """THEORY §10c step 2 with thrusters (§12d): D̄ takes r ⊙ |SΠA_b| |F_b|, F_b the thrusters' generalized force
    along the nominal run, as it takes the wheels' wrench; with that share set to zero (the same nominal run) D̄ is
    smaller, and the bounds' note states the thrust's force, torque and share."""
    from ffsm.sim import sizing
    from ffsm.sim.sizing import Problem

    case = build((ROOT / "scenarios" / "p2_free_flying.toml").read_text().replace("horizon = 20.0", "horizon = 4.0"),
                 "p2_free_flying.toml", ROOT / "scenarios")
    kw = case.sim_kwargs
    pb = Problem(case.nominal, case.task, case.funnel, case.trajectory, kw["Ts"], kw["horizon"], kw["theta0"],
                 disturbance=kw["disturbance"],
                 initial={k: kw[k] for k in ("dtheta0", "momentum0", "base_position", "base_quaternion", "wheels",
                                             "base_control", "thrusters") if k in kw})
    with_thrust = sizing._bounds(pb)
    note = [n for n in with_thrust.notes if n.startswith("the base's thrusters")]
    assert len(note) == 1 and "of |D|" in note[0], with_thrust.notes
    fired = float(re.search(r"force along the nominal run up to ([0-9.e+-]+) N", note[0]).group(1))
    assert fired > 0.0
    real = sizing.thrust_wrench_along
    monkeypatch.setattr(sizing, "thrust_wrench_along", lambda ds, com: 0.0 * real(ds, com))
    without = sizing._bounds(pb)
    assert np.all(with_thrust.D_bar >= without.D_bar) and np.any(with_thrust.D_bar > without.D_bar * (1 + 1e-6)), \
        (with_thrust.D_bar, without.D_bar)
