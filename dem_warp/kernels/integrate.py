"""Integration: symplectic Euler with compensated (Kahan) sums, and the device clock."""
import warp as wp

from .common import STEP_MODULE_OPTIONS, Bodies, Particles, Schedule, Sums, bodies, launch, schedule, sums

wp.set_module_options(STEP_MODULE_OPTIONS)  # no adjoints; -O3 and fused multiply-adds on the CPU (kernels.common)


@wp.kernel
def advance_time_kernel(time: wp.array(dtype=wp.float64), dt: float, halt: wp.array(dtype=int),
                        steps: wp.array(dtype=int)):
    """The device clock time[0] [s] += dt and the step counter + 1 (unless the step halted)."""
    if halt[0] != 0:
        return
    time[0] = time[0] + wp.float64(dt)
    steps[0] = steps[0] + 1


@wp.func
def kahan_add(s: wp.vec3, c: wp.vec3, inc: wp.vec3):
    """Compensated sum s + inc; c carries the low-order bits lost so far."""
    y = inc - c
    t = s + y
    c_new = (t - s) - y
    return t, c_new


@wp.kernel
def integrate_kernel(
    body: Bodies,
    v_comp: wp.array(dtype=wp.vec3),
    sums: Sums,
    particles: Particles,
    damping: float,
    dt: float,
    x_ref: wp.array(dtype=wp.vec3),
    half_skin_sq: float,
    rebuild: wp.array(dtype=int),
    sched: Schedule,
    use_order: int,
    halt: wp.array(dtype=int),
):
    """Semi-implicit (symplectic) Euler: v += F/m dt, x += v dt; work item t is particle t, or with
    use_order particle order[t] (the slab layout's integration of its completed slabs, dem_warp.slabs).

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
    x, v, omega, x_comp = body.x, body.v, body.omega, body.x_comp
    f, tq, roll = sums.f, sums.torque, sums.rolling
    order = sched.order
    for t in range(sched.offset + tid * sched.chunk, wp.min(sched.offset + tid * sched.chunk + sched.chunk,
                                                           sched.n_items)):
        i = t
        if use_order != 0:
            i = order[t]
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
            # start of the step, or the trial spin when the particle is at rest); it
            # can stop the spin within a step but never reverse it, so it also holds
            # a ball at rest.  "At rest": a start spin the friction could stop within
            # this step (|omega| <= dw) -- not only exactly zero: the spin a stopped
            # particle keeps is a rounding residue of random direction, and taken as
            # the axis it let a torque below the friction limit spin the particle up
            # about the other two axes (tests/test_walls_rolling.py)
            m_r = roll[i]
            dw = m_r * ii * dt
            axis = wi
            at_rest = wp.length(wi) <= dw
            if at_rest:
                axis = w_new
            wl = wp.length(axis)
            if m_r > 0.0 and wl > 0.0:
                axis = axis / wl
                comp = wp.dot(w_new, axis)
                if at_rest and comp <= dw:
                    w_new = wp.vec3(0.0)  # held: the torque is below the friction limit
                elif comp > 0.0:
                    w_new = w_new - wp.min(dw, comp) * axis
            v[i] = vi
            omega[i] = w_new
        xi, xc = kahan_add(x[i], x_comp[i], vi * dt)
        x[i] = xi
        x_comp[i] = xc
        if wp.length_sq(xi - x_ref[i]) > half_skin_sq:
            rebuild[0] = 1


def launch_integrate(state, model, contacts, *, damping, dt, chunk, halt, dim, start=0, end=None, order=None):
    """integrate_kernel: one symplectic Euler step of the particles [start, end) (default all), or of
    order[start:end]; flags a rebuild past half the skin."""
    launch(integrate_kernel, dim, model.device, body=bodies(state), v_comp=state.v_comp, sums=sums(state),
           particles=model.particles, damping=damping, dt=dt, x_ref=contacts.x_ref,
           half_skin_sq=(0.5 * contacts.skin) ** 2, rebuild=contacts.rebuild_flag,
           sched=schedule(contacts.slab if order is None else order, contacts.slab,
                          model.particle_count if end is None else end, start, chunk),
           use_order=int(order is not None), halt=halt)


def launch_advance_time(state, model, *, dt, halt, steps):
    """advance_time_kernel: the device clock state.time [s] and the step counter ``steps`` advance by one step."""
    launch(advance_time_kernel, 1, model.device, time=state.time, dt=dt, halt=halt, steps=steps)
