"""Calibration: search soil parameters until the simulated peak pressures match a bench table.

    dem-warp calibrate CALIBRATION.toml [--workers N | --scheduler ADDR]

The calibration file (TOML, paths relative to it)::

    scene = "quickstart.toml"            # the scene the trials run
    targets = "targets.csv"              # the bench table (below)
    budget = 24                          # trials at most
    method = "direct"                    # or "nelder-mead" (local, from the box centre or x0)
    out = "calibration"                  # log, best parameters, comparison table and figure
    overrides = ["time.duration=0.6"]    # applied to every trial (optional)
    cycles = 5                           # stable cycles of the peak pressure
    sensor = "probes"                    # or "physical": the scene's sensor at each target distance, a run each
    [parameters."soil.bonds.normal_stiffness"]
    low = "2e8 N/m3"                     # bounds, in the key's unit or SI numbers
    high = "4e9 N/m3"
    scale = "log"                        # or "linear"
    x0 = "7.85e8 N/m3"                   # start of nelder-mead (optional)

Parameters are scene keys as ``--set`` takes them (``interactions.soil/soil.static_friction``
for a pair's friction).  The targets CSV has one row per measured value: columns
``frequency_Hz``, ``amplitude_m`` (or ``amplitude_mm``), ``soil_depth_m`` (or ``_mm``),
``distance_m`` (or ``_mm``), ``measured_Pa`` (or ``measured_kPa``), optional
``uncertainty_Pa``/``_kPa`` and ``quantity`` (only ``peak_pressure``); a missing factor column takes
the scene's value.

A trial runs each condition (amplitude, frequency, depth) the targets need once, with probes at the
target distances (distance 0: the board face), all of a trial's runs in parallel on the cluster; the
0-moment state is re-prepared only when a parameter it depends on changes (its file name is the hash of
what it depends on).  The objective is the weighted root-mean-square relative error

    J = sqrt( sum_i w_i r_i^2 / sum_i w_i ),  r_i = (p_sim,i - p_meas,i) / p_meas,i,
    w_i = (p_meas,i / u_i)^2 with an uncertainty u_i, else 1.

The optimiser is scipy.optimize (a dependency already): DIRECT (``scipy.optimize.direct``, global,
bounded, derivative-free) or Nelder-Mead with bounds, on the parameters mapped to the unit box (log
scale: of the logarithm).  Both are deterministic, so a stopped calibration, started again, asks for the
same trial points and finds them in its log (``trials.csv``, written after every trial): finished
trials are never repeated.
"""
from __future__ import annotations

import csv
import math
import sys
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import ConfigError
from .progress import format_duration

METHODS = ("direct", "nelder-mead")
FAILED = 10.0
"""Objective of a trial whose runs failed (a relative error of 1000 %): the search moves away from it."""


@dataclass
class Parameter:
    """One searched scene key: bounds in SI, linear or log scale."""
    key: str
    low: float
    high: float
    scale: str = "linear"
    x0: float | None = None

    def to_unit(self, v: float) -> float:
        """``v`` [SI] mapped to [0, 1] over (low, high), linearly or on a log scale."""
        if self.scale == "log":
            return (math.log(v) - math.log(self.low)) / (math.log(self.high) - math.log(self.low))
        return (v - self.low) / (self.high - self.low)

    def from_unit(self, u: float) -> float:
        """The value [SI] at ``u`` in [0, 1] (clipped) over (low, high), linearly or on a log scale."""
        u = min(max(float(u), 0.0), 1.0)
        if self.scale == "log":
            return float(math.exp(math.log(self.low) + u * (math.log(self.high) - math.log(self.low))))
        return float(self.low + u * (self.high - self.low))


@dataclass
class Target:
    """One measured peak pressure: the condition, the distance [m], the value and uncertainty [Pa]."""
    amplitude: float
    frequency: float
    depth: float
    distance: float
    measured: float
    uncertainty: float = float("nan")

    @property
    def label(self) -> str:
        """The target's name: amplitude, frequency, depth and distance (e.g. A5mm_f11Hz_H300mm_L100mm)."""
        return (f"A{self.amplitude * 1000:g}mm_f{self.frequency:g}Hz_H{round(self.depth * 1000):d}mm"
                f"_L{round(self.distance * 1000):d}mm")

    @property
    def condition(self) -> tuple:
        """(amplitude [m], frequency [Hz], depth [m]): the run this target is read from."""
        return (self.amplitude, self.frequency, self.depth)

    @property
    def weight(self) -> float:
        """Weight of the target's squared relative error: (measured / uncertainty)^2, or 1 without an uncertainty."""
        u = self.uncertainty
        return (self.measured / u) ** 2 if u == u and u > 0 else 1.0


@dataclass
class Calibration:
    """A calibration read from its file (``load_calibration``)."""
    scene: object
    """The base SceneConfig (with the file's overrides)."""
    parameters: list
    targets: list
    budget: int
    method: str = "direct"
    out: Path = Path("calibration")
    cycles: int = 5
    source: str = ""
    overrides: list = field(default_factory=list)
    sensor: str = "probes"
    """"probes" (virtual probes at the target distances, one run per condition) or "physical" (the scene's
    sensor buried at each target distance, one run each)."""

    # ---------------------------------------------------------------- the runs of a trial
    def conditions(self) -> list:
        """(amplitude, frequency, depth) -> sorted distances [m], in the targets' order."""
        conds = {}
        for t in self.targets:
            conds.setdefault(t.condition, set()).add(t.distance)
        return [(c, sorted(d)) for c, d in conds.items()]

    def trial_scene(self, values):
        """The scene of a trial: the parameter values [SI] set, its runs in their own folder, no snapshots."""
        ov = [f"{p.key}={v!r}" for p, v in zip(self.parameters, values)]
        folder = self.out / "trials" / trial_id(values)
        return self.scene.with_overrides(ov + [f"output.dir='{folder.resolve()}'", "output.snapshot_cycle=-1"])

    def plan(self) -> list:
        """The runs of a trial: (overrides, condition, sensor distance or None) each.  Probes: one run per
        condition with probes at its target distances (0: the board face).  Physical sensor: one run per
        condition and target distance > 0 with the sensor there (the board face recorded too)."""
        out = []
        for (a, f, h), dists in self.conditions():
            cond = [f"board.amplitude={a!r}", f"board.frequency={f!r}", f"soil.depth={h!r}"]
            if self.sensor == "probes":
                out.append((cond + ["sensor.enabled=false", f"probes.distances={[float(d) for d in dists]!r}"],
                            (a, f, h), None))
            else:
                for d in [d for d in dists if d > 0] or [None]:
                    ov = cond + ["probes.distances=[0.0]"]
                    ov += ["sensor.enabled=true", f"sensor.distance={float(d)!r}"] if d is not None else ["sensor.enabled=false"]
                    out.append((ov, (a, f, h), d))
        return out

    def trial_runs(self) -> list:
        """Override lists of a trial's runs (plan)."""
        return [ov for ov, _, _ in self.plan()]

    def simulated(self, cfg) -> list:
        """Simulated peak pressure [Pa] of each target from the trial's run files (NaN where missing)."""
        import xarray as xr

        from .analysis.core import peak_pressure
        from .output import default_output
        sim = {}
        for ov, (a, f, h), sensor_at in self.plan():
            with xr.open_dataset(default_output(cfg.with_overrides(ov))) as ds:
                pk = peak_pressure(ds.pressure, f, cycles=self.cycles).values
                dist, kind = ds.distance.values, ds.kind.values
            for t in self.targets:
                if t.condition != (a, f, h) or t.label in sim:
                    continue
                if t.distance == 0:
                    want = "board"
                elif self.sensor == "probes":
                    want = "probe"
                elif sensor_at is not None and abs(sensor_at - t.distance) < 1e-12:
                    want = "sensor"
                else:
                    continue
                sel = [i for i in range(len(dist)) if kind[i] == want and abs(dist[i] - t.distance) < 1e-9]
                if sel:
                    sim[t.label] = float(pk[sel[0]])
        return [sim.get(t.label, float("nan")) for t in self.targets]

    def objective(self, sim) -> float:
        """J = sqrt(sum w r^2 / sum w), r = (sim - measured) / measured."""
        r = np.array([(s - t.measured) / t.measured for s, t in zip(sim, self.targets)])
        w = np.array([t.weight for t in self.targets])
        if not np.all(np.isfinite(r)):
            return FAILED
        return float(np.sqrt(np.sum(w * r ** 2) / np.sum(w)))


def toml_key(key: str) -> str:
    """A --set key as a TOML dotted key (parts that are not bare keys quoted: interactions."soil/soil".x)."""
    import re
    return ".".join(k if re.fullmatch(r"[A-Za-z0-9_-]+", k) else f'"{k}"' for k in key.split("."))


def trial_id(values) -> str:
    """A trial's folder name: a short hash of its parameter values (exact floats)."""
    import hashlib
    return "trial-" + hashlib.sha256(repr([float(v) for v in values]).encode()).hexdigest()[:10]


# --------------------------------------------------------------------------- the calibration file


def _key_value(cfg, key):
    """The SI value of a scene key, as --set addresses it."""
    d = cfg.to_dict()
    parts = key.split(".")
    if parts[0] == "interactions" and len(parts) == 3 and "/" in parts[1]:
        a, b = (s.strip() for s in parts[1].split("/", 1))
        for x, y, vals in d["interactions"]:
            if (x, y) in ((a, b), (b, a)):
                return vals[parts[2]]
        raise ConfigError(key, None, "an interaction pair of the scene")
    for p in parts:
        if not isinstance(d, dict) or p not in d:
            raise ConfigError(key, None, "a scene key as --set takes it (e.g. soil.bonds.normal_stiffness)")
        d = d[p]
    return d


def _si(cfg, key, value, what):
    """``value`` (number or string with a unit) in the SI unit of scene key ``key``: read back through the
    scene's own parsing, so units and ranges are the scene's."""
    text = repr(value) if isinstance(value, (int, float)) else f"'{value}'"
    try:
        v = _key_value(cfg.with_overrides([f"{key}={text}"]), key)
    except ConfigError as e:
        raise ConfigError(f"parameters.{key}.{what}", value, e.allowed) from None
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ConfigError(f"parameters.{key}", value, "a numeric scene key")
    return float(v)


_COLS = {"frequency": {"frequency_Hz": 1.0},
         "amplitude": {"amplitude_m": 1.0, "amplitude_mm": 1e-3},
         "depth": {"soil_depth_m": 1.0, "soil_depth_mm": 1e-3},
         "distance": {"distance_m": 1.0, "distance_mm": 1e-3},
         "measured": {"measured_Pa": 1.0, "measured_kPa": 1e3},
         "uncertainty": {"uncertainty_Pa": 1.0, "uncertainty_kPa": 1e3}}


def load_targets(path, cfg) -> list:
    """The targets CSV -> list of Target (SI); a missing factor column takes the scene's value."""
    path = Path(path)
    try:
        with open(path, newline="") as fh:
            rows = list(csv.DictReader(fh))
    except OSError as e:
        raise ConfigError("targets", str(path), f"a readable CSV file ({e.strerror})") from None
    if not rows:
        raise ConfigError("targets", str(path), "a CSV with a header and at least one row")
    header = set(rows[0])
    known = {c for cols in _COLS.values() for c in cols} | {"quantity"}
    extra = sorted(header - known)
    if extra:
        raise ConfigError(f"{path.name}: column", extra[0], f"unknown column; known: {sorted(known)}")
    base = {"frequency": cfg.board.frequency, "amplitude": cfg.board.amplitude, "depth": cfg.soil.depth}
    out = []
    for i, row in enumerate(rows, start=2):
        vals = {}
        for name, cols in _COLS.items():
            col = [c for c in cols if c in header]
            if not col:
                if name in ("distance", "measured"):
                    raise ConfigError(f"{path.name}: columns", sorted(header), f"a {' or '.join(cols)} column")
                vals[name] = base.get(name, float("nan"))
                continue
            try:
                vals[name] = float(row[col[0]]) * cols[col[0]] if row[col[0]].strip() else base.get(name, float("nan"))
            except ValueError:
                raise ConfigError(f"{path.name}: line {i}, {col[0]}", row[col[0]], "a number") from None
        q = (row.get("quantity") or "peak_pressure").strip()
        if q != "peak_pressure":
            raise ConfigError(f"{path.name}: line {i}, quantity", q, "peak_pressure (the only quantity calibrated today)")
        if not vals["measured"] > 0:
            raise ConfigError(f"{path.name}: line {i}, measured", vals["measured"], "a positive peak pressure")
        if not vals["distance"] >= 0:
            raise ConfigError(f"{path.name}: line {i}, distance", vals["distance"], "a distance >= 0 from the board face")
        out.append(Target(vals["amplitude"], vals["frequency"], vals["depth"], vals["distance"], vals["measured"],
                          vals["uncertainty"]))
    return out


def load_calibration(path, overrides=()) -> Calibration:
    """Read and check a calibration file (one-line ConfigError naming the key otherwise)."""
    from .scene import load_scene
    path = Path(path)
    try:
        raw = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as e:
        raise ConfigError("calibration", str(path), f"a readable TOML file ({type(e).__name__}: {e})") from None
    known = {"scene", "targets", "budget", "method", "out", "overrides", "cycles", "parameters", "objective", "sensor"}
    for k in raw:
        if k not in known:
            raise ConfigError(f"{path.name}: {k}", raw[k], f"unknown key; known: {sorted(known)}")
    for k in ("scene", "targets", "parameters"):
        if k not in raw:
            raise ConfigError(f"{path.name}: {k}", None, "required")
    base = path.parent
    ov = list(raw.get("overrides", [])) + list(overrides)
    cfg = load_scene(base / raw["scene"], ov)
    if raw.get("objective", "relative") != "relative":
        raise ConfigError(f"{path.name}: objective", raw["objective"], '"relative" (weighted rms relative error)')
    method = raw.get("method", "direct")
    if method not in METHODS:
        raise ConfigError(f"{path.name}: method", method, f"one of {list(METHODS)}")
    budget = raw.get("budget", 20)
    if not isinstance(budget, int) or isinstance(budget, bool) or budget < 1:
        raise ConfigError(f"{path.name}: budget", budget, "a positive number of trials")
    sensor = raw.get("sensor", "probes")
    if sensor not in ("probes", "physical"):
        raise ConfigError(f"{path.name}: sensor", sensor, '"probes" (virtual probes) or "physical" (the scene\'s sensor)')
    cycles = raw.get("cycles", 5)
    if not isinstance(cycles, int) or cycles < 1:
        raise ConfigError(f"{path.name}: cycles", cycles, "a positive number of cycles")
    params = []
    if not isinstance(raw["parameters"], dict) or not raw["parameters"]:
        raise ConfigError(f"{path.name}: parameters", raw["parameters"], "one table per searched scene key")
    for key, spec in raw["parameters"].items():
        if not isinstance(spec, dict) or "low" not in spec or "high" not in spec:
            raise ConfigError(f"{path.name}: parameters.{key}", spec, "a table with low and high (and scale)")
        bad = set(spec) - {"low", "high", "scale", "x0"}
        if bad:
            raise ConfigError(f"{path.name}: parameters.{key}.{sorted(bad)[0]}", spec[sorted(bad)[0]],
                              "unknown key; known: high, low, scale, x0")
        scale = spec.get("scale", "linear")
        if scale not in ("linear", "log"):
            raise ConfigError(f"{path.name}: parameters.{key}.scale", scale, '"linear" or "log"')
        lo, hi = _si(cfg, key, spec["low"], "low"), _si(cfg, key, spec["high"], "high")
        if not lo < hi or (scale == "log" and lo <= 0):
            raise ConfigError(f"{path.name}: parameters.{key}", [spec["low"], spec["high"]],
                              "low < high" + (", both > 0 on a log scale" if scale == "log" else ""))
        x0 = _si(cfg, key, spec["x0"], "x0") if "x0" in spec else None
        if x0 is not None and not lo <= x0 <= hi:
            raise ConfigError(f"{path.name}: parameters.{key}.x0", spec["x0"], "a start inside [low, high]")
        params.append(Parameter(key, lo, hi, scale, x0))
    targets = load_targets(base / raw["targets"], cfg)
    out = base / raw.get("out", "calibration")
    cal = Calibration(cfg, params, targets, budget, method, out, cycles, str(path), ov, sensor)
    check_corners(cal, path.name)
    return cal


def check_corners(cal: Calibration, name="calibration"):
    """Every corner of the parameter box (each parameter at its low or high bound) must give a valid scene
    whose time step is stable for its bonds: found now, not after trials have run."""
    import itertools

    from .factory import check_bond_step
    d = len(cal.parameters)
    corners = itertools.product((0.0, 1.0), repeat=d) if d <= 8 else [[u] * d for u in (0.0, 1.0)]
    for u in corners:
        values = [p.from_unit(x) for p, x in zip(cal.parameters, u)]
        at = ", ".join(f"{p.key} = {v:.6g}" for p, v in zip(cal.parameters, values))
        try:
            for ov in cal.trial_runs():
                check_bond_step(cal.scene.with_overrides([f"{p.key}={v!r}" for p, v in zip(cal.parameters, values)] + ov))
        except ConfigError as e:
            raise ConfigError(f"{name}: parameters", at, f"a corner of the search box must be a valid scene, but there "
                              f"{e.key} = {e.value!r}: {e.allowed}; narrow the bounds or lower time.dt") from None


# --------------------------------------------------------------------------- the log


class TrialLog:
    """``trials.csv``: one row per finished trial (its parameter values as exact floats, the objective, each
    target's simulated value and relative error, wall time, status); read back on start so no trial is run twice."""

    def __init__(self, path, cal: Calibration):
        self.path = Path(path)
        self.cal = cal
        self.columns = (["trial", "objective"] + [f"param:{p.key}" for p in cal.parameters]
                        + [f"sim:{t.label}" for t in cal.targets] + [f"err:{t.label}" for t in cal.targets]
                        + ["wall_s", "status"])
        self.rows = []
        if self.path.exists():
            with open(self.path, newline="") as fh:
                r = csv.DictReader(fh)
                if r.fieldnames != self.columns:
                    raise ConfigError("calibration log", str(self.path),
                                      "a log of the same parameters and targets (this one differs: move it away to "
                                      "start afresh)")
                self.rows = list(r)

    def key(self, values) -> tuple:
        """The parameter values as the log writes them (repr of floats): rows are matched on these."""
        return tuple(repr(float(v)) for v in values)

    def find(self, values):
        """The logged row of a trial with these parameter values, or None."""
        k = self.key(values)
        for row in self.rows:
            if tuple(row[f"param:{p.key}"] for p in self.cal.parameters) == k:
                return row
        return None

    def add(self, values, objective, sim, wall, status):
        """Append a trial (parameters, objective, simulated peaks and their relative errors, wall time, status) to
        the log and its CSV file."""
        row = {"trial": str(len(self.rows) + 1), "objective": repr(float(objective)), "wall_s": f"{wall:.2f}",
               "status": status}
        row.update({f"param:{p.key}": repr(float(v)) for p, v in zip(self.cal.parameters, values)})
        row.update({f"sim:{t.label}": repr(float(s)) for t, s in zip(self.cal.targets, sim)})
        row.update({f"err:{t.label}": f"{(s - t.measured) / t.measured:.6g}" for t, s in zip(self.cal.targets, sim)})
        self.rows.append(row)
        new = not self.path.exists()
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with open(self.path, "a", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=self.columns)
            if new:
                w.writeheader()
            w.writerow(row)
        return row

    def best(self):
        """The row of the lowest objective among the trials that ran ('ok'), or None."""
        ok = [r for r in self.rows if r["status"] == "ok"]
        return min(ok, key=lambda r: float(r["objective"])) if ok else None


# --------------------------------------------------------------------------- the search


class _Budget(Exception):
    """The budget of trials is spent."""


@dataclass
class CalibrationResult:
    """What ``calibrate`` returns: the best parameters, their objective, trial counts and the output folder."""
    best: dict
    """Parameter key -> best value [SI]."""
    objective: float
    """J of the best trial."""
    trials: int
    """Trials in the log (run now or before)."""
    ran: int
    """Trials run by this call (the others came from the log)."""
    out: Path
    table: object = None
    """pandas.DataFrame: target, measured, simulated, relative error of the best trial."""


def calibrate(cal: Calibration, device, *, workers=None, scheduler=None, threads=None, log=None) -> CalibrationResult:
    """Run the search; every trial is logged as it ends.  ``workers``/``scheduler``: run each trial's
    conditions on dask.distributed (cluster.Cluster), else one after another in this process."""
    from .sweep import run_sweep
    log = log or (lambda m: print(m, file=sys.stderr, flush=True))
    cal.out.mkdir(parents=True, exist_ok=True)
    tlog = TrialLog(cal.out / "trials.csv", cal)
    cluster = None
    if workers is not None or scheduler is not None:
        from .cluster import Cluster
        cluster = Cluster(device, workers=workers, scheduler=scheduler, log=log)
        log(f"calibrate: {cluster.workers} workers; dashboard {cluster.dashboard or '(none)'}")
    counter = {"asked": 0, "ran": 0}
    t_start = time.perf_counter()
    runs = cal.trial_runs()
    log(f"calibrate: {len(cal.parameters)} parameters, {len(cal.targets)} targets in {len(runs)} conditions, "
        f"budget {cal.budget} trials ({cal.method}); log {tlog.path} ({len(tlog.rows)} trials in it)")

    def evaluate(u):
        if counter["asked"] >= cal.budget:
            raise _Budget
        counter["asked"] += 1
        values = [p.from_unit(x) for p, x in zip(cal.parameters, np.atleast_1d(u))]
        row = tlog.find(values)
        if row is not None:
            return float(row["objective"])
        t0 = time.perf_counter()
        cfg = cal.trial_scene(values)
        status = "ok"
        try:
            if cluster is not None:
                rep = cluster.sweep(cfg, runs, threads=threads, quiet=True)
                if rep.failed:
                    raise RuntimeError("; ".join(f"{k}: {v}" for k, v in rep.failed.items()))
            else:
                run_sweep(cfg, device, runs=runs, progress=False, log=lambda m: None, threads=threads)
            sim = cal.simulated(cfg)
            J = cal.objective(sim)
        except (ConfigError, KeyboardInterrupt):
            raise
        except Exception as e:  # noqa: BLE001 -- a failed trial is logged and penalised, the search goes on
            sim, J = [float("nan")] * len(cal.targets), FAILED
            status = f"failed: {type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}"
        wall = time.perf_counter() - t0
        tlog.add(values, J, sim, wall, status)
        counter["ran"] += 1
        best = tlog.best()
        shown = ", ".join(f"{p.key.split('.')[-1]}={v:.4g}" for p, v in zip(cal.parameters, values))
        bshown = (f"best {float(best['objective']):.4f} (trial {best['trial']})" if best else "no successful trial yet")
        elapsed = time.perf_counter() - t_start
        left = elapsed / counter["ran"] * (cal.budget - counter["asked"])
        log(f"calibrate: trial {len(tlog.rows)} ({counter['asked']}/{cal.budget}) {shown}: J = {J:.4f}"
            f"{'' if status == 'ok' else ' ' + status}; {bshown}; {format_duration(wall)} "
            f"(~{format_duration(left)} left at most)")
        return J

    try:
        search(evaluate, len(cal.parameters), cal.method,
               x0=[p.to_unit(p.x0) if p.x0 is not None else 0.5 for p in cal.parameters])
    except _Budget:
        pass
    finally:
        if cluster is not None:
            cluster.close()
    return finish(cal, tlog, ran=counter["ran"], log=log)


def search(fun, d, method="direct", x0=None, max_evaluations=100000):
    """Minimise ``fun`` over the unit box [0, 1]^d with scipy.optimize: DIRECT (locally biased, global,
    deterministic) or Nelder-Mead with bounds from ``x0`` (default: the centre).  ``fun`` ends the search by
    raising (calibrate: when its budget of trials is spent); returns scipy's result otherwise."""
    from scipy import optimize
    if method == "direct":
        return optimize.direct(fun, [(0.0, 1.0)] * d, maxfun=max_evaluations, maxiter=max_evaluations,
                               locally_biased=True, vol_tol=1e-16, len_tol=1e-8)
    if method == "nelder-mead":
        x0 = [0.5] * d if x0 is None else x0
        return optimize.minimize(fun, x0, method="Nelder-Mead", bounds=[(0.0, 1.0)] * d,
                                 options={"maxfev": max_evaluations, "xatol": 1e-6, "fatol": 1e-9})
    raise ConfigError("method", method, f"one of {list(METHODS)}")


def finish(cal: Calibration, tlog: TrialLog = None, *, ran=0, log=None) -> CalibrationResult:
    """The result files from the log: best.toml (a --set-file override file), comparison.csv and parity.png."""
    import pandas as pd
    log = log or (lambda m: print(m, file=sys.stderr, flush=True))
    tlog = tlog or TrialLog(cal.out / "trials.csv", cal)
    best = tlog.best()
    if best is None:
        raise ConfigError("calibration", str(tlog.path), "at least one successful trial (every trial failed: see "
                          "its status column)")
    values = {p.key: float(best[f"param:{p.key}"]) for p in cal.parameters}
    lines = [f"# dem-warp calibrate {Path(cal.source).name}: best of {len(tlog.rows)} trials (trial {best['trial']}), "
             f"rms relative error J = {float(best['objective']):.4f}",
             "# use: dem-warp run SCENE --set-file best.toml"]
    lines += [f"{toml_key(k)} = {v!r}" for k, v in values.items()]
    (cal.out / "best.toml").write_text("\n".join(lines) + "\n")
    rows = []
    for t in cal.targets:
        s = float(best[f"sim:{t.label}"])
        rows.append(dict(target=t.label, frequency_Hz=t.frequency, amplitude_m=t.amplitude, soil_depth_m=t.depth,
                         distance_m=t.distance, measured_Pa=t.measured, simulated_Pa=s,
                         relative_error=(s - t.measured) / t.measured))
    table = pd.DataFrame(rows)
    table.to_csv(cal.out / "comparison.csv", index=False)
    shown = ", ".join(f"{k.split('.')[-1]} = {v:.4g}" for k, v in values.items())
    plot_parity(table, cal.out / "parity.png", title=f"calibration {Path(cal.source).name}: best of {len(tlog.rows)} "
                f"trials, J = {float(best['objective']):.3f}\n{shown}")
    log(f"calibrate: best J = {float(best['objective']):.4f} at trial {best['trial']} of {len(tlog.rows)}: "
        + ", ".join(f"{k} = {v:.6g}" for k, v in values.items()) + f"; wrote {cal.out / 'best.toml'}, "
        f"{cal.out / 'comparison.csv'}, {cal.out / 'parity.png'}")
    return CalibrationResult(values, float(best["objective"]), len(tlog.rows), ran, cal.out, table)


def plot_parity(table, path, title="", band=0.10):
    """Simulated against measured peak pressure [kPa], the parity line and a +-band (10 %) band."""
    from .analysis.figures import _plt
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5, 4.6))
    m, s = table.measured_Pa.values / 1e3, table.simulated_Pa.values / 1e3
    lo, hi = 0.8 * np.nanmin(np.r_[m, s]), 1.25 * np.nanmax(np.r_[m, s])
    x = np.array([lo, hi])
    ax.fill_between(x, x * (1 - band), x * (1 + band), color="0.85", label=f"±{band * 100:g} %")
    ax.plot(x, x, "k-", lw=0.8, label="parity")
    for f in sorted(table.frequency_Hz.unique()):
        g = table[table.frequency_Hz == f]
        ax.plot(g.measured_Pa / 1e3, g.simulated_Pa / 1e3, "o", label=f"f = {f:g} Hz")
        for _, r in g.iterrows():
            ax.annotate(f"{r.distance_m * 1000:g} mm", (r.measured_Pa / 1e3, r.simulated_Pa / 1e3), fontsize=6,
                        xytext=(3, -8), textcoords="offset points")
    from matplotlib.ticker import FormatStrFormatter
    ax.set_xscale("log")
    ax.set_yscale("log")
    for axis in (ax.xaxis, ax.yaxis):  # plain numbers in kPa, not 3 x 10^0
        axis.set_major_formatter(FormatStrFormatter("%g"))
        axis.set_minor_formatter(FormatStrFormatter("%g"))
    ax.tick_params(which="minor", labelsize=6)
    ax.set_xlim(lo, hi)
    ax.set_ylim(lo, hi)
    ax.set_xlabel("measured peak pressure [kPa]")
    ax.set_ylabel("simulated peak pressure [kPa]")
    ax.set_title(title, fontsize=8)
    ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)

