"""Particle numbering against step speed on a real bed: the order a bed was filled in against the cell
order of broadphase.library_order and a random permutation, the same particles, bonds formed afresh in each
numbering.

    python benchmarks/bench_order.py --bed prepared/soil-vibration-study-depth300mm-settled-KEY.nc \
        --scene scenes/study.toml --steps 20 --threads 1 2

The bed: a settled stage (x, radius) or a 0-moment state of a scene, or an ``.npz`` holding ``x`` (m, (n, 3))
and ``radius`` (m, (n,)) -- what ``gpu_session.sh fetchbed`` brings back from a card.  Each row: a fresh model at rest
(board still), the bonds of the scene formed, ``--warmup`` steps and one untimed block, then ``--steps`` timed
(median of ``--repeat`` blocks; bench_bed.time_blocks).  Prints a table of particle-steps/s.
"""
from __future__ import annotations

import argparse

import numpy as np
import warp as wp

from bench_bed import time_blocks
from dem_warp import checkpoint
from dem_warp.broadphase import library_order
from dem_warp.factory import build_model
from dem_warp.scene import load_scene
from dem_warp.scenebuild import scene_bond_params
from dem_warp.bonds import Bonds
from dem_warp.solver import Solver


def neighbour_gap(x, order, radius):
    """Median |i - j| over touching pairs (within 1.05 (R_i + R_j)) in a numbering."""
    from scipy.spatial import cKDTree
    xs = x[order]
    pairs = cKDTree(xs).query_pairs(2.1 * float(radius.max()), output_type="ndarray")
    return float(np.median(np.abs(pairs[:, 0] - pairs[:, 1]))) if len(pairs) else 0.0


def measure(cfg, x, r, order, device, threads, steps, warmup, repeat):
    model = build_model(cfg, x[order], r[order], device)
    solver = Solver(model, dt=cfg.dt, threads=threads)
    state = model.state()
    contacts = solver.contacts(state)
    params = scene_bond_params(cfg)
    bonds = None
    if params is not None:
        solver.rebuild(state, contacts)
        bonds = Bonds.form(model, state, contacts, params,
                           contact_radius=cfg.soil.bonds.contact_radius_factor * model.radius_np,
                           materials=[model.material_table.id(cfg.soil.material)])
    el, _ = time_blocks(solver, state, contacts, bonds, steps, warmup, repeat, device)
    return model.particle_count, (bonds.count if bonds else 0), el, model.particle_count * steps / el


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bed", required=True)
    ap.add_argument("--scene", required=True)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--threads", nargs="+", default=["0"], help="Solver(threads=...) values; 0 the serial step")
    ap.add_argument("--orders", nargs="+", default=["file", "cells", "morton"],
                    help="file (the bed's own), cells / morton (broadphase.library_order), shuffled (a random permutation)")
    a = ap.parse_args(argv)
    wp.init()
    cfg = load_scene(a.scene)
    arrays = dict(np.load(a.bed)) if a.bed.endswith(".npz") else checkpoint.load(a.bed)[0]
    x = np.asarray(arrays["x"], np.float64)
    r = np.asarray(arrays["radius"], np.float64)
    print(f"bed {a.bed}: {len(x)} particles; device {a.device}; {a.steps} steps a block, median of {a.repeat}")
    print("| order | threads | median neighbour index gap | particles | bonds | s / block | particle-steps/s |")
    print("|---|---|---|---|---|---|---|")
    for o in a.orders:
        if o == "file":
            order = np.arange(len(x))
        elif o == "shuffled":  # a bed built through the API in an arbitrary order (issue 39)
            order = np.random.default_rng(0).permutation(len(x))
        else:
            order = library_order(x, float(r.max()), o)
        gap = neighbour_gap(x, order, r)
        for t in a.threads:
            th = None if t == "0" else (t if t == "auto" else int(t))
            n, nb, el, psps = measure(cfg, x, r, order, a.device, th, a.steps, a.warmup, a.repeat)
            print(f"| {o} | {t} | {gap:.0f} | {n} | {nb} | {el:.2f} | {psps:.3g} |", flush=True)


if __name__ == "__main__":
    main()
