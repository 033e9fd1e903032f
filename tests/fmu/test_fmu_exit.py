"""No abort at exit: 200 FMPy processes that load every FMU (the four FMI 2.0 FMUs from
two unpack folders each, and the FMI 3.0 ones) and hit the rejected-parameter path all exit
normally. Before the native loader reset PythonFMU's static Python state in an exit handler,
such processes aborted at exit with "corrupted double-linked list" (exit 134) in about 1 of
15-30 runs (docs/fmus.md, "Exit"), so 0 of 200 is a real check: with that rate the chance of
seeing no abort in 200 runs is below 1e-3."""
from __future__ import annotations

import os

import pytest

from ehss_fmi.fmu import build3
from exit_check import run


@pytest.mark.slow
def test_200_fmpy_processes_exit_normally(fmus, fmu_dir):
    for name, _ in build3.MODELS:
        build3.build_fmu3(name, fmu_dir / "fmi3", check=False)
    abnormal, failures = run(fmu_dir, processes=200, jobs=max(2, os.cpu_count() or 2))
    assert abnormal == 0, failures[:5]
