"""Units of the FMUs' variables: name -> SI base-unit exponents.

Shared by the FMI 2.0 (PythonFMU) and FMI 3.0 (pythonfmu3) facades and bundled into
every FMU, so standard library only. ``None`` marks a unit whose exponents would be
fractional (FMI BaseUnit exponents are integers): it is declared without a BaseUnit.
"""

from __future__ import annotations

from typing import Dict, Optional

UNITS: Dict[str, Optional[Dict[str, int]]] = {
    "m": {"m": 1},
    "m/s": {"m": 1, "s": -1},
    "m/s2": {"m": 1, "s": -2},
    "m/s3": {"m": 1, "s": -3},
    "s": {"s": 1},
    "1/s": {"s": -1},
    "Hz": {"s": -1},
    "rad": {"rad": 1},
    "kg": {"kg": 1},
    "N": {"kg": 1, "m": 1, "s": -2},
    "Pa": {"kg": 1, "m": -1, "s": -2},
    "A": {"A": 1},
    "m2": {"m": 2},
    "m3": {"m": 3},
    "m3/s": {"m": 3, "s": -1},
    "N.s/m": {"kg": 1, "s": -1},
    "N/m": {"kg": 1, "s": -2},
    "m5/(N.s)": {"kg": -1, "m": 4, "s": 1},
    "m/A": {"m": 1, "A": -1},
    "s2/m": {"m": -1, "s": 2},
    "A/m": {"A": 1, "m": -1},
    "A/(m.s)": {"A": 1, "m": -1, "s": -1},
    "A.s/m": {"A": 1, "m": -1, "s": 1},
    "Pa/s": {"kg": 1, "m": -1, "s": -3},
    "A.sqrt(Pa)": None,  # A*kg^0.5*m^-0.5*s^-1
    "m2.sqrt(m/kg)": None,  # kg^-0.5*m^2.5
}
BASE_UNIT_ORDER = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")
