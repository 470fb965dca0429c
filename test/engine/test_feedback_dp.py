"""
The sampled closed-loop optimum: its approach to the continuous value, grid error, policy.

The dynamic program is exact in time (the chain of the predicted statistic), so as dt
shrinks its value must fall monotonically (a finer sampling can repeat a coarser
policy) toward the continuous optimum, and stay below the open-loop ZOH energy.
"""

import dataclasses
import math
import statistics
import time

import numpy as np
import pytest
from qeelgs_ros.engine import feedback_dp, feedback_grid, feedback_root, ModelError
from qeelgs_ros.engine.feedback_grid import Grid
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


@pytest.mark.parametrize('plant, target, dt', [
    (drone, {'q1': 1e-6, 'p0': 0.7}, 0.1), (drone, {'p1': 0.3, 'p0': 0.7}, 0.1),
    (planar, {'p1': 0.85}, 0.1), (kappa_constant, {'p1': 0.9, 'p0': 0.6}, 0.125)])
def test_grid_error_estimate_bounds_the_error_elsewhere(plant, target, dt):
    model = plant()
    coarse = answer(model, sample_time=dt, **target)[0].result
    fine = answer(model, sample_time=dt, grid_step=0.0025, **target)[0].result
    error = abs(coarse.e_min_feedback_zoh - fine.e_min_feedback_zoh)
    assert error <= coarse.e_min_feedback_zoh_grid_error
    assert coarse.e_min_feedback_zoh_grid_error < 1e-3 * coarse.e_min_feedback_zoh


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


# -- the fast paths: families, kernels, coarse-to-fine root -----------------------------------


def _drone_chain(sample_time=0.1):
    closed, _ = answer(drone(), p1=0.9, p0=0.7, sample_time=sample_time)
    return closed


def test_a_family_sweep_equals_single_sweeps():
    closed = _drone_chain()
    chain, grid = closed.policy.chain, closed.policy.grid
    lams = closed.result.lam * np.array([0.5, 1.0, 3.0])
    family = feedback_dp.backward(chain, grid, lams)
    for row, lam in enumerate(lams):
        single = feedback_dp.backward(chain, grid, float(lam))
        for name in ('value', 'cost', 'miss', 'hit'):
            np.testing.assert_allclose(getattr(family, name)[row], getattr(single, name),
                                       rtol=1e-12, atol=1e-14)


def test_reused_kernel_spectra_equal_the_direct_smoothing():
    grid = Grid(start=-3.0, step=0.01, size=601)
    values = np.stack([np.tanh(grid.points), np.exp(-grid.points ** 2)])
    for variance in (1e-6, 4e-4, 0.01, 0.3):
        kernel = feedback_grid.step_kernel(variance, grid.step)
        np.testing.assert_allclose(feedback_grid.Smoother(kernel, grid.size)(values),
                                   feedback_grid.smooth(values, kernel), rtol=0, atol=1e-13)


def test_rowwise_cubic_equals_the_shared_one():
    grid = Grid(start=-1.0, step=0.05, size=41)
    rng = np.random.default_rng(5)
    values = rng.standard_normal((3, 2, grid.size))
    z = rng.uniform(-1.5, 1.5, (2, grid.size))
    rows = feedback_grid.cubic_rows(grid, values, z)
    for row in range(2):
        np.testing.assert_allclose(rows[:, row], feedback_grid.cubic(grid, values[:, row],
                                                                     z[row]), rtol=1e-13,
                                   atol=1e-14)


@pytest.mark.parametrize('case', [{'p1': 0.9}, {'q1': 1e-6}, {'p1': 0.3}])
def test_coarse_to_fine_root_equals_the_secant_root(case):
    closed = answer(drone(), p0=0.7, sample_time=0.1, **case)[0]
    policy, frame = closed.policy, closed.frame
    target = frame.target
    # The secant method alone on the fine grid, from the continuous multiplier.
    reference = feedback_dp.solve(policy.chain, policy.grid, frame.start, frame.spread,
                                  target.q, target.p, closed.result.lam)
    assert closed.result.e_min_feedback_zoh == pytest.approx(reference.energy, rel=1e-9)
    energy, p, q = policy.evaluate(frame.start, frame.spread)
    assert energy == pytest.approx(reference.energy, rel=1e-9)
    assert min(p, q) == pytest.approx(min(target.p, target.q), rel=1e-9)


def test_family_root_of_a_known_function():
    # residual(x) = log(miss) - log(q1) with miss = q0 exp(-(x - 1)): root x = 1 + log(q0/q1).
    q0, q1 = 0.3, 1e-4

    def sweep(points):
        miss = q0 * np.exp(-(points - 1.0))
        return np.log(miss) - math.log(q1), -miss

    found = feedback_root.family_root(sweep, sweep, 0.0)
    assert found.log_lam == pytest.approx(1.0 + math.log(q0 / q1), abs=1e-10)
    assert found.slope == pytest.approx(-1.0, rel=1e-8)
    with pytest.raises(ArithmeticError):
        feedback_root.family_root(lambda x: (np.ones_like(x), x), sweep, 0.0)


@pytest.mark.parametrize('plant, target', [(planar, {'p1': 0.85}),
                                           (drone, {'q1': 1e-6, 'p0': 0.7})])
def test_the_second_metric_equals_its_own_search(plant, target):
    # The metric computed second starts from the first's multiplier (or reuses it when
    # the chains agree); computed first, it searches for its own.
    both = answer(plant(), sample_time=0.1, mode='zoh', metrics=('zoh', 'discrete'),
                  **target)[0].result
    alone = answer(plant(), sample_time=0.1, mode='discrete', metrics=('discrete',),
                   **target)[0].result
    assert both.e_min_feedback_discrete == pytest.approx(alone.e_min_feedback_discrete,
                                                         rel=1e-9)
    assert both.e_min_feedback_discrete_grid_error <= 2 * max(
        alone.e_min_feedback_discrete_grid_error, 1e-12 * alone.e_min_feedback_discrete)


def test_a_box_on_the_command_is_an_interval_on_the_multiplier():
    model = planar()
    free = answer(model, p1=0.85, sample_time=0.1)[0].policy
    largest = np.max([np.abs(free.command(k, model.x0)) for k in range(free.steps)], axis=0)
    limits = (0.4 * largest[0], 0.7 * largest[1])
    policy = free.with_max_command(limits)
    rng = np.random.default_rng(7)
    states = model.x0 + rng.standard_normal((200, 4)) * 0.3
    box = np.array(limits)
    for k in (0, 5, policy.steps - 1):
        batch = policy.commands(k, states)
        unlimited = free.commands(k, states)
        assert (np.abs(batch) <= box).all()
        for x, row in zip(states[:20], batch[:20]):
            np.testing.assert_allclose(policy.command(k, x), row, rtol=1e-12, atol=1e-15)
            assert (np.abs(policy.command(k, x)) <= box).all()
        # Along the direction: the multiplier saturates at a_k = min_i c_i / |d_i|.
        direction = policy.directions[k]
        bound = np.min(box / np.abs(direction))
        alpha = policy.multiplier(k, policy.statistic_at(k, states))
        np.testing.assert_allclose(batch, np.clip(alpha, -bound, bound)[:, np.newaxis]
                                   * direction, rtol=1e-14, atol=1e-15 * box.max())
        saturated = np.abs(alpha) > bound
        assert saturated.any() and not saturated.all()
        binding = int(np.argmin(box / np.abs(direction)))
        assert (np.abs(batch[saturated, binding]) == box[binding]).all()
        np.testing.assert_array_equal(batch[~saturated], unlimited[~saturated])
    # The limited policy's evaluation is that of its table saturated at +-a_k (normalized).
    bounds = np.min(box / np.abs(policy.directions), axis=1) * policy.scale
    table = np.clip(free.alpha, -bounds[:, np.newaxis], bounds[:, np.newaxis])
    expected = dataclasses.replace(free, alpha=table).evaluate(0.0)
    np.testing.assert_allclose(policy.evaluate(0.0), expected, rtol=1e-12)
    # A number is the same limit for every input.
    same = free.with_max_command(limits[0])
    np.testing.assert_array_equal(same.command(3, model.x0),
                                  free.with_max_command((limits[0],) * 2).command(3, model.x0))


@pytest.mark.parametrize('limits, words', [
    ([1.0, 2.0, 3.0], 'expected one number or 2'), ([1.0, -1.0], 'must be finite and > 0'),
    (0.0, 'must be finite and > 0'), ('1', 'expected numbers'), ([[1.0, 2.0]], 'expected one'),
    ([1.0, math.inf], 'must be finite')])
def test_bad_command_limits_name_the_field(limits, words):
    with pytest.raises(ModelError) as error:
        answer(planar(), p1=0.85, sample_time=0.1, max_command=limits)
    assert error.value.field == 'max_command' and words in str(error.value)
