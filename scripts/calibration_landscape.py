"""Peak pressures of the tiny test bed against one scene key, each value one run (docs/calibration.md).

    python scripts/calibration_landscape.py KEY K0 FACTORS [--set k=v ...]
    FREQS=6 DUR=0.85 CYC=4 python scripts/calibration_landscape.py materials.soil.shear_modulus 9.6e6 0.5,0.7,1,1.4,2

For each factor f the key is set to f x K0 and the bed run at each frequency of FREQS (default 30,40 Hz) for
DUR seconds (default 0.14 s); the line printed holds the peak pressures [kPa] (mean of CYC cycle maxima) at
the probes at 25 and 70 mm (radius 20 mm).  Runs go to /tmp/dem_warp_landscape/KEY/.
"""
import os
import sys
import time
from pathlib import Path

import numpy as np
import xarray as xr

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from scenes import tiny  # noqa: E402

from dem_warp.analysis.core import peak_pressure  # noqa: E402
from dem_warp.runner import Run  # noqa: E402


def main(argv):
    if len(argv) < 3:
        print(__doc__)
        return 2
    key, k0, facs = argv[0], float(argv[1]), [float(x) for x in argv[2].split(",")]
    extra = [a.split("=", 1)[1] if a.startswith("--set=") else a for a in argv[3:] if a != "--set"]
    dur, cyc = float(os.environ.get("DUR", "0.14")), int(os.environ.get("CYC", "3"))
    freqs = [float(x) for x in os.environ.get("FREQS", "30,40").split(",")]
    tmp = Path("/tmp/dem_warp_landscape") / key
    base = tiny(tmp, [f"time.duration={dur}", "output.snapshot_cycle=-1", "sensor.enabled=false", "probes.radius=0.02",
                      "probes.distances=[0.025, 0.07]"] + extra)
    for fac in facs:
        for f in freqs:
            c = base.with_overrides([f"{key}={k0 * fac!r}", f"board.frequency={f}", f"output.dir='{tmp}/r{fac}'"])
            t0 = time.time()
            p = Run(c, "cpu", progress=False, log=lambda m: None).execute(force=True)
            with xr.open_dataset(p) as ds:
                pk = peak_pressure(ds.pressure, f, cycles=cyc).values
            print(f"{key} x {fac:g}, {f:g} Hz ({time.time() - t0:.1f} s): peaks {np.round(pk / 1e3, 3)} kPa", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
