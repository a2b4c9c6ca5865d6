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
    cnt, idx, _ = c.numpy_lists()  # [N], [N, K] whatever the storage order
    listed = [(i, int(j)) for i in range(len(cnt)) for j in idx[i, : cnt[i]]]
    assert len(listed) == len(set(listed))  # no duplicates
    if c.half:  # each pair once, stored with the lower id
        assert all(j > i for i, j in listed)
        return set(listed)
    full = set(listed)  # both directions: symmetric
    assert all((j, i) in full for i, j in full)
    return {(i, j) for i, j in full if i < j}


@pytest.mark.parametrize("slot_major", [False, True])
@pytest.mark.parametrize("half", [0, 1])
def test_neighbor_list_equals_brute_force_with_rebuilds_and_growth(device, rng, half, slot_major):
    n = 1500
    r = rng.uniform(0.002, 0.005, n)
    x = rng.uniform(0.0, 0.12, (n, 3))
    b = builder({"s": SOFT}, {("s", "s"): (0.5, 0.3, 0.0)})
    b.add_particles(x, r, "s")
    model = b.finalize(device)
    state = model.state()
    # capacity 2 is far too small: the build must grow it instead of dropping neighbours
    solver = dw.Solver(model, dt=1e-5, skin=0.002, neighbor_capacity=2)
    solver.half = half  # both layouts on every device (the GPU default is 0, the CPU's 1)
    solver.slot_major = slot_major  # and both storage orders (CUDA's default is slot-major)
    c = solver.contacts(state)
    assert c.half == half and c.slot_major == slot_major
    assert c.grow_count >= 1 and c.capacity > 2
    xs = state.x.numpy().astype(np.float64)
    assert listed_pairs(c) == brute_pairs(xs, model.radius_np, c.skin)  # (both in the solver's rows)
    # move everything a lot and rebuild: still exact
    for _ in range(2):
        state.x.assign((xs + rng.normal(0, 0.01, xs.shape)).astype(np.float32))
        solver.rebuild(state, c)
        xs = state.x.numpy().astype(np.float64)
        assert listed_pairs(c) == brute_pairs(xs, model.radius_np, c.skin)  # (both in the solver's rows)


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
    # dt as a fraction of the Rayleigh step: dt_R = pi R sqrt(rho/G) / (0.1631 nu + 0.8766)
    import math
    assert dt_r == pytest.approx(math.pi * 0.004 * math.sqrt(2600 / 1e7) / (0.1631 * 0.3 + 0.8766), rel=1e-12)
    assert dw.Solver(model, rayleigh_fraction=0.2).dt == pytest.approx(0.2 * dt_r, rel=1e-12)
    with pytest.raises(ConfigError, match="rayleigh_fraction"):
        dw.Solver(model, rayleigh_fraction=1.5)
    # a pair without interaction
    b2 = builder({"s": SOFT, "t": SOFT}, {("s", "s"): (0.5, 0.3, 0.0)})
    b2.add_particles([[0, 0, 0]], 0.004, "s")
    b2.add_particles([[1, 0, 0]], 0.004, "t")
    with pytest.raises(ConfigError, match="interactions.s-t"):
        b2.finalize(device)


def test_full_and_half_layouts_agree(device, rng):
    """A bonded block (a non-chaotic system: granular collapses amplify float
    noise) stepped with the full (gather, the GPU's) and the half (each pair
    once, the CPU's) neighbour list moves the same to float32 summation
    order, and a checkpoint converts between the layouts."""
    from dem_warp import checkpoint
    from helpers import floor
    R = 0.004
    g = np.stack(np.meshgrid(*[np.arange(6)] * 3, indexing="ij"), -1).reshape(-1, 3) * 2 * R * 0.999 + [0, 0, R * 0.99]
    n = len(g)
    vel = rng.normal(0, 0.01, g.shape)
    out = []
    for half in (0, 1):
        b = builder({"s": SOFT}, {("s", "s"): (0.5, 0.3, 0.1)}, gravity=(0, 0, -9.81))
        b.add_particles(g, R, "s", velocity=vel)
        floor(b, "s")
        model = b.finalize(device)
        state = model.state()
        solver = dw.Solver(model, dt=2e-5)
        solver.half = half
        if half == 0:
            solver.chunk = 1  # the GPU's launch configuration: one particle per thread
        c = solver.contacts(state)
        bonds = dw.Bonds.form(model, state, c, dw.bond_params(7.85e8, 7.42e8, 5.65e7, 5.39e7, 0.0048), contact_radius=1.05 * R)
        for _ in range(400):
            solver.step(state, c, bonds)
        out.append((state.x.numpy().astype(float) - g, checkpoint.collect(state, c), solver, model))
    (xa, ca, sa, ma), (xb, cb, sb, mb) = out
    scale = np.abs(xa).max()  # displacements since the start
    assert scale > 1e-5
    # summation order differs between the layouts: float32 noise, amplified by
    # the Coulomb and rolling thresholds, stays well below 1 % of the motion
    np.testing.assert_allclose(xa, xb, atol=3e-3 * scale)
    # the half-list checkpoint restored by a full-list solver holds the same pairs and history
    c2 = checkpoint.restore_contacts(sa, cb)
    assert c2.half == 0
    cnt, idx, sh = c2.numpy_lists()
    cnt0, idx0, sh0 = checkpoint.restore_contacts(sa, ca).numpy_lists()
    a = {(i, int(j)): sh[i, k].copy() for i in range(n) for k, j in enumerate(idx[i, :cnt[i]])}
    b2 = {(i, int(j)) for i in range(n) for j in idx0[i, :cnt0[i]]}
    assert set(a) == b2
    for (i, j), v in a.items():
        k = list(idx[j, :cnt[j]]).index(i)
        np.testing.assert_array_equal(sh[j, k], -v)


@pytest.mark.parametrize("layout", ["half", "full", "slot_major", "compact", "slab"])
def test_rows_hold_the_touching_pairs_first_and_keep_their_history(device, rng, layout):
    """Each row of the list holds the pairs that touch at the build (|x_j - x_i| < R_i + R_j) before those within
    the skin only, and still exactly the pairs of brute force; a rebuild of the unmoved bed carries every pair's
    tangential history to its new slot bit for bit.  The bed: a jittered lattice of spacing 2 R (1 +- 3 %),
    about half its listed pairs touching, settled for 40 steps so that the touching pairs have history; pairs
    within 1e-5 of R_i + R_j (float32 rounding of the build's distance) are not classified."""
    if layout == "slab" and device != "cpu":
        pytest.skip("the slab layout: a CPU option")
    R = 0.004
    g = np.stack(np.meshgrid(*[np.arange(7)] * 3, indexing="ij"), -1).reshape(-1, 3).astype(float)
    x = g * 2 * R + rng.uniform(-0.03, 0.03, g.shape) * 2 * R + [R, R, R]
    b = builder({"s": SOFT}, {("s", "s"): (0.5, 0.3, 0.1)}, gravity=(0, 0, -9.81))
    b.add_particles(x, R, "s", velocity=rng.normal(0, 0.01, x.shape))
    model = b.finalize(device)
    state = model.state()
    solver = dw.Solver(model, dt=2e-5, neighbor_capacity=3, threads=2 if layout == "slab" else None)
    if layout in ("half", "full", "slot_major", "compact"):
        solver.half = 0 if layout == "full" else 1
        solver.slot_major = layout == "slot_major"
        solver.compact = layout == "compact"
    c = solver.contacts(state)
    assert c.grow_count >= 1  # grown from 3 slots: the rows were built again
    for _ in range(40):
        solver.step(state, c)
    solver.rebuild(state, c)
    cnt, idx, sh = c.numpy_lists()
    xs = state.x.numpy().astype(np.float64)
    rad = model.radius_np
    touching_rows = 0
    for i in range(len(cnt)):
        js = idx[i, :cnt[i]]
        dist = np.linalg.norm(xs[js] - xs[i], axis=1) / (rad[i] + rad[js])
        sure = np.abs(dist - 1.0) > 1e-5
        kinds = (dist < 1.0)[sure]  # True: touching
        assert not np.any(kinds[1:] & ~kinds[:-1]), (i, dist)  # no touching pair after one that does not touch
        touching_rows += int(kinds.any() and (~kinds).any())
    assert touching_rows > len(cnt) // 4  # rows with both kinds: the order was tested
    listed = {(min(i, int(j)), max(i, int(j))) for i in range(len(cnt)) for j in idx[i, :cnt[i]]}
    assert listed == brute_pairs(xs, rad, c.skin)
    # the history moved with its pair: a second rebuild of the unmoved bed gives every pair the same xi
    before = {(i, int(j)): sh[i, k].copy() for i in range(len(cnt)) for k, j in enumerate(idx[i, :cnt[i]])}
    assert sum(float(np.abs(v).sum()) > 0 for v in before.values()) > len(before) // 4
    solver.rebuild(state, c)
    cnt2, idx2, sh2 = c.numpy_lists()
    after = {(i, int(j)): sh2[i, k] for i in range(len(cnt2)) for k, j in enumerate(idx2[i, :cnt2[i]])}
    assert set(after) == set(before)
    for key, v in before.items():
        np.testing.assert_array_equal(after[key], v)


@pytest.mark.parametrize("threads", [None, 1])
def test_the_smallest_overlap_is_a_contact(device, threads):
    """Two spheres overlapping by 1e-7 m (1.25e-5 of R_i + R_j, a few float32 ulps of their distance) touch in
    every layout: the pair loop takes the root only where |d|^2 < (R_i + R_j)^2 (1 + 1e-4), and a bound any
    tighter than 1 - 2.5e-5 would drop this contact.  The force is Hertz's, F = 4/3 E* sqrt(R*) delta^1.5
    (E* = E / (2 (1 - nu^2)), R* = R / 2), delta from the float32 positions; its error is that of delta,
    two ulps of the distance: rtol = 1.5 * 2 ulp(0.008) / delta."""
    if threads and device != "cpu":
        pytest.skip("threads: a CPU option")
    R, gap = 0.004, 1e-7
    b = builder({"s": SOFT}, {("s", "s"): (0.5, 0.3, 0.0)})
    b.add_particles([[0.0, 0.0, 0.0], [2 * R - gap, 0.0, 0.0]], R, "s")
    model = b.finalize(device)
    state = model.state()
    solver = dw.Solver(model, dt=1e-6, threads=threads)
    c = solver.contacts(state)
    solver.step(state, c)
    x = state.x.numpy().astype(np.float64)
    delta = 2 * float(np.float32(R)) - abs(x[1, 0] - x[0, 0])
    assert 0.5 * gap < delta < 1.5 * gap
    rho, G, nu = SOFT
    E_star = 2 * G * (1 + nu) / (2 * (1 - nu * nu))
    F = 4.0 / 3.0 * E_star * np.sqrt(R / 2) * delta ** 1.5
    f = state.f.numpy()[:, 0]
    rtol = 1.5 * 2 * np.spacing(np.float32(2 * R)) / delta
    np.testing.assert_allclose(np.abs(f), F, rtol=rtol)
    assert f[0] == -f[1] != 0.0
