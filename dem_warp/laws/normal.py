"""Hertz normal contact with EDEM's restitution damping.

    F_n   = 4/3 E* sqrt(R*) delta^(3/2)                      (elastic)
    S_n   = 2 E* sqrt(R* delta)                              (normal stiffness)
    F_n^d = -2 sqrt(5/6) beta sqrt(S_n m*) v_n                (damping)
    beta  = ln(e) / sqrt(ln(e)^2 + pi^2)                      (beta <= 0)

``v_n`` is the approach speed (positive while the pair closes).

The total normal force ``F_n + F_n^d`` is **not** clipped at zero: near the
end of a contact the damping may pull slightly, as in EDEM and LIGGGHTS'
default ``hertz`` model.  Only then does this damping give a rebound ratio
equal to the input e for a Hertz spring (``tests/test_impact.py``: clipping
would turn e = 0.25 into 0.36, e = 0.51 into 0.56).  The Coulomb cap and the
rolling torque use ``max(F_n, 0)``.
"""
import math

import warp as wp

wp.set_module_options({"enable_backward": False})  # no adjoints: the cold compile is ~5x faster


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
    """Normal force [N] (repulsive positive; may be slightly negative while
    separating) and normal stiffness S_n [N/m].

    delta: overlap [m] (> 0); v_approach: normal approach speed [m/s];
    R_star [m], m_star [kg] effective radius and mass.
    """
    sqrt_rd = wp.sqrt(R_star * delta)
    s_n = 2.0 * E_star * sqrt_rd
    f_el = (4.0 / 3.0) * E_star * sqrt_rd * delta
    f_d = -2.0 * SQRT_5_6 * beta * wp.sqrt(s_n * m_star) * v_approach
    return f_el + f_d, s_n
