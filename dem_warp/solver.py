"""The Solver (the contact search, Contacts, is dem_warp.contacts; the bonds, Bonds, dem_warp.bonds).

    solver = Solver(model, dt=4e-5)
    contacts = solver.contacts(state)          # builds the first list
    for _ in range(steps):
        solver.step(state, contacts, bonds)     # in place

The neighbour list is rebuilt whenever a particle has moved more than half
the skin since the last build (checked on the device each step); a build that
finds more neighbours than the capacity grows it and builds again, so no
contact is ever dropped.  Tangential history is carried across rebuilds by
matching each particle's old and new neighbour ids.
"""
from __future__ import annotations

import warnings

import numpy as np
import warp as wp

from . import kernels as K
from .broadphase import DEFAULT_SKIN
from .contacts import Contacts
from .errors import ConfigError, check_range
from .bonds import Bonds, bond_time_step_bound, unstable_dt_warning
from .laws.bond import make_bond_params
from .model import Model, State
from .serial_step import SerialStep
from .threaded import SlabStep

AUTO_THREADS_MIN_PARTICLES = 10_000
"""Solver(threads="auto"): beds of at least this many particles step on every core; smaller ones serially
(on 2 cores, 2026-12-17: 1.2x the serial step at 10 000, 1.0-1.2x at 5 000; BENCHMARKS.md)."""


def auto_threads(model: Model) -> int | None:
    """The threads "auto" gives ``model``: None (the serial step) on CUDA and below
    AUTO_THREADS_MIN_PARTICLES; else the cores this process may use, or $DEM_WARP_CORES when set (the
    sweep's worker processes share a machine's cores that way).  A bed stepped in threads gets the same
    bits on any number of cores (the slab layout), so a run's numbers depend on its size, not the machine."""
    import os
    if model.device.is_cuda or model.particle_count < AUTO_THREADS_MIN_PARTICLES:
        return None
    env = os.environ.get("DEM_WARP_CORES", "").strip()
    if env:
        if not env.isdigit() or int(env) < 1:
            from .errors import ConfigError
            raise ConfigError("DEM_WARP_CORES", env, "a whole number of cores >= 1 (or unset: the cores this "
                              "process may use)")
        return int(env)
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


class Solver:
    """Explicit DEM step: wall kinematics, bonds, forces, integration, rebuild check.

    dt [s]: time step; must not exceed the Rayleigh time step of the
    particles (and, with bonds, the bond's oscillation bound).
    skin [m]: Verlet skin (default broadphase.DEFAULT_SKIN = 0.4 x the largest radius).
    damping: Cundall local damping for quasi-static relaxation (0 = none).
    """

    def __init__(self, model: Model, dt: float | None = None, *, rayleigh_fraction: float | None = None,
                 skin: float | None = None, damping: float = 0.0, neighbor_capacity: int = 16, probes=None,
                 graph: bool | None = None, threads: int | str | None = None, layout: str = "slab",
                 force_options: K.ForceOptions | None = None):
        self.model = model
        self.force_options = force_options if force_options is not None else K.options_from_environment()
        """How CUDA compiles the force kernel (kernels.forces.ForceOptions: launch bounds, a plate by its plane);
        default: the measured fastest, with the environment's overrides (options_from_environment).  No
        effect on the CPU or on results."""
        dt_r = model.rayleigh_time_step()
        if dt is None:
            if rayleigh_fraction is None:
                raise ConfigError("dt", None, "give dt [s] or rayleigh_fraction (e.g. 0.2)")
            check_range("rayleigh_fraction", rayleigh_fraction, 0.0, 1.0, lo_open=True)
            dt = rayleigh_fraction * dt_r
        check_range("dt", dt, 0.0, lo_open=True)
        if dt > dt_r:
            raise ConfigError("dt", dt, f"must not exceed the Rayleigh time step {dt_r:.4g} s of these particles")
        self.dt = float(dt)
        self.skin = DEFAULT_SKIN * model.radius_max if skin is None else check_range("skin", skin, 0.0, lo_open=True)
        self.damping = check_range("damping", damping, 0.0, 1.0, hi_open=True)
        self.neighbor_capacity = int(neighbor_capacity)
        self.probes = probes if probes is not None else _no_probes(model.device)
        # work items per thread: 1 on CUDA; on the CPU a chunk amortises the
        # per-thread copy of the kernel arguments that Warp's CPU backend makes
        self.chunk = 1 if model.device.is_cuda else 256
        # neighbour-list layout: full (gather) on CUDA, half (each pair once) on the CPU
        self.half = 0 if model.device.is_cuda else 1
        # slot storage: slot-major on CUDA (coalesced), particle-major on the CPU (each particle's slots together)
        self.slot_major = bool(model.device.is_cuda)
        self.compact = None
        """The neighbour list compact (True), padded (False) or, None, the default: compact on the CPU with
        particle-major slots from contacts.COMPACT_MIN particles (Contacts.compact)."""
        self._no_bonds = Bonds(model, np.zeros((0, 2)), make_bond_params(1, 1, 1, 1, 1))
        self.contact_while_bonded = True
        """Hertz-Mindlin acts between overlapping bonded particles too (the study's model); False: only
        once their bond has broken (the pair's tangential history then starts from zero)."""
        self.contact_load = True
        """Each step sums every particle's contact load, state.load (the magnitudes of its contact and bond
        forces [N]); False: the step skips that sum (state.load then reads 0) -- it changes no motion; a run
        (dem_warp.runner) turns it on only for the step before a snapshot, the one reader, and the
        preparation (dem_warp.factory) leaves it off."""
        self.graph = True if graph is None else bool(graph)
        """advance() replays its steps as captured graphs of graph_unit steps (default on; on CUDA it
        removes the per-step host synchronisation, on the CPU the per-launch Python overhead)."""
        self.graph_unit = 20
        """Steps per captured graph [-] (graphs are launched back to back; larger saves launches, costs memory)."""
        self._graphs = {}
        self._steps_dev = wp.zeros(1, dtype=int, device=model.device)
        self._no_halt = wp.zeros(1, dtype=int, device=model.device)
        self.threads = None
        """CPU threads of a step (None: the serial step); ``threads=N`` steps in the slab layout of
        dem_warp.threaded (bit-identical for any N)."""
        self.step_strategy = SerialStep()
        """What launches a step: serial_step.SerialStep (one launch a stage; CUDA, and the CPU without threads)
        or the slab step (threads)."""
        self.layout = None
        """"slab" with threads (the one threaded layout), else None."""
        if threads == "auto":
            threads = auto_threads(model)
        elif threads == 0:
            threads = None  # 0: the serial step, as None
        if layout != "slab":
            raise ConfigError("layout", layout, '"slab" (the one threaded layout; "full" and "half" were removed on '
                              '2026-12-23: the slab layout was the fastest, BENCHMARKS.md)')
        if threads is not None:
            self.step_strategy = SlabStep(model, threads)
            self.threads, self.layout, self.half, self.graph = self.slab_step.threads, "slab", 2, False

    @property
    def slab_step(self) -> SlabStep | None:
        """The threaded CPU step (threaded.SlabStep) when ``threads`` was given, else None."""
        return self.step_strategy if isinstance(self.step_strategy, SlabStep) else None

    def bond_time_step_bound(self, bonds: "Bonds") -> float:
        """Largest stable dt for these bonds [s] (Gershgorin bounds, symplectic Euler).

        Symplectic Euler is stable for omega dt < 2.  For a particle with z
        bonds, omega^2 <= 2 z k / m for translation (k = max(S_n, S_t) A) and
        omega^2 <= 2 z (S_t A l^2 + S_n J/2) / I for rotation (l: lever of the
        bond's shear force, about the particle radius; I = 2/5 m R^2), with z
        the largest bond count of any particle.  In a bonded lattice
        (tests/test_bonds.py) the rotational bound is sharp: just above it a
        mode rings without decay.
        """
        m = self.model
        z = int(np.bincount(bonds.pairs.ravel(), minlength=m.particle_count).max())
        return bond_time_step_bound(bonds.params, m.mass_np, m.radius_np, z), z

    def check_bonds(self, bonds: "Bonds", *, allow: bool = False, log=None):
        """Raise ConfigError when dt exceeds :meth:`bond_time_step_bound`; with ``allow`` (a run above the bound
        on purpose: the scene's time.allow_unstable_dt) say so through ``log`` instead."""
        if bonds is None or bonds.count == 0:
            return
        bound, z = self.bond_time_step_bound(bonds)
        if self.dt > bound:
            if allow:
                (log or print)(unstable_dt_warning(self.dt, bound, z))
                return
            raise ConfigError("dt", self.dt, f"must not exceed {bound:.4g} s, the stability bound of these bonds "
                              f"(z = {z} bonds on one particle; see Solver.bond_time_step_bound)")

    def contacts(self, state: State) -> Contacts:
        """A Contacts for ``state`` in this solver's layout (skin, capacity, half list, slots), its list built."""
        c = Contacts(self.model, self.skin, capacity=self.neighbor_capacity, half=self.half, slot_major=self.slot_major,
                     chunk=self.chunk, compact=self.compact)
        self.rebuild(state, c)
        return c

    def rebuild(self, state: State, c: Contacts):
        """Rebuild the neighbour list now (grows capacity on overflow): Contacts.rebuild, on the step's
        threads when it has them (the same list)."""
        if self.slab_step is not None:
            c.rebuild(state, self.probes, pool=self.slab_step.pool, threads=self.threads)
        else:
            c.rebuild(state, self.probes)

    def step(self, state: State, contacts: Contacts, bonds: Bonds | None = None):
        """Advance ``state`` by one dt, in place (one host synchronisation: the rebuild check)."""
        b = self._bonds_or_empty(bonds)
        self._launch_step(state, contacts, b, self._no_halt)
        state.step_count += 1
        wp.capture_if(contacts.rebuild_flag, on_true=lambda: self.rebuild(state, contacts))

    def advance(self, state: State, contacts: Contacts, bonds: Bonds | None = None, steps: int = 1):
        """Advance ``state`` by ``steps`` steps, in place; the same result as
        calling :meth:`step` that often.

        The threaded CPU step (``threads``) runs them by SlabStep.advance: its
        recorded launches looked up once between rebuilds.  With
        ``self.graph`` (the default elsewhere) the steps run as captured graphs of
        ``graph_unit`` steps -- each step's rebuild check a conditional node
        -- launched back to back (plus one graph for the remainder): no host
        synchronisation inside the block, one after it.  A rebuild inside a
        graph that overflows the list's capacity sets ``contacts.halt``; the
        remaining steps then do nothing, and the host grows the list and
        carries on, so no contact is dropped.
        """
        steps = int(steps)
        if not self.graph or steps < 1:
            if self.slab_step is not None and steps > 0:  # the threaded step: its plan looked up once a build
                b = self._bonds_or_empty(bonds)
                self.slab_step.advance(self, state, contacts, b, steps, self._no_halt, self._steps_dev,
                                       rebuild=lambda: self.rebuild(state, contacts))
                return
            for _ in range(steps):
                self.step(state, contacts, bonds)
            return
        while steps > 0:
            unit = min(steps, self.graph_unit)
            reps, rest = divmod(steps, unit)
            g = self._graph(state, contacts, bonds, unit)
            g_rest = self._graph(state, contacts, bonds, rest) if rest and g is not None else None
            if g is None or (rest and g_rest is None):
                return self.advance(state, contacts, bonds, steps)
            self._steps_dev.zero_()
            try:
                for _ in range(reps):
                    wp.capture_launch(g)
                if rest:
                    wp.capture_launch(g_rest)
            except RuntimeError as e:  # the driver would not instantiate the graph (first launch): nothing of it ran
                warnings.warn(f"dem_warp: graph launch failed on {self.model.device} ({e}); "
                              "stepping without graphs (Solver.graph = False)", RuntimeWarning, stacklevel=2)
                self.graph = False
                self._graphs.clear()
                done = int(self._steps_dev.numpy()[0])
                state.step_count += done
                return self.advance(state, contacts, bonds, steps - done)
            if int(contacts.halt.numpy()[0]) == 0:
                state.step_count += steps
                return
            done = int(self._steps_dev.numpy()[0])
            state.step_count += done
            steps -= done
            contacts.halt.zero_()
            self.rebuild(state, contacts)  # eager: grows the capacity (the graphs are captured again)

    def _graph(self, state, contacts, bonds, steps):
        b = self._bonds_or_empty(bonds)
        c = contacts
        if c.spare.capacity != c.list.capacity:
            c.spare = c.empty_spare(c.list.capacity)
        key = (id(state), id(c), id(c.list), id(c.spare), id(b), b.count, id(self.probes), self.dt, self.damping,
               c.skin, c.wall_skin, self.contact_while_bonded, self.contact_load)
        hit = self._graphs.get(steps)
        if hit is not None and hit[0] == key:
            return hit[1]
        if len(self._graphs) > 32:
            self._graphs.clear()
        # the step's force kernel is made per configuration, each its own module: load it before the capture
        # (a module loaded inside a capture needs a CUDA 12.3+ driver)
        K.force_variant(self.half, self.probes, int(self.contact_while_bonded or b.count == 0),
                        contact_load=self.contact_load, device=self.model.device,
                        options=self.force_options).module.load(self.model.device)
        try:
            with wp.ScopedCapture(device=self.model.device, force_module_load=False) as cap:
                for _ in range(steps):
                    self._launch_step(state, c, b, c.halt)
                    wp.capture_if(c.rebuild_flag, on_true=lambda: c.rebuild_captured(state, self.probes))
        except Exception as e:  # e.g. a driver without conditional graph nodes (CUDA < 12.4)
            warnings.warn(f"dem_warp: graph capture failed on {self.model.device} ({type(e).__name__}: {e}); "
                          "stepping without graphs (Solver.graph = False)", RuntimeWarning, stacklevel=3)
            self.graph = False
            return None
        self._graphs[steps] = (key, cap.graph)
        return cap.graph

    def _bonds_or_empty(self, bonds):
        """``bonds``, or the solver's empty set where there are none (the step's kernels take a set always)."""
        return bonds if bonds is not None and bonds.count > 0 else self._no_bonds

    def _launch_step(self, state: State, contacts: Contacts, b: Bonds, halt):
        """One step's launches by the Solver's strategy (serial_step.SerialStep or threaded.SlabStep)."""
        return self.step_strategy.launch(self, state, contacts, b, halt, self._steps_dev)


_LOADED = set()


def load_kernels(device, log=print):
    """Load (and on first use compile) the step's kernel modules for ``device`` before a long job starts,
    saying so: a fresh kernel cache compiles for ~15 s on a 2-core CPU and about a minute on a fresh GPU
    machine, which would otherwise look like a hang.  Announced beforehand when the cache holds no build of
    the kernels at all; afterwards whenever loading took more than 2 s."""
    import os
    import time
    from . import broadphase
    dev = wp.get_device(device)
    if dev.alias in _LOADED:
        return
    cache = wp.config.kernel_cache_dir or ""
    try:
        fresh = not any(n.startswith("wp_dem_warp.kernels") for n in os.listdir(cache))
    except OSError:
        fresh = True
    if fresh:
        log(f"kernels: compiling for {dev.alias} (first use; ~15 s on a 2-core CPU, about a minute on a fresh GPU "
            f"machine; cached in {cache or 'the kernel cache'} after)")
    t = time.perf_counter()
    from . import crew
    for mod in (*K.MODULES, broadphase, *((crew,) if dev.is_cpu else ())):  # (the crew's hand-offs: CPU only)
        wp.load_module(mod, device=dev)
    took = time.perf_counter() - t
    if took > 2.0:
        log(f"kernels: ready on {dev.alias} after {took:.1f} s (compiled; cached for the next runs)")
    _LOADED.add(dev.alias)


def _no_probes(device):
    return K.make_probes([], 0.0, 0, device)
