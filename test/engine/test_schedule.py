"""
Schedules of segments: validation with the field and the reason, horizons, keys, prefixes.

Every refused input names ``system.<segment>.<field>`` (or ``system.segments``,
``horizon``) and says why; accepted ones keep their values exactly.
"""

import numpy as np
import pytest
from qeelgs_ros.engine import Model, ModelError
from qeelgs_ros.engine.schedule import Schedule, Segment

A = [[0.0, 1.0], [0.0, -0.2]]
B = [[0.0], [1.0]]
SIGMA = [[0.04, 0.0], [0.0, 0.25]]


def coast(duration=0.6, name='coast', **changes):
    """Return a valid two-state segment with some fields changed."""
    fields = {'A': A, 'B': B, 'Sigma': SIGMA}
    fields.update(changes)
    return Segment.create(name, duration, **fields)


@pytest.mark.parametrize('changes, field, words', [
    ({'A': [[0.0, 1.0], [0.0]]}, 'system.coast.A', ''),
    ({'A': [[0.0, float('nan')], [0.0, 1.0]]}, 'system.coast.A', ''),
    ({'B': [1.0, 2.0, 3.0]}, 'system.coast.B', 'n*m'),
    ({'Sigma': [[1.0, 0.0], [0.0, -1.0]]}, 'system.coast.Sigma', 'positive definite'),
    ({'Sigma': [[1.0, 0.5], [0.0, 1.0]]}, 'system.coast.Sigma', 'symmetric'),
    ({'R': [[-1.0]]}, 'system.coast.R', 'positive definite'),
    ({'R': [[1.0, 0.0], [0.0, 1.0]]}, 'system.coast.R', ''),
])
def test_segment_fields_are_named(changes, field, words):
    with pytest.raises(ModelError) as caught:
        coast(**changes)
    assert caught.value.field == field
    assert words in caught.value.reason


@pytest.mark.parametrize('duration', [0.0, -1.0, float('inf'), float('nan'), 'long'])
def test_duration_is_positive_and_finite(duration):
    with pytest.raises(ModelError) as caught:
        coast(duration)
    assert caught.value.field == 'system.coast.duration'


@pytest.mark.parametrize('name', ['', '1st', 'a.b', 'A', 'segments', None, 'with space'])
def test_segment_names_are_parameter_names(name):
    with pytest.raises(ModelError) as caught:
        coast(name=name)
    assert caught.value.field == 'system.segments'


def test_segment_keeps_the_model_coercions():
    segment = coast(R=[[2.0]])
    model = Model.create(A, B, SIGMA, horizon=0.6, w=[1.0, 0.0], R=[[2.0]])
    for name in ('A', 'B', 'Sigma', 'R'):
        assert np.array_equal(getattr(segment, name), getattr(model, name))
    assert segment.duration == 0.6
    assert not segment.A.flags.writeable


def test_flat_matrices_with_state_dim():
    segment = Segment.create('flat', 1.0, [0.0, 1.0, 0.0, 0.0], [0.0, 1.0], [1.0, 0.0, 0.0, 1.0],
                             state_dim=2)
    assert segment.A.shape == (2, 2) and segment.B.shape == (2, 1)


def test_horizon_is_the_sum_of_durations():
    schedule = Schedule.create([coast(0.1), coast(0.2, 'brake')])
    assert schedule.horizon == 0.1 + 0.2
    assert np.array_equal(schedule.boundaries, [0.0, 0.1, schedule.horizon])
    assert Schedule.create([coast(0.1), coast(0.2, 'brake')], horizon=0.3).horizon == (
        schedule.horizon)


@pytest.mark.parametrize('horizon', [0.31, 0.0, -0.3, float('nan'), 'x'])
def test_a_given_horizon_must_equal_the_sum(horizon):
    with pytest.raises(ModelError) as caught:
        Schedule.create([coast(0.1), coast(0.2, 'brake')], horizon=horizon)
    assert caught.value.field == 'horizon'
    assert 'sum of the segment durations' in caught.value.reason
    assert 'coast 0.1' in caught.value.reason


def test_segments_share_state_and_input_dimensions():
    three = Segment.create('wide', 1.0, np.eye(3), np.ones((3, 1)), np.eye(3))
    with pytest.raises(ModelError) as caught:
        Schedule.create([coast(), three])
    assert caught.value.field == 'system.wide.A'
    assert 'state dimension 3 differs from 2' in caught.value.reason
    two_inputs = Segment.create('twin', 1.0, A, np.eye(2), SIGMA)
    with pytest.raises(ModelError) as caught:
        Schedule.create([coast(), two_inputs])
    assert caught.value.field == 'system.twin.B'
    assert 'input dimension 2 differs from 1' in caught.value.reason


def test_names_are_distinct_and_a_schedule_is_not_empty():
    with pytest.raises(ModelError, match='appears twice') as caught:
        Schedule.create([coast(), coast()])
    assert caught.value.field == 'system.segments'
    with pytest.raises(ModelError, match='at least one segment'):
        Schedule.create([])
    with pytest.raises(ModelError, match='expected Segment'):
        Schedule.create([coast(), 'brake'])


def test_equality_and_hash_follow_the_arrays_bitwise():
    first = Schedule.create([coast(), coast(0.9, 'brake', A=[[0.0, 1.0], [1.5, -0.5]])])
    second = Schedule.create([coast(), coast(0.9, 'brake', A=[[0.0, 1.0], [1.5, -0.5]])])
    assert first == second and hash(first) == hash(second)
    assert first.key == second.key
    nudged_A = [[0.0, 1.0], [1.5, np.nextafter(-0.5, 0)]]
    nudged = Schedule.create([coast(), coast(0.9, 'brake', A=nudged_A)])
    assert nudged != first and nudged.key != first.key
    renamed = Schedule.create([coast(name='glide'),
                               coast(0.9, 'brake', A=[[0.0, 1.0], [1.5, -0.5]])])
    assert renamed != first and renamed.key == first.key
    assert len({first, second, nudged}) == 2


def test_one_segment_schedule_of_a_model():
    model = Model.create(A, B, SIGMA, horizon=2.5, w=[1.0, 0.0], R=[[3.0]])
    schedule = Schedule.from_model(model)
    assert len(schedule) == 1 and schedule.horizon == 2.5
    segment = schedule.segments[0]
    assert segment.plant.same_plant(model)


def test_segment_index_takes_the_later_segment_at_a_boundary():
    schedule = Schedule.create([coast(0.5), coast(0.25, 'brake'), coast(1.0, 'hold')])
    index = schedule.segment_index([0.0, 0.49, 0.5, 0.7, 0.75, 1.0, 1.75])
    assert index.tolist() == [0, 0, 1, 1, 2, 2, 2]


def test_until_cuts_the_schedule():
    schedule = Schedule.create([coast(0.5), coast(0.25, 'brake'), coast(1.0, 'hold')])
    assert schedule.until(schedule.horizon) is schedule
    cut = schedule.until(0.6)
    assert cut.names == ('coast', 'brake')
    assert cut.segments[1].duration == pytest.approx(0.1, rel=1e-15)
    assert schedule.until(0.5).names == ('coast',)
    for horizon in (0.0, 2.0, float('nan')):
        with pytest.raises(ModelError) as caught:
            schedule.until(horizon)
        assert caught.value.field == 'horizon'
