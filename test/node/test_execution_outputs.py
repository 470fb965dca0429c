"""
ros2_control outputs, limits and the deadline policy of ``~/execute_plan``, over real topics.

The node runs on the planar base (m = 2 inputs) with ``joints`` set, so
``~/joint_trajectory`` carries every plan, and both outputs remapped onto
the controllers' topics as ``docs/ros2_control.md`` does it
(``/arm_controller/joint_trajectory``, ``/effort_controller/commands``).
The two controllers are stood in for by subscriptions made exactly as theirs
are in ros2_controllers (``joint_trajectory_controller`` and
``forward_command_controller`` both subscribe with
``rclcpp::SystemDefaultsQoS()``): the topic name, the type, the QoS, and the
checks each controller makes before using a message (joint names, one value
per joint in every field given, strictly increasing times; ``data`` length
equal to the number of joints, no NaN).
"""

import subprocess

from action_msgs.msg import GoalStatus
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
import numpy as np
import pytest
from qeelgs_interfaces.action import ExecutePlan
from qeelgs_ros.engine import Solver
from qeelgs_ros.params import load_model
from rclpy.qos import qos_profile_system_default
import scipy.linalg
from std_msgs.msg import Float64MultiArray
from support.command_fence import before_fence, command_stream, fence_command, prime, Stream
from support.isolation import ros_env
from support.ros_harness import node_command, NodeProcess, PLANAR, RosClient, STARTUP_TIMEOUT
from trajectory_msgs.msg import JointTrajectory

pytestmark = pytest.mark.ros

JOINTS = ['base_x_joint', 'base_y_joint']
#: The controllers' topics (docs/ros2_control.md) and the remaps onto them.
TRAJECTORY_TOPIC = '/arm_controller/joint_trajectory'
COMMAND_TOPIC = '/effort_controller/commands'
REMAPS = ['-r', f'~/joint_trajectory:={TRAJECTORY_TOPIC}',
          '-r', f'~/control_command:={COMMAND_TOPIC}']
GOAL = ExecutePlan.Goal(p1=0.9)


@pytest.fixture(scope='module')
def node(ros):
    process = NodeProcess(PLANAR, parameters={'joints': '[' + ', '.join(JOINTS) + ']',
                                              'trajectory_field': 'velocities'},
                          ros_args=REMAPS)
    yield process
    code = process.stop()
    stderr = process.stderr()
    process.cleanup()
    assert code == 0, stderr
    assert 'Traceback' not in stderr


@pytest.fixture(scope='module')
def client(node):
    with RosClient('test_execution_outputs_client') as ros_client:
        assert ros_client.wait_ready(), node.stderr()
        yield ros_client


def plan_of(**kwargs):
    return Solver(load_model(PLANAR)).plan(**kwargs)


FIRST = fence_command(PLANAR)


def fence_streams(trajectory, forward):
    """Return the fence of each controller's topic (a cancelled one: a one-point trajectory)."""
    return [Stream(trajectory, lambda msg: list(msg.points[0].velocities) == FIRST,
                   lambda msg: len(msg.points) == 1),
            command_stream(forward, FIRST)]


def before_a_fence(client, trajectory, forward):
    """Return what each controller got before a fence goal's first message."""
    return before_fence(client, fence_streams(trajectory, forward))


def joint_trajectory_controller_accepts(msg, joints):
    """Check a trajectory as joint_trajectory_controller does before taking it."""
    if list(msg.joint_names) != joints or not msg.points:
        return False
    if any(len(p.effort) for p in msg.points):
        return False  # "Trajectories with effort fields are currently not supported"
    fields = ('positions', 'velocities', 'accelerations')
    if any(len(getattr(p, f)) not in (0, len(joints)) for p in msg.points for f in fields):
        return False  # each field given has one value per joint
    if any(len(getattr(p, f)) != len(getattr(msg.points[0], f))
           for p in msg.points for f in fields):
        return False  # every point gives the same fields
    times = [p.time_from_start.sec + 1e-9 * p.time_from_start.nanosec for p in msg.points]
    return all(later > earlier for earlier, later in zip(times, times[1:]))


def forward_command_controller_accepts(msg, joints):
    """Check a command as forward_command_controller does: one number per joint, no NaN."""
    return len(msg.data) == len(joints) and not np.isnan(msg.data).any()


@pytest.fixture
def controllers(client):
    trajectory = client.collect(JointTrajectory, TRAJECTORY_TOPIC, qos_profile_system_default)
    forward = client.collect(Float64MultiArray, COMMAND_TOPIC, qos_profile_system_default)
    assert trajectory.wait_matched() and forward.wait_matched()
    prime(client, fence_streams(trajectory, forward))
    yield trajectory, forward
    client.drop(trajectory)
    client.drop(forward)


def test_both_controllers_get_the_plan_as_they_expect_it(client, controllers):
    trajectory, forward = controllers
    response = client.result(client.send_goal(ExecutePlan, 'execute_plan', GOAL))
    assert response.status == GoalStatus.STATUS_SUCCEEDED, response.result.message
    plan = plan_of(p1=0.9)
    assert trajectory.wait_count(1) and forward.wait_count(plan.steps + 1)
    [msg], sent = before_a_fence(client, trajectory, forward)
    assert joint_trajectory_controller_accepts(msg, JOINTS)
    assert msg.header.stamp.sec > 0  # the planned start
    assert len(msg.points) == plan.steps + 1  # and the final command at T
    for k, point in enumerate(msg.points):
        nanoseconds = point.time_from_start.sec * 10 ** 9 + point.time_from_start.nanosec
        assert nanoseconds == round(k * plan.sample_time * 1e9)
        assert list(point.positions) == list(point.effort) == list(point.accelerations) == []
    values = np.array([list(p.velocities) for p in msg.points])
    assert np.array_equal(values[:-1], plan.u) and not values[-1].any()
    assert len(sent) == plan.steps + 1
    assert all(forward_command_controller_accepts(m, JOINTS) for m in sent)
    assert np.array_equal(np.array([list(m.data) for m in sent[:-1]]), plan.u)


def test_a_cancel_replaces_the_controllers_trajectory_by_the_final_command(client, controllers):
    trajectory, forward = controllers
    handle = client.send_goal(ExecutePlan, 'execute_plan', ExecutePlan.Goal(p1=0.9, horizon=20.0))
    assert forward.wait_count(3)
    client.cancel(handle)
    assert client.result(handle).status == GoalStatus.STATUS_CANCELED
    assert trajectory.wait_count(2)
    stop = trajectory.snapshot()[-1]
    assert joint_trajectory_controller_accepts(stop, JOINTS)
    assert (stop.header.stamp.sec, stop.header.stamp.nanosec) == (0, 0)  # "now"
    [point] = stop.points
    assert list(point.velocities) == [0.0, 0.0]
    assert (point.time_from_start.sec, point.time_from_start.nanosec) == (0, 0)


def exact_chain(model, dt):
    """Return A_d, B_d from one exponential of the augmented generator (not the engine's)."""
    n, m = model.B.shape
    block = np.zeros((n + m, n + m))
    block[:n, :n], block[:n, n:] = model.A, model.B
    full = scipy.linalg.expm(block * dt)
    return full[:n, :n], full[:n, n:]


def test_max_command_clips_and_reports_the_expected_shift(client, controllers):
    _, forward = controllers
    plan = plan_of(p1=0.9)
    limits = 0.5 * np.abs(plan.u).max(axis=0)
    assert client.set_parameters({'max_command': limits.tolist()})[0].successful
    try:
        response = client.result(client.send_goal(ExecutePlan, 'execute_plan', GOAL))
    finally:
        assert client.set_parameters({'max_command': []})[0].successful
    result = response.result
    assert response.status == GoalStatus.STATUS_SUCCEEDED, result.message
    clipped = np.clip(plan.u, -limits, limits)
    changed = int((clipped != plan.u).any(axis=1).sum())
    assert result.steps_clipped == changed > 0
    assert forward.wait_count(plan.steps + 1)
    sent = np.array([list(m.data) for m in forward.snapshot()])
    assert np.array_equal(sent[:-1], clipped)
    assert np.all(np.abs(sent) <= limits)
    model = load_model(PLANAR)
    A_d, B_d = exact_chain(model, plan.sample_time)
    x = np.zeros(model.state_dim)
    for row in clipped:
        x = A_d @ x + B_d @ row
    assert result.expected_shift == pytest.approx(float(model.w @ x), rel=1e-10)
    assert result.planned_shift == plan.shift
    assert abs(result.expected_shift) < abs(result.planned_shift)


@pytest.mark.parametrize('values, words', [
    ({'max_command': [1.0]}, 'max_command: expected 2 numbers (one per input), got 1'),
    ({'max_command': [1.0, -1.0]}, 'max_command: must be finite and > 0'),
    ({'joints': ['only_one']}, 'joints: expected 2 names (one per input), got 1'),
    ({'trajectory_field': 'jerks'}, 'trajectory_field: must be one of effort, velocities'),
])
def test_bad_execution_parameters_are_refused_with_the_reason(client, values, words):
    [result] = client.set_parameters(values)
    assert not result.successful and result.reason.startswith(words), result.reason


def test_a_late_stream_skips_steps_instead_of_sending_them_late(client, controllers):
    """With a tolerance of 1 ns nearly every step is late: those are skipped, none sent twice."""
    trajectory, forward = controllers
    assert client.set_parameters({'late_tolerance': 1e-9})[0].successful
    try:
        feedback = []
        response = client.result(client.send_goal(
            ExecutePlan, 'execute_plan', ExecutePlan.Goal(p1=0.9, horizon=2.0),
            feedback=lambda msg: feedback.append(msg.feedback)))
    finally:
        assert client.set_parameters({'late_tolerance': 0.0})[0].successful
    result = response.result
    steps = round(2.0 / plan_of(p1=0.9).sample_time)
    assert response.status == GoalStatus.STATUS_SUCCEEDED, result.message
    assert result.steps_skipped > 0
    assert result.steps_published + result.steps_skipped == steps
    assert forward.wait_count(result.steps_published + 1)
    sent_steps = [f.step for f in feedback]
    assert len(sent_steps) == len(set(sent_steps)) == result.steps_published
    assert f'{result.steps_skipped} skipped' in result.message
    skipped_seen = [f.steps_skipped for f in feedback]
    assert skipped_seen == sorted(skipped_seen)
    diagnostics = client.collect(DiagnosticArray, '/diagnostics', 10)
    try:
        assert diagnostics.wait_for(lambda ms: any(_skipped_warning(m) for m in ms))
        status = [s for m in diagnostics.snapshot() for s in m.status if _skipped_warning(m)][-1]
        values = {v.key: v.value for v in status.values}
        assert values['last_plan_skipped'] == str(result.steps_skipped)
        assert values['last_plan_steps'] == str(steps)
    finally:
        client.drop(diagnostics)
    # After the diagnostics check: the fence is an execution of its own.
    _, sent = before_a_fence(client, trajectory, forward)
    assert len(sent) == result.steps_published + 1


def _skipped_warning(msg):
    return any(s.level == DiagnosticStatus.WARN and 'skipped' in s.message for s in msg.status)


def test_a_bad_execution_parameter_stops_the_node_at_start_up(ros):
    process = subprocess.run(
        node_command() + ['--ros-args', '--params-file', PLANAR, '-p', 'final_command:=brake'],
        capture_output=True, text=True, env=ros_env(), timeout=STARTUP_TIMEOUT)
    assert process.returncode == 2, process.stderr
    assert ('qeelgs_node: error: final_command: must be one of zero, hold, none, '
            "got 'brake'") in process.stderr
    assert 'Traceback' not in process.stderr
