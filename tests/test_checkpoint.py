"""The checkpoint contract (dem_warp.checkpoint): round trip, subset renumbering, layout conversion."""
import numpy as np
import pytest

import dem_warp as dw
from dem_warp import checkpoint
from dem_warp.record import RunRecord

from helpers import builder

SOFT = (2600.0, 1.0e7, 0.3)
R = 0.004


def _bed(n_side=4, half=None):
    """A touching cube of n_side^3 spheres, bonded, stepped 50 times so contacts carry history."""
    b = builder({"s": SOFT}, {("s", "s"): (0.4, 0.4, 0.1)}, gravity=(0, 0, -9.81))
    g = np.stack(np.meshgrid(*[np.arange(n_side)] * 3, indexing="ij"), -1).reshape(-1, 3)
    rng = np.random.default_rng(3)
    b.add_particles(g * 2 * R * 0.999 + R, R, "s", velocity=rng.normal(0, 0.05, g.shape))
    model = b.finalize("cpu")
    solver = dw.Solver(model, dt=2e-5)
    if half is not None:
        solver.half = half
    state = model.state()
    c = solver.contacts(state)
    bonds = dw.Bonds.form(model, state, c, dw.bond_params(5e8, 5e8, 1e9, 1e9, 0.8 * R), contact_radius=1.05 * R)
    solver.advance(state, c, bonds, 50)
    return model, solver, state, c, bonds


def test_run_checkpoint_round_trip_is_bitwise(tmp_path):
    """Everything written comes back bit for bit: state, neighbour lists with their history, bonds, the
    record and the scene attributes (RunCheckpoint)."""
    model, solver, state, c, bonds = _bed()
    rec = RunRecord.empty(samples=3, channels=2, snapshots=1, particles=model.particle_count)
    rec.pressure[:] = np.arange(6.0).reshape(3, 2)
    rec.samples = 2
    rec.snap_x[0] = state.x.numpy()
    path = tmp_path / "run.ckpt.nc"
    checkpoint.RunCheckpoint.save(path, state, c, bonds, radius=model.radius_np, material=model.material_np,
                                  record=rec, scene_json='{"a": 1}', removed_particles=3, prepared_file="p.nc")
    ck = checkpoint.RunCheckpoint.load(path)
    want = checkpoint.collect(state, c, bonds)
    for k, v in want.items():
        np.testing.assert_array_equal(ck.arrays[k], v, err_msg=k)
    for k, v in rec.to_arrays().items():
        np.testing.assert_array_equal(ck.record.to_arrays()[k], v, err_msg=k)
    assert ck.record.samples == 2 and isinstance(ck.record, RunRecord)
    assert (ck.scene_json, ck.removed_particles, ck.prepared_file) == ('{"a": 1}', 3, "p.nc")
    assert not any(k.startswith(checkpoint.RECORD_PREFIX) for k in ck.arrays)


def test_a_run_record_is_one_typed_contract_whose_checkpoint_names_stay(tmp_path):
    """RunRecord.to_arrays gives the names checkpoints have always used (``sample`` a one-element array, the
    buffers by their field names), from_arrays takes them back; a checkpoint from before 2026-12-18 without
    ``sensor_force`` loads with that buffer None; an unknown or missing buffer is refused naming the file."""
    from dem_warp.errors import OutputError
    rec = RunRecord.empty(samples=4, channels=3, snapshots=2, particles=5)
    a = rec.to_arrays()
    assert set(a) == {"pressure", "stress", "board_force", "bond_count", "offset", "sample", "sensor_ref",
                      "sensor_disp", "sensor_force", "snap_x", "snap_v", "snap_f", "snap_load", "snap_done"}
    assert a["sample"].tolist() == [0] and a["pressure"].shape == (4, 3) and a["stress"].shape == (4, 3, 6)
    assert a["snap_x"].shape == (2, 5, 3) and a["snap_x"].dtype == np.float32 and a["bond_count"].tolist() == [-1] * 4
    old = {k: v for k, v in a.items() if k != "sensor_force"}
    back = RunRecord.from_arrays(old, "old.ckpt.nc")
    assert back.sensor_force is None and "sensor_force" not in back.to_arrays()
    with pytest.raises(OutputError, match=r"x\.ckpt\.nc: unknown record buffer 'surprise'"):
        RunRecord.from_arrays(dict(a, surprise=np.zeros(1)), "x.ckpt.nc")
    with pytest.raises(OutputError, match=r"x\.ckpt\.nc: no record buffer 'pressure'"):
        RunRecord.from_arrays({k: v for k, v in a.items() if k != "pressure"}, "x.ckpt.nc")


def test_state_files_hold_exactly_the_schema_and_docs_list_it(tmp_path):
    """A state file written with contacts and bonds holds every array of STATE_FIELDS' bed, state, contacts and
    bonds groups (and nothing outside the schema); a settled stage (the bed alone) loads; docs/output.md's table lists exactly STATE_FIELDS with their units;
    load refuses, naming the file and the array, a file with an unknown array or without a required one, and
    loads one without an optional one (wall_offset: written since free walls exist)."""
    import re

    import xarray as xr

    from dem_warp.errors import OutputError
    from scenes import ROOT
    model, solver, state, c, bonds = _bed()
    path = tmp_path / "s.nc"
    checkpoint.save(path, state, c, bonds, extra={"radius": model.radius_np})
    arrays, _ = checkpoint.load(path)
    fields = checkpoint.STATE_FIELDS
    want = {k for k, f in fields.items() if f.group in ("bed", "state", "contacts", "bonds")} - {"material"}
    assert set(arrays) == want, set(arrays) ^ want
    text = (ROOT / "docs" / "output.md").read_text()
    table = text[text.index("| array | group | shape | units | meaning |"):].split("\n\n")[0].splitlines()[2:]
    doc = {re.findall(r"`([a-z_]+)`", r)[0]: r.split("|")[4].strip() for r in table}
    assert set(doc) == set(fields), set(doc) ^ set(fields)
    assert all(doc[k] == (f.units or "") for k, f in fields.items()), doc
    with xr.open_dataset(path) as ds:
        full = ds.load()
    full.assign(surprise=(("surprise_d0",), np.zeros(2))).to_netcdf(tmp_path / "unknown.nc")
    with pytest.raises(OutputError, match=r"unknown\.nc is a dem_warp state with an array 'surprise'"):
        checkpoint.load(tmp_path / "unknown.nc")
    full.drop_vars("bond_fn").to_netcdf(tmp_path / "missing.nc")
    with pytest.raises(OutputError, match=r"missing\.nc is a dem_warp state with no 'bond_fn'"):
        checkpoint.load(tmp_path / "missing.nc")
    full.drop_vars(["wall_offset", "wall_velocity"]).to_netcdf(tmp_path / "older.nc")
    assert "wall_offset" not in checkpoint.load(tmp_path / "older.nc")[0]
    full.drop_vars("f_ext").to_netcdf(tmp_path / "no_f_ext.nc")  # a full state (it has a step count) needs it
    with pytest.raises(OutputError, match="no 'f_ext'"):
        checkpoint.load(tmp_path / "no_f_ext.nc")
    bed = full[["x", "v", "radius"]]  # a settled stage: the bed alone
    bed.to_netcdf(tmp_path / "bed.nc")
    assert set(checkpoint.load(tmp_path / "bed.nc")[0]) == {"x", "v", "radius"}


def test_subset_renumbers_neighbours_and_bonds():
    """Removing particles keeps every pair between kept particles -- its neighbour slot with the same
    tangential history, its bond with the same state -- under the new numbering, and drops the rest."""
    model, solver, state, c, bonds = _bed()
    a = checkpoint.collect(state, c, bonds)
    n = model.particle_count
    keep = np.ones(n, bool)
    keep[[0, 5, 21]] = False
    new_id = np.cumsum(keep) - 1
    s = checkpoint.subset(a, keep)
    np.testing.assert_array_equal(s["x"], a["x"][keep])
    cap = int(a["nbr_capacity"][0])

    def pairs(arr, m):
        idx = np.asarray(arr["nbr_index"]).reshape(m, cap)
        sh = np.asarray(arr["nbr_shear"]).reshape(m, cap, 3)
        return {(i, int(idx[i, k])): tuple(sh[i, k]) for i in range(m) for k in range(int(arr["nbr_count"][i]))}

    old, new = pairs(a, n), pairs(s, int(keep.sum()))
    assert any(np.any(np.asarray(v) != 0) for v in old.values())  # the history is there to keep
    expect = {(int(new_id[i]), int(new_id[j])): v for (i, j), v in old.items() if keep[i] and keep[j]}
    assert new == expect and len(expect) < len(old)
    bp_old = a["bond_pairs"].reshape(-1, 2)
    ok = keep[bp_old[:, 0]] & keep[bp_old[:, 1]]
    assert ok.sum() < len(ok) and ok.sum() > 0
    np.testing.assert_array_equal(s["bond_pairs"], new_id[bp_old[ok]])
    np.testing.assert_array_equal(s["bond_fn"], a["bond_fn"][ok])


def test_layout_conversion_keeps_every_pair_and_its_history():
    """half -> full holds each pair twice with xi_ji = -xi_ij; full -> half gives the half list back."""
    model, solver, state, c, bonds = _bed(half=1)
    a = checkpoint.collect(state, c, bonds)
    full = checkpoint.convert_layout(a, 0)
    back = checkpoint.convert_layout(full, 1)
    n = model.particle_count

    def pairs(arr):
        cap = int(arr["nbr_capacity"][0])
        idx = np.asarray(arr["nbr_index"]).reshape(n, cap)
        sh = np.asarray(arr["nbr_shear"]).reshape(n, cap, 3)
        return {(i, int(idx[i, k])): sh[i, k] for i in range(n) for k in range(int(arr["nbr_count"][i]))}

    h, f, hb = pairs(a), pairs(full), pairs(back)
    assert len(f) == 2 * len(h) and set(hb) == set(h) and any(np.any(v != 0) for v in h.values())
    for (i, j), xi in h.items():
        np.testing.assert_array_equal(f[(i, j)], xi)
        np.testing.assert_array_equal(f[(j, i)], -xi)
        np.testing.assert_array_equal(hb[(i, j)], xi)
