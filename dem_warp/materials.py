"""Materials, pair interactions and the mixing rules (written once, here).

Per-material values (density, shear modulus G, Poisson ratio nu) live in one
table; per-pair values (restitution e, static friction mu_s, rolling friction
mu_r) in another, as DEM-Engine's ``SetMaterialPropertyPair`` and LAMMPS's
``mix_coeffs`` do.  Particles and walls index the same material table.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .errors import ConfigError, check_range
from .laws.normal import damping_beta


@dataclass(frozen=True)
class Material:
    """A particle or wall material: density, shear modulus and Poisson ratio (SI)."""
    name: str
    density: float
    """Density rho [kg/m^3]."""
    shear_modulus: float
    """Shear modulus G [Pa]."""
    poisson_ratio: float
    """Poisson ratio nu [-], in (-1, 0.5)."""
    rigid: bool = False
    """A rigid wall material: its compliance drops out of the contact (E* and G* are the particle's own,
    1/E* = (1 - nu_p^2)/E_p); walls only, a particle of a rigid material is refused.  Its G and nu still
    define the material (and its Rayleigh step is not used)."""

    def __post_init__(self):
        check_range(f"materials.{self.name}.density", self.density, 0.0, lo_open=True)
        check_range(f"materials.{self.name}.shear_modulus", self.shear_modulus, 0.0, lo_open=True)
        check_range(f"materials.{self.name}.poisson_ratio", self.poisson_ratio, -1.0, 0.5, lo_open=True, hi_open=True)

    @property
    def youngs_modulus(self) -> float:
        """E = 2 G (1 + nu) [Pa]."""
        return 2.0 * self.shear_modulus * (1.0 + self.poisson_ratio)


@dataclass(frozen=True)
class Interaction:
    """The contact coefficients of a pair of materials: restitution, static and rolling friction."""
    restitution: float
    """Coefficient of restitution e [-], in (0, 1]."""
    static_friction: float
    """mu_s [-], >= 0."""
    rolling_friction: float
    """mu_r [-], >= 0."""

    def validate(self, key: str):
        """Raise ConfigError naming ``key`` when a coefficient lies outside its range."""
        check_range(f"{key}.restitution", self.restitution, 0.0, 1.0, lo_open=True)
        check_range(f"{key}.static_friction", self.static_friction, 0.0)
        check_range(f"{key}.rolling_friction", self.rolling_friction, 0.0)


def effective_youngs(a: Material, b: Material | None) -> float:
    """1/E* = (1-nu_a^2)/E_a + (1-nu_b^2)/E_b; b = None or a rigid material is a rigid partner."""
    s = (1.0 - a.poisson_ratio**2) / a.youngs_modulus
    if b is not None and not b.rigid:
        s += (1.0 - b.poisson_ratio**2) / b.youngs_modulus
    return 1.0 / s


def effective_shear(a: Material, b: Material | None) -> float:
    """1/G* = 2(2-nu_a)(1+nu_a)/E_a + 2(2-nu_b)(1+nu_b)/E_b (EDEM's form); b = None or rigid: a rigid partner."""
    s = 2.0 * (2.0 - a.poisson_ratio) * (1.0 + a.poisson_ratio) / a.youngs_modulus
    if b is not None and not b.rigid:
        s += 2.0 * (2.0 - b.poisson_ratio) * (1.0 + b.poisson_ratio) / b.youngs_modulus
    return 1.0 / s


def effective_radius(r1: float, r2: float | None) -> float:
    """R* = R1 R2 / (R1 + R2); a wall (None) gives R1."""
    return r1 if r2 is None else r1 * r2 / (r1 + r2)


def effective_mass(m1: float, m2: float | None) -> float:
    """m* = m1 m2 / (m1 + m2); a wall (None) gives m1."""
    return m1 if m2 is None else m1 * m2 / (m1 + m2)


def rayleigh_time_step(radius: float, density: float, shear_modulus: float, poisson_ratio: float) -> float:
    """Rayleigh critical time step [s] of a sphere (EDEM's definition).

        dt_R = pi R sqrt(rho / G) / (0.1631 nu + 0.8766)
    """
    return math.pi * radius * math.sqrt(density / shear_modulus) / (0.1631 * poisson_ratio + 0.8766)


@dataclass
class MaterialTable:
    """All materials and their pair interactions.

    ``add_material`` returns the material id; ``set_interaction`` fills the
    symmetric pair table.  Every pair that can touch must have an interaction
    (checked when the model is finalized).
    """

    materials: list = field(default_factory=list)
    interactions: dict = field(default_factory=dict)

    def add_material(self, material: Material) -> int:
        """Add ``material``; returns its id.  A name already used is refused (ConfigError)."""
        if any(m.name == material.name for m in self.materials):
            raise ConfigError("materials", material.name, "material names must be unique")
        self.materials.append(material)
        return len(self.materials) - 1

    def id(self, name: str) -> int:
        """The id of the material called ``name`` (ConfigError listing the known names if none)."""
        for i, m in enumerate(self.materials):
            if m.name == name:
                return i
        raise ConfigError("material", name, f"unknown material; known: {[m.name for m in self.materials]}")

    def set_interaction(self, a, b, interaction: Interaction):
        """Set the Interaction of materials ``a`` and ``b`` (names or ids; the pair is unordered), validated."""
        ia = self.id(a) if isinstance(a, str) else int(a)
        ib = self.id(b) if isinstance(b, str) else int(b)
        interaction.validate(f"interactions.{self.materials[ia].name}-{self.materials[ib].name}")
        self.interactions[(min(ia, ib), max(ia, ib))] = interaction

    def interaction(self, a: int, b: int) -> Interaction | None:
        """The Interaction of material ids ``a`` and ``b`` (unordered), or None when none was set."""
        return self.interactions.get((min(a, b), max(a, b)))

    def pair_arrays(self, rigid: np.ndarray | None = None, normal_force: str = "edem"):
        """Pair constants as numpy arrays of shape [M, M] (M materials).

        Returns dict with E_star, G_star, beta, mu_s, mu_r and a boolean
        ``defined``.  ``rigid[m]`` marks wall materials treated as rigid
        partners (their own elasticity ignored); by default each material's
        ``rigid`` flag (False unless set: walls use their material's E and nu
        in the mixing, as EDEM does).  ``normal_force``: "edem" (beta of
        damping_beta, the force may pull) or "clipped" (beta of clipped_beta,
        the force never pulls; laws/normal.py).
        """
        from .laws.normal import clipped_beta
        if normal_force not in ("edem", "clipped"):
            raise ConfigError("contact.normal_force", normal_force, '"edem" or "clipped"')
        m = len(self.materials)
        out = {k: np.zeros((m, m)) for k in ("E_star", "G_star", "beta", "mu_s", "mu_r")}
        out["defined"] = np.zeros((m, m), dtype=bool)
        rigid = np.array([mt.rigid for mt in self.materials], dtype=bool) if rigid is None else rigid
        for a in range(m):
            for b in range(m):
                it = self.interaction(a, b)
                if it is None:
                    continue
                ma = self.materials[a]
                mb = None if rigid[b] else self.materials[b]
                if rigid[a]:
                    ma, mb = self.materials[b], None
                out["E_star"][a, b] = effective_youngs(ma, mb)
                out["G_star"][a, b] = effective_shear(ma, mb)
                out["beta"][a, b] = (clipped_beta(it.restitution) if normal_force == "clipped"
                                     else damping_beta(it.restitution))
                out["mu_s"][a, b] = it.static_friction
                out["mu_r"][a, b] = it.rolling_friction
                out["defined"][a, b] = True
        return out
