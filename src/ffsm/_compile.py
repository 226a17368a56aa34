"""numba's front end, made cheaper for ffsm's kernels without changing what it compiles (issue 23).

A first run's compile is four fifths numba's Python front end (docs/benchmarks.md, "Cold start"). Profiled
on the loop's compile, three of its costs do no work for the code they produce; :func:`install` removes
them, each keeping numba's result as it was:

- **Inlining re-reads the callee at every call site.** ``inline="always"`` makes numba run a callee's whole
  untyped pipeline (bytecode, IR, its own inlining, recursively) at *each* call site, then copy that IR
  twice. The IR a function's untyped pipeline makes depends on the function and the compile's flags only,
  so :func:`_inline_function` makes it once per (function, flags) and gives each site a fresh copy under a
  fresh function identity (its variables get the site's own unique names, as before).
- **Flags compared option by option through properties.** Every overload lookup keys a cache by the
  compile's flags, hashing and comparing all of their ~50 options through Python properties (about a
  hundred thousand lookups for the loop). The hash is of the options' sorted names, the same for every
  flags object of a class: :func:`_hash` computes it once per class; :func:`_eq` answers from the options
  set on each object when those are equal, and compares every value as before otherwise; :func:`_values`
  reads the values straight from the option table.
- **Error messages coloured and thrown away.** Resolving a call tries overload templates that fail, and
  numba builds each failure's message with terminal colours (colorama set up and torn down per message);
  ``NUMBA_DISABLE_ERROR_MESSAGE_HIGHLIGHTING`` (numba's own setting) turns the colours off. It must be set
  before numba is imported: :func:`configure_environment`.

They rely on numba's internals (``InlineWorker``, ``TargetConfig``), as the kernels already do
(``algorithms/views.py``); numba is pinned below 0.70 until tested there. ``FFSM_NUMBA_PATCHES=0`` leaves
numba as it is (the tests compare the two: tests/test_compile.py).
"""

from __future__ import annotations

import os

_installed: list[bool] = []
# numba's own functions this module replaces, kept for the tests' comparison: (owner, name) → function
ORIGINALS: dict = {}


def enabled() -> bool:
    """Whether ffsm changes numba's front end here (``FFSM_NUMBA_PATCHES``, default on)."""
    return os.environ.get("FFSM_NUMBA_PATCHES", "1") != "0"


def configure_environment() -> None:
    """numba's settings read at its import: error messages without terminal colours (a user's own choice,
    set in the environment, is kept)."""
    if enabled():
        os.environ.setdefault("NUMBA_DISABLE_ERROR_MESSAGE_HIGHLIGHTING", "1")


def _values(self):
    """``TargetConfig.values``: the same dict (an option set on the object, else its default), read from the
    option table instead of through one property per option."""
    own = self._values
    return {k: own.get(k, opt.default) for k, opt in self.options.items()}


_class_hash: dict = {}


def _hash(self):
    """``TargetConfig.__hash__``: ``hash(tuple(sorted(self.values())))`` — sorting a dict sorts its keys, the
    option names of the class — computed once per class."""
    cls = type(self)
    try:
        return _class_hash[cls]
    except KeyError:
        h = _class_hash[cls] = hash(tuple(sorted(cls.options)))
        return h


def _eq(self, other):
    """``TargetConfig.__eq__``: equal values of every option. Two objects with the same options set to the
    same values are equal whatever the defaults; otherwise every value is compared, as numba does."""
    from numba.core.targetconfig import TargetConfig

    if not isinstance(other, TargetConfig):
        return NotImplemented
    if self is other or (type(self) is type(other) and self._values == other._values):
        return True
    return _values(self) == _values(other)


_untyped_ir: dict = {}


def _inline_function(self, caller_ir, block, i, function, arg_typs=None):
    """``InlineWorker.inline_function`` with the callee's untyped IR made once per (function, flags): numba
    makes it anew at every call site. ``inline_ir`` copies the IR before it changes anything, and the copy
    is given a fresh ``FunctionIdentity`` (numba names the inlined variables after its unique name)."""
    from numba.core import bytecode

    flags = _values(self.flags)
    flags["enable_ssa"] = False  # run_untyped_passes compiles the callee with it off
    key = (function, tuple(sorted((k, repr(v)) for k, v in flags.items())))  # some options are unhashable
    try:
        callee_ir = _untyped_ir[key]
    except KeyError:
        callee_ir = _untyped_ir[key] = self.run_untyped_passes(function)
    else:
        self.flags.enable_ssa = False  # what run_untyped_passes does to the caller's flags, kept
    callee_ir = callee_ir.copy()
    callee_ir.func_id = bytecode.FunctionIdentity.from_function(function)
    return self.inline_ir(caller_ir, block, i, callee_ir, function.__code__.co_freevars, arg_typs=arg_typs)


def install() -> bool:
    """Apply the front end's changes (once per process); returns whether they are applied."""
    if _installed:
        return _installed[0]
    on = enabled()
    if on:
        from numba.core import inline_closurecall, targetconfig

        for owner, name, new in ((targetconfig.TargetConfig, "values", _values),
                                 (targetconfig.TargetConfig, "__hash__", _hash),
                                 (targetconfig.TargetConfig, "__eq__", _eq),
                                 (inline_closurecall.InlineWorker, "inline_function", _inline_function)):
            ORIGINALS[owner, name] = getattr(owner, name)
            setattr(owner, name, new)
    _installed.append(on)
    return on
