"""Hertz normal contact with EDEM's restitution damping.

    F_n   = 4/3 E* sqrt(R*) delta^(3/2)                      (elastic)
    S_n   = 2 E* sqrt(R* delta)                              (normal stiffness)
    F_n^d = -2 sqrt(5/6) beta sqrt(S_n m*) v_n                (damping)
    beta  = ln(e) / sqrt(ln(e)^2 + pi^2)                      (beta <= 0)

``v_n`` is the approach speed (positive while the pair closes).  The total
normal force ``F_n + F_n^d`` is clipped at zero: a contact never pulls, so
the damping cannot make two separating particles stick (cohesion comes from
bonds only).  The restitution this produces is verified in
``tests/test_impact.py`` against a high-accuracy integration of the same
one-degree-of-freedom law.
"""
import math

import warp as wp


@wp.struct
class PairParams:
    """Constants of one material pair (mixing already applied)."""

    E_star: float
    """Effective Young's modulus E* [Pa]: 1/E* = (1-nu_i^2)/E_i + (1-nu_j^2)/E_j."""
    G_star: float
    """Effective shear modulus G* [Pa]: 1/G* = 2(2-nu_i)(1+nu_i)/E_i + 2(2-nu_j)(1+nu_j)/E_j."""
    beta: float
    """Damping ratio beta = ln e / sqrt(ln^2 e + pi^2) [-], <= 0."""
    mu_s: float
    """Static (Coulomb) friction coefficient [-]."""
    mu_r: float
    """Rolling friction coefficient [-] (constant directional torque)."""


SQRT_5_6 = wp.constant(math.sqrt(5.0 / 6.0))


def damping_beta(restitution: float) -> float:
    """beta(e) = ln e / sqrt(ln^2 e + pi^2); e in (0, 1]; e = 1 gives 0."""
    if not (0.0 < restitution <= 1.0):
        raise ValueError(f"restitution={restitution!r} must lie in (0, 1]")
    le = math.log(restitution)
    return le / math.sqrt(le * le + math.pi * math.pi)


@wp.func
def hertz_normal(delta: float, v_approach: float, E_star: float, R_star: float, m_star: float, beta: float):
    """Normal force magnitude [N] (>= 0) and normal stiffness S_n [N/m].

    delta: overlap [m] (> 0); v_approach: normal approach speed [m/s];
    R_star [m], m_star [kg] effective radius and mass.
    """
    sqrt_rd = wp.sqrt(R_star * delta)
    s_n = 2.0 * E_star * sqrt_rd
    f_el = (4.0 / 3.0) * E_star * sqrt_rd * delta
    f_d = -2.0 * SQRT_5_6 * beta * wp.sqrt(s_n * m_star) * v_approach
    return wp.max(f_el + f_d, 0.0), s_n
