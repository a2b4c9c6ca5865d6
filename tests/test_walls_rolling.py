"""Rolling friction, moving mesh walls, tangential history across rebuilds."""
import math

import numpy as np
import pytest

import dem_warp as dw
from dem_warp import geometry

from helpers import builder, floor

G = 9.81
# a soft soil-like sphere: Rayleigh step ~5e-4 s for R = 1 cm keeps the tests short
SOFT = (2600.0, 1.0e7, 0.3)


def sphere_on_floor(device, *, mu_s, mu_r, e=0.5, v0=(0.0, 0.0, 0.0), w0=(0.0, 0.0, 0.0), motion=None, r=0.01,
                    gravity=(0.0, 0.0, -G)):
    b = builder({"s": SOFT, "w": (7800.0, 7.0e10, 0.3, True)}, {("s", "s"): (e, mu_s, mu_r), ("s", "w"): (e, mu_s, mu_r)},
                gravity=gravity)
    floor(b, "w", motion=motion)
    m = SOFT[0] * 4 / 3 * math.pi * r**3
    e_star = 2 * SOFT[1] * 1.3 / (1 - 0.09)
    delta0 = (0.75 * m * G / (e_star * math.sqrt(r))) ** (2 / 3)  # static Hertz overlap
    b.add_particles([[0.0, 0.0, r - delta0]], r, "s", velocity=[v0])
    model = b.finalize(device)
    state = model.state()
    state.omega.assign(np.array([w0], dtype=np.float32))
    dt = 0.1 * model.rayleigh_time_step()
    solver = dw.Solver(model, dt=dt)
    return model, state, solver, solver.contacts(state), delta0


def test_rolling_friction_deceleration(device):
    """A sphere rolling without slip decelerates at a = mu_r g l^2 / (0.4 R^2 + l^2)
    (l = R - delta: the lever of both the friction force and the rolling torque;
    5/7 mu_r g for l = R)."""
    r, v0, mu_r = 0.01, 0.5, 0.05
    model, state, solver, c, delta0 = sphere_on_floor(device, mu_s=0.8, mu_r=mu_r, v0=(v0, 0, 0),
                                                      w0=(0, v0 / 0.01, 0), r=r)
    lv = r - delta0
    # let the start-up transient (slight slip, contact settling) die out, then measure
    for _ in range(int(0.02 / solver.dt)):
        solver.step(state, c)
    va, ta = state.v.numpy()[0, 0], state.t
    for _ in range(int(0.2 / solver.dt)):
        solver.step(state, c)
    v1, t1 = state.v.numpy()[0, 0], state.t
    a_ref = mu_r * G * lv**2 / (0.4 * r**2 + lv**2)
    a = (va - v1) / (t1 - ta)
    assert a == pytest.approx(a_ref, rel=0.01)
    # still rolling without slip: v = omega l
    assert state.omega.numpy()[0, 1] * lv == pytest.approx(v1, rel=0.01)


def test_rolling_friction_off_keeps_rolling(device):
    model, state, solver, c, _ = sphere_on_floor(device, mu_s=0.8, mu_r=0.0, v0=(0.5, 0, 0), w0=(0, 50.0, 0))
    for _ in range(int(0.05 / solver.dt)):
        solver.step(state, c)
    assert state.v.numpy()[0, 0] == pytest.approx(0.5, rel=2e-3)


def test_belt_spins_up_sphere_to_two_sevenths(device):
    """Plate moving at constant V under a sphere at rest (mu_r = 0): angular
    momentum about the contact line is conserved (zero), so pure rolling sets
    in at v = 2V/7 -- only if the wall velocity enters the contact law."""
    V = 0.2
    model, state, solver, c, _ = sphere_on_floor(device, mu_s=0.5, mu_r=0.0,
                                                 motion=dw.Motion(kind="velocity", velocity=(V, 0, 0)))
    for _ in range(int(0.1 / solver.dt)):
        solver.step(state, c)
    assert state.v.numpy()[0, 0] == pytest.approx(2 * V / 7, rel=0.01)


def test_particle_follows_oscillating_plate_and_wall_force(device):
    """A sphere resting on a plate oscillating vertically (peak acceleration
    0.4 g) moves with it: its velocity tracks the plate's v(t) = A w cos(w t).
    The force reported on the wall equals minus the contact force on the
    particle (F_contact = f - m g) every step."""
    A, f = 0.001, 10.0
    model, state, solver, c, _ = sphere_on_floor(
        device, mu_s=0.5, mu_r=0.1, motion=dw.Motion(kind="sine", amplitude=A, direction=(0, 0, 1), frequency=f))
    m = model.mass_np[0]
    om = 2 * np.pi * f
    errs = []
    for k in range(int(0.25 / solver.dt)):
        solver.step(state, c)
        fw = model.wall_data.force.numpy()[0]
        fp = state.f.numpy()[0]
        np.testing.assert_allclose(fw, -(fp - m * np.array([0, 0, -G])), rtol=1e-4, atol=1e-7 * m * G)
        t = state.t
        if t > 0.05:
            errs.append(state.v.numpy()[0, 2] - A * om * np.cos(om * (t - solver.dt)))
    assert np.max(np.abs(errs)) < 0.05 * A * om


def test_history_survives_rebuild_no_creep(device):
    """A sphere resting on a slope (gravity tilted by theta, tan(theta) = 0.3
    below mu_s = mu_r = 0.5) made of a fixed large particle, with the
    neighbour list rebuilt every step: with the tangential spring carried
    across rebuilds it stays put; reset at each rebuild, it would slide."""
    theta = math.atan(0.3)
    g = (G * math.sin(theta), 0.0, -G * math.cos(theta))
    R_big, r = 1.0, 0.01
    b = builder({"s": SOFT}, {("s", "s"): (0.3, 0.5, 0.5)}, gravity=g)
    b.add_particles([[0, 0, -R_big]], R_big, "s", fixed=True)
    b.add_particles([[0, 0, r - 1e-6]], r, "s")
    model = b.finalize(device)
    state = model.state()
    solver = dw.Solver(model, dt=0.1 * model.rayleigh_time_step(), skin=0.002)
    c = solver.contacts(state)
    for _ in range(int(0.02 / solver.dt)):  # settle onto the slope
        solver.step(state, c)
    x0 = state.x.numpy()[1].astype(float)
    n_before = c.rebuild_count
    steps = int(0.1 / solver.dt)
    for _ in range(steps):
        solver.step(state, c)
        solver.rebuild(state, c)
    assert c.rebuild_count - n_before >= steps
    creep = np.linalg.norm(state.x.numpy()[1].astype(float) - x0)
    # with the history reset at every rebuild the sphere creeps ~0.4 mm here
    assert creep < 1e-6


def test_particle_inside_a_thin_closed_wall_is_found(device):
    """A 4 mm particle whose centre sits inside a 5 mm board is reported by id,
    also after the board has moved; plates (no volume) never hold one."""
    b = builder({"s": (2600.0, 9.6e6, 0.27), "w": (7865.0, 7e8, 0.35)}, {("s", "s"): (0.25, 0.42, 0.14),
                                                                       ("s", "w"): (0.51, 0.32, 0.09)})
    bv, bt = geometry.box([0.05, 0.05, 0.05], [0.0025, 0.025, 0.02])
    b.add_wall(dw.Wall("board", bv, bt, "w", motion=dw.Motion(kind="velocity", velocity=(1.0, 0, 0))))
    fv, ft = geometry.plate([0.05, 0.05, 0.0], [0.1, 0, 0], [0, 0.1, 0])
    b.add_wall(dw.Wall("floor", fv, ft, "w"))
    x = np.array([[0.0501, 0.05, 0.05], [0.0530, 0.05, 0.05], [0.02, 0.05, 0.004], [0.0501, 0.07, 0.0705]])  # just above the board (top at 0.07)
    b.add_particles(x, 0.004, "s")
    model = b.finalize(device)
    found = model.particles_inside_walls(x)
    assert list(found) == ["board"] and found["board"].tolist() == [0]  # 3.0 mm off-centre: outside (half 2.5)
    model.wall_data.offset.assign(np.array([[0.003, 0, 0], [0, 0, 0]], np.float32))  # the board moved 3 mm
    assert model.particles_inside_walls(x)["board"].tolist() == [1]


def test_rolling_torque_follows_the_own_spin_convention(device):
    """EDEM's constant directional torque (docs/physics.md): each particle of a contact gets
    |tau_r| = mu_r F_n l_i (l_i = R_i - delta/2, its own lever) whatever its partner's spin.
    Two equal spheres spinning alike: LIGGGHTS' cdt (relative spin, R* = R/2) would give none."""
    from dem_warp.materials import Material, effective_youngs
    R, d, mu_r = 0.004, 1e-5, 0.14
    soil = (2600.0, 9.6e6, 0.27)
    b = builder({"s": soil}, {("s", "s"): (0.25, 0.42, mu_r)})
    b.add_particles([[0, 0, 0], [2 * R - d, 0, 0]], R, "s", fixed=True)
    model = b.finalize(device)
    state = model.state()
    state.omega.assign(np.array([[0, 0, 3.0], [0, 0, 3.0]], np.float32))  # the same spin: relative spin 0
    solver = dw.Solver(model, dt=1e-6)
    c = solver.contacts(state)
    solver.step(state, c)
    m = Material("s", *soil)
    f_n = 4.0 / 3.0 * effective_youngs(m, m) * math.sqrt(R / 2) * d ** 1.5  # Hertz; at rest: no damping
    expected = mu_r * f_n * (R - 0.5 * d)
    # float32 overlap d at x = 8e-3 m: ulp 9.3e-10 m -> d to 1e-4, F ~ d^1.5 to 1.5e-4
    np.testing.assert_allclose(state.rolling.numpy(), [expected, expected], rtol=5e-4)


@pytest.mark.parametrize("noise_axis", [(1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.6, 0.0, 0.8)])
def test_rolling_friction_holds_a_stopped_particle_whatever_its_rounding_spin(device, noise_axis):
    """A particle the rolling friction has stopped keeps a spin of rounding size (1e-7 rad/s) in some
    direction.  A torque T below the friction limit M_r then must leave it at rest: omega = 0 after the
    step (|T| ii dt = 2.9 rad/s < M_r ii dt = 4.4 rad/s).  Taken as the friction's axis, the residue's
    random direction let T spin the particle up about the other axes (at |T| ii dt in the worst case)."""
    import warp as wp

    from dem_warp import kernels as K
    b = builder({"s": SOFT}, {("s", "s"): (0.5, 0.5, 0.1)}, gravity=(0.0, 0.0, 0.0))
    b.add_particles([[0.0, 0.0, 0.0]], 0.004, "s")
    model = b.finalize(device)
    state = model.state()
    solver = dw.Solver(model, dt=2e-5)
    c = solver.contacts(state)
    inertia = 1.0 / float(model.particles.inv_inertia.numpy()[0])
    torque = 2.9 * inertia / solver.dt * np.array([0.0, 0.0, 1.0])  # |T| ii dt = 2.9 rad/s about z
    m_r = 4.4 * inertia / solver.dt
    state.omega.assign(np.array([1e-7 * np.asarray(noise_axis)], np.float32))
    state.torque.assign(np.array([torque], np.float32))
    state.rolling.assign(np.array([m_r], np.float32))
    state.f.zero_()
    K.launch_integrate(state, model, c, damping=0.0, dt=solver.dt, chunk=solver.chunk, halt=solver._no_halt, dim=1)
    wp.synchronize_device(device)
    np.testing.assert_array_equal(state.omega.numpy()[0], np.zeros(3, np.float32))
    # above the limit the friction takes M_r ii dt off the trial spin: omega = (2.9 + 3.0 - 4.4) rad/s about z
    state.omega.assign(np.array([1e-7 * np.asarray(noise_axis)], np.float32))
    state.torque.assign(np.array([torque * (5.9 / 2.9)], np.float32))
    K.launch_integrate(state, model, c, damping=0.0, dt=solver.dt, chunk=solver.chunk, halt=solver._no_halt, dim=1)
    w = state.omega.numpy()[0]
    assert w[2] == pytest.approx(1.5, rel=1e-4) and abs(w[0]) < 1e-4 and abs(w[1]) < 1e-4


def test_wall_history_is_cleared_once_the_wall_is_out_of_reach(device):
    """A sphere sliding on a floor builds a tangential history; lifted far above it, the next build drops
    the floor from its candidates and zeroes that history (the force kernel writes only candidates' history):
    |xi| = 0 exactly, as before a first contact."""
    r = 0.01
    b = builder({"s": SOFT}, {("s", "s"): (0.3, 0.5, 0.1)}, gravity=(0.0, 0.0, -G))
    floor(b, "s", size=2.0, z=0.0)
    b.add_particles([[1.0, 1.0, r - 1e-5]], r, "s", velocity=[[0.01, 0.0, 0.0]])
    model = b.finalize(device)
    state = model.state()
    solver = dw.Solver(model, dt=0.05 * model.rayleigh_time_step())
    c = solver.contacts(state)
    for _ in range(50):
        solver.step(state, c)
    assert np.linalg.norm(c.wall_shear.numpy()[0]) > 0  # sliding: a history exists
    x = state.x.numpy()
    x[0, 2] = 0.5  # far out of the floor's reach
    state.x.assign(x)
    solver.rebuild(state, c)
    assert c.wall_mask.numpy()[0] == 0
    assert np.all(c.wall_shear.numpy()[0] == 0.0)
