"""Save and restore the full simulation state (state, contacts, bonds) as netCDF.

A checkpoint holds everything the next step reads -- positions, velocities,
spins, Kahan compensations, the neighbour list with its tangential history,
wall-contact history, bond state, time and step count -- so a restored run
continues bit-identically on the same device type (tested on the CPU).
Files are written to ``PATH.tmp`` and renamed, so a stopped write never
leaves a half file behind.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import warp as wp
import xarray as xr

from .errors import OutputError

from .model import Model, State
from .contacts import Contacts
from .bonds import Bonds
from .record import RunRecord
from .solver import Solver

FORMAT = "dem_warp-checkpoint-1"


@dataclass(frozen=True)
class StateField:
    """One array of a state file (a prepared state, its settled stage, a run checkpoint)."""

    units: str | None
    shape: str
    """Shape and dtype, N particles, K neighbour slots, W walls, B bonds (stored flat where it says so)."""
    doc: str
    group: str = "state"
    """"bed" (every file), "state" (a full state: a prepared state, a checkpoint; the settled stage and an
    unfinished layered fill hold the bed alone), "contacts" (with a neighbour list), "bonds" (with bonds),
    "extra" (per file kind)."""
    required: bool = True
    """In every file of its group (False: written since a later date; a file without it still loads)."""


STATE_FIELDS = {
    # the state
    "x": StateField("m", "[N, 3] float32 (float64 in a settled stage)", "particle centre", "bed"),
    "v": StateField("m/s", "[N, 3] float32 (float64 in a settled stage)", "particle velocity", "bed"),
    "omega": StateField("rad/s", "[N, 3] float32", "particle angular velocity"),
    "x_comp": StateField("m", "[N, 3] float32", "Kahan compensation of x (kernels.kahan_add)"),
    "v_comp": StateField("m/s", "[N, 3] float32", "Kahan compensation of v"),
    "f_ext": StateField("N", "[N, 3] float32", "external force on each particle (besides gravity)"),
    "time": StateField("s", "[1] float64", "simulated time"),
    "step_count": StateField("1", "[1] int64", "steps taken"),
    "wall_offset": StateField("m", "[W, 3] float32", "each wall's offset from its mesh (a free wall's pose)",
                              required=False),
    "wall_velocity": StateField("m/s", "[W, 3] float32", "each wall's velocity", required=False),
    # the neighbour list (contacts.Contacts)
    "nbr_capacity": StateField("1", "[1] int64", "neighbour slots per particle, K", "contacts"),
    "nbr_count": StateField("1", "[N] int32", "neighbours in each particle's row", "contacts"),
    "nbr_index": StateField("1", "[N K] int32 (particle-major, flat)", "neighbour ids", "contacts"),
    "nbr_shear": StateField("m", "[N K, 3] float32 (particle-major, flat)", "tangential spring of each pair",
                            "contacts"),
    "nbr_half": StateField("1", "[1] int64", "list layout: 0 both directions, 1 each pair once (j > i), 2 the "
                           "slab layout (checkpoint.convert_layout)", "contacts", required=False),
    "x_ref": StateField("m", "[N, 3] float32", "positions at the last build (the skin check)", "contacts"),
    "skin": StateField("m", "[1] float64", "Verlet skin", "contacts"),
    "rebuild_count": StateField("1", "[1] int64", "builds so far", "contacts"),
    "wall_shear": StateField("m", "[N W, 3] float32 (flat)", "tangential spring of each particle-wall contact",
                             "contacts"),
    "wall_mask": StateField("1", "[N] int32", "walls near each particle at the last build (-1: every wall)",
                            "contacts", required=False),
    "wall_offset_ref": StateField("m", "[W, 3] float32", "wall offsets at the last build", "contacts",
                                  required=False),
    # the bonds (bonds.Bonds)
    "bond_pairs": StateField("1", "[B, 2] int", "the two particles of each bond", "bonds"),
    "bond_fn": StateField("N", "[B] float32", "bond normal force, compression positive", "bonds"),
    "bond_ft": StateField("N", "[B, 3] float32", "bond shear force on the first particle", "bonds"),
    "bond_mn": StateField("N m", "[B] float32", "bond twisting moment on the first particle", "bonds"),
    "bond_mt": StateField("N m", "[B, 3] float32", "bond bending moment on the first particle", "bonds"),
    "bond_active": StateField("1", "[B] int32", "1 while the bond is intact", "bonds"),
    "bond_broken_count": StateField("1", "[1] int32", "bonds broken so far", "bonds"),
    # per file kind
    "radius": StateField("m", "[N] float64", "particle radius (every prepared state, its settled stage and a "
                         "run checkpoint; a state saved by checkpoint.save alone has none)", "bed", required=False),
    "material": StateField("1", "[N] int32", "particle material id (a prepared state, a run checkpoint)", "extra",
                           required=False),
    "particle_id": StateField("1", "[N] int64", "the caller's id of each row (Model.particle_id), written where "
                              "finalize renumbered the particles; absent, the rows are the caller's ids", "bed",
                              required=False),
}
"""Every array a state file may hold besides the run record (``rec_<name>``: record.RunRecord): one definition,
``load`` checks a file against it and docs/output.md lists it (tests/test_checkpoint.py)."""


def check_fields(arrays: dict, path) -> None:
    """OutputError naming ``path`` and the array when a state file holds an array the schema does not know, or
    lacks one its groups need (the bed's always, the state's when it has a step count, the contacts' when it has a
    neighbour list, the bonds' when it has bonds)."""
    names = [k for k in arrays if not k.startswith(RECORD_PREFIX)]
    unknown = sorted(k for k in names if k not in STATE_FIELDS)
    groups = {"bed", "extra"} | ({"state"} if "step_count" in arrays else set()) | (
        {"contacts"} if "nbr_count" in arrays else set()) | ({"bonds"} if "bond_pairs" in arrays else set())
    missing = sorted(k for k, f in STATE_FIELDS.items() if f.group in groups and f.required and k not in arrays)
    if unknown or missing:
        what = f"an array {unknown[0]!r} this version does not know" if unknown else f"no {missing[0]!r}"
        raise OutputError(f"{path} is a dem_warp state with {what} (written by another version); delete it, then "
                          "`dem-warp prepare SCENE` (a prepared state) or rerun without --resume (a checkpoint)")


def collect(state: State, contacts: Contacts | None = None, bonds: Bonds | None = None) -> dict:
    """Host copies of every array needed to continue the run."""
    out = {
        "x": state.x.numpy(), "v": state.v.numpy(), "omega": state.omega.numpy(),
        "x_comp": state.x_comp.numpy(), "v_comp": state.v_comp.numpy(), "f_ext": state.f_ext.numpy(),
        "time": state.time.numpy(), "step_count": np.array([state.step_count], dtype=np.int64),
        "wall_offset": state.walls.offset.numpy(), "wall_velocity": state.walls.velocity.numpy(),
    }
    if state.renumbered:  # the rows are the solver's: the caller's id of each (Model.particle_id)
        out["particle_id"] = np.asarray(state.particle_id, np.int64)
    if contacts is not None:
        cnt, idx, sh = contacts.numpy_lists()  # particle-major [N, K] whatever the device's storage order
        out.update({
            "nbr_capacity": np.array([contacts.list.capacity], dtype=np.int64),
            "nbr_count": cnt, "nbr_index": idx.reshape(-1), "nbr_shear": sh.reshape(-1, 3),
            "x_ref": contacts.x_ref.numpy(),
            "wall_shear": contacts.wall_shear.numpy(), "skin": np.array([contacts.skin]),
            "rebuild_count": np.array([contacts.rebuild_count], dtype=np.int64),
            "nbr_half": np.array([contacts.half], dtype=np.int64),
            "wall_mask": contacts.wall_mask.numpy(), "wall_offset_ref": contacts.wall_offset_ref.numpy(),
        })
    if bonds is not None:
        out.update(bonds.to_numpy())
    return out


def write_netcdf_atomic(ds: xr.Dataset, path):
    """Write ``ds`` to ``path`` (netCDF4) through a temporary file beside it, renamed into place: a reader never
    sees half a file, and a failed write leaves the old one."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    ds.to_netcdf(tmp, engine="netcdf4")
    os.replace(tmp, path)


def to_dataset(arrays: dict, attrs: dict | None = None) -> xr.Dataset:
    """The state arrays ``arrays`` (name -> array) as an xarray Dataset, dims named ``{name}_d{i}``, with the
    format attribute and ``attrs``."""
    vars_ = {}
    for k, a in arrays.items():
        a = np.asarray(a)
        dims = tuple(f"{k}_d{i}" for i in range(a.ndim))
        vars_[k] = (dims, a)
    ds = xr.Dataset(vars_)
    ds.attrs.update({"format": FORMAT, **(attrs or {})})
    return ds


def save(path, state: State, contacts: Contacts | None = None, bonds: Bonds | None = None, *, extra=None,
         attrs=None):
    """Write a checkpoint (``extra``: more named numpy arrays, e.g. particle radii)."""
    arrays = collect(state, contacts, bonds)
    arrays.update(extra or {})
    write_netcdf_atomic(to_dataset(arrays, attrs), path)


def load(path) -> tuple[dict, dict]:
    """Read a checkpoint: (arrays, attrs).  A corrupt, truncated or foreign file raises
    OutputError naming it and what to do (delete it: prepare or the run builds it again)."""
    try:
        with xr.open_dataset(path, engine="netcdf4", mask_and_scale=False) as ds:
            fmt = ds.attrs.get("format")
            if fmt == FORMAT:
                arrays = {k: ds[k].values for k in ds.data_vars}
                attrs = dict(ds.attrs)
    except (OSError, ValueError, RuntimeError) as e:
        raise OutputError(f"{path} is not a readable dem_warp state (corrupt or truncated: {type(e).__name__}); "
                          "delete it, then `dem-warp prepare SCENE` (a prepared state) or rerun without --resume "
                          "(a checkpoint)") from None
    if fmt == FORMAT:
        check_fields(arrays, path)  # (outside the try: its OutputError is its own message)
        return arrays, attrs
    raise OutputError(f"{path} is not a dem_warp state (format = {fmt!r}); delete it or point output.prepared_dir elsewhere")


RECORD_PREFIX = "rec_"
"""Prefix of a run's record arrays inside its checkpoint (one definition: RunCheckpoint)."""


class RunCheckpoint:
    """A run's checkpoint: the simulation state (``arrays``: what ``collect`` gives, with the particle radii and
    materials), the record so far (``record``: a RunRecord, dem_warp.record) and what the run
    needs to continue under the same scene (``scene_json``, ``removed_particles``, ``prepared_file``).
    One definition of the file: ``save`` writes it, ``load`` reads it back."""

    def __init__(self, arrays: dict, record: RunRecord, scene_json: str, removed_particles: int = 0, prepared_file: str = ""):
        self.arrays = arrays
        self.record = record
        self.scene_json = scene_json
        self.removed_particles = int(removed_particles)
        self.prepared_file = str(prepared_file)

    @staticmethod
    def save(path, state: State, contacts, bonds, *, radius, material, record: RunRecord, scene_json: str,
             removed_particles: int, prepared_file: str):
        """Write the checkpoint of a run (atomically, like every state file)."""
        extra = {"radius": radius, "material": np.asarray(material, np.int32)}
        extra.update({RECORD_PREFIX + k: v for k, v in record.to_arrays().items()})
        save(path, state, contacts, bonds, extra=extra,
             attrs={"kind": "run checkpoint", "scene_json": scene_json, "removed_particles": int(removed_particles),
                    "prepared_file": str(prepared_file)})

    @classmethod
    def load(cls, path) -> "RunCheckpoint":
        """Read a run's checkpoint (OutputError naming the file when it is not one)."""
        arrays, attrs = load(path)
        if "scene_json" not in attrs:
            raise OutputError(f"{path} is a dem_warp state but not a run checkpoint (no scene_json); delete it or rerun "
                              "without --resume")
        record = {k[len(RECORD_PREFIX):]: np.asarray(arrays.pop(k)) for k in list(arrays) if k.startswith(RECORD_PREFIX)}
        return cls(arrays, RunRecord.from_arrays(record, path), attrs["scene_json"], attrs.get("removed_particles", 0), attrs.get("prepared_file", ""))


def read_attrs(path) -> dict:
    """A state file's attributes without reading its arrays ({} for a file that is no readable netCDF)."""
    try:
        with xr.open_dataset(path, engine="netcdf4") as ds:
            return dict(ds.attrs)
    except (OSError, ValueError, RuntimeError):
        return {}


def restore_state(model: Model, arrays: dict, path="the state") -> State:
    """A State of ``model`` holding ``arrays`` (load's); an OutputError naming ``path`` when the file's rows are
    numbered otherwise than the model's (its particle_id, absent: the caller's ids)."""
    saved = np.asarray(arrays.get("particle_id", np.arange(len(np.asarray(arrays["x"])))), np.int64)
    if saved.shape != model.particle_id.shape or np.any(saved != model.particle_id):
        raise OutputError(f"{path} holds {len(saved)} particles numbered otherwise than this model's "
                          f"{model.particle_count} (finalize order {model.numbering!r}); build the model as the "
                          "one that saved it (the same particles, walls and finalize order)")
    s = State(model)
    d = model.device
    for name in ("x", "v", "omega", "x_comp", "v_comp", "f_ext"):
        getattr(s, name).assign(wp.array(np.asarray(arrays[name], np.float32), dtype=wp.vec3, device=d))
    s.time.assign(wp.array(np.asarray(arrays["time"], np.float64), dtype=wp.float64, device=d))
    s.step_count = int(np.asarray(arrays["step_count"])[0])
    # a free wall's pose is state (a prescribed wall's is recomputed from the time each step); written since
    # free walls exist, and only where the walls are the same in number (the run adds the sensor last)
    if "wall_offset" in arrays and len(np.asarray(arrays["wall_offset"])) == s.walls.offset.shape[0]:
        s.walls.offset.assign(wp.array(np.asarray(arrays["wall_offset"], np.float32), dtype=wp.vec3, device=d))
        s.walls.velocity.assign(wp.array(np.asarray(arrays["wall_velocity"], np.float32), dtype=wp.vec3, device=d))
    return s


def restore_contacts(solver: Solver, arrays: dict) -> Contacts:
    """The Contacts of ``solver`` from a state file's arrays: the neighbour list with its tangential histories,
    its reference positions and wall histories, in the solver's layout (converted when the file holds another)."""
    m = solver.model
    d = m.device
    half = int(np.asarray(arrays.get("nbr_half", [0]))[0])
    slab = None
    if solver.half == 2:  # the slabs of the last build, numbered again from its positions
        from .contacts import slab_width, slabs
        slab = slabs(np.asarray(arrays["x_ref"], np.float32).reshape(-1, 3),
                     slab_width(m, float(np.asarray(arrays["skin"])[0])))[0]
    if half != solver.half or (slab is not None and not _slab_oriented(arrays, slab)):
        # (a slab list whose particles were renumbered or removed, checkpoint.subset, may no longer follow
        # the slabs numbered from its positions: turned to them, or two threads could write one particle)
        arrays = convert_layout(arrays, solver.half, slab)
    cap = int(np.asarray(arrays["nbr_capacity"])[0])
    c = Contacts(m, float(np.asarray(arrays["skin"])[0]), capacity=cap, half=solver.half, slot_major=solver.slot_major,
                 chunk=solver.chunk, compact=solver.compact)
    if slab is not None:
        c.set_slabs(np.asarray(arrays["x_ref"], np.float32).reshape(-1, 3))
    c.load_lists(arrays["nbr_count"], np.asarray(arrays["nbr_index"]).reshape(-1, cap),
                 np.asarray(arrays["nbr_shear"]).reshape(-1, cap, 3))
    c.x_ref.assign(wp.array(np.asarray(arrays["x_ref"], np.float32), dtype=wp.vec3, device=d))
    c.wall_shear.assign(wp.array(np.asarray(arrays["wall_shear"], np.float32), dtype=wp.vec3, device=d))
    c.rebuild_flag.zero_()
    c.rebuild_count = int(np.asarray(arrays["rebuild_count"])[0])
    if "wall_mask" in arrays and len(np.asarray(arrays["wall_mask"])) == m.particle_count:
        c.wall_mask.assign(wp.array(np.asarray(arrays["wall_mask"], np.int32), dtype=int, device=d))
        ref = np.asarray(arrays["wall_offset_ref"], np.float32)
        if len(ref) == c.wall_offset_ref.shape[0]:
            c.wall_offset_ref.assign(wp.array(ref, dtype=wp.vec3, device=d))
        else:
            c.wall_mask.fill_(-1)
    else:  # masks unknown (e.g. other walls): every wall is a candidate until the next build
        c.wall_mask.fill_(-1)
    # the hash grid is only used inside rebuild(), which builds it afresh
    if solver.probes.count > 0:
        from . import kernels as K
        K.launch_probe_membership(c.x_ref, solver.probes, d)
    return c


def restore_bonds(model: Model, arrays: dict, params) -> Bonds | None:
    """The Bonds of ``model`` from a state file's arrays with ``params`` (laws.bond.BondParams), or None when the
    file holds no bonds."""
    if "bond_pairs" not in arrays:
        return None
    b = Bonds(model, np.asarray(arrays["bond_pairs"]).reshape(-1, 2), params)
    b.load_numpy(arrays)
    return b


def subset(arrays: dict, keep: np.ndarray) -> dict:
    """The checkpoint arrays of the particles where ``keep`` is True.

    Neighbour slots and bonds that point at removed particles are dropped and
    the rest renumbered, so the tangential history and bond state of the kept
    pairs survive (used when a sensor is inserted into a settled bed)."""
    keep = np.asarray(keep, bool)
    n = len(keep)
    new_id = np.full(n, -1, dtype=np.int64)
    new_id[keep] = np.arange(int(keep.sum()))
    out = dict(arrays)
    for k, a in arrays.items():
        a = np.asarray(a)
        if k in ("nbr_count", "nbr_index", "nbr_shear", "bond_pairs") or k.startswith("bond_"):
            continue
        if a.ndim >= 1 and a.shape[0] == n and k not in ("time", "step_count", "wall_offset", "wall_velocity"):
            out[k] = a[keep]
    if "nbr_count" in arrays:
        cap = int(np.asarray(arrays["nbr_capacity"])[0])
        cnt = np.asarray(arrays["nbr_count"])
        idx = np.asarray(arrays["nbr_index"]).reshape(n, cap)
        sh = np.asarray(arrays["nbr_shear"]).reshape(n, cap, 3)
        slot = np.arange(cap)[None, :]
        mapped = np.where(slot < cnt[:, None], new_id[idx], -1)
        valid = mapped >= 0
        order = np.argsort(~valid, axis=1, kind="stable")
        mapped = np.take_along_axis(mapped, order, 1)[keep]
        sh = np.take_along_axis(sh, order[:, :, None], 1)[keep]
        c2 = valid.sum(1)[keep]
        mapped = np.where(np.arange(cap)[None, :] < c2[:, None], mapped, 0)
        out["nbr_count"] = c2.astype(np.int32)
        out["nbr_index"] = mapped.reshape(-1).astype(np.int32)
        out["nbr_shear"] = sh.reshape(-1, 3)
    if "wall_shear" in arrays:
        w = np.asarray(arrays["wall_shear"]).reshape(n, -1, 3)
        out["wall_shear"] = w[keep].reshape(-1, 3)
    if "bond_pairs" in arrays:
        bp = np.asarray(arrays["bond_pairs"]).reshape(-1, 2)
        ok = (new_id[bp[:, 0]] >= 0) & (new_id[bp[:, 1]] >= 0) if len(bp) else np.zeros(0, bool)
        out["bond_pairs"] = new_id[bp[ok]] if len(bp) else bp
        for k in ("bond_fn", "bond_ft", "bond_mn", "bond_mt", "bond_active"):
            out[k] = np.asarray(arrays[k])[ok]
    return out


def _slab_oriented(arrays: dict, slab: np.ndarray) -> bool:
    """Every entry of the stored list lies in the row of its pair's lower-slab particle (the same slab:
    the lower index), as the slab layout needs."""
    n = len(np.asarray(arrays["nbr_count"]))
    cap = int(np.asarray(arrays["nbr_capacity"])[0])
    cnt = np.asarray(arrays["nbr_count"])
    idx = np.asarray(arrays["nbr_index"]).reshape(n, cap)
    ii = np.repeat(np.arange(n), cnt)
    jj = idx[np.arange(cap)[None, :] < cnt[:, None]]
    return bool(np.all((slab[jj] > slab[ii]) | ((slab[jj] == slab[ii]) & (jj > ii))))


def convert_layout(arrays: dict, half: int, slab: np.ndarray | None = None) -> dict:
    """Neighbour lists between the layouts -- full (0: both directions), half (1: j > i) and slab (2: in the
    row of the lower slab, ``slab`` [N] the slabs of x_ref, contacts.slabs) -- keeping every pair's
    tangential history (xi_ji = -xi_ij)."""
    n = len(np.asarray(arrays["nbr_count"]))
    cap = int(np.asarray(arrays["nbr_capacity"])[0])
    cnt = np.asarray(arrays["nbr_count"])
    idx = np.asarray(arrays["nbr_index"]).reshape(n, cap)
    sh = np.asarray(arrays["nbr_shear"]).reshape(n, cap, 3)
    ii = np.repeat(np.arange(n), cnt)
    mask = np.arange(cap)[None, :] < cnt[:, None]
    jj, xs = idx[mask], sh[mask]
    if int(np.asarray(arrays.get("nbr_half", [0]))[0]) != 0:  # each pair once: both directions first
        ii, jj, xs = np.concatenate([ii, jj]), np.concatenate([jj, ii]), np.concatenate([xs, -xs])
    if half == 1:
        keep = jj > ii
        ii, jj, xs = ii[keep], jj[keep], xs[keep]
    elif half == 2:
        if slab is None:
            raise ValueError("convert_layout to the slab layout (half = 2) needs the particles' slabs")
        slab = np.asarray(slab)
        keep = (slab[jj] > slab[ii]) | ((slab[jj] == slab[ii]) & (jj > ii))
        ii, jj, xs = ii[keep], jj[keep], xs[keep]
    order = np.lexsort((jj, ii))
    ii, jj, xs = ii[order], jj[order], xs[order]
    new_cnt = np.bincount(ii, minlength=n)
    new_cap = max(int(new_cnt.max()) if n else 1, 1)
    start = np.concatenate([[0], np.cumsum(new_cnt)[:-1]])
    slot = np.arange(len(ii)) - start[ii]
    idx2 = np.zeros((n, new_cap), np.int32)
    sh2 = np.zeros((n, new_cap, 3), np.float32)
    idx2[ii, slot] = jj
    sh2[ii, slot] = xs
    out = dict(arrays)
    out.update(nbr_count=new_cnt.astype(np.int32), nbr_index=idx2.reshape(-1), nbr_shear=sh2.reshape(-1, 3),
               nbr_capacity=np.array([new_cap]), nbr_half=np.array([half]))
    return out
