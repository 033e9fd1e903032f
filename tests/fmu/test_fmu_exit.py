"""No abort at exit: 100 FMPy processes that load every FMU (the four FMI 2.0 FMUs from
two unpack folders each, and the FMI 3.0 ones) and hit the rejected-parameter path all exit
normally. Before the native loader reset PythonFMU's static Python state in an exit handler,
such processes aborted at exit with "corrupted double-linked list" (exit 134) in about 1 of
15-30 runs (4 of 60 measured; docs/fmus.md, "Exit"), so 0 of 100 is a real check: with
the bug back, the chance of seeing no abort in 100 runs is 0.1 % at the measured rate of 1
in 15 and 3.4 % at 1 in 30. (200 processes, as `python tests/fmu/exit_check.py --processes 200 DIR` runs by
hand, would bring that below 0.1 % at any rate but take 80-110 s of the suite's 10 minutes
on 2 cores.)"""
from __future__ import annotations

import os

import pytest

from ehss_fmi.fmu import build3
from exit_check import run


@pytest.mark.slow
def test_100_fmpy_processes_exit_normally(fmus, fmu_dir):
    for name, _ in build3.MODELS:
        build3.build_fmu3(name, fmu_dir / "fmi3", check=False)
    abnormal, failures = run(fmu_dir, processes=100, jobs=max(2, os.cpu_count() or 2))
    assert abnormal == 0, failures[:5]
