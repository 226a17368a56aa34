"""The algorithms' Python layer (ffsm.algorithms): the fast path and the checked path agree,
bad arguments are refused with one line naming them, ``out=`` writes in place, and odd
argument types never compile specialisations of their own.
"""

from __future__ import annotations

import numpy as np
import pytest

import ffsm
from ffsm import ModelError
from ffsm.algorithms import entry
from ffsm.model.urdf import load_urdf_string
from ffsm.testing import KNOWN_ARM_TOOLS, known_arm_urdf


@pytest.fixture(scope="module")
def arm():
    return load_urdf_string(known_arm_urdf(), tools=KNOWN_ARM_TOOLS)


def _state(model, seed=3):
    rng = np.random.default_rng(seed)
    q = model.neutral()
    q[:3] = rng.normal(size=3)
    quat = rng.normal(size=4)
    q[3:7] = quat / np.linalg.norm(quat)
    q[7:] = rng.uniform(-1.0, 1.0, model.n)
    return q, rng.normal(size=model.nv), rng.normal(size=model.n), rng.normal(size=model.nv)


CALLS = {
    "mass_matrix": lambda m, q, v, tau, a: ffsm.mass_matrix(m, q),
    "inverse_dynamics": lambda m, q, v, tau, a: ffsm.inverse_dynamics(m, q, v, a),
    "forward_dynamics": lambda m, q, v, tau, a: ffsm.forward_dynamics(m, q, v, tau),
    "frame_pose": lambda m, q, v, tau, a: ffsm.frame_pose(m, q, "tool"),
    "frame_jacobian": lambda m, q, v, tau, a: ffsm.frame_jacobian(m, q, "tool"),
    "frame_twist": lambda m, q, v, tau, a: ffsm.frame_twist(m, q, v, "tool"),
    "frame_drift": lambda m, q, v, tau, a: ffsm.frame_drift(m, q, v, "tool"),
    "base_momentum": lambda m, q, v, tau, a: ffsm.base_momentum(m, q, v),
    "generalized_jacobian": lambda m, q, v, tau, a: np.hstack(
        [x.reshape(6, -1) for x in ffsm.generalized_jacobian(m, q, "tool", momentum=v[:6])]),
    "generalized_inertia": lambda m, q, v, tau, a: ffsm.generalized_inertia(m, q),
}


@pytest.mark.parametrize("name", sorted(CALLS))
def test_checked_path_equals_fast_path(arm, name):
    """Lists, int arrays and strided views take the checked path and give the same numbers."""
    q, v, tau, a = _state(arm)
    f = CALLS[name]
    ref = f(arm, q, v, tau, a)
    assert np.all(np.isfinite(ref))
    as_list = f(arm, list(q), list(v), list(tau), list(a))
    np.testing.assert_array_equal(as_list, ref)
    strided = [np.asfortranarray(np.stack([x, x]))[0] for x in (q, v, tau, a)]
    assert not strided[0].flags.c_contiguous
    np.testing.assert_array_equal(f(arm, *strided), ref)
    ro = [x.copy() for x in (q, v, tau, a)]
    for x in ro:
        x.flags.writeable = False
    np.testing.assert_array_equal(f(arm, *ro), ref)


def test_odd_types_compile_nothing_new(arm):
    q, v, tau, a = _state(arm)
    for f in CALLS.values():  # every entry point compiled for the canonical types
        f(arm, q, v, tau, a)
    before = {k.__name__: len(k.signatures) for k in entry.ENTRY_POINTS}
    ints = np.round(q * 0).astype(np.int64)
    ints[6] = 1
    for f in CALLS.values():
        f(arm, list(q), v[::1].copy(), tau, a)
        f(arm, ints, v.astype(np.float32), tau.astype(np.int32), a)
        f(arm, np.stack([q, q], axis=1)[:, 0], v, tau, a)
    after = {k.__name__: len(k.signatures) for k in entry.ENTRY_POINTS}
    assert after == before


def test_integer_q_is_converted(arm):
    q = np.zeros(arm.nq, dtype=np.int64)
    q[6] = 1
    np.testing.assert_array_equal(ffsm.mass_matrix(arm, q), ffsm.mass_matrix(arm, q.astype(float)))


@pytest.mark.parametrize("name", sorted(CALLS))
@pytest.mark.parametrize("which", ["q", "v", "tau", "a"])
def test_non_finite_input_is_named(arm, name, which):
    q, v, tau, a = _state(arm)
    args = {"q": q, "v": v, "tau": tau, "a": a}
    f = CALLS[name]
    args[which] = args[which].copy()
    args[which][2] = np.nan
    uses_v = ("inverse_dynamics", "forward_dynamics", "frame_twist", "frame_drift", "base_momentum",
              "generalized_jacobian")  # the last as the momentum v[:6]
    uses = {"q": True, "v": name in uses_v, "tau": name == "forward_dynamics", "a": name == "inverse_dynamics"}
    if not uses[which]:
        assert np.all(np.isfinite(f(arm, *args.values())))
        return
    shown = {"q": "q[2]", "v": "momentum[2]" if name == "generalized_jacobian" else "v[2]", "tau": "tau[2]",
             "a": "a[2]"}[which]
    with pytest.raises(ModelError) as exc:
        f(arm, *args.values())
    msg = str(exc.value)
    assert "\n" not in msg and shown in msg and "nan" in msg and arm.name in msg, msg


@pytest.mark.parametrize("bad, shown", [
    (np.zeros(5), "shape (5,), expected (14,)"),
    (np.zeros((2, 14)), "shape (2, 14), expected (14,)"),
    (["a"] * 14, "not a vector of numbers"),
    (None, "shape (), expected (14,)"),
])
def test_bad_q_is_refused_in_one_line(arm, bad, shown):
    for f in CALLS.values():
        with pytest.raises(ModelError) as exc:
            f(arm, bad, *_state(arm)[1:])
        msg = str(exc.value)
        assert "\n" not in msg and " q " in msg and shown in msg, msg


def test_bad_tau_and_f_base_are_named(arm):
    q, v, tau, a = _state(arm)
    with pytest.raises(ModelError, match=r"tau has shape \(3,\), expected \(7,\)"):
        ffsm.forward_dynamics(arm, q, v, tau[:3])
    with pytest.raises(ModelError, match=r"f_base has shape \(5,\), expected \(6,\)"):
        ffsm.forward_dynamics(arm, q, v, tau, f_base=np.zeros(5))
    with pytest.raises(ModelError, match=r"f_base\[1\] is inf"):
        ffsm.inverse_dynamics(arm, q, v, a, f_base=np.array([0.0, np.inf, 0, 0, 0, 0]))


def test_out_is_written_in_place_and_checked(arm):
    q, v, tau, a = _state(arm)
    H = np.full((arm.nv, arm.nv), np.nan)
    assert ffsm.mass_matrix(arm, q, out=H) is H
    np.testing.assert_array_equal(H, ffsm.mass_matrix(arm, q))
    for f, ref, kw in [(ffsm.forward_dynamics, ffsm.forward_dynamics(arm, q, v, tau), (q, v, tau)),
                       (ffsm.inverse_dynamics, ffsm.inverse_dynamics(arm, q, v, a), (q, v, a))]:
        out = np.full(arm.nv, np.nan)
        assert f(arm, *kw, out=out) is out
        np.testing.assert_array_equal(out, ref)
    J = np.empty((6, arm.nv))
    assert ffsm.frame_jacobian(arm, q, "tool", out=J) is J
    np.testing.assert_array_equal(J, ffsm.frame_jacobian(arm, q, "tool"))
    c = np.empty(arm.nv)
    np.testing.assert_array_equal(ffsm.bias_force(arm, q, v, out=c), ffsm.inverse_dynamics(arm, q, v, 0 * a))
    bad_outs = [np.empty((arm.nv, arm.nv - 1)), np.empty((arm.nv, arm.nv), dtype=np.float32),
                np.empty((arm.nv, arm.nv), order="F"), [[0.0] * arm.nv] * arm.nv]
    ro = np.empty((arm.nv, arm.nv))
    ro.flags.writeable = False
    for bad in [*bad_outs, ro]:
        with pytest.raises(ModelError) as exc:
            ffsm.mass_matrix(arm, q, out=bad)
        msg = str(exc.value)
        assert "\n" not in msg and "out is a" in msg and f"shape ({arm.nv}, {arm.nv})" in msg, msg


@pytest.mark.parametrize("n", [1, 2, 7, 30])
def test_entry_points_stay_inside_their_scratch(n):
    """The entry points write their temporaries in the packed model's scratch, through views
    that are not bounds-checked: they must stay inside what scratch_needed promises, and that
    must fit in the space the model reserves."""
    from ffsm.model.model import SCRATCH_PER_BODY, scratch_start
    from ffsm.model.urdf import load_urdf_string
    from ffsm.testing import random_tree_urdf

    xml = random_tree_urdf(11 + n, n)
    deepest = load_urdf_string(xml).bodies[-1].name
    model = load_urdf_string(xml, tools={"tool": (deepest, np.eye(4))})  # every entry point then runs
    nb = model.n + 1
    need = entry.scratch_needed(nb)
    assert need <= SCRATCH_PER_BODY * nb
    floats = model.packed.floats
    start = scratch_start(nb)
    assert floats.size == start + SCRATCH_PER_BODY * nb
    floats[start:] = 12345.0
    data = floats[:start].copy()
    q, v, tau, a = _state(model)
    for f in CALLS.values():
        f(model, q, v, tau, a)
    np.testing.assert_array_equal(floats[:start], data)  # the model itself is never written
    # the zero base wrench lives in the last 6 floats, the rest from the start of the scratch
    assert np.all(floats[start + need - 6:-6] == 12345.0)
    assert np.any(floats[start:start + need - 6] != 12345.0) and np.all(floats[-6:] == 0.0)


def test_out_sharing_the_models_memory_is_refused(arm):
    """The scratch and the model live in model.packed.floats: an out= inside it would corrupt both."""
    q = _state(arm)[0]
    nv = arm.nv
    floats = arm.packed.floats
    before = floats.copy()
    from ffsm.model.model import scratch_start

    data = scratch_start(arm.n + 1)
    for start in (0, data):  # over the model's data, over the scratch
        with pytest.raises(ModelError, match="out shares memory with the model's own arrays"):
            ffsm.mass_matrix(arm, q, out=floats[start:start + nv * nv].reshape(nv, nv))
    np.testing.assert_array_equal(floats[:data], before[:data])
    # an output over one of the inputs is fine: inputs are read before the output is written
    q, v, tau, a = _state(arm)
    want = ffsm.inverse_dynamics(arm, q, v, a)
    np.testing.assert_array_equal(ffsm.inverse_dynamics(arm, q, v, a, out=a), want)


def test_zero_quaternion_is_named(arm):
    q = _state(arm)[0]
    q[3:7] = 0.0
    for f in (ffsm.mass_matrix, ffsm.frame_jacobian):
        with pytest.raises(ModelError, match=r"q\[3:7\], the base quaternion .* is zero"):
            f(arm, q)


def test_copies_and_pickles_keep_arrays_as_views_of_the_packed_model(arm):
    import copy
    import pickle

    q = _state(arm)[0]
    for c in (copy.deepcopy(arm), pickle.loads(pickle.dumps(arm))):
        assert np.shares_memory(c.arrays.I6, c.packed.floats) and np.shares_memory(c.arrays.parent, c.packed.ints)
        assert not np.shares_memory(c.packed.floats, arm.packed.floats)
        np.testing.assert_array_equal(ffsm.mass_matrix(c, q), ffsm.mass_matrix(arm, q))


def test_a_packed_model_of_another_layout_is_refused(arm):
    from ffsm.model.model import PackedModel

    q = _state(arm)[0]
    model = copy_of(arm)
    model.packed = PackedModel(model.packed.ints, model.packed.floats[:-10].copy())
    with pytest.raises(ModelError, match="packed by another version"):
        ffsm.mass_matrix(model, q)
    model = copy_of(arm)
    model.packed.floats.flags.writeable = False
    with pytest.raises(ModelError, match="read-only"):
        ffsm.mass_matrix(model, q)


def copy_of(model):
    import copy

    return copy.deepcopy(model)
