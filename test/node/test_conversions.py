"""Conversions between requests, engine results and messages, without a running node."""

import array
import math

import numpy as np
import pytest
from qeelgs_interfaces.action import ExecutePlan
from qeelgs_interfaces.msg import ControlTrajectory
from qeelgs_interfaces.srv import ComputeMinEnergy, ComputeProbability, ComputeSnr, PlanTrajectory

from qeelgs_ros.engine import ModelError, Solver
from qeelgs_ros.engine.records import tidy_record
from qeelgs_ros.node import conversions
from qeelgs_ros.params import load_model

DRONE = load_model(__file__.rsplit('/test/', 1)[0] + '/config/drone_altitude.yaml')


@pytest.fixture(scope='module')
def solver():
    return Solver(DRONE)


def test_defaults_mean_configured_values():
    kwargs = conversions.energy_kwargs(ComputeMinEnergy.Request(), 2)
    assert kwargs == {'p1': None, 'q1': None, 'p0': None, 'q0': None, 'w': None, 'horizon': None}
    kwargs = conversions.plan_kwargs(PlanTrajectory.Request(), 2)
    assert kwargs['mode'] == 'zoh' and kwargs['sample_time'] is None
    assert conversions.snr_kwargs(ComputeSnr.Request(), 2) == {'w': None, 'horizon': None}
    kwargs = conversions.probability_kwargs(ComputeProbability.Request(), 2)
    assert kwargs['energy'] == 0.0 and kwargs['p0'] is None


def test_given_values_pass_through_unchanged():
    request = ComputeMinEnergy.Request(p1=0.9, q1=0.1, p0=math.nan, q0=-1.0, w=[1.0, 2.0],
                                       horizon=math.inf)
    kwargs = conversions.energy_kwargs(request, 2)
    assert kwargs['p1'] == 0.9 and kwargs['q1'] == 0.1 and kwargs['q0'] == -1.0
    assert math.isnan(kwargs['p0']) and kwargs['horizon'] == math.inf
    assert np.array_equal(kwargs['w'], [1.0, 2.0])
    goal = ExecutePlan.Goal(p1=0.8, mode='discrete', sample_time=0.05)
    kwargs = conversions.plan_kwargs(goal, 2)
    assert kwargs['mode'] == 'discrete' and kwargs['sample_time'] == 0.05


def test_wrong_length_is_refused_before_any_conversion():
    request = ComputeMinEnergy.Request(p1=0.9)
    request.w = array.array('d', bytes(8 * 1_000_000))
    with pytest.raises(ModelError) as error:
        conversions.energy_kwargs(request, 2)
    assert str(error.value) == 'w: expected 2 numbers, got 1000000'


def test_energy_response_carries_the_engine_numbers(solver):
    result = solver.min_energy(p1=0.9, p0=0.7)
    response = conversions.success(ComputeMinEnergy.Response(), result)
    assert response.success and response.message == 'ok'
    for name in ('feasible', 'e_min', 'e_min_zoh', 'e_min_discrete', 'r2', 'p0', 'q0', 'p1',
                 'q1', 'z_gap', 'beta', 'horizon', 'sample_time'):
        assert getattr(response, name) == getattr(result, name), name


def test_missing_values_become_nan(solver):
    continuous = Solver(DRONE.replace(sample_time=None))
    response = conversions.success(ComputeMinEnergy.Response(),
                                   continuous.min_energy(p1=0.9))
    assert math.isnan(response.e_min_zoh) and math.isnan(response.sample_time)
    record = conversions.record_from_response('energy', response)
    assert 'e_min_zoh' not in record and 'sample_time' not in record and 'steps' not in record


def test_infeasible_answer_keeps_the_reason():
    model = DRONE.replace(B=[[1.0], [0.0]])
    result = Solver(model).min_energy(p1=0.9, w=[0.0, 1.0])
    assert not result.feasible
    response = conversions.success(ComputeMinEnergy.Response(), result)
    assert response.success and response.message == result.reason
    assert math.isinf(response.e_min)
    record = conversions.record_from_response('energy', response)
    assert record['reason'] == result.reason and record['e_min'] is None


def test_failure_is_a_fresh_response():
    response = conversions.failure(ComputeSnr.Response, 'w: must not be the zero vector')
    assert not response.success and response.message == 'w: must not be the zero vector'
    assert response.r2 == 0.0


def test_trajectory_message_is_row_major(solver):
    model = load_model(__file__.rsplit('/test/', 1)[0] + '/config/planar_base.yaml')
    plan = Solver(model).plan(p1=0.9, sample_time=0.5)
    msg = conversions.trajectory_msg(plan, frame_id='base_link')
    assert isinstance(msg, ControlTrajectory)
    assert msg.header.frame_id == 'base_link'
    assert msg.steps == 4 and msg.input_dim == 2
    assert list(msg.u) == plan.u.ravel().tolist()
    assert np.array_equal(conversions.trajectory_rows(msg), plan.u)
    assert list(msg.w) == plan.w and msg.threshold == plan.threshold
    assert msg.energy == plan.energy and msg.e_min == plan.e_min and msg.shift == plan.shift


def test_command_message_holds_one_row():
    msg = conversions.command_msg(np.array([0.5, -1.25]))
    assert list(msg.data) == [0.5, -1.25]
    assert msg.layout.dim[0].label == 'u' and msg.layout.dim[0].size == 2


@pytest.mark.parametrize('kind', ['energy', 'snr', 'probability', 'plan'])
def test_record_from_response_matches_the_offline_record(solver, kind):
    if kind == 'energy':
        result = solver.min_energy(p1=0.9)
        response = conversions.success(ComputeMinEnergy.Response(), result)
    elif kind == 'snr':
        result = solver.snr()
        response = conversions.success(ComputeSnr.Response(), result)
    elif kind == 'probability':
        result = solver.probability_at_energy(1.5)
        response = conversions.success(ComputeProbability.Response(), result)
    else:
        result = solver.plan(p1=0.9)
        response = PlanTrajectory.Response(success=True,
                                           trajectory=conversions.trajectory_msg(result))
    offline = tidy_record(result.to_dict())  # the offline command's record
    record = conversions.record_from_response(kind, response, energy=1.5)
    assert list(record) == [key for key in offline if key in record]
    for key, value in record.items():
        assert value == offline[key], key
    assert set(offline) - set(record) == set(conversions.missing_keys(kind)) & set(offline)


def test_missing_keys_lists_only_what_the_interface_lacks():
    for kind in conversions.RESULT_TYPES:
        for key in conversions.missing_keys(kind):
            assert key not in ('success', 'message')
    assert 'e_min' not in conversions.missing_keys('energy')
    assert 'u' not in conversions.missing_keys('plan')


def test_node_validate_defaults_are_the_engine_ones():
    from qeelgs_ros.node import parameters
    from qeelgs_ros.params.table import spec_of
    from qeelgs_ros import validation
    descriptor = parameters.descriptor(spec_of('validate_paths'))
    assert spec_of('validate_paths').default == validation.DEFAULT_PATHS
    assert descriptor.integer_range[0].from_value == 1
    assert descriptor.integer_range[0].to_value == validation.MAX_PATHS


def test_feedback_modes_ask_for_the_policy_of_their_metric():
    for mode, metric in (('feedback', 'zoh'), ('feedback_discrete', 'discrete')):
        kwargs = conversions.feedback_kwargs(ExecutePlan.Goal(p1=0.8, mode=mode), 2)
        assert kwargs['mode'] == metric and kwargs['p1'] == 0.8 and kwargs['p0'] is None


def test_tradeoff_arrays_empty_mean_not_given_and_are_bounded():
    from qeelgs_interfaces.srv import ComputeTradeoff
    kwargs = conversions.tradeoff_kwargs(ComputeTradeoff.Request(p1=[0.6, 0.7]), 2)
    assert kwargs['q1'] is None and kwargs['energy'] is None and kwargs['p0'] is None
    assert np.array_equal(kwargs['p1'], [0.6, 0.7])
    request = ComputeTradeoff.Request()
    request.energy = array.array('d', bytes(8 * (conversions.MAX_TRADEOFF_POINTS + 1)))
    with pytest.raises(ModelError) as error:
        conversions.tradeoff_kwargs(request, 2)
    assert str(error.value) == 'energy: at most 100000 numbers, got 100001'


def test_energy_without_feedback_has_nan_closed_loop_figures(solver):
    response = conversions.success(ComputeMinEnergy.Response(), solver.min_energy(p1=0.9))
    assert all(math.isnan(getattr(response, name)) for name in conversions.FEEDBACK_FIELDS)
    record = conversions.record_from_response('energy', response)
    assert not set(conversions.FEEDBACK_FIELDS) & set(record)


def test_energy_record_with_feedback_has_the_closed_loop_figures(solver):
    result = solver.feedback(p1=0.9, p0=0.7).result
    response = conversions.success(ComputeMinEnergy.Response(),
                                   solver.min_energy(p1=0.9, p0=0.7))
    conversions.fill_feedback(response, result)
    record = conversions.record_from_response('energy', response)
    assert list(record)[-len(conversions.FEEDBACK_FIELDS):] == list(conversions.FEEDBACK_FIELDS)
    for name in conversions.FEEDBACK_FIELDS:
        value = getattr(result, name)
        assert record[name] == (None if math.isinf(value) else value), name
    # Without a sample time the sampled figures are left out, as the sampled E_min.
    continuous = Solver(DRONE.replace(sample_time=None))
    response = conversions.success(ComputeMinEnergy.Response(), continuous.min_energy(p1=0.9))
    conversions.fill_feedback(response, continuous.feedback(p1=0.9).result)
    record = conversions.record_from_response('energy', response)
    assert 'e_min_feedback' in record and 'e_min_feedback_zoh' not in record
    assert not set(conversions.FEEDBACK_SAMPLED_FIELDS) & set(record)


def test_tradeoff_record_is_the_engine_record(solver):
    from qeelgs_interfaces.srv import ComputeTradeoff
    for kwargs in ({'energy': [0.0, 0.5]}, {'q1': [0.3, 1e-4]}):
        result = solver.tradeoff(p0=0.5, **kwargs)
        response = conversions.success(ComputeTradeoff.Response(), result)
        assert conversions.record_from_response('tradeoff', response) == result.to_dict()


def test_predictor_measures_new_fresh_estimates_and_predicts_the_rest():
    from qeelgs_ros.node.state_estimate import LatestEstimate, StatePredictor
    A_d, B_d = np.array([[1.0, 0.1], [0.0, 1.0]]), np.array([[0.005], [0.1]])
    predictor = StatePredictor(A_d, B_d, timeout=200)
    with pytest.raises(ModelError) as error:
        predictor.advance(None, 0)
    assert str(error.value).startswith('state: no state estimate on ~/state')
    old = LatestEstimate(mean=np.array([1.0, 2.0]), received=0, sequence=1)
    with pytest.raises(ModelError) as error:
        predictor.advance(old, 201)
    assert 'more than state_timeout' in str(error.value)
    x, kind = predictor.advance(old, 200)
    assert kind == 'measured' and x is old.mean
    predictor.hold([3.0])
    x, kind = predictor.advance(old, 300)  # the same estimate again: predicted, and stale
    assert kind == 'stale' and np.array_equal(x, A_d @ old.mean + B_d @ [3.0])
    new = LatestEstimate(mean=np.array([0.5, 0.0]), received=350, sequence=2)
    x, kind = predictor.advance(new, 400)
    assert kind == 'measured' and x is new.mean
    x, kind = predictor.advance(new, 500)
    assert kind == 'predicted' and np.array_equal(x, A_d @ new.mean + B_d @ [3.0])
    late = LatestEstimate(mean=np.array([9.0, 9.0]), received=0, sequence=3)
    y, kind = predictor.advance(late, 600)  # new but too old: not used
    assert kind == 'stale' and np.array_equal(y, A_d @ x + B_d @ [3.0])


def feedback_commands(solver, mean, limits=None):
    """Return the drone's policy, its chain, one estimate and the commands of that estimate."""
    from qeelgs_ros.node.command_sources import FeedbackCommands
    from qeelgs_ros.node.state_estimate import LatestEstimate, StatePredictor
    policy = solver.feedback(p1=0.9).policy
    chain = solver.cache.sampled(1.0, 0.1).chain
    estimate = LatestEstimate(mean=np.array(mean), received=0, sequence=1)
    return policy, chain, estimate, FeedbackCommands(
        policy, StatePredictor(chain.A_d, chain.B_d, 10 ** 9), lambda: estimate, limits)


def test_feedback_commands_are_the_policy_clipped_and_counted(solver):
    policy, chain, estimate, free = feedback_commands(solver, [0.0, 0.0])
    row, fields = free.step(0, 0)
    assert np.array_equal(row, policy.command(0, estimate.mean))
    assert fields['estimate'] == 'measured'
    assert fields['success_probability'] == float(policy.success_probability(0, [0, 0])[0])
    limit = 0.5 * abs(row[0])
    clipped = feedback_commands(solver, [0.0, 0.0], np.array([limit]))[3]
    row, _ = clipped.step(0, 0)
    assert row.tolist() == [math.copysign(limit, policy.command(0, estimate.mean)[0])]
    row, fields = clipped.step(1, 10 ** 8)  # no new estimate: predicted with the clipped command
    expected = chain.A_d @ estimate.mean + chain.B_d @ [np.clip(policy.command(0, [0, 0])[0],
                                                                -limit, limit)]
    assert fields['estimate'] == 'predicted' and fields['state'] == expected.tolist()
    assert clipped.clipped >= 1 and clipped.predicted == 1 and clipped.stale == 0
    result = ExecutePlan.Result()
    clipped.fill(result)
    assert result.estimates_predicted == 1 and math.isnan(result.planned_shift)


def test_a_state_out_of_range_gives_no_command(solver):
    commands = feedback_commands(solver, [1.7e308, 1.7e308])[3]
    row, fields = commands.step(0, 0)
    assert np.isfinite(row).all() and fields['estimate'] == 'measured'
    with pytest.raises(ModelError) as error:
        commands.step(1, 1)  # the prediction overflows
    assert str(error.value) == 'state: the predicted state of step 1 is not finite: no command'
