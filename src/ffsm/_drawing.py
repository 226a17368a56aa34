"""A study's run figures drawn in helper processes while its runs go on (issue 23).

With the kernels cached, ``ffsm reproduce`` spent 23 of its 28 s in matplotlib drawing its 67 run figures
(0.33 s each) in the one process that also runs the study; a run takes a tenth of a second. :class:`Drawers`
hands each run's figures to a pool of processes (one per core, at most two) and the study goes on to its next
run; :meth:`Drawers.wait` waits for them and returns the first error a drawing met. The figures are those
the study's own process would draw (tests/test_study_drawing.py compares the files byte for byte).

The helpers ignore Ctrl-C: a study stopped by it still draws the figures of the runs it finished, which are
already on their way. On one core, or when the pool cannot start, the figures are drawn in the study's
process as before.
"""

from __future__ import annotations

import concurrent.futures as cf
import signal
import sys
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path

MAX_HELPERS = 2


def _ignore_ctrl_c() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def draw_run_figures(ds, out_dir: str) -> list[str]:
    """A run's PNGs (:func:`ffsm.results.figures.save_run_figures`) in ``out_dir``; their paths."""
    from .results.figures import save_run_figures

    return [str(p) for p in save_run_figures(ds, out_dir)]


def helpers_here() -> int:
    """How many helper processes a study's drawing may use here: one per core this process may use
    (:func:`ffsm.sweep.execute.default_workers`), at most MAX_HELPERS, none on one core."""
    from .sweep.execute import default_workers

    cores = default_workers()
    return 0 if cores < 2 else min(MAX_HELPERS, cores)


class Drawers:
    """Where a study's run figures are drawn: ``draw(ds, out_dir)`` returns at once when helpers draw."""

    def __init__(self, runs: int):
        self.pool = None
        self.futures: list[cf.Future] = []
        helpers = helpers_here() if runs > 1 else 0
        if helpers:
            import multiprocessing as mp

            # fork where it is safe and cheap (Linux): the helpers start with ffsm and matplotlib imported
            method = "fork" if sys.platform.startswith("linux") and "fork" in mp.get_all_start_methods() else None
            try:
                self.pool = cf.ProcessPoolExecutor(helpers, mp_context=mp.get_context(method),
                                                   initializer=_ignore_ctrl_c)
            except (OSError, ValueError):
                self.pool = None

    def draw(self, ds, out_dir: Path) -> cf.Future | None:
        """Draw a run's figures: handed to a helper (its future returned), else here (None, once drawn)."""
        if self.pool is None:
            draw_run_figures(ds, str(out_dir))
            return None
        try:
            fut = self.pool.submit(draw_run_figures, ds, str(out_dir))
        except RuntimeError:  # the pool broke (a helper killed): draw here
            draw_run_figures(ds, str(out_dir))
            return None
        self.futures.append(fut)
        return fut

    def wait(self) -> BaseException | None:
        """Wait for every figure handed out and end the helpers; the first error a drawing met (after all have
        ended), or None. Ctrl-C while waiting ends the helpers at once and is raised."""
        error = None
        try:
            for fut in self.futures:
                try:
                    fut.result()
                except BrokenProcessPool as exc:  # a helper died: say so, the runs' results are written
                    error = error or RuntimeError(f"a figure helper process died ({exc}); the runs' results "
                                                  "and metrics are written, some figures are missing")
                except Exception as exc:  # noqa: BLE001 - returned, the first one
                    error = error or exc
        except KeyboardInterrupt:  # Ctrl-C again while waiting: stop drawing now
            self._stop()
            raise
        self.futures.clear()
        if self.pool is not None:
            self.pool.shutdown(wait=True)
            self.pool = None
        return error

    def _stop(self) -> None:
        """End the helpers at once: the figures not drawn yet are not drawn."""
        pool, self.pool = self.pool, None
        if pool is None:
            return
        procs = list((getattr(pool, "_processes", None) or {}).values())
        pool.shutdown(wait=False, cancel_futures=True)
        for proc in procs:
            if proc.is_alive():
                proc.terminate()
