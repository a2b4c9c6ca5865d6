"""Particle snapshots of a run as legacy-VTK polydata files (open in ParaView)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import xarray as xr


def write_vtk_points(path, x, fields: dict):
    """ASCII legacy VTK: points with per-point scalar/vector fields."""
    x = np.asarray(x, dtype=np.float64)
    n = len(x)
    with open(path, "w") as fh:
        fh.write("# vtk DataFile Version 3.0\ndem_warp particles\nASCII\nDATASET POLYDATA\n")
        fh.write(f"POINTS {n} double\n")
        np.savetxt(fh, x, fmt="%.9g")
        fh.write(f"VERTICES {n} {2 * n}\n")
        np.savetxt(fh, np.stack([np.ones(n, int), np.arange(n)], 1), fmt="%d")
        fh.write(f"POINT_DATA {n}\n")
        for name, v in fields.items():
            v = np.asarray(v, dtype=np.float64)
            if v.ndim == 1:
                fh.write(f"SCALARS {name} double 1\nLOOKUP_TABLE default\n")
                np.savetxt(fh, v, fmt="%.9g")
            else:
                fh.write(f"VECTORS {name} double\n")
                np.savetxt(fh, v, fmt="%.9g")


def export_snapshots(run_file, out_dir):
    """One VTK file per snapshot taken in ``run_file`` (a run file) into ``out_dir``; returns their paths.
    A missing or unreadable file, or a run without snapshots: ConfigError naming the file."""
    from .errors import ConfigError
    try:
        ds = xr.open_dataset(run_file)
    except (OSError, ValueError) as e:
        raise ConfigError("RUN", str(run_file), f"a readable run file (netCDF) ({type(e).__name__}: {e})") from None
    with ds:
        if "particle_position" not in ds:
            raise ConfigError("RUN", str(run_file), "a run file with particle snapshots: this one has none (set "
                              "output.snapshot_cycle in the scene, e.g. --set output.snapshot_cycle=1, and rerun)")
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        paths = []
        for s in range(ds.sizes["snapshot"]):
            x = ds.particle_position.isel(snapshot=s).values
            if not np.isfinite(x).all():  # not reached by the run (yet)
                continue
            p = out / f"{Path(run_file).stem}_snap{s:02d}.vtk"
            write_vtk_points(p, x, {"radius": ds.particle_radius.values,
                                    "velocity": ds.particle_velocity.isel(snapshot=s).values,
                                    "net_force": ds.particle_net_force.isel(snapshot=s).values,
                                    "contact_force": ds.particle_contact_force.isel(snapshot=s).values})
            paths.append(p)
    return paths
