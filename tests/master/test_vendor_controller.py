"""A vendor-style controller with a Boolean enable and an Integer mode drives our plant
(the project's EhssPlant FMU), against the plant's own integrator in a Python loop."""

from __future__ import annotations

import numpy as np
import pytest

from ehss_fmi.master import Algorithm, Component, Connection, Experiment, Recorder, System, describe_fmu, simulate
from ehss_fmi.physics.parameters import PlantParameters
from ehss_fmi.physics.plant import PlantIntegrator, PlantState

H, STEPS, K_P = 1e-4, 400, 30.0
T_ENABLE, T_SWITCH = 0.01, 0.025


@pytest.fixture(scope="module")
def plant_fmu(tmp_path_factory):
    from ehss_fmi.fmu.build import Model, build_fmu

    return build_fmu(Model.PLANT, tmp_path_factory.mktemp("plant"), native_loader=False)


def reference(rtol: float) -> tuple[list[float], list[float]]:
    """x(t_n) and u(t_n) of the same loop: u_n from x_n, held over [t_n, t_n+1]."""
    integrator = PlantIntegrator(PlantParameters(m=200.0), rtol)
    state, xs, us = PlantState(0.0, 0.0, 0.0, 0.0), [], []
    for n in range(STEPS + 1):
        t = n * H
        enable, mode = t >= T_ENABLE - 1e-12, 1 if t < T_SWITCH - 1e-12 else 2
        u = (1.0 if mode == 1 else 0.5) * K_P * (1e-3 - state.x) if enable else 0.0
        xs.append(state.x)
        us.append(u)
        if n < STEPS:
            state = integrator.advance(state, u, 0.0, H)
    return xs, us


def test_vendor_controller_with_enable_and_mode_drives_the_plant(fmus, plant_fmu):
    system = System(
        [Component("supervisor", fmus["MockSupervisor"], {"t_enable": T_ENABLE, "t_switch": T_SWITCH}),
         Component("controller", fmus["MockVendorController"], {"K_p": K_P}),
         Component("plant", plant_fmu, {"m": 200.0, "F_ext": 0.0})],
        [Connection("supervisor.enable", "controller.enable"), Connection("supervisor.mode", "controller.mode"),
         Connection("supervisor.x_ref", "controller.x_ref"), Connection("plant.x", "controller.x"),
         Connection("controller.u", "plant.u")])
    rec = Recorder(["plant.x", "plant.u", "controller.enable", "controller.mode"])
    assert simulate(system, Experiment(stop=STEPS * H, step=H, algorithm=Algorithm.JACOBI), [rec]).completed
    r = rec.result
    t = r["time"]
    assert r.dtype["controller.enable"] == np.bool_ and r.dtype["controller.mode"] == np.int32
    assert r["controller.enable"].tolist() == (t >= T_ENABLE - 1e-12).tolist()
    assert r["controller.mode"].tolist() == np.where(t < T_SWITCH - 1e-12, 1, 2).tolist()
    off = t < T_ENABLE - 1e-12
    assert np.all(r["plant.x"][off] == 0.0) and np.all(r["plant.u"][off] == 0.0)
    rtol = float(describe_fmu(plant_fmu).variables["rtol"].start)
    xs, us = reference(rtol)
    # the same integrator and the same inputs (measured: bit-identical; 1e-9 leaves room for
    # the FMU's own bookkeeping, e.g. how it carries the integrator's step hint)
    np.testing.assert_allclose(r["plant.u"], us, rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(r["plant.x"], xs, rtol=1e-9, atol=1e-15)
    assert r["plant.x"][-1] > 5e-5  # it moved: a real closed loop, not zeros


def test_fmpy_call_logging_takes_the_wrapper_path_with_the_same_results(fmus, plant_fmu, monkeypatch):
    """With FMPy's call logger set the hot path goes through FMPy's wrappers (so that every
    call is logged) instead of the ctypes functions behind them; the values, types and the
    status policy are the same: here the same closed loop bit for bit with every doStep and
    get logged, and a step the plant refuses through the wrapper still a StepDiscarded
    naming the function and carrying the FMU's message."""
    import fmpy.fmi1

    def run(rec):
        system = System(
            [Component("supervisor", fmus["MockSupervisor"], {"t_enable": T_ENABLE, "t_switch": T_SWITCH}),
             Component("controller", fmus["MockVendorController"], {"K_p": K_P}),
             Component("plant", plant_fmu, {"m": 200.0, "F_ext": 0.0})],
            [Connection("supervisor.enable", "controller.enable"), Connection("supervisor.mode", "controller.mode"),
             Connection("supervisor.x_ref", "controller.x_ref"), Connection("plant.x", "controller.x"),
             Connection("controller.u", "plant.u")])
        return simulate(system, Experiment(stop=40 * H, step=H, algorithm=Algorithm.JACOBI), [rec])

    direct = Recorder(["plant.x", "plant.u", "controller.enable", "controller.mode"])
    assert run(direct).completed
    logged: list[str] = []
    init = fmpy.fmi1._FMU.__init__

    def with_logger(self, *args, **kwargs):
        init(self, *args, **kwargs)
        self.fmiCallLogger = logged.append

    monkeypatch.setattr(fmpy.fmi1._FMU, "__init__", with_logger)
    wrapped = Recorder(["plant.x", "plant.u", "controller.enable", "controller.mode"])
    assert run(wrapped).completed
    assert wrapped.result.tobytes() == direct.result.tobytes()
    assert wrapped.result.dtype == direct.result.dtype
    assert sum(m.startswith("fmi2DoStep(") for m in logged) == 3 * 40
    assert any(m.startswith("fmi2GetInteger(") for m in logged)
    assert any(m.startswith("fmi2GetReal(") and m.endswith("-> OK") for m in logged)

    from ehss_fmi.master import StepDiscarded
    from ehss_fmi.master.fmi import open_fmu

    instance = open_fmu(describe_fmu(plant_fmu), "plant")
    try:  # a step before initialization: this plant (no native loader) discards it
        with pytest.raises(StepDiscarded, match="'plant' discarded fmi2DoStep at t=0 s") as info:
            instance.stepper(H)(0.0)
        assert "do_step before exit_initialization_mode" in info.value.log[-1]
        steps = [m for m in logged if m.startswith("fmi2DoStep(")]
        assert steps[-1].endswith("-> DISCARD")
        # then the status policy asks whether the FMU wants to terminate, and where it got to
        # (PythonFMU: yes, at the step's start: no further than the start, so a refused step)
        after = logged[logged.index(steps[-1]) + 1:]
        assert [m.split("(")[0] for m in after] == ["fmi2GetBooleanStatus", "fmi2GetRealStatus"]
    finally:
        instance.close()
