"""Suite-wide pytest hooks.

PythonFMU 0.7's binary mis-counts references of the Python objects it creates (see
docs/fmus.md, "Error statuses"); the facades compensate, but glibc has still been seen,
rarely, to abort during the interpreter's *finalization* after every test had passed
("corrupted double-linked list", exit 134). That abort is not a test result, so the
session leaves with ``os._exit(<pytest's exit status>)`` once all reporting is done
(this hook runs last). Set EHSS_FMI_FULL_FINALIZATION=1 to run the normal interpreter
shutdown instead, e.g. when hunting that bug. Tests that exercise crashes run their
subject in a subprocess and assert on its exit status.
"""

from __future__ import annotations

import os
import sys

import pytest

from cfmus.fixtures import cfmu_kit  # noqa: F401  (the C test FMU kit, tests/cfmus/README.md)

_STATUS: dict[str, int] = {}


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    _STATUS["exit"] = int(exitstatus)


@pytest.hookimpl(trylast=True)
def pytest_unconfigure(config: pytest.Config) -> None:
    if "exit" in _STATUS and not os.environ.get("EHSS_FMI_FULL_FINALIZATION"):
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(_STATUS["exit"])
