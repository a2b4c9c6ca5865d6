"""Mindlin no-slip tangential law with EDEM damping and a Coulomb cap.

    S_t   = 8 G* sqrt(R* delta)
    F_t   = -S_t xi - 2 sqrt(5/6) beta sqrt(S_t m*) (-v_t)   -> opposes v_t
    |F_t| <= mu_s F_n   (sliding: the spring is reset so S_t |xi| = mu_s F_n)

``xi`` is the accumulated tangential displacement of the contact [m], kept
per contact (per pair) and rotated into the current tangent plane each step
(its length is kept; LIGGGHTS-PUBLIC 3.8's tangential history, in
src/tangential_model_history.h, projects it without rescaling -- the rescale
is 4 % of a settled 25 k bed's step, BENCHMARKS.md 'Touching pairs first').
``v_t`` is the tangential velocity of the particle relative to its partner at
the contact point.
"""
import warp as wp

from .normal import SQRT_5_6

wp.set_module_options({"enable_backward": False})  # no adjoints: the cold compile is ~5x faster


@wp.func
def mindlin_tangential(
    xi_old: wp.vec3,
    n: wp.vec3,
    v_t: wp.vec3,
    dt: float,
    delta: float,
    f_n: float,
    G_star: float,
    R_star: float,
    m_star: float,
    beta: float,
    mu_s: float,
):
    """Tangential force on the particle [N] and the updated displacement xi [m]."""
    # rotate the stored displacement into the current tangent plane, keep |xi|
    len_old = wp.length(xi_old)
    xi = xi_old - wp.dot(xi_old, n) * n
    len_new = wp.length(xi)
    if len_new > 0.0:
        xi = xi * (len_old / len_new)
    xi = xi + v_t * dt
    s_t = 8.0 * G_star * wp.sqrt(R_star * delta)
    f_spring = -s_t * xi
    f_t = f_spring + 2.0 * SQRT_5_6 * beta * wp.sqrt(s_t * m_star) * v_t
    f_cap = mu_s * f_n
    f_len = wp.length(f_t)
    if f_len > f_cap:
        # gross sliding: force at the Coulomb limit along the trial direction,
        # spring shortened so that it alone carries that force
        if f_len > 0.0:
            f_t = f_t * (f_cap / f_len)
        if s_t > 0.0:
            xi = -f_t / s_t
    return f_t, xi
