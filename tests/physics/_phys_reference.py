"""Independent reference implementations used by the physics tests (numpy/scipy).

Written from the model (eqs. 1-5 of the paper, docs/model.md), not from the code under
test: the plant right-hand side here uses numpy's sign and sqrt directly and has no
laminar region, so it is only used where |P_s - sgn(x_v)*P_L| stays far above the
laminar threshold (1e-4*P_s = 1 kPa) -- every test trajectory keeps |P_L| < 0.1*P_s.
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp

from ehss_fmi.physics.parameters import PlantParameters


def plant_rhs(p: PlantParameters, y, u: float, F_ext: float) -> np.ndarray:
    """dy/dt of eqs. 1-5 for y = (x, v, P_L, x_v)."""
    x, v, P_L, x_v = y
    x_v_eff = x_v if p.tau_v > 0.0 else p.K_v * u
    Q_L = p.Cd_w_sqrt_rho * x_v_eff * np.sqrt(p.P_s - np.sign(x_v_eff) * P_L)  # eq. 3
    dv = (p.Omega * P_L - p.b * v - p.k * x + F_ext) / p.m  # eq. 1
    dP = 4.0 * p.beta_e / p.V_t * (-p.Omega * v - p.C_tm * P_L + Q_L)  # eq. 2
    dx_v = (-x_v + p.K_v * u) / p.tau_v if p.tau_v > 0.0 else 0.0  # eq. 4
    return np.array([v, dv, dP, dx_v])


# Absolute tolerances per component (x, v, P_L, x_v): 1e-12 of the magnitudes the
# tests reach (mm, mm/s, 10 kPa, 1e-4 m), so that the reference is limited by rtol.
ATOL = np.array([1e-15, 1e-15, 1e-8, 1e-16])


def solve_held(p: PlantParameters, y0, u: float, F_ext: float, h: float,
               method: str = "DOP853") -> np.ndarray:
    """State after h seconds with u and F_ext held, by scipy at rtol 1e-12."""
    y0 = np.array(y0, dtype=float)
    if p.tau_v == 0.0:
        y0[3] = p.K_v * u
    sol = solve_ivp(lambda t, y: plant_rhs(p, y, u, F_ext), (0.0, h), y0, method=method,
                    rtol=1e-12, atol=ATOL)
    assert sol.success, sol.message
    return sol.y[:, -1]


def smooth_current(t: float) -> float:
    """A smooth (C-infinity) test current, A: a sum of sines of order 10 mA, with a
    component near the hydraulic resonance (about 80-250 Hz over 20-250 kg)."""
    return (6e-3 * np.sin(2 * np.pi * 3.0 * t + 0.3)
            + 3e-3 * np.sin(2 * np.pi * 17.0 * t + 1.1)
            + 1e-3 * np.sin(2 * np.pi * 110.0 * t + 2.0))
