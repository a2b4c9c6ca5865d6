"""A long loop's stop on request: SIGTERM (a batch system's stop) or the first Ctrl-C asks the loop to end
at its next safe point -- where it can save what it has -- and a second Ctrl-C stops it at once.

    stop = StopRequest("run: stopping at the next sample ...", log).install()
    try:
        while ...:
            if stop.requested: save(); raise KeyboardInterrupt
    finally:
        stop.restore()

Used by ``factory.settle`` (ends the block of steps and saves the settling bed), the layered compaction fill
(ends at the next block; the last layer is saved) and ``runner.Run`` (ends the sample and saves a checkpoint).  Signal handlers can only be set in the main thread; elsewhere (a sweep's
worker thread) ``install`` does nothing and the signals keep their usual effect.
"""
from __future__ import annotations

import signal
import threading


class StopRequest:
    """``requested`` turns True at the first SIGTERM or Ctrl-C (``log(message)`` says so); a second Ctrl-C
    raises KeyboardInterrupt where the loop is."""

    def __init__(self, message: str, log):
        self.message, self.log = message, log
        self.requested = False
        self._old = {}

    def _handle(self, signum, frame):
        if self.requested and signum == signal.SIGINT:
            raise KeyboardInterrupt
        self.requested = True
        self.log(self.message)

    def install(self) -> "StopRequest":
        """Catch SIGTERM and SIGINT (from the main thread only); returns self."""
        if threading.current_thread() is threading.main_thread():
            self._old = {sig: signal.signal(sig, self._handle) for sig in (signal.SIGTERM, signal.SIGINT)}
        return self

    def restore(self):
        """Put back the signal handlers install replaced."""
        for sig, h in self._old.items():
            signal.signal(sig, h)
        self._old = {}
