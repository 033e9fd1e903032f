"""System definition objects and validate(): every problem at once, with paths."""

from __future__ import annotations

import logging

import pytest

from ehss_fmi.master import (
    Component,
    Connection,
    DefinitionError,
    Execution,
    Experiment,
    System,
    SystemConsistencyError,
    VariableRef,
)


def test_variable_ref_parsing():
    assert VariableRef.parse("plant.x") == VariableRef("plant", "x")
    assert VariableRef.parse("plant.valve.x_v") == VariableRef("plant", "valve.x_v")
    assert str(VariableRef.parse("plant.valve.x_v")) == "plant.valve.x_v"
    for bad in ("plantx", ".x", "plant.", ""):
        with pytest.raises(DefinitionError):
            VariableRef.parse(bad)


def test_definition_objects_are_frozen_and_checked(tmp_path):
    comp = Component("plant", tmp_path / "p.fmu", {"m": 200.0})
    with pytest.raises(TypeError):
        comp.parameters["m"] = 1.0  # read-only mapping, no shared mutable state
    with pytest.raises(DefinitionError, match="step_multiple"):
        Component("plant", tmp_path / "p.fmu", step_multiple=0)
    for bad, why in (("pla..nt", "empty segment"), (".plant", "empty segment"), ("plant.", "empty segment"),
                     ("", "non-empty"), ("Drive Train. DC-Motor", "' DC-Motor' begins or ends with whitespace"),
                     ("DC\tMotor", "control"), ("DC\u202eMotor", "formatting")):
        with pytest.raises(DefinitionError, match=why):
            Component(bad, tmp_path / "p.fmu")
    # names that other tools write (OMSimulator and ecos accept them): dashes, spaces inside
    assert Component("Drive Train.DC-Motor", tmp_path / "p.fmu").name == "Drive Train.DC-Motor"
    assert (VariableRef.parse("Drive Train.DC-Motor.omega out", ["Drive Train.DC-Motor"])
            == VariableRef("Drive Train.DC-Motor", "omega out"))
    assert VariableRef.parse("DC-Motor.v.x", ["DC-Motor"]) == VariableRef("DC-Motor", "v.x")
    with pytest.raises(DefinitionError, match=r"invalid component name 'a\\nb' in variable reference: .*control"):
        VariableRef("a\nb", "x")
    # a component of a nested SSP system is named by its path; references find it by name
    assert Component("SuT.mass", tmp_path / "p.fmu").name == "SuT.mass"
    assert VariableRef.parse("SuT.mass.x.y", ["SuT", "SuT.mass"]) == VariableRef("SuT.mass", "x.y")
    assert VariableRef.parse("SuT.mass.x") == VariableRef("SuT", "mass.x")  # without the names: first dot
    with pytest.raises(DefinitionError, match="scale"):
        Connection("a.y", "b.u", scale=float("nan"))
    # value maps (SSP mapping transformations): integers/booleans, never with a scale
    assert Connection("a.y", "b.u", mapping=[(7, 42), (True, False)]).mapping == ((7, 42), (True, False))
    with pytest.raises(DefinitionError, match=r"mapping 1\.5 -> 2 must map integers or booleans"):
        Connection("a.y", "b.u", mapping=((1.5, 2),))
    with pytest.raises(DefinitionError, match="a value mapping and a scale/offset"):
        Connection("a.y", "b.u", scale=2.0, mapping=((1, 2),))
    assert Component("c", tmp_path / "p.fmu").parameters == {}
    assert comp.replace(parameters={"b": 1.0}).parameters == {"m": 200.0, "b": 1.0}


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"stop": 1.0, "step": -1e-4}, "step = -0.0001: must be > 0"),
        ({"stop": -1.0, "step": 0.1}, "must be > start"),
        ({"stop": 1.0, "step": 0.3}, "not a positive integer multiple"),
    ],
)
def test_experiment_rejects_bad_grids(kwargs, match):
    with pytest.raises(DefinitionError, match=match):
        Experiment(**kwargs)


def test_validate_reports_every_problem_at_once(fmus, tmp_path):
    system = System(
        [
            Component("src", fmus["MockSource"]),
            Component("gain", fmus["MockGain"], {"nope": 1.0}),
            Component("integ", fmus["MockIntegrator"]),
            Component("ghost", tmp_path / "missing.fmu"),
        ],
        [
            Connection("src.y", "gain.u"),          # 0: mm -> m: converted, no problem (test_units.py)
            Connection("nobody.y", "integ.u"),      # 1: unknown component
            Connection("integ.x", "gain.nothing"),  # 2: unknown variable
            Connection("gain.u", "integ.x"),        # 3: input as source, output as target
            Connection("src.count", "integ.u"),     # 4: Integer -> Real; integ.u driven twice
            Connection("src.y", "gain.k"),          # 5: parameter as target
        ],
    )
    with pytest.raises(SystemConsistencyError) as info:
        system.validate()
    paths = [p.path for p in info.value.problems]
    assert paths == [
        "components.gain.parameters.nope",
        "components.ghost.fmu",
        "connections[1].source",
        "connections[2].target",
        "connections[3].source",
        "connections[3].target",
        "connections[4]",
        "connections[4].target",
        "connections[5].target",
    ]
    text = str(info.value)
    assert "already driven by connections[1]" in text
    assert "no such FMU file" in text
    assert "src.count is Integer" in text


def test_unit_conversion_makes_a_unit_mismatch_acceptable(fmus):
    system = System([Component("src", fmus["MockSource"]), Component("gain", fmus["MockGain"])],
                    [Connection("src.y", "gain.u", scale=1e-3)])
    report = system.validate()
    assert report.warnings == ()


def test_unconnected_inputs_are_listed_with_their_start_values(fmus, caplog):
    system = System([Component("integ", fmus["MockIntegrator"]), Component("gain", fmus["MockGain"])],
                    [Connection("integ.x", "gain.u")])
    assert [str(u) for u in system.unconnected_inputs()] == ["integ.u (keeps value 0)"]
    with caplog.at_level("INFO", logger="ehss_fmi.master.system"):
        report = system.validate()
    # expected (a start value): a note saying how to silence it, not a warning
    unconnected = [r for r in caplog.records if "unconnected input" in r.getMessage()]
    # (levelno, not levelname: a CLI run earlier in the session leaves its NoteFilter on the
    # root handler, which renames a note's levelname to "note")
    assert [(r.levelno, getattr(r, "note", False)) for r in unconnected] == [(logging.INFO, True)]
    assert unconnected[0].getMessage() == ("components.integ.inputs.u: unconnected input keeps the value 0 "
                                           "(set it in the component's parameters to silence this note)")
    # (integ.x has no unit, gain.u is in m: also a one-sided unit warning, test_units.py)
    assert [w.path for w in report.warnings] == ["components.integ.inputs.u", "connections[0]"]
    # an input the scenario sets as a constant keeps that value, and the warning says so
    constant = System([Component("integ", fmus["MockIntegrator"], {"u": 2.5}), Component("gain", fmus["MockGain"])],
                      [Connection("integ.x", "gain.u")])
    assert [str(u) for u in constant.unconnected_inputs()] == ["integ.u (keeps value 2.5)"]
    # a deliberate constant is not warned about
    assert [w.path for w in constant.validate().warnings] == ["connections[0]"]


def test_connect_checks_one_source_per_target_immediately(fmus):
    system = System([Component("integ", fmus["MockIntegrator"]), Component("gain", fmus["MockGain"])])
    system.connect(Connection("integ.x", "gain.u"))
    with pytest.raises(SystemConsistencyError, match=r"connections\[1\].target: gain.u is already driven"):
        system.connect(Connection("gain.y", "gain.u"))
    assert len(system.connections) == 1


def test_experiment_and_observer_problems_join_the_report(fmus):
    from ehss_fmi.master import Recorder

    system = System([Component("integ", fmus["MockIntegrator"]), Component("gain", fmus["MockGain"])],
                    [Connection("integ.x", "gain.u"), Connection("gain.y", "integ.u")])
    exp = Experiment(stop=0.1, step=0.1, order=("gain", "gain", "nobody"))
    execution = Execution(system, exp, [Recorder(["gain.zz", "integ.x"])])
    with pytest.raises(SystemConsistencyError) as info:
        execution.__enter__()
    assert [p.path for p in info.value.problems] == [
        "experiment.order[1]", "experiment.order[2]", "experiment.order", "observers[0].variables[0]",
    ]
    assert execution.instances == []


def test_several_unconnected_inputs_are_one_note(fmus, caplog):
    """Two FMUs, nothing connected: one note for both inputs (a system of vendor FMUs may
    leave dozens open), each with its start value."""
    system = System([Component("integ", fmus["MockIntegrator"]), Component("gain", fmus["MockGain"])], [])
    with caplog.at_level("INFO", logger="ehss_fmi.master.system"):
        report = system.validate()
    notes = [r.getMessage() for r in caplog.records if getattr(r, "note", False)]
    starts = {str(u.variable): u.start for u in system.unconnected_inputs()}
    assert notes == ["2 unconnected inputs keep their start values (set them in the components' parameters to "
                     f"silence this note): integ.u = {starts['integ.u']}, gain.u = {starts['gain.u']}"]
    assert [w.path for w in report.warnings] == ["components.integ.inputs.u", "components.gain.inputs.u"]
