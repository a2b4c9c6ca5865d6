"""How far Warp CPU kernels launched from several Python threads overlap on this machine (issue 17).

The threaded step (Solver(threads=N)) launches each kernel as N ranges from N Python threads; Warp's CPU
backend runs each launch on the calling thread.  Its speed-up can be no better than what N threads get on
kernels with no dependencies at all.  This script measures that ceiling for three kernels over the same
item count: compute-bound (a long arithmetic loop per item, 12 bytes moved), memory-bound (a streaming
update of three vec3 arrays, 72 bytes per item) and the DEM force kernel's shape in between (a gather of 16
neighbours' positions, ~200 bytes per item).  Each is timed as one launch over all items on one thread and as
N launches over N ranges from N threads (concurrent.futures), alternated, median of --repeat rounds.

    python benchmarks/thread_overlap.py [--n 2000000] [--threads 2] [--repeat 7]
    python benchmarks/thread_overlap.py --n 25000 --distribution 30 --launches 20

``--distribution TRIALS`` asks whether one thread's speed is steady: per kernel, TRIALS rounds of
``--launches`` back-to-back launches over all items from one thread pinned to each CPU in turn, then over
the halves from two threads pinned one to a CPU, and prints min / quartiles / max of the time per launch
(Linux: os.sched_setaffinity on the calling thread).
"""
import argparse
import statistics
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import warp as wp

wp.config.quiet = True
wp.set_module_options({"enable_backward": False})


@wp.kernel
def compute_kernel(a: wp.array(dtype=float), out: wp.array(dtype=float), start: int):
    i = wp.tid() + start
    x = a[i]
    for _ in range(200):
        x = x * 0.999 + wp.sin(x) * 0.001
    out[i] = x


@wp.kernel
def stream_kernel(x: wp.array(dtype=wp.vec3), v: wp.array(dtype=wp.vec3), f: wp.array(dtype=wp.vec3), start: int):
    i = wp.tid() + start
    v[i] = v[i] + f[i] * 1.0e-5
    x[i] = x[i] + v[i] * 1.0e-5


@wp.kernel
def gather_kernel(x: wp.array(dtype=wp.vec3), nbr: wp.array(dtype=int), f: wp.array(dtype=wp.vec3), k: int,
                  start: int):
    i = wp.tid() + start
    s = wp.vec3(0.0)
    for j in range(k):
        d = x[nbr[i * k + j]] - x[i]
        s = s + d * wp.length(d)
    f[i] = s


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=2_000_000, help="items per kernel")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--distribution", type=int, default=0, metavar="TRIALS",
                    help="pinned one- and two-thread launches, TRIALS alternated rounds: the spread of each")
    ap.add_argument("--launches", type=int, default=20, help="launches per round of --distribution")
    a = ap.parse_args()
    wp.init()
    d = "cpu"
    n, T, K = a.n, a.threads, 16
    rng = np.random.default_rng(1)
    xs = wp.array(rng.random((n, 3)), dtype=wp.vec3, device=d)
    vs = wp.zeros(n, dtype=wp.vec3, device=d)
    fs = wp.array(rng.random((n, 3)), dtype=wp.vec3, device=d)
    sc = wp.array(rng.random(n), dtype=float, device=d)
    so = wp.zeros(n, dtype=float, device=d)
    # neighbours near in memory, as in a bed numbered in space
    nb = wp.array(np.clip(np.arange(n)[:, None] + rng.integers(-64, 64, (n, K)), 0, n - 1).astype(np.int32).ravel(),
                  dtype=int, device=d)
    kernels = {
        "compute (200 sin/item)": lambda lo, hi: wp.launch(compute_kernel, hi - lo, inputs=[sc, so, lo], device=d),
        "stream (x, v, f vec3)": lambda lo, hi: wp.launch(stream_kernel, hi - lo, inputs=[xs, vs, fs, lo], device=d),
        "gather (16 neighbours)": lambda lo, hi: wp.launch(gather_kernel, hi - lo, inputs=[xs, nb, fs, K, lo], device=d),
    }
    cut = np.linspace(0, n, T + 1).astype(int)
    if a.distribution:
        return distribution(kernels, n, T, a.distribution, a.launches)
    pool = ThreadPoolExecutor(T)
    print(f"Warp {wp.__version__}, {n} items, {T} threads, median of {a.repeat}")
    print("| kernel | 1 thread [ms] | %d threads [ms] | speed-up |" % T)
    print("|---|---|---|---|")
    for name, run in kernels.items():
        run(0, n)  # compile, warm
        one, many = [], []
        for _ in range(a.repeat):
            t = time.perf_counter()
            run(0, n)
            one.append(time.perf_counter() - t)
            t = time.perf_counter()
            list(pool.map(lambda k: run(int(cut[k]), int(cut[k + 1])), range(T)))
            many.append(time.perf_counter() - t)
        t1, tn = statistics.median(one), statistics.median(many)
        print(f"| {name} | {t1 * 1e3:.1f} | {tn * 1e3:.1f} | {t1 / tn:.2f}x |")


def distribution(kernels, n, T, trials, launches):
    """Time per launch of one thread pinned to each CPU and of T threads pinned one to a CPU (over the T
    ranges), the rounds alternated; a table of min / 25 % / median / 75 % / max [ms]."""
    import os
    import threading
    cpus = sorted(os.sched_getaffinity(0))[:T]
    cut = np.linspace(0, n, T + 1).astype(int)

    def pinned(run, lo, hi, cpu):
        os.sched_setaffinity(0, {cpu})  # 0: the calling thread
        for _ in range(launches):
            run(lo, hi)

    def timed(jobs):
        ths = [threading.Thread(target=pinned, args=j) for j in jobs]
        t = time.perf_counter()
        for th in ths:
            th.start()
        for th in ths:
            th.join()
        return (time.perf_counter() - t) / launches
    print(f"Warp {wp.__version__}, {n} items, {trials} alternated rounds of {launches} launches, time per launch [ms]")
    print("| kernel | threads (CPUs) | min | 25 % | median | 75 % | max |")
    print("|---|---|---|---|---|---|---|")
    for name, run in kernels.items():
        run(0, n)  # compile, warm
        rows = {f"1 (CPU {c})": [] for c in cpus}
        rows[f"{T} (CPUs {', '.join(map(str, cpus))})"] = []
        for _ in range(trials):
            for c in cpus:
                rows[f"1 (CPU {c})"].append(timed([(run, 0, n, c)]))
            rows[f"{T} (CPUs {', '.join(map(str, cpus))})"].append(
                timed([(run, int(cut[k]), int(cut[k + 1]), cpus[k]) for k in range(T)]))
        for label, v in rows.items():
            v = np.asarray(v) * 1e3
            q = np.percentile(v, [0, 25, 50, 75, 100])
            print(f"| {name} | {label} | " + " | ".join(f"{x:.2f}" for x in q) + " |")


if __name__ == "__main__":
    main()
