"""
Parameters of the node: descriptors, start-up checks, run-time updates through the services.

Updates go through the node's real ``~/set_parameters_atomically`` and
``~/set_parameters`` services.  A bad update must be refused with the reason
and leave both the parameters and the answers as they were; a good one must
make the answers equal the engine's on the new model.
"""

import math
import os
import subprocess

import numpy as np
import pytest
from qeelgs_interfaces.srv import ComputeMinEnergy, ComputeSnr, PlanTrajectory
from qeelgs_ros.engine import Solver
from qeelgs_ros.params import (load_model, load_parameter_file, model_from_parameters,
                               MODEL_PARAMETER_NAMES)
from rcl_interfaces.msg import Parameter as ParameterMsg, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from rclpy.parameter import Parameter
from support.ros_harness import DRONE, node_command, ros_env, serve, wait_future

pytestmark = pytest.mark.ros

# -- start-up with a bad parameter file (no node of this module is running yet) ----------

GOOD = {
    'system.state_dim': '2', 'system.A': '[0.0, 1.0, 0.0, 0.0]', 'system.B': '[0.0, 1.0]',
    'system.Sigma': '[0.25, 0.0, 0.0, 0.25]', 'event.w': '[1.0, 0.0]', 'horizon': '1.0',
    'sample_time': '0.1',
}
BAD_FILES = {
    'sigma-not-spd': ({'system.Sigma': '[0.25, 0.0, 0.0, -0.25]'},
                      'system.Sigma: must be positive definite'),
    'a-missing': ({'system.A': None}, 'system.A: is required'),
    'a-wrong-size': ({'system.A': '[0.0, 1.0, 0.0]'}, 'system.A: expected 4 numbers'),
    'horizon-text': ({'horizon': '"long"'}, 'horizon: expected a number, got a string'),
    'horizon-zero': ({'horizon': '0.0'}, 'horizon: must be > 0'),
    'sample-time-not-dividing': ({'sample_time': '0.3'}, 'sample_time: horizon 1.0 is not'),
    'w-zero': ({'event.w': '[0.0, 0.0]'}, 'event.w: must not be the zero vector'),
    'not-yaml': ({'system.A': '[0.0, 1.0, 0.0, 0.0'}, 'params:'),
    'mixed-list-still-checked': ({'system.A': '[0.0, 1, 0]'}, 'system.A: expected 4 numbers'),
    'plan-steps-zero': ({'max_plan_steps': '0'}, 'max_plan_steps'),
}


def _yaml(overrides):
    values = dict(GOOD, **overrides)
    lines = ['/**:', '  ros__parameters:']
    for name, value in values.items():
        if value is not None:
            lines.append(f'    {name}: {value}')
    return '\n'.join(lines) + '\n'


@pytest.fixture(scope='module')
def startups(tmp_path_factory):
    """Start the node on every bad file at once (own node names); collect exit codes."""
    directory = tmp_path_factory.mktemp('bad_params')
    processes = {}
    for key, (overrides, _) in BAD_FILES.items():
        path = directory / f'{key}.yaml'
        path.write_text(_yaml(overrides))
        name = 'qeelgs_bad_' + key.replace('-', '_')
        processes[key] = subprocess.Popen(
            node_command() + ['--ros-args', '--params-file', str(path), '-r', f'__node:={name}'],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=ros_env(), text=True)
    missing = directory / 'missing.yaml'
    processes['no-such-file'] = subprocess.Popen(
        node_command() + ['--ros-args', '--params-file', str(missing)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=ros_env(), text=True)
    results = {}
    for key, process in processes.items():
        try:
            out, err = process.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            process.kill()
            out, err = process.communicate()
        results[key] = (process.returncode, out, err)
    return results


@pytest.mark.parametrize('key', list(BAD_FILES) + ['no-such-file'])
def test_bad_parameter_file_exits_2_with_the_reason(startups, key):
    code, _, err = startups[key]
    expected = BAD_FILES[key][1] if key in BAD_FILES else 'params:'
    assert code == 2, err
    lines = [line for line in err.splitlines() if line.startswith('qeelgs_node: error: ')]
    assert len(lines) == 1, err
    assert expected in lines[0]
    assert 'Traceback' not in err and 'terminate called' not in err


# -- the running node -----------------------------------------------------------------------

@pytest.fixture(scope='module')
def node(ros, startups):
    yield from serve(DRONE)


@pytest.fixture(scope='module')
def drone_params():
    return load_parameter_file(DRONE)


def energy(client, **kwargs):
    response = client.call(ComputeMinEnergy, 'compute_min_energy',
                           ComputeMinEnergy.Request(**kwargs))
    assert response.success, response.message
    return response


def model_parameters(client):
    values = client.get_parameters(list(MODEL_PARAMETER_NAMES))
    return {name: value for name, (_, value) in values.items()}


def assert_serves(client, solver):
    """Check that the node's answers equal ``solver``'s."""
    for kwargs in ({'p1': 0.9, 'p0': 0.7}, {'p1': 0.95}):
        response = energy(client, **kwargs)
        expected = solver.min_energy(**kwargs)
        for name in ('e_min', 'r2', 'p0', 'q0', 'beta', 'z_gap', 'horizon'):
            assert getattr(response, name) == getattr(expected, name), name


def restore(client, params):
    result = client.set_parameters_atomically(
        [Parameter(name, value=_typed(name, params.get(name))) for name in MODEL_PARAMETER_NAMES])
    assert result.successful, result.reason


def _typed(name, value):
    kind = {'system.state_dim': int}.get(name, float)
    if value is None:
        return [] if name not in ('system.state_dim', 'event.threshold', 'horizon',
                                  'sample_time') else kind(0)
    if isinstance(value, list):
        return [float(v) for v in value]
    return kind(value)


def test_parameters_are_declared_with_descriptors(client):
    names = list(MODEL_PARAMETER_NAMES) + ['max_plan_steps', 'diagnostics_period', 'frame_id',
                                           'execute_publish_trajectory']
    descriptors = client.describe_parameters(names)
    assert set(descriptors) == set(names)
    for name in MODEL_PARAMETER_NAMES:
        assert descriptors[name].dynamic_typing, name
        assert descriptors[name].description, name
        assert not descriptors[name].read_only, name
    assert descriptors['system.state_dim'].integer_range[0].from_value == 0
    assert descriptors['max_plan_steps'].integer_range[0].from_value == 1
    assert descriptors['diagnostics_period'].read_only
    types = client.get_parameters(['system.A', 'horizon', 'system.R', 'max_plan_steps'])
    assert types['system.A'] == (ParameterType.PARAMETER_DOUBLE_ARRAY, [0.0, 1.0, 0.0, 0.0])
    assert types['system.R'][0] == ParameterType.PARAMETER_DOUBLE_ARRAY
    assert types['horizon'] == (ParameterType.PARAMETER_DOUBLE, 1.0)
    assert types['max_plan_steps'] == (ParameterType.PARAMETER_INTEGER, 1_000_000)


BAD_UPDATES = {
    'sigma-not-spd': ({'system.Sigma': [0.25, 0.0, 0.0, -0.25]},
                      'system.Sigma: must be positive definite'),
    'sigma-asymmetric': ({'system.Sigma': [0.25, 0.1, 0.0, 0.25]},
                         'system.Sigma: must be symmetric'),
    'a-wrong-size': ({'system.A': [0.0, 1.0, 0.0]}, 'system.A: expected 4 numbers'),
    'b-wrong-size': ({'system.B': [0.0, 1.0, 1.0]}, 'system.B'),
    'n-without-matrices': ({'system.state_dim': 3}, 'system.A: expected 9 numbers'),
    'x0-wrong-size': ({'initial_state.x0': [0.0, 0.0, 0.0]}, 'initial_state.x0'),
    'horizon-zero': ({'horizon': 0.0}, 'horizon: must be > 0'),
    'horizon-negative': ({'horizon': -1.0}, 'horizon: must be > 0'),
    'horizon-nan': ({'horizon': math.nan}, 'horizon: must be finite'),
    'sample-time-not-dividing': ({'sample_time': 0.3}, 'sample_time: horizon 1.0 is not'),
    'a-nan': ({'system.A': [0.0, math.nan, 0.0, 0.0]}, 'system.A: entry 1'),
    'a-text': ({'system.A': 'eye'}, 'system.A: expected a list of numbers, got a string'),
    'horizon-bool': ({'horizon': True}, 'horizon: expected a number, got a boolean'),
    'w-zero': ({'event.w': [0.0, 0.0]}, 'event.w: must not be the zero vector'),
    'w-empty': ({'event.w': []}, 'event.w: is required'),
    'state-dim-negative': ({'system.state_dim': -1}, 'out of range'),
    'a-unset': ([Parameter('system.A', Parameter.Type.NOT_SET)], 'system.A: is required'),
    'horizon-unset': ([Parameter('horizon', Parameter.Type.NOT_SET)], 'horizon: cannot be unset'),
    'plan-steps-zero': ({'max_plan_steps': 0}, 'out of range'),
    'plan-steps-text': ({'max_plan_steps': 'many'}, 'Wrong parameter type'),
    'diagnostics-read-only': ({'diagnostics_period': 2.0}, 'read-only'),
    'consistent-but-one-bad': ({'horizon': 2.0, 'sample_time': 0.3},
                               'sample_time: horizon 2.0 is not'),
}


@pytest.mark.parametrize('key', list(BAD_UPDATES))
def test_bad_update_is_refused_and_the_model_keeps_serving(client, drone_params, key):
    values, reason = BAD_UPDATES[key]
    before = model_parameters(client)
    result = client.set_parameters_atomically(values)
    assert not result.successful
    assert reason in result.reason
    assert model_parameters(client) == before
    assert_serves(client, Solver(model_from_parameters(drone_params)))


def test_set_parameters_applies_each_parameter_on_its_own(client, drone_params):
    results = client.set_parameters({'horizon': 2.0, 'sample_time': 0.3})
    try:
        assert [r.successful for r in results] == [True, False]
        assert 'sample_time' in results[1].reason
        expected = model_from_parameters(dict(drone_params, horizon=2.0))
        assert_serves(client, Solver(expected))
    finally:
        assert client.set_parameters({'horizon': 1.0})[0].successful
    assert_serves(client, Solver(model_from_parameters(drone_params)))


def test_integers_are_accepted_where_doubles_are_expected(client, drone_params):
    result = client.set_parameters_atomically({'system.A': [0, 1, 0, 0], 'horizon': 2,
                                               'event.w': [1, 0]})
    try:
        assert result.successful, result.reason
        types = client.get_parameters(['system.A', 'horizon'])
        assert types['system.A'] == (ParameterType.PARAMETER_DOUBLE_ARRAY, [0.0, 1.0, 0.0, 0.0])
        assert types['horizon'] == (ParameterType.PARAMETER_DOUBLE, 2.0)
        assert_serves(client, Solver(model_from_parameters(dict(drone_params, horizon=2.0))))
    finally:
        assert client.set_parameters_atomically({'horizon': 1.0}).successful


THREE_STATES = {
    'system.state_dim': 3,
    'system.A': [0.0, 1.0, 0.0, 0.0, 0.0, 1.0, -1.0, -2.0, -3.0],
    'system.B': [0.0, 0.0, 1.0],
    'system.Sigma': [0.04, 0.0, 0.0, 0.0, 0.09, 0.0, 0.0, 0.0, 0.25],
    'event.w': [1.0, 0.5, 0.0],
    'event.threshold': 0.2,
    'initial_state.x0': [0.1, 0.0, 0.0],
    'initial_state.P0': [0.01, 0.0, 0.0, 0.0, 0.01, 0.0, 0.0, 0.0, 0.0],
    'horizon': 2.0,
    'sample_time': 0.05,
}


def test_atomic_update_changes_the_state_dimension(client, drone_params):
    result = client.set_parameters_atomically(THREE_STATES)
    try:
        assert result.successful, result.reason
        solver = Solver(model_from_parameters(dict(drone_params, **THREE_STATES)))
        assert_serves(client, solver)
        snr = client.call(ComputeSnr, 'compute_snr', ComputeSnr.Request(w=[0.0, 1.0, 1.0]))
        assert snr.success and snr.r2 == solver.snr(w=[0.0, 1.0, 1.0]).r2
        plan = client.call(PlanTrajectory, 'plan_trajectory', PlanTrajectory.Request(p1=0.9))
        assert plan.success, plan.message
        expected = solver.plan(p1=0.9)
        assert plan.trajectory.steps == 40
        assert np.array_equal(np.asarray(plan.trajectory.u), expected.u.ravel())
        old = client.call(ComputeMinEnergy, 'compute_min_energy',
                          ComputeMinEnergy.Request(p1=0.9, w=[1.0, 0.0]))
        assert not old.success and 'w: expected 3 numbers, got 2' in old.message
    finally:
        restore(client, drone_params)
    assert_serves(client, Solver(model_from_parameters(drone_params)))


def test_unreachable_direction_is_an_infeasible_answer(client, drone_params):
    # B = [1, 0]: only the position is driven; the rate direction [0, 1] is unreachable.
    result = client.set_parameters_atomically({'system.B': [1.0, 0.0]})
    try:
        assert result.successful, result.reason
        response = energy(client, p1=0.9, w=[0.0, 1.0])
        assert not response.feasible and math.isinf(response.e_min)
        assert 'not reachable' in response.message
        plan = client.call(PlanTrajectory, 'plan_trajectory',
                           PlanTrajectory.Request(p1=0.9, w=[0.0, 1.0]))
        assert not plan.success and 'not reachable' in plan.message
    finally:
        assert client.set_parameters_atomically({'system.B': [0.0, 1.0]}).successful
    assert_serves(client, Solver(load_model(DRONE)))


def test_max_plan_steps_limits_plans(client):
    assert client.set_parameters_atomically({'max_plan_steps': 5}).successful
    try:
        plan = client.call(PlanTrajectory, 'plan_trajectory', PlanTrajectory.Request(p1=0.9))
        assert not plan.success and 'max_plan_steps = 5' in plan.message
        coarse = client.call(PlanTrajectory, 'plan_trajectory',
                             PlanTrajectory.Request(p1=0.9, sample_time=0.25))
        assert coarse.success and coarse.trajectory.steps == 4
    finally:
        assert client.set_parameters_atomically({'max_plan_steps': 1_000_000}).successful


def test_node_survived_every_update(node, client):
    assert node.alive
    stderr = node.stderr()
    assert 'Traceback' not in stderr
    assert 'parameters applied' in stderr
    assert os.path.exists(DRONE)


@pytest.mark.parametrize('array_type', [
    ParameterType.PARAMETER_BOOL_ARRAY, ParameterType.PARAMETER_BYTE_ARRAY,
    ParameterType.PARAMETER_INTEGER_ARRAY, ParameterType.PARAMETER_DOUBLE_ARRAY,
    ParameterType.PARAMETER_STRING_ARRAY], ids=['bool', 'byte', 'integer', 'double', 'string'])
def test_empty_array_of_any_type_means_not_given(client, drone_params, array_type):
    """``ros2 param set /qeelgs system.R "[]"`` sends an empty BOOL_ARRAY."""
    model = load_model(DRONE)
    result = client.set_parameters_atomically({'system.R': [4.0],
                                               'initial_state.P0': [0.01, 0.0, 0.0, 0.01]})
    assert result.successful, result.reason
    assert_serves(client, Solver(model.replace(R=[4.0], P0=[0.01, 0.0, 0.0, 0.01])))
    try:
        empty = [ParameterMsg(name=name, value=ParameterValue(type=array_type))
                 for name in ('system.R', 'initial_state.P0')]
        response = client.call(SetParameters, 'set_parameters',
                               SetParameters.Request(parameters=empty))
        assert all(r.successful for r in response.results), response.results
        stored = client.get_parameters(['system.R', 'initial_state.P0'])
        assert stored == {'system.R': (ParameterType.PARAMETER_DOUBLE_ARRAY, []),
                          'initial_state.P0': (ParameterType.PARAMETER_DOUBLE_ARRAY, [])}
        assert_serves(client, Solver(model))
    finally:
        restore(client, drone_params)


def dump_of(client, node_name='/qeelgs'):
    """Return the node's parameters as ``ros2 param dump`` writes them (YAML text)."""
    from rclpy.parameter import parameter_value_to_python
    from rclpy.parameter_client import AsyncParameterClient
    import yaml
    parameters = AsyncParameterClient(client.node, node_name)
    assert parameters.wait_for_services(timeout_sec=60.0)
    names = sorted(wait_future(parameters.list_parameters()).result.names)
    values = wait_future(parameters.get_parameters(names)).values
    tree = {}
    for name, value in zip(names, values):
        *parents, leaf = name.split('.')
        branch = tree
        for key in parents:
            branch = branch.setdefault(key, {})
        branch[leaf] = parameter_value_to_python(value)
    return yaml.dump({node_name: {'ros__parameters': tree}}, default_flow_style=False)


@pytest.mark.parametrize('name, empty', [('max_command', []), ('joints', '')])
def test_no_value_or_an_empty_list_of_a_list_parameter_is_its_empty_value(client, name, empty):
    """A dump can hold ``max_command: null``, ``joints: []``: both mean "not given"."""
    for value in (ParameterValue(type=ParameterType.PARAMETER_NOT_SET),
                  ParameterValue(type=ParameterType.PARAMETER_BOOL_ARRAY)):
        response = client.call(SetParameters, 'set_parameters', SetParameters.Request(
            parameters=[ParameterMsg(name=name, value=value)]))
        assert response.results[0].successful, response.results[0].reason
        assert [value for _, value in client.get_parameters([name]).values()] == [empty]


def test_a_dump_of_the_parameters_loads_back(client, drone_params, tmp_path):
    """``ros2 param dump`` then ``ros2 param load`` (one parameter at a time), through rclpy."""
    from rclpy.parameter import parameter_dict_from_yaml_file
    from rclpy.parameter_client import AsyncParameterClient
    parameters = AsyncParameterClient(client.node, '/qeelgs')
    dump = tmp_path / 'dump.yaml'
    dump.write_text(dump_of(client))
    text = dump.read_text()
    assert 'P0: []' in text and 'R: []' in text
    assert 'diagnostics_period: 1.0' in text and 'start_type_description_service: true' in text
    results = wait_future(parameters.load_parameter_file(str(dump))).results
    loaded = list(parameter_dict_from_yaml_file(str(dump)))
    assert len(results) == len(loaded) > len(MODEL_PARAMETER_NAMES)
    failed = {name: result.reason for name, result in zip(loaded, results)
              if not result.successful}
    assert failed == {}
    reasons = dict(zip(loaded, (result.reason for result in results)))
    # The read-only ones are already at the dumped value: left as they are.
    assert reasons['diagnostics_period'] == reasons['start_type_description_service'] == (
        'read-only, unchanged')
    assert_serves(client, Solver(load_model(DRONE)))


def test_a_dump_sets_atomically_and_read_only_values_still_refuse_a_change(client, tmp_path):
    """The whole dump in one ``~/set_parameters_atomically`` call; a new read-only value fails."""
    from rclpy.parameter import parameter_dict_from_yaml_file
    dump = tmp_path / 'dump.yaml'
    dump.write_text(dump_of(client))
    dumped = list(parameter_dict_from_yaml_file(str(dump)).values())
    result = client.set_parameters_atomically(
        [Parameter.from_parameter_msg(parameter) for parameter in dumped])
    assert result.successful, result.reason
    assert_serves(client, Solver(load_model(DRONE)))
    for name, value in (('diagnostics_period', 2.0), ('start_type_description_service', False)):
        before = client.get_parameters([name])
        result = client.set_parameters_atomically({name: value})
        assert not result.successful and 'read-only' in result.reason, result.reason
        assert client.get_parameters([name]) == before
    # Read-only and unchanged beside a real change: the change is applied.
    result = client.set_parameters_atomically({'diagnostics_period': 1.0, 'horizon': 2.0})
    try:
        assert result.successful, result.reason
        assert_serves(client, Solver(load_model(DRONE).replace(horizon=2.0)))
    finally:
        assert client.set_parameters_atomically({'horizon': 1.0}).successful


def test_a_dump_starts_a_node_as_its_parameter_file(client, tmp_path):
    """The dump as ``--params-file`` of a new node (renamed in the file and by ``__node``)."""
    from rclpy.parameter_client import AsyncParameterClient
    from support.ros_harness import NodeProcess, RosClient
    dump = tmp_path / 'dump.yaml'
    dump.write_text(dump_of(client).replace('/qeelgs:', '/qeelgs_from_dump:', 1))
    process = NodeProcess(str(dump), ros_args=['-r', '__node:=qeelgs_from_dump'])
    try:
        with RosClient('test_dump_start_client', target='/qeelgs_from_dump') as other:
            assert other.wait_ready(), process.stderr()
            assert_serves(other, Solver(load_model(DRONE)))
            assert model_parameters(other) == model_parameters(client)
            # The same dump again ([] stays [], never null), and it loads into the new node.
            assert dump_of(other, '/qeelgs_from_dump') == dump.read_text()
            results = wait_future(AsyncParameterClient(other.node, '/qeelgs_from_dump')
                                  .load_parameter_file(str(dump))).results
            assert results and all(result.successful for result in results), [
                result.reason for result in results if not result.successful]
            assert model_parameters(other) == model_parameters(client)
        assert process.stop() == 0, process.stderr()
    finally:
        process.cleanup()
