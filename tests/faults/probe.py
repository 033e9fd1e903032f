"""Probe: bad inputs and faults through the ``ehss-fmi`` CLI, as a user and an attacker
would try them; prints one line per case and ``clean=<n>/<m>`` last.

    python tests/faults/probe.py [-k SUBSTRING] [-v]

A case is clean when the CLI does what issue 12 asks: for bad input exit status 1, one
line ``ehss-fmi <cmd>: error: <file>: <reason>`` naming the file (and key or entry), no
traceback, nothing that looks like a result, nothing written outside the output folder
and no temporary folder left; for interrupts ``interrupted at t = ... s`` and exit status
130 (SIGINT) or 143 (SIGTERM); for good input a published output folder whose files
follow the umask. Every CLI call runs in a fresh process with a private TMPDIR. Not
collected by pytest (no ``test_`` prefix); tests/faults/test_*.py hold the CI subset.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import textwrap
import time
import traceback
import zipfile
from pathlib import Path
from typing import Callable, Optional

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "src"))

from faults_helpers import (SCENARIOS, TRACEBACK, cli, environment, error_lines, extraction_dirs,  # noqa: E402
                            interrupt_while_simulating, looks_like_results, published, scenario_text,
                            wait_for, zip_with_zeros)

CASES: list[tuple[str, str, Callable]] = []


def case(group: str):
    def register(function: Callable) -> Callable:
        CASES.append((group, function.__name__, function))
        return function
    return register


class Problem(Exception):
    """The case is not clean (the message says why)."""


def expect(condition: bool, why: str) -> None:
    if not condition:
        raise Problem(why)


class Ctx:
    """One case's folder (``work``), the project FMUs and helpers."""

    def __init__(self, root: Path, fmus: Path) -> None:
        self.work = root
        self.fmus = fmus
        self.tmp = root / ".tmp"
        self.tmp.mkdir(parents=True, exist_ok=True)

    def scenario(self, edit: Optional[Callable[[str], str]] = None, stop: float = 0.02,
                 file: str = "case.toml") -> Path:
        path = self.work / file
        path.write_text(scenario_text(self.fmus, stop, edit))
        return path

    def spec(self, body: str, file: str = "spec.toml", name: str = "probe") -> Path:
        path = self.work / file
        path.write_text(f'[sweep]\nname = "{name}"\nbase = "{self.scenario()}"\nseed = 1\n{body}')
        return path

    def cli(self, *args: str, **kwargs) -> subprocess.CompletedProcess:
        return cli(*args, cwd=self.work, tmpdir=self.tmp, **kwargs)

    def listing(self) -> set[str]:
        return {p.relative_to(self.work).as_posix() for p in self.work.rglob("*")
                if ".tmp" not in p.relative_to(self.work).parts}

    # -- verdicts
    def refused(self, done: subprocess.CompletedProcess, command: str, *patterns: str,
                allowed: tuple[str, ...] = ()) -> None:
        """One error line, exit 1, no traceback, the patterns in it, nothing left."""
        expect(TRACEBACK not in done.stderr, "traceback: " + done.stderr[-300:])
        expect(done.returncode == 1, f"exit status {done.returncode}, stderr {done.stderr[-300:]!r}")
        lines = error_lines(done.stderr, command)
        expect(len(lines) == 1, f"{len(lines)} error lines: {done.stderr[-400:]!r}")
        for pattern in patterns:
            expect(re.search(pattern, done.stderr) is not None, f"no {pattern!r} in {done.stderr[-400:]!r}")
        self.nothing_left(allowed)

    def nothing_left(self, allowed: tuple[str, ...] = ()) -> None:
        expect(not any(self.tmp.iterdir()), f"left in TMPDIR: {sorted(p.name for p in self.tmp.iterdir())}")
        extra = [p for p in self.listing() - set(self.before) if not any(p == a or p.startswith(a + "/") for a in allowed)]
        expect(not extra, f"written: {sorted(extra)}")

    def snapshot(self) -> None:
        self.before = self.listing()

    def interrupted(self, done: subprocess.CompletedProcess, command: str, code: int) -> float | None:
        expect(TRACEBACK not in done.stderr, "traceback: " + done.stderr[-300:])
        expect(done.returncode == code, f"exit status {done.returncode} (want {code}): {done.stderr[-300:]!r}")
        match = re.search(rf"ehss-fmi {command}: interrupted(?: at t = ([0-9.e+-]+) s)?", done.stderr)
        expect(match is not None, f"no 'interrupted' line: {done.stderr[-300:]!r}")
        expect("fatal" not in done.stderr.lower(), "reported as an FMU fatal error")
        return float(match.group(1)) if match and match.group(1) else None


def kill_during_figures(ctx: Ctx, scenario: Path, signum: int, at: int = 3, after: bool = True) -> subprocess.CompletedProcess:
    script = textwrap.dedent(f"""
        import os, signal, sys
        from ehss_fmi import figures
        original, count = figures.save_figure, [0]
        def hooked(fig, path):
            count[0] += 1
            if count[0] == {at} and not {after}:
                os.kill(os.getpid(), {int(signum)})
            written = original(fig, path)
            if count[0] == {at} and {after}:
                os.kill(os.getpid(), {int(signum)})
            return written
        figures.save_figure = hooked
        from ehss_fmi.cli import main
        sys.exit(main(["run", {str(scenario)!r}, "--out", "out", "--quiet"]))
    """)
    # the figures drawn in the run's process, which the hook signals
    return subprocess.run([sys.executable, "-c", script], cwd=ctx.work, capture_output=True, text=True,
                          env=environment(ctx.tmp, {"EHSS_FMI_FIGURE_WORKERS": "0"}), timeout=300)


def hashes(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


# =========================================================================== 1. publishing


@case("publish")
def good_run_is_published(ctx: Ctx) -> None:
    done = ctx.cli("run", str(ctx.scenario()), "--out", "out", "--quiet")
    expect(done.returncode == 0, done.stderr[-300:])
    expect(published(ctx.work / "out"), "no complete manifest")
    expect(not any(ctx.tmp.iterdir()), "temporary folders left")
    expect(ctx.listing() == {"case.toml", "out"} | {f"out/{p}" for p in hashes(ctx.work / "out")} | {"out/figures"},
           f"unexpected files: {sorted(ctx.listing())}")


@case("publish")
def second_writer_refused(ctx: Ctx) -> None:
    from ehss_fmi.atomic import OutputDirectory

    scenario = ctx.scenario()
    ctx.snapshot()
    with OutputDirectory(ctx.work / "out"):
        done = ctx.cli("run", str(scenario), "--out", "out", "--quiet")
    ctx.refused(done, "run", rf"out: in use by pid {os.getpid()} \(")


@case("publish")
def second_sweep_writer_refused(ctx: Ctx) -> None:
    from ehss_fmi.atomic import OutputDirectory

    spec = ctx.spec('[grid]\n"plant.m" = [100.0]\n')
    ctx.snapshot()
    with OutputDirectory(ctx.work / "sw", replace=False):
        done = ctx.cli("sweep", str(spec), "--out", "sw", "--workers", "1", "--quiet")
    ctx.refused(done, "sweep", rf"sw: in use by pid {os.getpid()}")


@case("publish")
def concurrent_runs_do_not_mix(ctx: Ctx) -> None:
    a = ctx.scenario(stop=0.3, file="a.toml")
    b = ctx.scenario(edit=lambda t: t.replace("m = 200.0", "m = 75.0"), file="b.toml")
    first = subprocess.Popen([sys.executable, "-m", "ehss_fmi.cli", "run", str(a), "--out", "out", "--quiet"],
                             cwd=ctx.work, env=environment(ctx.tmp), stderr=subprocess.PIPE, text=True)
    try:
        expect(wait_for(lambda: (ctx.work / ".out.lock").exists()), "first run never locked")
        second = ctx.cli("run", str(b), "--out", "out", "--quiet")
    finally:
        first.communicate(timeout=300)
    expect(first.returncode == 0 and second.returncode == 1, f"{first.returncode}, {second.returncode}")
    expect("in use by pid" in second.stderr, second.stderr)
    summary = json.loads((ctx.work / "out" / "summary.json").read_text())
    expect(summary["parameters"]["plant"]["m"] == 200.0 and published(ctx.work / "out"), "mixed")


@case("publish")
def failed_run_keeps_earlier_run(ctx: Ctx) -> None:
    expect(ctx.cli("run", str(ctx.scenario()), "--out", "out", "--quiet").returncode == 0, "first run")
    before = hashes(ctx.work / "out")
    ctx.snapshot()
    bad = ctx.scenario(edit=lambda t: t.replace("m = 200.0", "m = -1.0"), file="bad.toml")
    ctx.before = ctx.listing()
    ctx.refused(ctx.cli("run", str(bad), "--out", "out", "--quiet"), "run", r"bad\.toml", r"still holds an earlier run")
    expect(hashes(ctx.work / "out") == before, "earlier run changed")


@case("publish")
def failed_run_mid_simulation_keeps_earlier_run(ctx: Ctx) -> None:
    expect(ctx.cli("run", str(ctx.scenario()), "--out", "out", "--quiet").returncode == 0, "first run")
    before = hashes(ctx.work / "out")
    bad = ctx.scenario(edit=lambda t: t.replace("mu_0 = 20.0", "mu_0 = 1e15"), file="bad.toml")
    ctx.snapshot()
    ctx.refused(ctx.cli("run", str(bad), "--out", "out", "--quiet"), "run", r"discarded")
    expect(hashes(ctx.work / "out") == before, "earlier run changed")


@case("publish")
def sigkill_during_figures_first_run(ctx: Ctx) -> None:
    scenario = ctx.scenario()
    done = kill_during_figures(ctx, scenario, signal.SIGKILL)
    # the supervised child died: one line from the supervisor, which removed the stage
    expect(done.returncode == 1 and "the process died outside any FMI call: SIGKILL" in done.stderr,
           f"status {done.returncode}: {done.stderr[-300:]}")
    expect(not (ctx.work / "out").exists(), "out exists after SIGKILL")
    expect(not list(ctx.work.glob(".out.*")), "leftovers not cleaned")
    expect(ctx.cli("run", str(scenario), "--out", "out", "--quiet").returncode == 0, "next run")
    expect(published(ctx.work / "out") and not list(ctx.work.glob(".out.*")), "leftovers not cleaned")


@case("publish")
def sigkill_during_figures_over_earlier_run(ctx: Ctx) -> None:
    scenario = ctx.scenario()
    expect(ctx.cli("run", str(scenario), "--out", "out", "--quiet").returncode == 0, "first run")
    before = hashes(ctx.work / "out")
    done = kill_during_figures(ctx, scenario, signal.SIGKILL, at=5)
    expect(done.returncode == 1, f"status {done.returncode}")  # the supervisor's line
    expect(hashes(ctx.work / "out") == before, "earlier run changed")


@case("publish")
def sigkill_while_simulating(ctx: Ctx) -> None:
    scenario = ctx.scenario(stop=20.0)
    done = interrupt_while_simulating(["run", str(scenario), "--out", "out", "--quiet"], ctx.work, ctx.tmp,
                                      signal.SIGKILL)
    expect(done.returncode == -9, f"status {done.returncode}")
    expect(not looks_like_results(ctx.work / "out"), "out looks like a run")
    for d in extraction_dirs(ctx.tmp):  # a killed process cannot clean up: the OS tmp reaper does
        shutil.rmtree(d)


@case("publish")
def user_folder_not_replaced(ctx: Ctx) -> None:
    (ctx.work / "mine").mkdir()
    (ctx.work / "mine" / "thesis.tex").write_text("precious")
    scenario = ctx.scenario()
    ctx.snapshot()
    ctx.refused(ctx.cli("run", str(scenario), "--out", "mine", "--quiet"), "run", r"mine: exists, is not empty")


@case("publish")
def out_is_a_file(ctx: Ctx) -> None:
    (ctx.work / "afile").write_text("x")
    scenario = ctx.scenario()
    ctx.snapshot()
    ctx.refused(ctx.cli("run", str(scenario), "--out", "afile", "--quiet"), "run", r"afile: exists and is not a directory")


@case("publish")
def out_is_a_symlink(ctx: Ctx) -> None:
    (ctx.work / "real").mkdir()
    (ctx.work / "link").symlink_to(ctx.work / "real")
    scenario = ctx.scenario()
    ctx.snapshot()
    ctx.refused(ctx.cli("run", str(scenario), "--out", "link", "--quiet"), "run", r"link: .*symbolic link")


@case("publish")
def out_is_dot(ctx: Ctx) -> None:
    scenario = ctx.scenario()
    ctx.snapshot()
    ctx.refused(ctx.cli("run", str(scenario), "--out", ".", "--quiet"), "run", r"not usable as an output directory")


@case("publish")
def out_under_a_file(ctx: Ctx) -> None:
    (ctx.work / "afile").write_text("x")
    scenario = ctx.scenario()
    ctx.snapshot()
    ctx.refused(ctx.cli("run", str(scenario), "--out", "afile/x", "--quiet"), "run", r"afile/x: .*not a directory")


# =========================================================================== 2. interrupts


def _interrupt(ctx: Ctx, signum: int, code: int, args: Optional[list] = None, components: int = 3) -> None:
    scenario = ctx.scenario(stop=20.0)
    ctx.snapshot()
    done = interrupt_while_simulating(args or ["run", str(scenario), "--out", "out", "--quiet"],
                                      ctx.work, ctx.tmp, signum, components)
    t = ctx.interrupted(done, "run", code)
    expect(t is not None and 0 <= t < 20, f"time {t}")
    ctx.nothing_left()


@case("interrupt")
def sigint_while_simulating(ctx: Ctx) -> None:
    _interrupt(ctx, signal.SIGINT, 130)


@case("interrupt")
def sigterm_while_simulating(ctx: Ctx) -> None:
    _interrupt(ctx, signal.SIGTERM, 143)


@case("interrupt")
def sigint_twice_while_simulating(ctx: Ctx) -> None:
    scenario = ctx.scenario(stop=20.0)
    ctx.snapshot()
    from faults_helpers import start_cli

    proc = start_cli("run", str(scenario), "--out", "out", "--quiet", cwd=ctx.work, tmpdir=ctx.tmp)
    wait_for(lambda: len(extraction_dirs(ctx.tmp)) >= 3)
    time.sleep(0.3)
    proc.send_signal(signal.SIGINT)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=120)
    ctx.interrupted(subprocess.CompletedProcess(proc.args, proc.returncode, out, err), "run", 130)
    ctx.nothing_left()


@case("interrupt")
def sigint_during_figures(ctx: Ctx) -> None:
    scenario = ctx.scenario()
    ctx.snapshot()
    t = ctx.interrupted(kill_during_figures(ctx, scenario, signal.SIGINT, at=2, after=False), "run", 130)
    expect(t == 0.02, f"time {t}")
    ctx.nothing_left()


@case("interrupt")
def sigterm_during_figures(ctx: Ctx) -> None:
    scenario = ctx.scenario()
    ctx.snapshot()
    ctx.interrupted(kill_during_figures(ctx, scenario, signal.SIGTERM, at=4), "run", 143)
    ctx.nothing_left()


@case("interrupt")
def sigint_during_figures_over_earlier_run(ctx: Ctx) -> None:
    scenario = ctx.scenario()
    expect(ctx.cli("run", str(scenario), "--out", "out", "--quiet").returncode == 0, "first run")
    before = hashes(ctx.work / "out")
    ctx.interrupted(kill_during_figures(ctx, scenario, signal.SIGINT, at=3), "run", 130)
    expect(hashes(ctx.work / "out") == before, "earlier run changed")


@case("interrupt")
def sigint_while_running_an_ssp(ctx: Ctx) -> None:
    from ehss_fmi.scenario import load_scenario
    from ehss_fmi.ssp import export_ssp

    ssp = export_ssp(load_scenario(ctx.scenario(stop=20.0, file="long.toml")), ctx.work / "system.ssp",
                     build=False, native_loader=False)
    _interrupt(ctx, signal.SIGINT, 130, ["run", str(ssp), "--out", "out", "--quiet"], components=4)


@case("interrupt")
def sigint_before_the_simulation(ctx: Ctx) -> None:
    """SIGINT while the CLI is starting (imports, scenario): no traceback either."""
    scenario = ctx.scenario()
    ctx.snapshot()
    from faults_helpers import start_cli

    proc = start_cli("run", str(scenario), "--out", "out", "--quiet", cwd=ctx.work, tmpdir=ctx.tmp)
    time.sleep(0.8)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=120)
    if proc.returncode == 0:  # finished before the signal: a complete run is fine too
        expect(published(ctx.work / "out"), "finished but not published")
        return
    ctx.interrupted(subprocess.CompletedProcess(proc.args, proc.returncode, out, err), "run", 130)
    ctx.nothing_left()


# =========================================================================== 3. limits


def _bomb_fmu(ctx: Ctx, size: int, entries: int = 1) -> Path:
    folder = ctx.work / "bomb"
    folder.mkdir(exist_ok=True)
    target = folder / "EhssPlant.fmu"
    zip_with_zeros(ctx.fmus / "EhssPlant.fmu", target, size)
    for i in range(1, entries):
        part = folder / f"part{i}.fmu"
        zip_with_zeros(target, part, size, entry=f"resources/zeros{i}.bin")
        part.replace(target)
    return target


def _with_plant(ctx: Ctx, plant: Path) -> Path:
    return ctx.scenario(edit=lambda t: t.replace(f"{ctx.fmus}/EhssPlant.fmu", str(plant)))


@case("limits")
def fmu_bomb_one_entry(ctx: Ctx) -> None:
    scenario = _with_plant(ctx, _bomb_fmu(ctx, 300 * 1024**2))
    ctx.snapshot()
    ctx.refused(ctx.cli("run", str(scenario), "--out", "out", "--quiet"), "run",
                r"components\.plant\.fmu: resources/zeros\.bin: expands to 300 MiB")


@case("limits")
def fmu_bomb_many_entries(ctx: Ctx) -> None:
    scenario = _with_plant(ctx, _bomb_fmu(ctx, 200 * 1024**2, entries=3))
    ctx.snapshot()
    ctx.refused(ctx.cli("run", str(scenario), "--out", "out", "--quiet"), "run",
                r"the archive expands to more than 512 MiB")


@case("limits")
def fmu_bomb_info(ctx: Ctx) -> None:
    bomb = _bomb_fmu(ctx, 300 * 1024**2)
    ctx.snapshot()
    ctx.refused(ctx.cli("info", str(bomb)), "info", r"resources/zeros\.bin: expands to 300 MiB")


@case("limits")
def fmu_total_limit_from_env(ctx: Ctx) -> None:
    scenario = ctx.scenario()
    ctx.snapshot()
    ctx.refused(ctx.cli("run", str(scenario), "--out", "out", "--quiet", env={"EHSS_FMI_MAX_UNPACKED": "500KiB"}),
                "run", r"more than 500 KiB")


@case("limits")
def fmu_limit_raised_by_option(ctx: Ctx) -> None:
    bomb = _bomb_fmu(ctx, 300 * 1024**2)
    done = ctx.cli("info", str(bomb), "--max-unpacked", "1GiB")
    expect(done.returncode == 0 and "EhssPlant" in done.stdout, done.stderr[-300:])


@case("limits")
def bad_limit_in_env(ctx: Ctx) -> None:
    scenario = ctx.scenario()
    ctx.snapshot()
    ctx.refused(ctx.cli("run", str(scenario), "--out", "out", "--quiet", env={"EHSS_FMI_MAX_UNPACKED": "lots"}),
                "run", r"EHSS_FMI_MAX_UNPACKED.*not a size")


@case("limits")
def bad_limit_option(ctx: Ctx) -> None:
    done = ctx.cli("run", str(ctx.scenario()), "--max-unpacked", "2XB")
    expect(done.returncode == 2 and TRACEBACK not in done.stderr and "--max-unpacked" in done.stderr, done.stderr)


def _ssp(ctx: Ctx, plant: Optional[Path] = None) -> Path:
    from ehss_fmi.scenario import load_scenario
    from ehss_fmi.ssp import export_ssp

    path = export_ssp(load_scenario(ctx.scenario(file="for_ssp.toml")), ctx.work / "system.ssp",
                      build=False, native_loader=False)
    if plant is None:
        return path
    out = ctx.work / "bomb.ssp"
    with zipfile.ZipFile(path) as src, zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as dst:
        for info in src.infolist():
            dst.writestr(info, plant.read_bytes() if info.filename.endswith("EhssPlant.fmu") else src.read(info))
    return out


@case("limits")
def ssp_with_nested_bomb(ctx: Ctx) -> None:
    ssp = _ssp(ctx, _bomb_fmu(ctx, 300 * 1024**2))
    ctx.snapshot()
    ctx.refused(ctx.cli("run", str(ssp), "--out", "out", "--quiet"), "run", r"bomb\.ssp",
                r"EhssPlant\.fmu \[resources/zeros\.bin\]\]: expands to 300 MiB")


@case("limits")
def ssp_total_counts_nested_content(ctx: Ctx) -> None:
    ssp = _ssp(ctx)
    ctx.snapshot()
    ctx.refused(ctx.cli("run", str(ssp), "--out", "out", "--quiet", env={"EHSS_FMI_MAX_UNPACKED": "2MiB"}),
                "run", r"more than 2 MiB")


for _kind, _grid, _why in [
    ("linspace_int", '"plant.m" = { linspace = [20, 250, 100000000000] }', r"more than 1000000 values"),
    ("linspace_float", '"plant.m" = { linspace = [20, 250, 1e11] }', r"must be an integer"),
    ("geomspace", '"plant.m" = { geomspace = [20, 250, 10000000000000] }', r"more than 1000000 values"),
    ("product", '"plant.m" = { linspace = [20, 250, 1000] }\n"plant.b" = { linspace = [1e4, 3e4, 1000] }\n'
                '"plant.k" = { linspace = [1e4, 9e4, 1000] }', r"more than 1000000 runs"),
    ("draws", None, r"draws.*more than 1000000"),
]:
    def _sweep_size(ctx: Ctx, grid=_grid, why=_why) -> None:
        body = (f"[grid]\n{grid}\n" if grid else
                '[monte_carlo]\ndraws = 1000000000\n[monte_carlo.parameters]\n'
                '"plant.m" = { distribution = "uniform", low = 20.0, high = 250.0 }\n')
        spec = ctx.spec(body)
        ctx.snapshot()
        started = time.monotonic()
        ctx.refused(ctx.cli("sweep", str(spec), "--dry-run", timeout=60), "sweep", r"spec\.toml", why)
        expect(time.monotonic() - started < 30, "slow: allocated first?")
    _sweep_size.__name__ = f"sweep_size_{_kind}"
    case("limits")(_sweep_size)


for _kind, _edit in [
    ("step_5e-324", lambda t: t.replace("communication_step = 1e-4", "communication_step = 5e-324")),
    ("step_1e-300", lambda t: t.replace("communication_step = 1e-4", "communication_step = 1e-300")),
    ("stop_1e6", lambda t: re.sub(r"(?m)^stop = .*$", "stop = 1e6", t)),
    ("stop_1e300", lambda t: re.sub(r"(?m)^stop = .*$", "stop = 1e300", t)),
    ("interval_5e-324", lambda t: t.replace("[output]", "[output]\ninterval = 5e-324")),
]:
    def _steps(ctx: Ctx, edit=_edit) -> None:
        scenario = ctx.scenario(edit=edit)
        ctx.snapshot()
        started = time.monotonic()
        ctx.refused(ctx.cli("run", str(scenario), "--out", "out", "--quiet", timeout=120), "run", r"case\.toml")
        expect(time.monotonic() - started < 60, "slow: allocated or simulated first?")
    _steps.__name__ = f"absurd_{_kind}"
    case("limits")(_steps)


# =========================================================================== 4. names


for _kind, _old, _new, _key in [
    ("plot_dotdot", 'name = "position"', 'name = "../../x"', r"plots\[0\]\.name"),
    ("plot_absolute", 'name = "position"', 'name = "/tmp/ehss_probe_x"', r"plots\[0\]\.name"),
    ("plot_hidden", 'name = "position"', 'name = ".x"', r"plots\[0\]\.name"),
    ("plot_slash", 'name = "position"', 'name = "a/b"', r"plots\[0\]\.name"),
    ("plot_long", 'name = "position"', f'name = "{"x" * 300}"', r"plots\[0\]\.name"),
    ("plot_newline", 'name = "position"', 'name = "x\\n"', r"plots\[0\]\.name"),
    ("plot_backslash", 'name = "position"', 'name = "..\\\\x"', r"plots\[0\]\.name"),
    ("scenario_dotdot", 'name = "paper_step_200kg"', 'name = "../../x"', r"scenario\.name"),
    ("scenario_dots", 'name = "paper_step_200kg"', 'name = ".."', r"scenario\.name"),
    ("scenario_absolute", 'name = "paper_step_200kg"', 'name = "/tmp/ehss_probe_y"', r"scenario\.name"),
    ("scenario_option", 'name = "paper_step_200kg"', 'name = "-rf"', r"scenario\.name"),
    ("component_slash", "[components.reference]", '[components."../ref"]', r"components\.\.\./ref"),
]:
    def _name(ctx: Ctx, old=_old, new=_new, key=_key) -> None:
        work = ctx.work / "a" / "b"
        work.mkdir(parents=True)
        scenario = work / "case.toml"
        scenario.write_text(scenario_text(ctx.fmus, 0.02, lambda t: t.replace(old, new, 1)))
        ctx.snapshot()
        done = cli("run", str(scenario), "--quiet", cwd=work, tmpdir=ctx.tmp)
        ctx.refused(done, "run", r"case\.toml", key)
        expect(not Path("/tmp/ehss_probe_x.png").exists() and not Path("/tmp/ehss_probe_y").exists(), "escaped")
    _name.__name__ = f"name_{_kind}"
    case("names")(_name)


@case("names")
def name_sweep(ctx: Ctx) -> None:
    spec = ctx.spec('[grid]\n"plant.m" = [100.0]\n', name="../../x")
    ctx.snapshot()
    ctx.refused(ctx.cli("sweep", str(spec), "--dry-run"), "sweep", r"sweep\.name")


@case("names")
def name_variant(ctx: Ctx) -> None:
    spec = ctx.spec('[grid]\n"plant.m" = [100.0]\n[[variants]]\nname = "../x"\n')
    ctx.snapshot()
    ctx.refused(ctx.cli("sweep", str(spec), "--dry-run"), "sweep", r"variants\[0\]\.name")


@case("names")
def name_plot_from_python(ctx: Ctx) -> None:
    script = textwrap.dedent(f"""
        from dataclasses import replace
        from ehss_fmi.names import UnsafeNameError
        from ehss_fmi.run import run_scenario
        from ehss_fmi.scenario import PlotSpec, load_scenario
        s = load_scenario({str(ctx.scenario())!r})
        try:
            run_scenario(replace(s, plots=(PlotSpec("../evil", "time", ("plant.x",)),)), "out", build=False)
        except UnsafeNameError as e:
            print("refused:", e)
    """)
    ctx.snapshot()
    done = subprocess.run([sys.executable, "-c", script], cwd=ctx.work, capture_output=True, text=True,
                          env=environment(ctx.tmp), timeout=120)
    expect(done.stdout.startswith("refused:") and "plots[0].name" in done.stdout, done.stdout + done.stderr)
    ctx.nothing_left()


# =========================================================================== 6. the error line


@case("error-line")
def scenario_latin1(ctx: Ctx) -> None:
    (ctx.work / "s.toml").write_bytes('[scenario]\nname = "m\xfcller"\n'.encode("latin-1"))
    ctx.snapshot()
    ctx.refused(ctx.cli("run", "s.toml"), "run", r"s\.toml: .*not UTF-8 text \(byte 0xfc at line 2")


@case("error-line")
def scenario_utf16(ctx: Ctx) -> None:
    (ctx.work / "s.toml").write_text(scenario_text(ctx.fmus), encoding="utf-16")
    ctx.snapshot()
    ctx.refused(ctx.cli("run", "s.toml"), "run", r"s\.toml: .*not UTF-8")


@case("error-line")
def scenario_binary(ctx: Ctx) -> None:
    (ctx.work / "s.toml").write_bytes(bytes(range(256)) * 4)
    ctx.snapshot()
    ctx.refused(ctx.cli("run", "s.toml"), "run", r"s\.toml")


@case("error-line")
def scenario_is_a_directory(ctx: Ctx) -> None:
    (ctx.work / "s.toml").mkdir()
    ctx.snapshot()
    ctx.refused(ctx.cli("run", "s.toml"), "run", r"s\.toml")


@case("error-line")
def scenario_missing(ctx: Ctx) -> None:
    ctx.snapshot()
    ctx.refused(ctx.cli("run", "nowhere.toml"), "run", r"nowhere\.toml")


@case("error-line")
def scenario_symlink_loop(ctx: Ctx) -> None:
    (ctx.work / "loop.toml").symlink_to(ctx.work / "loop.toml")
    ctx.snapshot()
    ctx.refused(ctx.cli("run", "loop.toml"), "run", r"loop\.toml: .*symbolic links")


@case("error-line")
def fmu_symlink_loop(ctx: Ctx) -> None:
    (ctx.work / "EhssPlant.fmu").symlink_to(ctx.work / "EhssPlant.fmu")
    scenario = _with_plant(ctx, Path("EhssPlant.fmu"))
    ctx.snapshot()
    ctx.refused(ctx.cli("run", str(scenario), "--out", "out"), "run", r"components\.plant\.fmu.*cannot resolve")
    expect((ctx.work / "EhssPlant.fmu").is_symlink(), "symlink replaced")


@case("error-line")
def fmu_is_a_directory(ctx: Ctx) -> None:
    (ctx.work / "dir.fmu").mkdir()
    scenario = _with_plant(ctx, ctx.work / "dir.fmu")
    ctx.snapshot()
    ctx.refused(ctx.cli("run", str(scenario), "--out", "out"), "run", r"components\.plant\.fmu", r"dir\.fmu")


@case("error-line")
def fmu_is_a_fifo(ctx: Ctx) -> None:
    os.mkfifo(ctx.work / "pipe.fmu")
    scenario = _with_plant(ctx, ctx.work / "pipe.fmu")
    ctx.snapshot()
    ctx.refused(ctx.cli("run", str(scenario), "--out", "out", timeout=60), "run", r"pipe\.fmu")


@case("error-line")
def fmu_not_a_zip(ctx: Ctx) -> None:
    (ctx.work / "junk.fmu").write_bytes(b"\x00" * 1000)
    scenario = _with_plant(ctx, ctx.work / "junk.fmu")
    ctx.snapshot()
    ctx.refused(ctx.cli("run", str(scenario), "--out", "out"), "run", r"junk\.fmu", r"not a zip")


@case("error-line")
def fmu_truncated_zip(ctx: Ctx) -> None:
    data = (ctx.fmus / "EhssPlant.fmu").read_bytes()
    (ctx.work / "cut.fmu").write_bytes(data[: len(data) // 2])
    scenario = _with_plant(ctx, ctx.work / "cut.fmu")
    ctx.snapshot()
    ctx.refused(ctx.cli("run", str(scenario), "--out", "out"), "run", r"cut\.fmu")


@case("error-line")
def missing_project_fmu_in_missing_folder(ctx: Ctx) -> None:
    scenario = _with_plant(ctx, Path("typo/EhssPlant.fmu"))
    ctx.snapshot()
    ctx.refused(ctx.cli("run", str(scenario), "--out", "out"), "run", r"no such FMU file", r"typo/EhssPlant\.fmu")


@case("error-line")
def missing_project_fmu_is_announced(ctx: Ctx) -> None:
    scenario = ctx.scenario(edit=lambda t: t.replace(f"{ctx.fmus}/Reference.fmu", "Reference.fmu"))
    done = ctx.cli("run", str(scenario), "--out", "out")
    expect(done.returncode == 0, done.stderr[-300:])
    expect(re.search(r"note: .*built the missing project FMU\(s\) Reference in", done.stderr) is not None,
           "built without a word")


@case("error-line")
def sweep_spec_not_utf8(ctx: Ctx) -> None:
    (ctx.work / "s.toml").write_bytes(b'[sweep]\nname = "\xff"\n')
    ctx.snapshot()
    ctx.refused(ctx.cli("sweep", "s.toml", "--dry-run"), "sweep", r"s\.toml: .*not UTF-8")


@case("error-line")
def sweep_spec_missing(ctx: Ctx) -> None:
    ctx.snapshot()
    ctx.refused(ctx.cli("sweep", "nowhere.toml", "--dry-run"), "sweep", r"nowhere\.toml")


@case("error-line")
def sweep_base_symlink_loop(ctx: Ctx) -> None:
    (ctx.work / "loop.toml").symlink_to(ctx.work / "loop.toml")
    (ctx.work / "s.toml").write_text('[sweep]\nname = "s"\nbase = "loop.toml"\nseed = 1\n[grid]\n"plant.m" = [1.0]\n')
    ctx.snapshot()
    ctx.refused(ctx.cli("sweep", "s.toml", "--dry-run"), "sweep", r"s\.toml: sweep\.base")


for _kind, _blob in [("binary", bytes(range(256)) * 64), ("nul", b"run_id,index\x00\n1,2\n"),
                     ("no_newline_binary", b"\x89PNG\r\x1a\x00\x00"), ("other_header", b"a,b,c\n1,2,3\n")]:
    def _store(ctx: Ctx, blob=_blob) -> None:
        spec = ctx.spec('[grid]\n"plant.m" = [100.0]\n')
        (ctx.work / "sw").mkdir()
        (ctx.work / "sw" / "results.csv").write_bytes(blob)
        ctx.snapshot()
        ctx.refused(ctx.cli("sweep", str(spec), "--out", "sw", "--resume", "--workers", "1", "--quiet"),
                    "sweep", r"sw/results\.csv", allowed=("sw/spec.toml",))
        expect((ctx.work / "sw" / "results.csv").read_bytes() == blob, "store changed")
    _store.__name__ = f"resume_store_{_kind}"
    case("error-line")(_store)


def _read_only(ctx: Ctx, args: list[str], command: str, pattern: str) -> None:
    ro = ctx.work / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    ctx.snapshot()
    try:
        done = ctx.cli(*args, read_only_aware=True)
    finally:
        ro.chmod(0o755)
    ctx.refused(done, command, pattern)


@case("error-line")
def read_only_sweep_out(ctx: Ctx) -> None:
    spec = ctx.spec('[grid]\n"plant.m" = [100.0]\n')
    _read_only(ctx, ["sweep", str(spec), "--out", "ro/sw", "--workers", "1", "--quiet"], "sweep",
               r"ro/sw: Permission denied")


@case("error-line")
def read_only_export_ssp(ctx: Ctx) -> None:
    scenario = ctx.scenario()
    _read_only(ctx, ["export-ssp", str(scenario), "-o", "ro/s.ssp"], "export-ssp", r"ro/s\.ssp: Permission denied")


@case("error-line")
def read_only_run_out(ctx: Ctx) -> None:
    scenario = ctx.scenario()
    _read_only(ctx, ["run", str(scenario), "--out", "ro/run", "--quiet"], "run", r"ro/run: Permission denied")


@case("error-line")
def read_only_build_out(ctx: Ctx) -> None:
    _read_only(ctx, ["build", "--out", "ro/fmus", "--model", "pid", "--no-fmi3", "--no-native-loader"], "build",
               r"ro/fmus")


@case("error-line")
def export_ssp_onto_a_directory(ctx: Ctx) -> None:
    scenario = ctx.scenario()
    (ctx.work / "x.ssp").mkdir()
    ctx.snapshot()
    ctx.refused(ctx.cli("export-ssp", str(scenario), "-o", "x.ssp"), "export-ssp", r"x\.ssp")


@case("error-line")
def ssp_not_a_zip(ctx: Ctx) -> None:
    (ctx.work / "junk.ssp").write_bytes(b"junk")
    ctx.snapshot()
    ctx.refused(ctx.cli("run", "junk.ssp", "--out", "out"), "run", r"junk\.ssp")


@case("error-line")
def info_symlink_loop(ctx: Ctx) -> None:
    (ctx.work / "l.fmu").symlink_to(ctx.work / "l.fmu")
    ctx.snapshot()
    ctx.refused(ctx.cli("info", "l.fmu"), "info", r"l\.fmu")


@case("error-line")
def dask_comm_closed_is_one_line(ctx: Ctx) -> None:
    script = textwrap.dedent("""
        from pathlib import Path
        from distributed.comm.core import CommClosedError
        from ehss_fmi.cli import describe_error
        print(describe_error(CommClosedError("in <TCP (closed)>: Stream is closed"), Path("spec.toml")))
    """)
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=environment(ctx.tmp))
    expect(done.stdout.startswith("spec.toml: Dask: CommClosedError") and done.stdout.count("\n") == 1,
           done.stdout + done.stderr)


@case("error-line")
def dask_log_records_are_one_line(ctx: Ctx) -> None:
    script = textwrap.dedent("""
        import logging, sys
        from ehss_fmi import cli
        logging.basicConfig(format="ehss-fmi: %(levelname)s: %(message)s", stream=sys.stderr)
        for h in logging.getLogger().handlers:
            h.addFilter(cli._OneLineRecords())
        try:
            raise OSError("Stream is closed")
        except OSError:
            logging.getLogger("distributed.worker").exception("Failed to communicate with scheduler")
    """)
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=environment(ctx.tmp))
    expect(TRACEBACK not in done.stderr and done.stderr.count("\n") == 1, done.stderr)


@case("error-line")
def debug_shows_traceback(ctx: Ctx) -> None:
    (ctx.work / "s.toml").write_bytes(b"\xff")
    plain, debug = ctx.cli("run", "s.toml"), ctx.cli("run", "s.toml", "--debug")
    expect(TRACEBACK not in plain.stderr and TRACEBACK in debug.stderr, debug.stderr[-300:])


# =========================================================================== 7. modes


for _umask, _file, _dir in [(0o022, 0o644, 0o755), (0o077, 0o600, 0o700), (0o002, 0o664, 0o775)]:
    def _modes(ctx: Ctx, umask=_umask, file_mode=_file, dir_mode=_dir) -> None:
        done = ctx.cli("run", str(ctx.scenario()), "--out", "out", "--quiet", umask=umask)
        expect(done.returncode == 0, done.stderr[-300:])
        out = ctx.work / "out"
        for path in [out / "results.csv", out / "summary.json", out / "manifest.json", out / "figures" / "x.png"]:
            expect(path.stat().st_mode & 0o777 == file_mode, f"{path.name}: {oct(path.stat().st_mode & 0o777)}")
        for path in (out, out / "figures"):
            expect(path.stat().st_mode & 0o777 == dir_mode, f"{path.name}: {oct(path.stat().st_mode & 0o777)}")
    _modes.__name__ = f"modes_run_umask_{_umask:03o}"
    case("modes")(_modes)


@case("modes")
def modes_ssp(ctx: Ctx) -> None:
    done = ctx.cli("export-ssp", str(ctx.scenario()), "-o", "s.ssp", umask=0o022)
    expect(done.returncode == 0, done.stderr[-300:])
    expect((ctx.work / "s.ssp").stat().st_mode & 0o777 == 0o644, oct((ctx.work / "s.ssp").stat().st_mode))


@case("modes")
def modes_fmu_build(ctx: Ctx) -> None:
    done = ctx.cli("build", "--out", "fmus", "--model", "pid", "--no-fmi3", umask=0o022)
    expect(done.returncode == 0, done.stderr[-300:])
    mode = (ctx.work / "fmus" / "PidController.fmu").stat().st_mode & 0o777
    expect(mode == 0o644, oct(mode))


@case("modes")
def modes_report(ctx: Ctx) -> None:
    from ehss_fmi.atomic import write_text

    os.umask(0o027)
    try:
        path = write_text(ctx.work / "r.md", "x")
    finally:
        os.umask(0o022)
    expect(path.stat().st_mode & 0o777 == 0o640, oct(path.stat().st_mode))


# =========================================================================== 6. files and locks (issue 21)


@case("files")
def lock_symlink_is_not_followed(ctx: Ctx) -> None:
    victim = ctx.work / "victim.txt"
    victim.write_text("precious")
    (ctx.work / ".out.lock").symlink_to(victim)
    scenario = ctx.scenario()
    ctx.snapshot()
    ctx.refused(ctx.cli("run", str(scenario), "--out", "out", "--quiet"), "run", r"out: its lock .*symbolic link")
    expect(victim.read_text() == "precious", "the lock's target was written")


@case("files")
def lock_dangling_symlink_creates_nothing(ctx: Ctx) -> None:
    (ctx.work / ".sw.lock").symlink_to(ctx.work / "planted")
    spec = ctx.spec('[grid]\n"plant.m" = [100.0]\n')
    ctx.snapshot()
    ctx.refused(ctx.cli("sweep", str(spec), "--out", "sw", "--workers", "1", "--quiet"), "sweep", r"symbolic link")
    expect(not (ctx.work / "planted").exists(), "the link's target was created")


@case("files")
def lock_hard_link_is_refused(ctx: Ctx) -> None:
    victim = ctx.work / "victim.txt"
    victim.write_text("precious")
    os.link(victim, ctx.work / ".out.lock")
    scenario = ctx.scenario()
    ctx.snapshot()
    ctx.refused(ctx.cli("run", str(scenario), "--out", "out", "--quiet"), "run", r"hard links")
    expect(victim.read_text() == "precious", "the hard link's file was written")


@case("files")
def lock_foreign_file_is_refused(ctx: Ctx) -> None:
    (ctx.work / ".out.lock").write_text("my shopping list")
    scenario = ctx.scenario()
    ctx.snapshot()
    ctx.refused(ctx.cli("run", str(scenario), "--out", "out", "--quiet"), "run", r"not a lock record")
    expect((ctx.work / ".out.lock").read_text() == "my shopping list", "changed")


def _earlier_run_plus(ctx: Ctx, extra: str) -> Path:
    scenario = ctx.scenario()
    expect(ctx.cli("run", str(scenario), "--out", "out", "--quiet").returncode == 0, "first run")
    (ctx.work / "out" / extra).parent.mkdir(parents=True, exist_ok=True)
    (ctx.work / "out" / extra).write_text("the user's")
    return scenario


for _extra in ("notes.md", "fmus/EhssPlant.fmu", "figures/mine.png"):
    def _foreign(ctx: Ctx, extra=_extra) -> None:
        scenario = _earlier_run_plus(ctx, extra)
        before = hashes(ctx.work / "out")
        ctx.snapshot()
        ctx.refused(ctx.cli("run", str(scenario), "--out", "out", "--quiet"), "run",
                    rf"out: holds '{re.escape(extra)}', which no ehss-fmi run wrote there", r"--force")
        expect(hashes(ctx.work / "out") == before, "out changed")
    _foreign.__name__ = f"run_over_earlier_run_plus_{_extra.replace('/', '_').replace('.', '_')}"
    case("files")(_foreign)


@case("files")
def run_over_edited_earlier_run(ctx: Ctx) -> None:
    scenario = ctx.scenario()
    expect(ctx.cli("run", str(scenario), "--out", "out", "--quiet").returncode == 0, "first run")
    (ctx.work / "out" / "summary.json").write_text('{"edited": true}')
    ctx.snapshot()
    ctx.refused(ctx.cli("run", str(scenario), "--out", "out", "--quiet"), "run", r"summary\.json', changed since")


@case("files")
def run_force_replaces(ctx: Ctx) -> None:
    scenario = _earlier_run_plus(ctx, "notes.md")
    done = ctx.cli("run", str(scenario), "--out", "out", "--quiet", "--force")
    expect(done.returncode == 0 and published(ctx.work / "out"), done.stderr[-300:])
    expect(not (ctx.work / "out" / "notes.md").exists(), "--force kept the foreign file")


@case("files")
def run_out_holding_its_scenario(ctx: Ctx) -> None:
    (ctx.work / "out").mkdir()
    scenario = ctx.scenario(file="out/case.toml")
    ctx.snapshot()
    ctx.refused(ctx.cli("run", str(scenario), "--out", "out", "--quiet", "--force"), "run",
                r"out: holds the scenario .*an input")


for _target in ("scenario", "fmu", "fmu_symlink", "scenario_hard_link"):
    def _export_onto_input(ctx: Ctx, target=_target) -> None:
        scenario = ctx.scenario()
        fmu = ctx.work / "Plant.fmu"
        shutil.copy(ctx.fmus / "EhssPlant.fmu", fmu)
        scenario.write_text(scenario.read_text().replace(f"{ctx.fmus}/EhssPlant.fmu", str(fmu)))
        output = {"scenario": scenario, "fmu": fmu}.get(target)
        if target == "fmu_symlink":
            output = ctx.work / "alias.ssp"
            output.symlink_to(fmu)
        elif target == "scenario_hard_link":
            output = ctx.work / "hard.ssp"
            os.link(scenario, output)
        before = hashes(ctx.work)
        ctx.snapshot()
        ctx.refused(ctx.cli("export-ssp", str(scenario), "-o", str(output)), "export-ssp",
                    r"an input of this command")
        expect(hashes(ctx.work) == before, "an input changed")
    _export_onto_input.__name__ = f"export_ssp_onto_its_{_target}"
    case("files")(_export_onto_input)


@case("files")
def stale_extractions_removed_at_next_start(ctx: Ctx) -> None:
    scenario = ctx.scenario(stop=20.0)
    done = interrupt_while_simulating(["run", str(scenario), "--out", "out", "--quiet"], ctx.work, ctx.tmp,
                                      signal.SIGKILL)
    expect(done.returncode == -9, f"status {done.returncode}")
    left = extraction_dirs(ctx.tmp)
    expect(len(left) == 3, f"expected the 3 folders of the killed run, found {left}")
    done = ctx.cli("run", str(ctx.scenario()), "--out", "out2")
    expect(done.returncode == 0, done.stderr[-300:])
    expect("removed 3 FMU extraction folder(s)" in done.stderr, f"no note: {done.stderr[-300:]!r}")
    expect(not extraction_dirs(ctx.tmp), f"left: {extraction_dirs(ctx.tmp)}")


# =========================================================================== 7. what an FMU sends back (issue 21)

_PROBE_FMU: list[Path] = []
_RAW_CONTROLS = re.compile("[\x00-\x09\x0b-\x1f\x7f-\x9f\u202a-\u202e\u2066-\u2069]")


def _probe(ctx: Ctx, **kwargs) -> Path:
    """A scenario around the probe FMU (tests/faults/probe_fmu.c), built once per probe run."""
    from probe_fmus import build_probe_fmu, probe_scenario

    if not _PROBE_FMU:
        _PROBE_FMU.append(build_probe_fmu(ctx.fmus.parent / "probe_fmu"))
    return probe_scenario(ctx.work, _PROBE_FMU[0], **kwargs)


def _strict_json(path: Path) -> dict:
    def refuse(token: str) -> None:
        raise Problem(f"{path.name}: {token} is not JSON")
    return json.loads(path.read_text(), parse_constant=refuse)


def _clean_run(ctx: Ctx, scenario: Path, *extra: str) -> subprocess.CompletedProcess:
    done = ctx.cli("run", str(scenario), "--out", "out", *extra)
    expect(done.returncode == 0, f"exit {done.returncode}: {done.stderr[-300:]!r}")
    expect(TRACEBACK not in done.stderr and "internal error" not in done.stderr, done.stderr[-300:])
    expect(not re.search(r"\b(Runtime|User|Deprecation)Warning\b", done.stderr), f"raw warning: {done.stderr[-300:]!r}")
    expect(published(ctx.work / "out"), "not published")
    return done


for _kind, _name, _token in [(1, "nan", "nan"), (2, "inf", "+inf"), (3, "minus_inf", "-inf")]:
    def _non_finite(ctx: Ctx, kind=_kind, token=_token) -> None:
        _clean_run(ctx, _probe(ctx, bad_kind=kind, bad_from=0.005))
        summary = _strict_json(ctx.work / "out" / "summary.json")
        expect(all(v is None for v in summary["metrics"].values()), f"metrics {summary['metrics']}")
        expect(summary["metrics_invalid"].get("settling_time") ==
               f"plant.x (position) is not finite ({token}) from t = 0.005 s", str(summary["metrics_invalid"]))
        rows = (ctx.work / "out" / "results.csv").read_text().splitlines()
        expect(len(rows) == 202, f"{len(rows)} rows: results not kept")
    _non_finite.__name__ = f"fmu_sends_{_name}"
    case("fmu-output")(_non_finite)


@case("fmu-output")
def fmu_sends_values_near_overflow(ctx: Ctx) -> None:
    _clean_run(ctx, _probe(ctx, bad_kind=4, bad_from=0.005))
    summary = _strict_json(ctx.work / "out" / "summary.json")
    expect(summary["metrics"]["max_abs_u"] == 1e308, str(summary["metrics"]))
    expect(summary["metrics"]["chattering_index"] is not None, "chattering index overflowed")


@case("fmu-output")
def fmu_sends_nan_into_one_signal_only(ctx: Ctx) -> None:
    _clean_run(ctx, _probe(ctx, bad_kind=1, bad_from=0.01, bad_outputs=8))  # P_L only
    summary = _strict_json(ctx.work / "out" / "summary.json")
    expect(list(summary["metrics_invalid"]) == ["max_abs_P_L"], str(summary["metrics_invalid"]))
    expect(summary["metrics"]["max_abs_u"] is not None, "a finite signal lost its metric")


@case("fmu-output")
def fmu_infinite_parameter_is_refused(ctx: Ctx) -> None:
    scenario = _probe(ctx, bad_from=0.0)
    scenario.write_text(scenario.read_text().replace("bad_from = 0.0", "bad_from = inf"))
    ctx.snapshot()
    ctx.refused(ctx.cli("run", str(scenario), "--out", "out", "--quiet"), "run",
                r"components\.plant\.parameters\.bad_from = inf: must be a finite number")


@case("fmu-output")
def fmu_warns_every_step(ctx: Ctx) -> None:
    done = _clean_run(ctx, _probe(ctx, stop=0.1, warn_every=1, figures=False))
    expect(done.stderr.count("probe warning") == 1, f"{done.stderr.count('probe warning')} copies")
    expect("1000 message(s), 1 distinct" in done.stderr, "no summary")
    expect("#1 came 1000 times" in (ctx.work / "out" / "fmu.log").read_text(), "no count in fmu.log")


@case("fmu-output")
def fmu_warns_a_long_message_every_step(ctx: Ctx) -> None:
    done = _clean_run(ctx, _probe(ctx, stop=0.1, warn_every=1, warn_bytes=1_000_000, figures=False))
    expect(len(done.stderr) < 8000, f"{len(done.stderr)} bytes on the terminal")


@case("fmu-output")
def fmu_warns_distinct_messages(ctx: Ctx) -> None:
    done = _clean_run(ctx, _probe(ctx, stop=0.1, warn_every=1, warn_distinct=1, figures=False))
    expect(done.stderr.count("probe warning at step") == 10, f"{done.stderr.count('probe warning at step')} shown")
    expect("(990 not shown)" in done.stderr, done.stderr[-300:])
    expect((ctx.work / "out" / "fmu.log").read_text().count("probe warning at step") == 1000, "fmu.log incomplete")


@case("fmu-output")
def fmu_log_with_escape_sequences(ctx: Ctx) -> None:
    done = _clean_run(ctx, _probe(ctx, stop=0.002, warn_every=1, escapes=1, warn_distinct=1, figures=False))
    shown = re.sub(r"\r?probe +\d+%\|[^\r\n]*", "", done.stderr)  # tqdm redraws its own line
    expect(not _RAW_CONTROLS.search(shown), f"raw control characters: {shown[-200:]!r}")
    expect("\\x1b]0;pwned\\x07" in done.stderr, "not shown escaped")


@case("fmu-output")
def fmu_error_with_escape_sequences(ctx: Ctx) -> None:
    scenario = _probe(ctx, escapes=1, fail_step=3, figures=False)
    ctx.snapshot()
    ctx.refused(ctx.cli("run", str(scenario), "--out", "out", "--quiet"), "run", r"probe failure \\x1b\[31m")
    expect(not _RAW_CONTROLS.search(ctx.cli("run", str(scenario), "--out", "out", "--quiet").stderr), "raw")


@case("fmu-output")
def fmu_nan_in_a_sweep(ctx: Ctx) -> None:
    scenario = _probe(ctx, bad_from=0.005)
    spec = ctx.work / "spec.toml"
    spec.write_text(f'[sweep]\nname = "p"\nbase = "{scenario}"\nseed = 1\n[grid]\n"plant.bad_kind" = [0, 1, 2]\n')
    done = ctx.cli("sweep", str(spec), "--out", "sw", "--workers", "1", "--quiet", "--no-figures")
    expect(done.returncode in (0, 1) and TRACEBACK not in done.stderr, done.stderr[-300:])  # 1: runs failed
    summary = _strict_json(ctx.work / "sw" / "summary.json")
    expect((summary["ok"], summary["failed"]) == (1, 2), str(summary))


@case("fmu-output")
def info_of_a_description_with_controls(ctx: Ctx) -> None:
    from probe_fmus import _model_description

    _probe(ctx)
    fmu = ctx.work / "Odd.fmu"
    with zipfile.ZipFile(_PROBE_FMU[0]) as src, zipfile.ZipFile(fmu, "w") as dst:
        for info in src.infolist():
            data = src.read(info)
            if info.filename == "modelDescription.xml":
                data = _model_description("over&#13;written \u202ereversed").encode("utf-8")
            dst.writestr(info, data)
    done = ctx.cli("info", str(fmu))
    expect(done.returncode == 0, done.stderr[-300:])
    expect(not _RAW_CONTROLS.search(done.stdout), f"raw control characters: {done.stdout[:300]!r}")
    expect("\\u202e" in done.stdout or "reversed" not in done.stdout, "description not shown escaped")


# =========================================================================== 8. sweep stores (issue 21)


def _stored_sweep(ctx: Ctx) -> tuple[Path, Path]:
    """A spec over the probe FMU and the folder of its finished sweep (1 worker)."""
    scenario = _probe(ctx)
    spec = ctx.work / "spec.toml"
    spec.write_text(f'[sweep]\nname = "st"\nbase = "{scenario}"\nseed = 1\nmetrics = ["max_abs_u"]\n'
                    '[grid]\n"plant.warn_bytes" = [10, 20]\n')
    done = ctx.cli("sweep", str(spec), "--out", "sw", "--workers", "1", "--quiet", "--no-figures")
    expect(done.returncode == 0, f"first sweep: {done.stderr[-300:]!r}")
    shutil.rmtree(ctx.tmp / "dask-scratch-space", ignore_errors=True)  # Dask's, of that first sweep
    return spec, ctx.work / "sw"


def _store_refused(ctx: Ctx, spec: Path, pattern: str, *extra: str) -> None:
    before = hashes(ctx.work / "sw")
    ctx.snapshot()
    ctx.refused(ctx.cli("sweep", str(spec), "--out", "sw", "--workers", "1", "--quiet", *extra), "sweep", pattern)
    expect(hashes(ctx.work / "sw") == before, "--out changed before the check")


for _name, _edit, _pattern in [
    ("status", lambda t: t.replace(",ok,", ",weird,", 1), r"line 2: status = 'weird'"),
    ("metric", lambda t: t.rstrip("\n").rsplit(",", 1)[0] + ",garbage\n", r"max_abs_u = 'garbage'"),
    ("parameter", lambda t: t.replace(",10,", ",11,", 1), r"plant\.warn_bytes = 11, but run"),
    ("columns", lambda t: t.replace("max_abs_u", "max_abs_v", 1), r"columns .* are not those of this sweep"),
]:
    def _edited(ctx: Ctx, edit=_edit, pattern=_pattern) -> None:
        spec, out = _stored_sweep(ctx)
        store = out / "results.csv"
        store.write_text(edit(store.read_text()))
        _store_refused(ctx, spec, pattern, "--resume")
    _edited.__name__ = f"store_hand_edited_{_name}"
    case("stores")(_edited)


@case("stores")
def store_rerun_without_resume(ctx: Ctx) -> None:
    spec, _ = _stored_sweep(ctx)
    _store_refused(ctx, spec, r"already holds results: resume the sweep")


@case("stores")
def store_of_another_spec_same_columns(ctx: Ctx) -> None:
    spec, _ = _stored_sweep(ctx)
    other = ctx.work / "other.toml"
    other.write_text(spec.read_text().replace("seed = 1", "seed = 2"))
    _store_refused(ctx, other, r"written by another spec", "--resume")


@case("stores")
def store_with_a_bom_resumes(ctx: Ctx) -> None:
    spec, out = _stored_sweep(ctx)
    store = out / "results.csv"
    store.write_bytes(b"\xef\xbb\xbf" + store.read_bytes().replace(b"\n", b"\r\n"))
    done = ctx.cli("sweep", str(spec), "--out", "sw", "--workers", "1", "--quiet", "--resume", "--no-figures")
    expect(done.returncode == 0 and "2 ok, 0 failed of 2 runs (2 skipped" in done.stderr, done.stderr[-300:])


@case("stores")
def store_out_is_a_run_folder(ctx: Ctx) -> None:
    scenario = ctx.scenario()
    expect(ctx.cli("run", str(scenario), "--out", "sw", "--quiet").returncode == 0, "the run")
    spec = ctx.spec('[grid]\n"plant.m" = [100.0]\n')
    _store_refused(ctx, spec, r"sw: holds manifest\.json: it is the output folder of an ehss-fmi run")


@case("stores")
def store_cut_after_a_newline_in_quotes(ctx: Ctx) -> None:
    from ehss_fmi.sweep.store import ResultStore

    spec, out = _stored_sweep(ctx)
    store = out / "results.csv"
    text = store.read_text()
    store.write_text(text + text.splitlines()[-1].replace(",ok,", ',ok,"two\n', 1).split("\n")[0] + "\n")
    done = ctx.cli("sweep", str(spec), "--out", "sw", "--workers", "1", "--quiet", "--resume", "--no-figures")
    expect(done.returncode == 0, done.stderr[-300:])
    expect(store.read_text() == text, "the cut row was not dropped exactly")
    expect(len(ResultStore(store, ("plant.warn_bytes",), ("max_abs_u",)).rows()) == 2, "rows lost")


for _option, _value in [("--max-runs", "-3"), ("--max-in-flight", "-1"), ("--max-runs", "0")]:
    def _negative(ctx: Ctx, option=_option, value=_value) -> None:
        spec = ctx.spec('[grid]\n"plant.m" = [100.0]\n')
        ctx.snapshot()
        done = ctx.cli("sweep", str(spec), "--out", "sw", option, value)
        expect(done.returncode == 2 and f"argument {option}: {value}: must be at least 1" in done.stderr,
               f"{done.returncode}: {done.stderr[-200:]!r}")
        ctx.nothing_left()
    _negative.__name__ = f"sweep_{_option.strip('-').replace('-', '_')}_{_value.replace('-', 'minus_')}"
    case("stores")(_negative)


@case("stores")
def sweep_base_invalid_is_refused_first(ctx: Ctx) -> None:
    spec = ctx.spec('[grid]\n"plant.m" = [100.0, 200.0]\n')
    base = ctx.work / "case.toml"
    base.write_text(base.read_text().replace('target = "plant.u"', 'target = "plant.uu"'))
    ctx.snapshot()
    ctx.refused(ctx.cli("sweep", str(spec), "--out", "sw", "--workers", "1", "--quiet"), "sweep", r"plant\.uu|'uu'")


@case("stores")
def sweep_dry_run_thirty_large_axes(ctx: Ctx) -> None:
    axes = "".join(f'"plant.p{i}" = {{ linspace = [1.0, 2.0, 1000000] }}\n' for i in range(30))
    spec = ctx.spec(f"[grid]\n{axes}")
    ctx.snapshot()
    started = time.monotonic()
    ctx.refused(ctx.cli("sweep", str(spec), "--dry-run", timeout=60), "sweep", r"expands to more than 1000000 runs")
    expect(time.monotonic() - started < 20, "slow: built the axes first?")


@case("stores")
def sweep_dry_run_a_million_draws(ctx: Ctx) -> None:
    spec = ctx.spec('[monte_carlo]\ndraws = 1000000\n[monte_carlo.parameters]\n'
                    '"plant.m" = { distribution = "uniform", low = 20.0, high = 250.0 }\n')
    started = time.monotonic()
    done = ctx.cli("sweep", str(spec), "--dry-run", timeout=60)
    expect(done.returncode == 0 and "probe: 1000000 runs" in done.stdout, done.stderr[-300:])
    expect(time.monotonic() - started < 20, "slow: expanded the draws?")


# =========================================================================== 9. sizes (issue 21)


def _many_ssp(ctx: Ctx, components: int, connections: int = 0) -> Path:
    comps = "".join(f'<ssd:Component name="r{i}" type="application/x-fmu-sharedlibrary" '
                    f'source="resources/Reference.fmu"/>' for i in range(components))
    conns = "".join(f'<ssd:Connection startElement="r0" startConnector="x_ref" endElement="r1" endConnector="u{i}"/>'
                    for i in range(connections))
    ssd = ('<?xml version="1.0" encoding="UTF-8"?>\n<ssd:SystemStructureDescription '
           'xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription" version="1.0" name="s">'
           f'<ssd:System name="s"><ssd:Elements>{comps}</ssd:Elements><ssd:Connections>{conns}'
           '</ssd:Connections></ssd:System></ssd:SystemStructureDescription>\n')
    path = ctx.work / "many.ssp"
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as archive:
        archive.writestr("SystemStructure.ssd", ssd)
        archive.write(ctx.fmus / "Reference.fmu", "resources/Reference.fmu")
    return path


for _components, _connections, _env, _pattern in [
    (700, 0, None, r"its 700 components extract their FMUs to about \d+ MB in all"),
    (1001, 0, None, r"1001 components, more than a system may have"),
    (2, 10_001, None, r"10001 connections, more than a system may have"),
    (30, 0, {"EHSS_FMI_MAX_UNPACKED": "20MiB"}, r"its 30 components extract"),
]:
    def _sizes(ctx: Ctx, components=_components, connections=_connections, env=_env, pattern=_pattern) -> None:
        ssp = _many_ssp(ctx, components, connections)
        ctx.snapshot()
        started = time.monotonic()
        ctx.refused(ctx.cli("run", str(ssp), "--out", "out", "--quiet", env=env), "run", r"many\.ssp", pattern)
        expect(time.monotonic() - started < 30, "slow: parsed or extracted first?")
    _sizes.__name__ = f"ssp_{_components}_components_{_connections}_connections" + ("_low_total" if _env else "")
    case("sizes")(_sizes)


@case("sizes")
def toml_system_of_1001_components(ctx: Ctx) -> None:
    text = '[scenario]\nname = "many"\n' + "".join(
        f'[components.r{i}]\nfmu = "{ctx.fmus / "Reference.fmu"}"\n' for i in range(1001)) + \
        '[experiment]\nstart = 0.0\nstop = 0.001\ncommunication_step = 1e-4\nalgorithm = "jacobi"\n'
    scenario = ctx.work / "many.toml"
    scenario.write_text(text)
    ctx.snapshot()
    ctx.refused(ctx.cli("run", str(scenario), "--out", "out", "--quiet"), "run", r"1001 components, more than")


@case("sizes")
def fmu_of_a_million_variables(ctx: Ctx) -> None:
    body = "".join(f'<ScalarVariable name="v{i}" valueReference="{i}" causality="local"><Real/></ScalarVariable>'
                   for i in range(1_000_000))
    fmu = ctx.work / "Huge.fmu"
    with zipfile.ZipFile(fmu, "w", zipfile.ZIP_DEFLATED) as archive:
        archive.writestr("modelDescription.xml", '<?xml version="1.0"?><fmiModelDescription fmiVersion="2.0" '
                         f'modelName="m" guid="g"><CoSimulation modelIdentifier="m"/><ModelVariables>{body}'
                         '</ModelVariables><ModelStructure/></fmiModelDescription>')
    ctx.snapshot()
    started = time.monotonic()
    ctx.refused(ctx.cli("info", str(fmu)), "info", r"declares about 1000000 variables, more than")
    expect(time.monotonic() - started < 30, "slow: parsed first?")


# =========================================================================== driver


def main(argv: Optional[list[str]] = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("-k", default=None, help="run the cases whose name contains this")
    parser.add_argument("-v", action="store_true", help="print why a case is not clean in full")
    args = parser.parse_args(argv)
    from faults_helpers import build_fmus

    root = Path(tempfile.mkdtemp(prefix="ehss_probe_"))
    try:
        fmus = build_fmus(root / "fmus")
        selected = [c for c in CASES if args.k is None or args.k in c[1]]
        clean = 0
        for group, name, function in selected:
            ctx = Ctx(root / name, fmus)
            ctx.before = set()
            started = time.monotonic()
            try:
                function(ctx)
                verdict, clean = "clean", clean + 1
            except Problem as problem:
                verdict = f"NOT CLEAN: {problem}" if args.v else f"NOT CLEAN: {str(problem)[:160]}"
            except Exception:  # noqa: BLE001 - a broken probe case is reported, not fatal
                verdict = "PROBE ERROR: " + traceback.format_exc().strip().splitlines()[-1]
            print(f"{group:<10} {name:<48} {time.monotonic() - started:5.1f} s  {verdict}", flush=True)
        print(f"clean={clean}/{len(selected)}")
        return 0 if clean == len(selected) else 1
    finally:
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
