"""Fixtures of the sweep tests: spec files in tmp dirs and one shared Dask cluster."""

from __future__ import annotations

import contextlib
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


class _Cluster:
    """One shared LocalCluster of 2 single-threaded worker processes (the machine has 2
    cores), with this directory on the workers' sys.path so they import ``runners``.

    A test that kills workers leaves the nannies to restart them; :meth:`healthy` waits
    for both and, when they do not come back (a restart can fail on a loaded machine),
    opens a new cluster, so one broken cluster fails one test and not every later one
    (each then waited the sweep's 180 s workerless limit)."""

    WORKERS = 2
    RESTART_WAIT_S = 60

    def __init__(self) -> None:
        self._stack: contextlib.ExitStack | None = None
        self.client = None

    def open(self):
        from ehss_fmi.sweep.execute import open_client

        self.close()
        self._stack = contextlib.ExitStack()
        self.client = self._stack.enter_context(
            open_client(workers=self.WORKERS, worker_paths=[str(HERE)], quiet=True))
        return self.client

    def healthy(self):
        from distributed.exceptions import WorkerStartTimeoutError

        if self.client is None:
            return self.open()
        try:
            self.client.wait_for_workers(self.WORKERS, timeout=self.RESTART_WAIT_S)
        except (WorkerStartTimeoutError, TimeoutError, OSError):
            return self.open()
        return self.client

    def close(self) -> None:
        if self._stack is not None:
            self._stack.close()
        self._stack, self.client = None, None


@pytest.fixture(scope="module")
def _cluster():
    cluster = _Cluster()
    try:
        yield cluster
    finally:
        cluster.close()


@pytest.fixture
def client(_cluster):
    """The module's Dask client, with both workers running (see :class:`_Cluster`)."""
    return _cluster.healthy()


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
