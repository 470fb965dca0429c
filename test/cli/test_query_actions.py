"""
``qeelgs query execute|validate|diagnostics`` against the node, and what times out.

The node runs on ``config/planar_base.yaml`` (40 steps of 0.05 s).  The
results are compared with the engine run here; Ctrl-C is a real SIGINT to a
command-line process whose standard error is a terminal (so that the
progress bar shows).
"""

import fcntl
import json
import os
import pty
import re
import select
import signal
import struct
import subprocess
import sys
import termios
import time

from offline_runs import run
import pytest
from qeelgs_ros.engine import Solver
from qeelgs_ros.params import load_model
from qeelgs_ros.validation import validate_quick
from support.ros_harness import PLANAR, ros_env, STARTUP_TIMEOUT

pytestmark = pytest.mark.ros
NODE_CONFIG = PLANAR  # the node of the conftest fixtures


def test_execute_prints_the_result_of_the_engine_plan(client, capsys):
    code, out, err = run(capsys, 'query', 'execute', '--p1', '0.9', '--json', '--timeout', '20')
    assert code == 0, err
    record = json.loads(out)
    plan = Solver(load_model(PLANAR)).plan(p1=0.9)
    assert record['status'] == 'succeeded' and record['success'] is True
    assert record['steps_published'] + record['steps_skipped'] == plan.steps
    assert record['planned_shift'] == record['expected_shift'] == plan.shift
    assert record['final_command'] == 'zero'


def test_execute_refused_goal_exits_2_with_the_engine_message(client, capsys):
    code, out, err = run(capsys, 'query', 'execute', '--p1', '1.5', '--timeout', '20')
    assert code == 2 and out == ''
    assert err == 'qeelgs query execute: error: p1: must lie strictly between 0 and 1, got 1.5\n'


def test_validate_equals_the_offline_checks(client, capsys):
    code, out, err = run(capsys, 'query', 'validate', '--p1', '0.9', '--paths', '20000',
                         '--seed', '3', '--json', '--timeout', '20')
    assert code == 0, err
    record = json.loads(out)
    expected = validate_quick(Solver(load_model(PLANAR)), p1=0.9, paths=20000, seed=3)
    assert record['status'] == 'succeeded' and record['passed'] == expected.passed
    for name, value in expected.to_dict().items():
        assert record[name] == value, name


def test_diagnostics_prints_the_node_status(client, capsys):
    code, out, err = run(capsys, 'query', 'diagnostics', '--json', '--timeout', '30')
    assert code == 0, err
    record = json.loads(out)
    model = load_model(PLANAR)
    assert record['level'] in ('OK', 'WARN')
    assert record['state_dim'] == str(model.state_dim)
    assert record['input_dim'] == str(model.input_dim)
    assert 'steps_skipped' in record


@pytest.mark.parametrize('argv, words', [
    (('execute', '--p1', '0.9'), 'action server /nobody_here/execute_plan not found within 0.5 s'),
    (('validate',), 'action server /nobody_here/validate not found within 0.5 s'),
    (('diagnostics',), 'no /diagnostics status from /nobody_here within 0.5 s'),
    (('energy', '--p1', '0.9'), 'service /nobody_here/compute_min_energy not found within 0.5 s'),
])
def test_timeouts_say_what_timed_out(ros, capsys, argv, words):
    kind, *rest = argv
    code, out, err = run(capsys, 'query', kind, *rest, '--node', '/nobody_here',
                         '--timeout', '0.5')
    assert code == 1 and out == ''
    assert words in err and 'Traceback' not in err


def _read_until(fd, predicate, timeout):
    seen = b''
    deadline = time.monotonic() + timeout
    while not predicate(seen) and time.monotonic() < deadline:
        ready, _, _ = select.select([fd], [], [], 0.1)
        if ready:
            try:
                seen += os.read(fd, 4096)
            except OSError:
                break
    return seen


def test_ctrl_c_cancels_the_goal_and_prints_its_result(client):
    controller, terminal = pty.openpty()
    fcntl.ioctl(terminal, termios.TIOCSWINSZ, struct.pack('HHHH', 24, 100, 0, 0))
    command = [sys.executable, '-m', 'qeelgs_ros.cli.main', 'query', 'execute', '--p1', '0.9',
               '--horizon', '20', '--json', '--timeout', '20']
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=terminal,
                               env=ros_env(), text=True)
    os.close(terminal)
    try:
        # The bar counts steps once the feedback flows: then the plan is running.
        seen = _read_until(controller, lambda text: re.search(rb'[1-9][0-9]*/400', text),
                           STARTUP_TIMEOUT)
        assert re.search(rb'[1-9][0-9]*/400', seen), seen
        process.send_signal(signal.SIGINT)
        out, _ = process.communicate(timeout=60)
        seen += _read_until(controller, lambda text: False, 0.5)
    finally:
        if process.poll() is None:
            process.kill()
        os.close(controller)
    assert process.returncode == 130, seen
    record = json.loads(out)
    assert record['status'] == 'canceled' and record['final_command'] == 'zero'
    assert 0 < record['steps_published'] < 400
    assert b'canceling' in seen and b'Traceback' not in seen


def test_execute_modes_are_the_nodes():
    from qeelgs_ros.cli.actions import EXECUTE_MODES
    from qeelgs_ros.node.goal_checks import EXECUTE_MODES as NODE_MODES
    assert EXECUTE_MODES == NODE_MODES


def test_execute_feedback_without_a_state_exits_2_with_the_reason(client, capsys):
    code, out, err = run(capsys, 'query', 'execute', '--p1', '0.9', '--mode', 'feedback',
                         '--timeout', '20')
    assert code == 2 and out == ''
    assert err == ('qeelgs query execute: error: state: no state estimate on ~/state before '
                   'the first step (a feedback execution starts from one)\n')


def test_execute_feedback_runs_the_policy_on_the_published_states(client, capsys):
    from qeelgs_interfaces.msg import StateEstimate
    from qeelgs_ros.node.plant_node import PLANT_QOS
    publisher = client.node.create_publisher(StateEstimate, '/qeelgs/state', PLANT_QOS)
    # A state every step, as from a plant holding still.
    timer = client.node.create_timer(0.05, lambda: publisher.publish(
        StateEstimate(mean=[0.1, 0.0, 0.0, 0.0])))
    try:
        code, out, err = run(capsys, 'query', 'execute', '--p1', '0.9', '--mode',
                             'feedback_discrete', '--json', '--timeout', '20')
    finally:
        client.node.destroy_timer(timer)
        client.node.destroy_publisher(publisher)
    assert code == 0, err
    record = json.loads(out)
    assert record['status'] == 'succeeded' and record['success'] is True, record
    assert record['steps_published'] + record['steps_skipped'] == 40
    assert 0 <= record['estimates_stale'] <= record['estimates_predicted'] <= 40
    assert record['planned_shift'] is None and record['final_command'] == 'zero'
