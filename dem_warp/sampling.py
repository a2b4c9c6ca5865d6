"""Pressure channels: the board face, the sensor face and the virtual probes.

Data flow: scene -> model -> state -> solver -> **sampling** -> output.  The
solver accumulates impulses on the device (each wall's force impulse and
its sensing-face impulse, each probe's Love-Weber moment impulse); a
``Sampler`` zeroes them at the start of a sample interval and turns them
into one row of readings at its end.

Channels, sorted by distance from the board face:

- ``FaceChannel`` ("board" at 0, "sensor" at L_V): p = J_face / (dt_s A) [Pa],
  J_face the normal impulse on the sensing face over the interval dt_s [N s],
  A its sensing area [m2].
- ``SurfaceChannel`` ("sensor" with ``sensor.reading = "surface"``): p = |J| / (dt_s A) [Pa], J the
  impulse vector of the particles' force on the wall's whole surface (sensing face, back face, rim).
- ``ProbeChannel`` ("probe"): the mean Cauchy stress of a sphere of volume V,
  sigma = sum_c (f_c (x) l_c) / V over the contacts whose branch vectors
  cross it (Love-Weber; tension positive), averaged over the interval;
  the pressure on a face normal to x is p = -sigma_xx [Pa].
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import kernels as K


@dataclass(frozen=True)
class FaceChannel:
    """A wall's sensing face (the board or the sensor)."""
    distance: float
    """Distance from the board face along x [m]."""
    kind: str
    """"board" or "sensor"."""
    wall: int
    """Index of the wall in model.walls."""
    area: float
    """Sensing area [m2]."""

    def read(self, face_impulse, moment_impulse, interval, impulse=None):
        """(pressure [Pa], stress [Pa] (6,) xx yy zz xy xz yz: NaN, a face reads no tensor)."""
        return face_impulse[self.wall] / interval / self.area, np.full(6, np.nan)


@dataclass(frozen=True)
class SurfaceChannel:
    """A wall's whole surface read as one pressure: the magnitude of the particles' total force on it over a
    reference area (the physical sensor with sensor.reading = "surface": what a DEM code's total force on an
    imported sensor mesh gives, rather than its sensing face's normal force)."""
    distance: float
    """Distance from the board face along x [m]."""
    kind: str
    """"sensor"."""
    wall: int
    """Index of the wall in model.walls."""
    area: float
    """Reference area: the sensing face's [m2]."""

    def read(self, face_impulse, moment_impulse, interval, impulse=None):
        """(|J| / (interval A) [Pa], stress [Pa] (6,): NaN); ``impulse``: the walls' impulse vectors [N s] (W, 3)."""
        return float(np.linalg.norm(np.asarray(impulse[self.wall], np.float64))) / interval / self.area, np.full(6, np.nan)


@dataclass(frozen=True)
class ProbeChannel:
    """A virtual probe: a sphere that reads the mean stress of the granular medium through it."""
    distance: float
    """Distance from the board face along x [m]."""
    index: int
    """Index of the probe in Probes.center."""
    volume: float
    """Sphere volume 4/3 pi r^3 [m3]."""
    kind: str = "probe"

    def read(self, face_impulse, moment_impulse, interval, impulse=None):
        """The probe's pressure on a face normal to x [Pa, compression positive] and its mean stress (xx, yy, zz,
        xy, xz, yz) [Pa, tension positive], Love-Weber from the moment impulses summed over ``interval`` [s]."""
        sig = moment_impulse[self.index] / (self.volume * interval)  # Love-Weber mean stress, tension positive
        sig = 0.5 * (sig + sig.T)
        st = np.array([sig[0, 0], sig[1, 1], sig[2, 2], sig[0, 1], sig[0, 2], sig[1, 2]])
        return -sig[0, 0], st  # pressure on a face normal to x, compression positive


class Sampler:
    """Reads every channel of a run from the solver's accumulators.

    ``channels``: FaceChannel / ProbeChannel, sorted by distance;
    ``probes``: the K.Probes the solver fills; ``board``: the wall whose
    total force is recorded (board_force).
    """

    def __init__(self, model, probes: K.Probes, channels, board: int):
        self.model = model
        self.probes = probes
        self.channels = list(channels)
        self.board = board

    @classmethod
    def from_scene(cls, cfg, model) -> "Sampler":
        """Channels of a scene: the board face when 0 is among probes.distances, the sensor when enabled,
        a probe at every other distance."""
        probes = K.make_probes(cfg.probe_centers(), cfg.probes.radius, model.particle_count, model.device)
        vol = 4.0 / 3.0 * math.pi * cfg.probes.radius ** 3
        ch = []
        if 0.0 in cfg.probes.distances:
            w = model.wall_index("board")
            ch.append(FaceChannel(0.0, "board", w, model.walls[w].sense_area))
        if cfg.sensor.enabled:
            w = model.wall_index("sensor")
            kind = SurfaceChannel if cfg.sensor.reading == "surface" else FaceChannel
            ch.append(kind(cfg.sensor.distance, "sensor", w, model.walls[w].sense_area))
        taken = {round(c.distance, 9) for c in ch}
        for k, d in enumerate(cfg.probes.distances):
            if round(d, 9) not in taken:
                ch.append(ProbeChannel(d, k, vol))
        return cls(model, probes, sorted(ch, key=lambda c: c.distance), model.wall_index("board"))

    @property
    def distances(self):
        """Channel distances from the board face [m]."""
        return [c.distance for c in self.channels]

    @property
    def kinds(self):
        """Channel kinds: "board", "sensor" or "probe"."""
        return [c.kind for c in self.channels]

    def zero(self):
        """Start a sample interval: zero the wall and probe impulses."""
        wd = self.model.wall_data
        wd.impulse.zero_()
        wd.face_impulse.zero_()
        self.probes.moment_impulse.zero_()

    def read(self, interval: float):
        """Mean readings over the last ``interval`` seconds: pressure [Pa] (n_channels,), stress [Pa]
        (n_channels, 6), board force [N] (3,)."""
        wd = self.model.wall_data
        face = wd.face_impulse.numpy()
        imp = wd.impulse.numpy()
        mom = self.probes.moment_impulse.numpy().astype(np.float64)
        p = np.zeros(len(self.channels))
        st = np.full((len(self.channels), 6), np.nan)
        for c, ch in enumerate(self.channels):
            p[c], st[c] = ch.read(face, mom, interval, imp)
        board_force = imp[self.board] / interval
        return p, st, board_force

    def wall_force(self, wall: int, interval: float):
        """Mean force of the particles on wall ``wall`` over the last ``interval`` seconds [N] (3,)."""
        return self.model.wall_data.impulse.numpy()[wall] / interval
