"""
The sampled closed-loop optimum: its approach to the continuous value, grid error, policy.

The dynamic program is exact in time (the chain of the predicted statistic), so as dt
shrinks its value must fall monotonically (a finer sampling can repeat a coarser
policy) toward the continuous optimum, and stay below the open-loop ZOH energy.
"""

import dataclasses
import statistics
import time

import numpy as np
import pytest
from qeelgs_ros.engine import ModelError
from test_feedback import answer, drone, kappa_constant, planar


@pytest.mark.parametrize('plant', [drone, kappa_constant])
def test_sampled_value_falls_monotonically_toward_the_continuous_one(plant):
    values = []
    for steps in (4, 8, 16, 32):
        closed, _ = answer(plant(), p1=0.9, p0=0.7, sample_time=1.0 / steps)
        result = closed.result
        assert result.e_min_feedback < result.e_min_feedback_zoh < result.e_min_zoh
        values.append(result.e_min_feedback_zoh)
    assert all(coarse > fine for coarse, fine in zip(values, values[1:]))
    excess = [value - result.e_min_feedback for value in values]
    assert excess[-1] < 0.5 * excess[0]


def test_grid_error_estimate_bounds_the_error():
    model = drone()
    coarse = answer(model, p1=0.9, p0=0.7, sample_time=0.1)[0].result
    fine = answer(model, p1=0.9, p0=0.7, sample_time=0.1, grid_step=0.0025)[0].result
    error = abs(coarse.e_min_feedback_zoh - fine.e_min_feedback_zoh)
    assert error <= coarse.e_min_feedback_zoh_grid_error
    assert coarse.e_min_feedback_zoh_grid_error < 2e-4 * coarse.e_min_feedback_zoh


def test_policy_maps_states_to_commands():
    model = planar()
    closed, solver = answer(model, p1=0.8, sample_time=0.1)
    policy = closed.policy
    rng = np.random.default_rng(3)
    states = rng.standard_normal((64, 4)) * 0.3
    for k in (0, 7, policy.steps - 1):
        batch = policy.commands(k, states)
        for x, row in zip(states[:5], batch[:5]):
            u = policy.command(k, x)
            np.testing.assert_allclose(u, row, rtol=1e-12, atol=1e-15)
            alpha = policy.multiplier(k, policy.statistic_at(k, x))
            np.testing.assert_allclose(u, alpha * policy.directions[k], rtol=1e-12, atol=1e-15)
    probability, complement = policy.success_probability(0, model.x0)
    assert probability == pytest.approx(closed.result.p1, rel=1e-9)
    assert complement == pytest.approx(closed.result.q1, rel=1e-9)
    energy, p, q = policy.evaluate(closed.frame.start, closed.frame.spread)
    assert energy == pytest.approx(closed.result.e_min_feedback_zoh, rel=1e-9)
    assert p == pytest.approx(closed.result.p1, rel=1e-9)


def test_policy_lookup_is_fast():
    closed, _ = answer(drone(), p1=0.9, p0=0.7, sample_time=0.01)
    policy = closed.policy
    x = np.array([0.1, -0.2])
    samples = []
    for _ in range(5):
        start = time.perf_counter()
        for k in range(policy.steps):
            policy.command(k, x)
        samples.append((time.perf_counter() - start) / policy.steps)
    # The benchmark measures it (target 50 us); here only a bound a loaded machine keeps.
    assert statistics.median(samples) < 1e-3


def test_clipping_lowers_probability_and_energy_and_is_reported():
    model = drone()
    free = answer(model, p1=0.9, p0=0.7, sample_time=0.1)[0]
    largest = max(float(np.abs(free.policy.command(k, model.x0)).max())
                  for k in range(free.policy.steps))
    clipped = answer(model, p1=0.9, p0=0.7, sample_time=0.1, max_command=0.5 * largest)[0]
    result = clipped.result
    assert result.max_command == 0.5 * largest
    assert result.p1_clipped < result.p1
    assert result.p1_clipped + result.q1_clipped == pytest.approx(1.0, abs=1e-12)
    assert result.energy_clipped < result.e_min_feedback_zoh
    assert float(np.abs(clipped.policy.command(0, model.x0)).max()) <= 0.5 * largest


def test_tail_target_and_lowering_target():
    model = drone()
    tail = answer(model, q1=1e-6, p0=0.7, sample_time=0.1)[0]
    result = tail.result
    _, p, q = tail.policy.evaluate(tail.frame.start)
    assert q == pytest.approx(1e-6, rel=1e-8)
    assert result.e_min_feedback < result.e_min_feedback_zoh < result.e_min_zoh
    assert result.e_min_feedback > result.kappa_min * result.kl_divergence
    lower = answer(model, p1=0.3, p0=0.7, sample_time=0.1)[0]
    assert lower.frame.sign == -1.0
    _, p, q = lower.policy.evaluate(lower.frame.start)
    assert p == pytest.approx(0.3, rel=1e-9)
    assert lower.result.e_min_feedback < lower.result.e_min_feedback_zoh
    assert lower.result.e_min_feedback_zoh < lower.result.e_min_zoh


def test_both_metrics_coincide_on_the_drone():
    closed, _ = answer(drone(), p1=0.9, p0=0.7, sample_time=0.1, mode='discrete',
                       metrics=('zoh', 'discrete'))
    result = closed.result
    assert closed.policy.mode == 'discrete'
    assert result.e_min_zoh == pytest.approx(result.e_min_discrete, rel=1e-9)
    assert result.e_min_feedback_zoh == pytest.approx(result.e_min_feedback_discrete, rel=1e-6)


def test_too_large_a_policy_table_is_refused():
    with pytest.raises(ModelError) as error:
        answer(drone(), p1=0.9, p0=0.7, sample_time=1.0 / 40000)
    assert error.value.field == 'sample_time'


def test_scaled_policy_is_a_different_policy():
    closed, _ = answer(drone(), p1=0.9, p0=0.7, sample_time=0.1)
    wrong = dataclasses.replace(closed.policy, alpha=0.8 * closed.policy.alpha)
    energy, p, _ = wrong.evaluate(closed.frame.start)
    assert p < closed.result.p1 - 0.01 and energy < closed.result.e_min_feedback_zoh
