"""The one rule for names that become file or folder names.

Scenario names (``out/<scenario name>/``), plot names (``figures/<plot>.png``), sweep and
variant names (``out/sweeps/<sweep name>/``) and component names (FMU extraction
folders, SSP resources) must be usable as a single path component everywhere: ASCII
letters, digits, ``_``, ``-`` and ``.``, starting with a letter, digit or ``_`` (so never
``.``, ``..``, a hidden or option-like name, a separator or a drive), at most
:data:`MAX_LENGTH` characters. Standard library only.
"""

from __future__ import annotations

import re

MAX_LENGTH = 100
RULE = "use letters, digits, '_', '-', '.' (starting with a letter, digit or '_')"
_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]*")


def name_problem(name: object) -> str | None:
    """Why ``name`` cannot be used as a file name, or None when it can."""
    if not isinstance(name, str) or not name:
        return "must be a non-empty string"
    if len(name) > MAX_LENGTH:
        return f"longer than {MAX_LENGTH} characters"
    if not _NAME.fullmatch(name):
        return f"not usable as a file name: {RULE}"
    return None


def is_path_name(name: object) -> bool:
    """True when ``name`` follows the rule."""
    return name_problem(name) is None


class UnsafeNameError(ValueError):
    """A name that cannot be used as a file name (raised by :func:`check_name`)."""


def check_name(name: object, what: str) -> str:
    """Return ``name`` if it follows the rule, else raise :class:`UnsafeNameError` naming ``what``."""
    problem = name_problem(name)
    if problem is not None:
        raise UnsafeNameError(f"{what} = {name!r}: {problem}")
    return name  # type: ignore[return-value]
