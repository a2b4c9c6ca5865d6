"""Forces: particle pairs (Hertz-Mindlin, rolling), walls and the gathered bond forces, per particle."""
import functools
from dataclasses import dataclass
import os

import warp as wp

from ..laws.contact import hertz_mindlin
from ..laws.normal import PairParams
from ..laws.rolling import rolling_torque_magnitude
from .bonds import bonded_pair
from .common import (STEP_MODULE_OPTIONS, Bodies, BondList, NeighborList, Particles, Probes, Schedule, Sums, Walls,
                     bodies, launch, nbr_row, schedule, sums)
from .walls import closest_point_triangle64, plate_foot

wp.set_module_options(STEP_MODULE_OPTIONS)  # no adjoints; -O3 and fused multiply-adds on the CPU (kernels.common)


@wp.func
def pair_contacts(i: int, xi: wp.vec3, vi: wp.vec3, wi: wp.vec3, ri: float, mi: float, mat_i: int, body: Bodies,
                  particles: Particles, pairs: wp.array(dtype=PairParams), material_count: int, nbr: NeighborList,
                  bonds: BondList, contact_bonded: int, probes: Probes, probe: int, dt: float, out: Sums,
                  half: int, row: int, any_probes: int, want_load: int,
                  f_in: wp.vec3, tq_in: wp.vec3, roll_in: float, load_in: float, sig_in: wp.mat33):
    """Particle i's Hertz-Mindlin contacts with its list neighbours, added to the sums passed in (in the same
    order as a single loop, so the bits do not change); with half != 0 the reactions go to j by atomics, into
    the outputs; with ``any_probes`` a probe's share of j's moment into the probe sums' row ``row`` (a
    slab's, in the slab layout; else 0); with ``want_load`` the contact force magnitudes into the loads.  The
    kernel passes half, contact_bonded, any_probes and want_load as constants of its variant
    (force_kernel_for), so the compiler drops the code they switch off."""
    f = f_in
    tq = tq_in
    roll = roll_in
    load = load_in
    sig = sig_in
    row0 = nbr_row(nbr, i)
    for k in range(nbr.count[i]):
        slot = row0 + k * nbr.stride_k
        j = nbr.index[slot]
        d = body.x[j] - xi
        rj = particles.radius[j]
        rsum = ri + rj
        dist = float(0.0)
        delta = float(0.0)
        overlap = False
        # the half lists (the CPU's): the root only where the squared distance allows an overlap (farther, no
        # rounding makes delta > 0); the full list (CUDA's) takes it always -- the same bits either way
        # (BENCHMARKS.md: the CPU's serial step 1.04x, CUDA's 1 M bench 0.99x with the bound)
        if half == 0 or wp.dot(d, d) < rsum * rsum * 1.0001:
            dist = wp.length(d)
            delta = rsum - dist
            overlap = delta > 0.0 and dist > 0.0
        if overlap and contact_bonded == 0:
            if bonded_pair(bonds, i, j) != 0:
                overlap = False  # the intact bond alone acts (history starts afresh when it breaks)
        if overlap:
            n = d / dist
            pp = pairs[mat_i * material_count + particles.material[j]]
            r_star = ri * rj / (ri + rj)
            mj = particles.mass[j]
            m_star = mi * mj / (mi + mj)
            if particles.inv_mass[j] == 0.0:
                m_star = mi
            if particles.inv_mass[i] == 0.0:
                m_star = mj
            li = ri - 0.5 * delta
            lj = rj - 0.5 * delta
            v_rel = vi - body.v[j] + wp.cross(wi * li + body.omega[j] * lj, n)
            fc, ft, fp, xi_t = hertz_mindlin(delta, n, v_rel, nbr.shear[slot], dt, pp, r_star, m_star)
            nbr.shear[slot] = xi_t
            f += fc
            if want_load != 0:
                load += wp.length(fc)
            tq += wp.cross(li * n, ft)
            roll += rolling_torque_magnitude(pp.mu_r, fp, li)
            if probe >= 0:  # (the lever applied after the outer product: li * n stays the torque's alone)
                sig += wp.outer(n, fc) * li
            if half != 0:
                wp.atomic_add(out.f, j, -fc)
                wp.atomic_add(out.torque, j, wp.cross(lj * n, ft))
                wp.atomic_add(out.rolling, j, rolling_torque_magnitude(pp.mu_r, fp, lj))
                if want_load != 0:
                    wp.atomic_add(out.load, j, wp.length(fc))
                if any_probes != 0 and probes.count > 0:
                    pj = probes.particle_probe[j]
                    if pj >= 0:
                        wp.atomic_add(probes.moment_impulse, row * probes.count + pj, wp.outer(n, fc) * (lj * dt))
        else:
            nbr.shear[slot] = wp.vec3(0.0)

    return f, tq, roll, load, sig


@wp.func
def wall_contact_at(i: int, w: int, hslot: int, p64: wp.vec3d, c64: wp.vec3d, vi: wp.vec3, wi: wp.vec3, ri: float,
                    mi: float, mat_i: int, pairs: wp.array(dtype=PairParams), material_count: int, walls: Walls,
                    wall_shear: wp.array(dtype=wp.vec3), probe: int, dt: float, row: int, want_load: int,
                    f_in: wp.vec3, tq_in: wp.vec3, roll_in: float, load_in: float, sig_in: wp.mat33):
    """Particle i's contact with wall w whose closest point to the centre p64 is c64 (both the wall's mesh frame,
    float64): the overlap in float64, the Hertz-Mindlin force added to the sums passed in, the reactions,
    impulses and sensing-face impulses into the walls' sums, row ``row``; returns (touching, the sums)."""
    f = f_in
    tq = tq_in
    roll = roll_in
    load = load_in
    sig = sig_in
    touching = int(0)
    d64 = c64 - p64
    dist64 = wp.length(d64)
    c = wp.vec3(c64)
    dist = float(dist64)
    delta = float(wp.float64(ri) - dist64)
    if delta > 0.0 and dist > 0.0:
        touching = 1
        n = wp.vec3(d64 / dist64)
        pp = pairs[mat_i * material_count + walls.material[w]]
        v_rel = vi - walls.velocity[w] + wp.cross(wi * dist, n)
        fc, ft, fp, xi_t = hertz_mindlin(delta, n, v_rel, wall_shear[hslot], dt, pp, ri, mi)
        wall_shear[hslot] = xi_t
        f += fc
        if want_load != 0:
            load += wp.length(fc)
        tq += wp.cross(dist * n, ft)
        roll += rolling_torque_magnitude(pp.mu_r, fp, dist)
        if probe >= 0:
            sig += wp.outer(n, fc) * dist
        # reaction on the wall, torque about its (moving) frame origin
        wr = row * walls.count + w
        wp.atomic_add(walls.force, wr, -fc)
        wp.atomic_add(walls.torque, wr, wp.cross(c, -fc))
        wp.atomic_add(walls.impulse, wr, -fc * dt)
        sn = walls.sense_normal[w]
        if wp.length_sq(sn) > 0.0:
            # contact on the sensing face: particle lies outside it along sn
            if wp.dot(-n, sn) > 0.7071:
                wp.atomic_add(walls.face_impulse, wr, wp.dot(fc, sn) * dt)
    return touching, f, tq, roll, load, sig


@wp.func
def wall_contacts(i: int, xi: wp.vec3, vi: wp.vec3, wi: wp.vec3, ri: float, mi: float, mat_i: int,
                  x_comp: wp.array(dtype=wp.vec3), pairs: wp.array(dtype=PairParams), material_count: int, walls: Walls,
                  wall_shear: wp.array(dtype=wp.vec3), wall_mask: wp.array(dtype=int), probe: int, dt: float,
                  row: int, want_load: int, f_in: wp.vec3, tq_in: wp.vec3, roll_in: float, load_in: float,
                  sig_in: wp.mat33):
    """Particle i's contacts with the walls (one per wall: the closest point of its mesh by the BVH query, the
    overlap in float64), added to the sums passed in; the reactions, impulses and sensing-face impulses go to the
    walls' sums, row ``row`` (entry row * walls.count + w: a slab's row in the slab layout, else 0).  CUDA's
    with ForceOptions(plates=False); wall_contacts_plates takes a plate's face by its plane."""
    f = f_in
    tq = tq_in
    roll = roll_in
    load = load_in
    sig = sig_in
    bits = wall_mask[i]
    for w in range(walls.count):
        hslot = i * walls.count + w
        p_local = xi - walls.offset[w]
        touching = int(0)
        if (bits >> w) & 1 != 0:
            # the face comes from the float32 query (with room: its distance is rounded to the coordinates'
            # ulp); the distance to it in float64 from the compensated position x - x_comp, so the overlap's
            # error is relative to the particle, not to the coordinates (a 10 um sphere on a plate at
            # z = 0.3 m overlaps 2e-8 m, one float32 ulp of 0.3)
            q = wp.mesh_query_point_no_sign(walls.mesh[w], p_local, ri + 4.0e-7 * (wp.abs(p_local[0]) + wp.abs(p_local[1]) + wp.abs(p_local[2])))
            if q.result:
                mesh = wp.mesh_get(walls.mesh[w])
                p64 = wp.vec3d(xi) - wp.vec3d(x_comp[i]) - wp.vec3d(walls.offset[w])
                c64 = closest_point_triangle64(p64, wp.vec3d(mesh.points[mesh.indices[3 * q.face]]),
                                               wp.vec3d(mesh.points[mesh.indices[3 * q.face + 1]]),
                                               wp.vec3d(mesh.points[mesh.indices[3 * q.face + 2]]))
                touching, f, tq, roll, load, sig = wall_contact_at(i, w, hslot, p64, c64, vi, wi, ri, mi, mat_i, pairs,
                                                                   material_count, walls, wall_shear, probe, dt, row,
                                                                   want_load, f, tq, roll, load, sig)
            if touching == 0:  # a candidate not touching (the history of the others was zeroed at the build)
                wall_shear[hslot] = wp.vec3(0.0)

    return f, tq, roll, load, sig


@wp.func
def wall_contacts_plates(i: int, xi: wp.vec3, vi: wp.vec3, wi: wp.vec3, ri: float, mi: float, mat_i: int,
                         x_comp: wp.array(dtype=wp.vec3), pairs: wp.array(dtype=PairParams), material_count: int,
                         walls: Walls, wall_shear: wp.array(dtype=wp.vec3), wall_mask: wp.array(dtype=int), probe: int,
                         dt: float, row: int, want_load: int, f_in: wp.vec3, tq_in: wp.vec3, roll_in: float,
                         load_in: float, sig_in: wp.mat33):
    """wall_contacts, a flat parallelogram's (a plate's) contact whose foot lies on its face by the face's plane
    (kernels.walls.plate_foot), the BVH query only for other meshes and off a plate's face (its edges and
    corners): the same closest point to float64 rounding.  The CPU's, and CUDA's by default (ForceOptions.plates).  The query's lines
    repeat wall_contacts' on purpose: shared as one function they cost CUDA's default (BVH) variants 4-9 registers
    (benchmarks/kernel_resources.py, 2026-12-18)."""
    f = f_in
    tq = tq_in
    roll = roll_in
    load = load_in
    sig = sig_in
    bits = wall_mask[i]
    for w in range(walls.count):
        hslot = i * walls.count + w
        touching = int(0)
        if (bits >> w) & 1 != 0:
            # the centre in the wall's mesh frame in float64, from the compensated position (as wall_contacts)
            p64 = wp.vec3d(xi) - wp.vec3d(x_comp[i]) - wp.vec3d(walls.offset[w])
            found, c64 = plate_foot(walls, w, p64)
            if found == 0:
                p_local = xi - walls.offset[w]
                q = wp.mesh_query_point_no_sign(walls.mesh[w], p_local, ri + 4.0e-7 * (wp.abs(p_local[0]) + wp.abs(p_local[1]) + wp.abs(p_local[2])))
                if q.result:
                    mesh = wp.mesh_get(walls.mesh[w])
                    c64 = closest_point_triangle64(p64, wp.vec3d(mesh.points[mesh.indices[3 * q.face]]),
                                                   wp.vec3d(mesh.points[mesh.indices[3 * q.face + 1]]),
                                                   wp.vec3d(mesh.points[mesh.indices[3 * q.face + 2]]))
                    found = 1
            if found != 0:
                touching, f, tq, roll, load, sig = wall_contact_at(i, w, hslot, p64, c64, vi, wi, ri, mi, mat_i, pairs,
                                                                   material_count, walls, wall_shear, probe, dt, row,
                                                                   want_load, f, tq, roll, load, sig)
            if touching == 0:  # a candidate not touching (the history of the others was zeroed at the build)
                wall_shear[hslot] = wp.vec3(0.0)

    return f, tq, roll, load, sig


@wp.func
def bond_forces(i: int, xi: wp.vec3, ri: float, x: wp.array(dtype=wp.vec3), particles: Particles, bonds: BondList,
                probe: int, want_load: int, f_in: wp.vec3, tq_in: wp.vec3, load_in: float, sig_in: wp.mat33):
    """Particle i's share of its intact bonds' forces and torques (gathered through the CSR index), added to
    the sums passed in."""
    f = f_in
    tq = tq_in
    load = load_in
    sig = sig_in
    for e in range(bonds.particle_start[i], bonds.particle_start[i + 1]):
        code = bonds.particle_entry[e]
        b = code / 2
        if bonds.active[b] != 0:
            fb = bonds.force_i[b]
            if want_load != 0:
                load += wp.length(fb)
            if code % 2 == 0:
                f += fb
                tq += bonds.torque_i[b]
                if probe >= 0:
                    j = bonds.j[b]
                    sig += wp.outer((x[j] - xi) * (ri / (ri + particles.radius[j])), fb)
            else:
                f -= fb
                tq += bonds.torque_j[b]
                if probe >= 0:
                    j = bonds.i[b]
                    sig += wp.outer((x[j] - xi) * (ri / (ri + particles.radius[j])), -fb)

    return f, tq, load, sig


@dataclass(frozen=True)
class ForceOptions:
    """How CUDA compiles the force kernel (a Solver option, ``Solver(force_options=...)``); the CPU's kernel
    always takes a plate by its plane and has no launch bounds.  Neither choice changes a result: a plate's
    plane and the BVH query give the same closest point to float64 rounding (tests/test_plate_walls.py), and
    launch bounds only budget registers.

    blocks: the force kernel's minimum resident blocks of 256 per SM asked of the compiler
    (``__launch_bounds__(256, blocks)``: it budgets registers, spilling if need be); 0, the compiler's choice
    (the generic kernel 158 registers on sm_90, one block an SM; its variants 104-152:
    benchmarks/kernel_resources.py).  Default 3, the fastest measured: the 1 M bench on an H200 (2026-12-23,
    BENCHMARKS.md) 2.28e9 / 1.65e9 particle-steps/s unbonded / bonded at 3 against 1.98e9 / 1.46e9 at 0 and
    at 2; the full-scale study run (probes) the same at 0 and 3.
    plates: a plate's contacts by its face's plane, as on the CPU (default), or (False) every wall contact by
    the BVH query.  The plane's code takes the CUDA variants from 104-106 registers to 122-124 without
    probes, from 126-134 to 149-152 with them, and is faster all the same: the 1 M bench on an H200
    (2026-12-23, paired rounds) 2.04e9 / 1.51e9 against the query's 1.97e9 / 1.46e9 (+3 %), level with it
    under the default launch bounds (2.29e9 / 1.65e9 against 2.28e9 / 1.65e9)."""
    blocks: int = 3
    plates: bool = True

    def __post_init__(self):
        if isinstance(self.blocks, bool) or not isinstance(self.blocks, int) or self.blocks < 0:
            from ..errors import ConfigError
            raise ConfigError("ForceOptions.blocks", self.blocks, "a whole number of blocks of 256 per SM >= 0 "
                              "(0: no launch bounds)")


@functools.lru_cache(maxsize=None)
def options_from_environment() -> ForceOptions:
    """ForceOptions() with the environment's overrides, read here and only here, on first use (not at import):
    DEM_WARP_FORCE_BLOCKS=N (blocks; 0 for the compiler's choice) and DEM_WARP_CUDA_PLATES=0|1 (plates), so a
    benchmark can time each without code (benchmarks/gpu_session.sh bounds, plates).  A bad value is a
    ConfigError naming the variable.  What a Solver takes when it is given no force_options."""
    from ..errors import ConfigError
    text = os.environ.get("DEM_WARP_FORCE_BLOCKS", "").strip()
    if text and not text.isdigit():
        raise ConfigError("DEM_WARP_FORCE_BLOCKS", text, "a whole number of blocks of 256 per SM (0: no bounds)")
    plates = os.environ.get("DEM_WARP_CUDA_PLATES", "").strip()
    if plates not in ("", "0", "1"):
        raise ConfigError("DEM_WARP_CUDA_PLATES", plates, "0 (a plate's contacts by the BVH query on CUDA) or 1 (by "
                          "its plane)")
    default = ForceOptions()
    return ForceOptions(blocks=int(text) if text else default.blocks,
                        plates=(plates == "1") if plates else default.plates)


@functools.lru_cache(maxsize=None)
def force_kernel_for(half: int, probes: bool, check_bonded: bool, load: bool = True, plates: bool = True,
                     blocks: int = 0):
    """The force kernel specialised for one configuration (each its own module, compiled on first use): the
    neighbour list ``half`` (0 full, gather; 1 half, reactions by atomics; 2 the slab layout's half list in
    slab order), whether there are ``probes``, and ``check_bonded`` (contact_bonded == 0 with bonds: a bonded pair's
    contact skipped), whether it sums each particle's contact ``load`` (state.load; 0 without), and whether a
    plate's contacts take its face's plane (``plates``; else every wall contact by the BVH query), and the CUDA launch bounds
    ``blocks`` (ForceOptions; 0: none).  The code a
    configuration switches off is not compiled in: measured on the 25 000-particle bench bed (this 2-core CPU,
    2026-12-18), the probes' and bond check's code (and then the reaction buffers' of a threaded layout removed
    since), never run there, cost the generic kernel
    ~5-9 % of its time (BENCHMARKS.md).  force_variant picks the variant of a launch's arguments."""
    HALF, PROBES, CONTACT_BONDED = int(half), int(bool(probes)), int(not check_bonded)
    LOAD, PLATES = int(bool(load)), int(bool(plates))
    if HALF not in (0, 1, 2):
        raise ValueError(f"force_kernel_for: half = {half}; half is 0, 1 or 2")
    return _make_force_kernel(HALF, PROBES, CONTACT_BONDED, LOAD, PLATES, int(blocks))


def _make_force_kernel(HALF: int, PROBES: int, CONTACT_BONDED: int, LOAD: int, PLATES: int, BLOCKS: int):
    @wp.kernel(enable_backward=False, module="unique", module_options=STEP_MODULE_OPTIONS,
               launch_bounds=(256, BLOCKS) if BLOCKS > 0 else None)
    def force_kernel(
        body: Bodies,
        particles: Particles,
        pairs: wp.array(dtype=PairParams),
        material_count: int,
        gravity: wp.vec3,
        nbr: NeighborList,
        walls: Walls,
        wall_shear: wp.array(dtype=wp.vec3),
        wall_mask: wp.array(dtype=int),
        bonds: BondList,
        use_bonds: int,
        probes: Probes,
        dt: float,
        out: Sums,
        sched: Schedule,
        halt: wp.array(dtype=int),
    ):
        """Forces and torques on each particle.

        HALF = 0: the neighbour list is full and each particle gathers its own
        forces (GPU: no atomics, deterministic).  HALF = 1: the list holds each
        pair once (j > i) and the pair's reaction is added to j (the CPU, which
        runs the threads one after another, so the sum is still deterministic);
        the outputs must then be zeroed before the launch.  HALF = 2 (the
        threaded slab layout): work item t is particle order[t], every reaction
        goes to the outputs, and the walls' and probes' sums to the row of the
        particle's slab.
        """
        tid = wp.tid()
        if halt[0] != 0:
            return
        for t in range(sched.offset + tid * sched.chunk,
                       wp.min(sched.offset + tid * sched.chunk + sched.chunk, sched.n_items)):
            i = t
            row = int(0)
            if wp.static(HALF) == 2:
                i = sched.order[t]
                row = sched.slab[i]
            xi = body.x[i]
            vi = body.v[i]
            wi = body.omega[i]
            ri = particles.radius[i]
            mi = particles.mass[i]
            mat_i = particles.material[i]
            f = mi * gravity + body.f_ext[i]
            tq = wp.vec3(0.0)
            roll = float(0.0)
            probe = int(-1)
            if wp.static(PROBES) != 0 and probes.count > 0:
                probe = probes.particle_probe[i]
            sig = wp.mat33(0.0)
            load = float(0.0)

            # ---------------- particle-particle (the list), walls (triangle meshes), bonds (the CSR index)
            f, tq, roll, load, sig = pair_contacts(i, xi, vi, wi, ri, mi, mat_i, body, particles, pairs,
                                                   material_count, nbr, bonds, wp.static(CONTACT_BONDED), probes, probe,
                                                   dt, out, wp.static(HALF), row, wp.static(PROBES), wp.static(LOAD),
                                                   f, tq, roll, load, sig)
            if wp.static(PLATES) != 0:
                f, tq, roll, load, sig = wall_contacts_plates(i, xi, vi, wi, ri, mi, mat_i, body.x_comp, pairs,
                                                              material_count, walls, wall_shear, wall_mask, probe, dt,
                                                              row, wp.static(LOAD), f, tq, roll, load, sig)
            else:
                f, tq, roll, load, sig = wall_contacts(i, xi, vi, wi, ri, mi, mat_i, body.x_comp, pairs, material_count,
                                                       walls, wall_shear, wall_mask, probe, dt, row, wp.static(LOAD),
                                                       f, tq, roll, load, sig)
            if use_bonds != 0:
                f, tq, load, sig = bond_forces(i, xi, ri, body.x, particles, bonds, probe, wp.static(LOAD), f, tq, load,
                                               sig)

            if probe >= 0:
                wp.atomic_add(probes.moment_impulse, row * probes.count + probe, sig * dt)
            if wp.static(HALF) != 0:
                wp.atomic_add(out.f, i, f)
                wp.atomic_add(out.torque, i, tq)
                wp.atomic_add(out.rolling, i, roll)
                if wp.static(LOAD) != 0:
                    wp.atomic_add(out.load, i, load)
            else:
                out.f[i] = f
                out.torque[i] = tq
                out.rolling[i] = roll
                out.load[i] = load

    return force_kernel


# --------------------------------------------------------------------------- integration


def force_variant(half: int, probes, contact_bonded: int, contact_load: bool = True,
                  device=None, options: ForceOptions | None = None):
    """The force kernel a launch with these arguments on ``device`` runs (force_kernel_for): launch_forces', and
    the one Solver loads before a CUDA graph capture.  On the CPU plates by their plane and no launch bounds; on
    CUDA as ``options`` say (default options_from_environment())."""
    if device is None or wp.get_device(device).is_cpu:
        plates, blocks = True, 0
    else:
        opts = options if options is not None else options_from_environment()
        plates, blocks = opts.plates, opts.blocks
    return force_kernel_for(half, probes.count > 0, contact_bonded == 0, contact_load, plates, blocks)


def launch_forces(state, model, contacts, bonds, probes, *, dt, use_bonds, contact_bonded, half, chunk, halt, dim,
                  start=0, end=None, walls=None, order=None, contact_load=True, options=None):
    """The force kernel (its variant for ``half``, the probes and contact_bonded: force_kernel_for): contact,
    wall and (use_bonds) gathered bond forces on the particles [start, end) (default
    all) into state.f/torque/rolling/load; the walls' sums into ``walls`` (default model.wall_data); with the
    half list, each pair's reaction on its partner into the same sums.  ``order`` (the slab layout): the particles
    order[start:end] instead, the walls' and probes' sums into the rows of their slabs (contacts.slab).
    ``contact_load`` False: no contact loads summed (state.load's entries stay as they were: the half
    layouts zero them before, the full list writes 0).  ``options``: CUDA's ForceOptions (force_variant)."""
    if (half == 2) != (order is not None):
        raise ValueError(f"launch_forces: half = {half} with order {'given' if order is not None else 'None'}; order "
                         "goes with half = 2")
    kernel = force_variant(half, probes, contact_bonded, contact_load, model.device, options)
    launch(kernel, dim, model.device, body=bodies(state), particles=model.particles, pairs=model.pair_params, material_count=model.material_count,
           gravity=wp.vec3(*model.gravity), nbr=contacts.list, walls=model.wall_data if walls is None else walls,
           wall_shear=contacts.wall_shear,
           wall_mask=contacts.wall_mask, bonds=bonds.data, use_bonds=use_bonds,
           probes=probes, dt=dt, out=sums(state),
           sched=schedule(contacts.slab if order is None else order, contacts.slab,
                          model.particle_count if end is None else end, start, chunk), halt=halt)


@wp.kernel
def zero_sums_kernel(f: wp.array(dtype=wp.vec3), tq: wp.array(dtype=wp.vec3), roll: wp.array(dtype=float),
                     load: wp.array(dtype=float), order: wp.array(dtype=int), n_items: int, offset: int, chunk: int):
    """The force, torque, rolling and load sums of the particles order[offset:n_items] set to zero (the slab
    step's threads each zero the slabs they add to first, dem_warp.slabs; regardless of the halt flag, as
    ``zero_()``)."""
    tid = wp.tid()
    for t in range(offset + tid * chunk, wp.min(offset + tid * chunk + chunk, n_items)):
        i = order[t]
        f[i] = wp.vec3(0.0)
        tq[i] = wp.vec3(0.0)
        roll[i] = 0.0
        load[i] = 0.0


def launch_zero_sums(state, model, *, order, chunk, dim, start, end):
    """zero_sums_kernel over order[start:end]: state.f, torque, rolling and load of those particles zeroed."""
    launch(zero_sums_kernel, dim, model.device, f=state.f, tq=state.torque, roll=state.rolling, load=state.load,
           order=order, n_items=end, offset=start, chunk=chunk)
