"""
One parameter file, two readers: the command line's and the node's (rcl, ``--params-file``).

Each shipped ``config/*.yaml`` and a file of odd numbers (``1e-3``, ``.5``,
``1.``, ``-0``) is read by :func:`load_parameter_file` and by a real node
subprocess; every parameter of the table must have the same value, and the
models built from both must be equal.  A file without ``horizon`` is refused
by both with the same message.
"""

import glob
import os
import subprocess
import sys

import numpy as np
import pytest
from qeelgs_interfaces.srv import PlanTrajectory
from qeelgs_ros.params.model_parameters import model_from_parameters
from qeelgs_ros.params.parameter_file import load_parameter_file
from qeelgs_ros.params.table import PARAMETERS, segment_parameters
from support.paths import ROOT
from support.ros_harness import node_command, NodeProcess, ros_env, RosClient

pytestmark = pytest.mark.ros

#: Numbers as YAML 1.2 reads them, in lists mixing integers and doubles.
ODD_NUMBERS_FILE = os.path.join(os.path.join(ROOT, 'test', 'params'), 'odd_numbers.yaml')
with open(ODD_NUMBERS_FILE, encoding='utf-8') as _stream:
    ODD_NUMBERS = _stream.read()

#: The words of qeelgs plan for the same request (test/params/test_model_parameters.py).
TOO_MANY = 'sample_time: the plan would have 10000 steps, more than max_plan_steps = 5000'
CONFIGS = sorted(glob.glob(os.path.join(ROOT, 'config', '*.yaml')))


def _expected(spec, flat):
    """Return the value the node must hold for ``spec`` given the file's flat parameters."""
    if spec.name not in flat:
        return spec.default
    value = flat[spec.name]
    if spec.kind == 'double':
        return float(value)
    if spec.kind == 'double_array':
        return [float(x) for x in np.asarray(value, dtype=float).ravel()]
    return value


@pytest.mark.parametrize('name', [os.path.basename(path) for path in CONFIGS] + ['odd'])
def test_the_node_reads_what_the_command_line_reads(ros, name):
    path = ODD_NUMBERS_FILE if name == 'odd' else os.path.join(ROOT, 'config', name)
    flat = load_parameter_file(path)
    # A schedule's segment fields too: the node declares them for the file's segment names.
    specs = list(PARAMETERS) + [spec for segment in flat.get('system.segments') or []
                                for spec in segment_parameters(segment)]
    process = NodeProcess(path)
    try:
        with RosClient('test_agreement_client') as client:
            assert client.wait_answering(), process.stderr()
            names = [spec.name for spec in specs]
            held = client.get_parameters(names)
            if name == 'odd':
                # The file's max_plan_steps = 5000 limits the node as it limits qeelgs plan.
                plan = client.call(PlanTrajectory, 'plan_trajectory',
                                   PlanTrajectory.Request(p1=0.9, sample_time=1e-4))
                assert not plan.success and plan.message == TOO_MANY
    finally:
        code = process.stop()
        stderr = process.stderr()
        process.cleanup()
    assert code == 0, stderr
    for spec in specs:
        assert held[spec.name][1] == _expected(spec, flat), spec.name
    offline = model_from_parameters(flat)
    online = model_from_parameters({name: value for name, (_, value) in held.items()})
    for field in ('A', 'B', 'Sigma', 'w', 'x0'):
        assert np.array_equal(getattr(offline, field), getattr(online, field)), field
    assert offline.schedule == online.schedule
    assert (offline.horizon, offline.sample_time, offline.threshold) == (
        online.horizon, online.sample_time, online.threshold)


def test_a_missing_horizon_is_refused_by_both_with_the_same_message(tmp_path):
    path = tmp_path / 'no_horizon.yaml'
    path.write_text(ODD_NUMBERS.replace('    horizon: 1\n', ''))
    node = subprocess.run(node_command() + ['--ros-args', '--params-file', str(path)],
                          capture_output=True, text=True, env=ros_env(), timeout=120)
    cli = subprocess.run([sys.executable, '-m', 'qeelgs_ros.cli.main', 'energy', '--params',
                          str(path), '--p1', '0.9'], capture_output=True, text=True, timeout=120)
    assert node.returncode == 2 and cli.returncode == 2, (node.stderr, cli.stderr)
    node_lines = [line for line in node.stderr.splitlines()
                  if line.startswith('qeelgs_node: error: ')]
    assert node_lines == ['qeelgs_node: error: horizon: is required'], node.stderr
    assert cli.stderr == 'qeelgs energy: error: horizon: is required\n'
