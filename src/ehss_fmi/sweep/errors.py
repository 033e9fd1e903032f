"""Exception classes of ``ehss_fmi.sweep``."""

from __future__ import annotations

from pathlib import Path


class SweepError(Exception):
    """Base class of every error raised by ``ehss_fmi.sweep``."""


class SweepSpecError(SweepError, ValueError):
    """A sweep specification that cannot be used.

    Attributes:
        file: the spec file (or ``"<string>"`` for specs parsed from text).
        key: the key path of the offending item, e.g. ``grid."plant.m".linspace``.
        value: the offending value (``None`` when a key is missing).
        reason: what is wrong with it.
    """

    def __init__(self, file: str | Path, key: str, value: object, reason: str) -> None:
        self.file = str(file)
        self.key = key
        self.value = value
        self.reason = reason
        # a key that is the value (a parameter name of grid."plant.mm") is not shown twice
        shown = key if isinstance(value, str) and key.endswith(f'"{value}"') else f"{key} = {value!r}"
        super().__init__(f"{self.file}: {shown}: {reason}")


class StoreError(SweepError):
    """The results store cannot be used (e.g. written by a different spec)."""


class RunFailed(SweepError):
    """Raised by a runner for a run that did not produce usable metrics."""


class DivergenceError(RunFailed):
    """A run whose signals or metrics are not finite (the simulation diverged)."""
