"""A Ctrl-C that is never lost.

CPython runs a signal's Python handler at the next bytecode the main thread executes, which may be inside a
finaliser or a weakref callback the garbage collector runs (a ``WeakKeyDictionary``'s ``remove``, an
object's ``__del__``). A KeyboardInterrupt raised there is printed as "Exception ignored in …" and dropped:
the study goes on as though no Ctrl-C had come (seen: ``ffsm tune`` ran ten more seconds to its end).

While :func:`recorded` lasts, SIGINT is recorded as well as raised; a long computation calls :func:`check`
between its steps (a study between its sweeps, a run between its windows), which raises the KeyboardInterrupt
again if one was recorded. A sweep's own handler (:func:`ffsm.sweep.run.stop_on_sigint`) records it too.
Only the main thread's default handler is replaced: a handler the caller installed is left alone.
"""

from __future__ import annotations

import contextlib
import functools
import signal
import threading

_seen = threading.Event()
_depth = 0


def record() -> None:
    """Note that a SIGINT came (for :func:`check`)."""
    _seen.set()


def _handler(signum, frame):
    _seen.set()
    raise KeyboardInterrupt


@contextlib.contextmanager
def recorded():
    """SIGINT raises KeyboardInterrupt and is recorded while this lasts (nested: the outermost clears the record
    and restores the handler)."""
    global _depth
    main = threading.current_thread() is threading.main_thread()
    install = main and _depth == 0 and signal.getsignal(signal.SIGINT) is signal.default_int_handler
    if main and _depth == 0:
        _seen.clear()
    previous = signal.signal(signal.SIGINT, _handler) if install else None
    _depth += main
    try:
        yield
    finally:
        _depth -= main
        if install:
            signal.signal(signal.SIGINT, previous)
        if main and _depth == 0:
            _seen.clear()  # outside, check() never raises: a caller that caught the Ctrl-C goes on


def check() -> None:
    """Raise KeyboardInterrupt if a SIGINT was recorded since the outermost :func:`recorded` began (never
    outside it)."""
    if _depth and _seen.is_set():
        raise KeyboardInterrupt


def interruptible(fn):
    """``fn`` run inside :func:`recorded`, checked once more as it returns: a study a lost Ctrl-C reached on its
    last step raises KeyboardInterrupt rather than returning as though none had come."""
    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with recorded():
            out = fn(*args, **kwargs)
            check()
            return out
    return wrapper


__all__ = ["recorded", "check", "record", "interruptible"]
