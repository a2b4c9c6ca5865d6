"""Shared data of the step kernels: the structs they take (particles, walls, neighbour list, bonds, probes),
the motion codes and the named-argument launcher."""
import contextlib
import ctypes
import functools
import threading

import warp as wp

wp.set_module_options({"enable_backward": False})  # no adjoints: the cold compile is ~5x faster

_CPU_FLAGS = "-march=native" if wp.config.cpu_compiler_flags is None else wp.config.cpu_compiler_flags
STEP_MODULE_OPTIONS = {"enable_backward": False, "optimization_level": 3,
                       "cpu_compiler_flags": _CPU_FLAGS + " -ffp-contract=fast"}
"""Module options of the step's kernels (forces, bonds, integration): no adjoints; on the CPU LLVM's -O3
(Warp's CPU default is -O2; CUDA's is -O3 already) and products and sums contracted into fused multiply-adds
(``-ffp-contract=fast`` added to Warp's flags as they are at import; CUDA's compiler contracts by default).

-O3: the same bits as -O2 and the same cold compile time; the serial step 1.02-1.03x (BENCHMARKS.md, 'LLVM -O3
for the step's kernels').  Contraction: each fused product rounds once instead of twice, so the bits differ
from the plain code; the serial step 1.05x at 25 k, 1.06x at 100 k (BENCHMARKS.md, 'Fused multiply-adds').
Which products the compiler fuses depends on every use of them, so code one variant of the force kernel
adds (the probes' sums, the contact loads) must not reuse a product the physics fuses, or that variant's
particles part from the others' at float32 rounding: the probes' levers multiply the outer product after it
(kernels.forces), and tests/test_launch.py (probes), tests/test_threads.py and tests/test_runner.py (contact
loads) hold the variants to the same bits."""

MOTION_FIXED = wp.constant(0)
MOTION_SINE = wp.constant(1)
MOTION_VELOCITY = wp.constant(2)
MOTION_FREE = wp.constant(3)


def launch_dim(n: int, chunk: int) -> int:
    """Launch dimension for ``n`` work items of ``chunk`` items a thread (the last thread takes the rest)."""
    return (n + chunk - 1) // chunk


def launch(kernel, dim: int, device, **named):
    """wp.launch with the kernel's arguments by name: every parameter must be given, none other; two
    arguments of one type cannot be swapped unnoticed (as they can in a positional list)."""
    names = [a.label for a in kernel.adj.args]
    missing = [n for n in names if n not in named]
    extra = [n for n in named if n not in names]
    if missing or extra:
        raise TypeError(f"{kernel.key}: missing arguments {missing}, unknown arguments {extra}")
    into = getattr(_recording, "into", None)
    if into is not None:  # recorded, not run: wp.Launch keeps the packed arguments (and the arrays alive)
        cmd = wp.launch(kernel, dim=dim, inputs=[named[n] for n in names], device=device, record_cmd=True)
        if cmd is not None:  # None: an empty launch (dim 0), which does nothing
            into.append(cmd)
        return
    wp.launch(kernel, dim=dim, inputs=[named[n] for n in names], device=device)


_recording = threading.local()


@contextlib.contextmanager
def recording():
    """Within the block, :func:`launch` (every launcher's) records its launch instead of running it: yields the
    list of ``wp.Launch`` objects, in call order, that ``cmd.launch()`` (or :func:`replays`' callables) replays
    later: arrays by their memory, scalars by their value at recording, a struct by its fields at each
    ``cmd.launch()`` (at packing, for :func:`replays`; the launchers make each launch's Schedule afresh, so
    its values stay the recording's) -- the threaded CPU step's replacement for a captured graph, each replay ~1 us of Python by :func:`replays`
    (~13 us by ``cmd.launch()``) instead of ~116 us packing the force kernel's arguments (and holding the GIL)
    again.  Per thread; blocks nest."""
    prev = getattr(_recording, "into", None)
    _recording.into = []
    try:
        yield _recording.into
    finally:
        _recording.into = prev


@functools.lru_cache(maxsize=None)
def _argument_block(fields: tuple):
    """The ctypes structure of a CPU kernel's packed arguments, ``fields`` ((name, ctypes type), ...) in the
    kernel's order (what Warp's CPU ``invoke`` builds and caches per kernel)."""
    return type("ArgsStruct", (ctypes.Structure,), {"_fields_": list(fields)})


PACKED_REPLAYS = True
"""False: :func:`replays` gives each launch's own ``cmd.launch`` (benchmarks/profile_step.py times each launch
of the threaded step through it)."""


def replays(cmds) -> list:
    """Zero-argument callables that run the recorded launches ``cmds`` (:func:`recording`) in order.  A CPU
    kernel's launch calls its compiled entry point with an argument block packed here, once: ``cmd.launch()``
    fills a fresh block field by field on every call (Warp's CPU ``invoke``, ~11 us of Python holding the GIL
    for the force kernel's 17 arguments), the packed block ~1 us; the same arguments, so the same bits.  The
    arguments are those of the moment of packing: arrays by their memory, scalars and structs by value (a
    struct's field changed after ``replays`` is not seen, where ``cmd.launch()`` would read it; the threaded
    step packs right after recording and records afresh when anything recorded changes).  Not for launches
    made inside a CPU graph capture (the threaded step, their one user, runs uncaptured); any launch but a
    plain CPU forward one (CUDA, a tiled launch) replays as ``cmd.launch``."""
    out = []
    for c in cmds:
        call = c.launch
        if PACKED_REPLAYS and c.device.is_cpu and not c.adjoint and c.block_dim <= 1:
            params = c.params
            fields = tuple((a.label, type(params[1 + k])) for k, a in enumerate(c.kernel.adj.args))
            block = _argument_block(fields)()
            for k, (name, _t) in enumerate(fields):
                setattr(block, name, params[1 + k])

            def call(forward=c.hooks.forward, bounds=ctypes.byref(params[0]), block=ctypes.byref(block), held=c):
                forward(bounds, block)  # (held: the launch, and with it its arrays, lives as long as this)
        out.append(call)
    return out


@wp.struct
class Particles:
    """The particles' fixed properties (Model's arrays, the solver's rows)."""
    radius: wp.array(dtype=float)
    """Radius [m], shape [N]."""
    mass: wp.array(dtype=float)
    """Mass [kg], shape [N]."""
    inv_mass: wp.array(dtype=float)
    """1/mass [1/kg], shape [N]; 0 for kinematic (fixed) particles."""
    inv_inertia: wp.array(dtype=float)
    """1/(2/5 m R^2) [1/(kg m^2)], shape [N]; 0 for kinematic particles."""
    material: wp.array(dtype=int)
    """Material id, shape [N]."""


@wp.struct
class Bodies:
    """The particles' state a force kernel reads (State's arrays, the solver's rows)."""
    x: wp.array(dtype=wp.vec3)
    """Position [m], shape [N]."""
    x_comp: wp.array(dtype=wp.vec3)
    """Kahan compensation of x [m], shape [N] (the wall contacts' float64 position x + x_comp)."""
    v: wp.array(dtype=wp.vec3)
    """Velocity [m/s], shape [N]."""
    omega: wp.array(dtype=wp.vec3)
    """Angular velocity [rad/s], shape [N]."""
    f_ext: wp.array(dtype=wp.vec3)
    """External force [N], shape [N]."""


@wp.struct
class Sums:
    """The per-particle sums a force kernel writes (State's arrays)."""
    f: wp.array(dtype=wp.vec3)
    """Total force [N], shape [N]."""
    torque: wp.array(dtype=wp.vec3)
    """Contact and bond torque [N m], shape [N]."""
    rolling: wp.array(dtype=float)
    """Rolling-friction torque magnitude [N m], shape [N]."""
    load: wp.array(dtype=float)
    """Contact and bond force magnitudes [N], shape [N]."""


@wp.struct
class Schedule:
    """Which particles a launch visits: work items offset .. n_items - 1, ``chunk`` consecutive items a
    thread; item t is particle t, or order[t] in the slab layout (half = 2)."""
    order: wp.array(dtype=int)
    """Particle of each work item (the slab layout's work order), shape [>= n_items]."""
    slab: wp.array(dtype=int)
    """Slab of each particle (its walls' and probes' sums row), shape [N]."""
    n_items: int
    """End of the work items [-]."""
    offset: int
    """First work item [-]."""
    chunk: int
    """Work items a thread [-]."""


def bodies(state) -> Bodies:
    """The Bodies view of ``state`` (a dem_warp.model.State), kept on it while its arrays stay the same ones
    (held, so compared by identity)."""
    key = (state.x, state.x_comp, state.v, state.omega, state.f_ext)
    hit = getattr(state, "_bodies", None)
    if hit is None or any(a is not b for a, b in zip(hit[0], key)):
        b = Bodies()
        b.x, b.x_comp, b.v, b.omega, b.f_ext = state.x, state.x_comp, state.v, state.omega, state.f_ext
        hit = (key, b)
        state._bodies = hit
    return hit[1]


def sums(state) -> Sums:
    """The Sums view of ``state``, kept on it while its arrays stay the same."""
    key = (state.f, state.torque, state.rolling, state.load)
    hit = getattr(state, "_sums", None)
    if hit is None or any(a is not b for a, b in zip(hit[0], key)):
        s = Sums()
        s.f, s.torque, s.rolling, s.load = state.f, state.torque, state.rolling, state.load
        hit = (key, s)
        state._sums = hit
    return hit[1]


def schedule(order, slab, n_items: int, offset: int, chunk: int) -> Schedule:
    """A Schedule of these values (a fresh struct: launches record it by value)."""
    s = Schedule()
    s.order, s.slab, s.n_items, s.offset, s.chunk = order, slab, int(n_items), int(offset), int(chunk)
    return s


@wp.struct
class Walls:
    """The triangle-mesh walls: meshes, plates, motion and the force sums the contacts add to."""
    count: int
    mesh: wp.array(dtype=wp.uint64)
    """wp.Mesh ids, shape [W]."""
    plate: wp.array(dtype=int)
    """1 where the wall's mesh is one flat parallelogram (geometry.parallelogram): a contact whose foot lies
    on the face then takes the face's plane directly, the mesh query only off it; 0 else; shape [W]."""
    plate_origin: wp.array(dtype=wp.vec3d)
    """The parallelogram's corner c in the wall's mesh frame [m], shape [W] (zero where plate is 0)."""
    plate_du: wp.array(dtype=wp.vec3d)
    """Dual edge vector [1/m]: s = (p - c) . du is the face coordinate of p along u (0 to 1 on the face),
    shape [W]."""
    plate_dv: wp.array(dtype=wp.vec3d)
    """Dual edge vector [1/m]: t = (p - c) . dv, the face coordinate along v, shape [W]."""
    plate_normal: wp.array(dtype=wp.vec3d)
    """Unit normal u x v / |u x v| of the parallelogram [-], shape [W]."""
    material: wp.array(dtype=int)
    """Material id, shape [W]."""
    motion: wp.array(dtype=int)
    """MOTION_* kind, shape [W]."""
    motion_vector: wp.array(dtype=wp.vec3)
    """Sine: amplitude vector A*dir [m]; velocity: velocity [m/s]; shape [W]."""
    frequency: wp.array(dtype=float)
    """Sine frequency f [Hz], shape [W]."""
    phase: wp.array(dtype=float)
    """Sine phase phi [rad], shape [W]."""
    start_time: wp.array(dtype=float)
    """Time the motion starts [s], shape [W]."""
    inv_mass: wp.array(dtype=float)
    """Free walls: 1/mass [1/kg]; 0 for every prescribed motion; shape [W]."""
    offset: wp.array(dtype=wp.vec3)
    """Current translation of the wall from its mesh frame [m], shape [W]."""
    velocity: wp.array(dtype=wp.vec3)
    """Current wall velocity [m/s], shape [W]."""
    sense_normal: wp.array(dtype=wp.vec3)
    """Outward normal of the sensing face (zero vector: none), shape [W]."""
    force: wp.array(dtype=wp.vec3)
    """Total force of the particles on the wall this step [N], shape [W]."""
    torque: wp.array(dtype=wp.vec3)
    """Total torque on the wall about its frame origin this step [N m], shape [W]."""
    impulse: wp.array(dtype=wp.vec3)
    """Integral of ``force`` since the last sample [N s], shape [W]."""
    face_impulse: wp.array(dtype=float)
    """Integral of the sensing face's normal force since the last sample [N s], shape [W]."""


WALL_SUMS = ("force", "torque", "impulse", "face_impulse")
"""The fields of :class:`Walls` the force kernel adds into (a threaded step gives each slice or slab its own)."""


def walls_with_sums(walls, sums):
    """A copy of the :class:`Walls` struct ``walls`` whose WALL_SUMS fields are ``sums[name]``."""
    w = Walls()
    for name in Walls.vars:
        setattr(w, name, sums[name] if name in WALL_SUMS else getattr(walls, name))
    return w


@wp.struct
class NeighborList:
    """The Verlet neighbour list: up to K slots a particle, each a neighbour id and the contact's tangential
    displacement; padded (K slots a particle, particle- or slot-major) or compact (each particle's used slots
    right after the previous particle's: the CPU's, so that a sweep of the list reads no unused slot).  A
    row holds the pairs touching at its build first, then those within the skin only
    (kernels.neighbors.build_neighbors_kernel)."""
    capacity: int
    """Slots per particle K (at most K neighbours a particle) [-]."""
    stride_i: int
    """Padded: slot k of particle i is at i*stride_i + k*stride_k: (K, 1) particle-major (each particle's
    slots together), (1, N) slot-major (CUDA: consecutive threads read consecutive words)."""
    stride_k: int
    compact: int
    """1: slot k of particle i is at start[i] + k (start the running sum of the counts); 0: padded [-]."""
    start: wp.array(dtype=int)
    """Compact: each particle's first slot, start[i + 1] = start[i] + count[i], shape [N + 1] (padded: [1],
    unused)."""
    count: wp.array(dtype=int)
    """Neighbours of each particle, shape [N]."""
    index: wp.array(dtype=int)
    """Neighbour ids, shape [N*K] (see stride_i; compact: the first start[N] used)."""
    shear: wp.array(dtype=wp.vec3)
    """Tangential displacement xi of each contact [m], shape [N*K]."""


@wp.func
def nbr_row(nl: NeighborList, i: int):
    """Index of particle i's first slot in a NeighborList's index and shear arrays (slot k at
    nbr_row + k * stride_k: a loop over i's slots takes the layout's branch once)."""
    if nl.compact != 0:
        return nl.start[i]
    return i * nl.stride_i


@wp.func
def nbr_slot(nl: NeighborList, i: int, k: int):
    """Index of slot k of particle i in a NeighborList's index and shear arrays."""
    return nbr_row(nl, i) + k * nl.stride_k


@wp.struct
class BondList:
    """The parallel bonds: their particles, forces and moments, intact flags and the CSR index of each particle's
    bonds."""
    count: int
    i: wp.array(dtype=int)
    """First particle of each bond, shape [B]."""
    j: wp.array(dtype=int)
    """Second particle of each bond, shape [B]."""
    fn: wp.array(dtype=float)
    """Normal bond force, compression positive [N], shape [B]."""
    ft: wp.array(dtype=wp.vec3)
    """Shear bond force on i [N], shape [B]."""
    mn: wp.array(dtype=float)
    """Twisting moment on i about n [N m], shape [B]."""
    mt: wp.array(dtype=wp.vec3)
    """Bending moment on i [N m], shape [B]."""
    active: wp.array(dtype=int)
    """1 while intact, 0 once broken, shape [B]."""
    force_i: wp.array(dtype=wp.vec3)
    """Total bond force on i this step [N], shape [B] (on j: -force_i)."""
    torque_i: wp.array(dtype=wp.vec3)
    """Bond torque on i this step [N m], shape [B]."""
    torque_j: wp.array(dtype=wp.vec3)
    """Bond torque on j this step [N m], shape [B]."""
    particle_start: wp.array(dtype=int)
    """CSR start of each particle's bond entries, shape [N+1]."""
    particle_entry: wp.array(dtype=int)
    """CSR entries 2*bond + side (side 0: particle is i, 1: particle is j), shape [2B]."""
    broken_count: wp.array(dtype=int)
    """Bonds broken so far, shape [1]."""


@wp.struct
class Probes:
    """The non-intrusive probes: spherical volumes whose particles' contact moments are summed (stress)."""
    count: int
    center: wp.array(dtype=wp.vec3)
    """Probe centres [m], shape [P]."""
    radius: float
    """Radius of the spherical measurement volume [m]."""
    particle_probe: wp.array(dtype=int)
    """Probe that holds each particle's centre (-1: none), shape [N]."""
    moment_impulse: wp.array(dtype=wp.mat33)
    """Integral over time of sum_p sum_c (lever n) (x) F [N m s], shape [P]."""
