"""Issue 21, what an FMU sends back is untrusted data: nan and inf in results, a warning on
every step, escape sequences in its log.

The FMU is our own probe (``probe_fmu.c``, built here): a 1 mm step response whose outputs
turn nan, +-inf or +-1e308 from a chosen time, and that can warn on every step, with long,
distinct or escape-laden messages, or fail. Expected values are those of its equations
(``probe_fmus.py``), not of the code under test.
"""

from __future__ import annotations

import json
import math
import re
import warnings

import numpy as np
import pytest

from ehss_fmi.atomic import finite_json, json_text
from ehss_fmi.terminal import escape_controls
from faults_helpers import TRACEBACK, cli, error_lines
from probe_fmus import build_probe_fmu, probe_scenario


@pytest.fixture(scope="module")
def probe(tmp_path_factory):
    from cfmus.kit import compiler

    if compiler() is None:
        pytest.skip("no C compiler: the probe FMU cannot be built")
    return build_probe_fmu(tmp_path_factory.mktemp("probe_fmu"))


def _strict(path):
    """summary.json parsed as standard JSON: a NaN or Infinity token fails."""
    def refuse(token):
        raise AssertionError(f"{path}: {token} is not JSON")
    return json.loads(path.read_text(), parse_constant=refuse)


def _run(scenario, out, figures=False):
    from ehss_fmi.run import run_scenario
    from ehss_fmi.scenario import load_scenario

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # numpy/matplotlib warnings about the values: none
        return run_scenario(load_scenario(scenario), out, figures=figures)


# --------------------------------------------------------------------------- values


def test_nan_from_5_ms_keeps_the_results_and_says_why_each_metric_is_null(probe, tmp_path):
    scenario = probe_scenario(tmp_path, probe, bad_kind=1, bad_from=0.005)
    done = cli("run", str(scenario), "--out", "out", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert TRACEBACK not in done.stderr and "RuntimeWarning" not in done.stderr
    assert "internal error" not in done.stderr
    summary = _strict(tmp_path / "out" / "summary.json")
    assert all(v is None for v in summary["metrics"].values())
    assert set(summary["metrics_invalid"]) == set(summary["metrics"])
    assert summary["metrics_invalid"]["settling_time"] == \
        "plant.x (position) is not finite (nan) from t = 0.005 s"
    rows = (tmp_path / "out" / "results.csv").read_text().splitlines()
    assert len(rows) == 1 + 201  # header, t = 0 .. 0.02 s in 200 steps: kept
    assert rows[50].split(",")[1] != "nan" and rows[51].split(",")[1] == "nan"  # x from t = 0.005 s
    (line,) = [l for l in done.stderr.splitlines() if "metric(s) not computed" in l]
    assert "9 metric(s) not computed" in line and "the results are kept" in line


@pytest.mark.parametrize("kind, token", [(2, "+inf"), (3, "-inf")])
def test_infinite_values_give_null_metrics_with_a_reason_and_standard_json(probe, tmp_path, kind, token):
    outputs = _run(probe_scenario(tmp_path, probe, bad_kind=kind, bad_from=0.01, bad_outputs=4), tmp_path / "out")
    summary = _strict(tmp_path / "out" / "summary.json")
    assert summary["metrics_invalid"] == {m: f"plant.u (current) is not finite ({token}) from t = 0.01 s"
                                          for m in ("max_abs_u", "chattering_index", "u_sign_changes")}
    # the other metrics come from finite signals: the step response's own values
    x_final = 1e-3 * (1 - math.exp(-0.02 / 0.02))
    assert summary["metrics"]["steady_state_error"] == pytest.approx(1e-3 - x_final, rel=1e-12)
    assert summary["metrics"]["max_abs_P_L"] == pytest.approx(1e8 * x_final, rel=1e-12)
    assert outputs.summary["metrics"]["max_abs_u"] is None


def test_values_near_overflow_are_computed_drawn_and_stay_finite(probe, tmp_path):
    """+-1e308 alternating per step from t = 0.01 s on u only: differences overflow."""
    _run(probe_scenario(tmp_path, probe, bad_kind=4, bad_from=0.01, bad_outputs=4), tmp_path / "out", figures=True)
    summary = _strict(tmp_path / "out" / "summary.json")
    assert summary["metrics"]["max_abs_u"] == 1e308 and summary["metrics_invalid"] == {}
    # the sum of |du|/peak: 100 steps of 2 (from +1e308 to -1e308 and back) plus the jump
    # from ~0 into the first 1e308: 0.5 * (1 + 2 * 100) within float rounding
    assert summary["metrics"]["chattering_index"] == pytest.approx(0.5 * (1 + 2 * 100), rel=1e-9)
    assert (tmp_path / "out" / "figures" / "position.png").stat().st_size > 5000


def test_json_of_non_finite_numbers_is_standard():
    data = {"a": math.nan, "b": [math.inf, -math.inf, 1.5], "c": {"d": np.float64("inf")}}
    assert finite_json(data) == {"a": "nan", "b": ["inf", "-inf", 1.5], "c": {"d": "inf"}}
    assert json.loads(json_text(data), parse_constant=lambda t: pytest.fail(t)) == finite_json(data)


# --------------------------------------------------------------------------- messages


def test_a_warning_on_every_step_is_shown_once_counted_and_logged_in_full(probe, tmp_path):
    scenario = probe_scenario(tmp_path, probe, stop=0.1, warn_every=1, figures=False)
    done = cli("run", str(scenario), "--out", "out", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert done.stderr.count("probe warning") == 1  # not 2002 lines: once, not twice
    assert "returned warning" not in done.stderr
    assert ("ehss-fmi run: note: the FMUs sent 1000 message(s), 1 distinct: each shown once; "
            "all of them are in out/fmu.log") in done.stderr
    log = (tmp_path / "out" / "fmu.log").read_text().splitlines()
    assert log[0] == "#1 warning: plant: [warning] logStatusWarning: probe warning" + "." * 27
    assert log[-1] == "#1 came 1000 times" and len(log) == 2
    assert "fmu.log" in json.loads((tmp_path / "out" / "manifest.json").read_text())["files"]


def test_long_and_distinct_warnings_are_capped_on_the_terminal(probe, tmp_path):
    """100 distinct warnings of 100 000 characters: 10 shown, each cut to 500 characters."""
    scenario = probe_scenario(tmp_path, probe, stop=0.01, warn_every=1, warn_distinct=1, warn_bytes=100_000,
                              figures=False)
    done = cli("run", str(scenario), "--out", "out", cwd=tmp_path)
    assert done.returncode == 0, done.stderr[-500:]
    shown = [line for line in done.stderr.splitlines() if "probe warning at step" in line]
    # FMPy's logger proxy formats into a 2 kB buffer: each message arrives as 2082 characters
    assert len(shown) == 10 and all(len(line) < 700 and line.endswith("(2082 characters)") for line in shown)
    assert len(done.stderr) < 10_000  # not 100 x 100 kB
    assert "plant: further distinct messages of this FMU are not shown here" in done.stderr
    assert "100 message(s), 100 distinct: each shown once (90 not shown)" in done.stderr
    log = (tmp_path / "out" / "fmu.log").read_text()
    assert log.count("probe warning at step") == 100 and "probe warning at step 100..." in log
    assert len(log) > 100 * 2082  # each in full


def test_control_characters_from_an_fmu_never_reach_the_terminal_raw(probe, tmp_path):
    """Two warnings, then an error at step 3, all with ESC, OSC, CR, C1 CSI and U+202E."""
    scenario = probe_scenario(tmp_path, probe, warn_every=1, escapes=1, fail_step=3, figures=False)
    done = cli("run", str(scenario), "--out", "out", "--quiet", cwd=tmp_path)
    assert done.returncode == 1
    shown = " \\x1b[31mred\\x1b[0m \\x1b]0;pwned\\x07 over\\rwritten \\x9b31m \\u202ereversed"
    (line,) = error_lines(done.stderr, "run")
    assert "fmi2DoStep returned error at t=0.0002 s; last FMU log messages:" in line
    error = done.stderr[done.stderr.index(line):]  # the FMU's last messages follow the line
    assert "probe failure" + shown + " at step 3" in error and "probe warning" + shown in error
    assert not re.search("[\x00-\x09\x0b-\x1f\x7f-\x9f\u202e]", done.stderr)
    assert not (tmp_path / "out").exists()


def test_an_isolated_fmu_warns_and_fails_through_the_same_status_policy(probe, caplog):
    """fmi2Warning with a message of its own from the probe's doSteps 1 and 2, fmi2Error
    from the 3rd: in process and isolated (``isolate = true``: the child reports the
    statuses, the parent applies FmuInstance._warned/_fail) the same FmuCallError (text,
    function, status, time, the FMU's log) and the same records on the master's logger
    (the FMU's messages as warnings and the error; each warning status explained by the
    FMU's own message, so only at DEBUG: not said twice)."""
    import logging

    from ehss_fmi.master import Component, Execution, Experiment, FmuCallError, System

    seen = []
    for isolate in (False, True):
        system = System([Component("plant", probe, {"warn_every": 1, "fail_step": 3}, isolate=isolate)])
        caplog.clear()
        with caplog.at_level(logging.DEBUG, logger="ehss_fmi.master.fmi"):
            with pytest.raises(FmuCallError) as info:
                with Execution(system, Experiment(stop=0.01, step=1e-3)) as run:
                    run.run()
        records = [(r.levelno, r.getMessage()) for r in caplog.records if r.name == "ehss_fmi.master.fmi"]
        err = info.value
        # the C kernel runs the in-process steps and reports a segment's warning statuses
        # after it (FmuInstance._warned): the same records, the DEBUG ones later, naming a later message
        said = sorted(m for level, m in records if level >= logging.WARNING)
        quiet = [(level, m.split(": [")[0]) for level, m in records if "returned warning" in m]
        seen.append((str(err), err.function, err.status, err.time, err.log, said, quiet))
    assert seen[0] == seen[1]
    text, function, status, time, log, said, quiet = seen[1]
    warning = "[warning] logStatusWarning: probe warning" + "." * 27  # 40 characters, as the probe pads
    failure = "[error] logStatusError: probe failure at step 3"
    assert (function, status, time) == ("fmi2DoStep", 3, 0.002)
    assert log == (warning, warning, failure)
    assert text == f"component 'plant': fmi2DoStep returned error at t=0.002 s; last FMU log messages:\n    " + \
        "\n    ".join(log)
    assert said == sorted([f"plant: {warning}", f"plant: {warning}", f"plant: {failure}"])
    assert quiet == [(logging.DEBUG, "plant: fmi2DoStep returned warning at t=0.0"),
                     (logging.DEBUG, "plant: fmi2DoStep returned warning at t=0.001")]


@pytest.mark.parametrize("raw, shown", [
    ("\x1b[2J", "\\x1b[2J"), ("a\rb", "a\\rb"), ("a\nb", "a\\nb"), ("\x00\x07\x08\x7f", "\\x00\\x07\\x08\\x7f"),
    ("\u009b1m", "\\x9b1m"), ("\u202e\u2066\u200f\u2028", "\\u202e\\u2066\\u200f\\u2028"), ("tab\t", "tab\\t"),
    ("plain é ✓ 中", "plain é ✓ 中"),
])
def test_escape_controls_covers_c0_c1_and_bidirectional_controls(raw, shown):
    assert escape_controls(raw) == shown
    assert escape_controls("x\n\x1b", keep="\n") == "x\n\\x1b"


def test_the_fmu_log_file_is_capped(tmp_path):
    import logging

    from ehss_fmi.master.fmi import FMU_RECORD, FmuLogFile

    handler = FmuLogFile(tmp_path / "fmu.log", limit=1000)
    for i in range(50):
        record = logging.LogRecord("ehss_fmi.master.fmi", logging.WARNING, __file__, 1, "%s", (f"m{i:02d}" * 10,), None)
        setattr(record, FMU_RECORD, ("plant", 1, "cat", f"m{i}"))
        handler.emit(record)
    handler.close()
    text = (tmp_path / "fmu.log").read_text()
    lines = text.splitlines()
    assert len(text) <= 1000 + 200 and lines[-1].startswith("... ")
    kept = len(lines) - 1
    assert lines[-1] == f"... {50 - kept} more distinct message(s) not written (the limit of 1000 bytes of this file)"
