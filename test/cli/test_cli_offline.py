"""The offline ``qeelgs`` subcommands: output keys, numbers, exit codes, error lines."""

import csv
import json
import math
import subprocess
import sys

from offline_runs import CONFIG, DRONE, run, run_json
import pytest

from qeelgs_ros.cli.main import main
from qeelgs_ros.engine import Solver
from qeelgs_ros.engine.records import FEEDBACK_KEYS, FEEDBACK_SAMPLED_KEYS
from qeelgs_ros.params import load_model


def test_energy_json_matches_the_engine(capsys):
    record = run_json(capsys, 'energy', '--params', DRONE, '--p1', '0.9', '--p0', '0.7')
    expected = Solver(load_model(DRONE)).min_energy(p1=0.9, p0=0.7)
    for key in ('e_min', 'r2', 'p0', 'z_gap', 'beta', 'feasible', 'e_min_zoh', 'e_min_discrete'):
        assert record[key] == getattr(expected, key), key
    # ERRATA 1: E_min = 1.1465554336...
    assert abs(record['e_min'] - 1.1465554336) < 1e-10


def test_energy_json_carries_the_closed_loop_last(capsys):
    record = run_json(capsys, 'energy', '--params', DRONE, '--p1', '0.9', '--p0', '0.7')
    solver = Solver(load_model(DRONE))
    open_loop = solver.min_energy(p1=0.9, p0=0.7).to_dict()
    closed = solver.feedback(p1=0.9, p0=0.7).result
    # The open-loop keys keep their order; the closed-loop keys follow in theirs.
    open_keys = [key for key in open_loop if key in record]
    assert list(record) == open_keys + list(FEEDBACK_KEYS)
    for key in FEEDBACK_KEYS:
        expected = getattr(closed, key)
        assert record[key] == (None if expected == math.inf else expected), key
    assert record['kappa_max'] is None  # infinite: b(T) = 0 on the drone
    assert record['kl_floor'] < record['e_min_feedback'] < record['e_min']
    assert record['e_min_feedback'] < record['e_min_feedback_zoh'] < record['e_min_zoh']
    assert record['feedback_ratio'] == record['e_min_feedback'] / record['e_min']
    code, out, _ = run(capsys, 'energy', '--params', DRONE, '--p1', '0.9', '--p0', '0.7')
    lines = {line.split()[0]: line.split()[1] for line in out.splitlines()[1:]}
    for key in ('e_min_feedback', 'e_min_feedback_zoh', 'e_min_feedback_discrete', 'kl_floor',
                'feedback_ratio'):
        assert float(lines[key]) == pytest.approx(record[key], rel=1e-14), key


def test_energy_without_sample_time_has_the_continuous_closed_loop_only(capsys, tmp_path):
    text = open(DRONE).read().replace('sample_time: 0.1', 'sample_time: 0.0')
    path = tmp_path / 'continuous.yaml'
    path.write_text(text)
    record = run_json(capsys, 'energy', '--params', str(path), '--p1', '0.9', '--p0', '0.7')
    assert record['e_min_feedback'] < record['e_min']
    for key in FEEDBACK_SAMPLED_KEYS:
        assert key not in record
    # An unreachable direction is an answer, open and closed loop alike.
    path = tmp_path / 'unreachable.yaml'
    path.write_text('qeelgs:\n  ros__parameters:\n    system:\n      A: [0.0, 0.0, 0.0, 0.0]\n'
                    '      B: [1.0, 0.0]\n      Sigma: [1.0, 0.0, 0.0, 1.0]\n'
                    '    event:\n      w: [0.0, 1.0]\n    horizon: 1.0\n    sample_time: 0.5\n')
    unreachable = run_json(capsys, 'energy', '--params', str(path), '--p1', '0.9', '--p0', '0.5')
    assert unreachable['feasible'] is False and unreachable['e_min'] is None
    assert unreachable['e_min_feedback'] is None and unreachable['feedback_ratio'] is None
    assert 'not reachable' in unreachable['reason']


def test_energy_from_complement_and_overrides(capsys):
    record = run_json(capsys, 'energy', '--params', DRONE, '--q1', '1e-12', '--q0', '0.3',
                      '--w', '1,0.5', '--horizon', '2')
    expected = Solver(load_model(DRONE)).min_energy(q1=1e-12, q0=0.3, w=[1, 0.5], horizon=2.0)
    assert record['e_min'] == expected.e_min and record['q1'] == 1e-12


def test_energy_without_sample_time_has_no_sampled_keys(capsys, tmp_path):
    text = open(DRONE).read().replace('sample_time: 0.1', 'sample_time: 0.0')
    path = tmp_path / 'continuous.yaml'
    path.write_text(text)
    record = run_json(capsys, 'energy', '--params', str(path), '--p1', '0.9')
    assert 'e_min_zoh' not in record and 'e_min_discrete' not in record


def test_snr_and_probability_keys(capsys):
    snr = run_json(capsys, 'snr', '--params', DRONE)
    assert {'r2', 'w_wc_w', 'w_v_w', 'reachable'} <= set(snr)
    assert math.isclose(snr['r2'], snr['w_wc_w'] / snr['w_v_w'], rel_tol=1e-15)
    energy = run_json(capsys, 'energy', '--params', DRONE, '--p1', '0.9', '--p0', '0.7')
    prob = run_json(capsys, 'probability', '--params', DRONE, '--energy', repr(energy['e_min']),
                    '--p0', '0.7')
    assert {'p1_max', 'p1_min', 'p0', 'r2'} <= set(prob)
    assert math.isclose(prob['p1_max'], 0.9, rel_tol=1e-12)


@pytest.mark.parametrize('mode', ['zoh', 'discrete'])
def test_plan_json_and_csv(capsys, tmp_path, mode):
    out_csv = tmp_path / 'plan.csv'
    record = run_json(capsys, 'plan', '--params', CONFIG + 'planar_base.yaml', '--p1', '0.9',
                      '--mode', mode, '--csv', str(out_csv))
    assert record['mode'] == mode and record['steps'] == 40 and record['input_dim'] == 2
    assert len(record['u']) == 40 and all(len(row) == 2 for row in record['u'])
    assert math.isclose(record['energy'], record['e_min'], rel_tol=1e-9)
    with open(out_csv) as stream:
        rows = list(csv.reader(stream))
    assert rows[0] == ['t_start', 'u0', 'u1'] and len(rows) == 41
    assert [float(x) for x in rows[1][1:]] == record['u'][0]
    assert math.isclose(float(rows[-1][0]), 39 * 0.05)


def test_plan_sample_time_override(capsys):
    record = run_json(capsys, 'plan', '--params', DRONE, '--p1', '0.9', '--sample-time', '0.25')
    assert record['steps'] == 4 and record['sample_time'] == 0.25


def test_human_output_is_readable(capsys):
    code, out, _ = run(capsys, 'energy', '--params', DRONE, '--p1', '0.9', '--p0', '0.7')
    assert code == 0 and out.startswith('Minimal energy')
    assert any(line.split()[:2] == ['e_min', '1.14655543362302'] for line in out.splitlines())


def test_infeasible_is_an_answer(capsys, tmp_path):
    text = """
qeelgs:
  ros__parameters:
    system: {A: [-1, 0, 0, -2], B: [1, 0], Sigma: [1, 0, 0, 1]}
    event: {w: [0, 1]}
    horizon: 1.0
"""
    path = tmp_path / 'uncontrolled.yaml'
    path.write_text(text)
    record = run_json(capsys, 'energy', '--params', str(path), '--p1', '0.9')
    assert record['feasible'] is False and record['e_min'] is None and record['reason']


@pytest.mark.parametrize('argv, field', [
    (['energy', '--params', DRONE, '--p1', '1.5'], 'p1'),
    (['energy', '--params', DRONE, '--p1', '0.9', '--w', '1,2,3'], 'w'),
    (['energy', '--params', DRONE, '--p1', '0.9', '--w', '0,0'], 'w'),
    (['energy', '--params', DRONE, '--p1', '0.9', '--horizon', '-1'], 'horizon'),
    (['plan', '--params', DRONE, '--p1', '0.9', '--horizon', '1.05'], 'horizon'),
    (['plan', '--params', DRONE, '--p1', '0.9', '--sample-time', '0.3'], 'sample_time'),
    (['probability', '--params', DRONE, '--energy', '-1'], 'energy'),
    (['snr', '--params', 'no/such/file.yaml'], 'params'),
])
def test_bad_input_exits_2_with_one_line(capsys, argv, field):
    code, out, err = run(capsys, *argv)
    assert code == 2 and out == ''
    lines = err.strip().splitlines()
    assert len(lines) == 1 and f'error: {field}:' in lines[0]


@pytest.mark.parametrize('argv', [
    ['energy', '--params', DRONE, '--p1', 'nan'],
    ['energy', '--params', DRONE, '--p1', '0.9', '--q1', '0.1'],
    ['energy', '--params', DRONE],
    ['plan', '--params', DRONE, '--p1', '0.9', '--mode', 'fast'],
    ['energy', '--params', DRONE, '--p1', '0.9', '--w', 'a,b'],
])
def test_usage_errors_exit_2(argv):
    with pytest.raises(SystemExit) as stop:
        main(argv)
    assert stop.value.code == 2


def test_console_script_runs_as_a_process():
    done = subprocess.run([sys.executable, '-m', 'qeelgs_ros.cli.main', 'energy', '--params',
                           DRONE, '--p1', '0.9', '--p0', '0.7', '--json'],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 0 and json.loads(done.stdout)['feasible'] is True
    bad = subprocess.run([sys.executable, '-m', 'qeelgs_ros.cli.main', 'energy', '--params',
                          DRONE, '--p1', '0'], capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and 'Traceback' not in bad.stderr and 'p1' in bad.stderr
