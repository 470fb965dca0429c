"""The time-varying ZOH chain of a schedule, simulated: its items, moments, the constant case."""

import math

import numpy as np
import pytest
from qeelgs_ros.engine import Model, Solver
from qeelgs_ros.simulation import (chain_items, halfspace, projection, simulate_zoh,
                                   simulate_zoh_schedule)
import support.reference as mpr
from support.schedule_plants import cache_of, DIRECTIONS, GRIDS, PLANTS, reference, schedule_of

#: Paths of the Monte Carlo checks, and the largest accepted deviation in standard errors.
PATHS, Z_LIMIT = 40_000, 4.5


@pytest.mark.parametrize('plant, grid', [('two', 'misaligned'), ('three', 'coarse')])
def test_the_items_compose_to_the_schedules_transition_and_noise(plant, grid):
    cache = cache_of(plant)
    sampled = cache.sampled(cache.schedule.horizon, GRIDS[plant][grid])
    items = chain_items(sampled)
    assert sum(count for *_, count in items) == sampled.steps
    assert len(items) >= 2 and any(count == 1 for *_, count in items)  # a straddling step
    n = cache.schedule.state_dim
    transition, noise = np.eye(n), np.zeros((n, n))
    for A_d, _, Sigma_d, count in items:
        for _ in range(count):
            transition, noise = A_d @ transition, A_d @ noise @ A_d.T + Sigma_d
    ref = reference(plant)
    assert mpr.relative_error(transition, ref.F) <= 1e-13
    assert mpr.relative_error(noise, ref.V) <= 1e-12


def test_simulated_moments_under_the_optimal_plan_are_the_engines():
    w = np.array(DIRECTIONS['two'][1])
    model = Model.from_schedule(schedule_of(PLANTS['two']), w=w, x0=[0.3, -0.2],
                                sample_time=GRIDS['two']['misaligned'])
    solver = Solver(model)
    plan = solver.plan(p1=0.95)
    sampled = solver.cache.sampled(model.horizon, model.sample_time)
    statistics = {'y': projection(w), 'y2': lambda x: (x @ w) ** 2}
    result = simulate_zoh_schedule(sampled, plan.u, PATHS, seed=5, statistics=statistics)
    grams = solver.cache.horizon()
    mean = float(w @ grams.transition @ model.x0) + plan.shift
    variance = grams.V_factor.form(w)[0]
    estimate = result['y']
    assert abs(estimate.value - mean) <= Z_LIMIT * math.sqrt(variance / PATHS)
    second = result['y2'].value - estimate.value ** 2
    assert abs(second - variance) <= Z_LIMIT * variance * math.sqrt(2.0 / PATHS)
    # The first segment's chain on the whole horizon has another variance: the check can fail.
    first = Model.create(PLANTS['two'][0]['A'], PLANTS['two'][0]['B'],
                         PLANTS['two'][0]['Sigma'], horizon=model.horizon, w=w)
    constant = Solver(first).cache.horizon(model.horizon).V_factor.form(w)[0]
    assert abs(constant - variance) > 20 * variance * math.sqrt(2.0 / PATHS)


def test_a_constant_plant_is_simulated_bit_for_bit_as_its_chain():
    model = Model.create([[0.0, 1.0], [-1.0, -0.3]], [[0.0], [1.0]], [[0.1, 0.0], [0.0, 0.2]],
                         horizon=1.0, w=[1.0, 0.0], sample_time=0.05, P0=[[0.01, 0.0],
                                                                          [0.0, 0.02]])
    solver = Solver(model)
    plan = solver.plan(p1=0.8)
    sampled = solver.cache.sampled(model.horizon, model.sample_time)
    options = {'statistics': {'event': halfspace(model.w, 0.0)}, 'x0': model.x0,
               'P0': model.P0, 'log_likelihood': True}
    one = simulate_zoh(sampled.chain, plan.u, 3000, seed=9, **options)
    two = simulate_zoh_schedule(sampled, plan.u, 3000, seed=9, **options)
    assert one.estimates == two.estimates and one.chain_kl == two.chain_kl
