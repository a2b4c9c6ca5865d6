"""The design as independent tasks through an executor, resumable (dem_warp.sweep)."""
import xarray as xr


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


def test_a_design_file_full_factorial_and_single_factor(tmp_path):
    """--design FILE: a full factorial of 2 amplitudes x 2 frequencies is 4 runs, every combination once;
    the same levels single-factor are 3 (the scene's own condition once); the study's single-factor design
    written as a file gives design_runs' list; a bad key or level is one error naming the file and key."""
    import pytest

    from dem_warp.errors import ConfigError
    from dem_warp.scene import load_scene
    from dem_warp.sweep import design_runs, load_design
    from scenes import QUICKSTART
    cfg = load_scene(QUICKSTART)
    f = tmp_path / "d.toml"
    a0, f0 = cfg.board.amplitude, cfg.board.frequency
    f.write_text(f'design = "full-factorial"\n[factors]\namplitude = ["{a0 * 1000:g} mm", "7 mm"]\n'
                 f'frequency = [{f0:g}, 17]\n')
    runs = load_design(f, cfg)
    conds = {(float(r[0].split("=")[1]), float(r[1].split("=")[1])) for r in runs}
    assert len(runs) == 4 and conds == {(a0, f0), (a0, 17.0), (0.007, f0), (0.007, 17.0)}
    assert all(r[-1] == "sensor.enabled=false" for r in runs)
    f.write_text(f.read_text().replace("full-factorial", "single-factor"))
    assert len(load_design(f, cfg)) == 3
    levels = lambda v, u: ", ".join(f'"{x}{u}"' for x in v)  # noqa: E731
    f.write_text(f'[factors]\namplitude = [{levels(cfg.design.amplitude, " m")}]\n'
                 f'frequency = [{levels(cfg.design.frequency, " Hz")}]\ndepth = [{levels(cfg.design.depth, " m")}]\n')
    assert load_design(f, cfg) == design_runs(cfg)
    f.write_text('sensor = "distances"\ndistances = ["60 mm", "100 mm"]\n[factors]\nfrequency = [13, 17]\n')
    runs = load_design(f, cfg)
    assert len(runs) == 4 and {r[3] for r in runs} == {"sensor.distance=0.06", "sensor.distance=0.1"}
    for text, key in (('[factors]\nwobble = [1]\n', "factors.wobble"), ('desing = "x"\n[factors]\nfrequency = [1]\n', "desing"),
                      ('[factors]\namplitude = ["5 Hz"]\n', "factors.amplitude[0]")):
        f.write_text(text)
        with pytest.raises(ConfigError, match=key.replace("[", r"\[").replace("]", r"\]")) as e:
            load_design(f, cfg)
        assert "d.toml" in str(e.value)


def test_sweep_report_analyzes_the_design_at_the_end(tiny_prepared, tmp_path):
    """`dem-warp sweep ... --report DIR` runs the design, then writes the analysis of its runs (the peak
    table holds every run of the design, once)."""
    import pandas as pd

    from dem_warp.cli import main
    from scenes import QUICKSTART, TINY
    tmp, cfg, _ = tiny_prepared
    sets = TINY + [f"output.dir='{tmp_path}/runs'", f"output.prepared_dir='{tmp}/prepared'",
                   "design.frequency=[30.0, 40.0]", "time.duration=0.25", "output.snapshot_cycle=-1"]
    argv = ["sweep", str(QUICKSTART), "--device", "cpu", "--no-progress", "--factors", "frequency",
            "--report", str(tmp_path / "report")]
    for s in sets:
        argv += ["--set", s]
    assert main(argv) == 0
    tab = pd.read_csv(tmp_path / "report" / "peak_pressure.csv")
    assert sorted(tab.frequency.unique()) == [30.0, 40.0] and tab.run.nunique() == 2
