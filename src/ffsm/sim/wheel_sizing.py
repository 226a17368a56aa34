"""What the base's reaction wheels mean to the arm's sizing and to a check (THEORY §12c, "The arm's lumped D" and
"The wheels' capacity").

:func:`wheel_wrench` is the wrench F_w = [0; n_w] the wheels put on the declared (locked-wheel) model;
:func:`wheel_wrench_along` evaluates it along a logged run (the sizing's nominal run, which has the wheels and the
base controller), so that :func:`ffsm.sim.sizing._bounds` adds its share SΠA_b F_w to the lumped D the gains are
sized for. :func:`wheel_capacity` compares the wheel momentum a run asked with each wheel's J_i φ̇_max,i.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


def wheel_wrench(wheels, omega, domega, dphi, tau_w) -> np.ndarray:
    """F_w = [0; n_w] (THEORY §12c, "Seen from the base and the arm"), rows over time (…, 6):
    n_w = −A(τ_w − Cφ̇) + A J Aᵀ ω̇_b − ω_b × A J φ̇, with ω_b, ω̇_b the base's angular rate and acceleration (base
    frame), φ̇ the wheels' spin relative to the base, τ_w their motor torques."""
    A, J, C = wheels.A, np.asarray(wheels.inertia, float), np.asarray(wheels.friction, float)
    omega, domega = np.atleast_2d(omega), np.atleast_2d(domega)
    dphi, tau_w = np.atleast_2d(dphi), np.atleast_2d(tau_w)
    h_w = (dphi * J) @ A.T
    n_w = -(tau_w - dphi * C) @ A.T + ((domega @ A) * J) @ A.T - np.cross(omega, h_w)
    out = np.zeros((n_w.shape[0], 6))
    out[:, 3:] = n_w
    return out


def wheel_wrench_along(ds, wheels) -> np.ndarray:
    """F_w at every logged row of run ``ds`` (which logged ``wheel_speed`` and ``wheel_torque``), ω̇_b by central
    differences of the logged base rate (one-sided at the ends)."""
    t = ds.time.values
    omega = ds.v.values[:, 3:6]
    domega = np.gradient(omega, t, axis=0) if len(t) > 1 else np.zeros_like(omega)
    return wheel_wrench(wheels, omega, domega, ds.wheel_speed.values, ds.wheel_torque.values)


def envelope(F: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """|F| component by component, the largest over the rows between the neighbours of each row of ``rows``
    (the bound's samples): what the wrench reached between two samples the sizing looks at."""
    out = np.zeros((len(rows), F.shape[1]))
    a = np.abs(F)
    for k in range(len(rows)):
        lo = rows[k - 1] if k > 0 else 0
        hi = rows[k + 1] if k + 1 < len(rows) else len(F) - 1
        out[k] = a[lo:hi + 1].max(axis=0)
    return out


@dataclass
class WheelNeed:
    """One wheel's momentum along a run against its capacity (THEORY §12c, "The wheels' capacity")."""

    wheel: int  # 1-based
    needed: float  # N m s, the largest |J_i φ̇_i| the run asked
    speed: float  # rad/s, the largest |φ̇_i|
    available: float  # N m s, J_i φ̇_max,i (inf: no speed limit)
    speed_max: float
    inertia: float
    torque_max: float
    torque_time: float  # s of the run with the wheel at its torque limit

    @property
    def saturates(self) -> bool:
        return self.speed > self.speed_max


def wheel_needs(ds, wheels) -> list[WheelNeed]:
    """Per wheel: the momentum and speed run ``ds`` asked of it, its capacity J_i φ̇_max,i, and how long it sat at
    its torque limit."""
    w = np.abs(ds.wheel_speed.values)
    tw = np.abs(ds.wheel_torque.values)
    dt = float(ds.time.values[1] - ds.time.values[0]) if ds.sizes["time"] > 1 else 0.0
    out = []
    for i in range(wheels.n):
        J, wmax, tmax = float(wheels.inertia[i]), float(wheels.speed_max[i]), float(wheels.torque_max[i])
        peak = float(w[:, i].max()) if len(w) else 0.0
        at = int(np.sum(tw[:, i] >= tmax * (1.0 - 1e-12))) if math.isfinite(tmax) else 0
        out.append(WheelNeed(i + 1, J * peak, peak, J * wmax, wmax, J, tmax, at * dt))
    return out




#: the wheels' capacity check keeps this much to spare: the run's plant, controller and disturbance differ from the
#: check's (THEORY §12c, "The wheels' capacity")
SPARE = 1.1
TRIES = 4  # the advised inertia: at most this many runs to find one that holds


def _lifted(wheels, inertia=None):
    """The wheels with their speed limits lifted (and, if given, other inertias), the rest as declared."""
    from ..model.wheels import ReactionWheels

    return ReactionWheels(wheels.axes, wheels.inertia if inertia is None else inertia, wheels.torque_max, np.inf,
                          wheels.friction, wheels.speed0, where=wheels.where)


def capacity(pb, plant=None, disturbance=None) -> tuple[list[WheelNeed], list[str]]:
    """(each wheel's need, the lines ``ffsm check`` prints, each "warning: …" or "note: …") (THEORY §12c, "The
    wheels' capacity"). The task's run with the wheels' speed limits lifted: the provisional controller of the
    sizing's nominal run, on ``plant`` under ``disturbance`` (none by default), the base controller as declared.
    A wheel whose speed goes past φ̇_max/SPARE would saturate: one line names it, the momentum needed and
    available (N m s), its speed, and the smallest inertia (its own run verifies it holds with SPARE to spare, the
    other wheels as declared) or speed limit (SPARE × the peak), each rounded up to two digits, that holds it. A
    wheel that sits at its torque limit gets a note."""
    from ..errors import FfsmError
    from .gain_check import two_digits
    from .sizing import nominal_run

    wheels = pb.initial["wheels"]
    ds = nominal_run(pb, plant, wheels=_lifted(wheels), disturbance=disturbance)
    needs, lines = wheel_needs(ds, wheels), []
    stopped = "" if ds.attrs["status"] == "ok" else \
        f" (the run stopped at {float(ds.attrs.get('stop_time', 0.0)):g} s: {ds.attrs['status']})"
    for w in needs:
        i = w.wheel - 1
        if w.torque_time > 0:
            lines.append(f"note: {wheels.where}: wheel {w.wheel} sits at its torque limit {w.torque_max:g} N m for "
                         f"{w.torque_time:.3g} s of the task's run{stopped}: the base is held less tightly there "
                         "(THEORY §12c)")
        if w.speed * SPARE <= w.speed_max:
            continue
        J = np.array(wheels.inertia, float)
        cand, held = two_digits(SPARE * w.needed / w.speed_max, up=True), None
        for _ in range(TRIES):
            J[i] = cand
            try:
                peak = wheel_needs(nominal_run(pb, plant, wheels=_lifted(wheels, J.copy()), disturbance=disturbance),
                                   wheels)[i].speed
            except FfsmError:  # rotors the base cannot hold
                break
            if peak * SPARE <= w.speed_max:
                held = cand
                break
            cand = two_digits(cand * peak * SPARE / w.speed_max, up=True)
        by_inertia = (f"inertia ≥ {held:g} kg m² (wheel {w.wheel}; its run peaks at {peak:.3g} rad/s)" if held
                      else "no inertia the base can hold")
        lines.append(f"warning: {wheels.where}: wheel {w.wheel} would saturate: the task needs {w.needed:.3g} "
                     f"N m s of it ({w.speed:.3g} rad/s), it holds {w.available:.3g} N m s (inertia {w.inertia:g} "
                     f"kg m² × speed_max {w.speed_max:g} rad/s){stopped}; {by_inertia} or speed_max ≥ "
                     f"{two_digits(SPARE * w.speed, up=True):g} rad/s holds it with {round(100 * (SPARE - 1))} % to "
                     "spare (THEORY §12c)")
    return needs, lines


__all__ = ["wheel_wrench", "wheel_wrench_along", "envelope", "WheelNeed", "wheel_needs", "capacity", "SPARE"]
