"""What a new user reads when something is wrong or expected: one line per problem, a
"did you mean" for a misspelt key (and no second "required" line for the key it meant),
the unreadable file named as given, no staging folder names, notes shown once."""

from __future__ import annotations

import logging

import pytest

from ehss_fmi.atomic import public_paths
from ehss_fmi.master import Problem, SystemConsistencyError
from ehss_fmi.notes import NOTE, NoteFilter
from ehss_fmi.scenario import ScenarioFormatError, load_scenario, parse_scenario

BASE = """
[scenario]
name = "s"
[components.plant]
fmu = "p.fmu"
[experiment]
stop = 1.0
communication_step = 0.1
"""


def _problems(text: str, tmp_path) -> list[str]:
    with pytest.raises(ScenarioFormatError) as info:
        parse_scenario(text, tmp_path / "s.toml")
    return [str(p) for p in info.value.problems]


def test_a_misspelt_key_is_one_line_with_did_you_mean(tmp_path):
    assert _problems(BASE.replace("stop = 1.0", "stpo = 1.0"), tmp_path) == [
        "s.toml: experiment.stpo = 1.0: unknown key (did you mean 'stop'? allowed: abs_tolerance, "
        "algorithm, communication_step, error_outputs, loop_max_iterations, loop_tolerance, min_step, "
        "order, start, stop, tolerance)"]
    # a misspelt required key of a component, and an unknown key with no close match
    text = BASE.replace('fmu = "p.fmu"', 'fmuu = "p.fmu"\ncolour = 1')
    problems = _problems(text, tmp_path)
    assert len(problems) == 2 and "did you mean 'fmu'?" in problems[0]
    assert problems[1].startswith("s.toml: components.plant.colour = 1: unknown key (allowed:")
    # no close match: the required key is still reported
    assert _problems(BASE.replace("stop = 1.0", "zzz = 1.0"), tmp_path)[-1] == "s.toml: experiment.stop: required"


def test_an_unreadable_file_is_named_as_given_without_a_placeholder(tmp_path):
    missing = tmp_path / "scenarios" / "paper_step_200.toml"
    with pytest.raises(ScenarioFormatError) as info:
        load_scenario(missing)
    assert str(info.value) == f"{missing}: cannot read: No such file or directory"


def test_one_inconsistency_is_one_line_several_are_listed():
    one = SystemConsistencyError([Problem("connections[2].target", "no variable 'P_X'")])
    assert str(one) == "inconsistent co-simulation system: connections[2].target: no variable 'P_X'"
    two = SystemConsistencyError([Problem("a", "x"), Problem("b", "y")])
    assert str(two).splitlines() == ["inconsistent co-simulation system (2 problems):", "  a: x", "  b: y"]


@pytest.mark.parametrize(("text", "shown"), [
    ("10 B free in out/.long.stage-3llz8i_n: record", "10 B free in out/long: record"),
    ("/tmp/x/.run.stage-ab_9/results.csv (-> /a/.x.old-12)", "/tmp/x/run/results.csv (-> /a/x)"),
    ("'.run.stage-ab'", "'run'"),
    ("out/.hidden/results.csv", "out/.hidden/results.csv"),  # a user's hidden folder stays
])
def test_staging_folders_are_shown_as_the_folder_they_become(text, shown):
    assert public_paths(text) == shown


def test_notes_are_shown_once_and_other_info_records_not():
    seen = []

    class Keep(logging.Handler):
        def emit(self, record):
            seen.append(f"{record.levelname}: {record.getMessage()}")

    handler = Keep()
    handler.addFilter(NoteFilter())
    log = logging.getLogger("ehss_fmi.test_notes")
    log.addHandler(handler)
    log.setLevel(logging.INFO)
    log.propagate = False
    try:
        for _ in range(3):  # e.g. export-ssp validating twice, reproduce running 5 scenarios
            log.info("components.plant.inputs.F_ext: unconnected input keeps the value 0.0", extra=NOTE)
        log.info("installed the native loader")  # an INFO record that is no note
        log.warning("may be wrong")
        log.warning("may be wrong")  # warnings are not deduplicated here
    finally:
        log.removeHandler(handler)
    assert seen == ["note: components.plant.inputs.F_ext: unconnected input keeps the value 0.0",
                    "WARNING: may be wrong", "WARNING: may be wrong"]


def test_a_missing_fmu_that_is_not_ours_says_so(tmp_path):
    from ehss_fmi.run import prepare_fmus

    (tmp_path / "build").mkdir()
    vendor = parse_scenario(BASE.replace('fmu = "p.fmu"', 'fmu = "build/Vendor.fmu"'), tmp_path / "v.toml")
    with pytest.raises(ScenarioFormatError) as info:
        prepare_fmus(vendor)  # nothing to build: not a project FMU
    assert str(info.value).startswith(f"{tmp_path / 'v.toml'}: components.plant.fmu: no such FMU file "
                                      f"({tmp_path / 'build' / 'Vendor.fmu'}); it is not one of the project's FMUs")
    assert "build or copy it there first" in str(info.value)
    typo = parse_scenario(BASE.replace('fmu = "p.fmu"', 'fmu = "typo/EhssPlant.fmu"'), tmp_path / "t.toml")
    with pytest.raises(ScenarioFormatError, match=r"its folder .*typo does not exist \(the project's FMUs are "
                                                  r"built when missing, but only in an existing folder"):
        prepare_fmus(typo)
    assert not (tmp_path / "typo").exists()
