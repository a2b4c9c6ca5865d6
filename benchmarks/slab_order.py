"""What the slab step's order costs on one thread (issue 39): the slab step (Solver(threads=1)) in the colour
order of single slabs (dem_warp.slabs with block=1: even slabs, then odd ones -- an order that fixes the bits
across thread counts), in its default blocks of slabs (slabs.block_size), and over the particles in index
order (one segment: a diagnostic, valid on one thread only, not a schedule threads could share), beside the
serial step; paired rounds in one process.  ``--blocks 3 6 12`` times those block sizes too, ``--threads 2``
the slab step on two threads (no index order then).

    python benchmarks/slab_order.py --bed benchmarks/liggghts/settled.data --steps 20 --rounds 3
    python benchmarks/slab_order.py --bed prepared/soil-vibration-study-depth300mm-settled-KEY.nc \
        --scene scenes/study.toml --steps 10                   # a scene's settled stage, its bonds formed

The bed: a LIGGGHTS data file (make_bed.py, pour.in; unbonded, bench_bed.py's laws) or, with --scene, a
settled stage or 0-moment state of that scene (x, radius; the scene's bonds formed afresh, as bench_order.py),
numbered along its cells (finalize's default).
Prints particle-steps/s per round and the median of each.
"""
from __future__ import annotations

import argparse
import time

import numpy as np
import warp as wp

import bench_bed
from dem_warp import slabs


def scene_bed(path, scene, threads):
    """(model, state, solver, contacts, bonds) of a scene's state file: bench_order.py's build, at rest."""
    from dem_warp import checkpoint
    from dem_warp.bonds import Bonds
    from dem_warp.factory import build_model
    from dem_warp.scene import load_scene
    from dem_warp.scenebuild import scene_bond_params
    from dem_warp.solver import Solver
    cfg = load_scene(scene)
    arrays = dict(np.load(path)) if str(path).endswith(".npz") else checkpoint.load(path)[0]
    x, r = np.asarray(arrays["x"], np.float64), np.asarray(arrays["radius"], np.float64)
    from dem_warp.model import particle_numbering
    order = particle_numbering(x, r, "cells")
    model = build_model(cfg, x[order], r[order], "cpu")
    solver = Solver(model, dt=cfg.dt, threads=threads)
    state = model.state()
    contacts = solver.contacts(state)
    bonds, params = None, scene_bond_params(cfg)
    if params is not None:
        solver.rebuild(state, contacts)
        bonds = Bonds.form(model, state, contacts, params,
                           contact_radius=cfg.soil.bonds.contact_radius_factor * model.radius_np,
                           materials=[model.material_table.id(cfg.soil.material)])
    return model, state, solver, contacts, bonds


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bed", required=True)
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--scene", help="the scene of a dem_warp state given as --bed (bench_order.py's build)")
    ap.add_argument("--blocks", type=int, nargs="*", default=[],
                    help="more block sizes to time (slabs a block; e.g. 3 6 12), beside blocks of 1 and the default")
    ap.add_argument("--threads", type=int, default=1, help="the slab step's threads (the index order: 1 only)")
    a = ap.parse_args(argv)
    colour_schedule, mode = slabs.schedule, {"order": "colour", "block": 1}

    def schedule(slab, bond_pairs, threads, rows=None):
        s = colour_schedule(slab, bond_pairs, threads, rows, block=mode["block"])
        if mode["order"] == "index":  # one thread: every particle and bond in one EVEN segment, in index order
            n, nb = len(slab), (0 if bond_pairs is None else len(bond_pairs))
            s.particles = np.arange(n, dtype=np.int32)
            s.bonds = np.arange(nb, dtype=np.int32) if nb else s.bonds
            s.segments = [[((0, n), (0, nb)), ((n, n), (nb, nb)), ((n, n), (nb, nb))]]
            s.far = (nb, nb)
        return s
    slabs.schedule = schedule
    wp.init()
    if a.scene:
        slab, serial = scene_bed(a.bed, a.scene, a.threads), scene_bed(a.bed, a.scene, None)
        n = slab[0].particle_count
    else:
        bed = bench_bed.read_liggghts_data(a.bed)
        n = len(bed[0])
        slab = bench_bed.build(n, "cpu", False, None, None, a.threads, "file", bed)
        serial = bench_bed.build(n, "cpu", False, None, None, None, "file", bed)
    for model, state, solver, contacts, bl in (slab, serial):
        solver.advance(state, contacts, bl, 5)
    labels = {"slab, colour order": ("colour", 1), "slab, blocks order": ("blocks", None)}
    labels.update({f"slab, blocks of {b}": ("blocks", b) for b in a.blocks})
    if a.threads == 1:
        labels["slab, index order"] = ("index", 1)
    rate = {k: [] for k in list(labels) + ["serial step"]}
    for r in range(a.rounds):
        for label in rate:
            model, state, solver, contacts, bl = serial if label == "serial step" else slab
            if label != "serial step":
                mode["order"], mode["block"] = labels[label]
                solver.slab_step._key = solver.slab_step._plan = None  # the schedule made again in this order
                solver.advance(state, contacts, bl, 1)
            t0 = time.perf_counter()
            solver.advance(state, contacts, bl, a.steps)
            wp.synchronize_device("cpu")
            rate[label].append(n * a.steps / (time.perf_counter() - t0))
        print(f"# round {r + 1}: " + "  ".join(f"{k} {v[-1]:.3e}" for k, v in rate.items()), flush=True)
    print(f"# {a.bed}: {n} particles, the slab step on {a.threads} thread(s), {a.rounds} rounds of {a.steps} steps; particle-steps/s, median")
    for label, v in rate.items():
        print(f"{label:<22} {np.median(v):.3e}  (x{np.median(np.array(v) / np.array(rate['slab, colour order'])):.2f} the colour order)")


if __name__ == "__main__":
    main()
