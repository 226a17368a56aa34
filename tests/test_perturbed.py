"""model.perturbed: the true plant from a nominal model (THEORY §12)."""

from __future__ import annotations

import numpy as np
import pytest

import ffsm
from ffsm.errors import ModelError


def test_explicit_factors_scale_masses_inertias_and_link_lengths():
    nom = ffsm.planar_2dof()
    plant = nom.perturbed(mass={"base": 0.9, "link1": 1.2, "link2": 0.85},
                          inertia={"base": 0.9, "link1": 1.2, "link2": 0.85}, length=1.03)
    for b0, b1, f in zip(nom.bodies, plant.bodies, (0.9, 1.2, 0.85), strict=True):
        assert b1.mass == pytest.approx(f * b0.mass)
        np.testing.assert_allclose(b1.inertia, f * b0.inertia)
    # links 1..n are 3 % longer, the base's mount is unchanged: tool at 0.5 + 1.03 + 1.03
    g = ffsm.frame_pose(plant, plant.neutral(), "tool")
    assert g[0, 3] == pytest.approx(0.5 + 2 * 1.03)
    # CoM levers scale with the link: link1's CoM at 0.5 · 1.03 from its joint
    assert plant.bodies[1].com[0] == pytest.approx(0.5 * 1.03)
    # the nominal model is left as it was
    assert nom.bodies[1].mass == 4.0 and ffsm.frame_pose(nom, nom.neutral())[0, 3] == pytest.approx(2.5)


def test_random_draws_are_seeded_and_bounded():
    nom = ffsm.planar_2dof()
    spec = {"mass": 0.15, "inertia": 0.15, "length": 0.02}
    a = nom.perturbed(random=spec, seed=7)
    b = nom.perturbed(random=spec, seed=7)
    c = nom.perturbed(random=spec, seed=8)
    ma = np.array([x.mass for x in a.bodies])
    assert np.array_equal(ma, [x.mass for x in b.bodies])
    assert not np.array_equal(ma, [x.mass for x in c.bodies])
    ratio = ma / np.array([x.mass for x in nom.bodies])
    assert np.all((ratio >= 0.85) & (ratio <= 1.15)) and np.any(ratio != 1.0)
    # the dynamics really changed: a different mass matrix
    q = nom.configuration([0.3, 1.2])
    assert not np.allclose(ffsm.mass_matrix(a, q), ffsm.mass_matrix(nom, q))


def test_com_and_joint_offsets_are_additive():
    nom = ffsm.planar_2dof()
    plant = nom.perturbed(com={"link2": [0.01, 0.0, 0.0]}, joint_offset={"link2": [0.0, 0.02, 0.0]})
    assert plant.bodies[2].com[0] == pytest.approx(0.51)
    g = ffsm.frame_pose(plant, plant.neutral(), "tool")
    assert g[1, 3] == pytest.approx(0.02)


@pytest.mark.parametrize("kwargs, needle", [
    ({"mass": {"link1": -1.0}}, "mass factor of body 'link1'"),
    ({"mass": {"arm": 1.1}}, "body 'arm'"),
    ({"random": {"mass": 1.5}}, "random spread of mass"),
    ({"random": {"volume": 0.1}}, "random class 'volume'"),
    ({"random": {"mass": 0.1}, "distribution": "cauchy"}, "distribution 'cauchy'"),
])
def test_bad_perturbations_are_refused_naming_the_thing(kwargs, needle):
    with pytest.raises(ModelError, match=needle.replace("(", r"\(")) as exc:
        ffsm.planar_2dof().perturbed(**kwargs)
    assert "\n" not in str(exc.value)


def test_inconsistent_and_massless_bodies_are_perturbed_as_published_and_warned_once():
    """THEORY §2: the plant keeps the nominal model's inconsistency (every moment scaled alike) and its
    massless links, and the warning is not issued again for each plant."""
    import warnings

    with pytest.warns(ffsm.ModelWarning, match="'link2'.*triangle"):
        nom = ffsm.planar_2dof(I2=(0.01, 0.01, 0.25))
    b = nom.bodies
    b[1].mass, b[1].inertia = 0.0, np.zeros((3, 3))  # a massless link between two joints
    with pytest.warns(ffsm.ModelWarning):
        nom = ffsm.Model(b, nom.frames, name="P2'")
    with warnings.catch_warnings():
        warnings.simplefilter("error", ffsm.ModelWarning)  # none may be issued
        plant = nom.perturbed(mass=1.2, inertia={"link2": 1.3}, random={"inertia": 0.1}, seed=3)
    ev_nom = np.linalg.eigvalsh(nom.bodies[2].inertia)
    ev_plant = np.linalg.eigvalsh(plant.bodies[2].inertia)
    np.testing.assert_allclose(ev_plant / ev_plant[2], ev_nom / ev_nom[2], rtol=1e-12)  # same shape, scaled
    assert plant.bodies[1].mass == 0.0
    assert len(plant.warnings) == 1 and "'link2'" in plant.warnings[0] and "triangle" in plant.warnings[0]
