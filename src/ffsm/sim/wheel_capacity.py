"""The wheels' capacity, checked before a run (THEORY §12c, "The wheels' capacity"): :func:`capacity` runs the task
once with the wheels' speed limits lifted and names each wheel that would saturate, with the momentum it needs and
holds and the inertia or speed limit that holds it (``ffsm check``, ``Case.wheel_capacity``).
"""

from __future__ import annotations

import numpy as np

from .gain_check import two_digits
from .sizing import nominal_run
from .wheel_sizing import WheelNeed, wheel_needs

#: the wheels' capacity check keeps this much to spare: the run's plant, controller and disturbance differ from the
#: check's (THEORY §12c, "The wheels' capacity")
SPARE = 1.1
TRIES = 4  # the advised inertia: at most this many runs to find one that holds


def _lifted(wheels, inertia=None, keep_limits=False):
    """The wheels with their speed limits lifted (and, if given, other inertias), the rest as declared. With
    ``keep_limits`` (the free-flying mode's momentum management, THEORY §12d, which starts at a fraction of the
    declared limits) the limits stay: the run then measures what the wheels reach with the thrusters unloading them."""
    from ..model.wheels import ReactionWheels

    return ReactionWheels(wheels.axes, wheels.inertia if inertia is None else inertia, wheels.torque_max,
                          wheels.speed_max if keep_limits else np.inf, wheels.friction, wheels.speed0,
                          where=wheels.where)


def capacity(pb, plant=None, disturbance=None) -> tuple[list[WheelNeed], list[str]]:
    """(each wheel's need, the lines ``ffsm check`` prints, each "warning: …" or "note: …") (THEORY §12c, "The
    wheels' capacity"). The task's run with the wheels' speed limits lifted: the provisional controller of the
    sizing's nominal run, on ``plant`` under ``disturbance`` (none by default), the base controller as declared.
    A wheel whose speed goes past φ̇_max/SPARE would saturate: one line names it, the momentum needed and
    available (N m s), its speed, and the smallest inertia (its own run verifies it holds with SPARE to spare, the
    other wheels as declared) or speed limit (SPARE × the peak), each rounded up to two digits, that holds it. A
    wheel that sits at its torque limit gets a note."""
    from ..errors import FfsmError

    wheels = pb.initial["wheels"]
    control = pb.initial.get("base_control")
    keep = control is not None and getattr(control, "unload_at", None) is not None
    ds = nominal_run(pb, plant, wheels=_lifted(wheels, keep_limits=keep), disturbance=disturbance)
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
                run = nominal_run(pb, plant, wheels=_lifted(wheels, J.copy(), keep), disturbance=disturbance)
                peak = wheel_needs(run, wheels)[i].speed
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




__all__ = ["capacity", "SPARE", "TRIES"]
