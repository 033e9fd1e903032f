"""Drive built FMUs through FMPy's low-level FMU2Slave, with the log captured.

Value references are always looked up by name from the model description.
"""

from __future__ import annotations

import ctypes
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Sequence, Tuple

from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (
    FMU2Slave,
    calloc,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
    free,
)
from fmpy.logging import addLoggerProxy

__all__ = ["Extracted", "FMICallException", "Instance", "STATUS"]

STATUS = {"ok": 0, "warning": 1, "discard": 2, "error": 3, "fatal": 4}


@dataclass
class Extracted:
    """An FMU file, its extraction directory and its model description."""

    path: Path
    unzipdir: str
    md: object
    variables: Dict[str, object] = field(default_factory=dict)

    @classmethod
    def of(cls, path: Path, unzipdir: str | None = None) -> "Extracted":
        md = read_model_description(str(path))
        ex = cls(Path(path), unzipdir or extract(str(path)), md)
        ex.variables = {v.name: v for v in md.modelVariables}
        return ex

    def vr(self, name: str) -> int:
        return self.variables[name].valueReference

    def names(self, causality: str) -> List[str]:
        return [v.name for v in self.md.modelVariables if v.causality == causality]


class Instance:
    """One FMU2Slave instance (logging on) whose log messages land in ``messages``."""

    def __init__(self, ex: Extracted, name: str = "instance",
                 messages: List[Tuple[int, str]] | None = None) -> None:
        self.ex = ex
        self.messages: List[Tuple[int, str]] = [] if messages is None else messages
        messages = self.messages

        def log(env, instance, status, category, message):
            messages.append((status, message.decode("utf-8", "replace")))

        self._callbacks = fmi2CallbackFunctions()
        self._log = fmi2CallbackLoggerTYPE(log)
        self._callbacks.logger = self._log
        self._callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        self._callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        addLoggerProxy(ctypes.byref(self._callbacks))
        self.fmu = FMU2Slave(guid=ex.md.guid, unzipDirectory=ex.unzipdir,
                             modelIdentifier=ex.md.coSimulation.modelIdentifier,
                             instanceName=name)
        self.fmu.instantiate(callbacks=self._callbacks, loggingOn=True)
        self.time = 0.0

    def set(self, **values: float) -> None:
        for name, value in values.items():
            var = self.ex.variables[name]
            if var.type in ("Integer", "Enumeration"):
                self.fmu.setInteger([var.valueReference], [int(value)])
            else:
                self.fmu.setReal([var.valueReference], [float(value)])

    def get(self, names: Sequence[str]) -> List[float]:
        out = []
        for name in names:
            var = self.ex.variables[name]
            if var.type in ("Integer", "Enumeration"):
                out.append(self.fmu.getInteger([var.valueReference])[0])
            else:
                out.append(self.fmu.getReal([var.valueReference])[0])
        return out

    def outputs(self) -> List[float]:
        return self.get(self.ex.names("output"))

    def initialize(self, start_time: float = 0.0, **parameters: float) -> None:
        self.fmu.setupExperiment(startTime=start_time)
        self.fmu.enterInitializationMode()
        self.set(**parameters)
        self.fmu.exitInitializationMode()
        self.time = start_time

    def step(self, h: float) -> None:
        self.fmu.doStep(currentCommunicationPoint=self.time, communicationStepSize=h)
        self.time += h

    def free(self) -> None:
        self.fmu.terminate()
        self.fmu.freeInstance()

    def errors(self) -> List[str]:
        return [m for s, m in self.messages if s >= STATUS["error"]]

    def discards(self) -> List[str]:
        return [m for s, m in self.messages if s == STATUS["discard"]]


HERE = Path(__file__).resolve().parent


def run_python(code: str, *args: str, timeout: float = 120.0, extra_path: Sequence[str] = ()):
    """Run ``code`` in a fresh interpreter (this one's executable) with this directory
    (fmu_harness) and ``extra_path`` importable; returns the CompletedProcess."""
    import os
    import subprocess
    import sys

    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(HERE), *extra_path])
    return subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True,
                          timeout=timeout, env=env, cwd=str(HERE))
