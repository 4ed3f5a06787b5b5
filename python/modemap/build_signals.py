"""Stopping a build cleanly: SIGINT, SIGTERM and SIGHUP end it between two samples, and a
checkpoint being written is never cut off.

The first signal only sets ``pending``; the builder checks it after each sample and raises
``BuildInterrupted`` there, so the checkpoint then holds a map between two samples, from which
--resume continues bit for bit. A second signal raises at once. Signal handlers exist only in
the main thread; elsewhere (a build in a thread) the guard does nothing.
"""
from __future__ import annotations

import contextlib
import signal
import threading

STOP_SIGNALS = (signal.SIGTERM, signal.SIGHUP, signal.SIGINT)


class BuildInterrupted(KeyboardInterrupt):
    """SIGINT / SIGTERM / SIGHUP during a build (raised between two samples; the checkpoint is
    written before it leaves ``MapBuilder.run``)."""

    def __init__(self, signum):
        super().__init__(signum)
        self.signum = signum


def _in_main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


class SignalGuard:
    """``install()`` the handlers, ``raise_if_pending()`` between samples, ``restore()`` the
    previous handlers at the end."""

    def __init__(self):
        self.pending = None
        self._old: dict = {}

    def install(self):
        self.pending = None
        if not _in_main_thread():
            return

        def handler(signum, frame):
            if self.pending is None:
                self.pending = signum
            else:
                raise BuildInterrupted(signum)

        for sig in STOP_SIGNALS:
            self._old[sig] = signal.signal(sig, handler)

    def restore(self):
        for sig, h in self._old.items():
            signal.signal(sig, h)
        self._old = {}

    def raise_if_pending(self):
        if self.pending is not None:
            raise BuildInterrupted(self.pending)


@contextlib.contextmanager
def signals_deferred():
    """Stop signals wait until the block ends (a checkpoint is written and renamed into place)."""
    if not _in_main_thread():
        yield
        return
    mask = set(STOP_SIGNALS)
    signal.pthread_sigmask(signal.SIG_BLOCK, mask)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_UNBLOCK, mask)
