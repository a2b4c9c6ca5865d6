"""The run file's contract: one definition of every variable, built and checked here.

    ds = run_dataset(time=t, distance=d, kind=k, pressure=p, ..., attrs={...})
    validate(ds)          # run_dataset already does; readers may too

``VARIABLES`` names each variable and coordinate of a run file with its
dimensions, units and long name; ``docs/output.md`` documents exactly these
(``tests/test_output.py`` checks it).  The runner builds its files here and
so does :func:`dem_warp.analysis.synthetic.synthetic_run`, so the analysis
is tested on files of the same shape as the simulation's.  Also here: the run file on disk (its name,
``is_complete``, the scene it holds, ``check_writable``, the ``RunLock`` beside it).
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import xarray as xr

from .errors import OutputError

if TYPE_CHECKING:
    from .scene import SceneConfig

COMPONENTS = ("xx", "yy", "zz", "xy", "xz", "yz")
"""Order of the probe stress components."""


@dataclass(frozen=True)
class Var:
    """One variable of the run file's schema: its dims, units, long name, and whether every file has it."""
    dims: tuple
    units: str | None
    long_name: str
    required: bool = True
    """Present in every run file (False: only with snapshots, bonds, or probes)."""
    coord: bool = False


VARIABLES = {
    # coordinates
    "time": Var(("time",), "s", "time since the board started moving", coord=True),
    "distance": Var(("distance",), "m", "vibration distance from the board face", coord=True),
    "kind": Var(("distance",), None, "channel kind: sensor, probe or board", coord=True),
    "component": Var(("component",), None, "probe stress component", coord=True),
    "axis": Var(("axis",), None, "axis", coord=True),
    "amplitude": Var((), "m", "board amplitude A", coord=True),
    "frequency": Var((), "Hz", "board frequency f", coord=True),
    "soil_depth": Var((), "m", "soil depth H_s above the board centre", coord=True),
    # records
    "pressure": Var(("time", "distance"), "Pa", "pressure on a face normal to the drive direction (zeroed sensor, "
                    "board face, or -sigma_xx of a probe)"),
    "pressure_offset": Var(("distance",), "Pa", "static sensor reading subtracted (zeroing before the test)"),
    "probe_stress": Var(("time", "distance", "component"), "Pa",
                        "mean stress in the probe volume (Love-Weber, tension positive)"),
    "board_displacement": Var(("time",), "m", "board displacement along the drive direction"),
    "board_force": Var(("time",), "N", "force of the soil on the board along the drive direction"),
    "board_force_vector": Var(("time", "axis"), "N", "force of the soil on the board"),
    "bond_count": Var(("time",), "1", "intact bonds"),
    "sensor_displacement": Var(("time", "axis"), "m", "displacement of the physical sensor from its place at the "
                               "end of its insertion (0 for a fixed sensor; sensor.motion)", required=False),
    "sensor_force_vector": Var(("time", "axis"), "N", "force of the soil on the physical sensor's whole surface "
                               "(sensing face, back face and rim)", required=False),
    # snapshots (output.snapshot_cycle >= 0)
    "snapshot_time": Var(("snapshot",), "s", "snapshot time since the board started moving", required=False),
    "snapshot_phase": Var(("snapshot",), "1", "fraction of the excitation cycle", required=False),
    "snapshot_board_displacement": Var(("snapshot",), "m", "board displacement at the snapshot", required=False),
    "particle_position": Var(("snapshot", "particle", "axis"), "m", "particle centre", required=False),
    "particle_velocity": Var(("snapshot", "particle", "axis"), "m/s", "particle velocity", required=False),
    "particle_net_force": Var(("snapshot", "particle", "axis"), "N", "net contact and bond force on the particle",
                              required=False),
    "particle_contact_force": Var(("snapshot", "particle"), "N",
                                  "sum of the magnitudes of the particle's contact and bond forces", required=False),
    "particle_radius": Var(("particle",), "m", "particle radius", required=False),
    "particle_index": Var(("particle",), "1", "particle id in the run", required=False),
    "broken_bond_position": Var(("broken_bond", "axis"), "m", "midpoint of each broken bond when the file was written",
                                required=False),
}

ATTRS = ("scene", "dt", "sample_rate", "duration", "particle_count", "removed_particles", "device", "complete",
         "samples_written", "wall_seconds", "prepared_file", "bond_count_initial", "scene_json", "created")
"""Global attributes every run file carries (besides amplitude, frequency, soil_depth and CF's title/Conventions/source)."""

_EXTRA_ATTRS = {"time": {}, "pressure": {"cell_methods": "time: mean (interval: sample period)"}}


class ContractError(ValueError):
    """A dataset that does not follow the run file's contract."""


def _attrs(name):
    v = VARIABLES[name]
    a = {"long_name": v.long_name}
    if v.units is not None:
        a["units"] = v.units
    a.update(_EXTRA_ATTRS.get(name, {}))
    return a


def run_dataset(*, time, distance, kind, pressure, board_displacement, board_force_vector, direction, amplitude,
                frequency, soil_depth, pressure_offset=None, probe_stress=None, bond_count=None, snapshots=None,
                broken_bond_position=None, sensor_displacement=None, sensor_force_vector=None, attrs=None,
                check=True) -> xr.Dataset:
    """The run file as an ``xarray.Dataset`` from its arrays (SI units, shapes as in VARIABLES).

    board_force is the projection of board_force_vector [T, 3] on the unit
    drive ``direction``.  ``snapshots``: dict of the snapshot variables
    (snapshot_time, ..., particle_index) or None.  ``attrs`` adds to the
    CF attributes; ``sensor_displacement`` [T, 3] and ``sensor_force_vector`` [T, 3] are written when given
    (runs with a physical sensor);
    with ``check`` the result is validated.
    """
    t = np.asarray(time, float)
    d = np.asarray(distance, float)
    nt, nd = len(t), len(d)
    direction = np.asarray(direction, float) / np.linalg.norm(direction)
    fv = np.asarray(board_force_vector, float).reshape(nt, 3)
    values = {
        "pressure": np.asarray(pressure, float).reshape(nt, nd),
        "pressure_offset": np.zeros(nd) if pressure_offset is None else np.asarray(pressure_offset, float),
        "probe_stress": (np.full((nt, nd, 6), np.nan) if probe_stress is None
                         else np.asarray(probe_stress, float).reshape(nt, nd, 6)),
        "board_displacement": np.asarray(board_displacement, float),
        "board_force": fv @ direction,
        "board_force_vector": fv,
        "bond_count": np.zeros(nt, np.int64) if bond_count is None else np.asarray(bond_count),
    }
    ds = xr.Dataset({k: (VARIABLES[k].dims, v, _attrs(k)) for k, v in values.items()},
                    coords={"time": ("time", t, _attrs("time")), "distance": ("distance", d, _attrs("distance")),
                            "kind": ("distance", np.asarray(kind), _attrs("kind")),
                            "component": ("component", list(COMPONENTS)), "axis": ("axis", ["x", "y", "z"]),
                            "amplitude": ((), float(amplitude), _attrs("amplitude")),
                            "frequency": ((), float(frequency), _attrs("frequency")),
                            "soil_depth": ((), float(soil_depth), _attrs("soil_depth"))})
    for name, arr in (snapshots or {}).items():
        if name not in VARIABLES:
            raise ContractError(f"{name!r} is not a run-file variable (dem_warp.output.VARIABLES)")
        ds[name] = (VARIABLES[name].dims[: np.ndim(arr)], arr, _attrs(name))
    if sensor_displacement is not None:
        ds["sensor_displacement"] = (VARIABLES["sensor_displacement"].dims,
                                     np.asarray(sensor_displacement, float).reshape(nt, 3), _attrs("sensor_displacement"))
    if sensor_force_vector is not None:
        ds["sensor_force_vector"] = (VARIABLES["sensor_force_vector"].dims,
                                     np.asarray(sensor_force_vector, float).reshape(nt, 3), _attrs("sensor_force_vector"))
    if broken_bond_position is not None:
        ds["broken_bond_position"] = (VARIABLES["broken_bond_position"].dims, np.asarray(broken_bond_position).reshape(-1, 3),
                                      _attrs("broken_bond_position"))
    for name in ("kind", "component", "axis"):
        # fixed-length characters on disk, not HDF5 variable-length strings: several vlen string
        # variables read through dask threads have crashed libnetcdf/HDF5 (a segfault in analyze)
        ds[name].encoding["dtype"] = "S1"
    ds.attrs.update({"Conventions": "CF-1.10", "amplitude": float(amplitude), "frequency": float(frequency),
                     "soil_depth": float(soil_depth)})
    ds.attrs.update(attrs or {})
    if check:
        validate(ds, require_attrs=False)
    return ds


def validate(ds: xr.Dataset, *, require_attrs=True) -> xr.Dataset:
    """Raise ContractError unless ``ds`` follows the contract: every required variable, each
    with its dimensions and units, and nothing that VARIABLES does not name."""
    names = set(ds.variables)
    for name, v in VARIABLES.items():
        if name not in names:
            if v.required:
                raise ContractError(f"run file lacks {name!r} ({v.long_name})")
            continue
        if tuple(ds[name].dims) != v.dims:
            raise ContractError(f"{name!r} has dims {tuple(ds[name].dims)}, the contract says {v.dims}")
        if v.units is not None and ds[name].attrs.get("units") != v.units:
            raise ContractError(f"{name!r} has units {ds[name].attrs.get('units')!r}, the contract says {v.units!r}")
    unknown = sorted(names - set(VARIABLES))
    if unknown:
        raise ContractError(f"variables outside the contract: {unknown} (add them to dem_warp.output.VARIABLES "
                            "and docs/output.md)")
    if require_attrs:
        missing = [a for a in ATTRS if a not in ds.attrs]
        if missing:
            raise ContractError(f"run file lacks attributes {missing}")
    return ds


# --------------------------------------------------------------------------- the run file on disk: its name,
# whether it is complete, the scene it holds, its lock


def run_name(cfg: SceneConfig) -> str:
    """The run's name from its scene: name, amplitude, frequency, depth and sensor distance (or probes)."""
    sens = f"_L{round(cfg.sensor.distance * 1000):d}mm" if cfg.sensor.enabled else "_probes"
    return (f"{cfg.name}_A{cfg.board.amplitude * 1000:g}mm_f{cfg.board.frequency:g}Hz"
            f"_H{round(cfg.soil.depth * 1000):d}mm{sens}")


def default_output(cfg: SceneConfig) -> Path:
    """output.dir (relative to the working directory) / run_name.nc"""
    return Path(cfg.output.dir) / f"{run_name(cfg)}.nc"


def is_complete(path) -> bool:
    """True when ``path`` is a run file whose attribute ``complete`` is 1 (False if absent or unreadable)."""
    path = Path(path)
    if not path.exists():
        return False
    try:
        with xr.open_dataset(path) as ds:
            return int(ds.attrs.get("complete", 0)) == 1
    except (OSError, ValueError):
        return False


def scene_difference(path, cfg: SceneConfig) -> str:
    """Dotted keys in which the scene recorded in run file ``path`` differs from ``cfg`` ('' if none)."""
    try:
        with xr.open_dataset(path) as ds:
            old = json.loads(ds.attrs.get("scene_json", "{}"))
    except (OSError, ValueError):
        return ""
    new = json.loads(cfg.to_json())
    keys = []

    def walk(a, b, prefix):
        if isinstance(a, dict) and isinstance(b, dict):
            for k in sorted(set(a) | set(b)):
                walk(a.get(k), b.get(k), f"{prefix}.{k}" if prefix else k)
        elif a != b and prefix != "source":
            keys.append(prefix)
    walk(old, new, "")
    return ", ".join(keys[:6]) + (" ..." if len(keys) > 6 else "")


def check_writable(path):
    """Create the output folder and make sure a file can be written there, before any computing."""
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        probe = path.parent / f".{path.name}.{os.getpid()}.probe"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as e:
        raise OutputError(f"cannot write to {path.parent} ({e.strerror or e}); choose another --out or output.dir") from None


class RunLock:
    """Exclusive lock ``RUN.nc.lock`` (holding the pid) while a run writes ``RUN.nc``.

    A lock whose process no longer exists (a run killed with -9) is stale
    and taken over; a live one makes the second run refuse at its start.
    """

    def __init__(self, out):
        self.path = Path(str(out) + ".lock")
        self.held = False

    def __enter__(self):
        for _ in range(2):
            try:
                fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                try:
                    pid = int(self.path.read_text().strip() or 0)
                except (OSError, ValueError):
                    pid = 0
                if pid > 0 and _alive(pid) and pid != os.getpid():
                    raise OutputError(f"another run (pid {pid}) is writing {str(self.path)[:-5]}; wait for it to finish, "
                                      f"or remove {self.path} if no such run exists") from None
                self.path.unlink(missing_ok=True)  # stale: its process is gone
                continue
            with os.fdopen(fd, "w") as f:
                f.write(str(os.getpid()))
            self.held = True
            return self
        raise OutputError(f"could not take the lock {self.path}; remove it if no run is writing")

    def __exit__(self, *exc):
        if self.held:
            self.path.unlink(missing_ok=True)
            self.held = False
        return False


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True
