"""The contact search: the neighbour list with a Verlet skin and each contact's tangential history.

    contacts = Contacts(model, skin, capacity=16, half=0, slot_major=True)
    contacts.rebuild(state, probes)               # eager: grows the capacity when a build overflows
    contacts.rebuild_captured(state, probes)      # inside a captured graph: fixed buffers, no host reads

Three layouts (``half``): 1, each pair once (j > i), the reactions added to both ends -- the CPU's serial
default; 0, both directions, each particle gathering its own forces -- CUDA and the threaded CPU step's
"full" layout; 2, each pair once in the row of the particle of the lower slab (slabs: the bed cut across
its longest axis into layers a little wider than the search radius, renumbered at every build) -- the
threaded CPU step's coloured "slab" layout (Solver(threads=N, layout="slab")).
Two storage orders (``slot_major``): a particle's slots together (CPU) or each slot's particles together
(coalesced on CUDA); host copies are always [N, K].  The Solver picks both for its device
(Solver.half, Solver.slot_major) and passes them here; checkpoints convert between layouts
(checkpoint.convert_layout).
"""
from __future__ import annotations

import math

import numpy as np
import warp as wp

from . import kernels as K
from .broadphase import SLAB_MARGIN, CellGrid
from .errors import ConfigError
from .model import Model, State


def slab_width(model: Model, skin: float) -> float:
    """Width of the slab layout's slabs [m]: SLAB_MARGIN x the search radius 2 R_max + skin."""
    return SLAB_MARGIN * (2.0 * model.radius_max + float(skin))


def slabs(x: np.ndarray, width: float, min_slabs: int = 8) -> tuple[np.ndarray, int]:
    """The slabs of positions ``x`` [m], shape [N, 3]: layers ``width`` [m] wide across one axis, numbered from
    0 at the lowest position; returns (slab index [N], axis).  The axis: of those that give at least
    ``min_slabs`` slabs (room for threads), the one along which the particles' numbering runs most coherently
    (most consecutive indices in one slab: a slab's particles, taken in index order, then read memory in
    order -- a bed filled x-major is cut across x); none: the longest."""
    x = np.asarray(x, np.float64)
    if len(x) == 0:
        return np.zeros(0, np.int32), 0
    lo = x.min(0)
    cand = []
    for a in range(3):
        sl = np.floor((x[:, a] - lo[a]) / width).astype(np.int32)
        if int(sl.max()) + 1 >= min_slabs:
            cand.append((int(np.count_nonzero(sl[1:] == sl[:-1])), a, sl))
    if not cand:
        a = int(np.argmax(x.max(0) - lo))
        return np.floor((x[:, a] - lo[a]) / width).astype(np.int32), a
    _, a, sl = max(cand, key=lambda c: (c[0], -c[1]))
    return sl, a


COMPACT_MIN = 50_000
"""Particles from which the CPU's list is compact by default (Contacts.compact).  Paired against the padded
list of 16 slots on this project's 2-core CPU (BENCHMARKS.md 'The compact neighbour list', 2026-12-24), serial /
two threads: the peer's settled 25 k bed 0.98 / 0.97x, the coarse study bed (62 k, bonded) 1.00 / 0.99x, a
100 k bed 1.02 / 1.02x, the full-scale study bed (507 k, bonded) 1.02 / 1.05x, the peer's 500 k bed 1.05 /
1.14x: what a sweep saves grows with the bed, against one load more a particle.  With the touching-first rows
(fourth session) the 25 k bed gave compact 1.02x serial, 1.005x on two threads: the threshold kept."""


def _empty_list(n, capacity, device, slot_major=False, compact=False):
    nl = K.NeighborList()
    nl.capacity = int(capacity)
    nl.stride_i, nl.stride_k = (1, int(n)) if slot_major else (int(capacity), 1)
    nl.compact = int(bool(compact))
    nl.start = wp.zeros(n + 1 if compact else 1, dtype=int, device=device)
    nl.count = wp.zeros(n, dtype=int, device=device)
    nl.index = wp.zeros(n * capacity, dtype=int, device=device)
    nl.shear = wp.zeros(n * capacity, dtype=wp.vec3, device=device)
    return nl


class Contacts:
    """Neighbour list with skin, per-contact tangential history, wall history."""

    def __init__(self, model: Model, skin: float, capacity: int = 16, grid_dims=None, wall_skin=None, *,
                 half: int = 0, slot_major: bool = False, chunk: int | None = None, compact: bool | None = None):
        d = model.device
        n = model.particle_count
        self.model = model
        self._n, self._device = n, d
        if compact is None:
            compact = d.is_cpu and not slot_major and n >= COMPACT_MIN
        self.compact = bool(compact)
        """The list compact (each particle's used slots after the previous one's: by default on the CPU with
        particle-major slots from COMPACT_MIN particles) or padded (K slots a particle).  The same neighbours,
        order and bits either way (tests/test_graph.py); compact, a sweep of the list reads no unused slot.
        Builds write a padded ``spare`` and pack it into the compact ``list``."""
        if self.compact and slot_major:
            raise ConfigError("Solver.compact", True, "a compact list has no slot-major order: set Solver.slot_major "
                              "= False with it, or leave compact None (the default)")
        self.half = int(half)
        """1: the list holds each pair once (j > i; the CPU's layout, pair reactions added to both ends);
        0: both directions (each particle gathers its own forces: CUDA, and the threaded CPU step's "full"
        layout); 2: each pair once, in the row of its particle of the lower slab (the "slab" layout)."""
        self.slot_major = bool(slot_major)
        """Storage order of the list's slots (see NeighborList.stride_i); host copies are always [N, K]."""
        self.chunk = int(chunk if chunk is not None else (1 if d.is_cuda else 256))
        """Work items per thread of the build kernels (as Solver.chunk)."""
        self.skin = float(skin)
        """Verlet skin [m]."""
        self.query_radius = 2.0 * model.radius_max + self.skin
        """Search radius of the neighbour grid [m]."""
        self.list = self.empty_list(capacity)
        self.spare = self.empty_spare(capacity)
        self.x_ref = wp.zeros(n, dtype=wp.vec3, device=d)
        """Positions at the last build [m], shape [N]."""
        self.slab = wp.zeros(n, dtype=int, device=d)
        """half = 2: each particle's slab at the last build (0 = the first), shape [N]; see slabs()."""
        self.slab_axis = 0
        """half = 2: the axis the slabs cut across (the bed's longest at the last build) [-]."""
        self.slab_width = slab_width(model, skin)
        """half = 2: slab width [m], a little more than the search radius: a listed pair spans at most two
        neighbouring slabs."""
        self.wall_shear = wp.zeros(n * max(len(model.walls), 1), dtype=wp.vec3, device=d)
        """Tangential history of particle-wall contacts [m], shape [N*W]."""
        self.wall_skin = float(wall_skin if wall_skin is not None else 2.0 * model.radius_max)
        """Distance a wall may move between rebuilds (x2 safety in the masks) [m]."""
        self.wall_mask = wp.zeros(n, dtype=int, device=d)
        """Bit w set: wall w is a contact candidate of the particle, shape [N]."""
        self.wall_offset_ref = wp.zeros(max(len(model.walls), 1), dtype=wp.vec3, device=d)
        """Wall offsets at the last build [m], shape [W]."""
        self.rebuild_flag = wp.ones(1, dtype=int, device=d)
        self.overflow = wp.zeros(1, dtype=int, device=d)
        self._go = wp.zeros(1, dtype=int, device=d)  # an eager build's copy: never halted
        self.halt = wp.zeros(1, dtype=int, device=d)
        """1 after a build inside a captured graph overflowed: the graph's remaining steps do nothing."""
        self.rebuilds_dev = wp.zeros(1, dtype=int, device=d)
        """Builds done inside captured graphs."""
        self.grid = CellGrid(n, self.query_radius, d, dims=grid_dims)
        """Broadphase (cell = query radius); built from fixed buffers, so a rebuild inside a graph allocates nothing."""
        self._rebuilds_host = 0
        self.grow_count = 0

    @property
    def capacity(self) -> int:
        """Slots per particle of the neighbour list [-]."""
        return self.list.capacity

    @property
    def rebuild_count(self) -> int:
        """Neighbour-list builds so far (eager and in graphs; reading it synchronises)."""
        return self._rebuilds_host + int(self.rebuilds_dev.numpy()[0])

    @rebuild_count.setter
    def rebuild_count(self, value: int):
        """Set the count of list builds (a checkpoint's), the device counter zeroed."""
        self._rebuilds_host = int(value)
        self.rebuilds_dev.zero_()

    def empty_list(self, capacity):
        """A NeighborList of ``capacity`` slots a particle on this Contacts' device and layout (compact or padded),
        every count zero."""
        return _empty_list(self._n, capacity, self._device, self.slot_major, self.compact)

    def empty_spare(self, capacity):
        """The list a build writes into: padded, ``capacity`` slots a particle (packed into ``list`` after, when
        that is compact; else the two are swapped)."""
        return _empty_list(self._n, capacity, self._device, self.slot_major)

    def pairs(self):
        """Current neighbour pairs (i < j) as an int array [P, 2] (host copy), in the order of i's row (the
        layout half = 2 holds some pairs in j's row: those come as (j, i) sorted in with the rest)."""
        cap = self.list.capacity
        cnt, idx, _ = self.numpy_lists()
        mask = np.arange(cap)[None, :] < cnt[:, None]
        ii = np.repeat(np.arange(len(cnt)), cnt)
        jj = idx[mask]  # row-major: the same order as ii
        if self.half == 2:
            lo, hi = np.minimum(ii, jj), np.maximum(ii, jj)
            o = np.lexsort((hi, lo))
            return np.stack([lo[o], hi[o]], axis=1)
        keep = ii < jj
        return np.stack([ii[keep], jj[keep]], axis=1)

    def numpy_lists(self):
        """(count [N], index [N, K], shear [N, K, 3] in m) host copies, whatever the storage order."""
        cap = self.list.capacity
        idx, sh = self.list.index.numpy(), self.list.shear.numpy()
        if self.list.compact:
            cnt = self.list.count.numpy()
            start = self.list.start.numpy()
            mask = np.arange(cap)[None, :] < cnt[:, None]
            index, shear = np.zeros((len(cnt), cap), np.int32), np.zeros((len(cnt), cap, 3), np.float32)
            index[mask], shear[mask] = idx[: start[-1]], sh[: start[-1]]  # row-major: the compact order
            return cnt, index, shear
        if self.slot_major:
            return self.list.count.numpy(), idx.reshape(cap, -1).T.copy(), sh.reshape(cap, -1, 3).transpose(1, 0, 2).copy()
        return self.list.count.numpy(), idx.reshape(-1, cap), sh.reshape(-1, cap, 3)

    def load_lists(self, count, index, shear):
        """Set the list from host arrays count [N], index [N, K], shear [N, K, 3] (m)."""
        index = np.asarray(index, np.int32)
        shear = np.asarray(shear, np.float32)
        cap = index.shape[1]
        count = np.asarray(count, np.int32)
        self.list = self.empty_list(cap)
        self.spare = self.empty_spare(cap)
        d = self._device
        if self.list.compact:
            mask = np.arange(cap)[None, :] < count[:, None]
            start = np.concatenate([[0], np.cumsum(count)]).astype(np.int32)
            packed_i, packed_s = np.zeros(len(count) * cap, np.int32), np.zeros((len(count) * cap, 3), np.float32)
            packed_i[: start[-1]], packed_s[: start[-1]] = index[mask], shear[mask]
            index, shear = packed_i, packed_s
            self.list.start.assign(wp.array(start, dtype=int, device=d))
        elif self.slot_major:
            index, shear = index.T, shear.transpose(1, 0, 2)
        self.list.count.assign(wp.array(count, dtype=int, device=d))
        self.list.index.assign(wp.array(np.ascontiguousarray(index).reshape(-1), dtype=int, device=d))
        self.list.shear.assign(wp.array(np.ascontiguousarray(shear).reshape(-1, 3), dtype=wp.vec3, device=d))

    def _dim(self, n: int) -> int:
        return (n + self.chunk - 1) // self.chunk

    def rebuild(self, state: State, probes, pool=None, threads: int = 1):
        """Build the list now, from the cell grid, carrying each pair's tangential history over; a build that
        finds more neighbours than the capacity grows it (x1.25 of the most found) and builds again from the
        intact old list, so nothing is dropped.  Then the walls' masks and the probes' members.  ``pool``
        (a concurrent.futures executor, CPU): the build as ``threads`` ranges at once (the same list)."""
        m = self.model
        self.grid.build(state.x)
        if self.half == 2:
            self.set_slabs(state.x.numpy())
        while True:
            self.overflow.zero_()
            if self.spare.capacity != self.list.capacity and self.spare.capacity < self.list.capacity:
                self.spare = self.empty_spare(self.list.capacity)
            n = m.particle_count
            if pool is not None and threads > 1:
                cut = np.linspace(0, n, threads + 1).astype(int)
                list(pool.map(lambda k: K.launch_build_neighbors(
                    self, state, m, old=self.list, new=self.spare, dim=self._dim(int(cut[k + 1] - cut[k])),
                    start=int(cut[k]), end=int(cut[k + 1])), range(threads)))
            else:
                K.launch_build_neighbors(self, state, m, old=self.list, new=self.spare, dim=self._dim(n))
            need = int(self.overflow.numpy()[0])
            if need == 0:
                break
            self.spare = self.empty_spare(int(math.ceil(need * 1.25)))
            self.grow_count += 1
        if self.compact:  # pack the build into the compact list (the old one read by the build is done with)
            if self.list.capacity < self.spare.capacity:
                self.list = self.empty_list(self.spare.capacity)
            K.launch_copy_list(self, m, src=self.spare, dst=self.list, dim=self._dim(n), halt=self._go)
        else:
            self.list, self.spare = self.spare, self.list
        self._rebuilds_host += 1
        self._walls_probes(state, probes, pool if threads > 1 else None, threads)

    def rebuild_captured(self, state: State, probes):
        """The rebuild as it runs inside a captured graph: fixed buffers (build into ``spare``, copy back -- or
        pack, into a compact list), no host reads; an overflow sets ``halt`` (Solver.advance then grows the list
        eagerly)."""
        m = self.model
        n = m.particle_count
        if self.half == 2:
            raise ValueError("the slab layout (half = 2) is built eagerly: it is the threaded CPU step's, which "
                             "captures no graphs")
        self.grid.build(state.x)
        self.overflow.zero_()
        K.launch_build_neighbors(self, state, m, old=self.list, new=self.spare, dim=self._dim(n))
        K.launch_rebuild_done(self, m)
        K.launch_copy_list(self, m, src=self.spare, dst=self.list, dim=self._dim(n))
        self._walls_probes(state, probes)

    def set_slabs(self, x: np.ndarray):
        """Number the slabs of positions ``x`` [m] (the build's, so x_ref after it): self.slab, slab_axis."""
        sl, self.slab_axis = slabs(x, self.slab_width)
        self.slab.assign(wp.array(sl, dtype=int, device=self._device))

    def _walls_probes(self, state: State, probes, pool=None, threads: int = 1):
        """Which walls each particle may touch until the next build (on ``threads`` ranges at once with a
        ``pool``), and which probe holds it."""
        m = self.model
        if m.wall_data.count:
            if m.wall_data.count > 31:
                raise ValueError("at most 31 walls are supported (wall masks are 32-bit)")
            K.launch_wall_kinematics(state, m, self, half_wall_skin=1e30, clear_forces=0)  # offsets now, no flag
            margin = 0.5 * self.skin + self.wall_skin
            if pool is not None:
                cut = np.linspace(0, m.particle_count, threads + 1).astype(int)
                list(pool.map(lambda k: K.launch_wall_mask(state, m, self, margin=margin, start=int(cut[k]),
                                                           end=int(cut[k + 1])), range(threads)))
            else:
                K.launch_wall_mask(state, m, self, margin=margin)
        self.rebuild_flag.zero_()
        if probes.count > 0:
            K.launch_probe_membership(state.x, probes, m.device)
