"""The one-launch-per-stage step (``Solver(threads=None)``; on CUDA every step): one strategy object the Solver
holds and calls (``SerialStep.launch``), beside the threaded CPU step (dem_warp.threaded.SlabStep).

Each stage is one launch over every particle (or bond): the walls' kinematics, then with the half neighbour
list (the CPU, ``Solver.half = 1``) the force sums zeroed and the bonds' forces added to both ends, the
contacts (with the full list, CUDA's ``half = 0``, each particle gathers its own, bonds included), the
integration, a free wall's motion and the time.  It reads the Solver's public settings each step (``model``,
``probes``, ``dt``, ``damping``, ``half``, ``chunk``, ``contact_while_bonded``, ``contact_load``,
``force_options``); the device counter of steps done is passed in.  Launched inside a captured graph too
(Solver.advance), so it never reads the host.
"""
from __future__ import annotations

from . import kernels as K


class SerialStep:
    """The step as one launch per stage."""

    def launch(self, solver, state, contacts, b, halt, steps):
        """One step's launches (``b``: the bonds, an empty set without; ``halt``: the flag that stops the step's
        kernels; ``steps``: the device counter of steps done, kernels.launch_advance_time)."""
        m, half, chunk = solver.model, solver.half, solver.chunk
        n = m.particle_count
        if m.wall_data.count:
            K.launch_wall_kinematics(state, m, contacts, half_wall_skin=0.5 * contacts.wall_skin, clear_forces=1)
        if half:
            state.f.zero_()
            state.torque.zero_()
            state.rolling.zero_()
            state.load.zero_()
        if b.count:
            K.launch_bonds(state, m, b, solver.probes, dt=solver.dt, direct=half, chunk=chunk, halt=halt,
                           dim=K.launch_dim(b.count, chunk), contact_load=solver.contact_load)
        K.launch_forces(state, m, contacts, b, solver.probes, dt=solver.dt, use_bonds=int(b.count > 0 and not half),
                        contact_bonded=int(solver.contact_while_bonded or b.count == 0), half=half, chunk=chunk,
                        halt=halt, dim=K.launch_dim(n, chunk), contact_load=solver.contact_load,
                        options=solver.force_options)
        K.launch_integrate(state, m, contacts, damping=solver.damping, dt=solver.dt, chunk=chunk, halt=halt,
                           dim=K.launch_dim(n, chunk))
        if m.free_walls:
            K.launch_wall_free(state, m, dt=solver.dt, halt=halt)
        K.launch_advance_time(state, m, dt=solver.dt, halt=halt, steps=steps)
