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
MARKER = re.compile(r"^(([ \t]*)<!-- example: ([\w\- ]+) -->\n\2```[a-z]*\n)(.*?)(^\2```$)", re.M | re.S)
"""A block the script writes: the marker line, then a fenced block (indented as the marker
is, e.g. in a list item)."""
NOT_REGENERATED = re.compile(r"^[ \t]*<!-- not regenerated: (\S[^>]*\S) -->$")
"""The line before a block of shown commands that no example produces, with the reason
(e.g. a benchmark's numbers, a fault of the C kit's FMUs, a Ctrl-C at a terminal)."""
FENCE = re.compile(r"^([ \t]*)```")
STEP = "scenarios/paper_step_200kg.toml"
PID = "scenarios/paper_step_200kg_pid.toml"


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


def _write(name: str, data: str | bytes) -> Callable[[Path], None]:
    """Setup: the file ``name`` (folders made) with ``data``."""
    def write(work: Path) -> None:
        (work / name).parent.mkdir(parents=True, exist_ok=True)
        if isinstance(data, bytes):
            (work / name).write_bytes(data)
        else:
            (work / name).write_text(data, encoding="utf-8")
    return write


def _hidden(command: str) -> Callable[[Path], None]:
    """Setup: ``command`` run in the work folder, not shown (e.g. the earlier run an
    example needs); it must succeed."""
    def run(work: Path) -> None:
        done = subprocess.run(command, shell=True, cwd=work, env=_environment({}), text=True,
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, timeout=600)
        if done.returncode != 0:
            raise SystemExit(f"regenerate: setup {command!r} failed:\n{done.stdout}")
    return run


def _steps(*steps: Callable[[Path], None]) -> Callable[[Path], None]:
    """Setup: each of ``steps`` in order."""
    def run(work: Path) -> None:
        for step in steps:
            step(work)
    return run


def _zero_bomb(work: Path) -> None:
    """Setup: ``Vendor.fmu``, the project's plant plus an entry of 1 GiB of zeros (1.3 MB
    compressed): what the archive limits refuse before extracting."""
    import zipfile

    shutil.copy(work / "fmus" / "EhssPlant.fmu", work / "Vendor.fmu")
    with zipfile.ZipFile(work / "Vendor.fmu", "a", zipfile.ZIP_DEFLATED) as archive:
        with archive.open("resources/zeros.bin", "w", force_zip64=True) as entry:
            block = bytes(1 << 20)
            for _ in range(1024):
                entry.write(block)


def _edit_row_status(store: str, status: str) -> Callable[[Path], None]:
    """Setup: the second row of a sweep's ``store`` with ``status`` instead of its own."""
    def edit(work: Path) -> None:
        lines = (work / store).read_text(encoding="utf-8").splitlines(True)
        header = lines[0].rstrip("\n").split(",")
        cells = lines[2].rstrip("\n").split(",")
        cells[header.index("status")] = status
        lines[2] = ",".join(cells) + "\n"
        (work / store).write_text("".join(lines), encoding="utf-8")
    return edit


def _foreign_annotation(archive: str) -> Callable[[Path], None]:
    """Setup: the first component of the SSP ``archive`` given an annotation of a tool
    that ehss-fmi does not know (a layout), as other tools' archives carry."""
    def edit(work: Path) -> None:
        import zipfile

        path = work / archive
        with zipfile.ZipFile(path) as old:
            entries = {info.filename: old.read(info) for info in old.infolist()}
        ssd = entries["SystemStructure.ssd"].decode("utf-8")
        annotation = ('  <ssd:Annotations><ssc:Annotation type="com.example.layout"><ex:Layout '
                      'xmlns:ex="urn:example:layout" color="blue"/></ssc:Annotation></ssd:Annotations>\n'
                      "      </ssd:Component>")
        entries["SystemStructure.ssd"] = ssd.replace("</ssd:Component>", annotation, 1).encode("utf-8")
        with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as new:
            for name, data in entries.items():
                new.writestr(name, data)
    return edit


SWEEP = "scenarios/sweeps/mass_smoke.toml"
_SWEEP_BASE = ('base = "../paper_step_200kg.toml"', 'base = "scenarios/paper_step_200kg.toml"')


@dataclass(frozen=True)
class Example:
    """One shown command: ``commands`` run in order in the work folder after ``setup``,
    in one shell (a background job of one command may still run during the next)."""

    name: str
    commands: tuple[str, ...]
    setup: Callable[[Path], None] | None = None
    quick: bool = True
    """Re-run by the test (a few seconds at most)."""
    lines: int | None = None
    """Show only the first lines of the output (then ``...``)."""
    env: dict = field(default_factory=dict)
    warns: bool = False
    """Shows a warning on purpose (the shipped scenarios print none)."""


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
    # docs/faults.md
    Example("faults-input", ("ehss-fmi run latin1.toml", "ehss-fmi run loop.toml",
                             "ehss-fmi sweep s.toml --out sw --resume --quiet"),
            _steps(lambda work: (work / "latin1.toml").write_bytes(
                       (work / STEP).read_text(encoding="utf-8").replace('"../fmus/', '"fmus/')
                       .replace("description = \"Paper", "description = \"Müller's paper", 1).encode("latin-1")),
                   _edited([('fmu = "fmus/EhssPlant.fmu"', 'fmu = "loop.fmu"')], name="loop.toml"),
                   lambda work: (work / "loop.fmu").symlink_to("loop.fmu"),
                   _edited([_SWEEP_BASE], source=SWEEP, name="s.toml"),
                   _write("sw/results.csv", b"x\x9c\xcbH\xcd\xc9\xc9\x07\x00"))),  # zlib, not text
    Example("faults-publish", ("ehss-fmi run step.toml --out out --quiet           # out: an earlier run plus notes.md",
                               f"ehss-fmi export-ssp {STEP} -o {STEP}"),
            _steps(_edited([], name="step.toml"), _hidden("ehss-fmi run step.toml --out out --quiet --stop 0.01"),
                   _write("out/notes.md", "my notes\n")), quick=False),
    Example("faults-lock", (f"ehss-fmi run {STEP} --out out/doc/a --quiet & sleep 3",
                            f"ehss-fmi run {STEP} --out out/doc/a --quiet", "wait",
                            "ehss-fmi run step.toml --out mine --quiet"),
            _steps(_edited([], name="step.toml"), _write("mine/data.txt", "mine\n")), quick=False),
    Example("faults-lock-link", ("ln -s victim .out.lock", f"ehss-fmi run {STEP} --out out --quiet")),
    Example("faults-sweep-typo", ("ehss-fmi sweep typo.toml --dry-run",),
            _edited([_SWEEP_BASE, ('"plant.m" = {', '"plant.mm" = {')], source=SWEEP, name="typo.toml")),
    Example("faults-archive-limit", ("ehss-fmi info Vendor.fmu          # 1 GiB of zeros in a 1.3 MB FMU",),
            _zero_bomb, quick=False),
    Example("faults-sweep-big", ("ehss-fmi sweep big.toml --dry-run",),
            _edited([_SWEEP_BASE, ('"plant.m" = { values = [20.0, 135.0, 250.0] }',
                                   '"plant.m" = { linspace = [20.0, 250.0, 100000000000] }')],
                    source=SWEEP, name="big.toml")),
    Example("faults-names", ("ehss-fmi run plot.toml",),
            _edited([('name = "position"', 'name = "../../x"')], name="plot.toml")),
    Example("faults-quiet-warning", ("ehss-fmi run layout.ssp --quiet        # another tool's annotation in the archive",),
            _steps(_hidden(f"ehss-fmi export-ssp {STEP} -o layout.ssp --stop 0.01"),
                   _foreign_annotation("layout.ssp")), warns=True),
    # docs/master.md
    Example("master-limits", ("ehss-fmi run long_pid.toml --out out/long --quiet",
                              "ehss-fmi run tiny_step.toml --quiet"),
            _steps(_edited([("stop = 1.5", "stop = 1e5")], source=PID, name="long_pid.toml"),
                   _edited([("communication_step = 1e-4", "communication_step = 5e-324")], source=PID,
                           name="tiny_step.toml")), quick=False),
    Example("master-pid", (f"ehss-fmi run {PID}",), quick=False),
    # docs/interop.md
    Example("interop-export", (f"ehss-fmi export-ssp {STEP} -o paper_step_200kg.ssp --stop 0.05",
                               "unzip -l paper_step_200kg.ssp"), quick=False),
    # docs/fmus.md
    Example("fmus-enum", ("ehss-fmi info fmus/Reference.fmu | grep -A1 '^  profile'",)),
    # docs/sweeps.md
    Example("sweeps-first", ("ehss-fmi sweep scenarios/sweeps/mass_grid_smc_pid.toml --max-runs 2 --workers 1",),
            quick=False),
    Example("sweeps-store", ("ehss-fmi sweep spec.toml --out sw --resume --quiet    # a row's status edited by hand",
                             "ehss-fmi sweep other.toml --out sw --resume --quiet   # same columns, another seed",
                             "ehss-fmi sweep spec.toml --out out/run1 --quiet"),
            _steps(_edited([_SWEEP_BASE], source=SWEEP, name="spec.toml"),
                   _edited([_SWEEP_BASE, ("seed = 1", "seed = 2")], source=SWEEP, name="other.toml"),
                   _hidden("ehss-fmi sweep spec.toml --out sw --quiet --no-figures --max-runs 2 --workers 1"),
                   _edit_row_status("sw/results.csv", "weird"),
                   _hidden(f"ehss-fmi run {STEP} --out out/run1 --quiet --stop 0.01")), quick=False),
)
BY_NAME = {e.name: e for e in EXAMPLES}

_VOLATILE = (
    (re.compile(r"in \d+\.\d+ s"), "in <seconds> s"),
    (re.compile(r"\d{4}-\d\d-\d\d \d\d:\d\d(:\d\d)? UTC"), "<date>"),
    (re.compile(r"\bpid \d+"), "pid <pid>"),
    (re.compile(r"\d+(\.\d+)? [KMGT]iB free"), "<size> free"),  # the disk's free space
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


def _environment(extra: dict) -> dict:
    """The commands' environment: no progress bars, 100 columns, this Python's scripts first."""
    env = {**os.environ, "TQDM_DISABLE": "1", "COLUMNS": "100", **extra}
    env.pop("EHSS_FMI_DEBUG", None)
    env["PATH"] = str(Path(sys.executable).parent) + os.pathsep + env.get("PATH", "")
    return env


_SEPARATOR = "@@ehss-fmi-doc-command@@"


def transcript(example: Example, fmus: Path) -> str:
    """Run ``example`` in a fresh work folder; its transcript as the docs show it."""
    with tempfile.TemporaryDirectory(prefix="ehss-doc-") as tmp:
        work = Path(tmp)
        prepare(work, fmus)
        if example.setup is not None:
            example.setup(work)
        # one shell for all commands, each announced by a separator line on stdout
        script = "".join(f"echo {_SEPARATOR}\n{command}\n" for command in example.commands) + "wait\n"
        done = subprocess.run(["bash", "-c", script], cwd=work, env=_environment(example.env), text=True,
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, timeout=600)
        output = done.stdout.replace(str(work.resolve()) + "/", "").replace(str(work) + "/", "")
        output = output.replace(str(work.resolve()), ".").replace(str(work), ".")
        outputs = output.split(_SEPARATOR + "\n")[1:]
        if len(outputs) != len(example.commands):
            raise SystemExit(f"regenerate: {example.name}: {len(outputs)} of {len(example.commands)} "
                             f"commands ran:\n{output}")
        parts = []
        for command, text in zip(example.commands, outputs):
            lines = text.rstrip("\n").splitlines()
            if example.lines is not None and len(lines) > example.lines:
                lines = lines[: example.lines] + ["..."]
            parts.append("\n".join([f"$ {command}", *lines]))
        return "\n".join(parts) + "\n"


def stored(name: str) -> str:
    """The transcript of example ``name`` as last regenerated."""
    return (HERE / f"{name}.txt").read_text(encoding="utf-8")


def _indent(text: str, prefix: str) -> str:
    return "".join(prefix + line if line.strip() else line for line in text.splitlines(True))


def _dedent(text: str, prefix: str) -> str:
    return "".join(line[len(prefix):] if line.startswith(prefix) else line
                   for line in text.splitlines(True))


def marked_blocks(text: str) -> list[tuple[tuple[str, ...], str]]:
    """Each ``<!-- example: NAMES -->`` block of a doc: (names, the block's text without
    the marker's indentation)."""
    return [(tuple(m.group(3).split()), _dedent(m.group(4), m.group(2))) for m in MARKER.finditer(text)]


@dataclass(frozen=True)
class CommandBlock:
    """A fenced block of a doc with at least one shown command (a line ``$ ...``)."""

    line: int
    """Its opening fence's line number (1-based)."""
    before: str
    """The line before the fence (a marker, if any)."""
    commands: tuple[str, ...]


def command_blocks(text: str) -> list[CommandBlock]:
    """Every fenced block of ``text`` that shows a command (``$ ...``, at any indentation)."""
    lines, found, i = text.splitlines(), [], 0
    while i < len(lines):
        opening = FENCE.match(lines[i])
        if opening is None:
            i += 1
            continue
        end = next((j for j in range(i + 1, len(lines))
                    if lines[j].startswith(opening.group(1) + "```")), len(lines))
        commands = tuple(line.strip()[2:] for line in lines[i + 1:end] if line.lstrip().startswith("$ "))
        if commands:
            found.append(CommandBlock(i + 1, lines[i - 1] if i else "", commands))
        i = end + 1
    return found


def unaccounted_blocks(text: str) -> list[CommandBlock]:
    """The blocks of shown commands that neither a marker ``<!-- example: ... -->`` (made
    by this script) nor ``<!-- not regenerated: REASON -->`` precedes."""
    return [b for b in command_blocks(text)
            if not (b.before.lstrip().startswith("<!-- example:") or NOT_REGENERATED.match(b.before))]


def update_docs() -> list[Path]:
    """Replace every marked block of the docs by its stored transcripts; the docs changed."""
    changed = []
    for doc in DOCS:
        text = doc.read_text(encoding="utf-8")
        new = MARKER.sub(lambda m: m.group(1) + _indent("".join(stored(n) for n in m.group(3).split()),
                                                        m.group(2)) + m.group(5), text)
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
