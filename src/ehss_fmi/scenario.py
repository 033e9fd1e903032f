"""Layer 5: scenario files (TOML) parsed and validated once into frozen objects.

Every mistake becomes one line ``<file>: <key path> = <value>: <reason>``;
all of them are collected and raised together as :class:`ScenarioFormatError`.
Unknown keys are rejected. FMU paths are relative to the scenario file.
See docs/master.md for the format.
"""

from __future__ import annotations

import math
import re
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from .master import (
    Algorithm,
    Component,
    Connection,
    DefinitionError,
    Execution,
    Experiment,
    LoopSolver,
    Observer,
    Recorder,
    ResultFormat,
    StepControl,
    System,
    VariableRef,
)
from .master.actions import Action, Noise, Ramp, grid_problem
from .master.experiment import StepLimitError, steps_in
from .names import name_problem
from .roles import ROLE_KEYS, Role, RoleBinding, resolve_roles, variable_problem

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

ALGORITHMS = {a.value: a for a in Algorithm}

_TOP_KEYS = {"scenario", "components", "connections", "experiment", "output", "plots", "roles", "actions", "noise"}
_SCENARIO_KEYS = {"name", "description"}
_COMPONENT_KEYS = {"fmu", "parameters", "step_multiple", "units", "descriptions", "event_mode", "early_return",
                   "isolate"}
_CONNECTION_KEYS = {"source", "target", "scale", "offset", "convert"}
_EXPERIMENT_KEYS = {
    "start", "stop", "communication_step", "algorithm", "order",
    "tolerance", "abs_tolerance", "min_step", "error_outputs",
    "loop_tolerance", "loop_max_iterations",
}
_OUTPUT_KEYS = {"figures", "format", "interval", "variables"}
_PLOT_KEYS = {"name", "x", "y"}
_ACTION_KEYS = {"at", "target", "set", "add", "ramp", "until"}
_RAMP_KEYS = {"to", "duration", "from"}
_NOISE_KEYS = {"target", "std", "seed", "band", "sample_time"}


@dataclass(frozen=True)
class FormatProblem:
    """One mistake in a scenario file."""

    file: str
    key: str
    value: Any
    message: str

    @classmethod
    def at(cls, file: str, key: str, message: str) -> "FormatProblem":
        """A problem of ``key`` itself (no value shown: e.g. a missing file it names)."""
        return cls(file, key, _MISSING, message)

    def __str__(self) -> str:
        if not self.key:  # the file as a whole (cannot be read, not TOML)
            return f"{self.file}: {self.message}"
        if self.value is _MISSING:
            return f"{self.file}: {self.key}: {self.message}"
        return f"{self.file}: {self.key} = {_show(self.value)}: {self.message}"


class ScenarioFormatError(DefinitionError):
    """A malformed scenario file; ``problems`` lists every mistake found."""

    def __init__(self, problems: Sequence[FormatProblem]) -> None:
        self.problems = tuple(problems)
        super().__init__("\n".join(str(p) for p in self.problems))


_FIELD_PATH = re.compile(r"^(?P<table>actions|noise)\[(?P<index>\d+)\]\.(?P<field>[a-z_]+(?:\.[a-z_]+)?)$")


class _Missing:
    def __repr__(self) -> str:
        return "<missing>"


_MISSING: Any = _Missing()


def _parameter_value_problem(value: Any) -> str | None:
    """Why a parameter value cannot be right whatever its variable's type (None: fine)."""
    if isinstance(value, list):
        for item in value:
            reason = _parameter_value_problem(item)
            if reason:
                return reason
        return None if value else "must not be an empty list"
    if isinstance(value, bool) or isinstance(value, str):
        return None
    if isinstance(value, (int, float)):
        return None if math.isfinite(value) else "must be a finite number"
    return "must be a number, boolean, string (String, enumeration item, hex Binary) or a list (array)"


def _show(value: Any) -> str:
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, float):
        return repr(value)
    return repr(value)


@dataclass(frozen=True)
class PlotSpec:
    """A figure the CLI draws: ``y`` variables against ``x`` (``"time"`` or a variable)."""

    name: str
    x: str
    y: tuple[str, ...]


@dataclass(frozen=True)
class OutputSpec:
    """Recorded variables and output interval in s (``None``: every communication step)."""

    variables: tuple[VariableRef, ...]
    interval: float | None = None
    format: ResultFormat = ResultFormat.CSV
    """The result file: ``results.csv`` (default) or, with ``format = "npy"``, ``results.npy``."""
    figures: bool = True
    """``figures = false``: ``ehss-fmi run`` draws no figures (scripted runs; ``run --no-figures``)."""


@dataclass(frozen=True)
class Scenario:
    """A validated scenario. Build runs with :meth:`system`, :meth:`recorder`, :meth:`execution`."""

    name: str
    description: str
    source: Path
    components: tuple[Component, ...]
    connections: tuple[Connection, ...]
    experiment: Experiment
    output: OutputSpec
    plots: tuple[PlotSpec, ...] = ()
    roles: Mapping[Role, VariableRef] = field(default_factory=dict)
    """``[roles]``: which variable is the position, the current, ... (:mod:`ehss_fmi.roles`)."""
    actions: tuple[Action, ...] = ()
    """``[[actions]]``: timed changes of inputs and tunable parameters (:mod:`ehss_fmi.master.actions`)."""
    noise: tuple[Noise, ...] = ()
    """``[[noise]]``: Gaussian noise on inputs."""

    def component(self, name: str) -> Component:
        """The component called ``name`` (KeyError if unknown)."""
        for comp in self.components:
            if comp.name == name:
                return comp
        raise KeyError(name)

    def with_component(
        self,
        name: str,
        *,
        fmu: str | Path | None = None,
        parameters: Mapping[str, float] | None = None,
        replace_parameters: bool = False,
    ) -> Scenario:
        """A new scenario with component ``name`` using another FMU and/or parameters.

        ``parameters`` are merged into the existing ones (new values win), or replace
        them all with ``replace_parameters`` (swapping in an FMU with other parameters).
        """
        old = self.component(name)
        if replace_parameters:
            old = replace(old, parameters={})
        new = old.replace(fmu_path=Path(fmu) if fmu is not None else None, parameters=parameters)
        comps = tuple(new if c.name == name else c for c in self.components)
        return replace(self, components=comps)

    def isolated(self) -> Scenario:
        """A new scenario in which every component runs isolated, its FMU in a process of
        its own (``ehss-fmi run --isolate``; docs/master.md, "Isolation")."""
        return replace(self, components=tuple(replace(c, isolate=True) for c in self.components))

    def with_connections(self, connections: Sequence[Connection]) -> Scenario:
        """A new scenario with these connections (checked when the system is validated)."""
        return replace(self, connections=tuple(connections))

    def with_outputs(self, variables: Sequence[VariableRef | str], interval: float | None = None) -> Scenario:
        """A new scenario recording ``variables`` (``interval``: None keeps the current one)."""
        refs = tuple(v if isinstance(v, VariableRef) else VariableRef.parse(v) for v in variables)
        return replace(self, output=replace(self.output, variables=refs,
                                            interval=interval if interval is not None else self.output.interval))

    def with_experiment(self, **changes: Any) -> Scenario:
        """A new scenario with experiment fields replaced (e.g. ``stop=0.5``)."""
        return replace(self, experiment=replace(self.experiment, **changes))

    def system(self) -> System:
        """The :class:`~ehss_fmi.master.System` (checked against the FMUs by ``validate()``)."""
        return System(self.components, self.connections)

    def with_roles(self, roles: Mapping[Role | str, VariableRef | str]) -> Scenario:
        """A new scenario with these roles (keys: :class:`Role` or its key, e.g. ``"current"``)."""
        parsed = {r if isinstance(r, Role) else Role.from_key(r):
                  v if isinstance(v, VariableRef) else VariableRef.parse(v) for r, v in roles.items()}
        return replace(self, roles=parsed)

    def recorded_variables(self) -> tuple[VariableRef, ...]:
        """``[output]`` variables, then those of ``[roles]`` and ``[[plots]]`` not listed there."""
        variables = list(self.output.variables)
        extra = list(self.roles.values())
        names = [c.name for c in self.components]  # dotted paths of nested SSP systems
        extra += [VariableRef.parse(n, names) for p in self.plots for n in (p.x, *p.y) if n != "time"]
        for ref in extra:
            if ref not in variables:
                variables.append(ref)
        return tuple(variables)

    def role_bindings(self) -> dict[Role, RoleBinding]:
        """``[roles]`` resolved against the FMUs: each role's variable, unit and conversion.

        Raises:
            ScenarioFormatError: a role, a ``[[plots]]`` entry or an ``[output]`` variable
                names a variable the FMU lacks (a role or plot also one that is not Real
                or numeric), or a role's variable has a unit that does not convert to the
                role's; one line per problem (file, key, value, why).
        """
        system = self.system()
        bindings, found = resolve_roles(self.roles, system)
        problems = [FormatProblem(self.source.name, p.key, p.value, p.message) for p in found]
        for i, ref in enumerate(self.output.variables):  # located as written, not as the recorder's
            why = variable_problem(system, ref, plotted=True)
            if why is not None and ("has no variable" in why or why.startswith("unknown component")):
                problems.append(FormatProblem(self.source.name, f"output.variables[{i}]", str(ref), why))
        for i, plot in enumerate(self.plots):
            named = [(f"plots[{i}].x", plot.x)] if plot.x != "time" else []
            named += [(f"plots[{i}].y[{j}]", y) for j, y in enumerate(plot.y)]
            for key, name in named:
                why = variable_problem(system, VariableRef.parse(name, [c.name for c in self.components]), plotted=True)
                if why is not None:
                    problems.append(FormatProblem(self.source.name, key, name, why))
        if problems:
            raise ScenarioFormatError(problems)
        return bindings

    def recorder(self, stream_to: str | Path | None = None) -> Recorder:
        """A recorder for ``[output]`` (and the variables of ``[roles]`` and ``[[plots]]``);
        ``stream_to``: the CSV file its rows are streamed to."""
        return Recorder(self.recorded_variables(), self.output.interval, stream_to=stream_to,
                        result_format=self.output.format)

    def execution(self, observers: Sequence[Observer] = (), realtime: float | None = None) -> Execution:
        """An :class:`~ehss_fmi.master.Execution` of this scenario with its actions and
        noise (use ``with``); ``realtime``: pace to the wall clock by this factor."""
        return Execution(self.system(), self.experiment, tuple(observers), self.actions, self.noise, realtime)

    def with_field(self, path: str, value: Any) -> Scenario:
        """A new scenario with one field of an action or noise replaced, named as a sweep
        names it: ``"actions[0].set"``, ``"actions[1].ramp.to"``, ``"noise[0].std"``.

        Raises:
            ScenarioFormatError: no such entry or field, or a value the field refuses.
        """
        problem = lambda why: ScenarioFormatError([FormatProblem(self.source.name, path, value, why)])  # noqa: E731
        match = _FIELD_PATH.match(path)
        if match is None:
            raise problem("not a field of [[actions]] or [[noise]] (e.g. actions[0].set, noise[0].std)")
        table, index, names = match["table"], int(match["index"]), match["field"].split(".")
        items = list(self.actions if table == "actions" else self.noise)
        if index >= len(items):
            raise problem(f"the scenario has {len(items)} [[{table}]] entr{'y' if len(items) == 1 else 'ies'}")
        item = items[index]
        try:
            if names[0] == "ramp" and len(names) == 2 and isinstance(item, Action) and item.ramp is not None:
                key = "start" if names[1] == "from" else names[1]
                if key not in ("to", "duration", "start"):
                    raise problem("ramp fields are to, duration, from")
                items[index] = replace(item, ramp=replace(item.ramp, **{key: value}))
            elif len(names) == 1 and names[0] in (_ACTION_KEYS if table == "actions" else _NOISE_KEYS) - {"target", "ramp"}:
                current = getattr(item, names[0])
                if current is None and names[0] in ("set", "add"):
                    raise problem(f"{table}[{index}] is a {item.kind.value} action")  # type: ignore[union-attr]
                if names[0] == "seed" and isinstance(value, float) and value.is_integer():
                    value = int(value)
                items[index] = replace(item, **{names[0]: value})
            else:
                raise problem(f"not a field of {table}[{index}]")
        except DefinitionError as exc:
            if isinstance(exc, ScenarioFormatError):
                raise
            raise problem(str(exc)) from None
        changed = replace(self, **{table: tuple(items)})
        for key in ("at", "until"):
            t = getattr(items[index], key, None)
            why = grid_problem(t, self.experiment, key == "until") if t is not None else None
            if why:
                raise problem(why)
        return changed


# --------------------------------------------------------------------------- loading


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario file; raise :class:`ScenarioFormatError` listing all mistakes."""
    file = Path(path)
    try:
        text = file.read_text(encoding="utf-8")
    except OSError as exc:  # the path as given: the directory matters for "no such file"
        raise ScenarioFormatError([FormatProblem(str(file), "", _MISSING,
                                                 f"cannot read: {exc.strerror or exc}")]) from exc
    except UnicodeDecodeError as exc:
        raise ScenarioFormatError([FormatProblem(str(file), "", _MISSING,
                                                 f"not UTF-8 text (byte {exc.object[exc.start]:#04x} at line "
                                                 f"{exc.object.count(10, 0, exc.start) + 1}, offset {exc.start})")]) from exc
    return parse_scenario(text, file)


def parse_scenario(text: str, file: Path) -> Scenario:
    """Parse scenario ``text`` as if read from ``file`` (relative FMU paths resolve against it)."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioFormatError([FormatProblem(file.name, "", _MISSING, f"not valid TOML: {exc}")]) from exc
    parser = _Parser(file)
    scenario = parser.scenario(data)
    if parser.problems:
        raise ScenarioFormatError(parser.problems)
    assert scenario is not None
    return scenario


class _Parser:
    """Collects every problem while building the frozen objects."""

    def __init__(self, file: Path) -> None:
        self.file = file
        self.base = file.parent
        self.problems: list[FormatProblem] = []
        self.misspelled: set[str] = set()  # key paths an unknown key was a misspelling of

    def problem(self, key: str, value: Any, message: str) -> None:
        self.problems.append(FormatProblem(self.file.name, key, value, message))

    # -- primitive checks
    def table(self, value: Any, key: str, allowed: set[str]) -> dict:
        if value is _MISSING:
            return {}
        if not isinstance(value, dict):
            self.problem(key, value, "must be a table")
            return {}
        for name in value:
            if name not in allowed:
                import difflib  # here: only a misspelt key needs it

                close = difflib.get_close_matches(str(name), sorted(allowed - set(value)), n=1)
                hint = f"did you mean {close[0]!r}? " if close else ""
                if close:  # no second line "required" for the key it meant
                    self.misspelled.add(f"{key}.{close[0]}" if key else close[0])
                self.problem(f"{key}.{name}" if key else name, value[name],
                             f"unknown key ({hint}allowed: {', '.join(sorted(allowed))})")
        return value

    def missing(self, path: str, message: str = "required") -> None:
        """A required key is absent (unless an unknown key was a misspelling of it)."""
        if path not in self.misspelled:
            self.problem(path, _MISSING, message)

    def number(self, table: dict, key: str, path: str, default: Any = _MISSING, positive: bool = False) -> float | None:
        value = table.get(key, _MISSING)
        if value is _MISSING:
            if default is _MISSING:
                self.missing(f"{path}.{key}")
            return None if default is _MISSING else default
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            self.problem(f"{path}.{key}", value, "must be a finite number")
            return None
        if positive and value <= 0:
            self.problem(f"{path}.{key}", value, "must be > 0")
            return None
        return float(value)

    def string(self, table: dict, key: str, path: str, default: Any = _MISSING) -> str | None:
        value = table.get(key, _MISSING)
        if value is _MISSING:
            if default is _MISSING:
                self.missing(f"{path}.{key}")
            return None if default is _MISSING else default
        if not isinstance(value, str) or not value:
            self.problem(f"{path}.{key}", value, "must be a non-empty string")
            return None
        return value

    def ref(self, value: Any, path: str, components: set[str]) -> VariableRef | None:
        try:
            ref = VariableRef.parse(value)
        except DefinitionError:
            self.problem(path, value, "must be a string 'component.variable'")
            return None
        if components and ref.component not in components:
            self.problem(path, value, f"unknown component {ref.component!r}")
            return None
        return ref

    def text_table(self, table: dict, key: str, path: str) -> dict[str, str]:
        """``key = { variable = "text", ... }`` (units, descriptions of variables)."""
        value = table.get(key, {})
        if not isinstance(value, dict):
            self.problem(f"{path}.{key}", value, 'must be a table like { variable = "text" }')
            return {}
        good = {}
        for name, text in value.items():
            if not isinstance(text, str) or not text:
                self.problem(f"{path}.{key}.{name}", text, "must be a non-empty string")
            else:
                good[name] = text
        return good

    def strings(self, value: Any, path: str) -> list[str] | None:
        if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
            self.problem(path, value, "must be a list of strings")
            return None
        return value

    # -- sections
    def scenario(self, data: dict) -> Scenario | None:
        self.table(data, "", _TOP_KEYS)
        head = self.table(data.get("scenario", _MISSING), "scenario", _SCENARIO_KEYS)
        if "scenario" not in data:
            self.missing("scenario", "required table")
        name = self.string(head, "name", "scenario") if "scenario" in data else None
        if name is not None and name_problem(name):
            self.problem("scenario.name", name, name_problem(name))
        description = self.string(head, "description", "scenario", default="")
        components = self.components(data.get("components", _MISSING))
        declared = data.get("components")
        names = set(declared) if isinstance(declared, dict) else set()  # also the broken ones: no cascades
        connections = self.connections(data.get("connections", []), names)
        experiment = self.experiment(data.get("experiment", _MISSING), names)
        output = self.output(data.get("output", _MISSING), names, experiment)
        plots = self.plots(data.get("plots", []), names)
        roles = self.roles(data.get("roles", {}), names)
        actions = self.actions(data.get("actions", []), names, experiment)
        noise = self.noise(data.get("noise", []), names, experiment)
        if self.problems or experiment is None or output is None:
            return None
        return Scenario(name or "", description or "", self.file, tuple(components), tuple(connections), experiment, output,
                        tuple(plots), roles, tuple(actions), tuple(noise))

    def components(self, raw: Any) -> list[Component]:
        if raw is _MISSING:
            self.missing("components", "required table (at least one [components.<name>])")
            return []
        if not isinstance(raw, dict) or not raw:
            self.problem("components", raw, "must be a table of [components.<name>] tables")
            return []
        result = []
        for name, spec in raw.items():
            comp = self.component(name, spec)
            if comp is not None:
                result.append(comp)
        return result

    def component(self, name: str, spec: Any) -> Component | None:
        path = f"components.{name}"
        if not name.isidentifier() or name_problem(name):
            self.problem(path, _MISSING, "component names must be identifiers (ASCII letters, digits, _)")
            return None
        table = self.table(spec, path, _COMPONENT_KEYS)
        if not isinstance(spec, dict):
            return None
        fmu = self.string(table, "fmu", path)
        params = table.get("parameters", {})
        if not isinstance(params, dict):
            self.problem(f"{path}.parameters", params, "must be a table of values")
            params = {}
        for key, value in params.items():
            # the type of each value is checked against the FMU's variable by System.validate()
            reason = _parameter_value_problem(value)
            if reason:
                self.problem(f"{path}.parameters.{key}", value, reason)
        multiple = table.get("step_multiple", 1)
        if isinstance(multiple, bool) or not isinstance(multiple, int) or multiple < 1:
            self.problem(f"{path}.step_multiple", multiple, "must be an integer >= 1")
            return None
        units = self.text_table(table, "units", path)
        descriptions = self.text_table(table, "descriptions", path)
        flags = {}
        for key in ("event_mode", "early_return", "isolate"):
            flags[key] = table.get(key, False)
            if not isinstance(flags[key], bool):
                self.problem(f"{path}.{key}", flags[key], "must be true or false")
                return None
        if fmu is None:
            return None
        try:
            return Component(name, (self.base / fmu).resolve(), params, multiple, units=units,
                             descriptions=descriptions, **flags)
        except DefinitionError as exc:
            self.problem(path, _MISSING, str(exc))
        except (OSError, RuntimeError) as exc:  # RuntimeError: symlink loop (Python < 3.13)
            self.problem(f"{path}.fmu", fmu, f"cannot resolve the path: {getattr(exc, 'strerror', None) or exc}")
        return None

    def connections(self, raw: Any, names: set[str]) -> list[Connection]:
        if not isinstance(raw, list):
            self.problem("connections", raw, "must be an array of [[connections]] tables")
            return []
        result, targets = [], {}
        for i, spec in enumerate(raw):
            path = f"connections[{i}]"
            table = self.table(spec, path, _CONNECTION_KEYS)
            if not isinstance(spec, dict):
                continue
            src = self.ref(table.get("source", _MISSING), f"{path}.source", names) if "source" in table else self._required(f"{path}.source")
            dst = self.ref(table.get("target", _MISSING), f"{path}.target", names) if "target" in table else self._required(f"{path}.target")
            # absent scale/offset: None, the master converts by units; given: an override
            scale = self.number(table, "scale", path) if "scale" in table else None
            offset = self.number(table, "offset", path) if "offset" in table else None
            bad = ("scale" in table and scale is None) or ("offset" in table and offset is None)
            convert = table.get("convert", False)
            if not isinstance(convert, bool):
                self.problem(f"{path}.convert", convert, "must be true or false")
                bad = True
            if dst is not None and dst in targets:
                self.problem(f"{path}.target", str(dst), f"already driven by connections[{targets[dst]}]")
            elif dst is not None:
                targets[dst] = i
            if src is not None and dst is not None and not bad:
                result.append(Connection(src, dst, scale, offset, convert))
        return result

    def _required(self, path: str) -> None:
        self.missing(path)
        return None

    def experiment(self, raw: Any, names: set[str]) -> Experiment | None:
        if raw is _MISSING:
            self.missing("experiment", "required table")
            return None
        before = len(self.problems)  # an unknown key may stand for a required one
        table = self.table(raw, "experiment", _EXPERIMENT_KEYS)
        start = self.number(table, "start", "experiment", default=0.0)
        stop = self.number(table, "stop", "experiment")
        step = self.number(table, "communication_step", "experiment", positive=True)
        algorithm = self.algorithm(table)
        order = self.order(table, names)
        control = self.step_control(table, names)
        loop = self.loop_solver(table)
        if start is not None and stop is not None and stop <= start:
            self.problem("experiment.stop", stop, f"must be > experiment.start = {start!r}")
        elif start is not None and stop is not None and step is not None:
            try:
                steps_in(stop - start, step, "stop - start")
            except StepLimitError as exc:
                self.problem("experiment.communication_step", step, str(exc))
            except DefinitionError:
                self.problem("experiment.communication_step", step, f"stop - start = {stop - start!r} s must be an integer multiple of it")
        if len(self.problems) > before:
            return None
        return Experiment(stop=stop, step=step, start=start, algorithm=algorithm, order=order,
                          loop_solver=loop, step_control=control)

    def algorithm(self, table: dict) -> Algorithm:
        value = table.get("algorithm", "gauss-seidel")
        if value not in ALGORITHMS:
            self.problem("experiment.algorithm", value, f"unknown algorithm (use one of {', '.join(ALGORITHMS)})")
            return Algorithm.GAUSS_SEIDEL
        return ALGORITHMS[value]

    def order(self, table: dict, names: set[str]) -> tuple[str, ...] | None:
        if "order" not in table:
            return None
        order = self.strings(table["order"], "experiment.order")
        if order is None:
            return None
        for i, name in enumerate(order):
            if name not in names:
                self.problem(f"experiment.order[{i}]", name, "unknown component")
        if sorted(order) != sorted(names):
            self.problem("experiment.order", order, f"must list every component exactly once ({', '.join(sorted(names))})")
        return tuple(order)

    def step_control(self, table: dict, names: set[str]) -> StepControl:
        rel = self.number(table, "tolerance", "experiment", default=StepControl.rel_tolerance, positive=True)
        atol = self.number(table, "abs_tolerance", "experiment", default=StepControl.abs_tolerance, positive=True)
        min_step = self.number(table, "min_step", "experiment", default=StepControl.min_step, positive=True)
        outputs: list[VariableRef] = []
        if "error_outputs" in table:
            for i, v in enumerate(self.strings(table["error_outputs"], "experiment.error_outputs") or []):
                ref = self.ref(v, f"experiment.error_outputs[{i}]", names)
                if ref is not None:
                    outputs.append(ref)
        return StepControl(rel_tolerance=rel or StepControl.rel_tolerance, abs_tolerance=atol or StepControl.abs_tolerance,
                           min_step=min_step or StepControl.min_step, outputs=tuple(outputs))

    def loop_solver(self, table: dict) -> LoopSolver:
        tol = self.number(table, "loop_tolerance", "experiment", default=LoopSolver.rel_tolerance, positive=True)
        iters = table.get("loop_max_iterations", LoopSolver.max_iterations)
        if isinstance(iters, bool) or not isinstance(iters, int) or iters < 0:
            self.problem("experiment.loop_max_iterations", iters, "must be an integer >= 0")
            iters = LoopSolver.max_iterations
        return LoopSolver(max_iterations=iters, rel_tolerance=tol or LoopSolver.rel_tolerance)

    def output(self, raw: Any, names: set[str], experiment: Experiment | None) -> OutputSpec | None:
        table = self.table(raw, "output", _OUTPUT_KEYS)
        interval = self.number(table, "interval", "output", default=None, positive=True)
        if interval is not None and experiment is not None:
            try:
                steps_in(interval, experiment.step, "output.interval")
            except DefinitionError:
                self.problem("output.interval", interval, f"must be an integer multiple of experiment.communication_step = {experiment.step!r}")
        variables: list[VariableRef] = []
        for i, v in enumerate(self.strings(table.get("variables", []), "output.variables") or []):
            ref = self.ref(v, f"output.variables[{i}]", names)
            if ref is not None and ref in variables:
                self.problem(f"output.variables[{i}]", v, "listed twice")
            elif ref is not None:
                variables.append(ref)
        raw_format = table.get("format", ResultFormat.CSV.value)
        try:
            result_format = ResultFormat(raw_format)
        except ValueError:
            self.problem("output.format", raw_format,
                         "must be one of " + ", ".join(f'"{f.value}"' for f in ResultFormat))
            result_format = ResultFormat.CSV
        figures = table.get("figures", True)
        if not isinstance(figures, bool):
            self.problem("output.figures", figures, "must be true or false")
            figures = True
        return OutputSpec(tuple(variables), interval, result_format, figures)

    def plots(self, raw: Any, names: set[str]) -> list[PlotSpec]:
        if not isinstance(raw, list):
            self.problem("plots", raw, "must be an array of [[plots]] tables")
            return []
        result = []
        taken: dict[str, int] = {}  # file names (case-folded: one file on macOS/Windows)
        for i, spec in enumerate(raw):
            path = f"plots[{i}]"
            table = self.table(spec, path, _PLOT_KEYS)
            name = self.string(table, "name", path)
            if name is not None and name_problem(name):
                self.problem(f"{path}.name", name, name_problem(name))
                name = None
            if name is not None and name.casefold() in taken:
                self.problem(f"{path}.name", name, f"already the name of plots[{taken[name.casefold()]}] "
                                                   "(each plot is the file figures/<name>.png)")
                name = None
            elif name is not None:
                taken[name.casefold()] = i
            x = self.string(table, "x", path, default="time")
            ys = self.strings(table.get("y", _MISSING), f"{path}.y") if "y" in table else self._required(f"{path}.y")
            for j, y in enumerate(ys or []):
                self.ref(y, f"{path}.y[{j}]", names)
            if x not in (None, "time"):
                self.ref(x, f"{path}.x", names)
            if name and x and ys:
                result.append(PlotSpec(name, x, tuple(ys)))
        return result

    def entries(self, raw: Any, key: str) -> list[tuple[str, dict]]:
        """``[[key]]`` tables with their paths (``actions[2]``)."""
        if not isinstance(raw, list):
            self.problem(key, raw, f"must be an array of [[{key}]] tables")
            return []
        out = []
        for i, spec in enumerate(raw):
            path = f"{key}[{i}]"
            if not isinstance(spec, dict):
                self.problem(path, spec, "must be a table")
                continue
            out.append((path, spec))
        return out

    def time_point(self, table: dict, key: str, path: str, experiment: Experiment | None, last: bool) -> float | None:
        value = self.number(table, key, path, default=None if key == "until" else _MISSING)
        if value is not None and experiment is not None:
            why = grid_problem(value, experiment, last)
            if why:
                self.problem(f"{path}.{key}", value, why)
                return None
        return value

    def actions(self, raw: Any, names: set[str], experiment: Experiment | None) -> list[Action]:
        result = []
        for path, spec in self.entries(raw, "actions"):
            table = self.table(spec, path, _ACTION_KEYS)
            before = len(self.problems)
            target = self.ref(table["target"], f"{path}.target", names) if "target" in table else self._required(f"{path}.target")
            at = self.time_point(table, "at", path, experiment, last=False)
            until = self.time_point(table, "until", path, experiment, last=True)
            given = [k for k in ("set", "add", "ramp") if k in table]
            if len(given) != 1:
                self.problem(path, _MISSING, f"give exactly one of set, add, ramp (got {', '.join(given) or 'none'})")
            values = {k: self.number(table, k, path) for k in ("set", "add") if k in table}
            ramp = self.ramp(table["ramp"], f"{path}.ramp") if "ramp" in table else None
            if at is not None and until is not None and until <= at:
                self.problem(f"{path}.until", until, f"must be > {path}.at = {at!r}")
            if len(self.problems) == before and target is not None and at is not None:
                result.append(Action(at, target, until=until, ramp=ramp, **values))
        return result

    def ramp(self, raw: Any, path: str) -> Ramp | None:
        table = self.table(raw, path, _RAMP_KEYS)
        if not isinstance(raw, dict):
            return None
        to = self.number(table, "to", path)
        duration = self.number(table, "duration", path, positive=True)
        start = self.number(table, "from", path) if "from" in table else None
        if to is None or duration is None or ("from" in table and start is None):
            return None
        return Ramp(to, duration, start)

    def noise(self, raw: Any, names: set[str], experiment: Experiment | None) -> list[Noise]:
        result = []
        for path, spec in self.entries(raw, "noise"):
            table = self.table(spec, path, _NOISE_KEYS)
            before = len(self.problems)
            target = self.ref(table["target"], f"{path}.target", names) if "target" in table else self._required(f"{path}.target")
            std = self.number(table, "std", path)
            if std is not None and std < 0:
                self.problem(f"{path}.std", std, "must be >= 0")
            seed = table.get("seed", _MISSING)
            if seed is _MISSING:
                self.problem(f"{path}.seed", _MISSING, "required (an integer >= 0: the noise is reproducible from it)")
            elif isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
                self.problem(f"{path}.seed", seed, "must be an integer >= 0")
            band = self.number(table, "band", path, default=None, positive=True)
            sample_time = self.number(table, "sample_time", path, default=None, positive=True)
            if sample_time is not None and experiment is not None:
                try:
                    steps_in(sample_time, experiment.step, f"{path}.sample_time")
                except DefinitionError:
                    self.problem(f"{path}.sample_time", sample_time,
                                 f"must be an integer multiple of experiment.communication_step = {experiment.step!r}")
            if len(self.problems) == before and target is not None and std is not None:
                result.append(Noise(target, std, seed, band, sample_time))
        return result

    def roles(self, raw: Any, names: set[str]) -> dict[Role, VariableRef]:
        if not isinstance(raw, dict):
            self.problem("roles", raw, "must be a table of role = \"component.variable\"")
            return {}
        result = {}
        for key, value in raw.items():
            if key not in ROLE_KEYS:
                self.problem(f"roles.{key}", value, f"unknown role (roles: {', '.join(ROLE_KEYS)})")
                continue
            ref = self.ref(value, f"roles.{key}", names)
            if ref is not None:
                result[Role.from_key(key)] = ref
        return result


__all__ = ["FormatProblem", "OutputSpec", "PlotSpec", "Scenario", "ScenarioFormatError", "load_scenario", "parse_scenario"]
