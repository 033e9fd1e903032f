"""FMUs as other tools write them (issue 19 item 7), with the C test FMU kit (tests/cfmus):
an FMU that asks to terminate (FMI 2.0 and 3.0), one that refuses a step past its stopTime
by one ulp (20-sim's), one whose logger calls carry another componentEnvironment and
instance name (20-sim's), a model description FMPy's validator flags (Simulink FMI Kit's
continuous Enumeration), and zip archives with duplicate entries.

Expected values are computed by hand from the kit's equations (``Real_integral += h *
Real_input`` per step, ``Integer_counter += 1`` per step) and compared with
``fmpy.simulate_fmu`` on the same FMU where FMPy runs it."""

from __future__ import annotations

import logging
import zipfile

import fmpy
import numpy as np
import pytest
from fmpy.model_description import ValidationError

from cfmus.kit import Capabilities, Var, build_fmu, feedthrough
from ehss_fmi.master import Component, Experiment, FmuCallError, Recorder, System, simulate
from ehss_fmi.master.errors import FmuLoadError
from ehss_fmi.master.fmi import describe_fmu, final_step, open_fmu

U = 2.0  # Real_input / Float64_input of every run here


def _run(path, fmi_version, stop=1.0, step=0.1, interval=None):
    real, integer = ("Real", "Integer") if fmi_version == 2 else ("Float64", "Int32")
    rec = Recorder([f"ft.{real}_integral", f"ft.{integer}_counter"], interval)
    outcome = simulate(System([Component("ft", path, {f"{real}_input": U})]), Experiment(stop=stop, step=step), [rec])
    return outcome, rec.result, (f"ft.{real}_integral", f"ft.{integer}_counter"), (real, integer)


# ------------------------------------------------------------------ termination


def test_fmi2_fmu_asking_to_terminate_ends_the_run_where_it_stopped_like_fmpy(cfmu_kit, caplog):
    """The step from 0.3 s reaches 0.35 s, returns fmi2Discard with fmi2Terminated true and
    fmi2LastSuccessfulTime 0.35 s: the run ends there normally, that point recorded."""
    path = cfmu_kit.feedthrough(2, capabilities=Capabilities(terminate_at=0.35))
    with caplog.at_level(logging.WARNING):
        outcome, result, (integral, counter), names = _run(path, 2)
    assert outcome.completed and outcome.terminated_by == "ft"
    assert outcome.time == 0.35 and outcome.steps == 4
    lines = [r.getMessage() for r in caplog.records if "asked to terminate" in r.getMessage()]
    assert lines == ["run ended at t = 0.35 s: component 'ft' asked to terminate the simulation"]
    # by hand: t = 0, .1, .2, .3, .35; integral = U t; counter = 0..4 (the partial step counts)
    np.testing.assert_allclose(result["time"], [0.0, 0.1, 0.2, 0.3, 0.35], rtol=1e-15, atol=0)
    np.testing.assert_allclose(result[integral], U * result["time"], rtol=1e-14, atol=0)
    assert result[counter].tolist() == [0, 1, 2, 3, 4]
    ref = fmpy.simulate_fmu(str(path), stop_time=1.0, output_interval=0.1, start_values={names[0] + "_input": U},
                            output=[names[0] + "_integral", names[1] + "_counter"])
    # FMPy's steps are next - t (0.1 give or take an ulp): the sums agree to a few ulp
    np.testing.assert_allclose(result["time"], ref["time"], rtol=1e-14, atol=0)
    np.testing.assert_allclose(result[integral], ref[names[0] + "_integral"], rtol=1e-14, atol=0)


def test_fmi3_fmu_asking_to_terminate_ends_after_its_step_like_fmpy(cfmu_kit):
    """terminateSimulation from the step 0.3 -> 0.4 s (completed): the run ends at 0.4 s."""
    path = cfmu_kit.feedthrough(3, capabilities=Capabilities(terminate_at=0.35))
    outcome, result, (integral, counter), names = _run(path, 3)
    assert outcome.completed and outcome.terminated_by == "ft" and outcome.time == pytest.approx(0.4, rel=1e-15)
    np.testing.assert_allclose(result["time"], [0.0, 0.1, 0.2, 0.3, 0.4], rtol=1e-15, atol=0)
    np.testing.assert_allclose(result[integral], U * result["time"], rtol=1e-14, atol=0)
    assert result[counter].tolist() == [0, 1, 2, 3, 4]
    ref = fmpy.simulate_fmu(str(path), stop_time=1.0, output_interval=0.1, start_values={names[0] + "_input": U},
                            output=[names[0] + "_integral"])
    np.testing.assert_allclose(result["time"], ref["time"], rtol=1e-14, atol=0)
    np.testing.assert_allclose(result[integral], ref[names[0] + "_integral"], rtol=1e-14, atol=0)


def test_termination_point_is_recorded_whatever_the_output_interval(cfmu_kit):
    path = cfmu_kit.feedthrough(2, capabilities=Capabilities(terminate_at=0.35))
    outcome, result, (integral, _), _ = _run(path, 2, interval=0.2)
    assert outcome.completed
    np.testing.assert_allclose(result["time"], [0.0, 0.2, 0.35], rtol=1e-15, atol=0)
    assert result[integral][-1] == pytest.approx(U * 0.35, rel=1e-14)


# ------------------------------------------------------------------ strict stop time, foreign logger


STRICT = Capabilities(strict_stop_time=True, variable_step=False)


def test_last_step_ends_exactly_on_stop_for_an_fmu_that_refuses_one_ulp_more(cfmu_kit):
    """Steps of 0.1 s to 300 s: 2999 * 0.1 + 0.1 is 300.00000000000006 > 300, which this FMU
    (like 20-sim's) refuses. The last step is 300 - 299.9 so that it ends on 300 exactly;
    the FMU's fixed-step check (1e-12 relative) accepts it."""
    path = cfmu_kit.feedthrough(2, capabilities=STRICT)
    assert 2999 * 0.1 + 0.1 > 300.0  # the case: a constant step would overshoot
    outcome, result, (integral, counter), _ = _run(path, 2, stop=300.0, step=0.1, interval=100.0)
    assert outcome.completed and outcome.time == 300.0
    assert result["time"][-1] == 300.0  # exactly the stop time, not 300.00000000000006
    assert result[counter][-1] == 3000
    assert result[integral][-1] == pytest.approx(U * 300.0, rel=1e-12)  # 3000 rounded additions
    assert final_step(299.90000000000003, 300.0) + 299.90000000000003 <= 300.0


@pytest.mark.parametrize("env", ["null", "component"])
def test_refused_step_log_reaches_the_error_with_a_foreign_component_environment(cfmu_kit, env):
    """The FMU logs with another componentEnvironment (NULL, or its own instance pointer)
    and instance name ("kit-model"); the message still reaches the error line: with one
    live instance, and with two (then a NULL one waits until the failing call takes it,
    after the messages that came before it)."""
    path = cfmu_kit.feedthrough(2, capabilities=Capabilities(strict_stop_time=True, foreign_log_env=env))
    desc = describe_fmu(path)
    other = open_fmu(desc, "other")
    try:
        for alone in (False, True):
            if alone:
                other.close()
            inst = open_fmu(desc, "vendor")
            try:
                inst.enter_initialization(0.0, 0.3, None)
                inst.exit_initialization()
                inst.stepper(0.1)(0.0)
                inst.stepper(0.1)(0.1)
                with pytest.raises(FmuCallError) as info:
                    inst.stepper(0.1)(0.2)  # a constant step: 0.2 + 0.1 > 0.3
                text = str(info.value)
                assert "component 'vendor': fmi2DoStep returned error at t=0.2 s" in text
                assert "Exceeded model finish time: 0.30000000000000004 > 0.29999999999999999" in text
                assert "the FMU logged no message" not in text
                assert info.value.log[-1].startswith("[error] logStatusError: Exceeded model finish time")
            finally:
                inst.close()
    finally:
        other.close()


def test_fmi3_log_with_a_foreign_instance_environment_reaches_the_error(cfmu_kit):
    path = cfmu_kit.feedthrough(3, capabilities=Capabilities(strict_stop_time=True, foreign_log_env="null"))
    with open_fmu(describe_fmu(path), "vendor3") as inst:
        inst.enter_initialization(0.0, 0.3, None)
        inst.exit_initialization()
        inst.stepper(0.2)(0.0)
        with pytest.raises(FmuCallError, match=r"Exceeded model finish time: 0.40000000000000002 > 0.2999"):
            inst.stepper(0.2)(0.2)


# ------------------------------------------------------------------ FMPy's validator


def _with(model, name, **changes):
    variables = tuple(Var(**{**v.__dict__, **changes}) if v.name == name else v for v in model.variables)
    return type(model)(model.name + "V", model.fmi_version, variables, model.equations, model.description)


def test_continuous_enumeration_gives_one_warning_and_runs_like_fmpy_without_validation(tmp_path, caplog):
    """Simulink FMI Kit's case: an Enumeration output with variability="continuous"."""
    model = _with(feedthrough(2), "Enumeration_output", variability="continuous")
    path = build_fmu(model, tmp_path)
    with pytest.raises(ValidationError, match='Enumeration_output.*must have variability != "continuous"'):
        fmpy.read_model_description(str(path))  # FMPy's validator flags it
    with caplog.at_level(logging.WARNING):
        describe_fmu(path)
        describe_fmu(path)  # a second look warns no more
        rec = Recorder(["ft.Enumeration_output", "ft.Real_integral"])
        outcome = simulate(System([Component("ft", path, {"Enumeration_input": 3, "Real_input": U})]),
                           Experiment(stop=0.5, step=0.1), [rec])
    warnings = [r.getMessage() for r in caplog.records if "validator" in r.getMessage()]
    assert len(warnings) == 1, warnings
    assert 'The variable "Enumeration_output"' in warnings[0] and 'variability != "continuous"' in warnings[0]
    assert "Run anyway" in warnings[0] and str(path) in warnings[0]
    assert outcome.completed and rec.result["ft.Enumeration_output"].tolist() == [3] * 6
    ref = fmpy.simulate_fmu(str(path), validate=False, stop_time=0.5, output_interval=0.1,
                            start_values={"Enumeration_input": 3, "Real_input": U},
                            output=["Enumeration_output", "Real_integral"])
    assert ref["Enumeration_output"].tolist() == [3] * 6
    np.testing.assert_allclose(rec.result["ft.Real_integral"], ref["Real_integral"], rtol=1e-14, atol=0)


def test_validator_problem_that_would_make_results_wrong_is_refused_with_the_reason(tmp_path):
    """Two variables of one name: a connection by name could reach either."""
    model = feedthrough(2)
    path = build_fmu(model, tmp_path, rename={"Real_output": "y", "Integer_output": "y"}, fmu_name="Twice")
    with pytest.raises(FmuLoadError) as info:
        describe_fmu(path)
    text = str(info.value)
    assert 'The variable name "y"' in text and "is not unique" in text
    assert "Refused: variables are looked up by name" in text and "Twice.fmu" in text


# ------------------------------------------------------------------ zip archives with duplicate entries


def _rezip(src, dst, twice, change=None):
    with zipfile.ZipFile(src) as z:
        entries = [(i.filename, z.read(i)) for i in z.infolist()]
    import warnings

    with warnings.catch_warnings(), zipfile.ZipFile(dst, "w", zipfile.ZIP_DEFLATED) as out:
        warnings.simplefilter("ignore", UserWarning)  # zipfile warns about the duplicates
        for name, data in entries:
            out.writestr(name, data)
        for name, data in entries:
            if name.startswith(twice):
                out.writestr(name, change(data) if change else data)
    return dst


def test_identical_duplicate_entries_load_and_differing_ones_are_refused(cfmu_kit, tmp_path):
    src = cfmu_kit.feedthrough(2)
    same = _rezip(src, tmp_path / "Same.fmu", twice="")  # every entry twice, identical bytes
    with zipfile.ZipFile(same) as z:
        assert len(z.namelist()) == 2 * len(set(z.namelist()))
    runs = [_run(p, 2, stop=0.3)[1] for p in (src, same)]
    assert runs[0].tobytes() == runs[1].tobytes()
    assert runs[1]["ft.Real_integral"][-1] == pytest.approx(U * 0.3, rel=1e-14)
    differ = _rezip(src, tmp_path / "Differ.fmu", twice="modelDescription.xml",
                    change=lambda data: data.replace(b"every FMI type", b"every FMI kind"))
    with pytest.raises(FmuLoadError, match=r"Differ\.fmu: modelDescription\.xml: entry appears twice, "
                                           r"with different contents"):
        describe_fmu(differ)


@pytest.mark.parametrize("problem, severity", [
    ('The variable "mode" (line 42) is of type Enumeration and must have variability != "continuous".', "warning"),
    ('Variable "u" (line 7) has no start value.', "warning"),
    ('The combination causality="parameter" and variability="continuous" in variable "k" (line 9) is not allowed.',
     "warning"),
    ('The variable "y" (line 3) has initial="calculated" but provides a start value.', "warning"),
    ('The variable "time" (line 2) has causality="independent" but provides a start value.', "warning"),
    ('The unit "bar" of variable "p" (line 5) is not defined.', "warning"),
    ('The display unit "mm" of variable "x" (line 6) is not defined.', "warning"),
    ("Exactly one independent variable must be defined.", "warning"),
    ('The variable name "x" (line 8) is not unique.', "refused"),
    ('Variable "b" (line 11) has the same value reference as variable "a" (line 10).', "refused"),
    ("Something FMPy may add one day.", "warning"),
])
def test_fmpy_validator_messages_are_classified(problem, severity):
    """The messages as fmpy.validation.validate_model_description formats them (FMPy 0.3)."""
    from ehss_fmi.master.fmi import classify_problem

    judged, reason = classify_problem(problem)
    assert judged.value == severity and reason
