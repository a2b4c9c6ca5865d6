"""Compare two run files of the same scene (e.g. cpu and cuda:0) against the run-to-run spread.

    python scripts/compare_devices.py CPU.nc CUDA.nc --spread CPU_PERTURBED.nc [...]

A granular bed is chaotic: rounding differences (another device, another
summation order) grow until two runs differ like two realisations.  The
yardstick is therefore the spread of runs of the same device whose input
differs at rounding level (the board frequency by 1e-6): a difference
between devices within that spread (x1.5, for a spread from few runs) is
what chaos explains; one beyond it is a bug.  Prints one row per quantity
(peak pressure per channel by the study's definition, intact bonds, peak
board force) and exits 1 if any row is outside.
"""
import argparse
import sys

import numpy as np
import xarray as xr

from dem_warp.analysis.core import peak_pressure


def quantities(path):
    with xr.open_dataset(path) as ds:
        f = float(ds.frequency)
        pk = np.asarray(peak_pressure(ds.pressure, frequency=f), float)
        q = {f"peak {k} {d * 1000:.0f} mm [kPa]": v / 1e3 for k, d, v in zip(ds.kind.values, ds.distance.values, pk)}
        q["intact bonds (end)"] = float(ds.bond_count.values[-1])
        q["peak board force [N]"] = float(np.abs(ds.board_force.values).max())
        return q, ds.attrs.get("device", "?")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("ref")
    ap.add_argument("other")
    ap.add_argument("--spread", nargs="+", required=True, help="runs of the ref's device with a rounding-level perturbation")
    ap.add_argument("--factor", type=float, default=1.5)
    a = ap.parse_args(argv)
    ref, dev_r = quantities(a.ref)
    oth, dev_o = quantities(a.other)
    spr = [quantities(p)[0] for p in a.spread]
    bad = 0
    print(f"| quantity | {dev_r} | {dev_o} | difference | spread of {len(spr) + 1} {dev_r} runs | within |")
    print("|---|---|---|---|---|---|")
    for k, v in ref.items():
        vals = np.array([v] + [s[k] for s in spr])
        spread = float(vals.max() - vals.min())
        diff = abs(oth[k] - v)
        ok = diff <= a.factor * spread or (diff == 0.0) or (np.isnan(diff) and np.isnan(spread))
        bad += not ok
        print(f"| {k} | {v:.4g} | {oth[k]:.4g} | {diff:.3g} | {spread:.3g} | {'yes' if ok else 'NO'} |")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
