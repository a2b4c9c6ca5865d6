"""Quantities in scene files: plain numbers are SI; strings carry a unit ("4 mm")."""
from __future__ import annotations

import re

from .errors import ConfigError

# unit -> (factor to SI, SI unit)
UNITS = {
    "m": (1.0, "m"), "cm": (1e-2, "m"), "mm": (1e-3, "m"), "um": (1e-6, "m"),
    "s": (1.0, "s"), "ms": (1e-3, "s"), "us": (1e-6, "s"),
    "Hz": (1.0, "Hz"), "kHz": (1e3, "Hz"),
    "Pa": (1.0, "Pa"), "kPa": (1e3, "Pa"), "MPa": (1e6, "Pa"), "GPa": (1e9, "Pa"),
    "N/m3": (1.0, "N/m3"), "N/m^3": (1.0, "N/m3"), "N/mm3": (1e9, "N/m3"),
    "kg/m3": (1.0, "kg/m3"), "kg/m^3": (1.0, "kg/m3"), "g/cm3": (1e3, "kg/m3"),
    "N": (1.0, "N"), "kN": (1e3, "N"),
    "J": (1.0, "J"), "mJ": (1e-3, "J"), "uJ": (1e-6, "J"),
    "m/s": (1.0, "m/s"), "mm/s": (1e-3, "m/s"),
    "deg": (3.141592653589793 / 180.0, "rad"), "rad": (1.0, "rad"),
    "": (1.0, ""), "1": (1.0, ""),
}
_RE = re.compile(r"^\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*([A-Za-z/^0-9]*)\s*$")


def parse(value, unit: str, key: str) -> float:
    """Value in SI.  ``unit`` is the SI unit the key expects ("m", "Hz", ...)."""
    if isinstance(value, bool):
        raise ConfigError(key, value, f"a quantity in {unit or 'no unit'}")
    if isinstance(value, (int, float)):
        return float(value)
    if isinstance(value, str):
        m = _RE.match(value)
        if m:
            num, u = m.groups()
            if u in UNITS and UNITS[u][1] == unit:
                return float(num) * UNITS[u][0]
            if u == "" and unit == "":
                return float(num)
        allowed = sorted(k for k, (_, si) in UNITS.items() if si == unit and k)
        raise ConfigError(key, value, f"a number in {unit or 'no unit'} or a string with one of the units {allowed}")
    raise ConfigError(key, value, f"a quantity in {unit or 'no unit'}")
