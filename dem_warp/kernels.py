"""Warp kernels: wall kinematics, neighbour-list build, forces, bonds, integration.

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
import warp as wp

from .broadphase import GridData, cell_coords, cell_index
from .laws.bond import BondParams, bond_broken, bond_increment
from .laws.contact import hertz_mindlin
from .laws.normal import PairParams
from .laws.rolling import rolling_torque_magnitude

wp.set_module_options({"enable_backward": False})  # no adjoints: the cold compile is ~5x faster

MOTION_FIXED = wp.constant(0)
MOTION_SINE = wp.constant(1)
MOTION_VELOCITY = wp.constant(2)


def launch(kernel, dim: int, device, **named):
    """wp.launch with the kernel's arguments by name: every parameter must be given, none other; two
    arguments of one type cannot be swapped unnoticed (as they can in a positional list)."""
    names = [a.label for a in kernel.adj.args]
    missing = [n for n in names if n not in named]
    extra = [n for n in named if n not in names]
    if missing or extra:
        raise TypeError(f"{kernel.key}: missing arguments {missing}, unknown arguments {extra}")
    wp.launch(kernel, dim=dim, inputs=[named[n] for n in names], device=device)


@wp.struct
class Particles:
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
class Walls:
    count: int
    mesh: wp.array(dtype=wp.uint64)
    """wp.Mesh ids, shape [W]."""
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


@wp.struct
class NeighborList:
    capacity: int
    """Slots per particle K."""
    stride_i: int
    """Slot k of particle i is at i*stride_i + k*stride_k: (K, 1) particle-major (the CPU's, each
    particle's slots together), (1, N) slot-major (CUDA: consecutive threads read consecutive words)."""
    stride_k: int
    count: wp.array(dtype=int)
    """Neighbours of each particle, shape [N]."""
    index: wp.array(dtype=int)
    """Neighbour ids, shape [N*K] (see stride_i)."""
    shear: wp.array(dtype=wp.vec3)
    """Tangential displacement xi of each contact [m], shape [N*K]."""


@wp.func
def nbr_slot(nl: NeighborList, i: int, k: int):
    return i * nl.stride_i + k * nl.stride_k


@wp.struct
class BondList:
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
    count: int
    center: wp.array(dtype=wp.vec3)
    """Probe centres [m], shape [P]."""
    radius: float
    """Radius of the spherical measurement volume [m]."""
    particle_probe: wp.array(dtype=int)
    """Probe that holds each particle's centre (-1: none), shape [N]."""
    moment_impulse: wp.array(dtype=wp.mat33)
    """Integral over time of sum_p sum_c (lever n) (x) F [N m s], shape [P]."""


def make_probes(centers, radius: float, particle_count: int, device) -> Probes:
    """A probe set: ``centers`` [m] (P, 3) (P = 0: none; arrays of one entry keep the kernels' inputs valid),
    ``radius`` [m]."""
    import numpy as np
    pr = Probes()
    pr.count = len(centers)
    pr.center = wp.array(np.asarray(centers, np.float32).reshape(-1, 3) if len(centers) else np.zeros((1, 3), np.float32),
                         dtype=wp.vec3, device=device)
    pr.radius = float(radius)
    pr.particle_probe = wp.full(max(particle_count, 1) if len(centers) else 1, -1, dtype=int, device=device)
    pr.moment_impulse = wp.zeros(max(pr.count, 1), dtype=wp.mat33, device=device)
    return pr


# --------------------------------------------------------------------------- walls


@wp.kernel
def wall_kinematics_kernel(time: wp.array(dtype=wp.float64), walls: Walls, offset_ref: wp.array(dtype=wp.vec3),
                           half_wall_skin: float, rebuild: wp.array(dtype=int), clear_forces: int):
    """Offset and velocity of each wall at ``time``; with clear_forces, zero its force and torque for the
    step about to run (0 in the rebuild after a step, which must leave that step's forces readable)."""
    w = wp.tid()
    t = float(time[0]) - walls.start_time[w]
    kind = walls.motion[w]
    off = wp.vec3(0.0)
    vel = wp.vec3(0.0)
    if t > 0.0:
        if kind == MOTION_SINE:
            om = 2.0 * wp.pi * walls.frequency[w]
            ph = om * t + walls.phase[w]
            off = walls.motion_vector[w] * (wp.sin(ph) - wp.sin(walls.phase[w]))
            vel = walls.motion_vector[w] * (om * wp.cos(ph))
        elif kind == MOTION_VELOCITY:
            off = walls.motion_vector[w] * t
            vel = walls.motion_vector[w]
    walls.offset[w] = off
    walls.velocity[w] = vel
    # a wall that has moved more than half its skin since the last build
    # invalidates the particles' wall-candidate masks
    if wp.length(off - offset_ref[w]) > half_wall_skin:
        rebuild[0] = 1
    if clear_forces != 0:
        walls.force[w] = wp.vec3(0.0)
        walls.torque[w] = wp.vec3(0.0)


@wp.kernel
def advance_time_kernel(time: wp.array(dtype=wp.float64), dt: float, halt: wp.array(dtype=int),
                        steps: wp.array(dtype=int)):
    if halt[0] != 0:
        return
    time[0] = time[0] + wp.float64(dt)
    steps[0] = steps[0] + 1


@wp.kernel
def rebuild_done_kernel(overflow: wp.array(dtype=int), halt: wp.array(dtype=int), rebuilds: wp.array(dtype=int)):
    """In a captured graph: a build that overflowed halts the remaining steps
    (every step kernel returns at once) so the host can grow the list; one
    that did not is counted."""
    if overflow[0] > 0:
        halt[0] = 1
    else:
        rebuilds[0] = rebuilds[0] + 1


@wp.kernel
def copy_list_kernel(src: NeighborList, dst: NeighborList, halt: wp.array(dtype=int), n_items: int, chunk: int):
    """dst = src (same capacity), the used slots only; skipped after an overflow
    so that dst keeps the history the next build matches against."""
    tid = wp.tid()
    if halt[0] != 0:
        return
    for i in range(tid * chunk, wp.min(tid * chunk + chunk, n_items)):
        c = src.count[i]
        dst.count[i] = c
        for k in range(c):
            dst.index[nbr_slot(dst, i, k)] = src.index[nbr_slot(src, i, k)]
            dst.shear[nbr_slot(dst, i, k)] = src.shear[nbr_slot(src, i, k)]


# --------------------------------------------------------------------------- neighbour list


@wp.kernel
def build_neighbors_kernel(
    grid: GridData,
    x: wp.array(dtype=wp.vec3),
    radius: wp.array(dtype=float),
    query_radius: float,
    skin: float,
    nbr_old: NeighborList,
    nbr_new: NeighborList,
    overflow: wp.array(dtype=int),
    x_ref: wp.array(dtype=wp.vec3),
    half: int,
    n_items: int,
    chunk: int,
):
    """Neighbours within R_i + R_j + skin from the 27 cells around each particle
    (broadphase.CellGrid, cell >= query_radius); particles taken in cell order."""
    tid = wp.tid()
    for t in range(tid * chunk, wp.min(tid * chunk + chunk, n_items)):
        i = grid.sorted_ids[t]
        xi = x[i]
        ri = radius[i]
        n_old = nbr_old.count[i]
        count = int(0)
        ci = cell_coords(grid, xi)
        for dx in range(-1, 2):
            for dy in range(-1, 2):
                for dz in range(-1, 2):
                    cell = cell_index(grid, ci[0] + dx, ci[1] + dy, ci[2] + dz)
                    for s in range(grid.cell_start[cell], grid.cell_start[cell + 1]):
                        j = grid.sorted_ids[s]
                        if j != i and (half == 0 or j > i):
                            d = wp.length(x[j] - xi)
                            if d < ri + radius[j] + skin:
                                if count < nbr_new.capacity:
                                    slot = nbr_slot(nbr_new, i, count)
                                    nbr_new.index[slot] = j
                                    xi_t = wp.vec3(0.0)
                                    for k in range(n_old):
                                        if nbr_old.index[nbr_slot(nbr_old, i, k)] == j:
                                            xi_t = nbr_old.shear[nbr_slot(nbr_old, i, k)]
                                    nbr_new.shear[slot] = xi_t
                                count += 1
        if count > nbr_new.capacity:
            wp.atomic_max(overflow, 0, count)
            count = nbr_new.capacity
        nbr_new.count[i] = count
        x_ref[i] = xi


@wp.kernel
def wall_mask_kernel(
    x: wp.array(dtype=wp.vec3),
    radius: wp.array(dtype=float),
    walls: Walls,
    margin: float,
    mask: wp.array(dtype=int),
    offset_ref: wp.array(dtype=wp.vec3),
):
    """Bit w of mask[i] set when wall w lies within radius + margin of particle i."""
    i = wp.tid()
    bits = int(0)
    for w in range(walls.count):
        q = wp.mesh_query_point_no_sign(walls.mesh[w], x[i] - walls.offset[w], radius[i] + margin)
        if q.result:
            bits = bits | (1 << w)
    mask[i] = bits
    if i < walls.count:
        offset_ref[i] = walls.offset[i]


@wp.kernel
def probe_membership_kernel(x: wp.array(dtype=wp.vec3), probes: Probes):
    i = wp.tid()
    found = int(-1)
    r2 = probes.radius * probes.radius
    for p in range(probes.count):
        if wp.length_sq(x[i] - probes.center[p]) < r2:
            found = p
    probes.particle_probe[i] = found


# --------------------------------------------------------------------------- bonds


@wp.kernel
def bond_kernel(
    x: wp.array(dtype=wp.vec3),
    v: wp.array(dtype=wp.vec3),
    omega: wp.array(dtype=wp.vec3),
    radius: wp.array(dtype=float),
    bonds: BondList,
    params: BondParams,
    dt: float,
    direct: int,
    f_out: wp.array(dtype=wp.vec3),
    t_out: wp.array(dtype=wp.vec3),
    load_out: wp.array(dtype=float),
    probes: Probes,
    n_items: int,
    offset: int,
    chunk: int,
    halt: wp.array(dtype=int),
    broken_slot: int,
):
    """Update each bond; write its force and end torques (direct = 0: the force
    kernel gathers them), or add them to both particles (direct = 1: the CPU,
    serial and so deterministic; the outputs were zeroed before)."""
    tid = wp.tid()
    if halt[0] != 0:
        return
    for b in range(offset + tid * chunk, wp.min(offset + tid * chunk + chunk, n_items)):
        if bonds.active[b] == 0:
            continue
        i = bonds.i[b]
        j = bonds.j[b]
        d = x[j] - x[i]
        dist = wp.length(d)
        n = d / dist
        ri = radius[i]
        rj = radius[j]
        # bond point on the centre line, split in the ratio of the radii
        li = dist * ri / (ri + rj)
        lj = dist - li
        v_rel = v[i] - v[j] + wp.cross(omega[i] * li + omega[j] * lj, n)
        w_rel = omega[i] - omega[j]
        fn, ft, mn, mt = bond_increment(bonds.fn[b], bonds.ft[b], bonds.mn[b], bonds.mt[b], n, v_rel, w_rel, dt, params)
        if bond_broken(fn, ft, mn, mt, params):
            bonds.active[b] = 0
            wp.atomic_add(bonds.broken_count, broken_slot, 1)
            fn = 0.0
            ft = wp.vec3(0.0)
            mn = 0.0
            mt = wp.vec3(0.0)
        bonds.fn[b] = fn
        bonds.ft[b] = ft
        bonds.mn[b] = mn
        bonds.mt[b] = mt
        f_i = -fn * n + ft
        m_i = mn * n + mt
        t_i = m_i + wp.cross(li * n, ft)
        t_j = -m_i + wp.cross(lj * n, ft)
        if direct != 0:
            if bonds.active[b] != 0:
                wp.atomic_add(f_out, i, f_i)
                wp.atomic_add(f_out, j, -f_i)
                wp.atomic_add(t_out, i, t_i)
                wp.atomic_add(t_out, j, t_j)
                lf = wp.length(f_i)
                wp.atomic_add(load_out, i, lf)
                wp.atomic_add(load_out, j, lf)
                if probes.count > 0:
                    pi = probes.particle_probe[i]
                    if pi >= 0:
                        wp.atomic_add(probes.moment_impulse, pi, wp.outer(li * n, f_i) * dt)
                    pj = probes.particle_probe[j]
                    if pj >= 0:
                        wp.atomic_add(probes.moment_impulse, pj, wp.outer(lj * n, f_i) * dt)
        else:
            bonds.force_i[b] = f_i
            bonds.torque_i[b] = t_i
            bonds.torque_j[b] = t_j


# --------------------------------------------------------------------------- forces


@wp.func
def bonded_pair(bonds: BondList, i: int, j: int):
    """1 when particles i and j share an intact bond (a scan of i's CSR bond entries)."""
    found = int(0)
    for e in range(bonds.particle_start[i], bonds.particle_start[i + 1]):
        code = bonds.particle_entry[e]
        b = code / 2
        partner = bonds.j[b]
        if code % 2 == 1:
            partner = bonds.i[b]
        if partner == j and bonds.active[b] != 0:
            found = 1
    return found


def launch_bonds(state, model, bonds, probes, *, dt, direct, chunk, halt, dim, start=0, end=None, broken_slot=0):
    """bond_kernel over the bonds [start, end) of ``bonds`` (Bonds; default all): forces into
    state.f/torque/load when ``direct``; a bond that breaks counts into bonds.data.broken_count[broken_slot]."""
    launch(bond_kernel, dim, model.device, x=state.x, v=state.v, omega=state.omega, radius=model.particles.radius,
           bonds=bonds.data, params=bonds.params, dt=dt, direct=direct, f_out=state.f, t_out=state.torque,
           load_out=state.load, probes=probes, n_items=bonds.count if end is None else end, offset=start,
           chunk=chunk, halt=halt, broken_slot=broken_slot)


@wp.func
def closest_point_triangle64(p: wp.vec3d, a: wp.vec3d, b: wp.vec3d, c: wp.vec3d):
    """Closest point to p on the triangle abc, in float64 (Ericson, Real-Time Collision Detection, 5.1.5)."""
    zero = wp.float64(0.0)
    ab = b - a
    ac = c - a
    ap = p - a
    d1 = wp.dot(ab, ap)
    d2 = wp.dot(ac, ap)
    if d1 <= zero and d2 <= zero:
        return a
    bp = p - b
    d3 = wp.dot(ab, bp)
    d4 = wp.dot(ac, bp)
    if d3 >= zero and d4 <= d3:
        return b
    vc = d1 * d4 - d3 * d2
    if vc <= zero and d1 >= zero and d3 <= zero:
        return a + ab * (d1 / (d1 - d3))
    cp = p - c
    d5 = wp.dot(ab, cp)
    d6 = wp.dot(ac, cp)
    if d6 >= zero and d5 <= d6:
        return c
    vb = d5 * d2 - d1 * d6
    if vb <= zero and d2 >= zero and d6 <= zero:
        return a + ac * (d2 / (d2 - d6))
    va = d3 * d6 - d5 * d4
    if va <= zero and (d4 - d3) >= zero and (d5 - d6) >= zero:
        return b + (c - b) * ((d4 - d3) / ((d4 - d3) + (d5 - d6)))
    denom = wp.float64(1.0) / (va + vb + vc)
    return a + ab * (vb * denom) + ac * (vc * denom)


@wp.kernel
def force_kernel(
    x: wp.array(dtype=wp.vec3),
    x_comp: wp.array(dtype=wp.vec3),
    v: wp.array(dtype=wp.vec3),
    omega: wp.array(dtype=wp.vec3),
    f_ext: wp.array(dtype=wp.vec3),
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
    contact_bonded: int,
    probes: Probes,
    dt: float,
    f_out: wp.array(dtype=wp.vec3),
    t_out: wp.array(dtype=wp.vec3),
    roll_out: wp.array(dtype=float),
    load_out: wp.array(dtype=float),
    half: int,
    n_items: int,
    offset: int,
    chunk: int,
    halt: wp.array(dtype=int),
):
    """Forces and torques on each particle.

    half = 0: the neighbour list is full and each particle gathers its own
    forces (GPU: no atomics, deterministic).  half = 1: the list holds each
    pair once (j > i) and the pair's reaction is added to j (the CPU, which
    runs the threads one after another, so the sum is still deterministic);
    the outputs must then be zeroed before the launch.
    """
    tid = wp.tid()
    if halt[0] != 0:
        return
    for i in range(offset + tid * chunk, wp.min(offset + tid * chunk + chunk, n_items)):
        xi = x[i]
        vi = v[i]
        wi = omega[i]
        ri = particles.radius[i]
        mi = particles.mass[i]
        mat_i = particles.material[i]
        f = mi * gravity + f_ext[i]
        tq = wp.vec3(0.0)
        roll = float(0.0)
        probe = int(-1)
        if probes.count > 0:
            probe = probes.particle_probe[i]
        sig = wp.mat33(0.0)
        load = float(0.0)

        # ---------------- particle-particle (full list, gather)
        for k in range(nbr.count[i]):
            slot = nbr_slot(nbr, i, k)
            j = nbr.index[slot]
            d = x[j] - xi
            dist = wp.length(d)
            rj = particles.radius[j]
            delta = ri + rj - dist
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
                v_rel = vi - v[j] + wp.cross(wi * li + omega[j] * lj, n)
                fc, ft, fp, xi_t = hertz_mindlin(delta, n, v_rel, nbr.shear[slot], dt, pp, r_star, m_star)
                nbr.shear[slot] = xi_t
                f += fc
                load += wp.length(fc)
                tq += wp.cross(li * n, ft)
                roll += rolling_torque_magnitude(pp.mu_r, fp, li)
                if probe >= 0:
                    sig += wp.outer(li * n, fc)
                if half != 0:
                    wp.atomic_add(f_out, j, -fc)
                    wp.atomic_add(t_out, j, wp.cross(lj * n, ft))
                    wp.atomic_add(roll_out, j, rolling_torque_magnitude(pp.mu_r, fp, lj))
                    wp.atomic_add(load_out, j, wp.length(fc))
                    if probes.count > 0:
                        pj = probes.particle_probe[j]
                        if pj >= 0:
                            wp.atomic_add(probes.moment_impulse, pj, wp.outer(lj * n, fc) * dt)
            else:
                nbr.shear[slot] = wp.vec3(0.0)

        # ---------------- walls (triangle meshes, one contact per wall)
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
                        load += wp.length(fc)
                        tq += wp.cross(dist * n, ft)
                        roll += rolling_torque_magnitude(pp.mu_r, fp, dist)
                        if probe >= 0:
                            sig += wp.outer(dist * n, fc)
                        # reaction on the wall, torque about its (moving) frame origin
                        wp.atomic_add(walls.force, w, -fc)
                        wp.atomic_add(walls.torque, w, wp.cross(c, -fc))
                        wp.atomic_add(walls.impulse, w, -fc * dt)
                        sn = walls.sense_normal[w]
                        if wp.length_sq(sn) > 0.0:
                            # contact on the sensing face: particle lies outside it along sn
                            if wp.dot(-n, sn) > 0.7071:
                                wp.atomic_add(walls.face_impulse, w, wp.dot(fc, sn) * dt)
            if touching == 0:
                wall_shear[hslot] = wp.vec3(0.0)

        # ---------------- bonds (gather through the CSR index)
        if use_bonds != 0:
            for e in range(bonds.particle_start[i], bonds.particle_start[i + 1]):
                code = bonds.particle_entry[e]
                b = code / 2
                if bonds.active[b] != 0:
                    fb = bonds.force_i[b]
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

        if probe >= 0:
            wp.atomic_add(probes.moment_impulse, probe, sig * dt)
        if half != 0:
            wp.atomic_add(f_out, i, f)
            wp.atomic_add(t_out, i, tq)
            wp.atomic_add(roll_out, i, roll)
            wp.atomic_add(load_out, i, load)
        else:
            f_out[i] = f
            t_out[i] = tq
            roll_out[i] = roll
            load_out[i] = load


# --------------------------------------------------------------------------- integration


@wp.func
def kahan_add(s: wp.vec3, c: wp.vec3, inc: wp.vec3):
    """Compensated sum s + inc; c carries the low-order bits lost so far."""
    y = inc - c
    t = s + y
    c_new = (t - s) - y
    return t, c_new


def launch_forces(state, model, contacts, bonds, probes, *, dt, use_bonds, contact_bonded, half, chunk, halt, dim,
                  start=0, end=None, walls=None):
    """force_kernel: contact, wall and (use_bonds) gathered bond forces on the particles [start, end) (default
    all) into state.f/torque/rolling/load; the walls' sums into ``walls`` (default model.wall_data)."""
    launch(force_kernel, dim, model.device, x=state.x, x_comp=state.x_comp, v=state.v, omega=state.omega,
           f_ext=state.f_ext,
           particles=model.particles, pairs=model.pair_params, material_count=model.material_count,
           gravity=wp.vec3(*model.gravity), nbr=contacts.list, walls=model.wall_data if walls is None else walls,
           wall_shear=contacts.wall_shear,
           wall_mask=contacts.wall_mask, bonds=bonds.data, use_bonds=use_bonds, contact_bonded=contact_bonded,
           probes=probes, dt=dt, f_out=state.f, t_out=state.torque, roll_out=state.rolling, load_out=state.load,
           half=half, n_items=model.particle_count if end is None else end, offset=start, chunk=chunk, halt=halt)


@wp.kernel
def integrate_kernel(
    x: wp.array(dtype=wp.vec3),
    v: wp.array(dtype=wp.vec3),
    omega: wp.array(dtype=wp.vec3),
    x_comp: wp.array(dtype=wp.vec3),
    v_comp: wp.array(dtype=wp.vec3),
    f: wp.array(dtype=wp.vec3),
    tq: wp.array(dtype=wp.vec3),
    roll: wp.array(dtype=float),
    particles: Particles,
    damping: float,
    dt: float,
    x_ref: wp.array(dtype=wp.vec3),
    half_skin_sq: float,
    rebuild: wp.array(dtype=int),
    n_items: int,
    offset: int,
    chunk: int,
    halt: wp.array(dtype=int),
):
    """Semi-implicit (symplectic) Euler: v += F/m dt, x += v dt.

    Position and velocity are float32 with Kahan-compensated updates: at
    x ~ 1 m one float32 ulp is 6e-8 m, larger than v dt of a particle moving
    at 1 mm/s with dt = 4e-5 s; without compensation such motion would be
    lost (and small constant accelerations rounded with a bias).

    ``damping`` is Cundall's local non-viscous damping (0 = off, as in EDEM);
    it is only meant for quasi-static relaxation.
    """
    tid = wp.tid()
    if halt[0] != 0:
        return
    for i in range(offset + tid * chunk, wp.min(offset + tid * chunk + chunk, n_items)):
        im = particles.inv_mass[i]
        vi = v[i]
        if im > 0.0:
            fi = f[i]
            ti = tq[i]
            wi = omega[i]
            if damping > 0.0:
                for c in range(3):
                    fi[c] = fi[c] - damping * wp.abs(fi[c]) * wp.sign(vi[c])
                    ti[c] = ti[c] - damping * wp.abs(ti[c]) * wp.sign(wi[c])
            vi, vc = kahan_add(vi, v_comp[i], fi * (im * dt))
            v_comp[i] = vc
            ii = particles.inv_inertia[i]
            w_new = wi + ti * (ii * dt)
            # rolling friction: constant torque against omega_hat (the spin at the
            # start of the step, or the trial spin when at rest); it can stop the
            # spin within a step but never reverse it, so it also holds a ball at rest
            m_r = roll[i]
            axis = wi
            if wp.length_sq(axis) == 0.0:
                axis = w_new
            wl = wp.length(axis)
            if m_r > 0.0 and wl > 0.0:
                axis = axis / wl
                dw = m_r * ii * dt
                comp = wp.dot(w_new, axis)
                if comp > 0.0:
                    w_new = w_new - wp.min(dw, comp) * axis
            v[i] = vi
            omega[i] = w_new
        xi, xc = kahan_add(x[i], x_comp[i], vi * dt)
        x[i] = xi
        x_comp[i] = xc
        if wp.length_sq(xi - x_ref[i]) > half_skin_sq:
            rebuild[0] = 1


def launch_integrate(state, model, contacts, *, damping, dt, chunk, halt, dim, start=0, end=None):
    """integrate_kernel: one symplectic Euler step of the particles [start, end) (default all); flags a
    rebuild past half the skin."""
    launch(integrate_kernel, dim, model.device, x=state.x, v=state.v, omega=state.omega, x_comp=state.x_comp,
           v_comp=state.v_comp, f=state.f, tq=state.torque, roll=state.rolling, particles=model.particles,
           damping=damping, dt=dt, x_ref=contacts.x_ref, half_skin_sq=(0.5 * contacts.skin) ** 2,
           rebuild=contacts.rebuild_flag, n_items=model.particle_count if end is None else end, offset=start,
           chunk=chunk, halt=halt)
