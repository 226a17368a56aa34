"""Thrusters on the base: a bounded body wrench (THEORY §12d).

:class:`Thrusters` declares what the satellite's thrusters deliver about the base's axes: a force limit and a
torque limit per axis of the base frame, and the minimum impulse bits below which an axis fires nothing. The force
acts through the base body's CoM; :func:`ffsm.sim.thruster_kernels.thrust_at_origin` gives the plant's base wrench at
the base's origin.
The free-flying mode that commands them is :class:`ffsm.model.wheels.BaseControl`'s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..errors import ModelError


def _per_axis(where: str, key: str, value, *, lo: float, open_lo: bool) -> np.ndarray:
    """One number (every axis) or a list of three (x, y, z of the base frame), each finite and > lo (≥ lo if not
    open_lo); one line naming the field otherwise."""
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ModelError(f"{where}.{key} = {value!r}: expected a number or a list of 3 (x, y, z of the base "
                         "frame)") from None
    if a.ndim == 0:
        a = np.full(3, float(a))
    if a.shape != (3,):
        raise ModelError(f"{where}.{key} = {value!r}: expected one number or a list of 3 (x, y, z of the base frame)")
    for j, x in enumerate(a):
        if not (math.isfinite(x) and (x > lo if open_lo else x >= lo)):
            raise ModelError(f"{where}.{key} = {value!r}: axis {'xyz'[j]} has {x:g}, expected a finite number "
                             f"{'>' if open_lo else '≥'} {lo:g}")
    return a


@dataclass
class Thrusters:
    """The base's thrusters as one bounded body wrench (THEORY §12d).

    ``force_max`` (N) and ``torque_max`` (N·m): the limits per axis of the base frame (one number for the three, or a
    list of three); the force acts through the base body's CoM, the torque is pure. ``impulse_bit`` (N·s) and
    ``angular_impulse_bit`` (N·m·s): an axis whose command over one firing period delivers less fires nothing
    (0: no bit).
    """

    force_max: object
    torque_max: object
    impulse_bit: float = 0.0
    angular_impulse_bit: float = 0.0
    where: str = field(default="base.thrusters", compare=False)

    def __post_init__(self) -> None:
        w = self.where
        self.force_max = _per_axis(w, "force_max", self.force_max, lo=0.0, open_lo=True)
        self.torque_max = _per_axis(w, "torque_max", self.torque_max, lo=0.0, open_lo=True)
        for key in ("impulse_bit", "angular_impulse_bit"):
            x = getattr(self, key)
            if isinstance(x, bool) or not isinstance(x, (int, float, np.integer, np.floating)) \
                    or not (math.isfinite(x) and x >= 0):
                raise ModelError(f"{w}.{key} = {x!r}: expected a finite number ≥ 0 "
                                 f"({'N s' if key == 'impulse_bit' else 'N m s'}; 0: no minimum impulse)")
            setattr(self, key, float(x))

    def as_dict(self) -> dict:
        return {"force_max": self.force_max.tolist(), "torque_max": self.torque_max.tolist(),
                "impulse_bit": self.impulse_bit, "angular_impulse_bit": self.angular_impulse_bit}


def describe_thrusters(thr: Thrusters) -> str:
    """One line of what ``ffsm check`` understood of [base.thrusters] (THEORY §12d)."""
    return (f"thrusters: force_max {np.round(thr.force_max, 6).tolist()} N, torque_max "
            f"{np.round(thr.torque_max, 6).tolist()} N m (base axes; the force through the base's CoM), impulse bits "
            f"{thr.impulse_bit:g} N s, {thr.angular_impulse_bit:g} N m s")


__all__ = ["Thrusters", "describe_thrusters"]
