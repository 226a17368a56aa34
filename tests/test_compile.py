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
