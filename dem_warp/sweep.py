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
from .runner import Run, default_output, is_complete, run_name
from .scene import SceneConfig

FACTORS = {"amplitude": "board.amplitude", "frequency": "board.frequency", "depth": "soil.depth"}


def design_runs(cfg: SceneConfig, factors=("amplitude", "frequency", "depth"), distances=False):
    """List of override lists, one per run, without duplicates."""
    seen, runs = set(), []
    base = {"amplitude": cfg.board.amplitude, "frequency": cfg.board.frequency, "depth": cfg.soil.depth}
    for f in factors:
        if f not in FACTORS:
            raise ValueError(f"unknown factor {f!r}; known: {sorted(FACTORS)}")
        for level in getattr(cfg.design, f):
            cond = dict(base, **{f: level})
            dists = [d for d in cfg.design.distances if d > cfg.board.amplitude + 2 * cfg.soil.radius] if distances else [None]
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


def _run_task(scene_dict, source, overrides, device, resume):
    """One sweep task: (scene, overrides) -> output path.  Picklable, so an
    executor (concurrent.futures, or dask.distributed's ``client.get_executor()``)
    can run it in another process or on another machine."""
    from .scene import from_dict
    cfg = from_dict(scene_dict, source=source).with_overrides(overrides)
    return str(Run(cfg, device, out=default_output(cfg), progress=False, log=lambda m: None).execute(resume=resume))


def run_sweep(cfg: SceneConfig, device, *, factors=("amplitude", "frequency", "depth"), distances=False, resume=True,
              dry_run=False, progress=True, log=None, executor=None):
    """Run the design; with ``executor`` (a concurrent.futures.Executor) the
    incomplete runs are submitted as independent tasks and awaited."""
    log = log or (lambda m: print(m, file=sys.stderr))
    runs = design_runs(cfg, factors, distances)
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
            futures.append(executor.submit(_run_task, raw, cfg.source, ov, device, resume))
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
        Run(c, device, out=out, progress=progress, log=log).execute(resume=resume)
    return outs
