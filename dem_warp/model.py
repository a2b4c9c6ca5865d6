"""Model (static data), State (changes every step), Motion (a wall's prescribed or free motion), Wall; the
neighbour list is dem_warp.contacts (Contacts), the bonds dem_warp.bonds (Bonds).

    builder = ModelBuilder(gravity=(0, 0, -9.81))
    soil = builder.add_material(Material("soil", 2600.0, 9.6e6, 0.27))
    builder.set_interaction("soil", "soil", Interaction(0.25, 0.42, 0.14))
    builder.add_particles(positions, radius=0.004, material="soil")
    builder.add_wall(Wall("floor", *geometry.plate(...), material="soil"))
    model = builder.finalize("cpu")
    state = model.state()
    x = state.read("x")                  # [N, 3] m, row i the particle add_particles gave id i

Everything is SI.  Warp arrays live on ``model.device``.

The particle numbering: ``finalize`` renumbers the particles so that neighbours lie close in memory (its
``order``, default "cells": broadphase.library_order, as prepare.order numbers a scene's beds), because the
step runs up to 2.6x slower on a bed numbered at random (BENCHMARKS.md, 'The peer's settled bed, its
numberings, and the solver numbering a bed itself').  The solver's arrays -- State's
fields, Model's per-particle arrays, the neighbour list, the bonds -- are in that numbering: row k is the
particle ``Model.particle_id[k]`` of the caller's numbering (the ids add_particles returned).  What a user
reads or writes by id goes through ``State.read`` / ``State.write`` and ``Model.to_caller`` /
``Model.to_solver``; checkpoints carry ``particle_id``.  ``finalize(order="given")`` keeps the caller's
numbering (the scene path's, which numbers its beds itself: prepare.order).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import warp as wp

from . import kernels as K
from .broadphase import library_order
from .errors import ConfigError, check_range
from .laws.normal import PairParams
from .materials import Interaction, Material, MaterialTable, rayleigh_time_step

MOTIONS = {"fixed": 0, "sine": 1, "velocity": 2, "free": 3}
PARTICLE_ORDERS = ("cells", "morton", "layers", "given")
"""ModelBuilder.finalize's numberings (particle_numbering)."""


def particle_numbering(x, radius, order: str) -> np.ndarray:
    """The solver's numbering of particles at ``x`` [m], shape [N, 3], radii ``radius`` [m], shape [N]: the
    permutation [N] (solver row -> caller id).  "given": the identity; "morton" / "cells" / "layers": by the cell of
    2 max(radius) each lies in (broadphase.library_order; "cells" and "layers" in layers of
    broadphase.default_slab_width along their slowest axis: the threaded step's slabs at the default skin), the
    points of one cell by position (x, then y, then z), so that the numbering is a function of the positions
    alone, whatever order they were given in (tests/test_numbering.py)."""
    if order not in PARTICLE_ORDERS:
        raise ConfigError("finalize.order", order, "one of " + ", ".join(repr(o) for o in PARTICLE_ORDERS))
    x = np.asarray(x, np.float64)
    if order == "given" or len(x) < 2:
        return np.arange(len(x), dtype=np.int64)
    by_position = np.lexsort((x[:, 2], x[:, 1], x[:, 0]))
    return by_position[library_order(x[by_position], float(np.max(radius)), order)].astype(np.int64)


@dataclass
class Motion:
    """Prescribed translation of a wall.

    kind "fixed"; "sine": x(t) = A dir sin(2 pi f t' + phi) - A dir sin(phi),
    t' = t - start_time (so the wall starts from its mesh pose);
    "velocity": x(t) = velocity * t';
    "free": a rigid body of ``mass`` that translates (no rotation) under the particles' force and gravity,
    held at its mesh pose until start_time (symplectic Euler, kernels.walls.wall_free_kernel).
    """

    kind: str = "fixed"
    amplitude: float = 0.0
    """A [m]."""
    direction: tuple = (1.0, 0.0, 0.0)
    """Unit direction of the sine motion [-]."""
    frequency: float = 0.0
    """f [Hz]."""
    phase: float = 0.0
    """phi [rad]."""
    velocity: tuple = (0.0, 0.0, 0.0)
    """Constant velocity [m/s] (kind "velocity")."""
    start_time: float = 0.0
    """Time at which the motion starts [s]."""
    mass: float = 0.0
    """Mass of a free wall [kg] (kind "free")."""

    def validate(self, key):
        """Raise ConfigError naming ``key`` when the motion's kind or its parameters are out of range."""
        if self.kind not in MOTIONS:
            raise ConfigError(f"{key}.kind", self.kind, f"one of {sorted(MOTIONS)}")
        if self.kind == "free" and not (np.isfinite(self.mass) and self.mass > 0):
            raise ConfigError(f"{key}.mass", self.mass, "a free wall's mass in kg, > 0")
        if self.kind == "sine":
            check_range(f"{key}.amplitude", self.amplitude, 0.0)
            check_range(f"{key}.frequency", self.frequency, 0.0, lo_open=True)
            if np.linalg.norm(self.direction) == 0:
                raise ConfigError(f"{key}.direction", self.direction, "a non-zero vector")

    def vector(self):
        """The sine's amplitude vector A dir/|dir| [m], the constant velocity [m/s], or zero for the other kinds."""
        if self.kind == "sine":
            d = np.asarray(self.direction, dtype=float)
            return self.amplitude * d / np.linalg.norm(d)
        if self.kind == "velocity":
            return np.asarray(self.velocity, dtype=float)
        return np.zeros(3)

    def offset(self, t):
        """Host-side copy of the kernel's law (used by recorders and tests) [m]."""
        tt = np.asarray(t, dtype=float) - self.start_time
        vec = self.vector()
        if self.kind == "sine":
            ph = 2 * np.pi * self.frequency * tt + self.phase
            s = np.where(tt > 0, np.sin(ph) - np.sin(self.phase), 0.0)
            return s[..., None] * vec
        if self.kind == "velocity":
            return np.where(tt > 0, tt, 0.0)[..., None] * vec
        return np.zeros(np.shape(tt) + (3,))


@dataclass
class Wall:
    """A triangle-mesh wall (one convex body; see :mod:`dem_warp.geometry`)."""

    name: str
    vertices: np.ndarray
    """Mesh vertices in the wall frame [m], shape [V, 3]."""
    triangles: np.ndarray
    """Vertex indices, shape [T, 3]."""
    material: str | int
    motion: Motion = field(default_factory=Motion)
    sense_normal: tuple | None = None
    """Outward unit normal of a sensing face; the wall then reports the normal
    force on that face (contacts whose normal lies within 45 deg of it)."""
    sense_area: float = 0.0
    """Area of the sensing face [m^2] (pressure = face force / area)."""


class ModelBuilder:
    """Collects materials, interactions, particles and walls; ``finalize`` makes the Model on a device."""
    def __init__(self, gravity=(0.0, 0.0, -9.81), normal_force: str = "edem"):
        """``normal_force``: "edem" (the damped normal force may pull at the end of a contact, as in EDEM) or
        "clipped" (it never pulls; beta recalibrated so the restitution is kept; docs/physics.md)."""
        self.gravity = tuple(float(g) for g in gravity)
        self.normal_force = normal_force
        self.materials = MaterialTable()
        self._pos, self._rad, self._mat, self._vel, self._fixed = [], [], [], [], []
        self.walls: list[Wall] = []

    # materials ---------------------------------------------------------------
    def add_material(self, material: Material) -> int:
        """Add a Material; returns its id (names must be unique)."""
        return self.materials.add_material(material)

    def set_interaction(self, a, b, interaction: Interaction):
        """Set the Interaction of two materials (names or ids, unordered)."""
        self.materials.set_interaction(a, b, interaction)

    # particles ---------------------------------------------------------------
    def add_particles(self, positions, radius, material, velocity=None, fixed=False):
        """Add spheres.  positions [n,3] m; radius scalar or [n] m; material name or id;
        velocity [n,3] m/s; fixed: kinematic particles (move with their velocity only)."""
        pos = np.atleast_2d(np.asarray(positions, dtype=np.float64))
        if pos.ndim != 2 or pos.shape[1] != 3:
            raise ConfigError("positions", pos.shape, "shape [n, 3]")
        n = len(pos)
        rad = np.broadcast_to(np.asarray(radius, dtype=np.float64), (n,)).copy()
        bad = np.nonzero(~(rad > 0))[0]
        if len(bad):
            raise ConfigError(f"radius[{bad[0]}]", float(rad[bad[0]]), "must be > 0 [m]")
        mid = self.materials.id(material) if isinstance(material, str) else int(material)
        if not 0 <= mid < len(self.materials.materials):
            raise ConfigError("material", material, "an existing material id or name")
        vel = np.zeros((n, 3)) if velocity is None else np.broadcast_to(np.asarray(velocity, float), (n, 3))
        self._pos.append(pos)
        self._rad.append(rad)
        self._mat.append(np.full(n, mid, dtype=np.int32))
        self._vel.append(np.array(vel))
        self._fixed.append(np.broadcast_to(np.asarray(fixed, bool), (n,)).copy())
        return np.arange(sum(len(p) for p in self._pos) - n, sum(len(p) for p in self._pos))

    # walls -------------------------------------------------------------------
    def add_wall(self, wall: Wall) -> int:
        """Add a Wall (its motion validated, its material known); returns its index."""
        wall.motion.validate(f"walls.{wall.name}.motion")
        if isinstance(wall.material, str):
            self.materials.id(wall.material)
        self.walls.append(wall)
        return len(self.walls) - 1

    def finalize(self, device=None, order: str = "cells") -> "Model":
        """The Model on ``device``, its particles renumbered as ``order`` says (particle_numbering: "cells",
        the default -- the cells row by row, the longest axis slowest, so that the threaded CPU step's slabs are
        index ranges; the fastest on the CPU at 25 k-500 k and level with the others on CUDA (BENCHMARKS.md,
        'Particle numbering') --, "morton", "layers" (broadphase.library_order), or "given" to keep the ids
        add_particles returned as the solver's rows);
        Model.particle_id maps the solver's rows back to those ids."""
        return Model(self, device, order=order)


class Model:
    """Static data of a simulation, on one Warp device."""

    def __init__(self, builder: ModelBuilder, device=None, order: str = "given"):
        self.device = wp.get_device(device)
        self.material_table = builder.materials
        mats = builder.materials.materials
        if not mats:
            raise ConfigError("materials", [], "at least one material")
        self.gravity = np.array(builder.gravity)
        pos = np.concatenate(builder._pos) if builder._pos else np.zeros((0, 3))
        self.particle_count = len(pos)
        if self.particle_count == 0:
            raise ConfigError("particles", 0, "at least one particle")
        rad = np.concatenate(builder._rad)
        perm = particle_numbering(pos, rad, order)
        self.particle_id = perm
        """The caller's id (add_particles' numbering) of each solver row, shape [N] int64: row k of every
        per-particle array is the particle particle_id[k]."""
        self.solver_index = np.empty_like(perm)
        """The solver row of each caller id, shape [N] int64 (the inverse of particle_id)."""
        self.solver_index[perm] = np.arange(len(perm))
        self.renumbered = bool(np.any(perm != np.arange(len(perm))))
        """Whether the solver's rows differ from the caller's ids."""
        self.numbering = order
        """finalize's ``order``."""
        pos, rad = pos[perm], rad[perm]
        mat = np.concatenate(builder._mat)[perm]
        fixed = np.concatenate(builder._fixed)[perm]
        dens = np.array([m.density for m in mats])[mat]
        mass = dens * (4.0 / 3.0) * math.pi * rad**3
        inertia = 0.4 * mass * rad**2
        self.radius_np, self.material_np, self.mass_np, self.fixed_np = rad, mat, mass, fixed
        """Radius [m], material id, mass [kg] and kinematic flag of each particle, shape [N], in the solver's rows
        (as every per-particle array of the model and the state; to_caller gives the caller's ids)."""
        self.initial_positions = pos
        self.initial_velocities = np.concatenate(builder._vel)[perm]
        self.radius_max = float(rad.max())
        d = self.device
        p = K.Particles()
        p.radius = wp.array(rad, dtype=float, device=d)
        p.mass = wp.array(mass, dtype=float, device=d)
        p.inv_mass = wp.array(np.where(fixed, 0.0, 1.0 / mass), dtype=float, device=d)
        p.inv_inertia = wp.array(np.where(fixed, 0.0, 1.0 / inertia), dtype=float, device=d)
        p.material = wp.array(mat, dtype=int, device=d)
        self.particles = p

        # walls
        self.walls = list(builder.walls)
        self.wall_material = np.array(
            [builder.materials.id(w.material) if isinstance(w.material, str) else int(w.material) for w in self.walls],
            dtype=np.int32,
        )
        self._meshes = []
        for w in self.walls:
            self._meshes.append(
                wp.Mesh(points=wp.array(np.asarray(w.vertices, np.float32), dtype=wp.vec3, device=d),
                        indices=wp.array(np.asarray(w.triangles, np.int32).ravel(), dtype=int, device=d))
            )
        nw = len(self.walls)
        wd = K.Walls()
        wd.count = nw
        wd.mesh = wp.array([m.id for m in self._meshes], dtype=wp.uint64, device=d) if nw else wp.zeros(1, dtype=wp.uint64, device=d)
        def arr(vals, dtype, fill):
            return wp.array(np.asarray(vals) if nw else np.asarray([fill]), dtype=dtype, device=d)
        wd.material = arr(self.wall_material, int, 0)
        wd.motion = arr([MOTIONS[w.motion.kind] for w in self.walls], int, 0)
        wd.motion_vector = arr([w.motion.vector() for w in self.walls], wp.vec3, np.zeros(3))
        wd.frequency = arr([w.motion.frequency for w in self.walls], float, 0.0)
        wd.phase = arr([w.motion.phase for w in self.walls], float, 0.0)
        wd.start_time = arr([w.motion.start_time for w in self.walls], float, 0.0)
        wd.inv_mass = arr([1.0 / w.motion.mass if w.motion.kind == "free" else 0.0 for w in self.walls], float, 0.0)
        self.free_walls = any(w.motion.kind == "free" for w in self.walls)
        """Whether any wall is a free rigid body (the step then integrates it: kernels.walls.launch_wall_free)."""
        sn = []
        for w in self.walls:
            s = np.zeros(3) if w.sense_normal is None else np.asarray(w.sense_normal, float)
            sn.append(s / np.linalg.norm(s) if np.linalg.norm(s) > 0 else s)
        wd.sense_normal = arr(sn, wp.vec3, np.zeros(3))
        m1 = max(nw, 1)
        self._plates = np.zeros((m1, 4, 3))
        self._plate_flag = np.zeros(m1, dtype=np.int32)
        wd.plate = wp.zeros(m1, dtype=int, device=d)
        for name in ("plate_origin", "plate_du", "plate_dv", "plate_normal"):
            setattr(wd, name, wp.zeros(m1, dtype=wp.vec3d, device=d))
        wd.offset = wp.zeros(m1, dtype=wp.vec3, device=d)
        wd.velocity = wp.zeros(m1, dtype=wp.vec3, device=d)
        wd.force = wp.zeros(m1, dtype=wp.vec3, device=d)
        wd.torque = wp.zeros(m1, dtype=wp.vec3, device=d)
        wd.impulse = wp.zeros(m1, dtype=wp.vec3, device=d)
        wd.face_impulse = wp.zeros(m1, dtype=float, device=d)
        self.wall_data = wd
        for k, w in enumerate(self.walls):
            self._set_plate(k, w.vertices, w.triangles, upload=False)
        self._upload_plates()

        # pair table: every material pair that can meet must be defined
        pa = builder.materials.pair_arrays(normal_force=builder.normal_force)
        used = set(np.unique(mat).tolist())
        for a in used:
            if mats[a].rigid:
                raise ConfigError(f"materials.{mats[a].name}.rigid", True,
                                  "only walls may be rigid: give the particles a material with rigid = false")
        for a in used:
            for b in used | set(self.wall_material.tolist()):
                if not pa["defined"][a, b]:
                    raise ConfigError(
                        f"interactions.{mats[a].name}-{mats[b].name}", None,
                        "an interaction (restitution, static_friction, rolling_friction) is required for this pair")
        nm = len(mats)
        table = []
        for a in range(nm):
            for b in range(nm):
                pp = PairParams()
                pp.E_star = float(pa["E_star"][a, b])
                pp.G_star = float(pa["G_star"][a, b])
                pp.beta = float(pa["beta"][a, b])
                pp.clip = int(builder.normal_force == "clipped")
                pp.mu_s = float(pa["mu_s"][a, b])
                pp.mu_r = float(pa["mu_r"][a, b])
                table.append(pp)
        self.material_count = nm
        self.pair_params = wp.array(table, dtype=PairParams, device=d)
        self.pair_numpy = pa

    # -------------------------------------------------------------------------
    def wall_index(self, name: str) -> int:
        """Index of the wall called ``name`` (ConfigError listing the known walls if none)."""
        for k, w in enumerate(self.walls):
            if w.name == name:
                return k
        raise ConfigError("wall", name, f"unknown wall; known: {[w.name for w in self.walls]}")

    def set_wall_vertices(self, index: int, vertices):
        """Replace a wall's mesh vertices (same topology) and refit its BVH [m]."""
        mesh = self._meshes[index]
        mesh.points.assign(wp.array(np.asarray(vertices, np.float32), dtype=wp.vec3, device=self.device))
        mesh.refit()
        self._set_plate(index, vertices, self.walls[index].triangles)

    def _set_plate(self, index, vertices, triangles, upload=True):
        """Wall ``index``'s parallelogram fields of wall_data (Walls.plate*), from its float32 mesh points:
        the same face as the mesh's triangles (geometry.parallelogram), or plate = 0."""
        from .geometry import parallelogram
        quad = parallelogram(np.asarray(vertices, np.float32).astype(np.float64), triangles)
        self._plate_flag[index] = quad is not None
        if quad is not None:
            c, u, v = quad
            n = np.cross(u, v)
            n /= np.linalg.norm(n)
            du, dv = np.cross(v, n), np.cross(n, u)
            self._plates[index] = [c, du / np.dot(u, du), dv / np.dot(v, dv), n]
        else:
            self._plates[index] = 0.0
        if upload:
            self._upload_plates()

    def _upload_plates(self):
        wd = self.wall_data
        wd.plate.assign(self._plate_flag)
        for k, name in enumerate(("plate_origin", "plate_du", "plate_dv", "plate_normal")):
            getattr(wd, name).assign(wp.array(self._plates[:, k], dtype=wp.vec3d, device=self.device))

    def particles_inside_walls(self, x) -> dict:
        """Ids of the particles whose centres x [m], shape [N, 3], lie inside a closed wall.

        A wall is one convex body (one closest-point contact): a particle
        whose centre has crossed into a thin closed wall (a 5 mm board, 4 mm
        particles) feels a normal that flips at the mid-plane and chatters
        for ever.  Tested against the convex hull of each wall's current
        vertices at its current offset (plates, which enclose no volume, are
        skipped).  Returns {wall name: ids} for the walls that hold any.
        """
        from scipy.spatial import Delaunay, QhullError
        x = np.asarray(x, float).reshape(-1, 3)
        offsets = self.wall_data.offset.numpy().astype(float) if self.walls else np.zeros((0, 3))
        out = {}
        for k, w in enumerate(self.walls):
            v = self._meshes[k].points.numpy().astype(float)
            if np.linalg.matrix_rank(v - v.mean(0), tol=1e-9) < 3:
                continue
            try:
                hull = Delaunay(v)
            except QhullError:
                continue
            ids = np.nonzero(hull.find_simplex(x - offsets[k]) >= 0)[0]
            if len(ids):
                out[w.name] = ids
        return out

    def rayleigh_time_step(self) -> float:
        """Smallest Rayleigh time step over the particles [s]."""
        mats = self.material_table.materials
        best = math.inf
        for mid in np.unique(self.material_np):
            m = mats[mid]
            r = self.radius_np[self.material_np == mid].min()
            best = min(best, rayleigh_time_step(r, m.density, m.shear_modulus, m.poisson_ratio))
        return best

    def state(self) -> "State":
        """A fresh State of this model: the initial positions and velocities, everything else zero."""
        return State(self)

    # the caller's numbering (finalize's order) ----------------------------------------------------------------
    def to_caller(self, values):
        """A per-particle array in the solver's rows (shape [N, ...]) in the caller's ids: row i is the
        particle add_particles gave id i.  A copy; the same array where the model was not renumbered."""
        values = np.asarray(values)
        self._check_rows(values, "to_caller")
        return values[self.solver_index] if self.renumbered else values.copy()

    def to_solver(self, values):
        """A per-particle array in the caller's ids (shape [N, ...]) in the solver's rows (to_caller's inverse):
        what a kernel's array or a per-particle argument (Bonds.form's contact_radius) takes."""
        values = np.asarray(values)
        self._check_rows(values, "to_solver")
        return values[self.particle_id] if self.renumbered else values.copy()

    def _check_rows(self, values, what):
        if values.ndim == 0 or len(values) != self.particle_count:
            raise ConfigError(f"Model.{what}", f"shape {values.shape}",
                              f"one row per particle, shape [{self.particle_count}, ...]")


class State:
    """Per-particle quantities that change every step (all shape [N], in the solver's rows: row k is the
    caller's particle ``particle_id[k]``; ``read`` / ``write`` take the caller's ids)."""

    def __init__(self, model: Model):
        d = model.device
        n = model.particle_count
        self.x = wp.array(model.initial_positions, dtype=wp.vec3, device=d)
        """Position [m], shape [N]."""
        self.v = wp.array(model.initial_velocities, dtype=wp.vec3, device=d)
        """Velocity [m/s], shape [N]."""
        self.omega = wp.zeros(n, dtype=wp.vec3, device=d)
        """Angular velocity [rad/s], shape [N]."""
        self.x_comp = wp.zeros(n, dtype=wp.vec3, device=d)
        """Kahan compensation of x (low-order bits not yet added) [m], shape [N]."""
        self.v_comp = wp.zeros(n, dtype=wp.vec3, device=d)
        """Kahan compensation of v [m/s], shape [N]."""
        self.f = wp.zeros(n, dtype=wp.vec3, device=d)
        """Total force of the last step [N], shape [N]."""
        self.torque = wp.zeros(n, dtype=wp.vec3, device=d)
        """Contact and bond torque of the last step (rolling friction excluded) [N m], shape [N]."""
        self.rolling = wp.zeros(n, dtype=float, device=d)
        """Summed rolling-friction torque magnitude of the last step [N m], shape [N]."""
        self.load = wp.zeros(n, dtype=float, device=d)
        """Sum of the magnitudes of the particle's contact and bond forces, last step [N], shape [N]; 0 after a
        step with Solver.contact_load off (a run sums it only for its snapshots)."""
        self.f_ext = wp.zeros(n, dtype=wp.vec3, device=d)
        """External force applied every step (user load) [N], shape [N]."""
        self.time = wp.zeros(1, dtype=wp.float64, device=d)
        """Simulated time [s], shape [1]."""
        self.step_count = 0
        """Steps taken (host counter)."""
        self.walls = model.wall_data
        """The model's walls, whose ``offset`` [m] and ``velocity`` [m/s] (shape [W]) are state for a free wall
        (Motion kind "free"): checkpoints carry them, ``clear_motion`` zeroes the velocities."""
        self.particle_id = model.particle_id
        """The caller's id of each row, shape [N] int64 (Model.particle_id, the same array): the per-particle
        fields above are in the solver's rows; ``read`` and ``write`` take the caller's ids."""
        self.solver_index = model.solver_index
        """The row of each caller id, shape [N] int64 (Model.solver_index, the same array)."""
        self.renumbered = model.renumbered
        """Whether the rows differ from the caller's ids (Model.renumbered)."""

    FIELDS = ("x", "v", "omega", "x_comp", "v_comp", "f", "torque", "rolling", "load", "f_ext")
    """The per-particle fields read and write take by name."""

    def read(self, name: str) -> np.ndarray:
        """Field ``name`` (one of FIELDS) as a host array in the caller's ids: row i is the particle
        add_particles gave id i (shape [N, 3] or [N]; the field's unit).  A copy, renumbered or not (on the CPU
        ``wp.array.numpy()`` is a view of the state itself)."""
        a = self._field(name).numpy()
        return a[self.solver_index] if self.renumbered else a.copy()

    def write(self, name: str, values) -> None:
        """Set field ``name`` (one of FIELDS) from ``values`` in the caller's ids (shape [N, 3] or [N], the
        field's unit): e.g. a user load, ``state.write("f_ext", forces)``."""
        arr = self._field(name)
        values = np.asarray(values, dtype=np.float32)
        shape = (arr.shape[0], 3) if arr.dtype == wp.vec3 else (arr.shape[0],)
        if values.shape != shape:
            raise ConfigError(f"State.write({name!r})", f"shape {values.shape}", f"shape {list(shape)}")
        arr.assign(values[self.particle_id] if self.renumbered else values)

    def _field(self, name):
        if name not in self.FIELDS:
            raise ConfigError("State field", name, "one of " + ", ".join(self.FIELDS))
        return getattr(self, name)

    @property
    def t(self) -> float:
        """Simulated time [s] (read from the device)."""
        return float(self.time.numpy()[0])

    def kinetic_energy(self, model: Model) -> float:
        """Translational + rotational kinetic energy [J] of the free particles."""
        m = model.mass_np
        free = ~model.fixed_np
        v = self.v.numpy()
        w = self.omega.numpy()
        inertia = 0.4 * m * model.radius_np**2
        return float(0.5 * np.sum((m * (v**2).sum(1))[free]) + 0.5 * np.sum((inertia * (w**2).sum(1))[free]))

    def clear_motion(self):
        """Zero velocities and angular velocities (the "0-moment" state), the free walls' too."""
        self.v.zero_()
        self.omega.zero_()
        self.walls.velocity.zero_()
        self.v_comp.zero_()
