"""Pack complete run files for the trip back from the GPU machine (8 files, 16 MB each):
every run without its particle snapshots into one tar, plus the full files named in --keep."""
import argparse
import shutil
import tarfile
import tempfile
from pathlib import Path

import xarray as xr

ap = argparse.ArgumentParser()
ap.add_argument("runs", nargs="+")
ap.add_argument("--out", required=True)
ap.add_argument("--tar", default="runs_slim.tar", help="name of the tar of slim runs")
ap.add_argument("--keep", nargs="*", default=[])
a = ap.parse_args()
out = Path(a.out)
out.mkdir(parents=True, exist_ok=True)
tmp = Path(tempfile.mkdtemp())
slim = []
for f in map(Path, a.runs):
    if f.name.endswith(".ckpt.nc"):
        continue
    with xr.open_dataset(f) as ds:
        drop = [v for v in ds.variables if v.startswith(("particle_", "snapshot_"))]
        ds.drop_vars(drop).load().to_netcdf(tmp / f.name)
    slim.append(tmp / f.name)
    if any(k in f.name for k in a.keep):
        shutil.copy(f, out / f.name)
with tarfile.open(out / a.tar, "w") as t:
    for f in slim:
        t.add(f, arcname=f.name)
print("packed", len(slim), "runs")
