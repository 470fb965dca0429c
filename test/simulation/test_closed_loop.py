"""The closed-loop path simulator against exact moments, and its reproducibility."""

from types import SimpleNamespace

import numpy as np
import pytest
from qeelgs_ros.simulation import halfspace, simulate_zoh, Stopped
from qeelgs_ros.simulation.closed_loop import ENERGY, simulate_feedback
from scipy.stats import norm


class LinearPolicy:
    """``U_k = v_k + K x``: a linear feedback with a feedforward, batched over paths."""

    def __init__(self, feedforward, gain, weight):
        self.feedforward = np.asarray(feedforward, dtype=float)
        self.gain = np.asarray(gain, dtype=float)
        self.weight = np.asarray(weight, dtype=float)

    @property
    def steps(self):
        return self.feedforward.shape[0]

    def commands(self, k, states):
        return self.feedforward[k] + states @ self.gain.T


def scalar_chain(a=0.9, b=0.5, s2=0.2):
    return SimpleNamespace(A_d=np.array([[a]]), B_d=np.array([[b]]), Sigma_d=np.array([[s2]]))


def test_linear_feedback_matches_the_exact_terminal_law_and_energy():
    """Closed loop x' = (a + b k) x + b v + xi is Gaussian; E[u^2] from its exact moments."""
    a, b, s2, k, steps = 0.9, 0.5, 0.2, -0.6, 8
    v = np.linspace(0.3, 1.0, steps)
    policy = LinearPolicy(v[:, None], [[k]], [[0.7]])
    closed = a + b * k
    mean, var, energy = 0.4, 0.0, 0.0
    for step in range(steps):
        # E[u^2] = (v + k m)^2 + k^2 var.
        energy += 0.5 * 0.7 * ((v[step] + k * mean) ** 2 + k * k * var)
        mean, var = closed * mean + b * v[step], closed * closed * var + s2
    threshold = 1.0
    exact = norm.sf((threshold - mean) / np.sqrt(var))
    result = simulate_feedback(scalar_chain(a, b, s2), policy, 40000, seed=1,
                               statistics={'event': halfspace([1.0], threshold)}, x0=[0.4])
    assert abs(result['event'].value - exact) <= 4 * result['event'].se
    assert abs(result[ENERGY].value - energy) <= 4 * result[ENERGY].se
    assert result.paths == 40000 and result.steps == steps and result.complete


def test_zero_gain_equals_the_open_loop_simulator_in_law():
    """A feedforward-only policy has the terminal law of the same ZOH inputs."""
    chain = scalar_chain()
    inputs = np.full((5, 1), 0.8)
    policy = LinearPolicy(inputs, [[0.0]], [[1.0]])
    event = {'event': halfspace([1.0], 2.0)}
    closed = simulate_feedback(chain, policy, 30000, seed=2, statistics=event)
    opened = simulate_zoh(chain, inputs, 30000, seed=3, statistics=event)
    difference = closed['event'].value - opened['event'].value
    assert abs(difference) <= 4 * np.hypot(closed['event'].se, opened['event'].se)
    assert closed[ENERGY].value == pytest.approx(0.5 * 0.64 * 5, rel=1e-12)
    assert closed[ENERGY].se == pytest.approx(0.0, abs=1e-12)


def test_numbers_do_not_depend_on_the_chunk_size_and_seed_repeats():
    policy = LinearPolicy(np.full((6, 1), 0.2), [[-0.3]], [[1.0]])
    options = {'statistics': {'event': halfspace([1.0], 0.5)}, 'P0': [[0.1]]}
    small = simulate_feedback(scalar_chain(), policy, 40000, seed=7, chunk=1, **options)
    large = simulate_feedback(scalar_chain(), policy, 40000, seed=7, **options)
    other = simulate_feedback(scalar_chain(), policy, 40000, seed=8, **options)
    for name in ('event', ENERGY):
        assert small[name].value == pytest.approx(large[name].value, rel=1e-12, abs=1e-15)
    assert other[ENERGY].value != large[ENERGY].value


def test_progress_and_stop():
    policy = LinearPolicy(np.zeros((3, 1)), [[-0.3]], [[1.0]])
    seen = []
    # One state: blocks of 16384 paths, so 40000 paths are three chunks of one block.
    simulate_feedback(scalar_chain(), policy, 40000, seed=0, chunk=1,
                      progress=lambda fraction, value, se: seen.append(fraction))
    assert seen[-1] == 1.0 and len(seen) == 3
    calls = []

    def stop():
        calls.append(1)
        return len(calls) > 2
    with pytest.raises(Stopped) as stopped:
        simulate_feedback(scalar_chain(), policy, 40000, seed=0, chunk=1, should_stop=stop)
    assert 0 < stopped.value.partial.paths < 40000 and not stopped.value.partial.complete


def test_bad_path_count():
    with pytest.raises(ValueError, match='paths'):
        simulate_feedback(scalar_chain(), LinearPolicy(np.zeros((1, 1)), [[0.0]], [[1.0]]), 0)
