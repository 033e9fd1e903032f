"""Session-scoped pytest fixture for the C test FMU kit (imported by tests/conftest.py)."""

from __future__ import annotations

import pytest

from .kit import Kit, compiler


@pytest.fixture(scope="session")
def cfmu_kit(tmp_path_factory) -> Kit:
    """Builds C test FMUs on demand, once per distinct build per session:
    ``cfmu_kit.feedthrough(3)``, ``cfmu_kit.fast(2)``, ``cfmu_kit.units(2, units={...})``,
    ``cfmu_kit.build(model, capabilities=Capabilities(...), rename=..., platforms=...)``."""
    if compiler() is None:
        pytest.skip("no C compiler (install gcc): the C test FMU kit cannot be built")
    return Kit(tmp_path_factory.mktemp("cfmus"))
