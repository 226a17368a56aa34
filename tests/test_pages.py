"""``ffsm view`` and ``ffsm report``: the pages, opened in headless Chromium.

The browser is Debian's ``chromium`` driven through Playwright's Python package
(``executable_path``, no browser download); the browser tests skip, saying why,
where either is missing (.ci/run installs chromium). Each page must load with no
console error and no request but the page file itself; a replay must advance when
played, its scene following the logged run. Screenshots go to
``$FFSM_TEST_ARTIFACTS`` (default ``out/test-artifacts`` in the repository).
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from ffsm._status import PROGRESS
from ffsm.cli import app
from ffsm.results import read_result, write_result
from ffsm.results.visuals import urdf_shapes
from ffsm.scenario import build, load
from ffsm.study import run_study, write_run
from ffsm.testing import KNOWN_ARM_TOOLS, known_arm_urdf

ROOT = Path(__file__).parents[1]
SCENARIOS = ROOT / "scenarios"
ARTIFACTS = Path(os.environ.get("FFSM_TEST_ARTIFACTS", ROOT / "out" / "test-artifacts"))
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync"]


@pytest.fixture(scope="module")
def runner() -> CliRunner:
    return CliRunner()


@pytest.fixture(scope="module")
def browser():
    if CHROMIUM is None:
        pytest.skip("no chromium on PATH (Debian: apt-get install chromium)")
    sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed (test extras)")
    with sync_api.sync_playwright() as p:
        # Playwright starts the browser with a fresh temporary profile (user data dir) of its own
        b = p.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
        yield b
        b.close()


class Opened:
    def __init__(self, page, errors, requests):
        self.page, self.errors, self.requests = page, errors, requests

    def viewers(self) -> list[dict]:
        return self.page.evaluate("(window.ffsmViewers || []).map(v => v.state())")


@pytest.fixture
def open_page(browser):
    pages = []

    def go(path: Path, width: int = 1280, height: int = 820) -> Opened:
        page = browser.new_page(viewport={"width": width, "height": height})
        pages.append(page)
        errors, requests = [], []
        page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.on("request", lambda r: requests.append(r.url))
        page.goto(path.resolve().as_uri(), wait_until="load")
        page.wait_for_function("() => (window.ffsmViewers || []).every(v => v.renders > 0 || !v.webgl)")
        return Opened(page, errors, requests)

    yield go
    for p in pages:
        p.close()


def assert_clean(opened: Opened, path: Path) -> None:
    assert opened.errors == [], opened.errors
    assert opened.requests == [path.resolve().as_uri()], opened.requests


def viewed(runner, result: Path, open_page) -> tuple[Path, Opened]:
    """`ffsm view RESULT` as a user runs it, its page opened in the browser: no error, no request but the page."""
    res = runner.invoke(app, ["view", str(result)])
    assert res.exit_code == 0, res.output
    page = result.parent / "view.html"
    opened = open_page(page)
    assert_clean(opened, page)
    return page, opened


def shoot(opened: Opened, name: str, full_page: bool = False) -> Path:
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    target = ARTIFACTS / name
    opened.page.screenshot(path=str(target), full_page=full_page)
    assert target.stat().st_size > 10_000
    return target


# ------------------------------------------------------------------------------------------- runs


def _written_run(tmp_path_factory, scenario: str, folder: str) -> Path:
    """PP-ASTDO on ``scenario`` for 4 s, the run as `ffsm run` writes it: its result.nc."""
    from ffsm.study import simulate_case

    case = load(SCENARIOS / scenario)
    out = tmp_path_factory.mktemp(folder) / "PPASTDO"
    write_run(simulate_case(case, "PPASTDO", horizon=4.0), case, out, figures=False)
    return out / "result.nc"


@pytest.fixture(scope="module")
def p2_run(tmp_path_factory) -> Path:
    """P2 uncertain, PP-ASTDO, 4 s: the run as `ffsm run` writes it."""
    return _written_run(tmp_path_factory, "p2_uncertain.toml", "p2")


def _mesh_files(folder: Path) -> None:
    import trimesh

    (folder / "meshes").mkdir(parents=True)
    trimesh.creation.box(extents=(0.12, 0.12, 0.3)).export(folder / "meshes" / "box.stl")
    trimesh.creation.cylinder(radius=0.06, height=0.3).export(folder / "meshes" / "cyl.obj")
    pkg = folder / "share" / "my_arm_description" / "meshes"
    pkg.mkdir(parents=True)
    trimesh.creation.icosphere(subdivisions=3, radius=0.08).export(pkg / "ball.stl")


def _arm_urdf(folder: Path) -> Path:
    """The Panda on its satellite with visuals: an STL by relative path, an OBJ, a package:// STL, a box, a
    missing mesh; the other links have none."""
    _mesh_files(folder)
    xml = known_arm_urdf()
    vis = {
        "satellite": '<visual><geometry><box size="1.2 1.2 1.2"/></geometry>'
                     '<material name="bus"><color rgba="0.8 0.7 0.3 1"/></material></visual>',
        "panda_link1": '<visual><origin xyz="0 0 -0.15"/><geometry><mesh filename="meshes/box.stl"/></geometry>'
                       '</visual>',
        "panda_link2": '<visual><geometry><mesh filename="meshes/cyl.obj" scale="1 1 0.5"/></geometry></visual>',
        "panda_link3": '<visual><geometry><mesh filename="package://my_arm_description/meshes/ball.stl"/>'
                       '</geometry></visual>',
        "panda_link4": '<visual><geometry><mesh filename="meshes/lost.dae"/></geometry></visual>',
    }
    for link, v in vis.items():
        tag = f'<link name="{link}">'
        assert tag in xml
        xml = xml.replace(tag, tag + v, 1)
    path = folder / "panda_sat.urdf"
    path.write_text(xml, encoding="utf-8")
    return path


ARM_SCENARIO = """
seed = 0
[meta]
name = "panda_circle"
[model]
urdf = "panda_sat.urdf"
tools = { tool = "panda_hand_tcp" }
[initial]
theta = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]
[trajectory]
kind = "circle"
radius = 0.1
omega = 0.6
plane_u = [0.0, 1.0, 0.0]
plane_w = [0.0, 0.0, 1.0]
initial_error = [0.02, -0.02, 0.02]
[task]
components = "position"
frame = "tool"
[funnel]
rho0 = 0.1
rho_inf = 0.005
l = 1.0
delta = 0.3
[controllers.PPASTDO.gains]
lam = 20.0
K = 20.0
alpha0 = 5.0
alpha_min = 0.5
omega = 400.0
gamma = 2.0
mu = 0.02
eps_beta = 1.0
eta_alpha = 50.0
null_damping = 2.0
[timing]
horizon = 1.0
[output]
figures = false
"""


@pytest.fixture(scope="module")
def arm_run(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("arm")
    _arm_urdf(folder)
    (folder / "arm.toml").write_text(ARM_SCENARIO, encoding="utf-8")
    case = load(folder / "arm.toml")
    from ffsm.study import simulate_case

    out = folder / "run"
    write_run(simulate_case(case, "PPASTDO"), case, out, figures=False)
    return out / "result.nc"


def test_urdf_visuals_are_placed_on_their_bodies(tmp_path, monkeypatch):
    monkeypatch.setenv("ROS_PACKAGE_PATH", str(tmp_path / "share"))
    urdf = _arm_urdf(tmp_path)
    from ffsm import load_urdf

    model = load_urdf(urdf, tools=KNOWN_ARM_TOOLS)
    got = urdf_shapes(model, urdf)
    by = {s.name: s for s in got.shapes}
    # the base's box, the STL at its <origin>, the OBJ scaled, the package:// mesh
    assert by["satellite"].kind == "box" and by["satellite"].size == (1.2, 1.2, 1.2)
    assert by["satellite"].color == (0.8, 0.7, 0.3, 1.0)
    b1 = model.body_names.index("panda_link1")
    stl = by["panda_link1"]
    assert stl.kind == "mesh" and stl.body == b1 and np.allclose(stl.pose[:3, 3], [0, 0, -0.15])
    assert np.allclose(np.ptp(stl.vertices, axis=0), [0.12, 0.12, 0.3], atol=1e-6)
    obj = by["panda_link2"]
    assert np.allclose(np.ptp(obj.vertices, axis=0)[2], 0.15, atol=1e-6)  # scale z 0.5
    assert by["panda_link3"].kind == "mesh"
    # panda_link0 is merged into the satellite body by its fixed joint: its frame would carry its visuals;
    # links without a visual, and the one whose mesh is missing, get capsules and a joint cylinder
    b4 = model.body_names.index("panda_link4")
    assert {s.kind for s in got.shapes if s.body == b4} == {"capsule", "cylinder"}
    assert any("lost.dae not found" in n for n in got.notes)
    assert any("drawn as capsules" in n for n in got.notes)
    assert got.source == "urdf"


def test_view_replays_the_run(runner, p2_run, open_page):
    res = runner.invoke(app, ["view", str(p2_run)])
    assert res.exit_code == 0, res.output
    page = p2_run.parent / "view.html"
    assert res.stdout.strip() == str(page)
    opened = open_page(page)
    assert_clean(opened, page)
    (v,) = opened.viewers()
    assert v["webgl"] and v["frame"] == 0 and not v["playing"] and v["meshes"] >= 5  # base box, 2 links, 2 joints
    ds = read_result(p2_run)
    assert np.allclose(v["scene_tool"], ds["tool_position"].values[0], atol=1e-6)
    opened.page.evaluate("window.ffsmViewers[0].play()")
    opened.page.wait_for_function("() => window.ffsmViewers[0].frame > 20")
    opened.page.evaluate("window.ffsmViewers[0].pause()")
    v = opened.viewers()[0]
    # the scene shows the logged tool position of the frame's time (float32 in the page)
    k = int(np.argmin(abs(ds["time"].values - v["time"])))
    assert abs(ds["time"].values[k] - v["time"]) < 1e-5
    assert np.allclose(v["scene_tool"], ds["tool_position"].values[k], atol=1e-5)
    assert not np.allclose(v["scene_tool"], ds["tool_position"].values[0], atol=1e-3)
    assert v["renders"] > 1
    # the slider seeks
    opened.page.evaluate("window.ffsmViewers[0].seek(150)")
    assert opened.viewers()[0]["frame"] == 150
    n = opened.page.evaluate("ffsmViewers[0].nFrames")
    assert opened.page.locator(".fv-frame").inner_text() == f"frame 151/{n}"
    # the small plot's y axis carries numbers: 0 and ±ρ∞ at least on each component's row, higher values
    # higher up, as the drawn funnel bounds say
    ticks = opened.page.evaluate("ffsmViewers[0].plotTicks()")
    from ffsm.results.metrics import funnel_rho_inf

    rho_inf = float(np.min(funnel_rho_inf(ds)))
    assert rho_inf == pytest.approx(0.005)  # the scenario's
    for comp in ("x", "y"):
        row = sorted((t for t in ticks if t["component"] == comp), key=lambda t: t["value"])
        values = [t["value"] for t in row]
        assert 0 in values and any(abs(v - rho_inf) < 1e-9 for v in values), (comp, values)
        ys = [t["y"] for t in row]
        assert ys == sorted(ys, reverse=True), row  # canvas y grows downwards
        assert all(t["text"] and t["text"][-1].isdigit() for t in row), row
    shoot(opened, "view_p2.png")


@pytest.fixture(scope="module")
def wheel_run(tmp_path_factory) -> Path:
    """P2 with its base attitude held by one reaction wheel (scenarios/p2_wheels.toml), PP-ASTDO, 4 s."""
    return _written_run(tmp_path_factory, "p2_wheels.toml", "p2_wheels")


def test_the_wheels_momentum_is_what_the_total_holds_beyond_the_locked_model(wheel_run):
    """h_w (THEORY §12c), from the logged wheel speeds, is the logged total momentum less the declared (rotors
    locked) model's at the logged q, ν: an independent check of the arrow the replay draws, sample by sample."""
    import base64

    import ffsm
    from ffsm.results.view import replay_payload, wheel_momentum

    ds = read_result(wheel_run)
    case = load(SCENARIOS / "p2_wheels.toml")
    h = wheel_momentum(ds)
    rows = np.arange(0, ds.time.size, 37)
    locked = np.array([ffsm.momentum(case.plant, ds.q.values[i], ds.v.values[i]) for i in rows])
    np.testing.assert_allclose(h[rows], ds.momentum.values[rows, 3:] - locked[:, 3:], atol=1e-8)
    assert np.max(np.abs(h[:, 2])) > 0.1  # the wheel took the arm's reaction about z
    pay = replay_payload(ds, case.plant)
    (arrow,) = pay["arrows"]
    drawn = np.frombuffer(base64.b64decode(arrow["vectors"]), dtype="<f4").astype(float).reshape(-1, 3)
    peak = float(np.max(np.linalg.norm(h, axis=1)))
    assert arrow["peak"] == pytest.approx(peak)
    from ffsm.results.view import display_rows

    shown = display_rows(ds.time.values)
    np.testing.assert_allclose(drawn, h[shown] * pay["base_axes"] / peak, rtol=1e-5, atol=1e-6)
    assert any("wheels' angular momentum" in n for n in pay["notes"])
    assert replay_payload(read_result(wheel_run).drop_vars("wheel_speed"), case.plant)["arrows"] == []


def test_view_draws_the_wheels_momentum_from_the_base(runner, wheel_run, open_page):
    page, opened = viewed(runner, wheel_run, open_page)
    ds = read_result(wheel_run)
    from ffsm.results.view import display_rows, wheel_momentum

    h, shown = wheel_momentum(ds), display_rows(ds.time.values)
    k = int(np.argmax(np.linalg.norm(h[shown], axis=1)))  # the frame of the longest arrow
    opened.page.evaluate(f"window.ffsmViewers[0].seek({k})")
    (v,) = opened.viewers()
    (a,) = v["arrows"]
    assert a["name"] == "wheel momentum" and a["visible"]
    np.testing.assert_allclose(a["origin"], v["scene_base"], atol=1e-6)  # drawn from the base
    hk = h[shown[k]]
    cos = np.dot(a["vector"], hk) / (np.linalg.norm(a["vector"]) * np.linalg.norm(hk))
    assert cos > 1 - 1e-5  # along the wheels' momentum of that frame
    np.testing.assert_allclose(a["drawn_direction"], hk / np.linalg.norm(hk), atol=1e-5)  # as the scene draws it
    assert a["drawn_length"] == pytest.approx(np.linalg.norm(a["vector"]), rel=1e-5)
    shoot(opened, "view_p2_wheels.png")


#: P2 free flying (scenarios/p2_free_flying.toml) with its base turned 0.96 rad about z at the start, so that the base
#: and inertial frames differ, a wheel of 50 rad/s that the thrusters' torque unloads, every sample logged
THRUST_EDITS = {"momentum = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]\n":
                "momentum = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]\nbase_quaternion = [0.0, 0.0, 0.479425538604203, "
                "0.8775825618903728]\n",
                "speed_max = 600.0 ": "speed_max = 50.0 ", "log_every = 10": "log_every = 1"}


@pytest.fixture(scope="module")
def thrust_run(tmp_path_factory) -> Path:
    """P2 free flying, turned, its wheel unloaded by the thrusters (:data:`THRUST_EDITS`), PP-ASTDO, 4 s."""
    text = (SCENARIOS / "p2_free_flying.toml").read_text(encoding="utf-8")
    for old, new in THRUST_EDITS.items():
        assert old in text, old
        text = text.replace(old, new, 1)
    scenario = tmp_path_factory.mktemp("thrust_scenario") / "p2_free_flying_turned.toml"
    scenario.write_text(text, encoding="utf-8")
    return _written_run(tmp_path_factory, scenario, "p2_thrust")


def _vectors(arrow: dict) -> np.ndarray:
    import base64

    return np.frombuffer(base64.b64decode(arrow["vectors"]), dtype="<f4").astype(float).reshape(-1, 3)


def test_the_thrust_in_the_inertial_frame_is_what_the_run_delivered(thrust_run):
    """The thrusters' force and torque the replay draws (THEORY §12d: W logged in the base frame, turned by the
    logged attitude) are what changes the logged inertial impulse P_I sample by sample: ΔP_I = R f T_s and
    ΔL_I = (p × R f + R n) T_s (the base's CoM at its origin on P2), to the base's turn within a sample."""
    from ffsm.results.view import thrust_inertial

    ds = read_result(thrust_run)
    f, n, rec = thrust_inertial(ds)
    Ts = float(ds.attrs["Ts"])
    assert float(ds.time[1] - ds.time[0]) == pytest.approx(Ts)  # every sample logged
    turn = 2 * np.arccos(np.abs(ds.q.values[:, 6]))
    assert turn.min() > 0.9  # the base frame is 0.96 rad from the inertial one all along
    dP = np.diff(ds.impulse.values, axis=0)
    peak = float(np.max(np.linalg.norm(f, axis=1)))
    assert peak > 5.0 and np.abs(n[:, 2]).max() > 0.5  # the force holds the base, the torque unloads the wheel
    np.testing.assert_allclose(dP[:, :3], f[:-1] * Ts, atol=2e-3 * peak * Ts)
    moment = np.cross(ds.q.values[:-1, :3], f[:-1]) + n[:-1]
    np.testing.assert_allclose(dP[:, 3:], moment * Ts, atol=2e-3 * peak * Ts)
    # the base-frame thrust does not (the base is turned): the rotation is what makes it the delivered impulse
    assert np.abs(dP[:, :3] - ds.thrust.values[:-1, :3] * Ts).max() > 0.3 * peak * Ts
    assert rec["thrust_impulse"] == pytest.approx(ds.attrs["thrust_impulse"]) and rec["force_max"] == [20.0] * 3


def test_the_replay_embeds_the_thrust_scaled_to_its_largest(thrust_run):
    from ffsm.pages import run_model
    from ffsm.results.view import display_rows, replay_payload, thrust_inertial

    ds = read_result(thrust_run)
    pay = replay_payload(ds, run_model(ds, thrust_run).model)
    f, n, rec = thrust_inertial(ds)
    shown = display_rows(ds.time.values)
    by = {a["name"]: a for a in pay["arrows"]}
    assert set(by) == {"wheel momentum", "thrust force", "thrust torque"}
    L = pay["base_axes"]
    for name, v, unit in (("thrust force", f, "N"), ("thrust torque", n, "N m")):
        a = by[name]
        peak = float(np.max(np.linalg.norm(v, axis=1)))  # over the whole run, not only the frames shown
        assert a["peak"] == pytest.approx(peak) and a["unit"] == unit
        assert a["scale"] == pytest.approx(peak / L)  # 1 m of arrow is this many N (N m)
        np.testing.assert_allclose(_vectors(a), v[shown] * L / peak, rtol=1e-5, atol=1e-6)
        assert np.max(np.linalg.norm(_vectors(a), axis=1)) <= L * (1 + 1e-6)
        np.testing.assert_array_equal(a["offset"], [0.0, 0.0, 0.0])  # P2's base: its CoM at its origin
    (note,) = [x for x in pay["notes"] if "thrusters" in x]
    assert f"1 m = {by['thrust force']['scale']:.3g} N;" in note
    assert f"1 m = {by['thrust torque']['scale']:.3g} N m;" in note
    assert f"thrust_impulse {rec['thrust_impulse']:.3g} N s" in note and rec["thrust_impulse"] > 1.0
    assert f"thrust_angular_impulse {rec['thrust_angular_impulse']:.3g} N m s" in note


def test_a_run_without_thrusters_draws_no_thrust_and_idle_ones_say_so(thrust_run, wheel_run, p2_run):
    from ffsm.pages import run_model, run_payload
    from ffsm.results.view import replay_payload

    ds = read_result(thrust_run)
    model = run_model(ds, thrust_run).model
    full = replay_payload(ds, model)
    bare_ds = ds.drop_vars(["thrust", "impulse"])
    for k in ("base_thrusters", "thrust_impulse", "thrust_angular_impulse"):
        del bare_ds.attrs[k]
    bare = replay_payload(bare_ds, model)
    assert [a["name"] for a in bare["arrows"]] == ["wheel momentum"]
    assert not any("thrust" in x for x in bare["notes"])
    # nothing else of the page depends on the thrusters: without their arrows and note it is the bare run's
    assert {**full, "arrows": [a for a in full["arrows"] if not a["name"].startswith("thrust")],
            "notes": [x for x in full["notes"] if "thrusters" not in x]} == bare
    for run, arrows in ((wheel_run, ["wheel momentum"]), (p2_run, [])):  # runs without thrusters, as `ffsm view`
        pay = run_payload(read_result(run), run)
        assert [a["name"] for a in pay["arrows"]] == arrows
        assert not any("thrust" in x for x in pay["notes"])
    # thrusters declared but idle (W = 0 all along, as in the floating modes): no arrow, a note saying so
    idle = ds.copy()
    idle["thrust"] = 0.0 * idle["thrust"]
    idle.attrs.update(thrust_impulse=0.0, thrust_angular_impulse=0.0)
    pay = replay_payload(idle, model)
    assert [a["name"] for a in pay["arrows"]] == ["wheel momentum"]
    assert ("the thrusters never fire (fuel: thrust_impulse 0 N s, thrust_angular_impulse 0 N m s)"
            in pay["notes"])


def test_view_draws_the_thrust_at_the_base_in_the_inertial_frame(runner, thrust_run, open_page, tmp_path):
    import copy

    from scipy.spatial.transform import Rotation

    from ffsm.pages import run_model
    from ffsm.results.view import display_rows, replay_payload, thrust_inertial, write_view

    page, opened = viewed(runner, thrust_run, open_page)
    ds = read_result(thrust_run)
    f, n, _ = thrust_inertial(ds)
    shown = display_rows(ds.time.values)
    pay = opened.page.evaluate("JSON.parse(document.getElementById('ffsm-replay-0').textContent)")
    L = pay["base_axes"]
    legend = opened.page.locator(".fv-legend").inner_text()
    for a in pay["arrows"]:  # each arrow's colour and scale in the legend
        assert f"{a['name']}: 1 m = {a['scale']:.3g} {a['unit']}" in legend
    assert "thrust force: 1 m = " in legend and "thrust torque: 1 m = " in legend
    for name, v in (("thrust torque", n), ("thrust force", f)):  # the force's frame last: the screenshot's
        k = int(np.argmax(np.linalg.norm(v[shown], axis=1)))  # the frame of its longest arrow
        opened.page.evaluate(f"window.ffsmViewers[0].seek({k})")
        (state,) = opened.viewers()
        (a,) = [x for x in state["arrows"] if x["name"] == name]
        assert a["visible"]
        np.testing.assert_allclose(a["origin"], state["scene_base"], atol=1e-6)  # P2: the CoM at the origin
        vk = v[shown[k]] * L / np.max(np.linalg.norm(v, axis=1))
        np.testing.assert_allclose(a["vector"], vk, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(a["drawn_direction"], vk / np.linalg.norm(vk), atol=1e-5)
        assert a["drawn_length"] == pytest.approx(np.linalg.norm(vk), rel=1e-5)
        assert 0.5 * L < a["drawn_length"] <= L * (1 + 1e-6)  # the run's longest (maybe between frames) is L
    shoot(opened, "view_p2_thrust.png")
    notes = opened.page.locator(".fv-notes").inner_text()
    assert "1 m = " in notes and "thrust_impulse" in notes
    # a base whose CoM is off its origin: the thrust is drawn from the CoM, turned with the base
    model = copy.deepcopy(run_model(ds, thrust_run).model)
    com = np.array([0.3, -0.2, 0.1])
    model.bodies[0].com = com
    other = write_view(replay_payload(ds, model), tmp_path / "com.html")
    opened = open_page(other)
    assert_clean(opened, other)
    k = int(np.argmax(np.linalg.norm(f[shown], axis=1)))
    opened.page.evaluate(f"window.ffsmViewers[0].seek({k})")
    (state,) = opened.viewers()
    (a,) = [x for x in state["arrows"] if x["name"] == "thrust force"]
    R = Rotation.from_quat(ds.q.values[shown[k], 3:7])
    np.testing.assert_allclose(a["origin"], np.asarray(state["scene_base"]) + R.apply(com), atol=1e-5)
    (w,) = [x for x in state["arrows"] if x["name"] == "wheel momentum"]
    np.testing.assert_allclose(w["origin"], state["scene_base"], atol=1e-6)  # the wheels' from the base's origin


def test_view_of_a_7_joint_arm_draws_its_meshes(runner, arm_run, open_page):
    res = runner.invoke(app, ["view", str(arm_run), "--out", str(arm_run.parent / "arm.html")])
    assert res.exit_code == 0, res.output
    page = arm_run.parent / "arm.html"
    opened = open_page(page)
    assert_clean(opened, page)
    (v,) = opened.viewers()
    # 4 meshes (box, STL, OBJ, package://), capsule + cylinder on the 5 other moving bodies at least
    assert v["meshes"] >= 4 + 2 * 4
    notes = opened.page.locator(".fv-notes").inner_text()
    assert "lost.dae not found" in notes
    opened.page.evaluate("window.ffsmViewers[0].play()")
    opened.page.wait_for_function("() => window.ffsmViewers[0].frame > 5")
    shoot(opened, "view_arm.png")


def _robot_data_share() -> Path | None:
    """example-robot-data's share/ folder (it ships the Panda's visual meshes), if it is installed."""
    from importlib import metadata

    try:
        share = Path(metadata.distribution("example-robot-data").locate_file("cmeel.prefix/share"))
    except metadata.PackageNotFoundError:
        return None
    return share if (share / "example-robot-data" / "robots" / "panda_description").is_dir() else None


def test_view_with_the_pandas_own_meshes(runner, tmp_path, monkeypatch, open_page):
    """The Panda's Collada visuals (example-robot-data, resolved through ROS_PACKAGE_PATH), thinned for display;
    the screenshot is the README's."""
    share = _robot_data_share()
    if share is None:
        pytest.skip("example-robot-data (the Panda's meshes) is not installed")
    monkeypatch.setenv("ROS_PACKAGE_PATH", str(share))
    xml = known_arm_urdf()
    mesh = "package://example-robot-data/robots/panda_description/meshes/visual/{}.dae"
    links = {f"panda_link{k}": f"link{k}" for k in range(8)} | {"panda_hand": "hand", "panda_leftfinger": "finger"}
    for link, name in links.items():
        tag = f'<link name="{link}">'
        xml = xml.replace(tag, tag + f'<visual><geometry><mesh filename="{mesh.format(name)}"/></geometry></visual>')
    tag = '<link name="satellite">'
    xml = xml.replace(tag, tag + '<visual><geometry><box size="1.2 1.2 1.2"/></geometry><material name="bus">'
                                 '<color rgba="0.85 0.75 0.35 1"/></material></visual>')
    (tmp_path / "panda_sat.urdf").write_text(xml, encoding="utf-8")
    (tmp_path / "arm.toml").write_text(ARM_SCENARIO.replace("horizon = 1.0", "horizon = 6.0"), encoding="utf-8")
    case = load(tmp_path / "arm.toml")
    from ffsm.study import simulate_case

    write_run(simulate_case(case, "PPASTDO"), case, tmp_path / "run", figures=False)
    res = runner.invoke(app, ["view", str(tmp_path / "run" / "result.nc")])
    assert res.exit_code == 0, res.output
    page = tmp_path / "run" / "view.html"
    assert page.stat().st_size < 3e6
    opened = open_page(page)
    assert_clean(opened, page)
    (v,) = opened.viewers()
    assert v["meshes"] >= 40  # the Collada files hold several meshes each
    assert "thinned for display" in opened.page.locator(".fv-notes").inner_text()
    opened.page.evaluate("window.ffsmViewers[0].seek(ffsmViewers[0].nFrames - 1)")
    shoot(opened, "view_panda.png")


def test_view_without_the_model_draws_a_stick_and_says_why(runner, p2_run, tmp_path, open_page):
    ds = read_result(p2_run)
    del ds.attrs["scenario"]
    bare = write_result(ds, tmp_path / "bare.nc")
    res = runner.invoke(app, ["view", str(bare)])
    assert res.exit_code == 0, res.output
    page = tmp_path / "view.html"
    opened = open_page(page)
    assert_clean(opened, page)
    (v,) = opened.viewers()
    assert v["meshes"] == 0 and v["webgl"]
    assert "no scenario" in opened.page.locator(".fv-notes").inner_text()
    # a URDF that cannot be found: the same fallback, naming the file
    ds = read_result(p2_run)
    ds.attrs["scenario"] = ds.attrs["scenario"].replace('builtin = "planar_2dof"', 'urdf = "gone.urdf"')
    moved = write_result(ds, tmp_path / "moved" / "result.nc")
    assert runner.invoke(app, ["view", str(moved)]).exit_code == 0
    opened = open_page(moved.parent / "view.html")
    assert_clean(opened, moved.parent / "view.html")
    assert "gone.urdf" in opened.page.locator(".fv-notes").inner_text()


def test_view_refuses_bad_input_in_one_line(runner, p2_run, tmp_path):
    truncated = tmp_path / "truncated.nc"
    data = p2_run.read_bytes()
    truncated.write_bytes(data[: len(data) // 2])
    other = tmp_path / "other.nc"
    write_result(read_result(p2_run)[["e"]], other)
    for path, words in ((truncated, "not a readable result"), (tmp_path / "none.nc", "does not exist"),
                        (other, "no variable 'q'")):
        res = runner.invoke(app, ["view", str(path)])
        assert res.exit_code == 2, (path, res.output)
        assert len(res.stderr.splitlines()) == 1 and str(path) in res.stderr and words in res.stderr
    assert not (tmp_path / "view.html").exists()


# ----------------------------------------------------------------------------------------- reports


@pytest.fixture(scope="module")
def study(tmp_path_factory) -> Path:
    """Both P2 cases × two controllers, 2 s, with figures (as `ffsm run` with several controllers)."""
    out = tmp_path_factory.mktemp("study")
    cases = [load(SCENARIOS / "p2_nominal.toml"), load(SCENARIOS / "p2_uncertain.toml")]
    run_study(cases, out, controllers=["PPASTDO", "GJMComputedTorque"], horizon=2.0)
    return out


def test_report_of_a_study(runner, study, open_page):
    res = runner.invoke(app, ["report", str(study), "--replay", "p2_uncertain/PPASTDO",
                              "--replay", "p2_nominal/GJMComputedTorque"])
    assert res.exit_code == 0, res.output
    page = study / "report.html"
    text = page.read_text(encoding="utf-8")
    assert 'name = "p2_uncertain"' in text  # the scenario's TOML
    opened = open_page(page)
    assert_clean(opened, page)
    p = opened.page
    assert p.locator("details:has(pre.toml)").count() == 2
    assert not p.locator("pre.toml").first.is_visible()  # collapsed
    rows = p.locator("table.data").first.locator("tbody tr")
    assert rows.count() == 4
    # sorting by funnel margin, then back
    head = p.locator("table.data").first.locator("th", has_text="funnel_margin")
    col = [h.inner_text().rstrip(" ↕↑↓") for h in p.locator("table.data").first.locator("th").all()]
    j = col.index("funnel_margin")

    def margins():
        return [float(c.get_attribute("data-v")) for c in
                p.locator("table.data").first.locator(f"tbody tr td:nth-child({j + 1})").all()]

    head.click()
    assert margins() == sorted(margins())
    head.click()
    assert margins() == sorted(margins(), reverse=True)
    assert p.locator("img").count() >= 2 + 4 * 5  # comparison figures, each run's figures
    # the 13-column summary fits the page at 1280 px, without scrolling sideways
    fit = p.evaluate("(() => { const t = document.querySelector('table.summary'); "
                     "return [t.scrollWidth, t.parentElement.clientWidth, t.tHead.rows[0].cells.length]; })()")
    assert fit[2] == 13 and fit[0] <= fit[1], fit
    # a case link opens its run and brings it into view, at the top of the window
    link = p.locator("table.summary tbody tr").nth(3).locator("a")
    target = link.get_attribute("href").lstrip("#")
    link.click()
    p.wait_for_function(f"() => document.getElementById({target!r}).open")
    p.wait_for_timeout(200)
    top = p.evaluate(f"document.getElementById({target!r}).getBoundingClientRect().top")
    assert -1 <= top < 100, top
    p.evaluate("window.scrollTo(0, 0)")
    # the first replay is open and mounted, the second mounts when opened
    assert len(opened.viewers()) == 1
    p.locator("details[data-replay] summary").nth(1).click()
    p.wait_for_function("() => window.ffsmViewers.length == 2")
    p.evaluate("window.ffsmViewers[0].play()")
    p.wait_for_function("() => window.ffsmViewers[0].frame > 10")
    assert opened.errors == []
    shoot(opened, "report_study.png", full_page=True)


def test_report_of_a_sweep(runner, tmp_path, open_page):
    from ffsm.sweep import run_sweep

    out = tmp_path / "sweep"
    run_sweep(SCENARIOS / "p2_sweep.toml", out, 6, controllers=["PPASTDO", "TaskSMC"], workers=1, horizon=1.0,
              keep_results=True)
    res = runner.invoke(app, ["report", str(out)])
    assert res.exit_code == 0, res.output
    page = out / "report.html"
    opened = open_page(page)
    assert_clean(opened, page)
    p = opened.page
    assert "Wilson" in p.locator("body").inner_text()
    stats = p.locator("table.data").first.locator("tbody tr")
    assert stats.count() == 2
    links = p.locator("h3 + div.scroll a")
    assert links.count() == 12  # every worst sample's run was kept: each links to its replay
    # each worst sample's seed as the integer it is, and the command that reruns the sample: run here, it
    # gives the sweep's own numbers
    import pandas as pd

    df = pd.read_parquet(out / "sweep.parquet")
    first = p.locator("h3 + div.scroll table").first.locator("tbody tr").first
    cells = first.locator("td").all_inner_texts()
    sample, seed, command = int(cells[0]), cells[1], cells[-1]
    row = df[(df["sample"] == sample) & (df["controller"] == "PPASTDO")].iloc[0]
    assert seed == str(int(row["seed"])) and "e+" not in seed
    assert command.startswith(f"ffsm run scenario.toml --sweep-sample {sample} -c PPASTDO --seed ")
    assert "--horizon 1 " in command
    import shlex
    import subprocess
    import sys

    # the ffsm program, run in the sweep's folder as the page says (nothing else there: the sweep's own copy of
    # its scenario), from a copy of that folder moved elsewhere
    moved = tmp_path / "elsewhere" / "sweep"
    shutil.copytree(out, moved)
    ffsm = shutil.which("ffsm", path=os.path.dirname(sys.executable)) or shutil.which("ffsm")
    argv = ([ffsm] if ffsm else [sys.executable, "-m", "ffsm.cli"]) + shlex.split(command)[1:]
    res = subprocess.run([*argv, "--no-figures"], cwd=moved, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    import json

    m = json.loads((moved / f"rerun/s{sample:06d}" / "metrics.json").read_text(encoding="utf-8"))
    assert min(m["per_component"]["funnel_margin"].values()) == pytest.approx(row["funnel_margin"], rel=1e-12)
    assert read_result(moved / f"rerun/s{sample:06d}" / "result.nc").attrs["seed"] == row["seed"]
    for a in links.all():
        assert (out / a.get_attribute("href")).is_file()
    assert len(opened.viewers()) == 1  # the worst kept run of the first controller, open
    assert p.locator("details[data-replay]").count() == 2
    # a sweep run is replayed on its own sample's plant
    from ffsm.pages import read_run, run_model

    kept = out / "runs" / "s000003" / "TaskSMC" / "result.nc"
    ds = read_run(kept)
    assert run_model(ds, kept).model.name == ds.attrs["plant"] == "P2~sample3"
    shoot(opened, "report_sweep.png", full_page=True)


def _refusal(stderr: str) -> list[str]:
    """stderr after the stage lines a pipe gets first (``ffsm: progress …``, ffsm._status): the refusal's one line."""
    lines = stderr.splitlines()
    stages = [i for i, x in enumerate(lines) if x.startswith(PROGRESS)]
    assert stages == list(range(len(stages))), stderr  # every stage line before the refusal
    rest = lines[len(stages):]
    assert len(rest) == 1, stderr
    return rest


def test_report_refuses_what_is_not_a_study(runner, tmp_path, p2_run):
    empty = tmp_path / "empty"
    empty.mkdir()
    for folder, words in ((empty, "not a study, sweep or robustness folder"), (tmp_path / "nope", "not a folder")):
        res = runner.invoke(app, ["report", str(folder)])
        assert res.exit_code == 2, res.output
        (line,) = _refusal(res.stderr)
        assert str(folder) in line and words in line
    # one `ffsm run` folder is a study of one run
    res = runner.invoke(app, ["report", str(p2_run.parent)])
    assert res.exit_code == 0, res.output
    text = (p2_run.parent / "report.html").read_text(encoding="utf-8")
    assert ">p2_uncertain</a>" in text and "3-D replay: p2_uncertain / PPASTDO" in text
    res = runner.invoke(app, ["report", str(p2_run.parent), "--replay", "p2/none"])
    assert res.exit_code == 2 and "--replay 'p2/none'" in "".join(_refusal(res.stderr))


def test_reproduce_writes_its_report(runner, tmp_path, open_page):
    out = tmp_path / "study"
    res = runner.invoke(app, ["reproduce", "--out", str(out), "--horizon", "0.5", "--no-animation",
                              "--no-figures"])
    assert res.exit_code == 0, res.output
    page = out / "report.html"
    assert f"report: {page}" in res.stdout
    opened = open_page(page)
    assert_clean(opened, page)
    assert opened.page.locator("table.data").first.locator("tbody tr").count() == 10
    assert len(opened.viewers()) == 1


def test_the_payload_is_thinned_for_display(p2_run):
    from ffsm.pages import run_payload

    ds = read_result(p2_run)
    p = run_payload(ds, p2_run, max_frames=50)
    assert p["frames"]["count"] == 50 and p["frames"]["bodies"] == 3
    # at most 50 frames a second of run
    assert run_payload(ds, p2_run)["frames"]["count"] == min(ds.sizes["time"], 4 * 50 + 1)
    # the model drawn is the uncertain plant the run logged, not the nominal model
    from ffsm.pages import run_model

    rm = run_model(ds, p2_run)
    assert rm.model.name == ds.attrs["plant"] != build(ds.attrs["scenario"], "x").nominal.name


def test_gif_of_a_spatial_arm_adds_its_x_z_projection(arm_run, p2_run, tmp_path):
    from PIL import Image

    from ffsm.pages import read_run, run_model
    from ffsm.results import animate

    widths = {}
    for name, result in (("arm", arm_run), ("p2", p2_run)):
        ds = read_run(result)
        path = animate(ds, run_model(ds, result).model, tmp_path / f"{name}.gif", max_frames=4)
        with Image.open(path) as im:
            widths[name] = im.size[0]
    # 80 dpi: the planar P2 keeps its 9-inch frame (x-y and the funnels), the 7-joint arm gets a 13-inch one
    assert widths == {"p2": 720, "arm": 1040}
