"""Parallel bonds between particles: the bond list (``Bonds``), its parameters (``bond_params``) and the time
step they allow (``bond_time_step_bound``); the force law is dem_warp.laws.bond, the kernels dem_warp.kernels.bonds.

    bonds = Bonds.form(model, state, contacts, bond_params(7.85e8, 7.42e8, 5.65e7, 5.39e7, 0.0048))
    solver.step(state, contacts, bonds)
"""
from __future__ import annotations

import math

import numpy as np
import warp as wp

from . import kernels as K
from .contacts import Contacts
from .errors import ConfigError, check_range
from .laws.bond import BondParams, make_bond_params
from .model import Model, State

MAX_SLICES = 64
"""Most particle slices a threaded CPU step may use (Solver.slices); a bond list keeps one broken-bond counter
for each."""


class Bonds:
    """Parallel bonds: a flat list (each bond once) plus a per-particle CSR index."""

    def __init__(self, model: Model, pairs: np.ndarray, params: BondParams):
        d = model.device
        pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
        self.params = params
        b = len(pairs)
        n = model.particle_count
        bl = K.BondList()
        bl.count = b
        m = max(b, 1)
        bl.i = wp.array(pairs[:, 0] if b else [0], dtype=int, device=d)
        bl.j = wp.array(pairs[:, 1] if b else [0], dtype=int, device=d)
        bl.fn = wp.zeros(m, dtype=float, device=d)
        bl.ft = wp.zeros(m, dtype=wp.vec3, device=d)
        bl.mn = wp.zeros(m, dtype=float, device=d)
        bl.mt = wp.zeros(m, dtype=wp.vec3, device=d)
        bl.active = wp.array(np.ones(m, dtype=np.int32) if b else [0], dtype=int, device=d)
        bl.force_i = wp.zeros(m, dtype=wp.vec3, device=d)
        bl.torque_i = wp.zeros(m, dtype=wp.vec3, device=d)
        bl.torque_j = wp.zeros(m, dtype=wp.vec3, device=d)
        owner = np.concatenate([pairs[:, 0], pairs[:, 1]])
        code = np.concatenate([2 * np.arange(b), 2 * np.arange(b) + 1])
        order = np.argsort(owner, kind="stable")
        start = np.zeros(n + 1, dtype=np.int64)
        np.add.at(start, owner + 1, 1)
        start = np.cumsum(start)
        bl.particle_start = wp.array(start, dtype=int, device=d)
        bl.particle_entry = wp.array(code[order] if b else [0], dtype=int, device=d)
        bl.broken_count = wp.zeros(MAX_SLICES, dtype=int, device=d)  # one counter per slice (threaded CPU steps)
        self.data = bl
        self.pairs = pairs
        """The two particles of each bond, shape [B, 2] int64, in the solver's rows (caller_pairs: the caller's
        ids)."""
        self._particle_id = model.particle_id

    def caller_pairs(self) -> np.ndarray:
        """The two particles of each bond in the caller's ids (add_particles'), shape [B, 2] int64."""
        return self._particle_id[self.pairs]

    @property
    def count(self) -> int:
        """Bonds formed (intact and broken)."""
        return self.data.count

    def intact(self) -> int:
        """Bonds not broken (reads one counter from the device)."""
        return self.count - int(self.data.broken_count.numpy().sum()) if self.count else 0

    def broken_positions(self, state: State) -> np.ndarray:
        """Midpoints of the broken bonds at the current positions [m], shape [broken, 3]."""
        if self.count == 0:
            return np.zeros((0, 3))
        act = self.data.active.numpy()[: self.count]
        x = state.x.numpy().astype(np.float64)
        p = self.pairs[act == 0]
        return 0.5 * (x[p[:, 0]] + x[p[:, 1]])

    @staticmethod
    def form(model: Model, state: State, contacts: Contacts, params: BondParams, *, contact_radius=None,
             materials=None) -> "Bonds":
        """Bond every pair closer than the sum of their contact radii.

        contact_radius: per-particle contact radius [m] (scalar or [N] in the solver's rows, as
        model.radius_np; Model.to_solver turns an array in the caller's ids into them); default 1.05 x radius
        (EDEM users typically set 1.0-1.1 R).  Pairs
        are taken from the current neighbour list, so the contact radii must
        not exceed radius + skin/2.  materials: ids of bondable materials
        (default all).
        """
        rad = model.radius_np
        cr = 1.05 * rad if contact_radius is None else np.broadcast_to(np.asarray(contact_radius, float), rad.shape)
        if np.any(cr - rad > 0.5 * contacts.skin + 1e-12):
            raise ConfigError("bonds.contact_radius", float(np.max(cr)),
                              f"must not exceed radius + skin/2 = {float(rad.max() + 0.5 * contacts.skin)} m")
        pairs = contacts.pairs()
        x = state.x.numpy().astype(np.float64)
        dist = np.linalg.norm(x[pairs[:, 1]] - x[pairs[:, 0]], axis=1) if len(pairs) else np.zeros(0)
        keep = dist < cr[pairs[:, 0]] + cr[pairs[:, 1]] if len(pairs) else np.zeros(0, bool)
        if materials is not None:
            ok = np.isin(model.material_np, np.asarray(list(materials)))
            keep &= ok[pairs[:, 0]] & ok[pairs[:, 1]]
        return Bonds(model, pairs[keep], params)

    # -- host copies for checkpoints
    def to_numpy(self):
        """The bonds' state as numpy arrays by checkpoint name (bond_pairs [B, 2] in the solver's rows, bond_fn [N],
        bond_ft [N], bond_mn [N m], bond_mt [N m], bond_active, bond_broken_count): what checkpoints store."""
        b = self.count
        dd = self.data
        return {"bond_pairs": self.pairs, "bond_fn": dd.fn.numpy()[:b], "bond_ft": dd.ft.numpy()[:b],
                "bond_mn": dd.mn.numpy()[:b], "bond_mt": dd.mt.numpy()[:b], "bond_active": dd.active.numpy()[:b],
                "bond_broken_count": np.array([dd.broken_count.numpy().sum()], np.int32)}

    def load_numpy(self, arrays):
        """Set the bonds' forces, moments and intact flags from a checkpoint's arrays (to_numpy's names; the pairs
        must be this Bonds' own)."""
        b = self.count
        if b == 0:
            return
        dd = self.data
        for name, arr in (("fn", dd.fn), ("ft", dd.ft), ("mn", dd.mn), ("mt", dd.mt), ("active", dd.active)):
            src = np.asarray(arrays["bond_" + name])
            arr.assign(wp.array(src, dtype=arr.dtype, device=arr.device))
        counts = np.zeros(MAX_SLICES, np.int32)
        counts[0] = int(np.asarray(arrays["bond_broken_count"]).sum())  # the total (one counter in older files)
        dd.broken_count.assign(wp.array(counts, dtype=int, device=dd.broken_count.device))


def bond_params(normal_stiffness, shear_stiffness, critical_normal_stress, critical_shear_stress, radius) -> BondParams:
    """Validated :class:`BondParams` (SI: N/m^3, N/m^3, Pa, Pa, m)."""
    check_range("bonds.normal_stiffness", normal_stiffness, 0.0, lo_open=True)
    check_range("bonds.shear_stiffness", shear_stiffness, 0.0, lo_open=True)
    check_range("bonds.critical_normal_stress", critical_normal_stress, 0.0, lo_open=True)
    check_range("bonds.critical_shear_stress", critical_shear_stress, 0.0, lo_open=True)
    check_range("bonds.radius", radius, 0.0, lo_open=True)
    return make_bond_params(normal_stiffness, shear_stiffness, critical_normal_stress, critical_shear_stress, radius)


def unstable_dt_warning(dt: float, bound: float, z: int) -> str:
    """The warning of a step above the bonds' stability bound allowed on purpose (time.allow_unstable_dt)."""
    return (f"WARNING: dt = {dt:.6g} s is {dt / bound:.3g} x the stability bound {bound:.4g} s of these bonds (z = {z} "
            "bonds on one particle), allowed by time.allow_unstable_dt = true: the bed's rotational modes grow without "
            "bound, so bonds break and energy appears that no load put in (docs/reproduction.md)")


def bond_time_step_bound(p: BondParams, mass, radius, z: int) -> float:
    """min over particles of the translational and rotational Gershgorin
    bounds (see Solver.bond_time_step_bound) for z bonds a particle [s]."""
    mass = np.atleast_1d(np.asarray(mass, float))
    radius = np.broadcast_to(np.asarray(radius, float), mass.shape)
    k = max(p.normal_stiffness, p.shear_stiffness) * p.area
    inertia = 0.4 * mass * radius**2
    k_rot = p.shear_stiffness * p.area * radius**2 + 0.5 * p.normal_stiffness * p.polar_moment
    w2 = max(float(np.max(2.0 * z * k / mass)), float(np.max(2.0 * z * k_rot / inertia)))
    return 2.0 / math.sqrt(w2)


