"""Where a sweep's samples run: a local process pool or a Dask cluster, behind one interface.

Execution. One code path behind a :class:`concurrent.futures.Executor`: a local
process pool (every core by default; forked after the parent has loaded the
compiled kernels, so a worker starts in milliseconds and is reused for many
samples) or, with ``scheduler=ADDRESS``, an existing Dask cluster through
``dask.distributed.Client(ADDRESS).get_executor()``. Both are a
:class:`SampleExecutor`: the run loop submits tasks, asks how many run at once,
asks whether an exception means the workers died under a task, rebuilds and closes,
and knows nothing else about either.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import os
import sys
from abc import ABC, abstractmethod
from collections.abc import Sequence

from .._forked import JOIN, stop_processes, worker_init
from ..errors import FfsmError
from ..scenario import Case
from ..sim import simulate


class SampleExecutor(ABC):
    """The interface of both executors: ``submit``, ``capacity``, ``workers_died``, ``gave_up``, ``rebuild``,
    ``close``."""

    executor: cf.Executor

    def submit(self, fn, *args) -> cf.Future:
        """Start ``fn(*args)`` on a worker (raises what :meth:`workers_died` recognizes if the pool is dead)."""
        return self.executor.submit(fn, *args)

    @property
    @abstractmethod
    def capacity(self) -> int:
        """How many tasks run at once."""

    def workers_died(self, exc: BaseException) -> bool:
        """``exc`` (from ``submit`` or a future) says the workers died under the task: rebuild, requeue it."""
        return False

    def gave_up(self, exc: BaseException) -> bool:
        """``exc`` says the executor gave up on the task itself (its workers kept dying)."""
        return False

    @abstractmethod
    def rebuild(self) -> None:
        """Replace dead workers (after :meth:`workers_died`)."""

    @abstractmethod
    def close(self, cancel: bool = False) -> None:
        """Stop; with ``cancel``, without waiting for the tasks in flight."""


def executor_for(workers: int | None, scheduler, case: Case, controllers: Sequence[str],
                 stop=None) -> SampleExecutor:
    """The Dask cluster at ``scheduler`` if given, else a local pool of ``workers`` (default: every core);
    ``stop``: the sweep's stop flag (a ``threading.Event`` a Ctrl-C sets), which the pool's warm-up watches."""
    return DaskExecutor(scheduler) if scheduler is not None else PoolExecutor(workers or default_workers(), case,
                                                                             controllers, stop)


def _warm(case: Case, controllers: Sequence[str], stop=None) -> None:
    """Load the compiled kernels (numba's on-disk cache) in this process before the pool forks from it (Linux).

    With a sweep's ``stop`` flag, whatever is not cached yet is compiled first in a child forked from this
    process (:func:`_compiled_aside`), and this process then loads it from the cache: a compile in this process,
    where no sample's end comes to look at the flag, would hold a Ctrl-C for its whole length (a minute on a
    first run), and interrupting numba's compile in the process that runs it leaves that process unable to
    compile the kernel again (seen: "no compiled object yet for <Library 'sense'>" at the next study)."""
    if stop is not None and not _compiled_aside(case, controllers, stop):
        return  # Ctrl-C: the sweep stops (``stop`` is set), this process's numba untouched
    _load(case, controllers)


def _load(case: Case, controllers: Sequence[str]) -> None:
    kw = dict(case.sim_kwargs, horizon=4 * case.sim_kwargs["Ts"])
    for kind in controllers:
        with contextlib.suppress(FfsmError):
            simulate(case.plant, case.controller(kind), case.trajectory, **kw)


def _compiled_aside(case: Case, controllers: Sequence[str], stop) -> bool:
    """:func:`_load` in a child forked from this process, which compiles what is not cached and saves it; True
    once it has ended, False when ``stop`` was set first (a Ctrl-C: the child is killed within 50 ms). The
    child ignores SIGINT and dies with this process (:func:`~ffsm._forked.worker_init`)."""
    import signal

    parent = os.getpid()
    pid = os.fork()
    if pid == 0:  # the child: never returns into the parent's code
        code = 1
        try:
            worker_init(parent)
            _load(case, controllers)
            code = 0
        finally:
            os._exit(code)
    ended = False
    try:
        while not ended:
            ended = os.waitpid(pid, os.WNOHANG)[0] != 0
            if not ended and stop.wait(0.05):
                return False
        return True
    finally:
        if not ended:
            with contextlib.suppress(OSError):
                os.kill(pid, signal.SIGKILL)
                os.waitpid(pid, 0)


def default_workers() -> int:
    """Every core this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def capped_workers(workers: int) -> tuple[int, str | None]:
    """(the local workers to start, a note when that is fewer than asked): at most one per core this process may
    use, since a sample is all computation (more processes only share the cores, each holding its memory)."""
    most = default_workers()
    if workers <= most:
        return int(workers), None
    return most, (f"--workers {workers}: this machine gives the sweep {most} core{'s' * (most != 1)}, so it starts "
                  f"{most} worker{'s' * (most != 1)}")


class PoolExecutor(SampleExecutor):
    """A local process pool that can be rebuilt when a worker dies (BrokenProcessPool)."""

    def __init__(self, workers: int, case: Case, controllers: Sequence[str], stop=None):
        import multiprocessing as mp

        self.workers = workers
        # fork where it is safe and cheap (Linux): the workers inherit the loaded kernels
        linux = sys.platform.startswith("linux") and "fork" in mp.get_all_start_methods()
        self.ctx = mp.get_context("fork" if linux else None)
        if self.ctx.get_start_method() == "fork":
            _warm(case, controllers, stop)  # forked workers inherit the loaded kernels
        self.executor = self._new()

    def _new(self) -> cf.Executor:
        return cf.ProcessPoolExecutor(self.workers, mp_context=self.ctx, initializer=worker_init,
                                      initargs=(os.getpid(),))

    @property
    def capacity(self) -> int:
        return self.workers

    def workers_died(self, exc: BaseException) -> bool:
        from concurrent.futures.process import BrokenProcessPool

        return isinstance(exc, BrokenProcessPool)

    def rebuild(self) -> None:
        self.executor.shutdown(wait=True, cancel_futures=True)
        self.executor = self._new()

    def close(self, cancel: bool = False) -> None:
        """Stop the pool; with ``cancel`` (Ctrl-C), within a few seconds whatever the workers are doing: the
        samples they were running are dropped (and rerun by the next invocation)."""
        if not cancel:
            self.executor.shutdown(wait=True, cancel_futures=True)
            return
        ex = self.executor
        procs = list((getattr(ex, "_processes", None) or {}).values())  # shutdown forgets them
        ex.shutdown(wait=False, cancel_futures=True)
        stop_processes(procs)
        manager = getattr(ex, "_executor_manager_thread", None)
        if manager is not None:  # it notices the dead workers and ends; never wait on it for long
            manager.join(timeout=JOIN)


class DaskExecutor(SampleExecutor):
    """An existing Dask cluster behind its concurrent.futures executor."""

    def __init__(self, address):
        try:
            from distributed import Client
        except ImportError as exc:
            raise FfsmError(f"--scheduler needs dask.distributed ({exc})") from None
        if isinstance(address, Client):
            self.client, self._own = address, False
        else:
            try:
                self.client, self._own = Client(address, timeout="20s"), True
            except (OSError, TimeoutError, ValueError) as exc:
                raise FfsmError(f"--scheduler {address}: cannot connect ({type(exc).__name__}: {exc})") from None
        self.executor = self.client.get_executor(pure=False)

    @property
    def capacity(self) -> int:
        return max(1, sum(self.client.nthreads().values()))

    def gave_up(self, exc: BaseException) -> bool:  # Dask retried the task on new workers, then stopped
        return type(exc).__name__ == "KilledWorker"

    def rebuild(self) -> None:  # Dask replaces dead workers itself
        pass

    def close(self, cancel: bool = False) -> None:
        with contextlib.suppress(Exception):
            self.executor.shutdown(wait=not cancel)
        if self._own:
            with contextlib.suppress(Exception):
                self.client.close()

