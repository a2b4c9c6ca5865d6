"""Scenes: validation, units, overrides; factory; sensor; end-to-end run; resume."""
import math

import numpy as np
import pytest
import xarray as xr

import dem_warp as dw
from dem_warp import checkpoint, geometry
from dem_warp.errors import ConfigError
from dem_warp.factory import prepare, prepared_path
from dem_warp.runner import Run
from dem_warp.scene import load_scene
from dem_warp.units import parse

from helpers import builder, floor
from scenes import QUICKSTART, ROOT, tiny


@pytest.mark.parametrize("override, key", [
    ("bin.size=[-0.24, 0.12, 0.16]", "bin.size[0]"),
    ("sensor.distance=0.5", "sensor.distance"),          # the sensor would stick out of the bin
    ("soil.material='clay'", "soil.material"),
    ("sensor.distance=0.008", "sensor.distance"),        # inside the board's 5 mm travel
    ("board.amplitude=0.07", "board.position"),          # no room behind the board
    ("board.wobble=1", "board.wobble"),
    ("soil.radius='4 Hz'", "soil.radius"),
    ("time.dt=-1e-5", "time.dt"),
    ("probes.distances=[0.0, 0.03, 0.04]", "probes.distances"),  # overlapping probe volumes
    ("soil.depth=0.01", "soil.depth"),                   # board not buried
    ("interactions=[{pair=['soil','soil'], restitution=0.25, static_friction=0.4}]", "interactions[0].rolling_friction"),
    ("interactions=[{pair=['soil','soil'], restitution=0.25, static_frction=0.4, rolling_friction=0.1}]",
     "interactions[0].static_frction"),
])
def test_bad_scene_values_name_the_key(override, key):
    with pytest.raises(ConfigError) as e:
        load_scene(QUICKSTART, [override])
    assert e.value.key == key
    assert key in str(e.value)


def test_study_step_is_checked_against_the_bond_bound():
    """The study's stated step (4.04486e-5 s) exceeds the bonds' rotational
    bound for 6 bonds (3.5e-5 s): prepare refuses it before settling."""
    from dem_warp.factory import check_bond_step
    cfg = load_scene(ROOT / "scenes" / "study.toml", ["time.dt=4.04486e-5"])
    with pytest.raises(ConfigError, match="time.dt") as e:
        check_bond_step(cfg)
    assert "3.54e-05" in str(e.value)
    check_bond_step(load_scene(ROOT / "scenes" / "study.toml"))  # the shipped 2.2e-5 s passes


def test_scenes_load_with_units_and_overrides():
    s = load_scene(ROOT / "scenes" / "study.toml")
    # every number of the study, in SI
    assert s.soil.radius == pytest.approx(0.004)
    assert s.materials["soil"].shear_modulus == pytest.approx(9.6e6)
    assert s.materials["steel"].density == pytest.approx(7865)
    assert s.soil.bonds.normal_stiffness == pytest.approx(7.85e8)
    assert s.soil.bonds.radius == pytest.approx(4.8e-3)
    assert s.board.size == pytest.approx((0.005, 0.05, 0.04))
    assert s.fill_height == pytest.approx(0.4)
    assert s.bin.size == pytest.approx((1.0, 0.6, 0.6))
    q = load_scene(QUICKSTART, ["board.frequency='13 Hz'", "soil.depth='55 mm'"])
    assert q.board.frequency == 13.0 and q.soil.depth == pytest.approx(0.055)
    r = load_scene(QUICKSTART, ["time.dt=0", "time.rayleigh_fraction=0.2"])
    from dem_warp.materials import rayleigh_time_step
    assert r.dt == pytest.approx(0.2 * rayleigh_time_step(0.005, 2600, 9.6e6, 0.27))
    assert parse("2 kPa", "Pa", "k") == 2000.0
    with pytest.raises(ConfigError):
        parse("2 kg", "Pa", "k")


def test_stl_round_trip(tmp_path):
    v, t = geometry.cylinder([0.1, 0.2, 0.3], 0.014, 0.01, [1, 0, 0], 16)
    geometry.write_stl(tmp_path / "s.stl", v, t)
    v2, t2 = geometry.read_stl(tmp_path / "s.stl")
    assert len(t2) == len(t)
    np.testing.assert_allclose(np.sort(v2, axis=0), np.sort(v, axis=0), atol=1e-7)
    # the shipped geometry matches what the scene's dimensions give
    from dem_warp.scenebuild import load_shapes, shapes
    s = load_scene(QUICKSTART)
    a, b = shapes(s)["board"], load_shapes(s)["board"]
    np.testing.assert_allclose(np.sort(a[0], 0), np.sort(b[0], 0), atol=1e-7)


@pytest.fixture(scope="module")
def tiny_prepared(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("tiny")
    cfg = tiny(tmp)
    path = prepare(cfg, "cpu", progress=False, log=lambda m: None)
    return tmp, cfg, path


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


def test_sensor_reads_weight_over_area(device):
    """A bonded block resting on a horizontal sensing plate: F/A = m g N / A."""
    R = 0.004
    b = builder({"s": (2600.0, 9.6e6, 0.27), "w": (7865.0, 7e8, 0.35)},
                {("s", "s"): (0.25, 0.42, 0.14), ("s", "w"): (0.51, 0.32, 0.09)}, gravity=(0, 0, -9.81))
    half = 0.03
    v, t = geometry.plate([0, 0, 0], [half, 0, 0], [0, half, 0])
    b.add_wall(dw.Wall("sensor", v, t, "w", sense_normal=(0, 0, 1), sense_area=(2 * half) ** 2))
    g = np.stack(np.meshgrid(*[np.arange(4)] * 3, indexing="ij"), -1).reshape(-1, 3) * 2 * R * 0.999
    g = g - g.mean(0) + [0, 0, 1.5 * 2 * R + R * 0.999]
    b.add_particles(g, R, "s")
    model = b.finalize(device)
    state = model.state()
    solver = dw.Solver(model, dt=2e-5, damping=0.2)
    c = solver.contacts(state)
    bonds = dw.Bonds.form(model, state, c, dw.bond_params(7.85e8, 7.42e8, 5.65e7, 5.39e7, 0.0048), contact_radius=1.05 * R)
    for _ in range(3000):
        solver.step(state, c, bonds)
    wd = model.wall_data
    wd.face_impulse.zero_()
    n = 500
    for _ in range(n):
        solver.step(state, c, bonds)
    p = wd.face_impulse.numpy()[0] / (n * solver.dt) / (2 * half) ** 2
    w = model.mass_np.sum() * 9.81 / (2 * half) ** 2
    assert p == pytest.approx(w, rel=2e-3)


def test_board_pushing_raises_sensor_pressure(device):
    """A board moving at constant speed toward a sensing wall through a bed raises its pressure."""
    R = 0.004
    b = builder({"s": (2600.0, 9.6e6, 0.27), "w": (7865.0, 7e8, 0.35)},
                {("s", "s"): (0.25, 0.42, 0.14), ("s", "w"): (0.51, 0.32, 0.09)}, gravity=(0, 0, -9.81))
    for name, (v, t) in geometry.open_box_plates([0, 0, 0], [0.12, 0.06, 0.1]).items():
        if name == "wall_x_max":
            b.add_wall(dw.Wall("sensor", v, t, "w", sense_normal=(-1, 0, 0), sense_area=0.06 * 0.1))
        else:
            b.add_wall(dw.Wall(name, v, t, "w"))
    bv, bt = geometry.box([0.012, 0.03, 0.03], [0.003, 0.025, 0.025])
    b.add_wall(dw.Wall("board", bv, bt, "w", motion=dw.Motion(kind="velocity", velocity=(0.2, 0, 0), start_time=0.02)))
    g = np.stack(np.meshgrid(np.arange(12), np.arange(6), np.arange(7), indexing="ij"), -1).reshape(-1, 3) * 2.02 * R
    g = g + [0.02 + R, R * 1.1, R * 1.1]
    g = g[g[:, 0] < 0.12 - R]
    b.add_particles(g, R, "s")
    model = b.finalize(device)
    state = model.state()
    solver = dw.Solver(model, dt=4e-5)
    c = solver.contacts(state)
    wd = model.wall_data
    readings = []
    for k in range(4):
        wd.face_impulse.zero_()
        for _ in range(625):  # 25 ms windows
            solver.step(state, c)
        readings.append(wd.face_impulse.numpy()[model.wall_index("sensor")] / (625 * solver.dt) / (0.06 * 0.1))
    # windows 0-1: the board reaches the bed; 2-3: it pushes the bed against the sensor
    assert readings[3] > readings[2] > 1.5 * readings[1]


def test_small_scene_end_to_end_netcdf(tiny_prepared):
    tmp, cfg, _ = tiny_prepared
    path = Run(cfg, "cpu", progress=False, log=lambda m: None).execute()
    ds = xr.open_dataset(path)
    for v, u in (("pressure", "Pa"), ("board_displacement", "m"), ("board_force", "N"), ("time", "s"),
                 ("distance", "m"), ("amplitude", "m"), ("frequency", "Hz"), ("soil_depth", "m")):
        assert ds[v].attrs["units"] == u, v
        assert "long_name" in ds[v].attrs or v in ("time",)
    assert ds.pressure.dims == ("time", "distance")
    assert set(ds.kind.values) == {"board", "sensor", "probe"}
    assert ds.sizes["time"] == round(cfg.time.duration * cfg.time.sample_rate)
    assert float(ds.amplitude) == cfg.board.amplitude and ds.attrs["complete"] == 1
    # x(t) = A sin(2 pi f t)
    np.testing.assert_allclose(ds.board_displacement, cfg.board.amplitude * np.sin(2 * np.pi * cfg.board.frequency * ds.time))
    # the board face is loaded when it pushes
    assert float(ds.pressure.sel(distance=0.0).max()) > 1e3
    assert np.isfinite(ds.pressure).all()
    assert ds.particle_position.sizes["snapshot"] == 2
    from dem_warp.output import validate
    validate(ds)  # the contract of dem_warp.output, attributes included
    import json
    assert json.loads(ds.attrs["particles_inside_walls"]) == {}  # checked at the end of every run


def test_resume_gives_the_uninterrupted_record(tiny_prepared):
    tmp, cfg, _ = tiny_prepared
    full = Run(cfg, "cpu", out=tmp / "full.nc", progress=False, log=lambda m: None).execute()
    r = Run(cfg, "cpu", out=tmp / "cut.nc", progress=False, log=lambda m: None)
    r.stop_after = 130  # Ctrl-C after 130 of 200 samples; the last checkpoint is at 100
    with pytest.raises(KeyboardInterrupt):
        r.execute()
    part = xr.open_dataset(tmp / "cut.nc")
    assert part.attrs["complete"] == 0 and part.sizes["time"] == 130  # nothing recorded was lost
    part.close()
    resumed = Run(cfg, "cpu", out=tmp / "cut.nc", progress=False, log=lambda m: None).execute(resume=True)
    a, b = xr.open_dataset(full), xr.open_dataset(resumed)
    np.testing.assert_array_equal(a.pressure.values, b.pressure.values)  # CPU: bit-identical
    np.testing.assert_array_equal(a.board_force.values, b.board_force.values)
    np.testing.assert_array_equal(a.particle_position.values, b.particle_position.values)


def test_cli_reports_bad_input_and_lists_the_design(capsys):
    from dem_warp.cli import main
    rc = main(["run", str(QUICKSTART), "--device", "cpu", "--set", "sensor.distance=0.5"])
    err = capsys.readouterr().err
    assert rc == 2 and "sensor.distance = 0.5" in err
    rc = main(["sweep", str(QUICKSTART), "--dry-run"])
    lines = capsys.readouterr().out.strip().splitlines()
    out = [ln for ln in lines if " -> " in ln]
    # single-factor design: 5 + 5 + 5 levels, the shared centre point once
    assert rc == 0 and len(out) == 13
    assert all("(~" in ln for ln in out) and lines[-1].startswith("design: 13 runs, ~")
    rc = main(["sweep", str(QUICKSTART), "--dry-run", "--distances", "--factors", "frequency"])
    out = [ln for ln in capsys.readouterr().out.strip().splitlines() if " -> " in ln]
    # physical sensor at every design distance beyond the board's travel + a particle diameter
    assert len(out) == 5 * 4  # 30, 60, 100, 140 mm (0 is the board face)


def test_sweep_through_an_executor_is_resumable(tiny_prepared, tmp_path):
    """The design's runs are independent tasks: submitted to an executor (here
    a one-thread pool; dask.distributed's client.get_executor() fits the same
    slot) they write one complete file each, and a second sweep skips them."""
    from concurrent.futures import ThreadPoolExecutor

    from dem_warp.sweep import run_sweep
    tmp, cfg, _ = tiny_prepared
    c = cfg.with_overrides([f"output.dir='{tmp_path}/sweep'", "design.frequency=[30.0, 40.0]", "time.duration=0.1"])
    with ThreadPoolExecutor(max_workers=1) as ex:
        outs = run_sweep(c, "cpu", factors=["frequency"], executor=ex, log=lambda m: None)
    assert len(outs) == 2 and all(xr.open_dataset(o).attrs["complete"] == 1 for o in outs)
    stamps = [o.stat().st_mtime_ns for o in outs]
    with ThreadPoolExecutor(max_workers=1) as ex:
        run_sweep(c, "cpu", factors=["frequency"], executor=ex, log=lambda m: None)
    assert [o.stat().st_mtime_ns for o in outs] == stamps  # complete runs are skipped


def test_prepare_keeps_the_bed_when_the_formed_bonds_refuse_dt(tmp_path):
    """The exact bond check (z_max bonds on one particle) can only follow
    settling; a dt it refuses must not throw the settled bed away: prepare
    saves the 0-moment state, records the bound, then raises naming the file.
    Bond stiffness chosen so the early check (z = 6) passes with 10 % margin:
    bound ~ 1/sqrt(S z), so any particle with z >= 8 bonds gives
    bound(z) = 1.1 dt sqrt(6/z) < dt."""
    from dem_warp.factory import check_bond_step
    from dem_warp.solver import bond_params, bond_time_step_bound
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
    from dem_warp.solver import bond_params, bond_time_step_bound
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
