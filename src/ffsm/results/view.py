"""The 3-D replay of a run as one self-contained HTML page (``ffsm view``), and the page shell of the reports.

The page carries everything it shows: three.js (bundled from its npm package at the
version pinned in ``js/package.json``, package data ``assets/three.min.js``), the
replay script ``assets/viewer.js`` and the run's data as JSON with base64-encoded
float32 arrays. A Content-Security-Policy allows nothing but the page's own scripts (by
their SHA-256 hashes: a script that escaping let into the page would not run), inline
styles and ``data:`` images, so the page fetches nothing, from the network or from disk.

What is replayed, per display frame (the logged samples thinned to at most
``rate`` frames per second of run and ``max_frames`` in all): the pose of every
body of the model (``frame_pose`` of its link frame, THEORY §2), the logged tool
pose, the desired pose and, for a run that captured a target, the target's pose
(:mod:`ffsm.results.target`: free before t_c, fixed to the tool after; t_c is marked
on the time bar and the plot), and the arrows from the base: the wheels' momentum (THEORY §12c) and the
thrusters' force and torque (§12d), in the inertial frame. The paths (tool, desired, base CoM) and the error with
its funnel (THEORY §7) are thinned to ``plot_points`` samples.

Poses are [p (3), quaternion (x, y, z, w)] in float32, the order three.js's
``Quaternion.set(x, y, z, w)`` reads (the page decodes them as such).
"""

from __future__ import annotations

import base64
import html
import json
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import xarray as xr

from .io import atomic_path
from .metrics import funnel_rho_inf, thrust_record, wheel_momentum_base, wheel_record
from .target import captured_target, target_poses
from .visuals import Shape, Shapes, base_box, inertia_box, model_scale

#: the captured target's colour (RGBA)
TARGET_COLOR = (0.85, 0.33, 0.1, 1.0)

ASSETS = Path(__file__).parent / "assets"

#: nothing but what is inline in the page: no fetch, image, font or script from anywhere else; the scripts are
#: named by their hashes (:func:`csp`), never allowed as "any inline script"
CSP = ("default-src 'none'; script-src {scripts}; style-src 'unsafe-inline'; img-src data:; "
       "base-uri 'none'; form-action 'none'")


def csp(scripts: Sequence[str]) -> str:
    """The page's Content-Security-Policy: :data:`CSP` allowing exactly these scripts (their SHA-256 hashes)."""
    import hashlib

    hashes = [f"'sha256-{base64.b64encode(hashlib.sha256(s.encode('utf-8')).digest()).decode('ascii')}'"
              for s in dict.fromkeys(scripts)]
    return CSP.format(scripts=" ".join(hashes) or "'none'")


def asset(name: str) -> str:
    return (ASSETS / name).read_text(encoding="utf-8")


def _b64(a, dtype: str) -> str:
    return base64.b64encode(np.ascontiguousarray(a, dtype=dtype).tobytes()).decode("ascii")


def _thin(n: int, most: int) -> np.ndarray:
    return np.unique(np.round(np.linspace(0, n - 1, min(n, most))).astype(int)) if n else np.zeros(0, int)


def display_rows(t: np.ndarray, max_frames: int = 1000, rate: float = 50.0) -> np.ndarray:
    """Indices of the logged samples shown as frames: evenly spaced in time, at most ``rate`` per second of run
    and ``max_frames`` in all (the first and the last sample always)."""
    if t.size == 0:
        return np.zeros(0, int)
    span = float(t[-1] - t[0])
    n = int(min(max_frames, t.size, max(2, np.ceil(span * rate) + 1)))
    return _thin(t.size, n)


def _quat(R: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(R).as_quat()  # (x, y, z, w)


def _pose7(g: np.ndarray) -> np.ndarray:
    """[p, quat xyzw] of 4×4 poses (…, 4, 4)."""
    return np.concatenate([g[..., :3, 3], _quat(g[..., :3, :3].reshape(-1, 3, 3)).reshape(*g.shape[:-2], 4)],
                          axis=-1)


def _shape_json(s) -> dict:
    d = {"body": int(s.body), "kind": s.kind, "pose": [float(x) for x in np.asarray(s.pose).T.ravel()],
         "size": [float(x) for x in s.size], "color": [float(x) for x in s.color], "name": s.name}
    if s.kind == "mesh":
        big = int(s.faces.max(initial=0)) >= 65535
        d.update(vertices=_b64(s.vertices, "<f4"), faces=_b64(s.faces, "<u4" if big else "<u2"), index32=big)
    return d


#: the colours (RGBA) of the arrows from the base: the wheels' momentum, the thrusters' force and their torque
WHEEL_MOMENTUM_COLOR = (0.85, 0.45, 0.05, 1.0)
THRUST_FORCE_COLOR = (0.55, 0.2, 0.8, 1.0)
THRUST_TORQUE_COLOR = (0.0, 0.6, 0.55, 1.0)


def _to_inertial(ds: xr.Dataset, v: np.ndarray) -> np.ndarray:
    """Base-frame vectors, one row per logged sample, turned into the inertial frame by the logged base attitude."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_quat(np.asarray(ds["q"].values[:, 3:7], float)).apply(v)  # x, y, z, w: scalar last


def wheel_momentum(ds: xr.Dataset) -> np.ndarray | None:
    """The wheels' angular momentum relative to the base, h_w = Σ_i J_i φ̇_i a_i (THEORY §12c), in the inertial
    frame, one row per sample; None for a run without wheels (or whose record of them is not readable)."""
    try:
        w = wheel_record(ds)
        h = None if w is None else wheel_momentum_base(ds, w)
    except (ValueError, SyntaxError, KeyError, TypeError):
        return None
    if h is None or h.ndim != 2 or h.shape[1] != 3:
        return None
    return _to_inertial(ds, h)


def thrust_inertial(ds: xr.Dataset) -> tuple[np.ndarray, np.ndarray, dict] | None:
    """The thrusters' force f and torque n (THEORY §12d: W = [f; n] held over each sample, logged in the base
    frame) in the inertial frame, one row per sample each, with the run's :func:`thrust_record`; None for a run
    without thrusters (or whose record of them is not readable)."""
    try:
        rec = thrust_record(ds)
    except (ValueError, SyntaxError, KeyError, TypeError):
        return None
    if rec is None or "thrust" not in ds:
        return None
    W = np.asarray(ds["thrust"].values, float)
    if W.ndim != 2 or W.shape[1] != 6:
        return None
    return _to_inertial(ds, W[:, :3]), _to_inertial(ds, W[:, 3:]), rec


def _arrow(name: str, color, v: np.ndarray, rows: np.ndarray, length: float, unit: str,
           offset=(0.0, 0.0, 0.0)) -> tuple[dict | None, float]:
    """One arrow from the base (``offset`` from its origin, base frame): the vectors ``v`` (inertial, one row per
    logged sample) at the frames ``rows``, scaled so that the longest over the run is ``length`` m; with its peak
    (None and 0 when the vectors are all zero)."""
    peak = float(np.max(np.linalg.norm(v, axis=1))) if v.size else 0.0
    if not peak > 0.0:
        return None, 0.0
    return {"name": name, "color": list(color), "peak": peak, "unit": unit, "scale": peak / length,
            "label": f"{name}: 1 m = {peak / length:.3g} {unit}", "offset": [float(x) for x in offset],
            "vectors": _b64(v[rows] * (length / peak), "<f4")}, peak


def _arrows(ds: xr.Dataset, rows: np.ndarray, length: float, com=None) -> tuple[list[dict], list[str]]:
    """The arrows the replay draws from the base — the wheels' momentum (from its origin), the thrusters' force and
    torque (from its CoM ``com``, base frame, where the force acts; the origin without a model) — each scaled so
    that its longest is ``length`` m, and the notes that say what they are."""
    arrows, notes = [], []
    h = wheel_momentum(ds)
    if h is not None:
        a, peak = _arrow("wheel momentum", WHEEL_MOMENTUM_COLOR, h, rows, length, "N m s")
        arrows += [a] if a else []
        notes.append(f"the orange arrow from the base is the wheels' angular momentum h_w (inertial frame; its "
                     f"longest, {peak:.3g} N m s, drawn {length:.3g} m long)" if a else "the wheels never spin")
    thr = thrust_inertial(ds)
    if thr is not None:
        f, n, rec = thr
        at = "the base's CoM" if com is not None else "the base's origin (no model to place its CoM)"
        off = np.zeros(3) if com is None else np.asarray(com, float)
        fa, fp = _arrow("thrust force", THRUST_FORCE_COLOR, f, rows, length, "N", off)
        na, npk = _arrow("thrust torque", THRUST_TORQUE_COLOR, n, rows, length, "N m", off)
        arrows += [x for x in (fa, na) if x]
        fuel = (f"fuel: thrust_impulse {rec['thrust_impulse']:.3g} N s, thrust_angular_impulse "
                f"{rec['thrust_angular_impulse']:.3g} N m s")
        drawn = [f"the purple arrow is their force f (1 m = {fa['scale']:.3g} N; its largest {fp:.3g} N)"
                 if fa else "their force never fires",
                 f"the teal arrow their torque n (1 m = {na['scale']:.3g} N m; its largest {npk:.3g} N m)"
                 if na else "their torque never fires"]
        notes.append(f"the thrusters (THEORY §12d), drawn from {at} in the inertial frame: " + "; ".join(drawn)
                     + f"; {fuel}" if fa or na else f"the thrusters never fire ({fuel})")
    return arrows, notes


def replay_payload(ds: xr.Dataset, model=None, shapes: Shapes | None = None, *,
                   desired_rotation: Callable[[np.ndarray], np.ndarray] | None = None, notes: Sequence[str] = (),
                   title: str | None = None, subtitle: str | None = None, max_frames: int = 1000,
                   rate: float = 50.0, plot_points: int = 1500, speed: float = 1.0) -> dict:
    """The data of one replay (what ``viewer.js`` mounts).

    ``model`` is the model the logged q belongs to (the plant), ``shapes`` what to
    draw on its bodies; without a model only the base (from q) and the tool are
    drawn, joined by a stick. ``desired_rotation(times)`` gives the desired attitudes (n×3×3)
    (the result logs only the desired position); without it the desired frame is
    not drawn, only the desired path.
    """
    from ..algorithms import frame_pose

    t = np.asarray(ds["time"].values, float)
    if t.size == 0:
        raise ValueError("the result has no samples")
    notes = list(notes)
    q = ds["q"].values
    if model is not None and q.shape[1] != model.nq:
        notes.append(f"the model has {model.nq} coordinates but the result {q.shape[1]}: drawn without it")
        model, shapes = None, None
    rows = display_rows(t, max_frames, rate)
    tool = np.concatenate([ds["tool_position"].values[rows], ds["tool_quaternion"].values[rows]], axis=1)
    if model is not None:
        names = model.body_names
        g = np.array([[frame_pose(model, q[r], name) for name in names] for r in rows])
        body = _pose7(g)
        scale = model_scale(model)
        base_axes = 1.4 * float(np.max(base_box(model)[1]))
    else:
        names = ["base"]
        body = q[rows, None, :7]
        reach = np.linalg.norm(ds["tool_position"].values[rows] - q[rows, :3], axis=1)
        scale = 0.25 * float(np.mean(reach)) if reach.size and np.mean(reach) > 0 else 0.5
        base_axes = 0.6 * scale
    desired = None
    pd = ds["desired_position"].values if "desired_position" in ds else None
    if pd is not None and desired_rotation is not None:
        R = np.asarray(desired_rotation(t[rows]), float).reshape(rows.size, 3, 3)
        desired = np.concatenate([pd[rows], _quat(R)], axis=1)
    events, target = [], None
    if ds.attrs.get("capture_status") == "not reached":
        # the target's approach is integrated back from its state at the grasp (THEORY §12a): no grasp, no path
        notes.append(f"the target is not drawn: the run ended at t = {float(t[-1]) if t.size else 0.0:.3g} s, "
                     f"before its capture at t_c = {float(ds.attrs.get('capture_time', float('nan'))):.3g} s, and "
                     "its approach is known from its state at the grasp (rerun with a longer --horizon)")
    if ds.attrs.get("capture_status") == "done":
        events.append({"t": float(ds.attrs["capture_time"]), "label": "t_c"})
        cap = captured_target(ds) if model is not None else None
        if cap is None:
            notes.append("the captured target is not drawn: " + ("no model to fix it to" if model is None else
                                                                 "the result does not record it"))
        else:
            box_pose, sides = inertia_box(cap.mass, cap.com, cap.inertia)
            target = {"name": "target", "t_c": cap.time,
                      "pose": _b64(_pose7(target_poses(ds, model, rows, cap)), "<f4"),
                      "shapes": [_shape_json(Shape(0, "box", box_pose, sides, TARGET_COLOR, name="target"))],
                      "axes": 0.6 * float(max(sides))}
            notes.append(f"the target ({cap.mass:.3g} kg, drawn as the box of its inertia) drifts free until "
                         f"t_c = {cap.time:.3g} s (its momentum as recorded, THEORY §12a), then moves with "
                         f"the {cap.frame}")
    # as long as the base's axes: out of its box
    arrows, arrow_notes = _arrows(ds, rows, base_axes, None if model is None else model.bodies[0].com)
    notes.extend(arrow_notes)
    prow = _thin(t.size, plot_points)
    tool_path = ds["tool_position"].values[prow]
    des_path = pd[prow] if pd is not None else tool_path[:0]
    moving = np.concatenate([body[:, :, :3].reshape(-1, 3), tool_path, des_path])
    span = np.ptp(moving, axis=0) if moving.size else np.ones(3)
    planar = bool(span[2] <= 1e-6 * max(float(span[:2].max()), 1e-9))
    plot = None
    if "e" in ds and "rho_upper" in ds:
        comps = [str(c) for c in ds["component"].values]
        plot = {"components": comps, "units": ["rad" if c.startswith("r") else "m" for c in comps],
                "t": _b64(t[prow], "<f4"), "e": _b64(ds["e"].values[prow], "<f4"),
                "lower": _b64(ds["rho_lower"].values[prow], "<f4"), "upper": _b64(ds["rho_upper"].values[prow], "<f4"),
                "rho_inf": [float(x) for x in funnel_rho_inf(ds)]}
    a = ds.attrs
    if title is None:
        title = " / ".join(str(x) for x in (a.get("case"), a.get("controller")) if x)
    if subtitle is None:
        status = str(a.get("status", "ok"))
        if "violation_time" in a:
            status += f" at t = {float(a['violation_time']):.3f} s ({a.get('violation_component')})"
        subtitle = f"{status}; {t.size} samples from {t[0]:.2f} to {t[-1]:.2f} s, {rows.size} frames shown; " \
                   f"ffsm {a.get('ffsm_version', '?')}"
    return {
        "title": title, "subtitle": subtitle, "notes": notes, "scale": scale, "base_axes": base_axes,
        "speed": speed, "body_names": names, "stick": model is None,
        "view": [0.25, -0.75, 1.6] if planar else [1.3, -1.7, 0.9],
        "frames": {"count": int(rows.size), "bodies": len(names), "t": _b64(t[rows], "<f4"),
                   "body_pose": _b64(body, "<f4"), "tool_pose": _b64(tool, "<f4"),
                   "desired_pose": None if desired is None else _b64(desired, "<f4")},
        "paths": {"t": _b64(t[prow], "<f4"), "tool": _b64(tool_path, "<f4"), "desired": _b64(des_path, "<f4"),
                  "base": _b64(q[prow, :3], "<f4")},
        "plot": plot, "events": events, "target": target, "arrows": arrows,
        "shapes": [_shape_json(s) for s in (shapes.shapes if shapes is not None and model is not None else [])],
    }


def _json_script(element_id: str, payload: dict) -> str:
    # no "<" at all in the element's text: neither "</script" nor "<!--" can end or bend it
    text = json.dumps(payload, separators=(",", ":"), allow_nan=False).replace("<", "\\u003c")
    return f'<script type="application/json" id="{element_id}">{text}</script>'


def replay_block(element_id: str, payload: dict, *, open_: bool = True, summary: str | None = None) -> str:
    """HTML of one replay: its host element and its data; inside a ``<details>`` when ``summary`` is given
    (mounted when first opened)."""
    data = _json_script(element_id, payload)
    if summary is None:
        return f'<div data-replay="{element_id}"><div class="fv-host"></div></div>{data}'
    return (f'<details data-replay="{element_id}"{" open" if open_ else ""}><summary>{html.escape(summary)}'
            f'</summary><div class="fv-host"></div></details>{data}')


def page(title: str, body: str, *, replays: bool = True, scripts: Sequence[str] = (), body_class: str = "") -> str:
    """A whole self-contained page: ``body`` (HTML) in the page style, with the replay scripts when asked."""
    js = [asset("three.min.js"), asset("viewer.js")] if replays else []
    js += list(scripts)
    if replays:
        js.append("window.FfsmViewer.mountAll();")
    tags = "".join(f"<script>{s}</script>" for s in js)
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<meta http-equiv=\"Content-Security-Policy\" content=\"{csp(js)}\">"
            "<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">"
            f"<title>{html.escape(title)}</title><style>{asset('style.css')}</style></head>"
            f"<body class=\"{body_class}\"><main class=\"page\">{body}</main>{tags}</body></html>\n")


def view_html(payload: dict) -> str:
    """The page of ``ffsm view``: one replay filling the window."""
    return page(f"ffsm replay: {payload['title']}", replay_block("ffsm-replay-0", payload), body_class="view")


def write_view(payload: dict, path) -> Path:
    """Write :func:`view_html` of a payload at ``path`` (atomically); return the path."""
    path = Path(path)
    with atomic_path(path) as tmp:
        Path(tmp).write_text(view_html(payload), encoding="utf-8")
    return path


__all__ = ["replay_payload", "replay_block", "page", "view_html", "write_view", "display_rows", "asset", "CSP",
           "csp"]
