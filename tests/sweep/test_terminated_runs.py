"""A run that an FMU ends by asking to terminate (issue 19 item 7) is an ok run of a sweep,
stored with the time it ended at (``end_time_s``). The FMU is the C kit's feedthrough
(tests/cfmus) asking to terminate at 0.35 s of 1 s: ``Real_integral = Real_input * t``."""

from __future__ import annotations

import pytest

from cfmus.kit import Capabilities
from ehss_fmi.sweep.cases import expand
from ehss_fmi.sweep.execute import execute_case
from ehss_fmi.sweep.runner import run_case
from ehss_fmi.sweep.spec import load_spec
from ehss_fmi.sweep.store import ResultStore, Status


def test_terminated_run_is_stored_ok_with_its_end_time(cfmu_kit, tmp_path):
    fmu = cfmu_kit.feedthrough(2, capabilities=Capabilities(terminate_at=0.35))
    (tmp_path / "stops.toml").write_text(f'''
[scenario]
name = "stops"
[components.vendor]
fmu = "{fmu}"
parameters = {{ Real_input = 1.0 }}
units = {{ Real_integral = "A" }}
[experiment]
stop = 1.0
communication_step = 0.1
[roles]
current = "vendor.Real_integral"
''')
    (tmp_path / "spec.toml").write_text('''
[sweep]
name = "stops"
base = "stops.toml"
seed = 1
metrics = ["max_abs_u"]
[grid]
"vendor.Real_input" = [1.0, 2.0]
''')
    spec = load_spec(tmp_path / "spec.toml")
    store = ResultStore(tmp_path / "results.csv", spec.varied, spec.metrics, fsync=False)
    with store:
        for case in expand(spec):
            result = execute_case(run_case, case)
            assert result.status is Status.OK, result.error
            store.append(case, result)
    rows = sorted(store.rows(), key=lambda r: r["vendor.Real_input"])
    assert [r["status"] for r in rows] == ["ok", "ok"]
    assert [r["end_time_s"] for r in rows] == [0.35, 0.35]
    # max |Real_integral| over the run = u * 0.35 s (the integral at the termination point)
    assert [r["max_abs_u"] for r in rows] == pytest.approx([0.35, 0.7], rel=1e-14)
