"""Input sequences and parameters that exercise each FMU (shared by several tests)."""

from __future__ import annotations

import math
from typing import Dict

from ehss_fmi.fmu.build import Model

H = 1e-4
"""Communication step, s."""

PARAMETERS: Dict[Model, Dict[str, float]] = {
    Model.PLANT: {"m": 75.0, "x0": 1e-4},
    Model.SMC: {"smoothing": 1, "u_max": 0.05},
    Model.PID: {"K_i": 5.0, "K_d": 0.2, "u_max": 0.05},
    Model.REFERENCE: {"profile": 2, "duration": 0.004, "step_time": 0.001},
}


def inputs(model: Model, n: int) -> Dict[str, float]:
    """Inputs for communication step n (held over the step)."""
    t = n * H
    if model == Model.PLANT:
        return {"u": 0.01 * math.sin(300.0 * t) + 0.004, "F_ext": 50.0 * math.cos(200.0 * t)}
    if model == Model.SMC:
        return {"x": 1e-4 + 1e-3 * t, "v": 1e-3 * math.cos(100 * t), "P_L": 2e4 * math.sin(50 * t),
                "x_ref": 1e-3, "v_ref": 0.0, "a_ref": 0.0, "j_ref": 0.0}
    if model == Model.PID:
        return {"x": 2e-4 + 5e-3 * t, "x_ref": 1e-3, "v": 5e-3, "v_ref": 0.0}
    return {}
