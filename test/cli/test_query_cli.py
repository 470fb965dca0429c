"""
``qeelgs query``: the same questions as the offline subcommands, the same answers.

The node runs on ``config/planar_base.yaml`` (4 states, 2 inputs, a random
initial state; its lists mix integers and doubles, which the node must
accept).  ``qeelgs query ... --json`` must print the offline record's values
for every key the ROS interface carries.
"""

import json
import os
import subprocess
import sys

from offline_runs import run
import pytest

from qeelgs_ros.engine import Solver
from qeelgs_ros.node import conversions
from qeelgs_ros.params import load_model
from support.ros_harness import PLANAR, ros_env

pytestmark = pytest.mark.ros
NODE_CONFIG = PLANAR  # the node of the conftest fixtures


def records(capsys, kind, *options):
    code, out, err = run(capsys, kind, '--params', PLANAR, *options, '--json')
    assert code == 0, err
    offline = json.loads(out)
    code, out, err = run(capsys, 'query', kind, *options, '--json', '--timeout', '20')
    assert code == 0, err
    assert len(out.splitlines()) == 1
    return offline, json.loads(out)


CASES = [
    ('energy', '--p1', '0.9'),
    ('energy', '--p1', '0.9', '--p0', '0.3', '--w', '1,0,0,0', '--horizon', '1.5'),
    ('energy', '--q1', '1e-12'),
    ('snr',),
    ('snr', '--w', '0,0,1,1'),
    ('probability', '--energy', '2.5'),
    ('probability', '--energy', '1', '--q0', '0.25'),
    ('plan', '--p1', '0.9'),
    ('plan', '--p1', '0.8', '--mode', 'discrete', '--sample-time', '0.25'),
]


@pytest.mark.parametrize('case', CASES, ids=[' '.join(c) for c in CASES])
def test_query_json_equals_the_offline_json(client, capsys, case):
    kind, *options = case
    offline, online = records(capsys, kind, *options)
    assert list(online) == [key for key in offline if key in online]  # same order
    for key, value in online.items():
        assert value == offline[key], key
    missing = set(offline) - set(online)
    assert missing <= set(conversions.missing_keys(kind))


def test_query_text_output(client, capsys):
    code, out, err = run(capsys, 'query', 'energy', '--p1', '0.9', '--timeout', '20')
    assert code == 0, err
    assert out.splitlines()[0] == 'Minimal energy (quantile-energy equality)'
    assert 'e_min' in out
    code, out, err = run(capsys, 'query', 'plan', '--p1', '0.9', '--timeout', '20')
    assert code == 0, err
    assert 'u ' not in out and 'steps' in out


def test_query_plan_writes_csv(client, capsys, tmp_path):
    online, offline = tmp_path / 'online.csv', tmp_path / 'offline.csv'
    code, _, err = run(capsys, 'query', 'plan', '--p1', '0.9', '--csv', str(online),
                       '--timeout', '20')
    assert code == 0, err
    code, _, err = run(capsys, 'plan', '--params', PLANAR, '--p1', '0.9', '--csv', str(offline))
    assert code == 0, err
    assert online.read_text() == offline.read_text()


@pytest.mark.parametrize('options', [
    ('energy', '--p1', '1.5'),
    ('energy', '--p1', '0.9', '--w', '1,0'),
    ('energy', '--p1', '0.9', '--w', '0,0,0,0'),
    ('plan', '--p1', '0.9', '--sample-time', '0.3'),
    ('probability', '--energy', '-1'),
], ids=['p1', 'w-length', 'w-zero', 'sample-time', 'energy'])
def test_refused_request_exits_2_with_the_offline_message(client, capsys, options):
    kind, *rest = options
    code, out, err = run(capsys, 'query', kind, *rest, '--timeout', '20')
    assert code == 2 and out == ''
    assert len(err.splitlines()) == 1
    online = err.split('error: ', 1)[1]
    code, _, err = run(capsys, kind, '--params', PLANAR, *rest)
    assert code == 2
    assert online == err.split('error: ', 1)[1]


def test_console_script_against_the_node(client):
    command = [sys.executable, '-m', 'qeelgs_ros.cli.main', 'query', 'snr', '--json',
               '--timeout', '20']
    done = subprocess.run(command, capture_output=True, text=True, env=ros_env(), timeout=60)
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)['reachable'] is True


def test_no_node_exits_1(ros, capsys):
    code, out, err = run(capsys, 'query', 'snr', '--node', '/nobody_here', '--timeout', '0.5')
    assert code == 1 and out == ''
    assert 'service /nobody_here/compute_snr not found within 0.5 s' in err


def test_offline_commands_do_not_import_rclpy():
    code = ('import sys\n'
            'from qeelgs_ros.cli.main import main\n'
            f'assert main(["energy", "--params", {PLANAR!r}, "--p1", "0.9"]) == 0\n'
            'assert "rclpy" not in sys.modules, "rclpy was imported"\n')
    env = dict(os.environ)
    done = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, env=env,
                          timeout=60)
    assert done.returncode == 0, done.stderr


@pytest.mark.parametrize('options, kwargs', [
    (('--p1', '0.6,0.9', '--p0', '0.5'), {'p1': [0.6, 0.9], 'p0': 0.5}),
    (('--q1', '1e-3,1e-6', '--p0', '0.5'), {'q1': [1e-3, 1e-6], 'p0': 0.5}),
    (('--energy', '0,0.5', '--q0', '0.5'), {'energy': [0.0, 0.5], 'q0': 0.5}),
], ids=['p1', 'q1', 'energy'])
def test_query_tradeoff_is_the_engine_tradeoff(client, capsys, options, kwargs):
    code, out, err = run(capsys, 'query', 'tradeoff', *options, '--json', '--timeout', '300')
    assert code == 0, err
    expected = Solver(load_model(PLANAR)).tradeoff(**kwargs).to_dict()
    assert json.loads(out) == expected and list(json.loads(out)) == list(expected)
    code, out, err = run(capsys, 'query', 'tradeoff', *options, '--timeout', '300')
    assert code == 0, err
    lines = out.splitlines()
    assert lines[0] == 'Energy-probability trade-off: open loop and feedback'
    rows = [line.split() for line in lines[-2:]]
    columns = ('p1', 'q1', 'e_open', 'e_feedback', 'kl') if expected['p1'] else (
        'energy', 'p1_open', 'q1_open', 'p1_feedback', 'q1_feedback')
    assert lines[-3].split() == list(columns)
    for i, row in enumerate(rows):
        assert [float(x) for x in row] == [float(f'{expected[name][i]:.15g}') for name in columns]


def test_query_tradeoff_refused_exits_2(client, capsys):
    code, out, err = run(capsys, 'query', 'tradeoff', '--p1', '0.9,1.5', '--timeout', '300')
    assert code == 2 and out == ''
    assert err == ('qeelgs query tradeoff: error: p1: every probability must lie strictly '
                   'between 0 and 1\n')


def test_query_energy_feedback_adds_the_closed_loop_figures(client, capsys):
    code, out, err = run(capsys, 'query', 'energy', '--p1', '0.9', '--p0', '0.6',
                         '--json', '--timeout', '300')
    assert code == 0, err
    record = json.loads(out)
    solver = Solver(load_model(PLANAR))
    closed = solver.feedback(p1=0.9, p0=0.6).result
    for name in conversions.FEEDBACK_FIELDS:
        value = getattr(closed, name)
        assert record[name] == (None if value == float('inf') else value), name
    assert record['e_min'] == solver.min_energy(p1=0.9, p0=0.6).e_min
    code, out, err = run(capsys, 'query', 'energy', '--p1', '0.9', '--p0', '0.6', '--json',
                         '--open-loop', '--timeout', '20')
    assert code == 0 and 'e_min_feedback' not in json.loads(out), err
