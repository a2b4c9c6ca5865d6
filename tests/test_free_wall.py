"""Free walls (Motion kind "free"): rigid bodies that translate under the particles' force and gravity.

The closed forms: free fall under symplectic Euler, and the head-on elastic collision of a sphere with a
free body (momentum and energy conserved)."""
import math

import numpy as np
import pytest

import dem_warp as dw
from dem_warp import checkpoint, geometry

from conftest import F32_EPS
from helpers import builder

SOFT = (2600.0, 1.0e7, 0.3)
RIGID = (7800.0, 7.0e10, 0.3, True)


def free_box_scene(device, *, M, v0=0.2, r=0.01, gravity=(0.0, 0.0, 0.0), start_time=0.0, gap=0.001, e=1.0):
    """A sphere at the origin moving at v0 along +x toward a free box (5 mm thick, 10 cm square) of mass M
    whose -x face lies ``gap`` beyond the sphere."""
    b = builder({"s": SOFT, "w": RIGID}, {("s", "s"): (e, 0.0, 0.0), ("s", "w"): (e, 0.0, 0.0)}, gravity=gravity)
    v, t = geometry.box([r + gap + 0.0025, 0.0, 0.0], [0.0025, 0.05, 0.05])
    b.add_wall(dw.Wall("block", v, t, "w", motion=dw.Motion(kind="free", mass=M, start_time=start_time)))
    b.add_particles([[0.0, 0.0, 0.0]], r, "s", velocity=[[v0, 0.0, 0.0]])
    model = b.finalize(device)
    state = model.state()
    solver = dw.Solver(model, dt=0.05 * model.rayleigh_time_step())
    return model, state, solver, solver.contacts(state)


def test_free_wall_falls_as_symplectic_euler(device):
    """Alone under gravity g, held until start_time = 10 dt, then v_n = -g n dt and
    z_n = -g dt^2 n (n + 1) / 2 after n free steps (symplectic Euler: x += dt v_{new}); float32 sums of n
    terms: tolerance n eps |value|."""
    g = 9.81
    model, state, solver, c = free_box_scene(device, M=1.0, v0=0.0, gravity=(0.0, 0.0, -g), gap=0.05,
                                             start_time=0.0)
    dt = solver.dt
    model2, state2, solver2, c2 = free_box_scene(device, M=1.0, v0=0.0, gravity=(0.0, 0.0, -g), gap=0.05,
                                                 start_time=10.5 * dt)
    for _ in range(10):
        solver2.step(state2, c2)
    np.testing.assert_array_equal(model2.wall_data.offset.numpy()[0], 0.0)  # held before its start time
    n = 400
    for _ in range(n):
        solver.step(state, c)
    vz = float(model.wall_data.velocity.numpy()[0, 2])
    z = float(model.wall_data.offset.numpy()[0, 2])
    assert vz == pytest.approx(-g * n * dt, rel=n * F32_EPS)
    assert z == pytest.approx(-g * dt**2 * n * (n + 1) / 2, rel=n * F32_EPS)
    np.testing.assert_array_equal(model.wall_data.offset.numpy()[0, :2], 0.0)
    # the particle, out of reach, falls the same way (its own integrator, Kahan-compensated)
    assert float(state.x.numpy()[0, 2]) == pytest.approx(z, rel=n * F32_EPS)


@pytest.mark.parametrize("mass_ratio", [0.5, 2.0])
def test_free_wall_elastic_collision(device, mass_ratio):
    """Head-on, frictionless, e = 1 (no damping): the Hertz contact is conservative, so after the impact
    v_sphere = (m - M) / (m + M) v0 and V_wall = 2 m / (m + M) v0 (1D elastic collision), to the time
    integration's error (dt = 0.05 x the Rayleigh step: ~1e-3 of v0 here, 1e-2 asserted); total momentum
    m v + M V = m v0 to float32 rounding of the steps in contact (n_contact x 4 eps m v0)."""
    r, v0 = 0.01, 0.2
    m = SOFT[0] * 4 / 3 * math.pi * r**3
    M = mass_ratio * m
    model, state, solver, c = free_box_scene(device, M=M, v0=v0, r=r)
    in_contact = 0
    for _ in range(4000):
        solver.step(state, c)
        if np.any(model.wall_data.force.numpy()[0] != 0.0):
            in_contact += 1
    assert in_contact > 10  # the impact was resolved over many steps
    assert not np.any(model.wall_data.force.numpy()[0] != 0.0)  # and is over
    vp = float(state.v.numpy()[0, 0])
    V = float(model.wall_data.velocity.numpy()[0, 0])
    assert vp == pytest.approx((m - M) / (m + M) * v0, abs=1e-2 * v0)
    assert V == pytest.approx(2 * m / (m + M) * v0, abs=1e-2 * v0)
    assert m * vp + M * V == pytest.approx(m * v0, abs=4 * in_contact * F32_EPS * m * v0)
    # kinetic energy: not created (the wall's translation counted)
    assert 0.5 * m * vp**2 + 0.5 * M * V**2 <= 0.5 * m * v0**2 * (1 + 1e-3)


def test_free_wall_damped_collision_keeps_momentum(device):
    """With e = 0.3 the contact damps (energy lost), momentum still balances: m v + M V = m v0."""
    r, v0 = 0.01, 0.2
    m = SOFT[0] * 4 / 3 * math.pi * r**3
    model, state, solver, c = free_box_scene(device, M=m, v0=v0, r=r, e=0.3)
    n = 0
    for _ in range(4000):
        solver.step(state, c)
        n += int(np.any(model.wall_data.force.numpy()[0] != 0.0))
    vp = float(state.v.numpy()[0, 0])
    V = float(model.wall_data.velocity.numpy()[0, 0])
    assert m * vp + M_of(model) * V == pytest.approx(m * v0, abs=4 * n * F32_EPS * m * v0)
    assert 0.5 * m * vp**2 + 0.5 * m * V**2 < 0.9 * 0.5 * m * v0**2
    assert V > vp  # separated


def M_of(model):
    return 1.0 / float(model.wall_data.inv_mass.numpy()[0])


def test_free_wall_checkpoint_resumes_bit_exact(device):
    """A checkpoint taken mid-impact (the free wall's offset and velocity in it) continues bit-identically."""
    model, state, solver, c = free_box_scene(device, M=0.01, v0=0.2)
    for _ in range(1000):  # into the contact
        solver.step(state, c)
        if np.any(model.wall_data.force.numpy()[0] != 0.0):
            break
    for _ in range(5):
        solver.step(state, c)
    assert np.any(model.wall_data.force.numpy()[0] != 0.0)
    arrays = {k: np.array(a, copy=True) for k, a in checkpoint.collect(state, c).items()}  # (CPU: views)
    for _ in range(200):
        solver.step(state, c)
    model2, _, solver2, _ = free_box_scene(device, M=0.01, v0=0.2)
    state2 = checkpoint.restore_state(model2, arrays)
    c2 = checkpoint.restore_contacts(solver2, arrays)
    for _ in range(200):
        solver2.step(state2, c2)
    np.testing.assert_array_equal(state2.x.numpy(), state.x.numpy())
    np.testing.assert_array_equal(model2.wall_data.offset.numpy(), model.wall_data.offset.numpy())
    np.testing.assert_array_equal(model2.wall_data.velocity.numpy(), model.wall_data.velocity.numpy())


def test_free_wall_needs_a_mass():
    with pytest.raises(dw.ConfigError, match="mass"):
        dw.Motion(kind="free").validate("walls.block.motion")


def test_free_wall_threads_match_serial():
    """The CPU's threaded slab layout integrates the free wall from the same summed force (to rounding)."""
    r, v0 = 0.01, 0.2
    m = SOFT[0] * 4 / 3 * math.pi * r**3
    out = []
    for threads in (None, 2):
        b = builder({"s": SOFT, "w": RIGID}, {("s", "s"): (1.0, 0.0, 0.0), ("s", "w"): (1.0, 0.0, 0.0)})
        v, t = geometry.box([r + 0.001 + 0.0025, 0.0, 0.0], [0.0025, 0.05, 0.05])
        b.add_wall(dw.Wall("block", v, t, "w", motion=dw.Motion(kind="free", mass=m)))
        b.add_particles([[0.0, 0.0, 0.0]], r, "s", velocity=[[v0, 0.0, 0.0]])
        model = b.finalize("cpu")
        state = model.state()
        solver = dw.Solver(model, dt=0.05 * model.rayleigh_time_step(), threads=threads)
        c = solver.contacts(state)
        for _ in range(2000):
            solver.step(state, c)
        out.append(float(model.wall_data.velocity.numpy()[0, 0]))
    assert out[0] == pytest.approx(v0, rel=1e-2)  # equal masses, elastic: the wall takes all of v0
    assert out[1] == pytest.approx(out[0], rel=1e-5)
