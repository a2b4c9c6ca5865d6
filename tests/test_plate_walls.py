"""Flat parallelogram walls (plates): their contacts by the face's plane, the same as the mesh query's."""
import math

import numpy as np
import pytest

import dem_warp as dw
from dem_warp import geometry

from helpers import builder

SOFT = (2600.0, 1.0e7, 0.3)  # density [kg/m^3], G [Pa], nu
RIGID = (7800.0, 7.0e10, 0.3, True)
R = 0.01  # particle radius [m]


@pytest.fixture(autouse=True)
def plates_on_cuda_too(monkeypatch):
    """The plane's path on every device under test (CUDA's default too, unless DEM_WARP_CUDA_PLATES=0:
    forces.ForceOptions.plates): a Solver made without force_options takes these."""
    from dem_warp import kernels
    from dem_warp.kernels import forces
    monkeypatch.setattr(kernels, "options_from_environment", lambda: forces.ForceOptions(plates=True))


def test_parallelogram_is_found_in_plates_and_not_in_other_meshes(tmp_path):
    """A plate (and each of an open bin's five) is one parallelogram c + s u + t v, s, t in [0, 1], whose
    corners are the mesh's; boxes, cylinders, a trapezoid and a lone triangle are not; an STL round trip
    keeps it."""
    for verts, tris in [geometry.plate([0.1, -0.2, 0.3], [0.2, 0.05, 0.0], [0.0, 0.1, 0.3]),
                        *geometry.open_box_plates([0, 0, 0], [1.0, 0.5, 0.6]).values()]:
        c, u, v = geometry.parallelogram(verts, tris)
        corners = np.array([c, c + u, c + v, c + u + v])
        # each corner is a mesh vertex and each vertex a corner (to rounding of the float64 sums)
        gap = np.abs(corners[:, None, :] - verts[None, :, :]).max(-1)
        assert gap.min(1).max() < 1e-15 and gap.min(0).max() < 1e-15
    assert geometry.parallelogram(*geometry.box([0, 0, 0], [1, 1, 1])) is None
    assert geometry.parallelogram(*geometry.cylinder([0, 0, 0], 0.1, 0.01, [0, 0, 1])) is None
    trapezoid = np.array([[0, 0, 0], [1, 0, 0], [0.8, 1, 0], [0.2, 1, 0]], float)
    assert geometry.parallelogram(trapezoid, np.array([[0, 1, 2], [0, 2, 3]])) is None
    assert geometry.parallelogram(trapezoid[:3], np.array([[0, 1, 2]])) is None
    verts, tris = geometry.plate([0, 0, 0], [0.3, 0, 0], [0, 0.2, 0])
    geometry.write_stl(tmp_path / "p.stl", verts, tris)
    assert geometry.parallelogram(*geometry.read_stl(tmp_path / "p.stl")) is not None


def skewed_plate():
    """A tilted plate whose edges are not at right angles (u . v != 0), so its dual vectors are not u, v."""
    center = np.array([0.02, -0.01, 0.05])
    u = np.array([0.06, 0.01, 0.02])
    v = np.array([0.03, 0.05, -0.01])
    return center, u, v


def plate_scene(device, positions, velocities):
    b = builder({"s": SOFT, "w": RIGID}, {("s", "s"): (0.5, 0.4, 0.1), ("s", "w"): (0.5, 0.4, 0.1)})
    center, u, v = skewed_plate()
    b.add_wall(dw.Wall("plate", *geometry.plate(center, u, v), "w"))
    b.add_particles(positions, R, "s", velocity=velocities)
    model = b.finalize(device)
    return model


def forces_after_steps(model, steps=3):
    """f, torque of the particles and the wall's force after ``steps`` steps (a few, so the tangential
    history, read back from the step before, takes part)."""
    state = model.state()
    solver = dw.Solver(model, dt=0.05 * model.rayleigh_time_step())
    contacts = solver.contacts(state)
    for _ in range(steps):
        solver.step(state, contacts)
    return state.f.numpy(), state.torque.numpy(), model.wall_data.force.numpy()[0]


def test_plate_face_gives_the_mesh_querys_contacts(device):
    """Over a skewed tilted plate, particles whose foot lies on the face (the plane's path) and particles
    beyond its edges and corners (the mesh query's path) feel the same forces as with every contact taken by
    the BVH query and the float64 closest point on a triangle: the two closest points differ by float64
    rounding (~1e-17 m against overlaps ~1e-4 m), so the float32 forces agree to a few ulp."""
    center, u, v = skewed_plate()
    n = np.cross(u, v) / np.linalg.norm(np.cross(u, v))
    rng = np.random.default_rng(3)
    s, t = rng.uniform(-1.4, 1.4, (2, 600))  # half-edge coordinates: |s|, |t| <= 1 on the face
    h = rng.uniform(-0.9, 0.9, 600) * R  # either side of the plate, overlapping
    pos = center + s[:, None] * u + t[:, None] * v + h[:, None] * n
    # keep the particles apart from each other (only the wall acts)
    keep = [0]
    for k in range(1, len(pos)):
        if np.linalg.norm(pos[keep] - pos[k], axis=1).min() > 2.05 * R:
            keep.append(k)
    pos, s, t = pos[keep], s[keep], t[keep]
    vel = rng.normal(0.0, 0.05, pos.shape)
    on_face = (np.abs(s) <= 1) & (np.abs(t) <= 1)
    assert on_face.sum() >= 10 and (~on_face).sum() >= 10, "both paths must be exercised"
    a = plate_scene(device, pos, vel)
    assert a.wall_data.plate.numpy()[0] == 1
    f_a, t_a, w_a = forces_after_steps(a)
    b = plate_scene(device, pos, vel)
    b.wall_data.plate.zero_()  # every contact by the mesh query
    f_b, t_b, w_b = forces_after_steps(b)
    touching = np.linalg.norm(f_a, axis=1) > 0
    assert touching[on_face].sum() >= 10 and touching[~on_face].sum() >= 5
    scale = np.abs(f_a).max()
    np.testing.assert_allclose(f_a, f_b, rtol=1e-5, atol=1e-5 * scale)
    np.testing.assert_allclose(t_a, t_b, rtol=1e-5, atol=1e-5 * np.abs(t_a).max())
    np.testing.assert_allclose(w_a, w_b, rtol=1e-5, atol=1e-5 * scale)


def test_sphere_pressed_on_a_skewed_plate_feels_hertz_along_the_normal(device):
    """A sphere overlapping the plate's face by delta at rest: F = 4/3 E* sqrt(R) delta^(3/2) along the plate's
    normal (E* = E / (1 - nu^2) of the sphere on a rigid wall, E = 2 G (1 + nu)), to float32 rounding."""
    center, u, v = skewed_plate()
    n = np.cross(u, v) / np.linalg.norm(np.cross(u, v))
    delta = 2.0e-4
    pos = center + 0.3 * u - 0.6 * v + (R - delta) * n
    model = plate_scene(device, [pos], [[0.0, 0.0, 0.0]])
    f, _, w = forces_after_steps(model, steps=1)
    e_star = 2 * SOFT[1] * (1 + SOFT[2]) / (1 - SOFT[2] ** 2)
    f_hertz = 4.0 / 3.0 * e_star * math.sqrt(R) * delta**1.5
    # forces are those of the start of the step; the centre is stored in float32 (x_comp starts at 0): one ulp
    # of its ~0.05 m coordinates, 3.7e-9 m, is 2e-5 of delta and 3e-5 of F, hence rtol 1e-4
    np.testing.assert_allclose(f[0], f_hertz * n, rtol=1e-4, atol=1e-4 * f_hertz)
    np.testing.assert_allclose(w, -f_hertz * n, rtol=1e-4, atol=1e-4 * f_hertz)


def test_moving_a_plates_vertices_moves_its_face(device):
    """Model.set_wall_vertices updates the parallelogram with the mesh: a plate lowered by d under a sphere
    resting on it at overlap delta0 leaves it at overlap delta0 - d (the force falls as (delta / delta0)^1.5)."""
    b = builder({"s": SOFT, "w": RIGID}, {("s", "s"): (0.5, 0.4, 0.1), ("s", "w"): (0.5, 0.4, 0.1)})
    verts, tris = geometry.plate([0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.0, 0.1, 0.0])
    b.add_wall(dw.Wall("floor", verts, tris, "w"))
    delta0, d = 3.0e-4, 1.0e-4
    b.add_particles([[0.01, 0.02, R - delta0]], R, "s")
    model = b.finalize(device)
    f0 = forces_after_steps(model, steps=1)[0][0, 2]
    model.set_wall_vertices(0, verts - [0.0, 0.0, d])
    f1 = forces_after_steps(model, steps=1)[0][0, 2]
    assert f1 == pytest.approx(f0 * ((delta0 - d) / delta0) ** 1.5, rel=1e-4)


def test_plate_face_finds_the_mesh_querys_wall_candidates(device):
    """The rebuild's wall masks (which walls lie within radius + margin of a particle) are the same by a plate's
    plane as by the BVH query, for particles over the face and beyond its edges, on either side and at
    distances from touching to well out of reach."""
    center, u, v = skewed_plate()
    n = np.cross(u, v) / np.linalg.norm(np.cross(u, v))
    rng = np.random.default_rng(5)
    s, t = rng.uniform(-1.3, 1.3, (2, 3000))
    h = rng.uniform(-6.0, 6.0, 3000) * R  # the margin is skin / 2 + wall_skin = 2.2 R
    pos = center + s[:, None] * u + t[:, None] * v + h[:, None] * n
    masks = []
    for plate in (True, False):
        model = plate_scene(device, pos, np.zeros_like(pos))
        if not plate:
            model.wall_data.plate.zero_()
        state = model.state()
        solver = dw.Solver(model, dt=0.05 * model.rayleigh_time_step())
        masks.append(solver.contacts(state).wall_mask.numpy().copy())
    assert 100 < masks[0].sum() < len(pos) - 100, "candidates and non-candidates both present"
    np.testing.assert_array_equal(masks[0], masks[1])
