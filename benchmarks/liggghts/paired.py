"""dem_warp and LIGGGHTS-PUBLIC on the same bed, paired round by round (issues 17, 39).

Each round times, one after the other: LIGGGHTS on one and on two MPI ranks (``mpirun -np 1|2 lmp -in
benchmarks/liggghts/bed.in -var BED bed|settled``, its "Loop time" of the 300 timed steps), then one block
of ``--steps`` steps of dem_warp's serial step (graphs) and of the slab layout on one and on two threads, for
each numbering ``--orders`` names (file: the bed file's own order, as LIGGGHTS wrote it; random: the same
particles numbered at random, a bed built through the API in an arbitrary order; morton: dem_warp's cell
order, broadphase.spatial_order).  Ratios are taken within a round, so this VM's minute-to-minute drift of
speed (BENCHMARKS.md) slows both codes of a round alike; the table gives each ratio's median and
interquartile range over the rounds.

    python benchmarks/liggghts/make_bed.py 25000                      # the lattice: bed.data
    python benchmarks/liggghts/paired.py --lmp /path/to/lmp --rounds 9
    python benchmarks/liggghts/make_bed.py 25000 --pour && mpirun -np 2 lmp -in benchmarks/liggghts/pour.in
    python benchmarks/liggghts/paired.py --lmp /path/to/lmp --bed settled --orders file random morton

bench_bed.py's unbonded bed and benchmarks/liggghts/bed.in's are the same (benchmarks/liggghts/README.md);
with --bed settled both codes read settled.data, the bed pour.in poured and settled in LIGGGHTS; with --bed
dw_settled, dw_settled.data, the same cloud settled by dem_warp (make_bed.py --dem-warp), in dem_warp's order.
"""
from __future__ import annotations

import argparse
import datetime
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import warp as wp

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "benchmarks"))
import bench_bed  # noqa: E402

LIG_STEPS = 300  # bed.in's timed run


def liggghts_seconds(lmp: str, np_: int, bed: str) -> float:
    """Loop time [s] of bed.in's 300 timed steps on ``np_`` MPI ranks, the bed benchmarks/liggghts/{bed}.data."""
    p = subprocess.run(["mpirun", "--allow-run-as-root", "-np", str(np_), lmp, "-in", "benchmarks/liggghts/bed.in",
                        "-var", "BED", bed, "-log", "none"], cwd=ROOT, capture_output=True, text=True)
    loops = re.findall(r"Loop time of ([0-9.eE+-]+)", p.stdout)
    if p.returncode or len(loops) < 2:
        raise SystemExit(f"paired.py: LIGGGHTS on {np_} ranks failed (rc {p.returncode}); last output: "
                         f"{(p.stdout + p.stderr)[-400:]!r} -- build it as benchmarks/liggghts/README.md says")
    return float(loops[-1])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--lmp", default=os.environ.get("LMP", "lmp"), help="the LIGGGHTS executable")
    ap.add_argument("--rounds", type=int, default=9)
    ap.add_argument("--steps", type=int, default=300, help="dem_warp's block (LIGGGHTS: bed.in's 300)")
    ap.add_argument("--warmup", type=int, default=30)
    ap.add_argument("--bed", choices=["bed", "settled", "dw_settled"], default="bed",
                    help="bed: make_bed.py's lattice (bed.data); settled: pour.in's settled bed (settled.data); "
                         "dw_settled: the same cloud settled by dem_warp (make_bed.py --dem-warp)")
    ap.add_argument("--orders", nargs="+", default=["file"], choices=["file", "random", "morton", "cells", "layers"],
                    help="dem_warp's numberings of the bed (bench_bed.bed_order); the first is the ratios' reference")
    ap.add_argument("--numbering", choices=["given", "cells", "morton", "layers"],
                    help="ModelBuilder.finalize's order (bench_bed --numbering; default finalize's own); given: "
                         "--orders are the solver's rows")
    a = ap.parse_args(argv)
    bench_bed.NUMBERING = a.numbering
    path = ROOT / f"benchmarks/liggghts/{a.bed}.data"
    if not path.exists():
        raise SystemExit(f"paired.py: no {path}: make it first (benchmarks/liggghts/README.md)")
    bed = bench_bed.read_liggghts_data(path)
    n = len(bed[0])
    wp.init()
    runs = {}
    for o in a.orders:
        for label, threads in (("serial", None), ("slab1", 1), ("slab2", 2)):
            model, state, solver, contacts, bl = bench_bed.build(n, "cpu", False, None, None, threads, o, bed)
            solver.advance(state, contacts, bl, a.warmup)
            solver.advance(state, contacts, bl, a.steps)  # captures the block's graph on the serial step
            runs[f"{o}:{label}"] = (state, solver, contacts, bl)
    rate = {k: [] for k in ["lig1", "lig2", *runs]}
    for r in range(a.rounds):
        for np_ in (1, 2):
            rate[f"lig{np_}"].append(n * LIG_STEPS / liggghts_seconds(a.lmp, np_, a.bed))
        for label, (state, solver, contacts, bl) in runs.items():
            t0 = time.perf_counter()
            solver.advance(state, contacts, bl, a.steps)
            wp.synchronize_device("cpu")
            rate[label].append(n * a.steps / (time.perf_counter() - t0))
        print(f"# round {r + 1}: " + "  ".join(f"{k} {v[-1]:.3e}" for k, v in rate.items()), flush=True)
    rate = {k: np.array(v) for k, v in rate.items()}
    rows = [("LIGGGHTS np=2 / np=1", rate["lig2"] / rate["lig1"])]
    o0 = a.orders[0]
    for o in a.orders:
        best2 = np.maximum(rate[f"{o}:serial"], rate[f"{o}:slab2"])
        rows += [(f"[{o}] dem_warp slab 2 threads / 1 thread", rate[f"{o}:slab2"] / rate[f"{o}:slab1"]),
                 (f"[{o}] dem_warp slab 2 threads / serial step", rate[f"{o}:slab2"] / rate[f"{o}:serial"]),
                 (f"[{o}] dem_warp serial step / LIGGGHTS np=1", rate[f"{o}:serial"] / rate["lig1"]),
                 (f"[{o}] dem_warp slab 2 threads / LIGGGHTS np=2", rate[f"{o}:slab2"] / rate["lig2"]),
                 (f"[{o}] dem_warp best on 2 cores / LIGGGHTS np=2", best2 / rate["lig2"])]
        if o != o0:
            rows += [(f"[{o}] / [{o0}], slab 2 threads", rate[f"{o}:slab2"] / rate[f"{o0}:slab2"]),
                     (f"[{o}] / [{o0}], serial step", rate[f"{o}:serial"] / rate[f"{o0}:serial"])]
    print(f"# dem_warp vs LIGGGHTS, paired  {datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC  "
          f"bed {path.name}  finalize order {a.numbering or 'default'}  {n} particles  {a.rounds} rounds  warp={wp.config.version}  dem_warp's contact loads "
          f"{'every step' if bench_bed.CONTACT_LOAD else 'off (as a run between snapshots)'}")
    print(f"{'code, configuration':<36} {'particle-steps/s, median (range)':>36}")
    names = {"lig1": "LIGGGHTS np=1", "lig2": "LIGGGHTS np=2"}
    kinds = {"serial": "serial step (graphs)", "slab1": "slab, 1 thread", "slab2": "slab, 2 threads"}
    for k, v in rate.items():
        name = names.get(k) or f"dem_warp [{k.split(':')[0]}] {kinds[k.split(':')[1]]}"
        print(f"{name:<36} {np.median(v):>12.3e} ({v.min():.2e}-{v.max():.2e})")
    print(f"{'ratio, same round':<50} {'median (IQR)':>18}")
    for label, v in rows:
        print(f"{label:<50} {np.median(v):>6.2f} ({np.percentile(v, 25):.2f}-{np.percentile(v, 75):.2f})")

if __name__ == "__main__":
    main()
