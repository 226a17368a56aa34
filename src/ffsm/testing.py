"""Models for tests: random URDF trees and a real 7-DOF arm from published parameters.

:func:`random_tree_urdf` draws a valid but deliberately awkward URDF (random
placements and axes, rotated inertials, fixed joints with and without mass,
continuous and prismatic joints, branches, links and joints in shuffled document
order). :func:`known_arm_urdf` is a Franka Emika Panda on a satellite base.
:func:`gripper_arm_urdf` is a small arm with a massless link between two joints and a
gripper whose fingers follow one drive joint through ``<mimic>`` (multipliers ≠ 1,
offsets ≠ 0).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["random_tree_urdf", "known_arm_urdf", "KNOWN_ARM_TOOLS", "gripper_arm_urdf", "GRIPPER_ARM_TOOLS"]


def _f(x: float) -> str:
    return repr(float(x))


def _v(xs) -> str:
    return " ".join(_f(x) for x in xs)


def _random_rotation(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    x, y, z, w = q / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def _inertial_xml(rng: np.random.Generator, mass: float, size: float) -> str:
    """A physically valid random <inertial>: principal moments from second moments of mass.

    With σ_k = ∫ x_k² dm ≥ 0, the moments (σ_y + σ_z, σ_x + σ_z, σ_x + σ_y) always satisfy
    the triangle inequality. The principal axes are rotated at random, either through the
    inertial origin's rpy or by writing the full rotated tensor.
    """
    sigma = mass * size**2 * rng.uniform(0.05, 1.0, 3)
    principal = np.array([sigma[1] + sigma[2], sigma[0] + sigma[2], sigma[0] + sigma[1]])
    com = rng.uniform(-0.3, 0.3, 3) * size
    if rng.random() < 0.5:
        rpy = rng.uniform(-math.pi, math.pi, 3)
        I = np.diag(principal)
    else:
        rpy = np.zeros(3)
        R = _random_rotation(rng)
        I = R @ np.diag(principal) @ R.T
    return (
        f'    <inertial>\n      <origin xyz="{_v(com)}" rpy="{_v(rpy)}"/>\n'
        f'      <mass value="{_f(mass)}"/>\n'
        f'      <inertia ixx="{_f(I[0, 0])}" ixy="{_f(I[0, 1])}" ixz="{_f(I[0, 2])}" '
        f'iyy="{_f(I[1, 1])}" iyz="{_f(I[1, 2])}" izz="{_f(I[2, 2])}"/>\n    </inertial>\n'
    )


def _random_axis(rng: np.random.Generator) -> np.ndarray:
    u = rng.random()
    if u < 0.3:  # a coordinate axis, either sign (Pinocchio's RX/RY/RZ or unaligned joints)
        a = np.zeros(3)
        a[rng.integers(3)] = rng.choice([-1.0, 1.0])
        return a
    d = rng.normal(size=3)
    d /= np.linalg.norm(d)
    if u < 0.8:
        return d
    return d * rng.uniform(0.3, 3.0)  # not of unit length: readers must normalize


def random_tree_urdf(seed: int, n_joints: int, prismatic: bool = True, fixed: bool = True,
                     branches: bool = True) -> str:
    """A random URDF tree with ``n_joints`` moving joints on a root link ``base``.

    Moving joints are revolute (with limits), continuous or (if ``prismatic``)
    prismatic, with random origins (xyz and rpy), random axes (coordinate axes of
    either sign, random directions, some not of unit length), random masses, CoM
    offsets and rotated valid inertias. With ``fixed``, some fixed joints are added:
    links with mass, massless links that carry further joints, and massless tips.
    With ``branches`` each new link hangs on a random earlier link, else the tree
    is a chain. Links and joints are written in shuffled document order.
    """
    rng = np.random.default_rng(seed)
    n_fixed = int(rng.integers(1, max(1, n_joints // 2) + 2)) if fixed else 0
    kinds = ["moving"] * n_joints + ["fixed"] * n_fixed
    rng.shuffle(kinds)
    links = [("base", _inertial_xml(rng, float(rng.uniform(10.0, 60.0)), 0.8))]
    joints = []
    moving_types = ["revolute", "continuous"] + (["prismatic"] if prismatic else [])
    names = ["base"]
    nm = nf = 0
    for kind in kinds:
        parent = names[int(rng.integers(len(names)))] if branches else names[-1]
        xyz = rng.uniform(-0.6, 0.6, 3)
        rpy = rng.uniform(-math.pi, math.pi, 3)
        origin = f'    <origin xyz="{_v(xyz)}" rpy="{_v(rpy)}"/>\n'
        if kind == "moving":
            nm += 1
            child, jname = f"link{nm}", f"joint{nm}"
            jtype = moving_types[int(rng.integers(len(moving_types)))]
            body = (f'    <parent link="{parent}"/>\n    <child link="{child}"/>\n'
                    f'    <axis xyz="{_v(_random_axis(rng))}"/>\n')
            if jtype == "revolute":
                lo = float(rng.uniform(-3.0, -0.1))
                hi = lo + float(rng.uniform(0.2, 5.0))
                body += f'    <limit lower="{_f(lo)}" upper="{_f(hi)}" effort="50" velocity="3"/>\n'
            elif jtype == "prismatic":
                body += '    <limit lower="-0.5" upper="0.5" effort="100" velocity="1"/>\n'
            inertial = _inertial_xml(rng, float(rng.uniform(0.5, 5.0)), 0.4)
        else:
            nf += 1
            child, jname = f"fixed_link{nf}", f"fixed_joint{nf}"
            jtype = "fixed"
            body = f'    <parent link="{parent}"/>\n    <child link="{child}"/>\n'
            inertial = _inertial_xml(rng, float(rng.uniform(0.1, 2.0)), 0.2) if rng.random() < 0.6 else ""
        joints.append(f'  <joint name="{jname}" type="{jtype}">\n{origin}{body}  </joint>\n')
        links.append((child, inertial))
        names.append(child)
    link_xml = [f'  <link name="{ln}">\n{inr}  </link>\n' if inr else f'  <link name="{ln}"/>\n'
                for ln, inr in links]
    elements = link_xml + joints
    order = rng.permutation(len(elements))
    body = "".join(elements[k] for k in order)
    return (f'<?xml version="1.0"?>\n'
            f'<!-- ffsm.testing.random_tree_urdf(seed={seed}, n_joints={n_joints}) -->\n'
            f'<robot name="random_tree_{seed}">\n{body}</robot>\n')


#: the tool frame of :func:`known_arm_urdf`: Franka's TCP between the fingertips
KNOWN_ARM_TOOLS = {"tool": "panda_hand_tcp"}

_PI_2 = repr(math.pi / 2)
_PI_4 = repr(math.pi / 4)

# Franka Emika Panda, 7 revolute joints. Load with ffsm.load_urdf_string(known_arm_urdf(),
# tools=KNOWN_ARM_TOOLS).
#
# Kinematics: Franka Control Interface documentation, "Robot and interface specifications"
# (modified DH: d1 = 0.333, d3 = 0.316, a4 = 0.0825, a5 = -0.0825, d5 = 0.384, a7 = 0.088,
# flange d = 0.107, TCP 0.1034 beyond the hand), written as in franka_description's
# panda_arm.xacro / hand.xacro (joint origins and limits, hand rotated by -π/4 about z).
#
# Inertial parameters of links 1..7: C. Gaz, M. Cognetti, A. Oliva, P. Robuffo Giordano,
# A. De Luca, "Dynamic Identification of the Franka Emika Panda Robot With Retrieval of
# Feasible Parameters Using Penalty-Based Optimization", IEEE Robotics and Automation
# Letters 4(4):4147–4154, 2019 (doi 10.1109/LRA.2019.2931248), as published with the paper
# and reproduced in google-deepmind/mujoco_menagerie franka_emika_panda/panda.xml.
# Link 0, hand and fingers: franka_description / mujoco_menagerie (the hand 0.73 kg).
# The fingers are locked (fixed joints) at zero opening.
#
# The satellite ("satellite", a 1.2 m bus of 200 kg, arm mounted 0.6 m above its CoM) is
# ffsm's own choice, not a published spacecraft.
_PANDA = f"""<?xml version="1.0"?>
<robot name="panda_on_satellite">
  <!-- see ffsm/testing.py for the sources of every number -->
  <link name="satellite">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="200.0"/>
      <inertia ixx="48.0" ixy="0" ixz="0" iyy="52.0" iyz="0" izz="45.0"/>
    </inertial>
  </link>
  <joint name="satellite_mount" type="fixed">
    <origin xyz="0 0 0.6" rpy="0 0 0"/>
    <parent link="satellite"/>
    <child link="panda_link0"/>
  </joint>
  <link name="panda_link0">
    <inertial>
      <origin xyz="-0.041018 -0.00014 0.049974" rpy="0 0 0"/>
      <mass value="0.629769"/>
      <inertia ixx="0.00315" ixy="8.2904e-7" ixz="0.00015" iyy="0.00388" iyz="8.2299e-6" izz="0.004285"/>
    </inertial>
  </link>
  <joint name="panda_joint1" type="revolute">
    <origin xyz="0 0 0.333" rpy="0 0 0"/>
    <parent link="panda_link0"/>
    <child link="panda_link1"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" effort="87" velocity="2.1750"/>
  </joint>
  <link name="panda_link1">
    <inertial>
      <origin xyz="0.003875 0.002081 -0.04762" rpy="0 0 0"/>
      <mass value="4.970684"/>
      <inertia ixx="0.70337" ixy="-0.000139" ixz="0.006772" iyy="0.70661" iyz="0.019169" izz="0.009117"/>
    </inertial>
  </link>
  <joint name="panda_joint2" type="revolute">
    <origin xyz="0 0 0" rpy="-{_PI_2} 0 0"/>
    <parent link="panda_link1"/>
    <child link="panda_link2"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.7628" upper="1.7628" effort="87" velocity="2.1750"/>
  </joint>
  <link name="panda_link2">
    <inertial>
      <origin xyz="-0.003141 -0.02872 0.003495" rpy="0 0 0"/>
      <mass value="0.646926"/>
      <inertia ixx="0.007962" ixy="-0.003925" ixz="0.010254" iyy="0.02811" iyz="0.000704" izz="0.025995"/>
    </inertial>
  </link>
  <joint name="panda_joint3" type="revolute">
    <origin xyz="0 -0.316 0" rpy="{_PI_2} 0 0"/>
    <parent link="panda_link2"/>
    <child link="panda_link3"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" effort="87" velocity="2.1750"/>
  </joint>
  <link name="panda_link3">
    <inertial>
      <origin xyz="0.027518 0.039252 -0.066502" rpy="0 0 0"/>
      <mass value="3.228604"/>
      <inertia ixx="0.037242" ixy="-0.004761" ixz="-0.011396" iyy="0.036155" iyz="-0.012805" izz="0.01083"/>
    </inertial>
  </link>
  <joint name="panda_joint4" type="revolute">
    <origin xyz="0.0825 0 0" rpy="{_PI_2} 0 0"/>
    <parent link="panda_link3"/>
    <child link="panda_link4"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.0718" upper="-0.0698" effort="87" velocity="2.1750"/>
  </joint>
  <link name="panda_link4">
    <inertial>
      <origin xyz="-0.05317 0.104419 0.027454" rpy="0 0 0"/>
      <mass value="3.587895"/>
      <inertia ixx="0.025853" ixy="0.007796" ixz="-0.001332" iyy="0.019552" iyz="0.008641" izz="0.028323"/>
    </inertial>
  </link>
  <joint name="panda_joint5" type="revolute">
    <origin xyz="-0.0825 0.384 0" rpy="-{_PI_2} 0 0"/>
    <parent link="panda_link4"/>
    <child link="panda_link5"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" effort="12" velocity="2.6100"/>
  </joint>
  <link name="panda_link5">
    <inertial>
      <origin xyz="-0.011953 0.041065 -0.038437" rpy="0 0 0"/>
      <mass value="1.225946"/>
      <inertia ixx="0.035549" ixy="-0.002117" ixz="-0.004037" iyy="0.029474" iyz="0.000229" izz="0.008627"/>
    </inertial>
  </link>
  <joint name="panda_joint6" type="revolute">
    <origin xyz="0 0 0" rpy="{_PI_2} 0 0"/>
    <parent link="panda_link5"/>
    <child link="panda_link6"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.0175" upper="3.7525" effort="12" velocity="2.6100"/>
  </joint>
  <link name="panda_link6">
    <inertial>
      <origin xyz="0.060149 -0.014117 -0.010517" rpy="0 0 0"/>
      <mass value="1.666555"/>
      <inertia ixx="0.001964" ixy="0.000109" ixz="-0.001158" iyy="0.004354" iyz="0.000341" izz="0.005433"/>
    </inertial>
  </link>
  <joint name="panda_joint7" type="revolute">
    <origin xyz="0.088 0 0" rpy="{_PI_2} 0 0"/>
    <parent link="panda_link6"/>
    <child link="panda_link7"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" effort="12" velocity="2.6100"/>
  </joint>
  <link name="panda_link7">
    <inertial>
      <origin xyz="0.010517 -0.004252 0.061597" rpy="0 0 0"/>
      <mass value="0.735522"/>
      <inertia ixx="0.012516" ixy="-0.000428" ixz="-0.001196" iyy="0.010027" iyz="-0.000741" izz="0.004815"/>
    </inertial>
  </link>
  <joint name="panda_joint8" type="fixed">
    <origin xyz="0 0 0.107" rpy="0 0 0"/>
    <parent link="panda_link7"/>
    <child link="panda_link8"/>
  </joint>
  <link name="panda_link8"/>
  <joint name="panda_hand_joint" type="fixed">
    <origin xyz="0 0 0" rpy="0 0 -{_PI_4}"/>
    <parent link="panda_link8"/>
    <child link="panda_hand"/>
  </joint>
  <link name="panda_hand">
    <inertial>
      <origin xyz="-0.01 0 0.03" rpy="0 0 0"/>
      <mass value="0.73"/>
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.0025" iyz="0" izz="0.0017"/>
    </inertial>
  </link>
  <joint name="panda_finger_joint1" type="fixed">
    <origin xyz="0 0 0.0584" rpy="0 0 0"/>
    <parent link="panda_hand"/>
    <child link="panda_leftfinger"/>
  </joint>
  <link name="panda_leftfinger">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.015"/>
      <inertia ixx="2.375e-6" ixy="0" ixz="0" iyy="2.375e-6" iyz="0" izz="7.5e-7"/>
    </inertial>
  </link>
  <joint name="panda_finger_joint2" type="fixed">
    <origin xyz="0 0 0.0584" rpy="0 0 {repr(math.pi)}"/>
    <parent link="panda_hand"/>
    <child link="panda_rightfinger"/>
  </joint>
  <link name="panda_rightfinger">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.015"/>
      <inertia ixx="2.375e-6" ixy="0" ixz="0" iyy="2.375e-6" iyz="0" izz="7.5e-7"/>
    </inertial>
  </link>
  <joint name="panda_hand_tcp_joint" type="fixed">
    <origin xyz="0 0 0.1034" rpy="0 0 0"/>
    <parent link="panda_hand"/>
    <child link="panda_hand_tcp"/>
  </joint>
  <link name="panda_hand_tcp"/>
</robot>
"""


def known_arm_urdf() -> str:
    """A Franka Emika Panda (7 revolute joints, published kinematics and identified inertias) on a satellite.

    The root link ``satellite`` is the base; link 0, the flange, the hand and the locked
    fingers are fixed links merged into their bodies; ``panda_hand_tcp`` is the tool
    point (use ``tools=KNOWN_ARM_TOOLS`` to name it ``"tool"``). Sources in the module.
    """
    return _PANDA


GRIPPER_ARM_TOOLS = {"tool": "palm_tcp"}

_BOX = '<inertial><origin xyz="{c}"/><mass value="{m}"/><inertia ixx="{i[0]}" ixy="0" ixz="0" iyy="{i[1]}" ' \
       'iyz="0" izz="{i[2]}"/></inertial>'


def _link(name: str, m: float | None = None, c: str = "0 0 0", i=(0.0, 0.0, 0.0)) -> str:
    inr = "" if m is None else _BOX.format(m=m, c=c, i=i)
    return f'  <link name="{name}">{inr}</link>'


def _joint(name: str, jtype: str, parent: str, child: str, xyz: str, axis: str = "0 0 1", extra: str = "") -> str:
    ax = "" if jtype == "fixed" else f'<axis xyz="{axis}"/>'
    lim = '<limit lower="-0.05" upper="0.05" effort="10" velocity="1"/>' if jtype == "prismatic" else ""
    return (f'  <joint name="{name}" type="{jtype}"><origin xyz="{xyz}" rpy="0 0 0"/><parent link="{parent}"/>'
            f'<child link="{child}"/>{ax}{lim}{extra}</joint>')


def gripper_arm_urdf() -> str:
    """A 3-joint arm on a 200 kg satellite with a gripper: the test model of mimic joints (THEORY §2a).

    The shoulder's two joints (yaw about z, pitch about y) meet in a massless link with no
    ``<inertial>`` (the "virtual" link of a hip); an elbow pitches about y; the palm (tool
    frame ``palm_tcp``) carries a gripper driven by one prismatic joint ``finger_a``.
    ``finger_b`` follows it with multiplier −0.8 and offset 0.01 m, and the revolute
    ``tip_b`` on ``finger_b`` with multiplier 3 rad/m and offset −0.2 rad. Coordinates:
    shoulder_yaw, shoulder_pitch, elbow, finger_a (n = 4; 6 joints in the tree).
    """
    parts = [
        _link("sat", 200.0, "0 0 0", (30.0, 35.0, 40.0)),
        _link("shoulder_virtual"),
        _link("upper", 6.0, "0.3 0 0", (0.02, 0.19, 0.19)),
        _link("fore", 4.0, "0.25 0.01 0", (0.01, 0.09, 0.09)),
        _link("palm", 1.2, "0.04 0 0", (0.002, 0.0015, 0.0015)),
        _link("palm_tcp"),
        _link("finger_a", 0.15, "0.03 0 0", (1e-5, 4e-5, 4e-5)),
        _link("finger_b", 0.15, "0.03 0 0", (1e-5, 4e-5, 4e-5)),
        _link("tip_b", 0.05, "0.015 0 0", (2e-6, 5e-6, 5e-6)),
        _joint("shoulder_yaw", "continuous", "sat", "shoulder_virtual", "0.8 0 0.1", "0 0 1"),
        _joint("shoulder_pitch", "continuous", "shoulder_virtual", "upper", "0 0 0", "0 1 0"),
        _joint("elbow", "continuous", "upper", "fore", "0.6 0 0", "0 1 0"),
        _joint("wrist", "fixed", "fore", "palm", "0.5 0 0"),
        _joint("tcp", "fixed", "palm", "palm_tcp", "0.12 0 0"),
        _joint("finger_a", "prismatic", "palm", "finger_a", "0.06 0.02 0", "0 1 0"),
        _joint("finger_b", "prismatic", "palm", "finger_b", "0.06 -0.02 0", "0 1 0",
               '<mimic joint="finger_a" multiplier="-0.8" offset="0.01"/>'),
        _joint("tip_b", "revolute", "finger_b", "tip_b", "0.06 0 0", "0 0 1",
               '<limit lower="-1" upper="1" effort="1" velocity="1"/>'
               '<mimic joint="finger_a" multiplier="3.0" offset="-0.2"/>'),
    ]
    return '<?xml version="1.0"?>\n<robot name="gripper_arm">\n' + "\n".join(parts) + "\n</robot>\n"


def random_states(model, count: int = 4, seed: int = 0):
    """``count`` random states of ``model`` for tests: (rng, q, ν) with joint angles in [−π, π), a base
    position from N(0, 1), a uniformly drawn base orientation and ν from N(0, 1); the generator is
    passed on for the caller's further draws."""
    rng = np.random.default_rng(seed)
    for _ in range(count):
        quat = rng.normal(size=4)
        q = model.configuration(rng.uniform(-np.pi, np.pi, model.n), rng.normal(size=3), quat / np.linalg.norm(quat))
        yield rng, q, rng.normal(size=model.nv)


def refusal_line(error: type[Exception], make, kwargs: dict, words) -> str:
    """For tests of bad input: ``make(**kwargs)`` raises ``error`` with one line that holds each of ``words``
    (the field, the value, what was expected); returns that line."""
    try:
        make(**kwargs)
    except error as exc:
        msg = str(exc)
    else:
        raise AssertionError(f"{getattr(make, '__name__', make)}({kwargs!r}) raised no {error.__name__}")
    assert "\n" not in msg, msg
    for w in words:
        assert w in msg, (w, msg)
    return msg

