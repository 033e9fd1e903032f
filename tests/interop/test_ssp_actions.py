"""[[actions]] and [[noise]] travel in the ehss-fmi annotation of an exported SSP archive
and are read back: the archive's run is bit-identical to the scenario's (same reasons as
in test_ssp_run.py: same FMU files, values written with repr, deterministic master and
a noise that depends only on its seed)."""
from __future__ import annotations

import zipfile
from dataclasses import replace

import numpy as np
import pytest

from ehss_fmi.master import Action, Noise, Ramp, VariableRef
from ehss_fmi.run import run_scenario
from ehss_fmi.ssp import SSD_NAME, SspFormatError, export_ssp, open_ssp, run_ssp

ACTIONS = (Action(0.01, VariableRef("plant", "F_ext"), set=3000.0, until=0.03),
           Action(0.02, VariableRef("controller", "x"), add=1e-5),
           Action(0.03, VariableRef("plant", "F_ext"), ramp=Ramp(-500.0, 0.01, 100.0)))
NOISE = (Noise(VariableRef("controller", "x"), 2e-6, 7, band=200.0, sample_time=2e-4),)


def test_actions_and_noise_round_trip_through_the_archive(step_scenario, tmp_path):
    scenario = replace(step_scenario, actions=ACTIONS, noise=NOISE)
    ssp = export_ssp(scenario, tmp_path / "acts.ssp", build=False)
    with zipfile.ZipFile(ssp) as zf:
        ssd = zf.read(SSD_NAME).decode()
    assert '<ehss:Action at="0.01" target="plant.F_ext" set="3000.0" until="0.03"/>' in ssd
    assert 'rampTo="-500.0" rampDuration="0.01" rampFrom="100.0"' in ssd
    assert '<ehss:Noise target="controller.x" std="2e-06" seed="7" band="200.0" sampleTime="0.0002"/>' in ssd
    with open_ssp(ssp) as system:
        assert system.settings.actions[1] == {"target": "controller.x", "at": 0.02, "add": 1e-5}
    via_ssp = run_ssp(ssp, None, figures=False)
    assert via_ssp.scenario.actions == ACTIONS and via_ssp.scenario.noise == NOISE
    direct = run_scenario(scenario, None, figures=False, build=False)
    for name in direct.result.dtype.names:
        assert np.array_equal(direct.result[name], via_ssp.result[name]), name
    plain = run_scenario(step_scenario, None, figures=False, build=False)
    assert np.max(np.abs(plain.result["plant.x"] - direct.result["plant.x"])) > 1e-6  # they acted
    assert via_ssp.summary["actions"] == direct.summary["actions"]


def test_a_malformed_action_in_the_annotation_is_located(step_scenario, tmp_path):
    ssp = export_ssp(replace(step_scenario, actions=ACTIONS[:1]), tmp_path / "a.ssp", build=False)
    broken = tmp_path / "broken.ssp"
    with zipfile.ZipFile(ssp) as zin, zipfile.ZipFile(broken, "w") as zout:
        for info in zin.infolist():
            data = zin.read(info.filename)
            if info.filename == SSD_NAME:
                data = data.replace(b'set="3000.0"', b'set="3000.0" add="1.0"')
            zout.writestr(info, data)
    with pytest.raises(SspFormatError, match=r"ehss:Action \[0\] \(plant.F_ext\): action on plant.F_ext: "
                                             r"give exactly one of set, add, ramp \(got set, add\)"):
        run_ssp(broken, None, figures=False)
