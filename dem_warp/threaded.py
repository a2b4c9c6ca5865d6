"""The threaded CPU step (``Solver(threads=N)``): the coloured slab schedule of :mod:`dem_warp.slabs` run on a
:class:`dem_warp.crew.Crew`, one strategy object the Solver holds and calls (``SlabStep.launch``).

The bed is cut in slabs across its longest axis at each build, each thread takes a run of them, and an even
slab's work comes before that of the odd ones beside it, so every pair's and bond's reactions are added
directly to both particles (the half neighbour list, ``Contacts.half = 2``) and no two threads write one value;
the walls' and probes' sums, the only shared targets, go one row per slab and are added in slab order after the
threads.  The slabs, fixed by the positions at each build, fix every rounding: any number of threads gives the
same bits (tests/test_threads.py).  Graphs are off for this step: it is launched from Python, its launches
recorded once (``kernels.recording``) and replayed until anything they were recorded with changes.

What the step reads from the Solver, each step: ``model``, ``probes``, ``dt``, ``damping``,
``contact_while_bonded``, ``contact_load``, ``force_options`` and ``chunk`` (public attributes); the device
counter of steps done is passed in.
"""
from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np
import warp as wp

from . import kernels as K
from .crew import Crew
from .errors import ConfigError, check_range


def accumulators(device, walls_shape, probes_shape) -> dict:
    """One set of the walls' and probes' sums per slab row (added in row order after the step): walls' force,
    torque, impulse [N, N m, N s] and face impulse [N s] of shape ``walls_shape``, probes' moment impulse [N m s]
    of ``probes_shape``."""
    out = {name: wp.zeros(walls_shape, dtype=wp.vec3, device=device) for name in ("force", "torque", "impulse")}
    out["face_impulse"] = wp.zeros(walls_shape, dtype=float, device=device)
    out["moment_impulse"] = wp.zeros(probes_shape, dtype=wp.mat33, device=device)
    return out


def probes_with_sums(probes, moment_impulse):
    """``probes`` with their moment impulses summed into ``moment_impulse`` instead."""
    p = K.Probes()
    p.count, p.center, p.radius, p.particle_probe = probes.count, probes.center, probes.radius, probes.particle_probe
    p.moment_impulse = moment_impulse
    return p


class SlabStep:
    """The slab step on ``threads`` CPU threads (at least 1)."""

    def __init__(self, model, threads: int):
        if model.device.is_cuda:
            raise ConfigError("threads", threads, "a CPU option (on CUDA every particle has its own thread)")
        self.model = model
        self.threads = int(check_range("threads", threads, 1))
        self.pool = ThreadPoolExecutor(self.threads, thread_name_prefix="dem_warp-build")
        """The neighbour-list build's threads (Contacts.rebuild(pool=...))."""
        self.crew = Crew(self.threads, signals=self.threads)  # the step's stages: task k always on worker k;
        # signal t: thread t's even segment has run (dem_warp.crew)
        self._key, self._rows, self._plan = None, 0, None
        self._probes_of = None  # the Solver's probes the slab rows' sums were made for
        self.reuse_launches = True
        """Replay the recorded launches until their key changes (plan); False records them afresh every step
        (what an eager launch packs: tests compare the two bit for bit)."""

    def _sums(self, probes, rows: int):
        """The walls and probes with one row of sums per slab (at least ``rows`` rows)."""
        if rows <= self._rows and self._probes_of is probes:
            return
        m = self.model
        rows = max(rows, 2 * self._rows)
        nw, npr = max(m.wall_data.count, 1), max(probes.count, 1)
        self.acc = accumulators(m.device, rows * nw, rows * npr)
        self._acc_views = [a.numpy() for a in self.acc.values()]  # (CPU arrays: numpy views of their memory)
        self.walls = K.walls_with_sums(m.wall_data, self.acc)
        self.probes = probes_with_sums(probes, self.acc["moment_impulse"])
        self._rows, self._probes_of = rows, probes

    def schedule(self, contacts, b, probes):
        """The coloured schedule of the last build (dem_warp.slabs), made again after each build."""
        from .slabs import schedule
        key = (id(contacts), contacts._rebuilds_host, id(contacts.list), id(b), b.count)
        if key != self._key:
            sch = schedule(contacts.slab.numpy(), b.pairs if b.count else None, self.threads,
                           contacts.list.count.numpy())
            d = self.model.device
            self._slab = (sch, wp.array(sch.particles, dtype=int, device=d),
                          wp.array(sch.bonds if len(sch.bonds) else np.zeros(1, np.int32), dtype=int, device=d),
                          wp.array(sch.by_slab, dtype=int, device=d))
            self._key = key
        self._sums(probes, self._slab[0].slab_count)
        return self._slab

    def plan(self, solver, state, contacts, b, halt, steps):
        """The step's launches, recorded (K.recording) and kept until anything they were recorded with changes:
        a build (a new schedule, the list swapped), the state, bonds, probes, halt flag, dt, damping, skins, the
        contact-while-bonded and contact-load switches.  The recorded arguments are the ones the eager launches
        would pack, so the step's bits are the same; the cache holds the objects of its key, so no id is
        reused."""
        sch, porder, border, sorder = self.schedule(contacts, b, solver.probes)
        dt, damping, chunk, load = solver.dt, solver.damping, solver.chunk, solver.contact_load
        key = (self._key, id(state), id(b), b.count, id(solver.probes), id(halt), id(steps), dt, damping,
               solver.contact_while_bonded, load, contacts.skin, contacts.wall_skin, id(self.walls), id(self.probes),
               self.threads, solver.force_options)
        hit = self._plan
        if hit is not None and hit[0] == key and self.reuse_launches:
            return sch, hit[2]
        m = self.model
        contact_bonded = int(solver.contact_while_bonded or b.count == 0)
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
                    K.launch_zero_sums(state, m, order=sorder, chunk=chunk, dim=K.launch_dim(hi - lo, chunk),
                                       start=lo, end=hi)
            for (plo, phi), (blo, bhi) in sch.segments[t]:
                with K.recording() as cmds:
                    if bhi > blo:
                        K.launch_bonds(state, m, b, self.probes, dt=dt, direct=1, chunk=chunk, halt=halt,
                                       dim=K.launch_dim(bhi - blo, chunk), start=blo, end=bhi, broken_slot=t,
                                       order=border, slab=contacts.slab, contact_load=load)
                    if phi > plo:
                        K.launch_forces(state, m, contacts, b, self.probes, dt=dt, use_bonds=0,
                                        contact_bonded=contact_bonded, half=2, chunk=chunk, halt=halt,
                                        dim=K.launch_dim(phi - plo, chunk), start=plo, end=phi, walls=self.walls,
                                        order=porder, contact_load=load, options=solver.force_options)
                per.append(cmds)
            per[0] = zero + per[0]  # zeroing, then the even segment
            plan["tasks"].append(per)
        plan["waits"] = sch.waits
        blo, bhi = sch.far
        with K.recording() as cmds:
            if bhi > blo:  # bonds stretched across more than one slab: alone, after every thread's run
                K.launch_bonds(state, m, b, self.probes, dt=dt, direct=1, chunk=chunk, halt=halt, contact_load=load,
                               dim=K.launch_dim(bhi - blo, chunk), start=blo, end=bhi, broken_slot=0, order=border,
                               slab=contacts.slab)
        plan["far"] = cmds
        n, T = m.particle_count, self.threads
        plan["integrate"] = []
        if bhi > blo:  # far bonds run after the threads: the integration is a stage of its own, by index ranges
            cut = np.linspace(0, n, T + 1).astype(int)
            for k in range(T):
                with K.recording() as cmds:
                    K.launch_integrate(state, m, contacts, damping=damping, dt=dt, chunk=chunk, halt=halt,
                                       dim=K.launch_dim(cut[k + 1] - cut[k], chunk), start=int(cut[k]),
                                       end=int(cut[k + 1]))
                plan["integrate"].append(cmds)
        else:  # each thread integrates the slabs its odd work completed, at the end of its run (slabs)
            for k, (lo, hi) in enumerate(sch.integrate):
                with K.recording() as cmds:
                    if hi > lo:
                        K.launch_integrate(state, m, contacts, damping=damping, dt=dt, chunk=chunk, halt=halt,
                                           dim=K.launch_dim(hi - lo, chunk), start=lo, end=hi, order=sorder)
                plan["tasks"][k].append(cmds)
        with K.recording() as cmds:
            if m.free_walls:
                K.launch_wall_free(state, m, dt=dt, halt=halt)
            K.launch_advance_time(state, m, dt=dt, halt=halt, steps=steps)
        plan["post"] = cmds
        rows, wd, sums = sch.slab_count, m.wall_data, []
        if wd.count:  # (destination, rows x sums, added or set): numpy views of the CPU arrays
            nw = wd.count
            for name, add in (("force", False), ("torque", False), ("impulse", True), ("face_impulse", True)):
                acc = self.acc[name].numpy()
                sums.append((getattr(wd, name).numpy()[:nw], acc[: rows * nw].reshape((rows, nw) + acc.shape[1:]), add))
        probes = solver.probes
        if probes.count:
            npr = probes.count
            sums.append((probes.moment_impulse.numpy()[:npr],
                         self.acc["moment_impulse"].numpy()[: rows * npr].reshape(rows, npr, 3, 3), True))
        plan["sums"] = sums
        for name in ("pre", "far", "post"):  # each list of recorded launches as its packed replays
            plan[name] = K.replays(plan[name])
        plan["tasks"] = [[K.replays(cmds) for cmds in per] for per in plan["tasks"]]
        plan["integrate"] = [K.replays(cmds) for cmds in plan["integrate"]]
        self._plan = (key, (state, contacts, b, probes, halt, steps, self.walls, self.probes), plan)
        return sch, plan

    def launch(self, solver, state, contacts, b, halt, steps, in_turn=None):
        """One step's launches: every thread's run (dem_warp.slabs) at once, on the crew.  ``steps``: the device
        counter of steps done (kernels.launch_advance_time).  ``in_turn(task, n)``: instead, each segment of the
        runs (zeroing + even, inner, boundary, integration) as a stage, its tasks task(0) .. task(n - 1) run by
        ``in_turn`` (benchmarks/thread_budget.py runs and times them one after another)."""
        _check_half(contacts)
        self._run(self.plan(solver, state, contacts, b, halt, steps)[1], in_turn)

    def advance(self, solver, state, contacts, b, n: int, halt, steps, rebuild):
        """``n`` steps (``launch`` each, then state.step_count + 1 and the rebuild check, as Solver.step), the plan
        looked up once between rebuilds and the rebuild flag read through a view of its CPU array: ~20 us a step
        of Python less than n calls of Solver.step.  ``rebuild()``: the Solver's rebuild of the list."""
        done = 0
        while done < n:
            _check_half(contacts)
            plan = self.plan(solver, state, contacts, b, halt, steps)[1]
            flag = contacts.rebuild_flag.numpy()  # (a CPU array: a view of its memory)
            while done < n:
                self._run(plan)
                done += 1
                state.step_count += 1
                if flag[0]:
                    rebuild()
                    break

    def _run(self, plan, in_turn=None):
        fan_out = self.crew.fan_out  # task k on the crew's worker k every stage: the tasks fix the bits
        for c in plan["pre"]:
            c()
        for a in self._acc_views:
            a.fill(0)  # (the particles' force sums: each thread zeroes its own, first in its run)

        def run(cmds):
            for c in cmds:
                c()

        T, tasks, waits = self.threads, plan["tasks"], plan["waits"]
        if in_turn is not None:  # each segment of every thread's run, one segment after another (benchmarks)
            for k in range(max(map(len, tasks))):
                in_turn(lambda t: run(tasks[t][k] if k < len(tasks[t]) else ()), T)
        else:
            signal, wait = self.crew.signal, self.crew.wait

            def task(t):
                seg = tasks[t]
                try:
                    run(seg[0])
                finally:  # also after an error: no thread waits for ever (the error is raised after all end)
                    signal(t)
                run(seg[1])
                for u in waits[t]:
                    wait(u)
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

    def close(self):
        """End the crew's workers and the build pool now (not when collected)."""
        self.crew.close()
        self.pool.shutdown(wait=False)


def _check_half(contacts):
    if contacts.half != 2:
        raise ConfigError("Contacts.half", contacts.half, "2 with threads (the slab layout: make the contacts "
                          "with Solver.contacts, or restore them with checkpoint.restore_contacts)")
