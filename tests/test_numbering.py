"""The solver's particle numbering (ModelBuilder.finalize's order, model.particle_numbering): a bed given in
any order is renumbered by its cells, every id a user reads or writes stays the caller's (State.read/write,
Model.to_caller/to_solver, Bonds.caller_pairs, checkpoints' particle_id), and the physics does not depend on
the order the caller gave (issue 39)."""
import numpy as np
import pytest

import dem_warp as dw
from dem_warp import checkpoint, geometry
from dem_warp.errors import ConfigError, OutputError
from dem_warp.model import particle_numbering

from helpers import builder

R = 0.002
SOIL = (2600.0, 9.6e6, 0.27)


def _cloud(n=300, seed=0):
    """A loose bed in a 4 cm box: jittered lattice of spacing 2.1 R, radii 0.9-1.1 R (no overlaps)."""
    rng = np.random.default_rng(seed)
    side = int(np.ceil(n ** (1 / 3)))
    g = np.stack(np.meshgrid(*[np.arange(side)] * 3, indexing="ij"), -1).reshape(-1, 3)[:n]
    x = g * 2.3 * R + 1.2 * R + rng.uniform(-0.05 * R, 0.05 * R, g.shape)
    r = R * rng.uniform(0.9, 1.1, n)
    return x, r


def _model(x, r, device, order="cells", velocity=None):
    b = builder({"soil": SOIL, "wall": (1000.0, 1e8, 0.4)}, {("soil", "soil"): (0.25, 0.42, 0.14),
                                                              ("soil", "wall"): (0.34, 0.23, 0.07)},
                gravity=(0.0, 0.0, -9.81))
    b.add_particles(x, r, "soil", velocity=velocity)
    hi = x.max(0) + 2 * R
    for name, (v, t) in geometry.open_box_plates([0, 0, 0], list(hi)).items():
        b.add_wall(dw.Wall(name, v, t, "wall"))
    return b.finalize(device, order=order)


def _run(model, steps, bonded):
    solver = dw.Solver(model, dt=2e-5)
    state = model.state()
    c = solver.contacts(state)
    bonds = dw.Bonds.form(model, state, c, dw.bond_params(5e8, 5e8, 1e5, 1e5, 0.8 * R),
                          contact_radius=1.05 * model.radius_np) \
        if bonded else None
    solver.advance(state, c, bonds, steps)
    return solver, state, c, bonds


def test_numbering_is_a_function_of_the_positions():
    """particle_numbering(x[p]) lists the same positions in the same order as particle_numbering(x), for any
    permutation p: x[num(x)] == x[p][num(x[p])] -- here with ~4 points in a cell of 2 R_max, so the order
    within a cell (by position, not by the order given) is what is checked; "given" is the identity; a bad
    order is refused by name."""
    rng = np.random.default_rng(0)
    x, r = rng.uniform(0.0, 10 * R, (500, 3)), np.full(500, R)  # 125 cells of 2 R: ~4 points each
    p = rng.permutation(len(x))
    for order in ("cells", "morton", "layers"):
        a, b = particle_numbering(x, r, order), particle_numbering(x[p], r[p], order)
        assert np.array_equal(np.sort(a), np.arange(len(x)))
        assert np.array_equal(x[a], x[p][b])
    assert np.array_equal(particle_numbering(x, r, "given"), np.arange(len(x)))
    with pytest.raises(ConfigError, match="finalize.order"):
        particle_numbering(x, r, "hilbert")


@pytest.mark.parametrize("order", ["cells", "layers"])
def test_the_numbering_makes_each_slab_one_run_of_indices(order):
    """The "cells" and "layers" numberings take their slowest axis in layers of broadphase.default_slab_width
    from the lowest position -- the threaded step's slabs at the default skin (contacts.slabs) -- so every slab
    of a bed given in random order holds consecutive indices: the schedule's particles in slab order are the
    identity (slab-wise memory order; BENCHMARKS.md 'The numbering's layers are the slabs').  Morton's curve
    does not, nor a numbering in layers of 2 R_max (the cells' size)."""
    from dem_warp.broadphase import spatial_order
    x, r = _cloud(1000, seed=4)
    x = x * np.array([3.0, 1.0, 1.0])  # longest along x
    p = np.random.default_rng(1).permutation(len(x))
    for numbering, runs in ((order, True), ("morton", False)):
        model = _model(x[p], r[p], "cpu", order=numbering)
        solver = dw.Solver(model, dt=2e-5, threads=2)
        c = solver.contacts(model.state())
        sch = solver.slab_step.schedule(c, solver._no_bonds, solver.probes)[0]
        assert sch.slab_count >= 8 and c.slab_axis == 0
        assert np.array_equal(sch.by_slab, np.arange(model.particle_count)) == runs, numbering
        solver.slab_step.close()
    cells = spatial_order(x, 2.0 * r.max(), "cells")  # layers of the cells' size: slabs straddle them
    sl = np.floor((x[cells, 0] - x[:, 0].min()) / dw.contacts.slab_width(model, solver.skin)).astype(int)
    assert np.any(np.diff(sl) < 0)


def test_reads_and_writes_take_the_callers_ids(device):
    """A shuffled bed is renumbered (particle_id a permutation, not the identity), yet State.read gives the
    positions as given (float32 of them, bit for bit), to_caller(to_solver(a)) == a, and State.write puts
    row i of a caller's array on the particle add_particles gave id i (the solver's row solver_index[i])."""
    x, r = _cloud()
    x = x[np.random.default_rng(2).permutation(len(x))]
    model = _model(x, r, device)
    assert model.renumbered and np.array_equal(np.sort(model.particle_id), np.arange(len(x)))
    state = model.state()
    assert np.array_equal(state.read("x"), x.astype(np.float32))
    a = np.arange(3.0 * len(x)).reshape(-1, 3)
    assert np.array_equal(model.to_caller(model.to_solver(a)), a)
    assert np.array_equal(model.to_caller(model.radius_np), r)
    f = np.random.default_rng(3).normal(size=(len(x), 3)).astype(np.float32)
    state.write("f_ext", f)
    assert np.array_equal(state.f_ext.numpy()[model.solver_index], f)
    assert np.array_equal(state.read("f_ext"), f)
    with pytest.raises(ConfigError, match="State field"):
        state.read("spin")
    with pytest.raises(ConfigError, match="f_ext"):
        state.write("f_ext", f[:-1])
    given = _model(x, r, device, order="given")
    gs = given.state()
    assert not given.renumbered and np.array_equal(gs.x.numpy(), x.astype(np.float32))
    gs.read("x")[:] = 0.0  # a read is a copy, renumbered or not: writing into it leaves the state alone
    assert np.array_equal(gs.read("x"), x.astype(np.float32))


@pytest.mark.parametrize("bonded", [False, True])
def test_the_order_given_does_not_change_the_physics(device, bonded):
    """The same bed given in two orders gives bit for bit the same run, read in the caller's ids: after 150
    steps of settling (contacts, walls, gravity; bonds) x_B[i] == x_A[p[i]] for the bed B = A[p] -- the solver's
    rows are the same (the numbering depends on the positions alone), so every float sum is too; the bonds
    are the same pairs of particles."""
    x, r = _cloud(seed=4)
    v = np.random.default_rng(5).normal(0.0, 0.02, x.shape)
    p = np.random.default_rng(6).permutation(len(x))
    ma, mb = _model(x, r, device, velocity=v), _model(x[p], r[p], device, velocity=v[p])
    _, sa, _, ba = _run(ma, 150, bonded)
    _, sb, _, bb = _run(mb, 150, bonded)
    for name in ("x", "v", "omega", "f"):
        assert np.array_equal(sb.read(name), sa.read(name)[p]), name
    if bonded:
        assert ba.count > 0
        pa = {tuple(sorted(q)) for q in ba.caller_pairs().tolist()}
        pb = {tuple(sorted(p[q].tolist())) for q in bb.caller_pairs()}
        assert pa == pb


def test_renumbered_against_given_one_step(device):
    """The renumbered bed against the same bed in the caller's numbering (finalize order "given"), packed so
    that every particle presses on its neighbours (spacing 1.96 R, radii 0.99-1.0 R: overlaps of 2-5 % of R): after one step each
    particle's force agrees to the rounding of a float32 sum taken in another order, |dF_i| <= n eps sum|terms|
    (n <= 32 terms: neighbours, walls, gravity), sum|terms| <= load_i + m_i g (state.load: the contact-force
    magnitudes); a particle read under another's id would differ by its whole force."""
    rng = np.random.default_rng(7)
    g = np.stack(np.meshgrid(*[np.arange(7)] * 3, indexing="ij"), -1).reshape(-1, 3)
    x = g * 1.96 * R + 1.05 * R + rng.uniform(-0.005 * R, 0.005 * R, g.shape)
    r = R * rng.uniform(0.99, 1.0, len(g))
    p = rng.permutation(len(x))
    x, r = x[p], r[p]
    _, s1, _, _ = _run(_model(x, r, device), 1, False)
    m2 = _model(x, r, device, order="given")
    _, s2, _, _ = _run(m2, 1, False)
    f1, f2 = s1.read("f").astype(np.float64), s2.f.numpy().astype(np.float64)
    load = s2.load.numpy().astype(np.float64)
    assert np.all(load > 0.0)  # every particle in contact
    eps = float(np.finfo(np.float32).eps)
    bound = 32 * eps * (load + m2.mass_np * 9.81)
    assert np.all(np.abs(f1 - f2).max(1) <= bound)


def test_checkpoint_carries_the_callers_ids(tmp_path):
    """A renumbered model's checkpoint carries particle_id; it resumes bit for bit on a model built the same
    way, and a model numbered otherwise ("given") refuses it by the file's name."""
    x, r = _cloud(seed=9)
    x = x[np.random.default_rng(10).permutation(len(x))]
    model = _model(x, r, "cpu")
    solver, state, c, bonds = _run(model, 40, True)
    path = tmp_path / "state.nc"
    checkpoint.save(path, state, c, bonds)
    arrays, _ = checkpoint.load(path)
    assert np.array_equal(arrays["particle_id"], model.particle_id)
    solver.advance(state, c, bonds, 30)
    m2 = _model(x, r, "cpu")
    s2 = checkpoint.restore_state(m2, arrays, path)
    sol2 = dw.Solver(m2, dt=2e-5)
    c2 = checkpoint.restore_contacts(sol2, arrays)
    b2 = checkpoint.restore_bonds(m2, arrays, bonds.params)
    sol2.advance(s2, c2, b2, 30)
    assert np.array_equal(s2.read("x"), state.read("x"))
    with pytest.raises(OutputError, match="state.nc"):
        checkpoint.restore_state(_model(x, r, "cpu", order="given"), arrays, path)
