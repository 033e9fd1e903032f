"""Robustness studies at scale: parameter sweeps and Monte Carlo on Dask (layer 6).

Public API::

    from ehss_fmi.sweep import (load_spec, expand, ResultStore, run_sweep, run_case,
                                plot_sweep, SweepSpecError)

``load_spec`` parses a TOML spec into a frozen :class:`SweepSpec`, ``expand`` gives its
:class:`Case` objects (stable run ids and seeds), ``run_sweep`` runs them on Dask and
appends each result to a :class:`ResultStore` as it arrives. See ``docs/sweeps.md``.
Heavy imports (dask, matplotlib, the master) happen in the functions that need them.
"""

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # the names as static checkers and readers see them
    from .cases import Case, expand, run_id, run_seed
    from .errors import DivergenceError, RunFailed, StoreError, SweepError, SweepSpecError
    from .spec import (METRIC_NAMES, AxisKind, Distribution, DistributionKind, GridAxis, MonteCarlo,
                       RandomParameter, SweepSpec, Variant, load_spec, loads_spec, parse_spec)
    from .store import ResultStore, RunResult, Status

_LAZY = {
    **dict.fromkeys(("Case", "expand", "run_id", "run_seed"), ".cases"),
    **dict.fromkeys(("DivergenceError", "RunFailed", "StoreError", "SweepError", "SweepSpecError"), ".errors"),
    **dict.fromkeys(("METRIC_NAMES", "AxisKind", "Distribution", "DistributionKind", "GridAxis", "MonteCarlo",
                     "RandomParameter", "SweepSpec", "Variant", "load_spec", "loads_spec", "parse_spec"), ".spec"),
    **dict.fromkeys(("ResultStore", "RunResult", "Status"), ".store"),
}
"""Where each public name lives: imported on first use (``from ehss_fmi.sweep import
load_spec`` as before), so that ``ehss-fmi run``, whose parser adds the sweep's
arguments (:mod:`.cli`), does not import the spec, cases and store modules (25 ms)."""


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(module, __name__), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))


def run_sweep(*args, **kwargs):  # noqa: D103 - documented in .execute
    from .execute import run_sweep as _run_sweep

    return _run_sweep(*args, **kwargs)


run_sweep.__doc__ = "Run cases on Dask; see :func:`ehss_fmi.sweep.execute.run_sweep`."


def run_case(case):  # noqa: D103
    from .runner import run_case as _run_case

    return _run_case(case)


def plot_sweep(*args, **kwargs):  # noqa: D103
    from .figures import plot_sweep as _plot_sweep

    return _plot_sweep(*args, **kwargs)


__all__ = [
    "METRIC_NAMES", "AxisKind", "Case", "Distribution", "DistributionKind",
    "DivergenceError", "GridAxis", "MonteCarlo", "RandomParameter", "ResultStore",
    "RunFailed", "RunResult", "Status", "StoreError", "SweepError", "SweepSpec",
    "SweepSpecError", "Variant", "expand", "load_spec", "loads_spec", "parse_spec",
    "plot_sweep", "run_case", "run_id", "run_seed", "run_sweep",
]
