"""Time per kernel of one step of the bench bed (benchmarks/bench_bed.py's build), with the byte model beside it.

    python benchmarks/profile_step.py --device cuda:0 --n 1000000 --bonds
    python benchmarks/profile_step.py --device cpu --n 25000 --bonds
    python benchmarks/profile_step.py --device cpu --n 25000 --bonds --threads 1   # the slab layout's kernels
    python benchmarks/profile_step.py --bed benchmarks/liggghts/settled.data --threads 2   # the peer's settled bed

Steps run eagerly (Solver.step, graphs off) so each kernel is its own
launch.  On CUDA the times come from Warp's activity timing
(wp.timing_begin(cuda_filter=wp.TIMING_KERNEL)); on the CPU, where a launch
is synchronous, from the wall time of each launch.  Prints one row per
kernel: ms per step, share of the step, and -- for the kernels the model in
benchmarks/NOTES.md covers -- the modelled bytes per particle-step and the
bandwidth that implies (the model is of the CUDA layout: full list, gather; the CPU runs the half list).
"""
from __future__ import annotations

import argparse
import collections
import threading
import time

import warp as wp

import bench_bed
from bench_bed import build, read_liggghts_data

# bytes per particle-step if every access went to DRAM (benchmarks/NOTES.md); None: not modelled
MODEL = {"force_kernel": (1000, 810), "bond_kernel": (570, 0), "integrate_kernel": (176, 176)}


def kernel_times(solver, state, contacts, bonds, steps, threads=0):
    """``steps`` eager steps (Solver.step) of ``state``: ({kernel: ms summed over the steps}, wall ms a step).
    On CUDA the kernels' device times (Warp's activity timing); on the CPU each launch's wall time (with
    ``threads`` > 1 one entry per kernel and thread, "name [k]")."""
    dev = solver.model.device
    wp.synchronize_device(dev)
    per = collections.defaultdict(float)
    t0 = time.perf_counter()
    if dev.is_cuda:
        wp.timing_begin(cuda_filter=wp.TIMING_KERNEL)
        for _ in range(steps):
            solver.step(state, contacts, bonds)
        wp.synchronize_device(dev)
        for r in wp.timing_end():
            per[r.name.split("_cuda_kernel")[0].split("(")[0]] += r.elapsed  # ms
    else:
        real, real_cmd = wp.launch, wp.Launch.launch  # the slab step replays recorded launches (K.recording)

        def timer(run, kernel_of):
            def timed(first, *args, **kw):
                s = time.perf_counter()
                out = run(first, *args, **kw)
                th = threading.current_thread().name
                per[kernel_of(first).key + (f" [{th.rsplit('_', 1)[-1]}]" if threads > 1 and "step" in th else "")] \
                    += (time.perf_counter() - s) * 1e3
                return out
            return timed
        timed, timed_cmd = timer(real, lambda k: k), timer(real_cmd, lambda cmd: cmd.kernel)
        wp.launch, wp.Launch.launch = timed, timed_cmd
        from dem_warp.kernels import common
        slab = solver.slab_step
        common.PACKED_REPLAYS = False  # the threaded step's replays through cmd.launch, timed (its plan afresh)
        if slab is not None:
            slab._plan = None
        try:
            for _ in range(steps):
                solver.step(state, contacts, bonds)
        finally:
            wp.launch, wp.Launch.launch = real, real_cmd
            common.PACKED_REPLAYS = True
            if slab is not None:
                slab._plan = None
    return per, (time.perf_counter() - t0) / steps * 1e3


def print_table(per, steps, n, bonds):
    """One row per kernel: ms a step, share, and for the modelled kernels bytes per particle-step and GB/s."""
    total = sum(per.values()) / steps
    print(f"{'kernel':40s} {'ms/step':>9s} {'share':>6s} {'B/p-step':>9s} {'GB/s':>8s}")
    for name, ms in sorted(per.items(), key=lambda kv: -kv[1]):
        ms /= steps
        key = next((k for k in MODEL if k in name), None) if "[" not in name else None  # a thread's part: no model
        b = MODEL[key][0 if bonds else 1] if key else None
        bw = f"{b * n / (ms * 1e-3) / 1e9:8.0f}" if b else f"{'':>8s}"
        print(f"{name[:40]:40s} {ms:9.4f} {ms / total:6.1%} {b if b else '':>9} {bw}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--n", type=int, default=25000)
    ap.add_argument("--bonds", action="store_true")
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--bed", help="a LIGGGHTS data file instead of the lattice (bench_bed --bed); --n ignored")
    ap.add_argument("--numbering", choices=["given", "cells", "morton", "layers"],
                    help="ModelBuilder.finalize's order (bench_bed --numbering; default finalize's own)")
    ap.add_argument("--threads", type=int, default=0, help="the threaded CPU step (slab layout) on N threads; with "
                                                          "N > 1 one row per kernel and thread, [k] (0: serial)")
    a = ap.parse_args()
    wp.init()
    bench_bed.NUMBERING = a.numbering
    bed = read_liggghts_data(a.bed) if a.bed else None
    model, state, solver, contacts, bl = build(a.n, a.device, a.bonds, graph=False, threads=a.threads or None,
                                               order="file" if bed else "lattice", bed=bed)
    for _ in range(20):
        solver.step(state, contacts, bl)
    wp.synchronize_device(a.device)
    per, wall = kernel_times(solver, state, contacts, bl, a.steps, threads=a.threads)
    dev = wp.get_device(a.device)
    n = model.particle_count
    total = sum(per.values()) / a.steps  # with threads: the threads' busy times added
    print(f"# profile_step  device={a.device} ({dev.name})  particles={n}  bonds={'yes' if a.bonds else 'no'}  "
          f"threads={a.threads or 'serial'}  steps={a.steps}  wall {wall:.3f} ms/step, kernels {total:.3f} ms/step  rebuilds={contacts.rebuild_count}")
    print_table(per, a.steps, n, a.bonds)

if __name__ == "__main__":
    main()
