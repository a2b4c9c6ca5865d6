"""Pure contact-law functions (``@wp.func``): one pair in, force and torque out.

One file per concern, as in LAMMPS's granular sub-models:

* :mod:`.normal`     -- Hertz normal force with restitution damping (EDEM form)
* :mod:`.tangential` -- Mindlin no-slip tangential spring, damping, Coulomb cap
* :mod:`.rolling`    -- constant directional torque rolling friction (EDEM type C)
* :mod:`.bond`       -- Potyondy-Cundall parallel bond, incremental (EDEM form)
* :mod:`.contact`    -- normal + tangential of one pair, shared by particle and wall contacts

All quantities are SI.  The kernels in :mod:`dem_warp.kernels` run the
neighbour loops and call these functions.
"""
from .normal import PairParams, hertz_normal, damping_beta  # noqa: F401
from .tangential import mindlin_tangential  # noqa: F401
from .rolling import rolling_torque_magnitude  # noqa: F401
from .bond import BondParams, bond_increment, bond_broken  # noqa: F401
from .contact import hertz_mindlin  # noqa: F401
