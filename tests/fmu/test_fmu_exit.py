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

import ctypes
import faulthandler
import os

import pytest

from ehss_fmi.fmu import build3
from ehss_fmi.fmu.build import Model
from exit_check import run
from fmu_harness import Instance


@pytest.mark.slow
def test_100_fmpy_processes_exit_normally(fmus, fmu_dir):
    for name, _ in build3.MODELS:
        build3.build_fmu3(name, fmu_dir / "fmi3", check=False)
    abnormal, failures = run(fmu_dir, processes=100, jobs=max(2, os.cpu_count() or 2))
    assert abnormal == 0, failures[:5]


def test_a_process_forked_after_the_fmu_was_loaded_keeps_its_exit_status(extracted):
    """PythonFMU's library keeps its Python state (PyState) with a worker thread, whose
    destructor joins it. A process forked after the library was loaded (a supervised
    child, a sweep run's child) has no such thread; when it called exit(7), as a vendor
    FMU may, that destructor ran among the exit handlers it inherited and the process died
    by SIGSEGV, not with status 7: every time with the four project libraries loaded (with
    one, the join of the missing thread happened to return). That made
    tests/cfmus/test_faulty.py::test_each_fault_happens_in_its_phase[EXIT-*] depend on
    whether earlier tests had loaded project FMUs into pytest. The loader's exit handler
    ends such a process with exit()'s status (docs/fmus.md, "Exit")."""
    for model in Model:  # each library with its own state and thread
        Instance(extracted[model]).fmu.freeInstance()
    pid = os.fork()
    if pid == 0:  # the child: never return into pytest
        faulthandler.disable()
        ctypes.CDLL(None).exit(7)
        os._exit(99)  # not reached
    _, status = os.waitpid(pid, 0)
    assert os.WIFEXITED(status) and os.WEXITSTATUS(status) == 7, status
