"""
``qeelgs policy``: the sampled feedback policy's table, against the engine's policy object.

The table is read back the way a controller would use it (linear interpolation in
y, command = alpha times the step's direction) and compared with
``FeedbackPolicy.command`` and ``success_probability`` on states of the plant.
"""

import csv

import numpy as np
from offline_runs import DRONE, PLANAR, run, run_json
import pytest

from qeelgs_ros.cli.main import main
from qeelgs_ros.engine import Solver
from qeelgs_ros.params import load_model


def policy_json(capsys, *argv):
    return run_json(capsys, 'policy', *argv)


def table_command(record, k, x):
    """Command of the table at step k for state x: interpolate alpha at y = c_k^T x."""
    y = float(np.dot(record['statistic'][k], x))
    alpha = np.interp(y, record['y'], record['alpha'][k])
    return alpha * np.asarray(record['directions'][k])


@pytest.mark.parametrize('params, arguments', [
    (DRONE, ('--p1', '0.9', '--p0', '0.7')), (DRONE, ('--p1', '0.3', '--p0', '0.7')),
    (PLANAR, ('--p1', '0.85',))])
def test_table_reproduces_the_engines_policy(capsys, params, arguments):
    record = policy_json(capsys, '--params', params, *arguments)
    model = load_model(params)
    p1 = float(arguments[1])
    p0 = float(arguments[3]) if len(arguments) > 2 else None
    closed = Solver(model).feedback(p1=p1, p0=p0)
    policy = closed.policy
    assert record['steps'] == policy.steps and record['mode'] == 'zoh'
    assert record['e_min_feedback_zoh'] == closed.result.e_min_feedback_zoh
    assert record['grid_nodes'] == len(record['y']) == policy.grid.size
    y = np.asarray(record['y'])
    assert (np.diff(y) > 0).all()
    assert np.shape(record['alpha']) == (policy.steps, y.size)
    rng = np.random.default_rng(4)
    spread = np.sqrt(np.diag(model.Sigma)) * 0.5
    for k in (0, policy.steps // 2, policy.steps - 1):
        for x in model.x0 + spread * rng.standard_normal((5, model.state_dim)):
            np.testing.assert_allclose(table_command(record, k, x), policy.command(k, x),
                                       rtol=1e-9, atol=1e-12)
            probability, _ = policy.success_probability(k, x)
            y_k = float(np.dot(record['statistic'][k], x))
            assert np.interp(y_k, y, record['success_probability'][k]) == pytest.approx(
                float(probability), rel=1e-9, abs=1e-15)
    if model.P0 is None:
        # At the start the success probability is the target (with P0, its average is).
        y0 = float(np.dot(record['statistic'][0], model.x0))
        start = np.interp(y0, y, record['success_probability'][0])
        assert start == pytest.approx(p1, rel=1e-8)
    failure = np.asarray(record['failure_probability'])
    np.testing.assert_allclose(failure + np.asarray(record['success_probability']), 1.0,
                               atol=1e-12)


def test_csv_rows_are_the_json_table(capsys, tmp_path):
    path = tmp_path / 'policy.csv'
    code, out, err = run(capsys, 'policy', '--params', DRONE, '--p1', '0.9', '--p0', '0.7',
                         '--mode', 'discrete', '--csv', str(path))
    assert code == 0, err
    assert 'Sampled state-feedback policy' in out and 'mode' in out and 'discrete' in out
    record = policy_json(capsys, '--params', DRONE, '--p1', '0.9', '--p0', '0.7', '--mode',
                         'discrete')
    with open(path) as stream:
        rows = list(csv.reader(stream))
    assert rows[0] == ['step', 't_start', 'y', 'alpha', 'u0', 'success_probability',
                       'failure_probability']
    nodes = len(record['y'])
    assert len(rows) == 1 + record['steps'] * nodes
    assert f'wrote {record["steps"] * nodes} rows' in err
    for index in (1, 2, nodes + 5, len(rows) - 1):
        step, start, y, alpha, u0, success, failure = (float(item) for item in rows[index])
        k, node = int(step), (index - 1) % nodes
        assert start == pytest.approx(k * record['sample_time'], rel=1e-15)
        assert y == record['y'][node] and alpha == record['alpha'][k][node]
        assert u0 == pytest.approx(alpha * record['directions'][k][0], rel=1e-15)
        assert success == record['success_probability'][k][node]
        assert failure == record['failure_probability'][k][node]


def test_csv_to_standard_output_moves_the_summary_to_standard_error(capsys):
    code, out, err = run(capsys, 'policy', '--params', DRONE, '--p1', '0.9', '--p0', '0.7',
                         '--csv', '-')
    assert code == 0
    assert out.splitlines()[0].startswith('step,t_start,y,alpha,u0')
    assert 'Sampled state-feedback policy' in err


def test_text_output_says_how_to_get_the_table(capsys):
    code, out, _ = run(capsys, 'policy', '--params', DRONE, '--q1', '1e-6', '--p0', '0.7')
    assert code == 0
    assert '--csv FILE or --json' in out and 'e_min_feedback_zoh_grid_error' in out


def test_the_plan_step_limit_applies_with_the_plans_message(capsys):
    code, _, policy_err = run(capsys, 'policy', '--params', DRONE, '--p1', '0.9',
                              '--max-plan-steps', '5')
    assert code == 2
    code, _, plan_err = run(capsys, 'plan', '--params', DRONE, '--p1', '0.9',
                            '--max-plan-steps', '5')
    assert code == 2
    assert policy_err.split(': error: ')[1] == plan_err.split(': error: ')[1]
    assert 'sample_time: the plan would have 10 steps, more than max_plan_steps = 5' in plan_err
    assert run(capsys, 'policy', '--params', DRONE, '--p1', '0.9', '--max-plan-steps',
               '10', '--json')[0] == 0


@pytest.mark.parametrize('arguments, field', [
    (('--p1', '0.9', '--sample-time', '0.3'), 'sample_time'),
    (('--p1', '1.5'), 'p1'),
    (('--p1', '0.9', '--w', '1'), 'w'),
    (('--p1', '0.9', '--csv', '/nonexistent/dir/policy.csv'), 'csv'),
])
def test_bad_input_exits_2_naming_the_field(capsys, arguments, field):
    code, out, err = run(capsys, 'policy', '--params', DRONE, *arguments)
    assert code == 2 and out == ''
    assert err.startswith(f'qeelgs policy: error: {field}: ') and err.count('\n') == 1


def test_no_sample_time_exits_2(capsys, tmp_path):
    path = tmp_path / 'continuous.yaml'
    path.write_text(open(DRONE).read().replace('sample_time: 0.1', 'sample_time: 0.0'))
    code, _, err = run(capsys, 'policy', '--params', str(path), '--p1', '0.9')
    assert code == 2 and 'error: sample_time: ' in err
    assert run(capsys, 'policy', '--params', str(path), '--p1', '0.9', '--sample-time', '0.25',
               '--json')[0] == 0


def test_bad_option_values_are_refused_by_the_parser(capsys):
    with pytest.raises(SystemExit) as raised:
        main(['policy', '--params', DRONE, '--p1', '0.9', '--max-plan-steps', '0'])
    assert raised.value.code == 2
    assert 'expected a positive integer' in capsys.readouterr().err
    with pytest.raises(SystemExit) as raised:
        main(['policy', '--params', DRONE, '--p1', '0.9', '--mode', 'feedback'])
    assert raised.value.code == 2
