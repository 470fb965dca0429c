"""Schedules of segments in parameter files: the schema, its errors, and the one-segment form."""

import os

import numpy as np
import pytest

from qeelgs_ros.engine import Model, ModelError, Solver
from qeelgs_ros.engine.schedule import Schedule, Segment, SEGMENT_FIELDS
from qeelgs_ros.params import (load_model, load_parameter_file, model_from_parameters,
                               parameters_from_model)
from qeelgs_ros.params import table
from qeelgs_ros.params.model_parameters import segment_names
from support.paths import ROOT

VEHICLE = os.path.join(ROOT, 'config', 'vehicle_coast_brake.yaml')
DRONE = os.path.join(ROOT, 'config', 'drone_altitude.yaml')
MANIPULATOR = os.path.join(ROOT, 'config', 'manipulator_joint_r.yaml')


def vehicle():
    """Return the flat parameters of the two-segment example."""
    return load_parameter_file(VEHICLE)


def as_segments(params, name='plant'):
    """Return a constant plant's flat parameters written as a one-segment schedule."""
    params = dict(params)
    fields = {part: params.pop(f'system.{part}', []) for part in ('A', 'B', 'Sigma', 'R')}
    params['system.segments'] = [name]
    params[f'system.{name}.duration'] = params.pop('horizon')
    for part, value in fields.items():
        params[f'system.{name}.{part}'] = value
    return params


def test_the_example_is_the_schedule_of_its_segments():
    model = load_model(VEHICLE)
    params = vehicle()
    expected = Schedule.create([
        Segment.create(name, params[f'system.{name}.duration'], params[f'system.{name}.A'],
                       params[f'system.{name}.B'], params[f'system.{name}.Sigma'], state_dim=2)
        for name in ('coast', 'brake')])
    assert model.segmented and model.schedule == expected
    assert model.horizon == 2.5 and model.sample_time == 0.1
    # A, B, Sigma, R are the first segment's for callers that read them.
    first = expected.segments[0]
    assert np.array_equal(model.A, first.A) and np.array_equal(model.B, first.B)
    assert np.array_equal(model.Sigma, first.Sigma) and model.R is None
    # The file's answer is the engine's for the same schedule, bit for bit.
    direct = Model.from_schedule(expected, w=[-1.0, 0.0], x0=[-6.0, 4.0], sample_time=0.1)
    assert Solver(model).min_energy(p1=0.9) == Solver(direct).min_energy(p1=0.9)


@pytest.mark.parametrize('path', [DRONE, MANIPULATOR])
def test_a_one_segment_schedule_means_the_constant_plant_bit_for_bit(path):
    params = load_parameter_file(path)
    plain, scheduled = model_from_parameters(params), model_from_parameters(as_segments(params))
    assert not plain.segmented and plain.schedule.constant_plant and len(plain.schedule) == 1
    assert scheduled.segmented and scheduled.same_plant(scheduled) and not plain.same_plant(
        scheduled)
    one, two = Solver(plain), Solver(scheduled)
    assert one.min_energy(p1=0.9) == two.min_energy(p1=0.9)
    assert one.snr() == two.snr()
    first, second = one.plan(p1=0.9), two.plan(p1=0.9)
    assert np.array_equal(first.u, second.u) and first.energy == second.energy
    assert one.feedback(p1=0.9).result == two.feedback(p1=0.9).result
    # A constant plant answers beyond its horizon; the schedule of one segment ends there.
    assert one.snr(horizon=2 * plain.horizon).horizon == 2 * plain.horizon
    with pytest.raises(ModelError, match='^horizon: .*sum of its segment durations'):
        two.snr(horizon=2 * plain.horizon)


def test_a_horizon_equal_to_the_sum_is_accepted_and_another_refused():
    assert model_from_parameters(dict(vehicle(), horizon=2.5)).horizon == 2.5
    with pytest.raises(ModelError) as caught:
        model_from_parameters(dict(vehicle(), horizon=2.4))
    assert caught.value.field == 'horizon'
    assert 'coast 1.0 + brake 1.5' in caught.value.reason


def without(params, name):
    """Return ``params`` without ``name``."""
    return {key: value for key, value in params.items() if key != name}


@pytest.mark.parametrize('changes, field, words', [
    ({'system.A': [0.0, 1.0, 0.0, 0.0]}, 'system.A', 'must be empty with system.segments'),
    ({'system.R': [1.0]}, 'system.R', 'system.<segment>.R'),
    ({'system.coast.duration': None}, 'system.coast.duration', 'is required'),
    ({'system.brake.Sigma': []}, 'system.brake.Sigma', 'is required'),
    ({'system.coast.duration': -1.0}, 'system.coast.duration', ''),
    ({'system.coast.duration': 'long'}, 'system.coast.duration', ''),
    ({'system.brake.B': [0.0, 0.6, 1.0]}, 'system.brake.B', ''),
    ({'system.brake.B': [0.0, 0.6, 1.0, 0.0]}, 'system.brake.B', 'input dimension 2'),
    ({'system.brake.Sigma': [1.0, 0.0, 0.0, -1.0]}, 'system.brake.Sigma', ''),
    ({'system.coast.R': [-1.0]}, 'system.coast.R', ''),
    ({'system.coast.Sigmaa': [1.0]}, 'system.coast.Sigmaa', 'not a segment field'),
    ({'system.segments': ['coast', 'coast']}, 'system.segments', 'appears twice'),
    ({'system.segments': ['coast', 'A']}, 'system.segments', 'reserved'),
    ({'system.segments': ['coast', 'duration']}, 'system.segments', 'reserved'),
    ({'system.segments': ['coast', '2nd']}, 'system.segments', 'letters, digits'),
    ({'system.segments': 'coast'}, 'system.segments', 'expected a list of segment names'),
    ({'system.segments': ['coast', 'glide']}, 'system.glide.duration', 'is required'),
    ({'sample_time': 0.3}, 'sample_time', 'not an integer multiple'),
    ({'event.w': [1.0, 0.0, 0.0]}, 'event.w', ''),
])
def test_every_error_names_its_parameter(changes, field, words):
    params = vehicle()
    for name, value in changes.items():
        params = without(params, name) if value is None else dict(params, **{name: value})
    with pytest.raises(ModelError) as caught:
        model_from_parameters(params)
    assert caught.value.field == field, caught.value
    assert words in caught.value.reason


def test_a_state_dimension_that_differs_between_segments_is_refused():
    brake = {'system.brake.A': [[0.0, 1.0, 0.0], [0.0, -1.5, 0.0], [0.0, 0.0, 0.0]],
             'system.brake.B': [[0.0], [0.6], [0.0]], 'system.brake.Sigma': np.eye(3).tolist()}
    params = dict(vehicle(), **{'system.state_dim': 0}, **brake)
    with pytest.raises(ModelError) as caught:
        model_from_parameters(params)
    assert caught.value.field == 'system.brake.A'
    assert 'state dimension 3 differs from 2' in caught.value.reason


def test_fields_of_unlisted_segments_are_ignored():
    params = dict(vehicle(), **{'system.segments': ['brake'], 'system.brake.duration': 2.5})
    model = model_from_parameters(params)
    assert model.schedule.names == ('brake',) and model.horizon == 2.5
    # The schedule's own fields are what it was given: no leftover of 'coast'.
    assert np.array_equal(model.A, np.array(params['system.brake.A']).reshape(2, 2))


def test_an_empty_segment_list_is_the_constant_plant():
    params = dict(load_parameter_file(DRONE), **{'system.segments': []})
    assert not model_from_parameters(params).segmented
    assert segment_names(params) == ()


def test_a_schedule_round_trips_through_parameters():
    model = load_model(VEHICLE)
    flat = parameters_from_model(model)
    assert flat['system.segments'] == ['coast', 'brake'] and flat['system.A'] == []
    again = model_from_parameters(flat)
    assert again.schedule == model.schedule and again.same_plant(model)
    assert (again.horizon, again.sample_time) == (model.horizon, model.sample_time)
    plain = load_model(DRONE)
    assert parameters_from_model(plain)['system.segments'] == []


def test_the_table_lists_the_segment_template_once():
    names = [spec.name.rsplit('.', 1)[1] for spec in table.SEGMENT_PARAMETERS]
    assert tuple(names) == SEGMENT_FIELDS
    text = table.markdown_table()
    for spec in table.SEGMENT_PARAMETERS:
        assert text.count(f'| `{spec.name}` |') == 1
        assert spec.name.startswith(f'system.{table.SEGMENT_TEMPLATE}.')
    expanded = table.segment_parameters('coast')
    assert [spec.name for spec in expanded] == [f'system.coast.{name}' for name in names]
    assert [spec.kind for spec in expanded] == [spec.kind for spec in table.SEGMENT_PARAMETERS]
    assert table.spec_of('system.segments').kind == 'string_array'
