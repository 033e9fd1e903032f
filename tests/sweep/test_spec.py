"""Parsing and validation of sweep specs: every error names file, key path and value."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from ehss_fmi.sweep.errors import SweepSpecError
from ehss_fmi.sweep.spec import METRIC_NAMES, AxisKind, DistributionKind, load_spec, loads_spec

GOOD = """
[sweep]
name = "mass"
base = "base.toml"
seed = 7
metrics = ["settling_time", "max_abs_u"]

[grid]
"plant.m" = { linspace = [20.0, 250.0, 24] }
"controller.mu_0" = { values = [10.0, 20.0] }

[monte_carlo]
draws = 5
[monte_carlo.parameters]
"plant.beta_e" = { distribution = "lognormal", median = 700e6, sigma = 0.1 }

[[variants]]
name = "smc"

[[variants]]
name = "pid"
scenario = "pid.toml"
fmus = { controller = "PidController.fmu" }
parameters = { "controller.K_p" = 30.0 }
"""


def test_good_spec_is_parsed_into_typed_objects(write_spec):
    path = write_spec(GOOD)
    spec = load_spec(path)
    assert spec.name == "mass" and spec.seed == 7 and spec.file == path.resolve()
    assert spec.base == (path.parent / "base.toml").resolve()
    assert spec.metrics == ("settling_time", "max_abs_u")
    mass, mu = spec.grid
    assert mass.name == "plant.m" and mass.kind is AxisKind.LINSPACE
    assert len(mass.values) == 24 and mass.values[0] == 20.0 and mass.values[-1] == 250.0
    assert mass.values[1] == pytest.approx(20.0 + 230.0 / 23)
    assert mu.values == (10.0, 20.0)
    (beta,) = spec.monte_carlo.parameters
    assert beta.name == "plant.beta_e"
    assert beta.distribution.kind is DistributionKind.LOGNORMAL
    assert beta.distribution.median == 700e6 and beta.distribution.sigma == 0.1
    smc, pid = spec.variants
    assert smc.scenario == spec.base and smc.fmus == () and smc.parameters == ()
    assert pid.scenario == (path.parent / "pid.toml").resolve()
    assert pid.fmus == (("controller", "PidController.fmu"),)
    assert pid.parameters == (("controller.K_p", 30.0),)
    assert spec.varied == ("plant.m", "controller.mu_0", "plant.beta_e")
    assert spec.run_count == 2 * 24 * 2 * 5
    with pytest.raises(AttributeError):
        spec.seed = 8  # frozen


def test_dotted_keys_equal_quoted_keys(write_spec):
    quoted = load_spec(write_spec("""
        [sweep]
        name = "a"
        base = "base.toml"
        seed = 1
        [grid]
        "plant.m" = [20.0, 75.0]
        [monte_carlo]
        draws = 3
        parameters = { "plant.b" = { distribution = "normal", mean = 2e4, std = 1e3 } }
        """, "a.toml"))
    dotted = load_spec(write_spec("""
        [sweep]
        name = "a"
        base = "base.toml"
        seed = 1
        [grid]
        plant.m = { values = [20.0, 75.0] }
        [monte_carlo]
        draws = 3
        [monte_carlo.parameters.plant]
        b = { distribution = "normal", mean = 2e4, std = 1e3 }
        """, "b.toml"))
    assert quoted.grid[0].values == dotted.grid[0].values == (20.0, 75.0)
    assert quoted.grid[0].name == dotted.grid[0].name == "plant.m"
    assert quoted.monte_carlo == dotted.monte_carlo
    assert quoted.metrics == METRIC_NAMES  # default: every ResponseMetrics field
    assert [v.name for v in quoted.variants] == ["base"]


HEADER = """
[sweep]
name = "x"
base = "base.toml"
seed = 1
"""

BAD = [
    # (body appended to a valid header or replacing it, key path, value, words in reason)
    ("[grid]\n\"plant.m\" = [1.0]\nextra = 3\n", "grid.extra", 3, "component.parameter"),
    ("colour = 'red'\n[grid]\n\"plant.m\" = [1.0]\n", "sweep.colour", "red", "unknown key"),
    ("[grid]\n\"plant.m\" = { linspace = [20.0, 250.0] }\n",
     'grid."plant.m".linspace', [20.0, 250.0], "[start, stop, count]"),
    ("[grid]\n\"plant.m\" = { linspace = [20.0, 250.0, 0] }\n",
     'grid."plant.m".linspace[2]', 0, ">= 1"),
    ("[grid]\n\"plant.m\" = { values = [20.0, 20.0] }\n",
     'grid."plant.m".values', [20.0, 20.0], "distinct"),
    ("[grid]\n\"plant.m\" = { values = [20.0], step = 1 }\n",
     'grid."plant.m".step', 1, "unknown key"),
    ("[grid]\n\"plant.m\" = { geomspace = [0.0, 1.0, 3] }\n",
     'grid."plant.m".geomspace', [0.0, 1.0, 3], "start > 0"),
    ("[grid]\nmass = [20.0]\n", "grid.mass", [20.0], "component.parameter"),
    ("[monte_carlo]\ndraws = 10\n[monte_carlo.parameters]\n"
     "\"plant.b\" = { distribution = \"gamma\", k = 2 }\n",
     'monte_carlo.parameters."plant.b".distribution', "gamma", "unknown distribution"),
    ("[monte_carlo]\ndraws = 10\n[monte_carlo.parameters]\n"
     "\"plant.b\" = { distribution = \"normal\", mean = 2e4, std = -1.0 }\n",
     'monte_carlo.parameters."plant.b".std', -1.0, "> 0"),
    ("[monte_carlo]\ndraws = 10\n[monte_carlo.parameters]\n"
     "\"plant.m\" = { distribution = \"uniform\", low = 250.0, high = 20.0 }\n",
     'monte_carlo.parameters."plant.m".high', 20.0, "must be > low"),
    ("[monte_carlo]\ndraws = 10\n[monte_carlo.parameters]\n"
     "\"plant.m\" = { distribution = \"uniform\", low = 20.0 }\n",
     'monte_carlo.parameters."plant.m".high', None, "missing"),
    ("[monte_carlo]\ndraws = 10\n[monte_carlo.parameters]\n"
     "\"plant.m\" = { distribution = \"normal\", mean = 100.0, std = 5.0, low = 0.0 }\n",
     'monte_carlo.parameters."plant.m".low', 0.0, "unknown key"),
    ("[monte_carlo]\ndraws = 0\n[monte_carlo.parameters]\n"
     "\"plant.m\" = { distribution = \"uniform\", low = 20.0, high = 250.0 }\n",
     "monte_carlo.draws", 0, ">= 1"),
    ("[monte_carlo]\ndraws = 2.5\n[monte_carlo.parameters]\n"
     "\"plant.m\" = { distribution = \"uniform\", low = 20.0, high = 250.0 }\n",
     "monte_carlo.draws", 2.5, "integer"),
    ("[grid]\n\"plant.m\" = [20.0]\n[monte_carlo]\ndraws = 2\n[monte_carlo.parameters]\n"
     "\"plant.m\" = { distribution = \"uniform\", low = 20.0, high = 250.0 }\n",
     "<root>", "plant.m", "varied twice"),
    ("[grid]\n\"plant.m\" = [20.0]\n[[variants]]\nname = \"a\"\n[[variants]]\nname = \"a\"\n",
     "variants[1].name", "a", "twice"),
    ("[grid]\n\"plant.m\" = [20.0]\n[[variants]]\nname = \"a\"\n"
     "parameters = { \"plant.m\" = 30.0 }\n",
     'variants[0].parameters."plant.m"', 30.0, "varied by the sweep"),
    ("[grid]\n\"plant.m\" = [20.0]\n[[variants]]\nname = \"b\"\nscenario = \"nope.toml\"\n",
     "variants[0].scenario", "nope.toml", "no such file"),
    ("[grid]\n\"plant.m\" = [20.0]\n[[variants]]\nname = \"b\"\ncontroler = \"x\"\n",
     "variants[0].controler", "x", "unknown key"),
    ("", "<root>", None, "[grid], a [monte_carlo]"),
    ("[grid]\n\"plant.m\" = [20.0]\n[extras]\na = 1\n", "extras", {"a": 1}, "unknown key"),
]


@pytest.mark.parametrize("body, key, value, reason", BAD, ids=[b[1] for b in BAD])
def test_errors_name_file_key_and_value(write_spec, body, key, value, reason):
    path = write_spec(HEADER + body)
    with pytest.raises(SweepSpecError) as info:
        load_spec(path)
    error = info.value
    assert (error.file, error.key, error.value) == (str(path), key, value)
    assert reason in error.reason
    assert str(error).startswith(f"{path}: {key} = {value!r}: ")


@pytest.mark.parametrize("sweep, key, value", [
    ('name = "x"\nbase = "missing.toml"\nseed = 1\n', "sweep.base", "missing.toml"),
    ('name = "x"\nbase = "base.toml"\nseed = -1\n', "sweep.seed", -1),
    ('name = "x"\nbase = "base.toml"\n', "sweep.seed", None),
    ('name = "a b"\nbase = "base.toml"\nseed = 1\n', "sweep.name", "a b"),
    ('name = "x"\nbase = "base.toml"\nseed = 1\nmetrics = ["settling_time", "rise"]\n',
     "sweep.metrics[1]", "rise"),
    ('name = "x"\nbase = "base.toml"\nseed = 1\nmetrics = []\n', "sweep.metrics", []),
])
def test_errors_in_the_sweep_table(write_spec, sweep, key, value):
    path = write_spec("[sweep]\n" + sweep + "[grid]\n\"plant.m\" = [20.0]\n")
    with pytest.raises(SweepSpecError) as info:
        load_spec(path)
    assert (info.value.file, info.value.key, info.value.value) == (str(path), key, value)


def test_toml_syntax_error_names_the_file(write_spec):
    path = write_spec("[sweep\nname = 1\n")
    with pytest.raises(SweepSpecError) as info:
        load_spec(path)
    assert info.value.file == str(path) and "not valid TOML" in info.value.reason


def test_missing_spec_file(tmp_path: Path):
    with pytest.raises(SweepSpecError) as info:
        load_spec(tmp_path / "absent.toml")
    assert info.value.reason == "no such file"


def test_truncnormal_bounds_without_probability_are_rejected(tmp_path: Path):
    (tmp_path / "base.toml").write_text("")
    with pytest.raises(SweepSpecError) as info:
        loads_spec(HEADER + "[monte_carlo]\ndraws = 2\n[monte_carlo.parameters]\n"
                   "\"plant.tau_v\" = { distribution = \"truncnormal\", mean = 0.0, "
                   "std = 1e-3, low = 1.0, high = 2.0 }\n", directory=tmp_path)
    assert info.value.file == "<string>"
    assert info.value.key == 'monte_carlo.parameters."plant.tau_v"'
    assert "no probability" in info.value.reason
    assert math.isclose(info.value.value["low"], 1.0)
