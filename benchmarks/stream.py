"""This machine's memory bandwidth, as Warp's CPU kernels see it: STREAM's copy and triad, and a gather, on one
and on two threads -- the roof beside the step's bytes per particle-step (benchmarks/NOTES.md's model).

    python benchmarks/stream.py                 # arrays of 2^16, 2^20, 2^24 float32 (L2, L3, DRAM here)
    python benchmarks/stream.py --n 16777216 --repeat 20

Kernels (float32 arrays, i the launch index):
    copy    a[i] = b[i]                       8 B an element (read b, write a)
    triad   a[i] = b[i] + s c[i]              12 B an element
    gather  a[i] = b[idx[i]], idx a random permutation (int32)   12 B an element counted; each read of b
            touches a different 64 B line, so DRAM moves up to 64 B for 4 counted
Two threads: each launches the kernel over its half (dem_warp.crew.Crew, as the threaded step does; Warp's
CPU launch releases the GIL).  Write-allocate traffic is not counted (STREAM's convention).  Prints one row per
kernel, size and thread count: GB/s, the median of --repeat timed launches after one untimed.
"""
from __future__ import annotations

import argparse
import platform
import time

import numpy as np
import warp as wp


@wp.kernel
def copy_kernel(a: wp.array(dtype=wp.float32), b: wp.array(dtype=wp.float32), off: int):
    i = wp.tid() + off
    a[i] = b[i]


@wp.kernel
def triad_kernel(a: wp.array(dtype=wp.float32), b: wp.array(dtype=wp.float32), c: wp.array(dtype=wp.float32),
                 s: float, off: int):
    i = wp.tid() + off
    a[i] = b[i] + s * c[i]


@wp.kernel
def gather_kernel(a: wp.array(dtype=wp.float32), b: wp.array(dtype=wp.float32), idx: wp.array(dtype=wp.int32),
                  off: int):
    i = wp.tid() + off
    a[i] = b[idx[i]]


BYTES = {"copy": 8, "triad": 12, "gather": 12}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, nargs="+", default=[1 << 16, 1 << 20, 1 << 24], help="elements per array")
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--repeat", type=int, default=11)
    a = ap.parse_args()
    wp.init()
    from dem_warp.crew import Crew
    dev = "cpu"
    rng = np.random.default_rng(0)
    print(f"# stream  {platform.node()}  {platform.processor() or platform.machine()}  warp {wp.__version__}  "
          f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}")
    print(f"{'kernel':8s} {'elements':>10s} {'MB/array':>9s} {'threads':>7s} {'GB/s':>8s} {'ns/element':>10s}")
    for n in a.n:
        arrs = [wp.array(rng.random(n, dtype=np.float32), dtype=wp.float32, device=dev) for _ in range(3)]
        idx = wp.array(rng.permutation(n).astype(np.int32), dtype=wp.int32, device=dev)
        for name in ("copy", "triad", "gather"):
            for th in a.threads:
                crew = Crew(th) if th > 1 else None
                half = [(k * n // th, (k + 1) * n // th) for k in range(th)]

                def part(k, name=name):
                    lo, hi = half[k]
                    if name == "copy":
                        wp.launch(copy_kernel, dim=hi - lo, inputs=[arrs[0], arrs[1], lo], device=dev)
                    elif name == "triad":
                        wp.launch(triad_kernel, dim=hi - lo, inputs=[arrs[0], arrs[1], arrs[2], 3.0, lo], device=dev)
                    else:
                        wp.launch(gather_kernel, dim=hi - lo, inputs=[arrs[0], arrs[1], idx, lo], device=dev)

                def once():
                    if crew is None:
                        part(0)
                    else:
                        crew.fan_out(part, th)
                once()
                ts = []
                reps = max(a.repeat, int(4e7 // n))  # small arrays: more launches, so that each time is >> 1 ms
                inner = max(1, int(2e6 // n))
                for _ in range(reps if n >= 1 << 20 else a.repeat):
                    t0 = time.perf_counter()
                    for _ in range(inner):
                        once()
                    ts.append((time.perf_counter() - t0) / inner)
                t = float(np.median(ts))
                if crew is not None:
                    crew.close()
                print(f"{name:8s} {n:10d} {n * 4 / 1e6:9.2f} {th:7d} {BYTES[name] * n / t / 1e9:8.2f} "
                      f"{t / n * 1e9:10.3f}", flush=True)


if __name__ == "__main__":
    main()
