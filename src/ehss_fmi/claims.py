"""The paper's claims as checks on recorded co-simulation results.

Each claim of the seed paper (docs/model.md, "What the paper claims") becomes a
:class:`Claim` with the figure it refers to, a stated criterion, the value measured on
our results and a verdict. Each check reads a run's role signals
(:class:`~ehss_fmi.roles.RoleSignals`: the scenario's ``[roles]``, in SI units), so the
claims hold for any component names and any units the FMUs use.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import numpy as np

from .metrics import SETTLING_BAND, chattering_index, reaching_time, sign_changes_of_slope, time_inside_for_good
from .roles import Role, RoleSignals

STEP = 1e-3
"""The paper's desired position for the step scenarios, m."""

REACHING_LIMIT = 0.1
"""Fig. 2: s reaches zero within 0.1 s."""

ERROR_LIMIT_TIME = 1.5
"""Fig. 3: x1 reaches zero within 1.5 s."""

PRESSURE_LIMIT_FRACTION = 2.0 / 3.0
"""Figs. 6, 7, 13: |P_L| stays below 2/3 of P_s, the valve's maximum-power load pressure."""

CHATTERING_LIMIT = 1.5
"""Fig. 8: a current that rises to one peak and decays has a chattering index near 1."""

SAME_RESPONSE_FRACTION = 0.05
"""Figs. 9-10: 'nearly equal' responses differ by at most 5 % of the step."""

SUPPLY_PRESSURE = 10e6
"""P_s of Table 1, Pa (the limit of Figs. 6, 7 and 13 is relative to it)."""

OMEGA = 5.55e-3
"""Ram area of Table 1, m^2 (F_L = P_L*Omega, Fig. 7)."""


@dataclass(frozen=True)
class Claim:
    """One checked claim: what the paper says, how we judge it, what we measured."""

    key: str
    figure: str
    statement: str
    criterion: str
    measured: str
    passed: bool


class MissingRoleError(KeyError):
    """A claim needs a role the run's scenario does not map."""


def _signals(signals: RoleSignals, what: str, *roles: Role) -> list[np.ndarray]:
    missing = signals.missing(*roles)
    if missing:
        raise MissingRoleError(f"{what} needs the role(s) {', '.join(r.key for r in missing)}; the "
                               f"scenario maps {', '.join(r.key for r in signals.bindings) or 'none'}")
    return [signals.time] + [signals[r] for r in roles]


def step_claims(label: str, signals: RoleSignals, figures: Mapping[str, str]) -> list[Claim]:
    """Claims of Figs. 2-8 (200 kg) or 9-10 (75 kg) on one step run's signals.

    Needs the roles position and switching_function, and error, load_pressure with
    load_force, and current for the figures ``e``, ``P_L`` and ``u``.
    """
    t, x, s = _signals(signals, f"{label} claims", Role.POSITION, Role.SWITCHING_FUNCTION)
    claims = []
    t_reach = reaching_time(t, s)
    claims.append(Claim(
        f"{label}.reaching", figures["s"],
        f"{label}: the switching function s reaches zero in at most {REACHING_LIMIT:g} s",
        f"|s| < {SETTLING_BAND:.0%} of |s(0)| from t_reach on, t_reach <= {REACHING_LIMIT:g} s",
        f"t_reach = {t_reach:.4f} s", bool(t_reach <= REACHING_LIMIT)))
    if "e" in figures:
        _, e = _signals(signals, f"{label}.error", Role.ERROR)
        t_err = time_inside_for_good(t, np.abs(e) <= SETTLING_BAND * STEP)
        claims.append(Claim(
            f"{label}.error", figures["e"],
            f"{label}: the position error x1 goes to zero within {ERROR_LIMIT_TIME:g} s",
            f"|x1| <= {SETTLING_BAND:.0%} of the step from t_err on, t_err <= {ERROR_LIMIT_TIME:g} s",
            f"t_err = {t_err:.4f} s", bool(t_err <= ERROR_LIMIT_TIME)))
    final_error = abs(float(x[-1]) - STEP)
    claims.append(Claim(
        f"{label}.position", figures["x"],
        f"{label}: the position x reaches the desired 1 mm",
        f"|x(end) - 1 mm| <= {SETTLING_BAND:.0%} of the step",
        f"x(end) = {x[-1] * 1e3:.6f} mm", bool(final_error <= SETTLING_BAND * STEP)))
    if "P_L" in figures:
        _, P_L, F_L = _signals(signals, f"{label}.pressure", Role.LOAD_PRESSURE, Role.LOAD_FORCE)
        limit = PRESSURE_LIMIT_FRACTION * SUPPLY_PRESSURE
        claims.append(Claim(
            f"{label}.pressure", figures["P_L"],
            f"{label}: load pressure P_L and force F_L = P_L*Omega stay within limits",
            f"max|P_L| <= 2/3 P_s = {limit / 1e6:.2f} MPa and max|F_L| <= {limit * OMEGA / 1e3:.1f} kN",
            f"max|P_L| = {np.max(np.abs(P_L)) / 1e3:.1f} kPa, max|F_L| = {np.max(np.abs(F_L)):.1f} N",
            bool(np.max(np.abs(P_L)) <= limit and np.max(np.abs(F_L)) <= limit * OMEGA)))
    if "u" in figures:
        _, u = _signals(signals, f"{label}.smooth_current", Role.CURRENT)
        index = chattering_index(u)
        claims.append(Claim(
            f"{label}.smooth_current", figures["u"],
            f"{label}: the current u is smooth, without chattering",
            f"chattering index (total variation / 2 max|u|) <= {CHATTERING_LIMIT:g}",
            f"index = {index:.3f}, slope sign changes = {sign_changes_of_slope(u)}",
            bool(index <= CHATTERING_LIMIT)))
    return claims


def robustness_claim(heavy: RoleSignals, light: RoleSignals, figure: str) -> Claim:
    """Figs. 4 and 10: the responses at 200 kg and 75 kg are nearly equal."""
    t_h, x_h = _signals(heavy, "robustness.mass", Role.POSITION)
    t_l, x_l = _signals(light, "robustness.mass", Role.POSITION)
    if t_h.shape != t_l.shape or not np.array_equal(t_h, t_l):
        raise ValueError("the 200 kg and 75 kg results are not on the same time grid")
    difference = float(np.max(np.abs(x_h - x_l)))
    return Claim(
        "robustness.mass", figure,
        "the position responses for 200 kg and 75 kg are nearly equal (same controller, m_n = 135 kg)",
        f"max|x_200(t) - x_75(t)| <= {SAME_RESPONSE_FRACTION:.0%} of the step",
        f"max difference = {difference * 1e6:.2f} um ({difference / STEP:.2%} of the step)",
        bool(difference <= SAME_RESPONSE_FRACTION * STEP))


def piecewise_claims(signals: RoleSignals, settle_within: float) -> list[Claim]:
    """Figs. 11-13: a piecewise-constant desired position tracked with very small error.

    Each level is judged on its own: x settles within 1 % of the jump within
    ``settle_within`` seconds of the breakpoint and stays there until the next one.
    """
    t, x, x_ref, P_L = _signals(signals, "piecewise claims", Role.POSITION, Role.REFERENCE,
                                Role.LOAD_PRESSURE)
    changes = np.flatnonzero(np.diff(x_ref) != 0.0) + 1
    starts = np.concatenate(([0], changes))
    ends = np.concatenate((changes, [t.size]))
    worst_settle, worst_end_error, segments_ok = 0.0, 0.0, True
    for a, b in zip(starts, ends):
        level = float(x_ref[a])
        previous = float(x_ref[a - 1]) if a > 0 else 0.0
        jump = abs(level - previous)
        if jump == 0.0:
            continue
        seg_t, seg_x = t[a:b], x[a:b]
        settle = time_inside_for_good(seg_t, np.abs(seg_x - level) <= SETTLING_BAND * jump) - seg_t[0]
        if not settle <= settle_within:  # also catches nan: never settled in this level
            segments_ok = False
        worst_settle = max(worst_settle, settle) if settle == settle else float("inf")
        worst_end_error = max(worst_end_error, abs(float(seg_x[-1]) - level) / jump)
    limit = PRESSURE_LIMIT_FRACTION * SUPPLY_PRESSURE
    return [
        Claim("piecewise.tracking", "Figs. 11-12",
              "piecewise-constant desired position (200 kg): x follows each level with very small error",
              f"after each breakpoint |x1| <= {SETTLING_BAND:.0%} of the jump within {settle_within:g} s "
              "and until the next breakpoint",
              f"slowest settling = {worst_settle:.4f} s, worst end-of-level error = "
              f"{worst_end_error:.2e} of the jump", bool(segments_ok)),
        Claim("piecewise.pressure", "Fig. 13",
              "piecewise-constant desired position: the load pressure stays within limits",
              f"max|P_L| <= 2/3 P_s = {limit / 1e6:.2f} MPa",
              f"max|P_L| = {np.max(np.abs(P_L)) / 1e3:.1f} kPa", bool(np.max(np.abs(P_L)) <= limit)),
    ]
