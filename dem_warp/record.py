"""A run's record so far: the sample and snapshot buffers the runner fills, the run file is written from and
a run checkpoint keeps (one definition: ``RunRecord``; the checkpoint stores each field as ``rec_<name>``)."""
from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from .errors import OutputError


@dataclass
class RunRecord:
    """Every buffer of one run's record.  Samples not yet taken hold NaN (``bond_count``: -1); snapshots not
    yet taken NaN with ``snap_done`` 0."""

    pressure: np.ndarray
    """[Pa], (samples, channels): each channel's mean pressure over each sample period, its offset subtracted."""
    stress: np.ndarray
    """[Pa], (samples, channels, 6): each probe's mean stress (Love-Weber, tension positive; xx yy zz yz xz xy)."""
    board_force: np.ndarray
    """[N], (samples, 3): the soil's mean force on the board over each sample period."""
    bond_count: np.ndarray
    """[1], (samples,) int64: intact bonds at each sample (-1: not yet sampled)."""
    offset: np.ndarray
    """[Pa], (channels,): the static reading subtracted from each channel (the sensor's zeroing; 0 elsewhere)."""
    samples: int
    """[1]: samples taken so far (the next sample's index)."""
    sensor_ref: np.ndarray
    """[m], (3,): the physical sensor's offset when the board starts (its displacement's zero)."""
    sensor_disp: np.ndarray | None
    """[m], (samples, 3): the physical sensor's displacement from ``sensor_ref`` (None: not recorded)."""
    sensor_force: np.ndarray | None
    """[N], (samples, 3): the soil's mean force on the sensor's whole surface (None: checkpoints before
    2026-12-18 did not record it)."""
    snap_x: np.ndarray
    """[m], (snapshots, particles, 3) float32: particle positions at each snapshot."""
    snap_v: np.ndarray
    """[m/s], (snapshots, particles, 3) float32: particle velocities."""
    snap_f: np.ndarray
    """[N], (snapshots, particles, 3) float32: net contact and bond force on each particle."""
    snap_load: np.ndarray
    """[N], (snapshots, particles) float32: the sum of the magnitudes of each particle's contact and bond forces."""
    snap_done: np.ndarray
    """[1], (snapshots,) int64: 1 where the snapshot has been taken."""

    OPTIONAL = ("sensor_disp", "sensor_force")

    @classmethod
    def empty(cls, samples: int, channels: int, snapshots: int, particles: int) -> "RunRecord":
        """A record with nothing taken yet."""
        snap = np.full((snapshots, particles, 3), np.nan, np.float32)
        return cls(pressure=np.full((samples, channels), np.nan), stress=np.full((samples, channels, 6), np.nan),
                   board_force=np.full((samples, 3), np.nan), bond_count=np.full(samples, -1, np.int64),
                   offset=np.zeros(channels), samples=0, sensor_ref=np.zeros(3),
                   sensor_disp=np.full((samples, 3), np.nan), sensor_force=np.full((samples, 3), np.nan),
                   snap_x=snap, snap_v=snap.copy(), snap_f=snap.copy(),
                   snap_load=np.full((snapshots, particles), np.nan, np.float32),
                   snap_done=np.zeros(snapshots, np.int64))

    def to_arrays(self) -> dict:
        """name -> array, as a checkpoint stores them (``samples`` as a one-element int64 array named
        ``sample``, the name checkpoints have always used; absent optional buffers left out)."""
        out = {}
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name == "samples":
                out["sample"] = np.array([v], np.int64)
            elif v is not None:
                out[f.name] = v
        return out

    @classmethod
    def from_arrays(cls, arrays: dict, path="checkpoint") -> "RunRecord":
        """The record of a checkpoint's arrays (``to_arrays``' names); OutputError naming ``path`` and the buffer
        when one is missing or unknown."""
        names = {f.name for f in fields(cls)} - {"samples"} | {"sample"}
        unknown = sorted(set(arrays) - names)
        missing = sorted(names - set(arrays) - set(cls.OPTIONAL))
        if unknown or missing:
            what = f"unknown record buffer {unknown[0]!r}" if unknown else f"no record buffer {missing[0]!r}"
            raise OutputError(f"{path}: {what} -- a checkpoint of another dem_warp version; rerun without --resume")
        kw = {k: np.asarray(v) for k, v in arrays.items() if k != "sample"}
        for k in cls.OPTIONAL:
            kw.setdefault(k, None)
        return cls(samples=int(np.asarray(arrays["sample"]).ravel()[0]), **kw)
