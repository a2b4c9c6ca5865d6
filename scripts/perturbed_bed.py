"""Copy a 0-moment state with every position moved by a rounding-level amount (float32 ulps).

    python scripts/perturbed_bed.py prepared/quickstart-....nc /tmp/pert1 --seed 1
    dem-warp run scenes/quickstart.toml --set "output.prepared_dir='/tmp/pert1'" --out /tmp/p1.nc

The copy keeps the file name (its preparation key), so a run that points
output.prepared_dir at the folder starts from it.  Runs from such copies
give the run-to-run spread that rounding alone explains (a granular bed is
chaotic while unbonded): the yardstick scripts/compare_devices.py holds a
difference between devices to.
"""
import argparse
from pathlib import Path

import numpy as np

from dem_warp import checkpoint

ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("src")
ap.add_argument("folder")
ap.add_argument("--seed", type=int, default=1)
ap.add_argument("--ulps", type=int, default=1, help="largest move per coordinate, in float32 ulps")
a = ap.parse_args()
arrays, attrs = checkpoint.load(a.src)
x = np.asarray(arrays["x"], np.float32)
k = np.random.default_rng(a.seed).integers(-a.ulps, a.ulps + 1, x.shape)
xp = x.copy()
for _ in range(a.ulps):
    xp = np.where(k > 0, np.nextafter(xp, np.float32(np.inf)), np.where(k < 0, np.nextafter(xp, np.float32(-np.inf)), xp))
    k = k - np.sign(k)
arrays["x"] = xp
out = Path(a.folder) / Path(a.src).name
out.parent.mkdir(parents=True, exist_ok=True)
checkpoint.write_netcdf_atomic(checkpoint.to_dataset(arrays, attrs), out)
print(f"wrote {out}: {int((xp != x).sum())} coordinates moved by up to {a.ulps} ulp")
