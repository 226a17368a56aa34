"""The loop compiled in a second process on a first run (ffsm.precompile, issue 23): it compiles the very
specialisation other arms run, it starts only when the loop is not cached, and a run waits for it."""

from __future__ import annotations

import sys

import numba
import pytest

import ffsm.sim  # noqa: F401
from ffsm import _cache, precompile
from ffsm.scenario import load
from ffsm.study import SCENARIO_DIR, simulate_case

simulate_module = sys.modules["ffsm.sim.simulate"]  # the module, not the function ffsm.sim exports


def _loop_types(monkeypatch, run) -> set:
    """The numba types of the loop's arguments in every run_chunk call ``run()`` makes."""
    seen = set()
    real = simulate_module.run_chunk

    def recording(*args):
        seen.add(numba.typeof(args))
        return real(*args)

    monkeypatch.setattr(simulate_module, "run_chunk", recording)
    run()
    monkeypatch.setattr(simulate_module, "run_chunk", real)
    return seen


def test_the_childs_p2_run_compiles_what_other_arms_run(monkeypatch):
    """The child's run (P2, PP-ASTDO, two samples) and runs of a 6-joint arm on a satellite with two other
    controllers and of the capture scenario (its models change at t_c) call the loop with the same types."""
    case = load(SCENARIO_DIR / "p2_nominal.toml")
    kw = dict(case.sim_kwargs, horizon=2 * case.sim_kwargs["Ts"])
    child = _loop_types(monkeypatch, lambda: simulate_module.simulate(
        case.plant, case.controller("PPASTDO"), case.trajectory, **kw))
    assert len(child) == 1
    for name, kind, horizon in [("ur5_satellite.toml", "PPSMC", 0.05), ("p2_uncertain.toml", "GJMComputedTorque", 0.05),
                                ("xarm7_capture.toml", "PPASTDO", 6.2)]:
        other = load(SCENARIO_DIR / name)
        saturated = other.sim_kwargs.pop("features", None)  # the URDF arms' actuators saturate at their effort
        types = _loop_types(monkeypatch, lambda o=other, k=kind, h=horizon: simulate_case(o, k, horizon=h))
        assert types == child, name
        if saturated is not None:  # the features' specialisation of the loop: compiled at a first such run
            other.sim_kwargs["features"] = saturated
            types = _loop_types(monkeypatch, lambda o=other, k=kind: simulate_case(o, k, horizon=0.05))
            assert types != child, name


class _Proc:
    def __init__(self, done_after: int = 0):
        self.polls, self.done_after, self.waited, self.terminated = 0, done_after, False, False

    def poll(self):
        self.polls += 1
        return 0 if self.waited or self.polls > self.done_after else None

    def wait(self):
        self.waited = True
        return 0

    def terminate(self):
        self.terminated = True


def test_it_starts_only_while_the_loop_is_not_cached(tmp_path, monkeypatch):
    started = []
    monkeypatch.setattr(precompile.subprocess, "Popen", lambda cmd, **kw: started.append((cmd, kw)) or _Proc())
    monkeypatch.setattr(_cache, "_BACKGROUND", [])
    cache = tmp_path / "numba-x"
    cache.mkdir()
    monkeypatch.setattr(numba.config, "CACHE_DIR", str(cache))
    assert precompile.start() is True
    cmd, kw = started[0]
    assert cmd[1:] == ["-m", "ffsm.precompile"] and kw["env"]["FFSM_CACHE_DIR"] == str(tmp_path)
    assert precompile.start() is False  # one at a time
    monkeypatch.setattr(_cache, "_BACKGROUND", [])
    (cache / "sim_0").mkdir()
    (cache / "sim_0" / "loop.run_chunk-150.py311.nbi").touch()
    assert precompile.start() is False and len(started) == 1  # cached: nothing to compile
    monkeypatch.setenv("FFSM_PRECOMPILE", "0")
    (cache / "sim_0" / "loop.run_chunk-150.py311.nbi").unlink()
    assert precompile.start() is False and len(started) == 1


def test_a_run_waits_for_it_and_an_exit_ends_it(monkeypatch):
    running, done = _Proc(done_after=10**9), _Proc()
    monkeypatch.setattr(_cache, "_BACKGROUND", [done, running])
    _cache.wait_for_the_loop()
    assert running.waited and not done.waited and _cache._BACKGROUND == []
    late = _Proc(done_after=10**9)
    monkeypatch.setattr(_cache, "_BACKGROUND", [late])
    _cache.stop_compiling_elsewhere()
    assert late.terminated and _cache._BACKGROUND == []


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="fork, /proc")
def test_a_process_forked_from_the_runs_process_waits_for_its_compile_too(monkeypatch):
    """A sweep's warm-up runs in a child forked from the sweep's process (ffsm.sweep.execute), which is not the
    background compile's parent and cannot wait for it: it reads the compile's state in /proc and waits for it to
    end (else it would compile the loop a second time beside it), and at its end leaves it to its parent."""
    import os
    import subprocess
    import time

    monkeypatch.setattr(_cache, "_BACKGROUND", [])
    proc = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(1.0)"])
    _cache.compiling_elsewhere(proc)
    read, write = os.pipe()
    pid = os.fork()
    if pid == 0:  # the forked child: never returns into pytest
        code = 1
        try:
            t0 = time.monotonic()
            _cache.wait_for_the_loop()
            os.write(write, f"{time.monotonic() - t0:.3f}".encode())
            code = 0
        finally:
            os._exit(code)
    os.close(write)
    with os.fdopen(read) as fh:
        waited = float(fh.read() or "nan")
    assert os.waitpid(pid, 0)[1] == 0
    assert 0.5 < waited < 30, waited  # it waited for the compile to end, not a moment more than needed
    assert _cache._BACKGROUND == [proc] and proc.wait() == 0  # the parent's still, and ended
    _cache.wait_for_the_loop()
    assert _cache._BACKGROUND == []


@pytest.mark.parametrize("argv, starts", [(["ffsm", "run", "x.toml"], True), (["ffsm", "reproduce"], True),
                                          (["ffsm", "run", "--help"], False), (["ffsm", "view", "r.nc"], False),
                                          (["ffsm"], False)])
def test_the_commands_that_run_the_loop_start_it(monkeypatch, argv, starts):
    from ffsm import cli

    calls = []
    monkeypatch.setattr(precompile, "start", lambda: calls.append(1) or True)
    cli._precompile(argv)
    assert bool(calls) == starts


def test_simulate_waits_for_it_before_the_first_sample(monkeypatch):
    case = load(SCENARIO_DIR / "p2_nominal.toml")
    order = []
    real = simulate_module.run_chunk
    monkeypatch.setattr(simulate_module, "run_chunk", lambda *a: order.append("loop") or real(*a))
    proc = _Proc(done_after=10**9)
    proc.wait = lambda: order.append("waited") or setattr(proc, "waited", True)
    monkeypatch.setattr(_cache, "_BACKGROUND", [proc])
    simulate_case(case, "PPASTDO", horizon=0.01)
    assert order[:2] == ["waited", "loop"]
    assert proc.waited and _cache._BACKGROUND == []
