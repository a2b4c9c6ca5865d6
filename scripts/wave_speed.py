"""P- and S-wave speeds of the quickstart's bonded bed from arrival times at the probes (docs/stiffness.md).

    python scripts/wave_speed.py [--set k=v ...] [--label NAME]                         # P: the pressure
    python scripts/wave_speed.py --component xz --set "board.direction=[0,0,1]"     # S: sigma_xz, vertical push

The board gives the 0-moment bed one push (a sine of 100 Hz and 0.5 mm: its first quarter cycle, 2.5 ms,
is the pulse; a much smaller push hardly loads the bed, which leans on the board at a few points:
scripts/board_gap.py) and the probes at 30, 60, 100 and 140 mm record the mean stress at 20 kHz
(dt = 2.5e-5 s, two steps a sample) for 8 ms.  The arrival time at a probe is when its pressure (or the
chosen stress component) first exceeds 20 % of its largest magnitude in the record; the speed is the slope
of a least-squares line of distance against arrival time.  Prints one line: the label, the arrival times
and the speed.
"""
import argparse
import sys
from pathlib import Path

import numpy as np
import xarray as xr

from dem_warp.runner import Run
from dem_warp.scene import load_scene

ROOT = Path(__file__).resolve().parents[1]


def arrival_times(ds, fraction=0.2, component=None):
    """(distances [m], arrival times [s]) of the probes: the first sample above fraction x the record's peak
    of the pressure (-sigma_xx), or of one stress component ("xz": the shear a vertical push sends along x)."""
    t = ds.time.values
    out_d, out_t = [], []
    for k, kind in enumerate(ds.kind.values):
        if kind != "probe":
            continue
        if component:
            p = ds.probe_stress.isel(distance=k).sel(component=component).values
        else:
            p = ds.pressure.isel(distance=k).values
        peak = np.nanmax(np.abs(p))
        above = np.nonzero(np.abs(p) >= fraction * peak)[0]
        if peak > 0 and len(above):
            out_d.append(float(ds.distance.values[k]))
            out_t.append(float(t[above[0]]))
    return np.array(out_d), np.array(out_t)


def main(argv):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--set", dest="overrides", action="append", default=[])
    ap.add_argument("--label", default="default")
    ap.add_argument("--out", default="/tmp/dem_warp_wave")
    ap.add_argument("--component", default=None, help="a probe stress component (xx yy zz xy xz yz) in place of the "
                                                      "pressure, e.g. xz with --set board.direction=[0,0,1] (S waves)")
    a = ap.parse_args(argv)
    ov = ["time.dt=2.5e-5", "time.sample_rate=20000", "time.duration=0.008", "board.frequency=100",
          "board.amplitude=0.0005", "sensor.enabled=false", "probes.distances=[0.03, 0.06, 0.1, 0.14]",
          "output.snapshot_cycle=-1", "time.checkpoint_interval=1.0", f"output.dir='{a.out}/{a.label}'"]
    cfg = load_scene(ROOT / "scenes" / "quickstart.toml", ov + a.overrides)
    path = Run(cfg, "cpu", progress=False, log=lambda m: None).execute(force=True)
    with xr.open_dataset(path) as ds:
        d, t = arrival_times(ds, component=a.component)
    c = np.polyfit(t, d, 1)[0] if len(d) >= 2 else float("nan")
    what = f"sigma_{a.component}" if a.component else "pressure"
    print(f"{a.label} ({what}): arrivals " + ", ".join(f"{x * 1000:.0f} mm {y * 1000:.2f} ms" for x, y in zip(d, t))
          + f"; speed = {c:.0f} m/s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
