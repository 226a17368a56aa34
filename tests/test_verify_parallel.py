"""The auto gains' verification runs on every core (ffsm._forked, THEORY §10c step 4): the same verdict, gains,
margins and notes bit for bit as the runs one after the other, no pool inside a sweep's worker, and a Ctrl-C
that stops it."""

from __future__ import annotations

import contextlib
import os
import re
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from ffsm import _cache, _forked
from ffsm.scenario.load import build, build_trajectory, sizing_inputs
from ffsm.sim import gain_check

ROOT = Path(__file__).parents[1]
SCEN = ROOT / "scenarios"
MANY = _forked._cores() >= 2 and sys.platform.startswith("linux")


def _case(horizon=3.0, rho_inf=0.0005, Ts=0.004, amplitude=5.0):
    """P2 uncertain on auto, short, with a funnel too tight for PP-SMC at this T_s under a larger disturbance: a
    verification round stops at its seventh run, thin (the runs after it are not part of the verdict)."""
    text = (SCEN / "p2_uncertain.toml").read_text(encoding="utf-8")
    text = re.sub(r"(?m)^gains = .*$", 'gains = "auto"', text)
    for a, b in (("horizon = 20.0", f"horizon = {horizon!r}"), ("rho_inf = 0.005", f"rho_inf = {rho_inf!r}"),
                 ("Ts = 0.001", f"Ts = {Ts!r}"), ("amplitude = 0.5", f"amplitude = {amplitude!r}")):
        assert a in text
        text = text.replace(a, b)
    return build(text, "p2_parallel.toml", SCEN)


def _sized(case, kind):
    unc, dist = sizing_inputs(case)
    k = case.sim_kwargs
    return gain_check.size_gains(
        case.nominal, case.task, case.funnel, case.trajectory, Ts=k["Ts"], horizon=k["horizon"], theta0=k["theta0"],
        uncertainty=unc, disturbance=dist, controllers=(kind,), dtheta0=k["dtheta0"], momentum0=k["momentum0"],
        advise=False, trajectory_for=lambda m: build_trajectory(case.scenario, m, case.task, case.source))[kind]


@pytest.mark.skipif(not MANY, reason="one core, or no fork: the verification runs in order here")
def test_the_verification_on_every_core_is_the_sequential_one_bit_for_bit(monkeypatch, tmp_path):
    case = _case()
    pids = tmp_path / "pids"
    pids.mkdir()
    original = gain_check.run_one

    def run_one(*a, **k):  # inherited by the forked workers: each says which process ran it
        (pids / f"{os.getpid()}-{time.monotonic_ns()}").touch()
        return original(*a, **k)

    monkeypatch.setattr(gain_check, "run_one", run_one)
    got = {}
    for workers in ("1", "2"):
        monkeypatch.setenv("FFSM_VERIFY_WORKERS", workers)
        for p in pids.iterdir():
            p.unlink()
        got[workers] = _sized(case, "PPSMC")
        ran = {p.name.split("-")[0] for p in pids.iterdir()}
        if workers == "1":
            assert ran == {str(os.getpid())}
        else:  # every run in a worker, and more than one worker
            assert str(os.getpid()) not in ran and len(ran) >= 2, ran
    seq, par = got["1"], got["2"]
    assert not seq.feasible and 1 < len(seq.verification) < 8  # the round stopped at a thin run, not the first
    assert seq.feasible == par.feasible and seq.notes == par.notes
    assert seq.gains.keys() == par.gains.keys()
    for g in seq.gains:
        assert np.array_equal(np.asarray(seq.gains[g]), np.asarray(par.gains[g])), g
    assert [v.label for v in seq.verification] == [v.label for v in par.verification]
    for a, b in zip(seq.verification, par.verification, strict=True):
        assert a.status == b.status
        assert np.array_equal(a.margin, b.margin) and np.array_equal(a.past_limits, b.past_limits)


def test_a_pool_worker_runs_its_verification_in_order(monkeypatch):
    """Inside a worker (a sweep's sample, a verification run) no pool is started: one worker, the plain loop."""
    monkeypatch.delenv("FFSM_VERIFY_WORKERS", raising=False)
    if MANY:
        assert _forked.workers(8) >= 2
    assert _forked.workers(1) == 1
    monkeypatch.setitem(_forked._state, "worker", True)
    assert _forked.workers(8) == 1
    seen = []
    assert list(_forked.in_order(lambda i: seen.append(os.getpid()) or i * i, 5)) == [0, 1, 4, 9, 16]
    assert seen == [os.getpid()] * 5


@pytest.mark.skipif(not MANY, reason="one core, or no fork: the verification runs in order here")
def test_the_sweeps_workers_say_they_are_workers():
    """_forked.worker_init (a sweep's workers' initializer) marks the process: its sample's sizing starts no pool."""
    import concurrent.futures as cf
    import multiprocessing as mp

    from ffsm._forked import worker_init

    with cf.ProcessPoolExecutor(1, mp_context=mp.get_context("fork"), initializer=worker_init,
                                initargs=(os.getpid(),)) as pool:
        assert pool.submit(_forked.workers, 8).result() == 1


@pytest.mark.skipif(not MANY, reason="one core, or no fork: the verification runs in order here")
def test_ctrl_c_stops_the_runs_on_every_core_and_leaves_no_worker(tmp_path):
    """A SIGINT while the workers compute: KeyboardInterrupt in the parent within seconds, every worker gone."""
    script = tmp_path / "ctrl_c.py"
    script.write_text(textwrap.dedent(f"""
        import os, sys, time
        sys.path.insert(0, {str(ROOT / "src")!r})
        from ffsm import _cache, _forked

        def task(i):
            with open({str(tmp_path / "workers")!r}, "a") as fh:
                fh.write(f"{{os.getpid()}}\\n")
            time.sleep(600)
            return i

        try:
            for x in _forked.in_order(task, 4):
                pass
        except KeyboardInterrupt:
            print("interrupted", flush=True)
            sys.exit(1)
        print("finished")
    """), encoding="utf-8")
    proc = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        _interrupt_and_check(proc, tmp_path)
    finally:  # a failed check leaves no process behind
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
        for pid in (int(x) for x in (tmp_path / "workers").read_text().split()) if (tmp_path / "workers").exists() \
                else ():
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)


def _interrupt_and_check(proc, tmp_path):
    t0 = time.monotonic()
    while time.monotonic() - t0 < 120 and not ((tmp_path / "workers").exists()
                                                and len((tmp_path / "workers").read_text().split()) >= 2):
        time.sleep(0.1)
    workers = [int(x) for x in (tmp_path / "workers").read_text().split()]
    assert len(workers) >= 2, (workers, time.monotonic() - t0)
    t1 = time.monotonic()
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 1 and out.strip() == "interrupted", (proc.returncode, out, err)
    assert time.monotonic() - t1 < 30, (time.monotonic() - t1, err)  # not the 600 s the tasks would take
    # an ended worker whose parent exited first waits for the system's first process to reap it: a zombie (Z)
    # computes nothing and holds no memory, so it counts as gone
    gone = (None, "Z", "X")
    assert [(pid, _cache.process_state(pid)) for pid in workers if _cache.process_state(pid) not in gone] == [], err


@pytest.mark.skipif(not MANY, reason="one core, or no fork: the verification runs in order here")
def test_a_sample_starts_no_pool_whatever_executor_runs_it(monkeypatch):
    """A Dask worker is not one of our pool's (no initializer marks it) and runs tasks in threads: while a sweep's
    sample runs, in any process or thread, its sizing runs in order; two samples side by side, one ending does not
    unmark the other; after them, every core again."""
    import threading

    from ffsm.sweep import job

    monkeypatch.delenv("FFSM_VERIFY_WORKERS", raising=False)
    monkeypatch.setattr(job, "_run_sample", lambda j: _forked.workers(8))
    assert job.run_sample(None) == 1
    assert _forked.workers(8) >= 2
    inside, release, seen = threading.Event(), threading.Event(), []

    def long_sample():
        with _forked.running_a_sample():
            inside.set()
            release.wait(10)

    t = threading.Thread(target=long_sample)
    t.start()
    inside.wait(10)
    assert job.run_sample(None) == 1  # this sample ended while the other still runs
    seen.append(_forked.workers(8))
    release.set()
    t.join(10)
    assert seen == [1] and _forked.workers(8) >= 2
