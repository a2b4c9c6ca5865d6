"""Dedicated worker threads of the threaded CPU step (``Solver(threads=N)``): task k of every stage on worker k,
handed over by native spin-waits.

A stage of the slab step (dem_warp.slabs: the threads' runs of slabs, one stage a step) is N tasks, one a
thread, each a few recorded kernel launches (Warp's CPU launch releases the GIL, so they run at once).  A ``ThreadPoolExecutor`` hands task k to
whichever of its idle workers wakes first, so the same slab's work moves between threads -- and with them
between cores and their caches -- from stage to stage; a crew keeps task k on its own thread (BENCHMARKS.md,
'Where it stands': 1.07x the pool on two threads).

Each hand-off (a stage's start, a thread's end, a signal such as the slab step's "my even work is done") is
a counter in a small CPU array, stored with release order by a one-thread Warp kernel and awaited by another
that spins on it with acquire order -- both native code, run without the GIL -- for at most ``SPIN`` turns
before the waiter blocks on a ``threading.Event`` the signaller also sets; when waits inside a stage spin out
often, the crew stops spinning for ``BACKOFF`` stages (the cores are likely shared with other work).  The
kernels are host code (their snippets compile to nothing for CUDA, where a crew never runs).  A blocked thread is woken by the
kernel's scheduler, ~30 us on this project's 2-core VM; a spinning one sees the store within a few hundred
nanoseconds (``benchmarks/handoff.py``, in the slab step: a worker starts 5-6 us after its go against 33-42
us by events).  Waiters
spin only while the crew has no more threads than the process has cores (``Crew.spins``); else they block at
once, so an oversubscribed crew never spins against the thread it waits for.

    crew = Crew(3)            # workers 1 and 2; task 0 runs on the caller
    crew.fan_out(task, 3)     # task(0) here, task(1), task(2) on the workers; returns when all have ended
    crew.signal(i)            # inside a task: signal i of this stage is given (at most once a stage)
    crew.wait(i)              # inside a task: until signal i of this stage has been given
    crew.close()              # the workers end (also when the crew is collected)
"""
from __future__ import annotations

import os
import threading
import time
import weakref

import numpy as np
import warp as wp

from .kernels.common import replays

wp.set_module_options({"enable_backward": False})

SPIN = 8000
"""Turns (each a CPU ``pause``) a waiter spins before it blocks: ~0.28 ms on this project's 2-core VM (35 ns a
turn), more than the Python between two stages of the slab step (~0.05-0.1 ms), less than a neighbour-list
rebuild."""
BACKOFF = 32
"""Stages without spinning once spins run out often: a waiter that spins out its budget again and again is
taken as a sign that the cores are shared (another process's threads, more threads than cores), where spinning
takes the core the awaited thread needs (BENCHMARKS.md 'Hand-offs by native spin-waits': 0.69x with CI running
beside).  "Often": each wait inside a stage that runs out adds STRIKE to a tally, each that does not takes 1
off, and the tally reaching 3 STRIKE pauses the spinning (a calm 25 k step runs out ~1 wait in 40)."""
STRIKE = 10
LINGER = 100
"""Turns a waiter spins on after its signal came, before it returns to Python (~3.5 us here): the signaller
runs ~1-2 us of Python after its store before its next native call releases the GIL, and a waiter that asks
for the GIL meanwhile sleeps until then -- ~30 us to wake on this VM."""


@wp.func_native("""
#if !defined(__CUDA_ARCH__)
long long target = __atomic_load_n(&flags.data[target_slot], __ATOMIC_RELAXED);
long long spin = __atomic_load_n(&flags.data[spin_slot], __ATOMIC_RELAXED);
long long linger = 0;
for (long long turn = 0; turn < spin; ++turn) {
    if (__atomic_load_n(&flags.data[slot], __ATOMIC_ACQUIRE) >= target) {
        linger = __atomic_load_n(&flags.data[linger_slot], __ATOMIC_RELAXED);
        break;
    }
#if defined(__x86_64__) || defined(__i386__)
    __builtin_ia32_pause();
#elif defined(__aarch64__) || defined(__arm__)
    __asm__ __volatile__("yield");
#endif
}
for (long long turn = 0; turn < linger; ++turn) {
#if defined(__x86_64__) || defined(__i386__)
    __builtin_ia32_pause();
#elif defined(__aarch64__) || defined(__arm__)
    __asm__ __volatile__("yield");
#endif
}
#endif
""")
def _spin_until(flags: wp.array(dtype=wp.int64), slot: int, target_slot: int, spin_slot: int, linger_slot: int): ...


@wp.func_native("""
#if !defined(__CUDA_ARCH__)
__atomic_store_n(&flags.data[slot], __atomic_load_n(&flags.data[value_slot], __ATOMIC_RELAXED), __ATOMIC_RELEASE);
#endif
""")
def _store_from(flags: wp.array(dtype=wp.int64), slot: int, value_slot: int): ...


@wp.kernel
def spin_kernel(flags: wp.array(dtype=wp.int64), slot: int, target_slot: int, spin_slot: int, linger_slot: int):
    """Spin (at most flags[spin_slot] turns) until flags[slot] >= flags[target_slot] (acquire order); then, if
    it came, flags[linger_slot] turns more (the signaller's Python a moment to release the GIL)."""
    _spin_until(flags, slot, target_slot, spin_slot, linger_slot)


@wp.kernel
def store_kernel(flags: wp.array(dtype=wp.int64), slot: int, value_slot: int):
    """flags[slot] = flags[value_slot] (release order: what this thread wrote before is seen with it)."""
    _store_from(flags, slot, value_slot)


@wp.kernel
def store_spin_kernel(flags: wp.array(dtype=wp.int64), slot: int, value_slot: int, wait_slot: int, target_slot: int,
                      spin_slot: int, linger_slot: int):
    """store_kernel then spin_kernel in one call: a worker's end of a stage and its wait for the next, with no
    Python (and no GIL) between them."""
    _store_from(flags, slot, value_slot)
    _spin_until(flags, wait_slot, target_slot, spin_slot, linger_slot)


SPIN_AT, BACKOFF_AT, NO_LINGER_AT, LINGER_AT, STAGE_AT, TALLY_AT, _SLOTS = range(7)
"""A crew's flags: its spin budget (SPIN or 0), the stage before which it does not spin, 0 and LINGER (the
linger turns of a wait), the stage number, the tally of spins run out (BACKOFF); its counters from _SLOTS on."""


def _cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


class Crew:
    """``size - 1`` worker threads; :meth:`fan_out` runs task 0 on the calling thread and task k on worker k;
    ``signals`` one-way signals a stage's tasks may give and await (:meth:`signal`, :meth:`wait`)."""

    def __init__(self, size: int, name: str = "dem_warp-step", signals: int = 0):
        self.size = int(size)
        self.signals = int(signals)
        n = self.size
        # slots (_SLOTS, then): GO[k], DONE[k] (k < n), SIG[i] (i < signals), each worker's next stage (its go
        # target)
        self._go, self._done, self._sig = _SLOTS, _SLOTS + n, _SLOTS + 2 * n
        spin, no_linger, linger = SPIN_AT, NO_LINGER_AT, LINGER_AT
        self._mine = _SLOTS + 2 * n + self.signals
        self._flags = wp.zeros(self._mine + n, dtype=wp.int64, device="cpu")
        self._view = self._flags.numpy()
        self._view[LINGER_AT] = LINGER
        self.spins = self.size <= _cores()
        rec = lambda kernel, *a: wp.launch(kernel, 1, inputs=[self._flags, *a], device="cpu", record_cmd=True)
        # main: go to worker k (from the stage number) and its end awaited; a worker: its go awaited (its target
        # in its own slot), its end then the next go in one call; signal i given and awaited
        self._go_to = replays([rec(store_kernel, self._go + k, STAGE_AT) for k in range(n)])
        self._await_done = replays([rec(spin_kernel, self._done + k, STAGE_AT, spin, no_linger)
                                    for k in range(n)])
        self._await_go = replays([rec(spin_kernel, self._go + k, self._mine + k, spin, linger) for k in range(n)])
        self._end_await_go = replays([rec(store_spin_kernel, self._done + k, STAGE_AT, self._go + k,
                                          self._mine + k, spin, linger) for k in range(n)])
        self._give = replays([rec(store_kernel, self._sig + i, STAGE_AT) for i in range(self.signals)])
        self._await_sig = replays([rec(spin_kernel, self._sig + i, STAGE_AT, spin, linger)
                                   for i in range(self.signals)])
        self._go_ev = [threading.Event() for _ in range(n)]
        self._done_ev = [threading.Event() for _ in range(n)]
        self._sig_ev = [threading.Event() for _ in range(self.signals)]
        self._stage = 0
        self._state = _Shared()
        for k in range(1, n):
            threading.Thread(target=_work, args=(weakref.proxy(self), self._state, k), daemon=True,
                             name=f"{name}_{k}").start()
        self._finalizer = weakref.finalize(self, _stop, self._state, self._view, self._go, self._go_ev)

    @property
    def spins(self) -> bool:
        """Whether waiters may spin (SPIN turns) before blocking; by default while the crew has no more threads
        than the process has cores.  Spinning pauses for BACKOFF stages after a spin that ran out.  False:
        every wait blocks on its event at once (the hand-off by events alone)."""
        return self._wanted

    @spins.setter
    def spins(self, on: bool):
        self._wanted = bool(on)
        self._view[SPIN_AT] = SPIN if on else 0
        self._view[BACKOFF_AT] = 0

    def fan_out(self, task, n: int):
        """task(0), ..., task(n - 1) at once (n <= size): 0 on the calling thread, k on worker k (the other
        workers run nothing this stage); returns when every task has ended, then raises task 0's error, else
        the first worker's (by k)."""
        if not 1 <= n <= self.size:
            raise ValueError(f"Crew.fan_out: n = {n}; give 1 to {self.size} tasks (the crew's size)")
        s = self._state
        if s.closed:
            raise RuntimeError("Crew.fan_out: the crew is closed")
        s.task, s.n, s.errors = task, n, [None] * n
        for e in self._sig_ev:
            e.clear()
        for k in range(1, self.size):
            self._done_ev[k].clear()
        self._stage += 1
        view = self._view
        view[STAGE_AT] = self._stage  # (read by the workers after their go: the store orders it)
        if self._wanted and not view[SPIN_AT] and self._stage >= view[BACKOFF_AT]:
            view[SPIN_AT] = SPIN  # (the backoff over)
        first = self._view[SPIN_AT] != 0  # the events before the stores while waiters spin (_until)
        for k in range(1, self.size):
            if first:
                self._go_ev[k].set()
            self._go_to[k]()
            if not first:
                self._go_ev[k].set()
        try:
            task(0)
        finally:
            for k in range(1, self.size):
                _until(self._view, self._await_done[k], self._done + k, self._stage, self._done_ev[k], self._stage)
            errors, s.task, s.errors = s.errors, None, None
        for e in errors[1:]:
            if e is not None:
                raise e

    def signal(self, i: int):
        """Inside a task: signal ``i`` of this stage is given (its waiters go on)."""
        if self._view[SPIN_AT]:  # (the event first while waiters spin: _until)
            self._sig_ev[i].set()
            self._give[i]()
        else:
            self._give[i]()
            self._sig_ev[i].set()

    def wait(self, i: int):
        """Inside a task: return once signal ``i`` of this stage has been given."""
        _until(self._view, self._await_sig[i], self._sig + i, self._stage, self._sig_ev[i], self._stage)

    def close(self):
        """End the workers (idempotent)."""
        self._finalizer()


def _until(view, spin, slot: int, target: int, event: threading.Event, stage: int | None):
    """Until view[slot] >= target: spinning natively (``spin``, a spin_kernel replay: its budget may be 0),
    else blocked on ``event``.  While waiters spin, a signaller sets the event just before its store (its
    Python after the store, before its next native call, is then shortest: a waiter that finds the GIL held
    sleeps ~30 us), so a waiter the event wakes spins on for the store; without spins the store comes first.
    (A waiter that still finds no store sleeps a moment, releasing the GIL the signaller needs.)  A spin that
    runs out counts toward pausing the crew's spinning until stage ``stage`` + BACKOFF (BACKOFF, Crew.spins) --
    but a worker's wait for its next go (``stage`` None), which runs out whenever the caller does other work
    between stages."""
    if view[slot] >= target:
        return
    spin()
    if stage is not None and view[SPIN_AT]:
        if view[slot] >= target:
            view[TALLY_AT] = max(0, view[TALLY_AT] - 1)
        else:
            view[TALLY_AT] += STRIKE
            if view[TALLY_AT] >= 3 * STRIKE:
                view[SPIN_AT], view[BACKOFF_AT], view[TALLY_AT] = 0, stage + BACKOFF, 0
    while view[slot] < target:
        event.wait()
        spin()
        if view[slot] < target:
            time.sleep(1e-5)


class _Shared:
    """What the caller and the workers share: the stage's task, its size and errors, and the closed flag."""

    def __init__(self):
        self.task = None
        self.n = 0
        self.errors = None
        self.closed = False


def _work(crew, state: _Shared, k: int):
    try:
        view, go, mine, spin = crew._view, crew._go + k, crew._mine + k, SPIN_AT
        await_go, end_await_go, go_ev, done_ev = crew._await_go[k], crew._end_await_go[k], crew._go_ev[k], crew._done_ev[k]
        stage = 1
        view[mine] = stage
        await_go()
        while True:
            _until(view, await_go, go, stage, go_ev, None)
            go_ev.clear()
            if state.closed:
                return
            try:
                if k < state.n:
                    state.task(k)
            except BaseException as e:  # noqa: BLE001 -- handed to the caller, which raises it
                state.errors[k] = e
            finally:
                stage += 1
                view[mine] = stage
                if view[spin]:  # (the event first while waiters spin: _until)
                    done_ev.set()
                    end_await_go()  # this stage's end stored, then the next stage's go awaited, in one call
                else:
                    end_await_go()
                    done_ev.set()
    except ReferenceError:  # the crew was collected
        return


def _stop(state: _Shared, view, go: int, go_ev: list):
    state.closed = True
    view[go + 1: go + len(go_ev)] = np.iinfo(np.int64).max  # every worker's go given, for good
    for g in go_ev[1:]:
        g.set()
