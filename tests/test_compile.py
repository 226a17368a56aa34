"""ffsm._compile: numba's front end made cheaper without changing what it compiles.

Each replacement gives numba's own answer (the flags' hash, equality and values, pinned to numba's functions
on the flags a compile uses), and kernels compiled with the replacements and without them compute the same
bits (two processes, each with an empty cache)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest
from numba.core import inline_closurecall, targetconfig
from numba.core.compiler import Flags

from ffsm import _compile

pytestmark = pytest.mark.skipif(not _compile.enabled(), reason="FFSM_NUMBA_PATCHES=0: numba left as it is")


def _flag_sets():
    """Flags as numba's compiles make them: defaults, options set to their default, set otherwise."""
    plain = Flags()
    nrt = Flags()
    nrt.nrt = True
    nrt_default = Flags()
    nrt_default.nrt = Flags().nrt  # set, to the default value
    ssa_off = Flags()
    ssa_off.enable_ssa = False
    boundscheck = Flags()
    boundscheck.boundscheck = True
    copied = Flags()
    copied.nrt = True
    return [plain, nrt, nrt_default, ssa_off, boundscheck, copied, nrt.copy(), Flags(), targetconfig.TargetConfig()]


def test_the_flags_hash_equality_and_values_are_numbas_own():
    values = _compile.ORIGINALS[targetconfig.TargetConfig, "values"]
    hash_ = _compile.ORIGINALS[targetconfig.TargetConfig, "__hash__"]
    eq = _compile.ORIGINALS[targetconfig.TargetConfig, "__eq__"]
    flags = _flag_sets()
    for a in flags:
        assert _compile._values(a) == values(a)
        assert hash(a) == hash_(a)
        for b in flags:
            assert (a == b) is eq(a, b), (a, b)
    assert flags[0] == flags[2] and flags[1] == flags[5] == flags[6] and flags[0] != flags[1]
    assert (flags[0] == object()) is False


def test_the_replacements_are_installed():
    assert targetconfig.TargetConfig.values is _compile._values
    assert targetconfig.TargetConfig.__hash__ is _compile._hash
    assert inline_closurecall.InlineWorker.inline_function is _compile._inline_function
    assert os.environ.get("NUMBA_DISABLE_ERROR_MESSAGE_HIGHLIGHTING")


_KERNELS = r"""
import json, sys
import numpy as np
import ffsm
from ffsm import _compile
from ffsm.testing import random_states, random_tree_urdf

# a random 7-joint tree with revolute and prismatic joints: every joint path of the kernels (THEORY §2-§5)
from ffsm.model.urdf import load_urdf_string
model = load_urdf_string(random_tree_urdf(11, 7), tools={"tool": "link7"})
rng, q, v = next(random_states(model, 1, seed=5))
tau = rng.normal(size=model.n)
out = {
    "aba": ffsm.forward_dynamics(model, q, v, tau).tobytes().hex(),
    "crba": ffsm.mass_matrix(model, q).tobytes().hex(),
    "patched": _compile.install(),
    "memo": len(_compile._untyped_ir),
}
print(json.dumps(out))
"""


def test_kernels_compiled_with_the_replacements_and_without_give_the_same_bits(tmp_path):
    procs = {}
    for on in ("1", "0"):
        env = {**os.environ, "FFSM_NUMBA_PATCHES": on, "FFSM_CACHE_DIR": str(tmp_path / on),
               "FFSM_PRECOMPILE": "0"}
        env.pop("NUMBA_DISABLE_ERROR_MESSAGE_HIGHLIGHTING", None)
        procs[on] = subprocess.Popen([sys.executable, "-c", _KERNELS], env=env, stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True)
    got = {}
    for on, p in procs.items():
        out, err = p.communicate(timeout=600)
        assert p.returncode == 0, err[-2000:]
        got[on] = json.loads(out.strip().splitlines()[-1])
    assert got["1"]["patched"] is True and got["0"]["patched"] is False
    assert got["1"]["memo"] > 0 and got["0"]["memo"] == 0  # the inlining memo was used, and only there
    for k in ("aba", "crba"):
        assert got["1"][k] == got["0"][k], k


def _inlined_in_two_kernels():
    """Two fresh kernels inlining one inline="always" callee: the second kernel's site is the memo's."""
    import numba

    @numba.njit(inline="always")
    def callee(x):
        y = x * 2.0
        if y > 1.0:
            y -= 1.0
        return y

    @numba.njit(cache=False)
    def first(a):
        return callee(a)

    @numba.njit(cache=False)
    def second(a):
        return callee(a + 1.0) - a

    return first, second


def _record(monkeypatch, impl):
    """Compile fresh kernels with ``impl`` as InlineWorker.inline_function; at every call site, the caller's
    flags after inlining and the caller IR's shape (blocks' statement kinds: names differ by compile)."""
    seen = []

    def recording(self, caller_ir, block, i, function, arg_typs=None):
        out = impl(self, caller_ir, block, i, function, arg_typs)
        shape = [[type(st).__name__ + (f":{st.value.op}" if hasattr(st, "value") and hasattr(st.value, "op") else "")
                  for st in caller_ir.blocks[k].body] for k in sorted(caller_ir.blocks)]
        seen.append((dict(_compile.ORIGINALS[targetconfig.TargetConfig, "values"](self.flags)), shape))
        return out

    monkeypatch.setattr(inline_closurecall.InlineWorker, "inline_function", recording)
    first, second = _inlined_in_two_kernels()
    return seen, (first(0.75), second(0.75))


def test_the_inlining_memo_leaves_numbas_flags_and_ir_as_numba_makes_them(monkeypatch):
    """At each inlined call site, the memo's answer leaves the caller's flags (enable_ssa off, as numba's own
    run_untyped_passes sets it) and the inlined IR's shape as numba's own inline_function does; the second
    kernel's site is answered from the memo, in a compile whose flags no uncached site has touched."""
    original = _compile.ORIGINALS[inline_closurecall.InlineWorker, "inline_function"]
    before = len(_compile._untyped_ir)
    patched, r1 = _record(monkeypatch, _compile._inline_function)
    assert len(_compile._untyped_ir) == before + 1  # one entry for the two kernels: the second was the memo's
    own, r0 = _record(monkeypatch, original)
    assert len(patched) == len(own) == 2
    assert r1 == r0 == (0.5, 2.5 - 0.75)
    for (f1, s1), (f0, s0) in zip(patched, own, strict=True):
        assert f1["enable_ssa"] is False
        assert f1 == f0
        assert s1 == s0
