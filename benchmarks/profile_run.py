"""Where a run's wall time goes, by phase and by kernel, on a scene a user runs (not the bench lattice).

    python benchmarks/profile_run.py scenes/study.toml --device cuda:0 --set time.duration=0.1
    python benchmarks/profile_run.py scenes/quickstart.toml --device cpu --set time.duration=0.02

Two parts, printed as two tables:

1. The run as ``dem-warp run`` makes it (dem_warp.runner.Run, graphs on, the
   0-moment state prepared first when missing), its loop's calls timed: the
   solver's steps (relaxation and vibration apart), the sampler's reads, the
   sensor's growth, the bonding, snapshots, checkpoints and output writes.
   The device is synchronized at each timed call's entry and exit, so the
   GPU's work is charged to the call that launched it; "rest" is the run's
   wall time less the timed calls (the loop itself, progress).
2. After the run, ``--steps`` eager steps (Solver.step) of the run's own
   bonded state, sensor and probes, under Warp's kernel timing on CUDA (the
   launch wall times on the CPU): one row per kernel, as
   benchmarks/profile_step.py prints it for the bench bed, so the two tables
   can be set side by side.

The first table's vibration row gives the run's particle-steps/s, the
figure BENCHMARKS.md compares with the bench bed's.
"""
from __future__ import annotations

import argparse
import collections
import functools
import tempfile
import time
from pathlib import Path

import warp as wp

from profile_step import kernel_times, print_table


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scene")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="scene overrides (as dem-warp run)")
    ap.add_argument("--steps", type=int, default=100, help="eager steps of the kernel table (part 2)")
    ap.add_argument("--skin", type=float, default=None, help="the Verlet skin as a fraction of the largest radius "
                                                              "(Solver's skin; default its own, 0.4)")
    ap.add_argument("--threads", default=None, help="CPU threads of the run's step (Run(threads=...); default serial)")
    a = ap.parse_args()
    wp.init()
    from dem_warp import insertion, runner
    from dem_warp.sampling import Sampler
    from dem_warp.scene import load_scene
    from dem_warp.solver import Solver

    cfg = load_scene(a.scene, a.set)
    if a.skin is not None:  # every Solver of the run (prepare's too) with this skin; the lists read from the
        # 0-moment state (built with prepare's skin, which they carry) rebuilt with it at the first step
        import numpy as np
        from dem_warp import checkpoint
        init, restore = Solver.__init__, checkpoint.restore_contacts

        def with_skin(self, model, *args, **kw):
            kw.setdefault("skin", a.skin * model.radius_max)
            init(self, model, *args, **kw)

        def restore_with_skin(solver, arrays):
            c = restore(solver, dict(arrays, skin=np.array([solver.skin])))
            c.rebuild_flag.fill_(1)
            return c
        Solver.__init__, checkpoint.restore_contacts = with_skin, restore_with_skin
    dev = wp.get_device(a.device)
    spent = collections.defaultdict(float)  # [s] by row
    calls = collections.Counter()
    run_ref = {}
    depth = [0]  # timed calls under way: only the outermost is charged (the rows add up to the timed wall time)

    def timed(owner, name, row=None):
        real = getattr(owner, name)

        @functools.wraps(real)
        def wrapper(*args, **kw):
            if depth[0]:
                return real(*args, **kw)
            depth[0] += 1
            wp.synchronize_device(dev)
            t0 = time.perf_counter()
            k0 = args[1].step_count if row is phase else 0
            r = row(args) if row is phase else row  # the phase the call starts in
            try:
                return real(*args, **kw)
            finally:
                wp.synchronize_device(dev)
                spent[r] += time.perf_counter() - t0
                calls[r] += 1
                if row is phase:
                    steps_by[r] += args[1].step_count - k0
                depth[0] -= 1
        setattr(owner, name, wrapper)

    def phase(args):  # the solver's calls: relaxation or vibration, by the run's step count
        run = run_ref.get("run")
        state = args[1]
        if run is None or not hasattr(run, "relax_steps"):
            return "steps: setup"
        return "steps: vibration" if state.step_count >= run.relax_steps else "steps: relaxation"

    steps_by = collections.Counter()
    real_advance, real_step = Solver.advance, Solver.step
    timed(Solver, "advance", phase)
    timed(Solver, "step", phase)
    timed(Solver, "rebuild", "solver.rebuild (outside steps)")
    timed(Sampler, "read", "sampler.read")
    timed(Sampler, "wall_force", "sampler.wall_force")
    timed(insertion, "grow", "sensor growth (mesh)")
    timed(insertion, "form_bonds", "bonding")
    timed(runner, "prepare", "prepare (0-moment state)")
    for name, row in (("_snapshot", "snapshots"), ("_checkpoint", "checkpoints"), ("_write", "output writes"),
                      ("_start", "setup (model, state)")):
        timed(runner.Run, name, row)

    with tempfile.TemporaryDirectory() as tmp:
        run = runner.Run(cfg, a.device, out=Path(tmp) / "run.nc", progress=False, threads=a.threads)
        run_ref["run"] = run
        t0 = time.perf_counter()
        run.execute(force=True)
        wall = time.perf_counter() - t0
        n = run.model.particle_count
        # only the outermost timed call is charged (the steps of prepare are in its row): rest = wall - the rows
        outer = ("prepare (0-moment state)", "setup (model, state)", "steps: relaxation", "steps: vibration",
                 "sensor growth (mesh)", "bonding", "sampler.read", "sampler.wall_force", "snapshots", "checkpoints",
                 "output writes", "solver.rebuild (outside steps)")
        print(f"# profile_run  {a.scene} {' '.join(a.set)}  device={a.device} ({dev.name})  particles={n}  "
              f"bonds={run.bonds.count if run.bonds is not None else 0}  wall {wall:.2f} s  "
              f"skin={run.solver.skin / run.model.radius_max:g} R_max  graphs={'on' if run.solver.graph else 'off'}  threads={run.solver.threads or 'serial'}")
        print(f"{'part of the run':34s} {'s':>8s} {'share':>6s} {'calls':>6s} {'steps':>7s} {'p-steps/s':>10s}")
        for r in outer + tuple(sorted(set(spent) - set(outer))):
            if r not in spent:
                continue
            st = steps_by.get(r, 0)
            rate = f"{n * st / spent[r]:10.3g}" if st else f"{'':>10s}"
            print(f"{r:34s} {spent[r]:8.2f} {spent[r] / wall:6.1%} {calls[r]:6d} {st or '':>7} {rate}")
        rest = wall - sum(spent.values())
        print(f"{'rest (loop, progress)':34s} {rest:8.2f} {rest / wall:6.1%}")
        Solver.advance, Solver.step = real_advance, real_step
        per, ms = kernel_times(run.solver, run.state, run.contacts, run.bonds, a.steps,
                               threads=int(run.solver.threads or 0))
        listed = run.contacts.list.count.numpy()
        print(f"# the run's bonded state after it: {a.steps} eager steps, wall {ms:.3f} ms/step "
              f"({n / (ms * 1e-3):.3g} p-steps/s eager), kernels {sum(per.values()) / a.steps:.3f} ms/step; "
              f"{listed.mean():.2f} neighbours listed a particle (list half={run.contacts.half}), "
              f"{run.contacts.rebuild_count} list builds in the run")
        print_table(per, a.steps, n, run.bonds is not None)


if __name__ == "__main__":
    main()
