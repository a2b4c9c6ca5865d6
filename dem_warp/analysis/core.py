"""Peak pressure, spectra, attenuation fits, gradients; opening many runs lazily."""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
import xarray as xr
from scipy.optimize import brentq, curve_fit
from scipy.signal import find_peaks

PARTICLE_VARS = ("particle_position", "particle_velocity", "particle_net_force", "particle_contact_force", "particle_radius")


# --------------------------------------------------------------------------- opening runs


RUN_COORDS = ("amplitude", "frequency", "soil_depth")


PER_RUN_DIMS = ("particle", "broken_bond")
"""Dimensions whose length is each run's own (its particles, the bonds it broke): not stacked along ``run``."""


def _drop_particles(ds):
    ds = ds.drop_vars([v for v in ds.variables if set(ds[v].dims) & set(PER_RUN_DIMS)], errors="ignore")
    if "kind" in ds.coords and ds["kind"].dtype == object:
        # fixed-width text, not Python objects: runs whose channels differ (a sensor here, a probe there)
        # concatenate their `kind` along run, and dask cannot chunk object arrays
        ds = ds.assign_coords(kind=ds["kind"].astype(str))
    # the run parameters become coordinates along ``run`` (also for a single file)
    for c in RUN_COORDS:
        if c in ds.coords and ds[c].ndim == 0:
            ds = ds.assign_coords({c: ("run", [ds[c].values.item()], ds[c].attrs)})
    return ds


def open_runs(paths, chunks=None, *, by_factors=False) -> xr.Dataset:
    """Open run files lazily (dask) and stack them along a new ``run`` dimension.

    Particle snapshots and the broken bonds' positions are left out: their
    length is each run's own (``open_snapshot`` reads a snapshot,
    ``xr.open_dataset`` one run's ``broken_bond_position``; ``bond_count``
    [1, (run, time)] stays); the scalar
    coordinates amplitude, frequency and soil_depth become coordinates along
    ``run``; channels are joined on ``distance`` (NaN where a run lacks one).
    ``by_factors``: ``run`` indexed by (amplitude, frequency, soil_depth), so
    that ``ds.sel(frequency=11.0)`` picks the runs of a level (the run names
    stay as the coordinate ``run_name``).
    """
    paths = [str(p) for p in paths]
    if not paths:
        raise ValueError("open_runs: no files given")
    ds = xr.open_mfdataset(paths, combine="nested", concat_dim="run", preprocess=_drop_particles,
                           chunks=chunks if chunks is not None else {}, join="outer", coords="different",
                           data_vars="all", compat="no_conflicts", combine_attrs="drop_conflicts")
    from pathlib import Path
    ds = ds.assign_coords(run=("run", [Path(p).stem for p in paths]))
    if by_factors:
        ds = ds.rename_vars(run="run_name").set_index(run=["amplitude", "frequency", "soil_depth"])
    return ds


def open_snapshot(path, snapshot=0) -> xr.Dataset:
    """The particle snapshot ``snapshot`` of one run (positions, velocities, forces)."""
    with xr.open_dataset(path) as ds:
        if "particle_position" not in ds:
            raise ValueError(f"{path}: no particle snapshots in this run (scene output.snapshot_cycle)")
        out = ds[list(PARTICLE_VARS) + ["snapshot_time", "snapshot_phase", "snapshot_board_displacement"]].isel(snapshot=snapshot).load()
        out.attrs = dict(ds.attrs)
        return out


def _require(da, name):
    if not isinstance(da, xr.DataArray):
        raise TypeError(f"{name} must be an xarray.DataArray (got {type(da).__name__})")
    if "time" not in da.dims:
        raise ValueError(f"{name} has no 'time' dimension (dims: {da.dims})")


# --------------------------------------------------------------------------- peak pressure


def _peak_np(p, t, f, cycles, start_cycle):
    """p [..., time]; mean over ``cycles`` excitation cycles of each cycle's maximum."""
    f = float(f)
    if not (f > 0) or not np.isfinite(f):
        raise ValueError(f"excitation frequency must be > 0 Hz, got {f!r}")
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
    n_full = int(math.floor((t[-1] + 0.5 * dt) * f + 1e-9))
    first = n_full - cycles if start_cycle is None else int(start_cycle)
    if first < (1 if start_cycle is None else 0) or first + cycles > n_full:
        raise ValueError(f"record of {t[-1]:.4g} s holds {n_full} whole cycles at {f:g} Hz: too short for "
                         f"{cycles} stable cycles" + (" after the first (transient) cycle" if start_cycle is None else
                                                     f" from cycle {start_cycle}"))
    cyc = np.floor((t - 0.5 * dt) * f + 1e-9).astype(int)  # sample at t belongs to the cycle containing (t - dt/2)
    out = np.zeros(p.shape[:-1])
    for k in range(first, first + cycles):
        sel = cyc == k
        seg = p[..., sel]
        out = out + np.max(seg, axis=-1)
    res = out / cycles
    # a channel that is missing (all NaN) gives NaN; a partly missing record is an error
    window = p[..., (cyc >= first) & (cyc < first + cycles)]
    nan_any = np.isnan(window).any(axis=-1)
    nan_all = np.isnan(window).all(axis=-1)
    if np.any(nan_any & ~nan_all):
        raise ValueError("pressure record holds NaN inside the stable window: refusing to compute a peak")
    return np.where(nan_all, np.nan, res)


def peak_pressure(pressure, frequency=None, cycles=5, start_cycle=None, time=None):
    """Peak pressure [Pa]: the mean of the maxima of ``cycles`` excitation cycles.

    Cycle k spans [k/f, (k+1)/f).  By default the stable part is the last
    ``cycles`` whole cycles of the record (the first cycle, a transient, is
    never used: the record needs cycles + 1 whole cycles); ``start_cycle``
    picks them explicitly.  ``pressure``: DataArray with a ``time`` dim (any
    other dims, dask allowed), or numpy with ``time`` given; ``frequency``
    [Hz]: scalar or DataArray broadcast against the non-time dims (e.g. per
    run); default: the array's ``frequency`` coordinate.
    """
    if not isinstance(pressure, xr.DataArray):
        if time is None:
            raise ValueError("peak_pressure: numpy input needs time=")
        if frequency is None:
            raise ValueError("peak_pressure: frequency [Hz] is required")
        return _peak_np(np.asarray(pressure, float), np.asarray(time, float), frequency, cycles, start_cycle)
    _require(pressure, "pressure")
    if frequency is None:
        if "frequency" not in pressure.coords:
            raise ValueError("peak_pressure: no frequency given and the pressure has no 'frequency' coordinate")
        frequency = pressure.coords["frequency"]
    t = pressure["time"].values
    p = pressure.drop_vars([c for c in ("frequency",) if c in pressure.coords])
    if isinstance(frequency, xr.DataArray) and frequency.ndim > 0:
        fr = frequency.reset_coords(drop=True)
        out = xr.apply_ufunc(lambda a, f: _peak_np(a, t, f, cycles, start_cycle), p, fr,
                             input_core_dims=[["time"], []], dask="parallelized", output_dtypes=[float], vectorize=True)
    else:
        fval = float(frequency)
        out = xr.apply_ufunc(lambda a: _peak_np(a, t, fval, cycles, start_cycle), p, input_core_dims=[["time"]],
                             dask="parallelized", output_dtypes=[float])
    out.attrs = {"units": "Pa", "long_name": f"peak pressure (mean of {cycles} cycle maxima)"}
    return out


def cycle_maxima(pressure, frequency=None, time=None):
    """Each whole excitation cycle's maximum pressure [Pa], along a new leading dim ``cycle`` (1, 2, ...: cycle
    k spans [(k-1)/f, k/f); cycle 1 is the transient).

    The study's peak pressure is the mean of ``cycles`` of these (``peak_pressure``); the whole table shows
    whether a record has reached its steady answer -- the way to read a run stopped after a few cycles.
    ``pressure``: DataArray with a ``time`` dim (numpy with ``time`` given); ``frequency`` [Hz] as in
    ``peak_pressure`` (a scalar here).  A record shorter than one whole cycle is an error.
    """
    if not isinstance(pressure, xr.DataArray):
        if time is None or frequency is None:
            raise ValueError("cycle_maxima: numpy input needs time= and frequency=")
        pressure = xr.DataArray(np.asarray(pressure, float), dims=[f"dim_{i}" for i in range(np.ndim(pressure) - 1)]
                                + ["time"], coords={"time": np.asarray(time, float)})
    _require(pressure, "pressure")
    if frequency is None:
        if "frequency" not in pressure.coords:
            raise ValueError("cycle_maxima: no frequency given and the pressure has no 'frequency' coordinate")
        frequency = pressure.coords["frequency"]
    f = float(frequency)
    t = pressure["time"].values
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
    n_full = int(math.floor((t[-1] + 0.5 * dt) * f + 1e-9))
    if n_full < 1:
        raise ValueError(f"cycle_maxima: record of {t[-1]:.4g} s holds no whole cycle at {f:g} Hz")
    out = xr.concat([peak_pressure(pressure, f, cycles=1, start_cycle=k) for k in range(n_full)], dim="cycle")
    out = out.assign_coords(cycle=("cycle", np.arange(1, n_full + 1), {"long_name": "excitation cycle (1: transient)"}))
    out.attrs = {"units": "Pa", "long_name": "largest pressure in each whole excitation cycle"}
    return out


# --------------------------------------------------------------------------- spectra


def amplitude_spectrum(pressure, window=None, detrend=True):
    """One-sided amplitude spectrum [Pa] over a ``frequency`` coordinate [Hz].

    A_0 = |X_0|/N, A_k = 2|X_k|/N (k > 0): a sine of amplitude a gives a peak
    of height a at its frequency (when it falls on a bin).  ``window``:
    (t0, t1) [s] to analyse; ``detrend``: remove the mean first.  The run's
    scalar ``frequency`` coordinate is kept as attribute ``excitation_frequency``.
    """
    _require(pressure, "pressure")
    p = pressure
    if window is not None:
        p = p.sel(time=slice(*window))
    if p.sizes["time"] < 4:
        raise ValueError("amplitude_spectrum: fewer than 4 samples in the window")
    t = p["time"].values
    dt = float(np.median(np.diff(t)))
    exc = float(p.coords["frequency"]) if "frequency" in p.coords and p.coords["frequency"].ndim == 0 else None
    p = p.drop_vars([c for c in p.coords if c == "frequency"])
    n = p.sizes["time"]
    freqs = np.fft.rfftfreq(n, dt)

    def _amp(a):
        if np.isnan(a).any():
            raise ValueError("amplitude_spectrum: NaN in the pressure record")
        if detrend:
            a = a - a.mean(axis=-1, keepdims=True)
        X = np.abs(np.fft.rfft(a, axis=-1)) / n
        X[..., 1:] *= 2.0
        if n % 2 == 0:
            X[..., -1] /= 2.0
        return X

    out = xr.apply_ufunc(_amp, p, input_core_dims=[["time"]], output_core_dims=[["frequency"]],
                         dask="parallelized", output_dtypes=[float],
                         dask_gufunc_kwargs={"output_sizes": {"frequency": len(freqs)}})
    out = out.assign_coords(frequency=("frequency", freqs, {"units": "Hz"}))
    out.attrs = {"units": "Pa", "long_name": "one-sided amplitude spectrum of the pressure"}
    if exc is not None:
        out.attrs["excitation_frequency"] = exc
    return out


def spectral_peaks(spectrum, prominence=80.0, fmin=None) -> pd.DataFrame:
    """Peaks of a spectrum by minimum prominence [Pa] (default 80 Pa = 0.08 kPa,
    the study's MATLAB findpeaks setting in kPa); scipy.signal.find_peaks.
    Returns one row per peak (and per index of the other dims)."""
    if "frequency" not in spectrum.dims:
        raise ValueError("spectral_peaks: the spectrum needs a 'frequency' dimension")
    f = spectrum["frequency"].values
    other = [d for d in spectrum.dims if d != "frequency"]
    s = spectrum.transpose(*other, "frequency")
    vals = np.asarray(s.values)
    rows = []
    for idx in np.ndindex(*vals.shape[:-1]):
        a = vals[idx]
        pk, props = find_peaks(a, prominence=prominence)
        for k, pr in zip(pk, props["prominences"]):
            if fmin is not None and f[k] < fmin:
                continue
            row = {d: s[d].values[i] if d in s.coords else i for d, i in zip(other, idx)}
            row.update(frequency=f[k], amplitude=a[k], prominence=pr)
            rows.append(row)
    return pd.DataFrame(rows, columns=other + ["frequency", "amplitude", "prominence"])


def dominant_frequency(spectrum, prominence=80.0, fmin=None):
    """(frequency [Hz], amplitude [Pa]) of the highest peak with at least
    ``prominence``; DC excluded (fmin defaults to the first non-zero bin).
    For spectra with other dims both results are DataArrays over them;
    NaN where no peak qualifies."""
    f = spectrum["frequency"].values
    lo = f[1] if fmin is None and len(f) > 1 else (fmin or 0.0)

    def _dom(a):
        pk, _ = find_peaks(a, prominence=prominence)
        pk = pk[f[pk] >= lo] if len(pk) else pk
        if len(pk) == 0:
            return np.array([np.nan, np.nan])
        k = pk[np.argmax(a[pk])]
        return np.array([f[k], a[k]])

    res = xr.apply_ufunc(_dom, spectrum, input_core_dims=[["frequency"]], output_core_dims=[["out"]], vectorize=True,
                         dask="parallelized", output_dtypes=[float], dask_gufunc_kwargs={"output_sizes": {"out": 2}})
    fr, am = res.isel(out=0, drop=True), res.isel(out=1, drop=True)
    fr.attrs, am.attrs = {"units": "Hz", "long_name": "dominant frequency"}, {"units": "Pa", "long_name": "dominant amplitude"}
    if fr.ndim == 0:
        return float(fr), float(am)
    return fr, am


# --------------------------------------------------------------------------- attenuation


def _model(x, *p):
    y = np.zeros_like(np.asarray(x, float))
    for a, b in zip(p[0::2], p[1::2]):
        y = y + a * np.exp(-b * x)
    return y


@dataclass
class TransmissionDistance:
    """The effective transmission distance of one fit: where its curve falls to ``cutoff`` [m], or why not."""
    value: float
    """Distance where the fitted curve falls to the cut-off [m] (nan if not reached)."""
    reached: bool
    cutoff: float
    """Cut-off pressure [Pa]."""
    reason: str = ""

    def __float__(self):
        return float(self.value)


@dataclass
class AttenuationFit:
    """y(x) = sum_i a_i exp(-b_i x), b_i >= 0 (x in m, y in Pa)."""

    coefficients: np.ndarray
    """[a_1, b_1, a_2, b_2, ...] in Pa and 1/m."""
    r2: float
    terms: int
    x_range: tuple = field(default=(0.0, 0.0))

    def curve(self, x):
        """The fitted peak pressure [Pa] at distances ``x`` [m] (array-like; an array of the same shape)."""
        return _model(np.asarray(x, float), *self.coefficients)

    __call__ = curve

    def distance_at(self, cutoff=5e3, x_max=None) -> float:
        """Distance [m] where the curve equals ``cutoff`` [Pa]; nan if it stays
        above it up to ``x_max`` (default 3 x the fitted range) or starts below."""
        return float(self.transmission(cutoff, x_max).value)

    def transmission(self, cutoff=5e3, x_max=None) -> TransmissionDistance:
        """Where the fitted curve falls to ``cutoff`` [Pa], searched up to ``x_max`` [m] (default 3x the
        largest fitted distance): a TransmissionDistance, nan with its reason when the curve starts below the cut-off or
        stays above it."""
        x0, x1 = self.x_range
        x_max = 3.0 * x1 if x_max is None else x_max
        y0 = float(self.curve(x0))
        if y0 <= cutoff:
            return TransmissionDistance(math.nan, False, cutoff, f"the fitted curve starts below the cut-off ({y0:.4g} Pa at {x0:g} m)")
        if float(self.curve(x_max)) > cutoff:
            return TransmissionDistance(math.nan, False, cutoff, f"the fitted curve stays above {cutoff:g} Pa up to {x_max:g} m")
        x = brentq(lambda s: float(self.curve(s)) - cutoff, x0, x_max, xtol=1e-12, rtol=1e-12)
        return TransmissionDistance(x, True, cutoff, "" if x <= x1 else "extrapolated beyond the measured distances")


def fit_attenuation(distance, peak, terms=2) -> AttenuationFit:
    """Least-squares fit of peak pressure [Pa] versus distance [m] with
    ``terms`` (1-3) decaying exponentials; reports R^2 = 1 - SS_res/SS_tot."""
    if terms not in (1, 2, 3):
        raise ValueError(f"terms = {terms!r}: 1, 2 or 3")
    x = np.asarray(distance.values if isinstance(distance, xr.DataArray) else distance, float).ravel()
    y = np.asarray(peak.values if isinstance(peak, xr.DataArray) else peak, float).ravel()
    ok = np.isfinite(x) & np.isfinite(y)
    x, y = x[ok], y[ok]
    if len(x) < 2 * terms + (1 if terms > 1 else 0):
        raise ValueError(f"fit_attenuation: {len(x)} finite points cannot determine {2 * terms} coefficients")
    span = max(x.max() - x.min(), 1e-12)
    best = None
    ymax = max(y.max(), 1e-12)
    for scales in ([1.0], [0.5, 5.0], [0.3, 3.0, 30.0])[terms - 1:terms]:
        for s0 in (0.5, 1.0, 2.0, 5.0):
            p0 = []
            for k, sc in enumerate(scales):
                p0 += [ymax / terms, s0 * sc / span]
            try:
                p, _ = curve_fit(_model, x, y, p0=p0, bounds=(0.0, np.inf), maxfev=20000)
            except (RuntimeError, ValueError):
                continue
            sse = float(np.sum((y - _model(x, *p)) ** 2))
            if best is None or sse < best[0]:
                best = (sse, p)
    if best is None:
        raise RuntimeError("fit_attenuation: the fit did not converge")
    sse, p = best
    sst = float(np.sum((y - y.mean()) ** 2))
    r2 = 1.0 - sse / sst if sst > 0 else 1.0
    # order terms by decay rate (fast first)
    pairs = sorted(zip(p[0::2], p[1::2]), key=lambda ab: -ab[1])
    coef = np.array([v for ab in pairs for v in ab])
    return AttenuationFit(coef, r2, terms, (float(x.min()), float(x.max())))


def measured_crossing(distance, peak, cutoff=5e3) -> float:
    """The distance [m] from which the measured peaks [Pa] stay below ``cutoff`` [Pa], read off the points
    themselves, no fit: log-linear interpolation between the last point at or above the cut-off and the next
    one; the first distance if every point lies below, nan if the farthest one does not."""
    x = np.asarray(distance, float).ravel()
    y = np.asarray(peak, float).ravel()
    ok = np.isfinite(x) & np.isfinite(y)
    order = np.argsort(x[ok])
    x, y = x[ok][order], y[ok][order]
    if len(x) == 0 or y[-1] >= cutoff:
        return math.nan
    above = np.nonzero(y >= cutoff)[0]
    if len(above) == 0:
        return float(x[0])
    k = int(above[-1])
    y0, y1 = max(y[k], 1e-300), max(y[k + 1], 1e-300)
    # ln y linear between the two points: ln c = ln y0 + s (ln y1 - ln y0)
    s = (math.log(cutoff) - math.log(y0)) / (math.log(y1) - math.log(y0))
    return float(x[k] + s * (x[k + 1] - x[k]))


def fit_against_points(td: TransmissionDistance, distance, peak) -> str:
    """A note when a fit's transmission distance ``td`` contradicts the measured peaks: the fitted curve
    crosses the cut-off short of a measured peak that still lies above it (an unweighted least-squares fit
    follows the near field's large values and can pass far below a flat far field); '' otherwise."""
    if not td.reached:
        return ""
    x = np.asarray(distance, float).ravel()
    y = np.asarray(peak, float).ravel()
    beyond = np.isfinite(y) & (x > td.value) & (y >= td.cutoff)
    if not beyond.any():
        return ""
    k = int(np.argmax(np.where(beyond, x, -np.inf)))
    return (f"the fit crosses {td.cutoff:g} Pa at {td.value:.4g} m, but the measured peak at {x[k]:.4g} m is "
            f"{y[k]:.4g} Pa (the least-squares fit follows the near field): read measured_crossing_m")


def effective_transmission_distance(distance, peak, cutoff=5e3, terms=2) -> TransmissionDistance:
    """Shortcut: fit_attenuation(...).transmission(cutoff)."""
    return fit_attenuation(distance, peak, terms).transmission(cutoff)


def pressure_gradient(peak, dim):
    """Change of peak pressure per unit of a factor between neighbouring levels
    (Pa/m for amplitude or depth, Pa/Hz for frequency), at each distance."""
    if dim not in peak.dims:
        raise ValueError(f"pressure_gradient: {dim!r} is not a dimension of the peak array ({peak.dims})")
    p = peak.sortby(dim)
    g = p.diff(dim) / p[dim].diff(dim)
    mid = 0.5 * (p[dim].values[1:] + p[dim].values[:-1])
    g = g.assign_coords({dim: mid})
    u = p[dim].attrs.get("units", "")
    g.attrs = {"units": f"Pa/{u}" if u else "Pa per unit", "long_name": f"peak-pressure gradient with {dim}"}
    return g
