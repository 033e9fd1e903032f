"""Timed actions and noise in the master (ehss_fmi.master.actions), on mock FMUs.

The mocks are exact discrete-time systems (docs in mockbuild.py): the integrator
x_{n+1} = x_n + h u_n is exact for an input held over the step, the gain y = k u + b is
evaluated when read, the source y = t (mm) is known in closed form. So every expected
value below is computed independently from those equations; the tolerances (1e-12)
only absorb rounding over at most 20 steps of O(1) values, far below the effects
checked (>= 1e-3).
"""

from __future__ import annotations

import numpy as np
import pytest

from ehss_fmi.master import (
    Action,
    Algorithm,
    Component,
    Connection,
    Experiment,
    Noise,
    Ramp,
    Recorder,
    System,
    SystemConsistencyError,
    simulate,
)
from ehss_fmi.master.actions import NOISE_BLOCK, NoiseSignal

ROUNDING = 1e-12
H = 0.1
FIXED = [Algorithm.JACOBI, Algorithm.GAUSS_SEIDEL, Algorithm.JACOBI_DELAYED]


def run(system, variables, actions=(), noise=(), algorithm=Algorithm.JACOBI, stop=1.0, step=H):
    rec = Recorder(variables)
    outcome = simulate(system, Experiment(stop=stop, step=step, algorithm=algorithm), [rec], actions, noise)
    assert outcome.completed, outcome.message
    return rec.result


def chain(fmus) -> System:
    """source y = t [mm] -> gain u [m] (scale 1e-3 from the units) -> integrator."""
    return System([Component("src", fmus["MockSource"]), Component("gain", fmus["MockGain"]),
                   Component("integ", fmus["MockIntegrator"])],
                  [Connection("src.y", "gain.u"), Connection("gain.y", "integ.u")])


@pytest.mark.parametrize("algorithm", FIXED + [Algorithm.VARIABLE_STEP])
def test_set_until_restores_an_unconnected_input(fmus, algorithm):
    system = System([Component("integ", fmus["MockIntegrator"], {"u": 0.25})])
    r = run(system, ["integ.x", "integ.u"], [Action(0.3, "integ.u", set=2.0, until=0.6)], algorithm=algorithm)
    n = np.arange(11)
    u = np.where((n >= 3) & (n < 6), 2.0, 0.25)  # the value before the action (0.25) returns at 0.6
    np.testing.assert_array_equal(r["integ.u"], u)  # recorded as sent, at its point
    np.testing.assert_allclose(r["integ.x"], np.concatenate([[0.0], np.cumsum(H * u[:-1])]), rtol=0, atol=ROUNDING)


@pytest.mark.parametrize("algorithm", [Algorithm.JACOBI, Algorithm.VARIABLE_STEP])
def test_add_biases_a_connection_until(fmus, algorithm):
    system = chain(fmus)
    system = System([system.component("src").replace(parameters={"a": 0.0, "c": 2.0}),  # y = 2 mm
                     *system.components[1:]], system.connections)
    r = run(system, ["gain.u", "integ.x"], [Action(0.2, "gain.u", add=0.5, until=0.4)], algorithm=algorithm)
    n = np.arange(11)
    u = 2e-3 + np.where((n >= 2) & (n < 4), 0.5, 0.0)  # the connection's mm -> m conversion, then the bias
    np.testing.assert_allclose(r["gain.u"], u, rtol=0, atol=ROUNDING)
    # inputs held over each interval: variable step takes the whole interval (no error)
    np.testing.assert_allclose(r["integ.x"], np.concatenate([[0.0], np.cumsum(H * u[:-1])]), rtol=0, atol=ROUNDING)


def test_gauss_seidel_steps_with_the_action_of_the_step_start(fmus):
    """Gauss-Seidel (order src, gain, integ): the gain is fed src(t_{n+1}) before it steps
    from t_n; the bias it gets is the one in effect at t_n."""
    r = run(chain(fmus), ["integ.x"], [Action(0.2, "gain.u", add=0.5, until=0.4)], algorithm=Algorithm.GAUSS_SEIDEL)
    n = np.arange(10)
    u = 1e-3 * ((n + 1) * H) + np.where((n >= 2) & (n < 4), 0.5, 0.0)
    np.testing.assert_allclose(r["integ.x"], np.concatenate([[0.0], np.cumsum(H * u)]), rtol=0, atol=ROUNDING)


@pytest.mark.parametrize("algorithm", [Algorithm.JACOBI, Algorithm.VARIABLE_STEP])
def test_set_overrides_a_connection_and_ramp_on_a_tunable_parameter(fmus, algorithm):
    actions = [Action(0.3, "gain.u", set=5.0, until=0.5),                 # the connection drives again at 0.5
               Action(0.6, "gain.k", ramp=Ramp(to=3.0, duration=0.2), until=0.9)]  # k = 1 -> 3, held, 1 again
    r = run(chain(fmus), ["gain.u", "gain.y"], actions, algorithm=algorithm)
    n = np.arange(11)
    u = np.where((n >= 3) & (n < 5), 5.0, 1e-3 * n * H)
    k = np.select([n < 6, n == 6, n == 7, n == 8], [1.0, 1.0, 2.0, 3.0], 1.0)  # the start value 1 returns
    np.testing.assert_allclose(r["gain.u"], u, rtol=0, atol=ROUNDING)
    np.testing.assert_allclose(r["gain.y"], k * u, rtol=0, atol=ROUNDING)


def test_nested_actions_return_to_the_value_before_each(fmus):
    system = System([Component("integ", fmus["MockIntegrator"])])
    actions = [Action(0.2, "integ.u", set=1.0, until=0.8), Action(0.4, "integ.u", set=3.0, until=0.6),
               Action(0.5, "integ.u", ramp=Ramp(to=0.0, duration=0.4, start=2.0), until=0.7)]
    r = run(system, ["integ.u"], actions)
    # 0.5: the ramp (started last) wins, from 2 towards 0 (-0.5 per step); 0.6: the set of
    # 0.4 ends, the ramp still runs; 0.7: the ramp ends, the set of 0.2 is in effect again
    expected = [0, 0, 1, 1, 3, 2, 1.5, 1, 0, 0, 0]
    np.testing.assert_allclose(r["integ.u"], expected, rtol=0, atol=ROUNDING)


def test_multi_rate_component_gets_the_action_at_its_own_points(fmus):
    system = System([Component("integ", fmus["MockIntegrator"], step_multiple=2)])
    r = run(system, ["integ.x"], [Action(0.4, "integ.u", set=1.0)])
    np.testing.assert_allclose(r["integ.x"][::2], [0, 0, 0, 0.2, 0.4, 0.6], rtol=0, atol=ROUNDING)


def test_seeded_noise_is_bit_identical_and_added_exactly(fmus):
    noise = [Noise("gain.u", std=1e-3, seed=42)]
    first = run(chain(fmus), ["src.y", "gain.u"], noise=noise, stop=2.0, step=0.01)
    again = run(chain(fmus), ["src.y", "gain.u"], noise=noise, stop=2.0, step=0.01)
    assert first.tobytes() == again.tobytes()
    samples = NoiseSignal(noise[0], 0.01).samples(201)
    # the value sent: (connection value) + noise sample, the same float operations
    np.testing.assert_array_equal(first["gain.u"], (1e-3 * first["src.y"] + 0.0) + samples)
    other = run(chain(fmus), ["gain.u"], noise=[Noise("gain.u", std=1e-3, seed=43)], stop=2.0, step=0.01)
    assert np.max(np.abs(other["gain.u"] - first["gain.u"])) > 1e-4


def test_noise_statistics_blocks_sample_time_and_band():
    white = NoiseSignal(Noise("a.u", std=2.0, seed=7), 1e-3).samples(3 * NOISE_BLOCK)
    # 12288 samples: the sample std is within 3 % of 2.0 with probability > 0.999
    assert abs(np.std(white) - 2.0) < 0.06 and abs(np.mean(white)) < 0.06
    # counter-based: sample s does not depend on the samples drawn before it
    late = NoiseSignal(Noise("a.u", std=2.0, seed=7), 1e-3)
    assert late.normal(2 * NOISE_BLOCK + 5) * 2.0 == white[2 * NOISE_BLOCK + 5]
    held = NoiseSignal(Noise("a.u", std=1.0, seed=7, sample_time=3e-3), 1e-3).samples(9)
    assert held[0] == held[1] == held[2] != held[3] == held[4] == held[5]
    banded = NoiseSignal(Noise("a.u", std=1.0, seed=7, band=10.0), 1e-3).samples(20000)
    decay = np.exp(-2 * np.pi * 10.0 * 1e-3)
    lag1 = np.corrcoef(banded[:-1], banded[1:])[0, 1]
    # AR(1) with coefficient 0.939: the estimate's standard error is ~0.003 here
    assert abs(lag1 - decay) < 0.02
    assert abs(np.std(banded) - 1.0) < 0.15  # correlated samples: fewer effective draws


def test_action_problems_are_located(fmus, cfmu_kit):
    kit = cfmu_kit.feedthrough(2)
    system = System([Component("src", fmus["MockSource"]), Component("gain", fmus["MockGain"]),
                     Component("kit", kit), Component("slow", fmus["MockIntegrator"], step_multiple=2)],
                    [Connection("src.y", "gain.u")])
    actions = [
        Action(0.1, "nope.u", set=1.0),                     # 0: unknown component
        Action(0.1, "gain.w", set=1.0),                     # 1: unknown variable
        Action(0.1, "gain.y", set=1.0),                     # 2: an output
        Action(0.1, "kit.Real_fixed_parameter", set=1.0),   # 3: a fixed parameter
        Action(0.1, "kit.Integer_input", set=1.0),          # 4: not a Real
        Action(0.15, "kit.Real_input", set=1.0),            # 5: off the grid
        Action(1.0, "kit.Real_input", set=1.0),             # 6: at the stop time
        Action(0.1, "slow.u", set=1.0),                     # 7: not a point of the slow component
        Action(0.1, "gain.k", add=1.0),                     # 8: add on a parameter
        Action(0.2, "gain.u", ramp=Ramp(to=1.0, duration=0.1)),  # 9: ramp on a connection, no start
        Action(0.2, "kit.Real_input", set=1.0, until=1.25),      # 10: until after the stop
    ]
    noise = [Noise("gain.k", std=1.0, seed=1), Noise("kit.Real_input", std=1.0, seed=1, sample_time=0.15)]
    with pytest.raises(SystemConsistencyError) as caught:
        simulate(system, Experiment(stop=1.0, step=H), [], actions, noise)
    text = {p.path: p.message for p in caught.value.problems}
    assert "unknown component 'nope'" in text["actions[0].target"]
    assert "has no variable 'w'" in text["actions[1].target"]
    assert "gain.y has causality output" in text["actions[2].target"]
    assert "variability 'fixed': only tunable parameters" in text["actions[3].target"]
    assert "kit.Integer_input is Integer" in text["actions[4].target"]
    assert text["actions[5].at"].startswith("0.15: not a communication point")
    assert text["actions[6].at"].startswith("1.0: outside the run")
    assert "not a communication point of slow (step_multiple 2" in text["actions[7].at"]
    assert "add (a bias) applies to inputs" in text["actions[8].add"]
    assert "give the ramp's start value (ramp.from)" in text["actions[9].ramp"]
    assert text["actions[10].until"].startswith("1.25: outside the run")
    assert "noise applies to inputs" in text["noise[0].target"]
    assert "multiple of the communication step" in text["noise[1].sample_time"]
    assert len(caught.value.problems) == 13  # nothing else, nothing twice


def test_action_objects_refuse_malformed_fields():
    from ehss_fmi.master import DefinitionError

    with pytest.raises(DefinitionError, match="exactly one of set, add, ramp"):
        Action(0.1, "a.u", set=1.0, add=2.0)
    with pytest.raises(DefinitionError, match="until = 0.1: must be > at"):
        Action(0.1, "a.u", set=1.0, until=0.1)
    with pytest.raises(DefinitionError, match="ramp.duration = 0.0: must be > 0"):
        Ramp(1.0, 0.0)
    with pytest.raises(DefinitionError, match="seed = -1: must be an integer >= 0"):
        Noise("a.u", 1.0, -1)
    with pytest.raises(DefinitionError, match="std = nan: must be a finite number"):
        Noise("a.u", float("nan"), 1)
