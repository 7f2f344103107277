"""A graceful stop on SIGTERM, the signal that `timeout`, batch schedulers and pre-empting hosts send
before they kill. The host loop finishes the epoch in flight, saves a checkpoint of it and raises
``Stopped``, so that ``--resume`` loses nothing; a kill without warning between checkpoints costs up to
``checkpoint_every`` epochs."""

from __future__ import annotations

import contextlib
import signal
import threading


# What a shell reports for a process that SIGTERM ended: callers can treat both alike.
STOPPED_EXIT_CODE = 128 + signal.SIGTERM


class Stopped(Exception):
    """Raised by a host loop after it checkpointed the epoch during which SIGTERM arrived (``resumable``), or
    by a command stopped before its first epoch, which left nothing to resume."""

    def __init__(self, message: str, resumable: bool = True):
        super().__init__(message)
        self.resumable = resumable


# Said where a SIGTERM arrives with no training epoch in flight: during set-up, a compile or an evaluation.
EARLY_STOP = "SIGTERM outside a training epoch: stopped; what was checkpointed before it is kept"


def _stopped_early(signum, frame):
    raise Stopped(EARLY_STOP, resumable=False)


@contextlib.contextmanager
def sigterm_stops_setup():
    """Outside a training loop, which takes SIGTERM over (``sigterm_requests_stop``), a SIGTERM during imports,
    set-up, a compile or an evaluation raises ``Stopped`` (not resumable) instead of ending the process
    silently; the previous handler comes back on exit. Only in the main thread, where Python installs signal
    handlers."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGTERM, _stopped_early)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


@contextlib.contextmanager
def sigterm_requests_stop():
    """Yield a function saying whether SIGTERM arrived since entry; the previous handler comes back on
    exit. Python installs signal handlers only in the main thread: elsewhere the function says no."""
    if threading.current_thread() is not threading.main_thread():
        yield lambda: False
        return
    arrived = []
    previous = signal.signal(signal.SIGTERM, lambda signum, frame: arrived.append(signum))
    try:
        yield lambda: bool(arrived)
    finally:
        signal.signal(signal.SIGTERM, previous)


@contextlib.contextmanager
def sigterm_waits_once_started(what: str):
    """Yield ``start()``. Before it is called a SIGTERM inside the block stops at once (``Stopped``, not
    resumable); after it the signal is held until the block ends without error, and then raises ``Stopped``
    saying that ``what`` finished first. For work that a signal cannot cut short once started (one compiled
    call, during which Python runs no handler) and whose result would otherwise be thrown away seconds
    before it is written. Only in the main thread, where Python installs signal handlers."""
    state = {"started": False, "arrived": False}
    if threading.current_thread() is not threading.main_thread():
        yield lambda: None
        return

    def held(signum, frame):
        if not state["started"]:
            _stopped_early(signum, frame)
        state["arrived"] = True

    previous = signal.signal(signal.SIGTERM, held)
    try:
        yield lambda: state.update(started=True)
    finally:
        signal.signal(signal.SIGTERM, previous)
    if state["arrived"]:
        raise Stopped(f"SIGTERM during {what}: stopped once it had finished and its files were written",
                      resumable=False)
