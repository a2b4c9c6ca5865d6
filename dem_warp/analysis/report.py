"""``dem-warp analyze``: tables (CSV) and figures (PNG) from many run files."""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import xarray as xr

from . import figures
from .core import (amplitude_spectrum, dominant_frequency, fit_against_points, fit_attenuation, measured_crossing,
                   open_runs, open_snapshot, peak_pressure, spectral_peaks)
from .diffusion import diffusion_angle


def _gradients(tab):
    """Peak-pressure gradients between neighbouring levels of each factor, the other two at their level 0
    (the most common value among the runs): columns factor, level_low, level_high, distance_m,
    gradient, units (core.pressure_gradient)."""
    from .core import pressure_gradient
    units = {"amplitude": "m", "frequency": "Hz", "soil_depth": "m"}
    rows = []
    for f in units:
        others = [o for o in units if o != f]
        sel = tab
        for o in others:
            sel = sel[np.isclose(sel[o], sel[o].mode().iloc[0])]
        piv = sel.groupby([f, "distance"])["peak_pressure_Pa"].mean().unstack("distance").sort_index()
        if len(piv) < 2:
            continue
        da = xr.DataArray(piv.values, dims=(f, "distance"), coords={f: piv.index.values, "distance": piv.columns.values})
        da[f].attrs["units"] = units[f]
        g = pressure_gradient(da, f)
        lv = piv.index.values
        for k in range(len(lv) - 1):
            for d in piv.columns.values:
                v = float(g.isel({f: k}).sel(distance=d))
                if np.isfinite(v):
                    rows.append(dict(factor=f, level_low=lv[k], level_high=lv[k + 1], distance_m=d, gradient=v,
                                     units=g.attrs["units"]))
    return pd.DataFrame(rows, columns=["factor", "level_low", "level_high", "distance_m", "gradient", "units"])


def _headlines(tab, spectra, cutoff, terms):
    """One row per run of the numbers a reader quotes: the interface pressure (the peak at distance 0), the
    effective transmission distance and R^2 of the run's own attenuation fit (runs with enough distances),
    the dominant frequency and amplitude of its spectrum, and its peak at each distance."""
    spec = {r["run"]: r for r in spectra}
    rows = []
    for run, g in tab.groupby("run", sort=False):
        g = g.sort_values("distance")
        row = dict(run=run, amplitude_m=float(g.amplitude.iloc[0]), frequency_Hz=float(g.frequency.iloc[0]),
                   soil_depth_m=float(g.soil_depth.iloc[0]))
        at0 = g[np.isclose(g.distance, 0.0)]
        row["interface_pressure_Pa"] = float(at0.peak_pressure_Pa.iloc[0]) if len(at0) else np.nan
        row["transmission_distance_m"] = row["r2"] = np.nan
        row["fit_note"] = ""
        if len(g) >= 2 * terms + 1:
            try:
                fit = fit_attenuation(g.distance.values, g.peak_pressure_Pa.values, terms=terms)
                td = fit.transmission(cutoff)
                row["transmission_distance_m"], row["r2"] = td.value, fit.r2
                row["fit_note"] = fit_against_points(td, g.distance.values, g.peak_pressure_Pa.values)
            except (RuntimeError, ValueError):  # a run's own fit that does not converge: left NaN, not fatal
                pass
        row["measured_crossing_m"] = measured_crossing(g.distance.values, g.peak_pressure_Pa.values, cutoff)
        sp = spec.get(run, {})
        row["dominant_Hz"] = sp.get("dominant_Hz", np.nan)
        row["dominant_amplitude_Pa"] = sp.get("dominant_amplitude_Pa", np.nan)
        for d, p in zip(g.distance.values, g.peak_pressure_Pa.values):
            if not np.isclose(d, 0.0):  # distance 0 is the interface pressure, above
                row[f"peak_Pa_at_{d * 1000:.0f}mm"] = float(p)
        rows.append(row)
    return pd.DataFrame(rows)


def _scatter(head):
    """For every condition (amplitude, frequency, soil depth) that several runs share -- a sensitivity set:
    other bed seeds, time steps, probe radii -- the spread of each headline number over those runs: one row
    per condition and quantity with the runs, mean, min, max, standard deviation, (max - min) / |mean| and
    each run's value."""
    cols = ["amplitude_m", "frequency_Hz", "soil_depth_m", "quantity", "runs", "mean", "min", "max", "std",
            "relative_range", "values"]
    rows = []
    skip = {"run", "amplitude_m", "frequency_Hz", "soil_depth_m", "fit_note"}  # fit_note: text
    for (a, f, h), g in head.groupby(["amplitude_m", "frequency_Hz", "soil_depth_m"]):
        if len(g) < 2:
            continue
        for q in [c for c in head.columns if c not in skip]:
            v = g[q].values.astype(float)
            ok = np.isfinite(v)
            if ok.sum() < 2:
                continue
            m = float(v[ok].mean())
            rows.append(dict(amplitude_m=a, frequency_Hz=f, soil_depth_m=h, quantity=q, runs=int(ok.sum()), mean=m,
                             min=float(v[ok].min()), max=float(v[ok].max()), std=float(v[ok].std(ddof=1)),
                             relative_range=float((v[ok].max() - v[ok].min()) / abs(m)) if m else np.nan,
                             values="; ".join(f"{r}={x:.6g}" for r, x, k in zip(g.run, v, ok) if k)))
    return pd.DataFrame(rows, columns=cols)


def analyze_runs(files, out_dir, *, cutoff=5e3, terms=2, cycles=5, spectrum_distance=0.25, partial=False,
                 log=print):
    """Peak table, attenuation fits and transmission distances, dominant
    frequencies, diffusion angles and figures for the given run files.

    An incomplete run file (a run stopped or still going: attribute ``complete`` 0) is skipped with a warning,
    unless ``partial``: then the samples written so far are analyzed as a run of that duration, the log says so,
    and ``summary.json`` lists it under ``incomplete`` with its samples written and due."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files = [Path(f) for f in files]
    kept, incomplete = [], {}
    for f in files:
        try:
            with xr.open_dataset(f) as ds:
                total = round(float(ds.attrs.get("duration", 0)) * float(ds.attrs.get("sample_rate", 0)))
                done = int(ds.attrs.get("complete", 0)), int(ds.attrs.get("samples_written", 0)), total
                duration, freq = float(ds.attrs.get("duration", 0)), float(ds.attrs.get("frequency", 0))
                rate = float(ds.attrs.get("sample_rate", 0))
        except (OSError, ValueError) as e:
            log(f"analyze: warning: skipped {f}: not a readable run file ({e})")
            continue
        if done[0] != 1:
            if not partial or done[1] < 1 or not rate > 0:
                log(f"analyze: warning: skipped {f}: incomplete run ({done[1]} of {done[2]} samples written; "
                    "finish it with `dem-warp run ... --resume`" + (", or analyze what it holds with --partial)"
                                                                     if not partial else ")"))
                continue
            duration = done[1] / rate  # [s] what the file holds so far
            log(f"analyze: warning: {f} is incomplete: analyzing its first {done[1]} of {done[2]} samples "
                f"({duration:g} s of {done[2] / rate:g} s)")
            incomplete[str(f)] = {"samples_written": done[1], "samples_due": done[2]}
        whole = math.floor(duration * freq + 1e-9)
        if whole < cycles + 1:  # the first cycle is the transient (core.peak_pressure)
            log(f"analyze: warning: skipped {f}: its {duration:g} s at {freq:g} Hz hold {whole} whole cycle(s), the "
                f"peak pressure needs {cycles + 1} ({cycles} stable after the first): "
                + ("wait for more of the run" if str(f) in incomplete else
                   f"run it for time.duration >= {(cycles + 1) / freq:.3g} s")
                + (f", or analyze with --cycles {whole - 1}" if whole >= 2 else ""))
            incomplete.pop(str(f), None)
            continue
        kept.append(f)
    if not kept:
        from ..errors import ConfigError
        raise ConfigError("RUNS", f"{len(files)} file(s)", "none is a complete run file long enough to analyze "
                          "(the warnings above say why each was skipped)")
    files = kept
    # which snapshots each run holds, read before the lazy multi-file dataset is opened: reopening a file
    # after it has been read through open_mfdataset crashed libnetcdf/HDF5 on some files (a segfault here)
    snapshots = {}
    for f in files:
        with xr.open_dataset(f) as ds:
            if "particle_position" in ds:
                done = np.isfinite(ds.particle_position.isel(particle=0, axis=0).values)
                snapshots[f] = [i for i in range(ds.sizes["snapshot"]) if done[i]]
    runs = open_runs(files)
    if incomplete and runs.sizes["run"] > 1:  # records of different lengths: each run's peak over its own samples
        peaks = xr.concat([peak_pressure(runs.pressure.sel(run=r).dropna("time", how="all").chunk({"time": -1}),
                                         runs.frequency.sel(run=r), cycles=cycles).compute()
                           for r in runs.run.values], dim="run", coords="minimal", compat="override")
    else:
        peaks = peak_pressure(runs.pressure, runs.frequency, cycles=cycles).compute()
    peaks = peaks.assign_coords(amplitude=runs.amplitude, frequency=runs.frequency, soil_depth=runs.soil_depth)
    tab = peaks.to_dataframe(name="peak_pressure_Pa").reset_index()
    tab = tab.dropna(subset=["peak_pressure_Pa"])
    tab.to_csv(out / "peak_pressure.csv", index=False)
    log(f"analyze: {len(files)} runs, {len(tab)} peak values -> {out / 'peak_pressure.csv'}")
    _gradients(tab).to_csv(out / "pressure_gradient.csv", index=False)
    if "sensor_displacement" in runs:  # physical-sensor runs: how far the sensor moved (0 for a fixed one)
        rows = []
        for r in runs.run.values:
            u = runs.sensor_displacement.sel(run=r).values
            if not np.isfinite(u).any():
                continue
            rows.append(dict(run=r, max_abs_x_m=float(np.nanmax(np.abs(u[:, 0]))),
                             min_x_m=float(np.nanmin(u[:, 0])), max_x_m=float(np.nanmax(u[:, 0])),
                             end_x_m=float(u[-1, 0]), min_z_m=float(np.nanmin(u[:, 2])), end_z_m=float(u[-1, 2])))
        if rows:
            pd.DataFrame(rows).to_csv(out / "sensor_motion.csv", index=False)
            log(f"analyze: the physical sensor's displacement -> {out / 'sensor_motion.csv'}")
    # attenuation per run (probe runs carry all distances); physical-sensor sweeps: group by condition
    fits = []
    groups = tab.groupby(["amplitude", "frequency", "soil_depth"])
    plt = figures._plt()
    fig, ax = plt.subplots(figsize=(9.5, 4.5))
    for (a, f, h), g in groups:
        n_runs = int(g.run.nunique())  # several: a sensitivity set or a sensor sweep, fitted as their mean
        g = g.groupby("distance", as_index=False)["peak_pressure_Pa"].mean()
        row = dict(amplitude_m=a, frequency_Hz=f, soil_depth_m=h, points=len(g), runs=n_runs)
        if len(g) >= 2 * terms + 1:
            fit = fit_attenuation(g.distance.values, g.peak_pressure_Pa.values, terms=terms)
            td = fit.transmission(cutoff)
            note = "; ".join(n for n in (td.reason, fit_against_points(td, g.distance.values, g.peak_pressure_Pa.values))
                             if n)
            row.update(r2=fit.r2, transmission_distance_m=td.value, reached=td.reached, note=note,
                       measured_crossing_m=measured_crossing(g.distance.values, g.peak_pressure_Pa.values, cutoff),
                       **{f"{'ab'[k % 2]}{k // 2 + 1}": v for k, v in enumerate(fit.coefficients)})
            figures.plot_attenuation(g.distance.values, g.peak_pressure_Pa.values, fit, cutoff, ax=ax, transmission=td,
                                     label=f"A={a * 1000:g} mm f={f:g} Hz H={h * 1000:g} mm")
        else:  # the points alone: fewer distances than the fit has unknowns
            row.update(note=f"{len(g)} distances: too few for a {terms}-term fit ({2 * terms + 1} needed)")
            ax.plot(g.distance.values * 1000, g.peak_pressure_Pa.values / 1e3, "o",
                    label=f"A={a * 1000:g} mm f={f:g} Hz H={h * 1000:g} mm (no fit: {len(g)} distances)")
        fits.append(row)
    fits = pd.DataFrame(fits)
    fits.to_csv(out / "attenuation.csv", index=False)
    ax.set_xlabel("vibration distance L [mm]")
    ax.set_ylabel("peak pressure [kPa]")
    ax.set_yscale("log")  # the near field spans decades above the far field and the cut-off
    part = f"\n(incomplete runs, their samples so far: {', '.join(Path(k).stem for k in incomplete)})" if incomplete else ""
    ax.set_title("peak pressure against vibration distance: sum-of-exponentials fits" + part, fontsize=9)
    ax.legend(fontsize=5.5, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
    fig.tight_layout()
    fig.savefig(out / "attenuation.png", dpi=130, bbox_inches="tight")
    plt.close(fig)
    # spectra at the distance nearest to spectrum_distance
    rows = []
    fig, ax = plt.subplots(figsize=(6, 4))
    for r in runs.run.values:
        p = runs.pressure.sel(run=r)
        avail = p.distance.values[np.isfinite(p.isel(time=0).values)]
        if len(avail) == 0:
            continue
        d = avail[np.argmin(np.abs(avail - spectrum_distance))]
        sp = amplitude_spectrum(p.sel(distance=d).load().dropna("time"))  # a shorter (incomplete) run: its samples
        fr, am = dominant_frequency(sp)
        exc = float(runs.frequency.sel(run=r))
        rows.append(dict(run=r, distance_m=d, excitation_Hz=exc, dominant_Hz=fr, dominant_amplitude_Pa=am,
                         ratio=fr / exc if exc else np.nan, peaks=len(spectral_peaks(sp))))
        figures.plot_spectrum(sp, spectral_peaks(sp), ax=ax, label=f"{r} at {d * 1000:.0f} mm")
    pd.DataFrame(rows).to_csv(out / "spectra.csv", index=False)
    head = _headlines(tab, rows, cutoff, terms)
    head.to_csv(out / "headline.csv", index=False)
    scatter = _scatter(head)
    scatter.to_csv(out / "scatter.csv", index=False)
    if len(scatter):
        shared = scatter.groupby(["amplitude_m", "frequency_Hz", "soil_depth_m"]).runs.max()
        log(f"analyze: {len(shared)} condition(s) shared by several runs (up to {int(shared.max())}): attenuation.csv "
            f"fits their mean; the spread of every headline number over them -> {out / 'scatter.csv'}")
    ax.set_title(f"pressure spectra at the channel nearest {spectrum_distance * 1000:.0f} mm" + part, fontsize=9)
    if rows:
        ax.legend(fontsize=5.5)
    fig.tight_layout()
    fig.savefig(out / "spectra.png", dpi=130)
    plt.close(fig)
    runs.close()  # release the lazily opened files before reopening them one by one (netCDF4/HDF5 handles)
    # pressure time series of the first run, and diffusion angles from snapshots
    with xr.open_dataset(files[0]) as ds0:
        fig, ax = plt.subplots(figsize=(9, 3.5))
        done = incomplete.get(str(files[0]))
        figures.plot_pressure(ds0, ax=ax, title=f"pressure at the board face and the probes: {Path(files[0]).stem}"
                              + (f"\n(incomplete run: its first {done['samples_written']} of {done['samples_due']} "
                                 "samples)" if done else ""))
        fig.tight_layout()
        fig.savefig(out / "pressure_timeseries.png", dpi=130, bbox_inches="tight")
        plt.close(fig)
    angles = []
    for f in files:
        if f not in snapshots:
            continue
        # peak loading: the snapshot with the largest board displacement toward the soil
        cand = snapshots[f]
        if not cand:
            continue
        snaps = [open_snapshot(f, i) for i in cand]
        k = int(np.argmax([float(s.snapshot_board_displacement) for s in snaps]))
        snap = snaps[k]
        row = {"run": f.stem, "snapshot_phase": float(snap.snapshot_phase)}
        # the added load's angle: the load at peak less the load at the cycle's start (pre-loading, phase 0)
        start = [s for s in snaps if abs(float(s.snapshot_phase)) < 1e-9 and s is not snap]
        for plane in ("vertical", "horizontal"):
            try:
                row[f"{plane}_added_angle_deg"] = (diffusion_angle(snap, plane, reference=start[0]) if start
                                                   else np.nan)
            except ValueError as e:
                row[f"{plane}_added_angle_deg"] = np.nan
                row[f"{plane}_added_note"] = str(e)
        for plane in ("vertical", "horizontal"):
            try:
                ang, lines = diffusion_angle(snap, plane, return_lines=True)
                row[f"{plane}_angle_deg"] = ang
                if lines.get("converging"):
                    row[f"{plane}_note"] = "the dividing lines converge ahead of the board"
                fig, ax = plt.subplots(figsize=(7, 4))
                figures.plot_section(snap, plane, lines, ax=ax)
                ax.set_title(f"{f.stem}: {plane} section, diffusion angle {ang:.1f} deg", fontsize=8)
                fig.tight_layout()
                fig.savefig(out / f"section_{plane}_{f.stem}.png", dpi=130)
                plt.close(fig)
            except ValueError as e:
                row[f"{plane}_angle_deg"] = np.nan
                row[f"{plane}_note"] = str(e)
        angles.append(row)
    # one row a run with snapshots; the header always (a design without snapshots gives an empty table, not an
    # empty file that no CSV reader takes)
    cols = ["run", "snapshot_phase"] + [f"{p}_{k}" for k in ("added_angle_deg", "angle_deg") for p in ("vertical",
                                                                                                     "horizontal")]
    table = pd.DataFrame(angles)
    table.reindex(columns=cols + [c for c in table.columns if c not in cols]).to_csv(out / "diffusion_angles.csv",
                                                                                      index=False)
    (out / "summary.json").write_text(json.dumps({"runs": [str(f) for f in files], "cutoff_Pa": cutoff, "terms": terms,
                                                  "cycles": cycles, "incomplete": incomplete}, indent=2))
    log(f"analyze: wrote tables and figures to {out}")
    return out
