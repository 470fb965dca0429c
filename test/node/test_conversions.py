"""Conversions between requests, engine results and messages, without a running node."""

import array
import math

import numpy as np
import pytest
from qeelgs_interfaces.action import ExecutePlan
from qeelgs_interfaces.msg import ControlTrajectory
from qeelgs_interfaces.srv import ComputeMinEnergy, ComputeProbability, ComputeSnr, PlanTrajectory

from qeelgs_ros.cli.records import tidy_record
from qeelgs_ros.engine import ModelError, Solver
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
