"""
``qeelgs_lifecycle_node``: the transitions, driven through the standard ``~/change_state``.

One lifecycle node subprocess serves the module (drone model); the tests run
in order: unconfigured, a configure that fails on a bad parameter and
succeeds after the fix, activate, deactivate with a running plan, cleanup,
shutdown.
"""

import shutil
import sys

from action_msgs.msg import GoalStatus
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from lifecycle_msgs.msg import State, Transition
from lifecycle_msgs.srv import ChangeState, GetState
import pytest
from qeelgs_interfaces.action import ExecutePlan, Validate
from qeelgs_interfaces.srv import ComputeMinEnergy, ComputeProbability, ComputeSnr, PlanTrajectory
from qeelgs_ros.engine import Solver
from qeelgs_ros.params import load_model
from support.ros_harness import Collector, DRONE, LOG_ALARMS, NodeProcess, TIMEOUT, wait_future

pytestmark = pytest.mark.ros

QUERIES = [(ComputeMinEnergy, 'compute_min_energy', {'p1': 0.9, 'p0': 0.7}),
           (ComputeSnr, 'compute_snr', {}),
           (ComputeProbability, 'compute_probability', {'energy': 1.0}),
           (PlanTrajectory, 'plan_trajectory', {'p1': 0.9})]


def lifecycle_command():
    """Return the command that starts the lifecycle node."""
    script = shutil.which('qeelgs_lifecycle_node')
    if script:
        return [script]
    return [sys.executable, '-c', 'import sys; from qeelgs_ros.node.main import lifecycle_main; '
            'sys.exit(lifecycle_main())']


class LifecycleProcess(NodeProcess):
    """``qeelgs_lifecycle_node`` in a subprocess (same arguments as :class:`NodeProcess`)."""

    def _start(self):
        self.command = lifecycle_command() + self.command[self.command.index('--ros-args'):]
        super()._start()


@pytest.fixture(scope='module')
def node(ros):
    process = LifecycleProcess(DRONE)
    yield process
    code, stderr = process.stop(), process.stderr()
    process.cleanup()
    # A clean end: exit code 0 and none of the alarm words in the log.
    assert (code, [word for word in LOG_ALARMS if word in stderr]) == (0, []), stderr


@pytest.fixture(scope='module')
def diagnostics(client):
    collector = client.collect(DiagnosticArray, '/diagnostics', 10)
    yield collector
    client.drop(collector)


def transition(client, transition_id):
    request = ChangeState.Request(transition=Transition(id=transition_id))
    return client.call(ChangeState, 'change_state', request).success


def state(client):
    return client.call(GetState, 'get_state').current_state.id


def refused_queries(client):
    """Return the set of messages of every query (all must be refused)."""
    messages = set()
    for srv_type, name, kwargs in QUERIES:
        response = client.call(srv_type, name, srv_type.Request(**kwargs))
        assert not response.success
        messages.add(response.message)
    return messages


def goal_accepted(client, action_type, name, goal):
    action = client.action(action_type, name)
    assert action.wait_for_server(timeout_sec=TIMEOUT)
    return wait_future(action.send_goal_async(goal)).accepted


def status_where(diagnostics, predicate):
    """Wait for a status of this node satisfying ``predicate``; return it."""
    def found(messages):
        return any(predicate(s) for m in messages for s in m.status if s.name == '/qeelgs: model')
    assert diagnostics.wait_for(found)
    return next(s for m in reversed(diagnostics.snapshot()) for s in m.status
                if s.name == '/qeelgs: model' and predicate(s))


def test_starts_unconfigured_and_refuses_everything(client, diagnostics):
    assert state(client) == State.PRIMARY_STATE_UNCONFIGURED
    assert refused_queries(client) == {'inactive: not configured'}
    assert not goal_accepted(client, ExecutePlan, 'execute_plan', ExecutePlan.Goal(p1=0.9))
    assert not goal_accepted(client, Validate, 'validate', Validate.Goal(p1=0.9))
    status = status_where(diagnostics, lambda s: 'not configured' in s.message)
    assert {kv.key: kv.value for kv in status.values}['lifecycle_state'] == 'unconfigured'


def test_configure_fails_on_a_bad_model_and_succeeds_after_the_fix(node, client, diagnostics):
    # Unconfigured, a value is only type-checked: configure decides.
    assert client.set_parameters_atomically({'horizon': -1.0}).successful
    assert not client.set_parameters_atomically({'horizon': 'long'}).successful
    assert not transition(client, Transition.TRANSITION_CONFIGURE)
    assert state(client) == State.PRIMARY_STATE_UNCONFIGURED
    assert 'configure failed: horizon: must be > 0' in node.stderr()
    status = status_where(diagnostics, lambda s: 'configure failed' in s.message)
    assert status.level == DiagnosticStatus.ERROR and 'horizon' in status.message
    assert all(message.startswith('inactive: configure failed: horizon')
               for message in refused_queries(client))

    assert client.set_parameters_atomically({'horizon': 1.0}).successful
    assert transition(client, Transition.TRANSITION_CONFIGURE)
    assert state(client) == State.PRIMARY_STATE_INACTIVE
    assert refused_queries(client) == {'inactive'}
    assert not goal_accepted(client, ExecutePlan, 'execute_plan', ExecutePlan.Goal(p1=0.9))
    # Configured, a bad update is refused as in the plain node.
    assert not client.set_parameters_atomically({'horizon': -1.0}).successful


def test_activate_answers_as_the_engine(client, diagnostics):
    assert transition(client, Transition.TRANSITION_ACTIVATE)
    assert state(client) == State.PRIMARY_STATE_ACTIVE
    solver = Solver(load_model(DRONE))
    response = client.call(ComputeMinEnergy, 'compute_min_energy',
                           ComputeMinEnergy.Request(p1=0.9, p0=0.7))
    assert response.success and response.e_min == solver.min_energy(p1=0.9, p0=0.7).e_min
    snr = client.call(ComputeSnr, 'compute_snr')
    assert snr.success and snr.r2 == solver.snr().r2
    status = status_where(diagnostics, lambda s: s.message == 'model loaded')
    assert {kv.key: kv.value for kv in status.values}['lifecycle_state'] == 'active'


def test_deactivate_stops_the_running_plan(client):
    feedback = Collector()
    handle = client.send_goal(ExecutePlan, 'execute_plan', ExecutePlan.Goal(p1=0.9, horizon=10.0),
                              feedback=lambda msg: feedback(msg.feedback))
    result = handle.get_result_async()
    assert feedback.wait_count(2)
    assert transition(client, Transition.TRANSITION_DEACTIVATE)
    response = wait_future(result)
    assert response.status == GoalStatus.STATUS_ABORTED
    assert not response.result.success and 'deactivated' in response.result.message
    assert response.result.steps_published < 100
    assert state(client) == State.PRIMARY_STATE_INACTIVE
    assert refused_queries(client) == {'inactive'}
    assert not goal_accepted(client, ExecutePlan, 'execute_plan', ExecutePlan.Goal(p1=0.9))


def test_reactivate_then_cleanup_releases_the_model(client):
    assert transition(client, Transition.TRANSITION_ACTIVATE)
    assert client.call(ComputeSnr, 'compute_snr').success
    assert transition(client, Transition.TRANSITION_DEACTIVATE)
    assert transition(client, Transition.TRANSITION_CLEANUP)
    assert state(client) == State.PRIMARY_STATE_UNCONFIGURED
    assert refused_queries(client) == {'inactive: not configured'}


def test_shutdown_finalizes(node, client):
    assert transition(client, Transition.TRANSITION_UNCONFIGURED_SHUTDOWN)
    assert state(client) == State.PRIMARY_STATE_FINALIZED
    assert refused_queries(client) == {'inactive: finalized'}
    assert node.alive
