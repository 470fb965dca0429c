"""
The closed loop over topics: ``qeelgs_plant`` + ``qeelgs_node`` + ``ExecutePlan(mode='feedback')``.

The node and the plant run as subprocesses on one parameter file (the drone,
a random initial state, 10 steps of 0.5 s; ``late_tolerance`` large, so no
step is skipped on a loaded machine).  Every command the node streamed must
be ``policy.command(k, x)`` of a Solver built here from the same file,
applied to the state the node reports for that step, bit for bit; that state
must be one the plant published (measured) or the exact ZOH prediction from
the previous step (predicted).  The service answers (``~/compute_tradeoff``,
the closed-loop figures of ``~/compute_min_energy``) must equal the engine's.
"""

import time

from action_msgs.msg import GoalStatus
from diagnostic_msgs.msg import DiagnosticStatus
import numpy as np
import pytest
from qeelgs_interfaces.action import ExecutePlan
from qeelgs_interfaces.msg import StateEstimate
from qeelgs_interfaces.srv import ComputeMinEnergy, ComputeTradeoff
from qeelgs_ros.engine import Solver
from qeelgs_ros.node import conversions
from qeelgs_ros.node.plant_node import PLANT_QOS
from qeelgs_ros.node.state_estimate import ESTIMATE_KINDS
from qeelgs_ros.params import load_model
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64MultiArray
from support.ros_harness import NodeProcess, RosClient, serve, STARTUP_TIMEOUT, TIMEOUT
# The plant subprocess of the plant's own tests (the same folder).
from test_plant_node import LOOP_PARAMETERS as PLANT_LOOP, PlantProcess as Plant
import yaml

pytestmark = pytest.mark.ros

SEED = 5
P1 = 0.9
COMMANDS = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
#: Node and plant parameters of every node in every namespace (``/**``): the plant tests' drone
#: (a random initial state, 10 steps of 0.5 s), no step skipped, a state_timeout of 2.5 steps.
LOOP_PARAMETERS = dict(PLANT_LOOP, late_tolerance=3600.0, state_timeout=1.25)
#: Wait for a goal's result: its policy is computed first (seconds on a loaded machine).
GOAL_TIMEOUT = STARTUP_TIMEOUT + LOOP_PARAMETERS['horizon']


@pytest.fixture(scope='module')
def loop_file(tmp_path_factory):
    path = tmp_path_factory.mktemp('feedback') / 'loop.yaml'
    path.write_text(yaml.safe_dump({'/**': {'ros__parameters': LOOP_PARAMETERS}}))
    return str(path)


@pytest.fixture(scope='module')
def model(loop_file):
    return load_model(loop_file)


@pytest.fixture(scope='module')
def node(ros, loop_file):
    yield from serve(loop_file)


def chain_of(solver):
    """Return the ZOH chain of the configured sample time (the node's predictor's)."""
    model = solver.model
    return solver.cache.sampled(model.horizon, model.sample_time).chain


def wait_energy_p0(client, expected, timeout=TIMEOUT):
    """Ask ComputeMinEnergy until its p0 is ``expected`` (the state has arrived); return it."""
    deadline = time.monotonic() + timeout
    while True:
        response = client.call(ComputeMinEnergy, 'compute_min_energy',
                               ComputeMinEnergy.Request(p1=P1))
        assert response.success, response.message
        if response.p0 == expected or time.monotonic() > deadline:
            return response.p0


def run_goal(client, goal, on_feedback=None):
    """Run an ExecutePlan goal; return (status, result, feedback messages)."""
    feedback = []

    def take(msg):
        feedback.append(msg.feedback)
        if on_feedback is not None:
            on_feedback(msg.feedback)
    handle = client.send_goal(ExecutePlan, 'execute_plan', goal, feedback=take)
    response = client.result(handle, GOAL_TIMEOUT)
    return response.status, response.result, feedback


def check_states(feedback, policy, chain, measured_states):
    """
    Check every step's command and figures against the policy, and its state.

    A measured state must be in ``measured_states``; a predicted one must be
    ``A_d x + B_d u`` of the previous step's state and command (no step is
    skipped here).  Returns the kinds of the steps.
    """
    kinds = []
    previous = None
    for k, message in enumerate(feedback):
        assert message.step == k and message.estimate in ESTIMATE_KINDS
        state = np.asarray(message.state)
        command = policy.command(k, state)
        assert list(message.command) == command.tolist(), k
        assert message.y == float(policy.statistic_at(k, state)), k
        success, failure = policy.success_probability(k, state)
        assert (message.success_probability, message.failure_probability) == (
            float(success), float(failure)), k
        if message.estimate == 'measured':
            assert tuple(message.state) in measured_states, k
        else:
            x, u = previous
            assert np.array_equal(state, chain.A_d @ x + chain.B_d @ u), k
        previous = (state, np.asarray(message.command))
        kinds.append(message.estimate)
    return kinds


# -- services -------------------------------------------------------------------------------

TRADEOFF_CASES = [
    {'p1': [0.6, 0.8, 0.95], 'p0': 0.5},
    {'q1': [1e-3, 1e-6], 'p0': 0.5},
    {'energy': [0.0, 0.25, 1.0], 'p0': 0.5},
    {'p1': [0.2, 0.7], 'q0': 0.4, 'w': [1.0, 1.0]},
]


@pytest.mark.parametrize('kwargs', TRADEOFF_CASES, ids=str)
def test_tradeoff_equals_the_engine(client, model, kwargs):
    response = client.call(ComputeTradeoff, 'compute_tradeoff',
                           ComputeTradeoff.Request(**kwargs), timeout=STARTUP_TIMEOUT)
    assert response.success and response.message == 'ok', response.message
    offline = Solver(model).tradeoff(**kwargs).to_dict()
    record = conversions.record_from_response('tradeoff', response)
    assert list(record) == list(offline)
    assert record == offline


@pytest.mark.parametrize('kwargs, words', [
    ({'p0': 0.5}, 'p1: give exactly one of the arrays p1, q1 or energy'),
    ({'p1': [0.9], 'energy': [1.0]}, 'p1: give exactly one of the arrays'),
    ({'p1': [0.9, 1.5]}, 'p1: every probability must lie strictly between 0 and 1'),
    ({'energy': [-1.0]}, 'energy: every budget must be >= 0'),
    ({'energy': [0.5] * 100_001}, 'energy: at most 100000 numbers, got 100001'),
    ({'p1': [0.9], 'w': [1.0]}, 'w: expected 2 numbers, got 1'),
], ids=['none', 'two', 'p1', 'energy', 'too-many', 'w'])
def test_bad_tradeoff_request_is_refused_with_the_field(client, kwargs, words):
    response = client.call(ComputeTradeoff, 'compute_tradeoff',
                           ComputeTradeoff.Request(**kwargs), timeout=STARTUP_TIMEOUT)
    assert not response.success and response.message.startswith(words), response.message


@pytest.mark.parametrize('kwargs', [{'p1': P1, 'p0': 0.7}, {'q1': 1e-6, 'p0': 0.5},
                                    {'p1': 0.2, 'p0': 0.6}], ids=str)
def test_energy_feedback_figures_equal_the_engine(client, model, kwargs):
    response = client.call(ComputeMinEnergy, 'compute_min_energy',
                           ComputeMinEnergy.Request(feedback=True, **kwargs),
                           timeout=STARTUP_TIMEOUT)
    assert response.success, response.message
    solver = Solver(model)
    energy = solver.min_energy(**kwargs)
    closed = solver.feedback(**kwargs).result
    for name in conversions.FEEDBACK_FIELDS:
        assert getattr(response, name) == getattr(closed, name), name
    for name in ('e_min', 'e_min_zoh', 'r2', 'rel_error_estimate', 'rel_error_estimate_zoh'):
        assert getattr(response, name) == getattr(energy, name), name
    assert response.sampled_reason == energy.sampled_reason == ''
    assert response.e_min_feedback <= response.e_min_feedback_zoh < response.e_min_zoh
    plain = client.call(ComputeMinEnergy, 'compute_min_energy',
                        ComputeMinEnergy.Request(**kwargs))
    assert plain.success and plain.e_min == response.e_min
    assert all(np.isnan(getattr(plain, name)) for name in conversions.FEEDBACK_FIELDS)


# -- the closed loop --------------------------------------------------------------------------

def test_each_command_is_the_policy_of_the_published_state(client, model, loop_file):
    plant = Plant(loop_file, parameters={'plant.seed': SEED})
    states = client.collect(StateEstimate, '/qeelgs/state', PLANT_QOS)
    statuses = client.collect(DiagnosticStatus, '/qeelgs_plant/status', PLANT_QOS)
    commands = client.collect(Float64MultiArray, '/qeelgs/control_command', COMMANDS)
    try:
        assert states.wait_count(1, STARTUP_TIMEOUT), plant.stderr()
        assert commands.wait_matched()
        x_0 = np.asarray(states.snapshot()[0].mean)
        solver = Solver(model.replace(x0=x_0))
        expected = solver.min_energy(p1=P1).p0
        assert wait_energy_p0(client, expected) == expected  # the node starts from x_0

        status, result, feedback = run_goal(client, ExecutePlan.Goal(p1=P1, mode='feedback'))
        assert status == GoalStatus.STATUS_SUCCEEDED, result.message
        assert result.steps_published == 10 and result.steps_skipped == 0, result.message
        assert plant.wait() == 0, plant.stderr()
        policy = solver.feedback(p1=P1).policy
        published = {tuple(m.mean) for m in states.snapshot()}
        kinds = check_states(feedback, policy, chain_of(solver), published)
        assert kinds[0] == 'measured' and tuple(feedback[0].state) == tuple(x_0)
        assert result.estimates_predicted == sum(kind != 'measured' for kind in kinds)
        assert result.estimates_stale == kinds.count('stale')
        assert np.isnan(result.planned_shift) and result.final_command == 'zero'

        # The stream is the feedback's commands, then the final command (zero) at T; the
        # plant applied nothing else.
        assert commands.wait_count(11)
        streamed = [list(m.data) for m in commands.snapshot()]
        assert streamed == [list(f.command) for f in feedback] + [[0.0]]
        assert statuses.wait_for(lambda ms: any(
            next(kv.value for kv in m.values if kv.key == 'step') == '10' for m in ms))
        applied = [next(kv.value for kv in m.values if kv.key == 'applied')
                   for m in statuses.snapshot()]
        assert {text for text in applied if text} <= {repr(u[0]) for u in streamed}
        assert 'event w^T x >= a at the horizon' in plant.stderr()
    finally:
        for collector in (states, statuses, commands):
            client.drop(collector)
        plant.cleanup()


def test_missing_states_are_predicted_through_the_zoh_chain(client, model):
    publisher = client.node.create_publisher(StateEstimate, '/qeelgs/state', PLANT_QOS)
    first, second = [0.1, -0.2], [0.35, 0.05]
    # The first state is repeated (like an idle plant) until the stream starts; the
    # second is published once, after step 1; then nothing comes.
    repeat = client.node.create_timer(0.1, lambda: publisher.publish(StateEstimate(mean=first)))
    try:
        solver = Solver(model.replace(x0=np.asarray(first)))
        expected = solver.min_energy(p1=P1).p0
        assert wait_energy_p0(client, expected) == expected

        def next_estimates(message):
            if message.step == 0:
                client.node.destroy_timer(repeat)
            if message.step == 1:
                publisher.publish(StateEstimate(mean=second))
        status, result, feedback = run_goal(
            client, ExecutePlan.Goal(p1=P1, mode='feedback_discrete'), next_estimates)
        assert status == GoalStatus.STATUS_SUCCEEDED, result.message
        policy = solver.feedback(p1=P1, mode='discrete').policy
        assert policy.mode == 'discrete'
        kinds = check_states(feedback, policy, chain_of(solver),
                             {tuple(first), tuple(second)})
        assert kinds[0] == 'measured' and list(feedback[0].state) == first
        last = max(k for k, kind in enumerate(kinds) if kind == 'measured')
        assert last >= 2 and list(feedback[last].state) == second, kinds
        # After the last estimate every state is predicted; at step k it is at least
        # (k - last) dt old: stale beyond state_timeout.
        assert 'measured' not in kinds[last + 1:] and last + 1 < len(kinds), kinds
        assert all(kind == 'stale' for kind in kinds[last + 3:]), kinds
        predicted = sum(kind != 'measured' for kind in kinds)
        assert result.estimates_predicted == predicted >= 10 - last - 1
        assert result.estimates_stale == kinds.count('stale') > 0
        assert f'{predicted} states predicted ({result.estimates_stale} stale)' in result.message
    finally:
        client.node.destroy_timer(repeat)
        client.node.destroy_publisher(publisher)


def test_a_feedback_goal_without_a_state_aborts_with_the_reason(ros, loop_file, model):
    namespace = '/feedback_no_state'
    process = NodeProcess(loop_file, ros_args=['-r', f'__ns:={namespace}'])
    try:
        with RosClient('feedback_no_state_client', target=f'{namespace}/qeelgs') as other:
            assert other.wait_ready(), process.stderr()
            status, result, feedback = run_goal(other, ExecutePlan.Goal(p1=P1, mode='feedback'))
            assert status == GoalStatus.STATUS_ABORTED and not result.success
            assert result.message == ('state: no state estimate on ~/state before the first '
                                      'step (a feedback execution starts from one)')
            assert result.steps_published == 0 and result.final_command == '' and not feedback

            # A state older than state_timeout is no start either.
            assert other.set_parameters_atomically({'state_timeout': 1e-6}).successful
            publisher = other.node.create_publisher(
                StateEstimate, f'{namespace}/qeelgs/state', PLANT_QOS)
            deadline = time.monotonic() + TIMEOUT
            while publisher.get_subscription_count() < 1:
                assert time.monotonic() < deadline
                time.sleep(0.01)
            publisher.publish(StateEstimate(mean=[0.5, 0.0]))
            expected = Solver(model.replace(x0=np.array([0.5, 0.0]))).min_energy(p1=P1).p0
            assert wait_energy_p0(other, expected) == expected
            status, result, feedback = run_goal(other, ExecutePlan.Goal(p1=P1, mode='feedback'))
            assert status == GoalStatus.STATUS_ABORTED and result.steps_published == 0
            assert result.message.startswith('state: the newest estimate on ~/state is ')
            assert result.message.endswith('more than state_timeout = 1e-06 s: no state to '
                                           'start from')
        code = process.stop()
        stderr = process.stderr()
    finally:
        process.cleanup()
    assert code == 0, stderr
    assert 'execute_plan: aborted: state: no state estimate' in stderr
    assert 'Traceback' not in stderr
