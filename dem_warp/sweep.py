"""The single-factor design as one resumable sweep (sequential, one device).

Each factor varies over its levels while the others stay at level 0 (the
scene's own values).  With probes (default) one run per condition records
every distance; with ``distances=True`` a physical sensor is buried at each
design distance, one run each.  Complete output files are skipped, stopped
ones resumed, so the sweep can be stopped and started at will.  Each run is
an independent task (scene + overrides -> one file): the shape a
dask.distributed scheduler with one worker per GPU needs.
"""
from __future__ import annotations

import math
import sys

import xarray as xr

from .progress import format_duration
from .output import default_output, is_complete, run_name
from .runner import Run
from .scene import SceneConfig

FACTORS = {"amplitude": "board.amplitude", "frequency": "board.frequency", "depth": "soil.depth"}


def design_runs(cfg: SceneConfig, factors=("amplitude", "frequency", "depth"), distances=False):
    """List of override lists, one per run, without duplicates."""
    base = {"amplitude": cfg.board.amplitude, "frequency": cfg.board.frequency, "depth": cfg.soil.depth}
    conds = []
    for f in factors:
        if f not in FACTORS:
            raise ValueError(f"unknown factor {f!r}; known: {sorted(FACTORS)}")
        conds += [dict(base, **{f: level}) for level in getattr(cfg.design, f)]
    dists = [d for d in cfg.design.distances if d > cfg.board.amplitude + 2 * cfg.soil.radius] if distances else [None]
    return _overrides(conds, dists)


def load_design(path, cfg: SceneConfig):
    """A user's design file -> list of override lists, one per run (as design_runs).

        design = "full-factorial"        # or "single-factor" (each factor over its levels, the others at the
                                         # scene's values)
        sensor = "probes"                # or "distances": one physical-sensor run per entry of distances
        distances = ["100 mm", "250 mm"] # with sensor = "distances"
        [factors]                        # amplitude, frequency, depth: levels with units or SI numbers
        amplitude = ["5 mm", "10 mm"]
        frequency = [7, 11]
    """
    import itertools
    import tomllib
    from pathlib import Path

    from .errors import ConfigError
    from .units import parse
    path = Path(path)
    try:
        raw = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as e:
        raise ConfigError("--design", str(path), f"a readable TOML design file ({type(e).__name__}: {e})") from None
    known = {"design", "sensor", "distances", "factors"}
    for k in raw:
        if k not in known:
            raise ConfigError(f"{path.name}: {k}", raw[k], f"unknown key; known: {sorted(known)}")
    kind = raw.get("design", "single-factor")
    if kind not in ("single-factor", "full-factorial"):
        raise ConfigError(f"{path.name}: design", kind, '"single-factor" or "full-factorial"')
    sensor = raw.get("sensor", "probes")
    if sensor not in ("probes", "distances"):
        raise ConfigError(f"{path.name}: sensor", sensor, '"probes" or "distances"')
    units = {"amplitude": "m", "frequency": "Hz", "depth": "m"}
    factors = raw.get("factors") or {}
    if not factors:
        raise ConfigError(f"{path.name}: factors", None, "at least one factor with its levels")
    levels = {}
    for f, vals in factors.items():
        if f not in FACTORS:
            raise ConfigError(f"{path.name}: factors.{f}", vals, f"a factor of the run names: {sorted(FACTORS)}")
        if not isinstance(vals, list) or not vals:
            raise ConfigError(f"{path.name}: factors.{f}", vals, "a non-empty list of levels")
        levels[f] = [parse(v, units[f], f"{path.name}: factors.{f}[{i}]") for i, v in enumerate(vals)]
    dists = [None]
    if sensor == "distances":
        dl = raw.get("distances")
        if not isinstance(dl, list) or not dl:
            raise ConfigError(f"{path.name}: distances", dl, 'a non-empty list of sensor distances (sensor = "distances")')
        dists = [parse(v, "m", f"{path.name}: distances[{i}]") for i, v in enumerate(dl)]
    base = {"amplitude": cfg.board.amplitude, "frequency": cfg.board.frequency, "depth": cfg.soil.depth}
    if kind == "full-factorial":
        conds = [dict(base, **dict(zip(levels, combo))) for combo in itertools.product(*levels.values())]
    else:
        conds = [dict(base, **{f: v}) for f, vs in levels.items() for v in vs]
    return _overrides(conds, dists)


def _overrides(conds, dists):
    """Override lists of the conditions (dicts of amplitude, frequency, depth) at each sensor distance
    (None: probes, no sensor), without duplicates, in order."""
    seen, runs = set(), []
    for cond in conds:
        for d in dists:
            key = (round(cond["amplitude"], 9), round(cond["frequency"], 9), round(cond["depth"], 9), d)
            if key in seen:
                continue
            seen.add(key)
            ov = [f"board.amplitude={cond['amplitude']}", f"board.frequency={cond['frequency']}",
                  f"soil.depth={cond['depth']}"]
            ov += [f"sensor.distance={d}", "sensor.enabled=true"] if d is not None else ["sensor.enabled=false"]
            runs.append(ov)
    return runs


RATE = {"cpu": 3.0e6, "cuda": 3.7e8}
"""Recorded stepping rates of a bonded bed [particle-steps/s]: this project's 2-core CPU (quickstart),
an H100 (the full-scale study run), BENCHMARKS.md, 2026-12-15."""


def estimate_particles(cfg: SceneConfig) -> int:
    """Particles of the 0-moment state: its file's count if prepared, else the fill volume at
    packing fraction 0.58 over one particle's volume."""
    from .factory import prepared_path
    p = prepared_path(cfg)
    if p.exists():
        try:
            with xr.open_dataset(p) as ds:
                return int(ds.attrs["particle_count"])
        except (OSError, ValueError, KeyError):
            pass
    L = cfg.bin.size
    return int(L[0] * L[1] * cfg.fill_height * 0.58 / (4.0 / 3.0 * math.pi * cfg.soil.radius ** 3))


def estimate_wall(cfg: SceneConfig, device_kind: str, prepared_seen: set) -> float:
    """Wall time of one run [s], its preparation included the first time a 0-moment state is needed."""
    from .factory import prepared_path
    n = estimate_particles(cfg)
    relax = cfg.time.sensor_relax_time if cfg.sensor.enabled else 0.0
    steps = (relax + cfg.time.duration) / cfg.dt
    p = prepared_path(cfg)
    if not p.exists() and p not in prepared_seen:
        prepared_seen.add(p)
        steps += cfg.prepare.overfill * cfg.prepare.settle_time / cfg.settle_dt + cfg.prepare.relax_time / cfg.dt
    return n * steps / RATE[device_kind]


def _run_task(scene_dict, source, overrides, device, resume, threads=None):
    """One sweep task: (scene, overrides) -> output path.  Picklable, so an
    executor (concurrent.futures, or dask.distributed's ``client.get_executor()``)
    can run it in another process or on another machine."""
    from .scene import from_dict
    cfg = from_dict(scene_dict, source=source).with_overrides(overrides)
    return str(Run(cfg, device, out=default_output(cfg), progress=False, log=lambda m: None,
                   threads=threads).execute(resume=resume))


def run_sweep(cfg: SceneConfig, device, *, factors=("amplitude", "frequency", "depth"), distances=False, resume=True,
              dry_run=False, progress=True, log=None, executor=None, runs=None, threads=None):
    """Run the design; with ``executor`` (a concurrent.futures.Executor) the
    incomplete runs are submitted as independent tasks and awaited.  ``runs``: override lists (a user's
    design, load_design) in place of the scene's single-factor design."""
    log = log or (lambda m: print(m, file=sys.stderr))
    runs = design_runs(cfg, factors, distances) if runs is None else runs
    outs = []
    if executor is not None and not dry_run:
        raw = cfg.to_dict()
        raw.pop("source", None)
        futures = []
        for ov in runs:
            c = cfg.with_overrides(ov)
            out = default_output(c)
            outs.append(out)
            if out.exists() and is_complete(out):
                continue
            futures.append(executor.submit(_run_task, raw, cfg.source, ov, device, resume, threads))
        for f in futures:
            log(f"sweep: wrote {f.result()}")
        return outs
    device_kind = "cuda" if str(device).startswith("cuda") else "cpu"
    total, prepared_seen = 0.0, set()
    for i, ov in enumerate(runs):
        c = cfg.with_overrides(ov)
        out = default_output(c)
        outs.append(out)
        if dry_run:
            est = estimate_wall(c, device_kind, prepared_seen)
            total += est
            print(f"{i + 1:3d}/{len(runs)} {run_name(c)} -> {out}  (~{format_duration(est)} on {device_kind})")
            if i == len(runs) - 1:
                print(f"design: {len(runs)} runs, ~{format_duration(total)} on {device_kind} (estimated from the recorded "
                      f"throughput, {RATE[device_kind]:.1e} particle-steps/s; BENCHMARKS.md)")
            continue
        if out.exists() and is_complete(out):
            log(f"sweep: {i + 1}/{len(runs)} {run_name(c)} complete, skipped")
            continue
        log(f"sweep: {i + 1}/{len(runs)} {run_name(c)}")
        Run(c, device, out=out, progress=progress, log=log, threads=threads).execute(resume=resume)
    return outs
