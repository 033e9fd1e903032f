"""The figure process (``ehss_fmi.figure_workers``): the same figure files as drawing in the
run's process, results in the jobs' order from several processes, a job's exception raised
in the run's process, a killed process reported in one line, nothing left running after an
interrupt or an early end; and runs without figures (``--no-figures``, ``[output] figures
= false``).

The unit tests use small jobs of this module (picklable: module-level classes); this
process warms matplotlib up once, so that each forked figure process starts warm.
"""

from __future__ import annotations

import json
import os
import signal
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

from ehss_fmi import atomic, figures, interrupts
from ehss_fmi.atomic import OutputDirectory
from ehss_fmi.cli import main
from ehss_fmi.figure_workers import WORKERS_ENV, Drawn, FigureProcessDied, FigureWorkers, default_count, run_in_order
from ehss_fmi import run as run_module
from ehss_fmi.run import run_scenario
from ehss_fmi.scenario import ScenarioFormatError, load_scenario, parse_scenario

from run_helpers import SCENARIOS, scenario_copy
from test_speed_paths import short


@pytest.fixture(scope="module", autouse=True)
def warm() -> None:
    figures.warm_up()  # here once: every figure process forked later is warm at once


@dataclass(frozen=True)
class Write:
    """Writes the pid of the process that ran it into ``path``."""

    path: Path
    weight: float = 1.0

    def __call__(self) -> Path:
        self.path.write_text(str(os.getpid()))
        return self.path


@dataclass(frozen=True)
class Fail:
    weight: float = 1.0

    def __call__(self) -> Path:
        raise ValueError("figure 3: no data")


@dataclass(frozen=True)
class Die:
    weight: float = 1.0

    def __call__(self) -> Path:
        os.kill(os.getpid(), signal.SIGKILL)
        time.sleep(60)
        raise AssertionError("not killed")


@dataclass(frozen=True)
class InterruptRun:
    """SIGINT to the run's process (``run_pid``), then a figure that comes too late."""

    run_pid: int
    late: Path
    weight: float = 1.0

    def __call__(self) -> Path:
        os.kill(self.run_pid, signal.SIGINT)
        time.sleep(20)
        self.late.write_text("drawn after the interrupt")
        return self.late


@dataclass(frozen=True)
class Tile:
    """Writes its pid into ``path``; hands (its pid, ``value``) to the jobs that use it."""

    path: Path
    value: int
    weight: float = 1.0

    def __call__(self) -> Drawn:
        self.path.write_text(str(os.getpid()))
        return Drawn(self.path, (os.getpid(), self.value))


@dataclass(frozen=True)
class Combine:
    """Writes its pid and the data of the jobs it uses into ``path``."""

    path: Path
    uses: tuple[int, ...]
    weight: float = 1.0

    def __call__(self, *data: tuple[int, int]) -> Path:
        self.path.write_text(json.dumps({"pid": os.getpid(), "data": data}))
        return self.path


@dataclass(frozen=True)
class Prepare:
    """Waits (up to 20 s) until ``stop()`` says the figures are there; writes what it saw."""

    path: Path

    def __call__(self, stop) -> None:
        self.path.write_text("waiting" if not stop() else "stopped at once")
        deadline = time.monotonic() + 20.0
        while not stop() and time.monotonic() < deadline:
            time.sleep(0.005)
        self.path.write_text("stopped" if stop() else "timed out")


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return False


def test_jobs_are_shared_between_processes_and_returned_in_order(tmp_path):
    jobs = [Write(tmp_path / f"{i}.txt", weight) for i, weight in enumerate((1.0, 5.0, 1.0, 2.5, 1.0))]
    with FigureWorkers(3) as workers:
        assert workers.running
        assert workers.draw(jobs) == [job.path for job in jobs]
        assert not workers.running  # ended and reaped by draw
    pids = {int(job.path.read_text()) for job in jobs}
    # three processes, none of them this one: the figure process and the two it forked
    # (largest first to the least loaded: {5}, {2.5}, {1, 1, 1})
    assert len(pids) == 3 and os.getpid() not in pids
    assert all(_gone(pid) for pid in pids)


@pytest.mark.parametrize("count", [2, 0], ids=["processes", "here"])
def test_a_job_gets_the_data_of_the_jobs_it_uses(tmp_path, count):
    """The overview's pattern: jobs drawn in two processes hand their data (pixels) to a job
    that uses them, run in the figure process once they are done; only paths come back."""
    tiles = [Tile(tmp_path / f"{i}.txt", 10 * i, weight) for i, weight in enumerate((2.0, 1.0, 1.0))]
    jobs = [*tiles, Combine(tmp_path / "combined.json", uses=(2, 0))]
    with FigureWorkers(count) as workers:
        figure_process = workers._pid
        assert workers.draw(jobs) == [job.path for job in jobs]
    combined = json.loads((tmp_path / "combined.json").read_text())
    pids = [int(tile.path.read_text()) for tile in tiles]
    assert combined["data"] == [[pids[2], 20], [pids[0], 0]]  # in the order of its uses
    if count:  # {2.0} in the figure process, {1.0, 1.0} in its helper; the combination there
        assert combined["pid"] == figure_process == pids[0] != pids[1] == pids[2]
    else:
        assert combined["pid"] == os.getpid() and set(pids) == {os.getpid()}
    with pytest.raises(ValueError, match=r"^figure job 0 uses \(1,\): only jobs before it$"):
        run_in_order([Combine(tmp_path / "early.json", uses=(1,)), tiles[0]])


def test_the_preparation_stops_when_the_figures_are_handed_over(tmp_path):
    """``prepare`` runs while the process would wait, and is told when the jobs are there
    (it stops, and the jobs are drawn at once, not after it)."""
    seen = tmp_path / "prepare.txt"
    with FigureWorkers(2, Prepare(seen)) as workers:
        deadline = time.monotonic() + 20.0
        while not seen.exists() and time.monotonic() < deadline:
            time.sleep(0.005)
        assert seen.read_text() == "waiting"  # nothing handed over yet
        started = time.monotonic()
        assert workers.draw([Write(tmp_path / "a.txt")]) == [tmp_path / "a.txt"]
        assert time.monotonic() - started < 15.0  # not the preparation's 20 s
    assert seen.read_text() == "stopped"


def test_without_processes_the_jobs_run_here(tmp_path):
    jobs = [Write(tmp_path / f"{i}.txt") for i in range(2)]
    with FigureWorkers(0) as workers:
        assert not workers.running and workers.draw(jobs) == [job.path for job in jobs]
    assert {int(job.path.read_text()) for job in jobs} == {os.getpid()}


@pytest.mark.parametrize("heavy_fails", [True, False], ids=["figure-process", "helper"])
def test_a_jobs_exception_is_raised_here(tmp_path, heavy_fails):
    jobs = [Fail(5.0), Write(tmp_path / "a.txt")] if heavy_fails else [Write(tmp_path / "a.txt", 5.0), Fail()]
    with FigureWorkers(2) as workers, pytest.raises(ValueError, match="^figure 3: no data$"):
        workers.draw(jobs)


@pytest.mark.parametrize("heavy_dies", [True, False], ids=["figure-process", "helper"])
def test_a_killed_process_is_one_line_naming_it(tmp_path, heavy_dies):
    """The heaviest job is drawn by the figure process itself, the other by a helper it forks."""
    jobs = [Die(5.0), Write(tmp_path / "a.txt")] if heavy_dies else [Write(tmp_path / "a.txt", 5.0), Die()]
    with FigureWorkers(2) as workers:
        with pytest.raises(FigureProcessDied) as died:
            workers.draw(jobs)
    message = str(died.value)
    assert "\n" not in message
    assert message.startswith("the figure process (pid ") and message.endswith(
        ") was ended by SIGKILL (killed) before it sent its figures")


def test_leaving_early_kills_the_waiting_process():
    with FigureWorkers(2) as workers:
        pid = workers._pid
        assert pid is not None and not _gone(pid)
    assert _gone(pid)  # killed and reaped: no zombie either
    with FigureWorkers(2) as workers:  # a run with no figure to draw (no roles, no plots)
        pid = workers._pid
        assert workers.draw([]) == [] and not workers.running
    assert pid is not None and _gone(pid)


def test_the_figure_process_does_not_hold_the_runs_output_lock(tmp_path):
    """A run's process that dies (an FMU crashes it) leaves the figure process alive for a
    moment: it must not keep the output folder locked (flock is shared across fork), or
    the supervisor could not release the folder and remove its stage."""
    held = OutputDirectory(tmp_path / "out")
    held.acquire()
    with FigureWorkers(2) as workers:
        assert workers.running
        os.close(held._fd)  # this process "dies" holding the lock: only the figure process has a copy
        held._fd = None
        atomic._HELD_LOCKS.clear()
        with OutputDirectory(tmp_path / "out"):  # free: the figure process dropped its copy at once
            pass


def test_an_interrupt_while_drawing_ends_the_figure_processes(tmp_path):
    late = tmp_path / "late.txt"
    with interrupts.handle_signals():
        with FigureWorkers(2) as workers:
            pid = workers._pid
            with pytest.raises(interrupts.Interrupted):
                workers.draw([InterruptRun(os.getpid(), late)])
    assert pid is not None and _gone(pid) and not late.exists()


def test_the_figure_count_comes_from_the_environment(monkeypatch):
    monkeypatch.setenv(WORKERS_ENV, "3")
    assert default_count() == 3
    monkeypatch.setenv(WORKERS_ENV, "two")
    with pytest.raises(ValueError, match=r"^EHSS_FMI_FIGURE_WORKERS='two': must be a non-negative integer"):
        default_count()


def test_figure_processes_write_the_files_the_run_process_writes(project_fmus, tmp_path, monkeypatch):
    scenario = load_scenario(scenario_copy(tmp_path, "paper_step_200kg", project_fmus, short))
    writers = tmp_path / "writers.txt"  # the pid of the process that saved each figure
    save = figures.save_figure

    def save_and_note(fig, path, dpi=110):
        with writers.open("a") as note:
            note.write(f"{os.getpid()}\n")
        return save(fig, path, dpi)

    def run(folder: str, **options):
        writers.write_text("")
        outputs = run_scenario(scenario, tmp_path / folder, build=False, **options)
        return outputs, {int(pid) for pid in writers.read_text().split()}

    monkeypatch.setattr(figures, "save_figure", save_and_note)
    here, here_pids = run("here")
    forked, forked_pids = run("forked", figure_workers=2)
    assert here_pids == {os.getpid()} and len(forked_pids) == 2 and os.getpid() not in forked_pids
    assert [f.relative_to(tmp_path / "forked") for f in forked.files] == [
        f.relative_to(tmp_path / "here") for f in here.files]
    names = {f.relative_to(tmp_path / "here").as_posix() for f in here.files}
    assert {"figures/overview.png", "figures/s.png", "figures/position.png"} <= names and len(names) == 11
    for name in names - {"summary.json"}:  # the summary holds the run's wall time
        assert (tmp_path / "here" / name).read_bytes() == (tmp_path / "forked" / name).read_bytes(), name
    summaries = [json.loads((tmp_path / d / "summary.json").read_text()) for d in ("here", "forked")]
    for summary in summaries:
        summary["outcome"].pop("wall_time_s")
    assert summaries[0] == summaries[1]
    # a result larger than the limit is not copied to a figure process: drawn here
    monkeypatch.setattr(run_module, "FIGURE_PROCESS_BYTES", here.result.nbytes - 1)
    large, large_pids = run("large", figure_workers=2)
    assert large_pids == {os.getpid()} and len(large.files) == 11
    assert (tmp_path / "large" / "figures" / "s.png").read_bytes() == (tmp_path / "here" / "figures" / "s.png").read_bytes()


def test_no_figures_from_the_command_line_or_the_scenario(project_fmus, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    scenario = scenario_copy(tmp_path, "paper_step_200kg", project_fmus, short)
    assert main(["run", str(scenario), "--out", "cli", "--quiet", "--no-figures"]) == 0
    assert sorted(p.name for p in (tmp_path / "cli").iterdir()) == ["manifest.json", "results.csv", "summary.json"]
    edit = lambda text: short(text).replace("[output]\n", "[output]\nfigures = false\n")  # noqa: E731
    loaded = load_scenario(scenario_copy(tmp_path, "paper_step_200kg", project_fmus, edit))
    assert loaded.output.figures is False and loaded.with_outputs(["plant.x"]).output.figures is False
    outputs = run_scenario(loaded, tmp_path / "toml", build=False, figure_workers=2)
    assert sorted(p.name for p in (tmp_path / "toml").iterdir()) == ["manifest.json", "results.csv", "summary.json"]
    assert (tmp_path / "toml" / "results.csv").read_bytes() == (tmp_path / "cli" / "results.csv").read_bytes()
    assert outputs.summary["metrics"]["max_abs_u"] > 0


def test_output_figures_must_be_a_boolean(tmp_path):
    text = (SCENARIOS / "paper_step_200kg.toml").read_text().replace("[output]\n", '[output]\nfigures = "no"\n')
    with pytest.raises(ScenarioFormatError, match=r"output\.figures = \"?no\"?: must be true or false"):
        parse_scenario(text, tmp_path / "x.toml")
