"""The neighbour list: its build from the cell grid (tangential history carried over) and copies."""
import warp as wp

from ..broadphase import GridData, cell_coords, cell_linear, wrap_index
from .common import NeighborList, launch, nbr_row, nbr_slot

wp.set_module_options({"enable_backward": False})  # no adjoints: the cold compile is ~5x faster


@wp.kernel
def rebuild_done_kernel(overflow: wp.array(dtype=int), halt: wp.array(dtype=int), rebuilds: wp.array(dtype=int)):
    """In a captured graph: a build that overflowed halts the remaining steps
    (every step kernel returns at once) so the host can grow the list; one
    that did not is counted."""
    if overflow[0] > 0:
        halt[0] = 1
    else:
        rebuilds[0] = rebuilds[0] + 1


@wp.kernel
def copy_list_kernel(src: NeighborList, dst: NeighborList, halt: wp.array(dtype=int), n_items: int, chunk: int):
    """dst = src (dst's capacity at least src's; either layout), the used slots only; skipped after an
    overflow so that dst keeps the history the next build matches against."""
    tid = wp.tid()
    if halt[0] != 0:
        return
    for i in range(tid * chunk, wp.min(tid * chunk + chunk, n_items)):
        c = src.count[i]
        dst.count[i] = c
        for k in range(c):
            dst.index[nbr_slot(dst, i, k)] = src.index[nbr_slot(src, i, k)]
            dst.shear[nbr_slot(dst, i, k)] = src.shear[nbr_slot(src, i, k)]


@wp.kernel
def list_start_kernel(src: NeighborList, dst: NeighborList, halt: wp.array(dtype=int), n_items: int):
    """A compact list's starts from src's counts (one thread: the running sum, start[i + 1] = start[i] +
    count[i]), before copy_list_kernel fills it; skipped after an overflow, as the copy."""
    if halt[0] != 0:
        return
    s = int(0)
    for i in range(n_items):
        dst.start[i] = s
        s += src.count[i]
    dst.start[n_items] = s


# --------------------------------------------------------------------------- neighbour list


@wp.kernel
def build_neighbors_kernel(
    grid: GridData,
    x: wp.array(dtype=wp.vec3),
    radius: wp.array(dtype=float),
    query_radius: float,
    skin: float,
    nbr_old: NeighborList,
    nbr_new: NeighborList,
    overflow: wp.array(dtype=int),
    x_ref: wp.array(dtype=wp.vec3),
    half: int,
    slab: wp.array(dtype=int),
    start: int,
    n_items: int,
    chunk: int,
):
    """Neighbours within R_i + R_j + skin from the 27 cells around each particle
    (broadphase.CellGrid, cell >= query_radius); particles taken in cell order.

    half = 0: both directions; 1: each pair once, j > i; 2: each pair once, in the row of the particle of
    the lower slab (the same slab: j > i) -- the threaded CPU step's coloured layout.  A pair's tangential
    history is carried over from i's old row, or (half = 2, where a particle that crossed a slab boundary
    turns the pair round) from j's old row, negated (xi_ji = -xi_ij).  Each row holds the pairs that touch
    at the build (|x_j - x_i| < R_i + R_j) first, in the order found, then the others (in the reverse
    order): the force kernel's overlap test then goes the same way for a row's first entries while a bed
    keeps its contacts, and the CPU predicts it (BENCHMARKS.md, 'Touching pairs first').  The others are
    written from the row's end and moved after the touching ones once the row is done.  Cell-order positions
    [start, n_items): each particle's row is written by the thread that takes it, so disjoint ranges may
    build at once."""
    tid = wp.tid()
    cap = nbr_new.capacity
    for t in range(start + tid * chunk, wp.min(start + tid * chunk + chunk, n_items)):
        i = grid.sorted_ids[t]
        xi = x[i]
        ri = radius[i]
        n_old = nbr_old.count[i]
        old_row = nbr_row(nbr_old, i)
        n_touch = int(0)  # touching pairs found: slots 0, 1, ...
        n_far = int(0)  # the others: slots cap - 1, cap - 2, ...
        ci = cell_coords(grid, xi)
        # the wrapped cell coordinates of the 3 x 3 x 3 block, each axis' three once (broadphase.cell_index's
        # cells, in its order)
        wy = wp.vec3i(wrap_index(ci[1] - 1, grid.dim_y), wrap_index(ci[1], grid.dim_y),
                      wrap_index(ci[1] + 1, grid.dim_y))
        wz = wp.vec3i(wrap_index(ci[2] - 1, grid.dim_z), wrap_index(ci[2], grid.dim_z),
                      wrap_index(ci[2] + 1, grid.dim_z))
        # the three cells along z are consecutive in the grid, so their candidates are one run of sorted_ids
        # unless the block wraps there: one loop instead of three (a loop's end is a branch the CPU mispredicts)
        runs = int(3)
        span = int(1)
        if wz[0] + 2 == wz[2]:
            runs = 1
            span = 3
        for dx in range(-1, 2):
            wx = wrap_index(ci[0] + dx, grid.dim_x)
            for dy in range(3):
                for dz in range(runs):
                    cell = cell_linear(grid, wx, wy[dy], wz[dz])
                    for s in range(grid.cell_start[cell], grid.cell_start[cell + span]):
                        j = grid.sorted_ids[s]
                        e = x[j] - xi
                        rsum = ri + radius[j]
                        reach = rsum + skin
                        # the distance first (most candidates are out of reach: a branch the CPU predicts), then
                        # whether the row takes the pair (j > i: no order to predict); the root only where the
                        # squared distance allows it (float32 rounding moves |e|^2 by ~1e-7 relative): the same
                        # pairs as testing every candidate's root
                        if wp.dot(e, e) < reach * reach * 1.0001:
                            take = j != i and (half == 0 or j > i)
                            if half == 2:
                                take = j != i and (slab[j] > slab[i] or (slab[j] == slab[i] and j > i))
                            d = wp.length(e)
                            if take and d < reach:
                                touching = d < rsum
                                if n_touch + n_far < cap:
                                    k_new = n_touch
                                    if not touching:
                                        k_new = cap - 1 - n_far
                                    slot = nbr_slot(nbr_new, i, k_new)
                                    nbr_new.index[slot] = j
                                    xi_t = wp.vec3(0.0)
                                    found = int(0)
                                    for k in range(n_old):  # (a neighbour is in a row once)
                                        old_slot = old_row + k * nbr_old.stride_k
                                        if nbr_old.index[old_slot] == j:
                                            xi_t = nbr_old.shear[old_slot]
                                            found = 1
                                            break
                                    if half == 2 and found == 0:
                                        for k in range(nbr_old.count[j]):
                                            if nbr_old.index[nbr_slot(nbr_old, j, k)] == i:
                                                xi_t = -nbr_old.shear[nbr_slot(nbr_old, j, k)]
                                    nbr_new.shear[slot] = xi_t
                                if touching:
                                    n_touch += 1
                                else:
                                    n_far += 1
        count = n_touch + n_far
        if count > cap:
            wp.atomic_max(overflow, 0, count)
            count = cap  # the row is not used: the eager build grows the list, a captured one halts
        else:
            # the others, from slots [cap - n_far, cap), moved down to follow the touching ones (a move to a
            # lower slot, in increasing order: no entry is overwritten before it moves)
            for k in range(n_far):
                src_slot = nbr_slot(nbr_new, i, cap - n_far + k)
                dst_slot = nbr_slot(nbr_new, i, n_touch + k)
                if dst_slot != src_slot:
                    nbr_new.index[dst_slot] = nbr_new.index[src_slot]
                    nbr_new.shear[dst_slot] = nbr_new.shear[src_slot]
        nbr_new.count[i] = count
        x_ref[i] = xi


def launch_build_neighbors(contacts, state, model, *, old, new, dim, start=0, end=None):
    """build_neighbors_kernel: the list ``new`` from the grid, carrying the tangential history over from
    ``old``, for the particles at cell-order positions [start, end) (default all); contacts.overflow records
    the most neighbours found when a particle has more than the capacity (on the CPU from several threads at
    once it may keep a smaller excess than the largest: the eager rebuild then grows and builds again)."""
    c = contacts
    launch(build_neighbors_kernel, dim, model.device, grid=c.grid.data, x=state.x, radius=model.particles.radius,
           query_radius=c.query_radius, skin=c.skin, nbr_old=old, nbr_new=new, overflow=c.overflow, x_ref=c.x_ref,
           half=c.half, slab=c.slab, start=start, n_items=model.particle_count if end is None else end,
           chunk=c.chunk)


def launch_copy_list(contacts, model, *, src, dst, dim, halt=None):
    """copy_list_kernel: ``dst`` = ``src`` (counts, indices, history) unless ``halt`` (default contacts.halt) is
    set; a compact ``dst`` has its starts summed first (list_start_kernel), so the copy packs a padded ``src``
    into it."""
    halt = contacts.halt if halt is None else halt
    if dst.compact:
        launch(list_start_kernel, 1, model.device, src=src, dst=dst, halt=halt, n_items=model.particle_count)
    launch(copy_list_kernel, dim, model.device, src=src, dst=dst, halt=halt, n_items=model.particle_count,
           chunk=contacts.chunk)


def launch_rebuild_done(contacts, model):
    """rebuild_done_kernel: an overflowing build inside a graph sets contacts.halt, else counts the build."""
    c = contacts
    launch(rebuild_done_kernel, 1, model.device, overflow=c.overflow, halt=c.halt, rebuilds=c.rebuilds_dev)
