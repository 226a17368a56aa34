"""A live line on stderr for a wait the command line would otherwise spend in silence.

``with waiting("sizing PPASTDO's gains …") as say:`` shows the text with a spinner and the
seconds elapsed (rich's live display) while the block runs, then removes it, so that the
command's result line takes its place; ``say(line)`` replaces the text as the work moves on
(which verification run, which candidate T_s). It shows only when the command line turned it on
(:func:`enable`, which ``ffsm`` does) and stderr is a terminal: a library call, a pipe, a
log file or a test reading stderr gets nothing. The elapsed time is the one measured, so the
line never promises a duration. :func:`kept_live` keeps a line another module draws (the study's
progress bar, the compile line) live: redrawn every half second, so that its elapsed time moves
while nothing else happens.
"""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Callable, Iterator

_on = {"enabled": False, "active": False, "compiling": False}
TICK = 0.5  # s between the redraws of a line kept live (kept_live)


def enable(on: bool = True) -> None:
    """Turn the live lines on (the ``ffsm`` command does) or off (the default, for library use)."""
    _on["enabled"] = bool(on)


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
        yield lambda line: None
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
