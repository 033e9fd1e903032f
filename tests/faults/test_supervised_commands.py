"""A crash in ``export-ssp``'s check and in ``reproduce`` (issue 16 item 2), as the
matrix of tests/faults/test_faulty_fmus.py checks ``run``, ``validate`` and ``sweep``:
one line, exit status 1, no output and nothing left behind (no stage, lock, temporary
archive or extraction folder)."""
from __future__ import annotations

import subprocess
import sys
import textwrap

from cfmus.kit import Fault, Phase
from faults_helpers import TRACEBACK, cli, environment, error_lines, mini


def test_a_crash_in_the_check_of_export_ssp_gives_one_line_and_writes_nothing(cfmu_kit, tmp_path):
    """export-ssp first instantiates and initializes the system (its check): the faulty
    plant's SIGSEGV in fmi2ExitInitializationMode is the supervisor's line, no archive."""
    scenario = mini(tmp_path, cfmu_kit.faulty(2), fault=int(Fault.SEGV), fault_phase=int(Phase.INITIALIZE))
    done = cli("export-ssp", str(scenario), "-o", "system.ssp", cwd=tmp_path)
    assert done.returncode == 1, done.stderr
    assert TRACEBACK not in done.stderr
    (line,) = error_lines(done.stderr, "export-ssp")
    assert line == (f"ehss-fmi export-ssp: error: {scenario}: component plant crashed the process in "
                    "fmi2ExitInitializationMode at t = 0 s: SIGSEGV (segmentation fault)"), line
    assert sorted(p.name for p in tmp_path.iterdir()) == [".tmp", "mini.toml"]
    assert list((tmp_path / ".tmp").iterdir()) == []  # no extraction or export folder


def test_a_crash_during_reproduce_gives_one_line_and_publishes_nothing(tmp_path):
    """reproduce's first scenario crashes its process once the output's stage exists (a
    stand-in for an FMU's SIGSEGV: run_scenario, wrapped, kills the supervised child)."""
    script = textwrap.dedent(f"""
        import os, signal, sys
        from ehss_fmi import reproduce
        real, calls = reproduce.run_scenario, []
        def crashing(scenario, *args, **kwargs):
            calls.append(scenario.name)
            if len(calls) == 1:
                os.kill(os.getpid(), signal.SIGSEGV)
            return real(scenario, *args, **kwargs)
        reproduce.run_scenario = crashing
        from ehss_fmi.cli import main
        sys.exit(main(["reproduce", "--out", "out", "--quiet"]))
    """)
    (tmp_path / ".tmp").mkdir()
    done = subprocess.run([sys.executable, "-c", script], cwd=tmp_path, capture_output=True, text=True,
                          env=environment(tmp_path / ".tmp"), timeout=600)
    assert done.returncode == 1, done.stderr
    assert TRACEBACK not in done.stderr
    (line,) = error_lines(done.stderr, "reproduce")
    # no FMI call under way (the stand-in crashes between them): the supervisor says so
    assert line == ("ehss-fmi reproduce: error: the process died outside any FMI call: SIGSEGV "
                    "(segmentation fault); out was not created"), line
    assert sorted(p.name for p in tmp_path.iterdir()) == [".tmp"]  # no out, stage or lock
    assert list((tmp_path / ".tmp").iterdir()) == []
