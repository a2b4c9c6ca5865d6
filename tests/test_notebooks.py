"""Every notebook runs top to bottom on outputs of a small scene."""
import os
from pathlib import Path

import nbformat
import pandas as pd
import pytest
import xarray as xr
from nbclient import NotebookClient

from dem_warp.analysis import open_runs, peak_pressure
from dem_warp.factory import prepare
from dem_warp.runner import Run

from scenes import ROOT, tiny

NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))


@pytest.fixture(scope="module")
def tiny_runs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("nb")
    cfg = tiny(tmp, ["time.duration=0.25"])
    prepare(cfg, "cpu", progress=False, log=lambda m: None)
    files = []
    for f in (30.0, 40.0):
        c = cfg.with_overrides([f"board.frequency={f}"])
        files.append(Run(c, "cpu", progress=False, log=lambda m: None).execute())
    # a bench file for the accuracy notebook: the simulated peaks scaled by 1.05
    # (synthetic, only to exercise the comparison code)
    runs = open_runs(files)
    pk = peak_pressure(runs.pressure, runs.frequency, cycles=5).compute()
    df = pk.assign_coords(frequency=runs.frequency).to_dataframe(name="p").dropna().reset_index()
    bench = pd.DataFrame({"frequency_Hz": df.frequency, "distance_m": df.distance, "peak_kPa": df.p / 1e3 * 1.05})
    bench.to_csv(tmp / "bench.csv", index=False)
    # a calibration log for the calibration notebook: two trials through the CLI against these bench values
    from dem_warp.cli import main
    from scenes import QUICKSTART, TINY
    t = bench[bench.distance_m.round(6).isin([0.02, 0.07]) & (bench.peak_kPa > 0)]
    t.rename(columns={"peak_kPa": "measured_kPa"}).to_csv(tmp / "targets.csv", index=False)
    ov = TINY + [f"output.dir='{tmp}/cal_runs'", f"output.prepared_dir='{tmp}/prepared'", "time.duration=0.25"]
    (tmp / "cal.toml").write_text(f'scene = "{QUICKSTART}"\ntargets = "targets.csv"\nbudget = 2\nout = "cal"\n'
                                  f'overrides = {ov!r}\n[parameters."materials.soil.shear_modulus"]\n'
                                  'low = "8 MPa"\nhigh = "12 MPa"\n')
    assert main(["calibrate", str(tmp / "cal.toml"), "--device", "cpu"]) == 0
    assert len((tmp / "cal" / "trials.csv").read_text().splitlines()) == 3  # header + 2 trials
    return tmp


@pytest.mark.parametrize("nb_path", NOTEBOOKS, ids=[p.name for p in NOTEBOOKS])
def test_notebook_runs(nb_path, tiny_runs, monkeypatch):
    monkeypatch.setenv("DEM_WARP_RUNS", str(Path(tiny_runs) / "runs"))
    monkeypatch.setenv("DEM_WARP_BENCH", str(Path(tiny_runs) / "bench.csv"))
    monkeypatch.setenv("DEM_WARP_SPECTRUM_DISTANCE", "0.07")
    monkeypatch.setenv("DEM_WARP_CALIBRATION", str(Path(tiny_runs) / "cal"))
    monkeypatch.setenv("MPLBACKEND", "Agg")
    nb = nbformat.read(nb_path, as_version=4)
    NotebookClient(nb, timeout=300, kernel_name="python3", resources={"metadata": {"path": str(ROOT)}}).execute()
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []) if o.output_type == "error"]
    assert not errors
    if nb_path.name.startswith("05"):
        text = "".join(str(o.get("data", {}).get("text/plain", "")) for c in nb.cells for o in c.get("outputs", []))
        assert "within_10pct" in text
    if nb_path.name.startswith("06"):
        text = "".join(str(o.get("text", "")) + str(o.get("data", {}).get("text/plain", ""))
                       for c in nb.cells for o in c.get("outputs", []))
        assert "2 trials, 2 successful; parameters: materials.soil.shear_modulus" in text
        assert "within_10pct" in text and "materials.soil.shear_modulus = " in text
