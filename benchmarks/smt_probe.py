"""Are this machine's two CPUs two cores, or two hyper-threads of one core?  (issue 17)

    python benchmarks/smt_probe.py [--n 20000] [--rounds 15]

A cloud VM's vCPUs are often the two hardware threads of one physical core, which share its execution
ports and its L1/L2 caches; the guest's lscpu cannot tell (it shows "Thread(s) per core: 1").  Two
arithmetic Warp kernels tell it apart:
  * chain: one dependent multiply-add chain per item -- latency-bound, it uses a small share of a core's
    floating-point ports, so two hyper-threads of one core run two copies at full speed, as two cores do;
  * ports: 16 independent chains per item -- throughput-bound, it fills a core's ports, so two
    hyper-threads of one core share them (each runs at about half speed) while two cores do not.
Each kernel is launched over --n items from one thread pinned to CPU 0, then twice at once from two
threads pinned to CPUs 0 and 1 (each the whole work), alternated --rounds times.  Printed per kernel: the
median time alone and together, and the slowdown together/alone (1.0: separate cores; ~2 for "ports"
with ~1 for "chain": one core's two hyper-threads).  Linux only (os.sched_setaffinity).
"""
import argparse
import os
import statistics
import threading
import time

import numpy as np
import warp as wp

wp.config.quiet = True
wp.set_module_options({"enable_backward": False})


@wp.kernel
def chain_kernel(a: wp.array(dtype=float), out: wp.array(dtype=float), iters: int):
    i = wp.tid()
    x = a[i]
    for _ in range(iters):
        x = x * 0.9999 + 0.0001
    out[i] = x


@wp.kernel
def ports_kernel(a: wp.array(dtype=float), out: wp.array(dtype=float), iters: int):
    i = wp.tid()
    x0 = a[i]
    x1 = x0 + 1.0
    x2 = x0 + 2.0
    x3 = x0 + 3.0
    x4 = x0 + 4.0
    x5 = x0 + 5.0
    x6 = x0 + 6.0
    x7 = x0 + 7.0
    x8 = x0 + 8.0
    x9 = x0 + 9.0
    x10 = x0 + 10.0
    x11 = x0 + 11.0
    x12 = x0 + 12.0
    x13 = x0 + 13.0
    x14 = x0 + 14.0
    x15 = x0 + 15.0
    for _ in range(iters):
        x0 = x0 * 0.9999 + 0.0001
        x1 = x1 * 0.9999 + 0.0001
        x2 = x2 * 0.9999 + 0.0001
        x3 = x3 * 0.9999 + 0.0001
        x4 = x4 * 0.9999 + 0.0001
        x5 = x5 * 0.9999 + 0.0001
        x6 = x6 * 0.9999 + 0.0001
        x7 = x7 * 0.9999 + 0.0001
        x8 = x8 * 0.9999 + 0.0001
        x9 = x9 * 0.9999 + 0.0001
        x10 = x10 * 0.9999 + 0.0001
        x11 = x11 * 0.9999 + 0.0001
        x12 = x12 * 0.9999 + 0.0001
        x13 = x13 * 0.9999 + 0.0001
        x14 = x14 * 0.9999 + 0.0001
        x15 = x15 * 0.9999 + 0.0001
    out[i] = x0 + x1 + x2 + x3 + x4 + x5 + x6 + x7 + x8 + x9 + x10 + x11 + x12 + x13 + x14 + x15


def pinned(cpu, fn):
    """Run fn() on a thread pinned to ``cpu``; returns its wall time [s] through a list."""
    box = []

    def body():
        os.sched_setaffinity(0, {cpu})
        t0 = time.perf_counter()
        fn()
        box.append(time.perf_counter() - t0)

    th = threading.Thread(target=body)
    return th, box


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=20000, help="items per launch")
    ap.add_argument("--rounds", type=int, default=15)
    a = ap.parse_args()
    wp.init()
    cpus = sorted(os.sched_getaffinity(0))
    if len(cpus) < 2:
        raise SystemExit("smt_probe: this process may use one CPU only")
    c0, c1 = cpus[0], cpus[1]
    inp = wp.array(np.linspace(0.0, 1.0, a.n, dtype=np.float32), dtype=float, device="cpu")
    outs = [wp.zeros(a.n, dtype=float, device="cpu") for _ in range(2)]
    # the same number of multiply-adds per launch for both kernels: chain 16 x iters, ports 16 chains x iters
    cases = {"chain": (chain_kernel, 1600), "ports": (ports_kernel, 100)}
    print(f"smt_probe: CPUs {c0} and {c1}, {a.n} items, {a.rounds} rounds, 1600 multiply-adds an item")
    print(f"{'kernel':<8}{'alone [ms]':>12}{'together [ms]':>15}{'together/alone':>16}{'IQR':>14}")
    for name, (k, iters) in cases.items():
        def launch(o):
            return lambda: wp.launch(k, dim=a.n, inputs=[inp, outs[o], iters], device="cpu")
        launch(0)()  # compile and warm
        alone, together, ratio = [], [], []
        for _ in range(a.rounds):
            th, box = pinned(c0, launch(0))
            th.start()
            th.join()
            alone.append(box[0])
            ths = [pinned(c, launch(o)) for o, c in ((0, c0), (1, c1))]
            for th, _ in ths:
                th.start()
            for th, _ in ths:
                th.join()
            together.append(max(b[0] for _, b in ths))
            ratio.append(together[-1] / alone[-1])
        q = statistics.quantiles(ratio, n=4)
        print(f"{name:<8}{1e3 * statistics.median(alone):>12.2f}{1e3 * statistics.median(together):>15.2f}"
              f"{statistics.median(ratio):>16.2f}{f'{q[0]:.2f}-{q[2]:.2f}':>14}")


if __name__ == "__main__":
    main()
