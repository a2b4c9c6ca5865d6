"""Hertz normal contact with EDEM's restitution damping.

    F_n   = 4/3 E* sqrt(R*) delta^(3/2)                      (elastic)
    S_n   = 2 E* sqrt(R* delta)                              (normal stiffness)
    F_n^d = -2 sqrt(5/6) beta sqrt(S_n m*) v_n                (damping)
    beta  = ln(e) / sqrt(ln(e)^2 + pi^2)                      (beta <= 0)

``v_n`` is the approach speed (positive while the pair closes).

Two treatments of the end of a contact (``PairParams.clip``):

* ``normal_force = "edem"`` (clip 0, the default): the total normal force
  ``F_n + F_n^d`` is **not** clipped at zero: near the end of a contact the
  damping may pull slightly, as in EDEM and LIGGGHTS' default ``hertz``
  model.  Only then does this beta give a rebound ratio equal to the input e
  (``tests/test_impact.py``: clipping with the same beta would turn e = 0.25
  into 0.36, e = 0.51 into 0.56).  The Coulomb cap and the rolling torque use
  ``max(F_n, 0)``, so in gross sliding the tangential impulse is mu times the
  repulsive part of the normal impulse, more than mu (1 + e) m v_n: 1.03x at
  e = 0.5, 1.14x at e = 0.1.
* ``normal_force = "clipped"`` (clip 1): the total normal force never pulls
  (the contact ends, in effect, when it reaches zero) and beta is
  recalibrated (``clipped_beta``) so that the rebound ratio is still the
  input e; the normal impulse is then exactly (1 + e) m v_n, all of it
  repulsive, and the Coulomb cap is consistent with it.
"""
import functools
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
    clip: int
    """1: the total normal force is clipped at zero (beta from clipped_beta); 0: it may pull (EDEM) [-]."""


SQRT_5_6 = wp.constant(math.sqrt(5.0 / 6.0))


def damping_beta(restitution: float) -> float:
    """beta(e) = ln e / sqrt(ln^2 e + pi^2); e in (0, 1]; e = 1 gives 0."""
    if not (0.0 < restitution <= 1.0):
        raise ValueError(f"restitution={restitution!r} must lie in (0, 1]")
    le = math.log(restitution)
    return le / math.sqrt(le * le + math.pi * math.pi)


def _rebound_ratio_clipped(beta: float) -> float:
    """Rebound/approach speed of the Hertz law with EDEM damping, total force clipped at zero: the
    dimensionless contact m* = R* = 1, E* = 3/4, v = 1 (the ratio depends on beta alone: the law is
    self-similar in v, m*, R*, E*), integrated until the total force reaches zero while separating."""
    from scipy.integrate import solve_ivp

    def force(d, dv):
        d = max(d, 0.0)
        return d**1.5 - 2.0 * math.sqrt(5.0 / 6.0) * beta * math.sqrt(1.5 * math.sqrt(d)) * dv

    def rhs(t, y):
        return [y[1], -max(force(y[0], y[1]), 0.0)]

    def ends(t, y):  # separating with no repulsion left (or out of contact)
        return force(y[0], y[1]) if y[1] < 0 else 1.0
    ends.terminal, ends.direction = True, -1
    tc = 2.8683 * (1.0 / (0.75**2)) ** 0.2  # Hertz contact time of this dimensionless contact
    sol = solve_ivp(rhs, (0, 20 * tc), [1e-300, 1.0], events=ends, rtol=1e-11, atol=1e-15, max_step=tc / 2000)
    return -float(sol.y_events[0][0][1])


@functools.lru_cache(maxsize=None)
def clipped_beta(restitution: float) -> float:
    """beta [-] that gives rebound ratio e when the total normal force is clipped at zero (solved to 1e-10
    in e against the dimensionless contact); e = 1 gives 0."""
    from scipy.optimize import brentq
    b0 = damping_beta(restitution)
    if restitution >= 1.0:
        return 0.0
    # clipping removes the pull, so the same beta rebounds faster: the answer lies beyond beta(e)
    return brentq(lambda b: _rebound_ratio_clipped(b) - restitution, 4.0 * b0 - 0.5, b0, xtol=1e-12, rtol=1e-12)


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
