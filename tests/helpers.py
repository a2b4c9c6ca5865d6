"""Small scenes shared by the tests."""
import numpy as np

import dem_warp as dw
from dem_warp import geometry

RIGID_G = 1e25  # shear modulus [Pa] of a nearly rigid material (E -> inf), to check Material.rigid against


def builder(materials, interactions, gravity=(0.0, 0.0, 0.0), normal_force="edem"):
    """materials: dict name -> (density, G, nu[, rigid]); interactions: dict (a, b) -> (e, mu_s, mu_r)."""
    b = dw.ModelBuilder(gravity=gravity, normal_force=normal_force)
    for name, m in materials.items():
        b.add_material(dw.Material(name, *m))
    for (a, c), (e, mus, mur) in interactions.items():
        b.set_interaction(a, c, dw.Interaction(e, mus, mur))
    return b


def floor(b, material, size=1.0, z=0.0, motion=None, name="floor"):
    v, t = geometry.plate([0.0, 0.0, z], [size, 0.0, 0.0], [0.0, size, 0.0])
    return b.add_wall(dw.Wall(name, v, t, material, motion=motion or dw.Motion()))


def run(solver, state, contacts, steps, bonds=None, every=1, record=None):
    """Step ``steps`` times; call record(k) every ``every`` steps; returns list of records."""
    out = []
    for k in range(steps):
        solver.step(state, contacts, bonds)
        if record is not None and (k + 1) % every == 0:
            out.append(record(k + 1))
    return out
