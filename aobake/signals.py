"""Ctrl-C and SIGTERM as exceptions that cannot be lost, for the commands.

``install()`` (the CLI calls it before parsing anything) makes SIGINT raise ``Interrupted``
and SIGTERM raise ``Terminated``, and remembers the signal. Neither is a
``KeyboardInterrupt``, which click would turn into "Aborted!" and status 1; both are
``BaseException``s, so ``finally`` blocks and ``except BaseException`` clean-ups still run. Some
libraries swallow either: trimesh imports its optional parts inside ``except BaseException``,
so a Ctrl-C during that import used to vanish and the bake ran to the end. ``check()`` raises
the remembered signal again; the thread-pool loop (``parallel.run_chunks``) and every stage
report call it, so a swallowed signal stops the run at the next chunk or stage.

Nothing here acts until ``install()`` is called: the API keeps Python's own handling.
"""

from __future__ import annotations

import signal
import threading


class Interrupted(BaseException):
    """SIGINT (Ctrl-C) once ``install()`` ran."""


class Terminated(BaseException):
    """SIGTERM once ``install()`` ran."""


_caught: list[int] = []  # the signals seen since install(), in order


def install():
    """Handle SIGINT and SIGTERM as above; returns a callable that restores the previous
    handlers. Outside the main thread (embedded use) it changes nothing."""
    if threading.current_thread() is not threading.main_thread():
        return lambda: None
    old = {s: signal.signal(s, _handler) for s in (signal.SIGINT, signal.SIGTERM)}
    _caught.clear()

    def restore():
        for s, handler in old.items():
            signal.signal(s, handler)
        _caught.clear()

    return restore


def caught() -> int | None:
    """The first signal seen since ``install()`` (``signal.SIGINT`` or ``SIGTERM``), or None."""
    return _caught[0] if _caught else None


def check() -> None:
    """Raise the signal seen since ``install()`` again, if any: one a library swallowed ends
    the run here. A no-op off the main thread, whose exceptions would only fail a chunk."""
    if _caught and threading.current_thread() is threading.main_thread():
        _raise(_caught[0])


def _handler(signum, frame):
    _caught.append(signum)
    # Raised inside importlib's own code (a module lock's weakref callback, between a
    # module's creation and its entry in sys.modules) the exception is printed as
    # "Exception ignored" with a traceback and lost, or leaves a module half made. There the
    # signal is only remembered: ``check()`` raises it at the next chunk or stage, and the
    # bake command checks once more before it writes anything.
    if frame is not None and frame.f_code.co_filename.startswith("<frozen importlib"):
        return
    _raise(signum)


def _raise(signum: int):
    raise Terminated() if signum == signal.SIGTERM else Interrupted()
