"""Layer 4: what a system and an experiment ask of each FMU, against what it declares.

Every refusal names the component, the FMU file and the capability flag of its
``modelDescription.xml`` (docs/master.md, "Capabilities"):

* a binary for this platform (``binaries/linux64`` / ``binaries/x86_64-linux``): an FMU
  without one is refused with the platforms it has;
* ``canHandleVariableCommunicationStepSize``: the variable-step algorithm, and a
  multi-rate component whose last step is shortened, need it;
* ``canGetAndSetFMUState``: the variable-step algorithm (rollback) needs it;
* ``canBeInstantiatedOnlyOncePerProcess``: of two or more components of one such FMU,
  all but the first run isolated, each in a process of its own (:func:`auto_isolated`),
  with a note;
* ``needsExecutionTool``: a warning (the tool must be installed and running);
* FMI 3.0 ``hasEventMode`` / ``mightReturnEarlyFromDoStep``: the master never asks for
  event mode or early return unless a component sets ``event_mode``/``early_return``;
  asking an FMU that lacks them is refused.
"""

from __future__ import annotations

import platform as _platform
import sys
import zipfile
from collections.abc import Callable, Iterable, Sequence
from typing import Any

from .errors import Problem
from .fmi import FmuDescription

def host_platforms() -> tuple[str, str, str]:
    """``(FMI 2.0 directory, FMI 3.0 directory, library suffix)`` of this machine."""
    machine = _platform.machine().lower()
    bits = "64" if sys.maxsize > 2**32 else "32"
    if sys.platform.startswith("linux"):
        os2, os3, suffix = "linux", "linux", ".so"
    elif sys.platform == "darwin":
        os2, os3, suffix = "darwin", "darwin", ".dylib"
    else:
        os2, os3, suffix = "win", "windows", ".dll"
    arch = {"amd64": "x86_64", "x86_64": "x86_64", "arm64": "aarch64", "aarch64": "aarch64"}.get(machine, machine)
    if bits == "32" and arch == "x86_64":
        arch = "x86"
    return f"{os2}{bits}", f"{arch}-{os3}", suffix


def binary_platforms(desc: FmuDescription) -> list[str]:
    """The platform directories under ``binaries/`` that hold the FMU's library
    (``<modelIdentifier>.so/.dll/.dylib``), sorted; ``"sources"`` is added when the FMU
    ships C sources."""
    try:
        with zipfile.ZipFile(desc.path) as z:
            names = z.namelist()
    except (OSError, zipfile.BadZipFile):
        return []
    found = set()
    ident = desc.model_identifier
    for name in names:
        parts = name.split("/")
        if len(parts) == 3 and parts[0] == "binaries" and parts[2].rsplit(".", 1)[0] == ident and "." in parts[2]:
            found.add(parts[1])
        elif len(parts) >= 2 and parts[0] == "sources" and name.endswith(".c"):
            found.add("sources")
    return sorted(found)


def platform_problem(desc: FmuDescription) -> str | None:
    """Why the FMU cannot run on this machine (no binary for it), or None."""
    fmi2_dir, fmi3_dir, suffix = host_platforms()
    wanted = fmi3_dir if desc.fmi_version == 3 else fmi2_dir
    try:
        with zipfile.ZipFile(desc.path) as z:
            if f"binaries/{wanted}/{desc.model_identifier}{suffix}" in z.namelist():
                return None
    except (OSError, zipfile.BadZipFile):
        return None  # reported by the loader
    have = [p for p in binary_platforms(desc) if p != "sources"]
    sources = " (it ships C sources, which ehss-fmi does not compile)" if "sources" in binary_platforms(desc) else ""
    listed = ", ".join(have) if have else "none"
    return (f"{desc.path.name} has no binary for this platform ({wanted}: binaries/{wanted}/"
            f"{desc.model_identifier}{suffix}); its binaries are for: {listed}{sources}")


def _flag(desc: FmuDescription, name: str) -> bool:
    cs = desc.model_description.coSimulation
    return bool(getattr(cs, name, False)) if cs is not None else False


def system_problems(components: Iterable[Any], describe: Callable[[Any], FmuDescription | Exception]
                    ) -> tuple[list[Problem], list[Problem]]:
    """``(errors, warnings)`` about the FMUs' capabilities for a system's components
    (``describe(component)``: its description, or the load error already reported)."""
    components = list(components)
    errors: list[Problem] = []
    warnings: list[Problem] = []
    for comp in components:
        desc = describe(comp)
        if not isinstance(desc, FmuDescription):
            continue
        path = f"components.{comp.name}"
        why = platform_problem(desc)
        if why:
            errors.append(Problem(f"{path}.fmu", why))
        if _flag(desc, "needsExecutionTool"):
            warnings.append(Problem(f"{path}.fmu", f"{desc.path.name} declares needsExecutionTool=\"true\": "
                                    "its tool must be installed (and may have to be running) on this machine"))
        for key, flag, label in (("event_mode", "hasEventMode", "event mode"),
                                 ("early_return", "mightReturnEarlyFromDoStep", "early return")):
            if not getattr(comp, key, False):
                continue
            if desc.fmi_version != 3:
                errors.append(Problem(f"{path}.{key}", f"{label} is an FMI 3.0 feature; {desc.path.name} is FMI {desc.fmi_version}"))
            elif not _flag(desc, flag):
                errors.append(Problem(f"{path}.{key}", f"{label} requested, but {desc.path.name} does not declare {flag}=\"true\""))
    for name, note in auto_isolated(components, describe).items():
        warnings.append(Problem(f"components.{name}", note))
    return errors, warnings


AUTO_ISOLATED = "(isolated automatically)"
"""The end of the problem text of a component isolated automatically: logged as a note
(an expected situation that needs nothing of the user), not as a warning."""


def auto_isolated(components: Iterable[Any], describe: Callable[[Any], FmuDescription | Exception]
                  ) -> dict[str, str]:
    """Components that must run isolated because they share an FMU that declares
    ``canBeInstantiatedOnlyOncePerProcess``: of those not isolated already
    (``component.isolate``), all but the first; each with the note that says so."""
    by_fmu: dict[tuple[str, str], list[Any]] = {}
    for comp in components:
        desc = describe(comp)
        if isinstance(desc, FmuDescription) and _flag(desc, "canBeInstantiatedOnlyOncePerProcess"):
            by_fmu.setdefault((desc.guid, desc.model_identifier), []).append(comp)
    notes: dict[str, str] = {}
    for (_guid, ident), comps in by_fmu.items():
        in_process = [c for c in comps if not getattr(c, "isolate", False)]
        names = ", ".join(c.name for c in comps)
        for comp in in_process[1:]:
            notes[comp.name] = (f"components {names} are instances of one FMU ({ident}), which declares "
                                f"canBeInstantiatedOnlyOncePerProcess=\"true\": {comp.name} runs in a process "
                                f"of its own {AUTO_ISOLATED}")
    return notes


def experiment_problems(components: Sequence[Any], describe: Callable[[Any], FmuDescription | Exception],
                        variable_step: bool, steps: int) -> list[Problem]:
    """What the experiment needs from each FMU: rollback and variable step sizes for the
    variable-step algorithm; a constant step for multi-rate components (their last step
    is shortened when ``steps`` is not a multiple of their step multiple)."""
    problems: list[Problem] = []
    for comp in components:
        desc = describe(comp)
        if not isinstance(desc, FmuDescription):
            continue
        path = f"components.{comp.name}"
        fmu = desc.path.name
        state_flag = "canGetAndSetFMUState" if desc.fmi_version == 3 else "canGetAndSetFMUstate"
        if variable_step:
            if not desc.can_get_set_state:
                problems.append(Problem(path, f"the variable-step algorithm rolls steps back, but {fmu} does not "
                                        f"declare {state_flag}=\"true\": use a fixed-step algorithm"))
            if not desc.can_handle_variable_step:
                problems.append(Problem(path, f"the variable-step algorithm changes the step size, but {fmu} declares "
                                        "canHandleVariableCommunicationStepSize=\"false\": use a fixed-step algorithm"))
        elif comp.step_multiple > 1 and steps % comp.step_multiple and not desc.can_handle_variable_step:
            problems.append(Problem(f"{path}.step_multiple",
                                    f"{comp.step_multiple} does not divide the {steps} steps of the run, so the last step "
                                    f"of {comp.name} would be shorter, but {fmu} declares "
                                    "canHandleVariableCommunicationStepSize=\"false\""))
    return problems
