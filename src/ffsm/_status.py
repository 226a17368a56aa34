"""A live line on stderr for a wait the command line would otherwise spend in silence; one line per stage
when stderr is a pipe or a log file.

``with waiting("sizing PPASTDO's gains …") as say:`` shows the text with a spinner and the
seconds elapsed (rich's live display) while the block runs, then removes it, so that the
command's result line takes its place; ``say(line)`` replaces the text as the work moves on
(which verification run, which candidate T_s). It shows only when the command line turned it on
(:func:`enable`, which ``ffsm`` does) and stderr is a terminal. The elapsed time is the one measured,
so the line never promises a duration. :func:`kept_live` keeps a line another module draws (the
study's progress bar, the compile line) live: redrawn every half second, so that its elapsed time
moves while nothing else happens.

When the command line turned it on and stderr is *not* a terminal (``ffsm check … 2> log``, a CI job,
a test reading stderr), each stage is one line instead, written as it begins and never rewritten:
``ffsm: progress [12.3 s]: TEXT``, the seconds since the command started. A stage is the block's text
and each ``say`` line that is not one run of a series (``…: run 3/8, …``: the line before the series
says how many there are), so a log shows the sizing, each verification round, each candidate of an
advice search and a study's phases, and is not flooded. Every such line starts with
:data:`PROGRESS`; a refusal stays the one ``ffsm: error: …`` line, after them. A library call gets
nothing.
"""

from __future__ import annotations

import contextlib
import re
import sys
import time
from collections.abc import Callable, Iterator

_on = {"enabled": False, "active": False, "compiling": False, "t0": None}
TICK = 0.5  # s between the redraws of a line kept live (kept_live)
PROGRESS = "ffsm: progress"  # the start of every stage line a pipe or a log file gets
_STEP = re.compile(r": run \d+/\d+\b")  # a say line that is one run of a series: not a stage of its own


def enable(on: bool = True) -> None:
    """Turn the live lines on (the ``ffsm`` command does) or off (the default, for library use); the stage lines'
    seconds count from the last call that turned them on (the command's start)."""
    _on["enabled"] = bool(on)
    if on:
        _on["t0"] = time.monotonic()


def enabled() -> bool:
    """Whether the command line turned the live lines on (:func:`enable`)."""
    return _on["enabled"]


def on_a_terminal(stream=None) -> bool:
    """Whether the command line turned the live lines on and ``stream`` (stderr) is a terminal."""
    stream = sys.stderr if stream is None else stream
    try:
        tty = stream.isatty()
    except (AttributeError, ValueError):
        tty = False
    return _on["enabled"] and tty


@contextlib.contextmanager
def kept_live(redraw: Callable[[], None], *, during_compiles: bool = False) -> Iterator[None]:
    """While the block runs, call ``redraw()`` every :data:`TICK` seconds from a daemon thread (a progress bar's
    ``refresh``), so that a line which changes only at events still shows time passing; paused while the compile
    line has the terminal (``during_compiles``: this is that line) or a :func:`waiting` line shows."""
    import threading

    stop = threading.Event()

    def tick():
        while not stop.wait(TICK):
            if _on["active"] or (_on["compiling"] and not during_compiles):
                continue
            with contextlib.suppress(Exception):  # a redraw is never worth an error
                redraw()

    thread = threading.Thread(target=tick, name="ffsm-live-line", daemon=True)
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join(timeout=2 * TICK)


def logged() -> bool:
    """Whether a :func:`waiting` block writes stage lines: enabled and stderr not a terminal."""
    try:
        tty = sys.stderr.isatty()
    except (AttributeError, ValueError):
        tty = False
    return _on["enabled"] and not tty


def stage(text: str) -> None:
    """One stage line on stderr (a pipe's or a log file's): ``ffsm: progress [T s]: text``."""
    t0 = _on["t0"] if _on["t0"] is not None else time.monotonic()
    text = text.removeprefix("ffsm: ")
    with contextlib.suppress(OSError, ValueError):  # a closed stderr is never worth an error
        print(f"{PROGRESS} [{time.monotonic() - t0:.1f} s]: {text}", file=sys.stderr, flush=True)


def shown() -> bool:
    """Whether a :func:`waiting` block would show its line now: enabled, stderr a terminal, none showing."""
    try:
        tty = sys.stderr.isatty()
    except (AttributeError, ValueError):
        tty = False
    return _on["enabled"] and tty and not _on["active"]


@contextlib.contextmanager
def waiting(text: str) -> Iterator[Callable[[str], None]]:
    """Show ``text`` as a live line on stderr while the block runs (module docstring); nested blocks show the
    outer line only. Yields ``say(line)``, which replaces the text (a no-op when nothing shows)."""
    if not shown():
        if not logged():
            yield lambda line: None
            return
        stage(text)
        last = [text]

        def say(line: str) -> None:
            if _STEP.search(line) or line == last[0]:
                return
            last[0] = line
            stage(line)

        yield say
        return
    from rich.console import Console
    from rich.progress import Progress, SpinnerColumn, TextColumn, TimeElapsedColumn

    bar = Progress(SpinnerColumn(), TextColumn("{task.description}"), TimeElapsedColumn(),
                   console=Console(file=sys.stderr), transient=True)
    _on["active"] = True
    try:
        with bar:
            task = bar.add_task(text, total=None)
            yield lambda line: bar.update(task, description=line)
    finally:
        _on["active"] = False
