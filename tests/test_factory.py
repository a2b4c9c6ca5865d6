"""The particle factory: fill, settle, strike off, relax, bond -- the 0-moment state (dem_warp.factory)."""
import numpy as np
import pytest
import xarray as xr

from dem_warp import checkpoint, factory
from dem_warp.errors import ConfigError, OutputError
from dem_warp.factory import prepare, prepared_path
from dem_warp.runner import Run

from scenes import tiny


def test_factory_fill_height_packing_and_reload(tiny_prepared):
    tmp, cfg, path = tiny_prepared
    assert path == prepared_path(cfg)
    arrays, attrs = checkpoint.load(path)
    x, r = arrays["x"].astype(float), arrays["radius"]
    top = float(np.max(x[:, 2] + r))
    # the surface lies within one particle diameter below the fill height, never above
    assert cfg.fill_height - 2 * cfg.soil.radius <= top <= cfg.fill_height + 1e-6
    # a gravity-settled monodisperse bed: between simple cubic (0.52) less wall effects and random close (0.64)
    assert 0.42 <= attrs["packing_fraction"] <= 0.64
    assert np.all(arrays["v"] == 0) and np.all(arrays["omega"] == 0)
    assert attrs["bond_count"] > attrs["particle_count"]  # bonded soil, more than 2 bonds a particle
    # reload is bit-identical
    again, _ = checkpoint.load(path)
    for k in ("x", "nbr_index", "nbr_shear", "bond_pairs", "bond_fn"):
        np.testing.assert_array_equal(arrays[k], again[k])


def test_prepare_keeps_the_bed_when_the_formed_bonds_refuse_dt(tmp_path):
    """The exact bond check (z_max bonds on one particle) can only follow
    settling; a dt it refuses must not throw the settled bed away: prepare
    saves the 0-moment state, records the bound, then raises naming the file.
    Bond stiffness chosen so the early check (z = 6) passes with 10 % margin:
    bound ~ 1/sqrt(S z), so any particle with z >= 8 bonds gives
    bound(z) = 1.1 dt sqrt(6/z) < dt."""
    from dem_warp.factory import check_bond_step
    from dem_warp.bonds import bond_params, bond_time_step_bound
    cfg = tiny(tmp_path)
    b = cfg.soil.bonds
    rho = cfg.materials[cfg.soil.material].density
    m = rho * 4.0 / 3.0 * np.pi * cfg.soil.radius ** 3
    bound6 = bond_time_step_bound(bond_params(b.normal_stiffness, b.shear_stiffness, 1e7, 1e7, b.radius), m,
                                  cfg.soil.radius, 6)
    scale = (bound6 / (1.1 * cfg.dt)) ** 2
    cfg = tiny(tmp_path, ["soil.bonds.contact_radius_factor=1.19",  # bonds up to 2.38 R: more per particle
                          f"soil.bonds.normal_stiffness={b.normal_stiffness * scale}",
                          f"soil.bonds.shear_stiffness={b.shear_stiffness * scale}"])
    check_bond_step(cfg)  # passes before settling
    with pytest.raises(ConfigError, match="time.dt") as e:
        prepare(cfg, "cpu", progress=False, log=lambda m: None)
    path = prepared_path(cfg)
    assert str(path) in str(e.value) and "saved" in str(e.value)
    arrays, attrs = checkpoint.load(path)
    assert attrs["max_bonds_per_particle"] >= 8
    assert attrs["bond_dt_bound"] < cfg.dt
    assert attrs["bond_count"] == len(arrays["bond_pairs"]) > 0


def test_sensor_settled_with_the_bed_touches_it(tmp_path):
    """sensor.insertion = "prepare": the sensor is in the bin while the soil
    settles, so the 0-moment state is per depth and distance, no particle
    centre lies inside it, and its zeroing window reads the soil resting on
    it (a static offset > 0) -- where the default insertion may leave its
    face touching nothing."""
    from dem_warp.scenebuild import cylinder_distance_x
    cfg = tiny(tmp_path, ["sensor.insertion='prepare'", "time.duration=0.05", "output.snapshot_cycle=-1"])
    path = prepare(cfg, "cpu", progress=False, log=lambda m: None)
    assert path == prepared_path(cfg) and "-L40mm-" in path.name
    assert cfg.preparation_key() != tiny(tmp_path, ["sensor.insertion='prepare'", "sensor.distance=0.05"]).preparation_key()
    arrays, attrs = checkpoint.load(path)
    assert "sensor" in attrs["wall_names"].split(",")
    d = cylinder_distance_x(arrays["x"].astype(float), cfg.sensor_center(), 0.5 * cfg.sensor.diameter, cfg.sensor.thickness)
    assert d.min() > 0.0
    msgs = []
    ds = xr.open_dataset(Run(cfg, "cpu", out=tmp_path / "r.nc", progress=False, log=msgs.append).execute())
    assert ds.attrs["removed_particles"] == 0 and ds.attrs["bond_count_initial"] == attrs["bond_count"]
    assert float(ds.pressure_offset.sel(distance=cfg.sensor.distance)) > 0.0
    assert not any("no particle touches" in m for m in msgs)


def test_prepare_reuses_the_settled_bed_for_another_dt(tmp_path):
    """Stage one (fill, settle, strike off) is saved and keyed by what it depends on:
    with prepare.settle_dt set, another time.dt or bond stiffness reuses it, and
    redoes only the relaxation and the bonding."""
    from dem_warp.factory import settled_path
    base = ["prepare.settle_dt=6e-5"]
    a, b = tiny(tmp_path, base), tiny(tmp_path, base + ["time.dt=2.5e-5", "soil.bonds.normal_stiffness=5e8"])
    assert a.settle_key() == b.settle_key() and a.preparation_key() != b.preparation_key()
    assert tiny(tmp_path, ["prepare.settle_dt=5e-5"]).settle_key() != a.settle_key()
    logs = {}
    for name, cfg in (("a", a), ("b", b)):
        logs[name] = []
        prepare(cfg, "cpu", progress=False, log=logs[name].append)
    assert any("saved the settled bed" in m for m in logs["a"])
    assert any("using the settled bed" in m for m in logs["b"]) and not any("settled for" in m for m in logs["b"])
    assert settled_path(a) == settled_path(b) and settled_path(a).exists()
    (xa, aa), (xb, ab) = (checkpoint.load(prepared_path(c)) for c in (a, b))
    assert aa["particle_count"] == ab["particle_count"]


def test_prepare_removes_particles_caught_inside_the_board(tmp_path, monkeypatch):
    """A fill that puts a particle centre inside the board (here: placed there)
    loses it before bonding, and says which; the 0-moment state holds none."""
    from dem_warp import factory
    real = factory.lattice

    def with_one_inside(cfg, rng):
        x, r = real(cfg, rng)
        return np.vstack([x, np.asarray(cfg.board_center)[None, :]]), np.append(r, r[0])
    monkeypatch.setattr(factory, "lattice", with_one_inside)
    cfg = tiny(tmp_path, ["prepare.settle_time=0.02"])
    msgs = []
    path = prepare(cfg, "cpu", progress=False, log=msgs.append)
    assert any("inside the board" in m for m in msgs)
    arrays, _ = checkpoint.load(path)
    from dem_warp.scenebuild import box_distance
    assert box_distance(arrays["x"].astype(float), cfg.board_center, 0.5 * np.asarray(cfg.board.size)).min() > 0.0


def test_prepare_notes_a_dt_above_the_worst_case_bond_bound(tmp_path):
    """Before settling, prepare names the bound for the most bonds a packing of equal spheres can
    give one particle: 12 (kissing number), 13 within 1.045 x 2R (the thirteen-spheres problem)."""
    from dem_warp.factory import check_bond_step, worst_bond_count
    from dem_warp.bonds import bond_params, bond_time_step_bound
    assert worst_bond_count(1.0) == 12 and worst_bond_count(1.044) == 12 and worst_bond_count(1.05) == 13
    cfg = tiny(tmp_path, ["prepare.settle_time=0.01"])
    b = cfg.soil.bonds
    m = cfg.materials[cfg.soil.material].density * 4.0 / 3.0 * np.pi * cfg.soil.radius ** 3
    worst = bond_time_step_bound(bond_params(b.normal_stiffness, b.shear_stiffness, b.critical_normal_stress,
                                             b.critical_shear_stress, b.radius), m, cfg.soil.radius, 13)
    assert check_bond_step(cfg) == pytest.approx(worst) and worst < cfg.dt  # the tiny scene's 3e-5 s exceeds it
    msgs = []
    prepare(cfg, "cpu", progress=False, log=msgs.append)
    note = [x for x in msgs if "most bonds a packing" in x]
    assert len(note) == 1 and f"{worst:.4g}" in note[0] and "(13)" in note[0]


@pytest.mark.parametrize("lattice,z_expected,phi_expected", [
    ("sc", 6, np.pi / 6),                   # simple cubic: 6 neighbours, phi = pi/6 = 0.5236
    ("fcc", 12, np.pi / (3 * np.sqrt(2))),  # face-centred cubic: 12 neighbours, phi = pi/(3 sqrt 2) = 0.7405
])
def test_bed_statistics_of_regular_lattices(lattice, z_expected, phi_expected, tmp_path):
    """coordination_number and packing_fraction on lattices whose answers are closed forms: spheres of radius
    R = 0.5 mm at nearest-neighbour distance 2R (1 - 1e-6), so every lattice neighbour touches and none of the
    next shell (sqrt 2 x 2R away in both lattices) does.  The lattice covers the measuring band and 2 cells
    more; the band's faces cut it, so each face may gain or lose up to one layer of cells of edge a:
    |phi / phi_lattice - 1| <= a (1/Lx + 1/Ly + 1/Lz) for band edges L."""
    from dem_warp.factory import _band, coordination_number, packing_fraction
    cfg = tiny(tmp_path)
    R = 0.5e-3
    d = 2 * R * (1 - 1e-6)
    if lattice == "sc":
        a, basis = d, np.zeros((1, 3))
    else:
        a = d * np.sqrt(2)
        basis = 0.5 * a * np.array([[0, 0, 0], [1, 1, 0], [1, 0, 1], [0, 1, 1]])
    lo, hi, vol = _band(cfg, np.array([R]))
    n = np.ceil((hi - lo) / a).astype(int) + 4
    cells = np.stack(np.meshgrid(*[np.arange(k) for k in n], indexing="ij"), -1).reshape(-1, 3) * a
    x = (cells[:, None, :] + basis[None]).reshape(-1, 3) + lo - 2 * a + 0.123 * a  # off the band's faces
    r = np.full(len(x), R)
    assert coordination_number(cfg, x, r) == z_expected
    # the band's volume leaves the board out, the lattice fills it: phi = phi_lattice V_band / (V_band - V_board)
    phi = phi_expected * np.prod(hi - lo) / vol
    assert packing_fraction(cfg, x, r) == pytest.approx(phi, rel=a * np.sum(1 / (hi - lo)))


_LAYERED = ["prepare.compaction_pressure='5 kPa'", "prepare.compaction_layer='20 mm'"]  # 4 layers


@pytest.fixture(scope="module")
def layered_ref(tmp_path_factory):
    """The tiny scene prepared with compaction, uninterrupted, once a module: (cfg, path, log lines)."""
    cfg = tiny(tmp_path_factory.mktemp("layered"), _LAYERED)
    msgs = []
    path = prepare(cfg, "cpu", progress=False, log=msgs.append)
    return cfg, path, msgs


def test_prepare_with_compaction_presses_every_layer_to_the_target(layered_ref, tmp_path):
    """prepare.compaction_pressure: the bin fills in layers of compaction_layer, each pressed by a plate
    until the plate's mean pressure over a block of steps reaches the target (closed loop: the log names
    the pressure reached, >= the target and within the last block's rise), then the bed is struck off at
    the fill height as without compaction; the settled stage records the compaction."""
    import re
    cfg, path, msgs = layered_ref
    layers = [m for m in msgs if re.match(r"prepare: layer \d/\d \(", m)]
    assert len(layers) == 4  # ceil(0.07 m / 20 mm)
    counts = [int(re.search(r"\((\d+) particles", m).group(1)) for m in layers]
    assert counts == sorted(counts) and counts[0] > 0
    for m in layers:
        p = float(re.search(r"pressed to ([\d.]+) kPa", m).group(1))
        assert 5.0 <= p < 8.0, m
    arrays, attrs = checkpoint.load(path)
    x, r = arrays["x"].astype(float), arrays["radius"]
    assert cfg.fill_height - 2 * cfg.soil.radius <= float(np.max(x[:, 2] + r)) <= cfg.fill_height + 1e-6
    from dem_warp.factory import settled_path
    _, sattrs = checkpoint.load(settled_path(cfg))
    assert sattrs["compaction_pressure"] == 5e3 and sattrs["compaction_layer"] == 0.02
    assert cfg.settle_key() != tiny(tmp_path).settle_key()  # a compacted bed is another bed


def _in_column_fraction(cfg, x):
    """Share of particles within 0.1 R of the x and y of a fill-lattice column (spacing 2.04 R_max)."""
    rmax = cfg.soil.radius * (1 + cfg.soil.radius_spread)
    s, o = 2.04 * rmax, 1.02 * rmax
    d = (x[:, :2] - o) / s
    return float(np.mean(np.all(np.abs(d - np.round(d)) * s < 0.1 * cfg.soil.radius, axis=1)))


@pytest.mark.parametrize("fill_speed, forgets", [("0", False), ("1.0", True)])
def test_the_settled_bed_forgets_its_fill_lattice(tmp_path, fill_speed, forgets):
    """With the study's friction and rolling friction a lattice filled nearly at rest settles as its own
    columns stacked (most particles within 0.1 R of their column, 2 contacts each); with prepare.fill_speed
    = 1 m/s (sideways, as scenes/study.toml sets it) the bed forgets the lattice: a share near what a random packing
    gives (a random offset lies within 0.1 R of a column in x and y with probability (0.1/1.02)^2 ~ 1 %;
    allowed up to 25 % for the walls' order) and more than 3 touching neighbours a particle."""
    cfg = tiny(tmp_path, [f"prepare.fill_speed={fill_speed}", "prepare.settle_time=0.5"])
    path = prepare(cfg, "cpu", progress=False, log=lambda m: None)
    arrays, attrs = checkpoint.load(path)
    share = _in_column_fraction(cfg, np.asarray(arrays["x"], float))
    if forgets:
        assert share < 0.25 and attrs["coordination_number"] > 3.0, (share, attrs["coordination_number"])
    else:
        assert share > 0.6, share


def _settled_arrays(cfg):
    arrays, attrs = checkpoint.load(factory.settled_path(cfg))
    return arrays, attrs


def test_an_interrupted_settle_continues_bit_identically(tmp_path, monkeypatch):
    """prepare's settle saves the bed (state and contact history) when stopped at a block's end, and the next
    prepare continues from it: the settled bed equals an uninterrupted one bit for bit (the blocks of 200
    steps and their rms checks stay where the uninterrupted settle has them).  Saving every block
    (save_interval = 0) does not change the bed either; the unfinished file is removed once the bed is saved."""
    extra = ["prepare.fill_speed=0.5", "prepare.settle_time=0.05"]  # 1112 steps of 4.5e-5 s: 6 blocks
    ref = tiny(tmp_path / "ref", extra)
    factory.prepare(ref, "cpu", progress=False, log=lambda m: None)
    a_ref, at_ref = _settled_arrays(ref)

    cfg = tiny(tmp_path / "cut", extra + ["prepare.save_interval=0"])
    monkeypatch.setattr(factory, "_STOP_SETTLE_AFTER", 600)
    with pytest.raises(KeyboardInterrupt):
        factory.prepare(cfg, "cpu", progress=False, log=lambda m: None)
    part = factory.settling_path(cfg)
    assert part.exists() and not factory.settled_path(cfg).exists()
    _, pattrs = checkpoint.load(part)
    assert pattrs["settle_steps"] == 600
    monkeypatch.setattr(factory, "_STOP_SETTLE_AFTER", None)
    msgs = []
    factory.prepare(cfg, "cpu", progress=False, log=msgs.append)
    assert any("continuing the unfinished settle" in m and "600 steps" in m for m in msgs), msgs
    assert not part.exists()
    a, at = _settled_arrays(cfg)
    assert at["settle_time"] == at_ref["settle_time"] and at["settle_rms_speed"] == at_ref["settle_rms_speed"]
    for k in ("x", "v", "radius"):
        assert np.array_equal(a[k], a_ref[k]), k


def test_a_foreign_settling_file_is_refused_by_name(tmp_path):
    """A file at the unfinished settle's place that is not this scene's settle: a one-line error naming it."""
    cfg = tiny(tmp_path)
    part = factory.settling_path(cfg)
    part.parent.mkdir(parents=True)
    checkpoint.write_netcdf_atomic(checkpoint.to_dataset({"x": np.zeros((1, 3))}, {"settle_key": "other"}), part)
    with pytest.raises(OutputError, match=str(part.name)):
        factory.prepare(cfg, "cpu", progress=False, log=lambda m: None)


def test_sigterm_ends_the_settles_block_and_saves(tmp_path, monkeypatch):
    """A SIGTERM (a batch system's stop) during a block: the block ends, the bed is saved at its end, prepare
    stops with KeyboardInterrupt (the CLI's exit code 130) and the SIGTERM handler before it is back."""
    import signal
    from dem_warp.solver import Solver
    cfg = tiny(tmp_path, ["prepare.settle_time=0.05"])
    advance = Solver.advance
    sent = []

    def advance_and_stop(self, *a, **kw):
        if not sent:
            sent.append(1)
            signal.raise_signal(signal.SIGTERM)
        return advance(self, *a, **kw)

    monkeypatch.setattr(Solver, "advance", advance_and_stop)
    before = signal.getsignal(signal.SIGTERM)
    with pytest.raises(KeyboardInterrupt):
        factory.prepare(cfg, "cpu", progress=False, log=lambda m: None)
    assert signal.getsignal(signal.SIGTERM) is before
    _, attrs = checkpoint.load(factory.settling_path(cfg))
    assert attrs["settle_steps"] == 200


def test_prepare_numbers_the_bed_along_its_cells(tmp_path):
    """prepare.order = "cells" (the default) or "morton" renumbers the struck-off bed (broadphase.library_order)
    before the relaxation and the bonding: the 0-moment positions are the settled stage's in that order, moved
    only by the relaxation (far less than a radius), and "fill" keeps the stage's own order.  Same particles,
    same bonds up to the numbering (the relaxation's float sums run in another order: the last bits may
    differ).  (This small bed's fill lattice is already in cell order; Morton's is another.)"""
    from dem_warp.broadphase import library_order
    from dem_warp.factory import settled_path
    beds = {}
    assert tiny(tmp_path, []).prepare.order == "cells"
    for order in ("fill", "cells", "morton"):
        cfg = tiny(tmp_path, [f"prepare.order={order}"])
        prepare(cfg, "cpu", progress=False, log=lambda m: None)
        beds[order] = checkpoint.load(prepared_path(cfg))
    assert tiny(tmp_path, ["prepare.order=fill"]).settle_key() == cfg.settle_key()  # one settled stage for all
    stage, _ = checkpoint.load(settled_path(cfg))
    xs, rs = np.asarray(stage["x"], float), np.asarray(stage["radius"], float)
    perms = {o: library_order(xs, rs.max(), o) for o in ("cells", "morton")}  # (cells: layers of the default slabs)
    assert not np.array_equal(perms["morton"], np.arange(len(xs)))
    r = cfg.soil.radius
    for order, p in (("fill", np.arange(len(xs))), *perms.items()):
        x = np.asarray(beds[order][0]["x"], float)
        assert len(x) == len(xs)
        assert np.abs(x - xs[p]).max() < 0.2 * r, order  # each particle where the stage put it, renumbered
    attf = beds["fill"][1]
    for order in perms:
        att = beds[order][1]
        assert abs(attf["bond_count"] - att["bond_count"]) <= 0.01 * attf["bond_count"]
        assert abs(attf["packing_fraction"] - att["packing_fraction"]) < 1e-3
    with pytest.raises(ConfigError, match="prepare.order"):
        tiny(tmp_path, ["prepare.order=hilbert"])


def test_an_interrupted_layered_fill_continues_bit_identically(layered_ref, tmp_path, monkeypatch):
    """The compaction fill is saved after every layer (positions, velocities, the layers done, the random
    generator's state); stopped after layer 2 of 4, the next prepare continues from it ("after layer 2/4")
    and the settled bed equals an uninterrupted one bit for bit; the unfinished file is then removed."""
    import re
    a_ref, at_ref = _settled_arrays(layered_ref[0])
    cfg = tiny(tmp_path / "cut", _LAYERED)
    monkeypatch.setattr(factory, "_STOP_FILL_AFTER_LAYER", 2)
    msgs = []
    with pytest.raises(KeyboardInterrupt):
        factory.prepare(cfg, "cpu", progress=False, log=msgs.append)
    assert sum("saved the fill after layer" in m for m in msgs) == 2
    part = factory.settling_path(cfg)
    _, pattrs = checkpoint.load(part)
    assert pattrs["layers_done"] == 2 and pattrs["layers"] == 4 and not factory.settled_path(cfg).exists()
    monkeypatch.setattr(factory, "_STOP_FILL_AFTER_LAYER", None)
    msgs = []
    factory.prepare(cfg, "cpu", progress=False, log=msgs.append)
    assert any("continuing the unfinished layered fill" in m and "after layer 2/4" in m for m in msgs), msgs
    assert sum(bool(re.match(r"prepare: layer \d/\d \(", m)) for m in msgs) == 2  # layers 3 and 4 only
    assert not part.exists()
    a, at = _settled_arrays(cfg)
    assert at["settle_time"] == at_ref["settle_time"] and at["settle_rms_speed"] == at_ref["settle_rms_speed"]
    for k in ("x", "v", "radius"):
        assert np.array_equal(a[k], a_ref[k]), k


def test_sigterm_in_a_layer_stops_the_fill_keeping_the_layers_done(tmp_path, monkeypatch):
    """A SIGTERM while layer 2 is pressed: the press ends at its next block, prepare stops with
    KeyboardInterrupt, the file holds layer 1 (the one under way is lost, no more), the handler is restored;
    and that layered-fill file where a plain (unlayered) settle is expected is refused by name."""
    import signal
    cfg = tiny(tmp_path, _LAYERED)
    press = factory._press
    calls = []

    def press_and_stop(*a, **kw):
        calls.append(1)
        if len(calls) == 2:
            signal.raise_signal(signal.SIGTERM)
        return press(*a, **kw)

    monkeypatch.setattr(factory, "_press", press_and_stop)
    before = signal.getsignal(signal.SIGTERM)
    with pytest.raises(KeyboardInterrupt):
        factory.prepare(cfg, "cpu", progress=False, log=lambda m: None)
    assert signal.getsignal(signal.SIGTERM) is before and len(calls) == 2
    arrays, attrs = checkpoint.load(factory.settling_path(cfg))
    assert attrs["layers_done"] == 1
    plain = tiny(tmp_path / "plain")
    part = factory.settling_path(plain)
    part.parent.mkdir(parents=True, exist_ok=True)
    checkpoint.write_netcdf_atomic(checkpoint.to_dataset(arrays, dict(attrs, settle_key=plain.settle_key())), part)
    with pytest.raises(OutputError, match=part.name):
        factory.prepare(plain, "cpu", progress=False, log=lambda m: None)


def test_prepare_forms_other_bonds_on_the_relaxed_bed_it_has(tmp_path):
    """The bonds form after the relaxation, so a scene that differs only in its bond parameters (here the
    contact radius, 1.05 R -> 1.02 R) reuses a 0-moment state of the same relax key: prepare loads its
    positions and contact history, skips the relaxation and forms its own bonds -- the same file, array for
    array, as a preparation that relaxes again; its bonds are the pairs with |x_i - x_j| < 1.02 (R_i + R_j)."""
    a = tiny(tmp_path)
    b = tiny(tmp_path, ["soil.bonds.contact_radius_factor=1.02", "soil.bonds.normal_stiffness=5e8"])
    assert a.relax_key() == b.relax_key() and a.preparation_key() != b.preparation_key()
    assert tiny(tmp_path, ["prepare.relax_time=0.002"]).relax_key() != a.relax_key()
    prepare(a, "cpu", progress=False, log=lambda m: None)
    assert factory.relaxed_donor(b) == prepared_path(a) and factory.relaxed_donor(a) is None
    msgs = []
    reused = prepare(b, "cpu", progress=False, log=msgs.append)
    assert any("using the relaxed bed of" in m for m in msgs) and not any("using the settled bed" in m for m in msgs)
    (xa, _), (xb, attrs_b) = checkpoint.load(prepared_path(a)), checkpoint.load(reused)
    assert attrs_b["relax_key"] == b.relax_key() and attrs_b["preparation_key"] == b.preparation_key()
    x, r = xb["x"].astype(np.float64), xb["radius"].astype(np.float64)
    np.testing.assert_array_equal(xa["x"], xb["x"])
    pa = {tuple(p) for p in np.sort(xa["bond_pairs"], axis=1)}
    pb = {tuple(p) for p in np.sort(xb["bond_pairs"], axis=1)}
    d = np.linalg.norm(x[xa["bond_pairs"][:, 0]] - x[xa["bond_pairs"][:, 1]], axis=1)
    s = r[xa["bond_pairs"][:, 0]] + r[xa["bond_pairs"][:, 1]]
    # float32 positions: |d| carries ~1e-7 relative error, so pairs within 1e-6 of the radius are not judged
    sure = np.abs(d / s - 1.02) > 1e-6
    want = {tuple(p) for p, keep in zip(np.sort(xa["bond_pairs"], axis=1)[sure], (d / s < 1.02)[sure]) if keep}
    assert pb <= pa and want <= pb and len(pb - want) <= int((~sure).sum()) and 0 < len(pb) < len(pa)
    # the same file as a preparation that relaxes again (no donor left: move both away)
    moved = tmp_path / "moved"
    moved.mkdir()
    for p in (prepared_path(a), reused):
        p.rename(moved / p.name)
    msgs = []
    fresh = prepare(b, "cpu", progress=False, log=msgs.append)
    assert any("using the settled bed" in m for m in msgs)
    xf, _ = checkpoint.load(fresh)
    xr_, _ = checkpoint.load(moved / reused.name)
    assert set(xf) == set(xr_)
    for k in xf:
        if k != "rebuild_count":  # the reused bed's contacts are rebuilt once more (from the same positions)
            np.testing.assert_array_equal(xf[k], xr_[k], err_msg=k)


def test_a_foreign_or_broken_file_is_no_relaxed_bed(tmp_path):
    """relaxed_donor reads only attributes: a truncated file, a settled stage and a 0-moment state of another
    relax key beside the scene's own file are passed over, never loaded or removed."""
    cfg = tiny(tmp_path, ["soil.bonds.contact_radius_factor=1.02"])
    d = prepared_path(cfg).parent
    d.mkdir(parents=True, exist_ok=True)
    stem = prepared_path(cfg).name.replace(cfg.preparation_key(), "")
    (d / stem.replace(".nc", "aaaaaaaaaaaa.nc")).write_bytes(b"not netcdf")
    checkpoint.write_netcdf_atomic(checkpoint.to_dataset({"x": np.zeros((1, 3))}, {
        "kind": "0-moment state", "relax_key": "other"}), d / stem.replace(".nc", "bbbbbbbbbbbb.nc"))
    checkpoint.write_netcdf_atomic(checkpoint.to_dataset({"x": np.zeros((1, 3))}, {
        "kind": "settled bed", "relax_key": cfg.relax_key()}), d / stem.replace(".nc", "settled-cccccccccccc.nc"))
    assert checkpoint.read_attrs(d / stem.replace(".nc", "aaaaaaaaaaaa.nc")) == {}
    assert factory.relaxed_donor(cfg) is None
    good = d / stem.replace(".nc", "dddddddddddd.nc")
    checkpoint.write_netcdf_atomic(checkpoint.to_dataset({"x": np.zeros((1, 3))}, {
        "kind": "0-moment state", "relax_key": cfg.relax_key()}), good)
    assert factory.relaxed_donor(cfg) == good
    assert len(list(d.iterdir())) == 4


def test_a_bed_for_contacts_off_while_bonded_is_relaxed_with_its_bonds(tmp_path):
    """With soil.bonds.contact_while_bonded = false the runs switch the contact of every bonded pair off, so
    the static load those contacts carried would fall on the bonds at t = 0 and the bed would move by
    itself.  prepare therefore relaxes such a bed once more with its bonds (contacts of bonded pairs off):
    run that way, with the board still, it stays at rest, where the bed prepared with the contacts on
    (the default's 0-moment state) moves.  That file keeps no relax key: its positions are not the
    unbonded relaxation's, so it lends its bed to no other bond setting."""
    still = ["board.amplitude=0", "sensor.enabled=false"]
    a, b = tiny(tmp_path, still), tiny(tmp_path, still + ["soil.bonds.contact_while_bonded=false"])
    assert a.preparation_key() != b.preparation_key() and a.relax_key() == b.relax_key()
    prepare(a, "cpu", progress=False, log=lambda m: None)
    msgs = []
    prepare(b, "cpu", progress=False, log=msgs.append)
    assert any("relaxing" in m and "with the bonds" in m for m in msgs)
    assert checkpoint.read_attrs(prepared_path(b))["relax_key"] == ""
    assert factory.relaxed_donor(tiny(tmp_path, still + ["soil.bonds.contact_radius_factor=1.02"])) == prepared_path(a)

    def rms_speeds(cfg):  # rms particle speed [m/s] after 50, 200 and 500 steps with the contacts of bonded pairs off
        run = Run(cfg, "cpu", progress=False, log=lambda m: None)
        run._setup(run._initial_arrays())
        run.solver.contact_while_bonded = False
        out = []
        for n in (50, 150, 300):
            run.solver.advance(run.state, run.contacts, run.bonds, n)
            v = run.state.v.numpy().astype(np.float64)
            out.append(float(np.sqrt((v ** 2).sum(1).mean())))
        return np.array(out)

    moved, kept = rms_speeds(a), rms_speeds(b)
    # relaxed under local damping 0.7-3 % of the other's speeds (relaxed undamped, as before 2026-12-17: 3-20 %)
    assert np.all(kept < 0.05 * moved), (kept, moved)
    # a sensor inserted at run time re-forms the bonds unloaded after its own relaxation: the run says so
    with_sensor = tiny(tmp_path, ["board.amplitude=0", "soil.bonds.contact_while_bonded=false"])
    assert with_sensor.sensor.enabled and not with_sensor.sensor_in_prepare
    msgs = []
    Run(with_sensor, "cpu", progress=False, log=msgs.append)._initial_arrays()
    assert any("warning" in m and "sensor.insertion = 'prepare'" in m for m in msgs)


@pytest.mark.parametrize("device", ["cpu"] + (["cuda:0"] if __import__("warp").is_cuda_available() else []))
def test_local_damping_of_the_bonded_relaxation_follows_its_closed_form(device):
    """The bonded relaxation of a bed whose contacts are off while bonded steps under Cundall's local damping
    (scene.BONDED_RELAX_DAMPING = alpha): each force component less alpha |F| sign(v).  A bonded pair with a
    2 % gap (no contact), its halves set apart at relative speed u0 along the bond, obeys
    s'' = -omega^2 (s + alpha |s| sign(s')), omega^2 = 2 S_n A / m: outward the spring is (1 + alpha) k, inward
    (1 - alpha) k, so energy balance gives the first excursion X1 = u0 / (omega sqrt(1 + alpha)) and each
    next extreme (the other side) sqrt((1 - alpha) / (1 + alpha)) of the one before.  Tolerance: the
    step's O(omega dt) and the sampling of an extreme, O((omega dt)^2)."""
    import math

    import dem_warp as dw
    from helpers import builder
    from dem_warp.scene import BONDED_RELAX_DAMPING as alpha
    R, rho, rb, sn = 0.004, 2600.0, 0.0048, 7.85e8
    m = rho * 4 / 3 * math.pi * R ** 3
    k = sn * math.pi * rb ** 2  # the bond's axial stiffness S_n A [N/m]
    omega = math.sqrt(2 * k / m)
    dt, u0, L = 0.01 / omega, 1e-3, 2 * R * 1.02
    b = builder({"s": (rho, 9.6e6, 0.27)}, {("s", "s"): (0.25, 0.42, 0.14)})
    b.add_particles([[0, 0, 0], [L, 0, 0]], R, "s", velocity=[[-u0 / 2, 0, 0], [u0 / 2, 0, 0]])
    model = b.finalize(device)
    state = model.state()
    solver = dw.Solver(model, dt=dt, skin=0.4 * R, damping=alpha)
    c = solver.contacts(state)
    bonds = dw.Bonds.form(model, state, c, dw.bond_params(sn, 7.42e8, 5.65e7, 5.39e7, rb), contact_radius=1.03 * R)
    assert bonds.count == 1
    s = []  # the stretch from the bond's own force, F_n / k [m] (an incremental bond has no fixed rest length)
    for _ in range(int(2.5 * 2 * math.pi / (omega * dt))):  # 2.5 periods: five extremes
        solver.step(state, c, bonds)
        s.append(float(bonds.data.fn.numpy()[0]) / k)
    s = np.abs(np.asarray(s))
    peaks = [s[i] for i in range(1, len(s) - 1) if s[i] >= s[i - 1] and s[i] > s[i + 1]]
    assert len(peaks) >= 4, peaks
    tol = 2 * omega * dt
    x1 = u0 / (omega * math.sqrt(1 + alpha))
    assert abs(peaks[0] / x1 - 1) < tol, (peaks[0], x1)
    r = math.sqrt((1 - alpha) / (1 + alpha))
    for a, b_ in zip(peaks[:3], peaks[1:4]):
        assert abs(b_ / a / r - 1) < tol, (peaks, r)


def test_bonds_formed_during_the_fill_bond_the_fill_lattice_at_their_time(tmp_path):
    """soil.bonds.formation_time: bonds form at that time of the settle between the pairs then within the
    contact radius.  One step into the settle the particles still stand on the fill lattice (spacing s =
    2.04 R, jitter +-0.01 R a coordinate: a neighbour distance within s +- 0.04 R, all below the contact
    distance 1.05 x 2R = 2.1 R; the next, s sqrt(2) = 2.88 R, far above), so the bonds formed are exactly the
    lattice's nearest-neighbour pairs: counted here from the lattice itself.  They then survive the settle
    (intact or broken), lose those of the particles struck off and no others are added."""
    from scipy.spatial import cKDTree
    cfg = tiny(tmp_path, [f"soil.bonds.formation_time={3e-5}"])  # one settle step (time.dt = 3e-5 s)
    assert cfg.bonds_in_fill and cfg.settle_dt == cfg.dt
    lines = []
    path = prepare(cfg, "cpu", progress=False, log=lines.append)
    x0, _ = factory.lattice(cfg, np.random.default_rng(cfg.prepare.seed))
    lattice_pairs = len(cKDTree(x0).query_pairs(cfg.soil.bonds.contact_radius_factor * 2 * cfg.soil.radius))
    spacing = 2.04 * cfg.soil.radius
    assert lattice_pairs == len(cKDTree(x0).query_pairs(1.1 * spacing)) > len(x0)  # nearest neighbours only
    formed = [m for m in lines if "formed" in m and "of the settle" in m]
    assert len(formed) == 1 and f"formed {lattice_pairs} bonds at t = 0.000 s" in formed[0], formed
    arrays, attrs = checkpoint.load(path)
    stage, _ = checkpoint.load(factory.settled_path(cfg))
    n_kept = len(np.asarray(stage["bond_pairs"]).reshape(-1, 2))
    assert 0 < attrs["bond_count"] == n_kept < lattice_pairs  # the struck-off particles' bonds gone, none added
    pairs = np.asarray(arrays["bond_pairs"]).reshape(-1, 2)
    assert pairs.max() < attrs["particle_count"] and np.all(pairs[:, 0] != pairs[:, 1])
    # the bed the default bonds would form on differs: its own settled stage and bonds
    base = tiny(tmp_path)
    assert base.settle_key() != cfg.settle_key() and "formation_time" not in base.to_json()
    assert factory.relaxed_donor(cfg) is None  # a bed bonded in its fill is never another setting's donor


@pytest.mark.parametrize("bad, key", [
    ("soil.bonds.formation_time=0.5", "soil.bonds.formation_time"),  # beyond prepare.settle_time (0.3 s)
    ("soil.bonds.formation_time=-0.1", "soil.bonds.formation_time"),
])
def test_a_bond_formation_time_outside_the_settle_is_refused(tmp_path, bad, key):
    with pytest.raises(ConfigError) as e:
        tiny(tmp_path, [bad])
    assert e.value.key == key


def test_a_step_above_the_bond_bound_runs_only_when_asked_and_says_so(tmp_path):
    """time.allow_unstable_dt: a dt above the bonds' bound for 6 bonds (the early check) is refused by name
    without the key; with it, prepare logs the warning instead, naming the factor above the bound."""
    from dem_warp.factory import check_bond_step
    from dem_warp.scene import load_scene
    from scenes import ROOT
    study = ROOT / "scenes" / "study.toml"
    with pytest.raises(ConfigError, match="allow_unstable_dt") as e:
        check_bond_step(load_scene(study, ["time.dt=4.04486e-5"]))
    assert e.value.key == "time.dt"
    lines = []
    cfg = load_scene(study, ["time.dt=4.04486e-5", "time.allow_unstable_dt=true"])
    check_bond_step(cfg, log=lines.append)
    # the bound for z = 6 is 3.54e-5 s (test_scene): 4.04486e-5 / 3.54e-5 = 1.14
    assert len(lines) == 1 and "WARNING" in lines[0] and "1.14 x" in lines[0] and "allow_unstable_dt" in lines[0]
    assert "allow_unstable_dt" in cfg.to_json() and "allow_unstable_dt" not in load_scene(study).to_json()
