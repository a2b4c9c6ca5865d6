"""Synthetic run datasets with known answers (tests, notebooks, tool demos).

They follow the output contract of docs/output.md, so every analysis function
can be checked against a closed form before it meets a simulation.
"""
from __future__ import annotations

import numpy as np
import xarray as xr

from ..output import run_dataset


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
    disp = amplitude * np.sin(2 * np.pi * frequency * t)
    snaps = None
    if particles:
        snaps = {"particle_position": rng.uniform(0, 1, (snapshots, particles, 3)).astype(np.float32),
                 "particle_velocity": rng.normal(0, 0.01, (snapshots, particles, 3)).astype(np.float32),
                 "particle_net_force": rng.normal(0, 1, (snapshots, particles, 3)).astype(np.float32),
                 "particle_contact_force": rng.uniform(0, 1, (snapshots, particles)).astype(np.float32),
                 "particle_radius": np.full(particles, 0.004)}
    ds = run_dataset(time=t, distance=d, kind=["probe"] * len(d), pressure=p, board_displacement=disp,
                     board_force_vector=np.zeros((len(t), 3)), direction=(1.0, 0.0, 0.0), amplitude=amplitude,
                     frequency=frequency, soil_depth=soil_depth, snapshots=snaps,
                     attrs={"complete": 1, "scene": "synthetic", "samples_written": len(t), "duration": duration,
                            "sample_rate": sample_rate})
    return ds
