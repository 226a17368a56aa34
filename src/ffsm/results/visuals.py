"""What the 3-D replay draws for each body: the URDF's ``<visual>`` elements where they load, capsules otherwise.

A :class:`Shape` is one drawable piece fixed to a body of the model, posed in that
body's link frame (the frame ``frame_pose(model, q, body)`` gives, THEORY §2).
:func:`link_shapes` reads them from the URDF the model came from: meshes (STL,
OBJ, Collada, anything trimesh reads), boxes, cylinders and spheres, with their
``<origin>``, ``<scale>`` and material colour. Links that fixed joints merged
into a body (ffsm keeps them as frames of that name) are drawn on that body.
Where a link has no visual, or its mesh cannot be found or read, it gets what
:func:`stick_shapes` gives every body of a model without visuals: a capsule from
its joint to each child joint (or tool), and a short cylinder along its joint
axis. Every fallback is reported in the returned notes, which the page shows.

Meshes are thinned for display by vertex clustering (the vertices in one cell of
a grid merge into their mean, triangles that collapse are dropped) until all
meshes together have at most ``max_triangles`` triangles.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import FfsmError

#: default colours (RGBA, 0..1)
BASE_COLOR = (0.78, 0.84, 0.92, 1.0)
LINK_COLOR = (0.62, 0.64, 0.68, 1.0)
JOINT_COLOR = (0.95, 0.55, 0.15, 1.0)


@dataclass
class Shape:
    """One drawable piece on body ``body``: ``kind`` is "mesh", "box", "cylinder" (along its z), "sphere" or
    "capsule" (along its z, ``size`` = (radius, length)); ``pose`` is its 4×4 pose in the body's link frame."""

    body: int
    kind: str
    pose: np.ndarray
    size: tuple[float, ...] = ()
    color: tuple[float, float, float, float] = LINK_COLOR
    vertices: np.ndarray | None = None  # (V, 3) float32, mesh only
    faces: np.ndarray | None = None  # (F, 3) int, mesh only
    name: str = ""


@dataclass
class Shapes:
    shapes: list[Shape] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    source: str = "sticks"  # "urdf" when any URDF visual was used

    @property
    def triangles(self) -> int:
        return sum(len(s.faces) for s in self.shapes if s.faces is not None)


def _axis_pose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """A pose at the midpoint of a–b whose z axis points from a to b."""
    d = np.asarray(b, float) - np.asarray(a, float)
    n = float(np.linalg.norm(d))
    z = d / n if n > 1e-12 else np.array([0.0, 0.0, 1.0])
    return _z_pose(0.5 * (np.asarray(a, float) + np.asarray(b, float)), z)


def _z_pose(origin: np.ndarray, z: np.ndarray) -> np.ndarray:
    z = np.asarray(z, float) / np.linalg.norm(z)
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    g = np.eye(4)
    g[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    g[:3, 3] = origin
    return g


def model_scale(model) -> float:
    """A length typical of the arm (the mean distance between consecutive joints), for sizing what is drawn."""
    lengths = [float(np.linalg.norm(b.placement[:3, 3])) for b in model.bodies[1:]]
    lengths += [float(np.linalg.norm(f.offset[:3, 3])) for f in model.frames]
    lengths = [x for x in lengths if x > 1e-6]
    return float(np.mean(lengths)) if lengths else 0.5


def base_box(model) -> tuple[np.ndarray, np.ndarray]:
    """(centre, half-sides) of the base drawn as a box in its frame: the uniform box of its mass and principal
    moments, side_i² = 6 (I_j + I_k − I_i)/m; a cube reaching the joints on the base if that has no solution."""
    b = model.bodies[0]
    I = np.diag(np.asarray(b.inertia, float))
    sides2 = 6.0 * (I.sum() - 2.0 * I) / b.mass if b.mass > 0 else -np.ones(3)
    if np.all(sides2 > 0) and np.all(np.isfinite(sides2)):
        half = 0.5 * np.sqrt(sides2)
    else:
        reach = [np.linalg.norm(c.placement[:3, 3]) for c in model.bodies[1:] if c.parent == 0]
        half = np.full(3, max(reach + [0.25]))
    return np.asarray(b.com, float), half


def stick_shapes(model, bodies=None) -> list[Shape]:
    """Capsules from each body's joint to its child joints and tools, and a cylinder along each joint axis.

    ``bodies``: only these body indices (default: all); body 0 (the base) is the
    box of :func:`base_box`.
    """
    scale = model_scale(model)
    r = 0.06 * scale
    want = set(range(len(model.bodies))) if bodies is None else set(bodies)
    shapes: list[Shape] = []
    if 0 in want:
        centre, half = base_box(model)
        g = np.eye(4)
        g[:3, 3] = centre
        shapes.append(Shape(0, "box", g, tuple(2.0 * half), BASE_COLOR, name=model.bodies[0].name))
    ends: dict[int, list[np.ndarray]] = {i: [] for i in range(len(model.bodies))}
    for b in model.bodies[1:]:
        ends[b.parent].append(b.placement[:3, 3])
    for f in model.frames:
        ends[f.body].append(f.offset[:3, 3])
    for i, b in enumerate(model.bodies):
        if i == 0 or i not in want:
            continue
        tips = [p for p in ends[i] if np.linalg.norm(p) > 1e-9]
        if not tips:  # a leaf without a tool: to twice its centre of mass, or a short stub along the axis
            com = np.asarray(b.com, float)
            tips = [2.0 * com if np.linalg.norm(com) > 1e-9 else 0.5 * scale * np.asarray(b.axis, float)]
        for p in tips:
            length = float(np.linalg.norm(p))
            shapes.append(Shape(i, "capsule", _axis_pose(np.zeros(3), p), (r, length), LINK_COLOR, name=b.name))
        shapes.append(Shape(i, "cylinder", _z_pose(np.zeros(3), b.axis), (1.6 * r, 2.2 * r), JOINT_COLOR,
                            name=b.joint_name or b.name))
    return shapes


# ----------------------------------------------------------------------------- URDF visuals


def _floats(text: str | None, n: int, default) -> np.ndarray:
    if text is None:
        return np.asarray(default, float)
    vals = [float(x) for x in text.split()]
    if len(vals) == 1 and n > 1:
        vals = vals * n
    if len(vals) != n or not np.all(np.isfinite(vals)):
        raise ValueError(f"{text!r}: expected {n} numbers")
    return np.asarray(vals, float)


def _origin(el) -> np.ndarray:
    from ..model.urdf import rpy_to_rot

    o = el.find("origin") if el is not None else None
    g = np.eye(4)
    if o is not None:
        g[:3, :3] = rpy_to_rot(_floats(o.get("rpy"), 3, (0, 0, 0)))
        g[:3, 3] = _floats(o.get("xyz"), 3, (0, 0, 0))
    return g


def _package_roots() -> list[Path]:
    roots = []
    for var in ("ROS_PACKAGE_PATH", "AMENT_PREFIX_PATH", "CMAKE_PREFIX_PATH"):
        for p in os.environ.get(var, "").split(os.pathsep):
            if p:
                roots += [Path(p), Path(p) / "share"]
    return roots


def resolve_mesh(filename: str, urdf_dir: Path) -> Path | None:
    """The file a URDF mesh ``filename`` names: ``package://PKG/rest`` (searched in the folders above the
    URDF and in ROS_PACKAGE_PATH, AMENT_PREFIX_PATH, CMAKE_PREFIX_PATH), ``file://``, absolute or relative to
    the URDF's folder. None if it is not found."""
    if filename.startswith("package://"):
        pkg, _, rest = filename[len("package://"):].partition("/")
        urdf_dir = urdf_dir.resolve()
        for root in [*urdf_dir.parents, urdf_dir][::-1] + _package_roots():
            for cand in ((root / rest) if root.name == pkg else None, root / pkg / rest, root / "share" / pkg / rest):
                if cand is not None and cand.is_file():
                    return cand
        return None
    if filename.startswith("file://"):
        filename = filename[len("file://"):]
    p = Path(filename)
    p = p if p.is_absolute() else urdf_dir / p
    return p if p.is_file() else None


def _load_mesh(path: Path) -> list[tuple[np.ndarray, np.ndarray, tuple | None]]:
    """[(vertices, faces, RGBA or None)] of a mesh file, in the file's own frame and units (metres)."""
    import logging

    import trimesh

    logging.getLogger("trimesh").setLevel(logging.ERROR)
    scene = trimesh.load(str(path), force="scene")
    out = []
    for node in scene.graph.nodes_geometry:
        T, gname = scene.graph[node]
        g = scene.geometry[gname]
        if not hasattr(g, "faces") or len(g.faces) == 0:
            continue
        v = np.asarray(g.vertices, float) @ T[:3, :3].T + T[:3, 3]
        color = None
        vis = getattr(g, "visual", None)
        try:
            if vis is not None and vis.kind == "texture" and getattr(vis, "material", None) is not None:
                color = tuple(np.asarray(vis.material.main_color, float)[:4] / 255.0)
            elif vis is not None and vis.kind in ("face", "vertex"):
                cols = vis.face_colors if vis.kind == "face" else vis.vertex_colors
                color = tuple(np.asarray(cols, float).mean(axis=0)[:4] / 255.0)
        except (AttributeError, ValueError, TypeError):
            color = None
        out.append((v, np.asarray(g.faces, np.int64), color))
    if not out:
        raise ValueError("no triangles")
    return out


def _urdf_materials(root) -> dict[str, tuple]:
    mats = {}
    for m in root.findall("material"):
        c = m.find("color")
        if m.get("name") and c is not None and c.get("rgba"):
            mats[m.get("name")] = tuple(_floats(c.get("rgba"), 4, (0.6, 0.6, 0.6, 1)))
    return mats


def _visual_color(vis, mats) -> tuple | None:
    m = vis.find("material")
    if m is None:
        return None
    c = m.find("color")
    if c is not None and c.get("rgba"):
        return tuple(_floats(c.get("rgba"), 4, (0.6, 0.6, 0.6, 1)))
    return mats.get(m.get("name"))


def urdf_shapes(model, urdf_path, max_triangles: int = 60000) -> Shapes:
    """The URDF's visuals as shapes on the model's bodies, sticks for the bodies without one (module doc)."""
    from defusedxml import ElementTree as DET

    urdf_path = Path(urdf_path)
    try:
        root = DET.parse(str(urdf_path)).getroot()
    except (OSError, DET.ParseError, ValueError) as exc:  # defusedxml refusals are ValueErrors
        out = Shapes(stick_shapes(model))
        out.notes.append(f"{urdf_path}: cannot read its visuals ({type(exc).__name__}); links drawn as capsules")
        return out
    mats = _urdf_materials(root)
    names = set(model.frame_names)
    shapes: list[Shape] = []
    notes: list[str] = []
    drawn: set[int] = set()
    missing: list[str] = []
    cache: dict[Path, list] = {}
    for link in root.findall("link"):
        lname = link.get("name")
        if lname not in names:
            continue
        body, offset = model.frame(lname)
        for vis in link.findall("visual"):
            geo = vis.find("geometry")
            if geo is None or len(geo) == 0:
                continue
            try:
                pose = offset @ _origin(vis)
                color = _visual_color(vis, mats)
                el = geo[0]
                if el.tag == "mesh":
                    fname = el.get("filename") or ""
                    path = resolve_mesh(fname, urdf_path.parent)
                    if path is None:
                        missing.append(f"{lname}: {fname} not found")
                        continue
                    scale = _floats(el.get("scale"), 3, (1, 1, 1))
                    if path not in cache:
                        cache[path] = _load_mesh(path)
                    for v, f, c in cache[path]:
                        shapes.append(Shape(body, "mesh", pose, (), color or c or LINK_COLOR,
                                            (v * scale).astype(np.float32), f, name=lname))
                elif el.tag == "box":
                    shapes.append(Shape(body, "box", pose, tuple(_floats(el.get("size"), 3, (0.1,) * 3)),
                                        color or LINK_COLOR, name=lname))
                elif el.tag == "cylinder":
                    r, length = float(el.get("radius", 0.05)), float(el.get("length", 0.1))
                    shapes.append(Shape(body, "cylinder", pose, (r, length), color or LINK_COLOR, name=lname))
                elif el.tag == "sphere":
                    shapes.append(Shape(body, "sphere", pose, (float(el.get("radius", 0.05)),),
                                        color or LINK_COLOR, name=lname))
                else:
                    missing.append(f"{lname}: <{el.tag}> is not a URDF geometry")
                    continue
                drawn.add(body)
            except (ValueError, TypeError, OSError, IndexError, KeyError, FfsmError) as exc:
                missing.append(f"{lname}: {type(exc).__name__}: {str(exc)[:80]}")
    bare = [i for i in range(len(model.bodies)) if i not in drawn]
    shapes += stick_shapes(model, bare)
    if missing:
        notes.append(f"{urdf_path.name}: {len(missing)} visual(s) not drawn (" + "; ".join(missing[:3])
                     + ("; …" if len(missing) > 3 else "") + ")")
    if bare and drawn:
        notes.append("no URDF visual for " + ", ".join(model.bodies[i].name for i in bare)
                     + ": drawn as capsules" + (" (the base as the box of its inertia)" if 0 in bare else ""))
    elif not drawn:
        notes.append(f"{urdf_path.name}: no visual that loads; links drawn as capsules along the joints")
    out = Shapes(shapes, notes, "urdf" if drawn else "sticks")
    thin_meshes(out, max_triangles)
    return out


def cluster_vertices(v: np.ndarray, f: np.ndarray, cell: float) -> tuple[np.ndarray, np.ndarray]:
    """Vertex clustering: vertices in one grid cell of side ``cell`` merge into their mean; triangles that
    collapse (two corners in one cell) are dropped."""
    key = np.floor(v / cell).astype(np.int64)
    _, inv = np.unique(key, axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    count = np.bincount(inv)
    nv = np.zeros((count.size, 3))
    np.add.at(nv, inv, v)
    nv /= count[:, None]
    nf = inv[f]
    keep = (nf[:, 0] != nf[:, 1]) & (nf[:, 1] != nf[:, 2]) & (nf[:, 0] != nf[:, 2])
    nf = nf[keep]
    used = np.unique(nf)
    remap = np.full(count.size, -1, np.int64)
    remap[used] = np.arange(used.size)
    return nv[used].astype(np.float32), remap[nf]


def thin_meshes(shapes: Shapes, max_triangles: int) -> None:
    """Cluster every mesh with one cell size, growing it until the meshes total ≤ ``max_triangles``."""
    meshes = [s for s in shapes.shapes if s.kind == "mesh"]
    total = sum(len(s.faces) for s in meshes)
    if total <= max_triangles or not meshes:
        return
    span = max(float(np.ptp(s.vertices, axis=0).max()) for s in meshes)
    cell = span / 400.0
    originals = [(s.vertices, s.faces) for s in meshes]
    for _ in range(30):
        out = [cluster_vertices(v.astype(float), f, cell) for v, f in originals]
        if sum(len(f) for _, f in out) <= max_triangles:
            break
        cell *= 1.3
    for s, (v, f) in zip(meshes, out, strict=True):
        s.vertices, s.faces = v, f
    shapes.notes.append(f"meshes thinned for display from {total} to {sum(len(f) for _, f in out)} triangles "
                        f"(vertex clustering, {1000 * cell:.2g} mm cells)")


__all__ = ["Shape", "Shapes", "stick_shapes", "urdf_shapes", "resolve_mesh", "base_box", "model_scale",
           "cluster_vertices", "thin_meshes"]
