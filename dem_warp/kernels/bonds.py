"""Bonds: the bond kernel (state, force and torques of each bond, breakage) and its launcher."""
import warp as wp

from ..laws.bond import BondParams, bond_broken, bond_increment
from .common import (STEP_MODULE_OPTIONS, Bodies, BondList, Probes, Schedule, Sums, bodies, launch, schedule,
                     sums)

wp.set_module_options(STEP_MODULE_OPTIONS)  # no adjoints; -O3 and fused multiply-adds on the CPU (kernels.common)


@wp.kernel
def bond_kernel(
    body: Bodies,
    radius: wp.array(dtype=float),
    bonds: BondList,
    params: BondParams,
    dt: float,
    direct: int,
    out: Sums,
    want_load: int,
    probes: Probes,
    sched: Schedule,
    use_order: int,
    halt: wp.array(dtype=int),
    broken_slot: int,
):
    """Update each bond; write its force and end torques (direct = 0: the force
    kernel gathers them), or add them to both particles (direct = 1: the CPU,
    serial and so deterministic; the outputs were zeroed before).  use_order = 1
    (the threaded slab layout): work item t is bond order[t], its probe sums
    into the row of its lower slab (the work items: ``sched``, its slab the particles')."""
    tid = wp.tid()
    if halt[0] != 0:
        return
    x, v, omega = body.x, body.v, body.omega
    f_out, t_out, load_out = out.f, out.torque, out.load
    order, slab = sched.order, sched.slab
    for t in range(sched.offset + tid * sched.chunk, wp.min(sched.offset + tid * sched.chunk + sched.chunk,
                                                           sched.n_items)):
        b = t
        if use_order != 0:
            b = order[t]
        if bonds.active[b] == 0:
            continue
        i = bonds.i[b]
        j = bonds.j[b]
        row = int(0)
        if use_order != 0:
            row = wp.min(slab[i], slab[j])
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
                if want_load != 0:
                    lf = wp.length(f_i)
                    wp.atomic_add(load_out, i, lf)
                    wp.atomic_add(load_out, j, lf)
                if probes.count > 0:
                    pi = probes.particle_probe[i]
                    if pi >= 0:
                        wp.atomic_add(probes.moment_impulse, row * probes.count + pi, wp.outer(li * n, f_i) * dt)
                    pj = probes.particle_probe[j]
                    if pj >= 0:
                        wp.atomic_add(probes.moment_impulse, row * probes.count + pj, wp.outer(lj * n, f_i) * dt)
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


def launch_bonds(state, model, bonds, probes, *, dt, direct, chunk, halt, dim, start=0, end=None, broken_slot=0,
                 order=None, slab=None, contact_load=True):
    """bond_kernel over the bonds [start, end) of ``bonds`` (Bonds; default all): forces into
    state.f/torque/load when ``direct``; a bond that breaks counts into bonds.data.broken_count[broken_slot].
    ``order`` and ``slab`` (the slab layout): the bonds order[start:end], probe sums in the rows of the slabs;
    ``contact_load`` False: the bond forces' magnitudes not added to state.load."""
    launch(bond_kernel, dim, model.device, body=bodies(state), radius=model.particles.radius,
           bonds=bonds.data, params=bonds.params, dt=dt, direct=direct, out=sums(state),
           want_load=int(contact_load), probes=probes,
           sched=schedule(bonds.data.i if order is None else order, bonds.data.i if slab is None else slab,
                          bonds.count if end is None else end, start, chunk),
           use_order=int(order is not None), halt=halt, broken_slot=broken_slot)
