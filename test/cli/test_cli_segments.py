"""``qeelgs --params`` on a schedule of segments: the engine's numbers, the closed loop absent."""

import csv

from offline_runs import CONFIG, run, run_json
import pytest

from qeelgs_ros.engine import Solver
from qeelgs_ros.engine.results import FEEDBACK_ABSENT
from qeelgs_ros.params import load_model

VEHICLE = CONFIG + 'vehicle_coast_brake.yaml'
#: What a closed-loop command says for a schedule of several segments.
NO_CLOSED_LOOP = 'system.segments: the closed loop of a schedule of 2 segments (coast, brake)'


@pytest.fixture(scope='module')
def solver():
    """Return the engine's Solver of the example schedule."""
    return Solver(load_model(VEHICLE))


def test_energy_is_the_engines_and_says_why_the_closed_loop_is_absent(capsys, solver):
    record = run_json(capsys, 'energy', '--params', VEHICLE, '--p1', '0.9')
    expected = solver.min_energy(p1=0.9).to_dict()
    for key, value in expected.items():
        if key in record:
            assert record[key] == value, key
    for key in ('e_min', 'r2', 'p0', 'e_min_zoh', 'e_min_discrete', 'steps'):
        assert record[key] is not None, key
    assert record['feedback_reason'].startswith(f'{FEEDBACK_ABSENT}: {NO_CLOSED_LOOP}')
    assert 'e_min_feedback' not in record
    assert run_json(capsys, 'energy', '--params', VEHICLE, '--p1', '0.9', '--open-loop')[
        'e_min'] == expected['e_min']


@pytest.mark.parametrize('command, extra, method, kwargs', [
    ('snr', (), 'snr', {}),
    ('snr', ('--horizon', '1.7'), 'snr', {'horizon': 1.7}),
    ('probability', ('--energy', '0.5'), 'probability_at_energy', {'energy': 0.5}),
])
def test_scalar_answers_are_the_engines(capsys, solver, command, extra, method, kwargs):
    record = run_json(capsys, command, '--params', VEHICLE, *extra)
    expected = getattr(solver, method)(**kwargs).to_dict()
    shared = [key for key in expected if key in record]
    assert len(shared) >= 8
    for key in shared:
        assert record[key] == expected[key], key


@pytest.mark.parametrize('mode, horizon', [('zoh', None), ('discrete', None), ('zoh', 1.5)])
def test_plans_are_the_engines_bit_for_bit(capsys, solver, tmp_path, mode, horizon):
    extra = () if horizon is None else ('--horizon', str(horizon))
    record = run_json(capsys, 'plan', '--params', VEHICLE, '--p1', '0.9', '--mode', mode,
                      *extra)
    expected = solver.plan(p1=0.9, mode=mode, horizon=horizon)
    assert record['u'] == expected.u.tolist()
    assert (record['energy'], record['shift'], record['steps']) == (
        expected.energy, expected.shift, expected.steps)
    path = tmp_path / 'plan.csv'
    code, _, err = run(capsys, 'plan', '--params', VEHICLE, '--p1', '0.9', '--mode', mode,
                       *extra, '--csv', str(path))
    assert code == 0, err
    with open(path, newline='') as stream:
        rows = list(csv.reader(stream))
    assert len(rows) == expected.steps + 1
    assert [float(row[-1]) for row in rows[1:]] == expected.u[:, 0].tolist()


@pytest.mark.parametrize('command, extra, words', [
    ('snr', ('--horizon', '3.0'), 'horizon: 3.0 is outside (0, 2.5]'),
    ('plan', ('--p1', '0.9', '--horizon', '2.6'), 'horizon: 2.6 is outside (0, 2.5]'),
    ('policy', ('--p1', '0.9'), NO_CLOSED_LOOP),
    ('tradeoff', ('--p1', '0.8,0.9'), NO_CLOSED_LOOP),
])
def test_refusals_are_one_line_with_exit_code_2(capsys, command, extra, words):
    code, out, err = run(capsys, command, '--params', VEHICLE, *extra)
    assert code == 2 and out == ''
    assert err.startswith(f'qeelgs {command}: error: {words}')
    assert err.count('\n') == 1


def test_a_bad_segment_is_refused_naming_its_parameter(capsys, tmp_path):
    text = open(VEHICLE).read().replace('B: [0.0, 0.6]', 'B: [0.0, 0.6, 1.0]')
    path = tmp_path / 'bad.yaml'
    path.write_text(text)
    code, _, err = run(capsys, 'energy', '--params', str(path), '--p1', '0.9')
    assert code == 2
    assert err.startswith('qeelgs energy: error: system.brake.B: ')
