"""The FMI 2.0 slaves' per-call layers in process (no FMU file, no loader): outputs are
computed once per change of the inputs, parameters, state or time and kept as the core's
tuple (fmu/facades.py, docs/fmus.md "Speed"); every read after a change gives what the
physics core computes from the same numbers, bit for bit.

The references are direct calls of ``ehss_fmi.physics`` with the state advanced by an
integrator of their own, so "equal" (==) means the slave computed the same floating-point
operations on the same values, not merely close ones."""

from __future__ import annotations

import math

import pytest

from ehss_fmi.fmu import models
from ehss_fmi.fmu.facades import EhssPlant, Reference, SmcController
from ehss_fmi.physics import plant, reference, smc
from ehss_fmi.physics.parameters import PlantParameters, SmcParameters, Smoothing

H = 1e-4


def _slave(cls, **parameters):
    slave = cls(instance_name="t")
    slave.setup_experiment(0.0)
    slave.enter_initialization_mode()
    vr = {v.name: i for i, v in enumerate(cls.VARIABLES)}
    for name, value in parameters.items():
        if cls.VARIABLES[vr[name]].integer:
            slave.set_integer([vr[name]], [int(value)])
        else:
            slave.set_real([vr[name]], [float(value)])
    slave.exit_initialization_mode()
    return slave, vr


def _count_output_computations(monkeypatch, slave) -> list:
    calls = []
    compute = slave._core.output_values

    def counted(values, t):
        calls.append(t)
        return compute(values, t)

    monkeypatch.setattr(slave._core, "output_values", counted)
    return calls


PLANT_OUTPUTS = ("x", "v", "a", "P_L", "F_L", "Q_L", "x_v")


def test_plant_outputs_follow_every_set_and_step_bit_for_bit():
    slave, vr = _slave(EhssPlant, m=200.0)
    outputs = tuple(vr[n] for n in PLANT_OUTPUTS)  # a tuple: cached as the loader passes it
    p = PlantParameters(m=200.0).validate()
    integrator = plant.PlantIntegrator(p, 1e-10)
    state = plant.PlantState()

    assert list(slave.get_real(outputs)) == list(plant.outputs(p, state, 0.0, 0.0))
    slave.set_real((vr["u"],), (0.01,))  # Q_L and x_v depend on u directly
    after_u = list(slave.get_real(outputs))
    assert after_u == list(plant.outputs(p, state, 0.01, 0.0))
    assert after_u[5] != 0.0 and after_u[6] == p.K_v * 0.01
    t = 0.0
    for n in range(5):
        assert slave.do_step(t, H) is True
        state = integrator.advance(state, 0.01, 0.0, H)
        t = (n + 1) * H
        assert list(slave.get_real(outputs)) == list(plant.outputs(p, state, 0.01, 0.0))
    slave.set_real([vr["F_ext"]], [50.0])  # a list (PythonFMU's binary): not cached, same effect
    expected = plant.outputs(p, state, 0.01, 50.0)
    assert slave.get_real([vr["a"]]) == [expected.a]
    assert list(slave.get_real((vr["a"],))) == [expected.a]
    # a read that is not all outputs goes through the values, which hold the same outputs
    assert list(slave.get_real((vr["x"], vr["m"], vr["u"]))) == [expected.x, 200.0, 0.01]
    assert list(slave.get_real((vr["x"], vr["m"], vr["u"]))) == [expected.x, 200.0, 0.01]  # cached
    assert slave.value("Q_L") == expected.Q_L and slave.value("F_ext") == 50.0


def test_outputs_are_computed_once_per_change(monkeypatch):
    slave, vr = _slave(EhssPlant, m=200.0)
    calls = _count_output_computations(monkeypatch, slave)
    first, second = (vr["x"], vr["v"], vr["a"]), (vr["Q_L"],)
    slave.get_real(first)
    slave.get_real(first)
    slave.get_real(second)  # other outputs of the same computation
    assert len(calls) == 1
    slave.set_real((vr["u"],), (0.02,))
    assert list(slave.get_real(second)) == [plant.outputs(slave._core.p, slave._core.state, 0.02,
                                                          0.0).Q_L]
    assert len(calls) == 2
    slave.do_step(0.0, H)
    slave.get_real(first)
    slave.get_real(second)
    assert calls == [0.0, 0.0, H]  # once after the set, once after the step (at the new time)


def test_controller_outputs_follow_every_input_bit_for_bit():
    slave, vr = _slave(SmcController, m_n=135.0, acceleration_source=0, smoothing=0)
    c = SmcParameters(m_n=135.0, smoothing=Smoothing.PRINTED_ATAN).validate()
    inputs = tuple(vr[n] for n in ("x", "v", "P_L", "a", "x_ref", "v_ref", "a_ref", "j_ref"))
    outputs = tuple(vr[n] for n in smc.SmcOutputs._fields)
    for x, x_ref, a in ((0.0, 1e-3, 0.0), (2e-4, 1e-3, 0.3), (2e-4, 5e-4, 0.3)):
        slave.set_real(inputs, (x, 1e-3, 2e5, a, x_ref, 0.0, 0.0, 0.0))
        ref = reference.ReferenceSample(x_ref, 0.0, 0.0, 0.0)
        assert list(slave.get_real(outputs)) == list(smc.control(c, x, 1e-3, 2e5, ref, a))
        assert slave.do_step(slave._time, H) is True  # stateless: the time moves, nothing else
        assert list(slave.get_real(outputs)) == list(smc.control(c, x, 1e-3, 2e5, ref, a))


def test_reference_outputs_follow_the_time():
    slave, vr = _slave(Reference, profile=3, amplitude=1e-3, frequency=2.0)
    sine = reference.Sine(1e-3, 2.0)
    outputs = tuple(vr[n] for n in ("x_ref", "v_ref", "a_ref", "j_ref"))
    assert list(slave.get_real(outputs)) == list(sine.sample(0.0))
    t = 0.0
    for _ in range(3):
        slave.do_step(t, 0.1)
        t += 0.1
        assert list(slave.get_real(outputs)) == list(sine.sample(t))
        assert list(slave.get_real((vr["v_ref"],))) == [sine.sample(t).v]


def test_fmu_state_holds_the_outputs_last_computed_and_restores_them():
    slave, vr = _slave(EhssPlant, m=200.0)
    slave.set_real((vr["u"],), (0.01,))
    slave.do_step(0.0, H)
    q_before = slave.get_real((vr["Q_L"],))[0]
    state = slave._get_fmu_state()
    assert state["values"]["Q_L"] == q_before and state["values"]["u"] == 0.01
    slave.set_real((vr["u"],), (-0.01,))
    slave.do_step(H, H)
    assert slave.get_real((vr["Q_L"],))[0] != q_before
    slave._set_fmu_state(state)
    assert slave._get_fmu_state()["values"]["Q_L"] == q_before  # as stored, before any read
    assert list(slave.get_real((vr["Q_L"],))) == [q_before]  # recomputed: the same


def test_an_output_that_cannot_be_computed_reads_nan_with_one_error(monkeypatch):
    slave, vr = _slave(EhssPlant, m=200.0)

    def broken(values, t):
        raise ZeroDivisionError("float division by zero")

    monkeypatch.setattr(slave._core, "output_values", broken)
    slave.set_real((vr["u"],), (0.01,))
    got = slave.get_real((vr["x"], vr["Q_L"]))
    assert len(got) == 2 and all(math.isnan(y) for y in got)
    assert math.isnan(slave.value("x_v"))
    assert [m.msg for m in slave.log_queue] == [
        "EhssPlant: outputs not computable (float division by zero); set to NaN"]


def test_every_co_simulation_core_names_its_outputs_once():
    for cls in (EhssPlant, SmcController, Reference):
        declared = {v.name for v in cls.VARIABLES if v.causality is models.Causality.output}
        assert sorted(cls.SPEC.core.OUTPUTS) == sorted(declared), cls.__name__


# --- the step checks (models.step_rejection) -------------------------------------------

_INPUTS = models.StepInputs(("u", "F_ext"))


@pytest.mark.parametrize("u, F_ext, named", [
    (math.nan, 0.0, "u = nan"),
    (0.0, math.inf, "F_ext = inf"),
    (math.inf, -math.inf, "u = inf, F_ext = -inf"),  # their sum is NaN
])
def test_a_non_finite_input_rejects_the_step_and_is_named(u, F_ext, named):
    problem = models.step_rejection({"u": u, "F_ext": F_ext}, _INPUTS, 0.0, 0.0, H)
    assert problem == f"non-finite input {named} at t = 0.0 s; step rejected"


def test_finite_inputs_whose_sum_overflows_are_accepted():
    values = {"u": 1e308, "F_ext": 1e308}
    assert math.isinf(values["u"] + values["F_ext"])
    assert models.step_rejection(values, _INPUTS, 0.0, 0.0, H) is None


def test_communication_point_tolerance_is_relative_and_one_sided_checks_stay():
    none = models.StepInputs(())
    assert models.step_rejection({}, none, 1.0, 1.0, H) is None
    assert models.step_rejection({}, none, 1.0, 1.0 + 5e-10, H) is None  # within 1e-9 * 1.0
    assert models.step_rejection({}, none, 1.0, 1.0 + 2e-9, H).startswith(
        "currentCommunicationPoint = 1.000000002 s but the FMU is at t = 1.0 s")
    assert models.step_rejection({}, none, 0.0, 0.0, 0.0).startswith("do_step(t = 0.0, h = 0.0)")
    assert models.step_rejection({"u": 0.5}, models.StepInputs(("u",)), 0.0, 0.0, H) is None
    assert "u = nan" in models.step_rejection({"u": math.nan}, models.StepInputs(("u",)), 0.0,
                                               0.0, H)


def test_a_set_refused_after_earlier_values_were_stored_leaves_no_stale_outputs():
    """fmi2SetReal with a valid input, then an unknown value reference: an error, but the
    first value is stored (as PythonFMU's own set did); the outputs read next are the
    core's for the stored input, not those cached before the call."""
    slave, vr = _slave(EhssPlant, m=200.0)
    outputs = tuple(vr[n] for n in PLANT_OUTPUTS)
    p = PlantParameters(m=200.0).validate()
    state = plant.PlantState()
    assert list(slave.get_real(outputs)) == list(plant.outputs(p, state, 0.0, 0.0))  # cached
    slave.set_real([vr["u"], len(EhssPlant.VARIABLES) + 100], [0.004, 1.0])  # refused: unknown vr
    assert slave._values["u"] == 0.004
    assert list(slave.get_real(outputs)) == list(plant.outputs(p, state, 0.004, 0.0))
