"""
The node on a schedule of segments: the declared segment fields and the engine's answers.

The node subprocess starts on ``config/vehicle_coast_brake.yaml``; it declares
``system.<segment>.<field>`` for the names of its ``system.segments`` and answers
as the engine's :class:`Solver` on the same file, bit for bit.  A start-up file
whose schedule is invalid stops the node with exit code 2 and the reason.
"""

import math
import os
import subprocess

import pytest
from qeelgs_interfaces.srv import ComputeMinEnergy, ComputeSnr, PlanTrajectory
from qeelgs_ros.engine import Solver
from qeelgs_ros.engine.results import FEEDBACK_ABSENT
from qeelgs_ros.params import load_model
from qeelgs_ros.params.table import SEGMENT_PARAMETERS
from rcl_interfaces.msg import ParameterType
from support.paths import CONFIG
from support.ros_harness import node_command, ros_env

pytestmark = pytest.mark.ros

NODE_CONFIG = os.path.join(CONFIG, 'vehicle_coast_brake.yaml')
FIELDS = [spec.name.rsplit('.', 1)[1] for spec in SEGMENT_PARAMETERS]


@pytest.fixture(scope='module')
def solver():
    """Return the engine's Solver of the start-up file."""
    return Solver(load_model(NODE_CONFIG))


def test_the_segment_fields_of_the_file_are_declared(client):
    names = [f'system.{segment}.{field}' for segment in ('coast', 'brake') for field in FIELDS]
    descriptors = client.describe_parameters(names + ['system.segments'])
    assert set(descriptors) == set(names) | {'system.segments'}
    for name in names:
        assert descriptors[name].description and descriptors[name].dynamic_typing, name
    values = client.get_parameters(['system.segments', 'system.brake.duration', 'system.brake.B',
                                    'system.brake.R', 'system.A'])
    assert values['system.segments'] == (ParameterType.PARAMETER_STRING_ARRAY,
                                         ['coast', 'brake'])
    assert values['system.brake.duration'] == (ParameterType.PARAMETER_DOUBLE, 1.5)
    assert values['system.brake.B'] == (ParameterType.PARAMETER_DOUBLE_ARRAY, [0.0, 0.6])
    assert values['system.brake.R'] == (ParameterType.PARAMETER_DOUBLE_ARRAY, [])
    assert values['system.A'] == (ParameterType.PARAMETER_DOUBLE_ARRAY, [])


def test_answers_are_the_engines_bit_for_bit(client, solver):
    for kwargs in ({'p1': 0.9}, {'p1': 0.8, 'p0': 0.3}, {'p1': 0.9, 'horizon': 1.7}):
        response = client.call(ComputeMinEnergy, 'compute_min_energy',
                               ComputeMinEnergy.Request(**kwargs))
        assert response.success, response.message
        expected = solver.min_energy(**kwargs)
        for name in ('e_min', 'r2', 'p0', 'q0', 'beta', 'z_gap', 'shift', 'horizon', 'e_min_zoh',
                     'e_min_discrete', 'w_wc_w', 'w_v_w'):
            assert getattr(response, name) == getattr(expected, name), (kwargs, name)
    response = client.call(ComputeSnr, 'compute_snr', ComputeSnr.Request())
    assert response.success and response.r2 == solver.snr().r2
    response = client.call(PlanTrajectory, 'plan_trajectory', PlanTrajectory.Request(p1=0.9))
    assert response.success, response.message
    plan = solver.plan(p1=0.9)
    assert list(response.trajectory.u) == plan.u.ravel().tolist()
    assert response.trajectory.energy == plan.energy


def test_the_closed_loop_is_absent_with_the_reason(client, solver):
    response = client.call(ComputeMinEnergy, 'compute_min_energy',
                           ComputeMinEnergy.Request(p1=0.9, feedback=True))
    assert response.success
    assert response.e_min == solver.min_energy(p1=0.9).e_min
    assert response.message.startswith(f'{FEEDBACK_ABSENT}: system.segments: the closed loop '
                                       'of a schedule of 2 segments')
    assert math.isnan(response.e_min_feedback)


def test_a_horizon_beyond_the_schedule_is_refused(client):
    response = client.call(ComputeSnr, 'compute_snr', ComputeSnr.Request(horizon=3.0))
    assert not response.success
    assert response.message.startswith('horizon: 3.0 is outside (0, 2.5]')


def test_an_invalid_schedule_stops_the_node_with_the_reason(tmp_path):
    text = open(NODE_CONFIG).read().replace('segments: [coast, brake]', 'segments: [coast, A]')
    text = text.replace('qeelgs:\n', '/**:\n', 1)
    path = tmp_path / 'reserved.yaml'
    path.write_text(text)
    process = subprocess.run(
        node_command() + ['--ros-args', '--params-file', str(path), '-r',
                          '__node:=qeelgs_bad_schedule'],
        capture_output=True, text=True, env=ros_env(), timeout=120)
    assert process.returncode == 2, process.stderr
    lines = [line for line in process.stderr.splitlines()
             if line.startswith('qeelgs_node: error: ')]
    assert lines == ["qeelgs_node: error: system.segments: segment name 'A' is reserved for a "
                     'field of system (A, B, R, Sigma, duration, segments, state_dim)'], (
        process.stderr)
