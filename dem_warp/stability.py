"""The time step's stability limit of a bonded bed: its highest natural frequency.

Symplectic Euler is stable for omega dt < 2, omega the highest angular frequency of the linearised system.
:func:`dem_warp.bonds.bond_time_step_bound` bounds omega by Gershgorin's theorem: every bond of the most
bonded particle counted at its full stiffness in every direction, and its neighbours moving against it.  That
is sharp for a lattice, whose staggered mode does exactly that, but in a random packing the bonds point every
way and the neighbours are not all in anti-phase, so the real limit lies higher (measured on the quickstart's
random bed: stable at rest up to 1.8 x the Gershgorin bound, docs/scene.md).

:func:`network_frequency` computes omega_max itself: the largest eigenvalue of M^-1/2 K M^-1/2, with K the
stiffness of the bonds -- exactly the linearised parallel bond of :mod:`dem_warp.laws.bond`,

    delta = u_i - u_j + (theta_i l_i + theta_j l_j) x n,   phi = theta_i - theta_j
    E     = 1/2 S_n A delta_n^2 + 1/2 S_t A |delta_t|^2 + 1/2 S_t J phi_n^2 + 1/2 S_n (J/2) |phi_t|^2

(l_i, l_j: the bond point's levers on the centre line) -- and, optionally, of the particle contacts that
touch in the given positions (Hertz-Mindlin's tangent stiffnesses 2 E* sqrt(R* d) and 8 G* sqrt(R* d) at the
contact point, l = R - d/2), found by Lanczos iteration (scipy's eigsh) on a matrix-free product over the
springs.  M: mass and moment of inertia 2/5 m R^2 of each free particle (fixed ones do not move).  Walls'
contacts are not counted (they add to the particles touching them a stiffness of the order of one
contact's).  The result is the limit of the bed at rest in those positions; a load (the board) compresses
contacts and lowers it, so a run keeps a margin below it (docs/scene.md, 'The time step').
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Springs:
    """Linear springs between particle pairs: what :func:`network_frequency` diagonalises.

    i, j: particle indices (S,); n: unit vectors from i to j (S, 3); li, lj: levers of the spring's point from
    the centres along n [m] (S,); kn, kt: normal and tangential force stiffness [N/m] (S,); ktw, kb: twisting
    and bending moment stiffness [N m/rad] (S,)."""

    i: np.ndarray
    j: np.ndarray
    n: np.ndarray
    li: np.ndarray
    lj: np.ndarray
    kn: np.ndarray
    kt: np.ndarray
    ktw: np.ndarray
    kb: np.ndarray

    @staticmethod
    def concat(parts) -> "Springs":
        """The springs of several Springs (None and empty ones skipped) in one."""
        parts = [p for p in parts if p is not None and len(p.i)]
        if not parts:
            z = np.zeros(0)
            return Springs(z.astype(int), z.astype(int), np.zeros((0, 3)), z, z, z, z, z, z)
        return Springs(*(np.concatenate([getattr(p, f) for p in parts]) for f in
                         ("i", "j", "n", "li", "lj", "kn", "kt", "ktw", "kb")))


def bond_springs(x, radius, pairs, params) -> Springs:
    """The bonds ``pairs`` (B, 2) at positions ``x`` [m] (N, 3) with radii [m] (N,): the levers split the
    centre distance in the ratio of the radii (kernels/bonds.py)."""
    x = np.asarray(x, np.float64)
    radius = np.asarray(radius, np.float64)
    i, j = np.asarray(pairs, np.int64).T
    d = x[j] - x[i]
    dist = np.linalg.norm(d, axis=1)
    li = dist * radius[i] / (radius[i] + radius[j])
    ones = np.ones(len(i))
    A, J = params.area, params.polar_moment
    return Springs(i, j, d / dist[:, None], li, dist - li, params.normal_stiffness * A * ones,
                   params.shear_stiffness * A * ones, params.shear_stiffness * J * ones,
                   params.normal_stiffness * 0.5 * J * ones)


def contact_springs(x, radius, material, e_star, g_star) -> Springs:
    """The touching particle pairs (overlap d = R_i + R_j - |x_j - x_i| > 0) as Hertz-Mindlin tangent springs:
    kn = 2 E* sqrt(R* d), kt = 8 G* sqrt(R* d), at the contact point (lever R - d/2); ``e_star``, ``g_star``:
    the pair tables [Pa] (materials x materials) indexed by ``material`` (N,)."""
    from scipy.spatial import cKDTree
    x = np.asarray(x, np.float64)
    radius = np.asarray(radius, np.float64)
    pairs = cKDTree(x).query_pairs(2.0 * float(radius.max()), output_type="ndarray")
    if len(pairs) == 0:
        return Springs.concat([])
    i, j = pairs[:, 0], pairs[:, 1]
    d = x[j] - x[i]
    dist = np.linalg.norm(d, axis=1)
    ov = radius[i] + radius[j] - dist
    t = ov > 0
    i, j, d, dist, ov = i[t], j[t], d[t], dist[t], ov[t]
    rs = radius[i] * radius[j] / (radius[i] + radius[j])
    s = np.sqrt(rs * ov)
    mi, mj = np.asarray(material)[i], np.asarray(material)[j]
    z = np.zeros(len(i))
    return Springs(i, j, d / dist[:, None], radius[i] - 0.5 * ov, radius[j] - 0.5 * ov,
                   2.0 * np.asarray(e_star)[mi, mj] * s, 8.0 * np.asarray(g_star)[mi, mj] * s, z, z)


def apply_stiffness(springs: Springs, q: np.ndarray) -> np.ndarray:
    """K q for generalised displacements q (N, 6): translations u [m] and rotations theta [rad] of each
    particle; returns the generalised restoring load K q (N, 6) [N, N m] (the force on each particle is -K q)."""
    s = springs
    u, th = q[:, :3], q[:, 3:]
    n = s.n
    delta = u[s.i] - u[s.j] + np.cross(th[s.i] * s.li[:, None] + th[s.j] * s.lj[:, None], n)
    dn = np.einsum("ij,ij->i", delta, n)
    f = -(s.kn * dn)[:, None] * n - s.kt[:, None] * (delta - dn[:, None] * n)  # force on i
    phi = th[s.i] - th[s.j]
    pn = np.einsum("ij,ij->i", phi, n)
    mo = -(s.ktw * pn)[:, None] * n - s.kb[:, None] * (phi - pn[:, None] * n)  # moment on i
    gi = np.hstack([f, mo + np.cross(s.li[:, None] * n, f)])
    gj = np.hstack([-f, -mo + np.cross(s.lj[:, None] * n, f)])
    N = q.shape[0]
    out = np.empty((N, 6))
    for c in range(6):
        out[:, c] = -(np.bincount(s.i, gi[:, c], minlength=N) + np.bincount(s.j, gj[:, c], minlength=N))
    return out


def network_frequency(springs: Springs, mass, radius, fixed=None, *, tol=1e-6) -> float:
    """Highest angular frequency omega_max [rad/s] of the springs between particles of ``mass`` [kg] (N,) and
    ``radius`` [m] (N,) (moment of inertia 2/5 m R^2); ``fixed`` (N,) bool: particles that do not move."""
    from scipy.sparse.linalg import LinearOperator, eigsh
    mass = np.asarray(mass, np.float64)
    radius = np.asarray(radius, np.float64)
    N = len(mass)
    if len(springs.i) == 0:
        return 0.0
    free = np.ones(N, bool) if fixed is None else ~np.asarray(fixed, bool)
    w = np.zeros((N, 6))
    w[:, :3] = (free / np.sqrt(mass))[:, None]
    w[:, 3:] = (free / np.sqrt(0.4 * mass * radius**2))[:, None]

    def mv(v):
        q = v.reshape(N, 6) * w
        return (apply_stiffness(springs, q) * w).reshape(-1)

    op = LinearOperator((6 * N, 6 * N), matvec=mv, dtype=np.float64)
    v0 = np.random.default_rng(0).normal(size=6 * N)
    lam = eigsh(op, k=1, which="LA", tol=tol, v0=v0, return_eigenvectors=False)[0]
    return math.sqrt(max(float(lam), 0.0))


def bed_springs(model, x, bonds=None, *, contacts=True) -> Springs:
    """The springs of a bed: its intact bonds, and with ``contacts`` the touching particle pairs in the
    positions ``x`` [m] (N, 3), in the solver's rows as the model's arrays (``state.x.numpy()``;
    ``model.to_solver`` turns the caller's ids into them)."""
    parts = []
    if bonds is not None and bonds.count:
        act = bonds.data.active.numpy()[: bonds.count] != 0
        parts.append(bond_springs(x, model.radius_np, bonds.pairs[act], bonds.params))
    if contacts:
        pa = model.pair_numpy
        parts.append(contact_springs(x, model.radius_np, model.material_np, pa["E_star"], pa["G_star"]))
    return Springs.concat(parts)


def step_limit(model, x, bonds=None, *, contacts=True) -> float:
    """2 / omega_max [s]: the largest step symplectic Euler takes stably for the bonds (and, with ``contacts``,
    the touching pairs) of the bed in positions ``x`` [m] (N, 3, the solver's rows: bed_springs); inf when nothing
    couples the particles."""
    s = bed_springs(model, x, bonds, contacts=contacts)
    w = network_frequency(s, model.mass_np, model.radius_np, model.fixed_np)
    return 2.0 / w if w > 0 else math.inf


def state_limits(cfg, path=None, *, contacts=True) -> dict:
    """The step limits of a scene's 0-moment state (``path``, default its prepared file): particle and bond
    counts, the most bonds on one particle, the Gershgorin bound the solver enforces, 2 / omega_max of the
    bonds alone and with the touching pairs, and the scene's dt [s]."""
    from pathlib import Path

    from . import checkpoint
    from .errors import OutputError
    from .factory import build_model, prepared_path
    from .scenebuild import scene_bond_params
    from .solver import Solver
    path = Path(path) if path else prepared_path(cfg)
    if not path.exists():
        raise OutputError(f"{path} does not exist: `dem-warp prepare SCENE` builds the 0-moment state first")
    arrays, attrs = checkpoint.load(path)
    x = np.asarray(arrays["x"], np.float64)
    model = build_model(cfg, x, np.asarray(arrays["radius"], np.float64), "cpu", sensor=cfg.sensor_in_prepare)
    params = scene_bond_params(cfg)
    bonds = checkpoint.restore_bonds(model, arrays, params) if params is not None else None
    out = {"file": str(path), "particles": model.particle_count, "bonds": bonds.count if bonds else 0,
           "dt": cfg.dt}
    if bonds is not None and bonds.count:
        out["gershgorin"], out["max_bonds"] = Solver(model, dt=cfg.dt).bond_time_step_bound(bonds)
    out["network_bonds"] = step_limit(model, x, bonds, contacts=False)
    if contacts:
        out["network_contacts"] = step_limit(model, x, bonds, contacts=True)
    return out
