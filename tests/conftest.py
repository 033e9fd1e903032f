"""Suite-wide pytest hooks and fixtures.

The session ends with the normal interpreter shutdown: an abort at exit (once caused by
PythonFMU's library, see docs/fmus.md, "Exit") fails the run. Tests that exercise crashes
run their subject in a subprocess and assert on its exit status.
"""

from __future__ import annotations

from cfmus.fixtures import cfmu_kit  # noqa: F401  (the C test FMU kit, tests/cfmus/README.md)
