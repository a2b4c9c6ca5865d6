"""Virtual probes: their device data and which particle lies in which probe (rebuilt with the list)."""
import warp as wp

from .common import Probes, launch

wp.set_module_options({"enable_backward": False})  # no adjoints: the cold compile is ~5x faster


def make_probes(centers, radius: float, particle_count: int, device) -> Probes:
    """A probe set: ``centers`` [m] (P, 3) (P = 0: none; arrays of one entry keep the kernels' inputs valid),
    ``radius`` [m]."""
    import numpy as np
    pr = Probes()
    pr.count = len(centers)
    pr.center = wp.array(np.asarray(centers, np.float32).reshape(-1, 3) if len(centers) else np.zeros((1, 3), np.float32),
                         dtype=wp.vec3, device=device)
    pr.radius = float(radius)
    pr.particle_probe = wp.full(max(particle_count, 1) if len(centers) else 1, -1, dtype=int, device=device)
    pr.moment_impulse = wp.zeros(max(pr.count, 1), dtype=wp.mat33, device=device)
    return pr


# --------------------------------------------------------------------------- walls


@wp.kernel
def probe_membership_kernel(x: wp.array(dtype=wp.vec3), probes: Probes):
    """The probe whose sphere holds each particle's centre (-1: none; the last if several) into
    probes.particle_probe."""
    i = wp.tid()
    found = int(-1)
    r2 = probes.radius * probes.radius
    for p in range(probes.count):
        if wp.length_sq(x[i] - probes.center[p]) < r2:
            found = p
    probes.particle_probe[i] = found


def launch_probe_membership(x, probes, device):
    """probe_membership_kernel: which probe (or -1) holds each particle at positions x [m]."""
    launch(probe_membership_kernel, x.shape[0], device, x=x, probes=probes)
