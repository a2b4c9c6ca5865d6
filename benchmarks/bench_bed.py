"""Throughput of a dense bed: particle-steps per second.

A simple-cubic bed of touching soil particles (radius 4 mm, 0.1 % overlap,
about 6 contacts each -- the coordination of a settled bed) in a box of five
wall plates, under gravity, with Hertz-Mindlin + history + rolling friction;
with --bonds, the study's parallel bonds on every touching pair (~6 per
particle).  The step is the one a run takes between snapshots: no sums of
the particles' contact loads (Solver.contact_load = False; --contact-load:
with them, as every step before 2026-12-18).  Prints one table row per
configuration.

    python benchmarks/bench_bed.py --device cpu --n 25000
    python benchmarks/bench_bed.py --device cuda:0 --n 1000000 --steps 400
    python benchmarks/bench_bed.py --bed benchmarks/liggghts/settled.data --paired --threads 2 \
        --numbering given --order file cells morton random    # a settled bed's numberings (BENCHMARKS.md)

Every bed goes through ModelBuilder.finalize, which numbers it (along its cells by default) whatever --order gave:
--numbering given keeps --order's numbering as the solver's rows.
"""
from __future__ import annotations

import argparse
import datetime
import platform
import re
import time

import numpy as np
import warp as wp

import dem_warp as dw
from dem_warp import geometry

R = 0.004
CONTACT_LOAD = False
"""Solver.contact_load of the beds build() makes (--contact-load: True)."""
NUMBERING = None
"""ModelBuilder.finalize's order for the beds build() makes (--numbering; None: finalize's default)."""


def lattice(n):
    """The lattice bed: (x [n, 3] m, box top corner [3] m): simple cubic, spacing 2 R (1 - 0.001), z fastest."""
    side = int(round(n ** (1 / 3)))
    nx, ny = side, side
    nz = int(np.ceil(n / (nx * ny)))
    s = 2 * R * 0.999
    g = np.stack(np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij"), -1).reshape(-1, 3)
    # z-fastest ordering in memory is spatially coherent
    x = (g * s + R).astype(np.float64)[:n]
    return x, x.max(0) + R


def read_liggghts_data(path):
    """A LIGGGHTS data file's bed (make_bed.py's, or pour.in's write_data): (x [n, 3] m in the file's order,
    box top corner [3] m: the file's x and y extent, the bed's top).  Every atom must have the bench's radius R
    (a ConfigError-like SystemExit naming the file otherwise)."""
    lines = open(path).read().splitlines()
    box = {}
    for ln in lines[:20]:
        m = re.match(r"\s*(\S+)\s+(\S+)\s+([xyz])lo\s+[xyz]hi", ln)
        if m:
            box[m.group(3)] = (float(m.group(1)), float(m.group(2)))
    start = next(k for k, ln in enumerate(lines) if ln.strip().startswith("Atoms"))
    rows = []
    for ln in lines[start + 1:]:
        t = ln.split()
        if not t:
            if rows:
                break
            continue
        rows.append(t)
    a = np.array([[float(v) for v in t[:7]] for t in rows])  # id type diameter density x y z (granular)
    if not np.allclose(a[:, 2], 2 * R, rtol=1e-6):
        raise SystemExit(f"bench_bed: {path}: diameters {a[:, 2].min():.6g}-{a[:, 2].max():.6g} m; the bench's "
                         f"laws are set for one radius R = {R} m")
    x = a[:, 4:7]
    return x, np.array([box["x"][1], box["y"][1], x[:, 2].max() + R])


def bed_order(x, order):
    """The bed's numbering: "lattice" / "file" (as given), "random" (a fixed random permutation, seed 0: a bed
    built through the API in an arbitrary order) or "morton" / "cells" (broadphase.library_order)."""
    if order in ("lattice", "file"):
        return x
    if order == "random":  # the same bed, particles numbered at random: every gather out of spatial order
        return x[np.random.default_rng(0).permutation(len(x))]
    from dem_warp.broadphase import library_order
    return x[library_order(x, R, order)]  # (as the library numbers a bed)


def build(n, device, bonds, graph=None, slot_major=None, threads=None, order="lattice", bed=None):
    """The bench's model, state, solver, contacts and bonds (None unbonded): the lattice of ``n`` particles,
    or ``bed`` (x [m, 3] m, box top corner [3] m; ``n`` ignored), numbered as ``order`` says (bed_order)."""
    x, hi = lattice(n) if bed is None else bed
    x = bed_order(x, order)
    b = dw.ModelBuilder()
    b.add_material(dw.Material("soil", 2600.0, 9.6e6, 0.27))
    b.add_material(dw.Material("plastic", 1000.0, 1e8, 0.4))
    b.set_interaction("soil", "soil", dw.Interaction(0.25, 0.42, 0.14))
    b.set_interaction("soil", "plastic", dw.Interaction(0.34, 0.23, 0.07))
    b.add_particles(x, R, "soil")
    for name, (v, t) in geometry.open_box_plates([0, 0, 0], [hi[0], hi[1], hi[2] * 1.5]).items():
        b.add_wall(dw.Wall(name, v, t, "plastic"))
    model = b.finalize(device) if NUMBERING is None else b.finalize(device, order=NUMBERING)
    state = model.state()
    solver = dw.Solver(model, dt=3.0e-5, graph=graph, threads=threads)
    solver.contact_load = CONTACT_LOAD
    if slot_major is not None:
        solver.slot_major = slot_major  # the study scene's step (below the bond stability bound)
    contacts = solver.contacts(state)
    bl = None
    if bonds:
        p = dw.bond_params(7.85e8, 7.42e8, 5.65e7, 5.39e7, 0.0048)
        bl = dw.Bonds.form(model, state, contacts, p, contact_radius=1.05 * R)
    return model, state, solver, contacts, bl


def time_blocks(solver, state, contacts, bonds, steps, warmup, repeat, device) -> tuple[float, float]:
    """(median wall time [s] of ``repeat`` blocks of ``steps`` steps, each one ``Solver.advance`` call, after
    ``warmup`` steps and one untimed block that captures the block's graph where graphs are on; neighbour
    rebuilds a timed block)."""
    solver.advance(state, contacts, bonds, warmup)
    solver.advance(state, contacts, bonds, steps)
    wp.synchronize_device(device)
    r0 = contacts.rebuild_count
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        solver.advance(state, contacts, bonds, steps)
        wp.synchronize_device(device)
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), (contacts.rebuild_count - r0) / repeat


def measure(n, device, bonds, steps, warmup, repeat=3, graph=None, slot_major=None, threads=None, order="lattice",
            bed=None):
    """Median over ``repeat`` timed blocks of ``steps`` steps (after ``warmup``).

    Each block is one ``Solver.advance`` call: with graphs, one captured graph
    of ``steps`` steps (captured in the warm-up), replayed."""
    model, state, solver, contacts, bl = build(n, device, bonds, graph, slot_major, threads, order, bed)
    el, rebuilds = time_blocks(solver, state, contacts, bl, steps, warmup, repeat, device)
    nb = bl.count / model.particle_count if bl else 0.0
    return dict(n=model.particle_count, bonds_per_particle=2 * nb, steps=steps, seconds=el,
                psps=model.particle_count * steps / el, rebuilds=rebuilds,
                graph=solver.graph, slot_major=contacts.slot_major)


def paired(n, device, bonds, steps, warmup, repeat, configs, bed=None):
    """The configurations' blocks alternated round by round (each round times one block of each, in order),
    so that a machine whose speed drifts -- this project's 2-core VM runs one thread at times twice as fast as
    at others (BENCHMARKS.md) -- slows every configuration of a round alike.  ``configs``: (label, graph,
    threads, order) tuples (order: bed_order's), the first the reference; ``bed``: build's.  Returns one dict per configuration: the median
    particle-steps/s and the median, 25th and 75th percentile over the rounds of its speed over the
    reference's in the same round."""
    runs = []
    for label, graph, threads, order in configs:
        model, state, solver, contacts, bl = build(n, device, bonds, graph, None, threads, order, bed)
        solver.advance(state, contacts, bl, warmup)
        solver.advance(state, contacts, bl, steps)  # captures the block's graph where graphs are on
        runs.append((label, model, state, solver, contacts, bl))
    times = np.zeros((repeat, len(runs)))
    for k in range(repeat):
        for j, (_, _, state, solver, contacts, bl) in enumerate(runs):
            wp.synchronize_device(device)
            t0 = time.perf_counter()
            solver.advance(state, contacts, bl, steps)
            wp.synchronize_device(device)
            times[k, j] = time.perf_counter() - t0
    out = []
    for j, (label, model, *_rest, bl) in enumerate(runs):
        ratio = times[:, 0] / times[:, j]
        out.append(dict(label=label, n=model.particle_count, psps=model.particle_count * steps / np.median(times[:, j]),
                        ratio=float(np.median(ratio)), q25=float(np.percentile(ratio, 25)),
                        q75=float(np.percentile(ratio, 75)), bonds_per_particle=2 * bl.count / model.particle_count
                        if bl else 0.0))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--n", type=int, nargs="+", default=[25000])
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--warmup", type=int, default=20)
    ap.add_argument("--modes", nargs="+", default=["unbonded", "bonded"])
    ap.add_argument("--repeat", type=int, default=3, help="timed blocks; the median is reported")
    ap.add_argument("--graph", choices=["auto", "on", "off", "both"], default="auto",
                    help="captured graphs in Solver.advance (auto: the default, on)")
    ap.add_argument("--layout", choices=["auto", "slot", "particle", "both"], default="auto",
                    help="neighbour-slot storage order (auto: the device's default, slot-major on CUDA)")
    ap.add_argument("--threads", type=int, nargs="+", default=[0],
                    help="CPU threads of a step (Solver(threads=N): the slab layout; 0: the default serial step)")
    ap.add_argument("--contact-load", action="store_true", help="sum the particles' contact loads every step "
                                                                  "(Solver.contact_load; a run does so only for its snapshots)")
    ap.add_argument("--order", nargs="+", choices=["lattice", "file", "random", "morton", "cells", "layers", "both"],
                    default=["lattice"],
                    help="particle numbering: lattice / file (as built or read: z fastest for the lattice), random "
                         "(the same bed numbered at random: a bed built through the API in an arbitrary order), "
                         "morton / cells (broadphase.library_order); both: lattice and random")
    ap.add_argument("--numbering", choices=["given", "cells", "morton", "layers"],
                    help="ModelBuilder.finalize's order (default: finalize's own); given: the solver's rows are "
                         "the bed's numbering (--order), so the numberings themselves are compared")
    ap.add_argument("--bed", help="a LIGGGHTS data file (benchmarks/liggghts/make_bed.py, pour.in's settled.data) "
                                  "instead of the lattice; --n is then ignored")
    ap.add_argument("--paired", action="store_true",
                    help="alternate the default serial step and each --threads count (slab layout) block by block, "
                         "--repeat rounds, and print each one's speed over the serial step in the same round")
    a = ap.parse_args(argv)
    global CONTACT_LOAD, NUMBERING
    CONTACT_LOAD = bool(a.contact_load)
    NUMBERING = a.numbering
    orders = [o for k in a.order for o in (["lattice", "random"] if k == "both" else [k])]
    bed = read_liggghts_data(a.bed) if a.bed else None
    sizes = [len(bed[0])] if bed else a.n
    wp.init()
    dev = wp.get_device(a.device)
    name = dev.name if dev.is_cuda else platform.processor() or platform.machine()
    print(f"# dem_warp bench_bed  {datetime.date.today()}  device={a.device} ({name})  warp={wp.config.version}"
          + f"  contact loads {'every step' if CONTACT_LOAD else 'off (a run between snapshots)'}"
          + f"  bed {a.bed or 'lattice'}  finalize order {a.numbering or 'default'}" + ("  (* random particle order)" if "random" in orders else ""))
    if a.paired:
        configs = [(f"{o}: {'serial' if not t else f'threads={t} (slab)'}", None, t or None, o)
                   for o in orders for t in [0] + [t for t in a.threads if t]]
        print(f"{'mode':<10} {'configuration':<26} {'particles':>10} {'bonds/p':>8} {'steps':>6} "
              f"{'particle-steps/s':>17} {'x ' + configs[0][0] + ', median (IQR) of ' + str(a.repeat) + ' rounds':>44}")
        for n in sizes:
            for mode in a.modes:
                for r in paired(n, a.device, mode == "bonded", a.steps, a.warmup, a.repeat, configs, bed):
                    print(f"{mode:<10} {r['label']:<26} {r['n']:>10} {r['bonds_per_particle']:>8.2f} {a.steps:>6} "
                          f"{r['psps']:>17.3e} {r['ratio']:>14.2f} ({r['q25']:.2f}-{r['q75']:.2f})", flush=True)
        return
    graphs = {"auto": [None], "on": [True], "off": [False], "both": [False, True]}[a.graph]
    layouts = {"auto": [None], "slot": [True], "particle": [False], "both": [False, True]}[a.layout]
    print(f"{'mode':<10} {'threads':>7} {'graph':>5} {'slots':>8} {'particles':>10} {'bonds/p':>8} {'steps':>6} {'s/block':>9} {'particle-steps/s':>17} {'rebuilds':>8}")
    for n in sizes:
        for mode in a.modes:
            combos = [(g, l, t, o) for g in graphs for l in layouts for t in a.threads for o in orders]
            for graph, sm, th, od in combos:
                r = measure(n, a.device, mode == "bonded", a.steps, a.warmup, a.repeat, graph, sm, th or None, od, bed)
                print(f"{mode + ('*' if od == 'random' else ''):<10} {(f'{th}' if th else '-'):>7} {('on' if r['graph'] else 'off'):>5} {('slot' if r['slot_major'] else 'particle'):>8} {r['n']:>10} {r['bonds_per_particle']:>8.2f} "
                      f"{r['steps']:>6} {r['seconds']:>9.3f} {r['psps']:>17.3e} {r['rebuilds']:>8.1f}", flush=True)

if __name__ == "__main__":
    main()
