"""Tiny PythonFMU test slaves, built once per test session.

Each slave script gets a unique module file name, because PythonFMU imports the
slave modules into the one module cache of the test process. The slaves
override ``to_xml`` to declare ModelStructure dependencies and units, which
stock PythonFMU does not write.
"""

from __future__ import annotations

import textwrap
import zipfile
from pathlib import Path

COMMON = '''
import math
from xml.etree.ElementTree import Element, SubElement
from pythonfmu import Boolean, Fmi2Slave, Fmi2Causality, Fmi2Variability, Integer, Real, String
from pythonfmu.enums import Fmi2Status


def _decorate(root, dependencies, units):
    """Add dependencies="..." to ModelStructure outputs and unit="..." to Reals; declare
    needsExecutionTool="false" like the project FMUs (docs/fmus.md)."""
    root.find("CoSimulation").set("needsExecutionTool", "false")
    variables = root.find("ModelVariables")
    index = {sv.get("name"): str(i + 1) for i, sv in enumerate(variables)}
    for unknown in root.find("ModelStructure").iter("Unknown"):
        name = list(variables)[int(unknown.get("index")) - 1].get("name")
        if name in dependencies:
            unknown.set("dependencies", " ".join(index[d] for d in dependencies[name]))
    if units:
        defs = Element("UnitDefinitions")
        for unit in sorted(set(units.values())):
            SubElement(defs, "Unit", name=unit)
        root.insert(1, defs)
        for sv in variables:
            if sv.get("name") in units and sv.find("Real") is not None:
                sv.find("Real").set("unit", units[sv.get("name")])
    return root


def param(slave, name):
    slave.register_variable(Real(name, causality=Fmi2Causality.parameter, variability=Fmi2Variability.tunable))
'''

SLAVES = {
    # x' = u, exact for u held over the step; x(0) = x0
    "MockIntegrator": '''
class MockIntegrator(Fmi2Slave):
    DEPENDENCIES = {"x": []}
    UNITS = {}

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.u, self.x, self.x0 = 0.0, 0.0, 0.0
        self.register_variable(Real("u", causality=Fmi2Causality.input))
        self.register_variable(Real("x", causality=Fmi2Causality.output))
        param(self, "x0")

    def to_xml(self, model_options=dict()):
        return _decorate(super().to_xml(model_options), self.DEPENDENCIES, self.UNITS)

    def exit_initialization_mode(self):
        self.x = self.x0

    def do_step(self, t, h):
        self.x += h * self.u
        return True
''',
    # y = k*u + b (direct feedthrough); rejects |k| > 1e6 at initialization
    "MockGain": '''
class MockGain(Fmi2Slave):
    DEPENDENCIES = {"y": ["u"]}
    UNITS = {"u": "m", "y": "m"}

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.u, self.y, self.k, self.b = 0.0, 0.0, 1.0, 0.0
        self.register_variable(Real("u", causality=Fmi2Causality.input))
        self.register_variable(Real("y", causality=Fmi2Causality.output))
        param(self, "k")
        param(self, "b")

    def to_xml(self, model_options=dict()):
        return _decorate(super().to_xml(model_options), self.DEPENDENCIES, self.UNITS)

    def exit_initialization_mode(self):
        if not abs(self.k) <= 1e6:
            self.log(f"parameter k = {self.k!r} rejected: |k| must be <= 1e6", Fmi2Status.error)
            raise ValueError("k out of range")

    def get_real(self, vrs):
        self.y = self.k * self.u + self.b
        return super().get_real(vrs)

    def do_step(self, t, h):
        return True
''',
    # y = a*t + c + amp*sin(omega*t), output in mm
    "MockSource": '''
class MockSource(Fmi2Slave):
    DEPENDENCIES = {"y": []}
    UNITS = {"y": "mm"}

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.y, self.a, self.c, self.amp, self.omega, self.t = 0.0, 1.0, 0.0, 0.0, 1.0, 0.0
        self.count = 0
        self.register_variable(Real("y", causality=Fmi2Causality.output))
        self.register_variable(Integer("count", causality=Fmi2Causality.output, variability=Fmi2Variability.discrete))
        for name in ("a", "c", "amp", "omega"):
            param(self, name)

    def to_xml(self, model_options=dict()):
        return _decorate(super().to_xml(model_options), self.DEPENDENCIES, self.UNITS)

    def _update(self):
        self.y = self.a * self.t + self.c + self.amp * math.sin(self.omega * self.t)

    def setup_experiment(self, start_time, stop_time, tolerance):
        self.t = start_time

    def exit_initialization_mode(self):
        self._update()

    def do_step(self, t, h):
        self.t = t + h
        self.count += 1
        self._update()
        return True
''',
    # integrator that fails (error log + exception) once t >= fail_at
    "MockFailing": '''
class MockFailing(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.u, self.x, self.fail_at = 0.0, 0.0, 0.5
        self.register_variable(Real("u", causality=Fmi2Causality.input))
        self.register_variable(Real("x", causality=Fmi2Causality.output))
        param(self, "fail_at")

    def to_xml(self, model_options=dict()):
        return _decorate(super().to_xml(model_options), {"x": []}, {})

    def do_step(self, t, h):
        if t >= self.fail_at - 1e-12:
            self.log(f"pressure sensor saturated at t={t:.3f}", Fmi2Status.error)
            raise RuntimeError("saturated")
        self.x += h * self.u
        return True
''',
    # integrator that discards steps with t >= discard_at or h > max_step
    "MockDiscard": '''
class MockDiscard(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.u, self.x, self.discard_at, self.max_step = 0.0, 0.0, 0.5, 1e300
        self.register_variable(Real("u", causality=Fmi2Causality.input))
        self.register_variable(Real("x", causality=Fmi2Causality.output))
        param(self, "discard_at")
        param(self, "max_step")

    def to_xml(self, model_options=dict()):
        return _decorate(super().to_xml(model_options), {"x": []}, {})

    def do_step(self, t, h):
        if t >= self.discard_at - 1e-12 or h > self.max_step:
            self.log(f"step {h:g} from t={t:.3f} rejected", Fmi2Status.warning)
            return False
        self.x += h * self.u
        return True
''',
    # typed counter: while enable, count += increment each step; outputs of every FMI 2.0 type
    # (even: count is even; label: prefix + tag + count; level = count / 2); no feedthrough
    "MockCounter": '''
class MockCounter(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.enable, self.increment, self.tag = True, 1, ""
        self.first, self.prefix = 0, "n="
        self.count, self.even, self.label, self.level = 0, True, "", 0.0
        self.register_variable(Boolean("enable", causality=Fmi2Causality.input, variability=Fmi2Variability.discrete))
        self.register_variable(Integer("increment", causality=Fmi2Causality.input, variability=Fmi2Variability.discrete))
        self.register_variable(String("tag", causality=Fmi2Causality.input, variability=Fmi2Variability.discrete))
        self.register_variable(Integer("first", causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed))
        self.register_variable(String("prefix", causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed))
        self.register_variable(Integer("count", causality=Fmi2Causality.output, variability=Fmi2Variability.discrete))
        self.register_variable(Boolean("even", causality=Fmi2Causality.output, variability=Fmi2Variability.discrete))
        self.register_variable(String("label", causality=Fmi2Causality.output, variability=Fmi2Variability.discrete))
        self.register_variable(Real("level", causality=Fmi2Causality.output, variability=Fmi2Variability.discrete))

    def to_xml(self, model_options=dict()):
        return _decorate(super().to_xml(model_options), {"count": [], "even": [], "label": [], "level": []}, {})

    def _update(self):
        self.even = self.count % 2 == 0
        self.label = f"{self.prefix}{self.tag}{self.count}"
        self.level = self.count / 2

    def exit_initialization_mode(self):
        self.count = self.first
        self._update()

    def do_step(self, t, h):
        if self.enable:
            self.count += self.increment
        self._update()
        return True
''',
    # a vendor-style controller: Boolean enable and Integer mode (0 off, 1 P-law, 2 half gain)
    # u = gain(mode) * K_p * (x_ref - x) while enabled, else 0 (direct feedthrough)
    "MockVendorController": '''
class MockVendorController(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.x, self.x_ref, self.enable, self.mode, self.K_p, self.u = 0.0, 0.0, False, 0, 30.0, 0.0
        self.register_variable(Real("x", causality=Fmi2Causality.input))
        self.register_variable(Real("x_ref", causality=Fmi2Causality.input))
        self.register_variable(Boolean("enable", causality=Fmi2Causality.input, variability=Fmi2Variability.discrete))
        self.register_variable(Integer("mode", causality=Fmi2Causality.input, variability=Fmi2Variability.discrete))
        self.register_variable(Real("u", causality=Fmi2Causality.output))
        param(self, "K_p")

    def to_xml(self, model_options=dict()):
        return _decorate(super().to_xml(model_options), {"u": ["x", "x_ref", "enable", "mode"]}, {"x": "m", "x_ref": "m", "u": "A"})

    def get_real(self, vrs):
        gain = {0: 0.0, 1: 1.0, 2: 0.5}.get(self.mode, 0.0) if self.enable else 0.0
        self.u = gain * self.K_p * (self.x_ref - self.x)
        return super().get_real(vrs)

    def do_step(self, t, h):
        return True
''',
    # its supervisor: enable from t_enable, mode 1 then 2 from t_switch, a 1 mm reference
    "MockSupervisor": '''
class MockSupervisor(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.t_enable, self.t_switch, self.enable, self.mode, self.x_ref = 0.0, 1e300, False, 1, 1e-3
        self.register_variable(Boolean("enable", causality=Fmi2Causality.output, variability=Fmi2Variability.discrete))
        self.register_variable(Integer("mode", causality=Fmi2Causality.output, variability=Fmi2Variability.discrete))
        self.register_variable(Real("x_ref", causality=Fmi2Causality.output))
        param(self, "t_enable")
        param(self, "t_switch")

    def to_xml(self, model_options=dict()):
        return _decorate(super().to_xml(model_options), {"enable": [], "mode": [], "x_ref": []}, {"x_ref": "m"})

    def _update(self, t):
        self.enable = t >= self.t_enable - 1e-12
        self.mode = 1 if t < self.t_switch - 1e-12 else 2

    def exit_initialization_mode(self):
        self._update(0.0)

    def do_step(self, t, h):
        self._update(t + h)
        return True
''',
    # gain without ModelStructure dependencies (stock PythonFMU description)
    "MockPlainGain": '''
class MockPlainGain(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.u, self.y, self.k = 0.0, 0.0, 1.0
        self.register_variable(Real("u", causality=Fmi2Causality.input))
        self.register_variable(Real("y", causality=Fmi2Causality.output))
        param(self, "k")

    def get_real(self, vrs):
        self.y = self.k * self.u
        return super().get_real(vrs)

    def do_step(self, t, h):
        return True
''',
}

FMI3_GAIN = '''
from pythonfmu3 import Fmi3Slave, Fmi3Causality, Fmi3Variability, Float64


class MockGain3(Fmi3Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.time, self.u, self.y, self.k = 0.0, 0.0, 0.0, 1.0
        self.register_variable(Float64("time", causality=Fmi3Causality.independent, variability=Fmi3Variability.continuous))
        self.register_variable(Float64("u", causality=Fmi3Causality.input, start=0.0))
        self.register_variable(Float64("y", causality=Fmi3Causality.output))
        self.register_variable(Float64("k", causality=Fmi3Causality.parameter, variability=Fmi3Variability.tunable))

    def get_float64(self, vrs):
        self.y = self.k * self.u
        return super().get_float64(vrs)

    def do_step(self, t, h):
        return True
'''

ME_ONLY_XML = """<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="MeOnly" guid="{00000000-0000-0000-0000-000000000000}">
  <ModelExchange modelIdentifier="MeOnly"/>
  <ModelVariables>
    <ScalarVariable name="x" valueReference="0" causality="output"><Real/></ScalarVariable>
  </ModelVariables>
  <ModelStructure><Outputs><Unknown index="1"/></Outputs></ModelStructure>
</fmiModelDescription>
"""


def build_all(dest: Path) -> dict[str, Path]:
    """Build every mock FMU into ``dest``; keys are the model names."""
    from pythonfmu import FmuBuilder

    dest.mkdir(parents=True, exist_ok=True)
    scripts = dest / "scripts"
    scripts.mkdir(exist_ok=True)
    fmus: dict[str, Path] = {}
    for name, body in SLAVES.items():
        script = scripts / f"ehss_mock_{name.lower()}.py"
        script.write_text(textwrap.dedent(COMMON) + textwrap.dedent(body))
        fmus[name] = Path(FmuBuilder.build_FMU(script, dest=dest, canGetAndSetFMUstate=True, canSerializeFMUstate=True))
    stateless = scripts / "ehss_mock_integrator_nostate.py"
    stateless.write_text(textwrap.dedent(COMMON) + textwrap.dedent(SLAVES["MockIntegrator"]).replace("MockIntegrator", "MockIntegratorNoState"))
    fmus["MockIntegratorNoState"] = Path(FmuBuilder.build_FMU(stateless, dest=dest))
    # every PythonFMU FMU the suite runs in-process gets the project's native loader, which
    # also keeps PythonFMU's library from corrupting the heap at exit (docs/fmus.md, "Exit")
    from ehss_fmi.fmu.native import compile_loader_bytes, install_native_loader_if_possible

    loader = compile_loader_bytes()
    for name in [*SLAVES, "MockIntegratorNoState"]:
        install_native_loader_if_possible(fmus[name], loader=loader)
    fmus["MockGain3"] = _build_fmi3(dest, scripts)
    fmus["MeOnly"] = dest / "MeOnly.fmu"
    with zipfile.ZipFile(fmus["MeOnly"], "w") as zf:
        zf.writestr("modelDescription.xml", ME_ONLY_XML)
    fmus["NotAZip"] = dest / "NotAZip.fmu"
    fmus["NotAZip"].write_text("this is not an FMU\n")
    return fmus


def _build_fmi3(dest: Path, scripts: Path) -> Path:
    from pythonfmu3 import FmuBuilder as Fmu3Builder

    script = scripts / "ehss_mock_gain3.py"
    script.write_text(textwrap.dedent(FMI3_GAIN))
    out = dest / "fmi3"
    return Path(Fmu3Builder.build_FMU(script, dest=out, canGetAndSetFMUState=True))
