"""Requirement 3: FMU states can be got, set, serialized and deserialized, and a restored
state replays bit-identically (also in a fresh instance)."""

from __future__ import annotations

import json

import pytest

from ehss_fmi.fmu.build import Model
from fmu_harness import Instance
from scenarios import H, PARAMETERS, inputs

N_BEFORE = 30
N_AFTER = 40
LOADER_HEADER = b"EHSSFMU\x01"
"""The native loader prefixes 8 magic bytes and the FMI state (1 byte) to the JSON."""


def _content(blob) -> dict:
    data = bytes(blob)
    assert data[:8] == LOADER_HEADER and data[8] == 2  # taken in stepComplete
    return json.loads(data[9:].decode("utf-8"))  # JSON, as documented


def _run(inst: Instance, n0: int, n: int):
    """n steps from step index n0; the outputs after each."""
    rows = []
    for k in range(n0, n0 + n):
        inst.set(**inputs(inst.model, k))
        rows.append(inst.outputs())
        inst.step(H)
        rows.append(inst.outputs())
    return rows


def _instance(ex, model, name="inst"):
    inst = Instance(ex, name)
    inst.model = model
    inst.initialize(**PARAMETERS[model])
    return inst


@pytest.mark.parametrize("model", list(Model))
def test_capabilities_are_declared(extracted, model):
    cs = extracted[model].md.coSimulation
    assert cs.canGetAndSetFMUstate and cs.canSerializeFMUstate


@pytest.mark.parametrize("model", list(Model))
def test_get_step_restore_step_is_bit_identical(extracted, model):
    inst = _instance(extracted[model], model)
    _run(inst, 0, N_BEFORE)
    state = inst.fmu.getFMUstate()
    t = inst.time
    first = _run(inst, N_BEFORE, N_AFTER)
    inst.fmu.setFMUstate(state)
    inst.time = t
    second = _run(inst, N_BEFORE, N_AFTER)
    inst.fmu.freeFMUstate(state)
    assert second == first
    assert len({tuple(r) for r in first}) > 2  # the outputs do change along the run
    assert inst.errors() == []
    inst.free()


@pytest.mark.parametrize("model", list(Model))
def test_serialized_state_round_trips_into_a_fresh_instance(extracted, model):
    inst = _instance(extracted[model], model)
    _run(inst, 0, N_BEFORE)
    state = inst.fmu.getFMUstate()
    blob = inst.fmu.serializeFMUstate(state)
    inst.fmu.freeFMUstate(state)
    t = inst.time
    reference = _run(inst, N_BEFORE, N_AFTER)
    inst.free()

    content = _content(blob)
    assert content["model"] == model.identifier and content["time"] == pytest.approx(t)

    fresh = _instance(extracted[model], model, "fresh")
    _run(fresh, 0, 3)  # somewhere else entirely
    restored = fresh.fmu.deSerializeFMUstate(blob)
    fresh.fmu.setFMUstate(restored)
    fresh.fmu.freeFMUstate(restored)
    fresh.time = t
    assert _run(fresh, N_BEFORE, N_AFTER) == reference
    assert fresh.errors() == []
    fresh.free()


def test_plant_state_includes_the_integrator_step_hint(extracted):
    inst = _instance(extracted[Model.PLANT], Model.PLANT)
    _run(inst, 0, 5)
    state = inst.fmu.getFMUstate()
    content = _content(inst.fmu.serializeFMUstate(state))
    inst.fmu.freeFMUstate(state)
    assert content["internal"]["step_hint"] > 0.0
    assert len(content["internal"]["state"]) == 4
    inst.free()


def test_pid_state_includes_the_integral(extracted):
    inst = _instance(extracted[Model.PID], Model.PID)
    _run(inst, 0, 5)
    state = inst.fmu.getFMUstate()
    content = _content(inst.fmu.serializeFMUstate(state))
    inst.fmu.freeFMUstate(state)
    assert content["internal"]["integral"] != 0.0
    inst.free()


@pytest.mark.parametrize("model", list(Model))
def test_reset_returns_to_a_fresh_instance(extracted, model):
    inst = _instance(extracted[model], model)
    first = _run(inst, 0, 10)
    inst.fmu.reset()
    inst.initialize(**PARAMETERS[model])
    assert _run(inst, 0, 10) == first
    inst.free()
