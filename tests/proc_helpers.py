"""Processes as Linux's ``/proc`` shows them, for the tests that check that no process is
left behind (imported by name from any test folder: ``tests/`` is on ``sys.path``)."""

from __future__ import annotations

import os
import time
from pathlib import Path

ISOLATION_CHILD = "ehss_fmi.master.isolation_child"
"""The module an isolated FMU's process runs (named in its command line)."""


def _state_and_parent(pid: int) -> tuple[str, int] | None:
    """``(state letter, parent pid)`` of a process, None when it does not exist."""
    try:
        with open(f"/proc/{pid}/stat") as handle:
            fields = handle.read().rsplit(")", 1)[1].split()
    except (FileNotFoundError, ProcessLookupError, IndexError):
        return None
    return fields[0], int(fields[1])


def running(pid: int) -> bool:
    """True while ``pid`` exists and is neither a zombie nor dead."""
    found = _state_and_parent(pid)
    return found is not None and found[0] not in ("Z", "X")


def gone(pid: int, deadline: float = 20.0) -> bool:
    """True once ``pid`` no longer runs, polling up to ``deadline`` seconds."""
    end = time.monotonic() + deadline
    while time.monotonic() < end:
        if not running(pid):
            return True
        time.sleep(0.05)
    return not running(pid)


def descendants(pid: int) -> list[int]:
    """The live processes below ``pid`` (children, their children, ...)."""
    parents = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            found = _state_and_parent(int(entry))
            if found is not None and found[0] not in ("Z", "X"):
                parents[int(entry)] = found[1]
    below, frontier = [], {pid}
    while frontier:
        frontier = {child for child, parent in parents.items() if parent in frontier}
        below += sorted(frontier)
    return below


def is_isolation_child(pid: int) -> bool:
    """True when ``pid`` is the process of an isolated FMU."""
    try:
        return ISOLATION_CHILD.encode() in Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return False


def isolation_children(tmpdir: Path) -> list[int]:
    """Live processes of isolated FMUs whose ``TMPDIR`` lies in ``tmpdir`` (an isolated
    FMU's process gets its extraction folder, made in its master's ``TMPDIR``, as its own)."""
    inside = str(Path(tmpdir).resolve()) + os.sep
    found = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit() or not running(int(entry)):
            continue
        try:
            cmdline = Path(f"/proc/{entry}/cmdline").read_bytes().split(b"\0")
            environ = Path(f"/proc/{entry}/environ").read_bytes().split(b"\0")
        except OSError:  # ended meanwhile, or another user's
            continue
        if not any(ISOLATION_CHILD.encode() in arg for arg in cmdline):
            continue
        tmp = next((v[7:].decode(errors="replace") for v in environ if v.startswith(b"TMPDIR=")), "")
        if (tmp + os.sep).startswith(inside):
            found.append(int(entry))
    return found
