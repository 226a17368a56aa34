"""Independent computations of one process run on every core: forked workers, results in order.

:func:`in_order` yields ``task(0)``, ``task(1)``, … ``task(n − 1)`` in that order, each computed in a worker
forked from this process (Linux), so that the task — a closure over models, trajectories and compiled
kernels that could not be pickled — is inherited, not sent: only the index goes out and the result comes
back. The results are those of the sequential loop bit for bit (the same code on the same inputs in a copy
of the same process). The consumer may stop early (``break``): the tasks not yet started are cancelled and
the workers ended. A Ctrl-C reaches the parent alone (the workers ignore SIGINT, as a sweep's do,
:func:`worker_init`), which ends the workers within seconds and raises KeyboardInterrupt.

Where forking is not possible or not useful it is the plain loop: one core, one task, no ``fork`` start
method, or inside a worker already (one of these tasks, a sweep's pool worker, or while a sweep's sample runs
here, :func:`running_a_sample`, wherever its executor put it): a pool never starts a pool.
``FFSM_VERIFY_WORKERS`` caps the workers (``1``: the sequential loop), :func:`workers` says how many.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import os
import sys
import threading
from collections.abc import Callable, Iterator

_ENV = "FFSM_VERIFY_WORKERS"
_state = {"worker": False, "task": None, "samples": 0}
_samples_lock = threading.Lock()


def mark_worker() -> None:
    """This process is a pool's worker (a sweep's or :func:`in_order`'s): it starts no pool of its own."""
    _state["worker"] = True


@contextlib.contextmanager
def running_a_sample():
    """While a sweep's sample runs here — in a local pool's worker, a Dask worker (whose processes no
    initializer of ours marks, and which run tasks in threads) or in the sweep's own process — its sizing
    starts no pool: a sample is already one of many run side by side. A count, not a flag, so that a
    thread's sample ending does not unmark another's still running."""
    with _samples_lock:
        _state["samples"] += 1
    try:
        yield
    finally:
        with _samples_lock:
            _state["samples"] -= 1


def _cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def workers(n: int) -> int:
    """How many workers :func:`in_order` starts for ``n`` tasks (1: it runs them here, in order)."""
    import multiprocessing as mp

    if _state["worker"] or _state["samples"] > 0 or mp.current_process().daemon \
            or "fork" not in mp.get_all_start_methods() or not sys.platform.startswith("linux"):
        return 1
    most = _cores()
    cap = os.environ.get(_ENV, "").strip()
    if cap:
        try:
            most = min(most, max(1, int(cap)))
        except ValueError:
            pass  # an unreadable cap is no cap: every core
    return max(1, min(most, int(n)))


def worker_init(parent: int) -> None:
    """Pool workers leave Ctrl-C to the parent, which stops the sweep and keeps what is stored, and die
    with it (a SIGKILLed sweep leaves no orphan workers; on Linux, through PR_SET_PDEATHSIG)."""
    import signal

    mark_worker()  # a sample's own sizing runs its verification here, in order: no pool inside a pool
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            import ctypes

            ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG = 1
        if os.getppid() != parent:  # the parent died before prctl took effect
            os._exit(0)


JOIN = 2.0  # s: the longest close(cancel=True) waits for a worker process or the pool's own thread


def stop_processes(procs) -> None:
    """End worker processes now: SIGTERM, then SIGKILL those still alive after a short wait."""
    for p in procs:
        with contextlib.suppress(OSError, ValueError, AttributeError):
            p.terminate()
    for p in procs:
        with contextlib.suppress(OSError, ValueError, AttributeError, AssertionError):
            p.join(timeout=JOIN)
            if p.is_alive():
                p.kill()
                p.join(timeout=JOIN)


def _call(i: int):
    return _state["task"](i)


def in_order(task: Callable[[int], object], n: int) -> Iterator:
    """``task(i)`` for i = 0 … n − 1, yielded in order (module docstring)."""
    k = workers(n)
    if k <= 1:
        for i in range(n):
            yield task(i)
        return
    import multiprocessing as mp

    _state["task"] = task  # the workers fork at the first submit and inherit it
    pool = cf.ProcessPoolExecutor(k, mp_context=mp.get_context("fork"), initializer=worker_init,
                                  initargs=(os.getpid(),))
    done = False
    try:
        futures = [pool.submit(_call, i) for i in range(n)]
        for f in futures:
            yield f.result()
        done = True
    finally:
        _state["task"] = None
        if done:
            pool.shutdown(wait=True)
        else:  # stopped early, by the consumer, an error or a Ctrl-C: end the workers now
            procs = list((getattr(pool, "_processes", None) or {}).values())
            pool.shutdown(wait=False, cancel_futures=True)
            stop_processes(procs)
            manager = getattr(pool, "_executor_manager_thread", None)
            if manager is not None:
                with contextlib.suppress(RuntimeError):
                    manager.join(timeout=2.0)


__all__ = ["in_order", "workers", "mark_worker", "worker_init", "stop_processes", "JOIN"]
