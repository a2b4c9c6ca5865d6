"""Sweeps on dask.distributed: the design's runs as tasks on worker processes, locally or on a cluster.

    from dem_warp.cluster import run_sweep_distributed
    report = run_sweep_distributed(cfg, "cpu", workers=2)          # a local cluster of 2 worker processes
    report = run_sweep_distributed(cfg, "cuda", workers="gpu")     # one worker per visible GPU
    report = run_sweep_distributed(cfg, "cuda:0", scheduler="tcp://host:8786")

The task graph: one ``prepare`` task per 0-moment state (one per soil depth,
keyed by the state's file), and one ``run`` task per condition that depends
on its depth's ``prepare`` -- so two workers never prepare the same state.
Runs resume from their checkpoint when started again: a worker that dies
mid-run has its task rescheduled by the scheduler, and the next worker
continues from the run's last checkpoint.  A run that raises is reported
(its name, the factor values and the exception) and the others complete.
Complete output files are skipped, so rerunning the same sweep runs only
what is missing.
"""
from __future__ import annotations

import hashlib
import logging
import os
import sys
import time
from dataclasses import dataclass, field

from .errors import ConfigError
from .progress import format_duration


@dataclass
class SweepReport:
    """What a distributed sweep did."""
    written: list = field(default_factory=list)
    """Output files of the runs completed by this sweep."""
    skipped: list = field(default_factory=list)
    """Output files that were complete before it started."""
    failed: dict = field(default_factory=dict)
    """Run name -> one line: the factor values and the exception."""
    resumed: list = field(default_factory=list)
    """Runs that continued from their checkpoint (stopped before, or on a worker that died)."""
    dashboard: str = ""
    """The scheduler's dashboard address ('' without bokeh)."""


def gpu_worker_envs(devices):
    """One worker environment per visible GPU: ``devices`` is the list of CUDA device ordinals the host
    shows (``CUDA_VISIBLE_DEVICES`` honoured: its entries, in order); each worker sees only its card, as
    cuda:0.  Returns a list of dicts to set in each worker's environment."""
    visible = os.environ.get("CUDA_VISIBLE_DEVICES")
    ids = [s.strip() for s in visible.split(",") if s.strip()] if visible else [str(d) for d in devices]
    if not ids:
        raise ConfigError("--workers", "gpu", "at least one visible CUDA device (none found)")
    return [{"CUDA_VISIBLE_DEVICES": i} for i in ids]


def _local_io():
    """Inside a task: xarray writes netCDF under a lock that, on a dask.distributed worker, is a
    distributed lock held through the scheduler -- one round trip per variable (measured: 6 s of 8 for a
    tiny run).  Each run writes its own files, so the in-process lock of the synchronous scheduler is enough."""
    import dask
    return dask.config.set(scheduler="synchronous")


def _prepare_task(scene_dict, source, overrides, device, threads=None):
    """One 0-moment state: prepared unless its file exists; returns the path."""
    from .factory import prepare, prepared_path
    from .scene import from_dict
    cfg = from_dict(scene_dict, source=source).with_overrides(overrides)
    path = prepared_path(cfg)
    if not path.exists():
        with _local_io():
            prepare(cfg, device, out=path, progress=False, log=lambda m: None, threads=threads)
    return str(path)


def _run_task(scene_dict, source, overrides, device, resume, prepared, threads=None):
    """One run after its 0-moment state (``prepared``: the prepare task's result, a dependency); returns
    (output path, whether it continued from a checkpoint: a rescheduled task after a worker died)."""
    from .output import default_output
    from .scene import from_dict
    from .sweep import _run_task as run_one
    out = default_output(from_dict(scene_dict, source=source).with_overrides(overrides))
    resumed = resume and out.with_suffix(".ckpt.nc").exists()
    with _local_io():
        return run_one(scene_dict, source, overrides, device, resume, threads), resumed


def _local_cluster(workers, device):
    """A LocalCluster of worker processes (one thread each: a run holds a Warp context and its own
    threads), or, for workers = "gpu", a SpecCluster with one worker per visible GPU."""
    from distributed import LocalCluster
    if workers == "gpu":
        import warp as wp
        envs = gpu_worker_envs([d.ordinal for d in wp.get_cuda_devices()])
        from distributed import Nanny, Scheduler, SpecCluster
        spec = {f"gpu-{k}": {"cls": Nanny, "options": {"nthreads": 1, "env": env}} for k, env in enumerate(envs)}
        return SpecCluster(workers=spec, scheduler={"cls": Scheduler, "options": {"dashboard_address": ":0"}},
                           silence_logs=logging.WARNING)
    n = int(workers)
    if n < 1:
        raise ConfigError("--workers", workers, "a positive number of worker processes, or gpu")
    import os
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:
        cores = os.cpu_count() or 1
    # threads = "auto" in each worker: the machine's cores divided between the workers, not each taking all
    return LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=":0",
                        silence_logs=logging.WARNING, env={"DEM_WARP_CORES": str(max(1, cores // n))})


def _bar(total, enabled):
    """A tqdm bar over the sweep's runs (None when not enabled)."""
    if not enabled:
        return None
    from tqdm.auto import tqdm
    return tqdm(total=total, desc="sweep", unit="run", dynamic_ncols=True, file=sys.stderr)


def _running(client) -> int:
    """Tasks the workers are executing now (prepares and runs): the scheduler's processing tasks of each
    worker, at most its thread count (the rest wait in the worker's queue)."""
    try:
        threads = client.nthreads()
        return sum(min(len(v), int(threads.get(w, 1))) for w, v in client.processing().items())
    except Exception:  # noqa: BLE001 -- a display only
        return 0


class Cluster:
    """A dask.distributed client that runs many sweeps (a calibration's trials) on the same workers:
    a local cluster of ``workers`` processes (or ``"gpu"``: one per card), or the running scheduler at
    ``scheduler``.  Use as a context manager; ``sweep`` runs one list of runs and returns its SweepReport."""

    def __init__(self, device, *, workers=None, scheduler=None, log=None):
        try:
            from distributed import Client
        except ImportError:
            raise ConfigError("--workers", workers or scheduler,
                              "dask.distributed: pip install 'dem_warp[cluster]'") from None
        self._log_to_stderr = log is None
        self.log = log or (lambda m: print(m, file=sys.stderr, flush=True))
        self.device = "cuda:0" if workers == "gpu" else device  # each worker sees its own card as cuda:0
        self.cluster = None
        if scheduler is not None:
            self.client = Client(scheduler)
        else:
            self.cluster = _local_cluster(workers if workers is not None else 2, self.device)
            self.client = Client(self.cluster)
        self.dashboard = self.client.dashboard_link or ""

    @property
    def workers(self) -> int:
        """Workers connected to the scheduler now."""
        return len(self.client.scheduler_info()["workers"])

    def close(self):
        """Close the client and, if this Cluster started it, the local cluster."""
        self.client.close()
        if self.cluster is not None:
            self.cluster.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def sweep(self, cfg, runs, *, resume=True, threads=None, quiet=False, progress=None) -> SweepReport:
        """The runs (override lists on ``cfg``) as tasks: one prepare per 0-moment state, one run each after
        it; complete outputs skipped.  ``quiet``: no per-run log lines (a calibration logs its trials);
        ``progress``: a live bar of runs done, running and failed (default: when stderr is a terminal; the
        per-run log lines are printed either way)."""
        from distributed import wait

        from .factory import prepared_path
        from .output import default_output, is_complete, run_name
        log = (lambda m: None) if quiet else self.log
        client, device = self.client, self.device
        raw = cfg.to_dict()
        raw.pop("source", None)
        report = SweepReport(dashboard=self.dashboard)
        todo = []
        for ov in runs:
            c = cfg.with_overrides(ov)
            out = default_output(c)
            if out.exists() and is_complete(out):
                report.skipped.append(str(out))
            else:
                todo.append((ov, c, out))
        log(f"sweep: {len(todo)} runs to do ({len(report.skipped)} complete) on {self.workers} "
            f"workers; dashboard {report.dashboard or '(none)'}")
        preps, futures = {}, {}
        for ov, c, out in todo:
            p = str(prepared_path(c))
            if p not in preps:  # one task per 0-moment state, whatever the number of its runs
                preps[p] = client.submit(_prepare_task, raw, cfg.source, ov, device, threads,
                                         key=f"prepare-{os.path.basename(p)}", pure=False)
            # the key names the output file, not only the run: two sweeps writing the same run name to different
            # folders (a calibration's trials) must not share a task -- dask returns a live key's old result
            key = f"run-{run_name(c)}-{hashlib.sha256(str(out.resolve()).encode()).hexdigest()[:10]}"
            f = client.submit(_run_task, raw, cfg.source, ov, device, resume, preps[p], threads, key=key, pure=False)
            futures[f] = (run_name(c), c, out)
        t0 = time.perf_counter()
        done = 0
        bar = _bar(len(futures), enabled=(progress if progress is not None else sys.stderr.isatty()) and not quiet)
        if bar is not None and self._log_to_stderr:
            log = bar.write  # the per-run lines above the bar, not through it
        pending = set(futures)
        while pending:
            try:  # wake every 2 s to refresh the running count on the bar
                finished, pending = wait(list(pending), timeout=2.0, return_when="FIRST_COMPLETED")
                pending = set(pending)
            except TimeoutError:
                finished = []
            for f in finished:
                name, c, out = futures[f]
                try:
                    path, resumed = f.result()
                    report.written.append(path)
                    if resumed:
                        report.resumed.append(name)
                        log(f"sweep: {name} resumed from its checkpoint")
                    done += 1
                    elapsed = time.perf_counter() - t0
                    eta = elapsed / done * (len(futures) - done - len(report.failed))
                    log(f"sweep: {done}/{len(futures)} done, {_running(client)} running, {len(report.failed)} failed -- "
                        f"wrote {out} ({format_duration(elapsed)} elapsed, ~{format_duration(eta)} left)")
                except Exception as e:  # noqa: BLE001 -- every run's failure is reported, the others go on
                    line = (f"A = {c.board.amplitude * 1000:g} mm, f = {c.board.frequency:g} Hz, H_s = "
                            f"{c.soil.depth * 1000:g} mm: {type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}")
                    report.failed[name] = line
                    log(f"sweep: FAILED {name} ({line})")
                if bar is not None:
                    bar.update(1)
            if bar is not None:
                bar.set_postfix(ordered_dict={"running": _running(client), "failed": len(report.failed)})
        if bar is not None:
            bar.close()
            log = self.log if not quiet else log
        if report.failed:
            log(f"sweep: {len(report.failed)} of {len(futures)} runs failed: {sorted(report.failed)}")
        return report


def run_sweep_distributed(cfg, device, *, workers=None, scheduler=None, factors=("amplitude", "frequency", "depth"),
                          distances=False, resume=True, log=None, runs=None, threads=None, progress=None) -> SweepReport:
    """Run the design on dask.distributed; returns a SweepReport (``failed`` empty when all ran).
    ``progress``: the live bar (default: on a terminal)."""
    from .sweep import design_runs
    runs = design_runs(cfg, factors, distances) if runs is None else runs
    with Cluster(device, workers=workers, scheduler=scheduler, log=log) as cl:
        return cl.sweep(cfg, runs, resume=resume, threads=threads, progress=progress)
