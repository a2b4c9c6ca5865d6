"""The bench_bed.py bed as LIGGGHTS data files (benchmarks/liggghts/README.md), into benchmarks/liggghts/:

    python benchmarks/liggghts/make_bed.py 25000            # bed.data, box.in: the lattice (bench_bed.py's)
    python benchmarks/liggghts/make_bed.py 25000 --pour     # loose.data, box.in: a loose cloud to pour
    mpirun -np 2 lmp -in benchmarks/liggghts/pour.in        # settled.data: the cloud poured and settled
    python benchmarks/liggghts/make_bed.py --dem-warp       # dw_settled.data: the same cloud settled by dem_warp

The lattice: simple cubic, spacing 2 R (1 - 0.001), z fastest.  The cloud: the same particles on a lattice
of spacing 2.3 R jittered by up to 0.1 R (no overlaps, seed 0), over the same floor, to fall and settle
under gravity (pour.in): the bed a user would have (issue 39).  The box (x, y) is the lattice's either way,
so the lattice and the settled bed share box.in and the wall planes.  ``--dem-warp`` pours loose.data in
dem_warp instead, as its factory fills a scene (dem_warp.factory: start velocities N(0, 0.01 m/s) plus
N(0, fill_speed) sideways, so that the bed forgets its lattice -- without them the jittered columns land on
each other and stand), with bench_bed.py's laws, dt and box, pour.in's 30 000 steps on two threads and on
until the rms speed is below 5 mm/s (the factory's criterion), and writes the settled bed in the solver's rows (ModelBuilder.finalize's default numbering, along the cells: the order a bed
dem_warp settled has; the committed dw_settled.data was written in Morton's, the default until 2026-12-24), the peer's bed's counterpart settled by this code (issue 39).
"""
import argparse
from pathlib import Path

import numpy as np

R = 0.004
here = Path(__file__).parent


def lattice_sides(n):
    side = int(round(n ** (1 / 3)))
    return side, int(np.ceil(n / (side * side)))


def write_data(path, x, title, hi_z, v=None):
    hi = lattice_hi(len(x))
    lines = [f"LIGGGHTS data file: {title}", "", f"{len(x)} atoms", "2 atom types", "",
             f"0 {hi[0]:.9g} xlo xhi", f"0 {hi[1]:.9g} ylo yhi", f"0 {hi_z:.9g} zlo zhi", "", "Atoms", ""]
    lines += [f"{i + 1} 1 {2 * R:.9g} 2600 {p[0]:.9g} {p[1]:.9g} {p[2]:.9g}" for i, p in enumerate(x)]
    path.write_text("\n".join(lines) + "\n")


def lattice_hi(n):
    side, nz = lattice_sides(n)
    s = 2 * R * 0.999
    return np.array([(side - 1) * s + 2 * R, (side - 1) * s + 2 * R, (nz - 1) * s + 2 * R])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("n", type=int, nargs="?", default=25000)
    ap.add_argument("--pour", action="store_true", help="loose.data: a jittered loose cloud for pour.in")
    ap.add_argument("--dem-warp", action="store_true", help="dw_settled.data: loose.data settled by dem_warp")
    ap.add_argument("--steps", type=int, default=30000, help="--dem-warp: steps of 3e-5 s at least (pour.in's T)")
    ap.add_argument("--fill-speed", type=float, default=1.0,
                    help="--dem-warp: the sideways start speed [m/s] (the study scene's prepare.fill_speed)")
    a = ap.parse_args(argv)
    if a.dem_warp:
        return settle_in_dem_warp(a.steps, a.fill_speed)
    side, nz = lattice_sides(a.n)
    hi = lattice_hi(a.n)
    lz = hi[2] * 1.5  # the lattice's box; the settled bed is lower than the lattice (random packing < 0.52)
    if a.pour:
        s = 2.3 * R
        per = int(np.floor((hi[0] - 2 * R) / s)) + 1
        layers = int(np.ceil(a.n / per**2))
        g = np.stack(np.meshgrid(np.arange(per), np.arange(per), np.arange(layers), indexing="ij"), -1).reshape(-1, 3)
        rng = np.random.default_rng(0)
        x = (g * s + 1.15 * R + rng.uniform(-0.1 * R, 0.1 * R, g.shape))[:a.n]
        lz = max(lz, x[:, 2].max() + 2 * R)
        write_data(here / "loose.data", x, f"a loose cloud of {a.n} to pour (make_bed.py --pour)", lz)
        print(a.n, "particles in a loose cloud to", x[:, 2].max(), "m; box", hi[:2], lz)
    else:
        g = np.stack(np.meshgrid(np.arange(side), np.arange(side), np.arange(nz), indexing="ij"), -1).reshape(-1, 3)
        x = (g * 2 * R * 0.999 + R)[:a.n]
        write_data(here / "bed.data", x, "bench_bed.py bed", lz)
        print(a.n, "particles", hi, lz)
    (here / "box.in").write_text(f"variable Lx equal {hi[0]:.9g}\nvariable Ly equal {hi[1]:.9g}\n"
                                 f"variable Lz equal {lz:.9g}\n")


def settle_in_dem_warp(steps, fill_speed, v_rest=5e-3):
    """loose.data poured and settled by dem_warp (bench_bed.build: the bench's laws, dt 3e-5 s, open box; the
    slab step on two threads), written to dw_settled.data in the solver's rows, the box's height kept."""
    import sys
    import time
    sys.path.insert(0, str(here.parent))
    import bench_bed
    import warp as wp
    wp.init()
    x, hi = bench_bed.read_liggghts_data(here / "loose.data")
    lz = float(next(ln.split()[1] for ln in (here / "loose.data").read_text().splitlines() if ln.endswith("zlo zhi")))
    model, state, solver, contacts, bonds = bench_bed.build(len(x), "cpu", False, threads=2, order="file", bed=(x, hi))
    rng = np.random.default_rng(0)
    state.write("v", rng.normal(0, 0.01, x.shape) + rng.normal(0, fill_speed, x.shape) * [1.0, 1.0, 0.0])
    t0 = time.perf_counter()
    k, rms = 0, np.inf
    while k < steps or (rms > v_rest and k < 3 * steps):
        solver.advance(state, contacts, bonds, 1000)
        k += 1000
        v = state.v.numpy()
        rms = float(np.sqrt((v ** 2).sum(1).mean()))
        print(f"make_bed --dem-warp: step {k} (at least {steps}), rms speed {rms:.3g} m/s, "
              f"top {state.x.numpy()[:, 2].max():.4f} m, {time.perf_counter() - t0:.0f} s", flush=True)
    steps = k
    xs = state.x.numpy().astype(np.float64)
    write_data(here / "dw_settled.data", xs, f"loose.data settled by dem_warp ({steps} steps of 3e-5 s), the "
               f"solver's rows ({model.numbering} numbering)", lz)
    print(len(xs), "particles settled to", xs[:, 2].max(), "m")


if __name__ == "__main__":
    main()
