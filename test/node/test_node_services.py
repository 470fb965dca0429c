"""
The node's services against the engine run in this process on the same parameter file.

One node subprocess serves the whole module.  Answers must equal the engine's
numbers exactly (same engine path, same floats); bad requests get
``success: false`` with the engine's message, and the node keeps answering.
"""

import math

import numpy as np
import pytest
from qeelgs_interfaces.srv import ComputeMinEnergy, ComputeProbability, ComputeSnr, PlanTrajectory

from qeelgs_ros.engine import ModelError, Solver
from qeelgs_ros.params import load_model
from support.ros_harness import DRONE

pytestmark = pytest.mark.ros


@pytest.fixture(scope='module')
def solver():
    return Solver(load_model(DRONE))


def same(a, b):
    """Exact equality, NaN equal to NaN, None (no value) equal to NaN."""
    if hasattr(a, '__len__') and not isinstance(a, str):
        return np.array_equal(np.ravel(np.asarray(a, dtype=float)), np.ravel(b))
    a = math.nan if a is None else a
    b = math.nan if b is None else b
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b


def assert_matches(response, result):
    """Every response field that the engine result also has is equal to it."""
    checked = 0
    for name in response.get_fields_and_field_types():
        if name in ('success', 'message') or not hasattr(result, name):
            continue
        assert same(getattr(response, name), getattr(result, name)), \
            f'{name}: node {getattr(response, name)!r} != engine {getattr(result, name)!r}'
        checked += 1
    assert checked >= 5


ENERGY_CASES = [
    {'p1': 0.9, 'p0': 0.7},
    {'p1': 0.9},
    {'q1': 1e-9, 'p0': 0.5},
    {'p1': 0.99, 'q1': 0.01},
    {'p1': 0.8, 'q0': 0.4},
    {'p1': 0.9, 'p0': 0.7, 'w': [1.0, 1.0]},
    {'p1': 0.9, 'p0': 0.7, 'horizon': 2.5},
    {'p1': 0.7, 'p0': 0.7},
    {'p1': 0.5000001, 'p0': 0.5},
]


@pytest.mark.parametrize('kwargs', ENERGY_CASES, ids=str)
def test_energy_equals_the_engine(client, solver, kwargs):
    response = client.call(ComputeMinEnergy, 'compute_min_energy',
                           ComputeMinEnergy.Request(**kwargs))
    assert response.success, response.message
    result = solver.min_energy(**kwargs)
    assert_matches(response, result)
    assert response.feasible


def test_energy_of_the_paper_example(client):
    response = client.call(ComputeMinEnergy, 'compute_min_energy',
                           ComputeMinEnergy.Request(p1=0.9, p0=0.7))
    assert response.r2 == pytest.approx(0.25, rel=1e-12)
    assert response.e_min == pytest.approx(1.1465554336, abs=1e-9)
    assert response.sample_time == 0.1


@pytest.mark.parametrize('kwargs', [{}, {'w': [0.0, 1.0]}, {'horizon': 3.0},
                                    {'w': [2.0, -1.0], 'horizon': 0.5}], ids=str)
def test_snr_equals_the_engine(client, solver, kwargs):
    response = client.call(ComputeSnr, 'compute_snr', ComputeSnr.Request(**kwargs))
    assert response.success, response.message
    assert_matches(response, solver.snr(**kwargs))
    assert response.reachable


@pytest.mark.parametrize('kwargs', [{'energy': 1.0}, {'energy': 0.5, 'p0': 0.2},
                                    {'energy': 2.0, 'q0': 1e-6, 'w': [1.0, 0.5]},
                                    {'energy': 0.0}], ids=str)
def test_probability_equals_the_engine(client, solver, kwargs):
    response = client.call(ComputeProbability, 'compute_probability',
                           ComputeProbability.Request(**kwargs))
    assert response.success, response.message
    assert_matches(response, solver.probability_at_energy(**kwargs))


@pytest.mark.parametrize('kwargs', [{'p1': 0.9, 'p0': 0.7}, {'p1': 0.9, 'mode': 'discrete'},
                                    {'q1': 1e-4, 'sample_time': 0.05, 'horizon': 2.0},
                                    {'p1': 0.6, 'w': [1.0, 1.0]}], ids=str)
def test_plan_equals_the_engine(client, solver, kwargs):
    response = client.call(PlanTrajectory, 'plan_trajectory', PlanTrajectory.Request(**kwargs))
    assert response.success, response.message
    plan = solver.plan(**kwargs)
    trajectory = response.trajectory
    assert_matches(trajectory, plan)
    assert trajectory.steps == plan.steps and trajectory.input_dim == plan.input_dim
    assert np.array_equal(np.asarray(trajectory.u), plan.u.ravel())
    assert list(trajectory.w) == list(plan.w)


BAD_REQUESTS = [
    (ComputeMinEnergy, 'compute_min_energy', {'p1': math.nan}, 'p1'),
    (ComputeMinEnergy, 'compute_min_energy', {'p1': math.inf}, 'p1'),
    (ComputeMinEnergy, 'compute_min_energy', {'p1': 0.9, 'p0': -math.inf}, 'p0'),
    (ComputeMinEnergy, 'compute_min_energy', {}, 'give the target probability'),
    (ComputeMinEnergy, 'compute_min_energy', {'p1': 1.0}, 'strictly between 0 and 1'),
    (ComputeMinEnergy, 'compute_min_energy', {'p1': 1.5}, 'strictly between 0 and 1'),
    (ComputeMinEnergy, 'compute_min_energy', {'p1': 0.9, 'p0': 1.0}, 'p0'),
    (ComputeMinEnergy, 'compute_min_energy', {'p1': -0.2}, 'p1'),
    (ComputeMinEnergy, 'compute_min_energy', {'p1': 0.9, 'q1': 0.2}, 'do not add up to 1'),
    (ComputeMinEnergy, 'compute_min_energy', {'p1': 0.9, 'w': [1.0, 0.0, 0.0]},
     'w: expected 2 numbers, got 3'),
    (ComputeMinEnergy, 'compute_min_energy', {'p1': 0.9, 'w': [0.0, 0.0]}, 'zero vector'),
    (ComputeMinEnergy, 'compute_min_energy', {'p1': 0.9, 'w': [math.nan, 1.0]}, 'finite'),
    (ComputeMinEnergy, 'compute_min_energy', {'p1': 0.9, 'w': [1.0] * 1_000_000},
     'w: expected 2 numbers, got 1000000'),
    (ComputeMinEnergy, 'compute_min_energy', {'p1': 0.9, 'horizon': -1.0}, 'horizon'),
    (ComputeMinEnergy, 'compute_min_energy', {'p1': 0.9, 'horizon': math.nan}, 'horizon'),
    (ComputeSnr, 'compute_snr', {'w': [1.0]}, 'w: expected 2 numbers, got 1'),
    (ComputeSnr, 'compute_snr', {'horizon': math.inf}, 'horizon'),
    (ComputeProbability, 'compute_probability', {'energy': -1.0}, 'energy'),
    (ComputeProbability, 'compute_probability', {'energy': math.nan}, 'energy'),
    (ComputeProbability, 'compute_probability', {'energy': 1.0, 'q0': 1.5}, 'q0'),
    (PlanTrajectory, 'plan_trajectory', {'p1': 0.9, 'mode': 'bang-bang'}, 'mode'),
    (PlanTrajectory, 'plan_trajectory', {'p1': 0.9, 'sample_time': 0.03}, 'sample_time'),
    (PlanTrajectory, 'plan_trajectory', {'p1': 0.9, 'sample_time': -0.1}, 'sample_time'),
    (PlanTrajectory, 'plan_trajectory', {'p1': 0.9, 'sample_time': 1e-7}, 'max_plan_steps'),
    (PlanTrajectory, 'plan_trajectory', {'p1': 0.9, 'w': [0.0, 0.0]}, 'zero vector'),
]


@pytest.mark.parametrize('srv_type, name, kwargs, expected', BAD_REQUESTS,
                         ids=[f'{case[1]}-{i}' for i, case in enumerate(BAD_REQUESTS)])
def test_bad_request_is_refused_with_a_message(client, srv_type, name, kwargs, expected):
    response = client.call(srv_type, name, srv_type.Request(**kwargs))
    assert not response.success
    assert expected in response.message
    assert '\n' not in response.message


def test_node_still_answers_correctly_after_bad_requests(node, client, solver):
    for srv_type, name, kwargs, _ in BAD_REQUESTS[:5]:
        assert not client.call(srv_type, name, srv_type.Request(**kwargs)).success
    response = client.call(ComputeMinEnergy, 'compute_min_energy',
                           ComputeMinEnergy.Request(p1=0.9, p0=0.7))
    assert response.success
    assert_matches(response, solver.min_energy(p1=0.9, p0=0.7))
    assert node.alive
    stderr = node.stderr()
    assert 'Traceback' not in stderr
    assert 'refused' in stderr


def test_plan_steps_limit_is_the_solvers_refusal(client, solver):
    assert client.set_parameters_atomically({'max_plan_steps': 5}).successful
    try:
        response = client.call(PlanTrajectory, 'plan_trajectory', PlanTrajectory.Request(p1=0.9))
        with pytest.raises(ModelError) as error:
            solver.with_max_plan_steps(5).plan(p1=0.9)
        assert not response.success and response.message == str(error.value)
        assert response.message.startswith('sample_time: the plan would have 10 steps')
        # A longer horizon at the configured sample time: the field is the horizon.
        response = client.call(PlanTrajectory, 'plan_trajectory',
                               PlanTrajectory.Request(p1=0.9, horizon=0.3))
        assert response.success and response.trajectory.steps == 3
    finally:
        assert client.set_parameters_atomically({'max_plan_steps': 1_000_000}).successful


def test_concurrent_queries_all_answer_correctly(client, solver):
    from concurrent.futures import ThreadPoolExecutor
    probabilities = [0.55 + 0.01 * k for k in range(40)]

    def ask(p1):
        return client.call(ComputeMinEnergy, 'compute_min_energy',
                           ComputeMinEnergy.Request(p1=p1, p0=0.5))
    with ThreadPoolExecutor(4) as pool:
        responses = list(pool.map(ask, probabilities))
    for p1, response in zip(probabilities, responses):
        assert response.success
        assert response.e_min == solver.min_energy(p1=p1, p0=0.5).e_min
