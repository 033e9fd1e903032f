"""Response metrics of one closed-loop run, computed from recorded signals.

These are the quantities of ``summary.json``: reaching time of s, settling time,
overshoot, steady-state error, peak current, load pressure and force, and a chattering
measure of the current. Every function takes plain numpy arrays on one time grid.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

SETTLING_BAND = 0.01
"""Settling and reaching are judged against 1 % bands (of the step, and of |s(0)|)."""


def time_inside_for_good(time: np.ndarray, inside: np.ndarray) -> float:
    """The earliest t such that ``inside`` holds at every sample from t on; nan if never."""
    if inside.size == 0 or not inside[-1]:
        return math.nan
    outside = np.flatnonzero(~inside)
    if outside.size == 0:
        return float(time[0])
    return float(time[outside[-1] + 1])


def reaching_time(time: np.ndarray, s: np.ndarray, band: float = SETTLING_BAND) -> float:
    """First time after which |s| stays below band*max|s| over the first sample, s.

    The reference magnitude is |s| at the first sample (the paper's s(0)); when that is
    zero (no initial error) the largest |s| of the run is used instead.
    """
    scale = abs(float(s[0])) or float(np.max(np.abs(s)))
    if scale == 0.0:
        return float(time[0])
    return time_inside_for_good(time, np.abs(s) <= band * scale)


def last_change(time: np.ndarray, x_ref: np.ndarray) -> tuple[float, float, float]:
    """(time, size, final value) of the reference's last change; size is signed, m.

    The size is measured from the reference's value just before its last change (or
    from the initial position 0 when the reference is constant from the first sample,
    as for the paper's step at t = 0).
    """
    final = float(x_ref[-1])
    changed = np.flatnonzero(x_ref != final)
    if changed.size == 0:
        return float(time[0]), final - 0.0, final
    i = changed[-1]
    return float(time[i + 1]), final - float(x_ref[i]), final


@dataclass(frozen=True)
class ResponseMetrics:
    """Metrics of one run (SI units; times in s, lengths in m, percent where named)."""

    reaching_time: float
    settling_time: float
    overshoot_percent: float
    steady_state_error: float
    max_abs_u: float
    max_abs_P_L: float
    max_abs_F_L: float
    chattering_index: float
    u_sign_changes: int

    def to_dict(self) -> dict:
        """Plain values for JSON (nan becomes None)."""
        return {k: (None if isinstance(v, float) and math.isnan(v) else v)
                for k, v in asdict(self).items()}


def chattering_index(u: np.ndarray) -> float:
    """Total variation of u over twice its peak magnitude (dimensionless).

    A current that rises to one peak and returns to rest has an index of about 1; each
    extra oscillation of full amplitude adds about 1, so chattering shows as >> 1.
    """
    peak = float(np.max(np.abs(u)))
    if peak == 0.0:
        return 0.0
    return float(np.sum(np.abs(np.diff(u)))) / (2.0 * peak)


def sign_changes_of_slope(u: np.ndarray, relative_threshold: float = 1e-6) -> int:
    """How often du changes sign, ignoring changes smaller than threshold*max|u|."""
    du = np.diff(u)
    threshold = relative_threshold * float(np.max(np.abs(u)) or 1.0)
    significant = du[np.abs(du) > threshold]
    return int(np.count_nonzero(np.diff(np.sign(significant)) != 0))


def response_metrics(time: np.ndarray, x: np.ndarray, x_ref: np.ndarray, u: np.ndarray,
                     P_L: np.ndarray, F_L: np.ndarray, s: np.ndarray | None = None) -> ResponseMetrics:
    """Metrics of a run; ``s`` (the SMC's switching function) may be absent (PID)."""
    t_change, size, final = last_change(time, x_ref)
    after = time >= t_change
    if size != 0.0:
        inside = np.abs(x - final) <= SETTLING_BAND * abs(size)
        settle = time_inside_for_good(time[after], inside[after]) - t_change
        excursion = (x[after] - final) * math.copysign(1.0, size)
        overshoot = max(0.0, float(np.max(excursion))) / abs(size) * 100.0
    else:
        settle, overshoot = math.nan, math.nan
    return ResponseMetrics(
        reaching_time=reaching_time(time, s) if s is not None else math.nan,
        settling_time=settle,
        overshoot_percent=overshoot,
        steady_state_error=float(abs(x[-1] - x_ref[-1])),
        max_abs_u=float(np.max(np.abs(u))),
        max_abs_P_L=float(np.max(np.abs(P_L))),
        max_abs_F_L=float(np.max(np.abs(F_L))),
        chattering_index=chattering_index(u),
        u_sign_changes=sign_changes_of_slope(u),
    )
