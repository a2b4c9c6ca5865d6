"""Sweeps on dask.distributed (dem_warp.cluster): worker processes, one prepare per state, failures reported."""
import numpy as np
import pytest
import xarray as xr

pytest.importorskip("distributed")

VOLATILE = ("wall_seconds", "created", "device")  # attributes that say when and how fast, not what


def _same_files(a, b):
    da, db = xr.open_dataset(a), xr.open_dataset(b)
    assert set(da.variables) == set(db.variables)
    for k in da.variables:
        np.testing.assert_array_equal(da[k].values, db[k].values, err_msg=k)
    assert {k: v for k, v in da.attrs.items() if k not in VOLATILE + ("scene_json",)} == \
           {k: v for k, v in db.attrs.items() if k not in VOLATILE + ("scene_json",)}
    import json
    ja, jb = json.loads(da.attrs["scene_json"]), json.loads(db.attrs["scene_json"])
    ja["output"].pop("dir"), jb["output"].pop("dir")  # the two sweeps write to different folders
    assert ja == jb


def test_two_workers_run_a_design_bit_identical_to_a_sequential_sweep(tiny_prepared, tmp_path, capsys):
    """A 4-run design (3 amplitudes, one more frequency) on a local cluster of 2 worker processes writes
    the same files, bit for bit on the CPU, as the sequential sweep; a second distributed sweep skips them."""
    from dem_warp.cluster import run_sweep_distributed
    from dem_warp.runner import run_name
    from dem_warp.sweep import design_runs, run_sweep
    tmp, cfg, _ = tiny_prepared
    design = ["design.amplitude=[0.0015, 0.002, 0.0025]", "design.frequency=[30.0, 40.0]", "time.duration=0.06",
              "output.snapshot_cycle=-1"]
    seq = cfg.with_overrides(design + [f"output.dir='{tmp_path}/seq'"])
    par = cfg.with_overrides(design + [f"output.dir='{tmp_path}/par'"])
    factors = ["amplitude", "frequency"]
    assert len(design_runs(seq, factors)) == 4
    outs = run_sweep(seq, "cpu", factors=factors, log=lambda m: None, progress=False)
    msgs = []
    rep = run_sweep_distributed(par, "cpu", workers=2, factors=factors, log=msgs.append, progress=True)
    assert not rep.failed and len(rep.written) == 4 and not rep.skipped
    bar = capsys.readouterr().err  # the live bar (forced on: stderr is no terminal here), runs done of 4
    assert "sweep: 100%" in bar and "4/4" in bar and "running=0, failed=0" in bar
    assert any("2 workers" in m for m in msgs)
    done = [m for m in msgs if " done, " in m]
    assert len(done) == 4 and "4/4 done" in done[-1] and " running, 0 failed" in done[-1]
    for o in outs:
        _same_files(o, tmp_path / "par" / o.name)
    again = run_sweep_distributed(par, "cpu", workers=1, factors=factors, log=lambda m: None)
    assert len(again.skipped) == 4 and not again.written
    assert sorted(run_name(par.with_overrides(ov)) for ov in design_runs(par, factors)) == \
           sorted(p.name[:-3] for p in (tmp_path / "par").glob("*.nc"))


def test_a_failing_run_is_reported_and_the_others_complete(tiny_prepared, tmp_path):
    """Two depths; the 0-moment state of the second is a corrupt file, so its run raises on the worker:
    the sweep reports it (name, factor values, exception) and the other run completes."""
    from dem_warp.cluster import run_sweep_distributed
    from dem_warp.factory import prepared_path
    tmp, cfg, _ = tiny_prepared
    c = cfg.with_overrides(["design.depth=[0.04, 0.05]", "time.duration=0.04", "output.snapshot_cycle=-1",
                            f"output.dir='{tmp_path}/runs'", f"output.prepared_dir='{tmp_path}/prepared'"])
    import shutil
    prepared_path(c).parent.mkdir(parents=True)
    shutil.copy(prepared_path(cfg), prepared_path(c))  # the first depth's state, reused
    bad = prepared_path(c.with_overrides(["soil.depth=0.05"]))
    bad.write_bytes(b"not a netCDF file")
    rep = run_sweep_distributed(c, "cpu", workers=2, factors=["depth"], log=lambda m: None)
    assert len(rep.written) == 1 and len(rep.failed) == 1
    (name, line), = rep.failed.items()
    assert "H50mm" in name and "H_s = 50 mm" in line and "OutputError" in line


def test_gpu_workers_one_per_visible_card(monkeypatch):
    """--workers gpu: one worker per card, each seeing only its own (CUDA_VISIBLE_DEVICES honoured)."""
    from dem_warp.cluster import gpu_worker_envs
    from dem_warp.errors import ConfigError
    monkeypatch.delenv("CUDA_VISIBLE_DEVICES", raising=False)
    assert gpu_worker_envs([0, 1, 2]) == [{"CUDA_VISIBLE_DEVICES": "0"}, {"CUDA_VISIBLE_DEVICES": "1"},
                                          {"CUDA_VISIBLE_DEVICES": "2"}]
    monkeypatch.setenv("CUDA_VISIBLE_DEVICES", "3, 5")
    assert gpu_worker_envs([0, 1]) == [{"CUDA_VISIBLE_DEVICES": "3"}, {"CUDA_VISIBLE_DEVICES": "5"}]
    monkeypatch.delenv("CUDA_VISIBLE_DEVICES")
    with pytest.raises(ConfigError, match="--workers"):
        gpu_worker_envs([])


def test_a_worker_killed_mid_run_is_replaced_and_the_run_resumes(tiny_prepared, tmp_path):
    """SIGKILL to the worker process writing a run (its pid is in the run's lock file) after the run's first
    checkpoint: the scheduler reschedules the task, the next worker resumes from the checkpoint (the dead
    worker's lock is stale and taken over), and the file equals an uninterrupted run's bit for bit (CPU)."""
    import os
    import signal
    import threading
    import time

    from dem_warp.cluster import run_sweep_distributed
    from dem_warp.runner import Run, default_output
    tmp, cfg, _ = tiny_prepared
    base = ["design.amplitude=[0.002]", "time.duration=0.3", "time.checkpoint_interval=0.05", "output.snapshot_cycle=-1"]
    ref = cfg.with_overrides(base + ["sensor.enabled=false", f"output.dir='{tmp_path}/ref'"])
    ref_out = Run(ref, "cpu", progress=False, log=lambda m: None).execute()
    c = cfg.with_overrides(base + [f"output.dir='{tmp_path}/runs'"])
    out = default_output(c.with_overrides(["sensor.enabled=false"]))
    killed = {}

    def killer():
        ckpt, lock = out.with_suffix(".ckpt.nc"), out.parent / (out.name + ".lock")
        t0 = time.time()
        while time.time() - t0 < 120 and not killed:
            if ckpt.exists() and lock.exists():
                try:
                    pid = int(lock.read_text())
                except ValueError:
                    continue
                os.kill(pid, signal.SIGKILL)
                killed["pid"] = pid
            time.sleep(0.005)

    th = threading.Thread(target=killer, daemon=True)
    th.start()
    rep = run_sweep_distributed(c, "cpu", workers=2, factors=["amplitude"], log=lambda m: None)
    th.join(1)
    assert killed, "the run ended before a checkpoint could be seen"
    assert not rep.failed and rep.written == [str(out)]
    assert rep.resumed == [out.stem]  # continued from the checkpoint, not started again
    _same_files(ref_out, out)
