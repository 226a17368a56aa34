"""Every robot of example-robot-data that Pinocchio reads loads in ffsm and agrees with Pinocchio (THEORY §2, §2a).

Each URDF the package ships is read as Pinocchio reads it by default (``mimic=False``) and
compared with ffsm's ``mimic="independent"``; a URDF with ``<mimic>`` joints that Pinocchio
also reads with ``mimic=True`` is compared with ffsm's default, coupled reading. In every
case: H, ν̇, RNEA, momentum, and for the three deepest bodies the pose, the frame
Jacobian and the generalized Jacobian, at two random states, to 1e-9 (norm-wise relative).

ffsm may refuse a file only for what THEORY §2 refuses, and each refusal is checked
against the file or against Pinocchio: a principal moment that is negative in the file,
or a joint that moves no inertia, where Pinocchio's own H is singular at random states too.
The tally is printed (``pytest -s``).
"""

from __future__ import annotations

import re
from importlib.metadata import PackageNotFoundError, distribution
from pathlib import Path

import numpy as np
import pytest

pin = pytest.importorskip("pinocchio")

import ffsm  # noqa: E402
from ffsm.model.urdf import load_urdf_string  # noqa: E402
from pinocchio_bridge import PinBridge, random_state, rel_err  # noqa: E402

TOL = 1e-9


def _robots_dir() -> Path | None:
    try:
        d = Path(distribution("example-robot-data").locate_file("cmeel.prefix/share/example-robot-data/robots"))
    except PackageNotFoundError:
        return None
    return d if d.is_dir() else None


ROBOTS = _robots_dir()
pytestmark = pytest.mark.skipif(ROBOTS is None, reason="example-robot-data is not installed (pip install "
                                                       "example-robot-data, a test dependency)")
FILES = sorted(ROBOTS.rglob("*.urdf")) if ROBOTS is not None else []
TALLY: dict[str, list] = {"compared": [], "refused": [], "unread by Pinocchio": []}


@pytest.fixture(scope="module", autouse=True)
def _report():
    yield
    if TALLY["compared"]:
        worst = max(e for _, e in TALLY["compared"])
        print(f"\nexample-robot-data: {len(FILES)} URDF files; {len(TALLY['compared'])} readings loaded and agree with "
              f"Pinocchio (largest relative deviation {worst:.1e}); refused {len(TALLY['refused'])}: "
              f"{TALLY['refused']}; unread by Pinocchio: {TALLY['unread by Pinocchio']}")


def _pinocchio(xml: str, mimic: bool):
    try:
        return pin.buildModelFromXML(xml, pin.JointModelFreeFlyer(), mimic)
    except Exception:  # noqa: BLE001  (Pinocchio's parser raises plain RuntimeError/ValueError)
        return None


def _pin_H_singular(pm) -> bool:
    """Pinocchio's own H is singular (to round-off) at two random states."""
    d = pm.createData()
    rng = np.random.default_rng(0)
    for _ in range(2):
        q = pin.integrate(pm, pin.neutral(pm), rng.normal(size=pm.nv))
        H = pin.crba(pm, d, q)
        ev = np.linalg.eigvalsh(np.triu(H) + np.triu(H, 1).T)
        if ev[0] > 1e-12 * ev[-1]:
            return False
    return True


def _compare(xml: str, model: ffsm.Model, mimic: bool) -> float:
    br = PinBridge(xml, model, mimic=mimic)
    rng = np.random.default_rng(1)
    worst = 0.0
    for _ in range(2):
        q, v = random_state(rng, model)
        tau = rng.normal(size=model.n)
        pairs = [(ffsm.mass_matrix(model, q), br.mass_matrix(q)),
                 (ffsm.forward_dynamics(model, q, v, tau), br.aba(q, v, tau)),
                 (ffsm.inverse_dynamics(model, q, v, v), br.rnea(q, v, v)),
                 (ffsm.momentum(model, q, v), br.momentum(q, v))]
        for frame in model.body_names[-3:]:
            pairs += [(ffsm.frame_pose(model, q, frame), br.frame_pose(q, frame)),
                      (ffsm.frame_jacobian(model, q, frame), br.frame_jacobian(q, frame)),
                      (ffsm.generalized_jacobian(model, q, frame)[0], br.generalized_jacobian(q, frame)[0])]
        worst = max(worst, *(rel_err(a, b) for a, b in pairs))
    return worst


@pytest.mark.parametrize("path", FILES, ids=lambda p: str(p.relative_to(ROBOTS)) if ROBOTS else str(p))
def test_robot_loads_and_agrees_with_pinocchio(path, recwarn):
    xml = path.read_text()
    name = str(path.relative_to(ROBOTS))
    readings = [(False, "independent")]
    if "<mimic" in xml:
        readings.append((True, "coupled"))
    for pin_mimic, reading in readings:
        pm = _pinocchio(xml, pin_mimic)
        if pm is None:
            TALLY["unread by Pinocchio"].append(f"{name} (mimic={pin_mimic})")
            continue
        if pin_mimic and pm.nv == _pinocchio(xml, False).nv:
            continue  # every <mimic> here sits on a fixed joint: nothing to couple
        try:
            model = load_urdf_string(xml, source=name, mimic=reading)
        except ffsm.URDFError as exc:
            msg = str(exc)
            assert "\n" not in msg and msg.startswith(f"{name}: ")
            neg = re.search(r"negative principal moment \(principal moments \[(-[0-9.e+-]+)", msg)
            if neg:  # the file's own numbers: an inertia no body has
                assert float(neg.group(1)) < 0
            else:
                assert "H is singular" in msg, msg
                assert _pin_H_singular(pm), f"{name}: ffsm refused ({msg}) but Pinocchio's H is regular"
            TALLY["refused"].append(f"{name} ({reading}: {msg.split(': ', 2)[1]})")
            continue
        assert model.n == pm.nv - 6
        err = _compare(xml, model, pin_mimic)
        TALLY["compared"].append((f"{name} ({reading})", err))
        assert err <= TOL, f"{name} ({reading}): relative deviation {err:.2e} from Pinocchio"
    for w in recwarn:  # inconsistent inertias load with one warning line each, naming the body
        if issubclass(w.category, ffsm.ModelWarning):
            assert str(w.message).startswith(f"{name}: body '") and "\n" not in str(w.message)
