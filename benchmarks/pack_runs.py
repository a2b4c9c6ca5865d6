"""Pack complete run files for the trip back from the GPU machine (8 files, 16 MB each), or slim them for
data/: every run without its particle snapshots (and the variables named in --drop, recorded in the file's
``kept_without`` attribute) into one tar, or into a folder (--dir), plus the full files named in --keep.

    python benchmarks/pack_runs.py runs/study/*.nc --out OUT --tar design_slim.tar --keep A10mm_f11Hz_H300mm
    python benchmarks/pack_runs.py runs/x/*.nc --dir data/x --drop probe_stress --zlib
"""
import argparse
import shutil
import sys
import tarfile
import tempfile
from pathlib import Path

import xarray as xr

ap = argparse.ArgumentParser()
ap.add_argument("runs", nargs="+")
ap.add_argument("--out", help="folder of the tar (and of the --keep files)")
ap.add_argument("--tar", default="runs_slim.tar", help="name of the tar of slim runs")
ap.add_argument("--dir", help="write the slim runs into this folder instead of a tar")
ap.add_argument("--keep", nargs="*", default=[], help="runs (parts of their names) also copied whole into --out")
ap.add_argument("--drop", nargs="*", default=[], help="further variables to leave out (e.g. probe_stress)")
ap.add_argument("--zlib", action="store_true", help="compress every variable (zlib level 4)")
a = ap.parse_args()
if (a.out is None) == (a.dir is None):
    sys.exit("pack_runs: give --out (a tar) or --dir (a folder of slim runs)")
dest = Path(a.dir) if a.dir else Path(tempfile.mkdtemp())
dest.mkdir(parents=True, exist_ok=True)
if a.out:
    Path(a.out).mkdir(parents=True, exist_ok=True)
slim = []
for f in map(Path, a.runs):
    if f.name.endswith(".ckpt.nc"):
        continue
    with xr.open_dataset(f) as ds:
        missing = [v for v in a.drop if v not in ds.variables]
        if missing:
            sys.exit(f"pack_runs: {f}: no variable {missing[0]!r} to drop (has: {', '.join(sorted(ds.data_vars))})")
        drop = [v for v in ds.variables if v.startswith(("particle_", "snapshot_"))] + list(a.drop)
        out = ds.drop_vars(drop).load()
        if a.drop:
            prev = out.attrs.get("kept_without")
            out.attrs["kept_without"] = ", ".join(([prev] if prev else []) + list(a.drop)) + " (data/README.md)"
        enc = {v: {"zlib": True, "complevel": 4} for v in out.data_vars if out[v].dtype.kind in "fiu"} if a.zlib else None
        out.to_netcdf(dest / f.name, encoding=enc)
    slim.append(dest / f.name)
    if a.out and any(k in f.name for k in a.keep):
        shutil.copy(f, Path(a.out) / f.name)
if a.dir:
    print("wrote", len(slim), "slim runs to", dest)
else:
    with tarfile.open(Path(a.out) / a.tar, "w") as t:
        for f in slim:
            t.add(f, arcname=f.name)
    print("packed", len(slim), "runs")
