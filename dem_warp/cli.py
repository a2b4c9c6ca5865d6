"""``dem-warp``: command line for scenes, runs, sweeps and analysis.

    dem-warp geometry SCENE              write the scene's STL files
    dem-warp prepare  SCENE [--set k=v]  build the 0-moment state of the soil depth
    dem-warp step-limit SCENE [--set k=v]  the prepared bed's time-step limits (Gershgorin bound, 2 / omega_max)
    dem-warp run      SCENE [--set k=v] [--device cuda:0] [--resume] [--out FILE]
    dem-warp sweep    SCENE [--factors amplitude frequency depth] [--distances] [--resume] [--workers N|gpu]
    dem-warp calibrate CALIBRATION.toml [--workers N | --scheduler ADDR]   fit soil parameters to a bench table
    dem-warp analyze  RUNS... --out DIR [--cycles N] [--partial]
    dem-warp vtk      RUN.nc --out DIR   particle snapshots for ParaView
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .errors import ConfigError, OutputError


def _scene_args(p):
    p.add_argument("scene", help="scene TOML file")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scene value, e.g. --set board.frequency=13 --set soil.depth='250 mm'")
    p.add_argument("--set-file", dest="set_files", action="append", default=[], metavar="FILE",
                   help="a TOML file of scene keys to override (e.g. the best.toml of dem-warp calibrate); "
                        "applied before --set")
    p.add_argument("--device", default=None, help="warp device: cpu or cuda:0 (default: cuda:0 if present)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--threads", type=_threads, default="auto",
                   help="CPU threads of each step: auto (default: every core for beds of 10 k particles or more, "
                        "the serial step below), N (the coloured slab layout: bit-identical for any N), or 0 "
                        "(the serial step); on 2 cores 1.8-1.9x the serial step at 25-500 k particles (BENCHMARKS.md)")


def _threads(text: str):
    """--threads: "auto" or a count >= 0 (0: the serial step)."""
    if text == "auto":
        return "auto"
    try:
        n = int(text)
    except ValueError:
        n = -1
    if n < 0:
        raise argparse.ArgumentTypeError(f"--threads = {text!r}: give auto, 0 (serial) or a number of threads")
    return n


def _init_warp(quiet_cuda: bool):
    """wp.init(); with quiet_cuda, the native library's 'could not find the CUDA driver' warning (printed to
    file descriptor 2) is kept off the terminal of a CPU run, where it means nothing."""
    import os
    import warp as wp
    if not quiet_cuda:
        wp.init()
        return
    sys.stderr.flush()
    saved = os.dup(2)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 2)
            wp.init()
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def _device(name):
    """The warp device to use; a name that is not a device here is a one-line error naming those that are."""
    import warp as wp
    _init_warp(quiet_cuda=(name == "cpu"))
    if not name:
        return "cuda:0" if wp.is_cuda_available() else "cpu"
    names = [d.alias for d in wp.get_devices()]
    if name not in names:
        raise ConfigError("--device", name, f"no such device on this machine; devices here: {', '.join(names)}")
    return name


def main(argv=None):
    """The ``dem-warp`` command: parse ``argv`` (default sys.argv[1:]) and run the subcommand; returns the exit
    status (2 for an input or output error, reported on one line naming the key or file)."""
    ap = argparse.ArgumentParser(prog="dem-warp", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--debug", action="store_true",
                    help="show the traceback of an input or output error (default: one line naming the key or file)")
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("geometry", help="write the scene's STL files")
    p.add_argument("scene", help="scene TOML file")
    p.add_argument("--out", default=None, help="folder (default: the scene's bin.stl_dir)")
    p = sub.add_parser("prepare", help="build the 0-moment state")
    _scene_args(p)
    p.add_argument("--out", default=None, help="state file (default: output.prepared_dir / NAME-depthXmm-KEY.nc)")
    p = sub.add_parser("run", help="one vibration run")
    _scene_args(p)
    p.add_argument("--out", default=None, help="output netCDF file")
    p.add_argument("--resume", action="store_true", help="continue from the last checkpoint (a complete run: nothing to do)")
    p.add_argument("--force", action="store_true", help="recompute even if the output holds a complete run")
    p = sub.add_parser("sweep", help="the scene's single-factor design or a design file, resumable; on dask.distributed with --workers")
    _scene_args(p)
    p.add_argument("--factors", nargs="+", default=["amplitude", "frequency", "depth"],
                   help="factors to vary, each over its design levels (default: amplitude frequency depth)")
    p.add_argument("--distances", action="store_true",
                   help="one physical-sensor run per design distance (default: probes give all distances in one run)")
    p.add_argument("--resume", action="store_true", help="skip complete runs and resume stopped ones")
    p.add_argument("--dry-run", action="store_true",
                   help="list the runs with an estimated wall time each and for the design (on --device)")
    p.add_argument("--workers", default=None,
                   help="run on a local dask.distributed cluster of N worker processes, or 'gpu': one worker per "
                        "visible GPU (exit code: the number of failed runs)")
    p.add_argument("--design", default=None,
                   help="a design file (TOML: factors with levels, single-factor or full-factorial; docs/scene.md) "
                        "in place of the scene's single-factor design")
    p.add_argument("--scheduler", default=None, help="submit to a running dask.distributed scheduler (tcp://HOST:PORT)")
    p.add_argument("--report", default=None, help="after the sweep, write the tables and figures of its runs here "
                                                  "(dem-warp analyze on the design's complete runs)")
    p = sub.add_parser("step-limit", help="the time-step limits of the prepared 0-moment state (docs/scene.md)")
    p.add_argument("scene", help="scene TOML file")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scene value (as for run)")
    p.add_argument("--state", default=None, help="a 0-moment state file (default: the scene's prepared one)")
    p.add_argument("--no-contacts", action="store_true", help="the bonds alone (skips the contact search)")
    p = sub.add_parser("calibrate", help="search soil parameters until simulated peak pressures match a bench table")
    p.add_argument("calibration", help="calibration TOML file (docs/calibration.md)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a value of the calibration's scene for every trial")
    p.add_argument("--device", default=None, help="warp device: cpu or cuda:0 (default: cuda:0 if present)")
    p.add_argument("--workers", default=None, help="run each trial's conditions on a local dask.distributed cluster "
                                                   "of N worker processes, or 'gpu': one per visible GPU")
    p.add_argument("--scheduler", default=None, help="submit to a running dask.distributed scheduler (tcp://HOST:PORT)")
    p.add_argument("--threads", type=_threads, default="auto", help="CPU threads of each run's step (as for run)")
    p = sub.add_parser("analyze", help="tables and figures from run files")
    p.add_argument("runs", nargs="+", help="netCDF run files or folders")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--cutoff", type=float, default=5e3, help="cut-off pressure for the transmission distance [Pa]")
    p.add_argument("--terms", type=int, default=2, help="exponential terms of the attenuation fit (1-3)")
    p.add_argument("--cycles", type=int, default=5, help="stable excitation cycles whose maxima give the peak "
                                                        "pressure (the study: 5; the run needs one more, the transient)")
    p.add_argument("--partial", action="store_true", help="analyze incomplete runs (stopped or still going) over "
                                                         "the samples written so far, instead of skipping them")
    p = sub.add_parser("vtk", help="particle snapshots of a run as VTK files")
    p.add_argument("run", help="run file (netCDF) with particle snapshots")
    p.add_argument("--out", required=True, help="folder for the VTK files")
    a = ap.parse_args(argv)
    try:
        return _dispatch(a)
    except (ConfigError, OutputError) as e:
        if a.debug:
            raise
        print(f"dem-warp: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


def _sweep_report(outs, folder):
    """analyze the sweep's complete run files into ``folder`` (incomplete ones are named and skipped)."""
    from .analysis.report import analyze_runs
    files = [Path(o) for o in outs if Path(o).exists()]
    analyze_runs(files, folder)


def _dispatch(a):
    from .scene import load_scene, load_set_file
    if getattr(a, "set_files", None):
        a.overrides = [o for f in a.set_files for o in load_set_file(f)] + a.overrides
    if a.cmd == "calibrate":
        from .calibrate import calibrate, load_calibration
        cal = load_calibration(a.calibration, a.overrides)
        dev = "cuda:0" if a.workers == "gpu" else (a.device or _device(None)) if (a.workers or a.scheduler) \
            else _device(a.device)
        calibrate(cal, dev, workers=a.workers, scheduler=a.scheduler, threads=a.threads)
        return 0
    if a.cmd == "step-limit":
        from .stability import state_limits
        cfg = load_scene(a.scene, a.overrides)
        lim = state_limits(cfg, a.state, contacts=not a.no_contacts)
        print(f"{lim['file']}: {lim['particles']} particles, {lim['bonds']} bonds")
        dt = lim["dt"]
        rows = [("Gershgorin bound of the bonds (the solver's check)", "gershgorin"),
                ("2 / omega_max of the bonds", "network_bonds"),
                ("2 / omega_max of the bonds and touching pairs", "network_contacts")]
        for label, k in rows:
            if k in lim:
                extra = f" ({lim['max_bonds']} bonds on the most bonded particle)" if k == "gershgorin" else ""
                print(f"  {label}: {lim[k]:.4g} s; time.dt = {dt:.4g} s is {dt / lim[k]:.2f} x{extra}")
        return 0
    if a.cmd == "geometry":
        from .scenebuild import write_geometry
        cfg = load_scene(a.scene, check_files=False)  # it writes them
        folder = write_geometry(cfg, a.out)
        print(f"wrote STL files to {folder}")
        return 0
    if a.cmd == "prepare":
        from .factory import prepare
        cfg = load_scene(a.scene, a.overrides)
        prepare(cfg, _device(a.device), out=a.out, progress=not a.no_progress, threads=a.threads)
        return 0
    if a.cmd == "run":
        from .runner import Run
        cfg = load_scene(a.scene, a.overrides)
        Run(cfg, _device(a.device), out=a.out, progress=not a.no_progress, threads=a.threads).execute(
            resume=a.resume, force=a.force)
        return 0
    if a.cmd == "sweep":
        from .sweep import run_sweep
        cfg = load_scene(a.scene, a.overrides)
        from .sweep import load_design
        runs = load_design(a.design, cfg) if a.design else None
        if (a.workers or a.scheduler) and not a.dry_run:
            from .cluster import run_sweep_distributed
            dev = "cuda:0" if a.workers == "gpu" else (a.device or _device(None))  # a name: workers resolve it
            rep = run_sweep_distributed(cfg, dev, workers=a.workers, scheduler=a.scheduler, factors=a.factors,
                                        distances=a.distances, resume=True, runs=runs, threads=a.threads,
                                        progress=False if a.no_progress else None)
            if a.report:
                _sweep_report(rep.written + rep.skipped, a.report)
            return min(len(rep.failed), 100)
        dev = a.device if (a.dry_run and a.device) else _device(a.device)  # a dry run may estimate for another machine
        outs = run_sweep(cfg, dev, factors=a.factors, distances=a.distances,
                         resume=a.resume, dry_run=a.dry_run, progress=not a.no_progress, runs=runs,
                         threads=a.threads)
        if a.report and not a.dry_run:
            _sweep_report(outs, a.report)
        return 0
    if a.cmd == "analyze":
        from .analysis.report import analyze_runs
        files = []
        for r in a.runs:
            p = Path(r)
            files += sorted(p.glob("*.nc")) if p.is_dir() else [p]
        files = [f for f in files if not f.name.endswith(".ckpt.nc")]
        analyze_runs(files, a.out, cutoff=a.cutoff, terms=a.terms, cycles=a.cycles, partial=a.partial)
        return 0
    if a.cmd == "vtk":
        from .vtk import export_snapshots
        paths = export_snapshots(a.run, a.out)
        for p in paths:
            print(p)
        if not paths:
            print(f"dem-warp vtk: {a.run} holds no snapshot taken yet (the run stopped before "
                  "output.snapshot_cycle): nothing written", file=sys.stderr)
        return 0
    return 1


if __name__ == "__main__":
    sys.exit(main())
