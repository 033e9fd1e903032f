"""Requirements 1-2: the model descriptions validate and are complete (units, bounds,
descriptions, DefaultExperiment, a ModelStructure with the real dependencies)."""

from __future__ import annotations

import math
import subprocess
import sys

import pytest
from fmpy.validation import validate_fmu

from ehss_fmi.fmu import facades, models
from ehss_fmi.fmu.build import Model

DIMENSIONLESS = {"rtol", "smoothing", "acceleration_source", "profile", "n_breakpoints"}
"""The only variables without a unit: a tolerance and four selectors/counters."""

EXPECTED_OUTPUT_DEPENDENCIES = {
    Model.PLANT: {"x": set(), "v": set(), "P_L": set(), "F_L": set(), "a": {"F_ext"},
                  "Q_L": {"u"}, "x_v": {"u"}},
    Model.SMC: {"u": {"x", "v", "P_L", "a", "x_ref", "v_ref", "a_ref", "j_ref"},
                "u_o": {"x", "v", "P_L", "a", "x_ref", "v_ref", "a_ref", "j_ref"},
                "s": {"x", "v", "P_L", "a", "x_ref", "v_ref", "a_ref"},
                "e": {"x", "x_ref"}, "e_dot": {"v", "v_ref"},
                "mu": {"x", "v", "P_L", "v_ref", "a_ref", "j_ref"},
                "gamma_n": {"x", "v", "P_L", "v_ref", "a_ref", "j_ref"}},
    Model.PID: {"u": {"x", "x_ref", "v", "v_ref"}, "e": {"x", "x_ref"}, "e_dot": {"v", "v_ref"}},
    Model.REFERENCE: {"x_ref": set(), "v_ref": set(), "a_ref": set(), "j_ref": set()},
}


@pytest.mark.parametrize("model", list(Model))
def test_fmpy_validation_finds_no_problem(fmus, model):
    assert validate_fmu(str(fmus[model])) == []


def test_fmpy_validate_command(fmus):
    """The ``fmpy validate`` command line, as a user would run it."""
    for path in fmus.values():
        done = subprocess.run([sys.executable, "-m", "fmpy", "validate", str(path)],
                              capture_output=True, text=True, timeout=60)
        assert done.returncode == 0, done.stdout + done.stderr
        assert "No problems found." in done.stdout


@pytest.mark.parametrize("model", list(Model))
def test_every_variable_has_description_and_physical_ones_a_defined_unit(extracted, model):
    md = extracted[model].md
    units = {u.name for u in md.unitDefinitions}
    for v in md.modelVariables:
        assert v.description, v.name
        if v.name in DIMENSIONLESS:
            assert v.unit is None
            continue
        assert v.type == "Real", v.name
        assert v.unit in units, v.name
    assert md.defaultExperiment is not None
    assert md.defaultExperiment.stepSize is not None
    assert float(md.defaultExperiment.stopTime) > float(md.defaultExperiment.startTime)


def test_bounds_where_the_physics_sets_them(extracted):
    def bounds(model, name):
        v = extracted[model].variables[name]
        return (None if v.min is None else float(v.min), None if v.max is None else float(v.max))

    for name in ("m", "b", "Omega", "V_t", "C_tm", "k", "beta_e", "Cd_w_sqrt_rho", "P_s",
                 "K_v", "tau_v"):
        assert bounds(Model.PLANT, name)[0] == 0.0, name
    assert bounds(Model.PLANT, "rtol") == (0.0, 1.0)
    for name in ("lambda", "lambda_0", "m_n", "m_min", "m_max", "mu_0", "smoothing_gain",
                 "u_max"):
        assert bounds(Model.SMC, name)[0] == 0.0, name
    assert bounds(Model.SMC, "smoothing") == (0, 4)
    assert bounds(Model.SMC, "acceleration_source") == (0, 1)
    assert bounds(Model.REFERENCE, "profile") == (0, 3)
    assert bounds(Model.REFERENCE, "n_breakpoints") == (1, models.N_BREAKPOINTS)


def test_plant_parameters_have_table_1_defaults_and_200_kg(extracted):
    v = extracted[Model.PLANT].variables
    expected = {"m": 200.0, "b": 19.84e3, "Omega": 5.55e-3, "V_t": 1.75e-3, "C_tm": 1.5e-14,
                "k": 70e3, "beta_e": 700e6, "Cd_w_sqrt_rho": 3.42e-5, "P_s": 10e6, "K_v": 0.03,
                "tau_v": 0.0}
    for name, value in expected.items():
        assert float(v[name].start) == value, name
        assert v[name].causality == "parameter"
    smc = extracted[Model.SMC].variables
    for name, value in {"lambda": 20.0, "lambda_0": 30.0, "m_n": 135.0, "m_min": 20.0,
                        "m_max": 250.0, "smoothing_gain": 10.0, "u_max": 0.0}.items():
        assert float(smc[name].start) == value, name
    assert "m" not in smc
    for name in expected:
        if name not in ("m", "tau_v"):
            assert float(smc[name].start) == expected[name], name


def test_selector_descriptions_list_their_enums(extracted):
    """Each value with its item name (the FMI Enumeration item, lower-cased)."""
    variables = extracted[Model.SMC].variables
    for name, enum in (("smoothing", models.Smoothing),
                       ("acceleration_source", models.AccelerationSource)):
        for s in enum:
            assert f"{s.value} = {s.name.lower()}" in variables[name].description
    text = extracted[Model.REFERENCE].variables["profile"].description
    for p in models._reference.Profile:
        assert f"{p.value} = {p.name.lower()}" in text
    # default: eq. 1 at m_n, which needs no input beyond x, v and P_L (an unconnected a
    # would silently read 0); the paper scenarios select MEASURED and connect plant.a
    assert int(variables["acceleration_source"].start) == models.AccelerationSource.NOMINAL_MODEL


@pytest.mark.parametrize("model", list(Model))
def test_model_structure_lists_the_declared_dependencies(extracted, model):
    md = extracted[model].md
    outputs = {u.variable.name: {d.name for d in u.dependencies} for u in md.outputs}
    assert outputs == EXPECTED_OUTPUT_DEPENDENCIES[model]
    initial = {u.variable.name for u in md.initialUnknowns}
    assert initial == set(outputs)
    for u in md.initialUnknowns:
        for d in u.dependencies:
            assert d.causality == "input" or d.initial in ("exact", "approx"), d.name


# --- the declared dependencies are the real ones (checked on the facades directly) ---

BASE_INPUTS = {
    Model.PLANT: {"u": 0.013, "F_ext": 120.0},
    Model.SMC: {"x": 3e-4, "v": 2e-3, "P_L": 2.1e4, "a": 0.3, "x_ref": 1e-3, "v_ref": 1e-3,
                "a_ref": 0.2, "j_ref": 3.0},
    Model.PID: {"x": 3e-4, "x_ref": 1e-3, "v": 2e-3, "v_ref": 1e-3},
    Model.REFERENCE: {},
}
PARAMETER_SETS = {
    Model.PID: [{"K_d": 0.5, "K_i": 3.0}],
    Model.PLANT: [{"x0": 2e-4, "v0": 1e-3, "P_L0": 1.5e4}],
    # The declared dependencies are the union over both acceleration sources.
    Model.SMC: [{"acceleration_source": 0}, {"acceleration_source": 1}],
    Model.REFERENCE: [{"profile": p} for p in range(4)],
}


def _slave(model, **parameters):
    cls = getattr(facades, model.identifier)
    slave = cls(instance_name="t")
    vr = {v.name: k for k, v in slave.vars.items()}
    slave.setup_experiment(0.0)
    slave.enter_initialization_mode()
    for name, value in parameters.items():
        if isinstance(value, int):
            slave.set_integer([vr[name]], [value])
        else:
            slave.set_real([vr[name]], [value])
    return slave, vr


def _read(slave, vr, names):
    return [slave.get_real([vr[n]])[0] for n in names]


def _changed_outputs(model, parameters):
    """input -> the outputs that change when only that input changes."""
    slave, vr = _slave(model, **parameters)
    slave.exit_initialization_mode()
    if model == Model.PLANT:  # leave the initial state, so that every output is generic
        slave.set_real([vr["u"]], [0.02])
        assert slave.do_step(0.0, 1e-3)
    for name, value in BASE_INPUTS[model].items():
        slave.set_real([vr[name]], [value])
    outputs = sorted(EXPECTED_OUTPUT_DEPENDENCIES[model])
    base = _read(slave, vr, outputs)
    changes = {}
    for name, value in BASE_INPUTS[model].items():
        slave.set_real([vr[name]], [value * 1.37 + 1e-6])
        changes[name] = {o for o, a, b in zip(outputs, base, _read(slave, vr, outputs)) if a != b}
        slave.set_real([vr[name]], [value])
    assert _read(slave, vr, outputs) == base
    return changes


@pytest.mark.parametrize("model", list(Model))
def test_outputs_depend_on_exactly_the_declared_inputs(model):
    expected = EXPECTED_OUTPUT_DEPENDENCIES[model]
    changed = {name: set() for name in BASE_INPUTS[model]}
    for parameters in PARAMETER_SETS[model]:
        for name, outputs in _changed_outputs(model, parameters).items():
            changed[name] |= outputs
    for name in BASE_INPUTS[model]:
        assert changed[name] == {o for o in expected if name in expected[o]}, name


def test_smc_s_uses_the_measured_acceleration_or_the_nominal_model():
    measured = _changed_outputs(Model.SMC, {"acceleration_source": 0})
    nominal = _changed_outputs(Model.SMC, {"acceleration_source": 1})
    assert "s" in measured["a"] and "s" not in measured["P_L"]
    assert "s" in nominal["P_L"] and not nominal["a"]


@pytest.mark.parametrize("model", list(Model))
@pytest.mark.parametrize("set_index", [0, 1])
def test_initial_unknowns_depend_only_on_the_declared_knowns(model, set_index):
    sets = PARAMETER_SETS[model]
    slave, vr = _slave(model, **sets[set_index % len(sets)])
    for name, value in BASE_INPUTS[model].items():
        slave.set_real([vr[name]], [value])
    specs = {s.name: s for s in slave.VARIABLES}
    outputs = [s.name for s in slave.VARIABLES if s.causality.name == "output"]
    knowns = [s.name for s in slave.VARIABLES if s.causality.name in ("input", "parameter")]
    md_deps = {}
    for o in outputs:
        s = specs[o]
        md_deps[o] = set(s.initial_depends_on if s.initial_depends_on is not None
                         else s.depends_on + tuple(n for n in knowns
                                                   if specs[n].causality.name == "parameter"))
    base = _read(slave, vr, outputs)
    assert all(math.isfinite(b) for b in base)
    for name in knowns:
        old = slave.value(name)
        if specs[name].integer:
            continue  # selectors: covered by the declared "all parameters"
        slave.set_real([vr[name]], [old * 1.1 + 1e-3])
        new = _read(slave, vr, outputs)
        slave.set_real([vr[name]], [old])
        for o, a, b in zip(outputs, base, new):
            if a != b:
                assert name in md_deps[o], (o, name)


def test_docs_show_the_current_variable_tables():
    from pathlib import Path

    from ehss_fmi.fmu.build import variable_tables

    text = (Path(__file__).resolve().parents[2] / "docs" / "fmus.md").read_text()
    assert variable_tables() in text
