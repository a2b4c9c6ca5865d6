"""Compare two run files of the same scene (e.g. cpu and cuda:0) against the run-to-run spread.

    python scripts/compare_devices.py CPU.nc CUDA.nc --spread CPU_PERTURBED.nc [...]

A granular bed is chaotic while unbonded (the sensor's relaxation):
rounding differences (another device, another summation order) grow until
two runs differ like two realisations.  The yardstick is therefore the
scatter of runs of the ref's device from beds perturbed at rounding level
(scripts/perturbed_bed.py: each coordinate moved by one float32 ulp): the
other device passes where |other - mean| <= 3 x the standard deviation of
those runs (ref included); beyond that is more than rounding explains.
Prints one row per quantity (peak pressure per channel by the study's
definition, intact bonds, peak board force) and exits 1 if any row fails.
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
    ap.add_argument("--sigmas", type=float, default=3.0)
    a = ap.parse_args(argv)
    ref, dev_r = quantities(a.ref)
    oth, dev_o = quantities(a.other)
    spr = [quantities(p)[0] for p in a.spread]
    bad = 0
    print(f"| quantity | {dev_r}: mean +- std of {len(spr) + 1} runs | {dev_o} | (other - mean) / std | within {a.sigmas:g} std |")
    print("|---|---|---|---|---|")
    for k, v in ref.items():
        vals = np.array([v] + [s[k] for s in spr])
        m, sd = float(vals.mean()), float(vals.std(ddof=1))
        diff = oth[k] - m
        z = diff / sd if sd > 0 else (0.0 if diff == 0 else np.inf)
        ok = abs(z) <= a.sigmas
        bad += not ok
        print(f"| {k} | {m:.4g} +- {sd:.2g} | {oth[k]:.4g} | {z:+.2f} | {'yes' if ok else 'NO'} |")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
