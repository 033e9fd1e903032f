"""Expansion of a spec into cases: one case is one run of the master.

Run ids and seeds are stable:

* the run id is a hash of the variant's name and the varied parameters' values
  (canonical JSON, floats by ``repr`` so exact), so a case keeps its id when the spec
  grows (more draws, more grid points) and ``--resume`` recognises it;
* the Monte Carlo values of draw ``j`` come from ``SeedSequence(seed, spawn_key=(0, j))``
  (the same draw for every variant and grid point: paired comparisons);
* the run's own seed (for anything random inside a run) comes from
  ``SeedSequence(seed, spawn_key=(1, index))``, as ``SeedSequence(seed).spawn`` would
  give, but without materialising all children.
"""

from __future__ import annotations

import hashlib
import itertools
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .spec import ParamValue, SweepSpec

_DRAWS_KEY = 0
_RUNS_KEY = 1


@dataclass(frozen=True)
class Case:
    """One run of a sweep (picklable: it travels to the Dask workers).

    Attributes:
        index: position in the expanded sweep (0-based).
        run_id: stable id (16 hex digits) of variant + varied parameter values.
        variant: the variant's name.
        scenario: absolute path of the scenario file to run.
        parameters: the varied ``(component.parameter, value)`` pairs, SI units.
        fixed: the variant's fixed overrides, applied before ``parameters``.
        fmus: ``(component, fmu)`` replacements of the variant.
        seed: the run's own seed (a 63-bit non-negative integer).
        draw: the Monte Carlo draw index, or ``None`` without Monte Carlo.
        metrics: the metrics to collect.
        base_dir: directory against which relative FMU paths of ``fmus`` are resolved.
        isolate: run every component's FMU in a process of its own (``sweep
            --isolate``; docs/master.md, "Isolation"). How the run is made, not what it
            computes (an isolated run gives the in-process result bit for bit), so not
            part of the run id: a store resumes with or without it.
    """

    index: int
    run_id: str
    variant: str
    scenario: str
    parameters: tuple[tuple[str, ParamValue], ...]
    fixed: tuple[tuple[str, ParamValue], ...]
    fmus: tuple[tuple[str, str], ...]
    seed: int
    draw: int | None
    metrics: tuple[str, ...]
    base_dir: str | None = None
    isolate: bool = False

    def overrides(self) -> dict[str, ParamValue]:
        """All parameter overrides of the run, ``component.parameter -> value``."""
        merged = dict(self.fixed)
        merged.update(self.parameters)
        return merged


def run_id(variant: str, parameters: tuple[tuple[str, ParamValue], ...]) -> str:
    """The stable id of a run: 16 hex digits of a SHA-256 over canonical JSON."""
    canonical = json.dumps(
        {"variant": variant,
         "parameters": sorted([name, type(v).__name__, repr(v)] for name, v in parameters)},
        sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(canonical.encode()).hexdigest()[:16]


def definition_hash(spec: SweepSpec) -> str:
    """16 hex digits of a SHA-256 over what defines a spec's runs besides the varied
    values: the base scenario, the seed, the metrics, the varied parameters' names, the
    Monte Carlo distributions and each variant (scenario, fixed parameters, FMUs).

    A spec that only grows (more grid values, more draws) keeps its hash, so its store
    can be resumed; any other change gives another hash (another spec's store)."""
    mc = spec.monte_carlo
    definition = {
        "base": str(spec.base), "seed": spec.seed, "metrics": list(spec.metrics),
        "varied": list(spec.varied),
        "distributions": [[p.name, p.distribution.kind.value,
                           [repr(getattr(p.distribution, k)) for k in
                            ("low", "high", "mean", "std", "median", "sigma")]]
                          for p in (mc.parameters if mc else ())],
        "variants": [[v.name, str(v.scenario), [[n, type(x).__name__, repr(x)] for n, x in v.parameters],
                      [list(f) for f in v.fmus]] for v in spec.variants],
    }
    canonical = json.dumps(definition, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(canonical.encode()).hexdigest()[:16]


def sample_cases(spec: SweepSpec) -> tuple[Case, ...]:
    """One case per variant at the first grid point and draw (the first runs of
    :func:`expand`, without expanding the spec): what checks a spec's scenarios."""
    point = tuple((axis.name, axis.values[0]) for axis in spec.grid)
    values = draw_values(spec, 0)
    base_dir = str(spec.file.parent) if spec.file is not None else None
    return tuple(Case(index=i, run_id=run_id(v.name, point + values), variant=v.name,
                      scenario=str(v.scenario), parameters=point + values, fixed=v.parameters,
                      fmus=v.fmus, seed=run_seed(spec.seed, i),
                      draw=0 if spec.monte_carlo else None, metrics=spec.metrics, base_dir=base_dir)
                 for i, v in enumerate(spec.variants))


def draw_values(spec: SweepSpec, draw: int) -> tuple[tuple[str, float], ...]:
    """The Monte Carlo values of draw ``draw`` (reproducible from the spec's seed)."""
    if spec.monte_carlo is None:
        return ()
    rng = np.random.default_rng(np.random.SeedSequence(spec.seed, spawn_key=(_DRAWS_KEY, draw)))
    return tuple((p.name, float(p.distribution.sample(rng)))
                 for p in spec.monte_carlo.parameters)


def run_seed(spec_seed: int, index: int) -> int:
    """The seed of run ``index``: 63 bits of ``SeedSequence(spec_seed, spawn_key=(1, index))``."""
    state = np.random.SeedSequence(spec_seed, spawn_key=(_RUNS_KEY, index)).generate_state(
        1, np.uint64)
    return int(state[0] >> np.uint64(1))


def expand(spec: SweepSpec) -> tuple[Case, ...]:
    """All cases of a spec: grid points x draws x variants, in that nesting order.

    The variants are innermost, so that any prefix of the run list (``--max-runs``, an
    interrupted sweep) holds every variant of the same plants: SMC and PID stay paired.
    """
    draws = spec.monte_carlo.draws if spec.monte_carlo else 0
    draw_table = [draw_values(spec, j) for j in range(draws)] or [()]
    draw_ids: list[int | None] = list(range(draws)) if draws else [None]
    axes = [[(axis.name, v) for v in axis.values] for axis in spec.grid]
    points = list(itertools.product(*axes)) if axes else [()]
    base_dir = str(spec.file.parent) if spec.file is not None else None
    cases: list[Case] = []
    for point in points:
        for draw, values in zip(draw_ids, draw_table):
            for variant in spec.variants:
                parameters = tuple(point) + values
                index = len(cases)
                cases.append(Case(
                    index=index,
                    run_id=run_id(variant.name, parameters),
                    variant=variant.name,
                    scenario=str(variant.scenario),
                    parameters=parameters,
                    fixed=variant.parameters,
                    fmus=variant.fmus,
                    seed=run_seed(spec.seed, index),
                    draw=draw,
                    metrics=spec.metrics,
                    base_dir=base_dir,
                ))
    ids = {c.run_id for c in cases}
    if len(ids) != len(cases):  # a hash collision or identical draws: never expected
        from .errors import SweepSpecError

        raise SweepSpecError(spec.file or "<string>", "<root>", len(cases),
                             "the spec expands to runs with identical parameters")
    return tuple(cases)


def spec_dir(spec: SweepSpec) -> Path:
    """Directory of the spec file (the current directory for specs from text)."""
    return spec.file.parent if spec.file is not None else Path.cwd()
