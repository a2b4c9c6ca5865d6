"""Tier 1: the pure contact-law functions against their formulas."""
import math

import numpy as np
import pytest
import warp as wp

from dem_warp.laws import damping_beta, hertz_normal, mindlin_tangential
from dem_warp.materials import Material, effective_shear, effective_youngs, rayleigh_time_step

from conftest import F32_EPS


@wp.kernel
def _normal_k(delta: wp.array(dtype=float), vn: wp.array(dtype=float), E: float, R: float, m: float, beta: float,
              fn: wp.array(dtype=float), sn: wp.array(dtype=float)):
    i = wp.tid()
    a, b = hertz_normal(delta[i], vn[i], E, R, m, beta)
    fn[i] = a
    sn[i] = b


@wp.kernel
def _tang_k(xi0: wp.vec3, n: wp.vec3, vt: wp.vec3, dt: float, delta: float, fn: float, G: float, R: float, m: float,
            beta: float, mu: float, ft_out: wp.array(dtype=wp.vec3), xi_out: wp.array(dtype=wp.vec3)):
    ft, xi = mindlin_tangential(xi0, n, vt, dt, delta, fn, G, R, m, beta, mu)
    ft_out[0] = ft
    xi_out[0] = xi


def test_hertz_force_equals_closed_form(device):
    E, R, m = 1.3e7, 0.002, 3.5e-4
    delta = np.array([0.0, 1e-7, 1e-6, 1e-5, 1e-4], dtype=np.float32)
    d = wp.array(delta, dtype=float, device=device)
    fn = wp.zeros(5, dtype=float, device=device)
    sn = wp.zeros(5, dtype=float, device=device)
    wp.launch(_normal_k, dim=5, inputs=[d, wp.zeros(5, dtype=float, device=device), E, R, m, -0.4, fn, sn], device=device)
    # F_n = 4/3 E* sqrt(R*) delta^1.5 ; S_n = 2 E* sqrt(R* delta)
    ref_f = 4.0 / 3.0 * E * np.sqrt(R) * delta.astype(float) ** 1.5
    ref_s = 2.0 * E * np.sqrt(R * delta.astype(float))
    np.testing.assert_allclose(fn.numpy(), ref_f, rtol=8 * F32_EPS, atol=0)
    np.testing.assert_allclose(sn.numpy(), ref_s, rtol=8 * F32_EPS, atol=0)
    assert fn.numpy()[0] == 0.0  # zero force at first touch


def test_normal_damping(device):
    E, R, m, beta = 1.3e7, 0.002, 3.5e-4, damping_beta(0.25)
    delta = 1e-5
    vn = np.array([0.01, -0.01, -100.0], dtype=np.float32)
    fn = wp.zeros(3, dtype=float, device=device)
    sn = wp.zeros(3, dtype=float, device=device)
    wp.launch(_normal_k, dim=3, inputs=[wp.array(np.full(3, delta, np.float32), dtype=float, device=device),
                                        wp.array(vn, dtype=float, device=device), E, R, m, beta, fn, sn], device=device)
    s_n = 2 * E * math.sqrt(R * delta)
    f_el = 4 / 3 * E * math.sqrt(R) * delta**1.5
    c = -2 * math.sqrt(5 / 6) * beta * math.sqrt(s_n * m)  # F_d = c v_n
    out = fn.numpy()
    assert out[0] == pytest.approx(f_el + c * 0.01, rel=1e-5)
    assert out[1] == pytest.approx(f_el - c * 0.01, rel=1e-5)
    # separating fast: the damping may pull (not clipped, as in EDEM/LIGGGHTS)
    assert out[2] == pytest.approx(f_el - c * 100.0, rel=1e-5)
    assert out[2] < 0.0


def test_beta_formula():
    # beta = ln e / sqrt(ln^2 e + pi^2)
    for e in (0.1, 0.25, 0.51, 0.9):
        assert damping_beta(e) == pytest.approx(math.log(e) / math.sqrt(math.log(e) ** 2 + math.pi**2), rel=1e-15)
    assert damping_beta(1.0) == 0.0
    with pytest.raises(ValueError):
        damping_beta(0.0)


def test_mixing_rules_and_rayleigh():
    a = Material("a", 2600, 9.6e6, 0.27)
    b = Material("b", 7865, 7e8, 0.35)
    # E = 2G(1+nu); 1/E* = (1-nu_a^2)/E_a + (1-nu_b^2)/E_b
    assert a.youngs_modulus == pytest.approx(2 * 9.6e6 * 1.27)
    es = 1 / ((1 - 0.27**2) / a.youngs_modulus + (1 - 0.35**2) / b.youngs_modulus)
    assert effective_youngs(a, b) == pytest.approx(es, rel=1e-14)
    gs = 1 / (2 * (2 - 0.27) * 1.27 / a.youngs_modulus + 2 * (2 - 0.35) * 1.35 / b.youngs_modulus)
    assert effective_shear(a, b) == pytest.approx(gs, rel=1e-14)
    # same material: G* = G / (2 (2 - nu))
    assert effective_shear(a, a) == pytest.approx(9.6e6 / (2 * (2 - 0.27)), rel=1e-14)
    # dt_R = pi R sqrt(rho/G) / (0.1631 nu + 0.8766)
    assert rayleigh_time_step(0.004, 2600, 9.6e6, 0.27) == pytest.approx(
        math.pi * 0.004 * math.sqrt(2600 / 9.6e6) / (0.1631 * 0.27 + 0.8766), rel=1e-14)


def test_tangential_spring_and_cap(device):
    E, G, R, m = 1.3e7, 5.5e6, 0.002, 3.5e-4
    delta, dt = 1e-5, 1e-5
    n = wp.vec3(0.0, 0.0, 1.0)
    ft = wp.zeros(1, dtype=wp.vec3, device=device)
    xi = wp.zeros(1, dtype=wp.vec3, device=device)
    s_t = 8 * G * math.sqrt(R * delta)  # S_t = 8 G* sqrt(R* delta)
    # elastic, undamped: F_t = -S_t xi with xi = xi0 + v_t dt
    wp.launch(_tang_k, dim=1, inputs=[wp.vec3(1e-6, 0, 0), n, wp.vec3(0.01, 0, 0), dt, delta, 10.0, G, R, m, 0.0, 0.5,
                                      ft, xi], device=device)
    x_ref = 1e-6 + 0.01 * dt
    assert xi.numpy()[0, 0] == pytest.approx(x_ref, rel=1e-6)
    assert ft.numpy()[0, 0] == pytest.approx(-s_t * x_ref, rel=1e-6)
    # an old displacement with a normal component is rotated into the plane, length kept
    wp.launch(_tang_k, dim=1, inputs=[wp.vec3(3e-6, 0, 4e-6), n, wp.vec3(0.0), dt, delta, 10.0, G, R, m, 0.0, 0.5,
                                      ft, xi], device=device)
    np.testing.assert_allclose(xi.numpy()[0], [5e-6, 0, 0], rtol=1e-6, atol=1e-12)
    # sliding: |F_t| = mu F_n, spring reset so that S_t |xi| = mu F_n
    fn, mu = 1e-3, 0.3
    wp.launch(_tang_k, dim=1, inputs=[wp.vec3(1e-4, 0, 0), n, wp.vec3(0.0), dt, delta, fn, G, R, m, 0.0, mu, ft, xi],
              device=device)
    assert np.linalg.norm(ft.numpy()[0]) == pytest.approx(mu * fn, rel=1e-6)
    assert s_t * np.linalg.norm(xi.numpy()[0]) == pytest.approx(mu * fn, rel=1e-5)

