"""The 3-D replay true to the run: the poses the page embeds, the captured target, the satellite and its mount,
``package://`` meshes, and what headless Chromium draws (pixels, not only the DOM).

The run: a Panda mounted on a satellite by the scenario (``[model] base`` and ``mount``,
so the satellite is no link of the URDF), whose visuals are ``package://`` meshes of a
package in a ROS-style workspace, grasping a tumbling target at t_c = 0.6 s. The
references are computed apart from the page: Pinocchio from the logged q, the target's
momentum from finite differences of its poses, the satellite's box and mount from the
scenario's numbers. A drawn object is checked by rendering it alone (``only``) and
comparing its pixels with the silhouette of its geometry projected by the page's camera.
"""

from __future__ import annotations

import io
import json
import re
import subprocess
from pathlib import Path

import numpy as np
import pytest

import test_pages
from ffsm.cli import app
from ffsm.lie import Ad, inv_se3, log_se3
from ffsm.results import read_result
from ffsm.testing import KNOWN_ARM_TOOLS, known_arm_urdf
from test_pages import ARTIFACTS, CHROMIUM, assert_clean, shoot, viewed

# the page tests' fixtures: the CLI runner, headless Chromium and a page opened in it
runner, browser, open_page = test_pages.runner, test_pages.browser, test_pages.open_page

PKG = "ffsm_test_arm"
LINKS = [f"panda_link{k}" for k in range(8)] + ["panda_hand"]
BASE = {"mass": 200.0, "inertia": [48.0, 52.0, 45.0], "com": [0.05, 0.0, 0.0]}
MOUNT = {"xyz": [0.0, 0.0, 0.9], "rpy": [0.0, 0.0, 0.4]}
T_C, GRASP = 0.6, [0.0, 0.0, 0.02]
TARGET = {"mass": 2.0, "inertia": [0.012, 0.008, 0.005], "com": [0.0, 0.0, 0.1]}
BACKGROUND = np.array([247, 248, 250])  # the scene's background, 0xf7f8fa

SCENARIO = f"""
seed = 0
[meta]
name = "panda_capture"
[model]
urdf = "arm.urdf"
base = {{ mass = {BASE['mass']}, inertia = {BASE['inertia']}, com = {BASE['com']} }}
mount = {{ xyz = {MOUNT['xyz']}, rpy = {MOUNT['rpy']} }}
tools = {{ tool = "panda_hand_tcp" }}
[initial]
theta = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]
[trajectory]
kind = "circle"
radius = 0.05
omega = 0.6
plane_u = [0.0, 1.0, 0.0]
plane_w = [0.0, 0.0, 1.0]
initial_error = [0.01, -0.01, 0.01]
[task]
components = "position"
frame = "tool"
[funnel]
rho0 = 0.1
rho_inf = 0.005
l = 1.0
delta = 0.3
[capture]
time = {T_C}
mass = {TARGET['mass']}
inertia = {TARGET['inertia']}
com = {TARGET['com']}
grasp = {{ xyz = {GRASP}, rpy = [0.0, 0.0, 0.0] }}
relative_twist = [0.05, -0.04, 0.03, 0.6, -0.9, 1.2]
funnel = {{ rho0 = 0.1, rho_inf = 0.005, l = 1.0, delta = 0.3 }}
after = {{ kind = "hold" }}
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


def _arm_xml() -> str:
    """The Panda without its satellite (the scenario mounts it), each link with a package:// sphere, its root
    link massless."""
    xml = known_arm_urdf()
    xml = re.sub(r'\s*<link name="satellite">.*?</link>', "", xml, count=1, flags=re.S)
    xml = re.sub(r'\s*<joint name="satellite_mount".*?</joint>', "", xml, count=1, flags=re.S)
    # the arm's root link massless (as stock descriptions' are): the base body is the satellite alone
    xml = re.sub(r'(<link name="panda_link0">)\s*<inertial>.*?</inertial>', r"\1", xml, count=1, flags=re.S)
    for link in LINKS:
        tag = f'<link name="{link}">'
        assert tag in xml
        xml = xml.replace(tag, tag + f'<visual><geometry><mesh filename="package://{PKG}/meshes/{link}.stl"/>'
                                     '</geometry></visual>', 1)
    return xml


@pytest.fixture(scope="module")
def mounted(tmp_path_factory) -> Path:
    """The folder: arm.urdf, arm.toml, ws/src/ffsm_test_arm/meshes/*.stl and the run in run/."""
    import trimesh

    from ffsm.scenario import load
    from ffsm.study import simulate_case, write_run

    folder = tmp_path_factory.mktemp("mounted")
    meshes = folder / "ws" / "src" / PKG / "meshes"
    meshes.mkdir(parents=True)
    (meshes.parent / "package.xml").write_text(f"<package><name>{PKG}</name></package>", encoding="utf-8")
    for link in LINKS:
        trimesh.creation.icosphere(subdivisions=2, radius=0.05).export(meshes / f"{link}.stl")
    (folder / "arm.urdf").write_text(_arm_xml(), encoding="utf-8")
    (folder / "arm.toml").write_text(SCENARIO, encoding="utf-8")
    case = load(folder / "arm.toml")
    ds = simulate_case(case, "PPASTDO")
    assert ds.attrs["status"] == "ok" and ds.attrs["capture_status"] == "done"
    write_run(ds, case, folder / "run", figures=False)
    return folder


@pytest.fixture(scope="module")
def pin(mounted):
    """Pinocchio reading the mounted URDF, with the tool frame."""
    pytest.importorskip("pinocchio")
    from ffsm import load_urdf
    from ffsm.model.mount import mount_urdf
    from pinocchio_bridge import PinBridge

    xml = mount_urdf(_arm_xml(), BASE, MOUNT)
    model = load_urdf(mounted / "arm.urdf", tools=KNOWN_ARM_TOOLS, base=BASE, mount=MOUNT)
    return PinBridge(xml, model, tools=KNOWN_ARM_TOOLS)


def _payload(page: Path) -> dict:
    text = page.read_text(encoding="utf-8")
    m = re.search(r'<script type="application/json" id="ffsm-replay-0">(.*?)</script>', text, re.S)
    return json.loads(m.group(1))


def _f32(s: str) -> np.ndarray:
    import base64

    return np.frombuffer(base64.b64decode(s), dtype="<f4").astype(float)


def _pose_matrix(p7) -> np.ndarray:
    """[p, x, y, z, w] → 4×4: the rotation of the unit quaternion w + xi + yj + zk, written out (as three.js's
    Matrix4.compose reads Quaternion(x, y, z, w))."""
    x, y, z, w = p7[3:7] / np.linalg.norm(p7[3:7])
    g = np.eye(4)
    g[:3, :3] = [[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                 [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                 [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]]
    g[:3, 3] = p7[:3]
    return g


def _rz(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _spatial_inertia(m, c, I) -> np.ndarray:
    """M = [[m 1, −m ĉ], [m ĉ, I_c − m ĉ ĉ]] (THEORY §4), written out."""
    ch = np.array([[0, -c[2], c[1]], [c[2], 0, -c[0]], [-c[1], c[0], 0]])
    return np.block([[m * np.eye(3), -m * ch], [m * ch, np.asarray(I) - m * ch @ ch]])


def _momentum_from_poses(g, t, M) -> np.ndarray:
    """Inertial momentum Ad_{g⁻¹}ᵀ M V at the inner samples, V by central differences of the poses (second order
    on an uneven grid: V ≈ (h₋² log(g_k⁻¹g_{k+1}) − h₊² log(g_k⁻¹g_{k−1})) / (h₊h₋(h₊ + h₋)))."""
    out = []
    for k in range(1, len(g) - 1):
        gi = inv_se3(g[k])
        hp, hm = t[k + 1] - t[k], t[k] - t[k - 1]
        V = (hm**2 * log_se3(gi @ g[k + 1]) - hp**2 * log_se3(gi @ g[k - 1])) / (hp * hm * (hp + hm))
        out.append(Ad(gi).T @ (M @ V))
    return np.array(out)


# ------------------------------------------------------------------------------------ no browser


def test_free_target_keeps_its_momentum():
    """A tumbling asymmetric body: the poses' momentum (finite differences) is the given one all along, and the
    pose at t_c is the given one (THEORY §12a: no force acts on the target before the grasp)."""
    from ffsm.lie import exp_se3
    from ffsm.results.target import free_body_poses

    m, c, I = 3.0, np.array([0.05, -0.02, 0.1]), np.array([[0.04, 0.002, 0.0], [0.002, 0.025, 0.001],
                                                           [0.0, 0.001, 0.012]])
    M = _spatial_inertia(m, c, I)
    g_c = exp_se3(np.array([0.4, -0.2, 1.1, 0.3, -0.5, 0.8]))
    V = np.array([0.05, -0.03, 0.02, 0.9, -1.4, 2.0])  # a fast tumble near the middle axis: Euler's terms matter
    h = Ad(inv_se3(g_c)).T @ (M @ V)
    dt, t_c = 1e-3, 2.0
    times = np.arange(0.0, 2.5 + dt / 2, dt)
    g = free_body_poses(g_c, t_c, times, m, c, I, h)
    assert np.allclose(g[np.argmin(abs(times - t_c))], g_c, atol=1e-12)
    hk = _momentum_from_poses(g, times, M)
    assert np.abs(hk - h).max() < 2e-6 * np.abs(h).max()
    # Euler's equations do turn the body velocity: a rigid rotation at constant ω would not keep the momentum
    ang = [log_se3(inv_se3(g[k]) @ g[k + 1])[3:] for k in (0, len(g) - 2)]
    assert np.linalg.norm(ang[0] - ang[1]) / dt > 0.1


def test_page_poses_are_the_runs_poses(mounted, pin, runner):
    """Issue 27 item 4: the poses the page embeds, decoded as the page reads them (x, y, z, w), are the run's: every
    body against Pinocchio from the logged q, the tool against its logged pose, the target fixed to the tool
    after t_c and with the momentum it brought before."""
    result = mounted / "run" / "result.nc"
    res = runner.invoke(app, ["view", str(result), "--package-path", str(mounted / "ws")])
    assert res.exit_code == 0, res.output
    p = _payload(mounted / "run" / "view.html")
    ds = read_result(result)
    t, q = ds["time"].values, ds["q"].values
    F, B = p["frames"]["count"], p["frames"]["bodies"]
    times = _f32(p["frames"]["t"])
    rows = np.array([int(np.argmin(abs(t - x))) for x in times])
    assert np.abs(t[rows] - times).max() < 1e-6 and F > 40
    body = _f32(p["frames"]["body_pose"]).reshape(F, B, 7)
    names = p["body_names"]
    assert names[0] == "satellite" and len(names) == 8
    worst = 0.0
    for j, r in enumerate(rows):
        for b, name in enumerate(names):
            worst = max(worst, np.abs(_pose_matrix(body[j, b]) - pin.frame_pose(q[r], name)).max())
    assert worst < 2e-6  # float32
    tool = _f32(p["frames"]["tool_pose"]).reshape(F, 7)
    assert max(np.abs(_pose_matrix(tool[j]) - pin.frame_pose(q[r], "tool")).max() for j, r in enumerate(rows)) < 2e-6
    # the target: on the tool from t_c, with the grasp of the scenario
    tgt = _f32(p["target"]["pose"]).reshape(F, 7)
    g_tp = np.eye(4)
    g_tp[:3, 3] = GRASP
    after = times >= T_C - 1e-6
    assert after.sum() > 10 and (~after).sum() > 10
    for j in np.flatnonzero(after):
        assert np.abs(_pose_matrix(tgt[j]) - pin.frame_pose(q[rows[j]], "tool") @ g_tp).max() < 2e-6
    # before t_c: free, its momentum the one recorded (the poses' finite differences; float32, 50 frames/s)
    M = _spatial_inertia(TARGET["mass"], TARGET["com"], np.diag(TARGET["inertia"]))
    before = [_pose_matrix(tgt[j]) for j in np.flatnonzero(~after)]
    hk = _momentum_from_poses(before, times[~after], M)
    h = np.asarray(eval(ds.attrs["capture_target_momentum"]))
    assert np.abs(hk - h).max() < 2e-3 * np.abs(h).max()
    assert p["events"] == [{"t": pytest.approx(T_C), "label": "t_c"}]


def test_package_uris_resolve_as_ros_users_expect(tmp_path, monkeypatch):
    """package://PKG/…: --package-path first, then ROS_PACKAGE_PATH (crawled), AMENT_PREFIX_PATH, CMAKE_PREFIX_PATH,
    an installed Python distribution, the folders above the URDF; other paths relative to the URDF."""
    from ffsm.results.visuals import find_package, locate_mesh

    for var in ("ROS_PACKAGE_PATH", "AMENT_PREFIX_PATH", "CMAKE_PREFIX_PATH"):
        monkeypatch.delenv(var, raising=False)
    urdf_dir = tmp_path / "robot" / "urdf"
    urdf_dir.mkdir(parents=True)

    def make(folder: Path) -> Path:
        (folder / "meshes").mkdir(parents=True)
        (folder / "meshes" / "a.stl").write_text("solid a\nendsolid a\n")
        return folder

    assert find_package("pkg", urdf_dir) is None
    above = make(tmp_path / "pkg")  # beside the robot folder: found from the URDF's folders
    assert find_package("pkg", urdf_dir) == (above, "the folders above the URDF")
    cmake = make(tmp_path / "cmake" / "share" / "pkg")
    monkeypatch.setenv("CMAKE_PREFIX_PATH", str(tmp_path / "cmake"))
    assert find_package("pkg", urdf_dir) == (cmake, "CMAKE_PREFIX_PATH")
    ament = make(tmp_path / "install" / "share" / "pkg")
    monkeypatch.setenv("AMENT_PREFIX_PATH", f"{tmp_path / 'nothing'}:{tmp_path / 'install'}")
    assert find_package("pkg", urdf_dir) == (ament, "AMENT_PREFIX_PATH")
    ros = make(tmp_path / "ws" / "src" / "pkg")
    monkeypatch.setenv("ROS_PACKAGE_PATH", str(tmp_path / "ws"))
    assert find_package("pkg", urdf_dir) == (ros, "ROS_PACKAGE_PATH")
    given = make(tmp_path / "mine" / "pkg")
    assert find_package("pkg", urdf_dir, [tmp_path / "mine"]) == (given, "--package-path")
    assert find_package("pkg", urdf_dir, [given]) == (given, "--package-path")  # the package folder itself
    path, where = locate_mesh("package://pkg/meshes/a.stl", urdf_dir, [tmp_path / "mine"])
    assert path == given / "meshes" / "a.stl" and where == f"package://pkg → {given} (--package-path)"
    assert locate_mesh("package://pkg/meshes/b.stl", urdf_dir)[0] is None
    (urdf_dir / "m.stl").write_text("solid m\nendsolid m\n")
    assert locate_mesh("m.stl", urdf_dir) == (urdf_dir / "m.stl", f"relative to {urdf_dir}")
    assert locate_mesh(f"file://{urdf_dir / 'm.stl'}", tmp_path)[0] == urdf_dir / "m.stl"


def test_the_shipped_xarm_finds_the_installed_example_robot_data(monkeypatch):
    """The shipped xArm 7 URDF names package://example-robot-data/…: an installed example-robot-data is found."""
    from importlib import metadata

    from ffsm import load_urdf
    from ffsm.results.visuals import urdf_shapes

    try:
        dist = metadata.distribution("example-robot-data")
    except metadata.PackageNotFoundError:
        pytest.skip("example-robot-data is not installed")
    for var in ("ROS_PACKAGE_PATH", "AMENT_PREFIX_PATH", "CMAKE_PREFIX_PATH"):
        monkeypatch.delenv(var, raising=False)
    urdf = Path(__file__).parents[1] / "scenarios" / "robots" / "xarm7.urdf"
    model = load_urdf(urdf, tools={"tool": "link7"}, base={"mass": 80.0, "inertia": [8.5] * 3}, mount=MOUNT)
    got = urdf_shapes(model, urdf)
    share = Path(dist.locate_file("cmeel.prefix/share/example-robot-data"))
    assert got.found == {f"package://example-robot-data → {share} (installed Python packages)": 8}
    assert got.missing == {}
    assert got.mesh_summary().startswith("xarm7.urdf: meshes: 8 of 8 files found: 8 in package://example-robot-data")
    assert sum(s.kind == "mesh" for s in got.shapes) >= 8


def test_without_example_robot_data_the_line_says_how_to_get_the_meshes(monkeypatch):
    """A user who installed ffsm alone: the shipped xArm 7's package://example-robot-data meshes are not found, the
    arm is drawn as capsules, and the printed line says how to get them — the extra pyproject.toml declares, which
    does pull example-robot-data."""
    import tomllib

    from ffsm import load_urdf
    from ffsm.results import visuals

    for var in ("ROS_PACKAGE_PATH", "AMENT_PREFIX_PATH", "CMAKE_PREFIX_PATH"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setattr(visuals, "_python_share", lambda pkg: [])  # no installed example-robot-data
    urdf = Path(__file__).parents[1] / "scenarios" / "robots" / "xarm7.urdf"
    model = load_urdf(urdf, tools={"tool": "link7"}, base={"mass": 80.0, "inertia": [8.5] * 3}, mount=MOUNT)
    got = visuals.urdf_shapes(model, urdf)
    assert got.found == {} and got.missing == {"package://example-robot-data": 8}
    line = got.mesh_summary()
    assert line.startswith("xarm7.urdf: meshes: 0 of 8 files found: 8 not found (package://example-robot-data: ")
    assert line.endswith("; pass --package-path DIR, or pip install 'ffsm[view]' installs example-robot-data, "
                         "which ships them)"), line
    assert not any(s.kind == "mesh" for s in got.shapes)
    project = tomllib.loads((Path(__file__).parents[1] / "pyproject.toml").read_text(encoding="utf-8"))["project"]
    assert any(d.startswith("example-robot-data") for d in project["optional-dependencies"]["view"])
    # a package no extra provides gets no such advice
    other = visuals.Shapes(missing={"package://my_arm_description": 3}, urdf="mine.urdf").mesh_summary()
    assert other.endswith("; pass --package-path DIR)") and "pip install" not in other


def test_the_satellite_is_drawn_and_joined_to_the_mount(mounted):
    """With the arm's meshes (one on its base link, merged into the satellite body) and without: the satellite is
    the box of its inertia at its CoM, a pedestal goes from it to the mount point, and without meshes a capsule
    on to the first joint — all from the scenario's numbers."""
    from ffsm import load_urdf
    from ffsm.results.visuals import urdf_shapes

    model = load_urdf(mounted / "arm.urdf", tools=KNOWN_ARM_TOOLS, base=BASE, mount=MOUNT)
    I = np.array(BASE["inertia"])
    sides = np.sqrt(6 * (I.sum() - 2 * I) / BASE["mass"])
    mount = np.array(MOUNT["xyz"])
    joint1 = mount + _rz(MOUNT["rpy"][2]) @ [0.0, 0.0, 0.333]  # panda_joint1's origin in panda_link0

    def ends(s):
        z = s.pose[:3, 2] * s.size[1] / 2
        return {tuple(np.round(s.pose[:3, 3] - z, 9)), tuple(np.round(s.pose[:3, 3] + z, 9))}

    for meshes, want in ((True, [(BASE["com"], mount)]), (False, [(BASE["com"], mount), (mount, joint1)])):
        got = urdf_shapes(model, mounted / "arm.urdf", package_path=[mounted / "ws"], meshes=meshes)
        on_base = [s for s in got.shapes if s.body == 0]
        (box,) = [s for s in on_base if s.kind == "box"]
        assert np.allclose(box.size, sides) and np.allclose(box.pose[:3, 3], BASE["com"])
        caps = [ends(s) for s in on_base if s.kind == "capsule"]
        assert sorted(map(sorted, caps)) == sorted(sorted({tuple(np.round(a, 9)), tuple(np.round(b, 9))})
                                                   for a, b in want)
        assert sum(s.kind == "mesh" for s in on_base) == (1 if meshes else 0)  # panda_link0's sphere


def test_view_says_which_meshes_were_found_where(mounted, runner, monkeypatch):
    result = mounted / "run" / "result.nc"
    for var in ("ROS_PACKAGE_PATH", "AMENT_PREFIX_PATH", "CMAKE_PREFIX_PATH"):
        monkeypatch.delenv(var, raising=False)
    n = len(LINKS)
    res = runner.invoke(app, ["view", str(result), "-o", str(mounted / "none.html")])
    assert res.exit_code == 0, res.output
    assert res.stdout.splitlines()[0] == (f"arm.urdf: meshes: 0 of {n} files found: {n} not found (package://{PKG}: "
                                          "looked in --package-path, ROS_PACKAGE_PATH, AMENT_PREFIX_PATH, "
                                          "CMAKE_PREFIX_PATH, installed Python packages, the folders above the URDF; "
                                          "pass --package-path DIR)")
    assert res.stdout.splitlines()[-1] == str(mounted / "none.html")
    pkg = mounted / "ws" / "src" / PKG
    res = runner.invoke(app, ["view", str(result), "-o", str(mounted / "given.html"), "--package-path",
                              str(mounted / "ws")])
    assert res.stdout.splitlines()[0] == f"arm.urdf: meshes: {n} of {n} files found: {n} in package://{PKG} → {pkg} " \
                                         "(--package-path)"
    monkeypatch.setenv("ROS_PACKAGE_PATH", str(mounted / "ws"))
    res = runner.invoke(app, ["view", str(result), "-o", str(mounted / "ros.html")])
    assert res.stdout.splitlines()[0].endswith(f"{n} in package://{PKG} → {pkg} (ROS_PACKAGE_PATH)")
    res = runner.invoke(app, ["view", str(result), "--package-path", str(mounted / "nowhere")])
    assert res.exit_code == 2 and res.stderr.strip().endswith("not a folder") and len(res.stderr.splitlines()) == 1
    res = runner.invoke(app, ["report", str(mounted / "run"), "--package-path", str(mounted / "ws")])
    assert res.exit_code == 0 and f"{n} in package://{PKG} → {pkg} (--package-path)" in res.stdout


def test_a_run_that_ends_before_its_capture_says_why_no_target_is_drawn(mounted, runner, tmp_path):
    """A capture run cut short (`--horizon` below t_c): no grasp, so no target path to draw; the page says so,
    with the two times, and marks no t_c."""
    out = tmp_path / "short"
    res = runner.invoke(app, ["run", str(mounted / "arm.toml"), "-c", "PPASTDO", "--horizon", "0.3", "--no-figures",
                              "-o", str(out)])
    assert res.exit_code == 0, res.output
    ds = read_result(out / "result.nc")
    assert ds.attrs["capture_status"] == "not reached"
    res = runner.invoke(app, ["view", str(out / "result.nc"), "--package-path", str(mounted / "ws")])
    assert res.exit_code == 0, res.output
    p = _payload(out / "view.html")
    assert p["target"] is None and p["events"] == []
    end = float(ds["time"].values[-1])
    assert end < T_C
    said = f"ended at t = {end:.3g} s, before its capture at t_c = {T_C:.3g} s"
    assert any(said in n for n in p["notes"]), p["notes"]


def test_the_replay_rebuilds_the_plant_from_wherever_it_is_run(mounted, runner, monkeypatch, tmp_path):
    """A run started as `ffsm run arm.toml` records its source as given (relative); the result also records the
    scenario's folder, absolute, so `ffsm view` finds the URDF from any folder and any copy of the result. A
    result without it (older ones) falls back to the result's folders and says why it drew a stick, naming the
    scenario's own folder's failure."""
    from ffsm.results import write_result

    ds = read_result(mounted / "run" / "result.nc")
    assert ds.attrs["scenario_dir"] == str(mounted.resolve())
    ds.attrs["scenario_source"] = "arm.toml"  # as `ffsm run arm.toml` from the scenario's folder records it
    away = tmp_path / "elsewhere"
    away.mkdir()
    write_result(ds, away / "result.nc")
    monkeypatch.chdir(tmp_path)
    res = runner.invoke(app, ["view", str(away / "result.nc"), "--package-path", str(mounted / "ws")])
    assert res.exit_code == 0, res.output
    p = _payload(away / "view.html")
    assert not p["stick"] and p["body_names"][0] == "satellite" and any(s["kind"] == "mesh" for s in p["shapes"])
    del ds.attrs["scenario_dir"]
    write_result(ds, away / "result.nc")
    res = runner.invoke(app, ["view", str(away / "result.nc")])
    assert res.exit_code == 0, res.output
    p = _payload(away / "view.html")
    assert p["stick"] and p["notes"] == [f"the model could not be rebuilt (arm.toml: model.urdf: file "
                                         f"'{Path('arm.urdf')}' does not exist): the base and the tool are drawn, "
                                         "joined by a stick", "the captured target is not drawn: no model to fix it to"]


# ------------------------------------------------------------------------------------ in the browser


def _canvas(tab) -> np.ndarray:
    """The 3-D view's drawing buffer (kept between frames) in a browser tab, pixel for pixel."""
    import base64

    from PIL import Image

    url = tab.evaluate("document.querySelector('.fv-stage canvas').toDataURL('image/png')")
    png = base64.b64decode(url.split(",", 1)[1])
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)


def _drawn(img: np.ndarray) -> np.ndarray:
    return np.abs(img - BACKGROUND).sum(axis=-1) > 40


def _project(cam: dict, pts: np.ndarray) -> np.ndarray:
    V = np.array(cam["view"]).reshape(4, 4).T
    P = np.array(cam["projection"]).reshape(4, 4).T
    h = np.c_[pts, np.ones(len(pts))] @ (P @ V).T
    ndc = h[:, :2] / h[:, 3:4]
    return np.c_[(ndc[:, 0] + 1) / 2 * cam["width"], (1 - ndc[:, 1]) / 2 * cam["height"]]


def _silhouette(cam: dict, pts: np.ndarray, shape) -> np.ndarray:
    """The pixels inside the convex hull of the projected points."""
    from matplotlib.path import Path as MPath
    from scipy.spatial import ConvexHull

    px = _project(cam, pts)
    hull = MPath(px[ConvexHull(px).vertices])
    out = np.zeros(shape, bool)
    (x0, y0), (x1, y1) = np.floor(px.min(axis=0)).astype(int), np.ceil(px.max(axis=0)).astype(int)
    x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, shape[1]), min(y1, shape[0])
    if x1 > x0 and y1 > y0:  # only the pixels of its bounding box are tested
        yy, xx = np.mgrid[y0:y1, x0:x1]
        out[y0:y1, x0:x1] = hull.contains_points(np.c_[xx.ravel() + 0.5, yy.ravel() + 0.5]).reshape(xx.shape)
    return out


def _points(s) -> np.ndarray:
    """Points of a shape's surface in its own frame (corners, rims, sphere caps, vertices)."""
    if s.kind == "box":
        return np.array([[a, b, c] for a in (-1, 1) for b in (-1, 1) for c in (-1, 1)]) * np.asarray(s.size) / 2
    u = np.random.default_rng(0).normal(size=(400, 3))
    u /= np.linalg.norm(u, axis=1)[:, None]
    if s.kind == "capsule":
        r, L = s.size
        return np.concatenate([r * u + [0, 0, L / 2], r * u - [0, 0, L / 2]])
    if s.kind == "cylinder":
        r, L = s.size
        a = np.linspace(0, 2 * np.pi, 64)
        ring = np.c_[r * np.cos(a), r * np.sin(a), np.zeros_like(a)]
        return np.concatenate([ring + [0, 0, L / 2], ring - [0, 0, L / 2]])
    if s.kind == "sphere":
        return s.size[0] * u
    return np.asarray(s.vertices, float)


def _world(g: np.ndarray, s) -> np.ndarray:
    T = g @ s.pose
    return _points(s) @ T[:3, :3].T + T[:3, 3]


def _grown(mask: np.ndarray, px: int = 2) -> np.ndarray:
    """``mask`` grown by ``px`` pixels (the antialiased rim a silhouette's edge pixels may fall on)."""
    from scipy.ndimage import binary_dilation

    return binary_dilation(mask, iterations=px)


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / max((a | b).sum(), 1))


def _page(mounted, runner, name: str, *extra: str) -> Path:
    page = mounted / "run" / name
    res = runner.invoke(app, ["view", str(mounted / "run" / "result.nc"), "-o", str(page), *extra])
    assert res.exit_code == 0, res.output
    return page


def test_the_target_is_drawn_where_the_run_puts_it(mounted, pin, runner, open_page):
    """Before t_c the target box drifts (its poses checked above), after t_c it is the box on the tool at the
    grasp: each time rendered alone, its pixels are the silhouette of its box (from the scenario's inertia)
    projected by the page's camera."""
    page = _page(mounted, runner, "target.html", "--package-path", str(mounted / "ws"))
    opened = open_page(page)
    assert_clean(opened, page)
    p = _payload(page)
    times = _f32(p["frames"]["t"])
    F = p["frames"]["count"]
    tgt = _f32(p["target"]["pose"]).reshape(F, 7)
    ds = read_result(mounted / "run" / "result.nc")
    assert any(n.endswith("(its momentum as recorded, THEORY §12a), then moves with the tool") for n in p["notes"])
    I = np.array(TARGET["inertia"])
    half = 0.5 * np.sqrt(6 * (I.sum() - 2 * I) / TARGET["mass"])
    corners = np.array([[a, b, c] for a in (-1, 1) for b in (-1, 1) for c in (-1, 1)]) * half + TARGET["com"]
    g_tp = np.eye(4)
    g_tp[:3, 3] = GRASP
    view = opened.page
    for k, label in ((5, "before"), (F - 3, "after")):
        view.evaluate(f"ffsmViewers[0].seek({k}); ffsmViewers[0].only('target')")
        img = _canvas(opened.page)
        cam = view.evaluate("ffsmViewers[0].camera()")
        assert img.shape[:2] == (cam["height"], cam["width"])
        if label == "after":  # independent of the page: Pinocchio's tool pose at the logged q, times the grasp
            r = int(np.argmin(abs(ds["time"].values - times[k])))
            g = pin.frame_pose(ds["q"].values[r], "tool") @ g_tp
        else:
            g = _pose_matrix(tgt[k])
        want = _silhouette(cam, corners @ g[:3, :3].T + g[:3, 3], img.shape[:2])
        got = _drawn(img)
        assert want.sum() > 300, label
        assert _iou(got, want) > 0.85, (label, _iou(got, want))
        shoot(opened, f"replay_target_{label}.png")
    # the time bar marks t_c where the slider puts that time
    mark = view.locator(".fv-mark")
    assert mark.inner_text() == "t_c"
    box, bar = mark.bounding_box(), view.locator(".fv-slider").bounding_box()
    frac = (T_C - times[0]) / (times[-1] - times[0])
    assert abs(box["x"] - (bar["x"] + 8 + frac * (bar["width"] - 16))) < 3


def test_the_satellite_and_the_arm_show_with_meshes_and_without(mounted, pin, runner, open_page):
    """At a known frame, the satellite alone fills the silhouette of its box (with the arm's meshes found the
    box is still drawn), the pedestal to the mount point and (without meshes) the capsule on to the first joint
    cover the segments they join; the arm alone lies on its bodies; a link alone, drawn as capsules, has the
    on-screen outline and orientation of its pose from Pinocchio (a wrong quaternion order turns it)."""
    from ffsm import load_urdf
    from ffsm.results.visuals import urdf_shapes

    model = load_urdf(mounted / "arm.urdf", tools=KNOWN_ARM_TOOLS, base=BASE, mount=MOUNT)
    ds = read_result(mounted / "run" / "result.nc")
    I = np.array(BASE["inertia"])
    half = 0.5 * np.sqrt(6 * (I.sum() - 2 * I) / BASE["mass"])
    box = np.array([[a, b, c] for a in (-1, 1) for b in (-1, 1) for c in (-1, 1)]) * half + BASE["com"]
    mount = np.array(MOUNT["xyz"])
    joint1 = mount + _rz(MOUNT["rpy"][2]) @ [0.0, 0.0, 0.333]
    for meshes in (True, False):
        extra = ["--package-path", str(mounted / "ws")] + ([] if meshes else ["--no-meshes"])
        page = _page(mounted, runner, f"arm_{meshes}.html", *extra)
        opened = open_page(page)
        assert_clean(opened, page)
        view = opened.page
        k = 20
        view.evaluate(f"ffsmViewers[0].seek({k})")
        t_k = _f32(_payload(page)["frames"]["t"])[k]
        q = ds["q"].values[int(np.argmin(abs(ds["time"].values - t_k)))]
        cam = view.evaluate("ffsmViewers[0].camera()")
        g0 = pin.frame_pose(q, "satellite")
        view.evaluate("ffsmViewers[0].only('base')")
        got = _drawn(_canvas(opened.page))
        want = _silhouette(cam, box @ g0[:3, :3].T + g0[:3, 3], got.shape)
        assert (got & want).sum() > 0.97 * want.sum(), meshes  # the whole box is drawn
        shoot(opened, f"replay_base_meshes_{meshes}.png")
        shapes = urdf_shapes(model, mounted / "arm.urdf", package_path=[mounted / "ws"], meshes=meshes)
        segs = [("satellite mount", np.array(BASE["com"]), mount)]
        segs += [] if meshes else [("satellite to panda_joint1", mount, joint1)]
        for name, a, b in segs:  # the pedestal, and the link on to the first joint: each alone, where it joins
            (s,) = [s for s in shapes.shapes if s.name == name]
            u = np.random.default_rng(1).normal(size=(400, 3))
            u = s.size[0] * u / np.linalg.norm(u, axis=1)[:, None]
            want = _silhouette(cam, np.concatenate([a + u, b + u]) @ g0[:3, :3].T + g0[:3, 3], got.shape)
            view.evaluate(f"ffsmViewers[0].only('shape:{name}')")
            got = _drawn(_canvas(opened.page))
            assert want.sum() > 100 and _iou(got, want) > 0.8, (name, _iou(got, want))
        view.evaluate("ffsmViewers[0].only('arm')")
        got = _drawn(_canvas(opened.page))
        union = np.zeros_like(got)
        for s in shapes.shapes:
            if s.body > 0:
                union |= _silhouette(cam, _world(pin.frame_pose(q, model.body_names[s.body]), s), got.shape)
        # all it draws lies on its bodies (up to the antialiased rim, 2 px) and covers most of them
        assert got.sum() > 2000 and (got & _grown(union)).sum() > 0.99 * got.sum(), meshes
        assert (got & union).sum() > 0.6 * union.sum(), meshes
        shoot(opened, f"replay_arm_meshes_{meshes}.png")
        if not meshes:  # one link: its capsule and joint cylinder, oriented as Pinocchio has it
            name = "panda_link4"
            b = model.body_names.index(name)
            view.evaluate(f"ffsmViewers[0].only('{name}')")
            got = _drawn(_canvas(opened.page))
            g = pin.frame_pose(q, name)
            want = np.zeros_like(got)
            for s in shapes.shapes:
                if s.body == b:
                    want |= _silhouette(cam, _world(g, s), got.shape)
            assert want.sum() > 500 and _iou(got, want) > 0.8, _iou(got, want)
            # its long axis on screen: the principal direction of its pixels against the projected capsule axis
            (cap,) = [s for s in shapes.shapes if s.body == b and s.kind == "capsule"]
            T = g @ cap.pose
            half_axis = T[:3, 2] * cap.size[1] / 2
            ends = _project(cam, np.array([T[:3, 3] - half_axis, T[:3, 3] + half_axis]))
            d = (ends[1] - ends[0]) / np.linalg.norm(ends[1] - ends[0])
            yy, xx = np.nonzero(got)
            X = np.c_[xx, yy] - [xx.mean(), yy.mean()]
            axis = np.linalg.eigh(X.T @ X)[1][:, -1]
            assert abs(axis @ d) > np.cos(np.radians(6)), np.degrees(np.arccos(min(1, abs(axis @ d))))
            shoot(opened, "replay_link.png")


# ------------------------------------------------------------------------------------ the shipped scenarios

SHIPPED = Path(__file__).parents[1] / "scenarios"


def _shipped(tmp_path_factory, name: str, edits=(), horizon: float | None = None, unlimited: bool = False):
    """(result.nc, case) of a shipped scenario's PP-ASTDO run, shortened by ``edits`` (old, new) of its text, as
    `ffsm run` writes it (its source the shipped file, so the replay rebuilds its plant and finds its URDF).
    ``unlimited``: the actuators without their saturation (a motion shortened this much asks torques beyond the
    arm's effort limits; these tests are of the page, not of the saturation)."""
    from ffsm.scenario import build
    from ffsm.study import simulate_case, write_run

    text = (SHIPPED / name).read_text(encoding="utf-8")
    for old, new in edits:
        assert old in text, old
        text = text.replace(old, new)
    if unlimited:
        assert "[plant.actuators]" not in text
        text += '\n[plant.actuators]\ntau_max = "none"\n'
    case = build(text, str(SHIPPED / name), SHIPPED)
    ds = simulate_case(case, "PPASTDO", horizon=horizon)
    assert ds.attrs["status"] == "ok", ds.attrs["status"]
    out = tmp_path_factory.mktemp(name.removesuffix(".toml")) / "PPASTDO"
    write_run(ds, case, out, figures=False)
    return out / "result.nc", case


@pytest.fixture(scope="module")
def p2(tmp_path_factory):
    return _shipped(tmp_path_factory, "p2_uncertain.toml", horizon=2.0)


@pytest.fixture(scope="module")
def xarm(tmp_path_factory):
    return _shipped(tmp_path_factory, "xarm7_satellite.toml", [("horizon = 8.0", "horizon = 1.0")])


#: the capture at 0.6 s, then a 0.3 s berth that moves the tool (a target left free would part from it)
XARM_CAPTURE = [("time = 6.0 ", "time = 0.6 "), ("duration = 4.0", "duration = 0.3"),
                ("horizon = 12.0", "horizon = 1.0")]


@pytest.fixture(scope="module")
def xarm_capture(tmp_path_factory):
    return _shipped(tmp_path_factory, "xarm7_capture.toml", XARM_CAPTURE, unlimited=True)


def _box_corners(mass: float, inertia, com) -> np.ndarray:
    """The corners of the uniform box of a body's mass and principal moments, about its CoM (side_i² =
    6 (I_j + I_k − I_i)/m), in the body's frame."""
    I = np.linalg.eigvalsh(np.asarray(inertia, float).reshape(3, 3)) if np.ndim(inertia) == 2 else np.asarray(inertia)
    half = 0.5 * np.sqrt(6 * (I.sum() - 2 * I) / mass)
    return np.array([[a, b, c] for a in (-1, 1) for b in (-1, 1) for c in (-1, 1)]) * half + np.asarray(com, float)


def _posed(g: np.ndarray, pts: np.ndarray) -> np.ndarray:
    return pts @ g[:3, :3].T + g[:3, 3]


class Scene:
    """A replay opened in the browser, at frame k: what it draws of a part alone (``only``), the camera, and the
    logged sample of that frame."""

    def __init__(self, opened, page: Path, result: Path, k: int):
        self.opened, self.view = opened, opened.page
        self.ds = read_result(result)
        self.payload = _payload(page)
        self.times = _f32(self.payload["frames"]["t"])
        self.view.evaluate(f"ffsmViewers[0].seek({k})")
        self.k, self.t = k, float(self.times[k])
        self.row = int(np.argmin(abs(self.ds["time"].values - self.t)))
        assert abs(self.ds["time"].values[self.row] - self.t) < 1e-5
        self.q = self.ds["q"].values[self.row]
        self.cam = self.view.evaluate("ffsmViewers[0].camera()")

    def alone(self, what: str) -> np.ndarray:
        self.view.evaluate(f"ffsmViewers[0].only('{what}')")
        return _drawn(_canvas(self.view))

    def shoot(self, name: str) -> None:
        """A screenshot of the whole page with everything drawn."""
        self.view.evaluate("ffsmViewers[0].only(null)")
        shoot(self.opened, name)

    def silhouette(self, pts: np.ndarray) -> np.ndarray:
        return _silhouette(self.cam, pts, (self.cam["height"], self.cam["width"]))

    def pixel(self, p) -> np.ndarray:
        return _project(self.cam, np.atleast_2d(p))[0]


def _assert_base(scene: Scene, model, name: str):
    """The base alone covers the box of its mass and inertia at its logged pose (q[:7]: p, quaternion x, y, z, w)."""
    b = model.bodies[0]
    want = scene.silhouette(_posed(_pose_matrix(scene.q[:7]), _box_corners(b.mass, b.inertia, b.com)))
    got = scene.alone("base")
    assert want.sum() > 2000, name
    assert (got & want).sum() > 0.97 * want.sum(), (name, (got & want).sum() / want.sum())
    return got


def _assert_arm(scene: Scene, model, shapes, name: str):
    """The arm alone: its pixels lie on its shapes posed at the logged q (each shape's silhouette, up to the
    antialiased rim), cover most of them, and reach the logged tool position."""
    from ffsm import frame_pose

    got = scene.alone("arm")
    union = np.zeros_like(got)
    for s in shapes.shapes:
        if s.body > 0:
            union |= scene.silhouette(_world(frame_pose(model, scene.q, model.body_names[s.body]), s))
    assert got.sum() > 3000, name
    assert (got & _grown(union)).sum() > 0.99 * got.sum(), (name, (got & _grown(union)).sum() / got.sum())
    assert (got & union).sum() > 0.6 * union.sum(), (name, (got & union).sum() / union.sum())
    # the logged tool position (the simulator's, not the page's) is on the drawn arm
    x, y = scene.pixel(scene.ds["tool_position"].values[scene.row])
    yy, xx = np.nonzero(got)
    assert np.hypot(xx + 0.5 - x, yy + 0.5 - y).min() < 3, name
    return got


def test_a_p2_run_in_the_browser(p2, runner, open_page):
    """P2 (a built-in model, drawn as capsules): at a known frame the base box and the two links show where the
    logged run has them."""
    from ffsm.results.visuals import Shapes, stick_shapes

    result, case = p2
    page, opened = viewed(runner, result, open_page)
    scene = Scene(opened, page, result, 60)
    _assert_base(scene, case.plant, "P2")
    _assert_arm(scene, case.plant, Shapes(stick_shapes(case.plant)), "P2")
    scene.shoot("replay_p2.png")


def test_the_xarm_in_the_browser_with_its_meshes_and_without(xarm, runner, open_page, monkeypatch):
    """The shipped xArm 7 scenario: its package://example-robot-data meshes found in the installed package, the
    satellite box and its pedestal to the mount point drawn with the meshes and without (--no-meshes)."""
    from ffsm.results.visuals import urdf_shapes

    for var in ("ROS_PACKAGE_PATH", "AMENT_PREFIX_PATH", "CMAKE_PREFIX_PATH"):
        monkeypatch.delenv(var, raising=False)
    result, case = xarm
    urdf = SHIPPED / "robots" / "xarm7.urdf"
    mount = np.array([0.0, 0.0, 0.6])  # the scenario's model.mount
    for meshes in (True, False):
        page = result.parent / f"view_{'meshes' if meshes else 'capsules'}.html"
        res = runner.invoke(app, ["view", str(result), "-o", str(page)] + ([] if meshes else ["--no-meshes"]))
        assert res.exit_code == 0, res.output
        if meshes:
            assert res.stdout.startswith("xarm7.urdf: meshes: 8 of 8 files found: 8 in package://example-robot-data")
        opened = open_page(page)
        assert_clean(opened, page)
        (v,) = opened.viewers()
        shapes = urdf_shapes(case.plant, urdf, meshes=meshes)
        assert (v["meshes"] >= len(shapes.shapes)) and (sum(s.kind == "mesh" for s in shapes.shapes) >= 8) == meshes
        scene = Scene(opened, page, result, 25)
        _assert_base(scene, case.plant, f"xArm meshes={meshes}")
        # the pedestal from the satellite's CoM to the mount point, alone, where the logged base puts it
        (ped,) = [s for s in shapes.shapes if s.name == "satellite mount"]
        u = np.random.default_rng(1).normal(size=(400, 3))
        u = ped.size[0] * u / np.linalg.norm(u, axis=1)[:, None]
        com = case.plant.bodies[0].com
        want = scene.silhouette(_posed(_pose_matrix(scene.q[:7]), np.concatenate([com + u, mount + u])))
        got = scene.alone("shape:satellite mount")
        assert want.sum() > 300 and _iou(got, want) > 0.8, (meshes, _iou(got, want))
        _assert_arm(scene, case.plant, shapes, f"xArm meshes={meshes}")
        scene.shoot(f"replay_xarm7_{'meshes' if meshes else 'capsules'}.png")
    _assert_plot_numbers(opened, result)


def _assert_plot_numbers(opened, result: Path) -> None:
    """The small plot of a 6-component run: every row numbers +ρ∞ and −ρ∞ (docs/pages.md), and each row's label
    ("e_x [m]") sits above its numbers, covering none (a number's text, 10 px, rises about 8 px above its tick's
    y + 3); the header's time span is the time bar's."""
    from ffsm.results.metrics import funnel_rho_inf

    ds = read_result(result)
    comps = [str(c) for c in ds["component"].values]
    assert len(comps) == 6
    ticks = opened.page.evaluate("ffsmViewers[0].plotTicks()")
    labels = {x["component"]: x["baseline"] for x in opened.page.evaluate("ffsmViewers[0].plotLabels()")}
    assert sorted(labels) == sorted(comps)
    for comp, rho in zip(comps, funnel_rho_inf(ds), strict=True):
        row = [t for t in ticks if t["component"] == comp]
        values = [t["value"] for t in row]
        assert any(abs(v - rho) < 1e-9 for v in values) and any(abs(v + rho) < 1e-9 for v in values), (comp, values)
        assert all(t["y"] + 3 - 8 > labels[comp] for t in row), (comp, labels[comp], row)
    clock = opened.page.locator(".fv-clock").inner_text()  # "t = 0.00 s / 1.00 s"
    end = clock.split("/")[-1].strip()
    sub = opened.page.locator(".fv-sub").inner_text()
    assert f" to {end}," in sub, (clock, sub)


def test_the_xarm_capture_in_the_browser(xarm_capture, runner, open_page):
    """The shipped capture scenario (t_c moved to 0.6 s): the target box (from its mass and inertia) drifts
    before t_c and is on the tool at the grasp after, where the logged q puts the tool; t_c on the time bar."""
    from ffsm import frame_pose

    result, case = xarm_capture
    page, opened = viewed(runner, result, open_page)
    p = _payload(page)
    F = p["frames"]["count"]
    tgt = _f32(p["target"]["pose"]).reshape(F, 7)
    times = _f32(p["frames"]["t"])
    t_c = 0.6
    corners = _box_corners(18.0, [0.50, 0.45, 0.40], [0.0, 0.0, 0.20])  # the scenario's capture target
    g_tp = np.eye(4)
    g_tp[:3, 3] = [0.0, 0.0, 0.05]  # its grasp
    # before t_c free: the momentum of its poses (finite differences) is the one the run recorded
    M = _spatial_inertia(18.0, [0.0, 0.0, 0.20], np.diag([0.50, 0.45, 0.40]))
    free = times < t_c - 1e-6
    hk = _momentum_from_poses([_pose_matrix(x) for x in tgt[free]], times[free], M)
    h = np.asarray(eval(read_result(result).attrs["capture_target_momentum"]))
    assert free.sum() > 20 and np.abs(hk - h).max() < 2e-3 * np.abs(h).max()
    parted = []
    for k in (int(np.searchsorted(times, 0.2)), int(np.searchsorted(times, 0.95))):
        scene = Scene(opened, page, result, k)
        on_tool = frame_pose(case.plant, scene.q, "link7") @ g_tp
        g = on_tool if scene.t >= t_c else _pose_matrix(tgt[k])
        want = scene.silhouette(_posed(g, corners))
        got = scene.alone("target")
        assert want.sum() > 2000 and _iou(got, want) > 0.85, (scene.t, _iou(got, want))
        parted.append(np.abs(_pose_matrix(tgt[k])[:3, 3] - on_tool[:3, 3]).max())
        _assert_base(scene, case.plant, f"capture t={scene.t}")
        scene.shoot(f"replay_xarm7_capture_{'after' if scene.t >= t_c else 'before'}.png")
    assert parted[0] > 5e-3 and parted[1] < 1e-5  # before t_c not on the tool; after it, on it
    assert opened.page.locator(".fv-mark").inner_text() == "t_c"


def test_the_first_frame_is_drawn_on_load(mounted, runner, browser, tmp_path):
    """Without any animation frame (requestAnimationFrame never calls back) and without input, the page has drawn
    its first frame by the load event: the canvas then is frame 0 as drawn again on demand. Chromium's own
    headless screenshot (no script of the test's in the page) shows the scene with SwiftShader's WebGL
    (``--use-angle=swiftshader``); with ``--use-gl=swiftshader``, where this Chromium has no WebGL, the page
    says so instead of leaving the 3-D area blank."""
    from PIL import Image

    page = _page(mounted, runner, "load.html", "--package-path", str(mounted / "ws"))
    ctx = browser.new_context(viewport={"width": 1280, "height": 820})
    tab = ctx.new_page()
    tab.add_init_script("window.requestAnimationFrame = function () { return 0; };")
    tab.goto(page.resolve().as_uri(), wait_until="load")
    v = tab.evaluate("ffsmViewers[0].state()")
    assert v["webgl"] and v["renders"] >= 1 and v["frame"] == 0
    first = _canvas(tab)
    tab.evaluate("ffsmViewers[0].render()")  # frame 0 drawn again, now that everything has settled
    again = _canvas(tab)
    ctx.close()
    assert _drawn(first).mean() > 0.05
    assert (np.abs(first - again).sum(axis=-1) > 40).mean() < 1e-3
    # Chromium's own screenshot (each launch with SwiftShader's WebGL takes 10-15 s here: one), and its DOM
    base = ["--headless", "--no-sandbox", "--window-size=1280,820", "--no-first-run", "--disable-gpu-sandbox"]
    shot = tmp_path / "load.png"
    subprocess.run([CHROMIUM, *base, "--use-angle=swiftshader", "--enable-unsafe-swiftshader", f"--screenshot={shot}",
                    page.resolve().as_uri()], capture_output=True, timeout=120, check=False)
    img = np.asarray(Image.open(shot).convert("RGB")).astype(int)
    assert _drawn(img[80:700, 30:850]).mean() > 0.05  # inside the 3-D area (the plot and the bar are outside it)
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    (ARTIFACTS / "replay_on_load.png").write_bytes(shot.read_bytes())
    dom = subprocess.run([CHROMIUM, *base, "--use-gl=swiftshader", "--dump-dom", page.resolve().as_uri()],
                         capture_output=True, timeout=120, check=False, text=True).stdout
    assert re.search(r'class="fv-stage"><canvas', dom) or \
        'class="fv-nogl">This browser has no WebGL: the 3-D view is not drawn' in dom
