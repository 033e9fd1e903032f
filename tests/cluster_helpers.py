"""A Dask cluster for tests whose workers have a TMPDIR of their own (imported by name
from any test folder: ``tests/`` is on ``sys.path``)."""

from __future__ import annotations

import os
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator, Sequence


@contextmanager
def cluster_with_tmpdir(tmpdir: Path, workers: int = 2, worker_paths: Sequence[str] = ()) -> Iterator[object]:
    """``ehss_fmi.sweep.execute.open_client`` (embedded cluster, quiet) whose worker
    processes get ``TMPDIR=tmpdir``, so that a test can check that runs left nothing
    there; this process's TMPDIR is changed only while the workers start."""
    from ehss_fmi.sweep.execute import open_client

    saved = os.environ.get("TMPDIR")
    os.environ["TMPDIR"] = str(tmpdir)  # inherited by the worker processes
    try:
        clients = open_client(workers=workers, worker_paths=list(worker_paths), quiet=True)
        client = clients.__enter__()
    finally:
        if saved is None:
            os.environ.pop("TMPDIR")
        else:
            os.environ["TMPDIR"] = saved
    try:
        yield client
    finally:
        clients.__exit__(None, None, None)
