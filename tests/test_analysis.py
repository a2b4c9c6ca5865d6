"""Analysis against synthetic signals with known answers."""
import math
import tracemalloc
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from dem_warp.analysis import (amplitude_spectrum, cycle_maxima, diffusion_angle, dominant_frequency, effective_transmission_distance,
                               fit_attenuation, open_runs, peak_pressure, pressure_gradient, spectral_peaks)
from dem_warp.analysis.synthetic import synthetic_run


def test_peak_of_clean_periodic_signal_is_its_true_peak():
    # 11 Hz sampled at 1 kHz: samples do not hit the crest exactly; the max of a
    # cycle is within (1 - cos(pi f / fs)) of the true peak
    ds = synthetic_run(frequency=10.0, duration=1.0)  # 10 Hz: 100 samples a cycle, crest sampled exactly
    pk = peak_pressure(ds.pressure, ds.frequency)
    np.testing.assert_allclose(pk.values, 40e3 * np.exp(-8.0 * ds.distance.values), rtol=1e-12)
    ds = synthetic_run(frequency=11.0, duration=1.0)
    pk = peak_pressure(ds.pressure)
    tol = 1 - math.cos(math.pi * 11.0 / 1000.0)
    np.testing.assert_allclose(pk.values, 40e3 * np.exp(-8.0 * ds.distance.values), rtol=tol)


def test_peak_uses_the_last_five_cycles():
    ds = synthetic_run(frequency=10.0, duration=1.0, distances=(0.1,))
    # a transient in the first cycles must not count
    p = ds.pressure.copy()
    p[:200] *= 3.0
    assert float(peak_pressure(p, 10.0)[0]) == pytest.approx(40e3 * math.exp(-0.8))
    assert float(peak_pressure(p, 10.0, start_cycle=0)[0]) > 1.5 * 40e3 * math.exp(-0.8)


def test_cycle_maxima_gives_each_cycles_own_peak_of_a_record_stopped_mid_cycle():
    # p(t, d) = a_k peak(d) sin(2 pi f t) in cycle k: the table's row k is a_k peak(d), sampled within
    # 1 - cos(pi f / fs) of the crest (11 Hz at 1 kHz); a record stopped in cycle 3 holds two whole cycles
    f, fs = 11.0, 1000.0
    ds = synthetic_run(frequency=f, duration=0.25, sample_rate=fs)  # 2.75 cycles
    t = ds.time.values
    a = np.array([3.0, 1.0, 2.0])[np.floor((t - 0.5 / fs) * f + 1e-9).astype(int)]
    p = ds.pressure * xr.DataArray(a, dims="time", coords={"time": t})
    cm = cycle_maxima(p, f)
    assert list(cm.cycle.values) == [1, 2] and cm.dims == ("cycle", "distance") and cm.attrs["units"] == "Pa"
    want = 40e3 * np.exp(-8.0 * ds.distance.values)
    tol = 1 - math.cos(math.pi * f / fs)
    np.testing.assert_allclose(cm.sel(cycle=1).values, 3.0 * want, rtol=tol)
    np.testing.assert_allclose(cm.sel(cycle=2).values, 1.0 * want, rtol=tol)
    # the study's peak is the mean of these rows: peak_pressure over cycles 2..6 of a full record
    full = synthetic_run(frequency=f, duration=1.0, sample_rate=fs, noise=500.0, seed=3)
    np.testing.assert_allclose(cycle_maxima(full.pressure).isel(cycle=slice(1, 6)).mean("cycle").values,
                               peak_pressure(full.pressure, start_cycle=1).values, rtol=1e-12)
    with pytest.raises(ValueError, match="no whole cycle"):
        cycle_maxima(ds.pressure.isel(time=slice(0, 50)), f)


def test_peak_bad_input_is_an_error():
    short = synthetic_run(frequency=11.0, duration=0.5)  # 5 whole cycles: no transient cycle to skip
    with pytest.raises(ValueError, match="too short"):
        peak_pressure(short.pressure).values
    ds = synthetic_run(frequency=10.0)
    p = ds.pressure.copy()
    p[900, 1] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        peak_pressure(p).values
    with pytest.raises(ValueError, match="time"):
        peak_pressure(ds.pressure.isel(time=0), 10.0)


def test_spectrum_sine_plus_harmonics():
    """A = 2|X_k|/N: a 10 Hz sine of 4 kPa plus a 30 Hz harmonic of 1.2 kPa, on bins (1 s)."""
    t = np.arange(1000) / 1000.0
    p = 4e3 * np.sin(2 * np.pi * 10 * t) + 1.2e3 * np.sin(2 * np.pi * 30 * t) + 500.0
    da = xr.DataArray(p, dims="time", coords={"time": t})
    sp = amplitude_spectrum(da)
    fr, am = dominant_frequency(sp)
    assert fr == pytest.approx(10.0, abs=1.0)  # within the bin width 1/T = 1 Hz
    assert am == pytest.approx(4e3, rel=1e-9)
    pk = spectral_peaks(sp, prominence=80.0)
    assert list(np.round(pk.frequency.values)) == [10.0, 30.0]
    assert pk.amplitude.values[1] == pytest.approx(1.2e3, rel=1e-9)
    assert float(sp.sel(frequency=0.0)) == pytest.approx(0.0, abs=1e-6)  # mean removed
    # off-bin: 10.5 Hz still found within one bin
    p2 = 4e3 * np.sin(2 * np.pi * 10.5 * t)
    fr2, _ = dominant_frequency(amplitude_spectrum(xr.DataArray(p2, dims="time", coords={"time": t})))
    assert abs(fr2 - 10.5) <= 1.0


def test_exponential_data_gives_exact_distance_and_r2():
    x = np.linspace(0, 0.6, 13)
    for terms, coef in ((1, [50e3, 6.0]), (2, [30e3, 20.0, 12e3, 2.5])):
        y = sum(a * np.exp(-b * x) for a, b in zip(coef[0::2], coef[1::2]))
        fit = fit_attenuation(x, y, terms=terms)
        assert fit.r2 == pytest.approx(1.0, abs=1e-10)
        # the exact crossing of the true curve with 5 kPa
        from scipy.optimize import brentq
        true = brentq(lambda s: sum(a * np.exp(-b * s) for a, b in zip(coef[0::2], coef[1::2])) - 5e3, 0, 10)
        assert fit.distance_at(5e3) == pytest.approx(true, rel=1e-6)
        assert effective_transmission_distance(x, y, 5e3, terms).value == pytest.approx(true, rel=1e-6)


def test_transmission_never_reached_is_a_clear_result():
    x = np.linspace(0, 0.6, 13)
    y = 50e3 * np.exp(-0.1 * x)  # barely decays
    td = effective_transmission_distance(x, y, 5e3, terms=1)
    assert not td.reached and math.isnan(td.value) and "stays above" in td.reason
    with pytest.raises(ValueError):
        fit_attenuation(x[:3], y[:3], terms=2)


def test_gradient_per_factor():
    f = xr.DataArray([10e3, 14e3, 20e3], dims="frequency", coords={"frequency": ("frequency", [7.0, 9.0, 11.0], {"units": "Hz"})})
    g = pressure_gradient(f, "frequency")
    np.testing.assert_allclose(g.values, [2e3, 3e3])  # Pa/Hz
    np.testing.assert_allclose(g.frequency.values, [8.0, 10.0])


@pytest.mark.parametrize("plane, half_angle", [("vertical", 20.0), ("horizontal", 35.0)])
def test_diffusion_angle_of_a_known_wedge(plane, half_angle):
    """Particles on a grid; those inside a wedge |lateral| < x tan(a) ahead of the
    board carry a large force, the rest a small one: the angle is 2a."""
    h = 0.004
    g = np.stack(np.meshgrid(np.arange(0, 0.4, h), np.arange(-0.2, 0.2, h), np.arange(-0.2, 0.2, h),
                             indexing="ij"), -1).reshape(-1, 3)
    g = g[(np.abs(g[:, 1]) < 3 * h) | (np.abs(g[:, 2]) < 3 * h)]
    lat = g[:, 2] if plane == "vertical" else g[:, 1]
    strong = np.abs(lat) < g[:, 0] * math.tan(math.radians(half_angle))
    force = np.where(strong, 10.0, 1.0)
    snap = {"particle_position": g, "particle_contact_force": force, "particle_radius": np.full(len(g), h / 2)}
    ang = diffusion_angle(snap, plane, origin=(0.0, 0.0, 0.0), reach=0.3, threshold=5.0, half_thickness=1.5 * h / 2, bins=10)
    # edge particles lie within one grid spacing of the true lines: error ~ atan(h / reach)
    assert ang == pytest.approx(2 * half_angle, abs=math.degrees(2 * h / 0.3) + 0.5)


def test_lazy_over_twenty_runs_does_not_load_snapshots(tmp_path):
    files = []
    for k in range(20):
        ds = synthetic_run(frequency=[7.0, 9.0, 11.0, 13.0, 15.0][k % 5], soil_depth=0.2 + 0.05 * (k // 5),
                           duration=1.0, particles=200_000, snapshots=2, seed=k)
        p = tmp_path / f"run{k:02d}.nc"
        ds.to_netcdf(p)
        files.append(p)
    snapshot_bytes = 20 * 2 * 200_000 * 16
    runs = open_runs(files)
    assert "particle_position" not in runs and runs.sizes["run"] == 20
    assert runs.pressure.chunks is not None  # dask-backed: nothing read yet
    tracemalloc.start()
    pk = peak_pressure(runs.pressure, runs.frequency).compute()
    _, peak_mem = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert pk.dims == ("run", "distance")
    np.testing.assert_allclose(pk.isel(run=0).values, 40e3 * np.exp(-8.0 * runs.distance.values),
                               rtol=1 - math.cos(math.pi * 15 / 1000))
    assert peak_mem < snapshot_bytes / 10  # flat: the snapshots never came into memory


def test_open_runs_missing_variable_is_an_error(tmp_path):
    ds = synthetic_run().drop_vars("pressure")
    ds.to_netcdf(tmp_path / "a.nc")
    runs = open_runs([tmp_path / "a.nc"])
    with pytest.raises(AttributeError):
        runs.pressure


def test_attenuation_figure_labels_every_line():
    """Each line and marker of the attenuation plot has a legend entry: the points, the fit with
    its formula and R², the cut-off, the transmission distance (marked extrapolated beyond the data)."""
    from dem_warp.analysis import figures
    from dem_warp.analysis.core import fit_attenuation
    d = np.linspace(0.0, 0.3, 7)
    p = 50e3 * np.exp(-20 * d) + 20e3 * np.exp(-3 * d)  # reaches 5 kPa at ~0.46 m: beyond the data
    fit = fit_attenuation(d, p, terms=2)
    ax = figures.plot_attenuation(d, p, fit, cutoff=5e3, label="run")
    labels = [h.get_label() for h in ax.get_lines()]
    assert labels[0] == "run"
    assert any(lb.startswith("fit: p = ") and "R² = " in lb for lb in labels)
    assert "cut-off 5 kPa" in labels
    td = [lb for lb in labels if lb.startswith("transmission distance")]
    assert len(td) == 1 and td[0].endswith("(extrapolated)")
    assert float(td[0].split()[2]) == pytest.approx(fit.transmission(5e3).value * 1000, abs=0.5)
    figures._plt().close("all")


def test_report_writes_gradients_between_neighbouring_levels(tmp_path):
    """pressure_gradient.csv: with peak(d) = k A exp(-8 d) over amplitudes A = 5, 10, 20 mm (frequency, depth
    at level 0) the gradient between neighbouring levels is dp/dA = k exp(-8 d) at every distance (Pa/m);
    a frequency level with one other run gives one gradient per distance."""
    import pandas as pd

    from dem_warp.analysis.report import analyze_runs
    k = 4e6  # [Pa/m]
    files = []
    for a, f in ((0.005, 11.0), (0.01, 11.0), (0.02, 11.0), (0.01, 13.0)):
        ds = synthetic_run(amplitude=a, frequency=f, distances=(0.0, 0.1, 0.2, 0.3, 0.4, 0.5),
                           peak=lambda d, a=a: k * a * np.exp(-8.0 * d))
        files.append(tmp_path / f"A{a}_f{f}.nc")
        ds.to_netcdf(files[-1])
    analyze_runs(files, tmp_path / "report", log=lambda m: None)
    g = pd.read_csv(tmp_path / "report" / "pressure_gradient.csv")
    amp = g[g.factor == "amplitude"]
    assert len(amp) == 2 * 6 and set(amp.units) == {"Pa/m"}
    np.testing.assert_allclose(amp.gradient, k * np.exp(-8.0 * amp.distance_m), rtol=1e-3)
    fr = g[g.factor == "frequency"]
    assert len(fr) == 6 and set(fr.units) == {"Pa/Hz"}


def test_report_of_runs_without_snapshots_has_an_empty_angle_table_with_its_header(tmp_path):
    """diffusion_angles.csv needs snapshots (a run kept slim has none): the table then has no rows but its
    header, so pandas and xarray readers take it (it was a zero-byte file that read_csv refuses)."""
    import pandas as pd

    from dem_warp.analysis.report import analyze_runs
    f = tmp_path / "slim.nc"
    synthetic_run(peak=lambda d: 1e5 * np.exp(-8.0 * d)).to_netcdf(f)
    analyze_runs([f], tmp_path / "report", log=lambda m: None)
    ang = pd.read_csv(tmp_path / "report" / "diffusion_angles.csv")
    assert len(ang) == 0
    assert {"run", "vertical_angle_deg", "horizontal_angle_deg", "vertical_added_angle_deg"} <= set(ang.columns)


def test_runs_that_broke_different_numbers_of_bonds_open_and_analyze_together(tmp_path):
    """broken_bond_position [m, (broken_bond, axis)] has each run's own length (a run with breakable bonds
    broke 3, another 5, an unbreakable one none): open_runs stacks the records along run without it (it
    raised an AlignmentError on 'broken_bond' before), keeps bond_count [1, (run, time)], and
    analyze_runs reports every run."""
    import pandas as pd

    from dem_warp.analysis.report import analyze_runs
    files = []
    for name, broken in (("a", 3), ("b", 5), ("c", 0)):
        ds = synthetic_run()
        if broken:
            ds["broken_bond_position"] = (("broken_bond", "axis"), np.full((broken, 3), 0.1), {"units": "m"})
        ds["bond_count"] = ("time", np.full(ds.sizes["time"], 100 - broken), {"units": "1"})
        files.append(tmp_path / f"{name}.nc")
        ds.to_netcdf(files[-1])
    ds = open_runs(files)
    assert ds.sizes["run"] == 3 and "broken_bond_position" not in ds
    np.testing.assert_array_equal(ds.bond_count.isel(time=-1).values, [97, 95, 100])
    analyze_runs(files, tmp_path / "report", log=lambda m: None)
    peaks = pd.read_csv(tmp_path / "report" / "peak_pressure.csv")
    assert sorted(set(peaks.run)) == ["a", "b", "c"]


def test_open_runs_indexed_by_the_factors(tmp_path):
    """open_runs(..., by_factors=True): the runs of a design selected by factor level, lazily."""
    files = []
    for a, f in ((0.005, 11.0), (0.01, 11.0), (0.01, 13.0)):
        files.append(tmp_path / f"A{a}_f{f}.nc")
        synthetic_run(amplitude=a, frequency=f, peak=lambda d, a=a: 1e6 * a * np.exp(-8 * d)).to_netcdf(files[-1])
    ds = open_runs(files, by_factors=True)
    assert ds.pressure.chunks is not None  # still lazy
    sel = ds.sel(frequency=11.0)
    assert sel.sizes["run"] == 2 and sorted(sel.amplitude.values) == [0.005, 0.01]
    one = ds.sel(amplitude=0.01, frequency=13.0)
    assert str(one.run_name.values.ravel()[0]) == "A0.01_f13.0"
    assert float(one.pressure.max()) == pytest.approx(1e6 * 0.01, rel=1e-6)


def test_report_over_sensor_and_probe_runs_with_the_sensor_motion(tmp_path):
    """Runs whose channels differ (a physical sensor at 250 mm in two, a probe there in the third) open
    together (their `kind` stacked along run) and analyze; sensor_motion.csv gives each sensor run's
    displacement range: a free sensor's x(t) = u0 sin(2 pi f t) reads max |x| = u0, a fixed one 0."""
    import pandas as pd

    from dem_warp.analysis.report import analyze_runs
    files = []
    u0 = 1.5e-3
    for name, kind, moves in (("free", "sensor", True), ("probes", "probe", None), ("fixed", "sensor", False)):
        ds = synthetic_run(distances=(0.0, 0.1, 0.25, 0.4, 0.5))
        ds = ds.assign_coords(kind=("distance", ["board", "probe", kind, "probe", "probe"]))
        if moves is not None:
            t = ds.time.values
            u = np.zeros((len(t), 3))
            if moves:
                u[:, 0] = u0 * np.sin(2 * np.pi * 11.0 * t)
            ds["sensor_displacement"] = (("time", "axis"), u, {"units": "m"})
        ds.kind.encoding["dtype"] = "S1"
        files.append(tmp_path / f"{name}.nc")
        ds.to_netcdf(files[-1])
    ds = open_runs(files)
    assert ds.sizes["run"] == 3 and ds.kind.dtype.kind == "U"
    analyze_runs(files, tmp_path / "report", log=lambda m: None)
    m = pd.read_csv(tmp_path / "report" / "sensor_motion.csv").set_index("run")
    assert list(m.index) == ["free", "fixed"]
    assert m.loc["free", "max_abs_x_m"] == pytest.approx(u0, rel=1e-3)
    assert m.loc["fixed", "max_abs_x_m"] == 0.0
    peaks = pd.read_csv(tmp_path / "report" / "peak_pressure.csv")
    assert len(peaks[peaks.distance == 0.25]) == 3  # every run's channel at 250 mm, sensor or probe


def test_report_skips_a_run_too_short_for_the_peak_cycles_by_name(tmp_path):
    """The peak needs cycles + 1 whole cycles (the first is the transient): a 0.3 s run at 11 Hz holds
    floor(3.3) = 3, too few for 5; it is skipped with a warning naming the file and the duration that
    would do ((5 + 1) / 11 = 0.545 s), and the long run is analyzed.  All too short: one error."""
    from dem_warp.analysis.report import analyze_runs
    from dem_warp.errors import ConfigError
    long, short = tmp_path / "long.nc", tmp_path / "short.nc"
    synthetic_run(duration=1.0).to_netcdf(long)
    synthetic_run(duration=0.3).to_netcdf(short)
    logs = []
    analyze_runs([long, short], tmp_path / "report", log=logs.append)
    warn = [m for m in logs if "skipped" in m]
    assert len(warn) == 1 and str(short) in warn[0] and "3 whole cycle" in warn[0] and "0.545 s" in warn[0]
    assert "--cycles 2" in warn[0]
    assert any("1 runs" in m for m in logs)
    with pytest.raises(ConfigError, match="long enough to analyze"):
        analyze_runs([short], tmp_path / "report2", log=lambda m: None)
    analyze_runs([short], tmp_path / "report3", cycles=2, log=lambda m: None)  # 3 whole cycles: 2 stable


def test_report_gives_the_scatter_of_every_headline_number_over_runs_of_one_condition(tmp_path):
    """Three runs of one condition (a sensitivity set: other seeds, dt, probe radius) with peaks s P(d),
    P(d) = 40 kPa exp(-8 d), s = 1.0, 1.1, 0.9, and one run of another condition.  headline.csv: each run's
    transmission distance at 5 kPa from its own fit, ln(8 s) / 8 (1-term data, 2-term fit: to the fit's
    tolerance, 1e-4 relative), its interface pressure s x 40 kPa and peaks; scatter.csv: for the shared
    condition only, every quantity's spread -- the peaks' (max - min) / mean = (1.1 - 0.9) / 1.0 = 0.2 and
    standard deviation 0.1 x mean (sample std of 0.9, 1.0, 1.1) to the sampling of the sine's peak --
    with each run's value; attenuation.csv counts the runs it fitted as their mean."""
    import pandas as pd

    from dem_warp.analysis.report import analyze_runs
    files = []
    for k, s in enumerate((1.0, 1.1, 0.9)):
        ds = synthetic_run(distances=(0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6), peak=lambda d, s=s: s * 40e3 * np.exp(-8.0 * d))
        files.append(tmp_path / f"seed{k}.nc")
        ds.to_netcdf(files[-1])
    synthetic_run(amplitude=0.005, distances=(0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6)).to_netcdf(tmp_path / "other.nc")
    logs = []
    analyze_runs(files + [tmp_path / "other.nc"], tmp_path / "rep", log=logs.append)
    head = pd.read_csv(tmp_path / "rep" / "headline.csv").set_index("run")
    for k, s in enumerate((1.0, 1.1, 0.9)):
        assert head.loc[f"seed{k}", "transmission_distance_m"] == pytest.approx(np.log(8 * s) / 8, rel=1e-4)
        assert head.loc[f"seed{k}", "interface_pressure_Pa"] == pytest.approx(s * 40e3, rel=1e-3)
        assert head.loc[f"seed{k}", "peak_Pa_at_300mm"] == pytest.approx(s * 40e3 * np.exp(-2.4), rel=1e-3)
    sc = pd.read_csv(tmp_path / "rep" / "scatter.csv")
    assert set(sc.amplitude_m) == {0.01}  # the condition of one run has no scatter
    q = sc.set_index("quantity")
    assert q.loc["peak_Pa_at_300mm", "runs"] == 3
    assert q.loc["peak_Pa_at_300mm", "relative_range"] == pytest.approx(0.2, rel=1e-3)
    assert q.loc["interface_pressure_Pa", "std"] == pytest.approx(0.1 * q.loc["interface_pressure_Pa", "mean"], rel=1e-3)
    td = [np.log(8 * s) / 8 for s in (1.0, 1.1, 0.9)]
    assert q.loc["transmission_distance_m", "min"] == pytest.approx(min(td), rel=1e-4)
    assert q.loc["transmission_distance_m", "max"] == pytest.approx(max(td), rel=1e-4)
    assert "seed1=" in q.loc["interface_pressure_Pa", "values"]
    att = pd.read_csv(tmp_path / "rep" / "attenuation.csv").set_index("amplitude_m")
    assert att.loc[0.01, "runs"] == 3 and att.loc[0.005, "runs"] == 1
    assert any("scatter.csv" in m for m in logs)


def test_pressure_figure_gives_each_of_thirteen_channels_its_own_colour():
    # the default colour cycle repeats after ten: a study run's 13 channels would share colours
    import matplotlib
    matplotlib.use("Agg")
    from dem_warp.analysis import figures
    d = tuple(0.05 * k for k in range(13))
    ds = synthetic_run(frequency=11.0, duration=0.2, distances=d)
    ax = figures.plot_pressure(ds, title="a run")
    colours = {tuple(line.get_color()) for line in ax.get_lines()}
    assert len(ax.get_lines()) == 13 and len(colours) == 13
    assert ax.get_title() == "a run"


def test_section_figure_draws_the_dividing_lines_only_inside_the_soil():
    # a 22.5 deg line from the board at z = 0.1 m would leave a 0.4 m deep bed at x = 0.25 + 0.3 / tan(22.5 deg)
    import matplotlib
    matplotlib.use("Agg")
    from dem_warp.analysis import figures
    g = np.stack(np.meshgrid(np.linspace(0, 1, 60), [0.3], np.linspace(0, 0.4, 25), indexing="ij"), -1).reshape(-1, 3)
    snap = {"particle_position": g, "particle_contact_force": np.ones(len(g)), "particle_radius": np.full(len(g), 0.004)}
    s = np.tan(np.radians(22.5))
    ax = figures.plot_section(snap, lines={"origin": (0.25, 0.3, 0.1), "upper": (s, 0.0), "lower": (-0.01, 0.0)})
    z = np.concatenate([line.get_ydata() for line in ax.get_lines()])
    assert z.max() <= 400.0 + 1e-9 and z.min() >= 0.0
    x_up = ax.get_lines()[0].get_xdata()
    assert abs(x_up.max() - (250.0 + 300.0 / s)) < 1000.0 * 0.75 / 199 + 1e-9  # to the grid's spacing


def test_cycle_peaks_script_reads_a_free_sensors_displacement_per_cycle(tmp_path, capsys):
    """scripts/cycle_peaks.py's table: a sensor moving as u_x = a sin(2 pi f t), u_z = -b (1 - cos(2 pi f t)) / 2
    gives each cycle's largest |u_x| = a and largest sink -u_z = b, to the sampling's 1 - cos(pi f / fs)
    (the same closed form as cycle_maxima's), in mm; a fixed sensor (u = 0) adds no such columns."""
    import importlib.util
    from dem_warp.analysis.synthetic import synthetic_run
    spec = importlib.util.spec_from_file_location("cycle_peaks", Path(__file__).parents[1] / "scripts" / "cycle_peaks.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    f, fs, a, b = 11.0, 1000.0, 2e-3, 0.5e-3
    ds = synthetic_run(frequency=f, sample_rate=fs, duration=0.5)
    tab = mod.cycle_table(ds)
    assert "sensor_x_mm" not in tab
    ds["sensor_displacement"] = (("time", "axis"), np.zeros((ds.sizes["time"], 3)))
    assert "sensor_x_mm" not in mod.cycle_table(ds)  # a fixed sensor's record: zeros
    w = 2 * np.pi * f * ds.time.values
    u = np.stack([a * np.sin(w), np.zeros_like(w), -b * (1 - np.cos(w)) / 2], axis=1)
    ds["sensor_displacement"] = (("time", "axis"), u)
    tab = mod.cycle_table(ds)
    tol = 1 - np.cos(np.pi * f / fs)
    assert len(tab) == 5
    np.testing.assert_allclose(tab["sensor_x_mm"], 1e3 * a, rtol=tol)
    np.testing.assert_allclose(tab["sensor_sink_mm"], 1e3 * b, rtol=tol)
    # side by side with a run without a sensor, as --reference: the ratios are over the pressures and force
    ref = synthetic_run(frequency=f, sample_rate=fs, duration=0.5)
    ref.to_netcdf(tmp_path / "ref.nc")
    ds.to_netcdf(tmp_path / "free.nc")
    assert mod.main([f"ref={tmp_path / 'ref.nc'}", f"free={tmp_path / 'free.nc'}", "--reference", "ref",
                     "--csv", str(tmp_path / "t.csv")]) == 0
    out = capsys.readouterr().out
    ratios = out.split("ratio to ref:")[1].splitlines()
    assert "sensor_x_mm" not in out.split("ratio to ref:")[1] and ratios[-1].split()[1:3] == ["1.0", "1.0"]


def test_the_measured_crossing_and_a_fit_that_passes_below_a_flat_far_field():
    """measured_crossing reads the cut-off off the points: between 8 kPa at 0.2 m and 2 kPa at 0.3 m,
    ln p is linear, so p = 5 kPa at 0.2 + 0.1 ln(8/5) / ln(8/2) = 0.2339 m.  A curve with a flat far field
    (the unbreakable bed's shape: the coarse study scene's level-0 peaks as run on 2026-12-18,
    docs/reproduction.md, 26-37 kPa from 250 mm on) is fitted below the cut-off by the unweighted least
    squares, which follow the near field's MPa; fit_against_points says so, and the points give no
    crossing.  A pure exponential's fit agrees with its points: no note."""
    from dem_warp.analysis import fit_against_points, fit_attenuation, measured_crossing
    x = np.array([0.0, 0.1, 0.2, 0.3, 0.4])
    assert measured_crossing(x, [50e3, 20e3, 8e3, 2e3, 1e3]) == pytest.approx(0.2 + 0.1 * np.log(8 / 5) / np.log(4))
    assert np.isnan(measured_crossing(x, [50e3, 20e3, 8e3, 2e3, 6e3]))  # the last point above: no crossing
    assert measured_crossing(x, [4e3, 3e3, 2e3, 1e3, 1e3]) == 0.0
    d = np.linspace(0.0, 0.6, 13)
    flat = 1e3 * np.array([1919.0, 322.3, 115.7, 79.7, 44.5, 34.4, 33.0, 33.2, 32.1, 33.4, 26.0, 33.2, 36.9])
    fit = fit_attenuation(d, flat)
    td = fit.transmission(5e3)
    assert td.reached and td.value < 0.6  # the fit crosses inside the bin ...
    assert np.all(flat > 5e3)              # ... where no point does
    note = fit_against_points(td, d, flat)
    assert "measured peak" in note and np.isnan(measured_crossing(d, flat))
    clean = 80e3 * np.exp(-6 * d)
    td2 = fit_attenuation(d, clean).transmission(5e3)
    assert fit_against_points(td2, d, clean) == ""
    assert td2.value == pytest.approx(np.log(16) / 6, rel=1e-3)  # 80 e^{-6 x} = 5: x = ln 16 / 6
    assert measured_crossing(d, clean) == pytest.approx(np.log(16) / 6, rel=2e-2)  # log-linear between points


def test_the_added_loads_angle_sees_the_wedge_through_a_geostatic_gradient():
    """A wedge of +10 N ahead of the board (half angle 30 deg, vertical section) on top of a geostatic load
    that grows with depth, 0 at the top to 30 N at the bottom: the plain load's 0.7 quantile is the deep
    layer (its lines follow the bed, not the wedge); with the reference snapshot (the geostatic load alone)
    subtracted, the added load gives the wedge's 60 deg again, within one grid spacing's atan(h / reach)."""
    h = 0.004
    g = np.stack(np.meshgrid(np.arange(0, 0.4, h), np.arange(-0.01, 0.01, h), np.arange(-0.2, 0.2, h),
                             indexing="ij"), -1).reshape(-1, 3)
    geo = 30.0 * (0.2 - g[:, 2]) / 0.4
    wedge = np.where(np.abs(g[:, 2]) < g[:, 0] * math.tan(math.radians(30.0)), 10.0, 0.0)
    snap = {"particle_position": g, "particle_contact_force": geo + wedge, "particle_radius": np.full(len(g), h / 2)}
    ref = {"particle_position": g, "particle_contact_force": geo}
    kw = dict(origin=(0.0, 0.0, 0.0), reach=0.3, half_thickness=1.5 * h / 2, bins=10)
    plain = diffusion_angle(snap, "vertical", **kw)
    added = diffusion_angle(snap, "vertical", reference=ref, **kw)
    assert added == pytest.approx(60.0, abs=math.degrees(2 * h / 0.3) + 0.5)
    assert abs(plain - 60.0) > 10.0  # the geostatic gradient misleads the plain load's quantile
    with pytest.raises(ValueError, match="reference"):
        diffusion_angle(snap, "vertical", reference={"particle_contact_force": geo[:-1]}, **kw)
