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

import threading
import warnings

import numpy as np
import warp as wp

from . import kernels as K
from .contacts import Contacts
from .crew import Crew
from .errors import ConfigError, check_range
from .bonds import MAX_SLICES, Bonds, bond_time_step_bound, unstable_dt_warning
from .laws.bond import make_bond_params
from .model import Model, State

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
    env = os.environ.get("DEM_WARP_CORES", "")
    if env:
        return max(1, int(env))
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


class Solver:
    """Explicit DEM step: wall kinematics, bonds, forces, integration, rebuild check.

    dt [s]: time step; must not exceed the Rayleigh time step of the
    particles (and, with bonds, the bond's oscillation bound).
    skin [m]: Verlet skin (default 0.4 x the largest radius).
    damping: Cundall local damping for quasi-static relaxation (0 = none).
    """

    def __init__(self, model: Model, dt: float | None = None, *, rayleigh_fraction: float | None = None,
                 skin: float | None = None, damping: float = 0.0, neighbor_capacity: int = 16, probes=None,
                 graph: bool | None = None, threads: int | str | None = None, slices: int = 8, layout: str = "slab",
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
        self.skin = 0.4 * model.radius_max if skin is None else check_range("skin", skin, 0.0, lo_open=True)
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
        """CPU threads of a step (None: Warp's one); see _setup_threads."""
        if threads == "auto":
            threads = auto_threads(model)
        elif threads == 0:
            threads = None  # 0: the serial step, as None
        if threads is not None:
            self._setup_threads(threads, slices, layout)

    def _setup_threads(self, threads, slices, layout="slab"):
        """Threaded CPU steps: the particles (and bonds) are cut into ``slices`` fixed contiguous ranges, and
        each stage of a step (bonds, forces, integration) launches its slices from ``threads`` Python threads
        (Warp's CPU launch releases the GIL).  Race-free by layout: the full neighbour list (each particle
        gathers its own forces; self.half = 0) and bond forces gathered, not added to both ends; the walls' and
        probes' sums, the only shared targets, go to per-slice accumulators summed in slice order after the
        stage.  The slices, not the threads, fix every rounding: any threads <= slices give bit-identical
        results (tests/test_threads.py).  Graphs are off: a step is launched from Python.

        ``layout = "half"``: the half neighbour list (each pair once, the CPU's serial layout, about half the
        pair work of the full list) instead.  A pair's reaction on a particle of the same slice is added
        directly; one on a later slice's particle (the list holds j > i) goes to this slice's reaction
        buffers (slices x N), added to each particle in slice order after the force stage
        (add_reactions_kernel).  Still no two threads write one value, and still bit-identical for any
        threads <= slices.

        ``layout = "slab"``: each pair once and no buffers -- the coloured schedule of :mod:`dem_warp.slabs`
        (the bed in slabs across its longest axis, each thread a run of them, an even slab's work before that of
        the odd ones beside it; every pair's and bond's reactions added directly, the walls' and probes' sums
        one row per slab).  Bit-identical for
        any number of threads (the slabs, fixed by the positions at each build, fix every rounding; ``slices``
        is not used)."""
        from concurrent.futures import ThreadPoolExecutor
        m = self.model
        if m.device.is_cuda:
            raise ConfigError("threads", threads, "a CPU option (on CUDA every particle has its own thread)")
        self.threads = int(check_range("threads", threads, 1))
        if layout not in ("full", "half", "slab"):
            raise ConfigError("layout", layout, '"full" (each particle gathers), "half" (each pair once, '
                              'reaction buffers) or "slab" (each pair once, coloured slabs)')
        if layout != "slab":
            self.slices = int(check_range("slices", slices, self.threads, MAX_SLICES))
        self.layout = layout
        self.half = {"full": 0, "half": 1, "slab": 2}[layout]
        self.graph = False
        self._pool = ThreadPoolExecutor(self.threads, thread_name_prefix="dem_warp-build")
        if layout == "slab":
            self._crew = Crew(self.threads)  # the step's stages: task k always on worker k (dem_warp.crew)
            self._even_done = [threading.Event() for _ in range(self.threads)]  # thread t's even segment has run
            self._slab_key, self._slab_rows, self._plan = None, 0, None
            self.reuse_launches = True
            """The slab step replays its recorded launches until their key changes (_slab_plan); False records
            them afresh every step (what an eager launch packs: tests compare the two bit for bit)."""
            return
        S, d = self.slices, m.device
        nw, npr = max(m.wall_data.count, 1), max(self.probes.count, 1)
        self._acc = self._accumulators((S, nw), (S, npr))
        n = m.particle_count
        self._react = None
        if self.half:  # cross-slice reactions, one row per slice
            self._react = (wp.zeros((S, n), dtype=wp.vec3, device=d), wp.zeros((S, n), dtype=wp.vec3, device=d),
                           wp.zeros((S, n), dtype=float, device=d), wp.zeros((S, n), dtype=float, device=d))
        self._slice_walls, self._slice_probes = [], []
        wd = m.wall_data
        for k in range(S):
            self._slice_walls.append(K.walls_with_sums(wd, {name: self._acc[name][k] for name in K.WALL_SUMS}))
            self._slice_probes.append(self._probes_with_sums(self._acc["moment_impulse"][k]))

    def _accumulators(self, walls_shape, probes_shape) -> dict:
        """The threaded step's own sums, one set per slice or slab row (summed in row order after the step):
        walls' force, torque, impulse [N, N m, N s], face impulse [N s] of shape ``walls_shape``, probes'
        moment impulse [N m s] of ``probes_shape``."""
        d = self.model.device
        out = {name: wp.zeros(walls_shape, dtype=wp.vec3, device=d) for name in ("force", "torque", "impulse")}
        out["face_impulse"] = wp.zeros(walls_shape, dtype=float, device=d)
        out["moment_impulse"] = wp.zeros(probes_shape, dtype=wp.mat33, device=d)
        return out

    def _probes_with_sums(self, moment_impulse):
        """The solver's probes with their moment impulses summed into ``moment_impulse`` instead."""
        p, pr = K.Probes(), self.probes
        p.count, p.center, p.radius, p.particle_probe = pr.count, pr.center, pr.radius, pr.particle_probe
        p.moment_impulse = moment_impulse
        return p

    def _slab_sums(self, rows: int):
        """The slab layout's walls and probes with one row of sums per slab (at least ``rows`` rows)."""
        if rows <= self._slab_rows:
            return
        m = self.model
        rows = max(rows, 2 * self._slab_rows)
        nw, npr = max(m.wall_data.count, 1), max(self.probes.count, 1)
        self._acc = self._accumulators(rows * nw, rows * npr)
        w = K.walls_with_sums(m.wall_data, self._acc)
        self._slab_walls, self._slab_probes, self._slab_rows = w, self._probes_with_sums(self._acc["moment_impulse"]), rows

    def _slab_schedule(self, contacts: Contacts, b: Bonds):
        """The coloured schedule of the last build (dem_warp.slabs), made again after each build."""
        from .slabs import schedule
        key = (id(contacts), contacts._rebuilds_host, id(contacts.list), id(b), b.count)
        if key != self._slab_key:
            sch = schedule(contacts.slab.numpy(), b.pairs if b.count else None, self.threads,
                           contacts.list.count.numpy())
            d = self.model.device
            self._slab = (sch, wp.array(sch.particles, dtype=int, device=d),
                          wp.array(sch.bonds if len(sch.bonds) else np.zeros(1, np.int32), dtype=int, device=d),
                          wp.array(sch.by_slab, dtype=int, device=d))
            self._slab_sums(sch.slab_count)
            self._slab_key = key
        return self._slab

    def _slab_plan(self, state: State, contacts: Contacts, b: Bonds, halt):
        """The slab step's launches, recorded (K.recording) and kept until anything they were recorded with
        changes: a build (a new schedule, the list swapped), the state, bonds, probes, halt flag, dt, damping,
        skins, the contact-while-bonded and contact-load switches.  The recorded arguments are the ones the eager
        launches would pack, so the step's bits are the same; the cache holds the objects of its key, so no id is
        reused."""
        sch, porder, border, sorder = self._slab_schedule(contacts, b)
        key = (self._slab_key, id(state), id(b), b.count, id(self.probes), id(halt), self.dt, self.damping,
               self.contact_while_bonded, self.contact_load, contacts.skin, contacts.wall_skin,
               id(self._slab_walls), id(self._slab_probes), self.threads)
        hit = self._plan
        if hit is not None and hit[0] == key and self.reuse_launches:
            return sch, hit[2]
        m = self.model
        contact_bonded = int(self.contact_while_bonded or b.count == 0)
        plan = {}
        with K.recording() as cmds:
            if m.wall_data.count:
                K.launch_wall_kinematics(state, m, contacts, half_wall_skin=0.5 * contacts.wall_skin, clear_forces=1)
        plan["pre"] = cmds
        plan["tasks"] = []
        for t in range(self.threads):
            per = []
            lo, hi = sch.zero[t]
            with K.recording() as zero:
                if hi > lo:  # the force sums this thread's even work adds to first (slabs.Schedule.zero)
                    K.launch_zero_sums(state, m, order=sorder, chunk=self.chunk, dim=self._dim(hi - lo), start=lo,
                                       end=hi)
            for (plo, phi), (blo, bhi) in sch.segments[t]:
                with K.recording() as cmds:
                    if bhi > blo:
                        K.launch_bonds(state, m, b, self._slab_probes, dt=self.dt, direct=1, chunk=self.chunk,
                                       halt=halt, dim=self._dim(bhi - blo), start=blo, end=bhi, broken_slot=t,
                                       order=border, slab=contacts.slab, contact_load=self.contact_load)
                    if phi > plo:
                        K.launch_forces(state, m, contacts, b, self._slab_probes, dt=self.dt, use_bonds=0,
                                        contact_bonded=contact_bonded, half=2, chunk=self.chunk, halt=halt,
                                        dim=self._dim(phi - plo), start=plo, end=phi, walls=self._slab_walls,
                                        order=porder, contact_load=self.contact_load, options=self.force_options)
                per.append(cmds)
            per[0] = zero + per[0]  # zeroing, then the even segment
            plan["tasks"].append(per)
        plan["waits"] = sch.waits
        blo, bhi = sch.far
        with K.recording() as cmds:
            if bhi > blo:  # bonds stretched across more than one slab: alone, after every thread's run
                K.launch_bonds(state, m, b, self._slab_probes, dt=self.dt, direct=1, chunk=self.chunk, halt=halt,
                               contact_load=self.contact_load,
                               dim=self._dim(bhi - blo), start=blo, end=bhi, broken_slot=0, order=border,
                               slab=contacts.slab)
        plan["far"] = cmds
        n, T = m.particle_count, self.threads
        plan["integrate"] = []
        if bhi > blo:  # far bonds run after the threads: the integration is a stage of its own, by index ranges
            cut = np.linspace(0, n, T + 1).astype(int)
            for k in range(T):
                with K.recording() as cmds:
                    K.launch_integrate(state, m, contacts, damping=self.damping, dt=self.dt, chunk=self.chunk,
                                       halt=halt, dim=self._dim(cut[k + 1] - cut[k]), start=int(cut[k]),
                                       end=int(cut[k + 1]))
                plan["integrate"].append(cmds)
        else:  # each thread integrates the slabs its odd work completed, at the end of its run (slabs)
            for k, (lo, hi) in enumerate(sch.integrate):
                with K.recording() as cmds:
                    if hi > lo:
                        K.launch_integrate(state, m, contacts, damping=self.damping, dt=self.dt, chunk=self.chunk,
                                           halt=halt, dim=self._dim(hi - lo), start=lo, end=hi, order=sorder)
                plan["tasks"][k].append(cmds)
        with K.recording() as cmds:
            if m.free_walls:
                K.launch_wall_free(state, m, dt=self.dt, halt=halt)
            K.launch_advance_time(state, m, dt=self.dt, halt=halt, steps=self._steps_dev)
        plan["post"] = cmds
        rows, wd, sums = sch.slab_count, m.wall_data, []
        if wd.count:  # (destination, rows x sums, added or set): numpy views of the CPU arrays
            nw = wd.count
            for name, add in (("force", False), ("torque", False), ("impulse", True), ("face_impulse", True)):
                acc = self._acc[name].numpy()
                sums.append((getattr(wd, name).numpy()[:nw], acc[: rows * nw].reshape((rows, nw) + acc.shape[1:]), add))
        if self.probes.count:
            npr = self.probes.count
            sums.append((self.probes.moment_impulse.numpy()[:npr],
                         self._acc["moment_impulse"].numpy()[: rows * npr].reshape(rows, npr, 3, 3), True))
        plan["sums"] = sums
        self._plan = (key, (state, contacts, b, self.probes, halt, self._slab_walls, self._slab_probes), plan)
        return sch, plan

    def _launch_step_slab(self, state: State, contacts: Contacts, b: Bonds, halt, in_turn=None):
        """One slab step's launches: every thread's run (dem_warp.slabs) at once, on the crew.  ``in_turn(task,
        n)``: instead, each segment of the runs (zeroing + even, inner, boundary, integration) as a stage, its tasks
        task(0) .. task(n - 1) run by ``in_turn`` (benchmarks/thread_budget.py runs and times them one after
        another)."""
        fan_out = self._crew.fan_out  # task k on the crew's worker k every stage: the tasks fix the bits
        if contacts.half != 2:
            raise ConfigError("Contacts.half", contacts.half, "2 with threads in the 'slab' layout (make the "
                              "contacts with Solver.contacts, or restore them with checkpoint.restore_contacts)")
        sch, plan = self._slab_plan(state, contacts, b, halt)
        for c in plan["pre"]:
            c.launch()
        for a in self._acc.values():
            a.zero_()  # (the particles' force sums: each thread zeroes its own, first in its run)

        def run(cmds):
            for c in cmds:
                c.launch()

        T, tasks, waits = self.threads, plan["tasks"], plan["waits"]
        if in_turn is not None:  # each segment of every thread's run, one segment after another (benchmarks)
            for k in range(max(map(len, tasks))):
                in_turn(lambda t: run(tasks[t][k] if k < len(tasks[t]) else ()), T)
        else:
            done = self._even_done
            for e in done:
                e.clear()

            def task(t):
                seg = tasks[t]
                try:
                    run(seg[0])
                finally:  # also after an error: no thread waits for ever (the error is raised after all end)
                    done[t].set()
                run(seg[1])
                for u in waits[t]:
                    done[u].wait()
                for cmds in seg[2:]:
                    run(cmds)
            fan_out(task, T)
        run(plan["far"])
        # the walls' and probes' sums, row by row in slab order (CPU arrays: numpy views)
        for dst, src, add in plan["sums"]:
            if add:
                dst += src.sum(0)
            else:
                dst[...] = src.sum(0)
        integrate = plan["integrate"]
        if integrate:  # (else at the end of the threads' runs)
            (in_turn or fan_out)(lambda k: run(integrate[k]), T)
        run(plan["post"])

    def _launch_step_threaded(self, state: State, contacts: Contacts, b: Bonds, halt):
        if self.layout == "slab":
            return self._launch_step_slab(state, contacts, b, halt)
        m = self.model
        n = m.particle_count
        if self.half != (self.layout == "half"):
            raise ConfigError("Solver.half", self.half, f"{int(self.layout == 'half')} with threads in the "
                              f"{self.layout!r} layout (set by Solver(layout=...))")
        S = self.slices
        cut = np.linspace(0, n, S + 1).astype(int)
        if m.wall_data.count:
            K.launch_wall_kinematics(state, m, contacts, half_wall_skin=0.5 * contacts.wall_skin, clear_forces=1)
        for a in self._acc.values():
            a.zero_()
        if self.half:  # the half list adds into the sums: zero them and the reaction buffers
            for a in (state.f, state.torque, state.rolling, state.load) + self._react:
                a.zero_()

        def run(stage):
            list(self._pool.map(stage, range(S)))

        if b.count:
            bcut = np.linspace(0, b.count, S + 1).astype(int)
            run(lambda k: K.launch_bonds(state, m, b, self.probes, dt=self.dt, direct=0, chunk=self.chunk, halt=halt,
                                         dim=self._dim(bcut[k + 1] - bcut[k]), start=int(bcut[k]), end=int(bcut[k + 1]),
                                         broken_slot=k, contact_load=self.contact_load))
        react = self._react
        run(lambda k: K.launch_forces(state, m, contacts, b, self._slice_probes[k], dt=self.dt, use_bonds=int(b.count > 0),
                                      contact_load=self.contact_load,
                                      contact_bonded=int(self.contact_while_bonded or b.count == 0), half=self.half,
                                      chunk=self.chunk, halt=halt, dim=self._dim(cut[k + 1] - cut[k]), start=int(cut[k]),
                                      end=int(cut[k + 1]), walls=self._slice_walls[k],
                                      react=tuple(a[k] for a in react) if react else None, options=self.force_options))
        if react:
            run(lambda k: K.launch_add_reactions(state, m, react, slices=S, chunk=self.chunk, halt=halt,
                                                 dim=self._dim(cut[k + 1] - cut[k]), start=int(cut[k]),
                                                 end=int(cut[k + 1])))
        # the walls' and probes' sums, in slice order (CPU arrays: numpy views)
        wd = m.wall_data
        if wd.count:
            acc = {k: v.numpy() for k, v in self._acc.items()}
            nw = wd.count
            wd.force.numpy()[:nw] = acc["force"][:, :nw].sum(0)
            wd.torque.numpy()[:nw] = acc["torque"][:, :nw].sum(0)
            wd.impulse.numpy()[:nw] += acc["impulse"][:, :nw].sum(0)
            wd.face_impulse.numpy()[:nw] += acc["face_impulse"][:, :nw].sum(0)
        if self.probes.count:
            self.probes.moment_impulse.numpy()[: self.probes.count] += \
                self._acc["moment_impulse"].numpy()[:, : self.probes.count].sum(0)
        run(lambda k: K.launch_integrate(state, m, contacts, damping=self.damping, dt=self.dt, chunk=self.chunk,
                                         halt=halt, dim=self._dim(cut[k + 1] - cut[k]), start=int(cut[k]),
                                         end=int(cut[k + 1])))
        if m.free_walls:
            K.launch_wall_free(state, m, dt=self.dt, halt=halt)
        K.launch_advance_time(state, m, dt=self.dt, halt=halt, steps=self._steps_dev)

    def _dim(self, n: int) -> int:
        return (n + self.chunk - 1) // self.chunk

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
        c = Contacts(self.model, self.skin, capacity=self.neighbor_capacity, half=self.half, slot_major=self.slot_major,
                     chunk=self.chunk)
        self.rebuild(state, c)
        return c

    def rebuild(self, state: State, c: Contacts):
        """Rebuild the neighbour list now (grows capacity on overflow): Contacts.rebuild, on the step's
        threads when it has them (the same list)."""
        if self.threads is not None:
            c.rebuild(state, self.probes, pool=self._pool, threads=self.threads)
        else:
            c.rebuild(state, self.probes)

    def step(self, state: State, contacts: Contacts, bonds: Bonds | None = None):
        """Advance ``state`` by one dt, in place (one host synchronisation: the rebuild check)."""
        b = bonds if bonds is not None and bonds.count > 0 else self._no_bonds
        self._launch_step(state, contacts, b, self._no_halt)
        state.step_count += 1
        wp.capture_if(contacts.rebuild_flag, on_true=lambda: self.rebuild(state, contacts))

    def advance(self, state: State, contacts: Contacts, bonds: Bonds | None = None, steps: int = 1):
        """Advance ``state`` by ``steps`` steps, in place; the same result as
        calling :meth:`step` that often.

        With ``self.graph`` (the default) the steps run as captured graphs of
        ``graph_unit`` steps -- each step's rebuild check a conditional node
        -- launched back to back (plus one graph for the remainder): no host
        synchronisation inside the block, one after it.  A rebuild inside a
        graph that overflows the list's capacity sets ``contacts.halt``; the
        remaining steps then do nothing, and the host grows the list and
        carries on, so no contact is dropped.
        """
        steps = int(steps)
        if not self.graph or steps < 1:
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
        b = bonds if bonds is not None and bonds.count > 0 else self._no_bonds
        c = contacts
        if c.spare.capacity != c.list.capacity:
            c.spare = c.empty_list(c.list.capacity)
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

    def _launch_step(self, state: State, contacts: Contacts, b: Bonds, halt):
        if self.threads is not None:
            return self._launch_step_threaded(state, contacts, b, halt)
        m = self.model
        n = m.particle_count
        if m.wall_data.count:
            K.launch_wall_kinematics(state, m, contacts, half_wall_skin=0.5 * contacts.wall_skin, clear_forces=1)
        if self.half:
            state.f.zero_()
            state.torque.zero_()
            state.rolling.zero_()
            state.load.zero_()
        if b.count:
            K.launch_bonds(state, m, b, self.probes, dt=self.dt, direct=self.half, chunk=self.chunk, halt=halt,
                           dim=self._dim(b.count), contact_load=self.contact_load)
        K.launch_forces(state, m, contacts, b, self.probes, dt=self.dt, use_bonds=int(b.count > 0 and not self.half),
                        contact_bonded=int(self.contact_while_bonded or b.count == 0), half=self.half, chunk=self.chunk,
                        halt=halt, dim=self._dim(n), contact_load=self.contact_load, options=self.force_options)
        K.launch_integrate(state, m, contacts, damping=self.damping, dt=self.dt, chunk=self.chunk, halt=halt,
                           dim=self._dim(n))
        if m.free_walls:
            K.launch_wall_free(state, m, dt=self.dt, halt=halt)
        K.launch_advance_time(state, m, dt=self.dt, halt=halt, steps=self._steps_dev)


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
    for mod in (*K.MODULES, broadphase):
        wp.load_module(mod, device=dev)
    took = time.perf_counter() - t
    if took > 2.0:
        log(f"kernels: ready on {dev.alias} after {took:.1f} s (compiled; cached for the next runs)")
    _LOADED.add(dev.alias)


def _no_probes(device):
    return K.make_probes([], 0.0, 0, device)
