"""Scenes as data: TOML files loaded into frozen dataclasses and validated.

    cfg = load_scene("scenes/study.toml", overrides=["board.frequency=13 Hz"])

Every quantity is SI inside; in the file a number is SI and a string may
carry a unit ("4 mm", "11 Hz").  A bad value raises :class:`ConfigError`
naming the key, the value and what is allowed.

Coordinates: the bin's inner floor corner is the origin; x along the bin's
length (the drive direction), y across, z up.  The board's pushing face is
its +x face; vibration distances are measured along +x from that face (at
rest) to the sensor's sensing face or a probe's centre.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import tomllib
import typing
from dataclasses import dataclass, field
from pathlib import Path

from .errors import ConfigError, check_range
from .materials import Interaction, Material
from .units import parse


def q(unit, default=dataclasses.MISSING, **kw):
    """A quantity field with its SI unit."""
    md = {"unit": unit, **kw}
    if default is dataclasses.MISSING:
        return field(metadata=md)
    if isinstance(default, (list, tuple)):
        return field(default_factory=lambda: tuple(default), metadata=md)
    return field(default=default, metadata=md)


@dataclass(frozen=True)
class BinConfig:
    """``[bin]``: the soil bin, an open box whose inner floor corner is the origin."""
    size: tuple = q("m")
    """Inner length x, width y, height z [m]."""
    material: str = "plastic"
    stl_dir: str = ""
    """Folder (relative to the scene file) with floor.stl, wall_x_min.stl, ... ; empty: built in code."""


@dataclass(frozen=True)
class BondConfig:
    """``[soil.bonds]``: the parallel bonds between soil particles ("Hertz-Mindlin with bonding", docs/physics.md)."""
    normal_stiffness: float = q("N/m3")
    shear_stiffness: float = q("N/m3")
    critical_normal_stress: float = q("Pa")
    critical_shear_stress: float = q("Pa")
    radius: float = q("m")
    """Bonded disk radius R_B [m]."""
    contact_radius_factor: float = q("", 1.05)
    """Pairs closer than factor x (R_i + R_j) at formation are bonded [-]."""
    enabled: bool = True
    formation_time: float = q("s", 0.0)
    """When the bonds form [s]: 0 (the default), between every pair within the contact radius of the settled,
    struck-off and relaxed bed; > 0, at that time of the settle, between the pairs then within the contact
    radius, while the soil is still arriving (the commercial code's bond formation at a fixed time), the bed
    then settling on with its bonds (a broken one stays broken; particles that arrive later stay unbonded).
    Gravity fill only (not with prepare.compaction_pressure); must lie inside prepare.settle_time."""
    contact_while_bonded: bool = True
    """Hertz-Mindlin acts between overlapping particles also while their bond is intact (the study's
    model, "contact forces keep acting alongside bonds"); false: only once the bond has broken."""


@dataclass(frozen=True)
class SoilConfig:
    """``[soil]``: the soil particles, the depth of the board below the surface, the bonds."""
    radius: float = q("m")
    """Particle radius [m]."""
    material: str = "soil"
    radius_spread: float = q("", 0.0)
    """Relative half-width of a uniform radius distribution [-] (0: single size)."""
    depth: float = q("m", 0.3)
    """H_s: depth of the board centre below the soil surface [m]."""
    bonds: BondConfig | None = None


@dataclass(frozen=True)
class BoardConfig:
    """``[board]``: the vibrating board, its place and its sine motion x(t) = A sin(2 pi f t) along ``direction``."""
    size: tuple = q("m", (0.005, 0.05, 0.04))
    """Thickness along x, width y, height z [m]; the y-z face pushes the soil."""
    material: str = "steel"
    center_height: float = q("m", 0.1)
    """H_b: height of the board centre above the bin floor [m]."""
    position: float = q("m", 0.25)
    """x of the board centre [m]."""
    amplitude: float = q("m", 0.01)
    frequency: float = q("Hz", 11.0)
    direction: tuple = (1.0, 0.0, 0.0)
    stl: str = ""
    """Optional STL of the board (relative to the scene, in metres, centred at the origin)."""


@dataclass(frozen=True)
class SensorConfig:
    """``[sensor]``: the physical soil-pressure sensor (a disk facing the board at L_V), how it enters the bed, how it
    moves and what its channel reads."""
    enabled: bool = True
    distance: float = q("m", 0.25)
    """L_V: board face to sensing face [m]."""
    diameter: float = q("m", 0.028)
    thickness: float = q("m", 0.01)
    material: str = "steel"
    insertion: str = "run"
    """When the sensor enters the bed: "run" (inserted into the depth's 0-moment state: particles inside it
    removed, grown during an unbonded relaxation; its face may touch nothing, and the run warns) or
    "prepare" (present while the soil settles, as the bench buries it while packing; one 0-moment state
    per depth and distance).  docs/stiffness.md, 'The sensor', compares the two."""
    motion: str = "fixed"
    """How the sensor moves during the run: "fixed" (held in the bin's frame, as the study's imported sensor
    mesh) or "free" (a rigid body of the sensor material's density that translates, without rotating, under
    the soil's force and gravity, as a buried bench sensor moves with the soil; free once it has grown:
    from half of time.sensor_relax_time with insertion "run", from the start with "prepare").  While the
    soil settles ("prepare") it is held either way.  docs/stiffness.md, 'The sensor', compares the two."""
    reading: str = "face"
    """What the sensor's pressure channel records: "face" (the default: its sensing face's normal force over the
    face's area, as a bench sensor's diaphragm) or "surface" (the magnitude of the soil's force on its whole
    surface -- sensing face, back face and rim -- over the face's area, as the total force a DEM code gives for
    an imported sensor mesh; in an oscillating bed it rectifies the drive: docs/reproduction.md)."""


@dataclass(frozen=True)
class ProbeConfig:
    """``[probes]``: virtual probes, spheres that read the mean stress of the undisturbed bed on the board's axis."""
    distances: tuple = q("m", ())
    """Distances of virtual probes from the board face [m] (0 is the board face itself)."""
    radius: float = q("m", 0.02)
    """Radius of each spherical measurement volume [m]."""


@dataclass(frozen=True)
class TimeConfig:
    """``[time]``: the step, the run's length, sampling and checkpoints."""
    dt: float = q("s", 0.0)
    """Time step [s]; 0: use rayleigh_fraction."""
    duration: float = q("s", 1.0)
    """Vibration time of a run [s]."""
    sample_rate: float = q("Hz", 1000.0)
    """Output samples per second (each the mean over its sample period) [Hz]."""
    sensor_relax_time: float = q("s", 0.05)
    """Relaxation after inserting the sensor, before the board moves [s]."""
    checkpoint_interval: float = q("s", 0.1)
    """Simulated time between checkpoints [s]."""
    rayleigh_fraction: float = q("", 0.0)
    """dt as a fraction of the particles' Rayleigh time step, when dt = 0 [-]."""
    allow_unstable_dt: bool = False
    """Run a dt above the bonds' stability bound on purpose (the study's own 4.04486e-5 s is such a step:
    docs/reproduction.md): prepare and run then warn, at every start, instead of refusing the dt; the bed's
    rotational modes grow without bound there.  Never a default."""


@dataclass(frozen=True)
class PrepareConfig:
    """``[prepare]``: how the 0-moment state is made (fill, settle, strike off, relax, bond: dem_warp.factory)."""
    settle_time: float = q("s", 2.0)
    """Maximum settling time [s]."""
    velocity_threshold: float = q("m/s", 0.005)
    """Settling ends once the rms particle speed falls below this [m/s]."""
    overfill: float = q("", 1.2)
    """Initial column height / fill height [-]."""
    fill_speed: float = q("m/s", 0.0)
    """Standard deviation of each horizontal velocity component added to the fill lattice's particles' start
    (0.01 m/s in all three) [m/s], sideways only so that none is thrown out of the bin.  1 m/s makes the
    settling bed forget its lattice; 0 (the default, the earlier preparation) lets a bed with the study's
    friction settle as the lattice's columns stacked (docs/scene.md).  scenes/study.toml sets 1 m/s."""
    relax_time: float = q("s", 0.1)
    """Relaxation after striking off the surplus [s]."""
    dt_factor: float = q("", 1.0)
    """Settling step = dt_factor x time.dt (no bonds while settling) [-], unless settle_dt is set."""
    settle_dt: float = q("s", 0.0)
    """Settling step [s]; 0: dt_factor x time.dt.  Set it, and the settled bed no longer depends on
    time.dt: a run with another dt reuses it (only the relaxation and the bonding are redone)."""
    seed: int = 1
    compaction_pressure: float = q("Pa", 0.0)
    """Press each layer with a plate to this pressure (the bench packs its soil in layers pressed by a
    plate); 0: off (the default), the bed settles under gravity alone [Pa]."""
    compaction_layer: float = q("m", 0.05)
    """Layer thickness of the compaction [m] (the bench: 50 mm)."""
    compaction_speed: float = q("m/s", 0.05)
    """Speed of the plate towards the layer while pressing [m/s]."""
    order: str = "cells"
    """How the 0-moment state numbers its particles: "cells", the default, by their cells (2 R_max) row by row,
    the longest axis slowest in layers of the default slab width (broadphase.spatial_order,
    default_slab_width), so that neighbours lie close in memory and the threaded
    CPU step's slabs are index ranges -- the settled bed is renumbered before the relaxation and the bonding;
    "morton", the cells along a Z-order curve (the default before 2026-12-24); "layers", the layers across
    the longest axis, each along a 2-D Z-order curve; "fill", the order they were filled in.  Changes only the numbering
    and, through the order of float sums, the last bits of the relaxation (docs/scene.md)."""
    save_interval: float = q("s", 600.0)
    """Wall time between saves of an unfinished settle (prepared/...-settling-KEY.nc; also saved on Ctrl-C or
    SIGTERM), from which ``prepare`` continues bit-identically [s of wall time]; does not change the bed."""


@dataclass(frozen=True)
class OutputConfig:
    """``[output]``: where run files and prepared states go, and the particle snapshots a run keeps."""
    dir: str = "runs"
    prepared_dir: str = "prepared"
    snapshot_cycle: int = -1
    """Cycle (counted from 0) whose stages are snapshotted; -1: none."""
    snapshot_phases: tuple = q("", (0.0, 0.125, 0.25, 0.375))
    """Fractions of that cycle at which snapshots are taken [-]."""
    snapshot_sections: bool = False
    """Keep in snapshots only the particles within 3 radii of the vertical or
    horizontal section plane through the board axis (smaller files)."""


@dataclass(frozen=True)
class ContactConfig:
    """``[contact]``: the contact law's variant."""
    normal_force: str = "edem"
    """"edem": the damped normal force may pull at the end of a contact (EDEM, LIGGGHTS' default);
    "clipped": it never pulls, beta recalibrated so the restitution is kept (docs/physics.md)."""


@dataclass(frozen=True)
class DesignConfig:
    """``[design]``: the single-factor design's levels (dem-warp sweep) and its vibration distances."""
    amplitude: tuple = q("m", (0.005, 0.0075, 0.01, 0.0125, 0.015))
    frequency: tuple = q("Hz", (7.0, 9.0, 11.0, 13.0, 15.0))
    depth: tuple = q("m", (0.2, 0.25, 0.3, 0.35, 0.4))
    distances: tuple = q("m", tuple(0.05 * k for k in range(13)))


BONDED_RELAX_DAMPING = 0.7
"""Cundall's local damping coefficient [-] under which prepare relaxes the bonded bed of a scene whose contacts
are off while bonded (Solver.damping; 0.7, PFC's default and Potyondy & Cundall's (2004) for bonded
assemblies); part of that scene's preparation key."""


@dataclass(frozen=True)
class SceneConfig:
    """A whole scene: every section above, validated (``load_scene``), with the geometry derived from it and the
    keys that name its prepared states."""
    name: str
    materials: dict
    interactions: tuple
    bin: BinConfig
    soil: SoilConfig
    board: BoardConfig
    time: TimeConfig
    sensor: SensorConfig = SensorConfig()
    probes: ProbeConfig = ProbeConfig()
    prepare: PrepareConfig = PrepareConfig()
    output: OutputConfig = OutputConfig()
    design: DesignConfig = DesignConfig()
    contact: ContactConfig = ContactConfig()
    description: str = ""
    gravity: tuple = (0.0, 0.0, -9.81)
    source: str = ""
    """Path of the scene file (folder for relative paths)."""

    @property
    def dt(self) -> float:
        """The time step [s]: time.dt, or time.rayleigh_fraction x the Rayleigh step of the smallest particle."""
        if self.time.dt > 0:
            return self.time.dt
        from .materials import rayleigh_time_step
        m = self.materials[self.soil.material]
        r = self.soil.radius * (1 - self.soil.radius_spread)
        return self.time.rayleigh_fraction * rayleigh_time_step(r, m.density, m.shear_modulus, m.poisson_ratio)

    # ---- derived geometry
    @property
    def fill_height(self) -> float:
        """H_s + H_b [m]."""
        return self.soil.depth + self.board.center_height

    @property
    def board_center(self):
        """Centre of the board at rest (x, y, z) [m]."""
        return (self.board.position, 0.5 * self.bin.size[1], self.board.center_height)

    @property
    def board_face_x(self) -> float:
        """x of the board's pushing (+x) face at rest, where vibration distances start [m]."""
        return self.board.position + 0.5 * self.board.size[0]

    @property
    def bonds_in_fill(self) -> bool:
        """The bonds form during the settle (soil.bonds.formation_time > 0), not on the relaxed bed."""
        b = self.soil.bonds
        return b is not None and b.enabled and b.formation_time > 0

    @property
    def sensor_in_prepare(self) -> bool:
        """The sensor is part of the 0-moment state (enabled, insertion = "prepare")."""
        return bool(self.sensor.enabled and self.sensor.insertion == "prepare")

    def sensor_center(self):
        """Centre of the sensor disk (x, y, z) [m]: its sensing face at L_V from the board face."""
        return (self.board_face_x + self.sensor.distance + 0.5 * self.sensor.thickness, 0.5 * self.bin.size[1],
                self.board.center_height)

    def probe_centers(self):
        """Centres of the probes (x, y, z) [m], one per probes.distances entry."""
        return [(self.board_face_x + d, 0.5 * self.bin.size[1], self.board.center_height) for d in self.probes.distances]

    def base_dir(self) -> Path:
        """The folder relative paths of the scene (geometry) start from: the scene file's."""
        return Path(self.source).parent if self.source else Path(".")

    def to_dict(self) -> dict:
        """The scene as plain data (SI numbers); keys at their defaults that were added later are left out, so
        the hashes and run files of scenes written before them stay as they were."""
        d = dataclasses.asdict(self)
        # rigid only when set: the hashes (and so the file names) of scenes without it stay as they were
        d["materials"] = {k: {f: x for f, x in dataclasses.asdict(v).items() if f != "rigid" or x}
                          for k, v in self.materials.items()}
        d["interactions"] = [[a, b, dataclasses.asdict(i)] for a, b, i in self.interactions]
        if self.contact == ContactConfig():  # the default law: hashes and run files of such scenes stay as they were
            d.pop("contact")
        if isinstance(d["soil"].get("bonds"), dict) and not d["soil"]["bonds"]["formation_time"]:  # likewise
            d["soil"]["bonds"].pop("formation_time")
        if self.sensor.reading == "face":  # likewise
            d["sensor"].pop("reading")
        if not self.time.allow_unstable_dt:  # likewise unless set
            d["time"].pop("allow_unstable_dt")
        if self.prepare.save_interval == PrepareConfig.save_interval:  # likewise (it never changes the bed)
            d["prepare"].pop("save_interval")
        if not self.prepare.compaction_pressure:  # likewise without compaction
            for k in ("compaction_pressure", "compaction_layer", "compaction_speed"):
                d["prepare"].pop(k)
        return d

    def to_json(self) -> str:
        """The scene as canonical JSON (sorted keys): stored in run files and checkpoints, compared on resume."""
        return json.dumps(self.to_dict(), sort_keys=True, default=str)

    def _bed_dict(self, bonds: bool) -> dict:
        """What the prepared bed depends on (``bonds``: with the bond parameters that shape the state)."""
        d = self.to_dict()
        keep = {k: d[k] for k in ("materials", "interactions", "bin", "soil", "prepare", "gravity", "contact") if k in d}
        keep["prepare"] = {k: v for k, v in keep["prepare"].items() if k != "save_interval"}
        if not bonds and not self.bonds_in_fill:  # bonds formed in the fill shape the relaxed bed too
            keep["soil"] = {k: v for k, v in keep["soil"].items() if k != "bonds"}
        elif isinstance(keep["soil"].get("bonds"), dict):  # the contacts alongside bonds (the default) do not
            # change the state; with them off while bonded, prepare relaxes the bonded bed once more
            keep["soil"] = dict(keep["soil"], bonds={k: v for k, v in keep["soil"]["bonds"].items()
                                                     if k != "contact_while_bonded" or not v})
            if not keep["soil"]["bonds"].get("contact_while_bonded", True):  # that relaxation's method (since
                keep["bonded_relax"] = f"local damping {BONDED_RELAX_DAMPING:g}"  # 2026-12-17; undamped before)
        keep["board"] = {k: d["board"][k] for k in ("size", "material", "center_height", "position", "stl")}
        if self.sensor_in_prepare:
            keep["sensor"] = {k: d["sensor"][k] for k in ("distance", "diameter", "thickness", "material")}
        keep["dt"] = self.dt
        return keep

    def preparation_key(self) -> str:
        """Hash of everything the 0-moment state depends on (not the vibration)."""
        return hashlib.sha256(json.dumps(self._bed_dict(True), sort_keys=True, default=str).encode()).hexdigest()[:12]

    def relax_key(self) -> str:
        """Hash of everything the relaxed, not yet bonded bed depends on: the preparation key less every bond
        parameter (the bonds form after the relaxation), so that another contact radius, bond stiffness or
        strength re-forms bonds on a relaxed bed already prepared instead of relaxing again."""
        return hashlib.sha256(json.dumps(self._bed_dict(False), sort_keys=True, default=str).encode()).hexdigest()[:12]

    @property
    def settle_dt(self) -> float:
        """Step of the settling [s] (prepare.settle_dt, else prepare.dt_factor x time.dt); with bonds formed during
        the fill (bonds_in_fill) no more than time.dt, the step the bonds are stable at."""
        dt = self.prepare.settle_dt if self.prepare.settle_dt > 0 else self.prepare.dt_factor * self.dt
        return min(dt, self.dt) if self.bonds_in_fill else dt

    def settle_key(self) -> str:
        """Hash of everything the settled, struck-off, unbonded bed depends on (not dt itself, nor the
        bonds or the relaxation: changing those reuses the settled stage)."""
        d = self.to_dict()
        keep = {k: d[k] for k in ("materials", "interactions", "bin", "gravity", "contact") if k in d}
        keep["soil"] = {k: v for k, v in d["soil"].items() if k != "bonds" or self.bonds_in_fill}
        keep["prepare"] = {k: v for k, v in d["prepare"].items()
                           if k not in ("relax_time", "dt_factor", "settle_dt", "save_interval", "order")}
        keep["settle_dt"] = self.settle_dt
        keep["board"] = {k: d["board"][k] for k in ("size", "material", "center_height", "position", "stl")}
        if self.sensor_in_prepare:
            keep["sensor"] = {k: d["sensor"][k] for k in ("distance", "diameter", "thickness", "material")}
        return hashlib.sha256(json.dumps(keep, sort_keys=True, default=str).encode()).hexdigest()[:12]

    def with_overrides(self, overrides) -> "SceneConfig":
        """A new scene with ``overrides`` (``"key=value"`` strings, as ``--set`` takes them) applied."""
        raw = self.to_dict()
        raw.pop("source", None)
        for o in overrides:
            apply_override(raw, o)
        return from_dict(raw, source=self.source)


# --------------------------------------------------------------------------- loading


def _hints(cls):
    return typing.get_type_hints(cls)


def _build(cls, data, prefix):
    if not isinstance(data, dict):
        raise ConfigError(prefix, data, "a table")
    names = {f.name: f for f in dataclasses.fields(cls)}
    unknown = set(data) - set(names)
    if unknown:
        k = sorted(unknown)[0]
        raise ConfigError(f"{prefix}.{k}", data[k], f"unknown key; known keys: {sorted(names)}")
    kw = {}
    hints = _hints(cls)
    for name, f in names.items():
        key = f"{prefix}.{name}"
        if name not in data:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise ConfigError(key, None, "required")
            continue
        v = data[name]
        unit = f.metadata.get("unit")
        t = hints[name]
        if unit is not None:
            if isinstance(v, (list, tuple)):
                kw[name] = tuple(parse(x, unit, f"{key}[{i}]") for i, x in enumerate(v))
            else:
                kw[name] = parse(v, unit, key)
            if t is int:
                kw[name] = int(kw[name])
        elif dataclasses.is_dataclass(_strip_optional(t)):
            kw[name] = None if v is None else _build(_strip_optional(t), v, key)
        elif t is bool:
            if not isinstance(v, bool):
                raise ConfigError(key, v, "true or false")
            kw[name] = v
        elif t is int:
            if isinstance(v, bool) or not isinstance(v, int):
                raise ConfigError(key, v, "an integer")
            kw[name] = v
        elif t is str:
            if not isinstance(v, str):
                raise ConfigError(key, v, "a string")
            kw[name] = v
        elif t is tuple:
            kw[name] = tuple(float(x) for x in v)
        else:
            kw[name] = v
    return cls(**kw)


def _strip_optional(t):
    args = typing.get_args(t)
    if args and type(None) in args:
        return next(a for a in args if a is not type(None))
    return t


def from_dict(raw: dict, source: str = "", *, check_files: bool = True) -> SceneConfig:
    """A validated SceneConfig from the scene's data (a parsed TOML file); ``source``: the file it came from;
    ``check_files``: require the geometry files to exist.  A bad value raises ConfigError naming the key."""
    raw = dict(raw)
    known = {f.name for f in dataclasses.fields(SceneConfig)} - {"source"}
    for k in raw:
        if k not in known:
            raise ConfigError(k, raw[k], f"unknown section; known: {sorted(known)}")
    mats = {}
    for name, m in (raw.get("materials") or {}).items():
        if not isinstance(m, dict):
            raise ConfigError(f"materials.{name}", m, "a table with density, shear_modulus, poisson_ratio")
        extra = set(m) - {"name", "density", "shear_modulus", "poisson_ratio", "rigid"}
        if extra:
            raise ConfigError(f"materials.{name}.{sorted(extra)[0]}", m[sorted(extra)[0]],
                              "unknown key; known: density, shear_modulus, poisson_ratio, rigid")
        if not isinstance(m.get("rigid", False), bool):
            raise ConfigError(f"materials.{name}.rigid", m["rigid"], "true or false")
        try:
            mats[name] = Material(name, parse(m["density"], "kg/m3", f"materials.{name}.density"),
                                  parse(m["shear_modulus"], "Pa", f"materials.{name}.shear_modulus"),
                                  parse(m["poisson_ratio"], "", f"materials.{name}.poisson_ratio"),
                                  rigid=m.get("rigid", False))
        except KeyError as e:
            raise ConfigError(f"materials.{name}.{e.args[0]}", None, "required") from None
    if not mats:
        raise ConfigError("materials", None, "at least one material table")
    inter = []
    for i, it in enumerate(raw.get("interactions") or []):
        key = f"interactions[{i}]"
        if isinstance(it, (list, tuple)):  # round trip of to_dict
            a, b, vals = it
        else:
            it = dict(it)
            a, b = it.pop("a", None), it.pop("b", None)
            if "pair" in it:
                a, b = it.pop("pair")
            vals = it
        for side in (a, b):
            if side not in mats:
                raise ConfigError(f"{key}.pair", [a, b], f"materials must be defined; known: {sorted(mats)}")
        known_i = {"restitution", "static_friction", "rolling_friction"}
        extra = set(vals) - known_i
        if extra:
            k = sorted(extra)[0]
            raise ConfigError(f"{key}.{k}", vals[k], f"unknown key; known: {sorted(known_i)}")
        missing = known_i - set(vals)
        if missing:
            raise ConfigError(f"{key}.{sorted(missing)[0]}", None, "required")
        ia = Interaction(float(vals["restitution"]), float(vals["static_friction"]), float(vals["rolling_friction"]))
        ia.validate(f"{key}({a}-{b})")
        inter.append((a, b, ia))
    kw = {}
    for sec, cls in (("bin", BinConfig), ("soil", SoilConfig), ("board", BoardConfig), ("time", TimeConfig),
                     ("sensor", SensorConfig), ("probes", ProbeConfig), ("prepare", PrepareConfig),
                     ("output", OutputConfig), ("design", DesignConfig), ("contact", ContactConfig)):
        if sec in raw:
            kw[sec] = _build(cls, raw[sec], sec)
        elif sec in ("bin", "soil", "board", "time"):
            raise ConfigError(sec, None, "required section")
    cfg = SceneConfig(name=str(raw.get("name", "scene")), materials=mats, interactions=tuple(inter),
                      description=str(raw.get("description", "")),
                      gravity=tuple(float(g) for g in raw.get("gravity", (0.0, 0.0, -9.81))), source=str(source), **kw)
    validate(cfg, check_files=check_files)
    return cfg


def load_scene(path, overrides=(), *, check_files: bool = True) -> SceneConfig:
    """Read a scene TOML file, apply ``key=value`` overrides, validate
    (``check_files``: also that the geometry files it names exist)."""
    path = Path(path)
    if not path.exists():
        raise ConfigError("scene", str(path), "an existing TOML file")
    with open(path, "rb") as fh:
        try:
            raw = tomllib.load(fh)
        except tomllib.TOMLDecodeError as e:
            raise ConfigError("scene", str(path), f"valid TOML ({e})") from None
    if "scene" in raw:  # [scene] name/description table
        meta = raw.pop("scene")
        raw.setdefault("name", meta.get("name", path.stem))
        raw.setdefault("description", meta.get("description", ""))
    raw.setdefault("name", path.stem)
    for o in overrides:
        apply_override(raw, o)
    return from_dict(raw, source=str(path), check_files=check_files)


def load_set_file(path) -> list:
    """An override file (TOML; dotted keys such as ``soil.bonds.normal_stiffness = 8.1e8``, or tables) as the
    list of ``key=value`` overrides --set takes, in file order: what ``dem-warp calibrate`` writes (best.toml)."""
    path = Path(path)
    try:
        raw = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as e:
        raise ConfigError("--set-file", str(path), f"a readable TOML file of scene keys ({type(e).__name__}: {e})") from None
    out = []

    def walk(d, prefix):
        for k, v in d.items():
            key = f"{prefix}{k}"
            if isinstance(v, dict):
                walk(v, key + ".")
            else:
                out.append(f"{key}={json.dumps(v)}")
    walk(raw, "")
    return out


def apply_override(raw: dict, text: str):
    """Apply ``section.key=value`` to a raw scene dict (value parsed as TOML, else a string)."""
    if "=" not in text:
        raise ConfigError("--set", text, "key=value, e.g. board.frequency=13 or soil.depth='250 mm'")
    key, value = text.split("=", 1)
    key = key.strip()
    try:
        val = tomllib.loads(f"v = {value.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        val = value.strip()
    parts = key.split(".")
    if parts[0] == "interactions" and len(parts) == 3 and "/" in parts[1]:  # interactions.soil/steel.static_friction
        _override_interaction(raw, key, parts[1], parts[2], val)
        return
    d = raw
    for p in parts[:-1]:
        nxt = d.get(p)
        if nxt is None:
            nxt = d[p] = {}
        elif not isinstance(nxt, dict):
            raise ConfigError(key, value, f"'{p}' is a value, not a section")
        d = nxt
    d[parts[-1]] = val


def _override_interaction(raw: dict, key: str, pair: str, field: str, val):
    """``interactions.A/B.field=value``: the entry of the pair (A, B) in either order."""
    a, b = (s.strip() for s in pair.split("/", 1))
    for it in raw.get("interactions") or []:
        if isinstance(it, (list, tuple)):  # round trip of to_dict: [a, b, values]
            if (it[0], it[1]) in ((a, b), (b, a)):
                it[2][field] = val
                return
        else:
            sides = it.get("pair") or [it.get("a"), it.get("b")]
            if list(sides) in ([a, b], [b, a]):
                it[field] = val
                return
    pairs = [f"{it[0]}/{it[1]}" if isinstance(it, (list, tuple)) else "/".join(it.get("pair") or [it.get("a"), it.get("b")])
             for it in raw.get("interactions") or []]
    raise ConfigError(key, val, f"an interaction of the scene; pairs: {pairs}")


# --------------------------------------------------------------------------- validation


GEOMETRY_FILES = ("floor", "wall_x_min", "wall_x_max", "wall_y_min", "wall_y_max", "board", "sensor")
"""The STL files a bin.stl_dir holds (dem-warp geometry writes them all)."""


def _check_geometry_paths(c: SceneConfig):
    """A geometry path that is set must exist: never a silent fall-back to built-in shapes."""
    base = c.base_dir()
    if c.bin.stl_dir:
        folder = base / c.bin.stl_dir
        if not folder.is_dir():
            raise ConfigError("bin.stl_dir", c.bin.stl_dir, f"folder {folder} not found (paths are relative to the scene "
                              "file); write it with `dem-warp geometry SCENE`, or set bin.stl_dir = '' for built-in shapes")
        missing = [n + ".stl" for n in GEOMETRY_FILES if not (folder / f"{n}.stl").is_file()
                   and not (n == "board" and c.board.stl)]
        if missing:
            raise ConfigError("bin.stl_dir", c.bin.stl_dir, f"{folder} lacks {', '.join(missing)}; "
                              "`dem-warp geometry SCENE --out DIR` writes the built-in ones to copy from")
        _check_geometry_sizes(c, folder)
    if c.board.stl and not (base / c.board.stl).is_file():
        raise ConfigError("board.stl", c.board.stl, f"file {base / c.board.stl} not found (paths are relative to the scene file)")


def _check_geometry_sizes(c: SceneConfig, folder: Path):
    """The meshes in bin.stl_dir must have the sizes the scene gives (the fill, the board's and the sensor's
    volumes are built from the scene's numbers): the bin's walls together span 0..bin.size, the board's mesh
    board.size, the sensor's its diameter and thickness (bounding boxes, to 1e-3 relative).  A scene whose
    numbers were changed (``--set bin.size=...``) while its meshes stayed would fill soil outside the walls."""
    from .geometry import read_stl
    import numpy as np
    tol = lambda ref: 1e-6 + 1e-3 * np.abs(ref)  # noqa: E731
    v = np.vstack([read_stl(folder / f"{n}.stl")[0] for n in ("floor", "wall_x_min", "wall_x_max", "wall_y_min",
                                                               "wall_y_max")])
    lo, hi, size = v.min(0), v.max(0), np.asarray(c.bin.size, float)
    # the side walls may rise above the bin's height; the floor at 0, the walls at 0 and the length and width
    if np.any(np.abs(lo) > tol(size)) or np.any(np.abs(hi[:2] - size[:2]) > tol(size[:2])):
        raise ConfigError("bin.size", list(c.bin.size), f"the bin's meshes in {folder} span {lo.round(6).tolist()} .. "
                          f"{hi.round(6).tolist()} m, not 0 .. the bin's size: set bin.stl_dir = '' (built-in walls of "
                          "this size) or write meshes of it (`dem-warp geometry SCENE --out DIR`)")
    want = {"board": np.asarray(c.board.size, float),
            "sensor": np.array([c.sensor.thickness, c.sensor.diameter, c.sensor.diameter], float)}
    for name, key in (("board", "board.size"), ("sensor", "sensor.diameter")):
        if name == "board" and c.board.stl:
            continue
        mv = read_stl(folder / f"{name}.stl")[0]
        ext = mv.max(0) - mv.min(0)
        ref = want[name]
        if name == "sensor":  # a polygon inscribed in the disk: its width is the diameter to cos(pi / segments)
            ok = abs(ext[0] - ref[0]) <= tol(ref[0]) and np.all(ext[1:] <= ref[1:] + tol(ref[1:])) and \
                np.all(ext[1:] >= 0.98 * ref[1:])
        else:
            ok = np.all(np.abs(ext - ref) <= tol(ref))
        if not ok:
            raise ConfigError(key, getattr(c.board, "size") if name == "board" else c.sensor.diameter,
                              f"the {name}'s mesh {folder / (name + '.stl')} measures {ext.round(6).tolist()} m: set "
                              "bin.stl_dir = '' (built-in shapes of the scene's sizes) or write meshes of them "
                              "(`dem-warp geometry SCENE --out DIR`)")


def validate(c: SceneConfig, *, check_files: bool = True):
    """Check every value and the geometry; raises ConfigError naming the key."""
    for i, s in enumerate(c.bin.size):
        check_range(f"bin.size[{i}]", s, 0.0, lo_open=True)
    if len(c.bin.size) != 3:
        raise ConfigError("bin.size", c.bin.size, "three lengths [x, y, z]")
    names = set(c.materials)
    for key, m in (("bin.material", c.bin.material), ("soil.material", c.soil.material),
                   ("board.material", c.board.material), ("sensor.material", c.sensor.material)):
        if m not in names:
            raise ConfigError(key, m, f"unknown material; known: {sorted(names)}")
    check_range("prepare.compaction_pressure", c.prepare.compaction_pressure, 0.0)
    if c.prepare.compaction_pressure:
        check_range("prepare.compaction_layer", c.prepare.compaction_layer, 2 * c.soil.radius, c.fill_height)
        check_range("prepare.compaction_speed", c.prepare.compaction_speed, 0.0, lo_open=True)
    if c.contact.normal_force not in ("edem", "clipped"):
        raise ConfigError("contact.normal_force", c.contact.normal_force, '"edem" or "clipped"')
    if c.materials[c.soil.material].rigid:
        raise ConfigError(f"materials.{c.soil.material}.rigid", True, "the soil's material cannot be rigid (only walls: "
                          "bin, board, sensor)")
    pairs = {(a, b) for a, b, _ in c.interactions} | {(b, a) for a, b, _ in c.interactions}
    for other, key in ((c.soil.material, "soil"), (c.bin.material, "bin"), (c.board.material, "board"),
                       (c.sensor.material, "sensor")):
        if (c.soil.material, other) not in pairs:
            raise ConfigError("interactions", f"{c.soil.material}-{other}", f"an interaction for the {key} material is required")
    s = c.soil
    check_range("soil.radius", s.radius, 0.0, 0.5 * min(c.bin.size), lo_open=True)
    check_range("soil.radius_spread", s.radius_spread, 0.0, 0.5, hi_open=True)
    check_range("soil.depth", s.depth, 0.0, lo_open=True)
    if s.bonds is not None and s.bonds.enabled:
        b = s.bonds
        for k in ("normal_stiffness", "shear_stiffness", "critical_normal_stress", "critical_shear_stress", "radius"):
            check_range(f"soil.bonds.{k}", getattr(b, k), 0.0, lo_open=True)
        check_range("soil.bonds.contact_radius_factor", b.contact_radius_factor, 1.0, 1.2)
        check_range("soil.bonds.formation_time", b.formation_time, 0.0, c.prepare.settle_time, hi_open=True)
        if b.formation_time > 0 and c.prepare.compaction_pressure:
            raise ConfigError("soil.bonds.formation_time", b.formation_time, "0 with prepare.compaction_pressure (bonds "
                              "formed during the fill: the gravity fill only)")
    bd = c.board
    for i, v in enumerate(bd.size):
        check_range(f"board.size[{i}]", v, 0.0, lo_open=True)
    check_range("board.amplitude", bd.amplitude, 0.0)
    check_range("board.frequency", bd.frequency, 0.0, 1000.0, lo_open=True)
    check_range("board.center_height", bd.center_height, 0.5 * bd.size[2], c.bin.size[2] - 0.5 * bd.size[2])
    lo_x = 0.5 * bd.size[0] + bd.amplitude + 2 * s.radius
    check_range("board.position", bd.position, lo_x, c.bin.size[0] - lo_x)
    if c.fill_height > c.bin.size[2]:
        raise ConfigError("soil.depth", s.depth, f"fill height depth + board.center_height = {c.fill_height:.4g} m exceeds the bin height {c.bin.size[2]:.4g} m")
    if bd.center_height + 0.5 * bd.size[2] >= c.fill_height:
        raise ConfigError("soil.depth", s.depth, f"must exceed half the board height ({0.5 * bd.size[2]:.4g} m): the board must be buried")
    if 0.5 * bd.size[1] > 0.5 * c.bin.size[1] - 2 * s.radius:
        raise ConfigError("board.size[1]", bd.size[1], "narrower than the bin by more than two particle diameters")
    if check_files:
        _check_geometry_paths(c)
    t = c.time
    if t.dt == 0:
        check_range("time.rayleigh_fraction", t.rayleigh_fraction, 0.0, 1.0, lo_open=True)
    else:
        check_range("time.dt", t.dt, 0.0, lo_open=True)
    check_range("time.duration", t.duration, 0.0, lo_open=True)
    check_range("time.sample_rate", t.sample_rate, 0.0, 0.5 / c.dt, lo_open=True)
    check_range("prepare.settle_dt", c.prepare.settle_dt, 0.0)
    check_range("time.sensor_relax_time", t.sensor_relax_time, 0.0)
    check_range("time.checkpoint_interval", t.checkpoint_interval, 0.0, lo_open=True)
    se = c.sensor
    if se.insertion not in ("prepare", "run"):
        raise ConfigError("sensor.insertion", se.insertion, '"prepare" (in the bed while it settles) or "run" (inserted later)')
    if se.reading not in ("face", "surface"):
        raise ConfigError("sensor.reading", se.reading, '"face" (its sensing face\'s normal force) or "surface" (the '
                          'magnitude of the force on its whole surface), each over the face\'s area')
    if se.motion not in ("fixed", "free"):
        raise ConfigError("sensor.motion", se.motion, '"fixed" (held in the bin\'s frame) or "free" (moves with the soil)')
    if se.enabled:
        check_range("sensor.diameter", se.diameter, 0.0, lo_open=True)
        check_range("sensor.thickness", se.thickness, 0.0, lo_open=True)
        # the board at full travel must stay clear of the sensing face by a particle diameter
        check_range("sensor.distance", se.distance, bd.amplitude + 2 * s.radius, lo_open=True)
        far = c.board_face_x + se.distance + se.thickness
        if far > c.bin.size[0] - 2 * s.radius:
            raise ConfigError("sensor.distance", se.distance,
                              f"the sensor's back face (x = {far:.4g} m) must lie inside the bin (length {c.bin.size[0]:.4g} m) with two particle diameters to spare")
        if 0.5 * se.diameter > c.board.center_height or c.board.center_height + 0.5 * se.diameter > c.fill_height:
            raise ConfigError("sensor.diameter", se.diameter, "the sensor must be buried in the soil")
    pr = c.probes
    if pr.distances:
        check_range("probes.radius", pr.radius, s.radius, lo_open=True)
        ds = sorted(pr.distances)
        for i, d in enumerate(pr.distances):
            check_range(f"probes.distances[{i}]", d, 0.0, c.bin.size[0] - c.board_face_x - pr.radius)
            if 0 < d < bd.amplitude + pr.radius:
                raise ConfigError(f"probes.distances[{i}]", d,
                                  f"0 (the board face) or >= amplitude + probe radius = {bd.amplitude + pr.radius:.4g} m (clear of the board's travel)")
        for a, b in zip(ds, ds[1:]):
            if a > 0 and b - a < 2 * pr.radius * (1 - 1e-9):  # touching volumes are fine (0.35 - 0.3 < 0.05 in floats)
                raise ConfigError("probes.distances", list(pr.distances), f"probe volumes may not overlap: spacing >= 2 x radius = {2 * pr.radius:.4g} m")
    pp = c.prepare
    check_range("prepare.settle_time", pp.settle_time, 0.0, lo_open=True)
    check_range("prepare.overfill", pp.overfill, 1.0, 3.0)
    check_range("prepare.dt_factor", pp.dt_factor, 0.1, 5.0)
    check_range("prepare.velocity_threshold", pp.velocity_threshold, 0.0, lo_open=True)
    check_range("prepare.fill_speed", pp.fill_speed, 0.0)
    check_range("prepare.save_interval", pp.save_interval, 0.0)
    if pp.order not in ("cells", "morton", "layers", "fill"):
        raise ConfigError("prepare.order", pp.order, "one of 'cells', 'morton', 'layers', 'fill'")
    if c.output.snapshot_cycle >= 0:
        ncyc = t.duration * bd.frequency
        if c.output.snapshot_cycle + 1 > ncyc:
            raise ConfigError("output.snapshot_cycle", c.output.snapshot_cycle,
                              f"a cycle from 0 to {max(int(ncyc) - 1, 0)}: the run holds {ncyc:.2f} cycles of the "
                              "board (time.duration x the board's frequency); give a smaller cycle, -1 for none, or a "
                              "longer run")
