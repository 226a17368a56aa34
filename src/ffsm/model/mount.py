"""An arm's URDF mounted on a satellite body, without editing the file (THEORY §2, "Mounting").

Space-robotics users take a stock arm description, whose root link is the arm's own
base (often a massless ``world`` link), and bolt it onto a spacecraft. :func:`mount_urdf`
does that on the XML: a new root link (the satellite, with its mass, CoM and inertia)
and a fixed joint from it to the arm's root link at the mount pose. The loader then
merges the arm's root link and any fixed links into the satellite body as usual, so the
result is the same model as a URDF written by hand with that satellite as its root.
"""

from __future__ import annotations

from collections.abc import Mapping
from xml.etree import ElementTree as _ET

import numpy as np

from ..errors import ModelError, URDFError
from .model import inertia_from_values

__all__ = ["mount_urdf", "satellite_inertia"]


def _vec(value, size: int, what: str) -> np.ndarray:
    a = np.asarray(value, dtype=float).ravel() if not isinstance(value, str) else None
    if a is None or a.size != size or not np.all(np.isfinite(a)):
        raise URDFError(f"mount: {what} = {value!r}, expected {size} finite numbers")
    return a


def satellite_inertia(inertia) -> np.ndarray:
    """A 3×3 inertia from 3 principal moments, 6 values (ixx, iyy, izz, ixy, ixz, iyz) or a 3×3 matrix."""
    try:
        I = inertia_from_values(inertia, "mount: base.inertia")
    except ModelError as exc:
        raise URDFError(str(exc)) from None
    if not np.all(np.isfinite(I)) or not np.allclose(I, I.T, rtol=0, atol=1e-12 * max(1.0, abs(I).max())):
        raise URDFError(f"mount: base.inertia = {I.tolist()}, expected a finite symmetric matrix")
    ev = np.linalg.eigvalsh(I)
    if ev.min() <= 0:
        raise URDFError(f"mount: base.inertia has principal moments {np.round(ev, 9).tolist()} kg m², "
                        "expected all > 0")
    return I


def mount_urdf(xml: str | bytes, base: Mapping, mount: Mapping | None = None, *,
               base_name: str = "satellite", source: str = "<string>") -> str:
    """URDF text with a satellite root link carrying the arm's root link at the mount pose.

    ``base``: ``mass`` (kg, > 0), ``inertia`` (about the CoM, in the satellite frame:
    3 principal moments, 6 components or 3×3) and optionally ``com`` (m, in the satellite
    frame; default the origin). ``mount``: ``xyz`` (m) and ``rpy`` (rad) of the arm's root
    link frame in the satellite frame (default identity). The satellite link is named
    ``base_name``; it must not clash with a link of the arm.
    """
    unknown = set(base) - {"mass", "inertia", "com"}
    if unknown:
        raise URDFError(f"mount: base has unknown key(s) {sorted(unknown)}, expected mass, inertia, com")
    unknown = set(mount or {}) - {"xyz", "rpy"}
    if unknown:
        raise URDFError(f"mount: mount has unknown key(s) {sorted(unknown)}, expected xyz, rpy")
    if "mass" not in base or "inertia" not in base:
        raise URDFError("mount: base needs mass and inertia (and optionally com)")
    mass = float(base["mass"])
    if not (np.isfinite(mass) and mass > 0):
        raise URDFError(f"mount: base.mass = {base['mass']!r}, expected a finite mass > 0 kg")
    I = satellite_inertia(base["inertia"])
    com = _vec(base.get("com", (0.0, 0.0, 0.0)), 3, "base.com")
    xyz = _vec((mount or {}).get("xyz", (0.0, 0.0, 0.0)), 3, "mount.xyz")
    rpy = _vec((mount or {}).get("rpy", (0.0, 0.0, 0.0)), 3, "mount.rpy")

    import defusedxml.ElementTree as DET

    try:  # the loader parses the result again and names any XML fault; here only the tree is needed
        root = DET.fromstring(xml, forbid_dtd=False, forbid_entities=True, forbid_external=True)
    except Exception as exc:  # noqa: BLE001 - any parse failure is the file's fault, said in one line
        raise URDFError(f"{source}: cannot be read as XML to mount it: {type(exc).__name__}: {exc}") from None
    links = [el.get("name") for el in root.findall("link")]
    if base_name in links:
        raise URDFError(f"{source}: mount: the arm already has a link {base_name!r}; choose another base name")
    children = {el.find("child").get("link") for el in root.findall("joint") if el.find("child") is not None}
    roots = [name for name in links if name not in children]
    if len(roots) != 1:
        raise URDFError(f"{source}: mount: the arm has {len(roots)} root links {roots[:3]}, expected one to mount")

    def f(x):
        return repr(float(x) + 0.0)

    link = _ET.Element("link", name=base_name)
    inertial = _ET.SubElement(link, "inertial")
    _ET.SubElement(inertial, "origin", xyz=" ".join(map(f, com)), rpy="0 0 0")
    _ET.SubElement(inertial, "mass", value=f(mass))
    _ET.SubElement(inertial, "inertia", ixx=f(I[0, 0]), ixy=f(I[0, 1]), ixz=f(I[0, 2]), iyy=f(I[1, 1]),
                   iyz=f(I[1, 2]), izz=f(I[2, 2]))
    joint = _ET.Element("joint", name=f"{base_name}_mount", type="fixed")
    _ET.SubElement(joint, "parent", link=base_name)
    _ET.SubElement(joint, "child", link=roots[0])
    _ET.SubElement(joint, "origin", xyz=" ".join(map(f, xyz)), rpy=" ".join(map(f, rpy)))
    root.insert(0, joint)
    root.insert(0, link)
    return _ET.tostring(root, encoding="unicode")
