"""Each column's unit, read from its name (``theta_link_0_rad`` is in rad), for Parquet's
field metadata and MCAP's signal schema.
"""

from __future__ import annotations

import numpy as np

__all__: list[str] = []


def _units(table: dict[str, np.ndarray]) -> dict[str, str]:
    """Each column's unit as text ("" for the diagnostics, whose unit is the controller's)."""
    spelled = {"rad": "rad", "rad_s": "rad/s", "rad_s2": "rad/s^2", "Nm": "N*m", "N": "N",
               "m": "m", "m_s": "m/s", "m_s2": "m/s^2", "s": "s"}
    units: dict[str, str] = {}
    for name in table:
        if name.startswith("diag_"):
            units[name] = ""
            continue
        for suffix in sorted(spelled, key=len, reverse=True):
            if name.endswith("_" + suffix):
                units[name] = spelled[suffix]
                break
        else:
            units[name] = ""
    return units
