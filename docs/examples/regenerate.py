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
CLI_OUTPUT = re.compile(r"^[ \t]*ehss-fmi( [\w-]+)?: ")
"""A line the CLI prints (``ehss-fmi run: error: ...``, ``ehss-fmi: WARNING: ...``): a
block of such lines is a transcript too, even without its command."""
STEP = "scenarios/paper_step_200kg.toml"
PID = "scenarios/paper_step_200kg_pid.toml"
VENDOR = "examples/vendor_controller/vendor_step_200kg.toml"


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


def _kit(fmu_name: str, make: Callable) -> Callable[[Path], None]:
    """Setup: ``fmu_name``.fmu built by the project's C kit (tests/cfmus/kit.py, gcc
    against FMPy's FMI headers); ``make(kit)`` gives the model and ``build_fmu``'s options."""
    def build(work: Path) -> None:
        sys.path.insert(0, str(ROOT / "tests"))
        try:
            from cfmus import kit
        finally:
            sys.path.remove(str(ROOT / "tests"))
        model, options = make(kit)
        kit.build_fmu(model, work, fmu_name=fmu_name, **options)
    return build


def _ssp_archives(work: Path) -> None:
    """Setup: ``osp.ssp`` and ``nested.ssp``, the archives tests/interop/test_ssp_import.py
    writes around the C kit's feedthrough FMU (an OSP step and hint; three nested levels)."""
    folders = [str(ROOT / "tests"), str(ROOT / "tests" / "interop")]
    sys.path[:0] = folders
    try:
        import test_ssp_import as written  # its archive builders, not its tests
        from cfmus import kit
        from ssp_builder import parameter_set, write_archive
    finally:
        del sys.path[:len(folders)]
    ft2 = kit.build_fmu(kit.feedthrough(2), work)
    written._osp_archive(ft2, work)
    write_archive(work / "nested.ssp", written._nested_ssd(), {written.FT: ft2},
                  {"resources/src.ssv": parameter_set("src", {"Real_parameter": ("Real", 2.5)})})
    ft2.unlink()


def _probe(file: str, **settings) -> Callable[[Path], None]:
    """Setup: the scenario ``file`` around the fault probes' own FMU (tests/faults/probe_fmu.c,
    compiled against FMPy's FMI 2.0 headers): what an untrusted FMU may send back."""
    def write(work: Path) -> None:
        sys.path.insert(0, str(ROOT / "tests" / "faults"))
        try:
            from probe_fmus import build_probe_fmu, probe_scenario
        finally:
            sys.path.remove(str(ROOT / "tests" / "faults"))
        fmu = work / "probe" / "Probe.fmu"
        if not fmu.exists():
            build_probe_fmu(fmu.parent)
        probe_scenario(work, fmu, file=file, **settings)
    return write


def _continuous_enumeration(kit) -> tuple:
    """The kit's feedthrough with its Enumeration output declared variability="continuous"
    (as Simulink FMI Kit FMUs do): what FMPy's validator flags."""
    import dataclasses

    model = kit.feedthrough(2)
    variables = tuple(dataclasses.replace(v, variability="continuous") if v.name == "Enumeration_output" else v
                      for v in model.variables)
    return dataclasses.replace(model, variables=variables), {}


_ENUM_TOML = """[scenario]
name = "enum"
[components.ft]
fmu = "SimulinkLike.fmu"
parameters = { Real_input = 1.0, Integer_input = 0, Boolean_input = false, String_input = "", Enumeration_input = 3 }
[experiment]
stop = 0.5
communication_step = 0.1
"""
_FAULTY_TOML = """[scenario]
name = "{name}"
[components.plant]
fmu = "{fmu}.fmu"
# the kit's faulty plant (tests/cfmus): fault 0 none, 1 SIGSEGV, 2 abort(), 3 exit(), 4 hang, 5 spin;
# phase 1 fmi2Instantiate (start values only), 2 fmi2ExitInitializationMode, 3 fmi2DoStep (the
# first at t >= fault_time), 4 fmi2Terminate, 5 fmi2FreeInstance
parameters = {{ u = 1.0, F_ext = 0.0, fault = {fault}, fault_phase = {phase}, fault_time = {at!r}, fault_exit_status = {exit_status}{extra} }}
{roles}[experiment]
stop = {stop!r}
communication_step = {step!r}
"""


def _faulty(name: str, fault: int, phase: int = 3, when_m: float | None = None, *, at: float = 0.01,
            step: float = 0.01, exit_status: int = 0) -> Callable[[Path], None]:
    """Setup: ``name``.toml running the kit's faulty plant for 10 steps of ``step`` (s),
    faulting in ``phase`` (``Faulty.fmu``, built first; a fault in instantiation needs an
    FMU of its own, built with it as start values); ``when_m``: it faults only at that
    mass (kg), and the scenario maps roles for a sweep."""
    def write(work: Path) -> None:
        fmu = "Faulty" if phase != 1 else f"Faulty{fault}Instantiate"
        if not (work / f"{fmu}.fmu").exists():
            _kit(fmu, lambda kit: (kit.faulty_plant(2, kit.Fault(fault), kit.Phase(phase)) if phase == 1
                                   else kit.faulty_plant(2), {}))(work)
        extra, roles = "", ""
        if when_m is not None:
            extra, roles = f", fault_value = {when_m!r}", '[roles]\nposition = "plant.x"\nload_pressure = "plant.P_L"\n'
        _write(f"{name}.toml", _FAULTY_TOML.format(name=name, fmu=fmu, fault=fault, phase=phase, at=at, step=step,
                                                   stop=round(10 * step, 12), exit_status=exit_status,
                                                   extra=extra, roles=roles))(work)
    return write


def _tool_archives(work: Path) -> None:
    """Setup: ``pidloop.ssp`` and ``fmpy_style.ssp``, the PID scenario (0.02 s, Gauss-Seidel)
    written as OMSimulator and FMPy's examples write archives (tests/interop/test_ssp_tools.py)."""
    folders = [str(ROOT / "tests" / "interop")]
    sys.path[:0] = folders
    try:
        import test_ssp_tools as written  # its archive writers, not its tests
    finally:
        del sys.path[:len(folders)]
    from ehss_fmi.master import Algorithm
    from ehss_fmi.scenario import load_scenario

    scenario = load_scenario(work / PID).with_experiment(stop=0.02, algorithm=Algorithm.GAUSS_SEIDEL, order=None)
    written.omsimulator_style_archive(scenario, work / "pidloop.ssp")
    written.fmpy_style_archive(scenario, work / "fmpy_style.ssp")


def _many_components(work: Path) -> None:
    """Setup: ``many700.ssp`` and ``many10000.ssp``, systems of 700 and 10000 instances of
    the project's Reference FMU, as tests/faults/probe.py writes them."""
    import types

    sys.path.insert(0, str(ROOT / "tests" / "faults"))
    try:
        import probe
    finally:
        sys.path.remove(str(ROOT / "tests" / "faults"))
    for count in (700, 10000):
        probe._many_ssp(types.SimpleNamespace(work=work, fmus=work / "fmus"), count).rename(work / f"many{count}.ssp")


_SI = {"a_in": "m", "b_in": "A", "c_in": "Pa", "d_in": "K", "a_out": "m", "b_out": "A", "c_out": "Pa", "d_out": "K"}
_UNITS_TOML = """[scenario]
name = "units"
[components.vendor]
fmu = "Vendor.fmu"
parameters = {{ a_in = 2.5, b_in = 40.0, c_in = 3.0, d_in = 20.0 }}
units = {{ {units} }}
[components.si]
fmu = "SI.fmu"
[[connections]]
source = "vendor.a_out"
target = "si.a_in"
[[connections]]
source = "vendor.b_out"
target = "si.b_in"
[[connections]]
source = "vendor.c_out"
target = "si.c_in"
[[connections]]
source = "vendor.d_out"
target = "si.d_in"
[experiment]
stop = 0.01
communication_step = 0.01
[output]
variables = ["si.a_out", "si.b_out", "si.c_out", "si.d_out"]
"""
_CRASH_TOML = """[scenario]
name = "crash"
[components.plant]
fmu = "Faulty.fmu"
isolate = true
# the kit's faulty plant: a store through NULL in its first doStep at t >= 0.03 s
parameters = { u = 1.0, fault = 1, fault_phase = 3, fault_time = 0.03 }
[experiment]
stop = 0.1
communication_step = 0.01
[output]
variables = ["plant.x", "plant.v"]
"""
_TWICE_TOML = """[scenario]
name = "twice"
[components.source]
fmu = "Once.fmu"
parameters = { u1 = 1.0, u2 = 0.0, u3 = 0.0, u4 = 0.0 }
[components.plant]
fmu = "Once.fmu"
parameters = { u2 = 0.0, u3 = 0.0, u4 = 0.0 }
[[connections]]
source = "source.y1"
target = "plant.u1"
[experiment]
stop = 0.1
communication_step = 0.01
"""
_FIXED_TOML = """[scenario]
name = "fixed"
[components.win]
fmu = "WinMac.fmu"
[components.vendor]
fmu = "FixedStep.fmu"
[[connections]]
source = "vendor.y1"
target = "win.u1"
[experiment]
stop = 0.1
communication_step = 0.01
algorithm = "variable-step"
"""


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
    Example("faults-nan", ("ehss-fmi run nan.toml --out nan --quiet            # nan in every output from t = 5 ms",
                           "python -c \"import json; print(json.load(open('nan/summary.json'))['metrics_invalid']['settling_time'])\""),
            _probe("nan.toml", bad_kind=1, bad_from=0.005), quick=False, warns=True),
    Example("faults-fmu-messages", ("ehss-fmi run warn.toml --out warn                  # a warning on each of 1000 steps",
                                    "cat warn/fmu.log"),
            _probe("warn.toml", stop=0.1, warn_every=1, figures=False), quick=False, warns=True),
    Example("faults-escapes", ("ehss-fmi run esc.toml --out esc --quiet            # ESC, OSC, CR, C1 CSI, U+202E, then an error",),
            _probe("esc.toml", escapes=1, fail_step=3, figures=False), quick=False),
    Example("faults-crash", ("ehss-fmi run segv.toml --out o2 --quiet        # the kit's faulty plant (tests/cfmus)",
                             "ehss-fmi run segv.toml --out o1 --quiet        # o1: an earlier run",
                             "ehss-fmi run abort.toml --out o3 --quiet       # abort() in fmi2ExitInitializationMode",
                             "ehss-fmi run exit.toml --out o3 --quiet        # exit(0) in fmi2DoStep",
                             "ehss-fmi export-ssp abort.toml -o x.ssp        # the check instantiates and initializes"),
            _steps(_faulty("segv", 1), _faulty("abort", 2, 2), _faulty("exit", 3), _faulty("ok", 0),
                   _hidden("ehss-fmi run ok.toml --out o1 --quiet")), quick=False),
    Example("faults-phases", ("ehss-fmi run instantiate.toml --out out1 --quiet     # abort() in fmi2Instantiate",
                              "ehss-fmi run terminate.toml --out out1 --quiet       # exit(3) in fmi2Terminate",
                              "ehss-fmi run free.toml --out out2 --quiet            # a store through NULL in fmi2FreeInstance"),
            _steps(_faulty("ok", 0, step=0.001), _faulty("instantiate", 2, 1, step=0.001),
                   _faulty("terminate", 3, 4, step=0.001, exit_status=3), _faulty("free", 1, 5, step=0.001),
                   _hidden("ehss-fmi run ok.toml --out out1 --quiet")), quick=False),
    Example("faults-isolated", ("ehss-fmi run segv.toml --out out1 --quiet --isolate  # SIGSEGV in the doStep at t = 5 ms",
                                "ls out1.partial",
                                "python -c \"import json; s = json.load(open('out1.partial/summary.json')); "
                                "print(s['partial'], s['outcome']['completed'], s['outcome']['time'])\"",
                                "ehss-fmi run instantiate.toml --out out3 --quiet --isolate"),
            _steps(_faulty("ok", 0, step=0.001), _faulty("segv", 1, at=0.005, step=0.001),
                   _faulty("instantiate", 2, 1, step=0.001), _hidden("ehss-fmi run ok.toml --out out1 --quiet")),
            quick=False),
    Example("faults-grace", ("EHSS_FMI_ABORT_GRACE=0.5 ehss-fmi run hang.toml --out out1 --quiet & sleep 2; kill -INT $!; wait $!",
                             "EHSS_FMI_ABORT_GRACE=0.5 ehss-fmi run spin_init.toml --out out4 --quiet --isolate & sleep 2; kill -TERM $!; wait $!",
                             "EHSS_FMI_ABORT_GRACE=0 ehss-fmi run hang.toml --out out1 --quiet"),
            _steps(_faulty("ok", 0, step=0.001), _faulty("hang", 4, at=0.005, step=0.001),
                   _faulty("spin_init", 5, 2, step=0.001), _hidden("ehss-fmi run ok.toml --out out1 --quiet")),
            quick=False),
    Example("faults-validate-crash", ("ehss-fmi validate --quick --no-build --fmus fmus_empty --plant segv_at_5ms.fmu --out val --quiet",),
            _steps(_kit("segv_at_5ms", lambda kit: (kit.faulty_plant(2, kit.Fault.SEGV, kit.Phase.DO_STEP, 0.005), {})),
                   lambda work: (work / "fmus_empty").mkdir()), quick=False),
    Example("faults-interrupt", (f"ehss-fmi run {STEP} --out out/doc/b --stop 15 & sleep 4; kill -INT $!; wait",),
            quick=False),
    Example("faults-hang", ("ehss-fmi run hang.toml --out o4 --quiet & sleep 2; kill -INT $!; wait      # hangs in fmi2DoStep at t = 0.01 s",
                            "ehss-fmi run hang.toml --out o4 --quiet & sleep 2; kill -TERM $!; sleep 1; kill -INT $!; wait"),
            _faulty("hang", 4), quick=False),
    Example("faults-sweep-crash", ("ehss-fmi sweep sw.toml --out swo --quiet --no-figures",),
            _steps(_faulty("crashy", 1, when_m=300.0),
                   _write("sw.toml", '[sweep]\nname = "sw"\nbase = "crashy.toml"\nseed = 1\nmetrics = ["max_abs_P_L"]\n'
                                     '[grid]\n"plant.m" = { values = [100.0, 200.0, 300.0, 400.0] }\n')), quick=False),
    Example("faults-sweep-typo", ("ehss-fmi sweep typo.toml --dry-run",),
            _edited([_SWEEP_BASE, ('"plant.m" = {', '"plant.mm" = {')], source=SWEEP, name="typo.toml")),
    Example("faults-archive-limit", ("ehss-fmi info Vendor.fmu          # 1 GiB of zeros in a 1.3 MB FMU",),
            _zero_bomb, quick=False),
    Example("faults-system-limits", ("ehss-fmi run many700.ssp --out out --quiet        # 700 components of one 0.9 MB FMU",
                                     "ehss-fmi run many10000.ssp --out out --quiet"), _many_components, quick=False),
    Example("faults-sweep-big", ("ehss-fmi sweep big.toml --dry-run",),
            _edited([_SWEEP_BASE, ('"plant.m" = { values = [20.0, 135.0, 250.0] }',
                                   '"plant.m" = { linspace = [20.0, 250.0, 100000000000] }')],
                    source=SWEEP, name="big.toml")),
    Example("faults-names", ("ehss-fmi run plot.toml",),
            _edited([('name = "position"', 'name = "../../x"')], name="plot.toml")),
    Example("faults-quiet-warning", ("ehss-fmi run enum.toml --quiet        # a vendor FMU that FMPy's validator flags",),
            _steps(_kit("SimulinkLike", _continuous_enumeration), _write("enum.toml", _ENUM_TOML)), warns=True),
    # docs/master.md
    Example("master-limits", ("ehss-fmi run long_pid.toml --out out/long --quiet",
                              "ehss-fmi run tiny_step.toml --quiet"),
            _steps(_edited([("stop = 1.5", "stop = 1e5")], source=PID, name="long_pid.toml"),
                   _edited([("communication_step = 1e-4", "communication_step = 5e-324")], source=PID,
                           name="tiny_step.toml")), quick=False),
    Example("master-pid", (f"ehss-fmi run {PID}",), quick=False),
    Example("master-units", ("ehss-fmi run units.toml --out out --quiet; cat out/results.csv",
                             "ehss-fmi run bad_units.toml --out out2 --quiet     # b_out declared in mm instead",
                             "ehss-fmi run half.toml --out out3                  # d_out left without a unit"),
            _steps(_kit("Vendor", lambda kit: (kit.units_model(2), {})),
                   _kit("SI", lambda kit: (kit.units_model(2), {"units": _SI})),
                   _write("units.toml", _UNITS_TOML.format(units='a_out = "mm", b_out = "mA", c_out = "bar", d_out = "degC"')),
                   _write("bad_units.toml", _UNITS_TOML.format(units='a_out = "mm", b_out = "mm", c_out = "bar", d_out = "degC"')),
                   _write("half.toml", _UNITS_TOML.format(units='a_out = "mm", b_out = "mA", c_out = "bar"'))),
            quick=False, warns=True),
    Example("master-fixed", ("ehss-fmi run fixed.toml --out out4 --quiet",),
            _steps(_kit("WinMac", lambda kit: (kit.fast(2), {"platforms": ("win64", "darwin64")})),
                   _kit("FixedStep", lambda kit: (kit.fast(2), {"capabilities": kit.Capabilities(variable_step=False)})),
                   _write("fixed.toml", _FIXED_TOML)), quick=False),
    Example("master-twice", ("ehss-fmi run twice.toml --out out/twice",),
            _steps(_kit("Once", lambda kit: (kit.fast(2), {"capabilities": kit.Capabilities(once_per_process=True)})),
                   _write("twice.toml", _TWICE_TOML)), quick=False),
    Example("master-crash", ("ehss-fmi run crash.toml --out out/crash --quiet",
                             "ls out; cat out/crash.partial/results.partial.csv"),
            _steps(_kit("Faulty", lambda kit: (kit.faulty_plant(2), {})), _write("crash.toml", _CRASH_TOML)),
            quick=False),
    # docs/interop.md
    Example("interop-export", (f"ehss-fmi export-ssp {STEP} -o paper_step_200kg.ssp --stop 0.05",
                               "unzip -l paper_step_200kg.ssp"), quick=False),
    Example("interop-no-units", ("ehss-fmi run examples/vendor_controller/no_mA.toml 2>&1 | grep -E 'WARNING|max_abs_(u|P_L)'",),
            _steps(_hidden("python -c \"import sys, pathlib; sys.path.insert(0, 'examples/vendor_controller'); "
                           "import run_example; run_example.build_vendor_fmu(pathlib.Path('examples/vendor_controller/build'))\""),
                   _edited([('units = { pos_fb = "mm", pos_sp = "mm", i_cmd = "mA" }', 'units = { pos_fb = "mm", pos_sp = "mm" }')],
                           source=VENDOR, name="examples/vendor_controller/no_mA.toml")),
            quick=False, warns=True),
    Example("interop-ssp-choice", ("ehss-fmi run osp.ssp --out out_osp        # the OSP archive of tests/interop/test_ssp_import.py",
                                   "ehss-fmi run nested.ssp --out out_nested  # no settings in the archive",
                                   "ehss-fmi run osp.ssp --stop 0.1 --step 0.01 --algorithm gauss-seidel"),
            _ssp_archives, quick=False, lines=3),
    Example("interop-ssp-info", ("ehss-fmi info nested.ssp        # the three-level archive of tests/interop/test_ssp_import.py",),
            _ssp_archives, quick=False),
    Example("interop-validator", ("ehss-fmi run enum.toml          # a kit FMU with an Enumeration output of variability=\"continuous\"",),
            _steps(_kit("SimulinkLike", _continuous_enumeration), _write("enum.toml", _ENUM_TOML)),
            quick=False, warns=True),
    Example("interop-annotations", ("ehss-fmi run pidloop.ssp --quiet        # OMSimulator-style fixture of tests/interop/test_ssp_tools.py",
                                    "ehss-fmi run fmpy_style.ssp --quiet     # FMPy-style fixture"),
            _tool_archives, quick=False, warns=True),
    # docs/fmus.md
    Example("fmus-enum", ("ehss-fmi info fmus/Reference.fmu | grep -A1 '^  profile'",)),
    # docs/sweeps.md
    Example("sweeps-first", ("ehss-fmi sweep scenarios/sweeps/mass_grid_smc_pid.toml --max-runs 2 --workers 1",),
            quick=False),
    Example("sweeps-quiet", ("ehss-fmi sweep scenarios/sweeps/mass_smoke.toml --quiet --no-figures --max-runs 1 --workers 1",),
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
    (re.compile(r"interrupted at t = [\d.e+-]+ s"), "interrupted at t = <t> s"),  # where a kill met the run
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
    # a TMPDIR of its own: what other processes leave in /tmp (a killed run's extraction
    # folder, which the first FMU of a command removes with a note) is not in the transcript
    with tempfile.TemporaryDirectory(prefix="ehss-doc-") as tmp, \
            tempfile.TemporaryDirectory(prefix="ehss-doc-tmp-") as private_tmp:
        work = Path(tmp)
        prepare(work, fmus)
        if example.setup is not None:
            example.setup(work)
        # one shell for all commands, each announced by a separator line on stdout
        script = "".join(f"echo {_SEPARATOR}\n{command}\n" for command in example.commands) + "wait\n"
        env = _environment({"TMPDIR": private_tmp, **example.env})
        done = subprocess.run(["bash", "-c", script], cwd=work, env=env, text=True,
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
    """A fenced block of a doc that shows a command (a line ``$ ...``) or what the CLI
    printed."""

    line: int
    """Its opening fence's line number (1-based)."""
    before: str
    """The line before the fence (a marker, if any)."""
    commands: tuple[str, ...]


def command_blocks(text: str) -> list[CommandBlock]:
    """Every fenced block of ``text`` that shows a command (``$ ...``, at any indentation)
    or lines the CLI prints."""
    lines, found, i = text.splitlines(), [], 0
    while i < len(lines):
        opening = FENCE.match(lines[i])
        if opening is None:
            i += 1
            continue
        end = next((j for j in range(i + 1, len(lines))
                    if lines[j].startswith(opening.group(1) + "```")), len(lines))
        commands = tuple(line.strip()[2:] for line in lines[i + 1:end] if line.lstrip().startswith("$ "))
        if commands or any(CLI_OUTPUT.match(line) for line in lines[i + 1:end]):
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
