"""Dedicated worker threads of the threaded CPU step (``Solver(threads=N)``): task k of every stage on worker k.

A stage of the slab step (dem_warp.slabs: the threads' runs of slabs, one stage a step) is N tasks, one a
thread, each a few recorded kernel launches (Warp's CPU launch releases the GIL, so they run at once).  A ``ThreadPoolExecutor`` hands task k to
whichever of its idle workers wakes first, so the same slab's work moves between threads -- and with them
between cores and their caches -- from stage to stage; a crew keeps task k on its own thread, woken by an
event of its own.  Measured on the project's 2-core machine (BENCHMARKS.md, 'Where it stands'): the slab
step on two threads 1.07x faster than with the pool (median of 30 paired rounds, IQR 1.00-1.20).

    crew = Crew(3)            # workers 1 and 2; task 0 runs on the caller
    crew.fan_out(task, 3)     # task(0) here, task(1), task(2) on the workers; returns when all have ended
    crew.close()              # the workers end (also when the crew is collected)
"""
from __future__ import annotations

import threading
import weakref


class Crew:
    """``size - 1`` worker threads; :meth:`fan_out` runs task 0 on the calling thread and task k on worker k."""

    def __init__(self, size: int, name: str = "dem_warp-step"):
        self.size = int(size)
        self._go = [threading.Event() for _ in range(self.size)]
        self._done = [threading.Event() for _ in range(self.size)]
        self._state = _Shared()
        for k in range(1, self.size):
            threading.Thread(target=_work, args=(self._state, k, self._go[k], self._done[k]), daemon=True,
                             name=f"{name}_{k}").start()
        self._finalizer = weakref.finalize(self, _stop, self._state, self._go)

    def fan_out(self, task, n: int):
        """task(0), ..., task(n - 1) at once (n <= size): 0 on the calling thread, k on worker k; returns when
        every task has ended, then raises task 0's error, else the first worker's (by k)."""
        if not 1 <= n <= self.size:
            raise ValueError(f"Crew.fan_out: n = {n}; give 1 to {self.size} tasks (the crew's size)")
        s = self._state
        if s.closed:
            raise RuntimeError("Crew.fan_out: the crew is closed")
        s.task, s.errors = task, [None] * n
        for k in range(1, n):
            self._go[k].set()
        try:
            task(0)
        finally:
            for k in range(1, n):
                self._done[k].wait()
                self._done[k].clear()
            errors, s.task, s.errors = s.errors, None, None
        for e in errors[1:]:
            if e is not None:
                raise e

    def close(self):
        """End the workers (idempotent)."""
        self._finalizer()


class _Shared:
    """What the caller and the workers share: the stage's task and errors, and the closed flag (the workers
    hold this, not the crew, so a crew nobody refers to can be collected and its finalizer end them)."""

    def __init__(self):
        self.task = None
        self.errors = None
        self.closed = False


def _work(state: _Shared, k: int, go: threading.Event, done: threading.Event):
    while True:
        go.wait()
        go.clear()
        if state.closed:
            return
        try:
            state.task(k)
        except BaseException as e:  # noqa: BLE001 -- handed to the caller, which raises it
            state.errors[k] = e
        finally:
            done.set()


def _stop(state: _Shared, go: list):
    state.closed = True
    for g in go[1:]:
        g.set()
