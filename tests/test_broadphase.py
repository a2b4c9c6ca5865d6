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
