"""Are this machine's two CPUs two cores, or two hyper-threads of one core?  (issue 17)

    python benchmarks/smt_probe.py [--n 20000] [--rounds 15] [--processes]

A cloud VM's vCPUs are often the two hardware threads of one physical core, which share its execution
ports and its L1/L2 caches; the guest's lscpu cannot tell (it shows "Thread(s) per core: 1").  Two
arithmetic Warp kernels tell it apart:
  * chain: one dependent multiply-add chain per item -- latency-bound, it uses a small share of a core's
    floating-point ports, so two hyper-threads of one core run two copies at full speed, as two cores do;
  * ports: 16 independent chains per item -- throughput-bound, it fills a core's ports, so two
    hyper-threads of one core share them (each runs at about half speed) while two cores do not.
  * gather: the DEM force kernel's shape (16 neighbours' positions an item, near in memory; ten launches),
    memory- and latency-bound.
Each kernel is launched over --n items from one thread pinned to CPU 0, then twice at once from two
threads pinned to CPUs 0 and 1 (each the whole work), alternated --rounds times; ``--processes`` runs the
two copies in two processes instead (one interpreter, one GIL, one Warp runtime each -- as LIGGGHTS' MPI
ranks), which separates what two threads of one process share from what the machine does.  Printed per
kernel: the median time alone and together, and the slowdown together/alone (1.0: the copies do not slow
each other; ~2 for "ports" with ~1 for "chain": one core's two hyper-threads).  Linux only
(os.sched_setaffinity).
"""
import argparse
import os
import statistics
import subprocess
import sys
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


@wp.kernel
def gather_kernel(x: wp.array(dtype=wp.vec3), nbr: wp.array(dtype=int), f: wp.array(dtype=wp.vec3), k: int):
    i = wp.tid()
    s = wp.vec3(0.0)
    for j in range(k):
        d = x[nbr[i * k + j]] - x[i]
        s = s + d * wp.length(d)
    f[i] = s


def make_cases(n):
    """{name: launch(o)} over ``n`` items; o (0 or 1) picks the output array, so two copies write apart."""
    rng = np.random.default_rng(1)
    inp = wp.array(np.linspace(0.0, 1.0, n, dtype=np.float32), dtype=float, device="cpu")
    outs = [wp.zeros(n, dtype=float, device="cpu") for _ in range(2)]
    x = wp.array(rng.random((n, 3)), dtype=wp.vec3, device="cpu")
    fo = [wp.zeros(n, dtype=wp.vec3, device="cpu") for _ in range(2)]
    # 16 neighbours near in memory, as in a bed numbered in space (benchmarks/thread_overlap.py's gather)
    nb = wp.array(np.clip(np.arange(n)[:, None] + rng.integers(-64, 64, (n, 16)), 0, n - 1).astype(np.int32).ravel(),
                  dtype=int, device="cpu")
    return {
        "chain": lambda o: wp.launch(chain_kernel, dim=n, inputs=[inp, outs[o], 1600], device="cpu"),
        "ports": lambda o: wp.launch(ports_kernel, dim=n, inputs=[inp, outs[o], 100], device="cpu"),
        "gather": lambda o: [wp.launch(gather_kernel, dim=n, inputs=[x, nb, fo[o], 16], device="cpu")
                             for _ in range(10)],
    }


def worker(cpu, n):
    """--worker: pinned to ``cpu``; for each kernel name read from stdin run one launch, print its time [s]."""
    os.sched_setaffinity(0, {cpu})
    wp.init()
    cases = make_cases(n)
    for c in cases.values():
        c(0)
    print("ready", flush=True)
    for line in sys.stdin:
        t0 = time.perf_counter()
        cases[line.strip()](0)
        print(time.perf_counter() - t0, flush=True)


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
    ap.add_argument("--processes", action="store_true",
                    help="run the copies in two processes (one GIL each) instead of two threads of one")
    ap.add_argument("--worker", type=int, default=None, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.worker is not None:
        return worker(a.worker, a.n)
    cpus = sorted(os.sched_getaffinity(0))
    if len(cpus) < 2:
        raise SystemExit("smt_probe: this process may use one CPU only")
    c0, c1 = cpus[0], cpus[1]
    print(f"smt_probe: CPUs {c0} and {c1}, {a.n} items, {a.rounds} rounds, copies in two "
          f"{'processes' if a.processes else 'threads'}; chain and ports 1600 multiply-adds an item, gather 10 "
          f"launches of 16 neighbours an item")
    print(f"{'kernel':<8}{'alone [ms]':>12}{'together [ms]':>15}{'together/alone':>16}{'IQR':>14}")
    if a.processes:
        procs = [subprocess.Popen([sys.executable, __file__, "--worker", str(c), "--n", str(a.n)], stdin=subprocess.PIPE,
                                  stdout=subprocess.PIPE, text=True) for c in (c0, c1)]
        for p in procs:
            while p.stdout.readline().strip() != "ready":
                pass

        def alone_fn(name):
            procs[0].stdin.write(name + "\n")
            procs[0].stdin.flush()
            return float(procs[0].stdout.readline())

        def together_fn(name):
            for p in procs:
                p.stdin.write(name + "\n")
                p.stdin.flush()
            return max(float(p.stdout.readline()) for p in procs)
        names = ["chain", "ports", "gather"]
    else:
        wp.init()
        cases = make_cases(a.n)
        names = list(cases)

        def alone_fn(name):
            th, box = pinned(c0, lambda: cases[name](0))
            th.start()
            th.join()
            return box[0]

        def together_fn(name):
            ths = [pinned(c, (lambda o: lambda: cases[name](o))(o)) for o, c in ((0, c0), (1, c1))]
            for th, _ in ths:
                th.start()
            for th, _ in ths:
                th.join()
            return max(b[0] for _, b in ths)
        for c in cases.values():
            c(0)  # compile and warm
    for name in names:
        alone, together, ratio = [], [], []
        for _ in range(a.rounds):
            alone.append(alone_fn(name))
            together.append(together_fn(name))
            ratio.append(together[-1] / alone[-1])
        q = statistics.quantiles(ratio, n=4)
        print(f"{name:<8}{1e3 * statistics.median(alone):>12.2f}{1e3 * statistics.median(together):>15.2f}"
              f"{statistics.median(ratio):>16.2f}{f'{q[0]:.2f}-{q[2]:.2f}':>14}", flush=True)
    if a.processes:
        for p in procs:
            p.stdin.close()
            p.wait()


if __name__ == "__main__":
    main()
