"""Results are never lost or silently replaced; faults are one-line messages (issue 10).

The output-protection checks come before any computing, so these tests need
no simulation: a complete run file is a small synthetic dataset at the
output path.  The CLI cases run ``dem-warp`` as a subprocess and assert its
exit code and message.
"""
import os
import subprocess
import sys

import numpy as np
import pytest

from dem_warp.analysis.synthetic import synthetic_run
from dem_warp.errors import ConfigError, OutputError
from dem_warp.output import RunLock, is_complete
from dem_warp.runner import Run
from dem_warp.scene import load_scene
from scenes import QUICKSTART, ROOT, tiny


def cli(*args, cwd=None):
    r = subprocess.run([sys.executable, "-m", "dem_warp.cli", *args], capture_output=True, text=True, cwd=cwd or ROOT,
                       timeout=300)
    return r.returncode, r.stdout, r.stderr


def complete_file(path, value=1):
    ds = synthetic_run()
    ds.attrs["complete"] = value
    ds.attrs["samples_written"] = ds.sizes["time"] if value else 100
    if not value:  # a stopped run's file holds the samples written so far
        ds = ds.isel(time=slice(0, 100))
    path.parent.mkdir(parents=True, exist_ok=True)
    ds.to_netcdf(path)
    return path


def test_complete_run_is_never_overwritten(tmp_path):
    out = complete_file(tmp_path / "runs" / "done.nc")
    before = out.read_bytes()
    run = Run(tiny(tmp_path), "cpu", out=out, progress=False, log=lambda m: None)
    with pytest.raises(OutputError, match="complete run") as e:
        run.execute()
    assert str(out) in str(e.value) and "--force" in str(e.value)
    msgs = []
    run.log = msgs.append
    assert run.execute(resume=True) == out  # resume on a complete run: nothing to do, and it says so
    assert any("already complete" in m for m in msgs)
    assert out.read_bytes() == before and is_complete(out)
    assert not (tmp_path / "prepared").exists()  # nothing was computed


def test_cli_refuses_a_complete_output_with_one_line(tmp_path):
    out = complete_file(tmp_path / "done.nc")
    rc, _, err = cli("run", str(QUICKSTART), "--device", "cpu", "--out", str(out), "--no-progress")
    assert rc == 2
    last = err.strip().splitlines()[-1]
    assert last.startswith("dem-warp: error:") and str(out) in last and "--force" in last
    assert "Traceback" not in err


def test_second_writer_refuses_while_the_first_holds_the_lock(tmp_path):
    out = tmp_path / "r.nc"
    holder = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        (tmp_path / "r.nc.lock").write_text(str(holder.pid))
        run = Run(tiny(tmp_path), "cpu", out=out, progress=False, log=lambda m: None)
        with pytest.raises(OutputError, match=f"pid {holder.pid}"):
            run.execute()
    finally:
        holder.kill()
        holder.wait()
    # the holder is gone: its lock is stale and is taken over, then released
    with RunLock(out) as lock:
        assert lock.path.read_text() == str(os.getpid())
    assert not lock.path.exists()


def test_unwritable_output_folder_is_found_before_computing(tmp_path):
    blocker = tmp_path / "afile"
    blocker.write_text("")
    run = Run(tiny(tmp_path), "cpu", out=blocker / "r.nc", progress=False, log=lambda m: None)
    with pytest.raises(OutputError, match="cannot write"):
        run.execute()
    assert not (tmp_path / "prepared").exists()


@pytest.mark.parametrize("override,key", [("bin.stl_dir='no/such/dir'", "bin.stl_dir"),
                                          ("board.stl='no_board.stl'", "board.stl")])
def test_missing_geometry_is_a_validation_error(override, key):
    with pytest.raises(ConfigError) as e:
        load_scene(QUICKSTART, [override])
    assert e.value.key == key and "not found" in str(e.value)


def test_geometry_folder_lacking_a_file_is_named(tmp_path):
    import shutil
    src = ROOT / "scenes" / "geometry" / "quickstart"
    shutil.copytree(src, tmp_path / "geo")
    (tmp_path / "geo" / "sensor.stl").unlink()
    with pytest.raises(ConfigError, match="sensor.stl"):
        load_scene(QUICKSTART, [f"bin.stl_dir='{tmp_path / 'geo'}'"])


def test_unknown_device_is_one_line_naming_the_devices():
    rc, _, err = cli("run", str(QUICKSTART), "--device", "cuda:7", "--no-progress")
    assert rc == 2
    last = err.strip().splitlines()[-1]
    assert "--device" in last and "cuda:7" in last and "devices here: cpu" in last
    assert "Traceback" not in err
    rc, _, err = cli("--debug", "run", str(QUICKSTART), "--device", "cuda:7", "--no-progress")
    assert rc != 0 and "Traceback" in err and "ConfigError" in err  # --debug: the traceback too


def test_analyze_skips_an_incomplete_run_and_names_it(tmp_path):
    from dem_warp.analysis.report import analyze_runs
    good = []
    for a in (0.005, 0.01):
        ds = synthetic_run(amplitude=a, distances=(0.0, 0.1, 0.2, 0.3, 0.4, 0.5))
        ds.attrs["samples_written"] = ds.sizes["time"]
        good.append(tmp_path / f"A{a}.nc")
        ds.to_netcdf(good[-1])
    bad = complete_file(tmp_path / "partial.nc", value=0)
    msgs = []
    analyze_runs(good + [bad], tmp_path / "report", log=msgs.append)
    warn = [m for m in msgs if "skipped" in m]
    assert len(warn) == 1 and str(bad) in warn[0] and "100 of 1000 samples" in warn[0]
    import pandas as pd
    tab = pd.read_csv(tmp_path / "report" / "peak_pressure.csv")
    assert len(tab.run.unique()) == 2


def test_analyze_partial_reads_an_incomplete_run_over_what_it_holds(tmp_path):
    """A run stopped (or still going) at sample 400 of 1000 holds floor(0.4 s x 11 Hz) = 4 whole cycles:
    `dem-warp analyze --partial --cycles 3` gives the peaks of cycles 1-3, the same as the complete run's
    record cut at 0.4 s gives with start_cycle=1 (p = P(d) s(t), s of unit peak: peak = P(d) to the
    sampling's 1 - cos(2 pi f / f_s / 2) ~ 6e-4), also beside a complete run of another condition (records
    of different lengths); the log and summary.json say it is incomplete, and without --partial the run is
    skipped with a hint naming the option."""
    import json

    import pandas as pd

    from dem_warp.analysis import peak_pressure
    from dem_warp.cli import main
    full = synthetic_run(distances=(0.0, 0.1, 0.2, 0.3, 0.4, 0.5))
    cut = full.isel(time=slice(0, 400))
    cut.attrs.update(complete=0, samples_written=400)
    f = tmp_path / "stopped.nc"
    cut.to_netcdf(f)
    msgs = []
    from dem_warp.analysis.report import analyze_runs
    with pytest.raises(ConfigError, match="long enough"):
        analyze_runs([f], tmp_path / "skip", log=msgs.append)
    assert "--partial" in msgs[0] and "400 of 1000 samples" in msgs[0]
    assert main(["analyze", str(f), "--out", str(tmp_path / "rep"), "--partial", "--cycles", "3"]) == 0
    tab = pd.read_csv(tmp_path / "rep" / "peak_pressure.csv").sort_values("distance")
    want = peak_pressure(full.pressure.isel(time=slice(0, 400)), 11.0, cycles=3, start_cycle=1)
    np.testing.assert_allclose(tab.peak_pressure_Pa.values, want.values, rtol=1e-12)
    np.testing.assert_allclose(tab.peak_pressure_Pa.values, 40e3 * np.exp(-8.0 * tab.distance.values), rtol=1e-3)
    summary = json.loads((tmp_path / "rep" / "summary.json").read_text())
    assert summary["incomplete"] == {str(f): {"samples_written": 400, "samples_due": 1000}}
    # beside a complete run of another condition (records of different lengths): each over its own samples
    synthetic_run(amplitude=0.005, distances=(0.0, 0.1, 0.2, 0.3, 0.4, 0.5)).to_netcdf(tmp_path / "other.nc")
    analyze_runs([tmp_path / "other.nc", f], tmp_path / "mixed", cycles=3, partial=True, log=lambda m: None)
    mixed = pd.read_csv(tmp_path / "mixed" / "peak_pressure.csv")
    got = mixed[mixed.run == "stopped"].sort_values("distance").peak_pressure_Pa.values
    np.testing.assert_allclose(got, want.values, rtol=1e-12)
    assert len(mixed[mixed.run == "other"]) == 6
    # too little even for --partial: named, with what would do
    msgs = []
    with pytest.raises(ConfigError):
        analyze_runs([f], tmp_path / "rep2", partial=True, log=msgs.append)
    assert "wait for more of the run" in msgs[-1] and "--cycles 3" in msgs[-1]


def test_prepare_that_times_out_moving_says_so_and_records_it(tmp_path):
    from dem_warp import checkpoint
    from dem_warp.factory import prepare
    cfg = tiny(tmp_path, ["prepare.settle_time=0.005"])  # 5 ms: the fill is still falling
    msgs = []
    path = prepare(cfg, "cpu", progress=False, log=msgs.append)
    warn = [m for m in msgs if "did not come to rest" in m]
    assert len(warn) == 1 and "velocity_threshold" in warn[0] and "settle_time" in warn[0]
    _, attrs = checkpoint.load(path)
    assert attrs["settled"] == 0 and attrs["settle_rms_speed"] > cfg.prepare.velocity_threshold
    assert np.isfinite(attrs["settle_rms_speed"])


def test_progress_without_a_terminal_is_log_lines():
    """Not on a terminal: one line every `every` seconds with done/total, rate and ETA."""
    import io
    from dem_warp.progress import LogProgress
    clock = iter(np.arange(0.0, 100.0, 1.0))  # 1 s of wall time a call
    buf = io.StringIO()
    p = LogProgress(1000, "run", every=10.0, file=buf, clock=lambda: next(clock))
    for _ in range(50):
        p.update(10)  # 10 steps a second of wall time
        p.set_postfix(t="0.1s")
    p.close()
    lines = buf.getvalue().splitlines()
    assert len(lines) == 5 + 1  # every 10 s over 50 s, and the closing line
    assert lines[0].startswith("run: 100/1000 steps (10 %), 10 steps/s, ETA 1m30s t=0.1s")


def test_cli_run_not_on_a_terminal_logs_progress(tmp_path):
    """The tiny scene through the CLI with stderr a pipe: progress lines appear (every 0 s here)."""
    import os as _os
    env = dict(_os.environ, DEM_WARP_PROGRESS_EVERY="0")
    args = ["run", str(QUICKSTART), "--device", "cpu", "--out", str(tmp_path / "r.nc")]
    for o in __import__("scenes").TINY + [f"output.dir='{tmp_path}/runs'", f"output.prepared_dir='{tmp_path}/prepared'",
                                          "time.duration=0.05", "output.snapshot_cycle=-1"]:
        args += ["--set", o]
    r = subprocess.run([sys.executable, "-m", "dem_warp.cli", *args], capture_output=True, text=True, cwd=ROOT,
                       env=env, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    prog = [ln for ln in r.stderr.splitlines() if " steps (" in ln and "ETA" in ln]
    assert any(ln.startswith("settle:") for ln in prog) and any("quickstart_" in ln for ln in prog)
    # the inserted sensor's relaxation shows progress too (at full scale on the CPU it lasts ~10 min)
    relax = [ln for ln in prog if "quickstart_" in ln and "relax=" in ln]
    assert relax and relax[-1].split("relax=")[1].startswith("20.0/20ms"), prog


def test_corrupt_prepared_state_is_one_line_naming_it(tmp_path):
    """A truncated 0-moment state found by `run`: exit 2, the file named, what to do; no traceback."""
    from dem_warp.factory import prepared_path
    over = __import__("scenes").TINY + [f"output.dir='{tmp_path}/runs'", f"output.prepared_dir='{tmp_path}/prepared'"]
    cfg = tiny(tmp_path)
    bad = prepared_path(cfg)
    bad.parent.mkdir(parents=True)
    bad.write_bytes(b"CDF\x01 truncated")
    args = ["run", str(QUICKSTART), "--device", "cpu", "--no-progress"]
    for o in over:
        args += ["--set", o]
    rc, _, err = cli(*args)
    assert rc == 2 and "Traceback" not in err
    last = err.strip().splitlines()[-1]
    assert str(bad) in last and "corrupt or truncated" in last and "dem-warp prepare" in last


def test_dry_run_estimate_is_particles_times_steps_over_the_recorded_rate(tmp_path):
    """wall ~ N (steps of the run + of the preparation, the first time a state is needed) / rate."""
    import math
    from dem_warp.sweep import RATE, estimate_particles, estimate_wall
    cfg = tiny(tmp_path)
    n = estimate_particles(cfg)  # no prepared state: the fill volume at packing 0.58
    assert n == int(0.16 * 0.08 * cfg.fill_height * 0.58 / (4 / 3 * math.pi * cfg.soil.radius ** 3))
    run_steps = (cfg.time.sensor_relax_time + cfg.time.duration) / cfg.dt
    prep_steps = cfg.prepare.overfill * cfg.prepare.settle_time / cfg.settle_dt + cfg.prepare.relax_time / cfg.dt
    seen = set()
    assert estimate_wall(cfg, "cpu", seen) == pytest.approx(n * (run_steps + prep_steps) / RATE["cpu"])
    assert estimate_wall(cfg, "cuda", seen) == pytest.approx(n * run_steps / RATE["cuda"])  # prepared once only


def test_complete_output_of_another_scene_names_the_difference(tmp_path):
    """Same factor values, other geometry: the run file name is the same, and the refusal says what differs."""
    import json
    out = complete_file(tmp_path / "runs" / "done.nc")
    import xarray as xr
    with xr.open_dataset(out) as ds:
        ds = ds.load()
    ds.attrs["scene_json"] = json.dumps(tiny(tmp_path, ["bin.size=[0.18, 0.08, 0.10]"]).to_dict(), sort_keys=True,
                                        default=str)
    ds.to_netcdf(out)
    run = Run(tiny(tmp_path), "cpu", out=out, progress=False, log=lambda m: None)
    with pytest.raises(OutputError, match=r"different scene \(differs in bin.size"):
        run.execute()


@pytest.mark.skipif(not __import__("warp").is_cpu_available(),
                    reason="this Warp has no CPU device (a build without its CPU compiler, as staged on the GPU machine)")
def test_cpu_run_does_not_show_the_cuda_driver_warning(tmp_path):
    """`--device cpu` on a machine without a GPU: no 'CUDA driver' warning from Warp's native library."""
    out = complete_file(tmp_path / "done.nc")
    rc, _, err = cli("run", str(QUICKSTART), "--device", "cpu", "--out", str(out), "--no-progress")
    assert rc == 2 and "complete run" in err  # Warp was initialised (the device was checked), then refused
    assert "CUDA driver" not in err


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


def test_kernel_compilation_is_announced_before_it_starts(monkeypatch):
    """A kernel cache without any build of dem_warp's kernels means a compile of ~15 s: load_kernels says so
    before loading (here the cache is made to look empty; the modules themselves load from the real cache)."""
    import os

    from dem_warp import solver
    monkeypatch.setattr(solver, "_LOADED", set())
    real = os.listdir
    monkeypatch.setattr(os, "listdir", lambda p: [] if p == solver.wp.config.kernel_cache_dir else real(p))
    msgs = []
    solver.load_kernels("cpu", msgs.append)
    assert msgs and msgs[0].startswith("kernels: compiling for cpu (first use")
    msgs.clear()
    solver.load_kernels("cpu", msgs.append)  # once per device and process
    assert msgs == []
    monkeypatch.setattr(solver, "_LOADED", set())
    monkeypatch.setattr(os, "listdir", real)
    solver.load_kernels("cpu", msgs.append)  # cached builds: nothing to say
    assert msgs == []


def test_analyze_rebuilds_the_published_peak_table_from_the_kept_runs(tmp_path):
    """`dem-warp analyze data/study` (the full-scale runs kept with the code, written on the GPU machine)
    ends normally -- it used to die in libnetcdf/HDF5 reopening a file after the multi-file read -- and
    its peak table is docs/results/peak_pressure.csv, the one the results page quotes."""
    import subprocess
    import sys

    import pandas as pd
    from scenes import ROOT
    r = subprocess.run([sys.executable, "-m", "dem_warp.cli", "analyze", str(ROOT / "data" / "study"), "--out",
                        str(tmp_path)], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    key = ["run", "distance"]
    new = pd.read_csv(tmp_path / "peak_pressure.csv").sort_values(key).reset_index(drop=True)
    old = pd.read_csv(ROOT / "docs" / "results" / "peak_pressure.csv").sort_values(key).reset_index(drop=True)
    pd.testing.assert_frame_equal(new, old)


@pytest.mark.parametrize("kept", ["cpu_level0", "cpu_level0_bed1217"])
def test_the_cpu_level0_run_kept_with_the_code_gives_its_published_peaks(tmp_path, kept):
    """`dem-warp analyze data/KEPT` (a level-0 run at full scale on the CPU, kept without its snapshots: the
    post-fix bed, and today's bed run to completion): the peak table docs/results/KEPT/peak_pressure.csv
    that docs/results.md quotes (the run name may differ: the kept file's; the values do not)."""
    import subprocess
    import sys

    import pandas as pd
    from scenes import ROOT
    r = subprocess.run([sys.executable, "-m", "dem_warp.cli", "analyze", str(ROOT / "data" / kept), "--out",
                        str(tmp_path)], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    new = pd.read_csv(tmp_path / "peak_pressure.csv").sort_values("distance").reset_index(drop=True)
    old = pd.read_csv(ROOT / "docs" / "results" / kept / "peak_pressure.csv").sort_values("distance")
    old = old.reset_index(drop=True)
    pd.testing.assert_frame_equal(new.drop(columns="run"), old.drop(columns="run"))
