"""Walls: prescribed kinematics, which walls a particle may touch, the float64 closest point on a triangle or
a plate's face."""
import warp as wp

from .common import MOTION_FREE, MOTION_SINE, MOTION_VELOCITY, Walls, launch

wp.set_module_options({"enable_backward": False})  # no adjoints: the cold compile is ~5x faster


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
    if kind == MOTION_FREE:  # state, integrated by wall_free_kernel after each step's forces
        off = walls.offset[w]
        vel = walls.velocity[w]
    elif t > 0.0:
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
def wall_free_kernel(time: wp.array(dtype=wp.float64), walls: Walls, gravity: wp.vec3, dt: float,
                     halt: wp.array(dtype=int)):
    """Free walls (rigid bodies that translate, no rotation): one symplectic Euler step from this step's
    particle force, v += dt (F / M + g), offset += dt v, once time >= start_time (held before)."""
    w = wp.tid()
    if halt[0] != 0 or walls.motion[w] != MOTION_FREE:
        return
    if float(time[0]) < walls.start_time[w]:
        return
    vel = walls.velocity[w] + dt * (walls.force[w] * walls.inv_mass[w] + gravity)
    walls.velocity[w] = vel
    walls.offset[w] = walls.offset[w] + dt * vel


@wp.func
def plate_foot(walls: Walls, w: int, p64: wp.vec3d):
    """Whether the foot of the perpendicular from p64 (wall w's mesh frame, float64) lies on wall w's face when
    it is a flat parallelogram (walls.plate[w]; c + s u + t v, s = (p - c) . du and t = (p - c) . dv in [0, 1]),
    and that foot, the face's closest point to p64, p64 - ((p64 - c) . n) n; (0, p64) for any other wall or
    a foot off the face (an edge or corner is then the closest point: the mesh query's)."""
    if walls.plate[w] == 0:
        return int(0), p64
    q64 = p64 - walls.plate_origin[w]
    s = wp.dot(q64, walls.plate_du[w])
    t = wp.dot(q64, walls.plate_dv[w])
    one = wp.float64(1.0)
    zero = wp.float64(0.0)
    if s >= zero and s <= one and t >= zero and t <= one:
        nrm = walls.plate_normal[w]
        return int(1), p64 - nrm * wp.dot(q64, nrm)
    return int(0), p64


@wp.kernel
def wall_mask_kernel(
    x: wp.array(dtype=wp.vec3),
    radius: wp.array(dtype=float),
    walls: Walls,
    margin: float,
    mask: wp.array(dtype=int),
    offset_ref: wp.array(dtype=wp.vec3),
    wall_shear: wp.array(dtype=wp.vec3),
    start: int,
):
    """Bit w of mask[i] set when wall w lies within radius + margin of particle i; the tangential history
    of a wall out of reach is zeroed here, once a build (the force kernel then writes only the candidates').
    Particles start + tid: each writes only its own entries, so disjoint ranges may run at once."""
    i = wp.tid() + start
    bits = int(0)
    for w in range(walls.count):
        p_local = x[i] - walls.offset[w]
        reach = radius[i] + margin
        near = int(0)
        on_face, c64 = plate_foot(walls, w, wp.vec3d(p_local))
        if on_face != 0:  # a plate's face under the particle: its distance is the plane's
            if wp.length(c64 - wp.vec3d(p_local)) < wp.float64(reach):
                near = 1
        else:
            q = wp.mesh_query_point_no_sign(walls.mesh[w], p_local, reach)
            if q.result:
                near = 1
        if near != 0:
            bits = bits | (1 << w)
        else:
            wall_shear[i * walls.count + w] = wp.vec3(0.0)
    mask[i] = bits
    if i < walls.count:
        offset_ref[i] = walls.offset[i]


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


def launch_wall_kinematics(state, model, contacts, *, half_wall_skin, clear_forces):
    """wall_kinematics_kernel on every wall: offsets and velocities at the device time; a wall that moved
    more than half_wall_skin [m] since the last build raises contacts.rebuild_flag; clear_forces zeroes the
    walls' force sums for the step."""
    launch(wall_kinematics_kernel, model.wall_data.count, model.device, time=state.time, walls=model.wall_data,
           offset_ref=contacts.wall_offset_ref, half_wall_skin=half_wall_skin, rebuild=contacts.rebuild_flag,
           clear_forces=clear_forces)


def launch_wall_free(state, model, *, dt, halt):
    """wall_free_kernel: the free walls' step from the force the particles put on them this step (call
    after the walls' force sums are complete, before the clock advances)."""
    launch(wall_free_kernel, model.wall_data.count, model.device, time=state.time, walls=model.wall_data,
           gravity=wp.vec3(*[float(g) for g in model.gravity]), dt=dt, halt=halt)


def launch_wall_mask(state, model, contacts, *, margin, start=0, end=None):
    """wall_mask_kernel: which walls each particle of [start, end) (default all) may touch until the next
    build (within margin [m])."""
    end = model.particle_count if end is None else end
    launch(wall_mask_kernel, end - start, model.device, x=state.x, radius=model.particles.radius,
           walls=model.wall_data, margin=margin, mask=contacts.wall_mask, offset_ref=contacts.wall_offset_ref,
           wall_shear=contacts.wall_shear, start=start)
