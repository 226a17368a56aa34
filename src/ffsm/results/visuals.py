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
    #: mesh files of the URDF's visuals: where they were found → how many, and where they were not → how many
    found: dict[str, int] = field(default_factory=dict)
    missing: dict[str, int] = field(default_factory=dict)
    urdf: str = ""

    @property
    def triangles(self) -> int:
        return sum(len(s.faces) for s in self.shapes if s.faces is not None)

    def mesh_summary(self) -> str | None:
        """One line: how many of the URDF's mesh files were found, where, and where the others were looked for
        (None when the URDF names no mesh)."""
        n_found, n_missing = sum(self.found.values()), sum(self.missing.values())
        if not n_found + n_missing:
            return None
        parts = [f"{n} in {where}" for where, n in self.found.items()]
        parts += [f"{n} not found ({where}" + (": looked in " + ", ".join(PACKAGE_SEARCH) + "; pass --package-path "
                                                 "DIR" + _how_to_get(where) if where.startswith("package://") else "")
                  + ")" for where, n in self.missing.items()]
        return f"{self.urdf}: meshes: {n_found} of {n_found + n_missing} files found: " + "; ".join(parts)


#: the ROS packages whose meshes the shipped scenarios' URDFs name, and how a user who installed only ffsm gets them
#: (an extra of pyproject.toml)
MESH_PACKAGES = {"example-robot-data": "pip install 'ffsm[view]' installs example-robot-data, which ships them"}


def _how_to_get(where: str) -> str:
    """``; HOW`` for a missing ``package://PKG`` that :data:`MESH_PACKAGES` knows, else nothing."""
    how = MESH_PACKAGES.get(where.removeprefix("package://"))
    return f", or {how}" if how else ""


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


def box_sides(mass: float, moments) -> np.ndarray | None:
    """The sides of the uniform box of ``mass`` whose principal moments are ``moments``:
    side_i² = 6 (I_j + I_k − I_i)/m; None where that has no solution (a moment above the others' sum)."""
    moments = np.asarray(moments, float)
    sides2 = 6.0 * (moments.sum() - 2.0 * moments) / mass if mass > 0 else -np.ones(3)
    return np.sqrt(sides2) if np.all(sides2 > 0) and np.all(np.isfinite(sides2)) else None


def base_box(model) -> tuple[np.ndarray, np.ndarray]:
    """(centre, half-sides) of the base drawn as a box in its frame: the uniform box of its mass and principal
    moments (:func:`box_sides`); a cube reaching the joints on the base if that has no solution."""
    b = model.bodies[0]
    sides = box_sides(b.mass, np.diag(np.asarray(b.inertia, float)))
    if sides is not None:
        half = 0.5 * sides
    else:
        reach = [np.linalg.norm(c.placement[:3, 3]) for c in model.bodies[1:] if c.parent == 0]
        half = np.full(3, max(reach + [0.25]))
    return np.asarray(b.com, float), half


def inertia_box(mass: float, com, inertia) -> tuple[np.ndarray, tuple[float, ...]]:
    """(pose, sides) of the uniform box with a body's mass and inertia (about its CoM ``com``, in its frame): centred
    at the CoM, along the principal axes (a right-handed frame), sides from :func:`box_sides`; a cube of the
    radius of gyration's size where the moments have no box."""
    I = np.asarray(inertia, float).reshape(3, 3)
    moments, axes = np.linalg.eigh(0.5 * (I + I.T))
    if np.linalg.det(axes) < 0:
        axes[:, 2] = -axes[:, 2]
    sides = box_sides(mass, moments)
    if sides is None:
        sides = np.full(3, 2.0 * np.sqrt(max(float(moments.mean()), 1e-12) / max(mass, 1e-12)))
    g = np.eye(4)
    g[:3, :3], g[:3, 3] = axes, np.asarray(com, float)
    return g, tuple(float(x) for x in sides)


def stick_shapes(model, bodies=None, mount: np.ndarray | None = None) -> list[Shape]:
    """Capsules from each body's joint to its child joints and tools, and a cylinder along each joint axis.

    ``bodies``: only these body indices (default: all). Body 0 (the base) is the box
    of :func:`base_box` and capsules from its centre to the joints on it — through
    ``mount``, the pose of the arm's root link in the base frame, when the arm was
    mounted on the base (a pedestal from the satellite to the arm, then the arm's
    base link to its first joint).
    """
    scale = model_scale(model)
    r = 0.06 * scale
    want = set(range(len(model.bodies))) if bodies is None else set(bodies)
    shapes: list[Shape] = []
    if 0 in want:
        shapes += base_shapes(model, mount, links=True)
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
            shapes.append(_capsule(i, np.zeros(3), p, r, b.name))
        shapes.append(Shape(i, "cylinder", _z_pose(np.zeros(3), b.axis), (1.6 * r, 2.2 * r), JOINT_COLOR,
                            name=b.joint_name or b.name))
    return shapes


def _capsule(body: int, a, b, r: float, name: str) -> Shape:
    return Shape(body, "capsule", _axis_pose(a, b), (r, float(np.linalg.norm(np.subtract(b, a)))), LINK_COLOR,
                 name=name)


def base_shapes(model, mount: np.ndarray | None = None, *, links: bool) -> list[Shape]:
    """The base drawn without a visual of its own: the box of :func:`base_box`, a pedestal (capsule) from its
    centre to ``mount`` (the arm's root link, when mounted), and with ``links`` capsules on from there (or from
    the centre) to each joint on the base."""
    r = 0.06 * model_scale(model)
    centre, half = base_box(model)
    g = np.eye(4)
    g[:3, 3] = centre
    name = model.bodies[0].name
    shapes = [Shape(0, "box", g, tuple(2.0 * half), BASE_COLOR, name=name)]
    start = centre
    if mount is not None and np.linalg.norm(mount[:3, 3] - centre) > 1e-9:
        shapes.append(_capsule(0, centre, mount[:3, 3], 1.5 * r, name + " mount"))
        start = mount[:3, 3]
    if links:
        for c in model.bodies[1:]:
            if c.parent == 0 and np.linalg.norm(c.placement[:3, 3] - start) > 1e-9:
                shapes.append(_capsule(0, start, c.placement[:3, 3], r, name + " to " + (c.joint_name or c.name)))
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


def _python_share(pkg: str) -> list[Path]:
    """``share/PKG`` folders that installed Python distributions carry (example-robot-data installs its robots
    as ``cmeel.prefix/share/example-robot-data`` in site-packages)."""
    import sys
    from importlib import metadata

    found: list[Path] = []
    for name in dict.fromkeys((pkg, pkg.replace("-", "_"), pkg.replace("_", "-"))):
        try:
            dist = metadata.distribution(name)
        except (metadata.PackageNotFoundError, ValueError):
            continue
        for f in dist.files or ():
            parts = f.parts
            for i in range(len(parts) - 1):
                if parts[i] == "share" and parts[i + 1] == pkg:
                    found.append(Path(dist.locate_file(Path(*parts[: i + 2]))))
                    break
            if found:
                break
    for site in sys.path:
        if site:
            found.append(Path(site) / "cmeel.prefix" / "share" / pkg)
    return list(dict.fromkeys(found))


def _env_paths(var: str) -> list[Path]:
    return [Path(x) for x in os.environ.get(var, "").split(os.pathsep) if x]


def _in_root(root: Path, pkg: str, depth: int) -> Path | None:
    """The folder of package ``pkg`` in ``root``: ``root`` itself (named ``pkg``), ``root/pkg``,
    ``root/share/pkg``, or (down to ``depth`` levels, as ROS_PACKAGE_PATH is crawled) a folder named ``pkg``."""
    for cand in ((root if root.name == pkg else None), root / pkg, root / "share" / pkg):
        if cand is not None and cand.is_dir():
            return cand
    if depth > 0 and root.is_dir():
        try:
            subs = sorted(d for d in root.iterdir() if d.is_dir() and not d.name.startswith("."))
        except OSError:
            return None
        for d in subs[:200]:
            hit = _in_root(d, pkg, depth - 1)
            if hit is not None:
                return hit
    return None


#: where ``package://`` is looked for, in this order (the words the printed summary uses)
PACKAGE_SEARCH = ("--package-path", "ROS_PACKAGE_PATH", "AMENT_PREFIX_PATH", "CMAKE_PREFIX_PATH",
                  "installed Python packages", "the folders above the URDF")


def find_package(pkg: str, urdf_dir: Path, package_path=()) -> tuple[Path, str] | None:
    """(folder of ROS package ``pkg``, where it was found) or None, searched as ROS users expect
    (:data:`PACKAGE_SEARCH`): the folders given (``--package-path``), ROS_PACKAGE_PATH (each entry a
    package, or a folder of packages crawled 2 levels down), AMENT_PREFIX_PATH and CMAKE_PREFIX_PATH (prefixes:
    ``share/PKG``), an installed Python distribution's ``share/PKG``, and the URDF's folder and those above it."""
    urdf_dir = Path(urdf_dir).resolve()
    groups = [(PACKAGE_SEARCH[0], [Path(x) for x in package_path], 2),
              (PACKAGE_SEARCH[1], _env_paths("ROS_PACKAGE_PATH"), 2),
              (PACKAGE_SEARCH[2], _env_paths("AMENT_PREFIX_PATH"), 0),
              (PACKAGE_SEARCH[3], _env_paths("CMAKE_PREFIX_PATH"), 0),
              (PACKAGE_SEARCH[4], _python_share(pkg), 0),
              (PACKAGE_SEARCH[5], [urdf_dir, *urdf_dir.parents], 0)]
    for how, roots, depth in groups:
        for root in roots:
            hit = _in_root(root, pkg, depth)
            if hit is not None:
                return hit, how
    return None


def locate_mesh(filename: str, urdf_dir: Path, package_path=()) -> tuple[Path | None, str]:
    """(the file a URDF mesh ``filename`` names or None, where it was looked for or found): ``package://PKG/rest``
    (:func:`find_package`), ``file://``, absolute, or relative to the URDF's folder."""
    urdf_dir = Path(urdf_dir)
    if filename.startswith("package://"):
        pkg, _, rest = filename[len("package://"):].partition("/")
        if pkg in ("", ".", "..") or "\\" in pkg:
            return None, f"package://{pkg} (not a package's name)"
        hit = find_package(pkg, urdf_dir, package_path)
        if hit is None:
            return None, f"package://{pkg}"
        root, how = hit
        cand = root / rest
        if not cand.resolve().is_relative_to(root.resolve()):  # package://PKG/../..: never out of the package
            return None, f"package://{pkg} → {root} ({how}; a path that leaves the package is not followed)"
        return (cand if cand.is_file() else None), f"package://{pkg} → {root} ({how})"
    if filename.startswith("file://"):
        filename = filename[len("file://"):]
    p = Path(filename)
    where = "absolute paths" if p.is_absolute() else f"relative to {urdf_dir}"
    p = p if p.is_absolute() else urdf_dir / p
    return (p if p.is_file() else None), where


def resolve_mesh(filename: str, urdf_dir: Path, package_path=()) -> Path | None:
    """The file a URDF mesh ``filename`` names, or None if it is not found (:func:`locate_mesh`)."""
    return locate_mesh(filename, urdf_dir, package_path)[0]


def _load_mesh(path: Path) -> list[tuple[np.ndarray, np.ndarray, tuple | None]]:
    """[(vertices, faces, RGBA or None)] of a mesh file, in the file's own frame and units (metres)."""
    import logging

    import trimesh

    from .._files import BINARY_LIMIT, checked

    logging.getLogger("trimesh").setLevel(logging.ERROR)
    checked(path, "a mesh file", BINARY_LIMIT)
    try:
        scene = trimesh.load(str(path), force="scene")
        nodes = list(scene.graph.nodes_geometry)
    except Exception as exc:  # noqa: BLE001 (the reader's own failure on any file: a type it does not know, a
        # reader module missing, bytes it cannot parse). The link falls back to a capsule; the note names the
        # error's type only, never its text, which may quote the file (a page is shared)
        raise ValueError(f"{path.name}: not a mesh trimesh reads ({type(exc).__name__})") from None
    out = []
    for node in nodes:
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


def _root_link(root) -> str | None:
    children = {j.find("child").get("link") for j in root.findall("joint") if j.find("child") is not None}
    return next((ln.get("name") for ln in root.findall("link") if ln.get("name") not in children), None)


def urdf_shapes(model, urdf_path, max_triangles: int = 60000, *, package_path=(), meshes: bool = True) -> Shapes:
    """The URDF's visuals as shapes on the model's bodies, sticks for the bodies without one (module doc).

    ``package_path``: folders searched first for ``package://`` (:func:`find_package`); ``meshes=False``: mesh
    visuals are not loaded (capsules instead). The base is drawn as the box of its inertia unless its own link
    has a visual, with a pedestal to the arm's root link when the arm was mounted on it (:func:`base_shapes`).
    """
    from defusedxml import ElementTree as DET

    urdf_path = Path(urdf_path)
    try:
        root = DET.parse(str(urdf_path)).getroot()
    except (OSError, DET.ParseError, ValueError) as exc:  # defusedxml refusals are ValueErrors
        out = Shapes(stick_shapes(model), urdf=urdf_path.name)
        out.notes.append(f"{urdf_path}: cannot read its visuals ({type(exc).__name__}); links drawn as capsules")
        return out
    mats = _urdf_materials(root)
    names = set(model.frame_names)
    shapes: list[Shape] = []
    notes: list[str] = []
    drawn: set[int] = set()
    base_own = False  # a visual on the base's own link (not on a link merged into it)
    missing: list[str] = []
    cache: dict[Path, list] = {}
    found: dict[str, int] = {}
    lost: dict[str, int] = {}
    seen: set[str] = set()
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
                    if not meshes:
                        continue
                    fname = el.get("filename") or ""
                    path, where = locate_mesh(fname, urdf_path.parent, package_path)
                    if fname not in seen:
                        seen.add(fname)
                        book = found if path is not None else lost
                        book[where] = book.get(where, 0) + 1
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
                base_own |= lname == model.bodies[0].name
            except (ValueError, TypeError, OSError, IndexError, KeyError, FfsmError) as exc:
                missing.append(f"{lname}: {type(exc).__name__}: {str(exc)[:80]}")
    # the arm's root link, when it is not the base's own link (the arm was mounted on a satellite)
    top = _root_link(root)
    mount = model.frame(top)[1] if top in names and top != model.bodies[0].name and model.frame(top)[0] == 0 \
        else None
    bare = [i for i in range(len(model.bodies)) if i not in drawn]
    shapes += stick_shapes(model, bare, mount)
    if 0 in drawn and not base_own:  # what is on the base is the arm's base link: the satellite still shows
        shapes += base_shapes(model, mount, links=False)
    if missing:
        notes.append(f"{urdf_path.name}: {len(missing)} visual(s) not drawn (" + "; ".join(missing[:3])
                     + ("; …" if len(missing) > 3 else "") + ")")
    if not meshes:
        notes.append(f"{urdf_path.name}: meshes not loaded (--no-meshes); links drawn as capsules along the joints")
    elif bare and drawn:
        notes.append("no URDF visual for " + ", ".join(model.bodies[i].name for i in bare)
                     + ": drawn as capsules" + (" (the base as the box of its inertia)" if 0 in bare else ""))
    elif not drawn:
        notes.append(f"{urdf_path.name}: no visual that loads; links drawn as capsules along the joints")
    out = Shapes(shapes, notes, "urdf" if drawn else "sticks", found, lost, urdf_path.name)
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


__all__ = ["Shape", "Shapes", "stick_shapes", "base_shapes", "urdf_shapes", "resolve_mesh", "locate_mesh",
           "find_package", "base_box", "box_sides", "inertia_box", "model_scale", "cluster_vertices", "thin_meshes",
           "PACKAGE_SEARCH"]
