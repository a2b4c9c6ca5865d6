"""The bond strength calibrated under the study's protocol (docs/reproduction.md, 'The calibrated model under
the study's protocol'): level-0 runs of 1 s read as the study reads them -- the peak pressure is the mean of
the last five whole cycles' maxima -- one markdown row per run, the mean over the runs named in --beds (the
same condition on different beds, as the bench repeats each condition three times) and a figure.

    python scripts/calibration.py data/calibration/strength*_1s.nc data/calibration/cal_level0_*.nc \\
        data/study_calibrated/soil-vibration-study_A10mm_f11Hz_H300mm_probes.nc \\
        --beds seed2 seed3 A10mm_f11Hz_H300mm --figure docs/reproduction/calibration.png

Columns: the critical stresses, the bed (prepare.seed) and the step of each run (from its scene), the peak
[kPa] every 100 mm, the distance from which the measured peaks stay below 5 kPa (``measured_crossing``: no
fit), the bonds broken by the end of the run.
"""
import argparse
import json
import math
from pathlib import Path

import numpy as np
import xarray as xr

from dem_warp.analysis.core import measured_crossing, peak_pressure

STUDY_CROSSING = 0.466
"""The study's level-0 5 kPa distance [m] (issue 40)."""


def row(path):
    with xr.open_dataset(path) as ds:
        scene = json.loads(ds.attrs["scene_json"])
        peaks = peak_pressure(ds.pressure, ds.frequency, cycles=5).values  # the last five whole cycles
        d = ds.distance.values
        n0 = int(ds.attrs["bond_count_initial"])
        broken = n0 - int(ds.bond_count.values[-1])
        bonds = scene["soil"]["bonds"]
        return dict(name=Path(path).stem, strength=bonds["critical_normal_stress"], seed=scene["prepare"]["seed"],
                    dt=scene["time"]["dt"], probe=scene["probes"]["radius"], duration=float(ds.time.values[-1]), distance=d, peaks=peaks,
                    crossing=measured_crossing(d, peaks), broken=100.0 * broken / n0)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+")
    ap.add_argument("--beds", nargs="*", default=[], help="parts of run names whose mean is a row of its own")
    ap.add_argument("--figure", help="PNG of peak pressure against distance")
    a = ap.parse_args()
    rows = sorted((row(p) for p in a.runs), key=lambda r: (r["strength"], r["seed"], r["dt"]))
    d = rows[0]["distance"]
    cols = [i for i, x in enumerate(d) if abs(round(x / 0.1) * 0.1 - x) < 1e-9]
    fmt = lambda c: "none in the bin" if not math.isfinite(c) else f"{c * 1e3:.0f}"
    print("| run | strength [kPa] | bed (seed) | dt [s] | probe radius [mm] | " + " | ".join(f"{d[i] * 1e3:.0f}" for i in cols)
          + " | 5 kPa, points [mm] | bonds broken |")
    print("|" + "---|" * (7 + len(cols)))
    for r in rows:
        print(f"| {r['name']} | {r['strength'] / 1e3:.0f} | {r['seed']} | {r['dt']:.2g} | {r['probe'] * 1e3:.0f} | "
              + " | ".join(f"{r['peaks'][i] / 1e3:.3g}" for i in cols) + f" | {fmt(r['crossing'])} | {r['broken']:.2f} % |")
    beds = [r for r in rows if any(b in r["name"] for b in a.beds)]
    if beds:
        if len({r["strength"] for r in beds}) != 1 or len({r["dt"] for r in beds}) != 1:
            raise SystemExit("calibration.py: the --beds runs differ in more than their bed (strength or dt); name "
                             "runs of one strength and one step")
        m = np.mean([r["peaks"] for r in beds], axis=0)
        s = np.std([r["peaks"] for r in beds], axis=0, ddof=1)
        print(f"| mean of {len(beds)} beds | {beds[0]['strength'] / 1e3:.0f} | "
              f"{', '.join(str(r['seed']) for r in beds)} | {beds[0]['dt']:.2g} | {beds[0]['probe'] * 1e3:.0f} | "
              + " | ".join(f"{m[i] / 1e3:.3g} +- {s[i] / 1e3:.2g}" for i in cols) + f" | {fmt(measured_crossing(d, m))} | |")
    if a.figure:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        fig, ax = plt.subplots(figsize=(8, 5))
        for r in rows:
            ax.semilogy(r["distance"] * 1e3, r["peaks"] / 1e3, "o-", ms=3,
                        label=f"{r['strength'] / 1e3:.0f} kPa, bed {r['seed']}, dt {r['dt']:.2g} s, probes {r['probe'] * 1e3:.0f} mm "
                              f"(5 kPa: {fmt(r['crossing']) + (' mm' if math.isfinite(r['crossing']) else '')})")
        if beds:
            ax.semilogy(d * 1e3, m / 1e3, "k-", lw=2.5, label=f"mean of the {len(beds)} beds at {beds[0]['strength'] / 1e3:.0f} kPa")
        ax.axhline(5.0, color="k", ls="--", lw=1, label="cut-off 5 kPa")
        ax.axvline(STUDY_CROSSING * 1e3, color="r", ls=":", label="the study: 5 kPa at ~466 mm")
        ax.set_xlabel("vibration distance L [mm]")
        ax.set_ylabel("peak pressure [kPa] (mean of the last five cycles' maxima)")
        ax.set_title("level 0 (A = 10 mm, f = 11 Hz, H_s = 300 mm), 1 s, probes only: bond strength and bed")
        ax.set_ylim(1, None)
        ax.legend(fontsize=7)
        ax.grid(True, which="both", alpha=0.3)
        fig.tight_layout()
        fig.savefig(a.figure, dpi=120)
        print(f"wrote {a.figure}")


if __name__ == "__main__":
    main()
