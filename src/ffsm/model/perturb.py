"""The true plant from a nominal model (THEORY §12): dynamic and kinematic uncertainty.

Parameter classes, each given per body as a scalar (every body the class
applies to), a sequence over all bodies (index 0 = base), or a mapping
``{body name: value}``:

- ``mass``: factor on m_i (dynamic);
- ``inertia``: factor on I_i about the CoM (dynamic);
- ``com``: additive offset of the CoM in the link frame, metres (dynamic);
- ``length``: factor on the *link length* of body i — the translations from body
  i's link frame to its children's joints and to its tools, and its CoM lever
  (kinematic). A scalar applies to the links 1..N, not to the base's mounts;
- ``joint_offset``: additive translation of body i's joint placement, metres
  (kinematic).

Random draws: ``random={"mass": 0.15, "inertia": 0.15, "length": 0.02}`` draws a
relative factor per body from ``distribution`` ("uniform" on [1−a, 1+a], or
"normal" with standard deviation a, clipped to stay positive) with a seeded
generator; explicit values and draws multiply.

A body whose inertia is not physically consistent (THEORY §2: a zero principal moment, or
moments that break the triangle inequality) is perturbed like any other: the inertia factor
scales every moment alike, so the plant is exactly as inconsistent as the nominal model,
neither repaired nor made worse. Its warning is not issued again for each plant (a sweep
draws thousands); ``plant.warnings`` still lists it. A massless body stays massless.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING

import numpy as np

from ..errors import ModelError

if TYPE_CHECKING:  # below model.py, whose Model.perturbed calls perturbed: the class only for annotations
    from .model import Model

_CLASSES = ("mass", "inertia", "com", "length", "joint_offset")


def per_body(model: Model, cls: str, value, default, vector: bool, links_only_scalar: bool) -> np.ndarray:
    """One value of a parameter class per body, from a scalar, a sequence over bodies or {body name: value}."""
    nb = len(model.bodies)
    shape = (nb, 3) if vector else (nb,)
    out = np.full(shape, default, dtype=float)
    if value is None:
        return out
    if isinstance(value, Mapping):
        names = model.body_names
        for k, v in value.items():
            if k not in names:
                raise ModelError(f"perturbed: {cls} names body {k!r}, which the model does not have "
                                 f"(bodies: {', '.join(names)})")
            out[names.index(k)] = v
        return out
    arr = np.asarray(value, dtype=float)
    if arr.ndim == (1 if vector else 0):
        start = 1 if links_only_scalar else 0
        out[start:] = arr
        return out
    if arr.shape != shape:
        raise ModelError(f"perturbed: {cls} has shape {arr.shape}, expected a scalar, {shape} or a mapping")
    return arr.copy()


def perturbed(
    model: Model,
    mass=None,
    inertia=None,
    com=None,
    length=None,
    joint_offset=None,
    random: Mapping[str, float] | None = None,
    distribution: str = "uniform",
    seed: int | None = None,
    name: str | None = None,
) -> Model:
    """A new model: this one with its parameters scaled or offset (module docstring)."""
    mf = per_body(model, "mass", mass, 1.0, False, False)
    jf = per_body(model, "inertia", inertia, 1.0, False, False)
    dc = per_body(model, "com", com, 0.0, True, False)
    lf = per_body(model, "length", length, 1.0, False, True)
    dj = per_body(model, "joint_offset", joint_offset, 0.0, True, True)
    if random:
        rng = np.random.default_rng(seed)
        nb = len(model.bodies)
        for cls, a in random.items():
            if cls not in ("mass", "inertia", "length"):
                raise ModelError(f"perturbed: random class {cls!r} unknown, expected one of mass, inertia, length")
            a = float(a)
            if not (0.0 <= a < 1.0):
                raise ModelError(f"perturbed: random spread of {cls} is {a}, expected in [0, 1)")
            if distribution == "uniform":
                f = rng.uniform(1.0 - a, 1.0 + a, nb)
            elif distribution == "normal":
                f = np.clip(rng.normal(1.0, a, nb), 0.05, None)
            else:
                raise ModelError(f"perturbed: distribution {distribution!r} unknown, expected 'uniform' or 'normal'")
            if cls == "mass":
                mf *= f
            elif cls == "inertia":
                jf *= f
            else:
                f[0] = 1.0
                lf *= f
    for label, arr in (("mass", mf), ("inertia", jf), ("length", lf)):
        bad = np.flatnonzero(~(arr > 0))
        if bad.size:
            i = int(bad[0])
            raise ModelError(f"perturbed: {label} factor of body {model.bodies[i].name!r} is {arr[i]}, expected > 0")
    out = model.copy()
    for i, b in enumerate(out.bodies):
        b.mass = b.mass * mf[i]
        b.inertia = b.inertia * jf[i]
        b.com = b.com * lf[i] + dc[i]
        if i > 0:
            b.placement = b.placement.copy()
            b.placement[:3, 3] = b.placement[:3, 3] * lf[b.parent] + dj[i]
    for f in out.frames:
        f.offset = f.offset.copy()
        f.offset[:3, 3] *= lf[f.body]
    out.name = name or f"{model.name}~perturbed"
    # an inconsistent inertia stays as inconsistent (every moment scaled by one factor) and its warning is not
    # repeated for each draw: the plant's ``warnings`` still list it (THEORY §2, §12)
    return type(model)(out.bodies, out.frames, out.gravity, out.name, out.default_tool, out.notes, warn=False)
