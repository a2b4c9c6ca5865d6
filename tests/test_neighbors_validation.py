"""Neighbour search against brute force; bad input gives clear errors."""
import numpy as np
import pytest

import dem_warp as dw
from dem_warp.errors import ConfigError

from helpers import builder

SOFT = (2600.0, 1.0e7, 0.3)


def brute_pairs(x, r, skin):
    """All i<j with |x_i - x_j| < r_i + r_j + skin (O(N^2), float64)."""
    d = np.linalg.norm(x[:, None, :] - x[None, :, :], axis=-1)
    lim = r[:, None] + r[None, :] + skin
    i, j = np.nonzero(np.triu(d < lim, k=1))
    return set(zip(i.tolist(), j.tolist()))


def listed_pairs(c):
    cap = c.list.capacity
    cnt = c.list.count.numpy()
    idx = c.list.index.numpy().reshape(-1, cap)
    full = {(i, int(j)) for i in range(len(cnt)) for j in idx[i, : cnt[i]]}
    # the list is full (both directions): check symmetry, then reduce to i<j
    assert all((j, i) in full for i, j in full)
    return {(i, j) for i, j in full if i < j}


def test_neighbor_list_equals_brute_force_with_rebuilds_and_growth(device, rng):
    n = 1500
    r = rng.uniform(0.002, 0.005, n)
    x = rng.uniform(0.0, 0.12, (n, 3))
    b = builder({"s": SOFT}, {("s", "s"): (0.5, 0.3, 0.0)})
    b.add_particles(x, r, "s")
    model = b.finalize(device)
    state = model.state()
    # capacity 2 is far too small: the build must grow it instead of dropping neighbours
    solver = dw.Solver(model, dt=1e-5, skin=0.002, neighbor_capacity=2)
    c = solver.contacts(state)
    assert c.grow_count >= 1 and c.capacity > 2
    xs = state.x.numpy().astype(np.float64)
    assert listed_pairs(c) == brute_pairs(xs, r, c.skin)
    # move everything a lot and rebuild: still exact
    for _ in range(2):
        state.x.assign((xs + rng.normal(0, 0.01, xs.shape)).astype(np.float32))
        solver.rebuild(state, c)
        xs = state.x.numpy().astype(np.float64)
        assert listed_pairs(c) == brute_pairs(xs, r, c.skin)


def test_rebuild_triggers_after_half_skin(device):
    """The list is rebuilt once a particle has moved more than skin/2."""
    b = builder({"s": SOFT}, {("s", "s"): (0.5, 0.3, 0.0)})
    b.add_particles([[0.0, 0.0, 0.0]], 0.01, "s", velocity=[[1.0, 0.0, 0.0]])
    model = b.finalize(device)
    state = model.state()
    solver = dw.Solver(model, dt=1e-4, skin=0.004)
    c = solver.contacts(state)
    first = c.rebuild_count
    # moves 1e-4 m per step: half skin (2e-3 m) is passed on step 21
    for _ in range(20):
        solver.step(state, c)
    assert c.rebuild_count == first
    solver.step(state, c)
    assert c.rebuild_count == first + 1


def test_bad_input_is_a_clear_error(device):
    b = builder({"s": SOFT}, {("s", "s"): (0.5, 0.3, 0.0)})
    with pytest.raises(ConfigError, match=r"radius\[1\] = -0.001"):
        b.add_particles([[0, 0, 0], [1, 0, 0]], [0.01, -0.001], "s")
    with pytest.raises(ConfigError, match="unknown material"):
        b.add_particles([[0, 0, 0]], 0.01, "clay")
    with pytest.raises(ConfigError, match="restitution"):
        b.set_interaction("s", "s", dw.Interaction(1.5, 0.3, 0.0))
    with pytest.raises(ConfigError, match="poisson_ratio"):
        dw.Material("bad", 2600, 1e7, 0.6)
    b.add_particles([[0, 0, 0]], 0.004, "s")
    model = b.finalize(device)
    dt_r = model.rayleigh_time_step()
    with pytest.raises(ConfigError, match=r"^dt = .*Rayleigh time step"):
        dw.Solver(model, dt=1.01 * dt_r)
    dw.Solver(model, dt=0.99 * dt_r)
    # a pair without interaction
    b2 = builder({"s": SOFT, "t": SOFT}, {("s", "s"): (0.5, 0.3, 0.0)})
    b2.add_particles([[0, 0, 0]], 0.004, "s")
    b2.add_particles([[1, 0, 0]], 0.004, "t")
    with pytest.raises(ConfigError, match="interactions.s-t"):
        b2.finalize(device)
