"""Parallel bonds (Potyondy-Cundall, EDEM incremental form) against closed forms.

A = pi R_B^2, J = pi R_B^4 / 2; a bond's stiffnesses are
axial S_n A, shear S_t A, twist S_t J, bending S_n J / 2.
"""
import math

import numpy as np
import pytest

import dem_warp as dw
from dem_warp import checkpoint

from helpers import builder

SOIL = (2600.0, 9.6e6, 0.27)
R = 0.004
# the study's bond values (N/m^3, N/m^3, Pa, Pa, m)
STUDY = dict(normal_stiffness=7.85e8, shear_stiffness=7.42e8, critical_normal_stress=5.65e7,
             critical_shear_stress=5.39e7, radius=0.0048)


def bonded(device, positions, *, fixed=False, velocity=None, params=None, gap_radius=1.05, dt=4e-5):
    b = builder({"s": SOIL}, {("s", "s"): (0.25, 0.42, 0.14)})
    b.add_particles(positions, R, "s", fixed=fixed, velocity=velocity)
    model = b.finalize(device)
    state = model.state()
    solver = dw.Solver(model, dt=dt, skin=0.4 * R)
    c = solver.contacts(state)
    p = dw.bond_params(**(params or STUDY))
    bonds = dw.Bonds.form(model, state, c, p, contact_radius=gap_radius * R)
    return model, state, solver, c, bonds, p


def kinematic_pair(device, v_rel=(0, 0, 0), w_rel=(0, 0, 0), params=None):
    """Two kinematic particles on the x axis, 1 % apart; particle 1 moves with
    v_rel and spins with w_rel."""
    gap = 2 * R * 1.01
    model, state, solver, c, bonds, p = bonded(device, [[0, 0, 0], [gap, 0, 0]], fixed=True,
                                               velocity=[[0, 0, 0], list(v_rel)], params=params)
    state.write("omega", np.array([[0, 0, 0], list(w_rel)]))
    assert bonds.count == 1
    return model, state, solver, c, bonds, p


def test_axial_force_and_tensile_break(device):
    """F_n = -S_n A dx (tension); breaks once -F_n/A > sigma_c: at dx = sigma_c / S_n."""
    params = dict(STUDY, critical_normal_stress=2e5, critical_shear_stress=1e9)
    v = 0.05
    model, state, solver, c, bonds, p = kinematic_pair(device, v_rel=(v, 0, 0), params=params)
    k = p.normal_stiffness * p.area
    inc = k * v * solver.dt  # force increment per step
    broke_at = None
    for step in range(1, 400):
        solver.step(state, c, bonds)
        if bonds.data.active.numpy()[0] == 0:
            broke_at = step
            break
        fn = bonds.data.fn.numpy()[0]
        assert fn == pytest.approx(-k * v * solver.dt * step, rel=1e-4)
        # the bond pulls particle 0 toward particle 1
        assert state.f.numpy()[0, 0] == pytest.approx(-fn, rel=1e-4)
    assert broke_at is not None
    f_break = params["critical_normal_stress"] * p.area
    assert inc * (broke_at - 1) <= f_break + 1e-6 * f_break
    assert inc * broke_at >= f_break
    assert int(bonds.data.broken_count.numpy()[0]) == 1
    # a broken bond never returns: push the pair back together and it stays broken
    solver.step(state, c, bonds)
    assert bonds.data.active.numpy()[0] == 0 and state.f.numpy()[0, 0] == 0.0


def test_compression_alone_does_not_break(device):
    params = dict(STUDY, critical_normal_stress=2e5, critical_shear_stress=1e9)
    model, state, solver, c, bonds, p = kinematic_pair(device, v_rel=(-0.05, 0, 0), params=params)
    for _ in range(300):
        solver.step(state, c, bonds)
    assert -bonds.data.fn.numpy()[0] / p.area < -2 * params["critical_normal_stress"]  # well past sigma_c, compressive
    assert bonds.data.active.numpy()[0] == 1


def test_shear_force_and_shear_break(device):
    """F_t = S_t A dt_disp (opposing the relative tangential motion); breaks at tau_c A."""
    params = dict(STUDY, critical_normal_stress=1e12, critical_shear_stress=1e5)
    v = 0.005
    model, state, solver, c, bonds, p = kinematic_pair(device, v_rel=(0, v, 0), params=params)
    k = p.shear_stiffness * p.area
    for step in range(1, 2000):
        solver.step(state, c, bonds)
        if bonds.data.active.numpy()[0] == 0:
            break
        if step <= 20:  # small rotation of the pair: |F_t| = S_t A v t
            ft = bonds.data.ft.numpy()[0]
            assert np.linalg.norm(ft) == pytest.approx(k * v * solver.dt * step, rel=2e-3)
            assert ft[1] > 0  # on particle 0: dragged along +y by particle 1
    # break within one increment of tau_c A (|F_t| grows by at most k v dt a step)
    assert bonds.data.active.numpy()[0] == 0
    f_break = params["critical_shear_stress"] * p.area
    assert k * v * solver.dt * step >= f_break * (1 - 1e-3)
    assert k * v * solver.dt * (step - 1) <= f_break * 1.01


@pytest.mark.parametrize("mode", ["twist", "bend"])
def test_twist_and_bending_moments(device, mode):
    """Twist M_n = S_t J theta; bending M_t = S_n (J/2) theta."""
    w = 0.5
    w_rel = (w, 0, 0) if mode == "twist" else (0, 0, w)
    model, state, solver, c, bonds, p = kinematic_pair(device, w_rel=w_rel)
    steps = 50
    for _ in range(steps):
        solver.step(state, c, bonds)
    theta = w * solver.dt * steps
    if mode == "twist":
        # omega_rel = omega_0 - omega_1 = -w along n = +x: M_n on 0 = +S_t J theta
        assert bonds.data.mn.numpy()[0] == pytest.approx(p.shear_stiffness * p.polar_moment * theta, rel=1e-4)
    else:
        mt = bonds.data.mt.numpy()[0]
        assert mt[2] == pytest.approx(p.normal_stiffness * 0.5 * p.polar_moment * theta, rel=1e-4)
    # the shear criterion includes twist: tau = |M_n| R_B / J


def test_chain_wave_speed(device):
    """Free-free chain of N bonded particles (spacing L, mass m, axial k = S_n A):
    lowest mode omega_1 = 2 sqrt(k/m) sin(pi / 2N); long-wave speed c = L sqrt(k/m)
    gives omega_1 -> c pi / (N L).  The measured period is checked to the
    integrator's phase error O((omega dt)^2) and float32 noise."""
    N = 16
    L = 2 * R * 1.02  # a 2 % gap: the bond carries everything, no Hertz contact
    x = np.zeros((N, 3))
    x[:, 0] = np.arange(N) * L
    model, state, solver, c, bonds, p = bonded(device, x, gap_radius=1.03)
    assert bonds.count == N - 1
    m = model.mass_np[0]
    k = p.normal_stiffness * p.area
    om1 = 2 * math.sqrt(k / m) * math.sin(math.pi / (2 * N))
    amp = 0.01 * (L - 2 * R)
    u0 = amp * np.cos(math.pi * (np.arange(N) + 0.5) / N)
    # start from the mode shape as a velocity field (bonds start unstressed)
    v0 = np.zeros((N, 3), np.float32)
    v0[:, 0] = om1 * u0
    state.write("v", v0)  # v0 in the chain's own numbering
    period = 2 * math.pi / om1
    steps = int(3 * period / solver.dt)
    xs = []
    for _ in range(steps):
        solver.step(state, c, bonds)
        xs.append(float(state.x.numpy()[0, 0]))
    u = np.asarray(xs) - np.mean(xs)
    t = (np.arange(steps) + 1) * solver.dt
    s = np.sign(u)
    idx = np.nonzero(s[1:] != s[:-1])[0]
    tz = t[idx] - u[idx] * solver.dt / (u[idx + 1] - u[idx])  # linear interpolation of crossings
    measured = 2 * np.mean(np.diff(tz))
    tol = (om1 * solver.dt) ** 2 + 2 * solver.dt / (3 * period)
    assert measured == pytest.approx(period, rel=tol + 1e-3)
    c_wave = L * math.sqrt(k / m)
    assert 2 * math.pi / measured == pytest.approx(c_wave * math.pi / (N * L), rel=0.01)


def cantilever_reference(n, L0, P, kb, ks):
    """Tip deflection of a chain of n+1 particles, particle 0 clamped, load P on
    particle n.  Bond k (between k and k+1, bond point at mid-span) carries
    shear P and moment M_k = P (n - k - 1/2) L0:
        theta_{k+1} = theta_k + M_k / kb              (kb = S_n J / 2)
        u_{k+1} = u_k + L0/2 (theta_k + theta_{k+1}) + P / ks   (ks = S_t A)
    Continuum limit (Euler-Bernoulli + shear): P L^3/(3 EI) + P n / ks with
    EI = kb L0 and L = n L0."""
    th, u = 0.0, 0.0
    for k in range(n):
        th1 = th + P * (n - k - 0.5) * L0 / kb
        u += 0.5 * L0 * (th + th1) + P / ks
        th = th1
    return u


def test_cantilever_tip_deflection(device):
    n = 8
    L0 = 2 * R * 1.02
    x = np.zeros((n + 1, 3))
    x[:, 0] = np.arange(n + 1) * L0
    b = builder({"s": SOIL}, {("s", "s"): (0.25, 0.42, 0.14)})
    b.add_particles(x[:1], R, "s", fixed=True)
    b.add_particles(x[1:], R, "s")
    model = b.finalize(device)
    state = model.state()
    solver = dw.Solver(model, dt=4e-5, skin=0.4 * R, damping=0.3)
    c = solver.contacts(state)
    p = dw.bond_params(**STUDY)
    bonds = dw.Bonds.form(model, state, c, p, contact_radius=1.03 * R)
    kb = p.normal_stiffness * p.polar_moment / 2
    ks = p.shear_stiffness * p.area
    EI = kb * L0
    Lb = n * L0
    P = 3 * EI * 2e-5 / Lb**3  # about 20 um of bending deflection: small rotations
    fe = np.zeros((n + 1, 3), np.float32)
    fe[n, 1] = P
    state.f_ext.assign(fe)
    for _ in range(15000):
        solver.step(state, c, bonds)
    tip = float(state.x.numpy()[n, 1])
    ref = cantilever_reference(n, L0, P, kb, ks)
    assert tip == pytest.approx(ref, rel=0.01)
    eb = P * Lb**3 / (3 * EI) + P * n / ks
    assert tip == pytest.approx(eb, rel=0.03)  # discrete chain vs continuum: O(1/n^2)


def bond_energy(bonds, p):
    """Elastic energy stored in the bonds [J]:
    F_n^2/(2 S_n A) + |F_t|^2/(2 S_t A) + M_n^2/(2 S_t J) + |M_t|^2/(2 S_n J/2)."""
    d = bonds.data
    fn, ft, mn, mt = d.fn.numpy(), d.ft.numpy(), d.mn.numpy(), d.mt.numpy()
    return float(np.sum(fn.astype(float) ** 2) / (2 * p.normal_stiffness * p.area)
                 + np.sum(ft.astype(float) ** 2) / (2 * p.shear_stiffness * p.area)
                 + np.sum(mn.astype(float) ** 2) / (2 * p.shear_stiffness * p.polar_moment)
                 + np.sum(mt.astype(float) ** 2) / (p.normal_stiffness * p.polar_moment))


def test_bonded_pair_conserves_energy(device):
    """Undamped bonded pair (no Hertz contact: 2 % gap), set oscillating axially,
    in shear and in twist: total energy stays within the symplectic integrator's
    bounded O(omega dt) oscillation and does not drift."""
    L = 2 * R * 1.02
    p0 = dw.bond_params(**STUDY)
    m = SOIL[0] * 4 / 3 * math.pi * R**3
    inertia = 0.4 * m * R**2
    # fastest mode: shear coupled with rotation, omega^2 = 2 S_t A (1/m + (L/2)^2 / I)
    om = math.sqrt(2 * p0.shear_stiffness * p0.area * (1 / m + (L / 2) ** 2 / inertia))
    dt = 0.02 / om
    model, state, solver, c, bonds, p = bonded(device, [[0, 0, 0], [L, 0, 0]], gap_radius=1.03, dt=dt,
                                               velocity=[[0.002, 0.001, 0], [-0.002, -0.001, 0]])
    state.write("omega", np.array([[0.3, 0, 0], [-0.3, 0, 0]]))
    E = []
    for _ in range(6000):
        solver.step(state, c, bonds)
        E.append(state.kinetic_energy(model) + bond_energy(bonds, p))
    E = np.asarray(E)
    # bounded fluctuation of the symplectic step: O(omega dt)
    assert np.max(np.abs(E - E[0])) / E[0] < om * dt
    # no drift: thirds of the run (each several periods of every mode) agree to
    # a tenth of that fluctuation bound
    assert abs(E[-2000:].mean() - E[:2000].mean()) / E[0] < 0.1 * om * dt


def test_restart_gives_identical_steps(device, tmp_path):
    """A bonded block saved after 40 steps and restored continues exactly."""
    g = np.stack(np.meshgrid(*[np.arange(4) * 2 * R * 1.005] * 3, indexing="ij"), -1).reshape(-1, 3)
    vel = np.random.default_rng(3).normal(0, 0.01, g.shape)
    model, state, solver, c, bonds, p = bonded(device, g, velocity=vel, gap_radius=1.02)
    assert bonds.count == 3 * 4 * 4 * 3
    for _ in range(40):
        solver.step(state, c, bonds)
    path = tmp_path / "ck.nc"
    checkpoint.save(path, state, c, bonds)
    for _ in range(60):
        solver.step(state, c, bonds)
    ref = (state.x.numpy(), state.v.numpy(), bonds.data.ft.numpy())
    arrays, _ = checkpoint.load(path)
    s2 = checkpoint.restore_state(model, arrays)
    c2 = checkpoint.restore_contacts(solver, arrays)
    b2 = checkpoint.restore_bonds(model, arrays, p)
    for _ in range(60):
        solver.step(s2, c2, b2)
    got = (s2.x.numpy(), s2.v.numpy(), b2.data.ft.numpy())
    if device == "cpu":
        for a, b_ in zip(ref, got):
            np.testing.assert_array_equal(a, b_)
    else:  # GPU atomics in wall sums may reorder; the particle path is still deterministic
        for a, b_ in zip(ref, got):
            np.testing.assert_allclose(a, b_, rtol=1e-5, atol=1e-9)


def lattice_block(device, dt, steps):
    """6^3 simple-cubic bonded block (z = 6) at rest on nothing, after a small kick of every particle's
    velocity (1 mm/s) and spin (0.5 rad/s: the rotational mode sets the bound; without a spin kick the
    rolling friction, which holds spins it can stop within a step, would keep the mode from starting)."""
    g = np.stack(np.meshgrid(*[np.arange(6)] * 3, indexing="ij"), -1).reshape(-1, 3) * 2 * R * 0.999
    rng = np.random.default_rng(5)
    vel = rng.normal(0, 1e-3, g.shape)
    model, state, solver, c, bonds, p = bonded(device, g, velocity=vel, dt=dt)
    state.omega.assign(rng.normal(0, 0.5, g.shape).astype(np.float32))
    solver.dt = dt
    ke0 = state.kinetic_energy(model)
    for _ in range(steps):
        solver.step(state, c, bonds)
    return solver, bonds, state.kinetic_energy(model) / ke0


def test_bond_time_step_bound_is_sharp(device):
    """Below the rotational Gershgorin bound the (Hertz-damped) block comes to
    rest; 20 % above it a mode grows or rings -- the bound the solver enforces."""
    solver, bonds, _ = lattice_block(device, 1e-5, 1)
    bound, z = solver.bond_time_step_bound(bonds)
    assert z == 6
    # 2 / sqrt(2 z (S_t A R^2 + S_n J/2) / I) for the study's bonds
    p = bonds.params
    m = SOIL[0] * 4 / 3 * math.pi * R**3
    ref = 2 / math.sqrt(2 * 6 * (p.shear_stiffness * p.area * R**2 + 0.5 * p.normal_stiffness * p.polar_moment) / (0.4 * m * R**2))
    assert bound == pytest.approx(ref, rel=1e-6)
    _, _, ratio_below = lattice_block(device, 0.9 * bound, int(0.08 / (0.9 * bound)))
    _, _, ratio_above = lattice_block(device, 1.2 * bound, int(0.08 / (1.2 * bound)))
    assert ratio_below < 1e-2
    assert ratio_above > 1.0
    with pytest.raises(dw.ConfigError, match="stability bound"):
        solver.dt = 1.2 * bound
        solver.check_bonds(bonds)
    said = []  # allowed on purpose (time.allow_unstable_dt): said, with the factor, not refused
    solver.check_bonds(bonds, allow=True, log=said.append)
    assert len(said) == 1 and "WARNING" in said[0] and "1.2 x" in said[0] and f"z = {z}" in said[0]


@pytest.mark.parametrize("contact_while_bonded", [True, False])
def test_contact_alongside_an_intact_bond_or_only_after_it_breaks(device, contact_while_bonded):
    """A free particle bonded to a fixed one with an initial overlap delta_0, at rest, no gravity.
    With the contact acting alongside the bond (the study's model) Hertz pushes it out until
        S_n A (delta_0 - delta) = 4/3 E* sqrt(R*) delta^(3/2)
    (bond tension = Hertz force; restitution damping settles it there).  With the contact off
    while bonded nothing acts: it stays exactly at rest.  Once the bond is broken the
    contact acts in both settings."""
    from scipy.optimize import brentq
    from dem_warp.materials import Material, effective_youngs
    d0 = 0.02 * R  # overlap at formation
    b = builder({"s": SOIL}, {("s", "s"): (0.25, 0.42, 0.14)})
    b.add_particles([[0, 0, 0]], R, "s", fixed=True)
    b.add_particles([[2 * R - d0, 0, 0]], R, "s")
    model = b.finalize(device)
    state = model.state()
    solver = dw.Solver(model, dt=2e-5, skin=0.4 * R)
    solver.contact_while_bonded = contact_while_bonded
    c = solver.contacts(state)
    p = dw.bond_params(**STUDY)
    bonds = dw.Bonds.form(model, state, c, p, contact_radius=1.05 * R)
    assert bonds.count == 1
    solver.advance(state, c, bonds, 3000)  # ~60 contact periods: the damped oscillation has died out
    x1 = float(state.x.numpy()[1, 0])
    if not contact_while_bonded:
        assert x1 == np.float32(2 * R - d0) and not state.v.numpy().any()
    else:
        m = Material("s", *SOIL)
        es, rs = effective_youngs(m, m), R / 2
        kb = p.normal_stiffness * p.area
        delta = brentq(lambda d: kb * (d0 - d) - 4.0 / 3.0 * es * math.sqrt(rs) * d ** 1.5, 0.0, d0)
        # float32 positions at 8e-3 m: ulp 9e-10 m, against d0 - delta ~ 1e-5 m
        assert 2 * R - x1 == pytest.approx(delta, rel=2e-3)
        assert abs(float(state.v.numpy()[1, 0])) < 1e-4
    # the bond breaks (here: by hand): the contact acts in both settings, pushing the particle out
    bonds.data.active.fill_(0)
    v0 = float(state.v.numpy()[1, 0])
    solver.advance(state, c, bonds, 20)
    assert float(state.v.numpy()[1, 0]) > v0 + 1e-4
