"""Command line: ``ehss-fmi <subcommand> ...``.

Each subcommand registers itself with an ``_add_<name>_parser(subparsers)`` function
that sets ``handler`` (``(args) -> int``) as a default; :func:`main` dispatches on it.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import List, Optional

from . import __version__

DEFAULT_FMU_DIR = Path("fmus")


def _build(args: argparse.Namespace) -> int:
    from .fmu.build import BuildError, Model, build_all

    models = None if not args.model else [Model[name.upper()] for name in args.model]
    try:
        paths = build_all(args.out, needs_execution_tool=args.needs_execution_tool,
                          check=args.validate, models=models)
    except BuildError as error:
        print(f"ehss-fmi build: {error}", file=sys.stderr)
        return 1
    for path in paths.values():
        print(path)
    return 0


def _add_build_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "build", help="build the FMUs (EhssPlant, SmcController, PidController, Reference)",
        description="Build the FMI 2.0 co-simulation FMUs, each with its own bundled core.")
    parser.add_argument("--out", type=Path, default=DEFAULT_FMU_DIR,
                        help=f"output directory (default: {DEFAULT_FMU_DIR}/)")
    parser.add_argument("--needs-execution-tool", action=argparse.BooleanOptionalAction,
                        default=False,
                        help="value of the CoSimulation needsExecutionTool flag (default: "
                             "false; the FMU needs a Python runtime, not a tool; see docs/fmus.md)")
    parser.add_argument("--validate", action=argparse.BooleanOptionalAction, default=True,
                        help="validate each FMU with FMPy after building (default: on)")
    parser.add_argument("--model", action="append",
                        choices=["plant", "smc", "pid", "reference"],
                        help="build only this model (repeatable; default: all)")
    parser.set_defaults(handler=_build)


def make_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="ehss-fmi",
        description="Electro-hydraulic servo system with sliding-mode control as FMI units.")
    parser.add_argument("--version", action="version", version=f"ehss-fmi {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    _add_build_parser(subparsers)
    return parser


def main(argv: Optional[List[str]] = None) -> int:
    """Entry point of the ``ehss-fmi`` script; returns the exit code."""
    parser = make_parser()
    args = parser.parse_args(argv)
    handler = getattr(args, "handler", None)
    if handler is None:
        parser.print_help()
        return 2
    return handler(args)


if __name__ == "__main__":
    sys.exit(main())
