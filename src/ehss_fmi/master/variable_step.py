"""Layer 4: variable communication step by step doubling with rollback.

Each communication interval ``[t_n, t_{n+1}]`` of the experiment grid is
covered by one or more Jacobi steps ``H <= h``. For a step ``H`` the master
saves every FMU state, takes one step ``H``, restores, takes two steps
``H/2`` and compares the chosen outputs: the scaled error

    err = max_i |y_full_i - y_half_i| / (abs_tolerance + rel_tolerance * |y_half_i|)

accepts the step (keeping the more accurate two-half result) when err <= 1;
otherwise the states are restored and ``H`` shrinks. A discarded step is
restored and retried with ``H/2``. The next ``H`` scales with
``safety * err**-1/2`` (ZOH coupling: local error O(H^2)), bounded by
``max_growth`` and ``min_shrink``; it never exceeds ``h``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from .errors import StepDiscarded, StepSizeTooSmall
from .experiment import Experiment
from .schedule import Op, Unit
from .system import VariableRef


class VariableStepper:
    """Adaptive sub-stepping of one communication interval at a time."""

    def __init__(
        self,
        units: Sequence[Unit],
        values: np.ndarray,
        exchange: Sequence[Op],
        experiment: Experiment,
        index: Mapping[VariableRef, int],
        others: Sequence[Any] = (),
    ) -> None:
        self.units = tuple(units)
        self.values = values
        self.exchange = tuple(exchange)
        self.control = experiment.step_control
        self.h_max = experiment.step
        self.h = experiment.step
        refs = self.control.outputs or tuple(index)
        self.error_index = np.array(sorted({index[r] for r in refs if r in index}), dtype=np.intp)
        self.saved_values = np.zeros_like(values)
        self.others = tuple(others)  # non-Float64 output stores: saved and restored too
        self.saved_others = [list(o) if isinstance(o, list) else o.copy() for o in self.others]
        self.full = np.zeros(self.error_index.size)
        self.half = np.zeros(self.error_index.size)
        self.accepted = 0
        self.rejected = 0

    def advance_interval(self, t: float, end: float) -> None:
        """Advance every unit from ``t`` to exactly ``end`` (s)."""
        while True:
            step = min(self.h, end - t)
            last = t + step >= end - 1e-12 * self.h_max
            if last:
                step = end - t
            if self._attempt(t, step):
                self.accepted += 1
                if last:
                    return
                t = t + step
            elif self.h < self.control.min_step:
                raise StepSizeTooSmall(
                    f"variable-step: step {self.h:.3g} s below min_step {self.control.min_step:.3g} s at t={t:.12g} s"
                )

    def _attempt(self, t: float, step: float) -> bool:
        states = [u.instance.get_state() for u in self.units]
        self.saved_values[:] = self.values
        for saved, store in zip(self.saved_others, self.others):
            saved[:] = store
        try:
            try:
                self._jacobi(t, step)
                self.values.take(self.error_index, out=self.full, mode="clip")
                self._restore(states, t)
                self._jacobi(t, step / 2)
                self._jacobi(t + step / 2, step / 2)
            except StepDiscarded:
                self._restore(states, t)
                self.rejected += 1
                self.h = step / 2
                return False
            error = self._error()
            if error <= 1.0:
                self.h = min(self.h_max, step * self._factor(error, self.control.max_growth))
                return True
            self._restore(states, t)
            self.rejected += 1
            self.h = step * max(self.control.min_shrink, self._factor(error, 1.0))
            return False
        finally:
            for unit, state in zip(self.units, states):
                unit.instance.free_state(state)

    def _jacobi(self, t: float, step: float) -> None:
        for u in self.units:
            u.instance.do_step(t, step)
        for op in self.exchange:
            op(t + step)

    def _restore(self, states: list[Any], t: float) -> None:
        for unit, state in zip(self.units, states):
            unit.instance.set_state(state)
        self.values[:] = self.saved_values
        for saved, store in zip(self.saved_others, self.others):
            store[:] = saved
        for u in self.units:
            if u.has_inputs:
                u.pull(t)

    def _error(self) -> float:
        self.values.take(self.error_index, out=self.half, mode="clip")
        if self.half.size == 0:
            return 0.0
        scale = self.control.abs_tolerance + self.control.rel_tolerance * np.abs(self.half)
        return float(np.max(np.abs(self.full - self.half) / scale))

    def _factor(self, error: float, cap: float) -> float:
        if error == 0.0:
            return cap
        return min(cap, self.control.safety * error ** -0.5)
