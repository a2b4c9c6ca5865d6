"""Constant directional torque rolling friction (EDEM's default, "type C").

    tau_r = -mu_r F_n R_i omega_hat_i

``R_i`` is the distance from the particle centre to the contact point and
``omega_hat_i`` the unit angular velocity of the particle itself.  The
kernels sum the magnitudes ``mu_r F_n R_i`` over a particle's contacts; the
integrator applies the total against ``omega_hat`` and never lets it reverse
the spin within one step (a constant torque would otherwise chatter about
omega = 0).
"""
import warp as wp

wp.set_module_options({"enable_backward": False})  # no adjoints: the cold compile is ~5x faster


@wp.func
def rolling_torque_magnitude(mu_r: float, f_n: float, lever: float):
    """|tau_r| = mu_r F_n R_i [N m]."""
    return mu_r * f_n * lever
