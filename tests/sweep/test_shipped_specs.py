"""The sweep specs shipped in scenarios/sweeps/ are valid and as large as promised."""

from __future__ import annotations

from pathlib import Path

import pytest

from ehss_fmi.sweep.cases import expand
from ehss_fmi.sweep.spec import load_spec

SWEEPS = Path(__file__).resolve().parents[2] / "scenarios" / "sweeps"
BASES = [SWEEPS.parent / "paper_step_200kg.toml", SWEEPS.parent / "paper_step_200kg_pid.toml"]
absent = [p.name for p in BASES if not p.is_file()]
assert not absent, f"base scenarios missing: {absent}"


@pytest.mark.parametrize("name, runs", [("mass_grid_smc_pid", 48),
                                        ("monte_carlo_plant", 2000), ("mass_smoke", 3)])
def test_shipped_spec(name, runs):
    spec = load_spec(SWEEPS / f"{name}.toml")
    cases = expand(spec)
    assert len(cases) == spec.run_count == runs
    if spec.monte_carlo is not None:
        assert spec.monte_carlo.draws >= 1000
    if name == "mass_grid_smc_pid":
        masses = sorted({dict(c.parameters)["plant.m"] for c in cases})
        assert masses[0] == 20.0 and masses[-1] == 250.0 and len(masses) == 24
        assert [v.name for v in spec.variants] == ["smc", "pid"]


def test_any_prefix_of_the_monte_carlo_is_paired():
    """Variants are innermost: the first 2k runs are k draws, each with SMC and with PID
    on the same plant (what --max-runs and an interrupted sweep keep)."""
    cases = expand(load_spec(SWEEPS / "monte_carlo_plant.toml"))
    head = cases[:20]
    assert [c.variant for c in head] == ["smc", "pid"] * 10
    assert [c.draw for c in head] == [j for j in range(10) for _ in (0, 1)]
    for smc, pid in zip(head[::2], head[1::2]):
        assert smc.parameters == pid.parameters
