"""Layer 4: the precomputed schedule of FMI calls (exchange and step phases).

All connections are resolved before the loop into :class:`Feed` element copies
between value stores: one store per FMI exchange buffer type (float64, int32, bool,
..., lists for String/Binary), outputs read and inputs sent apart; every value read
from or sent to an FMU lives in a store, at a :class:`Slot`.
A schedule is a list of operations ``op(t)`` (``t``: communication point
in s) per phase ``n mod L`` (``n``: macro step index) (``L``: least common
multiple of the step multiples), so that the hot loop only iterates over
prepared bound methods.

Exchange at communication point ``t_n`` (components active at ``n``):

A. read the outputs of components without direct feedthrough (their outputs
   at ``t_n`` come from their last step);
B. in dependency order, for components with direct feedthrough: write
   inputs, read outputs; algebraic loops are iterated to a fixed point;
C. write the inputs of the remaining components;
D. read again the components whose observed (recorded) outputs depend
   directly on an input written in C.

Step from ``t_n`` (Jacobi: every active component; Gauss-Seidel: in order, a
component first re-reads inputs driven by components that already stepped,
and components that drive later ones are read right after stepping).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Optional

import numpy as np

from .dependencies import Group
from .errors import AlgebraicLoopError
from .experiment import LoopSolver
from .fmi import FmiType, FmuInstance, final_step

Op = Callable[[float], None]

MAX_PHASES = 10_000
"""Largest accepted least common multiple of the step multiples."""

NUMPY_GATHER_FROM = 4
"""Identity inputs gathered with one ``ndarray.take`` from this many on."""


def ctypes_view(array: Any) -> Any:
    """Element access to a value store without numpy scalars: a ctypes array sharing a
    numeric numpy array's memory (indexing gives Python floats, ints, bools), or the
    list itself for String/Binary stores."""
    if isinstance(array, list):
        return array
    ctype = np.ctypeslib.as_ctypes_type(array.dtype)
    return (ctype * array.size).from_address(array.ctypes.data) if array.size else (ctype * 0)()


@dataclass(frozen=True)
class Slot:
    """Where the values of one variable (or array element) live: ``store[index : index + size]``.

    ``store`` is a numeric numpy array (the buffer of ``type``) or a list (String, Binary);
    ``shape`` is the variable's shape (``()`` for scalars and single elements).
    """

    store: Any
    index: int
    size: int
    type: FmiType
    shape: tuple[int, ...] = ()


@dataclass(frozen=True)
class Feed:
    """One value a connection moves each exchange: ``target[j] = scale * source[i] + offset``,
    or with ``mapping`` (integer/boolean values) ``target[j] = mapping.get(source[i], source[i])``."""

    target: Slot
    source: Slot
    scale: float = 1.0
    offset: float = 0.0
    mapping: Optional[Mapping[int, int]] = None


@dataclass(frozen=True)
class ElementCopy:
    """One feed as data for a loop in C: ``size`` bytes from address ``source`` to ``target``,
    or (``affine``, float64) ``target = scale * source + offset``."""

    target: int
    source: int
    size: int
    affine: bool = False
    scale: float = 1.0
    offset: float = 0.0


def _element_copies(feeds: Sequence[Feed]) -> tuple[ElementCopy, ...] | None:
    """The feeds as :class:`ElementCopy` data, or None when one of them converts between
    types, maps values or is not numeric (only the Python loop does those)."""
    copies = []
    for f in feeds:
        dst, src = f.target.store, f.source.store
        if f.mapping is not None or not (isinstance(dst, np.ndarray) and isinstance(src, np.ndarray) and dst.dtype == src.dtype):
            return None
        size = dst.dtype.itemsize
        to, frm = dst.ctypes.data + f.target.index * size, src.ctypes.data + f.source.index * size
        if f.scale == 1.0 and f.offset == 0.0:
            copies.append(ElementCopy(to, frm, size))
        elif dst.dtype == np.float64:
            copies.append(ElementCopy(to, frm, size, True, float(f.scale), float(f.offset)))
        else:
            return None
    return tuple(copies)


@dataclass(frozen=True)
class Override:
    """An input driven by actions or noise: ``cells.forced[cell]``, ``cells.bias[cell]``
    (an :class:`ehss_fmi.master.actions.OverrideCells`) applied to ``target``."""

    target: Slot
    cells: Any
    cell: int


@dataclass(eq=False)
class Unit:
    """Runtime data of one component: its instance, what it reads and what it is fed.

    ``outputs`` are the slots its get calls fill (one contiguous range per FMI type);
    ``feeds`` the element copies done before its set calls.
    """

    index: int
    name: str
    step_multiple: int
    instance: FmuInstance
    outputs: tuple[Slot, ...]
    feeds: tuple[Feed, ...]
    feedthrough: bool
    drivers: frozenset[int] = field(default_factory=frozenset)
    reread: bool = False
    """Read again after the exchange: an observed output depends on a written input."""
    overrides: tuple[Override, ...] = ()
    """Inputs that actions or noise drive (:mod:`ehss_fmi.master.actions`)."""

    def __post_init__(self) -> None:
        self.read: Op = self.instance.read_outputs  # read this unit's variables into the stores
        self.pull: Op = self._make_pull()
        write = getattr(self.instance.write_inputs, "native", None)
        copies = _element_copies(self.feeds) if write is not None and not self.overrides else None
        # the pull as data for the C kernel (None: the Python loop only; see ehss_fmi.master.kernel)
        self.pull.native = None if copies is None else copies + write  # type: ignore[attr-defined]

    def _make_pull(self) -> Op:
        """Closure: copy the connected inputs from the stores (scale/offset applied), write them.

        Many identity inputs of one numeric type from one store use one ``ndarray.take``;
        otherwise values are copied element-wise through ctypes views (no numpy scalars).
        """
        write = self._override(self.instance.write_inputs) if self.overrides else self.instance.write_inputs
        feeds = self.feeds
        targets = {id(f.target.store) for f in feeds}
        sources = {id(f.source.store) for f in feeds}
        if (len(feeds) >= NUMPY_GATHER_FROM and len(targets) == 1 and len(sources) == 1
                and all(f.scale == 1.0 and f.offset == 0.0 and f.mapping is None for f in feeds)
                and isinstance(feeds[0].target.store, np.ndarray)
                and feeds[0].target.store.dtype == feeds[0].source.store.dtype
                and [f.target.index for f in feeds] == list(range(feeds[0].target.index, feeds[0].target.index + len(feeds)))):
            first = feeds[0].target.index
            buf = feeds[0].target.store[first:first + len(feeds)]
            take, source = feeds[0].source.store.take, np.array([f.source.index for f in feeds], dtype=np.intp)

            def pull(t: float) -> None:
                take(source, out=buf, mode="clip")
                write(t)

            return pull
        views: dict[int, Any] = {}

        def view(store: Any) -> Any:
            return views.setdefault(id(store), ctypes_view(store))

        copies = tuple((view(f.target.store), f.target.index, view(f.source.store), f.source.index)
                       for f in feeds if f.scale == 1.0 and f.offset == 0.0 and f.mapping is None)
        scaled = tuple((view(f.target.store), f.target.index, view(f.source.store), f.source.index, f.scale, f.offset)
                       for f in feeds if not (f.scale == 1.0 and f.offset == 0.0) and f.mapping is None)
        mapped = tuple((view(f.target.store), f.target.index, view(f.source.store), f.source.index, f.mapping)
                       for f in feeds if f.mapping is not None)
        if mapped:
            def pull_mapped(t: float) -> None:
                for dst, j, src, i in copies:
                    dst[j] = src[i]
                for dst, j, src, i, a, b in scaled:
                    dst[j] = a * src[i] + b
                for dst, j, src, i, table in mapped:
                    value = src[i]
                    dst[j] = table.get(value, value)
                write(t)

            return pull_mapped
        if not scaled:
            def pull_copies(t: float) -> None:
                for dst, j, src, i in copies:
                    dst[j] = src[i]
                write(t)

            return pull_copies

        def pull_each(t: float) -> None:
            for dst, j, src, i in copies:
                dst[j] = src[i]
            for dst, j, src, i, a, b in scaled:
                dst[j] = a * src[i] + b
            write(t)

        return pull_each

    def _override(self, write: Op) -> Op:
        """``write`` preceded by the actions' values: an input set by an action takes
        ``forced + bias``, one its connection drives gets ``bias`` added to the value just
        copied (every pull copies all connected inputs first)."""
        items = tuple((ctypes_view(o.target.store), o.target.index, o.cells.forced, o.cells.bias, o.cell)
                      for o in self.overrides)

        def write_overridden(t: float) -> None:
            for dst, j, forced, bias, k in items:
                value = forced[k]
                if value == value:  # not NaN: set by an action (or an unconnected input's value)
                    dst[j] = value + bias[k]
                else:
                    dst[j] += bias[k]
            write(t)

        return write_overridden

    @property
    def has_inputs(self) -> bool:
        """True when a connection, an action or noise drives at least one input."""
        return bool(self.feeds) or bool(self.overrides)

    @property
    def has_outputs(self) -> bool:
        """True when at least one variable of this unit is read."""
        return bool(self.outputs)

    def active(self, n: int) -> bool:
        """Whether macro step ``n`` is a communication point of this unit."""
        return n % self.step_multiple == 0

    def stepper(self, h: float, start: float, steps: int, stop: float | None = None) -> Op:
        """Operation doing this unit's step of ``k * h`` (shortened at the end); with
        ``stop``, each step ends on a grid point ``start + n*h``
        (:func:`~ehss_fmi.master.fmi.grid_step`) and the last exactly on ``stop``
        (:func:`~ehss_fmi.master.fmi.final_step`)."""
        k = self.step_multiple
        if k == 1:
            return self.instance.stepper(h, stop, start if stop is not None else None)
        do_step = self.instance.do_step

        def step(t: float) -> None:
            n = round((t - start) / h)
            remaining = steps - n
            if stop is None:
                do_step(t, min(k, remaining) * h)
            else:  # to the grid point start + (n + k) h, the last exactly on stop
                do_step(t, (start + (n + k) * h) - t if remaining > k else final_step(t, stop))

        return step


class LoopSweep:
    """Fixed-point iteration over the active members of an algebraic loop.

    Converged when every floating-point loop output changes by at most
    ``abs_tolerance + rel_tolerance * |y|`` and every other output (integers, booleans,
    strings) does not change between two sweeps.
    """

    def __init__(self, units: Sequence[Unit], group: Group, solver: LoopSolver) -> None:
        self.units = tuple(units)
        self.variables = group.variables or group.members
        self.solver = solver
        by_store: dict[int, tuple[Any, list[int]]] = {}
        for u in units:
            for slot in u.outputs:
                by_store.setdefault(id(slot.store), (slot.store, []))[1].extend(range(slot.index, slot.index + slot.size))
        self.floats: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
        self.exact: list[tuple[Any, list[int]]] = []
        for store, idx in by_store.values():
            if isinstance(store, np.ndarray) and store.dtype.kind == "f":
                index = np.array(idx, dtype=np.intp)
                size = index.size
                self.floats.append((store, index, np.zeros(size, store.dtype), np.zeros(size, store.dtype),
                                    np.zeros(size, store.dtype)))
            else:
                self.exact.append((store, idx))
        self.last_change = 0.0

    def __call__(self, t: float) -> None:
        s = self.solver
        for _ in range(max(1, s.max_iterations)):
            for store, index, previous, _current, _bound in self.floats:
                store.take(index, out=previous, mode="clip")
            before = [[store[i] for i in idx] for store, idx in self.exact]
            for u in self.units:
                if u.has_inputs:
                    u.pull(t)
                if u.has_outputs:
                    u.read(t)
            if self._converged(before):
                return
        raise AlgebraicLoopError(
            self.variables,
            f"fixed-point iteration did not converge in {s.max_iterations} iterations at "
            f"t={t:.12g} s (last change {self.last_change:.3g})",
        )

    def _converged(self, before: list[list[Any]]) -> bool:
        converged = all(b == [store[i] for i in idx] for b, (store, idx) in zip(before, self.exact))
        if not converged:
            self.last_change = math.inf
        for store, index, previous, current, bound in self.floats:
            store.take(index, out=current, mode="clip")
            np.abs(current, out=bound)
            np.multiply(bound, self.solver.rel_tolerance, out=bound)
            np.add(bound, self.solver.abs_tolerance, out=bound)
            np.subtract(current, previous, out=previous)
            np.abs(previous, out=previous)
            if not bool(np.all(previous <= bound)):
                converged = False
                self.last_change = float(np.nanmax(previous)) if np.any(np.isfinite(previous)) else math.inf
        return converged


@dataclass(frozen=True)
class Plans:
    """Per-phase operation lists; ``full_exchange`` treats every unit as active."""

    steps: tuple[tuple[Op, ...], ...]
    exchanges: tuple[tuple[Op, ...], ...]
    full_exchange: tuple[Op, ...]
    final_exchange: tuple[Op, ...] | None = None
    """The exchange at the stop time (None: ``full_exchange``)."""

    @property
    def phases(self) -> int:
        """Number of phases L (least common multiple of the step multiples)."""
        return len(self.steps)


class PlanBuilder:
    """Builds :class:`Plans` for Jacobi or Gauss-Seidel stepping."""

    def __init__(
        self,
        units: Sequence[Unit],
        groups: Sequence[Group],
        solver: LoopSolver,
        step: float,
        start: float,
        steps: int,
        stop: float | None = None,
    ) -> None:
        self.units = tuple(units)
        self.by_name = {u.name: u for u in units}
        self.groups = tuple(groups)
        self.solver = solver
        self.h = step
        self.n_steps = steps
        self.phases = math.lcm(*(u.step_multiple for u in units)) if units else 1
        if self.phases > MAX_PHASES:
            raise ValueError(f"least common multiple of the step multiples is {self.phases} > {MAX_PHASES}")
        self.steppers = {u.name: u.stepper(step, start, steps, stop) for u in units}
        self.sweeps = {g: LoopSweep([self.by_name[m] for m in g.members], g, solver) for g in groups if g.loop}

    # -- exchange phase
    def exchange(self, active: Callable[[Unit], bool], skip_read: set[str], skip_pull: set[str]) -> tuple[Op, ...]:
        """Operations A, B, C (see module docstring) for the ``active`` units."""
        ops: list[Op] = []
        for u in self.units:  # A
            if active(u) and not u.feedthrough and u.has_outputs and u.name not in skip_read:
                ops.append(u.read)
        evaluated: set[int] = set()
        late: list[Unit] = []
        for g in self.groups:  # B
            members = [self.by_name[m] for m in g.members if active(self.by_name[m])]
            if g.loop and members:
                ops.append(self._sweep_for(g, members))
            elif members and members[0].feedthrough:
                u = members[0]
                if u.has_inputs:
                    ops.append(u.pull)
                if u.has_outputs:
                    ops.append(u.read)
            for u in members:
                if u.feedthrough:
                    evaluated.add(u.index)
        for u in self.units:  # late drivers of feedthrough units must be re-pulled in C
            if u.index in evaluated and self._fed_after(u):
                late.append(u)
        for u in self.units:  # C
            if not active(u) or not u.has_inputs or u.name in skip_pull:
                continue
            if not u.feedthrough or u in late:
                ops.append(u.pull)
        for u in self.units:  # D
            if active(u) and u.reread and u.has_inputs and u.name not in skip_pull:
                ops.append(u.read)
        return tuple(ops)

    def _sweep_for(self, group: Group, members: list[Unit]) -> Op:
        sweep = self.sweeps[group]
        if len(members) == len(group.members):
            return sweep
        return LoopSweep(members, group, self.solver)

    def _fed_after(self, unit: Unit) -> bool:
        order = [m for g in self.groups for m in g.members]
        position = order.index(unit.name)
        return any(order.index(self.units[d].name) > position and self.units[d].feedthrough for d in unit.drivers)

    # -- plans
    def jacobi(self) -> Plans:
        """Every active unit steps from ``t_n`` with the inputs of the exchange at ``t_n``."""
        steps, exchanges = [], []
        for p in range(self.phases):
            steps.append(tuple(self.steppers[u.name] for u in self.units if u.active(p)))
            exchanges.append(self.exchange(lambda u, p=p: u.active(p), set(), set()))
        return Plans(tuple(steps), tuple(exchanges), self.exchange(lambda u: True, set(), set()))

    def jacobi_delayed(self) -> Plans:
        """Every active unit steps; then all outputs are read and all inputs written, with
        no feedthrough ordering (initialization still uses the full, ordered exchange).
        Units with inputs or direct feedthrough are read once more after the inputs are
        written, so that observers see the inputs of t_n and the outputs for them (as ecos
        logs them), while the targets received the outputs of the previous point."""
        def unordered(units: Sequence[Unit]) -> tuple[Op, ...]:
            return tuple([u.read for u in units if u.has_outputs]
                         + [u.pull for u in units if u.has_inputs]
                         + [u.read for u in units if u.has_outputs and (u.has_inputs or u.feedthrough)])

        steps, exchanges = [], []
        for p in range(self.phases):
            active = [u for u in self.units if u.active(p)]
            steps.append(tuple(self.steppers[u.name] for u in active))
            exchanges.append(unordered(active))
        return Plans(tuple(steps), tuple(exchanges), self.exchange(lambda u: True, set(), set()),
                     unordered(self.units))

    def gauss_seidel(self, order: Sequence[str]) -> Plans:
        """Units step in ``order``; later units see the new outputs of earlier ones."""
        ordered = [self.by_name[name] for name in order]
        steps, post_read, refreshed = [], [], []
        for p in range(self.phases):
            ops, reads, pulls = self._gs_step(ordered, p)
            steps.append(ops)
            post_read.append(reads)
            refreshed.append(pulls)
        exchanges = []
        for p in range(self.phases):
            skip_read = {u.name for u in ordered if u.name in post_read[(p - u.step_multiple) % self.phases]}
            exchanges.append(self.exchange(lambda u, p=p: u.active(p), skip_read, refreshed[p]))
        return Plans(tuple(steps), tuple(exchanges), self.exchange(lambda u: True, set(), set()))

    def _gs_step(self, ordered: list[Unit], p: int) -> tuple[tuple[Op, ...], set[str], set[str]]:
        ops: list[Op] = []
        stepped: set[int] = set()
        reads: set[str] = set()
        pulls: set[str] = set()
        active = [u for u in ordered if u.active(p)]
        for i, u in enumerate(active):
            if u.has_inputs and u.drivers & stepped:
                ops.append(u.pull)
                pulls.add(u.name)
            ops.append(self.steppers[u.name])
            stepped.add(u.index)
            later = {v.index for v in active[i + 1:] if u.index in v.drivers}
            if later and u.has_outputs:
                ops.append(u.read)
                if not u.feedthrough:
                    reads.add(u.name)
        return tuple(ops), reads, pulls
