"""
Topics of the node: the latched trajectory, the state estimate, /diagnostics, a restart.

One node subprocess serves the module; the last test restarts it.
"""

import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
import numpy as np
import pytest
from qeelgs_interfaces.msg import ControlTrajectory, StateEstimate
from qeelgs_interfaces.srv import ComputeMinEnergy, PlanTrajectory
from qeelgs_ros.engine import Solver
from qeelgs_ros.node.state_estimate import STATE_QOS
from qeelgs_ros.params import load_model
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from support.ros_harness import DRONE, TIMEOUT

pytestmark = pytest.mark.ros

LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)


def energy(client, **kwargs):
    response = client.call(ComputeMinEnergy, 'compute_min_energy',
                           ComputeMinEnergy.Request(**kwargs))
    assert response.success, response.message
    return response


def wait_until(predicate, timeout=TIMEOUT):
    """Poll ``predicate`` every 20 ms until it holds; return whether it did."""
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.02)
    return True


def publish_until(client, publisher, msg, predicate, attempts=100):
    """Publish ``msg`` (best effort may drop one) until ``predicate()`` holds."""
    for _ in range(attempts):
        publisher.publish(msg)
        if predicate():
            return True
        time.sleep(0.05)
    return False


def test_late_subscriber_receives_the_latched_trajectory(client):
    response = client.call(PlanTrajectory, 'plan_trajectory',
                           PlanTrajectory.Request(p1=0.9, p0=0.7, publish=True))
    assert response.success, response.message
    late = client.collect(ControlTrajectory, '/qeelgs/control_trajectory', LATCHED)
    assert late.wait_count(1)
    received = late.messages[-1]
    assert np.array_equal(np.asarray(received.u), np.asarray(response.trajectory.u))
    assert received.header.stamp == response.trajectory.header.stamp
    assert received.steps == 10 and received.e_min == response.trajectory.e_min
    client.drop(late)


def test_plan_without_publish_does_not_replace_the_latched_trajectory(client):
    published = client.call(PlanTrajectory, 'plan_trajectory',
                            PlanTrajectory.Request(p1=0.8, publish=True)).trajectory
    quiet = client.call(PlanTrajectory, 'plan_trajectory', PlanTrajectory.Request(p1=0.95))
    assert quiet.success
    late = client.collect(ControlTrajectory, '/qeelgs/control_trajectory', LATCHED)
    assert late.wait_count(1)
    assert late.messages[-1].p1 == published.p1 == 0.8
    client.drop(late)


def test_state_estimate_changes_the_baseline(client):
    model = load_model(DRONE)
    publisher = client.node.create_publisher(StateEstimate, '/qeelgs/state', 10)
    try:
        x0 = [0.5, -0.25]
        expected = Solver(model.replace(x0=x0)).min_energy(p1=0.9)
        msg = StateEstimate(mean=x0)
        assert publish_until(client, publisher, msg,
                             lambda: energy(client, p1=0.9).p0 == expected.p0)
        response = energy(client, p1=0.9)
        assert response.e_min == expected.e_min and response.q0 == expected.q0

        P0 = [0.01, 0.0, 0.0, 0.04]
        expected = Solver(model.replace(x0=x0, P0=P0)).min_energy(p1=0.9)
        msg = StateEstimate(mean=x0, covariance=P0)
        assert publish_until(client, publisher, msg,
                             lambda: energy(client, p1=0.9).p0 == expected.p0)
        assert energy(client, p1=0.9).r2 == expected.r2

        # A parameter update that leaves initial_state.* alone keeps the estimate ...
        result = client.set_parameters_atomically({'event.threshold': 0.1})
        assert result.successful, result.reason
        kept = Solver(model.replace(x0=x0, P0=P0, threshold=0.1)).min_energy(p1=0.9)
        assert energy(client, p1=0.9).p0 == kept.p0
        # ... one that sets initial_state.x0 replaces it.
        result = client.set_parameters_atomically({'initial_state.x0': [0.1, 0.0]})
        assert result.successful, result.reason
        replaced = Solver(model.replace(x0=[0.1, 0.0], threshold=0.1)).min_energy(p1=0.9)
        assert energy(client, p1=0.9).p0 == replaced.p0
    finally:
        result = client.set_parameters_atomically({'event.threshold': 0.0,
                                                   'initial_state.x0': [0.0, 0.0]})
        assert result.successful, result.reason
        client.node.destroy_publisher(publisher)
    assert energy(client, p1=0.9).p0 == Solver(model).min_energy(p1=0.9).p0


def test_state_estimate_p0_is_never_history_dependent(client):
    """An empty covariance means the configured P0, whatever estimate came before."""
    model = load_model(DRONE)
    configured_P0 = [0.02, 0.0, 0.0, 0.01]
    result = client.set_parameters_atomically({'initial_state.P0': configured_P0})
    assert result.successful, result.reason
    publisher = client.node.create_publisher(StateEstimate, '/qeelgs/state', STATE_QOS)
    try:
        x0 = [0.3, 0.1]
        first = Solver(model.replace(x0=x0, P0=[0.09, 0.0, 0.0, 0.09])).min_energy(p1=0.9)
        msg = StateEstimate(mean=x0, covariance=[0.09, 0.0, 0.0, 0.09])
        assert publish_until(client, publisher, msg,
                             lambda: energy(client, p1=0.9).p0 == first.p0)
        x1 = [0.2, 0.0]
        second = Solver(model.replace(x0=x1, P0=configured_P0)).min_energy(p1=0.9)
        assert second.p0 != Solver(model.replace(x0=x1, P0=[0.09, 0.0, 0.0, 0.09])).min_energy(
            p1=0.9).p0
        assert publish_until(client, publisher, StateEstimate(mean=x1),
                             lambda: energy(client, p1=0.9).p0 == second.p0)
        # An unrelated parameter update changes nothing.
        result = client.set_parameters_atomically({'frame_id': 'map'})
        assert result.successful, result.reason
        result = client.set_parameters_atomically({'max_plan_steps': 999_999})
        assert result.successful, result.reason
        assert energy(client, p1=0.9).p0 == second.p0
        # A model update that keeps initial_state.* keeps the estimate on the new model.
        result = client.set_parameters_atomically({'event.threshold': 0.05})
        assert result.successful, result.reason
        kept = Solver(model.replace(x0=x1, P0=configured_P0, threshold=0.05)).min_energy(p1=0.9)
        assert energy(client, p1=0.9).p0 == kept.p0
    finally:
        result = client.set_parameters_atomically({
            'event.threshold': 0.0, 'initial_state.P0': [], 'initial_state.x0': [0.0, 0.0],
            'frame_id': '', 'max_plan_steps': 1_000_000})
        assert result.successful, result.reason
        client.node.destroy_publisher(publisher)
    assert energy(client, p1=0.9).p0 == Solver(model).min_energy(p1=0.9).p0


def test_state_topic_loses_nothing_once_matched(node, client):
    """Reliable, keep last 10: each of a burst of estimates reaches the node (none ignored)."""
    publisher = client.node.create_publisher(StateEstimate, '/qeelgs/state', STATE_QOS)
    try:
        deadline = time.monotonic() + 60.0
        while publisher.get_subscription_count() < 1 and time.monotonic() < deadline:
            time.sleep(0.01)
        before = node.stderr().count('~/state: ignored')
        last = Solver(load_model(DRONE).replace(x0=[0.0, 0.1 * 7])).min_energy(p1=0.9)
        for k in range(8):
            publisher.publish(StateEstimate(mean=[0.0, 0.1 * k]))
        # A bad one last: its warning proves the whole burst was taken in order.
        publisher.publish(StateEstimate(mean=[0.0]))
        assert wait_until(lambda: node.stderr().count('~/state: ignored') > before)
        assert energy(client, p1=0.9).p0 == last.p0
    finally:
        client.node.destroy_publisher(publisher)
        result = client.set_parameters_atomically({'initial_state.x0': [0.0, 0.0]})
        assert result.successful, result.reason


def test_best_effort_publishers_are_taken_too(client):
    model = load_model(DRONE)
    qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)
    publisher = client.node.create_publisher(StateEstimate, '/qeelgs/state', qos)
    try:
        expected = Solver(model.replace(x0=[0.4, 0.0])).min_energy(p1=0.9)
        assert publish_until(client, publisher, StateEstimate(mean=[0.4, 0.0]),
                             lambda: energy(client, p1=0.9).p0 == expected.p0)
    finally:
        client.node.destroy_publisher(publisher)
        result = client.set_parameters_atomically({'initial_state.x0': [0.0, 0.0]})
        assert result.successful, result.reason


@pytest.mark.parametrize('mean, covariance, words', [
    ([1.0, 2.0, 3.0], [], 'mean: expected 2 numbers, got 3'),
    ([float('nan'), 0.0], [], 'mean: entry 0 is'),
    ([0.0, 0.0], [1.0, 0.0, 0.0], 'covariance: expected 0 or 4 numbers'),
    ([0.0, 0.0], [1.0, 0.0, 0.0, -1.0], 'covariance: must be positive semidefinite'),
    ([0.0, 0.0], [1.0, 0.5, 0.0, 1.0], 'covariance: must be symmetric'),
], ids=['long-mean', 'nan-mean', 'short-covariance', 'indefinite', 'asymmetric'])
def test_bad_state_estimate_is_ignored_with_a_warning(node, client, mean, covariance, words):
    baseline = energy(client, p1=0.9).p0
    publisher = client.node.create_publisher(StateEstimate, '/qeelgs/state', 10)
    try:
        msg = StateEstimate(mean=mean, covariance=covariance)
        assert publish_until(client, publisher, msg, lambda: words in node.stderr())
    finally:
        client.node.destroy_publisher(publisher)
    assert energy(client, p1=0.9).p0 == baseline
    assert 'Traceback' not in node.stderr()


def test_diagnostics_report_the_model(client):
    diagnostics = client.collect(DiagnosticArray, '/diagnostics', 10)

    def ours(messages):
        return any(s.name == '/qeelgs: model' for m in messages for s in m.status)
    assert diagnostics.wait_for(ours)
    status = next(s for m in diagnostics.snapshot() for s in m.status
                  if s.name == '/qeelgs: model')
    values = {kv.key: kv.value for kv in status.values}
    assert status.level == DiagnosticStatus.OK, status.message
    assert values['state_dim'] == '2' and values['input_dim'] == '1'
    assert values['steps'] == '10' and values['reachable'] == 'true'
    assert float(values['r2']) == pytest.approx(0.25, rel=1e-12)
    assert float(values['horizon']) == 1.0 and float(values['sample_time']) == 0.1
    assert int(values['requests_served']) > 0
    assert values['lifecycle_state'] == 'active'
    for key in ('last_error', 'plans_executed', 'x0_source'):
        assert key in values
    assert status.hardware_id == '/qeelgs'
    client.drop(diagnostics)


def test_restarted_node_republishes_nothing_stale(node, client):
    response = client.call(PlanTrajectory, 'plan_trajectory',
                           PlanTrajectory.Request(p1=0.9, publish=True))
    assert response.success
    assert node.restart() == 0
    assert client.wait_answering(), node.stderr()
    late = client.collect(ControlTrajectory, '/qeelgs/control_trajectory', LATCHED)
    assert not late.wait_count(1, timeout=2.0)
    fresh = client.call(PlanTrajectory, 'plan_trajectory',
                        PlanTrajectory.Request(p1=0.75, publish=True))
    assert fresh.success
    assert late.wait_count(1)
    assert [m.p1 for m in late.snapshot()] == [0.75]
    client.drop(late)
