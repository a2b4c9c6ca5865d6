"""The Hertz-Mindlin contact of one pair: normal + tangential, as one function.

Used for particle-particle and particle-wall contacts alike (a wall is a
partner with infinite radius and mass: R* = R_i, m* = m_i).
"""
import warp as wp

from .normal import PairParams, hertz_normal
from .tangential import mindlin_tangential

wp.set_module_options({"enable_backward": False})  # no adjoints: the cold compile is ~5x faster


@wp.func
def hertz_mindlin(delta: float, n: wp.vec3, v_rel: wp.vec3, xi_old: wp.vec3, dt: float, pp: PairParams,
                  r_star: float, m_star: float):
    """Contact force on the particle [N], its tangential part [N], the
    repulsive normal magnitude max(F_n, 0) [N] and the new tangential
    displacement [m].  n points from the particle to its partner; v_rel is
    the particle's velocity relative to the partner at the contact point."""
    vn = wp.dot(v_rel, n)
    fn, s_n = hertz_normal(delta, vn, pp.E_star, r_star, m_star, pp.beta)
    fp = wp.max(fn, 0.0)
    if pp.clip != 0:
        fn = fp
    v_t = v_rel - vn * n
    ft, xi = mindlin_tangential(xi_old, n, v_t, dt, delta, fp, pp.G_star, r_star, m_star, pp.beta, pp.mu_s)
    return -fn * n + ft, ft, fp, xi
