"""Wall time of a small design: sequential, and on a local dask.distributed cluster of 1 and 2 workers.

    python benchmarks/bench_sweep.py [--duration 0.2]

The tiny scene of the tests (a few hundred particles; tests/scenes.py), its 0-moment state prepared once
before timing, a 4-run design (3 amplitudes, one more frequency); prints a table for BENCHMARKS.md.
"""
import argparse
import datetime
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from scenes import tiny  # noqa: E402

from dem_warp.cluster import run_sweep_distributed  # noqa: E402
from dem_warp.factory import prepare  # noqa: E402
from dem_warp.sweep import run_sweep  # noqa: E402

def main():  # a main guard: the workers are spawned processes that import this file
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=0.2, help="vibration per run [s]")
    a = ap.parse_args()
    tmp = Path(tempfile.mkdtemp())
    cfg = tiny(tmp, ["design.amplitude=[0.0015, 0.002, 0.0025]", "design.frequency=[30.0, 40.0]",
                     f"time.duration={a.duration}", "output.snapshot_cycle=-1"])
    prepare(cfg, "cpu", progress=False, log=lambda m: None)
    factors = ["amplitude", "frequency"]
    rows = []
    t = time.perf_counter()
    run_sweep(cfg.with_overrides([f"output.dir='{tmp}/seq'"]), "cpu", factors=factors, log=lambda m: None, progress=False)
    rows.append(("sequential (one process)", time.perf_counter() - t))
    for n in (1, 2):
        t = time.perf_counter()
        rep = run_sweep_distributed(cfg.with_overrides([f"output.dir='{tmp}/w{n}'"]), "cpu", workers=n, factors=factors,
                                    log=lambda m: None)
        assert not rep.failed and len(rep.written) == 4
        rows.append((f"dask.distributed, {n} worker process{'es' if n > 1 else ''}", time.perf_counter() - t))
    print(f"# bench_sweep  {datetime.date.today()}  {platform.machine()}  {os.cpu_count()} cores  4 runs x {a.duration} s")
    print("| how | wall [s] | speed-up over 1 worker |")
    print("|---|---|---|")
    for name, w in rows:
        print(f"| {name} | {w:.1f} | {rows[1][1] / w:.2f} |")


if __name__ == "__main__":
    main()
