"""One vibration run end to end: the netCDF contract, resume bit for bit (dem_warp.runner)."""
import numpy as np
import pytest
import xarray as xr

from dem_warp.runner import Run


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


def test_the_surface_reading_is_the_recorded_force_magnitude_zeroed(tiny_prepared):
    """sensor.reading = "surface": the sensor's channel is |F| / A of its recorded whole-surface force, less the
    static reading of the relaxation's second half (pressure_offset), at every sample; the same bed and steps
    as the face reading (the reading changes no physics: the board's force is bit-identical)."""
    from scenes import tiny
    tmp, cfg0, _ = tiny_prepared
    cfg = tiny(tmp, ["sensor.reading='surface'"])
    a = xr.open_dataset(Run(cfg, "cpu", out=tmp / "surface.nc", progress=False, log=lambda m: None).execute())
    b = xr.open_dataset(Run(cfg0, "cpu", out=tmp / "face.nc", progress=False, log=lambda m: None).execute())
    k = list(a.kind.values).index("sensor")
    area = np.pi * (0.5 * cfg.sensor.diameter) ** 2
    mag = np.linalg.norm(a.sensor_force_vector.values, axis=1) / area
    off = float(a.pressure_offset.values[k])
    assert off > 0  # the soil rests on the sensor: a static force
    loaded = mag > 1e-3 * mag.max()
    # float32 impulses on the device: ~1e-7 relative each
    np.testing.assert_allclose(a.pressure.isel(distance=k).values[loaded] + off, mag[loaded], rtol=1e-6)
    np.testing.assert_array_equal(a.board_force.values, b.board_force.values)
    np.testing.assert_array_equal(a.sensor_force_vector.values, b.sensor_force_vector.values)
    assert not np.array_equal(a.pressure.isel(distance=k).values, b.pressure.isel(distance=k).values)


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


def test_a_stop_before_the_first_periodic_checkpoint_keeps_the_sensor_relaxation(tiny_prepared):
    """The end of the inserted sensor's relaxation is a checkpoint (sample 0): a run stopped in the vibration's
    first interval (sample 30 of the first 50) resumes from there -- the relaxation is not repeated -- and repeats
    the uninterrupted record bit for bit."""
    from dem_warp import checkpoint
    tmp, cfg, _ = tiny_prepared
    full = Run(cfg, "cpu", out=tmp / "early_full.nc", progress=False, log=lambda m: None).execute()
    r = Run(cfg, "cpu", out=tmp / "early.nc", progress=False, log=lambda m: None)
    r.stop_after = 30
    assert round(cfg.time.checkpoint_interval * cfg.time.sample_rate) > 30  # before the first periodic one
    with pytest.raises(KeyboardInterrupt):
        r.execute()
    ck = checkpoint.RunCheckpoint.load(tmp / "early.ckpt.nc")
    assert ck.record.samples == 0
    relax_steps = round(cfg.time.sensor_relax_time / cfg.dt)
    assert int(np.asarray(ck.arrays["step_count"])[0]) == relax_steps  # the relaxed, bonded bed
    msgs = []
    resumed = Run(cfg, "cpu", out=tmp / "early.nc", progress=False, log=msgs.append).execute(resume=True)
    assert any("sample 0/" in m for m in msgs) and not any("relaxation is over" in m for m in msgs), msgs
    a, b = xr.open_dataset(full), xr.open_dataset(resumed)
    np.testing.assert_array_equal(a.pressure.values, b.pressure.values)  # CPU: bit-identical
    np.testing.assert_array_equal(a.pressure_offset.values, b.pressure_offset.values)
    np.testing.assert_array_equal(a.particle_position.values, b.particle_position.values)


def test_free_sensor_moves_with_the_soil_and_resumes_bit_exact(tiny_prepared):
    """sensor.motion = "free": the sensor is a rigid body (steel, its own volume) that the soil moves.
    Its recorded displacement follows the board's drive (positive correlation along x; in this tiny,
    bonded bed at 7 g it moves nearly with the board: within twice the board's amplitude); a resumed run repeats the uninterrupted record bit for bit (the sensor's offset
    and velocity are in the checkpoint).  The fixed sensor's displacement is 0 throughout."""
    from scenes import tiny
    tmp, cfg0, _ = tiny_prepared
    cfg = tiny(tmp, ["sensor.motion='free'"])
    full = Run(cfg, "cpu", out=tmp / "free_full.nc", progress=False, log=lambda m: None).execute()
    r = Run(cfg, "cpu", out=tmp / "free_cut.nc", progress=False, log=lambda m: None)
    r.stop_after = 130
    with pytest.raises(KeyboardInterrupt):
        r.execute()
    resumed = Run(cfg, "cpu", out=tmp / "free_cut.nc", progress=False, log=lambda m: None).execute(resume=True)
    a, b = xr.open_dataset(full), xr.open_dataset(resumed)
    np.testing.assert_array_equal(a.sensor_displacement.values, b.sensor_displacement.values)
    np.testing.assert_array_equal(a.pressure.values, b.pressure.values)
    ux = a.sensor_displacement.sel(axis="x").values
    assert np.all(np.isfinite(ux))
    assert 0.0 < np.abs(ux).max() < 2 * cfg.board.amplitude
    assert np.corrcoef(ux - ux.mean(), a.board_displacement.values)[0, 1] > 0.5
    # Newton's second law closes the sensor's recorded force on its recorded motion: the second difference of
    # the displacement over a sample step ds is the mean acceleration over [t_k - ds/2, t_k + ds/2] ~ the mean
    # of the two samples' mean forces around t_k over the sensor's mass m = rho pi (D/2)^2 T (x: no gravity);
    # exact for a force linear over the two samples, the contact impacts' content above the 1 kHz sampling is
    # what the tolerance covers (the slope of acceleration on force/m: 1.06 on 2026-12-18)
    np.testing.assert_array_equal(a.sensor_force_vector.values, b.sensor_force_vector.values)
    se = cfg.sensor
    m = cfg.materials[se.material].density * np.pi * (0.5 * se.diameter) ** 2 * se.thickness
    ds = 1.0 / cfg.time.sample_rate
    acc = np.diff(ux, 2) / ds**2
    fx = a.sensor_force_vector.sel(axis="x").values
    f_mid = 0.5 * (fx[1:-1] + fx[2:]) / m
    slope = np.polyfit(f_mid, acc, 1)[0]
    assert slope == pytest.approx(1.0, abs=0.15), slope
    fixed = xr.open_dataset(Run(cfg0, "cpu", out=tmp / "fixed.nc", progress=False, log=lambda m: None).execute())
    assert np.all(fixed.sensor_displacement.values == 0.0)
    assert np.all(np.isfinite(fixed.sensor_force_vector.values))


def test_sigterm_stops_at_the_next_sample_with_a_checkpoint_there(tiny_prepared, monkeypatch):
    """A SIGTERM (a batch system's stop) mid-run: the run finishes the sample it is in, saves a checkpoint at
    that sample (not only the last periodic one, 0.05 s = 50 samples back at most) and writes the samples so
    far; the resumed run starts from that sample and repeats the uninterrupted record bit for bit."""
    import signal
    from dem_warp import checkpoint
    from dem_warp.solver import Solver
    tmp, cfg, _ = tiny_prepared
    full = Run(cfg, "cpu", out=tmp / "term_full.nc", progress=False, log=lambda m: None).execute()
    advance = Solver.advance
    calls = []

    def advance_then_term(self, *a, **kw):
        out = advance(self, *a, **kw)
        calls.append(1)
        if len(calls) == 140:  # during the vibration (the relaxation takes a handful of calls)
            signal.raise_signal(signal.SIGTERM)
        return out

    monkeypatch.setattr(Solver, "advance", advance_then_term)
    before = signal.getsignal(signal.SIGTERM)
    with pytest.raises(KeyboardInterrupt):
        Run(cfg, "cpu", out=tmp / "term.nc", progress=False, log=lambda m: None).execute()
    monkeypatch.setattr(Solver, "advance", advance)
    assert signal.getsignal(signal.SIGTERM) is before
    ck = checkpoint.RunCheckpoint.load(tmp / "term.ckpt.nc")
    n = ck.record.samples
    part = xr.open_dataset(tmp / "term.nc")
    assert part.sizes["time"] == n and n % 50 != 0  # the checkpoint is the stop's own
    part.close()
    msgs = []
    resumed = Run(cfg, "cpu", out=tmp / "term.nc", progress=False, log=msgs.append).execute(resume=True)
    assert any(f"sample {n}/" in m for m in msgs), msgs
    a, b = xr.open_dataset(full), xr.open_dataset(resumed)
    np.testing.assert_array_equal(a.pressure.values, b.pressure.values)
    np.testing.assert_array_equal(a.particle_position.values, b.particle_position.values)


def test_a_stop_during_the_sensor_relaxation_says_there_is_nothing_to_resume_from(tiny_prepared, monkeypatch):
    """A SIGTERM while the inserted sensor relaxes stops at once (no checkpoint is taken inside the relaxation):
    the log must not point at a checkpoint file that does not exist, and --resume then starts afresh."""
    import signal
    from dem_warp.solver import Solver
    tmp, cfg, _ = tiny_prepared
    advance = Solver.advance

    def term_first(self, *a, **kw):  # the relaxation's first block (after the sensor's step-by-step growth)
        out = advance(self, *a, **kw)
        signal.raise_signal(signal.SIGTERM)
        return out

    monkeypatch.setattr(Solver, "advance", term_first)
    msgs = []
    with pytest.raises(KeyboardInterrupt):
        Run(cfg, "cpu", out=tmp / "relax_term.nc", progress=False, log=msgs.append).execute()
    monkeypatch.setattr(Solver, "advance", advance)
    assert not (tmp / "relax_term.ckpt.nc").exists()
    stop = [m for m in msgs if m.startswith("run: stopped")]
    assert len(stop) == 1 and "sample 0/" in stop[0], msgs
    assert "no checkpoint of this run yet (during the sensor's relaxation)" in stop[0] and ".ckpt.nc" not in stop[0]
    msgs.clear()
    r = Run(cfg, "cpu", out=tmp / "relax_term.nc", progress=False, log=msgs.append)
    r.stop_after = 1
    with pytest.raises(KeyboardInterrupt):
        r.execute(resume=True)
    assert any("starting from the beginning" in m for m in msgs), msgs


def test_contact_loads_summed_only_for_the_snapshots_change_no_bit(tiny_prepared, monkeypatch):
    """A run sums the particles' contact loads (Solver.contact_load) only in the step before each snapshot:
    the run file -- pressures, motion, snapshots and their particle_contact_force -- is bit for bit the one of
    a run that sums them every step, and the snapshot loads are there (positive where particles touch)."""
    import dem_warp.runner as R
    tmp, cfg, _ = tiny_prepared
    lazy = xr.open_dataset(Run(cfg, "cpu", out=tmp / "lazy.nc", progress=False, log=lambda m: None).execute())

    class Always(R.Solver):  # contact_load stays on, whatever the run sets
        contact_load = property(lambda self: True, lambda self, v: None)

    monkeypatch.setattr(R, "Solver", Always)
    every = xr.open_dataset(Run(cfg, "cpu", out=tmp / "every.nc", progress=False, log=lambda m: None).execute())
    load = lazy.particle_contact_force.values
    assert np.isfinite(load).all() and (load > 0).mean() > 0.5
    for k in lazy.data_vars:
        np.testing.assert_array_equal(lazy[k].values, every[k].values, err_msg=k)
