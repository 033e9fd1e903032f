"""Regenerate the commands and outputs the docs show: ``python docs/examples/regenerate.py``.

Each example below is a shell command run in a fresh work folder (a copy of
``scenarios/``, the FMUs in ``fmus/``, and the files the example writes first, e.g. a
``bad.toml`` made from a shipped scenario by one edit). Its transcript (``$ command``,
then what it printed, stdout and stderr as on a terminal without progress bars) is
written to ``docs/examples/<name>.txt``, and every block of the docs that starts after a
marker line ``<!-- example: NAME [NAME ...] -->`` is replaced by those transcripts.

    python docs/examples/regenerate.py                 # every example
    python docs/examples/regenerate.py error-step info # some
    python docs/examples/regenerate.py --quick         # only the quick ones
    python docs/examples/regenerate.py --check         # compare, write nothing (exit 1 if stale)
    python docs/examples/regenerate.py --docs-only     # only put the stored transcripts in the docs

``tests/run/test_docs_examples.py`` checks that every marked block equals its
transcripts and re-runs the quick examples, comparing them with :func:`normalise`
(timings, dates, process ids and hashes masked). FMUs: ``--fmus DIR`` (default:
``fmus/``, built by ``ehss-fmi build`` when missing).
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

ROOT = Path(__file__).resolve().parents[2]
HERE = Path(__file__).resolve().parent
DOCS = (ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")))
MARKER = re.compile(r"^(<!-- example: ([\w\- ]+) -->\n```[a-z]*\n)(.*?)(^```$)", re.M | re.S)
STEP = "scenarios/paper_step_200kg.toml"


def _edited(replacements: Sequence[tuple[str, str]], source: str = STEP,
            name: str = "bad.toml") -> Callable[[Path], None]:
    """Setup: ``name`` = the shipped ``source`` with each (old, new) replaced once, its
    FMU paths pointing at the work folder's ``fmus/``."""
    def write(work: Path) -> None:
        text = (work / source).read_text(encoding="utf-8").replace('"../fmus/', '"fmus/')
        for old, new in replacements:
            if old not in text:
                raise SystemExit(f"regenerate: {source} has no {old!r} (example setup)")
            text = text.replace(old, new, 1)
        (work / name).write_text(text, encoding="utf-8")
    return write


@dataclass(frozen=True)
class Example:
    """One shown command: ``commands`` run in order in the work folder after ``setup``."""

    name: str
    commands: tuple[str, ...]
    setup: Callable[[Path], None] | None = None
    quick: bool = True
    """Re-run by the test (a few seconds at most)."""
    lines: int | None = None
    """Show only the first lines of the output (then ``...``)."""
    env: dict = field(default_factory=dict)


EXAMPLES = (
    Example("help", ("ehss-fmi --help",)),
    Example("error-step", ("ehss-fmi run bad.toml",),
            _edited([("communication_step = 1e-4", "communication_step = -1e-4")])),
    Example("error-connection", ("ehss-fmi run bad.toml",),
            _edited([('target = "controller.P_L"', 'target = "controller.P_X"')])),
    Example("error-key", ("ehss-fmi run bad.toml",), _edited([("stop = 1.5", "stpo = 1.5")])),
    Example("error-missing", ("ehss-fmi run scenarios/paper_step_200.toml",)),
    Example("error-fmu", ("ehss-fmi run bad.toml",), _edited([("m = 200.0", "m = -1.0")])),
    Example("error-roles", ("ehss-fmi run bad.toml", "ehss-fmi run bad2.toml", "ehss-fmi run bad3.toml"),
            lambda work: (_edited([('position = "plant.x"', 'position = "plant.xx"')])(work),
                          _edited([('y = ["plant.x", "reference.x_ref"]', 'y = ["plant.x", "reference.x_rf"]')],
                                  name="bad2.toml")(work),
                          _edited([('load_pressure = "plant.P_L"', 'load_pressure = "plant.x"')],
                                  name="bad3.toml")(work))),
    Example("export-error", ("ehss-fmi export-ssp bad.toml -o bad.ssp", "ls bad.ssp"),
            _edited([("m = 200.0", "m = -1.0")])),
    Example("info", ("ehss-fmi info fmus/EhssPlant.fmu",), lines=16),
    Example("run", (f"ehss-fmi run {STEP}",), quick=False),
    Example("run-ssp", (f"ehss-fmi export-ssp {STEP} -o paper_step_200kg.ssp --stop 0.05",
                        "ehss-fmi run paper_step_200kg.ssp --out out_ssp"), quick=False),
    Example("reproduce", ("ehss-fmi reproduce --out out/reproduce",), quick=False),
    Example("vendor", ("python examples/vendor_controller/run_example.py",
                       "ehss-fmi info examples/vendor_controller/build/VendorServoAmp.fmu",
                       "ehss-fmi run examples/vendor_controller/vendor_step_200kg.toml"), quick=False),
)
BY_NAME = {e.name: e for e in EXAMPLES}

_VOLATILE = (
    (re.compile(r"in \d+\.\d+ s"), "in <seconds> s"),
    (re.compile(r"\d{4}-\d\d-\d\d \d\d:\d\d(:\d\d)? UTC"), "<date>"),
    (re.compile(r"\bpid \d+"), "pid <pid>"),
    (re.compile(r"\{?[0-9a-f]{8}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{12}\}?"), "<guid>"),
    (re.compile(r"\b[0-9a-f]{12,64}\b"), "<hash>"),
)


def normalise(text: str) -> str:
    """``text`` with what changes from run to run masked (wall times, dates, pids, guids,
    hashes): what the test compares."""
    for pattern, mask in _VOLATILE:
        text = pattern.sub(mask, text)
    return text


def prepare(work: Path, fmus: Path) -> None:
    """The work folder: ``scenarios/`` and ``examples/`` copied, the FMUs into ``fmus/``."""
    shutil.copytree(ROOT / "scenarios", work / "scenarios")
    shutil.copytree(ROOT / "examples", work / "examples",
                    ignore=shutil.ignore_patterns("build", "__pycache__", "*.fmu"))
    shutil.copytree(fmus, work / "fmus", ignore=shutil.ignore_patterns("*.lock", ".*"))


def transcript(example: Example, fmus: Path) -> str:
    """Run ``example`` in a fresh work folder; its transcript as the docs show it."""
    with tempfile.TemporaryDirectory(prefix="ehss-doc-") as tmp:
        work = Path(tmp)
        prepare(work, fmus)
        if example.setup is not None:
            example.setup(work)
        env = {**os.environ, "TQDM_DISABLE": "1", "COLUMNS": "100", **example.env}
        env.pop("EHSS_FMI_DEBUG", None)
        bin_dir = str(Path(sys.executable).parent)
        env["PATH"] = bin_dir + os.pathsep + env.get("PATH", "")
        parts = []
        for command in example.commands:
            done = subprocess.run(command, shell=True, cwd=work, env=env, text=True,
                                  stdout=subprocess.PIPE, stderr=subprocess.STDOUT, timeout=600)
            output = done.stdout.replace(str(work.resolve()) + "/", "").replace(str(work) + "/", "")
            output = output.replace(str(work.resolve()), ".").replace(str(work), ".")
            lines = output.rstrip("\n").splitlines()
            if example.lines is not None and len(lines) > example.lines:
                lines = lines[: example.lines] + ["..."]
            parts.append("\n".join([f"$ {command}", *lines]))
        return "\n".join(parts) + "\n"


def stored(name: str) -> str:
    """The transcript of example ``name`` as last regenerated."""
    return (HERE / f"{name}.txt").read_text(encoding="utf-8")


def marked_blocks(text: str) -> list[tuple[tuple[str, ...], str]]:
    """Each ``<!-- example: NAMES -->`` block of a doc: (names, the block's text)."""
    return [(tuple(m.group(2).split()), m.group(3)) for m in MARKER.finditer(text)]


def update_docs() -> list[Path]:
    """Replace every marked block of the docs by its stored transcripts; the docs changed."""
    changed = []
    for doc in DOCS:
        text = doc.read_text(encoding="utf-8")
        new = MARKER.sub(lambda m: m.group(1) + "".join(stored(n) for n in m.group(2).split())
                         + m.group(4), text)
        if new != text:
            doc.write_text(new, encoding="utf-8")
            changed.append(doc)
    return changed


def fmu_folder(given: Path | None) -> Path:
    """The FMUs to copy: ``given``, else ``fmus/`` (built first when it lacks one)."""
    folder = given if given is not None else ROOT / "fmus"
    needed = ("EhssPlant", "SmcController", "PidController", "Reference")
    if given is None and not all((folder / f"{n}.fmu").is_file() for n in needed):
        subprocess.run(["ehss-fmi", "build", "--out", str(folder)], check=True, cwd=ROOT)
    return folder


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("names", nargs="*", help=f"examples (default: all of {', '.join(BY_NAME)})")
    parser.add_argument("--quick", action="store_true", help="only the quick examples")
    parser.add_argument("--check", action="store_true",
                        help="compare with the stored transcripts (masked), write nothing")
    parser.add_argument("--fmus", type=Path, default=None, help="FMU folder (default: fmus/)")
    parser.add_argument("--docs-only", action="store_true",
                        help="run nothing: put the stored transcripts into the docs' blocks")
    args = parser.parse_args(argv)
    if args.docs_only:
        for doc in update_docs():
            print(f"updated {doc.relative_to(ROOT)}")
        return 0
    unknown = [n for n in args.names if n not in BY_NAME]
    if unknown:
        parser.error(f"unknown example(s) {', '.join(unknown)} (known: {', '.join(BY_NAME)})")
    chosen = [BY_NAME[n] for n in args.names] if args.names else list(EXAMPLES)
    chosen = [e for e in chosen if e.quick or not args.quick]
    fmus = fmu_folder(args.fmus)
    stale = 0
    for example in chosen:
        text = transcript(example, fmus)
        if args.check:
            same = normalise(text) == normalise(stored(example.name))
            stale += not same
            print(f"{'same ' if same else 'STALE'} {example.name}")
        else:
            (HERE / f"{example.name}.txt").write_text(text, encoding="utf-8")
            print(f"wrote docs/examples/{example.name}.txt")
    if not args.check:
        for doc in update_docs():
            print(f"updated {doc.relative_to(ROOT)}")
    return 1 if stale else 0


if __name__ == "__main__":
    sys.exit(main())
