"""Where the threaded slab step's time goes against one thread's (issue 17): its work divided by the threads,
the imbalance of the threads' runs, its Python and hand-offs, and what is left -- the threads slowing each other.

On the bench bed (bench_bed.build, the same bed as benchmarks/liggghts/), in one process:

1. the serial step (graphs), the slab step on one thread and on ``--threads`` threads, alternated round by
   round: wall time and process CPU time per step (medians of ``--rounds`` blocks of ``--steps``);
2. its overhead: the same T-thread step (and the one-thread one) with the halt flag raised, so that every kernel returns at once --
   what is left is the step's Python, its launches and the crew's hand-offs;
3. its imbalance: each thread's run (dem_warp.slabs: its zeroing, even, inner and boundary slabs, its integration),
   each segment of every run timed alone, one after another: the threads meet once, at the end of the step,
   so the step lasts as long as the longest run: max - mean over the threads of their runs' sums.

Then T-thread step = one-thread step / T + imbalance + overhead + contention, the last the remainder: the
time the threads lose to each other running at once (shared caches and memory; on this 2-core VM a
compute-bound kernel gains 1.98x from the second core, a streaming one 1.31x: thread_overlap.py).

    python benchmarks/thread_budget.py [--n 25000] [--threads 2] [--rounds 10] [--steps 200]
    python benchmarks/thread_budget.py --bed benchmarks/liggghts/settled.data   # a settled bed, cells numbering
"""
from __future__ import annotations

import argparse
import datetime
import sys
import time
from pathlib import Path

import numpy as np
import warp as wp

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_bed  # noqa: E402

wp.config.quiet = True


def block(solver, state, contacts, steps):
    """(wall, process CPU) seconds of ``steps`` steps, one advance call."""
    t, c = time.perf_counter(), time.process_time()
    solver.advance(state, contacts, None, steps)
    return time.perf_counter() - t, time.process_time() - c


def stage_shares(solver, state, contacts, steps):
    """Median seconds of each thread's segment k of the slab step, run alone, one after another (the solver's
    own step, threaded.SlabStep.launch, its runs' segments run in turn): shares[segment][thread]."""
    times = []
    for _ in range(steps):
        row = []

        def in_turn(task, n, row=row):
            per = []
            for t in range(n):
                t0 = time.perf_counter()
                task(t)
                per.append(time.perf_counter() - t0)
            row.append(per)

        solver.slab_step.launch(solver, state, contacts, solver._no_bonds, solver._no_halt, solver._steps_dev,
                                in_turn=in_turn)
        times.append(row)
    return np.median(np.array(times), axis=0)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=25000)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--rounds", type=int, default=10)
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--bed", default=None, help="a LIGGGHTS data file's bed (bench_bed.read_liggghts_data) instead "
                    "of the lattice, numbered along its cells (the Solver's default numbering)")
    a = ap.parse_args(argv)
    bed = bench_bed.read_liggghts_data(a.bed) if a.bed else None
    wp.init()
    runs = {}
    for label, threads in (("serial", None), ("1", 1), ("T", a.threads)):
        model, state, solver, contacts, _ = bench_bed.build(a.n, "cpu", False, None, None, threads,
                                                              "cells" if bed else "lattice", bed)
        solver.advance(state, contacts, None, 30)
        solver.advance(state, contacts, None, a.steps)
        runs[label] = (model, state, solver, contacts)
    wall = {k: [] for k in runs}
    cpu = {k: [] for k in runs}
    for _ in range(a.rounds):
        for k, (_m, state, solver, contacts) in runs.items():
            w, c = block(solver, state, contacts, a.steps)
            wall[k].append(w / a.steps)
            cpu[k].append(c / a.steps)
    model, state, solver, contacts = runs["T"]
    shares = stage_shares(solver, state, contacts, min(a.steps, 100))
    def halted(label):
        """Median seconds of a step of run ``label`` whose kernels all return at once (the halt flag up)."""
        _m, st, sv, ct = runs[label]
        sv._no_halt.fill_(1)  # every kernel returns at once: the step's Python, launches and hand-offs alone
        out = float(np.median([block(sv, st, ct, a.steps)[0] / a.steps for _ in range(5)]))
        sv._no_halt.fill_(0)
        return out
    over, over1 = halted("T"), halted("1")
    T = a.threads
    ws = float(np.median(wall["serial"]))
    w1, wT = float(np.median(wall["1"])), float(np.median(wall["T"]))
    cT = float(np.median(cpu["T"]))
    overhead = over
    per_run = shares.sum(0)  # each thread's run
    imbalance = float(per_run.max() - per_run.mean())
    work = w1 / T
    contention = wT - work - imbalance - overhead
    now = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    print(f"# the slab step's {T}-thread budget  {now}  {model.particle_count} particles  {a.rounds} rounds of "
          f"{a.steps} steps  warp={wp.config.version}")
    print(f"one thread {w1 * 1e3:.3f} ms a step; {T} threads {wT * 1e3:.3f} ms ({w1 / wT:.2f}x), process CPU "
          f"{cT * 1e3:.3f} ms ({cT / wT:.2f} cores busy)")
    print("| part of the T-thread step | ms a step | share |")
    print("|---|---|---|")
    for name, v in ((f"one thread's step / {T}", work), ("imbalance of the threads' runs (max - mean)", imbalance),
                    ("Python, launches, hand-offs (halted step)", overhead),
                    ("contention (the remainder: threads slowing each other)", contention)):
        print(f"| {name} | {v * 1e3:.3f} | {v / wT:.0%} |")
    print("segments alone [ms], (zeroing + even, inner, boundary, integration) x thread: "
          f"{np.round(shares * 1e3, 3).tolist()}")
    print(f"one thread against the serial step (graphs): slab {w1 * 1e3:.3f} ms, serial {ws * 1e3:.3f} ms "
          f"({ws / w1:.2f}x); the slab step's halted step on one thread {over1 * 1e3:.3f} ms "
          f"({over1 / w1:.0%} of its step); {T} threads {ws / wT:.2f}x the serial step")


if __name__ == "__main__":
    main()
