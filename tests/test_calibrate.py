"""Calibration (dem_warp.calibrate): the file, the targets, the objective, the log, the search, the CLI."""
import math

import numpy as np
import pytest

from dem_warp.errors import ConfigError
from scenes import QUICKSTART


def _write(tmp, text, targets, name="cal.toml"):
    (tmp / "targets.csv").write_text(targets)
    p = tmp / name
    p.write_text(text.replace("SCENE", str(QUICKSTART)))
    return p


CAL = '''scene = "SCENE"
targets = "targets.csv"
budget = 6
out = "out"
[parameters."soil.bonds.normal_stiffness"]
low = "3e8 N/m3"
high = "1.2e9 N/m3"
scale = "log"
'''
TARGETS = "frequency_Hz,amplitude_mm,distance_mm,measured_kPa,uncertainty_kPa\n11,5,30,20.0,2.0\n11,5,100,5.0,\n13,5,30,25,\n"


def test_calibration_file_and_targets_in_si(tmp_path):
    """Bounds in the key's unit -> SI; the targets' mm / kPa columns -> m / Pa; a missing factor (depth)
    takes the scene's value; the unit box maps to the log scale and back."""
    from dem_warp.calibrate import load_calibration
    cal = load_calibration(_write(tmp_path, CAL, TARGETS))
    (p,) = cal.parameters
    assert (p.key, p.low, p.high, p.scale) == ("soil.bonds.normal_stiffness", 3e8, 1.2e9, "log")
    # log scale: u = (ln v - ln lo) / (ln hi - ln lo); the geometric mean sits at u = 1/2
    assert p.to_unit(6e8) == pytest.approx(0.5, rel=1e-12)
    assert p.from_unit(0.5) == pytest.approx(6e8, rel=1e-12)
    assert p.from_unit(p.to_unit(7.85e8)) == pytest.approx(7.85e8, rel=1e-12)
    t = cal.targets
    assert [x.distance for x in t] == pytest.approx([0.03, 0.1, 0.03])
    assert [x.measured for x in t] == pytest.approx([2e4, 5e3, 2.5e4])
    assert t[0].uncertainty == pytest.approx(2e3) and math.isnan(t[1].uncertainty)
    assert all(x.depth == cal.scene.soil.depth and x.amplitude == pytest.approx(0.005) for x in t)
    # two conditions (11 and 13 Hz), the first with probes at 30 and 100 mm
    conds = cal.conditions()
    assert [c[0][1] for c in conds] == [11.0, 13.0] and conds[0][1] == pytest.approx([0.03, 0.1])
    assert "probes.distances=[0.03, 0.1]" in cal.trial_runs()[0] and "sensor.enabled=false" in cal.trial_runs()[0]


def test_objective_is_the_weighted_rms_relative_error(tmp_path):
    """J = sqrt(sum w r^2 / sum w), r = (sim - meas) / meas, w = (meas / u)^2 with an uncertainty, else 1."""
    from dem_warp.calibrate import FAILED, load_calibration
    cal = load_calibration(_write(tmp_path, CAL, TARGETS))
    sim = [22e3, 4e3, 25e3]
    r = np.array([0.1, -0.2, 0.0])
    w = np.array([(20.0 / 2.0) ** 2, 1.0, 1.0])
    assert cal.objective(sim) == pytest.approx(math.sqrt(np.sum(w * r ** 2) / np.sum(w)), rel=1e-12)
    assert cal.objective([22e3, float("nan"), 25e3]) == FAILED


@pytest.mark.parametrize("text, targets, key", [
    (CAL.replace('scale = "log"', 'scale = "cubic"'), TARGETS, "scale"),
    (CAL.replace('low = "3e8 N/m3"', 'low = "3e8 Pa"'), TARGETS, "low"),
    (CAL.replace("soil.bonds.normal_stiffness", "soil.bonds.stiffness"), TARGETS, "soil.bonds.stiffness"),
    (CAL.replace('high = "1.2e9 N/m3"', 'high = "1e8 N/m3"'), TARGETS, "parameters"),
    (CAL.replace("budget = 6", "budget = 0"), TARGETS, "budget"),
    (CAL.replace("budget = 6", 'budget = 6\nmethod = "newton"'), TARGETS, "method"),
    (CAL + "colour = 1\n", TARGETS, "colour"),
    (CAL.replace("budget = 6", 'budget = 6\nsensor = "gauge"'), TARGETS, "sensor"),
    (CAL.replace("budget = 6", 'budget = 6\ncolour = "blue"'), TARGETS, "colour"),
    (CAL, TARGETS.replace("measured_kPa", "measured_psi"), "column"),
    (CAL, "frequency_Hz,distance_mm\n11,30\n", "columns"),
    (CAL, TARGETS.replace("11,5,100,5.0,", "11,5,100,x,"), "line 3"),
    (CAL, TARGETS.replace("11,5,100,5.0,", "11,5,100,-5.0,"), "measured"),
    # a corner of the box beyond the bond stability bound of the scene's dt
    (CAL.replace('high = "1.2e9 N/m3"', 'high = "1e11 N/m3"'), TARGETS, "corner of the search box"),
])
def test_bad_calibration_input_is_one_line_naming_the_key(tmp_path, text, targets, key):
    from dem_warp.calibrate import load_calibration
    with pytest.raises(ConfigError) as e:
        load_calibration(_write(tmp_path, text, targets))
    assert key in str(e.value) and "\n" not in str(e.value)


def test_set_file_round_trip_of_best_toml(tmp_path):
    """best.toml (dotted TOML keys, an interaction pair quoted) read back as --set overrides gives the scene
    those values."""
    from dem_warp.calibrate import toml_key
    from dem_warp.scene import load_scene, load_set_file
    f = tmp_path / "best.toml"
    f.write_text(f"{toml_key('soil.bonds.normal_stiffness')} = 812345678.5\n"
                 f"{toml_key('interactions.soil/steel.static_friction')} = 0.375\n")
    assert toml_key("interactions.soil/steel.static_friction") == 'interactions."soil/steel".static_friction'
    cfg = load_scene(QUICKSTART, load_set_file(f))
    assert cfg.soil.bonds.normal_stiffness == 812345678.5
    assert {(a, b): i.static_friction for a, b, i in cfg.interactions}[("soil", "steel")] == 0.375
    (tmp_path / "bad.toml").write_text("soil.depth = = 3")
    with pytest.raises(ConfigError, match="--set-file"):
        load_set_file(tmp_path / "bad.toml")


@pytest.mark.parametrize("method", ["direct", "nelder-mead"])
def test_search_finds_the_minimum_of_a_closed_form_within_its_budget(method):
    """f(u) = sum (u - u*)^2 over the unit box, u* = (0.3, 0.7): the search gets within 0.02 of u* in 60
    evaluations, and the budget (an exception from f) ends it at exactly that many."""
    from dem_warp.calibrate import _Budget, search
    target = np.array([0.3, 0.7])
    seen = []

    def f(u):
        if len(seen) >= 60:
            raise _Budget
        seen.append(np.array(u, float))
        return float(np.sum((np.asarray(u) - target) ** 2))
    with pytest.raises(_Budget):
        search(f, 2, method, x0=[0.5, 0.5], max_evaluations=10000)
    assert len(seen) == 60
    best = min(seen, key=lambda u: np.sum((u - target) ** 2))
    assert np.max(np.abs(best - target)) < 0.02
    assert all(np.all((u >= 0) & (u <= 1)) for u in seen)  # never outside the box


G0 = 9.6e6  # the quickstart soil's shear modulus [Pa]: the value the calibration must recover


def test_calibration_recovers_the_shear_modulus_behind_its_targets_and_resumes_from_its_log(tmp_path):
    """Targets made by the project itself: the tiny bed driven quasi-statically (6 and 8 Hz, A = 2 mm), peak
    pressures at 25 and 70 mm with the soil's shear modulus G0 = 9.6 MPa.  A calibration of G over
    [4.8, 24] MPa (log scale; G0 is not the box centre) on 2 worker processes, stopped after 4 trials and
    started again with a budget of 10, repeats none of the 4 and recovers G0 within 10 %.
    Why 10 %: at these frequencies the peaks grow smoothly with G, d ln p / d ln G ~ 0.3-0.4 (the table in
    docs/calibration.md), so a 10 % error in G is a 3-4 % error in p, resolved by the 10 trials."""
    pytest.importorskip("distributed")
    from dem_warp.calibrate import calibrate, load_calibration
    from dem_warp.scene import load_set_file
    from dem_warp.sweep import run_sweep
    from scenes import TINY
    ov = TINY + [f"output.dir='{tmp_path}/runs'", f"output.prepared_dir='{tmp_path}/prepared'", "time.duration=0.85",
                 "probes.radius=0.02", "probes.distances=[0.025, 0.07]"]
    text = (f'scene = "{QUICKSTART}"\ntargets = "targets.csv"\nbudget = BUDGET\ncycles = 4\nout = "cal"\n'
            f'overrides = {ov!r}\n'
            '[parameters."materials.soil.shear_modulus"]\nlow = "4.8 MPa"\nhigh = "24 MPa"\nscale = "log"\n')
    rows = [(f, d) for f in (6.0, 8.0) for d in (25, 70)]
    (tmp_path / "targets.csv").write_text("frequency_Hz,distance_mm,measured_Pa\n" +
                                          "".join(f"{f},{d},1.0\n" for f, d in rows))
    cal_file = tmp_path / "cal.toml"
    cal_file.write_text(text.replace("BUDGET", "4"))
    cal = load_calibration(cal_file)
    truth = cal.trial_scene([G0])
    run_sweep(truth, "cpu", runs=cal.trial_runs(), progress=False, log=lambda m: None)
    measured = cal.simulated(truth)
    assert all(p > 500.0 for p in measured)  # a response well above zero at every target
    (tmp_path / "targets.csv").write_text("frequency_Hz,distance_mm,measured_Pa\n" +
                                          "".join(f"{f},{d},{m!r}\n" for (f, d), m in zip(rows, measured)))
    msgs = []
    first = calibrate(load_calibration(cal_file), "cpu", workers=2, log=msgs.append)
    assert (first.trials, first.ran) == (4, 4)
    logged = (tmp_path / "cal" / "trials.csv").read_text().splitlines()
    cal_file.write_text(text.replace("BUDGET", "10"))
    res = calibrate(load_calibration(cal_file), "cpu", workers=2, log=msgs.append)
    assert (res.trials, res.ran) == (10, 6)  # the first 4 came from the log
    import csv
    with open(tmp_path / "cal" / "trials.csv") as fh:  # every trial ran its own runs (no task shared by key)
        assert [r["status"] for r in csv.DictReader(fh)] == ["ok"] * 10
    assert (tmp_path / "cal" / "trials.csv").read_text().splitlines()[:5] == logged
    g = res.best["materials.soil.shear_modulus"]
    assert abs(g / G0 - 1) < 0.10, g
    assert res.objective < 0.05
    assert any("best" in m and "trial 10 (10/10)" in m for m in msgs)
    # the best parameters as an override file for dem-warp run --set-file
    assert load_set_file(tmp_path / "cal" / "best.toml") == [f"materials.soil.shear_modulus={g!r}"]
    assert (tmp_path / "cal" / "parity.png").stat().st_size > 10_000
    table = res.table
    assert list(table.relative_error.round(12)) == list(((table.simulated_Pa - table.measured_Pa)
                                                         / table.measured_Pa).round(12))


def test_interaction_override_either_order_and_unknown_pair():
    """--set interactions.A/B.field sets the pair (A, B) or (B, A); an unknown pair names the known ones."""
    from dem_warp.scene import load_scene
    c = load_scene(QUICKSTART, ["interactions.steel/soil.static_friction=0.5"])
    c = c.with_overrides(["interactions.soil/soil.rolling_friction=0.2"])
    got = {(a, b): (i.static_friction, i.rolling_friction) for a, b, i in c.interactions}
    assert got[("soil", "steel")] == (0.5, 0.09) and got[("soil", "soil")] == (0.42, 0.2)
    with pytest.raises(ConfigError, match="pairs: .*soil/plastic"):
        load_scene(QUICKSTART, ["interactions.soil/wood.static_friction=0.5"])


def test_physical_sensor_trials_read_the_sensor_at_each_target_distance(tmp_path):
    """sensor = "physical": one run per target distance > 0 with the sensor buried there (the board face in
    each), and each target's simulated value is that run's sensor (or board-face) peak -- the same number
    analysis.peak_pressure gives from the run file."""
    import xarray as xr

    from dem_warp.analysis.core import peak_pressure
    from dem_warp.calibrate import load_calibration
    from dem_warp.output import default_output
    from dem_warp.sweep import run_sweep
    from scenes import TINY
    ov = TINY + [f"output.dir='{tmp_path}/runs'", f"output.prepared_dir='{tmp_path}/prepared'", "time.duration=0.1"]
    (tmp_path / "targets.csv").write_text("frequency_Hz,distance_mm,measured_kPa\n30,0,10\n30,40,5\n")
    (tmp_path / "cal.toml").write_text(
        f'scene = "{QUICKSTART}"\ntargets = "targets.csv"\nsensor = "physical"\ncycles = 2\nout = "cal"\n'
        f'overrides = {ov!r}\n[parameters."materials.soil.shear_modulus"]\nlow = "8 MPa"\nhigh = "12 MPa"\n')
    cal = load_calibration(tmp_path / "cal.toml")
    (run,) = cal.trial_runs()
    assert "sensor.enabled=true" in run and "sensor.distance=0.04" in run and "probes.distances=[0.0]" in run
    cfg = cal.trial_scene([9.6e6])
    run_sweep(cfg, "cpu", runs=cal.trial_runs(), progress=False, log=lambda m: None)
    sim = cal.simulated(cfg)
    with xr.open_dataset(default_output(cfg.with_overrides(run))) as ds:
        assert list(ds.kind.values) == ["board", "sensor"]
        pk = peak_pressure(ds.pressure, 30.0, cycles=2).values
    assert sim == [float(pk[0]), float(pk[1])]
