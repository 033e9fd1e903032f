"""Desired-position signals x_d(t) with analytic first, second and third derivatives.

The SMC law needs x_d, dx_d/dt, d2x_d/dt2 and d3x_d/dt3 (eqs. 13-16). For an ideal
step the paper takes all derivatives as zero (they are Dirac pulses at the jump); a
smoothed step with a septic polynomial keeps x_d continuous up to its third derivative.

Standard library only: this module is bundled into every FMU.
"""

from __future__ import annotations

import bisect
import math
from enum import IntEnum
from typing import Any, Mapping, NamedTuple, Sequence, Union

from .parameters import ParameterError


class ReferenceSample(NamedTuple):
    """x_d (m) and its derivatives v (m/s), a (m/s^2), j (m/s^3) at one instant."""

    x: float = 0.0
    v: float = 0.0
    a: float = 0.0
    j: float = 0.0


class Profile(IntEnum):
    """Which reference the Reference FMU produces (its ``profile`` parameter)."""

    STEP = 0
    PIECEWISE = 1
    SMOOTH_STEP = 2
    SINE = 3


def smooth_unit_step(tau: float) -> tuple[float, float, float, float]:
    """h(tau) = 35 tau^4 - 84 tau^5 + 70 tau^6 - 20 tau^7 on [0, 1] and its derivatives.

    h(0) = 0, h(1) = 1, and h', h'', h''' vanish at both ends, so a step shaped by h has
    continuous derivatives up to the third. Returns (h, h', h'', h''') in tau.
    """
    if tau <= 0.0:
        return 0.0, 0.0, 0.0, 0.0
    if tau >= 1.0:
        return 1.0, 0.0, 0.0, 0.0
    t2 = tau * tau
    t3 = t2 * tau
    t4 = t3 * tau
    h = t4 * (35.0 - 84.0 * tau + 70.0 * t2 - 20.0 * t3)
    h1 = t3 * (140.0 - 420.0 * tau + 420.0 * t2 - 140.0 * t3)
    h2 = t2 * (420.0 - 1680.0 * tau + 2100.0 * t2 - 840.0 * t3)
    h3 = tau * (840.0 - 5040.0 * tau + 8400.0 * t2 - 4200.0 * t3)
    return h, h1, h2, h3


class PiecewiseConstant:
    """x_d = initial until times[0], then values[i] from times[i] on.

    With ``transition`` = 0 each change is an ideal jump (derivatives zero, as the paper
    treats its step); with ``transition`` > 0 (s) each change is a smooth step of that
    duration starting at times[i] (overlapping transitions superpose).
    """

    def __init__(self, times: Sequence[float], values: Sequence[float], initial: float = 0.0,
                 transition: float = 0.0) -> None:
        if len(times) != len(values):
            raise ValueError(f"{len(times)} breakpoint times but {len(values)} values")
        if not math.isfinite(initial):
            raise ValueError(f"initial = {initial!r}: must be finite")
        for name, seq in (("times", times), ("values", values)):
            for i, value in enumerate(seq):
                if not math.isfinite(value):
                    raise ValueError(f"{name}[{i}] = {value!r}: must be finite")
        for i in range(1, len(times)):
            if times[i] <= times[i - 1]:
                raise ValueError(
                    f"times[{i}] = {times[i]!r}: must be greater than times[{i - 1}] = {times[i - 1]!r}"
                )
        if not (transition >= 0.0 and math.isfinite(transition)):
            raise ValueError(f"transition = {transition!r}: must be finite and >= 0")
        self.times = tuple(float(t) for t in times)
        self.values = tuple(float(v) for v in values)
        self.initial = float(initial)
        self.transition = float(transition)
        previous = (self.initial,) + self.values[:-1]
        self._jumps = tuple(v - w for v, w in zip(self.values, previous))

    def sample(self, t: float) -> ReferenceSample:
        """x_d and its derivatives at time t (s)."""
        if self.transition == 0.0:
            i = bisect.bisect_right(self.times, t)
            return ReferenceSample(self.values[i - 1] if i > 0 else self.initial)
        x, v, a, j = self.initial, 0.0, 0.0, 0.0
        d = self.transition
        for t_i, jump in zip(self.times, self._jumps):
            if t <= t_i:
                break
            h, h1, h2, h3 = smooth_unit_step((t - t_i) / d)
            x += jump * h
            v += jump * h1 / d
            a += jump * h2 / d**2
            j += jump * h3 / d**3
        return ReferenceSample(x, v, a, j)


class Step(PiecewiseConstant):
    """An ideal step from ``initial`` to ``initial + amplitude`` (m) at ``time`` (s)."""

    def __init__(self, amplitude: float, time: float = 0.0, initial: float = 0.0) -> None:
        super().__init__((time,), (initial + amplitude,), initial)


class SmoothStep(PiecewiseConstant):
    """A step of ``amplitude`` (m) starting at ``time`` (s) and lasting ``duration`` (s),
    shaped by :func:`smooth_unit_step` (continuous up to the third derivative)."""

    def __init__(self, amplitude: float, time: float, duration: float, initial: float = 0.0) -> None:
        if not duration > 0.0:
            raise ValueError(f"duration = {duration!r}: must be > 0")
        super().__init__((time,), (initial + amplitude,), initial, duration)


class Sine:
    """x_d = offset + amplitude*sin(2*pi*frequency*t + phase); amplitude in m, frequency in Hz."""

    def __init__(self, amplitude: float, frequency: float, phase: float = 0.0, offset: float = 0.0) -> None:
        for name, value in (("amplitude", amplitude), ("frequency", frequency), ("phase", phase),
                            ("offset", offset)):
            if not math.isfinite(value):
                raise ValueError(f"{name} = {value!r}: must be finite")
        if frequency < 0.0:
            raise ValueError(f"frequency = {frequency!r}: must be >= 0")
        self.amplitude = amplitude
        self.omega = 2.0 * math.pi * frequency
        self.phase = phase
        self.offset = offset

    def sample(self, t: float) -> ReferenceSample:
        """x_d and its derivatives at time t (s)."""
        w, A = self.omega, self.amplitude
        arg = w * t + self.phase
        sin, cos = math.sin(arg), math.cos(arg)
        return ReferenceSample(self.offset + A * sin, A * w * cos, -A * w * w * sin, -A * w**3 * cos)


Reference = Union[PiecewiseConstant, Sine]
"""Any reference signal: an object with ``sample(t) -> ReferenceSample``."""

PROFILE_TEXT = ", ".join(f"{p.value} = {p.name}" for p in Profile)


def profile_from_parameters(v: Mapping[str, Any], max_breakpoints: int) -> Reference:
    """The reference described by the Reference FMUs' parameters.

    Keys: ``profile`` (a :class:`Profile` value), ``amplitude`` (m), ``offset`` (m),
    ``step_time`` (s), ``duration`` (s), ``frequency`` (Hz), ``phase`` (rad),
    ``transition`` (s), ``n_breakpoints`` and ``t_1..``/``x_1..`` (s, m). Raises
    :class:`ParameterError` naming the parameter at fault.
    """
    profile = v["profile"]
    try:
        kind = Profile(profile)
    except ValueError:
        raise ParameterError("profile", profile, f"must be one of {PROFILE_TEXT}") from None
    try:
        if kind == Profile.STEP:
            return Step(v["amplitude"], v["step_time"], v["offset"])
        if kind == Profile.SMOOTH_STEP:
            if not v["duration"] > 0.0:
                raise ParameterError("duration", v["duration"], "must be > 0 for SMOOTH_STEP")
            return SmoothStep(v["amplitude"], v["step_time"], v["duration"], v["offset"])
        if kind == Profile.SINE:
            return Sine(v["amplitude"], v["frequency"], v["phase"], v["offset"])
        n = v["n_breakpoints"]
        if not 1 <= n <= max_breakpoints:
            raise ParameterError("n_breakpoints", n, f"must be in 1..{max_breakpoints}")
        times = [v[f"t_{i}"] for i in range(1, n + 1)]
        for i in range(1, n):
            if not times[i] > times[i - 1]:
                raise ParameterError(f"t_{i + 1}", times[i], f"must be > t_{i} = {times[i - 1]!r}")
        values = [v[f"x_{i}"] for i in range(1, n + 1)]
        return PiecewiseConstant(times, values, v["offset"], v["transition"])
    except ParameterError:
        raise
    except ValueError as error:
        raise ParameterError("profile", profile, str(error)) from None
