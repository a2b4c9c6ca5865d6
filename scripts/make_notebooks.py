"""Write notebooks/*.ipynb (one per result of the study) from the cell sources below.

    python scripts/make_notebooks.py
"""
from pathlib import Path

import nbformat as nbf

SETUP = '''import os
from pathlib import Path
import numpy as np
import pandas as pd
import xarray as xr
import matplotlib.pyplot as plt
from dem_warp import analysis as A
from dem_warp.analysis import figures

ROOT = Path.cwd() if (Path.cwd() / "scenes").exists() else Path.cwd().parent
RUNS = Path(os.environ.get("DEM_WARP_RUNS", ROOT / "runs" / "quickstart"))
CYCLES = int(os.environ.get("DEM_WARP_CYCLES", 5))      # stable cycles per peak (the study: 5)
CUTOFF = float(os.environ.get("DEM_WARP_CUTOFF", 5e3))  # cut-off pressure [Pa] (the study: 5 kPa)
files = sorted(f for f in RUNS.glob("*.nc") if not f.name.endswith(".ckpt.nc"))
if not files:  # nothing there yet: run the small scene once (about a minute on a laptop CPU)
    from dem_warp.runner import run_scene
    os.chdir(ROOT)
    files = [run_scene(ROOT / "scenes" / "quickstart.toml", progress=False)]
runs = A.open_runs(files)   # lazy (dask); particle snapshots are not loaded
print(f"{len(files)} runs from {RUNS}")
runs'''

NOTEBOOKS = {
    "01_peak_pressure.ipynb": [
        ("md", "# Peak pressure\n\nPeak pressure F at each vibration distance: the mean of the maxima of five excitation "
               "cycles in the stable part of the record (`dem_warp.analysis.peak_pressure`; docs/analysis.md)."),
        ("code", SETUP),
        ("code", '''peak = A.peak_pressure(runs.pressure, runs.frequency, cycles=CYCLES).compute()
table = (peak / 1e3).assign_coords(frequency=runs.frequency, amplitude=runs.amplitude, soil_depth=runs.soil_depth)
table.to_dataframe(name="peak [kPa]").dropna().reset_index()'''),
        ("code", '''fig, ax = plt.subplots(figsize=(6, 4))
for r in peak.run.values:
    p = peak.sel(run=r).dropna("distance")
    ax.plot(p.distance * 1000, p / 1e3, "o-", ms=4, label=str(r))
ax.set_xlabel("vibration distance [mm]"); ax.set_ylabel("peak pressure [kPa]"); ax.legend(fontsize=6); ax.grid(alpha=.3)'''),
        ("code", '''with xr.open_dataset(files[0]) as ds0:
    figures.plot_pressure(ds0)'''),
    ],
    "02_frequency_response.ipynb": [
        ("md", "# Frequency-domain response\n\nOne-sided amplitude spectrum of the pressure near L_V = 250 mm, peaks picked "
               "with a minimum prominence of 0.08 kPa (the study's MATLAB `findpeaks` setting), dominant frequency and amplitude."),
        ("code", SETUP),
        ("code", '''TARGET = float(os.environ.get("DEM_WARP_SPECTRUM_DISTANCE", 0.25))
rows = []
fig, ax = plt.subplots(figsize=(6, 4))
for r in runs.run.values:
    p = runs.pressure.sel(run=r).load()
    have = p.distance.values[np.isfinite(p.isel(time=0).values)]
    d = have[np.argmin(np.abs(have - TARGET))]
    sp = A.amplitude_spectrum(p.sel(distance=d))
    pk = A.spectral_peaks(sp, prominence=80.0)
    fr, am = A.dominant_frequency(sp)
    f_exc = float(runs.frequency.sel(run=r))
    rows.append(dict(run=r, distance_mm=d * 1000, excitation_Hz=f_exc, dominant_Hz=fr, dominant_kPa=am / 1e3, ratio=fr / f_exc))
    figures.plot_spectrum(sp, pk, ax=ax)
pd.DataFrame(rows)'''),
    ],
    "03_transmission_distance.ipynb": [
        ("md", "# Attenuation and effective transmission distance\n\nPeak pressure versus distance fitted with a sum of "
               "exponentials; the effective transmission distance is where the fit falls to the cut-off (5 kPa)."),
        ("code", SETUP),
        ("code", '''peak = A.peak_pressure(runs.pressure, runs.frequency, cycles=CYCLES).compute()
rows = []
fig, ax = plt.subplots(figsize=(6, 4))
for r in peak.run.values:
    p = peak.sel(run=r).dropna("distance")
    terms = 2 if p.sizes["distance"] >= 5 else 1
    fit = A.fit_attenuation(p.distance, p, terms=terms)
    td = fit.transmission(CUTOFF)
    rows.append(dict(run=r, terms=terms, r2=fit.r2, transmission_mm=td.value * 1000, reached=td.reached, note=td.reason))
    figures.plot_attenuation(p.distance, p, fit, CUTOFF, ax=ax, label=str(r))
ax.legend(fontsize=6)
pd.DataFrame(rows)'''),
        ("md", "Gradient of the peak pressure with the excitation frequency (between neighbouring levels), where the runs hold several frequencies:"),
        ("code", '''by_f = peak.assign_coords(frequency=runs.frequency).swap_dims(run="frequency")
if by_f.sizes["frequency"] > 1 and len(np.unique(by_f.frequency)) == by_f.sizes["frequency"]:
    g = A.pressure_gradient(by_f.drop_vars("run"), "frequency")
    display((g / 1e3).to_dataframe(name="kPa/Hz").dropna())
else:
    print("one frequency level only: no gradient")'''),
    ],
    "04_transfer_path.ipynb": [
        ("md", "# Pressure transfer path and diffusion angles\n\nParticle snapshots at stages of one cycle; the diffusion "
               "angle is the angle between the lines that divide strongly from weakly loaded particles ahead of the board."),
        ("code", SETUP),
        ("code", '''with_snaps = [f for f in files if "particle_position" in xr.open_dataset(f).variables]
if not with_snaps:
    print("no run with particle snapshots (set output.snapshot_cycle in the scene)")
else:
    f = with_snaps[0]
    n = xr.open_dataset(f).sizes["snapshot"]
    snaps = [A.open_snapshot(f, i) for i in range(n)]
    k = int(np.argmax([float(s.snapshot_board_displacement) for s in snaps]))  # peak loading
    for plane in ("vertical", "horizontal"):
        ang, lines = A.diffusion_angle(snaps[k], plane, return_lines=True)
        ax = figures.plot_section(snaps[k], plane, lines)
        ax.set_title(f"{plane} section at phase {float(snaps[k].snapshot_phase):.3f}: diffusion angle {ang:.1f} deg")'''),
    ],
    "05_model_accuracy.ipynb": [
        ("md", "# Model accuracy against bench data\n\nSimulated peak pressure against bench peak pressure (9, 11, 13 Hz; "
               "L_V = 100, 250, 400 mm in the study); the study accepts about 10 % relative error. The bench file is "
               "yours: a CSV with columns `frequency_Hz, distance_m, peak_kPa` (path in `DEM_WARP_BENCH`)."),
        ("code", SETUP),
        ("code", '''bench_path = os.environ.get("DEM_WARP_BENCH", str(ROOT / "notebooks" / "bench.csv"))
peak = A.peak_pressure(runs.pressure, runs.frequency, cycles=CYCLES).compute()
sim = peak.assign_coords(frequency=runs.frequency).to_dataframe(name="sim_Pa").dropna().reset_index()
if not Path(bench_path).exists():
    print(f"no bench file at {bench_path}: nothing to compare (see the cell above for its columns)")
else:
    bench = pd.read_csv(bench_path)
    sim["frequency_Hz"] = sim.frequency.round(6); sim["distance_m"] = sim.distance.round(6)
    bench["frequency_Hz"] = bench.frequency_Hz.round(6); bench["distance_m"] = bench.distance_m.round(6)
    cmp = bench.merge(sim, on=["frequency_Hz", "distance_m"])
    cmp["sim_kPa"] = cmp.sim_Pa / 1e3
    cmp["relative_error"] = (cmp.sim_kPa - cmp.peak_kPa) / cmp.peak_kPa
    cmp["within_10pct"] = cmp.relative_error.abs() <= 0.10
    display(cmp[["frequency_Hz", "distance_m", "peak_kPa", "sim_kPa", "relative_error", "within_10pct"]])'''),
    ],
    "06_calibration.ipynb": [
        ("md", "# Calibration\n\nThe log of a `dem-warp calibrate` run (docs/calibration.md): every trial's parameter "
               "values, objective J (weighted rms relative error of the simulated peak pressures) and per-target "
               "simulated values; the best trial against the bench table, with the parity line and the study's "
               "±10 % band. Point `DEM_WARP_CALIBRATION` at the calibration's `out` folder."),
        ("code", '''import os
from pathlib import Path
import numpy as np
import pandas as pd
import matplotlib.pyplot as plt
from dem_warp.calibrate import plot_parity

ROOT = Path.cwd() if (Path.cwd() / "scenes").exists() else Path.cwd().parent
OUT = Path(os.environ.get("DEM_WARP_CALIBRATION", ROOT / "calibration"))
log_path = OUT / "trials.csv"
if not log_path.exists():
    raise SystemExit(f"no calibration log at {log_path}: run `dem-warp calibrate CALIBRATION.toml` first "
                     "(docs/calibration.md), or set DEM_WARP_CALIBRATION")
trials = pd.read_csv(log_path)
params = [c for c in trials.columns if c.startswith("param:")]
print(f"{len(trials)} trials, {int((trials.status == 'ok').sum())} successful; parameters: "
      + ", ".join(c[6:] for c in params))
trials'''),
        ("code", '''fig, axes = plt.subplots(1, 1 + len(params), figsize=(4.2 * (1 + len(params)), 3.6))
axes = np.atleast_1d(axes)
ok = trials[trials.status == "ok"]
axes[0].plot(ok.trial, ok.objective, "o", ms=4, label="trial")
axes[0].plot(ok.trial, ok.objective.cummin(), "k-", lw=1, label="best so far")
axes[0].set_xlabel("trial"); axes[0].set_ylabel("J (rms relative error)"); axes[0].set_yscale("log")
axes[0].legend(fontsize=7); axes[0].set_title("objective of each trial", fontsize=9)
for ax, c in zip(axes[1:], params):
    ax.plot(ok[c], ok.objective, "o", ms=4)
    ax.set_xlabel(c[6:] + " [SI]"); ax.set_ylabel("J"); ax.set_yscale("log"); ax.set_xscale("log")
    ax.set_title(f"J against {c[6:].split('.')[-1]}", fontsize=9)
fig.tight_layout()'''),
        ("code", '''cmp = pd.read_csv(OUT / "comparison.csv")
cmp["within_10pct"] = cmp.relative_error.abs() <= 0.10
plot_parity(cmp, OUT / "parity_notebook.png", title="best trial against the bench table")
display(cmp[["target", "measured_Pa", "simulated_Pa", "relative_error", "within_10pct"]])
print((OUT / "best.toml").read_text())'''),
    ],
}


def main():
    out = Path(__file__).resolve().parents[1] / "notebooks"
    out.mkdir(exist_ok=True)
    for name, cells in NOTEBOOKS.items():
        nb = nbf.v4.new_notebook()
        nb.cells = [nbf.v4.new_markdown_cell(src) if kind == "md" else nbf.v4.new_code_cell(src) for kind, src in cells]
        nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
        nbf.write(nb, out / name)
        print(out / name)


if __name__ == "__main__":
    main()
