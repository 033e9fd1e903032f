"""Class 2: SIGINT and SIGTERM stop a run at a communication point, cleanly.

The signal is sent once every FMU of the run is extracted (the simulation is under
way; a 20 s scenario takes minutes, so it cannot have finished): the CLI must report
``interrupted at t = <t> s`` with 0 <= t < 20 on a communication point (a multiple of
the 1e-4 s step), exit 128 + the signal number, print no traceback, free its FMUs
(no extraction folder left in its private TMPDIR) and write no output folder.
"""

from __future__ import annotations

import re
import signal
import subprocess
import sys
import textwrap

import pytest

from faults_helpers import (TRACEBACK, environment, extraction_dirs, interrupt_while_simulating,
                            write_scenario)


@pytest.mark.parametrize("signum, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_signal_while_simulating_stops_at_a_communication_point(fmus, tmp_path, signum, code):
    scenario = write_scenario(tmp_path, fmus, stop=20.0)
    done = interrupt_while_simulating(["run", str(scenario), "--out", "out", "--quiet"],
                                      tmp_path, tmp_path / ".tmp", signum)
    assert done.returncode == code, done.stderr
    assert TRACEBACK not in done.stderr and "fatal" not in done.stderr.lower()
    match = re.search(r"ehss-fmi run: interrupted at t = ([0-9.e+-]+) s \((SIGINT|SIGTERM)\)", done.stderr)
    assert match, done.stderr
    t = float(match.group(1))
    assert 0.0 <= t < 20.0
    assert abs(t / 1e-4 - round(t / 1e-4)) < 1e-3  # printed with 6 significant digits
    assert match.group(2) == signal.Signals(signum).name
    assert extraction_dirs(tmp_path / ".tmp") == []
    assert not (tmp_path / "out").exists() and not list(tmp_path.glob(".out*"))


def test_interrupt_while_figures_are_drawn_gives_no_traceback(fmus, tmp_path):
    """SIGINT arrives while the second figure is drawn (sent by a wrapped save_figure), the
    figures drawn in the run's process (``EHSS_FMI_FIGURE_WORKERS=0``; the figure process:
    tests/run/test_figure_workers.py)."""
    scenario = write_scenario(tmp_path, fmus)
    script = textwrap.dedent(f"""
        import os, signal, sys
        from ehss_fmi import figures
        original, count = figures.save_figure, [0]
        def save_and_interrupt(fig, path):
            count[0] += 1
            if count[0] == 2:
                os.kill(os.getpid(), signal.SIGINT)
            return original(fig, path)
        figures.save_figure = save_and_interrupt
        from ehss_fmi.cli import main
        sys.exit(main(["run", {str(scenario)!r}, "--out", "out", "--quiet"]))
    """)
    done = subprocess.run([sys.executable, "-c", script], cwd=tmp_path, capture_output=True, text=True,
                          env=environment(tmp_path / ".tmp", {"EHSS_FMI_FIGURE_WORKERS": "0"}), timeout=300)
    assert done.returncode == 130, done.stderr
    assert TRACEBACK not in done.stderr
    # the run had ended (stop = 0.02 s): the line says what was going on
    assert done.stderr.strip() == "ehss-fmi run: interrupted at t = 0.02 s, while writing the outputs (SIGINT)"
    assert not (tmp_path / "out").exists() and not list(tmp_path.glob(".out*"))


def test_the_master_polls_the_request_between_steps(fmus, tmp_path):
    """In-process: a request made by an observer at step 37 stops the run after it."""
    from ehss_fmi import interrupts
    from ehss_fmi.scenario import load_scenario

    scenario = load_scenario(write_scenario(tmp_path, fmus))

    class RequestAt:
        def variables(self):
            return ()

        def start(self, binding):
            pass

        def observe(self, n, t):
            if n == 37:
                interrupts._handler(signal.SIGTERM, None)

        def finish(self, steps, t):
            raise AssertionError("a stopped run is not finished")

    with interrupts.handle_signals():
        with pytest.raises(interrupts.Interrupted) as stop:
            with scenario.execution([RequestAt()]) as execution:
                execution.run()
    assert stop.value.signum == signal.SIGTERM and stop.value.exit_code == 143
    assert stop.value.time == pytest.approx(37 * 1e-4, abs=1e-15)
    assert all(i.closed for i in execution.closed_instances)
    assert interrupts.requested() == 0
