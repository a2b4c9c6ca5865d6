"""Stokes's point-force solution and the arrival rule of dem_warp.analysis.waves (scripts/body_waves.py)."""
import numpy as np

from dem_warp.analysis import waves as W

RHO, ALPHA, BETA = 1500.0, 73.0, 44.0  # the full-scale bed's density [kg/m3], P speed, an S speed [m/s]


def test_stokes_matches_kelvin_for_a_step_force():
    # F(t) = F0 H(t): long after r/beta, u_x -> F0 (3 - 4 nu) / (16 pi mu (1 - nu) r)   (Kelvin),
    # mu = rho beta^2, (alpha/beta)^2 = 2 (1 - nu) / (1 - 2 nu).  The near field's integrand tau F0 is linear in
    # tau, which the trapezoid rule integrates exactly: agreement to float64 rounding.
    t = np.arange(0.0, 0.06, 2e-5)
    f0, r = 10.0, 0.2
    u = W.stokes_nodal_ux(t, r, np.full_like(t, f0), RHO, ALPHA, BETA)
    k = (ALPHA / BETA) ** 2
    nu = (k - 2.0) / (2.0 * k - 2.0)
    static = W.kelvin_nodal_ux(r, f0, RHO * BETA ** 2, nu)
    assert abs(u[-1] / static - 1.0) < 1e-10
    # before the P wave arrives nothing moves; the near field (negative) comes first, at r / alpha
    assert np.all(u[t < r / ALPHA - 2e-5] == 0.0)
    between = (t > r / ALPHA + 1e-4) & (t < r / BETA - 1e-4)
    assert np.all(u[between] < 0.0)


def test_signed_arrival_rules_return_the_s_speed_on_the_nodal_plane():
    # the board's 100 Hz push -- F ~ sin(2 pi f t), or cos (a displacement-driven board's force starts with its
    # velocity) -- sampled as the script samples (every second step of the full-scale dt 2.2e-5 s); each
    # arrival is late by less than one sample dt_s, so the fitted speed is within 2 dt_s / (time span of the
    # arrivals) of beta.  The first pulse's maximum of a sine force is pulled early by the near field (-2 % at
    # 100-250 mm): the peak rule is held to that with the cosine force only.
    dt_s = 4.4e-5
    t = np.arange(0.0, 0.012, dt_s)
    r = np.array([0.05, 0.10, 0.15, 0.20, 0.25])
    for shape in (np.sin, np.cos):
        force = shape(2 * np.pi * 100.0 * t)
        for beta in (44.0, 56.0):
            arr, pk = [], []
            for ri in r:
                v = np.gradient(W.stokes_nodal_ux(t, ri, force, RHO, ALPHA, beta), t)
                arr.append(W.first_arrival(t, v, 0.2, sign=1.0))
                pk.append(W.first_peak(t, v, 0.2, sign=1.0))
            arr, pk = np.array(arr), np.array(pk)
            assert np.all(arr >= r / beta - dt_s)  # never before the S wave: the near-field precursor is negative
            assert np.all(pk >= arr)
            tol = 2 * dt_s / (arr[-1] - arr[0])
            assert abs(W.speed(r, arr) / beta - 1.0) < tol
            if shape is np.cos:
                assert abs(W.speed(r[1:], pk[1:]) / beta - 1.0) < 2 * dt_s / (pk[-1] - pk[1])


def test_first_arrival_and_speed_edges():
    t = np.arange(10) * 0.1
    v = np.array([0, 0, -5, 1, 2, 10, 3, 0, 0, 0], float)
    assert W.first_arrival(t, v, 0.2) == t[4]  # 2 >= 0.2 x 10; the -5 has the wrong sign
    assert W.first_arrival(t, v, 0.2, sign=-1.0) == t[2]
    assert np.isnan(W.first_arrival(t, np.zeros(10)))
    # the first pulse's maximum: 10 at t[3]; a later, larger pulse after the signal fell below half does not count
    w = np.array([0, 2, 6, 10, 4, 1, 0, 20, 0, 0], float)
    assert W.first_peak(t, w, 0.05) == t[3]
    assert W.first_peak(t, v, 0.2) == t[5]
    assert np.isnan(W.first_peak(t, np.zeros(10)))
    assert abs(W.speed([0.1, 0.2, 0.3], [1.0, 2.0, 3.0]) - 0.1) < 1e-12  # d = 0.1 m/s x t
    assert np.isnan(W.speed([0.1, 0.2], [1.0, np.nan]))


def test_axis_and_nodal_groups_select_the_right_particles():
    c = np.array([0.25, 0.3, 0.1])
    face = 0.2525
    x = np.array([
        [face + 0.050, 0.30, 0.10],   # 0: on the axis, 50 mm ahead
        [face + 0.058, 0.31, 0.11],   # 1: 58 mm ahead, 14 mm off the axis
        [face + 0.050, 0.33, 0.10],   # 2: 30 mm off the axis
        [face + 0.100, 0.30, 0.10],   # 3: 100 mm ahead
        [0.25, 0.30, 0.20],           # 4: nodal plane, 100 mm above
        [0.26, 0.40, 0.10],           # 5: nodal plane (10 mm off it), 100 mm to the side
        [0.25, 0.30, 0.00],           # 6: 100 mm below: not in the upper half ring
        [0.30, 0.30, 0.20],           # 7: 50 mm off the plane
    ])
    ax = W.axis_groups(x, face, c, [0.05, 0.1], half_length=0.01, radius=0.02)
    assert [list(g) for g in ax] == [[0, 1], [3]]
    nod = W.nodal_groups(x, c, [0.1], half_width=0.01, half_thickness=0.025)
    assert list(nod[0]) == [4, 5]
    assert list(W.nodal_groups(x, c, [0.1], 0.01, 0.025, upper=False)[0]) == [4, 5, 6]
    v = np.zeros((8, 3))
    v[4, 0], v[5, 0] = 1.0, 3.0
    m = W.group_means(v, nod + [np.array([], int)])
    assert m[0] == 2.0 and np.isnan(m[1])
