"""The run file's contract (dem_warp.output): one definition, documented, enforced."""
import re

import numpy as np
import pytest

from dem_warp.analysis.synthetic import synthetic_run
from dem_warp.output import VARIABLES, ContractError, validate
from scenes import ROOT


def documented():
    """{name: (dims, units)} from the table in docs/output.md."""
    rows = {}
    text = (ROOT / "docs" / "output.md").read_text()
    table = text[text.index("| name | dims | units | meaning |"):].split("\n\n")[0].splitlines()[2:]
    for row in table:
        cells = [c.strip() for c in row.strip().strip("|").split("|")]
        names = re.findall(r"`([a-z_]+)`", cells[0])
        dims = tuple(d.strip() for d in cells[1].strip("()").split(",") if d.strip())
        units = [u.strip() for u in cells[2].split(",")] if cells[2] else [None]
        for k, n in enumerate(names):
            rows[n] = (dims, units[min(k, len(units) - 1)])
    return rows


def test_docs_table_names_exactly_the_contract_with_its_dims_and_units():
    doc = documented()
    assert set(doc) == set(VARIABLES), (set(doc) ^ set(VARIABLES))
    for name, v in VARIABLES.items():
        assert doc[name][0] == v.dims, name
        assert doc[name][1] == v.units, name


def test_synthetic_runs_follow_the_contract():
    validate(synthetic_run(), require_attrs=False)
    validate(synthetic_run(particles=10), require_attrs=False)


@pytest.mark.parametrize("damage, match", [
    (lambda ds: ds.drop_vars("bond_count"), "lacks 'bond_count'"),
    (lambda ds: ds.assign(extra=("time", np.zeros(ds.sizes["time"]))), "outside the contract"),
    (lambda ds: ds.assign(pressure=ds.pressure.assign_attrs(units="kPa")), "units 'kPa'"),
    (lambda ds: ds.assign(board_force=(("distance",), np.zeros(ds.sizes["distance"]), {"units": "N"})), "dims"),
])
def test_validate_names_what_breaks_the_contract(damage, match):
    with pytest.raises(ContractError, match=match):
        validate(damage(synthetic_run()), require_attrs=False)


def test_validate_requires_the_run_attributes():
    with pytest.raises(ContractError, match="attributes"):
        validate(synthetic_run())


def test_vtk_export_writes_each_taken_snapshot_and_refuses_bad_files_by_name(tmp_path):
    """`dem-warp vtk RUN --out DIR`: one legacy-VTK file per snapshot taken (a snapshot not reached, NaN, is
    skipped), its points the snapshot's positions and its fields the radius, velocity, net and contact force
    (read back from the ASCII file); a missing file or a run without snapshots is one error naming the file."""
    import numpy as np

    from dem_warp.analysis.synthetic import synthetic_run
    from dem_warp.cli import main
    from dem_warp.errors import ConfigError
    from dem_warp.vtk import export_snapshots
    ds = synthetic_run(particles=5, snapshots=3)
    ds["particle_position"][2] = np.nan  # the third snapshot not taken
    run = tmp_path / "run.nc"
    ds.to_netcdf(run)
    paths = export_snapshots(run, tmp_path / "vtk")
    assert [p.name for p in paths] == ["run_snap00.vtk", "run_snap01.vtk"]
    lines = paths[1].read_text().splitlines()
    k = lines.index("POINTS 5 double")
    pts = np.array([[float(v) for v in ln.split()] for ln in lines[k + 1:k + 6]])
    np.testing.assert_allclose(pts, ds.particle_position.values[1], rtol=1e-6)  # %.9g of float32 values
    for name in ("SCALARS radius double 1", "VECTORS velocity double", "VECTORS net_force double",
                 "SCALARS contact_force double 1"):
        assert name in lines
    bare = tmp_path / "bare.nc"
    synthetic_run().to_netcdf(bare)
    with pytest.raises(ConfigError, match="bare.nc.*no.*snapshot|snapshots.*none"):
        export_snapshots(bare, tmp_path / "x")
    with pytest.raises(ConfigError, match="missing.nc"):
        export_snapshots(tmp_path / "missing.nc", tmp_path / "x")
    assert main(["vtk", str(tmp_path / "missing.nc"), "--out", str(tmp_path / "x")]) == 2
