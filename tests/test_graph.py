"""Solver.advance with captured graphs gives the same result as step(), bit for bit.

The graph path (the default on CUDA, where it removes the per-step host
synchronisation and launch overhead) captures a block of steps once, each
step's neighbour-list rebuild a conditional node, and replays it.  Warp
captures and replays graphs on the CPU too, so the same code runs here.
Equality is exact: the same kernels in the same order on the same data,
with the rebuild building into the spare list and copying back instead of
swapping the two.
"""
import numpy as np
import pytest

import dem_warp as dw
from dem_warp import geometry

from conftest import F32_EPS
from helpers import builder

SOFT = (2600.0, 1.0e7, 0.3)
R = 0.004


def scene(device, half, graph, spacing, capacity=16, slot_major=None, compact=None, threads=None):
    """A lattice of spheres over a floor that oscillates, in a box; bonds in the lowest layer."""
    b = builder({"s": SOFT, "w": SOFT}, {("s", "s"): (0.4, 0.4, 0.1), ("s", "w"): (0.5, 0.3, 0.05)},
                gravity=(0.0, 0.0, -9.81))
    g = np.stack(np.meshgrid(np.arange(6), np.arange(6), np.arange(8), indexing="ij"), -1).reshape(-1, 3)
    rng = np.random.default_rng(7)
    x = g * spacing + R + rng.uniform(0, 0.05 * R, g.shape)  # jitter: rolling and sliding, not a crystal
    b.add_particles(x, R, "s", velocity=rng.normal(0.0, 0.25, g.shape))  # [m/s]: several rebuilds per block
    side = 6 * spacing + 2 * R
    for name, (v, t) in geometry.open_box_plates([0, 0, -0.0005], [side, side, 0.2]).items():
        motion = dw.Motion(kind="sine", amplitude=0.0005, direction=(0, 0, 1), frequency=40.0) if name == "floor" else dw.Motion()
        b.add_wall(dw.Wall(name, v, t, "w", motion=motion))
    model = b.finalize(device)
    state = model.state()
    solver = dw.Solver(model, dt=2e-5, neighbor_capacity=capacity, graph=graph, threads=threads)
    if threads is None:
        solver.half = half
    if slot_major is not None:
        solver.slot_major = slot_major
    solver.compact = compact
    c = solver.contacts(state)
    bonds = None
    if spacing < 2.01 * R:
        bottom = model.solver_index[np.nonzero(g[:, 2] == 0)[0]]  # the lowest layer's solver rows
        bonds = dw.Bonds.form(model, state, c, dw.bond_params(5e8, 5e8, 1e5, 1e5, 0.8 * R), contact_radius=1.05 * R)
        keep = np.isin(bonds.pairs, bottom).all(1)
        bonds = dw.Bonds(model, bonds.pairs[keep], bonds.params)
    return model, state, solver, c, bonds


def snapshot(model, state, c):
    return {"x": state.x.numpy(), "v": state.v.numpy(), "w": state.omega.numpy(), "f": state.f.numpy(),
            "t": state.time.numpy(), "wall_f": model.wall_data.force.numpy(), "wall_shear": c.wall_shear.numpy(),
            "pairs": c.pairs(), "steps": state.step_count, "rebuilds": c.rebuild_count}


def assert_same(a, b, device, half=0):
    """Bitwise equality, except the sums made of atomics on CUDA, whose order (and so the last bits) varies
    from run to run: the wall forces always, and with the half list (half = 1: each pair's reaction is an
    atomic add to j; the CPU's layout, deterministic there because the CPU runs serially) every particle's
    force.  There the state drifts by rounding alone: per step each quantity moves by one float32 rounding
    of its magnitude at most, so after n steps |a - b| <= n eps max|a| for x, v, omega.  The force and the
    histories that follow it (wall shear springs, bond forces) are not compared: they follow the overlaps
    through stiff laws, and an ulp of position is a large part of a micrometre overlap; integers (pairs,
    rebuilds, steps) stay exact."""
    atomics = device != "cpu" and half == 1
    for k in a:
        if atomics and k in ("x", "v", "w"):
            n = a["steps"]
            np.testing.assert_allclose(a[k], b[k], rtol=0, atol=n * F32_EPS * np.abs(a[k]).max(), err_msg=k)
        elif atomics and k in ("f", "wall_shear", "bonds"):
            continue
        elif k == "wall_f" and device != "cpu":
            # wall sums are atomics on CUDA: their order, and so the last bits, vary from run to run;
            # rounding of a float32 sum of N terms: <= N eps |max term|
            n = len(a["x"])
            np.testing.assert_allclose(a[k], b[k], rtol=0, atol=n * F32_EPS * np.abs(a[k]).max(), err_msg=k)
        else:
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)


@pytest.mark.parametrize("half", [0, 1])
def test_graph_equals_eager_with_rebuilds_bonds_and_moving_wall(device, half):
    spacing = 2.0 * R * 0.9995  # touching: contacts, bonds, settling, rebuilds
    out = {}
    for graph in (False, True):
        model, state, solver, c, bonds = scene(device, half, graph, spacing)
        assert bonds is not None and bonds.count > 0
        r0 = c.rebuild_count
        for block in (150, 150, 37):  # the same block twice (graph replay), then another length
            solver.advance(state, c, bonds, block)
        out[graph] = snapshot(model, state, c)
        out[graph]["rebuilds"] -= r0
        out[graph]["bonds"] = bonds.data.fn.numpy()
    assert out[True]["steps"] == 337
    assert out[True]["rebuilds"] >= 2, "the window must contain in-graph rebuilds"
    assert_same(out[False], out[True], device, half)


def test_graph_overflow_halts_grows_and_matches_eager(device):
    """Particles that come together inside a graph overflow the list's capacity:
    the build halts the rest of the block, the host grows the list, nothing is dropped."""
    out = {}
    for graph in (False, True):
        model, state, solver, c, _ = scene(device, 0, graph, 3.0 * R, capacity=1)
        assert c.capacity == 1  # far apart: the first build needs no room
        # bring them to touching distance (no overlap) and demand a rebuild, as a large motion would
        g = (state.x.numpy() - R) / (3.0 * R)
        state.x.assign((g * 2.0 * R * 1.0005 + R).astype(np.float32))
        c.rebuild_flag.fill_(1)
        grow0 = c.grow_count
        solver.advance(state, c, None, 60)
        assert c.grow_count > grow0 and c.capacity >= 6
        out[graph] = snapshot(model, state, c)
    assert out[True]["steps"] == 60
    assert int(out[True]["t"][0] / 2e-5 + 0.5) == 60
    assert_same(out[False], out[True], device)


@pytest.mark.parametrize("half", [0, 1])
def test_slot_storage_orders_agree_bitwise_and_checkpoint_between_them(device, half):
    """Slot-major storage (CUDA's default: thread i reads word k*N + i) and
    particle-major (the CPU's: i*K + k) hold the same lists and visit each
    particle's neighbours in the same order, so the dynamics are identical;
    a checkpoint written from one restores into the other."""
    from dem_warp import checkpoint
    spacing = 2.0 * R * 0.9995
    out = {}
    for sm in (False, True):
        model, state, solver, c, bonds = scene(device, half, True, spacing, capacity=2, slot_major=sm)
        assert c.slot_major == sm and c.grow_count >= 1  # grown from 2 slots: the storage order follows
        solver.advance(state, c, bonds, 200)
        out[sm] = snapshot(model, state, c), checkpoint.collect(state, c, bonds), solver, c
    assert out[True][0]["rebuilds"] >= 2  # the first build and at least one inside the graph
    assert_same(out[False][0], out[True][0], device, half)
    for k in ("nbr_count", "nbr_index", "nbr_shear") if device == "cpu" or half == 0 else ("nbr_count", "nbr_index"):  # checkpoints are particle-major whatever the storage
        np.testing.assert_array_equal(out[False][1][k], out[True][1][k], err_msg=k)
    for src, dst in ((True, False), (False, True)):
        c2 = checkpoint.restore_contacts(out[dst][2], out[src][1])
        assert c2.slot_major == dst
        for a, b in zip(c2.numpy_lists(), out[src][3].numpy_lists()):
            np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("threads", [None, 2])
def test_compact_and_padded_lists_agree_bitwise_and_checkpoint_between_them(device, threads):
    """The compact list (each particle's used slots right after the previous particle's: the CPU's default)
    and the padded one (K slots a particle) hold the same neighbours in the same order, so every bit of the
    motion is the same -- through in-graph rebuilds, a list grown from 2 slots and (CPU) the threaded slab
    step's eager builds; a checkpoint of one restores into the other."""
    if threads and device != "cpu":
        pytest.skip("threads: a CPU option")
    from dem_warp import checkpoint
    out = {}
    for compact in (False, True):
        model, state, solver, c, bonds = scene(device, 1 if device == "cpu" else 0, True, 2.0 * R * 0.9995, capacity=2,
                                               slot_major=False, compact=compact, threads=threads)
        assert c.compact == compact and c.list.compact == int(compact) and c.grow_count >= 1
        solver.advance(state, c, bonds, 200)
        if compact:  # the packed rows: start[i + 1] = start[i] + count[i]
            cnt, start = c.list.count.numpy(), c.list.start.numpy()
            np.testing.assert_array_equal(np.diff(start), cnt)
            assert start[0] == 0 and start[-1] == cnt.sum() < cnt.size * c.capacity
        out[compact] = snapshot(model, state, c), checkpoint.collect(state, c, bonds), solver, c
    assert out[True][0]["rebuilds"] >= 2
    assert_same(out[False][0], out[True][0], device, 1 if device == "cpu" else 0)
    cnt = out[False][1]["nbr_count"]
    np.testing.assert_array_equal(cnt, out[True][1]["nbr_count"])
    used = np.arange(out[False][3].capacity)[None, :] < cnt[:, None]  # (a padded row's unused slots keep old ids)
    for k in ("nbr_index", "nbr_shear"):
        a, b = (np.asarray(out[m][1][k]).reshape(len(cnt), out[m][3].capacity, -1) for m in (False, True))
        np.testing.assert_array_equal(a[used], b[used], err_msg=k)
    for src, dst in ((True, False), (False, True)):
        c2 = checkpoint.restore_contacts(out[dst][2], out[src][1])
        assert c2.compact == dst
        (ca, ia, sa), (cb, ib, sb) = c2.numpy_lists(), out[src][3].numpy_lists()
        np.testing.assert_array_equal(ca, cb)
        np.testing.assert_array_equal(ia[used], ib[used])
        np.testing.assert_array_equal(sa[used], sb[used])


def test_compact_by_default_on_the_cpu_from_compact_min(device, monkeypatch):
    """The default (Solver.compact None): compact on the CPU's particle-major slots from COMPACT_MIN particles,
    padded below and on CUDA's slot-major slots."""
    from dem_warp import contacts
    for least, want in ((10 ** 9, False), (1, device == "cpu")):
        monkeypatch.setattr(contacts, "COMPACT_MIN", least)
        c = scene(device, 0, False, 3.0 * R)[3]
        assert c.compact == want and c.list.compact == int(want)


def test_failed_capture_falls_back_to_steps(device, monkeypatch):
    """Where a graph cannot be captured (a driver without conditional nodes), advance() warns and steps."""

    class Broken:
        def __init__(self, *a, **k):
            pass

        def __enter__(self):
            raise RuntimeError("conditional graph nodes unsupported")

        def __exit__(self, *a):
            return False

    fallback_matches_eager(device, monkeypatch, "ScopedCapture", Broken, "stepping without graphs", 40)


def fallback_matches_eager(device, monkeypatch, name, replacement, match, steps):
    """advance() with warp.<name> replaced warns (match), turns graphs off and
    ends where the eager steps do."""
    import warp as wp
    out = {}
    for graph in (False, True):
        model, state, solver, c, bonds = scene(device, 0, graph, 2.0 * R * 0.9995)
        if graph:
            monkeypatch.setattr(wp, name, replacement)
            with pytest.warns(RuntimeWarning, match=match):
                solver.advance(state, c, bonds, steps)
            assert solver.graph is False
        else:
            solver.advance(state, c, bonds, steps)
        out[graph] = snapshot(model, state, c)
    assert out[True]["steps"] == steps
    assert_same(out[False], out[True], device)


def test_graph_that_fails_to_instantiate_falls_back_to_steps(device, monkeypatch):
    """CUDA instantiates a captured graph at its first launch; a driver that refuses
    (wp_cuda_graph_create_exec: invalid argument) must not crash advance():
    it warns, counts the steps already done and steps the rest."""
    import warp as wp
    real = wp.capture_launch
    calls = {"n": 0}

    def flaky(graph, *a, **k):
        calls["n"] += 1
        if calls["n"] == 3:  # after two blocks ran: the next graph will not instantiate
            raise RuntimeError("Graph creation error: invalid argument")
        return real(graph, *a, **k)

    fallback_matches_eager(device, monkeypatch, "capture_launch", flaky, "graph launch failed", 75)  # 3 graphs of 20 + 15
    assert calls["n"] == 3


@pytest.mark.parametrize("graph", [False, True])
def test_wall_force_holds_the_last_steps_force_after_rebuild_steps(device, graph):
    """walls.force is the force of the last step, also after a step that ends with
    a neighbour-list rebuild (which once zeroed it): sampled every step over a
    stretch with rebuilds, it equals that step's impulse increment / dt.
    Both are float32 sums of the same contact forces (the impulse of F dt):
    tolerance ~ contacts x eps x |F| (atomics on CUDA sum in another order)."""
    model, state, solver, c, bonds = scene(device, 0, graph, 2.0 * R * 0.9995)
    wd = model.wall_data
    solver.advance(state, c, bonds, 300)  # the lattice falls onto the floor
    r0 = c.rebuild_count
    rebuild_steps = 0
    n = model.particle_count
    for _ in range(300):
        wd.impulse.zero_()  # so that the impulse after the step is that step's sum of F dt alone
        before = c.rebuild_count
        solver.advance(state, c, bonds, 1)
        f = wd.force.numpy().astype(np.float64)  # every wall [W, 3]
        df = wd.impulse.numpy().astype(np.float64) / solver.dt
        rebuild_steps += c.rebuild_count > before and np.abs(df).max() > 0.0  # a rebuild step under load
        scale = max(np.abs(f).max(), 1e-6)
        np.testing.assert_allclose(f, df, rtol=0, atol=n * F32_EPS * scale)
    assert c.rebuild_count - r0 >= 2 and rebuild_steps >= 2
