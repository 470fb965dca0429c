"""
Every claim an interface comment makes about a default is what the node does.

The request and goal fields of ``qeelgs_interfaces/srv|action`` (and the
``ControlTrajectory`` header) state what a field left at 0 or empty means,
after ``0 =`` or ``empty =``.  Each claim is read from the file and checked
against the running node by its meaning: the field left at its default is
answered as the value the comment names, given explicitly (the same numbers
to rounding), or as the refusal or budget it names.  A claim without a check
fails the test.
"""

import math
import os
import re

from action_msgs.msg import GoalStatus
import pytest
from qeelgs_interfaces.action import ExecutePlan, Validate
from qeelgs_interfaces.srv import (ComputeMinEnergy, ComputeProbability, ComputeSnr,
                                   ComputeTradeoff, PlanTrajectory)
from qeelgs_ros.engine import Solver
from qeelgs_ros.params import load_model
from support.paths import ROOT
from support.ros_harness import Collector, DRONE, STARTUP_TIMEOUT, TIMEOUT, wait_future

pytestmark = pytest.mark.ros

INTERFACES = os.path.join(ROOT, 'qeelgs_interfaces')
TYPES = {'ComputeMinEnergy': ComputeMinEnergy, 'ComputeSnr': ComputeSnr,
         'ComputeProbability': ComputeProbability, 'PlanTrajectory': PlanTrajectory,
         'ComputeTradeoff': ComputeTradeoff, 'ExecutePlan': ExecutePlan, 'Validate': Validate}
SERVICES = {'ComputeMinEnergy': 'compute_min_energy', 'ComputeSnr': 'compute_snr',
            'ComputeProbability': 'compute_probability', 'PlanTrajectory': 'plan_trajectory',
            'ComputeTradeoff': 'compute_tradeoff'}
#: A valid request of each interface, the claims vary one field of it.
BASE = {'ComputeMinEnergy': {'p1': 0.9, 'p0': 0.7}, 'ComputeSnr': {},
        'ComputeProbability': {'energy': 1.0}, 'PlanTrajectory': {'p1': 0.9},
        'ComputeTradeoff': {'p1': [0.6, 0.9]},
        'ExecutePlan': {'p1': 0.9, 'horizon': 0.3},
        'Validate': {'p1': 0.9, 'paths': 2000, 'seed': 1}}
_CLAIM = re.compile(r'(?:^|;)\s*(0|empty) = ([^;]+?)\s*$')
MODEL = load_model(DRONE)
BASELINE = Solver(MODEL).min_energy(p1=0.9).p0


def claims():
    """Return ``(interface, field, value word, meaning)`` of every request and goal claim."""
    found = []
    for folder in ('srv', 'action'):
        for name in sorted(os.listdir(os.path.join(INTERFACES, folder))):
            with open(os.path.join(INTERFACES, folder, name), encoding='utf-8') as stream:
                request = stream.read().split('\n---\n')[0]
            for line in request.splitlines():
                if line.startswith('#') or '#' not in line:
                    continue
                declaration, comment = line.split('#', 1)
                match = _CLAIM.search(comment)
                if match:
                    found.append((name.split('.')[0], declaration.split()[1], match.group(1),
                                  match.group(2)))
    return found


CLAIMS = claims()


def plain(value):
    if hasattr(value, 'get_fields_and_field_types'):
        return {name: plain(getattr(value, name)) for name in value.get_fields_and_field_types()
                if name != 'header'}
    if isinstance(value, (list, tuple)) or type(value).__name__ == 'array':
        return [plain(item) for item in value]
    return value


def close(a, b):
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(close(a[key], b[key]) for key in a)
    if isinstance(a, list):
        return len(a) == len(b) and all(close(x, y) for x, y in zip(a, b))
    if isinstance(a, float):
        return (math.isnan(a) and math.isnan(b)) or a == pytest.approx(b, rel=1e-9, abs=1e-12)
    return a == b


class Asker:
    """Send a request or goal; return ``('answer', fields)`` or ``('refused', words)``."""

    def __init__(self, client):
        self.client = client

    def __call__(self, interface, **kwargs):
        kind = TYPES[interface]
        if interface in ('ExecutePlan', 'Validate'):
            return self._goal(interface, kind, kwargs)
        # A first trade-off of a baseline takes seconds (longer on a loaded machine).
        response = self.client.call(kind, SERVICES[interface], kind.Request(**kwargs),
                                    timeout=STARTUP_TIMEOUT)
        if not response.success:
            return 'refused', response.message
        return 'answer', plain(response.trajectory if interface == 'PlanTrajectory' else response)

    def _goal(self, interface, kind, kwargs):
        action = self.client.action(kind, 'execute_plan' if kind is ExecutePlan else 'validate')
        assert action.wait_for_server(timeout_sec=TIMEOUT)
        feedback = Collector()
        handle = wait_future(action.send_goal_async(kind.Goal(**kwargs),
                                                    feedback_callback=feedback))
        if not handle.accepted:
            return 'refused', ''
        response = wait_future(handle.get_result_async(), 120.0)
        assert response.status == GoalStatus.STATUS_SUCCEEDED, response.result.message
        answer = plain(response.result)
        if kind is ExecutePlan:
            assert feedback.wait_count(answer['steps_published'])
            answer['commands'] = [plain(m.feedback.command) for m in feedback.snapshot()]
        return 'answer', answer


@pytest.fixture(scope='module')
def ask(client):
    return Asker(client)


def same_as(ask, interface, field, default, explicit, **others):
    base = dict(BASE[interface], **others)
    left = ask(interface, **dict(base, **{field: default}))
    right = ask(interface, **dict(base, **{field: explicit}))
    assert left[0] == right[0] == 'answer', (left, right)
    assert close(left[1], right[1]), (left[1], right[1])
    return left[1]


def check_not_given(ask, client, interface, field):
    refused = ask(interface, **dict(BASE[interface], p1=0.0, q1=0.0))
    assert refused[0] == 'refused'
    assert interface in ('ExecutePlan', 'Validate') or 'give the target' in refused[1]
    left = ask(interface, **dict(BASE[interface], p1=0.0, q1=0.1))
    right = ask(interface, **dict(BASE[interface], p1=0.9, q1=0.0))
    assert left[0] == right[0] == 'answer' and close(left[1], right[1])


def check_one_array(ask, client, interface, field):
    """Check that an empty array is not given: answered with another one, refused with two."""
    for arrays in ({}, {'p1': [0.9], 'q1': [0.1]}, {'q1': [0.1], 'energy': [1.0]}):
        refused = ask(interface, **arrays)
        assert refused[0] == 'refused' and 'give exactly one of the arrays' in refused[1]
    other = {'q1': [0.1]} if field == 'p1' else {'p1': [0.9]}
    given = {'p1': [0.9], 'q1': [0.1], 'energy': [1.0]}[field]
    assert ask(interface, **dict(other, **{field: []}))[0] == 'answer'
    assert ask(interface, **dict(other, **{field: given}))[0] == 'refused'


def check_from_p1(ask, client, interface, field):
    same_as(ask, interface, 'q1', 0.0, 1.0 - 0.9, p1=0.9)


def check_from_model(ask, client, interface, field):
    same_as(ask, interface, 'p0', 0.0, BASELINE, q0=0.0)


def check_from_p0_or_model(ask, client, interface, field):
    same_as(ask, interface, 'q0', 0.0, 1.0 - 0.7, p0=0.7)
    same_as(ask, interface, 'q0', 0.0, 1.0 - BASELINE, p0=0.0)


def check_configured(value):
    def check(ask, client, interface, field):
        same_as(ask, interface, field, [] if field == 'w' else type(value)(0), value)
    return check


def check_zoh(ask, client, interface, field):
    same_as(ask, interface, 'mode', '', 'zoh')


def check_zero_budget(ask, client, interface, field):
    kind, answer = ask(interface, **dict(BASE[interface], energy=0.0))
    assert kind == 'answer'
    assert answer['p1_max'] == answer['p1_min'] == answer['p0'] == BASELINE


def check_parameter(name, value):
    def check(ask, client, interface, field):
        assert client.set_parameters_atomically({name: value}).successful
        try:
            same_as(ask, interface, field, 0, value)
        finally:
            assert client.set_parameters_atomically(
                {name: {'validate_paths': 200000, 'validate_seed': 0}[name]}).successful
    return check


CHECKS = {
    'not given (q1 is then required)': check_not_given,
    'not given (q1 or energy is then required)': check_one_array,
    'not given (p1 or energy is then required)': check_one_array,
    'not given (p1 or q1 is then required)': check_one_array,
    'from p1': check_from_p1,
    'computed from the model (x0, P0, threshold)': check_from_model,
    'from p0, or computed from the model when p0 = 0': check_from_p0_or_model,
    'the configured event.w': check_configured(list(MODEL.w)),
    'the configured horizon': check_configured(MODEL.horizon),
    'the configured sample_time': check_configured(MODEL.sample_time),
    'zoh': check_zoh,
    'a zero budget (p1_max = p1_min = p0)': check_zero_budget,
    'the validate_paths parameter': check_parameter('validate_paths', 2000),
    'the validate_seed parameter': check_parameter('validate_seed', 1),
}


def test_every_claim_has_a_check():
    assert len(CLAIMS) >= 30
    fields = {(interface, field) for interface, field, _, _ in CLAIMS}
    for interface in TYPES:
        assert (interface, 'horizon') in fields or interface == 'Validate'
    unknown = [claim for claim in CLAIMS if claim[3] not in CHECKS]
    assert not unknown, unknown


@pytest.mark.parametrize('interface, field, word, meaning', CLAIMS,
                         ids=[f'{c[0]}.{c[1]}' for c in CLAIMS])
def test_default_claim_holds_on_the_node(ask, client, interface, field, word, meaning):
    if meaning not in CHECKS:
        pytest.fail(f'{interface}.{field}: no check for the claim {word} = {meaning!r}')
    CHECKS[meaning](ask, client, interface, field)


def test_every_field_has_a_comment():
    files = [os.path.join(INTERFACES, folder, name) for folder in ('msg', 'srv', 'action')
             for name in sorted(os.listdir(os.path.join(INTERFACES, folder)))]
    assert len(files) == 9
    for path in files:
        with open(path, encoding='utf-8') as stream:
            lines = stream.read().splitlines()
        assert lines[0].startswith('# '), path  # what the interface is for
        declarations = [line for line in lines
                        if line.strip() and not line.startswith('#') and line != '---']
        assert declarations, path
        for line in declarations:
            declaration, _, comment = line.partition('#')
            assert len(declaration.split()) == 2 and len(comment.strip()) >= 5, (path, line)


def test_trajectory_header_frame_is_the_frame_id_parameter(client):
    with open(os.path.join(INTERFACES, 'msg', 'ControlTrajectory.msg'), encoding='utf-8') as f:
        assert 'frame_id = the frame_id parameter' in f.read()
    assert client.set_parameters_atomically({'frame_id': 'odom'}).successful
    try:
        response = client.call(PlanTrajectory, 'plan_trajectory', PlanTrajectory.Request(p1=0.9))
        assert response.success and response.trajectory.header.frame_id == 'odom'
    finally:
        assert client.set_parameters_atomically({'frame_id': ''}).successful
