"""
The simulated plant ``qeelgs_plant`` over real topics, alone and with the node.

The closed-loop test starts both processes with the commands
``launch/closed_loop.launch.py`` describes (its Node actions are read from the
file: executable, name, namespace, parameter file, seed) and checks that the
plant's states reach the node and that every command the node streamed was
applied by the plant at its step, bit for bit, against the same plant stepped
offline.
"""

import ast
import os
import shutil
import signal
import sys
import time

from diagnostic_msgs.msg import DiagnosticStatus
import numpy as np
import pytest
from qeelgs_interfaces.action import ExecutePlan
from qeelgs_interfaces.msg import StateEstimate
from qeelgs_interfaces.srv import ComputeMinEnergy
from qeelgs_ros.engine import Solver
from qeelgs_ros.node.plant_node import PLANT_QOS
from qeelgs_ros.params import load_model
from qeelgs_ros.simulation.plant import ZohPlant
from std_msgs.msg import Float64MultiArray
from support.paths import ROOT
from support.ros_harness import (DRONE, LOG_ALARMS, node_command, NodeProcess, RosClient,
                                 STARTUP_TIMEOUT, TIMEOUT)
import yaml

pytestmark = pytest.mark.ros

LAUNCH_FILE = os.path.join(ROOT, 'launch', 'closed_loop.launch.py')
NAMESPACE = '/plant_loop'
SEED = 3
#: The drone with a random initial state, 10 steps of 0.5 s (wide margins on a loaded machine).
LOOP_PARAMETERS = {
    'system': {'state_dim': 2, 'A': [0.0, 1.0, 0.0, 0.0], 'B': [0.0, 1.0],
               'Sigma': [0.25, 0.0, 0.0, 0.25]},
    'event': {'w': [1.0, 0.0], 'threshold': 0.0},
    'initial_state': {'x0': [0.0, 0.0], 'P0': [0.04, 0.0, 0.0, 0.01]},
    'horizon': 5.0,
    'sample_time': 0.5,
}


def plant_command():
    """Return the command that starts the plant (``qeelgs_plant`` when it is installed)."""
    script = shutil.which('qeelgs_plant')
    return [script] if script else [sys.executable, '-m', 'qeelgs_ros.node.plant_main']


class PlantProcess(NodeProcess):
    """``qeelgs_plant`` in a subprocess: the harness's NodeProcess with the plant's command."""

    def _start(self):
        prefix = node_command()
        if self.command[:len(prefix)] == prefix:
            self.command = plant_command() + self.command[len(prefix):]
        super()._start()


def launch_nodes():
    """Return the keyword arguments of the launch file's ``Node(...)`` actions, as source text."""
    tree = ast.parse(open(LAUNCH_FILE, encoding='utf-8').read())
    return [{keyword.arg: ast.unparse(keyword.value) for keyword in call.keywords}
            for call in ast.walk(tree)
            if isinstance(call, ast.Call) and getattr(call.func, 'id', None) == 'Node']


def launch_arguments():
    """Return the names of the launch file's ``DeclareLaunchArgument`` actions."""
    tree = ast.parse(open(LAUNCH_FILE, encoding='utf-8').read())
    return [call.args[0].value for call in ast.walk(tree)
            if isinstance(call, ast.Call)
            and getattr(call.func, 'id', None) == 'DeclareLaunchArgument']


def status_values(msg):
    return {kv.key: kv.value for kv in msg.values}


def numbers(msg, key):
    text = status_values(msg)[key]
    return [float(x) for x in text.split(',')] if text else []


def applied(msg):
    return numbers(msg, 'applied')


def test_launch_file_declares_its_arguments_and_starts_both_executables():
    assert sorted(launch_arguments()) == ['namespace', 'params_file', 'seed']
    nodes = {node['executable']: node for node in launch_nodes()}
    assert sorted(nodes) == ["'qeelgs_node'", "'qeelgs_plant'"]
    assert nodes["'qeelgs_node'"]['name'] == "'qeelgs'"
    assert nodes["'qeelgs_plant'"]['name'] == "'qeelgs_plant'"
    for node in nodes.values():
        assert node['package'] == "'qeelgs_ros'" and node['namespace'] == 'namespace'
        assert node['parameters'].startswith('[params_file')
    assert "'plant.seed': seed" in nodes["'qeelgs_plant'"]['parameters']
    setup = open(os.path.join(ROOT, 'setup.py'), encoding='utf-8').read()
    assert "'qeelgs_plant = qeelgs_ros.node.plant_main:main'" in setup


def launched(executable, params_file):
    """Start ``executable`` with the ROS arguments the launch file gives it (NAMESPACE, SEED)."""
    node = next(n for n in launch_nodes() if n['executable'] == repr(executable))
    ros_args = ['-r', f'__node:={ast.literal_eval(node["name"])}', '-r', f'__ns:={NAMESPACE}']
    parameters = {'plant.seed': SEED} if "'plant.seed': seed" in node['parameters'] else {}
    process = PlantProcess if executable == 'qeelgs_plant' else NodeProcess
    return process(params_file, parameters=parameters, ros_args=ros_args)


@pytest.fixture(scope='module')
def loop_file(tmp_path_factory):
    path = tmp_path_factory.mktemp('plant') / 'loop.yaml'
    # In a namespace, the node's section is /<namespace>/qeelgs (or /**).
    path.write_text(yaml.safe_dump({f'{NAMESPACE}/qeelgs': {'ros__parameters': LOOP_PARAMETERS}}))
    return str(path)


def wait_energy_p0(client, expected, timeout=TIMEOUT):
    """Ask ComputeMinEnergy until its p0 is ``expected`` (the state has arrived); return it."""
    deadline = time.monotonic() + timeout
    while True:
        response = client.call(ComputeMinEnergy, 'compute_min_energy',
                               ComputeMinEnergy.Request(p1=0.9))
        assert response.success, response.message
        if response.p0 == expected or time.monotonic() > deadline:
            return response.p0


def test_closed_loop_states_reach_the_node_and_every_command_is_applied(ros, loop_file):
    model = load_model(loop_file)
    node = launched('qeelgs_node', loop_file)
    plant = launched('qeelgs_plant', loop_file)
    try:
        with RosClient('plant_loop_client', target=f'{NAMESPACE}/qeelgs') as client:
            states = client.collect(StateEstimate, f'{NAMESPACE}/qeelgs/state', PLANT_QOS)
            statuses = client.collect(DiagnosticStatus, f'{NAMESPACE}/qeelgs_plant/status',
                                      PLANT_QOS)
            commands = client.collect(Float64MultiArray, f'{NAMESPACE}/qeelgs/control_command',
                                      PLANT_QOS)
            assert client.wait_ready(), node.stderr()
            assert states.wait_count(1, STARTUP_TIMEOUT), plant.stderr()
            assert statuses.wait_count(1) and commands.wait_matched()

            # At step 0 the plant publishes x_0, drawn from N(x0, P0) with its seed.
            offline = ZohPlant(model, seed=SEED)
            x_0 = np.asarray(states.snapshot()[0].mean)
            assert np.array_equal(x_0, offline.state) and not np.array_equal(x_0, model.x0)
            assert states.snapshot()[0].covariance.tolist() == []
            baseline = Solver(model).min_energy(p1=0.9).p0
            expected = Solver(model.replace(x0=x_0)).min_energy(p1=0.9).p0
            assert expected != baseline
            assert wait_energy_p0(client, expected) == expected

            feedback = []
            handle = client.send_goal(ExecutePlan, 'execute_plan', ExecutePlan.Goal(p1=0.9),
                                      feedback=lambda msg: feedback.append(msg.feedback))
            result = client.result(handle, TIMEOUT + model.horizon).result
            assert result.success and result.steps_published == 10, result.message
            assert statuses.wait_for(
                lambda ms: any(status_values(m)['step'] == '10' for m in ms)), plant.stderr()
            assert plant.wait() == 0, plant.stderr()

            assert commands.wait_count(11)
            streamed = [list(m.data) for m in commands.snapshot()]
            # The plan's ten commands, then the final command (zero) when the plan ends at T.
            assert len(streamed) == 11 and streamed[-1] == [0.0] * model.input_dim
            streamed = streamed[:10]
            assert [list(f.command) for f in feedback] == streamed
            stepped = {int(status_values(m)['step']): m for m in statuses.snapshot()}
            assert sorted(stepped) == list(range(11))
            for k in range(10):
                assert applied(stepped[k + 1]) == streamed[k], k
            assert applied(stepped[0]) == []

            # The same plant offline, fed the same commands: the same states bit for bit.
            trajectory = [x_0]
            for u in streamed:
                offline.hold(u)
                trajectory.append(offline.advance())
            received = [np.asarray(m.mean) for m in states.snapshot()]
            assert all(np.array_equal(x, x_0) for x in received[:-10])
            for k in range(1, 11):
                assert np.array_equal(received[-11 + k], trajectory[k]), k
                assert numbers(stepped[k], 'state') == trajectory[k].tolist(), k
            last = status_values(stepped[10])
            assert float(last['energy']) == offline.energy
            assert float(last['event_statistic']) == offline.event_statistic()
            assert last['rejected'] == '0' and last['steps'] == '10'
            M = model.B.T @ np.linalg.solve(model.Sigma, model.B)
            plan_energy = 0.5 * 0.5 * sum(float(np.asarray(u) @ M @ u) for u in streamed)
            assert offline.energy == pytest.approx(plan_energy, rel=1e-12)
            words = 'occurred' if offline.event_occurred() else 'missed'
            assert f'event w^T x >= a at the horizon: {words}' in plant.stderr()

            # The node's baseline now starts from the plant's terminal state.
            final = Solver(model.replace(x0=trajectory[-1])).min_energy(p1=0.9).p0
            assert wait_energy_p0(client, final) == final
    finally:
        plant.cleanup()
        code = node.stop()
        stderr = node.stderr()
        node.cleanup()
    assert code == 0, stderr
    assert not [word for word in LOG_ALARMS if word in stderr], stderr


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM], ids=['SIGINT', 'SIGTERM'])
def test_plant_runs_on_refuses_bad_commands_and_stops_cleanly(ros, sig):
    namespace = f'/plant_alone_{sig.name.lower()}'
    plant = PlantProcess(DRONE, parameters={'plant.wait_for_command': 'false',
                                            'plant.stop_at_horizon': 'false',
                                            'plant.rate_scale': 10},
                         ros_args=['-r', f'__ns:={namespace}'])
    try:
        with RosClient(f'plant_alone_{sig.name.lower()}_client') as client:
            statuses = client.collect(DiagnosticStatus, f'{namespace}/qeelgs_plant/status',
                                      PLANT_QOS)
            publisher = client.node.create_publisher(
                Float64MultiArray, f'{namespace}/qeelgs/control_command', PLANT_QOS)
            # It runs on past the horizon (10 steps) ...
            assert statuses.wait_for(
                lambda ms: any(int(status_values(m)['step']) > 15 for m in ms),
                STARTUP_TIMEOUT), plant.stderr()
            # ... and a command of the wrong length is refused, counted and logged.
            publisher.publish(Float64MultiArray(data=[1.0, 2.0, 3.0]))
            assert statuses.wait_for(
                lambda ms: status_values(ms[-1])['rejected'] == '1'), plant.stderr()
            publisher.publish(Float64MultiArray(data=[0.25]))
            assert statuses.wait_for(lambda ms: applied(ms[-1]) == [0.25]), plant.stderr()
            client.node.destroy_publisher(publisher)
        code = plant.stop(sig)
        stderr = plant.stderr()
    finally:
        plant.cleanup()
    assert code == 0, stderr
    assert 'command refused (1 so far): command: expected 1 numbers, got 3' in stderr
    assert 'horizon reached: 10 steps of 10' in stderr
    assert 'plant stopped:' in stderr and 'event w^T x >= a at the horizon' in stderr
    assert not [word for word in LOG_ALARMS if word in stderr], stderr


@pytest.mark.parametrize('parameters, words', [
    ({'plant.seed': -1}, 'plant.seed: must be >= 0, got -1'),
    ({'plant.seed': 'abc'}, "plant.seed: expected an integer, got 'abc'"),
    ({'plant.rate_scale': 0.0}, 'plant.rate_scale: must be finite and > 0'),
    ({'plant.rate_scale': 1e4}, 'plant.rate_scale: the step period sample_time / rate_scale'),
    ({'plant.state_topic': 'bad//name'}, 'plant.state_topic: '),
    ({'plant.model_node': 'other'}, "params: {file}: no section for node 'other'"),
    ({'system.B': 'bad'}, 'system.B: '),
    (None, 'params: give the parameter file with --ros-args --params-file FILE'),
], ids=['seed', 'seed-type', 'rate', 'fast', 'topic', 'section', 'model', 'no-file'])
def test_bad_parameters_exit_2_with_one_line(ros, tmp_path, parameters, words):
    params_file = DRONE if parameters is not None else None
    if parameters and 'system.B' in parameters:
        bad = dict(LOOP_PARAMETERS, system=dict(LOOP_PARAMETERS['system'], B=[0.0, 1.0, 2.0]))
        params_file = str(tmp_path / 'bad.yaml')
        with open(params_file, 'w', encoding='utf-8') as stream:
            yaml.safe_dump({'qeelgs': {'ros__parameters': bad}}, stream)
        parameters = {}
    plant = PlantProcess(params_file, parameters=parameters)
    try:
        code = plant.wait()
        stderr = plant.stderr()
    finally:
        plant.cleanup()
    assert code == 2, stderr
    lines = [line for line in stderr.splitlines() if line.startswith('qeelgs_plant: error: ')]
    assert len(lines) == 1 and words.format(file=params_file) in lines[0], stderr
    assert 'Traceback' not in stderr
