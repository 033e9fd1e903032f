"""A Dask cluster for tests whose workers have a TMPDIR of their own (imported by name
from any test folder: ``tests/`` is on ``sys.path``)."""

from __future__ import annotations

from contextlib import contextmanager
from pathlib import Path
from typing import Iterator, Sequence


@contextmanager
def cluster_with_tmpdir(tmpdir: Path, workers: int = 2, worker_paths: Sequence[str] = ()) -> Iterator[object]:
    """``ehss_fmi.sweep.execute.open_client`` (embedded cluster, quiet) whose worker
    processes get ``TMPDIR=tmpdir`` (``worker_env``: set by their nannies, also in a
    worker restarted), so that a test can check that the runs left nothing there; this
    process's environment is left alone."""
    from ehss_fmi.sweep.execute import open_client

    with open_client(workers=workers, worker_paths=list(worker_paths), quiet=True,
                     worker_env={"TMPDIR": str(tmpdir)}) as client:
        yield client
