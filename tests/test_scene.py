"""Scenes: TOML with units, overrides, validation that names the key, STL geometry."""
import numpy as np
import pytest

from dem_warp import geometry
from dem_warp.errors import ConfigError
from dem_warp.scene import load_scene
from dem_warp.units import parse

from scenes import QUICKSTART, ROOT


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
    ("materials.steel.rigid=3", "materials.steel.rigid"),
    ("materials.soil.rigid=true", "materials.soil.rigid"),  # only walls may be rigid
    ("contact.normal_force='clip'", "contact.normal_force"),
    # the scene's sizes changed while its meshes (bin.stl_dir) stayed: soil would fill outside the walls
    ("bin.size=[0.48, 0.12, 0.16]", "bin.size"),
    ("board.size=[0.005, 0.05, 0.03]", "board.size"),
    ("sensor.diameter=0.03", "sensor.diameter"),
    ("output.snapshot_cycle=1000", "output.snapshot_cycle"),  # past the run's last cycle
])
def test_bad_scene_values_name_the_key(override, key):
    with pytest.raises(ConfigError) as e:
        load_scene(QUICKSTART, [override])
    assert e.value.key == key
    assert key in str(e.value)


def test_a_rigid_wall_material_from_the_scene():
    """materials.X.rigid = true reaches the model: the soil-steel pair's E* is the soil's own,
    1/E* = (1 - nu_s^2)/E_s (the wall's compliance dropped)."""
    from dem_warp.factory import build_model
    cfg = load_scene(QUICKSTART, ["materials.steel.rigid=true"])
    assert cfg.materials["steel"].rigid and not cfg.materials["soil"].rigid
    assert "rigid" not in cfg.to_dict()["materials"]["soil"]  # unset: file names of existing scenes unchanged
    m = build_model(cfg, np.array([[0.05, 0.05, 0.05]]), np.array([cfg.soil.radius]), "cpu")
    soil = cfg.materials["soil"]
    names = list(cfg.materials)
    e_star = m.pair_params.numpy()["E_star"].reshape(m.material_count, m.material_count)
    e_pair = e_star[names.index("soil"), names.index("steel")]
    assert e_pair == pytest.approx(soil.youngs_modulus / (1 - soil.poisson_ratio**2), rel=1e-6)  # float32 table
    assert e_star[names.index("soil"), names.index("plastic")] < e_pair  # an elastic wall stays compliant


def test_the_clipped_normal_force_from_the_scene_reaches_the_pair_table():
    """[contact] normal_force = "clipped": every pair's beta is clipped_beta(e) and clip = 1; the default
    scene keeps beta(e), clip = 0 and its file-name hashes."""
    from dem_warp.factory import build_model
    from dem_warp.laws.normal import clipped_beta, damping_beta
    x = np.array([[0.05, 0.05, 0.05]])
    base = load_scene(QUICKSTART)
    cfg = load_scene(QUICKSTART, ["contact.normal_force='clipped'"])
    assert cfg.preparation_key() != base.preparation_key() and "contact" not in base.to_dict()
    names = list(cfg.materials)
    i = names.index("soil")
    e = [it.restitution for a, b, it in cfg.interactions if a == b == "soil"][0]
    for c, beta in ((base, damping_beta(e)), (cfg, clipped_beta(e))):
        m = build_model(c, x, np.array([c.soil.radius]), "cpu")
        pp = m.pair_params.numpy()
        k = i * m.material_count + i
        assert pp["beta"][k] == pytest.approx(beta, rel=1e-6) and pp["clip"][k] == int(c is cfg)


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


def test_the_calibrated_study_option_changes_only_its_four_keys():
    """scenes/options/study-calibrated.toml (docs/reproduction.md, 'What is decided'), applied to the study's
    scene as `--set-file` does: bonds that break at 300 kPa in tension and in shear (sigma_c = tau_c = 3e5 Pa),
    the sensor read over its whole surface, its own output folder -- and nothing else of the study's scene
    changed (the same dotted-key comparison a run's resume uses)."""
    import json

    from dem_warp.scene import load_scene, load_set_file
    from scenes import ROOT
    study = load_scene(ROOT / "scenes" / "study.toml")
    opts = load_set_file(ROOT / "scenes" / "options" / "study-calibrated.toml")
    cal = load_scene(ROOT / "scenes" / "study.toml", overrides=opts)
    assert cal.soil.bonds.critical_normal_stress == 3.0e5 and cal.soil.bonds.critical_shear_stress == 3.0e5
    assert cal.sensor.reading == "surface" and study.sensor.reading == "face"
    assert cal.output.dir != study.output.dir

    def flat(d, prefix=""):
        for k, v in d.items():
            if isinstance(v, dict):
                yield from flat(v, f"{prefix}{k}.")
            else:
                yield f"{prefix}{k}", v
    a, b = dict(flat(json.loads(study.to_json()))), dict(flat(json.loads(cal.to_json())))
    changed = {k for k in a.keys() | b.keys() if a.get(k) != b.get(k) and k != "source"}
    assert changed == {"soil.bonds.critical_normal_stress", "soil.bonds.critical_shear_stress", "sensor.reading",
                       "output.dir"}


def test_the_coarse_study_scene_is_the_study_scaled_to_8_mm():
    """scenes/study_coarse.toml (docs/reproduction.md): the study's bin, board, materials and interactions;
    the radius and the bond radius doubled, the bond stiffness per area halved (modulus ~ S R kept), the
    critical stresses kept; its step within the bonds' bound for the most bonds a packing can give one
    particle at the doubled radius (the bound ~ R: twice the full scene's); probes that touch accepted."""
    from dem_warp.factory import check_bond_step
    full = load_scene(ROOT / "scenes" / "study.toml")
    c = load_scene(ROOT / "scenes" / "study_coarse.toml")
    assert c.bin == full.bin and c.board == full.board and c.materials == full.materials
    assert c.interactions == full.interactions and c.soil.depth == full.soil.depth
    assert c.soil.radius == pytest.approx(2 * full.soil.radius)
    b, f = c.soil.bonds, full.soil.bonds
    assert b.radius == pytest.approx(2 * f.radius)
    assert b.normal_stiffness * c.soil.radius == pytest.approx(f.normal_stiffness * full.soil.radius)
    assert b.shear_stiffness * c.soil.radius == pytest.approx(f.shear_stiffness * full.soil.radius)
    assert (b.critical_normal_stress, b.critical_shear_stress) == (f.critical_normal_stress, f.critical_shear_stress)
    worst_coarse, worst_full = check_bond_step(c), check_bond_step(full)
    assert worst_coarse == pytest.approx(2 * worst_full, rel=1e-9)
    assert c.dt <= worst_coarse and c.dt == pytest.approx(2 * full.dt)
    ds = sorted(c.probes.distances)
    assert min(np.diff(ds[1:])) == pytest.approx(2 * c.probes.radius)  # touching, not overlapping
