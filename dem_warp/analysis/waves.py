"""Body waves from the board: Stokes's point-force solution, particle-velocity averages and arrival times.

The board, moving along x, acts on the bed as a point force F(t) x (its 5 mm x 50 mm x 40 mm box is small
against the distances read).  In an isotropic elastic solid of density rho, P speed alpha and S speed beta,
Stokes's solution (Aki & Richards, Quantitative Seismology, eq. 4.23) gives on the force's nodal plane
(x = the board's x, the direction cosine gamma_x = 0) the displacement along x

    u_x(r, t) = 1 / (4 pi rho) [ -(1 / r^3) int_{r/alpha}^{r/beta} tau F(t - tau) dtau
                                 + F(t - r / beta) / (beta^2 r) ]

-- no far-field P wave there (its amplitude is gamma_x^2), the S wave's far field, and a near field that
starts at the P time with the opposite sign.  On the axis ahead of the board (gamma_x = 1) the far field is
the P wave, F(t - r / alpha) / (alpha^2 r), and the near field has the force's own sign.  So the P speed is
read on the axis and the S speed on the nodal plane, each from the first time the mean particle velocity
along x reaches a fraction of its largest value *with the push's sign* (the near field's opposite-signed
precursor on the nodal plane does not count), and from the time of the first pulse's maximum:
tests/test_waves.py checks that both rules return beta from the solution itself, and the solution against
Kelvin's static one.

Used by scripts/body_waves.py (docs/stiffness.md, "S waves from particle velocities").
"""
from __future__ import annotations

import numpy as np


def stokes_nodal_ux(t: np.ndarray, r: float, force: np.ndarray, rho: float, alpha: float, beta: float) -> np.ndarray:
    """u_x [m], shape (len(t),), at distance ``r`` [m] on the nodal plane of a point force ``force`` [N] along
    x sampled at the uniformly spaced times ``t`` [s] (zero before t[0]), in a solid of density ``rho``
    [kg/m3], P speed ``alpha`` and S speed ``beta`` [m/s] (the module's equation; trapezoid rule)."""
    t = np.asarray(t, np.float64)
    force = np.asarray(force, np.float64)
    dt = float(t[1] - t[0])
    n_tau = max(int(np.ceil((r / beta - r / alpha) / dt)), 1)
    tau = np.linspace(r / alpha, r / beta, n_tau + 1)
    w = np.full(tau.shape, tau[1] - tau[0])
    w[[0, -1]] *= 0.5
    ft = np.interp(t[:, None] - tau[None, :], t, force, left=0.0)
    near = -(ft * (tau * w)[None, :]).sum(1) / r ** 3
    far = np.interp(t - r / beta, t, force, left=0.0) / (beta ** 2 * r)
    return (near + far) / (4.0 * np.pi * rho)


def kelvin_nodal_ux(r: float, force: float, shear_modulus: float, poisson: float) -> float:
    """Kelvin's static displacement [m] along x at distance ``r`` [m] on the nodal plane of a point force
    ``force`` [N] along x: u_x = F (3 - 4 nu) / (16 pi mu (1 - nu) r)."""
    return force * (3.0 - 4.0 * poisson) / (16.0 * np.pi * shear_modulus * (1.0 - poisson) * r)


def first_arrival(t: np.ndarray, v: np.ndarray, fraction: float = 0.2, sign: float = 1.0) -> float:
    """The first time [s] at which ``sign`` x ``v`` reaches ``fraction`` of its largest value in the record
    (NaN if it never rises above 0)."""
    s = sign * np.asarray(v, np.float64)
    peak = np.nanmax(s)
    if not peak > 0:
        return float("nan")
    return float(np.asarray(t)[np.nonzero(s >= fraction * peak)[0][0]])


def first_peak(t: np.ndarray, v: np.ndarray, fraction: float = 0.2, sign: float = 1.0) -> float:
    """The time [s] of the first pulse's maximum of ``sign`` x ``v``: from its first_arrival on, the
    largest value before the signal first falls below half of the largest value so far (NaN if it never
    arrives).  A broadband pulse's front and its maximum travel at different speeds in a dispersive bed
    (docs/stiffness.md, "S waves from particle velocities"): the two rules say how far apart."""
    t = np.asarray(t)
    s = sign * np.asarray(v, np.float64)
    a = first_arrival(t, v, fraction, sign)
    if not np.isfinite(a):
        return float("nan")
    i0 = int(np.nonzero(t == a)[0][0])
    run = np.maximum.accumulate(s[i0:])
    below = np.nonzero(s[i0:] < 0.5 * run)[0]
    end = i0 + (int(below[0]) if len(below) else len(s) - i0)
    return float(t[i0 + int(np.argmax(s[i0:end]))])


def speed(distances: np.ndarray, arrivals: np.ndarray) -> float:
    """The slope [m/s] of the least-squares line of distance [m] against arrival time [s] (NaN for fewer
    than two finite arrivals)."""
    d, a = np.asarray(distances, np.float64), np.asarray(arrivals, np.float64)
    ok = np.isfinite(a)
    return float(np.polyfit(a[ok], d[ok], 1)[0]) if ok.sum() >= 2 else float("nan")


def axis_groups(x: np.ndarray, face_x: float, center: np.ndarray, distances, half_length: float,
                radius: float) -> list:
    """Particle indices of a cylinder along x ahead of the board for each distance [m] from its face
    ``face_x`` [m]: centres within ``radius`` [m] of the line through ``center`` [m] (y, z used) and within
    ``half_length`` [m] of face_x + distance.  ``x``: positions [m], shape (n, 3)."""
    x = np.asarray(x, np.float64)
    off = np.hypot(x[:, 1] - center[1], x[:, 2] - center[2])
    return [np.nonzero((off <= radius) & (np.abs(x[:, 0] - face_x - d) <= half_length))[0] for d in distances]


def nodal_groups(x: np.ndarray, center: np.ndarray, distances, half_width: float, half_thickness: float,
                 upper: bool = True) -> list:
    """Particle indices of half rings on the board's nodal plane for each distance [m] from its centre
    ``center`` [m]: centres within ``half_thickness`` [m] of the plane x = center_x, at a distance
    rho = |(y, z) - (center_y, center_z)| within ``half_width`` [m] of the distance, and (``upper``) not
    below the centre (the floor, nearer, would reflect into the lower half first)."""
    x = np.asarray(x, np.float64)
    rho = np.hypot(x[:, 1] - center[1], x[:, 2] - center[2])
    near = np.abs(x[:, 0] - center[0]) <= half_thickness
    if upper:
        near &= x[:, 2] >= center[2]
    return [np.nonzero(near & (np.abs(rho - d) <= half_width))[0] for d in distances]


def group_means(v: np.ndarray, groups: list, component: int = 0) -> np.ndarray:
    """Mean of one velocity component [m/s] over each group of particle indices, shape (len(groups),)
    (NaN for an empty group).  ``v``: velocities [m/s], shape (n, 3)."""
    return np.array([float(v[g, component].mean()) if len(g) else np.nan for g in groups])
