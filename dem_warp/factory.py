"""Particle factory: fill the bin, settle, strike off, relax, bond, save the 0-moment state.

``prepare(cfg)`` (``dem-warp prepare SCENE``) writes one netCDF file per
soil depth; every run of that depth starts from it.  Steps:

1. fill a column of height ``overfill x fill_height`` with a jittered
   simple-cubic lattice (spacing 2.04 R_max), leaving out the board's volume;
2. settle under gravity (no bonds; step ``dt_factor x dt``), the particles starting with random
   velocities (0.01 m/s, plus ``prepare.fill_speed`` sideways so the bed forgets its lattice), until the rms
   speed falls below ``velocity_threshold`` or ``settle_time`` has passed;
3. strike off every particle whose top lies above the fill height;
   renumber the rest along a curve through their cells (``prepare.order``, default "cells",
   broadphase.library_order), so that neighbours lie close in memory;
4. relax for ``relax_time`` at the run's dt, then form bonds between all
   pairs within the contact radius, clear all motion (the "0-moment") and
   save positions, contact history and bonds.  A scene that differs from a
   prepared one only in its bond parameters (``relax_key``) forms its bonds
   on that one's relaxed bed instead (``relaxed_donor``).  With the contacts
   of bonded pairs off in the runs (``soil.bonds.contact_while_bonded =
   false``) the bonded bed is relaxed once more, so that its bonds carry the
   static load.

The board is in place while the soil settles (it is fixed relative to the
floor in every run of a depth); the sensor is not -- it is inserted at run
time (see :mod:`dem_warp.runner`).
"""
from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

import numpy as np
import warp as wp

from . import checkpoint
from .broadphase import library_order
from .model import ModelBuilder
from .scene import BONDED_RELAX_DAMPING, SceneConfig
from .scenebuild import add_materials, add_walls, box_distance, cylinder_distance_x, scene_bond_params
from .bonds import Bonds
from .solver import Solver
from .stopping import StopRequest


def _solver(model, dt: float, threads) -> Solver:
    """The preparation's solver: no contact-load sums (state.load), which nothing reads while preparing."""
    solver = Solver(model, dt=dt, threads=threads)
    solver.contact_load = False
    return solver


def prepared_path(cfg: SceneConfig) -> Path:
    """Where the 0-moment state of ``cfg``'s depth (and sensor distance, when the sensor settles with the bed)
    lives (output.prepared_dir, relative to the working directory)."""
    sens = f"-L{round(cfg.sensor.distance * 1000):d}mm" if cfg.sensor_in_prepare else ""
    return Path(cfg.output.prepared_dir) / f"{cfg.name}-depth{round(cfg.soil.depth * 1000):d}mm{sens}-{cfg.preparation_key()}.nc"


def settled_path(cfg: SceneConfig) -> Path:
    """Where the settled, struck-off, unbonded bed (prepare's first stage) lives, keyed by cfg.settle_key()."""
    return prepared_path(cfg).with_name(prepared_path(cfg).name.replace(cfg.preparation_key(), f"settled-{cfg.settle_key()}"))


def settling_path(cfg: SceneConfig) -> Path:
    """Where an unfinished settle (prepare's first stage, interrupted or saved on the way) lives, keyed like the
    settled bed; removed once the settled bed is saved."""
    return settled_path(cfg).with_name(settled_path(cfg).name.replace("-settled-", "-settling-"))


_STOP_SETTLE_AFTER = None
"""Stop the settle (KeyboardInterrupt, after saving) once this many steps are taken (tests)."""

_STOP_FILL_AFTER_LAYER = None
"""Stop the layered fill (KeyboardInterrupt) once this many layers are done and saved (tests)."""


def _load_settling(cfg: SceneConfig, path: Path, log, layered=False):
    """(arrays, steps taken) of the unfinished settle at ``path`` -- ``layered``: (arrays, attrs) of the
    unfinished layered fill --, None when there is none; a file of another scene or settle key raises
    OutputError naming it."""
    if not path.exists():
        return None
    from .errors import OutputError
    arrays, attrs = checkpoint.load(path)
    if (attrs.get("settle_key") != cfg.settle_key() or "settle_steps" not in attrs
            or layered != ("layers_done" in attrs)):
        raise OutputError(f"{path} is not an unfinished {'layered fill' if layered else 'settle'} of this scene "
                          f"(settle key {attrs.get('settle_key')!r}, expected {cfg.settle_key()!r}); delete it and "
                          "prepare again")
    if layered:
        log(f"prepare: continuing the unfinished layered fill {path} after layer {int(attrs['layers_done'])}/"
            f"{int(attrs['layers'])} ({len(np.asarray(arrays['radius']))} particles)")
        return arrays, attrs
    done = int(attrs["settle_steps"])
    log(f"prepare: continuing the unfinished settle {path} from t = {float(np.asarray(arrays['time'])[0]):.3f} s "
        f"({done} steps, {len(np.asarray(arrays['radius']))} particles)")
    return arrays, done


def lattice(cfg: SceneConfig, rng, z_range=None) -> tuple[np.ndarray, np.ndarray]:
    """Jittered simple-cubic lattice of particle centres [m] (and radii [m]) filling the bin up to
    overfill x fill height, or the heights ``z_range`` = (lo, hi) [m]; the board's volume left out."""
    r = cfg.soil.radius
    rmax = r * (1 + cfg.soil.radius_spread)
    s = 2.04 * rmax
    L = np.asarray(cfg.bin.size)
    lo, top = (rmax * 1.02, min(cfg.fill_height * cfg.prepare.overfill, L[2] - rmax)) if z_range is None else z_range
    axes = [np.arange(rmax * 1.02, L[i] - rmax * 1.02 + 1e-12, s) for i in range(2)]
    axes.append(np.arange(lo, top + 1e-12, s))
    g = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    g = g + rng.uniform(-0.01 * rmax, 0.01 * rmax, g.shape)
    half = 0.5 * np.asarray(cfg.board.size)
    g = g[box_distance(g, cfg.board_center, half) > 1.05 * rmax]
    if cfg.sensor_in_prepare:  # the sensor's volume stays free: the soil settles around it
        g = g[cylinder_distance_x(g, cfg.sensor_center(), 0.5 * cfg.sensor.diameter, cfg.sensor.thickness) > 1.05 * rmax]
    radius = r * (1 + cfg.soil.radius_spread * rng.uniform(-1, 1, len(g))) if cfg.soil.radius_spread else np.full(len(g), r)
    return g, radius


def build_model(cfg: SceneConfig, x, radius, device, *, moving=False, start_time=0.0, sensor=False, velocity=None,
                extra_walls=()):
    """The scene's model of particles ``x`` [m], shape [N, 3], radii ``radius`` [m], shape [N], on ``device``,
    numbered as given (finalize(order="given")): the scene path numbers its beds itself (prepare.order, before
    anything refers to an id), so a run file's particle ids are the prepared state's."""
    b = ModelBuilder(gravity=cfg.gravity, normal_force=cfg.contact.normal_force)
    add_materials(b, cfg)
    b.add_particles(x, radius, cfg.soil.material, velocity=velocity)
    add_walls(b, cfg, moving=moving, start_time=start_time, sensor=sensor)
    for w in extra_walls:
        b.add_wall(w)
    return b.finalize(device, order="given")


def _press(model, solver, state, contacts, w, pressure, speed, hold_time, log, stop=None):
    """Lower the horizontal plate wall ``w`` at ``speed`` [m/s] onto the bed until its mean pressure over a
    block of steps reaches ``pressure`` [Pa], hold it there for ``hold_time`` [s]; returns the pressure
    reached [Pa] and the plate's height [m].  The plate is moved kinematically between blocks of steps
    (its mesh is refitted; each block moves it by speed x block x dt, a small fraction of a radius).
    ``stop``: a StopRequest; once requested, the press ends at the next block with _Stopped."""
    wall = model.walls[w]
    verts = np.asarray(wall.vertices, np.float64).copy()
    area = float(np.prod(verts[:, :2].max(0) - verts[:, :2].min(0)))
    wd = model.wall_data
    block = 20
    dz = speed * block * solver.dt
    p_mean, t_press = 0.0, 0.0
    t_max = 2.0 * float(verts[0, 2]) / speed  # the plate cannot travel farther than twice its start height
    while p_mean < pressure and t_press < t_max:
        verts[:, 2] -= dz
        model.set_wall_vertices(w, verts)
        solver.rebuild(state, contacts)
        wd.impulse.zero_()
        solver.advance(state, contacts, None, block)
        t_press += block * solver.dt
        p_mean = float(wd.impulse.numpy()[w][2]) / (block * solver.dt) / area
        if stop is not None and stop.requested:
            raise _Stopped
    held = 0.0
    while held < hold_time:  # at rest under the load
        wd.impulse.zero_()
        solver.advance(state, contacts, None, block)
        held += block * solver.dt
        if stop is not None and stop.requested:
            raise _Stopped
    p_mean = float(wd.impulse.numpy()[w][2]) / (block * solver.dt) / area
    return p_mean, float(verts[0, 2])


def _fill_in_layers(cfg: SceneConfig, device, rng, progress, log, threads=None):
    """The bench's preparation: the bin filled in layers of prepare.compaction_layer, each settled under
    gravity and then pressed by a plate covering the bin to prepare.compaction_pressure, held for
    prepare.relax_time and lifted off.  Returns (model, state, rms speed, steps) of the bed after its last
    settle, unloaded (not yet struck off).

    Saved after every layer (x, v, radius, the layers done, the steps and the random generator's state) to
    settling_path(cfg); the next prepare continues from the last layer saved and gives the same bed bit for
    bit (each layer starts from positions and velocities alone: a fresh model, no contact history).  A SIGTERM
    or the first Ctrl-C stops at the next block of steps (KeyboardInterrupt), losing at most the layer under
    way."""
    pc = cfg.prepare
    n_layers = int(math.ceil(cfg.fill_height / pc.compaction_layer - 1e-9))
    x = np.zeros((0, 3))
    radius = np.zeros(0)
    v = np.zeros((0, 3))
    steps_total = 0
    part = settling_path(cfg)
    first = 0
    resumed = _load_settling(cfg, part, log, layered=True)
    if resumed is not None:
        arrays, attrs = resumed
        x, radius, v = (np.asarray(arrays[k], np.float64).reshape(-1, 3) if k != "radius" else
                        np.asarray(arrays[k], np.float64) for k in ("x", "radius", "v"))
        first, steps_total = int(attrs["layers_done"]), int(attrs["settle_steps"])
        rng.bit_generator.state = json.loads(attrs["rng_state"])

    def save(k_done, x, radius, v, steps_total):
        t0 = time.perf_counter()
        checkpoint.write_netcdf_atomic(checkpoint.to_dataset({"x": x, "v": v, "radius": radius}, {
            "kind": "layered fill (prepare, first stage, unfinished)", "scene": cfg.name,
            "settle_key": cfg.settle_key(), "layers_done": int(k_done), "layers": n_layers,
            "settle_steps": int(steps_total), "rng_state": json.dumps(rng.bit_generator.state), "device": str(device)}),
            part)
        log(f"prepare: saved the fill after layer {k_done}/{n_layers} to {part} ({time.perf_counter() - t0:.1f} s); "
            "`dem-warp prepare` continues from it")

    stop = StopRequest("prepare: stopping the layered fill at the next block of steps; it continues from the last "
                       "layer saved (Ctrl-C again: stop now)", lambda m: print(m, file=sys.stderr, flush=True)).install()
    try:
        x, radius, v, v_rms, steps_total = _layers(cfg, device, rng, progress, log, threads, x, radius, v, first,
                                                   n_layers, steps_total, save, stop)
        # lifted off: the last layer rests unloaded, as the bench's bed does before the test
        model = build_model(cfg, x, radius, device, velocity=v, sensor=cfg.sensor_in_prepare)
        solver = _solver(model, cfg.settle_dt, threads)
        state = model.state()
        contacts = solver.contacts(state)
        steps, v_rms = settle(model, solver, state, contacts, pc.settle_time / n_layers, pc.velocity_threshold,
                              progress=progress, desc="unloaded", stop=stop)
    except _Stopped:
        log(f"prepare: stopped; the layered fill continues from {part} next time")
        raise
    finally:
        stop.restore()
    return model, state, v_rms, steps_total + steps


def _layers(cfg, device, rng, progress, log, threads, x, radius, v, first, n_layers, steps_total, save, stop):
    """Layers ``first`` .. n_layers - 1 of the layered fill onto the bed (x, radius, v); each one saved when
    done (``save(layers_done, x, radius, v, steps)``); returns (x, radius, v, rms speed, steps)."""
    from . import geometry
    from .model import Wall
    pc = cfg.prepare
    L = np.asarray(cfg.bin.size)
    rmax = cfg.soil.radius * (1 + cfg.soil.radius_spread)
    v_rms = float("nan")
    for k in range(first, n_layers):
        z_top = min((k + 1) * pc.compaction_layer, cfg.fill_height)
        surface = float(np.max(x[:, 2] + radius)) if len(x) else 0.0
        lo = surface + 1.02 * rmax
        # the lattice (packing 0.49) over the layer's height x overfill (a settled bed: ~0.58-0.60)
        hi = min(lo + (z_top - surface) * pc.overfill, L[2] - 2.5 * rmax)
        if hi <= lo:
            log(f"prepare: layer {k + 1}/{n_layers}: the bed already reaches {surface:.4f} m >= {z_top:.4f} m; pressed again")
        xn, rn = lattice(cfg, rng, (lo, hi)) if hi > lo else (np.zeros((0, 3)), np.zeros(0))
        x = np.vstack([x, xn])
        radius = np.concatenate([radius, rn])
        vn = rng.normal(0, 0.01, xn.shape)
        if cfg.prepare.fill_speed > 0:  # sideways: the bed forgets its lattice (docs/scene.md)
            vn = vn + rng.normal(0, cfg.prepare.fill_speed, xn.shape) * [1.0, 1.0, 0.0]
        v = np.vstack([v, vn])
        top = float(np.max(x[:, 2] + radius))
        pv, pt = geometry.plate([0.5 * L[0], 0.5 * L[1], top + 0.5 * rmax], [0.5 * L[0], 0, 0], [0, 0.5 * L[1], 0])
        plate = Wall("compaction_plate", pv, pt, cfg.board.material)
        model = build_model(cfg, x, radius, device, velocity=v, sensor=cfg.sensor_in_prepare, extra_walls=[plate])
        solver = _solver(model, cfg.settle_dt, threads)
        state = model.state()
        contacts = solver.contacts(state)
        steps, v_rms = settle(model, solver, state, contacts, pc.settle_time / n_layers, pc.velocity_threshold,
                              progress=progress, desc=f"layer {k + 1}/{n_layers}", stop=stop)
        p, z_plate = _press(model, solver, state, contacts, model.wall_index("compaction_plate"),
                            pc.compaction_pressure, pc.compaction_speed, pc.relax_time, log, stop=stop)
        steps_total += steps
        x = state.x.numpy().astype(np.float64)
        v = state.v.numpy().astype(np.float64)
        log(f"prepare: layer {k + 1}/{n_layers} ({len(x)} particles up to {z_top:.3f} m) pressed to {p / 1e3:.1f} kPa "
            f"(target {pc.compaction_pressure / 1e3:.1f} kPa), plate at {z_plate:.4f} m")
        save(k + 1, x, radius, v, steps_total)
        if _STOP_FILL_AFTER_LAYER is not None and k + 1 >= _STOP_FILL_AFTER_LAYER:
            raise _Stopped
    return x, radius, v, v_rms, steps_total


def _progress(total, desc, enabled, initial=0):
    from .progress import progress
    return progress(total, desc, initial=initial, enabled=enabled)


def settle(model, solver, state, contacts, t_max, v_rms_stop, *, check_every=200, progress=True, desc="settle",
           done=0, save=None, save_every=600.0, stop_after=None, stop=None, bonds=None):
    """Step ``state`` for up to ``t_max`` [s] in blocks of ``check_every`` steps until the rms speed [m/s] falls
    below ``v_rms_stop``; returns (steps, rms speed).  ``done``: steps already taken (a resumed settle; the
    blocks stay where an uninterrupted one has them, so it ends bit-identically).  ``save(k)``: called after a
    block every ``save_every`` seconds of wall time and when stopped (the first Ctrl-C or a SIGTERM end the block),
    with the steps taken so far, before the interruption goes on up as KeyboardInterrupt; ``stop_after``: stop (KeyboardInterrupt) after that many steps
    (tests).  ``stop``: a StopRequest installed by the caller (the layered fill), checked at each block's end
    instead of one of the settle's own.  ``bonds``: step with them (the bonded relaxation; default: unbonded)."""
    steps = int(math.ceil(t_max / solver.dt))
    bar = _progress(steps, desc, progress, initial=done)
    v_rms = float("nan")
    k = int(done)
    t_saved = time.perf_counter()
    own = stop is None
    if own:
        stop = StopRequest(f"{desc}: stopping after this block of {check_every} steps to save the bed (Ctrl-C again: "
                           "stop now, from the last save)", lambda m: print(m, file=sys.stderr, flush=True))
    if save is not None and own:
        stop.install()
    try:
        while k < steps:
            n = min(check_every, steps - k)
            solver.advance(state, contacts, bonds, n)  # one captured graph per block where graphs are on
            k += n
            v = state.v.numpy()
            v_rms = float(np.sqrt((v.astype(np.float64) ** 2).sum(1).mean()))
            if bar is not None:
                bar.update(n)
                bar.set_postfix(t=f"{state.t:.3f}s", v_rms=f"{v_rms:.2e}")
            if v_rms < v_rms_stop and state.t > 10 * solver.dt * check_every:
                break
            if stop.requested or (stop_after is not None and k >= stop_after):
                raise _Stopped
            if save is not None and time.perf_counter() - t_saved >= save_every and k < steps:
                save(k)
                t_saved = time.perf_counter()
    except _Stopped:
        if save is not None:
            save(k)  # a block boundary: the state after k steps
        raise
    finally:
        if bar is not None:
            bar.close()
        if own:
            stop.restore()
    return k, v_rms


class _Stopped(KeyboardInterrupt):
    """A settle stopped at a block's end (SIGTERM, the first Ctrl-C, or stop_after): the state is whole and saved."""


def _band(cfg: SceneConfig, radius):
    """The measuring band: 0.2-0.8 x fill height, 2 R_max from the walls [m]; returns (lo, hi, volume outside the
    board [m3])."""
    H = cfg.fill_height
    rmax = float(radius.max())
    lo = np.array([2 * rmax, 2 * rmax, 0.2 * H])
    hi = np.array([cfg.bin.size[0] - 2 * rmax, cfg.bin.size[1] - 2 * rmax, 0.8 * H])
    vol = np.prod(hi - lo)
    half = 0.5 * np.asarray(cfg.board.size)
    blo = np.maximum(np.asarray(cfg.board_center) - half, lo)
    bhi = np.minimum(np.asarray(cfg.board_center) + half, hi)
    vol -= np.prod(np.maximum(bhi - blo, 0))
    return lo, hi, float(vol)


def packing_fraction(cfg: SceneConfig, x, radius) -> float:
    """Solid fraction of the band 0.2-0.8 x fill height, 2 R_max from the walls, outside the board [-]."""
    lo, hi, vol = _band(cfg, radius)
    inside = np.all((x > lo) & (x < hi), axis=1)
    return float(np.sum(4 / 3 * math.pi * radius[inside] ** 3) / vol)


def coordination_number(cfg: SceneConfig, x, radius) -> float:
    """Mean number of touching neighbours (|x_i - x_j| < R_i + R_j) of the particles whose centres lie in the
    band of packing_fraction [-]; every neighbour counts, inside the band or not."""
    from scipy.spatial import cKDTree
    lo, hi, _ = _band(cfg, radius)
    inside = np.all((x > lo) & (x < hi), axis=1)
    if not inside.any():
        return float("nan")
    pairs = cKDTree(x).query_pairs(2 * float(radius.max()), output_type="ndarray")
    i, j = pairs[:, 0], pairs[:, 1]
    touch = np.linalg.norm(x[i] - x[j], axis=1) < radius[i] + radius[j]
    z = np.bincount(i[touch], minlength=len(x)) + np.bincount(j[touch], minlength=len(x))
    return float(z[inside].mean())


def check_bond_step(cfg: SceneConfig, z: int = 6, log=print):
    """Fail early (before settling) when dt exceeds the bond stability bound
    for z = 6 bonds on a particle, the fewest a settled bonded bed gives its
    most bonded particles; the exact check follows bond formation.  Returns
    the bound for the most bonds any packing of equal spheres can give one
    particle (worst_bond_count) [s], None without bonds.  With
    time.allow_unstable_dt the dt is warned about through ``log`` instead."""
    b = cfg.soil.bonds
    if b is None or not b.enabled:
        return
    from .errors import ConfigError
    from .bonds import bond_time_step_bound
    rho = cfg.materials[cfg.soil.material].density
    r = cfg.soil.radius * (1 - cfg.soil.radius_spread)
    m = rho * 4.0 / 3.0 * math.pi * r**3
    p = scene_bond_params(cfg)
    bound = bond_time_step_bound(p, m, r, z)
    if cfg.dt > bound and cfg.time.allow_unstable_dt:
        from .bonds import unstable_dt_warning
        log(f"prepare: {unstable_dt_warning(cfg.dt, bound, z)}")
    elif cfg.dt > bound:
        raise ConfigError("time.dt", cfg.dt, f"must not exceed {bound:.4g} s, the stability bound of these bonds for "
                          f"{z} bonds on a particle (docs/physics.md; time.allow_unstable_dt = true runs it on purpose)")
    return bond_time_step_bound(p, m, r, worst_bond_count(b.contact_radius_factor))


def worst_bond_count(contact_radius_factor: float) -> int:
    """Most bonds a sphere among equal spheres can form within contact_radius_factor x 2R of its centre
    without overlaps: 12 (the kissing number), 13 from a factor of 1.045 on (the thirteen-spheres problem:
    13 unit spheres fit around one at a centre distance of 2 x 1.0448)."""
    return 13 if contact_radius_factor >= 1.045 else 12


def _settle_stage(cfg: SceneConfig, device, stage: Path, progress, log, threads=None):
    """Fill, settle unbonded, strike off; save the result to ``stage`` before anything can fail on it."""
    rng = np.random.default_rng(cfg.prepare.seed)
    bonds = None  # bonds formed during the fill (soil.bonds.formation_time)
    if cfg.prepare.compaction_pressure > 0:
        log(f"prepare: filling in layers of {cfg.prepare.compaction_layer * 1000:g} mm, each pressed to "
            f"{cfg.prepare.compaction_pressure / 1e3:g} kPa, on {device}")
        model, state, v_rms, steps = _fill_in_layers(cfg, device, rng, progress, log, threads)
        radius = model.radius_np
    else:
        part = settling_path(cfg)
        resumed = _load_settling(cfg, part, log)
        if resumed is None:
            x, radius = lattice(cfg, rng)
            log(f"prepare: {len(x)} particles in a {x[:, 2].max() + radius.max():.3f} m column on {device}")
            vel = rng.normal(0, 0.01, x.shape)  # break the lattice's symmetry
            if cfg.prepare.fill_speed > 0:  # sideways: the bed forgets its lattice (docs/scene.md)
                vel = vel + rng.normal(0, cfg.prepare.fill_speed, x.shape) * [1.0, 1.0, 0.0]
            done = 0
        else:
            arrays, done = resumed
            x, radius, vel = (np.asarray(arrays[k], np.float64) for k in ("x", "radius", "v"))
        model = build_model(cfg, x, radius, device, velocity=vel, sensor=cfg.sensor_in_prepare)
        solver = _solver(model, cfg.settle_dt, threads)
        params = scene_bond_params(cfg) if cfg.bonds_in_fill else None
        if params is not None:
            solver.contact_while_bonded = bool(cfg.soil.bonds.contact_while_bonded)
        if resumed is None:
            state = model.state()
            contacts = solver.contacts(state)
        else:
            state = checkpoint.restore_state(model, arrays)
            contacts = checkpoint.restore_contacts(solver, arrays)
            bonds = checkpoint.restore_bonds(model, arrays, params) if params is not None else None

        def save(k):
            t0 = time.perf_counter()
            checkpoint.save(part, state, contacts, bonds, extra={"radius": radius},
                            attrs={"kind": "settling bed (prepare, first stage, unfinished)", "scene": cfg.name,
                                   "settle_key": cfg.settle_key(), "settle_steps": int(k), "device": str(device)})
            log(f"prepare: saved the settling bed at t = {state.t:.3f} s ({k} steps) to {part} "
                f"({time.perf_counter() - t0:.1f} s); `dem-warp prepare` continues from it")

        if params is not None and bonds is None:  # bonds formed during the fill: settle unbonded up to their time
            done, _ = settle(model, solver, state, contacts, cfg.soil.bonds.formation_time, 0.0, progress=progress,
                             desc="settle (unbonded)", done=done, save=save, save_every=cfg.prepare.save_interval,
                             stop_after=_STOP_SETTLE_AFTER)
            bonds = form_scene_bonds(cfg, model, solver, state, contacts)
            solver.check_bonds(bonds, allow=cfg.time.allow_unstable_dt, log=lambda m: log(f"prepare: {m}"))
            log(f"prepare: formed {bonds.count} bonds at t = {state.t:.3f} s of the settle "
                f"(soil.bonds.formation_time; {2 * bonds.count / model.particle_count:.2f} per particle); settling on "
                "with them")
        steps, v_rms = settle(model, solver, state, contacts, cfg.prepare.settle_time, cfg.prepare.velocity_threshold,
                              progress=progress, done=done, save=save, save_every=cfg.prepare.save_interval,
                              stop_after=_STOP_SETTLE_AFTER, bonds=bonds)
        log(f"prepare: settled for {state.t:.3f} s ({steps} steps), rms speed {v_rms:.2e} m/s"
            + (f"; {bonds.intact()} of {bonds.count} bonds intact" if bonds is not None else ""))
    settled = bool(v_rms < cfg.prepare.velocity_threshold)
    if not settled:
        log(f"prepare: warning: the bed did not come to rest within prepare.settle_time = {cfg.prepare.settle_time:g} s: "
            f"rms speed {v_rms:.3g} m/s > prepare.velocity_threshold = {cfg.prepare.velocity_threshold:.3g} m/s "
            "(recorded in the file as settled = 0; raise settle_time for a bed at rest)")
    xs = state.x.numpy().astype(np.float64)
    keep = xs[:, 2] + radius <= cfg.fill_height
    log(f"prepare: struck off {int((~keep).sum())} particles above {cfg.fill_height:.3f} m")
    for wall, ids in model.particles_inside_walls(xs).items():  # caught inside a thin closed wall: they would chatter
        keep[ids] = False
        log(f"prepare: removed {len(ids)} particle(s) whose centres lay inside the {wall} (ids {ids[:10].tolist()}"
            f"{' ...' if len(ids) > 10 else ''})")
    arrays = {"x": xs[keep], "v": state.v.numpy()[keep].astype(np.float64), "radius": radius[keep]}
    if bonds is not None:  # the fill's bonds, less those of the particles struck off
        arrays.update(_kept_bonds(bonds, keep))
    checkpoint.write_netcdf_atomic(checkpoint.to_dataset(arrays, {
        "kind": "settled bed (prepare, first stage)", "scene": cfg.name, "settle_key": cfg.settle_key(),
        "settled": int(settled), "settle_rms_speed": v_rms, "settle_time": steps * cfg.settle_dt,
        "settle_dt": cfg.settle_dt, "compaction_pressure": cfg.prepare.compaction_pressure,
        "compaction_layer": cfg.prepare.compaction_layer if cfg.prepare.compaction_pressure else 0.0,
        "device": str(device)}), stage)
    log(f"prepare: saved the settled bed to {stage}")
    settling_path(cfg).unlink(missing_ok=True)  # the unfinished settle it continued, if any
    return arrays, settled, v_rms


def form_scene_bonds(cfg: SceneConfig, model, solver, state, contacts) -> Bonds:
    """The scene's bonds between the soil pairs now within soil.bonds.contact_radius_factor x (R_i + R_j)."""
    solver.rebuild(state, contacts)
    return Bonds.form(model, state, contacts, scene_bond_params(cfg),
                      contact_radius=cfg.soil.bonds.contact_radius_factor * model.radius_np,
                      materials=[model.material_table.id(cfg.soil.material)])


def _kept_bonds(bonds: Bonds, keep: np.ndarray) -> dict:
    """The bond arrays (checkpoint names) of the bonds between particles where ``keep`` is True, renumbered
    to the kept particles' order; the broken count is that of the bonds kept."""
    out = checkpoint.subset(bonds.to_numpy(), keep)
    out["bond_broken_count"] = np.array([int((np.asarray(out["bond_active"]) == 0).sum())], np.int32)
    return out


def _renumbered_bonds(arrays: dict, perm: np.ndarray) -> dict:
    """The bond arrays of ``arrays`` with their particle ids mapped through the renumbering ``perm``
    (new particle k is old particle perm[k])."""
    new_id = np.empty(len(perm), np.int64)
    new_id[perm] = np.arange(len(perm))
    return dict(arrays, bond_pairs=new_id[np.asarray(arrays["bond_pairs"], np.int64).reshape(-1, 2)])


def prepare(cfg: SceneConfig, device=None, *, out: Path | None = None, progress=True, log=print,
            threads: int | str | None = None) -> Path:
    """Build and save the 0-moment state of ``cfg``'s soil depth; returns the file path.  ``threads``: CPU
    threads of each step (Solver(threads=...); None: the default serial step)."""
    device = wp.get_device(device)
    t_wall = time.perf_counter()
    worst = check_bond_step(cfg, log=log)
    from .solver import load_kernels
    load_kernels(device, log)
    if worst is not None and cfg.dt > worst and not cfg.time.allow_unstable_dt:
        log(f"prepare: note: dt = {cfg.dt:.4g} s exceeds {worst:.4g} s, the bond stability bound for the most bonds a "
            f"packing of equal spheres can give one particle ({worst_bond_count(cfg.soil.bonds.contact_radius_factor)}); "
            "if the settled bed holds such a particle the bonding step refuses this dt (the settled bed is kept)")
    donor = None if cfg.bonds_in_fill else relaxed_donor(cfg)
    bonds = None
    if donor is not None:  # the same relaxed bed under other bond parameters: form this scene's bonds on it
        arrays, dattrs = checkpoint.load(donor)
        xk, rk = (np.asarray(arrays[k], np.float64) for k in ("x", "radius"))
        settled, v_rms = bool(dattrs["settled"]), float(dattrs["settle_rms_speed"])
        log(f"prepare: using the relaxed bed of {donor} ({len(xk)} particles; the same bed up to the bonds, "
            "relaxation skipped): forming this scene's bonds on it")
        model = build_model(cfg, xk, rk, device, velocity=np.zeros_like(xk), sensor=cfg.sensor_in_prepare)
        solver = _solver(model, cfg.dt, threads)
        state = checkpoint.restore_state(model, arrays)
        contacts = checkpoint.restore_contacts(solver, arrays)
    else:
        model, solver, state, contacts, bonds, settled, v_rms = _relax_stage(cfg, device, progress, log, threads)
    b = cfg.soil.bonds
    if scene_bond_params(cfg) is not None and not cfg.bonds_in_fill:
        bonds = form_scene_bonds(cfg, model, solver, state, contacts)
    bonded_relax = (bonds is not None and bonds.count > 0 and not b.contact_while_bonded
                    and not cfg.bonds_in_fill)  # bonds formed in the fill: relaxed with them already
    if bonded_relax and cfg.dt <= solver.bond_time_step_bound(bonds)[0]:
        # the contacts of bonded pairs will be off in the runs: hand the static load they carry to the bonds
        # now, or the bed moves by itself from the run's first step (docs/physics.md, 'Parallel bond')
        solver.contact_while_bonded = False
        log(f"prepare: relaxing {cfg.prepare.relax_time * 1000:g} ms with the bonds, the contacts of bonded pairs "
            "off (soil.bonds.contact_while_bonded = false)")
        # under Cundall's local damping: the bonds carry no damping, and with the contacts of bonded pairs off
        # little else dissipates, so the bed would ring about its equilibrium for the whole relaxation (and
        # into its runs); the runs themselves step undamped
        undamped, solver.damping = solver.damping, BONDED_RELAX_DAMPING
        settle(model, solver, state, contacts, cfg.prepare.relax_time, 0.0, progress=progress, desc="relax bonded",
               bonds=bonds)
        solver.damping = undamped
        state.clear_motion()
    return _save_prepared(cfg, device, out, model, solver, state, contacts, bonds, settled, v_rms, t_wall, log,
                          relaxed_unbonded=not bonded_relax)


def relaxed_donor(cfg: SceneConfig) -> Path | None:
    """A 0-moment state in output.prepared_dir of the same relaxed bed as ``cfg`` (its ``relax_key``: the same
    scene up to the bond parameters) but another preparation key, whose positions and contact history
    prepare bonds again instead of relaxing; None if there is none."""
    own, key = prepared_path(cfg), cfg.relax_key()
    for path in sorted(own.parent.glob(own.name.replace(cfg.preparation_key(), "*"))):
        if path == own or "-settled-" in path.name or "-settling-" in path.name:
            continue
        attrs = checkpoint.read_attrs(path)
        if attrs.get("kind") == "0-moment state" and attrs.get("relax_key") == key:
            return path
    return None


def _relax_stage(cfg: SceneConfig, device, progress, log, threads):
    """The settled bed (saved stage, else settled now), renumbered, relaxed at the run's dt with its motion
    cleared: (model, solver, state, contacts, settled, settle rms speed)."""
    stage = settled_path(cfg)
    if stage.exists():
        arrays, sattrs = checkpoint.load(stage)
        settled, v_rms = bool(sattrs["settled"]), float(sattrs["settle_rms_speed"])
        log(f"prepare: using the settled bed {stage} ({len(np.asarray(arrays['x']))} particles; settled "
            f"{sattrs['settle_time']:.3f} s, rms speed {v_rms:.2e} m/s)")
    else:
        arrays, settled, v_rms = _settle_stage(cfg, device, stage, progress, log, threads)
    xk, rk, vk = (np.asarray(arrays[k], np.float64) for k in ("x", "radius", "v"))
    if cfg.prepare.order != "fill":  # neighbours close in memory (cache, L2): renumber before anything refers to ids
        perm = library_order(xk, float(rk.max()), cfg.prepare.order)
        xk, rk, vk = xk[perm], rk[perm], vk[perm]
        if "bond_pairs" in arrays:
            arrays = _renumbered_bonds(arrays, perm)
    model = build_model(cfg, xk, rk, device, velocity=vk, sensor=cfg.sensor_in_prepare)
    solver = _solver(model, cfg.dt, threads)
    state = model.state()
    contacts = solver.contacts(state)
    bonds = checkpoint.restore_bonds(model, arrays, scene_bond_params(cfg)) if cfg.bonds_in_fill else None
    if bonds is not None:
        solver.check_bonds(bonds, allow=cfg.time.allow_unstable_dt, log=lambda m: log(f"prepare: {m}"))
        if cfg.soil.bonds is not None:
            solver.contact_while_bonded = bool(cfg.soil.bonds.contact_while_bonded)
    settle(model, solver, state, contacts, cfg.prepare.relax_time, 0.0, progress=progress,
           desc="relax" if bonds is None else "relax bonded", bonds=bonds)
    state.clear_motion()
    return model, solver, state, contacts, bonds, settled, v_rms


def _save_prepared(cfg, device, out, model, solver, state, contacts, bonds, settled, v_rms, t_wall, log,
                   relaxed_unbonded=True) -> Path:
    """Write the 0-moment state (then refuse a dt above the bonds' stability bound, the file kept); its
    ``relax_key`` only where its positions are the unbonded relaxation's (``relaxed_unbonded``), so that only
    such a file lends its bed to another bond setting."""
    bound, z_max = solver.bond_time_step_bound(bonds) if bonds is not None and bonds.count else (math.inf, 0)
    xf = state.x.numpy().astype(np.float64)
    phi = packing_fraction(cfg, xf, model.radius_np)
    rho_bulk = phi * cfg.materials[cfg.soil.material].density
    z_c = coordination_number(cfg, xf, model.radius_np)
    top = float(np.max(xf[:, 2] + model.radius_np))
    nb = bonds.count if bonds else 0
    log(f"prepare: {model.particle_count} particles, surface at {top:.4f} m, packing fraction {phi:.3f} "
        f"(bulk density {rho_bulk:.0f} kg/m3), coordination number {z_c:.2f}, "
        f"{nb} bonds ({2 * nb / model.particle_count:.2f} per particle)")
    state.time.zero_()
    state.step_count = 0
    path = Path(out) if out else prepared_path(cfg)
    checkpoint.save(path, state, contacts, bonds,
                    extra={"radius": model.radius_np, "material": model.material_np.astype(np.int32)},
                    attrs={"kind": "0-moment state", "scene": cfg.name, "preparation_key": cfg.preparation_key(),
                           "relax_key": cfg.relax_key() if relaxed_unbonded else "",
                           "soil_depth": cfg.soil.depth, "fill_height": cfg.fill_height, "particle_count": model.particle_count,
                           "bond_count": nb, "packing_fraction": phi, "surface_height": top,
                           "bulk_density": rho_bulk, "coordination_number": z_c,
                           "device": str(device), "wall_seconds": time.perf_counter() - t_wall,
                           "wall_names": ",".join(w.name for w in model.walls),
                           "bond_dt_bound": bound, "max_bonds_per_particle": z_max,
                           "settled": int(settled), "settle_rms_speed": v_rms})
    log(f"prepare: wrote {path} ({time.perf_counter() - t_wall:.1f} s); bond stability bound {bound:.4g} s "
        f"(at most {z_max} bonds on a particle), dt {cfg.dt:.4g} s")
    if cfg.dt > bound and cfg.time.allow_unstable_dt:
        from .bonds import unstable_dt_warning
        log(f"prepare: {unstable_dt_warning(cfg.dt, bound, z_max)}")
    elif cfg.dt > bound:  # checked after saving: the settled bed is kept, the run refuses this dt
        from .errors import ConfigError
        raise ConfigError("time.dt", cfg.dt, f"must not exceed {bound:.4g} s, the stability bound of the bonds just formed "
                          f"({z_max} bonds on one particle); the 0-moment state is saved in {path}, but a run refuses "
                          "this dt: lower time.dt (docs/scene.md, 'The time step')")
    return path
