"""Synthetic run datasets with known answers (tests, notebooks, tool demos).

They follow the output contract of docs/output.md, so every analysis function
can be checked against a closed form before it meets a simulation.
"""
from __future__ import annotations

import numpy as np
import xarray as xr


def synthetic_run(*, amplitude=0.01, frequency=11.0, soil_depth=0.3, duration=1.0, sample_rate=1000.0,
                  distances=(0.0, 0.1, 0.25, 0.4), peak=lambda d: 40e3 * np.exp(-8.0 * d), harmonics=(),
                  particles=0, snapshots=2, noise=0.0, seed=0) -> xr.Dataset:
    """Pressure p(t, d) = peak(d) * s(t) with s a unit-peak half-wave of the
    excitation (plus ``harmonics`` = [(k, relative amplitude), ...])."""
    rng = np.random.default_rng(seed)
    t = (np.arange(int(round(duration * sample_rate))) + 1) / sample_rate
    s = np.sin(2 * np.pi * frequency * t)
    for k, a in harmonics:
        s = s + a * np.sin(2 * np.pi * k * frequency * t)
    s = s / np.max(np.abs(s))
    d = np.asarray(distances, float)
    p = peak(d)[None, :] * s[:, None] + noise * rng.normal(size=(len(t), len(d)))
    ds = xr.Dataset(
        {"pressure": (("time", "distance"), p, {"units": "Pa", "long_name": "pressure"}),
         "board_displacement": (("time",), amplitude * np.sin(2 * np.pi * frequency * t), {"units": "m"}),
         "board_force": (("time",), np.zeros_like(t), {"units": "N"})},
        coords={"time": ("time", t, {"units": "s"}), "distance": ("distance", d, {"units": "m"}),
                "kind": ("distance", np.array(["probe"] * len(d))),
                "amplitude": ((), amplitude, {"units": "m"}), "frequency": ((), frequency, {"units": "Hz"}),
                "soil_depth": ((), soil_depth, {"units": "m"})},
        attrs={"complete": 1, "scene": "synthetic"})
    if particles:
        ds["particle_position"] = (("snapshot", "particle", "axis"), rng.uniform(0, 1, (snapshots, particles, 3)).astype(np.float32))
        ds["particle_contact_force"] = (("snapshot", "particle"), rng.uniform(0, 1, (snapshots, particles)).astype(np.float32))
        ds["particle_radius"] = (("particle",), np.full(particles, 0.004))
    return ds
