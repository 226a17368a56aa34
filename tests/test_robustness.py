"""ffsm robustness (docs/robustness.md, THEORY §14a): the bracket and bisection against a fake monotone
predicate (boundary within the stated resolution, the documented number of evaluations, both end cases in
words), the printed boundary true on P2 under ``ffsm run``, the same draws at every value, the report page,
the four plant factors of issue 24 (their fields, and a schema without their tables refused in one line), a
refused value recorded as the boundary and bad input in one line."""

from __future__ import annotations

import json
import math
import re
import tomllib
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from ffsm.cli import app
from ffsm.pages import report
from ffsm.robustness import (
    BRACKETED,
    DIGITS,
    FACTORS,
    FAILED_AT_BENIGN,
    KEPT_TO_LIMIT,
    REFUSED,
    Point,
    ValueRefused,
    robustness,
    schema_has,
    search,
)
from ffsm.scenario import load
from ffsm.scenario.load import parse, read_text, scenario_text_for

ROOT = Path(__file__).parents[1]
P2 = ROOT / "scenarios" / "p2_uncertain.toml"
P2_SWEEP = ROOT / "scenarios" / "p2_sweep.toml"
H = 2.0  # s: the short horizon of these tests
ROUNDING = 1.0 + 10.0 ** (1 - DIGITS)  # the 4-digit rounding of every evaluated value


def _counted(boundary: float, up: bool):
    calls = []

    def kept(v):
        calls.append(v)
        return v <= boundary if up else v >= boundary
    return kept, calls


# --------------------------------------------------------------------------- the search, on a fake predicate


@pytest.mark.parametrize("boundary", [0.0123, 0.3, 1.7e-4, 7.99])
@pytest.mark.parametrize("steps", [1, 3, 6])
def test_the_bracket_and_bisection_find_an_increasing_factors_boundary(boundary, steps):
    benign = 1e-5
    kept, calls = _counted(boundary, up=True)
    s = search(kept, benign, 100.0, up=True, steps=steps)
    assert s.status == BRACKETED
    assert s.held <= boundary < s.failed
    assert s.failed / s.held <= 2.0 ** (2.0 ** -steps) * ROUNDING
    # one at the benign value, the doublings up to and including the first loss, then K
    doublings = math.ceil(math.log2(boundary / benign) + 1e-12)
    assert s.evaluations == len(calls) == 1 + doublings + steps
    assert s.bracket[1] / s.bracket[0] == pytest.approx(2.0, rel=1e-3)
    assert s.bracket[0] <= s.held < s.failed <= s.bracket[1]


@pytest.mark.parametrize("boundary", [0.37, 12.5, 400.0])
def test_a_decreasing_factors_boundary_is_the_lowest_value_kept(boundary):
    kept, calls = _counted(boundary, up=False)
    s = search(kept, 1e3, 1e-3, up=False, steps=4)
    assert s.status == BRACKETED
    assert s.failed < boundary <= s.held  # held above, failed below: the way a stiffness or bandwidth gets worse
    assert s.held / s.failed <= 2.0 ** (2.0 ** -4) * ROUNDING
    assert s.evaluations == 1 + math.ceil(math.log2(1e3 / boundary)) + 4
    assert all(v <= 1e3 for v in calls)


def test_kept_up_to_the_limit_and_failed_at_the_benign_value_are_answers():
    kept, calls = _counted(1e9, up=True)
    s = search(kept, 1.0, 100.0, up=True, steps=5)
    assert s.status == KEPT_TO_LIMIT and s.held == 100.0 and s.failed is None
    assert calls == [1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0, 100.0]  # the last step cut at the limit
    kept, calls = _counted(0.5, up=True)
    s = search(kept, 1.0, 100.0, up=True, steps=5)
    assert s.status == FAILED_AT_BENIGN and s.held is None and s.failed == 1.0 and calls == [1.0]


@pytest.mark.parametrize("boundary", [0, 1, 5, 37, 100])
def test_a_delay_is_bisected_over_integer_samples(boundary):
    ts = 1e-3
    kept, calls = _counted(boundary * ts + 1e-12, up=True)
    s = search(kept, 0.0, 1000 * ts, up=True, steps=10, quantum=ts)
    assert s.status == BRACKETED
    n_h, n_f = round(s.held / ts), round(s.failed / ts)
    assert (n_h, n_f) == (boundary, boundary + 1)  # adjacent samples: the delay's resolution
    assert all(abs(v / ts - round(v / ts)) < 1e-9 for v in calls)  # only whole samples run
    assert calls[:2] == [0.0, 1e-3]


def _refusing(boundary: float, refused_from: float):
    """Kept up to ``boundary``, lost above it, and refused (as a plant whose substeps exceed their cap) from
    ``refused_from`` on."""
    calls = []

    def kept(v):
        calls.append(v)
        if v >= refused_from:
            raise ValueRefused(f"friction = {v:g} N m: 230 substeps per Ts, more than the cap 200")
        return v <= boundary
    return kept, calls


@pytest.mark.parametrize("refused_from", [0.05, 0.3, 1.0])
def test_a_refused_value_ends_the_search_as_a_refusal_not_a_loss(refused_from):
    """Refused before the funnel is lost: the boundary is the last value kept below the refusal, at the stated
    resolution, status "refused", the reason recorded; the search does not stop."""
    kept, calls = _refusing(boundary=10.0, refused_from=refused_from)
    s = search(kept, 1e-3, 100.0, up=True, steps=4)
    assert s.status == REFUSED
    assert s.held < refused_from <= s.failed
    assert s.failed / s.held <= 2.0 ** (2.0 ** -4) * ROUNDING
    assert s.refused and all(v >= refused_from for v, _ in s.refused) and s.failed in dict(s.refused)
    assert all("more than the cap 200" in why for _, why in s.refused)
    assert s.evaluations == len(calls) == 1 + math.ceil(math.log2(refused_from / 1e-3) - 1e-12) + 4


def test_a_loss_inside_a_refused_bracket_is_a_loss():
    """The bracket's step lands on a refused value, its bisection on a lost one: the boundary is the loss."""
    kept, _ = _refusing(boundary=1.2, refused_from=1.9)
    s = search(kept, 1.0, 100.0, up=True, steps=4)  # 1 kept, 2 refused, then 1.414 lost, ...
    assert s.status == BRACKETED and s.held <= 1.2 < s.failed < 1.9
    assert [v for v, _ in s.refused] == [2.0]


def test_a_refusal_at_the_benign_value_stops_the_search():
    kept, calls = _refusing(boundary=10.0, refused_from=1e-4)
    with pytest.raises(ValueRefused, match="more than the cap"):
        search(kept, 1e-3, 100.0, up=True, steps=4)
    assert calls == [1e-3]


def test_a_study_records_a_refusal_in_its_table_json_and_figure(tmp_path):
    """A fake evaluator that refuses from a value on: the table's cell, its list of reasons, the JSON."""
    def fake(kind, f, value):
        if value >= 0.01:
            raise ValueRefused(f"p2: --factor {f.name} = {value:g} {f.unit}: 230 substeps per Ts, cap 200")
        return Point(kind, f.name, value, 1, 1, 0.1, 0.1, {"ok": 1}, "d", "x")

    lines = []
    st = robustness(P2, tmp_path, controllers=["PPSMC"], factors=["tool_noise"], evaluate=fake, say=lines.append)
    s = st.searches[("PPSMC", "tool_noise")]
    assert s.status == REFUSED and s.held < 0.01 <= s.failed
    md = (tmp_path / "robustness.md").read_text()
    assert f"| PPSMC | kept up to {s.held:.4g} m; {s.failed:.4g} m refused |" in md
    assert f"- PPSMC, `tool_noise` = {s.failed:.4g} m: p2: --factor tool_noise" in md
    assert s.refused[0][1].startswith("p2: --factor tool_noise")  # no reason given: the message's line
    js = json.loads((tmp_path / "robustness.json").read_text())
    (b,) = js["boundaries"]
    assert b["status"] == REFUSED and {r["value"] for r in b["refused"]} == {v for v, _ in s.refused}
    assert any("refused (p2: --factor tool_noise" in line for line in lines)
    assert (tmp_path / "robustness_tool_noise.png").stat().st_size > 0


def test_a_study_says_both_end_cases_in_words(tmp_path):
    """A fake evaluator on P2: one controller kept everywhere, one lost at once; the table and JSON say so."""
    def fake(kind, f, value):
        held = kind == "PPSMC"
        return Point(kind, f.name, value, 1, int(held), 0.1 if held else -0.1, 0.1 if held else -0.1,
                     {"ok" if held else "violation": 1}, "d", "x")

    st = robustness(P2, tmp_path, controllers=["PPSMC", "TaskSMC"], factors=["tool_noise"], evaluate=fake)
    md = (tmp_path / "robustness.md").read_text()
    assert "| PPSMC | kept up to the limit 0.1 m |" in md  # the limit: P2's ρ0
    assert "| TaskSMC | failed at the benign value 1e-05 m |" in md
    js = json.loads((tmp_path / "robustness.json").read_text())
    b = {x["controller"]: x for x in js["boundaries"]}
    assert b["PPSMC"]["status"] == KEPT_TO_LIMIT and b["TaskSMC"]["status"] == FAILED_AT_BENIGN
    assert b["TaskSMC"]["evaluations"] == 1
    assert b["PPSMC"]["evaluations"] == 1 + math.ceil(math.log2(0.1 / 1e-5))
    assert len(st.points) == len(js["points"]) == b["PPSMC"]["evaluations"] + 1


# --------------------------------------------------------------------------- the printed boundary is true


def _with(f, value, kind, tmp_path) -> Path:
    text = read_text(P2)
    p = tmp_path / f"{kind}_{f.name}_{value}.toml"
    p.write_text(scenario_text_for(text, P2.parent, [kind], lambda d: f.apply(d, value, load(P2))))
    return p


@pytest.fixture(scope="module")
def p2_study(tmp_path_factory):
    out = tmp_path_factory.mktemp("robust")
    res = CliRunner().invoke(app, ["robustness", str(P2), "-c", "PPSMC,GJMComputedTorque", "--factor",
                                   "tool_noise,tau_max", "--horizon", str(H), "--steps", "2", "-j", "1",
                                   "--no-progress", "-o", str(out)])
    assert res.exit_code == 0, res.output
    return out, res.output


def _printed_boundary_holds(printed: str, out: Path, kind: str, factor: str, tmp_path: Path) -> tuple[float, float]:
    """The printed "held–failed" of ``kind`` × ``factor``, each written into P2 and run with ``ffsm run``: the held
    value keeps the funnel (exit 0), the failed one does not (exit 1)."""
    f = FACTORS[factor]
    row = next(line for line in printed.splitlines() if line.startswith(f"| {kind} |"))
    head = next(line for line in printed.splitlines() if line.startswith("| controller |"))
    col = 1 + next(i for i, h in enumerate(head.split("|")[2:]) if h.strip().startswith(factor))
    cell = row.split("|")[col + 1].strip()
    m = re.fullmatch(r"([0-9.e+-]+)–([0-9.e+-]+) ([^(]+?)( \((knife edge|not monotone): .*\))?", cell)
    assert m, f"{kind} {factor}: {cell!r} is not a bracket"
    held, failed, unit = float(m[1]), float(m[2]), m[3]
    assert m[5] != "not monotone", cell  # the boundary of a monotone margin (a knife edge is still one)
    assert unit == f.unit
    assert (held < failed) if f.up else (held > failed)
    for value, code in ((held, 0), (failed, 1)):
        p = _with(f, value, kind, tmp_path)
        res = CliRunner().invoke(app, ["run", str(p), "-c", kind, "--horizon", str(H), "--no-figures",
                                       "-o", str(tmp_path / f"run_{value}")])
        assert res.exit_code == code, f"{kind} {factor} = {value} {unit}: ffsm run exit {res.exit_code}\n{res.output}"
    js = json.loads((out / "robustness.json").read_text())
    pts = {p["value"]: p for p in js["points"] if p["controller"] == kind and p["factor"] == factor}
    assert pts[held]["worst_margin"] > 0 > pts[failed]["worst_margin"]
    assert pts[held]["statuses"] == {"ok": 1} and "ok" not in pts[failed]["statuses"]
    return held, failed


@pytest.mark.parametrize("kind", ["PPSMC", "GJMComputedTorque"])
@pytest.mark.parametrize("factor", ["tool_noise", "tau_max"])
def test_the_printed_boundary_holds_under_ffsm_run(p2_study, kind, factor, tmp_path):
    out, printed = p2_study
    _printed_boundary_holds(printed, out, kind, factor, tmp_path)


def test_the_printed_delay_holds_under_ffsm_run_to_one_sample(tmp_path):
    if not schema_has("plant.latency"):
        pytest.skip("needs [plant.*] from issue 24 part 1")
    out = tmp_path / "delay"
    res = CliRunner().invoke(app, ["robustness", str(P2), "-c", "PPSMC", "--factor", "delay", "--horizon", str(H),
                                   "--steps", "6", "-j", "1", "--no-progress", "-o", str(out)])
    assert res.exit_code == 0, res.output
    held, failed = _printed_boundary_holds(res.output, out, "PPSMC", "delay", tmp_path)
    ts = load(P2).sim_kwargs["Ts"]
    assert round(failed / ts) - round(held / ts) == 1  # adjacent samples: K = 6 closes a bracket of up to 64 samples


def test_the_outputs_and_the_report_page(p2_study):
    out, _ = p2_study
    js = json.loads((out / "robustness.json").read_text())
    assert js["scenario"].endswith("p2_uncertain.toml") and js["seed"] == 0 and js["nominal"] is True
    assert js["ffsm_version"] and len(js["scenario_sha256"]) == 64 and js["steps"] == 2
    assert {(b["controller"], b["factor"]) for b in js["boundaries"]} == \
        {(k, f) for k in ("PPSMC", "GJMComputedTorque") for f in ("tool_noise", "tau_max")}
    for p in js["points"]:
        assert p["kept"] in (0, 1) and p["samples"] == 1 and sum(p["statuses"].values()) == 1
    for name in ("tool_noise", "tau_max"):
        assert (out / f"robustness_{name}.png").stat().st_size > 5000
    page = report(out).read_text()
    assert "Robustness" in page and page.count("<img") >= 2
    for b in js["boundaries"]:
        assert b["text"] in page
    assert "tool_<wbr>noise: largest kept [m]" in page and "tau_<wbr>max: lowest kept [N m]" in page


def test_a_rerun_resumes_from_what_is_stored(tmp_path):
    kw = dict(controllers=["GJMComputedTorque"], factors=["tool_noise"], steps=1, horizon=1.0, workers=1)
    first = robustness(P2, tmp_path, **kw)
    stored = {p: p.stat().st_mtime_ns for p in (tmp_path / "points").rglob("rows/*.parquet")}
    assert len(stored) == len(first.points)  # one run per value (the scenario's own plant)
    again = robustness(P2, tmp_path, **kw)
    assert {p: p.stat().st_mtime_ns for p in (tmp_path / "points").rglob("rows/*.parquet")} == stored  # none rerun
    assert [(p.value, p.kept, p.worst_margin) for p in again.points] == \
        [(p.value, p.kept, p.worst_margin) for p in first.points]


# --------------------------------------------------------------------------- common random numbers


def test_every_value_runs_the_same_draws(tmp_path, capfd):
    st = robustness(P2_SWEEP, tmp_path, controllers=["PPSMC"], factors=["tool_noise"], samples=3, steps=1,
                    horizon=1.0, workers=2, progress=True)
    assert not st.nominal and st.samples == 3 and len(st.points) >= 3
    assert len({p.draws for p in st.points}) == 1
    tables = [pd.read_parquet(tmp_path / p.folder / "sweep" / "sweep.parquet") for p in st.points]
    drawn = [c for c in tables[0].columns if c.startswith(("mass[", "inertia[", "length["))]
    assert drawn, "p2_sweep draws masses, inertias or lengths"
    for t in tables[1:]:
        assert list(t["seed"]) == list(tables[0]["seed"]) and len(t) == 3
        np.testing.assert_array_equal(t[drawn].to_numpy(), tables[0][drawn].to_numpy())
    # the live line: which controller, factor and value, and the draws done
    err = capfd.readouterr().err
    assert re.search(r"PPSMC tool_noise=[0-9.e-]+ m: +[0-9]+%.* [0-3]/3 ", err), err[-800:]


def test_a_dask_cluster_finds_what_the_local_pool_finds(tmp_path):
    distributed = pytest.importorskip("distributed")
    kw = dict(controllers=["GJMComputedTorque"], factors=["tool_noise"], samples=2, steps=1, horizon=1.0)
    local = robustness(P2_SWEEP, tmp_path / "local", workers=1, **kw)
    # one worker process (and its nanny): at most two processes
    with distributed.LocalCluster(n_workers=1, processes=True, threads_per_worker=1, dashboard_address=None) as cl:
        dask = robustness(P2_SWEEP, tmp_path / "dask", scheduler=cl.scheduler_address, **kw)
    a, b = dask.searches[("GJMComputedTorque", "tool_noise")], local.searches[("GJMComputedTorque", "tool_noise")]
    assert (a.status, a.held, a.failed) == (b.status, b.held, b.failed) and a.evaluations == b.evaluations
    assert [(p.value, p.kept, p.worst_margin, p.draws) for p in dask.points] == \
        [(p.value, p.kept, p.worst_margin, p.draws) for p in local.points]


# --------------------------------------------------------------------------- issue 24's plant factors

NEW = {"delay": "plant.latency", "stiffness": "plant.joints", "friction": "plant.friction",
       "bandwidth": "plant.actuators"}


@pytest.mark.parametrize("name", sorted(NEW))
def test_a_plant_factor_sets_its_contract_fields(name):
    f = FACTORS[name]
    if not schema_has(f.table):
        pytest.skip("needs [plant.*] from issue 24 part 1")
    data = tomllib.loads(read_text(P2))
    case = load(P2)
    value = 4e-3 if name == "delay" else f.benign(data, case) * (2.0 if f.up else 0.5)
    f.apply(data, value, case)
    t = data["plant"][NEW[name].split(".")[1]]
    if name == "delay":
        assert t["encoders"] == t["base"] == t["tool"] == value
    elif name == "friction":
        assert t["coulomb"] == value and t["static"] >= t["coulomb"]
    else:
        assert t[name] == value
    import tomli_w

    parse(tomli_w.dumps(data))  # the contract's fields: the schema of part 1 takes them


@pytest.mark.parametrize("name", sorted(NEW))
def test_a_plant_factor_without_its_table_names_the_table_to_add(name, tmp_path, monkeypatch):
    """A scenario schema without the factor's table (an ffsm whose schema lacks it, or an extension's own schema)
    refuses the factor in one line naming the table."""
    import ffsm.robustness

    assert schema_has(NEW[name])  # this ffsm has every plant table
    monkeypatch.setattr(ffsm.robustness, "schema_has", lambda table: table != NEW[name])
    res = CliRunner().invoke(app, ["robustness", str(P2), "--factor", name, "-o", str(tmp_path)])
    assert res.exit_code == 2
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and f"[{NEW[name]}]" in lines[0] and "--factor " + name in lines[0]


def test_per_joint_values_keep_their_shape_and_static_stays_above_coulomb():
    friction = {"coulomb": {"joint1": 0.5, "joint2": 0.25}, "static": {"joint1": 0.8, "joint2": 0.3}}
    data = {"plant": {"joints": {"stiffness": [2e4, 1e4]}, "friction": friction},
            "disturbance": {"joint_torque": {"amplitude": [0.5, 0.25]}}}
    FACTORS["stiffness"].apply(data, 5e3, None)
    assert data["plant"]["joints"]["stiffness"] == [5e3, 2.5e3]
    # the damping follows as √stiffness (the schema's 5 N m s/rad here): each joint's damping ratio kept
    assert data["plant"]["joints"]["damping"] == pytest.approx(5.0 * (5e3 / 2e4) ** 0.5)
    given = {"plant": {"joints": {"stiffness": 1e5, "damping": [4.0, 2.0]}}}
    FACTORS["stiffness"].apply(given, 2.5e4, None)
    assert given["plant"]["joints"] == {"stiffness": 2.5e4, "damping": pytest.approx([2.0, 1.0])}
    FACTORS["friction"].apply(data, 1.0, None)
    fr = data["plant"]["friction"]
    assert fr["coulomb"] == {"joint1": 1.0, "joint2": 0.5}
    assert fr["static"] == pytest.approx({"joint1": 1.6, "joint2": 0.6})
    assert all(fr["static"][j] >= fr["coulomb"][j] for j in fr["coulomb"])
    FACTORS["disturbance"].apply(data, 2.0, None)
    assert data["disturbance"]["joint_torque"]["amplitude"] == [2.0, 1.0]
    FACTORS["delay"].apply(data, 3e-3, None)
    assert {k: data["plant"]["latency"][k] for k in ("encoders", "base", "tool")} == dict.fromkeys(
        ("encoders", "base", "tool"), 3e-3) and "compute" not in data["plant"]["latency"]


def test_the_directions_of_the_registry():
    assert {n for n, f in FACTORS.items() if not f.up} == {"tau_max", "stiffness", "bandwidth"}
    assert {n for n, f in FACTORS.items() if f.integer} == {"delay"}


# --------------------------------------------------------------------------- bad input, one line


@pytest.mark.parametrize("args, words", [
    (["--factor", "wobble"], ["--factor wobble", "unknown factor", "tool_noise", "tau_max", "delay"]),
    (["--steps", "0"], ["--steps 0", "expected an integer ≥ 1"]),
    (["--samples", "0"], ["--samples 0", "expected an integer ≥ 1"]),
    (["-c", "Nope"], ["controllers", "Nope"]),
    (["--horizon", "0"], ["--horizon = 0.0", "p2_uncertain.toml"]),
    (["--seed", "-1"], ["--seed = -1", "expected an integer"]),
])
def test_bad_input_is_one_line(args, words, tmp_path):
    res = CliRunner().invoke(app, ["robustness", str(P2), *args, "-o", str(tmp_path)])
    assert res.exit_code == 2, res.output
    lines = res.output.strip().splitlines()
    assert len(lines) == 1, res.output
    for w in words:
        assert w in lines[0]
    assert not (tmp_path / "points").exists()


def test_a_factor_the_scenario_does_not_declare_names_the_table_to_add(tmp_path):
    nominal = ROOT / "scenarios" / "p2_nominal.toml"
    res = CliRunner().invoke(app, ["robustness", str(nominal), "--factor", "disturbance", "-o", str(tmp_path)])
    assert res.exit_code == 2
    line = res.output.strip()
    assert "\n" not in line and "p2_nominal.toml" in line and "[disturbance] joint_torque" in line


def test_a_friction_the_plant_cannot_integrate_is_the_boundary_and_its_numbers_hold(tmp_path):
    """P2 with a friction smoothing ε so narrow that the substep cap is reached at F_c* = 5e-3 N m (THEORY §12b:
    h λ ≤ FRICTION_STEP, λ = (F_s/ε + F_v) / M*_jj): the study stops there as "refused", with the plant's own
    reason, and keeps what it found; ``ffsm run`` of the held value runs (exit 0), of the refused one is refused
    with the same line (exit 2)."""
    from ffsm.algorithms import generalized_inertia
    from ffsm.sim.features import FRICTION_STEP, SUBSTEP_CAP

    nominal = ROOT / "scenarios" / "p2_nominal.toml"
    case = load(nominal)
    ts = float(case.sim_kwargs["Ts"])
    kw = case.sim_kwargs
    q0 = case.plant.configuration(kw["theta0"], kw["base_position"], kw["base_quaternion"])
    jmin = float(np.min(np.diag(generalized_inertia(case.plant, q0))))
    ratio, c_star = 1.5, 5e-3  # F_s / F_c, and the Coulomb friction at which the cap is reached
    eps = ts * ratio * c_star / (jmin * FRICTION_STEP * SUBSTEP_CAP)
    p = tmp_path / "p2_friction.toml"
    p.write_text(read_text(nominal).replace('[meta]', f'[plant.friction]\ncoulomb = 1e-3\nstatic = {ratio * 1e-3}\n'
                                            f'viscous = 0.0\nsmoothing = {eps!r}\n\n[meta]', 1), encoding="utf-8")
    st = robustness(p, tmp_path / "out", controllers=["PPSMC"], factors=["friction"], horizon=0.3, steps=3)
    s = st.searches[("PPSMC", "friction")]
    assert s.status == REFUSED, (s.status, s.evaluated)
    assert s.held < c_star * (1 + 1e-9) and s.failed >= c_star * (1 - 1e-3)  # the cap's value, at 4 digits
    assert s.failed / s.held <= 2.0 ** (2.0 ** -3) * ROUNDING
    (why,) = [w for v, w in s.refused if v == s.failed]
    assert why.startswith("plant: friction at joint 'joint2': ") and f"more than the {SUBSTEP_CAP} allowed" in why
    assert str(tmp_path) not in why  # the refusal itself, not the files' paths
    page = report(tmp_path / "out").read_text()
    assert f"kept up to {s.held:.4g} N m; {s.failed:.4g} N m refused" in page
    assert f"<code>friction</code> = {s.failed:.4g} N m: " in page and "more than the 200 allowed" in page
    for value, code in ((s.held, 0), (s.failed, 2)):
        folder = tmp_path / "out" / "points" / "PPSMC" / "friction" / f"{value:.4g}"
        res = CliRunner().invoke(app, ["run", str(folder / "scenario.toml"), "-c", "PPSMC", "--horizon", "0.3",
                                       "--no-figures", "-o", str(tmp_path / f"run_{value}")])
        assert res.exit_code == code, res.output
        if code == 2:
            assert " ".join(why.split()) in " ".join(res.output.split())  # the same line, wrapped or not


def test_a_value_whose_every_draw_was_refused_is_a_refusal_and_a_mixed_one_a_loss(tmp_path, monkeypatch):
    """A sweep whose every draw was refused before it started (the status ``refused``, its message) is the
    value's refusal; some draws refused and others kept is not kept: a loss, not a refusal."""
    import types

    import ffsm.robustness as R

    def fake_sweep(spath, out, m, **kw):
        value = float(spath.parent.name)
        if value >= 0.002:
            statuses = ["refused", "refused"]
        elif value >= 0.0015:
            statuses = ["ok", "refused"]
        else:
            statuses = ["ok", "ok"]
        table = pd.DataFrame({"controller": ["PPSMC"] * 2, "sample": [0, 1], "seed": [5, 6], "status": statuses,
                              "message": ["" if s == "ok" else "e(0) = 0.2 m outside rho0 = 0.1 m" for s in statuses],
                              "funnel_margin": [0.1 if s == "ok" else np.nan for s in statuses]})
        return types.SimpleNamespace(table=table, interrupted=False, parameters={})

    monkeypatch.setattr(R, "run_sweep", fake_sweep)
    st = robustness(P2, tmp_path, controllers=["PPSMC"], factors=["tool_noise"], steps=3)
    s = st.searches[("PPSMC", "tool_noise")]
    # the bracket's step (0.00128 → 0.00256) lands on a refused value, its bisection on a mixed one: a loss
    assert s.status == BRACKETED and s.held < 0.0015 <= s.failed < 0.002
    assert [v for v, _ in s.refused] == [0.00256]
    assert all(why == "e(0) = 0.2 m outside rho0 = 0.1 m" for _, why in s.refused)
    monkeypatch.setattr(R, "run_sweep", lambda spath, out, m, **kw: fake_sweep(spath.parent.parent / "0.003" / "x",
                                                                                out, m))
    with pytest.raises(R.ValueRefused, match="outside rho0"):  # refused at the benign value: the study stops
        robustness(P2, tmp_path / "b", controllers=["PPSMC"], factors=["tool_noise"], steps=3)


def test_an_error_that_is_not_the_scenarios_stops_the_study(tmp_path, monkeypatch):
    """Only the scenario's own refusals (scenario, control, model errors) are a value's refusal: an output
    folder or a cluster that fails half-way stops the study with that line, whatever the value."""
    import types

    import ffsm.robustness as R
    from ffsm.errors import FfsmError

    def sweep(spath, out, m, **kw):
        if float(spath.parent.name) > 1e-4:
            raise FfsmError(f"{out}: the disk is full")
        table = pd.DataFrame({"controller": ["PPSMC"], "sample": [0], "seed": [5], "status": ["ok"], "message": [""],
                              "funnel_margin": [0.1]})
        return types.SimpleNamespace(table=table, interrupted=False, parameters={})

    monkeypatch.setattr(R, "run_sweep", sweep)
    with pytest.raises(FfsmError, match="the disk is full") as info:
        robustness(P2, tmp_path, controllers=["PPSMC"], factors=["tool_noise"], steps=2)
    assert not isinstance(info.value, R.ValueRefused)


def test_along_a_plant_feature_the_auto_gains_of_the_benign_value_are_held(tmp_path):
    """Along `bandwidth` every value runs the gains sized and verified at the benign value, written into its
    scenario; along `Ts` the gains stay auto, sized anew at each value (THEORY §14a, "Which gains")."""
    if not schema_has("plant.actuators"):
        pytest.skip("needs [plant.*] from issue 24 part 1")
    text = P2.read_text().replace("horizon = 20.0", f"horizon = {H}")
    text = text[:text.index("[controllers.PPSMC]")] + '[controllers.SuperTwisting]\ngains = "auto"\n\n' + \
        text[text.index("[timing]"):]
    src = tmp_path / "p2_auto.toml"
    src.write_text(text)
    st = robustness(src, tmp_path / "out", controllers=["SuperTwisting"], factors=["bandwidth", "Ts"], steps=1,
                    workers=1)
    benign_text = scenario_text_for(text, P2.parent, ["SuperTwisting"],
                                    lambda d: FACTORS["bandwidth"].apply(d, FACTORS["bandwidth"].benign(d, None),
                                                                         None))
    from ffsm.scenario.load import build

    sized = build(benign_text, str(src), P2.parent).sized("SuperTwisting")
    assert sized.feasible and sized.plant_stress == "bandwidth ×0.8"
    by_factor = {"bandwidth": [], "Ts": []}
    for p in st.points:
        data = tomllib.loads((tmp_path / "out" / p.folder / "scenario.toml").read_text())
        by_factor[p.factor].append(data["controllers"]["SuperTwisting"]["gains"])
    assert len(by_factor["bandwidth"]) >= 3 and len(by_factor["Ts"]) >= 2
    for gains in by_factor["bandwidth"]:
        assert gains == sized.gains
    assert all(g == "auto" for g in by_factor["Ts"])


# --------------------------------------------------------------------------- how sharp a boundary is


def _sharpened(kept, benign, limit, margin, *, up=True, quantum=None, steps=3):
    from ffsm.robustness import sharpen

    s = search(kept, benign, limit, up=up, steps=steps, quantum=quantum)
    return sharpen(s, kept, margin(s.held), 0.2, up=up, quantum=quantum)


def test_a_monotone_boundary_with_room_is_said_plainly_and_its_checks_are_below_it():
    from ffsm.robustness import CHECKS

    kept, calls = _counted(0.9, up=True)
    s = _sharpened(kept, 0.01, 100.0, lambda v: 0.1)
    assert s.shape == "" and s.held_margin == 0.1
    assert len(s.checked) <= CHECKS and all(ok for _, ok in s.checked)
    q = min(s.failed / s.held, 2.0)
    new = [v for v, _ in s.checked]
    expected = []
    v = s.held
    for _ in range(CHECKS):
        v = float(f"{v / q:.4g}")
        expected.append(v)
    assert all(x in expected for x in new) and all(x < s.held for x in new)
    assert s.evaluations == len(calls)  # every check counted


def test_a_margin_that_rides_the_wall_is_a_knife_edge():
    from ffsm.robustness import FACTORS, KNIFE_FRACTION, held_text

    kept, _ = _counted(0.9, up=True)
    s = _sharpened(kept, 0.01, 100.0, lambda v: 0.999 * KNIFE_FRACTION * 0.2)
    assert s.shape == "knife edge"
    assert held_text(FACTORS["friction"], s).endswith(f"(knife edge: worst margin 0.002 at {s.held:.4g})")
    s = _sharpened(kept, 0.01, 100.0, lambda v: 1.001 * KNIFE_FRACTION * 0.2)
    assert s.shape == ""


def test_a_value_lost_below_the_held_one_is_not_monotone():
    from ffsm.robustness import FACTORS, held_text

    hole = {}

    def kept(v):  # kept up to 0.9 except a hole just below the boundary the search finds
        if not hole:
            return v <= 0.9
        return v <= 0.9 and v not in hole

    s0 = search(kept, 0.01, 100.0, up=True, steps=3)
    q, v, seen = min(s0.failed / s0.held, 2.0), s0.held, dict(s0.evaluated)
    while v in seen or v == s0.held:  # the first value checked below the boundary that the search did not run
        v = float(f"{v / q:.4g}")
    below = v
    hole[below] = True
    s = _sharpened(kept, 0.01, 100.0, lambda v: 0.1)
    assert s.shape == "not monotone" and (below, False) in s.checked
    assert f"(not monotone: {below:.4g} N m, better, was lost)" in held_text(FACTORS["friction"], s)


def test_a_delays_checks_are_the_samples_below_and_stop_at_the_benign_value():
    ts = 1e-3
    kept, _ = _counted(5.5e-3, up=True)
    s = _sharpened(kept, 0.0, 1.0, lambda v: 0.1, quantum=ts, steps=6)
    assert round(s.held / ts) == 5
    assert [round(v / ts) for v, _ in s.checked] == [3]  # 4 and 2 were evaluated by the search already
    kept, _ = _counted(1.5e-3, up=True)
    s = _sharpened(kept, 0.0, 1.0, lambda v: 0.1, quantum=ts, steps=6)
    assert round(s.held / ts) == 1 and s.checked == []  # 0 is the benign value, evaluated first
