"""
The ExecutePlan action: the command stream, feedback, cancel, preemption, signals mid-plan.

The drone model plans 10 steps of 0.1 s; longer goals ask for a longer
horizon.  Nothing here asserts a duration: the tests count messages and look at
goal states.
"""

import signal

from action_msgs.msg import GoalStatus
import numpy as np
import pytest
from qeelgs_interfaces.action import ExecutePlan, Validate
from qeelgs_interfaces.msg import ControlTrajectory
from qeelgs_interfaces.srv import ComputeMinEnergy, PlanTrajectory
from qeelgs_ros.engine import Solver
from qeelgs_ros.params import load_model
from qeelgs_ros.validation import validate_quick
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64MultiArray
from support.command_fence import before_fence, command_stream, fence_command, prime
from support.ros_harness import Collector, DRONE, NodeProcess, RosClient, TIMEOUT, wait_future

pytestmark = pytest.mark.ros

LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
COMMANDS = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)

FIRST = fence_command(DRONE)


@pytest.fixture
def commands(client):
    collector = client.collect(Float64MultiArray, '/qeelgs/control_command', COMMANDS)
    assert collector.wait_matched()
    prime(client, [command_stream(collector, FIRST)])  # the writer reaches it before a goal
    yield collector
    client.drop(collector)


class Feedback:
    """Feedback messages of one goal."""

    def __init__(self):
        self.collector = Collector()

    def __call__(self, msg):
        self.collector(msg.feedback)

    @property
    def messages(self):
        return self.collector.snapshot()


def result_of(client, handle, timeout=30.0):
    response = client.result(handle, timeout)
    return response.status, response.result


def test_execute_plan_streams_the_engine_plan(client, commands):
    trajectories = client.collect(ControlTrajectory, '/qeelgs/control_trajectory', LATCHED)
    feedback = Feedback()
    handle = client.send_goal(ExecutePlan, 'execute_plan', ExecutePlan.Goal(p1=0.9, p0=0.7),
                              feedback=feedback)
    status, result = result_of(client, handle)
    plan = Solver(load_model(DRONE)).plan(p1=0.9, p0=0.7)
    assert status == GoalStatus.STATUS_SUCCEEDED, result.message
    assert result.success and result.steps_published == plan.steps == 10
    assert commands.wait_count(11)  # the plan, then the final command (zeros)
    rows = np.array([list(m.data) for m in commands.snapshot()])
    assert np.array_equal(rows[:-1], plan.u) and not rows[-1].any()
    assert commands.messages[0].layout.dim[0].label == 'u'
    assert feedback.collector.wait_count(10)
    steps = [f.step for f in feedback.messages]
    assert steps == list(range(10))
    assert [f.time_from_start for f in feedback.messages] == [k * 0.1 for k in range(10)]
    assert np.array_equal(np.array([list(f.command) for f in feedback.messages]), plan.u)
    # The closed-loop fields of the feedback are empty in the open-loop modes.
    assert all(np.isnan(f.y) and np.isnan(f.success_probability) and f.estimate == ''
               and len(f.state) == 0 for f in feedback.messages)
    assert result.estimates_predicted == result.estimates_stale == 0
    assert trajectories.wait_for(lambda ms: any(m.p0 == plan.p0 for m in ms))
    latched = [m for m in trajectories.snapshot() if m.p0 == plan.p0][-1]
    assert np.array_equal(np.asarray(latched.u), plan.u.ravel())
    client.drop(trajectories)


def test_cancel_stops_within_one_step(client, commands):
    feedback = Feedback()
    handle = client.send_goal(ExecutePlan, 'execute_plan',
                              ExecutePlan.Goal(p1=0.9, horizon=5.0), feedback=feedback)
    assert feedback.collector.wait_count(3)
    published_before_cancel = len(feedback.messages)
    cancel = client.cancel(handle)
    assert len(cancel.goals_canceling) == 1
    status, result = result_of(client, handle)
    assert status == GoalStatus.STATUS_CANCELED
    assert not result.success and 'canceled after' in result.message
    assert published_before_cancel <= result.steps_published <= published_before_cancel + 1
    assert result.steps_published < 50
    count = result.steps_published + 1  # and the final command
    assert commands.wait_count(count)
    # Nothing more may come: everything before the fence is what the cancelled goal sent.
    [sent] = before_fence(client, [command_stream(commands, FIRST)])
    assert len(sent) == count


def test_queries_are_answered_while_a_plan_runs(client):
    feedback = Feedback()
    handle = client.send_goal(ExecutePlan, 'execute_plan',
                              ExecutePlan.Goal(p1=0.9, horizon=5.0), feedback=feedback)
    assert feedback.collector.wait_count(1)
    solver = Solver(load_model(DRONE))
    for p1 in (0.6, 0.7, 0.8, 0.9, 0.99):
        response = client.call(ComputeMinEnergy, 'compute_min_energy',
                               ComputeMinEnergy.Request(p1=p1))
        assert response.success and response.e_min == solver.min_energy(p1=p1).e_min
    assert len(feedback.messages) < 50  # still streaming
    client.cancel(handle)
    status, _ = result_of(client, handle)
    assert status == GoalStatus.STATUS_CANCELED


def test_a_new_goal_preempts_the_running_plan(client):
    first_feedback = Feedback()
    first = client.send_goal(ExecutePlan, 'execute_plan',
                             ExecutePlan.Goal(p1=0.9, horizon=5.0), feedback=first_feedback)
    assert first_feedback.collector.wait_count(2)
    second = client.send_goal(ExecutePlan, 'execute_plan',
                              ExecutePlan.Goal(p1=0.8, horizon=0.3))
    status, result = result_of(client, first)
    assert status == GoalStatus.STATUS_ABORTED
    assert 'preempted by a newer goal' in result.message
    assert result.steps_published < 50
    status, result = result_of(client, second)
    assert status == GoalStatus.STATUS_SUCCEEDED and result.steps_published == 3


def send_goal_response(client, action_type, name, goal):
    """Send a goal and return its goal handle, accepted or not."""
    action = client.action(action_type, name)
    assert action.wait_for_server(timeout_sec=TIMEOUT)
    return wait_future(action.send_goal_async(goal))


@pytest.mark.parametrize('goal, words', [
    ({'p1': 1.5}, 'strictly between 0 and 1'),
    ({'p1': 0.9, 'w': [1.0]}, 'w: expected 2 numbers, got 1'),
    ({'p1': 0.9, 'sample_time': 1e-7}, 'max_plan_steps'),
    ({'p1': 0.9, 'mode': 'bang-bang'}, 'mode'),
    ({'p1': 0.9, 'sample_time': 0.3}, 'sample_time: horizon 1.0 is not'),
    ({'p1': 0.9, 'horizon': 1.05}, 'horizon'),
    ({}, 'give the target probability'),
], ids=['p1', 'w', 'too-many-steps', 'mode', 'sample-time', 'horizon', 'no-target'])
def test_bad_goal_is_rejected_with_the_reason(node, client, goal, words):
    handle = send_goal_response(client, ExecutePlan, 'execute_plan', ExecutePlan.Goal(**goal))
    assert not handle.accepted
    assert 'execute_plan: goal rejected: ' in node.stderr()
    assert words in node.stderr()
    # The engine refuses the same request in PlanTrajectory with the same words.
    response = client.call(PlanTrajectory, 'plan_trajectory', PlanTrajectory.Request(**goal))
    assert not response.success and words in response.message


@pytest.mark.parametrize('goal, words', [
    ({'p1': 0.9, 'mode': 'feedback', 'sample_time': 0.3}, 'sample_time: horizon 1.0 is not'),
    ({'p1': 1.5, 'mode': 'feedback_discrete'}, 'p1: must lie strictly between 0 and 1, got 1.5'),
    ({'p1': 0.9, 'mode': 'feedback', 'sample_time': 1e-7},
     'sample_time: the plan would have 10000000 steps, more than max_plan_steps = 1000000'),
    ({'p1': 0.5, 'mode': 'feedback'}, 'p1: p1 equals p0: there is nothing to control'),
    ({'p1': 0.9, 'mode': 'closed'},
     'mode: must be one of zoh, discrete, feedback, feedback_discrete, got ' + repr('closed')),
], ids=['sample-time', 'p1', 'too-many-steps', 'p1-is-p0', 'mode'])
def test_bad_feedback_goal_is_rejected_with_the_reason(node, client, goal, words):
    handle = send_goal_response(client, ExecutePlan, 'execute_plan', ExecutePlan.Goal(**goal))
    assert not handle.accepted
    assert f'execute_plan: goal rejected: {words}' in node.stderr()


def test_execute_publish_trajectory_can_be_switched_off(client):
    assert client.set_parameters_atomically({'execute_publish_trajectory': False}).successful
    try:
        handle = client.send_goal(ExecutePlan, 'execute_plan',
                                  ExecutePlan.Goal(p1=0.61, horizon=0.2))
        status, _ = result_of(client, handle)
        assert status == GoalStatus.STATUS_SUCCEEDED
        trajectories = client.collect(ControlTrajectory, '/qeelgs/control_trajectory', LATCHED)
        trajectories.wait_count(1, timeout=1.0)
        assert all(m.p1 != 0.61 for m in trajectories.snapshot())
        client.drop(trajectories)
    finally:
        assert client.set_parameters_atomically({'execute_publish_trajectory': True}).successful


def test_validate_equals_the_engine(client):
    feedback = Feedback()
    handle = client.send_goal(Validate, 'validate', Validate.Goal(p1=0.9, paths=20000, seed=3),
                              feedback=feedback)
    status, result = result_of(client, handle, timeout=120.0)
    assert status == GoalStatus.STATUS_SUCCEEDED, result.message
    expected = validate_quick(Solver(load_model(DRONE)), p1=0.9, paths=20000, seed=3)
    assert result.success and result.passed == expected.passed
    for name, value in expected.to_dict().items():
        got = getattr(result, name)
        assert (list(got) if isinstance(value, list) else got) == value, name
    # The last feedback (fraction 1) may arrive after the result: another topic.
    assert feedback.collector.wait_for(lambda ms: ms and ms[-1].fraction_done == 1.0)
    fractions = [f.fraction_done for f in feedback.messages]
    assert fractions == sorted(fractions) and fractions[-1] == 1.0


def test_validate_cancel(client):
    feedback = Feedback()
    handle = client.send_goal(Validate, 'validate', Validate.Goal(p1=0.9, paths=50_000_000),
                              feedback=feedback)
    assert feedback.collector.wait_count(1, timeout=60.0)
    client.cancel(handle)
    status, result = result_of(client, handle, timeout=60.0)
    assert status == GoalStatus.STATUS_CANCELED
    assert not result.success and result.message == 'canceled'


@pytest.mark.parametrize('goal, words', [
    ({}, 'give the target probability'),
    ({'p1': 0.9, 'paths': 10 ** 11}, 'paths'),
    ({'p1': 1.2}, 'strictly between 0 and 1'),
], ids=['no-target', 'too-many-paths', 'p1'])
def test_bad_validate_goal_is_rejected(node, client, goal, words):
    handle = send_goal_response(client, Validate, 'validate', Validate.Goal(**goal))
    assert not handle.accepted
    assert 'validate: goal rejected: ' in node.stderr() and words in node.stderr()


def test_node_state_after_the_goals(node, client):
    assert node.alive
    assert 'Traceback' not in node.stderr()


@pytest.mark.parametrize('signals', [(signal.SIGINT,), (signal.SIGTERM,),
                                     (signal.SIGINT, signal.SIGINT),
                                     (signal.SIGINT, signal.SIGTERM)],
                         ids=['SIGINT', 'SIGTERM', 'SIGINT-SIGINT', 'SIGINT-SIGTERM'])
def test_signal_mid_plan_shuts_down_cleanly_and_ends_the_goal(ros, tmp_path, signals):
    params = tmp_path / 'any_name.yaml'
    params.write_text(open(DRONE).read().replace('qeelgs:', '/**:', 1))
    label = '_'.join(sig.name.lower() for sig in signals)
    namespace = f'/signal_{label}'
    process = NodeProcess(str(params), ros_args=['-r', f'__ns:={namespace}'])
    try:
        with RosClient(f'test_{label}_client', target=f'{namespace}/qeelgs') as other:
            assert other.wait_ready(), process.stderr()
            feedback = Feedback()
            handle = other.send_goal(ExecutePlan, 'execute_plan',
                                     ExecutePlan.Goal(p1=0.9, horizon=10.0), feedback=feedback)
            result = handle.get_result_async()  # pending before the signal
            assert feedback.collector.wait_count(2)
            for sig in signals:
                process.process.send_signal(sig)
            code = process.wait()
            response = wait_future(result)
        stderr = process.stderr()
        assert code == 0, stderr
        assert response.status == GoalStatus.STATUS_ABORTED
        assert not response.result.success
        assert 'node shutting down' in response.result.message
        assert response.result.steps_published < 100
        for word in ('terminate called', 'Traceback', 'KeyboardInterrupt'):
            assert word not in stderr
    finally:
        process.cleanup()
