"""Warp kernels, one module per physics (common structs, walls, neighbours, probes, bonds, forces, integration),
each launcher beside its kernel.

Layout (see docs/architecture.md):

* particle-particle contacts use a *full* per-particle neighbour list with a
  skin (capacity ``K`` slots per particle).  Each particle gathers the forces
  of all its neighbours, so no atomics are needed and the result is
  deterministic; the pair's tangential history is kept in both slots, and the
  two copies evolve as exact negatives of each other.
* bonds are a flat list (each bond once); ``bond_kernel`` updates bond state
  and writes the bond's force and the torques on its two ends, which the
  particles then gather through a CSR index.
* walls are triangle meshes (``wp.Mesh``) in their body frame; a wall's
  prescribed translation is applied by querying at ``x - offset``.
"""
from .bonds import bond_kernel, bonded_pair, launch_bonds
from .common import (MOTION_FIXED, MOTION_FREE, MOTION_SINE, MOTION_VELOCITY, WALL_SUMS, Bodies, BondList,
                     NeighborList, Particles, Probes, Schedule, Sums, Walls, bodies, launch, launch_dim, nbr_slot,
                     recording, replays, schedule, sums, walls_with_sums)
from .forces import (ForceOptions, force_kernel_for, force_variant,
                     launch_forces, launch_zero_sums, options_from_environment, zero_sums_kernel)
from .integrate import advance_time_kernel, integrate_kernel, kahan_add, launch_advance_time, launch_integrate
from .neighbors import (build_neighbors_kernel, copy_list_kernel, launch_build_neighbors, launch_copy_list,
                        launch_rebuild_done, rebuild_done_kernel)
from .probes import launch_probe_membership, make_probes, probe_membership_kernel
from .walls import (closest_point_triangle64, launch_wall_free, launch_wall_kinematics, launch_wall_mask,
                    wall_free_kernel, wall_kinematics_kernel, wall_mask_kernel)

from . import bonds, common, forces, integrate, neighbors, probes, walls  # noqa: E402

MODULES = (common, walls, neighbors, probes, bonds, forces, integrate)
"""The Warp modules of the step, in load order (solver.load_kernels)."""

__all__ = ["launch_dim", "WALL_SUMS", "walls_with_sums", "MODULES", "MOTION_FIXED", "MOTION_FREE", "MOTION_SINE", "MOTION_VELOCITY", "Bodies", "BondList", "NeighborList", "Particles", "Schedule", "Sums", "bodies", "schedule", "sums", "recording", "replays",
           "Probes", "Walls", "advance_time_kernel", "bond_kernel", "bonded_pair", "build_neighbors_kernel",
           "closest_point_triangle64", "copy_list_kernel", "ForceOptions", "force_kernel_for", "force_variant", "integrate_kernel", "kahan_add", "launch",
           "launch_advance_time", "launch_bonds", "launch_build_neighbors",
           "launch_copy_list", "launch_forces", "launch_zero_sums", "launch_integrate", "launch_probe_membership", "launch_rebuild_done",
           "launch_wall_free", "launch_wall_kinematics", "launch_wall_mask", "make_probes", "nbr_slot", "options_from_environment", "probe_membership_kernel",
           "rebuild_done_kernel", "wall_free_kernel", "wall_kinematics_kernel", "wall_mask_kernel", "zero_sums_kernel"]
