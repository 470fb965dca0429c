"""
``Solver.feedback`` and ``Solver.tradeoff``: memo, input checks, and the direct engine calls.

The solver's methods are thin memoized calls of ``feedback.closed_loop`` and
``feedback_tradeoff.tradeoff`` with the solver's own Gramians; each answer is
compared with the direct call on a fresh Gramian cache.
"""

import math

import numpy as np
import pytest
from qeelgs_ros.engine import GramianCache, ModelError, Solver
from qeelgs_ros.engine.equality import resolve
from qeelgs_ros.engine.feedback import closed_loop
from qeelgs_ros.engine.feedback_tradeoff import tradeoff
from test_feedback import drone, planar


@pytest.fixture(scope='module')
def solver():
    return Solver(drone(sample_time=0.1)).warm()


def test_the_same_question_returns_the_same_object(solver):
    first = solver.feedback(p1=0.9, p0=0.7)
    assert solver.feedback(p1=0.9, p0=0.7) is first
    # The same question in another spelling (q1 for p1, sample time given) is the same.
    assert solver.feedback(p1=0.9, p0=0.7, mode='zoh') is first
    assert solver.with_max_plan_steps(50).feedback(p1=0.9, p0=0.7) is first


@pytest.mark.parametrize('change', [{'p1': 0.85, 'p0': 0.7}, {'p1': 0.9, 'p0': 0.6},
                                    {'p1': 0.9, 'p0': 0.7, 'w': [1.0, 0.2]},
                                    {'p1': 0.9, 'p0': 0.7, 'mode': 'discrete'},
                                    {'p1': 0.9, 'p0': 0.7, 'sample_time': 0.05},
                                    {'p1': 0.9, 'p0': 0.7, 'max_command': 3.0},
                                    {'p1': 0.9, 'p0': 0.7, 'horizon': 2.0}])
def test_another_question_is_another_answer(solver, change):
    first = solver.feedback(p1=0.9, p0=0.7)
    other = solver.feedback(**change)
    assert other is not first
    assert other.result != first.result


def test_another_initial_state_is_another_answer(solver):
    # Without p0 the baseline comes from x0: another x0 is another question.
    first = solver.feedback(p1=0.9)
    moved = solver.with_model(solver.model.replace(x0=[0.2, 0.0]))
    other = moved.feedback(p1=0.9)
    assert other is not first and other.result.p0 > first.result.p0
    assert other.result.e_min_feedback < first.result.e_min_feedback


@pytest.mark.parametrize('arguments, field', [
    ({'p1': 0.9, 'mode': 'feedback'}, 'mode'),
    ({'p1': 0.9, 'max_command': 0.0}, 'max_command'),
    ({'p1': 0.9, 'max_command': -1.0}, 'max_command'),
    ({'p1': 0.9, 'max_command': math.nan}, 'max_command'),
    ({}, 'p1'),
    ({'p1': 1.5}, 'p1'),
    ({'p1': math.nan}, 'p1'),
    ({'p1': 0.9, 'p0': 1.0}, 'p0'),
    ({'p1': 0.9, 'sample_time': 0.3}, 'sample_time'),
    ({'p1': 0.9, 'sample_time': -0.1}, 'sample_time'),
    ({'p1': 0.9, 'w': [1.0]}, 'w'),
    ({'p1': 0.9, 'horizon': -1.0}, 'horizon'),
])
def test_bad_input_names_its_field(solver, arguments, field):
    with pytest.raises(ModelError) as error:
        solver.feedback(**arguments)
    assert error.value.field == field


def test_the_policy_step_limit_is_the_plans(solver):
    limited = solver.with_max_plan_steps(5)
    with pytest.raises(ModelError) as policy_error:
        limited.feedback(p1=0.9, p0=0.7, limit_steps=True)
    with pytest.raises(ModelError) as plan_error:
        limited.plan(p1=0.9, p0=0.7)
    assert str(policy_error.value) == str(plan_error.value)
    assert 'more than max_plan_steps = 5' in str(policy_error.value)
    # Without limit_steps (an energy query) the limit does not apply.
    assert limited.feedback(p1=0.9, p0=0.7).policy is not None


def test_without_a_sample_time_only_continuous_figures():
    model = drone()
    assert model.sample_time is None
    closed = Solver(model).feedback(p1=0.9, p0=0.7)
    result = closed.result
    assert closed.policy is None
    assert math.isfinite(result.e_min_feedback) and result.e_min_feedback < result.e_min
    for name in ('sample_time', 'steps', 'mode', 'e_min_feedback_zoh',
                 'e_min_feedback_discrete', 'e_min_zoh', 'e_min_discrete'):
        assert getattr(result, name) is None, name


def test_a_horizon_the_sample_time_does_not_divide_has_no_sampled_figures(solver):
    closed = solver.feedback(p1=0.9, p0=0.7, horizon=1.05)
    assert closed.policy is None and closed.result.e_min_feedback_zoh is None
    assert closed.result.horizon == 1.05


def _direct(model, p1, p0, sample_time, mode='zoh', w=None, max_command=None):
    cache = GramianCache(model)
    sampled = None if sample_time is None else cache.sampled(model.horizon, sample_time)
    return closed_loop(model, cache.effort, cache.horizon(model.horizon), resolve('p1', p1),
                       resolve('p0', p0), w=w, sampled=sampled, mode=mode,
                       max_command=max_command)


@pytest.mark.parametrize('plant, sample_time, mode, max_command', [
    (drone, 0.1, 'zoh', None), (drone, 0.1, 'discrete', 2.0), (planar, 0.1, 'zoh', None),
    (drone, None, 'zoh', None)])
def test_answers_equal_the_direct_call(plant, sample_time, mode, max_command):
    model = plant(sample_time=sample_time)
    closed = Solver(model).feedback(p1=0.8, p0=0.6, mode=mode, max_command=max_command)
    direct = _direct(model, 0.8, 0.6, sample_time, mode=mode, max_command=max_command)
    assert closed.result == direct.result
    assert closed.frame == direct.frame
    if sample_time is None:
        assert closed.policy is None and direct.policy is None
        return
    assert closed.policy.max_command == max_command
    for name in ('alpha', 'event_probability', 'event_complement', 'statistic', 'directions'):
        np.testing.assert_array_equal(getattr(closed.policy, name),
                                      getattr(direct.policy, name))


def test_tradeoff_equals_the_direct_call(solver):
    targets = np.array([0.6, 0.8, 0.95])
    curve = solver.tradeoff(p1=targets, p0=0.7)
    cache = GramianCache(solver.model)
    direct = tradeoff(solver.model, cache.effort, cache.horizon(1.0), resolve('p0', 0.7),
                      p1=targets)
    for name in ('p1', 'q1', 'e_open', 'e_feedback', 'kl'):
        np.testing.assert_array_equal(getattr(curve, name), getattr(direct, name))
    budgets = solver.tradeoff(energy=[0.0, 0.5], p0=0.7)
    assert budgets.p1_feedback[0] == pytest.approx(0.7, rel=1e-12)
    assert budgets.p1_feedback[1] > budgets.p1_open[1]
    # The open-loop curve is the equality itself.
    for p1, e_open in zip(targets, curve.e_open):
        assert e_open == pytest.approx(solver.min_energy(p1=p1, p0=0.7).e_min, rel=1e-12)


@pytest.mark.parametrize('arguments, field', [
    ({'p1': [0.9], 'energy': [1.0]}, 'p1'), ({}, 'p1'), ({'p1': [0.9, 1.0]}, 'p1'),
    ({'q1': [0.0]}, 'q1'), ({'p1': []}, 'p1'), ({'energy': [-1.0]}, 'energy'),
    ({'energy': [math.inf]}, 'energy'), ({'p1': [0.9], 'p0': 2.0}, 'p0'),
    ({'p1': [0.9], 'w': [0.0, 0.0]}, 'w')])
def test_tradeoff_bad_input_names_its_field(solver, arguments, field):
    with pytest.raises(ModelError) as error:
        solver.tradeoff(**arguments)
    assert error.value.field == field
