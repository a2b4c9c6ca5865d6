"""Broadphase: a cell grid built by counting sort, with no allocation and no host read.

    grid = CellGrid(n_particles, cell_size, device)
    grid.build(x)                 # kernels only: may run inside a captured graph's conditional node
    # in a kernel: grid.data.cell_start / grid.data.sorted_ids, cell_of_point(), cell_index()

Why not ``wp.HashGrid``: its build (a radix sort with temporary storage) and
``wp.utils.array_scan`` allocate memory, and CUDA does not instantiate a
conditional graph node that allocates ("conditional body graph contains an
unsupported operation (memory allocation)"; Warp 1.19 and 1.20, CUDA 13).
The neighbour-list rebuild is such a node (``Solver.advance``), so the grid
is built here from fixed buffers:

1. ``grid_count_kernel``: each point's cell (coordinates ``floor(x / h)``
   wrapped into ``dim`` cells per axis, so any domain fits) and an atomic
   count per cell;
2. an exclusive scan of the counts (``scan`` below: per-chunk sums up a tree
   of fixed levels, a serial scan of the top level, offsets back down --
   integer, so exact and deterministic);
3. ``grid_scatter_kernel``: each point to ``start[cell] + rank`` (rank from
   an atomic cursor);
4. ``grid_sort_cells_kernel``: each cell's ids sorted ascending, so the
   order does not depend on the order the atomics ran in (CUDA) and every
   device visits the same candidates in the same order.

A query visits the 27 cells around a point's cell (cell size >= query
radius), each cell's ids in ascending order.  ``dim >= 3`` per axis so the
27 wrapped cells are distinct.
"""
from __future__ import annotations

import math

import warp as wp

from .errors import ConfigError

wp.set_module_options({"enable_backward": False})  # no adjoints: the cold compile is ~5x faster


@wp.struct
class GridData:
    """The hash grid a kernel reads: cell size, wrapped dimensions, and the particles sorted by cell."""
    inv_cell: float
    """1 / cell size [1/m]."""
    dim_x: int
    """Cells per axis after wrapping [-] (>= 3)."""
    dim_y: int
    dim_z: int
    cell_start: wp.array(dtype=int)
    """First slot of each cell in sorted_ids, shape [C+1] (C = dim_x dim_y dim_z; the last is N)."""
    sorted_ids: wp.array(dtype=int)
    """Point ids ordered by cell, ascending within a cell, shape [N]."""


@wp.func
def wrap_index(a: int, n: int):
    """``a`` modulo ``n`` in [0, n) for negative ``a`` too."""
    r = a % n
    if r < 0:
        r += n
    return r


@wp.func
def cell_linear(g: GridData, wx: int, wy: int, wz: int):
    """Linear index of the cell of wrapped coordinates (wx, wy, wz), each in [0, dim): z fastest, so the cells
    (wx, wy, wz), (wx, wy, wz + 1), ... are consecutive in cell_start."""
    return (wx * g.dim_y + wy) * g.dim_z + wz


@wp.func
def cell_index(g: GridData, ix: int, iy: int, iz: int):
    """Linear index of the (wrapped) cell (ix, iy, iz)."""
    return cell_linear(g, wrap_index(ix, g.dim_x), wrap_index(iy, g.dim_y), wrap_index(iz, g.dim_z))


@wp.func
def cell_coords(g: GridData, p: wp.vec3):
    """Unwrapped integer cell coordinates of point p."""
    return wp.vec3i(int(wp.floor(p[0] * g.inv_cell)), int(wp.floor(p[1] * g.inv_cell)), int(wp.floor(p[2] * g.inv_cell)))


@wp.kernel
def fill_int_kernel(a: wp.array(dtype=int), value: int, n: int, chunk: int):
    """a[0:n] = value (``chunk`` items a thread)."""
    tid = wp.tid()
    for i in range(tid * chunk, wp.min(tid * chunk + chunk, n)):
        a[i] = value


@wp.kernel
def grid_count_kernel(x: wp.array(dtype=wp.vec3), g: GridData, cell_of: wp.array(dtype=int),
                      count: wp.array(dtype=int), n: int, chunk: int):
    """The cell of each particle into ``cell_of`` and the particles of each cell counted into ``count``."""
    tid = wp.tid()
    for i in range(tid * chunk, wp.min(tid * chunk + chunk, n)):
        c = cell_coords(g, x[i])
        cell = cell_index(g, c[0], c[1], c[2])
        cell_of[i] = cell
        wp.atomic_add(count, cell, 1)


@wp.kernel
def grid_scatter_kernel(g: GridData, cell_of: wp.array(dtype=int), cursor: wp.array(dtype=int), n: int, chunk: int):
    """Each particle's id into its cell's slots of g.sorted_ids (after the counts' scan into g.cell_start)."""
    tid = wp.tid()
    for i in range(tid * chunk, wp.min(tid * chunk + chunk, n)):
        cell = cell_of[i]
        slot = g.cell_start[cell] + wp.atomic_add(cursor, cell, 1)
        g.sorted_ids[slot] = i


@wp.kernel
def grid_sort_cells_kernel(g: GridData, n_cells: int, chunk: int):
    """Insertion sort of each cell's ids (a cell holds a few points)."""
    tid = wp.tid()
    for cell in range(tid * chunk, wp.min(tid * chunk + chunk, n_cells)):
        s = g.cell_start[cell]
        e = g.cell_start[cell + 1]
        for a in range(s + 1, e):
            v = g.sorted_ids[a]
            b = a - 1
            while b >= s and g.sorted_ids[b] > v:
                g.sorted_ids[b + 1] = g.sorted_ids[b]
                b -= 1
            g.sorted_ids[b + 1] = v


# --------------------------------------------------------------------------- scan


@wp.kernel
def chunk_sum_kernel(src: wp.array(dtype=int), n: int, width: int, dst: wp.array(dtype=int)):
    """dst[t] = sum of src[t*width : (t+1)*width]."""
    t = wp.tid()
    s = int(0)
    for k in range(t * width, wp.min(t * width + width, n)):
        s += src[k]
    dst[t] = s


@wp.kernel
def chunk_scan_kernel(src: wp.array(dtype=int), n: int, width: int, offset: wp.array(dtype=int),
                      dst: wp.array(dtype=int)):
    """dst[k] = offset[t] + sum of src[t*width : k] for k in chunk t (exclusive);
    the last chunk also writes the total to dst[n]."""
    t = wp.tid()
    run = offset[t]
    end = wp.min(t * width + width, n)
    for k in range(t * width, end):
        dst[k] = run
        run += src[k]
    if end == n:
        dst[n] = run


class Scan:
    """Exclusive prefix sum of an int array of fixed length n into an array of n+1 (the last: the total).

    Buffers are allocated here, once; ``run`` only launches kernels, so it
    may be captured in a graph (also inside a conditional node).  Levels:
    n -> ceil(n/w) -> ... -> 1 chunk sums; a single thread scans the top.
    """

    def __init__(self, n: int, device, width: int | None = None):
        self.n = int(n)
        self.device = wp.get_device(device)
        self.width = int(width or (32 if self.device.is_cuda else 1024))
        if self.n < 1:
            raise ValueError("Scan needs n >= 1")
        self.sizes = [self.n]
        while len(self.sizes) == 1 or self.sizes[-1] > 1:
            self.sizes.append((self.sizes[-1] + self.width - 1) // self.width)
        # sums[l]: chunk sums of level l (length sizes[l+1]); offs[l]: exclusive scan of sums[l] (length +1)
        self.sums = [wp.zeros(s, dtype=int, device=self.device) for s in self.sizes[1:]]
        self.offs = [wp.zeros(s + 1, dtype=int, device=self.device) for s in self.sizes[1:]]
        self._zero = wp.zeros(1, dtype=int, device=self.device)  # the top level's offset; never written

    def run(self, src: wp.array, dst: wp.array):
        """dst[k] = sum(src[:k]) for k in 0..n (dst has n+1 entries)."""
        d = self.device
        w = self.width
        vals = [src] + self.sums
        top = len(self.sums) - 1
        for lvl in range(top + 1):  # up: chunk sums of each level
            wp.launch(chunk_sum_kernel, dim=self.sizes[lvl + 1], inputs=[vals[lvl], self.sizes[lvl], w, self.sums[lvl]],
                      device=d)
        # the top level holds one sum: its exclusive scan is [0, total]
        wp.launch(chunk_scan_kernel, dim=1, inputs=[self.sums[top], 1, 1, self._zero, self.offs[top]], device=d)
        for lvl in range(top, -1, -1):  # down: each level's scan from the scan of its chunk sums
            target = dst if lvl == 0 else self.offs[lvl - 1]
            wp.launch(chunk_scan_kernel, dim=self.sizes[lvl + 1],
                      inputs=[vals[lvl], self.sizes[lvl], w, self.offs[lvl], target], device=d)


class CellGrid:
    """Uniform grid of ``cell_size`` cells, wrapped to ``dims`` per axis, over ``n`` points.

    dims default: a cube of ceil((4 n)^(1/3)) cells a side, clamped to
    [4, 160] -- fixed by n alone, so a resumed run builds the same grid.
    Memory: 3 ints per cell and 2 per point.
    """

    def __init__(self, n: int, cell_size: float, device, dims=None):
        self.device = wp.get_device(device)
        self.n = int(n)
        if not cell_size > 0.0:
            raise ConfigError("grid.cell_size", cell_size, "must be > 0 m")
        if dims is None:
            k = min(160, max(4, math.ceil((4.0 * max(self.n, 1)) ** (1.0 / 3.0))))
            dims = (k, k, k)
        dims = tuple(int(v) for v in dims)
        if len(dims) != 3 or min(dims) < 3:
            raise ConfigError("grid.dims", dims, "three cell counts, each >= 3")
        self.dims = dims
        self.cell_size = float(cell_size)
        self.cell_count = dims[0] * dims[1] * dims[2]
        self.chunk = 1 if self.device.is_cuda else 256
        g = GridData()
        g.inv_cell = 1.0 / self.cell_size
        g.dim_x, g.dim_y, g.dim_z = dims
        g.cell_start = wp.zeros(self.cell_count + 1, dtype=int, device=self.device)
        g.sorted_ids = wp.zeros(max(self.n, 1), dtype=int, device=self.device)
        self.data = g
        self.count = wp.zeros(self.cell_count, dtype=int, device=self.device)
        """Points per cell during a build, then the scatter cursor [-], shape [C]."""
        self.cell_of = wp.zeros(max(self.n, 1), dtype=int, device=self.device)
        """Cell of each point at the last build, shape [N]."""
        self.scan = Scan(self.cell_count, self.device)

    def _dim(self, n):
        return max((n + self.chunk - 1) // self.chunk, 1)

    def build(self, x: wp.array):
        """Bin the points x [m], shape [N] (kernels only: capturable, also inside a conditional node)."""
        d = self.device
        n, c = self.n, self.cell_count
        g = self.data
        wp.launch(fill_int_kernel, dim=self._dim(c), inputs=[self.count, 0, c, self.chunk], device=d)
        wp.launch(grid_count_kernel, dim=self._dim(n), inputs=[x, g, self.cell_of, self.count, n, self.chunk], device=d)
        self.scan.run(self.count, g.cell_start)
        wp.launch(fill_int_kernel, dim=self._dim(c), inputs=[self.count, 0, c, self.chunk], device=d)
        wp.launch(grid_scatter_kernel, dim=self._dim(n), inputs=[g, self.cell_of, self.count, n, self.chunk], device=d)
        wp.launch(grid_sort_cells_kernel, dim=self._dim(c), inputs=[g, c, self.chunk], device=d)


SLAB_MARGIN = 1.01
"""Slab width / search radius of the threaded step's slabs (contacts.slab_width): the margin keeps a pair at
the search radius within two neighbouring slabs whatever the rounding of x / width."""
DEFAULT_SKIN = 0.4
"""The neighbour list's skin when a Solver is given none, in units of the largest radius [-]."""


def default_slab_width(radius_max: float) -> float:
    """The threaded step's slab width at the default skin, SLAB_MARGIN (2 + DEFAULT_SKIN) R_max [m]: the
    thickness of the layers the library's "cells" numbering takes along its slowest axis (spatial_order's
    ``layer``), so that each slab holds one run of consecutive indices (BENCHMARKS.md 'The numbering's
    layers are the slabs')."""
    return SLAB_MARGIN * (2.0 + DEFAULT_SKIN) * float(radius_max)


def library_order(x, radius_max: float, curve: str):
    """The library's numbering of points ``x`` [m], shape [N, 3], of particles of radius at most ``radius_max``
    [m] (finalize's, prepare's, the benchmarks'): spatial_order by cells of 2 R_max, the slowest axis in layers
    of default_slab_width(R_max)."""
    return spatial_order(x, 2.0 * float(radius_max), curve, layer=default_slab_width(radius_max))


def spatial_order(x, cell_size: float, curve: str = "cells", layer: float | None = None):
    """A numbering of points ``x`` [m], shape [N, 3], that keeps neighbours close in memory: the
    permutation [N] (new index -> old index) that sorts them by the cell of ``cell_size`` [m] they lie in.

    ``curve``: "cells", the cells in row-major order with the longest axis of the points' extent slowest
    and the shortest fastest; "morton", the cells along a Z-order curve; "layers", the layers across the
    longest axis in turn (as "cells"), each layer's cells along a 2-D Z-order curve.  ``layer`` [m] (default
    ``cell_size``): for "cells" and "layers", the thickness of the layers along the slowest axis, from the
    points' lowest position -- default_slab_width, as the library's numberings take it (library_order), makes each
    slab of the threaded CPU step (contacts.slabs: layers of that width from the lowest position, across the
    axis its numbering runs along) one run of consecutive indices.  The sort is stable: points of one cell
    keep their relative order, so the numbering is a function of x alone.  Done on the host (numpy)."""
    import numpy as np

    x = np.asarray(x, np.float64)
    if x.ndim != 2 or x.shape[1] != 3:
        raise ValueError(f"spatial_order: x must have shape [N, 3], not {x.shape}")
    if not cell_size > 0.0:
        raise ConfigError("spatial_order.cell_size", cell_size, "must be > 0 m")
    if len(x) == 0:
        return np.zeros(0, np.int64)
    if layer is not None and not layer > 0.0:
        raise ConfigError("spatial_order.layer", layer, "must be > 0 m")
    c = np.floor((x - x.min(0)) / cell_size).astype(np.int64)
    axes = np.argsort(-(x.max(0) - x.min(0)), kind="stable")  # longest first: slowest
    c = c[:, axes]
    if layer is not None and curve != "morton":
        a = axes[0]
        c[:, 0] = np.floor((x[:, a] - x[:, a].min()) / layer).astype(np.int64)
    if curve == "cells":
        dims = c.max(0) + 1
        key = (c[:, 0] * dims[1] + c[:, 1]) * dims[2] + c[:, 2]
    elif curve == "morton":
        key = np.zeros(len(x), np.int64)
        for bit in range(21):
            for a in range(3):
                key |= ((c[:, a] >> bit) & 1) << (3 * bit + (2 - a))
    elif curve == "layers":
        key = np.zeros(len(x), np.int64)
        for bit in range(21):
            for a in (1, 2):
                key |= ((c[:, a] >> bit) & 1) << (2 * bit + (2 - a))
        key |= c[:, 0] << 42
    else:
        raise ConfigError("spatial_order.curve", curve, "one of 'cells', 'morton', 'layers'")
    return np.argsort(key, kind="stable")
