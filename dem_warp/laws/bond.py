"""Parallel bond (Potyondy & Cundall 2004) in EDEM's incremental form.

Per step, with relative velocities of particle i with respect to its
partner j at the bond (v_n: separation speed along n, v_t tangential,
w_n twist rate, w_t bending rate):

    dF_n = -v_n S_n A dt          (F_n > 0: compression)
    dF_t = -v_t S_t A dt          (on particle i)
    dM_n = -w_n S_t J dt
    dM_t = -w_t S_n (J/2) dt
    A = pi R_B^2,  J = pi R_B^4 / 2

Breakage (never healed):
    sigma = -F_n/A + 2 |M_t| R_B / J  >  sigma_c      (tension + bending)
    tau   =  |F_t|/A +   |M_n| R_B / J  >  tau_c      (shear + twist)

Pure compression (F_n > 0, no bending) lowers sigma and cannot break a
bond: compression is carried by the Hertz contact of the overlapping
particles, and EDEM's criterion is the tensile one written above.
"""
import math

import warp as wp

wp.set_module_options({"enable_backward": False})  # no adjoints: the cold compile is ~5x faster


@wp.struct
class BondParams:
    """Parallel-bond constants."""

    normal_stiffness: float
    """S_n, normal stiffness per unit area [N/m^3]."""
    shear_stiffness: float
    """S_t, tangential stiffness per unit area [N/m^3]."""
    critical_normal_stress: float
    """sigma_c [Pa]."""
    critical_shear_stress: float
    """tau_c [Pa]."""
    radius: float
    """R_B, bonded disk radius [m]."""
    area: float
    """A = pi R_B^2 [m^2]."""
    polar_moment: float
    """J = pi R_B^4 / 2 [m^4]."""


def make_bond_params(normal_stiffness, shear_stiffness, critical_normal_stress, critical_shear_stress, radius):
    """BondParams of the parallel bond: stiffnesses k_n, k_t [N/m^3], critical stresses [Pa] and radius [m];
    its area pi R^2 [m^2] and polar moment pi R^4 / 2 [m^4] from the radius."""
    p = BondParams()
    p.normal_stiffness = float(normal_stiffness)
    p.shear_stiffness = float(shear_stiffness)
    p.critical_normal_stress = float(critical_normal_stress)
    p.critical_shear_stress = float(critical_shear_stress)
    p.radius = float(radius)
    p.area = math.pi * radius**2
    p.polar_moment = 0.5 * math.pi * radius**4
    return p


@wp.func
def bond_increment(
    fn: float,
    ft: wp.vec3,
    mn: float,
    mt: wp.vec3,
    n: wp.vec3,
    v_rel: wp.vec3,
    w_rel: wp.vec3,
    dt: float,
    p: BondParams,
):
    """One incremental update of the bond state.

    n: unit vector from i to j; v_rel = v_i - v_j at the bond point [m/s];
    w_rel = omega_i - omega_j [rad/s].  Returns (F_n [N], F_t [N] vec3,
    M_n [N m], M_t [N m] vec3), all as acting on particle i (F_n scalar,
    compression positive; the normal force on i is -F_n n).
    """
    # keep the stored shear force and bending moment in the current tangent plane
    ft0 = wp.length(ft)
    ft = ft - wp.dot(ft, n) * n
    l1 = wp.length(ft)
    if l1 > 0.0:
        ft = ft * (ft0 / l1)
    mt0 = wp.length(mt)
    mt = mt - wp.dot(mt, n) * n
    l2 = wp.length(mt)
    if l2 > 0.0:
        mt = mt * (mt0 / l2)
    v_sep = -wp.dot(v_rel, n)  # separation speed of the pair
    v_t = v_rel - wp.dot(v_rel, n) * n
    w_n = wp.dot(w_rel, n)
    w_t = w_rel - w_n * n
    fn = fn - v_sep * p.normal_stiffness * p.area * dt
    ft = ft - v_t * p.shear_stiffness * p.area * dt
    mn = mn - w_n * p.shear_stiffness * p.polar_moment * dt
    mt = mt - w_t * p.normal_stiffness * 0.5 * p.polar_moment * dt
    return fn, ft, mn, mt


@wp.func
def bond_broken(fn: float, ft: wp.vec3, mn: float, mt: wp.vec3, p: BondParams):
    """True when the tensile or the shear stress exceeds its critical value."""
    sigma = -fn / p.area + 2.0 * wp.length(mt) * p.radius / p.polar_moment
    tau = wp.length(ft) / p.area + wp.abs(mn) * p.radius / p.polar_moment
    return sigma > p.critical_normal_stress or tau > p.critical_shear_stress
