"""The broadphase grid (dem_warp.broadphase) against numpy, and built inside a
captured graph's conditional node -- the case wp.HashGrid cannot serve on CUDA."""
import numpy as np
import pytest
import warp as wp

from dem_warp.broadphase import CellGrid, Scan


@pytest.mark.parametrize("n,width", [(1, 32), (31, 32), (32, 32), (33, 2), (5000, 32), (70000, 1024)])
def test_scan_is_numpy_cumsum(device, rng, n, width):
    """dst[k] = sum_{m<k} src[m], k = 0..n (exact: integers)."""
    a = rng.integers(0, 7, n).astype(np.int32)
    s = Scan(n, device, width)
    dst = wp.zeros(n + 1, dtype=int, device=device)
    s.run(wp.array(a, dtype=int, device=device), dst)
    np.testing.assert_array_equal(dst.numpy(), np.concatenate([[0], np.cumsum(a)]))


def reference_cells(x, h, dims):
    c = np.floor(x.astype(np.float64) / h).astype(np.int64) % np.asarray(dims)
    return (c[:, 0] * dims[1] + c[:, 1]) * dims[2] + c[:, 2]


def check_grid(g, x):
    n = len(x)
    start, ids = g.data.cell_start.numpy(), g.data.sorted_ids.numpy()[:n]
    cell = reference_cells(x, g.cell_size, g.dims)
    assert start[-1] == n and np.all(np.diff(start) >= 0)
    np.testing.assert_array_equal(np.diff(start), np.bincount(cell, minlength=g.cell_count))
    # ids sorted by (cell, id): the same order on every device, whatever order the atomics ran in
    np.testing.assert_array_equal(ids, np.lexsort((np.arange(n), cell)))


def test_grid_bins_points_by_cell_wrapping_any_domain(device, rng):
    n = 4000
    x = rng.uniform(-0.7, 1.3, (n, 3)).astype(np.float32)  # larger than dims * h: cells wrap
    g = CellGrid(n, 0.03, device)
    assert g.dims[0] * 0.03 < 2.0
    g.build(wp.array(x, dtype=wp.vec3, device=device))
    check_grid(g, x)


def test_grid_builds_inside_a_conditional_graph_node(device, rng):
    """A graph whose conditional body builds the grid instantiates and runs
    (wp.HashGrid.build there: 'conditional body graph contains an unsupported
    operation (memory allocation)' on CUDA), and a false condition skips it."""
    n = 3000
    x0 = rng.uniform(0.0, 0.4, (n, 3)).astype(np.float32)
    x1 = rng.uniform(0.0, 0.4, (n, 3)).astype(np.float32)
    xa = wp.array(x0, dtype=wp.vec3, device=device)
    g = CellGrid(n, 0.02, device)
    flag = wp.zeros(1, dtype=int, device=device)
    with wp.ScopedCapture(device=device, force_module_load=True) as cap:
        wp.capture_if(flag, on_true=lambda: g.build(xa))
    flag.fill_(1)
    wp.capture_launch(cap.graph)
    check_grid(g, x0)
    xa.assign(x1)
    flag.zero_()
    wp.capture_launch(cap.graph)  # skipped: still the grid of x0
    check_grid(g, x0)
    flag.fill_(1)
    wp.capture_launch(cap.graph)
    check_grid(g, x1)


def test_grid_rejects_bad_dims():
    from dem_warp.errors import ConfigError
    with pytest.raises(ConfigError, match="grid.dims"):
        CellGrid(10, 0.01, "cpu", dims=(2, 8, 8))


def test_spatial_order_walks_the_cells_of_a_box_in_curve_order():
    """Eight points, one in each cell of a 2 x 2 x 2 block of 1-m cells, the box longest in y (1.8 m
    between the points), then x (1.2), then z (1.1), given in a shuffled order.  "cells": key =
    (c_y * 2 + c_x) * 2 + c_z, the longest axis slowest; "morton": the cell coordinates' bits interleaved,
    the longest axis most significant; "layers": the longest axis's cell slowest, then the other two's bits
    interleaved -- with one bit per axis all three the same key: the order (y, x, z) lexicographic."""
    from dem_warp.broadphase import spatial_order
    c = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)], float)
    x = (c * [1.2, 1.8, 1.1] + 0.05)[np.random.default_rng(3).permutation(8)]
    expected = np.lexsort((x[:, 2], x[:, 0], x[:, 1]))
    for curve in ("cells", "morton", "layers"):
        np.testing.assert_array_equal(spatial_order(x, 1.0, curve), expected)


def test_spatial_order_is_stable_and_brings_neighbours_close(rng):
    """A 20^3 lattice numbered at random: after spatial_order the median index distance of nearest
    neighbours falls from ~N/3 (random numbering) to a few cells' worth; points of one cell keep their order."""
    from scipy.spatial import cKDTree
    from dem_warp.broadphase import spatial_order
    g = np.stack(np.meshgrid(*[np.arange(20)] * 3, indexing="ij"), -1).reshape(-1, 3).astype(float)
    x = g[rng.permutation(len(g))]
    pairs = cKDTree(x).query_pairs(1.01, output_type="ndarray")
    gap0 = np.median(np.abs(pairs[:, 0] - pairs[:, 1]))
    for curve, limit in (("morton", 64), ("cells", 400), ("layers", 400)):  # cells of 2: 8 points; a plane of
        order = spatial_order(x, 2.0, curve)                                # cells 10x10x8 points
        inv = np.empty_like(order)
        inv[order] = np.arange(len(order))
        gap = np.median(np.abs(inv[pairs[:, 0]] - inv[pairs[:, 1]]))
        assert gap0 > 1000 and gap < limit, (curve, gap0, gap)
        if curve != "morton":  # a layer of cells across the longest axis (x: the extents tie) is one index range
            assert np.all(np.diff(np.floor(x[order, 0] / 2.0)) >= 0), curve
    # stable: two points in one cell keep their relative order
    y = np.array([[0.1, 0.1, 0.1], [5.0, 5.0, 5.0], [0.2, 0.2, 0.2]])
    assert spatial_order(y, 1.0, "morton").tolist() == [0, 2, 1]
    with pytest.raises(Exception, match="spatial_order.curve"):
        spatial_order(y, 1.0, "hilbert")
