"""What the slab step's order costs on one thread (issue 39): the slab step (Solver(threads=1)) in its colour
order (dem_warp.slabs: even slabs, then odd ones -- the order that fixes the bits across thread counts)
against the same kernels over the particles in index order (one segment: a diagnostic, valid on one thread
only, not a schedule threads could share), beside the serial step; paired rounds in one process.

    python benchmarks/slab_order.py --bed benchmarks/liggghts/settled.data --steps 20 --rounds 3

The bed: a LIGGGHTS data file (make_bed.py, pour.in), numbered along its cells (finalize's default).
Prints particle-steps/s per round and the median of each.
"""
from __future__ import annotations

import argparse
import time

import numpy as np
import warp as wp

import bench_bed
from dem_warp import slabs


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bed", required=True)
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--rounds", type=int, default=3)
    a = ap.parse_args(argv)
    colour_schedule, mode = slabs.schedule, {"order": "colour"}

    def schedule(slab, bond_pairs, threads, rows=None):
        s = colour_schedule(slab, bond_pairs, threads, rows)
        if mode["order"] == "index":  # one thread: every particle in one EVEN segment, in index order
            n = len(slab)
            s.particles = np.arange(n, dtype=np.int32)
            s.segments = [[((0, n), (0, 0)), ((n, n), (0, 0)), ((n, n), (0, 0))]]
        return s
    slabs.schedule = schedule
    wp.init()
    bed = bench_bed.read_liggghts_data(a.bed)
    n = len(bed[0])
    slab = bench_bed.build(n, "cpu", False, None, None, 1, "file", bed)
    serial = bench_bed.build(n, "cpu", False, None, None, None, "file", bed)
    for model, state, solver, contacts, bl in (slab, serial):
        solver.advance(state, contacts, bl, 5)
    rate = {"slab, colour order": [], "slab, index order": [], "serial step": []}
    for r in range(a.rounds):
        for label in rate:
            model, state, solver, contacts, bl = serial if label == "serial step" else slab
            if label != "serial step":
                mode["order"] = label.split(", ")[1].split()[0]
                solver.slab_step._key = solver.slab_step._plan = None  # the schedule made again in this order
                solver.advance(state, contacts, bl, 1)
            t0 = time.perf_counter()
            solver.advance(state, contacts, bl, a.steps)
            wp.synchronize_device("cpu")
            rate[label].append(n * a.steps / (time.perf_counter() - t0))
        print(f"# round {r + 1}: " + "  ".join(f"{k} {v[-1]:.3e}" for k, v in rate.items()), flush=True)
    print(f"# {a.bed}: {n} particles, one thread, {a.rounds} rounds of {a.steps} steps; particle-steps/s, median")
    for label, v in rate.items():
        print(f"{label:<22} {np.median(v):.3e}  (x{np.median(np.array(v) / np.array(rate['slab, colour order'])):.2f} the colour order)")


if __name__ == "__main__":
    main()
