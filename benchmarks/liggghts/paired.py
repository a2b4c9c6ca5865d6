"""dem_warp and LIGGGHTS-PUBLIC on the same bed, paired round by round (issue 17).

Each round times, one after the other: LIGGGHTS on one and on two MPI ranks (``mpirun -np 1|2 lmp -in
benchmarks/liggghts/bed.in``, its "Loop time" of the 300 timed steps), then one block of ``--steps`` steps
of dem_warp's serial step (graphs) and of the slab layout on one and on two threads.  Ratios are taken
within a round, so this VM's minute-to-minute drift of speed (BENCHMARKS.md) slows both codes of a round
alike; the table gives each ratio's median and interquartile range over the rounds.

    python benchmarks/liggghts/make_bed.py 25000
    python benchmarks/liggghts/paired.py --lmp /path/to/lmp --rounds 9

bench_bed.py's unbonded bed and benchmarks/liggghts/bed.in's are the same (benchmarks/liggghts/README.md).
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


def liggghts_seconds(lmp: str, np_: int) -> float:
    """Loop time [s] of bed.in's 300 timed steps on ``np_`` MPI ranks."""
    p = subprocess.run(["mpirun", "--allow-run-as-root", "-np", str(np_), lmp, "-in", "benchmarks/liggghts/bed.in",
                        "-log", "none"], cwd=ROOT, capture_output=True, text=True)
    loops = re.findall(r"Loop time of ([0-9.eE+-]+)", p.stdout)
    if p.returncode or len(loops) < 2:
        raise SystemExit(f"paired.py: LIGGGHTS on {np_} ranks failed (rc {p.returncode}); last output: "
                         f"{(p.stdout + p.stderr)[-400:]!r} -- build it as benchmarks/liggghts/README.md says")
    return float(loops[-1])


def natoms() -> int:
    text = (ROOT / "benchmarks/liggghts/bed.data").read_text().splitlines()[2]
    return int(text.split()[0])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--lmp", default=os.environ.get("LMP", "lmp"), help="the LIGGGHTS executable")
    ap.add_argument("--rounds", type=int, default=9)
    ap.add_argument("--steps", type=int, default=300, help="dem_warp's block (LIGGGHTS: bed.in's 300)")
    ap.add_argument("--warmup", type=int, default=30)
    a = ap.parse_args(argv)
    n = natoms()
    wp.init()
    cfgs = [("serial", None, None, "full"), ("slab1", None, 1, "slab"), ("slab2", None, 2, "slab")]
    runs = {}
    for label, graph, threads, layout in cfgs:
        model, state, solver, contacts, bl = bench_bed.build(n, "cpu", False, graph, None, threads, "lattice", layout)
        solver.advance(state, contacts, bl, a.warmup)
        solver.advance(state, contacts, bl, a.steps)  # captures the block's graph on the serial step
        runs[label] = (state, solver, contacts, bl)
    rate = {k: [] for k in ("lig1", "lig2", "serial", "slab1", "slab2")}
    for r in range(a.rounds):
        for np_ in (1, 2):
            rate[f"lig{np_}"].append(n * LIG_STEPS / liggghts_seconds(a.lmp, np_))
        for label, (state, solver, contacts, bl) in runs.items():
            t0 = time.perf_counter()
            solver.advance(state, contacts, bl, a.steps)
            wp.synchronize_device("cpu")
            rate[label].append(n * a.steps / (time.perf_counter() - t0))
        print(f"# round {r + 1}: " + "  ".join(f"{k} {v[-1]:.3e}" for k, v in rate.items()), flush=True)
    rate = {k: np.array(v) for k, v in rate.items()}
    best2 = np.maximum(rate["serial"], rate["slab2"])
    rows = [("LIGGGHTS np=2 / np=1", rate["lig2"] / rate["lig1"]),
            ("dem_warp slab 2 threads / 1 thread", rate["slab2"] / rate["slab1"]),
            ("dem_warp slab 2 threads / serial step", rate["slab2"] / rate["serial"]),
            ("dem_warp serial step / LIGGGHTS np=1", rate["serial"] / rate["lig1"]),
            ("dem_warp best on 2 cores / LIGGGHTS np=2", best2 / rate["lig2"])]
    print(f"# dem_warp vs LIGGGHTS, paired  {datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC  "
          f"{n} particles  {a.rounds} rounds  warp={wp.config.version}  dem_warp's contact loads "
          f"{'every step' if bench_bed.CONTACT_LOAD else 'off (as a run between snapshots)'}")
    print(f"{'code, configuration':<30} {'particle-steps/s, median (range)':>36}")
    names = {"lig1": "LIGGGHTS np=1", "lig2": "LIGGGHTS np=2", "serial": "dem_warp serial step (graphs)",
             "slab1": "dem_warp slab, 1 thread", "slab2": "dem_warp slab, 2 threads"}
    for k, v in rate.items():
        print(f"{names[k]:<30} {np.median(v):>12.3e} ({v.min():.2e}-{v.max():.2e})")
    print(f"{'ratio, same round':<42} {'median (IQR)':>18}")
    for label, v in rows:
        print(f"{label:<42} {np.median(v):>6.2f} ({np.percentile(v, 25):.2f}-{np.percentile(v, 75):.2f})")


if __name__ == "__main__":
    main()
