"""URDF reader and writer: a URDF tree as a free-floating :class:`~ffsm.model.Model` (API.md "Models").

Rules (THEORY §2):

- the root link is the satellite base (body 0); it floats, so ``floating`` and
  ``planar`` joints are refused;
- ``<mimic joint=... multiplier=... offset=...>`` on a moving joint couples it,
  θ = multiplier · θ_joint + offset (defaults 1 and 0): by default the joint adds no
  coordinate (``mimic="coupled"``, Pinocchio ≥ 3.5 with ``mimic=True``); with
  ``mimic="independent"`` the tag is ignored and the joint is a coordinate of its own
  (Pinocchio's default reading). On a fixed joint it is ignored (THEORY §2a);
- ``revolute``, ``continuous`` (a revolute joint without limits, one coordinate)
  and ``prismatic`` joints are kept, one body each;
- ``<limit lower= upper=>`` are a joint's position limits (not read on a ``continuous`` joint);
  ``<limit effort= velocity=>`` its actuator's torque (N m, N) and speed (rad/s, m/s) limits, on
  every moving joint, continuous ones too. An effort or velocity of 0, or absent, means none is
  known — URDF writes 0 where a joint has no limit (a continuous joint's, a passive one's) — and
  loads as ``inf`` (:attr:`~ffsm.model.Model.effort_limits`, THEORY §12b); a negative one is refused;
- ``fixed`` joints are merged into their parent body (mass, CoM and inertia combined with the parallel-axis
  theorem) and the merged link stays reachable as a :class:`~ffsm.model.Frame`
  of that name;
- URDF frames: child link frame = parent link frame · origin(xyz, rpy) · joint
  motion, the axis in the child frame — exactly ffsm's ``placement`` and ``axis``;
  an ``<inertial>`` origin rotates the inertia tensor: I_link = R I Rᵀ;
- bodies come parents first, in document order where the document allows;
- a link without ``<inertial>`` has no mass: fine wherever the mass matrix stays
  positive definite (a massless link between two joints, say); a joint that moves no
  mass, or no inertia about its axis, is refused naming its link (THEORY §2);
- inertias that no solid body has (a zero principal moment on a body with mass, moments
  that break the triangle inequality) load with a :class:`~ffsm.errors.ModelWarning`
  naming the body and the numbers; ``balance_inertia=True`` sets such moments to their
  mean instead, and says so;
- visuals, collisions, meshes, materials, transmissions and gazebo tags are ignored.

Every error is one line, a :class:`~ffsm.errors.URDFError` naming the file, the
link or joint, the value and what was expected. XML is parsed with
:mod:`defusedxml`: entity declarations (e.g. "billion laughs") and external
references are refused.
"""

from __future__ import annotations

import heapq
import math
import os
import re
from collections.abc import Mapping
from dataclasses import dataclass
from xml.etree import ElementTree as _ET

import numpy as np

from ..errors import ModelError, ModelWarning, URDFError, warn
from .model import Body, Frame, Mimic, Model, balance_inertias

__all__ = ["load_urdf", "load_urdf_string", "to_urdf", "rpy_to_rot", "rot_to_rpy"]

# a decimal number as URDF writes them; Python's float() would also take
# "nan", "inf", "1_0" and surrounding junk, which a URDF must not contain
_NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?\Z")
_MOVING = {"revolute": "revolute", "continuous": "revolute", "prismatic": "prismatic"}
_REFUSED = {
    "floating": "only the root link (the satellite base) floats",
    "planar": "planar joints have two translations and a rotation; ffsm joints have one coordinate",
}
_KNOWN_TYPES = "revolute, continuous, prismatic or fixed"


def _one_line(msg: str) -> str:
    return " ".join(str(msg).split())


def _show(value, limit: int = 60) -> str:
    """A value from the file, quoted, on one line and not too long."""
    s = repr(value)
    return s if len(s) <= limit else s[: limit - 4] + "...'"


def rpy_to_rot(rpy) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll), the URDF convention (fixed axes x, y, z)."""
    r, p, y = (float(a) for a in rpy)
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])


def rot_to_rpy(R) -> np.ndarray:
    """(roll, pitch, yaw) with :func:`rpy_to_rot` (rpy) = R; roll = 0 at gimbal lock (|pitch| = π/2)."""
    R = np.asarray(R, dtype=float)
    cp = math.hypot(R[0, 0], R[1, 0])
    pitch = math.atan2(-R[2, 0], cp)
    if cp > 1e-10:
        roll = math.atan2(R[2, 1], R[2, 2])
        yaw = math.atan2(R[1, 0], R[0, 0])
    else:  # pitch = ±π/2: only yaw ∓ roll is defined
        roll = 0.0
        yaw = math.atan2(-R[0, 1], R[1, 1])
    return np.array([roll, pitch, yaw])


def _pose(xyz, rpy) -> np.ndarray:
    g = np.eye(4)
    g[:3, :3] = rpy_to_rot(rpy)
    g[:3, 3] = xyz
    return g


# ----------------------------------------------------------------------------- parsing
#: plausible ranges of a URDF's numbers (far beyond any robot's, well inside what the dynamics computes without
#: overflow): lengths and offsets, angles, masses, inertia components, a mimic joint's gear ratio
URDF_LENGTH, URDF_ANGLE, URDF_MASS, URDF_INERTIA, URDF_MULTIPLIER = 1e3, 1e3, 1e6, 1e9, 1e3


@dataclass
class _Inertial:
    mass: float
    com: np.ndarray  # in the link frame
    inertia: np.ndarray  # about the CoM, link-frame axes


@dataclass
class _Joint:
    name: str
    type: str  # URDF type
    parent: str
    child: str
    origin: np.ndarray
    axis: np.ndarray | None
    limits: tuple[float, float] | None
    index: int  # document order
    mimic: Mimic | None = None  # as written; checked against the other joints later
    effort: float = math.inf  # <limit effort>; inf: none known (absent or 0)
    velocity: float = math.inf  # <limit velocity>; inf: none known


class _Reader:
    """Reads one URDF document; every failure is ``self.fail`` (one line, the source first)."""

    def __init__(self, source: str):
        self.source = source

    def fail(self, msg: str) -> URDFError:
        return URDFError(_one_line(f"{self.source}: {msg}"))

    # -- numbers
    def numbers(self, el, attr: str, count: int, where: str, default=None, most: float | None = None,
                unit: str = "") -> np.ndarray:
        """``count`` finite numbers of an attribute, each with |x| ≤ ``most`` where given (a plausible range:
        a mass of 1e300 kg or a mimic multiplier of 1e300 is refused here, not as the overflow it becomes)."""
        out = self._numbers(el, attr, count, where, default)
        if most is not None and np.any(np.abs(out) > most):
            text = el.get(attr)
            raise self.fail(f"{where}: <{el.tag} {attr}={_show(text)}>, expected |{attr}| ≤ {most:g}"
                            f"{' ' + unit if unit else ''}")
        return out

    def _numbers(self, el, attr: str, count: int, where: str, default=None) -> np.ndarray:
        text = el.get(attr) if el is not None else None
        if text is None:
            if default is None:
                tag = el.tag if el is not None else "?"
                raise self.fail(f"{where}: <{tag}> has no {attr!r} attribute, expected {count} number(s)")
            return np.array(default, dtype=float)
        parts = text.split()
        if len(parts) != count or not all(_NUMBER.match(s) for s in parts):
            raise self.fail(
                f"{where}: <{el.tag} {attr}={_show(text)}>, expected {count} finite decimal number(s)"
            )
        out = np.array([float(s) for s in parts])
        if not np.all(np.isfinite(out)):  # e.g. 1e999
            raise self.fail(f"{where}: <{el.tag} {attr}={_show(text)}> overflows, expected finite numbers")
        return out

    def number(self, el, attr: str, where: str, default: float | None = None, most: float | None = None,
               unit: str = "") -> float:
        d = None if default is None else (default,)
        return float(self.numbers(el, attr, 1, where, d, most, unit)[0])

    def origin(self, parent_el, where: str) -> np.ndarray:
        o = parent_el.find("origin")
        if o is None:
            return np.eye(4)
        return _pose(self.numbers(o, "xyz", 3, where, (0.0, 0.0, 0.0), URDF_LENGTH, "m"),
                     self.numbers(o, "rpy", 3, where, (0.0, 0.0, 0.0), URDF_ANGLE, "rad"))

    # -- elements
    def inertial(self, link_el, lname: str) -> _Inertial | None:
        el = link_el.find("inertial")
        if el is None:
            return None
        where = f"link {lname!r}"
        mel = el.find("mass")
        if mel is None:
            raise self.fail(f"{where}: <inertial> has no <mass>, expected <mass value=...>")
        mass = self.number(mel, "value", where, most=URDF_MASS, unit="kg")
        if mass < 0.0:
            raise self.fail(f"{where}: mass {mass:g} kg, expected >= 0")
        g = self.origin(el, where)
        iel = el.find("inertia")
        if iel is None:
            raise self.fail(f"{where}: <inertial> has no <inertia>, expected ixx, ixy, ixz, iyy, iyz, izz")
        ixx, ixy, ixz, iyy, iyz, izz = (self.number(iel, a, where, most=URDF_INERTIA, unit="kg m²")
                                        for a in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz"))
        I = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
        R = g[:3, :3]
        return _Inertial(mass, g[:3, 3].copy(), R @ I @ R.T)

    def joint(self, el, index: int, links: Mapping[str, object]) -> _Joint:
        jname = el.get("name")
        if not jname:
            raise self.fail(f"joint number {index + 1}: <joint> has no name attribute")
        where = f"joint {jname!r}"
        jtype = el.get("type")
        if jtype is None:
            raise self.fail(f"{where}: no type attribute, expected {_KNOWN_TYPES}")
        if jtype in _REFUSED:
            raise self.fail(f"{where}: type {jtype!r} is not supported ({_REFUSED[jtype]}); "
                            f"expected {_KNOWN_TYPES}")
        if jtype not in _MOVING and jtype != "fixed":
            raise self.fail(f"{where}: unknown joint type {_show(jtype)}, expected {_KNOWN_TYPES}")
        ends = {}
        for tag in ("parent", "child"):
            e = el.find(tag)
            lk = e.get("link") if e is not None else None
            if not lk:
                raise self.fail(f"{where}: no <{tag} link=...>, expected the name of a link")
            if lk not in links:
                raise self.fail(f"{where}: {tag} link {_show(lk)} is not a <link> of this URDF")
            ends[tag] = lk
        origin = self.origin(el, where)
        axis = None
        limits = None
        effort = velocity = math.inf
        if jtype != "fixed":
            axis = self.numbers(el.find("axis"), "xyz", 3, where, (1.0, 0.0, 0.0))
            if np.linalg.norm(axis) < 1e-12:
                raise self.fail(f"{where}: axis {axis.tolist()} has zero length, "
                                "expected a non-zero 3-vector")
            lim = el.find("limit")
            if jtype != "continuous" and lim is not None and (
                lim.get("lower") is not None or lim.get("upper") is not None
            ):
                lo = self.number(lim, "lower", where, 0.0)
                hi = self.number(lim, "upper", where, 0.0)
                if lo > hi:
                    raise self.fail(f"{where}: limit lower {lo:g} > upper {hi:g}, expected lower <= upper")
                limits = (lo, hi)
            if lim is not None:
                effort, velocity = (self.rating(lim, what, where) for what in ("effort", "velocity"))
        mimic = None
        mel = el.find("mimic")
        if mel is not None and jtype != "fixed":  # a fixed joint does not move: nothing to follow
            src = mel.get("joint")
            if not src:
                raise self.fail(f"{where}: <mimic> has no joint attribute, expected the name of the joint it follows")
            mimic = Mimic(src, self.number(mel, "multiplier", where, 1.0, URDF_MULTIPLIER),
                          self.number(mel, "offset", where, 0.0, URDF_LENGTH, "rad or m"))
        return _Joint(jname, jtype, ends["parent"], ends["child"], origin, axis, limits, index, mimic, effort,
                      velocity)

    def rating(self, lim, what: str, where: str) -> float:
        """``<limit effort=...>`` or ``velocity=``: the number, or inf where it is 0 or absent (none known)."""
        x = self.number(lim, what, where, 0.0)
        if x < 0.0:
            unit = "N m or N" if what == "effort" else "rad/s or m/s"
            raise self.fail(f"{where}: <limit {what}={_show(lim.get(what))}>, expected a {what} ≥ 0 {unit} "
                            "(0: none known)")
        return math.inf if x == 0.0 else x


def _parse_xml(text, source: str):
    import defusedxml.ElementTree as DET
    from defusedxml import DefusedXmlException

    try:
        return DET.fromstring(text, forbid_dtd=False, forbid_entities=True, forbid_external=True)
    except DefusedXmlException as exc:  # entity declarations, external references
        raise URDFError(_one_line(
            f"{source}: refused XML: {type(exc).__name__} ({exc}); entity declarations and external "
            f"references are not allowed in a URDF"
        )) from None
    except _ET.ParseError as exc:
        raise URDFError(_one_line(f"{source}: malformed XML: {exc}")) from None
    except (ValueError, TypeError) as exc:  # e.g. bytes that are not text
        raise URDFError(_one_line(f"{source}: cannot be parsed as XML: {exc}")) from None


def _combine(parts: list[tuple[_Inertial, np.ndarray]]) -> tuple[float, np.ndarray, np.ndarray]:
    """Mass, CoM and inertia about the CoM of rigidly joined parts (parallel-axis theorem).

    Each part is (inertial in its link frame, pose of that link frame in the body's link frame).
    """
    m = 0.0
    mc = np.zeros(3)
    placed = []
    for inr, g in parts:
        R, p = g[:3, :3], g[:3, 3]
        c = R @ inr.com + p
        placed.append((inr.mass, c, R @ inr.inertia @ R.T))
        m += inr.mass
        mc += inr.mass * c
    if m <= 0.0:
        return 0.0, np.zeros(3), np.zeros((3, 3))
    com = mc / m
    I = np.zeros((3, 3))
    for mk, c, Ik in placed:
        d = c - com
        I += Ik + mk * (float(d @ d) * np.eye(3) - np.outer(d, d))
    return m, com, I


def _tool_spec(reader: _Reader, tname: str, spec) -> tuple[str, np.ndarray]:
    if isinstance(spec, str):
        return spec, np.eye(4)
    try:
        link, offset = spec
        offset = np.asarray(offset, dtype=float)
    except (TypeError, ValueError):
        raise reader.fail(f"tool {tname!r}: {_show(spec)}, expected a link name or (link name, 4×4 offset)"
                          ) from None
    if not isinstance(link, str) or offset.shape != (4, 4):
        raise reader.fail(f"tool {tname!r}: {_show(spec)}, expected a link name or (link name, 4×4 offset)")
    return link, offset


def load_urdf_string(
    xml: str | bytes,
    tools: Mapping[str, str | tuple[str, np.ndarray]] | None = None,
    source: str = "<string>",
    name: str | None = None,
    gravity=None,
    base: Mapping | None = None,
    mount: Mapping | None = None,
    mimic: str = "coupled",
    balance_inertia: bool = False,
) -> Model:
    """A :class:`~ffsm.model.Model` from URDF text (rules in the module docstring).

    ``tools`` maps a tool frame name to a link name, or to (link name, 4×4 offset
    in that link's frame); the link may be one merged by a fixed joint.
    ``source`` names the text in error messages; ``name`` defaults to the robot's
    name; ``gravity`` is the inertial gravity vector (default zero, in orbit).
    ``base`` (mass, inertia, com) and ``mount`` (xyz, rpy) put the arm's root link on a new
    satellite root link ``satellite`` instead of making it the base (:func:`ffsm.model.mount.mount_urdf`).
    ``mimic``: "coupled" (a ``<mimic>`` joint follows its joint and adds no coordinate)
    or "independent" (``<mimic>`` ignored). ``balance_inertia``: set principal moments
    that break the triangle inequality to their mean (reported in ``model.warnings``).
    """
    if mimic not in ("coupled", "independent"):
        raise URDFError(f"{source}: mimic={mimic!r}, expected 'coupled' or 'independent'")
    rd = _Reader(source)
    if base is not None:
        from .mount import mount_urdf

        xml = mount_urdf(xml, base, mount, source=source)
    elif mount is not None:
        raise rd.fail("mount given without base: give the satellite's base = {mass, inertia, com} too")
    root = _parse_xml(xml, source)
    if root.tag != "robot":
        raise rd.fail(f"root element {_show(root.tag)}, expected 'robot'")

    # links, in document order
    link_els: dict[str, object] = {}
    for k, el in enumerate(root.findall("link")):
        lname = el.get("name")
        if not lname:
            raise rd.fail(f"link number {k + 1}: <link> has no name attribute")
        if lname in link_els:
            raise rd.fail(f"link {lname!r}: defined twice, expected unique link names")
        link_els[lname] = el
    if not link_els:
        raise rd.fail("no <link> element, expected at least the satellite base link")
    inertials = {ln: rd.inertial(el, ln) for ln, el in link_els.items()}

    # joints and the tree
    joints: list[_Joint] = []
    jnames: set[str] = set()
    parent_joint: dict[str, _Joint] = {}
    children: dict[str, list[_Joint]] = {ln: [] for ln in link_els}
    for k, el in enumerate(root.findall("joint")):
        j = rd.joint(el, k, link_els)
        if j.name in jnames:
            raise rd.fail(f"joint {j.name!r}: defined twice, expected unique joint names")
        jnames.add(j.name)
        if j.parent == j.child:
            raise rd.fail(f"joint {j.name!r}: link {j.child!r} is its own parent (a cycle), expected a tree")
        if j.child in parent_joint:
            raise rd.fail(
                f"link {j.child!r}: child of two joints, {parent_joint[j.child].name!r} and {j.name!r} "
                f"(expected a tree: one parent joint per link)"
            )
        parent_joint[j.child] = j
        children[j.parent].append(j)
        joints.append(j)
    roots = [ln for ln in link_els if ln not in parent_joint]
    if len(roots) > 1:
        more = f" (and {len(roots) - 2} more)" if len(roots) > 2 else ""
        raise rd.fail(
            f"links {roots[0]!r} and {roots[1]!r}{more} both have no parent joint: two roots, expected one "
            f"root link (the satellite base)"
        )
    if not roots:
        raise rd.fail(f"every link has a parent joint (a cycle through joint {joints[0].name!r}), "
                      f"expected a tree with one root link")
    base = roots[0]

    # bodies: parents first, document order of the joints where possible (Kahn with a heap)
    located: dict[str, tuple[int, np.ndarray]] = {base: (0, np.eye(4))}
    bodies_spec: list[tuple[str, _Joint | None, int, np.ndarray]] = [(base, None, -1, np.eye(4))]
    merged: list[str] = []  # links merged by fixed joints, in the order met
    heap = [(j.index, j) for j in children[base]]
    heapq.heapify(heap)
    while heap:
        _, j = heapq.heappop(heap)
        b, T = located[j.parent]
        g = T @ j.origin
        if j.type == "fixed":
            located[j.child] = (b, g)
            merged.append(j.child)
        else:
            located[j.child] = (len(bodies_spec), np.eye(4))
            bodies_spec.append((j.child, j, b, g))
        for c in children[j.child]:
            heapq.heappush(heap, (c.index, c))
    if len(located) != len(link_els):
        # every link has one parent, so what was not reached hangs on a cycle: find it
        start = next(ln for ln in link_els if ln not in located)
        seen: list[str] = []
        ln = start
        while ln not in seen:
            seen.append(ln)
            ln = parent_joint[ln].parent
        cyc = seen[seen.index(ln):]
        raise rd.fail(
            f"links {', '.join(repr(c) for c in cyc)} form a cycle (through joint "
            f"{parent_joint[cyc[0]].name!r}), expected a tree from the root link {base!r}"
        )

    parts: list[list[tuple[str, np.ndarray]]] = [[] for _ in bodies_spec]
    for ln, (b, T) in located.items():
        parts[b].append((ln, T))

    moving = {spec[1].name: spec[1] for spec in bodies_spec[1:]}
    bodies = []
    for b, (lname, j, parent, placement) in enumerate(bodies_spec):
        have = [(inertials[ln], T) for ln, T in parts[b] if inertials[ln] is not None]
        mass, com, inertia = _combine(have)
        if j is None:
            bodies.append(Body(lname, -1, "base", None, np.eye(4), np.zeros(3), mass, com, inertia))
            continue
        mim = j.mimic if mimic == "coupled" else None
        if mim is not None and mim.joint not in moving:
            what = ("a fixed joint" if mim.joint in jnames else "no joint of this URDF")
            raise rd.fail(f"joint {j.name!r}: <mimic joint={mim.joint!r}> names {what}; expected a revolute, "
                          f"continuous or prismatic joint (or load with mimic='independent')")
        bodies.append(Body(lname, parent, _MOVING[j.type], j.name, placement, j.axis.copy(), mass, com,
                           inertia, j.limits, mim, j.effort, j.velocity))
    notes = balance_inertias(bodies) if balance_inertia else []

    frames = [Frame(ln, located[ln][0], located[ln][1]) for ln in merged]
    fnames = set(link_els)
    for tname, spec in (tools or {}).items():
        link, offset = _tool_spec(rd, tname, spec)
        if link not in located:
            raise rd.fail(f"tool {tname!r}: link {_show(link)} is not a <link> of this URDF")
        if tname in fnames:
            raise rd.fail(f"tool {tname!r}: the name is already a link or tool, expected a new frame name")
        fnames.add(tname)
        b, T = located[link]
        frames.append(Frame(tname, b, T @ offset))

    if name is None:
        name = root.get("name") or (os.path.splitext(os.path.basename(source))[0] if source else "urdf")
    try:
        model = Model(bodies, frames, gravity=np.zeros(3) if gravity is None else gravity, name=name, notes=notes,
                      warn=False)
    except URDFError:
        raise
    except ModelError as exc:
        raise URDFError(_one_line(f"{source}: {exc}")) from None
    for w in model.warnings:
        warn(f"{source}: {w}", ModelWarning)
    return model


def load_urdf(path, tools=None, name: str | None = None, gravity=None, base=None, mount=None,
              mimic: str = "coupled", balance_inertia: bool = False) -> Model:
    """Read a URDF file as a free-floating model: the root link is the satellite base.

    ``tools`` maps a tool frame name to a link name or (link name, 4×4 offset);
    ``gravity`` is the inertial gravity vector (zero by default); ``base`` and ``mount``
    mount the arm on a satellite body (:func:`load_urdf_string`); ``mimic`` "coupled"
    (default) or "independent"; ``balance_inertia`` the opt-in fix of inconsistent
    inertias. See :func:`load_urdf_string` and the module docstring for the rules.
    """
    from .._files import TEXT_LIMIT, read_bytes

    p = os.fspath(path)
    data = read_bytes(p, "a URDF file", TEXT_LIMIT, URDFError)  # not /dev/zero, a pipe or a 3 GB file
    return load_urdf_string(data, tools=tools, source=p, name=name, gravity=gravity, base=base, mount=mount,
                            mimic=mimic, balance_inertia=balance_inertia)


# ----------------------------------------------------------------------------- writing
def _num(x) -> str:
    return repr(float(x) + 0.0)  # + 0.0: no '-0.0'


def _rating(x) -> str:
    """An effort or velocity limit as URDF writes it: 0 where none is known."""
    return "0" if math.isinf(x) else _num(x)


def _nums(xs) -> str:
    return " ".join(_num(x) for x in xs)


def _origin_el(parent, g) -> None:
    g = np.asarray(g, dtype=float)
    _ET.SubElement(parent, "origin", xyz=_nums(g[:3, 3]), rpy=_nums(rot_to_rpy(g[:3, :3])))


def _inertial_el(parent, mass, com, I) -> None:
    inr = _ET.SubElement(parent, "inertial")
    _ET.SubElement(inr, "origin", xyz=_nums(com), rpy="0.0 0.0 0.0")
    _ET.SubElement(inr, "mass", value=_num(mass))
    _ET.SubElement(inr, "inertia", ixx=_num(I[0, 0]), ixy=_num(I[0, 1]), ixz=_num(I[0, 2]),
                   iyy=_num(I[1, 1]), iyz=_num(I[1, 2]), izz=_num(I[2, 2]))


def to_urdf(model: Model) -> str:
    """URDF text of a model: :func:`load_urdf_string` of it gives the same dynamics and frames.

    Bodies become links with their ``<inertial>``; revolute joints with limits stay
    ``revolute``, without limits they are written ``continuous``; a mimic joint keeps its
    ``<mimic>``; every frame (tool or merged link) becomes a massless link on a fixed joint. Each joint's effort and
    velocity limits are written in its ``<limit>`` (0 where none is known, URDF's convention, read back as none).
    URDF has no field for gravity.
    """
    robot = _ET.Element("robot", name=model.name)
    robot.append(_ET.Comment(" written by ffsm.model.urdf.to_urdf; root link = satellite base "))
    jnames = {b.joint_name for b in model.bodies[1:]}
    for b in model.bodies:
        link = _ET.SubElement(robot, "link", name=b.name)
        _inertial_el(link, b.mass, b.com, b.inertia)
    for b in model.bodies[1:]:
        if b.joint_type == "revolute":
            jtype = "revolute" if b.limits is not None else "continuous"
        else:
            jtype = "prismatic"
        j = _ET.SubElement(robot, "joint", name=b.joint_name, type=jtype)
        _origin_el(j, b.placement)
        _ET.SubElement(j, "parent", link=model.bodies[b.parent].name)
        _ET.SubElement(j, "child", link=b.name)
        _ET.SubElement(j, "axis", xyz=_nums(b.axis))
        if b.mimic is not None:
            _ET.SubElement(j, "mimic", joint=b.mimic.joint, multiplier=_num(b.mimic.multiplier),
                           offset=_num(b.mimic.offset))
        rating = {"effort": _rating(b.effort), "velocity": _rating(b.velocity)}
        if b.limits is not None:
            _ET.SubElement(j, "limit", lower=_num(b.limits[0]), upper=_num(b.limits[1]), **rating)
        elif jtype == "prismatic" or rating["effort"] != "0" or rating["velocity"] != "0":
            # URDF requires <limit> on a prismatic joint; no lower/upper = no position limits for ffsm
            _ET.SubElement(j, "limit", **rating)
    for f in model.frames:
        _ET.SubElement(robot, "link", name=f.name)
        jn = f"{f.name}_fixed"
        k = 2
        while jn in jnames:
            jn = f"{f.name}_fixed{k}"
            k += 1
        jnames.add(jn)
        j = _ET.SubElement(robot, "joint", name=jn, type="fixed")
        _origin_el(j, f.offset)
        _ET.SubElement(j, "parent", link=model.bodies[f.body].name)
        _ET.SubElement(j, "child", link=f.name)
    _ET.indent(robot)
    return '<?xml version="1.0"?>\n' + _ET.tostring(robot, encoding="unicode") + "\n"
