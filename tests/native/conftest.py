"""Fixtures for the native-host tests: test FMUs (stock and wrapped), the C host."""
from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

from ehss_fmi.fmu.native import compile_loader_bytes, find_c_compiler, install_native_loader
from native_helpers import HERE, MODELS, Fmu, build_fmu, load_fmu


@pytest.fixture(scope="session")
def compiler() -> list[str]:
    cc = find_c_compiler()
    if cc is None:
        pytest.skip("no C compiler (install gcc) - the loader and the C host cannot be built")
    return cc


@pytest.fixture(scope="session")
def loader_bytes(compiler) -> bytes:
    return compile_loader_bytes(compiler=compiler)


@pytest.fixture(scope="session")
def stock_ramp(tmp_path_factory) -> Fmu:
    return load_fmu(build_fmu(MODELS / "EhssNativeRamp.py", tmp_path_factory.mktemp("stock")))


@pytest.fixture(scope="session")
def wrapped_ramp(tmp_path_factory, stock_ramp, loader_bytes) -> Fmu:
    dest = tmp_path_factory.mktemp("wrapped") / stock_ramp.path.name
    shutil.copy2(stock_ramp.path, dest)
    install_native_loader(dest, loader=loader_bytes)
    return load_fmu(dest)


@pytest.fixture(scope="session")
def wrapped_gain(tmp_path_factory, loader_bytes) -> Fmu:
    path = build_fmu(MODELS / "EhssNativeGain.py", tmp_path_factory.mktemp("gain"))
    install_native_loader(path, loader=loader_bytes)
    return load_fmu(path)


@pytest.fixture(scope="session")
def chost(tmp_path_factory, compiler) -> Path:
    exe = tmp_path_factory.mktemp("chost") / "chost"
    subprocess.run(
        [*compiler, "-O1", "-Wall", "-o", str(exe), str(HERE / "chost.c"), "-ldl"],
        check=True,
        capture_output=True,
        timeout=120,
    )
    # the harness must itself carry no Python
    assert b"libpython" not in subprocess.run(
        ["ldd", str(exe)], capture_output=True, check=True
    ).stdout
    return exe
