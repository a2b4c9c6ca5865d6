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
"""
from __future__ import annotations

import argparse
import datetime
import platform
import time

import numpy as np
import warp as wp

import dem_warp as dw
from dem_warp import geometry

R = 0.004
CONTACT_LOAD = False
"""Solver.contact_load of the beds build() makes (--contact-load: True)."""


def build(n, device, bonds, graph=None, slot_major=None, threads=None, order="lattice"):
    side = int(round(n ** (1 / 3)))
    nx, ny = side, side
    nz = int(np.ceil(n / (nx * ny)))
    s = 2 * R * 0.999
    g = np.stack(np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij"), -1).reshape(-1, 3)
    # z-fastest ordering in memory is spatially coherent
    x = (g * s + R).astype(np.float64)[:n]
    if order == "random":  # the same bed, particles numbered at random: every gather out of spatial order
        x = x[np.random.default_rng(0).permutation(len(x))]
    b = dw.ModelBuilder()
    b.add_material(dw.Material("soil", 2600.0, 9.6e6, 0.27))
    b.add_material(dw.Material("plastic", 1000.0, 1e8, 0.4))
    b.set_interaction("soil", "soil", dw.Interaction(0.25, 0.42, 0.14))
    b.set_interaction("soil", "plastic", dw.Interaction(0.34, 0.23, 0.07))
    b.add_particles(x, R, "soil")
    hi = x.max(0) + R
    for name, (v, t) in geometry.open_box_plates([0, 0, 0], [hi[0], hi[1], hi[2] * 1.5]).items():
        b.add_wall(dw.Wall(name, v, t, "plastic"))
    model = b.finalize(device)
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


def measure(n, device, bonds, steps, warmup, repeat=3, graph=None, slot_major=None, threads=None, order="lattice"):
    """Median over ``repeat`` timed blocks of ``steps`` steps (after ``warmup``).

    Each block is one ``Solver.advance`` call: with graphs, one captured graph
    of ``steps`` steps (captured in the warm-up), replayed."""
    model, state, solver, contacts, bl = build(n, device, bonds, graph, slot_major, threads, order)
    el, rebuilds = time_blocks(solver, state, contacts, bl, steps, warmup, repeat, device)
    nb = bl.count / model.particle_count if bl else 0.0
    return dict(n=model.particle_count, bonds_per_particle=2 * nb, steps=steps, seconds=el,
                psps=model.particle_count * steps / el, rebuilds=rebuilds,
                graph=solver.graph, slot_major=contacts.slot_major)


def paired(n, device, bonds, steps, warmup, repeat, configs, order="lattice"):
    """The configurations' blocks alternated round by round (each round times one block of each, in order),
    so that a machine whose speed drifts -- this project's 2-core VM runs one thread at times twice as fast as
    at others (BENCHMARKS.md) -- slows every configuration of a round alike.  ``configs``: (label, graph,
    threads) tuples, the first the reference.  Returns one dict per configuration: the median
    particle-steps/s and the median, 25th and 75th percentile over the rounds of its speed over the
    reference's in the same round."""
    runs = []
    for label, graph, threads in configs:
        model, state, solver, contacts, bl = build(n, device, bonds, graph, None, threads, order)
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
    ap.add_argument("--order", choices=["lattice", "random", "both"], default="lattice",
                    help="particle numbering: lattice (z fastest, spatially coherent) or random (the same bed, "
                         "numbered at random: what a bed that has moved looks like to the gathers)")
    ap.add_argument("--paired", action="store_true",
                    help="alternate the default serial step and each --threads count (slab layout) block by block, "
                         "--repeat rounds, and print each one's speed over the serial step in the same round")
    a = ap.parse_args(argv)
    global CONTACT_LOAD
    CONTACT_LOAD = bool(a.contact_load)
    wp.init()
    dev = wp.get_device(a.device)
    name = dev.name if dev.is_cuda else platform.processor() or platform.machine()
    print(f"# dem_warp bench_bed  {datetime.date.today()}  device={a.device} ({name})  warp={wp.config.version}"
          + f"  contact loads {'every step' if CONTACT_LOAD else 'off (a run between snapshots)'}"
          + ("  (* random particle order)" if a.order != "lattice" else ""))
    if a.paired:
        configs = [("serial (default)", None, None)] + [(f"threads={t} (slab)", None, t)
                                                                for t in a.threads if t]
        print(f"{'mode':<10} {'configuration':<18} {'particles':>10} {'bonds/p':>8} {'steps':>6} "
              f"{'particle-steps/s':>17} {'x serial, median (IQR) of ' + str(a.repeat) + ' rounds':>36}")
        for n in a.n:
            for mode in a.modes:
                for r in paired(n, a.device, mode == "bonded", a.steps, a.warmup, a.repeat, configs, a.order):
                    print(f"{mode:<10} {r['label']:<18} {r['n']:>10} {r['bonds_per_particle']:>8.2f} {a.steps:>6} "
                          f"{r['psps']:>17.3e} {r['ratio']:>14.2f} ({r['q25']:.2f}-{r['q75']:.2f})", flush=True)
        return
    graphs = {"auto": [None], "on": [True], "off": [False], "both": [False, True]}[a.graph]
    layouts = {"auto": [None], "slot": [True], "particle": [False], "both": [False, True]}[a.layout]
    print(f"{'mode':<10} {'threads':>7} {'graph':>5} {'slots':>8} {'particles':>10} {'bonds/p':>8} {'steps':>6} {'s/block':>9} {'particle-steps/s':>17} {'rebuilds':>8}")
    for n in a.n:
        for mode in a.modes:
            orders = ["lattice", "random"] if a.order == "both" else [a.order]
            combos = [(g, l, t, o) for g in graphs for l in layouts for t in a.threads for o in orders]
            for graph, sm, th, od in combos:
                r = measure(n, a.device, mode == "bonded", a.steps, a.warmup, a.repeat, graph, sm, th or None, od)
                print(f"{mode + ('*' if od == 'random' else ''):<10} {(f'{th}' if th else '-'):>7} {('on' if r['graph'] else 'off'):>5} {('slot' if r['slot_major'] else 'particle'):>8} {r['n']:>10} {r['bonds_per_particle']:>8.2f} "
                      f"{r['steps']:>6} {r['seconds']:>9.3f} {r['psps']:>17.3e} {r['rebuilds']:>8.1f}", flush=True)


if __name__ == "__main__":
    main()
