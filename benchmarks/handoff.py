"""The crew's hand-offs (dem_warp.crew): how long after the caller's go a worker starts, and how long after the
last task ends the caller goes on, spinning natively against by events alone; and, with ``--bed``, the same
inside the slab step on two threads.

    python benchmarks/handoff.py                                  # a bare crew: the caller's task a native wait
    python benchmarks/handoff.py --bed benchmarks/liggghts/settled.data --stages 200
    python benchmarks/handoff.py --bed benchmarks/liggghts/settled.data --ab 100 --block 20   # whole steps

--ab R: instead, the two-thread step's speed spinning against by events alone, in one process, R rounds of
--block steps each way (the order alternating), so that the machine's drift from minute to minute falls on
both alike: one row, the medians and events / spin (median, IQR).

Prints one table row per mode: the medians and 90th percentiles in microseconds over --stages stages (the
first 10 dropped).  A bare crew's caller task is a native wait of ~0.5 ms (the GIL released, as a kernel's
launch), its worker's task empty; in the slab step the times are read at the first and last Python of each
thread's run, so they include that Python (~1 us).
"""
from __future__ import annotations

import argparse
import sys
import time

import numpy as np

pc = time.perf_counter_ns


def bare(stages: int, rows: list):
    import warp as wp
    from dem_warp.crew import Crew, spin_kernel
    from dem_warp.kernels.common import replays
    crew = Crew(2)
    # the caller's task: a native wait for a value that never comes, 15 000 turns (~0.5 ms), the GIL released
    flags = wp.array([0, 1, 15000, 0], dtype=wp.int64, device="cpu")
    busy, = replays([wp.launch(spin_kernel, 1, inputs=[flags, 0, 1, 2, 3], device="cpu", record_cmd=True)])
    go0 = crew._go_to[1]
    for spins in (True, False):
        crew.spins = spins
        rec = {"go": [], "w0": [], "w1": [], "m1": [], "back": []}

        def go():
            rec["go"].append(pc())
            go0()
        crew._go_to[1] = go

        def task(k):
            if k == 0:
                busy()
                rec["m1"].append(pc())
            else:
                rec["w0"].append(pc())
                rec["w1"].append(pc())
        for _ in range(stages):
            crew.fan_out(task, 2)
            rec["back"].append(pc())
        crew._go_to[1] = go0
        rows.append(("bare crew", spins, *_stats(rec)))
    crew.close()


def two_threads(bed_path: str, warmup: int):
    """The bed of ``bed_path`` (a LIGGGHTS data file) on the slab step's two threads, ``warmup`` steps done:
    (model, state, solver, contacts)."""
    sys.path.insert(0, "benchmarks")
    import bench_bed
    m, s, so, c, _ = bench_bed.build(0, "cpu", False, None, None, 2, "cells", bench_bed.read_liggghts_data(bed_path))
    so.advance(s, c, None, warmup)
    return m, s, so, c


def step(bed_path: str, stages: int, rows: list):
    m, s, so, c = two_threads(bed_path, 30)
    st = so.slab_step
    crew = st.crew
    for spins in (True, False, True, False):
        crew.spins = spins
        st._plan = None  # recorded afresh, then instrumented
        plan = st.plan(so, s, c, so._no_bonds, so._no_halt, so._steps_dev)[1]
        rec = {"go": [], "w0": [], "w1": [], "m1": [], "back": []}
        go0 = crew._go_to[1]

        def go():
            rec["go"].append(pc())
            go0()
        crew._go_to[1] = go
        t0, t1 = plan["tasks"]
        t1[0] = [lambda: rec["w0"].append(pc())] + list(t1[0])
        t1[-1] = list(t1[-1]) + [lambda: rec["w1"].append(pc())]
        t0[-1] = list(t0[-1]) + [lambda: rec["m1"].append(pc())]
        fan_out = crew.fan_out

        def fan(task, n):
            fan_out(task, n)
            rec["back"].append(pc())
        crew.fan_out = fan
        t = time.perf_counter()
        for _ in range(stages):
            st._run(plan)
        wall = (time.perf_counter() - t) / stages * 1e6
        crew.fan_out, crew._go_to[1] = fan_out, go0
        st._plan = None
        rows.append((f"slab step, {m.particle_count} particles ({wall:.0f} us a step)", spins, *_stats(rec)))
    st.close()


def ab(bed_path: str, rounds: int, block: int):
    m, s, so, c = two_threads(bed_path, 50)
    crew = so.slab_step.crew
    res = {False: [], True: []}
    for r in range(rounds):
        for on in ((False, True) if r % 2 == 0 else (True, False)):
            crew.spins = on
            t = time.perf_counter()
            so.advance(s, c, None, block)
            res[on].append((time.perf_counter() - t) / block)
    ratio = np.array(res[False]) / np.array(res[True])
    print("| particles | rounds x steps | events [ms a step] | spin [ms a step] | events / spin, median (IQR) |")
    print("|---|---|---|---|---|")
    print(f"| {m.particle_count} | {rounds} x {block} | {np.median(res[False]) * 1e3:.3f} | {np.median(res[True]) * 1e3:.3f} "
          f"| {np.median(ratio):.3f} ({np.percentile(ratio, 25):.3f}-{np.percentile(ratio, 75):.3f}) |")
    so.slab_step.close()


def _stats(rec):
    go, w0, w1, back = (np.array(rec[k][10:], dtype=np.int64) for k in ("go", "w0", "w1", "back"))
    last = w1 if not rec.get("m1") else np.maximum(w1, np.array(rec["m1"][10:], dtype=np.int64))
    start, join = (w0 - go) / 1e3, (back - last) / 1e3
    return np.median(start), np.percentile(start, 90), np.median(join), np.percentile(join, 90)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--stages", type=int, default=300, help="stages (or steps) a row")
    ap.add_argument("--bed", help="a LIGGGHTS data file (bench_bed --bed): the slab step on two threads as well")
    ap.add_argument("--ab", type=int, default=0, metavar="R", help="rounds of whole steps, spin against events")
    ap.add_argument("--block", type=int, default=20, help="steps a round and mode (--ab)")
    a = ap.parse_args(argv)
    import warp as wp
    wp.config.quiet = True
    wp.init()
    if a.ab:
        if not a.bed:
            ap.error("--ab needs --bed")
        print(f"# dem_warp handoff --ab  {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}  cpu  warp={wp.__version__}")
        return ab(a.bed, a.ab, a.block)
    rows = []
    bare(a.stages, rows)
    if a.bed:
        step(a.bed, a.stages, rows)
    print(f"# dem_warp handoff  {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}  cpu  warp={wp.__version__}")
    print("| where | hand-off | worker's start after the go, median (p90) [us] | caller on after the last end, median (p90) [us] |")
    print("|---|---|---|---|")
    for where, spins, s50, s90, j50, j90 in rows:
        print(f"| {where} | {'spin' if spins else 'events'} | {s50:.1f} ({s90:.1f}) | {j50:.1f} ({j90:.1f}) |")


if __name__ == "__main__":
    main()
