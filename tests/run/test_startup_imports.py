"""What ``ehss-fmi run`` imports: the process that parses the command line (and, when
the run is supervised, only waits for the child) imports neither numpy nor FMPy, and a
run imports no module of another command or of a feature it does not use. Start-up time
is module imports for the most part (docs/master.md, "Start-up"); this keeps a module
from coming back unnoticed, without timing anything."""

from __future__ import annotations

import json
import os
import subprocess
import sys

from run_helpers import ROOT, scenario_copy

# The parent of a supervised run: argparse, the light part of the master (Algorithm)
# and the archive limits, nothing that loads FMUs.
NOT_WHEN_PARSED = ("numpy", "fmpy", "lxml", "ehss_fmi.master.fmi", "ehss_fmi.master.system",
                   "ehss_fmi.master.execution", "ehss_fmi.run", "ehss_fmi.scenario")

# A run of a scenario of the project's FMI 2.0 FMUs, without figures: no other command's
# modules (ssp, sweep but its argument parser, validate, reproduce), no FMI 3.0 builder,
# no plotting, Dask, scipy or progress bars, and none of the master's options it does not
# use (isolated FMUs, real-time pacing, variable steps).
NOT_WHEN_RUN = ("matplotlib", "scipy", "dask", "distributed", "tqdm", "pythonfmu3",
                "ehss_fmi.fmu.build3", "ehss_fmi.ssp", "ehss_fmi.validation", "ehss_fmi.reproduce",
                "ehss_fmi.disturbance", "ehss_fmi.claims", "ehss_fmi.sweep.runner", "ehss_fmi.sweep.execute",
                "ehss_fmi.master.isolation", "ehss_fmi.master.pacing", "ehss_fmi.master.variable_step")

_CODE = """
import json, sys
from ehss_fmi import cli
cli.make_parser().parse_args(["run", "x.toml", "--quiet"])
parsed = sorted(sys.modules)
code = cli.main(["run", sys.argv[1], "--quiet", "--no-figures", "--stop", "1e-3", "--out", sys.argv[2]])
print(json.dumps({"parsed": parsed, "ran": sorted(sys.modules), "code": code}))
"""


def _imported(names: list[str], forbidden: tuple[str, ...]) -> list[str]:
    return [n for n in names if any(n == f or n.startswith(f + ".") for f in forbidden)]


def test_run_imports_only_what_it_uses(project_fmus, tmp_path):
    scenario = scenario_copy(tmp_path, "paper_step_200kg", project_fmus)
    env = dict(os.environ, EHSS_FMI_SUPERVISE="0",  # the run in this process: its modules seen
               PYTHONPATH=os.pathsep.join([str(ROOT / "src"), os.environ.get("PYTHONPATH", "")]))
    done = subprocess.run([sys.executable, "-c", _CODE, str(scenario), str(tmp_path / "out")],
                          capture_output=True, text=True, env=env, timeout=300)
    assert done.returncode == 0, done.stderr
    seen = json.loads(done.stdout)
    assert seen["code"] == 0 and (tmp_path / "out" / "results.csv").is_file()
    assert _imported(seen["parsed"], NOT_WHEN_PARSED) == []
    assert "ehss_fmi.master.experiment" in seen["parsed"]  # --algorithm's choices
    assert _imported(seen["ran"], NOT_WHEN_RUN) == []
    # the run did load what it needs (the lists above are not vacuous)
    assert {"numpy", "fmpy", "ehss_fmi.master.execution", "ehss_fmi.fmu.rebuild", "pythonfmu"} <= set(seen["ran"])


def test_the_collector_paused_at_start_runs_again_after_it():
    """entry() pauses the cyclic garbage collector while the command's modules import; the
    resume freezes what start-up made (later collections skip it) and enables it again,
    once; a collector the user had disabled stays disabled."""
    import gc

    from ehss_fmi import cli

    assert gc.isenabled() and not cli._COLLECTOR_PAUSED
    frozen = gc.get_freeze_count()
    try:
        cli._pause_collector()
        assert not gc.isenabled()
        cli._resume_collector()
        assert gc.isenabled() and gc.get_freeze_count() > frozen
        gc.unfreeze()
        cli._resume_collector()  # nothing paused: nothing frozen
        assert gc.isenabled() and gc.get_freeze_count() == 0
        gc.disable()
        cli._pause_collector()
        cli._resume_collector()
        assert not gc.isenabled()
    finally:
        gc.unfreeze()
        gc.enable()
        cli._COLLECTOR_PAUSED.clear()
