"""The enumeration-valued parameters are FMI Enumerations in every project FMU.

The reference is the physics ``IntEnum`` itself: each FMU's declared type must list
exactly its members (names lower-cased, same values), the variable must be of that type,
and the native loader must treat it as the Integer FMI 2.0 reads and writes it as.
"""

from __future__ import annotations

import pytest
from fmpy import read_model_description

from ehss_fmi.fmu import models
from ehss_fmi.fmu.build import Model
from ehss_fmi.physics.parameters import AccelerationSource, Smoothing
from ehss_fmi.physics.reference import Profile
from fmu_harness import STATUS, FMICallException, Instance

EXPECTED = {"smoothing": Smoothing, "acceleration_source": AccelerationSource,
            "profile": Profile}
"""Every enumeration-valued parameter of the project FMUs and its physics IntEnum."""


def _declared(md):
    out = {}
    for v in md.modelVariables:
        if v.type == "Enumeration":
            out[v.name] = (v.declaredType.name,
                           [(i.name, int(i.value)) for i in v.declaredType.items])
    return out


def _expected(names):
    return {n: (EXPECTED[n].__name__, [(e.name.lower(), int(e)) for e in EXPECTED[n]])
            for n in names}


def test_the_declarations_mark_exactly_the_enum_parameters():
    """No other parameter of any model takes an IntEnum (so EXPECTED is complete)."""
    found = {v.name: v.enum for spec in models.MODELS for v in spec.variables
             if v.enum is not None}
    assert found == EXPECTED


@pytest.mark.parametrize("model,names", [(Model.SMC, ("smoothing", "acceleration_source")),
                                         (Model.REFERENCE, ("profile",)),
                                         (Model.PLANT, ()), (Model.PID, ())])
def test_fmi2_fmus_declare_the_enumerations(fmus, model, names):
    md = read_model_description(str(fmus[model]))
    assert _declared(md) == _expected(names)
    starts = {v.name: v.start for v in getattr(models, model.name).variables}
    assert {v.name: int(v.start) for v in md.modelVariables if v.name in names} == {
        n: int(starts[n]) for n in names}


def test_fmi3_fmus_declare_the_enumerations(tmp_path):
    from ehss_fmi.fmu.build3 import build_fmu3

    path = build_fmu3("EhssClosedLoop", tmp_path)
    md = read_model_description(str(path))
    assert _declared(md) == _expected(("smoothing", "acceleration_source", "profile"))


def test_fmi2_enumeration_is_an_integer_for_the_native_loader(extracted):
    """fmi2SetInteger/GetInteger reach the variable; fmi2SetReal on it is refused."""
    ex = extracted[Model.SMC]
    inst = Instance(ex)
    vr = ex.vr("smoothing")
    inst.fmu.setInteger([vr], [int(Smoothing.TANH)])
    with pytest.raises(FMICallException) as info:
        inst.fmu.setReal([vr], [1.0])
    assert info.value.status == STATUS["error"]
    assert any("is the Integer variable smoothing, not a Real" in m for m in inst.errors()), inst.messages
    inst.fmu.reset()  # out of the error state the refused call left it in
    inst.fmu.setInteger([vr], [int(Smoothing.TANH)])
    inst.initialize()
    assert inst.fmu.getInteger([vr]) == [4]
    inst.free()
