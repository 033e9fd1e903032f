"""Response metrics of one closed-loop run, computed from recorded signals.

These are the quantities of ``summary.json``: reaching time of s, settling time,
overshoot, steady-state error, peak current, load pressure and force, and a chattering
measure of the current. Every function takes plain numpy arrays on one time grid;
:func:`role_metrics` takes a run's :class:`~ehss_fmi.roles.RoleSignals` and computes each
metric whose roles the scenario maps, naming the missing roles of the others.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np

from .roles import Role, RoleSignals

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
    return float(np.sum(np.abs(np.diff(u / peak)))) / 2.0  # scaled first: no overflow near 1e308


def sign_changes_of_slope(u: np.ndarray, relative_threshold: float = 1e-6) -> int:
    """How often du changes sign, ignoring changes smaller than threshold*max|u|."""
    du = np.diff(u)
    threshold = relative_threshold * float(np.max(np.abs(u)) or 1.0)
    significant = du[np.abs(du) > threshold]
    return int(np.count_nonzero(np.diff(np.sign(significant)) != 0))


def tracking_metrics(time: np.ndarray, x: np.ndarray, x_ref: np.ndarray) -> dict[str, float]:
    """Settling time (s), overshoot (%) and steady-state error (m) of x following x_ref."""
    t_change, size, final = last_change(time, x_ref)
    after = time >= t_change
    if size != 0.0:
        inside = np.abs(x - final) <= SETTLING_BAND * abs(size)
        settle = time_inside_for_good(time[after], inside[after]) - t_change
        excursion = (x[after] - final) * math.copysign(1.0, size)
        overshoot = max(0.0, float(np.max(excursion))) / abs(size) * 100.0
    else:
        settle, overshoot = math.nan, math.nan
    return {"settling_time": settle, "overshoot_percent": overshoot,
            "steady_state_error": float(abs(x[-1] - x_ref[-1]))}


def current_metrics(u: np.ndarray) -> dict[str, float | int]:
    """Peak |u| (A), chattering index and slope sign changes of the control current."""
    return {"max_abs_u": float(np.max(np.abs(u))), "chattering_index": chattering_index(u),
            "u_sign_changes": sign_changes_of_slope(u)}


def response_metrics(time: np.ndarray, x: np.ndarray, x_ref: np.ndarray, u: np.ndarray,
                     P_L: np.ndarray, F_L: np.ndarray, s: np.ndarray | None = None) -> ResponseMetrics:
    """Metrics of a run; ``s`` (the SMC's switching function) may be absent (PID)."""
    return ResponseMetrics(
        reaching_time=reaching_time(time, s) if s is not None else math.nan,
        **tracking_metrics(time, x, x_ref),
        max_abs_P_L=float(np.max(np.abs(P_L))),
        max_abs_F_L=float(np.max(np.abs(F_L))),
        **current_metrics(u),
    )


METRIC_ROLES: dict[str, tuple[Role, ...]] = {
    "reaching_time": (Role.SWITCHING_FUNCTION,),
    "settling_time": (Role.POSITION, Role.REFERENCE),
    "overshoot_percent": (Role.POSITION, Role.REFERENCE),
    "steady_state_error": (Role.POSITION, Role.REFERENCE),
    "max_abs_u": (Role.CURRENT,),
    "max_abs_P_L": (Role.LOAD_PRESSURE,),
    "max_abs_F_L": (Role.LOAD_FORCE,),
    "chattering_index": (Role.CURRENT,),
    "u_sign_changes": (Role.CURRENT,),
}
"""The roles each metric needs (the fields of :class:`ResponseMetrics`, in order)."""

METRIC_UNITS: dict[str, str] = {
    "reaching_time": "s", "settling_time": "s", "overshoot_percent": "%",
    "steady_state_error": "m", "max_abs_u": "A", "max_abs_P_L": "Pa", "max_abs_F_L": "N",
    "chattering_index": "", "u_sign_changes": "",
}
"""The SI unit of each metric ("" for dimensionless numbers and counts)."""


@dataclass(frozen=True)
class RoleMetrics:
    """The metrics of one run computed from its roles.

    ``values``: every metric name -> value (None when undefined or not computable);
    ``missing``: metric name -> the roles it needs that the scenario does not map;
    ``invalid``: metric name -> why it is None although its roles are mapped (a signal
    that is not finite, nan or +-inf, from some time on; a result that overflowed).
    """

    values: dict[str, float | int | None]
    missing: dict[str, tuple[Role, ...]]
    invalid: dict[str, str] = field(default_factory=dict)

    def to_dict(self) -> dict:
        """The metric values for JSON (nan becomes None), in :data:`METRIC_ROLES` order."""
        return {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in self.values.items()}

    def missing_roles(self) -> dict[str, list[str]]:
        """For JSON: metric name -> the keys of its missing roles."""
        return {k: [r.key for r in roles] for k, roles in self.missing.items()}


def _not_finite(signals: RoleSignals, role: Role) -> str | None:
    """Why a role's signal cannot feed a metric (its first non-finite sample), or None."""
    values = signals[role]
    bad = ~np.isfinite(values)
    if not bad.any():
        return None
    first = int(np.argmax(bad))
    kinds = sorted({"nan" if math.isnan(v) else ("+inf" if v > 0 else "-inf") for v in values[bad][:1000]})
    return (f"{signals.bindings[role].variable} ({role.key}) is not finite ({', '.join(kinds)}) "
            f"from t = {float(signals.time[first]):.6g} s")


def role_metrics(signals: RoleSignals) -> RoleMetrics:
    """Every metric whose roles ``signals`` has; the others are None and listed as missing.

    The numbers are those of :func:`response_metrics` on the same arrays. A metric whose
    signals are not all finite (an FMU sent nan or inf), or whose value overflows, is
    None with the reason in :attr:`RoleMetrics.invalid`; numpy's warnings about it are
    silenced (the reason says it).
    """
    computed: dict[str, float | int] = {}
    invalid: dict[str, str] = {}
    t = signals.time

    def usable(*roles: Role) -> str | None:
        for role in roles:
            why = _not_finite(signals, role)
            if why is not None:
                return why
        return None

    groups = ((("reaching_time",), (Role.SWITCHING_FUNCTION,),
               lambda: {"reaching_time": reaching_time(t, signals[Role.SWITCHING_FUNCTION])}),
              (("settling_time", "overshoot_percent", "steady_state_error"), (Role.POSITION, Role.REFERENCE),
               lambda: tracking_metrics(t, signals[Role.POSITION], signals[Role.REFERENCE])),
              (("max_abs_P_L",), (Role.LOAD_PRESSURE,),
               lambda: {"max_abs_P_L": float(np.max(np.abs(signals[Role.LOAD_PRESSURE])))}),
              (("max_abs_F_L",), (Role.LOAD_FORCE,),
               lambda: {"max_abs_F_L": float(np.max(np.abs(signals[Role.LOAD_FORCE])))}),
              (("max_abs_u", "chattering_index", "u_sign_changes"), (Role.CURRENT,),
               lambda: current_metrics(signals[Role.CURRENT])))
    with np.errstate(all="ignore"):
        for names, roles, compute in groups:
            if signals.missing(*roles):
                continue
            why = usable(*roles) if len(t) else None
            if why is None and len(t) and not np.all(np.isfinite(t)):
                why = f"the time column is not finite from row {int(np.argmax(~np.isfinite(t)))}"
            if why is not None:
                invalid.update({name: why for name in names})
                continue
            for name, value in compute().items():
                if isinstance(value, float) and math.isinf(value):
                    invalid[name] = f"overflowed ({value}) for the recorded values"
                else:
                    computed[name] = value
    values = {name: computed.get(name) for name in METRIC_ROLES}
    missing = {name: tuple(signals.missing(*roles)) for name, roles in METRIC_ROLES.items()
               if name not in computed and name not in invalid}
    return RoleMetrics(values, missing, {k: invalid[k] for k in METRIC_ROLES if k in invalid})


_PREFIXES = ((1e6, "M"), (1e3, "k"), (1.0, ""), (1e-3, "m"), (1e-6, "u"), (1e-9, "n"))
_PREFIXED_UNITS = {"m", "A", "Pa", "N"}


def format_metric(name: str, value: float | int | None, digits: int = 4) -> str:
    """``value`` of metric ``name`` for reading: ``digits`` significant digits and its unit,
    with an SI prefix for lengths, currents, pressures and forces (``13.46 mA``,
    ``35.5 kPa``); counts as integers; ``undefined`` for None or nan."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "undefined"
    if isinstance(value, int) and not isinstance(value, bool):
        return str(value)
    unit = METRIC_UNITS.get(name, "")
    if unit in _PREFIXED_UNITS and value != 0.0 and math.isfinite(value):
        magnitude = abs(value)
        for scale, prefix in _PREFIXES:
            if magnitude >= scale * 0.9995:  # 999.96 um reads as 1 mm, not 1000 um
                return f"{value / scale:.{digits}g} {prefix}{unit}"
        return f"{value:.{digits - 1}e} {unit}"
    text = f"{value:.{digits}g}"
    return f"{text} {unit}" if unit else text


# --------------------------------------------------------------------------- disturbances


def disturbance_response(time: np.ndarray, x: np.ndarray, x_ref: np.ndarray, since: float,
                         band: float) -> tuple[float, float]:
    """(peak deviation, recovery time) after a disturbance that starts at ``since`` (s).

    The peak deviation is the largest |x - x_ref| from ``since`` on (m); the recovery
    time is the time (s, counted from ``since``) after which |x - x_ref| stays within
    ``band`` (m) to the end of the run: nan when it does not within the run.
    """
    after = time >= since
    error = np.abs(x[after] - x_ref[after])
    if error.size == 0:
        return math.nan, math.nan
    back = time_inside_for_good(time[after], error <= band)
    return float(np.max(error)), back - since if math.isfinite(back) else math.nan


def rms(values: np.ndarray) -> float:
    """Root mean square of ``values`` (nan when empty)."""
    return float(np.sqrt(np.mean(np.square(values)))) if values.size else math.nan
