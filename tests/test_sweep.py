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
