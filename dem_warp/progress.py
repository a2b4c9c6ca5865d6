"""Progress of long loops: a tqdm bar on a terminal, log lines elsewhere.

When stderr is not a terminal (CI logs, ``nohup``, a pipe) tqdm would stay
silent; :class:`LogProgress` prints one line every ``every`` seconds of wall
time instead: done/total, rate, ETA and the caller's postfix (simulated
time, rms speed, ...).
"""
from __future__ import annotations

import os
import sys
import time


def format_duration(seconds: float) -> str:
    """'1h02m03s', '4m05s' or '6s' ('?' for an unknown duration)."""
    if seconds != seconds or seconds == float("inf"):
        return "?"
    m, s = divmod(int(seconds + 0.5), 60)
    h, m = divmod(m, 60)
    return f"{h}h{m:02d}m{s:02d}s" if h else (f"{m}m{s:02d}s" if m else f"{s}s")


class LogProgress:
    """tqdm's update / set_postfix / close / n, as plain log lines."""

    def __init__(self, total, desc="", initial=0, unit="step", every=10.0, file=None, clock=time.perf_counter):
        self.total, self.desc, self.unit, self.every = int(total), desc, unit, float(every)
        self.n = int(initial)
        self._n0 = self.n
        self.file = file or sys.stderr
        self.clock = clock
        self._t0 = self._last = clock()
        self.postfix = ""
        self.lines = 0

    def set_postfix(self, **kw):
        """The fields printed after the count on the next line (k=v pairs)."""
        self.postfix = " ".join(f"{k}={v}" for k, v in kw.items())

    def update(self, k=1):
        """Advance the count by ``k``; print a line when ``every`` seconds have passed since the last."""
        self.n += int(k)
        now = self.clock()
        if now - self._last >= self.every:
            self._emit(now)

    def _emit(self, now):
        self._last = now
        rate = (self.n - self._n0) / max(now - self._t0, 1e-9)
        eta = (self.total - self.n) / rate if rate > 0 else float("inf")
        pct = 100.0 * self.n / self.total if self.total else 100.0
        print(f"{self.desc}: {self.n}/{self.total} {self.unit}s ({pct:.0f} %), {rate:.0f} {self.unit}s/s, "
              f"ETA {format_duration(eta)} {self.postfix}".rstrip(), file=self.file, flush=True)
        self.lines += 1

    def close(self):
        """Print the final line (if anything advanced since the start)."""
        if self.n > self._n0:
            self._emit(self.clock())


def progress(total, desc, *, initial=0, unit="step", enabled=True, every=None):
    """A tqdm bar when stderr is a terminal, else :class:`LogProgress` (a line every ``every`` s,
    default 10, or the environment's DEM_WARP_PROGRESS_EVERY); None when not enabled."""
    if every is None:
        every = float(os.environ.get("DEM_WARP_PROGRESS_EVERY", "10"))
    if not enabled:
        return None
    if sys.stderr.isatty():
        from tqdm.auto import tqdm
        return tqdm(total=total, initial=initial, desc=desc, unit=unit, dynamic_ncols=True, file=sys.stderr)
    return LogProgress(total, desc, initial=initial, unit=unit, every=every)
