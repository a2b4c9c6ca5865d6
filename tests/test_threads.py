"""Threaded CPU steps (Solver(threads=N)): bit-identical for any number of threads, race-free by layout."""
import numpy as np
import pytest

import dem_warp as dw
from dem_warp import geometry
from dem_warp import kernels as K

from helpers import builder

SOFT = (2600.0, 1.0e7, 0.3)
R = 0.004


def scene(threads, half=None, steps=300, layout="slab", changes=(), reuse=True, far_bond=False, load=False):
    """A jittered lattice over an oscillating floor in a box, bonds in the lowest layer, two probes; runs
    ``steps`` steps (several neighbour-list rebuilds; each of ``changes``, f(solver), at equal intervals
    between) and returns the state and the readings.  ``reuse``: the slab step's SlabStep.reuse_launches;
    ``far_bond``: one more bond, corner to corner of the lattice (ends many slabs apart); ``load``: state.load
    among the results."""
    b = builder({"s": SOFT, "w": SOFT}, {("s", "s"): (0.4, 0.4, 0.1), ("s", "w"): (0.5, 0.3, 0.05)},
                gravity=(0.0, 0.0, -9.81))
    g = np.stack(np.meshgrid(np.arange(6), np.arange(6), np.arange(8), indexing="ij"), -1).reshape(-1, 3)
    rng = np.random.default_rng(7)
    spacing = 2.0 * R * 0.9995
    x = g * spacing + R + rng.uniform(0, 0.05 * R, g.shape)
    b.add_particles(x, R, "s", velocity=rng.normal(0.0, 0.25, g.shape))
    side = 6 * spacing + 2 * R
    for name, (v, t) in geometry.open_box_plates([0, 0, -0.0005], [side, side, 0.2]).items():
        motion = dw.Motion(kind="sine", amplitude=0.0005, direction=(0, 0, 1), frequency=40.0) if name == "floor" else dw.Motion()
        b.add_wall(dw.Wall(name, v, t, "w", motion=motion, sense_normal=(0, 0, 1) if name == "floor" else None,
                           sense_area=side * side if name == "floor" else 0.0))
    model = b.finalize("cpu")
    probes = K.make_probes([[side / 2, side / 2, 0.01], [side / 2, side / 2, 0.03]], 0.008, model.particle_count, "cpu")
    solver = dw.Solver(model, dt=2e-5, probes=probes, threads=threads, **({"layout": layout} if threads else {}))
    if half is not None:
        solver.half = half
    if threads:
        solver.slab_step.reuse_launches = reuse
    state = model.state()
    c = solver.contacts(state)
    bonds = dw.Bonds.form(model, state, c, dw.bond_params(5e8, 5e8, 1e5, 1e5, 0.8 * R), contact_radius=1.05 * R)
    keep = np.isin(bonds.pairs, np.nonzero(g[:, 2] == 0)[0]).all(1)
    pairs = bonds.pairs[keep]
    if far_bond:
        pairs = np.vstack([pairs, [[0, len(g) - 1]]])
    bonds = dw.Bonds(model, pairs, bonds.params)
    r0 = c.rebuild_count
    changes = list(changes)
    cut = np.linspace(0, steps, len(changes) + 2).astype(int)
    for k in range(len(changes) + 1):
        if k:
            changes[k - 1](solver)
        solver.advance(state, c, bonds, int(cut[k + 1] - cut[k]))
    wd = model.wall_data
    if threads:
        sch, plan = solver.slab_step.plan(solver, state, c, bonds, solver._no_halt, solver._steps_dev)
        assert (sch.far[1] > sch.far[0]) == far_bond and bool(plan["integrate"]) == far_bond
    return {"x": state.x.numpy(), "v": state.v.numpy(), "w": state.omega.numpy(), "f": state.f.numpy(),
            "t": state.time.numpy(), "wall_force": wd.force.numpy(), "wall_impulse": wd.impulse.numpy(),
            "face_impulse": wd.face_impulse.numpy(), "probe": probes.moment_impulse.numpy(),
            "bond_fn": bonds.data.fn.numpy(), "intact": bonds.intact(), "rebuilds": c.rebuild_count - r0,
            "pairs": c.pairs(), **({"load": state.load.numpy()} if load else {})}


def test_any_thread_count_gives_the_same_bits():
    """threads = 1, 2 and 3: every array bit for bit -- particles, wall and probe sums, bonds -- over 300
    steps with bonds, moving walls, probes and neighbour-list rebuilds, in the slab layout (the one threaded
    layout; the full-list and reaction-buffer layouts this test also covered were removed on 2026-12-23).  A
    race (two threads writing one particle, or one wall's sum) would show as differing last bits."""
    ref = scene(1)
    assert ref["rebuilds"] >= 2 and np.abs(ref["probe"]).max() > 0 and np.abs(ref["wall_impulse"]).max() > 0
    for threads in (2, 3):
        out = scene(threads)
        for k in ref:
            np.testing.assert_array_equal(np.asarray(out[k]), np.asarray(ref[k]), err_msg=f"{k}, threads={threads}")


def test_blocks_of_slabs_give_the_same_bits_on_any_thread_count(monkeypatch):
    """Slabs in blocks of two (slabs.block_size made to give 2 on this small bed): threads = 1, 2 and 3 agree
    bit for bit over 300 steps, as in blocks of one; the blocks change the order of additions (each block's
    rows in index order), so their bits are not those of blocks of one."""
    from dem_warp import slabs
    assert slabs.block_size(31) == 1 and slabs.block_size(103) == 6 and slabs.block_size(1000) == slabs.BLOCK_MAX
    one = scene(1)
    monkeypatch.setattr(slabs, "block_size", lambda n_slabs: 2)
    ref = scene(1)
    for threads in (2, 3):
        out = scene(threads)
        for k in ref:
            np.testing.assert_array_equal(np.asarray(out[k]), np.asarray(ref[k]), err_msg=f"{k}, threads={threads}")
    assert not np.array_equal(ref["v"], one["v"])  # the blocks took effect


def test_slab_step_with_a_far_bond_gives_the_same_bits_on_any_thread_count():
    """A bond whose ends lie many slabs apart runs alone after the threads' runs, so the slab step then
    integrates in a stage of its own (by index ranges) instead of at the end of each run: 1, 2 and 3 threads agree to
    the bit over 300 steps."""
    assert np.abs(scene(1, layout="slab", far_bond=True, steps=3)["bond_fn"][-1]) > 0  # the far bond acts
    ref = scene(1, layout="slab", far_bond=True)
    for threads in (2, 3):
        out = scene(threads, layout="slab", far_bond=True)
        for k in ref:
            np.testing.assert_array_equal(np.asarray(out[k]), np.asarray(ref[k]), err_msg=f"{k}, threads={threads}")


def test_slab_integration_follows_completed_slabs():
    """The slab schedule's integration and zeroing ranges (dem_warp.slabs): contiguous in slab order, in
    thread order, covering every particle once; every slab u that thread t integrates is complete when t's run
    ends and read by nobody after: the odd one of u - 1, u (u = 0: slab 1) is t's own, and the even one beside
    it is t's or belongs to a thread t waits for; and t zeroes the slabs the even work of its own adds to
    first.  Random beds of 1 to 30 slabs in blocks of 1 to 3 (the schedule's units), on 1 to 5 threads,
    weighted by random rows."""
    from dem_warp.slabs import schedule
    rng = np.random.default_rng(11)
    for _ in range(200):
        n_slab, threads = int(rng.integers(1, 31)), int(rng.integers(1, 6))
        slab = rng.integers(0, n_slab, int(rng.integers(n_slab, 40 * n_slab)))
        slab[:n_slab] = np.arange(n_slab)  # every slab in use
        blk = int(rng.integers(1, 4))
        s = schedule(slab, None, threads, rng.integers(0, 9, len(slab)), block=blk)
        slab = slab // blk  # the schedule's units are blocks of blk slabs
        n_slab = int(slab.max()) + 1
        for ranges in (s.integrate, s.zero):  # contiguous, in thread order, every particle once
            assert ranges[0][0] == 0 and ranges[-1][1] == len(slab)
            assert all(a[1] == b[0] for a, b in zip(ranges, ranges[1:]))
        np.testing.assert_array_equal(np.sort(s.by_slab), np.arange(len(slab)))
        assert np.all(np.diff(slab[s.by_slab]) >= 0)
        assert np.all(np.diff(s.owner) >= 0) and len(s.owner) == n_slab  # contiguous runs
        for t, (lo, hi) in enumerate(s.integrate):
            for u in set(slab[s.by_slab[lo:hi]].tolist()):
                odd = u if u % 2 else (u - 1 if u else min(1, n_slab - 1))
                assert s.owner[odd] == t, (n_slab, threads, t, u)
                even = u if u % 2 == 0 else u - 1  # the even one of u - 1, u
                assert s.owner[even] == t or s.owner[even] in s.waits[t], (n_slab, threads, t, u)
        for t, (lo, hi) in enumerate(s.zero):  # slab u zeroed by the thread whose (even) work adds to it first
            for u in set(slab[s.by_slab[lo:hi]].tolist()):
                assert s.owner[u - u % 2] == t, (n_slab, threads, t, u)


def test_slab_layout_equals_the_serial_half_list_step_to_rounding():
    """The slab layout holds the same pairs as the serial half list (each once, some in the other particle's
    row) and adds the same terms in another order: after 2 steps forces within 16 eps max|f|, velocities
    within 8 eps max|v| (a few float32 additions of ~eps each), the pair set exactly.  (Later, a contact that
    opens or closes on one side of a rounding turns ulps into forces: this bed of nearly touching particles
    diverges from step 5 on, as any two summation orders do.)"""
    thr = scene(2, steps=2, layout="slab")
    ser = scene(None, half=1, steps=2)
    key = lambda p: set(map(tuple, np.sort(np.asarray(p), axis=1)))
    assert key(thr["pairs"]) == key(ser["pairs"]) and len(thr["pairs"]) == len(ser["pairs"])
    eps = 1.2e-7
    for k, m in (("f", 16), ("v", 8), ("w", 8), ("x", 2)):
        a, b = np.asarray(thr[k], float), np.asarray(ser[k], float)
        np.testing.assert_allclose(a, b, rtol=0, atol=m * eps * np.abs(b).max(), err_msg=k)
    assert not np.array_equal(thr["f"], ser["f"])  # another order of additions: the comparison is not trivial


def test_slab_step_replaying_its_recorded_launches_equals_launches_packed_afresh_each_step():
    """The slab step records its launches once and replays them until a build, the bonds, dt, damping or the
    contact switch change (SlabStep.plan); recording them afresh every step (reuse_launches = False: the
    arguments an eager launch packs) gives the same bits over 300 steps with rebuilds, bonds, a moving floor
    and probes, with damping, then the contact switch changed on the way."""
    def damp(solver):
        solver.damping = 0.3

    def switch(solver):
        solver.contact_while_bonded = False
    replay = scene(2, layout="slab", changes=(damp, switch))
    fresh = scene(2, layout="slab", changes=(damp, switch), reuse=False)
    plain = scene(2, layout="slab")
    assert replay["rebuilds"] >= 2
    for k in ("x", "v", "w", "f", "wall_force", "wall_impulse", "face_impulse", "probe", "bond_fn"):
        np.testing.assert_array_equal(np.asarray(replay[k]), np.asarray(fresh[k]), err_msg=k)
    assert not np.array_equal(replay["v"], plain["v"])  # the change took effect in the replayed run too


def _slab_bed(threads, reverse=False):
    b = builder({"s": SOFT}, {("s", "s"): (0.4, 0.4, 0.1)})
    rng = np.random.default_rng(3)
    g = np.stack(np.meshgrid(np.arange(20), np.arange(4), np.arange(4), indexing="ij"), -1).reshape(-1, 3)
    if reverse:  # numbered against x: within a slab a higher index may lie lower
        g[:, 0] = 19 - g[:, 0]
    b.add_particles(g * 2.0 * R * 0.999 + rng.uniform(0, 0.02 * R, g.shape), R, "s")
    model = b.finalize("cpu")
    solver = dw.Solver(model, dt=2e-5, threads=threads, layout="slab")
    state = model.state()
    c = solver.contacts(state)
    bonds = dw.Bonds.form(model, state, c, dw.bond_params(5e8, 5e8, 1e5, 1e5, 0.8 * R), contact_radius=1.05 * R)
    return model, state, solver, c, bonds


def _races(s, entries, bond_pairs):
    """Pairs of segments of two threads that may run at once (no wait orders them) and touch one particle:
    forces written (or zeroed) by both, or a particle one thread integrates (moves) while the other's segment
    writes it (each segment reads the positions of the particles it writes).  A run is its zeroing (segment
    0), its even, inner and boundary segments (1-3), then its integration (4); thread t's boundary segment and
    integration come after the zeroing and even segment of every thread in s.waits[t].  Returns (t, k, u, m)
    for each clash."""
    from dem_warp.slabs import writes
    w = writes(s, entries, bond_pairs)
    runs = [[set(s.by_slab[slice(*s.zero[t])].tolist())] + w[t] + [set(s.by_slab[slice(*s.integrate[t])].tolist())]
            for t in range(len(w))]

    def ordered(t, k, u, m):  # u's segment m ends before t's segment k starts
        return k >= 3 and m <= 1 and u in s.waits[t]
    clashes = []
    for t in range(len(runs)):
        for u in range(t + 1, len(runs)):
            for k, mine in enumerate(runs[t]):
                for m, theirs in enumerate(runs[u]):
                    if (k, m) in ((0, 0), (4, 4)):
                        continue  # two zeroings, two integrations: disjoint ranges (the test above)
                    if not (ordered(t, k, u, m) or ordered(u, m, t, k)) and mine & theirs:
                        clashes.append((t, k, u, m))
    return clashes


def test_slab_schedule_never_lets_two_threads_write_one_particle():
    """The slab schedule (dem_warp.slabs): two segments of different threads that may run at once never touch
    one particle -- forces written by both, or a particle one thread integrates (moves) while the other reads
    or writes it -- for 1 to 4 threads in blocks of one slab, 1 to 2 in blocks of two and three; every
    particle and bond is scheduled once.  The check itself fails for a schedule made with slabs narrower than
    the search radius (pairs then span three slabs) in blocks of one."""
    from dem_warp.slabs import schedule
    model, state, solver, c, bonds = _slab_bed(2)
    cnt, idx, _ = c.numpy_lists()
    entries = np.array([(i, idx[i, k]) for i in range(len(cnt)) for k in range(cnt[i])])
    assert len(entries) > 100 and bonds.count > 100
    slab = c.slab.numpy()
    assert slab.max() >= 7 and c.slab_axis == 0  # the 20-particle axis, numbered x-major: coherent
    for block, counts in ((1, (1, 2, 3, 4)), (2, (1, 2)), (3, (1, 2))):
        for threads in counts:
            s = schedule(slab, bonds.pairs, threads, block=block)
            assert sorted(s.particles) == list(range(model.particle_count))
            assert sorted(s.bonds) == list(range(bonds.count))
            assert _races(s, entries, bonds.pairs) == [], (block, threads)
            assert threads == 1 or any(s.waits)  # the runs do meet
    narrow = np.floor(state.x.numpy()[:, 0] / (0.5 * c.slab_width)).astype(int)  # half-width slabs
    lower = (narrow[entries[:, 0]] < narrow[entries[:, 1]]) | ((narrow[entries[:, 0]] == narrow[entries[:, 1]])
                                                               & (entries[:, 0] < entries[:, 1]))
    oriented = np.where(lower[:, None], entries, entries[:, ::-1])  # the rows the narrow slabs would use
    assert _races(schedule(narrow, bonds.pairs, 3, block=1), oriented, bonds.pairs)  # what the check catches


def test_slab_schedule_balances_the_pairs_in_the_rows_when_given():
    """Eight slabs of 10 particles; the rows of slab 0 hold 40 pairs each, the others none.  By particles
    alone (each slab 10 x (1 + INTEGRATE_WEIGHT) units) the two runs are slabs 0-3 and 4-7; with the pairs
    counted (slab 0: 414 units of 512) thread 0 takes slab 0 alone, the cut nearest half the work."""
    from dem_warp.slabs import schedule
    slab = np.repeat(np.arange(8), 10)
    rows = np.where(slab == 0, 40, 0)
    plain, weighted = schedule(slab, None, 2), schedule(slab, None, 2, rows)
    assert plain.owner.tolist() == [0, 0, 0, 0, 1, 1, 1, 1]
    assert weighted.owner.tolist() == [0, 1, 1, 1, 1, 1, 1, 1]
    sizes = lambda s: [sum(hi - lo for (lo, hi), _ in row) for row in s.segments]
    assert sizes(plain) == [40, 40] and sizes(weighted) == [10, 70]
    assert sorted(weighted.particles) == list(range(80))
    assert plain.waits == [[1], []] and weighted.waits == [[], [0]]  # slab 3 waits for slab 4; slab 1 for 0


def test_slab_layout_resumes_from_a_checkpoint_bit_for_bit(tmp_path):
    """A checkpoint written by the slab layout and restored into it (slabs numbered again from the build's
    positions) continues bit for bit; one restored into the serial half list continues to rounding."""
    from dem_warp import checkpoint
    model, state, solver, c, bonds = _slab_bed(2)
    state.write("v", np.random.default_rng(1).normal(0, 1.0, (model.particle_count, 3)))
    solver.advance(state, c, bonds, 50)
    path = tmp_path / "ck.nc"
    checkpoint.save(path, state, c, bonds)
    r0 = c.rebuild_count
    solver.advance(state, c, bonds, 50)
    assert c.rebuild_count >= r0 + 2  # builds after the restore: slabs renumbered, pairs turned round
    arrays, _ = checkpoint.load(path)
    s2 = checkpoint.restore_state(model, arrays)
    c2 = checkpoint.restore_contacts(solver, arrays)
    b2 = checkpoint.restore_bonds(model, arrays, bonds.params)
    solver.advance(s2, c2, b2, 50)
    assert c2.pairs().tolist() == c.pairs().tolist()
    np.testing.assert_array_equal(s2.x.numpy(), state.x.numpy())
    np.testing.assert_array_equal(s2.v.numpy(), state.v.numpy())
    serial = dw.Solver(model, dt=2e-5)
    c3 = checkpoint.restore_contacts(serial, arrays)
    assert c3.half == 1 and (c3.numpy_lists()[1][np.arange(c3.capacity)[None, :] < c3.numpy_lists()[0][:, None]]
                             > np.repeat(np.arange(model.particle_count), c3.numpy_lists()[0])).all()


def test_threads_are_a_cpu_option_with_valid_counts():
    from dem_warp.errors import ConfigError
    b = builder({"s": SOFT}, {("s", "s"): (0.4, 0.4, 0.1)})
    b.add_particles([[0.0, 0.0, 0.0]], R, "s")
    model = b.finalize("cpu")
    with pytest.raises(ConfigError, match="threads"):
        dw.Solver(model, dt=1e-6, threads=-1)
    assert dw.Solver(model, dt=1e-6, threads=0).threads is None  # 0: the serial step
    for gone, threads in (("full", 2), ("half", 2), ("diagonal", 2), ("full", None)):  # the one threaded layout
        with pytest.raises(ConfigError, match="layout.*slab"):
            dw.Solver(model, dt=1e-6, threads=threads, layout=gone)


def test_fan_out_runs_task_zero_here_and_waits_for_every_task_before_raising():
    import threading
    import time
    b = builder({"s": SOFT}, {("s", "s"): (0.4, 0.4, 0.1)})
    b.add_particles([[0.0, 0.0, 0.0]], R, "s")
    solver = dw.Solver(b.finalize("cpu"), dt=1e-6, threads=3, layout="slab")
    where, done = {}, []

    def task(k):
        where[k] = threading.get_ident()
        if k == 1:
            raise ValueError("task 1 failed")
        time.sleep(0.05)  # task 2 still runs when task 1 has failed
        done.append(k)

    with pytest.raises(ValueError, match="task 1"):
        solver.slab_step.crew.fan_out(task, 3)
    here = threading.get_ident()
    assert where[0] == here and where[1] != here and where[2] != here  # 1 and 2 on the pool
    assert sorted(done) == [0, 2]  # both other tasks ended before the error came back


def test_a_failing_even_segment_comes_back_as_its_error_and_no_thread_waits_for_ever():
    """The slab step's threads wait for the even work of the threads beside them (Schedule.waits): when that
    work fails, its thread still signals it (the waiting thread goes on) and the step raises the error once
    every run has ended, instead of hanging.  A watchdog thread runs the step: it must end within 60 s."""
    import threading
    model, state, solver, c, bonds = _slab_bed(2)
    solver.advance(state, c, bonds, 2)
    sch, plan = solver.slab_step.plan(solver, state, c, bonds, solver._no_halt, solver._steps_dev)
    waiter = next(t for t, w in enumerate(sch.waits) if w)
    failing = sch.waits[waiter][0]

    def boom():  # a replay (kernels.replays) that fails
        raise RuntimeError(f"even segment of thread {failing} failed")
    plan["tasks"][failing][0] = [boom]
    out = {}

    def step():
        try:
            solver.slab_step.launch(solver, state, c, bonds, solver._no_halt, solver._steps_dev)
        except RuntimeError as e:
            out["error"] = str(e)
    watchdog = threading.Thread(target=step, daemon=True)
    watchdog.start()
    watchdog.join(60.0)
    assert not watchdog.is_alive(), "the step hung"
    assert out.get("error") == f"even segment of thread {failing} failed"
    solver.slab_step.crew.close()  # its worker ends now, not when collected during a later test


def test_auto_threads_step_big_beds_on_every_core_and_small_ones_serially(monkeypatch):
    """threads = "auto": below AUTO_THREADS_MIN_PARTICLES the serial step; at or above it every core the
    process may use, or $DEM_WARP_CORES (how the sweep's workers share a machine) -- in the slab layout."""
    import os

    from dem_warp import solver as S
    b = builder({"s": SOFT}, {("s", "s"): (0.4, 0.4, 0.1)})
    b.add_particles(np.stack([np.arange(10) * 3 * R, np.zeros(10), np.zeros(10)], 1), R, "s")
    model = b.finalize("cpu")
    assert dw.Solver(model, dt=1e-6, threads="auto").threads is None
    monkeypatch.setattr(S, "AUTO_THREADS_MIN_PARTICLES", 10)
    monkeypatch.delenv("DEM_WARP_CORES", raising=False)
    s = dw.Solver(model, dt=1e-6, threads="auto")
    assert s.threads == len(os.sched_getaffinity(0)) and s.layout == "slab"
    monkeypatch.setenv("DEM_WARP_CORES", "3")
    assert dw.Solver(model, dt=1e-6, threads="auto").threads == 3
    from dem_warp.errors import ConfigError
    for bad in ("two", "0"):  # a bad value: one line naming the variable, not a traceback from int()
        monkeypatch.setenv("DEM_WARP_CORES", bad)
        with pytest.raises(ConfigError, match="DEM_WARP_CORES"):
            dw.Solver(model, dt=1e-6, threads="auto")


def test_cli_threads_takes_auto_a_count_or_zero():
    import argparse

    from dem_warp.cli import _threads
    assert _threads("auto") == "auto" and _threads("0") == 0 and _threads("4") == 4
    for bad in ("-1", "two"):
        with pytest.raises(argparse.ArgumentTypeError, match="--threads"):
            _threads(bad)


def test_runs_with_threads_from_the_cli_give_the_same_bits(tiny_prepared, tmp_path):
    """`dem-warp run --threads N` (the tiny scene, its sensor inserted): the run files of 1 and 2 threads
    hold the same numbers bit for bit."""
    import xarray as xr

    from dem_warp.cli import main
    from scenes import QUICKSTART, TINY
    tmp, cfg, _ = tiny_prepared
    outs = []
    for n in (1, 2):
        out = tmp_path / f"t{n}.nc"
        argv = ["run", str(QUICKSTART), "--device", "cpu", "--no-progress", "--threads", str(n), "--out", str(out)]
        for s in TINY + [f"output.prepared_dir='{tmp}/prepared'", "time.duration=0.05", "output.snapshot_cycle=-1"]:
            argv += ["--set", s]
        assert main(argv) == 0
        outs.append(xr.open_dataset(out))
    for k in outs[0].data_vars:
        np.testing.assert_array_equal(outs[0][k].values, outs[1][k].values, err_msg=k)


def test_slab_build_carries_the_history_of_a_pair_turned_round():
    """A contact whose particles swap slabs between two builds moves from one's row to the other's; the
    build finds its tangential history in the old row and negates it (xi_ji = -xi_ij), as the full list's
    two directions hold it."""
    b = builder({"s": SOFT}, {("s", "s"): (0.4, 0.4, 0.1)})
    b.add_particles([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]], R, "s")
    model = b.finalize("cpu")
    solver = dw.Solver(model, dt=1e-6, threads=2, layout="slab")
    state = model.state()
    c = solver.contacts(state)
    w = c.slab_width
    edge = 10 * w  # a slab boundary; particle 2 far below fixes slab 0

    def place(xa, xb):
        state.x.assign(np.array([[xa, 0, 0], [xb, 0, 0], [0, 0, 0]], np.float32))
        c.rebuild(state, solver.probes)
        cnt, idx, sh = c.numpy_lists()
        return c.slab.numpy(), {(i, int(idx[i, k])): sh[i, k] for i in range(3) for k in range(cnt[i])}

    slab, rows = place(edge - 0.9 * R, edge + 0.9 * R)
    assert slab[0] < slab[1] and list(rows) == [(0, 1)]
    xi = np.array([1e-5, -2e-5, 3e-6], np.float32)
    cnt, idx, sh = c.numpy_lists()
    sh[0, 0] = xi
    c.load_lists(cnt, idx, sh)
    slab, rows = place(edge + 0.9 * R, edge - 0.9 * R)  # the two swap sides: particle 1 is now the lower
    assert slab[1] < slab[0] and list(rows) == [(1, 0)]
    np.testing.assert_array_equal(rows[(1, 0)], -xi)


def test_slab_list_restored_after_particles_are_removed_follows_the_new_slabs():
    """checkpoint.subset (the sensor's cavity) removes particles, so the slabs numbered again from the rest
    may cut elsewhere: a pair once within one slab (in its lower index's row) may now span two with the
    higher index in the lower slab.  The restored list is turned to the new slabs (every entry in its
    lower-slab row), keeping the pairs and their history (xi_ji = -xi_ij)."""
    from dem_warp import checkpoint
    from dem_warp.checkpoint import _slab_oriented
    from dem_warp.contacts import slabs
    model, state, solver, c, bonds = _slab_bed(2, reverse=True)
    solver.advance(state, c, bonds, 30)
    arrays = checkpoint.collect(state, c, bonds)
    x = np.asarray(arrays["x_ref"]).reshape(-1, 3)
    keep = x[:, 0] > x[:, 0].min() + R  # the first layer out: every slab boundary moves by 2 R
    sub = checkpoint.subset(arrays, keep)
    sl = slabs(np.asarray(sub["x_ref"]).reshape(-1, 3), c.slab_width)[0]
    assert not _slab_oriented(sub, sl)  # the case this guards against does arise
    b = builder({"s": SOFT}, {("s", "s"): (0.4, 0.4, 0.1)})
    b.add_particles(np.asarray(sub["x"]).reshape(-1, 3), R, "s")
    m2 = b.finalize("cpu")
    s2 = dw.Solver(m2, dt=2e-5, threads=2, layout="slab")
    c2 = checkpoint.restore_contacts(s2, sub)
    cnt, idx, sh = c2.numpy_lists()
    restored = {(i, int(idx[i, k])): sh[i, k] for i in range(len(cnt)) for k in range(cnt[i])}
    assert _slab_oriented({"nbr_count": cnt, "nbr_capacity": [c2.capacity], "nbr_index": idx.ravel()}, c2.slab.numpy())
    cnt0 = np.asarray(sub["nbr_count"])
    idx0 = np.asarray(sub["nbr_index"]).reshape(len(cnt0), -1)
    sh0 = np.asarray(sub["nbr_shear"]).reshape(len(cnt0), idx0.shape[1], 3)
    for i in range(len(cnt0)):
        for k in range(cnt0[i]):
            j = int(idx0[i, k])
            got = restored[(i, j)] if (i, j) in restored else -restored[(j, i)]
            np.testing.assert_array_equal(got, sh0[i, k])


@pytest.mark.parametrize("capacity", [16, 2])
def test_threaded_build_gives_the_serial_list(capacity):
    """The neighbour build split into the step's threads' ranges of cell order gives the serial build's
    list bit for bit (each particle's row is written by one thread), also when it overflows a small
    capacity and grows (capacity 2: every particle has more neighbours)."""
    out = []
    for threads in (1, 2, 3):
        model, state, solver, c, bonds = _slab_bed(threads)
        solver.neighbor_capacity = capacity
        state.write("v", np.random.default_rng(5).normal(0, 0.05, (model.particle_count, 3)))
        for _ in range(40):  # tangential history to carry
            solver.step(state, c, bonds)
        c2 = solver.contacts(state)  # a fresh list at `capacity`, grown as needed
        solver.rebuild(state, c)  # and a build that carries c's history
        out.append((c2.numpy_lists(), c.numpy_lists(), c2.grow_count))
    for (a2, a, g), (b2, b, h) in zip(out[:1] * 2, out[1:]):
        for u, v in zip(a2 + a, b2 + b):
            np.testing.assert_array_equal(u, v)
        assert g == h
    assert (out[0][2] > 0) == (capacity == 2)
    assert np.any(out[0][1][2] != 0)  # history was carried: the comparison covers it


def test_crew_runs_task_k_on_its_own_worker_every_stage_and_ends_its_workers():
    """dem_warp.crew: task 0 on the caller, task k on worker k in every fan-out (a pool hands it to any idle
    worker); errors come back after every task has ended; close() and collection end the workers."""
    import gc
    import threading
    import time
    from dem_warp.crew import Crew
    crew = Crew(3)
    seen = [{k: None for k in range(3)} for _ in range(20)]

    def stage(r):
        def task(k):
            time.sleep(0.001 * (k == 0))  # let the workers race for the tasks, as a pool's would
            seen[r][k] = threading.get_ident()
        return task
    for r in range(20):
        crew.fan_out(stage(r), 3)
    here = threading.get_ident()
    assert {s[0] for s in seen} == {here}
    assert len({s[1] for s in seen}) == 1 and len({s[2] for s in seen}) == 1  # one thread each, every stage
    assert len({here, seen[0][1], seen[0][2]}) == 3
    crew.fan_out(stage(0), 2)  # fewer tasks than workers: worker 2 idles
    with pytest.raises(ValueError, match="1 to 3"):
        crew.fan_out(stage(0), 4)
    before = threading.active_count()
    crew.close()
    crew.close()  # idempotent
    for _ in range(100):
        if threading.active_count() == before - 2:
            break
        time.sleep(0.01)
    assert threading.active_count() == before - 2
    with pytest.raises(RuntimeError, match="closed"):
        crew.fan_out(stage(0), 1)
    Crew(2)  # not kept: collected, its worker ends
    gc.collect()
    for _ in range(100):
        if threading.active_count() == before - 2:
            break
        time.sleep(0.01)
    assert threading.active_count() == before - 2


@pytest.mark.parametrize("spins", [True, False])
def test_crew_signals_order_the_tasks_spinning_or_blocking(spins):
    """dem_warp.crew's hand-offs, spinning natively or by events alone: in every stage a task that waits for
    signal i starts its part only after signal i's giver has done what comes before the signal, and the caller
    returns only after every task has ended -- over many stages, with the giver sometimes late (then the
    waiter spins out its budget or blocks).  A crew of more threads than cores never spins."""
    import time
    from dem_warp.crew import Crew
    crew = Crew(3, signals=3)
    crew.spins = spins
    assert crew.spins is spins
    log = []

    def stage(r):
        def task(k):
            if k == 0:
                if r % 7 == 0:
                    time.sleep(0.002)  # late: longer than the spin budget (~0.3 ms)
                log.append((r, "0 before"))
                crew.signal(0)
            elif k == 1:
                crew.wait(0)
                log.append((r, "1 after 0"))
                crew.signal(1)
            else:
                crew.wait(1)
                crew.wait(0)
                log.append((r, "2 after 1"))
        return task
    for r in range(60):
        crew.fan_out(stage(r), 3)
        assert log[-3:] == [(r, "0 before"), (r, "1 after 0"), (r, "2 after 1")], log[-3:]
    crew.close()
    import os
    over = Crew(len(os.sched_getaffinity(0)) + 1)  # more threads than the process's cores: never spins
    assert not over.spins
    over.close()


@pytest.mark.parametrize("threads,layout", [(None, "slab"), (2, "slab")])
def test_contact_load_off_changes_no_motion_and_reads_zero(threads, layout):
    """Solver.contact_load = False skips the contact-load sums: every other array of the 300-step scene (bonds,
    walls, probes, rebuilds) bit for bit as with the sums, and state.load reads 0; on, it is the magnitudes
    of each particle's contact and bond forces (positive for particles in contact)."""
    def off(solver):
        solver.contact_load = False
    on = scene(threads, layout=layout, changes=[lambda s: None], load=True)
    lazy = scene(threads, layout=layout, changes=[off], load=True)
    for k in on:
        if k != "load":
            np.testing.assert_array_equal(np.asarray(lazy[k]), np.asarray(on[k]), err_msg=k)
    assert (lazy["load"] == 0).all() and (on["load"] > 0).mean() > 0.5


def test_advance_on_threads_is_step_that_often_with_its_rebuilds():
    """Solver.advance on the threaded step (SlabStep.advance: the plan looked up once between rebuilds, the
    rebuild flag read through a view) gives the bits, step count and rebuilds of Solver.step called as often:
    the bonded lattice falls freely under gravity, so the list is rebuilt within the 400 steps."""
    runs = []
    for by_advance in (True, False):
        model, state, solver, c, bonds = _slab_bed(2)
        state.v.assign(np.tile(np.array([[0.0, 0.0, -0.5]], np.float32), (model.particle_count, 1)))
        if by_advance:
            solver.advance(state, c, bonds, 150)
            solver.advance(state, c, bonds, 250)
        else:
            for _ in range(400):
                solver.step(state, c, bonds)
        runs.append((state.x.numpy(), state.v.numpy(), state.omega.numpy(), state.step_count, c.rebuild_count))
        solver.slab_step.close()
    (xa, va, wa, na, ra), (xs, vs, ws, ns, rs) = runs
    assert na == ns == 400 and ra == rs and ra >= 2, (na, ns, ra, rs)
    np.testing.assert_array_equal(xa, xs)
    np.testing.assert_array_equal(va, vs)
    np.testing.assert_array_equal(wa, ws)


def test_a_spin_that_runs_out_pauses_the_crews_spinning():
    """dem_warp.crew: waits inside a stage whose spins run out (their signal later than SPIN turns, as when
    another process holds the core the signaller needs) add STRIKE each to a tally, waits that do not take 1
    off; at 3 STRIKE the crew stops spinning until BACKOFF stages later.  Each wait still returns once its signal
    comes (by the event); a worker's wait for its next go (stage None) runs out whenever the caller is busy
    elsewhere and counts for nothing; a stage at or past the backoff starts spinning again.  (The spin itself is
    stubbed: it returns at once, as one that ran out, or after the store, as one that did not.)"""
    import threading
    import numpy as np
    from dem_warp import crew as C
    view = np.zeros(C._SLOTS + 1, np.int64)
    slot = C._SLOTS

    def wait(stage, late):
        view[slot] = 0
        event = threading.Event()

        def store():  # the signaller: its store, then its event
            view[slot] = 1
            event.set()
        if late:
            threading.Timer(0.005, store).start()
        C._until(view, (lambda: None) if late else store, slot, 1, event, stage)
        assert view[slot] == 1
    for stage in (7, None):
        view[C.SPIN_AT], view[C.BACKOFF_AT], view[C.TALLY_AT] = C.SPIN, 0, 0
        wait(stage, True)
        wait(stage, True)
        assert view[C.TALLY_AT] == (2 * C.STRIKE if stage else 0) and view[C.SPIN_AT] == C.SPIN
        wait(stage, False)  # in time: one off the tally
        assert view[C.TALLY_AT] == (2 * C.STRIKE - 1 if stage else 0)
        wait(stage, True)
        wait(stage, True)
        paused = stage is not None
        assert (view[C.SPIN_AT], view[C.BACKOFF_AT]) == ((0, 7 + C.BACKOFF) if paused else (C.SPIN, 0))
    crew = C.Crew(2, signals=1)
    crew.spins = True
    seen = []
    crew._view[C.SPIN_AT], crew._view[C.BACKOFF_AT] = 0, crew._stage + 2  # paused until two stages on
    for _ in range(2):
        crew.fan_out(lambda k: seen.append(int(crew._view[C.SPIN_AT])) if k == 0 else None, 2)
    assert seen == [0, C.SPIN] and crew.spins
    crew.close()
