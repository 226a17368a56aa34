"""Actuator limits from the robot description (THEORY §12b): each joint's ``<limit effort= velocity=>``
read by ``load_urdf``, carried by ``Model`` through its copies, written back by ``to_urdf``, stated by
the builders.

The expected numbers are read from the URDF files themselves with :mod:`xml.etree` (a reading that
shares no code with ffsm's), and for the third arm also compared with Pinocchio's
``model.effortLimit`` / ``velocityLimit``.
"""

from __future__ import annotations

import math
import site
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

import ffsm
from ffsm.errors import ModelError, URDFError
from ffsm.model.payload import Payload, with_payload
from ffsm.model.urdf import load_urdf_string, to_urdf

ROOT = Path(__file__).parents[1]
ROBOTS = ROOT / "src/ffsm/scenarios/robots"
_ERD = [Path(p) / "cmeel.prefix/share/example-robot-data/robots" for p in site.getsitepackages()]
ERD = next((p for p in _ERD if p.is_dir()), None)
PANDA = None if ERD is None else ERD / "panda_description/urdf/panda.urdf"
SAT = {"mass": 300.0, "inertia": [50.0, 50.0, 50.0]}


def _etree_limits(path: Path, names: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """(effort, velocity) of the named joints as the file writes them, 0 or absent read as inf."""
    joints = {j.get("name"): j for j in ET.parse(path).getroot().findall("joint")}  # not <transmission>s
    out = []
    for attr in ("effort", "velocity"):
        vals = []
        for nm in names:
            lim = joints[nm].find("limit")
            x = 0.0 if lim is None or lim.get(attr) is None else float(lim.get(attr))
            vals.append(math.inf if x == 0.0 else x)
        out.append(np.array(vals))
    return out[0], out[1]


def test_ur5_limits_from_its_urdf():
    m = ffsm.load_urdf(ROBOTS / "ur5_robot.urdf")
    eff, vel = _etree_limits(ROBOTS / "ur5_robot.urdf", m.joint_names)
    np.testing.assert_array_equal(m.effort_limits, eff)
    np.testing.assert_array_equal(m.velocity_limits, vel)
    np.testing.assert_array_equal(m.effort_limits, [150, 150, 150, 28, 28, 28])  # the file's own numbers
    np.testing.assert_array_equal(m.velocity_limits, [3.15, 3.15, 3.15, 3.2, 3.2, 3.2])


def test_xarm7_limits_from_its_urdf():
    m = ffsm.load_urdf(ROBOTS / "xarm7.urdf")
    eff, vel = _etree_limits(ROBOTS / "xarm7.urdf", m.joint_names)
    np.testing.assert_array_equal(m.effort_limits, eff)
    np.testing.assert_array_equal(m.velocity_limits, vel)
    np.testing.assert_array_equal(m.effort_limits, [50, 50, 30, 30, 30, 20, 20])
    np.testing.assert_array_equal(m.velocity_limits, [3.14] * 7)


@pytest.mark.skipif(PANDA is None or not PANDA.exists(), reason="example-robot-data is not installed")
@pytest.mark.parametrize("mimic", ["coupled", "independent"])
def test_panda_limits_against_its_file_and_pinocchio(mimic):
    pin = pytest.importorskip("pinocchio")
    m = ffsm.load_urdf(PANDA, mimic=mimic)
    eff, vel = _etree_limits(PANDA, m.joint_names)
    np.testing.assert_array_equal(m.effort_limits, eff)
    np.testing.assert_array_equal(m.velocity_limits, vel)
    pm = pin.buildModelFromUrdf(str(PANDA), pin.JointModelFreeFlyer())  # Pinocchio's reading: every joint
    idx = {pm.names[i]: pm.joints[i].idx_v for i in range(2, pm.njoints)}
    cols = [idx[nm] for nm in m.joint_names]
    np.testing.assert_array_equal(m.effort_limits, pm.effortLimit[cols])
    np.testing.assert_array_equal(m.velocity_limits, pm.velocityLimit[cols])
    assert m.effort_limits[:7].tolist() == [87.0] * 4 + [12.0] * 3
    # the mimic finger is no coordinate when coupled: its limits stay on its body, not in the arrays
    assert ("panda_finger_joint2" in m.joint_names) == (mimic == "independent")


_BOX = '<inertial><mass value="{m}"/><inertia ixx="{i}" ixy="0" ixz="0" iyy="{i}" iyz="0" izz="{i}"/></inertial>'
_TWO = ("""<robot name="two">
  <link name="base">""" + _BOX.format(m=10, i=1) + """</link>
  <link name="a">""" + _BOX.format(m=1, i=0.1) + """</link>
  <link name="b">""" + _BOX.format(m=1, i=0.1) + """</link>
  <link name="c">""" + _BOX.format(m=1, i=0.1) + """</link>
  <joint name="j1" type="continuous"><parent link="base"/><child link="a"/><axis xyz="0 0 1"/>{L1}</joint>
  <joint name="j2" type="revolute"><parent link="a"/><child link="b"/><origin xyz="1 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-1" upper="1" {L2}/></joint>
  <joint name="j3" type="prismatic"><parent link="b"/><child link="c"/><axis xyz="1 0 0"/>{L3}</joint>
</robot>""")


def test_zero_or_absent_is_none_known():
    """URDF writes 0 where a joint has no limit (a continuous joint's): ffsm reads none known (inf)."""
    m = load_urdf_string(_TWO.format(L1='<limit effort="7" velocity="0"/>', L2='effort="0"', L3=""))
    np.testing.assert_array_equal(m.effort_limits, [7.0, math.inf, math.inf])
    np.testing.assert_array_equal(m.velocity_limits, [math.inf, math.inf, math.inf])
    assert m.bodies[2].limits == (-1.0, 1.0)  # the position limits are still read


@pytest.mark.parametrize("attr,text", [("effort", "-5"), ("velocity", "-0.1"), ("effort", "nan"),
                                       ("velocity", "fast")])
def test_bad_limit_refused_in_one_line(attr, text):
    with pytest.raises(URDFError) as exc:
        load_urdf_string(_TWO.format(L1="", L2=f'{attr}="{text}"', L3=""), source="arm.urdf")
    msg = str(exc.value)
    assert "\n" not in msg and msg.startswith("arm.urdf: joint 'j2'") and attr in msg and text in msg


def test_to_urdf_writes_the_limits_back():
    m = load_urdf_string(_TWO.format(L1='<limit effort="7" velocity="2"/>', L2='effort="3" velocity="0"',
                                     L3='<limit effort="40" velocity="0.5"/>'))
    text = to_urdf(m)
    back = load_urdf_string(text)
    np.testing.assert_array_equal(back.effort_limits, [7.0, 3.0, 40.0])
    np.testing.assert_array_equal(back.velocity_limits, [2.0, math.inf, 0.5])
    lims = {j.get("name"): j.find("limit") for j in ET.fromstring(text.split("?>", 1)[1]).iter("joint")}
    assert lims["j2"].get("velocity") == "0"  # none known is written as URDF writes it
    ur5 = ffsm.load_urdf(ROBOTS / "ur5_robot.urdf")
    back = load_urdf_string(to_urdf(ur5))
    np.testing.assert_array_equal(back.effort_limits, ur5.effort_limits)
    np.testing.assert_array_equal(back.velocity_limits, ur5.velocity_limits)


def test_limits_kept_through_copies_perturbations_payloads_and_mounts():
    m = ffsm.load_urdf(ROBOTS / "xarm7.urdf", tools={"tool": "link7"}, base=SAT, mount={"xyz": [0, 0, 0.5]})
    eff, vel = _etree_limits(ROBOTS / "xarm7.urdf", m.joint_names)
    p = m.perturbed(mass=1.2, length=1.05, random={"inertia": 0.1}, seed=3)
    w = with_payload(m, "tool", Payload(2.0))
    for other in (m, m.copy(), p, w, m.balanced()):
        np.testing.assert_array_equal(other.effort_limits, eff)
        np.testing.assert_array_equal(other.velocity_limits, vel)


def test_builders_state_theirs():
    for model in (ffsm.planar_2dof(), ffsm.ets_vii(balance_inertia=True),
                  ffsm.ets_vii(source="trm", balance_inertia=True), ffsm.spart_chaser()):
        assert np.all(np.isinf(model.effort_limits)) and np.all(np.isinf(model.velocity_limits)), model.name
    # its xacro: effort="1000.0" velocity="0.5" on every joint
    onor = ffsm.ets_vii(source="onorbitros", balance_inertia=True)
    np.testing.assert_array_equal(onor.effort_limits, [1000.0] * 6)
    np.testing.assert_array_equal(onor.velocity_limits, [0.5] * 6)


@pytest.mark.parametrize("value", [0.0, -1.0, float("nan"), "x"])
def test_model_refuses_a_bad_limit(value):
    b = ffsm.planar_2dof().bodies
    b[1].effort = value
    with pytest.raises(ModelError, match=r"joint 'joint1' of body 'link1': effort limit .* expected a number > 0"):
        ffsm.Model(b, name="P2")


# ----------------------------------------------------------------------------- ffsm check
def _check(*args):
    from typer.testing import CliRunner

    from ffsm.cli import app

    return CliRunner().invoke(app, ["check", *map(str, args)])


def test_check_prints_a_urdfs_limits():
    r = _check(ROBOTS / "xarm7.urdf")
    assert r.exit_code == 0, r.output
    eff, vel = _etree_limits(ROBOTS / "xarm7.urdf", ffsm.load_urdf(ROBOTS / "xarm7.urdf").joint_names)
    line = next(ln for ln in r.output.splitlines() if "actuator limits" in ln)
    assert line.strip() == (f"actuator limits: effort [{', '.join(f'{x:g}' for x in eff)}] N m, "
                            f"velocity [{', '.join(f'{x:g}' for x in vel)}] rad/s")


def test_check_prints_a_scenarios_limits(tmp_path):
    text = (ROOT / "scenarios/ur5_satellite.toml").read_text()
    text = text.split("[controllers.PPASTDO]")[0] + "[controllers.GJMComputedTorque]\n" + \
        "[timing]" + text.split("[timing]")[1]
    f = tmp_path / "ur5.toml"
    f.write_text(text.replace('urdf = "robots/', f'urdf = "{ROOT}/scenarios/robots/'))
    r = _check(f)
    assert r.exit_code == 0, r.output
    lines = [ln.strip() for ln in r.output.splitlines() if "actuator limits" in ln]
    assert lines == ["actuator limits: effort [150, 150, 150, 28, 28, 28] N m, velocity [3.15, 3.15, 3.15, 3.2, "
                     "3.2, 3.2] rad/s"]
    r = _check(ROOT / "scenarios/p2_nominal.toml")
    assert r.exit_code == 0, r.output
    assert "  actuator limits: none known (no effort or velocity limit stated)" in r.output.splitlines()
