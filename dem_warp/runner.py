"""One vibration run of a scene: 0-moment state -> sensor -> vibration -> netCDF.

    path = run_scene("scenes/quickstart.toml", device="cpu", overrides=["board.frequency=13"])

1. The 0-moment state of the scene's soil depth is loaded (built first, and
   said so, if missing).
2. The sensor.  With ``sensor.insertion = "prepare"`` it
   settled with the soil: the 0-moment state of this depth *and distance*
   holds it, bonds and all, and the bonded bed rests for
   ``time.sensor_relax_time`` with the board still; the sensor's mean
   reading over the second half of that window is its static offset,
   subtracted from its record (the bench sensor is zeroed before each
   test).  With ``"run"`` (the default) it is *inserted* into the depth's state:
   particles whose centres lie inside its disk are removed, all bonds are
   released, the sensor grows from 30 % to full size about its centre over
   the first half of the window (pushing the partly overlapping particles
   aside) while the unbonded bed relaxes, then the bonds form again by the
   same rule and motion is cleared.  One relaxation per run instead of a
   settling per distance -- but a packing arches over the cavity and its
   face may touch nothing (docs/stiffness.md, 'The sensor'; the run warns).
   Without a sensor the 0-moment state (with its bonds) is used as it is.
3. The board moves as x(t) = A sin(2 pi f t) for ``time.duration``.  Every
   sample period (1/sample_rate) the record takes the mean, over that
   period, of the sensing faces' normal force / area (sensor, board face)
   and of the probes' stress; the board's displacement at the sample time;
   the mean force on the board; the intact bond count.
4. Every ``time.checkpoint_interval`` (at a sample boundary) a checkpoint is
   written with everything needed to continue, and the output file is
   rewritten with the samples so far (attribute ``complete = 0``).  A
   SIGTERM or the first Ctrl-C stops at the next sample with a checkpoint
   there (during the sensor's relaxation: at once, from the last one; a
   second Ctrl-C stops at once) and writes the samples so far; the end of
   the sensor's relaxation is a checkpoint too (sample 0), so a stop in the
   vibration's first interval keeps the relaxation;
   ``resume=True`` continues from the last checkpoint and gives the same
   record as an uninterrupted run (bit-identical on the CPU).
"""
from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

import numpy as np
import warp as wp
import xarray as xr

from . import __version__, checkpoint, insertion, output
from .errors import OutputError
from .factory import build_model, prepare, prepared_path
from .output import (RunLock, check_writable, default_output, scene_difference,  # noqa: F401
                     is_complete, run_name)
from .scene import SceneConfig, load_scene
from .record import RunRecord
from .scenebuild import scene_bond_params
from .sampling import Sampler
from .solver import Solver
from .stopping import StopRequest


class _Stop(Exception):
    pass


def _rate(steps_per_s):
    """Steps/s for the progress line: three significant digits below 100 (a full-scale CPU run steps at ~2/s)."""
    return f"{steps_per_s:.3g}" if steps_per_s < 100 else f"{steps_per_s:.0f}"


class Run:
    """A vibration run; ``execute()`` returns the output path."""

    def __init__(self, cfg: SceneConfig, device=None, *, out: Path | None = None, progress=True, log=None,
                 threads: int | str | None = None):
        self.cfg = cfg
        self.threads = threads
        """CPU threads of each step (Solver(threads=...): None or 0 the serial step, "auto" every core for a
        big bed -- a resume with "auto" keeps the checkpoint's layout, so it stays bit-exact)."""
        self.device = wp.get_device(device)
        self.out = Path(out) if out else default_output(cfg)
        self.ckpt = self.out.with_suffix(".ckpt.nc")
        self.progress = progress
        self.log = log or (lambda msg: print(msg, file=sys.stderr))
        self.stop_after = None
        """Simulate a Ctrl-C once this many samples are recorded (tests)."""
        self.inside = {}
        """Particles whose centres lie inside closed walls at the end of the run, per wall (count)."""

    # ------------------------------------------------------------------ setup
    def _setup(self, arrays, resuming=False):
        cfg = self.cfg
        relax = cfg.time.sensor_relax_time if cfg.sensor.enabled else 0.0
        self.relax = relax
        x = np.asarray(arrays["x"], np.float64)
        radius = np.asarray(arrays["radius"], np.float64)
        model = build_model(cfg, x, radius, self.device, moving=True, start_time=relax, sensor=cfg.sensor.enabled)
        self.model = model
        self.sampler = Sampler.from_scene(cfg, model)
        threads = self.threads
        if resuming and threads == "auto" and not self.device.is_cuda:
            # continue in the layout the checkpoint was stepped in, so that a resume stays bit-exact
            threads = "auto" if int(np.asarray(arrays.get("nbr_half", [1]))[0]) == 2 else None
        self.solver = Solver(model, dt=cfg.dt, probes=self.sampler.probes, threads=threads)
        self.solver.contact_load = False  # state.load is read only by the snapshots: summed for their steps alone
        if cfg.soil.bonds is not None:
            self.solver.contact_while_bonded = bool(cfg.soil.bonds.contact_while_bonded)
        self.bond_params = scene_bond_params(cfg)
        # walls may differ from the preparation (the sensor is added last): pad the wall history
        nw = max(len(model.walls), 1)
        ws = np.asarray(arrays["wall_shear"]).reshape(model.particle_count, -1, 3)
        if ws.shape[1] != nw:
            pad = np.zeros((model.particle_count, nw, 3), np.float32)
            pad[:, : min(nw, ws.shape[1])] = ws[:, :nw]
            arrays = dict(arrays, wall_shear=pad.reshape(-1, 3))
            arrays.pop("wall_mask", None)
        self.state = checkpoint.restore_state(model, arrays)
        self.contacts = checkpoint.restore_contacts(self.solver, arrays)
        self.bonds = checkpoint.restore_bonds(model, arrays, self.bond_params) if self.bond_params else None
        if self.bonds is not None:
            self.solver.check_bonds(self.bonds, allow=cfg.time.allow_unstable_dt, log=lambda m: self.log(f"run: {m}"))
        if "wall_mask" not in arrays:
            self.solver.rebuild(self.state, self.contacts)
        self.w_sensor = model.wall_index("sensor") if cfg.sensor.enabled else -1
        self.fs = cfg.time.sample_rate
        self.n_samples = int(round(cfg.time.duration * self.fs))
        self.steps_total = int(math.ceil((relax + cfg.time.duration) / cfg.dt - 1e-9))

    def _initial_arrays(self):
        cfg = self.cfg
        path = prepared_path(cfg)
        if path.exists():
            self.log(f"run: using the 0-moment state {path}")
        else:
            self.log(f"run: no 0-moment state for depth {cfg.soil.depth * 1000:g} mm; preparing {path}")
            prepare(cfg, self.device, out=path, progress=self.progress, log=self.log, threads=self.threads)
        arrays, attrs = checkpoint.load(path)
        self.prepared_file = str(path)
        if cfg.sensor_in_prepare:
            self.removed = 0
            self.log(f"run: the sensor at L_V = {cfg.sensor.distance * 1000:g} mm settled with the bed; zeroing it over "
                     f"{cfg.time.sensor_relax_time * 1000:g} ms at rest")
        elif cfg.sensor.enabled:
            arrays, self.removed = insertion.cut_cavity(cfg, arrays)
            self.log(f"run: inserted the sensor at L_V = {cfg.sensor.distance * 1000:g} mm, removing {self.removed} "
                     f"particles; relaxing {self.cfg.time.sensor_relax_time * 1000:g} ms unbonded, then bonding")
            if cfg.soil.bonds is not None and not cfg.soil.bonds.contact_while_bonded:
                self.log("run: warning: soil.bonds.contact_while_bonded = false with the sensor inserted at run time: the "
                         "bonds formed after its relaxation start unloaded while the contacts of bonded pairs go off, "
                         "so the bed moves by itself at first; set sensor.insertion = 'prepare' (prepare then relaxes "
                         "the bonded bed with the sensor in it: docs/physics.md, 'Parallel bond')")
        else:
            self.removed = 0
        for k in ("v", "omega", "v_comp"):
            arrays[k] = np.zeros_like(np.asarray(arrays[k]))
        arrays["time"] = np.zeros(1)
        arrays["step_count"] = np.zeros(1, np.int64)
        return arrays

    # ------------------------------------------------------------------ main loop
    def execute(self, resume=False, force=False) -> Path:
        """Run (or continue, with ``resume``) and return the output path.

        A complete output file is never replaced by accident: with ``resume``
        the run returns it untouched; otherwise it refuses (OutputError)
        unless ``force``.  A lock file beside the output keeps a second
        process from writing the same run.
        """
        if is_complete(self.out):
            if resume:
                self.log(f"run: {self.out} is already complete; nothing to do")
                return self.out
            if not force:
                diff = scene_difference(self.out, self.cfg)
                what = f"of a different scene (differs in {diff})" if diff else "of this scene"
                raise OutputError(f"{self.out} holds a complete run {what}; pass --force (force=True) to recompute it, "
                                  "or write elsewhere with --out")
        check_writable(self.out)
        with RunLock(self.out):
            return self._execute(resume)

    def _execute(self, resume) -> Path:
        """The run's phases over one loop: the sensor's relaxation (its growth step by step, then blocks; the
        bonds formed at its end), then the vibration in blocks up to each sample or snapshot."""
        self.t_wall0 = time.perf_counter()
        self.t_io = 0.0  # [s] writing checkpoints and output
        from .solver import load_kernels
        load_kernels(self.device, self.log)
        self._start(resume)
        from .progress import progress
        self.bar = progress(self.steps_total, run_name(self.cfg), initial=self.state.step_count, enabled=self.progress)
        self._tick_at = (time.perf_counter(), self.state.step_count)
        # SIGTERM or the first Ctrl-C: stop at the next sample, saving a checkpoint there; a second Ctrl-C: now
        stop = StopRequest("run: stopping at the next sample with a checkpoint (Ctrl-C again: stop now, from the "
                           "last one)", self.log).install()
        self.acc_t = 0.0  # [s] time summed into the sampler since its last zeroing
        if self.state.step_count >= self.relax_steps:
            self.sampler.zero()  # checkpoints are taken at sample boundaries
        self.t_vib0 = None  # (wall clock, step, t_io) when the vibration's stepping began in this process
        try:
            while self.rec.samples < self.n_samples:
                self._honour_stop(stop)
                if self.state.step_count < self.relax_steps:
                    self._relax_block()
                else:
                    self._vibrate_block()
        except KeyboardInterrupt:
            self._stopped()
            raise
        finally:
            stop.restore()
        return self._finish()

    def _start(self, resume):
        """The state and record to step from: the checkpoint's with ``resume`` (when there is one), else the
        0-moment state's with an empty record; the relaxation's step counts and the snapshot times."""
        self.snaps = self._snapshot_times()  # [s] vibration times of the snapshots (output.snapshot_*)
        if resume and self.ckpt.exists():
            ck = checkpoint.RunCheckpoint.load(self.ckpt)
            if ck.scene_json != self.cfg.to_json():
                raise OutputError(f"{self.ckpt} belongs to a different scene/parameter set; remove it or rerun without --resume")
            self.removed = ck.removed_particles
            self.prepared_file = ck.prepared_file
            self._setup(ck.arrays, resuming=True)
            self.rec = ck.record
            self.ckpt_sample = self.rec.samples
            self.log(f"run: resuming {self.out} from t = {self.state.t:.4f} s (sample {self.rec.samples}/{self.n_samples})")
        else:
            if resume:
                self.log(f"run: no checkpoint {self.ckpt}; starting from the beginning")
            self._setup(self._initial_arrays())
            self.rec = RunRecord.empty(self.n_samples, len(self.sampler.kinds), len(self.snaps),
                                       self.model.particle_count)
            self.ckpt_sample = -1  # no checkpoint of this run yet
        dt = self.cfg.dt
        self.relax_steps = int(round(self.relax / dt))
        self.half_relax_step = int(round(0.75 * self.relax / dt))  # the sensor's zeroing: from here to the end
        self.grow_steps = int(round(0.5 * self.relax / dt))  # the inserted sensor grows over these
        self.samples_per_ckpt = max(1, int(round(self.cfg.time.checkpoint_interval * self.fs)))

    def _honour_stop(self, stop):
        """A requested stop (or ``stop_after``) as a KeyboardInterrupt, after a checkpoint at a sample boundary
        when vibrating (between a snapshot and its sample the step goes on to the sample)."""
        vibrating = self.state.step_count >= self.relax_steps
        sample = self.rec.samples
        if stop.requested and vibrating and self.acc_t == 0.0 and sample > self.ckpt_sample:
            self._checkpoint(sample)  # at a sample boundary (the sampler empty): resumable bit for bit
        if (stop.requested and (not vibrating or self.acc_t == 0.0)) or (
                self.stop_after is not None and sample >= self.stop_after):
            raise KeyboardInterrupt

    def _tick(self, k, **postfix):
        """The progress bar to step k, its line naming ``postfix`` and the steps/s since the last tick."""
        t_last, step_last = self._tick_at
        now = time.perf_counter()
        self.bar.set_postfix(**postfix, sps=_rate((k - step_last) / max(now - t_last, 1e-9)))
        self.bar.update(k - self.bar.n)
        self._tick_at = (now, k)

    def _relax_block(self):
        """One step of the sensor's growth (the mesh changes) or a block of at most 200 relaxation steps (so
        that progress is seen during a long relaxation); the zeroing window and the relaxation's end."""
        cfg, dt, state = self.cfg, self.cfg.dt, self.state
        k = state.step_count
        if k < self.grow_steps and not cfg.sensor_in_prepare:
            self.solver.step(state, self.contacts, self.bonds)
            k = state.step_count
            self.acc_t += dt
            insertion.grow(cfg, self.model, self.solver, state, self.contacts, self.w_sensor, k / self.grow_steps, k)
        else:
            n_block = min((self.half_relax_step if k < self.half_relax_step else self.relax_steps) - k, 200)
            self.solver.advance(state, self.contacts, self.bonds, n_block)  # captured graphs, as the vibration
            k = state.step_count
            self.acc_t += n_block * dt
        if k == self.half_relax_step:
            self.sampler.zero()
            self.acc_t = 0.0
        if k == self.relax_steps:
            self._end_relaxation()
        if self.bar is not None and (k - self.bar.n >= 200 or k == self.relax_steps):
            self._tick(k, relax=f"{k * dt * 1e3:.1f}/{self.relax * 1e3:g}ms")

    def _end_relaxation(self):
        """The sensor's static offset (its mean reading over the zeroing window), the bonds formed, the sensor's
        reference position, and the checkpoint of sample 0."""
        kinds, rec = self.sampler.kinds, self.rec
        if self.relax_steps > 0 and self.acc_t > 0:
            p, _, _ = self.sampler.read(self.acc_t)
            rec.offset[:] = [p[c] if kinds[c] == "sensor" else 0.0 for c in range(len(kinds))]
            if any(kinds[c] == "sensor" and p[c] == 0.0 for c in range(len(kinds))):
                self.log("run: warning: no particle touches the sensor's face after its relaxation "
                         "(static reading 0 Pa): it reads 0 until the soil closes in, and the soil "
                         "around a rigid inclusion may never do so (docs/stiffness.md, 'The sensor')")
        self.sampler.zero()
        self.acc_t = 0.0
        self.bonds = insertion.form_bonds(self.cfg, self.model, self.solver, self.state, self.contacts, self.bonds,
                                          self.bond_params)
        if self.w_sensor >= 0:  # where the sensor sits when the board starts
            rec.sensor_ref[:] = self.model.wall_data.offset.numpy()[self.w_sensor]
        # the relaxed, bonded bed as the vibration's sample 0: a stop from here on keeps the relaxation (~10 min
        # at full scale on the CPU) and resumes bit for bit
        self._checkpoint(0)
        self.log(f"run: the sensor's relaxation is over; checkpoint {self.ckpt} (sample 0): a stop from here on "
                 "continues with --resume")

    def _next_event(self, k):
        """Smallest step index > k that ends a sample or is due for a snapshot."""
        dt, snaps, rec = self.cfg.dt, self.snaps, self.rec
        kk = k
        while True:
            kk += 1
            t = (kk - self.relax_steps) * dt
            if t >= (rec.samples + 1) / self.fs - 0.5 * dt:
                return kk
            if any(rec.snap_done[i] == 0 and t >= ts - 0.5 * dt for i, ts in enumerate(snaps)):
                return kk

    def _vibrate_block(self):
        """The steps up to the next sample or snapshot as one block (one captured graph, Solver.advance), then
        the snapshots and the sample that are due."""
        dt, state, solver, rec, snaps = self.cfg.dt, self.state, self.solver, self.rec, self.snaps
        k = state.step_count
        if self.t_vib0 is None:
            self.t_vib0 = (time.perf_counter(), k, self.t_io)
        n_block = self._next_event(k) - k
        t_end = (k + n_block - self.relax_steps) * dt
        if any(rec.snap_done[i] == 0 and t_end >= ts - 0.5 * dt for i, ts in enumerate(snaps)):
            # a snapshot after this block: its last step sums the contact loads (snap_load)
            if n_block > 1:
                solver.advance(state, self.contacts, self.bonds, n_block - 1)
            solver.contact_load = True
            solver.advance(state, self.contacts, self.bonds, 1)
            solver.contact_load = False
        else:
            solver.advance(state, self.contacts, self.bonds, n_block)
        k = state.step_count
        self.acc_t += n_block * dt
        t_vib = (k - self.relax_steps) * dt
        for s_i, ts in enumerate(snaps):
            if rec.snap_done[s_i] == 0 and t_vib >= ts - 0.5 * dt:
                self._snapshot(s_i)
        if t_vib >= (rec.samples + 1) / self.fs - 0.5 * dt:
            self._take_sample()
        if self.bar is not None and (k - self.bar.n >= 200):
            self._tick(k, t=f"{t_vib:.3f}s")

    def _take_sample(self):
        """The sample period's means into the record; a checkpoint and the run file so far every
        ``samples_per_ckpt`` samples."""
        rec, sample, acc_t = self.rec, self.rec.samples, self.acc_t
        p, st, fb = self.sampler.read(acc_t)
        rec.pressure[sample] = p - rec.offset
        rec.stress[sample] = st
        rec.board_force[sample] = fb
        rec.bond_count[sample] = self.bonds.intact() if self.bonds is not None else 0
        if self.w_sensor >= 0 and rec.sensor_disp is not None:
            rec.sensor_disp[sample] = self.model.wall_data.offset.numpy()[self.w_sensor] - rec.sensor_ref
        if self.w_sensor >= 0 and rec.sensor_force is not None:  # absent from checkpoints before 2026-12-18
            rec.sensor_force[sample] = self.sampler.wall_force(self.w_sensor, acc_t)
        rec.samples = sample = sample + 1
        self.sampler.zero()
        self.acc_t = 0.0
        if not np.all(np.isfinite(p)):
            raise FloatingPointError(f"non-finite pressure at t = {self.state.t:.4f} s: the run is unstable; reduce time.dt")
        if sample % self.samples_per_ckpt == 0 and sample < self.n_samples:
            self._checkpoint(sample)
            self._write(sample, complete=False, wall=time.perf_counter() - self.t_wall0)

    def _stopped(self):
        """A stop: the run file of the samples so far, and how to continue."""
        if self.bar is not None:
            self.bar.close()
        sample = self.rec.samples
        path = self._write(sample, complete=False, wall=time.perf_counter() - self.t_wall0)
        if self.ckpt_sample >= 0:
            hint = f"continue with `dem-warp run ... --resume` (from {self.ckpt}, sample {self.ckpt_sample})"
        else:  # stopped before this run's first checkpoint: during the sensor's relaxation, say
            vibrating = self.state.step_count >= self.relax_steps
            when = "during the sensor's relaxation" if not vibrating else "before its first"
            hint = f"no checkpoint of this run yet ({when}): `dem-warp run ... --resume` starts it from the beginning"
        self.log(f"run: stopped at sample {sample}/{self.n_samples}; wrote {path}; {hint}")

    def _finish(self) -> Path:
        """The complete run file, the checkpoint removed, the run's summary line."""
        if self.bar is not None:
            self.bar.update(self.steps_total - self.bar.n)
            self.bar.close()
        self.inside = {k: len(v) for k, v in self.model.particles_inside_walls(self.state.x.numpy()).items()}
        if self.inside:
            self.log(f"run: warning: particle centres inside closed walls at the end: {self.inside} -- they chatter "
                     "and load the wall's readings (recorded as attribute particles_inside_walls)")
        path = self._write(self.rec.samples, complete=True, wall=time.perf_counter() - self.t_wall0)
        if self.ckpt.exists():
            self.ckpt.unlink()
        t_end = time.perf_counter()
        n = self.model.particle_count
        msg = f"run: wrote {path} ({t_end - self.t_wall0:.1f} s wall, {n} particles"
        if self.t_vib0 is not None:
            t_vib0, k_vib0, io0 = self.t_vib0
            steps = self.state.step_count - k_vib0
            t_step = (t_end - t_vib0) - (self.t_io - io0)
            msg += (f"; vibration {steps} steps in {t_end - t_vib0:.1f} s, of which {self.t_io - io0:.1f} s writing"
                    f" checkpoints and output: {n * steps / max(t_step, 1e-9):.3g} particle-steps/s stepping")
        self.log(msg + ")")
        return path

    # ------------------------------------------------------------------ snapshots / output
    def _snapshot_times(self):
        o = self.cfg.output
        if o.snapshot_cycle < 0:
            return []
        f = self.cfg.board.frequency
        return [(o.snapshot_cycle + ph) / f for ph in o.snapshot_phases]

    def _snapshot(self, i):
        st = self.state
        m = self.model
        f = st.f.numpy().astype(np.float64) - m.mass_np[:, None] * m.gravity[None, :] - st.f_ext.numpy()
        self.rec.snap_x[i] = st.x.numpy()
        self.rec.snap_v[i] = st.v.numpy()
        self.rec.snap_f[i] = f.astype(np.float32)
        self.rec.snap_load[i] = st.load.numpy()
        self.rec.snap_done[i] = 1

    def _checkpoint(self, sample):
        t0 = time.perf_counter()
        self.ckpt_sample = sample
        checkpoint.RunCheckpoint.save(self.ckpt, self.state, self.contacts, self.bonds, radius=self.model.radius_np,
                                      material=self.model.material_np, record=self.rec, scene_json=self.cfg.to_json(),
                                      removed_particles=self.removed, prepared_file=self.prepared_file)
        self.t_io += time.perf_counter() - t0

    def dataset(self, n: int, complete: bool, wall: float = 0.0) -> xr.Dataset:
        """The run file of the first ``n`` samples (dem_warp.output: the contract)."""
        cfg = self.cfg
        rec = self.rec
        t = (np.arange(n) + 1) / self.fs
        bd = cfg.board
        snaps = self._snapshot_times()
        board = self.model.walls[self.model.wall_index("board")].motion
        unit = np.asarray(bd.direction, float) / np.linalg.norm(bd.direction)

        def board_x(tv):
            """The board's displacement along its drive at vibration times ``tv`` [m]: its Motion's law (the
            one the wall kernel follows; the motion starts after the sensor's relaxation, self.relax)."""
            return board.offset(np.asarray(tv, float) + self.relax) @ unit
        snap_vars = None
        if snaps:
            done = rec.snap_done.astype(bool)
            keep = slice(None)
            if cfg.output.snapshot_sections:
                x0 = rec.snap_x[np.argmax(done)] if done.any() else self.state.x.numpy()
                r3 = 3.0 * self.model.radius_max
                keep = np.nonzero((np.abs(x0[:, 1] - 0.5 * cfg.bin.size[1]) <= r3)
                                  | (np.abs(x0[:, 2] - bd.center_height) <= r3))[0]
            snap_vars = {"snapshot_time": np.asarray(snaps),
                         "snapshot_phase": np.asarray(cfg.output.snapshot_phases),
                         "snapshot_board_displacement": board_x(snaps)}
            for key, name in (("snap_x", "particle_position"), ("snap_v", "particle_velocity"),
                              ("snap_f", "particle_net_force"), ("snap_load", "particle_contact_force")):
                arr = getattr(rec, key)[:, keep].copy()
                arr[~done] = np.nan
                snap_vars[name] = arr
            snap_vars["particle_radius"] = self.model.radius_np[keep]
            snap_vars["particle_index"] = np.arange(self.model.particle_count)[keep]
        bp = self.bond_params
        return output.run_dataset(
            time=t, distance=self.sampler.distances, kind=self.sampler.kinds,
            pressure=rec.pressure[:n], pressure_offset=rec.offset, probe_stress=rec.stress[:n],
            board_displacement=board_x(t),
            board_force_vector=rec.board_force[:n], direction=bd.direction, bond_count=rec.bond_count[:n],
            amplitude=bd.amplitude, frequency=bd.frequency, soil_depth=cfg.soil.depth, snapshots=snap_vars,
            broken_bond_position=self.bonds.broken_positions(self.state) if self.bonds is not None else None,
            sensor_displacement=rec.sensor_disp[:n] if self.w_sensor >= 0 and rec.sensor_disp is not None else None,
            sensor_force_vector=rec.sensor_force[:n] if self.w_sensor >= 0 and rec.sensor_force is not None else None,
            attrs={
                "title": f"dem_warp run {run_name(cfg)}", "source": f"dem_warp {__version__}",
                "scene": cfg.name, "sensor_distance": cfg.sensor.distance if cfg.sensor.enabled else -1.0, "dt": cfg.dt,
                "sample_rate": self.fs, "duration": cfg.time.duration, "particle_count": self.model.particle_count,
                "removed_particles": self.removed, "device": str(self.device), "complete": int(complete),
                "samples_written": n, "wall_seconds": wall, "prepared_file": self.prepared_file,
                "bond_count_initial": self.bonds.count if self.bonds is not None else 0,
                "bond_radius": bp.radius if bp else 0.0, "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                "particles_inside_walls": json.dumps(self.inside),
                "scene_json": cfg.to_json(),
            })

    def _write(self, n, complete, wall=0.0) -> Path:
        t0 = time.perf_counter()
        checkpoint.write_netcdf_atomic(self.dataset(n, complete, wall), self.out)
        self.t_io += time.perf_counter() - t0
        return self.out


def run_scene(scene, device=None, *, overrides=(), out=None, resume=False, progress=True, log=None) -> Path:
    """Run one vibration test of ``scene`` (path or SceneConfig); returns the netCDF path."""
    cfg = load_scene(scene, overrides) if not isinstance(scene, SceneConfig) else scene.with_overrides(overrides)
    return Run(cfg, device, out=out, progress=progress, log=log).execute(resume=resume)
