"""Fixtures of the sweep tests: spec files in tmp dirs and one shared Dask cluster."""

from __future__ import annotations

import textwrap
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent


@pytest.fixture
def write_spec(tmp_path: Path):
    """Write a spec (TOML text, dedented) next to an empty base scenario; return its path."""
    (tmp_path / "base.toml").write_text("# stand-in scenario\n")
    (tmp_path / "pid.toml").write_text("# stand-in PID scenario\n")

    def write(text: str, name: str = "spec.toml") -> Path:
        path = tmp_path / name
        path.write_text(textwrap.dedent(text))
        return path

    return write


@pytest.fixture(scope="module")
def client():
    """A LocalCluster of 2 single-threaded worker processes (the machine has 2 cores),
    with this directory on the workers' sys.path so they import ``runners``."""
    from ehss_fmi.sweep.execute import open_client

    with open_client(workers=2, worker_paths=[str(HERE)], quiet=True) as c:
        yield c


@pytest.fixture(scope="module")
def worker_tmp(tmp_path_factory) -> Path:
    """The TMPDIR of the workers of :func:`private_client`."""
    return tmp_path_factory.mktemp("worker_tmp")


@pytest.fixture(scope="module")
def private_client(worker_tmp):
    """As ``client``, with the workers' TMPDIR ``worker_tmp``, so that a test can check
    that the runs left nothing there (FMU extraction folders, isolated FMUs' processes)."""
    from cluster_helpers import cluster_with_tmpdir

    with cluster_with_tmpdir(worker_tmp, worker_paths=[str(HERE)]) as c:
        yield c
