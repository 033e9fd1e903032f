"""Expansion of specs into cases: counts, stable ids, reproducible seeds and draws."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from ehss_fmi.sweep.cases import draw_values, expand, run_id, run_seed
from ehss_fmi.sweep.spec import Distribution, DistributionKind, loads_spec


def spec_text(seed: int = 11, draws: int = 4, masses: str = "[20.0, 135.0, 250.0]") -> str:
    return f"""
[sweep]
name = "t"
base = "base.toml"
seed = {seed}
[grid]
"plant.m" = {masses}
"controller.mu_0" = [10.0, 20.0]
[monte_carlo]
draws = {draws}
[monte_carlo.parameters]
"plant.beta_e" = {{ distribution = "lognormal", median = 700e6, sigma = 0.1 }}
"plant.b" = {{ distribution = "normal", mean = 19.84e3, std = 2e3 }}
[[variants]]
name = "smc"
[[variants]]
name = "pid"
scenario = "pid.toml"
"""


@pytest.fixture
def make(tmp_path: Path):
    (tmp_path / "base.toml").write_text("")
    (tmp_path / "pid.toml").write_text("")
    return lambda **kw: loads_spec(spec_text(**kw), directory=tmp_path)


def test_count_and_cartesian_product(make):
    cases = expand(make())
    assert len(cases) == 2 * 3 * 2 * 4 == 48
    assert [c.index for c in cases] == list(range(48))
    smc = [c for c in cases if c.variant == "smc"]
    points = {(dict(c.parameters)["plant.m"], dict(c.parameters)["controller.mu_0"])
              for c in smc}
    assert points == {(m, mu) for m in (20.0, 135.0, 250.0) for mu in (10.0, 20.0)}
    assert {c.draw for c in smc} == {0, 1, 2, 3}
    assert len({c.run_id for c in cases}) == 48
    assert len({c.seed for c in cases}) == 48
    pid = [c for c in cases if c.variant == "pid"]
    assert all(c.scenario.endswith("pid.toml") for c in pid)
    assert all(c.scenario.endswith("base.toml") for c in smc)


def test_same_seed_same_cases_other_seed_other_draws(make):
    first, again, other = expand(make()), expand(make()), expand(make(seed=12))
    assert first == again
    assert [c.run_id for c in first] == [c.run_id for c in again]
    beta = [dict(c.parameters)["plant.beta_e"] for c in first]
    beta_other = [dict(c.parameters)["plant.beta_e"] for c in other]
    assert all(a != b for a, b in zip(beta, beta_other))
    assert {c.run_id for c in first}.isdisjoint({c.run_id for c in other})


def test_draws_are_common_to_variants_and_grid_points(make):
    cases = expand(make())
    by_draw: dict[int, set] = {}
    for c in cases:
        p = dict(c.parameters)
        by_draw.setdefault(c.draw, set()).add((p["plant.beta_e"], p["plant.b"]))
    assert all(len(values) == 1 for values in by_draw.values())  # paired comparisons
    assert len({next(iter(v)) for v in by_draw.values()}) == 4


def test_growing_the_spec_keeps_ids_and_values_of_existing_runs(make):
    small = {c.run_id: c.parameters for c in expand(make(draws=4))}
    big = {c.run_id: c.parameters for c in expand(make(draws=9, masses="[20.0, 135.0, 250.0, 75.0]"))}
    assert set(small) <= set(big)
    assert all(big[k] == v for k, v in small.items())


def test_run_id_and_seed_are_pure_functions():
    params = (("plant.m", 20.0), ("plant.b", 1.5e4))
    assert run_id("smc", params) == run_id("smc", tuple(reversed(params)))
    assert run_id("smc", params) != run_id("pid", params)
    assert run_id("smc", (("plant.m", 20.0),)) != run_id("smc", (("plant.m", 20),))
    assert run_id("smc", (("plant.m", 20.0),)) != run_id("smc", (("plant.m", 20.000000000000004),))
    assert len(run_id("smc", params)) == 16
    assert run_seed(5, 3) == run_seed(5, 3) != run_seed(5, 4)
    assert 0 <= run_seed(5, 3) < 2 ** 63
    # the same stream as SeedSequence.spawn: child (1, i) of the spec seed
    child = np.random.SeedSequence(5, spawn_key=(1,)).spawn(4)[3]
    assert run_seed(5, 3) == int(child.generate_state(1, np.uint64)[0] >> np.uint64(1))


N = 20_000
"""Sample size for the moment checks."""


@pytest.mark.parametrize("dist", [
    Distribution(DistributionKind.UNIFORM, low=20.0, high=250.0),
    Distribution(DistributionKind.NORMAL, mean=19.84e3, std=2e3),
    Distribution(DistributionKind.LOGNORMAL, median=700e6, sigma=0.2),
    Distribution(DistributionKind.TRUNCNORMAL, mean=0.0, std=2e-3, low=0.0, high=5e-3),
    Distribution(DistributionKind.TRUNCNORMAL, mean=10e6, std=1e6, low=8e6, high=1.2e7),
], ids=lambda d: d.kind.value)
def test_sample_moments_within_statistical_tolerance(dist):
    """Sample mean and std against the exact moments, within 5 standard errors.

    SE(mean) = sigma/sqrt(N); SE(std) ~ sqrt(mu4 - sigma^4)/(2 sigma sqrt(N)) (delta
    method, mu4 the 4th central moment, estimated from the sample). At 5 SE a correct
    sampler fails with probability < 1e-6 per check for any seed, while a wrong
    parametrisation (e.g. numpy's lognormal mean taken as the median: a 2 % shift here,
    about 14 SE) fails.
    """
    x = dist.sample(np.random.default_rng(123), N)
    mean, std = dist.moments()
    se_mean = std / math.sqrt(N)
    centred = x - x.mean()
    mu4 = float(np.mean(centred ** 4))
    se_std = math.sqrt(max(mu4 - std ** 4, 0.0)) / (2.0 * std * math.sqrt(N))
    assert abs(x.mean() - mean) < 5 * se_mean
    assert abs(x.std(ddof=1) - std) < 5 * se_std
    if dist.low is not None:
        assert x.min() >= dist.low and x.max() <= dist.high


def test_lognormal_median_and_truncnormal_exact_moments():
    d = Distribution(DistributionKind.LOGNORMAL, median=700e6, sigma=0.2)
    x = d.sample(np.random.default_rng(1), N)
    # median of N draws: SE = 1.2533 sigma_ln m / sqrt(N) relative, about 0.18 %; 5 SE ~ 0.9 %
    assert abs(np.median(x) / 700e6 - 1.0) < 5 * 1.2533 * 0.2 / math.sqrt(N)
    # half-normal on [0, inf): mean std*sqrt(2/pi), std std*sqrt(1 - 2/pi)
    half = Distribution(DistributionKind.TRUNCNORMAL, mean=0.0, std=1.0, low=0.0, high=math.inf)
    mean, std = half.moments()
    assert mean == pytest.approx(math.sqrt(2 / math.pi), rel=1e-12)
    assert std == pytest.approx(math.sqrt(1 - 2 / math.pi), rel=1e-12)


def test_monte_carlo_draws_through_the_spec(tmp_path: Path):
    """The per-draw generators of the expansion give the distribution too (4000 draws)."""
    (tmp_path / "base.toml").write_text("")
    spec = loads_spec("""
[sweep]
name = "mc"
base = "base.toml"
seed = 2024
[monte_carlo]
draws = 4000
[monte_carlo.parameters]
"plant.m" = { distribution = "uniform", low = 20.0, high = 250.0 }
"plant.P_s" = { distribution = "normal", mean = 10e6, std = 0.5e6 }
""", directory=tmp_path)
    cases = expand(spec)
    assert len(cases) == 4000 and cases[17].parameters == draw_values(spec, 17)
    m = np.array([dict(c.parameters)["plant.m"] for c in cases])
    ps = np.array([dict(c.parameters)["plant.P_s"] for c in cases])
    n = len(cases)
    assert abs(m.mean() - 135.0) < 5 * (230.0 / math.sqrt(12)) / math.sqrt(n)
    assert abs(ps.mean() - 10e6) < 5 * 0.5e6 / math.sqrt(n)
    assert abs(ps.std(ddof=1) - 0.5e6) < 5 * 0.5e6 / math.sqrt(2 * n)
    assert 20.0 <= m.min() and m.max() <= 250.0
    # independent parameters: sample correlation within 5/sqrt(n)
    assert abs(np.corrcoef(m, ps)[0, 1]) < 5 / math.sqrt(n)
