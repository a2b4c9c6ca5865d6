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
