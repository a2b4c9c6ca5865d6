"""The bonded network's highest frequency (dem_warp.stability) against the bond kernel, a closed form and the
integrator's own stability limit omega_max dt = 2.

A bond's stiffnesses (tests/test_bonds.py): axial k_n = S_n A, shear k_t = S_t A, twist S_t J, bending S_n J/2,
A = pi R_B^2, J = pi R_B^4 / 2.
"""
import math

import numpy as np
import pytest

import dem_warp as dw
from dem_warp import stability

from helpers import builder

SOIL = (2600.0, 9.6e6, 0.27)
R = 0.004
STUDY = dict(normal_stiffness=7.85e8, shear_stiffness=7.42e8, critical_normal_stress=5.65e7,
             critical_shear_stress=5.39e7, radius=0.0048)


def _model(device, positions, radii, *, fixed=False, velocity=None):
    b = builder({"s": SOIL}, {("s", "s"): (0.25, 0.42, 0.14)})
    b.add_particles(positions, radii, "s", fixed=fixed, velocity=velocity)
    return b.finalize(device)


def _form(model, state, dt, contact_radius):
    solver = dw.Solver(model, dt=dt, skin=0.4 * R)
    c = solver.contacts(state)
    bonds = dw.Bonds.form(model, state, c, dw.bond_params(**STUDY), contact_radius=contact_radius * model.radius_np)
    return solver, c, bonds


def test_the_stiffness_is_the_bond_kernels_linearisation(device):
    """Two kinematic particles (radii R and 0.7 R, bonded along a random direction, 1 % apart: no contact) moved
    for one step with velocities v and spins w: the bond kernel's force and torques on both ends equal
    -K q for q = (v dt, w dt) -- the incremental bond is linear in the step's displacement, so to float32
    rounding (rel 1e-4 of the largest load)."""
    rng = np.random.default_rng(3)
    for _ in range(3):
        n = rng.normal(size=3)
        n /= np.linalg.norm(n)
        r = np.array([R, 0.7 * R])
        x = np.array([[0.0, 0.0, 0.0], 1.01 * (r[0] + r[1]) * n])
        v = rng.normal(0, 1e-2, (2, 3))
        w = rng.normal(0, 2.0, (2, 3))
        model = _model(device, x, r, fixed=True, velocity=v)
        state = model.state()
        state.write("omega", w)
        dt = 1e-5
        solver, c, bonds = _form(model, state, dt, 1.05)
        assert bonds.count == 1
        solver.step(state, c, bonds)
        load = np.hstack([state.read("f"), state.read("torque")]).astype(np.float64)  # in x's numbering
        springs = stability.bond_springs(x, r, bonds.caller_pairs(), bonds.params)
        q = np.hstack([v, w]) * dt
        ref = -stability.apply_stiffness(springs, q)
        assert np.allclose(load, ref, rtol=0, atol=1e-4 * np.abs(ref).max()), (load, ref)


def test_the_stiffness_is_symmetric():
    """K = K^T (it is the Hessian of the bonds' energy): y.Kx = x.Ky for random x, y on a random network."""
    rng = np.random.default_rng(1)
    x = rng.uniform(0, 10 * R, (40, 3))
    r = rng.uniform(0.8 * R, R, 40)
    i, j = np.triu_indices(40, 1)
    near = np.linalg.norm(x[i] - x[j], axis=1) < 3 * R
    s = stability.bond_springs(x, r, np.stack([i[near], j[near]], 1), dw.bond_params(**STUDY))
    a, b = rng.normal(size=(40, 6)), rng.normal(size=(40, 6))
    lhs, rhs = np.sum(b * stability.apply_stiffness(s, a)), np.sum(a * stability.apply_stiffness(s, b))
    assert lhs == pytest.approx(rhs, rel=1e-12)


def test_a_bonded_pair_closed_form():
    """Two equal free spheres bonded along x at centre distance L: the modes are the axial one,
    omega^2 = 2 k_n / m, the twist, 2 S_t J / I, the bending, 2 (S_n J/2) / I (the spheres rotating against
    each other), and the shear mode of opposite sideways motion with equal rotation, where
    delta_t = 2a + L b, so omega^2 = k_t (2/m + L^2 / (2 I)); I = 2/5 m R^2.  omega_max is the largest."""
    p = dw.bond_params(**STUDY)
    L = 2 * R * 1.01
    x = np.array([[0.0, 0, 0], [L, 0, 0]])
    r = np.array([R, R])
    m = SOIL[0] * 4 / 3 * math.pi * R**3
    inertia = 0.4 * m * R**2
    kn, kt = p.normal_stiffness * p.area, p.shear_stiffness * p.area
    modes = [2 * kn / m, 2 * p.shear_stiffness * p.polar_moment / inertia,
             2 * 0.5 * p.normal_stiffness * p.polar_moment / inertia, kt * (2 / m + L**2 / (2 * inertia))]
    s = stability.bond_springs(x, r, np.array([[0, 1]]), p)
    w = stability.network_frequency(s, [m, m], r)
    assert w == pytest.approx(math.sqrt(max(modes)), rel=1e-6)


def _random_network(seed, n=300, box=14 * R):
    """n spheres of radius R dropped at random in a cube and pushed apart pair by pair until no two are closer
    than 1.001 x 2R (no contacts at rest), the pairs closer than 1.08 x 2R bonded: a random network, bonds
    pointing every way (n = 300 in 14 R: ~800 bonds, 5.4 a particle, up to 10)."""
    from scipy.spatial import cKDTree
    rng = np.random.default_rng(seed)
    x = rng.uniform(R, box - R, (n, 3))
    target = 2.0 * R * 1.001
    for _ in range(5000):
        pr = cKDTree(x).query_pairs(target, output_type="ndarray")
        if len(pr) == 0:
            return x
        d = x[pr[:, 1]] - x[pr[:, 0]]
        dist = np.linalg.norm(d, axis=1)
        push = 1.01 * (0.5 * (target - dist) + 1e-7)[:, None] * d / dist[:, None]
        np.add.at(x, pr[:, 0], -push)
        np.add.at(x, pr[:, 1], push)
        np.clip(x, R, box - R, out=x)
    raise RuntimeError("the network did not separate")


def _energy_growth(device, x, dt, steps, seed=7):
    """Kick every particle (1 mm/s, 1 rad/s), step ``steps`` times without gravity or damping: the largest
    kinetic energy over the first."""
    rng = np.random.default_rng(seed)
    model = _model(device, x, R, velocity=rng.normal(0, 1e-3, x.shape))
    state = model.state()
    state.omega.assign(rng.normal(0, 1.0, x.shape).astype(np.float32))
    solver, c, bonds = _form(model, state, dt, 1.08)
    e0 = state.kinetic_energy(model)
    peak = e0
    for _ in range(steps // 50):
        solver.advance(state, c, bonds, 50)
        e = state.kinetic_energy(model)
        peak = max(peak, e) if math.isfinite(e) else math.inf
    return model, state, bonds, peak / e0


def test_the_network_frequency_is_where_a_random_bonded_network_becomes_unstable(device):
    """Symplectic Euler is stable for omega_max dt < 2 and unstable above: a random bonded network kicked and
    left alone (no gravity, no damping: its energy only oscillates when stable) keeps its kinetic energy
    within 100 x its start at 0.98 x 2/omega_max over 2000 steps, and blows up (> 1e6 x) at 1.02 x, where the
    highest mode grows by |lambda| ~ 1.3 a step (lambda^2 - (2 - (omega dt)^2) lambda + 1 = 0).  Measured
    when written: 1.26 x at 0.99, 1.5e10 x at 1.01.  The Gershgorin bound (solver.bond_time_step_bound) lies
    below 2/omega_max (here 0.70 x: 10 bonds on the most bonded particle)."""
    x = _random_network(11)
    model, state, bonds, _ = _energy_growth(device, x, 1e-6, 50)
    springs = stability.bed_springs(model, model.to_solver(x), bonds, contacts=False)
    limit = 2.0 / stability.network_frequency(springs, model.mass_np, model.radius_np)
    solver = dw.Solver(model, dt=1e-6)
    gersh, z = solver.bond_time_step_bound(bonds)
    assert z >= 3 and gersh < limit
    assert _energy_growth(device, x, 0.98 * limit, 2000)[3] < 100.0
    assert _energy_growth(device, x, 1.02 * limit, 2000)[3] > 1e6


def test_contacts_add_hertz_mindlin_tangent_springs():
    """Touching pairs add Hertz-Mindlin tangent springs at the contact point (lever R - d/2),
    k_n = 2 E* sqrt(R* d), k_t = 8 G* sqrt(R* d); a pair apart by more than R_i + R_j adds none; and with
    them a bonded bed's step limit can only fall (K grows by a positive semi-definite part)."""
    d = 1e-5
    x = np.array([[0.0, 0, 0], [2 * R - d, 0, 0], [5 * R, 0, 0]])
    model = _model("cpu", x, R)
    s = stability.bed_springs(model, model.to_solver(x), None, contacts=True)
    assert len(s.i) == 1 and sorted(model.particle_id[[s.i[0], s.j[0]]]) == [0, 1]
    pa = model.pair_numpy
    rs = R / 2
    assert s.kn[0] == pytest.approx(2 * pa["E_star"][0, 0] * math.sqrt(rs * d), rel=1e-9)
    assert s.kt[0] == pytest.approx(8 * pa["G_star"][0, 0] * math.sqrt(rs * d), rel=1e-9)
    assert s.li[0] == pytest.approx(R - d / 2, rel=1e-9)
    xs = _random_network(5) * 0.999  # the closest pairs now overlap slightly
    model, state, bonds, _ = _energy_growth("cpu", xs, 1e-6, 50)
    xs = model.to_solver(xs)
    assert stability.step_limit(model, xs, bonds, contacts=True) <= stability.step_limit(model, xs, bonds, contacts=False)


def test_cli_step_limit_of_a_prepared_state(tiny_prepared, tmp_path):
    """`dem-warp step-limit SCENE` prints the Gershgorin bound, 2 / omega_max of the bonds and with the
    touching pairs, each against time.dt; the bonds' own limit is never below Gershgorin's (a bound on
    omega_max from above).  Without a prepared state: exit 2, one line naming the file and what to do."""
    import re
    import subprocess
    import sys
    from scenes import QUICKSTART, ROOT, TINY
    tmp, cfg, path = tiny_prepared

    def cli(prep_dir):
        args = [sys.executable, "-m", "dem_warp.cli", "step-limit", str(QUICKSTART)]
        for o in TINY + [f"output.prepared_dir='{prep_dir}'"]:
            args += ["--set", o]
        r = subprocess.run(args, capture_output=True, text=True, cwd=ROOT, timeout=300)
        return r.returncode, r.stdout, r.stderr

    rc, out, err = cli(path.parent)
    assert rc == 0, err
    lines = [ln for ln in out.splitlines() if "; time.dt = " in ln]
    vals = [float(re.search(r": ([0-9.e+-]+) s; time.dt", ln).group(1)) for ln in lines]
    assert len(lines) == 3, out
    assert "Gershgorin" in lines[0] and "of the bonds:" in lines[1] and "touching pairs" in lines[2]
    assert vals[1] >= vals[0]
    assert str(path) in out and "time.dt = 3e-05 s" in out
    rc, _, err = cli(tmp_path / "nothing")
    last = err.strip().splitlines()[-1]
    assert rc == 2 and "does not exist" in last and "dem-warp prepare" in last
