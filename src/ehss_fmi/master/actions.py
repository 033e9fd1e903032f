"""Layer 4: timed actions and noise on inputs and tunable parameters.

An :class:`Action` changes one scalar Real/Float variable at a communication point
``at`` (s, on the grid ``start + n * step``): an input (connected or not) or a
tunable parameter. Exactly one of

* ``set``: the target takes this value (in the target's unit); on a connected input it
  overrides the connection;
* ``add``: a bias added to an input (a sensor offset on a connection);
* ``ramp``: from ``ramp.start`` (default: the target's value just before ``at``) to
  ``ramp.to`` over ``ramp.duration`` s, sampled at the communication points, then held;

and optionally ``until`` (s, on the grid): the value before the action returns there
(the connection drives again, the bias is removed). When several set/ramp actions of
one target are in effect, the one that started last wins (for nested actions: each
``until`` returns to the value before that action).

A :class:`Noise` adds zero-mean Gaussian noise of standard deviation ``std`` (target's
unit) to an input: a new sample every ``sample_time`` (default: every communication
step), optionally low-pass filtered to ``band`` Hz (a first-order filter whose output
keeps the standard deviation ``std``). Samples are counter-based: sample ``s`` is drawn
from a Philox generator keyed by ``SeedSequence(seed)`` with the counter at block
``s // NOISE_BLOCK``, so a noise signal depends only on its seed and the time grid,
never on the process, the worker or how many runs came before.

Everything is applied at its communication point, before the exchange there (so before
the step that starts there and visible to observers at that point), for every
algorithm; :class:`ActionPlan` does it at run time. :func:`action_problems` gives the
located problems (``actions[2].target: ...``) before anything is instantiated.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .errors import DefinitionError, FmuLoadError, Problem
from .experiment import GRID_TOLERANCE, Experiment
from .system import System, VariableRef

NOISE_BLOCK = 4096
"""Noise samples drawn per Philox counter block."""

_FLOAT_TYPES = ("Real", "Float64", "Float32")


def _number(label: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise DefinitionError(f"{label} = {value!r}: must be a finite number")
    return float(value)


class ActionKind(enum.Enum):
    """What an action does to its target."""

    SET = "set"
    ADD = "add"
    RAMP = "ramp"


class TargetKind(enum.Enum):
    """What an action's target is."""

    INPUT = "input"
    """An input no connection drives (it keeps its start or scenario value otherwise)."""
    CONNECTED_INPUT = "connected input"
    PARAMETER = "tunable parameter"


@dataclass(frozen=True)
class Ramp:
    """A linear change to ``to`` over ``duration`` s, from ``start`` (None: the target's
    value just before the ramp begins)."""

    to: float
    duration: float
    start: float | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "to", _number("ramp.to", self.to))
        if _number("ramp.duration", self.duration) <= 0:
            raise DefinitionError(f"ramp.duration = {self.duration!r}: must be > 0")
        object.__setattr__(self, "duration", float(self.duration))
        if self.start is not None:
            object.__setattr__(self, "start", _number("ramp.from", self.start))

    def to_dict(self) -> dict:
        out = {"to": self.to, "duration": self.duration}
        if self.start is not None:
            out["from"] = self.start
        return out


@dataclass(frozen=True)
class Action:
    """A timed change of one input or tunable parameter (see the module docstring).

    Times in s; ``set``/``add``/``ramp`` values in the target's unit.
    """

    at: float
    target: VariableRef
    set: float | None = None
    add: float | None = None
    ramp: Ramp | None = None
    until: float | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "target", VariableRef.parse(self.target))
        object.__setattr__(self, "at", _number("at", self.at))
        given = [k for k in ("set", "add", "ramp") if getattr(self, k) is not None]
        if len(given) != 1:
            raise DefinitionError(f"action on {self.target}: give exactly one of set, add, ramp"
                                  f" (got {', '.join(given) or 'none'})")
        for key in ("set", "add"):
            if getattr(self, key) is not None:
                object.__setattr__(self, key, _number(key, getattr(self, key)))
        if self.ramp is not None and not isinstance(self.ramp, Ramp):
            raise DefinitionError(f"action on {self.target}: ramp must be a Ramp, got {self.ramp!r}")
        if self.until is not None:
            object.__setattr__(self, "until", _number("until", self.until))
            if self.until <= self.at:
                raise DefinitionError(f"until = {self.until!r}: must be > at = {self.at!r}")

    @property
    def kind(self) -> ActionKind:
        """Which of set, add, ramp this action is."""
        if self.set is not None:
            return ActionKind.SET
        return ActionKind.ADD if self.add is not None else ActionKind.RAMP

    def to_dict(self) -> dict:
        """The action as the scenario writes it (summary.json, SSP annotation)."""
        out: dict[str, Any] = {"at": self.at, "target": str(self.target)}
        if self.kind is ActionKind.RAMP:
            assert self.ramp is not None
            out["ramp"] = self.ramp.to_dict()
        else:
            out[self.kind.value] = getattr(self, self.kind.value)
        if self.until is not None:
            out["until"] = self.until
        return out


@dataclass(frozen=True)
class Noise:
    """Zero-mean Gaussian noise added to an input (see the module docstring).

    ``std`` in the target's unit (0: none); ``seed`` a non-negative integer;
    ``sample_time`` s (a multiple of the communication step; None: every step);
    ``band`` Hz (None: white at the sample rate).
    """

    target: VariableRef
    std: float
    seed: int
    band: float | None = None
    sample_time: float | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "target", VariableRef.parse(self.target))
        if _number("std", self.std) < 0:
            raise DefinitionError(f"std = {self.std!r}: must be >= 0")
        object.__setattr__(self, "std", float(self.std))
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise DefinitionError(f"seed = {self.seed!r}: must be an integer >= 0")
        for key in ("band", "sample_time"):
            value = getattr(self, key)
            if value is not None:
                if _number(key, value) <= 0:
                    raise DefinitionError(f"{key} = {value!r}: must be > 0")
                object.__setattr__(self, key, float(value))

    def to_dict(self) -> dict:
        out: dict[str, Any] = {"target": str(self.target), "std": self.std, "seed": self.seed}
        if self.band is not None:
            out["band"] = self.band
        if self.sample_time is not None:
            out["sample_time"] = self.sample_time
        return out


def grid_index(t: float, experiment: Experiment) -> int | None:
    """The ``n`` with ``t == start + n * step`` (0 <= n <= steps), or None if ``t`` is off
    the grid or outside the run."""
    ratio = (t - experiment.start) / experiment.step
    if not math.isfinite(ratio):
        return None
    n = round(ratio)
    if abs(experiment.time(n) - t) > GRID_TOLERANCE * max(abs(t), experiment.step):
        return None
    return n if 0 <= n <= experiment.steps else None


def grid_problem(t: float, experiment: Experiment, last: bool = False) -> str | None:
    """Why ``t`` is not a usable action time (None: it is): off the grid, or outside
    ``[start, stop)`` (``last``: ``stop`` allowed, for ``until``)."""
    n = grid_index(t, experiment)
    if n is None and experiment.start <= t <= experiment.stop:
        below = experiment.time(math.floor((t - experiment.start) / experiment.step))
        return (f"not a communication point (start + n * {experiment.step!r} s; nearest "
                f"{below!r} and {below + experiment.step!r})")
    if n is None or (n == experiment.steps and not last):
        upper = "stop]" if last else "stop)"
        return f"outside the run [start, {upper} = [{experiment.start!r}, {experiment.stop!r}{upper[-1]}"
    return None


# --------------------------------------------------------------------------- validation


@dataclass(frozen=True)
class Target:
    """An action target resolved against its FMU."""

    ref: VariableRef
    kind: TargetKind
    base: float | None
    """The value the target has without actions (None: a connection drives it)."""
    step_multiple: int = 1


def _resolve_target(system: System, ref: VariableRef, driven: set[VariableRef]) -> Target | str | None:
    """The target, a reason it cannot be one, or None (its FMU is reported elsewhere)."""
    try:
        comp = system.component(ref.component)
    except KeyError:
        return f"unknown component {ref.component!r} in {ref}"
    desc = system.describe_or_error(comp)
    if isinstance(desc, FmuLoadError):
        return None
    var = desc.variables.get(ref.name)
    if var is None:
        return f"component {ref.component!r} ({desc.model_name}) has no variable {ref.name!r}"
    if var.is_array or var.type not in _FLOAT_TYPES:
        what = f"an array ({var.type})" if var.is_array else var.type
        return f"{ref} is {what}; actions and noise apply to scalar Real/Float variables"
    given = (comp.parameters or {}).get(ref.name)
    if var.causality == "input":
        if ref in driven:
            return Target(ref, TargetKind.CONNECTED_INPUT, None, comp.step_multiple)
        base = float(given) if given is not None else float(var.start) if var.start else 0.0
        return Target(ref, TargetKind.INPUT, base, comp.step_multiple)
    if var.causality == "parameter" and var.variability == "tunable":
        if given is None and not var.start:
            return f"{ref} has no start value: give it in components.{ref.component}.parameters"
        return Target(ref, TargetKind.PARAMETER, float(given if given is not None else var.start),
                      comp.step_multiple)
    if var.causality == "parameter":
        return (f"{ref} is a parameter of variability {var.variability!r}: only tunable parameters "
                "may change during a run")
    return f"{ref} has causality {var.causality}: actions change inputs and tunable parameters"


@dataclass(frozen=True)
class _Timed:
    """An action on the grid: ``first`` and ``end`` (exclusive) communication points."""

    index: int
    action: Action
    first: int
    end: int


def action_problems(actions: Sequence[Action], noise: Sequence[Noise], system: System,
                    experiment: Experiment) -> list[Problem]:
    """Every located problem of ``actions`` and ``noise`` (``actions[i].at``, ``noise[j].target``)."""
    problems: list[Problem] = []
    _plan_targets(actions, noise, system, experiment, problems)
    return problems


def _plan_targets(actions: Sequence[Action], noise: Sequence[Noise], system: System,
                  experiment: Experiment, problems: list[Problem]) -> dict[VariableRef, Target]:
    driven = {c.target for c in system.connections}
    targets: dict[VariableRef, Target] = {}
    for label, items in (("actions", actions), ("noise", noise)):
        for i, item in enumerate(items):
            path = f"{label}[{i}]"
            found = targets.get(item.target) or _resolve_target(system, item.target, driven)
            if isinstance(found, str):
                problems.append(Problem(f"{path}.target", found))
                continue
            if found is None:
                continue
            targets[item.target] = found
            if isinstance(item, Noise):
                problems += _noise_problems(path, item, found, experiment)
            else:
                problems += _action_problems(path, item, found, experiment)
    for ref, target in targets.items():
        mine = [a for a in actions if a.target == ref]
        if all(grid_index(t, experiment) is not None for a in mine for t in (a.at, a.until) if t is not None):
            timed = _timed(actions, ref, experiment)
            for t in timed:
                if t.action.kind is ActionKind.RAMP and t.action.ramp.start is None \
                        and _value(timed, target.base, t.first, experiment, exclude=t) is None:
                    problems.append(Problem(
                        f"actions[{t.index}].ramp",
                        f"{ref} is driven by a connection and no earlier action sets it: "
                        "give the ramp's start value (ramp.from)"))
    return targets


def _action_problems(path: str, action: Action, target: Target, experiment: Experiment) -> list[Problem]:
    problems = []
    if action.kind is ActionKind.ADD and target.kind is TargetKind.PARAMETER:
        problems.append(Problem(f"{path}.add", f"{target.ref} is a {target.kind.value}: add (a bias) "
                                               "applies to inputs; use set or ramp"))
    for key, last in (("at", False), ("until", True)):
        t = getattr(action, key)
        if t is None:
            continue
        why = grid_problem(t, experiment, last)
        n = grid_index(t, experiment)
        if why is None and n is not None and n % target.step_multiple:
            why = (f"not a communication point of {target.ref.component} (step_multiple "
                   f"{target.step_multiple}: every {target.step_multiple * experiment.step!r} s)")
        if why is not None:
            problems.append(Problem(f"{path}.{key}", f"{t!r}: {why}"))
    return problems


def _noise_problems(path: str, noise: Noise, target: Target, experiment: Experiment) -> list[Problem]:
    if target.kind is TargetKind.PARAMETER:
        return [Problem(f"{path}.target", f"{target.ref} is a {target.kind.value}: noise applies to inputs")]
    if noise.sample_time is not None:
        ratio = noise.sample_time / experiment.step
        k = round(ratio)
        if k < 1 or abs(k * experiment.step - noise.sample_time) > GRID_TOLERANCE * noise.sample_time:
            return [Problem(f"{path}.sample_time", f"{noise.sample_time!r}: must be a positive integer "
                                                   f"multiple of the communication step {experiment.step!r} s")]
    return []


def _timed(actions: Sequence[Action], ref: VariableRef, experiment: Experiment) -> list[_Timed]:
    out = []
    for i, a in enumerate(actions):
        if a.target == ref:
            first = grid_index(a.at, experiment)
            end = grid_index(a.until, experiment) if a.until is not None else experiment.steps + 1
            assert first is not None and end is not None
            out.append(_Timed(i, a, first, end))
    return out


def _value(timed: Sequence[_Timed], base: float | None, n: int, experiment: Experiment,
           exclude: _Timed | None = None) -> float | None:
    """The set/ramp value of a target at point ``n`` (None: its connection drives it)."""
    active = [t for t in timed if t is not exclude and t.action.kind is not ActionKind.ADD
              and t.first <= n < t.end]
    if not active:
        return base
    latest = max(active, key=lambda t: (t.first, t.index))
    a = latest.action
    if a.kind is ActionKind.SET:
        return a.set
    ramp = a.ramp
    assert ramp is not None
    begin = ramp.start if ramp.start is not None else _value(timed, base, latest.first, experiment, latest)
    assert begin is not None
    fraction = min(1.0, (n - latest.first) * experiment.step / ramp.duration)
    return begin + (ramp.to - begin) * fraction


def _bias(timed: Sequence[_Timed], n: int) -> float:
    return sum(t.action.add for t in timed if t.action.kind is ActionKind.ADD and t.first <= n < t.end)


# --------------------------------------------------------------------------- run time


class OverrideCells:
    """The values actions give the inputs they drive, shared with the units' pull closures.

    For input ``k``: ``forced[k]`` is the value it is set to (NaN: its connection drives
    it) and ``bias[k]`` is added (actions' ``add`` and noise).
    """

    def __init__(self, size: int) -> None:
        self.forced: list[float] = [math.nan] * size
        self.bias: list[float] = [0.0] * size


class NoiseSignal:
    """The samples of one :class:`Noise` at the communication points, in order."""

    def __init__(self, noise: Noise, step: float) -> None:
        self.noise = noise
        self._step = step
        self.every = round(noise.sample_time / step) if noise.sample_time is not None else 1
        key = np.random.SeedSequence(noise.seed).generate_state(2, np.uint64)
        self._key = key
        self._block = -1
        self._normals = np.zeros(0)
        self._sample = -1
        self._value = 0.0
        if noise.band is not None:
            self._decay = math.exp(-2.0 * math.pi * noise.band * self.every * step)
        else:
            self._decay = 0.0
        self._drive = math.sqrt(1.0 - self._decay ** 2)

    def normal(self, s: int) -> float:
        """Standard normal sample ``s`` (counter-based: block ``s // NOISE_BLOCK``)."""
        block = s // NOISE_BLOCK
        if block != self._block:
            bits = np.random.Philox(key=self._key, counter=[0, 0, 0, block])
            self._normals = np.random.Generator(bits).standard_normal(NOISE_BLOCK)
            self._block = block
        return float(self._normals[s - block * NOISE_BLOCK])

    def at(self, n: int) -> float:
        """The noise value held from communication point ``n`` (call with n = 0, 1, 2, ...)."""
        s = n // self.every
        while self._sample < s:
            self._sample += 1
            w = self.normal(self._sample)
            if self._sample == 0 or self._decay == 0.0:
                self._value = self.noise.std * w
            else:
                self._value = self._decay * self._value + self._drive * self.noise.std * w
        return self._value

    def samples(self, count: int) -> np.ndarray:
        """The values at points ``0 .. count - 1`` of a fresh signal (for checks and plots)."""
        fresh = NoiseSignal(self.noise, self._step)
        return np.array([fresh.at(n) for n in range(count)])


Setter = Callable[[str, str, float], None]
"""``setter(component, parameter, value)``: set a tunable parameter during the run."""


class ActionPlan:
    """Applies actions and noise at the communication points (:meth:`apply`, in order)."""

    def __init__(self, actions: Sequence[Action], noise: Sequence[Noise], system: System,
                 experiment: Experiment) -> None:
        problems: list[Problem] = []
        self.targets = _plan_targets(actions, noise, system, experiment, problems)
        if problems:
            from .errors import SystemConsistencyError

            raise SystemConsistencyError(problems)
        self.experiment = experiment
        inputs = [r for r, t in self.targets.items() if t.kind is not TargetKind.PARAMETER]
        self.cell = {ref: k for k, ref in enumerate(inputs)}
        self.cells = OverrideCells(len(inputs))
        for ref in inputs:
            base = self.targets[ref].base
            if base is not None:
                self.cells.forced[self.cell[ref]] = base
        # changes per point: n -> [(ref, forced value or None, bias)]
        changes: dict[int, list[tuple[VariableRef, float | None, float]]] = {}
        for ref, target in self.targets.items():
            timed = _timed(actions, ref, experiment)
            if not timed:
                continue
            points = {0}
            for t in timed:
                points.update((t.first, min(t.end, experiment.steps + 1)))
                if t.action.kind is ActionKind.RAMP:
                    stop = min(t.end, experiment.steps + 1,
                               t.first + math.ceil(t.action.ramp.duration / experiment.step) + 1)
                    points.update(range(t.first, stop))
            previous: tuple[float | None, float] = (target.base, 0.0)
            for n in sorted(p for p in points if p <= experiment.steps):
                now = (_value(timed, target.base, n, experiment), _bias(timed, n))
                if now != previous:
                    changes.setdefault(n, []).append((ref, *now))
                previous = now
        self._changes = changes
        self._static_bias = list(self.cells.bias)
        self._noise = [(self.cell[z.target], NoiseSignal(z, experiment.step)) for z in noise]
        self._setter: Setter | None = None

    @property
    def input_targets(self) -> tuple[VariableRef, ...]:
        """The inputs actions or noise drive (connected or not)."""
        return tuple(self.cell)

    def bind(self, setter: Setter) -> None:
        """How tunable parameters are set (the execution's instances)."""
        self._setter = setter

    def apply(self, n: int) -> None:
        """Apply what happens at communication point ``n`` (before the exchange there)."""
        cells = self.cells
        for ref, forced, bias in self._changes.get(n, ()):
            target = self.targets[ref]
            if target.kind is TargetKind.PARAMETER:
                assert self._setter is not None and forced is not None
                self._setter(ref.component, ref.name, forced)
                continue
            k = self.cell[ref]
            cells.forced[k] = math.nan if forced is None else forced
            self._static_bias[k] = bias
            cells.bias[k] = bias
        if self._noise:
            for k in {k for k, _ in self._noise}:
                cells.bias[k] = self._static_bias[k]
            for k, signal in self._noise:
                cells.bias[k] += signal.at(n)

    def changes_at(self, n: int) -> bool:
        """True when something changes at point ``n`` (noise: at every point)."""
        return bool(self._noise) or n in self._changes


def describe(actions: Sequence[Action], noise: Sequence[Noise]) -> dict[str, list[dict]]:
    """``{"actions": [...], "noise": [...]}`` as the scenario writes them."""
    return {"actions": [a.to_dict() for a in actions], "noise": [z.to_dict() for z in noise]}


__all__ = ["Action", "ActionKind", "ActionPlan", "Noise", "NoiseSignal", "OverrideCells", "Ramp",
           "TargetKind", "action_problems", "describe", "grid_index", "grid_problem"]
