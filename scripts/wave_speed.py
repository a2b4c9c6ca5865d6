"""P- and S-wave speeds of the quickstart's bonded bed from arrival times at the probes (docs/stiffness.md).

    python scripts/wave_speed.py [--set k=v ...] [--label NAME]                         # P: the pressure
    python scripts/wave_speed.py --component xz --set "board.direction=[0,0,1]"     # S: sigma_xz, vertical push
    python scripts/wave_speed.py --scene scenes/study.toml --full-scale              # the study's bed (P)

The board gives the 0-moment bed one push (a sine of 100 Hz and 0.5 mm: its first quarter cycle, 2.5 ms,
is the pulse; a much smaller push hardly loads the bed, which leans on the board at a few points:
scripts/board_gap.py) and the probes at 30, 60, 100 and 140 mm record the mean stress at 20 kHz
(dt = 2.5e-5 s, two steps a sample) for 8 ms.  The arrival time at a probe is when its pressure (or the
chosen stress component) first exceeds 20 % of its largest magnitude in the record; the speed is the slope
of a least-squares line of distance against arrival time.  Prints one line: the label, the arrival times
and the speed.

``--full-scale`` keeps the scene's own dt (the prepared bed's key holds it: another dt would prepare a new
bed), samples every second step (1 / (2 dt)), puts probes at 50-600 mm and records 12 ms (a P wave at
~80 m/s crosses 600 mm in ~7.5 ms; --duration changes it).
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
    """(distances [m], arrival times [s]) of the probes: the first sample where the change since the first
    sample exceeds fraction x the record's largest change, of the pressure (-sigma_xx) or of one stress
    component ("xz": the shear a vertical push sends along x).  The change, not the value: far from the board
    the pulse (0.2 kPa at 600 mm at full scale) is smaller than the static, geostatic pressure (~1.3 kPa)."""
    t = ds.time.values
    out_d, out_t = [], []
    for k, kind in enumerate(ds.kind.values):
        if kind != "probe":
            continue
        if component:
            p = ds.probe_stress.isel(distance=k).sel(component=component).values
        else:
            p = ds.pressure.isel(distance=k).values
        p = p - p[0]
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
    ap.add_argument("--scene", default=str(ROOT / "scenes" / "quickstart.toml"))
    ap.add_argument("--full-scale", action="store_true", help="the scene's dt, probes at 50-600 mm, 12 ms (above)")
    ap.add_argument("--duration", type=float, default=None, help="record length [s] (8 ms; --full-scale: 12 ms)")
    ap.add_argument("--threads", default="auto", help="CPU threads of the run (as dem-warp run --threads)")
    ap.add_argument("--record", default=None, help="read the arrivals from this run file instead of running")
    a = ap.parse_args(argv)
    if a.record:
        return report(a.record, a.label, a.component)
    if a.full_scale:
        dt = load_scene(a.scene, a.overrides).dt
        ov = [f"time.sample_rate={1.0 / (2.0 * dt)!r}", f"time.duration={a.duration or 0.012!r}",
              "probes.distances=[" + ", ".join(f"{0.05 * k:.2f}" for k in range(1, 13)) + "]"]
    else:
        ov = ["time.dt=2.5e-5", "time.sample_rate=20000", f"time.duration={a.duration or 0.008!r}",
              "probes.distances=[0.03, 0.06, 0.1, 0.14]"]
    ov += ["board.frequency=100", "board.amplitude=0.0005", "sensor.enabled=false", "output.snapshot_cycle=-1",
           "time.checkpoint_interval=1.0", f"output.dir='{a.out}/{a.label}'"]
    cfg = load_scene(a.scene, ov + a.overrides)
    threads = a.threads if a.threads == "auto" else int(a.threads)
    path = Run(cfg, "cpu", progress=a.full_scale, log=print if a.full_scale else (lambda m: None),
               threads=threads).execute(force=True)
    return report(path, a.label, a.component)


def report(path, label, component):
    """Print the arrivals in the run file ``path`` and the speed they give."""
    with xr.open_dataset(path) as ds:
        d, t = arrival_times(ds, component=component)
    c = np.polyfit(t, d, 1)[0] if len(d) >= 2 else float("nan")
    what = f"sigma_{component}" if component else "pressure"
    print(f"{label} ({what}): arrivals " + ", ".join(f"{x * 1000:.0f} mm {y * 1000:.2f} ms" for x, y in zip(d, t))
          + f"; speed = {c:.0f} m/s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
