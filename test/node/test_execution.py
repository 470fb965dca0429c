"""
The end of every execution: one final command per ``final_command``, for every way a goal ends.

The node runs on the drone model (10 steps of 0.1 s; longer goals ask for a
longer horizon).  Each test collects ``~/control_command`` from before the
goal starts, so the last message of a goal is its final command.  Nothing
here asserts a duration.
"""

import signal

from action_msgs.msg import GoalStatus
import numpy as np
import pytest
from qeelgs_interfaces.action import ExecutePlan
from qeelgs_ros.engine import Solver
from qeelgs_ros.params import load_model
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64MultiArray
from support.command_fence import before_fence, command_stream, fence_command, prime
from support.ros_harness import Collector, DRONE, NodeProcess, RosClient, TIMEOUT, wait_future

pytestmark = pytest.mark.ros

COMMANDS = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
LONG = ExecutePlan.Goal(p1=0.9, horizon=10.0)
FIRST = fence_command(DRONE)


@pytest.fixture
def commands(client):
    collector = client.collect(Float64MultiArray, '/qeelgs/control_command', COMMANDS)
    assert collector.wait_matched()
    prime(client, [command_stream(collector, FIRST)])
    yield collector
    client.drop(collector)


def rows(messages):
    return np.array([list(m.data) for m in messages])


def feedback_collector():
    collector = Collector()
    return collector, lambda msg: collector(msg.feedback)


def settle(client, collector, count):
    """Wait for ``count`` messages; return every message the finished goals sent."""
    assert collector.wait_count(count)
    [sent] = before_fence(client, [command_stream(collector, FIRST)])
    return rows(sent)


def test_success_ends_with_one_zero_command(client, commands):
    handle = client.send_goal(ExecutePlan, 'execute_plan', ExecutePlan.Goal(p1=0.9, p0=0.7))
    response = client.result(handle)
    result = response.result
    plan = Solver(load_model(DRONE)).plan(p1=0.9, p0=0.7)
    assert response.status == GoalStatus.STATUS_SUCCEEDED, result.message
    assert result.steps_published == plan.steps and result.final_command == 'zero'
    sent = settle(client, commands, plan.steps + 1)
    assert len(sent) == plan.steps + 1
    assert np.array_equal(sent[:-1], plan.u)
    assert np.array_equal(sent[-1], np.zeros(plan.input_dim))
    assert result.steps_skipped == 0 and result.steps_clipped == 0
    assert result.planned_shift == result.expected_shift == plan.shift


def test_cancel_ends_with_one_zero_command(client, commands):
    feedback, callback = feedback_collector()
    handle = client.send_goal(ExecutePlan, 'execute_plan', LONG, feedback=callback)
    assert feedback.wait_count(3)
    client.cancel(handle)
    response = client.result(handle)
    assert response.status == GoalStatus.STATUS_CANCELED
    result = response.result
    sent = settle(client, commands, result.steps_published + 1)
    assert len(sent) == result.steps_published + 1 and result.final_command == 'zero'
    assert np.array_equal(sent[-1], [0.0]) and np.all(sent[:-1] != 0.0)


def test_preemption_ends_the_old_plan_with_a_zero_before_the_new_one(client, commands):
    feedback, callback = feedback_collector()
    old = client.send_goal(ExecutePlan, 'execute_plan', LONG, feedback=callback)
    assert feedback.wait_count(3)
    new = client.send_goal(ExecutePlan, 'execute_plan', ExecutePlan.Goal(p1=0.9, p0=0.7))
    old_response, new_response = client.result(old), client.result(new)
    assert old_response.status == GoalStatus.STATUS_ABORTED
    assert 'preempted' in old_response.result.message
    assert new_response.status == GoalStatus.STATUS_SUCCEEDED
    first = old_response.result.steps_published
    plan = Solver(load_model(DRONE)).plan(p1=0.9, p0=0.7)
    sent = settle(client, commands, first + 1 + plan.steps + 1)
    assert len(sent) == first + 1 + plan.steps + 1
    assert np.array_equal(sent[first], [0.0])  # the old plan's end
    assert np.array_equal(sent[first + 1:-1], plan.u)
    assert np.array_equal(sent[-1], [0.0])  # the new plan's end


def test_a_goal_refused_before_streaming_sends_nothing(client, commands):
    action = client.action(ExecutePlan, 'execute_plan')
    assert action.wait_for_server(timeout_sec=60.0)
    handle = wait_future(action.send_goal_async(ExecutePlan.Goal(p1=1.5)), 60.0)
    assert not handle.accepted  # refused at goal time: no plan, no final command
    assert not commands.wait_count(1, timeout=1.0)
    assert commands.snapshot() == []


def test_final_command_is_refused_unless_a_known_word(client):
    results = client.set_parameters({'final_command': 'brake'})
    assert not results[0].successful
    assert results[0].reason.startswith('final_command: must be one of zero, hold, none')


@pytest.mark.parametrize('word', ['hold', 'none'])
def test_hold_repeats_the_last_command_and_none_sends_nothing(client, commands, word):
    assert client.set_parameters({'final_command': word})[0].successful
    try:
        feedback, callback = feedback_collector()
        handle = client.send_goal(ExecutePlan, 'execute_plan', LONG, feedback=callback)
        assert feedback.wait_count(3)
        client.cancel(handle)
        result = client.result(handle).result
        extra = 1 if word == 'hold' else 0
        sent = settle(client, commands, result.steps_published + extra)
        assert len(sent) == result.steps_published + extra
        assert result.final_command == word
        if word == 'hold':
            assert np.array_equal(sent[-1], sent[-2])
    finally:
        assert client.set_parameters({'final_command': 'zero'})[0].successful


# rclpy's own signal handlers shut the context down before `main` can stop the goals, so
# the final command cannot be published; `main` must stop the plans first.
@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM], ids=['SIGINT', 'SIGTERM'])
def test_a_signal_mid_plan_ends_with_one_zero_command(ros, tmp_path, sig):
    params = tmp_path / 'any_name.yaml'
    params.write_text(open(DRONE).read().replace('qeelgs:', '/**:', 1))
    namespace = f'/final_{sig.name.lower()}'
    process = NodeProcess(str(params), ros_args=['-r', f'__ns:={namespace}'])
    try:
        with RosClient(f'test_final_{sig.name.lower()}', target=f'{namespace}/qeelgs') as other:
            assert other.wait_ready(), process.stderr()
            stream = other.collect(Float64MultiArray, f'{namespace}/qeelgs/control_command',
                                   COMMANDS)
            assert stream.wait_matched()
            prime(other, [command_stream(stream, FIRST)])
            feedback, callback = feedback_collector()
            other.send_goal(ExecutePlan, 'execute_plan', LONG, feedback=callback)
            assert feedback.wait_count(3)
            code = process.stop(sig)
            count = len(feedback.snapshot())
            assert stream.wait_for(lambda ms: len(ms) >= count + 1 and not any(ms[-1].data),
                                   TIMEOUT), rows(stream.snapshot())[-3:]
            sent = rows(stream.snapshot())
        stderr = process.stderr()
        assert code == 0, stderr
        assert 'Traceback' not in stderr
        assert np.array_equal(sent[-1], [0.0]) and np.all(sent[:-1] != 0.0)
    finally:
        process.cleanup()
