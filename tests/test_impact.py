"""Tier 2: normal and oblique impacts against closed forms (Chung & Ooi 2011).

Hertz impact of two bodies with effective mass m*, radius R*, modulus E*,
approach speed v (Johnson, Contact Mechanics, sec. 11.4):

    delta_max = (15 m* v^2 / (16 E* sqrt(R*)))^(2/5)
    F_max     = 4/3 E* sqrt(R*) delta_max^(3/2)
    t_c       = 2.8683 (m*^2 / (R* E*^2 v))^(1/5)

Tolerances: the step is dt = t_c / N; the semi-implicit Euler integrator is
first order in dt for the peak values, and the contact duration is counted
in whole steps, so each quantity is checked to a few times dt/t_c.
"""
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import dem_warp as dw
from dem_warp.laws.normal import damping_beta
from dem_warp.materials import effective_shear, effective_youngs

from helpers import RIGID_G, builder, floor


def hertz_reference(m_star, r_star, e_star, v):
    dmax = (15 * m_star * v**2 / (16 * e_star * math.sqrt(r_star))) ** 0.4
    fmax = 4 / 3 * e_star * math.sqrt(r_star) * dmax**1.5
    tc = 2.8683 * (m_star**2 / (r_star * e_star**2 * v)) ** 0.2
    return dmax, fmax, tc


def impact(device, mat, radius, v, *, wall, e=1.0, mu=0.0, vt=0.0, n_per_contact=400, mu_r=0.0, wall_mat=None,
           normal_force="edem", w0=(0.0, 0.0, 0.0)):
    """Sphere(s) of ``mat`` = (rho, G, nu) colliding head-on (or on a rigid wall).

    Returns dict with max overlap, max normal force, contact duration and
    the velocities/spins after separation, plus the reference numbers.
    """
    rho, g, nu = mat
    wall_mat = wall_mat or (rho, g, nu, True)  # a rigid plane (Material.rigid)
    mats = {"s": mat, "w": wall_mat}
    b = builder(mats, {("s", "s"): (e, mu, mu_r), ("s", "w"): (e, mu, mu_r)}, normal_force=normal_force)
    m = rho * 4 / 3 * math.pi * radius**3
    sm = dw.Material("s", *mat)
    if wall:
        floor(b, "w")
        b.add_particles([[0.0, 0.0, radius * 1.0001]], radius, "s", velocity=[[vt, 0.0, -v]])
        m_star, r_star = m, radius
        e_star = effective_youngs(sm, dw.Material("w", *wall_mat))
    else:
        gap = radius * 1.0001
        b.add_particles([[-gap, 0, 0], [gap, 0, 0]], radius, "s", velocity=[[v / 2, 0, 0], [-v / 2, 0, 0]])
        m_star, r_star = m / 2, radius / 2
        e_star = effective_youngs(sm, sm)
    dmax_ref, fmax_ref, tc_ref = hertz_reference(m_star, r_star, e_star, v)
    dt = tc_ref / n_per_contact
    model = b.finalize(device)
    state = model.state()
    state.omega.assign(np.tile(np.asarray(w0, np.float32), (model.particle_count, 1)))
    solver = dw.Solver(model, dt=dt, skin=0.2 * radius)
    contacts = solver.contacts(state)
    dmax = fmax = 0.0
    fmin = math.inf  # least normal force during the contact (negative: the damping pulls)
    steps_in = 0
    started = False
    for _ in range(20 * n_per_contact):
        solver.step(state, contacts)
        x = state.x.numpy().astype(np.float64)
        if wall:
            delta = radius - x[0, 2]
            f = abs(state.f.numpy()[0, 2])
        else:
            delta = 2 * radius - np.linalg.norm(x[1] - x[0])
            f = abs(state.f.numpy()[0, 0])
        if delta > 0:
            started = True
            steps_in += 1
            dmax = max(dmax, delta)
            fmax = max(fmax, f)
            fmin = min(fmin, state.f.numpy()[0, 2] if wall else -state.f.numpy()[0, 0])
        elif started:
            break
    return dict(dmax=dmax, fmax=fmax, fmin=fmin, tc=steps_in * dt, dmax_ref=dmax_ref, fmax_ref=fmax_ref, tc_ref=tc_ref, dt=dt,
                v_after=state.v.numpy()[0].astype(float), w_after=state.omega.numpy()[0].astype(float))


# Chung & Ooi (2011) test 1: two identical glass spheres, head-on, elastic
GLASS = (2800.0, 4.8e10 / (2 * 1.2), 0.20)
# test 2: spheres on a rigid plane: aluminium alloy and magnesium alloy
AL = (2699.0, 7.0e10 / (2 * 1.33), 0.33)
MG = (1800.0, 4.0e10 / (2 * 1.35), 0.35)


@pytest.mark.parametrize("case", ["glass-glass", "al-wall", "mg-wall"])
def test_hertz_normal_impact(device, case):
    mat, r, v, wall = {"glass-glass": (GLASS, 0.010, 10.0, False), "al-wall": (AL, 0.10, 0.2, True),
                       "mg-wall": (MG, 0.10, 0.2, True)}[case]
    res = impact(device, mat, r, v, wall=wall)
    tol = 4.0 / 400  # a few dt/t_c
    assert res["dmax"] == pytest.approx(res["dmax_ref"], rel=tol)
    assert res["fmax"] == pytest.approx(res["fmax_ref"], rel=tol)
    assert res["tc"] == pytest.approx(res["tc_ref"], rel=tol)


def restitution_reference(e, m_star, r_star, e_star, v):
    """Rebound/approach speed of the 1-dof law integrated at high accuracy.

    m* delta'' = -(4/3 E* sqrt(R*) delta^1.5 + c(delta) delta'),
    c = -2 sqrt(5/6) beta sqrt(2 E* sqrt(R* delta) m*).
    """
    beta = damping_beta(e)

    def rhs(t, y):
        d, dv = y
        d = max(d, 0.0)
        sn = 2 * e_star * math.sqrt(r_star * d)
        f = 4 / 3 * e_star * math.sqrt(r_star) * d**1.5 - 2 * math.sqrt(5 / 6) * beta * math.sqrt(sn * m_star) * dv
        return [dv, -f / m_star]

    ev = lambda t, y: y[0]  # noqa: E731
    ev.terminal, ev.direction = True, -1
    _, _, tc = hertz_reference(m_star, r_star, e_star, v)
    sol = solve_ivp(rhs, (0, 20 * tc), [1e-300, v], events=ev, rtol=1e-11, atol=1e-16, max_step=tc / 2000)
    return -sol.y_events[0][0][1] / v


@pytest.mark.parametrize("e", [0.1, 0.25, 0.5, 0.75, 0.95])
def test_restitution(device, e):
    """Rebound ratio v'/v of a sphere on a rigid wall equals that of the law.

    Unclipped, the EDEM damping gives exactly e for the Hertz spring (the
    reference, integrated at rtol 1e-11, returns e to 1e-9); the DEM run
    must match it to a few dt/t_c.
    """
    mat, r, v = AL, 0.01, 1.0
    res = impact(device, mat, r, v, wall=True, e=e)
    measured = res["v_after"][2] / v
    sm = dw.Material("s", *mat)
    e_star = effective_youngs(sm, None)  # a rigid plane
    m = mat[0] * 4 / 3 * math.pi * r**3
    ref = restitution_reference(e, m, r, e_star, v)
    assert ref == pytest.approx(e, abs=1e-6)
    assert measured == pytest.approx(ref, abs=3.0 / 400)


# Chung & Ooi test 4: alumina sphere on a rigid plane, v_n = 5 m/s, mu = 0.092, elastic
ALUMINA = (4000.0, 3.8e11 / (2 * 1.23), 0.23)


@pytest.mark.parametrize("ratio", [1.0, 1.5, 2.5])
def test_oblique_impact_sliding(device, ratio):
    """Gross sliding throughout the impact (v_t/v_n > 7 mu (1+e)/2 = 0.644):

        omega' = 5 mu (1 + e) v_n / (2 R)      (rigid-body impulse)
        v_t'   = v_t - mu (1 + e) v_n
    """
    mu, vn, r = 0.092, 5.0, 0.0025
    vt = ratio * vn
    res = impact(device, ALUMINA, r, vn, wall=True, mu=mu, vt=vt)
    e_meas = res["v_after"][2] / vn
    assert e_meas == pytest.approx(1.0, abs=0.01)
    w_ref = 5 * mu * (1 + 1.0) * vn / (2 * r)
    vt_ref = vt - mu * (1 + 1.0) * vn
    # the Mindlin spring sticks briefly at first touch before sliding: a few per cent
    assert abs(res["w_after"][1]) == pytest.approx(w_ref, rel=0.03)
    assert res["v_after"][0] == pytest.approx(vt_ref, rel=0.01)


def test_rigid_wall_is_the_stiff_limit_and_differs_from_an_elastic_one(device):
    """Material.rigid drops the wall's compliance: 1/E* = (1 - nu^2)/E of the sphere alone.  The same impact
    on a wall of G = 1e25 Pa (compliance ~1e-25 of the sphere's) must agree to float32 rounding; on a wall of
    the sphere's own material E* halves and the Hertz maximum overlap, delta_max ~ E*^(-2/5), grows by
    2^(2/5) = 1.3195 (to a few dt/t_c)."""
    rigid = impact(device, AL, 0.10, 0.2, wall=True)
    stiff = impact(device, AL, 0.10, 0.2, wall=True, wall_mat=(AL[0], RIGID_G, 0.3))
    same = impact(device, AL, 0.10, 0.2, wall=True, wall_mat=AL)
    assert rigid["dmax_ref"] == pytest.approx(stiff["dmax_ref"], rel=1e-12)
    assert rigid["dmax"] == pytest.approx(stiff["dmax"], rel=1e-5)
    assert rigid["dmax"] == pytest.approx(rigid["dmax_ref"], rel=4.0 / 400)
    assert same["dmax"] / rigid["dmax"] == pytest.approx(2 ** 0.4, rel=4.0 / 400)


def test_particles_of_a_rigid_material_are_refused():
    from dem_warp.errors import ConfigError
    b = builder({"w": (7800.0, 8e10, 0.3, True)}, {("w", "w"): (0.5, 0.3, 0.0)})
    b.add_particles([[0.0, 0.0, 0.0]], 0.01, "w")
    with pytest.raises(ConfigError, match="materials.w.rigid"):
        b.finalize("cpu")


@pytest.mark.parametrize("e", [0.1, 0.5, 0.9])
def test_clipped_normal_force_keeps_the_restitution_and_never_pulls(device, e):
    """normal_force = "clipped": the total normal force is max(F_n + F_n^d, 0) and beta = clipped_beta(e),
    solved so that the clipped law rebounds at e (the dimensionless contact returns e to 1e-9); the DEM run
    must rebound at e to a few dt/t_c and the force on the sphere never point into the wall."""
    from dem_warp.laws.normal import _rebound_ratio_clipped, clipped_beta
    assert _rebound_ratio_clipped(clipped_beta(e)) == pytest.approx(e, abs=1e-9)
    res = impact(device, AL, 0.01, 1.0, wall=True, e=e, normal_force="clipped")
    assert res["v_after"][2] / 1.0 == pytest.approx(e, abs=3.0 / 400)
    assert res["fmin"] >= 0.0
    edem = impact(device, AL, 0.01, 1.0, wall=True, e=e)
    assert edem["fmin"] < 0.0  # the EDEM law pulls at the end of the contact


@pytest.mark.parametrize("e", [0.1, 0.5, 0.9])
def test_oblique_sliding_impact_with_the_clipped_normal_force(device, e):
    """Gross sliding throughout (v_t / v_n = 4 > 7 mu (1 + e) / 2 = 2.66 at mu = 0.4, e = 0.9), rigid-body
    impulse closed forms: normal impulse (1 + e) m v_n, all repulsive with the clipped force, so

        v_t' / v_t = 1 - mu (1 + e) / tan(theta)      (tan theta = v_t / v_n)
        omega'     = 5 mu (1 + e) v_n / (2 R)

    to 1 % (the lever arm is R - delta at the wall: delta / R ~ 1e-3 here)."""
    mu, vn, r = 0.4, 1.0, 0.0025
    vt = 4.0 * vn
    res = impact(device, ALUMINA, r, vn, wall=True, e=e, mu=mu, vt=vt, normal_force="clipped")
    assert res["v_after"][2] / vn == pytest.approx(e, abs=3.0 / 400)
    assert res["v_after"][0] / vt == pytest.approx(1 - mu * (1 + e) / (vt / vn), rel=0.01)
    assert abs(res["w_after"][1]) == pytest.approx(5 * mu * (1 + e) * vn / (2 * r), rel=0.01)


@pytest.mark.parametrize("z0", [0.0, 0.7])
def test_small_sphere_overlap_on_a_large_plate_far_from_the_origin(device, z0):
    """A 10 um glass sphere bouncing (e = 1) on a 1 m plate of two triangles at height z0: float32
    coordinates of 0.7 m are 6e-8 m apart, three times the largest overlap (2.2e-8 m), so the overlap must
    come from the compensated position (x - x_comp, float64) and the face in float64.  Elastic law
    F = 4/3 E* sqrt(R) delta^(3/2), so delta_F = (F / (4/3 E* sqrt R))^(2/3) must equal the true overlap
    R - (z - z_wall) to 1e-3 (float32 force: ~1e-7) while delta > delta_max / 10, and the rebound be 1 to
    3 dt/t_c."""
    R, v = 10e-6, 1.0
    b = builder({"s": GLASS, "w": (2800.0, 2e10, 0.2, True)}, {("s", "s"): (1.0, 0, 0), ("s", "w"): (1.0, 0, 0)})
    floor(b, "w", size=1.0, z=z0)
    zw = float(np.float32(z0))
    zi = np.float32(zw + R)
    while float(zi) - zw < R:  # start just out of contact, exactly representable
        zi = np.nextafter(zi, np.float32(np.inf))
    b.add_particles([[0.71, 0.33, float(zi)]], R, "s", velocity=[[0, 0, -v]])
    model = b.finalize(device)
    state = model.state()
    mass = GLASS[0] * 4 / 3 * math.pi * R**3
    e_star = effective_youngs(dw.Material("s", *GLASS), None)
    dmax_ref, _, tc = hertz_reference(mass, R, e_star, v)
    solver = dw.Solver(model, dt=tc / 400, skin=0.2 * R)
    c = solver.contacts(state)
    worst = 0.0
    for _ in range(4000):
        # the step's force is evaluated at the position it starts from
        z = float(state.x.numpy()[0, 2]) - float(state.x_comp.numpy()[0, 2])
        delta = R - (z - zw)
        solver.step(state, c)
        if delta > 0.1 * dmax_ref:
            fz = float(state.f.numpy()[0, 2])
            delta_f = (fz / (4 / 3 * e_star * math.sqrt(R))) ** (2 / 3)
            worst = max(worst, abs(delta_f / delta - 1))
        if state.v.numpy()[0, 2] > 0 and delta < 0:
            break
    assert worst < 1e-3
    assert state.v.numpy()[0, 2] / v == pytest.approx(1.0, abs=3.0 / 400)


@pytest.mark.parametrize("e", [0.1, 0.5, 0.9])
def test_spinning_sphere_on_a_plane_with_the_clipped_normal_force(device, e):
    """A sphere spinning at omega0 about y drops straight onto a plane (mu = 0.4): its contact point slips at
    -R omega0 along x, and with R omega0 = 4 v_n > 7 mu (1 + e) v_n / 2 it slides throughout, so

        v_x'   = mu (1 + e) v_n
        omega' = omega0 - 5 mu (1 + e) v_n / (2 R)

    to 1 % (normal impulse (1 + e) m v_n, all of it repulsive with the clipped force)."""
    mu, vn, r = 0.4, 1.0, 0.0025
    w0 = 4.0 * vn / r
    res = impact(device, ALUMINA, r, vn, wall=True, e=e, mu=mu, normal_force="clipped", w0=(0.0, w0, 0.0))
    assert res["v_after"][2] / vn == pytest.approx(e, abs=3.0 / 400)
    assert res["v_after"][0] == pytest.approx(mu * (1 + e) * vn, rel=0.01)
    assert w0 - res["w_after"][1] == pytest.approx(5 * mu * (1 + e) * vn / (2 * r), rel=0.01)
